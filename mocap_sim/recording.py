"""Rebuild a run (:class:`mocap_sim.report.RunData`) from an MCAP recording of a fleet.

Poses are the mocap frames' (what the system measured), commands and estimates the robots'
messages matched to frames by seq: command(k) answers frame k; the estimate valid at t_k is the
one a follower published at tick k-1. A follower running in real time answers the latest frame
and so skips ticks when it is late (often at ``--speed 5``): a tick without its estimate takes
the follower's last one moved along its rates to t_k, as its neighbours take it, for up to
ESTIMATE_HOLD_S; beyond that, and for missing commands, the sample is NaN. The observer error
leaves a follower without an estimate out (a stalled or dead process does not make the others'
observers unsettled); a tick where no follower has one counts as not settled. Metrics then go
through the same code as `formation sim`.
"""

from __future__ import annotations

import bisect
import contextlib
import functools
import gc
import logging
import struct
import types
import typing
from pathlib import Path

import msgspec
import numpy as np
from mcap.exceptions import McapError
from mcap.records import Channel, Message, Metadata
from mcap.stream_reader import StreamReader

from agents import wire
from deploy.scenario import Scenario, parse_scenario
from mocap_sim.report import RunData
from mocap_sim.sim import GAINS_KEPT_MAX, summarise


# How long a follower's last estimate stands for the ticks it skipped: the age at which its
# neighbours stop using it (a follower's default --stale-after).
ESTIMATE_HOLD_S = wire.STALE_AFTER_S


class RecordingError(ValueError):
    pass


log = logging.getLogger("formation.recording")


# One decoder for every message: msgspec shares the dict keys it decodes (short ASCII keys come
# from a cache), where json.loads made each message's own copies.
_json_decode = msgspec.json.Decoder().decode


def _checked(topic: str, data: bytes):
    """A recorded message as its JSON object if it is what the wire carries on ``topic`` (the
    recorder wrote it from a checked message; a file written otherwise may hold anything), else
    None. Topics that are not wire keys (the liveliness log) are kept as JSON."""
    try:
        obj = _json_decode(data)
    except (ValueError, RecursionError):  # (msgspec.DecodeError is a ValueError; nested too deep)
        return None
    kinds = _key_types(topic)
    if kinds is None:
        return obj
    if not isinstance(obj, dict):
        return None
    for cls in kinds:
        if obj.get("type") == cls.__struct_config__.tag:
            msg = _as_message(obj, cls)
            return obj if msg is not None and _key_problem(topic, msg) is None and wire.validate(msg) is None else None
    return None


def _as_message(obj: dict, cls: type[msgspec.Struct]) -> msgspec.Struct | None:
    """The wire message of type ``cls`` a JSON object stands for (as :func:`as_array` reads it),
    or None if it does not fit. An object with every field of ``cls`` converts straight to
    ``cls``'s object form (:func:`_object_form`: the same fields and checks), to the same
    message: a recorded message is checked in half the time so (4.8 us against 9.2, JSON decoding
    included; the 153,346 messages of a 150 s recording of a 6-follower fleet at 50 Hz). One
    without every field (a field missing ends the array there) goes through as_array, and so does
    one the object form refuses, which may still fit (bodies given as arrays)."""
    form, names = _object_form(cls)
    if names <= obj.keys():
        try:
            return msgspec.convert(obj, form)
        except (msgspec.ValidationError, TypeError, KeyError):
            pass
    try:
        return msgspec.convert(as_array(obj, cls), cls)
    except (msgspec.ValidationError, TypeError, KeyError):
        return None


@functools.cache
def _object_form(cls: type[msgspec.Struct]) -> tuple[type[msgspec.Struct], frozenset[str]]:
    """A subclass of wire struct ``cls`` that converts from the JSON object form (tag in
    ``type``; a list of structs holds the object form of its item type), and the names of
    ``cls``'s fields. Being a ``cls``, it passes wire.key_problem and wire.validate as ``cls``."""
    hints = typing.get_type_hints(cls, include_extras=True)
    namespace: dict = {"__annotations__": {}, "__module__": __name__}
    for field in msgspec.structs.fields(cls):
        item = _struct_item(hints[field.name])
        if item is None:
            continue
        tp = hints[field.name]
        listed = list[_object_form(item)[0]]  # type: ignore[misc]
        namespace["__annotations__"][field.name] = (
            typing.Annotated[(listed, *tp.__metadata__)] if typing.get_origin(tp) is typing.Annotated else listed)
        if field.default_factory is not msgspec.NODEFAULT:
            namespace[field.name] = msgspec.field(default_factory=field.default_factory)
        elif field.default is not msgspec.NODEFAULT:
            namespace[field.name] = field.default
    kwargs = {"array_like": False} | ({"tag_field": "type"} if cls.__struct_config__.tag is not None else {})
    form = types.new_class(cls.__name__ + "Object", (cls,), kwargs, lambda ns: ns.update(namespace))
    return form, frozenset(cls.__struct_fields__)


# (topic, message type, sender) -> wire.key_problem's answer: all it depends on, and the same for
# every message of a topic but a forged one (it matches the key against regular expressions);
# bounded, as a file may hold any number of senders
_problems: dict[tuple, str | None] = {}


def _key_problem(topic: str, msg: msgspec.Struct) -> str | None:
    key = (topic, type(msg), getattr(msg, "sender", None))
    try:
        return _problems[key]
    except KeyError:
        if len(_problems) > 65536:
            _problems.clear()
        problem = _problems[key] = wire.key_problem(topic, msg)
        return problem


_key_types = functools.lru_cache(maxsize=4096)(wire.key_types)


def as_array(obj: dict, cls: type[msgspec.Struct]) -> list:
    """The array form a wire struct decodes from, of its JSON object form (deploy.record's
    to_json_obj): the tag, then the fields in order; a missing field ends the array there, so its
    default (or the decoder's error) applies."""
    tag = cls.__struct_config__.tag
    out: list = [] if tag is None else [tag]
    for name, item in _layout(cls):
        if name not in obj:
            break
        value = obj[name]
        if item is not None and isinstance(value, list):
            value = [as_array(v, item) if isinstance(v, dict) else v for v in value]
        out.append(value)
    return out


@functools.cache
def _layout(cls: type[msgspec.Struct]) -> tuple[tuple[str, type[msgspec.Struct] | None], ...]:
    """A struct's fields in order, each with the struct type of its items if it is a list of
    structs (type hints are slow to evaluate: once per type)."""
    hints = typing.get_type_hints(cls, include_extras=True)
    return tuple((name, _struct_item(hints[name])) for name in cls.__struct_fields__)


def _struct_item(tp) -> type[msgspec.Struct] | None:
    """The struct type of a list[Struct] field (possibly Annotated), else None."""
    while typing.get_origin(tp) is typing.Annotated:
        tp = typing.get_args(tp)[0]
    if typing.get_origin(tp) is list:
        (item,) = typing.get_args(tp)
        if isinstance(item, type) and issubclass(item, msgspec.Struct):
            return item
    return None


@contextlib.contextmanager
def collector_paused():
    """No garbage collection inside (it is turned on again after, if it was on). A recording's
    messages are millions of small dicts and lists, kept until the run is rebuilt, that make no
    reference cycles; each of the collector's full passes walked them all, for nothing: of a
    25-minute recording's 64 s of loading and rebuilding (1.1 million messages, 28 passes), 18 s."""
    was_on = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_on:
            gc.enable()


def load_recording(path: str | Path, rejected: dict[str, int] | None = None
                   ) -> tuple[Scenario, dict[str, list[tuple[int, dict]]]]:
    """The scenario stored in a recording and its messages by topic: [(log_time_ns, obj)].

    A message that is not what the wire carries on its topic (a file not written by the
    recorder, or damaged) is left out, logged, and counted by topic into ``rejected``."""
    with collector_paused():
        return _load_recording(path, rejected)


def _load_recording(path: str | Path, rejected: dict[str, int] | None
                    ) -> tuple[Scenario, dict[str, list[tuple[int, dict]]]]:
    path = Path(path)
    topics: dict[str, list[tuple[int, dict]]] = {}
    scenario_text = None
    if path.is_dir():
        raise RecordingError(f"{path}: cannot read: a directory")
    try:
        f = path.open("rb")
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read: {exc.strerror or exc}") from None
    with f:
        # Read the file as a stream: this also works for a recording whose writer was killed
        # before it wrote the summary (everything up to the last complete chunk is kept).
        channels: dict[int, str] = {}
        rejected = {} if rejected is None else rejected  # topic -> messages the wire does not carry there
        try:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Channel):
                    channels[record.id] = record.topic
                elif isinstance(record, Message):
                    topic = channels.get(record.channel_id)
                    if topic is not None:
                        obj = _checked(topic, record.data)
                        if obj is None:
                            rejected[topic] = rejected.get(topic, 0) + 1
                        else:
                            topics.setdefault(topic, []).append((record.log_time, obj))
                elif isinstance(record, Metadata) and record.name == "scenario":
                    scenario_text = record.metadata.get("toml")
        except (McapError, EOFError, ValueError, struct.error) as exc:  # (struct.error: cut inside a record)
            if not topics:
                raise RecordingError(f"{path}: not a readable MCAP file ({str(exc) or type(exc).__name__})") from None
            log.warning("%s: the file ends early (%s; a recorder that did not finish?): read up to its last "
                        "complete chunk", path, str(exc) or type(exc).__name__)
    for items in topics.values():
        items.sort(key=lambda x: x[0])
    if scenario_text is None:
        raise RecordingError(f"{path}: no scenario metadata (record with --scenario)")
    sc = parse_scenario(scenario_text, f"{path}:scenario")
    frame_key = wire.frame_key(sc.spec.fleet)
    if frame_key in topics:  # first: a command may not answer a frame the world had not published
        topics[frame_key], old = taken(topics[frame_key], frames=True)
        if old:
            rejected[frame_key] = rejected.get(frame_key, 0) + old  # (malformed ones counted already)
    published = _latest_frame_seq(topics.get(frame_key, []))
    for key, items in topics.items():
        if _seq_checked(sc.spec.fleet, key):
            topics[key], old = taken(items, seq_limit=published if key.endswith("/cmd") else None)
            if old:
                rejected[key] = rejected.get(key, 0) + old
    if rejected:
        log.warning("%s: %d message(s) left out: malformed, or dropped by the robots and the world (an old "
                    "seq, a frame of another dt) (%s)", path, sum(rejected.values()),
                    ", ".join(f"{k}: {v}" for k, v in sorted(rejected.items())))
    return sc, topics


def _seq_checked(fleet: str, key: str) -> bool:
    """The streams their readers take in increasing seq only (wire.Inbox): a robot's commands (the
    world, a driver) and estimates (its neighbours), the leader's state (the pinned followers)."""
    return key == wire.leader_key(fleet) or (
        wire.robot_of_key(key) is not None and key.startswith(wire.fleet_prefix(fleet) + "/")
        and key.rsplit("/", 1)[1] in ("cmd", "estimate"))


# A command is logged after the frame it answers; this much earlier still counts (the recorder
# stamps messages as its callback threads take them).
FRAME_LOG_SLACK_NS = 100_000_000


def _latest_frame_seq(frames: list[tuple[int, dict]]):
    """``limit(log_time)``: the number of the last frame recorded by then (FRAME_LOG_SLACK_NS
    allowed), -1 before the first: the world takes no command numbered after it (wire.Inbox's
    seq_limit)."""
    logged = [log_time for log_time, _ in frames]
    seqs = [m["seq"] for _, m in frames]

    def limit(log_time: int) -> int:
        k = bisect.bisect_right(logged, log_time + FRAME_LOG_SLACK_NS) - 1
        return seqs[k] if k >= 0 else -1

    return limit


def taken(items: list[tuple[int, dict]], *, frames: bool = False,
          seq_limit=None) -> tuple[list[tuple[int, dict]], int]:
    """The messages of one stream (log time order) that its readers took, and how many they
    dropped. As wire.Inbox does, a message numbered no later than the last one taken, less than
    wire.RESTART_AFTER_S after it, is a stale or forged one (the recorder keeps every message that
    decodes, whatever its number); and so is a frame whose dt is not that of the frame taken
    before it (wire.FramePeriod), and a message numbered after ``seq_limit(log_time)`` (a command
    for a frame not yet published: the world drops it, and taken here it hid the genuine ones for
    2 s). A frame of body 1 on obstacle 101 put with an old seq, which the robots dropped, made a
    run's fault report read 3 collisions and 2 world resets where the world counted none; a
    command replayed with another v took the place of the one the world had applied."""
    window = wire.RESTART_AFTER_S * 1e9
    out: list[tuple[int, dict]] = []
    last: tuple[int, int, float] | None = None  # (seq, log time, dt) of the last message taken
    for log_time, m in items:
        if seq_limit is not None and m["seq"] > seq_limit(log_time):
            continue
        dt = m.get("dt", 0.01) if frames else 0.0
        if last is not None and log_time - last[1] < window and (
                m["seq"] <= last[0] or (frames and not wire.same_period(dt, last[2]))):
            continue
        last = (m["seq"], log_time, dt)
        out.append((log_time, m))
    return out, len(items) - len(out)


def run_from_recording(path: str | Path) -> RunData:
    rejected: dict[str, int] = {}
    with collector_paused():
        sc, topics = load_recording(path, rejected)
        run = run_from_topics(sc, topics, str(path))
    run.metrics["rejected_messages"] = sum(rejected.values())
    return run


def run_from_topics(sc: Scenario, topics: dict[str, list[tuple[int, dict]]], source: str = "<recording>") -> RunData:
    """The run of a recording's messages by topic (see :func:`load_recording`)."""

    fleet = sc.spec.fleet
    frame_items = [(log_time, m) for log_time, m in topics.get(wire.frame_key(fleet), []) if not m.get("paused")]
    if not frame_items:
        raise RecordingError(f"{source}: no mocap frames recorded")
    frames = [m for _, m in frame_items]
    seqs = [f["seq"] for f in frames]
    frame_index = _frame_matcher(frames, [log_time for log_time, _ in frame_items])
    n = sc.n_followers
    T = len(frames)
    poses = np.full((T, n + 1, 3), np.nan)
    for k, f in enumerate(frames):
        for b in f["bodies"]:
            if b["kind"] == wire.ROBOT and 0 <= b["id"] <= n:
                poses[k, b["id"]] = (b["x"], b["y"], b["theta"])
    # bodies missing from a frame (dropout) hold their last pose, as the robots do
    for k in range(1, T):
        miss = np.isnan(poses[k, :, 0])
        poses[k, miss] = poses[k - 1, miss]
    t = np.array([f["stamp"] for f in frames])
    cmd = np.full((T, n + 1, 2), np.nan)
    est = np.full((T, n, 5), np.nan)
    est_rate = np.full((T, n, 3), np.nan)
    body_col = {bid: c for c, bid in enumerate(sc.body_ids)}
    # every gain per body, as the simulator keeps them: up to the same size (else no gains.csv)
    gains = np.full((T, n, len(body_col)), np.nan) if T * n * len(body_col) <= GAINS_KEPT_MAX else None
    gmin = np.full((T, n), np.nan)
    gmax = np.full((T, n), np.nan)
    for r in range(n + 1):
        for log_time, m in topics.get(wire.cmd_key(fleet, r), []):
            k = frame_index(m["seq"], log_time, m.get("frame_wall"))
            if k is not None:
                cmd[k, r] = (m["v"], m["w"])
    for i in range(1, n + 1):
        for log_time, m in topics.get(wire.estimate_key(fleet, i), []):
            k = frame_index(m["seq"] + 1, log_time)
            # valid at that frame's time: the last estimate before a world reset is valid at the
            # old run's next tick, not at the new run's first (frame numbers run on across a reset)
            if k is not None and abs(m["stamp"] - t[k]) <= 1e-6:
                est[k, i - 1] = (m["x"], m["y"], m["theta"], m["v"], m["w"])
                est_rate[k, i - 1] = (m["dx"], m["dy"], m["dtheta"])
        for log_time, m in topics.get(wire.telemetry_key(fleet, i), []):
            k = frame_index(m["seq"], log_time)
            if k is not None:
                gmin[k, i - 1], gmax[k, i - 1] = m["gain_min"], m["gain_max"]
                if gains is None or "gains" not in m:  # (a recording from before Telemetry.gains: unknown)
                    continue
                row = gains[k, i - 1]
                row[:] = sc.spec.apf.gain_init  # every gain not listed is at gain_init
                row[body_col[i]] = np.nan
                for g in m["gains"]:
                    col = body_col.get(g["id"])
                    if col is not None:
                        row[col] = g["gain"]
    # A run's tick 0 (stamped 0: the first frame, or the first after a world reset) has no
    # estimate message before it; a follower that answered it made its command from the
    # scenario's initial estimate, which is what the simulator's row 0 shows too.
    for k in np.flatnonzero((t <= 1e-9) & np.r_[True, t[1:] < t[:-1]]):
        unknown = np.isnan(est[k, :, 0]) & np.isfinite(cmd[k, 1:, 0])
        est[k, unknown] = sc.initial_estimates[unknown]
        est_rate[k, unknown] = 0.0
    _hold_estimates(t, est, est_rate)
    v_ref, w_ref = sc.reference()
    leader_ref = np.stack([v_ref(t), w_ref(t)], axis=-1)
    run = RunData(
        name=sc.name, t=t, poses=poses, cmd=cmd, est=est, gain_min=gmin, gain_max=gmax, leader_ref=leader_ref,
        obstacles=sc.obstacle_positions, obstacle_ids=sc.obstacle_ids, xi=sc.xi, r=sc.spec.apf.r, R=sc.spec.apf.R,
        metrics={}, estimates_may_lapse=True, gains=gains, body_ids=sc.body_ids, gain_init=sc.spec.apf.gain_init,
    )
    followers_cmd = cmd[:, 1:]
    wall = (frames[-1]["wall"] - frames[0]["wall"]) if T > 1 else 0.0
    run.metrics = summarise(
        scenario=sc.name, controller=sc.spec.controller.name, gain=sc.gain_mode(), t=t, E=run.E,
        min_dist=run.min_distance, obs_err=np.nan_to_num(run.observer_error, nan=np.inf), r=sc.spec.apf.r,
        dt=float(frames[1]["dt"]) if T > 1 else sc.dt,
        max_abs_v=float(np.nanmax(np.abs(followers_cmd[..., 0]))) if np.isfinite(followers_cmd[..., 0]).any() else 0.0,
        max_abs_w=float(np.nanmax(np.abs(followers_cmd[..., 1]))) if np.isfinite(followers_cmd[..., 1]).any() else 0.0,
        wall_time_s=wall,
    )
    from deploy.faults import fault_report, stale_command_ticks

    run.metrics["stale_command_ticks"] = stale_command_ticks(frames, sc.spec.controller.pose_timeout_frames)
    if topics.get(wire.fault_event_key(fleet)):
        run.metrics["faults"] = fault_report(topics, sc, run.E, run.min_distance, t, frames)
    run.add_closest_pair()
    run.metrics["source"] = source
    run.metrics["frames"] = T
    run.metrics["first_seq"] = seqs[0]
    return run


# A recording whose frame numbers repeat: a message belongs to a frame of its number recorded
# at most this long before or after it.
MATCH_WINDOW_NS = 1_000_000_000


def _frame_matcher(frames: list[dict], frame_log: list[int]):
    """``frame_index(seq, log_time, frame_wall=None)``: the index of the frame a message numbered
    ``seq`` belongs to, or None. A seq names one frame, except in a recording of a mocap bridge
    started again mid-run, which numbers its frames from 0 again. In such a recording the frame
    whose wall clock the message echoes (a command's ``frame_wall``) is taken, else the one of
    that number recorded nearest in time to the message, and none farther than MATCH_WINDOW_NS
    (the runs are seconds apart, a message follows its frame by a tick or so: a run's last
    estimate, numbered for the frame after it, must not land in a longer run's frame)."""
    at_seq: dict[int, list[int]] = {}
    for k, f in enumerate(frames):
        at_seq.setdefault(f["seq"], []).append(k)
    repeated = len(at_seq) < len(frames)

    def frame_index(seq: int, log_time: int, frame_wall: float | None = None) -> int | None:
        ks = at_seq.get(seq)
        if ks is None:
            return None
        if not repeated:
            return ks[0]
        if frame_wall is not None:
            same = [k for k in ks if frames[k]["wall"] == frame_wall]
            if len(same) == 1:
                return same[0]
        k = min(ks, key=lambda k: abs(frame_log[k] - log_time))
        return k if abs(frame_log[k] - log_time) <= MATCH_WINDOW_NS else None

    return frame_index


def _hold_estimates(t: np.ndarray, est: np.ndarray, rate: np.ndarray, hold_s: float = ESTIMATE_HOLD_S) -> None:
    """Fill, in place, the ticks a follower skipped: est[k] = est[j] moved along rate[j] to t[k],
    j the last tick with an estimate, if 0 < t[k] - t[j] <= hold_s (a world reset, where t
    falls, ends the hold). Heading stays as extrapolated: the metrics wrap differences."""
    T, n = est.shape[:2]
    for i in range(n):
        have = ~np.isnan(est[:, i, 0])
        if have.all() or not have.any():
            continue
        last = -1
        for k in range(T):
            if k and t[k] < t[k - 1]:
                last = -1  # a world reset: the old run's estimates do not carry into the new one
            if have[k]:
                last = k
                continue
            if last < 0:
                continue
            gap = t[k] - t[last]
            if not 0.0 < gap <= hold_s + 1e-9:
                continue
            est[k, i, :3] = est[last, i, :3] + gap * rate[last, i]
            est[k, i, 3:] = est[last, i, 3:]
