"""Linux network namespaces for `formation run --netns`: real links that can really fail.

A :class:`Topology` is a small routed network built only out of namespaces it creates, so the root
namespace holds nothing of it (no interface, route or firewall rule) and deleting the namespaces
removes every link. Two hosts with nodes a, b on h0 and c on h1::

    <tag>-a  eth0 10.100.1.1 ==veth== p0 -+                  +- p0 ==veth== eth0 10.101.1.1  <tag>-c
    <tag>-b  eth0 10.100.1.2 ==veth== p1 -+- br0 10.100.0.1  +- br0 10.101.0.1
                                 host h0: netns <tag>-h0      host h1: netns <tag>-h1
                                    up0 10.99.0.1             up0 10.99.0.2
                                       \\==veth== h0 -+- h1 ==veth==//
                                         backbone: br0 in netns <tag>.wan

Host i owns 10.(100+i).0.0/16; its bridge address (``host_ip``) is where its zenoh router
listens; its nodes get 10.(100+i).1.1, .1.2, ... with a default route via the host. With more
than one host, a backbone namespace ``<tag>.wan`` bridges the hosts' uplinks (10.99.0.(i+1)/16)
and each host forwards and routes the other hosts' /16s over it, so a node reaches a node of
another host through both hosts' namespaces, like a lab with one switch per machine and a LAN
between the machines. Veth pairs are created directly in their two namespaces (``ip link add ...
peer ... netns``), so interface names only need to be unique inside a namespace.

Faults:

- :meth:`Topology.partition` of a node puts iptables DROP rules in the node's own namespace, on
  INPUT and OUTPUT of every interface but ``lo``; of a host, on INPUT, OUTPUT and FORWARD of its
  uplink ``up0`` (its nodes still reach it). Nothing is reset and no carrier changes: the other
  side only notices silence (a zenoh router, after the lease the client announced). Inside the
  node, TCP retransmits into the rule and connect() times out; a UDP sendto() fails with EPERM.
  :meth:`Topology.heal` deletes the rules.
- :meth:`Topology.set_netem` puts ``tc netem`` loss/delay on both ends of the node's veth pair (so
  a delay d adds 2d to the round trip); it raises :class:`NetnsError` if the kernel lacks netem
  (:func:`netem_available` says why).

Every namespace's ``lo`` carries an alias ``formation owner=<pid>:<start>`` naming the process
that made it, so :func:`cleanup_stale` removes the leftovers of a SIGKILLed run and leaves live
runs alone. Every command runs with a timeout; a failure raises :class:`NetnsError` with the
command and its stderr in one line. Needs root, ``ip`` (iproute2) and ``iptables``.
"""

from __future__ import annotations

import atexit
import json
import logging
import os
import re
import shlex
import shutil
import signal
import subprocess
import threading
import time
from dataclasses import dataclass

from agents.core.errors import FormationError

log = logging.getLogger("formation.netns")

TIMEOUT_S = 10.0  # bound on every command this module runs
KILL_GRACE_S = 2.0  # SIGTERM -> SIGKILL for processes still inside a namespace being removed
MAX_HOSTS = 150  # host i owns 10.(100 + i).0.0/16
MAX_NODES_PER_HOST = 250 * 200
WAN_NET = 10, 99  # backbone 10.99.0.0/16
OWNER_MARK = "formation owner="
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,39}")
_SBIN = ("/usr/sbin", "/sbin", "/usr/bin", "/bin")


class NetnsError(FormationError, RuntimeError):
    """A namespace, link, rule or qdisc could not be made or removed (the message says which)."""


# -- commands -------------------------------------------------------------------------------------
def _tool(name: str) -> str | None:
    """Absolute path of a system tool: PATH first, then the sbin directories (absent from a
    non-root PATH)."""
    return shutil.which(name) or next(
        (f"{d}/{name}" for d in _SBIN if os.access(f"{d}/{name}", os.X_OK)), None)


def _one_line(text: str) -> str:
    return " ".join(text.split())[:500]


def _run(argv: list[str], *, timeout: float = TIMEOUT_S, check: bool = True) -> subprocess.CompletedProcess:
    """Run a command with a timeout; raise NetnsError naming the command and its stderr."""
    cmd = shlex.join(argv)
    try:
        cp = subprocess.run(argv, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=timeout)
    except FileNotFoundError:
        raise NetnsError(f"{cmd}: {argv[0]} not found") from None
    except subprocess.TimeoutExpired:
        raise NetnsError(f"{cmd}: timed out after {timeout:g} s") from None
    if check and cp.returncode != 0:
        raise NetnsError(f"{cmd}: exit {cp.returncode}: {_one_line(cp.stderr or cp.stdout) or 'no output'}")
    return cp


def _ip() -> str:
    path = _tool("ip")
    if path is None:
        raise NetnsError("no `ip` (iproute2) found on PATH or in /usr/sbin, /sbin")
    return path


def _iptables() -> str:
    path = _tool("iptables")
    if path is None:
        raise NetnsError("no `iptables` found on PATH or in /usr/sbin, /sbin (apt-get install iptables)")
    return path


def _in_ns(ns: str, argv: list[str]) -> list[str]:
    return [_ip(), "netns", "exec", ns, *argv]


def _list_netns() -> list[str]:
    out = _run([_ip(), "netns", "list"]).stdout
    return [line.split()[0] for line in out.splitlines() if line.strip()]


def _ns_pids(ns: str) -> list[int]:
    cp = _run([_ip(), "netns", "pids", ns], check=False)
    return [int(tok) for tok in cp.stdout.split() if tok.isdigit()]


def _start_time(pid: int) -> str | None:
    """Field 22 of /proc/<pid>/stat (start time in clock ticks): tells a pid from its reuse."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[19]
    except (OSError, IndexError):
        return None


def _running(pid: int) -> bool:
    """True if pid exists and is not a zombie."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def _owner_mark() -> str:
    pid = os.getpid()
    return f"{OWNER_MARK}{pid}:{_start_time(pid)}"


def _owner_alive(mark: str) -> bool:
    try:
        pid_s, start = mark[len(OWNER_MARK):].split(":", 1)
        pid = int(pid_s)
    except ValueError:
        return False
    return _running(pid) and _start_time(pid) == start


def _lo_alias(ns: str) -> tuple[str | None, int]:
    """(alias of ``lo`` or None, number of interfaces) in a namespace."""
    cp = _run([_ip(), "-n", ns, "-j", "link", "show"], check=False)
    if cp.returncode != 0:
        return None, 0
    try:
        links = json.loads(cp.stdout or "[]")
    except json.JSONDecodeError:
        return None, 0
    alias = next((lk.get("ifalias") for lk in links if lk.get("ifname") == "lo"), None)
    return alias, len(links)


def _remove_ns(ns: str) -> None:
    """Stop what still runs inside ``ns`` (SIGTERM, then SIGKILL) and delete it; no-op if gone."""
    if ns not in _list_netns():
        return
    pids = [p for p in _ns_pids(ns) if p != os.getpid()]
    if pids:
        log.warning("netns %s: stopping processes still inside: %s", ns, pids)
        _signal_all(pids, signal.SIGTERM)
        deadline = time.monotonic() + KILL_GRACE_S
        while time.monotonic() < deadline and any(_running(p) for p in pids):
            time.sleep(0.05)
        _signal_all([p for p in pids if _running(p)], signal.SIGKILL)
    cp = _run([_ip(), "netns", "del", ns], check=False)
    if cp.returncode != 0 and ns in _list_netns():
        raise NetnsError(f"{shlex.join([_ip(), 'netns', 'del', ns])}: exit {cp.returncode}: {_one_line(cp.stderr)}")


def _signal_all(pids: list[int], sig: int) -> None:
    for pid in pids:
        try:
            os.kill(pid, sig)
        except ProcessLookupError:
            pass


# -- availability ---------------------------------------------------------------------------------
def _probe_ns() -> str:
    return f"fmprobe-{os.getpid()}-{threading.get_ident() % 100000}"


def netns_available() -> str | None:
    """None if this machine can build a Topology, else a one-line reason.

    Checks root, ``ip`` and ``iptables``, then really makes a namespace with a bridge, a veth
    pair and a DROP rule, and removes it.
    """
    if os.geteuid() != 0:
        return f"network namespaces need root (running as uid {os.geteuid()})"
    if _tool("ip") is None:
        return "no `ip` (iproute2) found on PATH or in /usr/sbin, /sbin"
    if _tool("iptables") is None:
        return "no `iptables` found on PATH or in /usr/sbin, /sbin (apt-get install iptables)"
    ns = _probe_ns()
    ip = _ip()
    try:
        _run([ip, "netns", "add", ns])
        _run([ip, "-n", ns, "link", "add", "br0", "type", "bridge"])
        _run([ip, "-n", ns, "link", "add", "a0", "type", "veth", "peer", "name", "b0"])
        _run([ip, "-n", ns, "link", "set", "a0", "master", "br0"])
        _run(_in_ns(ns, [_iptables(), "-w", "5", "-A", "INPUT", "-i", "b0", "-j", "DROP"]))
    except NetnsError as exc:
        return str(exc)
    finally:
        try:
            _remove_ns(ns)
        except NetnsError as exc:
            log.warning("%s", exc)
    return None


def netem_available() -> str | None:
    """None if ``tc qdisc add ... netem`` works here, else why not (e.g. the kernel lacks sch_netem)."""
    reason = netns_available()
    if reason is not None:
        return reason
    tc = _tool("tc")
    if tc is None:
        return "no `tc` (iproute2) found on PATH or in /usr/sbin, /sbin"
    ns = _probe_ns()
    try:
        _run([_ip(), "netns", "add", ns])
        _run([_ip(), "-n", ns, "link", "set", "lo", "up"])
        cp = _run(_in_ns(ns, [tc, "qdisc", "add", "dev", "lo", "root", "netem", "delay", "1ms"]), check=False)
        if cp.returncode != 0:
            why = _one_line(cp.stderr or cp.stdout) or f"exit {cp.returncode}"
            hint = " (this kernel has no sch_netem)" if "unknown" in why.lower() else ""
            return f"tc netem is not available: `tc qdisc add dev lo root netem delay 1ms` says: {why}{hint}"
    except NetnsError as exc:
        return f"tc netem is not available: {exc}"
    finally:
        try:
            _remove_ns(ns)
        except NetnsError as exc:
            log.warning("%s", exc)
    return None


# -- the topology ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Host:
    """A "machine": a namespace with a bridge (and an uplink to the backbone if there are others)."""

    name: str
    index: int
    ns: str
    ip: str  # bridge address, where this host's router listens
    wan_ip: str | None  # uplink address on the backbone (None with a single host)


@dataclass(frozen=True)
class Node:
    """One process's namespace: ``eth0`` (``ip``/16) wired to port ``port`` of its host's bridge."""

    name: str
    host: str
    ns: str
    ip: str
    port: str  # the host-side end of the veth pair, in the host's namespace
    iface: str = "eth0"


class Topology:
    """Hosts and nodes in their own network namespaces; a context manager.

    Everything it creates (namespaces, and with them every link, rule and qdisc) is removed by
    :meth:`close`, on leaving the ``with`` block, at interpreter exit, and on SIGTERM if nobody
    else handles SIGTERM (a launcher that does handle it closes the topology when it unwinds).
    Processes still running inside the namespaces at close are stopped (SIGTERM, then SIGKILL).

    Args:
        tag: prefix of every namespace name (``<tag>-<name>``); unique per run, e.g.
            ``f"fm{os.getpid()}"``. Letters, digits, ``-`` and ``_``.
        hosts: host names, e.g. ``["h0"]`` or ``["h0", "h1"]``.
    """

    def __init__(self, tag: str, hosts: list[str]) -> None:
        _check_name("tag", tag)
        if not hosts:
            raise NetnsError("a topology needs at least one host")
        if len(hosts) > MAX_HOSTS:
            raise NetnsError(f"at most {MAX_HOSTS} hosts, got {len(hosts)}")
        for h in hosts:
            _check_name("host", h)
        if len(set(hosts)) != len(hosts):
            raise NetnsError(f"host names must be unique, got {hosts}")
        reason = netns_available()
        if reason is not None:
            raise NetnsError(reason)
        self.tag = tag
        self.hosts: dict[str, Host] = {}
        self.nodes: dict[str, Node] = {}
        self._made: list[str] = []  # namespaces in creation order
        self._per_host: dict[str, int] = {}
        self._closed = False
        self._lock = threading.RLock()  # RLock: the SIGTERM handler may interrupt its holder
        self._mark = _owner_mark()
        self._install_cleanup()
        self._wan = f"{tag}.wan" if len(hosts) > 1 else None
        try:
            self._build(hosts)
        except BaseException:
            self.close()
            raise

    # -- construction ---------------------------------------------------------------------------
    def _new_ns(self, ns: str) -> None:
        if ns in _list_netns():
            raise NetnsError(f"network namespace {ns} already exists (another run with tag {self.tag}?"
                             f" `cleanup_stale` removes a crashed run's)")
        _run([_ip(), "netns", "add", ns])
        self._made.append(ns)
        _run([_ip(), "-n", ns, "link", "set", "lo", "alias", self._mark])
        _run([_ip(), "-n", ns, "link", "set", "lo", "up"])

    def _build(self, hosts: list[str]) -> None:
        ip = _ip()
        if self._wan is not None:
            self._new_ns(self._wan)
            _run([ip, "-n", self._wan, "link", "add", "br0", "type", "bridge"])
            _run([ip, "-n", self._wan, "link", "set", "br0", "up"])
        for i, name in enumerate(hosts):
            ns = f"{self.tag}-{name}"
            wan_ip = f"{WAN_NET[0]}.{WAN_NET[1]}.{(i + 1) // 256}.{(i + 1) % 256}" if self._wan else None
            host = Host(name, i, ns, f"10.{100 + i}.0.1", wan_ip)
            self._new_ns(ns)
            _run([ip, "-n", ns, "link", "add", "br0", "type", "bridge"])
            _run([ip, "-n", ns, "addr", "add", f"{host.ip}/16", "dev", "br0"])
            _run([ip, "-n", ns, "link", "set", "br0", "up"])
            if self._wan is not None:
                _run(_in_ns(ns, ["sh", "-c", "echo 1 > /proc/sys/net/ipv4/ip_forward"]))
                _run([ip, "-n", ns, "link", "add", "up0", "type", "veth", "peer", "name", f"h{i}",
                      "netns", self._wan])
                _run([ip, "-n", self._wan, "link", "set", f"h{i}", "master", "br0"])
                _run([ip, "-n", self._wan, "link", "set", f"h{i}", "up"])
                _run([ip, "-n", ns, "addr", "add", f"{wan_ip}/16", "dev", "up0"])
                _run([ip, "-n", ns, "link", "set", "up0", "up"])
            self.hosts[name] = host
            self._per_host[name] = 0
        for host in self.hosts.values():
            for other in self.hosts.values():
                if other is not host:
                    _run([ip, "-n", host.ns, "route", "add", f"10.{100 + other.index}.0.0/16",
                          "via", other.wan_ip, "dev", "up0"])

    def add_node(self, name: str, host: str) -> Node:
        """A namespace for one process, wired to ``host``'s bridge, with loopback up.

        Args:
            name: unique among nodes and hosts (e.g. ``"follower-3"``).
            host: one of the topology's hosts.

        Returns:
            The node; its ``ip`` reaches its host (``host_ip``), the other nodes and, through the
            backbone, every other host and node.
        """
        self._check_open()
        _check_name("node", name)
        if name in self.nodes or name in self.hosts:
            raise NetnsError(f"node name {name!r} is already taken")
        h = self._host(host)
        k = self._per_host[host]
        if k >= MAX_NODES_PER_HOST:
            raise NetnsError(f"host {host} has {k} nodes, the most it can address")
        ns = f"{self.tag}-{name}"
        node = Node(name, host, ns, f"10.{100 + h.index}.{1 + k // 250}.{1 + k % 250}", f"p{k}")
        ip = _ip()
        self._new_ns(ns)
        self._per_host[host] = k + 1
        _run([ip, "-n", h.ns, "link", "add", node.port, "type", "veth", "peer", "name", node.iface, "netns", ns])
        _run([ip, "-n", h.ns, "link", "set", node.port, "master", "br0"])
        _run([ip, "-n", h.ns, "link", "set", node.port, "up"])
        _run([ip, "-n", ns, "addr", "add", f"{node.ip}/16", "dev", node.iface])
        _run([ip, "-n", ns, "link", "set", node.iface, "up"])
        _run([ip, "-n", ns, "route", "add", "default", "via", h.ip, "dev", node.iface])
        self.nodes[name] = node
        return node

    # -- lookups --------------------------------------------------------------------------------
    def _host(self, host: str) -> Host:
        try:
            return self.hosts[host]
        except KeyError:
            raise NetnsError(f"no host {host!r} (hosts: {', '.join(self.hosts)})") from None

    def _node(self, name: str) -> Node:
        try:
            return self.nodes[name]
        except KeyError:
            raise NetnsError(f"no node {name!r} (nodes: {', '.join(self.nodes) or 'none'})") from None

    def host_ip(self, host: str) -> str:
        """The host's bridge address (where its router listens), reachable from every node."""
        return self._host(host).ip

    def node_ip(self, name: str) -> str:
        return self._node(name).ip

    def namespace(self, name_or_host: str) -> str:
        """The network namespace name of a node or host (for ``ip netns exec``/``pids``)."""
        if name_or_host in self.hosts:
            return self.hosts[name_or_host].ns
        return self._node(name_or_host).ns

    def exec_argv(self, name_or_host: str, argv: list[str]) -> list[str]:
        """``argv`` run inside the node's (host's) namespace: ``[ip, "netns", "exec", ns, *argv]``.

        ``ip netns exec`` execs ``argv`` in place, so the pid of a Popen of this is the pid of
        the program itself (signals reach it directly).
        """
        return _in_ns(self.namespace(name_or_host), list(argv))

    # -- faults ---------------------------------------------------------------------------------
    def _drop_rules(self, name: str) -> tuple[str, list[list[str]]]:
        """(namespace, iptables rule specs) that cut a node off, or a host from the backbone."""
        if name in self.hosts:
            if self._wan is None:
                raise NetnsError(f"host {name} has no uplink to cut (a single-host topology)")
            return self.hosts[name].ns, [["INPUT", "-i", "up0"], ["OUTPUT", "-o", "up0"],
                                         ["FORWARD", "-i", "up0"], ["FORWARD", "-o", "up0"]]
        return self._node(name).ns, [["INPUT", "!", "-i", "lo"], ["OUTPUT", "!", "-o", "lo"]]

    def partition(self, name: str) -> None:
        """Drop every packet of node ``name`` (or every packet over host ``name``'s uplink).

        iptables DROP rules in the node's (host's) own namespace; idempotent. Peers see silence,
        not a reset, exactly like a cable pulled somewhere along the path.
        """
        self._check_open()
        ns, rules = self._drop_rules(name)
        ipt = _iptables()
        for spec in rules:
            if _run(_in_ns(ns, [ipt, "-w", "5", "-C", *spec, "-j", "DROP"]), check=False).returncode != 0:
                _run(_in_ns(ns, [ipt, "-w", "5", "-I", spec[0], "1", *spec[1:], "-j", "DROP"]))
        log.info("partitioned %s", name)

    def heal(self, name: str) -> None:
        """Undo :meth:`partition` (idempotent)."""
        self._check_open()
        ns, rules = self._drop_rules(name)
        ipt = _iptables()
        for spec in rules:
            while _run(_in_ns(ns, [ipt, "-w", "5", "-C", *spec, "-j", "DROP"]), check=False).returncode == 0:
                _run(_in_ns(ns, [ipt, "-w", "5", "-D", *spec, "-j", "DROP"]))
        log.info("healed %s", name)

    def partitioned(self, name: str) -> bool:
        """True while :meth:`partition` rules are in place for ``name``."""
        ns, rules = self._drop_rules(name)
        spec = rules[0]
        return _run(_in_ns(ns, [_iptables(), "-w", "5", "-C", *spec, "-j", "DROP"]), check=False).returncode == 0

    def set_netem(self, name: str, loss_pct: float = 0, delay_ms: float = 0) -> None:
        """Random loss and fixed delay on a node's link (or a host's uplink), each direction.

        Both ends of the veth pair get ``tc netem``, so the round trip grows by ``2 * delay_ms``.
        ``set_netem(name)`` (both zero) removes it.

        Raises:
            NetnsError: the kernel has no netem (the message says why), or bad values.
        """
        self._check_open()
        if not (0 <= loss_pct <= 100) or delay_ms < 0:
            raise NetnsError(f"netem needs 0 <= loss_pct <= 100 and delay_ms >= 0, got {loss_pct}, {delay_ms}")
        if name in self.hosts:
            if self._wan is None:
                raise NetnsError(f"host {name} has no uplink (a single-host topology)")
            h = self.hosts[name]
            ends = [(h.ns, "up0"), (self._wan, f"h{h.index}")]
        else:
            n = self._node(name)
            ends = [(n.ns, n.iface), (self.hosts[n.host].ns, n.port)]
        tc = _tool("tc")
        if tc is None:
            raise NetnsError("no `tc` (iproute2) found on PATH or in /usr/sbin, /sbin")
        for ns, dev in ends:
            if loss_pct == 0 and delay_ms == 0:
                cp = _run(_in_ns(ns, [tc, "qdisc", "del", "dev", dev, "root"]), check=False)
                if cp.returncode != 0 and "netem" in _run(_in_ns(ns, [tc, "qdisc", "show", "dev", dev])).stdout:
                    raise NetnsError(f"tc qdisc del dev {dev} root in {ns}: {_one_line(cp.stderr)}")
                continue
            try:
                _run(_in_ns(ns, [tc, "qdisc", "replace", "dev", dev, "root", "netem",
                                 "delay", f"{delay_ms:g}ms", "loss", f"{loss_pct:g}%"]))
            except NetnsError as exc:
                reason = netem_available()
                raise NetnsError(f"cannot set netem on {name}: {reason or exc}") from None

    # -- teardown -------------------------------------------------------------------------------
    def _check_open(self) -> None:
        if self._closed:
            raise NetnsError(f"topology {self.tag} is closed")

    def close(self) -> None:
        """Remove every namespace this topology made (idempotent; tries all before raising)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        try:
            self._teardown()
        finally:
            self._uninstall_cleanup()

    def _teardown(self) -> None:
        errors = []
        for ns in reversed(self._made):
            try:
                _remove_ns(ns)
            except NetnsError as exc:
                errors.append(str(exc))
        if errors:
            raise NetnsError("; ".join(errors))

    def __enter__(self) -> "Topology":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            self.close()
        except NetnsError:
            if exc_type is None:
                raise
            log.exception("while closing topology %s", self.tag)

    def _install_cleanup(self) -> None:
        atexit.register(self.close)
        with _LIVE_LOCK:
            _LIVE.append(self)
        _install_sigterm()

    def _uninstall_cleanup(self) -> None:
        atexit.unregister(self.close)
        with _LIVE_LOCK:
            if self in _LIVE:
                _LIVE.remove(self)


# The process-wide SIGTERM hook: signal handlers are per process, so the live topologies are too.
_LIVE: list[Topology] = []
_LIVE_LOCK = threading.RLock()  # RLock: the SIGTERM handler may interrupt its holder


def _install_sigterm() -> None:
    """Close every live topology on SIGTERM, then die of it, if nothing else handles SIGTERM."""
    if threading.current_thread() is threading.main_thread() \
            and signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        signal.signal(signal.SIGTERM, _on_sigterm)


def _on_sigterm(signum, frame) -> None:  # noqa: ARG001 - signal signature
    try:
        with _LIVE_LOCK:
            live = list(_LIVE)
        for topo in reversed(live):  # also finishes a close() this signal interrupted
            topo._closed = True
            try:
                topo._teardown()
            except NetnsError as exc:
                log.error("%s", exc)
    finally:  # then die of SIGTERM as we would have without this handler
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        os.kill(os.getpid(), signal.SIGTERM)


def _check_name(what: str, name: str) -> None:
    if not isinstance(name, str) or _NAME.fullmatch(name) is None:
        raise NetnsError(f"{what} name {name!r}: expected 1-40 letters, digits, '-' or '_', starting with a"
                         " letter or digit")


def cleanup_stale(prefix: str) -> int:
    """Remove the namespaces of crashed runs whose names start with ``prefix``; return how many.

    A namespace is removed if the process that made it (recorded in its ``lo`` alias) is gone,
    or if it is empty and unmarked (a run killed between ``ip netns add`` and the mark) and the
    pid its name carries after the prefix (``fm<pid>-h0``), if any, is not alive: a run that is
    making its namespaces at this moment is not taken for a dead one. Live runs' namespaces and
    namespaces made by anything else are left alone. Processes still inside
    a removed namespace are stopped first. Deleting a namespace deletes its links, so nothing
    else is left (the root namespace never holds any of them).
    """
    if not prefix:
        raise NetnsError("cleanup_stale needs a non-empty prefix")
    if os.geteuid() != 0 or _tool("ip") is None:
        return 0  # nothing this user could have made, or remove
    removed = 0
    for ns in _list_netns():
        if not ns.startswith(prefix):
            continue
        alias, n_links = _lo_alias(ns)
        if alias is not None and alias.startswith(OWNER_MARK):
            if _owner_alive(alias):
                continue
        elif not (alias is None and n_links <= 1 and not _ns_pids(ns)):
            continue  # not ours
        elif (m := re.match(re.escape(prefix) + r"([0-9]+)", ns)) is not None and _running(int(m.group(1))):
            continue  # unmarked yet: its run is still setting it up
        _remove_ns(ns)
        removed += 1
        log.info("removed stale network namespace %s", ns)
    return removed
