"""drivers/ and app/ use no private attribute of another library (python-can, queue, threading,
socket): a python-can or CPython release may rename or drop any of them.

From the source (ast): an attribute ``x._name`` (one leading underscore, not a dunder) is flagged

* when ``_name`` is defined nowhere in our own code (no ``def``/``class`` of that name, no
  assignment to it, no ``__slots__`` entry): it can only be another library's; or
* when ``x`` is not ``self``/``cls`` and ``_name`` is a private attribute of one of the
  libraries' objects (``BusABC``, ``Message``, their buses, ``Queue``, ``Condition``, ``Thread``,
  ``socket`` …), even though a class of ours defines the same name — e.g. ``bus._recv_internal``
  on a bus that may be python-can's.

and so is ``from <library> import _name``. ``ALLOWED`` lists the exceptions, each with why.
"""
from __future__ import annotations

import ast
import queue
import socket
import threading
from pathlib import Path

import can

ROOT = Path(__file__).resolve().parent.parent
SCANNED = ("drivers", "app")

#: (receiver as written, attribute): allowed, and why
ALLOWED = {
    ("os", "_exit"): "os._exit is documented public API (exit a forked child without cleanup)",
    ("node", "_get"): "drivers.sim.node.SimNode._get: our own object dictionary read",
}


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def library_privates() -> set[str]:
    """Private attribute names of the library objects the drive layer and the service touch."""
    from can.interfaces.socketcan import SocketcanBus
    from can.interfaces.virtual import VirtualBus

    bus = VirtualBus(channel="private-attribute-scan")
    try:
        objects = [can.BusABC, can.Message(), bus, VirtualBus, SocketcanBus, queue.Queue(),
                   queue.SimpleQueue(), threading.Condition(), threading.Event(), threading.Lock(),
                   threading.RLock(), threading.Thread(), threading.Timer(1, print), socket.socket]
        return {n for o in objects for n in dir(o) if _private(n)}
    finally:
        bus.shutdown()


def python_files() -> list[Path]:
    return sorted(p for d in SCANNED for p in (ROOT / d).rglob("*.py"))


def own_names(trees: list[ast.AST]) -> set[str]:
    """Every private name our own code defines: defs, classes, assignments, ``__slots__``."""
    names: set[str] = set()
    for tree in trees:
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                names.add(node.name)
            elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
                names.add(node.id)
            elif isinstance(node, ast.Attribute) and isinstance(node.ctx, (ast.Store, ast.Del)):
                names.add(node.attr)
            elif isinstance(node, ast.alias):
                names.add(node.asname or node.name.rpartition(".")[2])
            elif isinstance(node, ast.Assign) and any(
                    isinstance(t, ast.Name) and t.id == "__slots__" for t in node.targets):
                names.update(c.value for c in ast.walk(node.value)
                             if isinstance(c, ast.Constant) and isinstance(c.value, str))
    return {n for n in names if _private(n)}


def _project_module(module: str | None, level: int) -> bool:
    return level > 0 or (module or "").split(".")[0] in SCANNED


def violations(sources: dict[str, str], privates: set[str]) -> list[str]:
    trees = {name: ast.parse(text, filename=name) for name, text in sources.items()}
    ours = own_names(list(trees.values()))
    found = []
    for name, tree in trees.items():
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and not _project_module(node.module, node.level):
                found += [f"{name}:{node.lineno}: from {node.module} import {a.name}"
                          for a in node.names if _private(a.name)]
            if not isinstance(node, ast.Attribute) or not _private(node.attr):
                continue
            receiver = ast.unparse(node.value)
            if (receiver, node.attr) in ALLOWED:
                continue
            foreign = node.attr not in ours or (receiver not in ("self", "cls") and node.attr in privates)
            if foreign:
                found.append(f"{name}:{node.lineno}: {receiver}.{node.attr}")
    return sorted(found, key=lambda f: (f.split(":")[0], int(f.split(":")[1])))


def test_no_private_attribute_of_another_library():
    sources = {str(p.relative_to(ROOT)): p.read_text() for p in python_files()}
    assert violations(sources, library_privates()) == []


def test_the_scan_sees_what_it_forbids():
    privates = library_privates()
    ours = "class Own:\n    def _recv_internal(self):\n        self._stop = 1\n"
    bad = ("def f(bus, q, t):\n"
           "    bus._recv_internal(0)\n"      # defined by us too, but a python-can bus's
           "    q.not_empty._waiters\n"       # nowhere ours
           "    t._stop\n"                    # threading.Thread's, on a foreign receiver
           "from can.interfaces.socketcan.socketcan import _private_helper\n")
    good = ("import os\nclass Mine:\n    def __init__(self):\n        self._stop = 0\n"
            "    def g(self, other: 'Mine'):\n        os._exit(0)\n        return self._stop\n")
    found = violations({"ours.py": ours, "bad.py": bad, "good.py": good}, privates)
    assert found == ["bad.py:2: bus._recv_internal", "bad.py:3: q.not_empty._waiters", "bad.py:4: t._stop",
                     "bad.py:5: from can.interfaces.socketcan.socketcan import _private_helper"]
