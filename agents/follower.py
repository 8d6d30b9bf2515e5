"""One follower robot as its own process: zenoh I/O around :func:`agents.core.law.law_step`.

Subscriptions (nothing else, and no wildcard on estimates):

* the mocap frame;
* the estimate key of each graph neighbour, one subscriber per neighbour;
* the leader state, if the follower is pinned;
* its own control key (link drops, formation offsets);
* liveliness of the fleet (to see a neighbour die or come back).

Each frame k it publishes its command, its estimate (valid at t_k+1) and its telemetry, in that
order. In real time it answers the newest frame only; after skipped frames its own estimate is
first moved along its rates to the frame's time (``_catch_up``).

Link freshness. A neighbour's (or the leader's) sample is used at tick k if the link is up (not
dropped by an operator), the peer's liveliness token is present, and the sample is valid within
``stale_after_s`` of t_k; it is then extrapolated to t_k along its rates. Otherwise it is stale
and left out of eqs. (3)-(6): its weight a_im (a_i0 for the leader) is 0, so eta_i and the sums
of eqs. (3)-(5) run over the fresh links only (see agents.core.observer).

Lossy links (a lossy_link fault, ``SetLink.loss`` p > 0). Each of the peer's samples is lost
with probability p, independently, decided when it would be used by :func:`sample_lost` from the
fault's seed, this follower's id, the peer and the sample's stamp (simulated time, unlike its seq
not moved on by the paused frames of a hold, whose number is the machine's): the same samples in
every run.
A lost sample is as if it never came: in lockstep the link is left out of that tick (eqs.
(3)-(6) run without it), in real time the newest sample not lost is used if it is fresh (an older
one extrapolated further, or stale). Telemetry shows such a link "lossy" while it is fresh.

In lockstep mode the follower uses exactly the samples of tick k-1 (the discrete time of
DESIGN.md), waiting for them (bounded) if they are late, so a run is deterministic. A peer whose
token went away and came back (a restarted process) is not waited for until its first sample
after that: restarted, it never publishes the tick before the first frame it sees. (A token lost
with the router, the peer still running, is treated the same for that one tick: a lockstep run
through a router restart is not deterministic anyway.) A follower (re)started into a running
lockstep world waits (bounded) for its peers' samples of the tick it joins on and starts its
estimate from them (``heard_to_join``); the launcher holds the world until its token is up, and
tells it which of its neighbours it restarts on the same tick (``joining_with``): those it
neither waits for nor starts from.

Watchdogs: no fresh own pose for longer than ``pose_timeout`` (sim time) -> command zero
("no-pose" in telemetry); no frame at all for 3 frame periods of wall time -> "no-frames" in
telemetry (the actuator side stops a robot whose command is stale). The APF keeps acting on the
bodies it last saw all the while.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import secrets
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np
import zenoh

from agents import wire
from agents.core.angles import wrap
from agents.core.law import LawInputs, LawParams, LawState, law_step
from agents.core.loss import sample_lost
from agents.core.observer import peers_mean
from agents.transport import Presence, StopFlag, add_zenoh_args, check_role, run_client

log = logging.getLogger("formation.follower")

HISTORY = 8  # samples kept per link (lockstep picks the one of tick k-1)
JOIN_WAIT_S = 1.0  # a follower joining a running fleet waits this long (wall) to hear a peer
FIRST_PERIOD_S = 1.0  # the frame watchdog's period (wall s, at least) until two frames in a row have come
CMD_HISTORY = 64  # commands a follower remembers for _cmd_prev (the world applies none older than a few frames)
_REST = np.zeros(2)  # the command of a robot at rest (_cmd_prev)
_REST.flags.writeable = False
UNKNOWN_PEERS_LOGGED = 16  # SetLinks naming a peer of no link: logged for this many peers, then dropped silently


@dataclass
class Link:
    """An incoming estimate link from a neighbour (peer > 0) or the leader (peer 0)."""

    peer: int
    key: str
    up: bool = True  # False when an operator dropped it
    history: OrderedDict = field(default_factory=OrderedDict)  # seq -> (msg, recv_wall)
    subscriber: object | None = None
    left: bool = False  # the peer's liveliness token went away
    # it came back and has not published since: lockstep does not wait for it (its samples, if
    # any, are still used: a token lost and back with the router, the peer still running, is the
    # same process; waiting resumes with its next sample)
    joining: bool = False
    # the newest frame this follower had when the peer's token came back: the first tick after it
    # is the peer's first too (its token comes after its frame subscription), so once this
    # follower has stepped that tick, the peer's sample of it is waited for like any other
    joined_after: int = -1
    # lockstep waits for this link's samples of ticks >= wait_from only: a link restored while this
    # follower had stepped tick k subscribes again after the peer published its sample of k
    wait_from: int = 0
    # a lossy link (SetLink.loss > 0): the fraction of the peer's samples lost, and the seed that
    # picks them (sample_lost); ``receiver``: this follower's id (it picks them too)
    loss: float = 0.0
    loss_seed: int = 0
    receiver: int = 0
    lost: int = 0  # ticks whose sample this link lost (counted when it would have been used)
    # sample_lost's verdicts, by (seq, stamp, loss, seed): a sample is looked at several times a
    # tick (the newest kept one, the telemetry's link health), a hash each time otherwise
    verdicts: dict = field(default_factory=dict)

    def latest(self):
        return next(reversed(self.history.values()))[0] if self.history else None

    def is_lost(self, msg) -> bool:
        if self.loss <= 0.0:
            return False
        key = (msg.seq, msg.stamp, self.loss, self.loss_seed)
        lost = self.verdicts.get(key)
        if lost is None:
            if len(self.verdicts) >= 4 * HISTORY:  # (the history's samples, and those just gone)
                self.verdicts.clear()
            lost = self.verdicts[key] = sample_lost(self.loss, self.loss_seed, self.receiver, self.peer, msg.stamp)
        return lost

    def latest_kept(self):
        """The newest sample that is not lost (all of them on a link that is not lossy), or None."""
        if self.loss <= 0.0:
            return self.latest()
        return next((m for m, _ in reversed(self.history.values()) if not self.is_lost(m)), None)

    def fresh_kept(self, t: float, stale_after: float, newest=None):
        """The newest sample not lost that is valid within ``stale_after`` of t, or None. That is
        the newest kept one but for a sample from the future: a neighbour quicker than this
        follower has answered frame k already, its estimate valid at t_k + dt, and where dt is
        longer than ``stale_after`` (a world below 4 Hz at the default 0.25 s) that one is too far
        ahead while its sample of tick k - 1, valid at t_k, is in the history (the link read
        stale whenever the neighbour was first). ``newest``: latest_kept(), if the caller has it."""
        newest = self.latest_kept() if newest is None else newest
        if newest is None:
            return None
        if abs(t - newest.stamp) <= stale_after:
            return newest
        if newest.stamp < t:  # too old: the others are older
            return None
        return next((m for m, _ in reversed(self.history.values())
                     if abs(t - m.stamp) <= stale_after and not self.is_lost(m)), None)


class StartOptionError(ValueError):
    """A start option naming a link or neighbour the follower does not have; ``option`` is the
    command-line option that gives it (``link-down``, ``link-loss``, ``joining-with``)."""

    def __init__(self, option: str, message: str) -> None:
        super().__init__(message)
        self.option = option


class FollowerNode:
    """The follower's state and its per-frame step; zenoh I/O is attached by :meth:`run`."""

    def __init__(self, scenario, robot_id: int, *, params: LawParams | None = None, lockstep: bool = False,
                 stale_after_s: float = wire.STALE_AFTER_S, lockstep_timeout_s: float = 2.0,
                 links_down: Iterable[int] = (), joining_with: Iterable[int] = (),
                 links_lossy: dict[int, tuple[float, int]] | None = None) -> None:
        if not 1 <= robot_id <= scenario.n_followers:
            raise ValueError(f"follower id {robot_id} is not in 1..{scenario.n_followers}")
        self.sc = scenario
        self.id = robot_id
        self.fleet = scenario.spec.fleet
        self.params = params or scenario.law_params()
        self.lockstep = lockstep
        self.stale_after = stale_after_s
        self.lockstep_timeout = lockstep_timeout_s
        spec = scenario.followers[robot_id - 1]
        self.xi = np.array(spec.xi, dtype=np.float64)
        self.initial_est = scenario.initial_estimates[robot_id - 1].copy()
        graph = scenario.graph
        self.neighbours = graph.neighbours(robot_id)
        self.pinned = graph.is_pinned(robot_id)
        self.links: dict[int, Link] = {j: Link(j, wire.estimate_key(self.fleet, j), receiver=robot_id)
                                       for j in self.neighbours}
        if self.pinned:
            self.links[0] = Link(0, wire.leader_key(self.fleet), receiver=robot_id)
        # links dropped before this process started (a restart during a drop: the launcher says
        # which), down from the start as a SetLink would have left them
        for peer in links_down:
            if peer not in self.links:
                raise StartOptionError("link-down", f"follower {robot_id} has no link from {peer} (its links: {sorted(self.links)})")
            self.links[peer].up = False
        # links lossy before this process started (a restart during a lossy_link fault)
        for peer, (loss, seed) in (links_lossy or {}).items():
            if peer not in self.links:
                raise StartOptionError("link-loss", f"follower {robot_id} has no link from {peer} (its links: {sorted(self.links)})")
            self.links[peer].loss, self.links[peer].loss_seed = loss, seed
        # lockstep: neighbours (re)started on the same tick as this process (the launcher says
        # which): none of them can send its sample of that tick before its own first step, so a
        # joining follower neither waits for them nor takes its first estimate from them
        self.joining_with = set(joining_with)
        for peer in self.joining_with:
            if peer not in self.neighbours:
                raise StartOptionError("joining-with", f"follower {robot_id} has no neighbour {peer} (its neighbours: {self.neighbours})")
        ids = scenario.body_ids
        self.body_index = {bid: k for k, bid in enumerate(ids)}
        self.n_bodies = len(ids)
        self.bodies = np.zeros((self.n_bodies, 2))
        self.seen = np.zeros(self.n_bodies, dtype=bool)
        self.not_self = np.ones(self.n_bodies, dtype=bool)
        self.not_self[self.body_index[robot_id]] = False
        self.other_ids = np.array(ids)[self.not_self]  # the body of each gain in telemetry
        self.pose = np.zeros(3)
        self.pose_stamp = -np.inf
        self.last_stamp = -np.inf
        self.last_frame_seq = -1  # the seq of the last frame check_reset saw
        self.state = self._initial_state()
        # what an acceleration limit ramps from (_cmd_prev): the commands sent, by the seq of the
        # frame each answered (the last CMD_HISTORY), and the own body's cmd_seq in the newest frame
        self.sent_cmds: dict[int, np.ndarray] = {}
        self.own_cmd_seq = -1
        self.world_says_applied = False  # a frame has named a command of this robot's (not a bridge's)
        self.started = False
        self._unknown_peers: set[int] = set()
        self.prev_seq: int | None = None  # the last tick stepped (lockstep reads the peers' samples of it)
        self.est_valid_at: float | None = None  # sim time the own estimate is valid at (None: not stepped)
        self.lock = threading.Condition(threading.Lock())  # not reentrant: cheaper
        self.frame: wire.MocapFrame | None = None
        self.frame_recv_at = 0.0  # monotonic s the newest frame was taken at
        self.frame_period_wall = 0.01  # s between frames (wall time): the frame watchdog's period
        self._period_measured = False  # it has been measured from two frames in a row
        self.alive: set[str] = set()
        self.est_inbox = wire.Inbox(wire.Estimate, log)
        self.leader_inbox = wire.Inbox(wire.LeaderState, log)
        self.frame_inbox = wire.Inbox(wire.MocapFrame, log)
        self.frame_period = wire.FramePeriod()  # a frame of another dt than the world's is dropped
        self.ctl_inbox = wire.Inbox(wire.RobotControl, log, check_seq=False)
        # control messages not yet applied, the newest per target only (a link's peer, or the
        # offset): a flood of them (160k SetLinks in 8 s) queued every one, each a subscription
        # declared or undeclared by the control loop, which then sent no command for minutes
        self.pending_ctl: dict[tuple, object] = {}
        self.ctl_superseded = 0  # control messages replaced by a newer one before they were applied
        self.offsets_refused = 0  # SetFormations larger than the arena (apply_control)
        self.fenced = False  # outside the arena at the last tick (said once each time it goes out)
        self._last_zero = 0.0
        self._join_started: float | None = None
        self.boot = secrets.randbits(63) or 1  # this process's id in its telemetry (wire.Telemetry.boot)

    # -- state ------------------------------------------------------------------------------
    def _initial_state(self) -> LawState:
        return LawState(est=self.initial_est.copy(), rate=np.zeros(3),
                        gain=np.full(self.n_bodies, self.params.apf.gain_init))

    @property
    def rejected(self) -> int:
        return sum(i.total_rejected for i in (self.est_inbox, self.leader_inbox, self.frame_inbox, self.ctl_inbox))

    def peer_alive(self, peer: int) -> bool:
        return str(peer) in self.alive

    # -- callbacks (zenoh threads) ----------------------------------------------------------
    def on_frame(self, sample: zenoh.Sample) -> None:
        msg = self.frame_period.accept(self.frame_inbox, str(sample.key_expr), sample.payload.to_bytes())
        if msg is None:
            return
        now = time.monotonic()
        with self.lock:
            if not wire.supersedes(msg, self.frame, self.frame_recv_at, now):
                return
            if self.frame is None:
                # the period the frames' watchdog counts in, until two frames in a row have come
                # (then their gap, then a moving average): the world's dt, at least FIRST_PERIOD_S
                # (a dt is simulated time, which --speed below 1 stretches). It began at 10 ms,
                # and a world slower than that (--rate 10, --speed 0.5) read "no-frames" between
                # frames that came on time, for its first frames
                self.frame_period_wall = max(msg.dt, FIRST_PERIOD_S)
            elif msg.seq == self.frame.seq + 1:
                gap = now - self.frame_recv_at
                self.frame_period_wall = (gap if not self._period_measured else
                                          0.9 * self.frame_period_wall + 0.1 * gap)
                self._period_measured = True
            self.frame = msg
            self.frame_recv_at = now
            self.lock.notify_all()

    def on_link(self, peer: int, sample: zenoh.Sample) -> None:
        link = self.links[peer]
        key = str(sample.key_expr)
        if peer == 0:
            msg = self.leader_inbox.accept(key, sample.payload.to_bytes(), sender=wire.LEADER_ID)
        else:
            msg = self.est_inbox.accept(key, sample.payload.to_bytes(), sender=peer)
        if msg is None:
            return
        with self.lock:
            if not link.up:  # dropped by a fault: a sample zenoh had queued before the undeclare
                return
            link.joining = False
            link.history[msg.seq] = (msg, time.time())
            while len(link.history) > HISTORY:
                link.history.popitem(last=False)
            if self.lockstep:  # only lockstep waits for peers; in real time, waking the loop costs a GIL hand-off
                self.lock.notify_all()

    def on_ctl(self, sample: zenoh.Sample) -> None:
        msg = self.ctl_inbox.accept(str(sample.key_expr), sample.payload.to_bytes())
        if msg is None:
            return
        # (the links are fixed at the start: a peer of no link shares one slot, so that a flood of
        # made-up peers holds one message, as the links and the offset do)
        target = (("link", msg.peer if msg.peer in self.links else None) if isinstance(msg, wire.SetLink)
                  else ("formation",))
        with self.lock:
            superseded = self.pending_ctl.pop(target, None) is not None
            self.pending_ctl[target] = msg  # (last in order: the dict runs in order of arrival)
            self.ctl_superseded += superseded
            first = superseded and self.ctl_superseded == 1
            self.lock.notify_all()
        if first:
            log.warning("follower %d: control messages come faster than they are applied: only the newest for "
                        "each link and for the offset is applied (the others counted)", self.id)

    def on_presence(self, name: str, up: bool) -> None:
        with self.lock:
            if up:
                self.alive.add(name)
            else:
                self.alive.discard(name)
            peer = wire.robot_of_alive(name)
            if peer in self.links:
                # a restarted peer starts its seq again: forget the old one
                link = self.links[peer]
                inbox = self.leader_inbox if peer == wire.LEADER_ID else self.est_inbox
                inbox.forget(link.key)
                if not up:
                    link.left = True
                elif link.left:
                    # restarted: its first step answers the first frame it sees, so it never
                    # publishes the sample of the tick before; lockstep waits for it again once it
                    # has published, or once this follower has stepped that first frame (see
                    # joined_after). (A token that is merely late at the start, with no loss
                    # before, is waited for as usual: that keeps a lockstep run deterministic.)
                    link.left = False
                    link.joining = True
                    newest = self.frame.seq if self.frame is not None else -1
                    link.joined_after = max(newest, -1 if self.prev_seq is None else self.prev_seq)
            self.lock.notify_all()

    # -- one tick ---------------------------------------------------------------------------
    def ingest_frame(self, frame: wire.MocapFrame) -> None:
        """Hold the last valid position of every body; take the own pose, and the command the
        world says it applied to this robot (Body.cmd_seq; -1 if the frame lists no such body)."""
        self.own_cmd_seq = -1
        for body in frame.bodies:
            if body.id == self.id:
                self.own_cmd_seq = body.cmd_seq
            k = self.body_index.get(body.id)
            if k is None or not body.valid:
                continue
            self.bodies[k, 0] = body.x
            self.bodies[k, 1] = body.y
            self.seen[k] = True
            if body.id == self.id:
                self.pose[:] = (body.x, body.y, body.theta)
                self.pose_stamp = frame.stamp
        if self.own_cmd_seq >= 0:
            self.world_says_applied = True

    def _sample_for(self, link: Link, seq: int, t: float):
        """The sample link contributes at tick seq (time t), or None if stale/dropped/missing.

        In lockstep that is the peer's sample of the previous tick this follower stepped (seq - 1,
        or the last tick before a pause), whether or not the peer's token is still up (a peer
        killed after publishing it: whether its token was already seen gone depended on the
        machine); none at the first tick and after a world reset."""
        if not link.up or not link.history:
            return None
        if self.lockstep:
            entry = None if self.prev_seq is None else link.history.get(self.prev_seq)
            if entry is not None and link.is_lost(entry[0]):
                link.lost += 1
                return None
            return None if entry is None else entry[0]
        if not self.peer_alive(link.peer):
            return None
        kept = link.latest_kept()
        if link.loss > 0.0 and kept is not link.latest():
            link.lost += 1
        return link.fresh_kept(t, self.stale_after, kept)

    def link_health(self, t: float) -> list[wire.LinkHealth]:
        out = []
        for peer, link in sorted(self.links.items()):
            # (a lossy link's age: of the newest sample it did not lose; a fresh one, if the newest
            # is from too far ahead, as _sample_for takes it)
            kept = link.latest_kept()
            msg = link.fresh_kept(t, self.stale_after, kept) or kept
            age = -1.0 if msg is None else max(0.0, t - msg.stamp)
            if not link.up:
                state = "dropped"
            elif msg is None:
                state = "missing"
            elif not self.peer_alive(peer) or abs(t - msg.stamp) > self.stale_after:
                state = "stale"
            else:
                state = "lossy" if link.loss > 0.0 else "fresh"
            out.append(wire.LinkHealth(peer=peer, state=state, age=float(min(age, 1e9))))
        return out

    def ready_for(self, seq: int) -> bool:
        """Lockstep: every live, up link has its sample of the previous tick stepped (seq - 1, or
        the last tick before a pause); nothing to wait for at the first tick or after a reset."""
        prev = self.prev_seq
        if seq == 0 or prev is None:
            return True
        for link in self.links.values():
            if (link.up and not link.joining and prev >= link.wait_from and self.peer_alive(link.peer)
                    and prev not in link.history):
                if not link.history or max(link.history) < prev:
                    return False
        return True

    def heard_to_join(self, frame: wire.MocapFrame) -> bool:
        """Lockstep, a follower (re)started into a running world (its first frame is not a run's
        first): every up link to a live peer has the peer's sample of the tick before or of this
        one, to take its first estimate from (``_init_from_peers``). A restart held for by the
        world hears only the latter: its peers answered the tick before it was up. They do not wait
        for a joining follower (``ready_for``), so they answer this tick without it. Neighbours
        (re)started with it (``joining_with``) are not waited for: each would wait for the other."""
        if self.started or self._first_tick_of_run(frame.stamp):
            return True
        return all(frame.seq - 1 in link.history or frame.seq in link.history
                   for link in self.links.values()
                   if link.up and link.peer not in self.joining_with and self.peer_alive(link.peer))

    def _first_tick_of_run(self, t: float) -> bool:
        """A frame stamped 0: the world's first, or its first after a reset. Every follower starts
        it from the scenario's estimate, as `formation sim` does."""
        return t < 0.5 * self.params.dt

    def check_reset(self, frame: wire.MocapFrame) -> None:
        """A frame stamped before the last one: the world was reset. Start again as at tick 0 (the
        estimate from the scenario, no pose, no body seen, no samples of the old run).

        Frame seqs run on across a reset, so the old run's samples are those of the ticks before
        this frame's; a quicker peer may already have answered this frame (or a later one), and
        that sample of the new run is kept (dropping it left the next tick without it in lockstep:
        a peer already past a tick is not waited for)."""
        restarted = frame.seq < self.last_frame_seq  # a world started again numbers its frames from 0
        if frame.stamp < self.last_stamp - 1e-9 or restarted:
            log.info("world %s at seq %d: re-initialising", "started again" if restarted else "reset", frame.seq)
            self.state = self._initial_state()
            self.pose_stamp = -np.inf
            self.sent_cmds.clear()  # the world places its robots anew, at rest
            self.seen[:] = False  # a body of the new run counts once a frame of it has shown it
            self.prev_seq = None
            self.est_valid_at = None
            # The old run's samples. A world started again numbers from 0: its ticks' samples
            # have the seqs of the old world's first ticks, told apart by when they came (a frame
            # of lower seq is taken after RESTART_AFTER_S without one, wire.FramePeriod; a quicker
            # peer's sample of this world came within a tick or two); the old samples of higher
            # seqs were taken for this tick's (ready_for), the others, once its seqs got there,
            # for fresh ones (a killed peer's too). Which ticks lockstep waits for starts again.
            old_before = time.time() - 0.5 * wire.RESTART_AFTER_S
            for link in self.links.values():
                stale = ([s for s, (_, came) in link.history.items() if came < old_before] if restarted
                         else [s for s in link.history if s < frame.seq])
                for seq in stale:
                    del link.history[seq]
                link.joining = False  # (`left` stays: a peer down at the reset and back later has restarted)
                if restarted:
                    link.wait_from, link.joined_after = 0, -1
        self.last_stamp = frame.stamp
        self.last_frame_seq = frame.seq

    def step(self, frame: wire.MocapFrame) -> tuple[wire.Estimate, wire.Command, wire.Telemetry]:
        """Compute tick ``frame.seq``: the messages to publish."""
        estimate, command, telemetry = self.compute(frame)
        return estimate, command, telemetry()

    def compute(self, frame: wire.MocapFrame) -> tuple[wire.Estimate, wire.Command, Callable[[], wire.Telemetry]]:
        """Compute tick ``frame.seq``: its estimate and command, and a function that builds its
        telemetry. The run loop sends the command (what the mocap waits for) before it spends
        time on the rest. The telemetry's compute time is this call's; its link states are read
        when the function runs (under the lock, after the command and estimate went out)."""
        t0 = time.perf_counter()
        t = frame.stamp
        self.check_reset(frame)
        if abs(frame.dt - self.params.dt) > 1e-12:  # the world ticks at another rate than the scenario's
            frames = round(self.params.pose_timeout / self.params.dt)  # whole frames (Scenario.law_params)
            self.params = dataclasses.replace(self.params, dt=frame.dt, pose_timeout=frames * frame.dt)
        self.ingest_frame(frame)
        if not self.started:
            self.started = True
            self._init_from_peers(frame.seq, t)
        self._catch_up(t)
        dt = self.params.dt
        nbs = self.neighbours
        k = len(nbs)
        nb_est = np.zeros((k, 5))
        nb_rate = np.zeros((k, 3))
        nb_w = np.zeros(k)
        for n, j in enumerate(nbs):
            msg = self._sample_for(self.links[j], frame.seq, t)
            if msg is not None:
                nb_est[n], nb_rate[n] = _extrapolated(msg, t)
                nb_w[n] = 1.0
        leader = np.zeros(5)
        leader_rate = np.zeros(3)
        pin = 0.0
        if self.pinned:
            msg = self._sample_for(self.links[0], frame.seq, t)
            if msg is not None:
                leader, leader_rate = _extrapolated(msg, t)
                pin = 1.0
        pose_age = t - self.pose_stamp
        inputs = LawInputs(
            pose=self.pose.copy(), pose_age=np.asarray(pose_age), xi=self.xi, bodies=self.bodies.copy(),
            body_mask=self.not_self & self.seen, nb_est=nb_est, nb_rate=nb_rate, nb_weight=nb_w,
            leader=leader, leader_rate=leader_rate, pin=np.asarray(pin),
            cmd_prev=self._cmd_prev(frame.seq) if self.params.controller.ramped else None,
        )
        gain = self.state.gain[self.not_self]  # the gains this command is made with (telemetry)
        self.state, out = law_step(self.state, inputs, self.params)
        if self.params.controller.ramped:
            self.sent_cmds[frame.seq] = np.array([float(out.v), float(out.w)])
            if len(self.sent_cmds) > CMD_HISTORY:  # (in the order of their seqs: a reset empties it)
                del self.sent_cmds[next(iter(self.sent_cmds))]
        wall = time.time()
        e = self.state.est
        r = self.state.rate
        estimate = wire.Estimate(
            version=wire.PROTOCOL_VERSION, sender=self.id, seq=frame.seq, stamp=t + dt, wall=wall,
            x=float(e[0]), y=float(e[1]), theta=float(e[2]), v=float(e[3]), w=float(e[4]),
            dx=float(r[0]), dy=float(r[1]), dtheta=float(r[2]),
        )
        command = wire.Command(
            version=wire.PROTOCOL_VERSION, sender=self.id, seq=frame.seq, stamp=t, wall=wall,
            v=float(out.v), w=float(out.w), frame_wall=frame.wall,
        )
        compute_ms = (time.perf_counter() - t0) * 1e3
        self.prev_seq = frame.seq
        self.est_valid_at = t + dt
        for link in self.links.values():
            # a restarted peer steps the first frame after its token came back, as this follower
            # just did: its sample of it is waited for at the next tick (before, only the sample's
            # arrival ended the joining, and a next frame that came first went on without it)
            if link.joining and frame.seq > link.joined_after:
                link.joining = False

        fenced = out.fenced is not None and bool(out.fenced)
        if fenced != self.fenced:
            self.fenced = fenced
            if fenced:
                log.warning("follower %d outside the arena at (%.3f, %.3f), t = %.2f s: stopped (geofence)", self.id,
                            *self.pose[:2], t)

        def telemetry() -> wire.Telemetry:
            return self._telemetry(
                frame.seq, t, wall, "no-pose" if bool(out.stopped) else "geofence" if fenced else "ok",
                ex=float(out.e_world[0]), ey=float(out.e_world[1]), x_e=float(out.x_e), y_e=float(out.y_e),
                th_e=float(out.th_e), grad_x=float(out.grad[0]), grad_y=float(out.grad[1]),
                gain_min=float(gain.min()) if gain.size else 0.0, gain_max=float(gain.max()) if gain.size else 0.0,
                compute_ms=compute_ms, latency_ms=(wall - frame.wall) * 1e3, gains=self._moved_gains(gain),
            )

        return estimate, command, telemetry

    def _telemetry(self, seq: int, stamp: float, wall: float, watchdog: str, **tick) -> wire.Telemetry:
        """This follower's telemetry of tick ``seq``: what every report carries (offset, links,
        rejected count, process id) and ``tick``'s fields, how the tick's command was made (left
        at 0 by the frame watchdog's report, which answers no tick). Call under self.lock (the
        link states change under zenoh's threads)."""
        fields = dict(ex=0.0, ey=0.0, x_e=0.0, y_e=0.0, th_e=0.0, grad_x=0.0, grad_y=0.0, gain_min=0.0, gain_max=0.0,
                      compute_ms=0.0, latency_ms=0.0) | tick
        return wire.Telemetry(
            version=wire.PROTOCOL_VERSION, sender=self.id, seq=seq, stamp=stamp, wall=wall, xi_x=float(self.xi[0]),
            xi_y=float(self.xi[1]), links=self.link_health(stamp), watchdog=watchdog, rejected=self.rejected,
            boot=self.boot, **fields)

    def _cmd_prev(self, seq: int) -> np.ndarray:
        """The command the robot drove over the step before frame ``seq``, which an acceleration
        limit ramps from (the simulator's: the world's held command).

        The world's frames say which (``Body.cmd_seq``, the seq of the frame the command applied
        answered, -1: none, the robot stopped): that one of the commands sent, or rest (-1, one
        not sent by this process, or a world reset since). So a late command, frames skipped or a
        pause ramp from what the robot does. A frame source that never names a command (a
        tracker's bridge) gets the last command sent while a base still drives it (answering one
        of the CMD_TIMEOUT_FRAMES frames before the step: the world's and `formation driver`'s
        default timeout), else rest."""
        if self.world_says_applied:
            return self.sent_cmds.get(self.own_cmd_seq, _REST) if self.own_cmd_seq >= 0 else _REST
        last = next(reversed(self.sent_cmds), None)
        if last is not None and 0 < seq - last <= wire.CMD_TIMEOUT_FRAMES + 1:
            return self.sent_cmds[last]
        return _REST

    def _moved_gains(self, gain: np.ndarray) -> list[wire.BodyGain]:
        """The gains (of the bodies other than itself, in body order) that left gain_init."""
        moved = np.flatnonzero(gain != self.params.apf.gain_init)
        return [wire.BodyGain(id=int(self.other_ids[k]), gain=float(gain[k])) for k in moved]

    def _catch_up(self, t: float) -> None:
        """Move the own estimate to the frame's time t along its rates (eq. (4)), by at most
        ``stale_after`` either way (as a neighbour's sample is moved, and as `formation report`
        holds a skipped tick), when it is valid at another time than t:

        * frames skipped (in real time a busy follower answers the newest frame only): the
          estimate is valid at the tick after the last one stepped, earlier than t; without this
          the observer would fall behind the leader by a tick per skipped frame;
        * a tick stepped again: a world that repeats frame k's time t_k (`formation mocap` does
          not: a pause takes effect at a frame; a mocap bridge might), for which the estimate is
          a tick ahead.

        A lockstep run in which every command arrives skips no frame: nothing changes then (the
        gap is 0 up to rounding, far below half a tick). The APF gains are not moved."""
        if self.est_valid_at is None:
            return
        gap = max(-self.stale_after, min(t - self.est_valid_at, self.stale_after))
        if abs(gap) <= 0.5 * self.params.dt:
            return
        est = self.state.est.copy()
        est[:3] += gap * self.state.rate
        est[2] = float(wrap(est[2]))
        self.state = dataclasses.replace(self.state, est=est)

    def _wait_for_peers(self, frame: wire.MocapFrame) -> bool:
        """True while a follower that joins a running world (first frame seq > 0) has heard none
        of its peers yet, for up to JOIN_WAIT_S: it then initialises its estimate from them."""
        if frame.seq == 0 or not self.links or self.lockstep:
            return False
        now = time.monotonic()
        if self._join_started is None:
            self._join_started = now
        if now - self._join_started > JOIN_WAIT_S:
            return False
        with self.lock:
            return not any(m.seq < frame.seq for link in self.links.values() if link.up
                           for m, _ in link.history.values())

    def _init_from_peers(self, seq: int, t: float) -> None:
        """A (re)started follower takes its first estimate from its peers, if any publish: their
        newest sample published before this tick; in lockstep the sample of the tick before, else
        that of this tick (``heard_to_join``), the same in every run, and none from a neighbour
        (re)started with it (which may or may not have stepped this tick by now)."""
        samples = []
        for link in self.links.values():
            if not link.up or (self.lockstep and link.peer in self.joining_with):
                continue
            if self.lockstep:  # (at a run's first tick a quick peer's sample of it may be here already)
                entry = None if self._first_tick_of_run(t) else link.history.get(seq - 1) or link.history.get(seq)
                msg = None if entry is None or link.is_lost(entry[0]) else entry[0]
            else:  # published before this tick (and not lost)
                earlier = [m for m, _ in link.history.values() if m.seq < seq and not link.is_lost(m)]
                msg = earlier[-1] if earlier else None
            if msg is not None and abs(t - msg.stamp) <= self.stale_after:
                samples.append(_extrapolated(msg, t))
        if not samples:
            return
        est, rate = peers_mean(samples)
        self.state = LawState(est=est, rate=rate, gain=self.state.gain)
        log.info("follower %d initialised its estimate from %d peer(s) at seq %d", self.id, len(samples), seq)

    def apply_control(self, msg, session: zenoh.Session) -> None:
        if isinstance(msg, wire.SetFormation):
            arena = self.params.arena
            if arena is not None and (abs(msg.xi_x) > arena[1] - arena[0] or abs(msg.xi_y) > arena[3] - arena[2]):
                # no slot that far from a leader inside the arena is inside it: the follower would
                # drive to the fence and stop there
                self.offsets_refused += 1
                if self.offsets_refused == 1:
                    log.warning("follower %d: formation offset (%g, %g) refused: larger than the arena, %g x %g m "
                                "(refused ones are counted, not logged again)", self.id, msg.xi_x, msg.xi_y,
                                arena[1] - arena[0], arena[3] - arena[2])
                return
            self.xi = np.array([msg.xi_x, msg.xi_y])
            log.info("follower %d: new formation offset %s", self.id, self.xi.tolist())
        elif isinstance(msg, wire.SetLink):
            link = self.links.get(msg.peer)
            if link is None:
                # once per peer (a control message may repeat), for the first few peers (made-up ones
                # are no end of them)
                if msg.peer not in self._unknown_peers and len(self._unknown_peers) < UNKNOWN_PEERS_LOGGED:
                    self._unknown_peers.add(msg.peer)
                    log.warning("follower %d has no link from %d to %s", self.id, msg.peer,
                                "restore" if msg.up else "drop")
                return
            if msg.up and (msg.loss, msg.seed) != (link.loss, link.loss_seed):
                with self.lock:
                    if link.loss > 0.0:
                        log.info("follower %d: link from %d lost %d sample(s) at loss %g", self.id, msg.peer,
                                 link.lost, link.loss)
                    link.loss, link.loss_seed, link.lost = msg.loss, msg.seed, 0
                log.info("follower %d: link from %d %s", self.id, msg.peer,
                         f"loses {msg.loss:.0%} of its samples" if msg.loss > 0 else "loses no more samples")
            if msg.up and not link.up:
                with self.lock:
                    link.up = True
                    link.wait_from = 0 if self.prev_seq is None else self.prev_seq + 1
                self._subscribe(session, link)
                log.info("follower %d: link from %d restored", self.id, msg.peer)
            elif not msg.up and link.up:
                # zenoh still delivers the samples it had queued after undeclare() returns: on_link
                # drops them once the link is down (they used to refill the history just cleared)
                with self.lock:
                    link.up = False
                    link.history.clear()
                if link.subscriber is not None:
                    link.subscriber.undeclare()
                    link.subscriber = None
                log.info("follower %d: link from %d dropped (subscription undeclared)", self.id, msg.peer)

    def _subscribe(self, session: zenoh.Session, link: Link) -> None:
        peer = link.peer
        link.subscriber = session.declare_subscriber(link.key, lambda s, p=peer: self.on_link(p, s))

    # -- the process ------------------------------------------------------------------------
    def run(self, session: zenoh.Session, stop: StopFlag) -> None:
        fleet = self.fleet
        pub_est = session.declare_publisher(wire.estimate_key(fleet, self.id), express=True,
                                            congestion_control=zenoh.CongestionControl.DROP)
        pub_cmd = session.declare_publisher(wire.cmd_key(fleet, self.id), express=True,
                                            congestion_control=zenoh.CongestionControl.DROP,
                                            priority=zenoh.Priority.REAL_TIME)
        pub_tel = session.declare_publisher(wire.telemetry_key(fleet, self.id),
                                            congestion_control=zenoh.CongestionControl.DROP)
        presence = Presence(wire.alive_prefix(fleet), self.on_presence)
        subs = [presence.attach(session),
                session.declare_subscriber(wire.frame_key(fleet), self.on_frame),
                session.declare_subscriber(wire.ctl_robot_key(fleet, self.id), self.on_ctl)]
        for link in self.links.values():
            if link.up:
                self._subscribe(session, link)
        token = session.liveliness().declare_token(wire.alive_key(fleet, self.id))
        log.info("follower %d up: neighbours %s, pinned %s, lockstep %s", self.id, self.neighbours, self.pinned,
                 self.lockstep)
        last_seq = -1
        try:
            while not stop:
                with self.lock:
                    self.lock.wait_for(lambda: bool(stop) or self.pending_ctl or
                                       (self.frame is not None and self.frame.seq != last_seq), timeout=0.05)
                    ctl, self.pending_ctl = list(self.pending_ctl.values()), {}
                    frame = self.frame
                for msg in ctl:
                    self.apply_control(msg, session)
                if frame is None or frame.seq == last_seq:
                    self._frame_watchdog(pub_tel, last_seq)
                    continue
                if frame.paused:
                    last_seq = frame.seq
                    continue
                if self.lockstep:
                    with self.lock:
                        self.check_reset(frame)
                        deadline = time.monotonic() + self.lockstep_timeout
                        # (in slices: SIGTERM is seen)
                        while not (ok := self.ready_for(frame.seq) and self.heard_to_join(frame)) and not stop:
                            left = deadline - time.monotonic()
                            if left <= 0:
                                break
                            self.lock.wait(min(left, 0.05))
                    if stop:
                        break
                    if not ok:
                        # (the tick waited for: the last stepped, which a pause or a hold puts
                        # more than one frame back)
                        log.warning("follower %d: lockstep wait for tick %d timed out", self.id,
                                    frame.seq - 1 if self.prev_seq is None else self.prev_seq)
                if not self.started and self._wait_for_peers(frame):
                    last_seq = frame.seq  # a restarted follower waits (bounded) to hear its peers first
                    continue
                with self.lock:
                    estimate, command, telemetry = self.compute(frame)
                # The command first: the mocap's tick waits for it, the neighbours read the estimate
                # at the next frame (a lockstep neighbour waits for it: ready_for).
                pub_cmd.put(wire.encode(command))
                pub_est.put(wire.encode(estimate))
                with self.lock:  # the link states change under zenoh's threads
                    tel = telemetry()
                pub_tel.put(wire.encode(tel))
                last_seq = frame.seq
        finally:
            token.undeclare()
            for s in subs:
                s.undeclare()
            for link in self.links.values():
                if link.subscriber is not None:
                    link.subscriber.undeclare()

    def _frame_watchdog(self, pub_tel, last_seq: int) -> None:
        """No frame for 3 frame periods of wall time: say so in telemetry (once per period).

        No command is sent: none can answer a frame that did not come, and the actuator side
        stops a robot whose last command is older than its own timeout (the mocap does, as a
        Kobuki base does)."""
        if self.frame is None or self.lockstep:
            return
        now = time.monotonic()  # (a step of the wall clock neither fakes nor hides a silence)
        period = max(self.frame_period_wall, 0.005)
        if now - self.frame_recv_at > 3 * period and now - self._last_zero > period:
            self._last_zero = now
            with self.lock:  # the link histories change under zenoh's threads
                tel = self._telemetry(last_seq, self.frame.stamp, time.time(), "no-frames")
            pub_tel.put(wire.encode(tel))


def _extrapolated(msg, t: float) -> tuple[np.ndarray, np.ndarray]:
    """A peer's state moved from its stamp to t along its rates; (5,), (3,)."""
    gap = t - msg.stamp
    est = np.array([msg.x + gap * msg.dx, msg.y + gap * msg.dy, msg.theta + gap * msg.dtheta, msg.v, msg.w])
    return est, np.array([msg.dx, msg.dy, msg.dtheta])


def _link_loss(text: str) -> tuple[int, float, int]:
    """``--link-loss PEER:LOSS:SEED``."""
    try:
        peer, loss, seed = text.split(":")
        out = int(peer), float(loss), int(seed)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not PEER:LOSS:SEED (e.g. 2:0.3:5)") from None
    if not 0.0 <= out[1] <= 1.0 or not 0 <= out[2] <= 2**31:
        raise argparse.ArgumentTypeError(f"{text!r}: LOSS must be in [0, 1] and SEED in [0, 2^31]")
    return out


def add_parser(p: argparse.ArgumentParser) -> None:
    from deploy.argtypes import bounded_float

    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--id", type=int, required=True, help="follower id (1..N)")
    p.add_argument("--lockstep", action="store_true", help="use exactly the samples of the previous tick")
    p.add_argument("--stale-after", type=bounded_float(1e-3, 1e3), default=wire.STALE_AFTER_S, metavar="S",
                   help=f"a neighbour's estimate older than this (sim s) is left out (default {wire.STALE_AFTER_S:g})")
    p.add_argument("--link-down", type=int, action="append", default=[], metavar="PEER",
                   help="start with the link from PEER (0: the leader) dropped, as a SetLink would; repeatable "
                        "(the launcher restarts a follower so during a drop_link fault)")
    p.add_argument("--link-loss", type=_link_loss, action="append", default=[], metavar="PEER:LOSS:SEED",
                   help="start with the link from PEER losing the fraction LOSS of its samples (picked by SEED), "
                        "as a SetLink would; repeatable (the launcher restarts a follower so during a lossy_link fault)")
    p.add_argument("--joining-with", type=int, action="append", default=[], metavar="PEER",
                   help="lockstep: neighbour PEER is (re)started on the same tick as this follower, so it is "
                        "not waited for at the first tick; repeatable (the launcher's restarts say so)")
    add_zenoh_args(p)


def main(args: argparse.Namespace) -> int:
    from agents.core.errors import FormationError
    from deploy.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    if not 1 <= args.id <= scenario.n_followers:
        raise FormationError(f"--id {args.id}: {args.scenario} has followers 1..{scenario.n_followers}")
    check_role(args.credentials, f"follower-{args.id}", "the router lets a robot publish on its own keys only")
    try:
        node = FollowerNode(scenario, args.id, lockstep=args.lockstep, stale_after_s=args.stale_after,
                            links_down=args.link_down, joining_with=args.joining_with,
                            links_lossy={peer: (loss, seed) for peer, loss, seed in args.link_loss})
    except StartOptionError as exc:
        raise FormationError(f"--{exc.option}: {exc}") from None
    run_client(args, node.run)
    return 0
