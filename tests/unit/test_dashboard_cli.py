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


@pytest.mark.parametrize("creds, hinted", [(Credentials(), True), (Credentials(user="dashboard", password="x"), False)])
def test_a_refused_connection_without_credentials_says_they_are_missing(monkeypatch, caplog, creds, hinted):
    """Without --credentials a router of `formation run` refuses the dashboard, which said only
    "router unreachable ... Timeout! at /root/.cargo/.../orchestrator.rs:388.": the router looked
    down."""
    stop = StopFlag()

    def refused(*args, **kwargs):
        stop.set()
        raise zenoh.ZError("Unable to connect to any of [Single(tcp/127.0.0.1:9)]. Timeout! at "
                           "/root/.cargo/git/checkouts/zenoh-9c599d5ef3e0480e/cc83980/zenoh/src/net/runtime/"
                           "orchestrator.rs:388.")

    class Dash:
        def set_connection(self, up, text):
            pass

    monkeypatch.setattr(app, "open_client", refused)
    with caplog.at_level(logging.WARNING):
        app.run_live(Dash(), ["tcp/127.0.0.1:9"], creds, stop)
    hint = "no --credentials given: the router of a `formation run` refuses a dashboard without its credentials"
    assert (hint in caplog.text) == hinted, caplog.text
    assert "Timeout!" in caplog.text and ".rs:" not in caplog.text  # (zenoh's source line: not the user's concern)
