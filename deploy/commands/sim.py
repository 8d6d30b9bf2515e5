"""`formation sim`: the in-process lockstep simulation of a scenario, with its report."""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from deploy.argtypes import bounded_float, make_report_dir, non_negative_int, output_dir, positive_int
from deploy.overrides import add_set_option

DURATION = bounded_float(1e-4, 1e6)  # s, as a scenario's duration_s
STEP = bounded_float(1e-4, 10.0)  # s, as a mocap frame's period (rate_hz 0.1 to 10 kHz)


def add_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--out", type=output_dir, help="output directory (default runs/<scenario>-<time>)")
    p.add_argument("--duration", type=DURATION, help="simulated seconds (default: the scenario's)")
    p.add_argument("--dt", type=STEP, help="step in seconds, 1e-4 to 10 (default: the scenario's mocap period)")
    p.add_argument("--controller", choices=["proposed", "proposed-no-apf", "kanayama", "jiang"])
    p.add_argument("--gain", choices=["static", "dynamic"], help="APF gain mode")
    p.add_argument("--seed", type=non_negative_int, help="mocap noise seed (batch: also the random starts)")
    p.add_argument("--batch", type=positive_int, metavar="M", help="run M instances with random follower starts")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    add_set_option(p)


def _warn(line: str) -> None:
    print(f"formation sim: warning: {line}", file=sys.stderr)


def in_process_warnings(scenario, dt: float | None, duration: float | None) -> list[str]:
    """The lines `formation sim` and `formation compare` warn with before they run: the faults of
    the plan they leave out (mocap_sim.simfaults.fleet_only_faults), those of the others that the
    run ends before (as a `--lockstep` fleet's; left out of the fault table without a word), and the
    scenario's start warnings (once its run is checked: the leader's path over ``duration``)."""
    from deploy.faults import late_faults
    from mocap_sim.simfaults import SIM_FAULT_KINDS, fleet_only_faults

    out = []
    if kinds := fleet_only_faults(scenario):
        out.append(f"{scenario.source}: its {len(kinds)} [[faults]] of kind {', '.join(dict.fromkeys(kinds))} act "
                   "only in the distributed fleet (`formation run`); the in-process simulation runs without them "
                   "(it runs kill, restart, blind and the link faults: drop_link, drop_leader_link, lossy_link, "
                   "lossy_leader_link)")
    given = None if duration is not None else f"the file's duration_s = {scenario.spec.duration_s:g}"
    if late := late_faults(scenario, duration or scenario.spec.duration_s, dt or scenario.dt, True, given,
                           kinds=SIM_FAULT_KINDS):  # (of those it runs: the others are named above)
        out.append(f"{scenario.source}: {late}")
    return out + scenario.start_warnings(dt=dt, duration=duration)


def default_out(name: str) -> Path:
    return Path("runs") / f"{name}-{time.strftime('%Y%m%d-%H%M%S')}"


def main(args: argparse.Namespace) -> int:
    from deploy.progress import Progress
    from deploy.scenario import load_scenario
    from mocap_sim.report import run_from_sim, write_report
    from mocap_sim.sim import simulate

    scenario = load_scenario(args.scenario, args.overrides)
    out = Path(args.out) if args.out else default_out(scenario.name)
    scenario.check_run(args.duration or scenario.spec.duration_s, args.dt or scenario.dt,
                       step_from="--dt" if args.dt else None)  # before anything is made
    scenario.check_plan()
    for line in in_process_warnings(scenario, dt=args.dt, duration=args.duration):
        print(f"formation sim: warning: {line}", file=sys.stderr)
    if args.gain is not None and scenario.gain_mode(args.controller) == "none":
        print(f"formation sim: warning: --gain {args.gain} has no effect: {args.controller or scenario.spec.controller.name} "
              "has no APF, so no APF gain (metrics.json says gain none)", file=sys.stderr)
    common = dict(dt=args.dt, duration=args.duration, controller=args.controller, gain=args.gain)
    if args.batch:
        return _batch(scenario, args, out, common)
    make_report_dir(out, "sim")
    seeds = [args.seed] if args.seed is not None else None
    result = simulate(scenario, seeds=seeds, record=True, progress=Progress(f"sim {scenario.name}"), quiet=True,
                      **common)
    run = run_from_sim(result)
    if args.overrides:
        run.metrics["overrides"] = [o.text for o in args.overrides]
    write_report(run, out, figures=not args.no_figures, warn=_warn)
    m = result.metrics()
    if rows := fault_rows_of(result):  # the plan's faults it ran, as the fleet's fault report has them
        from deploy.faults import format_report

        _write_faults(rows, out)
        print(format_report(rows))
    def secs(v):
        return "never (within the run)" if v is None else f"{v} s"

    print(f"{scenario.name}: settle {secs(m['settle_time_s'])}, observers {secs(m['observer_settle_time_s'])}, "
          f"min distance {m['min_distance_m']:.3f} m (r = {m['collision_radius_m']}), "
          f"collisions {m['collisions']} ticks, final E {m['final_E']:.4g}, {m['sim_speed']}x real time")
    if (at := m["diverged_at_s"]) is not None:
        print(f"formation sim: warning: the run diverged at t = {at:g} s: its states are not finite (NaN / inf) from "
              "then on, and its min distance and collisions count only the time before (metrics.json: "
              "diverged_at_s)", file=sys.stderr)
    print(f"report: {out}")
    return 0


def _write_faults(rows: list[dict], out: Path) -> None:
    from mocap_sim.report import FAULTS_FILE, strict_json

    (out / FAULTS_FILE).write_text(json.dumps(strict_json({"faults": rows}), indent=2, allow_nan=False) + "\n")


def fault_rows_of(result, instance: int = 0) -> list[dict]:
    """The fault report's rows of the faults a run ran (mocap_sim.simfaults.fault_rows)."""
    from mocap_sim.simfaults import fault_rows

    return fault_rows(result.scenario, result.t, result.E[:, instance], result.min_distance[:, instance],
                      result.params.dt)


def meets_faults(scenario, duration: float | None, dt: float | None) -> bool:
    """Whether an in-process run of ``duration`` s at step ``dt`` (None: the file's) meets a fault
    of its plan (of the kinds the simulator runs): a comparison's and a sweep's fault columns,
    which read "never" and "not by the end" over a run that met none (a plan whose faults all
    start after the run's end, of which `in_process_warnings` warns)."""
    from deploy.faults import late_fault_indices
    from mocap_sim.simfaults import SIM_FAULT_KINDS

    late = set(late_fault_indices(scenario, duration or scenario.spec.duration_s, dt or scenario.dt, True))
    return any(f.kind in SIM_FAULT_KINDS and k not in late for k, f in enumerate(scenario.spec.faults))


def run_fault_totals(result) -> dict:
    """A single run's fault figures, as a sweep's and a comparison's columns take them:
    ``faults_max_E``, the largest max E during a fault, and ``faults_recover_max_s``, the longest
    recovery (None: a fault not recovered from by the end of the run)."""
    from mocap_sim.simfaults import fault_totals

    totals = fault_totals([fault_rows_of(result)])
    return {key: totals[key] for key in ("faults_max_E", "faults_recover_max_s")}


def _batch(scenario, args, out: Path, common: dict) -> int:
    from mocap_sim.report import strict_json

    batch = run_batch(scenario, args.batch, args.seed, common, before_run=lambda: make_report_dir(out, "sim"))
    summary = batch.summary
    if args.overrides:
        summary["overrides"] = [o.text for o in args.overrides]
    (out / "batch.json").write_text(json.dumps(strict_json({"summary": summary, "instances": batch.per}), indent=2,
                                               allow_nan=False) + "\n")
    if faults := summary.get("faults"):
        from deploy.faults import format_batch_report

        print(format_batch_report(faults), file=sys.stderr)
    closest = summary["closest_instance"]
    _closest_report(scenario, batch.poses[closest:closest + 1], batch.seeds[closest], closest, batch.per[closest], out,
                    args, common)
    print(json.dumps(strict_json(summary), indent=2))
    print(f"report: {out}", file=sys.stderr)
    return 0


@dataclass
class Batch:
    """A batch's summary (batch.json's), each instance's metrics, its starts and mocap seeds."""

    summary: dict
    per: list
    poses: object
    seeds: list


def batch_starts(scenario, m: int, seed: int | None):
    """(seed, the M random starts, the M mocap seeds) of a batch of a scenario with a [randomize]
    table (check_batch checks it): the same for every run of the scenario with that seed (and so
    for every combination of a sweep that keeps its followers and its [randomize])."""
    from deploy.scenario import ScenarioError
    from mocap_sim.sim import random_initial_poses

    seed = seed if seed is not None else scenario.spec.randomize.seed
    try:
        poses = random_initial_poses(scenario, m, seed)
    except ValueError as exc:  # no room for the followers in the box
        raise ScenarioError(f"{scenario.source}: $.randomize: {exc}") from None
    return seed, poses, [scenario.spec.mocap.seed + seed * 100_003 + k for k in range(m)]


def _need_randomize(scenario) -> None:
    from deploy.scenario import ScenarioError

    if scenario.spec.randomize is None:
        raise ScenarioError(f"{scenario.source}: $.randomize: --batch needs a [randomize] table, the box its random "
                            "follower starts are drawn from: x = [min, max] and y = [min, max] (m; optional theta, "
                            "min_clearance_m, seed)")


def check_batch(scenario, m: int, seed: int | None, common: dict):
    """A batch of M instances of ``scenario`` checked before it runs: it needs a [randomize] table
    (said before the size: a scenario without one cannot batch at any size), a size whose
    per-tick metrics fit, and room for the followers in the box; its starts (batch_starts)."""
    from mocap_sim.sim import check_size, tick_count

    _need_randomize(scenario)
    check_size(tick_count(common.get("duration") or scenario.spec.duration_s, common.get("dt") or scenario.dt), m)
    return batch_starts(scenario, m, seed)


def run_batch(scenario, m: int, seed: int | None, common: dict, before_run=None, label: str | None = None,
              progress: bool = True) -> Batch:
    """M instances of ``scenario`` from random follower starts (``formation sim --batch``), summed up."""
    import numpy as np

    from deploy.progress import Progress
    from mocap_sim.sim import simulate

    seed, poses, seeds = check_batch(scenario, m, seed, common)
    if before_run is not None:
        before_run()
    result = simulate(scenario, initial_poses=poses, seeds=seeds, quiet=True, record=False,
                      progress=Progress(label or f"batch {m} x {scenario.name}", enabled=None if progress else False),
                      **common)
    per = [result.metrics(k) for k in range(m)]
    for p in per:  # one wall clock for the whole batch: no instance has a time of its own
        del p["wall_time_s"], p["sim_speed"]
    settle = [p["settle_time_s"] for p in per if p["settle_time_s"] is not None]
    observers = [p["observer_settle_time_s"] for p in per if p["observer_settle_time_s"] is not None]
    closest = int(np.argmin([p["min_distance_m"] for p in per]))
    summary = {
        "scenario": scenario.name, "instances": m, "seed": seed,
        "controller": result.params.controller.name, "gain": result.gain_mode,
        "duration_s": per[0]["duration_s"], "dt_s": per[0]["dt_s"],
        "instances_with_collisions": int(sum(p["collisions"] > 0 for p in per)),
        "instances_diverged": int(sum(p["diverged_at_s"] is not None for p in per)),
        "min_distance_m": per[closest]["min_distance_m"],
        "closest_instance": closest,
        "closest_at_s": per[closest].get("closest_at_s"),
        "collision_radius_m": result.params.apf.r,
        "settled_fraction": len(settle) / m,
        "settle_time_s_median": round(float(np.median(settle)), 6) if settle else None,  # as settle times are
        "settle_time_s_max": max(settle) if settle else None,
        "observers_settled_fraction": len(observers) / m,
        "observer_settle_time_s_max": max(observers) if observers else None,
        "max_abs_v": max(p["max_abs_v"] for p in per),
        "max_abs_w": max(p["max_abs_w"] for p in per),
        "wall_time_s": round(result.wall_time_s, 3),
        "follower_steps_per_s": round(m * scenario.n_followers * len(result.t) / result.wall_time_s),
    }
    from mocap_sim.simfaults import batch_fault_rows, fault_totals, runs_faults

    runs = [fault_rows_of(result, k) for k in range(m)] if runs_faults(scenario) else []
    if any(runs):  # (the same faults in every instance; none when the run ends before them)
        # the plan's faults it ran: each instance's fault report, and each fault over the batch
        for p, rows in zip(per, runs):
            p["faults"] = rows
        summary |= fault_totals(runs)
        summary["faults"] = batch_fault_rows(runs)
    return Batch(summary, per, poses, seeds)


def _closest_report(scenario, poses, seed: int, m: int, batch_metrics: dict, out: Path, args, common: dict) -> None:
    """The full report (metrics.json, timeseries.csv, figures) of the batch's closest call, in
    ``out/instance-<m>``: instance m run again alone (a batch gives the numbers of single runs)."""
    from mocap_sim.report import run_from_sim, strict_json, write_report
    from mocap_sim.sim import simulate

    alone = simulate(scenario, initial_poses=poses, seeds=[seed], quiet=True, record=True, **common)
    m_alone = alone.metrics()
    if "faults" in batch_metrics:
        m_alone["faults"] = fault_rows_of(alone)
    # (compared as batch.json has them: a diverged run's NaN is null in the batch and alone)
    differs = [k for k, v in batch_metrics.items() if strict_json(m_alone.get(k)) != strict_json(v)]
    if differs:  # cannot happen unless the simulator breaks its batch = single runs property
        print(f"formation sim: warning: instance {m} alone differs from the batch in {', '.join(differs)}",
              file=sys.stderr)
    run = run_from_sim(alone)  # (its metrics: alone's, and the closest pair)
    run.metrics["instance"] = m
    write_report(run, out / f"instance-{m}", figures=not args.no_figures, warn=_warn)
    if m_alone.get("faults"):
        _write_faults(m_alone["faults"], out / f"instance-{m}")
