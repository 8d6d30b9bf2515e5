"""What a report holds of a recording: every message it keeps is a JSON object in memory
(mocap_sim.recording.load_recording), so its size per message decides whether a long recording
(a lab day) can be reported at all."""

from __future__ import annotations

import tracemalloc

import msgspec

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
