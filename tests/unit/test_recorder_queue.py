"""The recorder's queue between zenoh's callbacks and its writer, without a router."""

from __future__ import annotations

from types import SimpleNamespace

from deploy import record


def test_the_recorders_queue_is_bounded_in_bytes_too(tmp_path, monkeypatch):
    """The queue held up to QUEUE_MAX samples whatever their size: a follower may put valid
    telemetry of 32 KB on its own key faster than the writer writes it (3000 a second grew a
    recorder by 87 MB a second, towards 6.4 GB). Payloads beyond QUEUE_BYTES_MAX waiting are
    dropped and counted (the file's `recorder` metadata), and taken again once the writer has
    caught up."""
    monkeypatch.setattr(record, "QUEUE_BYTES_MAX", 1_000_000, raising=False)
    rec = record.Recorder(tmp_path / "x.mcap", "f")
    big = b"\x00" * 32_000

    def sample(payload):
        return SimpleNamespace(key_expr="formation/v1/f/robot/1/telemetry", payload=SimpleNamespace(to_bytes=lambda: payload))
    for _ in range(100):
        rec.on_sample(sample(big))
    assert rec.queue.qsize() == 31 and rec.dropped == 69 and rec.queued_bytes == 31 * 32_000
    rec.on_alive(SimpleNamespace(key_expr="formation/v1/f/alive/1", kind=None))  # no payload bytes: taken
    assert rec.queue.qsize() == 32
    for _ in range(10):
        rec._dequeue(timeout=0.1)
    rec.on_sample(sample(big))  # room again
    assert rec.queue.qsize() == 23 and rec.dropped == 69 and rec.queued_bytes == 22 * 32_000
