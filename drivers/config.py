"""Drive-layer configuration: frozen value objects, validated once with the exact key in errors.

All positions are integer encoder counts, velocities counts/s, accelerations counts/s²; the drive
layer never sees millimetres.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from .errors import ConfigError
from .protocol import busload

MODES = {"csp": 8, "ip": 7}
BITRATES = (10_000, 20_000, 50_000, 100_000, 125_000, 250_000, 500_000, 800_000, 1_000_000)


@dataclass(frozen=True)
class AxisDriveConfig:
    """One drive (one axis). ``max_step`` counts per cycle, ``v_max`` counts/s, ``a_max``
    counts/s², ``following_error_window`` counts (0x6065), ``following_error_timeout_ms`` (0x6066),
    ``quick_stop_decel`` counts/s² (0x6085), ``homing_method`` (0x6098), ``mode`` "csp" or "ip",
    optional soft limits ``min_counts``/``max_counts`` checked on every streamed target."""

    name: str
    node_id: int
    max_step: int
    v_max: float
    a_max: float
    following_error_window: int
    following_error_timeout_ms: int
    quick_stop_decel: int
    homing_method: int
    mode: str = "csp"
    j_max: float | None = None  # counts/s³: the stream's rate ramps hold it (None: no limit)
    min_counts: int | None = None
    max_counts: int | None = None
    home_offset: int = 0


@dataclass(frozen=True)
class BusConfig:
    """The bus, the cycle and the drives on it. ``cycle_s`` is the SYNC period in seconds."""

    interface: str
    channel: str
    bitrate: int
    cycle_s: float
    axes: tuple[AxisDriveConfig, ...]
    host_node_id: int = 127
    drive_heartbeat_ms: int = 50
    heartbeat_timeout_ms: int = 150
    sched_fifo: bool = False
    sched_priority: int = 80
    host_heartbeat_ms: int = 50
    start_tolerance: int = 2  # counts: first streamed target vs actual position
    tpdo_timeout_cycles: int = 3
    max_consecutive_misses: int = 2
    max_bus_load: float = 0.5
    step_timeout_s: float = 0.5  # per CiA 402 state-machine step (enable, disable, fault reset)
    abort_connection_option: int = 3  # 0x6007: quick stop on comms loss
    quick_stop_option: int = 2  # 0x605A
    fault_reaction_option: int = 2  # 0x605E
    sdo_timeout_s: float = 0.5   # one SDO request -> answer
    boot_timeout_s: float = 5.0  # each commissioning wait: boot-ups, NMT operational, first TPDO1
    events_maxsize: int = 256
    options: Mapping[str, Any] = field(default_factory=dict)

    # ---- derived -----------------------------------------------------------------------
    @property
    def cycle_us(self) -> int:
        return round(self.cycle_s * 1e6)

    @property
    def node_ids(self) -> tuple[int, ...]:
        return tuple(a.node_id for a in self.axes)

    def axis(self, name: str) -> AxisDriveConfig:
        for a in self.axes:
            if a.name == name:
                return a
        raise ConfigError("axes", f"no axis named {name!r} (have {[a.name for a in self.axes]})")

    def bus_load(self) -> float:
        """Worst-case load: SYNC + RPDO1 + TPDO1 per drive per cycle, plus all heartbeats."""
        bits = busload.cycle_bits_worst(busload.cyclic_frames(len(self.axes)))
        cyc = busload.load(bits, self.bitrate, self.cycle_s)
        hb = busload.heartbeat_load(len(self.axes), self.drive_heartbeat_ms / 1000, self.bitrate)
        hb += busload.heartbeat_load(1, self.host_heartbeat_ms / 1000, self.bitrate)
        return cyc + hb

    # ---- validation --------------------------------------------------------------------
    def validate(self, required_axes: Iterable[str] = ()) -> BusConfig:
        """Raise :class:`ConfigError` naming the first offending key; return self when valid."""
        if not isinstance(self.interface, str) or not self.interface:
            raise ConfigError("interface", "must be a non-empty python-can interface name")
        if not isinstance(self.channel, str) or not self.channel:
            raise ConfigError("channel", "must be a non-empty channel name")
        if self.bitrate not in BITRATES:
            raise ConfigError("bitrate", f"{self.bitrate} is not a CAN bit rate {BITRATES}")
        if not (isinstance(self.cycle_s, (int, float)) and 0.0005 <= self.cycle_s <= 0.1):
            raise ConfigError("cycle_s", f"{self.cycle_s!r} must be within 0.0005..0.1 s")
        if abs(self.cycle_s * 1e4 - round(self.cycle_s * 1e4)) > 1e-6:
            raise ConfigError("cycle_s", "must be a multiple of 100 µs (0x60C2 index -4)")
        if not self.axes:
            raise ConfigError("axes", "at least one axis is required")
        names: set[str] = set()
        nodes: dict[int, str] = {}
        for i, a in enumerate(self.axes):
            _validate_axis(a, f"axes[{i}]")
            if a.name in names:
                raise ConfigError(f"axes[{i}].name", f"duplicate axis name {a.name!r}")
            if a.node_id in nodes:
                raise ConfigError(
                    f"axes[{i}].node_id",
                    f"duplicate node id {a.node_id} (also axis {nodes[a.node_id]!r})")
            names.add(a.name)
            nodes[a.node_id] = a.name
        for name in required_axes:
            if name not in names:
                raise ConfigError("axes", f"missing axis {name!r} (have {sorted(names)})")
        if not 1 <= self.host_node_id <= 127:
            raise ConfigError("host_node_id", f"{self.host_node_id} outside 1..127")
        if self.host_node_id in nodes:
            raise ConfigError("host_node_id", f"{self.host_node_id} is used by a drive")
        for key in ("drive_heartbeat_ms", "host_heartbeat_ms"):
            if not 1 <= getattr(self, key) <= 65535:
                raise ConfigError(key, "must be within 1..65535 ms")
        if not self.drive_heartbeat_ms < self.heartbeat_timeout_ms <= 65535:
            raise ConfigError("heartbeat_timeout_ms",
                              f"{self.heartbeat_timeout_ms} must exceed drive_heartbeat_ms "
                              f"({self.drive_heartbeat_ms}) and fit 16 bits")
        if self.start_tolerance < 0:
            raise ConfigError("start_tolerance", "must be >= 0 counts")
        for key in ("step_timeout_s", "sdo_timeout_s", "boot_timeout_s"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0 < v <= 600):
                raise ConfigError(key, f"{v!r} must be within 0..600 s")
        if self.tpdo_timeout_cycles < 1:
            raise ConfigError("tpdo_timeout_cycles", "must be >= 1")
        if self.max_consecutive_misses < 0:
            raise ConfigError("max_consecutive_misses", "must be >= 0")
        if self.abort_connection_option not in (0, 1, 2, 3):
            raise ConfigError("abort_connection_option", "0x6007 must be 0..3")
        if not 0 < self.max_bus_load <= 0.5:
            raise ConfigError("max_bus_load", "design rule: 0 < load limit <= 0.5")
        load = self.bus_load()
        if load > self.max_bus_load:
            bits = busload.cycle_bits_worst(busload.cyclic_frames(len(self.axes)))
            raise ConfigError(
                "cycle_s",
                f"worst-case bus load {load * 100:.1f} % ({bits} bit per {self.cycle_s * 1e3:g} ms "
                f"cycle at {self.bitrate} bit/s, plus heartbeats) exceeds "
                f"{self.max_bus_load * 100:.0f} %; a 1 ms cycle with feedback from four drives "
                f"does not fit on one classic CAN bus (use 2 ms at 1 Mbit/s or 4 ms at 500 kbit/s)")
        return self


def _validate_axis(a: AxisDriveConfig, key: str) -> None:
    if not isinstance(a.name, str) or not a.name:
        raise ConfigError(f"{key}.name", "must be a non-empty string")
    if not isinstance(a.node_id, int) or not 1 <= a.node_id <= 127:
        raise ConfigError(f"{key}.node_id", f"{a.node_id!r} outside 1..127")
    if not isinstance(a.max_step, int) or a.max_step <= 0:
        raise ConfigError(f"{key}.max_step", "must be a positive integer (counts per cycle)")
    for attr in ("v_max", "a_max"):
        v = getattr(a, attr)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ConfigError(f"{key}.{attr}", f"{v!r} must be a positive finite number")
    if a.j_max is not None and not (isinstance(a.j_max, (int, float)) and math.isfinite(a.j_max)
                                    and a.j_max > 0):
        raise ConfigError(f"{key}.j_max", f"{a.j_max!r} must be a positive finite number or None")
    if not isinstance(a.following_error_window, int) or not 0 < a.following_error_window <= 0xFFFFFFFF:
        raise ConfigError(f"{key}.following_error_window", "must be 1..0xFFFFFFFF counts")
    if not 0 <= a.following_error_timeout_ms <= 65535:
        raise ConfigError(f"{key}.following_error_timeout_ms", "must be 0..65535 ms")
    if not 0 < a.quick_stop_decel <= 0xFFFFFFFF:
        raise ConfigError(f"{key}.quick_stop_decel", "must be a positive U32")
    if not -128 <= a.homing_method <= 127:
        raise ConfigError(f"{key}.homing_method", "0x6098 is an I8")
    if a.mode not in MODES:
        raise ConfigError(f"{key}.mode", f"{a.mode!r} not one of {sorted(MODES)}")
    for attr in ("min_counts", "max_counts"):
        v = getattr(a, attr)
        if v is not None and not -2**31 <= v < 2**31:
            raise ConfigError(f"{key}.{attr}", "must fit a 32-bit position")
    if a.min_counts is not None and a.max_counts is not None and a.min_counts >= a.max_counts:
        raise ConfigError(f"{key}.min_counts", "must be below max_counts")


def make_bus_config(data: Mapping[str, Any], required_axes: Iterable[str] = ()) -> BusConfig:
    """Build and validate a :class:`BusConfig` from a plain mapping (e.g. parsed TOML);
    unknown or missing keys are refused with their path."""
    bus_fields = {f.name for f in dataclasses.fields(BusConfig)}
    axis_fields = {f.name: f for f in dataclasses.fields(AxisDriveConfig)}
    for k in data:
        if k not in bus_fields:
            raise ConfigError(str(k), "unknown key")
    for k in ("interface", "channel", "bitrate", "cycle_s", "axes"):
        if k not in data:
            raise ConfigError(k, "missing key")
    axes = []
    for i, ad in enumerate(data["axes"]):
        for k in ad:
            if k not in axis_fields:
                raise ConfigError(f"axes[{i}].{k}", "unknown key")
        for k, f in axis_fields.items():
            if f.default is dataclasses.MISSING and k not in ad:
                raise ConfigError(f"axes[{i}].{k}", "missing key")
        axes.append(AxisDriveConfig(**ad))
    cfg = BusConfig(**{**dict(data), "axes": tuple(axes)})
    return cfg.validate(required_axes)
