"""`formation router` says when it links to the routers it connects to, and when it has none:
a deployment over several machines whose routers never met looked like one that worked."""

from __future__ import annotations

import re
import subprocess
import sys
import threading
import time

from tests.support import free_ports, stop_process, wait_until


class _Router:
    def __init__(self, *argv: str) -> None:
        self.lines: list[str] = []
        self.proc = subprocess.Popen([sys.executable, "-m", "deploy.cli", "router", *argv], stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def has(self, pattern: str) -> bool:
        return any(re.search(pattern, line) for line in self.lines)

    def stop(self) -> int:
        rc = stop_process(self.proc, 10.0)
        self._reader.join(5.0)
        assert self.proc.stdout is not None
        self.proc.stdout.close()
        return rc


def test_a_router_says_when_its_links_come_and_go_and_when_it_has_none():
    a_port, b_port, c_port, nobody = free_ports(4)
    a = _Router("--listen", f"tcp/127.0.0.1:{a_port}")
    routers = [a]
    try:
        wait_until(lambda: a.has(r"^router: "), 30, "router a listening")
        a_zid = a.lines[0].split()[-1]
        b = _Router("--listen", f"tcp/127.0.0.1:{b_port}", "--connect", f"tcp/127.0.0.1:{a_port}")
        c = _Router("--listen", f"tcp/127.0.0.1:{c_port}", "--connect", f"tcp/127.0.0.1:{nobody}")
        routers += [b, c]
        wait_until(lambda: b.has(rf"^link: router {a_zid} up$"), 30, "b linked to a")
        wait_until(lambda: a.has(r"^link: router \w+ up$"), 30, "a sees b")
        wait_until(lambda: c.has(r"^link: no router linked after 10 s \(connecting to "
                                 rf"tcp/127\.0\.0\.1:{nobody}: is it started"), 30, "c says it has no link")
        assert a.stop() == 0
        routers.remove(a)
        wait_until(lambda: b.has(rf"^link: router {a_zid} down$"), 30, "b sees a go")
        assert not a.has(r"^link: no router linked")  # a connects to nobody: nothing to miss
        # b without a link: said 10 s after its last went down (it was said a second after, as b
        # had started more than 10 s before, and never again for a later loss)
        gone = len(b.lines)
        time.sleep(3.0)
        assert not any("no router linked" in line for line in b.lines[gone:]), b.lines
        wait_until(lambda: b.has(r"^link: no router linked for 10 s since the last went down \(connecting to "
                                 rf"tcp/127\.0\.0\.1:{a_port}"), 30, "b says it has had no link for 10 s")
    finally:
        for r in routers:
            r.stop()
