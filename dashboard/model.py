"""The dashboard's scene model: wire messages in, what to draw out. No viser, no zenoh.

The viser app (:mod:`dashboard.app`) feeds this model and renders :meth:`SceneModel.scene`; the
replay feeds it from a recording; the unit tests feed it by hand. It keeps only the latest sample
of each stream (frame, leader state, each follower's estimate, telemetry and command) plus a few
bounded, derived series: a trail per robot and the E(t) / minimum-distance history of the plots.

Definitions (the same as the README's, computed from what the dashboard receives):

* **Robots online**: the robots whose process holds its liveliness token ``alive/<id>`` (the
  leader is robot 0, followers 1..N). The world, the recorder and dashboards hold tokens with
  non-numeric names and do not count.
* **E(t)**: the criterion of section V-A-1 on the poses of the latest mocap frame, with each
  follower's *current* offset Xi_i (from its telemetry, so a new formation preset counts; the
  scenario's before telemetry arrives). NaN until every follower has a pose and an offset.
* **Min distance**: the smallest centre distance between two robots or a robot and an obstacle.
* **Frame rate**: mocap frames per wall-clock second, from the frames' sequence numbers over the
  last ~2 s of receptions (frames the dashboard skipped still count); 0 once no frame came for 1 s.
* **Intruded** ring: another body's centre is within R of this body's centre (an obstacle is
  intruded only by robots: obstacles do not avoid each other).
* **Link health**: follower i's telemetry reports the state of each incoming link (from peer j,
  or from the leader, peer 0). An edge i-j is drawn in the worst state of its two directions
  (dropped > stale > missing > lossy > fresh); a direction whose follower is offline or has sent no
  telemetry for ``telemetry_timeout_s`` (while the world runs: robots do not answer a paused
  one) is unknown and does not count; an edge with no known direction is "unknown".
* **Leader path**: a follower is reached by the leader when its telemetry reports a live ("fresh"
  or "lossy") link from the leader or from a follower the leader reaches; one that reports its
  links and is reached by none is *cut off*: no leader information gets to its observer, which
  dead-reckons its estimate (:func:`leader_paths`; one that a follower without a report might
  reach is unknown, not cut off). A kill, a dropped or fully lossy link, a
  partition and a lost leader all show here, whoever made them (the panel, ``formation fault``,
  the plan).
* **Faults**: the launcher's fault events (``faults/events``: a plan's faults and those of
  ``formation fault``, started, ended, scheduled, queued or refused), the last FAULT_LOG, and the faults
  started and not ended; a world reset is a line of that log (the events before it are of the
  earlier run) and a fault going on across it is from before it. The panel's own link controls
  act on the robots directly and are not among them.
* **Trail fade**: a trail point's weight in [0, 1] (1 at the newest point, 0 where the trail
  ends; a robot that stands still adds no point, so after ``trail_fade_s`` its trail is gone),
  the square root of the smaller of its age ramp (1 - age / ``trail_fade_s``, age in simulated
  seconds) and its place in the trail's buffer (the root keeps most of a trail strong and fades
  its end); the renderer blends the robot's colour toward the background by it, so a
  trail reads as a path with a head (a circling robot leaves a fading arc, not a closed ring).
* **Ghost**: follower i's estimate (x̂, ŷ, θ̂) of the leader, drawn as an outlined chevron in i's
  colour whose size cycles with i (:func:`ghost_scale`), so estimates that agree with each
  other and with the leader nest instead of hiding one another.
* **Observer error** of follower i: the largest absolute component of (x̂-x_L, ŷ-y_L, θ̂-θ_L
  wrapped, v̂-v_L, ŵ-w_L), its estimate moved along its rates to the stamp of the leader state
  (as ``observer_error`` of timeseries.csv, per follower).
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from agents import wire
from agents.core.angles import wrap

log = logging.getLogger("formation.dashboard")

MAX_EDGES = 16 * wire.MAX_BODIES  # link edges drawn at most (a fleet's graph has far fewer)

Array = npt.NDArray[np.float64]

LEADER_COLOUR = (255, 179, 0)  # amber
OBSTACLE_COLOUR = (110, 110, 120)
# followers cycle through these 9 (Tableau 10 without its orange, which is close to the leader's,
# and its grey, which read as an offline robot, an obstacle or an unknown link; a dark blue added)
FOLLOWER_COLOURS = (
    (31, 119, 180), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75),
    (227, 119, 194), (23, 190, 207), (188, 189, 34), (57, 59, 121),
)

BACKGROUND_COLOUR = (255, 255, 255)  # the page's (viser's light theme): trails fade toward it
GHOST_SCALES = (1.0, 1.3, 1.6, 1.9)  # follower i's ghost takes GHOST_SCALES[(i - 1) % 4]
GHOST_LENGTH_M = 0.32  # a ghost chevron at scale 1: tip to back (m)
GHOST_WIDTH_M = 0.24  # and across its back (m)

LINK_STATES = ("fresh", "lossy", "missing", "stale", "dropped")  # from best to worst
PRESETS = ("scenario", "line", "wedge", "column")


def robot_colour(robot: int) -> tuple[int, int, int]:
    """The colour of a robot everywhere on the page (body, trail, target, ghost)."""
    if robot == wire.LEADER_ID:
        return LEADER_COLOUR
    return FOLLOWER_COLOURS[(robot - 1) % len(FOLLOWER_COLOURS)]


def ghost_scale(follower: int) -> float:
    """The size of follower ``follower``'s ghost relative to GHOST_LENGTH_M (see the module docstring)."""
    return GHOST_SCALES[(int(follower) - 1) % len(GHOST_SCALES)]


def chevron_segments(poses: npt.ArrayLike, scales: npt.ArrayLike) -> Array:
    """The outline of a chevron (an arrowhead pointing along the heading) at each pose.

    Args:
        poses: (G, 3) x, y, theta (world frame, m and rad).
        scales: (G,) size of each chevron relative to GHOST_LENGTH_M x GHOST_WIDTH_M.

    Returns:
        (4 G, 2, 2) line segments in the plane, the 4 of chevron g at rows 4 g .. 4 g + 3: tip to
        left back corner, to the notch, to the right back corner, back to the tip. The chevron is
        centred on its pose (tip at +L/2 along the heading, back corners at -L/2).
    """
    p = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    s = np.asarray(scales, dtype=np.float64).reshape(-1)
    if s.shape[0] != p.shape[0]:
        raise ValueError(f"need one scale per pose, got {s.shape[0]} scales for {p.shape[0]} poses")
    half_l, half_w = GHOST_LENGTH_M / 2, GHOST_WIDTH_M / 2
    # the outline in the chevron's own frame, closed: tip, left back, notch, right back, tip
    local = np.array([[half_l, 0.0], [-half_l, half_w], [-half_l / 2, 0.0], [-half_l, -half_w], [half_l, 0.0]])
    c, sn = np.cos(p[:, 2]), np.sin(p[:, 2])
    rot = np.stack([np.stack([c, -sn], -1), np.stack([sn, c], -1)], -2)  # (G, 2, 2)
    pts = np.einsum("gij,kj->gki", rot, local) * s[:, None, None] + p[:, None, :2]  # (G, 5, 2)
    return np.stack([pts[:, :-1], pts[:, 1:]], axis=2).reshape(-1, 2, 2)


def trail_weights(stamps: npt.ArrayLike, now: float, fade_s: float, capacity: int) -> Array:
    """The fade weight of each point of a trail (see the module docstring): (k,) in [0, 1].

    Args:
        stamps: (k,) simulated time of each point, oldest first.
        now: the latest frame's stamp (s).
        fade_s: age at which a point has faded out (s).
        capacity: points the trail's buffer holds (a full buffer fades out at its oldest point,
            so a fast robot's trail does not end abruptly).
    """
    t = np.asarray(stamps, dtype=np.float64).reshape(-1)
    k = t.shape[0]
    by_age = 1.0 - (now - t) / fade_s
    by_place = (np.arange(k) + 1 + max(capacity - k, 0)) / capacity
    return np.sqrt(np.clip(np.minimum(by_age, by_place), 0.0, 1.0))


def fade_toward(colour: npt.ArrayLike, weights: npt.ArrayLike,
                background: tuple[int, int, int] = BACKGROUND_COLOUR) -> npt.NDArray[np.uint8]:
    """``colour`` (3,) or (k, 3) blended toward ``background`` by (k,) weights (1: the colour,
    0: the background): (k, 3) uint8."""
    w = np.asarray(weights, dtype=np.float64).reshape(-1, 1)
    c = np.asarray(colour, dtype=np.float64).reshape(-1, 3)
    bg = np.asarray(background, dtype=np.float64)
    return np.rint(bg + (c - bg) * w).astype(np.uint8)


FAULT_LOG = 8  # the launcher's fault events the panel lists, newest first
FAULTS_ON = 64  # faults going on kept at most
FAULT_TEXT_CHARS = 200  # a refusal's reason is cut there


def fault_event_text(ev: wire.FaultEvent) -> tuple[str, str]:
    """(the fault, the event) for the panel, as `formation fault` says them: ``drop_link 1-2``,
    ``drop_link 1-2 started; it leaves followers 2, 3 with no path to the leader: ...``; ``kill
    robot 2 ended``, ``kill robot 2 scheduled for t = 30 s``, ``kill robot 2 queued for the first
    frame``, ``kill robot 2 refused: follower 2 is not running``."""
    from deploy.faults import cut_off_of, describe, detail_of
    from deploy.scenario import cut_off_phrase

    detail = detail_of(ev)
    loss = detail.get("loss")
    host = detail.get("host")  # (a host's partition; any string a publisher put: shown as text)
    what = describe(ev.kind, ev.robot, ev.peer, loss=loss if isinstance(loss, (int, float)) else 0.0,
                    host=host[:16] if isinstance(host, str) else "")
    if ev.phase == "start":
        cut = cut_off_of(ev)
        text = f"{what} started" + (f"; it leaves {cut_off_phrase(cut)}" if cut else "")
    elif ev.phase == "end":
        text = f"{what} ended"
    elif ev.phase == "scheduled":
        at = detail.get("at")
        text = f"{what} scheduled" + (f" for t = {at:g} s" if isinstance(at, (int, float)) else "")
    elif ev.phase == "queued":
        text = f"{what} queued for the first frame"
    else:
        text = f"{what} refused: {detail.get('reason', '?')}"
    return what, text[:FAULT_TEXT_CHARS]


LIVE_LINK_STATES = ("fresh", "lossy")  # a link whose newest sample is in use (a lossy one: those it keeps)


def leader_paths(directions: Mapping[tuple[int, int], tuple[str, float]],
                 followers: Iterable[int]) -> dict[int, bool | None]:
    """Which followers the leader reaches now through live links, by the links their telemetry
    reports (``directions``: (receiver, sender) -> (state, age), those of followers online and
    heard from): True reached (a path of live links from the leader), False cut off (no path from
    the leader nor from any follower without a report, which may be reached: a follower behind
    one that has not reported yet, after a reset or a dashboard's start, is not cut off), None
    unknown (neither: no report from it, or its path goes through one without a report)."""
    from agents.core.graph import unreachable_followers

    ids = list(followers)
    at = {i: k for k, i in enumerate(ids)}
    # a[s, r]: r takes s's samples over a live link; heard[r]: r takes the leader's
    a = np.zeros((len(ids), len(ids)), dtype=bool)
    heard = np.zeros(len(ids), dtype=bool)
    for (receiver, sender), (state, _age) in directions.items():
        if state in LIVE_LINK_STATES and receiver in at:
            if sender == wire.LEADER_ID:
                heard[at[receiver]] = True
            elif sender in at:
                a[at[sender], at[receiver]] = True
    reporting = {receiver for receiver, _sender in directions}
    silent = np.array([i not in reporting for i in ids], dtype=bool)
    unreached = {ids[k - 1] for k in unreachable_followers(a, heard)}
    cut = {ids[k - 1] for k in unreachable_followers(a, heard | silent)}  # (a silent one may be reached)
    return {i: False if i in cut else None if i in unreached else True for i in ids}


def edge_label(a: int, b: int) -> str:
    """"1-2" for followers 1 and 2, "0-1" for the leader link of follower 1 (smaller id first)."""
    a, b = sorted((int(a), int(b)))
    return f"{a}-{b}"


def parse_edge_label(label: str) -> tuple[int, int]:
    """The inverse of :func:`edge_label`; raises ValueError on anything else."""
    parts = label.strip().split("-")
    if len(parts) != 2 or not all(p.isdigit() for p in parts):
        raise ValueError(f"a link is written like 1-2 (0 is the leader), got {label!r}")
    a, b = sorted((int(parts[0]), int(parts[1])))
    if a == b:
        raise ValueError(f"a link joins two different robots, got {label!r}")
    return a, b


def formation_preset(name: str, follower_ids: Sequence[int], spacing: float,
                     scenario_xi: Mapping[int, tuple[float, float]] | None = None) -> dict[int, tuple[float, float]]:
    """Offsets Xi_i (world frame, m) of a formation preset, by follower id (in id order).

    Args:
        name: "scenario" (the scenario's offsets), "line" (abreast, ``spacing`` behind the
            leader), "wedge" (a V opening backwards) or "column" (single file).
        follower_ids: the followers to place.
        spacing: distance between neighbouring slots and from the leader (m); keep it above R.
        scenario_xi: the scenario's offsets (needed for "scenario").

    Raises:
        ValueError: unknown preset, or "scenario" without offsets for every follower.
    """
    ids = sorted(int(i) for i in follower_ids)
    s = float(spacing)
    if name == "scenario":
        missing = [i for i in ids if scenario_xi is None or i not in scenario_xi]
        if missing:
            raise ValueError(f"the scenario's formation is not known for followers {missing}")
        return {i: (float(scenario_xi[i][0]), float(scenario_xi[i][1])) for i in ids}  # type: ignore[index]
    n = len(ids)
    out: dict[int, tuple[float, float]] = {}
    for k, i in enumerate(ids):
        if name == "line":
            out[i] = (-s, (k - (n - 1) / 2) * s)
        elif name == "column":
            out[i] = (-(k + 1) * s, 0.0)
        elif name == "wedge":
            rank = k // 2 + 1
            side = 1.0 if k % 2 == 0 else -1.0
            out[i] = (-rank * s, side * rank * s)
        else:
            raise ValueError(f"unknown formation preset {name!r} (expected one of {', '.join(PRESETS)})")
    return out


# -- what the model hands out --------------------------------------------------------------
class _RestartKeeper:
    """What an operator set from the panel, kept for followers that start again: the followers
    whose token came back since (a process started again), whose new process is heard from
    REPORT_DELAY_S later (what came before is its old process's), sent the setting again every
    RESEND_S until it reports it. Only those: a router that comes back (every token back at once,
    the followers as they were) sends nothing, and two dashboards do not fight over the others.
    """

    RESEND_S = 1.0  # s
    # s after a token came back before a report counts as its new process's (the dashboard holds
    # telemetry up to 0.25 s before it decodes it: the old process's last could come after)
    REPORT_DELAY_S = 0.5

    def __init__(self) -> None:
        self._alive: set[int] = set()
        self._back: dict[int, float] = {}  # follower -> when its token came back
        self._sent_at: dict[int, float] = {}

    def _keeps(self, robot: int) -> bool:
        """Whether a setting is kept for follower ``robot``."""
        raise NotImplementedError

    def _heard(self, tokens: Iterable[str], reported_at: Mapping[int, float], now: float) -> list[int]:
        """Take the tokens up now (as they are: a restart shorter than the dashboard's grace for
        a token gone must still be seen); the followers back and heard from since (``reported_at``:
        when each last reported, on the clock of ``now``), to check."""
        robots = {r for r in (wire.robot_of_alive(n) for n in tokens) if r is not None}
        for i in robots - self._alive:
            if self._keeps(i):
                self._back[i] = now
        self._alive = robots
        return [i for i, since in sorted(self._back.items())
                if i in robots and reported_at.get(i, -math.inf) >= since + self.REPORT_DELAY_S]

    def _resend(self, robot: int, now: float) -> bool:
        """Whether to send ``robot`` its setting again now (at most every RESEND_S)."""
        if now - self._sent_at.get(robot, -math.inf) < self.RESEND_S:
            return False
        self._sent_at[robot] = now
        return True


class FormationKeeper(_RestartKeeper):
    """The formation an operator applied from the panel, kept for followers that start again.

    A follower process starts on its scenario offset: a follower killed and restarted after a
    preset stood on its old slot among the others on the new ones, with the panel still naming
    the preset. :meth:`due` names the followers to send their applied offset again: those whose
    token came back after the preset was applied and whose new process reports another offset.
    """

    def __init__(self) -> None:
        super().__init__()
        self.applied: dict[int, tuple[float, float]] = {}

    def _keeps(self, robot: int) -> bool:
        return robot in self.applied

    def apply(self, xi: dict[int, tuple[float, float]]) -> None:
        """The operator sent these offsets to every follower."""
        self.applied = {int(i): (float(x), float(y)) for i, (x, y) in xi.items()}
        self._back.clear()

    def due(self, tokens: Iterable[str], reported: dict[int, tuple[tuple[float, float], float]],
            now: float) -> dict[int, tuple[float, float]]:
        """Offsets to send now.

        Args:
            tokens: the tokens up now.
            reported: each follower's last reported offset and when it was received (the clock
                of ``now``).
            now: the time (s).
        """
        out = {}
        for i in self._heard(tokens, {i: at for i, (_xi, at) in reported.items()}, now):
            if math.dist(reported[i][0], self.applied[i]) < 1e-9:
                del self._back[i]
            elif self._resend(i, now):
                out[i] = self.applied[i]
        return out


class LinkKeeper(_RestartKeeper):
    """The links an operator dropped or made lossy from the panel, kept for followers that start
    again.

    A follower process starts with every link up and nothing lost (the launcher restarts the
    followers of its own faults with ``--link-down`` / ``--link-loss``, but knows nothing of the
    panel's): a link dropped from the panel came back half up after a kill and restart of one end
    (1<-2 dropped, 2<-1 fresh), and a leader link came back whole. :meth:`due` names the SetLinks
    to send again: to the followers whose token came back after the link was set and whose new
    process reports it undone (a drop not "dropped", a loss "fresh").

    ``links``: (a, b) -> (up, loss) as last set from the panel (a < b, a = 0 for the leader link of
    follower b); a link restored (up, nothing lost) is not kept. ``set_at``: when each was set.
    """

    REPORT_S = 2.0  # s a link set from the panel counts as set before telemetry says so

    def __init__(self) -> None:
        super().__init__()
        self.links: dict[tuple[int, int], tuple[bool, float]] = {}
        self.set_at: dict[tuple[int, int], float] = {}

    def _keeps(self, robot: int) -> bool:
        return bool(self.ends(robot))

    def set(self, a: int, b: int, up: bool, loss: float, now: float = -math.inf) -> None:
        """The operator set link a-b (a SetLink to each follower end, as sent) at time ``now``."""
        self.set_at[(a, b)] = now
        if up and loss == 0.0:
            self.links.pop((a, b), None)
        else:
            self.links[(a, b)] = (up, loss)

    def forget(self, a: int, b: int) -> None:
        """Link a-b was set again elsewhere (``formation fault``, another dashboard)."""
        self.links.pop((a, b), None)

    def forget_undone(self, shown: Mapping[str, str], now: float) -> None:
        """Forget the kept links that the running fleet shows undone (``shown``: label -> state,
        from its telemetry), REPORT_S after they were set (the time it takes to say so), no end
        of them restarted: they were set again elsewhere (formation fault restore_link, another
        dashboard)."""
        for (a, b), (up, _loss) in list(self.links.items()):
            state = shown.get(edge_label(a, b), "unknown")
            if (state != "unknown" and link_undone(state, up) and not self.restarting(a, b)
                    and now - self.set_at.get((a, b), -math.inf) >= self.REPORT_S):
                self.forget(a, b)

    def restarting(self, a: int, b: int) -> bool:
        """Whether an end of link a-b came back and has not yet reported the link as set."""
        return a in self._back or b in self._back

    def ends(self, robot: int) -> list[tuple[int, bool, float]]:
        """(peer, up, loss) of each kept link that follower ``robot`` receives."""
        return [(a if robot == b else b, up, loss) for (a, b), (up, loss) in sorted(self.links.items())
                if robot in (a, b) and robot != wire.LEADER_ID]

    def due(self, tokens: Iterable[str], reported: dict[int, tuple[dict[int, str], float]],
            now: float) -> list[tuple[int, int, bool, float]]:
        """(follower, peer, up, loss) of the SetLinks to send now.

        Args:
            tokens: the tokens up now.
            reported: each follower's last reported link states (peer -> state) and when they
                were received (the clock of ``now``).
            now: the time (s).
        """
        out = []
        for i in self._heard(tokens, {i: at for i, (_states, at) in reported.items()}, now):
            states = reported[i][0]
            undone = [(peer, up, loss) for peer, up, loss in self.ends(i) if link_undone(states.get(peer), up)]
            if not undone:
                del self._back[i]
            elif self._resend(i, now):
                out += [(i, peer, up, loss) for peer, up, loss in undone]
        return out


def link_undone(state: str | None, up: bool) -> bool:
    """Whether a link reported in ``state`` no longer is as the panel set it: a drop not
    "dropped", a loss "fresh" (a new process's link loses nothing; a lossy link it was told of
    reads "lossy", or "missing" / "stale" while it keeps no sample). None: not reported."""
    if state is None:
        return False
    return state != "dropped" if not up else state == "fresh"


@dataclass(frozen=True)
class BodyView:
    """One body of the latest frame (last valid pose if this frame had none for it)."""

    id: int
    kind: int  # wire.ROBOT or wire.OBSTACLE
    x: float
    y: float
    theta: float
    valid: bool  # the latest frame had a valid pose for it
    colour: tuple[int, int, int]
    label: str
    online: bool  # robots: liveliness token present; obstacles: always True
    intruded: bool  # another body within R (see the module docstring)
    cut_off: bool = False  # a follower the leader does not reach (see Leader path in the module docstring)

    @property
    def is_leader(self) -> bool:
        return self.kind == wire.ROBOT and self.id == wire.LEADER_ID


@dataclass(frozen=True)
class EdgeView:
    """A communication link: a < b, a = 0 for the leader link of pinned follower b."""

    a: int
    b: int
    state: str  # "fresh", "lossy", "missing", "stale", "dropped" or "unknown"
    directions: tuple[tuple[int, int, str, float], ...]  # (receiver, sender, state, age s)

    @property
    def label(self) -> str:
        return edge_label(self.a, self.b)


@dataclass(frozen=True)
class FollowerRow:
    id: int
    online: bool
    observer_error: float  # NaN if unknown
    gain_min: float
    gain_max: float
    latency_ms: float
    compute_ms: float
    watchdog: str  # "ok", "no-pose", "no-frames", "geofence" or "-" (no telemetry)
    xi: tuple[float, float] | None
    v: float
    w: float
    rejected: int
    leader_path: bool | None = None  # reached by the leader (True), cut off (False), unknown (None)
    to_slot: float = math.nan  # m from its formation target p_L + Xi_i (NaN: no pose or no target)


@dataclass(frozen=True)
class Panel:
    robots_online: int
    robots_expected: int | None  # leader + followers, if known
    sim_time: float  # s, NaN before the first frame
    frame_rate: float  # frames per wall second
    E: float
    min_distance: float  # m, NaN if fewer than two bodies
    r: float
    R: float
    paused: bool
    frames_seen: int
    frames_missing_s: float = 0.0  # wall s since the last frame, when longer than the world's usual gap; else 0
    presence_lost: bool = False  # no router: who is alive is unknown (the last known is kept)
    # the followers known (rows), those the leader reaches, and those cut off from it (Leader path)
    followers: int = 0
    leader_reached: int = 0
    cut_off: tuple[int, ...] = ()
    # of the others (no link known): those whose token is gone, and those up but not heard yet
    path_offline: tuple[int, ...] = ()
    path_unknown: tuple[int, ...] = ()
    presence_known: bool = True  # any liveliness seen yet (False: no router reached so far)


@dataclass(frozen=True)
class Scene:
    """Everything the renderer needs, for one update."""

    seq: int  # of the latest frame (-1: none yet)
    frame_wall: float  # publisher clock of that frame (NaN: none)
    bodies: tuple[BodyView, ...]
    trails: Mapping[int, Array] | None  # robot id -> (k, 2) oldest first (None: not asked for)
    trail_fade: Mapping[int, Array] | None  # robot id -> (k,) fade weight of each trail point
    targets: Mapping[int, tuple[float, float]]  # follower id -> p_L + Xi_i
    ghosts: Mapping[int, tuple[float, float, float]]  # follower id -> its estimate (x̂, ŷ, θ̂)
    edges: tuple[EdgeView, ...] | None  # None: not asked for
    panel: Panel
    rows: tuple[FollowerRow, ...] | None  # None: not asked for
    history: tuple[Array, Array, Array]  # (t, E, min distance), each (H,)
    faults: tuple[tuple[float, str], ...] = ()  # the launcher's last fault events (sim t, text), newest first
    faults_on: tuple[tuple[float, str], ...] = ()  # the faults going on (since sim t, what), oldest first


class _Trail:
    """A robot's trail: a ring buffer of the last ``capacity`` points (x, y, stamp), (capacity, 3)."""

    __slots__ = ("buf", "n", "head")

    def __init__(self, capacity: int) -> None:
        self.buf = np.empty((capacity, 3), dtype=np.float64)
        self.n = 0
        self.head = 0  # where the next point goes

    def add(self, x: float, y: float, stamp: float, min_step: float) -> None:
        if self.n:
            last = self.buf[self.head - 1]
            if math.hypot(x - last[0], y - last[1]) < min_step:
                return
        self.buf[self.head] = (x, y, stamp)
        self.head = (self.head + 1) % self.buf.shape[0]
        self.n = min(self.n + 1, self.buf.shape[0])

    def array(self) -> Array:
        """The points with their stamps, oldest first: (n, 3), a copy."""
        if self.n < self.buf.shape[0]:
            return self.buf[:self.n].copy()
        return np.concatenate([self.buf[self.head:], self.buf[:self.head]])


@dataclass
class _Stamped:
    msg: object
    recv_wall: float


@dataclass
class SceneModel:
    """The latest state of a fleet as seen from its messages.

    Args (all optional: without them the model learns the fleet from its messages):
        n_followers: N, if known (scenario).
        xi: scenario offsets by follower id.
        edges: scenario graph edges (i, j) between followers.
        pinned: pinned followers (each has a leader link 0-i).
        r, R: collision and detection radii (m); defaults of the scenario schema.
        trail_points: points kept per trail.
        trail_step_m: a trail point is added once the robot moved this far from the last one.
        trail_fade_s: simulated seconds over which a trail point fades out (and is dropped).
        history_points: points kept in the E / min-distance history.
        telemetry_timeout_s: wall seconds after which a follower's telemetry no longer counts
            for the link states.
    """

    n_followers: int | None = None
    xi: dict[int, tuple[float, float]] = field(default_factory=dict)
    edges: Sequence[tuple[int, int]] = ()
    pinned: Sequence[int] = ()
    r: float = 0.165
    R: float = 0.6
    trail_points: int = 200
    trail_step_m: float = 0.05
    trail_fade_s: float = 15.0
    history_points: int = 2400
    telemetry_timeout_s: float = 1.0
    body_ids: Sequence[int] = ()  # the scenario's bodies: always admitted (see _admit)

    def __post_init__(self) -> None:
        if self.trail_points < 2 or self.history_points < 2:
            raise ValueError("trail_points and history_points must be at least 2")
        if not self.trail_fade_s > 0:
            raise ValueError(f"trail_fade_s must be positive, got {self.trail_fade_s}")
        if not 0 < self.r < self.R:
            raise ValueError(f"need 0 < r < R, got r={self.r}, R={self.R}")
        self.scenario_xi: dict[int, tuple[float, float]] = dict(self.xi)
        self._edges: set[tuple[int, int]] = {tuple(sorted((int(a), int(b)))) for a, b in self.edges}  # type: ignore[misc]
        self._edges |= {(0, int(i)) for i in self.pinned}
        self.frame: wire.MocapFrame | None = None
        self.frame_recv = math.nan
        self.leader: _Stamped | None = None
        self.estimates: dict[int, _Stamped] = {}
        self.telemetry: dict[int, _Stamped] = {}
        self.commands: dict[int, _Stamped] = {}
        self.alive: set[str] = set()
        # Whether liveliness is known at all (a live fleet, a recording with tokens): then only a
        # robot whose token is up speaks for itself (see _speaks).
        self.presence_known = False
        # The router is lost: the tokens' absence says nothing (every robot read "offline" while
        # they all ran); the last known set stays, marked unknown (set by the live dashboard).
        self.presence_lost = False
        self._poses: dict[int, tuple[int, float, float, float]] = {}  # id -> (kind, x, y, theta), last valid
        self._valid: dict[int, bool] = {}
        self._trails: dict[int, _Trail] = {}
        # every per-id table holds only admitted ids: at most wire.MAX_BODIES, the first seen
        self._ids: set[int] = set(list(self.body_ids)[:wire.MAX_BODIES])
        self.ignored = 0  # messages about ids (or edges) beyond those bounds, left out
        self._hist_t: deque = deque(maxlen=self.history_points)
        self._hist_E: deque = deque(maxlen=self.history_points)
        self._hist_d: deque = deque(maxlen=self.history_points)
        self._rate_window: deque = deque()  # (seq, recv_wall)
        self._frame_gaps: deque = deque(maxlen=5)  # wall s between the last frames received
        self._frames_seen = 0
        self._last_stamp = -math.inf
        self.E = math.nan
        self.min_distance = math.nan
        # the launcher's fault events (faults/events): the last few, and the faults going on
        self.fault_log: deque = deque(maxlen=FAULT_LOG)  # (stamp, text), oldest first
        self.faults_on: dict[int, tuple[float, str]] = {}  # fault index -> (start stamp, what)
        self.faults_unreadable = 0
        self._paths: dict[int, bool | None] = {}  # leader_paths of the last scene with details

    @classmethod
    def from_scenario(cls, scenario, **kw) -> "SceneModel":
        """A model that knows the scenario's fleet size, offsets, graph and radii."""
        return cls(
            n_followers=scenario.n_followers,
            xi={f.id: (float(f.xi[0]), float(f.xi[1])) for f in scenario.followers},
            edges=scenario.graph.edges(),
            pinned=[i for i in range(1, scenario.n_followers + 1) if scenario.graph.is_pinned(i)],
            r=scenario.spec.apf.r, R=scenario.spec.apf.R, body_ids=scenario.body_ids, **kw,
        )

    # -- inputs -----------------------------------------------------------------------------
    def feed(self, msg: object, recv_wall: float) -> None:
        """Take any decoded wire message (others, e.g. control messages, are ignored)."""
        match msg:
            case wire.MocapFrame():
                self.on_frame(msg, recv_wall)
            case wire.Telemetry():
                self.on_telemetry(msg, recv_wall)
            case wire.Estimate():
                self.on_estimate(msg, recv_wall)
            case wire.LeaderState():
                self.on_leader(msg, recv_wall)
            case wire.Command():
                self.on_command(msg, recv_wall)
            case wire.FaultEvent():
                self.on_fault(msg)

    def on_fault(self, msg: wire.FaultEvent) -> None:
        """One of the launcher's fault events: into the log, and into or out of the faults going
        on (at most FAULTS_ON of them: a publisher of made-up starts cannot grow it); one whose
        detail cannot be put in words is counted (``faults_unreadable``), logged once and left out."""
        try:
            what, text = fault_event_text(msg)
        except (ValueError, TypeError, OverflowError) as exc:  # (a detail's values are any JSON)
            self.faults_unreadable += 1
            if self.faults_unreadable == 1:
                log.warning("a fault event that cannot be put in words, left out (and any later ones): %s", exc)
            return
        if msg.phase == "start":
            self.faults_on[msg.fault] = (msg.stamp, what)
            while len(self.faults_on) > FAULTS_ON:
                del self.faults_on[next(iter(self.faults_on))]
        elif msg.phase == "end":
            self.faults_on.pop(msg.fault, None)
        self.fault_log.append((msg.stamp, text))

    def _fault_log_reset(self, was: float, now: float) -> None:
        """The world's time went back from ``was`` to ``now`` (a reset): the fault log says so where
        it happened, so that the earlier run's events are not read as this one's, and a fault still
        going on (a link stays dropped, a killed robot down, across a reset) is said to be from
        before the reset (its start time is of the earlier run); the launcher's own timed faults
        keep counting simulated time, so one started before may end later than planned."""
        if not self.fault_log and not self.faults_on:
            return
        self.fault_log.append((was, f"world reset: time went back to {now:.2f} s"))
        for k, (_t, what) in self.faults_on.items():
            self.faults_on[k] = (math.nan, what)

    def on_frame(self, frame: wire.MocapFrame, recv_wall: float) -> None:
        if frame.stamp < self._last_stamp - 1e-9:  # the world was reset (or restarted)
            self.clear_series()
            self._fault_log_reset(self._last_stamp, frame.stamp)
        self._last_stamp = frame.stamp
        self.frame = frame
        self.frame_recv = recv_wall
        self._frames_seen += 1
        for b in frame.bodies:
            if not self._admit(b.id):
                continue
            self._valid[b.id] = b.valid
            if b.valid:
                self._poses[b.id] = (b.kind, b.x, b.y, b.theta)
        for b in frame.bodies:
            if b.kind == wire.ROBOT and b.id in self._poses:
                self._trail_add(b.id)
        if self._rate_window:
            self._frame_gaps.append(recv_wall - self._rate_window[-1][1])
        self._rate_window.append((frame.seq, recv_wall))
        while len(self._rate_window) > 2 and recv_wall - self._rate_window[0][1] > 2.0:
            self._rate_window.popleft()
        self.E = self._formation_error()
        self.min_distance = self._min_distance()
        if not frame.paused and (not self._hist_t or frame.stamp > self._hist_t[-1]):
            self._hist_t.append(frame.stamp)
            self._hist_E.append(self.E)
            self._hist_d.append(self.min_distance)

    def _speaks(self, robot: int) -> bool:
        """Whether a message of ``robot``'s process counts: yes while its token is up (or while no
        liveliness is known). The last words of a process that is gone (a sample still on its way,
        a payload held for the next table update, a replay seek's latest sample) are not its
        state: they showed a killed robot's watchdog "ok", gain and latency for as long as it was
        down."""
        return not self.presence_known or str(robot) in self.alive

    def on_telemetry(self, msg: wire.Telemetry, recv_wall: float) -> None:
        if not self._speaks(msg.sender) or not self._admit(msg.sender):
            return
        self.telemetry[msg.sender] = _Stamped(msg, recv_wall)
        self.xi[msg.sender] = (msg.xi_x, msg.xi_y)
        for link in msg.links:
            if link.peer != msg.sender:
                edge = tuple(sorted((link.peer, msg.sender)))
                if edge in self._edges:
                    continue
                if len(self._edges) >= MAX_EDGES or not self._admit(link.peer):
                    self._ignore(f"link {edge[0]}-{edge[1]}")
                    continue
                self._edges.add(edge)  # type: ignore[arg-type]

    def on_estimate(self, msg: wire.Estimate, recv_wall: float) -> None:
        if self._speaks(msg.sender) and self._admit(msg.sender):
            self.estimates[msg.sender] = _Stamped(msg, recv_wall)

    def on_leader(self, msg: wire.LeaderState, recv_wall: float) -> None:
        if self._speaks(wire.LEADER_ID):
            self.leader = _Stamped(msg, recv_wall)

    def on_command(self, msg: wire.Command, recv_wall: float) -> None:
        if self._speaks(msg.sender) and self._admit(msg.sender):
            self.commands[msg.sender] = _Stamped(msg, recv_wall)

    def _admit(self, bid: int) -> bool:
        """Whether the model keeps state for id ``bid``: any id already known, and new ones while
        fewer than wire.MAX_BODIES are (garbage inventing ids cannot grow the tables)."""
        if bid in self._ids:
            return True
        if len(self._ids) >= wire.MAX_BODIES:
            self._ignore(f"id {bid}")
            return False
        self._ids.add(bid)
        return True

    def _ignore(self, what: str) -> None:
        self.ignored += 1
        if self.ignored == 1:
            log.warning("the scene holds %d ids and %d links at most: %s and any further new ones are left out",
                        wire.MAX_BODIES, MAX_EDGES, what)

    def on_alive(self, name: str, up: bool) -> None:
        """A liveliness token appeared (up) or went away."""
        self.presence_known = True
        if up:
            self.alive.add(name)
        else:
            self.alive.discard(name)
            self._forget_process(name)

    def set_alive(self, names: Iterable[str]) -> None:
        """Replace the set of live tokens (a snapshot of :class:`agents.transport.Presence`)."""
        self.presence_known = True
        gone = self.alive - set(names)
        self.alive = set(names)
        for name in gone:
            self._forget_process(name)

    def _forget_process(self, name: str) -> None:
        """A robot's token went: what its process said (telemetry, estimate, command) is not its
        state any more. It showed as the dead process's last words: watchdog "ok", a latency, an
        estimate chevron standing where it was. Its body stays (the mocap still sees it)."""
        robot = wire.robot_of_alive(name)
        if robot is not None:
            for table in (self.telemetry, self.estimates, self.commands):
                table.pop(robot, None)
            if robot == wire.LEADER_ID:
                self.leader = None

    def clear_series(self) -> None:
        """Forget what belongs to the run before (on a world reset, or a replay seek): trails, plot
        history, and the robots' last telemetry, estimates and commands (after a reset while
        paused the table showed the old run's observer errors, and its chevrons stood at the
        leader, until the robots answered again)."""
        self._trails.clear()
        self._hist_t.clear()
        self._hist_E.clear()
        self._hist_d.clear()
        self.telemetry.clear()
        self.estimates.clear()
        self.commands.clear()
        self.leader = None

    # -- derived ----------------------------------------------------------------------------
    @property
    def robot_ids(self) -> list[int]:
        """Robots known from frames, the scenario, telemetry or estimates: leader first."""
        ids = {i for i, (kind, *_rest) in self._poses.items() if kind == wire.ROBOT}
        if self.n_followers is not None:
            ids |= set(range(self.n_followers + 1))
        ids |= set(self.telemetry) | set(self.estimates)
        return sorted(ids)

    @property
    def follower_ids(self) -> list[int]:
        return [i for i in self.robot_ids if i != wire.LEADER_ID]

    @property
    def robots_online(self) -> int:
        return sum(1 for name in self.alive if name.isdigit())

    @property
    def edge_labels(self) -> list[str]:
        return [edge_label(a, b) for a, b in sorted(self._edges)]

    FRAME_GAP_MIN_S = 2.0  # wall s: a shorter gap between frames is no news (a busy machine, a GC pause)

    def frames_missing_for(self, now_wall: float) -> float:
        """Wall seconds since the last frame, if that is longer than the world's usual gap (3 of
        its frame intervals, the median of the last 5, and at least FRAME_GAP_MIN_S), else 0.0:
        frames are coming. A fleet that ended, a world killed or a router down: the panel said
        "running" for ever."""
        if not self._rate_window:
            return 0.0
        age = now_wall - self._rate_window[-1][1]
        interval = float(np.median(self._frame_gaps)) if self._frame_gaps else 0.0
        return age if age > max(self.FRAME_GAP_MIN_S, 3.0 * interval) else 0.0

    def frame_rate(self, now_wall: float) -> float:
        if not self._rate_window or now_wall - self._rate_window[-1][1] > 1.0:
            return 0.0
        (s0, w0), (s1, w1) = self._rate_window[0], self._rate_window[-1]
        if w1 - w0 < 0.2:
            return math.nan
        return (s1 - s0) / (w1 - w0)

    def _trail_add(self, robot: int) -> None:
        _kind, x, y, _th = self._poses[robot]
        trail = self._trails.get(robot)
        if trail is None:
            trail = self._trails[robot] = _Trail(self.trail_points)
        trail.add(x, y, self.frame.stamp if self.frame is not None else 0.0, self.trail_step_m)

    def _robot_xy(self, robot: int) -> tuple[float, float] | None:
        p = self._poses.get(robot)
        if p is None or p[0] != wire.ROBOT:
            return None
        return p[1], p[2]

    def _formation_error(self) -> float:
        leader = self._poses.get(wire.LEADER_ID)
        followers = self.follower_ids
        if leader is None or not followers:
            return math.nan
        total = 0.0
        for i in followers:
            p = self._poses.get(i)
            xi = self.xi.get(i)
            if p is None or xi is None:
                return math.nan
            ex = p[1] - leader[1] - xi[0]
            ey = p[2] - leader[2] - xi[1]
            eth = float(wrap(p[3] - leader[3]))
            total += ex * ex + ey * ey + eth * eth  # section V-A-1
        return total

    def _positions(self) -> tuple[list[int], Array, npt.NDArray[np.bool_]]:
        ids = sorted(self._poses)
        xy = np.array([self._poses[i][1:3] for i in ids], dtype=np.float64).reshape(-1, 2)
        robot = np.array([self._poses[i][0] == wire.ROBOT for i in ids], dtype=bool)
        return ids, xy, robot

    def _pair_matrix(self) -> tuple[list[int], Array, npt.NDArray[np.bool_]]:
        """Centre distances of every body pair that counts (inf elsewhere), (B, B)."""
        ids, xy, robot = self._positions()
        d = np.sqrt(((xy[:, None, :] - xy[None, :, :]) ** 2).sum(axis=-1))
        counts = robot[:, None] | robot[None, :]  # obstacle-obstacle pairs do not count
        np.fill_diagonal(counts, False)
        d[~counts] = np.inf
        return ids, d, robot

    def _min_distance(self) -> float:
        ids, d, _robot = self._pair_matrix()
        if len(ids) < 2 or not np.isfinite(d).any():
            return math.nan
        return float(d.min())

    def _observer_error(self, i: int) -> float:
        est = self.estimates.get(i)
        if est is None:
            return math.nan
        e: wire.Estimate = est.msg  # type: ignore[assignment]
        if self.leader is not None:
            ls: wire.LeaderState = self.leader.msg  # type: ignore[assignment]
            t, truth = ls.stamp, (ls.x, ls.y, ls.theta, ls.v, ls.w)
        else:
            leader = self._poses.get(wire.LEADER_ID)
            if leader is None or self.frame is None:
                return math.nan
            t, truth = self.frame.stamp, (leader[1], leader[2], leader[3], math.nan, math.nan)
        gap = t - e.stamp
        if abs(gap) > 0.5:  # not about the same moment: no honest comparison
            return math.nan
        d = (e.x + gap * e.dx - truth[0], e.y + gap * e.dy - truth[1],
             float(wrap(e.theta + gap * e.dtheta - truth[2])), e.v - truth[3], e.w - truth[4])
        finite = [abs(c) for c in d if math.isfinite(c)]
        return max(finite) if finite else math.nan

    def _link_directions(self, now_wall: float) -> dict[tuple[int, int], tuple[str, float]]:
        """(receiver, sender) -> (state, age) from telemetry that still counts."""
        out: dict[tuple[int, int], tuple[str, float]] = {}
        # robots do not answer a paused world: their last telemetry stands until it resumes (the
        # links read "unknown" a second into every pause, like a network fault)
        paused = self.frame is not None and self.frame.paused
        for i, st in self.telemetry.items():
            if str(i) not in self.alive or (now_wall - st.recv_wall > self.telemetry_timeout_s and not paused):
                continue
            tel: wire.Telemetry = st.msg  # type: ignore[assignment]
            for link in tel.links:
                out[(i, link.peer)] = (link.state, link.age)
        return out

    def edge_states(self, now_wall: float) -> dict[str, str]:
        """Each graph link's state now (label -> state), as the scene's edges give them."""
        return {e.label: e.state for e in self._edge_views(self._link_directions(now_wall))}

    def _edge_views(self, known: dict[tuple[int, int], tuple[str, float]]) -> tuple[EdgeView, ...]:
        """The graph's edges in the states of ``known`` (:meth:`_link_directions`)."""
        views = []
        for a, b in sorted(self._edges):
            dirs = []
            for recv, send in ((a, b), (b, a)):
                if recv == wire.LEADER_ID:
                    continue  # the leader receives nothing
                if (recv, send) in known:
                    state, age = known[(recv, send)]
                    dirs.append((recv, send, state, age))
            states = [d[2] for d in dirs if d[2] in LINK_STATES]
            state = max(states, key=LINK_STATES.index) if states else "unknown"
            views.append(EdgeView(a, b, state, tuple(dirs)))
        return tuple(views)

    def _intruded(self) -> dict[int, bool]:
        ids, d, _robot = self._pair_matrix()
        if not ids:
            return {}
        hit = (d < self.R).any(axis=1)
        return {bid: bool(h) for bid, h in zip(ids, hit)}

    # -- output -----------------------------------------------------------------------------
    def scene(self, now_wall: float, *, details: bool = True, trails: bool = True) -> Scene:
        """The scene to draw now (``now_wall``: the dashboard's clock, for rates and timeouts).

        ``details=False`` leaves out the follower rows and the link states (``rows`` and
        ``edges`` are None), ``trails=False`` the trails (None): a renderer that refreshes those
        less often than the bodies skips their cost.
        """
        intruded = self._intruded()
        if details:  # (the link states and leader paths: at the details' rate, the last ones between)
            directions = self._link_directions(now_wall)
            self._paths = leader_paths(directions, self.follower_ids)
        paths = self._paths
        cut_off = tuple(i for i, reached in paths.items() if reached is False)
        bodies = []
        for bid in sorted(self._poses):
            kind, x, y, th = self._poses[bid]
            if kind == wire.ROBOT:
                colour = robot_colour(bid)
                label = "L" if bid == wire.LEADER_ID else str(bid)
                online = str(bid) in self.alive
            else:
                colour, label, online = OBSTACLE_COLOUR, f"o{bid}", True
            bodies.append(BodyView(bid, kind, x, y, th, self._valid.get(bid, False), colour, label, online,
                                   intruded.get(bid, False), cut_off=kind == wire.ROBOT and bid in cut_off))
        leader = self._robot_xy(wire.LEADER_ID)
        targets = {}
        if leader is not None:
            for i in self.follower_ids:
                if i in self.xi:
                    targets[i] = (leader[0] + self.xi[i][0], leader[1] + self.xi[i][1])
        ghosts = {}
        for i, st in self.estimates.items():
            e: wire.Estimate = st.msg  # type: ignore[assignment]
            ghosts[i] = (e.x, e.y, e.theta)
        rows: list[FollowerRow] | None = [] if details else None
        for i in (self.follower_ids if details else ()):
            tel = self.telemetry.get(i)
            cmd = self.commands.get(i)
            t: wire.Telemetry | None = tel.msg if tel is not None else None  # type: ignore[assignment]
            c: wire.Command | None = cmd.msg if cmd is not None else None  # type: ignore[assignment]
            nan = math.nan
            # a follower without frames sends its watchdog, links and offset; its gain, latency
            # and compute fields are placeholders (0), not values to show
            loop = t if t is not None and t.watchdog != "no-frames" else None
            rows.append(FollowerRow(  # type: ignore[union-attr]
                id=i, online=str(i) in self.alive, observer_error=self._observer_error(i),
                gain_min=loop.gain_min if loop else nan, gain_max=loop.gain_max if loop else nan,
                latency_ms=loop.latency_ms if loop else nan, compute_ms=loop.compute_ms if loop else nan,
                watchdog=t.watchdog if t else "-", xi=self.xi.get(i), v=c.v if c else nan, w=c.w if c else nan,
                rejected=t.rejected if t else 0, leader_path=paths.get(i),
                to_slot=math.dist(xy, targets[i]) if i in targets and (xy := self._robot_xy(i)) is not None else nan,
            ))
        f = self.frame
        expected = None if self.n_followers is None else self.n_followers + 1
        panel = Panel(
            robots_online=self.robots_online, robots_expected=expected,
            sim_time=f.stamp if f is not None else math.nan, frame_rate=self.frame_rate(now_wall),
            E=self.E, min_distance=self.min_distance, r=self.r, R=self.R,
            paused=bool(f.paused) if f is not None else False, frames_seen=self._frames_seen,
            frames_missing_s=self.frames_missing_for(now_wall), presence_lost=self.presence_lost,
            followers=len(paths), leader_reached=sum(1 for reached in paths.values() if reached), cut_off=cut_off,
            path_offline=tuple(i for i, reached in paths.items() if reached is None and str(i) not in self.alive),
            path_unknown=tuple(i for i, reached in paths.items() if reached is None and str(i) in self.alive),
            presence_known=self.presence_known,
        )
        trail_arrays: dict[int, Array] | None = None
        trail_fade: dict[int, Array] | None = None
        if trails:
            trail_arrays, trail_fade = {}, {}
            for i, tr in self._trails.items():
                pts = tr.array()
                w = trail_weights(pts[:, 2], self._last_stamp, self.trail_fade_s, self.trail_points)
                # points that faded out are dropped, but for the last one: the trail fades into it
                keep = max(int(np.argmax(w > 0)) - 1, 0) if (w > 0).any() else max(w.shape[0] - 1, 0)
                trail_arrays[i], trail_fade[i] = pts[keep:, :2].copy(), w[keep:]
        history = (np.array(self._hist_t, dtype=np.float64), np.array(self._hist_E, dtype=np.float64),
                   np.array(self._hist_d, dtype=np.float64))
        return Scene(
            seq=f.seq if f is not None else -1, frame_wall=f.wall if f is not None else math.nan,
            bodies=tuple(bodies), trails=trail_arrays, trail_fade=trail_fade, targets=targets, ghosts=ghosts,
            edges=self._edge_views(directions) if details else None, panel=panel,
            rows=tuple(rows) if rows is not None else None, history=history,
            faults=tuple(reversed(self.fault_log)), faults_on=tuple(self.faults_on.values()),
        )
