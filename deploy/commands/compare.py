"""`formation compare`: every controller and both APF gain modes on one scenario (Figs. 6, 15)."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from deploy.argtypes import bounded_float, make_output_dir, output_dir
from deploy.overrides import add_set_option, describe

RUNS = [
    ("proposed", "dynamic"),
    ("proposed", "static"),
    ("proposed-no-apf", "static"),
    ("kanayama", "static"),
    ("jiang", "static"),
]


def add_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--out", type=output_dir, help="output directory (default runs/compare-<scenario>-<time>)")
    p.add_argument("--duration", type=bounded_float(1e-4, 1e6), help="simulated seconds (default: the scenario's)")
    add_set_option(p)


def _fmt(value, spec: str = ".2f", missing: str = "never") -> str:
    return missing if value is None else format(value, spec)


def main(args: argparse.Namespace) -> int:
    from deploy.commands.sim import in_process_warnings, meets_faults, run_fault_totals
    from deploy.progress import Progress
    from deploy.scenario import load_scenario
    from mocap_sim.figures import compare_plot
    from mocap_sim.sim import simulate

    scenario = load_scenario(args.scenario, args.overrides)
    scenario.check_run(args.duration or scenario.spec.duration_s, scenario.dt)  # before anything is made
    scenario.check_plan()
    for line in in_process_warnings(scenario, dt=None, duration=args.duration):  # (as `formation sim` says them)
        print(f"formation compare: warning: {line}", file=sys.stderr)
    for o in args.overrides:  # (taken, and then every run set them its own way, without a word)
        if o.path in (("controller", "name"), ("apf", "gain")):
            print(f"formation compare: warning: --set {o.text} has no effect: the comparison runs every controller "
                  "and both APF gain modes", file=sys.stderr)
    out = Path(args.out) if args.out else Path("runs") / f"compare-{scenario.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    make_output_dir(out)
    # with a plan of faults the simulator runs: over them, the largest max E during one and the
    # longest recovery (as a sweep's columns; "not by the end": one not recovered from by then)
    faulted = meets_faults(scenario, args.duration, None)
    rows = ["| controller | APF gain | settle time (s) | min distance (m) | collision ticks | max abs v (m/s) | max abs w (rad/s) | final E |"
            + (" faults: max E | faults: recovered after (s) |" if faulted else ""),
            "|---|---|---|---|---|---|---|---|" + ("---|---|" if faulted else "")]
    e_ctl: dict = {}
    e_gain: dict = {}
    for controller, gain in RUNS:
        res = simulate(scenario, controller=controller, gain=gain, duration=args.duration, quiet=True, record=False,
                       progress=Progress(f"{controller}/{gain}"))
        m = res.metrics()
        apf = gain if controller == "proposed" else "no APF"
        row = (f"| {controller} | {apf} | {_fmt(m['settle_time_s'])} | {m['min_distance_m']:.3f} | "
               f"{m['collisions']} | {m['max_abs_v']:.2f} | {m['max_abs_w']:.2f} | {m['final_E']:.3g} |")
        if faulted:
            totals = run_fault_totals(res)
            row += (f" {_fmt(totals['faults_max_E'], '.4g', '-')} | "
                    f"{_fmt(totals['faults_recover_max_s'], missing='not by the end')} |")
        rows.append(row)
        if controller == "proposed":
            e_gain[f"{gain} gain"] = (res.t, res.E[:, 0])
        if gain == "dynamic" or controller != "proposed":
            e_ctl[controller] = (res.t, res.E[:, 0])
    compare_plot(e_ctl, f"{scenario.name}: controllers (the comparison of Fig. 6)", out / "compare_controllers.png")
    compare_plot(e_gain, f"{scenario.name}: static vs dynamic APF gain (the comparison of Fig. 15)", out / "compare_gain.png")
    table = "\n".join(rows) + "\n"
    # what was run, as metrics.json and batch.json say it for `formation sim`
    ran = (f"{args.scenario}, {args.duration or scenario.spec.duration_s:g} s at dt = {scenario.dt:g} s"
           + (f", with {describe(args.overrides)}" if args.overrides else ""))
    (out / "compare.md").write_text(f"# {scenario.name}: controller comparison\n\n{ran}\n\n" + table)
    print(table)
    print(f"report: {out}")
    return 0
