"""Distributed observers of the leader's state, eqs. (3)-(6).

Every follower i keeps an estimate of the leader, ``est = [x_hat, y_hat, theta_hat, v_hat, w_hat]``,
and the rate of its position/heading part, ``rate = [dx_hat, dy_hat, dtheta_hat]``. Eq. (4) feeds a
follower's neighbours' estimate *rates* into its own, so the rates are part of what a follower
shares with its neighbours.

Discrete time (DESIGN.md): at tick k follower i reads its neighbours' estimates valid at t_k and
the rates they used for their last step; a pinned follower also reads the leader's state at t_k.
It then computes its rate for [t_k, t_k+1) and its estimate at t_k+1. This module does one such
step for any number of followers at once: the in-process simulator calls it with every follower
of a fleet (or a batch of fleets), a follower process with itself alone.

* Position and heading, eqs. (3), (4): explicit Euler. ``-Gamma * e`` is a smooth contraction,
  without overshoot for Gamma * dt < 1 (0.04 with the paper's gains at 10 ms); with the rates
  relaxed (below) the step is stable on every graph while Gamma * dt < 2. Heading differences are
  wrapped to (-pi, pi] before they enter e_theta, and theta_hat is wrapped after the step.
* The neighbours' rates in eq. (4). Continuous-time eq. (4) is an algebraic loop (each rate
  depends on the neighbours' rates of the same instant); discretely a follower can only use
  the rates its neighbours shared at the previous tick, which makes the rates a Jacobi
  iteration of that loop, r_k = D^-1 (A r_k-1 + a_i0 r_L - Gamma e_k), D = diag(eta_i). On a
  bipartite graph (a chain, a grid) D^-1 A has an eigenvalue mu close to -1, and coupled with
  the Euler step of the position the undamped iteration is unstable once
  dt Gamma (1 - mu) > 2 (1 + mu) (a root of z^2 - (1 + mu - c) z + mu with c = dt Gamma (1 - mu)
  leaves the unit circle): measured, `formation new --followers 21` diverged (E ~ 1e3) at the
  paper's gains and 10 ms. The default therefore relaxes the step, r_k = (1 - omega) r_k-1 +
  omega * (the literal rate), with omega = ``rate_relaxation`` = 0.5: the iteration matrix
  (1 - omega) I + omega D^-1 A then has eigenvalues in [0, 1) on every graph, the fixed point
  (and so the continuous-time eq. (4)) is unchanged, and the consensus of the rates takes about
  twice as many ticks. Coupled with the position step it is stable on every graph while
  dt Gamma < 2 (the same polynomial, with a = (1 + mu) / 2 and c = dt Gamma (1 - mu) / 2, needs
  c < 2 (1 + a), tightest at mu = -1). ``rate_relaxation = 1`` is the literal form.
* Velocities, eqs. (5), (6): the ``sgn`` term of eq. (6) chatters under explicit Euler (the
  estimate overshoots by up to ``sigma * dt`` every tick and never settles). The default is the
  implicit (backward) Euler step of follower i's own update with its neighbours frozen over the
  step, with ``sgn`` read as the set-valued sign (``sgn(0) = [-1, 1]``). With
  ``c = sum_m a_im v_hat_m + a_i0 v_L`` and ``u* = c / eta_i`` (the point where e_v = 0) the step
  has the closed form ``v_hat+ = u* + soft(v_hat - u*, dt * sigma) / (1 + dt * kappa * eta_i)``,
  ``soft(d, s) = sign(d) * max(|d| - s, 0)``: it lands exactly on e_v = 0 once within reach and
  stays there, so no chattering. ``implicit=False`` gives the literal explicit form.
* ``eta_i = a_i0 + sum_m a_im`` counts only the links that are present (a stale or dropped
  neighbour has weight 0, and so does a pinned follower's lost leader link). A follower with
  every link gone (eta_i = 0) dead-reckons: its velocity estimates hold, and its position rate
  turns by its heading rate every step (the heading rate kept), so the estimate goes on along the
  arc a leader at constant (v, w) drives; at tick 0, with no rate yet, it holds.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import numpy.typing as npt

from agents.core._np import ONE, ZERO, einsum, k_not_inner, zero_d
from agents.core.angles import sincos, wrap_
from agents.core.errors import ParameterError

# Column layout of an estimate vector (also used on the wire and in recordings).
X, Y, TH, V, W = 0, 1, 2, 3, 4
N_EST = 5
N_RATE = 3

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class ObserverParams:
    """Observer gains (section V-A uses Gamma = 4, kappa = 1.5 or 1, sigma = 2 or 1).

    Attributes:
        gamma: (Gamma_x, Gamma_y, Gamma_theta) of eq. (4), > 0.
        kappa_v, kappa_w: linear gains of eq. (6), > 0.
        sigma_v, sigma_w: sign-term gains of eq. (6); must exceed the bounds rho_v, rho_w of
            Assumption 2 on |dv_L/dt|, |dw_L/dt|.
        implicit: chattering-free implicit step for eq. (6) (default) or the literal explicit one.
        rate_relaxation: omega in (0, 1] of the rate step of eq. (4) (module docstring); 1 is the
            literal, undamped form, unstable on large bipartite graphs.
    """

    gamma: tuple[float, float, float] = (4.0, 4.0, 4.0)
    kappa_v: float = 1.5
    kappa_w: float = 1.5
    sigma_v: float = 2.0
    sigma_w: float = 2.0
    implicit: bool = True
    rate_relaxation: float = 0.5

    def __post_init__(self) -> None:
        if not 0.0 < self.rate_relaxation <= 1.0:
            raise ParameterError(f"observer rate_relaxation must be in (0, 1], got {self.rate_relaxation}")
        values = {"gamma": min(self.gamma), "kappa_v": self.kappa_v, "kappa_w": self.kappa_w,
                  "sigma_v": self.sigma_v, "sigma_w": self.sigma_w}
        for name, value in values.items():
            if not value > 0:
                raise ParameterError(f"observer gain {name} must be > 0, got {value}")
        if len(self.gamma) != 3:
            raise ParameterError(f"gamma needs 3 values (x, y, theta), got {len(self.gamma)}")

    @cached_property
    def gamma_array(self) -> Array:
        return np.asarray(self.gamma, dtype=np.float64)

    @cached_property
    def gamma_factor(self) -> Array:
        """Gamma as a 0-d array when its three gains agree (the usual case: the same products,
        without broadcasting a (3,) array over the followers), else :attr:`gamma_array`."""
        g = self.gamma
        return np.array(float(g[0])) if g[0] == g[1] == g[2] else self.gamma_array

    @cached_property
    def kappa_array(self) -> Array:
        return np.array([self.kappa_v, self.kappa_w])

    @cached_property
    def sigma_array(self) -> Array:
        return np.array([self.sigma_v, self.sigma_w])

    def scaled(self, dt: float) -> tuple[Array, Array]:
        """(dt * sigma, dt * kappa), the same floats as inline, computed once per dt; 0-d arrays
        when the v and w gains agree (the usual case), else arrays [v, w]."""
        cache = self._scaled
        got = cache.get(dt)
        if got is None:
            if len(cache) >= 16:  # a world whose frame period keeps changing: stay bounded
                cache.clear()
            if self.sigma_v == self.sigma_w and self.kappa_v == self.kappa_w:
                got = (np.array(dt * self.sigma_v), np.array(dt * self.kappa_v))
            else:
                got = (dt * self.sigma_array, dt * self.kappa_array)
            cache[dt] = got
        return got

    @cached_property
    def relaxation(self) -> tuple[Array, Array]:
        """(omega, 1 - omega) of the rate step as 0-d arrays (the same floats)."""
        return np.array(self.rate_relaxation), np.array(1.0 - self.rate_relaxation)

    @cached_property
    def _scaled(self) -> dict[float, tuple[Array, Array]]:
        return {}




def observer_step(
    est: Array,
    rate: Array,
    nb_est: Array,
    nb_rate: Array,
    nb_weight: Array,
    leader: Array,
    leader_rate: Array,
    pin: Array,
    params: ObserverParams,
    dt: float,
) -> tuple[Array, Array]:
    """One observer step of eqs. (3)-(6) for a set of followers.

    Shapes broadcast: ``...`` is any batch shape (a follower, N followers, M fleets of N) and K
    the neighbour axis. The fleet simulator passes ``nb_est`` shaped (M, 1, N, 5) with
    ``nb_weight = A`` (N, N); a follower process passes its K neighbours and a 0/1 weight each.

    Args:
        est: (..., 5) own estimate at t_k; with ``rate``, it has the full batch shape (the other
            inputs broadcast against it, intermediate results are computed in place).
        rate: (..., 3) own rate of the previous step (used only to dead-reckon).
        nb_est: (..., K, 5) neighbours' estimates at t_k.
        nb_rate: (..., K, 3) neighbours' estimate rates (their previous step).
        nb_weight: (..., K) a_im in {0, 1}; 0 for a missing, stale or dropped link.
        leader: (..., 5) leader state [x_L, y_L, theta_L, v_L, w_L] at t_k (ignored where pin=0).
        leader_rate: (..., 3) [dx_L, dy_L, dtheta_L] at t_k.
        pin: (...,) a_i0 in {0, 1}: the leader link is present and fresh.
        params: observer gains.
        dt: step in seconds.

    Returns:
        (est at t_k+1, rate over [t_k, t_k+1)), shapes (..., 5) and (..., 3).
    """
    # Neighbour sums as contractions over K: sum_m a_im (z_i - z_m) = (sum_m a_im) z_i - sum_m a_im z_m
    # for every column but the heading, whose differences must be wrapped one by one.
    w_sum = np.add.reduce(nb_weight, axis=-1)  # (nb_weight.sum(axis=-1) without its Python wrapper)
    # sum_m a_im, a_i0 and eta_i on every column, laid out like est: the per-follower factors of
    # eqs. (3)-(6) then combine with same-shape operands (a broadcast one, (..., 1) against
    # (..., C), costs numpy its iterator, about 1 us a call on a small fleet); the same floats.
    w_f = np.empty_like(est)
    w_f[...] = w_sum[..., None]
    pin_f = np.empty_like(est)
    pin_f[...] = pin[..., None]
    eta_f = w_f + pin_f  # eta = w_sum + pin, (..., 5)
    s_est = _contract(nb_weight, nb_est, est)
    s_rate = _contract(nb_weight, nb_rate, rate)
    # (Fortran order: a single run's (1, N, K) then loops over its followers innermost, as a
    # batch's over its instances, and its sum over k needs no copy, agents.core._np.k_not_inner)
    d_th = wrap_(np.subtract(est[..., TH, None], nb_est[..., TH], order="F"))

    # eq. (3) and eq. (5): neighbourhood errors.
    diff_l = est - leader
    wrap_(diff_l[..., TH])
    diff_l *= pin_f
    e = w_f * est
    e -= s_est
    e += diff_l
    e_th = e[..., TH]
    einsum("...k,...k->...", nb_weight, k_not_inner(d_th, -1), out=e_th)
    e_th += diff_l[..., TH]

    live = eta_f > 0
    alive = np.count_nonzero(live) == live.size  # all(eta > 0): eta.min() > 0, nan included, without a reduction
    if not alive:
        eta_f[~live] = 1.0
    # eq. (4): position and heading rates, then explicit Euler.
    rate_new = _like(rate, np.multiply, pin_f[..., :TH + 1], leader_rate)
    rate_new += s_rate
    rate_new -= params.gamma_factor * e[..., :TH + 1]
    rate_new /= eta_f[..., :TH + 1]
    if params.rate_relaxation != 1.0:  # r_k = (1 - omega) r_k-1 + omega * (literal eq. (4)); see the module docstring
        omega, keep = params.relaxation
        rate_new *= omega
        rate_new += keep * rate
    if not alive:
        rate_new = np.where(live[..., :TH + 1], rate_new, _turned(rate, dt))
    out = np.empty_like(e)
    pos = out[..., :TH + 1]
    np.multiply(rate_new, zero_d(dt), out=pos)
    pos += est[..., :TH + 1]
    wrap_(out[..., TH])

    # eq. (6): velocity estimates.
    vel = est[..., V:]
    e_vel = e[..., V:]
    vel_new = out[..., V:]
    sigma_dt, kappa_dt = params.scaled(dt)
    if params.implicit:
        # d = v_hat - u* = e / eta; the step lands on u* + soft(d, dt sigma) / (1 + dt kappa eta).
        eta_vel = eta_f[..., V:]
        d = e_vel / eta_vel
        shrink = np.abs(d)
        shrink -= sigma_dt
        np.maximum(shrink, ZERO, out=shrink)
        shrink *= np.sign(d)
        den = _like(d, np.multiply, kappa_dt, eta_vel)
        den += ONE
        shrink /= den
        np.subtract(vel, d, out=vel_new)
        vel_new += shrink
    else:
        step = params.kappa_array * e_vel + params.sigma_array * np.sign(e_vel)
        step *= dt
        np.subtract(vel, step, out=vel_new)
    if not alive:
        vel_new[...] = np.where(live[..., V:], vel_new, vel)
    return out, rate_new


def _turned(rate: Array, dt: float) -> Array:
    """A follower with no link left dead-reckons (module docstring): its position rate turned by
    its heading rate over the step, as a leader's velocity turns on an arc, the heading rate kept.
    A settled estimate then follows a leader driving at constant (v, w) on its circle: within
    1 mm after 4 s of paper-avoidance's leader, where moving at the last rate alone went off along
    the tangent, 0.23 m (tests/unit/test_observer.py). A zero rate (tick 0, nothing heard yet)
    stays zero."""
    turn = rate[..., TH] * dt
    sin, cos = sincos(turn)
    out = np.empty_like(rate)
    out[..., X] = cos * rate[..., X] - sin * rate[..., Y]
    out[..., Y] = sin * rate[..., X] + cos * rate[..., Y]
    out[..., TH] = rate[..., TH]
    return out


def _contract(weight: Array, z: Array, like: Array) -> Array:
    """sum_k weight[..., k] z[..., k, :], summed in k order (agents.core._np.k_not_inner), laid
    out like ``like`` if it fits."""
    z = k_not_inner(z, -2)
    try:
        return einsum("...k,...kc->...c", weight, z, out=np.empty_like(like))
    except ValueError:  # the result has another shape than `like`
        return einsum("...k,...kc->...c", weight, z)


def _like(like: Array, ufunc: np.ufunc, a: Array, b: Array) -> Array:
    """ufunc(a, b) into an array laid out like ``like`` (numpy cannot infer a layout from a
    product of two broadcast operands), or a new one if the result has another shape."""
    try:
        return ufunc(a, b, out=np.empty_like(like))
    except ValueError:
        return ufunc(a, b)


def peers_mean(samples: list[tuple[Array, Array]]) -> tuple[Array, Array]:
    """A (re)started follower's first estimate and rate from its peers' samples, each (est
    (..., 5), rate (..., 3)) already moved to the tick it joins: their means, the headings' by
    their circular mean. The follower process (agents.follower, samples of shape (5,)) and the
    simulator's restarts (mocap_sim.sim, (M, 5) for M instances) both take it, and get the same
    bits for each instance: every mean is over the first axis of an array with a last axis of
    more than one element, which numpy sums in order whatever the shape. (The headings' mean was
    of complex numbers, a 1-d array in the process, which numpy sums pairwise from 4 samples on:
    an instance's restart differed from the process's in the last bit of its heading.)"""
    est = np.mean([e for e, _ in samples], axis=0)
    units = np.mean([np.stack(sincos(e[..., TH])[::-1], axis=-1) for e, _ in samples], axis=0)  # (..., 2): cos, sin
    est[..., TH] = np.arctan2(units[..., 1], units[..., 0])
    return est, np.mean([q for _, q in samples], axis=0)


def leader_rates(leader: Array) -> Array:
    """[dx_L, dy_L, dtheta_L] of a leader state [x, y, theta, v, w] through eq. (2); (..., 3)."""
    theta, v, w = leader[..., TH], leader[..., V], leader[..., W]
    sin, cos = sincos(theta)
    return np.stack([v * cos, v * sin, w], axis=-1)
