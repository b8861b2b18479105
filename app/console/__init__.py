"""The operator console: static HTML/CSS/ES modules served by the service at ``/``.

No build step: the files under ``static/`` are shipped as package data and served as they are
(``app.api.console``). ``STATIC`` is their directory, in a checkout and in an installed wheel.
"""
from __future__ import annotations

from pathlib import Path

STATIC = Path(__file__).resolve().parent / "static"
