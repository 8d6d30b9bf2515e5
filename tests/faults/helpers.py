"""Run a fleet with a fault plan and read its fault report."""

from __future__ import annotations

import json
from pathlib import Path

from tests.integration.fleet import SCENARIOS, FleetRun

FORMATION = (SCENARIOS / "paper-formation.toml").read_text()
AVOIDANCE = (SCENARIOS / "paper-avoidance.toml").read_text()


def with_faults(base: str, faults: list[dict], *, edges: str | None = None) -> str:
    """A scenario text with another graph (``edges`` TOML list) and a [[faults]] plan appended."""
    text = base
    if edges is not None:
        start = text.index("edges = [")
        end = text.index("\n", start)
        text = text[:start] + f"edges = {edges}" + text[end:]
    for f in faults:
        text += "\n[[faults]]\n" + "".join(f"{k} = {json.dumps(v)}\n" for k, v in f.items())
    return text


def run_plan(tmp_path: Path, text: str, *, duration: float, speed: float = 2.0, extra: tuple[str, ...] = ()) -> dict:
    """Run the scenario headless with its fault plan; returns faults.json (report + metrics)
    plus the launcher's exit code and output."""
    scenario = tmp_path / "scenario.toml"
    scenario.write_text(text)
    run_dir = tmp_path / "run"
    pace = () if "--lockstep" in extra else ("--speed", str(speed))  # (lockstep: as fast as the robots answer)
    with FleetRun(scenario, *pace, "--duration", str(duration), *extra, run_dir=run_dir) as fleet:
        rc = fleet.wait(60 + 4 * duration / speed)
    def refuse(constant):  # faults.json is strict JSON: other tools read it
        raise AssertionError(f"{constant} in faults.json")

    out = json.loads((run_dir / "faults.json").read_text(), parse_constant=refuse)
    out["rc"] = rc
    out["lines"] = fleet.lines
    out["run_dir"] = run_dir
    out["fleet"] = fleet
    return out


def check_invariants(result: dict, r: float) -> None:
    """What must hold under every fault: no crash, no collision, no stale command driving a robot."""
    m = result["metrics"]
    assert result["rc"] == 0, "\n".join(result["lines"][-20:])
    assert m["collisions"] == 0 and m["min_distance_m"] > r, m
    assert m["stale_command_ticks"] == 0, m
    for row in result["faults"]:
        assert row["detect_s"] is not None, row  # the telemetry shows the fault
