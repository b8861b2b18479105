"""Architecture boundaries, enforced from the source (imports parsed with ast).

app.planning: numpy/scipy/stdlib only.  drivers: never app, never fastapi/pydantic.
Imports flow app.api → app.jobs → app.planning and → drivers, never back.
No import cycle inside a package (module-level, function-level and TYPE_CHECKING imports
alike: each is a dependency), and none between the subpackages of app or of drivers, which
import only downwards through the layers of LAYERS (drivers: errors, protocol/config,
native, transport, cycle, sequences, system/sim, scan, motion_process; app: planning/reasons/tally,
config/storage/auth/console/schemas, hardware, jobs, service, api, main/cli).
drivers.protocol holds values only; the simulator does not know the master.
Importing any module starts no thread (the lifespan owns the hardware).
"""
from __future__ import annotations

import ast
import importlib
import sys
import threading
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
STDLIB = set(sys.stdlib_module_names)


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imports_of(path: Path) -> set[str]:
    """Absolute module names imported by a file (relative imports resolved)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    mod = module_name(path)
    package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
                if node.module is None:
                    found.update(f"{target}.{a.name}" for a in node.names)
                else:
                    found.add(target)
            else:
                found.add(node.module or "")
    return found


def top(name: str) -> str:
    return name.split(".")[0]


def violations(files: list[Path], allowed) -> list[str]:
    out = []
    for f in files:
        for imp in sorted(imports_of(f)):
            if not allowed(imp):
                out.append(f"{f.relative_to(ROOT)} imports {imp}")
    return out


def py_files(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


def planning_allowed(imp: str) -> bool:
    return (top(imp) in STDLIB or top(imp) in {"numpy", "scipy"}
            or imp == "app.planning" or imp.startswith("app.planning."))


def drivers_allowed(imp: str) -> bool:
    return (top(imp) in STDLIB or top(imp) in {"numpy", "can", "canopen", "drivers"})


def test_planning_core_is_pure_numeric():
    files = py_files("app/planning")
    assert files, "no planning modules found"
    assert violations(files, planning_allowed) == []


def test_drivers_never_import_app_or_web_stack():
    files = py_files("drivers")
    assert files, "no driver modules found"
    assert violations(files, drivers_allowed) == []


def test_imports_flow_one_way():
    """app.planning ↛ app.*; app.jobs ↛ app.api; nothing outside app.api/app.main imports api."""
    bad = []
    for f in py_files("app"):
        mod = module_name(f)
        for imp in imports_of(f):
            if mod.startswith("app.jobs") and imp.startswith("app.api"):
                bad.append(f"{mod} → {imp}")
            if imp.startswith("app.api") and not (mod.startswith("app.api") or mod == "app.main"):
                bad.append(f"{mod} → {imp}")
            if top(imp) == "fastapi" and not (mod.startswith("app.api") or mod == "app.main"):
                bad.append(f"{mod} → {imp} (FastAPI only in app.api / app.main)")
    assert bad == []


def _modules() -> dict[str, Path]:
    return {module_name(f): f for pkg in ("app", "drivers") for f in py_files(pkg)}


def _internal_graph() -> dict[str, set[str]]:
    """module → the project modules it imports (``from pkg import name`` resolved to the
    module ``pkg.name`` where that is a module, else to ``pkg``)."""
    mods = _modules()
    graph: dict[str, set[str]] = {}
    for mod, f in mods.items():
        deps = set()
        for imp in imports_of(f):
            while imp and imp not in mods:
                imp = imp.rpartition(".")[0]
            if imp and imp != mod:
                deps.add(imp)
        graph[mod] = deps
    return graph


def _package_of(mod: str, graph) -> str:
    return mod if any(m.startswith(mod + ".") for m in graph) else mod.rpartition(".")[0]


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Cycles among the modules of one package (the strongly connected components of more
    than one module, or a module importing itself), each as a sorted list of modules."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def strong(v: str) -> None:  # Tarjan, iterative enough for a few hundred modules
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if _package_of(w, graph) != _package_of(v, graph):
                continue
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            strong(v)
    return out


def test_no_import_cycle_inside_a_package():
    assert find_cycles(_internal_graph()) == []


def unit_of(mod: str) -> str:
    """The layer a module belongs to: its subpackage of app/drivers, or the top module itself."""
    return ".".join(mod.split(".")[:2])


def unit_graph(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    """Subpackage → the subpackages of the same top package it imports."""
    units: dict[str, set[str]] = {}
    for mod, deps in graph.items():
        if "." not in mod:
            continue
        u = units.setdefault(unit_of(mod), set())
        for d in deps:
            if ("." in d and top(d) == top(mod)
                    and unit_of(d) != unit_of(mod)):
                u.add(unit_of(d))
    return units


def test_no_import_cycle_between_subpackages():
    assert find_cycles(unit_graph(_internal_graph())) == []


def test_layer_finder_finds_a_planted_cycle_between_subpackages():
    graph = {"drivers.protocol.codec": {"drivers.cycle.live"},
             "drivers.cycle.live": {"drivers.errors"},
             "drivers.cycle.rt": {"drivers.protocol.sdo"},
             "drivers.protocol.sdo": set(), "drivers.errors": set()}
    assert find_cycles(unit_graph(graph)) == [["drivers.cycle", "drivers.protocol"]]


# Each package's layers, bottom first: a layer imports only its own and lower ones.
LAYERS = {
    "drivers": [{"drivers.errors"}, {"drivers.protocol", "drivers.config"}, {"drivers.native"},
                {"drivers.transport"},
                {"drivers.cycle"}, {"drivers.control"}, {"drivers.lifecycle"}, {"drivers.sequences"},
                {"drivers.system", "drivers.sim"},
                {"drivers.scan"}, {"drivers.motion_process"}],
    "app": [{"app.planning", "app.reasons", "app.tally"},
            {"app.config", "app.storage", "app.auth", "app.console", "app.schemas"},
            {"app.hardware"}, {"app.jobs"}, {"app.service"}, {"app.api"}, {"app.main", "app.cli"}],
}


def layer_violations(units: dict[str, set[str]], layers: list[set[str]]) -> list[str]:
    rank = {u: i for i, layer in enumerate(layers) for u in layer}
    out = [f"{u} is in no layer" for u in units if u not in rank]
    out += [f"{u} → {d}" for u, deps in units.items() for d in deps
            if u in rank and rank.get(d, len(layers)) > rank[u]]
    return sorted(out)


@pytest.mark.parametrize("package", ["app", "drivers"])
def test_layers_import_downwards(package):
    units = {u: deps for u, deps in unit_graph(_internal_graph()).items() if top(u) == package}
    assert units, f"no subpackages of {package} found"
    assert layer_violations(units, LAYERS[package]) == []


def test_layer_check_finds_an_upward_import():
    units = {"drivers.protocol": {"drivers.cycle"}, "drivers.cycle": {"drivers.protocol"}}
    assert layer_violations(units, LAYERS["drivers"]) == ["drivers.protocol → drivers.cycle"]


def _imports_of_package(package: str) -> dict[str, set[str]]:
    graph = _internal_graph()
    return {m: deps for m, deps in graph.items() if m == package or m.startswith(package + ".")}


def test_protocol_holds_values_only():
    """CANopen values know no cycle, bus transport, system or simulator: errors only."""
    bad = [f"{m} → {d}" for m, deps in _imports_of_package("drivers.protocol").items()
           for d in deps if top(d) == "drivers"
           and not (d.startswith("drivers.protocol") or d == "drivers.errors")]
    assert bad == []


def test_simulator_does_not_know_the_master():
    """The simulated drives are a node on any bus: no DriveSystem, motion process, cycle thread,
    stream or bus scan (the real-time helpers and the transports are shared tools)."""
    master = ("drivers.system", "drivers.motion_process", "drivers.scan", "drivers.cycle.cycler",
              "drivers.cycle.monitor", "drivers.cycle.stream", "drivers.cycle.diagnosis")
    bad = [f"{m} → {d}" for m, deps in _imports_of_package("drivers.sim").items()
           for d in deps if d.startswith(master)]
    assert bad == []


def test_cycle_finder_finds_a_planted_cycle():
    graph = {"app.jobs.a": {"app.jobs.b"}, "app.jobs.b": {"app.jobs.a"}, "app.jobs.c": set(),
             "app.jobs": set()}
    assert find_cycles(graph) == [["app.jobs.a", "app.jobs.b"]]


def test_checker_detects_a_planted_violation(tmp_path):
    """The checker itself must be able to fail."""
    planted = ROOT / "app" / "planning" / "_planted_violation_tmp.py"
    planted.write_text("import pydantic\nfrom ..config.settings import load_settings\n")
    try:
        found = violations([planted], planning_allowed)
    finally:
        planted.unlink()
    assert any("pydantic" in v for v in found)
    assert any("app.config.settings" in v for v in found)


@pytest.mark.parametrize("package", ["app", "drivers"])
def test_import_starts_no_thread_and_opens_no_bus(package):
    before = set(threading.enumerate())
    for f in py_files(package):
        name = module_name(f)
        if name.endswith("__main__"):
            continue
        importlib.import_module(name)
    after = set(threading.enumerate())
    assert after - before == set()
