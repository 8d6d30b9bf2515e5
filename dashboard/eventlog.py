"""A recording's events for the replay as an index into its file, not as messages in memory.

The replay (:mod:`dashboard.replay`) kept every recorded message as a decoded wire struct: a
recording of an hour of a 6-follower fleet at 50 Hz (3.7 million messages) took gigabytes before
its page served. Here the file is read once, each message checked as
:func:`mocap_sim.recording.load_recording` checks and takes it, and of each message only a few
numbers are kept: its time, its topic, what kind it is (frame, liveliness change, other), the
robot that sent it, and where it is in the file (the chunk and the offset of its record in the
chunk's decompressed data). A message is read again from the file when the replay feeds it: a
chunk (about 1 MB decompressed) is read and decompressed once for the messages of it the play
head passes, and a few chunks are kept (:attr:`RecordingLog.CHUNKS_KEPT`).

This design was chosen over keeping each message as compact bytes (its msgpack encoding, about
150-300 bytes a message, still 0.6-1 GB for that hour): the index is about 30 bytes a message
and does not grow with the messages' sizes. What a seek needs (the latest sample of every stream
at the sought time) comes from the index alone (:meth:`EventLog.topic_events`), so a seek reads
only the messages it feeds.

The events are in the order :func:`dashboard.replay.events_from_topics` gave them: by log time,
then by topic in the order of their first message in the file, then in file order. Liveliness
changes (the recorder's ``<prefix>/alive`` log, a few a run) are kept as they are.
"""

from __future__ import annotations

import io
import logging
import struct
from array import array
from collections import OrderedDict
from pathlib import Path

import msgspec
import numpy as np
import numpy.typing as npt
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Message, Metadata
from mcap.stream_reader import StreamReader, get_chunk_data_stream

from agents import wire

log = logging.getLogger("formation.dashboard")

KIND_MESSAGE, KIND_FRAME, KIND_ALIVE = 0, 1, 2  # what an event is (EventLog.kind)
NO_ROBOT = -1  # EventLog.robot of an event no robot's process sent (a frame, a control message)

_FRAME_TAG = wire.MocapFrame.__struct_config__.tag
_LEADER_TAG = wire.LeaderState.__struct_config__.tag
_decode_frame = msgspec.msgpack.Decoder(wire.MocapFrame).decode
_encode = msgspec.msgpack.Encoder().encode
_HEADER = struct.Struct("<BQ")  # a record's opcode and length
_MESSAGE = struct.Struct("<HIQQ")  # a message record's channel id, sequence, log time, publish time


class EventLog:
    """Events in recording order: ``t`` (n,) float64 s since the first recorded message,
    ``kind`` (n,) int8 (KIND_*), ``robot`` (n,) int32 (the robot whose process sent a message:
    its sender, 0 for the leader's state; NO_ROBOT for frames, liveliness changes and messages
    without a sender), ``topic`` (n,) int32 (an index into ``topics``; -1 for liveliness
    changes). :meth:`message` gives an event's wire message, or (name, up) for liveliness."""

    def __init__(self, t: npt.NDArray[np.float64], kind: npt.NDArray[np.int8], robot: npt.NDArray[np.int32],
                 topic: npt.NDArray[np.int32], topics: list[str]) -> None:
        self.t, self.kind, self.robot, self.topic, self.topics = t, kind, robot, topic, topics
        self._by_topic: list[npt.NDArray[np.int32]] | None = None

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def message(self, i: int) -> object | None:
        """Event ``i``'s message (None: it does not convert, and is not applied)."""
        raise NotImplementedError

    def truncated(self, n: int) -> EventLog:
        """The first ``n`` events."""
        raise NotImplementedError

    def keep(self, indices: npt.NDArray[np.int64]) -> None:
        """Frames to keep once read (the replay's seek feeds them every time: see RecordingLog)."""

    def topic_events(self) -> list[npt.NDArray[np.int32]]:
        """For every topic, the indices of its events, in order (computed once; int32: 4 bytes an
        event, for up to 2**31 events)."""
        if self._by_topic is None:
            order = np.argsort(self.topic, kind="stable").astype(np.int32)
            bounds = np.searchsorted(self.topic[order], np.arange(len(self.topics) + 1))
            self._by_topic = [order[bounds[k]:bounds[k + 1]] for k in range(len(self.topics))]
        return self._by_topic


class ListLog(EventLog):
    """An :class:`EventLog` over events held in memory (:class:`dashboard.replay.Event`)."""

    def __init__(self, events: list) -> None:
        topics: dict[str, int] = {}
        kind = np.zeros(len(events), dtype=np.int8)
        robot = np.full(len(events), NO_ROBOT, dtype=np.int32)
        topic = np.full(len(events), -1, dtype=np.int32)
        for i, ev in enumerate(events):
            if ev.key == "":
                kind[i] = KIND_ALIVE
                continue
            topic[i] = topics.setdefault(ev.key, len(topics))
            if isinstance(ev.msg, wire.MocapFrame):
                kind[i] = KIND_FRAME
            elif isinstance(ev.msg, wire.LeaderState):
                robot[i] = wire.LEADER_ID
            elif isinstance(getattr(ev.msg, "sender", None), int):
                robot[i] = ev.msg.sender
        super().__init__(np.array([ev.t for ev in events], dtype=np.float64), kind, robot, topic, list(topics))
        self.events = events

    def message(self, i: int) -> object | None:
        return self.events[i].msg

    def truncated(self, n: int) -> ListLog:
        return ListLog(self.events[:n])


class RecordingLog(EventLog):
    """An :class:`EventLog` whose messages stay in their MCAP file (see the module docstring).

    ``chunk`` (n,) int32: the event's chunk (an index into the chunks' file positions), -1 for a
    message outside any chunk; ``offset`` (n,) uint64: its record's offset in the chunk's
    decompressed data, or in the file. Liveliness changes are held in ``alive`` by event index.
    """

    CHUNKS_KEPT = 4  # decompressed chunks kept (the play head moves through them in order)

    def __init__(self, path: Path, t, kind, robot, topic, topics, chunk, offset, chunk_spans: list[tuple[int, int]],
                 alive: dict[int, tuple[str, bool]]) -> None:
        super().__init__(t, kind, robot, topic, topics)
        self.path, self.chunk, self.offset, self.chunk_spans, self.alive = path, chunk, offset, chunk_spans, alive
        self._chunks: OrderedDict[int, bytes] = OrderedDict()
        self._decode = msgspec.json.Decoder().decode
        self.unconverted = 0  # messages that did not convert when fed (see message)
        self._keep: set[int] = set()
        self._kept: dict[int, bytes] = {}  # event -> its frame, msgpack-encoded (see keep)

    def keep(self, indices: npt.NDArray[np.int64]) -> None:
        """Keep these frames, once read, as their msgpack encoding (about 300 bytes a frame of 7
        robots), so that reading them again reads no chunk and decodes no JSON: a seek feeds the
        frames 50 ms apart up to the time it seeks (a seek to the end of an hour's recording
        took 6.4 s reading them from the file, every time; 2.6-3.2 s with them kept). The replay
        keeps 1 frame in 2 to 5 (1 message in 50 of a 6-follower fleet at 50 Hz)."""
        self._keep = set(indices.tolist())

    def truncated(self, n: int) -> RecordingLog:
        out = RecordingLog(self.path, self.t[:n], self.kind[:n], self.robot[:n], self.topic[:n], self.topics,
                           self.chunk[:n], self.offset[:n], self.chunk_spans, {i: a for i, a in self.alive.items() if i < n})
        out._keep, out._kept = {i for i in self._keep if i < n}, {i: b for i, b in self._kept.items() if i < n}
        return out

    def message(self, i: int) -> object | None:
        """Event ``i``'s message, read from the file (None if it does not convert: not applied)."""
        from dashboard.replay import message_from_json

        if self.kind[i] == KIND_ALIVE:
            return self.alive[i]
        kept = self._kept.get(i)
        if kept is not None:
            return _decode_frame(kept)
        data = self._record_data(int(self.chunk[i]), int(self.offset[i]))
        try:
            msg = message_from_json(self._decode(data))
            if i in self._keep:
                try:
                    self._kept[i] = _encode(msg)
                except OverflowError:  # (an int beyond msgpack's 64 bits, as a file may hold: read again when asked)
                    self._keep.discard(i)
            return msg
        except (ValueError, RecursionError) as exc:  # (it was checked when the file was read: the file changed?)
            if self.unconverted == 0:
                log.warning("replay: a recorded message does not convert (left out): %s", exc)
            self.unconverted += 1
            return None

    def _record_data(self, chunk: int, offset: int) -> bytes:
        if chunk < 0:
            with self.path.open("rb") as f:
                f.seek(offset)
                _opcode, length = _HEADER.unpack(f.read(_HEADER.size))
                return f.read(length)[_MESSAGE.size:]
        data = self._chunk_data(chunk)
        _opcode, length = _HEADER.unpack_from(data, offset)
        return data[offset + _HEADER.size + _MESSAGE.size:offset + _HEADER.size + length]

    def _chunk_data(self, chunk: int) -> bytes:
        data = self._chunks.get(chunk)
        if data is not None:
            self._chunks.move_to_end(chunk)
            return data
        start, end = self.chunk_spans[chunk]
        with self.path.open("rb") as f:
            f.seek(start)
            while True:  # (records the reader skipped may come first: the chunk is the one ending at end)
                at = f.tell()
                opcode, length = _HEADER.unpack(f.read(_HEADER.size))
                if opcode == Opcode.CHUNK and at + _HEADER.size + length <= end:  # (<: padded)
                    record = Chunk.read(_data_stream(f.read(length)))
                    break
                f.seek(length, io.SEEK_CUR)
        data = _decompressed(record)
        self._chunks[chunk] = data
        while len(self._chunks) > self.CHUNKS_KEPT:
            self._chunks.popitem(last=False)
        return data


def _data_stream(data: bytes):
    from mcap.data_stream import ReadDataStream

    return ReadDataStream(io.BytesIO(data))


def _decompressed(chunk: Chunk) -> bytes:
    """A chunk's data; one that does not decompress is the McapError of a damaged file (zstd's
    and lz4's own errors were a traceback)."""
    from mocap_sim.recording import DECOMPRESSION_ERRORS, damaged_chunk

    try:
        stream, length = get_chunk_data_stream(chunk)
        return stream.read(length)
    except DECOMPRESSION_ERRORS as exc:
        raise damaged_chunk(exc) from None


def _chunk_messages(data: bytes):
    """The channels (Channel) and messages (channel id, log time, data, offset of the record) of a
    chunk's decompressed data, in order. The whole chunk is parsed before the first is given, as
    mcap's breakup_chunk does (a damaged chunk gives nothing), but its messages are not kept."""
    view = memoryview(data)
    channels: dict[int, Channel] = {}
    at = 0
    while at < len(data):
        opcode, length = _HEADER.unpack_from(data, at)
        if opcode == Opcode.MESSAGE:
            _MESSAGE.unpack_from(data, at + _HEADER.size)
        elif opcode == Opcode.CHANNEL:
            channels[at] = Channel.read(_data_stream(data[at + _HEADER.size:at + _HEADER.size + length]))
        at += _HEADER.size + length
    at = 0
    while at < len(data):
        opcode, length = _HEADER.unpack_from(data, at)
        body = at + _HEADER.size
        if opcode == Opcode.MESSAGE:
            channel_id, _sequence, log_time, _publish = _MESSAGE.unpack_from(data, body)
            yield channel_id, log_time, view[body + _MESSAGE.size:body + length], at
        elif opcode == Opcode.CHANNEL:
            yield channels[at]
        at = body + length


class _Topic:
    """One topic's messages as read: log time, position, and what the checks and the seek need."""

    __slots__ = ("log_time", "chunk", "offset", "seq", "dt", "robot", "frames")

    def __init__(self, frames: bool) -> None:
        from mocap_sim.streams import _Ints

        self.log_time, self.chunk, self.offset = array("Q"), array("i"), array("Q")
        self.seq, self.dt, self.robot, self.frames = _Ints(), array("d"), array("i"), frames


def load_log(path: str | Path, rejected: dict[str, int] | None = None):
    """(scenario, :class:`RecordingLog`) of a recording: its messages checked and taken as
    :func:`mocap_sim.recording.load_recording` takes them (the others counted by topic into
    ``rejected`` and logged), in the order of :func:`dashboard.replay.events_from_topics`.

    Raises:
        mocap_sim.recording.RecordingError: not a readable recording, or no scenario in it.
    """
    from mocap_sim import recording as rec

    path = Path(path)
    rejected = {} if rejected is None else rejected
    with rec.collector_paused():
        topics: dict[str, _Topic] = {}
        alive_items: dict[str, list[tuple[int, tuple[str, bool]]]] = {}
        chunk_spans: list[tuple[int, int]] = []
        order: list[str] = []  # the topics in the order of their first message kept (load_recording's dict)
        scenario_text = _read(path, topics, alive_items, chunk_spans, rejected, order)
        sc = rec._scenario(path, scenario_text)
        fleet = sc.spec.fleet
        frame_key = wire.frame_key(fleet)
        kept: dict[str, tuple[_Topic, np.ndarray]] = {}
        for key, items in topics.items():  # each topic in log time order (file order among equal times)
            kept[key] = (items, np.argsort(np.frombuffer(items.log_time, np.uint64), kind="stable"))
        if frame_key in kept:  # first: a command may not answer a frame the world had not published
            items, rows = kept[frame_key]
            lt = np.frombuffer(items.log_time, np.uint64)[rows]
            kept[frame_key] = (items, _take(frame_key, rejected, rows, rec._taken_rows(
                lt.tolist(), _seq(items, rows), np.frombuffer(items.dt, np.float64)[rows].tolist(), None)))
        frames = kept.get(frame_key)
        frame_log = np.frombuffer(frames[0].log_time, np.uint64)[frames[1]] if frames else np.zeros(0, np.uint64)
        frame_seq = rec._ints(_seq(*frames)) if frames else np.zeros(0, np.int64)
        for key, (items, rows) in kept.items():
            if rec._seq_checked(fleet, key):
                lt = np.frombuffer(items.log_time, np.uint64)[rows]
                limits = rec._seq_limits(frame_log, frame_seq, lt) if key.endswith("/cmd") else None
                kept[key] = (items, _take(key, rejected, rows, rec._taken_rows(
                    lt.tolist(), _seq(items, rows), None, limits)))
        rec._log_rejected(path, rejected)
        return sc, _merged(path, order, kept, alive_items, chunk_spans)


def _seq(items: _Topic, rows: np.ndarray) -> list:
    values = items.seq.values
    if isinstance(values, array):
        return np.frombuffer(values, np.int64)[rows].tolist()
    return [values[j] for j in rows.tolist()]


def _take(key: str, rejected: dict[str, int], rows: np.ndarray, taken: list[int]) -> np.ndarray:
    if len(taken) < len(rows):
        rejected[key] = rejected.get(key, 0) + len(rows) - len(taken)
        return rows[np.array(taken, dtype=np.int64)]
    return rows


def _merged(path: Path, order: list[str], kept: dict[str, tuple[_Topic, np.ndarray]],
            alive_items: dict[str, list[tuple[int, tuple[str, bool]]]], chunk_spans) -> RecordingLog:
    """Every topic's taken messages, and the liveliness changes, in one log: by log time, then by
    topic (in the order their first messages came), then as they were (events_from_topics' order).
    One column at a time (the peak of a long recording's load)."""
    names = [key for key in order if key not in alive_items]
    tid = {key: k for k, key in enumerate(names)}
    alive: list[tuple[str, bool]] = []
    for key in order:
        alive.extend(a for _, a in alive_items.get(key, ()))

    def column(of_topic, of_alive, dtype) -> np.ndarray:
        parts, n_alive = [], 0
        for key in order:
            if key in alive_items:
                count = len(alive_items[key])
                parts.append(np.asarray(of_alive(key, n_alive, count), dtype=dtype))
                n_alive += count
            else:
                items, rows = kept[key]
                parts.append(np.asarray(of_topic(key, items, rows), dtype=dtype))
        return np.concatenate(parts) if parts else np.zeros(0, dtype)

    lt = column(lambda key, items, rows: np.frombuffer(items.log_time, np.uint64)[rows],
                lambda key, at, n: [ns for ns, _ in alive_items[key]], np.uint64)
    by_time = np.argsort(lt, kind="stable")
    lt = lt[by_time]
    t = (lt - lt[0]).astype(np.int64).astype(np.float64) * 1e-9 if lt.size else np.zeros(0)
    del lt
    kind = column(lambda key, items, rows: np.full(len(rows), KIND_FRAME if items.frames else KIND_MESSAGE),
                  lambda key, at, n: np.full(n, KIND_ALIVE), np.int8)[by_time]
    topic = column(lambda key, items, rows: np.full(len(rows), tid[key]), lambda key, at, n: np.full(n, -1),
                   np.int32)[by_time]
    robot = column(lambda key, items, rows: np.frombuffer(items.robot, np.int32)[rows],
                   lambda key, at, n: np.full(n, NO_ROBOT), np.int32)[by_time]
    chunk = column(lambda key, items, rows: np.frombuffer(items.chunk, np.int32)[rows],
                   lambda key, at, n: np.full(n, -1), np.int32)[by_time]
    offset = column(lambda key, items, rows: np.frombuffer(items.offset, np.uint64)[rows],
                    lambda key, at, n: np.arange(at, at + n), np.uint64)[by_time]  # (alive: into alive)
    alive_at = {int(i): alive[int(offset[i])] for i in np.flatnonzero(kind == KIND_ALIVE)}
    return RecordingLog(path, t, kind, robot, topic, names, chunk, offset, chunk_spans, alive_at)


def _read(path: Path, topics: dict[str, _Topic], alive_items: dict[str, list], chunk_spans: list[tuple[int, int]],
          rejected: dict[str, int], order: list[str]) -> str | None:
    """Read a recording's messages, each checked as mocap_sim.recording's reader checks them
    (the others counted by topic into ``rejected``), into ``topics`` (wire keys and other topics)
    and ``alive_items`` (liveliness changes, (log_time, (name, up))), with every chunk's file span
    into ``chunk_spans``; returns the scenario's TOML (None if it has none). Reads the file as a
    stream, as that reader does (a recording whose writer was killed: up to its last complete
    chunk)."""
    from dashboard.replay import message_from_json
    from mocap_sim.recording import UNREADABLE, _checked, ended_early, open_recording

    scenario_text = None
    kept = 0
    unconverted = 0
    f = open_recording(path)
    channels: dict[int, str] = {}
    problems: dict = {}

    def add(topic: str, log_time: int, data, chunk: int, offset: int) -> None:
        nonlocal kept, unconverted
        obj = _checked(topic, bytes(data), problems)
        if obj is None:
            rejected[topic] = rejected.get(topic, 0) + 1
            return
        kept += 1
        if topic.endswith("/alive"):  # (as events_from_topics tells them)
            if topic not in alive_items:
                alive_items[topic] = []
                order.append(topic)
            get = obj.get if isinstance(obj, dict) else {}.get
            alive_items[topic].append((log_time, (str(get("name")), bool(get("alive")))))
            return
        items = topics.get(topic)
        if items is None:
            if not isinstance(obj, dict):
                return
            items = topics[topic] = _Topic(obj.get("type") == _FRAME_TAG)
            order.append(topic)
        if wire.key_types(topic) is None:  # not a wire key: taken if it converts (events_from_topics)
            try:
                message_from_json(obj)
            except (ValueError, AttributeError) as exc:
                if unconverted == 0:
                    log.warning("replay: skipping recorded messages that do not convert (first: %s)", exc)
                unconverted += 1
                return
        items.log_time.append(log_time)
        items.chunk.append(chunk)
        items.offset.append(offset)
        seq = obj.get("seq", 0)
        items.seq.append(seq if isinstance(seq, int) else 0)
        if items.frames:
            items.dt.append(obj.get("dt", 0.01))
        tag = obj.get("type")
        sender = obj.get("sender")
        items.robot.append(wire.LEADER_ID if tag == _LEADER_TAG else NO_ROBOT if tag == _FRAME_TAG or not (
            isinstance(sender, int) and 0 <= sender <= wire.MAX_ID) else sender)

    with f:
        try:
            reader = StreamReader(f, skip_magic=False, emit_chunks=True)
            end = f.tell()
            for record in reader.records:
                start, end = end, f.tell()
                if isinstance(record, Message):
                    topic = channels.get(record.channel_id)
                    if topic is not None:
                        add(topic, record.log_time, record.data, -1, end - _HEADER.size - _MESSAGE.size - len(record.data))
                elif isinstance(record, Chunk):
                    c = len(chunk_spans)
                    chunk_spans.append((start, end))
                    for item in _chunk_messages(_decompressed(record)):  # (the whole chunk parsed first, as mcap does)
                        if isinstance(item, Channel):
                            channels[item.id] = item.topic
                        else:
                            channel_id, log_time, data, at = item
                            topic = channels.get(channel_id)
                            if topic is not None:
                                add(topic, log_time, data, c, at)
                elif isinstance(record, Channel):
                    channels[record.id] = record.topic
                elif isinstance(record, Metadata) and record.name == "scenario":
                    scenario_text = record.metadata.get("toml")
        except UNREADABLE as exc:
            ended_early(path, exc, bool(kept))
    return scenario_text
