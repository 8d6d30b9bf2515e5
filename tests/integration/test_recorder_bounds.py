"""The recorder's loop (Recorder.run) on a real router opened in this process: a flood of valid
samples on ever new keys stops growing the file's channel table at its bound, is counted in the
file's metadata, and the fleet's own keys are still recorded."""

from __future__ import annotations

import threading
import time

import pytest
import zenoh
from mcap.reader import make_reader

from agents import wire
from agents.transport import StopFlag, open_client, router_config
from deploy import record
from tests.support import free_port, wait_until

V = wire.PROTOCOL_VERSION


@pytest.fixture
def endpoint():
    ep = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(router_config([ep], adminspace=False)):
        yield ep


def _command(sender: int, seq: int) -> bytes:
    return wire.encode(wire.Command(version=V, sender=sender, seq=seq, stamp=0.0, wall=time.time(), v=0.0, w=0.0,
                                    frame_wall=0.0))


def test_new_keys_beyond_the_channel_bound_are_counted_not_recorded(endpoint, tmp_path, monkeypatch):
    monkeypatch.setattr(record, "CHANNELS_MAX", 8)
    path = tmp_path / "run.mcap"
    rec = record.Recorder(path, "bounds")
    stop = StopFlag(install=False)

    def go():
        with open_client([endpoint]) as s:
            rec.run(s, stop)

    thread = threading.Thread(target=go, daemon=True)
    thread.start()
    try:
        with open_client([endpoint]) as s:
            own = s.declare_publisher(wire.cmd_key("bounds", 1))
            assert wait_until(lambda: own.matching_status.matching, timeout=10)  # the recorder subscribed
            own.put(_command(1, 0))
            for robot in range(100, 130):  # 30 made-up robots, one valid command each
                s.put(wire.cmd_key("bounds", robot), _command(robot, 0))
            assert wait_until(lambda: rec.count + rec.unrecorded >= 31, timeout=10)
            own.put(_command(1, 1))  # a key the file already has: still recorded
            assert wait_until(lambda: rec.count + rec.unrecorded >= 32, timeout=10)
            own.undeclare()
    finally:
        stop.set()
        thread.join(timeout=30)
    assert not thread.is_alive()
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = [c.topic for c in summary.channels.values()]
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert len(topics) <= 8
    assert wire.cmd_key("bounds", 1) in topics
    assert rec.unrecorded == 31 - len([t for t in topics if "/robot/" in t]) > 0  # one sample per key
    assert meta["recorder"]["unrecorded"] == str(rec.unrecorded)
    own_msgs = summary.statistics.channel_message_counts[
        next(cid for cid, c in summary.channels.items() if c.topic == wire.cmd_key("bounds", 1))]
    assert own_msgs == 2
