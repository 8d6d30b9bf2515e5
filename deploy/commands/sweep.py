"""`formation sweep`: a scenario run in-process for every combination of the values of a few of
its fields (``--vary apf.R=0.5,0.6,0.7 --vary controller.alpha=0.3,1``), one table of results.

Each combination is the scenario with those fields set (deploy.overrides), checked as a file
holding them would be: every combination is checked before the first one runs. Without
``--batch`` each combination is one run from the scenario's own starts; with ``--batch M`` it is
M runs from random follower starts, the same M starts (and mocap seeds) for every combination
that keeps the followers and the [randomize] box, so the rows differ only by the values varied.

Writes into ``--out`` (default ``runs/sweep-<scenario>-<time>``): ``sweep.csv`` and
``sweep.md`` (one row per combination), ``sweep.json`` (the same rows, with each combination's
``formation sim`` command), and, for up to 12 single runs, ``sweep_E.png`` (E(t) of each).
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import sys
import time
from pathlib import Path

from agents.core.errors import FormationError
from deploy.argtypes import make_output_dir, non_negative_int, output_dir, positive_int
from deploy.commands.sim import DURATION, STEP
from deploy.overrides import add_set_option, describe, vary_arg

MAX_COMBINATIONS = 1000  # a sweep beyond is a typo (or a job for a script around `formation sim --set`)
MAX_PLOTTED = 12  # E(t) curves on one axis

# (column, metrics key) of a single run's row, and of a batch's (batch.json's summary keys)
# (a time to 10 ms, a tick of the paper's rate: 4 digits read a settle time of 149.96 s, 0.04 s
# before the end of a run, as 150, the run's length)
SINGLE = [("settle (s)", "settle_time_s"), ("observers settle (s)", "observer_settle_time_s"),
          ("min distance (m)", "min_distance_m"), ("closest at (s)", "closest_at_s"),
          ("collision ticks", "collisions"), ("diverged at (s)", "diverged_at_s"), ("final E", "final_E"),
          ("max abs v (m/s)", "max_abs_v"), ("max abs w (rad/s)", "max_abs_w")]
# a single run's with a plan of faults the simulator runs (mocap_sim.simfaults): over them, the largest
# max E during one and the longest recovery (null: one not recovered by the end of the run)
FAULTS = [("faults: max E", "faults_max_E"), ("faults: recovered after (s)", "faults_recover_max_s")]
# a batch's with such a plan (mocap_sim.simfaults.fault_totals): the share of its instances that
# recovered from every fault, the longest recovery in those, the largest max E in any
BATCH_FAULTS = [("faults: recovered", "faults_recovered_fraction"), ("faults: max E", "faults_max_E"),
                ("faults: recovered after, max (s)", "faults_recover_max_s")]
# (the settle times over the runs that settled; the closest call's time tells one at the random
# starts, t = 0, from one the controller let happen)
BATCH = [("runs with collisions", "instances_with_collisions"), ("runs diverged", "instances_diverged"),
         ("min distance (m)", "min_distance_m"), ("closest at (s)", "closest_at_s"),
         ("share settled", "settled_fraction"), ("settle median of those (s)", "settle_time_s_median"),
         ("settle max of those (s)", "settle_time_s_max"), ("share observers settled", "observers_settled_fraction"),
         ("max abs v (m/s)", "max_abs_v"), ("max abs w (rad/s)", "max_abs_w")]
TIMES = {"settle_time_s", "observer_settle_time_s", "closest_at_s", "diverged_at_s", "settle_time_s_median",
         "settle_time_s_max", "faults_recover_max_s"}


def add_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--vary", type=vary_arg, action="append", required=True, metavar="KEY=V1,V2,...",
                   help="a scenario field and the values to try, as the TOML spells them (apf.R=0.5,0.6,0.7; "
                        "graph.edges=[[1,2],[2,3]],[[1,2],[2,3],[1,3]]); repeatable: every combination runs")
    add_set_option(p)
    p.add_argument("--batch", type=positive_int, metavar="M",
                   help="each combination: M instances from random follower starts, the same M for every combination")
    p.add_argument("--seed", type=non_negative_int, help="mocap noise seed (batch: also the random starts)")
    p.add_argument("--duration", type=DURATION, help="simulated seconds (default: the scenario's)")
    p.add_argument("--dt", type=STEP, help="step in seconds (default: the scenario's mocap period)")
    p.add_argument("--out", type=output_dir, help="output directory (default runs/sweep-<scenario>-<time>)")
    p.add_argument("--jobs", type=positive_int, default=1, metavar="N",
                   help="run N combinations at a time, each in its own process (default 1; the results are the same)")


def _key(o) -> str:
    return ".".join(o.path)


def _value_text(o) -> str:
    return o.text.partition("=")[2]


def _cell(value, key: str = "") -> str:
    if value is None:
        return "never"
    if isinstance(value, float):
        return f"{value:.2f}" if key in TIMES else f"{value:.4g}"
    return str(value)


def combinations(args: argparse.Namespace) -> list[tuple]:
    """Every combination of the --vary values (the first --vary slowest), refused in one line when
    a key is varied twice or both set and varied, or when there are too many."""
    keys = [_key(v[0]) for v in args.vary]
    for k in keys:
        if keys.count(k) > 1:
            raise FormationError(f"--vary {k} is given twice: give all its values in one --vary")
        if k in {_key(o) for o in args.overrides}:
            raise FormationError(f"{k} is both --set and --vary")
    count = 1
    for v in args.vary:
        count *= len(v)
    if count > MAX_COMBINATIONS:
        raise FormationError(f"--vary gives {count} combinations, more than {MAX_COMBINATIONS}")
    return list(itertools.product(*args.vary))


def main(args: argparse.Namespace) -> int:
    from deploy.scenario import load_scenario, parse_scenario
    from mocap_sim.figures import compare_plot
    from mocap_sim.report import strict_json

    from deploy.commands.sim import check_batch, meets_faults

    combos = combinations(args)
    common = dict(dt=args.dt, duration=args.duration)
    base = load_scenario(args.scenario)  # (read once: a pipe has nothing left for a second read)
    scenarios = []
    for combo in combos:  # every combination checked before anything runs (a batch's too)
        sc = parse_scenario(base.text, str(args.scenario), [*args.overrides, *combo])
        sc.check_run(args.duration or sc.spec.duration_s, args.dt or sc.dt, step_from="--dt" if args.dt else None)
        sc.check_plan()
        if args.batch:
            check_batch(sc, args.batch, args.seed, common)
        scenarios.append(sc)
    _warn_once(scenarios, combos, args)
    out = Path(args.out) if args.out else Path("runs") / f"sweep-{base.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    make_output_dir(out)
    keys = [_key(v[0]) for v in args.vary]
    faulted = any(meets_faults(sc, args.duration, args.dt) for sc in scenarios)
    columns = BATCH + (BATCH_FAULTS if faulted else []) if args.batch else SINGLE + (FAULTS if faulted else [])
    plot = not args.batch and len(combos) <= MAX_PLOTTED
    tasks = [dict(text=base.text, source=str(args.scenario), overrides=[*args.overrides, *combo], batch=args.batch,
                  seed=args.seed, common=common, label=f"{n}/{len(combos)} {_label(combo)}", curve=plot)
             for n, combo in enumerate(combos, 1)]
    results = _run_all(tasks, args.jobs, scenarios)
    rows, curves = [], {}
    for combo, (m, curve) in zip(combos, results):
        if curve is not None:
            curves[_label(combo)] = curve
        rows.append({"values": {k: _value_text(o) for k, o in zip(keys, combo)},
                     "metrics": {key: m[key] for _, key in columns},
                     "command": _command(args, combo)})
    header = [*keys, *(name for name, _ in columns)]
    with (out / "sweep.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow([*keys, *(key for _, key in columns)])
        for r in rows:
            w.writerow([*r["values"].values(), *("" if v is None else v for v in r["metrics"].values())])
    table = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    table += ["| " + " | ".join([*(f"`{v}`" for v in r["values"].values()),
                                 *(_cell(v, k) for k, v in r["metrics"].items())]) + " |" for r in rows]
    what = f"batches of {args.batch} random starts (seed {results[0][0]['seed']})" if args.batch \
        else "one run each from the scenario's starts"
    intro = [f"# Sweep of {base.name}", "",
             f"`{args.scenario}`{' ' + describe(args.overrides) if args.overrides else ''}: {len(rows)} combinations, "
             f"{what}.", ""]
    (out / "sweep.md").write_text("\n".join(intro + table) + "\n")
    summary = {"scenario": base.name, "file": str(args.scenario), "set": [o.text for o in args.overrides],
               "vary": {k: [_value_text(o) for o in v] for k, v in zip(keys, args.vary)},
               "batch": args.batch, "seed": args.seed, "rows": rows}
    (out / "sweep.json").write_text(json.dumps(strict_json(summary), indent=2, allow_nan=False) + "\n")
    if curves:
        compare_plot(curves, f"{base.name}: sweep", out / "sweep_E.png")
    print("\n".join(table))
    print(f"report: {out}", file=sys.stderr)
    return 0


def _label(combo) -> str:
    return " ".join(o.text for o in combo)


def run_combination(text: str, source: str, overrides: list, batch: int | None, seed: int | None, common: dict,
                    label: str, curve: bool, progress: bool = True, scenario=None):
    """(metrics, (t, E) or None) of one combination: its batch's summary, or its single run's
    metrics.json (and E(t) if ``curve``). A function of its arguments alone, so a pool's worker
    gives what the sweep's own process would; ``scenario``, the combination already parsed from
    them, spares the serial sweep a second parse."""
    from deploy.commands.sim import run_batch
    from deploy.progress import Progress
    from deploy.scenario import parse_scenario
    from mocap_sim.sim import simulate

    sc = scenario if scenario is not None else parse_scenario(text, source, overrides)
    if batch:
        return run_batch(sc, batch, seed, common, label=label, progress=progress).summary, None
    from deploy.commands.sim import run_fault_totals

    res = simulate(sc, seeds=[seed] if seed is not None else None, record=False, quiet=True,
                   progress=Progress(label, enabled=None if progress else False), **common)
    m = res.metrics() | run_fault_totals(res)
    return m, ((res.t, res.E[:, 0]) if curve else None)


def _run_all(tasks: list[dict], jobs: int, scenarios: list) -> list:
    """Every combination's result, in order: here, one after the other (with a progress bar) from
    its parsed ``scenarios``, or in ``jobs`` worker processes (a line as each ends), each parsing
    its own."""
    if jobs <= 1 or len(tasks) <= 1:
        return [run_combination(**task, scenario=sc) for task, sc in zip(tasks, scenarios)]
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    results: list = [None] * len(tasks)
    # spawn: a worker starts clean (no copy of this process's threads or locks)
    with ProcessPoolExecutor(max_workers=min(jobs, len(tasks)), mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = {pool.submit(run_combination, **task, progress=False): k for k, task in enumerate(tasks)}
        try:
            for done, future in enumerate(as_completed(futures), 1):
                k = futures[future]
                results[k] = future.result()
                print(f"sweep: {done}/{len(tasks)} done ({tasks[k]['label'].partition(' ')[2]})", file=sys.stderr,
                      flush=True)
        except BaseException:
            pool.shutdown(wait=True, cancel_futures=True)
            raise
    return results


def _command(args, combo) -> str:
    """The `formation sim` command that runs one combination alone (a batch: the same batch)."""
    import shlex

    parts = ["formation", "sim", str(args.scenario)]
    for o in [*args.overrides, *combo]:
        parts += ["--set", o.text]
    for flag, value in (("--batch", args.batch), ("--seed", args.seed), ("--duration", args.duration),
                        ("--dt", args.dt)):
        if value is not None:
            parts += [flag, str(value)]
    return shlex.join(parts)


def _warn_once(scenarios, combos, args) -> None:
    """Every combination's start warnings, each line once: a line that every combination gives is
    said without a label, the others with their combination's."""
    from deploy.commands.sim import in_process_warnings

    # (each line names its scenario as the file with its --set and --vary: named here as the file
    # with the --set, the combination's label saying the rest)
    fixed = f"{args.scenario} with {describe(args.overrides)}" if args.overrides else str(args.scenario)
    lines = [[line.replace(sc.source, fixed) for line in in_process_warnings(sc, dt=args.dt, duration=args.duration)]
             for sc in scenarios]
    seen = set()
    for sc_lines, combo in zip(lines, combos):
        for line in sc_lines:
            if line in seen:
                continue
            seen.add(line)
            common = all(line in other for other in lines)
            where = "" if common else f"[{_label(combo)}] "
            print(f"formation sweep: warning: {where}{line}", file=sys.stderr)
