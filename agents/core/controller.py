"""The formation controller, eqs. (15)-(17), the paper's baselines, and actuator limits.

All functions are vectorised over any leading shape (a follower, a fleet, a batch of fleets).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import numpy.typing as npt

from agents.core.angles import cos, sincos, wrap
from agents.core.baselines import jiang, kanayama
from agents.core.errors import ParameterError

Array = npt.NDArray[np.float64]

# Defaults for a QBot 2e / Kobuki base.
V_MAX_QBOT = 0.7  # m/s
W_MAX_QBOT = np.pi  # rad/s

CONTROLLERS = ("proposed", "proposed-no-apf", "kanayama", "jiang")

# Below this |x| tanh(x)/x is evaluated by its series (relative error < 1e-16 there).
_TANHC_SERIES = 1e-3
_TANHC_SERIES_0D = np.array(_TANHC_SERIES)


def tanhc(x: Array) -> Array:
    """tanh(x)/x, continuous at 0 where it equals 1 (the removable singularity of eq. (17))."""
    x = np.asarray(x, dtype=np.float64)
    big = np.abs(x) >= _TANHC_SERIES_0D
    if np.count_nonzero(big) == big.size:  # (big.all(): a reduction costs numpy twice as much)
        return np.tanh(x) / x
    small = ~big
    out = np.tanh(x, out=np.empty_like(x))
    out /= x + small  # x + 1 where the series takes over below: never 0 / 0
    x2 = x[small] ** 2
    out[small] = 1.0 - x2 / 3.0 + 2.0 * x2 * x2 / 15.0
    return out


@dataclass(frozen=True)
class ControllerParams:
    """Gains and limits of the tracking laws.

    Attributes:
        name: one of CONTROLLERS. "proposed" is eq. (17) on the APF-shifted error of eq. (15);
            the others ignore the APF.
        alpha, beta: gains of eq. (17), > 0.
        kx, ky, ktheta: Kanayama et al. (1990) gains.
        c1, c2, gamma: Jiang & Nijmeijer (1997) gains.
        v_max, w_max: actuator limits applied after the law (inf: unsaturated; a scenario's are
            at most the wire's 1e3, see deploy.scenario.Scenario.law_params).
        accel_v_max, accel_w_max: acceleration limits (m/s^2, rad/s^2) applied after v_max,
            w_max: a command moves from the robot's last one by at most accel * dt a tick
            (:meth:`ramp`). inf (the default, and the paper's): no limit.
    """

    name: str = "proposed"
    alpha: float = 1.0
    beta: float = 1.0
    kx: float = 1.0
    ky: float = 4.0
    ktheta: float = 2.0
    c1: float = 1.0
    c2: float = 1.0
    gamma: float = 4.0
    v_max: float = V_MAX_QBOT
    w_max: float = W_MAX_QBOT
    accel_v_max: float = np.inf
    accel_w_max: float = np.inf

    def __post_init__(self) -> None:
        if self.name not in CONTROLLERS:
            raise ParameterError(f"controller must be one of {', '.join(CONTROLLERS)}, got {self.name!r}")
        for key in ("alpha", "beta", "kx", "ky", "ktheta", "c1", "c2", "gamma", "v_max", "w_max", "accel_v_max",
                    "accel_w_max"):
            value = getattr(self, key)
            if not value > 0:
                raise ParameterError(f"controller parameter {key} must be > 0, got {value}")

    @property
    def uses_apf(self) -> bool:
        return self.name == "proposed"

    @cached_property
    def alpha_0d(self) -> Array:
        """alpha as a 0-d array (see agents.core._np)."""
        return np.array(self.alpha)

    @cached_property
    def beta_0d(self) -> Array:
        return np.array(self.beta)

    @cached_property
    def limits_0d(self) -> tuple[Array, Array, Array, Array]:
        """-v_max, v_max, -w_max, w_max as 0-d arrays, for :meth:`saturate` (the same floats)."""
        return tuple(np.array(x) for x in (-self.v_max, self.v_max, -self.w_max, self.w_max))

    def saturate(self, v: Array, w: Array) -> tuple[Array, Array]:
        """Actuator limits |v| <= v_max, |w| <= w_max, applied after the law."""
        if self.v_max == np.inf and self.w_max == np.inf:
            return v, w
        lo_v, hi_v, lo_w, hi_w = self.limits_0d
        return _clip(v, lo_v, hi_v), _clip(w, lo_w, hi_w)

    @cached_property
    def ramped(self) -> bool:
        """Whether an acceleration limit is set (:meth:`ramp` changes commands)."""
        return self.accel_v_max != np.inf or self.accel_w_max != np.inf

    def ramp(self, v: Array, w: Array, last: Array | None, dt: float) -> tuple[Array, Array]:
        """Acceleration limits: v within last_v +- accel_v_max dt, w within last_w +-
        accel_w_max dt, where ``last`` (..., 2) is the command the robot drove over the tick
        before (None: at rest). Applied after :meth:`saturate`; since the last command is within
        the actuator limits too, so is the result. The paper's law has no such limit (its
        analysis assumes the commanded velocities are the robot's); a real base needs one, or its
        own ramp, where mocap noise near a body makes the law's commands jump (README, Measured
        figures). The watchdog's and the geofence's zero commands are not ramped (a stop)."""
        if last is None:
            last = np.zeros(np.shape(v) + (2,))
        out = []
        for x, prev, accel in ((v, last[..., 0], self.accel_v_max), (w, last[..., 1], self.accel_w_max)):
            if accel == np.inf:
                out.append(x)
            else:
                step = accel * dt
                out.append(_clip(x, prev - step, prev + step))
        return out[0], out[1]


def tracking_error(
    leader_xy_hat: Array, p_i: Array, xi: Array, grad_sum: Array | None
) -> Array:
    """World-frame error E_i of eq. (15a, b): x_hat_L - x_i + Xi^x - sum_j dV_ij/dx_i; (..., 2)."""
    e = leader_xy_hat - p_i + xi
    if grad_sum is not None:
        e = e - grad_sum
    return e


def body_errors(e_world: Array, theta_i: Array, theta_hat: Array) -> tuple[Array, Array, Array]:
    """Eq. (16): rotate E_i into robot i's frame; theta_E = wrap(theta_hat_L - theta_i) (15c)."""
    s, c = sincos(theta_i)
    ex, ey = e_world[..., 0], e_world[..., 1]
    # -s ex + c ey, written as c ey - s ex (the same float result, one operation fewer)
    return c * ex + s * ey, c * ey - s * ex, wrap(theta_hat - theta_i)


def control_law(
    params: ControllerParams,
    x_e: Array,
    y_e: Array,
    th_e: Array,
    v_hat: Array,
    w_hat: Array,
) -> tuple[Array, Array]:
    """(v, w) of the selected law, before actuator limits.

    proposed / proposed-no-apf, eq. (17):
        v = v_hat cos th_E + alpha x_E,  w = w_hat + beta th_E + tanh(th_E)/th_E * y_E * v_hat.
    kanayama, jiang: see :mod:`agents.core.baselines`, fed with v_r = v_hat, w_r = w_hat.
    """
    name = params.name
    if name in ("proposed", "proposed-no-apf"):
        v = v_hat * cos(th_e) + params.alpha_0d * x_e  # (cos th_E from a SIMD tangent: agents.core.angles)
        w = w_hat + params.beta_0d * th_e + tanhc(th_e) * y_e * v_hat
    elif name == "kanayama":
        v, w = kanayama(x_e, y_e, th_e, v_hat, w_hat, params.kx, params.ky, params.ktheta)
    else:
        v, w = jiang(x_e, y_e, th_e, v_hat, w_hat, params.c1, params.c2, params.gamma)
    return v, w


def _clip(x: Array, lo, hi) -> Array:
    return np.minimum(np.maximum(x, lo), hi)
