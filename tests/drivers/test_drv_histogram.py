"""The cycle-lateness histogram: percentiles and the cumulative (Prometheus) view agree with a
brute-force count of the recorded samples."""
from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.control import LATENESS_BOUNDS_US
from drivers.cycle.rt import Histogram


def _bin_value(us: int) -> int:
    return us if us < Histogram.FINE else min(Histogram.FINE + (us - Histogram.FINE) // 100 * 100,
                                               Histogram.FINE + Histogram.COARSE * 100)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(-5, 200_000), max_size=300))
def test_cumulative_counts_match_brute_force(samples):
    h = Histogram()
    for us in samples:
        h.add(us)
    le, count, total = h.cumulative(LATENESS_BOUNDS_US)
    assert count == len(samples) == h.count
    binned = [_bin_value(max(us, 0)) for us in samples]
    assert list(le) == [sum(1 for b in binned if b <= bound) for bound in LATENESS_BOUNDS_US]
    assert total == sum(binned)
    assert list(le) == sorted(le)


def test_percentiles_and_cumulative_are_consistent():
    h = Histogram()
    for us in range(1, 1001):           # 1..1000 µs, one each
        h.add(us)
    p50, p99 = h.percentiles((50.0, 99.0))
    le = dict(zip(LATENESS_BOUNDS_US, h.cumulative(LATENESS_BOUNDS_US)[0]))
    assert 495 <= p50 <= 505 and 985 <= p99 <= 1000
    assert le[100] == 100 and le[500] == 500 and le[1000] == 1000
