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

A report (:func:`run_from_recording`) reads each message into a few numbers as it goes
(:func:`load_streams`, :mod:`mocap_sim.streams`); :func:`load_recording` gives every message as its
JSON object (the dashboard's replay).
"""

from __future__ import annotations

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
from mcap.exceptions import EndOfFile, InvalidMagic, McapError
from mcap.records import Channel, Message, Metadata
from mcap.stream_reader import StreamReader
from mcap.writer import MCAP0_MAGIC

from agents import wire
from deploy.scenario import Scenario, parse_scenario
from mocap_sim.report import RunData
from mocap_sim.sim import GAINS_KEPT_MAX, summarise
from mocap_sim.streams import Streams, segments


# How long a follower's last estimate stands for the ticks it skipped: the age at which its
# neighbours stop using it (a follower's default --stale-after).
ESTIMATE_HOLD_S = wire.STALE_AFTER_S


class RecordingError(ValueError):
    pass


log = logging.getLogger("formation.recording")


# One decoder for every message: msgspec shares the dict keys it decodes (short ASCII keys come
# from a cache), where json.loads made each message's own copies.
_json_decode = msgspec.json.Decoder().decode


def _checked(topic: str, data: bytes, problems: dict | None = None):
    """A recorded message as its JSON object if it is what the wire carries on ``topic`` (the
    recorder wrote it from a checked message; a file written otherwise may hold anything), else
    None. Topics that are not wire keys (the liveliness log) are kept as JSON. ``problems``: the
    key checks of one file's messages so far (see :func:`_key_problem`)."""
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
            msg, as_is = _as_message(obj, cls)
            if msg is None or _key_problem(topic, msg, problems) is not None or wire.validate(msg) is not None:
                return None
            # (an object that fits only as the array form reads it, with bodies as arrays or a
            # field missing before others, is given as the message it stands for, as the recorder
            # writes one: the readers took bodies as arrays for objects, and the fields after a
            # missing one, which the array form never looks at, unchecked: a traceback)
            if as_is:
                return obj
            from deploy.record import to_json_obj  # (here: deploy.record imports zenoh, which a replay does without)

            return to_json_obj(msg)
    return None


def _as_message(obj: dict, cls: type[msgspec.Struct]) -> tuple[msgspec.Struct | None, bool]:
    """The wire message of type ``cls`` a JSON object stands for (as :func:`as_array` reads it),
    or None if it does not fit, and whether the object is that message's object form as it is
    (every field there, checked). An object with every field of ``cls`` converts straight to
    ``cls``'s object form (:func:`_object_form`: the same fields and checks), to the same
    message: a recorded message is checked in half the time so (4.8 us against 9.2, JSON decoding
    included; the 153,346 messages of a 150 s recording of a 6-follower fleet at 50 Hz). One
    without every field (a field missing ends the array there) goes through as_array, and so does
    one the object form refuses, which may still fit (bodies given as arrays)."""
    form, names = _object_form(cls)
    if names <= obj.keys() or _only_trailing_missing(obj, cls):
        # (the fields a recording of an earlier version lacks, the newest ones, are the last: the
        # array form ends where they begin, the object form gives them their defaults: the same)
        try:
            return msgspec.convert(obj, form), True
        except (msgspec.ValidationError, TypeError, KeyError):
            pass
    try:
        return msgspec.convert(as_array(obj, cls), cls), False
    except (msgspec.ValidationError, TypeError, KeyError):
        return None, False


def _only_trailing_missing(obj: dict, cls: type[msgspec.Struct]) -> bool:
    """Whether the fields of ``cls`` that ``obj`` lacks all come after those it has."""
    order = cls.__struct_fields__
    present = sum(1 for name in order if name in obj)
    return all(name in obj for name in order[:present])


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


def _key_problem(topic: str, msg: msgspec.Struct, problems: dict | None) -> str | None:
    """wire.key_problem, remembered in ``problems`` by (topic, message type, sender): all it
    depends on, and the same for every message of a topic but a forged one (it matches the key
    against regular expressions). Bounded: a file may hold any number of senders."""
    if problems is None:
        return wire.key_problem(topic, msg)
    key = (topic, type(msg), getattr(msg, "sender", None))
    try:
        return problems[key]
    except KeyError:
        if len(problems) > 65536:
            problems.clear()
        problem = problems[key] = wire.key_problem(topic, msg)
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
    recorder, or damaged) is left out, logged, and counted by topic into ``rejected``. Every
    message is kept as its JSON object (about 2 KB each): a report reads a recording with
    :func:`load_streams`, which keeps a few numbers a message."""
    with collector_paused():
        return _load_recording(path, rejected)


def _load_recording(path: str | Path, rejected: dict[str, int] | None
                    ) -> tuple[Scenario, dict[str, list[tuple[int, dict]]]]:
    topics: dict[str, list[tuple[int, dict]]] = {}
    rejected = {} if rejected is None else rejected  # topic -> messages the wire does not carry there
    scenario_text = _read_messages(path, lambda topic, log_time, obj: topics.setdefault(topic, []).append(
        (log_time, obj)), rejected)
    for items in topics.values():
        items.sort(key=lambda x: x[0])
    sc = _scenario(path, scenario_text)
    frame_key = wire.frame_key(sc.spec.fleet)
    if frame_key in topics:  # first: a command may not answer a frame the world had not published
        topics[frame_key], old = taken(topics[frame_key], frames=True)
        if old:
            rejected[frame_key] = rejected.get(frame_key, 0) + old  # (malformed ones counted already)
    frames = topics.get(frame_key, [])
    frame_log = np.array([log_time for log_time, _ in frames], dtype=np.uint64)
    frame_seq = _ints([m["seq"] for _, m in frames])
    for key, items in topics.items():
        if _seq_checked(sc.spec.fleet, key):
            limits = _seq_limits(frame_log, frame_seq, np.array([lt for lt, _ in items], dtype=np.uint64)) \
                if key.endswith("/cmd") else None
            rows = _taken_rows([lt for lt, _ in items], [m["seq"] for _, m in items], None, limits)
            if len(rows) < len(items):
                rejected[key] = rejected.get(key, 0) + len(items) - len(rows)
                topics[key] = [items[j] for j in rows]
    _log_rejected(path, rejected)
    return sc, topics


def load_streams(path: str | Path, rejected: dict[str, int] | None = None) -> tuple[Scenario, Streams]:
    """The scenario stored in a recording and what a report reads of its messages
    (:class:`mocap_sim.streams.Streams`), as :func:`load_recording` checks and takes them. A
    report of a 25-minute recording of a 6-follower fleet at 50 Hz (1.5 million messages) took
    2.46 GB with its messages kept as JSON objects, 0.64 GB so (figures included)."""
    with collector_paused():
        rejected = {} if rejected is None else rejected
        streams = Streams()
        scenario_text = _read_messages(path, streams.add, rejected)
        streams.finish()
        for stream in streams.columns.values():
            stream.sort()
        for items in streams.objects.values():
            items.sort(key=lambda x: x[0])
        sc = _scenario(path, scenario_text)
        fleet = sc.spec.fleet
        frames = streams.columns.get(wire.frame_key(fleet))
        if frames is not None:  # first: a command may not answer a frame the world had not published
            _take(frames, wire.frame_key(fleet), rejected, _taken_rows(
                frames.log_time.tolist(), frames.seq.tolist(), frames.column("dt").tolist(), None))
        for key, stream in streams.columns.items():
            if _seq_checked(fleet, key):
                limits = None
                if key.endswith("/cmd"):
                    limits = _seq_limits(frames.log_time if frames is not None else np.zeros(0, np.uint64),
                                         frames.seq if frames is not None else np.zeros(0, np.int64), stream.log_time)
                _take(stream, key, rejected, _taken_rows(stream.log_time.tolist(), stream.seq.tolist(), None, limits))
        _log_rejected(path, rejected)
        return sc, streams


def _take(stream, key: str, rejected: dict[str, int], rows: list[int]) -> None:
    """Keep ``rows`` of a stream, counting the others into ``rejected``."""
    if len(rows) < len(stream):
        rejected[key] = rejected.get(key, 0) + len(stream) - len(rows)
        stream.take(np.array(rows, dtype=np.int64))


def _read_messages(path: str | Path, add, rejected: dict[str, int]) -> str | None:
    """Read a recording's messages into ``add(topic, log_time_ns, obj)`` (each checked, see
    :func:`_checked`; the others counted by topic into ``rejected``), in file order, and return
    its scenario's TOML (None if it has none)."""
    path = Path(path)
    scenario_text = None
    kept = 0
    with open_recording(path) as f:
        # Read the file as a stream: this also works for a recording whose writer was killed
        # before it wrote the summary (everything up to the last complete chunk is kept).
        channels: dict[int, str] = {}
        problems: dict = {}  # (see _key_problem)
        try:
            for record in records(f):
                if isinstance(record, Message):
                    topic = channels.get(record.channel_id)
                    if topic is not None:
                        obj = _checked(topic, record.data, problems)
                        if obj is None:
                            rejected[topic] = rejected.get(topic, 0) + 1
                        else:
                            add(topic, record.log_time, obj)
                            kept += 1
                elif isinstance(record, Channel):
                    channels[record.id] = record.topic
                elif isinstance(record, Metadata) and record.name == "scenario":
                    scenario_text = record.metadata.get("toml")
        except UNREADABLE as exc:
            ended_early(path, exc, bool(kept))
    return scenario_text


def open_recording(path: Path):
    """The recording file ``path`` open for reading; a directory or a file that cannot be read is
    one line (RecordingError)."""
    if path.is_dir():
        raise RecordingError(f"{path}: cannot read: a directory")
    try:
        return path.open("rb")
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read: {exc.strerror or exc}") from None


# what reading a recording that is no MCAP file, or one cut short, raises (struct.error: cut
# inside a record)
UNREADABLE = (McapError, EOFError, ValueError, struct.error)


def _decompression_errors() -> tuple[type[BaseException], ...]:
    """What a damaged compressed chunk raises: zstandard's ZstdError, lz4's RuntimeError (not
    McapErrors: a traceback)."""
    errors: list[type[BaseException]] = [RuntimeError]
    try:
        import zstandard

        errors.append(zstandard.ZstdError)
    except ImportError:  # pragma: no cover - mcap without zstd support
        pass
    return tuple(errors)


DECOMPRESSION_ERRORS = _decompression_errors()


def damaged_chunk(exc: BaseException) -> McapError:
    """The McapError of a chunk that does not decompress (``exc``: one of DECOMPRESSION_ERRORS)."""
    return McapError(f"a chunk does not decompress: {str(exc) or type(exc).__name__}")


def records(f):
    """The records of an MCAP stream (mcap's StreamReader), a chunk that does not decompress
    raised as the McapError of a damaged file."""
    it = iter(StreamReader(f, skip_magic=False).records)
    while True:
        try:
            record = next(it)
        except StopIteration:
            return
        except DECOMPRESSION_ERRORS as exc:
            raise damaged_chunk(exc) from None
        yield record


def ended_early(path, exc: BaseException, kept: bool) -> None:
    """A recording read up to ``exc``: with messages ``kept`` before it, one cut short (a
    recorder that did not finish), logged; with none, not a recording (RecordingError)."""
    if not kept:
        raise RecordingError(f"{path}: not a readable MCAP file ({_unreadable_why(path, exc)})") from None
    log.warning("%s: the file ends early (%s; a recorder that did not finish?): read up to its last "
                "complete chunk", path, str(exc) or type(exc).__name__)


def _unreadable_why(path, exc: BaseException) -> str:
    """Why a file that held no message is no recording, in words (mcap's own were "EndOfFile" or
    struct's "unpack requires a buffer of 8 bytes")."""
    try:
        with open(path, "rb") as f:
            head = f.read(len(MCAP0_MAGIC))
    except OSError:
        head = None
    if head == b"":
        return "the file is empty"
    if isinstance(exc, InvalidMagic) or (head is not None and not MCAP0_MAGIC.startswith(head)):
        return "it does not begin as an MCAP file does"
    if isinstance(exc, (EndOfFile, EOFError, struct.error)):
        return "it ends before its first message: cut short"
    return str(exc) or type(exc).__name__


def _scenario(path: str | Path, scenario_text: str | None) -> Scenario:
    if scenario_text is None:
        raise RecordingError(f"{path}: no scenario metadata (record with --scenario)")
    return parse_scenario(scenario_text, f"{path}:scenario")


def _log_rejected(path: str | Path, rejected: dict[str, int]) -> None:
    if rejected:
        log.warning("%s: %d message(s) left out: malformed, or dropped by the robots and the world (an old "
                    "seq, a frame of another dt) (%s)", path, sum(rejected.values()),
                    ", ".join(f"{k}: {v}" for k, v in sorted(rejected.items())))


def _seq_checked(fleet: str, key: str) -> bool:
    """The streams their readers take in increasing seq only (wire.Inbox): a robot's commands (the
    world, a driver) and estimates (its neighbours), the leader's state (the pinned followers)."""
    return key == wire.leader_key(fleet) or (
        wire.robot_of_key(key) is not None and key.startswith(wire.fleet_prefix(fleet) + "/")
        and key.rsplit("/", 1)[1] in ("cmd", "estimate"))


# A command is logged after the frame it answers; this much earlier still counts (the recorder
# stamps messages as its callback threads take them).
FRAME_LOG_SLACK_NS = 100_000_000
_U64_MAX = np.iinfo(np.uint64).max


def _ints(values: list) -> np.ndarray:
    """Python ints as int64, or as objects if one does not fit (a seq is any int)."""
    try:
        return np.array(values, dtype=np.int64)
    except OverflowError:
        return np.array(values, dtype=object)


def _seq_limits(frame_log: np.ndarray, frame_seq: np.ndarray, log_time: np.ndarray) -> list:
    """For each log time, the number of the last frame recorded by then (FRAME_LOG_SLACK_NS
    allowed), -1 before the first: the world takes no command numbered after it (wire.Inbox's
    seq_limit). ``frame_log`` (uint64, ns) in log time order."""
    at = np.minimum(log_time, _U64_MAX - np.uint64(FRAME_LOG_SLACK_NS)) + np.uint64(FRAME_LOG_SLACK_NS)
    k = np.searchsorted(frame_log, at, side="right") - 1
    seq = frame_seq.tolist()
    return [seq[j] if j >= 0 else -1 for j in k.tolist()]


def taken(items: list[tuple[int, dict]], *, frames: bool = False,
          seq_limit=None) -> tuple[list[tuple[int, dict]], int]:
    """The messages of one stream (log time order) that its readers took, and how many they
    dropped (see :func:`_taken_rows`); ``seq_limit(log_time)``: the last frame number published
    by then, or None."""
    rows = _taken_rows([log_time for log_time, _ in items], [m["seq"] for _, m in items],
                       [m.get("dt", 0.01) for _, m in items] if frames else None,
                       [seq_limit(log_time) for log_time, _ in items] if seq_limit is not None else None)
    return [items[j] for j in rows], len(items) - len(rows)


def _taken_rows(log_times: list[int], seqs: list[int], dts: list[float] | None, limits: list[int] | None
                ) -> list[int]:
    """The rows of one stream (log time order) that its readers took. As wire.Inbox does, a
    message numbered no later than the last one taken, less than wire.RESTART_AFTER_S after it,
    is a stale or forged one (the recorder keeps every message that decodes, whatever its
    number); and so is a frame (``dts``: the frames' dt, None for other streams) whose dt is not
    that of the frame taken before it (wire.FramePeriod), and a message numbered after
    ``limits[j]`` (a command for a frame not yet published: the world drops it, and taken here
    it hid the genuine ones for 2 s). A frame of body 1 on obstacle 101 put with an old seq,
    which the robots dropped, made a run's fault report read 3 collisions and 2 world resets
    where the world counted none; a command replayed with another v took the place of the one
    the world had applied."""
    window = wire.RESTART_AFTER_S * 1e9
    out: list[int] = []
    last: tuple[int, int, float] | None = None  # (seq, log time, dt) of the last message taken
    for j, (log_time, seq) in enumerate(zip(log_times, seqs)):
        if limits is not None and seq > limits[j]:
            continue
        dt = dts[j] if dts is not None else 0.0
        if last is not None and log_time - last[1] < window and (
                seq <= last[0] or (dts is not None and not wire.same_period(dt, last[2]))):
            continue
        last = (seq, log_time, dt)
        out.append(j)
    return out


def run_from_recording(path: str | Path) -> RunData:
    rejected: dict[str, int] = {}
    with collector_paused():
        sc, streams = load_streams(path, rejected)
        run = run_from_streams(sc, streams, str(path))
    run.metrics["rejected_messages"] = sum(rejected.values())
    return run


def run_from_topics(sc: Scenario, topics: dict[str, list[tuple[int, dict]]], source: str = "<recording>") -> RunData:
    """The run of a recording's messages by topic (see :func:`load_recording`)."""
    return run_from_streams(sc, Streams.of_topics(topics), source)


def run_from_streams(sc: Scenario, streams: Streams, source: str = "<recording>") -> RunData:
    """The run of a recording's streams (see :func:`load_streams`; its frame stream is left with
    the frames that went out unpaused)."""
    fleet = sc.spec.fleet
    frames = streams.columns.get(wire.frame_key(fleet))
    if frames is None or frames.paused.all():
        raise RecordingError(f"{source}: no mocap frames recorded")
    frames.take(np.flatnonzero(~frames.paused))
    seqs = _exact(frames.seq)
    t = frames.column("stamp").copy()
    walls = frames.column("wall")
    frame_index = _frame_matcher(seqs, frames.log_time, walls)
    n = sc.n_followers
    T = len(t)
    poses = np.full((T, n + 1, 3), np.nan)
    items = segments(frames.body_start, frames.body_count)
    tick = np.repeat(np.arange(T), frames.body_count)
    body = frames.body_id[items]
    robot = (body >= 0) & (body <= n)
    last = _last_of(tick[robot] * (n + 1) + body[robot])  # (a body listed twice: its last pose)
    poses[tick[robot][last], body[robot][last]] = frames.body_pose[items[robot][last]]
    # bodies missing from a frame (dropout) hold their last pose, as the robots do
    for k in range(1, T):
        miss = np.isnan(poses[k, :, 0])
        poses[k, miss] = poses[k - 1, miss]
    cmd = np.full((T, n + 1, 2), np.nan)
    est = np.full((T, n, 5), np.nan)
    est_rate = np.full((T, n, 3), np.nan)
    body_col = {bid: c for c, bid in enumerate(sc.body_ids)}
    # every gain per body, as the simulator keeps them: up to the same size (else no gains.csv)
    gains = np.full((T, n, len(body_col)), np.nan) if T * n * len(body_col) <= GAINS_KEPT_MAX else None
    gmin = np.full((T, n), np.nan)
    gmax = np.full((T, n), np.nan)
    for r in range(n + 1):
        s = streams.columns.get(wire.cmd_key(fleet, r))
        if s is not None:
            k = frame_index(_exact(s.seq), s.log_time, s.column("frame_wall"))
            rows = np.flatnonzero(k >= 0)
            rows = rows[_last_of(k[rows])]
            cmd[k[rows], r] = s.floats[rows][:, [s.FLOATS.index("v"), s.FLOATS.index("w")]]
    for i in range(1, n + 1):
        s = streams.columns.get(wire.estimate_key(fleet, i))
        if s is not None:
            k = frame_index(_exact(s.seq) + 1, s.log_time)
            # valid at that frame's time: the last estimate before a world reset is valid at the
            # old run's next tick, not at the new run's first (frame numbers run on across a reset)
            rows = np.flatnonzero(k >= 0)
            rows = rows[np.abs(s.column("stamp")[rows] - t[k[rows]]) <= 1e-6]
            rows = rows[_last_of(k[rows])]
            est[k[rows], i - 1] = s.floats[rows, 1:6]  # x, y, theta, v, w
            est_rate[k[rows], i - 1] = s.floats[rows, 6:9]  # dx, dy, dtheta
        s = streams.columns.get(wire.telemetry_key(fleet, i))
        if s is not None:
            k = frame_index(_exact(s.seq), s.log_time)
            rows = np.flatnonzero(k >= 0)
            last_rows = rows[_last_of(k[rows])]
            gmin[k[last_rows], i - 1] = s.column("gain_min")[last_rows]
            gmax[k[last_rows], i - 1] = s.column("gain_max")[last_rows]
            if gains is not None:  # (telemetry from before Telemetry.gains: unknown)
                _fill_gains(gains[:, i - 1], s, k, rows[s.has_gains[rows]], body_col, body_col[i],
                            sc.spec.apf.gain_init)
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
        arena=sc.arena,
    )
    followers_cmd = cmd[:, 1:]
    wall = float(walls[-1] - walls[0]) if T > 1 else 0.0
    run.metrics = summarise(
        scenario=sc.name, controller=sc.spec.controller.name, gain=sc.gain_mode(), t=t, E=run.E,
        min_dist=run.min_distance, obs_err=np.nan_to_num(run.observer_error, nan=np.inf), r=sc.spec.apf.r,
        dt=float(frames.column("dt")[1]) if T > 1 else sc.dt,
        max_abs_v=float(np.nanmax(np.abs(followers_cmd[..., 0]))) if np.isfinite(followers_cmd[..., 0]).any() else 0.0,
        max_abs_w=float(np.nanmax(np.abs(followers_cmd[..., 1]))) if np.isfinite(followers_cmd[..., 1]).any() else 0.0,
        wall_time_s=wall,
    )
    from deploy.faults import report_faults, stale_ticks

    run.metrics["stale_command_ticks"] = stale_ticks(
        seqs, frames.body_start, frames.body_count, _exact(frames.body_cmd_seq), sc.spec.controller.pose_timeout_frames)
    events = streams.objects.get(wire.fault_event_key(fleet))
    if events:
        telemetry = {i: streams.columns.get(wire.telemetry_key(fleet, i)) for i in range(1, n + 1)}
        run.metrics["faults"] = report_faults(events, streams.objects.get(f"{wire.fleet_prefix(fleet)}/alive", []),
                                              telemetry, sc, run.E, run.min_distance, t, walls, t)
    run.add_closest_pair()
    run.metrics["source"] = source
    run.metrics["frames"] = T
    run.metrics["first_seq"] = int(seqs[0])
    return run


def _exact(ints: np.ndarray) -> np.ndarray:
    """Integers (seq numbers: any int) as Python ints if int64 arithmetic on them could overflow
    (|x| > 2**62), else as they are."""
    if ints.dtype != object and ints.size and (ints.max() > 2**62 or ints.min() < -2**62):
        return ints.astype(object)
    return ints


def _last_of(keys: np.ndarray) -> np.ndarray:
    """The positions of the last occurrence of each key, in key order (rows written one after
    another: the last one stands)."""
    if keys.size == 0:
        return np.zeros(0, dtype=np.int64)
    _, first_from_end = np.unique(keys[::-1], return_index=True)
    return keys.size - 1 - first_from_end


def _fill_gains(gains: np.ndarray, s, k: np.ndarray, rows: np.ndarray, body_col: dict[int, int], own: int,
                gain_init: float) -> None:
    """Follower gains (T, B) from its telemetry rows ``rows`` (those that list their gains,
    matched to ticks ``k[rows]``): every gain not listed is at gain_init, its own slot NaN; a
    tick's last message stands."""
    rows = rows[_last_of(k[rows])]
    ticks = k[rows]
    gains[ticks] = gain_init
    gains[ticks, own] = np.nan
    items = segments(s.gain_start[rows], s.gain_count[rows])
    item_tick = np.repeat(ticks, s.gain_count[rows])
    col = np.array([body_col.get(b, -1) for b in s.gain_id[items].tolist()], dtype=np.int64)
    listed = col >= 0
    item_tick, col, items = item_tick[listed], col[listed], items[listed]
    last = _last_of(item_tick * len(body_col) + col)
    gains[item_tick[last], col[last]] = s.gain[items[last]]


# A recording whose frame numbers repeat: a message belongs to a frame of its number recorded
# at most this long before or after it.
MATCH_WINDOW_NS = 1_000_000_000


def _frame_matcher(seqs: np.ndarray, frame_log: np.ndarray, walls: np.ndarray):
    """``frame_index(seq, log_time, frame_wall=None)``: for messages numbered ``seq`` (arrays),
    the index of the frame each belongs to, or -1. A seq names one frame, except in a recording
    of a mocap bridge started again mid-run, which numbers its frames from 0 again. In such a
    recording the frame whose wall clock the message echoes (a command's ``frame_wall``) is
    taken, else the one of that number recorded nearest in time to the message, and none farther
    than MATCH_WINDOW_NS (the runs are seconds apart, a message follows its frame by a tick or
    so: a run's last estimate, numbered for the frame after it, must not land in a longer run's
    frame)."""
    order = np.argsort(seqs, kind="stable")
    sorted_seqs = seqs[order]
    repeated = bool(np.any(sorted_seqs[1:] == sorted_seqs[:-1]))
    if not repeated and seqs.dtype != object:
        def frame_index(seq: np.ndarray, log_time: np.ndarray, frame_wall: np.ndarray | None = None) -> np.ndarray:
            if seq.dtype == object:
                return _frame_index_slow(seqs, frame_log, walls, seq, log_time, frame_wall)
            pos = np.minimum(np.searchsorted(sorted_seqs, seq), len(order) - 1)
            return np.where(sorted_seqs[pos] == seq, order[pos], -1)

        return frame_index
    return lambda seq, log_time, frame_wall=None: _frame_index_slow(seqs, frame_log, walls, seq, log_time, frame_wall)


def _frame_index_slow(seqs, frame_log, walls, seq, log_time, frame_wall) -> np.ndarray:
    """:func:`_frame_matcher`'s frame_index, one message at a time (frame numbers that repeat)."""
    at_seq: dict[int, list[int]] = {}
    for k, s in enumerate(seqs.tolist()):
        at_seq.setdefault(s, []).append(k)
    repeated = len(at_seq) < len(seqs)
    logged = frame_log.tolist()
    wall = walls.tolist()

    def one(s: int, log_ns: int, echoed: float | None) -> int:
        ks = at_seq.get(s)
        if ks is None:
            return -1
        if not repeated:
            return ks[0]
        if echoed is not None:
            same = [k for k in ks if wall[k] == echoed]
            if len(same) == 1:
                return same[0]
        k = min(ks, key=lambda k: abs(logged[k] - log_ns))
        return k if abs(logged[k] - log_ns) <= MATCH_WINDOW_NS else -1

    echoes = frame_wall.tolist() if frame_wall is not None else [None] * len(seq)
    return np.array([one(s, ns, w) for s, ns, w in zip(seq.tolist(), log_time.tolist(), echoes)], dtype=np.int64)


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
