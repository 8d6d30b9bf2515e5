"""Scenario files: the shipped ones load; a bad one gives one clear line and exit code 2."""

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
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
    # a typo is answered with the name it looks like, else with the names the table takes
    "typo-in-a-table": (BASE.replace("kappa_v = 1.5", "kapa_v = 1.5"),
                        r"\$\.observer: Object contains unknown field `kapa_v` \(did you mean `kappa_v`\?\)$"),
    "typo-in-a-section": (BASE.replace("[controller]", "[controler]"),
                          r"\$: Object contains unknown field `controler` \(did you mean `controller`\?\)$"),
    "typo-in-a-follower": (BASE.replace("xi = [-1.5, 0.75]", "xii = [-1.5, 0.75]"),
                           r"\$\.followers\[1\] \(follower 2\): Object contains unknown field `xii` \(did you mean `xi`\?\)$"),
    # a field of another table, in the wrong one: named where it belongs
    "field-in-the-wrong-table": (BASE.replace("[leader]\n", "[leader]\nalpha = 1.0\n", 1),
                                 r"\$\.leader: Object contains unknown field `alpha` \(it is a field of \[controller\]: "
                                 r"did you mean `controller\.alpha`\?\)$"),
    "table-field-at-the-top": ("r = 0.2\n" + BASE, r"\$: Object contains unknown field `r` \(it is a field of \[apf\]: "
                                                   r"did you mean `apf\.r`\?\)$"),
    # (not another table's field for a top-level one written below a header, nor for an entry of a list)
    "top-field-below-a-header": (BASE.replace("[leader]\n", '[leader]\nname = "demo"\n', 1),
                                 r"\$\.leader: Object contains unknown field `name` \(it is a top-level field: write it "
                                 r"above the first \[table\]\)$"),
    "leader-field-in-a-follower": (BASE.replace("xi = [-1.5, 0.75]", "xi = [-1.5, 0.75]\nv = 1", 1),
                                   r"\$\.followers\[1\] \(follower 2\): Object contains unknown field `v` \(it takes id, pose, xi, "
                                   r"estimate\)$"),
    "unlike-any-field": (BASE.replace("rate_hz = 100.0", "rate_hz = 100.0\nzzz = 3"),
                         r"\$\.mocap: Object contains unknown field `zzz` \(it takes rate_hz, noise_xy_m, "
                         r"noise_theta_rad, latency_frames, dropout, seed\)$"),
    "negative-gain": (BASE.replace("kappa_v = 1.5", "kappa_v = -1.5"), r"\$\.observer\.kappa_v: Expected `float` > 0"),
    "disconnected-graph": (BASE.replace("edges = [[1, 2], [2, 3]]", "edges = [[1, 2]]"),
                           r"\$\.graph: follower 3 cannot reach the leader"),
    "wrong-type": (BASE.replace("r = 0.165", 'r = "small"'), r"\$\.apf\.r: Expected `float`, got `str`"),
    "short-vector": (BASE.replace("xi = [-1.5, 0.75]", "xi = [-1.5]"), r"\$\.followers\[1\]\.xi \(follower 2\): Expected `array` of length 2"),
    "toml-syntax": ('name = "x"\n[leader\n', r"TOML syntax: "),
    "code-in-reference": (BASE.replace('v = "0.6 * tanh(t)"', 'v = "__import__(1)"'), r"\$\.leader\.v: reference"),
    "r-above-R": (BASE.replace("r = 0.165", "r = 0.9"), r"\$\.apf: r must be smaller than R, got r = 0\.9, R = 0\.6$"),
    # the bound that is wrong is named, with the values (it read "$.apf.gain_init: must lie in
    # [gain_min, gain_max]" for a gain_max below the default gain_min, gain_init untouched)
    "gain-max-below-min": (BASE.replace("gain_init = 1.0", "gain_init = 1.0\ngain_max = 0.05"),
                           r"\$\.apf\.gain_max: must be at least gain_min = 0\.1, got 0\.05$"),
    "gain-init-outside": (BASE.replace("gain_init = 1.0", "gain_init = 5.0"),
                          r"\$\.apf\.gain_init: must lie in \[gain_min, gain_max\] = \[0\.1, 4\], got 5$"),
    # what is wrong with the ids, not every id (39 of them for a 40-follower file with one deleted)
    "duplicate-follower": (BASE.replace("id = 3", "id = 2"),
                           r"\$\.followers: follower ids must be 1\.\.3 once each \(3 followers\): id 2 more than once, "
                           r"no id 3$"),
    "follower-beyond": (BASE.replace("id = 3", "id = 7"),
                        r"\$\.followers: follower ids must be 1\.\.3 once each \(3 followers\): no id 3, id 7 beyond 3$"),
    "table-twice": (BASE + "\n[graph]\nedges = [[1, 2]]\n", r"TOML syntax: Cannot declare \[graph\] twice \(at line \d+"),
    "singular-reference": (BASE.replace('v = "0.6 * tanh(t)"', 'v = "1 / (t - 0.5)"'),
                           r"\$\.leader\.v: reference .* is inf at t = 0\.500 s"),
    # numpy's RuntimeWarning for sqrt of a negative number used to come out as a second line
    "nan-reference": (BASE.replace('v = "0.6 * tanh(t)"', 'v = "sqrt(t - 3)"'),
                      r"\$\.leader\.v: reference 'sqrt\(t - 3\)' is nan at t = 0\.000 s \(it must stay finite\)$"),
    "huge-reference": (BASE.replace('v = "0.6 * tanh(t)"', 'v = "exp(t)"'), r"\$\.leader\.v: reference .* at t = 6\.9"),
    # 1 leader + 3 followers + 1021 obstacles: one body more than a mocap frame carries
    "too-many-bodies": (BASE + "".join(f"\n[[obstacles]]\nid = {100 + k}\nposition = [{k}.0, 50.0]\n" for k in range(1021)),
                        r"\$\.followers: 3 followers and 1021 obstacles make 1025 bodies; a mocap frame carries at most 1024"),
    "enum-typo": (BASE.replace('name = "proposed"', 'name = "propsed"'),
                  r"\$\.controller\.name: Invalid enum value 'propsed' \(one of 'proposed', 'proposed-no-apf', "
                  r"'kanayama', 'jiang'\)$"),
    "fault-kind-typo": (BASE + '\n[[faults]]\nat = 1.0\nkind = "kil"\nrobot = 2\n',
                        r"\$\.faults\[0\]\.kind: Invalid enum value 'kil' \(one of 'drop_link', .*'lossy_leader_link'\)$"),
    "lossy-link-without-loss": (BASE + '\n[[faults]]\nat = 1.0\nkind = "lossy_link"\nlink = [1, 2]\n',
                                r"\$\.faults\[0\]: lossy_link needs loss = p, the fraction of samples lost \(0 < p <= 1\)$"),
    "loss-on-a-drop": (BASE + '\n[[faults]]\nat = 1.0\nkind = "drop_link"\nlink = [1, 2]\nloss = 0.5\n',
                       r"\$\.faults\[0\]\.loss: drop_link takes no loss \(lossy_link and lossy_leader_link do\)$"),
    "loss-above-1": (BASE + '\n[[faults]]\nat = 1.0\nkind = "lossy_link"\nlink = [1, 2]\nloss = 1.5\n',
                     r"\$\.faults\[0\]\.loss: Expected `float` <= 1\.0, got 1\.5$"),
    "lossy-link-not-an-edge": (BASE + '\n[[faults]]\nat = 1.0\nkind = "lossy_link"\nlink = [1, 3]\nloss = 0.5\n',
                               r"\$\.faults\[0\]\.link: lossy_link needs a graph edge, got 1-3: followers 1 and 3 are not neighbours$"),
    "drop-link-to-itself": (BASE + '\n[[faults]]\nat = 1.0\nkind = "drop_link"\nlink = [2, 2]\n',
                            r"\$\.faults\[0\]\.link: drop_link needs a graph edge, got 2-2: a link joins two followers$"),
    # (both said "obstacle ids must be unique and > 3, got [...]", not which rule an id broke)
    "obstacle-id-of-a-robot": (BASE + "\n[[obstacles]]\nid = 2\nposition = [9.0, 9.0]\n",
                               r"\$\.obstacles\[0\]\.id: 2 is a robot's id \(0 the leader, 1\.\.3 the followers\): an "
                               r"obstacle's id must be above 3$"),
    "obstacle-id-twice-given": (BASE + "\n[[obstacles]]\nid = 7\nposition = [9.0, 9.0]\n\n[[obstacles]]\nid = 7\n"
                                "position = [8.0, 9.0]\n",
                                r"\$\.obstacles\[1\]\.id: 7 is the id of \$\.obstacles\[0\] too: give each obstacle its own$"),
    "obstacle-id-twice": (BASE + "\n[[obstacles]]\nposition = [9.0, 9.0]\n\n[[obstacles]]\nid = 100\nposition = [8.0, 9.0]\n",
                          r"\$\.obstacles\[1\]\.id: 100 is the id of \$\.obstacles\[0\] too \(an id without one is 100 "
                          r"\+ its place\): give each obstacle its own$"),
    "id-beyond-the-wire": (BASE + "\n[[obstacles]]\nid = 1000000\nposition = [9.0, 9.0]\n",
                           r"\$\.obstacles\[0\]\.id: Expected `int` <= 999999"),
    # every number is bounded: NaN, inf and overflowing values would run to NaN and exit 0
    "nan-pose": (BASE.replace("pose = [2.0, 0.0, 0.6]", "pose = [nan, 0.0, 0.6]"),
                 r"\$\.leader\.pose\[0\]: Expected `float` >= -10000"),
    "inf-xi": (BASE.replace("xi = [-1.5, 0.75]", "xi = [-1.5, inf]"), r"\$\.followers\[1\]\.xi\[1\] \(follower 2\): Expected `float` <= 10000"),
    "huge-estimate": (BASE.replace("estimate = [1.0, 0.2, 0.2, 0.3, 0.2]", "estimate = [1.0, 0.2, 0.2, 1e308, 0.2]"),
                      r"\$\.followers\[0\]\.estimate\[3\] \(follower 1\): Expected `float` <= 1000"),
    "inf-gain": (BASE.replace("alpha = 1.0", "alpha = inf"), r"\$\.controller\.alpha: Expected `float` <= 1000000"),
    "inf-gamma": (BASE.replace("gamma = [4.0, 4.0, 4.0]", "gamma = [4.0, 1e308, 4.0]"),
                  r"\$\.observer\.gamma\[1\]: Expected `float` <= 1000000"),
    "inf-noise": (BASE.replace("rate_hz = 100.0", "rate_hz = 100.0\nnoise_xy_m = inf"),
                  r"\$\.mocap\.noise_xy_m: Expected `float` <= 1000000"),
    "inf-rate": (BASE.replace("rate_hz = 100.0", "rate_hz = inf"), r"\$\.mocap\.rate_hz: Expected `float` <= 10000"),
    "slow-rate": (BASE.replace("rate_hz = 100.0", "rate_hz = 1e-308"), r"\$\.mocap\.rate_hz: Expected `float` >= 0\.1"),
    # the value that broke the bound is named: NaN fails every comparison, and "Expected > 0" alone hid it
    "nan-duration": (BASE.replace("duration_s = 40.0", "duration_s = nan"), r"\$\.duration_s: Expected `float` > 0\.0, got nan$"),
    "negative-radius": (BASE.replace("r = 0.165", "r = -0.5"), r"\$\.apf\.r: Expected `float` > 0\.0, got -0\.5$"),
    # a 400-digit constant is cut to about 40 characters
    "huge-seed": (BASE.replace("rate_hz = 100.0", "rate_hz = 100.0\nseed = -1" + "0" * 400),
                  r"\$\.mocap\.seed: Expected `int` >= 0, got -1000{33}\.\.\.$"),
    "inf-duration": (BASE.replace("duration_s = 40.0", "duration_s = inf"), r"\$\.duration_s: Expected `float` <= 1000000\.0, got inf$"),
    "duration-below-a-frame": (BASE.replace("duration_s = 40.0", "duration_s = 0.001"),
                               r"\$\.duration_s: must be at least one frame period \(0\.01 s at 100 Hz\)"),
    "negative-seed": (BASE.replace("rate_hz = 100.0", "rate_hz = 100.0\nseed = -1"), r"\$\.mocap\.seed: Expected `int` >= 0"),
    "huge-latency": (BASE.replace("rate_hz = 100.0", "rate_hz = 100.0\nlatency_frames = 9223372036854775807"),
                     r"\$\.mocap\.latency_frames: Expected `int` <= 1000"),
    "name-with-a-path": (BASE.replace('name = "paper-formation"', 'name = "../../escaped"'),
                         r"\$\.name: Expected 1 to 64 letters, digits, '\.', '-' or '_', starting with a letter or digit, "
                         r"got '\.\./\.\./escaped'$"),
    "empty-name": (BASE.replace('name = "paper-formation"', 'name = ""'), r"\$\.name: Expected 1 to 64 .*, got ''$"),
    "capital-host": (BASE + '\n[deploy]\nhosts = ["h0", "Lab2"]\n',
                     r"\$\.deploy\.hosts\[1\]: Expected 1 to 8 lowercase letters or digits, starting with a letter, "
                     r"got 'Lab2'$"),
    # a leader driven off the positions the wire carries: every process drops the frames, and the
    # launcher said "no frames for 95 s" for ever (+-1e4 m, less max |xi| + R = 1.677 + 0.6 m)
    "leader-off-the-wire": (BASE.replace("pose = [2.0, 0.0, 0.6]", "pose = [9990.0, 0.0, 0.0]")
                            .replace('v = "0.6 * tanh(t)"', 'v = "10"').replace('w = "0.5 * sin(pi * t / 4)"', 'w = "0"'),
                            r"\$\.leader: the leader's path goes beyond \|x\|, \|y\| <= 9997\.72 m at t = 0\.773 s "
                            r"\(at \(9997\.73, 0\)\): the wire carries positions within \+-10000 m, less the room of its "
                            r"formation \(max \|xi\| \+ R = 2\.27705 m\)$"),
    "leader-starts-off-the-wire": (BASE.replace("pose = [2.0, 0.0, 0.6]", "pose = [-9999.0, 0.0, 0.0]"),
                                   r"\$\.leader: the leader's path starts beyond .* at t = 0\.000 s \(at \(-9999, 0\)\)"),
    "integer-power-tower": (BASE.replace('v = "0.6 * tanh(t)"', 'v = "9**9**9"'), r"\$\.leader\.v: reference .* overflows a float"),
    "long-reference": (BASE.replace('v = "0.6 * tanh(t)"', 'v = "' + "-" * 5000 + 't"'),
                       r"\$\.leader\.v: reference of 5001 characters: at most 1000"),
    # (a number is a constant reference, below; a boolean is not one)
    "bool-typed-reference": (BASE.replace('v = "0.6 * tanh(t)"', 'v = true'),
                             r'\$\.leader\.v: Expected `str`, got `bool`$'),
    "bool-reference": (BASE.replace('v = "0.6 * tanh(t)"', 'v = "True"'),
                       r"\$\.leader\.v: reference 'True': constant True is not a number$"),
    "long-syntax-error": (BASE.replace('v = "0.6 * tanh(t)"', 'v = "' + "(" * 300 + "t" + ")" * 299 + '"'),
                          r"\$\.leader\.v: reference '\({60}'\.\.\. is not an expression: .{1,80}$"),
    "deep-reference": (BASE.replace('v = "0.6 * tanh(t)"', 'v = "' + "-" * 998 + 't"'),
                       r"\$\.leader\.v: reference '-{60}'\.\.\.: nested too deeply"),
    # (a user's trial) a top-level dt, a key set twice, a number quoted: what to write instead
    "top-level-dt": ("dt = 0.01\n" + BASE, r"\$: Object contains unknown field `dt` \(the step is the frames' period, "
                     r"1 / \[mocap\] rate_hz; `formation sim --dt S` sets another for a run\)$"),
    "key-twice": (BASE.replace("[apf]", "[apf]\nR = 0.7", 1),
                  r"^bad\.toml: TOML syntax: Cannot overwrite a value \(at line \d+, column \d+\): 'R = 0\.6'$"),
    "quoted-number": (BASE.replace("\nR = 0.6\n", '\nR = "0.6"\n', 1),
                      r"\$\.apf\.R: Expected `float`, got `str`: '0\.6' \(a number is written without quotes\)$"),
    # the leader in the graph's lists (a user's trial: "names follower 0" told nothing of pinned)
    "leader-pinned": (BASE.replace("pinned = [1]", "pinned = [0]"),
                      r"\$\.graph\.pinned\[0\]: names follower 0, ids run 1\.\.3 \(pinned lists the followers the "
                      r"leader talks to, not the leader\)$"),
    "leader-edge": (BASE.replace("edges = [[1, 2], [2, 3]]", "edges = [[0, 1], [1, 2], [2, 3]]"),
                    r"\$\.graph\.edges\[0\]: names follower 0, ids run 1\.\.3 \(the leader, 0, is in no edge: "
                    r"\$\.graph\.pinned lists the followers it talks to\)$"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_scenario_parse_error(case):
    text, pattern = BAD[case]
    with pytest.raises(ScenarioError, match=pattern):
        parse_scenario(text, "bad.toml")


@pytest.mark.parametrize("case", ["unknown-field", "negative-gain", "disconnected-graph", "wrong-type", "nan-reference"])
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


@pytest.mark.parametrize("data, problem", [
    (BASE.encode("latin-1") + "# caf\u00e9\n".encode("latin-1"), r"not UTF-8 text \(byte \d+: b'\\xe9'\)"),
    (b"\xab\xcd\x00\x01", r"not UTF-8 text \(byte 0"),
])
def test_a_file_that_is_not_utf8_text_is_refused(tmp_path, data, problem):
    path = tmp_path / "bad.toml"
    path.write_bytes(data)
    with pytest.raises(ScenarioError, match=rf"^{path}: {problem}"):
        load_scenario(path)


def test_a_byte_order_mark_is_read_over(tmp_path):
    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbf" + BASE.encode())
    assert load_scenario(path).name == "paper-formation"


def test_a_pipe_is_read_a_device_is_cut_at_the_limit_a_directory_is_refused(tmp_path):
    """`formation new --followers 2 | formation sim /dev/stdin` is a fine way to pass a scenario."""
    new = subprocess.run([sys.executable, "-m", "deploy.cli", "new", "--followers", "2"], capture_output=True,
                         check=True, timeout=60)
    r = subprocess.run([sys.executable, "-m", "deploy.cli", "sim", "/dev/stdin", "--duration", "0.5", "--no-figures",
                        "--out", str(tmp_path / "o")], input=new.stdout, capture_output=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert b"grid-2: settle" in r.stdout
    with pytest.raises(ScenarioError, match=r"^/dev/zero: larger than 1 MiB: not a scenario file$"):
        load_scenario("/dev/zero")
    with pytest.raises(ScenarioError, match=f"^{tmp_path}: cannot read: a directory$"):
        load_scenario(tmp_path)
    with pytest.raises(ScenarioError, match="no scenario file given"):
        load_scenario("")


def test_a_longer_run_than_the_file_checks_the_reference_over_it():
    """The reference is probed over the file's duration on load; `--duration` beyond it is
    probed again (1/(t - 45) is fine to the file's 40 s, not to 50 s)."""
    from mocap_sim.sim import simulate

    sc = parse_scenario(BASE.replace('v = "0.6 * tanh(t)"', 'v = "1 / (t - 45)"'), "sing.toml")
    with pytest.raises(ScenarioError, match=r"^sing\.toml: \$\.leader\.v: reference .* at t = 44\.999 s .*"
                                            r"\(over --duration 50 s\)$"):
        simulate(sc, duration=50.0)


def test_starts_that_already_collide_and_shared_slots_are_warned_about():
    sc = parse_scenario(BASE.replace("pose = [-1.5, 1.5, 1.0]", "pose = [2.0, 0.05, 1.0]")
                        .replace("xi = [-1.5, -0.75]", "xi = [-1.5, 0.75]"), "w.toml")
    lines = sc.start_warnings()
    assert lines == [
        "w.toml: the leader starts inside r = 0.165 m of follower 1 (0.05 m apart): the run counts a collision from t = 0",
        "w.toml: followers 2 and 3 have the same xi (-1.5, 0.75): one slot for two robots, the formation cannot settle",
    ]
    assert parse_scenario(BASE, "ok.toml").start_warnings() == []


@pytest.mark.parametrize("argv, line", [
    (["sim", "{base}", "--dt", "5", "--duration", "0.2"], "formation sim: error: a run of 0.2 s is shorter than its step dt = 5 s (from the command line's --dt)"),
    # the option named when it gives the file's own step (the file's rate was blamed)
    (["sim", "{base}", "--dt", "0.01", "--duration", "0.001"],
     "formation sim: error: a run of 0.001 s is shorter than its step dt = 0.01 s (from the command line's --dt)"),
    (["run", "{base}", "--headless", "--rate", "100", "--duration", "0.001"],
     "formation run: error: a run of 0.001 s is shorter than its step dt = 0.01 s (from the command line's --rate)"),
    (["sim", "{base}", "--out", "{file}"], "formation sim: error: argument --out: {file} exists and is not a directory"),
    (["sim", "{base}", "--out", "{file}/sub"], "formation sim: error: --out {file}/sub: cannot make the directory: Not a directory"),
    (["compare", "{base}", "--out", "{file}/sub"],
     "formation compare: error: --out {file}/sub: cannot make the directory: Not a directory"),
    (["--log-level", "bogus", "sim", "{base}"],
     "formation: error: argument --log-level: 'bogus' is not one of DEBUG, INFO, WARNING, ERROR, CRITICAL (any case)"),
    (["new", "--followers", "2", "--name", "../x"],
     "formation new: error: --name: '../x' is not a scenario name (letters, digits, '.', '-', '_', at most 64, "
     "starting with a letter or digit)"),
    (["new", "--followers", "2", "--spacing", "1e308"], "formation new: error: argument --spacing: 1e308 is out of range: give a number in [0.001, 100]"),
    (["report", "{dir}"], "formation report: error: {dir}: cannot read: a directory"),
    (["dashboard", "--credentials", "{fifo}", "--router", "tcp/127.0.0.1:9"],
     "formation dashboard: error: credentials {fifo}: not a regular file"),
    (["dashboard", "--port", "70000"], "formation dashboard: error: argument --port/--dashboard-port: 70000 is not a port number (1-65535)"),
    (["leader", "{base}", "--router", "bogus"],
     "formation leader: error: argument --router: 'bogus' is not a zenoh endpoint (<protocol>/<address>, e.g. "
     "tcp/127.0.0.1:7447)"),
    (["bench", "sim", "--repeat", "0"], "formation bench sim: error: argument --repeat: 0 is not >= 1"),
    (["sim", "{avoid}", "--batch", "-3"], "formation sim: error: argument --batch: -3 is not >= 1"),
    (["bench", "fleet", "--command-only"], "formation bench: error: --command-only needs --floor"),
    (["bench", "fleet", "--floor", "--find-max"], "formation bench: error: --floor and --find-max do not combine"),
    (["mocap", "{base}", "--stats", "{dir}"], "formation mocap: error: --stats {dir}: not a file in an existing directory"),
    (["dashboard", "--host", "999.1.1.1"],
     "formation dashboard: error: argument --host: '999.1.1.1' is not an IP address (e.g. 127.0.0.1, 0.0.0.0, ::1)"),
    # an address that is not this machine's (binding sends nothing): viser's constructor used to wait for ever
    (["dashboard", "--host", "10.99.99.99", "--router", "tcp/127.0.0.1:9"],
     "formation dashboard: error: --host 10.99.99.99: cannot serve on it: Cannot assign requested address"),
    (["run", "{base}", "--host", "10.99.99.99"],
     "formation run: error: --host 10.99.99.99: the dashboard cannot serve on it: Cannot assign requested address"),
    (["run", "{base}", "--port", "0"], "formation run: error: argument --port: 0 is not a port number (1-65535)"),
    (["run", "{base}", "--run-dir", "{file}"], "formation run: error: argument --run-dir: {file} exists and is not a directory"),
    (["run", "{base}", "--headless", "--record", "{dir}"], "formation run: error: --record {dir}: not a file in an existing directory"),
    # an earlier run's recording is data: not overwritten
    (["run", "{base}", "--headless", "--record", "{file}"],
     "formation run: error: --record {file}: the file exists (an earlier recording?): remove it or give another name"),
    (["record", "{file}", "--router", "tcp/127.0.0.1:9"],
     "formation record: error: {file}: the file exists (an earlier recording?): remove it or give another name"),
    (["run", "{base}", "--tls", "--no-auth"], "formation run: error: --tls needs authentication: it cannot go with --no-auth"),
    (["run", "{base}", "--speed", "1e-9"], "formation run: error: argument --speed: 1e-9 is out of range: give a number in [0.001, 1000]"),
    (["run", "{base}", "--headless", "--duration", "0.001"],
     "formation run: error: a run of 0.001 s is shorter than its step dt = 0.01 s (from {base}'s $.mocap.rate_hz = 100)"),
    (["fault", "kill", "--robot", "1", "--link", "2", "3"],
     "formation fault: error: --link is for drop_link, lossy_link and restore_link; kill takes --robot"),
    (["fault", "lossy_link", "--link", "1", "2"],
     "formation fault: error: lossy_link needs --loss P, the fraction of samples lost (0 < P <= 1)"),
    (["fault", "lossy_leader_link"],
     "formation fault: error: lossy_leader_link needs --loss P, the fraction of samples lost (0 < P <= 1)"),
    (["fault", "lossy_leader_link", "--loss", "0"],
     "formation fault: error: argument --loss: 0 is out of range: give a number in (0, 1]"),
    (["fault", "drop_link", "--link", "1", "2", "--loss", "0.5"],
     "formation fault: error: --loss is for lossy_link and lossy_leader_link, not drop_link"),
    (["fault", "lossy_link", "--link", "1", "2", "--loss", "1.5"],
     "formation fault: error: argument --loss: 1.5 is out of range: give a number in (0, 1]"),
    (["fault", "blind", "--robot", "1", "--duration", "1e308"],
     "formation fault: error: argument --duration: 1e308 is out of range: give a number in [0, 1e+06]"),
    (["fault", "kill", "--robot", "1", "--fleet", "bad fleet"],
     "formation fault: error: argument --fleet: fleet name must be letters, digits, '-' or '_', got 'bad fleet'"),
    (["fault", "kill", "--robot", "1", "--credentials", "{creds}"],
     "formation fault: error: credentials {creds}: user must be a string, got int"),
    (["record", "x.mcap", "--scenario", "{dir}/missing.toml"],
     "formation record: error: {dir}/missing.toml: cannot read: No such file or directory"),
    (["record", "{dir}", "--router", "tcp/127.0.0.1:9"], "formation record: error: {dir}: not a file in an existing directory"),
    (["follower", "{base}", "--id", "0"], "formation follower: error: --id 0: {base} has followers 1..3"),
    (["sim", "{avoid}", "--batch", "99999999999"], "formation sim: error: 8001 ticks x 99999999999 instance(s) is "
     "more than 5e+07 to keep the per-tick metrics of: a shorter duration, a longer dt or a smaller batch"),
])
def test_bad_arguments_get_one_error_line_and_exit_2_before_any_run(tmp_path, argv, line):
    import os

    base = Path(__file__).resolve().parents[2] / "deploy" / "scenarios" / "paper-formation.toml"
    (tmp_path / "file").write_text("x")
    os.mkfifo(tmp_path / "fifo")
    (tmp_path / "creds.json").write_text('{"user": 5}')
    subs = {"base": str(base), "file": str(tmp_path / "file"), "fifo": str(tmp_path / "fifo"),
            "avoid": str(base.with_name("paper-avoidance.toml")), "dir": str(tmp_path), "creds": str(tmp_path / "creds.json")}
    argv = [a.format(**subs) for a in argv]
    r = subprocess.run([sys.executable, "-m", "deploy.cli", *argv], capture_output=True, text=True, timeout=60,
                       cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    line = line.format(**subs)
    if ": error: argument " in line:  # argparse's: the usage block left to --help, which the line names
        line += f" ({line.partition(': error:')[0]} --help for usage)"
    errors = [x for x in r.stderr.splitlines() if "error" in x]
    assert errors == [line], r.stderr
    assert "Traceback" not in r.stderr and "usage: formation" not in r.stderr and not (tmp_path / "runs").exists()


def test_a_batch_box_without_room_for_the_followers_is_one_line(tmp_path):
    text = (Path(__file__).resolve().parents[2] / "deploy" / "scenarios" / "paper-avoidance.toml").read_text()
    assert text.count("min_clearance_m = ") == 1
    path = tmp_path / "tight.toml"
    path.write_text(re.sub(r"min_clearance_m = [0-9.]+", "min_clearance_m = 1000.0", text))
    r = subprocess.run([sys.executable, "-m", "deploy.cli", "sim", str(path), "--batch", "2", "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines() == [
        f"formation sim: error: {path}: $.randomize: cannot place follower 1 with clearance 1000.33 m in the box"]
    assert not (tmp_path / "o").exists()


def test_a_router_port_in_use_is_one_line_and_exit_2(tmp_path):
    import socket

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        r = subprocess.run([sys.executable, "-m", "deploy.cli", "run", str(Path(__file__).resolve().parents[2] / "deploy"
                            / "scenarios" / "paper-formation.toml"), "--headless", "--port", str(port), "--duration", "1",
                            "--run-dir", str(tmp_path / "run")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    (line,) = r.stderr.strip().splitlines()
    assert line.startswith("formation run: error: router could not start (exit 2): formation router: error: zenoh: "
                           f"Can not create a new TCP listener bound to tcp/127.0.0.1:{port}"), line
    assert "Address already in use" in line and "end: t" not in r.stdout


def test_an_endpoint_zenoh_refuses_is_one_line_without_its_source_locations():
    r = subprocess.run([sys.executable, "-m", "deploy.cli", "router", "--listen", "garbage"], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    (line,) = r.stderr.strip().splitlines()
    assert line.startswith("formation router: error: zenoh: ") and "garbage" in line and ".rs:" not in line, line


def test_a_long_sum_within_the_length_limit_is_a_fine_reference():
    sc = parse_scenario(BASE.replace('v = "0.6 * tanh(t)"', 'v = "' + "+".join(["0.001 * t"] * 99) + '"'), "sum.toml")
    v, _ = sc.reference()
    assert v(np.array([2.0]))[0] == pytest.approx(0.198)


@pytest.mark.parametrize("name", ["paper-avoidance", "paper-experiment"])
def test_the_final_formation_clears_every_obstacle_by_more_than_R(name):
    """What the scenarios' comments promise: once the leader is on its circle, every formation
    slot (leader + Xi_i) stays more than R from every obstacle over a whole lap, so the formed
    fleet is not pushed by an obstacle each time round (paper-experiment's obstacle 101 stood
    0.79 m from slot 2's circle, inside R = 0.9, until it was moved)."""
    from agents.core.unicycle import unicycle_step

    sc = load_scenario(Path(__file__).resolve().parents[2] / "deploy" / "scenarios" / f"{name}.toml")
    v_ref, w_ref = sc.reference()
    t_from, dt = 40.0, 0.01  # the references' ramps are over by then
    lap = 2 * np.pi / abs(float(w_ref(t_from)))
    pose, t, path = np.array(sc.spec.leader.pose, dtype=float), 0.0, []
    while t < t_from + lap:
        if t >= t_from:
            path.append(pose[:2].copy())
        pose = unicycle_step(pose, np.asarray(float(v_ref(t))), np.asarray(float(w_ref(t))), dt)
        t += dt
    slots = np.array(path)[:, None, :] + sc.xi[None]  # (T, N, 2)
    gaps = np.linalg.norm(slots[:, :, None, :] - sc.obstacle_positions[None, None], axis=-1)
    assert gaps.min() > sc.spec.apf.R, gaps.min(axis=0)


def _plan(*faults) -> str:
    return BASE + "".join(f'\n[[faults]]\nat = {at}\nkind = "{kind}"\nrobot = {robot}\nduration = {d}\n'
                          for at, kind, robot, d in faults)


@pytest.mark.parametrize("faults, problem", [
    ([(7.0, "restart", 3, 0.0)],
     "$.faults[0]: restart of follower 3 at 7 s: it is running then (a restart needs an earlier kill for good, "
     "duration 0)"),
    ([(3.0, "kill", 2, 0.0), (5.0, "kill", 2, 0.0)],
     "$.faults[1]: kill of follower 2 at 5 s: it is not running then ($.faults[0] stopped it)"),
    ([(3.0, "kill", 2, 5.0), (6.0, "restart", 2, 0.0)],
     "$.faults[1]: restart of follower 2 at 6 s: $.faults[0]'s kill restarts it itself at 8 s (or give it "
     "duration 0)"),
    # at one time a start comes before an end, as the launcher takes them: a kill at the very end
    # of a timed kill finds its follower stopped
    ([(7.0, "kill", 2, 2.0), (9.0, "kill", 2, 0.0)],
     "$.faults[1]: kill of follower 2 at 9 s: it is not running then ($.faults[0] stopped it)"),
])
def test_a_plan_whose_kills_and_restarts_cannot_find_their_follower_is_refused_by_formation_run(faults, problem):
    sc = parse_scenario(_plan(*faults), "plan.toml")  # (it loads: a recording's scenario must, whatever its plan)
    assert sc.kill_restart_problem() == problem


def test_formation_run_refuses_such_a_plan_in_one_line_before_it_starts(tmp_path):
    path = tmp_path / "plan.toml"
    path.write_text(_plan((7.0, "restart", 3, 0.0)))
    r = subprocess.run([sys.executable, "-m", "deploy.cli", "run", str(path), "--headless", "--run-dir",
                        str(tmp_path / "run")], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert r.returncode == 2 and not (tmp_path / "run").exists()
    assert r.stderr.strip().splitlines() == [f"formation run: error: {path}: $.faults[0]: restart of follower 3 at "
                                             "7 s: it is running then (a restart needs an earlier kill for good, "
                                             "duration 0)"]


@pytest.mark.parametrize("command, which", [(["sim"], ""), (["compare"], ""),
                                            (["sweep", "--vary", "apf.R=0.6,0.7"], " with --vary apf.R=0.6")],
                         ids=["sim", "compare", "sweep"])
def test_the_in_process_commands_refuse_such_a_plan_as_formation_run_does(tmp_path, command, which):
    # they ran it: a second kill of a follower a kill for good had stopped came out as a fault
    # recovered from after 0.00 s, in a run the fleet refuses
    path = tmp_path / "plan.toml"
    path.write_text(_plan((3.0, "kill", 2, 0.0), (5.0, "kill", 2, 2.0)))
    r = subprocess.run([sys.executable, "-m", "deploy.cli", command[0], str(path), *command[1:], "--out",
                        str(tmp_path / "out")], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert r.returncode == 2 and not (tmp_path / "out").exists()
    assert r.stderr.strip().splitlines() == [f"formation {command[0]}: error: {path}{which}: $.faults[1]: kill of follower 2 "
                                             "at 5 s: it is not running then ($.faults[0] stopped it)"]


def test_a_plan_of_kills_and_restarts_that_each_find_their_follower_passes():
    sc = parse_scenario(_plan((3.0, "kill", 2, 0.0), (6.0, "restart", 2, 0.0), (7.0, "kill", 2, 2.0),
                              (10.0, "kill", 2, 0.0), (12.0, "restart", 2, 0.0), (4.0, "kill", 3, 1.0)), "plan.toml")
    assert sc.kill_restart_problem() is None


def test_a_plan_that_cuts_followers_off_the_leader_gets_a_warning():
    """paper-formation's chain (leader -> 1, 1-2, 2-3): the faults that leave a running follower
    with no path to the leader, with the others going on when each starts, are named (a drop of
    1-3 on a tree cut off 3, 6 and 7 for 6 s, and nothing said so). A killed follower is not
    itself cut off; a kill for good lasts until its restart."""
    plan = (_plan((5.0, "kill", 2, 0.0), (8.0, "restart", 2, 0.0), (20.0, "drop_leader_link", 1, 1.0),
                  (30.0, "blind", 1, 5.0), (40.0, "kill", 3, 2.0))
            + '\n[[faults]]\nat = 9.0\nkind = "drop_link"\nlink = [2, 3]\nduration = 2.0\n'
            + '\n[[faults]]\nat = 41.0\nkind = "drop_link"\nlink = [1, 2]\nduration = 2.0\n')
    lines = parse_scenario(plan, "plan.toml").plan_cut_off_warnings()
    assert lines == [
        "plan.toml: $.faults[0] (kill at 5 s until its restart at 8 s) leaves follower 3 with no path to the leader: its observer "
        "dead-reckons the leader meanwhile (Assumption 1 does not hold)",
        "plan.toml: $.faults[2] (drop_leader_link at 20 s for 1 s) leaves followers 1, 2, 3 with no path to the "
        "leader: their observers dead-reckon the leader meanwhile (Assumption 1 does not hold)",
        "plan.toml: $.faults[5] (drop_link at 9 s for 2 s) leaves follower 3 with no path to the leader: its "
        "observer dead-reckons the leader meanwhile (Assumption 1 does not hold)",
        "plan.toml: $.faults[6] (drop_link at 41 s for 2 s, with $.faults[4]) leaves follower 2 with no path to "
        "the leader: its observer dead-reckons the leader meanwhile (Assumption 1 does not hold)",
    ]
    # (the kill of 3 at 40 s cuts nobody off; nor does a blind)
    triangle = BASE.replace("edges = [[1, 2], [2, 3]]", "edges = [[1, 2], [2, 3], [1, 3]]")
    assert "[1, 3]" in triangle
    dropped = triangle + '\n[[faults]]\nat = 9.0\nkind = "drop_link"\nlink = [2, 3]\nduration = 2.0\n'
    assert parse_scenario(dropped, "plan.toml").plan_cut_off_warnings() == []
    # a link that loses every sample cuts as a drop does; one that loses some does not
    lossy = BASE + ('\n[[faults]]\nat = 9.0\nkind = "lossy_link"\nlink = [2, 3]\nduration = 2.0\nloss = 1.0\n'
                    '\n[[faults]]\nat = 20.0\nkind = "lossy_link"\nlink = [2, 3]\nduration = 2.0\nloss = 0.9\n')
    assert parse_scenario(lossy, "plan.toml").plan_cut_off_warnings() == [
        "plan.toml: $.faults[0] (lossy_link at 9 s for 2 s) leaves follower 3 with no path to the leader: its "
        "observer dead-reckons the leader meanwhile (Assumption 1 does not hold)"]
    # the leader's process partitioned off: no follower hears it; a follower's partition cuts its own
    # links only (the triangle: 1 and 3 still have each other)
    cut = triangle + ('\n[[faults]]\nat = 9.0\nkind = "partition"\nrobot = 0\nduration = 2.0\n'
                      '\n[[faults]]\nat = 20.0\nkind = "partition"\nrobot = 2\nduration = 2.0\n')
    assert parse_scenario(cut, "plan.toml").plan_cut_off_warnings() == [
        "plan.toml: $.faults[0] (partition at 9 s for 2 s) leaves followers 1, 2, 3 with no path to the leader: "
        "their observers dead-reckon the leader meanwhile (Assumption 1 does not hold)"]


def test_faults_after_the_end_of_a_run_get_a_warning():
    from deploy.faults import late_faults

    plan = "".join(f'\n[[faults]]\nat = {at}\nkind = "garbage"\nduration = 1.0\n' for at in (6.0, 12.0, 16.0))
    sc = parse_scenario(BASE + plan, "plan.toml")
    assert late_faults(sc, 8.0, 0.01, False) == ("$.faults[1] at 12 s, $.faults[2] at 16 s start at or after the "
                                                 "run's last frame (t = 8 s, --duration 8): not injected")
    # a fault on the last frame: a lockstep world holds for it, a real-time run ends with it
    assert late_faults(sc, 12.0, 0.01, True) == ("$.faults[2] at 16 s starts after the run's last frame (t = 12 s, "
                                                 "--duration 12): not injected")
    assert late_faults(sc, 12.0, 0.01, False).startswith("$.faults[1] at 12 s, $.faults[2] at 16 s start at or")
    # --duration between two frames ends on the one before it
    assert late_faults(sc, 12.005, 0.01, True).startswith("$.faults[2] at 16 s starts after the run's last frame (t = 12 s")
    assert late_faults(sc, 11.995, 0.01, True).startswith(
        "$.faults[1] at 12 s, $.faults[2] at 16 s start after the run's last frame (t = 11.99 s")
    assert late_faults(sc, 20.0, 0.01, False) is None


def test_formation_sim_warns_of_the_faults_its_run_ends_before():
    # they were left out of its fault table without a word, where `formation run` warns of them
    from deploy.commands.sim import in_process_warnings

    sc = parse_scenario(_plan((5.0, "kill", 2, 1.0), (12.0, "kill", 3, 1.0)), "plan.toml")
    assert in_process_warnings(sc, dt=None, duration=8.0) == [
        "plan.toml: $.faults[1] at 12 s starts after the run's last frame (t = 8 s, --duration 8): not injected"]
    assert in_process_warnings(sc, dt=None, duration=12.0) == []  # (met on the run's last tick, as in lockstep)
    assert in_process_warnings(sc, dt=0.1, duration=4.05) == [  # (it ends on the tick before 4.05 s)
        "plan.toml: $.faults[0] at 5 s, $.faults[1] at 12 s start after the run's last frame (t = 4 s, --duration 4.05): "
        "not injected"]
    # a fault of a kind the simulator leaves out is named once, in the line that says so
    fleet = parse_scenario(BASE + '\n[[faults]]\nat = 12.0\nkind = "garbage"\nduration = 1.0\n', "fleet.toml")
    assert [line for line in in_process_warnings(fleet, dt=None, duration=8.0) if "not injected" in line] == []
    short = parse_scenario(_plan((5.0, "kill", 2, 1.0), (12.0, "kill", 3, 1.0)).replace(
        f"duration_s = {sc.spec.duration_s:g}", "duration_s = 10"), "short.toml")
    assert short.spec.duration_s == 10.0
    assert in_process_warnings(short, dt=None, duration=None) == [
        "short.toml: $.faults[1] at 12 s starts after the run's last frame (t = 10 s, the file's duration_s = 10): "
        "not injected"]


def test_a_run_that_ends_before_every_fault_of_its_plan_gets_no_fault_columns():
    """`formation compare` and `sweep` decided their fault columns from the plan alone: a run that
    met none of its faults (all after its end) read "never" and "not by the end" there, as if a
    fault had not been recovered from, and a batch's summary "recovered 1" of no fault."""
    from deploy.commands.sim import meets_faults, run_batch

    sc = parse_scenario(_plan((5.0, "kill", 2, 1.0), (12.0, "kill", 3, 1.0)), "plan.toml")
    assert meets_faults(sc, 8.0, None) and meets_faults(sc, 4.0, None) is False
    assert meets_faults(sc, 5.0, None) and meets_faults(sc, 4.95, 0.1) is False  # (its last tick at 4.9 s)
    fleet = parse_scenario(BASE + '\n[[faults]]\nat = 1.0\nkind = "garbage"\nduration = 1.0\n', "fleet.toml")
    assert meets_faults(fleet, 8.0, None) is False  # (a kind the simulator leaves out)
    avoidance = parse_scenario((SHIPPED[0].parent / "paper-avoidance.toml").read_text()  # (it has a [randomize] table)
                               + '\n[[faults]]\nat = 2.0\nkind = "kill"\nrobot = 2\nduration = 1.0\n', "a.toml")
    unmet = run_batch(avoidance, 2, 0, dict(dt=None, duration=1.0), label="b", progress=False).summary
    assert not any(key.startswith("faults") for key in unmet), unmet
    met = run_batch(avoidance, 2, 0, dict(dt=None, duration=4.0), label="b", progress=False).summary
    assert [f["fault"] for f in met["faults"]] == [0] and "faults_recovered_fraction" in met


def test_formation_slots_closer_than_R_are_warned_about():
    """The APF keeps robots off slots closer than R (the leader's own place, (0, 0), is one):
    the formation cannot settle, as `formation new` says of a --spacing not above R."""
    sc = parse_scenario(BASE.replace("xi = [-1.5, 0.75]", "xi = [0.3, 0.2]").replace("xi = [-1.5, -0.75]",
                                                                                       "xi = [0.3, -0.2]"), "s.toml")
    tail = "closer than R = 0.6 m: robots in their slots repel each other, so the formation cannot settle"
    assert sc.start_warnings() == [  # one line, however many pairs (500 followers 0.5 m apart gave 957)
        f"s.toml: 3 pairs of slots are closer than R, the closest: the slots of the leader and follower 2 are "
        f"0.361 m apart, {tail}"]
    on_leader = parse_scenario(BASE.replace("xi = [-1.5, 0.75]", "xi = [0.0, 0.0]"), "l.toml")
    assert on_leader.start_warnings() == [f"l.toml: the slots of the leader and follower 2 are 0 m apart, {tail}"]


def test_observer_gains_too_high_for_the_step_are_warned_about_at_load_and_for_dt(tmp_path):
    """dt * Gamma < 2 keeps the observers' step stable on every graph (README); gamma = 300 at
    10 ms ran to a final E of NaN without a word."""
    big = BASE.replace("gamma = [4.0, 4.0, 4.0]", "gamma = [4.0, 300.0, 4.0]")
    line = ("g.toml: $.observer.gamma: dt * max(gamma) = 3 (dt = 0.01 s, gamma = 300) is not below 2, where the "
            "observers' step is stable on every graph: the estimates may diverge (a smaller gamma or dt)")
    assert parse_scenario(big, "g.toml").start_warnings() == [line]
    sc = parse_scenario(BASE, "ok.toml")
    assert sc.start_warnings() == [] and sc.start_warnings(dt=0.49) == []
    assert [w.split(": ", 2)[1] for w in sc.start_warnings(dt=0.5)] == ["$.observer.gamma"]
    path = tmp_path / "ok.toml"
    path.write_text(BASE)
    done = subprocess.run([sys.executable, "-m", "deploy.cli", "sim", str(path), "--dt", "0.6", "--duration", "1.2",
                           "--no-figures", "--out", str(tmp_path / "o")], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0
    assert done.stderr.splitlines()[0].startswith(f"formation sim: warning: {path}: $.observer.gamma: dt * max(gamma) "
                                                  "= 2.4 (dt = 0.6 s, gamma = 4) is not below 2")


HIDDEN = BASE.replace('w = "0.5 * sin(pi * t / 4)"', 'w = "1e-6/(t-0.3705)"')  # inf at tick 741 of 0.5 ms only
HIDDEN_LINE = ("hidden.toml: $.leader.w: reference '1e-6/(t-0.3705)' is inf at t = 0.3705 s, a tick of the run at "
               "dt = 0.0005 s (it must stay finite and within +-1000)")


def test_a_reference_bad_at_a_tick_of_the_run_only_is_refused(monkeypatch):
    """The load-time check probes a 1 ms grid, not the run's ticks: at dt = 0.5 ms the run got
    w_L = inf at t = 0.3705 s and NaN from then on, exit 0."""
    import deploy.scenario
    from mocap_sim.sim import simulate

    sc = parse_scenario(HIDDEN, "hidden.toml")  # it loads: the 1 ms grid misses it
    assert sc.spec.leader.w == "1e-6/(t-0.3705)"
    with pytest.raises(ScenarioError) as exc:
        sc.check_run(2.0, 0.0005)
    assert str(exc.value) == HIDDEN_LINE
    simulate(sc, duration=2.0)  # at the file's 10 ms no tick meets it
    # a run too long to check beforehand: the simulation checks the values it evaluates anyway
    monkeypatch.setattr(deploy.scenario, "MAX_CHECKED_TICKS", 10)
    sc.check_run(2.0, 0.0005)
    with pytest.raises(ScenarioError) as exc:
        simulate(sc, dt=0.0005, duration=2.0)
    assert str(exc.value) == HIDDEN_LINE


def test_formation_run_refuses_a_reference_bad_at_one_of_its_ticks_before_it_starts(tmp_path):
    path = tmp_path / "hidden.toml"
    path.write_text(HIDDEN)
    for extra in (["--duration", "2"], []):  # (without --duration: the ticks of the file's duration)
        done = subprocess.run([sys.executable, "-m", "deploy.cli", "run", str(path), "--headless", "--rate", "2000",
                               "--run-dir", str(tmp_path / "run"), *extra], capture_output=True, text=True, timeout=60)
        assert done.returncode == 2
        assert done.stderr.splitlines() == [f"formation run: error: {tmp_path}/{HIDDEN_LINE}"]
        assert not (tmp_path / "run").exists()


def test_unsaturated_actuators_stop_at_the_wires_speeds():
    """v_max = inf let a follower far from its slot command |v| > 1e3 m/s, which the mocap drops as
    invalid every tick (the fleet stalled where `formation sim` drove on): the law's limits are
    the wire's at most, the same in both."""
    from mocap_sim.sim import simulate

    far = BASE.replace("pose = [-1.5, 1.5, 1.0]", "pose = [-9000.0, 1.5, 1.0]").replace("duration_s = 40.0",
                                                                                         "duration_s = 0.5")
    sc = parse_scenario(far, "far.toml")
    assert sc.spec.controller.v_max == np.inf and sc.spec.controller.w_max == np.inf  # (the file allows it)
    ctl = sc.law_params().controller
    assert (ctl.v_max, ctl.w_max) == (1e3, 1e3)
    assert simulate(sc).max_abs_v[0] == 1e3  # it was 9000 and more
    sat = parse_scenario(BASE.replace("v_max = inf", "v_max = 0.5"), "s.toml").law_params().controller
    assert sat.v_max == 0.5


def test_a_longer_run_than_the_file_checks_the_leaders_path_over_it():
    """Straight on at 0.6 m/s from x = 2 m the leader is within the wire's positions for the file's
    40 s, not for 20000 s."""
    sc = parse_scenario(BASE.replace('w = "0.5 * sin(pi * t / 4)"', 'w = "0"').replace("pose = [2.0, 0.0, 0.6]",
                                                                                       "pose = [2.0, 0.0, 0.0]"), "s.toml")
    with pytest.raises(ScenarioError, match=r"^s\.toml: \$\.leader: the leader's path goes beyond \|x\|, \|y\| <= "
                                            r"9997\.72 m at t = 1666\d\.\d+ s .*\(over --duration 20000 s\)$"):
        sc.check_run(20000.0, 0.01)
    sc.check_run(16000.0, 0.01)


@pytest.mark.parametrize("fault,where,message", [
    ('kind = "drop_link"\nrobot = 2', "$.faults[0]", "drop_link needs link = [i, j], a graph edge"),
    ('kind = "blind"\nrobot = 2\nlink = [1, 2]', "$.faults[0].link", "blind takes no link (it takes robot)"),
    ('kind = "garbage"\nrobot = 2', "$.faults[0].robot", "garbage takes no robot (it acts on the whole fleet)"),
    ('kind = "drop_link"\nlink = [1, 2]\nrobot = 1', "$.faults[0].robot", "drop_link takes no robot (it takes link)"),
    ('kind = "restart"\nrobot = 2\nduration = 3', "$.faults[0].duration",
     "restart brings its follower back at once (a kill's duration times its restart) and takes no duration"),
])
def test_a_plans_fault_with_a_target_it_does_not_take_is_refused(fault, where, message):
    """A drop_link given a robot and no link was refused as 'needs a graph edge, got 2--1'; a
    blind's stray link, a garbage's robot or a restart's duration was taken silently and did nothing."""
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(BASE + f"\n[[faults]]\nat = 1.0\n{fault}\n", "f.toml")
    assert str(exc.value) == f"f.toml: {where}: {message}"


def test_many_colliding_starts_or_shared_slots_are_named_three_and_counted():
    """A line a pair flooded the terminal for a big fleet's starts: three are named, the rest counted."""
    text = BASE
    for pose in ("[-1.5, 1.5, 1.0]", "[-2.5, -0.5, 0.0]", "[-1.0, -2.0, 1.0]"):
        text = text.replace(f"pose = {pose}", "pose = [2.0, 0.0, 0.0]")  # every robot on the leader
    for xi in ("[-0.75, 0.0]", "[-1.5, 0.75]", "[-1.5, -0.75]"):
        text = text.replace(f"xi = {xi}", "xi = [-1.0, 0.0]")
    lines = parse_scenario(text, "m.toml").start_warnings()
    assert [line.split(": ", 1)[1][:40] for line in lines] == [
        "the leader starts inside r = 0.165 m of ", "the leader starts inside r = 0.165 m of ",
        "the leader starts inside r = 0.165 m of ", "and 3 more pairs of starts closer than r",
        "followers 1 and 2 have the same xi (-1.0", "followers 1 and 3 have the same xi (-1.0",
        "followers 2 and 3 have the same xi (-1.0"]
    assert sum("same xi" in line for line in lines) == 3  # (3 pairs: named, none counted)


def test_an_obstacle_on_the_leaders_path_is_warned_about(tmp_path):
    """The leader drives its reference and avoids nothing: an obstacle its path crosses is a
    collision whatever the followers' law does (a ring of 6 with an obstacle on the leader's
    S-curve counted 129 collision ticks, closest pair 0-o101, and nothing said so before the run)."""
    straight = BASE.replace('v = "0.6 * tanh(t)"', 'v = "0.5"').replace('w = "0.5 * sin(pi * t / 4)"', 'w = "0"')
    ahead = (2.0 + 2.0 * np.cos(0.6), 2.0 * np.sin(0.6))  # the leader at t = 4 s; 0.05 m up: 0.05 cos(0.6) off its line
    text = straight + f"\n[[obstacles]]\nid = 107\nposition = [{ahead[0]:.4f}, {ahead[1] + 0.05:.4f}]\n"
    sc = parse_scenario(text, "o.toml")
    assert sc.start_warnings() == [
        "o.toml: the leader's path passes within r = 0.165 m of obstacle 107 (0.0413 m at t = 4.06 s; the file's $.obstacles[0]): the leader "
        "drives its reference and avoids nothing, so the run counts collisions there (move the obstacle or change "
        "$.leader)"]
    assert sc.start_warnings(duration=3.0) == []  # a run over before the leader gets there
    assert parse_scenario(straight, "ok.toml").start_warnings() == []
    path = tmp_path / "o.toml"
    path.write_text(text)
    out = subprocess.run([sys.executable, "-m", "deploy.cli", "sim", str(path), "--out", str(tmp_path / "r"),
                          "--duration", "2", "--no-figures"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and "leader's path" not in out.stderr, out.stderr


def test_formation_compare_warns_as_formation_sim_does(tmp_path):
    """`formation compare` ran a start that already collides, and a fault plan it leaves out,
    without the warning lines `formation sim` gives for the same file."""
    text = (BASE.replace("pose = [-1.5, 1.5, 1.0]", "pose = [2.0, 0.05, 1.0]")  # (a router restart: the simulator
            + '\n[[faults]]\nat = 1.0\nkind = "restart_router"\nduration = 1.0\n')  # runs links, blinds, kills)
    path = tmp_path / "w.toml"
    path.write_text(text)
    warned = {}
    for command in ("sim", "compare"):
        out = subprocess.run([sys.executable, "-m", "deploy.cli", command, str(path), "--out", str(tmp_path / command),
                              "--duration", "0.05", *(["--no-figures"] if command == "sim" else [])],
                             capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, out.stderr
        warned[command] = [line.split(": warning: ", 1)[1] for line in out.stderr.splitlines() if ": warning: " in line]
    assert len(warned["sim"]) == 2 and warned["compare"] == warned["sim"]


def test_a_field_a_command_sets_its_own_way_gets_a_warning_and_compare_md_names_what_ran(tmp_path):
    """(From a fresh-user walkthrough) `compare --set apf.gain=static` and `--set
    controller.name=jiang` gave the same table as without them, and `sim --controller kanayama
    --gain static` wrote gain "none", all without a word; compare.md did not say what was run."""
    path = tmp_path / "b.toml"
    path.write_text(BASE)
    out = subprocess.run([sys.executable, "-m", "deploy.cli", "compare", str(path), "--out", str(tmp_path / "c"),
                          "--duration", "0.05", "--set", "apf.gain=static", "--set", "controller.name=jiang",
                          "--set", "apf.R=0.7"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert [line for line in out.stderr.splitlines() if "has no effect" in line] == [
        f"formation compare: warning: --set {kv} has no effect: the comparison runs every controller and both APF "
        "gain modes" for kv in ("apf.gain=static", "controller.name=jiang")]
    assert (tmp_path / "c" / "compare.md").read_text().splitlines()[2] == (
        f"{path}, 0.05 s at dt = 0.01 s, with --set apf.gain=static --set controller.name=jiang --set apf.R=0.7")
    for argv, warned in ((["--controller", "kanayama", "--gain", "static"], True),
                         (["--controller", "proposed", "--gain", "static"], False), (["--controller", "jiang"], False)):
        out = subprocess.run([sys.executable, "-m", "deploy.cli", "sim", str(path), "--out", str(tmp_path / "s"),
                              "--duration", "0.05", "--no-figures", *argv], capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, out.stderr
        line = "formation sim: warning: --gain static has no effect: kanayama has no APF, so no APF gain"
        assert (line in out.stderr) == warned, out.stderr


def test_a_graph_entry_given_twice_and_a_mocap_that_drops_everything_are_warned_about():
    """(From a review writing its own files) edges [2, 3] and [3, 2], or pinned [1, 1], ran as
    the graph without them, and dropout = 1 ran a fleet that never moved, all without a word."""
    text = BASE.replace("edges = [[1, 2], [2, 3]]", "edges = [[1, 2], [2, 3], [3, 2]]").replace(
        "pinned = [1]", "pinned = [1, 1]").replace("rate_hz = 100.0", "rate_hz = 100.0\ndropout = 1.0")
    assert parse_scenario(text, "g.toml").start_warnings() == [
        "g.toml: $.graph.edges gives 2-3 more than once (either way round: the graph is undirected): another edge meant?",
        "g.toml: $.graph.pinned gives 1 more than once: another follower meant?",
        "g.toml: $.mocap.dropout = 1: every body is dropped from every frame, so no robot ever sees its pose and none "
        "moves (their pose watchdogs)"]


def test_headings_beyond_a_turn_are_warned_about_as_maybe_degrees():
    """(From a review writing its own files) a heading of 90 meant as degrees started the robot
    at 90 rad, wrapped to 2.035 rad, without a word."""
    text = BASE.replace("pose = [-1.5, 1.5, 1.0]", "pose = [-1.5, 1.5, 90.0]").replace(
        "pose = [2.0, 0.0, 0.6]", "pose = [2.0, 0.0, -180]")
    assert parse_scenario(text, "d.toml").start_warnings() == [
        "d.toml: $.leader.pose[2] = -180, $.followers[0].pose[2] (follower 1) = 90: beyond a whole turn (headings are radians, "
        "wrapped to (-pi, pi]): degrees?"]
    turn = BASE.replace("pose = [-1.5, 1.5, 1.0]", "pose = [-1.5, 1.5, 6.28]")  # (within one turn: no word)
    assert parse_scenario(turn, "t.toml").start_warnings() == []


def test_a_slot_that_ends_inside_R_of_an_obstacle_is_warned_about():
    """An offset that puts a follower's slot on an obstacle where the run ends was run without
    a word: the APF keeps the follower off it, so E(t) may not settle."""
    straight = BASE.replace('v = "0.6 * tanh(t)"', 'v = "0.5"').replace('w = "0.5 * sin(pi * t / 4)"', 'w = "0"')
    end = np.array([2.0 + 20.0 * np.cos(0.6), 20.0 * np.sin(0.6)])  # the leader after the file's 40 s
    slot_3 = end + (-1.5, -0.75)
    text = straight + f"\n[[obstacles]]\nposition = [{slot_3[0]:.4f}, {slot_3[1] + 0.3:.4f}]\n"
    sc = parse_scenario(text, "s.toml")
    assert sc.start_warnings() == [
        "s.toml: the slot of follower 3 where the run ends (t = 40 s) is 0.3 m from obstacle 100 ($.obstacles[0]), "
        "inside R = 0.6 m: the APF keeps follower 3 off it, so E(t) may not settle (move the obstacle, "
        "$.followers[2].xi or $.leader)"]
    assert sc.start_warnings(duration=30.0) == []  # the leader, and its formation, are elsewhere by then


def test_a_reference_beyond_the_actuator_limits_is_warned_about():
    """The leader drives its reference unsaturated; followers keep a world-frame offset only at
    the leader's own speeds, so saturated ones fall behind (a ring of 6 with v = 0.9 tanh(t/2) and
    v_max = 0.5 ended at E = 2.8e3), and nothing said why."""
    limited = BASE.replace("v_max = inf", "v_max = 0.5").replace("w_max = inf", "w_max = 0.4")  # 0.6 tanh(t), 0.5 sin(pi t / 4): above from t = atanh(5/6), 4 asin(0.8) / pi
    sc = parse_scenario(limited, "l.toml")
    assert sc.start_warnings() == [
        "l.toml: $.leader.v: the leader's reference goes above [controller] v_max = 0.5 m/s from t = 1.20 s (up to "
        "|v| = 0.6): the leader is not saturated, its followers are, so they cannot keep their slots",
        "l.toml: $.leader.w: the leader's reference goes above [controller] w_max = 0.4 rad/s from t = 1.18 s (up to "
        "|w| = 0.5): the leader is not saturated, its followers are, so they cannot keep their slots"]
    assert parse_scenario(BASE, "ok.toml").start_warnings() == []  # unsaturated


def test_a_leader_reference_given_as_a_number_is_that_constant(tmp_path):
    """`v = 0.3` in a file, or `--set leader.v=0.3` (whose quotes, `--set leader.v="0.3"`, the
    shell strips), was refused with a hint to quote it: a number is the constant expression."""
    import subprocess
    import sys

    sc = parse_scenario(BASE.replace('v = "0.6 * tanh(t)"', 'v = 0.3').replace('w = "0.5 * sin(pi * t / 4)"', 'w = 1'),
                        "n.toml")
    assert (sc.spec.leader.v, sc.spec.leader.w) == ("0.3", "1")
    path = tmp_path / "s.toml"
    path.write_text(BASE)
    r = subprocess.run([sys.executable, "-m", "deploy.cli", "sim", str(path), "--duration", "0.5", "--no-figures",
                        "--set", "leader.v=0.25", "--out", str(tmp_path / "out")], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
