"""The service database's tables (SQLite), the columns added since their first release, and
the alarm states a fault row is in."""
from __future__ import annotations

import sqlite3

SCHEMA = """
CREATE TABLE IF NOT EXISTS plans (
    id TEXT PRIMARY KEY,
    created_at REAL NOT NULL,
    request_json TEXT NOT NULL,
    machine_hash TEXT NOT NULL,
    summary_json TEXT NOT NULL,
    files_dir TEXT NOT NULL,
    deleted_at REAL
);
CREATE TABLE IF NOT EXISTS jobs (
    id TEXT PRIMARY KEY,
    plan_id TEXT NOT NULL REFERENCES plans(id),
    created_at REAL NOT NULL,
    updated_at REAL NOT NULL,
    created_by TEXT NOT NULL,
    state TEXT NOT NULL,
    reason TEXT NOT NULL DEFAULT '',
    reason_code TEXT NOT NULL DEFAULT '',
    reason_args TEXT NOT NULL DEFAULT '{}',
    start_layer INTEGER NOT NULL DEFAULT 0,
    last_completed_layer INTEGER NOT NULL DEFAULT -1,
    last_cycle_acked INTEGER NOT NULL DEFAULT -1,
    stats_json TEXT NOT NULL DEFAULT '{}'
);
CREATE TABLE IF NOT EXISTS job_states (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    job_id TEXT NOT NULL REFERENCES jobs(id),
    at REAL NOT NULL,
    state TEXT NOT NULL,
    reason TEXT NOT NULL DEFAULT '',
    reason_code TEXT NOT NULL DEFAULT '',
    reason_args TEXT NOT NULL DEFAULT '{}'
);
CREATE TABLE IF NOT EXISTS checkpoints (
    job_id TEXT NOT NULL REFERENCES jobs(id),
    layer INTEGER NOT NULL,
    cycle INTEGER NOT NULL,
    at REAL NOT NULL,
    PRIMARY KEY (job_id, layer)
);
CREATE TABLE IF NOT EXISTS job_runs (
    job_id TEXT NOT NULL REFERENCES jobs(id),
    run INTEGER NOT NULL,
    start_layer INTEGER NOT NULL,
    plan_first_cycle INTEGER NOT NULL,
    prefix_cycles INTEGER NOT NULL,
    started_at REAL NOT NULL,
    ended_at REAL,
    result TEXT NOT NULL DEFAULT '',
    cycles_acked INTEGER NOT NULL DEFAULT -1,
    PRIMARY KEY (job_id, run)
);
CREATE TABLE IF NOT EXISTS faults (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    at REAL NOT NULL,
    job_id TEXT,
    code TEXT NOT NULL,
    message TEXT NOT NULL,
    message_code TEXT NOT NULL DEFAULT '',
    message_args TEXT NOT NULL DEFAULT '{}',
    detail_json TEXT NOT NULL DEFAULT '{}',
    cleared_at REAL,
    acked_at REAL,
    acked_by TEXT
);
CREATE TABLE IF NOT EXISTS audit (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    at REAL NOT NULL,
    who TEXT NOT NULL,
    role TEXT NOT NULL,
    action TEXT NOT NULL,
    target TEXT NOT NULL DEFAULT '',
    params_json TEXT NOT NULL DEFAULT '{}',
    result TEXT NOT NULL,
    detail TEXT NOT NULL DEFAULT ''
);
CREATE TABLE IF NOT EXISTS recipes (
    id TEXT PRIMARY KEY,
    name TEXT NOT NULL,
    created_at REAL NOT NULL,
    deleted_at REAL
);
CREATE TABLE IF NOT EXISTS recipe_versions (
    recipe_id TEXT NOT NULL REFERENCES recipes(id),
    version INTEGER NOT NULL,
    at REAL NOT NULL,
    by TEXT NOT NULL,
    name TEXT NOT NULL,
    note TEXT NOT NULL DEFAULT '',
    request_json TEXT NOT NULL,
    PRIMARY KEY (recipe_id, version)
);
CREATE TABLE IF NOT EXISTS brush_changes (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    at REAL NOT NULL,
    by TEXT NOT NULL,
    diameter_mm REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS placement_points (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    at REAL NOT NULL,
    by TEXT NOT NULL,
    kind TEXT NOT NULL,
    x_mm REAL NOT NULL,
    y_mm REAL NOT NULL,
    z_mm REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS job_overrides (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    job_id TEXT NOT NULL REFERENCES jobs(id),
    at REAL NOT NULL,
    by TEXT NOT NULL,
    percent REAL NOT NULL,
    effective_percent REAL
);
CREATE INDEX IF NOT EXISTS job_states_job ON job_states(job_id, id);
CREATE INDEX IF NOT EXISTS job_overrides_job ON job_overrides(job_id, id);
CREATE UNIQUE INDEX IF NOT EXISTS recipes_name ON recipes(name) WHERE deleted_at IS NULL;
"""


#: columns added after a table's first release: (table, column, type); a database made before
#: gets them on open
_LATER_COLUMNS = (("plans", "deleted_at", "REAL"), ("faults", "cleared_at", "REAL"),
                  ("faults", "acked_at", "REAL"), ("faults", "acked_by", "TEXT"),
                  ("jobs", "reason_code", "TEXT NOT NULL DEFAULT ''"),
                  ("jobs", "reason_args", "TEXT NOT NULL DEFAULT '{}'"),
                  ("job_states", "reason_code", "TEXT NOT NULL DEFAULT ''"),
                  ("job_states", "reason_args", "TEXT NOT NULL DEFAULT '{}'"),
                  ("faults", "message_code", "TEXT NOT NULL DEFAULT ''"),
                  ("faults", "message_args", "TEXT NOT NULL DEFAULT '{}'"),
                  ("plans", "recipe_json", "TEXT"))

#: the alarm states of ISA-18.2, from the fault's two facts: is its condition still present
#: (not cleared), has an operator acknowledged it
ALARM_STATES = {(True, False): "active_unacknowledged", (True, True): "active_acknowledged",
                (False, False): "cleared_unacknowledged", (False, True): "normal"}


def add_missing_columns(db: sqlite3.Connection) -> None:
    for table, column, kind in _LATER_COLUMNS:
        if column not in {r[1] for r in db.execute(f"PRAGMA table_info({table})")}:
            db.execute(f"ALTER TABLE {table} ADD COLUMN {column} {kind}")
