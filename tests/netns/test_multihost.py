"""Several machines, rehearsed with network namespaces: one router per host, linked, auth and the
graph ACL on (issue: secure, multi-host fleet)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from deploy.netns import Topology, netns_available
from mocap_sim.recording import run_from_recording
from tests.faults.helpers import AVOIDANCE, FORMATION, run_plan
from tests.integration.fleet import ROOT, free_port, pid_alive, wait_until

REASON = netns_available()
pytestmark = [pytest.mark.slow, pytest.mark.netns,
              pytest.mark.skipif(REASON is not None, reason=f"network namespaces unavailable: {REASON}")]

TWO_HOSTS = """
[deploy]
hosts = ["h0", "h1"]
placement = { "mocap" = "h0", "leader" = "h0", "follower-1" = "h0", "follower-2" = "h1", "follower-3" = "h1" }
"""


def test_paper_avoidance_on_two_host_namespaces_with_auth(tmp_path):
    """`formation run --netns`: every robot in its own namespace, one router per host namespace,
    routers linked, credentials and ACL on: no collision, and the formation converges."""
    # --speed 2: at 4 (a frame every 2.5 ms of wall time), on this machine when it ran slower
    # (paper-avoidance at 258 us a tick in-process instead of 181), every robot answered after the
    # next frame in 95-100 % of the ticks and the formation had not formed by 80 s (E 1.37), with
    # the code of the previous landing too. At 2, the same hour: 49-68 %, E 1e-4 after 70 s.
    # 56 s of its 80: in process it passes the obstacles at 10.9 s (its closest call) and settles
    # at 30.3 s (E 6.7e-4 at 40 s, 3.3e-5 at 50 s); the full 80 s at speed 2 took 46 s of the suite
    # (the single-host run of test_fleet.py goes the whole duration)
    res = run_plan(tmp_path, AVOIDANCE + TWO_HOSTS, duration=56.0, speed=2.0, extra=("--netns", "--faults"))
    assert res["rc"] == 0, "\n".join(res["lines"][-20:])
    assert any(line.startswith("credentials: ") for line in res["lines"])  # auth was on
    assert sum(line.startswith("router: ") for line in res["lines"]) == 2
    m = res["metrics"]
    assert m["collisions"] == 0 and m["min_distance_m"] > 0.33
    # The formation forms (E < 0.01; it starts near 35) and holds: in real time on two cores a
    # robot stopped for a few ticks under load lifts E for a moment (measured: 0.0104 at the very
    # end of a run that was at 9.5e-4 at 60 s), so no "settled to the end" here.
    run = run_from_recording(res["run_dir"] / "run.mcap")
    late = float(run.E[run.t >= 50.0].max())
    assert run.E[run.t >= 40.0].min() < 0.01 and late < 0.05, (m["E_at"], late)
    argv_h1 = [p for p in res["lines"] if "(h1)" in p]
    assert argv_h1 and argv_h1[0].startswith("router: tcp/10.101.0.1:")


def test_generated_lab_scripts_run_a_fleet(tmp_path):
    """`formation hosts` writes per-host routers, credentials and start scripts; run each host's
    script in its own namespace (a machine) and check the fleet flies in formation."""
    scenario = tmp_path / "lab.toml"
    scenario.write_text(FORMATION + TWO_HOSTS)
    port = free_port()
    out = tmp_path / "lab"
    with Topology(f"lab{os.getpid() % 100000}", ["h0", "h1"]) as topo:
        gen = subprocess.run(
            [sys.executable, "-m", "deploy.cli", "hosts", str(scenario), "--host", f"h0={topo.host_ip('h0')}",
             "--host", f"h1={topo.host_ip('h1')}", "--port", str(port), "--out", str(out),
             "--python", f"{sys.executable} -m deploy.cli"],
            cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert gen.returncode == 0, gen.stderr
        assert (out / "h0" / "start.sh").exists() and (out / "h1" / "router.json5").exists()
        assert oct(os.stat(out / "credentials" / "follower-1.json").st_mode & 0o777) == "0o600"
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        procs = []
        try:
            procs.append(subprocess.Popen(topo.exec_argv("h0", ["sh", str(out / "h0" / "start.sh")]), cwd=ROOT, env=env))
            procs[-1].wait(30)
            rec = tmp_path / "lab.mcap"
            recorder = subprocess.Popen(topo.exec_argv("h0", [
                sys.executable, "-m", "deploy.cli", "record", str(rec), "--scenario", str(out / "scenario.toml"),
                "--router", f"tcp/{topo.host_ip('h0')}:{port}", "--credentials", str(out / "credentials" / "recorder.json")]),
                cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
            # the recorder opens its file once it has subscribed: h1's robots start after that
            wait_until(lambda: rec.exists() and rec.stat().st_size > 0 or recorder.poll() is not None, 30,
                       what="the recorder to subscribe")
            assert recorder.poll() is None, recorder.stderr.read()
            procs.append(subprocess.Popen(topo.exec_argv("h1", ["sh", str(out / "h1" / "start.sh")]), cwd=ROOT, env=env))
            procs[-1].wait(30)
            time.sleep(15.0)
        finally:
            pids = []
            for host in ("h0", "h1"):
                path = out / host / "pids"
                if path.exists():
                    pids += [int(x) for x in path.read_text().split()]
            for pid in pids:
                if pid_alive(pid):
                    os.kill(pid, signal.SIGTERM)
            wait_until(lambda: not any(pid_alive(p) for p in pids), 10, what="the lab processes to stop")
            if "recorder" in locals():
                recorder.send_signal(signal.SIGTERM)
                recorder.communicate(timeout=30)
        run = run_from_recording(rec)
        assert run.metrics["frames"] > 1000  # the mocap (h0) ran; robots of both hosts answered
        assert run.metrics["collisions"] == 0
        import numpy as np

        # followers 2 and 3 (host h1) answer the frames (in real time a loaded robot may skip one)
        assert np.isfinite(run.cmd[100:-100, 2:, 0]).mean() > 0.8
        assert run.E[-1] < 0.1 < run.E[0]


def test_a_host_cut_off_the_network_stops_its_robots_and_they_rejoin(tmp_path):
    """`partition host h1` (a plan's fault; `formation fault partition --host h1` asks the same):
    h1's uplink cut, its router no longer reaches h0's, where the mocap and the leader are.
    Followers 2 and 3 (on h1) get no frames and stop; follower 1 goes on; nothing collides; once
    healed, h1's robots are heard again and driven."""
    plan = '\n[[faults]]\nat = 10.0\nkind = "partition"\nhost = "h1"\nduration = 3.0\n'
    res = run_plan(tmp_path, FORMATION + TWO_HOSTS + plan, duration=22.0, speed=2.0, extra=("--netns",))
    assert res["rc"] == 0, "\n".join(res["lines"][-20:])
    m = res["metrics"]
    assert m["collisions"] == 0 and m["min_distance_m"] > 0.165 and m["stale_command_ticks"] == 0, m
    (row,) = res["faults"]
    assert (row["kind"], row["robot"], row["host"]) == ("partition", None, "h1"), row
    # the routers' link lease (1 s) and the clients' (1 s): measured 1.3 s
    assert row["liveliness_gone_ms"] is not None and row["liveliness_gone_ms"] <= 3000.0, row
    assert row["back_after_s"] is not None, row
    assert any("| partition | host h1 |" in line for line in res["lines"]), res["lines"][-10:]
    assert any("leaves followers 2, 3 with no path to the leader" in line for line in res["lines"])
    run = run_from_recording(res["run_dir"] / "run.mcap")
    import numpy as np

    cut = (run.t > row["start_s"] + row["liveliness_gone_ms"] / 1000.0 * 2.0 + 0.1) & (run.t < row["end_s"])
    assert cut.any() and np.isnan(run.cmd[cut][:, 2:, 0]).all()  # no command from h1 reaches the world
    assert np.isfinite(run.cmd[cut][:, :2, 0]).mean() > 0.8  # the leader and follower 1 go on
    after = run.t > row["start_s"] + row["back_after_s"] + 1.0
    assert after.any() and np.isfinite(run.cmd[after][:, 2:, 0]).mean() > 0.8  # driven again
