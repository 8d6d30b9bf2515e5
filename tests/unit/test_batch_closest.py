"""Every instance of a batch gets the closest pair and time its report would give (batch.json's
`closest_pair`, `closest_at_s`), tracked while the batch runs, without keeping its trajectory."""

import numpy as np
import pytest

from deploy.scenario import load_scenario
from mocap_sim import metrics
from mocap_sim.report import RunData, run_from_sim
from mocap_sim.sim import random_initial_poses, simulate


def test_every_instance_of_a_batch_has_the_closest_pair_of_its_run_alone(scenarios_dir):
    sc = load_scenario(scenarios_dir / "paper-avoidance.toml")
    poses = random_initial_poses(sc, 6, seed=3)
    seeds = [21 + m for m in range(6)]
    batch = simulate(sc, initial_poses=poses, seeds=seeds, duration=20.0, record=False)
    assert batch.trajectory is None
    assert len(set(batch.closest_tick // 512)) > 1  # closest calls in different blocks of ticks (BLOCK)
    for m in range(6):
        alone = run_from_sim(simulate(sc, initial_poses=poses[m:m + 1], seeds=[seeds[m]], duration=20.0, record=True))
        label, t, _ = alone.closest_pair()  # the report's own search, over the whole trajectory
        got = batch.metrics(m)
        assert (got["closest_pair"], got["closest_at_s"]) == (label, round(t, 6)), m
        assert alone.metrics["closest_pair"] == label and alone.metrics["closest_at_s"] == round(t, 6)


def _run(poses, obstacles):
    n_ticks = poses.shape[0]
    n = poses.shape[1] - 1
    return RunData(name="x", t=np.arange(n_ticks) * 0.1, poses=poses, cmd=np.zeros(poses.shape[:2] + (2,)),
                   est=np.zeros((n_ticks, n, 5)), gain_min=np.zeros((n_ticks, n)), gain_max=np.zeros((n_ticks, n)),
                   leader_ref=np.zeros((n_ticks, 2)), obstacles=obstacles, obstacle_ids=[100, 101],
                   xi=np.zeros((n, 2)), r=0.1, R=0.5, metrics={})


@pytest.mark.parametrize("n_robots", [4, 14])  # both ways metrics.min_distance goes
def test_closest_in_block_and_pair_are_the_reports_closest_tick_also_with_nans(rng, n_robots):
    n_ticks, m_inst = 9, 6
    poses = rng.uniform(-2, 2, (n_ticks, m_inst, n_robots, 3))
    poses[2, 0, 1] = poses[2, 0, 3]  # distance 0 at two ticks: the first one's pair
    poses[5, 0, 2] = poses[5, 0, 1]
    poses[4:, 1, 2, :2] = np.nan  # a blown-up robot: the other pairs of those ticks still count
    poses[3, 2, 0, 0] = np.inf
    poses[:, 3, :, :2] = np.nan  # no distance at all
    poses[6, 4] = poses[6, 4, [0, 0, *range(2, n_robots)]]  # robots 0 and 1 coincide, pair 0
    obstacles = rng.uniform(-2, 2, (2, 2))
    dist = metrics.min_distance(poses[..., :2], obstacles)
    d, k = metrics.closest_in_block(dist, poses[..., :2], obstacles)
    j = metrics.closest_pair_at(poses[np.maximum(k, 0), np.arange(m_inst), :, :2], obstacles)
    labels = metrics.pair_labels(list(range(n_robots)), [100, 101])
    for m in range(m_inst):
        found = _run(poses[:, m], obstacles)._closest_tick()
        if found is None:
            assert (d[m], k[m]) == (np.inf, -1) and j[m] == -1, m
        else:
            assert (labels[j[m]], k[m], d[m]) == found, m
    assert k[0] == 2 and k[4] == 6 and j[4] == 0 and k[3] == -1
