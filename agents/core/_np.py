"""Small numpy helpers for the hot path of the law (private to agents.core).

A follower tick is a few hundred numpy calls on arrays of a few elements, so what numpy does
around each call matters more than the arithmetic: these helpers shave that, never the numbers.
"""

from __future__ import annotations

import math

import numpy as np

try:  # what np.einsum calls when optimize=False, without its Python wrapper (~0.6 us a call)
    from numpy._core.multiarray import c_einsum as einsum
except ImportError:  # pragma: no cover - numpy < 2
    try:
        from numpy.core.multiarray import c_einsum as einsum
    except ImportError:
        einsum = np.einsum

# 0-d float64 operands: numpy combines them with an array faster than a Python float (no
# conversion on every call), with the same float64 arithmetic.
ZERO, ONE, FOUR = np.array(0.0), np.array(1.0), np.array(4.0)

_ZERO_D: dict[float, np.ndarray] = {}


def zero_d(x: float) -> np.ndarray:
    """``x`` as a 0-d float64 array, made once per value (read-only): for a float such as dt that
    a tick combines with arrays. A Python float operand costs numpy a conversion on every call
    (about 0.1-0.3 us on arrays of a few elements), a 0-d array none; the float64 arithmetic is
    the same."""
    a = _ZERO_D.get(x)
    if a is None:
        a = np.array(x, dtype=np.float64)
        a.setflags(write=False)
        if x != 0 and x == x:  # (-0.0 == 0.0 as a key: a zero is not kept, nor a nan, which no key finds)
            if len(_ZERO_D) >= 256:
                _ZERO_D.clear()
            _ZERO_D[x] = a
    return a


# The law's sums over neighbours (agents.core.observer) and bodies (agents.core.apf) are einsum
# contractions over an axis k. einsum adds the terms one after the other in k order when its inner
# loop runs over another axis (the instances of a batch, the followers, the columns), but with SIMD
# partial sums in another order when k is the inner loop, which a single run's layout made it (its
# instance axis has one element): an instance of a batch and the same run alone then differed in
# the last bit on graphs where a follower has 3 or more neighbours (a user's 10-follower grid: 1e-16
# relative by tick 149, and `formation sim --batch` warned that its closest call alone differs
# from the batch). k_not_inner copies such an operand into a layout where k is not the inner loop;
# every layout of the simulator then sums in k order (tests/unit/test_sim_paper.py checks a batch
# against its runs alone on such graphs; tests/unit/test_fast_paths.py the layouts). A follower
# process's heading sum is 1-D, over its K neighbours alone, which numpy sums as it likes: a
# follower process and `formation sim` agree to the 1e-6 the fleet's tests check, not to the bit.


_LAYOUT: dict[tuple, int] = {}  # (shape, strides, k_axis) -> what k_not_inner does: 0 nothing, 1 C copy, 2 F copy


def k_not_inner(a: np.ndarray, k_axis: int) -> np.ndarray:
    """``a``, or a copy of it in which axis ``k_axis`` does not have the smallest stride (so an
    einsum summing over it does not loop over it innermost): C order for an inner k axis, Fortran
    order for the last. What a layout needs is worked out once per shape and strides (a tick
    asks three times, always of the same few layouts)."""
    key = (a.shape, a.strides, k_axis)
    how = _LAYOUT.get(key)
    if how is None:
        how = _layout_fix(a.shape, a.strides, k_axis % a.ndim)
        if len(_LAYOUT) >= 256:
            _LAYOUT.clear()
        _LAYOUT[key] = how
    if how == 0:
        return a
    return np.ascontiguousarray(a) if how == 1 else np.asfortranarray(a)


def _layout_fix(shape: tuple, strides: tuple, k: int) -> int:
    """What :func:`k_not_inner` does to an array of this shape and these strides (see there)."""
    if shape[k] < 3:  # (one or two terms: every order is the same)
        return 0
    sized = [(n, abs(st)) for ax, (n, st) in enumerate(zip(shape, strides)) if ax != k and n > 1]
    if not sized:  # (k alone, a 1-D sum: no other axis to loop over innermost)
        return 0
    others = [st for _, st in sized if st != 0]  # (a broadcast axis, stride 0, does not keep k from the inner loop)
    if abs(strides[k]) < min(others, default=math.inf):
        return 2 if k == len(shape) - 1 else 1
    return 0
