"""Fault requests naming a robot or link the fleet does not have are refused (they used to end
the run: a restart of follower 99 spawned a process that died at once)."""

import json
import subprocess
import sys
import threading

import pytest

from deploy.scenario import load_scenario


@pytest.fixture(scope="module")
def chain(scenarios_dir):
    return load_scenario(scenarios_dir / "paper-formation.toml")  # leader -> 1, 1-2, 2-3


@pytest.mark.parametrize("kind,robot,peer", [
    ("kill", 2, -1), ("restart", 3, -1), ("partition", 1, -1), ("partition", 0, -1), ("heal", -1, -1),
    ("heal", 0, -1), ("heal", 3, -1), ("blind", 0, -1),
    ("drop_link", 1, 2), ("drop_link", 3, 2), ("restore_link", 1, 2), ("restore_link", -1, -1),
    ("drop_leader_link", -1, -1), ("drop_leader_link", 1, -1), ("restore_leader_link", 1, -1),
    ("restart_router", -1, -1), ("garbage", -1, -1),
])
def test_targets_the_fleet_has_are_accepted(chain, kind, robot, peer):
    assert chain.fault_target_problem(kind, robot, peer) is None


@pytest.mark.parametrize("kind,robot,peer", [
    ("kill", 0, -1), ("kill", 99, -1), ("restart", -1, -1), ("partition", 4, -1), ("blind", 7, -1),
    ("drop_link", 1, 3), ("drop_link", 1, 1), ("drop_link", -1, -1), ("restore_link", 9, 2),
    ("drop_leader_link", 2, -1), ("restore_leader_link", 5, -1), ("heal", 4, -1), ("partition", -1, -1),
])
def test_targets_it_does_not_have_are_refused_with_a_reason(chain, kind, robot, peer):
    problem = chain.fault_target_problem(kind, robot, peer)
    assert problem is not None and kind in problem


def test_a_partition_takes_the_leader_and_says_so_when_refused(chain):
    assert chain.fault_target_problem("partition", 4, -1) == "partition needs a robot id in 0..3 (0: the leader), got 4"
    assert chain.fault_target_problem("kill", 0, -1) == "kill needs a follower id in 1..3, got 0"  # (its robot would stay)


def test_a_leader_link_fault_of_an_unpinned_follower_names_the_pinned_ones(chain, scenarios_dir):
    # it said "needs a pinned follower or -1", where the other refusals name the ids they take
    assert chain.fault_target_problem("drop_leader_link", 2, -1) == (
        "drop_leader_link needs a pinned follower (1) or -1 (every pinned one), got 2")
    from deploy.overrides import set_arg

    two = load_scenario(scenarios_dir / "paper-formation.toml", [set_arg("graph.pinned=[1, 3]")])
    assert two.fault_target_problem("lossy_leader_link", 2, -1).startswith("lossy_leader_link needs a pinned follower "
                                                                           "(1, 3) or -1")


def test_the_cli_refuses_before_sending(scenarios_dir):
    r = subprocess.run([sys.executable, "-m", "deploy.cli", "fault", "restart", "--robot", "99", "--scenario",
                        str(scenarios_dir / "paper-formation.toml"), "--router", "tcp/127.0.0.1:9"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip().endswith("restart needs a follower id in 1..3, got 99")
    assert r.stderr.count("\n") == 1
    for argv, said in ((["kill", "--host", "h1"], "--host is for partition and heal, not kill"),
                       (["partition", "--host", "h1", "--robot", "2"], "--host names the target: leave --robot and "
                                                                          "--link out"),
                       (["partition", "--host", "H 1"], "--host: 'H 1' is not a host name (1 to 8 lowercase letters "
                                                        "or digits, starting with a letter)"),
                       (["partition"], "partition needs --robot (or --host)"),
                       (["partition", "--host", "h1", "--scenario", str(scenarios_dir / "paper-formation.toml")],
                        "partition of a host needs a fleet over several hosts")):
        r = subprocess.run([sys.executable, "-m", "deploy.cli", "fault", *argv, "--router", "tcp/127.0.0.1:9"],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and said in r.stderr and r.stderr.count("\n") == 1, (argv, r.stderr)


class _Pub:
    def __init__(self):
        self.sent = []

    def put(self, data):
        self.sent.append(data)

    def undeclare(self):
        pass


class _Session:
    def __init__(self):
        self.pub = _Pub()
        self.puts = []  # (key, payload) of session.put: control messages

    def put(self, key, data):
        self.puts.append((key, data))

    def declare_publisher(self, key):
        return self.pub

    def declare_subscriber(self, key, callback):
        return _Pub()


class _Sample:
    def __init__(self, key, payload):
        self.key_expr, self._payload = key, payload

    @property
    def payload(self):
        return self

    def to_bytes(self):
        return self._payload


class _FleetOfThree:
    """A launcher of paper-formation's 3 followers for the injector, which kills and restarts
    them in a dict and records the calls."""

    fleet, netns, world = "default", False, True
    last_frame_t, last_frame_met = None, False  # (until Ctrl-C)

    def __init__(self, sc):
        self.sc = sc
        self.status = type("S", (), {"lock": threading.Lock(), "holds": (), "holds_late": (), "t": 0.0, "frames": 1})()
        self.running = {1: True, 2: True, 3: True}
        self.calls = []
        self.joining_with = {}  # robot -> the neighbours its last restart was told restart with it
        self.restarted_with = {}  # robot -> (links down, lossy links) its last restart started it with
        self.fail_restart = False

    def follower_running(self, i):
        return self.running[i]

    def kill_follower(self, i):
        self.calls.append(("kill", i, self.running[i]))
        self.running[i] = False

    def restart_follower(self, i, links_down=(), joining_with=(), links_lossy=None):
        self.calls.append(("restart", i, self.running[i]))
        self.joining_with[i] = list(joining_with)
        self.restarted_with[i] = (list(links_down), dict(links_lossy or {}))
        if self.fail_restart:
            raise OSError("cannot spawn")
        self.running[i] = True


def _events(session):
    import msgspec

    from agents import wire

    return [(e.fault, e.kind, e.phase) for e in (msgspec.msgpack.Decoder(wire.FaultEvent).decode(b)
                                                 for b in session.pub.sent)]


def test_a_kill_of_a_stopped_follower_or_a_restart_of_a_running_one_is_refused(chain):
    """Both used to be answered "started" while the launcher only logged that it could not."""
    import msgspec

    from agents import wire
    from deploy.faults import FaultInjector, detail_of

    class Launcher:
        fleet, sc, netns, world = "default", chain, False, True
        last_frame_t, last_frame_met = None, False
        status = type("S", (), {"lock": threading.Lock(), "holds": (), "holds_late": (), "t": 1.0, "frames": 1})()
        running = {1: True, 2: False, 3: True}

        def follower_running(self, i):
            return self.running[i]

    session = _Session()
    inj = FaultInjector(Launcher(), session)
    key = wire.ctl_launcher_key("default")
    for kind, robot in (("kill", 2), ("restart", 1), ("kill", 1), ("restart", 2)):
        inj._on_request(_Sample(key, wire.encode(wire.FaultRequest(version=wire.PROTOCOL_VERSION, kind=kind, robot=robot))))
    events = [msgspec.msgpack.Decoder(wire.FaultEvent).decode(b) for b in session.pub.sent]
    assert [(e.kind, e.robot, e.phase, detail_of(e)["reason"]) for e in events] == [
        ("kill", 2, "refused", "follower 2 is not running"), ("restart", 1, "refused", "follower 1 is already running")]
    assert [(a.kind, a.robot) for a in inj.actions] == [("kill", 1), ("restart", 2)]  # the two it can do


def test_a_fault_event_detail_that_is_not_a_json_object_reads_as_empty():
    from deploy.faults import detail_of

    assert detail_of({"detail": "not json{"}) == {} and detail_of({"detail": "[1, 2]"}) == {}
    assert detail_of({"detail": ""}) == {} and detail_of({"detail": '{"reason": "x"}'}) == {"reason": "x"}


def test_requests_are_checked_against_the_kills_and_restarts_already_due(chain):
    """A request is carried out by the launcher's loop (poll) a little after it arrives: two
    quick kills of one follower used to both pass the running check and be answered "started"."""
    import msgspec

    from agents import wire
    from deploy.faults import FaultInjector, detail_of

    launcher, session = _FleetOfThree(chain), _Session()
    launcher.status.t = 1.0
    inj = FaultInjector(launcher, session)
    key = wire.ctl_launcher_key("default")

    def request(kind, robot):
        inj._on_request(_Sample(key, wire.encode(wire.FaultRequest(version=wire.PROTOCOL_VERSION, kind=kind, robot=robot))))

    for kind, robot in (("kill", 1), ("kill", 1), ("restart", 1), ("restart", 1), ("kill", 2)):
        request(kind, robot)
    inj.poll()
    request("kill", 1)  # after the poll: the restart has run, follower 1 is up again
    request("restart", 2)
    inj.poll()
    events = [msgspec.msgpack.Decoder(wire.FaultEvent).decode(b) for b in session.pub.sent]
    refused = [(e.kind, e.robot, detail_of(e)["reason"]) for e in events if e.phase == "refused"]
    assert refused == [("kill", 1, "follower 1 is not running once the kill already due has started"),
                       ("restart", 1, "follower 1 is already running once the restart already due has started")]
    assert [(e.kind, e.robot) for e in events if e.phase == "start"] == [
        ("kill", 1), ("restart", 1), ("kill", 2), ("kill", 1), ("restart", 2)]
    # every kill found its follower running and every restart found it stopped
    assert launcher.calls == [("kill", 1, True), ("restart", 1, False), ("kill", 2, True), ("kill", 1, True),
                              ("restart", 2, False)]


def test_the_end_of_a_timed_kill_counts_as_a_restart_due_and_a_closed_injector_answers_nothing(chain):
    import msgspec

    from agents import wire
    from deploy.faults import Action, FaultInjector, detail_of

    class Launcher:
        fleet, sc, netns, world = "default", chain, False, True
        last_frame_t, last_frame_met = None, False
        status = type("S", (), {"lock": threading.Lock(), "holds": (), "holds_late": (), "t": 1.0, "frames": 1})()

        def __init__(self):
            self.running = {1: True, 2: True, 3: True}

        def follower_running(self, i):
            return self.running[i]

        def kill_follower(self, i):
            self.running[i] = False

        def restart_follower(self, i, links_down=(), joining_with=(), links_lossy=None):
            assert not self.running[i], "restarted a running follower"
            self.running[i] = True

    launcher, session = Launcher(), _Session()
    inj = FaultInjector(launcher, session)
    inj.actions.append(Action(0, "kill", 1.0, 2.0, robot=1))  # as a plan's timed kill
    key = wire.ctl_launcher_key("default")

    def request(kind, robot):
        inj._on_request(_Sample(key, wire.encode(wire.FaultRequest(version=wire.PROTOCOL_VERSION, kind=kind, robot=robot))))

    inj.poll()
    assert launcher.running[1] is False
    launcher.status.t = 3.0  # the kill's end (a restart) is due, poll has not run yet
    request("restart", 1)
    inj.poll()
    events = [msgspec.msgpack.Decoder(wire.FaultEvent).decode(b) for b in session.pub.sent]
    assert [(e.kind, e.phase) for e in events] == [("kill", "start"), ("restart", "refused"), ("kill", "end")]
    assert detail_of(events[1])["reason"] == "follower 1 is already running once the restart already due has started"
    inj.close()
    request("kill", 1)  # delivered by zenoh after close(): neither carried out nor answered
    assert len(session.pub.sent) == 3 and len(inj.actions) == 1
    inj._refuse(wire.FaultRequest(version=wire.PROTOCOL_VERSION, kind="kill", robot=1), "late")
    assert len(session.pub.sent) == 3


def test_a_mocap_dropout_is_refused_when_the_launcher_started_no_world(chain):
    """`run --no-mocap`: the frames come from a bridge, which makes no dropout; the request is
    answered "refused" with the reason, not "started" and then never seen."""
    import msgspec

    from agents import wire
    from deploy.faults import FaultInjector, detail_of

    class Launcher:
        fleet, sc, netns, world = "default", chain, False, False
        last_frame_t, last_frame_met = None, False
        status = type("S", (), {"lock": threading.Lock(), "holds": (), "holds_late": (), "t": 1.0, "frames": 1})()

    session = _Session()
    inj = FaultInjector(Launcher(), session)
    inj._on_request(_Sample(wire.ctl_launcher_key("default"), wire.encode(wire.FaultRequest(
        version=wire.PROTOCOL_VERSION, kind="blind", robot=2, duration=1.0))))
    (event,) = [msgspec.msgpack.Decoder(wire.FaultEvent).decode(b) for b in session.pub.sent]
    assert (event.kind, event.phase) == ("blind", "refused")
    assert detail_of(event)["reason"].startswith("blind needs the simulated world")
    assert inj.actions == []


@pytest.mark.parametrize("world", [True, False])
def test_a_router_restart_ends_when_the_robots_and_the_world_are_back(chain, world):
    """The fault ends once every token is back: the robots' and the simulated world's. Under
    `run --no-mocap` the robots' suffice: a lab's own bridge need hold no token (it waited 10 s for a
    token that never comes, and the report lost the fault's times)."""
    import time

    import msgspec

    from agents import wire
    from deploy.faults import FaultInjector, detail_of

    class Launcher:
        fleet, sc, netns = "default", chain, False
        status = type("S", (), {"lock": threading.Lock(), "holds": (), "holds_late": (), "t": 1.0, "frames": 1, "alive": {"0", "1", "2", "3"}})()

        def __init__(self):
            self.world = world
            self.router_times = {}
            self.args = type("A", (), {"speed": 1.0})()

        def restart_router(self, down_s):
            self.router_times = {"killed_wall": time.time(), "up_wall": time.time()}

        def follower_running(self, i):
            return True

    launcher, session = Launcher(), _Session()
    inj = FaultInjector(launcher, session)
    inj._on_request(_Sample(wire.ctl_launcher_key("default"), wire.encode(wire.FaultRequest(
        version=wire.PROTOCOL_VERSION, kind="restart_router", duration=1.0))))
    inj.poll()  # started, and the router is back at once (the stub)
    inj.poll()
    events = [msgspec.msgpack.Decoder(wire.FaultEvent).decode(b) for b in session.pub.sent]
    assert [e.phase for e in events] == ["start"] + ([] if world else ["end"])
    if not world:
        assert detail_of(events[-1])["all_back_wall"] is not None
    launcher.status.alive = {"0", "1", "2", "3", "mocap"}
    inj.poll()
    events = [msgspec.msgpack.Decoder(wire.FaultEvent).decode(b) for b in session.pub.sent]
    assert [e.phase for e in events] == ["start", "end"]


def test_a_restart_is_done_once_started_and_ends_the_kill_for_good_before_it(chain):
    """A kill for good (duration 0) ends when a restart of its follower starts, and the restart
    itself ends at once: both rows of the fault report read "running" to the end of the run, with
    the max E of all of it, before (user-journey review)."""
    from deploy.faults import Action, FaultInjector

    launcher, session = _FleetOfThree(chain), _Session()
    inj = FaultInjector(launcher, session)
    inj.actions += [Action(0, "kill", 3.0, 0.0, robot=2), Action(1, "kill", 4.0, 0.0, robot=3),
                    Action(2, "restart", 6.0, 0.0, robot=2)]
    for t in (3.0, 4.0, 6.0, 8.0):
        launcher.status.t = t
        inj.poll()
    assert _events(session) == [(0, "kill", "start"), (1, "kill", "start"), (2, "restart", "start"),
                                (0, "kill", "end"), (2, "restart", "end")]  # follower 3's kill goes on
    assert launcher.running == {1: True, 2: True, 3: False}


def test_one_look_takes_what_is_due_in_the_order_it_was_planned(chain):
    """A plan's kill from 7 s to 9 s and a kill for good at 9.02 s, both found due by one look at
    t = 9.05 (the launcher looks 20 times a wall second): the first kill's end (a restart) comes
    first, as the plan was checked; the end of a plan's fault is timed from its `at`."""
    from deploy.faults import Action, FaultInjector

    launcher, session = _FleetOfThree(chain), _Session()
    inj = FaultInjector(launcher, session)
    inj.actions += [Action(0, "kill", 7.0, 2.0, robot=2, planned=True), Action(1, "kill", 9.02, 0.0, robot=2, planned=True)]
    launcher.status.t = 7.04  # the first kill met late
    inj.poll()
    launcher.status.t = 9.05
    inj.poll()
    assert launcher.calls == [("kill", 2, True), ("restart", 2, False), ("kill", 2, True)]
    assert _events(session) == [(0, "kill", "start"), (0, "kill", "end"), (1, "kill", "start")]


def test_a_restart_in_the_look_that_ends_a_timed_kill_restarts_once(chain):
    """A run-time restart of a follower whose timed kill ends in the same look: the restart ends
    the kill, which is not ended (and its follower restarted) a second time."""
    from deploy.faults import Action, FaultInjector

    launcher, session = _FleetOfThree(chain), _Session()
    inj = FaultInjector(launcher, session)
    inj.actions.append(Action(0, "kill", 1.0, 2.0, robot=1))
    launcher.status.t = 1.0
    inj.poll()
    inj.actions.append(Action(1, "restart", 2.5, 0.0, robot=1))  # asked for at 2.5 s, taken at the next look
    launcher.status.t = 3.0
    inj.poll()
    assert launcher.calls == [("kill", 1, True), ("restart", 1, False)]
    assert _events(session) == [(0, "kill", "start"), (1, "restart", "start"), (0, "kill", "end"),
                                (1, "restart", "end")]


def test_a_restart_that_fails_does_not_end_the_kill(chain):
    from deploy.faults import Action, FaultInjector

    launcher, session = _FleetOfThree(chain), _Session()
    inj = FaultInjector(launcher, session)
    inj.actions += [Action(0, "kill", 1.0, 0.0, robot=3, planned=True), Action(1, "restart", 2.0, 0.0, robot=3, planned=True)]
    launcher.fail_restart = True
    for t in (1.0, 2.0):
        launcher.status.t = t
        inj.poll()
    assert _events(session) == [(0, "kill", "start"), (1, "restart", "start")]
    assert not inj.actions[0].ended and not launcher.running[3]


def test_neighbours_restarted_in_one_look_are_told_of_each_other(chain):
    """Timed kills of 2 and 3 (neighbours on the chain) end in one look, and a restart of 1 comes
    later: 2 and 3 are each told the other restarts with it (a lockstep run holds that one tick
    for both), 1 is told of none."""
    from deploy.faults import Action, FaultInjector

    launcher, session = _FleetOfThree(chain), _Session()
    inj = FaultInjector(launcher, session)
    inj.actions += [Action(0, "kill", 1.0, 1.0, robot=2, planned=True), Action(1, "kill", 1.0, 1.0, robot=3, planned=True),
                    Action(2, "kill", 3.0, 0.0, robot=1, planned=True), Action(3, "restart", 4.0, 0.0, robot=1, planned=True)]
    for t in (1.0, 2.0, 3.0, 4.0):
        launcher.status.t = t
        inj.poll()
    assert launcher.joining_with == {2: [3], 3: [2], 1: []}


def _kill_then_restart_report(chain, back_at: float, more_events=()):
    """The fault report of a recorded 10 s run (E 0.005 all along) in which follower 2 is killed
    for good at 2 s (its token gone 12 ms later) and restarted at 5 s, its token back ``back_at``
    s into the run; ``more_events``: (fault, kind, phase, stamp) of faults on the whole fleet."""
    import numpy as np

    from agents import wire
    from deploy.faults import fault_report
    from deploy.record import to_json_obj

    dt, T = 0.01, 1000
    t = np.arange(T) * dt
    wall0 = 1000.0
    frames = [{"seq": k, "stamp": k * dt, "wall": wall0 + k * dt, "bodies": []} for k in range(T)]

    def event(fault, kind, phase, stamp, robot=-1):
        msg = wire.FaultEvent(version=wire.PROTOCOL_VERSION, seq=0, stamp=stamp, wall=wall0 + stamp, fault=fault,
                              kind=kind, phase=phase, robot=robot, peer=-1, detail="")
        return (0, to_json_obj(msg))

    fleet = chain.spec.fleet
    topics = {
        wire.fault_event_key(fleet): [event(0, "kill", "start", 2.0, 2), event(1, "restart", "start", 5.0, 2),
                                      event(0, "kill", "end", 5.0, 2), event(1, "restart", "end", 5.0, 2),
                                      *(event(*e) for e in more_events)],
        f"{wire.fleet_prefix(fleet)}/alive": [(int((wall0 + 2.012) * 1e9), {"name": "2", "alive": False}),
                                              (int((wall0 + back_at) * 1e9), {"name": "2", "alive": True})],
    }
    return {r["fault"]: r for r in fault_report(topics, chain, np.full(T, 0.005), np.full(T, 1.0), t, frames)}


def test_the_fault_report_of_a_kill_for_good_then_a_restart(chain):
    """From recorded events: the kill for good ends at the restart; the restart is "detected"
    when the follower's liveliness token is back; a fault on the whole fleet has robot and peer
    null (the wire's -1)."""
    rows = _kill_then_restart_report(chain, 5.4, [(2, "garbage", "start", 7.0), (2, "garbage", "end", 8.0)])
    assert (rows[0]["kind"], rows[0]["robot"], rows[0]["peer"], rows[0]["end_s"]) == ("kill", 2, None, 5.0)
    assert rows[0]["liveliness_gone_ms"] == 12.0 and rows[0]["back_after_s"] == 3.4
    assert (rows[1]["kind"], rows[1]["start_s"], rows[1]["end_s"]) == ("restart", 5.0, 5.0)
    assert rows[1]["detect_s"] == 0.4 and rows[1]["back_after_s"] == 0.4
    assert rows[0]["recover_s"] == rows[1]["recover_s"] == 0.0 and "never_back" not in rows[0]  # (E 0.005 all along)
    assert (rows[2]["robot"], rows[2]["peer"]) == (None, None)


def test_a_follower_whose_token_comes_back_after_the_last_frame_is_not_back_in_the_report(chain):
    """A restarted follower that came up only after the world had stopped (9 s to start on a
    loaded machine, a 35 s run) read "detected after 8.94 s", the last frame's time, and its kill
    "back_after_s" 12.96: wall times past the last frame were pinned to it. It was never back."""
    rows = _kill_then_restart_report(chain, 10.2)  # (the last frame: 9.99 s)
    assert rows[0]["liveliness_gone_ms"] == 12.0 and "back_after_s" not in rows[0]
    assert rows[1]["detect_s"] is None and "back_after_s" not in rows[1]


def test_a_kill_and_a_restart_whose_follower_never_came_back_have_not_recovered(chain):
    """E stayed at 0.005 (the follower stood still a while): by E alone both faults read
    "recovered after 0.0", with the follower gone for good. A partition shorter than the lease
    takes no token away: its follower was never gone."""
    from deploy.faults import format_report

    rows = _kill_then_restart_report(chain, 10.2, [(2, "partition", "start", 7.0, 3), (2, "partition", "end", 7.5, 3)])
    for r in (rows[0], rows[1]):
        assert r["recover_s"] is None and r["never_back"] is True, r
    assert rows[2]["recover_s"] == 0.0 and "never_back" not in rows[2] and "run_after_end_s" not in rows[2]
    # how long the run went on after each fault's end (the last frame at 9.99 s)
    assert (rows[0]["run_after_end_s"], rows[1]["run_after_end_s"]) == (round(9.99 - rows[0]["end_s"], 3),
                                                                        round(9.99 - rows[1]["end_s"], 3)), rows
    table = format_report(list(rows.values()))
    assert table.count("| never back (run ended ") == 2, table
    assert f"| never back (run ended {rows[0]['run_after_end_s']:.2f} s after) |" in table, table


def test_formation_fault_without_a_router_is_one_error_line():
    """The one-shot command says only its error line (README: one line); the retry warning is for
    long-lived nodes, whose router may be restarting (next test)."""
    import subprocess
    import sys

    from tests.support import free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"  # nobody listens there
    r = subprocess.run([sys.executable, "-m", "deploy.cli", "fault", "kill", "--robot", "1", "--router", endpoint],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    (line,) = r.stderr.splitlines()
    assert line.startswith(f"formation fault: error: no router at {endpoint} after ") and " in 5 s: " in line, line
    assert line.endswith(" (is the run still going? `formation run`'s router ends with it)"), line


def test_a_node_still_warns_that_it_retries_an_absent_router(caplog):
    import logging

    import pytest

    from agents.transport import RouterUnreachable, StopFlag, open_client_until
    from tests.support import free_port

    with caplog.at_level(logging.WARNING), pytest.raises(RouterUnreachable):
        open_client_until([f"tcp/127.0.0.1:{free_port()}"], None, StopFlag(install=False), patience_s=2.5)
    assert [r.levelname for r in caplog.records if "unreachable" in r.getMessage()] == ["WARNING"], caplog.text


def test_a_router_restart_does_not_wait_for_a_follower_a_fault_keeps_down(chain):
    """A follower killed (or partitioned) while the router was down has no token to come back:
    the restart's end waited for it, up to 10 s, and the report took that for the router's."""
    import time

    import msgspec

    from agents import wire
    from deploy.faults import Action, FaultInjector

    launcher, session = _FleetOfThree(chain), _Session()
    launcher.world = False
    launcher.status.alive = {"0", "1", "3"}  # follower 2 is down
    launcher.router_times = {}
    launcher.args = type("A", (), {"speed": 1.0})()

    def restart_router(down_s):
        launcher.router_times = {"killed_wall": time.time(), "up_wall": time.time()}

    launcher.restart_router = restart_router
    inj = FaultInjector(launcher, session)
    inj.actions.append(Action(0, "restart_router", 1.0, 1.0))
    launcher.running[2] = False  # killed
    launcher.status.t = 1.0
    inj.poll()
    inj.poll()
    events = [msgspec.msgpack.Decoder(wire.FaultEvent).decode(b) for b in session.pub.sent]
    assert [(e.kind, e.phase) for e in events] == [("restart_router", "start"), ("restart_router", "end")]
    # nor for the leader's process partitioned off (its token is gone until the heal)
    launcher, session = _FleetOfThree(chain), _Session()
    launcher.world = False
    launcher.status.alive = {"1", "2", "3"}
    launcher.router_times = {}
    launcher.args = type("A", (), {"speed": 1.0})()
    launcher.restart_router = restart_router
    launcher.partition = lambda robot: None
    inj = FaultInjector(launcher, session)
    inj.actions += [Action(0, "partition", 0.5, 0.0, robot=0), Action(1, "restart_router", 1.0, 1.0)]
    for t in (0.5, 1.0, 1.0):
        launcher.status.t = t
        inj.poll()
    events = [msgspec.msgpack.Decoder(wire.FaultEvent).decode(b) for b in session.pub.sent]
    assert [(e.kind, e.phase) for e in events] == [("partition", "start"), ("restart_router", "start"),
                                                   ("restart_router", "end")]
    assert json.loads(events[0].detail) == {"cut_off": [1, 2, 3]}  # (every follower loses the leader)


def _links_sent(session):
    """(robot, peer, up) of every SetLink the injector put."""
    import msgspec

    from agents import wire

    out = []
    for key, data in session.puts:
        msg = msgspec.msgpack.Decoder(wire.RobotControl).decode(data)
        if isinstance(msg, wire.SetLink):
            out.append((int(key.rsplit("/", 1)[1]), msg.peer, msg.up))  # (.../ctl/robot/<id>)
    return out


def test_nothing_starts_before_the_first_frame(chain):
    """Before the first frame the launcher's t reads 0: faults planned at 0 were started then,
    into no world (a blind the world never saw, a drop the followers never got), and the report
    listed them as done."""
    from deploy.faults import Action, FaultInjector

    launcher, session = _FleetOfThree(chain), _Session()
    inj = FaultInjector(launcher, session)
    inj.actions.append(Action(0, "drop_link", 0.0, 2.0, robot=1, peer=2, planned=True))
    launcher.status.frames = 0
    inj.poll()
    assert not inj.actions[0].started and session.puts == []
    launcher.status.frames = 1
    inj.poll()
    assert inj.actions[0].started and _links_sent(session) == [(1, 2, False), (2, 1, False)]


def test_overlapping_drops_of_a_link_restore_it_when_the_last_ends(chain):
    """2-3 dropped 34-36 s and 3-2 dropped 35-38 s: the first to end restored the link under the
    second, which the report showed running to 38 s."""
    from deploy.faults import Action, FaultInjector

    launcher, session = _FleetOfThree(chain), _Session()
    inj = FaultInjector(launcher, session)
    inj.actions += [Action(0, "drop_link", 34.0, 2.0, robot=2, peer=3, planned=True),
                    Action(1, "drop_link", 35.0, 3.0, robot=3, peer=2, planned=True)]
    for t in (34.0, 35.0, 36.0):
        launcher.status.t = t
        inj.poll()
    assert (2, 3, True) not in _links_sent(session) and (3, 2, True) not in _links_sent(session)
    launcher.status.t = 38.0
    inj.poll()
    assert _links_sent(session)[-2:] == [(3, 2, True), (2, 3, True)]


def test_a_follower_restarted_during_a_drop_starts_with_the_link_down(chain):
    """A new process starts with every link up: after a kill and restart during a drop of 1-2,
    1 heard 2 again while 2 did not hear 1 (the report said 1-2 was dropped)."""
    from deploy.faults import Action, FaultInjector

    launcher, session = _FleetOfThree(chain), _Session()
    restarts = []
    launcher.restart_follower = lambda i, links_down=(), joining_with=(), links_lossy=None: restarts.append((i, list(links_down)))
    inj = FaultInjector(launcher, session)
    inj.actions += [Action(0, "drop_link", 6.0, 0.0, robot=1, peer=2, planned=True),
                    Action(1, "drop_leader_link", 7.0, 0.0, robot=1, planned=True),
                    Action(2, "kill", 10.0, 4.0, robot=1, planned=True)]
    for t in (6.0, 7.0, 10.0, 14.0):
        launcher.status.t = t
        inj.poll()
    assert restarts == [(1, [0, 2])]


def test_garbage_of_duration_0_is_a_burst_that_ends():
    """garbage has no undo: 'duration 0' sent for 1 s, and the report said it ran to the end."""
    from deploy.faults import GARBAGE_BURST_S, Action

    a = Action(0, "garbage", 30.0, 0.0, planned=True)
    a.start_t = 30.0
    assert a.end_t == 30.0 + GARBAGE_BURST_S
    kill = Action(1, "kill", 30.0, 0.0, robot=2, planned=True)
    kill.start_t = 30.0
    assert kill.end_t is None  # (a kill for good stays until a restart)


def test_a_recorded_fault_on_a_follower_the_fleet_does_not_have_is_reported_undetected(chain):
    """A recording is a file anyone can write: an event of drop_leader_link on follower 9 (the
    launcher refuses such a target) stopped the report on a KeyError; it is a row never detected."""
    rows = _kill_then_restart_report(chain, 5.4, [(2, "drop_leader_link", "start", 7.0, 9)])
    assert rows[2]["robot"] == 9 and rows[2]["detect_s"] is None and rows[2]["end_s"] is None


def test_a_kill_during_a_partition_is_detected_when_its_token_goes_not_by_links_stale_already(chain):
    """Follower 2 partitioned at 1 s (its neighbours' links to it stale from then), killed at 2 s:
    the kill is detected when its liveliness token goes (12 ms), not at once by the links that
    were stale before it (the report read 0.0). A kill alone is still detected by the links."""
    import numpy as np

    from agents import wire
    from deploy.faults import fault_report
    from deploy.record import to_json_obj

    dt, T = 0.01, 600
    t = np.arange(T) * dt
    wall0 = 1000.0
    frames = [{"seq": k, "stamp": k * dt, "wall": wall0 + k * dt, "bodies": []} for k in range(T)]
    V = wire.PROTOCOL_VERSION
    fleet = chain.spec.fleet

    def event(fault, kind, phase, stamp, robot=-1):
        return (0, to_json_obj(wire.FaultEvent(version=V, seq=0, stamp=stamp, wall=wall0 + stamp, fault=fault,
                                               kind=kind, phase=phase, robot=robot, peer=-1, detail="")))

    def telemetry(stale_from):
        return [(0, {"stamp": k * dt, "links": [{"peer": 2, "state": "stale" if k * dt >= stale_from else "fresh"}],
                     "watchdog": "ok", "rejected": 0}) for k in range(T)]

    def detect(events, stale_from, gone_at):
        topics = {wire.fault_event_key(fleet): events,
                  f"{wire.fleet_prefix(fleet)}/alive": [(int((wall0 + gone_at) * 1e9), {"name": "2", "alive": False})],
                  wire.telemetry_key(fleet, 1): telemetry(stale_from), wire.telemetry_key(fleet, 3): telemetry(stale_from)}
        rows = fault_report(topics, chain, np.full(T, 0.005), np.full(T, 1.0), t, frames)
        return {r["kind"]: r["detect_s"] for r in rows}

    partitioned = [event(0, "partition", "start", 1.0, 2), event(1, "kill", "start", 2.0, 2)]
    assert detect(partitioned, stale_from=1.05, gone_at=2.012)["kill"] == 0.012
    assert detect([event(1, "kill", "start", 2.0, 2)], stale_from=2.05, gone_at=2.3)["kill"] == 0.05


def test_a_request_for_a_time_to_come_is_scheduled_and_timed_as_a_fault_of_the_plan(chain):
    """`formation fault kill --robot 2 --duration 2 --at 5`: answered "scheduled" at once, the
    world asked to hold at 5 s (and again at every look until it is there: a put before the mocap
    subscribed reached nobody), started at the first look at or after 5 s, ended at 7 s. A start
    time already past, or one given to an undo, is refused; a kill or restart is checked against
    the follower's state at its start time."""
    import msgspec

    from agents import wire
    from deploy.faults import FaultInjector, detail_of

    launcher, session = _FleetOfThree(chain), _Session()
    launcher.status.t = 1.0
    inj = FaultInjector(launcher, session)
    key = wire.ctl_launcher_key("default")

    def request(kind, robot, at, duration=0.0, peer=-1):
        inj._on_request(_Sample(key, wire.encode(wire.FaultRequest(
            version=wire.PROTOCOL_VERSION, kind=kind, robot=robot, peer=peer, duration=duration, at=at))))

    def holds_asked():
        out = [msgspec.msgpack.Decoder(wire.WorldControl).decode(d) for k, d in session.puts if k.endswith("/ctl/mocap")]
        session.puts.clear()
        return [(m.action, m.at, m.duration) for m in out]

    request("kill", 2, 5.0, duration=2.0)
    assert holds_asked() == [("hold_at", 5.0, 2.0)]
    request("kill", 2, 6.0)  # 2 is down from 5 to 7
    request("restart", 2, 8.0)  # and up again after 7
    request("kill", 3, 0.5)  # past
    request("restore_link", 1, 9.0, peer=2)  # an undo takes no time
    events = [msgspec.msgpack.Decoder(wire.FaultEvent).decode(b) for b in session.pub.sent]
    assert [(e.fault, e.kind, e.phase) for e in events if e.phase == "scheduled"] == [(0, "kill", "scheduled")]
    assert [detail_of(e)["reason"] for e in events if e.phase == "refused"] == [
        "follower 2 is not running once the kill already due has started",
        "follower 2 is already running once the restart already due has started",
        "its start time t = 0.5 s has passed (t = 1.000 s)",
        "restore_link undoes a fault going on at once: it takes no start time"]
    session.pub.sent.clear()
    for t in (2.0, 4.99):
        launcher.status.t = t
        inj.poll()
        assert holds_asked() == [("hold_at", 5.0, 2.0)] and not session.pub.sent and launcher.running[2]
    for t in (5.0, 6.0, 7.0):  # (asked again while the world is at 5 s: one holding there takes it)
        launcher.status.t = t
        inj.poll()
        assert holds_asked() == ([("hold_at", 5.0, 2.0)] if t == 5.0 else [])
    assert _events(session) == [(0, "kill", "start"), (0, "kill", "end")]
    assert launcher.calls == [("kill", 2, True), ("restart", 2, False)]


def test_a_lockstep_world_says_whether_it_holds_for_a_request_before_it_is_answered(chain, monkeypatch):
    """`formation fault ... --at T` to a lockstep run: "scheduled" once the world's frames list
    the hold at T (MocapFrame.holds), and the fault starts at T; one the world heard of too late
    (MocapFrame.holds_late) is refused and never started. Both were answered "scheduled" at once,
    the late one then started on whatever tick the launcher met it. A world that says nothing
    within CONFIRM_WAIT_S gets the old answer, and before its first frame the answer is at once."""
    from agents import wire
    from deploy.faults import FaultInjector, detail_of

    launcher, session = _FleetOfThree(chain), _Session()
    launcher.holds_for_faults = True
    launcher.status.t = 1.0
    inj = FaultInjector(launcher, session)
    key = wire.ctl_launcher_key("default")

    def request(kind, robot, at, duration=0.0, peer=-1, request_id=0):
        inj._on_request(_Sample(key, wire.encode(wire.FaultRequest(
            version=wire.PROTOCOL_VERSION, kind=kind, robot=robot, peer=peer, duration=duration, at=at,
            request=request_id))))

    def frame(t, holds=(), late=()):
        launcher.status.t, launcher.status.holds, launcher.status.holds_late = t, tuple(holds), tuple(late)
        inj.poll()

    request("kill", 2, 5.0, duration=2.0, request_id=11)
    request("drop_link", 1, 1.02, peer=2, request_id=12)
    assert _decoded(session) == []  # neither answered yet
    frame(1.01)  # a frame from before the world heard of them
    assert _decoded(session) == []
    frame(1.02, holds=[5.0], late=[1.02])
    answers = {e.request: e for e in _decoded(session)}
    assert (answers[11].phase, detail_of(answers[11])) == ("scheduled", {"at": 5.0})
    assert answers[12].phase == "refused" and detail_of(answers[12])["reason"] == (
        "the lockstep world was at t = 1.02 s or past it when it heard of it (t = 1.020 s now), too late to hold "
        "there: ask for a later time")
    session.pub.sent.clear()
    for t in (2.0, 4.99):
        frame(t, holds=[5.0], late=[1.02])
    assert _decoded(session) == [] and launcher.calls == []
    frame(5.0, holds=[5.0], late=[1.02])  # the world holds at 5 s
    assert [(e.fault, e.kind, e.phase) for e in _decoded(session)] == [(0, "kill", "start")]
    assert launcher.calls == [("kill", 2, True)]  # the late drop never started

    assert inj.requested == 1  # (the refused one is no fault injected)
    session.pub.sent.clear()
    monkeypatch.setattr(FaultInjector, "CONFIRM_WAIT_S", 0.0)
    request("kill", 3, 9.0, request_id=13)
    frame(5.5)  # (a world of an earlier version, or one whose frames do not come)
    (ev,) = _decoded(session)
    assert (ev.request, ev.phase, detail_of(ev)) == (13, "scheduled", {"at": 9.0, "unconfirmed": True})
    session.pub.sent.clear()
    launcher.status.frames = 0
    request("kill", 1, 9.5, request_id=14)
    (ev,) = _decoded(session)
    assert (ev.request, ev.phase) == (14, "scheduled")
    # the run ends while a request waits for the world: answered (it got no answer at all)
    session.pub.sent.clear()
    launcher.status.frames = 1
    monkeypatch.setattr(FaultInjector, "CONFIRM_WAIT_S", 60.0)
    request("drop_link", 2, 9.8, peer=3, request_id=15)
    assert _decoded(session) == []
    inj.close()
    (ev,) = _decoded(session)
    assert (ev.request, ev.phase, detail_of(ev)["reason"]) == (
        15, "refused", "the run ended before the world said it holds at t = 9.8 s")


def test_a_hold_that_a_request_waits_on_is_released_only_once_its_fault_has_started(chain, monkeypatch):
    """(From a review, reproduced in a lockstep fleet at 10 Hz.) A `--at 15` that came while the
    world held at 15 s for the plan: the world took it into that hold, but the launcher released
    the hold on the timer the plan's fault had started, before it saw the world's list; the world
    then dropped 15 from it, and the kill started 10 s late, with no length, after the launcher's
    1 s wait. The hold now waits for the request's answer, and its settling begins again once
    the fault has started."""
    import time

    from agents import wire
    from deploy.faults import FaultInjector

    launcher, session = _FleetOfThree(chain), _Session()
    launcher.holds_for_faults = True
    launcher.status.t, launcher.status.hold = 15.0, 0
    inj = FaultInjector(launcher, session)
    released = []
    monkeypatch.setattr(inj, "world_control", lambda action, hold=-1: released.append((action, hold)))

    loop = _HoldLoop(launcher, inj, settle_s=0.05)
    loop._release_hold()  # the plan's fault started: its settling begins
    inj._on_request(_Sample(wire.ctl_launcher_key("default"), wire.encode(wire.FaultRequest(
        version=wire.PROTOCOL_VERSION, kind="kill", robot=2, duration=3.0, at=15.0, request=5))))
    assert inj.awaits_world_at(15.0) and not inj.awaits_world_at(15.5)
    time.sleep(0.1)  # past the settling
    inj.poll()  # (a frame without the list yet)
    loop._release_hold()
    assert released == [] and launcher.calls == []  # not released under the request
    launcher.status.holds = (15.0,)  # the world's frame lists it
    inj.poll()
    assert launcher.calls == [("kill", 2, True)] and not inj.awaits_world_at(15.0)
    loop._release_hold()
    assert released == []  # the kill's settling begins
    time.sleep(0.1)
    loop._release_hold()
    assert released == [("release", 0)]


def test_a_garbage_of_duration_0_asked_for_a_time_to_come_has_its_end_held_for(chain):
    """(GARBAGE_BURST_S of garbage: the world is asked to hold at its end as for any timed fault.)"""
    import msgspec

    from agents import wire
    from deploy.faults import FaultInjector

    launcher, session = _FleetOfThree(chain), _Session()
    inj = FaultInjector(launcher, session)
    inj._on_request(_Sample(wire.ctl_launcher_key("default"), wire.encode(wire.FaultRequest(
        version=wire.PROTOCOL_VERSION, kind="garbage", at=9.5))))
    asked = [msgspec.msgpack.Decoder(wire.WorldControl).decode(d) for k, d in session.puts if k.endswith("/ctl/mocap")]
    assert [(m.action, m.at, m.duration) for m in asked] == [("hold_at", 9.5, 1.0)]


def test_formation_fault_takes_the_scheduled_answer_for_a_request_with_a_start_time_only():
    import subprocess
    import sys

    from agents import wire
    from deploy.commands.fault import answers_request

    V = wire.PROTOCOL_VERSION

    def event(phase):
        return wire.FaultEvent(version=V, seq=1, stamp=1.0, wall=0.0, fault=0, kind="kill", phase=phase, robot=2)

    now = wire.FaultRequest(version=V, kind="kill", robot=2)
    later = wire.FaultRequest(version=V, kind="kill", robot=2, at=5.0)
    assert answers_request(event("start"), now) and not answers_request(event("scheduled"), now)
    assert answers_request(event("scheduled"), later) and not answers_request(event("start"), later)
    assert answers_request(event("refused"), now) and answers_request(event("refused"), later)
    r = subprocess.run([sys.executable, "-m", "deploy.cli", "fault", "restore_link", "--link", "1", "2", "--at", "3"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stderr.strip() == (
        "formation fault: error: --at: restore_link undoes a fault going on at once (give the fault a --duration "
        "instead)"), r.stderr


def _link_states_sent(session):
    """(robot, peer, up, loss, seed) of every SetLink the injector put."""
    import msgspec

    from agents import wire

    out = []
    for key, data in session.puts:
        msg = msgspec.msgpack.Decoder(wire.RobotControl).decode(data)
        if isinstance(msg, wire.SetLink):
            out.append((int(key.rsplit("/", 1)[1]), msg.peer, msg.up, msg.loss, msg.seed))
    return out


def test_a_lossy_link_is_lossy_both_ways_and_a_drop_under_it_leaves_it_lossy_when_it_ends(chain):
    """lossy_link 1-2 (30 %, 5-20 s) with drop_link 2-1 (8-10 s) under it: both directions lose
    30 % (the fault's index is the seed), the drop takes them down, its end gives them back
    lossy (not whole), and the lossy fault's end gives them back whole."""
    from deploy.faults import Action, FaultInjector

    launcher, session = _FleetOfThree(chain), _Session()
    inj = FaultInjector(launcher, session)
    inj.actions += [Action(0, "lossy_link", 5.0, 15.0, robot=1, peer=2, loss=0.3, planned=True),
                    Action(1, "drop_link", 8.0, 2.0, robot=2, peer=1, planned=True)]
    sent = []
    for t in (5.0, 8.0, 10.0, 20.0):
        launcher.status.t = t
        inj.poll()
        sent.append(sorted(_link_states_sent(session)[len(sum(sent, [])):]))
    assert sent == [[(1, 2, True, 0.3, 0), (2, 1, True, 0.3, 0)],
                    [(1, 2, False, 0.3, 0), (2, 1, False, 0.3, 0)],
                    [(1, 2, True, 0.3, 0), (2, 1, True, 0.3, 0)],
                    [(1, 2, True, 0.0, 0), (2, 1, True, 0.0, 0)]]


def test_restore_link_ends_a_lossy_link_and_a_restart_during_one_starts_lossy(chain):
    from agents import wire
    from deploy.faults import Action, FaultInjector

    launcher, session = _FleetOfThree(chain), _Session()
    inj = FaultInjector(launcher, session)
    inj.actions += [Action(0, "lossy_leader_link", 1.0, 0.0, robot=-1, loss=0.5, planned=True),
                    Action(1, "kill", 2.0, 1.0, robot=1, planned=True)]
    for t in (1.0, 2.0, 3.0):
        launcher.status.t = t
        inj.poll()
    assert _link_states_sent(session) == [(1, 0, True, 0.5, 0)]  # (1 is the only pinned follower)
    assert launcher.restarted_with[1] == ([], {0: (0.5, 0)})
    req = wire.FaultRequest(version=wire.PROTOCOL_VERSION, kind="restore_leader_link")
    inj._on_request(_Sample(wire.ctl_launcher_key("default"), wire.encode(req)))
    launcher.status.t = 3.5
    inj.poll()
    assert _link_states_sent(session)[-1] == (1, 0, True, 0.0, 0)
    assert inj.actions[0].ended


@pytest.mark.parametrize("kind,loss,reason", [
    ("lossy_link", 0.0, "lossy_link needs a loss > 0 (the fraction of samples lost)"),
    ("drop_link", 0.5, "drop_link takes no loss"),
])
def test_a_lossy_request_without_a_loss_or_a_loss_on_another_is_refused(chain, kind, loss, reason):
    import json

    import msgspec

    from agents import wire
    from deploy.faults import FaultInjector

    launcher, session = _FleetOfThree(chain), _Session()
    inj = FaultInjector(launcher, session)
    req = wire.FaultRequest(version=wire.PROTOCOL_VERSION, kind=kind, robot=1, peer=2, loss=loss)
    inj._on_request(_Sample(wire.ctl_launcher_key("default"), wire.encode(req)))
    events = [msgspec.msgpack.Decoder(wire.FaultEvent).decode(d) for d in session.pub.sent]
    assert [(e.phase, json.loads(e.detail)["reason"]) for e in events] == [("refused", reason)]
    assert not inj.actions


def test_a_fault_that_cuts_followers_off_the_leader_says_so_when_it_starts(chain, capsys):
    """The launcher's paste-ready fault (drop 1-2 on paper-formation's chain) cut followers 2 and
    3 off the leader for 5 s with no word, where a plan's fault gets a warning before the run:
    the start event now names them with the faults going on counted, and `formation fault`
    prints it."""
    import msgspec

    from agents import wire
    from deploy.commands.fault import print_answer
    from deploy.faults import FaultInjector, detail_of

    launcher, session = _FleetOfThree(chain), _Session()
    launcher.status.t = 1.0
    inj = FaultInjector(launcher, session)
    key = wire.ctl_launcher_key("default")

    def request(kind, robot=-1, peer=-1, loss=0.0):
        inj._on_request(_Sample(key, wire.encode(wire.FaultRequest(version=wire.PROTOCOL_VERSION, kind=kind, robot=robot,
                                                                   peer=peer, loss=loss))))
        inj.poll()
        return msgspec.msgpack.Decoder(wire.FaultEvent).decode(session.pub.sent[-1])

    lossy = request("lossy_link", 1, 2, loss=0.5)  # the link stays up, losing samples: nobody cut off
    assert lossy.phase == "start" and detail_of(lossy) == {"loss": 0.5}
    drop = request("drop_link", 2, 3)
    assert drop.phase == "start" and detail_of(drop) == {"cut_off": [3]}
    kill = request("kill", 1)  # with 2-3 dropped: 2 cut off too (1 is not counted, it is down)
    assert detail_of(kill) == {"cut_off": [2, 3]}
    request("restore_link", 2, 3)
    blind = request("blind", 2)  # not a kind that takes a link away
    assert blind.phase == "start" and detail_of(blind) == {}
    # a link that loses every sample cuts as a drop does (with kill 1 going on: 2 and 3 cut off)
    whole = request("lossy_link", 2, 3, loss=1.0)
    assert whole.phase == "start" and detail_of(whole) == {"loss": 1.0, "cut_off": [2, 3]}
    leader = request("lossy_leader_link", 1, loss=1.0)  # (the faults going on still leave 2 and 3 cut off)
    assert detail_of(leader) == {"loss": 1.0, "cut_off": [2, 3]}

    print_answer([drop], "drop_link 2-3")
    assert capsys.readouterr().out == ("started drop_link 2-3 (fault 1, t = 1.00 s); it leaves follower 3 with no "
                                       "path to the leader: its observer dead-reckons the leader meanwhile "
                                       "(Assumption 1 does not hold)\n")


def _decoded(session):
    import msgspec

    from agents import wire

    return [msgspec.msgpack.Decoder(wire.FaultEvent).decode(b) for b in session.pub.sent]


def test_each_request_gets_its_own_answer_by_its_id(chain):
    """Two `formation fault kill --robot 1` at once (found by a probing review): the launcher
    starts one and refuses the other, and both commands printed the refusal, which matched either
    request by its kind and target. The answers carry the request's id now; ends made by a
    restore carry the restore's, and name every fault it ended (the command named one of two)."""
    from agents import wire
    from deploy.commands.fault import answers_request, wait_answer
    from deploy.faults import FaultInjector

    launcher, session = _FleetOfThree(chain), _Session()
    launcher.status.t = 1.0
    inj = FaultInjector(launcher, session)
    key = wire.ctl_launcher_key("default")
    V = wire.PROTOCOL_VERSION
    first, second = (wire.FaultRequest(version=V, kind="kill", robot=1, duration=1.0, request=r) for r in (11, 12))
    for req in (first, second):
        inj._on_request(_Sample(key, wire.encode(req)))
    inj.poll()
    events = _decoded(session)
    assert [(e.phase, e.request) for e in events] == [("refused", 12), ("start", 11)]
    mine = [[e for e in events if answers_request(e, req)] for req in (first, second)]
    assert [[e.phase for e in got] for got in mine] == [["start"], ["refused"]]

    # two drops of links of follower 2, one restore of both by robot 2
    session.pub.sent.clear()
    drops = [wire.FaultRequest(version=V, kind="drop_link", robot=a, peer=b, request=20 + a) for a, b in ((1, 2), (3, 2))]
    restore = wire.FaultRequest(version=V, kind="restore_link", robot=2, request=30)
    for req in drops:
        inj._on_request(_Sample(key, wire.encode(req)))
    inj.poll()
    inj._on_request(_Sample(key, wire.encode(restore)))
    launcher.status.t = 1.5
    inj.poll()
    events = _decoded(session)
    ends = [e for e in events if answers_request(e, restore)]
    assert [(e.phase, e.fault) for e in ends] == [("end", 1), ("end", 2)]
    assert [e.phase for e in events if answers_request(e, drops[0])] == ["start"]
    import queue

    answers = queue.Queue()
    for e in ends:
        answers.put(e)
    got = wait_answer(answers, 1.0)
    assert got == ends  # (it waits for both: each names the faults the restore ends)
    assert wait_answer(queue.Queue(), 0.01) == []


def test_a_request_before_the_first_frame_is_answered_queued(chain, capsys):
    """Nothing starts before the world's first frame, which comes when every robot is up (some
    2 s into a run): a request sent then waited 3 s for its start and `formation fault` said the
    launcher had not answered (exit 1), though it had taken the request."""
    from agents import wire
    from deploy.commands.fault import answers_request, print_answer
    from deploy.faults import FaultInjector

    launcher, session = _FleetOfThree(chain), _Session()
    launcher.status.frames = 0
    inj = FaultInjector(launcher, session)
    req = wire.FaultRequest(version=wire.PROTOCOL_VERSION, kind="kill", robot=2, request=5)
    inj._on_request(_Sample(wire.ctl_launcher_key("default"), wire.encode(req)))
    inj.poll()
    (queued,) = _decoded(session)
    assert (queued.phase, queued.fault, queued.request) == ("queued", 0, 5) and answers_request(queued, req)
    assert print_answer([queued], "kill robot 2") == 0
    assert capsys.readouterr().out == "queued kill robot 2 (fault 0): the world has sent no frame yet, it starts at the first\n"
    launcher.status.frames = 1
    inj.poll()
    assert [(e.phase, e.request) for e in _decoded(session)[1:]] == [("start", 5)] and not launcher.running[2]


def test_a_request_for_after_the_runs_end_or_with_a_target_its_kind_has_not_is_refused(chain):
    """`kill --at 1e9` in a run of --duration 12 was answered "scheduled" and left out of the
    fault report without a word; `garbage --robot 2` was taken and shown as "garbage robot 2",
    though garbage goes to every key."""
    from agents import wire
    from deploy.faults import FaultInjector, detail_of

    launcher, session = _FleetOfThree(chain), _Session()
    launcher.status.t = 1.0
    launcher.last_frame_t, launcher.last_frame_met = 11.99, False
    inj = FaultInjector(launcher, session)
    V = wire.PROTOCOL_VERSION
    for req in (wire.FaultRequest(version=V, kind="kill", robot=1, at=1e9),
                wire.FaultRequest(version=V, kind="kill", robot=1, at=11.99),  # real time: the run ends on it
                wire.FaultRequest(version=V, kind="kill", robot=1, at=11.98),
                wire.FaultRequest(version=V, kind="garbage", robot=2),
                wire.FaultRequest(version=V, kind="kill", robot=2, peer=3)):
        inj._on_request(_Sample(wire.ctl_launcher_key("default"), wire.encode(req)))
    assert [(e.phase, detail_of(e).get("reason")) for e in _decoded(session)] == [
        ("refused", "its start time t = 1e+09 s is after the run's end (its last frame: t = 11.99 s)"),
        ("refused", "its start time t = 11.99 s is after the run's end (its last frame: t = 11.99 s)"),
        ("scheduled", None),
        ("refused", "garbage takes no robot (it acts on the whole fleet)"),
        ("refused", "kill takes no link (it takes a robot)")]
    launcher.last_frame_met = True  # a lockstep world holds on its last frame for a fault due then
    session.pub.sent.clear()
    inj._on_request(_Sample(wire.ctl_launcher_key("default"), wire.encode(
        wire.FaultRequest(version=V, kind="kill", robot=3, at=11.99))))
    assert [e.phase for e in _decoded(session)] == ["scheduled"]


@pytest.mark.parametrize("argv,message", [
    (["kill", "--robot", "-5"], "--robot: -5 is not a robot id (0..999999)"),
    (["garbage", "--robot", "2"], "--robot: garbage takes no robot (it acts on the whole fleet)"),
    (["restart_router", "--robot", "1", "--duration", "1"], "--robot: restart_router takes no robot (it acts on the whole fleet)"),
    (["drop_link", "--link", "1", "-3"], "--link: -3 is not a robot id (0..999999)"),
    # (a duration on a kind that acts at once was ignored without a word)
    (["heal", "--robot", "2", "--duration", "5"],
     "--duration: heal ends a fault going on at once (the fault's own duration times its end) and takes no duration"),
    (["restart", "--robot", "2", "--duration", "5"],
     "--duration: restart brings its follower back at once (a kill's duration times its restart) and takes no duration"),
])
def test_the_cli_refuses_a_target_that_is_no_id_or_one_its_kind_takes_not(argv, message):
    r = subprocess.run([sys.executable, "-m", "deploy.cli", "fault", *argv, "--router", "tcp/127.0.0.1:9"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stderr == f"formation fault: error: {message}\n", r.stderr


def test_a_restore_of_faults_an_earlier_restore_is_ending_is_refused_so(chain):
    """(From a review) two restores of one drop before the launcher's next look: the second took
    the drop over from the first, whose command then waited for an end that never came with its
    id and said the launcher had not answered. The first restore's end answers it; the second is
    told the drop is being ended already."""
    from agents import wire
    from deploy.commands.fault import answers_request
    from deploy.faults import FaultInjector, detail_of

    launcher, session = _FleetOfThree(chain), _Session()
    launcher.status.t = 1.0
    inj = FaultInjector(launcher, session)
    key = wire.ctl_launcher_key("default")
    V = wire.PROTOCOL_VERSION
    inj._on_request(_Sample(key, wire.encode(wire.FaultRequest(version=V, kind="drop_link", robot=1, peer=2, request=1))))
    inj.poll()
    first = wire.FaultRequest(version=V, kind="restore_link", robot=1, peer=2, request=100)
    second = wire.FaultRequest(version=V, kind="restore_link", robot=2, request=200)
    for req in (first, second):
        inj._on_request(_Sample(key, wire.encode(req)))
    inj.poll()
    events = _decoded(session)[1:]
    assert [(e.phase, e.request) for e in events] == [("refused", 200), ("end", 100)]
    assert detail_of(events[0])["reason"] == "the drop_link or lossy_link of that target is being ended already (by an earlier request)"
    assert [e.phase for e in events if answers_request(e, first)] == ["end"]
    assert [e.phase for e in events if answers_request(e, second)] == ["refused"]


@pytest.mark.parametrize("undone", ["5", "[[1]]", '"ab"', "[0, 1.5, null]"])
def test_an_undo_answer_whose_list_of_ended_faults_is_garbage_is_taken_alone(undone):
    """`formation fault` waits for every end a restore names: a detail that holds no list of
    ids (anyone who may publish fault events decides it) must not raise or stall it."""
    import queue

    from agents import wire
    from deploy.commands.fault import wait_answer

    ev = wire.FaultEvent(version=wire.PROTOCOL_VERSION, seq=1, stamp=1.0, wall=0.0, fault=0, kind="drop_link",
                         phase="end", robot=1, peer=2, detail='{"undone": ' + undone + '}', request=7)
    answers = queue.Queue()
    answers.put(ev)
    import time

    started = time.monotonic()
    assert wait_answer(answers, 2.0) == [ev]
    assert time.monotonic() - started < 1.0


def test_garbage_after_a_restart_is_detected_and_counted_by_the_counters_growth(chain):
    """(From an 8-minute chaos run) a follower's `rejected` counts since its process started: a
    garbage fault after restarts read "detected after -" and the total of the first garbage, as
    the restarted processes' counters never rose above their first processes' maxima. Follower 2
    rejects 40 samples of a garbage at 1 s, is restarted at 5 s (from 0), and rejects 10 of a
    garbage at 7 s; followers 1 and 3 reject none of the second."""
    import numpy as np

    from agents import wire
    from deploy.faults import counter_growth, fault_report
    from deploy.record import to_json_obj

    assert counter_growth(np.array([0, 0, 40, 40, 0, 3, 10, 2])).tolist() == [0, 0, 40, 0, 0, 3, 7, 2]
    dt, T, wall0 = 0.01, 1000, 1000.0
    t = np.arange(T) * dt
    frames = [{"seq": k, "stamp": k * dt, "wall": wall0 + k * dt, "bodies": []} for k in range(T)]

    def event(fault, phase, stamp):
        msg = wire.FaultEvent(version=wire.PROTOCOL_VERSION, seq=0, stamp=stamp, wall=wall0 + stamp, fault=fault,
                              kind="garbage", phase=phase)
        return (0, to_json_obj(msg))

    def rejected(i, stamp):
        if i != 2:
            return 0 if stamp < 1.05 else 30
        if stamp < 5.0:  # the first process
            return 0 if stamp < 1.05 else 40
        return 0 if stamp < 7.05 else 10  # restarted at 5 s

    fleet = chain.spec.fleet
    topics = {wire.fault_event_key(fleet): [event(0, "start", 1.0), event(0, "end", 1.5),
                                            event(1, "start", 7.0), event(1, "end", 7.5)]}
    for i in (1, 2, 3):
        stamps = [s for s in np.arange(0, 100) * 0.1 if i != 2 or not 2.0 <= s < 5.0]  # (2 is down 2-5 s)
        topics[wire.telemetry_key(fleet, i)] = [
            (int((wall0 + s) * 1e9), {"seq": k, "stamp": float(s), "gain_min": 1.0, "gain_max": 1.0,
                                       "rejected": rejected(i, s), "watchdog": "ok", "links": []})
            for k, s in enumerate(stamps)]
    rows = {r["fault"]: r for r in fault_report(topics, chain, np.full(T, 0.005), np.full(T, 1.0), t, frames)}
    assert (rows[0]["detect_s"], rows[0]["rejected_total"]) == (pytest.approx(0.1), 100)
    assert (rows[1]["detect_s"], rows[1]["rejected_total"]) == (pytest.approx(0.1), 10)


def test_a_restart_the_count_hides_is_told_by_the_telemetrys_boot_id(chain):
    """A follower restarted while a garbage fault goes on can count more in its first telemetry
    than its first process did in its last (here 45 after 40): by the count alone that read as 5
    samples of garbage, and the fault as undetected by it. Telemetry names its process (boot)."""
    import numpy as np

    from agents import wire
    from deploy.faults import counter_growth, fault_report
    from deploy.record import to_json_obj

    values, boots = np.array([0, 40, 40, 45, 50, 0, 3]), np.array([7, 7, 7, 9, 9, 11, 11])
    assert counter_growth(values).tolist() == [0, 40, 0, 5, 5, 0, 3]
    assert counter_growth(values, boots).tolist() == [0, 40, 0, 45, 5, 0, 3]
    # telemetry without boot ids (0, from before them), or one side of the pair without, by the count alone
    assert counter_growth(values, np.zeros(7, dtype=np.int64)).tolist() == [0, 40, 0, 5, 5, 0, 3]
    assert counter_growth(values, np.array([7, 7, 7, 0, 9, 11, 11])).tolist() == [0, 40, 0, 5, 5, 0, 3]
    # counts beyond int64 (a recording may hold any: mocap_sim.streams keeps them as Python ints)
    assert counter_growth(np.array([0, 2**64, 3, 2**70], dtype=object), np.array([1, 1, 2, 2])).tolist() == [
        0, 2**64, 3, 2**70 - 3]

    dt, T, wall0 = 0.01, 1000, 1000.0
    t = np.arange(T) * dt
    frames = [{"seq": k, "stamp": k * dt, "wall": wall0 + k * dt, "bodies": []} for k in range(T)]
    fleet = chain.spec.fleet

    def event(fault, phase, stamp):
        return (0, to_json_obj(wire.FaultEvent(version=wire.PROTOCOL_VERSION, seq=0, stamp=stamp, wall=wall0 + stamp,
                                               fault=fault, kind="garbage", phase=phase)))

    def tel(i, k, s):  # follower 2: 40 of the first garbage; down 4-5 s; its new process has 45 at once
        if i != 2:
            return {"seq": k, "stamp": s, "gain_min": 1.0, "gain_max": 1.0, "rejected": 0, "watchdog": "ok",
                    "links": [], "boot": 100 + i}
        first = s < 4.0
        count = (40 if s >= 1.05 else 0) if first else 45
        return {"seq": k, "stamp": s, "gain_min": 1.0, "gain_max": 1.0, "rejected": count, "watchdog": "ok",
                "links": [], "boot": 1 if first else 2}

    topics = {wire.fault_event_key(fleet): [event(0, "start", 1.0), event(0, "end", 1.5),
                                            event(1, "start", 4.5), event(1, "end", 5.5)]}
    for i in (1, 2, 3):
        stamps = [float(s) for s in np.arange(0, 100) * 0.1 if i != 2 or not 4.0 <= s < 5.0]
        topics[wire.telemetry_key(fleet, i)] = [(int((wall0 + s) * 1e9), tel(i, k, s)) for k, s in enumerate(stamps)]
    rows = {r["fault"]: r for r in fault_report(topics, chain, np.full(T, 0.005), np.full(T, 1.0), t, frames)}
    assert (rows[0]["detect_s"], rows[0]["rejected_total"]) == (pytest.approx(0.1), 40)
    assert (rows[1]["detect_s"], rows[1]["rejected_total"]) == (pytest.approx(0.5), 45)


def test_what_goes_on_is_asked_by_kind(chain):
    from deploy.faults import Action, FaultInjector

    launcher, session = _FleetOfThree(chain), _Session()
    inj = FaultInjector(launcher, session)
    inj.actions.append(Action(0, "restart_router", 1.0, 0.5, planned=True))
    assert not inj.going_on("restart_router")
    inj.actions[0].started = True
    assert inj.going_on("restart_router") and not inj.going_on("kill")
    inj.actions[0].ended = True
    assert not inj.going_on("restart_router")


def test_faults_asked_for_the_time_a_paused_lockstep_world_is_at_are_each_held_and_started(chain):
    """(From a review, in a fleet too.) The world and the launcher's side wired in one process:
    the user paused the world at S, and two faults are asked for S, a kill for 1 s, then, once
    its hold is released (the world still paused), a drop for 1 s too. Both are held for and
    start at S. Before, the launcher asked the world again for the kill's (S, 1 s) after the
    release, the world listed S late, and the drop was refused in a race with the world's yes
    (the world held for it all the same); a drop of the kill's very (at, duration) was taken for
    the kill asked again and refused every time."""
    from agents import wire
    from deploy.faults import FaultInjector, detail_of
    from mocap_sim import process as mocap_process

    world = mocap_process.MocapNode(chain, lockstep=True, hold_for_faults=True)
    mocap_key = wire.ctl_mocap_key("default")

    class Wired(_Session):  # the launcher's puts on the mocap's key reach the world at once
        def put(self, key, data):
            super().put(key, data)
            if key == mocap_key:
                world.on_ctl(_Sample(mocap_key, data))

    launcher, session = _FleetOfThree(chain), Wired()
    launcher.holds_for_faults = True
    inj = FaultInjector(launcher, session)
    inj.world_control = lambda action, hold=-1: session.put(mocap_key, wire.encode(wire.WorldControl(
        version=wire.PROTOCOL_VERSION, action=action, hold=hold)))
    loop = _HoldLoop(launcher, inj, settle_s=0.0)  # (its waits cut to nothing)

    def tick():
        with world.lock:  # (as MocapNode.run: the hold and the frame's pause in one hold of the lock)
            world._maybe_hold()
            paused = world._frame_paused()
        f = world.make_frame(0.0, paused=paused)
        st = launcher.status
        st.t, st.hold, st.holds, st.holds_late = f.stamp, f.hold, tuple(f.holds), tuple(f.holds_late)
        st.frames += 1
        inj.poll()
        loop._release_hold()
        if not f.paused:
            world.world.step(world.dt)
            world.t = world.world.tick * world.dt
        world.tick += 1
        return f

    def request(kind, robot, request_id, peer=-1):
        inj._on_request(_Sample(wire.ctl_launcher_key("default"), wire.encode(wire.FaultRequest(
            version=wire.PROTOCOL_VERSION, kind=kind, robot=robot, peer=peer, duration=1.0, at=at,
            request=request_id))))

    for _ in range(3):
        tick()
    world.on_ctl(_Sample(mocap_key, wire.encode(wire.WorldControl(version=wire.PROTOCOL_VERSION, action="pause"))))
    at = tick().stamp
    request("kill", 3, 1)
    frames = [tick() for _ in range(6)]
    assert any(f.hold >= 0 for f in frames) and frames[-1].hold < 0 and frames[-1].holds_late == []
    request("drop_link", 1, 2, peer=2)
    frames = [tick() for _ in range(6)]
    assert all(f.paused and f.stamp == at for f in frames) and frames[-1].holds_late == []
    events = [(e.request, e.phase, detail_of(e)) for e in _decoded(session)]
    assert [(r, p) for r, p, _ in events] == [(1, "scheduled"), (1, "start"), (2, "scheduled"), (2, "start")], events
    assert world.holds == 2  # one hold at S for each, none for a fault refused


class _HoldLoop:
    """The launcher's part that releases the world's holds (Launcher._release_hold), around a
    stand-in launcher and its FaultInjector, with a hold's settling of ``settle_s``."""

    RELEASE_RETRY_S, HOLD_TOKENS_WAIT_S = 0.5, 10.0

    def __init__(self, launcher, inj, settle_s: float) -> None:
        from deploy.launch import Launcher

        self.HOLD_SETTLE_S = settle_s
        self._release = Launcher._release_hold
        self.status, self.injector = launcher.status, inj
        self._hold_seen = self._release_at = self._settled_after = None
        self._released = -1

    def _release_hold(self) -> None:
        self._release(self)

    def _tokens_disagree(self):
        return []


def test_a_request_for_a_time_the_run_never_reached_gets_a_note_at_the_end():
    # `formation fault drop_link --link 2 3 --at 60` was answered "scheduled"; the run stopped by
    # Ctrl-C at 59.8 s left it out of the fault report without a word
    from deploy.faults import Action, not_started_note

    actions = [Action(0, "drop_link", 15.0, 5.0, 1, 2, started=True, ended=True),  # (it happened)
               Action(1, "kill", 70.0, 0.0, 3, planned=True),  # (the plan's: said before the run)
               Action(2, "kill", 40.0, 5.0, 2, scheduled=True, cancelled=True),  # (refused: its answer said so)
               Action(3, "drop_link", 60.0, 2.0, 2, 3, scheduled=True)]
    assert not_started_note(actions, 59.8) == ("note: fault 3 (drop_link 2-3 for 2 s at t = 60 s) had not started when "
                                               "the run ended (t = 59.80 s): it is not in the fault report")
    actions.append(Action(4, "garbage", 0.0, 1.0))  # (queued before the first frame, which never came)
    assert not_started_note(actions, 0.0).startswith("note: fault 3 (drop_link 2-3 for 2 s at t = 60 s), fault 4 "
                                                     "(garbage for 1 s) had not started")
    assert not_started_note(actions[:3], 59.8) is None


def test_faults_still_going_on_at_the_end_get_a_note():
    # (a user's trial) an untimed `partition --host h1` never healed: the run without --faults
    # said only how many faults were injected
    from deploy.faults import Action, going_on_note

    actions = [Action(0, "drop_link", 15.0, 5.0, 1, 2, started=True, ended=True),
               Action(1, "partition", 20.0, 0.0, host="h1", started=True),
               Action(2, "kill", 22.0, 0.0, 3, started=True)]
    assert going_on_note(actions) == ("note: fault 1 (partition host h1), fault 2 (kill robot 3) were still going on "
                                      "when the run ended (a partition is healed for the shutdown)")
    assert going_on_note(actions[:1]) is None


def test_the_first_of_two_overlapping_partitions_to_end_leaves_the_robot_cut_off(chain):
    """Two partitions of follower 2 (one for 20 s, one for good): the first to end used to heal it
    while the other went on, so the report showed a partition running and the robot was back
    (as overlapping link drops, fixed before)."""
    from deploy.faults import Action, FaultInjector

    class Fleet(_FleetOfThree):
        netns = True

        def __init__(self, sc):
            super().__init__(sc)
            self.cut = set()

        def partition(self, i):
            self.calls.append(("partition", i))
            self.cut.add(i)

        def heal(self, i):
            self.calls.append(("heal", i))
            self.cut.discard(i)

    launcher, session = Fleet(chain), _Session()
    inj = FaultInjector(launcher, session)
    inj.actions += [Action(0, "partition", 1.0, 20.0, robot=2), Action(1, "partition", 2.0, 0.0, robot=2)]
    for t in (1.0, 2.0, 21.0):
        launcher.status.t = t
        inj.poll()
    assert _events(session) == [(0, "partition", "start"), (1, "partition", "start"), (0, "partition", "end")]
    assert launcher.cut == {2} and inj.partitioned() == {2}


def test_a_kills_max_E_lasts_until_its_follower_is_back_and_a_cut_recordings_fault_looks_back_its_planned_time(chain):
    """(From a user's trial) a kill of 5 s whose new process was back 1 s after its end: E went on
    growing until then, and its "max E during" was the value at the kill's end (44 % low). A
    recording cut 2.7 s into a 10 s fault took 2.7 s for its "max E before" (its start event now
    carries the duration)."""
    import json

    import numpy as np

    from agents import wire
    from deploy.faults import fault_report
    from deploy.record import to_json_obj

    dt, T = 0.01, 1000
    t = np.arange(T) * dt
    wall0 = 1000.0
    frames = [{"seq": k, "stamp": k * dt, "wall": wall0 + k * dt, "bodies": []} for k in range(T)]
    V, fleet = wire.PROTOCOL_VERSION, chain.spec.fleet

    def event(fault, kind, phase, stamp, robot=-1, detail=""):
        return (0, to_json_obj(wire.FaultEvent(version=V, seq=0, stamp=stamp, wall=wall0 + stamp, fault=fault,
                                               kind=kind, phase=phase, robot=robot, peer=-1, detail=detail)))

    E = np.where(t < 2.0, 0.01, np.where(t < 7.0, 1.0 + (t - 2.0), np.where(t < 8.0, 6.0 + (t - 7.0), 0.005)))
    E[t < 1.0] = 9.0  # (forming: higher than at any later time)
    alive = [(int((wall0 + 2.01) * 1e9), {"name": "2", "alive": False}),
             (int((wall0 + 8.0) * 1e9), {"name": "2", "alive": True})]
    topics = {wire.fault_event_key(fleet): [event(0, "kill", "start", 2.0, 2, json.dumps({"duration": 5.0})),
                                           event(0, "kill", "end", 7.0, 2),
                                           event(1, "drop_leader_link", "start", 7.3, 1, json.dumps({"duration": 10.0}))],
              f"{wire.fleet_prefix(fleet)}/alive": alive}
    rows = fault_report(topics, chain, E, np.full(T, 1.0), t, frames)
    kill, drop = rows
    assert kill["back_after_s"] == 6.0 and kill["max_E"] == pytest.approx(7.0, abs=0.02), kill
    # 10 s back from 7.3 s reaches the forming (over the 2.7 s left in the file: 6.29)
    assert drop["end_s"] is None and drop["max_E_before"] == 9.0, drop


def test_a_timed_faults_start_event_says_its_duration(chain):
    """(What the report of a recording cut mid-fault reads, above.) A fault for good says none."""
    from deploy.faults import Action, FaultInjector, detail_of

    launcher, session = _FleetOfThree(chain), _Session()
    inj = FaultInjector(launcher, session)
    inj.actions += [Action(0, "drop_link", 1.0, 5.0, robot=1, peer=2, planned=True),
                    Action(1, "drop_link", 1.0, 0.0, robot=2, peer=3, planned=True)]
    launcher.status.t = 1.0
    inj.poll()
    starts = [e for e in _decoded(session) if e.phase == "start"]
    assert [detail_of(e).get("duration") for e in starts] == [5.0, None]


def test_a_partition_shorter_than_the_lease_is_not_back_at_a_later_kills_restart(chain):
    """(From a review) a partition of 2-3 s that took no token away took the token's return from a
    kill at 5-7 s for its own: back after 6 s, and its max E over the kill's window."""
    import numpy as np

    from agents import wire
    from deploy.faults import fault_report
    from deploy.record import to_json_obj

    dt, T = 0.01, 1000
    t = np.arange(T) * dt
    wall0 = 1000.0
    frames = [{"seq": k, "stamp": k * dt, "wall": wall0 + k * dt, "bodies": []} for k in range(T)]
    V, fleet = wire.PROTOCOL_VERSION, chain.spec.fleet

    def event(fault, kind, phase, stamp, robot):
        return (0, to_json_obj(wire.FaultEvent(version=V, seq=0, stamp=stamp, wall=wall0 + stamp, fault=fault,
                                               kind=kind, phase=phase, robot=robot, peer=-1)))

    E = np.where((t >= 7.0) & (t < 8.0), 5.0, 0.01)
    alive = [(int((wall0 + 5.01) * 1e9), {"name": "2", "alive": False}),
             (int((wall0 + 8.0) * 1e9), {"name": "2", "alive": True})]
    topics = {wire.fault_event_key(fleet): [event(0, "partition", "start", 2.0, 2), event(0, "partition", "end", 3.0, 2),
                                           event(1, "kill", "start", 5.0, 2), event(1, "kill", "end", 7.0, 2)],
              f"{wire.fleet_prefix(fleet)}/alive": alive}
    partition, kill = fault_report(topics, chain, E, np.full(T, 1.0), t, frames)
    assert "back_after_s" not in partition and partition["max_E"] == 0.01, partition
    assert kill["back_after_s"] == 3.0 and kill["max_E"] == 5.0, kill


TWO_HOSTS = """
[deploy]
hosts = ["h0", "h1"]
placement = { "mocap" = "h0", "leader" = "h0", "follower-1" = "h0", "follower-2" = "h1", "follower-3" = "h1" }
"""


def parse_two_hosts(overrides=(), text=TWO_HOSTS):
    from pathlib import Path

    from deploy.scenario import parse_scenario

    base = (Path(__file__).resolve().parents[2] / "deploy" / "scenarios" / "paper-formation.toml").read_text()
    return parse_scenario(base + text, "lab.toml", list(overrides))


@pytest.fixture(scope="module")
def two_hosts():
    return parse_two_hosts()


def test_a_partition_of_a_host_is_checked_and_cuts_off_what_is_behind_it(two_hosts, chain):
    """A partition may name a host of [deploy] hosts instead of a robot: its uplink is cut, so the
    first host (the launcher's and the recorder's) no longer hears the robots behind it, and the
    followers on the other side of the leader lose it."""
    assert two_hosts.fault_target_problem("partition", -1, -1, "h1") is None
    assert two_hosts.fault_target_problem("heal", -1, -1, "h0") is None
    assert two_hosts.fault_target_problem("partition", -1, -1, "h7") == (
        "partition needs a host of [deploy] hosts (h0, h1), got 'h7'")
    assert two_hosts.fault_target_problem("kill", -1, -1, "h1") == "kill takes no host (a partition or heal does)"
    assert two_hosts.fault_target_problem("partition", 2, -1, "h1") == "partition takes a robot or a host, not both"
    assert chain.fault_target_problem("partition", -1, -1, "h0") == (
        "partition of a host needs a fleet over several hosts ([deploy] hosts): on one (h0) nothing is on the other "
        "side of its uplink")
    assert two_hosts.robots_on("h1") == [2, 3] and two_hosts.robots_on("h0") == [0, 1]
    assert two_hosts.unseen_behind("h1") == [2, 3] and two_hosts.unseen_behind("h0") == [2, 3]
    # the chain leader -> 1, 1-2, 2-3 cut between 1 and 2 whichever side is cut; a follower's own
    # partition on top cuts its links too (2, pinned as well, alone behind h1: 3 still hears it)
    assert two_hosts.cut_off_by([("partition", -1, -1, "h1")]) == [2, 3]
    assert two_hosts.cut_off_by([("partition", -1, -1, "h0")]) == [2, 3]
    from deploy.overrides import set_arg

    pinned = parse_two_hosts([set_arg("graph.pinned=[1, 2]")])
    assert pinned.cut_off_by([("partition", -1, -1, "h1")]) == [2, 3]
    assert pinned.cut_off_by([("partition", 2, -1)]) == [3]
    assert pinned.cut_off_by([("partition", -1, -1, "h0")]) == [2, 3]
    assert pinned.cut_off_by([("partition", -1, -1, "h1"), ("partition", 3, -1)]) == [2]  # (3 not counted: gone)
    # the world on the far side from the first host (the launcher's clock) is refused
    mocap_h1 = parse_two_hosts(text=TWO_HOSTS.replace('"mocap" = "h0"', '"mocap" = "h1"'))
    assert mocap_h1.fault_target_problem("partition", -1, -1, "h1") == (
        "partition of host h1 would cut the world (the mocap, on h1) off the first host h0, where the launcher times "
        "the faults by its frames: with the mocap on h1, no host of this fleet can be cut; place it on h0")
    assert mocap_h1.fault_target_problem("partition", -1, -1, "h0") is not None
    three = parse_two_hosts(text=TWO_HOSTS.replace('["h0", "h1"]', '["h0", "h1", "h2"]').replace(
        '"mocap" = "h0"', '"mocap" = "h1"'))
    assert three.fault_target_problem("partition", -1, -1, "h1").endswith(": cut h2, or place the mocap on h0")
    assert three.fault_target_problem("partition", -1, -1, "h2") is None
    assert mocap_h1.fault_target_problem("heal", -1, -1, "h1") is None


def test_a_plans_host_partition_is_checked_in_one_line(scenarios_dir):
    from deploy.scenario import ScenarioError, parse_scenario

    text = (scenarios_dir / "paper-formation.toml").read_text()

    def problem(extra, deploy=TWO_HOSTS):
        with pytest.raises(ScenarioError) as err:
            parse_scenario(text + deploy + extra, "lab.toml")
        return str(err.value)

    ok = parse_scenario(text + TWO_HOSTS + '\n[[faults]]\nat = 5.0\nkind = "partition"\nhost = "h1"\nduration = 2.0\n',
                        "lab.toml")
    assert ok.plan_cut_off_warnings() == [
        "lab.toml: $.faults[0] (partition at 5 s for 2 s) leaves followers 2, 3 with no path to the leader: their "
        "observers dead-reckon the leader meanwhile (Assumption 1 does not hold)"]
    assert problem('\n[[faults]]\nat = 5.0\nkind = "partition"\nhost = "h3"\n') == (
        "lab.toml: $.faults[0].host: partition needs a host of [deploy] hosts (h0, h1), got 'h3'")
    assert problem('\n[[faults]]\nat = 5.0\nkind = "partition"\nhost = "h1"\nrobot = 2\n') == (
        "lab.toml: $.faults[0].host: partition takes robot or host, not both")
    assert problem('\n[[faults]]\nat = 5.0\nkind = "kill"\nhost = "h1"\nrobot = 2\n') == (
        "lab.toml: $.faults[0].host: kill takes no host (it takes robot)")
    assert problem('\n[[faults]]\nat = 5.0\nkind = "partition"\nhost = "h0"\n', deploy="") == (
        "lab.toml: $.faults[0].host: partition of a host needs a fleet over several hosts ([deploy] hosts): on one "
        "(h0) nothing is on the other side of its uplink")


def test_a_host_partition_is_cut_and_healed_and_its_robots_are_not_waited_for(two_hosts):
    """The injector cuts and heals the host (not a robot), its events name the host in their
    detail, the robots behind it count as partitioned (a router restart, a lockstep hold do not
    wait for their tokens), and a heal of that host, or of every partition, undoes it; a heal of
    a robot does not."""
    from agents import wire
    from deploy.faults import FaultInjector, detail_of

    class Fleet(_FleetOfThree):
        netns = True

        def partition_host(self, host):
            self.calls.append(("partition_host", host))

        def heal_host(self, host):
            self.calls.append(("heal_host", host))

    launcher, session = Fleet(two_hosts), _Session()
    inj = FaultInjector(launcher, session)
    key = wire.ctl_launcher_key("default")

    def ask(kind, robot=-1, host=""):
        inj._on_request(_Sample(key, wire.encode(wire.FaultRequest(version=wire.PROTOCOL_VERSION, kind=kind,
                                                                    robot=robot, host=host, request=7))))
        inj.poll()

    ask("partition", host="h1")
    assert launcher.calls == [("partition_host", "h1")] and inj.partitioned() == {2, 3}
    ask("heal", robot=2)  # (no partition of robot 2: refused)
    ask("heal", host="h0")
    ask("heal", host="h1")
    assert launcher.calls == [("partition_host", "h1"), ("heal_host", "h1")] and inj.partitioned() == set()
    ask("partition", host="h1")
    ask("heal")
    assert launcher.calls[-1] == ("heal_host", "h1")
    import msgspec

    events = [msgspec.msgpack.Decoder(wire.FaultEvent).decode(b) for b in session.pub.sent]
    assert [(e.phase, e.robot) for e in events] == [("start", -1), ("refused", 2), ("refused", -1), ("end", -1),
                                                    ("start", -1), ("end", -1)]
    assert detail_of(events[0]) == {"host": "h1", "cut_off": [2, 3]}
    assert detail_of(events[1]) == {"reason": "no partition of that target is going on; robot 2 is on host h1, whose "
                                              "partition (fault 0) goes on: heal --host h1"}
    assert detail_of(events[2]) == {"reason": "no partition of that target is going on", "host": "h0"}
    assert all(detail_of(e).get("host") == "h1" for e in events if e.phase in ("start", "end"))


def _partition_run(robot, detail=""):
    """A 6 s run of 10 ms frames (wall clock from 1000 s) and a maker of fault 0's partition
    events of ``robot`` (-1: a host's, named in ``detail``): (t, frames, event, wall0, T)."""
    import numpy as np

    from agents import wire
    from deploy.record import to_json_obj

    dt, T, wall0 = 0.01, 600, 1000.0
    t = np.arange(T) * dt
    frames = [{"seq": k, "stamp": k * dt, "wall": wall0 + k * dt, "bodies": []} for k in range(T)]

    def event(phase, stamp):
        return (0, to_json_obj(wire.FaultEvent(version=wire.PROTOCOL_VERSION, seq=0, stamp=stamp, wall=wall0 + stamp,
                                               fault=0, kind="partition", phase=phase, robot=robot, peer=-1,
                                               detail=detail)))

    return t, frames, event, wall0, T


def test_the_report_of_a_host_partition_waits_for_every_robot_behind_it(two_hosts):
    import numpy as np

    from agents import wire
    from deploy.faults import fault_report, format_report
    from deploy.record import to_json_obj

    t, frames, event, wall0, T = _partition_run(-1, '{"host": "h1", "duration": 1.0}')
    dt = float(t[1])
    fleet = two_hosts.spec.fleet

    alive = [(int((wall0 + w) * 1e9), {"name": n, "alive": up})
             for w, n, up in [(1.2, "2", False), (1.3, "3", False), (2.4, "2", True), (2.9, "3", True)]]
    topics = {wire.fault_event_key(fleet): [event("start", 1.0), event("end", 2.0)],
              f"{wire.fleet_prefix(fleet)}/alive": alive}
    (row,) = fault_report(topics, two_hosts, np.full(T, 0.005), np.full(T, 1.0), t, frames)
    assert (row["host"], row["robot"], row["liveliness_gone_ms"], row["back_after_s"]) == ("h1", None, 200.0, 1.9)
    assert row["detect_s"] == 0.2 and "never_back" not in row
    assert "| 0 | partition | host h1 | 1.00 | 2.00 |" in format_report([row])
    # follower 1 (h0) sees its link from 2 (h1) stale sooner than the tokens go
    topics[wire.telemetry_key(fleet, 1)] = [(0, {"stamp": k * dt, "links": [
        {"peer": 2, "state": "stale" if 1.1 <= k * dt < 2.1 else "fresh"}], "watchdog": "ok", "rejected": 0})
        for k in range(T)]
    (row,) = fault_report(topics, two_hosts, np.full(T, 0.005), np.full(T, 1.0), t, frames)
    assert row["detect_s"] == row["neighbour_stale_after_s"] == 0.1
    alive.pop()  # follower 3 never heard again
    (row,) = fault_report(topics, two_hosts, np.full(T, 0.005), np.full(T, 1.0), t, frames)
    assert "back_after_s" not in row and row["never_back"] is True
    # ... because a kill for good stopped it during the cut: that is the kill's, the host is back
    topics[wire.fault_event_key(fleet)].append((0, to_json_obj(wire.FaultEvent(
        version=wire.PROTOCOL_VERSION, seq=0, stamp=1.5, wall=wall0 + 1.5, fault=1, kind="kill", phase="start",
        robot=3, peer=-1, detail=""))))
    host_row, kill_row = fault_report(topics, two_hosts, np.full(T, 0.005), np.full(T, 1.0), t, frames)
    assert host_row["back_after_s"] == 1.4 and "never_back" not in host_row and kill_row["kind"] == "kill"


def test_a_host_request_takes_only_its_hosts_events_for_an_answer():
    """Events without a request id (the plan's, a timed end) are matched by kind and target: a
    host's request (robot -1) took a plan's partition of robot 2 for its answer."""
    from agents import wire
    from deploy.commands.fault import answers_request

    V = wire.PROTOCOL_VERSION

    def event(phase, robot=-1, host=""):
        return wire.FaultEvent(version=V, seq=1, stamp=1.0, wall=0.0, fault=0, kind="partition", phase=phase,
                               robot=robot, detail=f'{{"host": "{host}"}}' if host else "")

    cut_h1 = wire.FaultRequest(version=V, kind="partition", host="h1")
    heal_h1 = wire.FaultRequest(version=V, kind="heal", host="h1")
    heal_2 = wire.FaultRequest(version=V, kind="heal", robot=2)
    heal_all = wire.FaultRequest(version=V, kind="heal")
    assert answers_request(event("start", host="h1"), cut_h1) and not answers_request(event("start", 2), cut_h1)
    assert not answers_request(event("start", host="h0"), cut_h1)
    assert answers_request(event("end", host="h1"), heal_h1) and not answers_request(event("end", 2), heal_h1)
    assert answers_request(event("end", 2), heal_2) and not answers_request(event("end", host="h1"), heal_2)
    assert answers_request(event("end", 2), heal_all) and answers_request(event("end", host="h1"), heal_all)
    assert answers_request(event("refused", host="h1"), cut_h1) and not answers_request(event("refused", 2), cut_h1)


def test_a_token_that_goes_just_after_a_short_partitions_heal_is_the_partitions_and_its_return_is_looked_for(chain):
    """(From a user's trial) a partition of 1 s of wall time healed before the lease ran out: the
    token went after the heal, so the report had its liveliness_gone_ms but neither back_after_s
    nor never_back. A token going within PARTITION_GONE_AFTER_S of the heal is the partition's."""
    import numpy as np

    from agents import wire
    from deploy.faults import PARTITION_GONE_AFTER_S, fault_report

    t, frames, event, wall0, T = _partition_run(2)
    fleet = chain.spec.fleet

    def row(gone_at, back_at):
        alive = [(int((wall0 + gone_at) * 1e9), {"name": "2", "alive": False}),
                 (int((wall0 + back_at) * 1e9), {"name": "2", "alive": True})]
        topics = {wire.fault_event_key(fleet): [event("start", 1.0), event("end", 1.5)],
                  f"{wire.fleet_prefix(fleet)}/alive": alive}
        (r,) = fault_report(topics, chain, np.full(T, 0.005), np.full(T, 1.0), t, frames)
        return r

    r = row(1.8, 2.6)
    assert (r["liveliness_gone_ms"], r["back_after_s"]) == (800.0, 1.6) and "never_back" not in r
    late = row(1.5 + PARTITION_GONE_AFTER_S + 0.5, 4.8)  # (gone long after: something else took it)
    assert "liveliness_gone_ms" not in late and "back_after_s" not in late
