"""`formation driver SCENARIO --id I`: robot I's commands as JSON lines on stdout, for a base
driver of the lab's own (`formation run --no-mocap` on real robots).

Each command the robot's process sends becomes one line, flushed at once::

    {"v": 0.12, "w": -0.30, "seq": 812, "stamp": 8.12}

(m/s and rad/s, already within the scenario's v_max / w_max; ``seq`` and ``stamp`` of the frame
it answers). When no command has come for ``--timeout-frames`` frame periods (default 3, of the
scenario's rate or ``--rate``), one stop line follows, and the base must stop::

    {"v": 0.0, "w": 0.0, "seq": -1, "stamp": null, "stop": "no command for 0.030 s"}

A robot process that is killed, a paused world, a router down: all end in that line. The next
command starts the lines again. The driver holds the token ``alive/driver-<I>`` and, with
authentication, logs in as ``driver-<I>``, which may read robot I's command key and nothing
else. It stops on SIGINT/SIGTERM, or when stdout is closed (the base's program ended).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import threading
import time

import zenoh

from agents import wire
from agents.transport import StopFlag, add_zenoh_args, run_client
from deploy.argtypes import bounded_float, non_negative_int

log = logging.getLogger("formation.driver")


class CommandLines:
    """Commands in, lines out: the newest command of the robot, and the stop line once commands
    stop coming. ``write`` takes one line (with its newline); it raises OSError (BrokenPipeError)
    when its reader is gone."""

    def __init__(self, robot: int, fleet: str, timeout_s: float, write) -> None:
        self.robot = robot
        self.key = wire.cmd_key(fleet, robot)
        self.timeout_s = timeout_s
        self.write = write
        self.inbox = wire.Inbox(wire.Command, log)
        self.lock = threading.Lock()
        self.last_at = None  # monotonic time of the last command written; None: stopped (or none yet)
        self.commands = 0
        self.stops = 0
        self.closed = threading.Event()  # stdout went away

    def on_sample(self, sample: zenoh.Sample) -> None:
        self.accept(str(sample.key_expr), sample.payload.to_bytes(), time.monotonic())

    def accept(self, key: str, payload: bytes, now: float) -> None:
        msg = self.inbox.accept(key, payload, sender=self.robot)
        if msg is None:
            return
        self._emit({"v": msg.v, "w": msg.w, "seq": msg.seq, "stamp": msg.stamp}, now)
        self.commands += 1

    def check(self, now: float) -> None:
        """The stop line, once, when the last command is older than the timeout."""
        with self.lock:
            due = self.last_at is not None and now - self.last_at > self.timeout_s
        if due:
            self._emit({"v": 0.0, "w": 0.0, "seq": -1, "stamp": None,
                        "stop": f"no command for {self.timeout_s:.3f} s"}, None)
            self.stops += 1
            # after a gap any seq is taken again: a world or bridge started anew counts frames from 0
            self.inbox.forget(self.key)

    def _emit(self, obj: dict, last_at: float | None) -> None:
        with self.lock:  # (zenoh's thread and the timeout loop: one line at a time, in order)
            if self.closed.is_set():
                return
            try:
                self.write(json.dumps(obj) + "\n")
            except (BrokenPipeError, ValueError, OSError):  # (ValueError: a closed file)
                self.closed.set()
                return
            self.last_at = last_at


def _stdout_write(line: str) -> None:
    sys.stdout.write(line)
    sys.stdout.flush()


def run(session: zenoh.Session, stop: StopFlag, robot: int, fleet: str, timeout_s: float, write=_stdout_write) -> dict:
    lines = CommandLines(robot, fleet, timeout_s, write)
    sub = session.declare_subscriber(lines.key, lines.on_sample)
    token = session.liveliness().declare_token(wire.alive_key(fleet, f"driver-{robot}"))
    log.info("driver %d: reading %s", robot, lines.key)
    try:
        while not stop and not lines.closed.is_set():
            stop.wait(min(0.01, timeout_s / 4))
            lines.check(time.monotonic())
    finally:
        token.undeclare()
        sub.undeclare()
    if lines.closed.is_set():
        log.warning("driver %d: stdout closed: stopping", robot)
    log.info("driver %d: %d commands, %d stop lines, %d rejected", robot, lines.commands, lines.stops,
             lines.inbox.total_rejected)
    return {"commands": lines.commands, "stops": lines.stops, "rejected": lines.inbox.total_rejected}


def add_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario TOML file (its fleet, robots and frame rate)")
    p.add_argument("--id", type=non_negative_int, required=True, help="the robot (0 = the leader)")
    p.add_argument("--rate", type=bounded_float(0.1, 1e4), metavar="HZ",
                   help="the frames' rate, for the timeout (default: the scenario's [mocap] rate_hz)")
    p.add_argument("--timeout-frames", type=bounded_float(1.0, 1e3), default=3.0, metavar="N",
                   help="stop line after N frame periods without a command (default 3)")
    add_zenoh_args(p)


def main(args: argparse.Namespace) -> int:
    from agents.core.errors import FormationError
    from deploy.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    if args.id > scenario.n_followers:
        raise FormationError(f"--id {args.id}: {args.scenario} has robots 0..{scenario.n_followers}")
    timeout_s = args.timeout_frames / (args.rate or scenario.spec.mocap.rate_hz)
    run_client(args, lambda session, stop: run(session, stop, args.id, scenario.spec.fleet, timeout_s))
    return 0
