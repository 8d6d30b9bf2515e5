"""Case 7: a robot partitioned from the network at the kernel level (`formation run --netns`)."""

from __future__ import annotations

import pytest

from deploy.netns import netns_available
from mocap_sim.recording import load_recording

from .helpers import FORMATION, check_invariants, run_plan, with_faults

REASON = netns_available()
pytestmark = [pytest.mark.slow, pytest.mark.netns,
              pytest.mark.skipif(REASON is not None, reason=f"network namespaces unavailable: {REASON}")]


def test_partitioned_robot_is_detected_stops_and_rejoins(tmp_path):
    text = with_faults(FORMATION, [{"at": 14.0, "kind": "partition", "robot": 2, "duration": 5.0}],
                       edges="[[1, 2], [2, 3], [1, 3]]")
    res = run_plan(tmp_path, text, duration=36.0, extra=("--netns",))
    check_invariants(res, 0.165)
    (row,) = res["faults"]
    # detected within the 1 s lease (router and clients both announce it; zenoh's lease task checks
    # once per lease, so 1-2 s): measured 1.27-1.28 s with and without auth
    assert row["liveliness_gone_ms"] is not None and row["liveliness_gone_ms"] <= 2000.0, row
    assert row["back_after_s"] is not None, row  # its token came back after healing
    assert row["recover_s"] is not None and row["recover_s"] <= 15.0, row
    _, topics = load_recording(res["run_dir"] / "run.mcap")
    frames = [m for _, m in topics["formation/v1/default/mocap/frame"]]
    cut_from = row["start_s"] + row["liveliness_gone_ms"] / 1000.0 * 2.0  # speed 2: wall -> sim
    during = [f for f in frames if cut_from <= f["stamp"] <= row["end_s"]]
    body = [next(b for b in f["bodies"] if b["id"] == 2) for f in during]
    assert during and all(b["cmd_seq"] == -1 for b in body)  # the world drives it with nothing: stopped
    assert max(b["x"] for b in body) - min(b["x"] for b in body) < 1e-9
    after = [next(b for b in f["bodies"] if b["id"] == 2) for f in frames if f["stamp"] > row["end_s"] + 3.0]
    assert after and any(b["cmd_seq"] >= 0 for b in after)  # commanding again: it rejoined


def test_the_leaders_process_partitioned_is_dead_reckoned_and_comes_back(tmp_path):
    """`partition --robot 0` cuts the leader's process off the network (its robot is still seen by
    the mocap): every follower loses the leader and says so, the world stops the leader's robot
    (no command), the followers dead-reckon it and keep clear of it (no collision), and the
    leader's process is back after the heal."""
    text = with_faults(FORMATION, [{"at": 12.0, "kind": "partition", "robot": 0, "duration": 3.0}])
    res = run_plan(tmp_path, text, duration=24.0, extra=("--netns",))
    check_invariants(res, 0.165)
    (row,) = res["faults"]
    assert row["robot"] == 0 and row["liveliness_gone_ms"] is not None and row["liveliness_gone_ms"] <= 2000.0, row
    assert row["neighbour_stale_after_s"] is not None, row  # follower 1, pinned, heard the leader no more
    assert row["back_after_s"] is not None, row
    assert any("leaves followers 1, 2, 3 with no path to the leader" in line for line in res["lines"]), res["lines"]
    _, topics = load_recording(res["run_dir"] / "run.mcap")
    frames = [m for _, m in topics["formation/v1/default/mocap/frame"]]
    cut_from = row["start_s"] + row["liveliness_gone_ms"] / 1000.0 * 2.0  # speed 2: wall -> sim
    leader = [next(b for b in f["bodies"] if b["id"] == 0) for f in frames if cut_from <= f["stamp"] <= row["end_s"]]
    assert leader and all(b["cmd_seq"] == -1 for b in leader)  # no command reaches the world: stopped
    assert max(b["x"] for b in leader) - min(b["x"] for b in leader) < 1e-9
    after = [next(b for b in f["bodies"] if b["id"] == 0) for f in frames if f["stamp"] > row["end_s"] + 3.0]
    assert after and any(b["cmd_seq"] >= 0 for b in after)  # driven again
