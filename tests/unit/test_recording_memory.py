"""What is held of a recording: load_recording keeps every message as its JSON object, a report
(run_from_recording) a few numbers a message; the size per message decides whether a long
recording (a lab day) can be reported at all."""

from __future__ import annotations

import tracemalloc

import msgspec
import numpy as np

from agents import wire
from deploy.record import to_json_obj

V = wire.PROTOCOL_VERSION
N = 3000


def _telemetry_recording(path, scenario_toml: str) -> None:
    """A recording of N telemetry messages of follower 1, as the recorder writes them."""
    from mcap.writer import Writer

    key = wire.telemetry_key("default", 1)
    with path.open("wb") as f:
        w = Writer(f)
        w.start()
        w.add_metadata("scenario", {"toml": scenario_toml})
        cid = w.register_channel(key, "json", w.register_schema("telemetry", "jsonschema", b"{}"))
        for k in range(N):
            msg = wire.Telemetry(
                version=V, sender=1, seq=k, stamp=k * 0.02, wall=1e9 + k * 0.02, ex=0.01 * k, ey=0.1, x_e=0.02,
                y_e=0.1, th_e=0.03, grad_x=0.0, grad_y=0.0, gain_min=1.0, gain_max=1.0, xi_x=-1.0, xi_y=-0.5,
                links=[wire.LinkHealth(peer=p, state="fresh", age=0.001 * k) for p in (0, 2, 3)],
                watchdog="ok", compute_ms=0.5, latency_ms=1.7, rejected=0)
            w.add_message(cid, log_time=k, data=msgspec.json.encode(to_json_obj(msg)), publish_time=k)
        w.finish()


def test_a_loaded_telemetry_message_holds_no_copy_of_its_field_names(scenarios_dir, tmp_path):
    """json.loads gave every message its own copy of each of its 25 keys (3.6 KB a telemetry
    message; a 3.5-minute recording of a 6-follower fleet took 450 MiB to load, and a 25-minute
    one 2.9 GB to report); the shared keys of one reused decoder leave 2.3 KB (2.0 GB)."""
    from mocap_sim.recording import load_recording

    path = tmp_path / "t.mcap"
    _telemetry_recording(path, (scenarios_dir / "paper-formation.toml").read_text())
    tracemalloc.start()
    try:
        base, _ = tracemalloc.get_traced_memory()
        _, topics = load_recording(path)
        held, _ = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    items = topics[wire.telemetry_key("default", 1)]
    assert len(items) == N and items[-1][1]["links"][2] == {"peer": 3, "state": "fresh", "age": 0.001 * (N - 1)}
    per_message = (held - base) / N
    assert per_message < 2800, f"{per_message:.0f} bytes held per telemetry message"


def test_loading_a_recording_makes_no_garbage_collection_pass(scenarios_dir, tmp_path):
    """Its messages make no reference cycles: a collector's pass over them finds nothing, and the
    passes took 18 s of the 64 of loading and rebuilding a 25-minute recording. The collector is on
    again after."""
    import gc

    from mocap_sim.recording import load_recording

    path = tmp_path / "t.mcap"
    _telemetry_recording(path, (scenarios_dir / "paper-formation.toml").read_text())
    passes = []

    def count(phase, info):
        if phase == "start":
            passes.append(info["generation"])

    gc.collect()
    gc.callbacks.append(count)
    try:
        load_recording(path)
    finally:
        gc.callbacks.remove(count)
    # (the one pass the collector may start as it is on again, counting what the load made, comes after)
    assert len(passes) <= 1 and gc.isenabled(), f"{len(passes)} collector passes while loading"


def _fleet_recording(path, scenario_toml: str, ticks: int) -> int:
    """A recording of a 3-follower fleet at 100 Hz as the recorder writes it: per tick a frame,
    4 commands, 3 estimates and 3 telemetry messages. Returns the number of messages."""
    from mcap.writer import Writer

    fleet = "default"
    count = 0
    with path.open("wb") as f:
        w = Writer(f)
        w.start()
        w.add_metadata("scenario", {"toml": scenario_toml})
        schema = w.register_schema("x", "jsonschema", b"{}")
        channels: dict[str, int] = {}

        def put(key, log_ns, msg):
            nonlocal count
            if key not in channels:
                channels[key] = w.register_channel(key, "json", schema)
            w.add_message(channels[key], log_time=log_ns, data=msgspec.json.encode(to_json_obj(msg)),
                          publish_time=log_ns)
            count += 1

        for k in range(ticks):
            stamp, wall, log_ns = k * 0.01, 1e9 + k * 0.01, 10_000_000 * k
            bodies = [wire.Body(id=b, kind=wire.ROBOT, x=0.1 * b + 0.001 * k, y=0.2, theta=0.3, valid=True,
                                cmd_seq=k - 1) for b in range(4)]
            put(wire.frame_key(fleet), log_ns, wire.MocapFrame(version=V, seq=k, stamp=stamp, wall=wall, bodies=bodies))
            for r in range(4):
                put(wire.cmd_key(fleet, r), log_ns + 1, wire.Command(version=V, sender=r, seq=k, stamp=stamp, wall=wall,
                                                                     v=0.1 + 1e-5 * k, w=0.05, frame_wall=wall))
            for i in range(1, 4):
                put(wire.estimate_key(fleet, i), log_ns + 2, wire.Estimate(
                    version=V, sender=i, seq=k, stamp=stamp + 0.01, wall=wall, x=0.001 * k, y=0.1, theta=0.2, v=0.1,
                    w=0.05, dx=0.1, dy=0.0, dtheta=0.05))
                put(wire.telemetry_key(fleet, i), log_ns + 3, wire.Telemetry(
                    version=V, sender=i, seq=k, stamp=stamp, wall=wall, ex=0.01 * k, ey=0.1, x_e=0.02, y_e=0.1,
                    th_e=0.03, grad_x=0.0, grad_y=0.0, gain_min=1.0, gain_max=1.0, xi_x=-1.0, xi_y=-0.5,
                    links=[wire.LinkHealth(peer=p, state="fresh", age=0.001 * k) for p in (0, 2, 3)],
                    watchdog="ok", compute_ms=0.5, latency_ms=1.7, rejected=0))
        w.finish()
    return count


def test_a_report_keeps_a_few_numbers_a_message_not_its_object(scenarios_dir, tmp_path):
    """A report held every message as its JSON object (2.3 KB a telemetry message): 2.0 GB for a
    25-minute recording of a 6-follower fleet at 50 Hz. It reads each message into columns
    (mocap_sim.streams) as it goes: at its peak (the run's own arrays included) it held 1.5 KB a
    message of this recording before, 0.3 KB since."""
    from mocap_sim.recording import run_from_recording

    path = tmp_path / "fleet.mcap"
    messages = _fleet_recording(path, (scenarios_dir / "paper-formation.toml").read_text(), 2000)
    tracemalloc.start()
    try:
        run = run_from_recording(path)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert run.metrics["frames"] == 2000 and np.isfinite(run.est[1:]).all() and np.isfinite(run.cmd).all()
    per_message = peak / messages
    assert per_message < 700, f"{per_message:.0f} bytes a message at the peak"
