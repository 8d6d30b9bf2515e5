"""The `formation` command: one entry point, one subcommand per job.

Subcommands live in :mod:`deploy.commands`; each module has ``add_parser(sub)`` and
``run(args) -> int`` and is imported only when its subcommand runs, so `formation sim` never
imports zenoh and `formation follower` never imports matplotlib.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys

from agents.core.errors import FormationError

# subcommand -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "sim": ("deploy.commands.sim", "run a scenario in-process (lockstep) and write its report"),
    "compare": ("deploy.commands.compare", "run every controller and gain mode on a scenario"),
    "bench": ("deploy.commands.bench", "measure simulator / fleet / dashboard performance"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="formation", description=__doc__.splitlines()[0])
    parser.add_argument("--log-level", default=os.environ.get("FORMATION_LOG", "WARNING"),
                        help="logging level (default from $FORMATION_LOG, else WARNING)")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module, help_text) in COMMANDS.items():
        sp = sub.add_parser(name, help=help_text, description=help_text)
        sp.set_defaults(_module=module)
        importlib.import_module(module).add_parser(sp)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        return int(importlib.import_module(args._module).run(args) or 0)
    except FormationError as exc:
        print(f"formation {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
