"""Faults injected into a real fleet (issue: fault injection). One test per case; each asserts the
invariants (no crash, no collision, no stale command) and the detection and recovery times."""

from __future__ import annotations

import re

import pytest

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
    """Case 5 (as a planned fault): garbage on every key for 3 s; counted; nothing crashes."""
    text = with_faults(FORMATION, [{"at": 12.0, "kind": "garbage", "duration": 3.0}])
    res = run_plan(tmp_path, text, duration=22.0)
    check_invariants(res, 0.165)
    (row,) = res["faults"]
    assert row["rejected_total"] > 0
    assert row["max_E"] < 0.05


def test_router_restart(tmp_path):
    """Case 6: the router restarted; every client reconnects within 2 s and the fleet resumes."""
    text = with_faults(FORMATION, [{"at": 12.0, "kind": "restart_router", "duration": 1.0}])
    res = run_plan(tmp_path, text, duration=30.0, speed=1.0)
    check_invariants(res, 0.165)
    (row,) = res["faults"]
    down_wall = 1.0
    assert row["reconnected_after_s_wall"] is not None and row["reconnected_after_s_wall"] <= down_wall + 2.0, row
    assert row["recover_s"] is not None and row["recover_s"] <= 10.0, row
