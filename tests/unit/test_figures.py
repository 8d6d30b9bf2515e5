"""Figures of a run that diverged: drawn (non-finite values left out, huge ones clipped), and a
figure that still fails is named in one line while the others and the metrics are written. What
the paper scenarios' figures show: every pair of distances.png drawn or said to be off the plot,
the estimation errors beside the estimates."""

import subprocess
import sys

import numpy as np
import pytest

from deploy.scenario import load_scenario, parse_scenario
from mocap_sim import figures, metrics
from mocap_sim.report import FIGURE_FILES, run_from_sim, write_report
from mocap_sim.sim import simulate
from tests.support import one_follower_toml

ONE = one_follower_toml()


def _diverged_run():
    run = run_from_sim(simulate(parse_scenario(ONE, "<one>"), record=True))
    # what a run that blew up holds (paper-avoidance at dt = 10 s): estimates of +-6e307 (whose
    # range overflows a float), then inf and NaN, a pose gone to inf
    run.est[10:20, :, 0] = 6e307
    run.est[10:20, :, 1] = -6e307
    run.est[20:30] = np.inf
    run.est[30:] = np.nan
    run.poses[40:, 1] = np.inf
    run.cmd[35:, 1] = -np.inf
    return run


def test_a_diverged_run_gets_every_figure(tmp_path, scenarios_dir):
    # paper-avoidance at dt = 10 s: estimates of +-6e307 and inf (their range overflows a float);
    # before, OverflowError (cannot convert float infinity to integer) in matplotlib's ticks
    with np.errstate(all="ignore"):
        res = simulate(load_scenario(scenarios_dir / "paper-avoidance.toml"), dt=10.0, duration=2000.0, record=True)
    run = run_from_sim(res)
    assert not np.isfinite(run.est).all() and np.nanmax(np.abs(run.est[np.isfinite(run.est)])) > 1e300
    problems = []
    for draw, name in zip((figures.trajectories, figures.criterion, figures.estimates, figures.formation_errors,
                           figures.input_errors, figures.distances), FIGURE_FILES, strict=True):
        with np.errstate(all="ignore"):
            try:
                draw(run, tmp_path / name)
            except Exception as exc:  # noqa: BLE001 - the test names which failed
                problems.append(f"{name}: {type(exc).__name__}: {exc}")
    assert problems == []
    assert all((tmp_path / name).stat().st_size > 0 for name in FIGURE_FILES)
    synthetic = tmp_path / "synthetic"  # inf, NaN and 6e307 in every kind of series
    synthetic.mkdir()
    assert figures.all_figures(_diverged_run(), synthetic) == []


def test_a_figure_that_fails_is_named_and_the_others_are_written(tmp_path, monkeypatch):
    def broken(run, path):
        path.write_bytes(b"half")
        raise ValueError("arange: cannot\ncompute length")

    monkeypatch.setattr(figures, "estimates", broken)
    lines = []
    with np.errstate(all="ignore"):  # (the series of the inf pose: not what this tests)
        write_report(_diverged_run(), tmp_path, warn=lines.append)
    assert lines == [f"{tmp_path / 'estimates.png'}: not drawn: ValueError: arange: cannot compute length"]
    assert not (tmp_path / "estimates.png").exists()
    assert all((tmp_path / name).exists() for name in FIGURE_FILES if name != "estimates.png")
    assert (tmp_path / "metrics.json").exists()


def test_an_unstable_step_ends_in_a_full_report_and_exit_0(tmp_path, scenarios_dir):
    """`formation sim paper-avoidance.toml --dt 10 --duration 2000` diverges: it ended in a
    traceback from tight_layout (exit 1, a partial report)."""
    out = tmp_path / "o"
    done = subprocess.run([sys.executable, "-m", "deploy.cli", "sim", str(scenarios_dir / "paper-avoidance.toml"),
                           "--dt", "10", "--duration", "2000", "--out", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "Traceback" not in done.stderr
    assert all((out / name).exists() for name in FIGURE_FILES)


@pytest.fixture(autouse=True)
def _close_figures():
    """The figures _drawn caught are closed after each test: left open, they added up across the
    suite past matplotlib's 20, whose warning (an error here) then failed other files' tests."""
    yield
    import matplotlib.pyplot as plt

    plt.close("all")


def _drawn(monkeypatch, draw, run, path):
    """The matplotlib figure ``draw`` makes for ``run``, caught before it is saved (and closed
    after the test)."""
    caught = []
    monkeypatch.setattr(figures, "_save", lambda fig, _path: caught.append(fig))
    draw(run, path)
    assert len(caught) == 1
    return caught[0]


def test_distances_name_the_pairs_that_stay_above_the_plot(tmp_path, monkeypatch, scenarios_dir):
    """distances.png cuts its axis at max(3 R, 5th percentile + R): paper-avoidance's leader and
    followers 1 and 3 (2.24 m apart once formed, over 2.1 m all along) were in the legend but
    never drawn. Their entries now say they are off the plot; the others are named as before."""
    run = run_from_sim(simulate(load_scenario(scenarios_dir / "paper-avoidance.toml"), duration=30.0, record=True))
    fig = _drawn(monkeypatch, figures.distances, run, tmp_path / "d.png")
    ax = fig.axes[0]
    top = ax.get_ylim()[1]
    assert top == pytest.approx(2.1)
    labels = [text.get_text() for text in ax.get_legend().get_texts()]
    assert "0-1 (> 2.10 m all along: off the plot)" in labels
    assert "0-3 (> 2.10 m all along: off the plot)" in labels
    assert "1-2" in labels and "2-o101" in labels
    pairs = metrics.pair_distances(run.poses[..., :2], run.obstacles)
    names = metrics.pair_labels(list(range(run.poses.shape[1])), run.obstacle_ids)
    for k, name in enumerate(names):  # off the plot exactly when the pair never came below the top
        assert (f"{name} (> 2.10 m all along: off the plot)" in labels) == bool(np.nanmin(pairs[:, k]) > top)


def test_estimates_show_each_error_on_a_log_axis_with_the_settle_line(tmp_path, monkeypatch, scenarios_dir):
    """estimates.png drew the truth first, under the estimates: once they agreed the last
    follower's curve hid the others and the truth, and the convergence (about 1 s) was a few
    pixels of the run's axis. Each panel now has the estimation errors beside it, on a log
    axis with the observers' 0.05, and the truth is drawn on top."""
    run = run_from_sim(simulate(load_scenario(scenarios_dir / "paper-formation.toml"), duration=5.0, record=True))
    fig = _drawn(monkeypatch, figures.estimates, run, tmp_path / "e.png")
    assert len(fig.axes) == 10
    states, errors = fig.axes[0::2], fig.axes[1::2]
    for ax in errors:
        assert ax.get_yscale() == "log"
        flat = [line for line in ax.get_lines() if np.allclose(line.get_ydata(), metrics.SETTLE_OBSERVER)]
        assert len(flat) == 1
    for k, ax in enumerate(states):
        lines = ax.get_lines()
        truth = [line for line in lines if line.get_label() == "leader (true)"]
        assert len(truth) == 1 and truth[0].get_zorder() > max(line.get_zorder() for line in lines if line is not truth[0])
        np.testing.assert_allclose(truth[0].get_ydata(), run.leader_state[:, k])
    # the error curves are |estimate - truth| (heading wrapped), floored for the log axis
    expect = np.abs(run.est[:, 0, 2] - run.leader_state[:, 2])
    expect = np.minimum(expect, 2 * np.pi - expect)
    np.testing.assert_allclose(errors[2].get_lines()[0].get_ydata(), np.maximum(expect, figures.ERROR_FLOOR), atol=1e-12)
    # estimates that stay within 0.01-0.05 of the truth: the line stays within the axes, not on
    # their top edge (where the errors' own range put it, unseen)
    run.est[:] = run.leader_state[:, None, :] + np.linspace(0.01, 0.05, len(run.t))[:, None, None]
    fig = _drawn(monkeypatch, figures.estimates, run, tmp_path / "e2.png")
    assert all(ax.get_ylim()[1] >= 2 * metrics.SETTLE_OBSERVER for ax in fig.axes[1::2])


def test_trajectories_mark_each_followers_slot_at_the_end(tmp_path, monkeypatch, scenarios_dir):
    """trajectories.png promised the final formation and drew none: each follower's slot
    p_L + Xi_i at the last tick is now an x in its colour, so one stuck off its slot shows."""
    run = run_from_sim(simulate(load_scenario(scenarios_dir / "paper-avoidance.toml"), duration=5.0, record=True))
    fig = _drawn(monkeypatch, figures.trajectories, run, tmp_path / "t.png")
    marks = [line for line in fig.axes[0].get_lines() if line.get_marker() == "x"]
    assert len(marks) == run.n_followers
    got = np.array([[line.get_xdata()[0], line.get_ydata()[0]] for line in marks])
    np.testing.assert_allclose(got, run.poses[-1, 0, :2] + run.xi)
    assert [line.get_color() for line in marks] == [figures._color(i + 1) for i in range(run.n_followers)]
    labels = [text.get_text() for text in fig.axes[0].get_legend().get_texts()]
    assert "slot (end)" in labels
    assert fig.axes[0].get_title().endswith("(o start, arrow end, x slot p_L + Ξ_i at the end)")


def test_a_comparison_names_its_settle_line(tmp_path, monkeypatch):
    t = np.linspace(0.0, 1.0, 11)
    fig = _drawn(monkeypatch, lambda run, path: figures.compare_plot(run, "x", path), {"a": (t, np.exp(-t))}, tmp_path / "c.png")
    labels = [text.get_text() for text in fig.axes[0].get_legend().get_texts()]
    assert labels == ["a", "E = 0.01 (settled below)"]


def test_a_fleet_past_the_colour_cycle_gets_one_legend_entry_for_its_followers(tmp_path, monkeypatch):
    """Past 9 followers the colours repeat: the per-follower legends named two curves of one
    colour each and covered the top panels (a 20-follower grid's estimates.png). One entry then
    stands for the followers; 9 are still named one by one."""
    from deploy.generate import grid_scenario_toml

    for n, expect in ((9, [f"follower {i}" for i in range(1, 10)]), (12, ["followers 1-12 (colours repeat)"])):
        run = run_from_sim(simulate(parse_scenario(grid_scenario_toml(n, duration_s=0.5), f"<grid-{n}>"), record=True))
        for draw in (figures.formation_errors, figures.input_errors):
            fig = _drawn(monkeypatch, draw, run, tmp_path / "f.png")
            assert [text.get_text() for text in fig.axes[0].get_legend().get_texts()] == expect
        fig = _drawn(monkeypatch, figures.estimates, run, tmp_path / "e.png")
        labels = [text.get_text() for text in fig.axes[0].get_legend().get_texts()]
        assert labels == [x.replace("follower", "estimate") for x in expect] + ["leader (true)"]
        fig = _drawn(monkeypatch, figures.trajectories, run, tmp_path / "t.png")
        labels = [text.get_text() for text in fig.axes[0].get_legend().get_texts()]
        assert labels == ["leader", *expect, "slot (end)"]


def test_no_follower_wears_the_leaders_colour_past_the_cycle(tmp_path, monkeypatch):
    """10 colours in turn put follower 10 in the leader's blue: a 12-follower ring's
    trajectories.png showed two "leader" paths. The leader keeps its colour; followers cycle
    over the other 9 (followers 1-9 as before)."""
    from deploy.generate import grid_scenario_toml

    run = run_from_sim(simulate(parse_scenario(grid_scenario_toml(12, duration_s=0.5), "<grid-12>"), record=True))
    fig = _drawn(monkeypatch, figures.trajectories, run, tmp_path / "t.png")
    paths = [line for line in fig.axes[0].get_lines() if line.get_marker() in ("None", "", None)]
    assert len(paths) == 1 + run.n_followers
    assert [line.get_color() for line in paths[1:]].count(paths[0].get_color()) == 0
    assert [figures._color(i) for i in range(10)] == figures._COLORS  # the paper's fleets look as before
    assert figures._color(10) == figures._color(1)


def test_many_pairs_off_the_distance_plot_are_counted_in_one_entry(tmp_path, monkeypatch):
    """A ring of 6 with 3 obstacles had 17 pairs over the axis all along, each named in the legend
    ("1-o101 (> 1.80 m all along: off the plot)", ...): two columns that squeezed the plot to
    half its width, and colours spent on pairs never drawn. Past 6, one entry counts them; the
    colours go to pairs on the plot."""
    from deploy.generate import grid_scenario_toml

    text = grid_scenario_toml(6, duration_s=2.0) + "".join(
        f"\n[[obstacles]]\nposition = [{x}, {y}]\n" for x, y in ((6.0, 6.0), (8.0, -6.0), (-9.0, 7.0)))
    run = run_from_sim(simulate(parse_scenario(text, "<ring>"), record=True))
    fig = _drawn(monkeypatch, figures.distances, run, tmp_path / "d.png")
    ax = fig.axes[0]
    top = ax.get_ylim()[1]
    pairs = metrics.pair_distances(run.poses[..., :2], run.obstacles)
    names = metrics.pair_labels(list(range(run.poses.shape[1])), run.obstacle_ids)
    far = {name for k, name in enumerate(names) if np.nanmin(pairs[:, k]) > top}
    assert len(far) > figures.OFF_PLOT_NAMED
    labels = [text.get_text() for text in ax.get_legend().get_texts()]
    assert not [x for x in labels if "all along: off the plot" in x and not x.startswith(f"{len(far)} pairs")]
    assert f"{len(far)} pairs > {top:.2f} m all along: off the plot" in labels
    assert not far & set(labels)


def test_a_legend_of_4_to_9_followers_stands_beside_the_panels(tmp_path, monkeypatch):
    """formation_errors.png and input_errors.png put a legend of 8 rows inside their top panel,
    over the curves (a tree of 8 followers' e_x hid the middle of its run): beside it now, and
    inside, as before, for the paper's 2 or 3 followers."""
    from deploy.generate import grid_scenario_toml

    for n, beside in ((3, False), (8, True)):
        run = run_from_sim(simulate(parse_scenario(grid_scenario_toml(n, duration_s=0.5), f"<grid-{n}>"), record=True))
        for draw in (figures.formation_errors, figures.input_errors):
            fig = _drawn(monkeypatch, draw, run, tmp_path / "f.png")
            fig.canvas.draw()
            legend = fig.axes[0].get_legend().get_window_extent()
            panel = fig.axes[0].get_window_extent()
            assert (legend.x0 >= panel.x1) == beside, (n, draw.__name__)


def test_trajectories_draw_the_arena_of_a_scenario_that_has_one(tmp_path, monkeypatch, scenarios_dir):
    text = (scenarios_dir / "paper-formation.toml").read_text() + "\n[arena]\nx = [-3.0, 4.0]\ny = [-3.0, 5.0]\n"
    run = run_from_sim(simulate(parse_scenario(text, "<arena>"), duration=1.0, record=True))
    fig = _drawn(monkeypatch, figures.trajectories, run, tmp_path / "t.png")
    (fence,) = [line for line in fig.axes[0].get_lines() if line.get_label() == "arena (geofence)"]
    assert list(fence.get_xdata()) == [-3, 4, 4, -3, -3] and list(fence.get_ydata()) == [-3, -3, 5, 5, -3]
    plain = run_from_sim(simulate(load_scenario(scenarios_dir / "paper-formation.toml"), duration=1.0, record=True))
    fig = _drawn(monkeypatch, figures.trajectories, plain, tmp_path / "p.png")
    assert not [line for line in fig.axes[0].get_lines() if line.get_label() == "arena (geofence)"]
