"""The leader process's step (agents.leader.LeaderNode.step), without zenoh."""

from __future__ import annotations

import numpy as np

from agents import wire
from agents.leader import LeaderNode
from deploy.scenario import load_scenario

V = wire.PROTOCOL_VERSION


def _frame(sc, k: int, leader_valid: bool) -> wire.MocapFrame:
    x, y, theta = sc.spec.leader.pose
    bodies = [wire.Body(id=0, kind=wire.ROBOT, x=x, y=y, theta=theta, valid=leader_valid)]
    return wire.MocapFrame(version=V, seq=k, stamp=k * sc.dt, wall=0.0, bodies=bodies, dt=sc.dt)


def test_a_blind_leader_stops_and_says_it_stands_still(scenarios_dir):
    """Without a fresh own pose for longer than the pose timeout the leader commands zero, and the
    state it publishes for the pinned followers stands still too (v = w = 0, no rates): eqs. (4)-(5)
    take the leader's actual rates and speeds. (It published its reference's, so the pinned
    followers' estimates ran ahead of a leader that had stopped.)"""
    sc = load_scenario(scenarios_dir / "paper-avoidance.toml")
    node = LeaderNode(sc)
    v_ref, w_ref = sc.reference()
    timeout = sc.spec.controller.pose_timeout_frames
    cmd, state = node.step(_frame(sc, 0, True))
    assert (cmd.v, cmd.w) == (float(v_ref(0.0)), float(w_ref(0.0))) and cmd.v != 0.0
    assert (state.v, state.w) == (float(v_ref(sc.dt)), float(w_ref(sc.dt)))
    assert np.hypot(state.dx, state.dy) > 0 and state.dtheta != 0.0
    k = 1
    while k <= timeout:  # a pose exactly `timeout` frames old still drives
        cmd, state = node.step(_frame(sc, k, False))
        assert cmd.v != 0.0 and state.v != 0.0, k
        k += 1
    cmd, state = node.step(_frame(sc, k, False))  # older: blind
    assert (cmd.v, cmd.w) == (0.0, 0.0)
    assert (state.v, state.w, state.dx, state.dy, state.dtheta) == (0.0, 0.0, 0.0, 0.0, 0.0)
    pose = np.array([state.x, state.y, state.theta])
    _, again = node.step(_frame(sc, k + 1, False))
    assert np.array_equal([again.x, again.y, again.theta], pose)  # it stands: at its last pose seen
    cmd, state = node.step(_frame(sc, k + 2, True))  # its pose is back: it drives on
    assert cmd.v == float(v_ref((k + 2) * sc.dt)) and state.v == float(v_ref((k + 3) * sc.dt))


def test_a_reference_that_leaves_the_wire_at_a_tick_stops_the_leader_with_one_line(caplog):
    """1e-6/(t - 0.3705) passes the load-time check (a 1 ms grid) and is inf at tick 741 of a
    run at 2 kHz: the leader published messages every receiver drops (w = inf). It stands
    instead, says so once, and every message it sends decodes."""
    import logging

    import msgspec

    from deploy.scenario import parse_scenario

    from tests.support import one_follower_toml

    sc = parse_scenario(one_follower_toml("hidden", 1.0, extra_leader='w = "1e-6/(t-0.3705)"\n',
                                          tail="[mocap]\nrate_hz = 2000.0\n"), "hidden.toml")
    node = LeaderNode(sc)
    decode_cmd, decode_state = msgspec.msgpack.Decoder(wire.Command), msgspec.msgpack.Decoder(wire.LeaderState)
    sent = []
    with caplog.at_level(logging.ERROR, logger="formation.leader"):
        for k in range(760):
            cmd, state = node.step(_frame(sc, k, True))
            sent.append((decode_cmd.decode(wire.encode(cmd)), decode_state.decode(wire.encode(state))))
    # tick 740 publishes the state for t = 0.3705 s: from there on it stands
    assert sent[739][0].v == 0.1 and sent[739][1].v == 0.1
    assert all((c.v, c.w, s.v, s.w, s.dx, s.dy, s.dtheta) == (0.0,) * 7 for c, s in sent[740:])
    errors = [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR]
    assert len(errors) == 1
    assert errors[0].startswith("hidden.toml: the leader's reference at t = 0.3705 s: $.leader.w is inf")
