"""Garbage on every key expression of a running fleet: counted, logged once per source, dropped;
no process dies and the formation keeps converging."""

from __future__ import annotations

import re
import threading
import time

import msgspec
import numpy as np
import pytest

from agents import wire
from agents.transport import open_client
from mocap_sim import metrics

from .fleet import SCENARIOS, FleetRun, wait_until

pytestmark = pytest.mark.slow

FLEET = "default"
V = wire.PROTOCOL_VERSION


def _garbage(rng: np.random.Generator) -> list[bytes]:
    """Payloads that must all be rejected, whatever key they land on."""
    nan, inf = float("nan"), float("inf")
    est = dict(version=V, sender=1, seq=10**6, stamp=1.0, wall=time.time(), x=0.0, y=0.0, theta=0.0, v=0.0, w=0.0,
               dx=0.0, dy=0.0, dtheta=0.0)
    body = wire.Body(id=1, kind=0, x=nan, y=0.0, theta=0.0, valid=True)
    out = [
        rng.bytes(64), b"", b"\xff" * 10, msgspec.msgpack.encode({"hello": "world"}), msgspec.msgpack.encode([1, 2, 3]),
        msgspec.msgpack.encode(["frame", "not a version"]),
        wire.encode(wire.MocapFrame(version=V, seq=10**6, stamp=inf, wall=0.0, bodies=[])),
        wire.encode(wire.MocapFrame(version=V, seq=10**6, stamp=1.0, wall=0.0, bodies=[body])),
        wire.encode(wire.MocapFrame(version=V + 1, seq=10**6, stamp=1.0, wall=0.0, bodies=[])),
        wire.encode(wire.Estimate(**{**est, "x": nan})),
        wire.encode(wire.Estimate(**{**est, "v": 1e300})),
        wire.encode(wire.Estimate(**{**est, "version": 7})),
        wire.encode(wire.LeaderState(**{**est, "sender": 0, "theta": -inf})),
        wire.encode(wire.Command(version=V, sender=1, seq=10**6, stamp=0.0, wall=0.0, v=nan, w=0.0, frame_wall=0.0)),
        wire.encode(wire.SetFormation(version=V, xi_x=nan, xi_y=0.0)),
        wire.encode(wire.SetFormation(version=V, xi_x=1e12, xi_y=0.0)),
        wire.encode(wire.WorldControl(version=V + 3, action="pause")),
        wire.encode(wire.BodyDropout(version=V, body=1, duration=inf)),
    ]
    return out


def test_garbage_on_every_key(tmp_path, rng):
    with FleetRun(SCENARIOS / "paper-formation.toml", "--speed", "2", "--record", str(tmp_path / "r.mcap"),
                  run_dir=tmp_path / "run") as fleet:
        fleet.wait_for_robots(4)
        kids = fleet.wait_for_children(7, 30)
        # listen as the admin (reads everything), inject as the launcher's injector (may put anywhere)
        with open_client([fleet.endpoint], fleet.creds("admin")) as listen, \
                open_client([fleet.endpoint], fleet.creds("injector")) as s:
            frames: list[wire.MocapFrame] = []
            telemetry: dict[int, wire.Telemetry] = {}
            captured: list[bytes] = []
            lock = threading.Lock()
            dec_f = msgspec.msgpack.Decoder(wire.MocapFrame)
            dec_t = msgspec.msgpack.Decoder(wire.Telemetry)

            def on_frame(sample):
                try:
                    with lock:
                        frames.append(dec_f.decode(sample.payload.to_bytes()))
                except msgspec.DecodeError:
                    pass

            def on_tel(sample):
                try:
                    msg = dec_t.decode(sample.payload.to_bytes())
                except (msgspec.DecodeError, msgspec.ValidationError):
                    return
                with lock:
                    telemetry[msg.sender] = msg

            def on_est(sample):
                with lock:
                    if len(captured) < 1:
                        captured.append(sample.payload.to_bytes())

            subs = [listen.declare_subscriber(wire.frame_key(FLEET), on_frame),
                    listen.declare_subscriber(wire.telemetry_key(FLEET, 1), on_tel),
                    listen.declare_subscriber(wire.telemetry_key(FLEET, 2), on_tel),
                    listen.declare_subscriber(wire.telemetry_key(FLEET, 3), on_tel),
                    listen.declare_subscriber(wire.estimate_key(FLEET, 1), on_est)]
            wait_until(lambda: len(frames) > 50 and len(telemetry) == 3 and captured, 60, what="the fleet to run")
            with lock:
                e_before = _E(frames[-1])
            keys = [wire.frame_key(FLEET), wire.leader_key(FLEET), wire.ctl_mocap_key(FLEET)]
            for r in range(4):
                keys.append(wire.cmd_key(FLEET, r))
            for i in (1, 2, 3):
                keys += [wire.estimate_key(FLEET, i), wire.telemetry_key(FLEET, i), wire.ctl_robot_key(FLEET, i)]
            payloads = _garbage(rng)
            # a spoofed estimate (another robot's id) and a replay of an old, genuine one
            spoof = wire.encode(wire.Estimate(version=V, sender=3, seq=10**7, stamp=1.0, wall=0.0, x=0.0, y=0.0,
                                              theta=0.0, v=0.0, w=0.0, dx=0.0, dy=0.0, dtheta=0.0))
            time.sleep(0.5)
            for _ in range(3):
                for key in keys:
                    for p in payloads:
                        s.put(key, p)
                s.put(wire.estimate_key(FLEET, 1), spoof)
                s.put(wire.estimate_key(FLEET, 1), captured[0])  # replayed old seq
                time.sleep(0.2)
            time.sleep(3.0)
            with lock:
                tel = dict(telemetry)
                recent = frames[-200:]
            for sub in subs:
                sub.undeclare()
        # nobody died
        dead = {kids[p]: p for p in kids if fleet.proc.poll() is not None or not _alive(p)}
        assert not dead, dead
        # every follower counted what it dropped
        for i in (1, 2, 3):
            assert tel[i].rejected >= len(payloads), (i, tel[i].rejected)
        # the formation is unaffected: still converging, no collision
        # (once formed up, E wanders near 0.0035 by itself: then it need only stay formed up)
        e_after = _E(recent[-1])
        assert e_after < max(e_before, 0.05), (e_before, e_after)
        assert min(metrics.min_distance(_poses(f)[:, :2], np.zeros((0, 2))) for f in recent) > 0.165
    # logged once per source: one "dropped a sample on <key>" line per key and process
    for name in ("follower-1", "follower-2", "follower-3", "leader", "mocap"):
        text = fleet.log(name)
        per_key = {}
        for m in re.finditer(r"dropped a sample on (\S+) ", text):
            per_key[m.group(1)] = per_key.get(m.group(1), 0) + 1
        assert per_key, f"{name} logged no drop"
        assert max(per_key.values()) == 1, (name, per_key)
    stats = fleet.mocap_stats()
    assert stats["rejected"] > 0


def _alive(pid: int) -> bool:
    from .fleet import pid_alive

    return pid_alive(pid)


def _poses(frame: wire.MocapFrame) -> np.ndarray:
    poses = np.zeros((4, 3))
    for b in frame.bodies:
        if b.kind == wire.ROBOT:
            poses[b.id] = (b.x, b.y, b.theta)
    return poses


def _E(frame: wire.MocapFrame) -> float:
    xi = np.array([[-0.75, 0.0], [-1.5, 0.75], [-1.5, -0.75]])
    return float(metrics.formation_error(_poses(frame), xi))

