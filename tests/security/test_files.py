"""The run's security files and the generated ACL, without a router."""

from __future__ import annotations

import stat

import pytest

from agents import wire
from agents.transport import Credentials
from deploy.security import (FIXED_ROLES, ROUTER_ROLE, SecurityError, acl_config, grants, load_router_config,
                             make_run_security, roles)


def _mode(path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


@pytest.mark.parametrize("tls", [False, True])
def test_credentials_are_private(tmp_path, scenario, tls):
    sec = make_run_security(tmp_path / "run", scenario, listen=["tcp/127.0.0.1:7447"], tls=tls)
    cred_dir = sec.credentials_dir
    assert _mode(cred_dir) == 0o700
    files = sorted(cred_dir.iterdir())
    assert files, "no credentials written"
    assert {p.name: _mode(p) for p in files} == {p.name: 0o600 for p in files}
    assert _mode(sec.router_config_path) == 0o600
    assert set(sec.credentials) == set(roles(scenario))
    for role, path in sec.credentials.items():
        assert path.parent == cred_dir
        creds = Credentials.load(path)
        assert creds.user == role
        assert (creds.cert is not None) == tls
        if tls:
            assert _mode(cred_dir / f"{role}.key") == 0o600


def test_credentials_stay_private_under_a_permissive_umask(tmp_path, scenario):
    import os

    old = os.umask(0)
    try:
        sec = make_run_security(tmp_path / "run", scenario, listen=["tcp/127.0.0.1:7447"])
    finally:
        os.umask(old)
    assert all(_mode(p) == 0o600 for p in sec.credentials_dir.iterdir())
    assert _mode(sec.credentials_dir) == 0o700


def test_passwords_are_random_and_in_the_dictionary(tmp_path, scenario):
    a = make_run_security(tmp_path / "a", scenario, listen=["tcp/127.0.0.1:7447"])
    b = make_run_security(tmp_path / "b", scenario, listen=["tcp/127.0.0.1:7447"])
    lines = dict(line.split(":", 1) for line in a.dictionary_path.read_text().splitlines())
    assert set(lines) == set(roles(scenario)) | {ROUTER_ROLE}
    passwords = list(lines.values())
    assert len(set(passwords)) == len(passwords)
    assert all(len(p) >= 32 for p in passwords)
    for role in roles(scenario):
        assert a.credentials_for(role).password == lines[role]
        assert a.credentials_for(role).password != b.credentials_for(role).password


def test_router_config_is_loadable_json5(tmp_path, scenario):
    import zenoh

    sec = make_run_security(tmp_path / "run", scenario, listen=["tcp/127.0.0.1:7447"])
    zenoh.Config.from_file(str(sec.router_config_path))  # what `formation router --config` does
    config = load_router_config(sec.router_config_path)
    assert config["mode"] == "router"
    assert config["access_control"]["default_permission"] == "deny"
    assert config["transport"]["auth"]["usrpwd"]["dictionary_file"] == str(sec.dictionary_path)
    assert "password" not in config["transport"]["auth"]["usrpwd"]  # it connects to no router
    assert not config["id"].startswith("0")


def _rules_of(acl: dict, role: str, message: str, flow: str) -> set[str]:
    by_id = {r["id"]: r for r in acl["rules"]}
    (policy,) = [p for p in acl["policies"] if role in p["subjects"]]
    return {ke for rid in policy["rules"] for ke in by_id[rid]["key_exprs"]
            if message in by_id[rid]["messages"] and flow in by_id[rid]["flows"]}


def test_acl_follows_the_chain_graph(scenario):
    fleet = scenario.spec.fleet
    acl = acl_config(scenario, {r: r for r in roles(scenario)}, tls=False)
    assert acl["enabled"] and acl["default_permission"] == "deny"
    expect = {
        1: {wire.frame_key(fleet), wire.estimate_key(fleet, 2), wire.leader_key(fleet), wire.ctl_robot_key(fleet, 1)},
        2: {wire.frame_key(fleet), wire.estimate_key(fleet, 1), wire.estimate_key(fleet, 3),
            wire.ctl_robot_key(fleet, 2)},
        3: {wire.frame_key(fleet), wire.estimate_key(fleet, 2), wire.ctl_robot_key(fleet, 3)},
    }
    for i, keys in expect.items():
        role = f"follower-{i}"
        assert _rules_of(acl, role, "declare_subscriber", "ingress") == keys
        assert _rules_of(acl, role, "put", "egress") == keys
        assert _rules_of(acl, role, "put", "ingress") == {
            wire.estimate_key(fleet, i), wire.cmd_key(fleet, i), wire.telemetry_key(fleet, i)}
        assert _rules_of(acl, role, "liveliness_token", "ingress") == {wire.alive_key(fleet, i)}
    assert _rules_of(acl, "dashboard", "put", "ingress") == {f"{wire.fleet_prefix(fleet)}/ctl/robot/*",
                                                             wire.ctl_mocap_key(fleet)}
    assert _rules_of(acl, "recorder", "put", "ingress") == set()
    assert _rules_of(acl, "admin", "put", "ingress") == set()
    assert _rules_of(acl, "monitor", "put", "ingress") == set()
    assert _rules_of(acl, "injector", "put", "ingress") == {wire.all_key(fleet)}
    assert _rules_of(acl, "admin", "query", "ingress") == {"@/**"}
    assert _rules_of(acl, "leader", "declare_liveliness_subscriber", "ingress") == set()


def test_acl_subjects(scenario):
    users = {r: r for r in roles(scenario)}
    by_id = {s["id"]: s for s in acl_config(scenario, users, tls=False)["subjects"]}
    assert by_id["follower-1"] == {"id": "follower-1", "usernames": ["follower-1"]}
    by_id = {s["id"]: s for s in acl_config(scenario, users, tls=True)["subjects"]}
    assert by_id["follower-1"] == {"id": "follower-1", "usernames": ["follower-1"], "cert_common_names": ["follower-1"]}
    assert by_id[ROUTER_ROLE] == {"id": ROUTER_ROLE, "cert_common_names": [ROUTER_ROLE]}
    by_id = {s["id"]: s for s in acl_config(scenario, None, tls=True)["subjects"]}
    assert by_id["dashboard"] == {"id": "dashboard", "cert_common_names": ["dashboard"]}
    with pytest.raises(SecurityError):
        acl_config(scenario, None, tls=False)
    with pytest.raises(SecurityError, match="no user name"):
        acl_config(scenario, {"leader": "leader"}, tls=False)


def test_every_role_has_a_grant(scenario):
    assert set(grants(scenario)) == ({f"follower-{i}" for i in (1, 2, 3)} | set(FIXED_ROLES)
                                     | {f"driver-{i}" for i in (0, 1, 2, 3)})
    assert "injector" in FIXED_ROLES and "monitor" in FIXED_ROLES


@pytest.mark.parametrize("endpoint", ["127.0.0.1:7447", "udp/127.0.0.1:7447", "tcp/127.0.0.1", "tls/127.0.0.1:1"])
def test_bad_endpoints_are_refused(tmp_path, scenario, endpoint):
    with pytest.raises(SecurityError):
        make_run_security(tmp_path / "run", scenario, listen=[endpoint])


def test_tls_turns_tcp_endpoints_into_tls(tmp_path, scenario):
    sec = make_run_security(tmp_path / "run", scenario, listen=["tcp/127.0.0.1:7447"], tls=True)
    assert sec.endpoints == ["tls/127.0.0.1:7447"]
    config = load_router_config(sec.router_config_path)
    assert config["listen"]["endpoints"] == ["tls/127.0.0.1:7447"]
    assert config["transport"]["link"]["protocols"] == ["tls"]
    assert config["transport"]["link"]["tls"]["enable_mtls"] is True


def test_credentials_another_user_may_not_read_are_one_line_not_a_traceback(tmp_path, monkeypatch):
    """A run under sudo writes root's credentials (a 0700 directory): `formation fault` pasted
    without sudo died of a PermissionError traceback from Path.exists() (stat: EACCES)."""
    import pathlib

    from agents.core.errors import FormationError

    path = tmp_path / "credentials" / "operator.json"
    real_stat = pathlib.Path.stat

    def stat(self, *args, **kw):
        if str(self).startswith(str(path.parent)):
            raise PermissionError(13, "Permission denied", str(self))
        return real_stat(self, *args, **kw)

    monkeypatch.setattr(pathlib.Path, "stat", stat)
    with pytest.raises(FormationError) as info:
        Credentials.load(path)
    assert str(info.value) == f"credentials {path}: [Errno 13] Permission denied: '{path}'"
