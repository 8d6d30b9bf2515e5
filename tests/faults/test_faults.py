"""Faults injected into a real fleet (issue: fault injection). One test per case; each asserts the
invariants (no crash, no collision, no stale command) and the detection and recovery times."""

from __future__ import annotations

import re

import numpy as np
import pytest

from tests.support import pid_alive

from .helpers import AVOIDANCE, FORMATION, check_invariants, run_plan, with_faults

pytestmark = pytest.mark.slow

TRIANGLE = "[[1, 2], [2, 3], [1, 3]]"


def test_dropped_link_that_keeps_the_graph_connected(tmp_path):
    """Case 1: with a triangle graph, dropping 2-3 leaves everyone connected: the formation holds."""
    text = with_faults(FORMATION, [{"at": 14.0, "kind": "drop_link", "link": [2, 3], "duration": 8.0}], edges=TRIANGLE)
    res = run_plan(tmp_path, text, duration=26.0)
    check_invariants(res, 0.165)
    (row,) = res["faults"]
    assert row["kind"] == "drop_link" and row["detect_s"] <= 0.5
    # E stays at its settled level while the link is down
    assert row["max_E"] <= max(1.5 * row["max_E_before"], 0.01), row
    logs = {i: (res["run_dir"] / "logs" / f"follower-{i}.log").read_text() for i in (2, 3)}
    assert "link from 3 dropped (subscription undeclared)" in logs[2]
    assert "link from 2 dropped (subscription undeclared)" in logs[3]
    assert "link from 3 restored" in logs[2] and "link from 2 restored" in logs[3]


def test_leader_link_lost_by_every_pinned_follower(tmp_path):
    """Case 2: estimates dead-reckon, E grows but stays bounded; after restore E settles within 10 s."""
    text = with_faults(FORMATION, [{"at": 14.0, "kind": "drop_leader_link", "duration": 4.0}])
    res = run_plan(tmp_path, text, duration=32.0)
    check_invariants(res, 0.165)
    (row,) = res["faults"]
    assert row["detect_s"] <= 0.5
    # grows (dead-reckoning a turning leader for 4 s) but stays bounded, and is reported
    assert row["max_E_before"] < row["max_E"] < 50.0, row
    assert row["recover_s"] is not None and row["recover_s"] <= 10.0, row


def test_killed_follower_is_avoided_and_rejoins(tmp_path):
    """Case 3: SIGKILL of a follower; its neighbours see its token go within 100 ms and treat its
    estimate as stale; its body stays in the mocap frame and is avoided; restarted, it takes its
    estimate from its neighbours and rejoins."""
    text = with_faults(FORMATION, [{"at": 14.0, "kind": "kill", "robot": 3, "duration": 5.0}], edges=TRIANGLE)
    res = run_plan(tmp_path, text, duration=34.0)
    check_invariants(res, 0.165)
    (row,) = res["faults"]
    assert row["liveliness_gone_ms"] <= 100.0, row
    assert row["neighbour_stale_after_s"] <= 0.5, row
    assert row["recover_s"] is not None and row["recover_s"] <= 15.0, row
    # every unpaused frame is answered, missed or, while its token is gone, absent (5 s of kill:
    # 500 frames, and more until the restarted process is up)
    stats = res["fleet"].mocap_stats()
    robot = stats["robots"]["3"]
    assert robot["absent"] >= 400 and robot["answered"] + robot["missed"] + robot["absent"] == (
        stats["ticks"] - stats["paused_frames"]), stats
    assert stats["robots"]["1"]["absent"] == 0, stats
    restarted = (res["run_dir"] / "logs" / "follower-3-2.log").read_text()
    assert re.search(r"follower 3 initialised its estimate from [12] peer", restarted), restarted[-2000:]


def test_blind_robot_stops_and_resumes(tmp_path):
    """Case 4: no pose for robot 2 beyond the watchdog: it stops; the others avoid it; it resumes."""
    text = with_faults(AVOIDANCE, [{"at": 20.0, "kind": "blind", "robot": 2, "duration": 3.0}])
    res = run_plan(tmp_path, text, duration=60.0, speed=5.0)
    check_invariants(res, 0.33)
    (row,) = res["faults"]
    # the watchdog fires 3 frames (0.03 s) after the last pose; the request itself travels launcher -> mocap
    assert row["detect_s"] <= 0.25
    from mocap_sim.recording import load_recording

    _, topics = load_recording(res["run_dir"] / "run.mcap")
    blind_from = row["start_s"] + row["detect_s"]
    blind_to = row["start_s"] + 3.0  # the mocap restores the body after the fault's duration
    cmds = [m for _, m in topics["formation/v1/default/robot/2/cmd"] if blind_from <= m["stamp"] <= blind_to - 0.05]
    assert len(cmds) > 100 and all(m["v"] == 0.0 and m["w"] == 0.0 for m in cmds)
    after = [m for _, m in topics["formation/v1/default/robot/2/cmd"] if blind_to + 0.5 <= m["stamp"] <= blind_to + 2]
    assert after and any(abs(m["v"]) > 0 for m in after)  # resumed


def test_garbage_plan_is_dropped_and_counted(tmp_path):
    """Case 5 (as a planned fault): garbage on every key for 3 s; counted; nothing crashes, and
    nothing else is lost: in a lockstep run every robot drives as `formation sim` drives it (the
    simulator has no garbage), so no garbage sample reached a law or the world. (In real time at
    --speed 2 this test bounded E during the garbage by 0.05, which a loaded machine's late ticks
    alone broke once: 0.0512.)"""
    from deploy.scenario import parse_scenario
    from mocap_sim.recording import run_from_recording
    from mocap_sim.sim import simulate

    text = with_faults(FORMATION, [{"at": 12.0, "kind": "garbage", "duration": 3.0}])
    rec = tmp_path / "run.mcap"
    res = run_plan(tmp_path, text, duration=16.0, extra=("--lockstep", "--record", str(rec)))
    check_invariants(res, 0.165)
    (row,) = res["faults"]
    assert row["rejected_total"] > 0 and (row["start_s"], row["end_s"]) == (12.0, 15.0), row
    run = run_from_recording(rec)
    ref = simulate(parse_scenario(text, "garbage.toml"), duration=16.0)
    assert run.poses.shape == ref.trajectory.poses[:, 0].shape  # every frame recorded
    d = run.poses - ref.trajectory.poses[:, 0]
    d[..., 2] = np.angle(np.exp(1j * d[..., 2]))
    assert np.abs(d).max() < 1e-6
    assert np.nanmax(np.abs(run.cmd - ref.trajectory.cmd[:, 0])) < 1e-6


def test_router_restart(tmp_path):
    """Case 6: the router restarted; every client is back within 2 s (plus the time it was down)
    of the router's return, and the fleet resumes."""
    text = with_faults(FORMATION, [{"at": 12.0, "kind": "restart_router", "duration": 1.0}])
    speed = 2.0  # (30 s at speed 1 took 32 s of the suite; at 2: detected 0.45 s, reconnected 0.2 s wall)
    res = run_plan(tmp_path, text, duration=30.0, speed=speed)
    check_invariants(res, 0.165)
    (row,) = res["faults"]
    down_wall = 1.0 / speed  # (the plan's 1 s is simulated time)
    # the launcher kills the router 0.2 s (wall) after the start; the clients' tokens go at once
    # (the report used to miss them about 1 run in 4, and took the end of the run instead):
    # detected within 0.5 s of wall time, in simulated seconds
    assert row["detect_s"] <= 0.5 * speed and 0 <= row["clients_gone_ms"] <= 300, row
    assert row["reconnected_after_s_wall"] is not None and row["reconnected_after_s_wall"] <= down_wall + 2.0, row
    assert row["recover_s"] is not None and row["recover_s"] <= 10.0, row


def _two_lockstep_runs(tmp_path, text, check):
    """Two recorded 4 s `run --lockstep` runs of a scenario with its plan, each checked for the
    invariants and by ``check(result)``; their recordings' runs."""
    from mocap_sim.recording import run_from_recording

    runs = []
    for k in range(2):
        (tmp_path / f"r{k}").mkdir()
        rec = tmp_path / f"r{k}" / "run.mcap"
        res = run_plan(tmp_path / f"r{k}", text, duration=4.0, extra=("--lockstep", "--record", str(rec)))
        check_invariants(res, 0.165)
        check(res)
        runs.append(run_from_recording(rec))
    return runs


def test_a_lockstep_run_meets_its_fault_plan_at_the_same_ticks_every_time(tmp_path):
    """`run --lockstep` with a fault plan: the world holds at each fault's time (and at its end)
    until the launcher has injected (or undone) it, so two runs are the same run, the faults on
    the plan's ticks. Measured: the commands of two runs identical (0.0); without the holds the
    faults started 0.02-0.18 s late and two runs' commands differed by up to 1.33. A link restored
    during a hold is not waited for at the first tick after it (it subscribes again after the
    peer's sample of the tick before): without that, each restore stalled the run 2 s."""
    plan = [{"at": 1.0, "kind": "drop_link", "link": [1, 2], "duration": 1.0},
            {"at": 1.5, "kind": "blind", "robot": 2, "duration": 0.5},
            {"at": 2.5, "kind": "drop_leader_link", "duration": 0.5}]

    def check(res):
        rows = sorted(res["faults"], key=lambda r: r["fault"])
        assert [(r["start_s"], r["end_s"]) for r in rows] == [(1.0, 2.0), (1.5, 2.0), (2.5, 3.0)], rows
        logs = (res["run_dir"] / "logs" / "mocap.log").read_text()
        assert logs.count("holding at t =") == 5, logs  # at 1.0, 1.5, 2.0 (both ends), 2.5 and 3.0
        assert "lockstep wait" not in "".join((res["run_dir"] / "logs" / f"follower-{i}.log").read_text()
                                             for i in (1, 2, 3))

    a, b = _two_lockstep_runs(tmp_path, with_faults(FORMATION, plan), check)
    assert a.cmd.shape == b.cmd.shape == (401, 4, 2) and not np.isnan(a.cmd).any()
    assert np.abs(a.cmd - b.cmd).max() < 1e-12


def test_a_lockstep_run_with_lossy_links_loses_the_same_samples_every_time(tmp_path):
    """lossy_link 1-2 and lossy_leader_link at 50 %: each lost sample is picked by the fault's
    seed and the sample's seq, so two lockstep runs lose the same ones and are the same run; the
    run is not the one without the faults (`formation sim`'s), and the telemetry shows the links
    "lossy" at once."""
    from deploy.scenario import parse_scenario
    from mocap_sim.sim import simulate

    plan = [{"at": 1.0, "kind": "lossy_link", "link": [1, 2], "duration": 2.0, "loss": 0.5},
            {"at": 1.5, "kind": "lossy_leader_link", "duration": 1.0, "loss": 0.5}]

    def check(res):
        rows = sorted(res["faults"], key=lambda r: r["fault"])
        assert [(r["kind"], r["start_s"], r["end_s"], r["loss"]) for r in rows] == [
            ("lossy_link", 1.0, 3.0, 0.5), ("lossy_leader_link", 1.5, 2.5, 0.5)], rows
        assert all(r["detect_s"] <= 0.05 for r in rows), rows
        logs = {i: (res["run_dir"] / "logs" / f"follower-{i}.log").read_text() for i in (1, 2)}
        assert "link from 1 loses 50% of its samples" in logs[2] and "link from 2 loses 50% of its samples" in logs[1]
        assert "link from 0 loses 50% of its samples" in logs[1]
        lost = [int(n) for n in re.findall(r"link from 1 lost (\d+) sample\(s\) at loss 0\.5", logs[2])]
        assert len(lost) == 1 and 60 < lost[0] < 140, logs[2]  # of the 200 ticks from 1 to 3 s
        assert "lockstep wait" not in "".join(logs.values())

    a, b = _two_lockstep_runs(tmp_path, with_faults(FORMATION, plan), check)
    assert a.cmd.shape == b.cmd.shape == (401, 4, 2) and not np.isnan(a.cmd).any()
    assert np.abs(a.cmd - b.cmd).max() < 1e-12
    whole = simulate(parse_scenario(FORMATION), duration=4.0).trajectory.cmd[:, 0]
    assert np.abs(a.cmd[:100] - whole[:100]).max() < 1e-6  # before the faults: the run without them
    assert np.abs(a.cmd[100:] - whole[100:]).max() > 1e-3  # lossy links made another run


def test_formation_sim_runs_a_plans_link_faults_and_blinds_as_a_lockstep_fleet_does(tmp_path):
    """Drops and losses of links and of leader links, overlapping (a drop under a lossy link, two
    lossy faults on one link), and mocap dropouts of followers and of the leader (one for good):
    `formation sim` of the scenario with its plan gives the lockstep fleet's run
    (mocap_sim.simfaults), and not the run without the faults. The drop's times fall between two
    frames: the world held for its end a frame after the simulator's end (1.52 s), and the
    launcher ended it unheld."""
    from deploy.scenario import parse_scenario
    from mocap_sim.recording import run_from_recording
    from mocap_sim.sim import simulate

    plan = [{"at": 0.5, "kind": "lossy_link", "link": [1, 2], "duration": 2.0, "loss": 0.4},
            {"at": 1.004, "kind": "drop_link", "link": [2, 1], "duration": 0.503},  # (between frames: 1.01 to 1.51 s)
            {"at": 1.2, "kind": "lossy_link", "link": [2, 3], "duration": 1.0, "loss": 0.7},
            {"at": 1.4, "kind": "lossy_link", "link": [3, 2], "duration": 0.5, "loss": 0.3},
            {"at": 2.0, "kind": "lossy_leader_link", "duration": 0.8, "loss": 0.6},
            {"at": 3.0, "kind": "drop_leader_link", "robot": 1, "duration": 0.3},
            {"at": 0.8, "kind": "blind", "robot": 3, "duration": 0.4},
            {"at": 2.6, "kind": "blind", "robot": 0, "duration": 0.25},
            {"at": 3.5, "kind": "blind", "robot": 2, "duration": 0.0}]
    text = with_faults(FORMATION, plan)
    rec = tmp_path / "run.mcap"
    res = run_plan(tmp_path, text, duration=4.0, extra=("--lockstep", "--record", str(rec)))
    m = res["metrics"]  # (check_invariants but for detection: the fleet's report detects no blind leader)
    assert res["rc"] == 0 and m["collisions"] == 0 and m["stale_command_ticks"] == 0, m
    run = run_from_recording(rec)
    sim = simulate(parse_scenario(text), duration=4.0)
    whole = simulate(parse_scenario(FORMATION), duration=4.0)
    ref = sim.trajectory.cmd[:, 0]
    assert run.cmd.shape == ref.shape and not np.isnan(run.cmd).any()
    assert np.abs(run.cmd - ref).max() < 1e-6
    d = run.poses - sim.trajectory.poses[:, 0]
    d[..., 2] = np.angle(np.exp(1j * d[..., 2]))
    assert np.abs(d).max() < 1e-6
    assert np.abs(ref[50:] - whole.trajectory.cmd[50:, 0]).max() > 1e-3  # the faults made another run


@pytest.mark.parametrize("edges, plan", [
    (TRIANGLE, [{"at": 1.0, "kind": "kill", "robot": 3, "duration": 1.0}]),
    (None, [{"at": 1.0, "kind": "kill", "robot": 1, "duration": 0.0},  # the pinned one, back by a restart
            {"at": 2.0, "kind": "restart", "robot": 1},
            {"at": 0.5, "kind": "lossy_link", "link": [2, 3], "duration": 3.0, "loss": 0.5},
            {"at": 2.5, "kind": "kill", "robot": 2, "duration": 0.5}]),
], ids=["triangle-kill-3", "chain-kill-1-restart-kill-2"])
def test_formation_sim_runs_a_plans_kills_and_restarts_as_a_lockstep_fleet_does(tmp_path, edges, plan):
    """A killed follower steps no tick (no command, no sample after the one of the tick before);
    restarted, it joins the tick from its peers' samples of it (mocap_sim.simfaults.KillSchedule):
    `formation sim` gives the lockstep fleet's commands and poses."""
    from deploy.scenario import parse_scenario
    from mocap_sim.recording import run_from_recording
    from mocap_sim.sim import simulate

    text = with_faults(FORMATION, plan, edges=edges)
    rec = tmp_path / "run.mcap"
    res = run_plan(tmp_path, text, duration=4.0, extra=("--lockstep", "--record", str(rec)))
    assert res["rc"] == 0, "\n".join(res["lines"][-20:])
    run = run_from_recording(rec)
    sim = simulate(parse_scenario(text), duration=4.0)
    ref = sim.trajectory.cmd[:, 0]
    assert run.cmd.shape == ref.shape
    both = ~np.isnan(run.cmd)  # (a killed follower sends no command: none recorded, the world applies 0)
    assert both.mean() > 0.9 and np.abs(run.cmd[both] - ref[both]).max() < 1e-6
    assert (ref[~both] == 0.0).all()
    d = run.poses - sim.trajectory.poses[:, 0]
    d[..., 2] = np.angle(np.exp(1j * d[..., 2]))
    assert np.abs(d).max() < 1e-6


def test_a_lockstep_run_with_a_kill_and_its_restart_is_the_same_run_every_time(tmp_path):
    """`run --lockstep` with a kill and its restart: the world's hold at the restart lasts until
    the new process holds its token (it took 0.3-0.6 s to start, and the world went on after 0.2
    s, so the tick it joined on was the machine's: two runs' end E 2.344 and 2.233), and the new
    process takes its estimate from its peers' samples of the tick it joins on (before, it had
    none in lockstep and started from the scenario's initial estimate). Two runs' commands are
    then the same."""
    plan = [{"at": 1.0, "kind": "kill", "robot": 3, "duration": 1.0}]

    def check(res):
        restarted = (res["run_dir"] / "logs" / "follower-3-2.log").read_text()
        joined = re.findall(r"follower 3 initialised its estimate from 2 peer\(s\) at seq (\d+)", restarted)
        assert len(joined) == 1 and "timed out" not in restarted, restarted[-2000:]

    text = with_faults(FORMATION, plan, edges=TRIANGLE)
    a, b = _two_lockstep_runs(tmp_path, text, check)
    assert a.cmd.shape == b.cmd.shape == (401, 4, 2)
    # before the kill, formation sim's run (which leaves the plan out)
    from deploy.scenario import parse_scenario
    from mocap_sim.sim import simulate

    ref = simulate(parse_scenario(text), duration=0.99).trajectory.cmd[:, 0]
    assert np.abs(a.cmd[:100] - ref).max() < 1e-6
    alive = ~np.isnan(a.cmd[:, 3, 0])  # follower 3 answers no frame while it is down
    assert alive[:100].all() and not alive[101:200].any() and alive[200:].all(), np.flatnonzero(~alive)
    assert np.array_equal(np.isnan(a.cmd), np.isnan(b.cmd))
    assert np.nanmax(np.abs(a.cmd - b.cmd)) < 1e-12


def test_two_neighbours_restarted_on_one_lockstep_tick_are_the_same_run_every_time(tmp_path):
    """Followers 2 and 3 (neighbours on a triangle) killed together and restarted together: each
    waited for the other's sample of the tick they joined on, which neither could send before
    its own first step, until the lockstep timeout (2 s of wall time), and then took whatever had
    come by then. The launcher now tells each who is restarted with it; they start from the
    peer that ran on (follower 1) and do not wait for each other."""
    plan = [{"at": 1.0, "kind": "kill", "robot": 2, "duration": 1.0},
            {"at": 1.0, "kind": "kill", "robot": 3, "duration": 1.0}]

    def check(res):
        for i in (2, 3):
            restarted = (res["run_dir"] / "logs" / f"follower-{i}-2.log").read_text()
            joined = re.findall(rf"follower {i} initialised its estimate from 1 peer\(s\) at seq (\d+)", restarted)
            assert len(joined) == 1 and "timed out" not in restarted, restarted[-2000:]

    a, b = _two_lockstep_runs(tmp_path, with_faults(FORMATION, plan, edges=TRIANGLE), check)
    assert a.cmd.shape == b.cmd.shape == (401, 4, 2)
    alive = ~np.isnan(a.cmd[:, 2:, 0])
    assert alive[:100].all() and not alive[101:200].any() and alive[200:].all(), np.flatnonzero(~alive.all(axis=1))
    assert np.array_equal(np.isnan(a.cmd), np.isnan(b.cmd))
    assert np.nanmax(np.abs(a.cmd - b.cmd)) < 1e-12


def test_a_router_that_cannot_come_back_ends_the_run_with_an_error_and_leaves_nothing(tmp_path):
    """The restarted router finds its port taken (here by the test, between the kill and the
    restart): the launcher says so in one line, stops the fleet, still prints its end line and
    the fault report, and exits 1."""
    import socket
    import time

    from tests.integration.fleet import FleetRun

    scenario = tmp_path / "scenario.toml"
    scenario.write_text(with_faults(FORMATION, [{"at": 2.0, "kind": "restart_router", "duration": 1.0}]))
    with FleetRun(scenario, "--speed", "1", "--duration", "20", run_dir=tmp_path / "run") as fleet:
        kids = fleet.wait_for_robots(4)
        squatter = socket.socket()
        squatter.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # (the old router's connections wait in TIME_WAIT)
        try:
            deadline = time.monotonic() + 60
            while True:  # the port is free between the router's SIGKILL and its restart 1 s later
                try:
                    squatter.bind(("127.0.0.1", fleet.port))
                    squatter.listen()
                    break
                except OSError:
                    assert time.monotonic() < deadline and fleet.proc.poll() is None, "\n".join(fleet.lines[-20:])
                    time.sleep(0.01)
            rc = fleet.wait(120)
        finally:
            squatter.close()
    text = "\n".join(fleet.lines)
    assert rc == 1, text[-3000:]
    errors = [line for line in fleet.lines if line.startswith("formation run: error: ")]
    assert len(errors) == 1 and "router could not start" in errors[0], text[-3000:]
    assert not [line for line in fleet.lines if "exited with" in line], text[-3000:]  # said once, above
    assert any(line.startswith("end: t = ") for line in fleet.lines), text[-3000:]
    assert not [pid for pid in kids if pid_alive(pid)]
