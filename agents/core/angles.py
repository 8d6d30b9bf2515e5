"""Angle wrapping, and the sine and cosine of an angle together.

Every heading and every heading difference in the project is wrapped here. Where the law, the
world or the leader needs the sine or the cosine of an angle (the arcs of eq. (2), the rotation of
eq. (16), the cos th_E of eq. (17), the leader's rates, the baselines, a dead-reckoned estimate),
it takes them from :func:`sincos` (:func:`cos` for a cosine alone), and sin(x)/x (an arc's chord)
from :func:`sinc`.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from agents.core._np import ONE

TWO_PI = 2.0 * np.pi

# 0-d float64 operands (see agents.core._np).
_PI = np.array(np.pi)
_TWO_PI = np.array(TWO_PI)
_HALF, _TWO = np.array(0.5), np.array(2.0)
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


def sincos(theta: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """(sin theta, cos theta), elementwise, from one tangent of the half angle: with
    t = tan(theta / 2), sin theta = 2 t / (1 + t^2) and cos theta = 2 / (1 + t^2) - 1.

    Why: numpy (2.4) evaluates a float64 sin or cos with scalar libm, about 8 ns an element
    each, and a float64 tan with SIMD on a CPU with AVX-512, about 1 ns (`python -m timeit` on
    3000 elements: 25 and 3.2 us); on a CPU without it, one scalar tan still replaces two
    calls. The arithmetic around it is five more numpy calls, which a big batch does not feel and
    a 3-robot fleet, whose tick is call overhead, does (README, Benchmarks, measures both). A
    lone cosine (th_E in eq. (17)) comes from :func:`cos`, sin(x)/x from :func:`sinc`.

    Accuracy: within 3.4e-16 of np.sin / np.cos (absolute) for any finite angle (measured on
    10^7 random points in each of [-pi, pi], [-1e6, 1e6] and [-1e-6, 1e-6]); the sine keeps its
    relative accuracy near its zeros (a few ulp), the cosine near +-pi/2 is accurate to 2.2e-16
    absolute only. sin(+-0) = +-0 and cos(0) = 1 exactly; nan and +-inf give nan. The result
    does not depend on the array's shape, memory layout or length (tests/unit/test_angles.py),
    which a batch needs to give the numbers of its runs alone.

    Returns:
        (sin, cos), float64 arrays of ``theta``'s shape, laid out like it (0-d for a scalar).
    """
    x = np.asarray(theta, dtype=np.float64)
    if x.ndim == 0:  # (a ufunc hands a 0-d result back as a scalar, which takes no out=)
        s, c = sincos(x.reshape(1))
        return s.reshape(()), c.reshape(())
    _, t, r = _tan_half(x)
    np.divide(_TWO, r, out=r)  # 2 / (1 + t^2) = 1 + cos
    t *= r  # sin
    r -= ONE  # cos
    return t, r


def cos(theta: npt.ArrayLike) -> np.ndarray:
    """cos theta alone, as :func:`sincos` gives it (the same bits), without its sine."""
    x = np.asarray(theta, dtype=np.float64)
    if x.ndim == 0:
        return cos(x.reshape(1)).reshape(())
    _, _, r = _tan_half(x)
    np.divide(_TWO, r, out=r)
    r -= ONE
    return r


def _tan_half(x: np.ndarray, keep_half: bool = False) -> tuple[np.ndarray | None, np.ndarray, np.ndarray]:
    """(x / 2, or None unless ``keep_half``; t = tan(x / 2); 1 + t^2), new arrays laid out like
    ``x`` (numpy's order "K"): what :func:`sincos`, :func:`cos` and :func:`sinc` start from."""
    q = np.multiply(x, _HALF)
    t = np.tan(q, out=None if keep_half else q)
    r = np.multiply(t, t)
    r += ONE
    return (q if keep_half else None), t, r


def sinc(x: npt.ArrayLike) -> np.ndarray:
    """sin(x) / x elementwise, 1 at x = 0: the chord factor of an arc (agents.core.unicycle).

    From one tangent of the half angle, as :func:`sincos` (and for its reason: numpy's float64
    sine is scalar libm, its tangent SIMD): with q = x / 2 and t = tan(q), sin x = 2 t / (1 + t^2),
    so sin(x) / x = (t / (1 + t^2)) / q. Within a few ulp of np.sin(x) / x (relative;
    tests/unit/test_angles.py), the same bits whatever the array's shape. Where q is 0 (x = 0,
    or so small that its half underflows) the result is 1, its limit.
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 0:  # (a ufunc hands a 0-d result back as a scalar, which takes no out=)
        return sinc(x.reshape(1)).reshape(())
    q, t, r = _tan_half(x, keep_half=True)
    t /= r  # sin(x) / 2
    # no zero turn (the usual case): a plain division. (q.all(), without a reduction: nan counts
    # as nonzero in both)
    if np.count_nonzero(q) == q.size:
        t /= q
        return t
    return np.divide(t, q, out=np.ones_like(t), where=q != 0)
