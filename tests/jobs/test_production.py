"""The shift report from rows made by hand: shifts in local time (the night shift past
midnight belongs to the day it began), a mold counted in the shift it completed in under its
recipe version, cycle time from first running to completed, state time cut at the shifts'
ends, faults, days, and the brush's life since its change."""
from __future__ import annotations

import datetime as dt

import pytest

from app.jobs.production import brush_life, make_report, shift_windows

STARTS = ["06:00", "14:00", "22:00"]
DAY = dt.date(2026, 3, 10)


def at(day: dt.date, hh: int, mm: int = 0, extra_days: int = 0) -> float:
    return dt.datetime.combine(day + dt.timedelta(days=extra_days), dt.time(hh, mm)).timestamp()


def test_the_night_shift_runs_past_midnight_and_belongs_to_the_day_it_began():
    now = at(DAY, 3, extra_days=1)                     # 03:00 the next morning
    windows = shift_windows(now, 1, STARTS)
    assert [(w["day"], w["shift"]) for w in windows] == [("2026-03-10", 3)]
    assert windows[0]["start"] == at(DAY, 22) and windows[0]["end"] == at(DAY, 6, extra_days=1)
    two = shift_windows(at(DAY, 15), 2, STARTS)
    assert [(w["day"], w["shift"]) for w in two] == [
        ("2026-03-09", 1), ("2026-03-09", 2), ("2026-03-09", 3), ("2026-03-10", 1),
        ("2026-03-10", 2)]


def _states(job: str, *pairs: tuple[float, str]) -> list[dict]:
    return [{"job_id": job, "at": t, "state": s} for t, s in pairs]


def test_molds_cycle_times_state_time_and_faults_per_shift_and_day():
    r1 = {"id": "r-1", "name": "Plum", "version": 2}
    rows = {
        "jobs": [{"id": "j-a", "recipe": r1}, {"id": "j-b", "recipe": r1},
                 {"id": "j-c", "recipe": None}],
        "states": (
            _states("j-a", (at(DAY, 7), "starting"), (at(DAY, 7, 1), "running"),
                    (at(DAY, 7, 31), "completed"))
            # runs across the 14:00 change, held for 10 min, completes in shift 2
            + _states("j-b", (at(DAY, 13, 40), "starting"), (at(DAY, 13, 41), "running"),
                      (at(DAY, 13, 51), "held"), (at(DAY, 14, 1), "running"),
                      (at(DAY, 14, 21), "completed"))
            + _states("j-c", (at(DAY, 15), "starting"), (at(DAY, 15, 1), "running"),
                      (at(DAY, 15, 6), "faulted"))),
        "faults": [{"at": at(DAY, 15, 6), "job_id": "j-c", "code": "drive_fault"}],
        "layers": []}
    rep = make_report(rows, now=at(DAY, 16), days=1, shift_starts=STARTS)
    one, two = rep["shifts"]
    assert (one["shift"], one["molds"], two["molds"]) == (1, 1, 1)
    assert one["recipes"] == [{"recipe": r1, "molds": 1, "mean_cycle_s": 1800.0,
                               "worst_cycle_s": 1800.0, "cycle_s": [1800.0]}]
    assert two["recipes"][0]["cycle_s"] == [40 * 60.0]          # held time included
    # j-b: 19 min of its running and its held time before 14:00, the rest after
    assert one["state_s"]["running"] == pytest.approx(30 * 60 + 10 * 60)
    assert one["state_s"]["held"] == pytest.approx(9 * 60)
    assert two["state_s"]["held"] == pytest.approx(60)
    assert two["state_s"]["running"] == pytest.approx(20 * 60 + 5 * 60)
    assert "faulted" not in two["state_s"]                    # an open fault is no duration
    assert (one["faults"], two["faults"]) == (0, 1)
    (day,) = rep["days"]
    assert day["molds"] == 2 and day["faults"] == 1
    assert day["recipes"][0]["molds"] == 2 and day["recipes"][0]["worst_cycle_s"] == 2400.0


def test_the_brush_counts_the_layers_since_its_change():
    layers = [{"job_id": "j", "layer": k, "at": 100.0 + k, "path_length_mm": 3000.0,
               "duration_s": 1800.0} for k in range(4)]
    life = brush_life(layers, {"at": 101.5, "diameter_mm": 79.0, "by": "op"}, 1.0)
    assert life["layers"] == 2 and life["hours"] == 1.0 and life["contact_m"] == 6.0
    assert life["replace_due"] is True and life["diameter_mm"] == 79.0
    assert brush_life(layers, None, 10.0)["hours"] == 2.0
