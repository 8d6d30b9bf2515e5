"""The dashboard's scene model (and its decoder and replay), without a browser or a router."""

from __future__ import annotations

import itertools
import math
import re
import subprocess
import sys
import time
import typing

import msgspec
import numpy as np
import pytest

from agents import wire
from dashboard.decode import Decoder
from dashboard import framing
from dashboard.model import (
    BACKGROUND_COLOUR,
    GHOST_LENGTH_M,
    GHOST_WIDTH_M,
    PRESETS,
    SceneModel,
    chevron_segments,
    edge_label,
    fade_toward,
    formation_preset,
    ghost_scale,
    parse_edge_label,
    robot_colour,
    trail_weights,
)
from dashboard.replay import Replay, events_from_topics, message_from_json
from deploy.record import to_json_obj
from deploy.scenario import load_scenario
from mocap_sim import metrics

V = wire.PROTOCOL_VERSION


def frame(seq, stamp, robots, obstacles=None, *, wall=0.0, paused=False, invalid=()):
    bodies = [wire.Body(id=i, kind=wire.ROBOT, x=float(p[0]), y=float(p[1]), theta=float(p[2]), valid=i not in invalid)
              for i, p in robots.items()]
    bodies += [wire.Body(id=i, kind=wire.OBSTACLE, x=float(p[0]), y=float(p[1]), theta=0.0, valid=True)
               for i, p in (obstacles or {}).items()]
    return wire.MocapFrame(version=V, seq=seq, stamp=stamp, wall=wall, bodies=bodies, paused=paused)


def telemetry(sender, seq=0, *, links=(), xi=(0.0, 0.0), gain=(1.0, 1.0), latency=1.5, watchdog="ok"):
    return wire.Telemetry(
        version=V, sender=sender, seq=seq, stamp=seq * 0.01, wall=0.0, ex=0.0, ey=0.0, x_e=0.0, y_e=0.0, th_e=0.0,
        grad_x=0.0, grad_y=0.0, gain_min=gain[0], gain_max=gain[1], xi_x=xi[0], xi_y=xi[1],
        links=[wire.LinkHealth(peer=p, state=s, age=0.01) for p, s in links], watchdog=watchdog,
        compute_ms=0.2, latency_ms=latency, rejected=0)


def estimate(sender, stamp, x, y, theta, v=0.0, w=0.0, dx=0.0, dy=0.0, dtheta=0.0, seq=0):
    return wire.Estimate(version=V, sender=sender, seq=seq, stamp=stamp, wall=0.0, x=x, y=y, theta=theta, v=v, w=w,
                         dx=dx, dy=dy, dtheta=dtheta)


def leader_state(stamp, x, y, theta, v=0.0, w=0.0, seq=0):
    return wire.LeaderState(version=V, sender=0, seq=seq, stamp=stamp, wall=0.0, x=x, y=y, theta=theta, v=v, w=w,
                            dx=0.0, dy=0.0, dtheta=0.0)


@pytest.fixture(scope="module")
def formation_sc(scenarios_dir):
    return load_scenario(scenarios_dir / "paper-formation.toml")


@pytest.fixture(scope="module")
def avoidance_sc(scenarios_dir):
    return load_scenario(scenarios_dir / "paper-avoidance.toml")


def initial_frame(sc, seq=0, stamp=0.0, wall=0.0):
    robots = {i: tuple(p) for i, p in enumerate(sc.initial_poses)}
    obstacles = {oid: tuple(p) for oid, p in zip(sc.obstacle_ids, sc.obstacle_positions)}
    return frame(seq, stamp, robots, obstacles, wall=wall)


# -- panel values -----------------------------------------------------------------------------
def test_E_and_min_distance_match_the_metrics_of_formation_sim(avoidance_sc, rng):
    sc = avoidance_sc
    model = SceneModel.from_scenario(sc)
    for k in range(5):
        poses = sc.initial_poses + rng.normal(0, 0.3, sc.initial_poses.shape)
        robots = {i: tuple(p) for i, p in enumerate(poses)}
        obstacles = {oid: tuple(p) for oid, p in zip(sc.obstacle_ids, sc.obstacle_positions)}
        model.on_frame(frame(k, 0.01 * k, robots, obstacles), 0.0)
        p = model.scene(0.0).panel
        assert p.E == float(metrics.formation_error(poses, sc.xi))  # the same sum, in the same order
        assert p.min_distance == pytest.approx(float(metrics.min_distance(poses[:, :2], sc.obstacle_positions)),
                                               rel=1e-12)
        assert p.r == sc.spec.apf.r and p.sim_time == pytest.approx(0.01 * k)


def test_E_uses_the_offsets_the_followers_report(formation_sc):
    """After a formation preset the criterion is taken against the new offsets Xi_i."""
    sc = formation_sc
    model = SceneModel.from_scenario(sc)
    leader = np.array([1.0, 2.0, 0.3])
    new_xi = {1: (-1.0, 0.0), 2: (-2.0, 0.0), 3: (-3.0, 0.0)}
    robots = {0: tuple(leader)} | {i: (leader[0] + x, leader[1] + y, leader[2]) for i, (x, y) in new_xi.items()}
    model.on_frame(frame(0, 0.0, robots), 0.0)
    assert model.scene(0.0).panel.E > 1.0  # far from the scenario's slots
    for i, xi in new_xi.items():
        model.on_telemetry(telemetry(i, xi=xi), 0.0)
    model.on_frame(frame(1, 0.01, robots), 0.0)
    assert model.scene(0.0).panel.E == pytest.approx(0.0, abs=1e-12)
    assert model.scenario_xi[1] == (-0.75, 0.0)  # the "scenario" preset still knows the original


def test_E_is_unknown_until_every_follower_has_a_pose_and_an_offset():
    model = SceneModel()
    model.on_frame(frame(0, 0.0, {0: (0, 0, 0), 1: (-1, 0, 0), 2: (-2, 0, 0)}), 0.0)
    assert math.isnan(model.scene(0.0).panel.E)
    model.on_telemetry(telemetry(1, xi=(-1.0, 0.0)), 0.0)
    model.on_frame(frame(1, 0.01, {0: (0, 0, 0), 1: (-1, 0, 0), 2: (-2, 0, 0)}), 0.0)
    assert math.isnan(model.scene(0.0).panel.E)
    model.on_telemetry(telemetry(2, xi=(-2.0, 0.5)), 0.0)
    model.on_frame(frame(2, 0.02, {0: (0, 0, 0), 1: (-1, 0, 0), 2: (-2, 0, 0)}), 0.0)
    assert model.scene(0.0).panel.E == pytest.approx(0.25)


def test_heading_error_in_E_is_wrapped():
    model = SceneModel(xi={1: (-1.0, 0.0)})
    model.on_frame(frame(0, 0.0, {0: (0, 0, math.pi - 0.1), 1: (-1, 0, -math.pi + 0.1)}), 0.0)
    assert model.scene(0.0).panel.E == pytest.approx(0.04)


def test_min_distance_ignores_obstacle_pairs_and_counts_robot_obstacle_pairs():
    model = SceneModel()
    model.on_frame(frame(0, 0.0, {0: (0, 0, 0), 1: (5, 0, 0)}, {100: (10, 0), 101: (10.1, 0), 102: (0.4, 0)}), 0.0)
    assert model.scene(0.0).panel.min_distance == pytest.approx(0.4)


def test_robots_online_counts_numeric_liveliness_tokens_only():
    model = SceneModel(n_followers=3)
    for name in ("0", "1", "2", "3", "mocap", "recorder"):
        model.on_alive(name, True)
    assert model.scene(0.0).panel.robots_online == 4
    assert model.scene(0.0).panel.robots_expected == 4
    model.on_alive("2", False)
    model.on_alive("2", False)  # twice: no harm
    assert model.scene(0.0).panel.robots_online == 3
    model.set_alive({"0", "1", "mocap"})
    assert model.scene(0.0).panel.robots_online == 2


def test_a_robot_without_its_token_is_shown_offline():
    model = SceneModel()
    model.set_alive({"0"})
    model.on_frame(frame(0, 0.0, {0: (0, 0, 0), 1: (-1, 0, 0)}), 0.0)
    bodies = {b.id: b for b in model.scene(0.0).bodies}
    assert bodies[0].online and not bodies[1].online
    assert bodies[0].is_leader and not bodies[1].is_leader
    assert bodies[0].colour == robot_colour(0) != robot_colour(1) == bodies[1].colour


def test_frame_rate_comes_from_sequence_numbers_even_when_frames_are_skipped():
    model = SceneModel()
    for k in range(0, 201, 5):  # a 100 Hz world, the dashboard takes every 5th frame
        model.on_frame(frame(k, k * 0.01, {0: (0, 0, 0)}), 1000.0 + k * 0.01)
    assert model.scene(1002.0).panel.frame_rate == pytest.approx(100.0)
    assert model.scene(1003.5).panel.frame_rate == 0.0  # nothing for more than 1 s


def test_the_world_field_says_when_frames_stopped_coming():
    """After the fleet ended (or its world or router went down) the panel said "running" for
    ever; it now says for how long no frame came, once that is longer than the world's usual gap."""
    from dashboard.render import world_label

    model = SceneModel()
    assert world_label(model.scene(0.0).panel) == "no frames yet"
    for k in range(101):  # 100 Hz for 1 s
        model.on_frame(frame(k, k * 0.01, {0: (0, 0, 0)}), 1000.0 + k * 0.01)
    assert world_label(model.scene(1001.5).panel) == "running"  # 0.5 s: a hiccup, no news
    assert world_label(model.scene(1003.2).panel) == "no frames for 2 s"
    assert world_label(model.scene(1012.0).panel) == "no frames for 11 s"
    assert world_label(model.scene(1012.0).panel, replay="ended") == "end of the recording"
    assert world_label(model.scene(1001.0).panel, replay="paused") == "replay paused"
    assert world_label(model.scene(1001.0).panel, replay="playing") == "running"
    model.on_frame(frame(101, 1.01, {0: (0, 0, 0)}, paused=True), 1012.0)
    assert world_label(model.scene(1012.1).panel) == "paused"  # back (a paused world's frames keep coming)
    slow = SceneModel()  # a world at 0.2 Hz: a frame every 5 s is its usual gap
    for k in range(3):
        slow.on_frame(frame(k, k * 5.0, {0: (0, 0, 0)}), 1000.0 + k * 5.0)
    assert world_label(slow.scene(1014.0).panel) == "running"
    assert world_label(slow.scene(1026.0).panel) == "no frames for 16 s"
    slow.on_frame(frame(3, 15.0, {0: (0, 0, 0)}), 1040.0)  # one frame after a 30 s gap: the usual gap stays 5 s
    assert world_label(slow.scene(1056.0).panel) == "no frames for 16 s"


def test_invalid_bodies_keep_their_last_valid_pose():
    model = SceneModel()
    model.on_frame(frame(0, 0.0, {0: (1, 2, 0.5)}), 0.0)
    model.on_frame(frame(1, 0.01, {0: (9, 9, 0)}, invalid={0}), 0.0)
    (b,) = model.scene(0.0).bodies
    assert (b.x, b.y, b.theta, b.valid) == (1, 2, 0.5, False)


# -- rings ------------------------------------------------------------------------------------
def test_rings_are_intruded_while_another_body_is_inside_R():
    model = SceneModel(r=0.165, R=0.6)
    model.on_frame(frame(0, 0.0, {0: (0, 0, 0), 1: (0.5, 0, 0), 2: (5, 0, 0)},
                         {100: (5.55, 0), 101: (20, 0), 102: (20.3, 0)}), 0.0)
    intruded = {(b.kind, b.id): b.intruded for b in model.scene(0.0).bodies}
    assert intruded[(wire.ROBOT, 0)] and intruded[(wire.ROBOT, 1)]  # 0.5 m apart
    assert intruded[(wire.ROBOT, 2)] and intruded[(wire.OBSTACLE, 100)]  # robot 2 near obstacle 100
    assert not intruded[(wire.OBSTACLE, 101)] and not intruded[(wire.OBSTACLE, 102)]  # obstacles only
    model.on_frame(frame(1, 0.01, {0: (0, 0, 0), 1: (0.61, 0, 0), 2: (5, 0, 0)},
                         {100: (5.55, 0), 101: (20, 0), 102: (20.3, 0)}), 0.0)
    intruded = {(b.kind, b.id): b.intruded for b in model.scene(0.0).bodies}
    assert not intruded[(wire.ROBOT, 0)] and not intruded[(wire.ROBOT, 1)]


def test_radii_are_checked():
    with pytest.raises(ValueError, match="r < R"):
        SceneModel(r=0.6, R=0.5)


# -- trails and history -------------------------------------------------------------------------
def test_trails_are_bounded_and_hold_the_newest_points():
    model = SceneModel(trail_points=50, trail_step_m=0.02)
    for k in range(500):
        model.on_frame(frame(k, k * 0.01, {0: (k * 0.05, 0, 0)}), 0.0)
    trail = model.scene(0.0).trails[0]
    assert trail.shape == (50, 2)
    np.testing.assert_allclose(trail[:, 0], np.arange(450, 500) * 0.05)


def test_trails_skip_points_closer_than_the_step():
    model = SceneModel(trail_step_m=0.1)
    for k in range(100):
        model.on_frame(frame(k, k * 0.01, {0: (k * 0.01, 0, 0)}), 0.0)  # 1 cm per frame
    trail = model.scene(0.0).trails[0]
    assert 9 <= trail.shape[0] <= 11
    assert np.all(np.diff(trail[:, 0]) >= 0.1 - 1e-12)


def test_history_is_bounded_skips_pauses_and_clears_on_a_world_reset():
    model = SceneModel(history_points=100, xi={1: (-1.0, 0.0)})
    for k in range(300):
        model.on_frame(frame(k, k * 0.01, {0: (0, 0, 0), 1: (-1 - 0.001 * k, 0, 0)}), 0.0)
    t, E, d = model.scene(0.0).history
    assert t.shape == E.shape == d.shape == (100,)
    assert t[-1] == pytest.approx(2.99)
    assert E[-1] == pytest.approx(0.299 ** 2)
    # paused frames (stamp frozen) and repeated stamps add nothing
    for k in range(300, 320):
        model.on_frame(frame(k, 2.99, {0: (0, 0, 0), 1: (-1, 0, 0)}, paused=True), 0.0)
    assert model.scene(0.0).history[0].shape == (100,)
    assert model.scene(0.0).panel.paused
    # the world was reset: time goes back to 0
    model.on_frame(frame(320, 0.0, {0: (0, 0, 0), 1: (-1, 0, 0)}), 0.0)
    sc = model.scene(0.0)
    assert sc.history[0].tolist() == [0.0]
    assert all(tr.shape[0] == 1 for tr in sc.trails.values())


def test_a_reset_forgets_the_old_runs_estimates_telemetry_and_commands():
    """After a reset while paused the table showed the old run's observer errors and the chevrons
    stood at the leader, until the robots answered again (a browser review)."""
    model = SceneModel(n_followers=1, xi={1: (-1.0, 0.0)})
    model.set_alive({"0", "1"})
    model.on_frame(frame(100, 1.0, {0: (0, 0, 0), 1: (-1, 0, 0)}), 0.0)
    model.on_leader(leader_state(1.0, 0.0, 0.0, 0.0), 0.0)
    model.on_estimate(estimate(1, 1.0, 0.0, 0.0, 0.0), 0.0)
    model.on_telemetry(telemetry(1, 100), 0.0)
    model.on_command(wire.Command(version=V, sender=1, seq=100, stamp=1.0, wall=0.0, v=0.3, w=0.0, frame_wall=0.0), 0.0)
    (row,) = model.scene(0.0).rows
    assert row.observer_error == 0.0 and row.watchdog == "ok" and model.scene(0.0).ghosts
    model.on_frame(frame(101, 0.0, {0: (0, 0, 0), 1: (-1, 0, 0)}, paused=True), 0.0)  # reset, paused
    sc = model.scene(0.0)
    (row,) = sc.rows
    assert math.isnan(row.observer_error) and row.watchdog == "-" and math.isnan(row.v) and not sc.ghosts
    assert model.xi[1] == (0.0, 0.0)  # the offset the follower last reported stays (a preset survives a reset)


def test_a_robot_whose_token_went_shows_nothing_of_its_dead_process():
    model = SceneModel(n_followers=2)
    model.set_alive({"0", "1", "2"})
    model.on_frame(frame(0, 0.0, {0: (0, 0, 0), 1: (-1, 0, 0), 2: (-1, 1, 0)}), 0.0)
    for i in (1, 2):
        model.on_telemetry(telemetry(i, 0, latency=2.2), 0.0)
        model.on_estimate(estimate(i, 0.0, 0.1, 0.0, 0.0), 0.0)
    model.on_alive("2", False)  # killed
    sc = model.scene(0.0)
    rows = {r.id: r for r in sc.rows}
    assert rows[1].watchdog == "ok" and rows[1].latency_ms == 2.2
    assert rows[2].watchdog == "-" and math.isnan(rows[2].latency_ms) and not rows[2].online
    assert set(sc.ghosts) == {1} and {b.id for b in sc.bodies} >= {0, 1, 2}  # its body stays
    model.set_alive({"0", "2"})  # a snapshot without follower 1
    assert not model.scene(0.0).ghosts


def test_what_a_dead_process_sent_before_its_token_went_is_not_taken_later():
    """A killed robot's last telemetry, estimate and command can reach the model after its token
    went (still on the way, or held for the next table update): they are not its state. The row
    read watchdog "ok", its gain and latency for as long as the robot was down. Once its token is
    back, it speaks again; a model that knows no liveliness takes every message."""
    model = SceneModel(n_followers=2)
    model.set_alive({"0", "1", "2"})
    model.on_frame(frame(0, 0.0, {0: (0, 0, 0), 1: (-1, 0, 0), 2: (-1, 1, 0)}), 0.0)
    model.set_alive({"0", "1"})  # follower 2 killed, then its last words arrive
    model.on_telemetry(telemetry(2, 5, latency=2.4), 0.1)
    model.on_estimate(estimate(2, 0.05, 0.1, 0.0, 0.0), 0.1)
    model.on_command(wire.Command(version=V, sender=2, seq=5, stamp=0.05, wall=0.0, v=0.3, w=0.1, frame_wall=0.0), 0.1)
    row = {r.id: r for r in model.scene(0.1).rows}[2]
    assert (row.watchdog, row.online) == ("-", False) and math.isnan(row.latency_ms) and math.isnan(row.v)
    assert 2 not in model.scene(0.1).ghosts
    model.on_alive("2", True)  # restarted
    model.on_telemetry(telemetry(2, 9, latency=1.1), 0.2)
    assert {r.id: r for r in model.scene(0.2).rows}[2].latency_ms == 1.1
    model.on_alive("0", False)  # the leader's state goes with its token, and is not taken while it is gone
    model.on_leader(leader_state(0.2, 0.0, 0.0, 0.0), 0.2)
    assert model.leader is None
    blind = SceneModel(n_followers=2)  # e.g. a recording without liveliness
    blind.on_telemetry(telemetry(2, 0), 0.0)
    assert 2 in blind.telemetry


def test_a_follower_without_frames_shows_its_watchdog_not_zero_gains_and_latency():
    """A follower's "no-frames" telemetry carries 0 in its gain, latency and compute fields (it
    made no command): the table read an APF gain of 0.00-0.00 and a latency of 0.0 ms."""
    model = SceneModel(n_followers=1)
    model.on_telemetry(telemetry(1, 3, gain=(0.0, 0.0), latency=0.0, watchdog="no-frames"), 0.0)
    row = model.scene(0.0).rows[0]
    assert row.watchdog == "no-frames"
    assert all(math.isnan(x) for x in (row.gain_min, row.gain_max, row.latency_ms, row.compute_ms))
    model.on_telemetry(telemetry(1, 4, gain=(0.9, 1.2), latency=2.0), 0.0)
    assert (model.scene(0.0).rows[0].gain_min, model.scene(0.0).rows[0].latency_ms) == (0.9, 2.0)


def test_while_the_router_is_lost_who_is_online_is_unknown_not_offline():
    """Without a router the dashboard sees no tokens: every robot read "offline" and the world
    "running" while the whole fleet ran on. The panel says the presence is unknown, with the last
    count seen, the table's up column "?", and no body is labelled offline."""
    from dashboard.render import followers_markdown, online_label, world_label

    model = SceneModel(n_followers=2)
    model.set_alive({"0", "1", "2"})
    model.on_frame(frame(0, 0.0, {0: (0, 0, 0), 1: (-1, 0, 0), 2: (-1, 1, 0)}, wall=1000.0), 1000.0)
    model.on_telemetry(telemetry(1), 1000.0)
    model.presence_lost = True  # (the live dashboard sets it, and stops taking presence snapshots)
    sc = model.scene(1000.1)
    assert online_label(sc.panel) == "unknown: router lost (last seen 3 of 3)"
    assert world_label(sc.panel) == "router lost: no news of the world"
    assert [line.split(" | ")[1] for line in followers_markdown(sc).splitlines()[2:] if line.startswith("|")] == ["?", "?"]
    assert all(b.online for b in sc.bodies)
    model.presence_lost = False
    model.set_alive({"0", "1"})
    sc = model.scene(1000.1)
    assert online_label(sc.panel) == "2 of 3" and world_label(sc.panel) == "running"
    assert [line.split(" | ")[1] for line in followers_markdown(sc).splitlines()[2:] if line.startswith("|")] == ["yes", "no"]


# -- streams: only the latest sample --------------------------------------------------------------
def test_the_follower_table_shows_the_latest_telemetry_and_command():
    model = SceneModel(n_followers=2)
    model.set_alive({"1"})
    model.on_telemetry(telemetry(1, 1, gain=(0.5, 2.0), latency=3.0), 0.0)
    model.on_telemetry(telemetry(1, 2, gain=(0.7, 1.5), latency=1.0, watchdog="no-pose"), 0.0)
    model.on_command(wire.Command(version=V, sender=1, seq=2, stamp=0.02, wall=0.0, v=0.3, w=-0.1, frame_wall=0.0), 0.0)
    rows = {r.id: r for r in model.scene(0.0).rows}
    assert set(rows) == {1, 2}
    r1 = rows[1]
    assert (r1.gain_min, r1.gain_max, r1.latency_ms, r1.watchdog, r1.v, r1.w, r1.online) == \
        (0.7, 1.5, 1.0, "no-pose", 0.3, -0.1, True)
    assert rows[2].watchdog == "-" and math.isnan(rows[2].gain_min) and not rows[2].online


def test_observer_error_is_the_largest_component_at_the_leader_state_stamp():
    model = SceneModel()
    model.on_leader(leader_state(1.0, 2.0, 1.0, 0.5, v=0.4, w=0.1), 0.0)
    # estimate valid at 0.99 at x = 2.02, moving at dx = 2 m/s: at 1.0 it is at 2.04, 0.04 off
    model.on_estimate(estimate(1, 0.99, 2.02, 1.0, 0.5, v=0.4, w=0.1, dx=2.0), 0.0)
    (row,) = model.scene(0.0).rows
    assert row.observer_error == pytest.approx(0.04)
    model.on_estimate(estimate(1, 1.0, 2.0, 1.0, 0.5 + 2 * math.pi - 0.2, v=0.4, w=0.1), 0.0)
    assert model.scene(0.0).rows[0].observer_error == pytest.approx(0.2)  # heading wrapped
    model.on_estimate(estimate(1, 5.0, 2.0, 1.0, 0.5, v=0.4, w=0.1), 0.0)
    assert math.isnan(model.scene(0.0).rows[0].observer_error)  # not about the same moment


def test_targets_are_leader_plus_offsets_and_ghosts_are_estimates(formation_sc):
    sc = formation_sc
    model = SceneModel.from_scenario(sc)
    model.on_frame(initial_frame(sc), 0.0)
    model.on_estimate(estimate(2, 0.01, 1.5, -0.5, 0.25), 0.0)
    scene = model.scene(0.0)
    leader = sc.initial_poses[0]
    for i in (1, 2, 3):
        assert scene.targets[i] == pytest.approx((leader[0] + sc.xi[i - 1][0], leader[1] + sc.xi[i - 1][1]))
    assert scene.ghosts == {2: (1.5, -0.5, 0.25)}


# -- trail fade ------------------------------------------------------------------------------------
def test_trail_weights_are_one_at_the_head_and_fade_out_with_age():
    stamps = np.array([0.0, 5.0, 10.0, 12.5, 15.0, 20.0])
    w = trail_weights(stamps, now=20.0, fade_s=10.0, capacity=100)
    np.testing.assert_allclose(w, [0.0, 0.0, 0.0, math.sqrt(0.25), math.sqrt(0.5), 1.0])
    assert np.all(np.diff(w) >= 0)


def test_a_full_trail_buffer_fades_out_at_its_oldest_point_whatever_the_age():
    stamps = np.zeros(50)  # all new
    w = trail_weights(stamps, now=0.0, fade_s=10.0, capacity=50)
    assert w[-1] == 1.0 and w[0] == pytest.approx(math.sqrt(1 / 50))
    assert np.all(np.diff(w) > 0)
    short = trail_weights(stamps[:10], now=0.0, fade_s=10.0, capacity=50)  # room left: the place barely fades
    assert short[0] == pytest.approx(math.sqrt(41 / 50)) and short[-1] == 1.0


def test_fade_toward_blends_a_colour_into_the_background():
    out = fade_toward((31, 119, 180), [1.0, 0.5, 0.0])
    assert out.dtype == np.uint8 and out.shape == (3, 3)
    assert tuple(out[0]) == (31, 119, 180)
    assert tuple(out[2]) == BACKGROUND_COLOUR
    assert tuple(out[1]) == (143, 187, 218)  # halfway to white, rounded
    np.testing.assert_array_equal(fade_toward([(0, 0, 0), (255, 0, 0)], [0.0, 1.0], (10, 20, 30)),
                                  [(10, 20, 30), (255, 0, 0)])


def _circle_frames(model, seconds, dt=0.05, v=0.1, w=0.3, paused_after=None):
    x, y, th = 3.0, 0.0, 0.6
    for k in range(int(round(seconds / dt)) + 1):
        t = k * dt if paused_after is None else min(k * dt, paused_after)
        model.on_frame(frame(k, t, {0: (x, y, th)}), 0.0)
        x, y, th = x + v * math.cos(th) * dt, y + v * math.sin(th) * dt, th + w * dt
    return x, y


def test_a_circling_leaders_trail_is_an_open_fading_arc_not_a_closed_ring():
    """paper-avoidance: the leader circles on radius v/w = 1/3 m (a lap in 21 s); after 60 s its
    trail must not be a closed circle (the look of an APF ring)."""
    model = SceneModel(trail_fade_s=15.0)
    _circle_frames(model, 60.0)
    scene = model.scene(0.0)
    trail, w = scene.trails[0], scene.trail_fade[0]
    assert trail.shape == (w.shape[0], 2)
    assert w[-1] > 0.99 and w[0] == 0.0  # strong at the head (its last point), faded out at its end
    assert np.all(np.diff(w) >= 0)
    # the arc covers 15 s of the 21 s lap (one faded point more): a gap of over 70 degrees is left
    centre = trail.mean(axis=0)
    ang = np.unwrap(np.arctan2(*(trail - centre).T[::-1]))
    assert abs(ang[-1] - ang[0]) < 2 * math.pi * 0.8
    # the whole 60 s are in the buffer, but only the visible part is handed out
    assert len(trail) < 0.3 * len(model._trails[0].array())


def test_trails_do_not_fade_while_the_world_is_paused():
    model = SceneModel(trail_fade_s=15.0)
    _circle_frames(model, 10.0)
    before = model.scene(0.0).trail_fade[0].copy()
    last = model.frame
    for k in range(1, 400):  # 20 s of paused frames: same stamp, same poses
        model.on_frame(msgspec.structs.replace(last, seq=last.seq + k, paused=True), 0.0)
    np.testing.assert_array_equal(model.scene(0.0).trail_fade[0], before)


def test_trails_none_means_no_fade_either():
    model = SceneModel()
    _circle_frames(model, 1.0)
    sc = model.scene(0.0, trails=False)
    assert sc.trails is None and sc.trail_fade is None
    with pytest.raises(ValueError, match="trail_fade_s"):
        SceneModel(trail_fade_s=0.0)


# -- ghosts ------------------------------------------------------------------------------------------
def test_chevron_segments_outline_an_arrowhead_along_the_heading():
    segs = chevron_segments([(1.0, 2.0, math.pi / 2)], [2.0])
    assert segs.shape == (4, 2, 2)
    np.testing.assert_allclose(segs[1:, 0], segs[:-1, 1])  # a closed polyline
    np.testing.assert_allclose(segs[-1, 1], segs[0, 0])
    L, W = GHOST_LENGTH_M * 2.0, GHOST_WIDTH_M * 2.0
    np.testing.assert_allclose(segs[0, 0], (1.0, 2.0 + L / 2), atol=1e-12)  # the tip, ahead (+y)
    np.testing.assert_allclose(segs[0, 1], (1.0 - W / 2, 2.0 - L / 2), atol=1e-12)  # left back corner
    np.testing.assert_allclose(segs[1, 1], (1.0, 2.0 - L / 4), atol=1e-12)  # the notch
    np.testing.assert_allclose(segs[2, 1], (1.0 + W / 2, 2.0 - L / 2), atol=1e-12)  # right back corner
    assert chevron_segments(np.zeros((0, 3)), []).shape == (0, 2, 2)
    with pytest.raises(ValueError, match="one scale per pose"):
        chevron_segments([(0.0, 0.0, 0.0)] * 2, [1.0])


def test_coinciding_ghosts_nest_instead_of_hiding_each_other():
    """Four followers whose estimates agree exactly: four chevrons of four sizes, so each one's
    outline is drawn apart from the others (the tips are over 4 cm apart)."""
    ids = [1, 2, 3, 4]
    scales = [ghost_scale(i) for i in ids]
    assert len(set(scales)) == 4 and ghost_scale(5) == ghost_scale(1)
    segs = chevron_segments([(0.5, -0.5, 0.3)] * 4, scales)
    tips = segs[0::4, 0]
    gaps = np.linalg.norm(tips[:, None] - tips[None], axis=-1)[np.triu_indices(4, 1)]
    assert gaps.min() > 0.04


# -- camera framing ------------------------------------------------------------------------------------
def test_leader_path_is_exact_on_a_circle_and_a_line():
    path = framing.leader_path((3.0, 0.0, 0.6), lambda t: np.full_like(t, 0.1), lambda t: np.full_like(t, 0.3),
                               2 * math.pi / 0.3, dt=0.05)
    centre = np.array([3.0 - math.sin(0.6) / 3, math.cos(0.6) / 3])
    np.testing.assert_allclose(np.hypot(*(path - centre).T), 1 / 3, atol=1e-9)
    np.testing.assert_allclose(path[-1], path[0], atol=2e-3)  # a lap later (the grid ends within a step)
    line = framing.leader_path((0.0, 0.0, 0.0), lambda t: np.full_like(t, 0.5), lambda t: np.zeros_like(t), 4.0)
    np.testing.assert_allclose(line[-1], (2.0, 0.0), atol=1e-12)


def _project(points, look_at, offset, fov_y, aspect):
    """Normalised screen coordinates (x, y in [-1, 1] on screen) and depths of points seen from
    look_at + offset looking at look_at, z up (a plain look-at camera, written out again)."""
    cam = np.asarray(look_at) + offset
    f = -offset / np.linalg.norm(offset)
    r = np.cross(f, (0, 0, 1.0))
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    q = np.asarray(points) - cam
    depth = q @ f
    t = math.tan(fov_y / 2)
    return (q @ r) / (depth * t * aspect), (q @ u) / (depth * t), depth


@pytest.mark.parametrize("name", ["paper-avoidance", "paper-formation", "paper-experiment"])
@pytest.mark.parametrize("aspect", [892 / 800, 1280 / 800, 0.8])
def test_the_initial_camera_frames_every_start_the_obstacles_and_the_leaders_path(scenarios_dir, name, aspect):
    sc = load_scenario(scenarios_dir / f"{name}.toml")
    points, look = framing.scenario_framing(sc)
    # what must be in view: every start, every obstacle, the leader's path (near the start area)
    starts = np.vstack([sc.initial_poses[:, :2], sc.obstacle_positions.reshape(-1, 2)])
    v, w = sc.reference()
    path = framing.leader_path(sc.initial_poses[0], v, w, sc.spec.duration_s)
    path = path[np.hypot(*(path - look[:2]).T) <= framing.REACH_M]
    must = np.vstack([np.column_stack([starts, np.zeros(len(starts))]), np.column_stack([path, np.zeros(len(path))])])
    offset = framing.camera_offset(points, look, aspect=aspect)
    for pts in (points, must):
        x, y, depth = _project(pts, look, offset, framing.FOV_Y, aspect)
        assert depth.min() > 0 and np.abs(x).max() <= framing.MARGIN + 1e-9 and np.abs(y).max() <= framing.MARGIN + 1e-9
    # and it is the closest such camera: 5 % nearer, something falls off the framed area
    x, y, _ = _project(points, look, 0.95 * offset, framing.FOV_Y, aspect)
    assert max(np.abs(x).max(), np.abs(y).max()) > framing.MARGIN
    np.testing.assert_allclose(look[:2], framing.robots_centre(sc.initial_poses[:, :2]))


def test_a_leader_that_drives_far_away_is_framed_only_near_the_start(scenarios_dir):
    sc = load_scenario(scenarios_dir / "paper-formation.toml")  # 20 m north in 40 s
    points, look = framing.scenario_framing(sc)
    v, w = sc.reference()
    full = framing.leader_path(sc.initial_poses[0], v, w, sc.spec.duration_s)
    assert np.hypot(*(full - look[:2]).T).max() > 15.0
    reach = np.hypot(*(points[:, :2] - look[:2]).T).max()
    assert reach <= framing.REACH_M + sc.spec.apf.R + 1e-9


def test_camera_distance_is_kept_within_its_limits():
    look = np.zeros(3)
    near = framing.camera_offset(np.zeros((1, 3)), look)
    far = framing.camera_offset(framing.circle_points([(0.0, 0.0)], 500.0), look)
    assert np.linalg.norm(near) == pytest.approx(framing.DISTANCE_M[0])
    assert np.linalg.norm(far) == pytest.approx(framing.DISTANCE_M[1])
    np.testing.assert_allclose(near / np.linalg.norm(near), framing.CAMERA_DIRECTION)
    with pytest.raises(ValueError, match="vertical"):
        framing.fit_distance(np.zeros((1, 3)), look, direction=(0.0, 0.0, 1.0))


def test_robots_centre_is_the_middle_of_their_extent():
    np.testing.assert_allclose(framing.robots_centre([(0, 0), (1, 0), (1, 1), (10, 4)]), (5.0, 2.0))
    with pytest.raises(ValueError):
        framing.robots_centre(np.zeros((0, 2)))


class _FakeCamera:
    """What Dashboard._follow uses of a viser camera; setting position moves look_at along, like viser."""

    def __init__(self, position, look_at):
        self.position, self.look_at = np.array(position, float), np.array(look_at, float)
        self.update_timestamp = time.time()
        self.image_width, self.image_height, self.fov = 892, 800, framing.FOV_Y
        self.sets = 0

    def report(self, position, look_at):  # a camera message from the tab
        self.__dict__.update(position=np.array(position, float), look_at=np.array(look_at, float))
        self.update_timestamp = time.time() + 1e-6

    def __setattr__(self, name, value):
        if name == "position" and "sets" in self.__dict__:
            value = np.asarray(value, float)
            self.__dict__["look_at"] = self.look_at + (value - self.position)
            self.__dict__["sets"] += 1
            self.__dict__["update_timestamp"] = time.time()
        object.__setattr__(self, name, np.asarray(value, float) if name in ("position", "look_at") else value)


def test_a_new_tab_gets_the_framing_camera_even_if_it_first_reports_vipers_default(avoidance_sc, monkeypatch):
    """A tab first reports viser's default camera (3, 3, 3) and may do so again after our first
    placement: the followed offset must still become the framing one, then stay the user's."""
    from types import SimpleNamespace

    from dashboard import app

    monkeypatch.setattr(app, "PLACE_HOLD_S", 0.0)
    monkeypatch.setattr(app.CameraFollow, "USER_HOLD_S", 0.0)  # (the hold during a gesture: test_camera_follow.py)
    dash = app.Dashboard(port=0, scenario=avoidance_sc)
    try:
        dash.model.on_frame(initial_frame(avoidance_sc), 0.0)
        scene = dash.model.scene(0.0)
        c = np.array([*framing.robots_centre(avoidance_sc.initial_poses[:, :2]), 0.0])
        want = framing.camera_offset(*framing.scenario_framing(avoidance_sc), aspect=892 / 800)
        cam = _FakeCamera((3.0, 3.0, 3.0), (0.0, 0.0, 0.0))
        monkeypatch.setattr(dash.server, "get_clients", lambda: {7: SimpleNamespace(camera=cam)})
        dash._follow(scene)
        np.testing.assert_allclose(cam.look_at, c, atol=1e-9)
        np.testing.assert_allclose(cam.position - cam.look_at, want, atol=1e-9)
        cam.report((3.0, 3.0, 3.0), (0.0, 0.0, 0.0))  # a stale report of the default arrives late
        dash._follow(scene)
        np.testing.assert_allclose(cam.position - cam.look_at, want, atol=1e-9)  # placed again
        cam.report(c + want, c)  # the tab echoes our camera: placed
        dash._follow(scene)
        assert 7 in dash._placed
        user = np.array([1.0, -2.0, 2.0])  # the user zooms and orbits: the follow keeps that
        cam.report(c + (0.5, 0.0, 0.0) + user, c + (0.5, 0.0, 0.0))
        dash._follow(scene)
        np.testing.assert_allclose(cam.look_at, c, atol=1e-9)
        np.testing.assert_allclose(cam.position - cam.look_at, user, atol=1e-9)
    finally:
        dash.close()


def _moved_scene(dash, sc, dx, k):
    """The scene after the whole fleet moved by dx along x (frame k)."""
    robots = {i: (p[0] + dx, p[1], p[2]) for i, p in enumerate(sc.initial_poses)}
    obstacles = {oid: tuple(p) for oid, p in zip(sc.obstacle_ids, sc.obstacle_positions)}
    dash.model.on_frame(frame(k, 0.01 * k, robots, obstacles), 0.01 * k)
    return dash.model.scene(0.01 * k)


def test_placement_ends_when_the_tab_echoes_it_though_the_fleet_moved_on(avoidance_sc, monkeypatch):
    """The tab echoes the camera we sent a tick later, by which time a moving fleet's centre has
    moved on: that echo still completes the placement (no re-sending every tick until a timeout)."""
    from types import SimpleNamespace

    from dashboard import app

    monkeypatch.setattr(app, "PLACE_HOLD_S", 0.0)
    monkeypatch.setattr(app.CameraFollow, "SLACK", 0.0)  # (it follows a 5 cm move here; the slack: test_camera_follow.py)
    dash = app.Dashboard(port=0, scenario=avoidance_sc)
    try:
        scene = _moved_scene(dash, avoidance_sc, 0.0, 0)
        cam = _FakeCamera((3.0, 3.0, 3.0), (0.0, 0.0, 0.0))
        monkeypatch.setattr(dash.server, "get_clients", lambda: {7: SimpleNamespace(camera=cam)})
        dash._follow(scene)
        sent_pos, sent_look = cam.position.copy(), cam.look_at.copy()
        scene = _moved_scene(dash, avoidance_sc, 0.05, 1)  # the fleet moved 5 cm meanwhile
        cam.report(sent_pos, sent_look)  # the tab's echo of what we sent
        dash._follow(scene)
        assert 7 in dash._placed and 7 not in dash._placing
        c = np.array([*framing.robots_centre(avoidance_sc.initial_poses[:, :2] + (0.05, 0.0)), 0.0])
        np.testing.assert_allclose(cam.look_at, c, atol=1e-9)  # and it follows the fleet from there
        np.testing.assert_allclose(cam.position - cam.look_at, sent_pos - sent_look, atol=1e-9)
    finally:
        dash.close()


def test_turning_follow_back_on_keeps_each_tabs_view(avoidance_sc, monkeypatch):
    from types import SimpleNamespace

    from dashboard import app

    dash = app.Dashboard(port=0, scenario=avoidance_sc)
    try:
        scene = _moved_scene(dash, avoidance_sc, 0.0, 0)
        cam = _FakeCamera((3.0, 3.0, 3.0), (0.0, 0.0, 0.0))
        monkeypatch.setattr(dash.server, "get_clients", lambda: {7: SimpleNamespace(camera=cam)})
        dash.follow.value = False
        dash._follow(scene)
        close_up = np.array([0.2, -0.5, 0.6])
        look = np.array([-1.0, 0.5, 0.0])
        cam.report(look + close_up, look)  # the user zooms in while Follow is off
        dash.follow.value = True
        dash._follow(scene)
        # the tab is not placed again (no snap to the wide framing): the follow keeps its offset
        assert 7 in dash._placed
        np.testing.assert_allclose(cam.position - cam.look_at, close_up, atol=1e-9)
    finally:
        dash.close()


def test_the_dashboard_prints_no_banner_of_vipers(formation_sc, capfd):
    """viser prints a box with its URLs whatever ``verbose`` says; `formation dashboard` prints its
    own `dashboard: http://…` line (the launcher reads it), and nothing before it."""
    from dashboard import app

    dash = app.Dashboard(port=0, scenario=formation_sc)
    dash.close()
    out = capfd.readouterr().out
    assert "Websocket" not in out and "HTTP" not in out, out


@pytest.fixture
def panel(formation_sc):
    """A dashboard of paper-formation (no router) whose sent messages are kept: (dash, sent)."""
    from dashboard import app

    dash = app.Dashboard(port=0, scenario=formation_sc)
    sent: list = []
    dash.publish = lambda key, msg: sent.append((key, msg)) or True
    try:
        yield dash, sent
    finally:
        dash.close()


def test_a_restart_quicker_than_the_grace_for_a_gone_token_still_gets_the_preset(monkeypatch, panel):
    """The model counts a token gone as up for 0.5 s (a router going takes every token a moment
    before the dashboard notices): a follower restarted within that never left the model's set,
    and the keeper fed from it never saw it come back. The keeper takes the tokens as they are."""
    from dashboard import app

    monkeypatch.setattr(app.FormationKeeper, "REPORT_DELAY_S", 0.0)
    dash, sent = panel
    controls, model = dash.controls, dash.model
    controls.keeper.apply({1: (-1.0, 0.0), 2: (-2.0, 0.0), 3: (-3.0, 0.0)})
    controls.keeper_name = "column"
    everyone = {"0", "1", "2", "3"}
    model.set_alive(everyone)
    for tokens in (everyone, everyone - {"2"}, everyone):  # a restart between two updates (as Dashboard.tick)
        dash.tokens = set(tokens)
        model.set_alive(dash._presence(dash.tokens, time.monotonic()))
        assert model.alive == everyone  # (the grace: the model never saw 2 go)
        controls.tick(model.scene(time.time()))
    model.on_telemetry(telemetry(2, xi=(-0.75, 0.0)), time.time())  # its new process, on its own slot
    controls.tick(model.scene(time.time()))
    assert sent == [(wire.ctl_robot_key(dash.fleet, 2), wire.SetFormation(version=V, xi_x=-2.0, xi_y=0.0))]
    assert controls.action.value == "formation column sent again to restarted follower 2"


def test_a_reset_names_the_links_dropped_from_the_panel_even_while_paused(formation_sc, panel):
    """While the world is paused the link states shown are the last reported (fresh): a reset
    after a drop said only "world reset", and the link stayed dropped. The panel remembers the
    links it dropped (until it restores them) and names the control that restores them."""
    from dashboard import app

    dash, sent = panel
    controls = dash.controls
    controls.set_links(("0-1", "1-2", "2-3"))
    controls.link.value = "1-2"
    controls._link(False)
    assert [m.up for _k, m in sent] == [False, False]
    # (on the chain the drop cuts 2 and 3 off the leader: said, as `formation fault` says it)
    assert controls.action.value == ("link 1-2 dropped; it leaves followers 2, 3 with no path to the leader: "
                                     "their observers dead-reckon the leader meanwhile (Assumption 1 does not hold)")
    controls._world("reset")
    assert controls.action.value == "world reset (still dropped: 1-2; restore with Restore link)"
    controls._link(True)
    assert controls.action.value == "link 1-2 restored"
    controls._world("reset")
    assert controls.action.value == "world reset"
    # a click names the tab that made it, and when (every tab shares the panel)
    controls._world("pause", by=3)
    assert re.fullmatch(r"world paused \(tab 3, \d\d:\d\d:\d\d\)", controls.action.value), controls.action.value
    controls.link.value = "2-3"
    controls._link(False)
    assert controls.action.value.startswith("link 2-3 dropped; it leaves follower 3 with no path")
    controls._link(True)
    assert controls._cut_off({"0-1"}) == [1, 2, 3] and controls._cut_off({"1-99", "0-7"}) == []
    # a link that loses every sample cuts as a drop does (a review: said for a drop only)
    controls.loss.value = 1.0
    controls._link(True, lossy=True)
    assert controls.action.value.startswith("link 2-3 lossy (100 %); it leaves follower 3 with no path")
    controls.loss.value = 0.5
    controls._link(True, lossy=True)
    assert controls.action.value == "link 2-3 lossy (50 %)"
    controls._link(True)
    controls.loss.value = 1.0  # the leader link lossy at 1 from the panel, then 2-3 dropped: both weighed
    controls.link.value = "0-1"
    controls._link(True, lossy=True)
    controls.link.value = "2-3"
    controls._link(False)
    assert controls.action.value.startswith("link 2-3 dropped; it leaves followers 1, 2, 3 with no path")
    controls._link(True)
    controls.link.value = "0-1"
    controls._link(True)
    controls.link.value = "1-2"
    # dropped from the panel, restored elsewhere (formation fault): the running fleet's
    # telemetry says so, and the panel forgets it once the drop had time to show
    controls._link(False)
    model = dash.model
    model.set_alive({"0", "1", "2", "3"})
    model.on_frame(initial_frame(formation_sc), 0.0)
    model.on_telemetry(telemetry(1, links=[(0, "fresh"), (2, "fresh")]), time.time())
    model.on_telemetry(telemetry(2, links=[(1, "fresh"), (3, "fresh")]), time.time())
    controls.tick(model.scene(time.time()))
    assert "1-2" in controls.dropped  # (just dropped: the telemetry may not say so yet)
    controls.links.set_at[(1, 2)] -= app.LinkKeeper.REPORT_S
    controls.tick(model.scene(time.time()))
    assert controls.dropped == set() and controls.links.links == {}


# -- the graph --------------------------------------------------------------------------------------
def test_edges_come_from_the_scenario_with_health_from_telemetry(formation_sc):
    model = SceneModel.from_scenario(formation_sc)  # chain 1-2-3, leader -> 1
    edges = {e.label: e for e in model.scene(0.0).edges}
    assert set(edges) == {"0-1", "1-2", "2-3"} and {e.state for e in edges.values()} == {"unknown"}
    model.set_alive({"1", "2", "3"})
    model.on_telemetry(telemetry(1, links=[(0, "fresh"), (2, "fresh")]), 10.0)
    model.on_telemetry(telemetry(2, links=[(1, "fresh"), (3, "stale")]), 10.0)
    model.on_telemetry(telemetry(3, links=[(2, "fresh")]), 10.0)
    edges = {e.label: e.state for e in model.scene(10.1).edges}
    assert edges == {"0-1": "fresh", "1-2": "fresh", "2-3": "stale"}  # the worse direction wins
    model.on_telemetry(telemetry(1, 1, links=[(0, "fresh"), (2, "dropped")]), 10.2)
    edges = {e.label: e for e in model.scene(10.3).edges}
    assert edges["1-2"].state == "dropped"
    assert (1, 2, "dropped", 0.01) in edges["1-2"].directions and (2, 1, "fresh", 0.01) in edges["1-2"].directions


def test_link_states_from_silent_or_offline_followers_do_not_count():
    model = SceneModel(telemetry_timeout_s=1.0)
    model.set_alive({"1", "2"})
    model.on_telemetry(telemetry(1, links=[(2, "fresh")]), 0.0)
    model.on_telemetry(telemetry(2, links=[(1, "dropped")]), 0.0)
    assert {e.label: e.state for e in model.scene(0.5).edges} == {"1-2": "dropped"}
    model.set_alive({"1"})  # follower 2 went away: its report no longer counts
    assert {e.label: e.state for e in model.scene(0.5).edges} == {"1-2": "fresh"}
    assert {e.label: e.state for e in model.scene(1.5).edges} == {"1-2": "unknown"}  # 1's report too old
    model.on_frame(frame(0, 1.0, {1: (0, 0, 0), 2: (1, 0, 0)}, paused=True), 1.5)
    # while the world is paused nobody reports: the last report stands, not "unknown"
    assert {e.label: e.state for e in model.scene(9.0).edges} == {"1-2": "fresh"}


def test_a_lossy_link_is_drawn_lossy_unless_its_other_direction_is_worse():
    """A lossy_link fault's "lossy" is better than missing, stale or dropped, worse than fresh (it
    showed "unknown": the model did not know the state)."""
    model = SceneModel(telemetry_timeout_s=1.0)
    model.set_alive({"1", "2"})
    for other, shown in (("fresh", "lossy"), ("lossy", "lossy"), ("missing", "missing"), ("stale", "stale"),
                         ("dropped", "dropped")):
        model.on_telemetry(telemetry(1, links=[(2, "lossy")]), 0.0)
        model.on_telemetry(telemetry(2, links=[(1, other)]), 0.0)
        assert {e.label: e.state for e in model.scene(0.5).edges} == {"1-2": shown}, other


def test_without_a_scenario_the_graph_is_learnt_from_telemetry():
    model = SceneModel()
    assert model.edge_labels == []
    model.on_telemetry(telemetry(3, links=[(0, "fresh"), (1, "missing")]), 0.0)
    assert model.edge_labels == ["0-3", "1-3"]
    assert model.follower_ids == [3]


def test_ids_and_links_made_up_by_garbage_cannot_grow_the_scene_without_bound(caplog):
    model = SceneModel()
    model.on_frame(frame(0, 0.0, {0: (0, 0, 0), 1: (1, 0, 0)}), 0.0)
    n = wire.MAX_BODIES
    for k in range(3):  # three frames, each naming n new ids: only the first n - 2 new ones fit
        model.on_frame(frame(k + 1, 0.01 * (k + 1), {1000 + k * n + i: (i * 0.001, 5.0, 0.0) for i in range(n)}), 0.0)
    assert len(model._ids) == n and len(model._poses) == n and len(model._trails) <= n
    assert model.ignored == 3 * n - (n - 2)
    assert model.robot_ids[:2] == [0, 1]  # the fleet's own bodies stay
    model.on_estimate(estimate(999_999, 0.0, 0.0, 0.0, 0.0), 0.0)  # an id beyond the bound: left out
    model.on_command(wire.Command(version=V, sender=999_998, seq=0, stamp=0.0, wall=0.0, v=0.0, w=0.0,
                                  frame_wall=0.0), 0.0)
    assert 999_999 not in model.estimates and 999_998 not in model.commands
    model.on_telemetry(telemetry(1, links=[(p, "fresh") for p in range(500_000, 500_000 + n)]), 0.0)
    assert model.edge_labels == []  # links to unknown peers: none drawn
    model.on_telemetry(telemetry(1, links=[(0, "fresh")]), 0.0)
    assert model.edge_labels == ["0-1"]  # a link between known bodies still is
    assert sum("left out" in r.message for r in caplog.records) <= 1


def test_the_scenarios_own_bodies_keep_their_place_whatever_garbage_came_first(formation_sc):
    model = SceneModel.from_scenario(formation_sc)
    n = wire.MAX_BODIES
    model.on_frame(frame(0, 0.0, {5000 + i: (i * 0.001, 5.0, 0.0) for i in range(n)}), 0.0)  # garbage first
    model.on_frame(frame(1, 0.01, {0: (0, 0, 0), 1: (1, 0, 0), 2: (2, 0, 0), 3: (3, 0, 0)}), 0.0)
    assert {0, 1, 2, 3} <= set(model.robot_ids)


def test_a_follower_restarted_after_a_preset_is_sent_the_preset_again_until_it_reports_it():
    """A restarted follower starts on its scenario slot: it stood there among the others on the
    preset's slots, and the panel still named the preset. The keeper names it once its new
    process reports another offset (every second, until it reports the preset's); followers that
    did not restart are left alone, so two dashboards with different presets do not fight over
    them, and a router that comes back (every token back at once) resends nothing."""
    from dashboard.model import FormationKeeper

    keeper = FormationKeeper()
    delay = keeper.REPORT_DELAY_S
    alive = {"0", "1", "2", "3", "dashboard"}
    column = {1: (-1.0, 0.0), 2: (-2.0, 0.0), 3: (-3.0, 0.0)}
    assert keeper.due(alive, {}, 0.0) == {}  # no preset applied: nothing to keep
    keeper.apply(column)
    assert keeper.due(alive, {1: ((-0.5, 0.5), 0.1)}, 0.1) == {}  # 1 did not restart: left alone
    assert keeper.due(alive - {"3"}, {3: ((-3.0, 0.0), 0.2)}, 0.2) == {}  # 3 killed (its last report: the column)
    t = 0.45  # back 0.25 s later (quicker than the dashboard's grace for a token gone)
    assert keeper.due(alive, {3: ((-3.0, 0.0), t)}, t) == {}  # its old process's last words: not its new one's
    new = t + delay
    assert keeper.due(alive, {3: ((-2.0, -1.0), new)}, new) == {3: (-3.0, 0.0)}  # on its scenario slot
    assert keeper.due(alive, {3: ((-2.0, -1.0), new + 0.5)}, new + 0.5) == {}  # (once a second)
    assert keeper.due(alive, {3: ((-2.0, -1.0), new + 1.0)}, new + 1.0) == {3: (-3.0, 0.0)}
    assert keeper.due(alive, {3: ((-3.0, 0.0), new + 2.0)}, new + 2.1) == {}  # it reports the preset: done
    assert keeper.due(alive, {3: ((-2.0, -1.0), 9.0)}, 9.0) == {}  # (someone else's preset since: not fought)
    # the router goes and comes back: every token back at once, the followers kept their offsets
    assert keeper.due({"dashboard"}, {}, 10.0) == {}
    back = {i: (xi, 12.0) for i, xi in column.items()}
    assert keeper.due(alive, back, 11.0) == {} and keeper.due(alive, back, 12.0) == {}
    keeper.apply({1: (0.0, 1.0)})  # a new preset forgets the old one's restarts
    assert keeper.due(alive - {"1"}, {}, 13.0) == {}
    assert keeper.due(alive, {}, 14.0) == {}  # back
    assert keeper.due(alive, {1: ((-1.0, 0.0), 14.6)}, 14.6) == {1: (0.0, 1.0)}


def test_edge_labels_round_trip():
    assert edge_label(2, 1) == "1-2" and parse_edge_label("2-1") == (1, 2) and parse_edge_label("0-3") == (0, 3)
    for bad in ("1", "1-1", "a-b", "1-2-3", ""):
        with pytest.raises(ValueError):
            parse_edge_label(bad)


# -- formation presets ------------------------------------------------------------------------------
@pytest.mark.parametrize("name", [p for p in PRESETS if p != "scenario"])
@pytest.mark.parametrize("n", [1, 2, 3, 4, 7])
def test_presets_keep_every_slot_spacing_apart_and_behind_the_leader(name, n):
    s = 0.75
    xi = formation_preset(name, list(range(1, n + 1)), s)
    assert sorted(xi) == list(range(1, n + 1))
    slots = np.array([(0.0, 0.0)] + [xi[i] for i in sorted(xi)])  # the leader's own slot is (0, 0)
    for a, b in itertools.combinations(range(n + 1), 2):
        assert np.hypot(*(slots[a] - slots[b])) >= s - 1e-9
    assert all(x < 0 for x, _ in xi.values())


def test_preset_shapes():
    assert formation_preset("line", [1, 2, 3], 1.0) == {1: (-1.0, -1.0), 2: (-1.0, 0.0), 3: (-1.0, 1.0)}
    assert formation_preset("column", [3, 1, 2], 1.0) == {1: (-1.0, 0.0), 2: (-2.0, 0.0), 3: (-3.0, 0.0)}
    assert formation_preset("wedge", [1, 2, 3], 1.0) == {1: (-1.0, 1.0), 2: (-1.0, -1.0), 3: (-2.0, 2.0)}
    assert formation_preset("scenario", [1, 2], 1.0, {1: (0.5, 0.5), 2: (1, 2)}) == {1: (0.5, 0.5), 2: (1.0, 2.0)}
    with pytest.raises(ValueError, match="not known for followers \\[2\\]"):
        formation_preset("scenario", [1, 2], 1.0, {1: (0.5, 0.5)})
    with pytest.raises(ValueError, match="unknown formation preset"):
        formation_preset("circle", [1, 2], 1.0)


# -- decoding ------------------------------------------------------------------------------------------
def test_decoder_drops_and_counts_bad_samples():
    dec = Decoder("fleet-a")
    key = wire.telemetry_key("fleet-a", 2)
    good = telemetry(2)
    assert dec.decode(key, wire.encode(good)) == good
    assert dec.decode(key, b"\x00garbage") is None
    assert dec.decode(wire.telemetry_key("fleet-a", 3), wire.encode(good)) is None  # sender 2 on robot 3's key
    nan = msgspec.structs.replace(good, latency_ms=float("nan"))
    assert dec.decode(key, wire.encode(nan)) is None
    old = msgspec.structs.replace(good, version=V + 1)
    assert dec.decode(key, wire.encode(old)) is None
    assert dec.rejected == 4
    f = frame(0, 0.0, {0: (0, 0, 0)})
    assert dec.decode(wire.frame_key("fleet-a"), wire.encode(f)) == f
    assert dec.decode(wire.frame_key("fleet-b"), wire.encode(f)) is None  # another fleet
    ctl = wire.SetLink(version=V, peer=1, up=False)
    assert dec.decode(wire.ctl_robot_key("fleet-a", 2), wire.encode(ctl)) is None  # not a scene stream
    # a restarted process starts its seq again: still shown
    assert dec.decode(key, wire.encode(msgspec.structs.replace(good, seq=0))) is not None


def test_model_modules_import_without_viser_or_zenoh():
    code = ("import sys\nimport dashboard.model, dashboard.decode, dashboard.replay, dashboard.framing\n"
            "print(','.join(m for m in ('viser', 'zenoh') if m in sys.modules))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == ""


# -- replay --------------------------------------------------------------------------------------------
def _one_of_each() -> list[msgspec.Struct]:
    return [
        frame(3, 0.03, {0: (1, 2, 0.1), 1: (0, 0, 0)}, {100: (4, 4)}),
        leader_state(0.04, 1, 2, 0.1, v=0.5, seq=3),
        estimate(1, 0.04, 1.1, 2.1, 0.2, seq=3),
        wire.Command(version=V, sender=1, seq=3, stamp=0.03, wall=1.0, v=0.2, w=0.1, frame_wall=0.9),
        telemetry(1, 3, links=[(0, "fresh"), (2, "dropped")]),
        wire.SetLink(version=V, peer=2, up=False),
        wire.SetFormation(version=V, xi_x=-1.0, xi_y=0.5),
        wire.WorldControl(version=V, action="reset"),
        wire.BodyDropout(version=V, body=2, duration=1.5),
    ]


def test_recorded_json_converts_back_to_the_same_messages():
    msgs = _one_of_each()
    covered = {type(m) for m in msgs}
    recordable = {cls for cls in typing.get_args(wire.Message)}
    assert {wire.MocapFrame, wire.Telemetry, wire.Estimate, wire.LeaderState, wire.Command} <= covered <= recordable
    for msg in msgs:
        assert message_from_json(to_json_obj(msg)) == msg
    with pytest.raises(ValueError, match="not a wire message"):
        message_from_json({"type": "nope"})
    with pytest.raises(ValueError, match="does not fit"):
        message_from_json({**to_json_obj(msgs[0]), "seq": "three"})


def _recorded_run(sc, ticks=300, speed=1.0):
    """Topics as load_recording returns them: a fleet drifting towards its slots, 100 Hz (of
    simulated time; recorded at ``speed`` simulated seconds a wall second)."""
    topics: dict[str, list] = {}
    ns0 = 1_700_000_000_000_000_000
    fleet = sc.spec.fleet
    topics["formation/v1/%s/alive" % fleet] = [(ns0, {"name": str(i), "alive": True}) for i in range(4)]
    poses = sc.initial_poses.copy()
    for k in range(ticks):
        slots = poses[0, :2] + sc.xi
        poses[1:, :2] += 0.02 * (slots - poses[1:, :2])
        poses[0, 0] += 0.005
        ns = ns0 + round(k * 10_000_000 / speed)
        f = frame(k, k * 0.01, {i: tuple(p) for i, p in enumerate(poses)}, wall=k * 0.01 / speed)
        topics.setdefault(wire.frame_key(fleet), []).append((ns, to_json_obj(f)))
        for i in (1, 2, 3):
            tel = telemetry(i, k, xi=tuple(float(c) for c in sc.xi[i - 1]), links=[])
            topics.setdefault(wire.telemetry_key(fleet, i), []).append((ns + 1000, to_json_obj(tel)))
    return topics


def test_replay_plays_a_recording_and_seeks(formation_sc):
    sc = formation_sc
    events = events_from_topics(_recorded_run(sc))
    assert events[0].t == 0.0 and events[-1].t == pytest.approx(2.99, abs=1e-5)  # (the last telemetry, 1 µs after its frame)
    live = SceneModel.from_scenario(sc)
    replay = Replay(events, lambda: SceneModel.from_scenario(sc), speed=2.0)
    for _ in range(40):  # 40 ticks of 50 ms at 2x: 4 s of recording, past its end
        replay.advance(live, 0.05)
    assert replay.at_end and not replay.playing
    end = live.scene(replay.now)
    assert end.panel.robots_online == 4 and end.panel.sim_time == pytest.approx(2.99)
    assert end.panel.frame_rate == pytest.approx(100.0, rel=0.01)  # on the recording's clock
    assert end.history[0].size == 300
    # seeking builds the state at that time (plots and trails at 20 Hz)
    sought = replay.seek(1.0).scene(replay.now)
    assert sought.panel.sim_time == pytest.approx(1.0, abs=0.011)
    assert 20 <= sought.history[0].size <= 22
    # E at the sought time is the E of that frame
    direct = SceneModel.from_scenario(sc)
    for ev in events:
        if ev.t > 1.0:
            break
        if ev.key:
            direct.feed(ev.msg, ev.t)
        else:
            direct.on_alive(*ev.msg)
    assert sought.panel.E == pytest.approx(direct.scene(1.0).panel.E, rel=1e-12)
    # and playing on from there continues the recording
    model = replay.seek(2.0)
    replay.playing = True
    replay.advance(model, 10.0)
    assert model.scene(replay.now).panel.sim_time == pytest.approx(2.99)
    with pytest.raises(ValueError):
        Replay(events, SceneModel, speed=0.0)


def test_seeking_into_a_robots_down_time_shows_nothing_of_its_process(formation_sc):
    """A seek applies the tokens' events in order and then the latest sample of every stream: the
    latest of a robot killed before the sought time is from before its kill. It showed the dead
    robot's row and its estimate chevron; after its restart its new samples count again."""
    sc = formation_sc
    topics = _recorded_run(sc)
    ns0 = topics["formation/v1/%s/alive" % sc.spec.fleet][0][0]
    fleet = sc.spec.fleet
    # follower 2 is down from 1.0 s to 2.0 s of the recording; its new process's first telemetry
    # comes at 2.2 s
    topics["formation/v1/%s/alive" % fleet] += [(ns0 + 1_000_000_000, {"name": "2", "alive": False}),
                                                (ns0 + 2_000_000_000, {"name": "2", "alive": True})]
    key = wire.telemetry_key(fleet, 2)
    topics[key] = [(ns, m) for ns, m in topics[key] if not 1_000_000_000 <= ns - ns0 < 2_200_000_000]
    replay = Replay(events_from_topics(topics), lambda: SceneModel.from_scenario(sc))
    down = replay.seek(1.5)
    rows = {r.id: r for r in down.scene(replay.now).rows}
    assert not rows[2].online and rows[2].watchdog == "-" and 2 not in down.telemetry
    assert rows[1].watchdog == "ok"
    restarted = replay.seek(2.1)  # up again, and nothing from its new process yet: nothing of its old one
    rows = {r.id: r for r in restarted.scene(replay.now).rows}
    assert rows[2].online and rows[2].watchdog == "-" and 2 not in restarted.telemetry
    up = replay.seek(2.5)
    assert {r.id: r for r in up.scene(replay.now).rows}[2].watchdog == "ok"


def test_the_timeline_slider_reaches_its_end_when_the_replay_does(formation_sc):
    from dashboard.app import slider_end, slider_position

    # a length off the slider's 0.05 s step, nearer the step below: rounding the play head alone
    # would leave the slider at 4.10 of 4.15 for good
    assert slider_end(4.12) == 4.15
    assert slider_position(4.12, 4.12, 4.15) == 4.15
    assert slider_position(2.0, 4.12, 4.15) == 2.0
    assert slider_position(2.034, 4.12, 4.15) == 2.05
    assert slider_position(4.11, 4.12, 4.15) == 4.10  # still playing: where the play head is
    assert slider_end(60.15) == 60.15 and slider_end(0.0) == 0.1
    # and so with a replay played to its end
    events = events_from_topics(_recorded_run(formation_sc, ticks=262))  # 2.61 s, near 2.60 on the step
    replay = Replay(events, lambda: SceneModel.from_scenario(formation_sc), speed=4.0)
    end = slider_end(replay.duration)
    assert end == 2.65
    live = SceneModel.from_scenario(formation_sc)
    while not replay.at_end:
        replay.advance(live, 0.05)
    assert slider_position(replay.now, replay.duration, end) == end


# -- the bench's arithmetic ------------------------------------------------------------------------------
def test_bench_latency_counts_until_the_first_update_showing_the_frame_or_a_newer_one():
    from types import SimpleNamespace

    from dashboard.app import RenderRecord
    from dashboard.bench import _summarise

    t0 = 1000.0
    f_seq = np.arange(1000)
    f_wall = t0 + f_seq * 0.01  # 100 Hz for 10 s
    renders = []
    for k in range(200):  # 20 Hz; each update draws the newest frame, 5 ms after it came
        done = t0 + 0.005 + k * 0.05
        newest = int(np.searchsorted(f_wall, done - 0.005, side="right") - 1)
        renders.append(RenderRecord(seq=newest, frame_wall=float(f_wall[newest]), done_wall=done, render_s=0.004,
                                    samples=765))
    dash = SimpleNamespace(renders=renders, render_errors=0, decoder=SimpleNamespace(rejected=0))
    args = SimpleNamespace(robots=50, rate=100.0, browser=False)
    rss = [(0.0, 100.0), (1.0, 100.0), (2.0, 100.0)]
    r = _summarise(args, dash, {"seq": f_seq, "wall": f_wall}, t0, t0 + 10.0, 2.0, rss, None, 1024)
    # a frame waits for the next update: 5 ms for the one just drawn, up to 50 ms for the one after it
    assert r["latency_ms_p50"] == pytest.approx(25.0, abs=3.0)
    assert 45.0 <= r["latency_ms_max"] <= 50.0 + 1e-6
    assert r["drawn_frame_age_ms_p99"] == pytest.approx(5.0, abs=0.1)
    assert r["scene_updates_per_s"] == pytest.approx(20.0)
    assert r["lag_frames_max"] == 0
    assert r["meets_targets"]
    # an update that stalls for half a second shows up in the latency, the lag and the rate
    for rec in renders[100:110]:
        rec.done_wall = renders[110].done_wall
        rec.seq = renders[110].seq
    stalled = _summarise(args, dash, {"seq": f_seq, "wall": f_wall}, t0, t0 + 10.0, 2.0, rss, None, 1024)
    assert stalled["latency_ms_max"] >= 500.0 and not stalled["meets_targets"]


def test_a_bad_sample_after_a_good_one_does_not_hide_it_from_the_dashboard(formation_sc):
    """The dashboard draws the newest sample of each key: when garbage came after the last good
    frame, estimate or telemetry of an update (a flood of it on the frame key: the scene took 2-5 of
    the world's 100 frames a second), that key was not updated at all. The newest sample that
    decodes is taken, the garbage after it counted."""
    from types import SimpleNamespace

    from dashboard import app

    fleet = formation_sc.spec.fleet
    good_frame = initial_frame(formation_sc, seq=5, stamp=0.05)
    tel = telemetry(1, seq=5, xi=(-0.5, 0.25))
    batches = [{wire.frame_key(fleet): [wire.encode(initial_frame(formation_sc, seq=4, stamp=0.04)),
                                        wire.encode(good_frame), b"\xc1", b"\x93\xa5frame\x01"],
                wire.estimate_key(fleet, 1): [wire.encode(estimate(1, 0.05, 0.1, 0.2, 0.3, seq=4)), b""],
                wire.telemetry_key(fleet, 1): [wire.encode(tel), b"\x00"]},
               {wire.telemetry_key(fleet, 1): [b"garbage"]}]  # the next update: only garbage on it

    class Ring:  # the feed's zenoh ring subscriber: one update's samples in arrival order, then none
        def __init__(self):
            self.samples = []

        def try_recv(self):
            return self.samples.pop(0) if self.samples else None

        def undeclare(self):
            pass

    ring = Ring()
    session = SimpleNamespace(declare_subscriber=lambda key, handler: ring,
                              liveliness=lambda: SimpleNamespace(declare_subscriber=lambda *a, **kw: ring))

    def arrive(batch):
        ring.samples = [SimpleNamespace(key_expr=key, payload=SimpleNamespace(to_bytes=lambda p=p: p))
                        for key, payloads in batch.items() for p in payloads]

    dash = app.Dashboard(port=0, scenario=formation_sc)
    try:
        feed = app.Feed(session, fleet)
        feed.presence.alive = {"0", "1", "2", "3"}
        dash.attach(feed)
        dash.set_connection(True, "connected")
        dash._details_at = time.monotonic()  # the first update is not a tables' one: telemetry waits
        arrive(batches[0])
        dash.tick()
        assert dash.model.frame == good_frame
        assert dash.model.estimates[1].msg.x == 0.1
        assert 1 not in dash.model.telemetry
        dash._details_at = -math.inf
        arrive(batches[1])
        dash.tick()  # the tables' update: the good telemetry of the update before is still taken
        assert dash.model.telemetry[1].msg == tel
        assert dash.decoder.rejected == 5  # the garbage after each key's good sample
    finally:
        dash.close()


def test_make_link_lossy_sends_the_loss_to_both_ends_and_restore_ends_it(panel):
    """Make link lossy: SetLink up with the Loss field's fraction to both ends of a follower
    link (one end of a leader link), as `formation fault lossy_link` has the follower do; it
    undoes a drop of the panel's, and Restore link ends it (nothing lost)."""
    dash, sent = panel
    controls, fleet = dash.controls, dash.fleet
    controls.set_links(("0-1", "1-2", "2-3"))
    controls.link.value = "1-2"
    controls._link(False)
    assert "1-2" in controls.dropped
    sent.clear()
    controls.loss.value = 0.3
    controls._link(True, lossy=True)
    assert sent == [(wire.ctl_robot_key(fleet, 1), wire.SetLink(version=V, peer=2, up=True, loss=0.3, seed=0)),
                    (wire.ctl_robot_key(fleet, 2), wire.SetLink(version=V, peer=1, up=True, loss=0.3, seed=0))]
    assert controls.action.value == "link 1-2 lossy (30 %)" and not controls.dropped
    sent.clear()
    controls.link.value = "0-1"
    controls._link(True, lossy=True)
    assert sent == [(wire.ctl_robot_key(fleet, 1), wire.SetLink(version=V, peer=0, up=True, loss=0.3, seed=0))]
    sent.clear()
    controls._link(True)
    assert [m.loss for _k, m in sent] == [0.0] and controls.action.value == "link 0-1 restored"
    sent.clear()
    controls._link(True)  # nothing set from the panel, and no telemetry: sent, and said
    assert len(sent) == 1 and controls.action.value == "link 0-1 restored (it was unknown, not dropped or lossy)"
    sent.clear()
    controls.loss.value = 0.0  # (not in the field's bounds: the page cannot give it)
    controls._link(True, lossy=True)
    assert sent == [] and controls.action.value == "no link made lossy: the loss must be in (0, 1], got 0"


def test_leader_paths_follow_the_live_links_the_followers_report():
    """A chain 0 -> 1 - 2 - 3: the leader reaches a follower through live (fresh or lossy) links
    only, in the direction samples travel; a follower with no report is unknown."""
    from dashboard.model import leader_paths

    chain = {(1, 0): ("fresh", 0.0), (1, 2): ("fresh", 0.0), (2, 1): ("lossy", 0.0), (2, 3): ("fresh", 0.0),
             (3, 2): ("fresh", 0.0)}
    assert leader_paths(chain, [1, 2, 3]) == {1: True, 2: True, 3: True}
    for cut, state, expected in [
        ((1, 0), "dropped", {1: False, 2: False, 3: False}),  # the leader link: everyone
        ((2, 1), "stale", {1: True, 2: False, 3: False}),  # 1 still hears 2, but 2 does not hear 1
        ((2, 1), "missing", {1: True, 2: False, 3: False}),  # a fully lossy link keeps nothing
        ((3, 2), "dropped", {1: True, 2: True, 3: False}),
        ((1, 2), "dropped", {1: True, 2: True, 3: True}),  # away from the leader: nobody cut off
    ]:
        assert leader_paths({**chain, cut: (state, 0.0)}, [1, 2, 3]) == expected, (cut, state)
    no_3 = {k: v for k, v in chain.items() if k[0] != 3}
    assert leader_paths(no_3, [1, 2, 3]) == {1: True, 2: True, 3: None}  # 3 has not reported
    # 2 has not reported (after a reset, say): 3, which hears 2, may be reached through it
    assert leader_paths({(1, 0): ("fresh", 0.0), (3, 2): ("fresh", 0.0)}, [1, 2, 3]) == {1: True, 2: None, 3: None}
    # but 3 does not hear 2: cut off whatever 2's links are
    assert leader_paths({(1, 0): ("fresh", 0.0), (3, 2): ("stale", 0.0)}, [1, 2, 3]) == {1: True, 2: None, 3: False}
    assert leader_paths({}, [1, 2]) == {1: None, 2: None}


def test_a_follower_cut_off_from_the_leader_is_shown_so():
    """The panel counts the followers the leader reaches, the table and the body's label name the
    cut-off ones: a kill of follower 2 on a chain leaves 3 without the leader's information (its
    link from 2 goes stale), which the page did not say unless the drop came from its own panel."""
    from dashboard.render import followers_markdown, leader_path_label

    model = SceneModel()
    model.set_alive({"0", "1", "2", "3"})
    model.on_frame(frame(0, 0.0, {0: (0, 0, 0), 1: (1, 0, 0), 2: (2, 0, 0), 3: (3, 0, 0)}), 0.0)
    model.on_telemetry(telemetry(1, links=[(0, "fresh"), (2, "fresh")]), 0.0)
    model.on_telemetry(telemetry(2, links=[(1, "fresh"), (3, "fresh")]), 0.0)
    model.on_telemetry(telemetry(3, links=[(2, "fresh")]), 0.0)
    scene = model.scene(0.1)
    assert leader_path_label(scene.panel) == "3 of 3 followers reached"
    assert [b.cut_off for b in scene.bodies] == [False] * 4
    model.set_alive({"0", "1", "3"})  # follower 2 killed: 3's link from it goes stale
    model.on_telemetry(telemetry(3, links=[(2, "stale")]), 0.2)
    model.on_telemetry(telemetry(1, links=[(0, "fresh"), (2, "stale")]), 0.2)
    scene = model.scene(0.3)
    assert leader_path_label(scene.panel) == "1 of 3 followers reached; cut off: 3 (dead-reckoning); offline: 2"
    assert {b.id: b.cut_off for b in scene.bodies} == {0: False, 1: False, 2: False, 3: True}
    table = followers_markdown(scene).splitlines()
    assert table[0].startswith("| id | up | leader |")
    assert [line.split(" | ")[2] for line in table[2:] if line.startswith("|")] == ["reached", "-", "**cut off**"]
    assert table[-1].startswith("*slot m*: distance to its formation slot")  # (the short headers said in full)
    assert leader_path_label(SceneModel().scene(0.0).panel) == "-"
    # a follower up but whose telemetry has not come yet is named as such
    early = SceneModel()
    early.set_alive({"0", "1", "2", "3"})
    early.on_frame(frame(0, 0.0, {0: (0, 0, 0), 1: (1, 0, 0), 2: (2, 0, 0), 3: (3, 0, 0)}), 0.0)
    early.on_telemetry(telemetry(1, links=[(0, "fresh"), (2, "fresh")]), 0.0)
    early.on_telemetry(telemetry(2, links=[(1, "fresh")]), 0.0)
    assert leader_path_label(early.scene(0.1).panel) == "2 of 3 followers reached; no links heard yet: 3"


def test_a_follower_restarted_after_a_panel_drop_or_loss_is_sent_the_link_again():
    """A follower process starts with its links up and losing nothing: a link dropped from the
    panel came back half up after one end restarted (1<-2 dropped, 2<-1 fresh), a leader link
    whole. The keeper names the SetLinks to send the restarted end once its new process reports
    the link undone, every second until it reports it as set; the other end and a router that
    comes back get nothing."""
    from dashboard.model import LinkKeeper

    keeper = LinkKeeper()
    delay = keeper.REPORT_DELAY_S
    alive = {"0", "1", "2", "3", "dashboard"}
    assert keeper.due(alive, {}, 0.0) == []
    keeper.set(1, 2, False, 0.0)  # Drop link 1-2
    keeper.set(0, 1, False, 0.0)  # Drop link 0-1 (follower 1's leader link)
    keeper.set(2, 3, True, 0.3)  # Make link 2-3 lossy
    assert keeper.ends(1) == [(0, False, 0.0), (2, False, 0.0)] and keeper.ends(0) == []
    fine = {1: ({0: "dropped", 2: "dropped"}, 0.1), 2: ({1: "dropped", 3: "lossy"}, 0.1), 3: ({2: "lossy"}, 0.1)}
    assert keeper.due(alive, fine, 0.1) == []
    assert keeper.due(alive - {"2"}, fine, 0.2) == []  # 2 killed
    t = 0.4
    assert keeper.due(alive, fine, t) == [] and keeper.restarting(1, 2) and keeper.restarting(2, 3)
    new = {**fine, 2: ({1: "fresh", 3: "fresh"}, t + delay)}  # its new process: every link up, nothing lost
    assert keeper.due(alive, new, t + delay) == [(2, 1, False, 0.0), (2, 3, True, 0.3)]
    assert keeper.due(alive, new, t + delay + 0.5) == []  # (once a second)
    half = {**fine, 2: ({1: "dropped", 3: "fresh"}, t + delay + 1.1)}  # the drop taken, the loss not yet
    assert keeper.due(alive, half, t + delay + 1.1) == [(2, 3, True, 0.3)]
    assert keeper.due(alive, {**fine, 2: ({1: "dropped", 3: "stale"}, 2.0)}, 2.0) == []  # done (a lossy link may read stale)
    assert not keeper.restarting(1, 2)
    # follower 1 restarted: its leader link and its link from 2, dropped again
    assert keeper.due(alive - {"1"}, fine, 3.0) == [] and keeper.due(alive, fine, 3.1) == []
    assert keeper.due(alive, {**fine, 1: ({0: "fresh", 2: "fresh"}, 3.7)}, 3.7) == [(1, 0, False, 0.0),
                                                                                   (1, 2, False, 0.0)]
    # the router goes and comes back: every token back at once, the links as they were
    assert keeper.due({"dashboard"}, {}, 10.0) == []
    assert keeper.due(alive, {i: (st, 12.0) for i, (st, _at) in fine.items()}, 12.0) == []
    keeper.set(1, 2, True, 0.0)  # Restore link: not kept
    keeper.forget(0, 1)  # restored elsewhere
    assert list(keeper.links) == [(2, 3)]


def test_the_link_keeper_forgets_a_link_the_fleet_shows_undone():
    """A link set from the panel that the running fleet's telemetry shows undone was set again
    elsewhere (formation fault restore_link, another dashboard): forgotten, once it had time to
    show as set (REPORT_S), unless an end of it is restarting or its state is unknown."""
    from dashboard.model import LinkKeeper

    keeper = LinkKeeper()
    keeper.set(1, 2, False, 0.0, now=10.0)  # Drop link 1-2
    keeper.set(2, 3, True, 0.3, now=10.0)  # Make link 2-3 lossy
    keeper.set(0, 1, False, 0.0, now=10.0)
    shown = {"1-2": "fresh", "2-3": "lossy", "0-1": "unknown"}
    keeper.forget_undone(shown, 10.0 + keeper.REPORT_S - 0.1)  # too soon to say
    assert set(keeper.links) == {(1, 2), (2, 3), (0, 1)}
    keeper.forget_undone(shown, 10.0 + keeper.REPORT_S)
    assert set(keeper.links) == {(2, 3), (0, 1)}  # 2-3 still lossy, 0-1 not known
    keeper.forget_undone({"2-3": "fresh"}, 20.0)
    assert set(keeper.links) == {(0, 1)}  # (a link not shown is unknown)
    alive = {"0", "1", "2", "3"}
    keeper.due(alive, {}, 20.0)
    keeper.due(alive - {"1"}, {}, 21.0)
    keeper.due(alive, {}, 22.0)  # follower 1 came back: restarting until it reports
    keeper.forget_undone({"0-1": "fresh"}, 22.1)
    assert set(keeper.links) == {(0, 1)}


def test_the_panel_sends_a_dropped_link_again_to_an_end_that_restarted(formation_sc, monkeypatch, panel):
    """The dashboard of a fleet whose follower 2 is killed and restarted after Drop link 1-2:
    the new process reports 2<-1 fresh, and the panel sends it the drop again (the other end,
    follower 1, still has it), keeping the link as dropped meanwhile; a drop undone at both ends
    with no end restarted is taken as restored elsewhere, and forgotten."""
    from dashboard import app

    monkeypatch.setattr(app.LinkKeeper, "REPORT_DELAY_S", 0.0)
    dash, sent = panel
    controls, model = dash.controls, dash.model
    controls.set_links(("0-1", "1-2", "2-3"))
    controls.link.value = "1-2"
    controls._link(False)
    sent.clear()
    everyone = {"0", "1", "2", "3"}
    model.on_frame(initial_frame(formation_sc), 0.0)
    for tokens in (everyone, everyone - {"2"}, everyone):
        dash.tokens = set(tokens)
        model.set_alive(tokens)
        controls.tick(model.scene(time.time()))
    controls.links.set_at[(1, 2)] -= app.LinkKeeper.REPORT_S  # (long enough for the drop to show)
    model.on_telemetry(telemetry(1, links=[(0, "fresh"), (2, "dropped")]), time.time())
    model.on_telemetry(telemetry(2, links=[(1, "fresh"), (3, "fresh")]), time.time())  # the new process
    controls.tick(model.scene(time.time()))
    assert sent == [(wire.ctl_robot_key(dash.fleet, 2), wire.SetLink(version=V, peer=1, up=False, loss=0.0, seed=0))]
    assert controls.action.value == "links sent again to restarted followers: 1-2 at 2"
    assert controls.dropped == {"1-2"}
    model.on_telemetry(telemetry(2, links=[(1, "dropped"), (3, "fresh")]), time.time())
    controls.tick(model.scene(time.time()))
    assert len(sent) == 1 and not controls.links.restarting(1, 2)  # taken: nothing more sent
    # restored by `formation fault restore_link`: both ends up, neither restarted
    model.on_telemetry(telemetry(1, links=[(0, "fresh"), (2, "fresh")]), time.time())
    model.on_telemetry(telemetry(2, links=[(1, "fresh"), (3, "fresh")]), time.time())
    controls.tick(model.scene(time.time()))
    assert controls.dropped == set() and len(sent) == 1


def test_a_command_later_than_a_frame_period_is_marked_late():
    """The launcher's end line said 93 % of the commands came late while the page showed their
    latency (20-106 ms) at 50 frames a second with nothing to say it was beyond a frame."""
    from dashboard.render import followers_markdown

    model = SceneModel()
    model.set_alive({"0", "1", "2"})
    for k in range(101):  # 50 frames a second for 2 s
        model.on_frame(frame(k, 0.02 * k, {0: (0, 0, 0), 1: (1, 0, 0), 2: (2, 0, 0)}), 0.02 * k)
    model.on_telemetry(telemetry(1, latency=5.0), 2.0)
    model.on_telemetry(telemetry(2, latency=35.0), 2.0)
    scene = model.scene(2.0)
    assert 45 < scene.panel.frame_rate < 55
    cells = [line.split(" | ")[6] for line in followers_markdown(scene).splitlines()[2:] if line.startswith("|")]
    assert cells == ["5.0", "**35.0 (late)**"]


def test_a_paused_worlds_frame_rate_says_its_frames_are_paused_ones():
    """A paused world goes on sending frames (paused ones): the panel showed 100 Hz beside
    "paused" as if the world ran."""
    from dashboard.render import frame_rate_label

    model = SceneModel()
    for k in range(101):
        model.on_frame(frame(k, 0.5, {0: (0, 0, 0)}, paused=True), 0.02 * k)
    assert frame_rate_label(model.scene(2.0).panel) == "50.0 Hz (paused frames)"
    model.on_frame(frame(101, 0.52, {0: (0, 0, 0)}), 2.02)
    assert frame_rate_label(model.scene(2.02).panel) == "50.0 Hz"


def test_each_followers_distance_to_its_slot_is_in_its_row():
    """A follower stuck away from its slot (behind an obstacle, after a preset) could not be told
    from the page: its row gives the distance to p_L + Xi_i."""
    from dashboard.render import followers_markdown

    model = SceneModel(xi={1: (-1.0, 0.0), 2: (-2.0, 0.0)})
    model.set_alive({"0", "1", "2"})
    model.on_frame(frame(0, 0.0, {0: (1.0, 1.0, 0), 1: (0.0, 1.0, 0), 2: (-1.0, 5.0, 0)}), 0.0)
    rows = model.scene(0.0).rows
    assert [r.to_slot for r in rows] == [0.0, 4.0]
    assert [line.split(" | ")[3] for line in followers_markdown(model.scene(0.0)).splitlines()[2:] if line.startswith("|")] == ["0.00", "4.00"]


def _fault_event(seq, stamp, fault, kind, phase, robot=-1, peer=-1, detail=""):
    return wire.FaultEvent(version=V, seq=seq, stamp=stamp, wall=0.0, fault=fault, kind=kind, phase=phase, robot=robot,
                           peer=peer, detail=detail)


def test_the_launchers_fault_events_are_listed_with_the_faults_going_on():
    """The page said nothing of a plan's faults or of `formation fault`'s (Last action is the
    panel's own): the launcher's events on faults/events are listed, newest first, with the
    faults going on; a made-up detail does not take the list down."""
    from dashboard.render import faults_markdown

    model = SceneModel()
    going = "**Going on** (of the events since this dashboard started): "
    assert faults_markdown(model.scene(0.0)) == going + "none\n\nNo fault event yet."
    assert faults_markdown(model.scene(0.0), replay=True).startswith(  # (a replay's are the recording's)
        "**Going on** (of the recording's events up to here): none")
    model.feed(_fault_event(1, 15.0, 0, "drop_link", "start", 2, 3, '{"cut_off": [3]}'), 0.0)
    model.feed(_fault_event(2, 20.0, 1, "lossy_leader_link", "start", 1, -1, '{"loss": 0.3}'), 0.0)
    model.feed(_fault_event(3, 22.0, -1, "kill", "refused", 9, -1, '{"reason": "follower 9 is not in 1..3"}'), 0.0)
    model.feed(_fault_event(4, 23.0, 2, "kill", "scheduled", 2, -1, '{"at": 30.0}'), 0.0)
    model.feed(_fault_event(4, 24.0, 3, "kill", "queued", 1), 0.0)  # (before a world's first frame: no fault yet)
    model.feed(_fault_event(5, 25.0, 0, "drop_link", "end", 2, 3), 0.0)
    model.feed(_fault_event(6, 26.0, 3, "garbage", "start", detail="[not an object"), 0.0)
    text = faults_markdown(model.scene(0.0))
    assert text.splitlines() == [
        going + r"lossy\_leader\_link robot 1 \(30 % lost\) (since 20.00 s); garbage (since 26.00 s)",
        "",
        "- t = 26.00 s: garbage started",
        r"- t = 25.00 s: drop\_link 2-3 ended",
        "- t = 24.00 s: kill robot 1 queued for the first frame",
        "- t = 23.00 s: kill robot 2 scheduled for t = 30 s",
        "- t = 22.00 s: kill robot 9 refused: follower 9 is not in 1..3",
        r"- t = 20.00 s: lossy\_leader\_link robot 1 \(30 % lost\) started",
        r"- t = 15.00 s: drop\_link 2-3 started; it leaves follower 3 with no path to the leader: its observer "
        r"dead-reckons the leader meanwhile \(Assumption 1 does not hold\)",
    ]
    # what a publisher of fault events puts is shown as text: no HTML (viser renders it, scripts
    # included), no markdown; a number too big for a float, or a detail nested deeper than the
    # parser goes, does not raise (the live tick, and a replay's play head, stopped on it)
    evil = "<img src=x onerror=alert(1)>*b*"
    model.feed(_fault_event(7, 27.0, -1, evil, "refused", detail='{"reason": "<script>alert(2)</script>"}'), 0.0)
    model.feed(_fault_event(8, 28.0, 4, "lossy_link", "start", 1, 2, '{"loss": 1' + "0" * 400 + '}'), 0.0)
    model.feed(_fault_event(9, 28.5, 5, "kill", "scheduled", 2, detail='{"at": ' + "9" * 400 + '}'), 0.0)
    model.feed(_fault_event(10, 29.0, 6, "kill", "start", 2, detail="[" * 100_000), 0.0)
    lines = faults_markdown(model.scene(0.0)).splitlines()
    assert lines[2:6] == ["- t = 29.00 s: kill robot 2 started", "- t = 28.50 s: kill robot 2 scheduled",
                          r"- t = 28.00 s: lossy\_link 1-2 \(0 % lost\) started",
                          r"- t = 27.00 s: &lt;img src=x onerror=alert\(1\)&gt;\*b\* refused: &lt;script&gt;alert\(2\)"
                          r"&lt;/script&gt;"]
    for k in range(100):  # bounded: the last FAULT_LOG events, and FAULTS_ON faults going on
        model.feed(_fault_event(10 + k, 30.0 + k, 10 + k, "blind", "start", 1), 0.0)
    scene = model.scene(0.0)
    assert len(scene.faults) == 8 and scene.faults[0][0] == 129.0 and len(scene.faults_on) == 64


def test_a_replay_seek_lists_every_fault_event_before_it(formation_sc):
    """A seek feeds the latest sample of each stream: of the fault events it would have fed the
    last one alone; the panel's list after a seek is the one playing gave."""
    topics = _recorded_run(formation_sc)
    ns0 = 1_700_000_000_000_000_000
    key = wire.fault_event_key(formation_sc.spec.fleet)
    topics[key] = [(ns0 + int(t * 1e9), to_json_obj(_fault_event(k, t, k, "kill", "start", 2)))
                   for k, t in enumerate((0.5, 1.0, 1.5))]
    events = events_from_topics(topics)
    make = lambda: SceneModel.from_scenario(formation_sc)  # noqa: E731
    played = make()
    replay = Replay(events, make)
    replay.feed_until(played, 2.0)
    sought = replay.seek(2.0)
    assert [t for t, _ in sought.scene(2.0).faults] == [t for t, _ in played.scene(2.0).faults] == [1.5, 1.0, 0.5]


def test_a_host_partition_is_named_by_its_host():
    from dashboard.model import fault_event_text

    ev = _fault_event(1, 10.0, 0, "partition", "start", detail='{"host": "h1", "cut_off": [2, 3]}')
    assert fault_event_text(ev) == ("partition host h1", "partition host h1 started; it leaves followers 2, 3 with no "
                                    "path to the leader: their observers dead-reckon the leader meanwhile (Assumption "
                                    "1 does not hold)")


def test_a_world_reset_is_logged_among_the_fault_events_and_faults_going_on_are_from_before_it(formation_sc):
    """After a world reset the Faults folder listed the earlier run's events at their old times as
    if they were this run's, and a fault still going on (a link stays dropped across a reset)
    "since" a time of the earlier run: the reset is logged where it came, and such a fault is said
    to be from before it. A reset with no fault event yet adds nothing. A replay's seek across a
    reset lists it between the same events as playing did (the fault events go in order with the
    frames; it fed them after every frame, the reset's line would have come first)."""
    from dashboard.render import faults_markdown

    robots = {0: (0.0, 0.0, 0.0), 1: (-1.0, 0.0, 0.0)}
    model = SceneModel()
    model.feed(frame(0, 5.0, robots), 0.0)
    model.feed(frame(1, 0.0, robots), 0.0)  # a reset before any fault event: nothing to say
    assert model.scene(0.0).faults == ()
    model.feed(frame(2, 30.0, robots), 0.0)
    model.feed(_fault_event(1, 30.0, 0, "drop_link", "start", 1, 2), 0.0)
    model.feed(_fault_event(2, 31.0, 1, "blind", "start", 1), 0.0)
    model.feed(_fault_event(3, 32.0, 1, "blind", "end", 1), 0.0)
    model.feed(frame(3, 42.5, robots), 0.0)
    model.feed(frame(4, 0.0, robots), 0.0)  # the reset
    model.feed(frame(5, 0.01, robots), 0.0)
    model.feed(_fault_event(4, 3.0, 2, "kill", "start", 1), 0.0)
    lines = faults_markdown(model.scene(0.0)).splitlines()
    assert lines[0].endswith(r"drop\_link 1-2 (since before the world reset); kill robot 1 (since 3.00 s)")
    assert lines[2:5] == ["- t = 3.00 s: kill robot 1 started", "- t = 42.50 s: world reset: time went back to 0.00 s",
                          "- t = 32.00 s: blind robot 1 ended"]
    # a replay: the seek's list is the one playing gave
    topics = _recorded_run(formation_sc)
    ns0 = 1_700_000_000_000_000_000
    fleet = formation_sc.spec.fleet
    frames = topics[wire.frame_key(fleet)]
    for k in range(150, len(frames)):  # reset at the 150th frame: its time starts again from 0
        ns, obj = frames[k]
        frames[k] = (ns, {**obj, "stamp": (k - 150) * 0.01})
    topics[wire.fault_event_key(fleet)] = [
        (ns0 + int(t * 1e9), to_json_obj(_fault_event(k, stamp, k, "drop_link", "start", 1, 2)))
        for k, (t, stamp) in enumerate(((0.5, 0.5), (1.8, 0.3)))]
    make = lambda: SceneModel.from_scenario(formation_sc)  # noqa: E731
    replay = Replay(events_from_topics(topics), make)
    played = make()
    replay.feed_until(played, 2.5)
    assert played.scene(2.5).faults == ((0.3, "drop_link 1-2 started"), (1.49, "world reset: time went back to 0.00 s"),
                                        (0.5, "drop_link 1-2 started"))
    # a seek feeds the frames 50 ms apart: the reset is seen between two of them (the times of
    # that line are those frames')
    sought = replay.seek(2.5).scene(2.5)
    assert [t for t, _ in sought.faults] == [0.3, 1.46, 0.5]
    assert [text for _t, text in sought.faults] == ["drop_link 1-2 started", "world reset: time went back to 0.02 s",
                                                     "drop_link 1-2 started"]


def test_fit_the_fleet_in_view_frames_every_body_from_the_clicking_tab(formation_sc, monkeypatch):
    """Follow keeps a tab's zoom: a fleet that spread (a line preset of 12) left robots out of the
    view for good. The View folder's button frames every body with its R circle, on the tab that
    clicked it, at the next update (the update thread places cameras), whatever Follow is."""
    import types

    from dashboard import app
    from dashboard.framing import fit_distance

    dash = app.Dashboard(port=0, scenario=formation_sc)
    try:
        spread = {0: (0.0, 0.0, 0.0), 1: (-4.0, 0.0, 0.0), 2: (-8.0, 0.0, 0.0), 3: (-12.0, 3.0, 0.0)}
        dash.model.on_frame(frame(0, 0.0, spread), time.time())
        camera = types.SimpleNamespace(image_width=800, image_height=600, fov=0.9, position=(0.0, -1.0, 1.0),
                                       look_at=(0.0, 0.0, 0.0), update_timestamp=1.0)
        tab = types.SimpleNamespace(client_id=7, camera=camera)  # (a tab's handle: what viser's holds of it)
        monkeypatch.setattr(dash.server, "get_clients", lambda: {7: tab})
        dash.follow.value = False
        scene = dash.model.scene(time.time())
        dash._fit(types.SimpleNamespace(client=tab))
        assert camera.position == (0.0, -1.0, 1.0)  # (not from viser's thread)
        dash._follow(scene)
        look, pos = np.asarray(camera.look_at), np.asarray(camera.position)
        assert np.allclose(look, [-6.0, 1.5, 0.0])  # the robots' extent's middle
        bodies = np.array([(x, y, 0.0) for x, y, _ in spread.values()])
        ring = np.concatenate([bodies + [dx, dy, 0.0] for dx, dy in ((0.6, 0), (-0.6, 0), (0, 0.6), (0, -0.6))])
        need = fit_distance(ring, look, (pos - look) / np.linalg.norm(pos - look), aspect=800 / 600, fov_y=0.9)
        assert np.linalg.norm(pos - look) == pytest.approx(need, rel=0.05)  # everything in view, no farther
        assert 7 in dash._placed and not dash._fit_asked
    finally:
        dash.close()


def test_before_the_router_is_reached_who_is_online_is_unknown_not_offline(avoidance_sc):
    """A dashboard started before its fleet (the router not up yet) read "0 of 4" and every
    follower "no", as if the fleet were down: who is online is unknown until a router answers."""
    from dashboard import app
    from dashboard.render import followers_markdown, online_label

    dash = app.Dashboard(port=0, scenario=avoidance_sc)
    try:
        dash.set_connection(False, "router unreachable at tcp/127.0.0.1:1: retrying every 1 s (attempt 1)")
        dash.tick()
        sc = dash.model.scene(0.0)
        assert online_label(sc.panel) == "unknown: no router reached yet"
        assert [line.split(" | ")[1] for line in followers_markdown(sc).splitlines()[2:] if line.startswith("|")] \
            == ["?", "?", "?"]
    finally:
        dash.close()
    model = SceneModel(n_followers=1)  # reached, then lost: the count last seen, as before
    model.set_alive({"0"})
    model.presence_lost = True
    assert online_label(model.scene(0.0).panel) == "unknown: router lost (last seen 1 of 2)"
