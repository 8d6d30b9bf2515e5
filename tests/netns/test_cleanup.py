"""Nothing is left behind: close(), SIGTERM, and cleanup_stale after a SIGKILLed run."""

from __future__ import annotations

import os
import signal
import subprocess
import time

import pytest

from deploy.netns import NetnsError, Topology, _ns_pids, cleanup_stale, netns_available

from .conftest import new_tag
from .helpers import Proc, py

REASON = netns_available()
pytestmark = [pytest.mark.netns, pytest.mark.skipif(REASON is not None, reason=f"netns unavailable: {REASON}")]

# Builds a two-host topology with a node, starts `sleep` inside the node (not tied to this
# process), prints READY <sleep pid>, then waits to be killed.
BUILD_AND_WAIT = r"""
import subprocess, sys, time
from deploy.netns import Topology
topo = Topology(sys.argv[1], ["h0", "h1"])
topo.add_node("a", "h0"); topo.add_node("c", "h1"); topo.partition("a")
sleeper = subprocess.Popen(topo.exec_argv("a", ["sleep", "300"]))
print("READY", sleeper.pid, flush=True)
time.sleep(300)
"""


def namespaces() -> set[str]:
    out = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, timeout=10, check=True).stdout
    return {line.split()[0] for line in out.splitlines() if line.strip()}


def root_links() -> set[str]:
    out = subprocess.run(["ip", "-o", "link", "show"], capture_output=True, text=True, timeout=10, check=True).stdout
    return {line.split(":")[1].strip() for line in out.splitlines()}


def running(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def mine(tag: str) -> set[str]:
    return {ns for ns in namespaces() if ns.startswith(tag)}


def test_close_removes_every_namespace_and_link():
    links_before = root_links()
    tag = new_tag()
    topo = Topology(tag, ["h0", "h1"])
    try:
        topo.add_node("a", "h0")
        topo.add_node("c", "h1")
        topo.partition("a")
        assert mine(tag) == {f"{tag}-h0", f"{tag}-h1", f"{tag}.wan", f"{tag}-a", f"{tag}-c"}
        assert root_links() == links_before, "the root namespace must hold no link of the topology"
        sleeper = subprocess.Popen(topo.exec_argv("c", ["sleep", "300"]))  # left running on purpose
        # inside once `ip netns exec` has entered the namespace: a close() before that found no pid
        # in it and the sleeper ran on in a deleted namespace (one CI run: killed by this test 10 s on)
        deadline = time.monotonic() + 10.0
        while sleeper.pid not in _ns_pids(topo.namespace("c")) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert sleeper.pid in _ns_pids(topo.namespace("c"))
    finally:
        topo.close()
    try:
        assert sleeper.wait(10) == -signal.SIGTERM, "close() stops what still runs inside its namespaces"
    finally:
        if sleeper.poll() is None:
            sleeper.kill()
            sleeper.wait(5)
    assert mine(tag) == set()
    assert root_links() == links_before
    topo.close()  # idempotent
    with pytest.raises(NetnsError, match="closed"):
        topo.add_node("b", "h0")


def test_sigterm_removes_the_topology():
    tag = new_tag()
    p = Proc(py("import sys, time\nfrom deploy.netns import Topology\nt = Topology(sys.argv[1], ['h0'])\n"
                "t.add_node('a', 'h0')\nt2 = Topology(sys.argv[1] + 'b', ['h0', 'h1'])\n"
                "print('READY', flush=True)\ntime.sleep(300)", tag))
    try:
        p.wait_line("READY", 30)
        assert mine(tag) == {f"{tag}-h0", f"{tag}-a", f"{tag}b-h0", f"{tag}b-h1", f"{tag}b.wan"}
        p.proc.send_signal(signal.SIGTERM)
        assert p.proc.wait(15) == -signal.SIGTERM, p.text()
        assert mine(tag) == set(), p.text()
    finally:
        p.stop()


def test_cleanup_stale_removes_a_killed_runs_leftovers_only():
    prefix = new_tag()
    dead, foreign, empty = f"{prefix}dead", f"{prefix}foreign", f"{prefix}empty"
    crasher = Proc(py(BUILD_AND_WAIT, dead))
    sleeper_pid = None
    try:
        _, m = crasher.wait_line(r"READY (\d+)", 30)
        sleeper_pid = int(m.group(1))
        crasher.proc.kill()  # SIGKILL: no cleanup runs
        crasher.proc.wait(10)
        left = mine(dead)
        assert left == {f"{dead}-h0", f"{dead}-h1", f"{dead}.wan", f"{dead}-a", f"{dead}-c"}
        assert running(sleeper_pid)
        subprocess.run(["ip", "netns", "add", empty], check=True, timeout=10)  # killed before its mark
        # a run setting up its namespaces this moment (named after its live pid, not marked yet)
        starting = f"{prefix}{os.getpid()}-h0"
        subprocess.run(["ip", "netns", "add", starting], check=True, timeout=10)
        subprocess.run(["ip", "netns", "add", foreign], check=True, timeout=10)  # someone else's
        subprocess.run(["ip", "-n", foreign, "link", "set", "lo", "alias", "not formation"], check=True, timeout=10)
        with Topology(f"{prefix}live", ["h0"]) as live:
            live.add_node("a", "h0")
            assert cleanup_stale(prefix) == len(left) + 1
            assert mine(prefix) == {f"{prefix}live-h0", f"{prefix}live-a", foreign, starting}
            subprocess.run(["ip", "netns", "del", starting], check=True, timeout=10)
            assert not running(sleeper_pid), "processes inside stale namespaces are stopped"
            assert cleanup_stale(prefix) == 0
        assert mine(prefix) == {foreign}
    finally:
        crasher.stop()
        if sleeper_pid is not None and running(sleeper_pid):
            os.kill(sleeper_pid, signal.SIGKILL)
        for ns in mine(prefix):
            subprocess.run(["ip", "netns", "del", ns], timeout=10)
    with pytest.raises(NetnsError, match="non-empty prefix"):
        cleanup_stale("")


def test_formation_run_without_the_rights_for_namespaces_is_one_line_and_exit_2_before_anything(tmp_path):
    """--netns needs root's CAP_SYS_ADMIN and CAP_NET_ADMIN: without them (here dropped with
    setpriv) formation run says so in one line and exits 2 before making its run directory, as
    for any precondition (it printed its run line, made the directory and exited 1)."""
    import shutil
    import sys
    from pathlib import Path

    if shutil.which("setpriv") is None:
        pytest.skip("no setpriv (util-linux) to drop the capabilities with")
    scenario = Path(__file__).resolve().parents[2] / "deploy" / "scenarios" / "lab-two-hosts.toml"
    r = subprocess.run(["setpriv", "--bounding-set=-sys_admin,-net_admin", sys.executable, "-m", "deploy.cli", "run",
                        str(scenario), "--netns", "--headless", "--run-dir", str(tmp_path / "run")],
                       capture_output=True, text=True, timeout=60, cwd=Path(__file__).resolve().parents[2])
    assert r.returncode == 2, r.stderr
    assert r.stderr.startswith("formation run: error: --netns: ") and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert r.stdout == "" and not (tmp_path / "run").exists()
