"""Bus-load table (reference §2) and configuration refusal naming the exact key."""
import dataclasses

import pytest
from drv_support import axis, make_config

from drivers.config import BusConfig, make_bus_config
from drivers.errors import ConfigError
from drivers.protocol import busload


@pytest.mark.parametrize("dlc, nominal, worst", [(0, 47, 55), (1, 55, 65), (4, 79, 95),
                                                 (6, 95, 115), (8, 111, 135)])
def test_frame_bits(dlc, nominal, worst):
    assert busload.frame_bits_nominal(dlc) == nominal
    assert busload.frame_bits_worst(dlc) == worst


@pytest.mark.parametrize("dlcs, bits", [
    ([0] + [6] * 4, 515),
    (busload.cyclic_frames(4), 975),
    (busload.cyclic_frames(4, 8, 8), 1135),
    (busload.cyclic_frames(4, 4, 6), 895),
])
def test_cycle_bits(dlcs, bits):
    assert busload.cycle_bits_worst(dlcs) == bits


def test_load_default_and_limits():
    assert busload.load(975, 1_000_000, 0.002) == pytest.approx(0.4875)
    assert busload.load(975, 500_000, 0.004) == pytest.approx(0.4875)
    assert busload.load(975, 1_000_000, 0.001) == pytest.approx(0.975)
    cfg = make_config("virtual", "x", cycle_s=0.002).validate()
    assert 0.4875 < cfg.bus_load() < 0.50


def test_one_ms_refused_with_figure():
    with pytest.raises(ConfigError) as ei:
        make_config("virtual", "x", cycle_s=0.001).validate()
    assert ei.value.key == "cycle_s"
    assert "98.0 %" in str(ei.value) or "98." in str(ei.value)
    assert "1 ms cycle with feedback from four drives does not fit on one classic CAN bus" in str(ei.value)
    cfg = dataclasses.replace(make_config("virtual", "x", cycle_s=0.002), bitrate=500_000)
    with pytest.raises(ConfigError, match="cycle_s"):
        cfg.validate()


@pytest.mark.parametrize("change, key", [
    (lambda c: dataclasses.replace(c, axes=c.axes[:1] + (dataclasses.replace(c.axes[1], node_id=1),) + c.axes[2:]),
     "axes[1].node_id"),
    (lambda c: dataclasses.replace(c, axes=(dataclasses.replace(c.axes[0], node_id=128),) + c.axes[1:]),
     "axes[0].node_id"),
    (lambda c: dataclasses.replace(c, axes=(dataclasses.replace(c.axes[0], node_id=0),) + c.axes[1:]),
     "axes[0].node_id"),
    (lambda c: dataclasses.replace(c, axes=c.axes[:2] + (dataclasses.replace(c.axes[2], max_step=0),) + c.axes[3:]),
     "axes[2].max_step"),
    (lambda c: dataclasses.replace(c, axes=c.axes[:3] + (dataclasses.replace(c.axes[3], mode="pp"),)),
     "axes[3].mode"),
    (lambda c: dataclasses.replace(c, axes=(dataclasses.replace(c.axes[0], min_counts=5, max_counts=5),) + c.axes[1:]),
     "axes[0].min_counts"),
    (lambda c: dataclasses.replace(c, host_node_id=3), "host_node_id"),
    (lambda c: dataclasses.replace(c, bitrate=123), "bitrate"),
    (lambda c: dataclasses.replace(c, axes=()), "axes"),
    (lambda c: dataclasses.replace(c, heartbeat_timeout_ms=40), "heartbeat_timeout_ms"),
    (lambda c: dataclasses.replace(c, interface=""), "interface"),
])
def test_bad_config_names_key(change, key):
    with pytest.raises(ConfigError) as ei:
        change(make_config("virtual", "x")).validate()
    assert ei.value.key == key
    assert str(ei.value).startswith(key)
    assert isinstance(ei.value, ValueError)


def test_missing_axis_and_factory():
    cfg = make_config("virtual", "x")
    with pytest.raises(ConfigError, match="missing axis 'b'") as ei:
        cfg.validate(required_axes=("x", "b"))
    assert ei.value.key == "axes"
    data = {"interface": "virtual", "channel": "x", "bitrate": 1_000_000, "cycle_s": 0.002,
            "axes": [dataclasses.asdict(a) for a in cfg.axes]}
    assert isinstance(make_bus_config(data, ("x", "y", "z", "c")), BusConfig)
    data["axes"][2]["speed"] = 1
    with pytest.raises(ConfigError) as ei:
        make_bus_config(data)
    assert ei.value.key == "axes[2].speed"
    del data["axes"][2]["speed"]
    del data["axes"][1]["v_max"]
    with pytest.raises(ConfigError) as ei:
        make_bus_config(data)
    assert ei.value.key == "axes[1].v_max"
    with pytest.raises(ConfigError) as ei:
        make_bus_config({**data, "bogus": 1})
    assert ei.value.key == "bogus"
    assert axis("q", 9).node_id == 9
