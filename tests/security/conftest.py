"""Fixtures: the paper-formation scenario (chain graph leader -> 1, 1-2, 2-3), its run security
(usrpwd, and usrpwd + mTLS), and a real router process for each."""

from __future__ import annotations

import pytest

from deploy.scenario import load_scenario
from deploy.security import make_run_security

from .harness import PAPER_FORMATION, free_port, start_router, stop_router


@pytest.fixture(scope="session")
def scenario():
    return load_scenario(PAPER_FORMATION)


@pytest.fixture(scope="module")
def security(tmp_path_factory, scenario):
    run_dir = tmp_path_factory.mktemp("run-usrpwd")
    return make_run_security(run_dir, scenario, listen=[f"tcp/127.0.0.1:{free_port()}"])


@pytest.fixture(scope="module")
def router(security):
    r = start_router(security.router_config_path, security.endpoints[0], security.run_dir / "router.log")
    yield r
    stop_router(r)


@pytest.fixture(scope="module")
def tls_security(tmp_path_factory, scenario):
    run_dir = tmp_path_factory.mktemp("run-tls")
    return make_run_security(run_dir, scenario, listen=[f"tcp/127.0.0.1:{free_port()}"], tls=True)


@pytest.fixture(scope="module")
def tls_router(tls_security):
    r = start_router(tls_security.router_config_path, tls_security.endpoints[0], tls_security.run_dir / "router.log")
    yield r
    stop_router(r)
