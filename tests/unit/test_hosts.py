"""`formation hosts`: what it writes for a lab, and the addresses it refuses (no router started)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
LAB = ROOT / "deploy" / "scenarios" / "lab-two-hosts.toml"


def _hosts(tmp_path, *hosts: str):
    return subprocess.run([sys.executable, "-m", "deploy.cli", "hosts", str(LAB), *(a for h in hosts for a in ("--host", h)),
                           "--out", str(tmp_path / "lab")], capture_output=True, text=True, timeout=60, cwd=ROOT)


@pytest.mark.parametrize("h1", ["robot-pc.lab", "192.168.1.11", "fd00::11"])
def test_a_router_per_host_and_nothing_else_at_the_top(tmp_path, h1):
    r = _hosts(tmp_path, "h0=192.168.1.10", f"h1={h1}")
    assert r.returncode == 0, r.stderr
    out = tmp_path / "lab"
    assert sorted(p.name for p in out.iterdir()) == ["credentials", "h0", "h1", "scenario.toml"]
    for host in ("h0", "h1"):
        assert (out / host / "router.json5").stat().st_mode & 0o777 == 0o600
    listen = f"tcp/[{h1}]:7447" if ":" in h1 else f"tcp/{h1}:7447"
    assert f"--listen {listen}" in (out / "h1" / "start.sh").read_text()


@pytest.mark.parametrize("bad", ["bad host", "tcp/10.0.0.1", "10.0.0.1:7447", "-lab", ""])
def test_an_address_that_is_no_ip_or_host_name_is_refused_in_one_line(tmp_path, bad):
    r = _hosts(tmp_path, "h0=192.168.1.10", f"h1={bad}")
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and r.stderr.startswith("formation hosts: error: --host "), r.stderr
    assert not (tmp_path / "lab").exists()


def test_start_sh_calls_this_formation_by_path_and_stops_if_its_router_does_not_come_up(tmp_path):
    """A venv's formation is not on PATH: the scripts used to call a bare `formation`, exit 0 and
    leave the log saying "formation: not found". Now they call this installation's by absolute
    path, and stop with a message when the command is missing or the router does not listen."""
    import socket

    from tests.support import free_port

    port = free_port()
    r = subprocess.run([sys.executable, "-m", "deploy.cli", "hosts", str(LAB), "--host", "h0=127.0.0.1", "--host",
                        "h1=127.0.0.2", "--port", str(port), "--out", str(tmp_path / "lab")],
                       capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    script = (tmp_path / "lab" / "h0" / "start.sh").read_text()
    formation = Path(sys.executable).parent / "formation"
    if formation.exists():
        assert f"{formation} router --config" in script
    with socket.socket() as squatter:  # the router's port is taken: it exits, the script says so
        squatter.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        squatter.bind(("127.0.0.1", port))
        squatter.listen()
        run = subprocess.run(["sh", str(tmp_path / "lab" / "h0" / "start.sh")], capture_output=True, text=True,
                             timeout=60)
    assert run.returncode == 1 and "start.sh: the router did not come up; router.log ends:" in run.stderr, run.stderr
    assert "Address already in use" in run.stderr
    pids = [int(x) for x in (tmp_path / "lab" / "h0" / "pids").read_text().split()]
    assert len(pids) == 1  # the router only: no robot was started
    r = subprocess.run([sys.executable, "-m", "deploy.cli", "hosts", str(LAB), "--host", "h0=127.0.0.1", "--host",
                        "h1=127.0.0.2", "--port", str(port), "--out", str(tmp_path / "lab2"), "--python",
                        "/nonexistent/formation"],
                       capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    run = subprocess.run(["sh", str(tmp_path / "lab2" / "h0" / "start.sh")], capture_output=True, text=True, timeout=60)
    assert run.returncode == 1 and run.stderr.startswith("start.sh: /nonexistent/formation not found"), run.stderr


def test_no_mocap_puts_the_bridge_and_the_drivers_where_the_scenario_places_them(tmp_path):
    """Real robots: the mocap's host gets the bridge's line in place of the simulated world, each
    robot's host a driver line per robot, as comments for the lab to complete (its tracker and
    base programs); everything else is as without --no-mocap."""
    r = subprocess.run([sys.executable, "-m", "deploy.cli", "hosts", str(LAB), "--host", "h0=192.168.1.10", "--host",
                        "h1=192.168.1.11", "--no-mocap", "--out", str(tmp_path / "lab")],
                       capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    out = tmp_path / "lab"
    creds = out / "credentials"
    scenario = out / "scenario.toml"
    h0, h1 = ((out / h / "start.sh").read_text().splitlines() for h in ("h0", "h1"))
    # lab-two-hosts: the mocap, the leader and follower 1 on h0, followers 2 and 3 on h1
    assert not any(f" mocap {scenario}" in line for line in h0 + h1)
    bridge = [line for line in h0 if " bridge " in line and "--credentials" in line]
    assert bridge == [f"# YOUR-TRACKER-PROGRAM | {_formation()} bridge {scenario} --router tcp/192.168.1.10:7447 "
                      f"--credentials {creds / 'mocap.json'} > bridge.log 2>&1 &"]
    for lines, host, robots in ((h0, "192.168.1.10", (0, 1)), (h1, "192.168.1.11", (2, 3))):
        drivers = [line for line in lines if " driver " in line and "--credentials" in line]
        assert drivers == [f"# {_formation()} driver {scenario} --id {i} --router tcp/{host}:7447 --credentials "
                           f"{creds / f'driver-{i}.json'} 2> driver-{i}.log | YOUR-BASE-PROGRAM &" for i in robots]
        assert all((creds / f"driver-{i}.json").exists() for i in robots)
    assert sum(" leader " in line for line in h0) == 1 and sum(" follower " in line for line in h1) == 2
    for host in ("h0", "h1"):  # still a valid script
        assert subprocess.run(["sh", "-n", str(out / host / "start.sh")], timeout=10).returncode == 0


def _formation() -> str:
    from deploy.hosts import default_command

    return default_command()
