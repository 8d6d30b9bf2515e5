"""A spoofed estimate (another robot's id in the payload) is dropped by the receiving Inbox.

The ACL decides who may put on a key; it cannot see inside payloads. A session allowed to put on
follower 2's estimate key (follower 2 itself, or a compromised follower 2) that claims to be
follower 1 is caught by the sender check of agents.wire.Inbox.
"""

from __future__ import annotations

import logging

from agents import wire


def _estimate(sender: int, seq: int) -> bytes:
    return wire.encode(wire.Estimate(version=wire.PROTOCOL_VERSION, sender=sender, seq=seq, stamp=0.01 * seq,
                                     wall=0.0, x=1.0, y=2.0, theta=0.1, v=0.5, w=0.0, dx=0.5, dy=0.0, dtheta=0.0))


def test_a_spoofed_sender_id_is_dropped(caplog):
    key = wire.estimate_key("default", 2)
    inbox = wire.Inbox(wire.Estimate, logging.getLogger("test.spoof"))
    with caplog.at_level(logging.WARNING, logger="test.spoof"):
        assert inbox.accept(key, _estimate(sender=1, seq=1), sender=2) is None
    assert inbox.rejected == {"spoofed": 1}
    assert "sender 1 on the key of robot 2" in caplog.text
    genuine = inbox.accept(key, _estimate(sender=2, seq=2), sender=2)  # the genuine one still passes
    assert genuine is not None and genuine.sender == 2
    assert inbox.accept(key, _estimate(sender=1, seq=3), sender=2) is None
    assert inbox.rejected == {"spoofed": 2}
