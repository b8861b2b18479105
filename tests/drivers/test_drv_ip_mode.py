"""Interpolated Position mode (0x6060 = 7, the fallback for drives without CSP) against the
simulated drives: commissioning, controlword bit 4 "enable interpolation", exact streaming and
homing of an IP axis next to CSP axes."""
import pytest
from drv_support import applied_rows, axis, feedback_reaches, make_config, ramp, running

from drivers.protocol import codec
from drivers.protocol.cia402 import CW_OMS4, SW_OMS12, Controlword, State
from drivers.sim.node import SimNode

IP_NODE = 2


def ip_config(can_channel, **kw):
    axes = tuple(axis(n, i, mode="ip" if i == IP_NODE else "csp", **kw)
                 for n, i in zip("xyzc", (1, 2, 3, 4)))
    return make_config(*can_channel, axes=axes)


def stream_rows(sim, handle, n):
    return applied_rows(sim, handle.first_sync, n)


def test_ip_axis_commissioned_in_mode_7(can_channel):
    cfg = ip_config(can_channel)
    with running(cfg, enable=False) as (sim, ds):
        ip = sim.node(IP_NODE)
        assert ip._get(0x6060) == 7 and ip._get(0x6061) == 7
        assert ds._sdo.upload(IP_NODE, 0x6061, 0, "i8") == 7  # what the drive displays
        assert ip._get(0x1600, 1) == 0x60400010 and ip._get(0x1600, 2) == 0x60C10120
        assert ip._get(0x60C0) == 0  # linear interpolation
        assert (ip._get(0x60C2, 1), ip._get(0x60C2, 2)) == ((round(cfg.cycle_s * 1e3), -3)
                                                          if cfg.cycle_us % 1000 == 0
                                                          else (cfg.cycle_us // 100, -4))
        for n in (1, 3, 4):
            assert sim.node(n)._get(0x6061) == 8
            assert sim.node(n)._get(0x1600, 2) == 0x607A0020


def test_ip_enable_sets_interpolation_bit(can_channel):
    cfg = ip_config(can_channel)
    with running(cfg) as (sim, ds):
        ip = sim.node(IP_NODE)
        assert ip.state == State.OPERATION_ENABLED
        assert ip.cw & CW_OMS4 and ip.statusword() & SW_OMS12  # interpolation active
        for n in (1, 3, 4):  # bit 4 has no meaning in CSP: never set there
            assert not sim.node(n).cw & CW_OMS4
        assert ds.snapshot().drives[IP_NODE - 1].statusword & SW_OMS12
        ds.disable()
        assert not ip.cw & CW_OMS4  # Shutdown 0x0006 carries no bit 4
        assert ip.state == State.READY_TO_SWITCH_ON


def test_ip_stream_applied_exactly_on_every_axis(can_channel):
    cfg = ip_config(can_channel)
    with running(cfg) as (sim, ds):
        tg = ramp(ds.actual_positions(), [110, -90, 40, 250], 200, rest=3)
        h = ds.start_stream(tg)
        res = h.wait(10)
        assert res.reason == "completed", res
        assert res.last_cycle_acked == len(tg) - 1
        assert (stream_rows(sim, h, len(tg)) == tg).all()  # the IP axis too, every cycle
        assert feedback_reaches(ds, tg[-1])
        assert sim.state(IP_NODE) == State.OPERATION_ENABLED


def test_ip_homing_then_stream(can_channel):
    """Homing needs a rising edge of bit 4 in mode 6; an IP axis carries bit 4 whenever it is
    enabled, so the edge must be made by the host while homing."""
    cfg = ip_config(can_channel, homing_method=35)
    with running(cfg) as (sim, ds):
        ds.home(["y"], timeout_s=2)
        assert ds.snapshot().drives[IP_NODE - 1].referenced
        assert sim.node(IP_NODE)._get(0x6061) == 7
        assert ds.actual_positions()[IP_NODE - 1] == 0
        tg = ramp(ds.actual_positions(), [20, 30, 20, 20], 60)
        h = ds.start_stream(tg)
        res = h.wait(5)
        assert res.reason == "completed", res
        assert (stream_rows(sim, h, len(tg)) == tg).all()


@pytest.mark.parametrize("mode,bit4,applied", [(7, True, True), (7, False, False),
                                                (8, False, True), (8, True, True)])
def test_sim_ip_follows_only_with_interpolation_enabled(mode, bit4, applied):
    """The simulated drive itself: in mode 7 a target is applied at the SYNC only while
    controlword bit 4 is set; without it the drive holds (statusword bit 12 clear)."""
    node = SimNode(5, position=100.0, sync_loss_periods=None, rpdo_loss_syncs=None)
    node.boot(0.0)
    node.od[(0x6060, 0)][1] = node.od[(0x6061, 0)][1] = mode
    node.od[(0x1006, 0)][1] = 4000
    node.handle(codec.NMT_ID, codec.encode_nmt(codec.NmtCommand.START, 5), 0.0)
    t = 0.0
    for cw in (Controlword.SHUTDOWN, Controlword.ENABLE_OPERATION):
        t += 0.004
        node.handle(codec.RPDO1_BASE + 5, codec.encode_rpdo1(cw, 100), t)
        node.handle(codec.SYNC_ID, b"", t)
    assert node.state == State.OPERATION_ENABLED
    cw = Controlword.ENABLE_OPERATION | (CW_OMS4 if bit4 else 0)
    for k in range(1, 6):
        t += 0.004
        node.handle(codec.RPDO1_BASE + 5, codec.encode_rpdo1(cw, 100 + 7 * k), t)
        node.handle(codec.SYNC_ID, b"", t)
        assert node.trace_value == (100 + 7 * k if applied else 100)
    assert node.actual == (135 if applied else 100)
    assert bool(node.statusword() & SW_OMS12) == applied
