"""Storage refuses to lose data silently, and keeps its files private. Refusals are
checked through the installed ``moldclean serve`` script: one line naming the path, exit 2."""
from __future__ import annotations

import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from polling import quietly, until

from app.main import create_app
from app.storage.database import DB_NAME
from tests.api.support import OP, VW, free_port, service_settings, small_request

SCRIPT = Path(sys.executable).with_name("moldclean")


def _serve(data: Path, timeout_s: float = 60) -> subprocess.CompletedProcess:
    """``moldclean serve`` that is expected to refuse to start (a start would be killed)."""
    return subprocess.run([str(SCRIPT), "serve", "--data-dir", str(data), "--port",
                           str(free_port())], capture_output=True, text=True,
                          timeout=timeout_s)


@pytest.fixture
def data_with_a_plan(start_service):
    svc = start_service()
    r = svc.http.post("/api/v1/plans", headers=OP, json=small_request())
    assert r.status_code == 201, r.text
    assert svc.stop() == 0
    return svc.data, r.json()["id"]


def _refused(proc, *words):
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


def test_an_empty_database_beside_plans_is_refused(data_with_a_plan):
    data, _ = data_with_a_plan
    db = data / DB_NAME
    db.write_bytes(b"")
    for extra in ("-wal", "-shm"):
        db.with_name(DB_NAME + extra).unlink(missing_ok=True)
    _refused(_serve(data), str(db), "empty", "--fresh-start", "restore")
    assert (data / "plans").is_dir() and db.stat().st_size == 0  # nothing touched


def test_a_missing_database_beside_plans_is_refused(data_with_a_plan):
    data, _ = data_with_a_plan
    for extra in ("", "-wal", "-shm"):
        (data / (DB_NAME + extra)).unlink(missing_ok=True)
    _refused(_serve(data), str(data / DB_NAME), "missing")
    assert not (data / DB_NAME).exists()


def test_a_corrupt_database_is_refused(data_with_a_plan):
    data, _ = data_with_a_plan
    db = data / DB_NAME
    raw = bytearray(db.read_bytes())
    raw[100:4096] = os.urandom(3996)  # the schema page
    db.write_bytes(bytes(raw))
    _refused(_serve(data), str(db), "unreadable")


def test_moldclean_serve_fresh_start_starts_empty_and_keeps_the_old_files(data_with_a_plan):
    import signal

    import httpx

    data, plan_id = data_with_a_plan
    (data / DB_NAME).write_bytes(b"")
    port = free_port()
    env = dict(os.environ, MOLDCLEAN_OPERATOR_TOKEN=OP["Authorization"].split()[1])
    proc = subprocess.Popen([str(SCRIPT), "serve", "--data-dir", str(data), "--port", str(port),
                             "--fresh-start"], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    try:
        def alive() -> None:
            assert proc.poll() is None, proc.stderr.read()

        r = until(lambda: quietly(lambda: httpx.get(f"http://127.0.0.1:{port}/api/v1/plans",
                                                    headers=OP, timeout=5), httpx.TransportError),
                  60, "the service up", every_s=0.1, alive=alive)
        assert r.status_code == 200 and r.json()["items"] == []
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(30) == 0
    [aside] = [p for p in data.iterdir() if p.name.startswith("aside-")]
    assert (aside / "plans" / plan_id / "summary.json").is_file()


def test_a_data_directory_that_is_a_file_is_one_line(tmp_path):
    f = tmp_path / "not-a-dir"
    f.write_text("x")
    _refused(_serve(f), str(f), "not a directory")


def test_fresh_start_keeps_the_old_files_aside(data_with_a_plan):
    data, plan_id = data_with_a_plan
    db = data / DB_NAME
    db.write_bytes(b"")
    with TestClient(create_app(service_settings(), data, fresh_start=True)) as client:
        assert client.get("/api/v1/plans", headers=VW).json()["items"] == []
    [aside] = [p for p in data.iterdir() if p.name.startswith("aside-")]
    assert (aside / "plans" / plan_id / "summary.json").is_file()
    assert (aside / DB_NAME).exists()


def test_data_directory_0700_and_its_files_0600_whatever_the_umask(start_service, tmp_path):
    old = os.umask(0o022)
    try:
        svc = start_service()
        r = svc.http.post("/api/v1/plans", headers=OP, json=small_request())
        assert r.status_code == 201, r.text
    finally:
        os.umask(old)
    data = svc.data
    assert stat.S_IMODE(data.stat().st_mode) == 0o700
    for p in data.rglob("*"):
        mode = stat.S_IMODE(p.stat().st_mode)
        assert mode == (0o700 if p.is_dir() else 0o600), (p, oct(mode))
