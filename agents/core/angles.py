"""Angle wrapping. Every heading and every heading difference in the project goes through here."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

TWO_PI = 2.0 * np.pi

# 0-d float64 operands (see agents.core._np).
_PI = np.array(np.pi)
_TWO_PI = np.array(TWO_PI)
# From this many elements on, wrap without np.mod (see _finish); below, fewer numpy calls win.
_SHIFT_MIN_SIZE = 128


def wrap(theta: npt.ArrayLike) -> np.ndarray:
    """Wrap angles to (-pi, pi] (the paper's convention for theta_i, section II-C).

    Args:
        theta: angles in radians, any shape.

    Returns:
        The same angles, wrapped; pi stays pi and -pi becomes pi. Up to rounding: an angle a few
        ulps above pi comes out as -pi (the float nearest its wrapped value), the same heading.
    """
    theta = np.asarray(theta, dtype=np.float64)
    if theta.size < _SHIFT_MIN_SIZE:
        return _PI - np.mod(_PI - theta, _TWO_PI)
    return _finish(np.subtract(_PI, theta))


def wrap_(theta: np.ndarray) -> np.ndarray:
    """:func:`wrap` in place, for a float64 array the caller owns (a temporary); returns it."""
    np.subtract(_PI, theta, out=theta)
    if theta.size < _SHIFT_MIN_SIZE:
        np.mod(theta, _TWO_PI, out=theta)
        return np.subtract(_PI, theta, out=theta)
    return _finish(theta)


def _finish(a: np.ndarray) -> np.ndarray:
    """pi - mod(a, 2 pi) for a = pi - theta, overwriting a, with np.mod's exact float result.

    np.mod(a, b) for b > 0 is fmod(a, b) (exact), plus b when that is negative, and +0.0 when it
    is zero. For -b < a < 2b that is a - k b with k = floor(a / b) in {-1, 0, 1}: a + b (the
    same rounded sum), a itself, or a - b (exact by Sterbenz's lemma). The rounded quotient
    cannot cross an integer there (a < b gives a / b < 1, a < 2b gives a / b < 2), nor underflow
    to 0 (a = pi - theta is 0 or at least ulp(pi) in size). Any other value (a far-off angle,
    inf, nan) takes np.mod, which is about 10 ns an element: this is about 3 times faster.
    """
    lo, hi = a.min(), a.max()
    if lo > -TWO_PI and hi < 2.0 * TWO_PI:
        k = a / _TWO_PI
        np.floor(k, out=k)
        k *= _TWO_PI
        a -= k
    else:
        np.mod(a, _TWO_PI, out=a)
    return np.subtract(_PI, a, out=a)
