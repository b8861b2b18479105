"""Fixtures for the drive-layer tests.

Bus selection (the HIL harness sets these to run the same tests on real SocketCAN):
  MOLDCLEAN_CAN_INTERFACE (default "virtual"), MOLDCLEAN_CAN_CHANNEL (default: a unique
  in-process channel per test), MOLDCLEAN_TEST_CYCLE_S (default 0.004).
"""
from __future__ import annotations

import multiprocessing
import os
import threading
import time
import uuid

import pytest
from drv_support import STRICT_CYCLE_S, make_config

from drivers.config import BusConfig


@pytest.fixture(autouse=True)
def no_thread_left():
    """Every test must leave no thread running (bus, simulator and cycle threads closed) and no
    child process (the motion process of ``drivers.motion_process.client`` joined)."""
    before = set(threading.enumerate())
    yield
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline:
        extra = [t for t in threading.enumerate() if t not in before and t.is_alive()]
        if not extra:
            break
        extra[0].join(0.05)
    assert not extra, f"threads left running: {[t.name for t in extra]}"
    children = multiprocessing.active_children()
    assert children == [], f"processes left running: {children}"


@pytest.fixture
def can_channel() -> tuple[str, str]:
    interface = os.environ.get("MOLDCLEAN_CAN_INTERFACE", "virtual")
    channel = os.environ.get("MOLDCLEAN_CAN_CHANNEL") or f"mc-test-{uuid.uuid4().hex[:12]}"
    return interface, channel


@pytest.fixture
def config(can_channel) -> BusConfig:
    return make_config(*can_channel)


@pytest.fixture
def strict_config(can_channel) -> BusConfig:
    """``config`` at STRICT_CYCLE_S: for the tests that switch on the production TPDO rule."""
    return make_config(*can_channel, cycle_s=STRICT_CYCLE_S)
