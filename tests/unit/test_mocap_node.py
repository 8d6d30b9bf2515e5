"""The mocap process's bookkeeping, without a router: the run's closest approach, and the holds
of a lockstep run's fault plan."""

from __future__ import annotations

import numpy as np
import pytest

from agents import wire
from deploy.scenario import Scenario, load_scenario
from mocap_sim import metrics
from mocap_sim import process as mocap_process


def test_the_mocap_counts_the_runs_closest_approach_as_the_simulator_does(scenarios_dir):
    """The run's min distance and collision frames (what `formation run` ends with) over robot pairs
    and robot-obstacle pairs, the same numbers as mocap_sim.metrics.min_distance."""
    sc = load_scenario(scenarios_dir / "paper-avoidance.toml")  # 4 robots, 2 obstacles
    node = mocap_process.MocapNode(sc)
    rng = np.random.default_rng(5)
    expected, hits = np.inf, 0
    for _ in range(200):
        node.world.robots[0, :, :2] = rng.uniform(-1.5, 1.5, size=(4, 2))
        node._track_distance()
        d = float(metrics.min_distance(node.world.robots[0, :, :2], sc.obstacle_positions))
        expected, hits = min(expected, d), hits + (d < sc.spec.apf.r)
    assert node.min_distance == pytest.approx(expected, rel=1e-12)
    assert node.collision_frames == hits > 0
    stats = node.stats()
    assert stats["min_distance_m"] == node.min_distance and stats["collision_frames"] == hits


class _Ctl:
    """A control sample as zenoh hands it to MocapNode.on_ctl."""

    def __init__(self, key, msg):
        self.key_expr, self.payload, self._bytes = key, self, wire.encode(msg)

    def to_bytes(self):
        return self._bytes


def test_a_lockstep_world_holds_at_each_fault_of_its_plan_until_released(scenarios_dir):
    """With --hold-for-faults the world holds at the first frame at or after each fault's time, and
    at the first at or after its end (at + duration), until the launcher releases that hold; a
    release of another hold does nothing. Without --lockstep it never holds."""
    import msgspec

    from deploy.scenario import FaultSpec

    base = load_scenario(scenarios_dir / "paper-formation.toml")
    plan = [FaultSpec(at=0.05, kind="drop_link", link=(1, 2), duration=0.03),
            FaultSpec(at=0.05, kind="blind", robot=2, duration=0.0)]
    sc = Scenario(msgspec.structs.replace(base.spec, faults=plan))
    assert not mocap_process.MocapNode(sc, hold_for_faults=True).hold_at  # real time: no holds
    node = mocap_process.MocapNode(sc, lockstep=True, hold_for_faults=True)
    key = wire.ctl_mocap_key(sc.spec.fleet)

    def release(hold):
        node.on_ctl(_Ctl(key, wire.WorldControl(version=wire.PROTOCOL_VERSION, action="release", hold=hold)))

    held = []
    for tick in range(12):
        node.t = tick * node.dt
        node._maybe_hold()
        frame = node.make_frame(0.0)
        if frame.hold >= 0:
            assert frame.paused
            held.append((tick, frame.hold))
            release(frame.hold + 1)  # not this hold: still held
            assert node.make_frame(0.0).hold == frame.hold
            release(frame.hold)
        assert not node.make_frame(0.0).paused
    assert held == [(5, 0), (8, 1)]  # at 0.05 (both faults), and 0.03 later (the drop's end)


def test_a_fault_between_two_frames_ends_on_the_tick_the_simulator_ends_it(scenarios_dir):
    """A plan's fault whose `at` falls between two frames: the world holds for its end at the first
    frame at or after at + duration, the tick of the launcher's end (Action.end_t) and of
    `formation sim`'s. It held `duration` after the frame it started on, a tick late here (9), and
    the launcher met the end on whatever tick its loop saw first. A fault that is over before its
    first frame ends in its start's hold."""
    import msgspec

    from deploy.scenario import FaultSpec
    from mocap_sim.simfaults import _first_tick_at

    base = load_scenario(scenarios_dir / "paper-formation.toml")
    plan = [FaultSpec(at=0.041, kind="drop_link", link=(1, 2), duration=0.031),
            FaultSpec(at=0.101, kind="drop_link", link=(2, 3), duration=0.004)]
    node = mocap_process.MocapNode(Scenario(msgspec.structs.replace(base.spec, faults=plan)), lockstep=True,
                                   hold_for_faults=True)
    assert node.dt == 0.01
    held = []
    for tick in range(20):
        node.t = tick * node.dt
        node._maybe_hold()
        if node.make_frame(0.0).hold >= 0:
            held.append(tick)
            node.on_ctl(_Ctl(wire.ctl_mocap_key(base.spec.fleet),
                             wire.WorldControl(version=wire.PROTOCOL_VERSION, action="release", hold=node.hold)))
    sim_ticks = sorted({_first_tick_at(f.at, node.dt) for f in plan} | {_first_tick_at(f.at + f.duration, node.dt)
                                                                        for f in plan})
    assert held == sim_ticks == [5, 8, 11]


def test_a_lockstep_world_holds_for_a_fault_requested_for_a_time_to_come(scenarios_dir, caplog):
    """WorldControl hold_at (the launcher's, for `formation fault --at`): held at the first frame
    at or after it and `duration` later, as for the plan; asked again (the launcher repeats it
    until the world is there) it is taken once; a time already past is not held, and said."""
    import logging

    base = load_scenario(scenarios_dir / "paper-formation.toml")
    node = mocap_process.MocapNode(base, lockstep=True, hold_for_faults=True)
    key = wire.ctl_mocap_key(base.spec.fleet)

    def ctl(**kw):
        node.on_ctl(_Ctl(key, wire.WorldControl(version=wire.PROTOCOL_VERSION, **kw)))

    held, listed = [], []
    with caplog.at_level(logging.WARNING, logger="formation.mocap"):
        for tick in range(12):
            node.t = tick * node.dt
            if tick in (1, 2):
                ctl(action="hold_at", at=0.045, duration=0.03)  # (the second: the launcher asking again)
            if tick == 6:
                ctl(action="hold_at", at=0.02)  # too late
            node._maybe_hold()
            frame = node.make_frame(0.0)
            listed.append((frame.holds, frame.holds_late))
            if frame.hold >= 0:
                held.append(tick)
                ctl(action="release", hold=frame.hold)
    assert held == [5, 8]  # the first frame at or after 0.045 s, then 0.03 s after it
    assert [r.getMessage() for r in caplog.records if "too late" in r.getMessage()] == [
        "mocap: a hold at t = 0.020 s asked for at t = 0.060 s: too late, not held (the launcher refuses the fault it "
        "is for)"]
    # the frames say so (the launcher's answer to `formation fault --at` waits for it): the hold
    # taken, from the frame after the request to its release (its own held frame included), and
    # the one heard of too late
    assert listed == [([], [])] + [([0.045], [])] * 5 + [([], [0.02])] * 6
    real_time = mocap_process.MocapNode(base, hold_for_faults=True)
    real_time.on_ctl(_Ctl(key, wire.WorldControl(version=wire.PROTOCOL_VERSION, action="hold_at", at=1.0)))
    assert real_time.hold_at == []


def test_a_command_for_a_frame_before_a_reset_does_not_drive_the_new_world(scenarios_dir):
    """Tick numbers run on across a reset, so a late command answering the old world's last frame
    passed every age check and drove the fresh world's first steps (commands computed for the
    poses before the reset)."""
    sc = load_scenario(scenarios_dir / "paper-formation.toml")
    node = mocap_process.MocapNode(sc)
    key = wire.cmd_key(sc.spec.fleet, 1)

    def command(seq, v):
        msg = wire.Command(version=wire.PROTOCOL_VERSION, sender=1, seq=seq, stamp=seq * 0.01, wall=0.0, v=v, w=0.0,
                           frame_wall=0.0)
        node.on_cmd(_Ctl(key, msg))

    node.tick = 10  # the old world's frame 10 is out; robot 1 answered frame 9
    command(9, 0.3)
    assert node.commands_for_step()[0][1] == 0.3
    node.tick = 11  # stepped; then "Reset world": frame 11 is the new world's first
    node.reset()
    command(10, 0.5)  # late, for the old world's frame 10
    assert node.commands_for_step()[0][1] == 0.0
    command(11, 0.2)  # the new world's first frame
    assert node.commands_for_step()[0][1] == 0.2


def test_a_mocap_told_to_wait_forever_waits_for_every_robot_and_says_who_is_missing(scenarios_dir, monkeypatch,
                                                                                    caplog):
    """`--start-timeout forever` (what `formation hosts` writes: robots on other machines are
    started by hand): no limit, a line every 10 s naming the robots not alive yet, and the first
    frame once they all are. (It started without them after 30 s, unlike the README.)"""
    import logging

    from agents.transport import StopFlag
    from deploy.argtypes import seconds_or_forever

    assert seconds_or_forever("forever") == float("inf") and seconds_or_forever("0") == 0.0
    sc = load_scenario(scenarios_dir / "paper-formation.toml")
    node = mocap_process.MocapNode(sc, start_timeout_s=float("inf"))
    clock = {"t": 0.0, "calls": 0}

    def fake_monotonic():  # 3 s a look: after a 10-minute wait every robot comes up
        clock["t"] += 3.0
        clock["calls"] += 1
        if clock["t"] > 600.0:
            node.presence.alive.update({"0", "1", "2", "3"})
        return clock["t"]

    monkeypatch.setattr(mocap_process.time, "monotonic", fake_monotonic)
    node.presence.alive.update({"0", "2"})
    stop = StopFlag(install=False)
    with caplog.at_level(logging.INFO, logger="formation.mocap"):
        node._wait_for_robots(stop)
    import re

    waiting = [r.getMessage() for r in caplog.records if r.getMessage().startswith("waiting for")]
    said = [int(re.fullmatch(r"waiting for 1, 3 to be alive \((\d+) s so far\)", w).group(1)) for w in waiting]
    assert len(said) >= 30 and said[0] >= 10 and all(b - a >= 10 for a, b in zip(said, said[1:]))
    assert caplog.records[-1].getMessage() == "all of 0, 1, 2, 3 alive: starting"
    assert not any("starting without" in r.getMessage() for r in caplog.records)


@pytest.mark.parametrize("bad, said", [("never", "'never' is not a number, or forever"),
                                       ("-1", "-1 is out of range: give a number in [0, 1e+06], or forever")])
def test_a_start_timeout_that_is_no_wait_says_forever_is_one_too(bad, said):
    """`--start-timeout never` said "'never' is not a number", of forever (what `formation hosts`
    writes on the world's and the bridge's lines) nothing."""
    import argparse

    from deploy.argtypes import seconds_or_forever

    with pytest.raises(argparse.ArgumentTypeError) as caught:
        seconds_or_forever(bad)
    assert str(caught.value) == said


def test_a_frame_with_a_body_beyond_the_wire_is_not_made(scenarios_dir):
    """Every receiver would drop it (wire.Coord): make_frame refuses it, naming the body."""
    sc = load_scenario(scenarios_dir / "paper-avoidance.toml")
    node = mocap_process.MocapNode(sc)
    node.world.robots[0, 2, :2] = (3.0, -10000.5)
    node.world.robots[0, 3, 2] = np.nan
    with pytest.raises(mocap_process.WorldOutOfRange, match=r"^tick 0, t = 0\.000 s: body 2 is at \(3, -10000\.5\), "
                                                            r"not within the \+-10000 m a frame carries \(and 1 other "
                                                            r"body\): "):
        node.make_frame(0.0)
    node.world.robots[0, 2:, :] = 0.0
    node.world.step(node.dt)  # (a frame is made once a tick)
    node.world.robots[0, 3, 2] = np.nan  # the heading alone is what is wrong
    with pytest.raises(mocap_process.WorldOutOfRange, match=r"body 3 has a heading of nan: ending the run"):
        node.make_frame(0.0)
    node.world.robots[0, 3, 2] = 0.0
    node.world.step(node.dt)
    assert len(node.make_frame(0.0).bodies) == sc.n_bodies  # in range: fine


def test_commands_on_keys_of_no_robot_of_the_world_are_counted_and_logged(scenarios_dir, caplog):
    """The mocap subscribes to robot/*/cmd: a command on the key of a robot the world does not have
    (robot 7 of a fleet of 4, robot/01, robot/abc) is dropped, and counted in its statistics and
    logged, as every other drop (it was dropped silently); robot 1's own key still drives it."""
    import logging

    sc = load_scenario(scenarios_dir / "paper-avoidance.toml")  # robots 0..3
    node = mocap_process.MocapNode(sc)
    fleet = sc.spec.fleet
    prefix = wire.fleet_prefix(fleet)

    def cmd(sender, seq=0):
        return wire.Command(version=wire.PROTOCOL_VERSION, sender=sender, seq=seq, stamp=0.0, wall=0.0, v=0.5,
                            w=0.0, frame_wall=0.0)
    with caplog.at_level(logging.WARNING, logger="formation.mocap"):
        for key, sender in ((wire.cmd_key(fleet, 7), 7), (f"{prefix}/robot/01/cmd", 1), (f"{prefix}/robot/abc/cmd", 1)):
            node.on_cmd(_Ctl(key, cmd(sender)))
    assert node.cmd == {}
    assert node.stats()["rejected"] == 3
    assert sum("robot/01/cmd" in r.getMessage() for r in caplog.records) == 1
    node.on_cmd(_Ctl(wire.cmd_key(fleet, 1), cmd(1)))
    assert node.cmd[1].v == 0.5 and node.stats()["rejected"] == 3


def test_steps_a_live_robot_stood_still_for_want_of_a_fresh_command_are_counted(scenarios_dir):
    """At --speed 10 the leader's commands came 12 frames late: the world stopped it in 920 of
    951 steps, and mocap-stats.json and the end of `formation run` said only that 97 % of the
    commands were late (its obstacle on the path was never reached: min distance 0.818 m, not
    0.058). Such steps are counted per robot; a robot without its token is absent, not stopped."""
    sc = load_scenario(scenarios_dir / "paper-formation.toml")
    node = mocap_process.MocapNode(sc)
    key = wire.cmd_key(sc.spec.fleet, 1)
    node.presence.alive.update({"0", "1", "2"})  # follower 3 is down

    def command(seq):
        msg = wire.Command(version=wire.PROTOCOL_VERSION, sender=1, seq=seq, stamp=seq * 0.01, wall=0.0, v=0.1,
                           w=0.0, frame_wall=0.0)
        node.on_cmd(_Ctl(key, msg))

    node.tick = 10
    command(9)
    node.commands_for_step()  # robot 1 moves; 0 and 2 have no command; 3 has no token
    node.tick = 14  # robot 1's command answers frame 9: more than 3 frames old
    node.commands_for_step()
    stats = node.stats()["robots"]
    assert [stats[str(r)]["stopped"] for r in range(4)] == [2, 1, 2, 0]


def test_the_end_of_a_run_says_when_robots_stood_still(capsys):
    """The launcher's note names the share of steps the robots stood still and the worst robot."""
    from deploy.launch import Launcher

    launcher = Launcher.__new__(Launcher)
    launcher.args = type("A", (), {"lockstep": False})()
    stats = {"all": {"missed_ratio": 0.97}, "cmd_timeout_frames": 3,
             "robots": {"0": {"stopped_ratio": 0.96}, "1": {"stopped_ratio": 0.5}}}
    launcher._late_commands_note(stats)
    lines = capsys.readouterr().out.splitlines()
    assert lines[1] == ("note: with no command from the last 3 frames the robots stood still in 73 % of their steps "
                        "(the leader in 96 %): their motion is not the scenario's; a lower --speed or --rate gets closer")
    launcher._late_commands_note({"all": {"missed_ratio": 0.5}, "robots": {"0": {"missed": 3}}})  # an older mocap's
    assert len(capsys.readouterr().out.splitlines()) == 1


def test_the_latency_statistics_keep_a_bounded_number_of_samples_for_the_whole_fleet():
    """The latency samples of mocap-stats.json are the newest of each robot, within one budget
    for the fleet: 200,000 a robot whatever the fleet size held 3.1 GiB of Python floats for 500
    followers once half an hour had passed (0.6 MiB a minute for 7 robots at 50 Hz, measured)."""
    from deploy.generate import grid_scenario_toml
    from deploy.scenario import parse_scenario

    node = mocap_process.MocapNode(parse_scenario(grid_scenario_toml(500)))
    windows = node.latency_ms.values()
    assert sum(w.size for w in windows) <= mocap_process.LATENCY_KEPT
    assert min(w.size for w in windows) >= mocap_process.LATENCY_KEPT_MIN
    w = node.latency_ms[3]
    for k in range(3 * w.size):  # the oldest go first: the statistics are those of the newest samples
        w.append(float(k))
    lat = w.values()
    assert lat.dtype == np.float64 and lat.shape == (w.size,) and lat.min() == 2 * w.size
    stats = node.stats()["robots"]["3"]
    assert stats["p50_ms"] == pytest.approx(np.percentile(np.arange(2 * w.size, 3 * w.size), 50))
    assert node.stats()["robots"]["4"]["p50_ms"] is None


def test_a_fleet_of_6_followers_keeps_200000_latency_samples_a_robot():
    """As many as before the budget was shared (about 33 minutes at 100 Hz)."""
    from deploy.generate import grid_scenario_toml
    from deploy.scenario import parse_scenario

    node = mocap_process.MocapNode(parse_scenario(grid_scenario_toml(6)))
    assert {w.size for w in node.latency_ms.values()} == {200_000}


class _Session:
    """Enough of a zenoh session for MocapNode.run: every declaration is a stub that takes any call."""

    def __getattr__(self, name):
        return lambda *args, **kwargs: _Session()


def test_each_unpaused_frame_is_answered_missed_or_absent_once(scenarios_dir):
    """mocap-stats.json splits a robot's frames into answered, missed and absent. A command that
    came after the world had counted its tick as missed (while the world stepped, on a loaded
    machine) was counted answered as well: a `--speed 5` run on a busy machine had the leader's
    answered + missed = 8007 of 8001 frames. A command counts as answered only if it came before
    the world took the tick's commands."""
    from agents.transport import StopFlag

    sc = load_scenario(scenarios_dir / "paper-formation.toml")
    node = mocap_process.MocapNode(sc, speed=1000.0, duration=0.1, start_timeout_s=0.0)
    node.presence.alive.update({"0", "1", "2"})  # follower 3 is down: absent
    key = wire.cmd_key(sc.spec.fleet, 1)
    step = node.world.step

    def step_with_a_late_command(dt):  # robot 1 answers every frame, but after the world took its commands
        msg = wire.Command(version=wire.PROTOCOL_VERSION, sender=1, seq=node.tick, stamp=node.t, wall=0.0, v=0.1,
                           w=0.0, frame_wall=node.frame_wall[node.tick])
        node.on_cmd(_Ctl(key, msg))
        step(dt)

    node.world.step = step_with_a_late_command
    node.run(_Session(), StopFlag())
    stats = node.stats()
    running = stats["ticks"] - stats["paused_frames"]
    assert running == 11  # frames at 0.00, ..., 0.10 s
    for r in range(4):
        robot = stats["robots"][str(r)]
        assert robot["answered"] + robot["missed"] + robot["absent"] == running, (r, robot)
    assert stats["robots"]["1"]["missed"] == running
    assert stats["robots"]["3"]["absent"] == running


def test_a_hold_asked_for_the_time_the_world_holds_at_is_that_hold(scenarios_dir):
    """A `formation fault --at T` that comes while the world holds at T (for the plan's fault
    there): that tick has not run, so the hold going on is for it too (listed: the launcher
    starts it before it releases the world), and its end is held for as any; not "too late"."""
    import msgspec

    from deploy.scenario import FaultSpec

    base = load_scenario(scenarios_dir / "paper-formation.toml")
    plan = [FaultSpec(at=0.03, kind="drop_link", link=(1, 2), duration=0.01)]
    node = mocap_process.MocapNode(Scenario(msgspec.structs.replace(base.spec, faults=plan)), lockstep=True,
                                   hold_for_faults=True)
    key = wire.ctl_mocap_key(base.spec.fleet)

    def ctl(**kw):
        node.on_ctl(_Ctl(key, wire.WorldControl(version=wire.PROTOCOL_VERSION, **kw)))

    held, listed = [], []
    for tick in range(8):
        node.t = tick * node.dt
        node._maybe_hold()
        frame = node.make_frame(0.0)
        if frame.hold >= 0:
            held.append(tick)
            if tick == 3:
                ctl(action="hold_at", at=0.03, duration=0.03)
                listed.append(node.make_frame(0.0).holds)
            ctl(action="release", hold=frame.hold)
        listed.append(node.make_frame(0.0).holds)
    assert held == [3, 4, 6] and node.late_holds == []  # the plan's start and end, and the request's end
    assert listed == [[]] * 3 + [[0.03], []] + [[]] * 4


def test_a_garbage_of_duration_0_is_held_for_at_its_end_too(scenarios_dir):
    """A garbage fault of duration 0 sends GARBAGE_BURST_S of garbage (it has no undo), and the
    launcher ends it then: a lockstep world holds there as for any timed end (it held only at the
    start, and the end was met on whatever tick the launcher's loop saw it)."""
    import msgspec

    from deploy.faults import GARBAGE_BURST_S
    from deploy.scenario import FaultSpec

    base = load_scenario(scenarios_dir / "paper-formation.toml")
    plan = [FaultSpec(at=0.03, kind="garbage", duration=0.0)]
    node = mocap_process.MocapNode(Scenario(msgspec.structs.replace(base.spec, faults=plan)), lockstep=True,
                                   hold_for_faults=True)
    held = []
    for tick in range(120):
        node.t = tick * node.dt
        node._maybe_hold()
        if (hold := node.make_frame(0.0).hold) >= 0:
            held.append(tick)
            node.on_ctl(_Ctl(wire.ctl_mocap_key(base.spec.fleet),
                             wire.WorldControl(version=wire.PROTOCOL_VERSION, action="release", hold=hold)))
    assert GARBAGE_BURST_S == 1.0 and held == [3, 103]


def test_a_world_stopped_while_it_waits_for_its_robots_does_not_say_it_starts_without_them(scenarios_dir, caplog):
    """SIGTERM to a mocap waiting with --start-timeout forever (`kill $(cat pids)` on a host whose
    robots never came): it said "starting without ['1', ...] (not alive after inf s)"."""
    import logging
    import math
    import threading

    from agents.transport import StopFlag

    node = mocap_process.MocapNode(load_scenario(scenarios_dir / "paper-formation.toml"), start_timeout_s=math.inf)
    stop = StopFlag(install=False)
    threading.Timer(0.1, stop.set).start()
    with caplog.at_level(logging.INFO, logger="formation.mocap"):
        node._wait_for_robots(stop)
    messages = [r.getMessage() for r in caplog.records]
    assert "stopped while waiting for robots" in messages and not any("starting without" in m for m in messages)


def test_a_hold_asked_again_after_its_release_is_said_too_late_and_a_reset_forgets_the_late(scenarios_dir):
    """(From a review.) The same (at, duration) asked after the hold at that time was released:
    the world took each pair once, so it said nothing, and the launcher answered "unconfirmed"
    and started the fault on no fixed tick; it is listed late now, as another duration was. A
    world reset forgets the late ones (the old run's times)."""
    base = load_scenario(scenarios_dir / "paper-formation.toml")
    node = mocap_process.MocapNode(base, lockstep=True, hold_for_faults=True)
    key = wire.ctl_mocap_key(base.spec.fleet)

    def ctl(**kw):
        node.on_ctl(_Ctl(key, wire.WorldControl(version=wire.PROTOCOL_VERSION, **kw)))

    ctl(action="hold_at", at=0.05, duration=0.0)
    for tick in range(6):
        node.t = tick * node.dt
        node._maybe_hold()
        if (frame := node.make_frame(0.0)).hold >= 0:
            ctl(action="release", hold=frame.hold)
    assert node.t == 0.05 and node.make_frame(0.0).holds == []
    ctl(action="hold_at", at=0.05, duration=0.0)  # the same request, after the release
    assert node.make_frame(0.0).holds_late == [0.05]
    node.reset()
    assert node.make_frame(0.0).holds_late == []
    ctl(action="hold_at", at=0.05, duration=0.0)  # in the new run: in time
    assert node.make_frame(0.0).holds == [0.05]


def test_a_hold_asked_for_the_time_a_paused_world_is_at_is_taken_there(scenarios_dir):
    """The user paused the lockstep world (the dashboard's Pause): its frames of the time it is
    at all went out paused, so no robot has stepped that time, and a `formation fault --at` for it
    is held there, not refused as too late (it was). A pause that came while a frame of that time
    was out unpaused (its tick runs to its end) leaves that time stepped: too late."""
    base = load_scenario(scenarios_dir / "paper-formation.toml")
    node = mocap_process.MocapNode(base, lockstep=True, hold_for_faults=True)
    key = wire.ctl_mocap_key(base.spec.fleet)

    def ctl(**kw):
        node.on_ctl(_Ctl(key, wire.WorldControl(version=wire.PROTOCOL_VERSION, **kw)))

    frames = []
    for tick in range(4):
        node.t = tick * node.dt
        if tick == 3:
            ctl(action="pause")  # before the frame of t = 0.03: it goes out paused
        node._maybe_hold()
        frames.append(node.make_frame(0.0))
    assert frames[-1].paused and frames[-1].hold < 0 and node.t == 0.03
    ctl(action="hold_at", at=0.03, duration=0.0)
    ctl(action="hold_at", at=0.03, duration=0.0)  # (the launcher asking again)
    frame = node.make_frame(0.0)
    assert frame.holds == [0.03] and frame.holds_late == []
    node._maybe_hold()
    frame = node.make_frame(0.0)
    assert frame.hold >= 0 and frame.stamp == 0.03  # held at that time, before any robot stepped it
    ctl(action="release", hold=frame.hold)
    ctl(action="resume")
    node._maybe_hold()
    frame = node.make_frame(0.0)
    assert not frame.paused and frame.stamp == 0.03 and frame.holds == []
    # paused after the frame of t = 0.04 went out unpaused: that time is stepped, too late for it
    node.t = 0.04
    node._maybe_hold()
    assert not node.make_frame(0.0).paused
    ctl(action="pause")
    assert node.make_frame(0.0).paused
    ctl(action="hold_at", at=0.04, duration=0.0)
    assert node.make_frame(0.0).holds_late == [0.04] and node.hold_at == []
