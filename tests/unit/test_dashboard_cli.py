"""`formation dashboard` live: what it says about its credentials before and while it connects."""

from __future__ import annotations

import json
import logging

import pytest
import zenoh

from agents.transport import Credentials, StopFlag
from dashboard import app
from deploy.cli import main


def test_another_roles_credentials_are_refused_in_one_line_before_the_page_serves(tmp_path, capsys, monkeypatch):
    """With follower 1's credentials the router logs the dashboard in and its ACL lets it see
    follower 1's share and press no button, and nothing said so (README: "Live dashboard")."""

    class Served(Exception):
        pass

    def no_server(*args, **kwargs):
        raise Served  # (before the fix: the page served, and the dashboard ran on)

    monkeypatch.setattr(app, "Dashboard", no_server)
    creds = tmp_path / "follower-1.json"
    creds.write_text(json.dumps({"user": "follower-1", "password": "secret"}))
    assert main(["dashboard", "--router", "tcp/127.0.0.1:9", "--credentials", str(creds)]) == 2
    assert capsys.readouterr().err == (f"formation dashboard: error: --credentials {creds}: those of follower-1, not "
                                       "of dashboard (the router lets the dashboard's credentials receive the fleet and "
                                       "send its panel's controls)\n")
    for role in ("dashboard", "admin"):  # (the admin's: read only, for ops)
        (tmp_path / f"{role}.json").write_text(json.dumps({"user": role, "password": "secret"}))
        with pytest.raises(Served):
            main(["dashboard", "--router", "tcp/127.0.0.1:9", "--credentials", str(tmp_path / f"{role}.json")])


class _Dash:
    def __init__(self):
        self.texts = []

    def set_connection(self, up, text):
        self.texts.append(text)


def _run_live_refused(monkeypatch, creds, listening: bool, endpoint: str = "tcp/127.0.0.1:9"):
    """One failed attempt of run_live, against a router that refuses the session (``listening``)
    or none; the panel's texts."""
    from agents import transport

    stop = StopFlag()

    def fails(*args, **kwargs):
        stop.set()
        raise zenoh.ZError(f"Unable to connect to any of [Single({endpoint})]. Timeout! at "
                           "/root/.cargo/git/checkouts/zenoh-9c599d5ef3e0480e/cc83980/zenoh/src/net/runtime/"
                           "orchestrator.rs:388.")

    monkeypatch.setattr(app, "open_client", fails)
    monkeypatch.setattr(transport, "_listening", lambda endpoints: endpoints[0] if listening else None)
    monkeypatch.setattr(transport, "_probe", lambda endpoints, creds: "refused")
    dash = _Dash()
    app.run_live(dash, [endpoint], creds, stop)
    return dash.texts


def test_a_router_that_refuses_the_dashboard_is_said_to_refuse_it_and_why(monkeypatch, caplog, tmp_path):
    """Without --credentials, or with a --tls fleet's credentials dialling tcp/, a router of the
    fleet refuses the dashboard, which said only "router unreachable ... Timeout! at
    /root/.cargo/.../orchestrator.rs:388.": the router looked down. It now says what the robots
    say (agents.transport.open_client_until), in its log and its panel, and goes on retrying."""
    with caplog.at_level(logging.WARNING):
        texts = _run_live_refused(monkeypatch, Credentials(), listening=True)
    assert texts == ["the router at tcp/127.0.0.1:9 refused the session: no credentials given (--credentials FILE, "
                     "from the run's credentials directory): retrying every 1 s (attempt 1)"]
    assert caplog.messages == texts
    for name in ("ca", "cert", "key"):
        (tmp_path / name).write_text("")
    tls = Credentials(user="dashboard", password="x", ca=str(tmp_path / "ca"), cert=str(tmp_path / "cert"),
                      key=str(tmp_path / "key"))
    texts = _run_live_refused(monkeypatch, tls, listening=True, endpoint="tcp/127.0.0.1:7447")
    assert "a --tls fleet's router is dialled at tls/127.0.0.1:7447, not tcp/" in texts[0]
    caplog.clear()
    with caplog.at_level(logging.WARNING):  # no router at all: unreachable, and zenoh's reason without its source line
        texts = _run_live_refused(monkeypatch, Credentials(), listening=False)
    assert texts == ["router unreachable at tcp/127.0.0.1:9: retrying every 1 s (attempt 1)"]
    assert caplog.messages == [texts[0] + ": Unable to connect to any of [Single(tcp/127.0.0.1:9)]. Timeout!"]
