"""The speed-ups of the core and the simulator change no number.

Each fast path (in-place wrapping, the floor form of np.mod for big arrays, tanh(x)/x without a
masked division, the block metrics, the memory layout and batch shape the simulator feeds the
law with) is checked bit for bit against the plain formula it replaces.
"""

import dataclasses

import numpy as np
import pytest

from agents.core import angles
from agents.core.apf import ApfParams
from agents.core.controller import ControllerParams, tanhc
from agents.core.law import LawInputs, LawParams, LawState, law_step
from agents.core.observer import ObserverParams
from agents.core.unicycle import unicycle_step
from deploy.scenario import load_scenario
from mocap_sim import metrics
from mocap_sim.sim import random_initial_poses, simulate


def _wrap_ref(x):
    return np.pi - np.mod(np.pi - x, 2 * np.pi)


def _same(a, b):
    """Bit for bit, signed zeros and nan included."""
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and np.array_equal(a, b, equal_nan=True) and np.array_equal(np.signbit(a), np.signbit(b))


def _edges():
    k = np.arange(-10, 11)
    e = np.concatenate([k * np.pi, k * np.pi / 2, [0.0, -0.0, np.pi, -np.pi, 2 * np.pi, 3 * np.pi, -3 * np.pi]])
    for _ in range(3):
        e = np.concatenate([e, np.nextafter(e, 100), np.nextafter(e, -100)])
    return e


@pytest.mark.parametrize("n", [1, 5, angles._SHIFT_MIN_SIZE - 1, angles._SHIFT_MIN_SIZE, 5000])
@pytest.mark.parametrize("scale", [1.0, 2.9, 3.0, 3.2, 50.0])
def test_wrap_is_np_mod_bit_for_bit(rng, n, scale):
    x = rng.uniform(-scale * np.pi, scale * np.pi, n)
    assert _same(angles.wrap(x), _wrap_ref(x))
    y = x.copy()
    assert angles.wrap_(y) is y and _same(y, _wrap_ref(x))


def test_wrap_edges_views_and_non_finite(rng):
    e = _edges()
    for x in (e, np.tile(e, 3), e[:7]):
        assert _same(angles.wrap(x), _wrap_ref(x))
    m = rng.uniform(-7, 7, (400, 5))  # a strided column, in place
    expect = _wrap_ref(m[:, 2])
    angles.wrap_(m[:, 2])
    assert _same(m[:, 2], expect)
    bad = np.tile([np.nan, np.inf, -np.inf, 1.0, 1e300], 60)
    with np.errstate(invalid="ignore"):
        assert _same(angles.wrap(bad), _wrap_ref(bad))
    assert angles.wrap(np.float64(4.0)) == _wrap_ref(4.0)


def _tanhc_ref(x):
    x = np.asarray(x, dtype=np.float64)
    small = np.abs(x) < 1e-3
    out = np.divide(np.tanh(x), x, out=np.ones(x.shape), where=~small)
    x2 = x[small] ** 2
    out[small] = 1.0 - x2 / 3.0 + 2.0 * x2 * x2 / 15.0
    return out


def test_tanhc_is_the_masked_formula(rng):
    x = np.concatenate([rng.normal(0, 1e-3, 2000), rng.normal(0, 2, 2000), [0.0, -0.0, np.nan, np.inf, -np.inf]])
    assert _same(tanhc(x), _tanhc_ref(x))
    big = x[np.abs(x) >= 1e-3]
    assert _same(tanhc(big), _tanhc_ref(big))  # the all-big fast path
    for v in (0.0, 5e-4, 0.7):
        assert float(tanhc(np.array(v))) == float(_tanhc_ref(np.array(v)))


def test_unicycle_with_and_without_a_zero_turn(rng):
    pose = rng.uniform(-3, 3, (50, 3))
    v = rng.uniform(-1, 1, 50)
    for w in (rng.uniform(-2, 2, 50), np.where(np.arange(50) % 3 == 0, 0.0, rng.uniform(-2, 2, 50))):
        half = 0.5 * 0.01 * w
        q = 0.5 * half
        t = np.tan(q)
        sinc = np.divide(t / (1.0 + t * t), q, out=np.ones(50), where=q != 0)  # sin(half)/half, half-angle form
        chord = v * 0.01 * sinc
        mid = pose[:, 2] + half
        expect = np.stack([pose[:, 0] + chord * np.cos(mid), pose[:, 1] + chord * np.sin(mid), _wrap_ref(mid + half)], -1)
        assert _same(unicycle_step(pose, v, w, 0.01), expect)
        assert _same(unicycle_step(np.asfortranarray(pose), v, w, 0.01), expect)


def test_block_metrics_equal_the_pair_formulas(rng):
    for n_robots in (2, 4, 13):
        poses = rng.uniform(-3, 3, (40, 3, n_robots, 3))
        obstacles = rng.uniform(-2, 2, (2, 2))
        for obs in (obstacles, np.zeros((0, 2))):
            expect = metrics.pair_distances(poses[..., :2], obs).min(axis=-1)
            assert _same(metrics.min_distance(poses[..., :2], obs), expect)
            assert _same(metrics.min_distance(np.asfortranarray(poses)[..., :2], obs), expect)
        xi = rng.uniform(-2, 2, (n_robots - 1, 2))
        d = poses[..., 1:, :] - poses[..., :1, :]
        d[..., :2] -= xi
        d[..., 2] = _wrap_ref(d[..., 2])
        e_ref = np.zeros(poses.shape[:-2])
        for i in range(n_robots - 1):  # the dashboard's order: each follower's (ex^2 + ey^2) + eth^2
            e_ref = e_ref + ((d[..., i, 0] ** 2 + d[..., i, 1] ** 2) + d[..., i, 2] ** 2)
        assert _same(metrics.formation_error(poses, xi), e_ref)
        assert _same(metrics.formation_error(np.asfortranarray(poses), xi), e_ref)
        for m in range(3):  # an instance alone, a single pose: the same bits
            assert _same(metrics.formation_error(poses[:, m], xi), e_ref[:, m])
            assert _same(metrics.formation_error(poses[7, m], xi), e_ref[7, m])
        est = rng.uniform(-3, 3, (40, 3, n_robots - 1, 5))
        leader = rng.uniform(-3, 3, (40, 3, 5))
        d = est - leader[..., None, :]
        d[..., 2] = _wrap_ref(d[..., 2])
        assert _same(metrics.observer_error(est, leader), np.abs(d).max(axis=(-1, -2)))
        assert _same(metrics.observer_error(est[0, 0], leader[0, 0]), np.abs(d[0, 0]).max())


def _fleet_inputs(rng, m, n, n_obs):
    """Random batched law inputs for M fleets of N followers (adjacency: a chain, 1 pinned)."""
    b = 1 + n + n_obs
    held = rng.uniform(-2, 2, (m, b, 3))
    held[:, 1, :2] = held[:, 0, :2] + [0.2, 0.0]  # follower 1 inside the leader's collision circle
    mask = np.ones((m, n, b), dtype=bool)
    mask[:, np.arange(n), np.arange(1, n + 1)] = False
    mask[0, :, -1] = False  # an unseen obstacle
    adj = np.zeros((n, n))
    for i in range(n - 1):
        adj[i, i + 1] = adj[i + 1, i] = 1.0
    pin = np.zeros((m, n))
    pin[:, 0] = 1.0
    pin[1, 0] = 0.0  # fleet 1: follower 1 lost the leader
    age = np.zeros((m, n))
    age[2, 1] = 1.0  # fleet 2: a stale pose, the watchdog stops follower 2
    est = rng.uniform(-1, 1, (m, n, 5))
    state = LawState(est=est, rate=rng.uniform(-0.3, 0.3, (m, n, 3)), gain=rng.uniform(0.5, 2, (m, n, b)))
    inputs = LawInputs(
        pose=held[:, 1:n + 1], pose_age=age, xi=rng.uniform(-2, 2, (n, 2)), bodies=held[:, None, :, :2], body_mask=mask,
        nb_est=est[:, None], nb_rate=state.rate[:, None], nb_weight=adj, leader=rng.uniform(-1, 1, (m, 1, 5)),
        leader_rate=rng.uniform(-1, 1, (m, 1, 3)), pin=pin,
    )
    return state, inputs, adj


LAWS = [
    LawParams(apf=ApfParams(r=0.33, R=0.7), controller=ControllerParams(v_max=np.inf, w_max=np.inf)),
    LawParams(observer=ObserverParams(kappa_v=1.5, kappa_w=1.0, sigma_v=2.0, sigma_w=1.0),
              apf=ApfParams(r=0.33, R=0.7, dynamic=False)),
    LawParams(observer=ObserverParams(implicit=False), controller=ControllerParams(name="kanayama")),
    LawParams(controller=ControllerParams(name="jiang")),
    LawParams(arena=(-0.5, 0.5, -2.0, 2.0)),  # (some of the random poses outside: their commands zero)
]


def _outputs(result):
    state, out = result
    return [np.asarray(x) for x in dataclasses.astuple(state) + dataclasses.astuple(out) if x is not None]  # (fenced: no arena)


@pytest.mark.parametrize("linked", [True, False])
@pytest.mark.parametrize("params", LAWS)
def test_law_step_is_the_same_whatever_layout_and_batch_shape(rng, params, linked):
    m, n = 3, 4
    state, inputs, adj = _fleet_inputs(rng, m, n, 2)
    if not linked:  # tick 0: no link at all, every observer dead-reckons
        adj = np.zeros_like(adj)
        inputs = dataclasses.replace(inputs, nb_weight=adj, pin=np.zeros_like(inputs.pin))
    ref = _outputs(law_step(state, inputs, params))

    def fortran(x):
        return np.asfortranarray(x) if isinstance(x, np.ndarray) else x

    f_state = LawState(*(fortran(x) for x in dataclasses.astuple(state)))
    f_inputs = LawInputs(**{k: fortran(v) for k, v in dataclasses.asdict(inputs).items()})
    f_inputs = dataclasses.replace(f_inputs, nb_est=f_state.est[:, None], nb_rate=f_state.rate[:, None])
    assert all(_same(a, b) for a, b in zip(ref, _outputs(law_step(f_state, f_inputs, params))))

    for k in range(m):  # one fleet without the instance axis, as the simulator runs M = 1
        one_state = LawState(est=state.est[k], rate=state.rate[k], gain=state.gain[k])
        one = dataclasses.replace(
            inputs, pose=inputs.pose[k], pose_age=inputs.pose_age[k], bodies=inputs.bodies[k], body_mask=inputs.body_mask[k],
            nb_est=state.est[k][None], nb_rate=state.rate[k][None], leader=inputs.leader[k], leader_rate=inputs.leader_rate[k],
            pin=inputs.pin[k],
        )
        got = _outputs(law_step(one_state, one, params))
        assert all(_same(a[k], b) for a, b in zip(ref, got))

        for i in range(n):  # each follower alone, with the shapes of a follower process
            nbs = np.flatnonzero(adj[i])
            proc_state = LawState(est=state.est[k, i], rate=state.rate[k, i], gain=state.gain[k, i])
            proc = LawInputs(
                pose=inputs.pose[k, i], pose_age=np.asarray(inputs.pose_age[k, i]), xi=inputs.xi[i],
                bodies=inputs.bodies[k, 0], body_mask=inputs.body_mask[k, i], nb_est=state.est[k, nbs],
                nb_rate=state.rate[k, nbs], nb_weight=np.ones(len(nbs)), leader=inputs.leader[k, 0],
                leader_rate=inputs.leader_rate[k, 0], pin=np.asarray(inputs.pin[k, i]),
            )
            got = _outputs(law_step(proc_state, proc, params))
            assert all(_same(a[k, i], b) for a, b in zip(ref, got))


def test_batch_equals_single_runs_with_dropout_and_latency(scenarios_dir):
    """Dropped and late frames take the simulator's other path (stale poses, unseen bodies)."""
    import msgspec

    from deploy.scenario import Scenario

    sc = load_scenario(scenarios_dir / "paper-avoidance.toml")
    mocap = msgspec.structs.replace(sc.spec.mocap, dropout=0.3, latency_frames=1, noise_xy_m=0.001)
    sc = Scenario(msgspec.structs.replace(sc.spec, mocap=mocap))
    poses = random_initial_poses(sc, 3, seed=2)
    batch = simulate(sc, initial_poses=poses, seeds=[5, 6, 7], duration=4.0)
    assert batch.trajectory.stopped.any()  # the watchdog did fire
    for m in range(3):
        one = simulate(sc, initial_poses=poses[m:m + 1], seeds=[5 + m], duration=4.0)
        for name in ("poses", "cmd", "est", "gain_min", "gain_max", "stopped"):
            assert np.array_equal(getattr(batch.trajectory, name)[:, m], getattr(one.trajectory, name)[:, 0]), name
        assert np.array_equal(batch.E[:, m], one.E[:, 0]) and np.array_equal(batch.observer_error[:, m], one.observer_error[:, 0])


@pytest.mark.parametrize("K", [3, 8, 17])
def test_k_not_inner_gives_einsum_operands_it_sums_in_k_order(K):
    """agents.core._np.k_not_inner: in the layouts the law meets (a single run's (1, N, K) heading
    differences and (1, 1, K, C) neighbour estimates, a follower's (B, 2) body differences in
    Fortran order, a broadcast column), einsum over the copy it gives adds the terms in k order:
    ((t_0 + t_1) + t_2) + ... (an instance of a batch and its run alone differed in the last bit)."""
    from agents.core._np import einsum, k_not_inner

    rng = np.random.default_rng(K)

    def in_order(w, z, k_axis):
        terms = np.moveaxis(w * z, k_axis, 0)
        total = terms[0].copy()
        for t in terms[1:]:
            total += t
        return total

    w = rng.random((K, K))
    d = np.ascontiguousarray(rng.standard_normal((1, K, K)))  # (k last, contiguous: k inner)
    assert np.array_equal(einsum("...k,...k->...", w, k_not_inner(d, -1)), in_order(w, d, -1))
    est = np.asfortranarray(rng.standard_normal((1, K, 5)))
    z = est[..., None, :, :]
    wk = w[..., None]
    assert np.array_equal(einsum("...k,...kc->...c", w, k_not_inner(z, -2)), in_order(wk, z, -2))
    diff = np.asfortranarray(rng.standard_normal((K, 2)))
    s = rng.standard_normal(K)
    assert np.array_equal(einsum("...b,...bk->...k", s, k_not_inner(diff, -2)), in_order(s[:, None], diff, -2))
    col = np.broadcast_to(rng.standard_normal((K, 1)), (K, 5))  # (a broadcast axis: stride 0)
    assert np.array_equal(einsum("...b,...bk->...k", s, k_not_inner(col, -2)), in_order(s[:, None], col, -2))
