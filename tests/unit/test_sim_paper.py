"""The paper's scenarios in the in-process simulator, at dt = 10 ms (issue: core, section 6)."""

import numpy as np
import pytest

from deploy.scenario import load_scenario
from mocap_sim.sim import random_initial_poses, simulate


@pytest.fixture(scope="module")
def formation(scenarios_dir):
    return load_scenario(scenarios_dir / "paper-formation.toml")


@pytest.fixture(scope="module")
def avoidance(scenarios_dir):
    return load_scenario(scenarios_dir / "paper-avoidance.toml")


def test_paper_formation_figures(formation):
    m = simulate(formation, dt=0.01).metrics()
    assert m["observer_settle_time_s"] is not None and m["observer_settle_time_s"] <= 1.5
    assert m["settle_time_s"] is not None and m["settle_time_s"] <= 11.0
    assert m["collisions"] == 0
    assert m["dt_s"] == 0.01 and m["duration_s"] == 40.0
    assert m["diverged_at_s"] is None


def test_a_run_that_blows_up_says_when(scenarios_dir):
    """(A user's trial) the literal explicit observer with dt * gamma = 3 goes to NaN at some
    time, and the run read "collisions 0 ticks, final E nan", its min distance that of the time before:
    nothing said it had diverged. metrics.json says from when (and `formation sim` on stderr)."""
    from deploy.overrides import set_arg

    sc = load_scenario(scenarios_dir / "paper-formation.toml",
                       [set_arg("observer.gamma=[300,300,300]"), set_arg("observer.discretisation=explicit")])
    res = simulate(sc, dt=0.01, duration=20.0, quiet=True)  # (as `formation sim`: no numpy warnings)
    m = res.metrics()
    at = m["diverged_at_s"]
    assert at is not None and 0 < at < 20, m
    k = int(np.searchsorted(res.t, at))
    bad = ~np.isfinite(res.E[:, 0]) | ~np.isfinite(res.min_distance[:, 0]) | ~np.isfinite(res.observer_error[:, 0])
    assert bad[k] and not bad[:k].any()
    assert not np.isfinite(m["final_E"])


def test_diverged_at_is_the_first_time_any_series_is_not_finite():
    from mocap_sim.metrics import diverged_at

    t = np.arange(5) * 0.5
    assert diverged_at(t, np.ones(5), np.ones(5)) is None
    assert diverged_at(t, np.array([1, 1, np.inf, 1, np.nan]), np.array([1, np.nan, 1, 1, 1])) == 0.5


@pytest.mark.parametrize("name,duration", [("paper-avoidance", 80.0), ("paper-experiment", 100.0)])
@pytest.mark.parametrize("gain", ["static", "dynamic"])
def test_avoidance_scenarios_settle_without_collision(scenarios_dir, name, duration, gain):
    sc = load_scenario(scenarios_dir / f"{name}.toml")
    assert sc.spec.duration_s == duration
    m = simulate(sc, gain=gain, dt=0.01).metrics()
    assert m["collisions"] == 0, m
    assert m["min_distance_m"] > sc.spec.apf.r
    assert m["settle_time_s"] is not None and m["settle_time_s"] < duration, m


@pytest.mark.slow
@pytest.mark.parametrize("gain", ["static", "dynamic"])
def test_batch_of_200_random_starts_has_no_collision(avoidance, gain):
    poses = random_initial_poses(avoidance, 200, seed=0)
    assert np.all(poses[:, 1:, 0] < 0)  # every follower starts in the left half
    res = simulate(avoidance, initial_poses=poses, gain=gain, record=False)
    assert res.n_instances == 200
    worst = int(np.argmin(res.min_distance.min(axis=0)))
    assert res.collisions.sum() == 0, f"instance {worst}: min distance {res.min_distance[:, worst].min():.3f}"


def test_batch_equals_single_runs(avoidance):
    poses = random_initial_poses(avoidance, 3, seed=5)
    seeds = [11, 12, 13]
    batch = simulate(avoidance, initial_poses=poses, seeds=seeds, duration=8.0)
    for m in range(3):
        one = simulate(avoidance, initial_poses=poses[m:m + 1], seeds=[seeds[m]], duration=8.0)
        assert np.array_equal(batch.E[:, m], one.E[:, 0])
        assert np.array_equal(batch.trajectory.poses[:, m], one.trajectory.poses[:, 0])
        assert batch.metrics(m)["settle_time_s"] == one.metrics()["settle_time_s"]


def test_batch_equals_single_runs_with_mocap_noise(scenarios_dir):
    sc = load_scenario(scenarios_dir / "paper-experiment.toml")  # has pose noise
    assert sc.spec.mocap.noise_xy_m > 0
    poses = np.repeat(sc.initial_poses[None], 2, axis=0)
    poses[1, 1, 1] += 0.1
    batch = simulate(sc, initial_poses=poses, seeds=[3, 4], duration=6.0)
    for m in range(2):
        one = simulate(sc, initial_poses=poses[m:m + 1], seeds=[3 + m], duration=6.0)
        assert np.array_equal(batch.trajectory.poses[:, m], one.trajectory.poses[:, 0])
    assert not np.array_equal(batch.trajectory.poses[:, 0, 2], batch.trajectory.poses[:, 1, 2])


def test_blind_leader_stops_in_the_simulator_as_in_its_process(scenarios_dir):
    """With heavy mocap dropout the leader (like agents.leader) commands zero while its own pose is
    older than the pose timeout, and the reference otherwise."""
    import msgspec

    from deploy.scenario import Scenario

    base = load_scenario(scenarios_dir / "paper-avoidance.toml")
    sc = Scenario(msgspec.structs.replace(base.spec, mocap=msgspec.structs.replace(base.spec.mocap, dropout=0.6)))
    res = simulate(sc, duration=5.0)
    v_leader = res.trajectory.cmd[:, 0, 0, 0]
    assert (v_leader == 0.0).any() and (v_leader == 0.1).any()
    assert set(np.unique(v_leader)) <= {0.0, 0.1}
    # exactly when: the leader's pose is older than pose_timeout_frames whole frames (an age of
    # exactly that many frames does not stop it, as in agents.leader), or was never seen. The
    # frames' dropouts depend only on the seed, so a world with the same seed redraws them.
    from mocap_sim.world import MocapModel, World

    world = World(sc.initial_poses[None], sc.obstacle_positions, MocapModel(dropout=0.6), [sc.spec.mocap.seed])
    frames = sc.spec.controller.pose_timeout_frames
    last_seen, expect_stop = None, []
    for k in range(len(v_leader)):
        if world.frame()[1][0, 0]:
            last_seen = k
        expect_stop.append(last_seen is None or k - last_seen > frames)
        world.step(0.01)
    assert np.array_equal(v_leader == 0.0, np.array(expect_stop))


def test_a_frame_asked_for_again_within_a_tick_is_the_same_frame():
    """A paused world publishes frames without stepping: they repeat the tick's frame, and the
    latency still counts ticks of the world (2 here), not frames asked for."""
    from mocap_sim.world import MocapModel, World

    poses = np.array([[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]])
    world = World(poses, np.zeros((0, 2)), MocapModel(noise_xy=0.01, latency_frames=2, dropout=0.2), [3])
    world.apply(np.array([[1.0, 0.0]]), np.zeros((1, 2)))
    seen_x = []
    for tick in range(6):
        first, valid = world.frame()
        for _ in range(3):  # paused frames of this tick
            again, valid_again = world.frame()
            assert np.array_equal(again, first) and np.array_equal(valid_again, valid)
        seen_x.append(float(first[0, 0, 0]))
        world.step(0.1)
    # robot 0 drives at 1 m/s: frame k shows it at about 0.1 (k - 2) (0 until the latency fills)
    assert np.allclose(seen_x, [0.0, 0.0, 0.0, 0.1, 0.2, 0.3], atol=0.05)


def test_a_leader_blind_most_of_the_time_is_estimated_as_the_stopped_leader_it_is(scenarios_dir):
    """With 95 % mocap dropout the leader is blind (stopped) 80 % of the ticks; what it publishes
    then stands still, so the followers' speed estimates follow what it does (means of 0.015 m/s
    and 0.022 rad/s, measured), not its reference (0.1 m/s and 0.3 rad/s, where they sat exactly
    when it published the reference's)."""
    import msgspec

    from deploy.scenario import Scenario

    base = load_scenario(scenarios_dir / "paper-avoidance.toml")
    sc = Scenario(msgspec.structs.replace(base.spec, mocap=msgspec.structs.replace(base.spec.mocap, dropout=0.95)))
    res = simulate(sc, duration=10.0)
    applied = res.trajectory.cmd[500:, 0, 0]  # the leader's (v, w) over the last 5 s
    assert (applied[:, 0] == 0.0).mean() > 0.6
    for c, ref in ((0, 0.1), (1, 0.3)):  # v_hat, w_hat of every follower
        est = res.trajectory.est[500:, 0, :, 3 + c].mean(axis=0)
        assert np.all(est < ref / 3) and applied[:, c].max() == ref, (c, est)


@pytest.mark.parametrize("n,graph", [(10, "grid"), (6, "complete")])
def test_batch_equals_single_runs_where_followers_have_three_or_more_neighbours(n, graph):
    """(From a user's trial) on a graph where a follower sums 3 or more neighbours' estimates,
    einsum added them in another order for a run alone than for the same instance in a batch: the
    last bit differed by tick 149 of a 10-follower grid, and `formation sim --batch` warned that
    its closest call alone differs (agents.core._np.k_not_inner; its layouts, the APF's body sums
    included, in tests/unit/test_fast_paths.py)."""
    from deploy.generate import grid_scenario_toml
    from deploy.scenario import parse_scenario

    sc = parse_scenario(grid_scenario_toml(n, graph=graph, duration_s=4.0), "<generated>")  # (its [randomize] box)
    poses = random_initial_poses(sc, 3, seed=0)
    batch = simulate(sc, initial_poses=poses, seeds=[0, 1, 2], duration=4.0)
    for m in range(3):
        one = simulate(sc, initial_poses=poses[m:m + 1], seeds=[m], duration=4.0)
        assert np.array_equal(batch.E[:, m], one.E[:, 0]), np.flatnonzero(batch.E[:, m] != one.E[:, 0])[:1]
        assert np.array_equal(batch.trajectory.poses[:, m], one.trajectory.poses[:, 0])
        assert np.array_equal(batch.observer_error[:, m], one.observer_error[:, 0])
