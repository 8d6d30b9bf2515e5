"""Generated scenarios: a grid fleet of any size and graph, for benchmarks, scaling tests and
`formation new`."""

from __future__ import annotations

import math

import numpy as np


# The graphs `formation new --graph` offers; each meets Assumption 1 (every follower reaches the
# leader). Followers are numbered down the grid's columns, first column nearest the leader.
GRAPHS = {
    "grid": "4-neighbour grid, the first column pinned",
    "chain": "1-2, 2-3, ..., (n-1)-n, follower 1 pinned",
    "ring": "the chain and a link from follower n back to 1, follower 1 pinned",
    "complete": "every pair of followers, follower 1 pinned",
    "star": "no links between followers, every follower pinned",
}


def graph_edges(graph: str, slot: dict[tuple[int, int], int]) -> tuple[list[tuple[int, int]], list[int]]:
    """Edges and pinned followers of ``graph`` (a GRAPHS key) over grid slots {(row, col): id}."""
    ids = sorted(slot.values())
    n = len(ids)
    if graph == "grid":
        edges = [(i, slot[nb]) for (r, c), i in slot.items() for nb in ((r + 1, c), (r, c + 1)) if nb in slot]
        return edges, [i for (r, c), i in slot.items() if c == 0]
    if graph in ("chain", "ring"):
        edges = list(zip(ids, ids[1:]))
        if graph == "ring" and n > 2:
            edges.append((ids[-1], ids[0]))
        return edges, [ids[0]]
    if graph == "complete":
        return [(i, j) for a, i in enumerate(ids) for j in ids[a + 1:]], [ids[0]]
    if graph == "star":
        return [], ids
    raise ValueError(f"graph must be one of {', '.join(GRAPHS)}, got {graph!r}")


GRID_R = 0.165  # the collision radius a generated file writes (a QBot's)


def grid_scenario_toml(
    n: int,
    *,
    spacing: float = 1.0,
    duration_s: float = 20.0,
    rate_hz: float = 100.0,
    jitter: float = 0.2,
    seed: int = 0,
    name: str | None = None,
    fleet: str = "default",
    graph: str = "grid",
) -> str:
    """TOML of n followers in a grid formation behind a leader, starting near their slots.

    Slots are ``spacing`` apart (above R = 0.6), and each follower starts up to ``jitter`` metres
    off its slot in x and in y with a random heading error of up to 0.3 rad; the jitter is cut so
    that no two starts (the leader's too) can be within r = 0.165 m, with 10 % of the room to spare
    (spacing 0.5 wrote two starts 0.133 m apart). ``graph`` is one of GRAPHS (see
    :func:`graph_edges`).
    """
    # two neighbours in a row or a column, each off by up to j along it, stay spacing - 2 j apart
    # along it at least; diagonal ones start sqrt(2) spacing apart and come at most 2 sqrt(2) j
    # nearer, which leaves more
    jitter = max(0.0, min(jitter, 0.9 * (spacing - GRID_R) / 2))
    rows = max(1, int(math.floor(math.sqrt(n))))
    cols = int(math.ceil(n / rows))
    rng = np.random.default_rng(seed)
    leader = (0.0, 0.0, 0.0)
    lines = [
        f'name = "{name or f"grid-{n}"}"',
        f'description = "{n} follower{"" if n == 1 else "s"} in a {rows}x{cols} grid behind a leader, {graph} graph (generated)"',
        f"duration_s = {duration_s}",
        f'fleet = "{fleet}"',
        "",
        "[leader]",
        f"pose = [{leader[0]}, {leader[1]}, {leader[2]}]",
        'v = "0.2 * tanh(t)"',
        'w = "0.05"',
        "",
    ]
    slot: dict[tuple[int, int], int] = {}
    for k in range(n):
        r, c = k % rows, k // rows
        slot[(r, c)] = k + 1
        xi = (-spacing * (c + 1), spacing * (r - (rows - 1) / 2))
        dx, dy = rng.uniform(-jitter, jitter, size=2)
        th = rng.uniform(-0.3, 0.3)
        lines += [
            "[[followers]]",
            f"id = {k + 1}",
            f"pose = [{xi[0] + dx:.4f}, {xi[1] + dy:.4f}, {th:.4f}]",
            f"xi = [{xi[0]:.4f}, {xi[1]:.4f}]",
            f"estimate = [{leader[0]}, {leader[1]}, {leader[2]}, 0.0, 0.0]",
            "",
        ]
    edges, pinned = graph_edges(graph, slot)
    lines += [
        "[graph]",
        "edges = [" + ", ".join(f"[{i}, {j}]" for i, j in edges) + "]",
        f"pinned = {pinned}",
        "",
        "[apf]",
        f"r = {GRID_R}",
        "R = 0.6",
        "",
        "[controller]",
        "alpha = 1.0",
        "beta = 1.0",
        "# actuator limits (defaults: a QBot 2e's 0.7 m/s, pi rad/s; inf: none) and acceleration limits",
        "# (m/s^2, rad/s^2; default inf: none, as in the paper): set them to your bases' for real robots",
        "# v_max = 0.7",
        "# w_max = 3.141592653589793",
        "# accel_v_max = 1.0",
        "# accel_w_max = 2.0",
        "",
        "[mocap]",
        f"rate_hz = {rate_hz}",
        "",
        "# random follower starts for `formation sim --batch M` and `formation sweep --batch M`: a box",
        "# around the formation's slots behind the leader",
        "[randomize]",
        f"x = [{-spacing * (cols + 1):g}, {-0.5 * spacing:g}]",
        f"y = [{-spacing * (rows + 1) / 2:g}, {spacing * (rows + 1) / 2:g}]",
        "min_clearance_m = 0.1",
        "",
    ]
    return "\n".join(lines)
