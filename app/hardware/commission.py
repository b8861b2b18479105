"""Commissioning a cell: what is on the bus compared with the machine file, and a dry enable.

``run_scan(settings)`` reads every node (``drivers.scan``) and judges it against the machine
file (:func:`judge`); ``run_check(settings)`` runs the drive system's commissioning (every SDO
write read back), the enable walk to Operation Enabled with target = actual position, a hold of
a few cycles that must not move, then disables. On the embedded default (``[bus] simulated``) the
simulated drives run in this process on the virtual bus, as in the service's motion process.

Verdicts per node: ``ok``; ``missing`` (a drive of the machine file that does not answer);
``mismatch`` (not a CiA 402 device, the configured mode or homing not supported, or a node on
the host's own id); ``fault`` (error register 0x1001 ≠ 0); ``unexpected`` (answers or beats but
is not in the machine file: reported, not a failure).
"""
from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

from drivers.config import MODES, BusConfig
from drivers.errors import DriveError
from drivers.protocol import codec
from drivers.scan import DEVICE_PROFILE_402, MODE_BIT_OF, NodeReport, mode_names

OK, MISSING, MISMATCH, FAULT, UNEXPECTED = "ok", "missing", "mismatch", "fault", "unexpected"
FAILING = (MISSING, MISMATCH, FAULT)
HOMING_MODE = 6
HOLD_CYCLES = 25


@dataclass(frozen=True)
class NodeVerdict:
    node_id: int
    axis: str | None
    verdict: str
    reasons: tuple[str, ...]
    report: NodeReport
    wants: tuple[str, ...] = ()  # the modes the machine file needs of this node


def judge(reports: tuple[NodeReport, ...], cfg: BusConfig) -> tuple[NodeVerdict, ...]:
    """The verdict of every node heard or expected (pure)."""
    axes = {a.node_id: a for a in cfg.axes}
    out = []
    for r in reports:
        ax = axes.get(r.node_id)
        if ax is None:
            if r.node_id == cfg.host_node_id:
                out.append(NodeVerdict(r.node_id, None, MISMATCH, (
                    f"node {r.node_id} is bus.host_node_id: the host's heartbeat would collide "
                    "with it",), r))
            else:
                out.append(NodeVerdict(r.node_id, None, UNEXPECTED, (
                    "not in the machine file (another device on the bus?)",), r))
            continue
        wants = (ax.mode, "hm")
        if not r.answered:
            out.append(NodeVerdict(r.node_id, ax.name, MISSING, (
                f"axis {ax.name} expects a drive at node {r.node_id}: "
                + (r.problems[0] if r.problems else "no answer"),), r, wants))
            continue
        reasons: list[str] = []
        verdict = OK
        if r.device_type is None:
            verdict = MISMATCH
            reasons.append("device type 0x1000 not readable: " + "; ".join(r.problems))
        elif r.device_type & 0xFFFF != DEVICE_PROFILE_402:
            verdict = MISMATCH
            reasons.append(f"device type 0x{r.device_type:08X}: profile "
                           f"{r.device_type & 0xFFFF} is not CiA 402 (402 = 0x0192)")
        if r.supported_modes is None:
            verdict = MISMATCH
            reasons.append("supported drive modes 0x6502 not readable")
        else:
            for name, mode in ((ax.mode, MODES[ax.mode]), ("hm", HOMING_MODE)):
                if not r.supported_modes >> MODE_BIT_OF[mode] & 1:
                    verdict = MISMATCH
                    what = f"axes.{ax.name}.mode = {ax.mode!r}" if name == ax.mode \
                        else f"homing (axes.{ax.name}.homing_method = {ax.homing_method})"
                    reasons.append(f"0x6502 = 0x{r.supported_modes:08X} "
                                   f"({' '.join(mode_names(r.supported_modes)) or 'none'}) lacks "
                                   f"{name}, needed for {what}")
        if r.error_register:
            if verdict == OK:
                verdict = FAULT
            last = f"; last error 0x{r.error_history[0] & 0xFFFF:04X}" if r.error_history else ""
            reasons.append(f"error register 0x{r.error_register:02X} "
                           f"{list(codec.register_bits(r.error_register))}{last}: "
                           "clear the cause, then reset the fault")
        out.append(NodeVerdict(r.node_id, ax.name, verdict, tuple(reasons), r, wants))
    return tuple(out)


@dataclass(frozen=True)
class ScanResult:
    interface: str
    channel: str
    listen_s: float
    verdicts: tuple[NodeVerdict, ...]

    @property
    def ok(self) -> bool:
        return not any(v.verdict in FAILING for v in self.verdicts)


@contextlib.contextmanager
def simulated_drives(settings, cfg: BusConfig) -> Iterator[object | None]:
    """The embedded default's simulated drives in this process (None on a real bus)."""
    if not settings.bus.simulated:
        yield None
        return
    from drivers.sim import SimulatedDrives

    from .motion import simulator_options

    sim = SimulatedDrives((cfg.interface, cfg.channel), cfg.node_ids,
                          **simulator_options(settings, cfg))
    with sim:
        yield sim


def run_scan(settings, listen_s: float = 1.0) -> ScanResult:
    """Scan the machine file's bus. Raises ``DriveError`` (e.g. ``can.CanError`` wrapped) when
    the bus cannot be opened."""
    import can

    from drivers.scan import BusProbe, scan

    cfg = settings.to_bus_config()
    with simulated_drives(settings, cfg):
        try:
            probe = BusProbe.open_channel(cfg.interface, cfg.channel, cfg.bitrate,
                                          cfg.sdo_timeout_s)
        except (can.CanError, OSError, ValueError) as exc:
            raise DriveError(f"cannot open {cfg.interface}:{cfg.channel}: {exc}") from exc
        with probe:
            reports = scan(probe, cfg.node_ids, listen_s)
    return ScanResult(cfg.interface, cfg.channel, listen_s, judge(reports, cfg))


@dataclass
class Step:
    name: str
    ok: bool | None = None  # None: not run
    detail: str = ""


@dataclass
class CheckResult:
    interface: str
    channel: str
    steps: list[Step] = field(default_factory=list)
    writes: list[tuple[int, int, int, int]] = field(default_factory=list)
    drives: list[dict] = field(default_factory=list)
    #: the cycle thread's scheduling policy ("fifo:80", "other") and whether the file asked FIFO
    sched: str = ""
    sched_fifo: bool = False
    #: which cycle runs a steady stream: "native (…)" or "python (why)" (drivers.native)
    cycle_core: str = ""

    @property
    def ok(self) -> bool:
        return all(s.ok for s in self.steps)


def _states(system) -> str:
    return ", ".join(f"{d.name} {d.state}" + (f" (0x{d.statusword:04X})" if d.statusword is not None
                                              else "") for d in system.snapshot().drives)


def run_check(settings, timeout_s: float | None = None) -> CheckResult:
    """Commission with read-back, enable without moving, hold, disable; close leaves the drives
    disabled and pre-operational. Every step runs only if the one before passed."""
    import can

    from drivers.system import DriveSystem

    cfg = settings.to_bus_config()
    with simulated_drives(settings, cfg):
        try:
            system = DriveSystem(cfg).open()
        except (can.CanError, OSError, ValueError) as exc:
            raise DriveError(f"cannot open {cfg.interface}:{cfg.channel}: {exc}") from exc
        try:
            return check_drives(system, cfg, timeout_s)
        finally:
            system.close()


def check_drives(system, cfg: BusConfig, timeout_s: float | None = None) -> CheckResult:
    """The steps of :func:`run_check` on an open ``drivers.system.DriveSystem``; the caller
    closes it (which disables the drives, also after a failed step)."""
    result = CheckResult(cfg.interface, cfg.channel,
                         [Step("commission"), Step("enable"), Step("hold"), Step("disable")])
    _check_steps(system, cfg, {s.name: s for s in result.steps}, result, timeout_s)
    result.sched, result.sched_fifo = system.cycler.sched, cfg.sched_fifo
    result.cycle_core = system.cycler.cycle_core_detail
    return result


def _check_steps(system, cfg: BusConfig, steps: dict[str, Step], result: CheckResult,
                 timeout_s: float | None) -> None:
    step = steps["commission"]
    try:
        t0 = time.monotonic()
        system.commission(timeout_s)
        result.writes = list(system.writes)
        per_node = {n: sum(1 for w in result.writes if w[0] == n) for n in cfg.node_ids}
        step.ok, step.detail = True, (
            f"{len(result.writes)} SDO writes read back ("
            + ", ".join(f"node {n}: {k}" for n, k in per_node.items())
            + f"), modes {', '.join(f'{a.name} {a.mode}' for a in cfg.axes)}, NMT operational, "
            f"TPDO1 from every drive in {time.monotonic() - t0:.1f} s")
    except DriveError as exc:
        result.writes = list(system.writes)
        step.ok, step.detail = False, str(exc)
        return
    step = steps["enable"]
    try:
        system.enable(timeout_s)
        start = system.actual_positions()
        step.ok, step.detail = True, f"{_states(system)}; positions {start.tolist()}"
    except DriveError as exc:
        step.ok, step.detail = False, str(exc)
        return
    step = steps["hold"]
    cy = system.cycler
    if not cy.wait_syncs(HOLD_CYCLES, HOLD_CYCLES * cfg.cycle_s * 20 + 2.0):
        step.ok, step.detail = False, f"fewer than {HOLD_CYCLES} SYNC cycles in time"
        return
    now = system.actual_positions()
    moved = [(a.name, int(n - s)) for a, s, n in zip(cfg.axes, start, now)
             if abs(int(n - s)) > cfg.start_tolerance]
    snap = system.snapshot().drives
    bad = [d for d in snap if d.state != "operation_enabled" or d.alarm]
    if moved or bad:
        step.ok = False
        step.detail = "; ".join(
            [f"axis {n} moved {m} counts while holding" for n, m in moved]
            + [f"axis {d.name} {d.state}" + (f": {d.last_fault.describe()}" if d.last_fault else "")
               for d in bad])
        return
    step.ok, step.detail = True, (
        f"{HOLD_CYCLES} cycles enabled at target = actual, no axis moved more than "
        f"{cfg.start_tolerance} counts, largest following error "
        f"{max(abs(d.following_error) for d in snap)} counts")
    step = steps["disable"]
    try:
        system.disable(timeout_s)
        result.drives = [{"axis": d.name, "node_id": d.node_id, "state": d.state,
                          "position": d.actual} for d in system.snapshot().drives]
        step.ok, step.detail = True, _states(system)
    except DriveError as exc:
        step.ok, step.detail = False, str(exc)
