"""`formation fault KIND ...`: inject a fault into a running fleet, over its control keys.

The request goes to the launcher (`formation run`), which executes it like a fault of the
scenario's plan and logs it, so it appears in the fault report:

    formation fault drop_link --link 1 2 --duration 5     drop link 1-2 for 5 s (0: until restore_link)
    formation fault restore_link --link 1 2
    formation fault drop_leader_link [--robot 1]          every pinned follower, or one
    formation fault kill --robot 2 [--duration 10]        SIGKILL follower 2 (restart after 10 s)
    formation fault restart --robot 2
    formation fault blind --robot 2 --duration 3          mocap dropout of body 2
    formation fault partition --robot 2 --duration 5      network partition (needs run --netns)
    formation fault restart_router --duration 1           router down for 1 s
    formation fault garbage --duration 2                  garbage on every key

A request naming a robot or link the fleet does not have is refused by the launcher (logged);
with ``--scenario`` it is refused here, with a one-line error, before anything is sent.
"""

from __future__ import annotations

import argparse
import typing

from deploy.argtypes import non_negative_float

KINDS = typing.get_args(__import__("agents.wire", fromlist=["FaultKind"]).FaultKind)


def add_parser(p: argparse.ArgumentParser) -> None:
    from agents.transport import add_zenoh_args

    p.formatter_class = argparse.RawDescriptionHelpFormatter
    p.description = __doc__
    p.add_argument("kind", choices=KINDS)
    p.add_argument("--robot", type=int, default=-1, help="target robot id")
    p.add_argument("--link", type=int, nargs=2, metavar=("I", "J"), help="target link (drop_link, restore_link)")
    p.add_argument("--duration", type=non_negative_float, default=0.0, help="simulated seconds, then undo (0: until undone)")
    p.add_argument("--fleet", default="default")
    p.add_argument("--scenario", metavar="FILE",
                   help="the fleet's scenario: check the target exists before sending (the launcher refuses it anyway)")
    add_zenoh_args(p)


def main(args: argparse.Namespace) -> int:
    import time

    from agents import wire
    from agents.transport import Credentials, StopFlag, endpoints_from, open_client_until

    from agents.core.errors import FormationError

    robot, peer = args.robot, -1
    if args.link:
        robot, peer = args.link
    if args.kind in ("kill", "restart", "partition", "blind") and robot < 0:
        raise FormationError(f"{args.kind} needs --robot")
    if args.kind == "drop_link" and not args.link:
        raise FormationError("drop_link needs --link I J")
    if args.scenario:
        from deploy.scenario import load_scenario

        problem = load_scenario(args.scenario).fault_target_problem(args.kind, robot, peer)
        if problem is not None:
            raise FormationError(f"{args.scenario}: {problem}")
    msg = wire.FaultRequest(version=wire.PROTOCOL_VERSION, kind=args.kind, robot=robot, peer=peer,
                            duration=args.duration)
    creds = Credentials.load(args.credentials)
    session = open_client_until(endpoints_from(args), creds, StopFlag(), patience_s=5.0)
    if session is None:
        return 130
    with session:
        pub = session.declare_publisher(wire.ctl_launcher_key(args.fleet))
        deadline = time.monotonic() + 3.0
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.02)
        if not pub.matching_status.matching:
            print(f"formation fault: no launcher of fleet {args.fleet!r} is listening", flush=True)
            return 1
        pub.put(wire.encode(msg))
        time.sleep(0.1)  # let the sample leave before the session closes
    print(f"sent {args.kind} robot {robot} peer {peer} duration {args.duration}")
    return 0
