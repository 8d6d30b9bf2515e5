"""A recorded message is checked as the wire's decoder checks a sample (mocap_sim.recording._checked).
Most go through their type's object form (one msgspec.convert of the JSON object), the others
through the array form the wire decodes (as_array): whichever way, the verdict is the same."""

from __future__ import annotations

import json

import msgspec
import pytest

from agents import wire
from deploy.record import to_json_obj
from mocap_sim import recording

V = wire.PROTOCOL_VERSION
FLEET = "default"

SAMPLES = [
    (wire.frame_key(FLEET), wire.MocapFrame(
        version=V, seq=3, stamp=0.03, wall=1.0, dt=0.02, paused=True, hold=1,
        bodies=[wire.Body(id=1, kind=0, x=0.0, y=1.0, theta=0.2, valid=True, cmd_seq=2),
                wire.Body(id=101, kind=1, x=0.5, y=0.0, theta=0.0, valid=False)])),
    (wire.leader_key(FLEET), wire.LeaderState(version=V, sender=0, seq=1, stamp=0.02, wall=1.0, x=0, y=0, theta=0,
                                              v=0.1, w=0.3, dx=0.1, dy=0.0, dtheta=0.3)),
    (wire.estimate_key(FLEET, 2), wire.Estimate(version=V, sender=2, seq=5, stamp=1.0, wall=2.0, x=1.0, y=2.0,
                                                theta=0.5, v=0.3, w=0.1, dx=0.1, dy=0.0, dtheta=0.1)),
    (wire.cmd_key(FLEET, 1), wire.Command(version=V, sender=1, seq=4, stamp=0.04, wall=1.0, v=0.2, w=-0.1,
                                          frame_wall=0.9)),
    (wire.telemetry_key(FLEET, 1), wire.Telemetry(
        version=V, sender=1, seq=4, stamp=0.04, wall=1.0, ex=0, ey=0, x_e=0, y_e=0, th_e=0, grad_x=0, grad_y=0,
        gain_min=0.5, gain_max=1, xi_x=-1, xi_y=0, watchdog="no-pose", compute_ms=0.1, latency_ms=0.5, rejected=3,
        links=[wire.LinkHealth(peer=0, state="fresh", age=0.01), wire.LinkHealth(peer=2, state="dropped", age=-1)],
        gains=[wire.BodyGain(id=101, gain=0.5), wire.BodyGain(id=2, gain=0.25)])),
    (wire.ctl_robot_key(FLEET, 1), wire.SetLink(version=V, peer=2, up=False)),
    (wire.ctl_robot_key(FLEET, 1), wire.SetFormation(version=V, xi_x=-1.0, xi_y=0.5)),
    (wire.ctl_mocap_key(FLEET), wire.WorldControl(version=V, action="release", hold=2)),
    (wire.ctl_mocap_key(FLEET), wire.BodyDropout(version=V, body=2, duration=3.0)),
    (wire.ctl_launcher_key(FLEET), wire.FaultRequest(version=V, kind="kill", robot=2, peer=-1, duration=1.0)),
    (wire.fault_event_key(FLEET), wire.FaultEvent(version=V, seq=1, stamp=1.0, wall=1.0, fault=0, kind="kill",
                                                  phase="start", robot=2, peer=-1, detail='{"a": 1}')),
]

# values a field (or a listed item's field) is set to: of every JSON type, in and out of range
VALUES = [None, "x", "fresh", "kill", "start", -1, 0, 1, 2, 3, 101, 2**63, 2**64 + 1, -2**70, 0.5, -0.5, 1e300,
          -1e300, 1e5, True, False, [], {}, [[1, 0, 0.0, 0.0, 0.0, True]], [{"id": 1}], [0, "fresh", 0.1]]
DELETE = object()


def _verdict_by_the_array_form(topic: str, data: bytes) -> bool:
    """Whether the message passes as the report checked every message before it had a fast path:
    its JSON object in the array form (as_array), converted to its wire type, then its key and
    version checked."""
    try:
        obj = msgspec.json.decode(data)
    except (ValueError, RecursionError):
        return False
    kinds = wire.key_types(topic)
    if kinds is None:
        return True
    if not isinstance(obj, dict):
        return False
    for cls in kinds:
        if obj.get("type") == cls.__struct_config__.tag:
            try:
                msg = msgspec.convert(recording.as_array(obj, cls), cls)
            except (msgspec.ValidationError, TypeError, KeyError):
                return False
            return wire.key_problem(topic, msg) is None and wire.validate(msg) is None
    return False


def _variants(obj: dict):
    """The object with one field (or one field of one listed item, or one item) changed or gone."""
    for name in obj:
        for value in [DELETE, *VALUES]:
            yield {k: v for k, v in obj.items() if k != name} if value is DELETE else {**obj, name: value}
        items = obj[name]
        if isinstance(items, list) and items and isinstance(items[0], dict):
            for j, item in enumerate(items):
                cls = {"bodies": wire.Body, "links": wire.LinkHealth, "gains": wire.BodyGain}[name]
                yield {**obj, name: [*items[:j], recording.as_array(item, cls), *items[j + 1:]]}  # as an array
                yield {**obj, name: [*items[:j], 7, *items[j + 1:]]}
                for field in item:
                    for value in [DELETE, *VALUES]:
                        changed = {k: v for k, v in item.items() if k != field} if value is DELETE else {**item, field: value}
                        yield {**obj, name: [*items[:j], changed, *items[j + 1:]]}
    yield {**obj, "extra": 1}
    for tag in ("frame", "leader", "estimate", "cmd", "telemetry", "fault_event", "nope", None, 3):
        yield {**obj, "type": tag}
    fields = [k for k in obj if k != "type"]
    for cut in range(len(fields)):  # a field missing in the middle: the array form ends there
        yield {k: v for k, v in obj.items() if k != fields[cut]} | {"extra_after": 1}


@pytest.mark.parametrize("topic,msg", SAMPLES, ids=lambda x: type(x).__name__ if isinstance(x, msgspec.Struct) else "")
def test_every_recorded_message_gets_the_verdict_of_the_array_form(topic, msg):
    obj = to_json_obj(msg)
    checked = 0
    problems: dict = {}  # one file's key checks, remembered across its messages
    for variant in [obj, *_variants(obj)]:
        data = json.dumps(variant).encode()
        for key in (topic, wire.estimate_key(FLEET, 1), wire.ctl_robot_key(FLEET, 2)):  # and on other keys
            expected = _verdict_by_the_array_form(key, data)
            got = recording._checked(key, data, problems)
            assert (got is not None) == expected, (key, variant)
            if expected:  # the message the array form reads, as it is or as the recorder writes it
                cls = type(msg)
                read = msgspec.convert(recording.as_array(variant, cls), cls)
                assert got in (variant, to_json_obj(read)), (key, variant)
                assert msgspec.convert(recording.as_array(got, cls), cls) == read
            checked += 1
    assert recording._checked(topic, json.dumps(obj).encode()) == obj
    assert checked > 100


def test_the_object_form_of_a_wire_type_is_that_type():
    """So wire.key_problem and wire.validate take it as the wire's own message."""
    for _, msg in SAMPLES:
        form, names = recording._object_form(type(msg))
        converted = msgspec.convert(to_json_obj(msg), form)
        assert isinstance(converted, type(msg)) and names == set(type(msg).__struct_fields__)
        assert msgspec.structs.asdict(converted).keys() == msgspec.structs.asdict(msg).keys()


def test_formation_record_without_a_scenario_warns_that_report_and_replay_will_refuse_the_file(
        tmp_path, monkeypatch, capsys, scenarios_dir):
    # it recorded without a word, and `formation report` then said "no scenario metadata"
    import deploy.record
    from deploy.cli import main

    monkeypatch.setattr(deploy.record, "run_client", lambda args, run: None)  # (no fleet: the lines before it)
    path = tmp_path / "x.mcap"
    assert main(["record", str(path), "--router", "tcp/127.0.0.1:9"]) == 0
    assert capsys.readouterr().err.splitlines() == [
        f"formation record: warning: no --scenario: {path} will hold no scenario, which `formation report` and "
        "`formation dashboard --replay` need (it still opens in Foxglove)"]
    assert main(["record", str(tmp_path / "y.mcap"), "--scenario", str(scenarios_dir / "paper-formation.toml"),
                 "--router", "tcp/127.0.0.1:9"]) == 0
    assert capsys.readouterr().err == ""
