"""deploy.netns for real: namespaces, veth pairs, bridges, routes and DROP rules."""

from __future__ import annotations

import subprocess

import pytest

from deploy.netns import NetnsError, netns_available

from .helpers import ECHO_SERVER, echo_client, py

REASON = netns_available()
pytestmark = [pytest.mark.netns, pytest.mark.skipif(REASON is not None, reason=f"netns unavailable: {REASON}")]

PORT = 9000


def serve(procs, topo, where: str, ip: str) -> None:
    p = procs(topo.exec_argv(where, py(ECHO_SERVER, ip, str(PORT))))
    p.wait_line("READY", 10)


def test_nodes_reach_their_host_each_other_and_other_hosts(topology, procs):
    topo = topology(["h0", "h1"])
    a, b, c = topo.add_node("a", "h0"), topo.add_node("b", "h0"), topo.add_node("c", "h1")
    assert (topo.host_ip("h0"), topo.host_ip("h1")) == ("10.100.0.1", "10.101.0.1")
    assert (a.ip, b.ip, c.ip) == ("10.100.1.1", "10.100.1.2", "10.101.1.1")
    serve(procs, topo, "h0", topo.host_ip("h0"))
    serve(procs, topo, "b", b.ip)
    serve(procs, topo, "c", c.ip)
    cases = [("a", topo.host_ip("h0")),  # node -> its host (where its router listens)
             ("a", b.ip),                 # node -> node, same host (bridged)
             ("a", c.ip),                 # node -> node on another host (routed over the backbone)
             ("c", topo.host_ip("h0")),   # node -> another host
             ("h1", topo.host_ip("h0"))]  # host -> host (router to router)
    for where, ip in cases:
        ok, out, _ = echo_client(topo, where, ip, PORT)
        assert ok, f"{where} -> {ip}:{PORT}: {out}"


def test_partition_blocks_a_node_and_heal_restores_it(topology, procs):
    topo = topology(["h0"])
    a = topo.add_node("a", "h0")
    topo.add_node("b", "h0")
    serve(procs, topo, "h0", topo.host_ip("h0"))
    serve(procs, topo, "a", a.ip)
    assert echo_client(topo, "a", topo.host_ip("h0"), PORT)[0]
    topo.partition("a")
    topo.partition("a")  # idempotent
    assert topo.partitioned("a")
    for where, ip in [("a", topo.host_ip("h0")), ("h0", a.ip), ("b", a.ip)]:
        ok, out, wall = echo_client(topo, where, ip, PORT, timeout=1.0)
        assert not ok and "TimeoutError" in out, f"{where} -> {ip} while partitioned: {out}"
        assert wall < 10, wall
    assert echo_client(topo, "b", topo.host_ip("h0"), PORT)[0], "partitioning a must not cut b"
    topo.heal("a")
    topo.heal("a")  # idempotent
    assert not topo.partitioned("a")
    for where, ip in [("a", topo.host_ip("h0")), ("h0", a.ip), ("b", a.ip)]:
        ok, out, _ = echo_client(topo, where, ip, PORT)
        assert ok, f"{where} -> {ip} after heal: {out}"


def test_partition_of_a_host_cuts_its_uplink_only(topology, procs):
    topo = topology(["h0", "h1"])
    topo.add_node("a", "h0")
    topo.add_node("c", "h1")
    serve(procs, topo, "h0", topo.host_ip("h0"))
    serve(procs, topo, "h1", topo.host_ip("h1"))
    topo.partition("h1")
    assert echo_client(topo, "c", topo.host_ip("h1"), PORT)[0], "a node still reaches its own host"
    for where, ip in [("c", topo.host_ip("h0")), ("a", topo.host_ip("h1")), ("h0", topo.host_ip("h1"))]:
        ok, out, _ = echo_client(topo, where, ip, PORT, timeout=1.0)
        assert not ok, f"{where} -> {ip} across a partitioned uplink: {out}"
    topo.heal("h1")
    assert echo_client(topo, "a", topo.host_ip("h1"), PORT)[0]


def test_exec_argv_keeps_the_pid(topology):
    """`ip netns exec` execs in place: the Popen pid is the program's, so signals reach it."""
    topo = topology(["h0"])
    topo.add_node("a", "h0")
    argv = topo.exec_argv("a", py("import os; print(os.getpid())"))
    assert argv[1:4] == ["netns", "exec", topo.namespace("a")]
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, text=True)
    out, _ = p.communicate(timeout=10)
    assert int(out) == p.pid


def test_bad_names_and_lookups_are_refused(topology):
    topo = topology(["h0"])
    topo.add_node("follower-1", "h0")
    with pytest.raises(NetnsError, match="already taken"):
        topo.add_node("follower-1", "h0")
    with pytest.raises(NetnsError, match="no host 'h9'"):
        topo.add_node("x", "h9")
    with pytest.raises(NetnsError, match="node name"):
        topo.add_node("a b", "h0")
    with pytest.raises(NetnsError, match="no node 'zz'"):
        topo.node_ip("zz")
    with pytest.raises(NetnsError, match="single-host"):
        topo.partition("h0")
