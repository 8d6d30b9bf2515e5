"""The ACL generated from the graph, against a real router and real sessions of each role.

paper-formation's graph is a chain: leader -> 1, 1-2, 2-3. Every negative check runs while a
positive control on the same router shows that the traffic it needs does flow.
"""

from __future__ import annotations

from contextlib import ExitStack

import pytest

from agents import wire
from agents.transport import open_client

from .harness import Collector, pump, router_subscriptions, wait_until


@pytest.fixture
def sessions(security, router):
    """sessions(role, ...) opens one session per role, all closed at the end of the test."""
    with ExitStack() as stack:
        def open_roles(*roles):
            return [stack.enter_context(open_client(security.endpoints, security.credentials_for(r), timeout_ms=3000))
                    for r in roles]
        yield open_roles


def test_follower_3_reads_nothing_of_follower_1_even_with_wildcards(security, router, sessions, scenario):
    fleet = scenario.spec.fleet
    f1, f2, f3, f3_legit, admin = sessions("follower-1", "follower-2", "follower-3", "follower-3", "admin")
    spy = Collector()
    spy_subs = [f3.declare_subscriber(key, spy) for key in (
        f"{wire.fleet_prefix(fleet)}/robot/*/estimate", "**", wire.all_key(fleet), wire.estimate_key(fleet, 1))]
    from_1 = Collector()  # follower 2 is 1's neighbour: the positive control
    sub_2 = f2.declare_subscriber(wire.estimate_key(fleet, 1), from_1)
    from_2 = Collector()  # follower 3's credentials do work for its own neighbour
    sub_3 = f3_legit.declare_subscriber(wire.estimate_key(fleet, 2), from_2)
    pub_1 = f1.declare_publisher(wire.estimate_key(fleet, 1))
    pub_2 = f2.declare_publisher(wire.estimate_key(fleet, 2))

    pump([lambda: pub_1.put(b"estimate-of-1"), lambda: pub_2.put(b"estimate-of-2")],
         until=lambda: from_1.count() >= 20 and from_2.count() >= 20)

    assert spy.items == []
    assert from_1.keys() == {wire.estimate_key(fleet, 1)}
    # at the router: follower 3 holds no subscription but its neighbour's, follower 2 holds 1's
    subs = router_subscriptions(admin, router.zid)
    f3_keys = {k for k, zids in subs.items() if str(f3.zid()) in zids}
    assert f3_keys == set()
    assert {k for k, zids in subs.items() if str(f3_legit.zid()) in zids} == {wire.estimate_key(fleet, 2)}
    assert str(f2.zid()) in subs[wire.estimate_key(fleet, 1)]
    for s in [*spy_subs, sub_2, sub_3]:
        s.undeclare()


def test_a_follower_cannot_command_another_robot(security, router, sessions, scenario):
    fleet = scenario.spec.fleet
    f1, mocap = sessions("follower-1", "mocap")
    seen = Collector()
    sub = mocap.declare_subscriber(wire.all_cmd_key(fleet), seen)
    own = f1.declare_publisher(wire.cmd_key(fleet, 1))
    other = f1.declare_publisher(wire.cmd_key(fleet, 2))
    pump([lambda: own.put(b"own"), lambda: other.put(b"spoof"), lambda: f1.put(wire.cmd_key(fleet, 3), b"spoof"),
          lambda: f1.put(wire.cmd_key(fleet, 0), b"spoof")],
         until=lambda: seen.count(payload=b"own") >= 20)
    assert seen.keys() == {wire.cmd_key(fleet, 1)}
    assert seen.payloads() == {b"own"}
    sub.undeclare()


def test_the_dashboard_cannot_publish_commands(security, router, sessions, scenario):
    fleet = scenario.spec.fleet
    dash, f1, mocap = sessions("dashboard", "follower-1", "mocap")
    seen = Collector()
    sub = mocap.declare_subscriber(wire.all_cmd_key(fleet), seen)
    own = f1.declare_publisher(wire.cmd_key(fleet, 1))  # positive control
    dash_pub = dash.declare_publisher(wire.cmd_key(fleet, 1))
    actions = [lambda: own.put(b"follower"), lambda: dash_pub.put(b"dashboard")]
    actions += [lambda r=r: dash.put(wire.cmd_key(fleet, r), b"dashboard") for r in range(scenario.n_followers + 1)]
    pump(actions, until=lambda: seen.count(payload=b"follower") >= 20)
    assert seen.payloads() == {b"follower"}
    sub.undeclare()


def test_dashboard_controls_reach_the_follower_and_only_it(security, router, sessions, scenario):
    fleet = scenario.spec.fleet
    dash, f1, f2, mocap = sessions("dashboard", "follower-1", "follower-2", "mocap")
    got_1, got_2, got_mocap = Collector(), Collector(), Collector()
    subs = [f1.declare_subscriber(wire.ctl_robot_key(fleet, 1), got_1),
            f2.declare_subscriber(wire.ctl_robot_key(fleet, 1), got_2),  # not its control key: refused
            mocap.declare_subscriber(wire.ctl_mocap_key(fleet), got_mocap)]
    ctl = wire.encode(wire.SetFormation(version=wire.PROTOCOL_VERSION, xi_x=-1.0, xi_y=0.5))
    world = wire.encode(wire.WorldControl(version=wire.PROTOCOL_VERSION, action="pause"))
    pump([lambda: dash.put(wire.ctl_robot_key(fleet, 1), ctl), lambda: dash.put(wire.ctl_mocap_key(fleet), world)],
         until=lambda: got_1.count() >= 5 and got_mocap.count() >= 5)
    inbox = wire.Inbox(wire.RobotControl, __import__("logging").getLogger("test"), check_seq=False)
    key, payload = got_1.items[0]
    assert inbox.accept(key, payload) == wire.SetFormation(version=wire.PROTOCOL_VERSION, xi_x=-1.0, xi_y=0.5)
    assert got_2.items == []
    for s in subs:
        s.undeclare()


@pytest.mark.parametrize("role, key", [
    ("recorder", lambda f: wire.estimate_key(f, 1)),
    ("admin", lambda f: wire.ctl_robot_key(f, 1)),
    ("monitor", lambda f: wire.ctl_mocap_key(f)),
    ("leader", lambda f: wire.cmd_key(f, 1)),
    ("leader", lambda f: wire.frame_key(f)),
    ("mocap", lambda f: wire.leader_key(f)),
    ("follower-2", lambda f: wire.leader_key(f)),
    ("follower-2", lambda f: wire.estimate_key(f, 1)),
    ("follower-2", lambda f: wire.ctl_robot_key(f, 2)),
    ("operator", lambda f: wire.cmd_key(f, 2)),
    ("dashboard", lambda f: wire.ctl_launcher_key(f)),  # fault requests (kill, ...) are the operator's
    ("dashboard", lambda f: wire.fault_event_key(f)),
])
def test_roles_cannot_put_outside_their_grant(security, router, sessions, scenario, role, key):
    fleet = scenario.spec.fleet
    actor, recorder, leader = sessions(role, "recorder", "leader")
    seen = Collector()
    sub = recorder.declare_subscriber(wire.all_key(fleet), seen)
    control = leader.declare_publisher(wire.leader_key(fleet))
    pump([lambda: actor.put(key(fleet), b"forbidden"), lambda: control.put(b"allowed")],
         until=lambda: seen.count(payload=b"allowed") >= 10)
    assert b"forbidden" not in seen.payloads()
    sub.undeclare()


def test_liveliness_tokens_are_one_per_role(security, router, sessions, scenario):
    fleet = scenario.spec.fleet
    f1, dash, leader, leader_watch = sessions("follower-1", "dashboard", "leader", "leader")
    alive = Collector()
    sub = dash.liveliness().declare_subscriber(wire.alive_prefix(fleet) + "**", alive, history=True)
    blind = Collector()  # the leader does not watch liveliness: its subscriber is refused
    sub_leader = leader_watch.liveliness().declare_subscriber(wire.alive_prefix(fleet) + "**", blind, history=True)
    tokens = [f1.liveliness().declare_token(wire.alive_key(fleet, 1)),
              f1.liveliness().declare_token(wire.alive_key(fleet, 2)),  # another robot's presence: refused
              f1.liveliness().declare_token(wire.alive_key(fleet, "mocap"))]
    wait_until(lambda: wire.alive_key(fleet, 1) in alive.keys(), 3.0, "follower 1's token")
    with leader.liveliness().declare_token(wire.alive_key(fleet, 0)):
        wait_until(lambda: wire.alive_key(fleet, 0) in alive.keys(), 3.0, "the leader's token")

    def alive_now():
        return {str(r.ok.key_expr) for r in dash.liveliness().get(wire.alive_prefix(fleet) + "**", timeout=2.0)
                if r.ok is not None}

    # the leader's token is gone, follower 1's own is there, the two it had no right to never were
    wait_until(lambda: alive_now() == {wire.alive_key(fleet, 1)}, 3.0, "only follower 1 alive")
    assert alive.keys() == {wire.alive_key(fleet, 1), wire.alive_key(fleet, 0)}
    assert blind.items == []
    for t in tokens:
        t.undeclare()
    sub.undeclare()
    sub_leader.undeclare()


def test_fault_requests_reach_the_injector_and_its_events_the_dashboard(security, router, sessions, scenario):
    fleet = scenario.spec.fleet
    operator, injector, monitor, dash = sessions("operator", "injector", "monitor", "dashboard")
    requests, snooped, events = Collector(), Collector(), Collector()
    subs = [injector.declare_subscriber(wire.ctl_launcher_key(fleet), requests),
            monitor.declare_subscriber(wire.ctl_launcher_key(fleet), snooped),  # not the monitor's business
            dash.declare_subscriber(wire.fault_event_key(fleet), events)]
    request = wire.encode(wire.FaultRequest(version=wire.PROTOCOL_VERSION, kind="kill", robot=2))
    event = wire.encode(wire.FaultEvent(version=wire.PROTOCOL_VERSION, seq=1, stamp=0.0, wall=0.0, fault=0,
                                        kind="kill", phase="start", robot=2))
    pump([lambda: operator.put(wire.ctl_launcher_key(fleet), request),
          lambda: injector.put(wire.fault_event_key(fleet), event),
          lambda: monitor.put(wire.fault_event_key(fleet), b"forged event")],
         until=lambda: requests.count() >= 5 and events.count(payload=event) >= 5)
    assert requests.payloads() == {request}
    assert snooped.items == []
    assert events.payloads() == {event}
    for s in subs:
        s.undeclare()


def test_a_base_driver_reads_only_its_own_robots_command(security, router, sessions, scenario):
    fleet = scenario.spec.fleet
    # the spy and the forger are other sessions of the same credential: within one session, a
    # sample the router lets in (or the session's own put) reaches every matching local subscriber
    f1, f2, driver_2, spying, forger, mocap = sessions("follower-1", "follower-2", "driver-2", "driver-2", "driver-2",
                                                       "mocap")
    own = Collector()  # positive control: driver 2 hears robot 2's command
    subs = [driver_2.declare_subscriber(wire.cmd_key(fleet, 2), own)]
    spy = Collector()
    subs += [spying.declare_subscriber(key, spy) for key in (wire.cmd_key(fleet, 1), wire.all_cmd_key(fleet), "**")]
    seen = Collector()  # what the world receives: a driver may not command anything
    subs.append(mocap.declare_subscriber(wire.all_cmd_key(fleet), seen))
    pub_1 = f1.declare_publisher(wire.cmd_key(fleet, 1))
    pub_2 = f2.declare_publisher(wire.cmd_key(fleet, 2))
    pump([lambda: pub_1.put(b"cmd-1"), lambda: pub_2.put(b"cmd-2"), lambda: forger.put(wire.cmd_key(fleet, 2), b"forged")],
         until=lambda: own.count() >= 20 and seen.count(payload=b"cmd-1") >= 20)
    assert own.payloads() == {b"cmd-2"}
    assert spy.items == []
    assert b"forged" not in seen.payloads()
    for s in subs:
        s.undeclare()
