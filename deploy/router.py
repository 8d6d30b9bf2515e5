"""`formation router`: a zenoh router opened from Python (no separate binary).

It prints ``router: <endpoint> <zid>`` once it listens, then waits for SIGINT/SIGTERM. When it
links to other routers (``--connect``, or a config that does), it says so: ``link: router <zid>
up`` / ``down`` as the links come and go, and ``link: no router linked after 10 s (...)`` (or
``for 10 s since the last went down``) once in each while that none is (a peer router not
started, unreachable, or refusing this one), so that a host's log tells a deployment whose
routers never met from one that works.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time

import zenoh

from agents.transport import StopFlag, router_config

log = logging.getLogger("formation.router")


def add_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="endpoint to listen on, repeatable (default tcp/127.0.0.1:7447)")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="another router to link to (multi-host), repeatable")
    p.add_argument("--config", metavar="FILE", help="a full zenoh JSON5 router config (overrides the above)")


LINK_WARN_S = 10.0  # a router that links to others and has none after this long says so


def connect_endpoints(conf: zenoh.Config) -> list[str]:
    """The routers a router config links to (its ``connect/endpoints``)."""
    import json

    try:
        endpoints = json.loads(conf.get_json("connect/endpoints"))
    except (ValueError, zenoh.ZError):
        return []
    if isinstance(endpoints, dict):  # (per-mode form: {"router": [...], ...})
        endpoints = endpoints.get("router", [])
    return [str(e) for e in endpoints] if isinstance(endpoints, list) else []


def main(args: argparse.Namespace) -> int:
    listen = args.listen or ["tcp/127.0.0.1:7447"]
    conf = zenoh.Config.from_file(args.config) if args.config else router_config(listen, args.connect)
    connect = connect_endpoints(conf)
    stop = StopFlag()
    with zenoh.open(conf) as session:
        zid = str(session.zid())
        for endpoint in listen:
            print(f"router: {endpoint} {zid}", flush=True)
        sys.stdout.flush()
        linked: set[str] = set()
        # since when no router is linked (the start, or the last link's loss), and whether that
        # was said: once per such while, LINK_WARN_S into it (it was counted from the start only,
        # so said as the first link went down, a second after, and never for a later one)
        alone_since, warned, ever_linked = time.monotonic(), False, False
        while not stop.wait(0.2):
            now = {str(z) for z in session.info.routers_zid()}
            for other in sorted(now - linked):
                print(f"link: router {other} up", flush=True)
            for other in sorted(linked - now):
                print(f"link: router {other} down", flush=True)
            if linked and not now:
                alone_since, warned = time.monotonic(), False
            linked = now
            ever_linked = ever_linked or bool(linked)
            if connect and not linked and not warned and time.monotonic() - alone_since > LINK_WARN_S:
                warned = True
                when = f"for {LINK_WARN_S:g} s since the last went down" if ever_linked else f"after {LINK_WARN_S:g} s"
                print(f"link: no router linked {when} (connecting to {', '.join(connect)}: is it "
                      "started and reachable from here, with this fleet's credentials and TLS files?)", flush=True)
    return 0
