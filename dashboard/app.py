"""`formation dashboard`: the live browser dashboard (viser), or the replay of a recording.

Live: a zenoh client of the router subscribes once to everything of the fleet
(``formation/v1/<fleet>/**``, into a ring buffer: a slow dashboard loses old samples, never
memory) and to the fleet's liveliness tokens. A render thread wakes at most 20 times a second,
drains the ring keeping only the latest sample of each key, decodes those, feeds the scene model
(:mod:`dashboard.model`) and draws it (:mod:`dashboard.render`) in one ``server.atomic()`` update.
Zenoh callbacks never touch viser. The panel's controls publish operator messages on the fleet's
``ctl`` keys: pause/resume/reset the world, drop/restore links or make them lossy, formation presets.

A router that cannot be reached is shown in the page and the log, and retried every second;
once connected, zenoh itself reconnects after a router restart. Every browser tab is its own
viser client and gets the same broadcast state; a tab opened late, or a dashboard restarted
mid-run, picks the state up from the next messages (liveliness is replayed from history).

Replay (``--replay RUN.mcap``): the recording's messages are fed to the same model on the
recording's clock, with a timeline slider, play/pause and speed.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import logging
import math
import re
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import viser
import zenoh

from agents import wire
from agents.transport import (Credentials, Presence, StopFlag, add_zenoh_args, check_role, endpoints_from, open_client,
                              refusal)
from dashboard import loopsafe
from dashboard.decode import Decoder
from dashboard.framing import ASSUMED_ASPECT, CAMERA_DIRECTION, FOV_Y, body_points, camera_offset, scenario_framing
from dashboard.model import (PRESETS, FormationKeeper, LinkKeeper, SceneModel, edge_label, formation_preset,
                             parse_edge_label)
from dashboard.render import PanelView, SceneRenderer, fleet_centre
from dashboard.urls import local_addresses, served_urls, wildcard
from deploy.argtypes import bind_address, bind_problem, bounded_float, fleet_name, is_loopback, port_number
from deploy.scenario import cut_off_phrase

REPLAY_SPEED_MIN, REPLAY_SPEED_MAX = 0.05, 100.0  # the replay panel's speed control (and --speed)

log = logging.getLogger("formation.dashboard")

RENDER_HZ = 20.0  # scene updates per second, at most
DETAILS_PERIOD_S = 0.25  # tables, link states and link list: 4 Hz
TRAILS_PERIOD_S = 0.1  # trails: 10 Hz (the largest message)
PRESENCE_GRACE_S = 0.5  # s a token gone still counts, in case its router is what went
LOSSY_DEFAULT = 0.5  # the Loss field's first value
LOSSY_SEED = 0  # SetLink.seed of a link made lossy from the panel (agents.core.loss.sample_lost)
STOPPED_NOTICE_S = 0.2  # s the stopping dashboard leaves viser to send its tabs the "stopped" notice
DEFERRED_STREAMS = ("/telemetry", "/cmd")  # decoded at the tables' rate, not every update
DEFERRED_KEPT = 8  # payloads of such a key kept until then (the newest that decodes is taken)
# Samples kept between two updates: ~70 ms of a 50-robot fleet at 100 Hz (15k samples/s), i.e.
# several samples of every stream, of which the newest that decodes is used. Each queued sample
# pins zenoh's receive buffer (measured: a full ring of 4096 held ~180 MB), so the ring is kept small.
RING_SAMPLES = 1024
CAMERA_OFFSET = 6.0 * CAMERA_DIRECTION  # m, from the point the camera looks at (nothing to frame)
# A new tab's camera is placed by us (framing the scenario, dashboard.framing) and held there until
# the tab reports that pose back, for at least PLACE_HOLD_S: a tab first reports viser's default
# camera, and that report (or its late initial camera) could otherwise become the followed offset.
PLACE_HOLD_S = 1.5
PLACE_TIMEOUT_S = 5.0  # then the tab's camera is its own whatever it reported
CONNECT_TIMEOUT_MS = 1000  # one attempt to reach the router; short, so SIGTERM is honoured fast
RETRY_S = 1.0


class Feed:
    """The zenoh side of a live dashboard: one ring subscriber, presence, operator commands."""

    def __init__(self, session: zenoh.Session, fleet: str, *, ring_samples: int | None = None) -> None:
        self.session = session
        self.fleet = fleet
        self.ring_samples = ring_samples = ring_samples or RING_SAMPLES
        self.sub = session.declare_subscriber(wire.all_key(fleet), zenoh.handlers.RingChannel(ring_samples))
        self.presence = Presence(wire.alive_prefix(fleet))
        self.alive_sub = self.presence.attach(session)

    def drain(self) -> tuple[dict[str, list], int]:
        """The payloads of each key received since the last call, oldest first, and how many
        samples came.

        The ring keeps the newest ``ring_samples`` samples (zenoh drops the oldest), so memory stays
        bounded however far behind this process falls. The newest sample of a key that decodes is
        used (:meth:`dashboard.decode.Decoder.decode_newest`): a bad sample after the last good
        one (garbage on the frame key) hid that key's update; under a flood of it the scene took 2-5
        frames a second of the world's 100. The payloads stay zenoh's buffers (no copy) until
        decoded.
        """
        payloads: dict[str, list] = {}
        n = 0
        for n in range(1, self.ring_samples + 1):  # bounded: a fast publisher cannot keep us here
            sample = self.sub.try_recv()
            if sample is None:
                n -= 1
                break
            payloads.setdefault(str(sample.key_expr), []).append(sample.payload)
        return payloads, n

    def publish(self, key: str, msg: wire.Message) -> None:
        """Send one operator command with a plain ``session.put``: these messages are rare and go
        to keys decided at the click, and a publisher declared at that moment may not yet know
        its subscribers (zenoh's matching), which a plain put does not depend on."""
        self.session.put(key, wire.encode(msg))

    def router_connected(self) -> bool:
        return bool(list(self.session.info.routers_zid()))

    def close(self) -> None:
        self.alive_sub.undeclare()
        self.sub.undeclare()


@dataclass
class RenderRecord:
    """One scene update, for `formation bench dashboard`."""

    seq: int  # frame drawn (-1: none)
    frame_wall: float  # its publisher clock
    done_wall: float  # when the update had been handed to viser
    render_s: float  # time spent in the update (drain + model + draw)
    samples: int  # samples drained for it


class Dashboard:
    """The viser server, the model, the renderer and the render thread.

    Args:
        host, port: where viser serves (it silently takes the next free port if ``port`` is busy:
            read :attr:`port`).
        fleet: fleet name (keys ``formation/v1/<fleet>/...``).
        scenario: optional scenario (fleet size, offsets, graph, radii before telemetry arrives).
        replay: a :class:`dashboard.replay.Replay` instead of a live feed.
        render_hz: scene updates per second, at most.
        record_renders: keep :class:`RenderRecord` s (bench).
    """

    def __init__(self, *, host: str = "127.0.0.1", port: int = 8080, fleet: str = "default", scenario=None,
                 replay=None, render_hz: float = RENDER_HZ, record_renders: bool = False) -> None:
        self.fleet = wire.check_fleet(fleet)
        self.scenario = scenario
        self.replay = replay
        self.period = 1.0 / render_hz
        loopsafe.install()  # (viser sets an asyncio.Event from this thread: see dashboard.loopsafe)
        with contextlib.redirect_stdout(io.StringIO()):  # viser prints its URL box whatever verbose says
            self.server = viser.ViserServer(host=host, port=port, verbose=False)
        # a wide panel: the follower and link tables fit without wrapping; docked at the right
        # edge, so the 3D view is the rest of the window and nothing of the scene hides under it
        self.server.gui.configure_theme(control_width="large", show_share_button=False)
        self.server.gui.main_panel.dock_right()
        # the scenario's points to frame and the robots' start centre (None: no scenario)
        self._framing = scenario_framing(scenario) if scenario is not None else None
        look = self._framing[1] if self._framing is not None else np.zeros(3)
        rel = camera_offset(*self._framing) if self._framing is not None else CAMERA_OFFSET
        self.server.initial_camera.position = tuple(look + rel)
        self.server.initial_camera.look_at = tuple(look)
        self._placing: dict[int, _Placing] = {}  # client id -> its camera, being placed
        self._placed: set[int] = set()
        self._followed: dict[int, CameraFollow] = {}  # client id -> its placed camera, followed
        self._fit_asked: deque[int] = deque()  # client ids whose Fit button was clicked (viser's thread appends)
        self.lock = threading.RLock()  # the model and the feed
        self.model = self.new_model()
        self.decoder = Decoder(self.fleet)
        self.renderer = SceneRenderer(self.server, r=self.model.r, R=self.model.R,
                                      arena=scenario.arena if scenario is not None else None)
        self.panel = PanelView(self.server)
        self.feed: Feed | None = None
        self._connection = (False, "connecting...")
        self._connection_shown: tuple[bool, str] | None = None
        self.renders: deque[RenderRecord] | None = deque(maxlen=1_000_000) if record_renders else None
        self.render_errors = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="dashboard-render", daemon=True)
        self._last_tick = time.monotonic()
        self._details_at = -float("inf")
        self._deferred: dict[str, list] = {}  # the newest telemetry / command payloads per key
        self._gone_at: dict[str, float] = {}  # token -> monotonic time it went (see _presence)
        self.tokens: set[str] = set()  # the tokens up at the last update, without the grace
        self._trails_at = -float("inf")
        self._edge_options: tuple[str, ...] = ()
        with self.server.gui.add_folder("View", order=60):
            self.follow = self.server.gui.add_checkbox("Follow the fleet", True,
                                                       hint="move every tab's camera along with the robots")
            self.fit = self.server.gui.add_button("Fit the fleet in view",
                                                  hint="this tab's camera: every body with its R circle in view, "
                                                       "from above at the starting angle")
            self.fit.on_click(self._fit)
            self.legend = self.server.gui.add_markdown(legend_markdown(self.model.trail_fade_s))
        if replay is None:
            self.controls: LiveControls | ReplayControls = LiveControls(self)
        else:
            self.controls = ReplayControls(self)
            self._connection = (True, "replay (no router)")

    @property
    def port(self) -> int:
        return self.server.get_port()

    def new_model(self) -> SceneModel:
        if self.scenario is not None:
            return SceneModel.from_scenario(self.scenario)
        return SceneModel()

    # -- lifecycle --------------------------------------------------------------------------
    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        """Stop rendering and the web server (without waiting on browsers' idle keep-alives)."""
        self._stop.set()
        if self._thread.is_alive():  # a daemon: an update still running does not hold the exit (<= 1 s)
            self._thread.join(timeout=0.5)
        with self.lock:
            f = self.model.frame
        when = "" if f is None else f" at t = {f.stamp:.2f} s"
        try:  # the open tabs are told (the launcher stops the dashboard with the fleet)
            if not self._thread.is_alive():  # (an update still running would write over it)
                self.panel.show_stopped(f"dashboard stopped{when}")
                time.sleep(STOPPED_NOTICE_S)  # (viser sends the update from its own thread)
        except Exception:  # (the server already gone)
            log.debug("could not tell the tabs the dashboard stopped", exc_info=True)
        # viser's stop() waits up to 1 s per idle browser socket; the loop thread is a daemon,
        # so give it a moment and let the process exit regardless.
        stopper = threading.Thread(target=self.server.stop, name="viser-stop", daemon=True)
        stopper.start()
        stopper.join(timeout=0.3)

    def attach(self, feed: Feed | None) -> None:
        with self.lock:
            self.feed = feed

    def set_connection(self, ok: bool, text: str) -> None:
        self._connection = (ok, text)

    def _presence(self, snapshot: set[str], mono: float) -> set[str]:
        """The tokens up, with a token gone counted as up for PRESENCE_GRACE_S: when the router
        goes, every token goes at once, a moment before the router check says so, and the fleet
        then read "0 online" instead of "unknown"."""
        for name in self.model.alive - snapshot:
            self._gone_at.setdefault(name, mono)
        for name in list(self._gone_at):
            if name in snapshot or mono - self._gone_at[name] >= PRESENCE_GRACE_S:
                del self._gone_at[name]
        return set(snapshot) | set(self._gone_at)

    # -- rendering --------------------------------------------------------------------------
    def _loop(self) -> None:
        next_at = time.monotonic()
        while not self._stop.is_set():
            try:
                self.tick()
            except Exception:  # a bad update must not stop the dashboard; log it (once in a while)
                self.render_errors += 1
                if self.render_errors in (1, 10, 100) or self.render_errors % 1000 == 0:
                    log.exception("scene update failed (%d so far)", self.render_errors)
            next_at += self.period
            delay = next_at - time.monotonic()
            if delay < 0:  # fell behind: do not race to catch up, just start again
                next_at = time.monotonic()
                delay = 0.0
            self._stop.wait(delay)

    def tick(self) -> None:
        """One scene update: take what arrived, feed the model, draw."""
        t0 = time.perf_counter()
        mono = time.monotonic()
        wall_dt, self._last_tick = mono - self._last_tick, mono
        n = 0
        with self.lock:
            if self.replay is not None:
                self.replay.advance(self.model, wall_dt)
                now = self.replay.now
            details = mono - self._details_at >= DETAILS_PERIOD_S
            trails = mono - self._trails_at >= TRAILS_PERIOD_S
            if self.replay is None:
                now = time.time()
                feed = self.feed
                # without a router, never reached or lost, who is online is unknown (it read
                # "0 of 4", every follower "no", while the router was not up yet)
                self.model.presence_lost = not self._connection[0]
                if feed is not None:
                    # presence first: once a token is gone (past the grace), what its process sent
                    # is not taken; without a router the tokens' absence means nothing (the last known stays)
                    if self.model.presence_lost:
                        self._gone_at.clear()  # (tokens that went with the router: no grace to run out on its return)
                    else:
                        self.tokens = feed.presence.snapshot()
                        self.model.set_alive(self._presence(self.tokens, mono))
                    received, n = feed.drain()
                    for key, payloads in received.items():
                        if key.endswith(DEFERRED_STREAMS):
                            # only the tables, link states and offsets use these: decoded at their rate
                            # (the newest few kept: a bad one after a good one does not hide it)
                            # (as bytes: a zenoh payload kept pins its receive buffer, see RING_SAMPLES)
                            pending = self._deferred.setdefault(key, [])
                            pending.extend(p.to_bytes() for p in payloads[-DEFERRED_KEPT:])
                            del pending[:-DEFERRED_KEPT]
                            continue
                        if key.endswith(wire.FAULT_EVENTS_TOPIC):  # (a log: every event counts)
                            for msg in self.decoder.decode_all(key, payloads):
                                self.model.feed(msg, now)
                            continue
                        msg = self.decoder.decode_newest(key, payloads)
                        if msg is not None:
                            self.model.feed(msg, now)
                    if details:
                        for key, payloads in self._deferred.items():
                            msg = self.decoder.decode_newest(key, payloads)
                            if msg is not None:
                                self.model.feed(msg, now)
                        self._deferred.clear()
            scene = self.model.scene(now, details=details, trails=trails)
            replay = None if self.replay is None else (
                "ended" if self.replay.at_end else "playing" if self.replay.playing else "paused")
            labels = tuple(self.model.edge_labels) if details else self._edge_options
        if details:
            self._details_at = mono
        if trails:
            self._trails_at = mono
        connection = self._connection
        with self.server.atomic():
            self.renderer.update(scene)
            self.panel.update(scene, mono, replay=replay)
            if connection != self._connection_shown:
                self.panel.set_connection(*connection)
                self._connection_shown = connection
        self._follow(scene)
        if labels != self._edge_options:
            self._edge_options = labels
            self.controls.set_links(labels)
        self.controls.tick(scene)
        done = time.time()
        if self.renders is not None:
            self.renders.append(RenderRecord(scene.seq, scene.frame_wall, done, time.perf_counter() - t0, n))

    def _follow(self, scene) -> None:
        """Keep every tab's camera looking at the fleet, at the angle and distance the user chose.

        The camera is placed absolutely (look-at = the fleet's centre, position = that plus the
        tab's current camera-to-target vector), so a camera report from the tab that crosses our
        update costs nothing; incremental moves would drift behind the fleet. A new tab first
        gets the vector that frames the scenario on its canvas (see PLACE_HOLD_S).
        """
        clients = self.server.get_clients()
        self._fit_cameras(scene, clients)
        for cid in [cid for cid in self._followed if cid not in clients]:
            del self._followed[cid]
        if not self.follow.value:
            # the user steers every tab now: turned back on, Follow keeps each tab's view (no
            # placement snapping a close-up back to the wide framing)
            self._placing.clear()
            self._placed |= {cid for cid, cl in clients.items() if cl.camera.update_timestamp != 0.0}
            self._followed.clear()
            return
        centre = fleet_centre(scene)
        if centre is None:
            return
        c = np.array([centre[0], centre[1], 0.0])
        now = time.time()
        for cid in [cid for cid in self._placing if cid not in clients]:
            del self._placing[cid]
        self._placed &= set(clients)
        for cid, client in clients.items():
            camera = client.camera
            if camera.update_timestamp == 0.0:  # the tab has not told us its camera yet
                continue
            look_at = np.asarray(camera.look_at)
            rel = np.asarray(camera.position) - look_at
            placing = self._placing.get(cid)
            if placing is None and cid not in self._placed:
                placing = self._placing[cid] = _Placing(self._framing_offset(camera, scene), now)
            if placing is not None:
                placing.rel = self._framing_offset(camera, scene)  # the canvas may still change size
                # on it: the tab shows what we last sent (the fleet may have moved on since)
                on_it = (placing.look is not None and np.allclose(rel, placing.rel, atol=0.02)
                         and np.hypot(*(placing.look - look_at)[:2]) < 0.005)
                echoed = camera.update_timestamp > placing.pushed  # the tab's own report, not our last set
                if (on_it and echoed and now - placing.since >= PLACE_HOLD_S) or now - placing.since > PLACE_TIMEOUT_S:
                    del self._placing[cid]  # placed: from now on its offset is the user's
                    self._placed.add(cid)
                else:
                    if not on_it:
                        camera.position = c + placing.rel
                        camera.look_at = c
                        placing.look = c
                        placing.pushed = time.time()
                    continue
            follow = self._followed.get(cid)
            if follow is None:
                follow = self._followed[cid] = CameraFollow(rel)
            follow.step(camera, c, now)

    def _fit(self, ev: viser.GuiEvent) -> None:
        """Fit the fleet in view (the button): the clicking tab's camera frames every body with
        its R circle at the next update (a fleet spread wider than the view, as a line preset of
        12 followers, left robots and their slots out while Follow kept the zoom)."""
        if ev.client is not None:
            self._fit_asked.append(ev.client.client_id)  # (done by the update thread, which places cameras)

    def _fit_cameras(self, scene, clients) -> None:
        """The fits asked for since the last update."""
        centre = fleet_centre(scene)
        while self._fit_asked:
            client = clients.get(self._fit_asked.popleft())
            if client is None or centre is None or not scene.bodies:
                continue
            c = np.array([centre[0], centre[1], 0.0])
            rel = fit_offset(scene, self.model.R, client.camera)
            client.camera.position = c + rel
            client.camera.look_at = c
            self._placing.pop(client.client_id, None)  # (a tab still being placed: this is its view now)
            self._placed.add(client.client_id)
            self._followed[client.client_id] = CameraFollow(rel, fitted_at=time.time())

    def _framing_offset(self, camera, scene) -> np.ndarray:
        """Camera minus look-at that frames the scenario (or, without one, the bodies in view) on
        this tab's canvas."""
        if self._framing is not None:
            return camera_offset(*self._framing, **canvas_of(camera))
        return fit_offset(scene, self.model.R, camera)

    # -- operator commands ------------------------------------------------------------------
    def publish(self, key: str, msg: wire.Message) -> bool:
        with self.lock:
            feed = self.feed
        if feed is None:
            return False
        feed.publish(key, msg)
        return True


def fit_offset(scene, R: float, camera) -> np.ndarray:
    """Camera minus look-at that frames the scene's bodies, each with its R circle, on ``camera``'s
    canvas, looking at the fleet's centre (CAMERA_OFFSET without a body)."""
    xy = [(b.x, b.y) for b in scene.bodies]
    centre = fleet_centre(scene)
    if not xy or centre is None:
        return CAMERA_OFFSET
    return camera_offset(body_points(xy, R), (*centre, 0.0), **canvas_of(camera))


def canvas_of(camera) -> dict[str, float]:
    """A tab camera's canvas aspect and vertical field of view, for camera_offset (assumed ones
    before the tab has said)."""
    w, h = camera.image_width, camera.image_height
    return {"aspect": w / h if w > 0 and h > 0 else ASSUMED_ASPECT, "fov_y": camera.fov if camera.fov > 0 else FOV_Y}


class LiveControls:
    """Pause/resume/reset the world, drop/restore links or make them lossy, formation presets."""

    def __init__(self, dash: Dashboard) -> None:
        self.dash = dash
        gui = dash.server.gui
        with gui.add_folder("Controls", order=20):
            self.pause = gui.add_button("Pause")
            self.resume = gui.add_button("Resume")
            self.reset = gui.add_button("Reset world")
            self.link = gui.add_dropdown("Link", ("-",), hint="a graph link; 0 is the leader (pinned followers)")
            self.drop = gui.add_button("Drop link")
            self.restore = gui.add_button("Restore link")
            self.loss = gui.add_number("Loss", LOSSY_DEFAULT, min=0.05, max=1.0, step=0.05,
                                       hint="the fraction of the link's samples that Make link lossy loses, "
                                            "both ways (Restore link ends it); an entry that is not a number "
                                            "in the bounds is not taken: the last one stands, and Last action "
                                            "names the loss used")
            self.lossy = gui.add_button("Make link lossy")
            self.preset = gui.add_dropdown("Formation", PRESETS, initial_value=PRESETS[0])
            self.apply = gui.add_button("Apply formation")
            self.action = gui.add_text("Last action", "-", multiline=True, disabled=True)  # (a long one wraps)
        # (each click names its tab and time in Last action: every tab shares this panel)
        self.pause.on_click(lambda ev: self._world("pause", by=ev.client_id))
        self.resume.on_click(lambda ev: self._world("resume", by=ev.client_id))
        self.reset.on_click(lambda ev: self._world("reset", by=ev.client_id))
        self.drop.on_click(lambda ev: self._link(False, by=ev.client_id))
        self.restore.on_click(lambda ev: self._link(True, by=ev.client_id))
        self.lossy.on_click(lambda ev: self._link(True, lossy=True, by=ev.client_id))
        self.apply.on_click(lambda ev: self._formation(by=ev.client_id))
        self.keeper = FormationKeeper()
        self.keeper_name = ""
        # the links dropped or made lossy from this panel and not restored, sent again to a
        # restarted end (LinkKeeper, on the monotonic clock)
        self.links = LinkKeeper()

    @property
    def dropped(self) -> set[str]:
        """The links dropped from this panel and not restored (labels), for a reset while paused,
        when the states shown are the last reported."""
        return {edge_label(a, b) for (a, b), (up, _loss) in self.links.links.items() if not up}

    @property
    def cutting(self) -> set[str]:
        """The links this panel took away: dropped, or lossy at 1 (they lose every sample)."""
        return {edge_label(a, b) for (a, b), (up, loss) in self.links.links.items() if not up or loss >= 1.0}

    def set_links(self, labels: tuple[str, ...]) -> None:
        self.link.options = labels or ("-",)

    def tick(self, scene) -> None:
        """A follower restarted after a preset gets the preset's offset again (FormationKeeper),
        and the panel's drops and losses again (LinkKeeper); those that the running fleet no
        longer shows, with no end restarted, are forgotten."""
        mono = time.monotonic()
        with self.dash.lock:  # (a click's preset or link is sent under it too: no old offset after a new one)
            model = self.dash.model
            if model.presence_lost:
                return
            links = {i: ({h.peer: h.state for h in st.msg.links}, st.recv_wall)  # type: ignore[attr-defined]
                     for i, st in model.telemetry.items()}
            # (first: an end whose token came back is known to be restarting before its new
            # process's reports, the link up, are read below as the link set again elsewhere)
            again = self.links.due(self.dash.tokens, links, time.time())
            if scene.edges is not None and not scene.panel.paused:  # (paused: the states shown are the last reported)
                self.links.forget_undone({e.label: e.state for e in scene.edges}, mono)
            if again:
                v = wire.PROTOCOL_VERSION
                names = ", ".join(f"{edge_label(i, peer)} at {i}" for i, peer, _up, _loss in again)
                self._send(f"links sent again to restarted followers: {names}",
                           [(wire.ctl_robot_key(self.dash.fleet, i),
                             wire.SetLink(version=v, peer=peer, up=up, loss=loss, seed=LOSSY_SEED))
                            for i, peer, up, loss in again])
            reported = {i: ((st.msg.xi_x, st.msg.xi_y), st.recv_wall)  # type: ignore[attr-defined]
                        for i, st in model.telemetry.items()}
            due = self.keeper.due(self.dash.tokens, reported, time.time())  # (raw tokens: a quick restart too)
            if due:
                v = wire.PROTOCOL_VERSION
                names = ", ".join(str(i) for i in due)
                self._send(f"formation {self.keeper_name} sent again to restarted follower {names}",
                           [(wire.ctl_robot_key(self.dash.fleet, i), wire.SetFormation(version=v, xi_x=x, xi_y=y))
                            for i, (x, y) in due.items()])

    def _say(self, text: str, by: int | None = None) -> None:
        """Last action: ``text``, and for a click the tab that made it (viser's client id) and the
        time (every tab shares the panel: one tab's action showed in the others as if theirs)."""
        if by is not None:
            text += f" (tab {by}, {time.strftime('%H:%M:%S')})"
        log.info("%s", text)
        self.action.value = text

    def _send(self, what: str, messages: list[tuple[str, wire.Message]], by: int | None = None) -> bool:
        sent = all(self.dash.publish(key, msg) for key, msg in messages)
        self._say(what if sent else f"not sent ({what}): not connected to the router", by)
        return sent

    def _world(self, action: str, by: int | None = None) -> None:
        msg = wire.WorldControl(version=wire.PROTOCOL_VERSION, action=action)  # type: ignore[arg-type]
        what = "world " + {"pause": "paused", "resume": "resumed"}.get(action, action)
        if action == "reset":  # a reset restarts the world, not the links an operator dropped
            with self.dash.lock:
                seen = {label for label, state in self.dash.model.edge_states(time.time()).items() if state == "dropped"}
                # (and those dropped from this panel: while paused, the states shown are the last reported)
                dropped = sorted(seen | self.dropped, key=parse_edge_label)
            if dropped:
                what += f" (still dropped: {', '.join(dropped)}; restore with Restore link)"
        self._send(what, [(wire.ctl_mocap_key(self.dash.fleet), msg)], by)

    def _link(self, up: bool, lossy: bool = False, by: int | None = None) -> None:
        """Drop, restore (up, nothing lost) or make lossy (up, losing the Loss field's fraction
        of the samples) the selected link, at both ends of a follower-follower link, as
        `formation fault drop_link / restore_link / lossy_link` would."""
        try:
            a, b = parse_edge_label(self.link.value)
        except ValueError as exc:
            self._say(str(exc), by)
            return
        loss = 0.0
        if lossy:
            loss = float(self.loss.value)
            if not 0.0 < loss <= 1.0:  # (the field's bounds hold in the page; a value set otherwise)
                self._say(f"no link made lossy: the loss must be in (0, 1], got {loss:g}", by)
                return
        fleet = self.dash.fleet
        v = wire.PROTOCOL_VERSION

        def set_link(peer: int) -> wire.SetLink:
            return wire.SetLink(version=v, peer=peer, up=up, loss=loss, seed=LOSSY_SEED)

        messages: list[tuple[str, wire.Message]] = [(wire.ctl_robot_key(fleet, b), set_link(a))]
        if a != wire.LEADER_ID:  # a follower-follower link has two ends
            messages.insert(0, (wire.ctl_robot_key(fleet, a), set_link(b)))
        label = edge_label(a, b)
        what = f"link {label} lossy ({loss * 100:g} %)" if lossy else f"link {label} {'restored' if up else 'dropped'}"
        with self.dash.lock:
            # (a link that loses all its samples cuts as a drop does: it was said for a drop only)
            if (not up or loss >= 1.0) and (cut := self._cut_off({*self.cutting, label})):
                what += f"; it leaves {cut_off_phrase(cut)}"
            if up and not lossy and (a, b) not in self.links.links:
                # (sent all the same: the link may be down by a fault of the launcher's, or another dashboard's)
                state = self.dash.model.edge_states(time.time()).get(label)
                if state in ("fresh", "unknown", None):
                    what += f" (it was {state or 'unknown'}, not dropped or lossy)"
            if self._send(what, messages, by):
                self.links.set(a, b, up, loss, time.monotonic())

    def _cut_off(self, dropped) -> list[int]:
        """The followers the links ``dropped`` (labels; 0-i: follower i's leader link) leave with
        no path to the leader, by the scenario's graph ([] without a scenario)."""
        sc = self.dash.scenario
        if sc is None:
            return []
        edges = map(parse_edge_label, dropped)
        return sc.cut_off_by([("drop_leader_link", b, None) if a == wire.LEADER_ID else ("drop_link", a, b)
                              for a, b in edges])

    def _formation(self, by: int | None = None) -> None:
        name = self.preset.value
        with self.dash.lock:
            model = self.dash.model
            ids = model.follower_ids
            spacing = max(0.75, 1.25 * model.R)
            scenario_xi = model.scenario_xi or None
        if not ids:
            self._say("no followers known yet", by)
            return
        try:
            xi = formation_preset(name, ids, spacing, scenario_xi)
        except ValueError as exc:
            self._say(str(exc), by)
            return
        v = wire.PROTOCOL_VERSION
        with self.dash.lock:  # (the keeper's resends go under it too)
            if self._send(f"formation {name}", [(wire.ctl_robot_key(self.dash.fleet, i),
                                                 wire.SetFormation(version=v, xi_x=x, xi_y=y)) for i, (x, y) in xi.items()],
                          by):
                self.keeper.apply(xi)
                self.keeper_name = name


REPLAY_STEP_S = 0.05  # the timeline slider's step


def slider_end(duration: float) -> float:
    """The timeline slider's maximum: the recording's length rounded up onto the step (so no
    60.150000000000006), at least one step."""
    return round(math.ceil(max(duration, 0.1) / REPLAY_STEP_S) * REPLAY_STEP_S, 2)


def slider_position(now: float, duration: float, end: float) -> float:
    """Where the timeline slider shows the play head: ``now`` on the step, and the slider's end
    once the replay is at its end (a length that is not on the step would otherwise leave the
    slider one step short of it for good)."""
    if now >= duration:
        return end
    return round(round(min(now, end) / REPLAY_STEP_S) * REPLAY_STEP_S, 2)


class ReplayControls:
    """Play/pause, a timeline slider and the speed of a replay."""

    def __init__(self, dash: Dashboard) -> None:
        self.dash = dash
        replay = dash.replay
        gui = dash.server.gui
        with gui.add_folder("Replay", order=20):
            self.play = gui.add_button("Play / pause")
            end = slider_end(replay.duration)
            self.time = gui.add_slider("Recording time", min=0.0, max=end, step=REPLAY_STEP_S, initial_value=0.0,
                                       hint="wall seconds since the first recorded message (a run at --speed K "
                                            "records K simulated seconds a second; Sim time is the world's clock)")
            # (a time typed into the slider's own box while it plays was rewritten under the
            # typing, 20 times a second: "200" became a seek to 2.2 s, or to the end; this box
            # only the user writes)
            self.seek_to = gui.add_number("Seek to (s)", 0.0, min=0.0, max=end, step=REPLAY_STEP_S,
                                          hint="a Recording time to go to with Seek")
            self.seek = gui.add_button("Seek")
            self.speed = gui.add_number("Replay speed", float(replay.speed), min=REPLAY_SPEED_MIN, max=REPLAY_SPEED_MAX,
                                        step=0.05)
        self.play.on_click(lambda _ev: self._toggle())
        self.time.on_update(self._seek)
        self.seek.on_click(lambda _ev: self._seek_typed())
        self.speed.on_update(self._speed)

    def set_links(self, labels: tuple[str, ...]) -> None:
        pass

    def tick(self, scene) -> None:
        self.time.value = slider_position(self.dash.replay.now, self.dash.replay.duration, self.time.max)

    def _toggle(self) -> None:
        with self.dash.lock:
            replay = self.dash.replay
            if replay.at_end or replay.now >= replay.duration:
                self.dash.model = replay.seek(0.0)
            replay.playing = not replay.playing

    def _seek(self, ev: viser.GuiEvent) -> None:
        if ev.client is None:  # our own tick() moved the slider
            return
        with self.dash.lock:
            self.dash.model = self.dash.replay.seek(float(self.time.value))

    def _seek_typed(self) -> None:
        with self.dash.lock:
            self.dash.model = self.dash.replay.seek(min(max(float(self.seek_to.value), 0.0), self.time.max))

    def _speed(self, ev: viser.GuiEvent) -> None:
        if ev.client is not None and self.speed.value > 0:
            self.dash.replay.speed = float(self.speed.value)


def legend_markdown(trail_fade_s: float) -> str:
    """What the scene's marks mean (the View folder)."""
    return (f"**Trails**: each robot's path over the last {trail_fade_s:g} s, fading with age.  \n"
            "**Outlined chevrons**: each follower's estimate of the leader (x̂, ŷ, θ̂), in its colour, "
            "above the leader; their sizes cycle with the id, so agreeing estimates nest.  \n"
            "**Diamonds**: formation targets p_L + Ξ_i.  \n"
            "**Rings**: r (red) and R (slate blue, orange while another body is inside).  \n"
            "**Links** (the graph, 0 the leader): black fresh, teal lossy, magenta stale, magenta dashed "
            "dropped, magenta dotted missing (no sample kept yet), grey unknown (no telemetry).")


class CameraFollow:
    """Follow the fleet with one tab's camera, at the offset (look-at to position) the user chose.

    The tab reports its camera a little after each change, and every placement of ours moves
    its camera: placing it at the fleet with the offset of its last report undid a zoom or orbit
    whose reports were still on their way, and a Fit that had not been reported back yet (a
    browser review: ten wheel turns zoomed far with Follow off and barely with it on). So the
    offset is kept here, taken from the tab only when a report of its own (newer than our last
    placement) differs from it; while such reports come, and USER_HOLD_S after the last, the tab
    is left alone, mid-gesture. Reports for FIT_GRACE_S after a Fit may be of the camera before it
    and are not taken. (Where a report looks is no sign of a pan: the tab's echo of a placement
    looks where the fleet was, which a moving fleet has left by then; Follow keeps the fleet in
    the middle.)
    """

    USER_HOLD_S = 0.4
    FIT_GRACE_S = 0.5
    ECHO_S = 1.0  # s: a report with the offset of a placement this recent may be its echo
    REL_TOL = 1e-3  # m: a report this close to the kept offset is an echo of ours
    LOOK_TOL = 0.005  # m
    # The fleet's centre may drift this fraction of the camera's distance from the middle of the
    # view before the camera is placed again. Each placement is an absolute camera pose that the tab
    # applies some 100 ms later, undoing a wheel turn made meanwhile; placed every update (the
    # fleet moves a few mm a frame), that was most of them: 2 of 10 wheel turns kept (distance
    # 4.79 -> 3.90 m), 9 of 10 with 3 % (-> 1.90 m; 10 turns make 1.72 m), headless chromium on
    # paper-avoidance, measured with the offset this class keeps.
    SLACK = 0.03

    def __init__(self, rel, *, fitted_at: float | None = None) -> None:
        rel = np.asarray(rel, dtype=np.float64)
        self.rel = rel if np.all(np.isfinite(rel)) and np.linalg.norm(rel) >= 0.1 else CAMERA_OFFSET.copy()
        self.placed_at = -math.inf if fitted_at is None else fitted_at  # time.time() of our last placement
        self.user_at = -math.inf  # when the tab last reported a camera of the user's
        self.ignore_until = -math.inf if fitted_at is None else fitted_at + self.FIT_GRACE_S
        # the offsets of our recent placements and when: a report of one of them is its echo (the
        # tab applies a placement sent before a wheel turn it reported, and reports that: taken
        # as the user's, it undid the turn)
        self.sent: list[tuple[np.ndarray, float]] = [] if fitted_at is None else [(self.rel, fitted_at)]

    def step(self, camera, centre, now: float) -> None:
        """One update: take what the tab reported, then place its camera at ``centre`` (x, y, 0)
        unless the user is steering it or it is there already."""
        look_at = np.asarray(camera.look_at, dtype=np.float64)
        rel = np.asarray(camera.position, dtype=np.float64) - look_at
        self.sent = [(r, at) for r, at in self.sent if now - at <= self.ECHO_S]
        if (camera.update_timestamp > self.placed_at and now >= self.ignore_until and np.all(np.isfinite(rel))
                and np.linalg.norm(rel) >= 0.1 and not np.allclose(rel, self.rel, atol=self.REL_TOL)
                and not any(np.allclose(rel, r, atol=self.REL_TOL) for r, _ in self.sent)):
            self.rel = rel  # the user zoomed or orbited
            self.user_at = now
        if now - self.user_at < self.USER_HOLD_S:
            return
        slack = max(self.LOOK_TOL, self.SLACK * float(np.linalg.norm(self.rel)))
        if np.hypot(*(centre - look_at)[:2]) < slack and np.allclose(rel, self.rel, atol=self.REL_TOL):
            return
        camera.position = centre + self.rel  # moves look-at along, onto the centre
        camera.look_at = centre
        self.placed_at = time.time()
        if not self.sent or not np.allclose(self.sent[-1][0], self.rel, atol=self.REL_TOL):
            self.sent.append((self.rel.copy(), now))
        else:
            self.sent[-1] = (self.sent[-1][0], now)


@dataclass
class _Placing:
    """A tab's camera being placed: the offset it gets, since when, where it was last sent to
    look and when."""

    rel: np.ndarray
    since: float
    look: np.ndarray | None = None
    pushed: float = -math.inf


# -- the command ------------------------------------------------------------------------------
def run_live(dash: Dashboard, endpoints: list[str], creds: Credentials, stop: StopFlag,
             *, on_connect: Callable[[], None] | None = None) -> None:
    """Connect (retrying), feed the dashboard, and watch the router link until ``stop``."""
    where = ", ".join(endpoints)
    attempt = 0
    first_failure = None
    refused = None  # why the router refuses us, as last found (zenoh says "Timeout!" as for a router down)
    while not stop:
        attempt += 1
        try:
            session = open_client(endpoints, creds, timeout_ms=CONNECT_TIMEOUT_MS)
        except zenoh.ZError as exc:
            now = time.monotonic()
            said = first_failure is None or attempt % 30 == 0
            if said:  # (a probe of its own: not at every attempt)
                refused = refusal(endpoints, creds)
            text = (f"{refused}: retrying every {RETRY_S:g} s (attempt {attempt})" if refused else
                    f"router unreachable at {where}: retrying every {RETRY_S:g} s (attempt {attempt})")
            dash.set_connection(False, text)
            if said:
                first_failure = first_failure or now
                reason = re.sub(r" at /\S+?\.rs:\d+\.?", "", str(exc).splitlines()[0])  # (zenoh's source line)
                log.warning("%s", text if refused else f"{text}: {reason}")
            stop.wait(RETRY_S)
            continue
        with session:
            feed = Feed(session, dash.fleet)
            # presence of the dashboard itself (not a robot: it does not count as online)
            token = session.liveliness().declare_token(wire.alive_key(dash.fleet, "dashboard"))
            dash.attach(feed)
            if first_failure is not None:
                log.warning("connected to the router at %s after %d attempts", where, attempt)
            else:
                log.info("connected to the router at %s", where)
            attempt = 0
            first_failure = None
            refused = None
            if on_connect is not None:
                on_connect()
            try:
                lost = False
                while not stop:
                    ok = feed.router_connected()
                    if ok:
                        dash.set_connection(True, f"connected to {where}")
                    else:
                        dash.set_connection(False, f"router lost at {where}: reconnecting")
                    if lost != (not ok):
                        lost = not ok
                        (log.warning if lost else log.info)("router %s at %s", "lost" if lost else "back", where)
                    stop.wait(0.2)
            finally:
                dash.attach(None)
                token.undeclare()
                feed.close()


def add_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("--fleet", type=fleet_name, help="fleet name (default: the scenario's, else 'default')")
    add_zenoh_args(p)
    p.add_argument("--host", type=bind_address, default="127.0.0.1",
                   help="address to serve on, an IP address (default 127.0.0.1)")
    p.add_argument("--port", "--dashboard-port", dest="port", type=port_number, default=8080,
                   help="HTTP/websocket port (default 8080; --dashboard-port as `formation run` names it)")
    p.add_argument("--scenario", metavar="FILE",
                   help="scenario TOML: fleet size, graph, offsets and radii before telemetry arrives")
    p.add_argument("--replay", metavar="RUN.mcap", help="replay a recording instead of connecting to a router")
    p.add_argument("--speed", type=bounded_float(REPLAY_SPEED_MIN, REPLAY_SPEED_MAX), default=1.0, metavar="K",
                   help=f"replay K times as fast as recorded, {REPLAY_SPEED_MIN:g} to {REPLAY_SPEED_MAX:g} (default 1)")


def main(args: argparse.Namespace) -> int:
    from deploy.scenario import load_scenario

    scenario = load_scenario(args.scenario) if args.scenario else None
    replay = None
    if args.replay:  # loaded before the stop signals are taken over: Ctrl-C stops a long load too
        from dashboard.replay import Replay, load_replay

        print(f"loading {args.replay} ...", flush=True)
        try:
            recorded, events = load_replay(args.replay)
        except (OSError, ValueError) as exc:  # unreadable, not MCAP, no scenario (RecordingError)
            where = "" if str(args.replay) in str(exc) else f"{args.replay}: "
            print(f"formation dashboard: error: {where}{exc}", file=sys.stderr)
            return 2
        if not events:
            print(f"formation dashboard: error: {args.replay}: no messages recorded", file=sys.stderr)
            return 2
        scenario = scenario or recorded
        replay = Replay(events, lambda: SceneModel.from_scenario(scenario), speed=args.speed)
    problem = bind_problem(args.host)
    if problem is not None:
        print(f"formation dashboard: error: --host {args.host}: cannot serve on it: {problem}", file=sys.stderr)
        return 2
    creds = None
    if replay is None:  # a bad file, or another role's, is one line before the page serves
        creds = Credentials.load(args.credentials)
        check_role(args.credentials, "dashboard",
                   "the router lets the dashboard's credentials receive the fleet and send its panel's controls",
                   ("admin",))
    stop = StopFlag()
    fleet = args.fleet or (scenario.spec.fleet if scenario is not None else "default")
    dash = Dashboard(host=args.host, port=args.port, fleet=fleet, scenario=scenario, replay=replay)
    # the first line is the one `formation run` reads; a wildcard host's URL (http://0.0.0.0:P) is
    # none a browser opens: its loopback URL, then the machine's other addresses (dashboard.urls)
    version = wildcard(args.host)
    first, others = served_urls(args.host, dash.port, local_addresses() if version else ())
    busy = "" if dash.port == args.port else f" (port {args.port} was busy)"
    print(f"dashboard: {first}{busy}", flush=True)
    if version:
        print(f"dashboard also serves on every IPv{version} address of this machine ({args.host}): "
              f"{', '.join(others) if others else 'no other address found'}", flush=True)
    if replay is None and not is_loopback(args.host):
        print(f"formation dashboard: warning: the page has no login: anyone who reaches port {dash.port} of this "
              "machine can use its controls (drop links, change the formation, pause the world); an ssh tunnel "
              f"(ssh -L {dash.port}:127.0.0.1:{dash.port} ...) to a dashboard on 127.0.0.1 keeps them yours",
              file=sys.stderr, flush=True)
    dash.start()
    try:
        if replay is not None:
            # (what it plays: the messages logged after the last frame, the fleet's tokens going, are left out)
            print(f"replay: {Path(args.replay)} ({replay.describe()})", flush=True)
            while not stop.wait(0.2):
                pass
        else:
            run_live(dash, endpoints_from(args), creds, stop)
    finally:
        dash.close()
    return 0
