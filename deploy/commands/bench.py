"""`formation bench`: performance measurements whose figures go in the README.

``formation bench fleet`` (deploy/bench_fleet.py) and ``formation bench dashboard``
(dashboard/bench.py) measure the distributed fleet and the dashboard.

``formation bench sim`` measures the in-process simulator: the sim speed of paper-avoidance at
dt = 10 ms (what `formation sim` does, trajectory recorded), of a generated 100-follower grid, and
the throughput of a batch of 1000 paper-avoidance instances in follower-steps per second.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from deploy.argtypes import positive_int

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"


def add_parser(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="target", required=True, metavar="TARGET")
    s = sub.add_parser("sim", help="simulator speed and batch throughput")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.add_argument("--batch", type=positive_int, default=1000, help="batch size (default 1000)")
    s.add_argument("--repeat", type=positive_int, default=3, help="runs per figure; the best is kept (default 3)")
    from deploy import bench_fleet

    bench_fleet.add_arguments(sub.add_parser("fleet", help="latency, missed ticks, CPU and memory of a real fleet",
                                             description=bench_fleet.__doc__))
    from dashboard import bench as bench_dashboard

    bench_dashboard.add_arguments(sub.add_parser("dashboard", help="scene update rate and latency of the dashboard",
                                                 description=bench_dashboard.__doc__))


def main(args: argparse.Namespace) -> int:
    if args.target == "sim":
        return bench_sim(args)
    if args.target == "fleet":
        from deploy import bench_fleet

        return bench_fleet.run(args)
    if args.target == "dashboard":
        from dashboard import bench as bench_dashboard

        return bench_dashboard.run(args)
    raise SystemExit(f"unknown bench target {args.target}")


def bench_sim(args: argparse.Namespace) -> int:
    from deploy.generate import grid_scenario_toml
    from deploy.scenario import load_scenario, parse_scenario
    from mocap_sim.sim import random_initial_poses, simulate

    avoid = load_scenario(SCENARIOS / "paper-avoidance.toml")
    rows = []

    def best(fn):
        return max((fn() for _ in range(args.repeat)), key=lambda r: r["sim_speed"])

    def single(sc, label):
        def go():
            res, law_s = timing_law_step(lambda: simulate(sc, record=True))
            ticks = len(res.t)
            return {"case": label, "followers": sc.n_followers, "sim_s": float(res.t[-1]),
                    "wall_s": round(res.wall_time_s, 3), "sim_speed": round(float(res.t[-1]) / res.wall_time_s, 1),
                    "follower_steps_per_s": round(sc.n_followers * ticks / res.wall_time_s),
                    "tick_us": round(1e6 * res.wall_time_s / ticks, 1),
                    "law_us_per_tick": round(1e6 * law_s / ticks, 1)}
        return best(go)

    def timing_law_step(run):
        """run() with law_step timed from outside it, and the seconds spent in it: the law's share
        of that very run's ticks (the rest of a tick is the world, the mocap model, metrics and
        recording)."""
        import mocap_sim.sim as sim_module

        inner, spent = sim_module.law_step, [0.0]

        def timed(*a, **kw):
            t0 = time.perf_counter()
            try:
                return inner(*a, **kw)
            finally:
                spent[0] += time.perf_counter() - t0

        sim_module.law_step = timed
        try:
            res = run()
        finally:
            sim_module.law_step = inner
        return res, spent[0]

    rows.append(single(avoid, "paper-avoidance, dt 10 ms"))
    grid = parse_scenario(grid_scenario_toml(100, duration_s=10.0), "<grid-100>")
    rows.append(single(grid, "grid of 100 followers, dt 10 ms"))

    poses = random_initial_poses(avoid, args.batch, 0)

    def batch():
        res = simulate(avoid, initial_poses=poses, duration=5.0, record=False)
        ticks = len(res.t)
        return {"case": f"batch of {args.batch} paper-avoidance", "followers": avoid.n_followers * args.batch,
                "sim_s": float(res.t[-1]), "wall_s": round(res.wall_time_s, 3),
                "sim_speed": round(float(res.t[-1]) / res.wall_time_s, 2),
                "follower_steps_per_s": round(args.batch * avoid.n_followers * ticks / res.wall_time_s),
                "tick_us": round(1e6 * res.wall_time_s / ticks, 1)}

    rows.append(best(batch))
    if args.json:
        print(json.dumps({"sim": rows}, indent=2))
    else:
        print("| case | followers | simulated s | wall s | sim speed (x real time) | follower-steps/s | µs per tick (in law_step) |")
        print("|---|---|---|---|---|---|---|")
        for r in rows:
            per_tick = f"{r['tick_us']} ({r['law_us_per_tick']})" if "law_us_per_tick" in r else f"{r['tick_us']}"
            print(f"| {r['case']} | {r['followers']} | {r['sim_s']:g} | {r['wall_s']} | {r['sim_speed']} | "
                  f"{r['follower_steps_per_s']:,} | {per_tick} |")
    return 0
