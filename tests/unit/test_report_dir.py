"""A report written into a directory that holds an earlier one replaces it: nothing of the last
report is left to mix with the new one (a user-journey review found the figures of another
scenario beside a new metrics.json after `sim --no-figures` into a used --out)."""

import subprocess
import sys
from pathlib import Path

from mocap_sim.report import FIGURE_FILES, REPORT_FILES, clear_report

ROOT = Path(__file__).resolve().parents[2]


def _sim(*args):
    return subprocess.run([sys.executable, "-m", "deploy.cli", "sim", *args], capture_output=True, text=True,
                          timeout=300, cwd=ROOT)


def test_an_earlier_report_and_batch_are_replaced_and_other_files_stay(tmp_path, scenarios_dir):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    (out / "instance-x").mkdir()  # not a batch's: left alone
    first = _sim(str(scenarios_dir / "paper-formation.toml"), "--out", str(out), "--duration", "1")
    assert first.returncode == 0 and "note:" not in first.stderr, first.stderr
    assert all((out / name).exists() for name in REPORT_FILES)
    batch = _sim(str(scenarios_dir / "paper-avoidance.toml"), "--out", str(out), "--duration", "1", "--batch", "3",
                 "--no-figures")
    assert batch.returncode == 0, batch.stderr
    assert f"formation sim: note: {out} held an earlier report (9 file(s)): replaced" in batch.stderr
    instance = [p.name for p in out.glob("instance-[0-9]*")]
    assert sorted(p.name for p in out.iterdir()) == sorted(["notes.txt", "instance-x", "batch.json", *instance])
    assert len(instance) == 1 and not any(p.suffix == ".png" for p in (out / instance[0]).iterdir())
    single = _sim(str(scenarios_dir / "paper-avoidance.toml"), "--out", str(out), "--duration", "1", "--no-figures")
    assert single.returncode == 0, single.stderr
    assert sorted(p.name for p in out.iterdir()) == ["gains.csv", "instance-x", "metrics.json", "notes.txt",
                                                     "timeseries.csv"]
    assert (out / "notes.txt").read_text() == "mine"


def test_a_fault_report_of_an_earlier_run_is_replaced_too(tmp_path, scenarios_dir):
    """A run of a fault plan writes faults.json (and its batch's closest call too): a later report
    into the same --out left it beside a report of another scenario, and an instance-<m>/ with
    it was never removed."""
    out = tmp_path / "out"
    faulted = _sim(str(scenarios_dir / "paper-avoidance-faults.toml"), "--out", str(out), "--duration", "20",
                   "--no-figures")
    assert faulted.returncode == 0 and (out / "faults.json").exists(), faulted.stderr
    batch = _sim(str(scenarios_dir / "paper-avoidance-faults.toml"), "--out", str(out), "--duration", "20", "--batch",
                 "2", "--no-figures")
    assert batch.returncode == 0 and not (out / "faults.json").exists(), batch.stderr
    (instance,) = out.glob("instance-[0-9]*")
    assert (instance / "faults.json").exists()
    plain = _sim(str(scenarios_dir / "paper-avoidance.toml"), "--out", str(out), "--duration", "1", "--no-figures")
    assert plain.returncode == 0, plain.stderr
    assert sorted(p.name for p in out.iterdir()) == ["gains.csv", "metrics.json", "timeseries.csv"]


def test_clear_report_keeps_a_batch_directory_that_holds_other_files(tmp_path):
    (tmp_path / "instance-3").mkdir()
    (tmp_path / "instance-3" / "metrics.json").write_text("{}")
    (tmp_path / "instance-3" / "mine.txt").write_text("x")
    (tmp_path / FIGURE_FILES[0]).write_text("")
    assert sorted(clear_report(tmp_path)) == sorted([FIGURE_FILES[0], "instance-3/metrics.json"])
    assert [p.name for p in (tmp_path / "instance-3").iterdir()] == ["mine.txt"]
    assert clear_report(tmp_path / "missing") == []
