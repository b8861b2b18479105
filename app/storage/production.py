"""What the shift reports read from the service database, the brush changes, and the touch
points taught for a mold's placement (``placement_points``: kind ``wall`` or ``rim``, the
brush centre in machine mm).

``brush_changes`` holds each change of the brush: when, who, and the diameter measured on the
new brush. The reads gather, for a time window, the jobs touched in it with their state
history and the recipe of their plan, the faults raised in it, and the layers finished (each
with its plan's contour length and time) — :mod:`app.jobs.production` makes the report.
"""
from __future__ import annotations

import json
import time
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

from .writes import Statement


class ProductionTables:
    """The production and brush methods of :class:`~app.storage.database.Storage`."""

    if TYPE_CHECKING:  # the Storage's own (no stub at run time: nothing to shadow them)
        def _tx(self, statements: Iterable[Statement], *, keep: bool = False) -> bool: ...
        def _all(self, sql: str, args: tuple[object, ...] = ()) -> list[dict[str, Any]]: ...
        def _one(self, sql: str, args: tuple[object, ...] = ()) -> dict[str, Any] | None: ...

    def add_brush_change(self, diameter_mm: float, who: str) -> dict[str, Any]:
        now = time.time()
        self._tx([("INSERT INTO brush_changes (at, by, diameter_mm) VALUES (?,?,?)",
                   (now, who, float(diameter_mm)))])
        return {"at": now, "by": who, "diameter_mm": float(diameter_mm)}

    def brush_changes(self, limit: int = 20) -> list[dict[str, Any]]:
        """The latest changes first."""
        return self._all("SELECT at, by, diameter_mm FROM brush_changes ORDER BY id DESC"
                         " LIMIT ?", (limit,))

    def add_touch(self, kind: str, xyz_mm: tuple[float, float, float], who: str) -> dict[str, Any]:
        now = time.time()
        self._tx([("INSERT INTO placement_points (at, by, kind, x_mm, y_mm, z_mm)"
                   " VALUES (?,?,?,?,?,?)", (now, who, kind, *map(float, xyz_mm)))])
        return self.touches()[-1]

    def touches(self) -> list[dict[str, Any]]:
        """The touch points in the order they were taught."""
        return self._all("SELECT id, at, by, kind, x_mm, y_mm, z_mm FROM placement_points"
                         " ORDER BY id")

    def clear_touches(self) -> None:
        self._tx([("DELETE FROM placement_points", ())])

    def finished_layers(self, since: float) -> list[dict[str, Any]]:
        """The contour layers finished since ``since``: job, layer, at, and the plan's
        ``path_length_mm`` and ``duration_s`` of that layer (each plan's summary read once)."""
        done = self._all("SELECT c.job_id, c.layer, c.at, j.plan_id FROM checkpoints c"
                         " JOIN jobs j ON j.id = c.job_id WHERE c.at >= ?", (since,))
        per_plan: dict[str, list[dict[str, Any]]] = {}
        for pid in {row["plan_id"] for row in done}:
            got = self._one("SELECT summary_json FROM plans WHERE id=?", (pid,))
            per_plan[pid] = (json.loads(got["summary_json"]).get("layers") or []) if got else []
        out = []
        for row in done:
            per = per_plan[row.pop("plan_id")]
            lay = per[row["layer"]] if 0 <= row["layer"] < len(per) else {}
            out.append({**row, "path_length_mm": float(lay.get("path_length_mm", 0.0)),
                        "duration_s": float(lay.get("duration_s", 0.0))})
        return out

    def production_rows(self, since: float,
                        active: Iterable[str] = ()) -> dict[str, list[dict[str, Any]]]:
        """Everything a report of the window from ``since`` needs: ``jobs`` (touched since, or
        in one of the ``active`` states however long ago they began, with ``recipe`` of their
        plan), ``states`` (their whole state history), ``faults``
        (raised since) and ``layers`` (finished since: job, layer, at, and the plan's
        ``path_length_mm`` and ``duration_s`` of that layer)."""
        active = tuple(active) or ("",)
        jobs = self._all("SELECT jobs.id, jobs.plan_id, jobs.state, jobs.created_at,"
                         " plans.recipe_json FROM jobs LEFT JOIN plans ON plans.id = jobs.plan_id"
                         " WHERE jobs.updated_at >= ? OR jobs.created_at >= ? OR jobs.state IN"
                         f" ({','.join('?' * len(active))})", (since, since, *active))
        for j in jobs:
            recipe = j.pop("recipe_json", None)
            j["recipe"] = json.loads(recipe) if recipe else None
        ids = [j["id"] for j in jobs]
        states: list[dict[str, Any]] = []
        for k in range(0, len(ids), 500):
            part = ids[k:k + 500]
            marks = ",".join("?" * len(part))
            states += self._all(f"SELECT job_id, at, state FROM job_states WHERE job_id IN"
                                f" ({marks}) ORDER BY job_id, id", tuple(part))
        faults = self._all("SELECT at, job_id, code FROM faults WHERE at >= ?", (since,))
        return {"jobs": jobs, "states": states, "faults": faults,
                "layers": self.finished_layers(since)}
