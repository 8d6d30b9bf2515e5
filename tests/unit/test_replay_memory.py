"""The replay reads a recording into an index of its file (dashboard.eventlog) where it held every
message as a wire struct: the scene it shows at any play position and after any seek is the one
the old replay showed (kept here, as it was, as the oracle), and what it holds a message is a few
numbers, not the message."""

from __future__ import annotations

import dataclasses
import json
import math
import re
import tracemalloc

import numpy as np
import pytest

from agents import wire
from dashboard.model import SceneModel
from dashboard.replay import Event, Replay, events_from_topics, load_replay
from deploy.record import to_json_obj
from deploy.scenario import load_scenario
from mocap_sim.recording import collector_paused, load_recording
from tests.unit.test_recording_streams import MS, _fleet_recording, _write


# -- the replay as it was (the oracle) --------------------------------------------------------------
class OldReplay:
    """dashboard.replay.Replay before the event log (commit 4b0b6da), on a list of Events."""

    SEEK_FRAME_STEP_S = 0.05
    END_AFTER_LAST_FRAME_S = 0.02

    def __init__(self, events, make_model, *, speed=1.0):
        frames = [ev.t for ev in events if isinstance(ev.msg, wire.MocapFrame)]
        if frames:
            end = frames[-1] + self.END_AFTER_LAST_FRAME_S
            events = [ev for ev in events if ev.t <= end]
        self.first_frame_t = frames[0] if frames else 0.0
        self.events = events
        self.make_model = make_model
        self.speed = float(speed)
        self.duration = events[-1].t if events else 0.0
        self.now = 0.0
        self.playing = True
        self._next = 0

    @property
    def at_end(self):
        return self._next >= len(self.events) and self.now >= self.duration

    def _apply(self, model, ev):
        if ev.key == "":
            model.on_alive(*ev.msg)
        else:
            model.feed(ev.msg, ev.t)

    def advance(self, model, wall_dt):
        if self.playing:
            self.feed_until(model, min(self.duration, self.now + wall_dt * self.speed))
            if self.now >= self.duration:
                self.playing = False

    def feed_until(self, model, t):
        while self._next < len(self.events) and self.events[self._next].t <= t:
            self._apply(model, self.events[self._next])
            self._next += 1
        self.now = max(self.now, t)

    def seek(self, t):
        t = min(max(self.first_frame_t, float(t)), self.duration)
        model = self.make_model()
        latest: dict[str, Event] = {}
        last_frame_t = -float("inf")
        k = 0
        while k < len(self.events) and self.events[k].t <= t:
            ev = self.events[k]
            k += 1
            if ev.key == "":
                self._apply(model, ev)
                robot = wire.robot_of_alive(ev.msg[0])
                if robot is not None and not ev.msg[1]:
                    latest = {key: e for key, e in latest.items() if not _from_robot(e.msg, robot)}
            elif isinstance(ev.msg, wire.FaultEvent):  # (a log: every event, since the panel lists the faults)
                self._apply(model, ev)
            elif isinstance(ev.msg, wire.MocapFrame):
                latest[ev.key] = ev
                if ev.t - last_frame_t >= self.SEEK_FRAME_STEP_S:
                    last_frame_t = ev.t
                    self._apply(model, ev)
            else:
                latest[ev.key] = ev
        for ev in sorted(latest.values(), key=lambda e: e.t):
            self._apply(model, ev)
        self._next = k
        self.now = t
        return model


def _from_robot(msg, robot):
    if isinstance(msg, wire.LeaderState):
        return robot == wire.LEADER_ID
    return not isinstance(msg, wire.MocapFrame) and getattr(msg, "sender", None) == robot


def old_load_replay(path):
    with collector_paused():
        scenario, topics = load_recording(path)
        return scenario, events_from_topics(topics)


# -- a recording with everything a replay shows -----------------------------------------------------
def _recording(sc) -> list[tuple[str, int, bytes]]:
    """test_recording_streams' recording (a pause, a world reset, a mocap bridge started again,
    forged and reordered messages, several streams logged at the same time), with tokens that go
    and come back within its timeline: follower 2 killed and restarted, the leader's token gone a
    moment, followers 1 and 3 restarted quicker than a frame, other processes' tokens; a leader
    state stream; control messages. And a telemetry of follower 1 with a new offset logged at the
    time of a frame (4.4 s), after follower 1's token went and came back: a seek feeds the latest
    samples of equal time in the order their streams came since they were last left out, here
    the frame (its E with the offset before) and then the telemetry, though follower 1's
    telemetry stream began before the frames (its first message is the file's first)."""
    out = _fleet_recording(sc)
    fleet = sc.spec.fleet
    alive = f"{wire.fleet_prefix(fleet)}/alive"
    V = wire.PROTOCOL_VERSION

    def put(key, log_ns, obj):
        out.append((key, log_ns, json.dumps(obj).encode()))

    def tel(seq, log_ns, xi_x):
        return to_json_obj(wire.Telemetry(
            version=V, sender=1, seq=seq, stamp=0.0, wall=1000.0 + log_ns * 1e-9, ex=0, ey=0, x_e=0, y_e=0, th_e=0,
            grad_x=0, grad_y=0, gain_min=1.0, gain_max=1.0, xi_x=xi_x, xi_y=0.0, links=[], watchdog="ok",
            compute_ms=0, latency_ms=0, rejected=0))

    out.insert(0, (wire.telemetry_key(fleet, 1), 0, json.dumps(tel(0, 0, -1.0)).encode()))
    put(wire.telemetry_key(fleet, 1), 4400 * MS, tel(1000, 4400 * MS, -2.5))

    for name in ("world", "recorder", *map(str, range(sc.n_followers + 1))):
        put(alive, 0, {"name": name, "alive": True})
    for ms, name, up in [(505, "2", False), (905, "2", True), (1502, "0", False), (1603, "0", True),
                         (2001, "1", False), (2001, "3", False), (2004, "1", True), (2006, "3", True),
                         (3000, "world", False), (4305, "1", False), (4307, "1", True), (4500, "2", False),
                         (4700, "2", True)]:
        put(alive, ms * MS, {"name": name, "alive": up})
    for k in range(0, 240, 3):  # (the leader's state, now and then; not while its token is gone)
        ns = (k * 10 + 1) * MS if k < 120 else 4_200 * MS + ((k - 120) * 10 + 1) * MS
        put(wire.leader_key(fleet), ns, to_json_obj(wire.LeaderState(
            version=V, sender=0, seq=k, stamp=0.01 * k, wall=1000.0 + ns * 1e-9, x=0.01 * k, y=0.0, theta=0.0, v=0.1,
            w=0.0, dx=0.1, dy=0.0, dtheta=0.0)))
    put(wire.ctl_robot_key(fleet, 2), 700 * MS, to_json_obj(wire.SetLink(version=V, peer=1, up=False)))
    put(wire.ctl_mocap_key(fleet), 750 * MS, to_json_obj(wire.WorldControl(version=V, action="pause")))
    return out


def _plain(x):
    """A scene as plain values to compare (NaN as a string: NaN != NaN)."""
    if dataclasses.is_dataclass(x):
        return {f.name: _plain(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, float) and math.isnan(x):
        return "nan"
    return x


def _state(model: SceneModel, now: float):
    """Everything the renderer reads (the scene with its details and trails), and what the
    panel's controls read of the model."""
    return _plain(model.scene(now)), sorted(model.alive), model.edge_labels


@pytest.fixture
def recorded(scenarios_dir, tmp_path):
    sc = load_scenario(scenarios_dir / "paper-avoidance-faults.toml")
    path = tmp_path / "x.mcap"
    _write(path, (scenarios_dir / "paper-avoidance-faults.toml").read_text(), _recording(sc))
    return sc, path


def test_the_replay_shows_what_the_old_one_showed_at_every_play_position_and_after_every_seek(recorded):
    sc, path = recorded
    _, old_events = old_load_replay(path)
    _, log = load_replay(path)
    assert len(log) == len(old_events) > 1800
    make = lambda: SceneModel.from_scenario(sc)  # noqa: E731
    old, new = OldReplay(old_events, make, speed=1.5), Replay(log, make, speed=1.5)
    assert (new.duration, new.first_frame_t, len(new.events)) == (old.duration, old.first_frame_t, len(old.events))
    assert [new.events.message(i) for i in range(len(new.events))] == [ev.msg for ev in old.events]
    m_old, m_new = make(), make()
    compared = 0
    while not old.at_end:  # playing from the start, 20 updates a second
        old.advance(m_old, 0.05)
        new.advance(m_new, 0.05)
        assert (new.now, new.playing, new.at_end) == (old.now, old.playing, old.at_end)
        assert _state(m_new, new.now) == _state(m_old, old.now), f"at {old.now} s"
        compared += 1
    assert new.at_end and compared > 60
    # seeks: into the pause, across the reset and the bridge's restart, into a robot's down time,
    # just after tokens came back, between samples logged at the same time, before the first frame,
    # past the end; then playing on from there
    for t in (0.42, 0.51, 0.6, 0.83, 0.95, 1.2, 1.55, 1.65, 2.002, 2.005, 2.0105, 3.1, 4.25, 4.401, 4.6, 4.8, 0.0, -1.0,
              old.duration / 2, old.duration, 1e9):
        m_old, m_new = old.seek(t), new.seek(t)
        assert (new.now, new._next) == (old.now, old._next)
        assert _state(m_new, new.now) == _state(m_old, old.now), f"after a seek to {t} s"
        old.playing = new.playing = True
        for _ in range(6):
            old.advance(m_old, 0.05)
            new.advance(m_new, 0.05)
            assert _state(m_new, new.now) == _state(m_old, old.now), f"at {old.now} s, after a seek to {t} s"
    # and a seek to the time of every token change, and of every latest sample before it
    for ev in old.events:
        if ev.key == "":
            for t in (ev.t, np.nextafter(ev.t, -np.inf)):
                assert _state(new.seek(t), new.now) == _state(old.seek(t), old.now), f"after a seek to {t} s"


def test_a_list_of_events_replays_as_the_recording_does(recorded):
    """Replay takes the events in memory too (events_from_topics): the same scenes."""
    sc, path = recorded
    _, events = old_load_replay(path)
    make = lambda: SceneModel.from_scenario(sc)  # noqa: E731
    old, new = OldReplay(events, make), Replay(events, make)
    for t in (0.5, 1.55, 2.005, 4.6):
        assert _state(new.seek(t), new.now) == _state(old.seek(t), old.now)


def test_a_replay_holds_a_few_numbers_a_message_not_the_message(scenarios_dir, tmp_path):
    """The replay held every message as a wire struct in an Event (and, while loading, as its JSON
    object too): an hour of a 6-follower fleet at 50 Hz (3.7 million messages) took 7.1 GiB before
    its page served. It holds an index of the file (dashboard.eventlog). Measured per message as
    the growth from a recording to one four times as long (a load's own costs, a scenario parsed,
    are the same for both; the last chunks read, 4 at most, are not counted): 52 bytes at the peak, 39 held after a seek to
    the end (the frames a seek feeds kept among them), where the old replay held 690 and peaked
    at 1,780."""
    from tests.unit.test_recording_memory import _fleet_recording as fleet_recording

    toml = (scenarios_dir / "paper-formation.toml").read_text()
    sc = load_scenario(scenarios_dir / "paper-formation.toml")
    make = lambda: SceneModel.from_scenario(sc)  # noqa: E731

    def measure(ticks):
        path = tmp_path / f"fleet-{ticks}.mcap"
        messages = fleet_recording(path, toml, ticks)
        Replay(load_replay(path)[1], make)  # (what a first load imports is not counted)
        tracemalloc.start()
        try:
            base, _ = tracemalloc.get_traced_memory()
            replay = Replay(load_replay(path)[1], make)
            model = replay.seek(replay.duration)  # (what a seek builds and keeps is counted)
            del model
            getattr(replay.events, "_chunks", {}).clear()  # (not the chunks read last: 4 at most, for any length)
            held, peak = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
        assert len(replay.events) == messages
        assert replay.seek(replay.duration).scene(replay.now).panel.sim_time == pytest.approx((ticks - 1) * 0.01)
        return messages, held - base, peak - base

    n1, held1, peak1 = measure(1000)
    n2, held2, peak2 = measure(4000)
    per_message, peak_per_message = (held2 - held1) / (n2 - n1), (peak2 - peak1) / (n2 - n1)
    assert per_message < 50 and peak_per_message < 150, \
        f"{per_message:.0f} bytes held a message, {peak_per_message:.0f} at the peak"


def _events(log):
    return [(log.t[i], log.topics[log.topic[i]] if log.topic[i] >= 0 else "", log.message(i)) for i in range(len(log))]


@pytest.mark.parametrize("form", ["unchunked", "cut short", "lz4, small chunks"])
def test_a_recording_of_another_form_gives_the_old_replays_events(scenarios_dir, tmp_path, form, caplog):
    """Messages outside chunks (read from the file where they are), a file whose writer did not
    finish (read up to its last complete chunk, as before), other compressions and chunk sizes."""
    from mcap.writer import CompressionType, Writer

    sc = load_scenario(scenarios_dir / "paper-avoidance-faults.toml")
    path = tmp_path / "x.mcap"
    with path.open("wb") as f:
        w = Writer(f, chunk_size=2048, compression=CompressionType.LZ4) if form.startswith("lz4") else \
            Writer(f, use_chunking=False) if form == "unchunked" else Writer(f, chunk_size=8192)
        w.start()
        w.add_metadata("scenario", {"toml": (scenarios_dir / "paper-avoidance-faults.toml").read_text()})
        schema = w.register_schema("x", "jsonschema", b"{}")
        channels: dict[str, int] = {}
        for key, log_time, data in _recording(sc):
            if key not in channels:
                channels[key] = w.register_channel(key, "json", schema)
            w.add_message(channels[key], log_time=log_time, data=data, publish_time=log_time)
        w.finish()
    if form == "cut short":
        data = path.read_bytes()
        path.write_bytes(data[:len(data) * 3 // 5])
    _, old_events = old_load_replay(path)
    _, log = load_replay(path)
    assert _events(log) == [(ev.t, ev.key, ev.msg) for ev in old_events] and len(log) > 500
    if form == "cut short":
        assert "the file ends early" in caplog.text
    make = lambda: SceneModel.from_scenario(sc)  # noqa: E731
    old, new = OldReplay(old_events, make), Replay(log, make)
    for t in (0.3, 0.55, 1.0, old.duration):
        assert _state(new.seek(t), new.now) == _state(old.seek(t), old.now)


def test_a_file_that_is_no_recording_is_refused_in_one_line(tmp_path):
    from mocap_sim.recording import RecordingError

    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all")
    (tmp_path / "empty.mcap").write_bytes(b"")
    (tmp_path / "cut.mcap").write_bytes(b"\x89MCAP0\r\n\x01\x10")  # (the magic, then a record cut short)
    (tmp_path / "half.mcap").write_bytes(b"\x89MC")
    # (mcap's own words were "EndOfFile" and "unpack requires a buffer of 8 bytes")
    for path, says in ((tmp_path / "junk.mcap", "not a readable MCAP file (it does not begin as an MCAP file does)"),
                       (tmp_path / "empty.mcap", "not a readable MCAP file (the file is empty)"),
                       (tmp_path / "cut.mcap", "not a readable MCAP file (it ends before its first message: cut short)"),
                       (tmp_path / "half.mcap", "not a readable MCAP file (it ends before its first message: cut short)"),
                       (tmp_path, "cannot read: a directory"), (tmp_path / "nope.mcap", "cannot read")):
        with pytest.raises(RecordingError, match=re.escape(f"{path}: {says}")):
            load_replay(path)
