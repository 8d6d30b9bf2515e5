"""Shared fixtures: scenario paths and a seeded RNG that reports its seed on failure."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

# CI (`.ci/run` sets FORMATION_CI=1) runs every property test on the same examples each time: a
# fresh clone has no example database, so a random failure there could never be replayed.
# Elsewhere hypothesis explores new examples on every run.
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("FORMATION_CI"):
    settings.load_profile("ci")

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ROOT / "deploy" / "scenarios"


@pytest.fixture(scope="session")
def scenarios_dir() -> Path:
    return SCENARIOS


@pytest.fixture
def rng(request: pytest.FixtureRequest) -> np.random.Generator:
    seed = int(os.environ.get("FORMATION_TEST_SEED", "20261213"))
    request.node.user_properties.append(("rng_seed", seed))
    return np.random.default_rng(seed)


def pytest_runtest_makereport(item, call):
    if call.when == "call" and call.excinfo is not None:
        for name, value in item.user_properties:
            if name == "rng_seed":
                print(f"\n[seeded RNG: FORMATION_TEST_SEED={value}]")
