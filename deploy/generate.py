"""Generated scenarios: a grid fleet of any size, for benchmarks and scaling tests."""

from __future__ import annotations

import math

import numpy as np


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
) -> str:
    """TOML of n followers in a grid formation behind a leader, starting near their slots.

    Slots are ``spacing`` apart (above R = 0.6), the graph is the 4-neighbour grid with the first
    column pinned, and each follower starts up to ``jitter`` metres off its slot with a random
    heading error of up to 0.3 rad.
    """
    rows = max(1, int(math.floor(math.sqrt(n))))
    cols = int(math.ceil(n / rows))
    rng = np.random.default_rng(seed)
    leader = (0.0, 0.0, 0.0)
    lines = [
        f'name = "{name or f"grid-{n}"}"',
        f'description = "{n} followers in a {rows}x{cols} grid behind a leader (generated)"',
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
    edges = []
    for (r, c), i in slot.items():
        for nb in ((r + 1, c), (r, c + 1)):
            if nb in slot:
                edges.append((i, slot[nb]))
    pinned = [i for (r, c), i in slot.items() if c == 0]
    lines += [
        "[graph]",
        "edges = [" + ", ".join(f"[{i}, {j}]" for i, j in edges) + "]",
        f"pinned = {pinned}",
        "",
        "[apf]",
        "r = 0.165",
        "R = 0.6",
        "",
        "[controller]",
        "alpha = 1.0",
        "beta = 1.0",
        "",
        "[mocap]",
        f"rate_hz = {rate_hz}",
        "",
    ]
    return "\n".join(lines)
