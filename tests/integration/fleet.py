"""Helpers for tests that run the real fleet: free ports, a `formation run` under control,
process inspection through /proc, and a zenoh client for the test itself."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

from deploy.launch import MOCAP_STATS, shutdown_worst_case_s
from tests.support import children_of, free_port, pid_alive, wait_until  # noqa: F401 - used by the tests

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = ROOT / "deploy" / "scenarios"


class FleetRun:
    """`formation run SCENARIO ...` as a subprocess; use as a context manager."""

    def __init__(self, scenario: str | Path, *args: str, run_dir: Path, port: int | None = None,
                 headless: bool = True) -> None:
        self.port = port or free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.run_dir = Path(run_dir)
        self.argv = [sys.executable, "-m", "deploy.cli", "--log-level", "INFO", "run", str(scenario),
                     "--port", str(self.port), "--run-dir", str(self.run_dir), *args]
        if headless:
            self.argv.append("--headless")
        self.proc: subprocess.Popen | None = None
        self.lines: list[str] = []
        self._reader: threading.Thread | None = None

    def __enter__(self) -> "FleetRun":
        self.proc = subprocess.Popen(self.argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, text=True)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        def started():
            if self.proc.poll() is not None:
                raise AssertionError(f"formation run exited with {self.proc.returncode}: " + "\n".join(self.lines))
            return any(line.startswith("router: ") for line in self.lines)

        wait_until(started, 30, what="the router line")
        return self

    def _read(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def children(self) -> dict[int, str]:
        assert self.proc is not None
        return children_of(self.proc.pid)

    def wait_for_robots(self, n: int, timeout: float = 60.0) -> dict[int, str]:
        def robots():
            kids = self.children()
            return kids if sum(" follower " in c or " leader " in c for c in kids.values()) >= n else None

        return wait_until(robots, timeout, what=f"{n} robot processes")

    def wait_for_children(self, n: int, timeout: float = 60.0) -> dict[int, str]:
        def enough():
            kids = self.children()
            return kids if len(kids) >= n else None

        return wait_until(enough, timeout, what=f"{n} child processes")

    def wait(self, timeout: float) -> int:
        assert self.proc is not None
        rc = self.proc.wait(timeout)
        if self._reader is not None:
            self._reader.join(5)
        return rc

    def stop(self, timeout: float | None = None) -> int:
        """SIGTERM the launcher and wait (by default 10 s past its own worst case: every node's
        grace, then the recorder's, then each router's); killed if it does not exit."""
        assert self.proc is not None
        if timeout is None:
            routers = sum(line.startswith("router: ") for line in self.lines)
            timeout = shutdown_worst_case_s(max(1, routers)) + 10.0
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        if self._reader is not None:
            self._reader.join(5)
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        return self.proc.returncode

    def __exit__(self, *exc) -> None:
        kids = self.children() if self.proc is not None and self.proc.poll() is None else {}
        self.stop()
        for pid in kids:  # the launcher stops its children; make sure, by pid
            if pid_alive(pid):
                os.kill(pid, signal.SIGKILL)

    def mocap_stats(self) -> dict:
        """The mocap's statistics, written when it stops: after the run (call outside the ``with``)."""
        path = self.run_dir / MOCAP_STATS
        if not path.exists():
            tail = "\n".join(self.lines[-30:])
            log_tail = "\n".join(self.log("mocap").splitlines()[-30:])
            raise AssertionError(f"{path} was not written; the launcher's last lines:\n{tail}\n"
                                 f"the mocap's log ends:\n{log_tail}")
        return json.loads(path.read_text())

    def creds(self, role: str):
        """The credentials of a role of this run (authentication is on by default)."""
        from agents.transport import Credentials

        path = self.run_dir / "credentials" / f"{role}.json"
        wait_until(path.exists, 30, what=f"{path}")
        return Credentials.load(path)

    def log(self, name: str) -> str:
        path = self.run_dir / "logs" / f"{name}.log"
        return path.read_text(errors="replace") if path.exists() else ""
