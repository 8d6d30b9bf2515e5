"""The mocap process's loop (MocapNode.run) on a real router opened in this process: pacing
when no robot is live, resets, and control messages for bodies that do not exist."""

from __future__ import annotations

import threading
import time

import msgspec
import pytest
import zenoh

from agents import wire
from agents.transport import StopFlag, open_client, router_config
from deploy.scenario import load_scenario
from mocap_sim.process import MocapNode
from tests.support import free_port, wait_until


@pytest.fixture
def endpoint():
    ep = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(router_config([ep], adminspace=False)):
        yield ep


def _run(node: MocapNode, endpoint: str, stop: StopFlag) -> threading.Thread:
    def go():
        with open_client([endpoint]) as s:
            node.run(s, stop)

    t = threading.Thread(target=go, daemon=True)
    t.start()
    return t


def test_lockstep_with_no_robot_live_ticks_at_the_nominal_rate(endpoint, scenarios_dir):
    sc = load_scenario(scenarios_dir / "paper-formation.toml")
    # 0.5 s of simulated time at 100 Hz, nobody alive (start_timeout 0: start without them)
    node = MocapNode(sc, lockstep=True, duration=0.5, start_timeout_s=0.0)
    stop = StopFlag(install=False)
    t0 = time.monotonic()
    thread = _run(node, endpoint, stop)
    thread.join(timeout=20)
    wall = time.monotonic() - t0
    stop.set()
    assert not thread.is_alive()
    assert node.t >= 0.5
    # before the fix the world raced through its 0.5 s in a few ms; paced, it takes 0.5 s of wall
    assert wall >= 0.4, f"{wall:.3f} s of wall time for 0.5 s of simulated time with nobody live"


def test_a_reset_clears_blackouts_and_unknown_bodies_are_refused(endpoint, scenarios_dir):
    sc = load_scenario(scenarios_dir / "paper-formation.toml")
    node = MocapNode(sc, start_timeout_s=0.0, speed=5.0)
    stop = StopFlag(install=False)
    thread = _run(node, endpoint, stop)
    try:
        with open_client([endpoint]) as ctl:
            key = wire.ctl_mocap_key(sc.spec.fleet)
            v = wire.PROTOCOL_VERSION

            def say(msg):
                ctl.put(key, wire.encode(msg))

            wait_until(lambda: node.tick > 5, 10, "the world ticking")
            say(wire.BodyDropout(version=v, body=999, duration=5.0))
            say(wire.BodyDropout(version=v, body=1, duration=100.0))
            wait_until(lambda: 1 in node.dropout_until, 5, "the blackout of body 1")
            assert 999 not in node.dropout_until
            say(wire.WorldControl(version=v, action="reset"))
            wait_until(lambda: not node.dropout_until, 5, "the reset clearing the blackout")
    finally:
        stop.set()
        thread.join(timeout=10)
    assert not thread.is_alive()


EDGE = """
name = "edge"
duration_s = 5.0
[leader]
pose = [0.0, 0.0, 0.0]
[[followers]]
id = 1
pose = [9995.0, 0.0, 0.0]
xi = [-1.0, 0.0]
[graph]
pinned = [1]
"""


def test_a_body_driven_beyond_the_wires_positions_ends_the_run_in_one_error_line(endpoint, tmp_path):
    """A frame with a body beyond +-1e4 m is dropped by every receiver: the mocap published such
    frames for ever (the launcher: "no frames for 95 s"). A real `formation mocap` process, a
    follower driven off the edge at 1000 m/s (10 m a tick): it says so and exits 1."""
    import subprocess
    import sys

    scenario = tmp_path / "edge.toml"
    scenario.write_text(EDGE)
    frames = []
    decoder = msgspec.msgpack.Decoder(wire.MocapFrame)
    with open_client([endpoint]) as client:
        key = wire.cmd_key("default", 1)

        def on_frame(sample):
            frame = decoder.decode(sample.payload.to_bytes())  # (a frame out of range would raise here)
            frames.append(frame)
            client.put(key, wire.encode(wire.Command(version=wire.PROTOCOL_VERSION, sender=1, seq=frame.seq,
                                                     stamp=frame.stamp, wall=time.time(), v=1000.0, w=0.0,
                                                     frame_wall=frame.wall)))

        sub = client.declare_subscriber(wire.frame_key("default"), on_frame)
        try:
            proc = subprocess.run([sys.executable, "-m", "deploy.cli", "mocap", str(scenario), "--router", endpoint,
                                   "--start-timeout", "0", "--duration", "5"],
                                  capture_output=True, text=True, timeout=60)
        finally:
            sub.undeclare()
    assert proc.returncode == 1, proc.stderr
    errors = [line for line in proc.stderr.splitlines() if " ERROR " in line]
    assert len(errors) == 1, proc.stderr
    assert "body 1 is at (10005, 0), not within the +-10000 m a frame carries: ending the run" in errors[0]
    assert "Traceback" not in proc.stderr
    assert frames and max(b.x for f in frames for b in f.bodies) <= 1e4
