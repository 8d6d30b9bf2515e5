"""Unicycle kinematics, eq. (2), integrated exactly over a step of constant (v, w)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from agents.core.angles import wrap

Array = npt.NDArray[np.float64]


def unicycle_step(pose: Array, v: Array, w: Array, dt: float) -> Array:
    """Advance poses [x, y, theta] by dt under constant (v, w): the exact arc of eq. (2).

    The chord of an arc of turn w*dt has length v*dt*sinc(w*dt/2) and points along the mean
    heading theta + w*dt/2; written this way the straight line (w = 0) needs no special case.

    Args:
        pose: (..., 3) poses at t.
        v, w: (...,) linear (m/s) and angular (rad/s) velocity held over [t, t + dt).
        dt: step (s).

    Returns:
        (..., 3) poses at t + dt, heading wrapped to (-pi, pi].
    """
    half = np.multiply(0.5 * dt, w)
    # sinc(half) = sin(half) / half, 1 at half = 0 (where the division is skipped).
    sinc_half = np.divide(np.sin(half), half, out=np.ones(np.shape(half)), where=half != 0)
    chord = np.multiply(v, dt) * sinc_half
    mid = pose[..., 2] + half
    out = np.empty(np.broadcast_shapes(pose.shape, np.shape(chord) + (3,)))
    out[..., 0] = pose[..., 0] + chord * np.cos(mid)
    out[..., 1] = pose[..., 1] + chord * np.sin(mid)
    out[..., 2] = wrap(mid + half)
    return out
