"""`formation run` prints where its dashboard serves, also when the port asked for was busy."""

import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from tests.support import free_port

ROOT = Path(__file__).resolve().parents[2]


def test_the_dashboard_address_is_printed_with_the_port_it_really_took(tmp_path):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        taken = busy.getsockname()[1]
        out = subprocess.run([sys.executable, "-m", "deploy.cli", "run", str(ROOT / "deploy/scenarios/paper-formation.toml"),
                              "--duration", "12", "--speed", "2", "--port", str(free_port()),
                              "--dashboard-port", str(taken), "--run-dir", str(tmp_path / "run")],
                             capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    lines = [line for line in out.stdout.splitlines() if line.startswith("dashboard: http://127.0.0.1:")]
    assert len(lines) == 1, out.stdout
    port = int(lines[0].split()[1].rsplit(":", 1)[1])
    assert port != taken and f"(port {taken} was busy)" in lines[0]


def test_on_a_terminal_the_end_line_is_a_line_of_its_own(tmp_path):
    """On a terminal the status line is redrawn in place (\\r); the end line must still start a
    line when the run ends by its --duration (it used to follow the status line on the same one)."""
    import os
    import pty
    import select
    import time

    from tests.support import stop_process

    leader_fd, follower_fd = pty.openpty()
    proc = subprocess.Popen([sys.executable, "-m", "deploy.cli", "run", str(ROOT / "deploy/scenarios/paper-formation.toml"),
                             "--headless", "--lockstep", "--duration", "2", "--port", str(free_port()),
                             "--run-dir", str(tmp_path / "run")],
                            stdin=subprocess.DEVNULL, stdout=follower_fd, stderr=subprocess.DEVNULL, cwd=ROOT)
    os.close(follower_fd)
    out = b""
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline:
            ready, _, _ = select.select([leader_fd], [], [], 1.0)
            if ready:
                try:
                    chunk = os.read(leader_fd, 4096)
                except OSError:  # the terminal closed: the launcher and its children are gone
                    break
                if not chunk:
                    break
                out += chunk
            elif proc.poll() is not None:
                break
        assert proc.wait(30) == 0, out[-2000:]
    finally:
        stop_process(proc)
        os.close(leader_fd)
    text = out.decode(errors="replace").replace("\r\n", "\n")
    assert "\rrobots" in text or "\rt = " in text or "\rwaiting" in text, text[-1000:]  # a status line was drawn
    ends = [line for line in text.split("\n") if "end: t = " in line]
    assert len(ends) == 1 and ends[0].startswith("end: t = 2.00 s"), text[-1000:]


def test_a_dashboard_on_an_ipv6_address_prints_a_url_that_works(tmp_path):
    """An IPv6 host goes in brackets in the URL (http://::1:8080 is no URL); the page is served
    there. No router is needed: the dashboard serves and retries the router meanwhile."""
    import socket
    import time
    import urllib.request

    from tests.support import stop_process

    with socket.socket(socket.AF_INET6) as s:  # a port free on ::1
        s.bind(("::1", 0))
        port = s.getsockname()[1]
    log = (tmp_path / "dashboard.log").open("w+")
    proc = subprocess.Popen([sys.executable, "-m", "deploy.cli", "dashboard", "--host", "::1", "--port", str(port),
                             "--router", f"tcp/127.0.0.1:{free_port()}"], stdout=log, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, cwd=ROOT)
    try:
        deadline = time.monotonic() + 60
        url = None
        while url is None and time.monotonic() < deadline and proc.poll() is None:
            lines = [x for x in (tmp_path / "dashboard.log").read_text().splitlines() if x.startswith("dashboard: ")]
            url = lines[0].split(" ", 1)[1] if lines else None
            time.sleep(0.1)
        assert url == f"http://[::1]:{port}", (tmp_path / "dashboard.log").read_text()
        page = None
        while page is None and time.monotonic() < deadline:
            try:
                with urllib.request.urlopen(url, timeout=5) as r:
                    page = (r.status, r.read(200))
            except OSError:
                time.sleep(0.2)
        assert page is not None and page[0] == 200, (tmp_path / "dashboard.log").read_text()
    finally:
        rc = stop_process(proc, timeout=15)
        log.close()
    assert rc == 0, (tmp_path / "dashboard.log").read_text()[-2000:]


def test_a_dashboard_on_its_own_says_when_its_port_was_busy(tmp_path):
    from tests.support import stop_process, wait_until

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        taken = busy.getsockname()[1]
        # (--dashboard-port, as `formation run` names it: the other tests give --port)
        proc = subprocess.Popen([sys.executable, "-m", "deploy.cli", "dashboard", "--dashboard-port", str(taken), "--router",
                                 f"tcp/127.0.0.1:{free_port()}"], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                stdin=subprocess.DEVNULL, cwd=ROOT, text=True)
        lines: list[str] = []
        reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)  # (viser's banner first)
        reader.start()
        try:
            line = wait_until(lambda: next((x for x in list(lines) if x.startswith("dashboard: ")), None), 60,
                              what="the dashboard's line")
        finally:
            rc = stop_process(proc, timeout=15)
            reader.join(5)
            proc.stdout.close()
    m = re.fullmatch(r"dashboard: http://127\.0\.0\.1:(\d+) \(port (\d+) was busy\)\n", line)
    assert m is not None and int(m.group(2)) == taken != int(m.group(1)), line
    assert rc == 0


class _Dashboard:
    """A `formation dashboard --host HOST` on a free port (no router: the page serves without
    one) and its output lines as they come; ``rc`` once stopped."""

    def __init__(self, host: str) -> None:
        self.host, self.port = host, free_port()
        self.lines: list[str] = []
        self.rc: int | None = None

    def __enter__(self) -> "_Dashboard":
        self.proc = subprocess.Popen([sys.executable, "-m", "deploy.cli", "dashboard", "--host", self.host, "--port",
                                      str(self.port), "--router", f"tcp/127.0.0.1:{free_port()}"],
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                     cwd=ROOT, text=True)
        self.reader = threading.Thread(target=lambda: self.lines.extend(x.rstrip("\n") for x in self.proc.stdout),
                                       daemon=True)
        self.reader.start()
        return self

    def __exit__(self, *exc) -> None:
        from tests.support import stop_process

        self.rc = stop_process(self.proc, timeout=15)
        self.reader.join(5)
        self.proc.stdout.close()


def test_a_dashboard_served_beyond_loopback_warns_that_its_page_has_no_login(tmp_path):
    """README step 4 of "Running on several machines" says `--host 0.0.0.0` to open the dashboard
    from another machine: its page has no login, so anyone who reaches the port holds the
    dashboard's grants (drop links, change the formation, pause the world), and nothing said so."""
    from tests.support import wait_until

    for host, warned in (("0.0.0.0", True), ("127.0.0.1", False)):
        with _Dashboard(host) as dash:
            wait_until(lambda: any(x.startswith("dashboard: ") for x in dash.lines), 60, what="the dashboard line")
            time.sleep(0.5)  # (the warning, if any, follows that line at once)
        lines, port = dash.lines, dash.port
        warning = [x for x in lines if "warning: the page has no login" in x]
        assert bool(warning) == warned, lines
        if warned:
            assert warning == [f"formation dashboard: warning: the page has no login: anyone who reaches port {port} "
                               "of this machine can use its controls (drop links, change the formation, pause the "
                               f"world); an ssh tunnel (ssh -L {port}:127.0.0.1:{port} ...) to a dashboard on 127.0.0.1 "
                               "keeps them yours"], lines


def test_formation_run_with_its_dashboard_beyond_loopback_says_its_page_has_no_login(tmp_path):
    out = subprocess.run([sys.executable, "-m", "deploy.cli", "run", str(ROOT / "deploy/scenarios/paper-formation.toml"),
                          "--duration", "2", "--port", str(free_port()), "--host", "0.0.0.0",
                          "--dashboard-port", str(free_port()), "--run-dir", str(tmp_path / "run")],
                         capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    lines = out.stdout.splitlines()
    i = next(k for k, line in enumerate(lines) if line.startswith("dashboard: http://127.0.0.1:"))  # (not 0.0.0.0)
    port = lines[i].split()[1].rsplit(":", 1)[1]
    assert lines[i + 1] == (f"note: the dashboard's page has no login: anyone who reaches port {port} of this machine "
                            "can use its controls (drop links, change the formation, pause the world)"), out.stdout
    # and where else it serves (the dashboard's second line, passed on)
    assert lines[i + 2].startswith("dashboard also serves on every IPv4 address of this machine (0.0.0.0): "), out.stdout


def test_a_dashboard_on_every_address_prints_urls_a_browser_opens(tmp_path):
    """`--host 0.0.0.0` printed http://0.0.0.0:P, which no browser opens: the first line (the one
    `formation run` reads) is the loopback URL, the next names the machine's other addresses; the
    page opens at each. Likewise for ::. No router is needed."""
    import urllib.request

    from dashboard.urls import local_addresses, served_urls
    from tests.support import wait_until

    for host, family in (("0.0.0.0", "IPv4"), ("::", "IPv6")):
        with _Dashboard(host) as dash:
            lines = dash.lines
            wait_until(lambda: any(x.startswith("dashboard also serves") for x in lines), 60, what="the dashboard's lines")
            first, others = served_urls(host, dash.port, local_addresses())
            ours = [x for x in lines if x.startswith("dashboard")]
            assert ours[:2] == [f"dashboard: {first}", f"dashboard also serves on every {family} address of this "
                                f"machine ({host}): {', '.join(others) or 'no other address found'}"], lines
            for address in [first, *others]:
                with urllib.request.urlopen(address, timeout=10) as r:
                    assert r.status == 200, address
        assert dash.rc == 0, dash.lines
