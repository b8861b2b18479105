"""A data directory that cannot be written, as the operator sees it: one line under the header,
in words, in both languages at both panel sizes, gone once there is room again."""
from __future__ import annotations

import httpx
import pytest
from disks import fill_disk, small_disk_at
from polling import until

from tests.api.support import OP, OPERATOR

from .harness import Serve, boxes
from .test_console_screens import OVERFLOW, SIZES, _lang, _size

pytestmark = pytest.mark.browser


@pytest.fixture
def small_disk(tmp_path):
    with small_disk_at(tmp_path / "disk") as mnt:
        yield mnt


def test_the_console_says_when_the_data_directory_cannot_be_written(small_disk, browser_factory):
    svc = Serve(small_disk)  # its log beside the disk, not on it
    try:
        page = browser_factory().open(svc.url + "/")
        page.sign_in(OPERATOR)
        assert not page.visible("#storage")
        filler = small_disk / "filler"
        fill_disk(filler)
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
