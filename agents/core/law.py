"""One tick of a follower: observers (3)-(6), APF (13)-(14), dynamic gain (22), control (15)-(17).

This is the one implementation of the control law. The in-process simulator calls
:func:`law_step` with every follower of a fleet (or of a batch of fleets) at once; a follower
process calls it with itself alone. Only the shapes differ:

=============  ==========================  =====================
argument       simulator (M fleets of N)    follower process
=============  ==========================  =====================
pose           (M, N, 3)                   (3,)
bodies         (M, 1, B, 2)                (B, 2)
body_mask      (N, B)                      (B,)
nb_est         (M, 1, N, 5)                (K, 5)
nb_weight      (N, N) adjacency            (K,)
gain           (M, N, B)                   (B,)
cmd_prev       (M, N, 2)                   (2,)
=============  ==========================  =====================

B counts every body the robot may meet (leader, followers, obstacles); the mask removes the
robot itself and bodies it has never seen. ``est``, ``rate`` and ``gain`` carry the full batch
shape (the other inputs broadcast against it); the simulator passes a single instance without
its M axis.

Speed. The numbers do not depend on the memory layout of the inputs, the time does: a tick is a
few hundred numpy calls, and numpy's fast path needs contiguous, same-shape operands. The
simulator therefore stores every (M, ..., C) array in Fortran order (instance axis fastest,
component axis slowest): a column such as ``est[..., TH]`` is then contiguous, and on a batch the
loops run along the instance axis rather than along a 2-, 3- or 5-long last axis.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import numpy.typing as npt

from agents.core import apf
from agents.core.apf import ApfParams
from agents.core.controller import ControllerParams, body_errors, control_law, tracking_error
from agents.core.observer import TH, V, W, ObserverParams, observer_step

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class LawParams:
    """Everything a follower's law needs besides its inputs."""

    observer: ObserverParams = field(default_factory=ObserverParams)
    apf: ApfParams = field(default_factory=ApfParams)
    controller: ControllerParams = field(default_factory=ControllerParams)
    dt: float = 0.01  # s
    pose_timeout: float = 0.03  # s: no fresh own pose for longer -> zero command (watchdog)
    arena: tuple[float, float, float, float] | None = None  # (x_min, x_max, y_min, y_max), m: the geofence

    @cached_property
    def stale_after(self) -> Array:
        """The age past which :func:`pose_is_stale` stops a follower, as a 0-d array (the same
        float it compares with)."""
        return np.array(stale_threshold(self.pose_timeout, self.dt))


@dataclass(frozen=True)
class LawState:
    """What a follower carries from one tick to the next.

    Attributes:
        est: (..., 5) leader estimate [x, y, theta, v, w] valid at the current tick.
        rate: (..., 3) estimate rate of the previous step (eq. (4)).
        gain: (..., B) APF gains s_ij.
    """

    est: Array
    rate: Array
    gain: Array


@dataclass(frozen=True)
class LawInputs:
    """What a follower reads at a tick (see the module docstring for shapes).

    Attributes:
        pose: own pose [x, y, theta] from mocap.
        pose_age: seconds since the own pose was last fresh (0 on a fresh frame).
        xi: formation offset Xi_i (world frame, m).
        bodies: positions of the bodies around.
        body_mask: which of them count.
        nb_est, nb_rate, nb_weight: neighbours' estimates, their rates and link weights a_im.
        leader, leader_rate, pin: leader state, its rates, and a_i0.
        cmd_prev: (..., 2) the command [v, w] the robot drove over the tick before, from which an
            acceleration limit ramps (ControllerParams.ramp; None: at rest). Read only when the
            controller has such a limit. The simulator passes the world's held commands; a
            follower process the one of its commands its frame says the world applied
            (agents.follower.FollowerNode._cmd_prev).
    """

    pose: Array
    pose_age: Array
    xi: Array
    bodies: Array
    body_mask: Array
    nb_est: Array
    nb_rate: Array
    nb_weight: Array
    leader: Array
    leader_rate: Array
    pin: Array
    cmd_prev: Array | None = None


@dataclass(frozen=True)
class LawOutput:
    """The command and what telemetry reports about how it was made.

    Attributes:
        v, w: command after actuator limits (speed, then acceleration) and the pose watchdog.
        e_world: (..., 2) E_i of eq. (15) (with the APF term for the proposed law).
        x_e, y_e, th_e: body-frame errors of eq. (16).
        grad: (..., 2) sum over bodies of the saturated APF gradient.
        stopped: (...,) bool, the watchdog zeroed the command.
        fenced: (...,) bool, the robot is outside the arena and its command is zero (None: no
            arena).
    """

    v: Array
    w: Array
    e_world: Array
    x_e: Array
    y_e: Array
    th_e: Array
    grad: Array
    stopped: Array
    fenced: Array | None = None


def outside_arena(xy, arena: tuple[float, float, float, float] | None):
    """The geofence: where positions ``xy`` (..., 2) lie outside ``arena`` (x_min, x_max, y_min,
    y_max); None without an arena. A robot outside stops (zero command) until it is moved back
    in: the followers here, the leader too (agents.leader, the simulator)."""
    if arena is None:
        return None
    x, y = xy[..., 0], xy[..., 1]
    return (x < arena[0]) | (x > arena[1]) | (y < arena[2]) | (y > arena[3])


def pose_is_stale(pose_age, pose_timeout: float, dt: float):
    """The pose watchdog (followers here, the leader process too): no fresh pose for *longer* than
    ``pose_timeout``. Ages are whole frames (t = k dt), compared free of rounding: an age of
    exactly 3 frames never trips a 3-frame watchdog, 3 frames and a bit do."""
    return pose_age > stale_threshold(pose_timeout, dt)


def stale_threshold(pose_timeout: float, dt: float) -> float:
    """The pose age past which :func:`pose_is_stale` trips (a millionth of a frame above the
    timeout: ages are whole frames)."""
    return pose_timeout + 1e-6 * dt


def law_step(state: LawState, inputs: LawInputs, params: LawParams) -> tuple[LawState, LawOutput]:
    """One tick of follower(s): command from the estimate at t_k, estimate and gains for t_k+1."""
    dt = params.dt
    est = state.est
    pose = inputs.pose
    p_i = pose[..., :2]
    ctl = params.controller

    # APF, eqs. (13)-(14): pair gradients, summed over the bodies around robot i.
    pull = tracking_error(est[..., :TH], p_i, inputs.xi, None)
    if ctl.uses_apf:
        # Fortran order: diff[..., 0] and diff[..., 1] are contiguous whatever the batch shape.
        diff = np.subtract(p_i[..., None, :], inputs.bodies, order="F")
        grad, h = apf.repulsion_terms(diff, state.gain, params.apf, inputs.body_mask, pull)
        e_world = pull - grad  # eq. (15)
        gain = apf.gain_step_terms(state.gain, h, diff, e_world, params.apf, dt)
    else:
        grad = np.zeros_like(p_i)
        e_world = pull
        gain = state.gain

    x_e, y_e, th_e = body_errors(e_world, pose[..., TH], est[..., TH])  # eq. (16)
    v, w = control_law(ctl, x_e, y_e, th_e, est[..., V], est[..., W])  # eq. (17)
    v, w = ctl.saturate(v, w)
    if ctl.ramped:
        v, w = ctl.ramp(v, w, inputs.cmd_prev, dt)
    stopped = inputs.pose_age > params.stale_after  # pose_is_stale, its threshold made once
    if np.count_nonzero(stopped):  # (stopped.any(): a reduction costs numpy twice as much)
        v = np.where(stopped, 0.0, v)
        w = np.where(stopped, 0.0, w)
    fenced = outside_arena(p_i, params.arena)
    if fenced is not None and fenced.any():
        v = np.where(fenced, 0.0, v)
        w = np.where(fenced, 0.0, w)

    est_next, rate = observer_step(
        est, state.rate, inputs.nb_est, inputs.nb_rate, inputs.nb_weight,
        inputs.leader, inputs.leader_rate, inputs.pin, params.observer, dt,
    )
    out = LawOutput(v=v, w=w, e_world=e_world, x_e=x_e, y_e=y_e, th_e=th_e, grad=grad, stopped=stopped, fenced=fenced)
    return LawState(est=est_next, rate=rate, gain=gain), out
