"""A data directory that cannot be written, as the operator sees it: one line under the header,
in words, in both languages at both panel sizes, gone once there is room again."""
from __future__ import annotations

import subprocess

import httpx
import pytest
from polling import until

from tests.api.support import OP, OPERATOR

from .harness import Serve, boxes
from .test_console_screens import OVERFLOW, SIZES, _lang, _size

pytestmark = pytest.mark.browser


@pytest.fixture
def small_disk(tmp_path):
    mnt = tmp_path / "disk"
    mnt.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=24m,mode=0700", "tmpfs", str(mnt)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a small file system here: {done.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def test_the_console_says_when_the_data_directory_cannot_be_written(small_disk, browser_factory):
    svc = Serve(small_disk)  # its log beside the disk, not on it
    try:
        page = browser_factory().open(svc.url + "/")
        page.sign_in(OPERATOR)
        assert not page.visible("#storage")
        filler = small_disk / "filler"
        with open(filler, "wb") as fh:  # the disk full
            try:
                while True:
                    fh.write(b"\0" * 2**20)
                    fh.flush()
            except OSError:
                pass
        # a command still acts; its audit row is what cannot be written
        assert httpx.post(f"{svc.url}/api/v1/drives/home", headers=OP, json={},
                          timeout=60.0).status_code == 200
        page.wait_for(lambda: page.visible("#storage"), "the storage line")
        assert str(small_disk) in page.text("#storage")
        assert "cannot be written" in page.text("#storage")
        for lang, words in (("en", "Free space on its disk"), ("zh", "请释放其磁盘空间")):
            _lang(page, lang)
            page.wait_for(lambda words=words: words in page.text("#storage"), f"the line in {lang}")
            for w, h in SIZES:
                _size(page, w, h)
                wide, clipped = page.js(OVERFLOW)
                assert not wide and clipped == [], (lang, w, clipped)
                if lang == "zh":
                    page.wait_for(lambda: boxes(page) == [], "Chinese without boxes")
                page.shot(f"{lang}-{w}x{h}-storage")
        # the font check disables the page's scripts for a moment, which can drop its polling
        # timer: reload, as an operator would
        page.d.refresh()
        page.wait_for(lambda: page.visible("#storage"), "the storage line after a reload")
        filler.unlink()
        page.wait_for(lambda: not page.visible("#storage"), "the line gone with room again")
        until(lambda: httpx.get(f"{svc.url}/healthz").json()["storage"]["waiting"] == 0, 10,
              "the waiting records written")
    finally:
        svc.stop()
