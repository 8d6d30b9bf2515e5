"""agents.transport.Presence: a flood of made-up liveliness tokens (anyone may declare any with
--no-auth) is counted and logged once, not held without end."""

import logging

from agents.transport import Presence


def test_made_up_tokens_are_ignored_counted_and_logged_once(caplog):
    changes = []
    p = Presence("formation/v1/default/alive/", lambda name, up: changes.append((name, up)))
    with caplog.at_level(logging.WARNING, logger="agents.transport"):
        p.update("3", True)
        p.update("x" * 65, True)  # longer than any name a process of the fleet declares
        p.update("a/b", True)  # (a deeper key)
        for k in range(Presence.MAX_NAMES + 50):
            p.update(f"flood-{k}", True)
    assert len(p.alive) == Presence.MAX_NAMES and "3" in p
    assert p.ignored == 2 + 51, p.ignored
    assert len([r for r in caplog.records if "ignored" in r.getMessage()]) == 1, caplog.text
    assert ("x" * 65, True) not in changes and ("a/b", True) not in changes
    # one that is held may still go, and one that goes makes room for a real one
    p.update("flood-0", False)
    p.update("4", True)
    assert "flood-0" not in p and "4" in p and changes[-2:] == [("flood-0", False), ("4", True)]


def test_a_token_already_held_comes_and_goes_as_before():
    changes = []
    p = Presence("formation/v1/default/alive/", lambda name, up: changes.append((name, up)))
    p.update("mocap", True)
    p.update("mocap", True)  # (the same token again: no change)
    p.update("mocap", False)
    p.update("mocap", False)
    assert changes == [("mocap", True), ("mocap", False)] and p.ignored == 0
