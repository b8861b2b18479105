"""Clearing the host alarm of a warning EMCY (the drive never left Operation Enabled) and enabling
again must leave the drives enabled: found by the HIL EMCY scenario (tests/hil)."""
from drv_support import NODES, ramp, running

from drivers.protocol.cia402 import State


def test_enable_after_reset_of_a_warning_emcy_keeps_the_drives_enabled(config):
    with running(config) as (sim, ds):
        sim.raise_emcy(2, 0xFF42, register=0x81, vendor=b"\x01\x02\x03\x04\x05", fault=False)
        assert ds.cycler.wait_for(lambda: ds.snapshot().drives[1].alarm, 2)
        assert sim.state(2) == State.OPERATION_ENABLED  # a warning: the drive keeps running
        ds.reset_faults()  # the only way to clear the host alarm
        ds.enable()  # returns: every drive reports Operation Enabled ...
        assert ds.cycler.wait_syncs(5, 2)
        states = {n: sim.state(n) for n in NODES}
        # ... but reset_faults() left controlword 0x0000 (Disable Voltage) on every axis and
        # enable() trusted a statusword sent before that controlword was applied
        assert all(s == State.OPERATION_ENABLED for s in states.values()), states
        h = ds.start_stream(ramp(ds.actual_positions(), [20, 20, 20, 20], 60))
        assert h.wait(5).reason == "completed"
