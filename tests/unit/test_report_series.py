"""What a report's series mean, tick by tick: gains, the observers' target, E_at, duration."""

import msgspec
import numpy as np
import pytest

from deploy.scenario import Scenario, parse_scenario
from mocap_sim import metrics
from mocap_sim.report import run_from_sim
from mocap_sim.sim import simulate

ONE_FOLLOWER = """
name = "one"
duration_s = 2.0
[leader]
pose = [0.0, 0.0, {leader_theta}]
v = "0.0"
w = "0.0"
[[followers]]
id = 1
pose = [0.5, 0.0, 0.0]
xi = [0.9, 0.0]
estimate = [0.0, 0.0, 0.0, 0.0, 0.0]
[[obstacles]]
id = 101
position = [0.5, 0.5]
[graph]
edges = []
pinned = [1]
[apf]
r = 0.33
R = 0.7
gain = "dynamic"
[controller]
alpha = 0.3
beta = 0.6
[mocap]
rate_hz = 100.0
"""


def _one(leader_theta: float = 0.0) -> Scenario:
    return parse_scenario(ONE_FOLLOWER.format(leader_theta=leader_theta), "<one>")


def test_gain_columns_are_the_gains_of_the_bodies_around_as_used_at_the_tick(monkeypatch):
    """A follower's gain_min/gain_max at tick k are over the bodies around it (its own slot,
    which never moves, left out, as the fleet's telemetry does) and are the gains that tick's
    command is made with (the state before the step, like the estimate of the same row)."""
    import mocap_sim.sim as sim_module

    used = []
    inner = sim_module.law_step

    def spy(state, inputs, params):
        used.append(np.array(state.gain))
        return inner(state, inputs, params)

    monkeypatch.setattr(sim_module, "law_step", spy)
    res = simulate(_one())
    gains = np.array(used)[:, 0]  # (T, B) of the one follower: leader, itself, the obstacle
    others = gains[:, [0, 2]]
    tr = res.trajectory
    assert np.array_equal(tr.gain_min[:, 0, 0], others.min(axis=-1))
    assert np.array_equal(tr.gain_max[:, 0, 0], others.max(axis=-1))
    # the case the old columns hid: both gains lowered below gain_init (1.0), the own slot at 1.0
    assert (tr.gain_max[:, 0, 0] < 1.0).any() and (gains[:, 1] == 1.0).all()
    assert tr.gain_min[0, 0, 0] == tr.gain_max[0, 0, 0] == 1.0  # tick 0: the initial gains


def test_observers_are_measured_against_what_the_leader_did():
    """With mocap dropout the leader stops while its pose is stale: the observers' target is then
    v_L = w_L = 0 (its applied command), not its reference."""
    from tests.conftest import SCENARIOS
    from deploy.scenario import load_scenario

    base = load_scenario(SCENARIOS / "paper-avoidance.toml")
    sc = Scenario(msgspec.structs.replace(base.spec, mocap=msgspec.structs.replace(base.spec.mocap, dropout=0.3)))
    res = simulate(sc, duration=4.0)
    run = run_from_sim(res)
    applied = res.trajectory.cmd[:, 0, 0]
    blind = (applied[:, 0] == 0.0) & (res.leader_ref[:, 0] != 0.0)
    assert blind.any()
    assert np.array_equal(run.leader_vw, applied)
    assert np.array_equal(run.leader_state[:, 3:], applied)
    assert np.array_equal(res.observer_error[:, 0], run.observer_error)  # the simulator's own series agrees
    v_err = np.abs(res.trajectory.est[:, 0, :, 3] - applied[:, None, 0]).max(axis=-1)
    assert (res.observer_error[:, 0] >= v_err).all()
    # and a recording's ticks without the leader's command fall back to its reference
    run.cmd[5, 0] = np.nan
    assert np.array_equal(run.leader_vw[5], res.leader_ref[5])


def test_e_at_is_at_5_s_then_every_10_s_to_the_end():
    assert metrics.e_at_times(4.99) == []
    assert metrics.e_at_times(9.99) == [5.0]
    assert metrics.e_at_times(130.0) == [5.0] + [10.0 * k for k in range(1, 14)]
    t = np.arange(0, 13001) * 0.01
    got = metrics.value_at(t, t * 2.0)
    assert list(got) == ["5", "10", "20", "30", "40", "50", "60", "70", "80", "90", "100", "110", "120", "130"]
    assert got["70"] == pytest.approx(140.0) and got["130"] == pytest.approx(260.0)


def test_e_at_only_inside_the_run_and_in_its_last_run_after_a_reset():
    t = np.arange(700, 2001) * 0.01  # a recording that starts at 7 s
    got = metrics.value_at(t, t)
    assert "5" not in got and got["10"] == pytest.approx(10.0) and got["20"] == pytest.approx(20.0)
    # a world reset at t = 12 s: the recording's second run goes from 0 to 8 s
    t = np.concatenate([np.arange(0, 1201) * 0.01, np.arange(0, 801) * 0.01])
    e = np.concatenate([np.full(1201, 1.0), np.full(801, 2.0)])
    assert metrics.value_at(t, e) == {"5": 2.0}
    assert metrics.simulated_seconds(t) == pytest.approx(20.0)
    assert metrics.last_segment(t) == 1201


def test_a_duration_between_ticks_ends_on_the_tick_before_it_as_the_mocap_stops():
    sc = _one()
    res = simulate(sc, duration=1.0, dt=0.03)
    assert res.t[-1] == pytest.approx(0.99) and res.metrics()["duration_s"] == pytest.approx(0.99)
    res = simulate(sc, duration=0.027, dt=0.01)  # round() made this 0.03 s: past the duration
    assert res.t[-1] == pytest.approx(0.02)
    assert simulate(sc, duration=1.0, dt=0.01).t[-1] == pytest.approx(1.0)  # whole ticks: to the end


def test_start_headings_are_wrapped():
    sc = _one(leader_theta=4.0)
    assert sc.initial_poses[0, 2] == pytest.approx(4.0 - 2 * np.pi)
    res = simulate(sc, duration=0.1)
    theta = res.trajectory.poses[:, 0, :, 2]
    assert (theta > -np.pi).all() and (theta <= np.pi).all()


def test_every_gain_is_kept_and_gains_csv_has_the_pairs_that_moved(tmp_path):
    from mocap_sim.report import write_report

    res = simulate(_one())
    gains = res.trajectory.gains[:, 0, 0]  # (T, B): leader, itself, obstacle 101
    assert np.isnan(gains[:, 1]).all() and np.isfinite(gains[:, [0, 2]]).all()
    assert np.array_equal(res.trajectory.gain_min[:, 0, 0], np.nanmin(gains, axis=-1))
    assert np.array_equal(res.trajectory.gain_max[:, 0, 0], np.nanmax(gains, axis=-1))
    write_report(run_from_sim(res), tmp_path, figures=False)
    lines = (tmp_path / "gains.csv").read_text().splitlines()
    assert lines[0] == "t,gain_1_0,gain_1_101"  # follower 1's gains for the leader and the obstacle
    table = np.loadtxt(tmp_path / "gains.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(table[:, 1:], gains[:, [0, 2]], rtol=1e-8)
    # a static gain never moves: the file has the times alone
    write_report(run_from_sim(simulate(_one(), gain="static")), tmp_path / "static", figures=False)
    assert (tmp_path / "static" / "gains.csv").read_text().splitlines()[0] == "t"


def test_a_recorded_runs_faults_are_shaded_in_the_E_and_distance_figures(tmp_path):
    """A bump in E(t) could not be matched to the fault that made it (user-journey review): the
    fault report's intervals are grey bands, each named; a fault still going runs to the end."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mocap_sim import figures

    run = run_from_sim(simulate(parse_scenario(ONE_FOLLOWER.format(leader_theta=0.0), "one.toml"), record=True))
    assert figures.fault_spans(run) == []  # a simulation has none
    run.metrics["faults"] = [
        {"fault": 0, "kind": "drop_link", "robot": 1, "peer": 2, "start_s": 0.5, "end_s": 1.0},
        {"fault": 1, "kind": "garbage", "robot": None, "peer": None, "start_s": 1.5, "end_s": None},
    ]
    assert figures.fault_spans(run) == [(0.5, 1.0, "#0 drop_link 1-2"), (1.5, float(run.t[-1]), "#1 garbage")]
    # a lossy fault's band names its loss, as the table does (it read "(0 % lost)": a user's trial)
    lossy = {"fault": 2, "kind": "lossy_link", "robot": 1, "peer": 2, "start_s": 0.2, "end_s": 0.4, "loss": 0.3}
    run.metrics["faults"].append(lossy)
    assert figures.fault_spans(run)[-1] == (0.2, 0.4, "#2 lossy_link 1-2 (30 % lost)")
    run.metrics["faults"].pop()
    fig, ax = plt.subplots()
    figures._shade_faults(ax, run)
    assert len(ax.patches) == 2 and [t.get_text() for t in ax.texts] == ["#0 drop_link 1-2", "#1 garbage"]
    plt.close(fig)
    figures.criterion(run, tmp_path / "E.png")
    figures.distances(run, tmp_path / "d.png")
    assert (tmp_path / "E.png").stat().st_size > 0 and (tmp_path / "d.png").stat().st_size > 0


def test_faults_that_start_together_share_one_label(tmp_path):
    """A fault sent with `formation fault` at the moment a plan's router restart started (both at
    t = 12.00 s) had its name written over the other's: one unreadable smudge in criterion_E.png."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mocap_sim import figures

    run = run_from_sim(simulate(parse_scenario(ONE_FOLLOWER.format(leader_theta=0.0), "one.toml"), record=True))
    run.metrics["faults"] = [
        {"fault": 0, "kind": "restart_router", "robot": None, "peer": None, "start_s": 0.5, "end_s": 0.6},
        {"fault": 1, "kind": "drop_link", "robot": 1, "peer": 2, "start_s": 0.5, "end_s": 1.0},
        {"fault": 2, "kind": "garbage", "robot": None, "peer": None, "start_s": 1.5, "end_s": None},
    ]
    fig, ax = plt.subplots()
    figures._shade_faults(ax, run)
    assert len(ax.patches) == 3
    assert [t.get_text() for t in ax.texts] == ["#0 restart_router, #1 drop_link 1-2", "#2 garbage"]
    plt.close(fig)


def test_the_fault_table_names_each_target_and_null_stands_for_none():
    """faults.json and the printed table: a fault on the whole fleet or without a peer has
    robot / peer null (the wire's -1 is not shown to people)."""
    from deploy.faults import format_report

    common = {"start_s": 1.0, "end_s": None, "detect_s": None, "recover_s": None, "max_E_before": None,
              "max_E": 0.5, "min_distance_m": 0.8}
    rows = [{"fault": 0, "kind": "drop_link", "robot": 1, "peer": 2, **common},
            {"fault": 1, "kind": "drop_link", "robot": 2, "peer": None, **common},
            {"fault": 2, "kind": "kill", "robot": 3, "peer": None, **common},
            {"fault": 3, "kind": "garbage", "robot": None, "peer": None, **common}]
    targets = [line.split(" | ")[2] for line in format_report(rows).splitlines()[2:]]
    assert targets == ["1-2", "2", "3", "all"]


def test_a_report_names_the_closest_pair_and_a_big_fleets_distances_figure_names_the_closest_pairs(tmp_path,
                                                                                                   scenarios_dir):
    """metrics.json says which pair came closest and when; the distance figure of a fleet with
    more pairs than colours (7 robots: 21 pairs) names, in colour, the 9 pairs that came closest
    and greys the others (it repeated 10 colours over them and left the 21st out of the legend)."""
    import json

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from deploy.generate import grid_scenario_toml
    from mocap_sim import figures
    from mocap_sim.report import write_report

    res = simulate(parse_scenario(grid_scenario_toml(6, duration_s=3.0), "six.toml"), record=True)
    run = run_from_sim(res)
    name, t_best, d_best = run.closest_pair()
    k = int(np.argmin(run.min_distance))
    assert d_best == run.min_distance[k] == run.metrics["min_distance_m"] and t_best == run.t[k]
    a, b = (int(x) for x in name.split("-"))
    assert np.linalg.norm(run.poses[k, a, :2] - run.poses[k, b, :2]) == pytest.approx(d_best, rel=1e-12)
    write_report(run, tmp_path, figures=False)
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert (saved["closest_pair"], saved["closest_at_s"]) == (name, round(t_best, 6))

    captured = {}
    real_legend = plt.Axes.legend

    def keep_labels(ax, *args, **kwargs):
        captured["labels"] = [t for t in ax.get_legend_handles_labels()[1]]
        return real_legend(ax, *args, **kwargs)

    plt.Axes.legend = keep_labels
    try:
        figures.distances(run, tmp_path / "d.png")
    finally:
        plt.Axes.legend = real_legend
    labels = captured["labels"]
    pairs = [x for x in labels if "-" in x and ":" not in x and "=" not in x]
    d = metrics.pair_distances(run.poses[..., :2], run.obstacles).min(axis=0)
    nearest = {metrics.pair_labels(list(range(7)), [])[j] for j in np.argsort(d)[:9]}
    assert len(pairs) == 9 and set(pairs) == nearest
    assert "other pairs" in labels and any(x.startswith(f"closest: {name}, ") for x in labels)


@pytest.mark.parametrize("controller, gain, expected", [
    ("proposed", None, "dynamic"), ("proposed", "static", "static"),
    ("proposed-no-apf", None, "none"), ("kanayama", "static", "none"), ("jiang", None, "none"),
])
def test_metrics_say_no_gain_for_a_law_without_the_apf(controller, gain, expected):
    """compare.md says "no APF" for these laws; metrics.json said the file's gain mode."""
    res = simulate(_one(), controller=controller, gain=gain, duration=0.1)
    assert res.metrics()["gain"] == expected
    # as a recording's report has it (its scenario names the law)
    sc = parse_scenario(ONE_FOLLOWER.format(leader_theta=0.0).replace("alpha = 0.3", f'name = "{controller}"\nalpha = 0.3'))
    assert sc.gain_mode() == ("dynamic" if expected != "none" else "none")


def test_the_fault_tables_times_have_the_same_decimals_down_a_column():
    """One table mixed 16.8, 5.27 and 2.119: each column of times now has fixed decimals."""
    from deploy.faults import format_report

    rows = [{"fault": 0, "kind": "kill", "robot": 3, "peer": None, "start_s": 16.8, "end_s": 21.8, "detect_s": 0.015,
             "recover_s": 2.119, "max_E_before": 0.065, "max_E": 2.4, "min_distance_m": 0.84},
            {"fault": 1, "kind": "restart", "robot": 3, "peer": None, "start_s": 5.27, "end_s": None, "detect_s": 0.4,
             "recover_s": None, "max_E_before": None, "max_E": 0.5, "min_distance_m": 0.8}]
    cells = [line.split(" | ")[3:7] for line in format_report(rows).splitlines()[2:]]
    # (in the order they started: fault 1 first)
    assert cells == [["5.27", "running", "0.400", "-"], ["16.80", "21.80", "0.015", "2.12"]]
