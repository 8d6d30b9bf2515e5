"""The lab's long-lived pieces, `formation bridge` and `formation driver`, with a real router: they
say when their router is gone and when it is back (a launcher stopped and started again, with new
credentials, left them running without a word, the new run waiting for frames and driver tokens
that never came), and the bridge waits for the robots as long as it is told."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

from tests.integration.test_router_links import _Router
from tests.support import free_port, stop_process, wait_until

SCENARIO = "deploy/scenarios/paper-formation.toml"


class _Node:
    def __init__(self, *argv: str, stdin=subprocess.DEVNULL) -> None:
        self.lines: list[str] = []
        self.proc = subprocess.Popen([sys.executable, "-m", "deploy.cli", *argv], stdin=stdin,
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def said(self, text: str) -> bool:
        return any(text in line for line in self.lines)

    def stop(self) -> None:
        stop_process(self.proc, 10.0)
        self._reader.join(5.0)
        self.proc.stdout.close()


def test_bridge_and_driver_say_their_router_is_gone_and_back():
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = _Router("--listen", endpoint)
    nodes: list[_Node] = []
    tracker = None
    try:
        wait_until(lambda: router.has(r"^router: "), 30, "the router listening")
        # the tracker's pipe stays open (a tracker that waits for its cameras): the bridge runs on
        tracker = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"], stdout=subprocess.PIPE)
        nodes.append(_Node("bridge", SCENARIO, "--router", endpoint, stdin=tracker.stdout))
        nodes.append(_Node("driver", SCENARIO, "--id", "2", "--router", endpoint))
        bridge, driver = nodes
        # both connected (the bridge waits for robots that never come: it watches its router meanwhile)
        wait_until(lambda: bridge.said("bridge: waiting for robots"), 30, "the bridge to connect")
        time.sleep(3.0)
        assert not bridge.said("no router") and not driver.said("no router"), (bridge.lines, driver.lines)
        assert router.stop() == 0
        lost = f"no router at {endpoint} for 5 s"
        wait_until(lambda: bridge.said(f"bridge: {lost}") and driver.said(f"driver 2: {lost}"), 20,
                   "the bridge and the driver to say their router is gone")
        router = _Router("--listen", endpoint)
        back = f"the router at {endpoint} answers again"
        wait_until(lambda: bridge.said(back) and driver.said(back), 30, "them to say it is back")
        assert bridge.proc.poll() is None and driver.proc.poll() is None
    finally:
        for n in nodes:
            n.stop()
        if tracker is not None:
            tracker.kill()
            tracker.wait(5)
            tracker.stdout.close()
        router.stop()


def test_a_bridge_waits_for_every_robot_as_long_as_it_is_told():
    """`formation hosts --no-mocap` writes the bridge's line: it waited 30 s for the robots, then
    started the run's clock (the leader driving off) without those of hosts started later, where
    the simulated world of the same deployment waits for them forever. `--start-timeout forever`
    waits, saying every 10 s which it waits for; a number of seconds starts without them."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = _Router("--listen", endpoint)
    nodes: list[_Node] = []
    trackers = []
    try:
        wait_until(lambda: router.has(r"^router: "), 30, "the router listening")
        for timeout in ("forever", "1"):
            trackers.append(subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"],
                                             stdout=subprocess.PIPE))
            nodes.append(_Node("bridge", SCENARIO, "--router", endpoint, "--start-timeout", timeout,
                               stdin=trackers[-1].stdout))
        forever, brief = nodes
        wait_until(lambda: brief.said("bridge: publishing frames"), 30, "the 1 s bridge to start")
        assert brief.said("bridge: robots 0, 1, 2, 3 not alive after 1 s: starting anyway"), brief.lines
        wait_until(lambda: forever.said("bridge: waiting for robots 0, 1, 2, 3 to be alive (10 s so far)"), 30,
                   "the patient bridge to say which robots it waits for")
        assert not forever.said("publishing frames") and forever.proc.poll() is None, forever.lines
    finally:
        for n in nodes:
            n.stop()
        for t in trackers:
            t.kill()
            t.wait(5)
            t.stdout.close()
        router.stop()
