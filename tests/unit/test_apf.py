import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.core.apf import ApfParams, gain_step, h_coefficient, pair_gradient, potential, repulsion
from agents.core.errors import ParameterError

R_SMALL, R_BIG = 0.33, 0.7
coords = st.floats(-3, 3, allow_nan=False)


@st.composite
def pair_in_band(draw):
    """Two points whose distance lies in (r, R), away from the ends so differences stay accurate."""
    p_j = np.array([draw(coords), draw(coords)])
    dist = draw(st.floats(R_SMALL + 0.01, R_BIG - 0.005))
    ang = draw(st.floats(-np.pi, np.pi))
    return p_j + dist * np.array([np.cos(ang), np.sin(ang)]), p_j, draw(st.floats(0.1, 5.0))


@settings(max_examples=400, deadline=None)
@given(pair_in_band())
def test_gradient_matches_central_differences(case):
    p_i, p_j, gain = case
    grad = pair_gradient(p_i, p_j, gain, R_SMALL, R_BIG)
    h = 1e-6
    fd = np.zeros(2)
    for k in range(2):
        e = np.zeros(2)
        e[k] = h
        fd[k] = (potential(p_i + e, p_j, gain, R_SMALL, R_BIG) - potential(p_i - e, p_j, gain, R_SMALL, R_BIG)) / (2 * h)
    assert np.allclose(grad, fd, rtol=1e-5, atol=1e-6 * max(1.0, np.abs(grad).max()))


@settings(max_examples=300, deadline=None)
@given(coords, coords, st.floats(0.0, 10.0), st.floats(-np.pi, np.pi))
def test_zero_outside_band_and_antisymmetric(x, y, dist, ang):
    p_j = np.array([x, y])
    p_i = p_j + dist * np.array([np.cos(ang), np.sin(ang)])
    g_ij = pair_gradient(p_i, p_j, 1.3, R_SMALL, R_BIG)
    g_ji = pair_gradient(p_j, p_i, 1.3, R_SMALL, R_BIG)
    assert np.allclose(g_ij, -g_ji)
    d = np.linalg.norm(p_i - p_j)
    if min(abs(d - R_SMALL), abs(d - R_BIG)) < 1e-9:
        return  # on a boundary circle to rounding: either side is right
    if d <= R_SMALL or d >= R_BIG:
        assert np.all(g_ij == 0) and potential(p_i, p_j, 1.3, R_SMALL, R_BIG) == 0
    else:
        assert potential(p_i, p_j, 1.3, R_SMALL, R_BIG) > 0
        # the gradient points towards j (V grows as i approaches j), so -grad pushes i away
        assert np.dot(g_ij, p_j - p_i) > 0


def test_h_blows_up_towards_r_and_vanishes_at_R():
    d = np.array([R_SMALL + 1e-3, 0.5, R_BIG - 1e-6])
    h = h_coefficient(d * d, R_SMALL, R_BIG)
    assert h[0] < -1e5 and h[1] < 0 and abs(h[2]) < 1e-4


def params(**kw):
    return ApfParams(r=R_SMALL, R=R_BIG, **kw)


def test_repulsion_is_bounded_by_pull_plus_margin():
    p = ApfParams(r=R_SMALL, R=R_BIG, push_ratio=2.0, grad_margin=1.0)
    p_i = np.array([[0.0, 0.0]])
    bodies = np.array([[R_SMALL + 1e-4, 0.0], [5.0, 5.0]])
    pull = np.array([3.0, 4.0])  # |pull| = 5
    grad, h = repulsion(p_i, bodies, np.ones(2), p, None, pull)
    assert np.isclose(np.linalg.norm(grad), 2.0 * 5.0 + 1.0)
    assert grad[0] > 0 and abs(grad[1]) < 1e-9  # points at the near body: -grad pushes away
    assert h[1] == 0


def test_nearest_body_dominates_a_squeeze():
    """Squeezed between two bodies, the robot is pushed away from the nearer one."""
    p_i = np.array([[0.0, 0.0]])
    bodies = np.array([[0.35, 0.0], [-0.6, 0.0]])
    grad, _ = repulsion(p_i, bodies, np.ones(2), params(), None, np.zeros(2))
    assert -grad[0] < 0  # pushed towards -x, away from the body at 0.35


def test_inside_collision_circle_pushes_out():
    p_i = np.array([[0.0, 0.0]])
    bodies = np.array([[0.1, 0.0]])
    grad, h = repulsion(p_i, bodies, np.ones(1), params(), None, np.array([10.0, 0.0]))
    assert np.isclose(np.linalg.norm(grad), 2.0 * 10.0 + 1.0) and grad[0] > 0
    assert h[0] == 0  # no gain adaptation inside r


def test_mask_excludes_bodies():
    p_i = np.array([[0.0, 0.0]])
    bodies = np.array([[0.0, 0.0], [0.4, 0.0]])  # itself, and a body in range
    grad, _ = repulsion(p_i, bodies, np.ones(2), params(), np.array([False, False]), np.zeros(2))
    assert np.all(grad == 0)


def test_dynamic_gain_descends_and_clamps():
    p = params(gain_min=0.1, gain_max=4.0)
    p_i = np.array([[0.0, 0.0]])
    bodies = np.array([[0.5, 0.0]])
    h = h_coefficient(np.array([0.25]), R_SMALL, R_BIG)
    towards = gain_step(np.array([1.0]), h, p_i, bodies, np.array([1.0, 0.0]), p, 0.01)
    away = gain_step(np.array([1.0]), h, p_i, bodies, np.array([-1.0, 0.0]), p, 0.01)
    assert towards[0] > 1.0 > away[0]  # pulled towards j: more repulsion; pushed away: less
    big = gain_step(np.array([1.0]), h, p_i, bodies, np.array([1e9, 0.0]), p, 0.01)
    assert big[0] == 4.0
    static = gain_step(np.array([1.0]), h, p_i, bodies, np.array([1.0, 0.0]), params(dynamic=False), 0.01)
    assert static[0] == 1.0


@pytest.mark.parametrize("kw", [dict(r=0.7, R=0.33), dict(grad_margin=0.0), dict(push_ratio=0.5),
                                dict(gain_min=2.0, gain_init=1.0), dict(gain_sign=0.5)])
def test_bad_parameters_refused(kw):
    base = dict(r=0.33, R=0.7)
    base.update(kw)
    with pytest.raises(ParameterError):
        ApfParams(**base)
