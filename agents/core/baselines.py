"""Baseline tracking laws for the paper's controller comparison (Figs. 5-6).

The paper compares against its references [19]-[21], which are not available to us; we use two
classic unicycle tracking laws instead, fed by the same distributed observers (v_r = v_hat_L,
w_r = w_hat_L) and the same body-frame errors of eq. (16) without the APF term.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from agents.core.angles import cos, sinc, sincos

Array = npt.NDArray[np.float64]


def kanayama(
    x_e: Array, y_e: Array, th_e: Array, v_r: Array, w_r: Array, kx: float, ky: float, kth: float
) -> tuple[Array, Array]:
    """Kanayama et al. (1990): v = v_r cos th_E + Kx x_E, w = w_r + v_r (Ky y_E + Kth sin th_E)."""
    s, c = sincos(th_e)
    return v_r * c + kx * x_e, w_r + v_r * (ky * y_e + kth * s)


def jiang(
    x_e: Array, y_e: Array, th_e: Array, v_r: Array, w_r: Array, c1: float, c2: float, gamma: float
) -> tuple[Array, Array]:
    """Jiang & Nijmeijer (1997): v = v_r cos th_E + c1 x_E,
    w = w_r + gamma v_r y_E sin(th_E)/th_E + c2 th_E."""
    return v_r * cos(th_e) + c1 * x_e, w_r + gamma * v_r * y_e * sinc(th_e) + c2 * th_e
