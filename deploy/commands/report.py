"""`formation report RUN.mcap --out DIR`: the report of a recorded run, as `formation sim` writes it."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def add_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("recording", help="an .mcap file written by `formation record` or `formation run --record`")
    p.add_argument("--out", help="output directory (default: next to the recording, <name>-report)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")


def main(args: argparse.Namespace) -> int:
    from agents.core.errors import FormationError
    from mocap_sim.recording import RecordingError, run_from_recording
    from mocap_sim.report import write_report

    path = Path(args.recording)
    out = Path(args.out) if args.out else path.with_name(path.stem + "-report")
    try:
        run = run_from_recording(path)
    except (OSError, RecordingError) as exc:
        raise FormationError(str(exc)) from None
    write_report(run, out, figures=not args.no_figures)
    m = run.metrics
    print(json.dumps({k: m[k] for k in ("scenario", "duration_s", "settle_time_s", "min_distance_m",
                                        "collision_radius_m", "collisions", "final_E")}, indent=2))
    if m.get("faults"):
        from deploy.faults import format_report

        print("fault report:")
        print(format_report(m["faults"]))
    print(f"report: {out}")
    return 0
