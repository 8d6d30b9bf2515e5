"""The in-process lockstep simulator: world + leader + every follower through agents.core.

Discrete time, the same as the distributed fleet (DESIGN.md). At tick k (t_k = k dt):

1. the mocap produces frame k; each body's last valid sample is held;
2. the leader commands its reference (v_L(t_k), w_L(t_k)) (zero when its own pose is older
   than the pose timeout, as the leader process does) and publishes its state predicted for
   t_k+1 (exact arc from its measured pose; standing still, v = w = 0, while it is blind), for
   the pinned followers to read at tick k+1;
3. every follower runs :func:`agents.core.law.law_step` on frame k, its neighbours' estimates
   published at tick k-1 (valid at t_k) and, if pinned, the leader state published at tick k-1;
   at tick 0 nothing has been published yet, so every link has weight 0 (the observers hold);
4. the world applies command(k) over [t_k, t_k+1).

A batch of M independent instances runs vectorised in one call: instance m uses its own initial
poses and its own mocap seed, and gives the same numbers as a single run with those.
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from agents.core.angles import sincos
from agents.core.errors import ParameterError
from agents.core.law import LawInputs, LawParams, LawState, law_step, outside_arena, pose_is_stale
from agents.core.observer import peers_mean
from agents.core.unicycle import unicycle_step
from deploy.scenario import Scenario
from mocap_sim import metrics
from mocap_sim.simfaults import BlindSchedule, KillSchedule, LinkSchedule
from mocap_sim.world import MocapModel, World

Array = npt.NDArray[np.float64]

GAINS_KEPT_MAX = 10_000_000  # per-body gains kept in a recorded trajectory (T x M x N x B), at most
MAX_TICKS = 50_000_000  # ticks x instances of a run (its per-tick metrics: 1.2 GB)
BLOCK = 512  # ticks between metric evaluations (at most)
BLOCK_BYTES = 4 << 20  # per-tick block buffers, in bytes (at least 16 ticks)


@dataclass
class Trajectory:
    """Everything recorded per tick (only for runs small enough to keep).

    Attributes (T ticks, M instances, N followers, R = 1 + N robots):
        poses: (T, M, R, 3) true poses, leader first.
        cmd: (T, M, R, 2) commands (v, w) applied over [t_k, t_k+1).
        est: (T, M, N, 5) leader estimates valid at t_k.
        gain_min, gain_max: (T, M, N) smallest/largest APF gain of each follower.
        stopped: (T, M, N) the pose watchdog zeroed the command.
        gains: (T, M, N, B) every APF gain s_ij (bodies in Scenario.body_ids order; a follower's
            own slot is NaN), or None for a run too large to keep them (GAINS_KEPT_MAX).
    """

    poses: Array
    cmd: Array
    est: Array
    gain_min: Array
    gain_max: Array
    stopped: Array
    gains: Array | None = None


@dataclass
class SimResult:
    """The outcome of a run (or a batch of runs)."""

    scenario: Scenario
    params: LawParams
    gain_mode: str
    t: Array  # (T,)
    E: Array  # (T, M)
    min_distance: Array  # (T, M)
    observer_error: Array  # (T, M)
    leader_ref: Array  # (T, 2) v_L(t), w_L(t)
    max_abs_v: Array  # (M,) over followers
    max_abs_w: Array  # (M,)
    wall_time_s: float
    initial_poses: Array  # (M, R, 3)
    seeds: list[int]
    trajectory: Trajectory | None = None
    extra: dict = field(default_factory=dict)
    # (M,) each instance's closest approach (metrics.closest_in_block): its tick and its pair's
    # index in metrics.pair_labels order, -1 when no distance was finite
    closest_tick: Array | None = None
    closest_pair_index: Array | None = None

    @property
    def n_instances(self) -> int:
        return int(self.E.shape[1])

    @property
    def collisions(self) -> Array:
        """(M,) ticks with a pair closer than r."""
        return np.sum(self.min_distance < self.params.apf.r, axis=0)

    def metrics(self, instance: int = 0) -> dict:
        """The metrics.json of one instance (keys documented in the README)."""
        out = summarise(
            scenario=self.scenario.name, controller=self.params.controller.name, gain=self.gain_mode,
            t=self.t, E=self.E[:, instance], min_dist=self.min_distance[:, instance],
            obs_err=self.observer_error[:, instance], r=self.params.apf.r, dt=self.params.dt,
            max_abs_v=float(self.max_abs_v[instance]), max_abs_w=float(self.max_abs_w[instance]),
            wall_time_s=self.wall_time_s,
        )
        # null, or the t from which E, a distance or an observer's error is NaN / inf: in the
        # simulator every body has a pose and every follower an estimate from t = 0
        out["diverged_at_s"] = metrics.diverged_at(self.t, self.E[:, instance], self.min_distance[:, instance],
                                                   self.observer_error[:, instance])
        if self.closest_tick is not None and self.closest_tick[instance] >= 0:
            sc = self.scenario
            labels = metrics.pair_labels(list(range(sc.n_followers + 1)), list(sc.obstacle_ids))
            out["closest_pair"] = labels[int(self.closest_pair_index[instance])]
            out["closest_at_s"] = round(float(self.t[self.closest_tick[instance]]), 6)
        return out


def summarise(
    *, scenario: str, controller: str, gain: str, t: Array, E: Array, min_dist: Array, obs_err: Array,
    r: float, dt: float, max_abs_v: float, max_abs_w: float, wall_time_s: float,
) -> dict:
    """metrics.json from per-tick series; shared by `formation sim` and `formation report`."""
    duration = metrics.simulated_seconds(t)
    return {
        "scenario": scenario,
        "controller": controller,
        "gain": gain,
        "duration_s": round(duration, 9),
        "dt_s": dt,
        "settle_time_s": metrics.settle_time(t, E, metrics.SETTLE_E),
        "observer_settle_time_s": metrics.settle_time(t, obs_err, metrics.SETTLE_OBSERVER),
        "min_distance_m": metrics.finite_min(min_dist),
        "collision_radius_m": r,
        "collisions": int(np.sum(min_dist < r)),
        # (SimResult.metrics sets the simulator's; a recording's NaN before a robot's first pose or
        # estimate is no divergence)
        "diverged_at_s": None,
        "final_E": float(E[-1]),
        "E_at": metrics.value_at(t, E),
        "max_abs_v": max_abs_v,
        "max_abs_w": max_abs_w,
        "wall_time_s": round(wall_time_s, 4),
        "sim_speed": round(duration / wall_time_s, 2) if wall_time_s > 0 else None,
    }


def _without_killed(inputs: LawInputs, gone, joining, m_inst: int, n: int, inst) -> LawInputs:
    """Tick k's inputs without the samples of the followers that did not step tick k-1 (``gone``:
    killed, or restarted on tick k), and with no link for a follower joining tick k."""
    if not gone and not joining:
        return inputs
    w = np.array(inputs.nb_weight, dtype=np.float64)
    pin = np.array(np.broadcast_to(inputs.pin, (m_inst, n))[inst], order="F")
    for r in gone:
        w[..., :, r - 1] = 0.0
    for r in joining:
        w[..., r - 1, :] = 0.0
        pin[..., r - 1] = 0.0
    return dataclasses.replace(inputs, nb_weight=w, pin=pin)


def _leader_message(pred, k: int, blind, v_ref, w_ref, vw_ref, est, rate):
    """What the leader publishes at tick k, for tick k+1, into ``est`` (M, 5) and ``rate``
    (M, 3), which it returns: its predicted pose ``pred`` and its reference then, or standing
    still where it is ``blind`` (as agents.leader), and the eq. (2) rates of that state."""
    v_next, w_next = v_ref[k + 1], w_ref[k + 1]
    est[:, :3] = pred
    if blind is None:
        est[:, 3:] = vw_ref[k + 1]
    else:
        v_next, w_next = np.where(blind, 0.0, v_next), np.where(blind, 0.0, w_next)
        est[:, 3] = v_next
        est[:, 4] = w_next
    sin, cos = sincos(pred[:, 2])
    np.multiply(v_next, cos, out=rate[:, 0])
    np.multiply(v_next, sin, out=rate[:, 1])
    rate[:, 2] = w_next
    return est, rate


def _join(joining, before: LawState, state: LawState, out, inputs: LawInputs, params: LawParams, lead,
          links, dead, k: int, scenario: Scenario, inst):
    """The followers restarted on tick k join it, as agents.follower does: the first estimate is
    the mean of the samples their peers publish of tick k (valid at t_k + dt, moved back to t_k
    along their rates; headings by their circular mean), or the scenario's if none counts; their
    APF gains gain_init; and they step tick k with no link."""
    dt = params.dt
    graph = scenario.graph
    t = k * dt
    stamp = t + dt
    gap = t - stamp
    est0, rate0, gain0 = before.est.copy(), before.rate.copy(), before.gain.copy()
    for r in joining:
        samples = []  # (est, rate), (..., 5), (..., 3): in the follower's link order (neighbours up, then the leader)
        for j in graph.neighbours(r):
            if j in dead or j in joining or (links is not None and not links.counts(r, j, k, stamp)):
                continue
            samples.append((state.est[..., j - 1, :], state.rate[..., j - 1, :]))
        if graph.is_pinned(r) and (links is None or links.counts(r, 0, k, stamp)):
            samples.append((lead[0][inst], lead[1][inst]))
        if samples:
            est0[..., r - 1, :], rate0[..., r - 1, :] = peers_mean(
                [(np.concatenate([e[..., :3] + gap * q, e[..., 3:]], axis=-1), q) for e, q in samples])
        else:  # (no peer heard: the scenario's estimate, no rate)
            est0[..., r - 1, :] = scenario.initial_estimates[r - 1]
            rate0[..., r - 1, :] = 0.0
        gain0[..., r - 1, :] = params.apf.gain_init
    joined, jout = law_step(LawState(est=est0, rate=rate0, gain=gain0), inputs, params)
    for r in joining:
        i = r - 1
        for now, new in ((state.est, joined.est), (state.rate, joined.rate), (state.gain, joined.gain)):
            now[..., i, :] = new[..., i, :]
        for name in ("v", "w", "stopped"):
            getattr(out, name)[..., i] = getattr(jout, name)[..., i]
    return state, out


def tick_count(duration: float, dt: float) -> int:
    """Ticks t_k = k dt of a run, up to the last one at or before the duration (as `formation
    mocap` stops): a duration that is not a whole number of steps ends on the tick before it."""
    return int(np.floor(duration / dt + 1e-9)) + 1


def check_size(n_ticks: int, m_inst: int) -> None:
    """Refuse (ParameterError) a run whose per-tick metrics would not fit in memory."""
    if n_ticks * m_inst > MAX_TICKS:
        raise ParameterError(f"{n_ticks} ticks x {m_inst} instance(s) is more than {MAX_TICKS:.0e} to keep the "
                             "per-tick metrics of: a shorter duration, a longer dt or a smaller batch")


def random_initial_poses(scenario: Scenario, n: int, seed: int) -> Array:
    """(n, 1 + N, 3) initial poses with followers drawn from the scenario's [randomize] box.

    Instance m draws from ``default_rng([seed, m])`` and rejects a follower closer than
    ``r + min_clearance_m`` to any body already placed (leader, obstacles, earlier followers).
    """
    spec = scenario.spec.randomize
    if spec is None:
        raise ValueError(f"scenario {scenario.name} has no [randomize] table for batch starts")
    base = scenario.initial_poses
    out = np.repeat(base[None], n, axis=0)
    clearance = scenario.spec.apf.r + spec.min_clearance_m
    for m in range(n):
        rng = np.random.default_rng([seed, m])
        placed = [base[0, :2], *scenario.obstacle_positions]
        for i in range(1, scenario.n_followers + 1):
            for _ in range(10_000):
                p = np.array([rng.uniform(*spec.x), rng.uniform(*spec.y)])
                if all(np.linalg.norm(p - q) > clearance for q in placed):
                    break
            else:
                raise ValueError(f"cannot place follower {i} with clearance {clearance} m in the box")
            placed.append(p)
            out[m, i] = (p[0], p[1], rng.uniform(*spec.theta))
    return out


def simulate(
    scenario: Scenario,
    *,
    dt: float | None = None,
    duration: float | None = None,
    controller: str | None = None,
    gain: str | None = None,
    initial_poses: Array | None = None,
    seeds: list[int] | None = None,
    record: bool | None = None,
    progress: Callable[[float], None] | None = None,
    quiet: bool = False,
) -> SimResult:
    """Run a scenario (or a batch of instances of it) in lockstep.

    Args:
        scenario: the checked scenario.
        dt: step (s); default the mocap period of the scenario.
        duration: simulated seconds; default the scenario's.
        controller: override the controller name (proposed, proposed-no-apf, kanayama, jiang).
        gain: override the APF gain mode (static or dynamic).
        initial_poses: (M, 1 + N, 3) starts of M instances; default the scenario's, M = 1.
        seeds: mocap seeds, one per instance; default scenario seed + m.
        record: keep the full trajectory; default when M * T * R is small.
        progress: called with the completed fraction after each block of ticks.
        quiet: no numpy floating-point warnings (the commands: a diverging run's summary says
            so; off by default, so that a test, where a warning is an error, sees a 0/0 in the law).
    """
    params = scenario.law_params(dt=dt, controller=controller, gain=gain)
    gain_mode = scenario.gain_mode(controller, gain)
    dt = params.dt
    duration = scenario.spec.duration_s if duration is None else duration
    # (the leader's reference was checked over the file's duration only; at the run's ticks: below)
    scenario.check_run(duration, dt, ticks=False)
    n_ticks = tick_count(duration, dt)
    poses0 = scenario.initial_poses[None] if initial_poses is None else np.asarray(initial_poses, float)
    m_inst = poses0.shape[0]
    check_size(n_ticks, m_inst)
    n = scenario.n_followers
    n_robots = n + 1
    seeds = seeds if seeds is not None else [scenario.spec.mocap.seed + k for k in range(m_inst)]
    mocap_spec = scenario.spec.mocap
    mocap = MocapModel(mocap_spec.noise_xy_m, mocap_spec.noise_theta_rad, mocap_spec.latency_frames, mocap_spec.dropout)
    world = World(poses0, scenario.obstacle_positions, mocap, seeds)
    n_bodies = world.n_bodies
    if record is None:
        record = m_inst * n_ticks * n_robots <= 20_000_000
    # Every per-instance array is stored like the world's (see mocap_sim.world): shape (M, ...),
    # Fortran order, so a column is contiguous and numpy loops run along the instance axis.
    F = np.asfortranarray

    t_all = np.arange(n_ticks) * dt
    v_ref, w_ref = scenario.reference_at(np.append(t_all, n_ticks * dt), dt)  # (checked: finite, fit for the wire)

    # The law takes any batch shape: a single instance goes without the instance axis (one
    # dimension fewer in every numpy call, which is what a small fleet pays for).
    inst = 0 if m_inst == 1 else slice(None)
    graph = scenario.graph
    adjacency = graph.adjacency
    no_links = np.zeros_like(adjacency)
    pin = F(np.broadcast_to(graph.pinning, (m_inst, n)))[inst]
    no_pin = np.zeros((m_inst, n), order="F")[inst]
    xi = scenario.xi
    # Arrays the law combines elementwise are given their full (M, ...) shape: numpy's fast path
    # for same-shape operands skips the broadcasting machinery (what a small fleet pays most).
    xi_f = F(np.broadcast_to(xi, (m_inst, n, 2)))[inst]
    # body_mask[i, b]: follower i counts body b (not itself).
    not_self = np.ones((m_inst, n, n_bodies), dtype=bool, order="F")
    not_self[:, np.arange(n), np.arange(1, n + 1)] = False
    not_self = not_self[inst]
    others = not_self if m_inst == 1 else not_self[0]  # (N, B): the bodies a follower's gains are for
    fresh_age = np.zeros((m_inst, n), order="F")[inst]  # pose_age when every pose is fresh
    # The fault plan's mocap dropouts (blind) and link faults (drops and losses), as a lockstep
    # fleet meets them (mocap_sim.simfaults); the other kinds act only in the fleet. A blind takes
    # the run off the ideal mocap's shortcut (which keeps no time a body was last seen).
    blinds = BlindSchedule(scenario, dt) or None
    links = LinkSchedule(scenario, dt) or None
    kills = KillSchedule(scenario, dt) or None
    ideal = mocap.ideal and blinds is None
    arena = params.arena  # (the leader's geofence here; the followers' is in the law)
    # With an ideal mocap and no latency the leader's measured pose is its true pose, and the arc
    # it predicts for t_k+1 is the world's own step of the leader (the same unicycle_step numbers).
    leader_from_world = ideal and mocap.latency_frames == 0

    state = LawState(
        est=F(np.repeat(scenario.initial_estimates[None], m_inst, axis=0))[inst],
        rate=np.zeros((m_inst, n, 3), order="F")[inst],
        gain=np.full((m_inst, n, n_bodies), params.apf.gain_init, order="F")[inst],
    )
    held = world.true_bodies().copy(order="K")
    last_seen = np.zeros((m_inst, n_bodies), order="F")
    seen_ever = np.zeros((m_inst, n_bodies), dtype=bool, order="F")
    # What the leader published at tick k-1 (valid at t_k): state and rates, written in place.
    leader_msg = np.zeros((m_inst, 5), order="F")
    leader_msg_rate = np.zeros((m_inst, 3), order="F")
    leader_in, leader_rate_in = leader_msg[inst][..., None, :], leader_msg_rate[inst][..., None, :]
    # A single instance hands the law the message on every follower's row (copied in after each
    # message): the law's elementwise operations with it then need no broadcast, which costs a
    # small fleet's tick more than the copy. A batch's operations run along its instance axis,
    # where the broadcast costs nothing: it keeps the views.
    spread = m_inst == 1
    if spread:
        leader_in, leader_rate_in = np.zeros((n, 5), order="F"), np.zeros((n, 3), order="F")

    E = np.empty((n_ticks, m_inst))
    min_dist = np.empty((n_ticks, m_inst))
    obs_err = np.empty((n_ticks, m_inst))
    max_v = np.zeros(m_inst)
    max_w = np.zeros(m_inst)
    obstacles_xy = scenario.obstacle_positions
    # Each instance's closest approach so far (distance, tick, robots' positions then), kept per
    # block: the pair and time of metrics.json without keeping a batch's trajectory.
    closest_d = np.full(m_inst, np.inf)
    closest_k = np.full(m_inst, -1)
    closest_xy = np.full((m_inst, n_robots, 2), np.nan)

    # Ticks per block: up to BLOCK, fewer for a big batch so that the block buffers stay a few
    # MB (written every tick, reread by the metrics: they stay in cache, no fresh pages).
    bytes_per_tick = 8 * m_inst * (n_robots * 5 + n * 5 + n * n_bodies * record)
    # (no longer than the run: a shorter run flushes once at its end either way)
    blk_len = int(min(BLOCK, max(16, BLOCK_BYTES // bytes_per_tick), n_ticks))

    def block(*shape: int, dtype: type = np.float64) -> Array:
        """(blk_len, *shape) buffer whose [j] slices are Fortran-ordered, like the arrays above."""
        buf = np.empty((blk_len,) + shape[::-1], dtype=dtype)
        return buf.transpose((0,) + tuple(range(len(shape), 0, -1)))

    blk_poses = block(m_inst, n_robots, 3)
    blk_est = block(m_inst, n, 5)
    blk_cmd = block(m_inst, n_robots, 2)
    blk_leader = block(m_inst, 5)  # true leader state, for the observer error
    traj_parts: list[tuple[Array, ...]] = []
    blk_gain = block(m_inst, n, n_bodies) if record else None
    keep_gains = record and n_ticks * m_inst * n * n_bodies <= GAINS_KEPT_MAX
    blk_stop = block(m_inst, n, dtype=bool) if record else None
    vw_ref = np.stack([v_ref, w_ref], axis=-1)
    # What a tick writes, as views made once: the block rows (tick j's est, gains, stopped in the
    # law's shape) and the command's columns (indexing anew costs numpy more than the copy).
    est_rows = [blk_est[i][inst] for i in range(blk_len)]
    pose_rows = list(blk_poses)
    cmd_rows = list(blk_cmd)
    gain_rows = [blk_gain[i][inst] for i in range(blk_len)] if record else None
    stop_rows = [blk_stop[i][inst] for i in range(blk_len)] if record else None
    cmd_v_l, cmd_w_l, cmd_v, cmd_w = world.cmd[:, 0, 0], world.cmd[:, 0, 1], world.cmd[inst, 1:, 0], world.cmd[inst, 1:, 1]
    # the followers' commands the world holds over the tick before, which an acceleration limit
    # ramps from (a killed follower's is 0: its robot stops, and a restarted one starts from rest)
    cmd_prev = world.cmd[inst, 1:] if params.controller.ramped else None

    def flush(k_end: int, count: int) -> None:
        k0 = k_end - count
        poses = blk_poses[:count]
        cmd = blk_cmd[:count]
        E[k0:k_end] = metrics.formation_error(poses, xi)
        min_dist[k0:k_end] = metrics.min_distance(poses[..., :2], obstacles_xy)
        d, kb = metrics.closest_in_block(min_dist[k0:k_end], poses[..., :2], obstacles_xy)
        closer = np.flatnonzero(d < closest_d)  # (strictly: the first tick of the smallest distance stays)
        if closer.size:
            closest_d[closer], closest_k[closer] = d[closer], k0 + kb[closer]
            closest_xy[closer] = poses[kb[closer], closer, :, :2]
        leader_true = blk_leader[:count]
        leader_true[..., :3] = poses[:, :, 0, :]
        leader_true[..., 3:] = cmd[:, :, 0, :]  # what the leader applied: its reference, or 0 when blind
        obs_err[k0:k_end] = metrics.observer_error(blk_est[:count], leader_true)
        for c, peak in ((0, max_v), (1, max_w)):
            np.maximum(peak, np.abs(cmd[:, :, 1:, c]).max(axis=0).max(axis=-1), out=peak)
        if record:
            assert blk_gain is not None and blk_stop is not None
            gains = blk_gain[:count]  # a follower's own slot (never used) is left out, as the fleet does
            parts = (poses, cmd, blk_est[:count], np.where(others, gains, np.inf).min(axis=-1),
                     np.where(others, gains, -np.inf).max(axis=-1), blk_stop[:count])
            if keep_gains:
                parts += (np.where(others, gains, np.nan),)
            traj_parts.append(tuple(p.copy(order="C") for p in parts))
        if progress is not None:
            progress(k_end / n_ticks)

    wall0 = time.perf_counter()
    j = 0
    # A diverging run (the summary says so) overflows: numpy's floating-point warnings would be
    # raw lines on stderr. One errstate around the loop: one per call would cost time every tick.
    with np.errstate(all="ignore") if quiet else contextlib.nullcontext():
        for k in range(n_ticks):
            t = k * dt
            frame, valid = world.frame()
            if blinds is not None and (seen := blinds.seen(k, n_bodies)) is not None:
                valid = valid & seen
            if ideal:
                held = frame  # every body in every frame: all poses fresh
                fresh = True
            elif valid.all():
                held = frame
                last_seen[:] = t
                seen_ever[:] = True
                fresh = True
            else:
                held = np.where(valid[..., None], frame, held)
                last_seen = np.where(valid, t, last_seen)
                seen_ever |= valid
                fresh = False
            # Leader: command its reference, publish its state predicted for t_k+1. Without a fresh
            # own pose for longer than the pose timeout, or outside the arena, it stops, like the
            # leader process.
            v_l, w_l = v_ref[k], w_ref[k]
            blind = None
            if not fresh or arena is not None:
                blind = np.zeros(m_inst, dtype=bool) if fresh else (
                    ~seen_ever[:, 0] | pose_is_stale(t - last_seen[:, 0], params.pose_timeout, dt))
                if arena is not None:
                    blind |= outside_arena(held[:, 0, :2], arena)
                if blind.any():
                    v_l = np.where(blind, 0.0, v_l)
                    w_l = np.where(blind, 0.0, w_l)
                else:
                    blind = None
            # Followers.
            first = k == 0
            if fresh:  # pose_age = t - last_seen = 0 and every body seen
                pose_age, body_mask = fresh_age, not_self
            else:
                pose_age = np.where(seen_ever[inst, 1:n_robots], t - last_seen[inst, 1:n_robots], np.inf)
                body_mask = not_self & seen_ever[inst, None, :]
            inputs = LawInputs(
                pose=held[inst, 1:n_robots].copy(order="F"),  # contiguous: cheaper for the law's column math
                pose_age=pose_age,
                xi=xi_f,
                bodies=held[inst, None, :, :2],
                body_mask=body_mask,
                nb_est=state.est[..., None, :, :],
                nb_rate=state.rate[..., None, :, :],
                nb_weight=no_links if first else adjacency,
                leader=leader_in,
                leader_rate=leader_rate_in,
                pin=no_pin if first else pin,
                cmd_prev=cmd_prev,
            )
            if links is not None and not first and (faulted := links.at(k)) is not None:
                inputs = dataclasses.replace(inputs, nb_weight=faulted[0],
                                             pin=F(np.broadcast_to(faulted[1], (m_inst, n)))[inst])
            dead, joining = (kills.dead(k), kills.joining(k)) if kills is not None else ((), ())
            if kills is not None and not first:
                inputs = _without_killed(inputs, kills.dead(k - 1), joining, m_inst, n, inst)
            est_rows[j][...] = state.est
            if record:
                gain_rows[j][...] = state.gain  # the gains this tick's command uses (as its estimate)
            before = state
            state, out = law_step(state, inputs, params)
            if not leader_from_world:
                pred = unicycle_step(held[:, 0], v_l, w_l, dt)
            if dead or joining:
                # a killed follower steps nothing (no command); a restarted one joins the tick
                # from its peers' samples of it (mocap_sim.simfaults.KillSchedule)
                for r in dead:
                    for now, was in ((state.est, before.est), (state.rate, before.rate), (state.gain, before.gain)):
                        now[..., r - 1, :] = was[..., r - 1, :]
                    out.v[..., r - 1] = 0.0
                    out.w[..., r - 1] = 0.0
                if joining:  # (the leader's message of this tick, which its loop writes after the world's step)
                    lead = _leader_message(unicycle_step(held[:, 0], v_l, w_l, dt) if leader_from_world else pred,
                                           k, blind, v_ref, w_ref, vw_ref, np.empty((m_inst, 5)), np.empty((m_inst, 3)))
                    state, out = _join(joining, before, state, out, inputs, params, lead, links, dead, k,
                                       scenario, inst)

            pose_rows[j][...] = world.robots
            cmd_v_l[...] = v_l
            cmd_w_l[...] = w_l
            cmd_v[...] = out.v
            cmd_w[...] = out.w
            cmd_rows[j][...] = world.cmd
            if record:
                stop_rows[j][...] = out.stopped
            world.step(dt)
            if leader_from_world:
                pred = world.robots[:, 0]
            _leader_message(pred, k, blind, v_ref, w_ref, vw_ref, leader_msg, leader_msg_rate)
            if spread:
                leader_in[...] = leader_msg
                leader_rate_in[...] = leader_msg_rate
            j += 1
            if j == blk_len:
                flush(k + 1, j)
                j = 0
        if j:
            flush(n_ticks, j)
    wall = time.perf_counter() - wall0

    trajectory = None
    if record:
        parts = list(zip(*traj_parts))
        trajectory = Trajectory(*(np.concatenate(p, axis=0) for p in parts))
    return SimResult(
        scenario=scenario, params=params, gain_mode=gain_mode, t=t_all, E=E, min_distance=min_dist,
        observer_error=obs_err, leader_ref=np.stack([v_ref[:n_ticks], w_ref[:n_ticks]], -1),
        max_abs_v=max_v, max_abs_w=max_w, wall_time_s=wall, initial_poses=poses0, seeds=seeds,
        trajectory=trajectory, closest_tick=closest_k,
        closest_pair_index=np.where(closest_k >= 0, metrics.closest_pair_at(closest_xy, obstacles_xy), -1),
    )
