"""The leader robot as its own process.

It drives on the scenario's reference inputs v_L(t), w_L(t): on mocap frame k it commands
(v_L(t_k), w_L(t_k)) and publishes the leader state valid at t_k+1 (its measured pose advanced
one tick along the exact arc of eq. (2), with v_L(t_k+1), w_L(t_k+1) and the rates of eq. (2)),
which the pinned followers use at tick k+1. Without a fresh own pose for longer than the pose
timeout it commands zero, like a follower, and publishes a state standing still (v = w = 0).
A reference that is not finite or leaves the wire's range at a tick (`formation run` checks the
ticks of a run before it starts, up to 1e7 of them) stops it the same way, for the rest of the
run, with one error line: a message out of range would be dropped by every receiver.
"""

from __future__ import annotations

import argparse
import logging
import math
import threading
import time

import numpy as np
import zenoh

from agents import wire
from agents.core.law import outside_arena, pose_is_stale
from agents.core.observer import leader_rates
from agents.core.reference import REFERENCE_LIMIT, is_fit
from agents.core.unicycle import unicycle_step
from agents.transport import StopFlag, add_zenoh_args, check_role, run_client

log = logging.getLogger("formation.leader")


class LeaderNode:
    def __init__(self, scenario) -> None:
        self.sc = scenario
        self.fleet = scenario.spec.fleet
        self.v_ref, self.w_ref = scenario.reference()
        self.dt = scenario.dt
        params = scenario.law_params()
        self.pose_timeout_frames = params.pose_timeout / params.dt  # the watchdog counts frames, as a follower's
        self.arena = params.arena
        self.fenced = False  # outside the arena (said once each time it goes out)
        self.last_stamp = -np.inf
        self.pose = np.array(scenario.spec.leader.pose, dtype=np.float64)
        self.pose_stamp = -np.inf
        self.inbox = wire.Inbox(wire.MocapFrame, log)
        self.frame_period = wire.FramePeriod()  # a frame of another dt than the world's is dropped
        self.lock = threading.Condition()
        self.frame: wire.MocapFrame | None = None
        self._frame_at = 0.0  # monotonic time the newest frame was taken at
        self.halted: str | None = None  # why the reference stopped the leader, if it did

    def reference_at(self, t: float) -> tuple[float, float] | None:
        """(v_L(t), w_L(t)), or None (once with an error line, then for the rest of the run) when
        either is not finite or beyond the wire's +-REFERENCE_LIMIT."""
        if self.halted is not None:
            return None
        try:
            with np.errstate(all="ignore"):
                v, w = float(self.v_ref(t)), float(self.w_ref(t))
        except (ArithmeticError, ValueError) as exc:  # a user expression: whatever it raises, no crash
            v = w = math.nan
            self.halted = f"cannot be evaluated ({exc})"
        for name, value in (("v", v), ("w", w)):
            if self.halted is None and not is_fit(value):
                self.halted = f"$.leader.{name} is {value:.6g}"
        if self.halted is None:
            return v, w
        self.halted = (f"{self.sc.source}: the leader's reference at t = {t:.9g} s: {self.halted} (it must stay finite "
                       f"and within +-{REFERENCE_LIMIT:g}): stopping the leader for the rest of the run")
        log.error("%s", self.halted)
        return None

    def on_frame(self, sample: zenoh.Sample) -> None:
        msg = self.frame_period.accept(self.inbox, str(sample.key_expr), sample.payload.to_bytes())
        if msg is None:
            return
        now = time.monotonic()
        with self.lock:
            if not wire.supersedes(msg, self.frame, self._frame_at, now):
                return
            self.frame, self._frame_at = msg, now
            self.lock.notify_all()

    def step(self, frame: wire.MocapFrame) -> tuple[wire.Command, wire.LeaderState]:
        t = frame.stamp
        self.dt = frame.dt
        if t < self.last_stamp - 1e-9:  # the world was reset: no pose of the new run yet
            self.pose_stamp = -np.inf
            self.halted = None  # (a new run: its reference is checked afresh)
        self.last_stamp = t
        for body in frame.bodies:
            if body.id == wire.LEADER_ID and body.valid:
                self.pose[:] = (body.x, body.y, body.theta)
                self.pose_stamp = t
        now, then = self.reference_at(t), self.reference_at(t + self.dt)
        # blind, halted by a reference gone out of range, or outside the arena (its geofence): it
        # stands (a state standing still too)
        fenced = bool(outside_arena(self.pose[:2], self.arena)) if self.arena is not None else False
        if fenced != self.fenced:
            self.fenced = fenced
            if fenced:
                log.warning("leader outside the arena at (%.3f, %.3f), t = %.2f s: stopped (geofence)", *self.pose[:2], t)
        blind = now is None or then is None or fenced or pose_is_stale(
            t - self.pose_stamp, self.pose_timeout_frames * self.dt, self.dt)
        v_cmd, w_cmd = (0.0, 0.0) if blind else now
        pred = unicycle_step(self.pose, np.asarray(v_cmd), np.asarray(w_cmd), self.dt)
        # The state it will have at t_k+1: moving on its reference, or, blind, standing (eqs. (4)-(5)
        # take the leader's actual rates and speeds; the reference's would tell the pinned followers
        # that a stopped leader drives on).
        v_next, w_next = (0.0, 0.0) if blind else then
        state = np.array([*pred, v_next, w_next])
        rates = leader_rates(state)
        wall = time.time()
        cmd = wire.Command(version=wire.PROTOCOL_VERSION, sender=wire.LEADER_ID, seq=frame.seq, stamp=t, wall=wall,
                           v=v_cmd, w=w_cmd, frame_wall=frame.wall)
        msg = wire.LeaderState(
            version=wire.PROTOCOL_VERSION, sender=wire.LEADER_ID, seq=frame.seq, stamp=t + self.dt, wall=wall,
            x=float(state[0]), y=float(state[1]), theta=float(state[2]), v=float(state[3]), w=float(state[4]),
            dx=float(rates[0]), dy=float(rates[1]), dtheta=float(rates[2]),
        )
        return cmd, msg

    def run(self, session: zenoh.Session, stop: StopFlag) -> None:
        pub_cmd = session.declare_publisher(wire.cmd_key(self.fleet, wire.LEADER_ID), express=True,
                                            congestion_control=zenoh.CongestionControl.DROP,
                                            priority=zenoh.Priority.REAL_TIME)
        pub_state = session.declare_publisher(wire.leader_key(self.fleet), express=True,
                                              congestion_control=zenoh.CongestionControl.DROP)
        sub = session.declare_subscriber(wire.frame_key(self.fleet), self.on_frame)
        token = session.liveliness().declare_token(wire.alive_key(self.fleet, wire.LEADER_ID))
        log.info("leader up")
        last_seq = -1
        try:
            while not stop:
                with self.lock:
                    self.lock.wait_for(lambda: bool(stop) or (self.frame is not None and self.frame.seq != last_seq),
                                       timeout=0.05)
                    frame = self.frame
                if frame is None or frame.seq == last_seq:
                    continue
                last_seq = frame.seq
                if frame.paused:
                    continue
                cmd, state = self.step(frame)
                # the command first, as a follower sends it: the mocap's tick waits for it, the
                # pinned followers read the state at the next frame
                pub_cmd.put(wire.encode(cmd))
                pub_state.put(wire.encode(state))
        finally:
            token.undeclare()
            sub.undeclare()


def add_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario TOML file")
    add_zenoh_args(p)


def main(args: argparse.Namespace) -> int:
    from deploy.scenario import load_scenario

    node = LeaderNode(load_scenario(args.scenario))
    check_role(args.credentials, "leader", "the router lets a robot publish on its own keys only")
    run_client(args, node.run)
    return 0
