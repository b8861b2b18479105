"""The one way a flood is reported: the first occurrence at once, then at most one report per
interval carrying every occurrence since the last — nothing is lost from the count."""
from __future__ import annotations

from app.tally import Tally


def test_the_first_is_reported_at_once_then_one_report_per_interval_with_the_count():
    t = Tally(every_s=30.0)
    assert t.add(now=100.0) == 1
    assert [t.add(now=100.0 + k) for k in range(1, 30)] == [0] * 29
    assert t.add(now=130.0) == 30            # the 29 held back and this one
    assert t.add(now=131.0) == 0 and t.count == 1


def test_a_batch_counts_as_its_size_and_a_quiet_spell_reports_the_next_at_once():
    t = Tally(every_s=10.0)
    assert t.add(5, now=0.0) == 5
    assert t.add(3, now=1.0) == 0
    assert t.add(now=500.0) == 4

