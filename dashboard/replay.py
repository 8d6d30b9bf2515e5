"""Replaying an MCAP recording (``formation record`` / ``run --record``) into the scene model.

The recording holds every message as JSON (see :mod:`deploy.record`); here they become wire
messages again and are fed to a :class:`dashboard.model.SceneModel` on the recording's own clock
(the recorder's receive time), so the replay shows what a dashboard would have shown live,
resets and pauses included. No viser, no zenoh.

A recording is not held in memory: :func:`load_replay` reads it into an index of its file
(:mod:`dashboard.eventlog`, about 30 bytes a message, where the decoded messages took about 2 KB
each: 7 GiB for an hour of a 6-follower fleet at 50 Hz), and a message is read from the file when
the play head passes it. A seek needs, besides the frames 50 ms apart and the tokens' changes up
to the time sought, the latest sample of every stream there; it finds them in each stream's
event indices (a search, not a pass over the recording) and reads only those.
"""

from __future__ import annotations

import logging
import math
import typing
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import msgspec
import numpy as np

from agents import wire
from dashboard.eventlog import KIND_ALIVE, KIND_FRAME, NO_ROBOT, EventLog, ListLog
from dashboard.model import SceneModel
from mocap_sim.recording import as_array

log = logging.getLogger("formation.dashboard")

_BY_TAG: dict[str, type[msgspec.Struct]] = {
    cls.__struct_config__.tag: cls for cls in typing.get_args(wire.Message)  # type: ignore[misc]
}


def message_from_json(obj: dict) -> msgspec.Struct:
    """The wire message a recorded JSON object stands for.

    Raises:
        ValueError: no known ``type`` tag, or fields that do not fit the message.
    """
    cls = _BY_TAG.get(obj.get("type"))  # type: ignore[arg-type]
    if cls is None:
        raise ValueError(f"not a wire message: type {obj.get('type')!r}")
    try:
        return msgspec.convert(as_array(obj, cls), cls)
    except msgspec.ValidationError as exc:
        raise ValueError(f"a recorded {cls.__name__} does not fit the protocol: {exc}") from None


@dataclass(frozen=True)
class Event:
    t: float  # s since the first recorded message (recording clock)
    key: str  # the topic (key expression); "" for liveliness changes
    msg: object  # a wire message, or (name, up) for liveliness


def events_from_topics(topics: dict[str, list[tuple[int, dict]]]) -> list[Event]:
    """Every recorded message as an :class:`Event`, in recording order.

    Liveliness changes come from the recorder's ``<prefix>/alive`` channel; messages that do not
    convert are counted and logged once.
    """
    raw: list[tuple[int, str, object]] = []
    bad = 0
    for topic, items in topics.items():
        alive = topic.endswith("/alive")
        for log_ns, obj in items:
            if alive:
                raw.append((log_ns, "", (str(obj.get("name")), bool(obj.get("alive")))))
                continue
            try:
                raw.append((log_ns, topic, message_from_json(obj)))
            except ValueError as exc:
                if bad == 0:
                    log.warning("replay: skipping recorded messages that do not convert (first: %s)", exc)
                bad += 1
    raw.sort(key=lambda e: e[0])
    if not raw:
        return []
    t0 = raw[0][0]
    return [Event((ns - t0) * 1e-9, key, msg) for ns, key, msg in raw]


class Replay:
    """A play head over a recording's events (an :class:`dashboard.eventlog.EventLog`, or a
    list of :class:`Event` in time order).

    ``now`` is the recording's clock (s since its first message); it stands in for the wall clock
    of a live dashboard (frame rate, telemetry timeouts). ``speed`` K plays K times as fast as the
    run was recorded.
    """

    SEEK_FRAME_STEP_S = 0.05  # when seeking, frames are fed every 50 ms of recording (trails, plots)
    # the timeline ends this long after the last frame: the answers to it are in, the shutdown that
    # follows (every robot's "no-frames" telemetry, the tokens going) is not shown as the run's end
    END_AFTER_LAST_FRAME_S = 0.02

    def __init__(self, events: EventLog | list[Event], make_model: Callable[[], SceneModel], *,
                 speed: float = 1.0) -> None:
        if not speed > 0:
            raise ValueError(f"replay speed must be > 0, got {speed}")
        events = events if isinstance(events, EventLog) else ListLog(events)
        frames = np.flatnonzero(events.kind == KIND_FRAME)
        if frames.size:
            n = int(np.searchsorted(events.t, events.t[frames[-1]] + self.END_AFTER_LAST_FRAME_S, side="right"))
            if n < len(events):
                events = events.truncated(n)
        self.first_frame_t = float(events.t[frames[0]]) if frames.size else 0.0
        # the simulated times (the frames' stamps) of the first and the last frame, or None
        self.sim_span = self._stamps(events, frames[0], frames[-1]) if frames.size else None
        self.events = events
        self.make_model = make_model
        self.speed = float(speed)
        self.duration = float(events.t[-1]) if len(events) else 0.0
        self.now = 0.0
        self.playing = True
        self._next = 0
        # what a seek feeds besides the latest sample of each stream: the frames SEEK_FRAME_STEP_S
        # apart (each the first frame at least that long after the one before) and the tokens' changes
        sampled, last = [], -math.inf
        for i, t in zip(frames.tolist(), events.t[frames].tolist()):
            if t - last >= self.SEEK_FRAME_STEP_S:
                sampled.append(i)
                last = t
        self._sampled = np.array(sampled, dtype=np.int64)
        events.keep(self._sampled)
        self._alive = np.flatnonzero(events.kind == KIND_ALIVE)
        # the launcher's fault events: a log, not a state; a seek feeds every one up to its time, in
        # order with the frames (a world reset between them is logged where it came)
        self._fault_topics = {k for k, topic in enumerate(events.topics) if topic.endswith(wire.FAULT_EVENTS_TOPIC)}
        self._faults = np.sort(np.concatenate([np.zeros(0, dtype=np.int64)] + [
            idx.astype(np.int64) for k, idx in enumerate(events.topic_events()) if k in self._fault_topics]))
        gone = [(int(i), wire.robot_of_alive(name)) for i in self._alive.tolist()
                for name, up in (events.message(int(i)),) if not up]
        self._gone = np.array([i for i, r in gone if r is not None], dtype=np.int64)  # a robot's token went
        self._gone_robot = np.array([r for _i, r in gone if r is not None], dtype=np.int64)

    @staticmethod
    def _stamps(events: EventLog, first: int, last: int) -> tuple[float, float] | None:
        msgs = events.message(int(first)), events.message(int(last))
        if not all(isinstance(m, wire.MocapFrame) for m in msgs):
            return None
        return msgs[0].stamp, msgs[1].stamp  # type: ignore[union-attr]

    def describe(self) -> str:
        """The replay's length as one line's parenthesis: the recording's (wall) seconds, which
        the timeline shows, and the simulated span of its frames (a run at --speed K records K
        simulated seconds a wall second; a world reset makes the span start again)."""
        span = "" if self.sim_span is None else (f", its first frame at simulated t = {self.sim_span[0]:.2f} s, its "
                                                 f"last at {self.sim_span[1]:.2f} s")
        return f"{self.duration:.1f} s recorded{span}, {len(self.events)} messages up to its last frame"

    @property
    def at_end(self) -> bool:
        return self._next >= len(self.events) and self.now >= self.duration

    def _apply(self, model: SceneModel, i: int) -> None:
        msg = self.events.message(i)
        if msg is None:
            return
        if self.events.kind[i] == KIND_ALIVE:
            name, up = msg  # type: ignore[misc]
            model.on_alive(name, up)
        else:
            model.feed(msg, float(self.events.t[i]))

    def advance(self, model: SceneModel, wall_dt: float) -> None:
        """Move the play head by ``wall_dt`` wall seconds (if playing) and feed what it passed."""
        if self.playing:
            self.feed_until(model, min(self.duration, self.now + wall_dt * self.speed))
            if self.now >= self.duration:
                self.playing = False

    def feed_until(self, model: SceneModel, t: float) -> None:
        stop = int(np.searchsorted(self.events.t, t, side="right"))
        for i in range(self._next, stop):
            self._apply(model, i)
        self._next = max(self._next, stop)
        self.now = max(self.now, t)

    def seek(self, t: float) -> SceneModel:
        """A fresh model holding the state at recording time ``t`` (trails and plots at 20 Hz); no
        earlier than the first frame, so the scene is never empty.

        It is fed, in recording order, the tokens' changes, the frames SEEK_FRAME_STEP_S apart and
        every fault event (the panel's log of them) up to ``t``, then the latest
        sample of every stream (frames included), oldest first; the
        latest sample of a robot's process is left out if that robot's token went after it (the
        model would refuse it anyway; a restarted process's samples come after). Samples with the
        same time go in the order their streams' first samples came since the stream was last left
        out (the order a dict of the latest samples, filled as the recording went, held them).
        """
        t = min(max(self.first_frame_t, float(t)), self.duration)
        ev = self.events
        model = self.make_model()
        n = int(np.searchsorted(ev.t, t, side="right"))  # the events up to t
        fed = np.concatenate([self._sampled[:np.searchsorted(self._sampled, n)],
                              self._alive[:np.searchsorted(self._alive, n)],
                              self._faults[:np.searchsorted(self._faults, n)]])
        for i in np.sort(fed).tolist():
            self._apply(model, i)
        gone_n = int(np.searchsorted(self._gone, n))
        gone, gone_robot = self._gone[:gone_n], self._gone_robot[:gone_n]
        latest = []
        for k, idx in enumerate(ev.topic_events()):
            p = int(np.searchsorted(idx, n))
            if p == 0 or k in self._fault_topics:  # (those were all fed above)
                continue
            last = int(idx[p - 1])
            robot = int(ev.robot[last])
            first = int(idx[0])
            if robot != NO_ROBOT:
                after = gone > last
                if np.any(gone_robot[after] == robot):
                    continue  # its process's token went after it
                # where this stream last went out (a token going while its latest was from that robot)
                for g, r in zip(gone[~after][::-1].tolist(), gone_robot[~after][::-1].tolist()):
                    q = int(np.searchsorted(idx, g)) - 1
                    if q >= 0 and int(ev.robot[idx[q]]) == r:
                        first = int(idx[q + 1])
                        break
            latest.append((float(ev.t[last]), first, last))
        for _t, _first, last in sorted(latest):
            self._apply(model, last)
        self._next = n
        self.now = t
        return model


def load_replay(path: str | Path) -> tuple[object, EventLog]:
    """(scenario, events) of a recording, its messages left in the file (see
    :func:`dashboard.eventlog.load_log`)."""
    from dashboard.eventlog import load_log

    return load_log(path)
