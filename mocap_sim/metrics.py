"""Run metrics, shared by `formation sim`, `formation report` and the fleet tests.

Every function is vectorised over leading axes (ticks, batch instances), so the simulator can
evaluate them per block of ticks and a recording can be evaluated in one call, with identical
numbers.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from agents.core.angles import wrap, wrap_

Array = npt.NDArray[np.float64]

SETTLE_E = 0.01  # the formation has settled once E(t) stays below this
SETTLE_OBSERVER = 0.05  # every observer error component stays below this
E_AT_FIRST = 5.0  # E_at: E at 5 s, then every E_AT_EVERY seconds (10, 20, 30, ...) to the end
E_AT_EVERY = 10.0
_PAIRWISE_MAX = 12  # robots up to which min_distance goes pair by pair


def formation_error(poses: Array, xi: Array) -> Array:
    """E(t) of section V-A-1: sum_i (x_i - x_L - Xi_x)^2 + (y_i - y_L - Xi_y)^2 + (theta_i - theta_L)^2.

    Args:
        poses: (..., 1 + N, 3) true poses, leader first.
        xi: (N, 2) formation offsets.

    Returns:
        (...,) E, with heading differences wrapped.

    Summed follower by follower, each follower's (e_x^2 + e_y^2) + e_theta^2 added to the total
    in follower order: the dashboard's E (dashboard.model) is the same sum, and an elementwise
    sum in a fixed order gives the same E whatever the shape and memory layout of ``poses``
    (a batch's instances, a single run, a recording). A follower's terms are column operations,
    contiguous along a batch's instance axis.
    """
    xi = np.asarray(xi, dtype=np.float64)
    lead = poses[..., 0, :]
    d_th = np.subtract(poses[..., 1:, 2], lead[..., 2, None])
    wrap_(d_th)
    total = None
    for i in range(poses.shape[-2] - 1):
        ex = np.subtract(poses[..., i + 1, 0], lead[..., 0])
        ex -= xi[i, 0]
        ey = np.subtract(poses[..., i + 1, 1], lead[..., 1])
        ey -= xi[i, 1]
        ex *= ex
        ey *= ey
        ex += ey
        th = d_th[..., i]
        ex += th * th
        if total is None:
            total = ex
        else:
            total += ex
    if total is None:
        return np.zeros(poses.shape[:-2])
    return total


def formation_errors(poses: Array, xi: Array) -> Array:
    """Per-follower errors (e_x, e_y, e_theta) of section V-A-1 (Figs. 9, 13): (..., N, 3).

    e_x = x_L - x_i + Xi_x, e_y = y_L - y_i + Xi_y, e_theta = theta_L - theta_i (wrapped).
    """
    leader = poses[..., :1, :]
    e = np.empty(poses.shape[:-2] + (poses.shape[-2] - 1, 3))
    e[..., :2] = leader[..., :2] - poses[..., 1:, :2] + xi
    e[..., 2] = wrap(leader[..., 2] - poses[..., 1:, 2])
    return e


def pair_distances(robots_xy: Array, obstacles_xy: Array) -> Array:
    """Centre distances of every robot-robot and robot-obstacle pair: (..., P).

    Pairs are ordered robot-robot (i < j) then robot-obstacle, as :func:`pair_labels` names them.
    """
    return np.sqrt(_pair_d2(robots_xy, obstacles_xy))


def _pair_d2(robots_xy: Array, obstacles_xy: Array) -> Array:
    n = robots_xy.shape[-2]
    ii, jj = np.triu_indices(n, k=1)
    d = robots_xy[..., ii, :] - robots_xy[..., jj, :]
    rr = d[..., 0] ** 2 + d[..., 1] ** 2
    if obstacles_xy.shape[-2] == 0:
        return rr
    o = robots_xy[..., :, None, :] - obstacles_xy[..., None, :, :]
    ro = o[..., 0] ** 2 + o[..., 1] ** 2
    return np.concatenate([rr, ro.reshape(ro.shape[:-2] + (-1,))], axis=-1)


def pair_indices(n_robots: int, n_obstacles: int) -> tuple[Array, Array]:
    """The pairs of :func:`pair_distances`, in its order, as indices (a, b) into the bodies
    [robots..., obstacles...]: robot-robot (i < j), then every robot with every obstacle."""
    ii, jj = np.triu_indices(n_robots, k=1)
    a = np.concatenate([ii, np.repeat(np.arange(n_robots), n_obstacles)])
    b = np.concatenate([jj, n_robots + np.tile(np.arange(n_obstacles), n_robots)])
    return a, b


def pair_labels(robot_ids: list[int], obstacle_ids: list[int]) -> list[str]:
    """Names of the pairs of :func:`pair_distances`: "0-1" for robots, "2-o100" for obstacles."""
    n = len(robot_ids)
    names = [str(r) for r in robot_ids] + [f"o{o}" for o in obstacle_ids]
    return [f"{names[i]}-{names[j]}" for i, j in zip(*pair_indices(n, len(obstacle_ids)))]


def closest_in_block(dist: Array, robots_xy: Array, obstacles_xy: Array) -> tuple[Array, Array]:
    """Each instance's closest approach over a block of ticks, as a run's report finds it
    (mocap_sim.report.RunData.closest_pair): the first tick of the smallest finite pair distance
    (:func:`closest_pair_at` then names its pair).

    Args:
        dist: (T, M) :func:`min_distance` of the block's ticks.
        robots_xy: (T, M, R, 2) the robots' positions at those ticks.
        obstacles_xy: (O, 2).

    Returns:
        (M,) distance and (M,) tick in the block (inf and -1 where no distance is finite).
    """
    # argmin takes a NaN for the smallest: a column with a NaN (or with no finite distance at
    # all) is not finite here
    k_out = np.argmin(dist, axis=0)
    d_out = dist[k_out, np.arange(dist.shape[1])]
    ms = np.flatnonzero(~np.isfinite(d_out))
    if ms.size:  # a diverged run: every pair of every tick, the finite ones only, as the report
        # takes them (a tick with a NaN pair can have a finite closest one)
        pairs = pair_distances(robots_xy[:, ms], obstacles_xy)  # (T, S, P)
        flat = np.where(np.isfinite(pairs), pairs, np.inf).min(axis=-1)  # (T, S)
        k = np.argmin(flat, axis=0)
        d = flat[k, np.arange(ms.size)]
        ok = np.isfinite(d)
        d_out[ms], k_out[ms] = np.where(ok, d, np.inf), np.where(ok, k, -1)
    return d_out, k_out


def closest_pair_at(robots_xy: Array, obstacles_xy: Array) -> Array:
    """The pair (index in :func:`pair_labels` order) of the smallest finite distance, the first
    of them on a tie, as :meth:`mocap_sim.report.RunData.closest_pair` picks it at its tick.

    Args:
        robots_xy: (..., R, 2) positions at the closest approach's tick.

    Returns:
        (...,) pair indices (-1 where no pair's distance is finite).
    """
    pairs = pair_distances(robots_xy, obstacles_xy)
    pairs = np.where(np.isfinite(pairs), pairs, np.inf)
    j = np.argmin(pairs, axis=-1)
    return np.where(np.isfinite(np.take_along_axis(pairs, j[..., None], -1)[..., 0]), j, -1)


def finite_min(values: Array) -> float | None:
    """The smallest finite value, or None when there is none. A recording's first ticks can have
    no pose of some robot yet (a tracker that starts late): NaN there, which is no distance."""
    values = np.asarray(values, dtype=np.float64)
    finite = values[np.isfinite(values)]
    return float(finite.min()) if finite.size else None


def finite_max(values: Array) -> float | None:
    """The largest finite value, or None (see :func:`finite_min`)."""
    values = np.asarray(values, dtype=np.float64)
    finite = values[np.isfinite(values)]
    return float(finite.max()) if finite.size else None


def min_distance(robots_xy: Array, obstacles_xy: Array) -> Array:
    """Smallest centre distance between two robots or a robot and an obstacle: (...,).

    The minimum of :func:`pair_distances` (the same squared distances, so the same numbers),
    without building the (..., P) array of pairs: pair by pair for a few robots, robot i against
    robots i+1.. at a time for many.
    """
    x, y = robots_xy[..., 0], robots_xy[..., 1]
    n = x.shape[-1]
    obstacles_xy = np.asarray(obstacles_xy, dtype=np.float64)
    n_obs = obstacles_xy.shape[-2]
    best = None
    if n <= _PAIRWISE_MAX:
        for i in range(n):
            xi, yi = x[..., i], y[..., i]
            others = [(x[..., j], y[..., j]) for j in range(i + 1, n)]
            others += [(obstacles_xy[..., q, 0], obstacles_xy[..., q, 1]) for q in range(n_obs)]
            for xj, yj in others:
                dx = xi - xj
                dy = yi - yj
                d2 = dx * dx
                d2 += dy * dy
                best = _running_min(best, d2)
    else:
        for i in range(n - 1):
            dx = x[..., i, None] - x[..., i + 1:]
            dy = y[..., i, None] - y[..., i + 1:]
            d2 = dx * dx
            d2 += dy * dy
            best = _running_min(best, d2.min(axis=-1))
        for q in range(n_obs):
            dx = x - obstacles_xy[..., q, None, 0]
            dy = y - obstacles_xy[..., q, None, 1]
            d2 = dx * dx
            d2 += dy * dy
            best = _running_min(best, d2.min(axis=-1))
    if best is None:
        raise ValueError("min_distance needs two robots, or a robot and an obstacle")
    return np.sqrt(best)


def _running_min(best: Array | None, new: Array) -> Array:
    if best is None:
        return new
    return np.minimum(best, new, out=best if isinstance(best, np.ndarray) and best.shape == np.shape(new) else None)


def observer_error(est: Array, leader_state: Array, *, skip_unknown: bool = False) -> Array:
    """Largest observer error over followers and components: (...,).

    Args:
        est: (..., N, 5) estimates [x, y, theta, v, w].
        leader_state: (..., 5) true leader [x, y, theta, v, w].
        skip_unknown: leave out a follower whose estimate is NaN (a recording where it published
            none for a while), NaN only where no follower has one. Without it (the simulator, where
            a NaN estimate is a blown-up observer) any NaN makes the error NaN.
    """
    # One component at a time (the maximum does not depend on the order): no (..., N, 5) array
    # and no reduction over two small axes, which numpy does slowly on a batch.
    best = None
    for c in range(est.shape[-1]):
        d = est[..., c] - leader_state[..., c, None]
        if c == 2:
            wrap_(d)
        np.abs(d, out=d)
        top = np.fmax if skip_unknown else np.maximum  # fmax: NaN (unknown) loses to any number
        m = top.reduce(d, axis=-1)
        best = m if best is None else top(best, m, out=best if isinstance(best, np.ndarray) else None)
    return best


def diverged_at(t: Array, *series: Array) -> float | None:
    """The first t at which any of ``series`` ((T,) each) is not finite (NaN or inf: a run whose
    states blew up, e.g. an explicit observer with too high a gain for its step), or None. From
    then on its min distance and collisions count nothing (NaN compares false)."""
    bad = np.zeros(len(t), dtype=bool)
    for s in series:
        bad |= ~np.isfinite(np.asarray(s, dtype=np.float64))
    k = np.flatnonzero(bad)
    return round(float(t[k[0]]), 6) if k.size else None


def settle_time(t: Array, series: Array, threshold: float) -> float | None:
    """First t after which ``series < threshold`` holds to the end; None if it never settles.

    Args:
        t: (T,) times; series: (T,) values.
    """
    below = np.asarray(series) < threshold
    if below.size == 0 or not below[-1]:
        return None
    above = np.flatnonzero(~below)
    first = 0 if above.size == 0 else above[-1] + 1
    return round(float(t[first]), 6)


def e_at_times(t_end: float) -> list[float]:
    """The times of ``E_at``: 5 s, then 10, 20, 30, ... s, up to ``t_end`` (included)."""
    times = [E_AT_FIRST] if E_AT_FIRST <= t_end + 1e-9 else []
    k = 1
    while k * E_AT_EVERY <= t_end + 1e-9:
        times.append(k * E_AT_EVERY)
        k += 1
    return times


def last_segment(t: Array) -> int:
    """Index where the last run of a time series starts: 0, or the tick after the last world
    reset (where t falls back) in a recording."""
    back = np.flatnonzero(np.diff(t) < 0)
    return int(back[-1] + 1) if back.size else 0


def run_of(t: Array, k: int) -> int:
    """Which run (1, 2, ...) of a recording tick k belongs to: 1 + the world resets (t falls
    back) at or before it."""
    return 1 + int(np.count_nonzero(np.diff(t[:k + 1]) < 0))


def simulated_seconds(t: Array) -> float:
    """Simulated time a series covers: t[-1] - t[0], or, across world resets (t falls back), the
    sum of each run's span."""
    if len(t) < 2:
        return 0.0
    steps = np.diff(t)
    return float(np.sum(steps[steps > 0]))


def value_at(t: Array, series: Array, times: list[float] | None = None) -> dict[str, float]:
    """Series sampled at the given times (default :func:`e_at_times`; the nearest tick at or
    before), for times inside the run: from its first tick to its last. A recording with world
    resets is sampled in its last run (the one that ends the recording)."""
    k0 = last_segment(t)
    t, series = t[k0:], series[k0:]
    out: dict[str, float] = {}
    if len(t) == 0:
        return out
    if times is None:
        # e_at_times(t[-1]), but only the marks with a tick within E_AT_EVERY before them: a frame
        # stamped 1e12 s (valid on the wire) made that 10^11 marks, a report that never ended
        # and took gigabytes; a run of frames every tick gives the same marks
        marks = np.unique(np.ceil(t / E_AT_EVERY - 1e-12).astype(np.int64))
        times = ([E_AT_FIRST] if t[0] - 1e-9 <= E_AT_FIRST <= t[-1] + 1e-9 else []) + [
            float(k * E_AT_EVERY) for k in marks if k >= 1]
    for when in times:
        if when < t[0] - 1e-9 or when > t[-1] + 1e-9:
            continue
        k = int(np.searchsorted(t, when + 1e-9) - 1)
        out[f"{when:g}"] = float(series[k])
    return out
