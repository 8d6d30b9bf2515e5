"""`formation fault` against a running fleet: it says what the launcher did with the request
(started, ended, refused and why), and a credential that may not send requests gets no fault."""

from __future__ import annotations

import json
import shlex
import subprocess
import sys
import time
from pathlib import Path

from tests.integration.fleet import ROOT, SCENARIOS, FleetRun


def _fault(fleet: FleetRun, *args: str, role: str = "operator") -> subprocess.CompletedProcess:
    creds = fleet.run_dir / "credentials" / f"{role}.json"
    return subprocess.run([sys.executable, "-m", "deploy.cli", "fault", *args, "--router", fleet.endpoint,
                           "--credentials", str(creds)], cwd=ROOT, capture_output=True, text=True, timeout=60)


def test_the_fault_command_reports_the_launchers_answer(tmp_path):
    run_dir = tmp_path / "run"
    # (70 s at --speed 2, a bound: the run is stopped once the pasted drop's 5 s are over; with 50
    # s, on a machine loaded by another job, a run that went its length ended before then, the
    # commands below taking that long)
    with FleetRun(SCENARIOS / "paper-formation.toml", "--speed", "2", "--duration", "70", "--record",
                  str(tmp_path / "run.mcap"), run_dir=run_dir) as fleet:
        fleet.creds("operator")
        fleet.wait_for_robots(4)
        follower_2 = [pid for pid, cmd in fleet.children().items() if "--id 2" in cmd]
        # the world's first frame (the mocap starts it once every robot's token is up): before it a
        # request is answered "queued" (CI's loaded machine once got there first: the processes
        # were up, their tokens not yet)
        from tests.support import wait_until

        wait_until(lambda: "alive: starting" in fleet.log("mocap"), 60, "the world's first frame")
        time.sleep(0.2)  # (the launcher samples the frames 20 times a second)

        dropped = _fault(fleet, "drop_link", "--link", "1", "2")
        assert dropped.returncode == 0 and dropped.stdout.startswith("started drop_link 1-2 (fault "), dropped
        restored = _fault(fleet, "restore_link", "--link", "2", "1")  # the same link, named the other way round
        assert restored.returncode == 0 and "ended at t =" in restored.stdout, restored
        _fault(fleet, "drop_link", "--link", "2", "3")
        one_end = _fault(fleet, "restore_link", "--robot", "3")  # one end names every link of robot 3
        assert one_end.returncode == 0 and "(drop_link) ended" in one_end.stdout, one_end
        again = _fault(fleet, "restore_link", "--link", "1", "2")
        assert again.returncode == 1 and "refused by the launcher: no drop_link or lossy_link of that target" in again.stdout, again
        lossy = _fault(fleet, "lossy_link", "--link", "2", "3", "--loss", "0.4")
        assert lossy.returncode == 0 and lossy.stdout.startswith("started lossy_link 2-3 (40 % lost) (fault "), lossy
        time.sleep(1.0)  # (a few frames lossy: the telemetry says so)
        ended = _fault(fleet, "restore_link", "--link", "3", "2")
        assert ended.returncode == 0 and "(lossy_link) ended" in ended.stdout, ended
        partition = _fault(fleet, "partition", "--robot", "2", "--duration", "2")
        assert partition.returncode == 1 and "partition needs `formation run --netns`" in partition.stdout, partition
        bad_id = _fault(fleet, "drop_link", "--link", "1", "1000000")
        assert bad_id.returncode == 2 and "is not a robot id" in bad_id.stderr, bad_id
        unknown = _fault(fleet, "restart", "--robot", "99")
        assert unknown.returncode == 1 and "refused by the launcher" in unknown.stdout, unknown
        # the dashboard's credential may not send fault requests: the router drops it, nothing happens
        denied = _fault(fleet, "kill", "--robot", "2", role="dashboard")
        assert denied.returncode == 1 and "did not answer" in denied.stdout, denied
        assert all(pid in fleet.children() for pid in follower_2)
        # the command the launcher printed for the user to paste, run as printed
        (printed,) = [line.split(" ", 1)[1] for line in fleet.lines if line.startswith("fault: ")]
        argv = shlex.split(printed)
        assert argv[0] == str(Path(sys.executable).parent / "formation") and "--credentials" in argv, printed
        pasted = subprocess.run(argv, cwd=tmp_path, capture_output=True, text=True, timeout=60)
        assert pasted.returncode == 0 and pasted.stdout.startswith("started drop_link 1-2 for 5 s (fault "), pasted
        # on paper-formation's chain it cuts 2 and 3 off the leader, and says so
        assert "; it leaves followers 2, 3 with no path to the leader: their observers dead-reckon" in pasted.stdout, pasted
        # once it is over, the run is stopped as Ctrl-C would (its reports written, exit code 0)
        wait_until(lambda: fleet.proc.poll() is not None or any(
            " end: drop_link 1-2 for 5 s at t = " in line for line in fleet.lines), 60, "the pasted drop's end")
        rc = fleet.stop()
    assert rc == 0, "\n".join(fleet.lines[-20:])
    report = json.loads((run_dir / "faults.json").read_text())["faults"]
    assert [(r["kind"], r["robot"], r["peer"]) for r in report] == [("drop_link", 1, 2), ("drop_link", 2, 3),
                                                                    ("lossy_link", 2, 3), ("drop_link", 1, 2)]
    assert report[2]["loss"] == 0.4 and report[2]["detect_s"] is not None and report[2]["detect_s"] < 0.5, report[2]
    assert all(r["end_s"] is not None for r in report)  # all restored (refusals are no faults)
    assert abs(report[3]["end_s"] - report[3]["start_s"] - 5.0) < 0.5  # the pasted one, by its --duration
    assert any(line.startswith("| 0 | drop_link | 1-2 |") for line in fleet.lines)


def test_a_fault_requested_for_a_time_to_come_makes_the_same_lockstep_run_every_time(tmp_path):
    """`formation fault kill --robot 3 --duration 1 --at 3` sent to a `run --lockstep` as it starts:
    answered "scheduled", the world holds at 3 s and at 4 s as for a fault of the plan, and two
    runs are the same run (runtime faults were not held for: they started on whatever tick the
    launcher's loop met them). At 500 Hz a lockstep world takes some 1500 ticks to reach 3 s,
    seconds of wall time after the robots are up: the request, sent as they start, comes first
    (at 100 Hz, beside other tests on the 2 cores, it once did not)."""
    import numpy as np

    from mocap_sim.recording import run_from_recording

    cmds = []
    for k in range(2):
        run_dir, rec = tmp_path / f"run{k}", tmp_path / f"run{k}.mcap"
        with FleetRun(SCENARIOS / "paper-formation.toml", "--lockstep", "--rate", "500", "--duration", "4.5",
                      "--record", str(rec), run_dir=run_dir) as fleet:
            fleet.creds("operator")
            asked = _fault(fleet, "kill", "--robot", "3", "--duration", "1", "--at", "3")
            assert asked.returncode == 0 and asked.stdout.startswith("scheduled kill robot 3 for 1 s at t = 3 s (fault 0;"), asked
            rc = fleet.wait(120)
        assert rc == 0, "\n".join(fleet.lines[-20:])
        mocap = fleet.log("mocap")
        assert "too late" not in mocap and mocap.count("holding at t =") == 2, mocap[-3000:]
        (row,) = json.loads((run_dir / "faults.json").read_text())["faults"]
        assert (row["kind"], row["robot"], row["start_s"], row["end_s"]) == ("kill", 3, 3.0, 4.0), row
        cmds.append(run_from_recording(rec).cmd)
    a, b = cmds
    assert a.shape == b.shape == (2251, 4, 2)
    down = np.isnan(a[:, 3, 0])
    assert not down[:1500].any() and down[1501:2000].all() and not down[2000:].any(), np.flatnonzero(down)
    assert np.array_equal(np.isnan(a), np.isnan(b))
    assert np.nanmax(np.abs(a - b)) < 1e-12


def test_a_fault_asked_for_mid_run_is_answered_by_what_the_lockstep_world_says_of_its_hold(tmp_path):
    """Mid-run, the world's frames flowing: `formation fault kill --robot 3 --duration 1 --at T`
    to a `run --lockstep` is answered "scheduled" once the world's frames list the hold at T
    (MocapFrame.holds), and it starts and ends on the ticks of T and T + 1. A request for the time
    the user paused the world at is held there too (no robot has stepped it: it was refused as too
    late); one for a time the world has stepped is refused (MocapFrame.holds_late), where it was
    answered "scheduled" and started on whatever tick the launcher's loop met it."""
    import logging
    import math

    from agents import wire
    from agents.transport import open_client
    from tests.support import wait_until

    frames: list = []
    fleet_name = "default"
    with FleetRun(SCENARIOS / "paper-formation.toml", "--lockstep", "--duration", "9", "--faults",
                  run_dir=tmp_path / "run") as fleet:
        fleet.creds("operator")
        with open_client([fleet.endpoint], fleet.creds("admin")) as watch, \
                open_client([fleet.endpoint], fleet.creds("operator")) as operator:
            inbox = wire.Inbox(wire.MocapFrame, logging.getLogger("test"), check_seq=False)

            def on_frame(sample):
                if (msg := inbox.accept(str(sample.key_expr), sample.payload.to_bytes())) is not None:
                    frames.append(msg)

            sub = watch.declare_subscriber(wire.frame_key(fleet_name), on_frame)
            wait_until(lambda: frames and frames[-1].stamp >= 1.0, 60, "the run at t = 1 s")
            at = math.ceil(frames[-1].stamp) + 2.0
            asked = _fault(fleet, "kill", "--robot", "3", "--duration", "1", "--at", f"{at:g}")
            assert asked.returncode == 0 and asked.stdout.startswith(f"scheduled kill robot 3 for 1 s at t = {at:g} s"), asked
            assert any(at in f.holds for f in frames), "a frame listed the hold before the answer"

            def world(action):
                operator.put(wire.ctl_mocap_key(fleet_name),
                             wire.encode(wire.WorldControl(version=wire.PROTOCOL_VERSION, action=action)))

            world("pause")
            wait_until(lambda: len(frames) > 3 and all(f.paused for f in frames[-3:]), 30, "paused frames")
            paused_at = frames[-1].stamp
            there = _fault(fleet, "drop_link", "--link", "1", "2", "--duration", "1", "--at", repr(paused_at))
            assert there.returncode == 0 and there.stdout.startswith("scheduled drop_link"), there
            late = _fault(fleet, "drop_link", "--link", "2", "3", "--at", repr(paused_at - 0.5))
            assert late.returncode == 1 and "has passed" in late.stdout, late  # (the launcher's own check)
            world("resume")
            wait_until(lambda: not frames[-1].paused, 30, "the world resumed")
            sub.undeclare()
        rc = fleet.wait(120)
    assert rc == 0, "\n".join(fleet.lines[-20:])
    mocap = fleet.log("mocap")
    # held at the kill's start and end and the drop's (the times may coincide: CI's run had reached the
    # kill's hold at 3 s when the pause came, P = 3, and held at 3 s again for the drop, then at 4 s once)
    held = {round(float(line.split("holding at t = ")[1].split(" s")[0]), 3) for line in mocap.splitlines()
            if "holding at t = " in line}
    assert held == {round(x, 3) for x in (at, at + 1.0, paused_at, paused_at + 1.0)}, mocap[-3000:]
    rows = {r["kind"]: r for r in json.loads((fleet.run_dir / "faults.json").read_text())["faults"]}
    row = rows["kill"]
    assert (row["kind"], row["robot"], row["start_s"], row["end_s"]) == ("kill", 3, at, at + 1.0), row
    row = rows["drop_link"]
    # (started and ended on the frames of P and P + 1, to 1e-9: the report's times are the ticks' k dt,
    # 4.19 where P + 1.0 is 4.1899999999999995, and 3.53 where the frame said 3.5300000000000002)
    assert abs(row["start_s"] - paused_at) < 1e-9 and abs(row["end_s"] - (paused_at + 1.0)) < 1e-9, row
