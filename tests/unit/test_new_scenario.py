"""`formation new`: a scenario of the user's fleet size that loads, simulates and refuses bad input."""

import subprocess
import sys

import pytest

from deploy.cli import main
from deploy.scenario import load_scenario


@pytest.mark.parametrize("n", [1, 7, 30])
def test_the_written_scenario_loads_with_n_followers(tmp_path, n):
    out = tmp_path / "mine.toml"
    assert main(["new", "--followers", str(n), "--out", str(out), "--spacing", "1.5"]) == 0
    sc = load_scenario(out)
    assert sc.n_followers == n
    assert out.read_text().startswith(f"# written by `formation new --followers {n} --spacing 1.5")


def test_it_refuses_to_overwrite_and_bad_values_in_one_line(tmp_path):
    out = tmp_path / "mine.toml"
    out.write_text("keep me")
    for argv in (["--followers", "3", "--out", str(out)], ["--followers", "0"], ["--followers", "3", "--spacing", "-1"],
                 ["--followers", "3", "--out", str(tmp_path / "no" / "such" / "dir.toml")],
                 ["--followers", "3", "--spacing", "0.1"]):  # slots inside the collision radius
        r = subprocess.run([sys.executable, "-m", "deploy.cli", "new", *argv], capture_output=True, text=True, timeout=60)
        assert r.returncode == 2, argv
        # one error line (argparse puts its usage before it for a malformed option value)
        assert r.stderr.strip().splitlines()[-1].startswith("formation new: error: "), r.stderr
        assert "Traceback" not in r.stderr
    assert out.read_text() == "keep me"


def test_slots_closer_than_R_are_written_with_a_warning(tmp_path):
    out = tmp_path / "tight.toml"
    r = subprocess.run([sys.executable, "-m", "deploy.cli", "new", "--followers", "4", "--spacing", "0.3", "--out",
                        str(out)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and out.exists()
    assert r.stderr.startswith("formation new: warning: --spacing 0.3 m is not above R = 0.6"), r.stderr


@pytest.mark.parametrize("graph", ["grid", "chain", "ring", "complete", "star"])
def test_a_small_generated_fleet_forms_up_without_collision(tmp_path, graph):
    from mocap_sim.sim import simulate

    out = tmp_path / "six.toml"
    assert main(["new", "--followers", "6", "--out", str(out), "--duration", "40", "--graph", graph]) == 0
    m = simulate(load_scenario(out)).metrics()
    assert m["collisions"] == 0
    assert m["settle_time_s"] is not None


def test_the_graph_chosen_is_the_one_written():
    from deploy.generate import grid_scenario_toml
    from deploy.scenario import parse_scenario

    def graph(name, n=5):
        spec = parse_scenario(grid_scenario_toml(n, graph=name), "<new>").spec.graph
        return sorted(tuple(sorted(e)) for e in spec.edges), sorted(spec.pinned)

    assert graph("chain") == ([(1, 2), (2, 3), (3, 4), (4, 5)], [1])
    assert graph("ring") == ([(1, 2), (1, 5), (2, 3), (3, 4), (4, 5)], [1])
    assert graph("ring", 2) == ([(1, 2)], [1])  # (a ring of two is their one link)
    assert graph("complete", 4) == ([(1, 2), (1, 3), (1, 4), (2, 3), (2, 4), (3, 4)], [1])
    assert graph("star") == ([], [1, 2, 3, 4, 5])
    assert graph("grid", 4) == ([(1, 2), (1, 3), (2, 4), (3, 4)], [1, 2])  # 2x2, first column pinned
    assert graph("chain", 1) == ([], [1])


def test_the_header_and_the_name_say_a_graph_other_than_the_grid(tmp_path):
    out = tmp_path / "ring.toml"
    assert main(["new", "--followers", "3", "--graph", "ring", "--out", str(out)]) == 0
    assert out.read_text().splitlines()[0].endswith("--seed 0 --graph ring`: edit freely, `formation sim` checks it")
    assert load_scenario(out).name == "ring-3"  # (it was grid-3: a run directory named after another graph)


def test_the_header_command_writes_the_same_file_again_with_a_name_given(tmp_path):
    """The header's command left out --name: run again, it wrote a file of another name."""
    first, again = tmp_path / "first.toml", tmp_path / "again.toml"
    assert main(["new", "--followers", "2", "--graph", "chain", "--name", "mybots", "--out", str(first)]) == 0
    header = first.read_text().splitlines()[0]
    command = header.split("`")[1].split()
    assert command[:2] == ["formation", "new"] and command[-2:] == ["--name", "mybots"]
    assert main([*command[1:], "--out", str(again)]) == 0
    assert again.read_text() == first.read_text()


def test_the_description_counts_its_followers_in_words():
    from deploy.generate import grid_scenario_toml
    from deploy.scenario import parse_scenario

    def description(n):
        return parse_scenario(grid_scenario_toml(n, graph="ring"), "<new>").spec.description

    assert description(1) == "1 follower in a 1x1 grid behind a leader, ring graph (generated)"  # was "1 followers"
    assert description(6) == "6 followers in a 2x3 grid behind a leader, ring graph (generated)"


def test_a_duration_shorter_than_a_frame_is_named_as_the_option_given():
    """`--duration 0.001` was refused as "<grid-3>: $.duration_s: ...", a file and field the user
    never wrote: the line names the option (and --rate, whose period it is measured against)."""
    r = subprocess.run([sys.executable, "-m", "deploy.cli", "new", "--followers", "3", "--duration", "0.001",
                        "--rate", "50"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip() == ("formation new: error: --duration: 0.001 s is shorter than one frame period "
                                "(0.02 s at --rate 50)")


def test_an_out_that_is_a_directory_or_empty_is_named_as_such(tmp_path):
    """They were "DIR: exists (not overwritten)" and ".: exists (not overwritten)": an empty
    --out was named as the current directory, and neither said what to give instead. A file that
    cannot be written names --out."""
    for out, line in ((str(tmp_path), f"formation new: error: {tmp_path}: is a directory: give the file to write "
                                      f"(--out {tmp_path / 'grid-3.toml'})"),
                      ("", "formation new: error: --out: an empty path: give the file to write"),
                      (str(tmp_path / "no-such-dir" / "x.toml"),  # (it said "PATH: No such file or directory")
                       f"formation new: error: --out {tmp_path / 'no-such-dir' / 'x.toml'}: cannot write it: No such "
                       "file or directory")):
        r = subprocess.run([sys.executable, "-m", "deploy.cli", "new", "--followers", "3", "--out", out],
                           capture_output=True, text=True, timeout=60, cwd=tmp_path)
        assert r.returncode == 2 and r.stderr.strip().splitlines() == [line], r.stderr
    assert list(tmp_path.iterdir()) == []


def test_a_generated_scenario_batches(tmp_path):
    """(From a user's trial) `formation sim --batch` of a `formation new` file said it needs a
    [randomize] table, which `formation new` did not write: it writes a box around the slots."""
    import json

    path = tmp_path / "g.toml"
    assert main(["new", "--followers", "10", "--out", str(path)]) == 0
    r = subprocess.run([sys.executable, "-m", "deploy.cli", "sim", str(path), "--batch", "3", "--duration", "1",
                        "--no-figures", "--out", str(tmp_path / "b")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "warning" not in r.stderr, r.stderr
    batch = json.loads((tmp_path / "b" / "batch.json").read_text())
    assert len(batch["instances"]) == 3 and batch["summary"]["instances_with_collisions"] == 0


@pytest.mark.parametrize("spacing", [0.2, 0.3, 0.5, 0.7, 1.0, 2.0])
def test_no_two_generated_starts_are_within_r_whatever_the_spacing(spacing):
    """(A user's trial) `formation new --spacing 0.5` wrote two starts 0.133 m apart, which its
    own `formation check` then called a collision from t = 0: the jitter is cut to the spacing."""
    import numpy as np

    from deploy.generate import GRID_R, grid_scenario_toml
    from deploy.scenario import parse_scenario

    for seed in range(5):
        sc = parse_scenario(grid_scenario_toml(30, spacing=spacing, seed=seed), "<generated>")
        xy = sc.initial_poses[:, :2]
        d = np.linalg.norm(xy[:, None] - xy[None], axis=-1)[np.triu_indices(len(xy), 1)]
        assert d.min() > GRID_R, (spacing, seed, d.min())
    # the default spacing keeps its jitter of up to 0.2 m (the files written before: the same)
    sc = parse_scenario(grid_scenario_toml(30), "<generated>")
    off = np.abs(sc.initial_poses[1:, :2] - sc.xi)
    assert 0.18 < off.max() <= 0.2
