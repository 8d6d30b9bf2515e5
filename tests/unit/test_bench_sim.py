"""`formation bench sim`: the bracketed law_step figure is the kept run's own."""

import argparse
import json
import time

import numpy as np

import mocap_sim.sim as sim_module
from deploy.commands import bench


def test_law_step_is_timed_in_the_runs_whose_best_is_kept(monkeypatch, capsys):
    """No extra run for the law's share: every simulate() call is one of the --repeat runs, and
    each row's time in law_step is part of that row's own tick (a separate run on a noisy machine
    gave more µs in law_step than the whole tick: 179.2 (199.0))."""
    calls = []

    def fake_law_step(*_a, **_kw):
        time.sleep(0.001 * (1 + len(calls) % 3))  # runs of different speeds

    def fake_simulate(scenario, **_kw):
        calls.append(scenario.name)
        wall0 = time.perf_counter()
        for _ in range(5):
            sim_module.law_step(None, None, None)  # through the module, as simulate calls it
        t = np.arange(5) * 0.01
        return argparse.Namespace(t=t, wall_time_s=time.perf_counter() - wall0)

    monkeypatch.setattr(sim_module, "law_step", fake_law_step)
    monkeypatch.setattr(sim_module, "simulate", fake_simulate)
    assert bench.bench_sim(argparse.Namespace(json=True, batch=2, repeat=3)) == 0
    rows = json.loads(capsys.readouterr().out)["sim"]
    assert len(calls) == 3 * 3  # 3 cases x --repeat, nothing more
    singles = [r for r in rows if "law_us_per_tick" in r]
    assert len(singles) == 2
    for r in singles:
        assert 0 < r["law_us_per_tick"] <= r["tick_us"], r
    assert sim_module.law_step is fake_law_step  # put back after the runs
