"""`formation bench fleet --floor` runs its stub fleet (real router and processes) and reports
every figure; the figures themselves are benchmarks, not asserted here beyond being sane."""

import os

import pytest

from deploy.bench_floor import measure_floor
from deploy.procs import children_of


@pytest.mark.parametrize("command_only", [False, True], ids=["three messages", "command only"])
def test_the_floor_bench_measures_a_stub_fleet_and_stops_it(command_only):
    r = measure_floor(2, 50.0, 2.0, warmup=1.0, command_only=command_only)
    assert r["followers"] == 2 and r["floor"] is True and r["command_only"] is command_only
    assert r["ticks"] >= 80  # 2 s at 50 Hz, give or take scheduling
    assert 0.0 < r["p50_ms"] <= r["p99_ms"]
    assert 0.0 <= r["missed_ratio"] < 0.5  # nearly every stub answers in time on an idle loopback
    assert all(r["cpu_percent_mean"][role] is not None for role in ("router", "follower", "mocap"))
    assert not children_of(os.getpid())  # every stub process was stopped


def test_the_fleet_bench_runs_a_real_fleet_and_reports_every_figure():
    from deploy.bench_fleet import measure

    r = measure(2, 50.0, 2.0)
    assert r["followers"] == 2 and r["ticks"] > 0
    assert 0.0 < r["p50_ms"] <= r["p99_ms"]
    assert 0.0 <= r["missed_ratio"] <= 1.0
    assert {"follower", "leader", "mocap", "router"} <= set(r["processes"])
    assert r["processes"]["follower"]["processes"] == 2
    assert not children_of(os.getpid())
