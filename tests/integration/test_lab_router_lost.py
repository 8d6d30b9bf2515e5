"""The lab's long-lived pieces, `formation bridge` and `formation driver`, say when their router is
gone and when it is back: a launcher stopped and started again (new credentials) left them running
without a word, the new run waiting for frames and driver tokens that never came."""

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
