"""Scenario fields set on the command line (`--set`, `--vary`: deploy.overrides) and `formation sweep`."""

import argparse
import json
import subprocess
import sys
from pathlib import Path

import pytest

from deploy.overrides import set_arg, split_values, vary_arg
from deploy.scenario import ScenarioError, load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parents[2]
AVOID = ROOT / "deploy" / "scenarios" / "paper-avoidance.toml"
FORMATION = ROOT / "deploy" / "scenarios" / "paper-formation.toml"


def cli(*argv, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "deploy.cli", *map(str, argv)], capture_output=True, text=True,
                          timeout=300, cwd=cwd)


# -- parsing ------------------------------------------------------------------------------------
@pytest.mark.parametrize("text, value", [
    ("apf.R=0.6", 0.6), ("apf.R = 0.6", 0.6), ("mocap.rate_hz=50", 50), ("observer.gamma=[4.0, 4, 4]", [4.0, 4, 4]),
    ("controller.v_max=inf", float("inf")), ("apf.gain=static", "static"), ('leader.v="0.1 + 0.01*t"', "0.1 + 0.01*t"),
    ("leader.v=0.1+0.01*t", "0.1+0.01*t"), ("observer.implicit=false", False),
])
def test_a_value_is_read_as_toml_and_a_bare_word_as_a_string(text, value):
    o = set_arg(text)
    assert o.value == value and type(o.value) is type(value)


@pytest.mark.parametrize("text", ["apf.R", "=0.6", "apf.R=", "apf..R=1", "apf.R x=1", ".R=1"])
def test_what_is_not_key_equals_value_is_refused_by_argparse(text):
    with pytest.raises(argparse.ArgumentTypeError):
        set_arg(text)


def test_values_split_at_the_commas_outside_brackets_and_quotes():
    assert split_values('[[1, 2], [2, 3]], [[1, 3]],"a, b",\'c,d\',e') == ["[[1, 2], [2, 3]]", "[[1, 3]]", '"a, b"',
                                                                           "'c,d'", "e"]
    assert [o.value for o in vary_arg("graph.edges=[[1,2],[2,3]],[[1,2],[2,3],[1,3]]")] == [
        [[1, 2], [2, 3]], [[1, 2], [2, 3], [1, 3]]]
    # (a user's trial: a reference's function takes commas, which split it in two)
    assert [o.value for o in vary_arg("leader.v=0.2*tanh(t),minimum(0.35*t,0.35)")] == [
        "0.2*tanh(t)", "minimum(0.35*t,0.35)"]
    with pytest.raises(argparse.ArgumentTypeError, match="twice"):
        vary_arg("apf.R=0.6,0.6")
    with pytest.raises(argparse.ArgumentTypeError, match="empty"):
        vary_arg("apf.R=0.6,,0.7")


@pytest.mark.parametrize("path", sorted((ROOT / "deploy" / "scenarios").glob("*.toml")), ids=lambda p: p.name)
def test_a_scenario_written_back_as_toml_reads_back_the_same(path):
    import tomllib

    from deploy.overrides import to_toml

    raw = tomllib.loads(path.read_text())
    assert tomllib.loads(to_toml(raw)) == raw
    odd = {"s": 'a "quoted"\nline \u0001 é', "x": [float("inf"), -float("inf"), 1e-300, 0.1, [1, [2]]], "k.y": True,
           "t": {"u": {"v": 1}, "e": []}, "arr": [{"id": 1, "p": {"q": 2}}, {"id": 2}]}
    text = to_toml(odd)
    assert tomllib.loads(text) == odd


# -- applying -----------------------------------------------------------------------------------
def test_an_overridden_scenario_is_the_file_with_those_values_written_in(tmp_path):
    """--set is the same as editing the file: the same checked spec, field for field."""
    text = AVOID.read_text()
    edited = (text.replace("\nR = 0.7\n", "\nR = 0.8\n")
              .replace("xi = [-1.0, 0.0]", "xi = [-1.5, 0.25]")
              .replace('gain = "dynamic"', 'gain = "static"')
              .replace("edges = [[1, 2], [2, 3]]", "edges = [[1, 2], [2, 3], [1, 3]]")
              + "\n[arena]\nx = [-5.0, 5.0]\ny = [-4.0, 4.0]\n")
    assert edited.count("\nR = 0.8\n") == 1 and "[-1.5, 0.25]" in edited
    path = tmp_path / "edited.toml"
    path.write_text(edited)
    overrides = [set_arg(t) for t in ("apf.R=0.8", "followers.2.xi=[-1.5, 0.25]", "apf.gain=static",
                                      "graph.edges=[[1, 2], [2, 3], [1, 3]]", "arena.x=[-5, 5]", "arena.y=[-4, 4]")]
    got = load_scenario(AVOID, overrides)
    assert got.spec == load_scenario(path).spec
    assert got.spec != load_scenario(AVOID).spec
    assert got.source == f"{AVOID} with " + " ".join(f"--set {o.text}" for o in overrides)
    # what is stored or handed on (a recording, `run --set`'s processes) is this scenario's TOML
    assert got.text.startswith(f"# {got.source}\n")
    assert parse_scenario(got.text).spec == got.spec
    assert load_scenario(AVOID).text == text


@pytest.mark.parametrize("text, message", [
    ("apf.RR=0.8", " with --set apf.RR=0.8: $.apf: Object contains unknown field `RR` (did you mean `R`?)"),
    ("apf.R=0.2", " with --set apf.R=0.2: $.apf: r must be smaller than R, got r = 0.33, R = 0.2"),
    ("apf.R=abc", " with --set apf.R=abc: $.apf.R: Expected `float`, got `str`: 'abc'"),
    ("followers.9.xi=[0, 0]", ": --set followers.9.xi=[0, 0]: no entry of followers has id 9 (ids: 1, 2, 3)"),
    ("followers.xi=[0, 0]", ": --set followers.xi=[0, 0]: name an entry of followers by its id "
                            "(followers.<id>.<field>), not 'xi'"),
    ("followers.2=1", None),  # a whole entry replaced by a number: the check refuses the list
    ("obstacles.101.position.x=1", ": --set obstacles.101.position.x=1: obstacles.101.position is a value, not a table"),
    ("apf.R.x=1", ": --set apf.R.x=1: apf.R is a value, not a table"),
    ("graph.edges.1=[1, 2]", ": --set graph.edges.1=[1, 2]: graph.edges is a value, not a table"),
])
def test_a_wrong_override_is_one_line_naming_the_file_the_set_and_the_field(text, message):
    with pytest.raises(ScenarioError) as err:
        parse_scenario(AVOID.read_text(), str(AVOID), [set_arg(text)])
    line = str(err.value)
    assert "\n" not in line and line.startswith(str(AVOID))
    if message is not None:
        assert line == f"{AVOID}{message}"


def test_a_fault_of_the_plan_is_named_by_its_place():
    from tests.faults.helpers import FORMATION, with_faults

    text = with_faults(FORMATION, [{"at": 1.0, "kind": "drop_link", "link": [1, 2], "duration": 1.0},
                                   {"at": 2.0, "kind": "lossy_leader_link", "duration": 1.0, "loss": 0.5}])
    sc = parse_scenario(text, "plan.toml", [set_arg("faults.1.loss=0.9"), set_arg("faults.0.at=1.5")])
    assert [(f.at, f.loss) for f in sc.spec.faults] == [(1.5, None), (2.0, 0.9)]
    for bad, message in (("faults.2.loss=0.9", "plan.toml: --set faults.2.loss=0.9: faults has 2 entries: no faults.2"),
                         ("faults.x.loss=0.9", "plan.toml: --set faults.x.loss=0.9: name an entry of faults by its "
                                               "place from 0 (faults.0.<field>), not 'x'")):
        with pytest.raises(ScenarioError) as err:
            parse_scenario(text, "plan.toml", [set_arg(bad)])
        assert str(err.value) == message
    # a scenario without a plan: its faults have no entry 0 (it was "$.faults: Expected `array`,
    # got `object`", the override having made a table of them)
    with pytest.raises(ScenarioError) as err:
        parse_scenario((ROOT / "deploy" / "scenarios" / "paper-formation.toml").read_text(), "f.toml",
                       [set_arg("faults.0.loss=0.5")])
    assert str(err.value) == "f.toml: --set faults.0.loss=0.5: faults has 0 entries: no faults.0"


def test_an_obstacle_without_an_id_is_named_by_its_default_id():
    """An obstacle that gives no id goes by 100 + its place, as the schema numbers it (it was
    "no entry of obstacles has id 100 (ids: None, 200)")."""
    text = AVOID.read_text().replace("id = 101\n", "").replace("id = 102\n", "id = 200\n")
    assert "id = 101" not in text and "id = 200" in text
    sc = parse_scenario(text, "mine.toml", [set_arg("obstacles.100.position=[0.5, 0.25]"),
                                            set_arg("obstacles.200.position=[-1.5, -0.5]")])
    assert [tuple(o.position) for o in sc.spec.obstacles] == [(0.5, 0.25), (-1.5, -0.5)]
    with pytest.raises(ScenarioError) as err:
        parse_scenario(text, "mine.toml", [set_arg("obstacles.101.position=[0, 0]")])
    assert str(err.value) == ("mine.toml: --set obstacles.101.position=[0, 0]: no entry of obstacles has id 101 "
                              "(ids: 100, 200)")


@pytest.mark.parametrize("text, message", [
    ("apf.R=[", "'apf.R=[': '[' is not a TOML value: invalid value"),
    ("apf.xi=[1, 2", "'apf.xi=[1, 2': '[1, 2' is not a TOML value: unclosed array"),
    ("apf.gain='static", "\"apf.gain='static\": \"'static\" is not a TOML value: expected \"'\""),
])
def test_a_value_that_opens_toml_and_is_none_is_refused_not_taken_for_a_string(text, message):
    """`--set 'apf.R=['` was taken for the string "[" (then: Expected `float`, got `str`)."""
    with pytest.raises(argparse.ArgumentTypeError) as err:
        set_arg(text)
    assert str(err.value) == message
    assert set_arg("apf.gain=static").value == "static"  # (a bare word is a string)


def test_formation_sim_set_runs_the_overridden_scenario_and_says_so_in_its_metrics(tmp_path):
    out = tmp_path / "one"
    r = cli("sim", FORMATION, "--set", "apf.R=0.5", "--set", "controller.alpha=2", "--duration", "3", "--no-figures",
            "--out", out)
    assert r.returncode == 0, r.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["overrides"] == ["apf.R=0.5", "controller.alpha=2"]
    plain = tmp_path / "plain"
    assert cli("sim", FORMATION, "--duration", "3", "--no-figures", "--out", plain).returncode == 0
    assert "overrides" not in json.loads((plain / "metrics.json").read_text())
    assert m["max_abs_v"] != json.loads((plain / "metrics.json").read_text())["max_abs_v"]  # alpha took effect


def test_formation_sim_with_a_wrong_set_is_one_line_and_exit_2(tmp_path):
    r = cli("sim", FORMATION, "--set", "controller.alpah=2", "--out", tmp_path / "x")
    assert r.returncode == 2
    assert r.stderr == (f"formation sim: error: {FORMATION} with --set controller.alpah=2: $.controller: Object "
                        "contains unknown field `alpah` (did you mean `alpha`?)\n")
    assert not (tmp_path / "x").exists()


# -- formation sweep ----------------------------------------------------------------------------
def test_a_sweep_row_is_the_run_of_its_formation_sim_command(tmp_path):
    """Every combination runs, in --vary order (the first slowest), and a row's figures are those
    of the `formation sim` command sweep.json gives for it."""
    out = tmp_path / "sweep"
    r = cli("sweep", FORMATION, "--vary", "apf.R=0.5,0.7", "--vary", "controller.alpha=0.5,1,2", "--set",
            "observer.sigma_v=1.5", "--duration", "4", "--out", out)
    assert r.returncode == 0, r.stderr
    data = json.loads((out / "sweep.json").read_text())
    assert [tuple(row["values"].values()) for row in data["rows"]] == [
        (R, a) for R in ("0.5", "0.7") for a in ("0.5", "1", "2")]
    assert data["set"] == ["observer.sigma_v=1.5"]
    lines = (out / "sweep.csv").read_text().splitlines()
    assert len(lines) == 7 and lines[0].startswith("apf.R,controller.alpha,settle_time_s,")
    assert (out / "sweep.md").read_text().count("\n| `") == 6 and (out / "sweep_E.png").exists()
    row = data["rows"][4]  # R = 0.7, alpha = 1
    assert row["command"] == (f"formation sim {FORMATION} --set observer.sigma_v=1.5 --set apf.R=0.7 "
                              "--set controller.alpha=1 --duration 4.0")
    one = tmp_path / "one"
    argv = row["command"].split()[1:]
    assert cli(*argv, "--no-figures", "--out", one).returncode == 0
    alone = json.loads((one / "metrics.json").read_text())
    assert row["metrics"] == {k: alone[k] for k in row["metrics"]}
    assert len({json.dumps(row["metrics"]) for row in data["rows"]}) == 6  # every combination ran its own values


def test_a_batch_sweep_gives_every_combination_the_same_random_starts(tmp_path):
    """Two spellings of one value are two combinations of the same scenario: with the same starts
    and seeds they give the same row; another value gives another."""
    out = tmp_path / "sweep"
    r = cli("sweep", AVOID, "--vary", "apf.R=0.7,0.70,0.9", "--batch", "4", "--duration", "3", "--out", out)
    assert r.returncode == 0, r.stderr
    rows = json.loads((out / "sweep.json").read_text())["rows"]
    assert rows[0]["metrics"] == rows[1]["metrics"] != rows[2]["metrics"]
    assert set(rows[0]["metrics"]) >= {"instances_with_collisions", "settled_fraction", "min_distance_m"}
    assert rows[2]["command"].endswith("--set apf.R=0.9 --batch 4 --duration 3.0")
    assert not (out / "sweep_E.png").exists()  # (batches: no single E(t) to draw)
    # in worker processes, the same rows
    par = tmp_path / "jobs"
    r = cli("sweep", AVOID, "--vary", "apf.R=0.7,0.70,0.9", "--batch", "4", "--duration", "3", "--jobs", "2", "--out", par)
    assert r.returncode == 0, r.stderr
    assert json.loads((par / "sweep.json").read_text())["rows"] == rows
    assert r.stderr.count(" done (apf.R=") == 3


@pytest.mark.parametrize("argv, message", [
    (["--vary", "apf.R=0.6,0.7", "--vary", "apf.R=0.8"], "--vary apf.R is given twice: give all its values in one --vary"),
    (["--vary", "apf.R=0.6,0.7", "--set", "apf.R=0.8"], "apf.R is both --set and --vary"),
    (["--vary", "apf.R=" + ",".join(f"0.{k:03d}" for k in range(400, 450)), "--vary",
      "controller.alpha=" + ",".join(str(k) for k in range(1, 22))], "--vary gives 1050 combinations, more than 1000"),
    (["--vary", "apf.R=0.7,0.2"], f"{AVOID} with --vary apf.R=0.2: $.apf: r must be smaller than R, got r = 0.33, R = 0.2"),
    (["--set", "controller.alpha=2", "--vary", "apf.R=0.7,0.2"],
     f"{AVOID} with --set controller.alpha=2 --vary apf.R=0.2: $.apf: r must be smaller than R, got r = 0.33, R = 0.2"),
])
def test_a_bad_sweep_is_refused_in_one_line_before_anything_runs(tmp_path, argv, message):
    out = tmp_path / "sweep"
    r = cli("sweep", AVOID, *argv, "--duration", "2", "--out", out)
    assert r.returncode == 2
    assert r.stderr == f"formation sweep: error: {message}\n"
    assert not out.exists()


def test_a_vary_without_values_names_the_form_of_a_vary():
    with pytest.raises(argparse.ArgumentTypeError) as err:
        vary_arg("apf.R")
    assert str(err.value) == "'apf.R' is not KEY=V1,V2,... (e.g. apf.R=0.5,0.7,0.9)"


def test_a_batch_sweep_of_a_scenario_that_cannot_batch_is_refused_before_anything_runs(tmp_path):
    """The batch's own checks ([randomize], its size, room in the box) ran only as each
    combination's batch started: the sweep made its --out directory, then failed naming one
    combination."""
    out = tmp_path / "sweep"
    r = cli("sweep", FORMATION, "--vary", "apf.R=0.5,0.6", "--batch", "2", "--duration", "2", "--out", out)
    assert r.returncode == 2
    assert r.stderr == (f"formation sweep: error: {FORMATION} with --vary apf.R=0.5: $.randomize: --batch needs a "
                        "[randomize] table, the box its random follower starts are drawn from: x = [min, max] and "
                        "y = [min, max] (m; optional theta, min_clearance_m, seed)\n")
    assert not out.exists()


@pytest.mark.parametrize("given, said", [
    ("apf.R=0.5;0.6", "$.apf.R: Expected `float`, got `str`: '0.5;0.6' (a --set takes one value; a --vary's values are "
                      "separated by commas)"),
    ("followers.2.xi=0,0", "$.followers[1].xi (follower 2): Expected `array`, got `str`: '0,0' (an array is written in "
                           "brackets: [0, 0])"),
    ("apf.R=abc", "$.apf.R: Expected `float`, got `str`: 'abc'"),
])
def test_a_value_taken_as_a_string_says_what_it_was_and_how_to_write_it(given, said):
    """(A user's trial) `--vary apf.R=0.5;0.6` and `--set followers.2.xi=0,0` said only
    "Expected float, got str" (a value that is no TOML value is a string)."""
    with pytest.raises(ScenarioError) as exc:
        load_scenario(FORMATION, [set_arg(given)])
    assert str(exc.value) == f"{FORMATION} with --set {given}: {said}"
