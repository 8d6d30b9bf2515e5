"""Which samples a lossy link loses (a lossy_link or lossy_leader_link fault).

One pure function, used by the follower process (agents.follower) and by the in-process
simulator (mocap_sim.simfaults), so that both lose the same samples.
"""

from __future__ import annotations

import hashlib
import struct


def sample_lost(loss: float, seed: int, receiver: int, peer: int, stamp: float) -> bool:
    """Whether follower ``receiver`` loses the sample stamped ``stamp`` of its link from ``peer``
    (0: the leader) at loss rate ``loss``: a hash of (seed, receiver, peer, stamp) below ``loss``,
    so each sample is lost with probability ``loss``, independently of the others and of when it
    arrives. The stamp is simulated time (a sample's seq would count the paused frames of a
    lockstep world's holds, whose number is the machine's)."""
    digest = hashlib.blake2b(struct.pack("<3qd", seed, receiver, peer, stamp), digest_size=8).digest()
    return int.from_bytes(digest, "little") < loss * 2.0 ** 64
