"""`formation bench dashboard`: can the dashboard draw a big fleet live without falling behind?

Set-up (all real, on loopback): a zenoh router (`formation router`), a publisher process that
plays a fleet of N followers and a leader on the wire (every tick: one mocap frame with all
bodies, the leader state, and each follower's estimate, command and telemetry, with liveliness
tokens, i.e. what `formation run` of a generated grid scenario sends), the dashboard itself
(the same :class:`dashboard.app.Dashboard` as `formation dashboard`, in this process), and,
unless ``--no-browser``, a headless chromium tab looking at it.

Measured over ``--seconds`` after ``--warmup``:

* scene updates per second, and the time one update takes (drain + decode + model + viser);
* latency from a frame's stamp (its publisher clock, ``wall``) to the first scene update that
  shows it or a newer frame (a frame superseded before the next update counts until that
  update: this is what a viewer waits), p50 / p99 / max;
* lag: frames published but not yet drawn at each update (p99, max); a dashboard that falls
  behind shows a lag that grows, as would the process's memory (RSS growth is reported);
* samples drained per update, samples received / published (the ring keeps 1024 samples:
  a slow dashboard loses the oldest, never queues them);
* with a browser: how far the page's ``Sim time`` trails the server's latest frame. The tab's
  chromium runs at nice 10: its software WebGL would otherwise take both cores of a small
  machine from the dashboard it measures (a user's browser has a GPU, or another machine).

Targets (issue 4): N = 50, >= 20 Hz scene updates, p99 latency <= 100 ms. The dashboard updates
at a 20 Hz cadence (never faster), so the check is: the cadence holds (measured rate >= 19.5 /s,
the shortfall being stalls of a shared machine), an update fits its 50 ms budget at p99, and the
p99 latency is at most 100 ms (``meets_targets``; ``--check`` makes the exit code say it).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from agents.core.errors import FormationError
from deploy.argtypes import bounded_float, positive_int

import numpy as np

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
                 "--disable-background-networking", "--disable-component-update", "--no-first-run"]
TARGET_HZ = 20.0
TARGET_P99_MS = 100.0
BROWSER_NICE = 10  # the bench's chromium tab yields the CPU to the dashboard it measures
HZ_TOLERANCE = 0.025  # of the 20 Hz cadence, lost to scheduling stalls on a shared machine


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robots", type=positive_int, default=50, metavar="N", help="followers (plus one leader; default 50)")
    p.add_argument("--rate", type=bounded_float(0.1, 1e4), default=100.0, metavar="HZ",
                   help="mocap frames per second (default 100)")
    p.add_argument("--seconds", type=bounded_float(0.1, 1e5), default=20.0, help="measured seconds (default 20)")
    p.add_argument("--warmup", type=bounded_float(0.0, 1e4), default=5.0, help="seconds before measuring (default 5)")
    p.add_argument("--browser", action=argparse.BooleanOptionalAction, default=True,
                   help=f"connect a headless chromium tab ({CHROMIUM}; default on)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    p.add_argument("--check", action="store_true", help="exit with 1 when a target is not met")


# -- the publisher process ------------------------------------------------------------------------
def _publish(args: argparse.Namespace) -> int:
    """Play N followers and a leader on the wire until SIGTERM; write the frames' (seq, wall)."""
    import zenoh

    from agents import wire
    from agents.transport import StopFlag, open_client
    from deploy.generate import grid_scenario_toml
    from deploy.scenario import parse_scenario

    sc = parse_scenario(grid_scenario_toml(args.robots), "<bench>")
    fleet, n, v = sc.spec.fleet, sc.n_followers, wire.PROTOCOL_VERSION
    xi = sc.xi
    nbrs = {i: sc.graph.neighbours(i) for i in range(1, n + 1)}
    pinned = {i for i in range(1, n + 1) if sc.graph.is_pinned(i)}
    stop = StopFlag()
    dt = 1.0 / args.rate
    seqs, walls = [], []
    puts = 0
    rng = np.random.default_rng(0)
    with open_client([args.router]) as s:
        def pub(key, **kw):
            return s.declare_publisher(key, congestion_control=zenoh.CongestionControl.DROP, **kw)

        p_frame = pub(wire.frame_key(fleet), express=True, priority=zenoh.Priority.REAL_TIME)
        p_leader = pub(wire.leader_key(fleet), express=True)
        p_est = {i: pub(wire.estimate_key(fleet, i), express=True) for i in range(1, n + 1)}
        p_cmd = {i: pub(wire.cmd_key(fleet, i), express=True) for i in range(0, n + 1)}
        p_tel = {i: pub(wire.telemetry_key(fleet, i)) for i in range(1, n + 1)}
        tokens = [s.liveliness().declare_token(wire.alive_key(fleet, name)) for name in [*range(n + 1), "mocap"]]
        print("publishing", flush=True)
        t0 = time.monotonic()
        k = 0
        try:
            while not stop:
                t = k * dt
                # the leader on a circle of 4 m, the followers near their slots
                th = math.remainder(0.1 * t, 2 * math.pi)  # headings in (-pi, pi], or receivers drop them
                leader = [4.0 * math.sin(th), 4.0 * (1 - math.cos(th)), th]  # floats: msgspec takes no numpy
                jitter = 0.05 * np.sin(t + np.arange(n))[:, None]
                robots = np.column_stack([np.array(leader[:2]) + xi + jitter, np.full(n, leader[2])])
                wall = time.time()
                bodies = [wire.Body(id=0, kind=wire.ROBOT, x=leader[0], y=leader[1], theta=leader[2], valid=True)]
                bodies += [wire.Body(id=i + 1, kind=wire.ROBOT, x=float(robots[i, 0]), y=float(robots[i, 1]),
                                     theta=float(robots[i, 2]), valid=True) for i in range(n)]
                p_frame.put(wire.encode(wire.MocapFrame(version=v, seq=k, stamp=t, wall=wall, bodies=bodies, dt=dt)))
                seqs.append(k)
                walls.append(wall)
                p_leader.put(wire.encode(wire.LeaderState(
                    version=v, sender=0, seq=k, stamp=t + dt, wall=wall, x=leader[0], y=leader[1], theta=leader[2],
                    v=0.4, w=0.1, dx=0.0, dy=0.0, dtheta=0.1)))
                p_cmd[0].put(wire.encode(wire.Command(version=v, sender=0, seq=k, stamp=t, wall=wall, v=0.4, w=0.1,
                                                      frame_wall=wall)))
                noise = rng.normal(0, 0.01, (n, 2)).tolist()
                for i in range(1, n + 1):
                    now = time.time()
                    p_est[i].put(wire.encode(wire.Estimate(
                        version=v, sender=i, seq=k, stamp=t + dt, wall=now, x=leader[0] + noise[i - 1][0],
                        y=leader[1] + noise[i - 1][1], theta=leader[2], v=0.4, w=0.1, dx=0.0, dy=0.0, dtheta=0.1)))
                    p_cmd[i].put(wire.encode(wire.Command(version=v, sender=i, seq=k, stamp=t, wall=now, v=0.4,
                                                          w=0.1, frame_wall=wall)))
                    links = [wire.LinkHealth(peer=j, state="fresh", age=dt) for j in nbrs[i]]
                    if i in pinned:
                        links.insert(0, wire.LinkHealth(peer=0, state="fresh", age=dt))
                    p_tel[i].put(wire.encode(wire.Telemetry(
                        version=v, sender=i, seq=k, stamp=t, wall=now, ex=0.0, ey=0.0, x_e=0.0, y_e=0.0, th_e=0.0,
                        grad_x=0.0, grad_y=0.0, gain_min=1.0, gain_max=1.0, xi_x=float(xi[i - 1, 0]),
                        xi_y=float(xi[i - 1, 1]), links=links, watchdog="ok", compute_ms=0.3,
                        latency_ms=(now - wall) * 1e3, rejected=0)))
                puts += 3 + 3 * n
                k += 1
                delay = t0 + k * dt - time.monotonic()
                if delay > 0:
                    stop.wait(delay)
        finally:
            for tok in tokens:
                tok.undeclare()
    np.savez(args.out, seq=np.array(seqs), wall=np.array(walls), puts=np.array([puts]))
    return 0


# -- the measurement --------------------------------------------------------------------------------
def _free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _pct(a, q) -> float:
    return float(np.percentile(a, q)) if len(a) else math.nan


def run(args: argparse.Namespace) -> int:
    """`formation bench dashboard`: print the table (or ``--json``); with ``--check``, exit 1 when a
    target is not met. With ``--json`` standard output holds the JSON object only: what viser
    prints there itself (its banner, "Server stopped") goes to standard error."""
    import contextlib

    def on_sigterm(signum, frame):  # noqa: ARG001 - unwind, so that _measure stops its router and publisher
        raise SystemExit(128 + signum)

    previous = signal.signal(signal.SIGTERM, on_sigterm)  # (the default would leave them running)
    try:
        with contextlib.redirect_stdout(sys.stderr) if args.json else contextlib.nullcontext():
            result = _measure(args)
    finally:
        signal.signal(signal.SIGTERM, previous)
    _print(result, args.json)
    return 1 if args.check and not result["meets_targets"] else 0


def _measure(args: argparse.Namespace) -> dict:
    if args.browser and not Path(CHROMIUM).exists():
        raise FormationError(f"{CHROMIUM} not found (apt-get install chromium, or --no-browser)")
    from agents.transport import StopFlag, die_with_parent
    from dashboard.app import RING_SAMPLES, Dashboard, run_live
    from deploy.generate import grid_scenario_toml
    from deploy.scenario import parse_scenario

    scenario = parse_scenario(grid_scenario_toml(args.robots), "<bench>")
    port = _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    procs: list[subprocess.Popen] = []
    tmp = Path(tempfile.mkdtemp(prefix="formation-bench-dashboard-"))
    out_npz = tmp / "frames.npz"
    stop = StopFlag(install=False)
    dash = None
    feeder = None
    result: dict = {}
    try:
        router = subprocess.Popen([sys.executable, "-m", "deploy.cli", "router", "--listen", endpoint],
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, preexec_fn=die_with_parent)
        procs.append(router)
        _wait_line(router, "router:", 20.0)
        dash = Dashboard(port=0, fleet=scenario.spec.fleet, scenario=scenario, record_renders=True)
        dash.start()
        connected = threading.Event()
        feeder = threading.Thread(target=run_live, args=(dash, [endpoint], None, stop),
                                  kwargs={"on_connect": connected.set}, name="bench-feed")
        feeder.start()
        if not connected.wait(20.0):
            raise RuntimeError("the dashboard did not connect to the router")
        pub = subprocess.Popen([sys.executable, "-m", "dashboard.bench", "--publish", "--router", endpoint,
                                "--robots", str(args.robots), "--rate", str(args.rate), "--out", str(out_npz)],
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, preexec_fn=die_with_parent)
        procs.append(pub)
        pub_out = _wait_line(pub, "publishing", 30.0)
        browser = _Browser(dash.port, args.robots + 1) if args.browser else None
        try:
            if browser is not None:
                browser.wait_ready(120.0)
            time.sleep(args.warmup)
            rss = _RssSampler()
            cpu0, t_start = time.process_time(), time.time()
            page_lag = browser.sample_lag(dash, args.seconds) if browser is not None else _sleep(args.seconds)
            t_end, cpu1 = time.time(), time.process_time()
            rss.stop()
        finally:
            if browser is not None:
                browser.close()  # before viser stops (an open tab slows its shutdown)
        pub.send_signal(signal.SIGTERM)
        pub.wait(timeout=20)
        if pub.returncode != 0 or not out_npz.exists():
            raise RuntimeError(f"the publisher failed ({pub.returncode}): {''.join(pub_out)[-3000:]}")
        frames = np.load(out_npz)
        result = _summarise(args, dash, frames, t_start, t_end, cpu1 - cpu0, rss.samples, page_lag, RING_SAMPLES)
    finally:
        stop.set()
        if feeder is not None:
            feeder.join(timeout=10)
        if dash is not None:
            dash.close()
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        shutil.rmtree(tmp, ignore_errors=True)
    return result


def gui_input(page, label: str):
    """The input of a labelled viser GUI row, on a playwright page (viser's text inputs have a
    generated id and no label association, so ``get_by_label`` does not find them)."""
    return page.locator(f"xpath=//label[normalize-space(.)='{label}']"
                        "/ancestor::div[.//input[not(@type='hidden')] or .//textarea][1]"
                        "//*[self::input[not(@type='hidden')] or self::textarea][1]")


class _RssSampler:
    """This process's resident memory every second, on a thread: [(t, MB)]."""

    def __init__(self) -> None:
        self.samples = [(time.monotonic(), _rss_mb())]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bench-rss", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(1.0):
            self.samples.append((time.monotonic(), _rss_mb()))

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.samples.append((time.monotonic(), _rss_mb()))


def _slope_per_min(samples: list[tuple[float, float]]) -> float:
    if len(samples) < 3:
        return math.nan
    t = np.array([s[0] for s in samples])
    mb = np.array([s[1] for s in samples])
    return float(np.polyfit(t - t[0], mb, 1)[0] * 60.0)


def _sleep(seconds: float) -> None:
    time.sleep(seconds)
    return None


def _wait_line(proc: subprocess.Popen, text: str, timeout: float) -> list[str]:
    """Wait (bounded) for a line of a child's output; the rest of its output is drained into the
    list returned."""
    found = threading.Event()
    lines: list[str] = []

    def reader() -> None:
        for line in proc.stdout:  # type: ignore[union-attr]
            lines.append(line)
            if text in line:
                found.set()

    threading.Thread(target=reader, daemon=True).start()
    if not found.wait(timeout):
        raise RuntimeError(f"no {text!r} from {proc.args[3:5]} within {timeout:g} s: {''.join(lines)[-2000:]}")
    return lines


class _Browser:
    """A headless chromium tab on the dashboard (playwright's sync API, on this thread)."""

    def __init__(self, port: int, robots_online: int) -> None:
        from playwright.sync_api import sync_playwright

        self.robots_online = robots_online
        self.unanswered = 0
        self.profile = tempfile.TemporaryDirectory(prefix="formation-bench-chromium-")
        self._pw = sync_playwright().start()
        self.ctx = self._pw.chromium.launch_persistent_context(
            self.profile.name, executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS,
            viewport={"width": 800, "height": 600})  # software WebGL: fewer pixels, less CPU taken
        self.page = self.ctx.pages[0] if self.ctx.pages else self.ctx.new_page()
        self.reniced = self.renice()
        self.page.goto(f"http://127.0.0.1:{port}/")

    def _sim_time(self) -> float | None:
        from playwright.sync_api import Error as PlaywrightError

        loc = self.page.locator("xpath=//label[normalize-space(.)='Sim time']"
                                "/ancestor::div[.//input[not(@type='hidden')]][1]//input[not(@type='hidden')][1]")
        try:
            text = loc.input_value(timeout=30_000).split()[0]
        except PlaywrightError:  # the page did not answer within 30 s: count it as unknown
            self.unanswered += 1
            return None
        return None if text == "-" else float(text)

    def renice(self, niceness: int = BROWSER_NICE) -> int:
        """Lower the priority of this tab's chromium processes (found by their profile directory,
        then their children): software WebGL would otherwise take both cores from the dashboard
        being measured. Returns how many processes were reniced."""
        procs: dict[int, tuple[int, str]] = {}
        for entry in os.listdir("/proc"):
            if not entry.isdigit():
                continue
            try:
                with open(f"/proc/{entry}/stat") as f:
                    ppid = int(f.read().rsplit(")", 1)[1].split()[1])
                with open(f"/proc/{entry}/cmdline", "rb") as f:
                    cmd = f.read().decode(errors="replace")
            except (OSError, IndexError, ValueError):
                continue
            procs[int(entry)] = (ppid, cmd)
        ours = {pid for pid, (_, cmd) in procs.items() if self.profile.name in cmd}
        grew = True
        while grew:
            more = {pid for pid, (ppid, _) in procs.items() if ppid in ours} - ours
            ours |= more
            grew = bool(more)
        for pid in ours:
            try:
                os.setpriority(os.PRIO_PROCESS, pid, niceness)
            except OSError:
                pass
        return len(ours)

    def wait_ready(self, timeout: float) -> None:
        from playwright.sync_api import expect

        expect(gui_input(self.page, "Robots online")).to_have_value(  # (the scenario's fleet)
            f"{self.robots_online} of {self.robots_online}", timeout=timeout * 1000)
        # the first frames under SwiftShader are slow: wait for the canvas to be attached
        self.page.locator('canvas[data-engine^="three.js"]').wait_for(timeout=timeout * 1000)
        self.reniced = self.renice()  # and the renderer processes started since

    def sample_lag(self, dash, seconds: float) -> list[float]:
        """Page Sim time behind the server's latest drawn frame, sampled every 0.5 s (s)."""
        lags = []
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            with dash.lock:
                f = dash.model.frame
                server_t = f.stamp if f is not None else None
            page_t = self._sim_time()
            if server_t is not None and page_t is not None:
                lags.append(max(0.0, server_t - page_t))
            time.sleep(0.5)
        return lags

    def close(self) -> None:
        try:
            self.ctx.close()
        finally:
            self._pw.stop()
            self.profile.cleanup()


def _summarise(args, dash, frames, t_start, t_end, cpu_s, rss, page_lag, ring) -> dict:
    recs = [r for r in dash.renders if t_start <= r.done_wall <= t_end and r.seq >= 0]
    done = np.array([r.done_wall for r in recs])
    seq = np.array([r.seq for r in recs])
    render_ms = np.array([r.render_s for r in recs]) * 1e3
    drained = np.array([r.samples for r in recs])
    staleness_ms = (done - np.array([r.frame_wall for r in recs])) * 1e3
    f_seq, f_wall = frames["seq"], frames["wall"]
    # every frame published in the window (leaving room for its update) -> the first update at
    # or after it that shows it or a newer one (render seqs only grow)
    sel = (f_wall >= t_start) & (f_wall <= t_end - 0.5)
    idx = np.searchsorted(seq, f_seq[sel], side="left")
    ok = idx < seq.size
    idx = idx[ok]
    lat_ms = np.maximum(done[idx], f_wall[sel][ok]) - f_wall[sel][ok]
    lat_ms *= 1e3
    # lag: frames published by the time of an update but not drawn by it
    published = np.searchsorted(f_wall, done, side="right") - 1
    lag = np.maximum(0, f_seq[np.clip(published, 0, f_seq.size - 1)] - seq)
    duration = float(done[-1] - done[0]) if done.size > 1 else math.nan
    hz = (done.size - 1) / duration if done.size > 1 else 0.0
    per_tick = 3 + 3 * args.robots
    in_window = int(sel.sum())
    drained_total = int(drained[1:].sum())  # samples that arrived between the first and last update
    between = (f_wall > done[0]) & (f_wall <= done[-1]) if done.size > 1 else np.zeros(f_wall.shape, bool)
    published_total = int(between.sum()) * per_tick
    out = {
        "robots": args.robots + 1, "followers": args.robots, "rate_hz": args.rate, "seconds": round(duration, 2),
        "browser": bool(args.browser), "scene_updates_per_s": round(hz, 2),
        "update_ms_p50": round(_pct(render_ms, 50), 2), "update_ms_p99": round(_pct(render_ms, 99), 2),
        "update_ms_max": round(float(render_ms.max()), 2) if render_ms.size else math.nan,
        "latency_ms_p50": round(_pct(lat_ms, 50), 1), "latency_ms_p99": round(_pct(lat_ms, 99), 1),
        "latency_ms_max": round(float(lat_ms.max()), 1) if lat_ms.size else math.nan,
        "drawn_frame_age_ms_p50": round(_pct(staleness_ms, 50), 1),
        "drawn_frame_age_ms_p99": round(_pct(staleness_ms, 99), 1),
        "lag_frames_p99": round(_pct(lag, 99), 1), "lag_frames_max": int(lag.max()) if lag.size else None,
        "samples_per_update_p50": round(_pct(drained, 50)), "samples_per_update_max": int(drained.max()),
        "ring_samples": ring,
        "received_ratio": round(drained_total / published_total, 4) if published_total else math.nan,
        "frames_in_window": in_window, "cpu_percent": round(100.0 * cpu_s / (t_end - t_start), 1),
        "rss_mb_start": round(rss[0][1], 1), "rss_mb_end": round(rss[-1][1], 1),
        "rss_mb_max": round(max(m for _, m in rss), 1),
        "rss_mb_series": [round(m, 1) for _, m in rss[::5]],
        "rss_mb_per_min_second_half": round(_slope_per_min(rss[len(rss) // 2:]), 2),
        "render_errors": dash.render_errors, "rejected_samples": dash.decoder.rejected,
        "page_lag_s_p50": round(_pct(page_lag, 50), 2) if page_lag else None,
        "page_lag_s_max": round(float(max(page_lag)), 2) if page_lag else None,
        "machine": f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}",
    }
    # The render thread keeps a 20 Hz cadence (the issue caps updates at 20 Hz), so the measured
    # rate can only fall short of 20 through stalls of this process; we accept 2.5 % of that, and
    # require an update to fit in its 50 ms budget at p99 (otherwise the cadence could not hold).
    out["meets_targets"] = bool(hz >= TARGET_HZ * (1 - HZ_TOLERANCE) and out["update_ms_p99"] < 1000.0 / TARGET_HZ
                                and out["latency_ms_p99"] <= TARGET_P99_MS and dash.render_errors == 0
                                and dash.decoder.rejected == 0)
    return out


def _print(r: dict, as_json: bool) -> None:
    if as_json:
        print(json.dumps(r, indent=2))
        return
    rows = [
        ("robots (leader + followers)", f"{r['robots']}", ""),
        ("mocap rate", f"{r['rate_hz']:g} Hz", f"{3 + 3 * r['followers']} messages per tick"),
        ("browser tab", "yes (chromium at nice 10)" if r["browser"] else "no", ""),
        ("scene updates", f"{r['scene_updates_per_s']} /s",
         f"{TARGET_HZ:g} Hz cadence (>= {TARGET_HZ * (1 - HZ_TOLERANCE):g} measured)"),
        ("update time p50 / p99 / max", f"{r['update_ms_p50']} / {r['update_ms_p99']} / {r['update_ms_max']} ms",
         f"p99 < {1000 / TARGET_HZ:g} (the budget of one update)"),
        ("latency frame stamp -> scene update p50 / p99 / max",
         f"{r['latency_ms_p50']} / {r['latency_ms_p99']} / {r['latency_ms_max']} ms", f"p99 <= {TARGET_P99_MS:g}"),
        ("age of the drawn frame p50 / p99", f"{r['drawn_frame_age_ms_p50']} / {r['drawn_frame_age_ms_p99']} ms", ""),
        ("lag (frames not yet drawn) p99 / max", f"{r['lag_frames_p99']} / {r['lag_frames_max']}", "does not grow"),
        ("samples drained per update p50 / max", f"{r['samples_per_update_p50']} / {r['samples_per_update_max']}",
         f"ring of {r['ring_samples']}"),
        ("samples received / published", f"{r['received_ratio']}", ""),
        ("samples rejected by the decoder / failed updates", f"{r['rejected_samples']} / {r['render_errors']}", "0 / 0"),
        ("dashboard process CPU", f"{r['cpu_percent']} %", "of one core"),
        ("RSS start -> end (growth over the 2nd half)",
         f"{r['rss_mb_start']} -> {r['rss_mb_end']} MB ({r['rss_mb_per_min_second_half']} MB/min)", "does not grow"),
        ("page Sim time behind the server p50 / max",
         "-" if r["page_lag_s_p50"] is None else f"{r['page_lag_s_p50']} / {r['page_lag_s_max']} s", ""),
    ]
    print(f"formation bench dashboard ({r['seconds']} s measured; {r['machine']})")
    print("| measure | value | target |")
    print("|---|---|---|")
    for name, value, target in rows:
        print(f"| {name} | {value} | {target} |")
    print("targets met" if r["meets_targets"] else "TARGETS NOT MET")


def _publisher_main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="dashboard.bench --publish")
    p.add_argument("--publish", action="store_true", required=True)
    p.add_argument("--router", required=True)
    p.add_argument("--robots", type=int, required=True)
    p.add_argument("--rate", type=float, required=True)
    p.add_argument("--out", required=True)
    return _publish(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(_publisher_main(sys.argv[1:]))
