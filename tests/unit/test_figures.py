"""Figures of a run that diverged: drawn (non-finite values left out, huge ones clipped), and a
figure that still fails is named in one line while the others and the metrics are written."""

import subprocess
import sys

import numpy as np

from deploy.scenario import load_scenario, parse_scenario
from mocap_sim import figures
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
