"""The live dashboard in a real browser: Debian's chromium (headless, driven by playwright)
looking at a real fleet (`formation run`: router, mocap, leader, 3 followers, dashboard).

"Robots online" counts the robots whose process holds its liveliness token ``alive/<id>``: the
leader (0) and the followers (1..3) of paper-formation, so 4. Chromium must be installed
(``apt-get install chromium``; .ci/run does it): without it these tests fail, they do not skip.
"""

from __future__ import annotations

import io
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from agents import wire
from agents.transport import Credentials, open_client
from dashboard.bench import gui_input
from deploy.launch import shutdown_worst_case_s
from tests.support import free_port, free_ports, wait_until

pytestmark = pytest.mark.browser

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "deploy" / "scenarios" / "paper-formation.toml"
ARTIFACTS = ROOT / "test-artifacts"
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
                 "--disable-background-networking", "--disable-component-update", "--no-first-run"]
FLEET = "default"  # paper-formation names no fleet
FLEET_SIZE = 4  # leader + 3 followers

# SwiftShader on a shared 2-core machine: the first frames of a page can take many seconds.
STARTUP_S = 120.0
UI_S = 20.0


# The live fleet's frame rate here (paper-formation's is 100 Hz). chromium draws the live scene in
# software at about one core whatever the update rate (measured), and the fleet takes 0.6 of a
# core at 100 Hz against 0.3 at 50 Hz: room the page needs on a slow machine (in a CI run about
# 1.6 times slower than usual a tab got no panel within 60 s).
LIVE_RATE_HZ = 50.0


class Fleet:
    """`formation run paper-formation` as a subprocess, stopped by its pid."""

    def __init__(self, run_dir: Path) -> None:
        self.run_dir = run_dir
        self.router_port, self.dashboard_port = free_ports(2)
        self.log_path = run_dir / "launcher.log"
        self.log = self.log_path.open("wb")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "deploy.cli", "run", str(SCENARIO), "--rate", str(LIVE_RATE_HZ),
             "--port", str(self.router_port), "--dashboard-port", str(self.dashboard_port), "--run-dir", str(run_dir)],
            stdout=self.log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=ROOT)
        self.endpoint = f"tcp/127.0.0.1:{self.router_port}"
        self.url = f"http://127.0.0.1:{self.dashboard_port}/"

    def credentials(self, role: str) -> list[str]:
        """``--credentials FILE`` of a role of this run, if the run made credentials (the router
        then refuses clients without them), else nothing."""
        path = self.run_dir / "credentials" / f"{role}.json"
        return ["--credentials", str(path)] if path.exists() else []

    def logs(self) -> str:
        parts = [self.log_path.read_text(errors="replace")]
        dash = self.run_dir / "logs" / "dashboard.log"
        if dash.exists():
            parts.append("--- dashboard.log ---\n" + dash.read_text(errors="replace"))
        return "\n".join(parts)[-6000:]

    def serving(self) -> bool:
        if self.proc.poll() is not None:
            raise AssertionError(f"formation run exited with {self.proc.returncode}:\n{self.logs()}")
        try:
            with urllib.request.urlopen(self.url, timeout=2) as resp:
                return resp.status == 200
        except OSError:
            return False

    def stop(self) -> int:
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGTERM)
            wait_s = shutdown_worst_case_s() + 10.0  # past the launcher's own kills, which it logs
            try:
                self.proc.wait(timeout=wait_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
                raise AssertionError(f"formation run ignored SIGTERM for {wait_s:.0f} s:\n{self.logs()}") from None
        self.log.close()
        return self.proc.returncode


class Watcher:
    """The test's own zenoh client: the followers' telemetry and the control messages to them."""

    def __init__(self, session) -> None:
        self.lock = threading.Lock()
        self.telemetry: dict[int, wire.Telemetry] = {}
        self.ctl: list[tuple[int, object]] = []
        self._tel_inbox = wire.Inbox(wire.Telemetry, _log(), check_seq=False)
        self._ctl_inbox = wire.Inbox(wire.RobotControl, _log(), check_seq=False)
        self.subs = [session.declare_subscriber(wire.telemetry_key(FLEET, i), self._on_tel) for i in (1, 2, 3)]
        self.subs += [session.declare_subscriber(wire.ctl_robot_key(FLEET, i), lambda s, i=i: self._on_ctl(i, s))
                      for i in (1, 2, 3)]

    def _on_tel(self, sample) -> None:
        msg = self._tel_inbox.accept(str(sample.key_expr), sample.payload.to_bytes())
        if msg is not None:
            with self.lock:
                self.telemetry[msg.sender] = msg

    def _on_ctl(self, robot: int, sample) -> None:
        msg = self._ctl_inbox.accept(str(sample.key_expr), sample.payload.to_bytes())
        if msg is not None:
            with self.lock:
                self.ctl.append((robot, msg))

    def link_state(self, robot: int, peer: int) -> str | None:
        with self.lock:
            tel = self.telemetry.get(robot)
        if tel is None:
            return None
        return next((link.state for link in tel.links if link.peer == peer), None)

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()


def _log():
    import logging

    return logging.getLogger("test.browser")


def gui_float(page, label: str) -> float:
    text = gui_input(page, label).input_value().split()[0]
    return float("nan") if text == "-" else float(text)


def click(page, button: str) -> None:
    """Click a panel button. Without waiting for navigations afterwards: the page never navigates,
    and a page busy drawing in software can leave that wait hanging."""
    page.get_by_role("button", name=button, exact=True).click(no_wait_after=True)


def link_row(page, label: str):
    return page.locator("tr").filter(has=page.get_by_role("cell", name=label, exact=True))


# -- fixtures -------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    f = Fleet(tmp_path_factory.mktemp("fleet"))
    try:
        wait_until(f.serving, STARTUP_S, "the dashboard to serve its page")
        yield f
    finally:
        rc = f.stop()
    assert rc == 0, f"formation run exited with {rc}:\n{f.logs()}"
    dash_log = (f.run_dir / "logs" / "dashboard.log").read_text(errors="replace")
    assert "Traceback" not in dash_log and "scene update failed" not in dash_log, dash_log[-4000:]


@pytest.fixture(scope="module")
def watcher(fleet):
    creds = fleet.credentials("admin")  # reads everything of the fleet, when the run has an ACL
    with open_client([fleet.endpoint], Credentials.load(creds[1] if creds else None)) as session:
        w = Watcher(session)
        try:
            yield w
        finally:
            w.close()


@pytest.fixture(scope="module")
def browser(fleet, tmp_path_factory):
    """A fresh chromium profile; torn down before the fleet (viser stops slowly under open sockets)."""
    if not Path(CHROMIUM).exists() or shutil.which(CHROMIUM) is None:
        pytest.fail(f"{CHROMIUM} is missing: install Debian's chromium (apt-get install chromium; .ci/run does it)")
    from playwright.sync_api import sync_playwright

    profile = tmp_path_factory.mktemp("chromium-profile")
    assert not any(profile.iterdir())
    with sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(
            str(profile), executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS,
            viewport={"width": 1280, "height": 800})
        ctx.set_default_timeout(UI_S * 1000)
        try:
            yield ctx
        finally:
            ctx.close()


@pytest.fixture(scope="module")
def page(browser, fleet):
    page = browser.pages[0] if browser.pages else browser.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(fleet.url)
    yield page
    assert not errors, f"errors in the page: {errors}"


# -- tests ---------------------------------------------------------------------------------------
def test_robots_online_equals_the_fleet_size(page, fleet):
    from playwright.sync_api import expect

    expect(gui_input(page, "Robots online")).to_have_value(f"{FLEET_SIZE} of {FLEET_SIZE}", timeout=STARTUP_S * 1000)
    expect(gui_input(page, "Router")).to_have_value(f"connected to {fleet.endpoint}")
    wait_until(lambda: gui_input(page, "Frame rate").input_value() != "-", UI_S, "a frame rate")
    # a 50 Hz world (LIVE_RATE_HZ), with slack for a loaded machine (a read during a stall says 0: read again)
    wait_until(lambda: gui_float(page, "Frame rate") > 20.0, UI_S, "a frame rate above 20 Hz")


def test_E_falls_after_a_reset(page):
    """Reset the world from the page; E(t) starts high again and falls as the followers form up.

    The world is paused first, so the reset holds at t = 0 until resumed: a page that shows the
    fleet a few seconds late (a loaded machine: seen in CI) still sees it, where a running world
    would be past the formation's first seconds by then."""
    click(page, "Pause")
    wait_until(lambda: gui_input(page, "World").input_value() == "paused", UI_S, "World: paused")
    click(page, "Reset world")
    wait_until(lambda: gui_float(page, "Sim time") == 0.0, UI_S, "the reset to show in Sim time")
    wait_until(lambda: gui_input(page, "Last action").input_value().startswith("world reset"), UI_S,
               "Last action: world reset")
    # E of paper-formation at its start poses: 35 (it stays above 1 until t = 5.2 s)
    wait_until(lambda: gui_float(page, "E(t)") > 1.0, UI_S, "E(t) of the start poses")
    e1 = gui_float(page, "E(t)")
    click(page, "Resume")
    wait_until(lambda: gui_float(page, "Sim time") > 5.0, 60.0, "5 s of simulated time")
    e2 = gui_float(page, "E(t)")
    assert e2 < 0.5 * e1, f"E(t) did not fall: {e1} at t = 0, {e2} later"
    wait_until(lambda: gui_input(page, "World").input_value() == "running", UI_S, "World: running")


def _plot_pixels(page, title: str, rgb: tuple[int, int, int]) -> int:
    """Pixels of a panel plot's canvas within 40 of colour ``rgb`` (its line)."""
    from PIL import Image

    plot = page.locator(".uplot").filter(has_text=title).first
    png = plot.locator("canvas").first.screenshot(timeout=60_000)
    a = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int64)
    return int((np.abs(a - np.array(rgb)).max(axis=-1) < 40).sum())


def test_the_plots_draw_again_after_a_reset_while_paused(page):
    """Pause, Reset world (the history is emptied and stays empty while paused), Resume: the E(t)
    and min-distance plots went blank for good in the open tab (only their axes drawn), though the
    server had the new history (a second tab showed it)."""
    _wait_for_plot_lines(page, "before the reset")
    click(page, "Pause")
    wait_until(lambda: gui_input(page, "World").input_value() == "paused", UI_S, "World: paused")
    click(page, "Reset world")
    wait_until(lambda: gui_float(page, "Sim time") == 0.0, UI_S, "the reset to show in Sim time")
    time.sleep(2.0)  # several plot updates while paused after the reset
    click(page, "Resume")
    wait_until(lambda: gui_float(page, "Sim time") > 3.0, 60.0, "3 s of simulated time")
    _wait_for_plot_lines(page, "after the reset")


def _wait_for_plot_lines(page, when: str) -> None:
    seen = []
    deadline = time.monotonic() + UI_S
    while True:
        seen.append((_plot_pixels(page, "E(t)", (31, 119, 180)), _plot_pixels(page, "Min distance", (44, 160, 44))))
        if seen[-1][0] > 30 and seen[-1][1] > 30:
            return
        if time.monotonic() > deadline:
            ARTIFACTS.mkdir(exist_ok=True)
            page.screenshot(path=str(ARTIFACTS / "plots-blank.png"))
            raise AssertionError(f"the plots drew no line {when}: line pixels (E, distance) {seen}")
        time.sleep(0.5)


def test_pause_and_resume(page):
    click(page, "Pause")
    wait_until(lambda: gui_input(page, "World").input_value() == "paused", UI_S, "World: paused")
    t1 = gui_float(page, "Sim time")
    time.sleep(1.0)
    assert gui_float(page, "Sim time") == t1
    click(page, "Resume")
    wait_until(lambda: gui_float(page, "Sim time") > t1 + 0.5, UI_S, "the world to run again")
    wait_until(lambda: gui_input(page, "World").input_value() == "running", UI_S, "World: running")


def test_dropping_link_1_2_shows_in_the_page_and_in_follower_1_telemetry(page, watcher):
    from playwright.sync_api import expect

    row = link_row(page, "1-2")
    expect(row.get_by_role("cell", name="fresh", exact=True)).to_have_count(1, timeout=UI_S * 1000)
    wait_until(lambda: watcher.link_state(1, 2) == "fresh", UI_S, "follower 1 to report link 1-2 fresh")

    page.get_by_label("Link", exact=True).click()
    page.get_by_role("option", name="1-2", exact=True).click()
    expect(page.get_by_label("Link", exact=True)).to_have_value("1-2")
    click(page, "Drop link")

    wait_until(lambda: watcher.link_state(1, 2) == "dropped", UI_S, "follower 1's telemetry: link from 2 dropped")
    expect(row.get_by_role("cell", name="dropped", exact=True)).to_have_count(1, timeout=UI_S * 1000)
    def sent():
        with watcher.lock:
            return list(watcher.ctl)

    drop_1 = (1, wire.SetLink(version=wire.PROTOCOL_VERSION, peer=2, up=False))
    drop_2 = (2, wire.SetLink(version=wire.PROTOCOL_VERSION, peer=1, up=False))
    wait_until(lambda: drop_1 in sent() and drop_2 in sent(), UI_S, "SetLink to both ends of 1-2")
    wait_until(lambda: watcher.link_state(2, 1) == "dropped", UI_S, "follower 2's telemetry: link from 1 dropped")
    # the leader link of follower 1 is untouched (a stalled leader can make it stale for a moment)
    wait_until(lambda: watcher.link_state(1, 0) == "fresh", UI_S, "follower 1's leader link fresh")
    # on the chain leader -> 1 - 2 - 3, followers 2 and 3 no longer hear of the leader
    expect(gui_input(page, "Leader path")).to_have_value("1 of 3 followers reached; cut off: 2, 3 (dead-reckoning)",
                                                          timeout=UI_S * 1000)

    click(page, "Restore link")
    wait_until(lambda: watcher.link_state(1, 2) == "fresh", UI_S, "follower 1's telemetry: link from 2 fresh again")
    expect(row.get_by_role("cell", name="fresh", exact=True)).to_have_count(1, timeout=UI_S * 1000)
    expect(gui_input(page, "Leader path")).to_have_value("3 of 3 followers reached", timeout=UI_S * 1000)


def test_making_link_2_3_lossy_shows_in_the_page_and_in_both_ends_telemetry(page, watcher):
    """Loss 0.3, Make link lossy: both ends get SetLink with the loss and report the link
    "lossy" (up, losing samples on purpose), the link table too; Restore link ends it."""
    from playwright.sync_api import expect

    row = link_row(page, "2-3")
    wait_until(lambda: watcher.link_state(2, 3) == "fresh", UI_S, "follower 2 to report link 2-3 fresh")
    page.get_by_label("Link", exact=True).click()
    page.get_by_role("option", name="2-3", exact=True).click()
    expect(page.get_by_label("Link", exact=True)).to_have_value("2-3")
    loss = gui_input(page, "Loss")
    loss.fill("0.3")
    loss.press("Tab")
    click(page, "Make link lossy")
    def sent():
        with watcher.lock:
            return list(watcher.ctl)

    lossy = [(2, wire.SetLink(version=wire.PROTOCOL_VERSION, peer=3, up=True, loss=0.3, seed=0)),
             (3, wire.SetLink(version=wire.PROTOCOL_VERSION, peer=2, up=True, loss=0.3, seed=0))]
    wait_until(lambda: all(m in sent() for m in lossy), UI_S, f"SetLink with loss 0.3 to both ends of 2-3 (sent: {sent()})")
    wait_until(lambda: watcher.link_state(2, 3) == watcher.link_state(3, 2) == "lossy", UI_S,
               "followers 2 and 3 to report link 2-3 lossy")
    expect(row.get_by_role("cell", name="lossy", exact=True)).to_have_count(1, timeout=UI_S * 1000)
    # (a click names its tab and time: every tab shares the panel)
    expect(gui_input(page, "Last action")).to_have_value(re.compile(r"^link 2-3 lossy \(30 %\) \(tab \d+, \d\d:\d\d:\d\d\)$"),
                                                         timeout=UI_S * 1000)

    click(page, "Restore link")
    wait_until(lambda: watcher.link_state(2, 3) == watcher.link_state(3, 2) == "fresh", UI_S,
               "followers 2 and 3 to report link 2-3 fresh again")
    expect(row.get_by_role("cell", name="fresh", exact=True)).to_have_count(1, timeout=UI_S * 1000)


def test_formation_presets_reach_the_followers(page, watcher, fleet):
    """"column" then back to the scenario's formation: new offsets Xi in the followers' telemetry;
    a follower restarted in between gets the column again."""
    def offsets():
        with watcher.lock:
            return {i: (watcher.telemetry[i].xi_x, watcher.telemetry[i].xi_y) for i in (1, 2) if i in watcher.telemetry}

    page.get_by_label("Formation", exact=True).click()
    page.get_by_role("option", name="column", exact=True).click()
    click(page, "Apply formation")
    spacing = 0.75  # max(0.75 m, 1.25 R) with R = 0.6
    wait_until(lambda: offsets() == {1: (-spacing, 0.0), 2: (-2 * spacing, 0.0)}, UI_S, "the column offsets")
    wait_until(lambda: re.fullmatch(r"formation column \(tab \d+, [\d:]{8}\)", gui_input(page, "Last action").input_value()),
               UI_S, "Last action: formation column, by this tab")
    # follower 2 killed for 1 s and restarted by the launcher: its new process starts on its
    # scenario slot, and the dashboard sends it the column's offset again
    fault = subprocess.run([sys.executable, "-m", "deploy.cli", "fault", "kill", "--robot", "2", "--duration", "1",
                            "--router", fleet.endpoint, *fleet.credentials("operator")],
                           capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert fault.returncode == 0, fault.stdout + fault.stderr
    wait_until(lambda: gui_input(page, "Last action").input_value()
               == "formation column sent again to restarted follower 2", 60.0, "the column sent again to follower 2")
    wait_until(lambda: offsets() == {1: (-spacing, 0.0), 2: (-2 * spacing, 0.0)}, UI_S, "the column offsets again")
    # the launcher's events of that kill in the Faults folder (on the chain it cut 3 off the leader)
    from playwright.sync_api import expect

    expect(page.get_by_text(re.compile(r"^t = [0-9.]+ s: kill robot 2 started; it leaves follower 3 with no path"))
           ).to_have_count(1, timeout=UI_S * 1000)
    expect(page.get_by_text(re.compile(r"^t = [0-9.]+ s: kill robot 2 ended$"))).to_have_count(1, timeout=UI_S * 1000)

    page.get_by_label("Formation", exact=True).click()
    page.get_by_role("option", name="scenario", exact=True).click()
    click(page, "Apply formation")
    wait_until(lambda: offsets() == {1: (-0.75, 0.0), 2: (-1.5, 0.75)}, UI_S, "the scenario's offsets again")


def test_a_second_tab_shows_the_same_fleet(browser, fleet, page):
    from playwright.sync_api import expect

    tab = browser.new_page()
    try:
        tab.goto(fleet.url)
        expect(gui_input(tab, "Robots online")).to_have_value(f"{FLEET_SIZE} of {FLEET_SIZE}", timeout=60_000)
        wait_until(lambda: gui_input(tab, "Sim time").input_value() != "-", UI_S, "Sim time in the second tab")
    finally:
        tab.close()


def test_the_panel_is_docked_beside_the_scene_and_explains_its_marks(page):
    """Nothing of the scene hides under the panel: the 3D canvas ends where the docked panel starts
    (the initial camera frames the scenario on that canvas); the View folder says what the trails,
    chevrons, diamonds and rings are."""
    from playwright.sync_api import expect

    canvas = page.locator('canvas[data-engine^="three.js"]')
    expect(canvas).to_be_visible(timeout=STARTUP_S * 1000)
    box = canvas.bounding_box()
    width = page.viewport_size["width"]
    assert box is not None and box["x"] == 0 and 0.5 * width < box["width"] < width - 300, (box, width)
    panel = page.get_by_role("button", name="Pause", exact=True).bounding_box()
    assert panel is not None and panel["x"] >= box["width"] - 1, (panel, box)
    expect(page.get_by_text("Outlined chevrons", exact=False)).to_be_visible()
    expect(page.get_by_text("fading with age", exact=False)).to_be_visible()


def test_the_webgl_canvas_is_not_blank(page):
    from PIL import Image

    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "dashboard.png"))  # the whole page, kept for people
    canvas = page.locator('canvas[data-engine^="three.js"]')
    page.add_style_tag(content=".mantine-Paper-root, .mantine-Notification-root {visibility: hidden !important}")

    def pixels():
        png = canvas.screenshot(timeout=60_000)
        return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.float64)

    def colourful(a):
        """Pixels of the robots, rings, trails and links: saturated colours (the grid is grey),
        leaving out the orientation gizmo in the bottom-left corner."""
        a = a[:-90] if a.shape[0] > 180 else a
        return int(((a.max(axis=-1) - a.min(axis=-1)) > 60).sum())

    # An empty scene shows only the gizmo (variance ~11); ours has a grid, robots, rings, trails.
    # The first frames under SwiftShader can take seconds: retry within a bound.
    seen = []
    deadline = time.monotonic() + 60.0
    while True:
        a = pixels()
        seen.append((round(float(a.var()), 1), colourful(a)))
        if a.var() > 50 and colourful(a) > 300:
            break
        assert time.monotonic() < deadline, f"the canvas stayed blank: (variance, colourful pixels) {seen}"
        time.sleep(0.5)
    Image.fromarray(a.astype(np.uint8)).save(ARTIFACTS / "dashboard-canvas.png")


# -- a dashboard of its own (no scenario), against the fleet's router or none --------------------
class Dashboard:
    """`formation dashboard` as a subprocess, stopped by its pid."""

    def __init__(self, log_path: Path, *args: str) -> None:
        self.port = free_port()
        self.log_path = log_path
        self.log = log_path.open("wb")
        self.proc = subprocess.Popen([sys.executable, "-m", "deploy.cli", "--log-level", "INFO", "dashboard",
                                      "--port", str(self.port), *args],
                                     stdout=self.log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=ROOT)
        self.url = f"http://127.0.0.1:{self.port}/"

    def text(self) -> str:
        return self.log_path.read_text(errors="replace")

    def serving(self) -> bool:
        if self.proc.poll() is not None:
            raise AssertionError(f"formation dashboard exited with {self.proc.returncode}:\n{self.text()[-3000:]}")
        try:
            with urllib.request.urlopen(self.url, timeout=2) as resp:
                return resp.status == 200
        except OSError:
            return False

    def stop(self) -> tuple[int, float]:
        """SIGTERM; (exit code, seconds it took)."""
        t0 = time.monotonic()
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
                raise AssertionError(f"formation dashboard ignored SIGTERM:\n{self.text()[-3000:]}") from None
        self.log.close()
        return self.proc.returncode, time.monotonic() - t0


def test_a_dashboard_started_mid_run_without_a_scenario_picks_up_the_fleet(browser, fleet, tmp_path):
    """No --scenario: the graph comes from telemetry links, the offsets Xi from telemetry."""
    from playwright.sync_api import expect

    dash = Dashboard(tmp_path / "dashboard.log", "--router", fleet.endpoint, *fleet.credentials("dashboard"))
    tab = None
    try:
        wait_until(dash.serving, 60.0, "the second dashboard to serve")
        tab = browser.new_page()
        tab.goto(dash.url)
        expect(gui_input(tab, "Robots online")).to_have_value(str(FLEET_SIZE), timeout=60_000)
        for label in ("0-1", "1-2", "2-3"):
            expect(link_row(tab, label).get_by_role("cell", name="fresh", exact=True)).to_have_count(
                1, timeout=UI_S * 1000)
        wait_until(lambda: np.isfinite(gui_float(tab, "E(t)")), UI_S, "a finite E(t) (offsets from telemetry)")
        assert gui_input(tab, "Min distance").input_value().endswith("(r = 0.165 m)")  # the default r
    finally:
        if tab is not None:
            tab.close()
        rc, took = dash.stop()
    assert rc == 0, dash.text()[-3000:]
    assert took < 3.0, f"the dashboard took {took:.1f} s to stop (SIGTERM)"


def test_an_unreachable_router_is_shown_and_retried_then_robots_come_and_go(browser, tmp_path):
    from playwright.sync_api import expect

    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    dash = Dashboard(tmp_path / "dashboard.log", "--router", endpoint, "--fleet", "lonely")
    router = None
    tab = None
    rc, took = None, 0.0
    try:
        wait_until(dash.serving, 60.0, "the dashboard to serve without a router")
        tab = browser.new_page()
        tab.goto(dash.url)
        router_box = gui_input(tab, "Router")
        expect(router_box).to_have_value(re.compile(rf"^router unreachable at {re.escape(endpoint)}: retrying"),
                                          timeout=60_000)
        expect(tab.get_by_text(f"router unreachable at {endpoint}", exact=False).first).to_be_visible()
        wait_until(lambda: "router unreachable" in dash.text(), UI_S, "the log to say the router is unreachable")
        first = router_box.input_value()
        wait_until(lambda: router_box.input_value() != first, UI_S, "another connection attempt")  # it retries

        router = subprocess.Popen([sys.executable, "-m", "deploy.cli", "router", "--listen", endpoint],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        expect(router_box).to_have_value(f"connected to {endpoint}", timeout=30_000)
        online = gui_input(tab, "Robots online")
        expect(online).to_have_value("0")
        with open_client([endpoint]) as session:
            token = session.liveliness().declare_token(wire.alive_key("lonely", 7))
            other = session.liveliness().declare_token(wire.alive_key("lonely", "recorder"))  # not a robot
            expect(online).to_have_value("1", timeout=UI_S * 1000)
            token.undeclare()
            expect(online).to_have_value("0", timeout=UI_S * 1000)
            other.undeclare()
            # frames for a second, then none: the World field says so (it said "running" for ever)
            world = gui_input(tab, "World")
            expect(world).to_have_value("no frames yet")
            with session.declare_publisher(wire.frame_key("lonely")) as pub:
                publishing = threading.Event()
                publishing.set()

                def publish():  # 100 Hz until the page has said "running" (a busy page may take seconds)
                    k = 0
                    while publishing.is_set() and k < 100 * 60:
                        pub.put(wire.encode(wire.MocapFrame(
                            version=wire.PROTOCOL_VERSION, seq=k, stamp=k * 0.01, wall=time.time(),
                            bodies=[wire.Body(id=0, kind=wire.ROBOT, x=0.0, y=0.0, theta=0.0, valid=True)])))
                        k += 1
                        time.sleep(0.01)

                publisher = threading.Thread(target=publish, daemon=True)
                publisher.start()
                try:
                    expect(world).to_have_value("running", timeout=UI_S * 1000)
                finally:
                    publishing.clear()
                    publisher.join(5)
            expect(world).to_have_value(re.compile(r"^no frames for \d+ s$"), timeout=UI_S * 1000)
            token = session.liveliness().declare_token(wire.alive_key("lonely", 7))
            expect(online).to_have_value("1", timeout=UI_S * 1000)
            # the router goes: the robot's token is out of sight, which does not make it offline
            router.send_signal(signal.SIGTERM)
            router.wait(timeout=10)
            router = None
            expect(router_box).to_have_value(re.compile(r"^router lost at "), timeout=UI_S * 1000)
            expect(online).to_have_value("unknown: router lost (last seen 1)")
            expect(world).to_have_value("router lost: no news of the world")
        # the dashboard stops (as the launcher stops it with the fleet): the tab is told, it used
        # to keep its last update
        rc, took = dash.stop()
        expect(world).to_have_value(re.compile(r"^dashboard stopped at t = \d+\.\d\d s$"), timeout=UI_S * 1000)
        expect(router_box).to_have_value("dashboard stopped")
    finally:
        if tab is not None:
            tab.close()
        if rc is None:
            rc, took = dash.stop()
        if router is not None:
            router.send_signal(signal.SIGTERM)
            router.wait(timeout=10)
    assert rc == 0, dash.text()[-3000:]
    assert took < 3.0, f"the dashboard took {took:.1f} s to stop (SIGTERM)"


def test_replay_of_a_recording_plays_and_seeks(browser, tmp_path):
    from playwright.sync_api import expect

    record = tmp_path / "run.mcap"
    run = subprocess.run(
        [sys.executable, "-m", "deploy.cli", "run", str(SCENARIO), "--headless", "--port", str(free_port()),
         "--duration", "4", "--record", str(record), "--run-dir", str(tmp_path / "run")],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=ROOT, timeout=180)
    assert run.returncode == 0 and record.exists(), run.stdout.decode(errors="replace")[-3000:]
    dash = Dashboard(tmp_path / "replay.log", "--replay", str(record), "--speed", "1")
    tab = None
    try:
        wait_until(dash.serving, 60.0, "the replay dashboard to serve")
        tab = browser.new_page()
        tab.goto(dash.url)
        expect(gui_input(tab, "Router")).to_have_value("replay (no router)", timeout=60_000)
        # it plays on its own, to the end of the 4 s run
        wait_until(lambda: gui_float(tab, "Sim time") > 3.9, 60.0, "the replay to reach the end")
        slider = tab.get_by_role("slider")
        # The recording runs on past its last frame, and a seek while it still plays plays on from
        # the start, past 0.5 s sooner than a busy page may show it (CI failed so): wait until it
        # stops at its end, where the slider stands at its maximum.
        wait_until(lambda: slider.get_attribute("aria-valuenow") == slider.get_attribute("aria-valuemax"), 30.0,
                   "the replay to stop at its end (the slider at its maximum)")
        expect(gui_input(tab, "World")).to_have_value("end of the recording", timeout=UI_S * 1000)
        # back to the start with the timeline slider (before the first frame: no sim time yet). A
        # key press might be lost on a page busy drawing (not seen since the wait above): press
        # again, at most three times, and say where the slider was.
        for attempt in range(3):
            slider.focus()
            slider.press("Home")
            try:
                wait_until(lambda: not gui_float(tab, "Sim time") > 0.5, UI_S / 2, "the seek to the start")
                break
            except AssertionError:
                if attempt == 2:
                    raise AssertionError(f"no seek to the start after 3 presses of Home: the slider says "
                                         f"{slider.get_attribute('aria-valuenow')}, Sim time "
                                         f"{gui_input(tab, 'Sim time').input_value()}\n{dash.text()[-2000:]}") from None
        expect(gui_input(tab, "World")).to_have_value("replay paused", timeout=UI_S * 1000)  # (stopped at its end)
        click(tab, "Play / pause")
        wait_until(lambda: gui_float(tab, "Sim time") > 0.3, 30.0, "the replay to play again")
        expect(gui_input(tab, "World")).to_have_value("running")
        t1, e1 = gui_float(tab, "Sim time"), gui_float(tab, "E(t)")
        expect(gui_input(tab, "Robots online")).to_have_value(f"{FLEET_SIZE} of {FLEET_SIZE}")
        wait_until(lambda: gui_float(tab, "Sim time") > t1 + 1.5, 30.0, "1.5 s more of the replay")
        e2 = gui_float(tab, "E(t)")
        assert e2 < e1, f"E(t) did not fall in the replay: {e1} at {t1} s, then {e2}"
        # a time typed while it plays: the slider's own box is rewritten 20 times a second (a
        # review's "200" became a seek to 2.2 s), Seek to is not
        t2 = gui_float(tab, "Sim time")
        gui_input(tab, "Seek to (s)").fill("0.5")
        click(tab, "Seek")
        wait_until(lambda: gui_float(tab, "Sim time") < t2 - 1.0, UI_S, "the typed seek back to 0.5 s")
        expect(gui_input(tab, "Seek to (s)")).to_have_value("0.5")
    finally:
        if tab is not None:
            tab.close()
        rc, _took = dash.stop()
    assert rc == 0, dash.text()[-3000:]
