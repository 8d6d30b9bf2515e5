"""Per-run security: credentials, a local CA, and a router ACL generated from the scenario graph.

:func:`make_run_security` writes, under ``<run_dir>/credentials/`` (mode 0700, every file 0600):

* ``<role>.json`` for every role: the credentials file the processes take with
  ``--credentials`` (``{"user", "password", "ca", "cert", "key"}``, read by
  :class:`agents.transport.Credentials`);
* ``users.txt``: the router's usrpwd dictionary (``user:password`` lines, random passwords);
* with ``tls=True``: ``ca.crt``/``ca.key`` (a local CA), ``<role>.crt``/``<role>.key`` for every
  role (CN = role name, clientAuth) and ``router-<name>.crt``/``.key`` for every router (CN
  ``router``, serverAuth + clientAuth, SAN IP 127.0.0.1, DNS localhost and the listen hosts);
* ``router.json``: the credential a router uses to log into another router (multi-host).

and ``<run_dir>/router.json5`` (0600), the config for ``formation router --config``: usrpwd
on, (m)TLS with ``tls=True``, and ``access_control`` default deny with one subject per role.

Roles and what the ACL lets them do (``<p>`` = ``formation/v1/<fleet>``)::

    follower-<i>  put   <p>/robot/<i>/{estimate,cmd,telemetry}
                  sub   <p>/mocap/frame, <p>/robot/<j>/estimate for each graph neighbour j,
                        <p>/leader/state if pinned, <p>/ctl/robot/<i>
                  token <p>/alive/<i>; watches <p>/alive/**
    leader        put   <p>/leader/state, <p>/robot/0/cmd; sub <p>/mocap/frame; token <p>/alive/0
    mocap         put   <p>/mocap/frame; sub <p>/robot/*/cmd, <p>/ctl/mocap; token alive/mocap; watches
    dashboard     put   <p>/ctl/robot/*, <p>/ctl/mocap (not fault requests); sub <p>/**; token
                  alive/dashboard; watches
    recorder      sub   <p>/**; token alive/recorder; watches
    monitor       sub   <p>/mocap/frame, <p>/robot/*/telemetry; token alive/monitor; watches
    operator      put   <p>/ctl/**; sub <p>/robot/*/telemetry, <p>/faults/events; token alive/operator;
                  watches
    injector      the launcher's fault injector: the monitor's rights, sub <p>/ctl/launcher, and put
                  on every key under <p>/** (the "garbage" fault) -- the strongest credential of a run
    admin         sub   <p>/**; watches; queries the router admin space @/** (read only)
    driver-<i>    sub   <p>/robot/<i>/cmd (a real robot's base driver; i = 0 is the leader);
                  token alive/driver-<i>
    router        (another router of the run) everything under <p>/** and @/**, both ways

How zenoh 1.10's ACL behaves, and so why the rules look as they do (measured, see the tests):

* A declaration is allowed only if a rule's key expression *includes* the declared one: a
  follower declaring ``<p>/robot/*/estimate`` or ``**`` is refused (silently) unless it may read
  every estimate. The same holds for the subscriber declarations the router forwards to a
  publisher (``declare_subscriber`` egress): a publisher whose rule names only its own key never
  learns of the dashboard's ``<p>/**`` subscriber, and then drops its own samples. So every role
  that puts may see subscriber declarations under ``<p>/**`` (it learns which keys are wanted, never
  data); the data itself is filtered by ``put`` ingress (who may publish a key) and ``put`` egress
  (who may receive it), both per key.
* A router that *connects* to another authenticates itself (usrpwd or its certificate), but with
  usrpwd the router it connected to presents no user name. With TLS both present the ``router``
  certificate. Over plain TCP the connecting router can only recognise its peer by zenoh id, which
  is not a secret (it is in every sample's timestamp): a client holding any credential of the run
  that claims a peer router's id while that router is away would get router rights. Use TLS
  across machines.
* Setting a router's own usrpwd user (to log into another router) turns usrpwd on for its own
  listeners, so every router config here carries the dictionary too.
"""

from __future__ import annotations

import dataclasses
import datetime
import ipaddress
import json
import logging
import os
import re
import secrets
from dataclasses import dataclass, field
from pathlib import Path

from agents import wire
from agents.core.errors import FormationError
from agents.transport import LEASE_MS, TX_QUEUE_BATCHES, Credentials

log = logging.getLogger("formation.security")

FIXED_ROLES = ("leader", "mocap", "dashboard", "recorder", "monitor", "operator", "injector", "admin")
FOLLOWER_ROLE = "follower-{}"
# the base driver of robot i on real hardware: reads robot i's command, nothing else (no process
# of this project uses it: the simulated world reads every command as the mocap role)
DRIVER_ROLE = "driver-{}"
ROUTER_ROLE = "router"  # the identity routers of one run present to each other

ALL_MESSAGES = ("put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
                "liveliness_token", "declare_liveliness_subscriber", "liveliness_query")
ADMIN_SPACE = "@/**"
LOCAL_SCHEME = "unixsock-stream/"  # allowed beside tcp/tls: the launcher's local socket with --netns

CERT_DAYS = 30  # validity of the leaf certificates (days)
CA_DAYS = 365


class SecurityError(FormationError, ValueError):
    """A security setting that cannot be generated (bad endpoint, unknown role, ...)."""


# -- roles and what they may do -------------------------------------------------------------


def follower_role(robot: int) -> str:
    return FOLLOWER_ROLE.format(int(robot))


def driver_role(robot: int) -> str:
    return DRIVER_ROLE.format(int(robot))


def roles(scenario) -> list[str]:
    """Every role of a run: ``follower-1`` .. ``follower-N``, :data:`FIXED_ROLES`, then a base
    driver per robot, ``driver-0`` (the leader) .. ``driver-N``."""
    return ([follower_role(i) for i in range(1, scenario.n_followers + 1)] + list(FIXED_ROLES)
            + [driver_role(i) for i in range(scenario.n_followers + 1)])


def liveliness_name(role: str) -> str | None:
    """The name of the token ``alive/<name>`` a role declares (None: it declares none)."""
    if role.startswith("follower-"):
        return role.removeprefix("follower-")
    if role == "leader":
        return str(wire.LEADER_ID)
    if role == "admin":
        return None
    return role


@dataclass(frozen=True)
class Grant:
    """What one role may do. Key expressions are the exact ones the processes declare (or
    wildcards that include them)."""

    put: tuple[str, ...] = ()
    subscribe: tuple[str, ...] = ()
    token: str | None = None  # the liveliness token key it may declare
    watch: bool = False  # may watch the fleet's liveliness tokens (subscriber and get)
    admin_space: bool = False  # may query the routers' admin space (read only)


def _under(fleet: str, *parts: str) -> str:
    """A wildcard key expression under the fleet prefix, for ACL rules (e.g. ``ctl/**``)."""
    return "/".join([wire.fleet_prefix(fleet), *parts])


def grants(scenario) -> dict[str, Grant]:
    """The access of every role, from the scenario's graph (follower i reads its neighbours'
    estimates and, if pinned, the leader state; nothing else of the other robots)."""
    fleet = scenario.spec.fleet
    graph = scenario.graph
    ctl_all = _under(fleet, "ctl", "**")
    telemetry_all = _under(fleet, "robot", "*", "telemetry")
    out: dict[str, Grant] = {}
    for i in range(1, scenario.n_followers + 1):
        sub = [wire.frame_key(fleet), *(wire.estimate_key(fleet, j) for j in graph.neighbours(i))]
        if graph.is_pinned(i):
            sub.append(wire.leader_key(fleet))
        sub.append(wire.ctl_robot_key(fleet, i))
        out[follower_role(i)] = Grant(
            put=(wire.estimate_key(fleet, i), wire.cmd_key(fleet, i), wire.telemetry_key(fleet, i)),
            subscribe=tuple(sub), watch=True)
    out["leader"] = Grant(put=(wire.leader_key(fleet), wire.cmd_key(fleet, wire.LEADER_ID)),
                          subscribe=(wire.frame_key(fleet),))
    out["mocap"] = Grant(put=(wire.frame_key(fleet),), subscribe=(wire.all_cmd_key(fleet), wire.ctl_mocap_key(fleet)),
                         watch=True)
    # the panel's controls (links, formation, pause / reset) and nothing else: fault requests to
    # the launcher (kill, restart, partition, ...) are the operator's
    out["dashboard"] = Grant(put=(_under(fleet, "ctl", "robot", "*"), wire.ctl_mocap_key(fleet)),
                             subscribe=(wire.all_key(fleet),), watch=True)
    out["recorder"] = Grant(subscribe=(wire.all_key(fleet),), watch=True)
    out["monitor"] = Grant(subscribe=(wire.frame_key(fleet), telemetry_all), watch=True)
    out["operator"] = Grant(put=(ctl_all,), subscribe=(telemetry_all, wire.fault_event_key(fleet)), watch=True)
    out["injector"] = Grant(put=(wire.all_key(fleet),),
                            subscribe=(wire.frame_key(fleet), telemetry_all, wire.ctl_launcher_key(fleet)), watch=True)
    out["admin"] = Grant(subscribe=(wire.all_key(fleet),), watch=True, admin_space=True)
    for i in range(scenario.n_followers + 1):
        out[driver_role(i)] = Grant(subscribe=(wire.cmd_key(fleet, i),))
    # each role may declare its own presence token only
    for role, grant in out.items():
        name = liveliness_name(role)
        if name is not None:
            out[role] = dataclasses.replace(grant, token=wire.alive_key(fleet, name))
    return out


# -- the access_control section -------------------------------------------------------------


def _rule(rule_id: str, messages, flows, key_exprs) -> dict:
    return {"id": rule_id, "messages": list(messages), "flows": list(flows), "permission": "allow",
            "key_exprs": list(key_exprs)}


def acl_config(scenario, users: dict[str, str] | None, *, tls: bool, peer_zids: list[str] | tuple = ()) -> dict:
    """The router's ``access_control`` section: default deny, one subject per role.

    Args:
        scenario: the checked scenario (its fleet name and graph).
        users: role -> usrpwd user name (subjects match it); None: no usrpwd identities.
        tls: subjects also match the client certificate's common name (= the role name); with
            ``users`` too, a session must present both the user and the certificate of its role.
        peer_zids: zenoh ids of routers this router connects to over plain TCP (they present no
            user name to the router that opened the link; see the module docstring).

    Returns:
        A dict for the ``access_control`` key of a zenoh config.
    """
    if users is None and not tls:
        raise SecurityError("an ACL needs identities: usrpwd users, TLS certificates, or both")
    fleet = scenario.spec.fleet
    everything = wire.all_key(fleet)
    alive_all = wire.alive_prefix(fleet) + "**"
    table = grants(scenario)
    if users is not None:
        missing = sorted(set(table) - set(users))
        if missing:
            raise SecurityError(f"no user name for the roles {missing}")
    rules = [
        # publishers must learn of matching subscribers, wildcards included (module docstring)
        _rule("see-subscribers", ["declare_subscriber"], ["egress"], [everything]),
        _rule("watch-liveliness", ["declare_liveliness_subscriber", "liveliness_query"], ["ingress"], [alive_all]),
        _rule("see-liveliness", ["liveliness_token"], ["egress"], [alive_all]),
        _rule("query-admin-space", ["query"], ["ingress"], [ADMIN_SPACE]),
        _rule("read-admin-space", ["reply"], ["egress"], [ADMIN_SPACE]),
        _rule("router-link", ALL_MESSAGES, ["ingress", "egress"], [everything, ADMIN_SPACE]),
    ]
    subjects: list[dict] = []
    policies: list[dict] = []
    for role, grant in table.items():
        ids = []
        if grant.put:
            rules.append(_rule(f"{role}-put", ["put"], ["ingress"], grant.put))
            ids += [f"{role}-put", "see-subscribers"]
        if grant.subscribe:
            rules.append(_rule(f"{role}-subscribe", ["declare_subscriber"], ["ingress"], grant.subscribe))
            rules.append(_rule(f"{role}-receive", ["put", "delete"], ["egress"], grant.subscribe))
            ids += [f"{role}-subscribe", f"{role}-receive"]
        if grant.token is not None:
            rules.append(_rule(f"{role}-token", ["liveliness_token"], ["ingress"], [grant.token]))
            ids.append(f"{role}-token")
        if grant.watch:
            ids += ["watch-liveliness", "see-liveliness"]
        if grant.admin_space:
            ids += ["query-admin-space", "read-admin-space"]
        subject: dict = {"id": role}
        if users is not None:
            subject["usernames"] = [users[role]]
        if tls:
            subject["cert_common_names"] = [role]
        subjects.append(subject)
        names = [role]
        if tls and users is not None:
            # the run's local Unix socket (`run --netns`: the launcher, recorder and dashboard in
            # the root namespace) carries no certificate: the user name alone, on that link only
            subjects.append({"id": f"{role}-local", "usernames": [users[role]], "link_protocols": ["unixsock-stream"]})
            names.append(f"{role}-local")
        policies.append({"id": f"{role}-policy", "rules": ids, "subjects": names})
    router_subjects = []
    # TLS: both ends of a router link present the router certificate. Plain usrpwd: the router
    # that opened the link logs in as ROUTER_ROLE; the one it reached is known by its zid only.
    if tls:
        subjects.append({"id": ROUTER_ROLE, "cert_common_names": [ROUTER_ROLE]})
        router_subjects.append(ROUTER_ROLE)
    elif users is not None:
        subjects.append({"id": ROUTER_ROLE, "usernames": [users.get(ROUTER_ROLE, ROUTER_ROLE)]})
        router_subjects.append(ROUTER_ROLE)
    if peer_zids and not tls:
        subjects.append({"id": "peer-routers", "zids": list(peer_zids)})
        router_subjects.append("peer-routers")
    policies.append({"id": "router-policy", "rules": ["router-link"], "subjects": router_subjects})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


# -- files ----------------------------------------------------------------------------------


def _write_private(path: Path, data: bytes | str) -> Path:
    """Write a file readable by its owner only (0600), whatever the umask."""
    raw = data.encode() if isinstance(data, str) else data
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, raw)
    finally:
        os.close(fd)
    return path


def _password() -> str:
    # token_urlsafe uses A-Z a-z 0-9 - _ only: safe in "user:password" dictionary lines
    return secrets.token_urlsafe(24)


def _zid() -> str:
    """A random zenoh id: 128 bits as hex, without a leading 0 (zenoh refuses one)."""
    return format(secrets.randbits(128) | (1 << 127), "x")


def _split_endpoint(endpoint: str) -> tuple[str, str, str]:
    """``proto/host:port`` -> (proto, host, port); IPv6 hosts in brackets."""
    proto, sep, address = endpoint.partition("/")
    host, colon, port = address.rpartition(":")
    if not sep or not colon or not host or not port.isdigit():
        raise SecurityError(f"endpoint {endpoint!r} is not <proto>/<host>:<port>")
    return proto, host.strip("[]"), port


def _with_scheme(endpoint: str, tls: bool) -> str:
    if endpoint.startswith(LOCAL_SCHEME):
        return endpoint  # a Unix socket for the run's root-namespace processes: never TLS
    proto, _, _ = _split_endpoint(endpoint)
    if tls and proto == "tcp":
        return "tls/" + endpoint[len("tcp/"):]
    if proto not in ("tls", "tcp") or (proto == "tls" and not tls) or (proto == "tcp" and tls):
        raise SecurityError(f"endpoint {endpoint!r}: expected tcp/... (or tls/... with tls=True)")
    return endpoint


class _Pki:
    """A local CA that issues EC P-256 certificates (the `cryptography` package)."""

    def __init__(self, directory: Path) -> None:
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

        self.x509, self.hashes, self.serialization, self.ec = x509, hashes, serialization, ec
        self.eku, self.name_oid = ExtendedKeyUsageOID, NameOID
        self.dir = directory
        self.ca_cert_path = directory / "ca.crt"
        self.ca_key_path = directory / "ca.key"
        if self.ca_key_path.exists():
            self.ca_key = serialization.load_pem_private_key(self.ca_key_path.read_bytes(), password=None)
            self.ca_cert = x509.load_pem_x509_certificate(self.ca_cert_path.read_bytes())
        else:
            self.ca_key, self.ca_cert = self._make_ca()

    def _now(self) -> datetime.datetime:
        return datetime.datetime.now(datetime.timezone.utc)

    def _save(self, stem: str, key, cert) -> tuple[Path, Path]:
        ser = self.serialization
        key_path = _write_private(self.dir / f"{stem}.key", key.private_bytes(
            ser.Encoding.PEM, ser.PrivateFormat.PKCS8, ser.NoEncryption()))
        cert_path = _write_private(self.dir / f"{stem}.crt", cert.public_bytes(ser.Encoding.PEM))
        return cert_path, key_path

    def _make_ca(self):
        x509 = self.x509
        key = self.ec.generate_private_key(self.ec.SECP256R1())
        name = x509.Name([x509.NameAttribute(self.name_oid.COMMON_NAME, f"formation run CA {secrets.token_hex(4)}")])
        now = self._now()
        cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name).public_key(key.public_key())
                .serial_number(x509.random_serial_number())
                .not_valid_before(now - datetime.timedelta(minutes=5))
                .not_valid_after(now + datetime.timedelta(days=CA_DAYS))
                .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
                .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                             content_commitment=False, key_encipherment=False,
                                             data_encipherment=False, key_agreement=False, encipher_only=False,
                                             decipher_only=False), critical=True)
                .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
                .sign(key, self.hashes.SHA256()))
        self._save("ca", key, cert)
        return key, cert

    def issue(self, stem: str, common_name: str, *, server: bool = False, sans: list[str] = ()) -> tuple[Path, Path]:
        """A leaf certificate signed by the CA: clientAuth, plus serverAuth and SANs for a router."""
        x509 = self.x509
        key = self.ec.generate_private_key(self.ec.SECP256R1())
        now = self._now()
        usages = [self.eku.CLIENT_AUTH] + ([self.eku.SERVER_AUTH] if server else [])
        builder = (x509.CertificateBuilder()
                   .subject_name(x509.Name([x509.NameAttribute(self.name_oid.COMMON_NAME, common_name)]))
                   .issuer_name(self.ca_cert.subject).public_key(key.public_key())
                   .serial_number(x509.random_serial_number())
                   .not_valid_before(now - datetime.timedelta(minutes=5))
                   .not_valid_after(now + datetime.timedelta(days=CERT_DAYS))
                   .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                   .add_extension(x509.ExtendedKeyUsage(usages), critical=False)
                   .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(self.ca_key.public_key()),
                                  critical=False))
        if sans:
            names = []
            for host in dict.fromkeys(sans):
                try:
                    names.append(x509.IPAddress(ipaddress.ip_address(host)))
                except ValueError:
                    names.append(x509.DNSName(host))
            builder = builder.add_extension(x509.SubjectAlternativeName(names), critical=False)
        return self._save(stem, key, builder.sign(self.ca_key, self.hashes.SHA256()))


@dataclass
class RunSecurity:
    """The security files of one run (see the module docstring for the layout).

    Attributes:
        run_dir: the run directory.
        router_config_path: JSON5 config of the run's (first) router, for ``formation router --config``.
        credentials: role -> credentials JSON file (mode 0600), for ``--credentials``.
        tls: whether the routers speak TLS with mutual authentication.
        ca_path: the run CA's certificate (None without TLS).
        endpoints: where clients connect (the router's listen endpoints, ``tls/`` with TLS).
        dictionary_path: the routers' usrpwd dictionary.
        router_credentials_path: what a router uses to log into another router of the run.
        router_zids: router name -> zenoh id, of every router config written for this run.
    """

    run_dir: Path
    router_config_path: Path
    credentials: dict[str, Path]
    tls: bool
    ca_path: Path | None
    endpoints: list[str]
    dictionary_path: Path
    router_credentials_path: Path
    scenario: object = field(repr=False)
    router_zids: dict[str, str] = field(default_factory=dict)

    @property
    def credentials_dir(self) -> Path:
        return self.run_dir / "credentials"

    def credentials_for(self, role: str) -> Credentials:
        """The :class:`Credentials` of a role (for sessions opened in-process)."""
        if role not in self.credentials:
            raise SecurityError(f"unknown role {role!r}; roles: {sorted(self.credentials)}")
        return Credentials.load(self.credentials[role])

    def users(self) -> dict[str, str]:
        return {role: Credentials.load(path).user for role, path in self.credentials.items()}

    def write_router_config(self, path: str | os.PathLike, *, listen: list[str], connect: list[str] = (),
                            name: str | None = None, san: list[str] = ()) -> Path:
        """Write a router config of this run (another host's router, for instance).

        Args:
            path: where to write it (mode 0600: a router that connects holds a password).
            listen: endpoints it listens on (``tcp/host:port``; turned into ``tls/`` with TLS).
            connect: other routers of the run it links to. Over plain TCP, write the config of the
                router it connects to first: that router is then recognised by its zenoh id.
            name: the router's name in the run (default ``router-<k>``); it fixes the zenoh id.
            san: extra host names / addresses for the router certificate (TLS).

        Returns:
            The path written.
        """
        if not listen:
            raise SecurityError("a router needs at least one listen endpoint")
        listen = [_with_scheme(e, self.tls) for e in listen]
        connect = [_with_scheme(e, self.tls) for e in connect]
        name = name or f"router-{len(self.router_zids) + 1}"
        reserved = {*self.credentials, "ca", "users", "routers", ROUTER_ROLE}
        if not re.fullmatch(r"[A-Za-z0-9_\-]+", name) or name in reserved:
            raise SecurityError(f"router name {name!r}: letters, digits, '-', '_', and not a role or file name")
        peers = [z for n, z in self.router_zids.items() if n != name]
        zid = self.router_zids.setdefault(name, _zid())
        router = Credentials.load(self.router_credentials_path)
        usrpwd: dict = {"dictionary_file": str(self.dictionary_path)}
        if connect:
            # it logs into the routers it connects to; this also turns usrpwd on for its own
            # listeners, which the dictionary above answers
            usrpwd |= {"user": router.user, "password": router.password}
        transport: dict = {
            "shared_memory": {"enabled": False},
            "auth": {"usrpwd": usrpwd},
            # the lease this router announces (to the routers it links to): as agents.transport.router_config
            "link": {"tx": {"lease": LEASE_MS, "keep_alive": 4, "queue": {"size": {k: TX_QUEUE_BATCHES for k in (
                "control", "real_time", "interactive_high", "interactive_low", "data_high", "data", "data_low",
                "background")}}}},
        }
        if self.tls:
            hosts = [_split_endpoint(e)[1] for e in listen if not e.startswith(LOCAL_SCHEME)]
            sans = ["127.0.0.1", "localhost", *(h for h in hosts if h not in ("0.0.0.0", "::")), *san]
            cert, key = _Pki(self.credentials_dir).issue(name, ROUTER_ROLE, server=True, sans=sans)
            protocols = ["tls", *(["unixsock-stream"] if any(e.startswith(LOCAL_SCHEME) for e in listen) else [])]
            transport["link"] |= {"protocols": protocols, "tls": {
                "root_ca_certificate": str(self.ca_path), "enable_mtls": True, "verify_name_on_connect": True,
                "listen_certificate": str(cert), "listen_private_key": str(key),
                "connect_certificate": str(cert), "connect_private_key": str(key)}}
        config = {
            "id": zid,
            "mode": "router",
            "listen": {"endpoints": listen},
            # a host router re-links within 1 s of the router it connects to coming back
            "connect": {"endpoints": connect,
                        "retry": {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}, "delay": 0},
            "adminspace": {"enabled": True, "permissions": {"read": True, "write": False}},
            "transport": transport,
            "access_control": acl_config(self.scenario, self.users() | {ROUTER_ROLE: router.user}, tls=self.tls,
                                         peer_zids=peers if connect else ()),
        }
        path = Path(path).resolve()
        _write_private(path, "// generated by deploy/security.py: default-deny ACL from the scenario graph\n"
                       + json.dumps(config, indent=2) + "\n")
        _write_private(self.credentials_dir / "routers.json", json.dumps(self.router_zids, indent=2) + "\n")
        return path


def load_run_security(run_dir: str | os.PathLike, scenario) -> RunSecurity:
    """The :class:`RunSecurity` of a run directory written by :func:`make_run_security` (to write
    another host's router config from the same secrets, for instance)."""
    run_dir = Path(run_dir).resolve()
    cred_dir = run_dir / "credentials"
    router_config = run_dir / "router.json5"
    if not router_config.exists():
        raise SecurityError(f"{run_dir}: no router.json5 (not a run directory made by make_run_security)")
    missing = [r for r in roles(scenario) if not (cred_dir / f"{r}.json").exists()]
    if missing:
        raise SecurityError(f"{cred_dir}: no credentials for {missing} (another scenario's run?)")
    tls = (cred_dir / "ca.crt").exists()
    zids_path = cred_dir / "routers.json"
    return RunSecurity(
        run_dir=run_dir, router_config_path=router_config,
        credentials={r: cred_dir / f"{r}.json" for r in roles(scenario)}, tls=tls,
        ca_path=cred_dir / "ca.crt" if tls else None,
        endpoints=load_router_config(router_config)["listen"]["endpoints"], dictionary_path=cred_dir / "users.txt",
        router_credentials_path=cred_dir / f"{ROUTER_ROLE}.json", scenario=scenario,
        router_zids=json.loads(zids_path.read_text()) if zids_path.exists() else {})


def load_router_config(path: str | os.PathLike) -> dict:
    """A router config written here, as a dict (its ``//`` header comment dropped)."""
    text = Path(path).read_text()
    return json.loads("\n".join(line for line in text.splitlines() if not line.lstrip().startswith("//")))


def make_run_security(run_dir: str | os.PathLike, scenario, *, listen: list[str], connect: list[str] = (),
                      tls: bool = False, router_name: str = "router-1") -> RunSecurity:
    """Create the credentials, CA (with ``tls``) and router config of a run.

    Args:
        run_dir: the run directory (created if missing); files go to ``run_dir/credentials``.
        scenario: the checked scenario; the ACL follows its fleet name and graph.
        listen: the router's listen endpoints, ``tcp/host:port`` (``tls/`` is used with ``tls``).
        connect: other routers this one links to (multi-host; see
            :meth:`RunSecurity.write_router_config`).
        tls: TLS with mutual authentication; ACL subjects are then also the certificates' CNs.
        router_name: the name of this router in the run (its certificate is ``<name>.crt``).

    Returns:
        The :class:`RunSecurity` describing the files.
    """
    run_dir = Path(run_dir).resolve()  # the router and the processes run in other directories
    cred_dir = run_dir / "credentials"
    cred_dir.mkdir(parents=True, exist_ok=True)
    os.chmod(cred_dir, 0o700)
    users = {role: role for role in roles(scenario)}
    passwords = {role: _password() for role in [*users, ROUTER_ROLE]}
    dictionary = _write_private(cred_dir / "users.txt",
                                "".join(f"{user}:{passwords[user]}\n" for user in [*users, ROUTER_ROLE]))
    pki = _Pki(cred_dir) if tls else None
    credentials: dict[str, Path] = {}
    for role, user in users.items():
        data: dict = {"user": user, "password": passwords[role]}
        if pki is not None:
            cert, key = pki.issue(role, role)
            data |= {"ca": str(pki.ca_cert_path), "cert": str(cert), "key": str(key)}
        credentials[role] = _write_private(cred_dir / f"{role}.json", json.dumps(data, indent=2) + "\n")
    router_creds = _write_private(cred_dir / f"{ROUTER_ROLE}.json", json.dumps(
        {"user": ROUTER_ROLE, "password": passwords[ROUTER_ROLE]}, indent=2) + "\n")
    sec = RunSecurity(
        run_dir=run_dir, router_config_path=run_dir / "router.json5", credentials=credentials, tls=tls,
        ca_path=None if pki is None else pki.ca_cert_path, endpoints=[_with_scheme(e, tls) for e in listen],
        dictionary_path=dictionary, router_credentials_path=router_creds, scenario=scenario)
    sec.write_router_config(sec.router_config_path, listen=listen, connect=connect, name=router_name)
    log.info("run security in %s (%s, %d roles)", cred_dir, "usrpwd + mTLS" if tls else "usrpwd", len(credentials))
    return sec
