"""`formation check`: a scenario checked without running it, its warnings over its own duration."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _check(*argv):
    return subprocess.run([sys.executable, "-m", "deploy.cli", "check", *map(str, argv)], capture_output=True,
                          text=True, timeout=120)


def test_a_good_file_is_ok_with_its_warnings_and_strict_fails_on_them():
    r = _check(ROOT / "deploy/scenarios/paper-experiment.toml")
    assert r.returncode == 0 and r.stderr == "", r.stderr
    assert r.stdout.endswith("paper-experiment.toml: ok: 2 followers, 2 obstacles, 1 graph edge (pinned 1), "
                             "0 planned faults, 100 s at 100 Hz; 0 warnings\n"), r.stdout
    r = _check(ROOT / "deploy/scenarios/paper-formation.toml", "--strict")
    assert r.returncode == 1 and "formation check: warning: " in r.stderr and "v_max = inf" in r.stderr


def test_a_warning_on_the_leaders_whole_path_is_given_and_a_bad_file_is_one_line(tmp_path):
    """(A user's trial) an obstacle on the leader's path late in the run was warned of only by a
    `formation sim` of the whole duration."""
    text = (ROOT / "deploy/scenarios/paper-experiment.toml").read_text()
    late = tmp_path / "late.toml"
    # the leader drives at 0.1 m/s from its start: an obstacle 5 m ahead is met after 50 s
    from deploy.scenario import load_scenario

    sc = load_scenario(ROOT / "deploy/scenarios/paper-experiment.toml")
    x, y = sc.leader_path(sc.spec.duration_s)[1][-1]
    late.write_text(text + f"\n[[obstacles]]\nid = 200\nposition = [{x:.3f}, {y:.3f}]\n")
    r = _check(late)
    assert r.returncode == 0 and "leader" in r.stderr and "200" in r.stderr, r.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("[apf]", "[apf]\nRR = 1.0", 1))
    r = _check(bad)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "unknown field `RR`" in r.stderr, r.stderr


def test_the_runs_own_warnings_of_a_plan_are_given(tmp_path):
    """(A user's trial) a plan whose partition leaves followers with no path to the leader was
    `ok` with no word of it, nor of the `--netns` the run needs: `formation run` says both."""
    plan = tmp_path / "cut.toml"
    plan.write_text((ROOT / "deploy/scenarios/paper-formation.toml").read_text()
                    + '\n[[faults]]\nat = 5.0\nkind = "partition"\nrobot = 1\nduration = 2.0\n')
    r = _check(plan)
    assert r.returncode == 0, r.stderr
    assert ("$.faults[0] (partition at 5 s for 2 s) leaves followers 2, 3 with no path to the leader" in r.stderr
            and "(formation run)" in r.stderr), r.stderr
    assert "its partition faults need `formation run --netns`" in r.stderr, r.stderr
