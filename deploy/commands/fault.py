"""`formation fault KIND ...`: inject a fault into a running fleet, over its control keys.

The request goes to the launcher (`formation run`), which executes it like a fault of the
scenario's plan and logs it, so it appears in the fault report (of `run --faults` or `run
--record FILE`, and of `formation report FILE`):

    formation fault drop_link --link 1 2 --duration 5     drop link 1-2 for 5 s (0: until restore_link)
    formation fault restore_link --link 1 2
    formation fault drop_leader_link [--robot 1]          every pinned follower, or one
    formation fault lossy_link --link 1 2 --loss 0.3      link 1-2 loses 30 % of its samples (restore_link ends it)
    formation fault lossy_leader_link --loss 0.5 [--robot 1]
    formation fault kill --robot 2 [--duration 10]        SIGKILL follower 2 (restart after 10 s)
    formation fault restart --robot 2
    formation fault blind --robot 2 --duration 3          mocap dropout of body 2
    formation fault partition --robot 2 --duration 5      network partition (needs run --netns; 0: the leader)
    formation fault partition --host h1 --duration 5      host h1's uplink cut (a run over several hosts)
    formation fault heal [--robot 2 | --host h1]          heal a partition (every one without a target)
    formation fault restart_router --duration 1           router down for 1 s
    formation fault garbage --duration 2                  garbage on every key
    formation fault kill --robot 2 --duration 5 --at 30   at simulated t = 30 s, as a fault of the plan

A request naming a robot or link the fleet does not have, a partition without ``run --netns``, or
a blind under ``run --no-mocap`` (no simulated world to make the dropout) is refused by the
launcher (logged); with ``--scenario`` a bad target is refused here, with a
one-line error, before anything is sent. The command waits for the launcher's answer (its fault
event) and says what happened: started, ended (a restore names every fault it ended), refused and
why, queued (sent before the world's first frame, which comes once every robot is up: it starts
then), or no answer (exit 1: no launcher, or a credential that may not send requests; the
operator's may). Each request carries a random id that the launcher's answers echo, so two
operators asking for the same fault at once each get their own answer.

A restart of a follower that a timed kill stopped brings it back then and ends that kill early
(a plan's timed kill may not be cut short so: it restarts its follower itself).

With ``--at S`` the fault starts at simulated time S (it must not have passed; not for the
restore kinds), and its ``--duration`` is timed from S, as a fault of the scenario's plan; the
launcher answers at once that it is scheduled. In a ``run --lockstep`` the world then holds at S
as for the plan, so two runs with the same requests are the same run, provided the request comes
before the world is at S (a world there already is not held: its log says so, and the fault
starts when the launcher next looks, late by what the machine made it).
"""

from __future__ import annotations

import argparse
import logging
import queue
import re
import secrets
import time
import typing

from deploy.argtypes import bounded_float, fleet_name, loss_fraction
from deploy.faults import UNDO_KINDS, cut_off_of, describe, detail_of, same_link_or_robot
from deploy.scenario import LINK_KINDS, LOSSY_KINDS, cut_off_phrase, instant_phrase

KINDS = typing.get_args(__import__("agents.wire", fromlist=["FaultKind"]).FaultKind)


def add_parser(p: argparse.ArgumentParser) -> None:
    from agents.transport import add_zenoh_args

    p.formatter_class = argparse.RawDescriptionHelpFormatter
    p.description = __doc__
    p.add_argument("kind", choices=KINDS)
    p.add_argument("--robot", type=int, default=-1, help="target robot id")
    p.add_argument("--host", default="", metavar="HOST",
                   help="partition, heal: a host of the scenario's [deploy] hosts (its uplink), instead of --robot")
    p.add_argument("--link", type=int, nargs=2, metavar=("I", "J"),
                   help="target link (drop_link, lossy_link, restore_link)")
    p.add_argument("--loss", type=loss_fraction, default=None, metavar="P",
                   help="lossy_link, lossy_leader_link: the fraction of the link's samples lost, in (0, 1]")
    p.add_argument("--duration", type=bounded_float(0.0, 1e6), default=0.0,
                   help="simulated seconds, then undo (at most 1e6). 0: until undone (restore_link, "
                        "restore_leader_link, restart, heal); a blind of 0 lasts for good, a garbage of 0 is "
                        "a 1 s burst, a restart_router of 0 brings the router back at once")
    p.add_argument("--at", type=bounded_float(0.0, 1e9), default=None, metavar="S",
                   help="start at simulated time S (default: at once)")
    p.add_argument("--fleet", type=fleet_name, default=None,
                   help="the run's fleet (default: the --scenario's `fleet`, else 'default')")
    p.add_argument("--scenario", metavar="FILE",
                   help="the fleet's scenario: check the target exists before sending (the launcher refuses it anyway)")
    add_zenoh_args(p)


def main(args: argparse.Namespace) -> int:
    from agents import wire
    from agents.transport import Credentials, RouterUnreachable, StopFlag, endpoints_from, open_client_until

    from agents.core.errors import FormationError

    robot, peer = args.robot, -1
    if not -1 <= robot <= wire.MAX_ID:  # (-5 read as no --robot: "kill needs --robot")
        raise FormationError(f"--robot: {robot} is not a robot id (0..{wire.MAX_ID})")
    if args.kind in ("garbage", "restart_router") and robot != -1:
        raise FormationError(f"--robot: {args.kind} takes no robot (it acts on the whole fleet)")
    if args.link:
        if args.kind not in (*LINK_KINDS, "restore_link"):
            raise FormationError(f"--link is for drop_link, lossy_link and restore_link; {args.kind} takes --robot")
        if args.robot != -1:
            raise FormationError("--link names the robots: leave --robot out")
        robot, peer = args.link
    if args.host:
        from deploy.scenario import HOST_PATTERN, PATTERN_WORDS

        if args.kind not in ("partition", "heal"):
            raise FormationError(f"--host is for partition and heal, not {args.kind}")
        if robot != -1 or args.link:
            raise FormationError("--host names the target: leave --robot and --link out")
        if not re.match(HOST_PATTERN, args.host):
            raise FormationError(f"--host: {args.host!r} is not a host name ({PATTERN_WORDS[HOST_PATTERN]})")
    elif args.kind in ("kill", "restart", "partition", "blind") and robot < 0:
        raise FormationError(f"{args.kind} needs --robot" + (" (or --host)" if args.kind == "partition" else ""))
    if args.kind in LINK_KINDS and not args.link:
        raise FormationError(f"{args.kind} needs --link I J")
    lossy = args.kind in LOSSY_KINDS
    if lossy and args.loss is None:
        raise FormationError(f"{args.kind} needs --loss P, the fraction of samples lost (0 < P <= 1)")
    if not lossy and args.loss is not None:
        raise FormationError(f"--loss is for lossy_link and lossy_leader_link, not {args.kind}")
    if args.duration > 0 and (args.kind in UNDO_KINDS or args.kind == "restart"):
        raise FormationError(f"--duration: {args.kind} {instant_phrase(args.kind)} and takes no duration")
    if args.at is not None and args.kind in UNDO_KINDS:
        raise FormationError(f"--at: {args.kind} undoes a fault going on at once (give the fault a --duration instead)")
    for value in (robot, peer):
        if not -1 <= value <= wire.MAX_ID:
            raise FormationError(f"--link: {value} is not a robot id (0..{wire.MAX_ID})")
    fleet = args.fleet or "default"
    if args.scenario:
        from deploy.scenario import load_scenario

        scenario = load_scenario(args.scenario)
        fleet = args.fleet or scenario.spec.fleet
        problem = scenario.fault_target_problem(args.kind, robot, peer, args.host)
        if problem is not None:
            raise FormationError(f"{args.scenario}: {problem}")
    msg = wire.FaultRequest(version=wire.PROTOCOL_VERSION, kind=args.kind, robot=robot, peer=peer,
                            duration=args.duration, at=-1.0 if args.at is None else args.at, loss=args.loss or 0.0,
                            request=secrets.randbits(63) or 1, host=args.host)
    creds = Credentials.load(args.credentials)
    # one-shot: no router is one error line (RouterUnreachable), its retry only with --log-level INFO
    try:
        session = open_client_until(endpoints_from(args), creds, StopFlag(), patience_s=5.0, retry_level=logging.INFO)
    except RouterUnreachable as exc:  # (a user's trial: a fault sent just after the run ended got this alone)
        raise RouterUnreachable(f"{exc} (is the run still going? `formation run`'s router ends with it)") from None
    if session is None:
        return 130
    what = describe(args.kind, robot, peer, args.duration, args.loss or 0.0, args.host)
    answers: queue.Queue = queue.Queue()
    inbox = wire.Inbox(wire.FaultEvent, logging.getLogger("formation.fault"), check_seq=False)

    def on_event(sample) -> None:
        ev = inbox.accept(str(sample.key_expr), sample.payload.to_bytes())
        if ev is not None and answers_request(ev, msg):
            answers.put(ev)

    with session:
        sub = session.declare_subscriber(wire.fault_event_key(fleet), on_event)
        pub = session.declare_publisher(wire.ctl_launcher_key(fleet))
        deadline = time.monotonic() + 3.0
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.02)
        if not pub.matching_status.matching:
            print(f"formation fault: no launcher of fleet {fleet!r} is listening to this credential "
                  "(is the run going, is it the operator's credential, and is it that fleet? a scenario's "
                  "`fleet` needs --fleet NAME or --scenario FILE)", flush=True)
            return 1
        time.sleep(0.2)  # the event subscription reaches the router before the request
        pub.put(wire.encode(msg))
        got = wait_answer(answers, ANSWER_TIMEOUT_S)
        sub.undeclare()
    if not got:
        print(f"formation fault: sent {what}, but the launcher did not answer within {ANSWER_TIMEOUT_S:g} s: "
              "this credential may not send fault requests (the operator's may), or the run is ending", flush=True)
        return 1
    return print_answer(got, what, msg.at)


def wait_answer(answers: queue.Queue, timeout: float) -> list:
    """The launcher's answer to a request, from ``answers`` (its events, in arrival order): one
    event, or for an undo every end it made (each names them all, ``detail.undone``: a restore
    of robot 1 may end two drops); [] if nothing came within ``timeout`` s."""
    try:
        got = [answers.get(timeout=timeout)]
    except queue.Empty:
        return []
    undone = detail_of(got[0]).get("undone") if got[0].phase == "end" else None
    want = {k for k in undone if isinstance(k, int)} if isinstance(undone, list) else set()
    deadline = time.monotonic() + timeout
    while want - {ev.fault for ev in got} and (left := deadline - time.monotonic()) > 0:
        try:
            got.append(answers.get(timeout=left))
        except queue.Empty:
            break
    return got


def print_answer(events: list, what: str, at: float = -1.0) -> int:
    """Print the launcher's answer to the request ``what`` (started at simulated time ``at``, or
    at once: < 0) as `formation fault` says it; its exit code (1: refused). ``events``: what
    :func:`wait_answer` got (one event, or the ends of an undo)."""
    ev = events[0]
    if ev.phase == "refused":
        reason = detail_of(ev).get("reason", "?")
        print(f"formation fault: refused by the launcher: {reason}", flush=True)
        return 1
    if ev.phase == "scheduled":
        unsure = detail_of(ev).get("unconfirmed")  # (the lockstep world said nothing of its hold in time)
        print(f"scheduled {what} at t = {at:g} s (fault {ev.fault}; now t = {ev.stamp:.2f} s)"
              + ("; the world has not said it holds then: it may start on a later tick" if unsure else ""), flush=True)
    elif ev.phase == "queued":
        print(f"queued {what} (fault {ev.fault}): the world has sent no frame yet, it starts at the first", flush=True)
    elif ev.phase == "start":
        cut = cut_off_of(ev)  # (followers the faults going on leave with no path to the leader)
        print(f"started {what} (fault {ev.fault}, t = {ev.stamp:.2f} s)"
              + (f"; it leaves {cut_off_phrase(cut)}" if cut else ""), flush=True)
    else:
        ended = ", ".join(f"fault {e.fault} ({e.kind})" for e in events)
        print(f"{what}: {ended} ended at t = {ev.stamp:.2f} s", flush=True)
    return 0


ANSWER_TIMEOUT_S = 3.0


def answers_request(ev, req) -> bool:
    """Whether fault event ``ev`` is the launcher's answer to request ``req``: its refusal, the
    start of the fault it asked for (its scheduling, for a request with a start time; its
    queueing, before the world's first frame), or (for restore_link, restore_leader_link, heal)
    the end of a fault it undoes. The launcher's answers carry the request's id: two requests
    for the same fault at the same moment each get their own (both took the first answer, a
    refusal of one, while the other's fault started). An event without an id (from a launcher of
    an earlier version, or a start or end no request made: the plan's, a timed end) is taken if
    it fits the request's kind and target, as before, and so is anything for a request without
    one."""
    if req.request and ev.request:
        return ev.request == req.request
    same_target = (ev.kind == req.kind and ev.robot == req.robot and ev.peer == req.peer
                   and detail_of(ev).get("host", "") == req.host)  # (a host's events carry robot -1)
    if ev.phase == "refused":
        return same_target
    if ev.phase == "queued":
        return same_target and req.at < 0
    if (ev.phase == "scheduled") != (req.at >= 0):
        return False
    if ev.phase == "scheduled":
        return same_target
    kinds, phase = (UNDO_KINDS[req.kind], "end") if req.kind in UNDO_KINDS else ((req.kind,), "start")
    if ev.kind not in kinds or ev.phase != phase:
        return False
    host = detail_of(ev).get("host", "")
    if req.host or host:  # a host's fault answers a request for that host (a heal of every partition too)
        return host == req.host or (req.kind in UNDO_KINDS and req.robot == req.peer == -1 and not req.host)
    return same_link_or_robot(ev.kind, ev.robot, ev.peer, req.robot, req.peer)
