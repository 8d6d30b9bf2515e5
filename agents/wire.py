"""The wire protocol: every message as a msgspec Struct, and every key expression.

Payloads are msgpack of frozen, tagged, array-like Structs (the tag is the first element). New
fields go at the end with defaults (msgspec's schema evolution); the protocol version is both in
the key prefix (``formation/v1``) and in each message's ``version`` field, which receivers check.

Key expressions are built only by the functions below::

    formation/v1/<fleet>/mocap/frame              all rigid bodies of one mocap frame
    formation/v1/<fleet>/leader/state             leader pose, velocities and rates
    formation/v1/<fleet>/robot/<id>/estimate      follower id's leader estimate + rates
    formation/v1/<fleet>/robot/<id>/cmd           (v, w) with the frame seq it answers
    formation/v1/<fleet>/robot/<id>/telemetry     errors, APF gains, link health, loop timing
    formation/v1/<fleet>/ctl/robot/<id>           operator / fault commands to one robot
    formation/v1/<fleet>/ctl/mocap                operator / fault commands to the world
    formation/v1/<fleet>/ctl/launcher             fault requests to the launcher (kill, restart, ...)
    formation/v1/<fleet>/faults/events            the launcher's log of injected faults
    formation/v1/<fleet>/alive/<name>             liveliness tokens (robots: their id)

Receiving: :class:`Inbox` decodes with one typed decoder per subscriber and drops (counting, and
logging once per source) any sample that fails to decode, has a wrong version, a non-finite or
absurd number, a sender id that does not match its key, or a sequence number that is not newer
than the last one accepted from that source. The process keeps running.
"""

from __future__ import annotations

import logging
import re
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import Annotated, Generic, Literal, TypeVar

import msgspec

PROTOCOL_VERSION = 1
PREFIX = "formation/v1"
LEADER_ID = 0

_FLEET = re.compile(r"[A-Za-z0-9_\-]+")

# Constrained floats: msgspec checks them in C while decoding, and a NaN fails every comparison,
# so NaN, inf and absurd values are rejected at decode time. Bounds are generous physical limits.
COORD_LIMIT = 1e4  # m: |x|, |y| a message carries
RATE_LIMIT = 1e3  # m/s, rad/s: |v|, |w| and rates a message carries
Coord = Annotated[float, msgspec.Meta(ge=-COORD_LIMIT, le=COORD_LIMIT)]  # m
Angle = Annotated[float, msgspec.Meta(ge=-10.0, le=10.0)]  # rad (wrapped values are in (-pi, pi])
Rate = Annotated[float, msgspec.Meta(ge=-RATE_LIMIT, le=RATE_LIMIT)]  # m/s, rad/s and their rates
Time = Annotated[float, msgspec.Meta(ge=-1e12, le=1e12)]  # s (simulated or wall clock)
Number = Annotated[float, msgspec.Meta(ge=-1e12, le=1e12)]  # anything else that must be finite

# Sizes a receiver may have to hold. A frame lists at most MAX_BODIES bodies (a scenario with
# more is refused), a telemetry message at most as many links, and body / robot ids run
# 0..MAX_ID: what a sender can make a receiver remember is bounded (see Inbox.MAX_SOURCES too).
MAX_BODIES = 1024
MAX_HOLDS_LISTED = 64  # MocapFrame.holds, MocapFrame.holds_late
MAX_ID = 999_999
BodyId = Annotated[int, msgspec.Meta(ge=0, le=MAX_ID)]
# an id in a key or a token name: ASCII digits, as int() takes, written as the key builders write it (no
# leading zero: robot/01/cmd is not robot 1's key, whose inbox source is robot/1/cmd, nor alive/01 its token)
_ID_DIGITS = f"(?:0|[1-9][0-9]{{0,{len(str(MAX_ID)) - 1}}})"

# How old (simulated s) a peer's estimate may be and still count: a follower's default
# --stale-after, and how long `formation report` holds a follower's last estimate.
STALE_AFTER_S = 0.25
# After this long (wall s) without a sample from a source, an inbox takes any seq from it again (a
# restarted process numbers from 0); before, a seq not newer than its last is dropped.
RESTART_AFTER_S = 2.0


class _Msg(msgspec.Struct, frozen=True, array_like=True):
    pass


class Body(_Msg):
    """One rigid body in a mocap frame. kind: 0 robot, 1 obstacle. cmd_seq (robots): the seq of the
    command the world applied over the step that ended at this frame (-1: none, the robot stood)."""

    id: BodyId
    kind: int
    x: Coord
    y: Coord
    theta: Angle
    valid: bool
    cmd_seq: int = -1


ROBOT, OBSTACLE = 0, 1
# A robot's command drives it while it answers one of the last CMD_TIMEOUT_FRAMES frames, then the
# robot stops (`formation mocap`'s and `formation driver`'s default)
CMD_TIMEOUT_FRAMES = 3


class MocapFrame(_Msg, tag="frame"):
    """All bodies at tick ``seq``; ``stamp`` is simulated time (s), ``wall`` the publisher's clock."""

    version: int
    seq: int
    stamp: Time
    wall: Time
    bodies: Annotated[list[Body], msgspec.Meta(max_length=MAX_BODIES)]
    dt: Annotated[float, msgspec.Meta(gt=0, le=10.0)] = 0.01  # the world's tick (s)
    paused: bool = False
    # >= 0: the world holds (paused) at this tick for fault number ``hold`` of a lockstep run's
    # plan, until the launcher has injected it and sends WorldControl("release", hold)
    hold: int = -1
    # a lockstep world holding for faults, its answer to WorldControl hold_at (faults asked for at
    # run time for a time to come): ``holds`` the times of those it took, earliest first, until
    # the hold at that time is released; ``holds_late`` the latest it heard of too late (it was at
    # that time or past it). The launcher answers a `formation fault --at` by them: scheduled, or
    # refused (a fault started on some later tick would make another run each time)
    holds: Annotated[list[Time], msgspec.Meta(max_length=MAX_HOLDS_LISTED)] = []
    holds_late: Annotated[list[Time], msgspec.Meta(max_length=MAX_HOLDS_LISTED)] = []


class _LeaderFields(_Msg):
    """A leader state [x, y, theta, v, w] and its rates [dx, dy, dtheta], valid at ``stamp``: the
    fields the leader's own state and a follower's estimate of it share (not a message itself)."""

    version: int
    sender: BodyId
    seq: int
    stamp: Time
    wall: Time
    x: Coord
    y: Coord
    theta: Angle
    v: Rate
    w: Rate
    dx: Rate
    dy: Rate
    dtheta: Rate


class LeaderState(_LeaderFields, tag="leader"):
    """The leader's state valid at ``stamp`` (published at tick ``seq``, for tick seq + 1)."""


class Estimate(_LeaderFields, tag="estimate"):
    """Follower ``sender``'s leader estimate valid at ``stamp`` and the rates of its last step."""


class Command(_Msg, tag="cmd"):
    """A robot's (v, w) answering frame ``seq``; ``frame_wall`` echoes that frame's wall clock."""

    version: int
    sender: BodyId
    seq: int
    stamp: Time
    wall: Time
    v: Rate
    w: Rate
    frame_wall: Time


# "lossy": up and fresh, with some of its samples lost on purpose (a lossy_link fault, SetLink.loss)
LinkState = Literal["fresh", "stale", "dropped", "missing", "lossy"]
Probability = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]


# a random id (a FaultRequest's, echoed by its answers; a process's, in its telemetry); 0: none
RequestId = Annotated[int, msgspec.Meta(ge=0, le=2**63 - 1)]


class LinkHealth(_Msg):
    """State of one incoming link (peer 0 is the leader link) and the age of its last sample (s,
    -1 if none yet)."""

    peer: BodyId
    state: LinkState
    age: Number


class BodyGain(_Msg):
    """The APF gain s_ij a follower holds for body ``id``."""

    id: BodyId
    gain: Number


class Telemetry(_Msg, tag="telemetry"):
    """What a follower reports every tick (``seq``, ``stamp``: the frame its command answers).
    ``ex``, ``ey``: E_i of eq. (15), world frame; ``x_e``, ``y_e``, ``th_e``: the errors of eq.
    (16); ``grad_x``, ``grad_y``: the summed, saturated APF gradient; ``xi_x``, ``xi_y``: the
    formation offset it holds now; ``latency_ms``: frame publication to command publication;
    ``rejected``: samples its inboxes dropped so far. ``gain_min``/``gain_max`` and ``gains`` are
    the APF gains the tick's command was made with; ``gains`` lists only those that differ from
    the scenario's gain_init (the others are at it)."""

    version: int
    sender: BodyId
    seq: int
    stamp: Time
    wall: Time
    ex: Number
    ey: Number
    x_e: Number
    y_e: Number
    th_e: Number
    grad_x: Number
    grad_y: Number
    gain_min: Number
    gain_max: Number
    xi_x: Coord
    xi_y: Coord
    links: Annotated[list[LinkHealth], msgspec.Meta(max_length=MAX_BODIES)]
    watchdog: Literal["ok", "no-pose", "no-frames", "geofence"]
    compute_ms: Number
    latency_ms: Number
    rejected: int
    gains: Annotated[list[BodyGain], msgspec.Meta(max_length=MAX_BODIES)] = []
    # the sending process's id, drawn at random when it starts (0: none, telemetry from before
    # it): a follower started again counts `rejected` from 0, which this tells apart from a
    # count that stayed (the fault report's garbage detection)
    boot: RequestId = 0


class SetLink(_Msg, tag="set_link"):
    """Drop (up=False) or restore a follower's incoming link from ``peer`` (0: the leader). An up
    link with ``loss`` > 0 loses that fraction of the peer's samples, chosen by ``seed`` and each
    sample's stamp (agents.core.loss.sample_lost): a lossy_link fault."""

    version: int
    peer: BodyId
    up: bool
    loss: Probability = 0.0
    seed: Annotated[int, msgspec.Meta(ge=0, le=2**31)] = 0


class SetFormation(_Msg, tag="set_formation"):
    """New formation offset Xi for the receiving follower (world frame, m)."""

    version: int
    xi_x: Coord
    xi_y: Coord


class WorldControl(_Msg, tag="world"):
    """Pause, resume or reset the simulated world, or release its hold number ``hold`` (see
    MocapFrame.hold; a release of another hold than the current one is ignored); ``hold_at``: a
    lockstep world holding for faults holds also at the first frame at or after simulated time
    ``at``, and ``duration`` after that when it is > 0 (a fault requested for a time to come);
    ``fault`` names that fault (the launcher's number + 1; 0: none said), so that another fault of
    the same time and duration is another request, not the same one asked again."""

    version: int
    action: Literal["pause", "resume", "reset", "release", "hold_at"]
    hold: int = -1
    at: Annotated[float, msgspec.Meta(ge=-1, le=1e9)] = -1.0  # s (simulated)
    duration: Annotated[float, msgspec.Meta(ge=0, le=1e6)] = 0.0
    fault: RequestId = 0


class BodyDropout(_Msg, tag="dropout"):
    """Blind the mocap for one body for ``duration`` seconds of simulated time (0: restore)."""

    version: int
    body: BodyId
    duration: Annotated[float, msgspec.Meta(ge=0, le=1e6)]



FaultKind = Literal["drop_link", "restore_link", "drop_leader_link", "restore_leader_link", "kill", "restart",
                    "blind", "partition", "heal", "restart_router", "garbage", "lossy_link", "lossy_leader_link"]


class FaultRequest(_Msg, tag="fault"):
    """Ask the launcher to inject (or undo) a fault; ``duration`` > 0 undoes it after that many
    simulated seconds. ``robot`` and ``peer`` name the target (a link is robot-peer); ``host``, of a
    partition or heal, names a host of the scenario's ``[deploy] hosts`` instead (its uplink cut).
    ``at`` >= 0: start it at that simulated time, as a fault of the plan (-1: at once)."""

    version: int
    kind: FaultKind
    robot: Annotated[int, msgspec.Meta(ge=-1, le=MAX_ID)] = -1  # -1: none
    peer: Annotated[int, msgspec.Meta(ge=-1, le=MAX_ID)] = -1
    duration: Annotated[float, msgspec.Meta(ge=0, le=1e6)] = 0.0
    at: Annotated[float, msgspec.Meta(ge=-1, le=1e9)] = -1.0  # s (simulated)
    loss: Probability = 0.0  # lossy_link, lossy_leader_link: the fraction of samples lost (> 0)
    request: RequestId = 0  # chosen by the sender (`formation fault`: random); the launcher's answers carry it
    host: Annotated[str, msgspec.Meta(max_length=8)] = ""  # partition, heal: a host ("": none)


class FaultEvent(_Msg, tag="fault_event"):
    """The launcher's log of a fault: ``phase`` start or end, at simulated time ``stamp``; or its
    answer to a request it did not carry out (``refused``, ``fault`` -1, the reason in ``detail``
    as {"reason": ...}), or will carry out later: ``scheduled`` (for a time to come) or ``queued``
    (at the world's first frame). ``request`` is the id of the request the event answers (its
    refusal, scheduling or queueing, the start it asked for, or the end of a fault it undid), 0
    for none (a fault of the plan, a timed end). ``robot``, ``peer``: -1 for none; ``detail``: a
    JSON object in a string (a timed fault's start: its ``duration``; a host's partition: its
    ``host``)."""

    version: int
    seq: int
    stamp: Time
    wall: Time
    fault: int  # index of the fault in this run
    kind: Annotated[str, msgspec.Meta(max_length=64)]
    phase: Literal["start", "end", "refused", "scheduled", "queued"]
    robot: int = -1
    peer: int = -1
    detail: Annotated[str, msgspec.Meta(max_length=65536)] = ""  # JSON object with the launcher's own measurements (e.g. router restart times)
    request: RequestId = 0


RobotControl = SetLink | SetFormation
MocapControl = WorldControl | BodyDropout
Message = (MocapFrame | LeaderState | Estimate | Command | Telemetry | SetLink | SetFormation | WorldControl
           | BodyDropout | FaultRequest | FaultEvent)



def check_fleet(fleet: str) -> str:
    if not _FLEET.fullmatch(fleet):
        raise ValueError(f"fleet name must be letters, digits, '-' or '_', got {fleet!r}")
    return fleet


def fleet_prefix(fleet: str) -> str:
    return f"{PREFIX}/{check_fleet(fleet)}"


def all_key(fleet: str) -> str:
    """Every key of a fleet (the dashboard's and the recorder's subscription)."""
    return f"{fleet_prefix(fleet)}/**"


# The fleet-wide topics, under a fleet's prefix (its keys below; decoders match them).
FRAME_TOPIC = "mocap/frame"
LEADER_TOPIC = "leader/state"
FAULT_EVENTS_TOPIC = "faults/events"


def frame_key(fleet: str) -> str:
    return f"{fleet_prefix(fleet)}/{FRAME_TOPIC}"


def leader_key(fleet: str) -> str:
    return f"{fleet_prefix(fleet)}/{LEADER_TOPIC}"


def estimate_key(fleet: str, robot: int) -> str:
    return f"{fleet_prefix(fleet)}/robot/{int(robot)}/estimate"


def cmd_key(fleet: str, robot: int) -> str:
    return f"{fleet_prefix(fleet)}/robot/{int(robot)}/cmd"


def all_cmd_key(fleet: str) -> str:
    return f"{fleet_prefix(fleet)}/robot/*/cmd"


def telemetry_key(fleet: str, robot: int) -> str:
    return f"{fleet_prefix(fleet)}/robot/{int(robot)}/telemetry"


def ctl_robot_key(fleet: str, robot: int) -> str:
    return f"{fleet_prefix(fleet)}/ctl/robot/{int(robot)}"


def ctl_mocap_key(fleet: str) -> str:
    return f"{fleet_prefix(fleet)}/ctl/mocap"


def ctl_launcher_key(fleet: str) -> str:
    return f"{fleet_prefix(fleet)}/ctl/launcher"


def fault_event_key(fleet: str) -> str:
    return f"{fleet_prefix(fleet)}/{FAULT_EVENTS_TOPIC}"


def alive_key(fleet: str, name: str | int) -> str:
    return f"{fleet_prefix(fleet)}/alive/{name}"


def alive_prefix(fleet: str) -> str:
    return f"{fleet_prefix(fleet)}/alive/"


# no more digits than MAX_ID has: a longer number is no robot's (and int() of a 5000-digit one raises)
_ROBOT_KEY = re.compile(rf"formation/v1/[A-Za-z0-9_\-]+/robot/({_ID_DIGITS})/(estimate|cmd|telemetry)$")
_ALIVE_ROBOT = re.compile(_ID_DIGITS)


def robot_of_alive(name: str) -> int | None:
    """The robot id a liveliness token name stands for (``alive/<id>``), or None (another process,
    or no number a robot can have; str.isdigit() also passes digits int() refuses, e.g. '²')."""
    return int(name) if _ALIVE_ROBOT.fullmatch(name) else None


def robot_of_key(key: str) -> int | None:
    """The robot id in a robot/<id>/... key, or None."""
    m = _ROBOT_KEY.match(key)
    return int(m.group(1)) if m else None


_KEY_TYPES = {FRAME_TOPIC: (MocapFrame,), LEADER_TOPIC: (LeaderState,), "estimate": (Estimate,),
              "cmd": (Command,), "telemetry": (Telemetry,), "ctl/robot": (SetLink, SetFormation),
              "ctl/mocap": (WorldControl, BodyDropout), "ctl/launcher": (FaultRequest,),
              FAULT_EVENTS_TOPIC: (FaultEvent,)}


def key_types(key: str) -> tuple[type[msgspec.Struct], ...] | None:
    """The message types that belong on ``key``, or None for a key no message belongs on."""
    rest = key.split("/", 3)[-1] if key.startswith(PREFIX + "/") else key
    kind = rest
    if robot_of_key(key) is not None:
        kind = rest.rsplit("/", 1)[-1]
    elif rest.startswith("ctl/robot/"):
        kind = "ctl/robot"
    return _KEY_TYPES.get(kind)


def key_problem(key: str, msg: msgspec.Struct) -> str | None:
    """Why a decoded message does not belong on ``key`` (another kind of message, or a robot id
    that is not the key's), or None. For subscribers that take every message type (recorder)."""
    robot = robot_of_key(key)
    allowed = key_types(key)
    if allowed is None:
        return f"no message belongs on {key}"
    if not isinstance(msg, allowed):
        return f"a {type(msg).__name__} on a key of {'/'.join(c.__name__ for c in allowed)}"
    if robot is not None and getattr(msg, "sender", robot) != robot:
        return f"sender {getattr(msg, 'sender')} on the key of robot {robot}"
    return None


def encode(msg: Message) -> bytes:
    return msgspec.msgpack.encode(msg)


def validate(msg: msgspec.Struct) -> str | None:
    """Why a decoded message is unusable, or None if it is fine. (Numbers were range-checked by
    the decoder: every float field is a constrained type.)"""
    if getattr(msg, "version", PROTOCOL_VERSION) != PROTOCOL_VERSION:
        return f"protocol version {getattr(msg, 'version')} (expected {PROTOCOL_VERSION})"
    return None


T = TypeVar("T")


def same_period(dt: float, world_dt: float) -> bool:
    """A frame's dt is the world's (to rounding): the rule of :class:`FramePeriod`, and of the
    report's frames (mocap_sim.recording.taken)."""
    return abs(dt - world_dt) <= 1e-9 * world_dt


class FramePeriod:
    """The period (``dt``) of the frames a robot takes, which it steps its law by.

    A world keeps its rate: `formation mocap` and `formation bridge` stamp every frame with the
    same dt. One frame of another (valid on the wire: up to 10 s, a world at 0.1 Hz) made two
    followers of a running fleet step their observers by 10 s, publish rates beyond the wire's
    (dropped by their neighbours for 11 s) and the fleet collide. A frame whose dt is not that of
    the frames taken before it is refused (:meth:`problem`, for :meth:`Inbox.accept`'s ``check``),
    unless none was taken for RESTART_AFTER_S: a world started again, maybe at another rate.
    """

    def __init__(self) -> None:
        self.dt: float | None = None
        self._at = -float("inf")  # monotonic time of the last frame taken
        self._lock = threading.Lock()

    def accept(self, inbox: "Inbox[MocapFrame]", key: str, payload: bytes) -> MocapFrame | None:
        """``inbox.accept`` of a frame, checked and taken in one step: zenoh may call a subscriber
        on several threads, and two first frames (one forged) checked at once would both pass."""
        with self._lock:
            msg = inbox.accept(key, payload, check=self.problem)
            if msg is not None:
                self.took(msg)
            return msg

    def problem(self, frame: MocapFrame) -> str | None:
        if (self.dt is None or time.monotonic() - self._at >= RESTART_AFTER_S
                or same_period(frame.dt, self.dt)):
            return None
        return f"dt {frame.dt:.9g} s, where the world's frames have {self.dt:.9g} s"

    def took(self, frame: MocapFrame) -> None:
        """A frame was taken: its dt is the world's (from now on, or again)."""
        self.dt = frame.dt
        self._at = time.monotonic()


def supersedes(frame: MocapFrame, newest: MocapFrame | None, newest_at: float, now: float) -> bool:
    """Whether ``frame``, just taken (:meth:`FramePeriod.accept`), is to replace ``newest``, the
    frame a robot holds as its newest (taken at monotonic time ``newest_at``; ``now`` is the
    monotonic time): a later one, or any once none came for RESTART_AFTER_S (a world started
    again numbers from 0). zenoh may call a subscriber on several threads: two frames taken in
    order can reach the robot's lock in the other, and the older one, held as the newest, read
    as a world reset (its stamp before the last stepped one)."""
    return newest is None or frame.seq > newest.seq or now - newest_at >= RESTART_AFTER_S


class Inbox(Generic[T]):
    """Decodes and checks the samples of one subscriber.

    Sequence numbers must increase per source (key); after ``restart_after_s`` of silence any seq
    is accepted again, so a restarted process is heard. Rejections are counted by reason, and the
    first rejection of each source is logged (later ones only counted).

    Memory is bounded: the last seqs of at most MAX_SOURCES sources are kept (the one heard least
    recently is forgotten first, so a flood of made-up keys cannot push out a live source that
    keeps publishing for long), and at most MAX_SOURCES sources are logged by name, then one line
    says that further sources are only counted.
    """

    MAX_SOURCES = 4 * MAX_BODIES  # a fleet's every robot has 3 keys (estimate, cmd, telemetry)

    def __init__(self, kind: type[T], log: logging.Logger, *, check_seq: bool = True,
                 restart_after_s: float = RESTART_AFTER_S) -> None:
        self.kind = kind
        self._decoder = msgspec.msgpack.Decoder(kind)
        self._log = log
        self._check_seq = check_seq
        self._restart_after = restart_after_s
        self._last_seq: dict[str, tuple[int, float]] = {}
        self._seq_lock = threading.Lock()
        self._logged: set[str] = set()
        self._logged_full = False  # MAX_SOURCES sources named: the line saying so was written
        self.rejected: Counter[str] = Counter()

    @property
    def total_rejected(self) -> int:
        return sum(self.rejected.values())

    def accept(self, key: str, payload: bytes, *, sender: int | None = None, seq_limit: int | None = None,
               check_key: bool = False, check: Callable[[T], str | None] | None = None) -> T | None:
        """The decoded message, or None if it was dropped.

        Args:
            key: the sample's key expression (the source).
            payload: its bytes.
            sender: the robot id the key implies; a message claiming another is dropped.
            seq_limit: the largest seq that can be genuine (a command cannot answer a frame not yet
                published); a larger one is dropped before it is remembered as the source's last.
            check_key: drop a message that does not belong on its key (:func:`key_problem`).
            check: the receiver's own check of a decoded message: why it is unusable, or None (e.g.
                :meth:`FramePeriod.problem`); a message it refuses is dropped as invalid, before
                its seq is remembered.
        """
        try:
            msg = self._decoder.decode(payload)
        except msgspec.ValidationError as exc:  # well-formed msgpack, wrong type or value (NaN, inf, huge)
            return self._reject(key, "invalid", str(exc))
        except msgspec.DecodeError as exc:
            return self._reject(key, "undecodable", str(exc))
        reason = validate(msg)  # type: ignore[arg-type]
        if reason is not None:
            return self._reject(key, "invalid", reason)
        if sender is not None and getattr(msg, "sender", sender) != sender:
            return self._reject(key, "spoofed", f"sender {getattr(msg, 'sender')} on the key of robot {sender}")
        if check_key:
            problem = key_problem(key, msg)  # type: ignore[arg-type]
            if problem is not None:
                return self._reject(key, "wrong-key", problem)
        if check is not None and (problem := check(msg)) is not None:
            return self._reject(key, "invalid", problem)
        seq = getattr(msg, "seq", None)
        if seq_limit is not None and seq is not None and seq > seq_limit:
            return self._reject(key, "future-seq", f"seq {seq} after the latest possible {seq_limit}")
        if self._check_seq and seq is not None:
            now = time.monotonic()
            with self._seq_lock:  # accept() runs in several callback threads, forget() in another
                last = self._last_seq.get(key)
                if last is not None and seq <= last[0] and now - last[1] < self._restart_after:
                    old = last[0]
                else:
                    old = None
                    self._last_seq.pop(key, None)  # re-inserted last: the dict runs from least to most recent
                    if len(self._last_seq) >= self.MAX_SOURCES:
                        del self._last_seq[next(iter(self._last_seq))]
                    self._last_seq[key] = (seq, now)
            if old is not None:
                return self._reject(key, "old-seq", f"seq {seq} after {old}")
        return msg

    def reject(self, key: str, reason: str, detail: str) -> None:
        """Count and log (once per source, as every drop) a sample its subscriber drops for a reason
        of its own, before decoding (e.g. a key naming no robot it knows)."""
        self._reject(key, reason, detail)

    def forget(self, key: str) -> None:
        """Forget a source's last seq (its process restarted: its liveliness token came back)."""
        with self._seq_lock:
            self._last_seq.pop(key, None)

    def _reject(self, key: str, reason: str, detail: str) -> None:
        self.rejected[reason] += 1
        if key not in self._logged:
            if len(self._logged) >= self.MAX_SOURCES:
                if not self._logged_full:
                    self._logged_full = True
                    self._log.warning("dropped samples from %d sources; drops from further sources are only "
                                      "counted", self.MAX_SOURCES)
                return None
            self._logged.add(key)
            self._log.warning("dropped a sample on %s (%s: %s); further drops from it are only counted",
                              key, reason, detail)
        return None

