"""The arena (a scenario's [arena]): a robot outside it stops, the leader too, in the simulator
and in the processes alike; a formation offset larger than it is refused; a scenario whose starts
lie outside it is refused in one line."""

import logging
import time

import numpy as np
import pytest

from agents import wire
from agents.core.law import outside_arena
from deploy.scenario import ScenarioError, parse_scenario

V = wire.PROTOCOL_VERSION
# paper-formation's leader weaves north-east from (2, 0): it reaches y = 5 at 10.53 s
ARENA = "\n[arena]\nx = [-3.0, 4.0]\ny = [-3.0, 5.0]\n"


def _formation(scenarios_dir, extra=ARENA):
    return parse_scenario((scenarios_dir / "paper-formation.toml").read_text() + extra, "<arena>")


def test_outside_is_strictly_beyond_the_box():
    box = (-1.0, 1.0, 0.0, 2.0)
    xy = np.array([[0.0, 1.0], [1.0, 2.0], [1.0001, 1.0], [0.0, -0.1], [-1.5, 3.0]])
    assert outside_arena(xy, box).tolist() == [False, False, True, True, True]
    assert outside_arena(xy, None) is None


def test_in_the_simulator_the_leader_and_its_followers_stop_at_the_fence(scenarios_dir):
    from mocap_sim.sim import simulate

    fenced = simulate(_formation(scenarios_dir), duration=20.0)
    free = simulate(_formation(scenarios_dir, ""), duration=20.0)
    poses, ref = fenced.trajectory.poses[:, 0], free.trajectory.poses[:, 0]  # (T, R, 3)
    y = poses[..., 1]
    out = np.flatnonzero((y > 5.0).any(axis=1))
    assert out.size, "nothing reached the fence"
    k = out[0]  # the first tick a robot stands outside: the run is the free one up to it
    assert np.array_equal(poses[:k + 1], ref[:k + 1]) and not np.array_equal(poses, ref)
    step = max(float(fenced.max_abs_v[0]), 0.6) * 0.01
    assert y.max() <= 5.0 + step  # one step past the fence, then stopped
    leader_out = np.flatnonzero(y[:, 0] > 5.0)
    assert leader_out.size and np.array_equal(poses[leader_out[0]:, 0], np.broadcast_to(poses[leader_out[0], 0],
                                                                                           poses[leader_out[0]:, 0].shape))
    cmd = fenced.trajectory.cmd[:, 0]
    outside = y > 5.0
    assert (cmd[outside] == 0.0).all()
    assert fenced.metrics()["collisions"] == 0


def test_a_follower_process_outside_stops_and_says_so_once(scenarios_dir, caplog):
    from agents.follower import FollowerNode

    sc = _formation(scenarios_dir)
    node = FollowerNode(sc, 1)

    def frame(seq, x):
        bodies = [wire.Body(id=b, kind=wire.ROBOT, x=x if b == 1 else 0.0, y=0.0 if b != 1 else 1.0, theta=0.0,
                            valid=True) for b in sc.body_ids]
        return wire.MocapFrame(version=V, seq=seq, stamp=seq * 0.01, wall=time.time(), bodies=bodies)

    with caplog.at_level(logging.WARNING, logger="formation.follower"):
        _, cmd, tel = node.step(frame(0, -1.0))
        assert tel.watchdog == "ok" and cmd.v != 0.0
        for seq in (1, 2):
            _, cmd, tel = node.step(frame(seq, 4.5))
            assert tel.watchdog == "geofence" and cmd.v == 0.0 and cmd.w == 0.0
    said = [r.getMessage() for r in caplog.records if "arena" in r.getMessage()]
    assert said == ["follower 1 outside the arena at (4.500, 1.000), t = 0.01 s: stopped (geofence)"]


def test_the_leader_process_outside_stands_still(scenarios_dir):
    from agents.leader import LeaderNode

    node = LeaderNode(_formation(scenarios_dir))

    def frame(seq, y):
        bodies = [wire.Body(id=0, kind=wire.ROBOT, x=2.0, y=y, theta=0.6, valid=True)]
        return wire.MocapFrame(version=V, seq=seq, stamp=seq * 0.01, wall=time.time(), bodies=bodies)

    cmd, state = node.step(frame(100, 4.9))  # (t = 1 s: its reference 0.6 tanh(t) > 0)
    assert cmd.v > 0.0 and state.v > 0.0
    cmd, state = node.step(frame(101, 5.1))
    assert (cmd.v, cmd.w, state.v, state.w) == (0.0, 0.0, 0.0, 0.0)
    assert (state.x, state.y) == (2.0, 5.1)


def test_a_formation_offset_larger_than_the_arena_is_refused_counted_and_logged_once(scenarios_dir, caplog):
    from agents.follower import FollowerNode

    node = FollowerNode(_formation(scenarios_dir), 2)
    with caplog.at_level(logging.WARNING, logger="formation.follower"):
        for x in (1e4, 7.5, -9.0):  # the arena is 7 m wide
            node.apply_control(wire.SetFormation(version=V, xi_x=x, xi_y=0.0), session=None)
        node.apply_control(wire.SetFormation(version=V, xi_x=-6.5, xi_y=7.5), session=None)  # 8 m high: fine
    assert node.xi.tolist() == [-6.5, 7.5] and node.offsets_refused == 3
    assert [r.getMessage() for r in caplog.records] == [
        "follower 2: formation offset (10000, 0) refused: larger than the arena, 7 x 8 m (refused ones are counted, "
        "not logged again)"]


@pytest.mark.parametrize(("extra", "line"), [
    ("\n[arena]\nx = [1.0, 1.0]\ny = [-3.0, 5.0]\n", "<arena>: $.arena.x: needs min < max, got [1, 1]"),
    ("\n[arena]\nx = [-2.0, 4.0]\ny = [-3.0, 5.0]\n",
     "<arena>: $.followers[1].pose (follower 2): (-2.5, -0.5) is outside the arena x = [-2, 4], y = [-3, 5]: the robot would stand "
     "still all run"),
    ("\n[arena]\nx = [-3.0, 4.0]\ny = [-3.0, 5.0]\n[randomize]\nx = [-4.0, 0.0]\ny = [-2.0, 2.0]\n",
     "<arena>: $.randomize: its box x = [-4, 0], y = [-2, 2] reaches outside the arena"),
])
def test_an_arena_that_cannot_be_is_refused_in_one_line(scenarios_dir, extra, line):
    with pytest.raises(ScenarioError) as exc:
        _formation(scenarios_dir, extra)
    assert str(exc.value) == line


def test_a_leader_path_leaving_the_arena_gets_a_start_warning(scenarios_dir):
    warnings = _formation(scenarios_dir).start_warnings(duration=20.0)
    assert [w for w in warnings if "arena" in w] == [
        "<arena>: the leader's path leaves the arena at t = 10.53 s (at (3.97, 5)): it stops there, and so does every "
        "follower that reaches the fence"]
    assert not [w for w in _formation(scenarios_dir, "\n[arena]\nx = [-9, 9]\ny = [-9, 29]\n").start_warnings(
        duration=20.0) if "arena" in w]


def test_the_dashboard_draws_the_arena_outline():
    from dashboard.render import Z_RING, arena_lines

    lines = arena_lines((-3.0, 4.0, -1.0, 5.0))
    assert lines.shape == (4, 2, 3) and (lines[..., 2] == np.float32(Z_RING)).all()
    assert lines[..., :2].tolist() == [[[-3, -1], [4, -1]], [[4, -1], [4, 5]], [[4, 5], [-3, 5]], [[-3, 5], [-3, -1]]]
