"""A small file system of a test's own, and filling it: what the tests of a full data
directory stand on (the service's and the console's)."""
from __future__ import annotations

import contextlib
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest


@contextlib.contextmanager
def small_disk_at(mnt: Path, size: str = "24m") -> Iterator[Path]:
    """A tmpfs of ``size`` mounted at ``mnt`` (made here) for the block; skips the test where
    mounting is not allowed (CI runs as root and may)."""
    mnt.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size},mode=0700", "tmpfs",
                           str(mnt)], capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a small file system here: {done.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def fill_disk(path: Path) -> None:
    """Write ``path`` until its file system is full."""
    with open(path, "wb") as fh:
        block = b"\0" * 2**20
        try:
            while True:
                fh.write(block)
                fh.flush()
        except OSError:
            pass
