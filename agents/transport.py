"""Zenoh set-up shared by every process: configs, sessions, presence, stop signals.

Every process is a zenoh *client* of a router with explicit endpoints; multicast scouting and
gossip are off, so nothing is sent anywhere but to the endpoints given. The lease a client
announces is short (1 s by default) so that a hung process is noticed fast (a killed one is
noticed at once: its TCP connection closes). Shared memory is off so that runs are hermetic.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import re
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from agents import wire
from agents.core.errors import FormationError

log = logging.getLogger(__name__)

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
LEASE_MS = 1000


@dataclass(frozen=True)
class Credentials:
    """How a client authenticates: usrpwd and/or TLS files (all optional)."""

    user: str | None = None
    password: str | None = None
    ca: str | None = None
    cert: str | None = None
    key: str | None = None

    @staticmethod
    def load(path: str | os.PathLike | None) -> "Credentials":
        """Read a credentials JSON file ({"user", "password", "ca", "cert", "key"})."""
        if path is None:
            return Credentials()
        try:  # (stat too: root's credentials of a `sudo ... --netns` run are EACCES to a user)
            if Path(path).exists() and not Path(path).is_file():  # a FIFO would block (deaf to SIGTERM)
                raise FormationError(f"credentials {path}: not a regular file")
            data = json.loads(Path(path).read_text())
            if not isinstance(data, dict):
                raise ValueError("not a JSON object")
        except (OSError, ValueError) as exc:
            raise FormationError(f"credentials {path}: {exc}") from None
        fields = {k: data.get(k) for k in ("user", "password", "ca", "cert", "key")}
        for k, v in fields.items():
            if v is not None and not isinstance(v, str):
                raise FormationError(f"credentials {path}: {k} must be a string, got {type(v).__name__}")
        for k in ("ca", "cert", "key"):  # (zenoh would fail the handshake: "refused", as for a wrong password)
            if fields[k] is not None and not Path(fields[k]).is_file():
                raise FormationError(f"credentials {path}: {k} {fields[k]}: no such file (the TLS files are read "
                                     "from where the credentials file names them)")
        return Credentials(**fields)


# The run's roles (deploy.security): a credentials file of one of these is that role's.
_FLEET_ROLE = re.compile(r"(follower|driver)-\d+|leader|mocap|dashboard|recorder|monitor|operator|injector|admin")


def check_role(path: str | os.PathLike | None, role: str, why: str, also: tuple[str, ...] = ()) -> None:
    """Refuse, in one line, credentials of another of the run's roles than ``role`` (or ``also``):
    the router would log the process in and its ACL silently give it nothing (``why`` says what it
    lacks). A user name that is no fleet role (credentials made by hand) is left to the router."""
    user = Credentials.load(path).user
    if user is not None and user not in (role, *also) and _FLEET_ROLE.fullmatch(user):
        raise FormationError(f"--credentials {path}: those of {user}, not of {role} ({why})")


# Transmission queue length per priority, in batches. Zenoh's default (2) drops express samples
# published with CongestionControl.DROP whenever its tx task is not scheduled within 1 ms, which a
# loaded 2-core machine does not guarantee (measured: ~0.3 % of samples lost). 16 batches absorb
# scheduling hiccups without letting a frozen peer's queue grow large.
TX_QUEUE_BATCHES = 16


def _base(c: zenoh.Config) -> None:
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    c.insert_json5("transport/shared_memory/enabled", "false")
    sizes = {k: TX_QUEUE_BATCHES for k in ("control", "real_time", "interactive_high", "interactive_low",
                                           "data_high", "data", "data_low", "background")}
    c.insert_json5("transport/link/tx/queue/size", json.dumps(sizes))


OPEN_TIMEOUT_MS = 2000  # a client's session handshake (see client_config)


def client_config(
    endpoints: list[str], creds: Credentials | None = None, *, lease_ms: int = LEASE_MS, timeout_ms: int = 5000
) -> zenoh.Config:
    """A client that connects only to ``endpoints`` and retries fast after a router restart."""
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", json.dumps(list(endpoints)))
    c.insert_json5("listen/endpoints", "[]")
    _base(c)
    c.insert_json5("transport/link/tx/lease", str(int(lease_ms)))
    c.insert_json5("transport/link/tx/keep_alive", "4")
    c.insert_json5("connect/timeout_ms", str(int(timeout_ms)))
    c.insert_json5("connect/retry", json.dumps({"period_init_ms": 100, "period_max_ms": 200, "period_increase_factor": 1.5}))
    # a session's handshake gives up after this (zenoh's default: 10 s). Closing a session while a
    # reconnection's handshake waits (a router gone, its port taken by something that accepts and
    # never answers, a host that hangs) waits for it: a run whose router could not come back took
    # 10 s to stop its recorder and the launcher's own session as long again (measured: close 7-9 s
    # with the default, see tests/integration/test_session_close.py). A handshake here takes milliseconds.
    c.insert_json5("transport/unicast/open_timeout", str(OPEN_TIMEOUT_MS))
    _apply_credentials(c, creds)
    return c


def _apply_credentials(c: zenoh.Config, creds: Credentials | None) -> None:
    if creds is None:
        return
    if creds.user is not None:
        c.insert_json5("transport/auth/usrpwd", json.dumps({"user": creds.user, "password": creds.password or ""}))
    if creds.cert is not None:
        c.insert_json5("transport/link/tls", json.dumps({
            "root_ca_certificate": creds.ca, "enable_mtls": True, "verify_name_on_connect": True,
            "connect_private_key": creds.key, "connect_certificate": creds.cert,
        }))


def router_config(listen: list[str], connect: list[str] | None = None, *, adminspace: bool = True) -> zenoh.Config:
    """A router listening on ``listen`` (and linked to other routers on ``connect``)."""
    c = zenoh.Config()
    c.insert_json5("mode", '"router"')
    c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    c.insert_json5("connect/endpoints", json.dumps(list(connect or [])))
    _base(c)
    c.insert_json5("scouting/delay", "0")
    # the lease this router announces to routers it links to (multi-host): a lost host is
    # noticed in about a second instead of zenoh's default 10 s
    c.insert_json5("transport/link/tx/lease", str(LEASE_MS))
    c.insert_json5("transport/link/tx/keep_alive", "4")
    if adminspace:
        c.insert_json5("adminspace", json.dumps({"enabled": True, "permissions": {"read": True, "write": False}}))
    return c


def open_client(endpoints: list[str], creds: Credentials | None = None, **kw) -> zenoh.Session:
    """Open a client session (use it as a context manager: its callback threads are not daemons)."""
    return zenoh.open(client_config(endpoints, creds, **kw))


class RouterUnreachable(FormationError):
    """No router answered at the endpoints for as long as a process was willing to wait."""


class SessionRefused(FormationError):
    """A router listens at the endpoint but refuses the session: credentials (or a TLS
    certificate) missing or not the run's."""


def _probe(endpoints: list[str], creds: "Credentials | None", **kw):
    """One try without retries and with a short handshake timeout: the session, "refused" (the
    router answered no within 0.25 s: a refusal takes about 2 ms here) or "silent"."""
    config = client_config(endpoints, creds, timeout_ms=0, **kw)
    config.insert_json5("transport/unicast/open_timeout", "500")
    started = time.monotonic()
    try:
        return zenoh.open(config)
    except zenoh.ZError:
        return "refused" if time.monotonic() - started < 0.25 else "silent"


def _listening(endpoints: list[str], timeout_s: float = 0.3) -> str | None:
    """The first tcp/ or tls/ endpoint that accepts a TCP connection, or None."""
    import socket

    for ep in endpoints:
        proto, _, addr = ep.partition("/")
        host, _, port = addr.rpartition(":")
        if proto not in ("tcp", "tls") or not port.isdigit():
            continue
        try:
            with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s):
                return ep
        except OSError:
            continue
    return None


def _refusal_reason(listener: str, creds: "Credentials | None") -> str:
    """What a refused login most likely means, for its error line."""
    if creds is None or (creds.user is None and creds.cert is None):
        return "no credentials given (--credentials FILE, from the run's credentials directory)"
    reason = f"the credentials of user {creds.user!r} (or the TLS certificate) are not this router's"
    if creds.cert is not None and listener.startswith("tcp/"):
        reason += (f" (they hold a TLS certificate: a --tls fleet's router is dialled at tls/"
                   f"{listener.partition('/')[2]}, not tcp/)")
    elif creds.cert is None and listener.startswith("tls/"):
        reason += " (a tls/ router asks for a certificate, and these credentials hold none)"
    elif creds.cert is not None:
        reason += " (or the address is not one the router's certificate names: dial it as formation hosts wrote it)"
    return reason


def refusal(endpoints: list[str], creds: "Credentials | None", **kw) -> str | None:
    """Why a router listening at ``endpoints`` refuses a session with ``creds``, in words (zenoh
    says "Timeout!" as for a router that is down), or None: none listens, or it lets the session
    in (the probe's session is closed)."""
    listener = _listening(endpoints)
    if listener is None:
        return None
    verdict = _probe(endpoints, creds, **kw)
    if isinstance(verdict, zenoh.Session):
        verdict.close()
        return None
    if verdict != "refused":
        return None
    return f"the router at {listener} refused the session: {_refusal_reason(listener, creds)}"


def unresolved_hosts(endpoints: list[str], timeout_s: float = 2.0) -> list[str]:
    """The host names of ``endpoints`` that do not resolve here (looked up for at most ``timeout_s``
    in all, in a thread: a resolver may take its time; what it has not answered by then is left out)."""
    import ipaddress
    import socket

    names = []
    for ep in endpoints:
        proto, _, addr = ep.partition("/")
        host = addr.rpartition(":")[0].strip("[]")
        if proto in ("tcp", "tls", "udp", "quic") and host:
            try:
                ipaddress.ip_address(host)
            except ValueError:
                names.append(host)
    found: list[str] = []

    def look() -> None:
        for host in names:
            try:
                socket.getaddrinfo(host, None)
            except (OSError, UnicodeError):  # (socket.gaierror is an OSError)
                found.append(host)

    if names:
        worker = threading.Thread(target=look, name="resolve", daemon=True)
        worker.start()
        worker.join(timeout_s)
    return list(found)


def open_client_until(endpoints: list[str], creds: Credentials | None, stop: "StopFlag", *,
                      patience_s: float = 30.0, attempt_ms: int = 1000, retry_level: int = logging.WARNING,
                      **kw) -> zenoh.Session | None:
    """Open a client session, retrying while the router is unreachable (it may be restarting).

    Each attempt is bounded by ``attempt_ms``, so SIGTERM is honoured within about a second even
    while no router answers (zenoh.open itself cannot be interrupted). Returns None if ``stop`` was
    set first; raises :class:`RouterUnreachable` (one line) after ``patience_s``. The first retry
    is logged at ``retry_level``: a warning for a long-lived node (its router may be restarting),
    lower for a one-shot command whose error line says it all."""
    deadline = time.monotonic() + patience_s
    where = ", ".join(endpoints)
    attempt = 0
    refused = 0
    while True:
        attempt += 1
        try:
            return zenoh.open(client_config(endpoints, creds, timeout_ms=attempt_ms, **kw))
        except zenoh.ZError as exc:
            reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            reason = reason.split(" at /", 1)[0]  # zenoh appends the Rust source location
            if stop:
                return None
            # A router that listens and refuses at once, twice running, is not busy or restarting:
            # the login failed. zenoh retries a refusal until the attempt's timeout and says
            # "Timeout!" as for a silent port, so a single try without retries tells them apart.
            listener = _listening(endpoints)
            verdict = _probe(endpoints, creds, **kw) if listener is not None else "silent"
            if isinstance(verdict, zenoh.Session):
                return verdict  # the router let us in after all (it had just come up)
            refused = refused + 1 if verdict == "refused" else 0
            if refused >= 2:
                raise SessionRefused(f"the router at {listener} refused the session: "
                                     + _refusal_reason(listener, creds)) from None
            if time.monotonic() > deadline:
                unresolved = unresolved_hosts(endpoints)  # (zenoh says "Timeout!" for a name that does not resolve)
                raise RouterUnreachable(f"no router at {where} after {attempt} attempts in {patience_s:g} s: "
                                        f"{reason}" + (f" ({', '.join(unresolved)}: no such host name here, it does "
                                                       "not resolve)" if unresolved else "")) from None
            if attempt == 1 and verdict != "refused":  # (a refusal is said once it is sure, above)
                log.log(retry_level, "router unreachable at %s (%s): retrying", where, reason)
        if stop.wait(0.1):
            return None


def run_client(args: argparse.Namespace, run: Callable[[zenoh.Session, "StopFlag"], None],
               stop: "StopFlag | None" = None) -> bool:
    """What every node's ``main`` does: install the stop signals, open its session from the
    ``--router``/``--credentials`` arguments (retrying, see :func:`open_client_until`), call
    ``run(session, stop)`` and close the session. False if stopped before a router answered.
    ``stop``: a flag of the caller's (which something else may set too), else a new one."""
    stop = StopFlag() if stop is None else stop
    session = open_client_until(endpoints_from(args), Credentials.load(args.credentials), stop)
    if session is None:
        return False
    with session:
        run(session, stop)
    return True


_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/([^?#]+)([?#].*)?$")


def endpoint_problem(text: str) -> str | None:
    """Why ``text`` is not a zenoh endpoint a client can connect to, or None. (zenoh reads a
    malformed one as an unreachable router, and a client would retry it for its whole patience.)"""
    m = _ENDPOINT.match(text)
    if m is None:
        return f"{text!r} is not a zenoh endpoint (<protocol>/<address>, e.g. tcp/127.0.0.1:7447)"
    if m.group(1) != "unixsock-stream":
        host, _, port = m.group(2).rpartition(":")
        if not host or not port.isdigit() or not 1 <= int(port) <= 65535:
            return f"{text!r}: the address needs a host and a port 1-65535 (e.g. tcp/127.0.0.1:7447)"
    return None


def _endpoint(text: str) -> str:
    problem = endpoint_problem(text)
    if problem is not None:
        raise argparse.ArgumentTypeError(problem)
    return text


def add_zenoh_args(p: argparse.ArgumentParser) -> None:
    """The options every zenoh process takes."""
    p.add_argument("--router", action="append", metavar="ENDPOINT", type=_endpoint,
                   help=f"zenoh router endpoint, repeatable (default {DEFAULT_ROUTER}, or $FORMATION_ROUTER)")
    p.add_argument("--credentials", metavar="FILE", default=os.environ.get("FORMATION_CREDENTIALS"),
                   help="JSON file with user/password and/or TLS ca/cert/key (default $FORMATION_CREDENTIALS)")


def endpoints_from(args: argparse.Namespace) -> list[str]:
    if args.router:
        return list(args.router)
    env = os.environ.get("FORMATION_ROUTER")
    endpoints = env.split(",") if env else [DEFAULT_ROUTER]
    for e in endpoints:
        if (problem := endpoint_problem(e)) is not None:
            raise FormationError(f"$FORMATION_ROUTER: {problem}")
    return endpoints


ROUTER_LOST_WARN_S = 5.0  # wall s without a router before a long-lived client (bridge, driver) says so


class RouterWatch:
    """Says when a long-lived client of the lab's (a bridge, a driver) has had no router for
    ``after_s``, and when one is back: zenoh reconnects silently, so a router stopped, or started
    again by a new `formation run` (new passwords, which refuse this process's), left a bridge
    publishing into nothing and a driver waiting without a word. ``poll()`` is cheap between its
    checks (one every ``period_s``)."""

    def __init__(self, session, who: str, where: str, log: logging.Logger, *, after_s: float = ROUTER_LOST_WARN_S,
                 period_s: float = 0.5) -> None:
        self.session, self.who, self.where, self.log = session, who, where, log
        self.after_s, self.period_s = after_s, period_s
        self.checked = -math.inf
        self.lost_at: float | None = None
        self.warned = False

    def poll(self, now: float) -> None:
        if now - self.checked < self.period_s:
            return
        self.checked = now
        if list(self.session.info.routers_zid()):
            if self.warned:
                self.log.warning("%s: the router at %s answers again", self.who, self.where)
            self.lost_at, self.warned = None, False
        elif self.lost_at is None:
            self.lost_at = now
        elif not self.warned and now - self.lost_at >= self.after_s:
            self.warned = True
            self.log.warning("%s: no router at %s for %.0f s (stopped? a new `formation run` has new credentials, "
                             "which refuse these: then start this again with the new run's)", self.who, self.where,
                             now - self.lost_at)


class StopFlag:
    """Set by SIGINT/SIGTERM; loops poll it (a thread blocked in zenoh would not see signals)."""

    def __init__(self, install: bool = True) -> None:
        self.event = threading.Event()
        self.signalled: int | None = None  # the signal that set it, if one did
        if install and threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, self._handler)
            signal.signal(signal.SIGINT, self._handler)

    def _handler(self, signum, frame) -> None:  # noqa: ARG002 - signal signature
        # Not self.event.set() here: it takes the event's lock, and the handler runs in the main
        # thread, which the signal may have interrupted inside Event.wait() holding that very lock
        # (a non-reentrant one): the process then hangs for good in its own handler. Seen once in
        # CI: a router, SIGTERMed by PR_SET_PDEATHSIG after its launcher's SIGKILL, stayed up for
        # an hour. A short thread sets the event once the main thread lets go of the lock.
        self.signalled = signum
        try:
            threading.Thread(target=self.event.set, name="stop-flag", daemon=True).start()
        except RuntimeError:  # the interpreter is shutting down: `signalled` is what is seen
            pass

    def __bool__(self) -> bool:
        return self.signalled is not None or self.event.is_set()

    is_set = __bool__

    def set(self) -> None:
        self.event.set()

    def wait(self, timeout: float | None = None) -> bool:
        if self.signalled is not None:
            return True
        return self.event.wait(timeout) or self.signalled is not None


def die_with_parent() -> None:
    """Ask the kernel to SIGTERM this process when its parent dies (Linux), so a SIGKILLed
    launcher leaves no orphans. Called in the child right after fork (Popen preexec_fn)."""
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        PR_SET_PDEATHSIG = 1
        parent = os.getppid()
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        if os.getppid() != parent:  # the parent died just before prctl: nobody will signal us
            os.kill(os.getpid(), signal.SIGTERM)
    except OSError:  # not Linux: the parent-pid check in Presence.parent_alive covers it
        pass


@dataclass
class Presence:
    """Which liveliness tokens under a prefix are alive, kept up to date by a subscriber.

    ``on_change(name, alive)`` is called from zenoh's thread on every change.

    Memory is bounded: a token no process of the fleet declares (a name longer than
    MAX_NAME_CHARS, or with a '/') is ignored, and so is a new one once MAX_NAMES are alive; both
    are counted in ``ignored`` and logged once. With authentication on, each role may declare
    its own token only (deploy/security.py); with ``--no-auth`` anyone on the router may declare
    any, and a flood of made-up tokens grew this set without end.
    """

    MAX_NAMES = 4 * wire.MAX_BODIES  # a robot's token and its driver's, the mocap, dashboard, recorder...
    MAX_NAME_CHARS = 64

    prefix: str
    on_change: Callable[[str, bool], None] | None = None
    alive: set[str] = field(default_factory=set)
    ignored: int = 0
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def attach(self, session: zenoh.Session):
        return session.liveliness().declare_subscriber(self.prefix + "**", self._sample, history=True)

    def _sample(self, sample: zenoh.Sample) -> None:
        self.update(str(sample.key_expr)[len(self.prefix):], sample.kind == zenoh.SampleKind.PUT)

    def update(self, name: str, up: bool) -> None:
        """Token ``name`` came up or went."""
        with self._lock:
            if up and name not in self.alive and (
                    len(name) > self.MAX_NAME_CHARS or "/" in name or len(self.alive) >= self.MAX_NAMES):
                self.ignored += 1
                first = self.ignored == 1
                name_shown = name[:self.MAX_NAME_CHARS]
            else:
                first = None
                changed = (name in self.alive) != up
                if up:
                    self.alive.add(name)
                else:
                    self.alive.discard(name)
        if first is not None:
            if first:
                log.warning("liveliness token %r%s ignored: no process of the fleet declares it, or %d are alive "
                            "already (ignored ones are counted, not logged again)", name_shown,
                            "..." if len(name) > self.MAX_NAME_CHARS else "", self.MAX_NAMES)
            return
        if changed and self.on_change is not None:
            self.on_change(name, up)

    def snapshot(self) -> set[str]:
        with self._lock:
            return set(self.alive)

    def __contains__(self, name: object) -> bool:
        with self._lock:
            return str(name) in self.alive
