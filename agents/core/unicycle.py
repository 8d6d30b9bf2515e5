"""Unicycle kinematics, eq. (2), integrated exactly over a step of constant (v, w)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from agents.core._np import zero_d
from agents.core.angles import sinc, sincos, wrap_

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
        (..., 3) poses at t + dt, heading wrapped to (-pi, pi]; with the memory layout of
        ``pose`` when the shapes agree (the batched simulator keeps its instance axis fastest).
    """
    half = np.multiply(zero_d(0.5 * dt), w)
    sinc_half = sinc(half)
    chord = np.multiply(v, zero_d(dt)) * sinc_half
    mid = pose[..., 2] + half
    shape = np.shape(chord) + (3,)
    out = np.empty_like(pose, dtype=np.float64) if pose.shape == shape else np.empty(np.broadcast_shapes(pose.shape, shape))
    sin_mid, cos_mid = sincos(mid)
    # (into column views: `out[..., 0] += x` would also write the sum back through a setitem)
    x, y, th = out[..., 0], out[..., 1], out[..., 2]
    np.multiply(chord, cos_mid, out=x)
    x += pose[..., 0]
    np.multiply(chord, sin_mid, out=y)
    y += pose[..., 1]
    np.add(mid, half, out=th)
    wrap_(th)
    return out
