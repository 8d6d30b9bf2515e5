"""Two routers of one run (as on two hosts): router A logs into router B with the run's router
credential; each enforces the same graph ACL on its own clients."""

from __future__ import annotations

import json
import time
from contextlib import ExitStack

import pytest

from agents import wire
from agents.transport import open_client
from deploy.security import SecurityError, load_router_config, load_run_security, make_run_security

from .harness import Collector, free_ports, pump, router_sessions, start_router, stop_router, wait_until


def _listen_of(config_path) -> str:
    return load_router_config(config_path)["listen"]["endpoints"][0]


@pytest.fixture(params=[False, True], ids=["usrpwd", "tls"])
def two_routers(request, tmp_path, scenario):
    port_b, port_a = free_ports(2)
    sec = make_run_security(tmp_path / "run", scenario, listen=[f"tcp/127.0.0.1:{port_b}"], tls=request.param)
    sec = load_run_security(sec.run_dir, scenario)  # as another host would, from a copy of the run directory
    a_config = sec.write_router_config(sec.run_dir / "router-a.json5", listen=[f"tcp/127.0.0.1:{port_a}"],
                                       connect=sec.endpoints, name="host-a")
    b = start_router(sec.router_config_path, sec.endpoints[0], sec.run_dir / "router-b.log")
    try:
        a = start_router(a_config, _listen_of(a_config), sec.run_dir / "router-a.log")
    except BaseException:
        stop_router(b)
        raise
    yield sec, a, b
    # one after the other: zenoh 1.10.2 sometimes panics (exit code still 0) when two linked
    # routers close at the same instant
    stop_router(a)
    stop_router(b)


def test_the_graph_acl_holds_across_routers(two_routers, scenario):
    sec, a, b = two_routers
    fleet = scenario.spec.fleet
    on_a, on_b = [a.endpoint], sec.endpoints
    with ExitStack() as stack:
        def session(endpoints, role):
            return stack.enter_context(open_client(endpoints, sec.credentials_for(role), timeout_ms=3000))
        f1 = session(on_a, "follower-1")
        f2, f3_b, mocap, admin = (session(on_b, r) for r in ("follower-2", "follower-3", "mocap", "admin"))
        f3_a = session(on_a, "follower-3")
        wait_until(lambda: sec.router_zids["host-a"] in {s["peer"] for s in router_sessions(admin, b.zid)}, 5.0,
                   "router A linked to router B")
        from_1, spy_b, spy_a, cmds = Collector(), Collector(), Collector(), Collector()
        f2.declare_subscriber(wire.estimate_key(fleet, 1), from_1)
        f3_b.declare_subscriber(wire.estimate_key(fleet, 1), spy_b)
        f3_a.declare_subscriber("**", spy_a)
        f3_a.declare_subscriber(f"{wire.fleet_prefix(fleet)}/robot/*/estimate", spy_a)
        mocap.declare_subscriber(wire.all_cmd_key(fleet), cmds)
        est = f1.declare_publisher(wire.estimate_key(fleet, 1))
        own_cmd = f1.declare_publisher(wire.cmd_key(fleet, 1))
        pump([lambda: est.put(b"estimate"), lambda: own_cmd.put(b"own"),
              lambda: f1.put(wire.cmd_key(fleet, 2), b"spoof")],
             until=lambda: from_1.count() >= 20 and cmds.count(payload=b"own") >= 20)
        assert spy_a.items == [] and spy_b.items == []
        assert cmds.payloads() == {b"own"}
        assert from_1.keys() == {wire.estimate_key(fleet, 1)}


def test_a_router_with_a_wrong_router_password_is_not_linked(tmp_path, scenario):
    port_b, port_a = free_ports(2)
    sec = make_run_security(tmp_path / "run", scenario, listen=[f"tcp/127.0.0.1:{port_b}"])
    a_config = sec.write_router_config(sec.run_dir / "router-a.json5", listen=[f"tcp/127.0.0.1:{port_a}"],
                                       connect=sec.endpoints, name="host-a")
    config = load_router_config(a_config)
    config["transport"]["auth"]["usrpwd"]["password"] = "not-the-router-password"
    a_config.write_text(json.dumps(config))
    b = start_router(sec.router_config_path, sec.endpoints[0], sec.run_dir / "router-b.log")
    try:
        a = start_router(a_config, _listen_of(a_config), sec.run_dir / "router-a.log")
        try:
            with open_client(sec.endpoints, sec.credentials_for("admin"), timeout_ms=3000) as admin, \
                    open_client([a.endpoint], sec.credentials_for("admin"), timeout_ms=3000) as admin_a:
                # positive control: router A is up and serves its own clients
                assert [str(z) for z in admin_a.info.routers_zid()] == [a.zid]
                # A retries its link every 0.1-1 s: look at B's sessions over 1.5 s
                for _ in range(5):
                    peers = {s["peer"] for s in router_sessions(admin, b.zid)}
                    assert str(admin.zid()) in peers  # the admin-space query itself works
                    assert sec.router_zids["host-a"] not in peers
                    time.sleep(0.3)
                assert a.proc.poll() is None and b.proc.poll() is None
        finally:
            stop_router(a)
    finally:
        stop_router(b)


def test_router_names_cannot_overwrite_role_files(tmp_path, scenario):
    sec = make_run_security(tmp_path / "run", scenario, listen=["tcp/127.0.0.1:7447"])
    for name in ("leader", "follower-1", "router", "ca", "../x"):
        with pytest.raises(SecurityError):
            sec.write_router_config(tmp_path / "r.json5", listen=["tcp/127.0.0.1:7448"], name=name)


def test_a_run_directory_loads_back(tmp_path, scenario):
    sec = make_run_security(tmp_path / "run", scenario, listen=["tcp/127.0.0.1:7447"], tls=True)
    back = load_run_security(sec.run_dir, scenario)
    assert (back.credentials, back.tls, back.ca_path, back.endpoints, back.router_zids) == (
        sec.credentials, sec.tls, sec.ca_path, sec.endpoints, sec.router_zids)
    with pytest.raises(SecurityError):
        load_run_security(tmp_path, scenario)
