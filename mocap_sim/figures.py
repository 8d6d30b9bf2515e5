"""PNG figures of the kinds of the paper's Figs. 5-15, drawn with matplotlib (Agg, no screen)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from agents.core.angles import wrap  # noqa: E402
from mocap_sim import metrics  # noqa: E402
from mocap_sim.report import FIGURE_FILES, RunData  # noqa: E402

_COLORS = plt.rcParams["axes.prop_cycle"].by_key()["color"]


def _color(i: int) -> str:
    """Body i's colour (0 the leader, i the follower i): the leader's is its own, followers take
    the other 9 in turn (cycling over all 10 put follower 10, 20, ... in the leader's blue, and a
    12-follower ring's trajectories.png showed two leaders)."""
    return _COLORS[0] if i == 0 else _COLORS[1 + (i - 1) % (len(_COLORS) - 1)]


def _label(i: int) -> str:
    return "leader" if i == 0 else f"follower {i}"


def _follower_label(i: int, n: int, what: str = "follower") -> str | None:
    """Legend label of follower i + 1 of n in a per-follower plot. Past 9 followers the 9 followers'
    colours repeat (follower 10 wears follower 1's), so a legend naming each would name two curves of one
    colour, and grow over the data (a 20-follower grid's covered its top panels): one entry then
    stands for them all."""
    if n < len(_COLORS):
        return f"{what} {i + 1}"
    return f"{what}s 1-{n} (colours repeat)" if i == 0 else None


FAULT_LABEL_GAP = 0.01  # of the run's span: faults starting closer than this share one label
FOLLOWERS_LEGEND_INSIDE = 3  # followers whose legend fits inside a panel (the paper's fleets)
OFF_PLOT_NAMED = 6  # pairs off distances.png all along named one by one; more are counted in one entry
PLOT_LIMIT = 1e9  # |value| drawn at most: a diverged run's 1e300 or inf broke matplotlib's axis ticks
ERROR_FLOOR = 1e-12  # an error of exactly 0 drawn here on a log axis


def _plottable(values) -> np.ndarray:
    """``values`` as floats fit to draw: NaN kept (matplotlib leaves a gap), +-inf and anything
    beyond +-PLOT_LIMIT clipped to it (a diverging curve runs into the plot's edge)."""
    return np.clip(np.asarray(values, dtype=np.float64), -PLOT_LIMIT, PLOT_LIMIT)


def _save(fig, path: Path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def trajectories(run: RunData, path: Path) -> None:
    """Paths of every robot, obstacles with their r and R rings, and the formation slots
    p_L + Xi_i at the end of the run (Figs. 5, 11): a follower off its slot is seen at once (the
    docstring promised the final formation; nothing drew it)."""
    fig, ax = plt.subplots(figsize=(8.5, 6))
    theta = np.linspace(0, 2 * np.pi, 100)
    for k, (ox, oy) in enumerate(run.obstacles):
        ax.fill(ox + run.r * np.cos(theta), oy + run.r * np.sin(theta), color="0.3", alpha=0.8,
                label="obstacle (r)" if k == 0 else None)
        ax.plot(ox + run.R * np.cos(theta), oy + run.R * np.sin(theta), "--", color="0.5", lw=0.8,
                label="detection R" if k == 0 else None)
    poses = _plottable(run.poses)
    xy = poses[..., :2]
    span = float(np.nanmax(np.nanmax(xy, axis=(0, 1)) - np.nanmin(xy, axis=(0, 1)))) if np.isfinite(xy).any() else 1.0
    arrow = max(0.2, 0.04 * span)  # m: a fixed 0.2 m arrow vanished on a 15 m plot
    for i in range(poses.shape[1]):
        p = poses[:, i]
        label = _label(i) if i == 0 else _follower_label(i - 1, poses.shape[1] - 1)
        ax.plot(p[:, 0], p[:, 1], color=_color(i), lw=1.2, label=label)
        ax.plot(p[0, 0], p[0, 1], "o", color=_color(i), mfc="none")
        x, y, th = p[-1]
        if np.isfinite(p[-1]).all():  # (a diverged run's last pose may be NaN)
            ax.arrow(x, y, arrow * np.cos(th), arrow * np.sin(th), color=_color(i), width=0.12 * arrow,
                     head_width=0.45 * arrow, head_length=0.45 * arrow, length_includes_head=True)
    slots = poses[-1, 0, :2] + np.asarray(run.xi, dtype=np.float64)  # (N, 2)
    if np.isfinite(slots).all():
        for i, (sx, sy) in enumerate(slots):
            ax.plot([sx], [sy], "x", color=_color(i + 1), ms=8, mew=1.5,
                    label="slot (end)" if i == 0 else None)
    if run.arena is not None:  # (the plot grows to show the whole fence)
        x0, x1, y0, y1 = run.arena
        ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], color="tab:red", lw=1.2, label="arena (geofence)")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{run.name}: trajectories (o start, arrow end, x slot p_L + Ξ_i at the end)")
    # beside the axes: inside, "best" still sat on a path's end in a wide fleet's plot
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    ax.grid(alpha=0.3)
    _save(fig, path)


def fault_spans(run: RunData) -> list[tuple[float, float, str]]:
    """(start, end, label) of each fault of a recorded run (its fault report, in run.metrics);
    a fault still going at the end runs to the last tick. Empty for a simulation."""
    from deploy.faults import describe

    end_of_run = float(run.t[-1]) if len(run.t) else 0.0
    spans = []
    for row in run.metrics.get("faults") or ():
        end = row["end_s"] if row.get("end_s") is not None else end_of_run
        robot, peer = (-1 if row.get(key) is None else row[key] for key in ("robot", "peer"))  # (null: none)
        host, loss = row.get("host"), row.get("loss")
        # (the row's loss: a lossy fault's band read "(0 % lost)" without it)
        label = f"#{row['fault']} " + describe(row["kind"], robot, peer, loss=float(loss) if isinstance(loss, (int, float)) else 0.0,
                                               host=host if isinstance(host, str) else "")
        spans.append((float(row["start_s"]), float(end), label))
    return spans


def _shade_faults(ax, run: RunData) -> None:
    """Grey bands over the faults' intervals, each named at its start, so a bump in a curve can be
    matched to the fault that made it."""
    spans = fault_spans(run)
    near = FAULT_LABEL_GAP * (float(run.t[-1] - run.t[0]) if len(run.t) > 1 else 1.0)
    groups: list[tuple[float, list[str]]] = []  # faults starting together share one label: two texts
    for k, (start, end, label) in enumerate(spans):  # at one t wrote over each other, unreadable
        ax.axvspan(start, max(end, start + 1e-3), color="0.5", alpha=0.15, lw=0, label="fault" if k == 0 else None)
        if groups and start - groups[-1][0] <= near:
            groups[-1][1].append(label)
        else:
            groups.append((start, [label]))
    for start, labels in groups:
        ax.text(start, 0.98, ", ".join(labels), transform=ax.get_xaxis_transform(), fontsize=6, va="top", rotation=90)


def criterion(run: RunData, path: Path) -> None:
    """E(t) of section V-A-1 (Fig. 6), log scale; a recorded run's faults shaded."""
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.semilogy(run.t, np.maximum(_plottable(run.E), 1e-12))
    _shade_faults(ax, run)
    ax.axhline(metrics.SETTLE_E, color="k", ls=":", lw=0.8, label=f"E = {metrics.SETTLE_E}")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("E(t)")
    ax.set_title(f"{run.name}: criterion function E(t)")
    ax.legend()
    ax.grid(alpha=0.3, which="both")
    _save(fig, path)


def estimates(run: RunData, path: Path) -> None:
    """Each follower's estimate of the leader's states and inputs against the truth (Figs. 7-8),
    and beside each, the estimation errors |estimate - truth| on a log axis with the 0.05 below
    which the observers count as settled (the kind of Figs. 22-23).

    The truth is drawn dashed on top: once the estimates agree, the last follower's curve hid
    every other one and the truth, and their convergence (about 1 s) was a few pixels of a
    40-100 s axis; the error column shows it whatever the run's length.
    """
    names = ["x_L (m)", "y_L (m)", "theta_L (rad)", "v_L (m/s)", "w_L (rad/s)"]
    err_names = ["|x̂ - x_L| (m)", "|ŷ - y_L| (m)", "|θ̂ - θ_L| (rad)", "|v̂ - v_L| (m/s)", "|ŵ - w_L| (rad/s)"]
    truth = _plottable(run.leader_state)
    est = _plottable(run.est)
    err = est - truth[:, None, :]  # (T, N, 5)
    err[..., 2] = wrap(err[..., 2])
    err = np.maximum(np.abs(err), ERROR_FLOOR)  # (log axis: an exact 0 drawn at the floor)
    fig, axes = plt.subplots(5, 2, figsize=(11, 10), sharex=True)
    for k in range(5):
        ax, ax_err = axes[k]
        for i in range(run.n_followers):
            ax.plot(run.t, est[:, i, k], color=_color(i + 1), lw=1, label=_follower_label(i, run.n_followers, "estimate"))
            ax_err.semilogy(run.t, err[:, i, k], color=_color(i + 1), lw=1, label=_follower_label(i, run.n_followers))
        ax.plot(run.t, truth[:, k], "k--", lw=1, label="leader (true)", zorder=3)
        ax_err.axhline(metrics.SETTLE_OBSERVER, color="k", ls=":", lw=0.8,
                       label=f"{metrics.SETTLE_OBSERVER} (observers settled below)")
        lo, hi = ax_err.get_ylim()
        if hi < 2 * metrics.SETTLE_OBSERVER:  # (errors that stay below it: the line lay on the top edge, unseen)
            ax_err.set_ylim(lo, 2 * metrics.SETTLE_OBSERVER)
        ax.set_ylabel(names[k])
        ax_err.set_ylabel(err_names[k])
        ax.grid(alpha=0.3)
        ax_err.grid(alpha=0.3, which="both")
    axes[0, 0].legend(fontsize=7, ncol=2)
    axes[0, 1].legend(fontsize=7, ncol=2)
    axes[0, 0].set_title(f"{run.name}: estimated leader states and inputs")
    axes[0, 1].set_title("estimation errors")
    axes[-1, 0].set_xlabel("t (s)")
    axes[-1, 1].set_xlabel("t (s)")
    _save(fig, path)


def _follower_legend(ax, n: int) -> None:
    """The per-follower legend of a column of panels: inside the top panel for the paper's few
    followers, beside it for 4 to 9, whose 4-9 rows covered the top panel's curves (a tree of 8's
    e_x panel hid the middle of the run), and inside again past 9 (one entry)."""
    if FOLLOWERS_LEGEND_INSIDE < n < len(_COLORS):
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    else:
        ax.legend(fontsize=7)


def formation_errors(run: RunData, path: Path) -> None:
    """e_x, e_y, e_theta of every follower (Figs. 9, 13)."""
    e = _plottable(metrics.formation_errors(run.poses, run.xi))
    fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    for k, (ax, name) in enumerate(zip(axes, ["e_x (m)", "e_y (m)", "e_theta (rad)"])):
        for i in range(run.n_followers):
            ax.plot(run.t, e[:, i, k], color=_color(i + 1), label=_follower_label(i, run.n_followers))
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    _follower_legend(axes[0], run.n_followers)
    axes[0].set_title(f"{run.name}: formation errors")
    axes[-1].set_xlabel("t (s)")
    _save(fig, path)


def input_errors(run: RunData, path: Path) -> None:
    """v_L - v_i and w_L - w_i of every follower (Figs. 10, 14)."""
    fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    errors = _plottable(run.leader_vw[:, None, :] - run.cmd[:, 1:, :])  # (T, N, 2)
    for k, (ax, name) in enumerate(zip(axes, ["e_v (m/s)", "e_w (rad/s)"])):
        for i in range(run.n_followers):
            ax.plot(run.t, errors[:, i, k], color=_color(i + 1), label=_follower_label(i, run.n_followers))
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    _follower_legend(axes[0], run.n_followers)
    axes[0].set_title(f"{run.name}: input errors")
    axes[-1].set_xlabel("t (s)")
    _save(fig, path)


def distances(run: RunData, path: Path) -> None:
    """Distances of every pair of objects with the r and R lines (Figs. 12, 21); a recorded run's
    faults shaded."""
    pairs = metrics.pair_distances(run.poses[..., :2], run.obstacles)
    d = _plottable(pairs)
    labels = metrics.pair_labels(list(range(run.poses.shape[1])), run.obstacle_ids)
    fig, ax = plt.subplots(figsize=(8.5, 4.5))
    # Robot pairs solid, robot-obstacle pairs dotted, each kind through 9 colours: no two of a
    # kind look alike (one cycle for all reused two colours in paper-avoidance's 12). A kind with
    # more pairs than colours (a fleet of 5 or more robots) shows in colour, named, the 9 that
    # came closest, and the others thin and grey: 21 pairs in 10 colours told nobody which pair
    # was which.
    colours = [c for k, c in enumerate(plt.get_cmap("tab10").colors) if k != 7]  # (its grey: the other pairs')
    n_robot_pairs = run.poses.shape[1] * (run.poses.shape[1] - 1) // 2
    closest = np.where(np.isfinite(d), d, np.inf).min(axis=0) if len(d) else np.zeros(d.shape[1])
    greyed = False
    # The axis stops at max(3 R, 5th percentile + R), so that r and R stay readable; a pair that is
    # farther than that all along is not seen at all, and its legend entry says so (paper-avoidance's
    # leader and followers 1 and 3, 2.24 m apart once formed, were listed but never drawn).
    low = float(np.nanpercentile(d, 5)) if np.isfinite(d).any() else 0.0
    top = max(3 * run.R, low + run.R)

    off = np.isfinite(closest) & (closest > top)  # (no distance at all: not "far")
    # A few such pairs are named one by one (paper-avoidance has 4); more (a ring of 6 past 3
    # obstacles had 17) would fill the legend with pairs nobody sees, squeeze the plot, and take
    # the colours of pairs it draws: then one entry counts them and they take no colour.
    collapse = int(off.sum()) > OFF_PLOT_NAMED

    def name(k: int) -> str:
        if not off[k]:
            return labels[k]
        return f"{labels[k]} (> {top:.2f} m all along: off the plot)"

    for kind in (slice(0, n_robot_pairs), slice(n_robot_pairs, d.shape[1])):
        ks = np.arange(d.shape[1])[kind]
        if collapse:
            ks = ks[~off[ks]]
        shown = ks if len(ks) <= len(colours) else ks[np.argsort(closest[ks], kind="stable")[:len(colours)]]
        robots = kind.start == 0
        for k in ks:
            if k not in shown:
                ax.plot(run.t, d[:, k], lw=0.6, ls="-" if robots else ":", color="0.75", zorder=1)
                greyed = True
        for j, k in enumerate(sorted(shown)):
            ax.plot(run.t, d[:, k], lw=1.0 if robots else 1.3, ls="-" if robots else ":", color=colours[j],
                    label=name(k), zorder=2)
    if greyed:
        ax.plot([], [], lw=0.6, color="0.75", label="other pairs")
    if collapse:
        ax.plot([], [], lw=0, label=f"{int(off.sum())} pairs > {top:.2f} m all along: off the plot")
    best = run.closest_pair(pairs)
    if best is not None:
        name, t_best, d_best = best
        ax.plot([t_best], [d_best], "kx", ms=7, zorder=3, label=f"closest: {name}, {d_best:.3f} m at {t_best:g} s")
    _shade_faults(ax, run)
    ax.axhline(run.r, color="r", ls="--", lw=1.5, label=f"r = {run.r}")
    ax.axhline(run.R, color="orange", ls="--", lw=1.5, label=f"R = {run.R}")
    ax.set_ylim(0, top)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("distance (m)")
    ax.set_title(f"{run.name}: pairwise distances")
    ax.legend(fontsize=6, ncol=2, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    ax.grid(alpha=0.3)
    _save(fig, path)


def all_figures(run: RunData, out: Path) -> list[str]:
    """Every figure of a report, into out (report.FIGURE_FILES names them, in this order).

    Returns:
        One line per figure that could not be drawn (its file name and why); the others are
        written all the same (a diverged run's metrics and series are worth having).
    """
    problems = []
    for draw, name in zip((trajectories, criterion, estimates, formation_errors, input_errors, distances),
                          FIGURE_FILES, strict=True):
        try:
            with np.errstate(all="ignore"):  # (a diverged run's inf - inf: NaN, drawn as a gap)
                draw(run, out / name)
        except Exception as exc:  # noqa: BLE001 - matplotlib's failures are many kinds: report, go on
            plt.close("all")
            (out / name).unlink(missing_ok=True)  # (no half-written file, nor an earlier run's)
            why = " ".join(f"{type(exc).__name__}: {exc}".split())
            problems.append(f"{out / name}: not drawn: {why[:200]}")
    return problems


def compare_plot(series: dict[str, tuple[np.ndarray, np.ndarray]], title: str, path: Path) -> None:
    """E(t) of several runs on one axis (Figs. 6 and 15); the legend beside the axis when its
    labels are long or many (a sweep's `graph.edges=[[1, 2], ...]` covered the curves)."""
    beside = len(series) > 6 or max((len(name) for name in series), default=0) > 24
    fig, ax = plt.subplots(figsize=(10.5, 3.5) if beside else (7, 3.5))
    for name, (t, e) in series.items():
        ax.semilogy(t, np.maximum(_plottable(e), 1e-12), label=name)
    ax.axhline(metrics.SETTLE_E, color="k", ls=":", lw=0.8, label=f"E = {metrics.SETTLE_E} (settled below)")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("E(t)")
    ax.set_title(title)
    if beside:
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    else:
        ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    _save(fig, path)

