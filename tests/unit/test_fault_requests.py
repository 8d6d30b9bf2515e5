"""Fault requests naming a robot or link the fleet does not have are refused (they used to end
the run: a restart of follower 99 spawned a process that died at once)."""

import subprocess
import sys

import pytest

from deploy.scenario import load_scenario


@pytest.fixture(scope="module")
def chain(scenarios_dir):
    return load_scenario(scenarios_dir / "paper-formation.toml")  # leader -> 1, 1-2, 2-3


@pytest.mark.parametrize("kind,robot,peer", [
    ("kill", 2, -1), ("restart", 3, -1), ("partition", 1, -1), ("heal", -1, -1), ("blind", 0, -1),
    ("drop_link", 1, 2), ("drop_link", 3, 2), ("restore_link", 1, 2), ("restore_link", -1, -1),
    ("drop_leader_link", -1, -1), ("drop_leader_link", 1, -1), ("restore_leader_link", 1, -1),
    ("restart_router", -1, -1), ("garbage", -1, -1),
])
def test_targets_the_fleet_has_are_accepted(chain, kind, robot, peer):
    assert chain.fault_target_problem(kind, robot, peer) is None


@pytest.mark.parametrize("kind,robot,peer", [
    ("kill", 0, -1), ("kill", 99, -1), ("restart", -1, -1), ("partition", 4, -1), ("blind", 7, -1),
    ("drop_link", 1, 3), ("drop_link", 1, 1), ("drop_link", -1, -1), ("restore_link", 9, 2),
    ("drop_leader_link", 2, -1), ("restore_leader_link", 5, -1), ("heal", 0, -1),
])
def test_targets_it_does_not_have_are_refused_with_a_reason(chain, kind, robot, peer):
    problem = chain.fault_target_problem(kind, robot, peer)
    assert problem is not None and kind in problem


def test_the_cli_refuses_before_sending(scenarios_dir):
    r = subprocess.run([sys.executable, "-m", "deploy.cli", "fault", "restart", "--robot", "99", "--scenario",
                        str(scenarios_dir / "paper-formation.toml"), "--router", "tcp/127.0.0.1:9"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip().endswith("restart needs a follower id in 1..3, got 99")
    assert r.stderr.count("\n") == 1
