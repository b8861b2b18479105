"""Persistent ENOBUFS must end a stream ("stopped", reason named) even when not even SYNC gets
out: found by the HIL scenario under a starving tbf qdisc (tests/hil/test_drives_hil.py)."""
from drv_support import SIM_SYNC_LOSS_PERIODS, EnobufsBus, make_config, ramp

from drivers.lifecycle import open_bus
from drivers.sim import SimulatedDrives
from drivers.system import DriveSystem


def test_persistent_enobufs_stops_the_stream(can_channel):
    cfg = make_config(*can_channel)
    bus = EnobufsBus(open_bus(cfg.interface, cfg.channel), fail=0)
    try:
        # the drives' SYNC-loss watchdog at the suite's stall tolerance: with the default 3 periods
        # a loaded machine's stall before the injection faults them first (EMCY 0x8100)
        with SimulatedDrives(can_channel, (1, 2, 3, 4), sync_loss_periods=SIM_SYNC_LOSS_PERIODS), \
                DriveSystem(cfg, bus=bus) as ds:
            ds.commission()
            ds.enable()
            h = ds.start_stream(ramp(ds.actual_positions(), [50, 50, 50, 50], 3000))
            assert ds.cycler.wait_for(lambda: h.snapshot().cycle_sent >= 20, 5)
            bus.fail = 10**9  # from now on every send is refused with ENOBUFS
            # "stopped" at once; the stream is abandoned after max_consecutive_misses cycles
            # DriveTimeout "stream still stopping" would be the failure
            res = h.wait(5 + 2 * cfg.max_consecutive_misses * cfg.cycle_s)
            assert res.reason == "stopped" and "ENOBUFS" in res.message, res
            assert h.snapshot().enobufs_retries > 0
            bus.fail = 0  # let close() talk to the drives again
    finally:
        bus.shutdown()
