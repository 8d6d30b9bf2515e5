"""The search of `formation bench fleet --find-max`, with the fleet measurement replaced by a
fake whose limit is known (the real measurement runs a fleet: that is `make bench`)."""

import argparse
import json

import pytest

from deploy import bench_fleet


@pytest.mark.parametrize("start,limit", [(10, 28), (22, 21), (4, 4), (1, 1), (5, 0), (10, 11)])
def test_find_max_reports_the_largest_n_that_held(monkeypatch, capsys, start, limit):
    measured = []

    def fake(n, rate, seconds):
        measured.append(n)
        return {"followers": n, "rate_hz": rate, "p99_ms": 1.0, "missed_ratio": 0.0 if n <= limit else 0.05}

    monkeypatch.setattr(bench_fleet, "measure", fake)
    assert bench_fleet.find_max(argparse.Namespace(followers=start, rate=50.0, seconds=1.0)) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["largest_n_held"] == (limit or None)
    assert out["first_n_missed"] == limit + 1
    assert len(measured) == len(set(measured))  # no N measured twice
