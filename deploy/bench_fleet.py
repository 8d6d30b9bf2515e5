"""`formation bench fleet`: latency and missed ticks of a real fleet, CPU and memory per process.

Runs ``formation run`` (headless, real time) on a generated grid scenario with N followers at the
given mocap rate for S seconds. The mocap measures, for every robot, the latency from a frame's
publication to the arrival of the command answering it, and counts missed ticks (the command
arrived after the next frame, or never); this module samples CPU % and RSS of every process of the
run from /proc while it runs.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from agents.core.errors import FormationError
from deploy.argtypes import bounded_float, positive_int
from deploy.launch import MOCAP_STATS
from deploy.procs import children_of, cpu_rss


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--followers", type=positive_int, default=10, metavar="N", help="followers (default 10)")
    p.add_argument("--rate", type=bounded_float(0.1, 1e4), default=100.0, metavar="HZ", help="mocap rate (default 100)")
    p.add_argument("--seconds", type=bounded_float(0.1, 1e5), default=20.0, metavar="S",
                   help="measured wall seconds (default 20)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--find-max", action="store_true",
                   help="grow N until more than 1 %% of ticks are missed at --rate, then bisect; report the largest N that held")
    p.add_argument("--floor", action="store_true",
                   help="the same topology with stub processes that compute nothing: the transport's floor")
    p.add_argument("--command-only", action="store_true",
                   help="with --floor: stubs exchange only the frame and the commands (the least a fleet can send)")


def _role(cmd: str) -> str:
    for role in ("follower", "leader", "mocap", "router", "record"):
        if f" {role} " in f" {cmd} ":
            return role
    return "other"


def measure(followers: int, rate: float, seconds: float) -> dict:
    from deploy.generate import grid_scenario_toml

    with tempfile.TemporaryDirectory(prefix="formation-bench-") as tmp:
        tmp_path = Path(tmp)
        scenario = tmp_path / f"grid-{followers}.toml"
        scenario.write_text(grid_scenario_toml(followers, rate_hz=rate, duration_s=1e6))
        import socket

        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        run_dir = tmp_path / "run"
        proc = subprocess.Popen([sys.executable, "-m", "deploy.cli", "run", str(scenario), "--headless",
                                 "--port", str(port), "--run-dir", str(run_dir)],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL)
        try:
            deadline = time.monotonic() + 60 + followers
            while time.monotonic() < deadline:
                kids = children_of(proc.pid)
                if sum(_role(c) == "follower" for c in kids.values()) >= followers and \
                        any(_role(c) == "mocap" for c in kids.values()):
                    break
                if proc.poll() is not None:
                    raise RuntimeError(f"the fleet exited early with {proc.returncode}")
                time.sleep(0.2)
            else:
                raise RuntimeError("the fleet did not start in time")
            # let the start-up barrier pass and the fleet settle into its rhythm
            time.sleep(3.0)
            start = {pid: cpu_rss(pid) for pid in kids}
            t0 = time.monotonic()
            rss_peak = {pid: 0.0 for pid in kids}
            while time.monotonic() - t0 < seconds:
                for pid in kids:
                    cr = cpu_rss(pid)
                    if cr is not None:
                        rss_peak[pid] = max(rss_peak[pid], cr[1])
                time.sleep(0.5)
            wall = time.monotonic() - t0
            end = {pid: cpu_rss(pid) for pid in kids}
        finally:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        stats = json.loads((run_dir / MOCAP_STATS).read_text())
    per_role: dict[str, dict] = {}
    for pid, cmd in kids.items():
        if start.get(pid) is None or end.get(pid) is None:
            continue
        role = _role(cmd)
        cpu = 100.0 * (end[pid][0] - start[pid][0]) / wall
        entry = per_role.setdefault(role, {"processes": 0, "cpu_percent": [], "rss_mib": []})
        entry["processes"] += 1
        entry["cpu_percent"].append(cpu)
        entry["rss_mib"].append(rss_peak[pid])
    summary = {role: {"processes": e["processes"],
                      "cpu_percent_mean": round(sum(e["cpu_percent"]) / len(e["cpu_percent"]), 1),
                      "cpu_percent_max": round(max(e["cpu_percent"]), 1),
                      "rss_mib_mean": round(sum(e["rss_mib"]) / len(e["rss_mib"]), 1)}
               for role, e in sorted(per_role.items())}
    overall = stats["all"]
    return {
        "followers": followers, "rate_hz": rate, "seconds": round(wall, 1), "ticks": stats["ticks"],
        "p50_ms": overall["p50_ms"], "p99_ms": overall["p99_ms"], "missed_ratio": overall["missed_ratio"],
        "processes": summary,
    }


def find_max(args: argparse.Namespace) -> int:
    """Grow N by 25 % until a run misses more than 1 % of its ticks, then bisect between the last
    N that held and the first that did not (each N measured once: the machine is noisy)."""
    results = []

    def holds(n: int) -> bool:
        r = measure(n, args.rate, args.seconds)
        results.append(r)
        print(f"N = {n}: p99 {r['p99_ms']:.2f} ms, missed {100 * r['missed_ratio']:.2f} %", file=sys.stderr)
        return r["missed_ratio"] <= 0.01

    held, failed = None, None
    n = max(1, args.followers)
    while failed is None:
        if holds(n):
            held, n = n, int(n * 1.25) + 1
        else:
            failed = n
    lo = held if held is not None else 0
    while failed - lo > 1:
        mid = (lo + failed) // 2
        if holds(mid):
            lo = mid
        else:
            failed = mid
    out = {"rate_hz": args.rate, "largest_n_held": lo or None, "first_n_missed": failed, "runs": results}
    print(json.dumps(out, indent=2))
    return 0


def run(args: argparse.Namespace) -> int:
    if args.command_only and not args.floor:
        raise FormationError("--command-only needs --floor")
    if args.floor:
        if args.find_max:
            raise FormationError("--floor and --find-max do not combine")
        from deploy.bench_floor import run_floor

        return run_floor(args)
    if args.find_max:
        return find_max(args)
    r = measure(args.followers, args.rate, args.seconds)
    if args.json:
        print(json.dumps(r, indent=2))
        return 0
    print("| followers | rate (Hz) | p50 (ms) | p99 (ms) | missed | follower CPU % (mean/max) | follower RSS (MiB) |")
    print("|---|---|---|---|---|---|---|")
    f = r["processes"].get("follower", {})
    print(f"| {r['followers']} | {r['rate_hz']:g} | {r['p50_ms']:.2f} | {r['p99_ms']:.2f} | "
          f"{100 * r['missed_ratio']:.2f} % | {f.get('cpu_percent_mean')}/{f.get('cpu_percent_max')} | "
          f"{f.get('rss_mib_mean')} |")
    for role, e in r["processes"].items():
        print(f"  {role}: {e}")
    return 0
