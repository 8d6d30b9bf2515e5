"""`formation record FILE.mcap`: every message of a fleet into an MCAP file.

One channel per key expression, messages as JSON with a JSON schema per message type, so a run
opens in Foxglove Studio; liveliness changes go on the channel ``<prefix>/alive`` as
``{"name", "alive"}``. The scenario file is stored as metadata ``scenario`` (key ``toml``), which
`formation report` uses to rebuild the run's metrics.
"""

from __future__ import annotations

import argparse
import inspect
import json
import logging
import queue
import sys
import threading
import time
import typing
from collections.abc import Callable
from pathlib import Path

import msgspec
import zenoh
from mcap.writer import Writer

from agents import wire
from agents.transport import StopFlag, add_zenoh_args, check_role, run_client
from deploy.argtypes import check_new_recording, fleet_name

log = logging.getLogger("formation.record")

ALIVE_TOPIC = "alive"
DRAIN_S = 20.0  # after SIGTERM, seconds allowed to write the backlog before finishing the file
QUEUE_MAX = 200_000  # samples waiting to be written (about 13 s of a 50-robot fleet at 100 Hz)
# bytes of payload waiting, at most: 200k samples of the fleet's own (mostly < 1 KB) take ~120 MB,
# but a follower may put valid telemetry of 32 KB on its own key as fast as it likes, faster than
# the writer writes it (measured: 3000 a second grew the recorder by 87 MB a second, up to 6.4 GB
# at QUEUE_MAX)
QUEUE_BYTES_MAX = 256 * 1024 * 1024
# channels (keys) a file gets at most: every key of the largest fleet the wire allows, and a flood
# of made-up keys cannot grow the file's channel table (nor the recorder's memory) without bound
CHANNELS_MAX = wire.Inbox.MAX_SOURCES + 64


def to_json_obj(msg: msgspec.Struct) -> dict:
    """A message as a JSON object: {"type": tag, field: value, ...}, nested structs as objects."""
    out: dict = {}
    tag = type(msg).__struct_config__.tag
    if tag is not None:
        out["type"] = tag
    for name in msg.__struct_fields__:
        value = getattr(msg, name)
        if isinstance(value, list):
            value = [to_json_obj(v) if isinstance(v, msgspec.Struct) else v for v in value]
        out[name] = value
    return out


def _type_schema(tp) -> dict:
    origin = typing.get_origin(tp)
    if tp is float:
        return {"type": "number"}
    if tp is bool:
        return {"type": "boolean"}
    if tp is int:
        return {"type": "integer"}
    if tp is str:
        return {"type": "string"}
    if origin is typing.Literal:
        return {"type": "string", "enum": list(typing.get_args(tp))}
    if origin is list:
        return {"type": "array", "items": _type_schema(typing.get_args(tp)[0])}
    if isinstance(tp, type) and issubclass(tp, msgspec.Struct):
        return struct_schema(tp)
    return {}


def struct_schema(cls: type[msgspec.Struct]) -> dict:
    """JSON schema (object form) of a wire message, as :func:`to_json_obj` writes it."""
    hints = typing.get_type_hints(cls)
    props = {name: _type_schema(hints[name]) for name in cls.__struct_fields__}
    tag = cls.__struct_config__.tag
    if tag is not None:
        props = {"type": {"type": "string", "const": tag}, **props}
    schema = {"title": cls.__name__, "type": "object", "properties": props}
    if cls.__doc__:  # (what the type is, as agents/wire.py says it: Foxglove and a reader's script show it)
        schema["description"] = inspect.cleandoc(cls.__doc__)
    return schema


class Recorder:
    def __init__(self, path: str | Path, fleet: str, scenario_text: str | None = None) -> None:
        self.path = Path(path)
        self.fleet = fleet
        self.scenario_text = scenario_text
        # bounded: a writer that cannot keep up loses samples (counted) instead of memory
        self.queue: queue.Queue = queue.Queue(maxsize=QUEUE_MAX)
        self.dropped = 0
        self.queued_bytes = 0  # payload bytes in the queue
        self._bytes_lock = threading.Lock()
        self.unrecorded = 0  # valid samples on keys beyond CHANNELS_MAX, left out
        self.inbox = wire.Inbox(wire.Message, log, check_seq=False)
        self.prefix = wire.fleet_prefix(fleet)
        self.count = 0

    def _enqueue(self, item) -> None:
        size = len(item[2]) if isinstance(item[2], bytes) else 0
        with self._bytes_lock:
            full = self.queued_bytes + size > QUEUE_BYTES_MAX
            if not full:
                try:
                    self.queue.put_nowait(item)
                    self.queued_bytes += size
                except queue.Full:
                    full = True
            if full:
                self.dropped += 1
            first = full and self.dropped == 1  # (read under the lock: two zenoh threads may drop at once)
        if first:
            log.warning("recorder queue full (%d samples or %d MiB): dropping samples until the writer catches up",
                        QUEUE_MAX, QUEUE_BYTES_MAX >> 20)

    def _dequeue(self, timeout: float):
        item = self.queue.get(timeout=timeout)
        if isinstance(item[2], bytes):
            with self._bytes_lock:
                self.queued_bytes -= len(item[2])
        return item

    def on_sample(self, sample: zenoh.Sample) -> None:
        self._enqueue((time.time_ns(), str(sample.key_expr), sample.payload.to_bytes()))

    def on_alive(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr)[len(wire.alive_prefix(self.fleet)):]
        self._enqueue((time.time_ns(), None, {"name": name, "alive": sample.kind == zenoh.SampleKind.PUT}))

    def run(self, session: zenoh.Session, stop: StopFlag) -> None:
        subs = [session.declare_subscriber(wire.all_key(self.fleet), self.on_sample),
                session.liveliness().declare_subscriber(wire.alive_prefix(self.fleet) + "**", self.on_alive,
                                                        history=True)]
        token = session.liveliness().declare_token(wire.alive_key(self.fleet, "recorder"))
        with self.path.open("wb") as f:
            writer = Writer(f)
            writer.start(profile="", library="formation")
            schemas: dict[str, int] = {}
            channels: dict[str, int] = {}

            def channel(topic: str, cls_name: str, schema_of: Callable[[], dict]) -> int:
                """The topic's channel id, registered (with its type's schema) on first use: a
                schema costs ~0.6 ms to build, so it is built once per type, never per message."""
                cid = channels.get(topic)
                if cid is not None:
                    return cid
                if cls_name not in schemas:
                    schemas[cls_name] = writer.register_schema(
                        name=cls_name, encoding="jsonschema", data=json.dumps(schema_of()).encode())
                cid = channels[topic] = writer.register_channel(topic=topic, message_encoding="json",
                                                                schema_id=schemas[cls_name])
                return cid

            if self.scenario_text is not None:
                writer.add_metadata(name="scenario", data={"toml": self.scenario_text, "fleet": self.fleet})
            f.flush()  # the file shows its header once the recorder listens (scripts can wait for it)
            print(f"record: recording fleet {self.fleet!r} to {self.path} (Ctrl-C or SIGTERM to finish the file)",
                  flush=True)
            alive_schema = {"title": "Alive", "type": "object",
                            "properties": {"name": {"type": "string"}, "alive": {"type": "boolean"}}}
            drain_until = None
            try:
                while True:
                    if stop and drain_until is None:
                        # stop listening, then write what is queued (bounded), then finish the file
                        for s in subs:
                            s.undeclare()
                        subs = []
                        drain_until = time.monotonic() + DRAIN_S
                    if drain_until is not None and time.monotonic() > drain_until:
                        log.warning("stopped with %d samples unwritten", self.queue.qsize())
                        break
                    try:
                        log_ns, key, payload = self._dequeue(timeout=0.1)
                    except queue.Empty:
                        if stop:
                            break
                        continue
                    if key is None:
                        cid = channel(f"{self.prefix}/{ALIVE_TOPIC}", "Alive", lambda: alive_schema)
                        writer.add_message(channel_id=cid, log_time=log_ns, publish_time=log_ns,
                                           data=json.dumps(payload).encode())
                        continue
                    msg = self.inbox.accept(key, payload, check_key=True)
                    if msg is None:
                        continue
                    cls = type(msg)
                    if key not in channels and len(channels) >= CHANNELS_MAX:
                        self.unrecorded += 1
                        if self.unrecorded == 1:
                            log.warning("the recording has %d channels, its most: %s and any further new key "
                                        "are left out", CHANNELS_MAX, key)
                        continue
                    cid = channel(key, cls.__name__, lambda: struct_schema(cls))
                    wall = getattr(msg, "wall", None)
                    pub_ns = int(wall * 1e9) if wall is not None else log_ns
                    writer.add_message(channel_id=cid, log_time=log_ns, publish_time=pub_ns,
                                       data=msgspec.json.encode(to_json_obj(msg)))
                    self.count += 1
            finally:
                token.undeclare()
                for s in subs:
                    s.undeclare()
                writer.add_metadata(name="recorder", data={"messages": str(self.count),
                                                           "rejected": str(self.inbox.total_rejected),
                                                           "dropped": str(self.dropped),
                                                           "unrecorded": str(self.unrecorded)})
                writer.finish()
        print(f"record: {self.count} messages to {self.path}; left out: {self.inbox.total_rejected} rejected, "
              f"{self.dropped} dropped (queue full), {self.unrecorded} on keys past its limit of {CHANNELS_MAX} channels",
              file=sys.stderr, flush=True)


def add_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="output .mcap file")
    p.add_argument("--fleet", type=fleet_name, default="default", help="fleet name (default: default)")
    p.add_argument("--scenario", help="scenario TOML to store in the recording (for `formation report`)")
    add_zenoh_args(p)


def main(args: argparse.Namespace) -> int:
    from deploy.scenario import load_scenario

    text = None
    fleet = args.fleet
    if args.scenario:
        scenario = load_scenario(args.scenario)  # a bad or missing file: one line (ScenarioError)
        text = scenario.text  # (read once: a pipe has nothing left for a second read)
        if args.fleet == "default":
            fleet = scenario.spec.fleet
    check_new_recording(args.file, args.file)
    check_role(args.credentials, "recorder", "the router lets the recorder's credentials receive everything", ("admin",))
    if text is None:  # (it recorded without a word, and the report and the replay then refused the file)
        print(f"formation record: warning: no --scenario: {args.file} will hold no scenario, which `formation report` "
              "and `formation dashboard --replay` need (it still opens in Foxglove)", file=sys.stderr)
    rec = Recorder(args.file, fleet, text)
    run_client(args, rec.run)
    return 0
