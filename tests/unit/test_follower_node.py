"""FollowerNode's lockstep bookkeeping, driven directly (no router): which peers a tick waits for."""

from __future__ import annotations

import time

import msgspec
import numpy as np
import pytest

from agents import wire
from agents.follower import FollowerNode
from deploy.scenario import load_scenario

V = wire.PROTOCOL_VERSION


def _frame(sc, seq):
    bodies = [wire.Body(id=b, kind=wire.ROBOT, x=float(b), y=0.0, theta=0.0, valid=True) for b in sc.body_ids]
    return wire.MocapFrame(version=V, seq=seq, stamp=seq * 0.01, wall=time.time(), bodies=bodies)


def _estimate(sender, seq):
    return wire.Estimate(version=V, sender=sender, seq=seq, stamp=(seq + 1) * 0.01, wall=time.time(), x=0.0, y=0.0,
                         theta=0.0, v=0.0, w=0.0, dx=0.0, dy=0.0, dtheta=0.0)


class _Sample:
    def __init__(self, key, payload):
        self.key_expr, self.payload = key, self

    def to_bytes(self):
        return self._bytes


def _deliver(node, peer, seq):
    sample = _Sample(node.links[peer].key, None)
    sample._bytes = wire.encode(_estimate(peer, seq))
    node.on_link(peer, sample)


def _running_follower_2(scenarios_dir, ticks: int):
    """Follower 2 of the chain 1-2-3 in lockstep, every token up, after ``ticks`` ticks in which
    its neighbours 1 and 3 published."""
    sc = load_scenario(scenarios_dir / "paper-formation.toml")
    node = FollowerNode(sc, 2, lockstep=True)
    for name in ("0", "1", "2", "3"):
        node.on_presence(name, True)
    for seq in range(ticks):
        node.step(_frame(sc, seq))
        _deliver(node, 1, seq)
        _deliver(node, 3, seq)
    return sc, node


def test_a_token_late_at_the_start_is_waited_for_as_usual(scenarios_dir):
    sc = load_scenario(scenarios_dir / "paper-formation.toml")
    node = FollowerNode(sc, 2, lockstep=True)
    for name in ("0", "1", "2"):
        node.on_presence(name, True)
    node.step(_frame(sc, 0))
    node.on_presence("3", True)  # seen only after tick 0, never lost: not a restart
    _deliver(node, 1, 0)
    assert not node.ready_for(1)  # tick 1 needs follower 3's sample of tick 0 (deterministic lockstep)
    _deliver(node, 3, 0)
    assert node.ready_for(1)


def test_lockstep_does_not_wait_for_a_peer_that_rejoined_until_it_publishes(scenarios_dir):
    sc = load_scenario(scenarios_dir / "paper-formation.toml")  # chain: leader -> 1, 1-2, 2-3
    node = FollowerNode(sc, 2, lockstep=True)
    for name in ("0", "1", "2", "3"):
        node.on_presence(name, True)
    assert not any(getattr(link, "joining", False) for link in node.links.values())  # present before tick 0
    for seq in range(3):
        assert node.ready_for(seq)
        node.step(_frame(sc, seq))
        _deliver(node, 1, seq)
        _deliver(node, 3, seq)
    assert node.ready_for(3)
    node.step(_frame(sc, 3))
    assert not node.ready_for(4)  # peers 1 and 3 have not published tick 3 yet: wait
    _deliver(node, 1, 3)
    node.on_presence("3", False)  # follower 3 is killed...
    assert node.ready_for(4)  # ...and a dead peer is not waited for
    node.step(_frame(sc, 4))
    _deliver(node, 1, 4)
    node.on_presence("3", True)  # ...and restarted: its first step answers frame 5, never tick 4
    assert node.ready_for(5)  # so tick 5 does not wait for it (it used to wait out the 2 s timeout)
    assert node.links[3].joining
    assert node._sample_for(node.links[3], 5, 0.05) is None  # it has no sample of tick 4: weight 0
    node.step(_frame(sc, 5))
    _deliver(node, 1, 5)
    _deliver(node, 3, 5)  # its first sample
    assert not node.links[3].joining
    assert node.ready_for(6)
    node.step(_frame(sc, 6))
    _deliver(node, 1, 6)
    assert not node.ready_for(7)  # from now on it is waited for like any live peer
    _deliver(node, 3, 6)
    assert node.ready_for(7)


def test_a_token_lost_with_the_router_keeps_the_samples_it_has(scenarios_dir):
    sc, node = _running_follower_2(scenarios_dir, ticks=3)
    for name in ("1", "3"):  # the router restarts: every token goes and comes back
        node.on_presence(name, False)
        node.on_presence(name, True)
    assert node.ready_for(3)
    # the samples of tick 2 that had arrived are used: the peers did not restart
    assert node._sample_for(node.links[1], 3, 0.03) is not None and node._sample_for(node.links[3], 3, 0.03) is not None
    _, _, tel = node.step(_frame(sc, 3))
    assert {link.peer: link.state for link in tel.links if link.peer} == {1: "fresh", 3: "fresh"}


def test_a_peer_down_at_a_world_reset_and_back_after_it_is_not_waited_for(scenarios_dir):
    sc, node = _running_follower_2(scenarios_dir, ticks=3)
    node.on_presence("3", False)
    node.step(_reset_frame(sc, 3))
    _deliver(node, 1, 3)
    node.on_presence("3", True)  # restarted after the reset
    assert node.ready_for(4)


def _reset_frame(sc, seq):
    """Frame ``seq`` of a world reset just before it (stamp 0 again; seqs run on)."""
    return wire.MocapFrame(version=V, seq=seq, stamp=0.0, wall=time.time(), bodies=_frame(sc, 0).bodies)


def test_a_sample_of_the_new_run_that_comes_before_the_reset_frame_is_kept(scenarios_dir):
    """A quicker neighbour answers the reset frame (seq 3) before this follower has read it: its
    sample is of the new run, and the next tick uses it (it was dropped with the old run's, and a
    neighbour already past seq 3 is not waited for, so that tick went without it: a lockstep run
    parted from `formation sim` after a reset in about 1 run in 5)."""
    sc, node = _running_follower_2(scenarios_dir, ticks=3)
    _deliver(node, 1, 3)  # follower 1 answered the reset frame already
    node.step(_reset_frame(sc, 3))
    link = node.links[1]
    assert 3 in link.history and 2 not in link.history  # the new run's sample kept, the old run's gone
    _deliver(node, 3, 3)
    _deliver(node, 1, 4)  # and follower 1 is on to the next tick
    assert node.ready_for(4)
    assert node._sample_for(link, 4, 0.01).seq == 3
    assert node._sample_for(node.links[3], 4, 0.01).seq == 3


def test_a_world_reset_forgets_the_bodies_of_the_old_run(scenarios_dir):
    """A body that the first frames after a reset do not show is not avoided where it was in the
    old run: it counts again once a frame of the new run shows it (as in `formation sim`)."""
    sc, node = _running_follower_2(scenarios_dir, ticks=3)
    k3 = node.body_index[3]
    assert node.seen[k3]
    bodies = [b if b.id != 3 else wire.Body(id=3, kind=wire.ROBOT, x=0.0, y=0.0, theta=0.0, valid=False)
              for b in _frame(sc, 0).bodies]
    node.step(wire.MocapFrame(version=V, seq=3, stamp=0.0, wall=time.time(), bodies=bodies))
    assert not node.seen[k3] and node.seen[node.body_index[1]]


def _leader(seq, v=0.1):
    """The leader state published at tick seq, valid at t_seq+1: driving along x at v."""
    t = (seq + 1) * 0.01
    return wire.LeaderState(version=V, sender=0, seq=seq, stamp=t, wall=time.time(), x=v * t, y=0.0, theta=0.0,
                            v=v, w=0.0, dx=v, dy=0.0, dtheta=0.0)


def _lag_after_skipping(sc, every: int) -> float:
    """Pinned follower 1 (real time) answering every ``every``-th frame while the leader publishes
    every tick: how far its estimate of x_L trails the leader at the end."""
    node = FollowerNode(sc, 1, lockstep=False)
    for name in ("0", "1", "2"):
        node.on_presence(name, True)
    for seq in range(400):
        if seq % every == 0:
            node.step(_frame(sc, seq))
        sample = _Sample(node.links[0].key, None)
        sample._bytes = wire.encode(_leader(seq))
        node.on_link(0, sample)
    return abs(float(node.state.est[0]) - 0.1 * node.est_valid_at)


def test_a_follower_that_skips_frames_moves_its_estimate_to_the_frame_time(scenarios_dir):
    # paper-formation: leader -> 1, 1-2, 2-3. The leader drives at 0.1 m/s along x.
    sc = load_scenario(scenarios_dir / "paper-formation.toml")
    every_frame = _lag_after_skipping(sc, 1)
    every_fifth = _lag_after_skipping(sc, 5)
    # Without the catch-up the estimate advances one tick per step while the leader moves five:
    # it trails by 57 mm at the end (measured), which the pinning term cannot close.
    assert every_frame < 1e-4
    assert every_fifth < 1e-3, every_fifth


def test_the_catch_up_is_bounded_and_leaves_a_stepped_tick_alone(scenarios_dir):
    sc = load_scenario(scenarios_dir / "paper-formation.toml")
    node = FollowerNode(sc, 2, lockstep=False)
    node.est_valid_at = 1.0
    node.state = node.state.__class__(est=node.state.est.copy(), rate=np.array([0.1, -0.2, 0.5]), gain=node.state.gain)
    est0 = node.state.est.copy()
    node._catch_up(1.004)  # under half a tick: the estimate is already at this frame's time
    assert (node.state.est == est0).all()
    node._catch_up(1.03)
    assert abs(node.state.est[0] - (est0[0] + 0.003)) < 1e-12 and abs(node.state.est[1] - (est0[1] - 0.006)) < 1e-12
    node.state = node.state.__class__(est=est0.copy(), rate=node.state.rate, gain=node.state.gain)
    node._catch_up(11.0)  # a follower frozen for 10 s moves by at most stale_after along its rates
    assert abs(node.state.est[0] - (est0[0] + 0.1 * node.stale_after)) < 1e-12
    assert abs(node.state.est[3] - est0[3]) == 0.0  # v, w are not rates of anything here


def test_a_tick_stepped_again_starts_from_the_estimate_for_that_time(scenarios_dir):
    """A world that repeats frame k's time t_k (not `formation mocap`, whose pause takes effect at
    a frame; a bridge might): the estimate (valid at t_k + dt) is a tick ahead, and is moved back."""
    sc = load_scenario(scenarios_dir / "paper-formation.toml")
    node = FollowerNode(sc, 2, lockstep=False)
    rate = np.array([0.1, -0.2, 0.5])
    node.state = node.state.__class__(est=node.state.est.copy(), rate=rate, gain=node.state.gain)
    est0 = node.state.est.copy()
    node.est_valid_at = 1.0
    node._catch_up(0.99)
    np.testing.assert_allclose(node.state.est[:3], est0[:3] - 0.01 * rate, atol=1e-12)
    node.state = node.state.__class__(est=est0.copy(), rate=rate, gain=node.state.gain)
    node._catch_up(-9.0)  # however far back, at most stale_after
    np.testing.assert_allclose(node.state.est[:2], est0[:2] - node.stale_after * rate[:2], atol=1e-12)


class _Session:
    """What apply_control needs of a zenoh session to drop and restore a link."""

    class _Sub:
        def undeclare(self):
            pass

    def declare_subscriber(self, key, callback):
        return self._Sub()


def test_a_restored_link_is_waited_for_from_the_tick_after_its_restore(scenarios_dir):
    """Lockstep: a link restored after tick 2 subscribes again after the peer published its sample
    of tick 2, so tick 3 does not wait for it (it waited 2 s, its timeout, at every restore); tick
    4 waits for the peer's sample of tick 3, as for any link."""
    sc, node = _running_follower_2(scenarios_dir, ticks=3)
    session = _Session()
    node.apply_control(wire.SetLink(version=V, peer=1, up=False), session)
    node.apply_control(wire.SetLink(version=V, peer=1, up=True), session)
    _deliver(node, 3, 2)
    assert node.ready_for(3)
    node.step(_frame(sc, 3))
    _deliver(node, 3, 3)
    assert not node.ready_for(4)  # follower 1's sample of tick 3 is waited for again
    _deliver(node, 1, 3)
    assert node.ready_for(4)


def test_a_sample_zenoh_delivers_after_a_link_is_dropped_is_not_kept(scenarios_dir):
    """zenoh hands over the samples it had queued even after undeclare() returned: they used to
    refill the history the drop had just cleared (so a link restored soon after looked fresh on a
    sample from before the drop). Once restored, samples are kept again."""
    sc, node = _running_follower_2(scenarios_dir, 3)

    class _Sub:
        def undeclare(self):
            pass

    class _Session:
        def declare_subscriber(self, key, callback):
            return _Sub()

    node.links[3].subscriber = _Sub()
    node.apply_control(wire.SetLink(version=V, peer=3, up=False), _Session())
    assert not node.links[3].up and not node.links[3].history
    _deliver(node, 3, 3)  # queued before the drop, delivered after it
    assert not node.links[3].history
    node.apply_control(wire.SetLink(version=V, peer=3, up=True), _Session())
    _deliver(node, 3, 4)
    assert list(node.links[3].history) == [4]


def test_a_follower_can_start_with_links_dropped(scenarios_dir):
    """A follower restarted during a drop_link fault starts with that link down (the launcher
    passes --link-down): a new process had every link up, so the link was dropped on one side."""
    from agents.follower import FollowerNode
    from deploy.scenario import load_scenario

    sc = load_scenario(scenarios_dir / "paper-formation.toml")  # leader -> 1, 1-2, 2-3
    node = FollowerNode(sc, 1, links_down=[2, 0])
    assert {p: link.up for p, link in node.links.items()} == {0: False, 2: False}
    assert {p: link.up for p, link in FollowerNode(sc, 2).links.items()} == {1: True, 3: True}
    with pytest.raises(ValueError, match=r"follower 1 has no link from 3 \(its links: \[0, 2\]\)"):
        FollowerNode(sc, 1, links_down=[3])


def test_a_flood_of_control_messages_leaves_the_newest_per_target_to_apply(scenarios_dir, caplog):
    """Every SetLink/SetFormation waited in a list for the control loop, which applies each one (a
    link's drop or restore undeclares or declares a subscription). 160k SetLinks toggling a link,
    put in 8 s with the dashboard's credential, kept a follower of a running fleet from sending a
    single command for the remaining 77 s of the run. Only the newest message per link and for the
    offset waits now, in order of arrival; the ones it replaced are counted and logged once."""
    import logging

    sc = load_scenario(scenarios_dir / "paper-formation.toml")
    node = FollowerNode(sc, 2)
    key = wire.ctl_robot_key(sc.spec.fleet, 2)

    def ctl(msg):
        sample = _Sample(key, None)
        sample._bytes = wire.encode(msg)
        node.on_ctl(sample)
    with caplog.at_level(logging.WARNING, logger="formation.follower"):
        for k in range(10_000):
            ctl(wire.SetLink(version=V, peer=1, up=k % 2 == 1))
            ctl(wire.SetFormation(version=V, xi_x=float(k), xi_y=0.0))
        ctl(wire.SetLink(version=V, peer=3, up=False))
        ctl(wire.SetLink(version=V, peer=1, up=False))
        for peer in range(100, 5_100):  # made-up peers, of no link: one slot for them all
            ctl(wire.SetLink(version=V, peer=peer, up=False))
    pending = list(node.pending_ctl.values())
    assert len(pending) == 4  # (every one of the 25,002 before)
    assert pending == [wire.SetFormation(version=V, xi_x=9999.0, xi_y=0.0),
                       wire.SetLink(version=V, peer=3, up=False),
                       wire.SetLink(version=V, peer=1, up=False),
                       wire.SetLink(version=V, peer=5_099, up=False)]
    assert node.ctl_superseded == 2 * 10_000 - 1 + 4_999
    assert sum("control messages come faster" in r.getMessage() for r in caplog.records) == 1
    for msg in pending:
        node.apply_control(msg, _Session())
    assert not node.links[1].up and not node.links[3].up and node.xi.tolist() == [9999.0, 0.0]


def test_a_frame_of_another_period_than_the_worlds_is_dropped(scenarios_dir, monkeypatch):
    """A robot steps its law by the frames' dt. One forged frame of dt 10 s (valid on the wire: a
    world at 0.1 Hz), numbered as the next of a running paper-avoidance fleet every 0.5 s, made
    followers step their observers 10 s, publish rates beyond the wire's (their neighbours dropped
    11 s of their estimates) and the fleet collide (5 ticks, 0.072 m). A frame whose dt is not the
    world's is now dropped and counted, before its seq is taken (the real frame of that number is
    kept); after wire.RESTART_AFTER_S without frames, a world at another rate is taken."""
    from agents.leader import LeaderNode

    clock = [1000.0]
    monkeypatch.setattr(wire.time, "monotonic", lambda: clock[0])
    sc = load_scenario(scenarios_dir / "paper-avoidance.toml")
    key = wire.frame_key(sc.spec.fleet)
    for node, inbox in ((n := FollowerNode(sc, 2), n.frame_inbox), (n := LeaderNode(sc), n.inbox)):
        def deliver(seq, dt):
            sample = _Sample(key, None)
            sample._bytes = wire.encode(wire.MocapFrame(version=V, seq=seq, stamp=seq * 0.01, wall=0.0, bodies=[], dt=dt))
            node.on_frame(sample)
            clock[0] += 0.01
        for seq in range(5):
            deliver(seq, 0.01)
        deliver(5, 10.0)  # forged
        assert node.frame.seq == 4 and inbox.rejected == {"invalid": 1}
        deliver(5, 0.01)  # the world's frame 5
        assert node.frame.seq == 5 and node.frame.dt == 0.01
        clock[0] += wire.RESTART_AFTER_S
        deliver(6, 0.02)  # the world came back at 50 Hz
        assert node.frame.seq == 6 and node.frame.dt == 0.02 and inbox.total_rejected == 1


def _estimate_at(sender, seq, x, dx):
    return wire.Estimate(version=V, sender=sender, seq=seq, stamp=(seq + 1) * 0.01, wall=time.time(), x=x, y=0.0,
                         theta=0.0, v=0.1, w=0.0, dx=dx, dy=0.0, dtheta=0.0)


def test_a_lockstep_follower_restarted_into_a_running_world_waits_for_its_peers_and_starts_from_them(scenarios_dir):
    """Follower 2 (re)started while the world held at tick 200: its peers answered tick 199 before
    it was up, so it waits for their samples of tick 200 (valid at t = 2.01 s) and takes the mean
    of them, moved back to 2.00 s along their rates. Before, it heard none in lockstep and started
    from the scenario's initial estimate."""
    sc = load_scenario(scenarios_dir / "paper-formation.toml")  # chain: leader -> 1, 1-2, 2-3
    node = FollowerNode(sc, 2, lockstep=True)
    for name in ("0", "1", "2", "3"):
        node.on_presence(name, True)
    frame = _frame(sc, 200)
    node.check_reset(frame)
    assert node.ready_for(200)  # nothing stepped: no tick before to wait for
    assert not node.heard_to_join(frame)
    for peer, x in ((1, 1.0), (3, 3.0)):
        sample = _Sample(node.links[peer].key, None)
        sample._bytes = wire.encode(_estimate_at(peer, 200, x, dx=0.5))
        node.on_link(peer, sample)
        assert node.heard_to_join(frame) == (peer == 3)
    node.step(frame)
    # the estimate it steps from is the peers' mean at t = 2.00 s (2.0 - 0.01 * 0.5); stepped by dt
    # with no sample of a tick before (dead-reckoning along that rate)
    assert node.state.est[0] == pytest.approx(2.0 - 0.005 + 0.01 * 0.5)
    assert node.state.est[3] == pytest.approx(0.1)
    assert node.heard_to_join(_frame(sc, 201))  # started: never again


def test_a_lockstep_follower_restarted_with_a_neighbour_neither_waits_for_it_nor_starts_from_it(scenarios_dir):
    """Followers 2 and 3 restarted on the same held tick: each waited for the other's sample of
    it, which neither sends before its own first step, until the lockstep timeout. Told by the
    launcher (``joining_with``), 2 waits for follower 1 only and starts from it alone, even if
    a quick 3 has already sent its sample of the tick."""
    sc = load_scenario(scenarios_dir / "paper-formation.toml")  # chain: leader -> 1, 1-2, 2-3
    node = FollowerNode(sc, 2, lockstep=True, joining_with=[3])
    for name in ("0", "1", "2", "3"):
        node.on_presence(name, True)
    frame = _frame(sc, 200)
    node.check_reset(frame)
    assert not node.heard_to_join(frame)
    sample = _Sample(node.links[1].key, None)
    sample._bytes = wire.encode(_estimate_at(1, 200, 1.0, dx=0.5))
    node.on_link(1, sample)
    assert node.heard_to_join(frame)
    sample = _Sample(node.links[3].key, None)
    sample._bytes = wire.encode(_estimate_at(3, 200, 3.0, dx=0.5))
    node.on_link(3, sample)
    node.step(frame)
    assert node.state.est[0] == pytest.approx(1.0 - 0.005 + 0.01 * 0.5)  # follower 1's alone
    with pytest.raises(ValueError, match="has no neighbour 1"):
        FollowerNode(sc, 3, lockstep=True, joining_with=[1])


def _lockstep_follower_2(scenarios_dir):
    """paper-formation (chain: leader -> 1, 1-2, 2-3) and a lockstep follower 2 that sees every token."""
    sc = load_scenario(scenarios_dir / "paper-formation.toml")
    node = FollowerNode(sc, 2, lockstep=True)
    for name in ("0", "1", "2", "3"):
        node.on_presence(name, True)
    return sc, node


def test_a_restarted_peers_sample_of_its_first_tick_is_waited_for_even_if_the_next_frame_comes_first(scenarios_dir):
    """Follower 3 restarted while frame 4 was the newest: it steps frame 5, its first. Follower 2
    stopped waiting for it only when its first sample came, so a frame 6 that came before that
    sample was stepped without it, on some runs and not others (two lockstep runs with two
    neighbours restarted together differed by 1.3e-4 in a command, in CI)."""
    sc, node = _lockstep_follower_2(scenarios_dir)
    for seq in range(5):
        node.step(_frame(sc, seq))
        _deliver(node, 1, seq)
        if seq < 3:
            _deliver(node, 3, seq)
        if seq == 3:
            node.on_presence("3", False)  # killed after its sample of tick 2
    node.on_presence("3", True)  # back, the newest frame stepped being 4
    assert node.ready_for(5) and node.links[3].joining  # it has no sample of tick 4
    node.step(_frame(sc, 5))
    _deliver(node, 1, 5)
    assert not node.links[3].joining and not node.ready_for(6)  # its sample of tick 5 is waited for
    _deliver(node, 3, 5)
    assert node.ready_for(6)


def test_lockstep_takes_a_killed_peers_sample_of_the_tick_before_whether_or_not_its_token_is_seen_gone(scenarios_dir):
    """Follower 3 published its sample of tick 3 and was killed before tick 4: whether tick 4 took
    that sample depended on whether follower 2 had already seen its token go (a race with the
    world's release). In lockstep the sample of the tick before counts either way."""
    runs = []
    for token_seen_gone in (False, True):
        sc, node = _lockstep_follower_2(scenarios_dir)
        for seq in range(4):
            node.step(_frame(sc, seq))
            _deliver(node, 1, seq)
            _deliver(node, 3, seq)
        if token_seen_gone:
            node.on_presence("3", False)
        assert node._sample_for(node.links[3], 4, 0.04) is not None
        node.step(_frame(sc, 4))
        runs.append(node.state.est.copy())
    assert np.array_equal(runs[0], runs[1])


def test_a_follower_at_a_runs_first_tick_does_not_wait_to_join(scenarios_dir):
    sc = load_scenario(scenarios_dir / "paper-formation.toml")
    node = FollowerNode(sc, 2, lockstep=True)
    for name in ("0", "1", "2", "3"):
        node.on_presence(name, True)
    frame = _frame(sc, 0)
    assert node.heard_to_join(frame)
    reset = wire.MocapFrame(version=V, seq=500, stamp=0.0, wall=time.time(), bodies=frame.bodies)  # after a reset
    assert node.heard_to_join(reset)


def test_a_lockstep_follower_at_a_runs_first_tick_starts_from_the_scenarios_estimate(scenarios_dir):
    """At tick 0 a quick peer's sample of tick 0 (here the leader's) may come before the follower
    steps it; in lockstep it was taken as a joining follower's first estimate (the lockstep run
    then differed from `formation sim` at tick 0, and from one run to the next: a CI failure)."""
    sc = load_scenario(scenarios_dir / "paper-formation.toml")
    node = FollowerNode(sc, 1, lockstep=True)  # pinned
    for name in ("0", "1", "2", "3"):
        node.on_presence(name, True)
    sample = _Sample(node.links[0].key, None)
    sample._bytes = wire.encode(wire.LeaderState(version=V, sender=0, seq=0, stamp=0.01, wall=time.time(), x=5.0,
                                                 y=5.0, theta=1.0, v=0.5, w=0.1, dx=0.1, dy=0.2, dtheta=0.1))
    node.on_link(0, sample)
    init = node.state.est.copy()
    node.step(_frame(sc, 0))
    np.testing.assert_array_equal(init, sc.initial_estimates[0])
    assert abs(node.state.est[0] - init[0]) < 0.1  # stepped from the scenario's estimate, not from x = 5


# -- lossy links (a lossy_link fault: SetLink.loss) ------------------------------------------------
def test_each_sample_is_lost_with_the_links_loss_the_same_ones_every_time():
    from agents.core.loss import sample_lost

    stamps = [(k + 1) * 0.01 for k in range(20_000)]  # (an estimate's: valid at the next tick)
    for loss in (0.1, 0.5, 0.9):
        lost = [sample_lost(loss, 3, 2, 1, t) for t in stamps]
        assert abs(np.mean(lost) - loss) < 0.015
        assert lost == [sample_lost(loss, 3, 2, 1, t) for t in stamps]  # a function of its arguments
    # another seed, receiver or peer: other samples (independent), at the same rate
    base = np.array([sample_lost(0.5, 3, 2, 1, t) for t in stamps])
    for other in ((4, 2, 1), (3, 1, 2), (3, 2, 0)):
        again = np.array([sample_lost(0.5, *other, t) for t in stamps])
        assert abs(np.mean(base == again) - 0.5) < 0.015
    assert all(sample_lost(1.0, 0, 1, 2, t) for t in stamps[:1000])
    assert not any(sample_lost(0.0, 0, 1, 2, t) for t in stamps[:1000])


def test_a_lockstep_follower_leaves_a_lossy_links_lost_samples_out_and_waits_for_them_as_for_any(scenarios_dir):
    """Follower 2 with its link from 1 at loss 0.4: at tick k the link counts only if the
    sample of tick k-1 is not lost (sample_lost of seed, 2, 1 and its stamp); lost or not, the
    sample is waited for, so a run is the same every time; telemetry shows the link "lossy"."""
    from agents.core.loss import sample_lost

    sc, node = _running_follower_2(scenarios_dir, ticks=3)
    node.apply_control(wire.SetLink(version=V, peer=1, up=True, loss=0.4, seed=7), _Session())
    link = node.links[1]
    used, lost = [], 0
    for seq in range(3, 403):
        got = node._sample_for(link, seq, seq * 0.01)
        used.append(got is not None)
        stamp = link.history[seq - 1][0].stamp
        lost += sample_lost(0.4, 7, 2, 1, stamp)
        assert (got is None) == sample_lost(0.4, 7, 2, 1, stamp)
        node.step(_frame(sc, seq))
        _deliver(node, 3, seq)
        assert not node.ready_for(seq + 1)  # the sample of a lossy link is waited for, lost or not
        _deliver(node, 1, seq)
        assert node.ready_for(seq + 1)
    assert 0.3 < 1 - np.mean(used) < 0.5
    assert link.lost >= lost  # (step counted each lost tick once more: _sample_for is called there too)
    assert [h.state for h in node.link_health(4.0)] == ["lossy", "fresh"]
    node.apply_control(wire.SetLink(version=V, peer=1, up=True), _Session())  # restored: nothing lost
    assert link.loss == 0.0 and [h.state for h in node.link_health(4.0)] == ["fresh", "fresh"]
    assert node._sample_for(link, 403, 4.03) is not None


def test_a_real_time_follower_takes_the_newest_sample_a_lossy_link_did_not_lose(scenarios_dir):
    from agents.core.loss import sample_lost

    sc = load_scenario(scenarios_dir / "paper-formation.toml")
    node = FollowerNode(sc, 2, links_lossy={1: (0.5, 11)})
    for name in ("0", "1", "2", "3"):
        node.on_presence(name, True)
    link = node.links[1]
    for seq in range(40):
        _deliver(node, 1, seq)
        got = node._sample_for(link, seq + 1, (seq + 1) * 0.01)
        kept = [s for s, (m, _) in link.history.items() if not sample_lost(0.5, 11, 2, 1, m.stamp)]
        assert (got is None and not kept) or got.seq == kept[-1]
    assert link.lost > 0 and link.loss == 0.5


def test_a_follower_started_with_a_lossy_link_and_its_option(scenarios_dir):
    import argparse

    from agents.follower import _link_loss

    sc = load_scenario(scenarios_dir / "paper-formation.toml")  # leader -> 1, 1-2, 2-3
    node = FollowerNode(sc, 1, links_lossy={0: (0.25, 3)})
    assert (node.links[0].loss, node.links[0].loss_seed, node.links[2].loss) == (0.25, 3, 0.0)
    with pytest.raises(ValueError, match=r"follower 1 has no link from 3"):
        FollowerNode(sc, 1, links_lossy={3: (0.5, 0)})
    assert _link_loss("0:0.25:3") == (0, 0.25, 3)
    for bad in ("0:0.25", "a:0.2:1", "1:1.5:0", "1:0.5:-1"):
        with pytest.raises(argparse.ArgumentTypeError):
            _link_loss(bad)


def test_telemetry_names_the_process_that_sent_it(scenarios_dir):
    """Each process draws its own boot id and sends it with every telemetry (the fault report
    tells a follower started again by it: deploy.faults.counter_growth)."""
    sc, node = _running_follower_2(scenarios_dir, ticks=3)
    _, _, tel = node.step(_frame(sc, 3))
    again = FollowerNode(sc, 2, lockstep=True)
    assert tel.boot == node.boot > 0 and again.boot > 0 and again.boot != node.boot
    assert msgspec.msgpack.decode(wire.encode(tel), type=wire.Telemetry).boot == node.boot


def test_below_4_hz_a_neighbour_that_answered_first_still_counts(scenarios_dir):
    """Real time, a world at 2 Hz: neighbour 1 has answered frame k before this follower steps it,
    so its newest sample is valid at t_k + 0.5 s, beyond the 0.25 s a sample may be off t_k; its
    sample of tick k - 1, valid at t_k, is the one to take. The link read stale (weight 0) at
    every tick the neighbour was first."""
    sc = load_scenario(scenarios_dir / "paper-formation.toml")
    node = FollowerNode(sc, 2)
    for name in ("0", "1", "2", "3"):
        node.on_presence(name, True)

    def deliver(peer, seq, stamp):
        sample = _Sample(node.links[peer].key, None)
        sample._bytes = wire.encode(wire.Estimate(version=V, sender=peer, seq=seq, stamp=stamp, wall=time.time(),
                                                  x=float(seq), y=0.0, theta=0.0, v=0.0, w=0.0, dx=0.0, dy=0.0,
                                                  dtheta=0.0))
        node.on_link(peer, sample)

    t_k = 5.0
    deliver(1, 9, t_k)  # its sample of tick k - 1 (valid at t_k)
    deliver(1, 10, t_k + 0.5)  # and of tick k, already
    deliver(3, 8, t_k - 0.5)  # neighbour 3 has not answered tick k - 1 yet: its newest is 0.5 s old
    assert node._sample_for(node.links[1], 10, t_k).seq == 9
    assert node._sample_for(node.links[3], 10, t_k) is None
    health = {h.peer: (h.state, h.age) for h in node.link_health(t_k)}
    assert health[1] == ("fresh", 0.0) and health[3] == ("stale", 0.5)
    deliver(1, 11, t_k + 1.0)  # (a sample too far ahead with none near t_k: stale)
    assert node._sample_for(node.links[1], 10, t_k + 0.3).seq == 10 and node._sample_for(node.links[1], 10, 4.0) is None


def test_the_frame_watchdog_counts_in_the_worlds_period_from_its_first_frame(scenarios_dir, monkeypatch):
    """A world at 10 Hz, its frames on time: no "no-frames" between them, the first ones included
    (the period began at 10 ms, and the first frames of a world slower than 100 Hz each got one
    or two); a silence of more than 3 periods gets one."""
    sc = load_scenario(scenarios_dir / "paper-formation.toml")
    node = FollowerNode(sc, 2)
    clock = [100.0]
    monkeypatch.setattr(time, "monotonic", lambda: clock[0])
    sent = []
    pub = type("Pub", (), {"put": lambda self, payload: sent.append(payload)})()
    bodies = [wire.Body(id=b, kind=wire.ROBOT, x=float(b), y=0.0, theta=0.0, valid=True) for b in sc.body_ids]
    for k in range(4):
        sample = _Sample(wire.frame_key(sc.spec.fleet), None)
        sample._bytes = wire.encode(wire.MocapFrame(version=V, seq=k, stamp=k * 0.1, wall=time.time(), bodies=bodies,
                                                    dt=0.1))
        node.on_frame(sample)
        for _ in range(2):
            clock[0] += 0.05
            node._frame_watchdog(pub, k)
    assert sent == []
    clock[0] += 0.3
    node._frame_watchdog(pub, 3)
    assert [msgspec.msgpack.decode(p, type=wire.Telemetry).watchdog for p in sent] == ["no-frames"]


def test_a_world_started_again_leaves_none_of_the_old_worlds_samples(scenarios_dir, monkeypatch):
    """Lockstep, the mocap process started again (its frames number from 0, taken after 2 s
    without a frame): the old world's samples, of seqs this world reaches later, are gone, and
    which ticks are waited for starts again. They stayed: the next tick did not wait for its
    peers' samples (an old one of higher seq stood for them), and once this world's seqs got
    there a killed peer's old sample was taken as fresh."""
    sc, node = _running_follower_2(scenarios_dir, ticks=30)
    node.on_presence("3", False)  # peer 3 is killed with the old world
    later, later_mono = time.time() + 3.0, time.monotonic() + 3.0
    monkeypatch.setattr(time, "time", lambda: later)
    monkeypatch.setattr(time, "monotonic", lambda: later_mono)
    _deliver(node, 1, 0)  # a quicker peer has answered the new world's first frame already
    node.step(_frame(sc, 0))
    assert list(node.links[1].history) == [0] and not node.links[3].history
    assert node.ready_for(1) and node._sample_for(node.links[1], 1, 0.01).seq == 0  # (peer 1's of tick 0 came)
    node.step(_frame(sc, 1))
    assert not node.ready_for(2)  # now it waits for peer 1's sample of tick 1
    _deliver(node, 1, 1)
    assert node.ready_for(2)
    for seq in range(2, 24):
        node.step(_frame(sc, seq))
        _deliver(node, 1, seq)
    assert node._sample_for(node.links[3], 23, 0.23) is None  # no old sample of dead peer 3


def test_a_frame_that_reaches_the_lock_after_a_later_one_is_not_taken_as_the_newest(scenarios_dir, monkeypatch):
    """zenoh may call the frame subscriber on several threads: frames 5 and 6, taken in order by
    the inbox, can reach the node's lock 6 first; 5 then stood as the newest frame, and stepping
    it after 6 read as a world reset. A lower seq is a world started again only after 2 s
    without a frame (wire.supersedes); the leader takes frames by the same rule."""
    sc = load_scenario(scenarios_dir / "paper-formation.toml")
    node = FollowerNode(sc, 2)
    key = wire.frame_key(sc.spec.fleet)
    payloads = {seq: wire.encode(_frame(sc, seq)) for seq in (5, 6)}
    taken = {p: node.frame_period.accept(node.frame_inbox, key, p) for p in payloads.values()}  # (in order)
    assert all(taken.values())
    monkeypatch.setattr(node.frame_period, "accept", lambda inbox, k, payload: taken[payload])
    for seq in (6, 5):  # (their callbacks reach the lock the other way round)
        sample = _Sample(key, None)
        sample._bytes = payloads[seq]
        node.on_frame(sample)
    assert node.frame.seq == 6
    newest = _frame(sc, 6)
    assert not wire.supersedes(_frame(sc, 5), newest, 100.0, 101.9)
    assert wire.supersedes(_frame(sc, 0), newest, 100.0, 102.0) and wire.supersedes(_frame(sc, 7), newest, 100.0, 100.0)
