"""Real robots the way a lab wires them, with this test as the hardware: `formation run --no-mocap`,
`formation bridge` fed poses as JSON lines on its stdin, one `formation driver` per robot whose
stdout lines are the commands. The test integrates each robot's unicycle from the latest line of
its driver (a base), in real time at 100 Hz, and writes the poses to the bridge (a tracker)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from agents.core.unicycle import unicycle_step
from deploy.scenario import load_scenario
from tests.integration.fleet import ROOT, SCENARIOS, FleetRun, wait_until
from tests.support import stop_process


class Base:
    """One robot's base: applies the newest line of its driver."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.proc = proc
        self.v = self.w = 0.0
        self.lines: list[dict] = []
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            cmd = json.loads(line)
            self.lines.append(cmd)
            self.v, self.w = cmd["v"], cmd["w"]


def test_a_fleet_on_real_robot_pipes_forms_without_collision(tmp_path):
    from mocap_sim.recording import run_from_recording

    scenario = SCENARIOS / "paper-formation.toml"
    sc = load_scenario(scenario)
    n = sc.n_followers + 1
    rec = tmp_path / "run.mcap"
    procs: list[subprocess.Popen] = []
    running = threading.Event()
    running.set()
    with FleetRun(scenario, "--no-mocap", "--duration", "15", "--record", str(rec), run_dir=tmp_path / "run") as fleet:
        wait_until(lambda: any(x.startswith("mocap: ") for x in fleet.lines), 30, what="the mocap line")
        creds = tmp_path / "run" / "credentials"
        node = [sys.executable, "-m", "deploy.cli", "--log-level", "INFO"]
        zenoh_args = ["--router", fleet.endpoint]
        bridge = subprocess.Popen([*node, "bridge", str(scenario), *zenoh_args, "--credentials", str(creds / "mocap.json")],
                                  cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                  text=True, bufsize=1)
        procs.append(bridge)
        bases = []
        for i in range(n):
            p = subprocess.Popen([*node, "driver", str(scenario), "--id", str(i), *zenoh_args,
                                  "--credentials", str(creds / f"driver-{i}.json")],
                                 cwd=ROOT, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                 stderr=subprocess.DEVNULL, text=True, bufsize=1)
            procs.append(p)
            bases.append(Base(p))

        poses = sc.initial_poses.copy()
        true_poses: list[np.ndarray] = []

        def hardware() -> None:  # the robots and the tracker, at 100 Hz of wall time
            # the tracker starts 2 s after the bridge: frames with no robot in them (robots never
            # seen used to go out at the origin, and the run counted collisions that never were)
            running.wait()
            time.sleep(2.0)
            last = time.monotonic()
            while running.is_set():
                now = time.monotonic()
                v = np.array([b.v for b in bases])
                w = np.array([b.w for b in bases])
                poses[:] = unicycle_step(poses, v, w, now - last)
                last = now
                true_poses.append(poses.copy())
                try:
                    for i in range(n):
                        bridge.stdin.write(json.dumps({"id": i, "x": poses[i, 0], "y": poses[i, 1],
                                                       "theta": poses[i, 2]}) + "\n")
                    bridge.stdin.flush()
                except (BrokenPipeError, ValueError):
                    return
                time.sleep(max(0.0, 0.01 - (time.monotonic() - now)))

        world = threading.Thread(target=hardware, daemon=True)
        world.start()
        try:
            rc = fleet.wait(90)
            time.sleep(0.3)  # the drivers' stop lines (3 frames after the last command)
        finally:
            running.clear()
            world.join(5)
            bridge.stdin.close()
            try:  # it ends at the end of its input, by itself
                bridge.wait(10)
            except subprocess.TimeoutExpired:
                pass
            ended_by_itself = bridge.poll() is not None
            codes = [stop_process(p) for p in procs]
            bridge_out = bridge.stdout.read()
            bridge.stdout.close()
            for b in bases:
                b.thread.join(5)
                b.proc.stdout.close()
    assert rc == 0, "\n".join(fleet.lines)
    assert ended_by_itself and codes[0] == 0, bridge_out
    assert re.search(r"bridge: \d+ input lines \(none rejected\), \d+ frames published \(end of input\)", bridge_out), \
        bridge_out
    assert all(c in (0, -15) for c in codes[1:]), codes
    # the poses of a real motion are plausible: no warning of degrees or of a jump (the robots
    # appear 2 s in, from nowhere: not a jump either)
    assert "implausible" not in bridge_out and "bridge: body" not in bridge_out, bridge_out
    assert "bridge: publishing frames at 100 Hz on formation/v1/default/mocap/frame" in bridge_out
    end = next(x for x in fleet.lines if x.startswith("end: "))
    m = re.match(r"end: t = ([\d.]+) s, E = (\S+), min distance ([\d.]+) m \(r = 0.165\), collisions 0 ticks", end)
    assert m is not None, end
    assert float(m.group(2)) < 0.01, end  # formed (paper-formation in lockstep: E < 0.01 by 11 s)
    # the robots drove on the drivers' lines, and each base got its stop line when the fleet ended
    for i, b in enumerate(bases):
        moving = [x for x in b.lines if "stop" not in x]
        assert len(moving) > 500, (i, len(b.lines))  # ~100 a second for 15 s
        assert b.lines[-1] == {"v": 0.0, "w": 0.0, "seq": -1, "stamp": None, "stop": "no command for 0.030 s"}, i
    true = np.array(true_poses)  # (steps, robots, 3): no two robots ever closer than r, on the true poses
    d = np.linalg.norm(true[:, :, None, :2] - true[:, None, :, :2], axis=-1)
    d[:, np.arange(n), np.arange(n)] = np.inf
    assert d.min() > sc.spec.apf.r
    metrics = run_from_recording(rec).metrics
    assert metrics["collisions"] == 0 and metrics["final_E"] < 0.01
    # over the ticks with the robots' poses (none in the first 2 s: the report said NaN)
    assert metrics["min_distance_m"] == pytest.approx(d.min(), abs=0.02)


def test_the_bridge_stops_cleanly_on_a_signal_while_its_input_is_open(tmp_path):
    """Ctrl-C, and `kill` of a start.sh: the bridge's reader of stdin used to abort the interpreter
    at exit ("could not acquire lock for <stdin> at interpreter shutdown", exit 134)."""
    import signal

    from agents import wire
    from agents.transport import open_client
    from tests.support import free_port

    scenario = SCENARIOS / "paper-formation.toml"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = subprocess.Popen([sys.executable, "-m", "deploy.cli", "router", "--listen", endpoint], cwd=ROOT,
                              stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        # a file of poses, no robot alive yet: read at once, the input ends before the first frame
        # (it exited 0 with "0 frames published": a user's trial took the file for a still tracker)
        poses = tmp_path / "still.jsonl"
        poses.write_text('{"id": 1, "x": 0.5, "y": 0.0, "theta": 0.0}\n')
        with open(poses) as f:
            filed = subprocess.run([sys.executable, "-m", "deploy.cli", "bridge", str(scenario), "--router", endpoint],
                                   cwd=ROOT, stdin=f, capture_output=True, text=True, timeout=60)
        last = filed.stderr.strip().splitlines()[-2:]
        assert filed.returncode == 1 and last[0] == "bridge: 1 input lines (none rejected), 0 frames published (end of " \
            "input)" and last[1].startswith("formation bridge: error: the input ended before the first frame, while the "
                                            "bridge waited for robots 0, 1, 2, 3 to be alive: nothing published"), \
            filed.stderr
        with open_client([endpoint]) as session:
            tokens = [session.liveliness().declare_token(wire.alive_key("default", i)) for i in range(4)]
            frames = []
            sub = session.declare_subscriber(wire.frame_key("default"), lambda s: frames.append(s))
            for sig in (signal.SIGINT, signal.SIGTERM):
                frames.clear()
                bridge = subprocess.Popen([sys.executable, "-m", "deploy.cli", "bridge", str(scenario), "--router",
                                           endpoint], cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                          stderr=subprocess.PIPE, text=True)
                try:
                    bridge.stdin.write('{"id": 1, "x": 0.5, "y": 0.0, "theta": 0.0}\n')
                    bridge.stdin.flush()
                    wait_until(lambda: len(frames) > 20, 30, what="the bridge's frames")  # publishing, input open
                    bridge.send_signal(sig)
                    rc = bridge.wait(10)
                finally:
                    stop_process(bridge)
                    err = bridge.stderr.read()
                    for f in (bridge.stdin, bridge.stdout, bridge.stderr):
                        f.close()
                assert rc == 0 and "Fatal" not in err, (sig, rc, err)
                assert re.search(r"bridge: 1 input lines \(none rejected\), \d+ frames published$", err.strip()), err
            # a driver whose base program ends (its stdout's reader gone) ends too, with nothing to
            # write, and exit 1 (it exited 0: a base program that died mid-run went unseen by a script)
            driver = subprocess.Popen([sys.executable, "-m", "deploy.cli", "--log-level", "INFO", "driver",
                                       str(scenario), "--id", "2", "--router", endpoint], cwd=ROOT,
                                      stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            try:
                wait_until(lambda: driver.poll() is not None or any(
                    "2 in" in x or "reading" in x for x in [driver.stderr.readline()]), 30, what="the driver's start")
                driver.stdout.close()
                rc = driver.wait(5)
            finally:
                stop_process(driver)
                err = driver.stderr.read()
                driver.stderr.close()
            assert rc == 1 and "stdout closed (the base program ended): stopping, exit 1" in err, (rc, err)
            sub.undeclare()
            for t in tokens:
                t.undeclare()
    finally:
        stop_process(router)
