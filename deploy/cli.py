"""The `formation` command: one entry point, one subcommand per job.

Each subcommand is a module with ``add_parser(parser)`` and ``main(args) -> int``; only the
chosen one is imported, so `formation sim` never loads zenoh and `formation follower` never loads
matplotlib.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import re
import sys

from agents.core.errors import FormationError

# subcommand -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "sim": ("deploy.commands.sim", "run a scenario in-process (lockstep) and write its report"),
    "compare": ("deploy.commands.compare", "run every controller and gain mode on a scenario"),
    "sweep": ("deploy.commands.sweep", "run a scenario for every combination of values of some of its fields"),
    "new": ("deploy.commands.new", "write a scenario file for a fleet of your size (a grid formation) to start from"),
    "check": ("deploy.commands.check", "check a scenario file without running it: its errors, then its warnings"),
    "run": ("deploy.launch", "start the distributed fleet: router, mocap, leader, followers, dashboard"),
    "router": ("deploy.router", "a zenoh router (opened from Python)"),
    "mocap": ("mocap_sim.process", "the simulated world and mocap system"),
    "leader": ("agents.leader", "the leader robot process"),
    "follower": ("agents.follower", "one follower robot process"),
    "bridge": ("deploy.bridge", "motion-capture bridge: poses as JSON lines on stdin, published as mocap frames"),
    "driver": ("deploy.driver", "one robot's commands as JSON lines on stdout, for a base driver"),
    "dashboard": ("dashboard.app", "the live browser dashboard (viser), or a replay of a recording"),
    "hosts": ("deploy.hosts", "write routers, credentials and start scripts to run a fleet on several machines"),
    "record": ("deploy.record", "record every message of a fleet to an MCAP file"),
    "report": ("deploy.commands.report", "metrics, timeseries and figures of a recorded run"),
    "fault": ("deploy.commands.fault", "inject a fault into a running fleet (drop links, kill robots, ...)"),
    "bench": ("deploy.commands.bench", "measure simulator / fleet / dashboard performance"),
}


def _chosen(argv: list[str]) -> str | None:
    skip = False
    for arg in argv:
        if skip:
            skip = False
            continue
        if arg == "--log-level":
            skip = True
            continue
        if not arg.startswith("-"):
            return arg
    return None


LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")


def _log_level(text: str) -> str:
    if text.upper() not in LOG_LEVELS:
        raise argparse.ArgumentTypeError(f"{text!r} is not one of {', '.join(LOG_LEVELS)} (any case)")
    return text.upper()


LOG_HELP = "logging level (default from $FORMATION_LOG, else WARNING)"


class Parser(argparse.ArgumentParser):
    """argparse with its errors in one line, like every other refusal of `formation`: the usage
    block it prints before them (30 lines for `formation run`) is left to ``--help``, which the
    line names. Its subcommands' parsers are of this class too (add_subparsers takes the class of
    the parser it is called on)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} ({self.prog} --help for usage)\n")


def build_parser(chosen: str | None) -> argparse.ArgumentParser:
    parser = Parser(prog="formation", description=__doc__.splitlines()[0])
    parser.set_defaults(_parser=parser)  # (a command's own replaces it: see _add_log_level)
    # (None: $FORMATION_LOG, checked in main, so that a bad value there is named as coming from it)
    parser.add_argument("--log-level", type=_log_level, default=None, help=LOG_HELP)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module, help_text) in COMMANDS.items():
        sp = sub.add_parser(name, help=help_text, description=help_text)
        sp.set_defaults(_module=module)
        if name == chosen:
            importlib.import_module(module).add_parser(sp)
        _add_log_level(sp)
    return parser


def _add_log_level(parser: argparse.ArgumentParser) -> None:
    """--log-level after the command too (`formation run SCENARIO --log-level INFO`, and after a
    command's own subcommand, `formation bench fleet ... --log-level INFO`): given there, it
    overrides the one before the command; not given, it leaves that one alone (SUPPRESS). Each
    (sub)command's parser is its namespace's ``_parser`` (the innermost chosen one's), which
    refuses words that no parser takes."""
    parser.add_argument("--log-level", type=_log_level, default=argparse.SUPPRESS, help=LOG_HELP)
    parser.set_defaults(_parser=parser)
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                _add_log_level(sub)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    try:  # (Ctrl-C while the command's modules are still importing: no traceback either)
        chosen = _chosen(argv)
        parser = build_parser(chosen if chosen in COMMANDS else None)
        args, extra = parser.parse_known_args(argv)
        if extra:  # said by the parser of the words they came among (argparse's own names `formation`)
            command_at = argv.index(chosen) if chosen in argv else len(argv)
            first = min((k for k, word in enumerate(argv) if word in extra), default=len(argv))
            (args._parser if first > command_at else parser).error(f"unrecognized arguments: {' '.join(extra)}")
    except KeyboardInterrupt:
        return 130
    if args.log_level is None:
        env = os.environ.get("FORMATION_LOG", "WARNING")
        try:
            args.log_level = _log_level(env)
        except argparse.ArgumentTypeError as exc:
            print(f"formation: error: $FORMATION_LOG: {exc}", file=sys.stderr)
            return 2
    logging.basicConfig(level=args.log_level.upper(), stream=sys.stderr,
                        format=f"%(asctime)s {args.command} %(levelname)s %(message)s")
    try:
        return int(importlib.import_module(args._module).main(args) or 0)
    except FormationError as exc:
        print(f"formation {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `formation ... | head`: the reader left; say nothing more
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # (the interpreter flushes stdout at exit)
        return 141
    except Exception as exc:
        if type(exc).__module__.split(".")[0] != "zenoh":
            raise
        # zenoh refused a session: an endpoint it cannot parse, listen on or reach, a config file
        # it cannot read; its message names what
        message = re.sub(r" at /\S+?\.rs:\d+\.?", "", " ".join(str(exc).split()))  # (zenoh's source lines)
        print(f"formation {args.command}: error: zenoh: {message[:300]}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
