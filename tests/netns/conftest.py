"""Fixtures for the netns tests: topologies with unique tags, and child processes stopped by pid."""

from __future__ import annotations

import itertools
import os

import pytest

from deploy.netns import Topology

from .helpers import Proc

_count = itertools.count()


def new_tag() -> str:
    return f"fmt{os.getpid() % 100000}x{next(_count)}"


@pytest.fixture
def topology():
    """``topology(hosts)`` makes a Topology with a fresh tag; every one is closed at teardown."""
    made: list[Topology] = []

    def make(hosts: list[str]) -> Topology:
        topo = Topology(new_tag(), hosts)
        made.append(topo)
        return topo

    yield make
    for topo in reversed(made):
        topo.close()


@pytest.fixture
def procs(topology):  # noqa: ARG001 - depends on topology so that processes stop before it closes
    """``procs(argv)`` starts a Proc; all are stopped (SIGTERM, then SIGKILL) at teardown."""
    started: list[Proc] = []

    def start(argv: list[str]) -> Proc:
        p = Proc(argv)
        started.append(p)
        return p

    yield start
    for p in reversed(started):
        p.stop()
