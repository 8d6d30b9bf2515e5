"""Scenario files: the shipped ones load; a bad one gives one clear line and exit code 2."""

import subprocess
import sys
from pathlib import Path

import pytest

from deploy.scenario import ScenarioError, load_scenario, parse_scenario

SHIPPED = sorted((Path(__file__).resolve().parents[2] / "deploy" / "scenarios").glob("*.toml"))


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_shipped_scenarios_load(path):
    sc = load_scenario(path)
    assert sc.n_followers >= 1 and sc.name == path.stem


BASE = (Path(__file__).resolve().parents[2] / "deploy" / "scenarios" / "paper-formation.toml").read_text()

BAD = {
    "unknown-field": (BASE.replace("alpha = 1.0", "alpha = 1.0\nalhpa = 2.0"), r"\$\.controller: .*unknown field `alhpa`"),
    "negative-gain": (BASE.replace("kappa_v = 1.5", "kappa_v = -1.5"), r"\$\.observer\.kappa_v: Expected `float` > 0"),
    "disconnected-graph": (BASE.replace("edges = [[1, 2], [2, 3]]", "edges = [[1, 2]]"),
                           r"\$\.graph: follower 3 cannot reach the leader"),
    "wrong-type": (BASE.replace("r = 0.165", 'r = "small"'), r"\$\.apf\.r: Expected `float`, got `str`"),
    "short-vector": (BASE.replace("xi = [-1.5, 0.75]", "xi = [-1.5]"), r"\$\.followers\[1\]\.xi: Expected `array` of length 2"),
    "toml-syntax": ('name = "x"\n[leader\n', r"TOML syntax: "),
    "code-in-reference": (BASE.replace('v = "0.6 * tanh(t)"', 'v = "__import__(1)"'), r"\$\.leader\.v: reference"),
    "r-above-R": (BASE.replace("r = 0.165", "r = 0.9"), r"\$\.apf\.r: must be smaller than R"),
    "duplicate-follower": (BASE.replace("id = 3", "id = 2"), r"\$\.followers: follower ids must be 1\.\.3"),
    "singular-reference": (BASE.replace('v = "0.6 * tanh(t)"', 'v = "1 / (t - 0.5)"'),
                           r"\$\.leader\.v: reference .* is inf at t = 0\.500 s"),
    "huge-reference": (BASE.replace('v = "0.6 * tanh(t)"', 'v = "exp(t)"'), r"\$\.leader\.v: reference .* at t = 6\.9"),
    # 1 leader + 3 followers + 1021 obstacles: one body more than a mocap frame carries
    "too-many-bodies": (BASE + "".join(f"\n[[obstacles]]\nid = {100 + k}\nposition = [{k}.0, 50.0]\n" for k in range(1021)),
                        r"\$\.followers: 3 followers and 1021 obstacles make 1025 bodies; a mocap frame carries at most 1024"),
    "enum-typo": (BASE.replace('name = "proposed"', 'name = "propsed"'),
                  r"\$\.controller\.name: Invalid enum value 'propsed' \(one of 'proposed', 'proposed-no-apf', "
                  r"'kanayama', 'jiang'\)$"),
    "fault-kind-typo": (BASE + '\n[[faults]]\nat = 1.0\nkind = "kil"\nrobot = 2\n',
                        r"\$\.faults\[0\]\.kind: Invalid enum value 'kil' \(one of 'drop_link', .*'garbage'\)$"),
    "id-beyond-the-wire": (BASE + "\n[[obstacles]]\nid = 1000000\nposition = [9.0, 9.0]\n",
                           r"\$\.obstacles\[0\]\.id: Expected `int` <= 999999"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_scenario_parse_error(case):
    text, pattern = BAD[case]
    with pytest.raises(ScenarioError, match=pattern):
        parse_scenario(text, "bad.toml")


@pytest.mark.parametrize("case", ["unknown-field", "negative-gain", "disconnected-graph", "wrong-type"])
def test_bad_scenario_cli_one_line_exit_2(tmp_path, case):
    text, pattern = BAD[case]
    path = tmp_path / f"{case}.toml"
    path.write_text(text)
    out = subprocess.run([sys.executable, "-m", "deploy.cli", "sim", str(path), "--out", str(tmp_path / "o")],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert lines[0].startswith(f"formation sim: error: {path}: ")
    assert "Traceback" not in out.stderr
    assert not (tmp_path / "o").exists()


def test_reports_write_strict_json_even_for_a_diverged_run():
    import json
    import math

    from mocap_sim.report import strict_json

    metrics = {"final_E": math.nan, "min_distance_m": math.inf, "E_at": {"5": 1.0, "10": -math.inf}, "ok": [1, math.nan]}
    text = json.dumps(strict_json(metrics), allow_nan=False)
    assert json.loads(text) == {"final_E": None, "min_distance_m": None, "E_at": {"5": 1.0, "10": None}, "ok": [1, None]}


def test_a_very_long_run_checks_its_reference_on_a_bounded_grid(monkeypatch):
    """A 1e6 s scenario (the benchmarks run until stopped) must not probe 1e9 points."""
    import numpy as np

    from agents.core import reference

    sizes = []
    real = np.linspace

    def counting(start, stop, num=50, **kw):
        sizes.append(num)
        return real(start, stop, num, **kw)

    monkeypatch.setattr(reference.np, "linspace", counting)
    reference.compile_reference("0.2 * tanh(t)", duration=1e6)
    assert sizes and max(sizes) <= reference.PROBE_POINTS_MAX


def test_the_pose_watchdog_counts_frames_of_the_step_run():
    """pose_timeout_frames are frames of the step the law runs at (`formation sim --dt`, a world
    at `--rate`), as the robot processes count them: 3 frames are 0.03 s at 10 ms, 0.06 s at 20 ms."""
    sc = load_scenario(Path(__file__).resolve().parents[2] / "deploy" / "scenarios" / "paper-experiment.toml")
    frames = sc.spec.controller.pose_timeout_frames
    assert sc.law_params().pose_timeout == pytest.approx(frames * sc.dt)
    assert sc.law_params(dt=0.02).pose_timeout == pytest.approx(frames * 0.02)
    assert sc.law_params(dt=0.005).pose_timeout == pytest.approx(frames * 0.005)
