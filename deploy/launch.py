"""`formation run SCENARIO`: the whole fleet, one OS process per robot.

Starts a zenoh router, the recorder (``--record``), one process per follower, the leader, the
mocap world and the dashboard (unless ``--headless``), each a child with its log in the run
directory. Prints ``router: tcp/127.0.0.1:P`` and the run directory, then a live status line (sim
time, E, min distance, robots alive). Stops everything at the end of ``--duration`` or on
Ctrl-C/SIGTERM; children ask the kernel to be SIGTERMed if the launcher dies, so even a SIGKILLed
launcher leaves no orphan. Exits non-zero if a child crashed.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import re
import shlex
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh

from agents import wire
from agents.core.errors import FormationError
from agents.transport import Presence, StopFlag, die_with_parent, open_client
from deploy.argtypes import (bind_address, bind_problem, bounded_float, check_new_recording, is_loopback, make_output_dir,
                             output_dir, port_number)
from deploy.faults import going_on_note, last_frame_time, late_fault_indices, late_faults, not_started_note
from deploy.scenario import fleet_processes, process_of
from deploy.overrides import add_set_option

log = logging.getLogger("formation.run")

# seconds a stopped process is given to exit before it is killed: the recorder writes its backlog
SHUTDOWN_GRACE_S = {"node": 10.0, "recorder": 25.0}


_LOGGED_ERROR = re.compile(r"^\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3} \S+ ERROR (?P<msg>.*)$")  # (cli.py's format)
_COMMAND_ERROR = re.compile(r"^formation \S+: error: (?P<msg>.*)$")  # a command's one-line error (cli.py)


def last_error(log_path: Path, tail_bytes: int = 65536) -> str | None:
    """Why a child that exited non-zero did, from its log's tail: the last of its ERROR log lines,
    its command's one-line error (``formation mocap: error: …``) or an uncaught exception's
    last line (``ValueError: …``), whichever came last; None if there is none."""
    try:
        with open(log_path, "rb") as f:
            f.seek(max(0, f.seek(0, os.SEEK_END) - tail_bytes))
            lines = f.read().decode(errors="replace").splitlines()
    except OSError:
        return None
    for k in range(len(lines) - 1, -1, -1):
        line = lines[k]
        if m := _LOGGED_ERROR.match(line) or _COMMAND_ERROR.match(line):
            return m.group("msg").strip()[:500]
        if line.startswith("Traceback (most recent call last):"):
            # the exception's line: the first after the traceback's indented frames
            cause = next((x for x in lines[k + 1:] if x and not x[0].isspace()), None)
            if cause is not None:
                return cause.strip()[:500]
    return None


def shutdown_worst_case_s(routers: int = 1) -> float:
    """The longest a launcher takes to stop after SIGTERM: the fleet's grace, the recorder's, then
    each router's in turn (see :meth:`Launcher.shutdown`); for whoever waits on a launcher."""
    return SHUTDOWN_GRACE_S["node"] * (1 + routers) + SHUTDOWN_GRACE_S["recorder"]


DASHBOARD_HOST, DASHBOARD_PORT = "127.0.0.1", 8080  # --host, --dashboard-port not given
MOCAP_STATS = "mocap-stats.json"  # in the run directory: the mocap's statistics, written as it stops
FAULT_REPORT = "faults.json"  # in the run directory: the fault report of a run with faults


@dataclass
class Child:
    name: str
    argv: list[str]
    log_path: Path
    proc: subprocess.Popen | None = None
    expected_exit: bool = False  # stopped by us (or killed on purpose by a fault)

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid


@dataclass
class RouterPlan:
    """One zenoh router: on which host, where it listens and which other routers it links to.

    ``client`` is the endpoint the processes on its host connect to; ``local`` the one the
    launcher, recorder and dashboard (in the root namespace) use."""

    name: str
    host: str
    listen: list[str]
    connect: list[str]
    client: str
    local: str


@dataclass
class Status:
    """What the launcher's own zenoh client sees of the run: the newest frame, sampled.

    The launcher reads only the newest frame that decodes, when it looks (20 times a second): zenoh
    keeps the last 16 in a ring, so the frames in between cost it nothing (one Python callback per
    frame took 11 % of a core at --speed 5, measured, on a machine the fleet fills). The run's closest
    approach and its collisions, which need every frame, come from the mocap at the end
    (`mocap-stats.json`, on the true poses); ``min_distance_run`` and ``collisions`` are what the
    sampled frames saw, for a run whose mocap wrote none."""

    xi: np.ndarray
    obstacles: np.ndarray
    r: float
    t: float = 0.0
    E: float = math.nan
    min_distance: float = math.inf
    min_distance_run: float = math.inf
    collisions: int = 0
    frames: int = 0  # frames sampled
    hold: int = -1  # the newest frame's hold (MocapFrame.hold)
    holds: tuple[float, ...] = ()  # the newest frame's run-time holds (MocapFrame.holds)
    holds_late: tuple[float, ...] = ()  # and those it heard of too late (MocapFrame.holds_late)
    presence: Presence | None = None  # the launcher's view of the liveliness tokens
    drivers: int = 0  # base drivers to count in the line (--no-mocap: one per robot), 0: none
    frame_at: float = -math.inf  # monotonic time of the newest frame sampled
    went_back: tuple[float, float] | None = None  # (from, to) s: the frames' time went back, not yet said
    lock: threading.Lock = field(default_factory=threading.Lock)

    NO_FRAMES_S = 2.0  # wall s without a new frame before the line says so (or 3 frame periods, if longer)
    speed: float = 1.0  # the run's --speed: a frame period is dt / speed wall seconds
    frame_dt: float = 0.0  # the newest frame's dt (s of simulated time)

    @property
    def alive(self) -> set[str]:
        """The names alive now: a copy (zenoh's thread changes the presence set meanwhile)."""
        return set() if self.presence is None else self.presence.snapshot()

    FRAME_RING = 16  # the last samples on the frame key kept between two looks

    def sample(self, subscriber, inbox: wire.Inbox) -> None:
        """Take the newest frame, if one came since the last look (``subscriber`` has a ring
        channel of FRAME_RING samples): the newest sample that decodes. (With a one-slot ring, a
        bad sample after the last frame hid it: under 2000 garbage samples a second on the frame
        key the launcher saw about one frame a second.)"""
        got = []
        while len(got) < self.FRAME_RING and (sample := subscriber.try_recv()) is not None:
            got.append(sample)
        for sample in reversed(got):
            msg = inbox.accept(str(sample.key_expr), sample.payload.to_bytes())
            if msg is not None:
                self.on_frame(msg)
                return

    def on_frame(self, msg: wire.MocapFrame) -> None:
        n = self.xi.shape[0]
        poses = np.full((n + 1, 3), np.nan)
        for b in msg.bodies:
            if b.kind == wire.ROBOT and 0 <= b.id <= n:
                poses[b.id] = (b.x, b.y, b.theta)
        from mocap_sim import metrics

        e = float(metrics.formation_error(poses, self.xi))
        d = float(metrics.min_distance(poses[:, :2], self.obstacles))
        with self.lock:
            if self.frames and msg.stamp < self.t - 1e-9:
                self.went_back = (self.t, msg.stamp)
            self.t = msg.stamp
            self.frame_at = time.monotonic()
            self.frame_dt = msg.dt
            self.hold = msg.hold
            self.holds, self.holds_late = tuple(msg.holds), tuple(msg.holds_late)
            self.E = e
            self.min_distance = d
            self.frames += 1
            if not msg.paused:
                self.min_distance_run = min(self.min_distance_run, d)
                self.collisions += int(d < self.r)

    def line(self, n_robots: int, note: str = "") -> str:
        """The status line; ``note`` (e.g. "router restarting (a fault)") goes after the robots
        alive, which it explains."""
        alive = self.alive
        robots = sum(1 for name in alive if name.isdigit())
        alive_text = f"robots alive {robots}/{n_robots}"
        if self.drivers:  # (--no-mocap: the bridge holds the mocap's token, as the simulated world does)
            alive_text += (f"  drivers {sum(1 for name in alive if name.startswith('driver-'))}/{self.drivers}"
                           f"  {'bridge up' if 'mocap' in alive else 'no bridge'}")
        if note:
            alive_text += f"  {note}"
        with self.lock:
            if self.frames == 0:
                return f"waiting for the first frame: {alive_text}"
            quiet = time.monotonic() - self.frame_at
            if quiet > max(self.NO_FRAMES_S, 3.0 * self.frame_dt / self.speed):  # (a world, bridge or router down: the last line stood still)
                return f"no frames for {quiet:.0f} s since t = {self.t:.2f} s  {alive_text}"
            return (f"t = {self.t:7.2f} s  E = {self.E:9.4g}  closest now = {self.min_distance:6.3f} m "
                    f"(r = {self.r})  {alive_text}")


class RouterStartError(RuntimeError):
    """A router exited before it listened (its port taken, an address it cannot bind)."""


class Launcher:
    def __init__(self, args: argparse.Namespace, scenario) -> None:
        world = not getattr(args, "no_mocap", False)
        self.args = args
        self.sc = scenario
        self.fleet = scenario.spec.fleet
        stamp = time.strftime("%Y%m%d-%H%M%S")
        self.run_dir = Path(args.run_dir) if args.run_dir else Path("runs") / f"{scenario.name}-{stamp}-{os.getpid()}"
        self.log_dir = self.run_dir / "logs"
        make_output_dir(self.run_dir, "--run-dir")  # (first: a refusal names the directory given)
        make_output_dir(self.log_dir, "--run-dir")
        # a --run-dir used before may hold an earlier run's statistics and fault report: only this
        # run's may be read
        (self.run_dir / MOCAP_STATS).unlink(missing_ok=True)
        (self.run_dir / FAULT_REPORT).unlink(missing_ok=True)
        self.children: list[Child] = []
        if getattr(args, "host", None) is None:  # (main has warned of them under --headless)
            args.host = DASHBOARD_HOST
        if getattr(args, "dashboard_port", None) is None:
            args.dashboard_port = DASHBOARD_PORT
        self.netns = bool(getattr(args, "netns", False))
        self.world = world  # the simulated world (`formation mocap`) is ours to start; False: --no-mocap
        self.hosts = list(scenario.spec.deploy.hosts)
        self.auth = not getattr(args, "no_auth", False)
        self.tls = bool(getattr(args, "tls", False)) and self.auth  # (main refuses --tls with --no-auth)
        self.routers = self._plan_routers()
        self.endpoint = self.routers[0].local
        self.security = None  # deploy.security.RunSecurity, made in run()
        self.stop = StopFlag()
        self.status = Status(xi=scenario.xi.copy(), obstacles=scenario.obstacle_positions, r=scenario.spec.apf.r,
                             drivers=0 if world else scenario.n_followers + 1, speed=args.speed)
        self._frame_inbox = wire.Inbox(wire.MocapFrame, log)
        self._released = -1  # the last hold of the world released (a lockstep run's fault plan)
        self._release_at: tuple[int, float] | None = None
        self._hold_seen: tuple[int, float] | None = None  # the hold going on and when the launcher saw it
        self._settled_after: tuple[int, int] | None = None  # (hold, injector.carried_out) its release timer began at
        self._frames = None  # the launcher's ring subscriber to the frames (16 slots), once its session is open
        self.scenario_path = str(Path(args.scenario).resolve())
        if getattr(args, "overrides", None):  # --set: every process reads the scenario with them
            path = self.run_dir / "scenario.toml"
            path.write_text(scenario.text)
            self.scenario_path = str(path.resolve())
        self.topology = None  # set by --netns
        self.injector = None  # deploy.faults.FaultInjector, made in run()
        # the stamp of the run's last frame, None until Ctrl-C (--no-mocap: the run ends at the
        # first frame at or after --duration), and whether a fault due then is met (a lockstep
        # world holds there; without a world the launcher looks at that frame before it ends): a
        # fault requested for later is refused
        self.last_frame_t = None if args.duration is None else (
            last_frame_time(args.duration, frame_period(args, scenario)) if world else args.duration)
        self.last_frame_met = bool(getattr(args, "lockstep", False)) or not world
        # the world holds for the faults (the plan's, and those asked for a time to come), and its
        # frames list the run-time holds it took (MocapFrame.holds): a `formation fault --at` is
        # answered once the world has it
        self.holds_for_faults = bool(getattr(args, "lockstep", False)) and world
        self._router_plan: list | None = None
        self.router_times: dict[str, float] = {}
        self.record_path = args.record
        self._dashboard_shown = False
        self._dashboard_also = False  # the dashboard serves on a wildcard address: its line naming them is to come
        self._dashboard_log_at = 0  # bytes of the dashboard's log already looked at
        if self.record_path is None and (args.faults or scenario.spec.faults):
            self.record_path = str(self.run_dir / "run.mcap")  # the fault report is computed from it
            earlier = Path(self.record_path)
            if earlier.exists():  # a --run-dir used before: its recording is the launcher's own, replaced
                earlier.unlink()
                print(f"formation run: note: {earlier} of an earlier run in this --run-dir is replaced "
                      "(--record FILE keeps a recording)", file=sys.stderr, flush=True)

    def _plan_routers(self) -> list[RouterPlan]:
        """One router per host. Without --netns they all listen on loopback (ports P, P+1, ...);
        with it, router k listens in host namespace k on its bridge address, plus a Unix socket in
        the run directory for the processes of the root namespace. Router k links to routers
        0..k-1."""
        plans: list[RouterPlan] = []
        for k, host in enumerate(self.hosts):
            name = "router" if len(self.hosts) == 1 else f"router-{host}"
            if self.netns:
                tcp = f"tcp/10.{100 + k}.0.1:{self.args.port}"  # deploy.netns host addresses
                sock = f"unixsock-stream/{(self.run_dir / f'{name}.sock').resolve()}"
                listen, local = [tcp, sock], sock
            else:
                tcp = f"tcp/127.0.0.1:{self.args.port + k}"
                listen, local = [tcp], tcp
            if self.tls:
                tcp = "tls/" + tcp[len("tcp/"):]
                listen = [tcp, *listen[1:]]
                if not self.netns:
                    local = tcp
            plans.append(RouterPlan(name, host, listen, [p.client for p in plans], tcp, local))
        return plans

    def _make_security(self) -> None:
        """Per-run credentials and one ACL'd router config per host (deploy.security)."""
        from deploy.security import make_run_security

        tcp = lambda eps: ["tcp/" + e[len("tls/"):] if e.startswith("tls/") else e for e in eps]  # noqa: E731
        first = self.routers[0]
        self.security = make_run_security(self.run_dir, self.sc, listen=tcp(first.listen), tls=self.tls)
        self.router_configs = {first.name: self.security.router_config_path}
        for plan in self.routers[1:]:
            path = self.run_dir / f"{plan.name}.json5"
            self.router_configs[plan.name] = self.security.write_router_config(
                path, listen=tcp(plan.listen), connect=tcp(plan.connect), name=plan.name)

    def creds(self, role: str) -> list[str]:
        """--credentials for a process of the given role (nothing with --no-auth)."""
        if self.security is None:
            return []
        return ["--credentials", str(self.security.credentials[role])]

    def local_credentials(self, role: str):
        if self.security is None:
            return None
        return self.security.credentials_for(role)

    def router_for(self, process: str) -> RouterPlan:
        host = self.sc.host_of(process)
        return next(p for p in self.routers if p.host == host)

    def wrap(self, node: str, argv: list[str]) -> list[str]:
        """argv run inside the node's (or host's) network namespace with --netns."""
        return self.topology.exec_argv(node, argv) if self.topology is not None else argv

    # -- children ---------------------------------------------------------------------------
    def _argv(self, *sub: str) -> list[str]:
        return [sys.executable, "-m", "deploy.cli", "--log-level", self.args.log_level, *sub]

    def spawn(self, name: str, argv: list[str]) -> Child:
        path = self.log_dir / f"{name}.log"
        k = 1
        while path.exists():  # a restarted process gets a log of its own
            k += 1
            path = self.log_dir / f"{name}-{k}.log"
        child = Child(name, argv, path)
        out = child.log_path.open("ab")
        child.proc = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                      preexec_fn=die_with_parent, env={**os.environ, "PYTHONUNBUFFERED": "1"})
        out.close()
        self.children.append(child)
        log.info("started %s (pid %d)", name, child.proc.pid)
        return child

    def child(self, name: str) -> Child | None:
        for c in reversed(self.children):
            if c.name == name:
                return c
        return None

    def start_router(self, plan: RouterPlan | None = None) -> None:
        plans = [plan] if plan is not None else self.routers
        started = []
        for p in plans:
            if self.security is not None:
                argv = self._argv("router", "--config", str(self.router_configs[p.name]),
                                  *[a for ep in p.listen for a in ("--listen", ep)])
            else:
                argv = self._argv("router", *[a for ep in p.listen for a in ("--listen", ep)],
                                  *[a for ep in p.connect for a in ("--connect", ep)])
            started.append((p, self.spawn(p.name, self.wrap(p.host, argv) if self.netns else argv)))
        deadline = time.monotonic() + 15
        for p, router in started:
            while not self.stop:  # (Ctrl-C while a router comes up: the caller shuts down)
                text = router.log_path.read_text(errors="replace")
                if f"router: {p.listen[0]}" in text:
                    break
                if router.proc.poll() is not None:
                    lines = [x for x in text.splitlines() if x.strip()]
                    said = next((x for x in reversed(lines) if "error" in x.lower()), lines[-1] if lines else "")
                    router.expected_exit = True  # (its exit is said here, once)
                    raise RouterStartError(f"{p.name} could not start (exit {router.proc.returncode}): "
                                           f"{said.strip()[-300:]} (log: {router.log_path})")
                if time.monotonic() > deadline:
                    raise RuntimeError(f"{p.name} did not come up within 15 s (see {router.log_path})")
                time.sleep(0.02)

    def node_argv(self, name: str, *sub: str) -> list[str]:
        """A process of the fleet (mocap, leader, follower-<i>): its host's router, its
        credentials, and with --netns its own namespace."""
        argv = self._argv(*sub, "--router", self.router_for(name).client, *self.creds(name))
        return self.wrap(name, argv)

    def robot_argv(self, kind: str, robot: int | None = None) -> list[str]:
        if kind == "follower":
            extra = ["--lockstep"] if self.args.lockstep else []
            return self.node_argv(f"follower-{robot}", "follower", self.scenario_path, "--id", str(robot), *extra)
        return self.node_argv("leader", "leader", self.scenario_path)

    def start_fleet(self) -> None:
        local = ["--router", self.endpoint]
        wait_for = []
        if self.topology is not None:
            for name in fleet_processes(self.sc.n_followers):
                self.topology.add_node(name, self.sc.host_of(name))
        if self.record_path:
            self.spawn("recorder", self._argv("record", self.record_path, "--scenario", self.scenario_path, *local,
                                              *self.creds("recorder")))
            wait_for += ["--wait-for", "recorder"]
        for i in range(1, self.sc.n_followers + 1):
            self.spawn(f"follower-{i}", self.robot_argv("follower", i))
        self.spawn("leader", self.robot_argv("leader"))
        mocap = ["mocap", self.scenario_path, *(["--speed", str(self.args.speed)] if self.args.paced else []),
                 *wait_for,
                 "--stats", str((self.run_dir / MOCAP_STATS).resolve())]
        if self.args.rate is not None:
            mocap += ["--rate", repr(self.args.rate)]
        if self.args.lockstep:
            # the plan, and faults requested for a time to come (formation fault --at), at the same
            # ticks in every run (see _release_hold)
            mocap += ["--lockstep", "--hold-for-faults"]
        if self.args.duration is not None:
            mocap += ["--duration", str(self.args.duration)]
        if self.world:
            self.spawn("mocap", self.node_argv("mocap", *mocap))
        else:
            self._announce_bridges()
        if not self.args.headless:
            self.spawn("dashboard", self._argv("dashboard", "--fleet", self.fleet, *local, *self.creds("dashboard"),
                                               "--host", self.args.host,
                                               "--port", str(self.args.dashboard_port), "--scenario", self.scenario_path))

    def fault_example(self) -> str:
        """A `formation fault` command for this run, ready to paste into another terminal: this
        installation's `formation`, a link of this fleet dropped for 5 s, its router and the
        operator's credentials."""
        from deploy.hosts import default_command

        edges = self.sc.spec.graph.edges
        what = (f"drop_link --link {edges[0][0]} {edges[0][1]}" if edges else "drop_leader_link") + " --duration 5"
        creds = self.security.credentials["operator"] if self.security is not None else None
        formation = default_command()  # (no `formation` beside this interpreter: this one runs the module)
        prefix = [formation] if formation != "formation" else [sys.executable, "-m", "deploy.cli"]
        return shlex.join([*prefix, "fault", *what.split(), "--scenario", self.scenario_path,
                           "--router", self.endpoint, *(["--credentials", str(creds)] if creds else [])])

    def _announce_bridges(self) -> None:
        """--no-mocap: say where the motion-capture bridge puts its frames and the base drivers
        read their commands, with the credentials they log in with (README, "Towards real robots")."""
        from deploy.security import DRIVER_ROLE

        auth = self.security is not None
        mocap = f", credentials {self.security.credentials['mocap']}" if auth else ""
        print(f"mocap: not started (--no-mocap): the robots wait for frames on {wire.frame_key(self.fleet)} "
              f"through {self.router_for('mocap').client}{mocap}", flush=True)
        driver = f", credentials {self.security.credentials_dir / DRIVER_ROLE.format('<i>')}.json" if auth else ""
        print(f"drivers: robot <i> (0 = leader) reads its commands on {wire.fleet_prefix(self.fleet)}/robot/<i>/cmd"
              f"{driver}", flush=True)
        if getattr(self.args, "overrides", None):  # (given the file, they ran without the --set fields)
            print(f"scenario: {self.scenario_path}, the scenario with the --set fields: give this one to the "
                  "bridge and the drivers", flush=True)

    # -- faults (called by deploy.faults.FaultInjector) ---------------------------------------
    def follower_running(self, robot: int) -> bool:
        """Whether follower ``robot``'s process is running (from any thread: Popen.poll locks)."""
        child = self.child(f"follower-{robot}")
        return child is not None and child.proc is not None and child.proc.poll() is None

    def kill_follower(self, robot: int) -> None:
        child = self.child(f"follower-{robot}")
        if child is None or child.proc is None or child.proc.poll() is not None:
            log.warning("kill: follower %d is not running", robot)
            return
        child.expected_exit = True
        child.proc.send_signal(signal.SIGKILL)
        try:  # reaped before returning, so a restart right after sees it stopped (a SIGKILL takes ms)
            child.proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            log.warning("kill: follower %d (pid %d) has not died 5 s after SIGKILL", robot, child.proc.pid)

    def restart_follower(self, robot: int, links_down: Sequence[int] = (), joining_with: Sequence[int] = (),
                         links_lossy: dict[int, tuple[float, int]] | None = None) -> None:
        """Start follower ``robot`` again, with the links a fault has dropped (``links_down``:
        peers, 0 the leader) down from its start and those a fault makes lossy (``links_lossy``:
        peer -> (loss, seed)) lossy: a new process starts with all its links up and whole;
        ``joining_with``: its neighbours (re)started on the same tick (a lockstep run's hold)."""
        child = self.child(f"follower-{robot}")
        if child is not None and child.proc is not None and child.proc.poll() is None:
            log.warning("restart: follower %d is still running", robot)
            return
        down = [a for peer in links_down for a in ("--link-down", str(peer))]
        down += [a for peer, (loss, seed) in (links_lossy or {}).items() for a in ("--link-loss", f"{peer}:{loss!r}:{seed}")]
        down += [a for peer in joining_with for a in ("--joining-with", str(peer))] if self.args.lockstep else []
        self.spawn(f"follower-{robot}", self.robot_argv("follower", robot) + down)

    def restart_router(self, down_s: float) -> None:
        """SIGKILL the routers shortly (so the fault's start event is out), start new ones down_s
        later. Both happen in the supervising loop: children are only spawned from the main thread,
        as PR_SET_PDEATHSIG fires when the spawning *thread* exits. A run over several hosts
        restarts every host's router (the fault acts on the whole fleet; it used to restart the
        first host's only, while the report named its target `all`)."""
        kill_at = time.monotonic() + 0.2
        self._router_plan = [kill_at, kill_at + down_s]
        self.router_times = {}

    def _router_restart_step(self) -> None:
        if self._router_plan is None:
            return
        now = time.monotonic()
        kill_at, up_at = self._router_plan
        if kill_at is not None and now >= kill_at:
            # stamped before the signal: the recorder can log the clients' tokens gone before wait()
            # returns here, and the fault report looks for them from this time on (they were missed
            # in 1 of 5 runs seen when stamped after, and the report took the end of the run for them)
            self.router_times["killed_wall"] = time.time()
            # (the routers running: one that had ended, of a crash already reported, is not started)
            self._routers_killed = [p for p in self.routers if (r := self.child(p.name)) is not None
                                    and r.proc is not None and r.proc.poll() is None]
            killed = [self.child(p.name) for p in self._routers_killed]
            for router in killed:
                router.expected_exit = True
                router.proc.send_signal(signal.SIGKILL)
            for router in killed:
                try:
                    router.proc.wait(timeout=5.0)
                except subprocess.TimeoutExpired:
                    log.warning("%s (pid %d) has not died 5 s after SIGKILL", router.name, router.proc.pid)
            self._router_plan[0] = None
        elif kill_at is None and now >= up_at:
            self._router_plan = None
            for plan in self._routers_killed:
                self.start_router(plan)
            self.router_times["up_wall"] = time.time()

    def partition(self, robot: int) -> None:
        if self.topology is None:
            log.error("partition needs `formation run --netns`")
            return
        self.topology.partition(process_of(robot))

    def heal(self, robot: int) -> None:
        if self.topology is not None:
            self.topology.heal(process_of(robot))

    def partition_host(self, host: str) -> None:
        """Cut host ``host``'s uplink (its robots still reach its router, which no longer reaches
        the other hosts'): a machine of a lab off the network."""
        if self.topology is None:
            log.error("partition needs `formation run --netns`")
            return
        self.topology.partition(host)

    def heal_host(self, host: str) -> None:
        if self.topology is not None:
            self.topology.heal(host)

    def _heal_partitions(self) -> None:
        """Heal the partitions going on, once the fleet is asked to stop: a follower cut off cannot
        close its zenoh session (it waits on the dead link), and was killed after its grace."""
        if self.topology is None or self.injector is None:
            return
        for robot, host in sorted(self.injector.partitioned_nodes()):
            name = host or process_of(robot)
            try:
                self.topology.heal(name)
            except FormationError as exc:  # (deploy.netns.NetnsError)
                log.warning("could not heal %s for the shutdown: %s", name, exc)

    # exits of a child that the user's own stop explains: Ctrl-C reaches the whole process group,
    # and a child still importing when it comes dies of it before its handler is installed
    USER_STOP_CODES = frozenset({-signal.SIGINT, -signal.SIGTERM, 130})

    def crashed(self) -> list[Child]:
        user_stop = self.stop.signalled is not None
        return [c for c in self.children
                if c.proc is not None and c.proc.poll() is not None and c.proc.returncode != 0 and not c.expected_exit
                and not (user_stop and c.proc.returncode in self.USER_STOP_CODES)]

    def shutdown(self) -> None:
        # the fleet first, then the recorder (it writes its backlog), the router last
        routers = [p.name for p in self.routers]
        # linked routers one at a time, last host first: zenoh 1.10.2 can panic when two linked
        # routers close at the same instant (seen in about 1 run in 6)
        groups = [[c for c in self.children if c.name != "recorder" and c.name not in routers],
                  [c for c in self.children if c.name == "recorder"],
                  *[[c for c in self.children if c.name == name] for name in reversed(routers)]]
        stopped = []
        for group in groups:
            # a node exits in about 0.2 s (measured, also with both cores busy); the grace is for a
            # machine far worse off than that
            wait_s = SHUTDOWN_GRACE_S["recorder" if group and group[0].name == "recorder" else "node"]
            asked = time.monotonic()
            running = [c for c in group if c.proc is not None and c.proc.poll() is None]
            for c in running:
                c.expected_exit = True
                c.proc.send_signal(signal.SIGTERM)
            if group is groups[0]:
                self._heal_partitions()
            deadline = asked + wait_s
            # each one's time is when it was seen to end, all of the group watched at once (waited
            # for in turn, one that ended early was given the time of the slowest before it)
            took: dict[int, float] = {}  # (by place in the group)
            while True:  # (a last look once the grace is over: one that ended then is not killed)
                past = time.monotonic() >= deadline
                for k, c in enumerate(running):
                    if k not in took and c.proc.poll() is not None:
                        took[k] = time.monotonic() - asked
                if len(took) == len(running) or past:
                    break
                time.sleep(0.01)
            for k, c in enumerate(running):
                if k in took:
                    stopped.append(f"{c.name} {took[k]:.2f}")
                    continue
                log.warning("%s (pid %d) still running %.0f s after SIGTERM: killing it", c.name, c.proc.pid, wait_s)
                c.proc.kill()
                c.proc.wait()
                stopped.append(f"{c.name} killed")
        if stopped:
            log.info("stopped (s after SIGTERM): %s", ", ".join(stopped))

    # -- the run ----------------------------------------------------------------------------
    def run(self) -> int:
        print(f"run: {self.run_dir}", flush=True)
        rc = 0
        try:
            if self.netns:  # (main checked that namespaces can be made here)
                from deploy.netns import Topology, cleanup_stale

                cleanup_stale("fm")
                self.topology = Topology(f"fm{os.getpid()}", self.hosts)
            if self.auth:
                self._make_security()
                print(f"credentials: {self.security.credentials_dir}" + (" (mutual TLS)" if self.tls else ""),
                      flush=True)
            else:
                print("formation run: warning: --no-auth: any process that reaches the router may read and "
                      "drive the fleet", file=sys.stderr, flush=True)
            self.start_router()
            if self.stop:  # stopped while the router came up: no fleet to start
                raise RouterStartError("stopped while the router came up")
            for p in self.routers:  # (once they listen: a port taken is one error line, not this first)
                print(f"router: {p.client}" + (f" ({p.host})" if len(self.routers) > 1 else ""), flush=True)
            print(f"fault: {self.fault_example()}", flush=True)
            with open_client([self.endpoint], self.local_credentials("injector")) as session:
                presence = Presence(wire.alive_prefix(self.fleet))
                self._frames = session.declare_subscriber(wire.frame_key(self.fleet),
                                                          zenoh.handlers.RingChannel(Status.FRAME_RING))
                subs = [presence.attach(session), self._frames]
                self.status.presence = presence
                from deploy.faults import FaultInjector

                self.injector = FaultInjector(self, session)
                self.start_fleet()
                try:
                    rc = self._supervise()
                finally:
                    self._sample_status()  # the newest frame, for the last line
                    self.injector.close()
                    for s in subs:
                        s.undeclare()
        except RouterStartError as exc:
            if self.injector is not None:  # a router restarted by a fault failed mid-run: report the run
                print(f"formation run: error: {exc}", file=sys.stderr)
                rc = 1
            else:  # at start-up (its port taken): the user's to fix; no fleet ran, so no end line
                for c in self.children:  # (said once, here; the finally below stops what was started)
                    c.expected_exit = True
                if self.stop.signalled is not None:  # it died of the user's Ctrl-C while starting
                    return 130
                print(f"formation run: error: {exc}", file=sys.stderr)
                return 2
        except RuntimeError as exc:
            print(f"formation run: error: {exc}", file=sys.stderr)
            rc = 1
        finally:
            self.shutdown()
            if self.topology is not None:
                self.topology.close()
        crashed = self.crashed()
        if crashed:
            for c in crashed:
                why = last_error(c.log_path)
                print(f"formation run: {c.name} (pid {c.pid}) exited with {c.proc.returncode}"
                      f"{'' if why is None else ': ' + why}; log: {c.log_path}", file=sys.stderr)
            rc = rc or 1
        stats = self._mocap_stats()
        print(self.end_line(stats), flush=True)
        self._late_commands_note(stats)
        if self.record_path is not None and Path(self.record_path).exists():
            print(f"recording: {self.record_path}", flush=True)
        injected = self.injector.requested if self.injector is not None else 0
        if self.args.faults or self.sc.spec.faults or (injected and self.record_path is not None):
            self._fault_report()
        elif injected:
            print(f"formation run: {injected} fault(s) injected by `formation fault`; for a fault report, run with "
                  "--faults or --record FILE (at the run's end, as a plan's faults are reported)", flush=True)
            if note := going_on_note(self.injector.actions):
                print(note, flush=True)
        if self.injector is not None and (note := not_started_note(self.injector.actions, self.status.t)):
            print(note, flush=True)
        return rc

    HOLD_SETTLE_S = 0.2  # wall seconds between injecting a held fault and releasing the world
    RELEASE_RETRY_S = 0.5  # wall seconds after which a release the world does not show is sent again
    HOLD_TOKENS_WAIT_S = 10.0  # wall seconds a hold waits for the followers' tokens to agree with their processes

    def _tokens_disagree(self) -> list[int]:
        """The followers whose liveliness token does not (yet) show what their process does: a
        restarted one not up, a killed one not gone (a partitioned follower aside: its token goes
        with the lease)."""
        alive = self.status.alive
        cut = self.injector.partitioned()
        return [r for r in range(1, self.sc.n_followers + 1)
                if r not in cut and self.follower_running(r) != (str(r) in alive)]

    def _release_hold(self) -> None:
        """Release the world's hold for the fault plan (a lockstep run): the fault due at the held
        tick has just been started or ended by ``injector.poll`` (status.t is that tick's time).
        Once every follower's token shows what its process does (a restarted process takes 0.3-0.6
        s to start: the tick it joined on was the machine's), its control messages and the tokens
        get HOLD_SETTLE_S to reach the robots and the world before the tick runs."""
        hold = self.status.hold
        if hold < 0:
            return
        now = time.monotonic()
        if self._hold_seen is None or self._hold_seen[0] != hold:
            self._hold_seen = (hold, now)
        if hold == self._released:
            # the world still shows it: the release was lost (a router restarted by this very
            # fault was down when it went, and the world held for ever); again, until it is seen
            if now - self._release_at[1] >= self.RELEASE_RETRY_S:  # type: ignore[index]
                self._release_at = (hold, now)
                self.injector.world_control("release", hold)
                log.info("released hold %d again at t = %.3f s", hold, self.status.t)
            return
        if self.injector.awaits_world_at(self.status.t):
            return  # (a request for this tick, taken into this hold: started first, then released)
        if self._release_at is not None and self._release_at[0] == hold and self._settled_after != (
                hold, self.injector.carried_out):
            self._release_at = None  # a fault started or ended in this hold since: its settling begins again
        if self._release_at is None or self._release_at[0] != hold:
            self._settled_after = (hold, self.injector.carried_out)
            waiting = self._tokens_disagree()
            if waiting and now - self._hold_seen[1] < self.HOLD_TOKENS_WAIT_S:
                return
            if waiting:
                log.warning("hold %d: the tokens of followers %s still disagree with their processes after %.0f s: "
                            "released", hold, waiting, self.HOLD_TOKENS_WAIT_S)
            self._release_at = (hold, now + self.HOLD_SETTLE_S)
            return
        if now >= self._release_at[1]:
            self.injector.world_control("release", hold)
            self._released = hold
            self._release_at = (hold, now)  # (when it went)
            log.info("released hold %d at t = %.3f s", hold, self.status.t)

    def _sample_status(self) -> None:
        """The newest frame into the status, if one came since the last look."""
        if self._frames is not None:
            self.status.sample(self._frames, self._frame_inbox)
        with self.status.lock:
            back, self.status.went_back = self.status.went_back, None
        if back is not None:  # (on a terminal, below the status line)
            print(self.line_break() + f"note: the frames' time went back from {back[0]:.2f} s to {back[1]:.2f} s (a world reset, or "
                  f"a bridge started again): the run's clock starts over, and --duration and the fault plan count "
                  f"on it", flush=True)

    def _mocap_stats(self) -> dict | None:
        """The mocap's statistics of this run (written as it stopped), or None."""
        try:
            return json.loads((self.run_dir / MOCAP_STATS).read_text())
        except (OSError, ValueError):
            return None

    def end_line(self, stats: dict | None) -> str:
        """The run's last line: where it ended (the newest frame seen), and its final E, closest
        approach, collisions and frames as the mocap counted them (every frame, true poses, as
        `formation sim` does; ``stats``), or as the sampled frames saw them (measured poses) when
        the mocap wrote no statistics."""
        st = self.status
        try:
            closest, collisions, frames = stats["min_distance_m"], int(stats["collision_frames"]), int(stats["ticks"])
            closest = math.inf if closest is None else float(closest)
            source = ""
        except (ValueError, KeyError, TypeError):  # (None: no statistics)
            closest, collisions, frames = st.min_distance_run, st.collisions, st.frames
            source = (" (of the frames sampled: the mocap wrote no statistics)" if self.world
                      else " (of the frames sampled)")
        if frames == 0 and st.frames == 0:  # (t, E and distances of no frame read "0.00 s, nan, inf m")
            return ("end: no frame came" + ("" if self.world else f" (--no-mocap: no bridge published on "
                                           f"{wire.frame_key(self.sc.spec.fleet)}, with this run's credentials?)"))
        final_e = stats.get("final_E") if isinstance(stats, dict) else None  # (under pose noise the frames' E
        if isinstance(final_e, bool) or not isinstance(final_e, (int, float)):  # is another: 0.0769 for 0.0753)
            final_e = st.E
        return (f"end: t = {st.t:.2f} s, E = {final_e:.4g}, min distance {closest:.3f} m (r = {st.r}), "
                f"collisions {collisions} ticks, frames {frames}{source}")

    LATE_NOTE_RATIO = 0.05  # late commands above this share of ticks get a line at the end

    def _late_commands_note(self, stats: dict | None) -> None:
        """Say so when many commands reached the world after the next frame (a busy machine, or a
        --speed the processes cannot keep): such a run differs from `formation sim` / --lockstep."""
        if self.args.lockstep:
            return
        try:
            late = float(stats["all"]["missed_ratio"])
        except (ValueError, KeyError, TypeError):
            return
        try:  # (a mocap of before the count: none)
            still = {int(r): float(s["stopped_ratio"]) for r, s in stats["robots"].items()}
        except (ValueError, KeyError, TypeError, AttributeError):
            still = {}
        if late > self.LATE_NOTE_RATIO:
            print(f"note: {100 * late:.0f} % of commands reached the world after the next frame (mocap-stats.json): "
                  f"the run differs from `formation sim` / --lockstep by that delay; a lower --speed, a lower --rate "
                  f"(fewer, longer steps: `formation sim --dt` of its period to compare with) or a quieter machine "
                  f"gets closer", flush=True)
        if still and max(still.values()) > self.LATE_NOTE_RATIO:  # late beyond the world's patience: no motion
            worst = max(still, key=lambda r: (still[r], -r))
            who = "the leader" if worst == 0 else f"follower {worst}"
            print(f"note: with no command from the last {stats.get('cmd_timeout_frames', 3)} frames the "
                  f"robots stood still in {100 * sum(still.values()) / len(still):.0f} % of their steps ({who} in "
                  f"{100 * still[worst]:.0f} %): their motion is not the scenario's; a lower --speed or --rate gets "
                  "closer", flush=True)

    def _fault_report(self) -> None:
        from deploy.faults import format_report
        from mocap_sim.recording import RecordingError, run_from_recording

        try:
            run = run_from_recording(self.record_path)
        except (OSError, RecordingError) as exc:
            print(f"formation run: no fault report: {exc}", file=sys.stderr)
            return
        rows = run.metrics.get("faults", [])
        from mocap_sim.report import strict_json

        (self.run_dir / FAULT_REPORT).write_text(  # (NaN, e.g. E at 5 s before a late tracker's first pose: null)
            json.dumps(strict_json({"faults": rows, "metrics": run.metrics}), indent=2, allow_nan=False))
        print("fault report:")
        # (--faults and no fault: it printed a table's header alone)
        print(format_report(rows) if rows else "no fault was injected in this run")
        closest = run.metrics["min_distance_m"]
        pair = ""
        if "closest_pair" in run.metrics:
            of_run = (f" of run {run.metrics['closest_run']} of {run.metrics['runs']}"
                      if "closest_run" in run.metrics else "")  # world resets: t repeats
            pair = f" ({run.metrics['closest_pair']} at t = {run.metrics['closest_at_s']:g} s{of_run})"
        print(f"collisions {run.metrics['collisions']}, min distance "
              f"{'-' if closest is None else format(closest, '.3f')} m{pair}, "
              f"stale commands applied {run.metrics.get('stale_command_ticks')}", flush=True)

    def _announce_dashboard(self, tty: bool) -> None:
        """Print the dashboard's address once it serves (it takes the next free port when the one
        asked for is busy, and says which in its log)."""
        child = self.child("dashboard")
        if child is None or (self._dashboard_shown and not self._dashboard_also):
            return
        try:  # only what the log gained since the last look (this runs 20 times a second)
            with child.log_path.open("rb") as f:
                f.seek(self._dashboard_log_at)
                chunk = f.read()
        except OSError:
            return
        complete = chunk[:chunk.rfind(b"\n") + 1]  # whole lines only; the rest is read next time
        self._dashboard_log_at += len(complete)
        for line in complete.decode(errors="replace").splitlines():
            if self._dashboard_also and line.startswith("dashboard also serves on"):  # (its other addresses)
                print(line, flush=True)
                self._dashboard_also = False
                return
            if line.startswith("dashboard: http") and not self._dashboard_shown:
                self._dashboard_shown = True
                from dashboard.urls import wildcard

                self._dashboard_also = wildcard(self.args.host) is not None  # its next line names the addresses
                url = line.split()[1]  # (the dashboard's own "(port P was busy)" is said again below)
                busy = "" if url.endswith(f":{self.args.dashboard_port}") else \
                    f" (port {self.args.dashboard_port} was busy)"
                print(("\n" if tty else "") + f"dashboard: {url}{busy}", flush=True)
                if not is_loopback(self.args.host):  # (as the dashboard says in its log)
                    port = url.rsplit(":", 1)[1]
                    print(f"note: the dashboard's page has no login: anyone who reaches port {port} of this machine "
                          "can use its controls (drop links, change the formation, pause the world)", flush=True)

    def _supervise(self) -> int:
        tty = sys.stdout.isatty()
        try:
            return self._supervise_loop(tty)
        finally:
            if tty and self._status_drawn:  # end the status line, whichever way the run ended
                sys.stdout.write("\n")
                sys.stdout.flush()

    _status_drawn = False  # a status line is on the terminal, without its newline

    def line_break(self) -> str:
        """What a line printed mid-run starts with: a newline when a terminal's status line
        (drawn with \\r, no newline) is on it, so that the line goes below it."""
        return "\n" if self._status_drawn and sys.stdout.isatty() else ""

    FIRST_STAMP_WARN_S = 2.0  # --no-mocap: a first frame stamped later than this gets a warning

    _first_stamp_checked = False
    _frames_stopped_said = False

    def _check_first_stamp(self) -> None:
        """--no-mocap: say so once when the bridge's first frame is stamped well after 0 (a bridge
        that was already running, or one stamping its tracker's clock): --duration, the fault plan
        and the leader's reference all count on the stamps."""
        if self._first_stamp_checked or self.status.frames == 0:
            return
        self._first_stamp_checked = True
        if self.status.t > self.FIRST_STAMP_WARN_S:
            print(f"formation run: warning: the first frame is stamped t = {self.status.t:.2f} s: --duration, the "
                  f"fault plan and the leader's reference count on the frames' stamps, which a bridge starts at 0 "
                  f"when the robots start", file=sys.stderr, flush=True)

    FRAMES_STOPPED_SAY_S = 10.0  # --no-mocap --duration: wall s without a frame before the note below

    def _check_frames_stopped(self) -> None:
        """--no-mocap with --duration: say once, when frames stop for FRAMES_STOPPED_SAY_S before the
        run's end, that it waits for them (a lab script waiting on the launcher hung while its
        tracker had ended, the status line saying only "no frames for N s")."""
        if self.args.duration is None or self._frames_stopped_said or self.status.frames == 0:
            return
        with self.status.lock:
            quiet, t = time.monotonic() - self.status.frame_at, self.status.t
        if quiet > self.FRAMES_STOPPED_SAY_S and t < self.args.duration:
            self._frames_stopped_said = True
            why = ("the bridge is up: has the tracker's program gone quiet?" if "mocap" in self.status.alive else
                   "the bridge's token is gone: it ended, or lost its router")
            print(self.line_break() + f"note: no frame for {quiet:.0f} s at t = {t:.2f} s of --duration {self.args.duration:g}: the run "
                  f"ends when a frame's stamp reaches it, so it waits for the bridge's frames ({why}); Ctrl-C ends it",
                  flush=True)

    def _status_line(self, n_robots: int) -> str:
        # (robots alive 0/4 and no word why: a status line fell in a router restart)
        return self.status.line(n_robots, "router restarting (a fault)" if self.injector.going_on("restart_router")
                                else "")

    def _supervise_loop(self, tty: bool) -> int:
        last_line = 0.0
        n_robots = self.sc.n_followers + 1
        while not self.stop.wait(0.05):
            self._sample_status()
            self.injector.poll()
            self._release_hold()
            self._router_restart_step()
            mocap = self.child("mocap")
            if mocap is not None and mocap.proc.poll() is not None:
                self._announce_dashboard(tty)  # a short run can end before the loop's next look
                if mocap.proc.returncode == 0 and self.args.duration is not None:
                    return 0
                return 1
            if not self.world:
                self._check_first_stamp()
                self._check_frames_stopped()
                if self.args.duration is not None and self.status.t >= self.args.duration:
                    self._announce_dashboard(tty)  # (as above)
                    return 0  # (--no-mocap: no world to end the run; the frames' stamps are the run's time)
            if self.crashed():
                return 1
            self._announce_dashboard(tty)
            now = time.monotonic()
            if tty and now - last_line > 0.2:
                last_line = now
                # (erase to the end of the line: a shorter line left the tail of the last, as the
                # router note's when its fault ended)
                sys.stdout.write("\r" + self._status_line(n_robots) + "\x1b[K")
                sys.stdout.flush()
                self._status_drawn = True
            elif not tty and now - last_line > 5.0:
                last_line = now
                print(self._status_line(n_robots), flush=True)
        return 0


def add_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--headless", action="store_true", help="no dashboard")
    p.add_argument("--speed", type=bounded_float(1e-3, 1e3), metavar="K",
                   help="run K times faster than real time (1e-3 to 1e3; default 1); with --lockstep, at most K "
                        "times (default: as fast as the robots answer)")
    p.add_argument("--rate", type=bounded_float(0.1, 1e4), metavar="HZ",
                   help="mocap frames per simulated second (default: the scenario's [mocap] rate_hz); the "
                        "robots step at the frames' period")
    p.add_argument("--lockstep", action="store_true", help="deterministic: the world waits for every command")
    p.add_argument("--duration", type=bounded_float(1e-4, 1e6), metavar="S",
                   help="simulated seconds, then stop (default: until Ctrl-C)")
    p.add_argument("--record", metavar="FILE", help="record every message to this .mcap file")
    p.add_argument("--port", type=port_number, default=7447, help="router port on 127.0.0.1 (default 7447)")
    p.add_argument("--dashboard-port", type=port_number, default=None, help=f"dashboard port (default {DASHBOARD_PORT})")
    p.add_argument("--host", type=bind_address, default=None,
                   help=f"dashboard bind address, an IP address (default {DASHBOARD_HOST})")
    add_set_option(p)  # (the processes then read RUN_DIR/scenario.toml)
    p.add_argument("--run-dir", type=output_dir, help="directory for logs and run files (default runs/<scenario>-<time>-<pid>)")
    p.add_argument("--tls", action="store_true", help="TLS with mutual authentication (a CA and certificates per run)")
    p.add_argument("--no-auth", action="store_true", help="no authentication and no ACL (debugging only)")
    p.add_argument("--netns", action="store_true",
                   help="every robot and the mocap in its own network namespace, one per host namespace router "
                        "(root, iproute2, iptables)")
    p.add_argument("--faults", action="store_true",
                   help="print a fault report at the end (implied when the scenario has [[faults]])")
    p.add_argument("--no-mocap", action="store_true",
                   help="start no simulated world: the frames come from your motion-capture bridge (or a "
                        "`formation mocap` started apart), and the robots' commands go to their base drivers")


def default_speed(args: argparse.Namespace) -> None:
    """``args.speed`` 1 when not given, and ``args.paced``: whether the world keeps to it. A real-time
    world always does; a lockstep one (which waits for every command) only when --speed is given,
    as at most K times real time, to watch a deterministic run; without it, as fast as the robots
    answer."""
    args.paced = not args.lockstep or args.speed is not None
    if args.speed is None:
        args.speed = 1.0


def main(args: argparse.Namespace) -> int:
    from deploy.scenario import load_scenario

    scenario = load_scenario(args.scenario, args.overrides)
    if args.tls and args.no_auth:
        raise FormationError("--tls needs authentication: it cannot go with --no-auth")
    if args.no_mocap:  # the world's own options: a bridge (or a world started apart) sets them
        given = [name for name, on in (("--speed", args.speed is not None), ("--rate", args.rate is not None),
                                       ("--lockstep", args.lockstep), ("--netns", args.netns)) if on]
        if given:
            raise FormationError(f"--no-mocap: {', '.join(given)} {'belongs' if len(given) == 1 else 'belong'} to the "
                                 f"world, which this run does not start (a bridge runs in real time at its own rate)")
    default_speed(args)
    last_port = args.port + (0 if args.netns else len(scenario.spec.deploy.hosts) - 1)  # (netns: one port each)
    if last_port > 65535:
        raise FormationError(f"--port {args.port}: {len(scenario.spec.deploy.hosts)} routers need ports up to {last_port}")
    if args.duration is not None:  # at least one frame, and the leader's reference fine over it all
        scenario.check_run(args.duration, frame_period(args, scenario), step_from="--rate" if args.rate else None)
    else:  # until Ctrl-C: the reference at the ticks of the file's duration (later ones: the leader's own check)
        scenario.check_ticks(scenario.spec.duration_s, frame_period(args, scenario))
    if args.record is not None:
        check_new_recording(args.record, f"--record {args.record}")
    if args.headless and (given := [o for o, v in (("--host", args.host), ("--dashboard-port", args.dashboard_port))
                                    if v is not None]):
        print(f"formation run: warning: --headless starts no dashboard: {' and '.join(given)} "
              f"{'is' if len(given) == 1 else 'are'} not used", file=sys.stderr)
    if not args.headless and (problem := bind_problem(host := args.host or DASHBOARD_HOST)) is not None:
        raise FormationError(f"--host {host}: the dashboard cannot serve on it: {problem}")
    scenario.check_plan()
    check_plan_supported(args, scenario)  # (before anything is made, and the warnings of a plan that will not run)
    if args.netns:  # a precondition: one line and exit 2 before anything is made (root, ip, iptables)
        from deploy.netns import netns_available

        if (reason := netns_available()) is not None:
            raise FormationError(f"--netns: {reason}")
    dt = frame_period(args, scenario)
    for line in scenario.start_warnings(dt=dt, duration=args.duration):
        print(f"formation run: warning: {line}", file=sys.stderr)
    if args.duration is not None and (late := late_faults(scenario, args.duration, dt, args.lockstep)):
        print(f"formation run: warning: {scenario.source}: {late}", file=sys.stderr)  # (as the lines around it)
    launcher = Launcher(args, scenario)  # (it refuses a run directory it cannot make: before the lines below)
    if args.no_mocap and (line := scenario.unsaturated_warning()) is not None:
        print(f"formation run: warning: {line}", file=sys.stderr)
    not_run = late_fault_indices(scenario, args.duration, dt, args.lockstep) if args.duration is not None else []
    for line in scenario.plan_cut_off_warnings(not_run=not_run):  # (of the faults the run meets)
        print(f"formation run: warning: {line}", file=sys.stderr)
    return launcher.run()


def check_plan_supported(args: argparse.Namespace, scenario) -> None:
    """Refuse a plan's fault that this run cannot inject (a partition without --netns, a blind
    without the simulated world), in one line."""
    from deploy.faults import unsupported

    world = not getattr(args, "no_mocap", False)
    for k, f in enumerate(scenario.spec.faults):
        if (problem := unsupported(f.kind, netns=bool(getattr(args, "netns", False)), world=world)) is not None:
            raise FormationError(f"{args.scenario}: $.faults[{k}]: {problem}")


def frame_period(args: argparse.Namespace, scenario) -> float:
    """The world's frame period of a run: ``--rate``'s, else the scenario's."""
    return 1.0 / (args.rate or scenario.spec.mocap.rate_hz)
