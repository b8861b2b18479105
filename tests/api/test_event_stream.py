"""The job event stream for a new subscriber: ``?last_event_id=`` from a status just read gives
only what came after it (a browser's new EventSource sends no header); a heartbeat every second
of silence; progress carries the drives' actual positions in engineering units."""
from __future__ import annotations

from .support import OP, VW, events_until, is_state, parse_sse
from .test_faults_and_events import running_past
from .test_job_lifecycle import plan, start


def test_a_new_subscriber_starts_after_the_status_it_read(homed):
    client = homed
    job = start(client, plan(client)["id"])
    events_until(client, job["id"], running_past(20))
    status = client.get(f"/api/v1/jobs/{job['id']}", headers=VW).json()
    mark = status["last_event_id"]
    with client.stream("GET", f"/api/v1/jobs/{job['id']}/events?last_event_id={mark}",
                       headers={**VW, "Accept-Encoding": "gzip"}) as r:
        assert "content-encoding" not in r.headers  # never buffered by the compression
        events = []
        for ev in parse_sse(r.iter_lines()):
            events.append(ev)
            if len([e for e in events if "id" in e]) >= 3:
                break
    assert events[0]["event"] == "snapshot"
    ids = [int(e["id"]) for e in events if "id" in e]
    assert ids[0] == mark + 1, (mark, ids)
    # the header of a reconnect wins over the query of the first request
    later = events_until(client, job["id"], lambda e: "id" in e, last_id=str(mark + 2))
    assert int(later[-1]["id"]) == mark + 3
    progress = [e for e in events if e["event"] == "progress"]
    pos = progress[-1]["data"]["position"]
    assert len(pos) == 4 and all(isinstance(v, float) for v in pos)
    ppu = client.app.state.ctx.machine.pulses_per_unit
    drives = client.app.state.ctx.hardware.actual_positions()
    assert abs(pos[0] - drives[0] / ppu[0]) < 200.0  # the same frame, moments apart
    events_until(client, job["id"], is_state("completed", "faulted"))


def test_a_silent_stream_carries_a_heartbeat_every_second(homed, monkeypatch):
    """A job whose runner publishes nothing for a while (commissioning, enabling): the stream
    still carries an event each second, so a client tells a quiet job from a frozen service."""
    client = homed
    job = start(client, plan(client)["id"])
    events_until(client, job["id"], is_state("completed", "faulted"))
    status = client.get(f"/api/v1/jobs/{job['id']}", headers=VW).json()
    # the settled job's stream, held open as if it were still active, with nothing new to say
    monkeypatch.setattr(client.app.state.ctx.runner, "state_of", lambda _id: "running")
    beats: list[dict] = []

    def second_beat(ev: dict) -> bool:
        beats.append(ev)
        return sum(e["event"] == "heartbeat" for e in beats) >= 2

    events_until(client, job["id"], second_beat, last_id=str(status["last_event_id"]))
    assert [e["event"] for e in beats] == ["snapshot", "heartbeat", "heartbeat"], beats
    assert all("id" not in e and isinstance(e["data"]["at"], float) for e in beats[1:])
    assert beats[2]["data"]["at"] - beats[1]["data"]["at"] >= 0.9


def test_an_abort_ends_with_who_stopped_it(homed):
    client = homed
    job = start(client, plan(client)["id"])
    events_until(client, job["id"], running_past(20))
    assert client.post(f"/api/v1/jobs/{job['id']}/abort", headers=OP).status_code == 202
    events_until(client, job["id"], is_state("aborted", "faulted"))
    final = client.get(f"/api/v1/jobs/{job['id']}", headers=VW).json()
    assert final["reason"] == "abort by operator: stopped along the path", final["reason"]
