"""Small numpy helpers for the hot path of the law (private to agents.core).

A follower tick is a few hundred numpy calls on arrays of a few elements, so what numpy does
around each call matters more than the arithmetic: these helpers shave that, never the numbers.
"""

from __future__ import annotations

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
