"""`formation report RUN.mcap --out DIR`: the report of a recorded run, as `formation sim` writes it."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from deploy.argtypes import make_report_dir, output_dir


def add_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("recording", help="an .mcap file written by `formation record` or `formation run --record`")
    p.add_argument("--out", type=output_dir, help="output directory (default: next to the recording, <name>-report)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")


def main(args: argparse.Namespace) -> int:
    from agents.core.errors import FormationError
    from mocap_sim.recording import RecordingError, run_from_recording
    from mocap_sim.report import write_report

    path = Path(args.recording)
    if path.is_dir():
        raise FormationError(f"{path}: cannot read: a directory")  # (as the replay says it)
    out = Path(args.out) if args.out else path.with_name(path.stem + "-report")
    try:
        run = run_from_recording(path)
    except (OSError, RecordingError) as exc:
        raise FormationError(str(exc)) from None
    make_report_dir(out, "report")
    write_report(run, out, figures=not args.no_figures,
                 warn=lambda line: print(f"formation report: warning: {line}", file=sys.stderr))
    if run.metrics.get("rejected_messages"):
        # (not all malformed: a bridge started again mid-run has its first 2 s of frames, numbered
        # from 0 again, dropped by the robots, and so here)
        print(f"formation report: warning: {run.metrics['rejected_messages']} message(s) in {path} were left out: "
              "malformed, or dropped by their receivers (a seq not after the last one taken within 2 s, a frame "
              "of another dt, a command for a frame not yet published)", file=sys.stderr)
    m = run.metrics
    if len(run.t) and run.t[0] > 1.5 * m["dt_s"]:  # (a recorder started after the world's first frame)
        print(f"formation report: warning: {path} starts at t = {run.t[0]:.2f} s (frame {m['first_seq']}): the run's "
              "first seconds are not in it (the recorder started after the world), and its times and figures "
              "count from there", file=sys.stderr)
    print(json.dumps({k: m[k] for k in ("scenario", "duration_s", "settle_time_s", "min_distance_m",
                                        "collision_radius_m", "collisions", "final_E")}, indent=2))
    if m.get("faults"):
        from deploy.faults import format_report

        print("fault report:")
        print(format_report(m["faults"]))
    print(f"report: {out}")
    return 0
