"""`formation new --followers N [--graph G] [--out FILE]`: a scenario file of your own fleet size to
start from.

It writes a grid formation (the generator of the benchmarks, `deploy/generate.py`): N followers
in rows behind the leader, each starting a little off its slot, with the communication graph G
(`deploy.generate.GRAPHS`: by default the 4-neighbour grid with the first column pinned). The file is checked by the same decoder as every scenario before
it is written; edit the graph, gains, obstacles and the leader's reference from there.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from deploy.argtypes import bounded_float, non_negative_int


def add_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("--followers", type=int, required=True, metavar="N", help="number of followers (1-500)")
    p.add_argument("--spacing", type=bounded_float(1e-3, 100.0), default=1.0, metavar="M",
                   help="distance between formation slots in metres (default 1.0; keep it above R = 0.6)")
    p.add_argument("--duration", type=bounded_float(1e-4, 1e6), default=60.0, metavar="S",
                   help="scenario duration in s (default 60)")
    p.add_argument("--rate", type=bounded_float(0.1, 1e4), default=100.0, metavar="HZ", help="mocap rate (default 100)")
    from deploy.generate import GRAPHS

    p.add_argument("--graph", choices=list(GRAPHS), default="grid",
                   help="communication graph: " + "; ".join(f"{k}: {v}" for k, v in GRAPHS.items()) + " (default grid)")
    p.add_argument("--seed", type=non_negative_int, default=0, help="seed of the start offsets (default 0)")
    p.add_argument("--name", help="scenario name (default grid-N, or the graph's name and N: ring-N, ...)")
    p.add_argument("--out", metavar="FILE", help="write here (refuses to overwrite); default: standard output")


def main(args: argparse.Namespace) -> int:
    from agents.core.errors import FormationError
    from deploy.generate import grid_scenario_toml
    from deploy.scenario import NAME_PATTERN, parse_scenario

    if not 1 <= args.followers <= 500:
        raise FormationError(f"--followers: {args.followers} is not in 1..500")
    name = args.name or f"{args.graph}-{args.followers}"
    if not re.fullmatch(NAME_PATTERN, name):
        raise FormationError(f"--name: {name!r} is not a scenario name (letters, digits, '.', '-', '_', "
                             "at most 64, starting with a letter or digit)")
    if args.duration < 1.0 / args.rate - 1e-9:  # (the file's check would name "$.duration_s" of no file)
        raise FormationError(f"--duration: {args.duration:g} s is shorter than one frame period "
                             f"({1.0 / args.rate:g} s at --rate {args.rate:g})")
    text = grid_scenario_toml(args.followers, spacing=args.spacing, duration_s=args.duration, rate_hz=args.rate,
                              seed=args.seed, name=name, graph=args.graph)
    apf = parse_scenario(text, f"<{name}>").spec.apf  # a bad combination (e.g. a name the schema refuses) fails here
    text_r, text_big_r = apf.r, apf.R
    if args.spacing <= text_r:
        raise FormationError(f"--spacing: {args.spacing:g} m puts neighbouring slots inside the collision radius "
                             f"r = {text_r}")
    if args.spacing <= text_big_r:
        print(f"formation new: warning: --spacing {args.spacing:g} m is not above R = {text_big_r}: neighbours in "
              "their slots repel each other, so the formation cannot settle and robots may come closer than r "
              "(raise --spacing, or lower R in the file)", file=sys.stderr)
    command = (f"formation new --followers {args.followers} --spacing {args.spacing:g} --duration {args.duration:g} "
               f"--rate {args.rate:g} --seed {args.seed}" + (f" --graph {args.graph}" if args.graph != "grid" else "")
               + (f" --name {args.name}" if args.name else ""))
    header = f"# written by `{command}`: edit freely, `formation sim` checks it\n"
    if args.out is None:
        sys.stdout.write(header + text)
        return 0
    if args.out == "":  # (Path("") is ".", which "exists")
        raise FormationError("--out: an empty path: give the file to write")
    out = Path(args.out)
    if out.is_dir():
        raise FormationError(f"{out}: is a directory: give the file to write (--out {out / (name + '.toml')})")
    if out.exists():
        raise FormationError(f"{out}: exists (not overwritten)")
    try:
        out.write_text(header + text)
    except OSError as exc:
        raise FormationError(f"--out {out}: cannot write it: {exc.strerror or exc}") from None
    print(f"scenario: {out}")
    return 0
