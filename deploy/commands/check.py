"""`formation check SCENARIO [--set KEY=VALUE ...]`: check a scenario file without running it.

It loads the file as every command does (one line naming the file, the field and what is wrong,
exit 2), then checks it over its own ``duration_s`` and frame period as `formation run` and
`formation sim` would (the leader's path, the fault plan's kills and restarts, the faults the run
ends before), prints every warning those commands would print, and a line of what the file holds.
A warning does not fail the check (exit 0): a start that collides is allowed, for one; `--strict`
makes any warning exit 1.

A user's trial found the only way to check a file was `formation sim`, and that a sim shortened
with --duration skipped the warnings that depend on the leader's whole path.
"""

from __future__ import annotations

import argparse
import sys


def add_parser(p: argparse.ArgumentParser) -> None:
    from deploy.overrides import add_set_option

    p.formatter_class = argparse.RawDescriptionHelpFormatter
    p.description = __doc__
    p.add_argument("scenario", help="scenario TOML file")
    add_set_option(p)
    p.add_argument("--strict", action="store_true", help="exit 1 if there is any warning")


def warnings_of(scenario) -> list[str]:
    """Every warning the commands that run ``scenario`` give before they start, over its own
    duration and step: the in-process simulation's (deploy.commands.sim.in_process_warnings:
    the plan's fleet-only and late faults, the start warnings), `formation run`'s (the plan's
    faults that leave followers with no path to the leader; that a partition needs `--netns`)
    and, for real robots, the unsaturated line of `formation run --no-mocap` and `formation
    driver`."""
    from deploy.commands.sim import in_process_warnings
    from deploy.faults import late_fault_indices

    lines = in_process_warnings(scenario, dt=None, duration=None)
    not_run = late_fault_indices(scenario, scenario.spec.duration_s, scenario.dt, True)
    lines += [f"{line} (formation run)" for line in scenario.plan_cut_off_warnings(not_run=not_run)]
    if any(f.kind == "partition" for f in scenario.spec.faults):
        lines.append(f"{scenario.source}: its partition faults need `formation run --netns` (network namespaces, as "
                     "root): without it the run is refused")
    if (line := scenario.unsaturated_warning()) is not None:
        lines.append(f"{line} (for real robots: `formation run --no-mocap`, `formation driver`)")
    return lines


def main(args: argparse.Namespace) -> int:
    from deploy.scenario import load_scenario

    scenario = load_scenario(args.scenario, args.overrides)
    spec = scenario.spec
    scenario.check_run(spec.duration_s, scenario.dt)
    scenario.check_plan()
    lines = warnings_of(scenario)
    for line in lines:
        print(f"formation check: warning: {line}", file=sys.stderr)
    edges = len(spec.graph.edges)
    print(f"{scenario.source}: ok: {scenario.n_followers} follower{'s' if scenario.n_followers != 1 else ''}, "
          f"{len(spec.obstacles)} obstacle{'s' if len(spec.obstacles) != 1 else ''}, {edges} graph "
          f"edge{'s' if edges != 1 else ''} (pinned {', '.join(map(str, spec.graph.pinned))}), "
          f"{len(spec.faults)} planned fault{'s' if len(spec.faults) != 1 else ''}, {spec.duration_s:g} s at "
          f"{spec.mocap.rate_hz:g} Hz; {len(lines)} warning{'s' if len(lines) != 1 else ''}")
    return 1 if args.strict and lines else 0
