"""Scenario files: TOML decoded by msgspec into typed Structs, then checked.

A bad file raises :class:`ScenarioError` whose message is one line naming the file, the field
path (``$.followers[2].xi``) and what was wrong; the CLI prints it and exits with code 2.
"""

from __future__ import annotations

import functools
import math
import re
import tomllib
import types
import typing
from collections.abc import Collection, Iterable, Sequence
from functools import cached_property
from pathlib import Path
from typing import Annotated, Literal

import msgspec
import numpy as np

from agents.core.angles import wrap
from agents.core.apf import ApfParams
from agents.core.controller import V_MAX_QBOT, W_MAX_QBOT, ControllerParams
from agents.core.errors import FormationError, ParameterError
from agents.core.graph import Graph, make_graph, unreachable_followers
from agents.core.law import LawParams, outside_arena
from agents.core.observer import ObserverParams
from agents.core.reference import REFERENCE_LIMIT, compile_reference, first_unfit, probe_grid
from agents.core.unicycle import unicycle_step
from agents.wire import COORD_LIMIT, MAX_BODIES, MAX_ID, RATE_LIMIT

# Every number is bounded: a NaN fails every comparison and inf or 1e308 a bound, so a file
# that would run to NaN is refused at decode time. The bounds are generous physical limits, those
# of the wire (agents.wire) where a value goes on it.
LIMIT = 1e6  # gains, radii, noise, seconds: any larger value is a typo or an overflow
Pos = Annotated[float, msgspec.Meta(gt=0, le=LIMIT)]
PosOrInf = Annotated[float, msgspec.Meta(gt=0)]  # actuator limits: inf means unsaturated (up to the wire's 1e3: Scenario.law_params)
NonNeg = Annotated[float, msgspec.Meta(ge=0, le=LIMIT)]
Prob = Annotated[float, msgspec.Meta(ge=0, le=1)]
Id = Annotated[int, msgspec.Meta(ge=1, le=MAX_ID)]  # the wire carries ids up to MAX_ID
Seed = Annotated[int, msgspec.Meta(ge=0, le=2**63 - 1)]
Frames = Annotated[int, msgspec.Meta(ge=0, le=1000)]
Coord = Annotated[float, msgspec.Meta(ge=-1e4, le=1e4)]  # m (agents.wire.Coord); a heading in rad too
Speed = Annotated[float, msgspec.Meta(ge=-1e3, le=1e3)]  # m/s, rad/s (agents.wire.Rate)
Pose = tuple[Coord, Coord, Coord]
Vec2 = tuple[Coord, Coord]
Range = tuple[Coord, Coord]
MAX_CHECKED_TICKS = 10_000_000  # a run up to this many ticks gets its reference checked at each before it starts
TICKS_PER_CHUNK = 1_000_000  # (checked this many at a time: 8 MB arrays)
NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._\-]{0,63}$"  # a run directory is named after it
HOST_PATTERN = r"^[a-z][a-z0-9]{0,7}$"  # it names a network namespace, a directory and a router
# What a pattern asks for, in words: a decode error says this instead of the regex.
PATTERN_WORDS = {
    NAME_PATTERN: "1 to 64 letters, digits, '.', '-' or '_', starting with a letter or digit",
    HOST_PATTERN: "1 to 8 lowercase letters or digits, starting with a letter",
}


class ScenarioError(FormationError, ValueError):
    """A scenario file that cannot be used; str() is the one-line message for the user."""


class _Spec(msgspec.Struct, forbid_unknown_fields=True, frozen=True, kw_only=True):
    pass


class LeaderSpec(_Spec):
    pose: Pose
    v: str = "0"  # reference v_L(t), m/s
    w: str = "0"  # reference w_L(t), rad/s


class FollowerSpec(_Spec):
    id: Id
    pose: Pose
    xi: Vec2  # desired offset from the leader, world frame (m)
    estimate: tuple[Coord, Coord, Coord, Speed, Speed] = (0.0, 0.0, 0.0, 0.0, 0.0)


class ObstacleSpec(_Spec):
    position: Vec2
    id: Id | None = None  # default 100 + index


class GraphSpec(_Spec):
    edges: list[tuple[int, int]] = []
    pinned: list[int] = []


class ObserverSpec(_Spec):
    # (Gamma_x, Gamma_y, Gamma_theta). A `Pos | tuple[...]` union would be friendlier, but
    # msgspec 0.23 segfaults on a union of constrained floats, so this is always three numbers.
    gamma: tuple[Pos, Pos, Pos] = (4.0, 4.0, 4.0)
    kappa_v: Pos = 1.5
    kappa_w: Pos = 1.5
    sigma_v: Pos = 2.0
    sigma_w: Pos = 2.0
    discretisation: Literal["implicit", "explicit"] = "implicit"
    # omega of the rate step of eq. (4): 0.5 is stable on every graph, 1 the literal (undamped)
    # form, which diverges on large grids and chains (agents/core/observer.py)
    rate_relaxation: Annotated[float, msgspec.Meta(gt=0, le=1)] = 0.5


class ApfSpec(_Spec):
    r: Pos = 0.165
    R: Pos = 0.6
    push_ratio: Annotated[float, msgspec.Meta(ge=1, le=LIMIT)] = 2.0  # see agents.core.apf.repulsion
    grad_margin: Pos = 1.0  # m, see agents.core.apf.repulsion
    gain: Literal["static", "dynamic"] = "dynamic"
    gain_init: Pos = 1.0
    gain_min: Pos = 0.1
    gain_max: Pos = 4.0
    gain_rate: Pos = 1.0
    gain_sign: Literal[-1, 1] = -1


class ControllerSpec(_Spec):
    name: Literal["proposed", "proposed-no-apf", "kanayama", "jiang"] = "proposed"
    alpha: Pos = 1.0
    beta: Pos = 1.0
    kx: Pos = 1.0
    ky: Pos = 4.0
    ktheta: Pos = 2.0
    c1: Pos = 1.0
    c2: Pos = 1.0
    gamma: Pos = 4.0
    v_max: PosOrInf = V_MAX_QBOT
    w_max: PosOrInf = W_MAX_QBOT
    # acceleration limits, m/s^2 and rad/s^2 (agents.core.controller.ControllerParams.ramp): inf,
    # none, as in the paper
    accel_v_max: PosOrInf = math.inf
    accel_w_max: PosOrInf = math.inf
    pose_timeout_frames: Annotated[int, msgspec.Meta(ge=1, le=1000)] = 3


class MocapSpec(_Spec):
    rate_hz: Annotated[float, msgspec.Meta(ge=0.1, le=1e4)] = 100.0  # a frame's dt is at most 10 s on the wire
    noise_xy_m: NonNeg = 0.0
    noise_theta_rad: NonNeg = 0.0
    latency_frames: Frames = 0
    dropout: Prob = 0.0
    seed: Seed = 0


class RandomizeSpec(_Spec):
    """Random follower starts for batches: uniform in a box, headings uniform."""

    x: Range
    y: Range
    theta: Range = (-math.pi, math.pi)
    min_clearance_m: NonNeg = 0.0  # from every other body, beyond r
    seed: Seed = 0


class ArenaSpec(_Spec):
    """The area the robots may drive in (the mocap's volume, the lab's floor): a robot outside it
    stops (its geofence), and a formation offset larger than the arena is refused."""

    x: Range
    y: Range


FaultKindSpec = Literal["drop_link", "drop_leader_link", "kill", "restart", "blind", "partition",
                        "restart_router", "garbage", "lossy_link", "lossy_leader_link"]
LINK_KINDS = ("drop_link", "lossy_link")  # the faults of a graph edge (link = [i, j]), both ways
LEADER_LINK_KINDS = ("drop_leader_link", "lossy_leader_link")  # of leader links (robot, or every pinned one)
LOSSY_KINDS = ("lossy_link", "lossy_leader_link")  # the faults that take a loss


def link_state(faults) -> tuple[bool, float, int]:
    """(up, loss, seed) of a link that the link faults ``faults`` act on, (kind, loss, index in
    the run) in the order they were asked for: a drop takes it down whatever else goes on; of
    lossy ones the largest loss counts (the first on a tie), its index the seed. The launcher's
    injector and the in-process simulator (mocap_sim.simfaults) both fold them so."""
    up, loss, seed = True, 0.0, 0
    for kind, f_loss, index in faults:
        if kind not in LOSSY_KINDS:
            up = False
        elif f_loss > loss:
            loss, seed = f_loss, index
    return up, loss, seed


def instant_phrase(kind: str) -> str:
    """What a fault kind that acts at once does (a restart, or an undo request), for the error that
    refuses it a duration: it used to be ignored without a word."""
    if kind == "restart":
        return "brings its follower back at once (a kill's duration times its restart)"
    return "ends a fault going on at once (the fault's own duration times its end)"


# The target fields a plan's fault kind takes (others are refused: a blind's stray link did nothing).
FAULT_TARGETS = {"drop_link": ("link",), "drop_leader_link": ("robot",), "kill": ("robot",), "restart": ("robot",),
                 "blind": ("robot",), "partition": ("robot", "host"), "restart_router": (), "garbage": (),
                 "lossy_link": ("link",), "lossy_leader_link": ("robot",)}


class FaultSpec(_Spec):
    """One entry of the fault plan: at simulated time ``at``, inject ``kind`` for ``duration`` s
    (0: for good; a killed robot is then not restarted). Targets: ``link = [i, j]`` for
    drop_link and lossy_link, ``robot`` for kill / restart / blind / partition (drop_leader_link,
    lossy_leader_link: every pinned follower unless ``robot`` names one); a partition takes a
    ``host`` of ``[deploy] hosts`` instead (that host's uplink cut). ``loss``: the fraction of
    samples a lossy_link or lossy_leader_link loses, in (0, 1]."""

    at: NonNeg
    kind: FaultKindSpec
    duration: NonNeg = 0.0
    link: tuple[int, int] | None = None
    robot: int | None = None
    host: str | None = None
    loss: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] | None = None


class DeploySpec(_Spec):
    """Where processes run when the fleet spans several hosts (``formation run``; with ``--netns``
    each host is a network namespace). One zenoh router per host, linked to each other; every
    process is a client of its host's router. ``placement`` maps a process ("mocap", "leader",
    "follower-<i>") to a host; unplaced robots go round-robin over the hosts, the mocap to the
    first."""

    hosts: list[Annotated[str, msgspec.Meta(pattern=HOST_PATTERN)]] = msgspec.field(
        default_factory=lambda: ["h0"])
    placement: dict[str, str] = {}


class ScenarioSpec(_Spec):
    name: Annotated[str, msgspec.Meta(pattern=NAME_PATTERN)]
    leader: LeaderSpec
    followers: list[FollowerSpec]
    description: str = ""
    duration_s: Pos = 60.0
    obstacles: list[ObstacleSpec] = []
    graph: GraphSpec = GraphSpec()
    observer: ObserverSpec = ObserverSpec()
    apf: ApfSpec = ApfSpec()
    controller: ControllerSpec = ControllerSpec()
    mocap: MocapSpec = MocapSpec()
    randomize: RandomizeSpec | None = None
    arena: ArenaSpec | None = None
    fleet: Annotated[str, msgspec.Meta(max_length=64)] = "default"
    faults: list[FaultSpec] = []
    deploy: DeploySpec = DeploySpec()


def process_of(robot: int) -> str:
    """The process of robot ``robot`` in a run (its namespace under --netns): "leader" for 0, else
    "follower-<robot>"."""
    return "leader" if robot == 0 else f"follower-{robot}"


def fleet_processes(n_followers: int) -> list[str]:
    """Every process of a run's fleet, in the order it starts: the mocap, then each robot's."""
    return ["mocap", *(process_of(r) for r in range(n_followers + 1))]


def cutting_kind(kind: str, loss: float | None) -> str:
    """The kind a fault counts as when the links it takes away are weighed (Scenario.cut_off_by):
    a lossy link that loses every sample as the drop it is (a drop was said to cut followers off,
    a link lossy at 1 not)."""
    if kind in LOSSY_KINDS and loss is not None and loss >= 1.0:
        return "drop_link" if kind == "lossy_link" else "drop_leader_link"
    return kind


def _ids(ids: list[int], most: int = 8) -> str:
    """``id 3`` or ``ids 3, 5`` (the first ``most``, then how many more)."""
    shown = ", ".join(map(str, ids[:most])) + (f" and {len(ids) - most} more" if len(ids) > most else "")
    return f"id{'s' if len(ids) > 1 else ''} {shown}"


class Scenario:
    """A checked scenario: the spec plus everything derived from it, ready to run.

    Bodies are ordered leader (id 0), followers 1..N, then obstacles; ``body_ids`` gives the id of
    each row of a (B, ...) array.
    """

    def __init__(self, spec: ScenarioSpec, source: str = "<scenario>", text: str | None = None) -> None:
        self.spec = spec
        self.source = source
        self.text = text  # the TOML it was parsed from (to store or copy as it is), if any
        self._reference: tuple | None = None  # (v_L, w_L) compiled once (see reference)
        self._check()

    # -- checks -----------------------------------------------------------------------------
    def _fail(self, path: str, message: str) -> ScenarioError:
        return ScenarioError(f"{self.source}: {with_follower_id(path, [f.id for f in self.spec.followers])}: {message}")

    def _check(self) -> None:
        spec = self.spec
        n = len(spec.followers)
        if n == 0:
            raise self._fail("$.followers", "a scenario needs at least one follower")
        bodies = 1 + n + len(spec.obstacles)
        if bodies > MAX_BODIES:
            raise self._fail("$.followers", f"{n} followers and {len(spec.obstacles)} obstacles make {bodies} bodies; "
                             f"a mocap frame carries at most {MAX_BODIES}")
        ids = [f.id for f in spec.followers]
        if sorted(ids) != list(range(1, n + 1)):
            # what is wrong, not the whole list (39 ids for a 40-follower file with one deleted)
            twice = sorted({i for i in ids if ids.count(i) > 1})
            missing = sorted(set(range(1, n + 1)) - set(ids))
            beyond = sorted({i for i in ids if not 1 <= i <= n})
            parts = [f"{_ids(twice)} more than once" if twice else "", f"no {_ids(missing)}" if missing else "",
                     f"{_ids(beyond)} beyond {n}" if beyond else ""]
            raise self._fail("$.followers", f"follower ids must be 1..{n} once each ({n} followers): "
                             + ", ".join(p for p in parts if p))
        if not spec.apf.r < spec.apf.R:
            # (named neither r nor R: either may be the one set wrong; it blamed r of an R set too small)
            raise self._fail("$.apf", f"r must be smaller than R, got r = {spec.apf.r:g}, R = {spec.apf.R:g}")
        a = spec.apf
        if not a.gain_min <= a.gain_max:
            raise self._fail("$.apf.gain_max", f"must be at least gain_min = {a.gain_min:g}, got {a.gain_max:g}")
        if not a.gain_min <= a.gain_init <= a.gain_max:
            raise self._fail("$.apf.gain_init", f"must lie in [gain_min, gain_max] = [{a.gain_min:g}, {a.gain_max:g}], "
                             f"got {a.gain_init:g}")
        for k, edge in enumerate(spec.graph.edges):
            for i in edge:
                if not 1 <= i <= n:
                    raise self._fail(f"$.graph.edges[{k}]", f"names follower {i}, ids run 1..{n}" + (
                        " (the leader, 0, is in no edge: $.graph.pinned lists the followers it talks to)" if i == 0
                        else ""))
            if edge[0] == edge[1]:
                raise self._fail(f"$.graph.edges[{k}]", "is a self loop")
        for k, i in enumerate(spec.graph.pinned):
            if not 1 <= i <= n:
                raise self._fail(f"$.graph.pinned[{k}]", f"names follower {i}, ids run 1..{n}" + (
                    " (pinned lists the followers the leader talks to, not the leader)" if i == 0 else ""))
        try:
            self.graph  # noqa: B018 - builds and checks Assumption 1
        except FormationError as exc:
            raise self._fail("$.graph", str(exc)) from None
        if spec.duration_s < self.dt - 1e-9:
            raise self._fail("$.duration_s", f"must be at least one frame period ({self.dt:g} s at "
                             f"{spec.mocap.rate_hz:g} Hz), got {spec.duration_s:g}")
        self.check_duration(spec.duration_s, what="$.duration_s")
        obstacle_ids = self.obstacle_ids
        for k, oid in enumerate(obstacle_ids):  # (it said "must be unique and > N" of either)
            if oid <= n:
                raise self._fail(f"$.obstacles[{k}].id", f"{oid} is a robot's id (0 the leader, 1..{n} the "
                                 f"followers): an obstacle's id must be above {n}")
            if oid in obstacle_ids[:k]:
                j = obstacle_ids.index(oid)
                defaulted = spec.obstacles[j].id is None or spec.obstacles[k].id is None
                raise self._fail(f"$.obstacles[{k}].id", f"{oid} is the id of $.obstacles[{j}] too"
                                 + (f" (an id without one is {default_obstacle_id(0)} + its place)" if defaulted else "")
                                 + ": give each obstacle its own")
        if spec.randomize is not None:
            for axis in ("x", "y", "theta"):
                lo, hi = getattr(spec.randomize, axis)
                if not lo <= hi:
                    raise self._fail(f"$.randomize.{axis}", f"needs min <= max, got [{lo}, {hi}]")
        if spec.arena is not None:
            self._check_arena(spec.arena)
        for k, fault in enumerate(spec.faults):
            takes = FAULT_TARGETS[fault.kind]
            if fault.kind in LINK_KINDS and fault.link is None:
                raise self._fail(f"$.faults[{k}]", f"{fault.kind} needs link = [i, j], a graph edge")
            if (fault.loss is None) == (fault.kind in LOSSY_KINDS):
                raise self._fail(f"$.faults[{k}]" if fault.loss is None else f"$.faults[{k}].loss",
                                 f"{fault.kind} needs loss = p, the fraction of samples lost (0 < p <= 1)"
                                 if fault.loss is None else f"{fault.kind} takes no loss (lossy_link and "
                                 "lossy_leader_link do)")
            for name in ("link", "robot", "host"):
                if getattr(fault, name) is not None and name not in takes:
                    raise self._fail(f"$.faults[{k}].{name}", f"{fault.kind} takes no {name} "
                                     f"({'it takes ' + ' or '.join(takes) if takes else 'it acts on the whole fleet'})")
            if fault.host is not None:
                if fault.robot is not None:
                    raise self._fail(f"$.faults[{k}].host", f"{fault.kind} takes robot or host, not both")
                if (problem := self.host_target_problem(fault.kind, fault.host)) is not None:
                    raise self._fail(f"$.faults[{k}].host", problem)
                continue
            if fault.kind == "restart" and fault.duration > 0:
                raise self._fail(f"$.faults[{k}].duration", f"restart {instant_phrase('restart')} and takes no duration")
            robot, peer = fault.link if fault.link is not None else (-1 if fault.robot is None else fault.robot, -1)
            problem = self.fault_target_problem(fault.kind, robot, peer)
            if problem is not None:
                raise self._fail(f"$.faults[{k}].{'link' if fault.kind in LINK_KINDS else 'robot'}", problem)
        hosts = spec.deploy.hosts
        if not hosts or len(set(hosts)) != len(hosts):
            raise self._fail("$.deploy.hosts", f"needs distinct host names, got {hosts}")
        names = set(fleet_processes(n))
        for proc, host in spec.deploy.placement.items():
            if proc not in names:
                raise self._fail(f"$.deploy.placement.{proc}", "is not a process (mocap, leader, follower-<i>)")
            if host not in hosts:
                raise self._fail(f"$.deploy.placement.{proc}", f"host {host!r} is not in $.deploy.hosts")
        if not re.fullmatch(r"[A-Za-z0-9_\-]+", spec.fleet):
            raise self._fail("$.fleet", f"must be letters, digits, '-' or '_', got {spec.fleet!r}")

    def _check_arena(self, arena: ArenaSpec) -> None:
        """The arena is a box, every start inside it (a robot outside stops at once), and so is a
        batch's box of random starts."""
        for axis in ("x", "y"):
            lo, hi = getattr(arena, axis)
            if not lo < hi:
                raise self._fail(f"$.arena.{axis}", f"needs min < max, got [{lo:g}, {hi:g}]")
        box = self.arena
        assert box is not None
        starts = [("$.leader.pose", self.spec.leader.pose)] + [
            (f"$.followers[{k}].pose", f.pose) for k, f in enumerate(self.spec.followers)]
        for path, pose in starts:
            if outside_arena(np.array(pose[:2]), box):
                raise self._fail(path, f"({pose[0]:g}, {pose[1]:g}) is outside the arena x = [{box[0]:g}, {box[1]:g}], "
                                 f"y = [{box[2]:g}, {box[3]:g}]: the robot would stand still all run")
        rnd = self.spec.randomize
        if rnd is not None and (rnd.x[0] < box[0] or rnd.x[1] > box[1] or rnd.y[0] < box[2] or rnd.y[1] > box[3]):
            raise self._fail("$.randomize", f"its box x = [{rnd.x[0]:g}, {rnd.x[1]:g}], y = [{rnd.y[0]:g}, "
                             f"{rnd.y[1]:g}] reaches outside the arena")

    @property
    def arena(self) -> tuple[float, float, float, float] | None:
        """(x_min, x_max, y_min, y_max) of the arena, or None."""
        a = self.spec.arena
        return None if a is None else (float(a.x[0]), float(a.x[1]), float(a.y[0]), float(a.y[1]))

    def check_duration(self, duration: float, *, what: str = "--duration") -> None:
        """The leader's reference must be finite (and fit the wire) over a run of ``duration``
        seconds: checked over the file's duration on load, and again for a longer run asked for
        on the command line (``what`` names where the duration came from)."""
        where = "" if what == "$.duration_s" else f" (over {what} {duration:g} s)"
        for name in ("v", "w"):
            try:
                compile_reference(getattr(self.spec.leader, name), duration=duration)
            except FormationError as exc:
                raise self._fail(f"$.leader.{name}", f"{exc}{where}") from None
        if (problem := self.leader_path_problem(duration)) is not None:
            raise self._fail("$.leader", f"{problem}{where}")

    def leader_path(self, duration: float) -> tuple[np.ndarray, np.ndarray]:
        """The leader's path over a run of ``duration`` s: its start pose driven on its reference,
        the exact arc of eq. (2) over each step of the grid its reference is checked on
        (:func:`probe_grid`); returns the grid's times (T,) and the positions (T, 2)."""
        t = probe_grid(duration)
        v_fun, w_fun = self.reference()
        v, w = v_fun(t[:-1]), w_fun(t[:-1])  # (finite: checked over the same grid)
        h = float(t[1] - t[0]) if len(t) > 1 else 0.0
        x0, y0, theta0 = self.initial_poses[0]
        theta = theta0 + h * np.concatenate(([0.0], np.cumsum(w)))[:-1]  # heading at each step's start
        step = unicycle_step(np.column_stack((np.zeros_like(theta), np.zeros_like(theta), theta)), v, w, h)
        return t, np.array([x0, y0]) + np.concatenate((np.zeros((1, 2)), np.cumsum(step[:, :2], axis=0)))

    def leader_path_problem(self, duration: float) -> str | None:
        """Why the leader's path over a run of ``duration`` s leaves the positions the wire
        carries (+-COORD_LIMIT, less the room its formation takes: max |xi| + R), or None. The
        path: its start pose driven on its reference, the exact arc of eq. (2) over each step of
        the grid its reference is checked on (where every frame would be dropped by every receiver,
        and the run stall)."""
        t, xy = self.leader_path(duration)
        room = float(np.hypot(*self.xi.T).max()) + self.spec.apf.R
        limit = COORD_LIMIT - room
        out = np.abs(xy).max(axis=1) > limit
        if not out.any():
            return None
        k = int(np.argmax(out))
        x, y = xy[k]
        return (f"the leader's path {'starts' if k == 0 else 'goes'} beyond |x|, |y| <= {limit:g} m at t = {t[k]:.3f} s "
                f"(at ({x:.6g}, {y:.6g})): the wire carries positions within +-{COORD_LIMIT:g} m, less the room of its "
                f"formation (max |xi| + R = {room:g} m)")

    def check_run(self, duration: float, dt: float, *, ticks: bool = True, step_from: str | None = None) -> None:
        """A run of ``duration`` s at step ``dt`` (the command line's, or the file's): at least one
        step long, and the leader's reference fine over all of it, at its own ticks too
        (:meth:`check_ticks`, unless ``ticks`` is False: the simulator evaluates them itself;
        FormationError otherwise). ``step_from``: the option that gave ``dt`` (``--dt``,
        ``--rate``), None for the file's rate."""
        if duration < dt - 1e-9:
            source = (f"the command line's {step_from}" if step_from is not None
                      else f"{self.source}'s $.mocap.rate_hz = {self.spec.mocap.rate_hz:g}" if dt == self.dt
                      else "the command line's --dt or --rate")
            raise ParameterError(f"a run of {duration:g} s is shorter than its step dt = {dt:g} s (from {source})")
        if duration > self.spec.duration_s:
            self.check_duration(duration)
        if ticks:
            self.check_ticks(duration, dt)

    def check_ticks(self, duration: float, dt: float) -> None:
        """The leader's reference at every tick t_k = k dt of a run (and the one after its last,
        which the leader's last state is predicted for), if it has at most MAX_CHECKED_TICKS: the
        grid that :meth:`check_duration` probes is not the run's, and 1e-6/(t - 0.3705) is inf at
        tick 741 of a run at dt = 0.5 ms only (ScenarioError)."""
        from mocap_sim.sim import tick_count  # (mocap_sim.sim imports this module)

        n = tick_count(duration, dt) + 1
        if n > MAX_CHECKED_TICKS:
            return
        for start in range(0, n, TICKS_PER_CHUNK):
            self.reference_at(np.arange(start, min(n, start + TICKS_PER_CHUNK)) * dt, dt)

    def reference_at(self, t: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """(v_L(t), w_L(t)) at ticks ``t`` of a run at step ``dt``, each finite and within the
        wire's +-REFERENCE_LIMIT, else ScenarioError naming the field and the tick."""
        out = []
        for name, fun in zip(("v", "w"), self.reference(), strict=True):
            with np.errstate(all="ignore"):  # (the check below says it, in one line)
                values = fun(t)
            if (k := first_unfit(values)) is not None:
                raise self._fail(f"$.leader.{name}", f"reference {getattr(self.spec.leader, name)!r} is {values[k]:.6g} "
                                 f"at t = {t[k]:.9g} s, a tick of the run at dt = {dt:g} s (it must stay finite and "
                                 f"within +-{REFERENCE_LIMIT:g})")
            out.append(values)
        return out[0], out[1]

    START_CLEARANCE_NOTE = "starts inside"
    START_RAMP_WARN_S = 1.0  # s: a ramp from rest to the leader's start speed longer than this is warned
    WARNED_PAIRS = 3  # pairs named one a line, the rest counted in one more (a big fleet: not a line a pair)

    def unsaturated_warning(self) -> str | None:
        """A line for real robots (``--no-mocap``, a driver) when the file sets no actuator limit:
        the paper's simulations are unsaturated, a real base is not; or None."""
        c = self.spec.controller
        unlimited = [name for name, value in (("v_max", c.v_max), ("w_max", c.w_max)) if math.isinf(value)]
        if not unlimited:
            return None
        return (f"{self.source}: [controller] {', '.join(f'{n} = inf' for n in unlimited)}: real bases get the law's "
                "commands unsaturated (up to the wire's 1e3); set them to your bases' limits (as "
                "paper-experiment.toml does: v_max = 0.7, w_max = 3.141592653589793)")

    def start_warnings(self, dt: float | None = None, duration: float | None = None) -> list[str]:
        """One line per start that is already a collision (two bodies closer than r) and per two
        followers given the same formation slot (the first WARNED_PAIRS of each, then a count), one
        for slots closer than R, one for observer gains too high for the run's step ``dt``
        (default the file's frame period), and, over a run of ``duration`` s (default the file's),
        one per reference input beyond the actuator limits, per obstacle on the leader's path and
        per slot ending within R of an obstacle: legal, since a test may want them, but rarely
        meant."""
        poses, r = self.initial_poses, self.spec.apf.r
        names = ["the leader", *(f"follower {i}" for i in range(1, self.n_followers + 1))]
        others = names + [self._obstacle_name(o) for o in range(len(self.obstacle_ids))]
        points = np.vstack([poses[:, :2], self.obstacle_positions.reshape(-1, 2)])
        a, b = np.triu_indices(len(points), k=1)
        robot = a < len(names)  # (two obstacles may overlap: no robot's start)
        a, b = a[robot], b[robot]
        d = np.hypot(*(points[a] - points[b]).T)
        close = np.flatnonzero(d < r)
        out = [f"{self.source}: {names[a[k]]} {self.START_CLEARANCE_NOTE} r = {r:g} m of {others[b[k]]} "
               f"({d[k]:.3g} m apart): the run counts a collision from t = 0" for k in close[:self.WARNED_PAIRS]]
        if close.size > self.WARNED_PAIRS:
            out.append(f"{self.source}: and {close.size - self.WARNED_PAIRS} more pairs of starts closer than r")
        xi = self.xi
        i, j = np.triu_indices(self.n_followers, k=1)
        same = np.flatnonzero((xi[i] == xi[j]).all(axis=1))
        out += [f"{self.source}: followers {i[k] + 1} and {j[k] + 1} have the same xi {tuple(xi[i[k]].tolist())}: "
                "one slot for two robots, the formation cannot settle" for k in same[:self.WARNED_PAIRS]]
        if same.size > self.WARNED_PAIRS:
            out.append(f"{self.source}: and {same.size - self.WARNED_PAIRS} more pairs of followers with the same xi")
        out += self._heading_warnings()
        out += self._graph_duplicate_warnings()
        if self.spec.mocap.dropout >= 1.0:
            out.append(f"{self.source}: $.mocap.dropout = 1: every body is dropped from every frame, so no robot "
                       "ever sees its pose and none moves (their pose watchdogs)")
        out += self._slot_warnings()
        out += self._observer_step_warnings(self.dt if dt is None else dt)
        out += self._reference_limit_warnings(self.spec.duration_s if duration is None else duration)
        out += self._braking_warnings()
        if self.spec.obstacles:
            path = self.leader_path(self.spec.duration_s if duration is None else duration)
            out += self._leader_obstacle_warnings(*path)
            out += self._end_slot_warnings(*path)
        if self.arena is not None:
            out += self._arena_warnings(*self.leader_path(self.spec.duration_s if duration is None else duration))
        return out

    def _braking_warnings(self) -> list[str]:
        """A line when an acceleration limit lets two robots driving at each other at full speed
        close more than R - r while they brake (v_max^2 / accel_v_max): the APF pushes a robot off
        a body only within R of it, and a ramped one drives on while it brakes. Measured
        (`formation sim deploy/scenarios/paper-avoidance.toml --batch 200 --seed 0`, README): with
        accel 1 m/s^2, 2 rad/s^2, 35 of the 200 random starts collided at v_max = inf and 1 (two
        followers, 0.327 m apart, r = 0.33) at v_max = 0.7 m/s (0.49 m closed, R - r = 0.37 m);
        none without the ramp."""
        c, a = self.spec.controller, self.spec.apf
        if c.accel_v_max == math.inf:
            return []
        v = min(c.v_max, RATE_LIMIT)
        closing = v * v / c.accel_v_max  # (each of two robots drives v^2 / 2a while it brakes)
        if closing <= a.R - a.r:
            return []
        band = (f"R - r = {a.R - a.r:.3g} m, the band where the APF pushes a robot off a body: the field may not keep the "
                "robots apart")
        if math.isinf(c.v_max):
            return [f"{self.source}: $.controller.accel_v_max: a ramp of {c.accel_v_max:g} m/s^2 with v_max = inf (no "
                    f"speed limit below the wire's {RATE_LIMIT:g} m/s): a fast robot may need more to stop than {band} "
                    "(set v_max to your bases' speed)"]
        return [f"{self.source}: $.controller.accel_v_max: two robots driving at each other at v_max = {c.v_max:g} m/s "
                f"close {closing:.3g} m while they brake at {c.accel_v_max:g} m/s^2, more than {band} (a lower v_max, a "
                "higher accel_v_max or a larger R)"]

    def _graph_duplicate_warnings(self) -> list[str]:
        """A line for a graph edge or a pinned follower given twice (an edge either way round):
        harmless, the graph is the same, but often a copy-paste slip for another edge."""
        edges = [tuple(sorted(e)) for e in self.spec.graph.edges]
        twice = sorted({e for e in edges if edges.count(e) > 1})
        pinned = self.spec.graph.pinned
        pinned_twice = sorted({i for i in pinned if pinned.count(i) > 1})
        out = []
        if twice:
            out.append(f"{self.source}: $.graph.edges gives {', '.join(f'{a}-{b}' for a, b in twice)} more than once "
                       "(either way round: the graph is undirected): another edge meant?")
        if pinned_twice:
            out.append(f"{self.source}: $.graph.pinned gives {', '.join(map(str, pinned_twice))} "
                       "more than once: another follower meant?")
        return out

    def _heading_warnings(self) -> list[str]:
        """One line for the headings given beyond a turn (|theta| > 2 pi): they are radians and
        are wrapped, so 90 meant as degrees starts the robot at 90 rad = 2.035 rad (-> 116.6
        degrees), without a word (found by a review writing its own files)."""
        spec = self.spec
        given = [("$.leader.pose[2]", spec.leader.pose[2])]
        ids = [f.id for f in spec.followers]
        for k, f in enumerate(spec.followers):
            given += [(with_follower_id(f"$.followers[{k}].pose[2]", ids), f.pose[2]),
                      (with_follower_id(f"$.followers[{k}].estimate[2]", ids), f.estimate[2])]
        beyond = [(where, th) for where, th in given if abs(th) > 2.0 * math.pi]
        if not beyond:
            return []
        named = ", ".join(f"{where} = {th:g}" for where, th in beyond[:self.WARNED_PAIRS])
        more = f" and {len(beyond) - self.WARNED_PAIRS} more" if len(beyond) > self.WARNED_PAIRS else ""
        return [f"{self.source}: {named}{more}: beyond a whole turn (headings are radians, wrapped to (-pi, pi]): "
                "degrees?"]

    def _arena_warnings(self, t: np.ndarray, xy: np.ndarray) -> list[str]:
        """A line if the leader's path leaves the arena (it stops at the fence, and its followers
        at or inside theirs), and one if a formation slot where the path ends lies outside it (its
        follower stops at the fence). ``t``, ``xy``: the leader's path (:meth:`leader_path`)."""
        box = self.arena
        out = []
        outside = outside_arena(xy, box)
        if outside.any():
            k = int(np.argmax(outside))
            out.append(f"{self.source}: the leader's path leaves the arena at t = {t[k]:.2f} s (at ({xy[k, 0]:.3g}, "
                       f"{xy[k, 1]:.3g})): it stops there, and so does every follower that reaches the fence")
            return out
        slots = outside_arena(xy[-1] + self.xi, box)
        if slots.any():
            ids = ", ".join(str(i + 1) for i in np.flatnonzero(slots)[:self.WARNED_PAIRS])
            out.append(f"{self.source}: the slots of followers {ids}{' and more' if slots.sum() > self.WARNED_PAIRS else ''} "
                       f"where the run ends (t = {t[-1]:g} s) lie outside the arena: those followers stop at the fence")
        return out

    def _reference_limit_warnings(self, duration: float) -> list[str]:
        """One line per reference input (v, w) that goes beyond the followers' actuator limit over
        a run of ``duration`` s: the leader drives its reference unsaturated, and a follower keeps a
        world-frame offset only at the leader's own speeds, so the saturated followers fall behind
        (their slots run away from them). With acceleration limits, also one per input that
        changes faster than its limit, or starts at a speed the followers, ramping from rest,
        need more than START_RAMP_WARN_S to reach."""
        t = probe_grid(duration)
        c = self.spec.controller
        out = []
        refs = [np.broadcast_to(fun(t), t.shape) for fun in self.reference()]  # (finite: checked over the same grid)
        for name, ref, limit, unit in zip(("v", "w"), refs, (c.v_max, c.w_max), ("m/s", "rad/s"), strict=True):
            values = np.abs(ref)
            over = values > limit
            if over.any():
                out.append(f"{self.source}: $.leader.{name}: the leader's reference goes above [controller] {name}_max = "
                           f"{limit:g} {unit} from t = {t[int(np.argmax(over))]:.2f} s (up to |{name}| = "
                           f"{values.max():.3g}): the leader is not saturated, its followers are, so they cannot keep "
                           "their slots")
        for name, values, limit, unit in zip(("v", "w"), refs, (c.accel_v_max, c.accel_w_max), ("m/s", "rad/s"),
                                             strict=True):
            per_s = f"{unit}^2"  # (m/s^2, rad/s^2)
            if limit == math.inf:
                continue
            # the start: the leader drives v(0) at once, its followers ramp from rest (a start
            # they reach within START_RAMP_WARN_S is not worth a line: paper-avoidance's 0.1 m/s
            # at 1 m/s^2 takes them 0.1 s)
            if (ramp := abs(float(values[0])) / limit) > self.START_RAMP_WARN_S:
                out.append(f"{self.source}: $.leader.{name}: the leader starts at {name} = {float(values[0]):g} {unit} at "
                           f"once, its followers ramp from rest at [controller] accel_{name}_max = {limit:g} {per_s} "
                           f"and need {ramp:.3g} s to reach it: they fall behind their slots")
            if len(t) < 2:
                continue
            rates = np.abs(np.diff(values)) / np.diff(t)  # (a step of the reference shows as a rate of 1/grid step)
            over = rates > limit * (1 + 1e-9)
            if over.any():
                out.append(f"{self.source}: $.leader.{name}: the leader's reference changes faster than [controller] "
                           f"accel_{name}_max = {limit:g} {per_s} from t = {t[int(np.argmax(over))]:.2f} s (up to "
                           f"{rates.max():.3g} {per_s}): the leader follows it at once, its followers ramp, so they "
                           "fall behind their slots")
        return out

    def _end_slot_warnings(self, t: np.ndarray, xy: np.ndarray) -> list[str]:
        """One line per formation slot (p_L + Xi_i where the leader's path ends) within R of an
        obstacle (the first WARNED_PAIRS, then a count): the APF keeps its
        follower off it, so E(t) may not settle (a slot passing an obstacle on the way is the
        scenario's business; the one the run ends on decides its final E and settle time).
        ``t``, ``xy``: the leader's path over the run (:meth:`leader_path`)."""
        R = self.spec.apf.R
        slots = xy[-1] + self.xi  # (N, 2)
        d = np.linalg.norm(slots[:, None, :] - self.obstacle_positions.reshape(-1, 2)[None], axis=-1)  # (N, O)
        i, o = np.nonzero(d < R)
        out = [f"{self.source}: the slot of follower {i[k] + 1} where the run ends (t = {t[-1]:g} s) is {d[i[k], o[k]]:.3g} "
               f"m from {self._obstacle_name(o[k])}, inside R = {R:g} m: the APF keeps follower {i[k] + 1} off "
               f"it, so E(t) may not settle (move the obstacle, {self._xi_path(i[k] + 1)} or $.leader)"
               for k in range(min(len(i), self.WARNED_PAIRS))]
        if len(i) > self.WARNED_PAIRS:
            out.append(f"{self.source}: and {len(i) - self.WARNED_PAIRS} more slots inside R of an obstacle at the end")
        return out

    def _leader_obstacle_warnings(self, t: np.ndarray, xy: np.ndarray) -> list[str]:
        """One line per obstacle (the first WARNED_PAIRS, then a count) that the leader's path
        over the run passes within r of: the leader drives its reference and avoids nothing (only
        the followers have the APF), so the run counts collisions there whatever the law does.
        ``t``, ``xy``: the leader's path over the run (:meth:`leader_path`)."""
        r = self.spec.apf.r
        obstacles = self.obstacle_positions.reshape(-1, 2)
        k = np.empty(len(obstacles), dtype=np.intp)
        closest = np.empty(len(obstacles))
        for o, (ox, oy) in enumerate(obstacles):  # (one at a time: T is up to PROBE_POINTS_MAX)
            d = np.hypot(xy[:, 0] - ox, xy[:, 1] - oy)
            k[o] = int(d.argmin())
            closest[o] = d[k[o]]
        started_inside = np.hypot(*(obstacles - xy[0]).T) < r  # (warned about as a start already)
        hit = np.flatnonzero((closest < r) & ~started_inside)
        out = [f"{self.source}: the leader's path passes within r = {r:g} m of obstacle {self.obstacle_ids[o]} "
               f"({closest[o]:.3g} m at t = {t[k[o]]:.2f} s; the file's {self._obstacle_ref(o)}): the leader drives its reference and avoids nothing, so "
               "the run counts collisions there (move the obstacle or change $.leader)" for o in hit[:self.WARNED_PAIRS]]
        if hit.size > self.WARNED_PAIRS:
            out.append(f"{self.source}: and {hit.size - self.WARNED_PAIRS} more obstacles on the leader's path")
        return out

    def _observer_step_warnings(self, dt: float) -> list[str]:
        """The Euler step of the observers' eqs. (3)-(4), with the rates relaxed as shipped, is
        stable on every graph only while dt * Gamma < 2 (agents/core/observer.py; whatever
        `discretisation`, which is eqs. (5)-(6)'s): beyond, the estimates may run to NaN."""
        gamma = max(self.spec.observer.gamma)
        if dt * gamma < 2.0:
            return []
        return [f"{self.source}: $.observer.gamma: dt * max(gamma) = {dt * gamma:.3g} (dt = {dt:g} s, gamma = "
                f"{gamma:g}) is not below 2, where the observers' step is stable on every graph: the estimates "
                "may diverge (a smaller gamma or dt)"]

    def _slot_warnings(self) -> list[str]:
        """Formation slots (the followers' xi, and the leader's own place, (0, 0)) closer than R,
        in one line (two followers' same xi has its own): the APF keeps the robots off them, so
        E(t) does not settle (the warning `formation new` gives for a --spacing not above R)."""
        R = self.spec.apf.R
        names = ["the leader", *(f"follower {i + 1}" for i in range(self.n_followers))]
        slots = np.vstack([np.zeros((1, 2)), self.xi])
        a, b = np.triu_indices(len(slots), k=1)
        d = np.hypot(*(slots[a] - slots[b]).T)
        near = (d < R) & ((a == 0) | (d > 0))
        if not near.any():
            return []
        k = int(np.flatnonzero(near)[np.argmin(d[near])])
        pair = f"the slots of {names[a[k]]} and {names[b[k]]} are {d[k]:.3g} m apart"
        count = int(near.sum())
        what = pair if count == 1 else f"{count} pairs of slots are closer than R, the closest: {pair}"
        return [f"{self.source}: {what}, closer than R = {R:g} m: robots in their slots repel each other, so the "
                "formation cannot settle"]

    # -- derived ----------------------------------------------------------------------------
    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def n_followers(self) -> int:
        return len(self.spec.followers)

    @cached_property
    def followers(self) -> list[FollowerSpec]:
        return sorted(self.spec.followers, key=lambda f: f.id)

    @cached_property
    def graph(self) -> Graph:
        return make_graph(self.n_followers, self.spec.graph.edges, self.spec.graph.pinned)

    @cached_property
    def obstacle_ids(self) -> list[int]:
        return [o.id if o.id is not None else default_obstacle_id(k) for k, o in enumerate(self.spec.obstacles)]

    def _obstacle_name(self, o: int) -> str:
        """Obstacle ``o`` (its place in the file, from 0) as a warning names it: its id, which the
        fleet's messages use, and its place (ids default to 100 + place: a user edited the wrong one)."""
        return f"obstacle {self.obstacle_ids[o]} ({self._obstacle_ref(o)})"

    @staticmethod
    def _obstacle_ref(o: int) -> str:
        return f"$.obstacles[{o}]"

    def _xi_path(self, fid: int) -> str:
        """The path of follower ``fid``'s xi in the file (its place there, from 0)."""
        return f"$.followers[{[f.id for f in self.spec.followers].index(fid)}].xi"

    @property
    def body_ids(self) -> list[int]:
        return [0, *range(1, self.n_followers + 1), *self.obstacle_ids]

    @property
    def n_bodies(self) -> int:
        return 1 + self.n_followers + len(self.spec.obstacles)

    @property
    def dt(self) -> float:
        return 1.0 / self.spec.mocap.rate_hz

    @cached_property
    def xi(self) -> np.ndarray:
        """(N, 2) formation offsets."""
        return np.array([f.xi for f in self.followers], dtype=np.float64)

    @cached_property
    def initial_poses(self) -> np.ndarray:
        """(1 + N, 3) leader then followers, headings wrapped to (-pi, pi] (a file may say 4 rad)."""
        poses = np.array([self.spec.leader.pose, *[f.pose for f in self.followers]], dtype=np.float64)
        poses[:, 2] = wrap(poses[:, 2])
        return poses

    @cached_property
    def initial_estimates(self) -> np.ndarray:
        """(N, 5) observer states, heading estimates wrapped to (-pi, pi]."""
        est = np.array([f.estimate for f in self.followers], dtype=np.float64)
        est[:, 2] = wrap(est[:, 2])
        return est

    @cached_property
    def obstacle_positions(self) -> np.ndarray:
        """(n_obstacles, 2)."""
        return np.array([o.position for o in self.spec.obstacles], dtype=np.float64).reshape(-1, 2)

    def host_of(self, process: str) -> str:
        """The host a process runs on (see DeploySpec)."""
        d = self.spec.deploy
        if process in d.placement:
            return d.placement[process]
        if process == "mocap":
            return d.hosts[0]
        k = 0 if process == "leader" else int(process.split("-")[1])
        return d.hosts[k % len(d.hosts)]

    def kill_restart_problem(self) -> str | None:
        """Why the plan's kills and restarts cannot be carried out, or None: in time order each
        must find its follower as it needs it, a kill a running follower, a restart one that a
        kill for good (duration 0) stopped; a timed kill restarts its follower itself at its end.
        At one time starts come before ends, as the launcher's injector takes them (the launcher
        would log that it cannot, and the fault report list a fault that did nothing). Checked by
        :meth:`check_plan` before a run (`formation run`, `sim`, `compare`, `sweep`), not when a
        scenario is loaded: a recording's scenario must load whatever its plan."""
        faults = self.spec.faults
        events: list[tuple[float, int, str]] = []  # (t, fault index, what)
        for k, f in enumerate(faults):
            if f.kind == "kill":
                events.append((f.at, k, "kill"))
                if f.duration > 0:
                    events.append((f.at + f.duration, k, "end"))
            elif f.kind == "restart":
                events.append((f.at, k, "restart"))
        down_by: dict[int, int] = {}  # follower -> the kill that stopped it
        for t, k, what in sorted(events, key=lambda e: (e[0], e[2] == "end", e[1])):
            robot = faults[k].robot
            if what == "end":
                down_by.pop(robot, None)
            elif what == "kill":
                if robot in down_by:
                    return (f"$.faults[{k}]: kill of follower {robot} at {t:g} s: it is not running then "
                            f"($.faults[{down_by[robot]}] stopped it)")
                down_by[robot] = k
            elif robot not in down_by:
                return (f"$.faults[{k}]: restart of follower {robot} at {t:g} s: it is running then (a restart "
                        "needs an earlier kill for good, duration 0)")
            elif faults[down_by[robot]].duration > 0:
                j = down_by[robot]
                return (f"$.faults[{k}]: restart of follower {robot} at {t:g} s: $.faults[{j}]'s kill restarts it "
                        f"itself at {faults[j].at + faults[j].duration:g} s (or give it duration 0)")
            else:
                del down_by[robot]
        return None

    def check_plan(self) -> None:
        """ScenarioError, naming the file and the fault, if the plan's kills and restarts cannot
        be carried out (:meth:`kill_restart_problem`): the fleet refuses such a plan, so the
        in-process simulator, which runs the fleet's run, refuses it too (it ran it, a second
        kill of a stopped follower reported as a fault it recovered from)."""
        if (problem := self.kill_restart_problem()) is not None:
            raise ScenarioError(f"{self.source}: {problem}")

    CUT_OFF_KINDS = ("drop_link", "drop_leader_link", "kill", "partition")  # faults that take links away

    def cut_off_by(self, going_on: Iterable[tuple]) -> list[int]:
        """The running followers with no path to the leader while the faults ``going_on`` act,
        each (kind, robot, peer) as :meth:`link_directions` takes them, or (kind, robot, peer,
        host) for a host's partition: a drop_link or a drop_leader_link takes away the links it
        acts on, and a killed or partitioned robot takes its links with it (and is not counted
        itself; the leader partitioned, every leader link); a host partitioned takes the links
        between its robots and the others (the leader's too, on whichever side it is); other kinds
        take no link away, and nor do ids the graph does not have (a dashboard's link made up by a
        stray message)."""
        a = self.graph.adjacency.copy()
        b = self.graph.pinning.copy()
        gone: set[int] = set()
        ids = range(1, len(b) + 1)
        for kind, robot, peer, *rest in going_on:
            host = rest[0] if rest else None
            if kind == "partition" and host:
                on = self.robots_on(host)
                side = np.array([i in on for i in ids])
                a[side[:, None] != side[None, :]] = 0.0
                b[side != (0 in on)] = 0.0
                continue
            if any(x is not None and x > 0 and x not in ids for x in (robot, peer)):
                continue
            if kind in ("drop_link", "drop_leader_link"):
                for i, j in self.link_directions(kind, robot, peer):
                    if j == 0:
                        b[i - 1] = 0.0
                    else:
                        a[i - 1, j - 1] = 0.0
            elif kind == "partition" and robot == 0:  # the leader cut off: no follower hears it
                b[:] = 0.0
            elif kind in ("kill", "partition") and robot is not None and robot > 0:
                gone.add(robot)
                a[robot - 1, :] = a[:, robot - 1] = 0.0
                b[robot - 1] = 0.0
        return [i for i in unreachable_followers(a, b) if i not in gone]

    def plan_cut_off_warnings(self, not_run: Collection[int] = ()) -> list[str]:
        """One line per fault of the plan that, with the others going on when it starts, leaves
        running followers with no path to the leader (Assumption 1 broken for its duration):
        legal, a test may want it, but the cut-off observers then dead-reckon (agents.core.observer)
        and do not see the leader change course (a drop of 1-3 on a tree cut off 3, 6 and 7 for 6
        s, unsaid).
        A killed or partitioned follower takes its links with it; a kill for good lasts until a
        restart of its follower. The faults ``not_run`` (indices: those a run ends before) are
        left out, as neither warned about nor going on."""
        faults = self.spec.faults

        def end(k: int) -> float:
            f = faults[k]
            if f.duration > 0:
                return f.at + f.duration
            if f.kind == "kill":
                return min((g.at for g in faults if g.kind == "restart" and g.robot == f.robot and g.at > f.at),
                           default=math.inf)
            return math.inf

        out = []
        kinds = [cutting_kind(f.kind, f.loss) for f in faults]
        for k, f in enumerate(faults):
            if kinds[k] not in self.CUT_OFF_KINDS or k in not_run:
                continue
            on = [j for j, g in enumerate(faults)
                  if kinds[j] in self.CUT_OFF_KINDS and j not in not_run and g.at <= f.at < end(j)]
            cut = self.cut_off_by([(kinds[j], *(faults[j].link or (faults[j].robot, None)), faults[j].host) for j in on])
            if not cut:
                continue
            others = [j for j in on if j != k]
            out.append(f"{self.source}: $.faults[{k}] ({f.kind} at {f.at:g} s"
                       + (f" for {f.duration:g} s" if f.duration > 0 else
                          f" until its restart at {end(k):g} s" if end(k) < math.inf else " for good")
                       + (f", with {', '.join(f'$.faults[{j}]' for j in others)}" if others else "")
                       + f") leaves {cut_off_phrase(cut)}")
        return out

    def link_directions(self, kind: str, robot: int, peer: int) -> list[tuple[int, int]]:
        """The incoming links (follower, peer; peer 0 the leader) a link fault acts on: a graph
        edge both ways (LINK_KINDS, robot-peer), or the leader link of ``robot``, of every pinned
        follower when ``robot`` is none (-1, 0 or None: LEADER_LINK_KINDS); [] for other kinds.
        The launcher's injector and the in-process simulator (mocap_sim.simfaults) both use it."""
        if kind in LINK_KINDS:
            return [(robot, peer), (peer, robot)]
        if kind in LEADER_LINK_KINDS:
            g = self.graph
            targets = [robot] if robot is not None and robot > 0 else [
                i for i in range(1, g.n_followers + 1) if g.is_pinned(i)]
            return [(i, 0) for i in targets]
        return []

    def host_target_problem(self, kind: str, host: str) -> str | None:
        """Why a fault cannot name host ``host`` (a partition of its uplink, or the heal of one), or
        None. A fleet on one host has no other side to cut off."""
        hosts = self.spec.deploy.hosts
        if kind not in ("partition", "heal"):
            return f"{kind} takes no host (a partition or heal does)"
        if len(hosts) < 2:
            return (f"{kind} of a host needs a fleet over several hosts ([deploy] hosts): on one "
                    f"({hosts[0]}) nothing is on the other side of its uplink")
        if host not in hosts:
            return f"{kind} needs a host of [deploy] hosts ({', '.join(hosts)}), got {host!r}"
        world = self.host_of("mocap")

        def cuts_world(h: str) -> bool:
            return (world == h) != (h == hosts[0])

        if kind == "partition" and cuts_world(host):
            # (the launcher, a client of the first host's router, times the faults by the world's
            # frames: it would wait for ever for the heal, and a lockstep world for its release)
            others = [h for h in hosts if not cuts_world(h)]
            return (f"partition of host {host} would cut the world (the mocap, on {world}) off the first host "
                    f"{hosts[0]}, where the launcher times the faults by its frames: "
                    + (f"cut {' or '.join(others)}, or place the mocap on {hosts[0]}" if others else
                       f"with the mocap on {world}, no host of this fleet can be cut; place it on {hosts[0]}"))
        return None

    def robots_on(self, host: str) -> list[int]:
        """The robots (0 the leader, then followers) whose processes run on ``host``."""
        return [r for r in range(self.n_followers + 1) if self.host_of(process_of(r)) == host]

    def unseen_behind(self, host: str) -> list[int]:
        """The robots whose processes the first host (where the launcher and the recorder are
        clients) no longer hears while ``host``'s uplink is cut: those on ``host``, or, when it is
        the first host, those on every other."""
        on = set(self.robots_on(host))
        first = host == self.spec.deploy.hosts[0]
        return [r for r in range(self.n_followers + 1) if (r not in on) == first]

    def fault_target_problem(self, kind: str, robot: int, peer: int, host: str = "") -> str | None:
        """Why a fault (of the plan, or requested at run time) names a robot, link or host this fleet
        does not have, or None. ``robot``/``peer`` are -1 when not given, ``host`` ""; the undo kinds
        take -1 for "every matching fault"."""
        if host:
            if robot != -1 or peer != -1:
                return f"{kind} takes a robot or a host, not both"
            return self.host_target_problem(kind, host)
        n = self.n_followers
        graph = self.graph
        follower = 1 <= robot <= n
        if kind in ("restart_router", "garbage"):
            # (a robot given was taken and shown as the fault's target: `garbage robot 2`, which hits every key)
            return None if robot == peer == -1 else f"{kind} takes no robot (it acts on the whole fleet)"
        if kind not in (*LINK_KINDS, "restore_link") and peer != -1:
            return f"{kind} takes no link (it takes a robot)"
        if kind in ("kill", "restart"):
            return None if follower else f"{kind} needs a follower id in 1..{n}, got {robot}"
        if kind == "partition":  # (the leader's process too: its network, not its robot, is cut)
            hosts = " or a host of [deploy] hosts" if len(self.spec.deploy.hosts) > 1 else ""
            return None if 0 <= robot <= n else f"partition needs a robot id in 0..{n} (0: the leader){hosts}, got {robot}"
        if kind == "heal":
            return None if -1 <= robot <= n else f"heal needs a robot id in 0..{n} or -1, got {robot}"
        if kind == "blind":
            return None if 0 <= robot <= n else f"blind needs a robot id in 0..{n}, got {robot}"
        if kind in LINK_KINDS:
            ok = follower and 1 <= peer <= n and peer in graph.neighbours(robot)
            if ok:
                return None
            if not (follower and 1 <= peer <= n):
                return f"{kind} needs a graph edge between followers 1..{n}, got {robot}-{peer}"
            if robot == peer:
                return f"{kind} needs a graph edge, got {robot}-{peer}: a link joins two followers"
            return f"{kind} needs a graph edge, got {robot}-{peer}: followers {robot} and {peer} are not neighbours"
        if kind == "restore_link":
            ok = robot in (-1, *range(1, n + 1)) and peer in (-1, *range(1, n + 1))
            return None if ok else f"restore_link needs followers in 1..{n} or -1, got {robot}-{peer}"
        if kind in (*LEADER_LINK_KINDS, "restore_leader_link"):
            if robot == -1 or (follower and graph.is_pinned(robot)):
                return None
            pinned = ", ".join(str(i) for i in range(1, n + 1) if graph.is_pinned(i))  # (as the others name their ids)
            return f"{kind} needs a pinned follower ({pinned}) or -1 (every pinned one), got {robot}"
        return None  # restart_router, garbage: no target

    def reference(self):
        """(v_L(t), w_L(t)) as vectorised functions (compiled on first use: the checks, the
        simulator and the leader each ask for them)."""
        if self._reference is None:
            self._reference = (compile_reference(self.spec.leader.v), compile_reference(self.spec.leader.w))
        return self._reference

    def gain_mode(self, controller: str | None = None, gain: str | None = None) -> str:
        """The APF gain mode a run uses (metrics.json's ``gain``): "static" or "dynamic", or "none"
        for a law without the APF (kanayama, jiang, proposed-no-apf), whatever ``[apf] gain`` says."""
        if ControllerParams(name=controller or self.spec.controller.name).uses_apf:
            return gain or self.spec.apf.gain
        return "none"

    def law_params(
        self, *, dt: float | None = None, controller: str | None = None, gain: str | None = None
    ) -> LawParams:
        spec = self.spec
        observer = ObserverParams(
            gamma=spec.observer.gamma, kappa_v=spec.observer.kappa_v, kappa_w=spec.observer.kappa_w,
            sigma_v=spec.observer.sigma_v, sigma_w=spec.observer.sigma_w,
            implicit=spec.observer.discretisation == "implicit", rate_relaxation=spec.observer.rate_relaxation,
        )
        a = spec.apf
        apf = ApfParams(
            r=a.r, R=a.R, push_ratio=a.push_ratio, grad_margin=a.grad_margin, dynamic=(gain or a.gain) == "dynamic",
            gain_init=a.gain_init, gain_min=a.gain_min, gain_max=a.gain_max,
            gain_rate=a.gain_rate, gain_sign=float(a.gain_sign),
        )
        c = spec.controller
        ctl = ControllerParams(
            name=controller or c.name, alpha=c.alpha, beta=c.beta, kx=c.kx, ky=c.ky, ktheta=c.ktheta,
            c1=c.c1, c2=c.c2, gamma=c.gamma,
            # never beyond the wire's speeds: a command of |v| > 1e3 (v_max = inf) is dropped by the
            # mocap every tick, and `formation sim` and the fleet must drive the same
            v_max=min(c.v_max, RATE_LIMIT), w_max=min(c.w_max, RATE_LIMIT),
            accel_v_max=c.accel_v_max, accel_w_max=c.accel_w_max,
        )
        step = dt if dt is not None else self.dt
        return LawParams(
            observer=observer, apf=apf, controller=ctl, dt=step,
            pose_timeout=c.pose_timeout_frames * step,  # whole frames of the step run, as the robots count them
            arena=self.arena,
        )


_AT = re.compile(r"^(?P<msg>.*?)(?: - at `(?P<path>[^`]*)`)?$", re.S)


def _one_line(text: str) -> str:
    """tomllib's message on one line, a table's key path as TOML writes it (its message names
    a table declared twice by a Python tuple: ``Cannot declare ('graph',) twice``)."""
    text = re.sub(r"\(((?:'[^']*',? ?)+)\)", lambda m: "[" + ".".join(re.findall(r"'([^']*)'", m.group(1))) + "]",
                  text)
    return " ".join(text.split())


def _string_hint(wanted: str, value: object) -> str:
    """What a string given for a number or an array was (a --set's or --vary's value that is no
    TOML value is taken as a string: `--vary apf.R=0.5;0.6`, `--set followers.2.xi=0,0`)."""
    if not isinstance(value, str):
        return ""
    shown = f": {_short_repr(value)}"
    if wanted == "array" and "," in value:
        return shown + " (an array is written in brackets: [" + ", ".join(v.strip() for v in value.split(",")) + "])"
    if ";" in value:
        return shown + " (a --set takes one value; a --vary's values are separated by commas)"
    if wanted != "array":
        try:
            float(value)
            return shown + " (a number is written without quotes)"
        except ValueError:
            pass
    return shown


def _toml_line(text: str, message: str) -> str:
    """The line a TOML syntax error names, quoted (tomllib names no key: "Cannot overwrite a
    value (at line 66, column 10)" of a key set twice)."""
    m = re.search(r"\(at line (\d+), column \d+\)", message)
    lines = text.splitlines()
    if m is None or not 1 <= int(m.group(1)) <= len(lines):
        return ""
    line = lines[int(m.group(1)) - 1].strip()
    return f": {_short_repr(line)}" if line else ""


def default_obstacle_id(place: int) -> int:
    """The id of the obstacle at ``place`` (from 0) of a file that gives it none: 100 + place."""
    return 100 + place


def parse_scenario(text: str, source: str = "<scenario>", overrides: Sequence = ()) -> Scenario:
    """Decode and check scenario TOML text, with ``overrides`` (deploy.overrides.Override, the
    command line's ``--set``) applied to it before it is checked.

    Raises:
        ScenarioError: one line naming ``source`` (and the overrides), the field path and the problem.
    """
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: TOML syntax: {_one_line(str(exc))}{_toml_line(text, str(exc))}") from None
    if overrides:
        from deploy.overrides import apply, describe, to_toml

        for o in overrides:
            if (problem := apply(raw, o)) is not None:
                raise ScenarioError(f"{source}: {o.option} {o.text}: {problem}")
        source = f"{source} with {describe(overrides)}"
        # the file's text is not this scenario's: what is stored or handed on (a recording, the
        # processes of `run --set`, the files of `hosts --set`) is this one, comments lost
        text = f"# {_one_line(source)}\n{to_toml(raw)}"
    _numbers_as_references(raw)
    try:
        spec = msgspec.convert(raw, ScenarioSpec)
    except msgspec.ValidationError as exc:
        m = _AT.match(str(exc))
        assert m is not None  # the pattern matches any string
        path = m.group("path") or "$"
        msg = _one_line(m.group("msg"))
        if (unknown := re.fullmatch(r"Object contains unknown field `(.*)`", msg)) is not None:
            msg += _field_hint(path, unknown.group(1))
        if msg.startswith("Invalid enum value") and (allowed := _allowed_values(path)):
            msg += f" (one of {', '.join(repr(v) for v in allowed)})"
        for pattern, words in PATTERN_WORDS.items():
            if msg == f"Expected `str` matching regex {pattern!r}":
                msg = f"Expected {words}, got {_value_at(raw, path)!r}"
        if re.fullmatch(r"Expected `(float|int)` [<>]=? \S+", msg):  # a number out of its bounds: which one
            msg += f", got {_short_repr(_value_at(raw, path))}"
        if (wanted := re.fullmatch(r"Expected `(float|int|array)`, got `str`", msg)) is not None:
            msg += _string_hint(wanted.group(1), _value_at(raw, path))
        followers = raw.get("followers") if isinstance(raw, dict) else None
        ids = [f.get("id") if isinstance(f, dict) else None for f in followers] if isinstance(followers, list) else []
        raise ScenarioError(f"{source}: {with_follower_id(path, ids)}: {msg}") from None
    return Scenario(spec, source, text)


def with_follower_id(path: str, ids: Sequence) -> str:
    """``$.followers[1].xi`` as ``$.followers[1].xi (follower 2)``: the file's place of a follower
    (from 0) and its id, which `--set followers.2.xi` and every message of the fleet name it by
    (a user took one for the other). ``ids``: the followers' ids in the file's order."""
    m = re.match(r"\$\.followers\[(\d+)\]", path)
    if m is None or int(m.group(1)) >= len(ids):
        return path
    fid = ids[int(m.group(1))]
    return f"{path} (follower {fid})" if isinstance(fid, int) and not isinstance(fid, bool) else path


def _numbers_as_references(raw: object) -> None:
    """A leader reference given as a number (``v = 0.3``, ``--set leader.v=0.3``) is that constant
    expression: it was refused ("Expected `str`, got `float`"), with a hint to quote it that a
    shell then stripped from ``--set leader.v="0.3"``."""
    lead = raw.get("leader") if isinstance(raw, dict) else None
    if isinstance(lead, dict):
        for name in ("v", "w"):
            x = lead.get(name)
            if isinstance(x, (int, float)) and not isinstance(x, bool):
                lead[name] = repr(x)


def _value_at(raw: object, path: str) -> object:
    """The value at a validation error's path (``$.deploy.hosts[0]``) in the decoded TOML."""
    for name, index in re.findall(r"\.(\w+)|\[(\d+)\]", path):
        raw = raw[name] if name else raw[int(index)]  # type: ignore[index]
    return raw


def _short_repr(value: object, limit: int = 40) -> str:
    """repr of a value, cut to about ``limit`` characters (a 400-digit constant is not echoed whole)."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit - 3]}..."


def _type_at(path: str) -> object | None:
    """The schema type at a validation error's path (``$.controller.name``, ``$.faults[0]``),
    lists and optionals unwrapped, or None when the path does not lead to one."""
    tp: object = ScenarioSpec

    def unwrap(tp: object) -> object:
        while typing.get_origin(tp) in (list, tuple, typing.Union, types.UnionType):
            tp = next((a for a in typing.get_args(tp) if a is not type(None)), None)
        return tp

    for name, _index in re.findall(r"\.(\w+)|\[(\d+)\]", path):
        tp = unwrap(tp)
        if not name:
            continue
        try:
            fields = {f.name: f.type for f in msgspec.structs.fields(tp)}
        except TypeError:
            return None
        if name not in fields:
            return None
        tp = fields[name]
    return tp if typing.get_origin(tp) is Literal else unwrap(tp)


def _allowed_values(path: str) -> tuple | None:
    """The values a Literal field at a validation error's path (``$.controller.name``,
    ``$.faults[0].kind``) allows, or None when the path does not lead to one."""
    tp = _type_at(path)
    return typing.get_args(tp) if typing.get_origin(tp) is Literal else None


def _field_hint(path: str, unknown: str) -> str:
    """What a table at ``path`` takes instead of its unknown field: the name it looks like
    (`kapa_v`: `kappa_v`), else every field's name ("" when the path leads to no table)."""
    import difflib

    try:
        names = [f.name for f in msgspec.structs.fields(_type_at(path))]
    except TypeError:
        return ""
    if close := difflib.get_close_matches(unknown, names, n=1, cutoff=0.6):
        return f" (did you mean `{close[0]}`?)"
    if unknown in ("dt", "dt_s", "step") and "mocap" not in path:  # (the step is no field of its own)
        return (" (the step is the frames' period, 1 / [mocap] rate_hz; `formation sim --dt S` sets another for "
                "a run)")
    # a field of another table, written in the wrong one (`alpha` under [leader], `r` at the top);
    # only for a table of the top level or the top itself (a follower's `v` is no leader's), and a
    # top-level field first (`name` written below a table's header, as TOML reads it)
    section = path.removeprefix("$.")
    sections, top_fields = _top_level()
    if path != "$" and "." not in section and "[" not in section and unknown in top_fields:
        return " (it is a top-level field: write it above the first [table])"
    tables = [] if path != "$" and ("." in section or "[" in section) else [
        table for table in sections if table != section
        and unknown in {f.name for f in msgspec.structs.fields(_type_at(f"$.{table}"))}]
    if tables:
        where = " and ".join(f"[{table}]" for table in tables)
        meant = " or ".join(f"`{table}.{unknown}`" for table in tables)
        return f" (it is a field of {where}: did you mean {meant}?)"
    return f" (it takes {', '.join(names)})"


@functools.cache
def _top_level() -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(the tables, the plain fields) of a scenario's top level, from ScenarioSpec (an array of
    tables, as [[followers]], is neither): what the hint above looks through."""
    tables, plain = [], []
    for f in msgspec.structs.fields(ScenarioSpec):
        if typing.get_origin(f.type) is list:
            continue
        tp = _type_at(f"$.{f.name}")
        (tables if isinstance(tp, type) and issubclass(tp, msgspec.Struct) else plain).append(f.name)
    return tuple(tables), tuple(plain)


MAX_FILE_BYTES = 1 << 20  # a scenario is a few kB; more is not a scenario


def cut_off_phrase(cut: Sequence[int]) -> str:
    """What followers ``cut`` off the leader means, after "leaves": the plan's warnings and the
    answer to a `formation fault` that cuts some off say it alike."""
    one = len(cut) == 1
    return (f"follower{'' if one else 's'} {', '.join(str(i) for i in cut)} with no path to the leader: "
            f"{'its observer dead-reckons' if one else 'their observers dead-reckon'} the leader meanwhile "
            "(Assumption 1 does not hold)")


def load_scenario(path: str | Path, overrides: Sequence = ()) -> Scenario:
    """Read and check a scenario file (see :func:`parse_scenario`): UTF-8 text (a byte-order
    mark is allowed) of at most MAX_FILE_BYTES, from a file or a pipe (`formation new | formation
    sim /dev/stdin`); a device that never ends (/dev/zero) is cut at the limit."""
    if str(path) == "":
        raise ScenarioError("no scenario file given (an empty path)")
    path = Path(path)
    try:
        if path.is_dir():
            raise ScenarioError(f"{path}: cannot read: a directory")
        with path.open("rb") as f:
            data = f.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read: {exc.strerror}") from None
    if len(data) > MAX_FILE_BYTES:
        raise ScenarioError(f"{path}: larger than {MAX_FILE_BYTES >> 20} MiB: not a scenario file")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{path}: not UTF-8 text (byte {exc.start}: {data[exc.start:exc.start + 1]!r})") from None
    return parse_scenario(text, str(path), overrides)
