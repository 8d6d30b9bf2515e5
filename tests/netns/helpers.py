"""Processes and tiny TCP/UDP programs for the netns tests, all run through `ip netns exec`."""

from __future__ import annotations

import re
import subprocess
import sys
import threading
import time
from pathlib import Path

from agents.transport import die_with_parent

ROOT = Path(__file__).resolve().parents[2]
PROBE = Path(__file__).with_name("zprobe.py")

# A TCP echo server: binds HOST PORT, prints READY, answers every connection until killed.
ECHO_SERVER = r"""
import socket, sys, threading
s = socket.socket(); s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
s.bind((sys.argv[1], int(sys.argv[2]))); s.listen(64)
print("READY", flush=True)
def serve(c):
    with c:
        while data := c.recv(4096):
            c.sendall(data)
while True:
    c, _ = s.accept()
    threading.Thread(target=serve, args=(c,), daemon=True).start()
"""

# A TCP client: connects to HOST PORT within TIMEOUT s, sends a line, prints `OK <connect s> <rtt s>`
# (the median echo round trip of 20) or `FAIL <error> <elapsed s>`; exit code 0 / 1.
ECHO_CLIENT = r"""
import socket, statistics, sys, time
host, port, timeout = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
t0 = time.monotonic()
try:
    with socket.create_connection((host, port), timeout=timeout) as c:
        t_conn = time.monotonic() - t0
        rtts = []
        for _ in range(20):
            t = time.monotonic(); c.sendall(b"ping\n"); got = b""
            while len(got) < 5:
                got += c.recv(5 - len(got)) or b"!"
            rtts.append(time.monotonic() - t)
            assert got == b"ping\n", got
    print("OK", t_conn, statistics.median(rtts), flush=True)
except OSError as exc:
    print("FAIL", type(exc).__name__, time.monotonic() - t0, flush=True)
    sys.exit(1)
"""


class Proc:
    """A child process whose stdout lines are collected (with their monotonic arrival time)."""

    def __init__(self, argv: list[str]) -> None:
        self.argv = argv
        self.lines: list[tuple[float, str]] = []
        self._cond = threading.Condition()
        self.proc = subprocess.Popen(argv, cwd=ROOT, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, preexec_fn=die_with_parent)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            with self._cond:
                self.lines.append((time.monotonic(), line.rstrip("\n")))
                self._cond.notify_all()

    def wait_line(self, pattern: str, timeout: float, start: int = 0) -> tuple[int, re.Match]:
        """(index, match) of the first line from ``start`` on matching ``pattern``, within ``timeout`` s."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        with self._cond:
            i = start
            while True:
                while i < len(self.lines):
                    m = rx.search(self.lines[i][1])
                    if m:
                        return i, m
                    i += 1
                left = deadline - time.monotonic()
                if left <= 0 or (self.proc.poll() is not None and not self._reader.is_alive()):
                    raise AssertionError(f"no line matching {pattern!r} within {timeout} s from "
                                         f"{self.argv}; output:\n{self.text()}")
                self._cond.wait(min(left, 0.1))

    def text(self) -> str:
        with self._cond:
            return "\n".join(line for _, line in self.lines[-60:])

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self._reader.join(5)
        self.proc.stdout.close()


def py(code: str, *args: str) -> list[str]:
    return [sys.executable, "-c", code, *args]


def echo_client(topo, where: str, host_ip: str, port: int, timeout: float = 2.0) -> tuple[bool, str, float]:
    """Run ECHO_CLIENT in ``where``'s namespace; (ok, output line, wall time)."""
    t0 = time.monotonic()
    cp = subprocess.run(topo.exec_argv(where, py(ECHO_CLIENT, host_ip, str(port), str(timeout))),
                        capture_output=True, text=True, timeout=timeout + 20, cwd=ROOT)
    return cp.returncode == 0, (cp.stdout + cp.stderr).strip(), time.monotonic() - t0
