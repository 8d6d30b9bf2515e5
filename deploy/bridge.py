"""`formation bridge SCENARIO`: a motion-capture bridge that reads poses as JSON lines on stdin
and publishes them as mocap frames, for `formation run --no-mocap` on real robots.

A lab's tracker SDK (NatNet, Vicon DataStream, a ROS topic, ...) is read by a small script of the
lab's own, in any language, that writes one line per pose update::

    {"id": 1, "x": 0.52, "y": -1.10, "theta": 1.57}
    {"id": 2, "x": 1.02, "y": -0.40, "theta": 0.10, "valid": false}

(world frame, metres and radians, as in the README; ``valid`` defaults to true; other fields are
ignored.) Instead of theta a line may give the body's orientation as a quaternion, ``"qx", "qy",
"qz", "qw"`` (the tracker's own, scalar last): the heading is then the direction of the rigid
body's local +x axis on the floor (define the body in the tracker with x forward). ``--up y``
takes a tracker whose vertical axis is y (OptiTrack Motive's default): the floor's (x, y) are the
line's (x, -z), and the heading is about its y axis. The bridge publishes a frame every period of
the scenario's rate (or ``--rate``), on its own clock: ``seq`` counts frames, ``stamp`` is
``seq / rate`` from 0 when every robot of the scenario is alive (as the simulated world starts),
and each body its newest pose. A body whose newest pose is older than ``--stale-frames``
periods is sent with that pose and ``valid = false`` (its follower's watchdog then stops it); a
body never seen yet is left out of the frame (a pose at the origin would read as a collision in
the run's metrics). The scenario's obstacles are sent from the scenario unless the lines give them.

A line that is not such a JSON object, a pose out of range or an id that is not a body of the
scenario is counted, logged (the first of each kind) and dropped; the bridge goes on. A pose that
is implausible but may be right is published as it is, and counted, and warned of once per body
and kind: a theta beyond 2 pi (degrees?), a body that moved faster than ``--max-speed``
(10 m/s) between two frames (a replayed old line, millimetres), and a body more than FAR_M
(50 m) outside the area of the scenario's start poses, obstacles, leader's path and arena
(millimetres again, which a body standing still shows no other way). It stops on
SIGINT/SIGTERM, or at the end of stdin; a pipe whose writer ends while the bridge still waits for
its router ends it too (exit 1, nothing was published), and so does an input that ends before
the first frame (exit 1: a file of poses is read at once, and the first frame waits for every
robot to be alive).
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import select
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import Annotated

import msgspec
import zenoh

from agents import wire
from agents.core.angles import wrap
from agents.transport import (Presence, RouterWatch, StopFlag, add_zenoh_args, check_role, endpoints_from,
                              run_client)
from deploy.argtypes import bounded_float, positive_int, seconds_or_forever

log = logging.getLogger("formation.bridge")

MAX_LINE_BYTES = 1 << 16  # a longer line is no pose: dropped, not buffered without end
START_TIMEOUT_S = 30.0  # wall s to wait for every robot's token before the first frame (as the world)
MAX_SPEED = 10.0  # m/s: a body faster than this between two frames is warned of (published all the same)
# m: a body farther than this from every place the scenario gives a body is warned of (published all
# the same): a tracker in millimetres (Vicon's DataStream gives millimetres) puts a robot 1 m from
# the origin at 1000
FAR_M = 50.0


# theta: any finite angle (it is wrapped to (-pi, pi]); bounded so that NaN and inf are refused at decode
Theta = Annotated[float, msgspec.Meta(ge=-1e6, le=1e6)]
UP_AXES = ("z", "y")  # --up: the tracker's vertical axis


class PoseLine(msgspec.Struct):
    """One line of the bridge's input: theta, or the quaternion (qx, qy, qz, qw); z with --up y.
    z and the quaternion, numbers when given, are checked where they are used (a z in another
    unit under --up z is no reason to drop a pose). Unknown fields are ignored (a tracker's frame
    number, residual, ...)."""

    id: wire.BodyId
    x: wire.Coord
    y: wire.Coord
    theta: Theta | None = None
    z: float | None = None
    qx: float | None = None
    qy: float | None = None
    qz: float | None = None
    qw: float | None = None
    valid: bool = True


def heading_of_quaternion(qx: float, qy: float, qz: float, qw: float, up: str = "z") -> float:
    """The heading on the floor of the body's local +x axis, rotated by the unit quaternion
    (qx, qy, qz, qw) (normalised here): atan2 of its floor components, which are (x, y) for a
    tracker whose vertical is z and (x, -z) for one whose vertical is y (a right-handed frame with
    y up: the floor's y is -z). Raises ValueError for a quaternion of norm 0."""
    n2 = qx * qx + qy * qy + qz * qz + qw * qw
    if not 1e-18 < n2 < 1e300:
        raise ValueError("a quaternion of norm 0" if not n2 > 1e-18 else "a quaternion too large to normalise")
    s = 2.0 / n2  # (R(q) e_x for a quaternion of any norm)
    fx = 1.0 - s * (qy * qy + qz * qz)
    fy = s * (qx * qy + qw * qz)
    fz = s * (qx * qz - qw * qy)
    return math.atan2(fy, fx) if up == "z" else math.atan2(-fz, fx)


class PoseBook:
    """The newest pose of every body of the scenario, from the input lines (thread-safe)."""

    def __init__(self, scenario, max_speed: float = MAX_SPEED, up: str = "z") -> None:
        self.up = up  # the tracker's vertical axis (UP_AXES)
        self.robot_ids = list(range(scenario.n_followers + 1))
        self.obstacle_ids = list(scenario.obstacle_ids)
        self.kind = {i: wire.ROBOT for i in self.robot_ids} | {i: wire.OBSTACLE for i in self.obstacle_ids}
        # the box around the places the scenario gives bodies (start positions, obstacles), the
        # leader's path over the file's duration and its arena, for the FAR_M check (a box: one
        # test a line)
        self.box = _scenario_box(scenario)
        # obstacles stand where the scenario puts them until a line says otherwise
        self.pose: dict[int, tuple[float, float, float, bool, float]] = {
            bid: (float(x), float(y), 0.0, True, math.inf) for bid, (x, y) in
            zip(self.obstacle_ids, scenario.obstacle_positions, strict=True)}
        self.lock = threading.Lock()
        self.decoder = msgspec.json.Decoder(PoseLine)
        self.lines = 0
        self.rejected: Counter[str] = Counter()
        self.reasons: set[str] = set()  # the invalid poses' reasons logged (see _reject)
        # poses taken but implausible (a tracker may be right): counted by kind, said once per body and kind
        self.max_speed = max_speed
        self.implausible: Counter[str] = Counter()
        self.warned: set[tuple[int, str]] = set()
        # per body from the lines, its last valid pose sent: (x, y, monotonic time, stamp) of the
        # frame that first sent it (a pose held over frames moved over all of them)
        self.sent: dict[int, tuple[float, float, float, float]] = {}
        # a robot with no valid fresh pose in the frames since (monotonic time): said once it has
        # lasted LOST_SAY_S, and again when it is back (occlusions and a silent tracker showed
        # nowhere in a headless run); the outages said, counted for the end line
        self.lost_since: dict[int, float] = {}
        self.said_lost: set[int] = set()
        self.outages = 0

    def feed(self, line: bytes, now: float) -> None:
        """One input line, received at monotonic time ``now``."""
        if not line.strip():
            return
        self.lines += 1
        try:
            pose = self.decoder.decode(line)
        except msgspec.ValidationError as exc:  # JSON, but not a pose in range
            self._reject("invalid pose", f"{exc}: {line[:200]!r}", reason=str(exc))
            return
        except msgspec.DecodeError as exc:
            self._reject("not JSON", f"{exc}: {line[:200]!r}")
            return
        if pose.id not in self.kind:
            self._reject("unknown id", f"id {pose.id} is not a body of the scenario (robots {self.robot_ids[0]}.."
                                       f"{self.robot_ids[-1]}, obstacles {self.obstacle_ids})")
            return
        try:
            x, y, theta = self._floor_pose(pose)
        except ValueError as exc:
            self._reject("invalid pose", f"{exc}: {line[:200]!r}", reason=str(exc))
            return
        if pose.theta is not None and abs(pose.theta) > 2 * math.pi:
            self._implausible(pose.id, THETA, f"theta {pose.theta:g}, beyond 2 pi: is the tracker sending degrees? "
                                              "the bridge takes radians")
        if pose.valid and (far := _outside(self.box, x, y)) > FAR_M:
            self._implausible(pose.id, FAR, f"at ({x:g}, {y:g}), {far:.0f} m outside the area of the scenario's "
                                            f"bodies and the leader's path (more than {FAR_M:g} m): is the tracker "
                                            "sending millimetres? the bridge takes metres")
        with self.lock:
            self.pose[pose.id] = (x, y, float(wrap(theta)), pose.valid, now)

    def _floor_pose(self, pose: PoseLine) -> tuple[float, float, float]:
        """(x, y, theta) on the floor of a line: its x and y (or x and -z, --up y) and its theta,
        or the heading of its quaternion; ValueError naming what the line lacks. A line with
        ``"valid": false`` (a body the tracker lost, often sent with a zero quaternion) keeps the
        body's last heading, and position, for what it cannot give."""
        last = self.pose.get(pose.id)
        try:
            if self.up == "y":
                if pose.z is None:
                    raise ValueError("--up y: the floor's y is the line's -z, and the line has no z")
                if not abs(pose.z) <= wire.COORD_LIMIT:
                    raise ValueError(f"--up y: z = {pose.z:g} is beyond +-{wire.COORD_LIMIT:g} m")
                x, y = pose.x, -pose.z
            else:
                x, y = pose.x, pose.y
        except ValueError:
            if pose.valid:
                raise
            x, y = (last[0], last[1]) if last is not None else (pose.x, pose.y)
        if pose.theta is not None:
            return x, y, pose.theta
        q = (pose.qx, pose.qy, pose.qz, pose.qw)
        try:
            if any(c is None for c in q):
                raise ValueError("a pose needs theta, or the quaternion qx, qy, qz, qw")
            return x, y, heading_of_quaternion(*q, up=self.up)  # type: ignore[arg-type]
        except ValueError:
            if pose.valid:
                raise
            return x, y, last[2] if last is not None else 0.0

    def _implausible(self, bid: int, kind: str, detail: str) -> None:
        if (bid, kind) not in self.warned:
            self.warned.add((bid, kind))
            log.warning("bridge: body %d: %s (published as it is; later ones of this body are only counted)", bid,
                        detail)
        self.implausible[kind] += 1

    def too_long(self, start: bytes) -> None:
        """A line longer than the reader takes (no pose is): counted, logged the first time."""
        self.lines += 1
        self._reject("too long", f"a line of more than {MAX_LINE_BYTES} bytes, starting {start!r}")

    REASONS_SAID = 10  # invalid poses: the first line of each of this many reasons is logged

    def _reject(self, kind: str, detail: str, reason: str | None = None) -> None:
        """Count a dropped line; log the first of its kind, and of an invalid pose the first of each
        ``reason`` (the decoder's message, which names the field and not the value: a missing theta
        said, an x out of range after it went unsaid), up to REASONS_SAID of them."""
        said = not self.rejected[kind]
        if reason is not None and reason not in self.reasons and len(self.reasons) < self.REASONS_SAID:
            self.reasons.add(reason)
            said = True
        if said:
            log.warning("bridge: dropped an input line (%s): %s; later ones %s are only counted", kind, detail,
                        "of this kind" if reason is None else "for this reason")
        self.rejected[kind] += 1

    def bodies(self, now: float, max_age: float, stamp: float | None = None) -> list[wire.Body]:
        """Every body of the scenario seen so far, as it stands at ``now``: its newest pose, valid
        if it is fresh (obstacles from the scenario are always fresh). With ``stamp``, these are
        the frame of that stamp, and a body from the lines that moved faster than ``max_speed``
        since its last valid pose sent is warned of (:meth:`_check_speed`)."""
        out = []
        with self.lock:
            for bid, kind in self.kind.items():
                if bid not in self.pose:
                    continue  # never seen
                x, y, theta, valid, at = self.pose[bid]
                fresh = at == math.inf or now - at <= max_age
                out.append(wire.Body(id=bid, kind=kind, x=x, y=y, theta=theta, valid=valid and fresh))
                if stamp is not None and valid and fresh and at != math.inf:
                    self._check_speed(bid, x, y, now, stamp)
            if stamp is not None:
                self._watch_lost(out, now)
        return out

    LOST_SAY_S = 0.5  # s a robot goes without a valid fresh pose before the bridge says so

    def _watch_lost(self, bodies: list[wire.Body], now: float) -> None:
        """Say which robots have had no valid fresh pose in the frames for LOST_SAY_S (their robots
        stop: occluded, out of the tracker's volume, or a tracker gone quiet), in one line for those
        lost together, and when they are back."""
        lost, back = [], []
        for b in bodies:
            if b.kind != wire.ROBOT:
                continue
            if not b.valid:
                since = self.lost_since.setdefault(b.id, now)
                if now - since >= self.LOST_SAY_S and b.id not in self.said_lost:
                    self.said_lost.add(b.id)
                    lost.append(b.id)
            elif self.lost_since.pop(b.id, None) is not None and b.id in self.said_lost:
                self.said_lost.discard(b.id)
                back.append(b.id)
        if lost:
            self.outages += len(lost)
            log.warning("bridge: %s: no valid pose for %g s (a line with valid false, or none fresher than "
                        "--stale-frames): stopped until poses come again", _robots(lost), self.LOST_SAY_S)
        if back:
            log.warning("bridge: %s: valid poses again", _robots(back))

    def _check_speed(self, bid: int, x: float, y: float, now: float, stamp: float) -> None:
        """A body's valid pose, about to be sent in the frame of ``stamp`` (at monotonic ``now``):
        faster than ``max_speed`` since its last valid pose sent, it is warned of (a replayed old
        line, a tracker in millimetres: a follower of a body that jumped 2 m in a frame was
        commanded 7 m/s). The time is the longer of the frames' stamps and the bridge's clock (a
        bridge that fell behind sends frames closer than their stamps); an obstacle that stood
        where the scenario put it is not compared with its first line (it is where the lab put it)."""
        last = self.sent.get(bid)
        if last is not None and (x, y) == last[:2]:
            return  # (the same pose again: its motion is measured from the frame that first sent it)
        self.sent[bid] = (x, y, now, stamp)
        if last is None:
            return
        dist, dt = math.hypot(x - last[0], y - last[1]), max(now - last[2], stamp - last[3])
        if dt > 0 and dist > self.max_speed * dt:
            self._implausible(bid, JUMP, f"moved {dist:.3f} m in {dt:.3f} s between the frames of t = {last[3]:.2f} s "
                                         f"and t = {stamp:.2f} s ({dist / dt:.0f} m/s, more than --max-speed "
                                         f"{self.max_speed:g} m/s): a replayed old line, another body's pose, or a "
                                         "tracker in millimetres? the bridge takes metres")

    def end_line(self, frames: int, input_ended: bool) -> str:
        """The bridge's last line: the lines it read and dropped, the frames it sent, and the poses
        it took that looked implausible."""
        rejected = ", ".join(f"{v} {k}" for k, v in sorted(self.rejected.items()))
        said = {THETA: "with theta beyond 2 pi", JUMP: f"jumps faster than {self.max_speed:g} m/s",
                FAR: f"farther than {FAR_M:g} m from the scenario's area"}
        implausible = ", ".join(f"{self.implausible[k]} {said[k]}" for k in (THETA, JUMP, FAR) if self.implausible[k])
        return (f"bridge: {self.lines} input lines ({rejected or 'none rejected'}), {frames} frames published"
                + (" (end of input)" if input_ended else "")
                + (f"; taken but implausible: {implausible}" if implausible else "")
                + (f"; robots without a valid pose for {self.LOST_SAY_S:g} s or more: {self.outages} time"
                   f"{'s' if self.outages != 1 else ''}" if self.outages else ""))


THETA, JUMP, FAR = "theta", "jump", "far"  # the kinds of implausible poses


def _scenario_box(scenario) -> tuple[float, float, float, float]:
    """(x_lo, x_hi, y_lo, y_hi) around the scenario's start positions, obstacles, the leader's
    path over its duration_s and its arena."""
    import numpy as np

    points = [scenario.initial_poses[:, :2], scenario.obstacle_positions.reshape(-1, 2),
              scenario.leader_path(scenario.spec.duration_s)[1]]
    if scenario.arena is not None:
        x0, x1, y0, y1 = scenario.arena
        points.append(np.array([[x0, y0], [x1, y1]]))
    xy = np.vstack(points)
    return float(xy[:, 0].min()), float(xy[:, 0].max()), float(xy[:, 1].min()), float(xy[:, 1].max())


def _outside(box: tuple[float, float, float, float], x: float, y: float) -> float:
    """How far (x, y) lies outside ``box`` (0 inside)."""
    dx = max(box[0] - x, 0.0, x - box[1])
    dy = max(box[2] - y, 0.0, y - box[3])
    return math.hypot(dx, dy)


def _robots(ids: list[int]) -> str:
    return ("robot " if len(ids) == 1 else "robots ") + ", ".join(map(str, ids))


READ_POLL_S = 0.1  # the reader looks at the stop this often while no input comes


def read_lines(fd: int, book: PoseBook, stop: StopFlag, eof: threading.Event) -> None:
    """Feed the lines of file descriptor ``fd`` to ``book`` until its end (then set ``eof``; a
    stop does not) or the stop. Raw reads with a timeout: a thread blocked in ``sys.stdin`` at
    the interpreter's exit aborts it ("could not acquire lock for <stdin> at interpreter
    shutdown"), and a daemon thread would not be joined. A line longer than MAX_LINE_BYTES is
    dropped whole (counted once, as "too long")."""
    pending = b""
    skipping = False  # inside a line that was too long: its bytes up to the next newline go
    while not stop:
        try:
            ready, _, _ = select.select([fd], [], [], READ_POLL_S)
            chunk = os.read(fd, 1 << 16) if ready else None
        except OSError as exc:  # (a descriptor gone bad: as the end of the input)
            log.error("bridge: cannot read stdin: %s", exc)
            chunk = b""
        if chunk is None:
            continue
        now = time.monotonic()
        if not chunk:
            if pending and not skipping:
                book.feed(pending, now)
            eof.set()
            return
        if skipping:
            end = chunk.find(b"\n")
            if end < 0:
                continue
            chunk, skipping = chunk[end + 1:], False
        *lines, pending = (pending + chunk).split(b"\n")
        for line in lines:  # (a line ended by this read may be too long too: up to two reads' worth got in)
            if len(line) > MAX_LINE_BYTES:
                book.too_long(line[:200])
            else:
                book.feed(line, now)
        if len(pending) > MAX_LINE_BYTES:
            book.too_long(pending[:200])
            pending, skipping = b"", True


def stdin_fd() -> int:
    """The descriptor of stdin; a FormationError when there is none (started with ``<&-``)."""
    from agents.core.errors import FormationError

    try:
        return sys.stdin.fileno()
    except (AttributeError, OSError, ValueError):
        raise FormationError("no stdin to read poses from (it is closed)") from None


def run(session: zenoh.Session, stop: StopFlag, scenario, rate_hz: float, stale_frames: int,
        fd: int | None = None, where: str = "its router", start_timeout_s: float = START_TIMEOUT_S,
        max_speed: float = MAX_SPEED, up: str = "z") -> int:
    """Frames from the input's poses until the stop or the end of the input. The exit code: 1 if
    the input ended before the first frame (nothing published), else 0."""
    fleet = scenario.spec.fleet
    book = PoseBook(scenario, max_speed, up)
    eof = threading.Event()
    reader = threading.Thread(target=read_lines, args=(stdin_fd() if fd is None else fd, book, stop, eof),
                              name="bridge-stdin")
    reader.start()
    presence = Presence(wire.alive_prefix(fleet))
    sub = presence.attach(session)
    # the mocap's token, as the simulated world holds it: `formation run --no-mocap` tells a bridge
    # that ended from a tracker gone quiet by it
    token = session.liveliness().declare_token(wire.alive_key(fleet, "mocap"))
    pub = session.declare_publisher(wire.frame_key(fleet), express=True,
                                    congestion_control=zenoh.CongestionControl.DROP,
                                    priority=zenoh.Priority.REAL_TIME)
    period = 1.0 / rate_hz
    frames = 0
    watch = RouterWatch(session, "bridge", where, log)
    try:
        robots = [str(r) for r in book.robot_ids]
        print(f"bridge: waiting for robots {robots[0]}..{robots[-1]} to be alive", flush=True)
        started = said = time.monotonic()
        while not stop and not eof.is_set():
            now = time.monotonic()
            watch.poll(now)
            missing = [r for r in robots if r not in presence]
            if not missing:
                break
            if now > started + start_timeout_s:
                log.warning("bridge: robots %s not alive after %.0f s: starting anyway", ", ".join(missing),
                            start_timeout_s)
                break
            if start_timeout_s == math.inf and now - said >= 10.0:  # (robots on other machines: as the mocap)
                said = now
                log.warning("bridge: waiting for robots %s to be alive (%.0f s so far)", ", ".join(missing),
                            now - started)
            stop.wait(0.02)
        if not stop and not eof.is_set():
            print(f"bridge: publishing frames at {rate_hz:g} Hz on {wire.frame_key(fleet)}", flush=True)
        t0 = time.monotonic()
        while not stop and not eof.is_set():
            now = time.monotonic()
            bodies = book.bodies(now, stale_frames * period, stamp=frames * period)
            pub.put(wire.encode(wire.MocapFrame(version=wire.PROTOCOL_VERSION, seq=frames, stamp=frames * period,
                                                wall=time.time(), bodies=bodies, dt=period)))
            frames += 1
            watch.poll(now)
            delay = t0 + frames * period - time.monotonic()
            if delay > 0:
                stop.wait(delay)
            elif delay < -10 * period:  # fell far behind: go on from now rather than race
                t0 -= delay
    finally:
        input_ended = eof.is_set()
        stop.set()  # (the reader too)
        reader.join(2 * READ_POLL_S + 1.0)
        pub.undeclare()
        sub.undeclare()
        token.undeclare()
    print(book.end_line(frames, input_ended), file=sys.stderr, flush=True)
    if input_ended and frames == 0:
        waiting = [r for r in robots if r not in presence]
        print("formation bridge: error: the input ended before the first frame"
              + (f", while the bridge waited for robots {', '.join(waiting)} to be alive" if waiting else "")
              + ": nothing published (a tracker's program keeps writing each pose as it comes: a pose goes stale "
              "after --stale-frames periods, so a file of poses, read at once, is no tracker)", file=sys.stderr,
              flush=True)
        return 1
    return 0


def add_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario TOML file (its bodies, fleet and frame rate)")
    p.add_argument("--rate", type=bounded_float(0.1, 1e4), metavar="HZ",
                   help="frames per second, 0.1 to 1e4 (default: the scenario's [mocap] rate_hz)")
    p.add_argument("--stale-frames", type=positive_int, default=3, metavar="N",
                   help="a pose older than N frame periods is sent invalid (default 3)")
    p.add_argument("--start-timeout", type=seconds_or_forever, default=START_TIMEOUT_S, metavar="S",
                   help=f"wait up to S wall seconds for every robot before the first frame, or 'forever' (saying every "
                        f"10 s which it waits for: robots on other machines; default {START_TIMEOUT_S:g})")
    p.add_argument("--max-speed", type=bounded_float(0.01, 1e4), default=MAX_SPEED, metavar="M_S",
                   help=f"warn (once per body) of a body faster than M_S m/s between two frames; it is published all "
                        f"the same (default {MAX_SPEED:g})")
    p.add_argument("--up", choices=UP_AXES, default="z",
                   help="the tracker's vertical axis: z (default; Vicon), or y (OptiTrack Motive's default: the floor's "
                        "(x, y) are the line's (x, -z), and a quaternion's heading is about y)")
    add_zenoh_args(p)


def watch_hangup(fd: int, stop: StopFlag, connected: threading.Event, hung_up: threading.Event) -> None:
    """Until ``connected`` (or the stop): if the other end of pipe ``fd`` goes away (the
    tracker's program ended: POLLHUP on the bridge's input; the base program ended: POLLERR on
    a driver's output), set ``hung_up`` and the stop, so that a bridge or a driver still waiting
    for its router ends as it does once connected, instead of retrying the router for its whole
    patience with nothing left to do. A file or a terminal never hangs up here."""
    poller = select.poll()
    poller.register(fd, 0)  # no events asked: only POLLHUP, POLLERR and POLLNVAL are reported
    while not connected.is_set() and not stop:
        if poller.poll(int(READ_POLL_S * 1000)):
            hung_up.set()
            stop.set()
            return


def run_unless_hung_up(args: argparse.Namespace, fd: int, name: str,
                       run: Callable[[zenoh.Session, StopFlag], None]) -> bool:
    """``run_client(args, run)``, unless the other end of pipe ``fd`` goes away before a router
    answers (:func:`watch_hangup`): True then, and ``run`` was not called."""
    stop = StopFlag()
    connected, hung_up = threading.Event(), threading.Event()
    watcher = threading.Thread(target=watch_hangup, args=(fd, stop, connected, hung_up), name=name)
    watcher.start()

    def go(session: zenoh.Session, stop: StopFlag) -> None:
        connected.set()
        watcher.join()  # (it ends within a poll; a hang-up it saw just now is in the stop)
        if not stop:
            run(session, stop)

    try:
        run_client(args, go, stop)
    finally:
        connected.set()
        watcher.join()
    return hung_up.is_set()


def main(args: argparse.Namespace) -> int:
    from deploy.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    rate = args.rate or scenario.spec.mocap.rate_hz
    check_role(args.credentials, "mocap",
               "the router lets only the mocap's (and the injector's) credentials publish frames", ("injector",))
    fd = stdin_fd()  # (before connecting: a closed stdin is one line)
    code = 0

    def go(session: zenoh.Session, stop: StopFlag) -> None:
        nonlocal code
        code = run(session, stop, scenario, rate, args.stale_frames, fd, where=", ".join(endpoints_from(args)),
                     start_timeout_s=args.start_timeout, max_speed=args.max_speed, up=args.up)

    if run_unless_hung_up(args, fd, "bridge-hangup", go):
        print("formation bridge: error: the input ended before a router answered: nothing published",
              file=sys.stderr, flush=True)
        return 1
    return code
