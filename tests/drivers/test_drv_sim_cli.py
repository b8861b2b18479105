"""drives-sim CLI (main(argv)) and ENOBUFS handling of the cycle thread."""
import csv
import os
import signal
import threading

import can
from drv_support import SIM_SYNC_LOSS_PERIODS, EnobufsBus, applied_rows, make_config, ramp

from drivers.protocol import codec
from drivers.sim.cli import main
from drivers.transport.virtual_io import open_can


def test_cli_runs_until_sigterm_and_writes_trace(tmp_path, can_channel):
    interface, channel = can_channel
    trace = tmp_path / "trace.csv"
    problems = []
    bus = open_can(interface, channel)  # listening before the nodes boot

    def wait_heartbeats(state: bytes) -> bool:
        seen = set()
        while seen != {1, 2, 3, 4}:
            m = bus.recv(5)
            if m is None:
                return False
            if m.arbitration_id & 0x780 == 0x700 and bytes(m.data) == state:
                seen.add(m.arbitration_id & 0x7F)
        return True

    def host():
        try:
            if not wait_heartbeats(b"\x00"):
                problems.append("no boot-up")
                return
            bus.send(can.Message(arbitration_id=0, data=codec.encode_nmt(codec.NmtCommand.START),
                                 is_extended_id=False))
            if not wait_heartbeats(b"\x05"):
                problems.append("not operational")
                return
            for _ in range(3):
                bus.send(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False))
            if not wait_heartbeats(b"\x05"):  # frames are handled in order: SYNCs are done
                problems.append("silent after SYNC")
        finally:
            os.kill(os.getpid(), signal.SIGTERM)

    t = threading.Thread(target=host)
    t.start()
    try:
        rc = main(["--interface", interface, "--channel", channel, "--nodes", "1,2,3,4",
                   "--trace", str(trace)])
    finally:
        t.join()
        bus.shutdown()
    assert rc == 0 and not problems
    rows = list(csv.reader(trace.open()))
    assert rows[0] == ["sync", "t_s", "target_1", "target_2", "target_3", "target_4"]
    assert [r[0] for r in rows[1:]] == ["0", "1", "2"]


def test_enobufs_is_retried_and_counted(can_channel):
    cfg = make_config(*can_channel)
    from drivers.lifecycle import open_bus
    from drivers.sim import SimulatedDrives
    from drivers.system import DriveSystem
    bus = EnobufsBus(open_bus(cfg.interface, cfg.channel), 0, spaced=True)
    try:
        with SimulatedDrives(can_channel, (1, 2, 3, 4), sync_loss_periods=SIM_SYNC_LOSS_PERIODS) as sim, \
                DriveSystem(cfg, bus=bus) as ds:
            ds.commission()
            ds.enable()
            tg = ramp(ds.actual_positions(), [20, 20, 20, 20], 200)
            h = ds.start_stream(tg)
            bus.fail = 5
            res = h.wait(10)
            assert res.reason == "completed", res.message
            assert h.snapshot().enobufs_retries >= 5
            assert (applied_rows(sim, h.first_sync, len(tg)) == tg).all()
    finally:
        bus.shutdown()


def test_cli_refuses_a_sched_fifo_priority_outside_1_to_99(capsys):
    assert main(["--interface", "virtual", "--channel", "x", "--sched-fifo", "0"]) == 2
    err = capsys.readouterr().err
    assert "--sched-fifo: 0 is not a priority within 1..99" in err and err.count("\n") == 1
