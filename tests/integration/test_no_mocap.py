"""`formation run --no-mocap`: the launcher starts the router, the robots and the recorder but no
world; the frames come from a motion-capture bridge. Here the bridge is a `formation mocap`
started apart, the way a user would start theirs: from what the launcher printed (key, router,
credentials)."""

from __future__ import annotations

import re
import subprocess
import sys

from tests.integration.fleet import ROOT, SCENARIOS, FleetRun, wait_until
from tests.support import stop_process


def test_a_run_without_its_own_world_follows_the_frames_of_a_bridge_started_apart(tmp_path):
    from mocap_sim.recording import run_from_recording

    scenario = SCENARIOS / "paper-formation.toml"
    rec = tmp_path / "run.mcap"
    with FleetRun(scenario, "--no-mocap", "--duration", "15", "--record", str(rec), run_dir=tmp_path / "run") as fleet:
        said = wait_until(lambda: next((x for x in fleet.lines if x.startswith("mocap: ")), None), 30,
                          what="the launcher's mocap line")
        m = re.fullmatch(r"mocap: not started \(--no-mocap\): the robots wait for frames on (\S+) through (\S+), "
                         r"credentials (\S+)", said)
        assert m is not None, said
        key, router, creds = m.groups()
        assert key == "formation/v1/default/mocap/frame" and router == fleet.endpoint
        assert any(x.startswith("drivers: robot <i> (0 = leader) reads its commands on "
                                "formation/v1/default/robot/<i>/cmd") for x in fleet.lines)
        fleet.wait_for_robots(4)
        assert not any(" mocap " in argv for argv in fleet.children().values())
        # the robots wait: no frame, no command, nobody crashed
        assert fleet.proc.poll() is None
        bridge = subprocess.Popen([sys.executable, "-m", "deploy.cli", "mocap", str(scenario), "--router", router,
                                   "--credentials", creds, "--speed", "3"], cwd=ROOT, stdin=subprocess.DEVNULL,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            rc = fleet.wait(90)  # 15 simulated s at 3x, the robots' start-up, the shut-down
        finally:
            bridge_rc = stop_process(bridge)
            bridge_err = bridge.stderr.read()
            bridge.stderr.close()
    assert rc == 0, "\n".join(fleet.lines)
    assert bridge_rc in (0, -15), bridge_err  # (our SIGTERM: its world runs until stopped)
    end = next(x for x in fleet.lines if x.startswith("end: "))
    m = re.match(r"end: t = ([\d.]+) s, E = (\S+), min distance ([\d.]+) m \(r = 0.165\), collisions 0 ticks, "
                 r"frames \d+ \(of the frames sampled\)$", end)
    assert m is not None, end
    t_end, e_end = float(m.group(1)), float(m.group(2))
    # formed: in process, paper-formation's E is 1.29 at 5 s and under 0.01 from 9.79 s on (0.0078 at
    # 10 s, 0.0035 at 20 s); in real time at --speed 3 a loaded machine's late commands slow it
    # (one CI run: E 0.0127 at 15 s), so the bound is 0.05, still a formation that formed
    assert 15.0 <= t_end < 15.5 and e_end < 0.05, end
    assert not (tmp_path / "run" / "mocap-stats.json").exists() and not (tmp_path / "run" / "logs" / "mocap.log").exists()
    metrics = run_from_recording(rec).metrics  # the recorder had the bridge's frames
    assert metrics["collisions"] == 0 and metrics["final_E"] < 0.05 and metrics["duration_s"] >= 14.9
