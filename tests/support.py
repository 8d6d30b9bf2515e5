"""Helpers every test that runs real processes uses: free ports, bounded waits, /proc, the
router's admin space."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import time
from collections.abc import Callable

from deploy.procs import children_of, pid_alive  # noqa: F401 - re-exported for the tests


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now."""
    return free_ports(1)[0]


def free_ports(n: int) -> list[int]:
    """n distinct TCP ports free on 127.0.0.1 right now (all held open until all are picked, so
    two calls cannot hand out the same port twice)."""
    socks = [socket.socket() for _ in range(n)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def wait_until(predicate: Callable[[], object], timeout: float, what: str = "condition", interval: float = 0.05):
    """The first truthy value of predicate(), polled every interval; AssertionError after timeout."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")


def stop_process(proc: subprocess.Popen, timeout: float = 5.0) -> int:
    """SIGTERM by pid, SIGKILL if it is still there after ``timeout``; the exit code."""
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout)
    return proc.returncode


def router_subscriptions(admin, router_zid: str) -> dict[str, list[str]]:
    """Key expression -> zids of the local clients subscribed to exactly it (the router's admin
    space; the session needs the right to query it)."""
    prefix = f"@/{router_zid}/router/subscriber/"
    out = {}
    for reply in admin.get(prefix + "**", timeout=2.0):
        if reply.ok is not None:
            out[str(reply.ok.key_expr)[len(prefix):]] = json.loads(reply.ok.payload.to_bytes())["clients"]
    return out


def one_follower_toml(name: str = "one", duration_s: float = 0.5, *, extra_leader: str = "", tail: str = "") -> str:
    """A scenario of a leader at the origin driving at 0.1 m/s and one pinned follower 1 m behind
    it, on its slot (``extra_leader``: more lines of [leader]; ``tail``: more tables)."""
    return (f'name = "{name}"\nduration_s = {duration_s}\n[leader]\npose = [0.0, 0.0, 0.0]\nv = "0.1"\n{extra_leader}'
            "[[followers]]\nid = 1\npose = [-1.0, 0.0, 0.0]\nxi = [-1.0, 0.0]\n[graph]\npinned = [1]\n" + tail)
