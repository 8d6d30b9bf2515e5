"""Replaying an MCAP recording (``formation record`` / ``run --record``) into the scene model.

The recording holds every message as JSON (see :mod:`deploy.record`); here they become wire
messages again and are fed to a :class:`dashboard.model.SceneModel` on the recording's own clock
(the recorder's receive time), so the replay shows what a dashboard would have shown live,
resets and pauses included. No viser, no zenoh.
"""

from __future__ import annotations

import logging
import typing
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import msgspec

from agents import wire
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
    """A play head over a recording's events.

    ``now`` is the recording's clock (s since its first message); it stands in for the wall clock
    of a live dashboard (frame rate, telemetry timeouts). ``speed`` K plays K times as fast as the
    run was recorded.
    """

    SEEK_FRAME_STEP_S = 0.05  # when seeking, frames are fed every 50 ms of recording (trails, plots)
    # the timeline ends this long after the last frame: the answers to it are in, the shutdown that
    # follows (every robot's "no-frames" telemetry, the tokens going) is not shown as the run's end
    END_AFTER_LAST_FRAME_S = 0.02

    def __init__(self, events: list[Event], make_model: Callable[[], SceneModel], *, speed: float = 1.0) -> None:
        if not speed > 0:
            raise ValueError(f"replay speed must be > 0, got {speed}")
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
    def at_end(self) -> bool:
        return self._next >= len(self.events) and self.now >= self.duration

    def _apply(self, model: SceneModel, ev: Event) -> None:
        if ev.key == "":
            name, up = ev.msg  # type: ignore[misc]
            model.on_alive(name, up)
        else:
            model.feed(ev.msg, ev.t)

    def advance(self, model: SceneModel, wall_dt: float) -> None:
        """Move the play head by ``wall_dt`` wall seconds (if playing) and feed what it passed."""
        if self.playing:
            self.feed_until(model, min(self.duration, self.now + wall_dt * self.speed))
            if self.now >= self.duration:
                self.playing = False

    def feed_until(self, model: SceneModel, t: float) -> None:
        while self._next < len(self.events) and self.events[self._next].t <= t:
            self._apply(model, self.events[self._next])
            self._next += 1
        self.now = max(self.now, t)

    def seek(self, t: float) -> SceneModel:
        """A fresh model holding the state at recording time ``t`` (trails and plots at 20 Hz); no
        earlier than the first frame, so the scene is never empty."""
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
                robot = wire.robot_of_alive(ev.msg[0])  # type: ignore[index]
                if robot is not None and not ev.msg[1]:  # type: ignore[index]
                    # a token gone: its process's latest samples are from before (the model
                    # would refuse them anyway; a restarted process's come after this)
                    latest = {key: e for key, e in latest.items() if not _from_robot(e.msg, robot)}
            elif isinstance(ev.msg, wire.MocapFrame):
                latest[ev.key] = ev
                if ev.t - last_frame_t >= self.SEEK_FRAME_STEP_S:
                    last_frame_t = ev.t
                    self._apply(model, ev)
            else:
                latest[ev.key] = ev  # only the latest of every other stream matters
        for ev in sorted(latest.values(), key=lambda e: e.t):
            self._apply(model, ev)
        self._next = k
        self.now = t
        return model


def _from_robot(msg: object, robot: int) -> bool:
    """Whether a message was sent by robot ``robot``'s process (its sender, or the leader's state)."""
    if isinstance(msg, wire.LeaderState):
        return robot == wire.LEADER_ID
    return not isinstance(msg, wire.MocapFrame) and getattr(msg, "sender", None) == robot


def load_replay(path: str | Path):
    """(scenario, events) of a recording (see :func:`mocap_sim.recording.load_recording`)."""
    from mocap_sim.recording import collector_paused, load_recording

    with collector_paused():
        scenario, topics = load_recording(path)
        return scenario, events_from_topics(topics)
