#!/usr/bin/env python3
"""Regenerate the console's Chinese font subset (a developer tool; nothing runs it at install).

The panel PC in the cell may have no CJK font, and the plant network has no internet, so the
console ships the glyphs its Chinese labels use: every CJK character of the files
``app.console.CHINESE_TEXT`` names (its labels, its page, the words of the drawings the service
serves into it), cut
from Noto Sans CJK SC (SIL Open Font Licence 1.1, Debian package fonts-noto-cjk) with fontTools
(a dependency of the dev tools).

    python3 scripts/console_font.py [--source /usr/share/fonts/opentype/noto/NotoSansCJK-Regular.ttc]

Run it again after adding Chinese labels; the console test checks that every character of the
labels is in the subset.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STATIC = ROOT / "app" / "console" / "static"
OUT = STATIC / "fonts" / "NotoSansSC-console.woff2"
SOURCE = "/usr/share/fonts/opentype/noto/NotoSansCJK-Regular.ttc"
SC_INDEX = 2  # the collection's faces: JP, KR, SC, TC, HK


def wanted_text() -> str:
    sys.path.insert(0, str(ROOT))
    from app.console import chinese_characters

    return "".join(sorted(chinese_characters()))


def main() -> int:
    from fontTools import subset

    ap = argparse.ArgumentParser()
    ap.add_argument("--source", default=SOURCE)
    args = ap.parse_args()
    text = wanted_text()
    OUT.parent.mkdir(parents=True, exist_ok=True)
    opts = subset.Options()
    opts.flavor = "woff2"
    opts.layout_features = ["*"]
    opts.name_IDs = ["*"]
    opts.font_number = SC_INDEX
    font = subset.load_font(args.source, opts, dontLoadGlyphNames=True)
    sub = subset.Subsetter(opts)
    sub.populate(text=text)
    sub.subset(font)
    subset.save_font(font, str(OUT), opts)
    print(f"{OUT.relative_to(ROOT)}: {len(text)} characters, {OUT.stat().st_size} bytes")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
