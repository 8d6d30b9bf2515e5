"""`formation mocap`: the simulated world and motion-capture system as a process.

Each tick k it publishes mocap frame k (every body, seq k, stamp t_k in simulated seconds), then
applies each robot's command over [t_k, t_k+1) and steps the world (exact arcs of eq. (2)).

* Real time (default): ticks every dt / speed wall seconds; a robot's command is the latest it
  sent, if that answers a frame no older than ``cmd_timeout_frames`` ticks; otherwise the robot
  stops (no stale command ever drives a robot).
* ``--lockstep``: after publishing frame k it waits (bounded) for command(k) of every live robot,
  and applies exactly those: a run is deterministic. It goes as fast as the robots answer, or
  with ``--speed K`` no faster than K times real time (to watch it), on the same schedule.

Before the first frame it waits (bounded) for every robot of the scenario to be alive, so all
start from tick 0. Latency from a frame's publication to each command's arrival and the ticks
whose command came too late are counted, and written with ``--stats FILE``.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from agents import wire
from agents.transport import Presence, StopFlag, add_zenoh_args, check_role, run_client
from deploy.argtypes import bounded_float, non_negative_int, positive_float, seconds_or_forever
from deploy.faults import FAULT_TIME_EPS_S, timed_duration
from mocap_sim import metrics
from mocap_sim.world import MocapModel, World

log = logging.getLogger("formation.mocap")

FRAME_WALL_KEPT = 200  # ticks whose publication time is kept, to time late commands too
# Latency samples kept for the statistics, shared by the fleet's robots (the newest of each): 200,000
# a robot (~33 min at 100 Hz) for a fleet of 7 (6 followers), 2,794 (28 s) for 500 followers. As
# 8-byte floats, 11 MiB at most; it was 200,000 a robot in a deque of Python floats (32 bytes a
# sample): 43 MiB for 7 robots, 3.1 GiB for a fleet of 500, reached after half an hour.
LATENCY_KEPT = 1_400_000
LATENCY_KEPT_MIN = 1_000  # per robot, whatever the fleet size (1000 robots: 8 MiB)


class LatencyWindow:
    """The newest ``size`` latency samples (ms) of one robot, as float64 in a ring (its order is
    lost: percentiles do not need it). Memory is taken as samples come (np.empty)."""

    def __init__(self, size: int) -> None:
        self.size = size
        self._ring = np.empty(size, dtype=np.float64)
        self._n = 0

    def append(self, x: float) -> None:
        self._ring[self._n % self.size] = x
        self._n += 1

    def values(self) -> np.ndarray:
        """The samples kept, (min(n, size),), oldest first only until the ring wraps."""
        return self._ring[:min(self._n, self.size)]


class WorldOutOfRange(RuntimeError):
    """A body of the frame about to go out is beyond the positions a frame carries."""


def out_of_range_problem(body_ids: list[int], poses: np.ndarray) -> str | None:
    """Why a frame of these (B, 3) poses could not be read by anyone (a body beyond
    +-wire.COORD_LIMIT, or not a number: every receiver drops the whole frame), or None."""
    bad = ~(np.abs(poses[:, :2]) <= wire.COORD_LIMIT).all(axis=1) | ~np.isfinite(poses[:, 2])
    if not bad.any():
        return None
    k = int(np.argmax(bad))
    x, y, theta = poses[k]
    others = int(bad.sum()) - 1
    more = "" if not others else f" (and {others} other {'body' if others == 1 else 'bodies'})"
    where = (f"is at ({x:.6g}, {y:.6g}), not within the +-{wire.COORD_LIMIT:g} m a frame carries"
             if not (np.abs(poses[k, :2]) <= wire.COORD_LIMIT).all() else f"has a heading of {theta:.6g}")
    return f"body {body_ids[k]} {where}{more}: ending the run (every receiver would drop every frame)"


class MocapNode:
    def __init__(self, scenario, *, rate_hz: float | None = None, speed: float | None = None, lockstep: bool = False,
                 duration: float | None = None, cmd_timeout_frames: int = wire.CMD_TIMEOUT_FRAMES,
                 lockstep_timeout_s: float = 2.0, start_timeout_s: float = 30.0, seed: int | None = None,
                 wait_for: list[str] | None = None, hold_for_faults: bool = False) -> None:
        self.sc = scenario
        self.fleet = scenario.spec.fleet
        self.rate_hz = rate_hz or scenario.spec.mocap.rate_hz
        self.dt = 1.0 / self.rate_hz
        # real time: K times it (1 by default); lockstep: no faster than K times it when K is given,
        # else as fast as every robot answers
        self.speed = 1.0 if speed is None else speed
        self.paced = not lockstep or speed is not None
        self.lockstep = lockstep
        self.duration = duration
        self.cmd_timeout_frames = cmd_timeout_frames
        self.lockstep_timeout = lockstep_timeout_s
        self.start_timeout = start_timeout_s
        m = scenario.spec.mocap
        self.model = MocapModel(m.noise_xy_m, m.noise_theta_rad, m.latency_frames, m.dropout)
        self.seed = m.seed if seed is None else seed
        self.robot_ids = list(range(scenario.n_followers + 1))
        self.wait_for = [str(r) for r in self.robot_ids] + list(wait_for or [])
        self.body_ids = scenario.body_ids
        self.kinds = [wire.ROBOT] * len(self.robot_ids) + [wire.OBSTACLE] * len(scenario.obstacle_ids)
        self.lock = threading.Condition()
        self.cmd: dict[int, wire.Command] = {}
        self.cmd_for_tick: dict[int, wire.Command] = {}
        self.cmd_arrival: dict[int, float] = {}
        self.inbox = wire.Inbox(wire.Command, log)
        self.ctl_inbox = wire.Inbox(wire.MocapControl, log, check_seq=False)
        self.presence = Presence(wire.alive_prefix(self.fleet), self._on_presence)
        self.paused = False
        self.failure: str | None = None  # why the run ended early (a body beyond the wire's positions)
        self.dropout_until: dict[int, float] = {}
        self.applied_seq: dict[int, int] = {r: -1 for r in self.robot_ids}
        self.tick = 0
        self.run_first_tick = 0  # the first frame of the run going on (tick numbers run on across a reset)
        self.t = 0.0
        self.frame_wall: dict[int, float] = {}
        kept = max(LATENCY_KEPT_MIN, LATENCY_KEPT // len(self.robot_ids))
        self.latency_ms: dict[int, LatencyWindow] = {r: LatencyWindow(kept) for r in self.robot_ids}
        self.missed: dict[int, int] = {r: 0 for r in self.robot_ids}
        self.absent: dict[int, int] = {r: 0 for r in self.robot_ids}  # ticks with its token gone, unanswered
        self.answered: dict[int, int] = {r: 0 for r in self.robot_ids}
        # the tick whose commands still count as answered (-1: none): from its frame's publication
        # until the world takes its commands, when each robot's tick is answered, missed or absent
        self.answering = -1
        # steps a live robot stood still for want of a command answering one of the last
        # cmd_timeout_frames frames (late beyond them, or none): "missed" counts late commands too,
        # and a run whose leader stood still in 97 % of its steps read only "late"
        self.stopped: dict[int, int] = {r: 0 for r in self.robot_ids}
        self.paused_frames = 0  # frames published paused (counted in `tick`, answered by none)
        # Holds (lockstep with the launcher, `--hold-for-faults`): the world pauses at the first frame
        # at or after each fault of the plan, and again at the first at or after its end (at +
        # duration), until the launcher, which sees the held frame, has injected or undone the
        # fault and releases it: every run meets the plan at the same ticks, those of `formation
        # sim` (mocap_sim.simfaults). Sim times of the holds to come, in order.
        self.hold_for_faults = hold_for_faults and lockstep  # (faults requested at run time for a time: _plan_hold)
        self.hold_at: list[float] = sorted({f.at for f in scenario.spec.faults}) if self.hold_for_faults else []
        self._durations = {}  # fault start time -> the durations of the faults starting then
        self._holds_asked: set[tuple[int, float, float]] = set()  # (fault, at, duration) of WorldControl hold_at taken
        for f in scenario.spec.faults:  # (a garbage of duration 0 lasts GARBAGE_BURST_S: its end is held for too)
            self._durations.setdefault(f.at, []).append(timed_duration(f.kind, f.duration))
        self.hold = -1  # number of the hold going on, -1: none
        # the times of the run-time holds taken (hold_at) and not yet released, which every frame
        # lists (MocapFrame.holds: the launcher's confirmation); a new list at each change, read
        # without the lock
        self.requested_holds: list[float] = []
        self._holding_at: list[float] = []  # the times the hold going on is for
        self.late_holds: list[float] = []  # the latest run-time holds asked for too late (MocapFrame.holds_late)
        self.holds = 0  # holds so far
        # the stamp of the last frame that went out unpaused (its tick the robots step): a world
        # the user paused at t has sent none of t yet, so a hold at t is still in time (_plan_hold)
        self.last_unpaused_t = -math.inf
        # the run's closest approach and the frames closer than r, on the true poses of every
        # frame that went out unpaused (what `formation run` ends with: mocap-stats.json)
        self.min_distance = math.inf
        self._last_true: np.ndarray | None = None  # the true poses of the last frame out, for the run's final E
        self.collision_frames = 0
        self._pair_a, self._pair_b = metrics.pair_indices(len(self.robot_ids), len(scenario.obstacle_ids))
        self.reset()

    def reset(self) -> None:
        self.world = World(self.sc.initial_poses[None], self.sc.obstacle_positions, self.model, [self.seed])
        self.t = 0.0
        with self.lock:
            self.run_first_tick = self.tick  # the next frame is the new run's first
            # the run-time holds heard of too late were the old run's times: asked again, they are
            # for the new run (those taken and not met yet stand)
            self.late_holds = []
            self._holds_asked = {(n, a, d) for n, a, d in self._holds_asked if a in self.requested_holds}
            self.last_unpaused_t = -math.inf
            self.cmd.clear()
            self.cmd_for_tick.clear()
            self.dropout_until.clear()  # blackouts were in the old run's time

    # -- callbacks --------------------------------------------------------------------------
    def _on_presence(self, name: str, up: bool) -> None:
        with self.lock:
            robot = wire.robot_of_alive(name)
            if robot is not None:
                self.inbox.forget(wire.cmd_key(self.fleet, robot))
            self.lock.notify_all()

    def on_cmd(self, sample: zenoh.Sample) -> None:
        now = time.time()
        key = str(sample.key_expr)
        robot = wire.robot_of_key(key)
        if robot is None or robot not in self.latency_ms:  # (the subscription is robot/*/cmd: any key there)
            self.inbox.reject(key, "unknown-robot", f"no robot of this world's {self.robot_ids} has this key")
            return
        # a command answers a frame already published: a later seq is forged or broken
        msg = self.inbox.accept(key, sample.payload.to_bytes(), sender=robot, seq_limit=self.tick)
        if msg is None:
            return
        with self.lock:
            if msg.seq < self.run_first_tick:  # answers a frame of the world before a reset (late, or queued)
                return
            self.cmd[robot] = msg
            # latency of every command answering a frame of this run, late ones included (a late
            # one is also a missed tick: it did not reach the world before the next frame)
            of_this_run = self.frame_wall.get(msg.seq) == msg.frame_wall
            if of_this_run:
                self.latency_ms[robot].append((now - msg.frame_wall) * 1e3)
            if msg.seq == self.tick:
                self.cmd_for_tick[robot] = msg
                if of_this_run and msg.seq == self.answering:  # (not once the tick is counted missed)
                    self.answered[robot] += 1
            self.lock.notify_all()

    def on_ctl(self, sample: zenoh.Sample) -> None:
        msg = self.ctl_inbox.accept(str(sample.key_expr), sample.payload.to_bytes())
        if msg is None:
            return
        with self.lock:
            if isinstance(msg, wire.WorldControl):
                if msg.action == "pause":
                    self.paused = True
                elif msg.action == "resume":
                    self.paused = False
                elif msg.action == "release":
                    if msg.hold == self.hold >= 0:  # a release of an earlier hold does nothing
                        self.hold = -1
                        held = self._holding_at
                        self.requested_holds = [a for a in self.requested_holds if a not in held]
                elif msg.action == "hold_at":
                    # (logged there, once: the launcher asks again until the frames answer)
                    self._plan_hold(msg.at, msg.duration, msg.fault)
                else:
                    self._reset_requested = True
                if msg.action != "hold_at":
                    log.info("world %s", msg.action)
            elif isinstance(msg, wire.BodyDropout):
                if msg.body not in self.body_ids:
                    log.warning("mocap: no body %d to blind (bodies %s)", msg.body, self.body_ids)
                    return
                self.dropout_until[msg.body] = self.t + msg.duration
                log.info("mocap blind for body %d until t = %.2f", msg.body, self.t + msg.duration)
            self.lock.notify_all()

    # -- ticks ------------------------------------------------------------------------------
    def _frame_paused(self) -> bool:
        """Whether the next frame goes out paused (the user's pause, or a hold), noting the time
        of one that does not (last_unpaused_t)."""
        paused = self.paused or self.hold >= 0
        if not paused:
            self.last_unpaused_t = self.t
        return paused

    def make_frame(self, wall: float, *, paused: bool | None = None) -> wire.MocapFrame:
        """The frame of the world now; ``paused`` as :meth:`_frame_paused` said under the lock
        (None: ask it now)."""
        poses, valid = self.world.frame()
        if (problem := out_of_range_problem(self.body_ids, poses[0])) is not None:
            raise WorldOutOfRange(f"tick {self.tick}, t = {self.t:.3f} s: {problem}")
        bodies = []
        for k, bid in enumerate(self.body_ids):
            ok = bool(valid[0, k]) and self.t >= self.dropout_until.get(bid, -math.inf)
            x, y, th = poses[0, k]
            applied = self.applied_seq.get(bid, -1) if self.kinds[k] == wire.ROBOT else -1
            bodies.append(wire.Body(id=bid, kind=self.kinds[k], x=float(x), y=float(y), theta=float(th), valid=ok,
                                    cmd_seq=applied))
        if paused is None:
            paused = self._frame_paused()
        return wire.MocapFrame(version=wire.PROTOCOL_VERSION, seq=self.tick, stamp=self.t, wall=wall, bodies=bodies,
                               dt=self.dt, paused=paused, hold=self.hold,
                               holds=self.requested_holds[:wire.MAX_HOLDS_LISTED], holds_late=self.late_holds)

    def _plan_hold(self, at: float, duration: float, fault: int = 0) -> None:
        """A hold at ``at`` (and ``duration`` after it) for a fault requested at run time for that
        time, listed in every frame until it is released (MocapFrame.holds); one the world is
        holding at already is for that fault too. Too late once the world is at that time or past
        it (listed in MocapFrame.holds_late: the launcher refuses the fault), except at the time a
        world paused by its user is at, whose frames of that time all went out paused: no robot
        has stepped it, so the hold is taken there (it starts at the next frame: ``run`` starts
        holds and makes the frame in one hold of the lock). Called under self.lock."""
        if not self.hold_for_faults:
            return
        # (the launcher asks again until the frames answer: each (fault, at, duration) is taken
        # once, but the answer the frames give stands for every asking, a request repeated after
        # the hold was released too, which said nothing and was answered "unconfirmed")
        again = (fault, at, duration) in self._holds_asked
        self._holds_asked.add((fault, at, duration))
        if self.hold >= 0 and abs(at - self.t) <= FAULT_TIME_EPS_S:
            # the hold going on is at that time: it is for this fault too (the launcher starts it
            # before it releases the world), and the one that ends it is planned as _maybe_hold would
            if at not in self._holding_at:
                self._holding_at = [*self._holding_at, at]
            if at not in self.requested_holds:
                self.requested_holds = sorted([*self.requested_holds, at])
            if duration > 0 and at + duration > self.t + FAULT_TIME_EPS_S and at + duration not in self.hold_at:
                self.hold_at = sorted([*self.hold_at, at + duration])
            if not again:
                log.info("mocap: the hold at t = %.3f s is for a fault requested at run time too", at)
            return
        paused_there = (self.paused and abs(at - self.t) <= FAULT_TIME_EPS_S and not again
                        and self.last_unpaused_t < self.t - FAULT_TIME_EPS_S)
        if at < self.t + FAULT_TIME_EPS_S and not paused_there:
            if at in self.requested_holds:
                return  # (taken in time, its hold not met yet: a world reset went back before it)
            if at not in self.late_holds:
                self.late_holds = [*self.late_holds, at][-wire.MAX_HOLDS_LISTED:]
            if not again:
                log.warning("mocap: a hold at t = %.3f s asked for at t = %.3f s: too late, not held (the launcher "
                            "refuses the fault it is for)", at, self.t)
            return
        if again:
            return
        if at not in self.hold_at:
            self.hold_at.append(at)
            self.hold_at.sort()
        self._durations.setdefault(at, []).append(duration)
        if at not in self.requested_holds:
            self.requested_holds = sorted([*self.requested_holds, at])
        log.info("mocap: will hold at t = %.3f s for a fault requested at run time", at)

    def _maybe_hold(self) -> None:
        """Start a hold if this frame is the first at or after the next fault of the plan (and plan
        the hold that undoes it); the frames then go out paused until the launcher releases it.
        (Under the lock: a fault requested for a time to come adds holds from zenoh's thread.)"""
        eps = FAULT_TIME_EPS_S
        with self.lock:
            if self.hold >= 0 or not self.hold_at or self.t < self.hold_at[0] - eps:
                return
            due = [a for a in self.hold_at if a <= self.t + eps]
            self.hold_at = [a for a in self.hold_at if a > self.t + eps]
            for at in due:
                for d in self._durations.pop(at, []):
                    # ended at the first frame at or after at + duration, as the launcher and the
                    # simulator time it (not `duration` after this frame: an `at` between two
                    # frames ended a frame late, and the launcher met that end unheld); one that
                    # is due already ends with its start, in this hold
                    if d > 0 and at + d > self.t + eps:
                        self.hold_at.append(at + d)
            self.hold_at.sort()
            self.hold = self.holds
            self.holds += 1
            self._holding_at = due
        log.info("holding at t = %.3f s for a fault of the plan or one requested for then (hold %d)", self.t, self.hold)

    def _track_distance(self) -> None:
        """The smallest centre distance of this frame's true poses (robot pairs and robot-obstacle
        pairs, as `formation sim` counts them), into the run's minimum and collision count; its
        true poses kept for the run's final E (stats)."""
        self._last_true = self.world.robots[0].copy()
        if not self._pair_a.size:
            return
        xy = np.concatenate((self.world.robots[0, :, :2], self.sc.obstacle_positions))
        d = xy[self._pair_a] - xy[self._pair_b]
        closest = math.sqrt(float(np.einsum("pk,pk->p", d, d).min()))  # ~10 us a frame, not 40 as pair by pair
        self.min_distance = min(self.min_distance, closest)
        self.collision_frames += closest < self.sc.spec.apf.r

    def live_robots(self) -> list[int]:
        alive = self.presence.snapshot()
        return [r for r in self.robot_ids if str(r) in alive]

    def commands_for_step(self) -> tuple[np.ndarray, np.ndarray]:
        v = np.zeros(len(self.robot_ids))
        w = np.zeros(len(self.robot_ids))
        with self.lock:
            for r in self.robot_ids:
                if self.lockstep:
                    msg = self.cmd_for_tick.get(r)
                else:
                    msg = self.cmd.get(r)
                    if msg is not None and self.tick - msg.seq > self.cmd_timeout_frames:
                        msg = None  # too old: the robot stops
                if msg is not None:
                    v[r], w[r] = msg.v, msg.w
                elif str(r) in self.presence:  # (a killed or partitioned robot is "absent")
                    self.stopped[r] += 1
                self.applied_seq[r] = -1 if msg is None else msg.seq
        return v, w

    def run(self, session: zenoh.Session, stop: StopFlag) -> None:
        self._reset_requested = False
        pub = session.declare_publisher(wire.frame_key(self.fleet), express=True,
                                        congestion_control=zenoh.CongestionControl.DROP,
                                        priority=zenoh.Priority.REAL_TIME)
        subs = [
            self.presence.attach(session),
            session.declare_subscriber(wire.all_cmd_key(self.fleet), self.on_cmd),
            session.declare_subscriber(wire.ctl_mocap_key(self.fleet), self.on_ctl),
        ]
        token = session.liveliness().declare_token(wire.alive_key(self.fleet, "mocap"))
        try:
            self._wait_for_robots(stop)
            wall0 = time.monotonic()
            period = self.dt / self.speed
            while not stop:
                if self.duration is not None and self.t > self.duration + 1e-9:
                    log.info("duration %.1f s reached", self.duration)
                    break
                if self._reset_requested:
                    self._reset_requested = False
                    self.reset()
                wall = time.time()
                with self.lock:
                    # the hold and whether the frame goes out paused in one hold of the lock: a
                    # hold planned for the time a paused world is at (_plan_hold) cannot miss a
                    # frame that a resume sends out unpaused between them
                    self._maybe_hold()
                    paused = self._frame_paused()
                    self.frame_wall[self.tick] = wall
                    self.frame_wall.pop(self.tick - FRAME_WALL_KEPT, None)
                    self.cmd_for_tick = {}
                    self.answering = self.tick
                try:
                    frame = self.make_frame(wall, paused=paused)
                except WorldOutOfRange as exc:  # a diverging fleet: say so, end the run (exit 1)
                    self.failure = str(exc)
                    log.error("%s", exc)
                    break
                pub.put(wire.encode(frame))
                # A pause takes effect at a frame: a tick whose frame went out unpaused is finished
                # (its commands applied, the world stepped) even if the pause comes during it, so
                # the first frame after the resume is the next tick and the run goes on as if it
                # had not paused (a lockstep run stays `formation sim`'s; test_fleet.py).
                paused = frame.paused
                if not paused:
                    self._track_distance()
                answered = self.lockstep and not paused and bool(self.live_robots())
                if answered:
                    self._wait_for_commands(stop)
                if self.paced:  # the next frame at its time on the schedule of dt / speed
                    next_at = wall0 + (self.tick + 1) * period
                    delay = next_at - time.monotonic()
                    if delay > 0:
                        stop.wait(delay)
                    else:
                        wall0 -= delay if delay < -10 * period else 0.0  # fell far behind: do not race
                elif not answered:  # lockstep, paused or no robot live (all down, the router restarting):
                    stop.wait(period)  # tick at the nominal rate, neither racing through the run nor stalling
                # The tick closes in one hold of the lock: each robot's frame is answered, missed or
                # absent, and the commands counted answered are the ones taken. A command that comes
                # later is late (one that came while the world stepped was counted answered as well
                # as missed: answered + missed exceeded the frames on a loaded machine)
                with self.lock:
                    self.answering = -1
                    if paused:  # robots do not answer a paused frame: nothing is missed
                        self.paused_frames += 1
                    else:
                        for r in self.robot_ids:
                            if r not in self.cmd_for_tick:
                                if str(r) in self.presence:
                                    self.missed[r] += 1
                                else:  # killed, partitioned, not started yet: not a robot that was late
                                    self.absent[r] += 1
                        v, w = self.commands_for_step()  # (self.lock is reentrant)
                if not paused:
                    self.world.apply(v[None], w[None])
                    self.world.step(self.dt)
                    self.t = self.world.tick * self.dt
                self.tick += 1
        finally:
            token.undeclare()
            for s in subs:
                s.undeclare()

    def _wait_for_robots(self, stop: StopFlag) -> None:
        """Until every robot (and ``wait_for``) is alive, or ``start_timeout`` s (0: start at once;
        inf: no limit, saying every 10 s who is missing, as robots on other machines may take a
        while to be started)."""
        start = time.monotonic()
        said = start
        while not stop and time.monotonic() < start + self.start_timeout:
            missing = [name for name in self.wait_for if name not in self.presence]
            if not missing:
                log.info("all of %s alive: starting", ", ".join(self.wait_for))
                return
            if self.start_timeout == math.inf and time.monotonic() - said >= 10.0:
                said = time.monotonic()
                log.warning("waiting for %s to be alive (%.0f s so far)", ", ".join(missing), said - start)
            stop.wait(0.02)
        if stop:  # (stopped while it waited: it starts nothing, and says so, not "starting without")
            log.info("stopped while waiting for robots")
            return
        missing = [name for name in self.wait_for if name not in self.presence]
        if missing:
            log.warning("starting without %s (not alive after %.0f s)", missing, self.start_timeout)

    def _wait_for_commands(self, stop: StopFlag) -> None:
        deadline = time.monotonic() + self.lockstep_timeout
        with self.lock:
            while not stop:
                waiting = [r for r in self.live_robots() if r not in self.cmd_for_tick]
                if not waiting:
                    return
                left = deadline - time.monotonic()
                if left <= 0:
                    log.warning("tick %d: no command from %s within %.1f s", self.tick, waiting, self.lockstep_timeout)
                    return
                self.lock.wait(min(left, 0.05))

    def stats(self) -> dict:
        """Per-robot latency (frame publication to command arrival) and missed ticks, and the
        samples this process dropped."""
        robots = {}
        running = self.tick - self.paused_frames  # the frames a robot was to answer
        for r in self.robot_ids:
            lat = self.latency_ms[r].values()
            robots[str(r)] = {
                "answered": self.answered[r], "missed": self.missed[r], "absent": self.absent[r], "ticks": self.tick,
                "missed_ratio": self.missed[r] / max(running, 1),
                "stopped": self.stopped[r], "stopped_ratio": self.stopped[r] / max(running, 1),
                "p50_ms": float(np.percentile(lat, 50)) if lat.size else None,
                "p99_ms": float(np.percentile(lat, 99)) if lat.size else None,
            }
        every = np.concatenate([v.values() for v in self.latency_ms.values()] or [np.zeros(0)])
        missed = sum(self.missed.values())
        overall = {
            "p50_ms": float(np.percentile(every, 50)) if every.size else None,
            "p99_ms": float(np.percentile(every, 99)) if every.size else None,
            "missed_ratio": missed / max(1, running * len(self.robot_ids)),
            "stopped_ratio": sum(self.stopped.values()) / max(1, running * len(self.robot_ids)),
        }
        return {"ticks": self.tick, "paused_frames": self.paused_frames, "sim_time_s": self.t,
                "cmd_timeout_frames": self.cmd_timeout_frames,
                "min_distance_m": self.min_distance if self.min_distance < math.inf else None,
                # E of the last frame's true poses (as `formation sim`'s final_E; the launcher's
                # status and a recording's report take the frames', which carry the pose noise)
                "final_E": None if self._last_true is None else float(metrics.formation_error(self._last_true, self.sc.xi)),
                "collision_frames": self.collision_frames, "robots": robots, "all": overall,
                "rejected": self.inbox.total_rejected + self.ctl_inbox.total_rejected}


def add_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--rate", type=bounded_float(0.1, 1e4), metavar="HZ",
                   help="frames per simulated second, 0.1 to 1e4 (default: the scenario's)")
    p.add_argument("--speed", type=bounded_float(1e-3, 1e3), metavar="K",
                   help="run K times faster than real time (1e-3 to 1e3; default 1); with --lockstep, at most K "
                        "times (default: as fast as the robots answer)")
    p.add_argument("--lockstep", action="store_true", help="wait for every live robot's command each tick")
    p.add_argument("--duration", type=positive_float, metavar="S", help="stop after S simulated seconds (default: never)")
    p.add_argument("--seed", type=non_negative_int, help="mocap noise seed (default: the scenario's)")
    p.add_argument("--stats", metavar="FILE", help="write latency / missed-tick statistics here at exit")
    p.add_argument("--start-timeout", type=seconds_or_forever, default=30.0, metavar="S",
                   help="wait at most S wall seconds (0 to 1e6, or 'forever') for every robot to be alive before "
                        "the first frame, then start without the missing ones (default 30)")
    p.add_argument("--wait-for", action="append", default=[], metavar="NAME",
                   help="also wait for this liveliness name (e.g. recorder) before the first frame")
    p.add_argument("--hold-for-faults", action="store_true",
                   help="with --lockstep: hold the world at each fault of the scenario's plan until the launcher "
                        "releases it (formation run --lockstep passes it)")
    add_zenoh_args(p)


def main(args: argparse.Namespace) -> int:
    from deploy.argtypes import check_output_file
    from deploy.scenario import load_scenario

    if args.stats is not None:
        check_output_file(args.stats, f"--stats {args.stats}")
    check_role(args.credentials, "mocap", "the router lets only the mocap's credentials read the robots' commands")
    node = MocapNode(load_scenario(args.scenario), rate_hz=args.rate, speed=args.speed, lockstep=args.lockstep,
                     duration=args.duration, seed=args.seed, wait_for=args.wait_for,
                     hold_for_faults=args.hold_for_faults, start_timeout_s=args.start_timeout)
    def run(session: zenoh.Session, stop: StopFlag) -> None:
        try:
            node.run(session, stop)
        finally:  # as the loop ends, before the session closes: a close that hangs or is killed loses none
            if args.stats:
                Path(args.stats).write_text(json.dumps(node.stats(), indent=2))

    run_client(args, run)
    return 1 if node.failure is not None else 0  # (the launcher reports a mocap that exits non-zero)
