"""Named mold recipes in the service database: a recipe is a name and its versions, each the
plan request it stands for, a note, who saved it and when.

An edit never changes a version: it adds the next one, so a plan (and the jobs that run it)
keeps the version it was made from (``plans.recipe_json``: id, name, version). Deleting a
recipe hides it from the list; its versions stay for the plans that name them. Names are
unique among the recipes not deleted. A database that has never had a recipe gets
:data:`SEEDS`, the console's three shapes, once: a recipe deleted later is not brought back.
"""
from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, Any

from .writes import Statement, StorageFull

log = logging.getLogger(__name__)

#: the recipes a fresh database starts with: (name, note, plan request)
SEEDS: tuple[tuple[str, str, dict[str, Any]], ...] = (
    ("Plum blossom 6 × 500", "the paper's mold; the README's quick tour",
     {"mold": {"shape": "plum_blossom", "petals": 6, "r0_mm": 500, "amplitude_mm": 50,
               "phase_deg": 0, "height_mm": 300, "taper_mm": 0, "center_mm": [1000, 900],
               "rim_z_mm": 500},
      "cleaning": {"brush_diameter_mm": 80, "press_mm": 0, "layer_pitch_mm": 60,
                   "interpolation": "improved_bspline", "waypoints_per_layer": 120,
                   "feed_mm_s": 200, "direction": "alternate"}}),
    ("Round 900", "tapered 10 mm",
     {"mold": {"shape": "round", "r0_mm": 450, "height_mm": 300, "taper_mm": 10,
               "center_mm": [1000, 900], "rim_z_mm": 500},
      "cleaning": {"brush_diameter_mm": 80, "press_mm": 0, "layer_pitch_mm": 60,
                   "interpolation": "improved_bspline", "waypoints_per_layer": 120,
                   "feed_mm_s": 200, "direction": "alternate"}}),
    ("Rectangle 900 × 700", "corners of 120 mm",
     {"mold": {"shape": "rounded_rectangle", "width_mm": 900, "depth_mm": 700,
               "corner_radius_mm": 120, "height_mm": 300, "taper_mm": 0,
               "center_mm": [1000, 900], "rim_z_mm": 500},
      "cleaning": {"brush_diameter_mm": 80, "press_mm": 0, "layer_pitch_mm": 60,
                   "interpolation": "improved_bspline", "waypoints_per_layer": 120,
                   "feed_mm_s": 200, "direction": "alternate"}}),
)


class RecipeTables:
    """The recipe methods of :class:`~app.storage.database.Storage` (its transactions and
    reads: ``_tx``, ``_all``, ``_one``)."""

    if TYPE_CHECKING:  # the Storage's own (no stub at run time: nothing to shadow them)
        def _tx(self, statements: Iterable[Statement], *, keep: bool = False) -> bool: ...
        def _all(self, sql: str, args: tuple[object, ...] = ()) -> list[dict[str, Any]]: ...
        def _one(self, sql: str, args: tuple[object, ...] = ()) -> dict[str, Any] | None: ...

    def seed_recipes(self, new_id: Callable[[str], str]) -> int:
        """Add :data:`SEEDS` if the database has never had a recipe; returns how many. A disk
        that cannot take them does not stop the service: they are added at a later start."""
        if self._one("SELECT id FROM recipes LIMIT 1") is not None:
            return 0
        try:
            for name, note, request in SEEDS:
                self.add_recipe(new_id("r"), name, note, request, "seed")
        except StorageFull:
            log.warning("the seed recipes wait for a disk that can take them")
            return 0
        return len(SEEDS)

    def add_recipe(self, recipe_id: str, name: str, note: str, request: dict,
                   who: str) -> dict[str, Any]:
        now = time.time()
        self._tx([("INSERT INTO recipes (id, name, created_at) VALUES (?,?,?)",
                   (recipe_id, name, now)),
                  ("INSERT INTO recipe_versions (recipe_id, version, at, by, name, note,"
                   " request_json) VALUES (?,1,?,?,?,?,?)",
                   (recipe_id, now, who, name, note, json.dumps(request)))])
        return self.get_recipe(recipe_id) or {}

    def add_recipe_version(self, recipe_id: str, name: str, note: str, request: dict,
                           who: str) -> dict[str, Any]:
        """The next version of a recipe (its name may change with it)."""
        now = time.time()
        self._tx([("INSERT INTO recipe_versions (recipe_id, version, at, by, name, note,"
                   " request_json) SELECT ?, COALESCE(MAX(version), 0) + 1, ?, ?, ?, ?, ?"
                   " FROM recipe_versions WHERE recipe_id=?",
                   (recipe_id, now, who, name, note, json.dumps(request), recipe_id)),
                  ("UPDATE recipes SET name=? WHERE id=?", (name, recipe_id))])
        return self.get_recipe(recipe_id) or {}

    def get_recipe(self, recipe_id: str, version: int | None = None,
                   deleted: bool = False) -> dict[str, Any] | None:
        """A recipe at ``version`` (default: its latest) with the list of its versions; None
        if there is none (or it is deleted, unless ``deleted``)."""
        head = self._one("SELECT * FROM recipes WHERE id=?", (recipe_id,))
        if head is None or (head["deleted_at"] is not None and not deleted):
            return None
        versions = self._all("SELECT version, at, by, name, note FROM recipe_versions"
                             " WHERE recipe_id=? ORDER BY version", (recipe_id,))
        want = versions[-1]["version"] if version is None else int(version)
        row = self._one("SELECT * FROM recipe_versions WHERE recipe_id=? AND version=?",
                        (recipe_id, want))
        if row is None:
            return None
        return {"id": recipe_id, "name": row["name"], "note": row["note"],
                "version": row["version"], "latest": versions[-1]["version"],
                "created_at": head["created_at"], "updated_at": versions[-1]["at"],
                "by": row["by"], "request": json.loads(row["request_json"]),
                "versions": versions}

    def list_recipes(self) -> list[dict[str, Any]]:
        """Every recipe not deleted at its latest version, by name."""
        rows = self._all(
            "SELECT r.id, v.name, v.note, v.version, v.at AS updated_at, v.by, v.request_json"
            " FROM recipes r JOIN recipe_versions v ON v.recipe_id = r.id AND v.version ="
            " (SELECT MAX(version) FROM recipe_versions WHERE recipe_id = r.id)"
            " WHERE r.deleted_at IS NULL ORDER BY v.name COLLATE NOCASE, r.id")
        for r in rows:
            r["shape"] = (json.loads(r.pop("request_json")).get("mold") or {}).get("shape")
        return rows

    def recipe_named(self, name: str) -> str | None:
        """The id of the recipe (not deleted) with this name, if any."""
        row = self._one("SELECT id FROM recipes WHERE name=? AND deleted_at IS NULL", (name,))
        return None if row is None else str(row["id"])

    def delete_recipe(self, recipe_id: str) -> None:
        self._tx([("UPDATE recipes SET deleted_at=? WHERE id=?", (time.time(), recipe_id))])
