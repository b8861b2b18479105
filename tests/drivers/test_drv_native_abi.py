"""The native cycle core's boundary with Python (drivers/native/_cyclecore.h): one header read by both
sides, the ABI check that refuses a library built from another header, the extension module
the import system finds, and the atomic kick counter."""
from __future__ import annotations

import importlib
import logging
import shutil
import subprocess
import sysconfig
import threading
from pathlib import Path

import pytest

from drivers import native
from drivers.cycle import live
from drivers.system import DriveSystem
from drivers.transport import wire

SOURCES = [native.HEADER.with_name(n) for n in ("_cyclecore.c", "_cyclecore_module.c")]


def build_core(tmp_path: Path, edit=lambda header: header, body: str | None = None) -> Path:
    """Compile the core's sources (or one file of ``body``) in tmp_path beside
    ``edit(the header)``, as setup.py does."""
    cc = shutil.which("cc")
    if cc is None:
        pytest.skip("no C compiler")
    (tmp_path / native.HEADER.name).write_text(edit(native.HEADER.read_text()))
    texts = {p.name: p.read_text() for p in SOURCES} if body is None else {"foreign.c": body}
    for name, text in texts.items():
        (tmp_path / name).write_text(text)
    out = tmp_path / "_cyclecore.so"
    subprocess.run([cc, "-shared", "-fPIC", "-O0", "-std=gnu11",
                    f"-I{sysconfig.get_paths()['include']}", *texts, "-o", str(out)],
                   cwd=tmp_path, check=True, capture_output=True, timeout=120)
    return out


@pytest.fixture
def library_at(monkeypatch, caplog):
    """Make load() find the core at a given path (its cache restored afterwards)."""
    caplog.set_level(logging.WARNING, logger=native.__name__)

    def use(path: Path) -> None:
        monkeypatch.setattr(native, "_library_path", lambda: path)
        monkeypatch.setattr(native, "_lib", None)
        monkeypatch.setattr(native, "_why", "")
    return use


def refusals(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.name == native.__name__]


def test_the_header_is_the_layout_of_both_sides():
    lib = native.load()
    assert lib is not None, native.status()
    table, i = {}, 0
    while (entry := lib.mc_layout()[i]).name is not None:
        table[entry.name.decode()] = entry.value
        i += 1
    assert table == native.LAYOUT
    assert lib.mc_abi_version() == native.ABI_VERSION
    assert native.C.S_LEN == max(v for k, v in native.LAYOUT.items() if k.startswith("S_"))
    assert native.C.AX_STRIDE == native.C.A_RING + native.RING
    # the Python sides of the same records and rings
    assert native.RING == live.RING
    assert wire._RECORD.size == native.C.RX_RECORD


def test_the_core_is_an_extension_module_found_by_its_name():
    module = importlib.import_module("drivers.native._cyclecore")
    assert module.ABI_VERSION == native.ABI_VERSION
    assert native._library_path() == Path(module.__file__)
    assert native.status() == f"native ({Path(module.__file__).name}, ABI {native.ABI_VERSION})"


def test_a_library_of_another_abi_version_is_refused_and_python_cycles(tmp_path, library_at,
                                                                       caplog, config):
    old = native.ABI_VERSION
    path = build_core(tmp_path, lambda h: h.replace(f"#define MC_ABI_VERSION {old}",
                                                    f"#define MC_ABI_VERSION {old + 1}"))
    library_at(path)
    assert native.load() is None
    with DriveSystem(config) as ds:
        assert ds.cycler.cycle_core == "python"
        detail = ds.cycler.cycle_core_detail
    assert detail == f"python (_cyclecore.so is built for ABI {old + 1}, _cyclecore.h says {old})"
    assert refusals(caplog) == [f"native cycle core refused, the Python cycle runs instead: "
                                f"_cyclecore.so is built for ABI {old + 1}, _cyclecore.h says {old}"]


def test_a_library_of_another_layout_is_refused_naming_the_slots(tmp_path, library_at, caplog,
                                                                 config):
    path = build_core(tmp_path, lambda h: h.replace("X(S_KICK, 1)", "X(S_SPARE, 1) X(S_KICK, 1)"))
    library_at(path)
    with DriveSystem(config) as ds:
        assert ds.cycler.cycle_core == "python"
    k = native.C.S_KICK
    assert refusals(caplog) == [
        "native cycle core refused, the Python cycle runs instead: _cyclecore.so is built from "
        f"another _cyclecore.h (ABI {native.ABI_VERSION}): S_KICK is {k + 1} there, {k} here; "
        f"S_KICK_SEEN is {k + 2} there, {k + 1} here; S_REASON is {k + 3} there, {k + 2} here "
        "(and 16 more)"]
    assert "S_KICK is" in native.status()


def test_a_foreign_library_is_refused(tmp_path, library_at, caplog):
    library_at(build_core(tmp_path, body="int something_else(void) { return 1; }\n"))
    assert native.load() is None
    assert native.status().startswith("python (not loadable: ")
    assert len(refusals(caplog)) == 1 and "mc_abi_version" in refusals(caplog)[0]


def test_a_missing_library_falls_back_without_a_warning(library_at, caplog):
    library_at("not built (installed without a C compiler?)")
    assert native.load() is None
    assert native.status() == "python (not built (installed without a C compiler?))"
    assert refusals(caplog) == []


def test_the_header_parser_follows_the_headers_rules():
    version, table = native.parse_header("""
        #define MC_ABI_VERSION 7
        #define MC_CONSTANTS(X) X(N, 3) /* a comment */ \\
            X(M, 0x10)
        #define MC_STATE_SLOTS(X) X(S_A, 1) X(S_B, N) \\
            X(S_C, 1) X(S_LEN, 0)
        #define MC_AXIS_SLOTS(X) X(A_A, 1) X(AX_STRIDE, 0)
        #define MC_RING_SLOTS(X) X(RG_HDR, 0)
    """)
    assert version == 7
    assert table == {"N": 3, "M": 16, "S_A": 0, "S_B": 1, "S_C": 4, "S_LEN": 5,
                     "A_A": 0, "AX_STRIDE": 1, "RG_HDR": 0}


def test_kicks_from_many_threads_are_all_counted():
    lib = native.load()
    core = native.Core(lib, native.C.MODE_WIRE, -1, 1, 2_000_000, 1, 1, 1, bytes(16), bytes(16))
    core.arm()
    assert core.st[native.C.S_KICK_SEEN] == core.st[native.C.S_KICK] == 0
    n, per = 4, 5000

    def kicks():
        for _ in range(per):
            core.kick()
    threads = [threading.Thread(target=kicks) for _ in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert core.st[native.C.S_KICK] == n * per
    core.arm()
    assert core.st[native.C.S_KICK_SEEN] == n * per
