"""Repulsive artificial potential field, eqs. (13)-(14), and the dynamic gain of eqs. (18)/(22).

Convention for the gain. Eq. (13) puts the gain inside the square,
``V = (min{0, s * f})^2 = s^2 f^2`` with ``f = (D^2 - R^2) / (D^2 - r^2)``, whose exact gradient is
``4 s^2 H (p_i - p_j)``; eq. (14) prints ``4 s H (p_i - p_j)``. We keep eq. (14), the form the
controller and the gain law use, and define the potential it is the exact gradient of:

    V_ij = s_ij * (min{0, f_ij})^2          for r < D_ij < R, else 0,
    grad_i V_ij = 4 s_ij H_ij (p_i - p_j),  H = (R^2 - r^2)(D^2 - R^2) / (D^2 - r^2)^3.

With the static gain s = 1 both readings coincide. H < 0 inside (r, R), so -grad_i V points from
j to i: subtracting it in eq. (15) moves robot i's target away from j.

Saturation (Assumption 3). H -> -inf as D -> r+, and already at D = 0.6 m with r = 0.33, R = 0.7
a single pair's gradient is 7.5 m: the gradient enters eq. (15) as a displacement of robot i's
target, so it must be bounded. Clipping each pair at one bound would flatten the field (every body
inside ~R would push equally hard, and a robot squeezed between two bodies would be pushed into
one of them by the other: measured here). :func:`repulsion` therefore sums the exact pair
gradients first, so the nearest body dominates, and clips the norm of the sum at
``push_ratio * |formation pull| + grad_margin``: close to a body the push beats the pull,
whatever its size.
V and its exact gradient are 0 outside (r, R) (eq. (13) gives 0 for D >= R; its formula changes
sign inside D < r); inside the collision circle the field is continued as an overwhelming push
away from the body, since the saturated field is at its bound as D -> r+ and letting it drop to 0
there would let the robot drive straight into the other body (measured here too).

Dynamic gain. Eq. (18) as printed mixes the world-frame E_j with robot-frame errors; eq. (22)
writes the update as ``4 H [(x_j - x_i) E_xi + (y_j - y_i) E_yi]``, which is what we implement.
That bracket is ``dE_i/ds_ij . E_i``; taken with the printed sign the update climbs ``|E_i|^2``,
a positive feedback: a robot pushed away from an obstacle raises its gain, which pushes it
further (the issue tracker records a naive version reaching E ~ 1e9 and collisions). We take the
descent direction,

    ds_ij/dt = -rate * 4 H_ij [(x_j - x_i) E_xi + (y_j - y_i) E_yi],

which raises s_ij while the formation pulls robot i towards j and lowers it once the pull points
away, and clamp s_ij to [s_min, s_max] (Assumption 3). ``sign=+1`` selects the printed sign, kept
for comparison only. See the README ("Choices where the paper is ambiguous").
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import numpy.typing as npt

from agents.core._np import FOUR, ONE, ZERO, einsum, k_not_inner, zero_d
from agents.core.errors import ParameterError

Array = npt.NDArray[np.float64]

# Floor on D^2 - r^2 in H, so that H stays finite (it is saturated anyway).
_DEN_FLOOR = 1e-12  # m^2
# Pair gradient (m) standing for a body inside the collision circle: beats any H in (r, R).
_INSIDE_PUSH = 1e40
# The same numbers as 0-d arrays, for the hot path (see agents.core._np).
_TINY, _FLOOR = np.array(1e-300), np.array(_DEN_FLOOR)


@dataclass(frozen=True)
class ApfParams:
    """Parameters of the repulsive field (section IV-B) and of the gain law.

    Attributes:
        r: collision radius (m); the paper uses 0.165 (QBot radius) or 0.33.
        R: detection radius (m), > r.
        push_ratio, grad_margin: the summed gradient is clipped at
            push_ratio * |formation pull| + grad_margin (m), Assumption 3 (see :func:`repulsion`).
        dynamic: dynamic gain (eq. (22)) or the static gain gain_init.
        gain_init: initial (or static) gain s_ij; the paper starts at 1.
        gain_min, gain_max: clamp of the dynamic gain, Assumption 3.
        gain_rate: scale of the dynamic-gain law (1 = as printed).
        gain_sign: -1 (default, descent on |E_i|^2, see module docstring) or +1 (printed).
    """

    r: float = 0.165
    R: float = 0.6
    push_ratio: float = 2.0
    grad_margin: float = 1.0
    dynamic: bool = True
    gain_init: float = 1.0
    gain_min: float = 0.1
    gain_max: float = 4.0
    gain_rate: float = 1.0
    gain_sign: float = -1.0

    def __post_init__(self) -> None:
        if not 0 < self.r < self.R:
            raise ParameterError(f"APF radii need 0 < r < R, got r={self.r}, R={self.R}")
        if not self.push_ratio >= 1:
            raise ParameterError(f"push_ratio must be >= 1 (the push must beat the pull), got {self.push_ratio}")
        if not self.grad_margin > 0:
            raise ParameterError(f"grad_margin must be > 0, got {self.grad_margin}")
        if not 0 < self.gain_min <= self.gain_init <= self.gain_max:
            raise ParameterError(
                "APF gains need 0 < gain_min <= gain_init <= gain_max, got "
                f"{self.gain_min}, {self.gain_init}, {self.gain_max}"
            )
        if self.gain_sign not in (-1.0, 1.0):
            raise ParameterError(f"gain_sign must be -1 or +1, got {self.gain_sign}")

    # Derived constants, computed once with the same float operations as the formulas use, as 0-d
    # arrays (numpy combines those with an array faster than a Python float, same arithmetic).
    @cached_property
    def r_sq(self) -> Array:
        return np.array(self.r * self.r)

    @cached_property
    def big_r_sq(self) -> Array:
        return np.array(self.R * self.R)

    @cached_property
    def h_scale(self) -> Array:
        """R^2 - r^2, the factor of H in eq. (14)."""
        return np.array(self.R * self.R - self.r * self.r)

    @cached_property
    def gain_descent(self) -> Array:
        """-(gain_sign * gain_rate * 4): the gain rate per unit H (diff . E_i), see gain_step_terms."""
        return np.array(-(self.gain_sign * self.gain_rate * 4.0))

    @cached_property
    def consts(self) -> tuple[Array, Array, Array, Array]:
        """push_ratio, grad_margin, gain_min, gain_max as 0-d arrays."""
        return tuple(np.array(x) for x in (self.push_ratio, self.grad_margin, self.gain_min, self.gain_max))


def h_coefficient(d2: Array, r: float, R: float) -> Array:
    """H of eq. (14) for squared distances d2, 0 outside (r, R)."""
    r2, big_r2 = r * r, R * R
    inside = (d2 > r2) & (d2 < big_r2)
    den = np.maximum(d2 - r2, _DEN_FLOOR)
    h = (big_r2 - r2) * (d2 - big_r2) / (den * den * den)
    return np.where(inside, h, 0.0)


def potential(p_i: Array, p_j: Array, gain: Array | float, r: float, R: float) -> Array:
    """V_ij = s * (min{0, f})^2 for r < D < R, else 0 (module docstring); shape (...,)."""
    d2 = np.sum((p_i - p_j) ** 2, axis=-1)
    r2, big_r2 = r * r, R * R
    inside = (d2 > r2) & (d2 < big_r2)
    f = (d2 - big_r2) / np.maximum(d2 - r2, _DEN_FLOOR)
    return np.where(inside, gain * f * f, 0.0)


def pair_gradient(p_i: Array, p_j: Array, gain: Array | float, r: float, R: float) -> Array:
    """Exact gradient of :func:`potential` w.r.t. p_i, eq. (14): 4 s H (p_i - p_j); (..., 2)."""
    diff = p_i - p_j
    h = h_coefficient(np.sum(diff * diff, axis=-1), r, R)
    return (4.0 * gain * h)[..., None] * diff


def repulsion(
    p_i: Array,
    p_j: Array,
    gain: Array,
    params: ApfParams,
    mask: Array | None,
    pull: Array,
) -> tuple[Array, Array]:
    """The repulsive term of eq. (15), sum_j grad_i V_ij, saturated (Assumption 3).

    The pair gradients of eq. (14) are summed unsaturated, so the nearest body dominates (H
    grows without bound as D -> r+); a body inside the collision circle (0 < D <= r) counts as
    an overwhelming push away from it. The norm of the sum is then clipped at
    ``push_ratio * |pull| + grad_margin``, with ``pull`` the formation part of E_i
    (x_hat_L - x_i + Xi): near a body the push always beats the pull (push_ratio >= 1) by at
    least ``grad_margin`` metres, however far the formation target is, and the term stays
    bounded.

    Args:
        p_i: (..., 1, 2) position of robot i (broadcast against the bodies).
        p_j: (..., B, 2) positions of the bodies around it.
        gain: (..., B) gains s_ij.
        params: radii and saturation.
        mask: (..., B) bool, which bodies count (False for i itself, unseen bodies), or None.
        pull: (..., 2) formation error without the APF term.

    Returns:
        (grad (..., 2), H (..., B)); H is 0 out of (r, R) and where masked.
    """
    return repulsion_terms(p_i - p_j, gain, params, mask, pull)


def repulsion_terms(
    diff: Array, gain: Array, params: ApfParams, mask: Array | None, pull: Array
) -> tuple[Array, Array]:
    """:func:`repulsion` from ``diff = p_i - p_j`` (..., B, 2), which :func:`gain_step_terms` reuses.

    Every quantity is evaluated with the same floating-point operations, in the same order, as
    the formulas of :func:`h_coefficient` and the module docstring (so the same numbers); the
    code only saves numpy calls and temporaries, which is what a small fleet's tick costs.
    """
    dx, dy = diff[..., 0], diff[..., 1]
    d2 = dx * dx
    den = dy * dy
    d2 += den  # = sum_k diff_k^2, as np.einsum would sum it
    r2, big_r2, coef = params.r_sq, params.big_r_sq, params.h_scale
    # H of eq. (14), (R^2 - r^2)(D^2 - R^2) / (D^2 - r^2)^3 inside (r, R), else 0: the upper
    # end by min{0, D^2 - R^2}, the lower end (and the mask) by `valid`. The floor keeps H finite.
    np.subtract(d2, r2, out=den)
    np.maximum(den, _FLOOR, out=den)
    num = d2 - big_r2
    np.minimum(num, ZERO, out=num)
    num *= coef  # (R^2 - r^2) * min{0, D^2 - R^2}
    den3 = den * den
    den3 *= den
    num /= den3
    valid = d2 > r2
    if mask is not None:
        valid = valid & mask
    h = np.where(valid, num, ZERO)
    scale = FOUR * gain  # pair gradient = scale * (p_i - p_j), eq. (14): 4 s H
    if scale.shape == h.shape:
        scale *= h
    else:
        scale = scale * h
    hit = ~valid if mask is None else mask ^ valid  # counted bodies with D <= r
    if np.count_nonzero(hit):  # (hit.any(): a reduction costs numpy twice as much)
        inner = hit & (d2 > 0)
        if inner.any():
            scale = np.where(inner, -_INSIDE_PUSH / np.sqrt(np.where(inner, d2, 1.0)), scale)
    grad = einsum("...b,...bk->...k", scale, k_not_inner(diff, -2))
    gx, gy = grad[..., 0], grad[..., 1]
    px, py = pull[..., 0], pull[..., 1]
    push_ratio, grad_margin, _, _ = params.consts
    norm = np.sqrt(gx * gx + gy * gy)
    bound = np.sqrt(px * px + py * py) * push_ratio + grad_margin
    clip = np.minimum(bound / np.maximum(norm, _TINY), ONE)  # min(1, bound / max(|grad|, 1e-300))
    gx *= clip  # grad *= clip[..., None], a column at a time: same-shape operands, no broadcast
    gy *= clip
    return grad, h


def gain_step(
    gain: Array, h: Array, p_i: Array, p_j: Array, e_world: Array, params: ApfParams, dt: float
) -> Array:
    """One step of the dynamic gain law (eq. (22) bracket, sign per module docstring).

    Args:
        gain: (..., B) current gains s_ij.
        h: (..., B) H coefficients from :func:`repulsion` (0 out of range).
        p_i: (..., 1, 2) robot position; p_j: (..., B, 2) bodies.
        e_world: (..., 2) world-frame tracking error E_i of eq. (15).
        params: gain law parameters; with ``dynamic=False`` the gain is returned unchanged.
        dt: step (s).

    Returns:
        (..., B) gains at the next tick, clamped to [gain_min, gain_max].
    """
    if not params.dynamic:
        return gain
    return gain_step_terms(gain, h, p_i - p_j, e_world, params, dt)


def gain_step_terms(gain: Array, h: Array, diff: Array, e_world: Array, params: ApfParams, dt: float) -> Array:
    """:func:`gain_step` from ``diff = p_i - p_j`` (..., B, 2), as :func:`repulsion_terms` has it."""
    if not params.dynamic:
        return gain
    # bracket = (p_j - p_i) . E_i = -(diff . E_i), and rate = k 4 H bracket with k = sign * rate:
    # (-k 4) H (diff . E_i) is the same float (negation is exact).
    # (diff_x E_x, diff_y E_y) in one broadcast of E_i over the bodies (numpy's iterator, about
    # 1 us a call on a small fleet, once instead of twice); F order: each product contiguous.
    prod = np.multiply(diff, e_world[..., None, :], order="F")
    dot = prod[..., 0]
    rate = prod[..., 1]
    dot += rate
    if rate.shape == np.shape(h):
        np.multiply(params.gain_descent, h, out=rate)
    else:
        rate = params.gain_descent * h
    rate *= dot
    rate *= zero_d(dt)
    if rate.shape == np.shape(gain):
        rate += gain
    else:
        rate = rate + gain
    _, _, gain_min, gain_max = params.consts
    np.maximum(rate, gain_min, out=rate)
    return np.minimum(rate, gain_max, out=rate)
