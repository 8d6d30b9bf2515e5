"""`formation driver`'s exit code and its warnings against a real router, with this test as the
robot (publishing its commands) and as its base program: 1 when the base program stops reading
and the driver ends owing it a stop line, 1 when the base program ends mid-run, 0 when a reading
base got its last stop line. (It exited 0 in all three, and said nothing of a base program that
stopped reading until its SIGTERM.)"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time

from agents import wire
from agents.transport import open_client
from tests.support import free_port, stop_process, wait_until
from tests.unit.test_bridge_driver import ROOT

SCENARIO = "deploy/scenarios/paper-formation.toml"


class _Driver:
    """`formation driver --id 2`, its stderr read as it comes; its stdout left to the test."""

    def __init__(self, endpoint: str) -> None:
        self.err: list[str] = []
        self.proc = subprocess.Popen([sys.executable, "-m", "deploy.cli", "--log-level", "INFO", "driver", SCENARIO,
                                      "--id", "2", "--router", endpoint], cwd=ROOT, stdin=subprocess.DEVNULL,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.reader = threading.Thread(target=lambda: self.err.extend(self.proc.stderr), daemon=True)
        self.reader.start()

    def said(self, text: str) -> bool:
        return any(text in line for line in self.err)

    def end(self) -> tuple[int, str]:
        rc = stop_process(self.proc, 10.0)
        self.reader.join(5.0)
        for f in (self.proc.stdout, self.proc.stderr):
            f.close()
        return rc, "".join(self.err)


def test_a_driver_exits_1_when_its_base_program_stops_reading_or_ends_and_0_when_its_base_was_told():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = subprocess.Popen([sys.executable, "-m", "deploy.cli", "router", "--listen", endpoint], cwd=ROOT,
                              stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    publishing = threading.Event()
    drivers: list[_Driver] = []
    try:
        with open_client([endpoint]) as session:
            pub = session.declare_publisher(wire.cmd_key("default", 2))

            def robot() -> None:  # robot 2's commands at 100 Hz while the test wants them
                seq = 0
                while publishing.is_set():
                    pub.put(wire.encode(wire.Command(version=wire.PROTOCOL_VERSION, sender=2, seq=seq,
                                                     stamp=seq * 0.01, wall=time.time(), v=0.2, w=0.1, frame_wall=0.0)))
                    seq += 1
                    time.sleep(0.01)

            publishing.set()
            sender = threading.Thread(target=robot, daemon=True)
            sender.start()

            # a base program that stops reading: warned of at once, and exit 1 for the lost stop line
            stuck = _Driver(endpoint)
            drivers.append(stuck)
            wait_until(lambda: stuck.said("the base program is not reading its commands"), 30,
                       "the driver to say its base program does not read")
            assert stuck.proc.poll() is None
            rc, err = stuck.end()
            assert rc == 1, (rc, err)
            assert "no room in the base's pipe for the last stop line" in err, err

            # a base program that reads a few lines and ends mid-run, the base moving
            ending = _Driver(endpoint)
            drivers.append(ending)
            for _ in range(5):
                assert json.loads(ending.proc.stdout.readline())["v"] == 0.2
            ending.proc.stdout.close()
            ending.proc.wait(10)
            rc, err = ending.end()
            assert rc == 1, (rc, err)
            assert "stdout closed (the base program ended): stopping, exit 1" in err, err

            # a base that reads every line: its last stop line reaches it, exit 0
            told = _Driver(endpoint)
            drivers.append(told)
            lines: list[dict] = []
            reading = threading.Thread(target=lambda: lines.extend(json.loads(x) for x in told.proc.stdout),
                                       daemon=True)
            reading.start()
            wait_until(lambda: len(lines) > 20, 30, "the reading base's commands")
            told.proc.send_signal(signal.SIGTERM)
            told.proc.wait(10)
            reading.join(5.0)
            rc, err = told.end()
            assert rc == 0, (rc, err)
            assert lines[-1] == {"v": 0.0, "w": 0.0, "seq": -1, "stamp": None, "stop": "driver stopped"}
            publishing.clear()
            sender.join(5.0)
            pub.undeclare()
    finally:
        publishing.clear()
        for d in drivers:
            if d.proc.poll() is None:
                stop_process(d.proc, 10.0)
        stop_process(router)
