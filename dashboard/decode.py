"""Decoding the dashboard's samples: wire bytes in, checked wire messages out (no zenoh, no viser)."""

from __future__ import annotations

import logging

from agents import wire

log = logging.getLogger("formation.dashboard")

class Decoder:
    """Decodes the latest sample of each key with one typed decoder per message kind.

    Sequence numbers are not checked (``check_seq=False``): per key the ring keeps zenoh's
    arrival order, and a restarted process starts its seq again, which a dashboard must show.
    Wrong versions, NaN/absurd numbers, spoofed senders and undecodable payloads are dropped and
    counted by the inboxes (logged once per key).
    """

    def __init__(self, fleet: str) -> None:
        self.prefix = wire.fleet_prefix(fleet) + "/"
        self.frames = wire.Inbox(wire.MocapFrame, log, check_seq=False)
        self.leader = wire.Inbox(wire.LeaderState, log, check_seq=False)
        self.robot = {
            "estimate": wire.Inbox(wire.Estimate, log, check_seq=False),
            "telemetry": wire.Inbox(wire.Telemetry, log, check_seq=False),
            "cmd": wire.Inbox(wire.Command, log, check_seq=False),
        }
        self.faults = wire.Inbox(wire.FaultEvent, log, check_seq=False)  # the launcher's fault events

    @property
    def rejected(self) -> int:
        return sum(i.total_rejected for i in (self.frames, self.leader, *self.robot.values(), self.faults))

    def decode_all(self, key: str, payloads) -> list:
        """The messages of every one of a key's samples that is not dropped, oldest first (a log,
        such as the fault events, where each counts, not only the newest)."""
        return [msg for msg in (self._decode_sample(key, p) for p in payloads) if msg is not None]

    def _decode_sample(self, key: str, payload):
        return self.decode(key, payload if isinstance(payload, bytes) else payload.to_bytes())

    def decode_newest(self, key: str, payloads):
        """The message of the newest of a key's samples (oldest first: bytes, or zenoh payloads)
        that is not dropped, or None. The ones after it are dropped and counted; older ones are not
        decoded (only the newest state is shown)."""
        return next((msg for msg in (self._decode_sample(key, p) for p in reversed(payloads)) if msg is not None), None)

    def decode(self, key: str, payload: bytes):
        """The message of one sample, or None (dropped, or not a stream the scene shows)."""
        if not key.startswith(self.prefix):
            return None
        rest = key[len(self.prefix):]
        if rest == wire.FRAME_TOPIC:
            return self.frames.accept(key, payload)
        if rest == wire.LEADER_TOPIC:
            return self.leader.accept(key, payload, sender=wire.LEADER_ID)
        if rest == wire.FAULT_EVENTS_TOPIC:
            return self.faults.accept(key, payload)
        robot = wire.robot_of_key(key)
        if robot is not None:
            return self.robot[key.rsplit("/", 1)[1]].accept(key, payload, sender=robot)
        return None  # ctl/** (operator commands) and anything else: not part of the scene
