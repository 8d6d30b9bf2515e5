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
