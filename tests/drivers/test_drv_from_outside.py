"""An axis that stands outside its soft limits (a reference that put it there): a stream may bring
it back with ``from_outside``, never take it further out; without it every target outside the
range is refused, as always."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from drv_support import START, make_config, running

from drivers.errors import StreamRefused


@pytest.fixture
def outside(can_channel):
    """X (node 1) starts at 1000 counts; its range is 2000..5000."""
    cfg = make_config(*can_channel)
    x = dataclasses.replace(cfg.axes[0], min_counts=2000, max_counts=5000)
    return dataclasses.replace(cfg, axes=(x,) + cfg.axes[1:])


def _to(start: np.ndarray, x_end: int, n: int = 60) -> np.ndarray:
    rows = np.repeat(start[None, :], n, axis=0)
    rows[:, 0] = np.rint(np.linspace(start[0], x_end, n)).astype(np.int64)
    return rows


def test_back_into_the_range_only_with_from_outside(outside):
    with running(outside) as (_, ds):
        here = ds.actual_positions()
        assert here[0] == START[1] == 1000
        with pytest.raises(StreamRefused, match=r"outside soft limits \[2000, 5000\]"):
            ds.start_stream(_to(here, 2500))
        with pytest.raises(StreamRefused, match=r"outside soft limits \[1000, 5000\]"):
            ds.start_stream(_to(here, 900), from_outside=True)  # further out: refused
        h = ds.start_stream(_to(here, 2500), from_outside=True)
        assert h.wait(30).reason == "completed"
        assert ds.cycler.wait_for(lambda: ds.actual_positions()[0] == 2500, 5)
