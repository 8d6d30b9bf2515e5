"""Angle wrapping. Every heading and every heading difference in the project goes through here."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

TWO_PI = 2.0 * np.pi


def wrap(theta: npt.ArrayLike) -> np.ndarray:
    """Wrap angles to (-pi, pi] (the paper's convention for theta_i, section II-C).

    Args:
        theta: angles in radians, any shape.

    Returns:
        The same angles, wrapped; pi stays pi and -pi becomes pi.
    """
    theta = np.asarray(theta, dtype=np.float64)
    return np.pi - np.mod(np.pi - theta, TWO_PI)
