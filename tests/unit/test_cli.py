"""Every subcommand of `formation` builds its parser and answers --help (catches a broken import
or parser in a command no other test starts)."""

import subprocess
import sys
from pathlib import Path

import pytest

from deploy.cli import COMMANDS

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("argv", [[name] for name in COMMANDS] + [["bench", t] for t in ("sim", "fleet", "dashboard")],
                         ids=" ".join)
def test_help(argv):
    out = subprocess.run([sys.executable, "-m", "deploy.cli", *argv, "--help"], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    assert "usage: formation" in out.stdout


def test_a_batch_from_the_command_line_writes_strict_json(tmp_path):
    """`formation sim --batch` end to end (its writer once lost an import that no other test reached)."""
    import json

    out = tmp_path / "batch"
    r = subprocess.run([sys.executable, "-m", "deploy.cli", "sim", "deploy/scenarios/paper-avoidance.toml", "--batch", "3",
                        "--duration", "2", "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    data = json.loads((out / "batch.json").read_text(), parse_constant=lambda c: pytest.fail(f"{c} in batch.json"))
    assert data["summary"]["instances"] == 3 and len(data["instances"]) == 3
    # the closest call's full report, run again alone: the batch's numbers for it
    m = data["summary"]["closest_instance"]
    closest = min(data["instances"], key=lambda p: p["min_distance_m"])
    assert data["instances"][m] is closest and data["summary"]["min_distance_m"] == closest["min_distance_m"]
    alone = json.loads((out / f"instance-{m}" / "metrics.json").read_text())
    assert alone["instance"] == m and {k: alone[k] for k in closest} == closest
    assert (out / f"instance-{m}" / "timeseries.csv").exists() and (out / f"instance-{m}" / "trajectories.png").exists()
    assert "differs" not in r.stderr


def test_a_diverged_batch_is_not_said_to_differ_from_its_closest_call_run_alone(tmp_path):
    """A diverged instance has NaN for its final E and peaks, in the batch and alone: the check
    that they agree said "instance 0 alone differs from the batch in final_E, E_at, ..." (NaN is
    not equal to NaN)."""
    import json

    out = tmp_path / "batch"
    r = subprocess.run([sys.executable, "-m", "deploy.cli", "sim", "deploy/scenarios/paper-avoidance.toml", "--batch", "2",
                        "--duration", "5", "--no-figures", "--set", "observer.gamma=[400,400,400]",
                        "--set", "observer.rate_relaxation=1.0", "--out", str(out)],
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    data = json.loads((out / "batch.json").read_text())
    assert all(p["final_E"] is None for p in data["instances"])  # (diverged: NaN, written as null)
    assert "differs" not in r.stderr, r.stderr


def test_a_plan_with_a_partition_needs_netns_and_says_so_before_starting(tmp_path):
    text = (ROOT / "deploy" / "scenarios" / "paper-formation.toml").read_text()
    path = tmp_path / "partition.toml"
    path.write_text(text + '\n[[faults]]\nat = 2.0\nkind = "partition"\nrobot = 2\nduration = 1.0\n')
    r = subprocess.run([sys.executable, "-m", "deploy.cli", "run", str(path), "--headless", "--run-dir",
                        str(tmp_path / "run")], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 2
    assert r.stderr.strip() == (f"formation run: error: {path}: $.faults[0]: partition needs `formation run --netns` "
                                "(a partition is a network fault)")
    assert not (tmp_path / "run").exists()  # nothing was made, nothing started
    # (a user's trial) with --duration, a fault after its end was warned of first, then the run refused
    path.write_text(path.read_text() + '\n[[faults]]\nat = 900.0\nkind = "blind"\nrobot = 2\nduration = 1.0\n')
    r = subprocess.run([sys.executable, "-m", "deploy.cli", "run", str(path), "--headless", "--duration", "5",
                        "--run-dir", str(tmp_path / "run")], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "partition needs" in r.stderr, r.stderr


def test_a_plan_with_a_mocap_dropout_needs_the_simulated_world(tmp_path):
    """`run --no-mocap` starts no world, and the world is what makes a `blind` fault."""
    text = (ROOT / "deploy" / "scenarios" / "paper-formation.toml").read_text()
    path = tmp_path / "blind.toml"
    path.write_text(text + '\n[[faults]]\nat = 2.0\nkind = "blind"\nrobot = 2\nduration = 1.0\n')
    r = subprocess.run([sys.executable, "-m", "deploy.cli", "run", str(path), "--headless", "--no-mocap", "--run-dir",
                        str(tmp_path / "run")], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 2
    assert r.stderr.strip() == (f"formation run: error: {path}: $.faults[0]: blind needs the simulated world (the "
                                "mocap dropout is made there): not with `formation run --no-mocap`")
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("extra, named", [(["--speed", "1"], "--speed"), (["--rate", "50"], "--rate"),
                                          (["--lockstep"], "--lockstep"), (["--netns"], "--netns"),
                                          (["--lockstep", "--speed", "2"], "--speed, --lockstep")],
                         ids=lambda v: " ".join(v) if isinstance(v, list) else None)
def test_no_mocap_refuses_the_options_of_the_world(tmp_path, extra, named):
    r = subprocess.run([sys.executable, "-m", "deploy.cli", "run", "deploy/scenarios/paper-formation.toml",
                        "--headless", "--no-mocap", *extra, "--run-dir", str(tmp_path / "run")],
                       capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 2
    verb = "belong" if "," in named else "belongs"
    assert r.stderr.strip() == (f"formation run: error: --no-mocap: {named} {verb} to the world, which this run does "
                                "not start (a bridge runs in real time at its own rate)")
    assert not (tmp_path / "run").exists()


def test_a_diverging_sim_says_so_without_numpy_warnings(tmp_path):
    """The literal rate step on a 21-follower grid diverges (the summary line says so): numpy's raw
    `RuntimeWarning: overflow encountered in divide` lines are not printed on top."""
    scenario = tmp_path / "g21.toml"
    r = subprocess.run([sys.executable, "-m", "deploy.cli", "new", "--followers", "21", "--out", str(scenario)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    text = scenario.read_text()
    assert "[observer]" not in text  # (else the line below would be a second table)
    scenario.write_text(text + "\n[observer]\nrate_relaxation = 1.0\n")
    r = subprocess.run([sys.executable, "-m", "deploy.cli", "sim", str(scenario), "--duration", "30", "--no-figures",
                        "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stderr
    import re

    final_e = float(re.search(r"final E (\S+),", r.stdout).group(1))
    assert "settle never" in r.stdout and final_e > 10, r.stdout  # diverged (200)
    assert "Warning" not in r.stderr, r.stderr


def test_a_bad_formation_log_is_named_as_the_environment_variable(tmp_path):
    import os

    env = {**os.environ, "FORMATION_LOG": "bogus"}
    sim = [sys.executable, "-m", "deploy.cli", "sim", str(ROOT / "deploy/scenarios/paper-formation.toml"), "--duration",
           "0.1", "--no-figures", "--out", str(tmp_path / "out")]
    r = subprocess.run(sim, capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 2
    assert r.stderr.splitlines() == ["formation: error: $FORMATION_LOG: 'bogus' is not one of DEBUG, INFO, WARNING, "
                                     "ERROR, CRITICAL (any case)"]
    assert not (tmp_path / "out").exists()
    r = subprocess.run([*sim, "--log-level", "info"], capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 0, r.stderr  # the command line's level: $FORMATION_LOG is not read


@pytest.mark.parametrize("argv, level", [
    (["--log-level", "INFO", "run", "x.toml"], "INFO"),
    (["run", "x.toml", "--log-level", "info"], "INFO"),
    (["run", "--log-level", "debug", "x.toml", "--headless"], "DEBUG"),
    (["--log-level", "ERROR", "run", "x.toml", "--log-level", "INFO"], "INFO"),  # the later one
    (["bench", "fleet", "--followers", "2", "--log-level", "info"], "INFO"),  # after a command's own subcommand
    (["--log-level", "error", "bench", "sim"], "ERROR"),
    (["run", "x.toml"], None),  # not given: main takes $FORMATION_LOG
])
def test_log_level_before_or_after_the_command(argv, level):
    from deploy.cli import _chosen, build_parser

    chosen = _chosen(argv)
    assert chosen == next(a for a in argv if a in COMMANDS)  # (the value after --log-level skipped)
    assert build_parser(chosen).parse_args(argv).log_level == level


@pytest.mark.parametrize("options, line", [
    (["--link-loss", "3:0.5:1"], "--link-loss: follower 1 has no link from 3 (its links: [0, 2])"),
    # a peer in both lists: named by the list that refused it (it was told by the message's text,
    # which named --link-loss here)
    (["--link-down", "3", "--link-loss", "3:0.5:1"], "--link-down: follower 1 has no link from 3 (its links: [0, 2])"),
    (["--link-down", "2", "--link-loss", "3:0.5:1"], "--link-loss: follower 1 has no link from 3 (its links: [0, 2])"),
    (["--joining-with", "3"], "--joining-with: follower 1 has no neighbour 3 (its neighbours: [2])"),
])
def test_a_follower_start_option_that_its_graph_lacks_is_named(options, line):
    """`formation follower` refuses a link or neighbour the graph does not give it, in one line
    naming the option, before it opens a session (no router is needed to see it)."""
    r = subprocess.run([sys.executable, "-m", "deploy.cli", "follower", str(ROOT / "deploy/scenarios/paper-formation.toml"),
                        "--id", "1", *options, "--router", "tcp/127.0.0.1:9"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert r.stderr.splitlines() == [f"formation follower: error: {line}"]


@pytest.mark.parametrize("argv, line", [
    (["sim"], "formation sim: error: the following arguments are required: scenario (formation sim --help for usage)"),
    (["run", "x.toml", "--speed", "fast"], "formation run: error: argument --speed: 'fast' is not a number "
     "(formation run --help for usage)"),
    (["bench", "sim", "--bogus"], "formation bench sim: error: unrecognized arguments: --bogus (formation bench sim --help for usage)"),
    (["--bogus", "run", "x.toml"], "formation: error: unrecognized arguments: --bogus (formation --help for usage)"),
    (["fault", "explode"], None),  # an invalid choice: its list of choices is argparse's
])
def test_a_bad_command_line_is_one_line_without_the_usage_block(argv, line):
    """argparse printed its usage block (30 lines for `formation run`) before its error line."""
    r = subprocess.run([sys.executable, "-m", "deploy.cli", *argv], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    lines = r.stderr.splitlines()
    assert len(lines) == 1, r.stderr
    if line is None:
        assert lines[0].startswith("formation fault: error: argument kind: invalid choice: 'explode' (choose from ")
        assert lines[0].endswith(") (formation fault --help for usage)")
    else:
        assert lines == [line]
