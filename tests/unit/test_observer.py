import numpy as np

from agents.core.graph import make_graph
from agents.core.observer import ObserverParams, leader_rates, observer_step


def _run(implicit: bool, steps: int = 1500, dt: float = 0.01):
    """Three followers on a chain observe a leader with constant v, w; returns the error history."""
    g = make_graph(3, [(1, 2), (2, 3)], [1])
    params = ObserverParams(gamma=(4, 4, 4), kappa_v=1.5, kappa_w=1.5, sigma_v=2, sigma_w=2, implicit=implicit)
    est = np.array([[1, 0.2, 0.2, 0.3, 0.2], [0.8, 0.4, 0.8, 0.3, 0.2], [0.9, 0.3, 0.4, 0.3, 0.2]], float)
    rate = np.zeros((3, 3))
    leader = np.array([2.0, 0.0, 0.6, 0.6, 0.5])
    errors = []
    for _ in range(steps):
        lr = leader_rates(leader)
        est, rate = observer_step(est, rate, est[None], rate[None], g.adjacency, leader, lr, g.pinning, params, dt)
        # exact leader motion on its arc
        th = leader[2]
        leader = leader.copy()
        leader[0] += leader[3] / leader[4] * (np.sin(th + leader[4] * dt) - np.sin(th))
        leader[1] -= leader[3] / leader[4] * (np.cos(th + leader[4] * dt) - np.cos(th))
        leader[2] = np.pi - np.mod(np.pi - (th + leader[4] * dt), 2 * np.pi)
        d = est - leader
        d[:, 2] = np.pi - np.mod(np.pi - d[:, 2], 2 * np.pi)
        errors.append(np.abs(d).max(axis=0))
    return np.array(errors)


def test_implicit_velocity_observer_settles_without_chattering():
    err = _run(implicit=True)
    assert err[-500:, 3:].max() < 1e-9  # v, w estimates exactly on the leader's constant inputs
    assert err[-500:, :3].max() < 0.02  # positions track within the one-tick consensus lag


def test_explicit_sign_term_chatters():
    err = _run(implicit=False)
    tail = err[-500:, 3:]
    assert tail.max() > 0.005  # sigma * dt = 0.02 per step: the literal form never settles exactly


def _isolated_step(est, rate, dt):
    return observer_step(est, rate, np.zeros((1, 5)), np.zeros((1, 3)), np.zeros(1), np.zeros(5), np.zeros(3),
                         np.array(0.0), ObserverParams(), dt)


def test_every_link_lost_dead_reckons():
    est = np.array([1.0, 2.0, 0.5, 0.3, 0.1])
    rate = np.array([0.1, -0.2, 0.05])
    new, new_rate = _isolated_step(est, rate, 0.1)
    turn = 0.05 * 0.1  # the position rate turns by the heading rate over the step
    assert np.allclose(new_rate, [0.1 * np.cos(turn) + 0.2 * np.sin(turn), 0.1 * np.sin(turn) - 0.2 * np.cos(turn), 0.05])
    assert np.allclose(new[:3], est[:3] + 0.1 * new_rate) and np.allclose(new[3:], est[3:])
    new, new_rate = _isolated_step(est, np.zeros(3), 0.1)  # tick 0: no rate yet, it holds
    assert np.array_equal(new, est) and not new_rate.any()


def test_a_cut_off_estimate_follows_a_leader_on_its_circle():
    """An estimate settled on a leader driving at constant (v, w) goes on along its arc when every
    link is gone: 4 s of paper-avoidance's leader (v 0.1, w 0.3) stay within 1 mm of it (moving at
    the last rate alone, along the tangent, ended 0.23 m off)."""
    v, w, dt = 0.1, 0.3, 0.01
    leader = np.array([3.0, 0.0, 0.6, v, w])
    est, rate = leader.copy(), leader_rates(leader)
    for _ in range(400):
        est, rate = _isolated_step(est, rate, dt)
    th = 0.6 + w * 4.0
    exact = [3.0 + v / w * (np.sin(th) - np.sin(0.6)), -v / w * (np.cos(th) - np.cos(0.6)), th]
    assert np.abs(est[:3] - exact).max() < 1e-3, (est, exact)


def test_heading_consensus_across_the_cut():
    """Estimates either side of +-pi are close: wrapped errors, no 2 pi jump."""
    params = ObserverParams()
    est = np.array([0.0, 0.0, np.pi - 0.01, 0.0, 0.0])
    leader = np.array([0.0, 0.0, -np.pi + 0.01, 0.0, 0.0])
    new, rate = observer_step(est, np.zeros(3), np.zeros((1, 5)), np.zeros((1, 3)), np.zeros(1), leader,
                              np.zeros(3), np.array(1.0), params, 0.01)
    assert rate[2] > 0  # moves forward through pi, not back through 0
    assert abs(new[2]) > np.pi - 0.01


def test_rate_relaxation_keeps_a_large_grid_stable():
    """On a 21-follower grid (bipartite: D^-1 A has an eigenvalue near -1) the literal, undamped
    rate step of eq. (4) diverges at the paper's gains and 10 ms; the default relaxation does not."""
    from deploy.generate import grid_scenario_toml
    from deploy.scenario import parse_scenario
    from mocap_sim.sim import simulate

    text = grid_scenario_toml(21, duration_s=50.0)
    relaxed = simulate(parse_scenario(text, "<grid-21>")).metrics()
    with np.errstate(all="ignore"):  # the diverging run overflows, as it should
        literal = simulate(parse_scenario(text + "\n[observer]\nrate_relaxation = 1.0\n", "<grid-21 literal>")).metrics()
    assert relaxed["final_E"] < 0.01
    assert relaxed["collisions"] == 0
    assert not literal["final_E"] < 1.0  # diverged (E grows without bound, or nan)


def test_rate_relaxation_is_checked():
    import pytest

    from agents.core.errors import ParameterError
    from agents.core.observer import ObserverParams

    for bad in (0.0, -0.5, 1.5):
        with pytest.raises(ParameterError, match="rate_relaxation"):
            ObserverParams(rate_relaxation=bad)


def test_a_joining_estimate_is_the_same_bits_for_one_follower_and_for_a_batch():
    """peers_mean takes a follower process's samples, (5,) each, and the simulator's restarts of a
    batch, (M, 5): every instance gets the process's bits, for any number of peers. The headings'
    circular mean was a mean of complex numbers, summed pairwise by numpy in the 1-d case from 4
    samples on: it differed in the last bit (20 of the 48 cases below failed)."""
    from agents.core.observer import peers_mean

    rng = np.random.default_rng(7)
    for k in range(1, 17):
        for m in (1, 3, 64):
            est = rng.normal(size=(k, m, 5)) * rng.choice([1e-3, 1.0, 1e3], size=(k, m, 5))
            est[..., 2] = rng.uniform(-np.pi, np.pi, size=(k, m))
            rate = rng.normal(size=(k, m, 3))
            batch = peers_mean([(est[j], rate[j]) for j in range(k)])
            for i in range(m):
                one = peers_mean([(est[j, i].copy(), rate[j, i].copy()) for j in range(k)])
                assert np.array_equal(one[0], batch[0][i]) and np.array_equal(one[1], batch[1][i]), (k, m, i)
    # the circular mean: the headings' mean direction, wrapped
    est, rate = peers_mean([(np.array([0.0, 0.0, th, 0.0, 0.0]), np.zeros(3)) for th in (3.0, -3.0, np.pi)])
    assert abs(abs(est[2]) - np.pi) < 1e-12 and np.all(rate == 0.0)
    est, _ = peers_mean([(np.array([1.0, 2.0, th, 0.5, 0.1]), np.ones(3)) for th in (0.2, 0.4)])
    assert np.allclose(est, [1.0, 2.0, 0.3, 0.5, 0.1], atol=1e-15)
