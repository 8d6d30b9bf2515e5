"""A report reads a recording into columns (mocap_sim.streams, mocap_sim.recording.load_streams),
a few numbers a message, where load_recording keeps every message as its JSON object: the run
rebuilt is the same either way, world resets, pauses, a mocap bridge started again, forged and
reordered messages, gains and the fault report included."""

from __future__ import annotations

import json

import numpy as np
import pytest

from agents import wire
from deploy.record import to_json_obj
from deploy.scenario import load_scenario
from mocap_sim.recording import load_recording, run_from_recording, run_from_topics

V = wire.PROTOCOL_VERSION
DT = 0.01
MS = 1_000_000


def _write(path, scenario_toml: str, messages: list[tuple[str, int, bytes]]) -> None:
    from mcap.writer import Writer

    with path.open("wb") as f:
        w = Writer(f, chunk_size=4096)
        w.start()
        w.add_metadata("scenario", {"toml": scenario_toml})
        schema = w.register_schema("x", "jsonschema", b"{}")
        channels: dict[str, int] = {}
        for key, log_time, data in messages:
            if key not in channels:
                channels[key] = w.register_channel(key, "json", schema)
            w.add_message(channels[key], log_time=log_time, data=data, publish_time=log_time)
        w.finish()


def _fleet_recording(sc, first_seq: int = 0) -> list[tuple[str, int, bytes]]:
    """Three runs of paper-avoidance-faults' fleet: 120 ticks with a pause (ticks 40-49) and a
    world reset at tick 80 (time from 0, numbers on), then, 3 s later, a mocap bridge numbering
    from ``first_seq`` again for 60 ticks; followers that skip ticks, telemetry whose links go
    stale and dropped, gains that move, blind ticks, rejected samples; fault events and tokens;
    forged frames, commands and estimates with old numbers; some messages logged out of order."""
    fleet = sc.spec.fleet
    n = sc.n_followers
    out: list[tuple[str, int, bytes]] = []

    def put(key, log_ns, msg):
        out.append((key, log_ns, json.dumps(to_json_obj(msg) if not isinstance(msg, dict) else msg).encode()))

    ticks = [(k, k * DT if k < 80 else (k - 80) * DT, k * 10 * MS, k >= 40 and k < 50) for k in range(120)]
    ticks += [(first_seq + k, k * DT, 4_200 * MS + k * 10 * MS, False) for k in range(60)]
    for j, (seq, stamp, log_ns, paused) in enumerate(ticks):
        wall = 1000.0 + log_ns * 1e-9
        bodies = [wire.Body(id=b, kind=wire.ROBOT, x=0.5 * b + 0.01 * j, y=np.sin(0.05 * j + b), theta=0.1 * b,
                            valid=True, cmd_seq=seq - 1 if j % 7 else seq - 9) for b in range(n + 1) if (j + b) % 11]
        bodies += [wire.Body(id=o, kind=wire.OBSTACLE, x=float(p[0]), y=float(p[1]), theta=0.0, valid=True)
                   for o, p in zip(sc.obstacle_ids, sc.obstacle_positions)]
        put(wire.frame_key(fleet), log_ns, wire.MocapFrame(version=V, seq=seq, stamp=stamp, wall=wall, bodies=bodies,
                                                           dt=DT, paused=paused))
        for r in range(n + 1):
            if (j + r) % 5:
                put(wire.cmd_key(fleet, r), log_ns + 2 * MS, wire.Command(
                    version=V, sender=r, seq=seq, stamp=stamp, wall=wall, v=0.1 * r + 0.001 * j, w=-0.01 * j,
                    frame_wall=wall))
        for i in range(1, n + 1):
            if (j * i) % 4 != 1:
                put(wire.estimate_key(fleet, i), log_ns + 3 * MS, wire.Estimate(
                    version=V, sender=i, seq=seq, stamp=stamp + DT, wall=wall, x=0.02 * j, y=0.1 * i, theta=0.01 * j,
                    v=0.1, w=0.3, dx=0.1, dy=0.01 * i, dtheta=0.3))
            links = [wire.LinkHealth(peer=p, state=("fresh", "stale", "dropped", "missing")[(j // 9 + p + i) % 4],
                                     age=0.01) for p in sc.graph.neighbours(i) + ([0] if sc.graph.is_pinned(i) else [])]
            gains = [wire.BodyGain(id=b, gain=0.5 + 0.01 * (j % 13)) for b in sc.body_ids if b != i and (j + b) % 3 == 0]
            tel = wire.Telemetry(
                version=V, sender=i, seq=seq, stamp=stamp, wall=wall, ex=0, ey=0, x_e=0, y_e=0, th_e=0, grad_x=0,
                grad_y=0, gain_min=0.5 + 0.01 * (j % 13), gain_max=1.0, xi_x=0, xi_y=0, links=links,
                watchdog="no-pose" if 60 <= j < 64 and i == 2 else "ok", compute_ms=0, latency_ms=0,
                rejected=j // 30 + i, gains=gains)
            obj = to_json_obj(tel)
            if i == 3 and j % 2:
                del obj["gains"]  # (from before Telemetry.gains)
            put(wire.telemetry_key(fleet, i), log_ns + 4 * MS, obj)
    # forged: an old frame, an old command with another v, an old estimate; a command for a frame not yet out
    put(wire.frame_key(fleet), 300 * MS + 5 * MS, wire.MocapFrame(version=V, seq=3, stamp=0.03, wall=0.0, bodies=[], dt=DT))
    put(wire.cmd_key(fleet, 1), 305 * MS, wire.Command(version=V, sender=1, seq=29, stamp=0, wall=0, v=9.0, w=0,
                                                       frame_wall=0))
    put(wire.estimate_key(fleet, 2), 305 * MS, wire.Estimate(version=V, sender=2, seq=28, stamp=0.29, wall=0.0, x=-5,
                                                            y=0, theta=0, v=0, w=0, dx=0, dy=0, dtheta=0))
    put(wire.cmd_key(fleet, 2), 100 * MS, wire.Command(version=V, sender=2, seq=90, stamp=0, wall=0, v=7.0, w=0,
                                                       frame_wall=0))
    events = [(0, "drop_link", "start", 0.2, 2, 3), (0, "drop_link", "end", 0.5, 2, 3), (1, "kill", "start", 0.3, 3, -1),
              (1, "kill", "end", 0.6, 3, -1), (2, "blind", "start", 0.55, 2, -1), (2, "blind", "end", 0.7, 2, -1),
              (3, "garbage", "start", 0.1, -1, -1), (3, "garbage", "end", 0.2, -1, -1),
              (4, "drop_leader_link", "start", 0.65, -1, -1), (4, "drop_leader_link", "end", 0.75, -1, -1),
              (-1, "kill", "refused", 0.7, 9, -1)]
    for fault, kind, phase, stamp, robot, peer in events:
        put(wire.fault_event_key(fleet), int(stamp * 1e9), wire.FaultEvent(
            version=V, seq=0, stamp=stamp, wall=1000.0 + stamp, fault=fault, kind=kind, phase=phase, robot=robot,
            peer=peer, detail=""))
    alive = f"{wire.fleet_prefix(fleet)}/alive"
    for wall, name, up in [(1000.0, "3", True), (1000.312, "3", False), (1000.64, "3", True)]:
        put(alive, int(wall * 1e9), {"name": name, "alive": up})  # (logged at the recorder's wall clock)
    for j in range(10, len(out) - 40, 97):  # (the recorder's threads may log a message before the one ahead)
        out[j], out[j + 1] = out[j + 1], out[j]
    return out


def _same_run(a, b) -> None:
    for name in ("t", "poses", "cmd", "est", "gain_min", "gain_max", "gains"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.metrics == b.metrics


@pytest.mark.parametrize("first_seq", [0, 2**63 + 5], ids=["bridge-from-0", "seq-beyond-int64"])
def test_a_report_from_the_columns_is_the_report_from_the_objects(scenarios_dir, tmp_path, first_seq):
    path = tmp_path / "x.mcap"
    toml = (scenarios_dir / "paper-avoidance-faults.toml").read_text()
    sc = load_scenario(scenarios_dir / "paper-avoidance-faults.toml")
    _write(path, toml, _fleet_recording(sc, first_seq))
    rejected: dict = {}
    _, topics = load_recording(path, rejected)
    by_objects = run_from_topics(sc, topics, str(path))
    by_objects.metrics["rejected_messages"] = sum(rejected.values())
    run = run_from_recording(path)
    _same_run(run, by_objects)
    m = run.metrics
    assert m["rejected_messages"] == 4 and m["frames"] == 170 and len(m["faults"]) == 5
    assert np.isfinite(run.gains).any() and np.isfinite(run.est).any() and m["stale_command_ticks"] > 0
    assert run.cmd[29, 1, 0] != 9.0  # (forged)
    rows = {r["kind"]: r for r in m["faults"]}
    assert rows["drop_link"]["detect_s"] is not None and rows["blind"]["detect_s"] is not None
    assert rows["kill"]["liveliness_gone_ms"] == pytest.approx(12.0) and "rejected_total" in rows["garbage"]


def test_frames_recorded_before_they_had_a_dt_are_of_the_default_dt(scenarios_dir):
    """MocapFrame.dt came after the first recordings (a field with a default, 0.01 s): a report
    of such a recording read frames[1]["dt"] and stopped on a KeyError."""
    sc = load_scenario(scenarios_dir / "paper-formation.toml")
    frames = []
    for k in range(5):
        obj = to_json_obj(wire.MocapFrame(version=V, seq=k, stamp=k * 0.01, wall=k * 0.01, bodies=[
            wire.Body(id=b, kind=wire.ROBOT, x=float(b), y=0.0, theta=0.0, valid=True) for b in range(4)]))
        for name in ("dt", "paused", "hold"):
            del obj[name]
        frames.append((k, obj))
    m = run_from_topics(sc, {wire.frame_key(sc.spec.fleet): frames}).metrics
    assert m["dt_s"] == 0.01 and m["frames"] == 5
