"""`formation router`: a zenoh router opened from Python (no separate binary).

It prints ``router: <endpoint> <zid>`` once it listens, then waits for SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import logging
import sys

import zenoh

from agents.transport import StopFlag, router_config

log = logging.getLogger("formation.router")


def add_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="endpoint to listen on, repeatable (default tcp/127.0.0.1:7447)")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="another router to link to (multi-host), repeatable")
    p.add_argument("--config", metavar="FILE", help="a full zenoh JSON5 router config (overrides the above)")


def main(args: argparse.Namespace) -> int:
    listen = args.listen or ["tcp/127.0.0.1:7447"]
    conf = zenoh.Config.from_file(args.config) if args.config else router_config(listen, args.connect)
    stop = StopFlag()
    with zenoh.open(conf) as session:
        zid = str(session.zid())
        for endpoint in listen:
            print(f"router: {endpoint} {zid}", flush=True)
        sys.stdout.flush()
        while not stop.wait(0.2):
            pass
    return 0
