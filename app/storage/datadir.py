"""The service's data directory: layout, permissions, and the refusal to lose data silently.

``<data>/moldclean.sqlite3`` (+ ``-wal``/``-shm``), ``<data>/plans/<id>/``, the generated token.
The directory is made 0700 and the service's files 0600 whatever the umask. Before the database
is opened, :func:`check_data_dir` refuses (``StorageError``: one line naming the path and what
to do) a data directory that is a file, and a database that is missing, empty or unreadable
while plans exist — unless the operator asks for a fresh start, which moves the old files to
``<data>/aside-<UTC time>/`` (kept) and begins empty.
"""
from __future__ import annotations

import os
import shutil
import sqlite3
import time
from pathlib import Path

DB_NAME = "moldclean.sqlite3"
PLANS_DIR = "plans"
#: where ``fresh_start`` moves the old database and plans: ``<data>/aside-<UTC time>/``
ASIDE_PREFIX = "aside-"
DIR_MODE, FILE_MODE = 0o700, 0o600


class StorageError(RuntimeError):
    """The data directory cannot be used as it is; one line naming the path and what to do."""


def corrupt_message(db: Path, cause: BaseException | str) -> str:
    """``cause``: sqlite's error, or the reason :func:`_state` found."""
    return (f"{db}: the database is unreadable ({cause}); restore it (with its -wal file) from a "
            "backup, or start with --fresh-start to keep the old files aside and begin empty")


def _state(db: Path) -> str:
    """``ok``, ``missing``, ``empty`` (0 bytes, or no plans and no jobs) or ``corrupt: …``."""
    if not db.exists():
        return "missing"
    if db.stat().st_size == 0 and not db.with_name(db.name + "-wal").exists():
        return "empty"
    try:
        con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
        try:
            tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master")}
            if not {"plans", "jobs"} <= tables:
                return "empty"
            n = con.execute("SELECT (SELECT COUNT(*) FROM plans) + (SELECT COUNT(*) FROM jobs)"
                            ).fetchone()[0]
            return "ok" if n else "empty"
        finally:
            con.close()
    except sqlite3.DatabaseError as exc:
        return f"corrupt: {exc}"


def check_data_dir(data_dir: str | Path, fresh_start: bool = False) -> Path:
    """Make ``data_dir`` (0700) and make sure no data is silently lost: a database that is
    missing, empty or unreadable while plan directories exist is refused (``StorageError``
    naming the path and what to do), unless ``fresh_start``: then the old database and plans
    are moved to ``<data>/aside-<time>/`` and the service starts empty."""
    data_dir = Path(data_dir)
    if data_dir.exists() and not data_dir.is_dir():
        raise StorageError(f"{data_dir}: the data directory is not a directory; give another "
                           "--data-dir or move the file away")
    try:
        data_dir.mkdir(parents=True, exist_ok=True, mode=DIR_MODE)
        os.chmod(data_dir, DIR_MODE)
    except OSError as exc:
        raise StorageError(f"{data_dir}: cannot use the data directory ({exc.strerror})"
                           ) from None
    db = data_dir / DB_NAME
    plans = data_dir / PLANS_DIR
    # a plan directory is p-<id>; ``.p-<id>.tmp-*`` is a write cut short (removed at start)
    has_plans = plans.is_dir() and any(p.is_dir() and not p.name.startswith(".")
                                       for p in plans.iterdir())
    state = _state(db)
    if state.startswith("corrupt"):
        if not fresh_start:
            raise StorageError(corrupt_message(db, state.split(": ", 1)[1]))
        move_aside(data_dir)
    elif state != "ok" and has_plans:
        if not fresh_start:
            raise StorageError(
                f"{db}: the database is {state} but {plans} holds plans; restore the database "
                "(with its -wal file) from a backup, or start with --fresh-start to keep the "
                "old files aside and begin empty")
        move_aside(data_dir)
    return data_dir


def move_aside(data_dir: Path) -> Path:
    """Move the database files and plans/ into a new ``aside-<time>`` folder (kept, 0700)."""
    aside = data_dir / (ASIDE_PREFIX + time.strftime("%Y%m%dT%H%M%SZ", time.gmtime()))
    n = 0
    while aside.exists():
        n += 1
        aside = aside.with_name(f"{aside.name.split('.')[0]}.{n}")
    aside.mkdir(mode=DIR_MODE)
    for name in (DB_NAME, DB_NAME + "-wal", DB_NAME + "-shm", PLANS_DIR):
        if (data_dir / name).exists():
            shutil.move(str(data_dir / name), str(aside / name))
    return aside
