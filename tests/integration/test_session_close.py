"""A client's session closes within its handshake timeout when its router is gone and the port
answers TCP but never zenoh (a router that cannot come back because something else took its port,
a hung router): zenoh's close waits for the reconnection's pending handshake, which by zenoh's
default gave up after 10 s (a run whose router could not come back took that long to stop its
recorder, and the launcher's own session as long again)."""

from __future__ import annotations

import socket
import subprocess
import sys
import time

from agents.transport import OPEN_TIMEOUT_MS, open_client
from tests.support import free_port, stop_process, wait_until


def test_a_session_whose_router_port_never_answers_closes_within_the_handshake_timeout():
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = subprocess.Popen([sys.executable, "-m", "deploy.cli", "router", "--listen", endpoint],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL)
    squatter = socket.socket()
    try:
        def listening():
            with socket.socket() as s:
                return s.connect_ex(("127.0.0.1", port)) == 0

        wait_until(listening, 30, "the router's port")
        session = open_client([endpoint])
        try:
            session.declare_subscriber("formation/test/**", lambda _sample: None)
            session.liveliness().declare_token("formation/test/alive/x")
            router.kill()
            router.wait(10)
            squatter.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            squatter.bind(("127.0.0.1", port))
            squatter.listen()  # accepts into its backlog, never answers: the client's handshakes wait
            time.sleep(1.0)  # the client is reconnecting (a try every 100-200 ms)
        finally:
            started = time.monotonic()
            session.close()
            took = time.monotonic() - started
        # measured: 1.0-1.2 s (7-9 s with zenoh's default handshake timeout of 10 s)
        assert took < OPEN_TIMEOUT_MS / 1000.0 + 2.0, took
    finally:
        squatter.close()
        stop_process(router)
