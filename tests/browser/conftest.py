"""Browser tests of the operator console: headless Chromium from Debian's packages, driven by
Selenium through the system chromedriver, against a real ``moldclean serve`` (the installed
console script) on the embedded default, on a free port with its own data directory.

Every wait is on a DOM condition (``wait_for``), never a fixed sleep. Every test saves its
screenshots to ``test-output/browser/`` (git-ignored). The browser and the service are closed
by the fixtures, also when a test fails.
"""
from __future__ import annotations

from pathlib import Path

import pytest

from .harness import CHROMEDRIVER, CHROMIUM, SHOTS, Serve, launch, moldclean_script


def _need(path: Path, package: str) -> None:
    if not path.exists():
        pytest.fail(f"{path} is missing: apt-get install {package} (scripts/test installs it)")


@pytest.fixture(scope="module")
def serve(tmp_path_factory):
    """One service for the tests of a module (each module starts its own)."""
    _need(moldclean_script(), "the project (pip install -e '.[dev]')")
    svc = Serve(tmp_path_factory.mktemp("console") / "data")
    yield svc
    svc.stop()


@pytest.fixture
def own_serve(tmp_path):
    """A service of the test's own (a test that restarts, freezes or faults it)."""
    _need(moldclean_script(), "the project (pip install -e '.[dev]')")
    svc = Serve(tmp_path / "data")
    yield svc
    svc.stop()


@pytest.fixture
def browser_factory(request):
    """Factory of Chrome sessions (fresh profile each); all quit after the test."""
    _need(CHROMIUM, "chromium")
    _need(CHROMEDRIVER, "chromium-driver")
    opened = []
    stem = request.node.name.replace("[", "-").replace("]", "")
    for old in SHOTS.glob(f"{stem}-*.png"):  # this test's screenshots of an earlier run
        old.unlink()

    def make():
        page = launch(request.node.name)
        opened.append(page)
        return page

    yield make
    for page in opened:
        page.close()
