"""The launcher's shutdown: each group is asked with SIGTERM, given its grace, then killed; and
the mocap writes its statistics as its loop ends, whatever ended it; a router restart restarts
every host's router."""

from __future__ import annotations

import argparse
import json
import logging
import subprocess
import sys
import time
from pathlib import Path

import pytest

from deploy import launch
from mocap_sim import process as mocap_process

ROOT = Path(__file__).resolve().parents[2]

POLITE = "import time\nwhile True: time.sleep(0.05)\n"  # SIGTERM's default action ends it
STUBBORN = "import signal, time\nsignal.signal(signal.SIGTERM, signal.SIG_IGN)\nprint('ready', flush=True)\ntime.sleep(60)\n"


def _child(name: str, code: str, tmp_path: Path) -> launch.Child:
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    return launch.Child(name=name, argv=[], log_path=tmp_path / f"{name}.log", proc=proc)


def _reap(children) -> None:
    """Stop (SIGKILL) what a test left running and close its pipes."""
    for c in children:
        if c.proc.poll() is None:
            c.proc.kill()
        c.proc.wait(5)
        c.proc.stdout.close()


def test_a_process_that_ignores_sigterm_is_killed_after_its_grace(tmp_path, monkeypatch, caplog):
    monkeypatch.setitem(launch.SHUTDOWN_GRACE_S, "node", 0.5)
    polite, stubborn = _child("mocap", POLITE, tmp_path), _child("follower-1", STUBBORN, tmp_path)
    try:
        assert stubborn.proc.stdout.readline().strip() == "ready"  # its handler is installed
        launcher = launch.Launcher.__new__(launch.Launcher)
        launcher.routers, launcher.children = [], [polite, stubborn]
        launcher.topology = launcher.injector = None  # (no --netns)
        t0 = time.monotonic()
        with caplog.at_level(logging.INFO, logger="formation.run"):
            launcher.shutdown()
        took = time.monotonic() - t0
        assert polite.proc.returncode == -15 and stubborn.proc.returncode == -9
        assert polite.expected_exit and stubborn.expected_exit
        assert 0.5 <= took < 5.0, took
        text = caplog.text
        assert "follower-1 (pid" in text and "killing it" in text
        assert "follower-1 killed" in text and "mocap 0." in text
        # a process that had already exited is neither signalled nor listed
        caplog.clear()
        with caplog.at_level(logging.INFO, logger="formation.run"):
            launcher.shutdown()
        assert "stopped" not in caplog.text
    finally:
        _reap([polite, stubborn])


def test_the_launchers_worst_case_is_every_groups_grace_in_turn(tmp_path, monkeypatch):
    """A fleet, a recorder and a router that all ignore SIGTERM: the launcher waits out each
    group's grace in turn, which is what shutdown_worst_case_s tells whoever waits on it."""
    from types import SimpleNamespace

    monkeypatch.setitem(launch.SHUTDOWN_GRACE_S, "node", 0.3)
    monkeypatch.setitem(launch.SHUTDOWN_GRACE_S, "recorder", 0.6)
    kids = [_child(name, STUBBORN, tmp_path) for name in ("follower-1", "recorder", "router")]
    try:
        for c in kids:
            assert c.proc.stdout.readline().strip() == "ready"
        launcher = launch.Launcher.__new__(launch.Launcher)
        launcher.routers, launcher.children = [SimpleNamespace(name="router")], kids
        launcher.topology = launcher.injector = None  # (no --netns)
        t0 = time.monotonic()
        launcher.shutdown()
        took = time.monotonic() - t0
        assert all(c.proc.returncode == -9 for c in kids)
        worst = launch.shutdown_worst_case_s(1)
        assert worst == pytest.approx(1.2)
        assert worst <= took < worst + 3.0, took
    finally:
        _reap(kids)


def test_a_partition_going_on_is_healed_once_the_fleet_is_asked_to_stop(tmp_path, monkeypatch):
    """A follower cut off by a partition cannot close its zenoh session (it waits on the dead
    link): a run ended mid-partition (Ctrl-C, or its --duration) used to wait out its 10 s grace
    and kill it, with a warning. Here the follower ends on SIGTERM only once its link is back."""
    from types import SimpleNamespace

    monkeypatch.setitem(launch.SHUTDOWN_GRACE_S, "node", 3.0)
    healed = tmp_path / "healed"
    # (the handler ends the child whether or not the link is back when SIGTERM is handled: the
    # launcher heals right after signalling, and a loaded machine may run the handler later)
    cut_off = ("import os, signal, sys, time\n"
               "def on_term(*_):\n"
               f"    while not os.path.exists({str(healed)!r}):\n"
               "        time.sleep(0.02)\n"
               "    sys.exit(0)\n"
               "signal.signal(signal.SIGTERM, on_term)\n"
               "print('ready', flush=True)\ntime.sleep(60)\n")
    follower = _child("follower-2", cut_off, tmp_path)
    calls = []

    def heal(name):
        calls.append(name)
        healed.touch()

    try:
        assert follower.proc.stdout.readline().strip() == "ready"
        launcher = launch.Launcher.__new__(launch.Launcher)
        launcher.routers, launcher.children = [], [follower]
        launcher.topology = SimpleNamespace(heal=heal)
        launcher.injector = SimpleNamespace(partitioned_nodes=lambda: {(2, ""), (-1, "h1")})  # (a host's too)
        t0 = time.monotonic()
        launcher.shutdown()
        assert calls == ["h1", "follower-2"]
        assert follower.proc.returncode == 0 and time.monotonic() - t0 < 2.5
    finally:
        _reap([follower])


def test_mocap_writes_its_statistics_when_its_loop_fails(tmp_path, monkeypatch):
    """The statistics are written as the loop ends, before the session closes, also when the loop
    raised (no router needed: the session part is replaced)."""
    def fake_run_client(args, run):
        run(None, None)
        return True

    def failing_run(self, session, stop):
        self.tick = 7
        raise RuntimeError("the loop failed")

    monkeypatch.setattr(mocap_process, "run_client", fake_run_client)
    monkeypatch.setattr(mocap_process.MocapNode, "run", failing_run)
    p = argparse.ArgumentParser()
    mocap_process.add_parser(p)
    stats = tmp_path / "stats.json"
    args = p.parse_args([str(ROOT / "deploy" / "scenarios" / "paper-formation.toml"), "--stats", str(stats)])
    with pytest.raises(RuntimeError, match="the loop failed"):
        mocap_process.main(args)
    written = json.loads(stats.read_text())
    assert written["ticks"] == 7 and set(written["robots"]) == {"0", "1", "2", "3"}



def test_a_router_restart_of_a_run_over_several_hosts_restarts_every_hosts_router(tmp_path, monkeypatch):
    """restart_router acts on the whole fleet (its report's target is `all`): it used to SIGKILL
    and start again the first host's router only, leaving the other hosts' clients connected. A
    router that had ended before (a crash, reported as such) is not started."""
    from types import SimpleNamespace

    routers = [_child(name, STUBBORN, tmp_path) for name in ("router-h0", "router-h1")]
    ended = _child("router-h2", "print('ready', flush=True)\n", tmp_path)  # (a router that had ended)
    started = []
    try:
        for r in routers:
            assert r.proc.stdout.readline().strip() == "ready"
        assert ended.proc.wait(5) == 0
        launcher = launch.Launcher.__new__(launch.Launcher)
        launcher.routers = [SimpleNamespace(name=r.name) for r in (*routers, ended)]
        launcher.children = [*routers, ended]
        launcher._router_plan = None
        monkeypatch.setattr(launcher, "start_router", lambda plan=None: started.append(plan), raising=False)
        launcher.restart_router(0.1)
        deadline = time.monotonic() + 10
        while launcher._router_plan is not None and time.monotonic() < deadline:
            launcher._router_restart_step()
            time.sleep(0.02)
        assert [r.proc.returncode for r in routers] == [-9, -9] and all(r.expected_exit for r in routers)
        assert started == launcher.routers[:2]  # (each router killed, not the one that had ended)
        assert set(launcher.router_times) == {"killed_wall", "up_wall"}
    finally:
        _reap([*routers, ended])


def test_each_processs_stop_time_is_its_own_not_the_slowest_before_it(tmp_path, monkeypatch, caplog):
    """The group was waited for in turn, so one that ended at once after a slow one was logged
    with the slow one's time."""
    import re

    slow = _child("follower-1", "import signal, sys, time\nsignal.signal(signal.SIGTERM, lambda *_: (time.sleep(0.8), "
                  "sys.exit(0)))\nprint('ready', flush=True)\ntime.sleep(60)\n", tmp_path)
    quick = _child("follower-2", "import signal, sys, time\nsignal.signal(signal.SIGTERM, lambda *_: sys.exit(0))\n"
                   "print('ready', flush=True)\ntime.sleep(60)\n", tmp_path)
    try:
        for c in (slow, quick):
            assert c.proc.stdout.readline().strip() == "ready"
        launcher = launch.Launcher.__new__(launch.Launcher)
        launcher.routers, launcher.children = [], [slow, quick]
        launcher.topology = launcher.injector = None
        with caplog.at_level(logging.INFO, logger="formation.run"):
            launcher.shutdown()
        times = dict(re.findall(r"(follower-\d) (\d+\.\d+)", caplog.text))
        assert float(times["follower-1"]) >= 0.8 and float(times["follower-2"]) < 0.5, times
    finally:
        _reap([slow, quick])
