"""Where the dashboard's camera starts: far enough back to frame the whole scenario. No viser.

The camera looks at the robots' centre (:func:`robots_centre`, the middle of their extent: the
point the "Follow the fleet" view keeps looking at) from a fixed direction,
:data:`CAMERA_DIRECTION` (from the -y side, 55 degrees up: the rings stay nearly round), and
:func:`fit_distance` finds the smallest distance at which every point of the scenario is on
screen: each body's start (with its detection circle R and its label), and the leader's path
over the run (integrated from the scenario's v_L(t), w_L(t)) as far as :data:`REACH_M` from that
centre, so a leader that drives off for tens of metres does not shrink the fleet to dots.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from agents.core.unicycle import unicycle_step

Array = npt.NDArray[np.float64]

CAMERA_DIRECTION = np.array([-0.4, -4.5, 6.4]) / np.linalg.norm([-0.4, -4.5, 6.4])  # look-at -> camera, 55 deg up
FOV_Y = math.radians(75.0)  # viser's (three.js's) vertical field of view
ASSUMED_ASPECT = 892 / 800  # the canvas of a 1280 x 800 window beside the docked large panel
REACH_M = 8.0  # the leader's path is framed this far from the robots' centre at most
MARGIN = 0.9  # the scene fills at most this fraction of the half-width / half-height
DISTANCE_M = (3.0, 40.0)  # the camera distance is kept within these
LABEL_Z_M = 0.4  # height of the bodies' labels (dashboard.render.Z_LABEL)
PATH_STEP_S = 0.05  # integration step of the leader's path
PATH_MAX_S = 300.0  # the leader's path is framed over this much of the run at most
RING_POINTS = 12  # points on each framed circle R


def robots_centre(xy: npt.ArrayLike) -> Array:
    """The middle of the robots' extent (the centre of their bounding box), (2,): a robot far
    from the others pulls it as much as a crowd does, so the view keeps every robot in sight."""
    p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    if p.shape[0] == 0:
        raise ValueError("no robots to centre on")
    return (p.min(axis=0) + p.max(axis=0)) / 2


def leader_path(pose0: npt.ArrayLike, v, w, duration: float, dt: float = PATH_STEP_S) -> Array:
    """The leader's positions from ``pose0`` (x, y, theta) under v(t), w(t) (vectorised functions
    of t, as :meth:`deploy.scenario.Scenario.reference` gives), every ``dt`` over [0, duration]:
    (K, 2). The world's own kinematics (agents.core.unicycle), inputs held over each step."""
    t = np.arange(0.0, max(float(duration), 0.0) + dt / 2, dt)
    vs, ws = np.asarray(v(t[:-1]), np.float64), np.asarray(w(t[:-1]), np.float64)
    pose = np.asarray(pose0, dtype=np.float64)[:3].copy()
    out = np.empty((len(t), 2))
    out[0] = pose[:2]
    for k in range(len(t) - 1):
        pose = unicycle_step(pose, vs[k], ws[k], dt)
        out[k + 1] = pose[:2]
    return out


def circle_points(centres: npt.ArrayLike, radius: float, n: int = RING_POINTS) -> Array:
    """n points on a circle of ``radius`` around each (x, y) centre, on the ground: (C n, 3)."""
    c = np.asarray(centres, dtype=np.float64).reshape(-1, 2)
    th = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    ring = radius * np.column_stack([np.cos(th), np.sin(th)])
    xy = (c[:, None, :] + ring[None, :, :]).reshape(-1, 2)
    return np.column_stack([xy, np.zeros(xy.shape[0])])


def body_points(bodies_xy: npt.ArrayLike, R: float) -> Array:
    """What framing a body means: its circle R on the ground and its label above it: (B (n + 1), 3)."""
    xy = np.asarray(bodies_xy, dtype=np.float64).reshape(-1, 2)
    labels = np.column_stack([xy, np.full(xy.shape[0], LABEL_Z_M)])
    return np.vstack([circle_points(xy, R), labels])


def scenario_framing(scenario, reach_m: float = REACH_M) -> tuple[Array, Array]:
    """The points to frame for a scenario and the point to look at: ((P, 3), (3,)).

    The look-at is the robots' start centre (:func:`robots_centre`); the points are every start (robots and obstacles)
    with its circle R and label, and the leader's path over the scenario's duration (each point
    with its circle R) where it lies within ``reach_m`` of that centre.
    """
    poses = np.asarray(scenario.initial_poses, dtype=np.float64).reshape(-1, 3)
    centre = np.array([*robots_centre(poses[:, :2]), 0.0])
    R = float(scenario.spec.apf.R)
    starts = np.vstack([poses[:, :2], np.asarray(scenario.obstacle_positions, dtype=np.float64).reshape(-1, 2)])
    v, w = scenario.reference()
    # (at most PATH_MAX_S of it: the path is framed within REACH_M anyway, and a long scenario
    # would cost the dashboard's start a Python step per PATH_STEP_S)
    path = leader_path(poses[0], v, w, min(scenario.spec.duration_s, PATH_MAX_S))
    path = path[np.hypot(*(path - centre[:2]).T) <= reach_m]
    path = path[::max(1, path.shape[0] // 400)]  # a few hundred points are plenty
    return np.vstack([body_points(starts, R), circle_points(path, R, 8)]), centre


def fit_distance(points: npt.ArrayLike, look_at: npt.ArrayLike, direction: npt.ArrayLike = CAMERA_DIRECTION,
                 fov_y: float = FOV_Y, aspect: float = ASSUMED_ASPECT, margin: float = MARGIN,
                 near: float = 0.2) -> float:
    """The smallest distance from ``look_at`` along ``direction`` (toward the camera) at which a
    perspective camera looking at ``look_at`` (z up) has every point on screen.

    A point at offset s from the look-at, seen from distance d, lies at depth s.f + d along the
    view axis f = -direction and at s.r, s.u across it (r, u: the screen's right and up), which do
    not depend on d; it is on screen once |s.r| <= margin tan(fov_x / 2) depth and
    |s.u| <= margin tan(fov_y / 2) depth, so each point bounds d from below in closed form.

    Args:
        points: (P, 3) world points (m).
        look_at: (3,) the point the camera looks at.
        direction: (3,) from the look-at toward the camera (any length; not vertical).
        fov_y: vertical field of view (rad).
        aspect: width / height of the canvas.
        margin: fraction of the half-width / half-height the points may fill.
        near: every point stays at least this far in front of the camera (m).

    Returns:
        The distance (m); ``near`` for no points.
    """
    u = np.asarray(direction, dtype=np.float64)
    u = u / np.linalg.norm(u)
    f = -u
    right = np.cross(f, [0.0, 0.0, 1.0])
    if np.linalg.norm(right) < 1e-9:
        raise ValueError("the camera direction must not be vertical")
    right /= np.linalg.norm(right)
    up = np.cross(right, f)
    s = np.asarray(points, dtype=np.float64).reshape(-1, 3) - np.asarray(look_at, dtype=np.float64)
    if s.shape[0] == 0:
        return float(near)
    tan_y = math.tan(fov_y / 2) * margin
    tan_x = math.tan(fov_y / 2) * aspect * margin
    ahead = s @ f
    need = np.maximum.reduce([np.abs(s @ right) / tan_x, np.abs(s @ up) / tan_y, np.full(s.shape[0], near)]) - ahead
    return float(max(need.max(), near))


def camera_offset(points: npt.ArrayLike, look_at: npt.ArrayLike, *, aspect: float = ASSUMED_ASPECT,
                  fov_y: float = FOV_Y, direction: npt.ArrayLike = CAMERA_DIRECTION,
                  limits: tuple[float, float] = DISTANCE_M) -> Array:
    """Camera position minus look-at that frames ``points`` (see :func:`fit_distance`), its
    length kept within ``limits``: (3,)."""
    d = fit_distance(points, look_at, direction, fov_y, aspect)
    u = np.asarray(direction, dtype=np.float64)
    return u / np.linalg.norm(u) * float(np.clip(d, *limits))
