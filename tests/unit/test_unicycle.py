import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.core.unicycle import unicycle_step


@settings(max_examples=200, deadline=None)
@given(st.floats(-2, 2), st.floats(-3, 3), st.floats(-np.pi, np.pi), st.floats(0.001, 0.5))
def test_exact_arc_matches_fine_integration(v, w, theta, dt):
    pose = np.array([0.3, -0.2, theta])
    exact = unicycle_step(pose, np.array(v), np.array(w), dt)
    fine = pose.copy()
    n = 2000
    for _ in range(n):  # midpoint rule with tiny steps
        mid = fine[2] + 0.5 * w * dt / n
        fine = fine + np.array([v * np.cos(mid), v * np.sin(mid), w]) * dt / n
    # the midpoint rule's error over the arc is about |v| dt (w dt / n)^2 / 24 <= 2.4e-8 here; an
    # absolute bound (no rtol): a relative one failed ~1 run in 100 when a draw put x or y near 0
    assert np.allclose(exact[:2], fine[:2], rtol=0.0, atol=1e-7)
    assert np.isclose(np.cos(exact[2]), np.cos(fine[2])) and np.isclose(np.sin(exact[2]), np.sin(fine[2]))


def test_full_circle_returns_home():
    pose = np.array([1.0, 2.0, 0.3])
    out = unicycle_step(pose, np.array(0.5), np.array(2 * np.pi), 1.0)
    assert np.allclose(out, pose)


def test_vectorised_and_straight_line():
    poses = np.zeros((4, 3))
    out = unicycle_step(poses, np.ones(4), np.zeros(4), 2.0)
    assert np.allclose(out, [[2, 0, 0]] * 4)
