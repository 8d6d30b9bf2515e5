"""Helpers for the security tests: a real `formation router --config` process on a free loopback
port, sample collectors, and a bounded publish loop with a positive control."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import zenoh

ROOT = Path(__file__).resolve().parents[2]
PAPER_FORMATION = ROOT / "deploy" / "scenarios" / "paper-formation.toml"

from tests.support import free_port, free_ports, router_subscriptions, stop_process, wait_until  # noqa: E402,F401 - shared helpers


@dataclass
class Router:
    proc: subprocess.Popen
    zid: str
    endpoint: str
    log_path: Path

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")


def start_router(config: Path, endpoint: str, log_path: Path, timeout: float = 15.0) -> Router:
    """``formation router --config CONFIG`` as a child; returns once it prints its ready line."""
    out = log_path.open("wb")
    proc = subprocess.Popen([sys.executable, "-m", "deploy.cli", "router", "--config", str(config),
                             "--listen", endpoint], cwd=ROOT, stdout=out, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    out.close()
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for line in log_path.read_text(errors="replace").splitlines():
            if line.startswith(f"router: {endpoint} "):
                return Router(proc, line.split()[-1], endpoint, log_path)
        if proc.poll() is not None:
            raise AssertionError(f"router exited with {proc.returncode}:\n{log_path.read_text()[-2000:]}")
        time.sleep(0.02)
    stop_router(Router(proc, "", endpoint, log_path))
    raise AssertionError(f"router not ready within {timeout} s:\n{log_path.read_text()[-2000:]}")


def stop_router(router: Router, timeout: float = 5.0) -> int:
    """SIGTERM by pid, SIGKILL if it is still there after ``timeout``; the exit code."""
    return stop_process(router.proc, timeout)


class Collector:
    """A subscriber callback that keeps (key, payload) of every sample."""

    def __init__(self) -> None:
        self._items: list[tuple[str, bytes]] = []
        self._lock = threading.Lock()

    def __call__(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self._items.append((str(sample.key_expr), sample.payload.to_bytes()))

    @property
    def items(self) -> list[tuple[str, bytes]]:
        with self._lock:
            return list(self._items)

    def keys(self) -> set[str]:
        return {k for k, _ in self.items}

    def payloads(self) -> set[bytes]:
        return {p for _, p in self.items}

    def count(self, key: str | None = None, payload: bytes | None = None) -> int:
        return sum(1 for k, p in self.items if (key is None or k == key) and (payload is None or p == payload))


def pump(actions: list[Callable[[], None]], until: Callable[[], bool], *, timeout: float = 5.0,
         period: float = 0.01, settle: float = 0.3) -> None:
    """Call every action each ``period`` until ``until()`` holds (the positive control), then
    keep going for ``settle`` s so that anything that would leak has had its chance."""
    deadline = time.monotonic() + timeout
    while not until():
        if time.monotonic() > deadline:
            raise AssertionError(f"positive control not reached within {timeout} s")
        for act in actions:
            act()
        time.sleep(period)
    end = time.monotonic() + settle
    while time.monotonic() < end:
        for act in actions:
            act()
        time.sleep(period)


def router_sessions(admin: zenoh.Session, router_zid: str) -> list[dict]:
    """The sessions (clients and routers) a router has, from its admin space."""
    for reply in admin.get(f"@/{router_zid}/router", timeout=2.0):
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_bytes())["sessions"]
    return []


_OPEN_SCRIPT = """
import json, sys, zenoh
from agents.transport import Credentials, client_config
spec = json.loads(sys.argv[1])
zenoh.init_log_from_env_or("warn")
conf = client_config(spec["endpoints"], Credentials(**spec["creds"]), timeout_ms=0)
if spec.get("tls") is not None:
    conf.insert_json5("transport/link/tls", json.dumps(spec["tls"]))
try:
    with zenoh.open(conf):
        print("RESULT OPEN", flush=True)
except zenoh.ZError as exc:
    print("RESULT REFUSED", exc, flush=True)
"""


def open_in_subprocess(endpoints: list[str], creds: dict, tls: dict | None = None,
                       timeout: float = 30.0) -> tuple[bool, str]:
    """Try to open a client in a fresh process with zenoh's WARN log on: (opened, output).
    The log names the cause of a refusal (e.g. the TLS alert the router sent)."""
    spec = json.dumps({"endpoints": endpoints, "creds": creds, "tls": tls})
    env = {**os.environ, "RUST_LOG": "warn"}
    res = subprocess.run([sys.executable, "-c", _OPEN_SCRIPT, spec], cwd=ROOT, capture_output=True, text=True,
                         timeout=timeout, env=env, stdin=subprocess.DEVNULL)
    output = res.stdout + res.stderr
    return "RESULT OPEN" in output, output
