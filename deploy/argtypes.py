"""argparse types for the numbers the commands take: a bad value is refused by argparse (usage
and one error line naming the option, exit 2) instead of failing deep inside a run."""

from __future__ import annotations

import argparse
import math


def positive_float(text: str) -> float:
    """A finite number > 0 (durations, steps, rates, speeds)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text} is not a finite number > 0")
    return value


def _int_at_least(text: str, lo: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < lo:
        raise argparse.ArgumentTypeError(f"{text} is not >= {lo}")
    return value


def non_negative_int(text: str) -> int:
    """An integer >= 0 (seeds)."""
    return _int_at_least(text, 0)


def positive_int(text: str) -> int:
    """An integer >= 1 (batch sizes, counts)."""
    return _int_at_least(text, 1)


def bounded_float(lo: float, hi: float, open_lo: bool = False):
    """An argparse type: a finite number in [lo, hi] (a rate, a spacing: beyond is a typo); in
    (lo, hi] with ``open_lo``."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not ((lo < value) if open_lo else (lo <= value)) or not value <= hi:  # (NaN fails too)
            raise argparse.ArgumentTypeError(f"{text} is out of range: give a number in "
                                             f"{'(' if open_lo else '['}{lo:g}, {hi:g}]")
        return value

    return parse


loss_fraction = bounded_float(0.0, 1.0, open_lo=True)  # the fraction of a link's samples a lossy fault loses


def output_dir(text: str) -> str:
    """A directory to write into (made if missing): not empty, and not an existing file."""
    from pathlib import Path

    if not text:
        raise argparse.ArgumentTypeError("an empty path")
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} exists and is not a directory")
    return text


def make_output_dir(path, option: str = "--out") -> None:
    """mkdir -p ``path`` before a run rather than after it; a path that cannot be a directory
    gets one line (FormationError) naming the option."""
    from pathlib import Path

    from agents.core.errors import FormationError

    try:
        Path(path).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise FormationError(f"{option} {path}: cannot make the directory: {exc.strerror or exc}") from None


def make_report_dir(path, command: str) -> None:
    """:func:`make_output_dir` for a run report, and an earlier report in it removed (it would mix
    with the new one: mocap_sim.report.clear_report), with a note on stderr saying so."""
    import sys
    from pathlib import Path

    from mocap_sim.report import clear_report

    make_output_dir(path)
    removed = clear_report(Path(path))
    if removed:
        print(f"formation {command}: note: {path} held an earlier report ({len(removed)} file(s)): replaced",
              file=sys.stderr)


def check_output_file(path, label: str) -> None:
    """A file to be written at the end of a run must be able to exist: not a directory, in a
    directory that exists. FormationError (one line, starting with ``label``) otherwise."""
    from pathlib import Path

    from agents.core.errors import FormationError

    p = Path(path)
    if p.is_dir() or not p.parent.is_dir():
        raise FormationError(f"{label}: not a file in an existing directory")


def check_new_recording(path, label: str) -> None:
    """:func:`check_output_file`, and no file of that name yet: an earlier run's recording is
    data, which a run does not overwrite (ros2 bag record refuses an existing output too)."""
    from pathlib import Path

    from agents.core.errors import FormationError

    check_output_file(path, label)
    p = Path(path)
    if p.exists() or p.is_symlink():
        raise FormationError(f"{label}: the file exists (an earlier recording?): remove it or give another name")


def bind_address(text: str) -> str:
    """An address to serve on: an IPv4 or IPv6 literal, or ``localhost``. A host name is refused:
    resolving it can block for as long as the resolver likes (with no DNS here, a mistyped
    address hung the dashboard before it listened, deaf to SIGTERM)."""
    import ipaddress

    if text == "localhost":
        return text
    try:
        ipaddress.ip_address(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an IP address (e.g. 127.0.0.1, 0.0.0.0, ::1)") from None
    return text


def is_loopback(host: str) -> bool:
    """An address of :func:`bind_address` that only this machine reaches."""
    import ipaddress

    return host == "localhost" or ipaddress.ip_address(host).is_loopback


def seconds_or_forever(text: str) -> float:
    """A wait in seconds (0 to 1e6), or ``forever`` (inf): the world's and a bridge's --start-timeout."""
    if text == "forever":
        return math.inf
    try:
        return bounded_float(0.0, 1e6)(text)
    except argparse.ArgumentTypeError as exc:  # (it said "'never' is not a number", of forever nothing)
        raise argparse.ArgumentTypeError(f"{exc}, or forever") from None


def bind_problem(host: str) -> str | None:
    """Why nothing can listen on ``host`` (an address not on this machine), or None. viser tries
    1000 ports on any bind error and then never reports back: its constructor would wait for ever
    (and, waiting, not exit on SIGTERM)."""
    import socket

    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as probe:
        try:
            probe.bind((host, 0))
        except OSError as exc:
            return exc.strerror or str(exc)
    return None


def port_number(text: str) -> int:
    """A TCP port, 1-65535."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a port number") from None
    if not 1 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"{text} is not a port number (1-65535)")
    return value


def fleet_name(text: str) -> str:
    """A fleet name (it goes into every key): letters, digits, '-' and '_'."""
    from agents import wire

    try:
        return wire.check_fleet(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
