"""tls=True: the router speaks TLS only and asks every client for a certificate of the run's CA;
ACL subjects are the certificates' common names (and the usrpwd user, both required)."""

from __future__ import annotations

from contextlib import ExitStack
from pathlib import Path

import pytest

from agents import wire
from agents.transport import Credentials, open_client
from deploy.security import _Pki

from .harness import Collector, open_in_subprocess, pump


def test_the_router_listens_on_tls_only(tls_security, tls_router):
    assert tls_security.endpoints[0].startswith("tls/127.0.0.1:")
    port = tls_security.endpoints[0].rsplit(":", 1)[1]
    creds = tls_security.credentials_for("follower-1")
    opened, output = open_in_subprocess([f"tcp/127.0.0.1:{port}"], {"user": creds.user, "password": creds.password})
    assert not opened, output


def test_a_client_with_the_runs_certificate_connects(tls_security, tls_router):
    creds = tls_security.credentials_for("follower-1")
    opened, output = open_in_subprocess(tls_security.endpoints, creds.__dict__)
    assert opened, output
    with open_client(tls_security.endpoints, creds, timeout_ms=3000) as s:
        assert [str(z) for z in s.info.routers_zid()] == [tls_router.zid]


def test_a_client_without_a_certificate_is_refused_by_the_router(tls_security, tls_router):
    creds = tls_security.credentials_for("follower-1")
    # it trusts the run's CA (so it accepts the router) but has no certificate of its own
    opened, output = open_in_subprocess(tls_security.endpoints, {"user": creds.user, "password": creds.password},
                                        tls={"root_ca_certificate": creds.ca, "enable_mtls": False})
    assert not opened, output
    assert "CertificateRequired" in output, output  # the alert the router sent


def test_a_certificate_from_another_ca_is_refused_by_the_router(tls_security, tls_router, tmp_path):
    creds = tls_security.credentials_for("follower-1")
    rogue_cert, rogue_key = _Pki(tmp_path).issue("follower-1", "follower-1")  # same CN, another CA
    opened, output = open_in_subprocess(tls_security.endpoints, {
        "user": creds.user, "password": creds.password, "ca": creds.ca, "cert": str(rogue_cert),
        "key": str(rogue_key)})
    assert not opened, output
    assert "UnknownCA" in output, output


def test_a_client_that_does_not_trust_the_runs_ca_does_not_connect(tls_security, tls_router, tmp_path):
    creds = tls_security.credentials_for("follower-1")
    other_ca = _Pki(tmp_path).ca_cert_path
    opened, output = open_in_subprocess(tls_security.endpoints, {**creds.__dict__, "ca": str(other_ca)})
    assert not opened, output


def test_acl_by_certificate_chain_graph(tls_security, tls_router, scenario):
    fleet = scenario.spec.fleet
    with ExitStack() as stack:
        def session(role, creds=None):
            return stack.enter_context(open_client(tls_security.endpoints, creds or tls_security.credentials_for(role),
                                                   timeout_ms=3000))
        f1, f2, f3 = session("follower-1"), session("follower-2"), session("follower-3")
        # follower 1's certificate with the dashboard's password: admitted, but no subject matches
        dash, cert1 = tls_security.credentials_for("dashboard"), tls_security.credentials_for("follower-1")
        mixed = session(None, Credentials(user=dash.user, password=dash.password, ca=cert1.ca, cert=cert1.cert,
                                          key=cert1.key))
        spy, from_1, mixed_seen = Collector(), Collector(), Collector()
        f3.declare_subscriber(f"{wire.fleet_prefix(fleet)}/robot/*/estimate", spy)
        f3.declare_subscriber("**", spy)
        f2.declare_subscriber(wire.estimate_key(fleet, 1), from_1)
        mixed.declare_subscriber(wire.estimate_key(fleet, 2), mixed_seen)
        pub_1 = f1.declare_publisher(wire.estimate_key(fleet, 1))
        pub_2 = f2.declare_publisher(wire.estimate_key(fleet, 2))
        pump([lambda: pub_1.put(b"from-1"), lambda: pub_2.put(b"from-2"),
              lambda: mixed.put(wire.estimate_key(fleet, 1), b"mixed")],
             until=lambda: from_1.count(payload=b"from-1") >= 20)
        assert spy.items == []
        assert from_1.payloads() == {b"from-1"}
        assert mixed_seen.items == []


@pytest.mark.parametrize("role", ["follower-1", "dashboard", "admin"])
def test_certificates_name_their_role(tls_security, role):
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    creds = tls_security.credentials_for(role)
    cert = x509.load_pem_x509_certificate(Path(creds.cert).read_bytes())
    ca = x509.load_pem_x509_certificate(Path(creds.ca).read_bytes())
    assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == role
    cert.verify_directly_issued_by(ca)


def test_the_router_certificate_names_loopback(tls_security):
    from cryptography import x509

    cert = x509.load_pem_x509_certificate((tls_security.credentials_dir / "router-1.crt").read_bytes())
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "localhost" in san.get_values_for_type(x509.DNSName)
    assert [str(ip) for ip in san.get_values_for_type(x509.IPAddress)] == ["127.0.0.1"]


def test_tls_credentials_dialled_on_tcp_are_told_to_dial_tls(tls_security, tls_router):
    """A --tls fleet's router dialled at tcp/ (as README's plain-TCP examples show) refuses the
    session: the line used to blame the credentials alone, which are the right ones; it now says
    to dial tls/."""
    from agents.transport import SessionRefused, StopFlag, open_client_until

    port = tls_security.endpoints[0].rsplit(":", 1)[1]
    with pytest.raises(SessionRefused, match=rf"a --tls fleet's router is dialled at tls/127\.0\.0\.1:{port}, not tcp/"):
        open_client_until([f"tcp/127.0.0.1:{port}"], tls_security.credentials_for("follower-1"),
                          StopFlag(install=False), patience_s=20.0)


def test_credentials_naming_a_missing_tls_file_are_refused_in_one_line(tls_security, tmp_path):
    """A credentials file copied without its certificate (or pointing at another machine's path):
    zenoh's handshake failed and the line said the router refused the credentials."""
    import json

    from agents.core.errors import FormationError

    creds = tls_security.credentials_for("follower-1")
    path = tmp_path / "follower-1.json"
    path.write_text(json.dumps({**creds.__dict__, "cert": str(tmp_path / "follower-1.crt")}))
    with pytest.raises(FormationError, match=rf"^credentials {path}: cert {tmp_path}/follower-1.crt: no such file"):
        Credentials.load(path)
    path.write_text(json.dumps(creds.__dict__))
    assert Credentials.load(path) == creds
