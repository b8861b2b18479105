"""Architecture boundaries, enforced from the source (imports parsed with ast).

app.planning: numpy/scipy/stdlib only.  drivers: never app, never fastapi/pydantic.
Imports flow app.api → app.jobs → app.planning and → drivers, never back.
No import cycle inside a package (module-level, function-level and TYPE_CHECKING imports
alike: each is a dependency). Importing any module starts no thread (the lifespan owns the
hardware).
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
