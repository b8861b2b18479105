"""Black-box fixtures: the installed ``moldclean`` console script and a real ``moldclean serve``
process, used exactly as the README tells a user to (no internal function is called)."""
from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from polling import quietly, until

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = Path(sys.executable).with_name("moldclean")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def clean_env(**extra: str) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MOLDCLEAN_")}
    env.update(extra)
    return env


@pytest.fixture
def moldclean(tmp_path):
    """``moldclean(*args, timeout=…, env=…)`` → CompletedProcess (text), run in ``tmp_path``."""
    assert SCRIPT.is_file(), f"the console script is not installed: {SCRIPT}"

    def run(*args: str, timeout: float = 300, env: dict | None = None,
            cwd: Path | None = None) -> subprocess.CompletedProcess:
        return subprocess.run([str(SCRIPT), *map(str, args)], cwd=cwd or tmp_path,
                              env=env or clean_env(), capture_output=True, text=True,
                              timeout=timeout, stdin=subprocess.DEVNULL)

    return run


class Service:
    """A real ``moldclean serve`` (or ``scripts/serve``) process on a free port."""

    def __init__(self, argv: list[str], cwd: Path, env: dict, port: int) -> None:
        self.port = port
        self.url = f"http://127.0.0.1:{port}"
        self.log = cwd / f"serve-{port}.log"
        self._fh = open(self.log, "wb")
        self.proc = subprocess.Popen(argv, cwd=cwd, env=env, stdout=self._fh,
                                     stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)

    def wait_healthy(self, timeout: float = 120.0) -> None:
        import urllib.request

        def alive() -> None:
            if self.proc.poll() is not None:
                raise AssertionError(f"service exited {self.proc.returncode}")

        def healthy() -> bool:
            with urllib.request.urlopen(self.url + "/healthz", timeout=2) as r:
                return r.status == 200

        try:
            until(lambda: quietly(healthy, OSError), timeout, "healthy", every_s=0.2, alive=alive)
        except AssertionError as exc:
            raise AssertionError(f"{exc}:\n{self.output()}") from None

    def output(self) -> str:
        self._fh.flush()
        return self.log.read_text(errors="replace")

    def stop(self, timeout: float = 60.0) -> int:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        self._fh.close()
        return self.proc.returncode


@pytest.fixture
def serve(tmp_path):
    """``serve(argv_after_script=None, script=False)`` → a healthy :class:`Service`; stopped
    (SIGTERM) after the test, which must leave no process behind."""
    started: list[Service] = []

    def start(*args: str, use_scripts_serve: bool = False, env: dict | None = None,
              cwd: Path | None = None) -> Service:
        port = free_port()
        if use_scripts_serve:
            argv = [str(ROOT / "scripts" / "serve"), "--port", str(port), *args]
        else:
            argv = [str(SCRIPT), "serve", "--port", str(port), *args]
        svc = Service(argv, cwd or tmp_path, env or clean_env(), port)
        started.append(svc)
        svc.wait_healthy()
        return svc

    yield start
    for svc in started:
        rc = svc.stop()
        assert rc == 0, f"service exit {rc}:\n{svc.output()}"
