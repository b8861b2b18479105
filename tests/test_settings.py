"""Machine TOML → validated settings: shipped configs load; each bad key is named exactly."""
from __future__ import annotations

import copy
import tomllib

import pytest

from app.config.settings import CONFIG_DIR, SettingsError, load_settings, parse_settings


@pytest.fixture(scope="module")
def raw():
    return tomllib.loads((CONFIG_DIR / "gantry.toml").read_text())


@pytest.mark.parametrize("name,cycle_s", [("gantry.toml", 0.002), ("simulator.toml", 0.004)])
def test_shipped_configs_load(name, cycle_s):
    s = load_settings(CONFIG_DIR / name)
    assert s.cycle_s == pytest.approx(cycle_s)
    assert [s.axis(a).node_id for a in "xyzc"] == [1, 2, 3, 4]
    assert s.axis("x").max - s.axis("x").min == 2000
    assert s.axis("y").max - s.axis("y").min == 1800
    assert s.axis("z").max - s.axis("z").min == 2500
    assert (s.axis("c").min, s.axis("c").max) == (-180, 180)


def test_embedded_default_is_the_simulator():
    s = load_settings(None)
    assert s.bus.interface == "virtual" and s.bus.simulated


def test_miss_rule_reaches_the_drive_layer():
    """gantry.toml keeps the drive layer's rule (> 2 consecutive misses stop a stream); the
    simulator's tolerance is its own, and both arrive in BusConfig unchanged."""
    real = load_settings(CONFIG_DIR / "gantry.toml")
    sim = load_settings(CONFIG_DIR / "simulator.toml")
    assert real.bus.max_consecutive_misses == 2
    assert real.to_bus_config().max_consecutive_misses == 2
    assert real.to_bus_config().tpdo_timeout_cycles == 3
    assert sim.to_bus_config().tpdo_timeout_cycles == sim.bus.tpdo_timeout_cycles
    assert sim.to_bus_config().max_consecutive_misses == sim.bus.max_consecutive_misses
    assert (sim.bus.max_consecutive_misses + 1) * sim.machine.cycle_ms < sim.bus.heartbeat_timeout_ms


def _set(data, dotted, value):
    d = copy.deepcopy(data)
    node = d
    keys = dotted.split(".")
    for k in keys[:-1]:
        node = node[k]
    if value is KeyError:
        del node[keys[-1]]
    else:
        node[keys[-1]] = value
    return d


@pytest.mark.parametrize("key,value,expect_field,expect_text", [
    ("machine.cycle_ms", 0, "machine.cycle_ms", "greater than or equal to 0.5"),
    ("machine.cycle_ms", -2, "machine.cycle_ms", "greater than or equal to 0.5"),
    ("axes.x.v_max", 0, "axes.x.v_max", "greater than 0"),
    ("axes.y.a_max", -1, "axes.y.a_max", "greater than 0"),
    ("axes.z.j_max", 0, "axes.z.j_max", "greater than 0"),
    ("axes.c.node_id", 200, "axes.c.node_id", "less than or equal to 127"),
    ("axes.y.node_id", 1, "axes.y.node_id", "already used by axes.x"),
    ("axes.z", KeyError, "axes.z", "missing"),
    ("axes.x.min", 3000, "axes.x.min", "must be < max"),
    ("axes.x.speed", 1, "axes.x.speed", "unknown field"),
    ("axes.x.v_max", 600, "axes.x.v_max", "max_pulse_rate_hz"),
    ("machine.park", [0, 0, 0, 270], "machine.park", "outside axes.c"),
    ("bus.bitrate", 300_000, "bus.bitrate", "not a CANopen bit rate"),
    ("bus.heartbeat_timeout_ms", 40, "bus.heartbeat_timeout_ms", "must exceed"),
    ("kinematics.rows", [], "kinematics.rows", "at least 4"),
    ("bus.max_consecutive_misses", -1, "bus.max_consecutive_misses", "greater than or equal to 0"),
    ("bus.max_consecutive_misses", 75, "bus.max_consecutive_misses", "not below bus.heartbeat_timeout_ms"),
    ("bus.tpdo_timeout_cycles", 0, "bus.tpdo_timeout_cycles", "greater than or equal to 1"),
    ("bus.tpdo_timeout_cycles", 80, "bus.tpdo_timeout_cycles", "not below bus.heartbeat_timeout_ms"),
])
def test_bad_keys_are_named(raw, key, value, expect_field, expect_text):
    with pytest.raises(SettingsError) as info:
        parse_settings(_set(raw, key, value), "test.toml")
    assert info.value.field == expect_field
    assert expect_text in info.value.rule
    assert str(info.value).startswith("test.toml: " + expect_field)


def test_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(SettingsError, match="cannot read"):
        load_settings(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[machine\ncycle_ms = 2")
    with pytest.raises(SettingsError, match="not valid TOML"):
        load_settings(bad)


def test_config_hash_is_stable_and_sensitive(raw):
    a = parse_settings(raw)
    b = parse_settings(copy.deepcopy(raw))
    c = parse_settings(_set(raw, "axes.x.v_max", 200))
    assert a.config_hash() == b.config_hash() != c.config_hash()
    d = parse_settings(_set(raw, "service.max_plan_cycles", 5000))
    assert d.config_hash() == a.config_hash()  # the service's limits do not change plans


def test_wait_timeouts_reach_the_drive_layer_and_leave_the_plan_hash_alone(raw):
    """``[bus]`` sdo/state-step/boot time-outs (ms) arrive in BusConfig (s); a plan does not
    depend on them, so they do not change the config hash; a bad one is named."""
    default = parse_settings(raw).to_bus_config()
    assert (default.sdo_timeout_s, default.step_timeout_s, default.boot_timeout_s) == (0.5, 0.5, 5.0)
    data = _set(_set(_set(raw, "bus.sdo_timeout_ms", 1500), "bus.state_step_timeout_ms", 2500),
                "bus.boot_timeout_ms", 30000)
    s = parse_settings(data)
    cfg = s.to_bus_config()
    assert (cfg.sdo_timeout_s, cfg.step_timeout_s, cfg.boot_timeout_s) == (1.5, 2.5, 30.0)
    assert s.config_hash() == parse_settings(raw).config_hash()
    with pytest.raises(SettingsError) as err:
        parse_settings(_set(raw, "bus.state_step_timeout_ms", 0))
    assert err.value.field == "bus.state_step_timeout_ms"
