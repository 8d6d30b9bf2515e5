"""Fault injection: the scenario's fault plan and run-time requests, and the fault report.

The launcher runs a :class:`FaultInjector`. It executes the ``[[faults]]`` of the scenario at
their simulated times and every :class:`agents.wire.FaultRequest` published on the launcher's
control key (``formation fault ...``), and logs each start and end as a
:class:`agents.wire.FaultEvent` on the fault-event key, so a recording holds them.

:func:`fault_report` computes, from a recording, per fault: time to detect, time to recover,
max E during the fault and min distance; the same code serves ``formation run --faults`` and
``formation report``.

Detection (simulated seconds after the fault started, unless noted):

==================  =======================================================================
drop_link i-j       telemetry of i (or j) shows the link "dropped"
drop_leader_link    telemetry of every target shows its leader link (peer 0) "dropped"
lossy_link i-j      telemetry of i (or j) shows the link "lossy"
lossy_leader_link   telemetry of every target shows its leader link "lossy"
kill r              r's liveliness token is gone, seen by the launcher (also in wall ms), and
                    a neighbour's telemetry shows the link from r "stale"
blind r             r's telemetry shows the watchdog "no-pose"
partition r         r's liveliness token is gone (the router noticed the lost lease), and a
                    neighbour's telemetry (of the leader, 0: a pinned follower's) shows the link
                    from r "stale"
partition host H    the first token of a robot behind the cut is gone, or a follower on the
                    near side shows its link from one behind "stale" (back: every robot behind
                    it heard again, but one a kill keeps down)
restart_router      the clients' liveliness tokens are gone
garbage             some follower's telemetry counts more rejected samples
==================  =======================================================================

Recovery: the fault has ended (restored, restarted, healed) and E(t) is back at or below
max(E at the start of the fault, 0.01). A garbage fault's ``rejected_total``: the samples the
followers rejected from its start to 1 s after its end.
"""

from __future__ import annotations

import json
import logging
import math
import sys
import threading
import time
from collections.abc import Collection
from dataclasses import dataclass, field

import msgspec
import numpy as np

from agents import wire
from deploy.scenario import (LEADER_LINK_KINDS, LINK_KINDS, LOSSY_KINDS, Scenario, cut_off_phrase, cutting_kind,
                             link_state)

log = logging.getLogger("formation.faults")

RECOVERED_E = 0.01


# the requests that undo a fault, and the faults each undoes
UNDO_KINDS = {"restore_link": LINK_KINDS, "restore_leader_link": LEADER_LINK_KINDS, "heal": ("partition",)}


def same_link_or_robot(fault_kind: str, robot: int, peer: int, want_robot: int, want_peer: int) -> bool:
    """Whether a fault on (robot, peer) is one an undo request for (want_robot, want_peer) names:
    -1 is any; a link counts either way round, and one end given names every link of that robot."""
    if fault_kind in LINK_KINDS:
        wanted = {x for x in (want_robot, want_peer) if x != -1}
        return wanted <= {robot, peer}
    return (want_robot == -1 or robot == want_robot) and (want_peer == -1 or peer == want_peer)


def unsupported(kind: str, *, netns: bool, world: bool = True) -> str | None:
    """Why a launcher cannot inject fault ``kind`` at all, or None: a partition is a network fault
    and needs ``formation run --netns``; a mocap dropout is made by the simulated world, which a
    ``--no-mocap`` run (``world`` False) does not start."""
    if kind in ("partition", "heal") and not netns:
        return f"{kind} needs `formation run --netns` (a partition is a network fault)" + (
            "" if world else ", which does not go with --no-mocap")
    if kind == "blind" and not world:
        return "blind needs the simulated world (the mocap dropout is made there): not with `formation run --no-mocap`"
    return None


def refusal(scenario, kind: str, robot: int, peer: int, *, netns: bool, world: bool = True,
            host: str = "") -> str | None:
    """Why the launcher cannot carry out fault ``kind`` on this target, or None: :func:`unsupported`,
    or a target the fleet does not have (Scenario.fault_target_problem)."""
    return unsupported(kind, netns=netns, world=world) or scenario.fault_target_problem(kind, robot, peer, host)


def describe(kind: str, robot: int, peer: int, duration: float = 0.0, loss: float = 0.0, host: str = "") -> str:
    """A fault for people: ``drop_link 1-2 for 5 s``, ``kill robot 2``, ``garbage for 2 s``,
    ``lossy_link 1-2 (30 % lost)``, ``partition host h1`` (-1, the wire's "none", never shows)."""
    if host:
        text = f"{kind} host {host}"
    elif kind in (*LINK_KINDS, "restore_link") and robot >= 0 and peer >= 0:
        text = f"{kind} {robot}-{peer}"
    elif kind in (*LINK_KINDS, "restore_link") and max(robot, peer) >= 0:
        text = f"{kind} of robot {max(robot, peer)}"
    else:
        text = kind + (f" robot {robot}" if robot >= 0 else "")
    if kind in LOSSY_KINDS:
        text += f" ({loss * 100:g} % lost)"
    return text + (f" for {duration:g} s" if duration > 0 else "")


def going_on_note(actions: list[Action]) -> str | None:
    """A note naming the faults still going on when the run ended (a partition or a link drop
    asked for with no duration and never undone), or None: said where no fault report lists them
    as running (a run without --faults or --record)."""
    on = [a for a in actions if a.started and not a.ended and a.kind != "restart_router"]
    if not on:
        return None
    names = ", ".join(f"fault {a.index} ({describe(a.kind, a.robot, a.peer, a.duration, a.loss, a.host)})" for a in on)
    healed = " (a partition is healed for the shutdown)" if any(a.kind == "partition" for a in on) else ""
    return f"note: {names} {'was' if len(on) == 1 else 'were'} still going on when the run ended{healed}"


def not_started_note(actions: list[Action], t_end: float) -> str | None:
    """A note naming the faults asked for at run time (``--at`` a time to come, or queued before
    the first frame) that had not started when the run ended, or None: answered "scheduled",
    they were left out of the fault report without a word (a run stopped by Ctrl-C before their
    time; with ``--duration`` a time after its end is refused)."""
    late = [a for a in actions if not a.planned and not a.started and not a.cancelled]
    if not late:
        return None
    names = ", ".join(f"fault {a.index} ({describe(a.kind, a.robot, a.peer, a.duration, a.loss, a.host)}"
                      + (f" at t = {a.at:g} s)" if a.scheduled else ")") for a in late)
    return (f"note: {names} had not started when the run ended (t = {t_end:.2f} s): "
            f"{'it is' if len(late) == 1 else 'they are'} not in the fault report")


def cut_off_of(ev) -> list[int]:
    """The followers a fault's start event says the faults going on leave with no path to the
    leader (its detail's ``cut_off``; [] if none, or not a list of ids)."""
    cut = detail_of(ev).get("cut_off")
    return cut if isinstance(cut, list) and all(isinstance(i, int) and not isinstance(i, bool) for i in cut) else []


def detail_of(ev) -> dict:
    """The JSON object in a fault event's ``detail`` (a FaultEvent or its recorded dict), or {}
    when it is empty or not a JSON object: anyone who may publish events may put anything there,
    and a bad one must not take a report (or a waiting `formation fault`) down."""
    text = ev.get("detail", "") if isinstance(ev, dict) else ev.detail
    try:  # (an integer of more digits than any measurement has is None: a float of it overflows)
        value = json.loads(text, parse_int=lambda s: int(s) if len(s) <= 19 else None) if text else {}
    except (ValueError, RecursionError):  # (RecursionError: nested deeper than the parser goes)
        log.warning("fault event with a detail that is not JSON: %.80r", text)
        return {}
    return value if isinstance(value, dict) else {}


GARBAGE_BURST_S = 1.0  # s of garbage a fault of duration 0 sends (garbage has no undo to end it)
BLIND_FOR_GOOD_S = 1e5  # s of mocap dropout a blind of duration 0 asks for (blind has no undo)
# A fault time is met by a frame stamped this little before it (the mocap's holds use the same).
FAULT_TIME_EPS_S = 1e-9


def _number(x) -> float | None:
    """``x`` if it is a finite number (not a bool), else None: a fault event's detail is any JSON."""
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return None
    try:
        x = float(x)
    except OverflowError:  # (an int beyond a float's range)
        return None
    return x if math.isfinite(x) else None


def timed_duration(kind: str, duration: float) -> float:
    """How long a fault lasts once started, as the launcher ends it and a lockstep world holds
    for its end: its ``duration`` (0: until undone), but a garbage of duration 0 for
    GARBAGE_BURST_S (it has no undo)."""
    return GARBAGE_BURST_S if kind == "garbage" and duration <= 0 else duration


@dataclass
class Action:
    index: int
    kind: str
    at: float  # sim time to start
    duration: float
    robot: int = -1
    peer: int = -1
    loss: float = 0.0  # lossy_link, lossy_leader_link: the fraction of samples lost
    host: str = ""  # partition: a host's uplink (robot -1), of the scenario's [deploy] hosts
    planned: bool = False  # from the scenario's plan (else asked for at run time)
    scheduled: bool = False  # asked for at run time for a simulated time (formation fault --at): timed as the plan's
    started: bool = False
    ended: bool = False
    end_now: bool = False
    start_t: float | None = None
    start_wall: float | None = None
    request: int = 0  # the id of the request that asked for it (0: the plan's); its start event carries it
    undo_request: int = 0  # the id of the request that undoes it (restore_link, ...); its end event carries it
    undone_with: tuple[int, ...] = ()  # the faults that request undoes (this one among them), in its end event
    # a request for a time to come that a lockstep world is to confirm before it is answered
    # "scheduled" (FaultInjector._confirm_holds), and when it came (monotonic s)
    unanswered: object | None = None
    asked_at: float = 0.0
    cancelled: bool = False  # refused after it was taken (the world heard of it too late): never started

    @property
    def end_t(self) -> float | None:
        """When a timed fault is to end: a plan's fault at ``at + duration``, however late its
        start was met, as the plan was checked (Scenario.kill_restart_problem) and as a lockstep
        world holds for it; a request ``duration`` after it started. None: not started, or untimed."""
        duration = timed_duration(self.kind, self.duration)
        if self.start_t is None or duration <= 0:
            return None
        return (self.at if self.planned or self.scheduled else self.start_t) + duration


def last_frame_time(duration: float, dt: float) -> float:
    """The stamp of a run's last frame: its last tick at or before ``--duration``."""
    from mocap_sim.sim import tick_count

    return (tick_count(duration, dt) - 1) * dt


def starts_after_run(at: float, last: float, lockstep: bool) -> bool:
    """Whether a fault at ``at`` comes too late for a run whose last frame is stamped ``last``: a
    lockstep world holds on its last frame for a fault due then, a real-time launcher ends with it
    (it looks at the frames 20 times a second)."""
    return at > last + FAULT_TIME_EPS_S or (not lockstep and at > last - FAULT_TIME_EPS_S)


def late_fault_indices(scenario, duration: float, dt: float, lockstep: bool,
                       kinds: Collection[str] | None = None) -> list[int]:
    """The plan's faults (their indices) that the run ends before; of ``kinds`` only, if given."""
    last = last_frame_time(duration, dt)
    return [k for k, f in enumerate(scenario.spec.faults)
            if starts_after_run(f.at, last, lockstep) and (kinds is None or f.kind in kinds)]


def late_faults(scenario, duration: float, dt: float, lockstep: bool, given: str | None = None,
                kinds: Collection[str] | None = None) -> str | None:
    """A line naming the plan's faults (of ``kinds``, if given) that the run ends before, or None:
    they would be left out without a word (the fault report lists the faults that happened).
    ``given``: where the duration came from, as the line says it (default ``--duration D``)."""
    last = last_frame_time(duration, dt)
    late = [(k, scenario.spec.faults[k].at) for k in late_fault_indices(scenario, duration, dt, lockstep, kinds)]
    if not late:
        return None
    names = ", ".join(f"$.faults[{k}] at {at:g} s" for k, at in late)
    when = "after the run's last frame" if lockstep else "at or after the run's last frame"
    given = given or f"--duration {duration:g}"
    return f"{names} start{'s' if len(late) == 1 else ''} {when} (t = {last:g} s, {given}): not injected"


def _start_due(a: Action, t: float) -> bool:
    """Whether fault ``a`` is to start at sim time t (and has not)."""
    return not a.started and not a.cancelled and t >= a.at - FAULT_TIME_EPS_S  # a plan time on a tick is met on that tick


def _end_due(a: Action, t: float) -> bool:
    """Whether fault ``a`` is to end at sim time t: undone on request, or its duration is over (a
    router restart ends when the clients are back, see poll)."""
    end_t = a.end_t
    return (a.started and not a.ended and a.start_t is not None and a.kind != "restart_router"
            and (a.end_now or (end_t is not None and t >= end_t - FAULT_TIME_EPS_S)))


class FaultInjector:
    """Executes faults for a launcher. ``launcher`` provides: ``fleet``, ``sc`` (scenario),
    ``kill_follower(i)``, ``restart_follower(i)``, ``restart_router(down_s)``, ``partition(i)``,
    ``heal(i)``, ``status`` (with the current sim time ``t`` and ``speed``), ``last_frame_t`` (the
    run's last frame, None: until Ctrl-C) and ``last_frame_met`` (a fault due on it starts)."""

    def __init__(self, launcher, session) -> None:
        self.launcher = launcher
        self.session = session
        self.fleet = launcher.fleet
        self.actions: list[Action] = []
        self.lock = threading.Lock()
        self._restarting: set[int] = set()  # the followers the look going on (re)starts (poll)
        # (at, duration, fault number) of faults requested for a time to come, asked of the world
        # until its frames answer (_confirm_holds) or it is past that time
        self._holds_asked: list[tuple[float, float, int]] = []
        self._pub_lock = threading.Lock()
        self.seq = 0
        self._garbage_threads: list[threading.Thread] = []
        self._closing = False  # close() began: no request is taken, no event published
        self.requested = 0  # faults asked for at run time (formation fault), not in the plan
        self.carried_out = 0  # starts and ends carried out so far (a lockstep hold settles after the last)
        self.pub = session.declare_publisher(wire.fault_event_key(self.fleet))
        for k, f in enumerate(launcher.sc.spec.faults):
            robot = f.robot if f.robot is not None else -1
            peer = -1
            if f.kind in LINK_KINDS:
                robot, peer = f.link
            self.actions.append(Action(k, f.kind, f.at, f.duration, robot, peer, loss=f.loss or 0.0, host=f.host or "",
                                       planned=True))
        self.inbox = wire.Inbox(wire.FaultRequest, log, check_seq=False)
        self.sub = session.declare_subscriber(wire.ctl_launcher_key(self.fleet), self._on_request)

    def _on_request(self, sample) -> None:
        if self._closing:
            return
        msg = self.inbox.accept(str(sample.key_expr), sample.payload.to_bytes())
        if msg is None:
            return
        problem = refusal(self.launcher.sc, msg.kind, msg.robot, msg.peer, netns=self.launcher.netns,
                          world=self.launcher.world, host=msg.host)
        t = self.launcher.status.t
        if problem is None and (msg.kind in LOSSY_KINDS) != (msg.loss > 0):
            problem = (f"{msg.kind} needs a loss > 0 (the fraction of samples lost)" if msg.kind in LOSSY_KINDS
                       else f"{msg.kind} takes no loss")
        if problem is None and msg.at >= 0:
            if msg.kind in UNDO_KINDS:
                problem = f"{msg.kind} undoes a fault going on at once: it takes no start time"
            elif msg.at < t - FAULT_TIME_EPS_S:
                problem = f"its start time t = {msg.at:g} s has passed (t = {t:.3f} s)"
            elif (last := self.launcher.last_frame_t) is not None and starts_after_run(msg.at, last,
                                                                                      self.launcher.last_frame_met):
                # (it was taken, answered "scheduled", and left out of the fault report without a word)
                problem = f"its start time t = {msg.at:g} s is after the run's end (its last frame: t = {last:g} s)"
        if problem is not None:
            self._refuse(msg, problem)
            return
        start = t if msg.at < 0 else msg.at
        with self.lock:  # held from the check to the append: two quick kills cannot both pass
            if msg.kind in ("kill", "restart"):
                running, pending = self._running_once_due_start(msg.robot, start)
                if running == (msg.kind == "restart"):
                    reason = f"follower {msg.robot} is {'already running' if running else 'not running'}"
                    if pending:
                        reason += f" once the {pending} already due has started"
                    self._refuse(msg, reason)
                    return
            if msg.kind in UNDO_KINDS:
                going = [a for a in self.actions if a.kind in UNDO_KINDS[msg.kind] and a.started and not a.ended
                         and (a.host == msg.host if msg.host else (msg.robot == msg.peer == -1 or not a.host)
                              and same_link_or_robot(a.kind, a.robot, a.peer, msg.robot, msg.peer))]
                # (one an earlier undo is ending, at the next look, is its: its end event answers that one)
                undone = [a for a in going if not a.end_now]
                for a in undone:  # (each end event names them all: `formation fault` waits for every one)
                    a.end_now, a.undo_request, a.undone_with = True, msg.request, tuple(u.index for u in undone)
                if not undone:
                    kinds = " or ".join(UNDO_KINDS[msg.kind])
                    reason = (f"the {kinds} of that target {'is' if len(going) == 1 else 'are'} being ended already (by "
                              "an earlier request)" if going else f"no {kinds} of that target is going on")
                    hosts = [a for a in self.actions if a.kind == "partition" and a.host and a.started and not a.ended
                             and msg.robot in self.launcher.sc.robots_on(a.host)] if msg.kind == "heal" else []
                    if hosts and not going:  # (the robot is cut off with its host: a user asked `heal --robot 2`)
                        reason += (f"; robot {msg.robot} is on host {hosts[0].host}, whose partition (fault "
                                   f"{hosts[0].index}) goes on: heal --host {hosts[0].host}")
                    self._refuse(msg, reason)
                return
            action = Action(len(self.actions), msg.kind, start, msg.duration, msg.robot, msg.peer, loss=msg.loss,
                            host=msg.host, scheduled=msg.at >= 0, request=msg.request)
            self.actions.append(action)
            self.requested += 1
            if msg.at >= 0:
                # a lockstep world holds at that time as for the plan's faults, once it has heard
                # of it: answered when its frames list the hold (_confirm_holds), and refused if the
                # world was there first; else (a real-time world, or before the first frame) at once
                self._holds_asked.append(self._hold_of(action))  # (its end held for too)
                if getattr(self.launcher, "holds_for_faults", False) and self.launcher.status.frames > 0:
                    action.unanswered, action.asked_at = msg, time.monotonic()
                else:
                    self._answer(msg, action.index, "scheduled", {"at": msg.at})
            elif self.launcher.status.frames == 0:
                # said at once too: nothing starts before the world's first frame (poll), which
                # comes once every robot is up, seconds after a run starts (`formation fault`
                # waited 3 s for the start and said the launcher had not answered)
                self._answer(msg, action.index, "queued")
        if msg.at >= 0:
            self._ask_holds(t)  # (not under self.lock: it takes it)

    def _running_once_due_start(self, robot: int, when: float | None = None) -> tuple[bool, str | None]:
        """Whether follower ``robot`` will be running once the kills and restarts of it due by
        sim time ``when`` (default: now; poll() carries a request out a little later) have
        started, and the last of those, if any. Called under self.lock."""
        running = self.launcher.follower_running(robot)
        pending = None
        t = self.launcher.status.t
        when = t if when is None else max(when, t)
        later = when > t + FAULT_TIME_EPS_S  # (a request for a time to come: formation fault --at)
        changes = []  # (sim time, start 0 / end 1, index, running after, kind): poll() meets them in this order
        for a in self.actions:
            if a.kind not in ("kill", "restart") or a.robot != robot:
                continue
            if _start_due(a, when):
                changes.append((a.at, 0, a.index, a.kind == "restart", a.kind))
                end = a.at + a.duration if a.kind == "kill" and a.duration > 0 else None
                if later and end is not None and when >= end - FAULT_TIME_EPS_S:
                    changes.append((end, 1, a.index, True, "restart"))  # and ended by then
            elif a.kind == "kill" and _end_due(a, when):
                # a timed kill whose end (a restart) is due
                changes.append((t if a.end_t is None else a.end_t, 1, a.index, True, "restart"))
        if changes:  # the last of them (now: in the order they were asked for, as before)
            _, _, _, running, pending = (sorted(changes) if later else changes)[-1]
        return running, pending

    def _refuse(self, msg: wire.FaultRequest, reason: str) -> None:
        """Log a request not carried out and answer it (``formation fault`` prints the reason)."""
        log.warning("fault request refused: %s: %s",
                    describe(msg.kind, msg.robot, msg.peer, msg.duration, msg.loss, msg.host), reason)
        self._answer(msg, -1, "refused", {"reason": reason})

    def _answer(self, msg: wire.FaultRequest, fault: int, phase: str, detail: dict | None = None) -> None:
        """Answer request ``msg`` before (or instead of) carrying it out: refused, scheduled, queued."""
        if msg.host:  # (the event's robot is -1: the host is in its detail, as in _event)
            detail = dict(detail or {}, host=msg.host)
        self._publish(wire.FaultEvent(
            version=wire.PROTOCOL_VERSION, seq=0, stamp=self.launcher.status.t, wall=time.time(), fault=fault,
            kind=msg.kind, phase=phase, robot=msg.robot, peer=msg.peer, detail=json.dumps(detail) if detail else "",
            request=msg.request))

    def close(self) -> None:
        """Stop taking requests and wait (bounded) for garbage still being sent: the session
        closes after this, and a put on a closed session raises. A request still waiting for
        the world's word is answered (it went unanswered when the run ended within CONFIRM_WAIT_S)."""
        with self.lock:
            waiting = [(a.unanswered, a) for a in self.actions if a.unanswered is not None]
            for msg, a in waiting:
                a.unanswered, a.cancelled = None, True
                self.requested -= 1
        for msg, a in waiting:
            self._refuse(msg, f"the run ended before the world said it holds at t = {a.at:g} s")
        with self._pub_lock:  # (a request zenoh still delivers after the undeclare is dropped)
            self._closing = True
        self.sub.undeclare()
        for thread in self._garbage_threads:
            thread.join(timeout=2.0)
        with self._pub_lock:
            self.pub.undeclare()

    def poll(self) -> None:
        """Start and end what is due (called by the launcher several times per second), in the
        order they were due: an end planned before a start that this look also finds due comes
        first (a kill ending at 9 s restarts its follower before a kill at 9.02 s), and at one
        time starts come before ends, as Scenario.kill_restart_problem checks a plan."""
        self._ask_holds(self.launcher.status.t)
        if self.launcher.status.frames == 0:
            return  # no world yet (t reads 0 before the first frame): a fault at 0 would do nothing
        t = self._confirm_holds()
        with self.lock:
            due = [(a.at, 0, a) for a in self.actions if _start_due(a, t) and a.unanswered is None]
            due += [(t if a.end_now or a.end_t is None else a.end_t, 1, a) for a in self.actions if _end_due(a, t)]
            # the followers this look (re)starts: a lockstep world holds this one tick for them all
            self._restarting = {a.robot for _, phase, a in due if (a.kind, phase) in (("restart", 0), ("kill", 1))}
        for _, phase, a in sorted(due, key=lambda d: (d[0], d[1], d[2].index)):
            if phase == 0:
                self._start_action(a, t)
            else:
                self._end_action(a)
        for a in self.actions:
            if a.kind == "restart_router" and a.started and not a.ended and "up_wall" in self.launcher.router_times:
                # the robots, and the simulated world's token (under --no-mocap not the bridge's: `formation
                # bridge` holds the mocap's token, a lab's own bridge need not)
                # (not a robot that a fault keeps down: a follower killed, a robot cut off in a partition)
                cut = self.partitioned()
                expected = {str(r) for r in range(self.launcher.sc.n_followers + 1)
                            if r not in cut and (r == wire.LEADER_ID or self.launcher.follower_running(r))} | (
                    {"mocap"} if self.launcher.world else set())
                back = expected <= set(self.launcher.status.alive)
                if back or time.time() - self.launcher.router_times["up_wall"] > 10.0:
                    a.ended = True
                    detail = dict(self.launcher.router_times, all_back_wall=time.time() if back else None)
                    self._event(a, "end", self.launcher.status.t, detail)

    CONFIRM_WAIT_S = 1.0  # wall s a request for a time to come waits for a lockstep world's frames to list its hold

    def _confirm_holds(self) -> float:
        """Answer the requests for a time to come that wait for a lockstep world, by what its
        newest frame says of the hold at their time: "scheduled" once it lists the hold
        (MocapFrame.holds), refused if it heard of it too late (MocapFrame.holds_late: it was at
        that time or past it, and a fault started on whatever tick the launcher met it would make
        another run each time); "scheduled" after CONFIRM_WAIT_S without a word from the world
        (it starts when the launcher sees it due, as before worlds answered). Returns the
        simulated time of that frame."""
        status = self.launcher.status
        with status.lock:  # (t and the lists of one frame)
            t, holds, late = status.t, status.holds, status.holds_late
        now = time.monotonic()
        answers = []
        with self.lock:
            for a in self.actions:
                if (msg := a.unanswered) is None:
                    continue
                world_said = True
                if any(abs(h - a.at) <= FAULT_TIME_EPS_S for h in holds):
                    answers.append((msg, a, "scheduled", {"at": a.at}))
                elif any(abs(h - a.at) <= FAULT_TIME_EPS_S for h in late):
                    a.cancelled = True
                    self.requested -= 1  # (refused: no fault injected)
                    answers.append((msg, a, "refused", {"reason": (
                        f"the lockstep world was at t = {a.at:g} s or past it when it heard of it (t = {t:.3f} s "
                        "now), too late to hold there: ask for a later time")}))
                elif now - a.asked_at > self.CONFIRM_WAIT_S:
                    log.warning("fault %d: the world has not said it holds at t = %g s after %.0f s: scheduled, it "
                                "may start on a later tick", a.index, a.at, self.CONFIRM_WAIT_S)
                    answers.append((msg, a, "scheduled", {"at": a.at, "unconfirmed": True}))
                    world_said = False
                else:
                    continue
                a.unanswered = None
                if world_said:
                    # the world has said: asked again, a hold taken and released (a paused world
                    # stays at its time) would be listed late, and the frames' late list stood
                    # for the next request at that time, refused in a race with the world's yes
                    self._holds_asked = [h for h in self._holds_asked if h != self._hold_of(a)]
        for msg, a, phase, detail in answers:
            if phase == "refused":
                self._refuse(msg, detail["reason"])
            else:
                self._answer(msg, a.index, phase, detail)
        return t

    def awaits_world_at(self, t: float) -> bool:
        """Whether a request for time ``t`` waits for the world to say it holds there: a lockstep
        world holding at t takes it into that hold, and is not to be released before the launcher
        has seen that and started it (released on the hold's own timer, the world dropped t from
        its list, and the fault started late, on whatever tick, once CONFIRM_WAIT_S had passed)."""
        with self.lock:
            return any(a.unanswered is not None and abs(a.at - t) <= FAULT_TIME_EPS_S for a in self.actions)

    def _ask_holds(self, t: float) -> None:
        """Ask the world (again) to hold at the times of faults requested for a time to come, at
        every look until it is there: a put before the mocap has subscribed (a request made as
        the run starts) reaches nobody, and the mocap takes each (fault, at, duration) once."""
        with self.lock:
            # (one for the time the world is at too: a world holding there takes it, else it says too late)
            self._holds_asked = [h for h in self._holds_asked if h[0] >= t - FAULT_TIME_EPS_S]
            asked = list(self._holds_asked)
        for at, d, index in asked:
            self.session.put(wire.ctl_mocap_key(self.fleet), wire.encode(wire.WorldControl(
                version=wire.PROTOCOL_VERSION, action="hold_at", at=at, duration=d, fault=index + 1)))

    @staticmethod
    def _hold_of(a: "Action") -> tuple[float, float, int]:
        """What the world is asked to hold for fault ``a``: its time, how long (its end is held
        for too) and its number."""
        return (a.at, timed_duration(a.kind, a.duration), a.index)

    def going_on(self, kind: str) -> bool:
        """Whether a fault of ``kind`` has started and not ended."""
        return any(a.kind == kind and a.started and not a.ended for a in self.actions)

    def partitioned(self) -> set[int]:
        """The robots a partition going on cuts off from the launcher (their tokens go with the
        lease): a robot's own, and those behind a host's (Scenario.unseen_behind)."""
        out = set()
        for a in self.actions:
            if a.kind == "partition" and a.started and not a.ended:
                out |= set(self.launcher.sc.unseen_behind(a.host)) if a.host else {a.robot}
        return out

    def partitioned_nodes(self) -> set[tuple[int, str]]:
        """What the partitions going on cut: (robot, "") of a robot's, (-1, host) of a host's."""
        return {(a.robot, a.host) for a in self.actions if a.kind == "partition" and a.started and not a.ended}

    def _start_action(self, a: Action, t: float) -> None:
        with self.lock:  # a request's check (_on_request) sees a fault either due or done, never halfway
            self.carried_out += 1
            a.started = True
            a.start_t = t
            a.start_wall = time.time()
            detail = {"loss": a.loss} if a.kind in LOSSY_KINDS else {}
            if (duration := timed_duration(a.kind, a.duration)) > 0:
                detail["duration"] = duration  # (a report of a recording cut short mid-fault reads it)
            if cutting_kind(a.kind, a.loss) in Scenario.CUT_OFF_KINDS and (cut := self._cut_off()):
                detail["cut_off"] = cut  # (`formation fault` says so, and the start line below; the plan's were
                # warned of before the run too)
            self._event(a, "start", t, detail or None)
            try:
                self._start(a)
            except Exception as exc:  # noqa: BLE001 - a failed fault is reported, the run goes on
                log.error("fault %d (%s) failed to start: %s", a.index, a.kind, exc)
                return
            if a.kind == "restart":
                # A restart is done once started, and it ends the kill that had stopped its
                # follower (else both rows of the fault report would read "running" to the end
                # of the run, with the max E of all of it).
                for kill in self.actions:
                    if kill.kind == "kill" and kill.robot == a.robot and kill.started and not kill.ended:
                        kill.ended = True
                        self._event(kill, "end", t)
                a.ended = True
                self._event(a, "end", t)

    def _cut_off(self) -> list[int]:
        """The running followers the faults going on leave with no path to the leader. Called
        under self.lock."""
        return self.launcher.sc.cut_off_by([(cutting_kind(a.kind, a.loss), a.robot, a.peer, a.host)
                                            for a in self.actions if a.started and not a.ended])

    def _end_action(self, a: Action) -> None:
        with self.lock:  # (a timed kill ends by a restart: as for the starts)
            if a.ended:  # (a restart started in this same look has ended it)
                return
            self.carried_out += 1
            a.ended = True
            try:
                self._end(a)
            except Exception as exc:  # noqa: BLE001
                log.error("fault %d (%s) failed to end: %s", a.index, a.kind, exc)
            self._event(a, "end", self.launcher.status.t)

    def _event(self, a: Action, phase: str, t: float, detail: dict | None = None) -> None:
        """A fault's start or end: its start answers the request that asked for it, an end the
        request that undid it (naming every fault that request undoes), if any."""
        request = a.request if phase == "start" else a.undo_request
        if phase == "end" and a.undo_request:
            detail = dict(detail or {}, undone=list(a.undone_with))
        if a.host:  # (the event's robot is -1: the host is in its detail)
            detail = dict(detail or {}, host=a.host)
        self._publish(wire.FaultEvent(version=wire.PROTOCOL_VERSION, seq=0, stamp=t, wall=time.time(), fault=a.index,
                                      kind=a.kind, phase=phase, robot=a.robot, peer=a.peer,
                                      detail=json.dumps(detail) if detail else "", request=request))
        # (a line of the run's, at any log level; it was a WARNING log record, and "fault 0 end:
        # drop_link 1-2 for 5 s at t = 13.42 s" read as a new fault of 5 s starting then)
        what = describe(a.kind, a.robot, a.peer, a.duration, a.loss, a.host)
        below = getattr(self.launcher, "line_break", lambda: "")()  # (below a terminal's status line)
        cut = (detail or {}).get("cut_off") if phase == "start" else None
        print(below + (f"fault {a.index} started at t = {t:.2f} s: {what}" + (f"; it leaves {cut_off_phrase(cut)}"
                                                                             if cut else "")
                       if phase == "start" else f"fault {a.index} ended at t = {t:.2f} s (it was {what})"),
              file=sys.stderr, flush=True)

    def _publish(self, msg: wire.FaultEvent) -> None:
        """Number and put an event (from the launcher's loop and from zenoh's callback threads)."""
        with self._pub_lock:
            if self._closing:  # an answer to a request that came as the run ended: nobody to tell
                return
            self.seq += 1
            self.pub.put(wire.encode(msgspec.structs.replace(msg, seq=self.seq)))

    def world_control(self, action: str, hold: int = -1) -> None:
        """A WorldControl to the mocap (the launcher releases a hold of a lockstep run with it)."""
        self.session.put(wire.ctl_mocap_key(self.fleet),
                         wire.encode(wire.WorldControl(version=wire.PROTOCOL_VERSION, action=action, hold=hold)))

    def _directions(self, a: Action) -> list[tuple[int, int]]:
        """The incoming links (follower, peer; peer 0 the leader) a link fault acts on."""
        return self.launcher.sc.link_directions(a.kind, a.robot, a.peer)

    def _link_states(self, robot: int) -> dict[int, tuple[bool, float, int]]:
        """The links into follower ``robot`` that faults going on act on: peer -> (up, loss,
        seed), deploy.scenario.link_state of them. Called under self.lock."""
        acting: dict[int, list] = {}
        for a in self.actions:
            if a.started and not a.ended:
                for r, peer in self._directions(a):
                    if r == robot:
                        acting.setdefault(peer, []).append((a.kind, a.loss, a.index))
        return {peer: link_state(faults) for peer, faults in acting.items()}

    def _send_link(self, robot: int, peer: int) -> bool:
        """Tell follower ``robot`` the state the faults going on give its link from ``peer``
        (none: up, nothing lost), and return whether that is up. Two overlapping drops of a link:
        the first to end leaves it dropped under the other (it used to restore it, and the report
        showed the other running)."""
        up, loss, seed = self._link_states(robot).get(peer, (True, 0.0, 0))
        self.session.put(wire.ctl_robot_key(self.fleet, robot), wire.encode(
            wire.SetLink(version=wire.PROTOCOL_VERSION, peer=peer, up=up, loss=loss, seed=seed)))
        return up

    def _restart(self, robot: int) -> None:
        """Start a follower again with the links faults going on have dropped still down, and the
        lossy ones lossy (a new process had them all up: the fault acted on one side only), and
        told which of its neighbours this same look restarts (in lockstep they must not wait for
        each other)."""
        others = sorted(set(self.launcher.sc.graph.neighbours(robot)) & self._restarting)
        states = self._link_states(robot)
        down = sorted(peer for peer, (up, _, _) in states.items() if not up)
        lossy = {peer: (loss, seed) for peer, (up, loss, seed) in sorted(states.items()) if up and loss > 0}
        self.launcher.restart_follower(robot, down, others, lossy)

    def _start(self, a: Action) -> None:
        L = self.launcher
        if a.kind in LINK_KINDS or a.kind in LEADER_LINK_KINDS:
            for robot, peer in self._directions(a):
                self._send_link(robot, peer)
        elif a.kind == "kill":
            L.kill_follower(a.robot)
        elif a.kind == "restart":
            self._restart(a.robot)
        elif a.kind == "blind":
            self.session.put(wire.ctl_mocap_key(self.fleet), wire.encode(wire.BodyDropout(
                version=wire.PROTOCOL_VERSION, body=a.robot, duration=a.duration if a.duration > 0 else BLIND_FOR_GOOD_S)))
        elif a.kind == "partition" and a.host:
            L.partition_host(a.host)
        elif a.kind == "partition":
            L.partition(a.robot)
        elif a.kind == "restart_router":
            L.restart_router(max(a.duration, 0.0) / L.args.speed)
        elif a.kind == "garbage":
            thread = threading.Thread(target=self._garbage, args=(a,), daemon=True)
            self._garbage_threads.append(thread)
            thread.start()
        else:
            log.error("fault kind %s cannot be started", a.kind)

    def _end(self, a: Action) -> None:
        L = self.launcher
        if a.kind in LINK_KINDS or a.kind in LEADER_LINK_KINDS:
            for robot, peer in self._directions(a):
                if not self._send_link(robot, peer):
                    log.info("fault %d ends: link %d -> %d stays dropped (another fault drops it)", a.index, peer, robot)
        elif a.kind == "kill":
            self._restart(a.robot)
        elif a.kind == "partition":
            if (a.robot, a.host) in self.partitioned_nodes():  # (a is ended already) another partition of it goes on
                log.info("fault %d ends: %s stays cut off (another partition goes on)", a.index,
                         f"host {a.host}" if a.host else f"robot {a.robot}")
            elif a.host:
                L.heal_host(a.host)
            else:
                L.heal(a.robot)
        # blind ends by itself in the mocap; a router restart ends when the router is back

    def _garbage(self, a: Action) -> None:
        """Random bytes and ill-formed messages on every key of the fleet."""
        rng = np.random.default_rng(a.index)
        keys = garbage_keys(self.fleet, self.launcher.sc.n_followers)
        payloads = garbage_payloads(rng)
        t_end = self.launcher.status.t + timed_duration(a.kind, a.duration)
        import zenoh

        try:
            while self.launcher.status.t < t_end and not self.launcher.stop and not self._closing:
                for key in keys:
                    for p in payloads:
                        self.session.put(key, p)
                time.sleep(0.1)
        except zenoh.ZError as exc:  # the run ended under it (close() waits, but only so long)
            log.info("garbage fault %d stopped: %s", a.index, exc)


def garbage_keys(fleet: str, n: int) -> list[str]:
    keys = [wire.frame_key(fleet), wire.leader_key(fleet), wire.ctl_mocap_key(fleet)]
    for r in range(n + 1):
        keys += [wire.cmd_key(fleet, r)]
    for i in range(1, n + 1):
        keys += [wire.estimate_key(fleet, i), wire.telemetry_key(fleet, i), wire.ctl_robot_key(fleet, i)]
    return keys


def garbage_payloads(rng: np.random.Generator) -> list[bytes]:
    """Payloads every receiver must reject: random bytes, wrong types, NaN/inf, huge values, wrong
    versions, a spoofed sender."""
    import msgspec

    V = wire.PROTOCOL_VERSION
    nan, inf = float("nan"), float("inf")
    est = dict(version=V, sender=1, seq=10**9, stamp=1.0, wall=0.0, x=0.0, y=0.0, theta=0.0, v=0.0, w=0.0,
               dx=0.0, dy=0.0, dtheta=0.0)
    return [
        rng.bytes(48), b"", b"\xc1", msgspec.msgpack.encode({"a": 1}), msgspec.msgpack.encode(["frame", "x"]),
        wire.encode(wire.MocapFrame(version=V, seq=10**9, stamp=nan, wall=0.0, bodies=[])),
        wire.encode(wire.MocapFrame(version=V + 1, seq=10**9, stamp=1.0, wall=0.0, bodies=[])),
        wire.encode(wire.MocapFrame(version=V, seq=10**9, stamp=1.0, wall=0.0,
                                    bodies=[wire.Body(id=1, kind=0, x=1e300, y=0.0, theta=0.0, valid=True)])),
        wire.encode(wire.Estimate(**{**est, "x": nan})),
        wire.encode(wire.Estimate(**{**est, "v": inf})),
        wire.encode(wire.Estimate(**{**est, "version": V + 5})),
        wire.encode(wire.LeaderState(**{**est, "sender": 0, "y": 1e200})),
        wire.encode(wire.Command(version=V, sender=1, seq=10**9, stamp=0.0, wall=0.0, v=nan, w=0.0, frame_wall=0.0)),
        wire.encode(wire.SetFormation(version=V, xi_x=inf, xi_y=0.0)),
        wire.encode(wire.WorldControl(version=V + 1, action="reset")),
        wire.encode(wire.BodyDropout(version=V, body=1, duration=nan)),
    ]


# -- the report ---------------------------------------------------------------------------------

@dataclass
class FaultRecord:
    index: int
    kind: str
    robot: int
    peer: int
    start: float
    end: float | None = None
    start_wall: float = 0.0
    end_wall: float | None = None
    extra: dict = field(default_factory=dict)


def fault_report(topics: dict, scenario, E: np.ndarray, min_dist: np.ndarray, t: np.ndarray,
                 frames: list[dict]) -> list[dict]:
    """:func:`report_faults` of a recording's messages by topic, [(log_time_ns, obj)]
    (mocap_sim.recording.load_recording); ``frames``: the recorded frames (their ``wall`` and
    ``stamp``). Of telemetry only ``stamp``, ``links``, ``watchdog`` and ``rejected`` are read."""
    from mocap_sim.streams import TelemetryStream

    fleet = scenario.spec.fleet
    telemetry = {}
    for i in range(1, scenario.n_followers + 1):
        stream = TelemetryStream()
        for log_time, m in topics.get(wire.telemetry_key(fleet, i), []):
            stream.add(log_time, {"seq": 0, "gain_min": 0.0, "gain_max": 0.0, **m})
        telemetry[i] = stream.finish()
    return report_faults(topics.get(wire.fault_event_key(fleet), []),
                         topics.get(f"{wire.fleet_prefix(fleet)}/alive", []), telemetry, scenario, E, min_dist, t,
                         np.array([f["wall"] for f in frames]), np.array([f["stamp"] for f in frames]))


GARBAGE_COUNT_AFTER_S = 1.0  # a garbage fault's rejected samples are counted until this long after its end
# a token going this long (wall s) after a partition's heal is still the partition's: the lease (1
# s, agents.transport.LEASE_MS) is checked once per lease, so it runs out 1-2 s after the cut
PARTITION_GONE_AFTER_S = 2.0


def counter_growth(values: np.ndarray, boots: np.ndarray | None = None) -> np.ndarray:
    """How much a per-process counter (a follower's telemetry ``rejected``) grew at each of its
    messages since the one before. A message of another process than the one before (its
    ``boot`` differs, both known) starts counting from 0, so all of its value is growth (the
    first message's value too); so is a value lower than the one before (a process started
    again, told by its count alone: telemetry without ``boot``, or a restart the boot ids miss).
    By the count alone, a restarted process whose first count is at least its predecessor's
    last would read as having grown by the difference only."""
    values = np.asarray(values)
    if values.dtype != object:  # (object: Python ints beyond int64, as a recording may hold)
        values = values.astype(np.int64, copy=False)
    if not values.size:
        return values
    d = np.diff(values)
    restarted = d < 0
    if boots is not None:
        boots = np.asarray(boots, dtype=np.int64)
        restarted |= (boots[1:] != boots[:-1]) & (boots[1:] != 0) & (boots[:-1] != 0)
    return np.concatenate((values[:1], np.where(restarted, values[1:], d)))


def report_faults(events: list[tuple[int, dict]], alive_log: list[tuple[int, dict]], telemetry: dict, scenario,
                  E: np.ndarray, min_dist: np.ndarray, t: np.ndarray, walls: np.ndarray,
                  stamps: np.ndarray) -> list[dict]:
    """Per fault of a recording: detection, recovery, max E and min distance.

    Args:
        events: the recorded fault events, [(log_time_ns, obj)] in log time order.
        alive_log: the recorder's liveliness log, [(log_time_ns, {"name", "alive"})].
        telemetry: follower id -> its telemetry (mocap_sim.streams.TelemetryStream, log time
            order), for every follower of the scenario (None: none recorded).
        scenario: the run's scenario.
        E, min_dist, t: per-frame series of the run.
        walls, stamps: the frames' wall clocks and stamps (wall <-> sim time).
    """
    from mocap_sim.streams import TelemetryStream

    faults: dict[int, FaultRecord] = {}
    for _, ev in events:
        if ev["phase"] in ("refused", "scheduled", "queued"):  # not carried out, or not yet: no fault (yet)
            continue
        rec = faults.setdefault(ev["fault"], FaultRecord(ev["fault"], ev["kind"], ev["robot"], ev["peer"], ev["stamp"],
                                                         start_wall=ev["wall"]))
        if ev["phase"] == "start":
            rec.start, rec.start_wall = ev["stamp"], ev["wall"]
            if ev.get("detail"):  # (a lossy fault's loss)
                rec.extra.update(detail_of(ev))
        else:
            rec.end, rec.end_wall = ev["stamp"], ev["wall"]
            if ev.get("detail"):
                rec.extra.update(detail_of(ev))
    none = TelemetryStream().finish()
    tel = {i: s if s is not None else none for i, s in telemetry.items()}
    # tokens that came or went after the run's last frame are none of its events: sim_of_wall
    # would pin them to the last frame's time (a follower restarted at 26 s of a 35 s run, whose
    # process came up only after the world had stopped, read "back after 8.94 s")
    last_wall = float(walls[-1]) if walls.size else float("inf")
    # (a recording written otherwise may hold anything on the liveliness log's topic: what is not
    # {"name": str, "alive": bool} is left out)
    alive = [(ns / 1e9, m["name"], m["alive"]) for ns, m in alive_log
             if isinstance(m, dict) and isinstance(m.get("name"), str) and isinstance(m.get("alive"), bool)
             and ns / 1e9 <= last_wall]

    def sim_of_wall(w: float) -> float:
        return float(np.interp(w, walls, stamps)) if walls.size else float("nan")

    def token_back(robot: int, after_wall: float) -> float | None:
        """The wall time robot's liveliness token came up after ``after_wall``, or None."""
        return next((w for w, name, up in alive if name == str(robot) and up and w > after_wall), None)

    def host_of_record(rec: FaultRecord) -> str | None:
        """The host a partition cut (its start event's detail), if it is one of the scenario's."""
        host = rec.extra.get("host")
        return host if rec.kind == "partition" and isinstance(host, str) and host in scenario.spec.deploy.hosts else None

    def robots_of(rec: FaultRecord) -> list[int]:
        """The robots whose tokens a fault takes away: its robot, or those behind a host's cut (but
        one a kill keeps down at some time of it: its absence after the heal is the kill's)."""
        host = host_of_record(rec)
        if host is None:
            return [rec.robot]
        end = rec.end_wall if rec.end_wall is not None else last_wall
        killed = {k.robot for k in faults.values() if k.kind == "kill" and k.start_wall <= end
                  and (k.end_wall is None or k.end_wall >= rec.start_wall)}
        return [r for r in scenario.unseen_behind(host) if r not in killed]

    def came_back(rec: FaultRecord) -> bool:
        """Whether a killed, partitioned or restarted follower was up again before the run's last
        frame: its token came up after it last went during the fault (a partition shorter than
        the lease takes no token away), or, for a restart, after the restart began; for a host's
        partition, every robot behind it."""
        if rec.kind == "restart":
            return token_back(rec.robot, rec.start_wall - 1e-3) is not None
        for robot in robots_of(rec):
            went = went_during(rec, robot)
            if went and token_back(robot, went[-1]) is None:
                return False
        return True

    def went_end(rec: FaultRecord) -> float:
        """Until when (wall) a token going is fault ``rec``'s: its end (the run's last frame if it
        runs on), and for a partition PARTITION_GONE_AFTER_S more (its tokens go with the lease,
        which may run out after a short partition's heal: such a token was reported gone, its
        return not looked for, and the fault neither back nor never back)."""
        end = rec.end_wall if rec.end_wall is not None else last_wall
        return min(end + PARTITION_GONE_AFTER_S, last_wall) if rec.kind == "partition" else end

    def went_during(rec: FaultRecord, robot: int | None = None) -> list[float]:
        """The wall times robot's token went while fault ``rec`` lasted (see went_end)."""
        robot = rec.robot if robot is None else robot
        end = went_end(rec)
        return [w for w, name, up in alive if name == str(robot) and not up and rec.start_wall - 1e-3 <= w <= end]

    def first(s: TelemetryStream, cond: np.ndarray, after: float, onset: bool = False) -> float | None:
        """The first stamp of telemetry ``s`` from ``after`` on where cond (per message) holds;
        with ``onset``, where it starts to hold: a state already holding before it (a link stale
        since a partition, when the robot is then killed) is no sign."""
        stamp = s.column("stamp")
        cond = np.asarray(cond, dtype=bool)
        sign = cond & ~np.r_[False, cond[:-1]] if onset else cond
        at = np.flatnonzero(sign & (stamp >= after - 1e-9))
        return float(stamp[at[0]]) if at.size else None

    def of(i: int) -> TelemetryStream:
        return tel.get(i, none)

    out = []
    graph = scenario.graph
    for rec in sorted(faults.values(), key=lambda r: r.index):
        detect = None
        extra: dict = {}
        effect_end = None  # a later end of the window of its max E and min distance (a kill's return)
        shown = ("lossy",) if rec.kind in LOSSY_KINDS else ("dropped",)  # what telemetry shows of a link fault
        if rec.kind in LOSSY_KINDS and (loss := _number(rec.extra.get("loss"))) is not None and 0 < loss <= 1:
            extra["loss"] = loss
        if rec.kind in LINK_KINDS:
            detect = first(of(rec.robot), of(rec.robot).link_is(rec.peer, shown), rec.start)
        elif rec.kind in LEADER_LINK_KINDS:
            targets = [rec.robot] if rec.robot > 0 else [i for i in tel if 1 <= i <= scenario.n_followers
                                                          and graph.is_pinned(i)]
            times = [first(of(i), of(i).link_is(wire.LEADER_ID, shown), rec.start) for i in targets]
            detect = None if None in times else max(times)
        elif (host := host_of_record(rec)) is not None:
            extra["host"] = host
            robots = robots_of(rec)
            behind = {str(r) for r in robots}
            gone = [w for w, name, up in alive if name in behind and not up and rec.start_wall - 1e-3 <= w <= went_end(rec)]
            if gone:  # (the first robot the recorder no longer hears)
                extra["liveliness_gone_ms"] = round((gone[0] - rec.start_wall) * 1e3, 1)
                detect = max(rec.start, sim_of_wall(gone[0]))
            # or a follower on this side whose link from one behind it went stale (the leader's too)
            seen = [j for j in range(1, scenario.n_followers + 1) if str(j) not in behind]
            stale = [s for j in seen for k in graph.neighbours(j) + ([wire.LEADER_ID] if graph.is_pinned(j) else [])
                     if str(k) in behind and (s := first(of(j), of(j).link_is(k, ("stale", "missing")), rec.start,
                                                          onset=True)) is not None]
            if stale:
                extra["neighbour_stale_after_s"] = round(min(stale) - rec.start, 3)
                detect = min(stale) if detect is None else min(detect, min(stale))
            # back: every robot whose token went heard again (the last of them)
            backs = [token_back(r, went[-1]) for r in robots if (went := went_during(rec, r))]
            if backs and None not in backs:
                back = max(backs)  # type: ignore[type-var]
                extra["back_after_s"] = round(sim_of_wall(back) - rec.start, 3)
                effect_end = sim_of_wall(back)
        elif rec.kind in ("kill", "partition"):
            gone = [w for w, name, up in alive if name == str(rec.robot) and not up
                    and rec.start_wall - 1e-3 <= w <= went_end(rec)]
            if gone:
                extra["liveliness_gone_ms"] = round((gone[0] - rec.start_wall) * 1e3, 1)
                detect = max(rec.start, sim_of_wall(gone[0]))  # (a lockstep hold: interpolated before it)
            # who hears it: its neighbours, the pinned followers for the leader (none for an event of
            # a robot the fleet lacks: a file written otherwise)
            hearers = (graph.neighbours(rec.robot) if 1 <= rec.robot <= scenario.n_followers else
                       [i for i in range(1, scenario.n_followers + 1) if graph.is_pinned(i)]
                       if rec.robot == wire.LEADER_ID else [])
            stale = [first(of(j), of(j).link_is(rec.robot, ("stale", "missing")), rec.start, onset=True)
                     for j in hearers]
            stale = [s for s in stale if s is not None]
            if stale:
                extra["neighbour_stale_after_s"] = round(min(stale) - rec.start, 3)
                detect = min(stale) if detect is None else min(detect, min(stale))
            # back: its token up again after it last went during the fault (a partition shorter
            # than the lease takes none away, and a later kill's restart is no return of it)
            went = went_during(rec)
            back = token_back(rec.robot, went[-1]) if went else None
            if back is not None:
                extra["back_after_s"] = round(sim_of_wall(back) - rec.start, 3)
                # it lasts, for E, until its follower is back (window_figures takes the later of the
                # two): a new process takes a second to start, and E went on growing (its max was 44 % low)
                effect_end = sim_of_wall(back)
        elif rec.kind == "restart":  # "detected" when its liveliness token is back
            back = token_back(rec.robot, rec.start_wall - 1e-3)
            if back is not None:
                detect = max(rec.start, sim_of_wall(back))
                extra["back_after_s"] = round(detect - rec.start, 3)
        elif rec.kind == "blind":
            detect = first(of(rec.robot), of(rec.robot).no_pose, rec.start) if rec.robot > 0 else None
        elif rec.kind == "restart_router":
            # (the launcher's wall clocks in the event's detail; anything else there is left out)
            killed = _number(rec.extra.get("killed_wall"))
            killed = rec.start_wall if killed is None else killed
            gone = [w for w, name, up in alive if not up and w >= killed]  # (killed: stamped before the SIGKILL)
            if gone:  # (in simulated seconds, as every figure: at --speed 2 a wall second is two)
                detect = max(rec.start, sim_of_wall(gone[0]))
                extra["clients_gone_ms"] = round(max(0.0, gone[0] - killed) * 1e3, 1)
            up_wall, all_back = _number(rec.extra.get("up_wall")), _number(rec.extra.get("all_back_wall"))
            if all_back and up_wall:
                extra["router_down_s"] = round(up_wall - killed, 3)
                extra["reconnected_after_s_wall"] = round(all_back - up_wall, 3)
        elif rec.kind == "garbage":
            # A follower's `rejected` counts since its process started: a restarted one counts
            # from 0 again, so the growth of the counter message by message, not its values, says
            # when garbage came (against the most before the start, a restarted follower's never
            # rose above its first process's: a garbage after restarts went undetected, and the
            # total, the sum of the counters' maxima over the run, left it out).
            until = (rec.end if rec.end is not None else math.inf) + GARBAGE_COUNT_AFTER_S
            times, total = [], 0
            for s in tel.values():
                grew = counter_growth(s.rejected, s.boot)
                stamp = s.column("stamp")
                if (at := first(s, grew > 0, rec.start)) is not None and at <= until:  # (as the total counts)
                    times.append(at)
                total += int(grew[(stamp >= rec.start - 1e-9) & (stamp <= until)].sum())
            detect = min(times) if times else None
            extra["rejected_total"] = total
        never_back = rec.kind in ("kill", "partition", "restart") and rec.end is not None and not came_back(rec)
        if never_back:  # (a follower that never came back has not recovered, though E may stay low a while)
            extra["never_back"] = True
            # how long the run went on after the fault's end: "never back" of a fault healed just
            # before the end read as a failure (a user's trial)
            if stamps.size:
                extra["run_after_end_s"] = round(max(0.0, float(stamps[-1]) - rec.end), 3)
        out.append({
            # the wire's -1 ("none": the fleet, no peer) is null here, as a reader of faults.json expects
            "fault": rec.index, "kind": rec.kind, "robot": rec.robot if rec.robot >= 0 else None,
            "peer": rec.peer if rec.peer >= 0 else None,
            "start_s": round(rec.start, 3), "end_s": None if rec.end is None else round(rec.end, 3),
            "detect_s": None if detect is None else round(detect - rec.start, 3),
            **window_figures(E, min_dist, t, rec.start, rec.end, recovered=not never_back, effect_end=effect_end,
                             planned=_number(rec.extra.get("duration"))),
            **extra,
        })
    return out


def window_figures(E: np.ndarray, min_dist: np.ndarray, t: np.ndarray, start: float, end: float | None,
                   *, recovered: bool = True, effect_end: float | None = None, planned: float | None = None) -> dict:
    """A fault's figures from a run's per-tick series: ``recover_s`` (from its end until E is back
    at or below max(E at its start, 0.01); None while it goes on, or not ``recovered``),
    ``max_E`` and ``min_distance_m`` while it lasts (until ``effect_end`` if later than its end: a
    killed follower's new process is back a second after the kill's end), and ``max_E_before``
    over as long before it as it lasts (1 to 10 s; a fault still going on at the end of the run,
    which a recording cut short may hold, lasts its ``planned`` duration, when known). The fleet's
    fault report and `formation sim`'s (mocap_sim.report) both use it."""
    from mocap_sim.metrics import finite_max, finite_min

    k0 = int(np.searchsorted(t, start))
    until = end if end is None or effect_end is None else max(end, effect_end)
    k1 = len(t) if until is None else int(np.searchsorted(t, until, side="right"))
    e_start = float(E[min(k0, len(E) - 1)]) if len(E) else float("nan")
    window = slice(k0, max(k1, k0 + 1))
    recover = None
    if end is not None and recovered:  # (a fault still going on at the end of the run has not been recovered from)
        target = max(e_start, RECOVERED_E)
        k_end = int(np.searchsorted(t, end))
        below = np.flatnonzero(E[k_end:] <= target)
        if below.size:
            recover = round(float(t[k_end + below[0]] - end), 3)
    span = end - start if end is not None else planned if planned is not None and planned > 0 else float(t[-1]) - start
    kb = int(np.searchsorted(t, start - min(10.0, max(span, 1.0))))
    return {"recover_s": recover, "max_E": finite_max(E[window]), "max_E_before": finite_max(E[kb:max(k0, kb + 1)]),
            "min_distance_m": finite_min(min_dist[window])}


def stale_command_ticks(frames: list[dict], timeout_frames: int) -> int:
    """:func:`stale_ticks` of frames as recorded objects (``seq``, ``bodies``)."""
    robots = [[b.get("cmd_seq", -1) for b in f["bodies"] if b["kind"] == wire.ROBOT] for f in frames]
    count = np.array([len(r) for r in robots], dtype=np.int64)
    return stale_ticks(np.array([f["seq"] for f in frames], dtype=object), np.cumsum(count) - count, count,
                       np.array([s for r in robots for s in r], dtype=object), timeout_frames)


def stale_ticks(seq: np.ndarray, body_start: np.ndarray, body_count: np.ndarray, cmd_seq: np.ndarray,
                timeout_frames: int) -> int:
    """Ticks where the world applied to some robot a command answering a frame older than the
    watchdog (should be 0: the mocap stops such a robot instead).

    The frames (``seq``) are those that went out unpaused, in order; each reports, for each robot
    body (``cmd_seq[body_start[k] : body_start[k] + body_count[k]]``), the command applied over
    the step that followed the one before it, so the command's age is counted from that frame: a
    pause between them (its frames numbered too, no step) adds none."""
    from mocap_sim.streams import segments

    if len(seq) < 2:
        return 0
    items = segments(body_start[1:], body_count[1:])
    before = np.repeat(seq[:-1], body_count[1:])  # the number of the frame before each body's
    applied = cmd_seq[items]
    return int(np.count_nonzero((applied >= 0) & (before - applied > timeout_frames)))


def format_report(rows: list[dict]) -> str:
    """The fault report as a markdown table, in the order the faults started (a fault asked for
    with `formation fault` is numbered when asked, and one asked for a later time came before the
    plan's earlier ones; a user's trial). A fault still going at the end of the run has end
    "running"; a time not measured (no detection, no recovery) is "-". Times have the same
    decimals down a column: 2 (10 ms, a tick of the paper's rate), 3 for the detection (a link's
    drop shows within a tick or two); one table mixed 16.8, 5.27 and 2.119."""
    lines = ["| # | fault | target | start (s) | end (s) | detected after (s) | recovered after (s) | max E before | "
             "max E during | min distance (m) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in sorted(rows, key=lambda r: (r["start_s"], r["fault"])):
        recovered = _cell(r["recover_s"], fmt=".2f")
        if r.get("never_back"):
            after = _number(r.get("run_after_end_s"))
            recovered = "never back" if after is None else f"never back (run ended {after:.2f} s after)"
        lines.append(f"| {r['fault']} | {_kind(r)} | {_target(r)} | {r['start_s']:.2f} | "
                     f"{_cell(r['end_s'], 'running', '.2f')} | {_cell(r['detect_s'], fmt='.3f')} | {recovered} | "
                     f"{_cell(r['max_E_before'], fmt='.4g')} | {_cell(r['max_E'], fmt='.4g')} | "
                     f"{_cell(r['min_distance_m'], fmt='.3f')} |")
    return "\n".join(lines)


def format_batch_report(rows: list[dict]) -> str:
    """A batch's faults (mocap_sim.simfaults.batch_fault_rows) as a markdown table: per fault,
    how many of the instances recovered, the median and longest recovery, the median and largest
    max E during it (with the instance), and the smallest distance (with the instance)."""
    lines = ["| # | fault | target | start (s) | end (s) | recovered | recovered after, median / max (s) | "
             "max E during, median / max (instance) | min distance (m) (instance) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        recovered = "running" if r["end_s"] is None else f"{r['recovered']} of {r['instances']}"
        worst = "-" if r["max_E_max"] is None else f"{r['max_E_median']:.4g} / {r['max_E_max']:.4g} ({r['max_E_instance']})"
        near = "-" if r["min_distance_m"] is None else f"{r['min_distance_m']:.3f} ({r['min_distance_instance']})"
        lines.append(f"| {r['fault']} | {_kind(r)} | {_target(r)} | {r['start_s']:.2f} | "
                     f"{_cell(r['end_s'], 'running', '.2f')} | {recovered} | "
                     f"{_cell(r['recover_s_median'], fmt='.2f')} / {_cell(r['recover_s_max'], fmt='.2f')} | "
                     f"{worst} | {near} |")
    return "\n".join(lines)


def _cell(value, missing: str = "-", fmt: str = "") -> str:
    return missing if value is None else format(value, fmt) if fmt else str(value)


def _target(row: dict) -> str:
    """A report row's target: the link "i-j" (an end may be missing), the robot ("all": every pinned
    follower), or a host."""
    robot, peer = row["robot"], row["peer"]
    if isinstance(row.get("host"), str):
        return f"host {row['host']}"
    if row["kind"] in LINK_KINDS:
        return "-".join(str(x) for x in (robot, peer) if x is not None)
    return "all" if robot is None else str(robot)


def _kind(row: dict) -> str:
    """A report row's kind, with a lossy fault's loss: "lossy_link (30 %)"."""
    return row["kind"] + (f" ({row['loss'] * 100:g} %)" if isinstance(row.get("loss"), (int, float)) else "")
