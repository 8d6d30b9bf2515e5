"""The world: unicycle robots applying their last command, static obstacles, and the mocap.

Robots integrate eq. (2) exactly over each tick. The motion-capture model turns true poses into
frames with Gaussian pose noise, a latency of whole frames and per-body dropout, all seeded. Every
array carries a leading batch axis M so that one world can hold M independent instances; each
instance draws its noise from its own generator, in fixed blocks of ticks, so instance m of a
batch sees exactly the frames a single run with the same seed sees.

Memory layout: pose and command arrays are shaped (M, R, 3) and (M, R, 2) but stored in Fortran
order (component slowest, instance fastest), as the batched simulator keeps all its arrays: one
column (x, y or theta of every robot of every instance) is then contiguous, and numpy's loops run
along the instance axis instead of the 2- or 3-long last axis. Values do not depend on it.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from agents.core.angles import wrap_
from agents.core.unicycle import unicycle_step

Array = npt.NDArray[np.float64]

NOISE_BLOCK = 256  # ticks of noise drawn at once per instance


@dataclass(frozen=True)
class MocapModel:
    """Sensing imperfections of the motion-capture system.

    Attributes:
        noise_xy: standard deviation of position noise (m).
        noise_theta: standard deviation of heading noise (rad).
        latency_frames: a frame reports the poses of this many ticks ago.
        dropout: probability that a body is missing from a frame.
    """

    noise_xy: float = 0.0
    noise_theta: float = 0.0
    latency_frames: int = 0
    dropout: float = 0.0

    @property
    def ideal(self) -> bool:
        return self.noise_xy == 0 and self.noise_theta == 0 and self.dropout == 0


class World:
    """M instances of R robots (leader first) and O static obstacles.

    Bodies, in frames, are the R robots followed by the O obstacles (heading 0).
    """

    def __init__(
        self,
        robot_poses: Array,
        obstacles: Array,
        mocap: MocapModel | None = None,
        seeds: list[int] | None = None,
    ) -> None:
        robot_poses = np.array(robot_poses, dtype=np.float64, order="F")
        if robot_poses.ndim != 3 or robot_poses.shape[-1] != 3:
            raise ValueError(f"robot poses should have shape (M, R, 3), got {robot_poses.shape}")
        self.robots = robot_poses
        self.cmd = np.zeros(robot_poses.shape[:-1] + (2,), order="F")
        m = robot_poses.shape[0]
        obstacles = np.asarray(obstacles, dtype=np.float64).reshape(-1, 2)
        self._obstacle_poses = np.array(np.broadcast_to(
            np.concatenate([obstacles, np.zeros((len(obstacles), 1))], axis=-1), (m, len(obstacles), 3)
        ), order="F")
        self._all_valid = np.ones((m, robot_poses.shape[1] + len(obstacles)), dtype=bool)
        self._all_valid.setflags(write=False)
        self.mocap = mocap or MocapModel()
        self._ideal = self.mocap.ideal
        seeds = seeds if seeds is not None else list(range(m))
        if len(seeds) != m:
            raise ValueError(f"need one seed per instance ({m}), got {len(seeds)}")
        self._rngs = [np.random.default_rng(s) for s in seeds]
        self._history: deque[Array] = deque(maxlen=self.mocap.latency_frames + 1)
        self._block_start = 0
        self._noise: Array | None = None
        self._drop: Array | None = None
        self._frame: tuple[int, tuple[Array, Array]] | None = None  # (tick, frame) last asked for
        self.tick = 0

    @property
    def n_instances(self) -> int:
        return int(self.robots.shape[0])

    @property
    def n_bodies(self) -> int:
        return int(self.robots.shape[1] + self._obstacle_poses.shape[1])

    def true_bodies(self) -> Array:
        """(M, B, 3) true poses of every body."""
        return np.concatenate([self.robots, self._obstacle_poses], axis=1)

    def apply(self, v: Array, w: Array) -> None:
        """Set the command each robot holds over the next tick: (M, R) each."""
        self.cmd[..., 0] = v
        self.cmd[..., 1] = w

    def step(self, dt: float) -> None:
        """Advance every robot by dt under its held command (exact arcs of eq. (2))."""
        self.robots = unicycle_step(self.robots, self.cmd[..., 0], self.cmd[..., 1], dt)
        self.tick += 1

    def frame(self) -> tuple[Array, Array]:
        """The mocap frame of the current tick; asked again within the tick (a paused world's
        frames), the same frame: the latency counts ticks of the world, not frames asked for.

        Returns:
            (poses (M, B, 3), valid (M, B) bool, read-only). Invalid bodies carry their last
            true pose.
        """
        if self._frame is not None and self._frame[0] == self.tick:
            return self._frame[1]
        truth = self.true_bodies()
        self._history.append(truth)
        seen = self._history[0]  # latency_frames ticks ago (tick 0 until the history fills)
        if self._ideal:
            out = (seen, self._all_valid)
        else:
            noise, drop = self._draw(seen.shape[1])
            poses = seen + noise
            wrap_(poses[..., 2])
            out = (poses, ~drop)
        self._frame = (self.tick, out)
        return out

    def _draw(self, n_bodies: int) -> tuple[Array, Array]:
        k = self.tick - self._block_start
        if self._noise is None or k >= NOISE_BLOCK:
            self._block_start = self.tick
            k = 0
            scale = np.array([self.mocap.noise_xy, self.mocap.noise_xy, self.mocap.noise_theta])
            noise, drop = [], []
            for rng in self._rngs:
                noise.append(rng.standard_normal((NOISE_BLOCK, n_bodies, 3)) * scale)
                drop.append(rng.random((NOISE_BLOCK, n_bodies)) < self.mocap.dropout)
            self._noise = np.stack(noise, axis=1)  # (block, M, B, 3)
            self._drop = np.stack(drop, axis=1)
        assert self._drop is not None
        return self._noise[k], self._drop[k]
