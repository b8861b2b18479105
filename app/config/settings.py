"""Machine settings: TOML file → validated pydantic model → the core's value objects.

This is the door for configuration: every key is checked here once, with the exact key named in
the error (``axes.z.v_max: must be > 0``); the planning core and the drive layer then trust the
values they get from :meth:`MachineSettings.to_machine` and :meth:`MachineSettings.to_bus_config`.
"""
from __future__ import annotations

import hashlib
import math
import re
import sys
import tomllib
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from drivers.config import BITRATES as CAN_BITRATES

from ..planning.machine import AXES as AXIS_NAMES
from .validation import first_problem


def _config_dir() -> Path:
    """The shipped configs: beside the package in a checkout, else where a wheel installs them
    (``<prefix>/share/moldclean/configs``)."""
    candidates = [Path(__file__).resolve().parents[2] / "configs",
                  Path(sys.prefix) / "share" / "moldclean" / "configs"]
    for c in candidates:
        if (c / "simulator.toml").is_file():
            return c
    return candidates[0]


CONFIG_DIR = _config_dir()
EMBEDDED_DEFAULT = CONFIG_DIR / "simulator.toml"


class SettingsError(ValueError):
    """An invalid configuration; ``field`` is the dotted TOML key."""

    def __init__(self, field: str, rule: str, source: str | None = None) -> None:
        self.field, self.rule, self.source = field, rule, source
        where = f"{source}: " if source else ""
        super().__init__(f"{where}{field}: {rule}" if field else f"{where}{rule}")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class MachineSection(_Strict):
    name: str = "gantry"
    cycle_ms: float = Field(ge=0.5, le=100, description="servo/SYNC cycle [ms] (the drive "
                            "layer's range, a multiple of 0.1 ms)")
    park: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    clearance_mm: float = Field(50.0, ge=0, description="travel height above the rim [mm]")


class AxisSection(_Strict):
    node_id: int = Field(ge=1, le=127)
    pulses_per_unit: float = Field(gt=0, description="command counts per mm (per deg for c)")
    v_max: float = Field(gt=0)
    a_max: float = Field(gt=0)
    j_max: float | None = Field(None, gt=0)
    min: float
    max: float
    max_pulse_rate_hz: float = Field(500_000, gt=0)
    homing_method: int = Field(35, ge=-128, le=127)
    mode: Literal["csp", "ip"] = "csp"
    following_error_window: int | None = Field(None, gt=0, description="counts")
    following_error_timeout_ms: int = Field(10, ge=0, le=65535)
    quick_stop_decel: float | None = Field(None, gt=0, description="units/s²; default 2·a_max")
    jog_v: float | None = Field(None, gt=0, description="units/s; jog speed, default 20 % of v_max")

    @model_validator(mode="after")
    def _range(self) -> AxisSection:
        if not self.min < self.max:
            raise ValueError(f"min: {self.min} must be < max {self.max}")
        if self.jog_v is not None and self.jog_v > self.v_max:
            raise ValueError(f"jog_v: {self.jog_v} must not exceed v_max {self.v_max}")
        return self

    @property
    def jog_speed(self) -> float:
        """The jog speed [units/s]: ``jog_v``, or 20 % of ``v_max``."""
        return self.jog_v if self.jog_v is not None else 0.2 * self.v_max


class Axes(_Strict):
    x: AxisSection
    y: AxisSection
    z: AxisSection
    c: AxisSection


class KinematicsRow(_Strict):
    alpha_deg: float
    a_mm: float
    d_mm: float
    theta_deg: float
    joint: Literal["prismatic", "revolute"]


class KinematicsSection(_Strict):
    rows: list[KinematicsRow] = Field(min_length=4, max_length=4)


#: ``[bus]`` keys that bound how long the drive layer waits; a plan does not depend on them
BUS_TIMEOUT_KEYS = ("sdo_timeout_ms", "state_step_timeout_ms", "boot_timeout_ms")


class BusSection(_Strict):
    interface: str = Field(min_length=1)
    channel: str = Field(min_length=1)
    bitrate: int = 1_000_000
    host_node_id: int = Field(127, ge=1, le=127)
    drive_heartbeat_ms: int = Field(50, ge=1, le=65535)
    heartbeat_timeout_ms: int = Field(150, ge=1, le=65535)
    sched_fifo: bool = False
    max_consecutive_misses: int = Field(2, ge=0, le=1000)
    tpdo_timeout_cycles: int = Field(3, ge=1, le=1000)
    sdo_timeout_ms: int = Field(500, ge=1, le=600_000,
                                description="longest one SDO request waits for its answer [ms]")
    state_step_timeout_ms: int = Field(500, ge=1, le=600_000,
                                       description="longest one CiA 402 state-machine step "
                                                   "(enable, disable, fault reset) waits [ms]")
    boot_timeout_ms: int = Field(5000, ge=1, le=600_000,
                                 description="longest each commissioning wait takes: boot-ups "
                                             "after NMT reset, NMT operational, first TPDO1 [ms]")
    simulated: bool = False

    @model_validator(mode="after")
    def _bitrate(self) -> BusSection:
        if self.bitrate not in CAN_BITRATES:
            raise ValueError(f"bitrate: {self.bitrate} is not a CANopen bit rate "
                             f"{CAN_BITRATES}")
        if self.heartbeat_timeout_ms <= self.drive_heartbeat_ms:
            raise ValueError("heartbeat_timeout_ms: must exceed drive_heartbeat_ms")
        return self


class ServiceSection(_Strict):
    host: str = "127.0.0.1"
    allowed_hosts: list[str] | None = Field(
        None, description="the host names a request's Host may give; unset: this machine's "
                          "own names when the service listens on the loopback only, any "
                          "otherwise")
    api_docs: bool = Field(False, description="serve the interactive API page /docs (it loads "
                                              "its script from a public CDN)")
    port: int = Field(8000, ge=1, le=65535)
    data_dir: str | None = None
    max_body_bytes: int = Field(65_536, ge=1024, le=16 * 1024 * 1024)
    header_timeout_s: float = Field(10.0, gt=0, le=600,
                                    description="a request's head, and its body, must arrive "
                                                "within this [s]; else the connection is closed "
                                                "(408 for a body)")
    max_connections: int = Field(512, ge=8, le=100_000,
                                 description="open connections at most; one more is closed at "
                                             "once")
    planner_timeout_s: float = Field(120.0, gt=0, le=3600,
                                     description="longest one plan may compute [s], counted "
                                                 "from the start of its work (not the queue)")
    # work bounded before it starts (app/planning/budget.py): a request whose lower-bound
    # estimate exceeds one of these is refused with 422 naming the request field and the key.
    # Defaults fit a 2-core / 24 GB machine: the 1800 mm plum at 2 ms is ≈ 0.3 M cycles, 20 MB
    max_plan_cycles: int = Field(10_000_000, ge=1000, le=200_000_000,
                                 description="most servo cycles in one plan")
    max_job_duration_s: float = Field(28_800.0, gt=0, le=7 * 86_400,
                                      description="longest job a plan may describe [s]")
    max_plan_mb: int = Field(1024, ge=1, le=1_000_000, description="most bytes of one plan on "
                                                                    "disk [MiB]")
    planner_memory_mb: int = Field(4096, ge=256, le=1_000_000,
                                   description="most memory the planner may use [MiB]; the "
                                               "worker's address space is capped at its "
                                               "start-up size + this + 512 MiB")
    plan_cache_mb: int = Field(256, ge=0, le=1_000_000,
                               description="loaded plans kept in the service's memory [MiB]")
    max_plans_mb: int = Field(20_480, ge=0, le=100_000_000,
                              description="most disk all plans together may take [MiB]: the "
                                          "oldest no job may still run are deleted first; "
                                          "0 = no budget")
    min_free_mb: int = Field(256, ge=0, le=1_000_000,
                             description="planning is refused before it starts while the data "
                                         "directory's file system has less free [MiB]")
    plan_retention_days: float = Field(90.0, ge=0, le=36_500,
                                       description="plans older than this are deleted (files "
                                                   "and record) unless a job may still use them; "
                                                   "0 = keep forever")
    operator_token: str | None = None
    viewer_token: str | None = None


class ProductionSection(_Strict):
    shift_starts: list[str] = Field(
        ["06:00", "14:00", "22:00"], min_length=1, max_length=6,
        description="local times HH:MM at which the shifts begin, in the day's order; a shift "
                    "runs to the next one's start (the last to the first one's, next day)")

    @field_validator("shift_starts")
    @classmethod
    def _times(cls, v: list[str]) -> list[str]:
        minutes = []
        for text in v:
            m = re.fullmatch(r"([01]\d|2[0-3]):([0-5]\d)", text)
            if m is None:
                raise ValueError(f"{text!r} is not a time HH:MM (00:00 … 23:59)")
            minutes.append(int(m.group(1)) * 60 + int(m.group(2)))
        if any(b <= a for a, b in zip(minutes, minutes[1:])):
            raise ValueError(f"{v}: the shifts must begin in the day's order, each once")
        return v


class BrushSection(_Strict):
    replace_after_h: float = Field(200.0, gt=0, le=100_000,
                                   description="brush hours (the brush on the wall) after which "
                                               "the console warns that it is due for a change")


class PlacementSection(_Strict):
    max_residual_mm: float = Field(2.0, gt=0, le=100,
                                   description="a placement fit whose worst touch is farther "
                                               "than this from the fitted wall is refused")


class MachineSettings(_Strict):
    machine: MachineSection
    axes: Axes
    kinematics: KinematicsSection
    bus: BusSection
    service: ServiceSection = ServiceSection()
    production: ProductionSection = ProductionSection()
    brush: BrushSection = BrushSection()
    placement: PlacementSection = PlacementSection()

    @model_validator(mode="after")
    def _cross_checks(self) -> MachineSettings:
        ids: dict[int, str] = {}
        for name in AXIS_NAMES:
            ax: AxisSection = getattr(self.axes, name)
            if ax.node_id in ids:
                raise ValueError(f"axes.{name}.node_id: {ax.node_id} is already used by "
                                 f"axes.{ids[ax.node_id]}")
            if ax.node_id == self.bus.host_node_id:
                raise ValueError(f"axes.{name}.node_id: {ax.node_id} equals bus.host_node_id")
            ids[ax.node_id] = name
            rate = ax.v_max * ax.pulses_per_unit
            if rate > ax.max_pulse_rate_hz:
                raise ValueError(
                    f"axes.{name}.v_max: {ax.v_max} at {ax.pulses_per_unit} pulses/unit needs "
                    f"{rate:.0f} pulses/s, above max_pulse_rate_hz {ax.max_pulse_rate_hz:.0f}")
            for bound in (ax.min, ax.max):
                if abs(bound * ax.pulses_per_unit) > 2**31 - 1:
                    raise ValueError(f"axes.{name}: range {ax.min}..{ax.max} overflows int32 "
                                     f"at {ax.pulses_per_unit} pulses/unit")
            park = self.machine.park[AXIS_NAMES.index(name)]
            if not ax.min <= park <= ax.max:
                raise ValueError(f"machine.park: {name} = {park} is outside "
                                 f"axes.{name} {ax.min}..{ax.max}")
        for key in ("max_consecutive_misses", "tpdo_timeout_cycles"):
            n = getattr(self.bus, key)
            gap_ms = (n + 1) * self.machine.cycle_ms
            if gap_ms >= self.bus.heartbeat_timeout_ms:
                raise ValueError(
                    f"bus.{key}: {n} cycles at {self.machine.cycle_ms} ms allow a {gap_ms:g} ms "
                    f"gap, not below bus.heartbeat_timeout_ms {self.bus.heartbeat_timeout_ms}")
        return self

    # --- views for the core ---------------------------------------------------------------
    def axis(self, name: str) -> AxisSection:
        return getattr(self.axes, name)

    def _arr(self, attr: str, missing: float = math.inf) -> np.ndarray:
        vals = [getattr(self.axis(n), attr) for n in AXIS_NAMES]
        return np.array([missing if v is None else float(v) for v in vals])

    @property
    def cycle_s(self) -> float:
        return self.machine.cycle_ms / 1000.0

    def to_machine(self):
        """The planning core's :class:`~app.planning.machine.Machine`."""
        from ..planning.kinematics import make_kinematics
        from ..planning.machine import AxisLimits, Machine

        limits = AxisLimits(v_max=self._arr("v_max"), a_max=self._arr("a_max"),
                            j_max=self._arr("j_max"), q_min=self._arr("min"),
                            q_max=self._arr("max"))
        max_step = np.floor(self._arr("max_pulse_rate_hz") * self.cycle_s)
        return Machine(cycle_s=self.cycle_s, limits=limits,
                       pulses_per_unit=self._arr("pulses_per_unit"),
                       max_pulses_per_cycle=max_step,
                       kinematics=make_kinematics([r.model_dump() for r in self.kinematics.rows]),
                       park_q=np.array(self.machine.park, dtype=float),
                       clearance_mm=self.machine.clearance_mm)

    def jog_speeds(self) -> np.ndarray:
        """Each axis's jog speed, shape (4,), [mm/s, mm/s, mm/s, deg/s] (``axes.*.jog_v``)."""
        return np.array([self.axis(name).jog_speed for name in AXIS_NAMES])

    def to_bus_config(self):
        """The drive layer's :class:`drivers.config.BusConfig` (integers and cycles only)."""
        from drivers.config import AxisDriveConfig, BusConfig

        axes = []
        for name in AXIS_NAMES:
            ax = self.axis(name)
            ppu = ax.pulses_per_unit
            window = ax.following_error_window or int(math.ceil(ax.v_max * ppu * 0.02)) + 10
            axes.append(AxisDriveConfig(
                name=name, node_id=ax.node_id,
                max_step=int(math.floor(ax.max_pulse_rate_hz * self.cycle_s)),
                v_max=ax.v_max * ppu, a_max=ax.a_max * ppu,
                following_error_window=window,
                following_error_timeout_ms=ax.following_error_timeout_ms,
                quick_stop_decel=int(round((ax.quick_stop_decel or 2 * ax.a_max) * ppu)),
                homing_method=ax.homing_method, mode=ax.mode,
                j_max=None if ax.j_max is None else ax.j_max * ppu,
                min_counts=int(math.floor(ax.min * ppu)), max_counts=int(math.ceil(ax.max * ppu))))
        b = self.bus
        return BusConfig(interface=b.interface, channel=b.channel, bitrate=b.bitrate,
                         cycle_s=self.cycle_s, axes=tuple(axes), host_node_id=b.host_node_id,
                         drive_heartbeat_ms=b.drive_heartbeat_ms,
                         heartbeat_timeout_ms=b.heartbeat_timeout_ms, sched_fifo=b.sched_fifo,
                         max_consecutive_misses=b.max_consecutive_misses,
                         tpdo_timeout_cycles=b.tpdo_timeout_cycles,
                         sdo_timeout_s=b.sdo_timeout_ms / 1000,
                         step_timeout_s=b.state_step_timeout_ms / 1000,
                         boot_timeout_s=b.boot_timeout_ms / 1000)

    def work_limits(self):
        """The planner's :class:`~app.planning.budget.WorkLimits` from ``[service]``."""
        from ..planning.budget import WorkLimits

        s = self.service
        return WorkLimits(max_cycles=s.max_plan_cycles, max_duration_s=s.max_job_duration_s,
                          max_plan_bytes=s.max_plan_mb * 2**20,
                          max_memory_bytes=s.planner_memory_mb * 2**20)

    def config_hash(self) -> str:
        """Stable hash of what a plan depends on (stored with every plan): machine, axes,
        kinematics and bus — not ``[service]`` (a new token, port or limit does not make the
        stored plans foreign), ``[production]``, ``[brush]`` or ``[placement]``, and not the bus's waiting
        time-outs, which no plan depends on."""
        exclude: dict[str, bool | set[str]] = {"service": True, "production": True,
                                               "brush": True, "placement": True,
                                               "bus": set(BUS_TIMEOUT_KEYS)}
        return hashlib.sha256(self.model_dump_json(exclude=exclude).encode()).hexdigest()[:16]


def parse_settings(data: dict, source: str | None = None) -> MachineSettings:
    try:
        settings = MachineSettings.model_validate(data)
    except ValidationError as exc:
        p = first_problem(exc)  # cross-check messages carry their own key: "axes.x.node_id: …"
        raise SettingsError(p.field, p.rule, source) from None
    _check_drive_config(settings, source)
    return settings


def _check_drive_config(settings: MachineSettings, source: str | None) -> None:
    """Let the drive layer refuse what it cannot do (bus load, …) at load time."""
    try:
        from drivers.config import ConfigError
    except ImportError:  # pragma: no cover - drive layer always ships with the app
        return
    import dataclasses

    cfg = settings.to_bus_config()
    try:
        cfg.validate()
    except ConfigError as exc:
        key = getattr(exc, "key", None) or getattr(exc, "field", None) or "bus"
        rule = str(exc)
        if key == "cycle_s":  # the drive layer's name; the user wrote machine.cycle_ms
            key = "machine.cycle_ms"
            rule = rule.split(": ", 1)[-1]
            if "bus load" in rule:  # blame the bit rate when the fastest one would carry it
                try:
                    dataclasses.replace(cfg, bitrate=max(CAN_BITRATES)).validate()
                    key = "bus.bitrate"
                except ConfigError:
                    pass
        elif not key.startswith(("bus", "axes", "machine")):
            key = f"bus.{key}"
        raise SettingsError(key, rule, source) from None


def load_settings(path: str | Path | None = None) -> MachineSettings:
    """Read and validate a machine TOML; ``None`` → the embedded default (simulated drives)."""
    p = Path(path) if path is not None else EMBEDDED_DEFAULT
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise SettingsError("", f"cannot read machine config: {exc.strerror}", str(p)) from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise SettingsError("", f"not valid TOML: {exc}", str(p)) from None
    return parse_settings(data, str(p))
