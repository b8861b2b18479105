"""Persistence of the service: SQLite in WAL mode inside the data directory.

Tables: ``plans`` (request, machine-config hash, summary, files directory), ``jobs`` (current
state, last completed layer, last cycle acknowledged by the drives), ``job_states`` (the state
history with timestamps and reasons), ``checkpoints`` (one row per finished layer, committed at
the layer boundary), ``faults`` and ``audit`` (every motion command: who, role, when, what,
result), ``recipes`` and ``recipe_versions`` (:mod:`app.storage.recipes`), ``brush_changes``
(:mod:`app.storage.production`).

One connection guarded by a lock: writes are small and rare (state changes, one checkpoint per
layer), so a single writer is simpler and safe across the API threads and the job runner thread.
``path=None`` gives an in-memory database (the ``moldclean run`` CLI keeps no history).

When the disk cannot take a write, the records of what happened (job states, checkpoints,
runs' ends, alarms, audit rows) wait in order in memory and are written once it can; anything
new (a plan, a job, a run) is refused with :class:`StorageFull` (:mod:`app.storage.writes`).
"""
from __future__ import annotations

import json
import os
import sqlite3
import threading
import time
import uuid
from collections.abc import Iterable
from pathlib import Path
from typing import Any, TypeAlias

from ..reasons import Reason
from .datadir import DB_NAME, FILE_MODE, StorageError, check_data_dir, corrupt_message, move_aside
from .production import ProductionTables
from .recipes import RecipeTables
from .schema import ALARM_STATES, SCHEMA, add_missing_columns
from .writes import Statement, StorageFull, Transactions, WriteQueue

__all__ = ["ALARM_STATES", "DB_NAME", "Storage", "StorageError", "StorageFull", "new_id"]

#: the parameters of one SQL statement
Params: TypeAlias = tuple[object, ...]


def new_id(prefix: str) -> str:
    """Short random id, e.g. ``p-3f9c0a1b2d4e``."""
    return f"{prefix}-{uuid.uuid4().hex[:12]}"


class Storage(Transactions, RecipeTables, ProductionTables):
    """The service's database. Every method is one transaction; thread-safe."""

    def __init__(self, path: str | Path | None) -> None:
        self.path = None if path is None else Path(path)
        target = ":memory:" if self.path is None else str(self.path)
        if self.path is not None and not self.path.exists():
            # created 0600 here, so sqlite's -wal and -shm (same mode as the db) are 0600 too
            os.close(os.open(self.path, os.O_CREAT | os.O_WRONLY, FILE_MODE))
        self._lock = threading.Lock()
        self._writes = WriteQueue()
        self._db = sqlite3.connect(target, check_same_thread=False, isolation_level=None)
        try:
            self._db.row_factory = sqlite3.Row
            if self.path is not None:
                os.chmod(self.path, FILE_MODE)
                self._db.execute("PRAGMA journal_mode=WAL")
                self._db.execute("PRAGMA synchronous=FULL")  # a checkpoint survives a power cut
                bad = [r[0] for r in self._db.execute("PRAGMA integrity_check").fetchall()]
                if bad != ["ok"]:
                    raise sqlite3.DatabaseError(f"integrity check: {bad[0]}")
            self._db.execute("PRAGMA foreign_keys=ON")
            self._db.executescript(SCHEMA)
            add_missing_columns(self._db)
            if self.path is not None:
                self.seed_recipes(new_id)
            if self.path is not None:
                for extra in ("-wal", "-shm"):
                    f = self.path.with_name(self.path.name + extra)
                    if f.exists():
                        os.chmod(f, FILE_MODE)
        except BaseException:
            self._db.close()
            raise

    @classmethod
    def in_dir(cls, data_dir: str | Path, fresh_start: bool = False) -> Storage:
        """Open the database of ``data_dir`` after :func:`check_data_dir` (which refuses to
        start over a missing, empty or corrupt database while plans or jobs exist)."""
        data_dir = check_data_dir(data_dir, fresh_start)
        db = data_dir / DB_NAME
        try:
            return cls(db)
        except sqlite3.DatabaseError as exc:
            if not fresh_start:
                raise StorageError(corrupt_message(db, exc)) from None
            move_aside(data_dir)
            return cls(db)

    def close(self) -> None:
        with self._lock:
            self._close_writes()
            self._db.close()

    # -- low level ----------------------------------------------------------------------------
    def _all(self, sql: str, args: Params = ()) -> list[dict[str, Any]]:
        with self._lock:
            return [dict(r) for r in self._db.execute(sql, args).fetchall()]

    def _one_locked(self, sql: str, args: Params) -> int:
        """The first column of the first row (lock held)."""
        return int(self._db.execute(sql, args).fetchone()[0])

    def _one(self, sql: str, args: Params = ()) -> dict[str, Any] | None:
        rows = self._all(sql, args)
        return rows[0] if rows else None

    # -- plans --------------------------------------------------------------------------------
    def add_plan(self, plan_id: str, request: dict, machine_hash: str, summary: dict,
                 files_dir: str, recipe: dict | None = None) -> None:
        """``recipe``: {id, name, version} of the recipe version it was planned from."""
        self._tx([("INSERT INTO plans (id, created_at, request_json, machine_hash, summary_json,"
                   " files_dir, recipe_json) VALUES (?,?,?,?,?,?,?)",
                   (plan_id, time.time(), json.dumps(request), machine_hash,
                    json.dumps(summary), str(files_dir),
                    None if recipe is None else json.dumps(recipe)))])

    def get_plan(self, plan_id: str) -> dict[str, Any] | None:
        row = self._one("SELECT * FROM plans WHERE id=? AND deleted_at IS NULL", (plan_id,))
        return None if row is None else _plan_row(row)

    def list_plans(self, limit: int = 100, offset: int = 0) -> list[dict[str, Any]]:
        rows = self._all("SELECT * FROM plans WHERE deleted_at IS NULL"
                         " ORDER BY created_at DESC, id LIMIT ? OFFSET ?", (limit, offset))
        return [_plan_row(r) for r in rows]

    def delete_plan(self, plan_id: str) -> None:
        """Remove a plan's record; one that jobs refer to stays, marked deleted (their history
        keeps its plan id), and is no longer listed or found."""
        self._tx([("UPDATE plans SET deleted_at=? WHERE id=? AND id IN"
                   " (SELECT plan_id FROM jobs)", (time.time(), plan_id)),
                  ("DELETE FROM plans WHERE id=? AND id NOT IN (SELECT plan_id FROM jobs)",
                   (plan_id,))])

    def plans_before(self, created_before: float) -> list[str]:
        """Ids of the (not deleted) plans created before ``created_before`` [unix s]."""
        return [r["id"] for r in self._all(
            "SELECT id FROM plans WHERE deleted_at IS NULL AND created_at < ? ORDER BY"
            " created_at", (created_before,))]

    def plan_in_use(self, plan_id: str, states: Iterable[str]) -> str | None:
        """Id of a job of ``plan_id`` in one of ``states`` (one that may still run it)."""
        st = list(states)
        row = self._one(f"SELECT id FROM jobs WHERE plan_id=? AND state IN"
                        f" ({','.join('?' * len(st))}) LIMIT 1", (plan_id, *st))
        return None if row is None else row["id"]

    # -- jobs ---------------------------------------------------------------------------------
    def add_job(self, job_id: str, plan_id: str, created_by: str, state: str,
                start_layer: int, reason: Reason | str = "") -> None:
        now = time.time()
        r = _reason_columns(reason)
        self._tx([
            ("INSERT INTO jobs (id, plan_id, created_at, updated_at, created_by, state, reason,"
             " reason_code, reason_args, start_layer, last_completed_layer)"
             " VALUES (?,?,?,?,?,?,?,?,?,?,?)",
             (job_id, plan_id, now, now, created_by, state, *r, start_layer, start_layer - 1)),
            ("INSERT INTO job_states (job_id, at, state, reason, reason_code, reason_args)"
             " VALUES (?,?,?,?,?,?)", (job_id, now, state, *r)),
        ])

    def set_job_state(self, job_id: str, state: str, reason: Reason | str = "",
                      stats: dict | None = None) -> float:
        """Record a state change (and optionally the final timing stats); returns its time."""
        now = time.time()
        r = _reason_columns(reason)
        stmts: list[Statement] = [("UPDATE jobs SET state=?, reason=?, reason_code=?, reason_args=?, updated_at=?"
                  " WHERE id=?", (state, *r, now, job_id)),
                 ("INSERT INTO job_states (job_id, at, state, reason, reason_code, reason_args)"
                  " VALUES (?,?,?,?,?,?)", (job_id, now, state, *r))]
        seen: dict[str, Any] = {"state": state, "reason": r[0], "reason_code": r[1],
                                "reason_args": r[2], "updated_at": now}
        if stats is not None:
            stmts.append(("UPDATE jobs SET stats_json=? WHERE id=?",
                          (json.dumps(stats), job_id)))
            seen["stats_json"] = json.dumps(stats)
        self._tx(stmts, keep=True, jobs={job_id: seen})
        return now

    def checkpoint(self, job_id: str, layer: int, cycle: int) -> None:
        """Commit that ``layer`` is done and the drives acknowledged plan cycle ``cycle``."""
        now = time.time()
        self._tx([
            ("INSERT OR IGNORE INTO checkpoints VALUES (?,?,?,?)", (job_id, layer, cycle, now)),
            ("UPDATE jobs SET last_completed_layer=MAX(last_completed_layer, ?),"
             " last_cycle_acked=MAX(last_cycle_acked, ?), updated_at=? WHERE id=?",
             (layer, cycle, now, job_id)),
        ], keep=True, jobs={job_id: {"last_completed_layer": layer, "last_cycle_acked": cycle}})

    def set_last_cycle(self, job_id: str, cycle: int) -> None:
        self._tx([("UPDATE jobs SET last_cycle_acked=MAX(last_cycle_acked, ?) WHERE id=?",
                   (cycle, job_id))], keep=True, jobs={job_id: {"last_cycle_acked": cycle}})

    def start_run(self, job_id: str, start_layer: int, plan_first_cycle: int,
                  prefix_cycles: int) -> int:
        """Record one streaming run of a job (the first, or a resume); returns its number."""
        with self._lock:
            row = self._db.execute("SELECT COALESCE(MAX(run), -1) + 1 FROM job_runs WHERE job_id=?",
                                   (job_id,)).fetchone()
        run = int(row[0])
        self._tx([("INSERT INTO job_runs (job_id, run, start_layer, plan_first_cycle,"
                   " prefix_cycles, started_at) VALUES (?,?,?,?,?,?)",
                   (job_id, run, start_layer, plan_first_cycle, prefix_cycles, time.time()))])
        return run

    def end_run(self, job_id: str, run: int, result: str, cycles_acked: int) -> None:
        self._tx([("UPDATE job_runs SET ended_at=?, result=?, cycles_acked=? WHERE job_id=? AND run=?",
                   (time.time(), result, cycles_acked, job_id, run))], keep=True)

    def close_open_runs(self, result: str) -> int:
        """Close the runs a dead process left open (``ended_at`` NULL): ended at the job's last
        recorded update, with its last acknowledged cycle. Call at start, before any job runs;
        returns how many were closed."""
        with self._lock:
            n = self._db.execute("SELECT COUNT(*) FROM job_runs WHERE ended_at IS NULL"
                                 ).fetchone()[0]
        if n:
            self._tx([("UPDATE job_runs SET ended_at=(SELECT MAX(updated_at, job_runs.started_at)"
                       " FROM jobs WHERE jobs.id=job_runs.job_id), result=?, cycles_acked="
                       "(SELECT last_cycle_acked FROM jobs WHERE jobs.id=job_runs.job_id)"
                       " WHERE ended_at IS NULL", (result,))])
        return int(n)

    def job_runs(self, job_id: str) -> list[dict[str, Any]]:
        return self._all("SELECT run, start_layer, plan_first_cycle, prefix_cycles, started_at,"
                         " ended_at, result, cycles_acked FROM job_runs WHERE job_id=? ORDER BY run",
                         (job_id,))

    def get_job(self, job_id: str) -> dict[str, Any] | None:
        row = self._one(f"{_JOBS} WHERE jobs.id=?", (job_id,))
        return None if row is None else _job_row({**row, **self._overlay(job_id)})

    def list_jobs(self, limit: int = 100, offset: int = 0,
                  states: Iterable[str] | None = None) -> list[dict[str, Any]]:
        if states is None:
            rows = self._all(f"{_JOBS} ORDER BY jobs.created_at DESC, jobs.id LIMIT ? OFFSET ?",
                             (limit, offset))
        else:
            st = list(states)
            marks = ",".join("?" * len(st))
            rows = self._all(f"{_JOBS} WHERE jobs.state IN ({marks})"
                             " ORDER BY jobs.created_at DESC LIMIT ? OFFSET ?", (*st, limit, offset))
        return [_job_row({**r, **self._overlay(r["id"])}) for r in rows]

    def job_history(self, job_id: str) -> list[dict[str, Any]]:
        rows = self._all("SELECT at, state, reason, reason_code, reason_args FROM job_states"
                         " WHERE job_id=? ORDER BY id", (job_id,))
        for r in rows:
            r["reason_args"] = json.loads(r["reason_args"] or "{}")
        return rows

    def add_override(self, job_id: str, by: str, percent: float,
                     effective_percent: float | None) -> None:
        """Record a feed override change of a job (``percent`` asked, what the path allowed)."""
        self._tx([("INSERT INTO job_overrides (job_id, at, by, percent, effective_percent)"
                   " VALUES (?,?,?,?,?)", (job_id, time.time(), by, percent, effective_percent))])

    def job_overrides(self, job_id: str) -> list[dict[str, Any]]:
        """The job's feed override changes, oldest first: at, by, percent, effective_percent."""
        return self._all("SELECT at, by, percent, effective_percent FROM job_overrides"
                         " WHERE job_id=? ORDER BY id", (job_id,))

    def job_checkpoints(self, job_id: str) -> list[dict[str, Any]]:
        return self._all("SELECT layer, cycle, at FROM checkpoints WHERE job_id=? ORDER BY layer",
                         (job_id,))

    def count_jobs_by_state(self) -> dict[str, int]:
        return {r["state"]: r["n"] for r in
                self._all("SELECT state, COUNT(*) AS n FROM jobs GROUP BY state")}

    # -- faults (the alarms) and audit -------------------------------------------------------
    def add_fault(self, code: str, message: Reason | str, job_id: str | None = None,
                  detail: dict | None = None, *, active: bool = True) -> None:
        """Record an alarm. ``active``: its condition persists until :meth:`clear_faults`;
        otherwise it was momentary and is cleared (still unacknowledged) when recorded."""
        now = time.time()
        self._tx([("INSERT INTO faults (at, job_id, code, message, message_code, message_args,"
                   " detail_json, cleared_at) VALUES (?,?,?,?,?,?,?,?)",
                   (now, job_id, code, *_reason_columns(message),
                    json.dumps(detail or {}, default=str), None if active else now))], keep=True)

    def clear_faults(self, codes: Iterable[str]) -> int:
        """The condition of every active alarm with one of ``codes`` is gone (the drives were
        reset): they become cleared. Returns how many."""
        codes = list(codes)
        marks = ",".join("?" * len(codes))
        sql = f"UPDATE faults SET cleared_at=? WHERE cleared_at IS NULL AND code IN ({marks})"
        with self._lock:
            n = self._one_locked(f"SELECT COUNT(*) AS n FROM faults WHERE cleared_at IS NULL"
                                 f" AND code IN ({marks})", tuple(codes))
        self._tx([(sql, (time.time(), *codes))], keep=True)
        return n

    def acknowledge_faults(self, who: str, ids: Iterable[int] | None = None) -> list[int]:
        """Acknowledge the unacknowledged alarms ``ids`` (None: all of them) as ``who``;
        returns the ids acknowledged now (an alarm already acknowledged is left as it was)."""
        sql = "UPDATE faults SET acked_at=?, acked_by=? WHERE acked_at IS NULL"
        args: Params = (time.time(), who)
        if ids is not None:
            want = [int(i) for i in ids]
            sql += f" AND id IN ({','.join('?' * len(want)) or 'NULL'})"
            args += tuple(want)
        with self._lock:  # one statement: atomic on its own
            return sorted(r[0] for r in self._now(
                lambda: self._db.execute(sql + " RETURNING id", args).fetchall()))

    def list_faults(self, limit: int = 100, offset: int = 0,
                    states: Iterable[str] | None = None) -> list[dict[str, Any]]:
        """Alarms newest first, each with its ISA-18.2 ``state``; ``states`` filters."""
        where = ""
        if states is not None:
            wanted = set(states)
            where = " WHERE " + (" OR ".join(
                f"(cleared_at IS {'' if active else 'NOT '}NULL AND acked_at IS {'NOT ' if acked else ''}NULL)"
                for (active, acked), name in ALARM_STATES.items() if name in wanted) or "0")
        rows = self._all(f"SELECT * FROM faults{where} ORDER BY id DESC LIMIT ? OFFSET ?",
                         (limit, offset))
        for r in rows:
            r["detail"] = json.loads(r.pop("detail_json"))
            r["message_args"] = json.loads(r["message_args"] or "{}")
            r["state"] = ALARM_STATES[(r["cleared_at"] is None, r["acked_at"] is not None)]
        return rows

    def alarm_counts(self) -> dict[str, int]:
        """``unacknowledged`` and ``active`` alarms, and the ``total`` recorded."""
        row = self._one("SELECT COUNT(*) AS total, SUM(acked_at IS NULL) AS unack,"
                        " SUM(cleared_at IS NULL) AS active FROM faults") or {}
        return {"unacknowledged": int(row.get("unack") or 0), "active": int(row.get("active") or 0),
                "total": int(row.get("total") or 0)}

    def audit(self, who: str, role: str, action: str, target: str, params: dict | None,
              result: str, detail: str = "") -> None:
        self._tx([("INSERT INTO audit (at, who, role, action, target, params_json, result, detail)"
                   " VALUES (?,?,?,?,?,?,?,?)",
                   (time.time(), who, role, action, target, json.dumps(params or {}, default=str),
                    result, detail))], keep=True)

    def list_audit(self, limit: int = 100) -> list[dict[str, Any]]:
        rows = self._all("SELECT * FROM audit ORDER BY id DESC LIMIT ?", (limit,))
        for r in rows:
            r["params"] = json.loads(r.pop("params_json"))
        return rows


def _plan_row(row: dict) -> dict:
    row.pop("deleted_at", None)
    recipe = row.pop("recipe_json", None)
    if recipe:
        row["recipe"] = json.loads(recipe)
    row["request"] = json.loads(row.pop("request_json"))
    row["summary"] = json.loads(row.pop("summary_json"))
    return row


#: a job's row with the recipe its plan was made from
_JOBS = ("SELECT jobs.*, plans.recipe_json AS plan_recipe FROM jobs"
         " LEFT JOIN plans ON plans.id = jobs.plan_id")


def _job_row(row: dict) -> dict:
    recipe = row.pop("plan_recipe", None)
    if recipe:
        row["recipe"] = json.loads(recipe)
    row["stats"] = json.loads(row.pop("stats_json"))
    row["reason_args"] = json.loads(row["reason_args"] or "{}")
    return row


def _reason_columns(reason: Reason | str) -> tuple[str, str, str]:
    """(text, code, args as JSON) of a reason; a plain text has no code."""
    if isinstance(reason, Reason):
        return reason.text, reason.code, json.dumps(reason.args, default=str)
    return str(reason), "", "{}"
