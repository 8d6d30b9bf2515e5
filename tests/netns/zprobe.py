"""A zenoh client run inside a network namespace by the netns tests (not a test module).

    zprobe.py node ENDPOINT PREFIX NAME   token PREFIX/alive/NAME; answers PREFIX/ping on PREFIX/pong/NAME
    zprobe.py watch ENDPOINT PREFIX       prints `EV PUT|DELETE NAME T` for tokens under PREFIX/alive/,
                                          `PONG NAME SEQ T` for replies, and puts PREFIX/ping every 50 ms

T is time.monotonic() (one clock for every namespace). Stops on SIGTERM.
"""

from __future__ import annotations

import sys
import threading
import time

import zenoh

from agents.transport import StopFlag, open_client

_out = threading.Lock()


def say(*words: object) -> None:
    with _out:
        print(*words, flush=True)


def node(endpoint: str, prefix: str, name: str) -> None:
    stop = StopFlag()
    with open_client([endpoint]) as s:
        pong = s.declare_publisher(f"{prefix}/pong/{name}")
        sub = s.declare_subscriber(f"{prefix}/ping", zenoh.handlers.RingChannel(64))
        token = s.liveliness().declare_token(f"{prefix}/alive/{name}")
        say("READY", name)
        while not stop:
            sample = sub.try_recv()
            if sample is None:
                stop.wait(0.005)
                continue
            pong.put(sample.payload.to_bytes())
        token.undeclare()


def watch(endpoint: str, prefix: str) -> None:
    stop = StopFlag()
    alive = f"{prefix}/alive/"

    def on_token(sample: zenoh.Sample) -> None:
        kind = "PUT" if sample.kind == zenoh.SampleKind.PUT else "DELETE"
        say("EV", kind, str(sample.key_expr)[len(alive):], repr(time.monotonic()))

    def on_pong(sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[1]
        say("PONG", name, sample.payload.to_bytes().decode(), repr(time.monotonic()))

    with open_client([endpoint]) as s:
        s.liveliness().declare_subscriber(alive + "**", on_token, history=True)
        s.declare_subscriber(f"{prefix}/pong/**", on_pong)
        ping = s.declare_publisher(f"{prefix}/ping")
        say("READY watch")
        seq = 0
        while not stop.wait(0.05):
            ping.put(str(seq).encode())
            seq += 1


if __name__ == "__main__":
    mode, *rest = sys.argv[1:]
    {"node": node, "watch": watch}[mode](*rest)
