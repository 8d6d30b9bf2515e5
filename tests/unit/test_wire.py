"""The wire protocol: round trips, the Inbox's checks, and a fuzz test over every decoder."""

from __future__ import annotations

import logging
import math
import time

import msgspec
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents import wire

V = wire.PROTOCOL_VERSION
LOG = logging.getLogger("test.wire")


def est(**kw) -> wire.Estimate:
    base = dict(version=V, sender=2, seq=5, stamp=1.0, wall=time.time(), x=1.0, y=2.0, theta=0.5, v=0.3, w=0.1,
                dx=0.1, dy=0.0, dtheta=0.1)
    base.update(kw)
    return wire.Estimate(**base)


SAMPLES = [
    wire.MocapFrame(version=V, seq=3, stamp=0.03, wall=1.0, bodies=[wire.Body(id=1, kind=0, x=0.0, y=1.0, theta=0.2,
                                                                                valid=True, cmd_seq=2)]),
    wire.LeaderState(version=V, sender=0, seq=1, stamp=0.02, wall=1.0, x=0, y=0, theta=0, v=0.1, w=0.3, dx=0.1,
                     dy=0.0, dtheta=0.3),
    est(),
    wire.Command(version=V, sender=1, seq=4, stamp=0.04, wall=1.0, v=0.2, w=-0.1, frame_wall=0.9),
    wire.Telemetry(version=V, sender=1, seq=4, stamp=0.04, wall=1.0, ex=0, ey=0, x_e=0, y_e=0, th_e=0, grad_x=0,
                   grad_y=0, gain_min=1, gain_max=1, xi_x=-1, xi_y=0, links=[wire.LinkHealth(peer=2, state="fresh", age=0.01)],
                   watchdog="ok", compute_ms=0.1, latency_ms=0.5, rejected=0),
    wire.Telemetry(version=V, sender=1, seq=4, stamp=0.04, wall=1.0, ex=0, ey=0, x_e=0, y_e=0, th_e=0, grad_x=0,
                   grad_y=0, gain_min=0.5, gain_max=1, xi_x=-1, xi_y=0, links=[], watchdog="ok", compute_ms=0.1,
                   latency_ms=0.5, rejected=0, gains=[wire.BodyGain(id=101, gain=0.5)]),
    wire.SetLink(version=V, peer=2, up=False),
    wire.SetFormation(version=V, xi_x=-1.0, xi_y=0.5),
    wire.WorldControl(version=V, action="pause"),
    wire.BodyDropout(version=V, body=2, duration=3.0),
    wire.FaultRequest(version=V, kind="kill", robot=2, duration=1.0),
    wire.FaultEvent(version=V, seq=1, stamp=1.0, wall=1.0, fault=0, kind="kill", phase="start", robot=2),
]


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: type(m).__name__)
def test_round_trip_through_the_union(msg):
    decoded = msgspec.msgpack.Decoder(wire.Message).decode(wire.encode(msg))
    assert decoded == msg and wire.validate(decoded) is None


def test_keys_are_built_in_one_place():
    assert wire.estimate_key("lab", 3) == "formation/v1/lab/robot/3/estimate"
    assert wire.robot_of_key(wire.cmd_key("lab", 12)) == 12 and wire.robot_of_key("formation/v1/lab/x") is None
    with pytest.raises(ValueError):
        wire.fleet_prefix("bad/fleet")


@pytest.mark.parametrize("bad,reason", [
    (est(x=math.nan), "invalid"), (est(v=math.inf), "invalid"), (est(y=1e300), "invalid"),
    (est(version=V + 1), "invalid"), (est(sender=3), "spoofed"),
])
def test_inbox_rejects_and_counts(bad, reason):
    inbox = wire.Inbox(wire.Estimate, LOG)
    assert inbox.accept(wire.estimate_key("f", 2), wire.encode(bad), sender=2) is None
    assert inbox.rejected == {reason: 1}


def test_inbox_rejects_undecodable_and_wrong_types():
    inbox = wire.Inbox(wire.Estimate, LOG)
    for payload in (b"", b"\xc1"):
        assert inbox.accept("k", payload) is None
    for payload in (msgspec.msgpack.encode({"x": 1}), wire.encode(SAMPLES[3])):
        assert inbox.accept("k", payload) is None
    assert inbox.rejected == {"undecodable": 2, "invalid": 2}


def test_inbox_sequence_numbers(caplog, monkeypatch):
    clock = [1000.0]  # the inbox's clock, moved by hand: a stall of the test cannot look like silence
    monkeypatch.setattr(wire.time, "monotonic", lambda: clock[0])
    inbox = wire.Inbox(wire.Estimate, LOG, restart_after_s=0.2)
    key = wire.estimate_key("f", 2)
    assert inbox.accept(key, wire.encode(est(seq=10))) is not None
    with caplog.at_level(logging.WARNING):
        assert inbox.accept(key, wire.encode(est(seq=10))) is None  # replayed
        assert inbox.accept(key, wire.encode(est(seq=9))) is None  # old
    assert inbox.rejected == {"old-seq": 2}  # (one more below)
    assert sum("dropped a sample" in r.message for r in caplog.records) == 1  # logged once per source
    assert inbox.accept(wire.estimate_key("f", 3), wire.encode(est(seq=1, sender=3))) is not None  # another source
    clock[0] += 0.19
    assert inbox.accept(key, wire.encode(est(seq=1))) is None  # silent, but not long enough
    clock[0] += 0.25
    assert inbox.accept(key, wire.encode(est(seq=1))) is not None  # silent long enough: a restart
    inbox.forget(key)
    assert inbox.accept(key, wire.encode(est(seq=0))) is not None


# -- fuzz: nothing a peer can send makes a decoder raise, and what passes is sane ------------------

DECODERS = [wire.MocapFrame, wire.LeaderState, wire.Estimate, wire.Command, wire.Telemetry, wire.RobotControl,
            wire.MocapControl, wire.FaultRequest, wire.Message]

leaf = st.one_of(st.none(), st.booleans(), st.integers(-2**63, 2**63 - 1), st.floats(allow_nan=True, allow_infinity=True),
                 st.text(max_size=8), st.binary(max_size=8))
tree = st.recursive(leaf, lambda kids: st.lists(kids, max_size=8) | st.dictionaries(st.text(max_size=4), kids, max_size=4),
                    max_leaves=30)
tags = st.sampled_from(["frame", "leader", "estimate", "cmd", "telemetry", "set_link", "set_formation", "world",
                        "dropout", "fault", "fault_event", "bogus"])
tagged = st.builds(lambda t, rest: [t, *rest], tags, st.lists(leaf, max_size=22))


@settings(max_examples=600, deadline=None)
@given(st.sampled_from(DECODERS), st.one_of(st.binary(max_size=200), tree.map(msgspec.msgpack.encode),
                                            tagged.map(msgspec.msgpack.encode)))
def test_fuzz_every_decoder(kind, payload):
    inbox = wire.Inbox(kind, LOG)
    msg = inbox.accept("formation/v1/f/robot/1/estimate", payload, sender=1)
    if msg is None:
        assert inbox.total_rejected == 1
    else:
        assert wire.validate(msg) is None and getattr(msg, "version", V) == V


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(SAMPLES), st.integers(0, 200), st.integers(0, 255))
def test_fuzz_bit_flips_of_valid_messages(msg, pos, byte):
    data = bytearray(wire.encode(msg))
    data[pos % len(data)] = byte
    inbox = wire.Inbox(wire.Message, LOG, check_seq=False)
    out = inbox.accept("k", bytes(data))
    assert out is None or wire.validate(out) is None


def _home(msg) -> str:
    """The key each sample message belongs on."""
    f = "lab"
    return {wire.MocapFrame: wire.frame_key(f), wire.LeaderState: wire.leader_key(f),
            wire.Estimate: wire.estimate_key(f, getattr(msg, "sender", 0)),
            wire.Command: wire.cmd_key(f, getattr(msg, "sender", 0)),
            wire.Telemetry: wire.telemetry_key(f, getattr(msg, "sender", 0)),
            wire.SetLink: wire.ctl_robot_key(f, 3), wire.SetFormation: wire.ctl_robot_key(f, 3),
            wire.WorldControl: wire.ctl_mocap_key(f), wire.BodyDropout: wire.ctl_mocap_key(f),
            wire.FaultRequest: wire.ctl_launcher_key(f), wire.FaultEvent: wire.fault_event_key(f)}[type(msg)]


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: type(m).__name__)
def test_every_message_belongs_on_its_own_key_and_on_no_other(msg):
    assert wire.key_problem(_home(msg), msg) is None
    others = {_home(m) for m in SAMPLES if type(m) is not type(msg)} - {_home(msg)}
    # the control kinds that share a key (SetLink/SetFormation, WorldControl/BodyDropout) are fine there
    for key in others:
        assert wire.key_problem(key, msg) is not None, key


def test_a_recorder_inbox_drops_wrong_kinds_and_spoofed_senders():
    inbox = wire.Inbox(wire.Message, LOG, check_seq=False)
    tel = SAMPLES[4]  # follower 1's telemetry
    assert inbox.accept(wire.telemetry_key("lab", 1), wire.encode(tel), check_key=True) is not None
    assert inbox.accept(wire.telemetry_key("lab", 2), wire.encode(tel), check_key=True) is None  # robot 2's key
    assert inbox.accept(wire.frame_key("lab"), wire.encode(tel), check_key=True) is None
    assert inbox.accept("formation/v1/lab/unknown/key", wire.encode(tel), check_key=True) is None
    assert inbox.rejected["wrong-key"] == 3


def test_a_seq_from_the_future_is_dropped_and_not_remembered():
    inbox = wire.Inbox(wire.Command, LOG)
    key = wire.cmd_key("lab", 1)
    cmd = SAMPLES[3]  # seq 4
    forged = msgspec.structs.replace(cmd, seq=10_000)
    assert inbox.accept(key, wire.encode(forged), sender=1, seq_limit=10) is None
    assert inbox.rejected["future-seq"] == 1
    # the genuine command after it is still taken (the forged seq was not remembered)
    assert inbox.accept(key, wire.encode(cmd), sender=1, seq_limit=10) is not None


# -- what a sender can make a receiver remember is bounded -------------------------------------

def test_sizes_and_ids_beyond_the_wire_bounds_are_dropped():
    body = dict(kind=wire.ROBOT, x=0.0, y=0.0, theta=0.0, valid=True)
    inbox = wire.Inbox(wire.MocapFrame, LOG)
    key = wire.frame_key("f")

    def frame(seq, ids):
        return wire.encode(wire.MocapFrame(version=V, seq=seq, stamp=0.0, wall=0.0,
                                           bodies=[wire.Body(id=i, **body) for i in ids]))

    assert inbox.accept(key, frame(1, range(wire.MAX_BODIES))) is not None
    assert inbox.accept(key, frame(2, range(wire.MAX_BODIES + 1))) is None
    assert inbox.accept(key, frame(3, [wire.MAX_ID])) is not None
    assert inbox.accept(key, frame(4, [wire.MAX_ID + 1])) is None
    assert inbox.accept(key, frame(5, [-1])) is None
    assert inbox.rejected == {"invalid": 3}
    est_inbox = wire.Inbox(wire.Estimate, LOG)
    assert est_inbox.accept(wire.estimate_key("f", 2), wire.encode(est(sender=wire.MAX_ID + 1))) is None
    tel = SAMPLES[4]
    many = msgspec.structs.replace(tel, links=[wire.LinkHealth(peer=1, state="fresh", age=0.0)] * (wire.MAX_BODIES + 1))
    assert wire.Inbox(wire.Telemetry, LOG).accept(wire.telemetry_key("f", 1), wire.encode(many)) is None


def test_ids_in_keys_and_token_names_are_parsed_only_within_the_bounds():
    assert wire.robot_of_key(wire.estimate_key("f", wire.MAX_ID)) == wire.MAX_ID
    assert wire.robot_of_key(f"formation/v1/f/robot/{wire.MAX_ID + 1}/estimate") is None
    assert wire.robot_of_key("formation/v1/f/robot/" + "9" * 5000 + "/cmd") is None  # int() of it would raise
    assert [wire.robot_of_alive(n) for n in ("0", "12", "mocap", "²", "1" * 5000, "", "-1")] == \
        [0, 12, None, None, None, None, None]
    # only the key builders' spelling of an id: robot/01/cmd is no robot's key (the mocap took it as
    # robot 1's, a second source beside robot/1/cmd with a sequence of its own), alive/01 no robot's token
    assert [wire.robot_of_key(f"formation/v1/f/robot/{i}/cmd") for i in ("01", "00", "007", "0", "10", "100000")] == \
        [None, None, None, 0, 10, 100000]
    assert [wire.robot_of_alive(n) for n in ("01", "00", "0999999", "999999")] == [None, None, None, 999999]


def test_an_inbox_remembers_a_bounded_number_of_sources(caplog):
    inbox = wire.Inbox(wire.Estimate, LOG)
    live = wire.estimate_key("f", 1)
    assert inbox.accept(live, wire.encode(est(sender=1, seq=10))) is not None
    with caplog.at_level(logging.WARNING):
        for k in range(2 * inbox.MAX_SOURCES):
            key = f"garbage/{k}"
            inbox.accept(key, wire.encode(est(seq=5)))
            inbox.accept(key, wire.encode(est(seq=5)))  # a replay: rejected, logged while sources are few
            if k % 100 == 0:  # the live source keeps publishing, so it is never the least recent
                assert inbox.accept(live, wire.encode(est(sender=1, seq=11 + k))) is not None
    assert len(inbox._last_seq) <= inbox.MAX_SOURCES
    assert inbox.accept(live, wire.encode(est(sender=1, seq=11))) is None  # its seq is still known: a replay
    assert inbox.rejected["old-seq"] == 2 * inbox.MAX_SOURCES + 1
    named = [r for r in caplog.records if "dropped a sample" in r.message]
    assert len(named) == inbox.MAX_SOURCES
    assert sum("only counted" in r.message and "further sources" in r.message for r in caplog.records) == 1


def test_a_telemetry_without_per_body_gains_still_decodes():
    """`gains` came last, with a default: a sender that does not know it is still heard."""
    t = SAMPLES[4]
    old = msgspec.msgpack.encode([*msgspec.msgpack.decode(wire.encode(t))][:-1])  # the message without the field
    decoded = msgspec.msgpack.Decoder(wire.Message).decode(old)
    assert decoded == t and decoded.gains == []


def test_a_recordings_schemas_say_what_each_type_and_its_fields_are():
    """(From a user's trial: the meaning of a body's kind and cmd_seq, telemetry's ex/x_e, a fault
    event's -1 and detail were in agents/wire.py only.) Each recorded channel's JSON schema carries
    the type's docstring."""
    from deploy.record import struct_schema

    frame = struct_schema(wire.MocapFrame)
    body = frame["properties"]["bodies"]["items"]
    assert "0 robot, 1 obstacle" in body["description"] and "cmd_seq" in body["description"]
    assert "eq. (15)" in struct_schema(wire.Telemetry)["description"]
    assert "-1 for none" in struct_schema(wire.FaultEvent)["description"]
