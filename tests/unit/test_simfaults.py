"""A fault plan's link faults in the in-process simulator (mocap_sim.simfaults). That they give
the lockstep fleet's run is tests/faults/test_faults.py's; here: which links count at which tick."""

import subprocess
import sys

import numpy as np
import pytest

from agents.core.loss import sample_lost
from deploy.scenario import parse_scenario
from mocap_sim.simfaults import LinkSchedule, _first_tick_at
from mocap_sim.sim import simulate
from tests.faults.helpers import FORMATION, with_faults


def _schedule(plan, dt=0.01):
    return LinkSchedule(parse_scenario(with_faults(FORMATION, plan)), dt)  # leader -> 1, 1-2, 2-3


@pytest.mark.parametrize("t, dt, k", [(1.0, 0.01, 100), (1.005, 0.01, 101), (0.0, 0.01, 0), (0.3, 0.1, 3),
                                      (0.7, 0.1, 7), (2.9999999999, 0.01, 300)])
def test_a_fault_time_is_met_at_the_first_tick_at_or_after_it(t, dt, k):
    assert _first_tick_at(t, dt) == k
    assert k * dt >= t - 1e-9 and (k == 0 or (k - 1) * dt < t - 1e-9)


def test_a_drop_counts_no_tick_from_its_start_to_its_end_that_tick_included():
    s = _schedule([{"at": 1.0, "kind": "drop_link", "link": [1, 2], "duration": 0.5}])
    assert s.at(99) is None and s.at(151) is None
    for k in (100, 125, 150):  # (150: restored in the hold, no sample of tick 149 yet)
        a, b = s.at(k)
        assert a[0, 1] == a[1, 0] == 0.0 and a[1, 2] == a[2, 1] == 1.0 and b.tolist() == [1.0, 0.0, 0.0]


def test_a_lossy_link_loses_the_samples_sample_lost_picks_and_a_drop_under_it_wins():
    s = _schedule([{"at": 1.0, "kind": "lossy_link", "link": [2, 3], "duration": 1.0, "loss": 0.5},
                   {"at": 1.5, "kind": "drop_link", "link": [3, 2], "duration": 0.2}])
    lost_32, lost_23 = [], []
    for k in range(100, 200):
        got = s.at(k)
        assert got is not None
        a = got[0]
        if 150 <= k <= 170:
            assert a[1, 2] == a[2, 1] == 0.0
            continue
        stamp = (k - 1) * 0.01 + 0.01
        assert (a[1, 2] == 0.0) == sample_lost(0.5, 0, 2, 3, stamp)  # follower 2's link from 3 (fault 0)
        assert (a[2, 1] == 0.0) == sample_lost(0.5, 0, 3, 2, stamp)
        lost_32.append(a[1, 2] == 0.0)
        lost_23.append(a[2, 1] == 0.0)
        assert a[0, 1] == a[1, 0] == 1.0  # the other edge untouched
    assert 0.3 < np.mean(lost_32) < 0.7 and 0.3 < np.mean(lost_23) < 0.7 and lost_32 != lost_23
    assert s.at(200) is None  # ended: nothing lost at its end tick


def test_of_two_lossy_faults_on_a_link_the_larger_loss_counts_with_its_seed():
    s = _schedule([{"at": 1.0, "kind": "lossy_leader_link", "duration": 1.0, "loss": 0.2},
                   {"at": 1.0, "kind": "lossy_leader_link", "robot": 1, "duration": 1.0, "loss": 0.9}])
    lost = [s.at(k)[1][0] == 0.0 for k in range(100, 200)]
    assert lost == [sample_lost(0.9, 1, 1, 0, (k - 1) * 0.01 + 0.01) for k in range(100, 200)]
    tie = _schedule([{"at": 1.0, "kind": "lossy_leader_link", "duration": 1.0, "loss": 0.5},
                     {"at": 1.0, "kind": "lossy_leader_link", "robot": 1, "duration": 1.0, "loss": 0.5}])
    assert [tie.at(k)[1][0] == 0.0 for k in range(100, 200)] == [
        sample_lost(0.5, 0, 1, 0, (k - 1) * 0.01 + 0.01) for k in range(100, 200)]  # the first in the plan


def test_other_kinds_are_not_scheduled_and_a_batch_runs_the_faults_of_a_single_run():
    text = with_faults(FORMATION, [{"at": 1.0, "kind": "kill", "robot": 3, "duration": 1.0},
                                   {"at": 0.5, "kind": "lossy_leader_link", "duration": 2.0, "loss": 0.5}])
    sc = parse_scenario(text)
    assert len(LinkSchedule(sc, 0.01).faults) == 1
    one = simulate(sc, duration=3.0)
    poses = np.repeat(sc.initial_poses[None], 3, axis=0)
    batch = simulate(sc, duration=3.0, initial_poses=poses, seeds=[0, 0, 0])
    assert np.array_equal(batch.E[:, 1], one.E[:, 0]) and np.array_equal(batch.E[:, 2], one.E[:, 0])
    assert not np.array_equal(one.E[:, 0], simulate(parse_scenario(FORMATION), duration=3.0).E[:, 0])


def test_formation_sim_warns_of_the_faults_it_leaves_out_only(tmp_path):
    path = tmp_path / "plan.toml"
    path.write_text(with_faults(FORMATION, [{"at": 1.0, "kind": "kill", "robot": 3, "duration": 1.0},
                                            {"at": 1.0, "kind": "restart_router", "duration": 1.0},
                                            {"at": 1.5, "kind": "garbage", "duration": 0.5},
                                            {"at": 1.0, "kind": "blind", "robot": 2, "duration": 1.0},
                                            {"at": 0.5, "kind": "drop_link", "link": [1, 2], "duration": 1.0}]))
    r = subprocess.run([sys.executable, "-m", "deploy.cli", "sim", str(path), "--duration", "2", "--no-figures",
                        "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    warned = [line for line in r.stderr.splitlines() if "[[faults]]" in line]
    assert warned == [f"formation sim: warning: {path}: its 2 [[faults]] of kind restart_router, garbage act only in "
                      "the distributed fleet (`formation run`); the in-process simulation runs without them (it runs "
                      "kill, restart, blind and the link faults: drop_link, drop_leader_link, lossy_link, "
                      "lossy_leader_link)"]
    only_links = tmp_path / "links.toml"
    only_links.write_text(with_faults(FORMATION, [{"at": 0.5, "kind": "drop_link", "link": [1, 2], "duration": 1.0}]))
    r = subprocess.run([sys.executable, "-m", "deploy.cli", "sim", str(only_links), "--duration", "2", "--no-figures",
                        "--out", str(tmp_path / "out2")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "[[faults]]" not in r.stderr, r.stderr


def test_formation_sim_reports_a_plans_link_faults_as_the_fleet_does_and_a_sweep_sums_them_up(tmp_path):
    """faults.json and the fault table of `formation sim` (the fleet report's rows and
    deploy.faults.window_figures); a sweep of the loss gets the largest max E and recovery."""
    import json

    path = tmp_path / "plan.toml"
    path.write_text(with_faults(FORMATION, [{"at": 12.0, "kind": "lossy_leader_link", "duration": 1.0, "loss": 0.8},
                                            {"at": 15.9, "kind": "drop_link", "link": [2, 3], "duration": 0.0}]))
    r = subprocess.run([sys.executable, "-m", "deploy.cli", "sim", str(path), "--duration", "16", "--no-figures",
                        "--out", str(tmp_path / "one")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    rows = json.loads((tmp_path / "one" / "faults.json").read_text())["faults"]
    assert [(x["fault"], x["kind"], x["robot"], x["peer"], x["start_s"], x["end_s"], x["detect_s"], x.get("loss"))
            for x in rows] == [(0, "lossy_leader_link", None, None, 12.0, 13.0, None, 0.8),
                               (1, "drop_link", 2, 3, 15.9, None, None, None)]
    assert rows[1]["recover_s"] is None  # (for good: not recovered from)
    assert rows[0]["max_E"] > 0 and rows[0]["min_distance_m"] > 0.165
    assert "| 0 | lossy_leader_link (80 %) | all | 12.00 | 13.00 | - |" in r.stdout
    r = subprocess.run([sys.executable, "-m", "deploy.cli", "sweep", str(path), "--vary", "faults.0.loss=0.8,0.2",
                        "--duration", "16", "--out", str(tmp_path / "sweep")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    swept = json.loads((tmp_path / "sweep" / "sweep.json").read_text())["rows"]
    assert swept[0]["metrics"]["faults_max_E"] == max(x["max_E"] for x in rows)
    assert swept[0]["metrics"]["faults_recover_max_s"] is None  # (the drop for good)
    assert swept[1]["metrics"]["faults_max_E"] != swept[0]["metrics"]["faults_max_E"]


def test_a_blind_takes_its_body_out_of_the_frames_until_its_duration_is_over_as_the_mocap_times_it():
    from mocap_sim.simfaults import BlindSchedule, fault_rows

    sc = parse_scenario(with_faults(FORMATION, [{"at": 1.005, "kind": "blind", "robot": 2, "duration": 0.5},
                                                {"at": 2.0, "kind": "blind", "robot": 0, "duration": 0.0}]))
    s = BlindSchedule(sc, 0.01)
    assert s.seen(100, 4) is None and s.seen(101, 4).tolist() == [True, True, False, True]  # (met at 1.01)
    assert s.seen(150, 4).tolist() == [True, True, False, True]
    assert s.seen(151, 4) is None  # 1.51 >= 1.01 + 0.5: seen again
    assert s.seen(200, 4).tolist() == [False, True, True, True] and s.seen(10_000, 4)[0] == False  # noqa: E712
    res = simulate(sc, duration=3.0)
    rows = fault_rows(sc, res.t, res.E[:, 0], res.min_distance[:, 0], 0.01)
    assert [(r["kind"], r["robot"], r["start_s"], r["end_s"]) for r in rows] == [("blind", 2, 1.01, 1.51),
                                                                                ("blind", 0, 2.0, None)]


def test_a_batch_runs_kills_and_restarts_as_single_runs_do():
    text = with_faults(FORMATION, [{"at": 0.5, "kind": "kill", "robot": 1, "duration": 0.0},
                                   {"at": 1.0, "kind": "restart", "robot": 1},
                                   {"at": 1.5, "kind": "kill", "robot": 3, "duration": 0.5}])
    sc = parse_scenario(text)
    starts = np.stack([sc.initial_poses, sc.initial_poses + [0.0, 0.1, 0.0], sc.initial_poses - [0.1, 0.0, 0.0]])
    batch = simulate(sc, duration=3.0, initial_poses=starts, seeds=[0, 0, 0])
    for m in range(3):
        one = simulate(sc, duration=3.0, initial_poses=starts[m:m + 1], seeds=[0])
        assert np.array_equal(batch.E[:, m], one.E[:, 0]), m
    dead = simulate(sc, duration=3.0).trajectory.cmd[:, 0]
    assert (dead[50:100, 1] == 0).all() and (dead[150:200, 3] == 0).all() and (dead[100:150, 1] != 0).any()


def test_fault_totals_count_a_run_recovered_only_from_every_fault():
    from mocap_sim.simfaults import fault_totals

    def row(recover, max_e):
        return {"recover_s": recover, "max_E": max_e}

    runs = [[row(1.0, 2.0), row(3.0, 5.0)], [row(None, 9.0), row(0.5, None)], [row(2.5, 1.0)]]
    assert fault_totals(runs) == {"faults_recovered_fraction": 2 / 3, "faults_recover_max_s": 3.0, "faults_max_E": 9.0}
    assert fault_totals([[row(None, 1.0)]]) == {"faults_recovered_fraction": 0.0, "faults_recover_max_s": None,
                                                "faults_max_E": 1.0}
    assert fault_totals([[]]) == {"faults_recovered_fraction": 1.0, "faults_recover_max_s": None, "faults_max_E": None}


def test_a_batch_reports_each_instances_faults_as_its_run_alone_and_each_fault_over_the_batch(tmp_path):
    """`formation sim --batch` with a plan: batch.json holds every instance's fault report (that of
    the instance run alone) and each fault summed up over the batch, printed as a table; the
    closest call's own report has its faults.json; a batch sweep gets the totals."""
    import json

    from deploy.commands.sim import batch_starts, fault_rows_of
    from deploy.faults import format_batch_report
    from tests.faults.helpers import AVOIDANCE

    path = tmp_path / "plan.toml"
    path.write_text(with_faults(AVOIDANCE, [{"at": 3.0, "kind": "drop_link", "link": [2, 3], "duration": 2.0},
                                            {"at": 6.0, "kind": "kill", "robot": 3, "duration": 1.0},
                                            {"at": 11.0, "kind": "lossy_leader_link", "duration": 0.0, "loss": 0.5}]))
    r = subprocess.run([sys.executable, "-m", "deploy.cli", "sim", str(path), "--batch", "3", "--duration", "12",
                        "--no-figures", "--out", str(tmp_path / "b")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "differs" not in r.stderr
    data = json.loads((tmp_path / "b" / "batch.json").read_text())
    summary, per = data["summary"], data["instances"]
    sc = parse_scenario(path.read_text(), str(path))
    _, poses, seeds = batch_starts(sc, 3, None)
    runs = []
    for m in range(3):
        alone = fault_rows_of(simulate(sc, duration=12.0, initial_poses=poses[m:m + 1], seeds=[seeds[m]]))
        assert per[m]["faults"] == alone, m
        runs.append(alone)
    faults = summary["faults"]
    assert [(f["fault"], f["kind"], f["start_s"], f["end_s"], f["instances"]) for f in faults] == [
        (0, "drop_link", 3.0, 5.0, 3), (1, "kill", 6.0, 7.0, 3), (2, "lossy_leader_link", 11.0, None, 3)]
    for f, rows in zip(faults, zip(*runs)):
        recover = [x["recover_s"] for x in rows if x["recover_s"] is not None]
        peaks = [x["max_E"] for x in rows]
        assert f["recovered"] == len(recover) and f["recover_s_max"] == max(recover, default=None)
        assert f["max_E_max"] == max(peaks) == peaks[f["max_E_instance"]]
        assert f["max_E_median"] == float(np.median(peaks))
        assert f["min_distance_m"] == min(x["min_distance_m"] for x in rows)
    assert faults[2]["recovered"] == 0 and faults[2]["loss"] == 0.5  # (still going at the end)
    assert summary["faults_recovered_fraction"] == 0.0 and summary["faults_recover_max_s"] is None
    assert summary["faults_max_E"] == max(f["max_E_max"] for f in faults)
    assert format_batch_report(faults) in r.stderr
    assert "| 2 | lossy_leader_link (50 %) | all | 11.00 | running | running | - / - |" in r.stderr
    closest = summary["closest_instance"]
    assert json.loads((tmp_path / "b" / f"instance-{closest}" / "faults.json").read_text())["faults"] == runs[closest]

    r = subprocess.run([sys.executable, "-m", "deploy.cli", "sweep", str(path), "--vary", "faults.2.at=11.0,20.0",
                        "--batch", "3", "--duration", "12", "--out", str(tmp_path / "s")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    rows = json.loads((tmp_path / "s" / "sweep.json").read_text())["rows"]
    assert rows[0]["metrics"]["faults_max_E"] == summary["faults_max_E"]
    assert rows[0]["metrics"]["faults_recovered_fraction"] == 0.0
    # the lossy fault after the run's end: every instance recovered from the other two
    assert rows[1]["metrics"]["faults_recovered_fraction"] == 1.0
    assert rows[1]["metrics"]["faults_recover_max_s"] == max(x["recover_s"] for alone in runs for x in alone[:2])


def test_formation_compare_gets_each_controllers_fault_figures(tmp_path):
    """compare.md with a plan the simulator runs: the largest max E during a fault and the longest
    recovery of each controller's run (mocap_sim.simfaults.fault_totals of its fault rows)."""
    from deploy.commands.sim import fault_rows_of
    from mocap_sim.simfaults import fault_totals

    path = tmp_path / "plan.toml"
    path.write_text(with_faults(FORMATION, [{"at": 2.0, "kind": "drop_leader_link", "duration": 1.0},
                                            {"at": 4.5, "kind": "kill", "robot": 2, "duration": 0.0}]))
    r = subprocess.run([sys.executable, "-m", "deploy.cli", "compare", str(path), "--duration", "5",
                        "--out", str(tmp_path / "c")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    lines = (tmp_path / "c" / "compare.md").read_text().splitlines()
    assert lines[2] == f"{path}, 5 s at dt = 0.01 s"  # (what was run)
    assert lines[4].endswith("| faults: max E | faults: recovered after (s) |")
    sc = parse_scenario(path.read_text(), str(path))
    for controller, gain in (("proposed", "dynamic"), ("jiang", "static")):
        totals = fault_totals([fault_rows_of(simulate(sc, controller=controller, gain=gain, duration=5.0))])
        assert totals["faults_recover_max_s"] is None  # (the kill, for good)
        row = next(x for x in lines if x.startswith(f"| {controller} | {'dynamic' if gain == 'dynamic' else 'no APF'} |"))
        assert row.endswith(f"| {totals['faults_max_E']:.4g} | not by the end |"), row
