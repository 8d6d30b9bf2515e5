"""The mocap process's loop (MocapNode.run) on a real router opened in this process: pacing
when no robot is live, resets, and control messages for bodies that do not exist."""

from __future__ import annotations

import threading
import time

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
