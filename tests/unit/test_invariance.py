"""Closed-loop invariance: translating or rotating the whole scenario moves the run with it."""

import math

import msgspec
import numpy as np
import pytest

from deploy.scenario import Scenario, load_scenario
from mocap_sim.sim import simulate


def _transform(sc: Scenario, phi: float, shift: tuple[float, float]) -> Scenario:
    c, s = math.cos(phi), math.sin(phi)

    def pt(x, y):
        return (c * x - s * y + shift[0], s * x + c * y + shift[1])

    def pose(p):
        x, y = pt(p[0], p[1])
        return (x, y, p[2] + phi)

    spec = sc.spec
    followers = [
        msgspec.structs.replace(
            f, pose=pose(f.pose), xi=(c * f.xi[0] - s * f.xi[1], s * f.xi[0] + c * f.xi[1]),
            estimate=(*pose(f.estimate[:3]), *f.estimate[3:]),
        )
        for f in spec.followers
    ]
    obstacles = [msgspec.structs.replace(o, position=pt(*o.position)) for o in spec.obstacles]
    leader = msgspec.structs.replace(spec.leader, pose=pose(spec.leader.pose))
    return Scenario(msgspec.structs.replace(spec, followers=followers, obstacles=obstacles, leader=leader))


@pytest.mark.parametrize("phi,shift", [(0.0, (3.5, -2.0)), (0.7, (0.0, 0.0)), (-2.1, (1.0, 4.0))])
def test_translation_and_rotation_invariance(scenarios_dir, phi, shift):
    base = load_scenario(scenarios_dir / "paper-avoidance.toml")
    moved = _transform(base, phi, shift)
    a = simulate(base, duration=15.0)
    b = simulate(moved, duration=15.0)
    pa, pb = a.trajectory.poses[:, 0], b.trajectory.poses[:, 0]
    c, s = math.cos(phi), math.sin(phi)
    expect_x = c * pa[..., 0] - s * pa[..., 1] + shift[0]
    expect_y = s * pa[..., 0] + c * pa[..., 1] + shift[1]
    assert np.allclose(pb[..., 0], expect_x, atol=1e-6)
    assert np.allclose(pb[..., 1], expect_y, atol=1e-6)
    dth = np.angle(np.exp(1j * (pb[..., 2] - pa[..., 2] - phi)))
    assert np.abs(dth).max() < 1e-6
    assert np.allclose(a.E, b.E, atol=1e-6)
    assert np.allclose(a.trajectory.cmd, b.trajectory.cmd, atol=1e-5)
