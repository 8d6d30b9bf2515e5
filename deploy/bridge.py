"""`formation bridge SCENARIO`: a motion-capture bridge that reads poses as JSON lines on stdin
and publishes them as mocap frames, for `formation run --no-mocap` on real robots.

A lab's tracker SDK (NatNet, Vicon DataStream, a ROS topic, ...) is read by a small script of the
lab's own, in any language, that writes one line per pose update::

    {"id": 1, "x": 0.52, "y": -1.10, "theta": 1.57}
    {"id": 2, "x": 1.02, "y": -0.40, "theta": 0.10, "valid": false}

(world frame, metres and radians, as in the README; ``valid`` defaults to true; other fields are
ignored, so a line may carry z or a quaternion too.) The bridge publishes a frame every period of
the scenario's rate (or ``--rate``), on its own clock: ``seq`` counts frames, ``stamp`` is
``seq / rate`` from 0 when every robot of the scenario is alive (as the simulated world starts),
and each body has its newest pose. A body whose newest pose is older than ``--stale-frames``
periods, or that was never seen, is sent ``valid = false`` (its follower's watchdog then stops
it). The scenario's obstacles are sent from the scenario unless the lines give them.

A line that is not such a JSON object, a pose out of range or an id that is not a body of the
scenario is counted, logged (the first of each kind) and dropped; the bridge goes on. It stops on
SIGINT/SIGTERM, or at the end of stdin.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import threading
import time
from collections import Counter
from typing import Annotated

import msgspec
import zenoh

from agents import wire
from agents.core.angles import wrap
from agents.transport import Presence, StopFlag, add_zenoh_args, run_client
from deploy.argtypes import bounded_float, non_negative_int

log = logging.getLogger("formation.bridge")

START_TIMEOUT_S = 30.0  # wall s to wait for every robot's token before the first frame (as the world)


# theta: any finite angle (it is wrapped to (-pi, pi]); bounded so that NaN and inf are refused at decode
Theta = Annotated[float, msgspec.Meta(ge=-1e6, le=1e6)]


class PoseLine(msgspec.Struct):
    """One line of the bridge's input. Unknown fields are ignored (a tracker's z, quaternion, ...)."""

    id: wire.BodyId
    x: wire.Coord
    y: wire.Coord
    theta: Theta
    valid: bool = True


class PoseBook:
    """The newest pose of every body of the scenario, from the input lines (thread-safe)."""

    def __init__(self, scenario) -> None:
        self.robot_ids = list(range(scenario.n_followers + 1))
        self.obstacle_ids = list(scenario.obstacle_ids)
        self.kind = {i: wire.ROBOT for i in self.robot_ids} | {i: wire.OBSTACLE for i in self.obstacle_ids}
        # obstacles stand where the scenario puts them until a line says otherwise
        self.pose: dict[int, tuple[float, float, float, bool, float]] = {
            bid: (float(x), float(y), 0.0, True, math.inf) for bid, (x, y) in
            zip(self.obstacle_ids, scenario.obstacle_positions, strict=True)}
        self.lock = threading.Lock()
        self.decoder = msgspec.json.Decoder(PoseLine)
        self.lines = 0
        self.rejected: Counter[str] = Counter()

    def feed(self, line: bytes, now: float) -> None:
        """One input line, received at monotonic time ``now``."""
        if not line.strip():
            return
        self.lines += 1
        try:
            pose = self.decoder.decode(line)
        except msgspec.DecodeError as exc:  # (ValidationError is one)
            self._reject("bad line", f"{exc}: {line[:200]!r}")
            return
        if pose.id not in self.kind:
            self._reject("unknown id", f"id {pose.id} is not a body of the scenario (robots {self.robot_ids[0]}.."
                                       f"{self.robot_ids[-1]}, obstacles {self.obstacle_ids})")
            return
        with self.lock:
            self.pose[pose.id] = (pose.x, pose.y, float(wrap(pose.theta)), pose.valid, now)

    def _reject(self, kind: str, detail: str) -> None:
        if not self.rejected[kind]:
            log.warning("bridge: dropped an input line (%s): %s; later ones are only counted", kind, detail)
        self.rejected[kind] += 1

    def bodies(self, now: float, max_age: float) -> list[wire.Body]:
        """Every body of the scenario as it stands at ``now``: its newest pose, valid if it is
        fresh (obstacles from the scenario are always fresh)."""
        out = []
        with self.lock:
            for bid, kind in self.kind.items():
                x, y, theta, valid, at = self.pose.get(bid, (0.0, 0.0, 0.0, False, -math.inf))
                fresh = at == math.inf or now - at <= max_age
                out.append(wire.Body(id=bid, kind=kind, x=x, y=y, theta=theta, valid=valid and fresh))
        return out


def read_lines(stream, book: PoseBook, stop: StopFlag, eof: threading.Event) -> None:
    """Feed ``stream``'s lines to ``book`` until its end (then set ``eof``) or the stop."""
    try:
        for line in stream:
            if stop:
                return
            book.feed(line, time.monotonic())
    finally:
        eof.set()


def run(session: zenoh.Session, stop: StopFlag, scenario, rate_hz: float, stale_frames: int,
        stream=None) -> dict:
    fleet = scenario.spec.fleet
    book = PoseBook(scenario)
    eof = threading.Event()
    reader = threading.Thread(target=read_lines, args=(stream or sys.stdin.buffer, book, stop, eof),
                              name="bridge-stdin", daemon=True)  # (a blocked read must not hold the exit)
    reader.start()
    presence = Presence(wire.alive_prefix(fleet))
    sub = presence.attach(session)
    pub = session.declare_publisher(wire.frame_key(fleet), express=True,
                                    congestion_control=zenoh.CongestionControl.DROP,
                                    priority=zenoh.Priority.REAL_TIME)
    period = 1.0 / rate_hz
    frames = 0
    try:
        robots = [str(r) for r in book.robot_ids]
        deadline = time.monotonic() + START_TIMEOUT_S
        while not stop and not eof.is_set():
            missing = [r for r in robots if r not in presence]
            if not missing:
                break
            if time.monotonic() > deadline:
                log.warning("bridge: robots %s not alive after %.0f s: starting anyway", ", ".join(missing),
                            START_TIMEOUT_S)
                break
            stop.wait(0.02)
        print(f"bridge: publishing frames at {rate_hz:g} Hz on {wire.frame_key(fleet)}", flush=True)
        t0 = time.monotonic()
        while not stop and not eof.is_set():
            now = time.monotonic()
            bodies = book.bodies(now, stale_frames * period)
            pub.put(wire.encode(wire.MocapFrame(version=wire.PROTOCOL_VERSION, seq=frames, stamp=frames * period,
                                                wall=time.time(), bodies=bodies, dt=period)))
            frames += 1
            delay = t0 + frames * period - time.monotonic()
            if delay > 0:
                stop.wait(delay)
            elif delay < -10 * period:  # fell far behind: go on from now rather than race
                t0 -= delay
    finally:
        pub.undeclare()
        sub.undeclare()
    stats = {"lines": book.lines, "rejected": dict(book.rejected), "frames": frames}
    log.warning("bridge: %d input lines (%s rejected), %d frames published%s", book.lines,
                sum(book.rejected.values()), frames, " (end of input)" if eof.is_set() else "")
    return stats


def add_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario TOML file (its bodies, fleet and frame rate)")
    p.add_argument("--rate", type=bounded_float(0.1, 1e4), metavar="HZ",
                   help="frames per second, 0.1 to 1e4 (default: the scenario's [mocap] rate_hz)")
    p.add_argument("--stale-frames", type=non_negative_int, default=3, metavar="N",
                   help="a pose older than N frame periods is sent invalid (default 3)")
    add_zenoh_args(p)


def main(args: argparse.Namespace) -> int:
    from deploy.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    rate = args.rate or scenario.spec.mocap.rate_hz
    run_client(args, lambda session, stop: run(session, stop, scenario, rate, args.stale_frames))
    return 0
