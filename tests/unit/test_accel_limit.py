"""Acceleration limits ([controller] accel_v_max, accel_w_max): the law's commands ramp from the
robot's last one, in `formation sim` and in a follower process alike."""

from __future__ import annotations

import time

import numpy as np
import pytest

from agents import wire
from agents.core.controller import ControllerParams
from agents.core.errors import ParameterError
from agents.core.law import LawInputs, LawParams, LawState, law_step
from agents.follower import FollowerNode
from deploy.overrides import set_arg
from deploy.scenario import ScenarioError, load_scenario, parse_scenario
from mocap_sim.sim import simulate

RAMP = ("controller.accel_v_max=1", "controller.accel_w_max=2")


def test_ramp_moves_a_command_by_at_most_accel_dt_from_the_last_one():
    ctl = ControllerParams(v_max=0.7, w_max=np.pi, accel_v_max=1.0, accel_w_max=2.0)
    v, w = ctl.saturate(np.array([5.0, -5.0, 0.3, 0.305]), np.array([4.0, -4.0, 0.0, 1.0]))
    last = np.array([[0.5, 0.0], [0.0, 3.0], [0.3, 0.1], [0.3, 0.99]])
    v, w = ctl.ramp(v, w, last, 0.01)
    assert np.allclose(v, [0.51, -0.01, 0.3, 0.305])  # within 0.01 of the last: as asked
    assert np.allclose(w, [0.02, 2.98, 0.08, 1.0])
    # from rest (None), and an axis without a limit passes through
    v, w = ControllerParams(accel_v_max=2.0).ramp(np.array(0.5), np.array(3.0), None, 0.1)
    assert float(v) == pytest.approx(0.2) and float(w) == 3.0


def test_no_acceleration_limit_by_default_and_none_below_zero():
    assert not ControllerParams().ramped and ControllerParams(accel_w_max=1.0).ramped
    with pytest.raises(ParameterError, match="accel_v_max"):
        ControllerParams(accel_v_max=0.0)


def _inputs(pose_age: float, cmd_prev):
    return LawInputs(
        pose=np.array([0.0, 0.0, 0.0]), pose_age=np.asarray(pose_age), xi=np.array([-1.0, 0.0]),
        bodies=np.zeros((2, 2)), body_mask=np.array([False, False]), nb_est=np.zeros((0, 5)),
        nb_rate=np.zeros((0, 3)), nb_weight=np.zeros(0), leader=np.zeros(5), leader_rate=np.zeros(3),
        pin=np.asarray(0.0), cmd_prev=cmd_prev,
    )


def test_the_law_ramps_its_command_but_a_watchdog_stop_is_at_once():
    state = LawState(est=np.array([3.0, 0.0, 0.0, 0.5, 0.0]), rate=np.zeros(3), gain=np.ones(2))
    plain = LawParams(controller=ControllerParams(v_max=np.inf, w_max=np.inf))
    ramped = LawParams(controller=ControllerParams(v_max=np.inf, w_max=np.inf, accel_v_max=1.0, accel_w_max=1.0))
    moving = np.array([0.4, 0.0])
    _, out = law_step(state, _inputs(0.0, moving), plain)
    assert float(out.v) == pytest.approx(2.5)  # v_hat + alpha x_E: far from the last command
    _, out = law_step(state, _inputs(0.0, moving), ramped)
    assert float(out.v) == pytest.approx(0.41)
    _, out = law_step(state, _inputs(1.0, moving), ramped)  # no fresh pose for 1 s: stop now
    assert float(out.v) == 0.0 and bool(out.stopped)


def test_a_scenario_sets_the_limits_and_refuses_a_bad_one(scenarios_dir):
    path = scenarios_dir / "paper-formation.toml"
    ctl = load_scenario(path, [set_arg(s) for s in RAMP]).law_params().controller
    assert (ctl.accel_v_max, ctl.accel_w_max) == (1.0, 2.0)
    assert load_scenario(path).law_params().controller.accel_v_max == np.inf
    text = path.read_text().replace("\n[controller]\n", "\n[controller]\naccel_v_max = -1\n")
    with pytest.raises(ScenarioError, match=r"\$\.controller\.accel_v_max"):
        parse_scenario(text, "bad.toml")


def test_a_reference_that_changes_faster_than_the_followers_may_is_warned(scenarios_dir):
    """paper-formation's v_L = 0.6 tanh(t) changes at 0.6 m/s^2 at t = 0."""
    path = scenarios_dir / "paper-formation.toml"

    def warned(limit):
        sc = load_scenario(path, [set_arg(f"controller.accel_v_max={limit}")])
        return [w for w in sc.start_warnings() if "$.leader" in w]

    assert warned(1.0) == []
    (line,) = warned(0.5)
    assert "$.leader.v" in line and "changes faster than [controller] accel_v_max = 0.5 m/s^2 from t = 0.00 s" in line


def test_a_leader_that_starts_faster_than_its_followers_reach_soon_is_warned(scenarios_dir):
    """paper-avoidance's leader drives v = 0.1 m/s, w = 0.3 rad/s from t = 0, its followers start
    at rest: a ramp of more than START_RAMP_WARN_S (1 s) to the leader's start speed is warned
    (0.1 s at 1 m/s^2 is not)."""
    path = scenarios_dir / "paper-avoidance.toml"

    def warned(*sets):
        return [w for w in load_scenario(path, [set_arg(s) for s in sets]).start_warnings() if "$.leader" in w]

    assert warned(*RAMP) == []
    lines = warned("controller.accel_v_max=0.02", "controller.accel_w_max=0.02")
    assert [ln.split(": ", 2)[1] for ln in lines] == ["$.leader.v", "$.leader.w"]
    assert "starts at v = 0.1 m/s at once" in lines[0] and "need 5 s to reach it" in lines[0]
    assert "need 15 s to reach it" in lines[1]


def _steps(cmd):
    """|change| of each follower's v and w from one tick to the next, from rest at t = 0."""
    full = np.concatenate([np.zeros_like(cmd[:1]), cmd], axis=0)
    return np.abs(np.diff(full, axis=0))


def test_a_ramped_run_in_the_simulator_keeps_every_step_within_the_limits(scenarios_dir):
    """paper-experiment, with its mocap noise (whose stiff field makes the law's commands jump
    by up to 1.34 m/s a tick, README: Measured figures): with the limits no step is more than
    accel dt, the run has no collision and settles."""
    path = scenarios_dir / "paper-experiment.toml"
    plain = simulate(load_scenario(path), record=True)
    res = simulate(load_scenario(path, [set_arg(s) for s in RAMP]), record=True)
    dt = res.params.dt
    for run, limited in ((plain, False), (res, True)):
        steps = _steps(run.trajectory.cmd[:, 0, 1:])
        within = (steps[..., 0].max() <= 1.0 * dt + 1e-12) and (steps[..., 1].max() <= 2.0 * dt + 1e-12)
        assert within == limited
    m = res.metrics()
    assert m["collisions"] == 0 and m["settle_time_s"] is not None


def test_a_follower_killed_and_restarted_in_the_simulator_starts_again_from_rest(scenarios_dir):
    """A killed follower's robot stops, and the new process ramps from rest (as a follower process
    does, agents.follower): paper-avoidance-faults kills follower 3 from 30 s to 35 s."""
    sc = load_scenario(scenarios_dir / "paper-avoidance-faults.toml",
                       [set_arg(s) for s in RAMP] + [set_arg("duration_s=40")])
    res = simulate(sc, record=True)
    cmd = res.trajectory.cmd[:, 0, 3]  # follower 3's (v, w)
    k_kill, k_back = round(30 / res.params.dt), round(35 / res.params.dt)
    assert np.all(cmd[k_kill:k_back] == 0.0)
    assert np.abs(cmd[k_back - 1] - cmd[k_back - 2]).max() == 0.0
    assert np.abs(cmd[k_back]).max() > 0.0  # moving again, by a step from rest
    assert abs(cmd[k_back, 0]) <= 1.0 * res.params.dt + 1e-12 and abs(cmd[k_back, 1]) <= 2.0 * res.params.dt + 1e-12
    steps = _steps(res.trajectory.cmd[:, 0, 1:])[..., 0]
    assert steps[k_kill, 2] > 1.0 * res.params.dt  # the kill stops the robot at once (a base's timeout),
    steps[k_kill, 2] = 0.0
    assert steps.max() <= 1.0 * res.params.dt + 1e-12  # every other step is ramped


def _frame(sc, seq, applied=-1):
    """Frame ``seq`` with every body still, the world saying it applied follower 1's command of
    frame ``applied`` over the step before (-1: none; a tracker's bridge never says)."""
    bodies = [wire.Body(id=b, kind=wire.ROBOT, x=float(b), y=0.0, theta=0.0, valid=True,
                        cmd_seq=applied if b == 1 else -1) for b in sc.body_ids]
    return wire.MocapFrame(version=wire.PROTOCOL_VERSION, seq=seq, stamp=seq * 0.01, wall=time.time(), bodies=bodies)


def test_a_follower_process_ramps_from_the_command_the_world_says_it_applied(scenarios_dir):
    """Each frame names the command the world drove the robot with over the step before
    (Body.cmd_seq): the follower ramps from that one, so a late command (the world drove the one
    before), a stop (none) and a world reset (robots placed anew) ramp from what the robot did."""
    sc = load_scenario(scenarios_dir / "paper-formation.toml", [set_arg(s) for s in RAMP])
    node = FollowerNode(sc, 1)
    # (backwards: its slot is behind it; 1 m and more away, the ramp is at its limit)
    vs = [-node.step(_frame(sc, k, k - 1))[1].v for k in range(5)]
    assert vs == pytest.approx([0.01, 0.02, 0.03, 0.04, 0.05])
    assert -node.step(_frame(sc, 5, 3))[1].v == pytest.approx(0.05)  # the command of frame 4 came late
    assert -node.step(_frame(sc, 6, 5))[1].v == pytest.approx(0.06)
    assert -node.step(_frame(sc, 9, 6))[1].v == pytest.approx(0.07)  # frames 7, 8 skipped: still driving
    assert -node.step(_frame(sc, 14, -1))[1].v == pytest.approx(0.01)  # stopped by the world's timeout
    node.step(_frame(sc, 15, 14))
    assert -node.step(_frame(sc, 0, 15))[1].v == pytest.approx(0.01)  # a reset: at rest again
    plain = FollowerNode(load_scenario(scenarios_dir / "paper-formation.toml"), 1)
    assert -plain.step(_frame(sc, 0))[1].v > 0.4  # (without the limits: no ramp)


def test_a_follower_fed_by_a_bridge_ramps_from_its_last_command_while_a_base_drives_it(scenarios_dir):
    """A tracker's bridge names no command (cmd_seq -1 always): the last one sent drives the base
    while it answers one of the CMD_TIMEOUT_FRAMES frames before the step (the world's and
    `formation driver`'s timeout), then the base has stopped."""
    assert wire.CMD_TIMEOUT_FRAMES == 3
    sc = load_scenario(scenarios_dir / "paper-formation.toml", [set_arg(s) for s in RAMP])
    node = FollowerNode(sc, 1)
    vs = [-node.step(_frame(sc, k))[1].v for k in range(5)]
    assert vs == pytest.approx([0.01, 0.02, 0.03, 0.04, 0.05])
    assert -node.step(_frame(sc, 8))[1].v == pytest.approx(0.06)  # the command of frame 4 drove step 7 too
    assert -node.step(_frame(sc, 13))[1].v == pytest.approx(0.01)  # 5 frames on: stopped


def test_a_ramped_batch_gives_its_runs_numbers_alone(scenarios_dir):
    from mocap_sim.sim import random_initial_poses

    sc = load_scenario(scenarios_dir / "paper-avoidance.toml", [set_arg(s) for s in RAMP])
    poses = random_initial_poses(sc, 3, 0)
    batch = simulate(sc, initial_poses=poses, duration=5, record=True).trajectory.cmd
    for m in range(3):
        alone = simulate(sc, initial_poses=poses[m:m + 1], duration=5, record=True).trajectory.cmd[:, 0]
        assert np.array_equal(alone, batch[:, m])
    largest = _steps(batch[:, :, 1:])[..., 0].max()
    assert 0.01 - 1e-12 <= largest <= 0.01 + 1e-12  # (every instance ramps, at the limit)


def test_a_ramp_that_lets_robots_close_more_than_the_fields_band_while_they_brake_is_warned(scenarios_dir):
    """Two robots driving at each other at v_max close v_max^2 / accel_v_max while they brake; the
    APF pushes only within R - r of a body. paper-avoidance (R - r = 0.37 m): v_max = inf and 0.7
    m/s with 1 m/s^2 are warned (measured, README: 35 and 1 of 200 random starts collided); at
    2 m/s^2 (0.245 m) not, nor paper-experiment (R - r = 0.735 m) at 1 m/s^2 (0.49 m)."""

    def braking(name, *sets):
        sc = load_scenario(scenarios_dir / f"{name}.toml", [set_arg(s) for s in sets])
        return [w for w in sc.start_warnings() if "$.controller.accel_v_max" in w]

    (line,) = braking("paper-avoidance", "controller.accel_v_max=1")
    assert "with v_max = inf" in line and "R - r = 0.37 m" in line
    (line,) = braking("paper-avoidance", "controller.accel_v_max=1", "controller.v_max=0.7")
    assert "at v_max = 0.7 m/s close 0.49 m while they brake at 1 m/s^2, more than R - r = 0.37 m" in line
    assert braking("paper-avoidance", "controller.accel_v_max=2", "controller.v_max=0.7") == []
    assert braking("paper-experiment", "controller.accel_v_max=1") == []
    assert braking("paper-avoidance") == []  # (no ramp)
