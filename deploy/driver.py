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
else (another robot's credentials are refused here, in one line: the router would silently give
it no command). It stops on SIGINT/SIGTERM, with a last stop line (``"stop": "driver
stopped"``) if the base was moving, or when stdout is closed (the base's program ended).

Exit codes: 0 when stopped by a signal with the base told (a last stop line written, or none
owed); 1 when the base program ended (its stdout closed, before a router answered or mid-run),
or when the driver ended owing the base a stop line it could not write (the pipe full: the base
program no longer reads); 2 when refused at the start (an argument, the scenario, the
credentials, the router).
"""

from __future__ import annotations

import argparse
import collections
import json
import logging
import fcntl
import os
import select
import stat
import sys
import threading
import time

import zenoh

from agents import wire
from agents.transport import RouterWatch, StopFlag, add_zenoh_args, endpoints_from
from deploy.argtypes import bounded_float, non_negative_int

log = logging.getLogger("formation.driver")

NO_COMMAND_WARN_S = 10.0  # wall s without a first command before the driver says so
LEARNED_TIMEOUT_MAX_S = 1.0  # s: the longest timeout the driver takes from slow frames (a stop line must come)
SAY_EVERY_S = 10.0  # wall s between two warnings of one kind while it goes on (dropped lines, frequent stops)
STOPS_WINDOW_S = 10.0  # wall s over which the share of stop lines is taken
STOPS_FREQUENT = 0.05  # share of stop lines among the lines of the window that is warned of
STOPS_FREQUENT_MIN = 3  # ... and at least this many in the window (one stop per pause is no jerking)


def stop_line(reason: str) -> dict:
    """The line that stops the base, and why."""
    return {"v": 0.0, "w": 0.0, "seq": -1, "stamp": None, "stop": reason}


class CommandLines:
    """Commands in, lines out: the newest command of the robot, and the stop line once commands
    stop coming. ``write`` takes one line (with its newline); it raises BlockingIOError when
    there is no room for it (:class:`LineOut` on a full pipe) and BrokenPipeError when its reader
    is gone."""

    def __init__(self, robot: int, fleet: str, timeout_s: float, write, timeout_frames: float | None = None) -> None:
        self.robot = robot
        self.key = wire.cmd_key(fleet, robot)
        self.timeout_s = timeout_s
        # with timeout_frames, the timeout follows frames that come slower than the rate it was
        # given (a bridge at --rate 30, the driver at the scenario's 100 Hz: a stop line between
        # every two commands)
        self.timeout_frames = timeout_frames
        self.last_frame: tuple[int, float] | None = None  # (seq, stamp) of the last command's frame
        self.last_period: float | None = None  # stamp step of the last two commands of consecutive frames
        self.write = write
        self.inbox = wire.Inbox(wire.Command, log)
        self.lock = threading.Lock()
        self.last_at = None  # monotonic time of the last command written; None: stopped (or none yet)
        self.last_wall: float | None = None  # the sender's wall clock of the last command written
        # after a stop line, (the last command's wall, monotonic time of the stop): for
        # wire.RESTART_AFTER_S a command sent before that one is a late one, not a restart's
        self.stopped_after: tuple[float, float] | None = None
        self.late = 0  # commands dropped as sent before one already written (late after a stop line)
        self.commands = 0
        self.stops = 0
        self.dropped = 0  # command lines the base's pipe had no room for (it reads slowly)
        self.dropped_said: tuple[float, int] | None = None  # (when, self.dropped) at the last warning of them
        self.stop_waits = False  # a stop line is owed and found no room yet (said once per wait)
        self.lost_stop = False  # the driver ended owing the base a stop line it could not write
        # (monotonic time, a stop line?) of the lines of the last STOPS_WINDOW_S, and when their
        # share of stop lines was last warned of (a timeout too short for late commands jerks the base)
        self.recent: collections.deque[tuple[float, bool]] = collections.deque()
        self.stops_said: float | None = None
        self.closed = threading.Event()  # stdout went away
        # finish() began: no command line after it (a zenoh callback already waiting for the lock
        # as the subscriber went wrote a moving command after the last stop line: 2 runs in 12)
        self.finished = False

    def on_sample(self, sample: zenoh.Sample) -> None:
        self.accept(str(sample.key_expr), sample.payload.to_bytes(), time.monotonic())

    def accept(self, key: str, payload: bytes, now: float) -> None:
        msg = self.inbox.accept(key, payload, sender=self.robot)
        if msg is None:
            return
        with self.lock:  # (zenoh's thread and the timeout loop: one line at a time, in order)
            if self.finished:
                return
            if self._late(msg, now):
                return
            self._learn_period(msg.seq, msg.stamp)
            done = self._write({"v": msg.v, "w": msg.w, "seq": msg.seq, "stamp": msg.stamp})
            if done:
                self.last_at, self.last_wall, self.stopped_after = now, msg.wall, None
                self.commands += 1
                self._count_line(now, False)
            elif done is None:
                self.dropped += 1
                self._say_dropped(now)

    def _late(self, msg: wire.Command, now: float) -> bool:
        """Whether ``msg`` came late: sent (its wall clock) no later than the last command written
        before the last stop line, within wire.RESTART_AFTER_S of that stop. The inbox takes any seq
        after a stop (a world or bridge started again numbers frames from 0), and a command delayed
        past the timeout drove the base again after the stop line (seq 7, a stop, then seq 3). A
        restarted sender's commands are sent later; after RESTART_AFTER_S the check is off, as
        every inbox's (a sender's clock stepped back)."""
        if self.stopped_after is None:
            return False
        wall, at = self.stopped_after
        if now - at >= wire.RESTART_AFTER_S:
            self.stopped_after = None
            return False
        if msg.wall > wall:
            return False
        if self.late == 0:
            log.warning("driver %d: dropped a command sent before the last one the base was given (seq %d, "
                        "%.3f s older): it came after the stop line; further ones are only counted", self.robot,
                        msg.seq, wall - msg.wall)
        self.late += 1
        return True

    def _say_dropped(self, now: float) -> None:
        """A warning at the first command line dropped, then one every SAY_EVERY_S while lines are
        dropped (not one a line): a base program that stopped reading leaves the base on the last
        line it read, and no stop line can reach it."""
        if self.dropped_said is None:
            log.warning("driver %d: the base program is not reading its commands as they come: its pipe is full and "
                        "command lines are being dropped (it should read every line as it comes and act on the newest; "
                        "on a loaded machine a base program that does may still be starved of CPU)", self.robot)
        elif now - self.dropped_said[0] >= SAY_EVERY_S:
            log.warning("driver %d: %d more command lines dropped in the last %.0f s (%d in all): the base program "
                        "still does not read them, and no stop line can reach the base", self.robot,
                        self.dropped - self.dropped_said[1], now - self.dropped_said[0], self.dropped)
        else:
            return
        self.dropped_said = (now, self.dropped)

    def _count_line(self, now: float, stop: bool) -> None:
        """Keep the lines of the last STOPS_WINDOW_S; after a stop line, warn (once per
        SAY_EVERY_S) if more than STOPS_FREQUENT of them were stop lines: the base stops and drives
        again, which jerks it, because commands come later than the timeout (a loaded machine)."""
        self.recent.append((now, stop))
        while self.recent and self.recent[0][0] < now - STOPS_WINDOW_S:
            self.recent.popleft()
        if not stop or (self.stops_said is not None and now - self.stops_said < SAY_EVERY_S):
            return
        stops = sum(1 for _, s in self.recent if s)
        if stops >= STOPS_FREQUENT_MIN and stops > STOPS_FREQUENT * len(self.recent):
            self.stops_said = now
            log.warning("driver %d: %d of its last %d lines (%.0f s) were stop lines: commands come more than the "
                        "timeout (%.3f s) apart, and the base stops and drives again (it jerks); raise "
                        "--timeout-frames (a loaded machine's commands come late)", self.robot, stops,
                        len(self.recent), STOPS_WINDOW_S, self.timeout_s)

    def _learn_period(self, seq: int, stamp: float) -> None:
        """Lengthen the timeout to ``timeout_frames`` periods of the frames the commands answer,
        when those come slower than the rate given: learnt from commands answering consecutive
        frames, once two such periods in a row agree (one command's stamp, forged or glitched,
        teaches nothing), and at most LEARNED_TIMEOUT_MAX_S (a stop line must come). Never
        shortened; a reset or a bridge started again, whose seq or stamp goes back, and a paused
        world's frames teach nothing."""
        last, self.last_frame = self.last_frame, (seq, stamp)
        if self.timeout_frames is None or last is None or seq - last[0] != 1:
            return
        period, before = stamp - last[1], self.last_period
        self.last_period = period
        if not (period > 0 and before is not None and abs(period - before) <= 0.05 * before):
            return
        timeout = min(self.timeout_frames * period, LEARNED_TIMEOUT_MAX_S)
        if timeout > 1.05 * self.timeout_s:
            self.timeout_s = timeout
            log.warning("driver %d: frames come every %.3f s, slower than the rate this driver was given: a stop "
                        "line after %.3f s without a command%s (--rate HZ, the bridge's, to say so)", self.robot,
                        period, self.timeout_s, " (at most)" if timeout == LEARNED_TIMEOUT_MAX_S else "")

    def finish(self, patience_s: float = 0.5) -> None:
        """The driver stops: a last stop line if the base was moving (it would keep the last
        command until its own timeout), waiting up to ``patience_s`` for room in its pipe."""
        deadline = time.monotonic() + patience_s
        with self.lock:
            self.finished = True
        while True:
            with self.lock:
                if self.last_at is None:
                    return
                if self.closed.is_set():
                    self.lost_stop = True
                    log.error("driver %d: the base program ended while the base was moving: no stop line can reach "
                              "it (the base program should stop the base as it ends)", self.robot)
                    return
                if self._write(stop_line("driver stopped")):
                    self.last_at = None
                    self.stops += 1
                    return
            if time.monotonic() > deadline:
                self.lost_stop = True
                log.error("driver %d: no room in the base's pipe for the last stop line: the base program is not "
                          "reading, and the base keeps its last command", self.robot)
                return
            time.sleep(0.005)

    def check(self, now: float) -> None:
        """The stop line, once, when the last command is older than the timeout. (The test and
        the line under one lock: a command that comes in between is not followed by a stop.)"""
        with self.lock:
            if self.last_at is None or now - self.last_at <= self.timeout_s:
                return
            done = self._write(stop_line(f"no command for {self.timeout_s:.3f} s"))
            if not done:  # (a full pipe: tried again at the next check, the base still moving)
                if done is None and not self.stop_waits:
                    self.stop_waits = True
                    log.warning("driver %d: no room in the base's pipe for a stop line: the base program is not "
                                "reading (tried again until it fits)", self.robot)
                return
            self.stop_waits = False
            self.last_at = None
            self.stops += 1
            self._count_line(now, True)
            if self.last_wall is not None:
                self.stopped_after = (self.last_wall, now)
        # after a gap any seq is taken again: a world or bridge started anew counts frames from 0
        self.inbox.forget(self.key)

    def end_line(self) -> str:
        """The driver's last line (on stderr, whatever the log level, as the bridge's): the lines it
        wrote and the commands it did not pass on."""
        rejected = self.inbox.rejected
        return (f"driver {self.robot}: {self.commands} command lines, {self.stops} stop lines; dropped: "
                f"{self.inbox.total_rejected} rejected"
                + (f" ({', '.join(f'{v} {k}' for k, v in sorted(rejected.items()))})" if rejected else "")
                + f", {self.late} late after a stop line, {self.dropped} with no room in the base's pipe")

    def _write(self, obj: dict) -> bool | None:
        """One line out (the lock held): True; None when the pipe is full (the line is not
        written); False once the reader is gone."""
        if self.closed.is_set():
            return False
        try:
            self.write(json.dumps(obj) + "\n")
        except BlockingIOError:
            return None
        except (BrokenPipeError, ValueError, OSError):  # (ValueError: a closed file)
            self.closed.set()
            return False
        return True


PIPE_BYTES = 4096  # the base's pipe (one page, the least): 60-80 lines, under 1 s at 100 Hz, not read yet


class LineOut:
    """Lines to a file descriptor, never blocking the driver: on a pipe (to the base's program)
    the pipe is shrunk to PIPE_BYTES and written without blocking, so a base that reads slowly
    gets at most that much backlog of old commands and a full pipe drops a line (BlockingIOError)
    instead of stalling the driver, its stop lines and its SIGTERM. A line (< PIPE_BUF bytes) is
    written whole or not at all. A terminal or a file is written as usual."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.flags = None
        if stat.S_ISFIFO(os.fstat(fd).st_mode):
            try:
                fcntl.fcntl(fd, getattr(fcntl, "F_SETPIPE_SZ", 1031), PIPE_BYTES)
            except OSError:  # (another process's pipe, or a kernel that refuses: its own size)
                pass
            self.flags = fcntl.fcntl(fd, fcntl.F_GETFL)
            fcntl.fcntl(fd, fcntl.F_SETFL, self.flags | os.O_NONBLOCK)

    def __call__(self, line: str) -> None:
        data = line.encode()
        if self.flags is not None:
            os.write(self.fd, data)  # (whole or BlockingIOError: a pipe write up to PIPE_BUF is atomic)
            return
        while data:
            data = data[os.write(self.fd, data):]

    def close(self) -> None:
        if self.flags is not None:
            try:
                fcntl.fcntl(self.fd, fcntl.F_SETFL, self.flags)
            except OSError:
                pass


def reader_gone(fd: int) -> bool:
    """Whether the reader of pipe ``fd`` has closed it (POLLERR on the write end), without writing:
    a driver whose base stands still writes nothing, and would not learn it otherwise."""
    try:
        poller = select.poll()
        poller.register(fd, select.POLLERR | select.POLLHUP)
        return bool(poller.poll(0))
    except (OSError, ValueError):
        return False


def run(session: zenoh.Session, stop: StopFlag, robot: int, fleet: str, timeout_s: float, write,
        out_fd: int | None = None, where: str = "its router", timeout_frames: float | None = None) -> int:
    """Robot ``robot``'s commands to ``write`` until the stop or the end of its reader; the exit
    code: 1 if the base program ended or the driver ended owing the base a stop line, else 0."""
    lines = CommandLines(robot, fleet, timeout_s, write, timeout_frames)
    watch = RouterWatch(session, f"driver {robot}", where, log)
    sub = session.declare_subscriber(lines.key, lines.on_sample)
    token = session.liveliness().declare_token(wire.alive_key(fleet, f"driver-{robot}"))
    log.info("driver %d: reading %s", robot, lines.key)
    started = time.monotonic()
    warned = False
    try:
        while not stop and not lines.closed.is_set():
            stop.wait(min(0.01, timeout_s / 4))
            now = time.monotonic()
            lines.check(now)
            watch.poll(now)
            if out_fd is not None and reader_gone(out_fd):
                lines.closed.set()
            if not warned and lines.commands == 0 and now - started > NO_COMMAND_WARN_S:
                warned = True
                log.warning("driver %d: no command in %.0f s: is the fleet running (its world, or bridge, waits "
                            "for every robot before its first frame: its log says which it waits for), and are "
                            "these the run's credentials of driver-%d?", robot, NO_COMMAND_WARN_S, robot)
    finally:
        sub.undeclare()
        lines.finish()
        token.undeclare()
    if lines.closed.is_set():
        log.error("driver %d: stdout closed (the base program ended): stopping, exit 1", robot)
    if lines.dropped:
        log.warning("driver %d: %d command lines dropped: the base's program read them too slowly (it should "
                    "read every line as it comes and act on the newest)", robot, lines.dropped)
    print(lines.end_line(), file=sys.stderr, flush=True)
    return 1 if lines.closed.is_set() or lines.lost_stop else 0


def add_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario TOML file (its fleet, robots and frame rate)")
    p.add_argument("--id", type=non_negative_int, required=True, help="the robot (0 = the leader)")
    p.add_argument("--rate", type=bounded_float(0.1, 1e4), metavar="HZ",
                   help="the frames' rate, for the timeout (default: the scenario's [mocap] rate_hz)")
    p.add_argument("--timeout-frames", type=bounded_float(1.0, 1e3), default=float(wire.CMD_TIMEOUT_FRAMES), metavar="N",
                   help="stop line after N frame periods without a command (default 3)")
    add_zenoh_args(p)


def main(args: argparse.Namespace) -> int:
    from agents.core.errors import FormationError
    from deploy.scenario import load_scenario

    from agents.transport import check_role
    from deploy.bridge import run_unless_hung_up
    from deploy.security import driver_role

    scenario = load_scenario(args.scenario)
    if args.id > scenario.n_followers:
        raise FormationError(f"--id {args.id}: {args.scenario} has robots 0..{scenario.n_followers}")
    check_role(args.credentials, driver_role(args.id), "the router lets a driver read its own robot's commands only")
    if (line := scenario.unsaturated_warning()) is not None:
        log.warning("driver %d: %s", args.id, line)
    timeout_s = args.timeout_frames / (args.rate or scenario.spec.mocap.rate_hz)
    try:
        out_fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # (None: started with >&-)
        raise FormationError("no stdout to write the commands to (it is closed)") from None
    out = LineOut(out_fd)
    code = 0

    def go(session: zenoh.Session, stop: StopFlag) -> None:
        nonlocal code
        code = run(session, stop, args.id, scenario.spec.fleet, timeout_s, out, out_fd=out_fd,
                   where=", ".join(endpoints_from(args)), timeout_frames=None if args.rate else args.timeout_frames)

    # (a base program that ends while the driver still waits for its router ends the driver too,
    # as it does once connected: it used to retry the router for its whole patience, 30 s)
    try:
        hung_up = run_unless_hung_up(args, out_fd, "driver-hangup", go)
    finally:
        out.close()
    if hung_up:
        print("formation driver: error: the program reading its commands ended before a router answered",
              file=sys.stderr, flush=True)
        return 1
    return code
