"""What `formation report` keeps of a recording's messages: each stream as a few flat columns.

A report of a recording needs a handful of fields per message (a frame's robot poses, a
command's (v, w), an estimate's state and rates, a telemetry's gains and link states); kept as
the decoded JSON objects, a 25-minute recording of a 6-follower fleet at 50 Hz (1.5 million
messages) took 2.46 GB to report. Here every checked message is read once, as it is read from the
file, into typed arrays (``array.array``: 8 bytes a number, about 100 bytes a message), and its
object is dropped: 0.64 GB to report, figures included.

The fields are read from the message's JSON object exactly as the report read the objects it
kept (``m["v"]``, ``m.get("dt", 0.01)``, a body's ``cmd_seq`` -1 if absent), so the run it
rebuilds is the same. A stream's rows are in the order they were added until :meth:`Stream.sort`.

Per-message lists (a frame's bodies, a telemetry's links and gains) are flat arrays of items, a
message's items at ``start[j] : start[j] + count[j]`` (see :func:`segments`).
"""

from __future__ import annotations

import typing
from array import array

import numpy as np
import numpy.typing as npt

from agents import wire

# a link's state as a small code (Telemetry.links[].state)
LINK_STATES: tuple[str, ...] = typing.get_args(wire.LinkState)
LINK_CODE = {s: c for c, s in enumerate(LINK_STATES)}


class _Ints:
    """A column of Python ints: int64 while they fit, else a list (the wire's seq, cmd_seq and
    rejected counts are unbounded ints, and a recording may hold any)."""

    __slots__ = ("values",)

    def __init__(self) -> None:
        self.values: array | list = array("q")

    def append(self, value: int) -> None:
        try:
            self.values.append(value)
        except OverflowError:
            self.values = list(self.values)
            self.values.append(value)

    def numpy(self) -> np.ndarray:
        """(n,) int64, or object (Python ints) if one does not fit."""
        if isinstance(self.values, array):
            return _numpy(self.values, np.int64)
        return np.array(self.values, dtype=object)


def _numpy(values: array, dtype) -> np.ndarray:
    """An array.array as numpy, without a copy (read-only)."""
    return np.frombuffer(values, dtype=dtype)


def _floats(values: array, rows: int, width: int) -> npt.NDArray[np.float64]:
    """(rows, width) float64 of a flat array('d')."""
    return _numpy(values, np.float64).reshape(rows, width)


def segments(start: np.ndarray, count: np.ndarray) -> np.ndarray:
    """The item indices of rows with items at ``start[j] : start[j] + count[j]``, row after row."""
    total = int(count.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    ends = np.cumsum(count)
    return np.repeat(start - ends + count, count) + np.arange(total)


class Stream:
    """One topic's messages: log time (ns), seq and float fields ``FLOATS`` by row."""

    FLOATS: tuple[str, ...] = ()

    def __init__(self) -> None:
        self._log_time = array("Q")
        self._seq = _Ints()
        self._floats = array("d")
        self.log_time = self.seq = self.floats = None  # numpy, by finish()

    def add(self, log_time: int, m: dict) -> None:
        self._log_time.append(log_time)
        self._seq.append(m["seq"])
        self._floats.extend([m[name] for name in self.FLOATS])

    def finish(self) -> Stream:
        """The columns as numpy arrays (rows as added); no more add() after."""
        self.log_time = _numpy(self._log_time, np.uint64)
        self.seq = self._seq.numpy()
        self.floats = _floats(self._floats, len(self._log_time), len(self.FLOATS))
        return self

    def __len__(self) -> int:
        return len(self.log_time) if self.log_time is not None else len(self._log_time)

    def column(self, name: str) -> npt.NDArray[np.float64]:
        return self.floats[:, self.FLOATS.index(name)]

    def take(self, rows: np.ndarray) -> None:
        """Keep only ``rows`` (indices, in that order)."""
        self.log_time, self.seq, self.floats = self.log_time[rows], self.seq[rows], self.floats[rows]

    def sort(self) -> None:
        """Rows in log time order (messages logged at the same time stay in file order)."""
        if len(self.log_time) > 1 and np.any(self.log_time[1:] < self.log_time[:-1]):
            self.take(np.argsort(self.log_time, kind="stable"))


class CommandStream(Stream):
    FLOATS = ("v", "w", "frame_wall")


class EstimateStream(Stream):
    FLOATS = ("stamp", "x", "y", "theta", "v", "w", "dx", "dy", "dtheta")


class FrameStream(Stream):
    """Mocap frames, and of their bodies the robots' (obstacles are the scenario's): id, pose
    and the seq of the command applied (``cmd_seq``, -1 none)."""

    FLOATS = ("stamp", "wall", "dt")

    def __init__(self) -> None:
        super().__init__()
        self._paused = array("b")
        self._body_count = array("q")
        self._body_id = array("q")
        self._body_pose = array("d")
        self._body_cmd_seq = _Ints()

    def add(self, log_time: int, m: dict) -> None:
        self._log_time.append(log_time)
        self._seq.append(m["seq"])
        self._floats.extend((m["stamp"], m["wall"], m.get("dt", 0.01)))
        self._paused.append(bool(m.get("paused")))
        count = 0
        for b in m["bodies"]:
            if b["kind"] == wire.ROBOT:
                self._body_id.append(b["id"])
                self._body_pose.extend((b["x"], b["y"], b["theta"]))
                self._body_cmd_seq.append(b.get("cmd_seq", -1))
                count += 1
        self._body_count.append(count)

    def finish(self) -> FrameStream:
        super().finish()
        self.paused = _numpy(self._paused, np.int8).astype(bool)
        self.body_count = _numpy(self._body_count, np.int64)
        self.body_start = np.cumsum(self.body_count) - self.body_count
        self.body_id = _numpy(self._body_id, np.int64)
        self.body_pose = _floats(self._body_pose, len(self._body_id), 3)
        self.body_cmd_seq = self._body_cmd_seq.numpy()
        return self

    def take(self, rows: np.ndarray) -> None:
        super().take(rows)
        self.paused, self.body_count, self.body_start = self.paused[rows], self.body_count[rows], self.body_start[rows]


class TelemetryStream(Stream):
    """Telemetry: the gains (``gain_min``, ``gain_max``, ``gains`` by body id, ``has_gains`` False
    for telemetry from before Telemetry.gains) and what the fault report reads: the links' states
    by peer, the watchdog (``no_pose``), the ``rejected`` count and the sender's ``boot`` (0 for
    telemetry from before Telemetry.boot)."""

    FLOATS = ("stamp", "gain_min", "gain_max")

    def __init__(self) -> None:
        super().__init__()
        self._rejected = _Ints()
        self._boot = array("q")  # (wire.RequestId: 0 to 2**63 - 1, an int64)
        self._flags = array("b")  # 1: watchdog no-pose, 2: has gains
        self._link_count = array("q")
        self._link_peer = array("q")
        self._link_state = array("b")
        self._gain_count = array("q")
        self._gain_id = array("q")
        self._gain = array("d")

    def add(self, log_time: int, m: dict) -> None:
        self._log_time.append(log_time)
        self._seq.append(m["seq"])
        self._floats.extend((m["stamp"], m["gain_min"], m["gain_max"]))
        self._rejected.append(m["rejected"])
        self._boot.append(m.get("boot", 0))
        gains = m.get("gains")
        self._flags.append((m["watchdog"] == "no-pose") | (2 if "gains" in m else 0))
        links = m["links"]
        self._link_count.append(len(links))
        for link in links:
            self._link_peer.append(link["peer"])
            self._link_state.append(LINK_CODE[link["state"]])
        self._gain_count.append(len(gains) if gains is not None else 0)
        for g in gains or ():
            self._gain_id.append(g["id"])
            self._gain.append(g["gain"])

    def finish(self) -> TelemetryStream:
        super().finish()

        self.rejected = self._rejected.numpy()
        self.boot = _numpy(self._boot, np.int64)
        flags = _numpy(self._flags, np.int8)
        self.no_pose, self.has_gains = (flags & 1).astype(bool), (flags & 2).astype(bool)
        self.link_count, self.link_peer = _numpy(self._link_count, np.int64), _numpy(self._link_peer, np.int64)
        self.link_start = np.cumsum(self.link_count) - self.link_count
        self.link_state = _numpy(self._link_state, np.int8)
        self.gain_count, self.gain_id = _numpy(self._gain_count, np.int64), _numpy(self._gain_id, np.int64)
        self.gain_start = np.cumsum(self.gain_count) - self.gain_count
        self.gain = _numpy(self._gain, np.float64)
        return self

    def take(self, rows: np.ndarray) -> None:
        super().take(rows)
        self.rejected, self.no_pose, self.has_gains = self.rejected[rows], self.no_pose[rows], self.has_gains[rows]
        self.boot = self.boot[rows]
        self.link_count, self.link_start = self.link_count[rows], self.link_start[rows]
        self.gain_count, self.gain_start = self.gain_count[rows], self.gain_start[rows]

    def link_is(self, peer: int, states: tuple[str, ...]) -> npt.NDArray[np.bool_]:
        """(n,) whether a message lists a link from ``peer`` in one of ``states``."""
        items = segments(self.link_start, self.link_count)
        row = np.repeat(np.arange(len(self.link_count)), self.link_count)
        hit = (self.link_peer[items] == peer) & np.isin(self.link_state[items], [LINK_CODE[s] for s in states])
        out = np.zeros(len(self.link_count), dtype=bool)
        out[row[hit]] = True
        return out


# the column stream of each message type a report reads (a topic of another type is not kept)
STREAM_OF: dict[type, type[Stream]] = {
    wire.MocapFrame: FrameStream, wire.LeaderState: Stream, wire.Command: CommandStream,
    wire.Estimate: EstimateStream, wire.Telemetry: TelemetryStream,
}


class Streams:
    """A recording's messages by topic, as a report keeps them: the column streams of
    :data:`STREAM_OF`, the fault events and topics that are no wire key (the liveliness log) as
    their objects [(log_time_ns, obj)], nothing of the rest (control messages)."""

    def __init__(self) -> None:
        self.columns: dict[str, Stream] = {}
        self.objects: dict[str, list[tuple[int, object]]] = {}
        self._sink: dict[str, object] = {}  # topic -> its add(log_time, obj), or None: not kept

    def add(self, topic: str, log_time: int, obj) -> None:
        """One checked message (see mocap_sim.recording): its object as the recorder wrote it."""
        sink = self._sink.get(topic, False)
        if sink is False:
            sink = self._sink[topic] = self._sink_of(topic)
        if sink is not None:
            sink(log_time, obj)

    def _sink_of(self, topic: str):
        kinds = wire.key_types(topic)
        if kinds is None or kinds == (wire.FaultEvent,):
            items = self.objects.setdefault(topic, [])
            return lambda log_time, obj: items.append((log_time, obj))
        cls = STREAM_OF.get(kinds[0]) if len(kinds) == 1 else None
        if cls is None:
            return None
        stream = self.columns[topic] = cls()
        return stream.add

    def finish(self) -> Streams:
        for stream in self.columns.values():
            stream.finish()
        return self

    @classmethod
    def of_topics(cls, topics: dict[str, list[tuple[int, object]]]) -> Streams:
        """The streams of messages by topic as :func:`mocap_sim.recording.load_recording` gives
        them, in their order."""
        out = cls()
        for topic, items in topics.items():
            for log_time, obj in items:
                out.add(topic, log_time, obj)
        return out.finish()
