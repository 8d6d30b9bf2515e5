"""Recordings damaged or written otherwise than by the recorder (found by a fuzzer of
`formation report`): each bad message is left out or read as the message it stands for, and the
report ends with its files, never a traceback or a hang."""

from __future__ import annotations

import json
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agents import wire
from deploy.record import to_json_obj
from mocap_sim import metrics

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "deploy" / "scenarios" / "paper-formation.toml"
FLEET = "default"
V = wire.PROTOCOL_VERSION


def _frame(k: int, **edit) -> dict:
    bodies = [wire.Body(id=i, kind=wire.ROBOT, x=float(i), y=0.0, theta=0.0, valid=True) for i in range(4)]
    obj = to_json_obj(wire.MocapFrame(version=V, seq=k, stamp=k * 0.01, wall=1000 + k * 0.01, bodies=bodies, dt=0.01))
    obj.update(edit)
    return obj


def _event(fault: int, kind: str, phase: str, stamp: float, robot: int = -1, detail: str = "") -> dict:
    return to_json_obj(wire.FaultEvent(version=V, seq=fault + 1, stamp=stamp, wall=1000 + stamp, fault=fault,
                                       kind=kind, phase=phase, robot=robot, detail=detail))


def _write(path: Path, messages: list[tuple[str, int, object]], compression=None) -> None:
    from mcap.writer import CompressionType, Writer

    with path.open("wb") as f:
        w = Writer(f, compression=compression or CompressionType.NONE)
        w.start()
        w.add_metadata("scenario", {"toml": SCENARIO.read_text()})
        schema = w.register_schema("x", "jsonschema", b"{}")
        channels: dict[str, int] = {}
        for topic, log_ns, obj in messages:
            if topic not in channels:
                channels[topic] = w.register_channel(topic, "json", schema)
            w.add_message(channels[topic], log_time=log_ns, publish_time=log_ns,
                          data=obj if isinstance(obj, bytes) else json.dumps(obj).encode())
        w.finish()


def _report(path: Path, tmp_path: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "deploy.cli", "report", str(path), "--out", str(tmp_path / "out"),
                           "--no-figures"], capture_output=True, text=True, timeout=120, cwd=ROOT)


def test_messages_of_every_odd_shape_leave_a_report(tmp_path):
    frame_key, events = wire.frame_key(FLEET), wire.fault_event_key(FLEET)
    alive = f"{wire.fleet_prefix(FLEET)}/alive"
    messages = []
    for k in range(200):
        edit = {}
        if k == 5:  # bodies in the array form the wire decodes (FrameStream read them as objects)
            edit["bodies"] = [[b["id"], b["kind"], b["x"], b["y"], b["theta"], b["valid"], b["cmd_seq"]]
                              for b in _frame(k)["bodies"]]
        messages.append((frame_key, 10**9 + k * 10**7, _frame(k, **edit)))
    tel = to_json_obj(wire.Telemetry(version=V, sender=1, seq=50, stamp=0.5, wall=1000.5, ex=0, ey=0, x_e=0, y_e=0,
                                     th_e=0, grad_x=0, grad_y=0, gain_min=1, gain_max=1, xi_x=-1, xi_y=0, links=[],
                                     watchdog="ok", compute_ms=0.1, latency_ms=0.5, rejected=0))
    del tel["gains"]
    tel["boot"] = "abc"  # (after a missing field: never checked, and read: a TypeError)
    messages += [
        (wire.telemetry_key(FLEET, 1), 10**9 + 50 * 10**7, tel),
        (events, 10**9 + 20 * 10**7, _event(0, "kill", "start", 0.2, robot=77)),  # no such follower (an IndexError)
        (events, 10**9 + 30 * 10**7, _event(1, "restart_router", "start", 0.3,
                                            detail=json.dumps({"killed_wall": "x", "up_wall": "y"}))),
        (events, 10**9 + 40 * 10**7, _event(1, "restart_router", "end", 0.4,
                                            detail=json.dumps({"up_wall": "x", "all_back_wall": [1]}))),
        (events, 10**9 + 41 * 10**7, _event(2, "lossy_link", "start", 0.41, robot=1, detail='{"loss": NaN}')),
        (alive, 10**9 + 35 * 10**7, [1]),  # the liveliness log: anything but {"name", "alive"} (a TypeError)
        (alive, 10**9 + 36 * 10**7, {"alive": False}),
        (alive, 10**9 + 37 * 10**7, {"name": "1", "alive": False}),
    ]
    path = tmp_path / "odd.mcap"
    _write(path, messages)
    r = _report(path, tmp_path)
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert m["frames"] == 200
    rows = {row["fault"]: row for row in m["faults"]}
    assert rows[0]["robot"] == 77 and rows[0]["detect_s"] is None
    assert "router_down_s" not in rows[1] and "loss" not in rows[2]


def test_a_frame_stamped_far_ahead_ends_in_a_report_of_bounded_size(tmp_path):
    """A last frame stamped 1e12 s (valid on the wire): E_at had a mark every 10 s up to it, 10^11
    of them; the report never ended and took gigabytes."""
    frame_key = wire.frame_key(FLEET)
    messages = [(frame_key, 10**9 + k * 10**7, _frame(k, **({"stamp": 1e12} if k == 199 else {}))) for k in range(200)]
    path = tmp_path / "far.mcap"
    _write(path, messages)
    r = _report(path, tmp_path)
    assert r.returncode == 0, r.stderr
    assert len(json.loads((tmp_path / "out" / "metrics.json").read_text())["E_at"]) <= 3
    # a run of frames every tick gives the marks it did
    t = np.arange(0, 130.001, 0.01)
    assert list(metrics.value_at(t, t)) == [f"{x:g}" for x in metrics.e_at_times(float(t[-1]))]


def test_a_compressed_chunk_that_does_not_decompress_is_one_line(tmp_path):
    """zstandard's and lz4's own errors came out of `formation report` (and the replay) as tracebacks."""
    from mcap.writer import CompressionType

    path = tmp_path / "zstd.mcap"
    _write(path, [(wire.frame_key(FLEET), 10**9 + k * 10**7, _frame(k)) for k in range(50)], CompressionType.ZSTD)
    data = bytearray(path.read_bytes())
    i = 8
    while data[i] != 0x06:  # the first chunk record
        i += 9 + struct.unpack_from("<Q", data, i + 1)[0]
    j = data.index(b"zstd", i) + 4 + 8  # its compressed records, after the compression's name and their length
    data[j:j + 4] = b"\0\0\0\0"  # the zstd frame's magic number
    path.write_bytes(bytes(data))
    r = _report(path, tmp_path)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.startswith(f"formation report: error: {path}: not a readable MCAP file (a chunk does not "
                               "decompress: "), r.stderr


def test_a_graph_names_no_follower_it_lacks():
    """(0 and -1 read the last followers' rows; 77 raised an IndexError)"""
    from deploy.scenario import load_scenario

    graph = load_scenario(SCENARIO).graph
    assert graph.neighbours(2) == [1, 3] and graph.is_pinned(1)
    for bad in (0, -1, 4, 2**70):
        with pytest.raises(ValueError, match=f"no follower {bad} in a graph of 3"):
            graph.neighbours(bad)
