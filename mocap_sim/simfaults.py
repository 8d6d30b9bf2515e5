"""A fault plan in the in-process simulator: which links count, which bodies the mocap sees
and which followers step, at each tick.

`formation sim` runs the link faults of a scenario's ``[[faults]]`` (drop_link,
drop_leader_link, lossy_link, lossy_leader_link), its mocap dropouts (blind) and its kills and
restarts as a ``formation run --lockstep`` of the fleet meets them, so the two give the same run
(tests/faults/test_faults.py):

* a fault is met at the first tick k with t_k >= ``at`` (the world holds there while the
  launcher injects it) and ends at the first tick with t_k >= ``at + duration`` (0: never);
* a dropped link counts at no tick from its start to its end, that tick included: a follower
  restores it during the hold, after the peer had published its sample of the tick before, so
  it has no sample for that tick;
* a lossy link counts at tick k, from its start to the tick before its end, unless its sample
  of tick k-1 is lost (agents.core.loss.sample_lost of the fault's index, the receiver, the
  peer and the sample's stamp t_k-1 + dt, as the estimate or the leader state of tick k-1 is
  stamped); a drop during it wins; of two lossy faults on a link the larger loss counts, the
  first of them in the plan on a tie (deploy.faults.FaultInjector does the same);
* a blinded robot is in no frame from the fault's first tick until t_k >= t_start + duration
  (the mocap times the dropout from the tick it is asked at, with no rounding allowance; 0:
  for good), whatever the world's own dropouts; the robots then do what they do when the mocap
  loses a body (agents.core.law: a robot without a fresh own pose stops, the others keep the
  body where it was last seen);
* a killed follower steps no tick until it is restarted, and a restarted one joins its tick
  from its peers' samples of it (KillSchedule).

The other kinds (partition, restart_router, garbage) act only in the fleet: `formation sim`
warns and runs without them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from agents.core.loss import sample_lost
from deploy.faults import BLIND_FOR_GOOD_S, FAULT_TIME_EPS_S
from deploy.scenario import LEADER_LINK_KINDS, LINK_KINDS, LOSSY_KINDS, link_state

LINK_FAULT_KINDS = (*LINK_KINDS, *LEADER_LINK_KINDS)
SIM_FAULT_KINDS = (*LINK_FAULT_KINDS, "blind", "kill", "restart")  # the kinds the in-process simulator runs


@dataclass(frozen=True)
class _Fault:
    index: int  # in the plan (a lossy fault's seed)
    lossy: bool
    loss: float
    k_start: int
    k_end: float  # first tick it no longer acts on (inf: for good)
    directions: tuple[tuple[int, int], ...]  # (receiver, peer) as follower ids, 0 the leader
    kind: str


def _first_tick_at(t: float, dt: float, eps: float = FAULT_TIME_EPS_S) -> int:
    """The first tick k (t_k = k dt) with t_k >= t - eps (a fault time on a tick is met on it,
    as the launcher and the mocap meet it; the mocap ends a dropout with eps 0)."""
    k = max(0, math.ceil((t - eps) / dt) - 1)
    while k * dt < t - eps:
        k += 1
    while k > 0 and (k - 1) * dt >= t - eps:
        k -= 1
    return k


class BlindSchedule:
    """The bodies a plan's blind faults take out of the mocap's frames, tick by tick."""

    def __init__(self, scenario, dt: float) -> None:
        self.dt = dt
        ids = scenario.body_ids
        self.blinds = []  # (index in the plan, body row, first tick, first tick it is seen again)
        for index, f in enumerate(scenario.spec.faults):
            if f.kind == "blind":
                k = _first_tick_at(f.at, dt)
                # seen again once t_k >= t_start + duration, compared as the mocap does (no eps)
                end = _first_tick_at(k * dt + (f.duration if f.duration > 0 else BLIND_FOR_GOOD_S), dt, eps=0.0)
                self.blinds.append((index, ids.index(f.robot), k, end))

    def __bool__(self) -> bool:
        return bool(self.blinds)

    def seen(self, k: int, n_bodies: int) -> npt.NDArray[np.bool_] | None:
        """(B,) False for the bodies blinded at tick k (t_k = k dt, as the mocap stamps it); None
        when none is."""
        out = None
        for _, row, k_start, k_end in self.blinds:
            if k_start <= k < k_end:
                if out is None:
                    out = np.ones(n_bodies, dtype=bool)
                out[row] = False
        return out


class KillSchedule:
    """The followers a plan's kills stop, tick by tick, and the ticks they are restarted on.

    A follower killed at tick k_s steps no tick from k_s on: the world gives it no command (v = w
    = 0) and its neighbours have its sample of tick k_s - 1 at k_s, none after. Restarted at tick
    k_r (a timed kill's end, or a ``restart`` of one killed for good), a new process joins the
    tick: it takes its first estimate from the samples its peers publish of tick k_r (its links
    that a fault leaves up; they answer k_r without it), moved back to t_k_r along their rates,
    steps k_r with no link (it has heard no sample of the tick before), its APF gains at
    gain_init; its neighbours have its sample of k_r at k_r + 1. (agents.follower: heard_to_join,
    _init_from_peers.)"""

    def __init__(self, scenario, dt: float) -> None:
        self.spans: list[tuple[int, int, int, float]] = []  # (plan index, follower, k_s, k_r; inf: never)
        open_kills: dict[int, int] = {}  # follower -> its kill for good (index in spans)
        for index, f in enumerate(scenario.spec.faults):
            k = _first_tick_at(f.at, dt)
            if f.kind == "kill":
                k_r = _first_tick_at(f.at + f.duration, dt) if f.duration > 0 else math.inf
                self.spans.append((index, f.robot, k, k_r))
                if f.duration <= 0:
                    open_kills[f.robot] = len(self.spans) - 1
            elif f.kind == "restart" and f.robot in open_kills:  # (Scenario.check_plan checked the plan)
                i = open_kills.pop(f.robot)
                self.spans[i] = (*self.spans[i][:3], k)

    def __bool__(self) -> bool:
        return bool(self.spans)

    def dead(self, k: int) -> list[int]:
        """The followers (ids) that do not step tick k."""
        return [r for _, r, k_s, k_r in self.spans if k_s <= k < k_r]

    def joining(self, k: int) -> list[int]:
        """The followers (ids) restarted on tick k."""
        return [r for _, r, _, k_r in self.spans if k_r == k]


class LinkSchedule:
    """The adjacency and pinning of every tick of a run with a fault plan's link faults."""

    def __init__(self, scenario, dt: float) -> None:
        graph = scenario.graph
        self.adjacency = graph.adjacency
        self.pinning = graph.pinning
        self.dt = dt
        self.faults: list[_Fault] = []
        for index, f in enumerate(scenario.spec.faults):
            if f.kind not in LINK_FAULT_KINDS:
                continue
            robot, peer = f.link if f.kind in LINK_KINDS else (f.robot, -1)
            directions = tuple(scenario.link_directions(f.kind, robot, peer))
            k_start = _first_tick_at(f.at, dt)
            k_end = _first_tick_at(f.at + f.duration, dt) if f.duration > 0 else math.inf
            self.faults.append(_Fault(index, f.kind in LOSSY_KINDS, f.loss or 0.0, k_start, k_end, directions, f.kind))

    def __bool__(self) -> bool:
        return bool(self.faults)

    def _acts_at(self, f: _Fault, k: int) -> bool:
        # a drop's end tick too: the restored link has no sample of the tick before it
        return f.k_start <= k < f.k_end or (not f.lossy and k == f.k_end)

    def _states(self, k: int) -> dict[tuple[int, int], tuple[bool, float, int]]:
        """(receiver, peer) -> (dropped, loss, seed) of the links the faults act on at tick k."""
        acting: dict[tuple[int, int], list] = {}
        for f in self.faults:  # (in plan order)
            if self._acts_at(f, k):
                for d in f.directions:
                    acting.setdefault(d, []).append((f.kind, f.loss, f.index))
        out = {}
        for d, faults in acting.items():
            up, loss, seed = link_state(faults)  # (as the launcher's injector folds them)
            out[d] = (not up, loss, seed)
        return out

    @staticmethod
    def _lost(receiver: int, peer: int, dropped: bool, loss: float, seed: int, stamp: float) -> bool:
        return dropped or (loss > 0 and sample_lost(loss, seed, receiver, peer, stamp))

    def counts(self, receiver: int, peer: int, k: int, stamp: float) -> bool:
        """Whether follower ``receiver``'s link from ``peer`` (0: the leader) is up at tick k and
        keeps its sample stamped ``stamp`` (a joining follower's first samples: those of tick k)."""
        return not self._lost(receiver, peer, *self._states(k).get((receiver, peer), (False, 0.0, 0)), stamp)

    def at(self, k: int) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]] | None:
        """(adjacency, pinning) at tick k: a_ij = 0 (b_i = 0) where follower i's link from j (the
        leader) does not count; None when no fault acts at tick k (the graph's own)."""
        state = self._states(k)
        if not state:
            return None
        a, b = self.adjacency.copy(), self.pinning.copy()
        stamp = (k - 1) * self.dt + self.dt  # the sample of tick k-1: stamped t_k-1 + dt
        for (receiver, peer), (dropped, loss, seed) in state.items():
            if self._lost(receiver, peer, dropped, loss, seed, stamp):
                if peer == 0:
                    b[receiver - 1] = 0.0
                else:
                    a[receiver - 1, peer - 1] = 0.0
        return a, b


def runs_faults(scenario) -> bool:
    """Whether the in-process simulator runs any of a scenario's faults (SIM_FAULT_KINDS)."""
    return any(f.kind in SIM_FAULT_KINDS for f in scenario.spec.faults)


def fleet_only_faults(scenario) -> list[str]:
    """The kinds of a scenario's faults that the in-process simulator does not run, in plan order."""
    return [f.kind for f in scenario.spec.faults if f.kind not in SIM_FAULT_KINDS]


def fault_rows(scenario, t: npt.NDArray[np.float64], E: npt.NDArray[np.float64],
               min_dist: npt.NDArray[np.float64], dt: float) -> list[dict]:
    """The fault report's rows (deploy.faults.report_faults) of an in-process run's faults:
    each starts and ends on the ticks it is met on; ``detect_s`` is null (nothing to detect it:
    no telemetry), the recovery, max E and min distance are the fleet report's
    (deploy.faults.window_figures)."""
    from deploy.faults import window_figures

    rows = []
    n_ticks = len(t)
    spans = [(f.index, f.k_start, f.k_end) for f in LinkSchedule(scenario, dt).faults]
    for index, _, k_start, k_end in KillSchedule(scenario, dt).spans:  # (its end: the restart's tick)
        spans.append((index, k_start, k_end))
    for index, f in enumerate(scenario.spec.faults):  # a restart is done once started (as the fleet reports it)
        if f.kind == "restart":
            k = _first_tick_at(f.at, dt)
            spans.append((index, k, k))
    for index, _, k_start, k_end in BlindSchedule(scenario, dt).blinds:  # (its end: the first tick seeing it)
        spans.append((index, k_start, k_end))
    for index, k_start, k_end in sorted(spans):
        spec = scenario.spec.faults[index]
        if k_start >= n_ticks:
            continue  # (the run ends before it)
        start = float(t[k_start])
        end = float(t[int(k_end)]) if k_end < n_ticks else None
        robot, peer = spec.link if spec.link is not None else (spec.robot, None)
        if spec.kind != "blind" and not robot:
            robot = None  # (a leader-link fault of every pinned follower)
        rows.append({"fault": index, "kind": spec.kind, "robot": robot, "peer": peer, "start_s": round(start, 3),
                     "end_s": None if end is None else round(end, 3), "detect_s": None,
                     **window_figures(E, min_dist, t, start, end),
                     **({"loss": spec.loss} if spec.kind in LOSSY_KINDS else {})})
    return rows


def fault_totals(runs: list[list[dict]]) -> dict:
    """A sweep's figures of the faults of one or more runs (:func:`fault_rows` of each instance
    of a batch, or of a single run): ``faults_recovered_fraction``, the share of the runs that
    recovered from every fault (a fault still going at a run's end is not recovered from);
    ``faults_recover_max_s``, the longest recovery in those runs (None: none did); and
    ``faults_max_E``, the largest max E during a fault, in any run (None: no finite E)."""
    recovered = [rows for rows in runs if all(r["recover_s"] is not None for r in rows)]
    return {"faults_recovered_fraction": len(recovered) / len(runs) if runs else None,
            "faults_recover_max_s": max((r["recover_s"] for rows in recovered for r in rows), default=None),
            "faults_max_E": max((r["max_E"] for rows in runs for r in rows if r["max_E"] is not None), default=None)}


def batch_fault_rows(runs: list[list[dict]]) -> list[dict]:
    """Each fault of a batch over its M instances, from :func:`fault_rows` of each (the same
    faults, on the same ticks, in every instance): how many recovered from it, the median and
    the longest of their recoveries, the median and the largest max E during it (and in which
    instance), and the smallest distance during it (and where). Medians are of the instances
    that have the figure: ``recovered`` says how many recovered, and a max E that is not finite
    (a diverged instance) counts in no median or maximum."""
    out = []
    for rows in zip(*runs):
        first = rows[0]
        recover = [r["recover_s"] for r in rows if r["recover_s"] is not None]
        peaks = [(r["max_E"], m) for m, r in enumerate(rows) if r["max_E"] is not None]
        closest = [(r["min_distance_m"], m) for m, r in enumerate(rows) if r["min_distance_m"] is not None]
        worst, near = max(peaks, default=(None, None)), min(closest, default=(None, None))
        out.append({key: first[key] for key in ("fault", "kind", "robot", "peer", "start_s", "end_s")}
                   | ({"loss": first["loss"]} if "loss" in first else {})
                   | {"instances": len(rows), "recovered": len(recover),
                      "recover_s_median": round(float(np.median(recover)), 3) if recover else None,
                      "recover_s_max": max(recover, default=None),
                      "max_E_median": float(np.median([p for p, _ in peaks])) if peaks else None,
                      "max_E_max": worst[0], "max_E_instance": worst[1],
                      "min_distance_m": near[0], "min_distance_instance": near[1]})
    return out
