"""A stream's snapshot counts its own missed cycles, not the motion process's running total
(the service adds the per-job figures up for /metrics and shows them per job)."""
from __future__ import annotations

import numpy as np
from drv_support import running


def test_a_stream_does_not_report_misses_from_before_it_began(config):
    with running(config) as (sim, ds):
        start = np.asarray(ds.actual_positions(), dtype=np.int64)
        hold_still = np.repeat(start[None, :], 20, axis=0)
        ds.start_stream(hold_still).wait(30)
        ds.cycler.deadline_misses += 7          # misses the cycle thread had before this stream
        handle = ds.start_stream(hold_still)
        assert handle.wait(30).reason == "completed"
        own = handle.snapshot().deadline_misses
        assert 0 <= own <= ds.cycler.deadline_misses - 7
