"""usrpwd: the router refuses a session with no credentials or wrong ones, and admits the run's."""

from __future__ import annotations

import time

import pytest
import zenoh

from agents.transport import Credentials, open_client


def _refusal_time(endpoints, creds) -> float:
    t0 = time.monotonic()
    # timeout_ms=0: no retry, so the refusal is seen at once (the processes' default retries 5 s)
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        with open_client(endpoints, creds, timeout_ms=0):
            pass
    return time.monotonic() - t0


def test_the_runs_credentials_are_admitted(security, router):
    with open_client(security.endpoints, security.credentials_for("follower-1"), timeout_ms=0) as s:
        assert [str(z) for z in s.info.routers_zid()] == [router.zid]


def test_a_session_without_credentials_is_refused(security, router):
    assert _refusal_time(security.endpoints, None) < 1.0


@pytest.mark.parametrize("case", ["wrong password", "empty password", "unknown user", "another role's password"])
def test_a_session_with_wrong_credentials_is_refused(security, router, case):
    good = security.credentials_for("follower-1")
    other = security.credentials_for("dashboard")
    # the last character changed to one it is not (a fixed "x" was the right password 1 time in 64)
    wrong_last = "y" if good.password.endswith("x") else "x"
    creds = {
        "wrong password": Credentials(user=good.user, password=good.password[:-1] + wrong_last),
        "empty password": Credentials(user=good.user, password=""),
        "unknown user": Credentials(user="intruder", password=good.password),
        "another role's password": Credentials(user=good.user, password=other.password),
    }[case]
    assert creds.password != good.password or creds.user != good.user
    assert _refusal_time(security.endpoints, creds) < 1.0


def test_a_refused_session_does_not_disturb_the_router(security, router):
    _refusal_time(security.endpoints, Credentials(user="intruder", password="x"))
    with open_client(security.endpoints, security.credentials_for("admin"), timeout_ms=0) as s:
        assert [str(z) for z in s.info.routers_zid()] == [router.zid]
    assert router.proc.poll() is None


@pytest.mark.parametrize("case", ["no credentials", "wrong password"])
def test_a_refused_login_says_so_instead_of_no_router(security, router, case, caplog):
    from agents.transport import SessionRefused, StopFlag, open_client_until

    good = security.credentials_for("follower-1")
    creds = None if case == "no credentials" else Credentials(user=good.user, password=good.password + "-not")
    t0 = time.monotonic()
    with pytest.raises(SessionRefused, match=r"^the router at tcp/127\.0\.0\.1:\d+ refused the session: "
                       + ("no credentials given" if creds is None else "the credentials of user 'follower-1'")):
        open_client_until(security.endpoints, creds, StopFlag(install=False), patience_s=30.0)
    assert time.monotonic() - t0 < 10.0  # two refused attempts, not the whole patience
    # and no "router unreachable ... retrying" warning before it (the router was there all along)
    assert not [r for r in caplog.records if "unreachable" in r.getMessage()], caplog.text


def test_an_absent_router_is_still_retried_and_reported_as_unreachable(security):
    from agents.transport import RouterUnreachable, StopFlag, open_client_until
    from tests.support import free_port

    with pytest.raises(RouterUnreachable, match="no router at"):
        open_client_until([f"tcp/127.0.0.1:{free_port()}"], security.credentials_for("follower-1"),
                          StopFlag(install=False), patience_s=1.5)


def test_a_port_that_accepts_but_never_answers_is_not_taken_for_a_refused_login(security):
    """A handshake that times out (a router still starting, or not zenoh at all) is retried and
    reported as no router, not as bad credentials."""
    import socket
    import threading

    from agents.transport import RouterUnreachable, StopFlag, open_client_until

    silent = socket.socket()
    silent.bind(("127.0.0.1", 0))
    silent.listen(16)
    held: list[socket.socket] = []
    done = threading.Event()

    def accept():
        silent.settimeout(0.2)
        while not done.is_set():
            try:
                held.append(silent.accept()[0])  # accepted and never answered
            except OSError:
                continue

    thread = threading.Thread(target=accept, daemon=True)
    thread.start()
    try:
        with pytest.raises(RouterUnreachable, match="no router at"):
            open_client_until([f"tcp/127.0.0.1:{silent.getsockname()[1]}"], security.credentials_for("follower-1"),
                              StopFlag(install=False), patience_s=4.0)
    finally:
        done.set()
        thread.join(5)
        for c in held:
            c.close()
        silent.close()


def test_a_router_host_name_that_does_not_resolve_is_named_in_the_error_line():
    """A mistyped host name (`--router tcp/lab-pc0:7447`) ended, after the whole patience, in
    zenoh's "Timeout!" alone, as for a router that is not started."""
    from agents.transport import RouterUnreachable, StopFlag, open_client_until
    from tests.support import free_port

    with pytest.raises(RouterUnreachable, match=r"Timeout! \(lab-pc0\.invalid: no such host name here, it does not "
                                                r"resolve\)$"):
        open_client_until(["tcp/lab-pc0.invalid:7447"], None, StopFlag(install=False), patience_s=1.0)
    with pytest.raises(RouterUnreachable, match=r"Timeout!$"):  # an address: nothing to resolve
        open_client_until([f"tcp/127.0.0.1:{free_port()}"], None, StopFlag(install=False), patience_s=1.0)
