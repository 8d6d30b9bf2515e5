"""Drawing a :class:`dashboard.model.Scene` with viser: the 3D scene and the panel's live values.

Nothing here decides what to show; the model does. Bodies, rings, targets and ghosts are batched
meshes, so one update sends one message per kind whatever the fleet size; only labels are a node
per body. An update is meant to run inside ``server.atomic()`` so a browser applies it at once.

Scene tree (z up, metres, the world frame of the README):

    /ground                 grid lines, 1 m and 5 m (moves with the fleet in 5 m steps, so the lines stay put)
    /arena                  the scenario's arena, its geofence (if it has one): a red outline
    /robots                 pointed blocks at the robots' poses (the leader larger, amber)
    /obstacles              posts
    /rings/r, /rings/R      the APF circles of every body (R turns orange while intruded)
    /labels/robot<i>, ...   one label per body ("L" is the leader)
    /trails                 one line-segment set, a colour per robot fading toward the
                            background with age (re-sent every second)
    /trails_recent          what each robot drew since /trails was sent (re-sent at 10 Hz)
    /graph                  one line-segment set, an edge per link coloured by its health
    /targets                markers at p_L + Xi_i
    /ghosts                 one line-segment set: an outlined chevron at each follower's estimate
                            of the leader, in its colour, just above the leader's top, its size
                            cycling with the follower's id (coinciding estimates nest)
"""

from __future__ import annotations

import html
import math
import re
import time

import numpy as np
import viser

from agents import wire
from dashboard.framing import robots_centre
from dashboard.model import Panel, Scene, chevron_segments, fade_toward, ghost_scale

RING_R_COLOUR = (170, 20, 20)  # collision circle r
RING_BIG_COLOUR = (55, 65, 115)  # detection circle R, nobody inside (slate blue: a grey read paler than the grid)
RING_HOT_COLOUR = (255, 120, 0)  # detection circle R with another body inside
# Link states in colours no robot has (robots take tab10 and amber, see dashboard.model), a
# dropped link dashed and a missing one dotted as well: an edge never reads as a robot's trail.
# (Missing was light grey, which the page's grid nearly hid: a link of no sample at all is as bad
# as a stale one.)
LINK_COLOURS = {
    "fresh": (25, 25, 25),
    "lossy": (0, 110, 110),  # dark teal (a lossy_link fault)
    "missing": (230, 0, 230),
    "stale": (230, 0, 230),
    "dropped": (230, 0, 230),
    "unknown": (110, 110, 110),
}
LINK_DASHES = {"dropped": 7, "missing": 19}  # these states are drawn as that many dashes (short ones: dots)
E_PLOT_DECADES = (-6, 3)  # the E(t) plot's axis: 1e-6 .. 1e3


def _decade_label(x: float) -> str:
    return f"{x:g}" if 1e-2 <= x <= 1e3 else f"1e{round(np.log10(x))}"
OFFLINE_COLOUR = (150, 150, 150)

GRID_SECTION_M = 5.0  # the grid moves with the fleet in steps of this, so its lines stay put
GRID_MINOR_COLOUR = (215, 215, 220)  # 1 m lines
GRID_MAJOR_COLOUR = (170, 170, 180)  # 5 m lines

TRAIL_REFRESH_S = 1.0  # the whole trails are re-sent this often; in between, only their new ends

Z_RING = 0.004
ARENA_COLOUR = (200, 40, 40)
Z_TRAIL = 0.008
Z_GHOST = 0.17  # just above the leader's top (0.12 m x its scale 1.25): a ghost on the leader shows
GHOST_THICKNESS_PX = 2.5
Z_GRAPH = 0.28
Z_LABEL = 0.4
# A label follows its body once the body is this far from where the label was last put. Each
# label move is one viser message through a costly setter: with every label moving every update,
# they were about 45 % of an update of 51 bodies (py-spy, `formation bench dashboard`). At 5 cm a
# label (text 0.4 m above a 0.35 m robot) trails its body by at most a seventh of the body's size
# and, at the paper's 0.1-0.4 m/s, moves every 3rd to 10th update.
LABEL_STEP_M = 0.05


def yaw_wxyz(theta: float) -> tuple[float, float, float, float]:
    """Quaternion (w, x, y, z) of a rotation by theta about +z."""
    return (math.cos(theta / 2), 0.0, 0.0, math.sin(theta / 2))


def grid_lines(extent_m: float, step_m: float) -> np.ndarray:
    """Lines every ``step_m`` across a square of side ``extent_m`` centred on 0: (K, 2, 3)."""
    half = step_m * math.floor(extent_m / 2 / step_m)
    ticks = np.arange(-half, half + step_m / 2, step_m)
    k = ticks.size
    pts = np.zeros((2 * k, 2, 3), np.float32)
    pts[:k, 0, 0], pts[:k, 1, 0], pts[:k, :, 1] = -half, half, ticks[:, None]  # along x
    pts[k:, :, 0], pts[k:, 0, 1], pts[k:, 1, 1] = ticks[:, None], -half, half  # along y
    return pts


def arena_lines(arena: tuple[float, float, float, float]) -> np.ndarray:
    """The outline of an arena (x_min, x_max, y_min, y_max) on the ground: (4, 2, 3)."""
    x0, x1, y0, y1 = arena
    corners = np.array([(x0, y0), (x1, y0), (x1, y1), (x0, y1)], np.float32)
    pts = np.full((4, 2, 3), Z_RING, np.float32)
    pts[:, 0, :2], pts[:, 1, :2] = corners, np.roll(corners, -1, axis=0)
    return pts


def _diamond_mesh(size: float, z: float) -> tuple[np.ndarray, np.ndarray]:
    """A small octahedron (a formation target marker)."""
    s = size
    v = np.array([[s, 0, z], [-s, 0, z], [0, s, z], [0, -s, z], [0, 0, z + s], [0, 0, z - s]], dtype=np.float32)
    f = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]],
                 dtype=np.uint32)
    return v, f


def _prism_mesh(outline: np.ndarray, height: float) -> tuple[np.ndarray, np.ndarray]:
    """A convex outline (K, 2), counter-clockwise, extruded from z = 0 to ``height``."""
    k = outline.shape[0]
    v = np.vstack([np.column_stack([outline, np.zeros(k)]), np.column_stack([outline, np.full(k, height)])])
    faces = []
    for i in range(1, k - 1):
        faces.append([0, i + 1, i])  # bottom
        faces.append([k, k + i, k + i + 1])  # top
    for i in range(k):
        j = (i + 1) % k
        faces += [[i, j, k + j], [i, k + j, k + i]]
    return v.astype(np.float32), np.array(faces, dtype=np.uint32)


def robot_mesh() -> tuple[np.ndarray, np.ndarray]:
    """A robot: a 0.3 x 0.2 m block, 0.12 m high, pointed along its heading (+x)."""
    outline = np.array([[0.17, 0.0], [0.06, 0.1], [-0.13, 0.1], [-0.13, -0.1], [0.06, -0.1]])
    return _prism_mesh(outline, 0.12)


def post_mesh(radius: float = 0.08, height: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    """An obstacle: an octagonal post."""
    th = np.linspace(0, 2 * np.pi, 9)[:-1]
    return _prism_mesh(np.column_stack([radius * np.cos(th), radius * np.sin(th)]), height)


def annulus_mesh(radius: float, width: float, z: float, n: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """A flat ring (an APF circle) of the given radius."""
    th = np.linspace(0, 2 * np.pi, n + 1)[:-1]
    rings = [np.column_stack([rad * np.cos(th), rad * np.sin(th), np.full(n, z)])
             for rad in (radius - width / 2, radius + width / 2)]
    faces = []
    for i in range(n):
        j = (i + 1) % n
        faces += [[i, j, n + j], [i, n + j, n + i]]
    return np.vstack(rings).astype(np.float32), np.array(faces, dtype=np.uint32)


class _Batched:
    """A batched-mesh node, re-created when its set of instances changes."""

    def __init__(self, scene: viser.SceneApi, name: str, mesh: tuple[np.ndarray, np.ndarray],
                 opacity: float | None = None) -> None:
        self.scene = scene
        self.name = name
        self.vertices, self.faces = mesh
        self.opacity = opacity
        self.handle: viser.BatchedMeshHandle | None = None
        self.ids: tuple = ()
        self._colours: np.ndarray | None = None

    def update(self, ids: tuple, positions: np.ndarray, wxyzs: np.ndarray | None, colours: np.ndarray,
               scales: np.ndarray | None = None) -> None:
        if not ids:
            if self.handle is not None:
                self.handle.remove()
                self.handle = None
            self.ids = ()
            return
        if wxyzs is None:
            wxyzs = np.tile(np.array([1.0, 0.0, 0.0, 0.0], np.float32), (len(ids), 1))
        if self.handle is None or ids != self.ids:
            if self.handle is not None:
                self.handle.remove()
            self.handle = self.scene.add_batched_meshes_simple(
                self.name, vertices=self.vertices, faces=self.faces, batched_wxyzs=wxyzs,
                batched_positions=positions, batched_scales=scales, batched_colors=colours, opacity=self.opacity,
                side="double", cast_shadow=False, receive_shadow=False, lod="off")
            self.ids = ids
            self._colours = colours.copy()
            return
        self.handle.batched_positions = positions
        self.handle.batched_wxyzs = wxyzs
        if not np.array_equal(colours, self._colours):
            self.handle.batched_colors = colours
            self._colours = colours.copy()


class SceneRenderer:
    """Keeps the viser scene in step with the model's :class:`Scene`."""

    def __init__(self, server: viser.ViserServer, *, r: float, R: float, extent_m: float = 40.0,
                 arena: tuple[float, float, float, float] | None = None) -> None:
        self.server = server
        self.scene = server.scene
        self.r = r
        self.R = R
        # The ground grid as plain line segments: viser's shader grid covers the whole view, which
        # costs software (SwiftShader) rendering most of its frame rate; so do shadows.
        server.scene.configure_default_lights(True, cast_shadow=False)
        minor, major = grid_lines(extent_m, 1.0), grid_lines(extent_m, GRID_SECTION_M)
        self.grid = self.scene.add_frame("/ground", show_axes=False, position=(0.0, 0.0, -0.002))
        self.scene.add_line_segments("/ground/minor", points=minor, colors=GRID_MINOR_COLOUR, thickness=1.0,
                                     thickness_units="screen")
        self.scene.add_line_segments("/ground/major", points=major, colors=GRID_MAJOR_COLOUR, thickness=2.0,
                                     thickness_units="screen")
        if arena is not None:  # (fixed in the world frame: drawn once)
            self.scene.add_line_segments("/arena", points=arena_lines(arena), colors=ARENA_COLOUR, thickness=3.0,
                                         thickness_units="screen")
        self.robots = _Batched(self.scene, "/robots", robot_mesh())
        self.obstacles = _Batched(self.scene, "/obstacles", post_mesh())
        self.rings_r = _Batched(self.scene, "/rings/r", annulus_mesh(r, 0.02, Z_RING))
        self.rings_big = _Batched(self.scene, "/rings/R", annulus_mesh(R, 0.03, Z_RING))
        self.targets = _Batched(self.scene, "/targets", _diamond_mesh(0.06, 0.08))
        self.ghosts = self.scene.add_line_segments("/ghosts", points=np.zeros((1, 2, 3), np.float32),
                                                   colors=np.zeros((1, 2, 3), np.uint8), thickness=GHOST_THICKNESS_PX,
                                                   thickness_units="screen", visible=False)
        self._ghost_ids: tuple = ()
        self._ghost_colours: np.ndarray | None = None
        self.labels: dict[tuple[int, int], tuple[viser.LabelHandle, str, tuple[float, float]]] = {}
        self.trails = self.scene.add_line_segments("/trails", points=np.zeros((1, 2, 3), np.float32),
                                                   colors=np.zeros((1, 2, 3), np.uint8), thickness=0.025,
                                                   visible=False)
        self.trails_recent = self.scene.add_line_segments(
            "/trails_recent", points=np.zeros((1, 2, 3), np.float32), colors=np.zeros((1, 2, 3), np.uint8),
            thickness=0.025, visible=False)
        self._trails_at = -math.inf
        self._anchors: dict[int, np.ndarray] = {}  # last point of each trail when /trails was sent
        self.graph = self.scene.add_line_segments("/graph", points=np.zeros((1, 2, 3), np.float32),
                                                  colors=np.zeros((1, 2, 3), np.uint8), thickness=0.035,
                                                  visible=False)
        self._edges: tuple = ()

    def update(self, scene: Scene) -> None:
        robots = [b for b in scene.bodies if b.kind == wire.ROBOT]
        obstacles = [b for b in scene.bodies if b.kind != wire.ROBOT]
        self._update_bodies(robots, obstacles)
        self._update_labels(scene)
        if scene.trails is not None:
            self._update_trails(scene)
        if scene.edges is not None:
            self._edges = scene.edges
        self._update_graph(scene)
        self._update_markers(scene)
        centre = fleet_centre(scene)
        if centre is not None:
            snap = [round(c / GRID_SECTION_M) * GRID_SECTION_M for c in centre]
            self.grid.position = (snap[0], snap[1], -0.002)

    def _update_bodies(self, robots: list, obstacles: list) -> None:
        ids = tuple(b.id for b in robots)
        pos = np.array([(b.x, b.y, 0.0) for b in robots], np.float32).reshape(-1, 3)
        wxyz = np.array([yaw_wxyz(b.theta) for b in robots], np.float32).reshape(-1, 4)
        cols = np.array([b.colour if b.online else OFFLINE_COLOUR for b in robots], np.uint8).reshape(-1, 3)
        scales = np.array([1.25 if b.is_leader else 1.0 for b in robots], np.float32)
        self.robots.update(ids, pos, wxyz, cols, scales)
        opos = np.array([(b.x, b.y, 0.0) for b in obstacles], np.float32).reshape(-1, 3)
        self.obstacles.update(tuple(b.id for b in obstacles), opos, None,
                              np.array([b.colour for b in obstacles], np.uint8).reshape(-1, 3))
        every = robots + obstacles
        keys = tuple((b.kind, b.id) for b in every)
        allpos = np.concatenate([pos, opos])
        self.rings_r.update(keys, allpos, None, np.tile(np.array(RING_R_COLOUR, np.uint8), (len(every), 1)))
        hot = np.array([RING_HOT_COLOUR if b.intruded else RING_BIG_COLOUR for b in every], np.uint8).reshape(-1, 3)
        self.rings_big.update(keys, allpos, None, hot)

    def _update_labels(self, scene: Scene) -> None:
        seen = set()
        for b in scene.bodies:
            key = (b.kind, b.id)
            seen.add(key)
            text = b.label
            if b.kind == wire.ROBOT and not b.online and not scene.panel.presence_lost:
                text += " (offline)"
            if not b.valid:
                text += " (no pose)"
            if b.cut_off:
                text += " (cut off)"
            entry = self.labels.get(key)
            if entry is None:
                name = f"/labels/{'robot' if b.kind == wire.ROBOT else 'obstacle'}{b.id}"
                self.labels[key] = (self.scene.add_label(name, text, position=(b.x, b.y, Z_LABEL)), text, (b.x, b.y))
                continue
            handle, shown, at = entry
            moved = abs(b.x - at[0]) > LABEL_STEP_M or abs(b.y - at[1]) > LABEL_STEP_M
            if moved:
                handle.position = (b.x, b.y, Z_LABEL)
                at = (b.x, b.y)
            if text != shown:
                handle.text = text
            self.labels[key] = (handle, text, at)
        for key in [k for k in self.labels if k not in seen]:
            self.labels.pop(key)[0].remove()

    def _update_trails(self, scene: Scene) -> None:
        """Trails in two nodes: the whole trails, re-sent every ``TRAIL_REFRESH_S``, and only what
        each robot drew since then, re-sent at every trails update (the whole set of a 50-robot
        fleet is ~300 kB: sending it 10 times a second slowed both the server and the page)."""
        colour = {b.id: b.colour for b in scene.bodies if b.kind == wire.ROBOT}
        trails = {rid: tr for rid, tr in scene.trails.items() if tr.shape[0] >= 2}  # type: ignore[union-attr]
        now = time.monotonic()
        fade = scene.trail_fade or {}
        weights = {rid: fade.get(rid, np.ones(tr.shape[0])) for rid, tr in trails.items()}
        recent: dict[int, np.ndarray] | None = None
        recent_w: dict[int, np.ndarray] = {}
        if now - self._trails_at < TRAIL_REFRESH_S and set(trails) == set(self._anchors):
            recent = {}
            for rid, tr in trails.items():
                a = self._anchors[rid]
                at = np.flatnonzero((tr[:, 0] == a[0]) & (tr[:, 1] == a[1]))
                if at.size == 0:  # the anchor fell off the trail (or the world was reset)
                    recent = None
                    break
                recent[rid] = tr[at[-1]:]
                recent_w[rid] = weights[rid][at[-1]:]
        if recent is None:
            self._trails_at = now
            self._anchors = {rid: tr[-1].copy() for rid, tr in trails.items()}
            _set_segments(self.trails, trails, colour, weights)
            _set_segments(self.trails_recent, {}, colour, {})
        else:
            _set_segments(self.trails_recent, recent, colour, recent_w)

    def _update_graph(self, scene: Scene) -> None:
        pos = {b.id: (b.x, b.y) for b in scene.bodies if b.kind == wire.ROBOT}
        edges = [e for e in self._edges if e.a in pos and e.b in pos]
        if not edges:
            self.graph.visible = False
            return
        segs, cols = [], []
        for e in edges:
            a, b = np.array(pos[e.a], np.float32), np.array(pos[e.b], np.float32)
            colour = LINK_COLOURS.get(e.state, LINK_COLOURS["unknown"])
            if (dashes := LINK_DASHES.get(e.state)) is not None:  # k-th dash over [2k, 2k+1] of 2 dashes - 1 parts
                parts = 2 * dashes - 1
                for k in range(dashes):
                    segs.append((a + (b - a) * (2 * k / parts), a + (b - a) * ((2 * k + 1) / parts)))
                    cols.append(colour)
            else:
                segs.append((a, b))
                cols.append(colour)
        points = np.empty((len(segs), 2, 3), np.float32)
        points[:, :, :2] = np.array(segs, np.float32)
        points[:, :, 2] = Z_GRAPH
        self.graph.points = points
        self.graph.colors = np.repeat(np.array(cols, np.uint8)[:, None, :], 2, axis=1)
        self.graph.visible = True

    def _update_markers(self, scene: Scene) -> None:
        colour = {b.id: b.colour for b in scene.bodies if b.kind == wire.ROBOT}
        ids = tuple(sorted(scene.targets))
        pos = np.array([[*scene.targets[i], 0.0] for i in ids], np.float32).reshape(-1, 3)
        cols = np.array([colour.get(i, OFFLINE_COLOUR) for i in ids], np.uint8).reshape(-1, 3)
        self.targets.update(ids, pos, None, cols)
        self._update_ghosts(scene, colour)

    def _update_ghosts(self, scene: Scene, colour: dict[int, tuple[int, int, int]]) -> None:
        ids = tuple(sorted(scene.ghosts))
        if not ids:
            if self._ghost_ids:
                self.ghosts.visible = False
                self._ghost_ids = ()
            return
        poses = np.array([scene.ghosts[i] for i in ids], np.float64)
        segs = chevron_segments(poses, [ghost_scale(i) for i in ids])  # (4 G, 2, 2)
        points = np.empty((segs.shape[0], 2, 3), np.float32)
        points[:, :, :2] = segs
        # a level per chevron, 1 mm apart, so coinciding outlines do not z-fight
        points[:, :, 2] = (Z_GHOST + 0.001 * np.repeat(np.arange(len(ids)) % 16, 4))[:, None]
        cols = np.array([colour.get(i, OFFLINE_COLOUR) for i in ids], np.uint8)
        cols = np.repeat(np.repeat(cols, 4, axis=0)[:, None, :], 2, axis=1)
        self.ghosts.points = points
        if ids != self._ghost_ids or not np.array_equal(cols, self._ghost_colours):
            self.ghosts.colors = cols
            self._ghost_colours = cols
        if not self._ghost_ids:
            self.ghosts.visible = True
        self._ghost_ids = ids


def _set_segments(node: viser.LineSegmentsHandle, trails: dict[int, np.ndarray],
                  colour: dict[int, tuple[int, int, int]], weights: dict[int, np.ndarray]) -> None:
    """Draw polylines (robot id -> (k, 2) points) as one line-segment node, a colour per robot
    faded toward the background by each point's weight (robot id -> (k,))."""
    trails = {rid: tr for rid, tr in sorted(trails.items()) if tr.shape[0] >= 2}
    if not trails:
        node.visible = False
        return
    pts = np.concatenate(list(trails.values()))
    lengths = np.array([tr.shape[0] for tr in trails.values()])
    starts = np.ones(pts.shape[0], dtype=bool)  # a segment starts at every point but a trail's last
    starts[np.cumsum(lengths) - 1] = False
    idx = np.flatnonzero(starts)
    points = np.empty((idx.size, 2, 3), np.float32)
    points[:, 0, :2] = pts[idx]
    points[:, 1, :2] = pts[idx + 1]
    points[:, :, 2] = Z_TRAIL
    per_trail = np.array([colour.get(rid, OFFLINE_COLOUR) for rid in trails], np.uint8)
    w = np.concatenate([weights.get(rid, np.ones(tr.shape[0])) for rid, tr in trails.items()])
    per_point = fade_toward(np.repeat(per_trail, lengths, axis=0), w)
    colours = np.stack([per_point[idx], per_point[idx + 1]], axis=1)
    # points and colours change together, in the same atomic update
    node.points = points
    node.colors = colours
    node.visible = True


def fleet_centre(scene: Scene) -> tuple[float, float] | None:
    """The middle of the robots' extent (where the camera follows, see
    :func:`dashboard.framing.robots_centre`), or None without robots."""
    xy = [(b.x, b.y) for b in scene.bodies if b.kind == wire.ROBOT]
    if not xy:
        return None
    c = robots_centre(xy)
    return float(c[0]), float(c[1])


def fmt(value: float, spec: str, unit: str = "") -> str:
    """A number for the panel; "-" when unknown."""
    if value is None or not math.isfinite(value):
        return "-"
    return f"{value:{spec}}{unit}"


def followers_markdown(scene: Scene) -> str:
    """The per-follower table (leader path, distance to its formation slot, observer error,
    gains, loop latency, marked late beyond a frame period, watchdog)."""
    # short headers, said in full under the table: the long ones wrapped over five lines, and
    # watchdog ran past the panel's edge, in a 1280-wide window (a browser review)
    lines = ["| id | up | leader | slot m | obs. err | ς | ms | watchdog |",
             "|---|---|---|---|---|---|---|---|"]
    p = scene.panel
    # a command that comes more than a frame after its frame is late: the world applied the one
    # before (or stopped the robot) over that frame's step (a paused world's rate says nothing)
    period_ms = 1000.0 / p.frame_rate if p.frame_rate > 0 and not p.paused else math.inf
    for row in scene.rows or ():
        # (a non-breaking hyphen: "0.10-1.00" wrapped at its hyphen)
        gains = "-" if not math.isfinite(row.gain_min) else f"{row.gain_min:.2f}\u2011{row.gain_max:.2f}"
        latency = fmt(row.latency_ms, '.1f')
        if row.latency_ms > period_ms:
            latency = f"**{latency} (late)**"
        up = "?" if scene.panel.presence_lost else "yes" if row.online else "no"  # (router lost: unknown)
        leader = {True: "reached", False: "**cut off**", None: "-"}[row.leader_path]
        lines.append(f"| {row.id} | {up} | {leader} | {fmt(row.to_slot, '.2f')} | {fmt(row.observer_error, '.3f')} | {gains} | "
                     f"{latency} | {row.watchdog} |")
    if not scene.rows:
        lines.append("| - | - | - | - | - | - | - | - |")
    lines += ["", "*slot m*: distance to its formation slot p_L + Ξ_i; *obs. err*: its observer's error; *ς*: its "
              "APF gains, smallest and largest; *ms*: frame-to-command latency"]
    return "\n".join(lines)


def links_markdown(scene: Scene) -> str:
    """The link table: one row per graph link (0 is the leader), its state and each direction's."""
    lines = ["| link | state | as received (age of the last sample) |", "|---|---|---|"]
    for e in scene.edges or ():
        # an age below 0 is the telemetry's "no sample yet" (a dropped link forgets its samples)
        dirs = ", ".join(f"{recv}←{send} {state}" + (f" ({fmt(age, '.2f', ' s')})" if age >= 0 else "")
                         for recv, send, state, age in e.directions)
        lines.append(f"| {e.label} | {e.state} | {dirs or '-'} |")
    if not scene.edges:
        lines.append("| - | - | - |")
    return "\n".join(lines)


_MARKDOWN_SPECIALS = re.compile(r"([\\`*_{}\[\]()#+!|~])")


def markdown_text(text: str) -> str:
    """``text`` shown as it is in the panel's markdown: HTML escaped (viser renders raw HTML in
    markdown, scripts included) and markdown's specials backslashed. For what the fleet's messages
    say (a fault event's kind and reason are any string its publisher puts)."""
    return _MARKDOWN_SPECIALS.sub(r"\\\1", html.escape(text, quote=False))


def faults_markdown(scene: Scene, *, replay: bool = False) -> str:
    """The Faults folder: the faults going on and the launcher's last fault events, newest first,
    each at its simulated time, since this dashboard started (a fault event is not kept for a
    subscriber that comes later), or, in a replay, the recording's up to the play head."""
    on = "; ".join(f"{markdown_text(what)} ({'since before the world reset' if math.isnan(t) else f'since {t:.2f} s'})"
                   for t, what in scene.faults_on) or "none"
    of = "the recording's events up to here" if replay else "the events since this dashboard started"
    lines = [f"**Going on** (of {of}): {on}", ""]
    lines += [f"- t = {t:.2f} s: {markdown_text(text)}" for t, text in scene.faults] or ["No fault event yet."]
    return "\n".join(lines)


def online_label(p: Panel) -> str:
    """The panel's Robots online: ``3 of 4`` when the fleet's size is known (a scenario), else ``3``;
    unknown while the router is lost (with the count last seen), or not reached yet."""
    if p.presence_lost and not p.presence_known:
        return "unknown: no router reached yet"
    count = str(p.robots_online) + ("" if p.robots_expected is None else f" of {p.robots_expected}")
    return f"unknown: router lost (last seen {count})" if p.presence_lost else count


def leader_path_label(p: Panel) -> str:
    """The panel's Leader path: how many of the followers known the leader reaches through live
    links, and which are cut off (their observers dead-reckon); "-" before any follower reports
    its links, or while the router is lost."""
    known = p.leader_reached + len(p.cut_off)
    if p.presence_lost or known == 0:
        return "-"
    text = f"{p.leader_reached} of {p.followers} followers reached"
    if p.cut_off:
        text += f"; cut off: {', '.join(map(str, p.cut_off))} (dead-reckoning)"
    # (the rest named too: a killed follower was counted as not reached and named nowhere)
    if p.path_offline:
        text += f"; offline: {', '.join(map(str, p.path_offline))}"
    if p.path_unknown:
        text += f"; no links heard yet: {', '.join(map(str, p.path_unknown))}"
    return text


def world_label(p: Panel, *, replay: str | None = None) -> str:
    """The panel's World field: no frames yet, paused / running (as the newest frame says), no
    frames for a while (the fleet ended, the world or the router is down); in a replay
    (``replay`` "playing", "paused" or "ended") also the replay paused, or at its end."""
    if p.frames_seen == 0:
        return "no frames yet"
    if replay == "ended":
        return "end of the recording"
    if replay == "paused":
        return "replay paused"
    if p.presence_lost:
        return "router lost: no news of the world"
    if p.frames_missing_s > 0:
        return f"no frames for {p.frames_missing_s:.0f} s"
    return "paused" if p.paused else "running"


def frame_rate_label(p: Panel, *, replay: str | None = None) -> str:
    """The panel's Frame rate: frames per second as the model counts them; at the end of a replay
    (``replay`` "ended", see :func:`world_label`) no frame comes any more: 0 Hz, and the rate the
    recording ended at (the replay's clock stops at its end, so the rate of its last 2 s stood
    there as if frames still came), and none while a replay is paused; a paused world's frames
    are said to be paused ones. Before the first frame: "-" (the World field says no frames yet;
    it read "0.0 Hz" as if a world had stopped)."""
    if p.frames_seen == 0:
        return "-"
    if replay == "ended":
        ended = "" if not math.isfinite(p.frame_rate) or p.frame_rate <= 0 else f" (ended at {p.frame_rate:.1f} Hz)"
        return "0 Hz" + ended
    if replay == "paused":  # (the rate of the last 2 s played stood there)
        return "0 Hz (replay paused)"
    rate = fmt(p.frame_rate, ".1f", " Hz")
    # a paused world still sends its frames (paused ones, which no robot answers)
    return rate + " (paused frames)" if p.paused and rate != "-" else rate


class PanelView:
    """The live values, tables and plots of the panel."""

    PLOT_POINTS = 600

    def __init__(self, server: viser.ViserServer) -> None:
        gui = server.gui
        self.banner = gui.add_markdown("", visible=False, order=0)
        with gui.add_folder("Status", order=10):
            self.connection = gui.add_text("Router", "connecting...", disabled=True)
            self.online = gui.add_text("Robots online", "0", disabled=True,  # (a number field looked editable)
                                       hint="robots (leader and followers) holding their liveliness token, of "
                                            "the scenario's fleet")
            self.leader_path = gui.add_text(
                "Leader path", "-", multiline=True, disabled=True,
                hint="followers whose observers the leader's state reaches through live links (its own "
                     "or a reached neighbour's); a cut-off one estimates the leader by dead reckoning")
            self.sim_time = gui.add_text("Sim time", "-", disabled=True)
            self.world = gui.add_text("World", "no frames yet", disabled=True)
            self.frame_rate = gui.add_text("Frame rate", "-", disabled=True)
            self.E = gui.add_text("E(t)", "-", disabled=True,
                                  hint="formation criterion of section V-A-1, with the offsets the followers report: "
                                       "after a preset, its offsets (formation run's status line and the reports "
                                       "take the scenario's)")
            self.min_distance = gui.add_text("Min distance", "-", disabled=True,
                                             hint="smallest robot-robot / robot-obstacle centre distance, with r")
        with gui.add_folder("Plots", order=30):
            empty = _no_points(1)
            # a log axis with one labelled line per decade (uPlot's own labels of a log axis read
            # "0" below 1e-3, and its minor lines fill the plot); E below 1e-6 is settled anyway
            decades = tuple(10.0 ** k for k in range(E_PLOT_DECADES[0], E_PLOT_DECADES[1] + 1))
            self.plot_E = gui.add_uplot(
                data=empty, series=({"label": "t (s)"}, {"label": "E(t)", "stroke": "#1f77b4", "width": 2}),
                scales={"x": {"time": False}, "y": {"distr": 3, "range": (decades[0], decades[-1])}},
                axes=({}, {"splits": decades, "size": 48,  # a line per decade, a label every other one
                           "values": tuple(_decade_label(d) if round(np.log10(d)) % 2 == 0 else "" for d in decades)}),
                padding=(14, 8, 0, 0), title="E(t)", aspect=2.0)
            self.plot_d = gui.add_uplot(
                data=_no_points(2),
                series=({"label": "t (s)"}, {"label": "min distance (m)", "stroke": "#2ca02c", "width": 2},
                        {"label": "r", "stroke": "#d62728", "width": 1, "dash": [6, 4]}),
                scales={"x": {"time": False}}, title="Min distance", aspect=2.0)
        with gui.add_folder("Followers", order=40):
            self.followers = gui.add_markdown(followers_markdown(_EMPTY))
        with gui.add_folder("Links", order=50):
            self.links = gui.add_markdown(links_markdown(_EMPTY))
        with gui.add_folder("Faults", order=55):  # (the launcher's: the plan's and formation fault's)
            self.faults = gui.add_markdown(faults_markdown(_EMPTY))
        self._faults_shown = (_EMPTY.faults, _EMPTY.faults_on)
        self._plots_at = -math.inf
        self._last_hist_len = -1

    def set_connection(self, ok: bool, text: str) -> None:
        self.connection.value = text
        if ok:
            self.banner.visible = False
        else:
            self.banner.content = f"**{text}**"
            self.banner.visible = True

    def show_stopped(self, text: str) -> None:
        """The dashboard's last words to its tabs: a tab kept the last update (World "running",
        every robot online, links fresh) as if the fleet still ran."""
        self.world.value = text
        self.frame_rate.value = "-"
        self.connection.value = "dashboard stopped"
        self.banner.content = f"**{text}: the values below are the last it had**"
        self.banner.visible = True

    def update(self, scene: Scene, now: float, *, plots_period: float = 0.25, replay: str | None = None) -> None:
        """Live values every update; the tables when the scene has them; plots every
        ``plots_period`` seconds (``now``: a monotonic clock; ``replay``: see :func:`world_label`)."""
        p = scene.panel
        self.online.value = online_label(p)
        self.leader_path.value = leader_path_label(p)
        self.sim_time.value = fmt(p.sim_time, ".2f", " s")
        self.world.value = world_label(p, replay=replay)
        self.frame_rate.value = frame_rate_label(p, replay=replay)
        self.E.value = fmt(p.E, ".4g")
        self.min_distance.value = f"{fmt(p.min_distance, '.3f', ' m')} (r = {p.r:g} m)"
        if scene.rows is not None:
            self.followers.content = followers_markdown(scene)
        if scene.edges is not None:
            self.links.content = links_markdown(scene)
        if (scene.faults, scene.faults_on) != self._faults_shown:  # (only when they change: rare)
            self._faults_shown = (scene.faults, scene.faults_on)
            self.faults.content = faults_markdown(scene, replay=replay is not None)
        if now - self._plots_at >= plots_period:
            self._plots_at = now
            self._update_plots(scene)

    def _update_plots(self, scene: Scene) -> None:
        t, E, d = scene.history
        if t.size == 0:
            if self._last_hist_len != 0:
                _set_plot(self.plot_E, t, E)
                _set_plot(self.plot_d, t, d, d)
                self._last_hist_len = 0
            return
        stride = max(1, int(math.ceil(t.size / self.PLOT_POINTS)))
        t, E, d = t[::-1][::stride][::-1], E[::-1][::stride][::-1], d[::-1][::stride][::-1]  # keep the newest
        ok = np.isfinite(E) & (E > 0)
        _set_plot(self.plot_E, t[ok], E[ok])
        okd = np.isfinite(d)
        _set_plot(self.plot_d, t[okd], d[okd], np.full(int(okd.sum()), scene.panel.r))
        self._last_hist_len = t.size


def _set_plot(plot, t: np.ndarray, *series: np.ndarray) -> None:
    """A panel plot's data, or :func:`_no_points` when there is no point (a history just cleared,
    or one whose E is not known yet: every point filtered out)."""
    plot.data = (t, *series) if t.size else _no_points(len(series))


def _no_points(n_series: int) -> tuple[np.ndarray, ...]:
    """What a panel plot shows before its first point: one point at t = 0, NaN in every series.
    Not zero-length arrays: a uPlot the page drew with no point at all never draws again (seen
    after Pause, Reset world, Resume: blank for good in the open tab; viser 1.1.1's uPlot, and the
    same for a tab open before the first frame)."""
    return (np.zeros(1), *(np.full(1, np.nan) for _ in range(n_series)))


def _empty_scene() -> Scene:
    from dashboard.model import SceneModel

    return SceneModel().scene(0.0)


_EMPTY = _empty_scene()
