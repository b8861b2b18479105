"""``moldclean drives scan`` and ``moldclean drives check``: commissioning tools for a real bus.

    moldclean drives scan  [--machine FILE] [--listen-s S] [--json]
    moldclean drives check [--machine FILE] [--timeout-s S] [--json]

Exit codes: 0 every drive of the machine file matches (scan) / every step passed (check);
4 a drive missing, mismatching or in fault, a failed step, or a bus that cannot be opened;
2 invalid input (machine file, arguments). Run them with the service stopped: ``check`` resets
the communication of every node (NMT) and produces SYNC like the service does.
"""
from __future__ import annotations

import argparse
import json

from .exits import Exit, fail


def add_parser(subparsers) -> None:
    """Add ``drives scan`` and ``drives check`` to the ``moldclean`` sub-command parsers."""
    dr = subparsers.add_parser("drives", help="commissioning: scan the bus, check the drives")
    sub = dr.add_subparsers(dest="drives_command", required=True)
    sc = sub.add_parser("scan", help="list the nodes on the bus and compare them with the "
                                     "machine file (reads by SDO only, changes nothing)")
    sc.add_argument("--machine", metavar="FILE", default=None,
                    help="machine config (default: the embedded simulator config)")
    sc.add_argument("--listen-s", type=_positive, default=1.0, metavar="S",
                    help="how long to listen for heartbeats before reading (default 1.0 s)")
    sc.add_argument("--json", action="store_true", help="print one JSON document")
    sc.set_defaults(func=cmd_scan)
    ck = sub.add_parser("check", help="commission with read-back, enable without moving, hold, "
                                      "then disable")
    ck.add_argument("--machine", metavar="FILE", default=None,
                    help="machine config (default: the embedded simulator config)")
    ck.add_argument("--timeout-s", type=_positive, default=None, metavar="S",
                    help="time-out of each waiting step (default: the machine file's "
                         "bus.boot_timeout_ms for commissioning, 8 x bus.state_step_timeout_ms "
                         "for the enable walk, 2 x for the disable)")
    ck.add_argument("--json", action="store_true", help="print one JSON document")
    ck.set_defaults(func=cmd_check)


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0 < v <= 600:
        raise argparse.ArgumentTypeError(f"{text!r} must be within 0..600 s")
    return v


def _settings(machine: str | None):
    from ..config.settings import load_settings

    return load_settings(machine)


def _hex(v: int | None, width: int = 8) -> str:
    return "—" if v is None else f"0x{v:0{width}X}"


def cmd_scan(args: argparse.Namespace) -> int:
    from drivers.errors import DriveError

    from ..config.settings import SettingsError
    from ..hardware.commission import run_scan

    try:
        settings = _settings(args.machine)
    except SettingsError as exc:
        return fail(Exit.INVALID, str(exc))
    try:
        result = run_scan(settings, args.listen_s)
    except DriveError as exc:
        return fail(Exit.FAULT, str(exc))
    machine = args.machine or "embedded default"
    if args.json:
        print(json.dumps(scan_json(result, machine), indent=1))
    else:
        print_scan(result, machine)
    return Exit.OK if result.ok else Exit.FAULT


def scan_json(result, machine: str) -> dict:
    nodes = []
    for v in result.verdicts:
        r = v.report
        nodes.append({
            "node_id": v.node_id, "axis": v.axis, "verdict": v.verdict, "reasons": list(v.reasons),
            "heartbeats": r.heartbeats,
            "nmt_state": None if r.nmt_state is None else r.nmt_state.name.lower(),
            "heartbeat_period_ms": r.heartbeat_period_ms, "answered": r.answered,
            "device_type": r.device_type, "identity": dict(r.identity),
            "supported_modes": r.supported_modes, "error_register": r.error_register,
            "error_history": None if r.error_history is None else list(r.error_history),
            "problems": list(r.problems)})
    return {"machine": machine, "interface": result.interface, "channel": result.channel,
            "listen_s": result.listen_s, "ok": result.ok, "nodes": nodes}


def print_scan(result, machine: str) -> None:
    from drivers.scan import mode_names

    heard = sum(1 for v in result.verdicts if v.report.heard)
    expected = sum(1 for v in result.verdicts if v.axis is not None)
    print(f"bus {result.interface}:{result.channel} ({machine}); listened {result.listen_s:g} s: "
          f"{heard} node(s) heard, {expected} drive(s) in the machine file")
    for v in result.verdicts:
        r = v.report
        name = f"axis {v.axis}" if v.axis else "not in the machine file"
        print(f"node {v.node_id} ({name}): {v.verdict.upper()}")
        nmt = r.nmt_state.name.lower() if r.nmt_state is not None else "no heartbeat heard"
        period = f", heartbeat every {r.heartbeat_period_ms:g} ms" if r.heartbeat_period_ms else ""
        print(f"  nmt           {nmt}{period}")
        if r.answered:
            print(f"  device type   {_hex(r.device_type)}")
            print("  identity      " + " ".join(f"{k} {_hex(val)}" for k, val in r.identity))
            modes = "—" if r.supported_modes is None else \
                f"{_hex(r.supported_modes)} ({' '.join(mode_names(r.supported_modes)) or 'none'})"
            wants = f"; needs {' + '.join(v.wants)}" if v.wants else ""
            print(f"  modes 0x6502  {modes}{wants}")
            hist = ("not readable" if r.error_history is None else
                    "empty" if not r.error_history else
                    " ".join(f"0x{e & 0xFFFF:04X}" for e in r.error_history) + " (newest first)")
            print(f"  errors        register {_hex(r.error_register, 2)}, history {hist}")
        for why in v.reasons:
            print(f"  -> {why}")
        if r.answered:
            groups: dict[str, list[str]] = {}
            for p in r.problems:
                obj, _, why = p.partition(" ")
                groups.setdefault(why, []).append(obj)
            for why, objs in groups.items():
                print(f"  (not read: {' '.join(objs)} {why})")
    failing = [v for v in result.verdicts if v.verdict in ("missing", "mismatch", "fault")]
    matched = sum(1 for v in result.verdicts if v.axis is not None and v.verdict == "ok")
    print(f"scan: {matched} of {expected} drive(s) match"
          + (f"; {len(failing)} need attention" if failing else ""))


def cmd_check(args: argparse.Namespace) -> int:
    from drivers.errors import DriveError

    from ..config.settings import SettingsError
    from ..hardware.commission import run_check

    try:
        settings = _settings(args.machine)
    except SettingsError as exc:
        return fail(Exit.INVALID, str(exc))
    try:
        result = run_check(settings, args.timeout_s)
    except DriveError as exc:
        return fail(Exit.FAULT, str(exc))
    machine = args.machine or "embedded default"
    if args.json:
        print(json.dumps({
            "machine": machine, "interface": result.interface, "channel": result.channel,
            "ok": result.ok,
            "steps": [{"name": s.name, "ok": s.ok, "detail": s.detail} for s in result.steps],
            "writes": [{"node_id": n, "index": i, "sub": s, "value": val}
                       for n, i, s, val in result.writes],
            "drives": result.drives, "cycle_thread_policy": result.sched,
            "cycle_core": result.cycle_core}, indent=1))
    else:
        print(f"bus {result.interface}:{result.channel} ({machine})")
        for s in result.steps:
            mark = "not run" if s.ok is None else "ok" if s.ok else "FAILED"
            print(f"{s.name:<11} {mark}" + (f": {s.detail}" if s.detail else ""))
        print(f"cycle thread: {result.sched or '?'}" + (
            "  (bus.sched_fifo = true was NOT granted: needs CAP_SYS_NICE or an rtprio limit, and "
            "an RT budget in cgroup v1 containers; see docs/deployment.md)"
            if result.sched_fifo and not result.sched.startswith("fifo") else ""))
        print(f"cycle core: {result.cycle_core or '?'}")
        print("check: " + ("every drive commissioned, enabled without moving and disabled again"
                           if result.ok else "failed; the drives were left disabled"))
    return Exit.OK if result.ok else Exit.FAULT
