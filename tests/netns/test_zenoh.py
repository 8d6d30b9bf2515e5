"""A real zenoh router per host namespace and clients in node namespaces: pub/sub crosses the
veth pairs, and a partition is seen by the router as the client's lease expiring."""

from __future__ import annotations

import sys
import time

import pytest

from agents.transport import LEASE_MS
from deploy.netns import netns_available

from .helpers import PROBE

REASON = netns_available()
pytestmark = [pytest.mark.netns, pytest.mark.slow,
              pytest.mark.skipif(REASON is not None, reason=f"netns unavailable: {REASON}")]

ZPORT = 7447  # every host namespace has its own port space
PREFIX = "fmtest"


def router(procs, topo, host: str, connect: list[str] = ()):
    ep = f"tcp/{topo.host_ip(host)}:{ZPORT}"
    extra = [a for c in connect for a in ("--connect", c)]
    p = procs(topo.exec_argv(host, [sys.executable, "-m", "deploy.cli", "router", "--listen", ep, *extra]))
    p.wait_line(r"^router: ", 15)
    return ep


def probe(procs, topo, where: str, *args: str):
    p = procs(topo.exec_argv(where, [sys.executable, str(PROBE), *args]))
    p.wait_line(r"^READY", 15)
    return p


def event_time(watch, pattern: str, timeout: float, start: int) -> tuple[int, float]:
    i, m = watch.wait_line(pattern, timeout, start)
    return i, float(watch.lines[i][1].split()[-1])


def test_partition_is_seen_within_the_lease_and_heal_brings_the_node_back(topology, procs, record_property):
    topo = topology(["h0"])
    topo.add_node("n1", "h0")
    ep = router(procs, topo, "h0")
    watch = probe(procs, topo, "h0", "watch", ep, PREFIX)          # beside the router, never cut
    probe(procs, topo, "n1", "node", ep, PREFIX, "n1")             # a robot, in its own namespace
    i, _ = event_time(watch, r"^EV PUT n1 ", 10, 0)
    i, _ = watch.wait_line(r"^PONG n1 ", 10, i)                    # pub/sub both ways over the veth

    t_cut = time.monotonic()
    topo.partition("n1")
    i, t_gone = event_time(watch, r"^EV DELETE n1 ", 10, i)
    detect_s = t_gone - t_cut
    n_pongs = sum(1 for t, line in watch.lines if line.startswith("PONG n1") and t_cut + 0.2 < t < t_gone)
    assert n_pongs == 0, "pongs crossed the partition"

    t_heal = time.monotonic()
    topo.heal("n1")
    i, t_back = event_time(watch, r"^EV PUT n1 ", 30, i)
    heal_s = t_back - t_heal
    watch.wait_line(r"^PONG n1 ", 10, i)
    record_property("partition_detect_s", round(detect_s, 3))
    record_property("heal_token_back_s", round(heal_s, 3))
    print(f"\npartition -> token DELETE at the router: {detect_s:.3f} s (client lease {LEASE_MS} ms); "
          f"heal -> token PUT again: {heal_s:.3f} s")
    assert 0.3 < detect_s < LEASE_MS / 1000 + 1.0, detect_s
    assert heal_s < 20, heal_s


def test_two_hosts_with_linked_routers(topology, procs, record_property):
    """Issue 6's shape: a router per host namespace, h1's linked to h0's, robots as clients of
    their own host's router; messages and liveliness cross the router link."""
    topo = topology(["h0", "h1"])
    topo.add_node("a", "h0")
    topo.add_node("c", "h1")
    ep0 = router(procs, topo, "h0")
    ep1 = router(procs, topo, "h1", connect=[ep0])
    watch = probe(procs, topo, "a", "watch", ep0, PREFIX)
    probe(procs, topo, "c", "node", ep1, PREFIX, "c")
    i, _ = event_time(watch, r"^EV PUT c ", 20, 0)
    i, _ = watch.wait_line(r"^PONG c ", 10, i)

    t_cut = time.monotonic()
    topo.partition("h1")  # cut host h1 (router and robot) off the backbone
    i, t_gone = event_time(watch, r"^EV DELETE c ", 30, i)
    detect_s = t_gone - t_cut
    t_heal = time.monotonic()
    topo.heal("h1")
    i, t_back = event_time(watch, r"^EV PUT c ", 30, i)
    heal_s = t_back - t_heal
    watch.wait_line(r"^PONG c ", 10, i)
    record_property("host_partition_detect_s", round(detect_s, 3))
    record_property("host_heal_token_back_s", round(heal_s, 3))
    print(f"\nhost partition -> token DELETE across routers: {detect_s:.3f} s; heal -> PUT again: {heal_s:.3f} s")
    # Routers announce a 1 s lease to each other (agents.transport.router_config; zenoh's default
    # is 10 s): a cut host is seen within about two leases.
    assert detect_s < 3.0, detect_s
    assert heal_s < 20, heal_s
