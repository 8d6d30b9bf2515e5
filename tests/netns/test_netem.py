"""tc netem on a node's link: a delay shows up in the TCP round trip, or netem is reported missing."""

from __future__ import annotations

import pytest

from deploy.netns import NetnsError, netem_available, netns_available

from .helpers import ECHO_SERVER, echo_client, py

REASON = netns_available()
NETEM = netem_available() if REASON is None else REASON
pytestmark = [pytest.mark.netns, pytest.mark.skipif(REASON is not None, reason=f"netns unavailable: {REASON}")]

PORT = 9000


@pytest.mark.skipif(NETEM is None, reason="netem is available here")
def test_missing_netem_is_reported(topology):
    assert isinstance(NETEM, str) and "netem" in NETEM
    topo = topology(["h0"])
    topo.add_node("a", "h0")
    with pytest.raises(NetnsError, match="netem is not available"):
        topo.set_netem("a", delay_ms=50)
    topo.set_netem("a")  # removing no netem is fine


@pytest.mark.skipif(NETEM is not None, reason=f"{NETEM}")
def test_netem_delay_shows_in_the_round_trip(topology, procs):
    topo = topology(["h0"])
    topo.add_node("a", "h0")
    procs(topo.exec_argv("h0", py(ECHO_SERVER, topo.host_ip("h0"), str(PORT)))).wait_line("READY", 10)

    def rtt() -> float:
        ok, out, _ = echo_client(topo, "a", topo.host_ip("h0"), PORT)
        assert ok, out
        return float(out.split()[2])

    base = rtt()
    topo.set_netem("a", delay_ms=50)  # each direction
    slow = rtt()
    topo.set_netem("a")
    back = rtt()
    print(f"\nTCP echo RTT: {base * 1e3:.2f} ms, with netem delay 50 ms: {slow * 1e3:.2f} ms, "
          f"removed: {back * 1e3:.2f} ms")
    assert 0.095 < slow - base < 0.2
    assert back < 0.05


def test_set_netem_puts_netem_on_both_ends_of_the_link(topology, monkeypatch):
    """The commands set_netem runs (recorded, not executed: this also covers kernels without netem)."""
    import subprocess

    from deploy import netns

    topo = topology(["h0", "h1"])
    a = topo.add_node("a", "h0")
    ran: list[list[str]] = []

    def fake_run(argv, **kw):  # noqa: ARG001
        ran.append(argv)
        return subprocess.CompletedProcess(argv, 0, "", "")

    monkeypatch.setattr(netns, "_run", fake_run)
    topo.set_netem("a", loss_pct=5, delay_ms=20)
    topo.set_netem("h1", delay_ms=3)
    tc = [argv[argv.index("exec") + 1:] for argv in ran]
    assert [(cmd[0], cmd[-1]) for cmd in tc] == [(topo.namespace("a"), "5%"), (topo.namespace("h0"), "5%"),
                                                 (topo.namespace("h1"), "0%"), (f"{topo.tag}.wan", "0%")]
    assert tc[0][1:] == [netns._tool("tc"), "qdisc", "replace", "dev", a.iface, "root", "netem",
                         "delay", "20ms", "loss", "5%"]
    assert tc[1][5] == a.port and tc[2][5] == "up0" and tc[3][5] == "h1"
    with pytest.raises(NetnsError, match="loss_pct"):
        topo.set_netem("a", loss_pct=150)
