"""The real processes under the generated ACL: the grants are enough for the fleet to run.

paper-formation in lockstep: the world waits each tick for every robot's command and each
follower for its neighbours' estimates of the previous tick, so one missing permission shows up
as missed ticks or stale links. The recorder process records every channel of the run.
"""

from __future__ import annotations

import json
import logging
import signal
import subprocess
import sys

import pytest
from mcap.reader import make_reader

from agents import wire
from agents.transport import open_client
from deploy.security import make_run_security

from .harness import PAPER_FORMATION, ROOT, Collector, free_port, start_router, stop_process, stop_router

DURATION_S = 2.0  # simulated seconds: 200 lockstep ticks at 100 Hz


def _spawn(argv: list[str], log_path) -> subprocess.Popen:
    out = open(log_path, "wb")
    try:
        return subprocess.Popen([sys.executable, "-m", "deploy.cli", "--log-level", "WARNING", *argv], cwd=ROOT,
                                stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    finally:
        out.close()


@pytest.mark.slow
@pytest.mark.parametrize("tls", [False, True], ids=["usrpwd", "tls"])
def test_the_fleet_runs_in_lockstep_under_the_acl(tmp_path, scenario, tls):
    fleet = scenario.spec.fleet
    sec = make_run_security(tmp_path / "run", scenario, listen=[f"tcp/127.0.0.1:{free_port()}"], tls=tls)
    router = start_router(sec.router_config_path, sec.endpoints[0], tmp_path / "router.log")
    zen = ["--router", sec.endpoints[0]]
    scen = str(PAPER_FORMATION)
    stats, mcap_path = tmp_path / "stats.json", tmp_path / "run.mcap"
    procs: dict[str, subprocess.Popen] = {}
    try:
        with open_client(sec.endpoints, sec.credentials_for("monitor"), timeout_ms=3000) as monitor:
            telemetry = Collector()
            sub = monitor.declare_subscriber(f"{wire.fleet_prefix(fleet)}/robot/*/telemetry", telemetry)

            def start(name: str, role: str, *argv: str) -> None:
                procs[name] = _spawn([*argv, *zen, "--credentials", str(sec.credentials[role])],
                                     tmp_path / f"{name}.log")

            start("recorder", "recorder", "record", str(mcap_path), "--scenario", scen)
            for i in range(1, scenario.n_followers + 1):
                start(f"follower-{i}", f"follower-{i}", "follower", scen, "--id", str(i), "--lockstep")
            start("leader", "leader", "leader", scen)
            start("mocap", "mocap", "mocap", scen, "--lockstep", "--duration", str(DURATION_S), "--wait-for",
                  "recorder", "--stats", str(stats))
            try:
                assert procs["mocap"].wait(60) == 0, (tmp_path / "mocap.log").read_text()
            except subprocess.TimeoutExpired:
                pytest.fail("the lockstep run did not finish within 60 s")
            sub.undeclare()
        for name in list(procs):
            assert stop_process(procs[name]) in (0, -signal.SIGTERM), (tmp_path / f"{name}.log").read_text()
    finally:
        for proc in procs.values():
            stop_process(proc)
        stop_router(router)

    robots = json.loads(stats.read_text())["robots"]
    ticks = int(DURATION_S * scenario.spec.mocap.rate_hz)
    for robot in range(scenario.n_followers + 1):
        assert robots[str(robot)]["missed"] == 0, robots
        assert robots[str(robot)]["answered"] >= ticks, robots
    inbox = wire.Inbox(wire.Telemetry, logging.getLogger("test.fleet"), check_seq=False)
    last = {}
    for key, payload in telemetry.items:
        msg = inbox.accept(key, payload)
        assert msg is not None
        last[msg.sender] = msg
    assert sorted(last) == [1, 2, 3]
    for i, msg in last.items():  # every graph link (and the leader link of pinned follower 1) is fresh
        expected = sorted(scenario.graph.neighbours(i) + ([0] if scenario.graph.is_pinned(i) else []))
        assert [(link.peer, link.state) for link in msg.links] == [(p, "fresh") for p in expected]
        assert msg.watchdog == "ok"
    with mcap_path.open("rb") as f:
        topics = {channel.topic for _, channel, _ in make_reader(f).iter_messages()}
    expected_topics = {wire.frame_key(fleet), wire.leader_key(fleet), wire.cmd_key(fleet, 0)}
    for i in range(1, scenario.n_followers + 1):
        expected_topics |= {wire.estimate_key(fleet, i), wire.cmd_key(fleet, i), wire.telemetry_key(fleet, i)}
    assert expected_topics <= topics
