"""Run reports: metrics.json, timeseries.csv and the figures of the paper's Figs. 5-15 kinds.

`formation sim` and `formation report` (from a recording) both build a :class:`RunData` and hand
it to :func:`write_report`, so the files are the same whichever way the run was made.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from mocap_sim import metrics

Array = npt.NDArray[np.float64]

log = logging.getLogger("formation.report")


@dataclass
class RunData:
    """One run, tick by tick (T ticks, N followers, R = 1 + N robots, leader first).

    Attributes:
        name: scenario name.
        t: (T,) times (s).
        poses: (T, R, 3) true poses (or mocap poses for a recording).
        cmd: (T, R, 2) commands (v, w).
        est: (T, N, 5) leader estimates.
        gain_min, gain_max: (T, N) APF gains (NaN where unknown).
        gains: (T, N, B) each follower's gain s_ij for every body (``body_ids`` order; NaN for
            its own slot and where unknown), or None when the run did not keep them.
        leader_ref: (T, 2) the leader's reference (v_L, w_L): what it commands unless it is
            blind (no fresh own pose), when it stops; see :attr:`leader_vw`.
        obstacles: (O, 2) obstacle positions; obstacle_ids: their ids.
        xi: (N, 2) formation offsets; r, R: APF radii.
        metrics: the metrics.json dict.
    """

    name: str
    t: Array
    poses: Array
    cmd: Array
    est: Array
    gain_min: Array
    gain_max: Array
    leader_ref: Array
    obstacles: Array
    obstacle_ids: list[int]
    xi: Array
    r: float
    R: float
    metrics: dict
    estimates_may_lapse: bool = False  # a recording: a follower may have no estimate for a while
    gains: Array | None = None
    body_ids: list[int] | None = None
    gain_init: float = 1.0
    arena: tuple[float, float, float, float] | None = None  # the scenario's (x_min, x_max, y_min, y_max)

    @property
    def n_followers(self) -> int:
        return int(self.xi.shape[0])

    @property
    def E(self) -> Array:
        return metrics.formation_error(self.poses, self.xi)

    @property
    def min_distance(self) -> Array:
        return metrics.min_distance(self.poses[..., :2], self.obstacles)

    @property
    def leader_vw(self) -> Array:
        """(T, 2) the leader's true inputs (v_L, w_L): the command it applied (0 while it was
        blind), or its reference at a tick whose command a recording lacks."""
        applied = self.cmd[:, 0, :]
        return np.where(np.isfinite(applied), applied, self.leader_ref)

    @property
    def leader_state(self) -> Array:
        """(T, 5) true leader [x, y, theta, v, w] (the observers' target)."""
        return np.concatenate([self.poses[:, 0, :], self.leader_vw], axis=-1)

    @property
    def observer_error(self) -> Array:
        return metrics.observer_error(self.est, self.leader_state, skip_unknown=self.estimates_may_lapse)

    def closest_pair(self, pairs: Array | None = None) -> tuple[str, float, float] | None:
        """(pair label, t, distance) of the run's closest approach (labels of
        :func:`metrics.pair_labels`, "1-6" or "2-o101"), or None when no distance is known: the
        first tick of the smallest distance, and its first pair at it.

        Args:
            pairs: (T, P) :func:`metrics.pair_distances` of the run, if the caller has them.
        """
        found = self._closest_tick(pairs)
        if found is None:
            return None
        label, k, distance = found
        return label, float(self.t[k]), distance

    def _closest_tick(self, pairs: Array | None = None) -> tuple[str, int, float] | None:
        """(pair label, tick, distance) of :meth:`closest_pair`."""
        if pairs is None:
            pairs = metrics.pair_distances(self.poses[..., :2], self.obstacles)
        d = np.where(np.isfinite(pairs), pairs, np.inf)
        if not d.size or not np.isfinite(d).any():
            return None
        k, j = np.unravel_index(int(np.argmin(d)), d.shape)
        labels = metrics.pair_labels(list(range(self.poses.shape[1])), list(self.obstacle_ids))
        return labels[j], int(k), float(pairs[k, j])

    def add_closest_pair(self) -> None:
        """Put :meth:`closest_pair`'s pair and time into the metrics (``closest_pair``,
        ``closest_at_s``; the time is the run's own, which a recording with world resets repeats: it
        then also gets ``closest_run``, which of its ``runs`` that was, counted from 1)."""
        found = self._closest_tick()
        if found is None:
            return
        label, k, _ = found
        self.metrics["closest_pair"], self.metrics["closest_at_s"] = label, round(float(self.t[k]), 6)
        if metrics.last_segment(self.t):  # world resets
            self.metrics["closest_run"] = metrics.run_of(self.t, k)
            self.metrics["runs"] = metrics.run_of(self.t, len(self.t) - 1)


def run_from_sim(result, instance: int = 0) -> RunData:
    """RunData of one instance of a :class:`mocap_sim.sim.SimResult` that kept its trajectory."""
    tr = result.trajectory
    if tr is None:
        raise ValueError("this run did not keep its trajectory (record=False)")
    sc = result.scenario
    run = RunData(
        name=sc.name, t=result.t, poses=tr.poses[:, instance], cmd=tr.cmd[:, instance],
        est=tr.est[:, instance], gain_min=tr.gain_min[:, instance], gain_max=tr.gain_max[:, instance],
        leader_ref=result.leader_ref, obstacles=sc.obstacle_positions, obstacle_ids=sc.obstacle_ids,
        xi=sc.xi, r=result.params.apf.r, R=result.params.apf.R, metrics=result.metrics(instance), arena=sc.arena,
        gains=None if tr.gains is None else tr.gains[:, instance], body_ids=sc.body_ids,
        gain_init=result.params.apf.gain_init,
    )
    run.add_closest_pair()
    return run


def write_timeseries(run: RunData, path: Path) -> None:
    """timeseries.csv: t, E, min_distance, observer_error, each robot's x, y, theta, v, w, then
    each follower's estimate and APF gains."""
    n = run.n_followers
    cols = [run.t, run.E, run.min_distance, run.observer_error]
    names = ["t", "E", "min_distance", "observer_error"]
    for i in range(n + 1):
        cols += [run.poses[:, i, 0], run.poses[:, i, 1], run.poses[:, i, 2], run.cmd[:, i, 0], run.cmd[:, i, 1]]
        names += [f"x_{i}", f"y_{i}", f"theta_{i}", f"v_{i}", f"w_{i}"]
    for i in range(n):
        cols += [run.est[:, i, k] for k in range(5)] + [run.gain_min[:, i], run.gain_max[:, i]]
        fid = i + 1
        names += [f"xhat_{fid}", f"yhat_{fid}", f"thetahat_{fid}", f"vhat_{fid}", f"what_{fid}",
                  f"gain_min_{fid}", f"gain_max_{fid}"]
    np.savetxt(path, np.column_stack(cols), delimiter=",", header=",".join(names), comments="", fmt="%.9g")


def write_gains(run: RunData, path: Path) -> bool:
    """gains.csv: t, then ``gain_<i>_<j>`` (follower i's APF gain s_ij for body j) for every pair
    whose gain left gain_init during the run (with a static gain: t alone). False, and no file
    (an earlier run's in the same directory removed), when the run did not keep its gains or none
    is known (a recording from before the telemetry carried them)."""
    if run.gains is None or run.body_ids is None or not np.isfinite(run.gains).any():
        path.unlink(missing_ok=True)
        return False
    cols, names = [run.t], ["t"]
    moved = np.any(np.isfinite(run.gains) & (run.gains != run.gain_init), axis=0)  # (N, B)
    for i, b in zip(*np.nonzero(moved)):
        cols.append(run.gains[:, i, b])
        names.append(f"gain_{i + 1}_{run.body_ids[b]}")
    np.savetxt(path, np.column_stack(cols), delimiter=",", header=",".join(names), comments="", fmt="%.9g")
    return True


def strict_json(value):
    """``value`` with every NaN or infinity replaced by None: JSON has no such numbers, and strict
    parsers refuse Python's ``NaN`` (a diverged run has them)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: strict_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict_json(v) for v in value]
    return value


FIGURE_FILES = ("trajectories.png", "criterion_E.png", "estimates.png", "formation_errors.png", "input_errors.png",
                "distances.png")  # what mocap_sim.figures.all_figures writes
REPORT_FILES = ("metrics.json", "timeseries.csv", "gains.csv", *FIGURE_FILES)
BATCH_FILE = "batch.json"  # `formation sim --batch`, with the closest call's report in instance-<m>/
FAULTS_FILE = "faults.json"  # the fault report of a run with a fault plan (`formation sim`, `formation run`)


def clear_report(out: Path) -> list[str]:
    """Remove the files an earlier report left in ``out`` (a report, a batch's summary and its
    instance-<m>/ reports, and their fault reports), so that a report written into a used directory does not mix with the
    last one (figures of another scenario, a batch's closest call from another run). Files the
    reports never write stay. Returns what was removed, relative to ``out``."""
    removed = []
    if not out.is_dir():
        return removed
    for name in (*REPORT_FILES, BATCH_FILE, FAULTS_FILE):
        if (out / name).is_file():
            (out / name).unlink()
            removed.append(name)
    for sub in sorted(out.glob("instance-*")):
        if sub.is_dir() and sub.name[len("instance-"):].isdigit():
            for name in (*REPORT_FILES, FAULTS_FILE):
                if (sub / name).is_file():
                    (sub / name).unlink()
                    removed.append(f"{sub.name}/{name}")
            if not any(sub.iterdir()):
                sub.rmdir()
    return removed


def write_report(run: RunData, out_dir: str | Path, *, figures: bool = True,
                 warn: Callable[[str], None] | None = None) -> Path:
    """Write metrics.json, timeseries.csv and (optionally) the figures into out_dir. A figure that
    cannot be drawn is left out, the others written: ``warn`` gets a line naming it and why
    (default: a logged warning)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(strict_json(run.metrics), indent=2, allow_nan=False) + "\n")
    write_timeseries(run, out / "timeseries.csv")
    write_gains(run, out / "gains.csv")
    if figures:
        from mocap_sim import figures as fig

        for line in fig.all_figures(run, out):
            (warn or log.warning)(line)
    return out
