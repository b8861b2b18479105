"""The operator console: static HTML/CSS/ES modules served by the service at ``/``.

No build step: the files under ``static/`` are shipped as package data and served as they are
(``app.api.console``). ``STATIC`` is their directory, in a checkout and in an installed wheel.
"""
from __future__ import annotations

from pathlib import Path

STATIC = Path(__file__).resolve().parent / "static"
#: the files whose Chinese words the console's font subset must draw: its labels and page, and
#: the service's drawings shown in the page (``scripts/console_font.py`` cuts the subset)
CHINESE_TEXT = (STATIC / "js" / "labels.js", STATIC / "index.html",
                STATIC.parents[1] / "api" / "preview.py", STATIC.parents[1] / "api" / "coverage.py")


def chinese_characters() -> set[str]:
    """Every CJK character of :data:`CHINESE_TEXT`."""
    return {c for f in CHINESE_TEXT for c in f.read_text() if ord(c) > 0x2E7F}
