"""Writes when the data directory cannot take them: a full disk, an I/O error, a file system
gone read-only.

Supervising a moving machine must never depend on a disk. :class:`WriteQueue` keeps, in order,
the writes that record what already happened — job state changes, checkpoints, the end of a
run, alarms, audit rows — when SQLite cannot write them, and writes them (still in order) at the
next write or health check that finds the disk writable again. A write that *asks* for
something new — a plan, a job, a run about to move — is refused instead, with
:class:`StorageFull`, which the API answers with 507 ``insufficient_storage`` naming the
directory. While writes wait, the job rows they change are answered from the queue
(:meth:`WriteQueue.job_overlay`), so a job that ended is not shown as still running.
"""
from __future__ import annotations

import errno
import logging
import sqlite3
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from ..tally import Tally
from .datadir import StorageError

log = logging.getLogger("moldclean.storage")

#: SQLite primary result codes of a database that cannot be written now (sqlite3.h)
_SQLITE_UNWRITABLE = {8: "read-only", 10: "I/O error", 13: "full", 14: "cannot open"}
#: errno values of a file system that cannot be written now
_OS_UNWRITABLE = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EIO}
#: the most write groups kept waiting; past it the oldest are dropped (and counted)
MAX_WAITING = 10_000

Statement = tuple[str, tuple[object, ...]]
T = TypeVar("T")


class StorageFull(StorageError):
    """The data directory cannot take a write now (full, I/O error, read-only)."""

    def __init__(self, where: Path | None, cause: str) -> None:
        self.where = where
        self.cause = cause
        place = f"the data directory {where}" if where is not None else "the database"
        super().__init__(f"{place} cannot be written ({cause}): free space there, then retry")


def unwritable(exc: BaseException) -> str | None:
    """Why ``exc`` means the storage cannot be written now ("full", "I/O error", …), or None
    for any other error (a bug, a constraint), which must propagate."""
    if isinstance(exc, sqlite3.DatabaseError):
        code = getattr(exc, "sqlite_errorcode", None)
        if isinstance(code, int):
            return _SQLITE_UNWRITABLE.get(code & 0xFF)
        text = str(exc).lower()
        for needle, why in (("full", "full"), ("i/o", "I/O error"), ("readonly", "read-only")):
            if needle in text:
                return why
        return None
    if isinstance(exc, OSError) and exc.errno in _OS_UNWRITABLE:
        return "full" if exc.errno in (errno.ENOSPC, errno.EDQUOT) else \
            ("read-only" if exc.errno == errno.EROFS else "I/O error")
    return None


@dataclass
class Trouble:
    """Since when the storage cannot be written, and why (the last error)."""

    since: float
    cause: str


class WriteQueue:
    """The write groups waiting for a writable disk, oldest first (the caller holds the
    storage's lock for every call)."""

    def __init__(self) -> None:
        self._waiting: deque[tuple[list[Statement], dict[str, dict[str, Any]]]] = deque()
        self.dropped = 0
        self.trouble: Trouble | None = None
        self._failures = Tally()  # the failed writes since the last log line

    def __len__(self) -> int:
        return len(self._waiting)

    def failed(self, cause: str) -> None:
        """A write failed for ``cause``: the storage is in trouble from now (logged once per
        :data:`~app.tally.REPORT_EVERY_S`)."""
        if self.trouble is None:
            self.trouble = Trouble(time.time(), cause)
        else:
            self.trouble.cause = cause
        failed = self._failures.add()
        if failed:
            log.error("storage cannot be written (%s): %d failed write(s) since the last report, "
                      "%d waiting, %d dropped", cause, failed, len(self._waiting), self.dropped)

    def recovered(self) -> None:
        if self.trouble is not None:
            log.warning("storage writable again after %.0f s; every waiting write is written",
                        time.time() - self.trouble.since)
        self.trouble = None

    def add(self, statements: list[Statement], jobs: dict[str, dict[str, Any]] | None = None) -> None:
        """Keep ``statements`` (one transaction) for later; ``jobs``: the job columns they set,
        by job id, answered meanwhile (:meth:`job_overlay`)."""
        if len(self._waiting) >= MAX_WAITING:
            self._waiting.popleft()
            self.dropped += 1
        self._waiting.append((statements, jobs or {}))

    def peek(self) -> list[Statement] | None:
        return self._waiting[0][0] if self._waiting else None

    def pop(self) -> None:
        self._waiting.popleft()

    def job_overlay(self, job_id: str) -> dict[str, Any]:
        """The columns of ``job_id`` that waiting writes change, the latest value of each."""
        out: dict[str, Any] = {}
        for _, jobs in self._waiting:
            out.update(jobs.get(job_id, {}))
        return out


class Transactions:
    """The transactions of :class:`app.storage.database.Storage` and their trouble: one
    connection under one lock, the records waiting for a writable disk, the job columns they
    change. The storage sets the connection, the lock, the queue and its path."""

    path: Path | None
    _db: sqlite3.Connection
    _lock: threading.Lock
    _writes: WriteQueue

    @property
    def data_dir(self) -> Path | None:
        return None if self.path is None else self.path.parent

    def trouble(self) -> tuple[Trouble | None, int, int]:
        """(why the storage cannot be written, or None; records waiting; records dropped).
        Writes what waits first, when it can (a health check retries them)."""
        with self._lock:
            if len(self._writes):
                self._flush()
            return self._writes.trouble, len(self._writes), self._writes.dropped

    def require_writable(self) -> None:
        """Raise :class:`StorageFull` while records wait that the disk cannot take (before a
        command that would add more: a plan, a job)."""
        trouble, waiting, _ = self.trouble()
        if trouble is not None and waiting:
            raise StorageFull(self.data_dir, trouble.cause)

    def _close_writes(self) -> None:
        """Before the connection closes (lock held): a last try for what waits."""
        if len(self._writes) and not self._flush():
            trouble = self._writes.trouble
            log.error("closing with %d record(s) the data directory could not take (%s)",
                      len(self._writes), trouble.cause if trouble else "?")

    def _commit(self, statements: list[Statement]) -> None:
        db = self._db
        db.execute("BEGIN IMMEDIATE")
        try:
            for sql, args in statements:
                db.execute(sql, args)
            db.execute("COMMIT")
        except BaseException:
            if db.in_transaction:
                try:
                    db.execute("ROLLBACK")
                except sqlite3.Error:
                    pass  # SQLite rolled back itself (a full disk does that)
            raise

    def _flush(self) -> bool:
        """Write the waiting records in order (lock held); True when none waits."""
        while (stmts := self._writes.peek()) is not None:
            try:
                self._commit(stmts)
            except (sqlite3.DatabaseError, OSError) as exc:
                why = unwritable(exc)
                if why is not None:
                    self._writes.failed(why)
                    return False
                log.exception("a waiting record could not be written and is dropped")
                self._writes.dropped += 1
            self._writes.pop()
        self._writes.recovered()
        return True

    def _tx(self, statements: Iterable[Statement], *, keep: bool = False,
            jobs: dict[str, dict[str, Any]] | None = None) -> bool:
        """One transaction. When the disk cannot take it: ``keep`` (a record of what happened)
        waits in order and False is returned; otherwise :class:`StorageFull` is raised. While
        records wait, every later write waits behind them. ``jobs``: the job columns the
        statements set (what the reads answer while they wait)."""
        stmts = list(statements)
        with self._lock:
            try:
                self._now(lambda: self._commit(stmts))
            except StorageFull:
                if not keep:
                    raise
                self._writes.add(stmts, jobs)
                return False
            self._writes.recovered()
            return True

    def _now(self, write: Callable[[], T]) -> T:
        """``write()`` (lock held) behind the records that wait, which are written first:
        :class:`StorageFull` when they or it cannot be (the cause recorded); any other error
        propagates."""
        if len(self._writes) and not self._flush():
            trouble = self._writes.trouble
            raise StorageFull(self.data_dir, trouble.cause if trouble else "unwritable")
        try:
            return write()
        except (sqlite3.DatabaseError, OSError) as exc:
            why = unwritable(exc)
            if why is None:
                raise
            self._writes.failed(why)
            raise StorageFull(self.data_dir, why) from None

    def _overlay(self, job_id: str) -> dict[str, Any]:
        """The columns of ``job_id`` that waiting records change."""
        with self._lock:
            return self._writes.job_overlay(job_id) if len(self._writes) else {}
