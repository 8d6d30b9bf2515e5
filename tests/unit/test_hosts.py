"""`formation hosts`: what it writes for a lab, and the addresses it refuses (no router started)."""

from __future__ import annotations

import re
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
LAB = ROOT / "deploy" / "scenarios" / "lab-two-hosts.toml"


def _cli(argv: list[str]) -> subprocess.CompletedProcess:
    """`formation ARGV` run in this process, as subprocess.run(capture_output=True, text=True) gives
    it: its exit code, stdout and stderr (a process of its own costs a second of imports, 18 of
    these tests; `formation hosts` as a process of its own: test_hosts_writes_through_the_entry_point)."""
    import contextlib
    import io

    from deploy.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main([str(a) for a in argv])
        except SystemExit as exc:  # (argparse's errors)
            code = exc.code if isinstance(exc.code, int) else 2
    return subprocess.CompletedProcess(argv, code, out.getvalue(), err.getvalue())


def _hosts(tmp_path, *hosts: str):
    return _cli(["hosts", str(LAB), *(a for h in hosts for a in ("--host", h)),
                           "--out", str(tmp_path / "lab")])


def test_hosts_writes_through_the_entry_point(tmp_path):
    """The console script's way in, in a process of its own (the other tests call deploy.cli.main)."""
    r = subprocess.run([sys.executable, "-m", "deploy.cli", "hosts", str(LAB), "--host", "h0=192.168.1.10", "--host",
                        "h1=192.168.1.11", "--out", str(tmp_path / "lab")], capture_output=True, text=True, timeout=60,
                       cwd=ROOT)
    assert r.returncode == 0 and (tmp_path / "lab" / "h1" / "start.sh").exists(), r.stderr
    bad = subprocess.run([sys.executable, "-m", "deploy.cli", "hosts", str(LAB), "--host", "h0=0.0.0.0", "--host",
                          "h1=192.168.1.11", "--out", str(tmp_path / "bad")], capture_output=True, text=True, timeout=60,
                         cwd=ROOT)
    assert bad.returncode == 2 and bad.stderr.startswith("formation hosts: error: --host h0=0.0.0.0: "), bad.stderr


@pytest.mark.parametrize("h1", ["robot-pc.lab", "192.168.1.11", "fd00::11"])
def test_a_router_per_host_and_nothing_else_at_the_top(tmp_path, h1):
    r = _hosts(tmp_path, "h0=192.168.1.10", f"h1={h1}")
    assert r.returncode == 0, r.stderr
    out = tmp_path / "lab"
    # the directory to copy, by its path (it said "copy DIR", a name the command line has not)
    assert f"(copy {out} to the same path on every host; " in r.stdout, r.stdout
    # and the run's order, with the recorder's command line
    assert f"then: sh {out}/h0/start.sh on h0, then sh {out}/h1/start.sh on h1; to record from the first frame" \
        in r.stdout, r.stdout
    assert (f"record run.mcap --scenario {out}/scenario.toml --router tcp/192.168.1.10:7447 --credentials "
            f"{out}/credentials/recorder.json; stop each host with sh {out}/<host>/stop.sh") in r.stdout, r.stdout
    assert sorted(p.name for p in out.iterdir()) == ["credentials", "h0", "h1", "scenario.toml"]
    for host in ("h0", "h1"):
        assert (out / host / "router.json5").stat().st_mode & 0o777 == 0o600
    listen = f"tcp/[{h1}]:7447" if ":" in h1 else f"tcp/{h1}:7447"
    assert f"--listen {listen}" in (out / "h1" / "start.sh").read_text()


def test_a_duration_goes_on_the_mocap_line_and_is_refused_with_no_mocap(tmp_path):
    """(A user's trial) a run of S simulated seconds across machines meant editing start.sh."""
    r = _cli(["hosts", LAB, "--host", "h0=192.168.1.10", "--host", "h1=192.168.1.11", "--duration", "30", "--out",
              tmp_path / "lab"])
    assert r.returncode == 0, r.stderr
    mocap = [ln for ln in (tmp_path / "lab" / "h0" / "start.sh").read_text().splitlines() if " mocap " in ln]
    assert len(mocap) == 1 and "--start-timeout forever --duration 30 " in mocap[0], mocap
    bad = _cli(["hosts", LAB, "--host", "h0=192.168.1.10", "--host", "h1=192.168.1.11", "--duration", "30",
                "--no-mocap", "--out", tmp_path / "lab2"])
    assert bad.returncode == 2 and bad.stderr.startswith("formation hosts: error: --duration: with --no-mocap "), bad.stderr
    assert not (tmp_path / "lab2").exists()


def test_a_host_name_this_machine_cannot_resolve_is_written_with_a_warning(tmp_path):
    """(A user's trial) an unresolvable name was taken without a word, while localhost was
    resolved and refused: it is written as given (the lab's network may know it), with a warning.
    (.invalid never resolves: RFC 6761.)"""
    from deploy.hosts import unresolved_names

    r = _hosts(tmp_path, "h0=192.168.1.10", "h1=robot-pc.invalid")
    assert r.returncode == 0, r.stderr
    assert ("formation hosts: warning: --host h1=robot-pc.invalid: this machine cannot resolve that name; the other "
            "hosts dial it by that name") in r.stderr, r.stderr
    assert "--listen tcp/robot-pc.invalid:7447" in (tmp_path / "lab" / "h1" / "start.sh").read_text()
    assert unresolved_names({"h0": "192.168.1.10", "h1": "[fd00::11]", "h2": "localhost", "h3": "x.invalid"}) == ["h3"]


def test_with_tls_every_hosts_router_certificate_is_named_after_its_host(tmp_path):
    r = _cli(["hosts", str(LAB), "--host", "h0=192.168.1.10",
                        "--host", "h1=192.168.1.11", "--tls", "--out", str(tmp_path / "lab")])
    assert r.returncode == 0, r.stderr
    cred = tmp_path / "lab" / "credentials"
    assert sorted(p.name for p in cred.glob("router-*.crt")) == ["router-h0.crt", "router-h1.crt"]
    for host in ("h0", "h1"):
        assert f"router-{host}.crt" in (tmp_path / "lab" / host / "router.json5").read_text()


@pytest.mark.parametrize("bad", ["bad host", "tcp/10.0.0.1", "10.0.0.1:7447", "-lab", ""])
def test_an_address_that_is_no_ip_or_host_name_is_refused_in_one_line(tmp_path, bad):
    r = _hosts(tmp_path, "h0=192.168.1.10", f"h1={bad}")
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and r.stderr.startswith("formation hosts: error: --host "), r.stderr
    assert not (tmp_path / "lab").exists()


@pytest.mark.parametrize("command, error", [(" ", "names no command"), ("'/opt/venv/bin/formation", "No closing quotation")])
def test_a_python_command_the_shell_cannot_read_is_refused_in_one_line_before_anything_is_written(tmp_path, command,
                                                                                                  error):
    """A blank --python, or one with an unclosed quote, was an IndexError / ValueError traceback,
    after the credentials and the scenario were written to --out."""
    r = _cli(["hosts", str(LAB), "--host", "h0=192.168.1.10",
                        "--host", "h1=192.168.1.11", "--python", command, "--out", str(tmp_path / "lab")])
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert r.stderr.startswith("formation hosts: error: argument --python: ") and error in r.stderr, r.stderr
    assert not (tmp_path / "lab").exists()


def test_the_stop_sh_a_start_writes_runs_as_a_program_as_start_sh_does(tmp_path):
    """start.sh is written executable, and `./start.sh` works; the stop.sh it writes was not
    (mode 0644 from `cat >`), so `./stop.sh` said "Permission denied" and stopped nothing."""
    import socket

    from tests.support import free_port

    port = free_port()
    r = _cli(["hosts", str(LAB), "--host", "h0=127.0.0.1", "--host",
                        "h1=127.0.0.2", "--port", str(port), "--out", str(tmp_path / "lab")])
    assert r.returncode == 0, r.stderr
    h0 = tmp_path / "lab" / "h0"
    with socket.socket() as squatter:  # the router cannot listen: the start writes stop.sh, runs it and fails
        squatter.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        squatter.bind(("127.0.0.1", port))
        squatter.listen()
        run = subprocess.run([str(h0 / "start.sh")], capture_output=True, text=True, timeout=60)
    assert run.returncode == 1 and "start.sh: the router did not come up" in run.stderr, run.stderr
    assert (h0 / "stop.sh").stat().st_mode & 0o777 == (h0 / "start.sh").stat().st_mode & 0o777 == 0o700
    done = subprocess.run([str(h0 / "stop.sh")], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and done.stderr == "", done.stderr


def test_start_sh_calls_this_formation_by_path_and_stops_if_its_router_does_not_come_up(tmp_path):
    """A venv's formation is not on PATH: the scripts used to call a bare `formation`, exit 0 and
    leave the log saying "formation: not found". Now they call this installation's by absolute
    path, and stop with a message when the command is missing or the router does not listen."""
    import socket

    from tests.support import free_port

    port = free_port()
    r = _cli(["hosts", str(LAB), "--host", "h0=127.0.0.1", "--host",
                        "h1=127.0.0.2", "--port", str(port), "--out", str(tmp_path / "lab")])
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
    r = _cli(["hosts", str(LAB), "--host", "h0=127.0.0.1", "--host",
                        "h1=127.0.0.2", "--port", str(port), "--out", str(tmp_path / "lab2"), "--python",
                        "/nonexistent/formation"])
    assert r.returncode == 0, r.stderr
    run = subprocess.run(["sh", str(tmp_path / "lab2" / "h0" / "start.sh")], capture_output=True, text=True, timeout=60)
    assert run.returncode == 1 and run.stderr.startswith("start.sh: /nonexistent/formation not found"), run.stderr


def test_no_mocap_puts_the_bridge_and_the_drivers_where_the_scenario_places_them(tmp_path):
    """Real robots: the mocap's host gets the bridge's line in place of the simulated world, each
    robot's host a driver line per robot, as comments for the lab to complete (its tracker and
    base programs); everything else is as without --no-mocap."""
    r = _cli(["hosts", str(LAB), "--host", "h0=192.168.1.10", "--host",
                        "h1=192.168.1.11", "--no-mocap", "--out", str(tmp_path / "lab")])
    assert r.returncode == 0, r.stderr
    out = tmp_path / "lab"
    creds = out / "credentials"
    scenario = out / "scenario.toml"
    h0, h1 = ((out / h / "start.sh").read_text().splitlines() for h in ("h0", "h1"))
    # lab-two-hosts: the mocap, the leader and follower 1 on h0, followers 2 and 3 on h1
    assert not any(f" mocap {scenario}" in line for line in h0 + h1)
    bridge = [line for line in h0 + h1 if " bridge " in line and "--credentials" in line]
    # (it waits for every robot however long the other hosts take, as the simulated world does)
    # (every stream of the lab's programs to a file too: start.sh returns, as from an ssh session)
    assert bridge == [f"  {_formation()} bridge {scenario} --start-timeout forever --router tcp/192.168.1.10:7447 "
                      f"--credentials {creds / 'mocap.json'} <&4 4<&- 5>&- > bridge.log 2>&1 &"]
    assert '  $lab_group "$@" 2> tracker.log < /dev/null >&5 4<&- 5>&- &' in h0
    for lines, host, robots, tracker in ((h0, "192.168.1.10", (0, 1), True), (h1, "192.168.1.11", (2, 3), False)):
        drivers = [line for line in lines if " driver " in line and "--credentials" in line]
        assert drivers == [f"  {_formation()} driver {scenario} --id $robot --router tcp/{host}:7447 --credentials "
                           '"$credentials" 2> driver-$robot.log < /dev/null >&5 4<&- 5>&- &']
        assert [line for line in lines if ") credentials=" in line] == [
            f"    {i}) credentials={creds / f'driver-{i}.json'} ;;" for i in robots]
        assert all((creds / f"driver-{i}.json").exists() for i in robots)
        # the lab's part: a line of lab() to complete per program, this host's only
        k = lines.index("lab() {")
        assert lines[k + 1:lines.index("}", k)] == ["  :", *(["  # tracker YOUR-TRACKER-PROGRAM"] if tracker else []),
                                                    *(f"  # base {i} YOUR-BASE-PROGRAM" for i in robots)]
    assert sum(" leader " in line for line in h0) == 1 and sum(" follower " in line for line in h1) == 2
    for host in ("h0", "h1"):  # still a valid script
        assert subprocess.run(["sh", "-n", str(out / host / "start.sh")], timeout=10).returncode == 0


def _formation() -> str:
    from deploy.hosts import default_command

    return default_command()


@pytest.mark.parametrize("hosts, problem", [
    (("h0=0.0.0.0", "h1=192.168.1.11"), "--host h0=0.0.0.0: an unspecified address, which the other hosts cannot dial"),
    (("h0=127.0.0.1", "h1=192.168.1.11"), "--host h0=127.0.0.1: a loopback address, which the other hosts cannot dial"),
    (("h0=192.168.1.10", "h1=192.168.1.10"), "--host h1=192.168.1.10: the address of host h0 too"),
    (("h0=192.168.1.10", "h0=192.168.1.12", "h1=192.168.1.11"), "--host 'h0=192.168.1.12': host h0 is given twice"),
    # a mistyped IPv4 address (accepted as a host name, and each host's router could not look it up)
    (("h0=192.168.1.300", "h1=192.168.1.11"), "--host 'h0=192.168.1.300': '192.168.1.300' is no IP address"),
    (("h0=010.0.0.1", "h1=192.168.1.11"), "--host 'h0=010.0.0.1': '010.0.0.1' is no IP address"),
    (("h0=0x0a.0.0.1", "h1=192.168.1.11"), "--host 'h0=0x0a.0.0.1': '0x0a.0.0.1' is no IP address"),
    # one address written two ways
    (("h0=fd00::1", "h1=fd00:0::1"), "--host h1=fd00:0::1: the address of host h0 too"),
    (("h0=h0.lab", "h1=H0.LAB"), "--host h1=H0.LAB: the address of host h0 too"),
    (("h0=localhost", "h1=192.168.1.11"), "--host h0=localhost: a loopback address"),
])
def test_addresses_the_other_hosts_cannot_dial_are_refused(tmp_path, hosts, problem):
    """Each host's address is the one the others dial: 0.0.0.0, a loopback address beside real
    ones, or one address for two hosts gave a fleet whose routers never met, and a host given twice
    took the last address."""
    r = _hosts(tmp_path, *hosts)
    assert r.returncode == 2 and r.stderr.startswith(f"formation hosts: error: {problem}"), r.stderr
    assert not (tmp_path / "lab").exists()


def test_hosts_no_longer_in_the_scenario_go_and_a_fault_plan_gets_a_warning(tmp_path):
    """--force writes the files again: a host the scenario no longer has loses its directory (its
    start.sh would still start its processes), and a fault plan, which no launcher carries out
    across machines, gets a warning."""
    out = tmp_path / "lab"
    (out / "h2").mkdir(parents=True)
    (out / "h2" / "start.sh").write_text("#!/bin/sh\n")
    (out / "notes").mkdir()
    r = _cli(["hosts", str(LAB), "--host", "h0=192.168.1.10", "--host",
                        "h1=192.168.1.11", "--out", str(out), "--force"])
    assert r.returncode == 0, r.stderr
    assert not (out / "h2").exists() and (out / "notes").is_dir()  # (not a host's: kept)
    assert f"formation hosts: removed {out / 'h2'} (host h2 is not in $.deploy.hosts any more)" in r.stderr
    text = LAB.read_text() + '\n[[faults]]\nat = 5.0\nkind = "garbage"\nduration = 1.0\n'
    (tmp_path / "faulty.toml").write_text(text)
    r = _cli(["hosts", str(tmp_path / "faulty.toml"), "--host",
                        "h0=192.168.1.10", "--host", "h1=192.168.1.11", "--out", str(tmp_path / "f")])
    assert r.returncode == 0 and "its 1 planned fault(s) are not run across machines" in r.stderr, r.stderr


def test_a_scenario_the_run_would_warn_of_gets_the_same_warning_from_formation_hosts(tmp_path):
    """formation run and formation sim warn of a start that already collides (and the other start
    warnings of Scenario.start_warnings); formation hosts said nothing of them."""
    text = LAB.read_text() + "\n[[obstacles]]\nid = 103\nposition = [3.0, 0.1]\n"  # 0.1 m from the leader's start
    (tmp_path / "close.toml").write_text(text)
    r = _cli(["hosts", str(tmp_path / "close.toml"), "--host",
                        "h0=192.168.1.10", "--host", "h1=192.168.1.11", "--out", str(tmp_path / "f")])
    from deploy.scenario import load_scenario

    warnings = load_scenario(tmp_path / "close.toml").start_warnings()
    assert r.returncode == 0 and warnings and "the leader starts inside r = 0.33 m of obstacle 103" in warnings[0], (warnings, r.stderr)
    assert [f"formation hosts: warning: {line}" for line in warnings] == r.stderr.splitlines()[:len(warnings)]


def test_start_sh_refuses_an_edited_scenario_and_a_second_start_and_its_fleet_ignores_sighup(tmp_path):
    """The routers' access rules come from the scenario: start.sh refuses a scenario.toml edited
    after `formation hosts` (the fleet ran, with robots the ACL kept apart). Started again while its
    fleet runs, it refuses (the first run's processes were left running, out of the pids file). Its
    processes ignore SIGHUP: a terminal or ssh session that ends no longer takes the fleet with it."""
    import os
    import signal
    import time

    from tests.support import free_port

    r = _cli(["hosts", str(LAB), "--host", "h0=127.0.0.1", "--host",
                        "h1=127.0.0.2", "--port", str(free_port()), "--out", str(tmp_path / "lab")])
    assert r.returncode == 0, r.stderr
    lab = tmp_path / "lab"
    start = ["sh", str(lab / "h0" / "start.sh")]
    original = (lab / "scenario.toml").read_text()
    pids: list[int] = []
    try:
        (lab / "scenario.toml").write_text(original.replace("edges = [[1, 2], [2, 3]]", "edges = [[1, 2], [1, 3]]"))
        run = subprocess.run(start, capture_output=True, text=True, timeout=60)
        if (lab / "h0" / "pids").exists():  # (it started something after all: stopped below)
            pids = [int(x) for x in (lab / "h0" / "pids").read_text().split()]
        assert run.returncode == 1 and "start.sh: ../scenario.toml changed since formation hosts wrote" in run.stderr
        assert not pids
        (lab / "scenario.toml").write_text(original)
        run = subprocess.run(start, capture_output=True, text=True, timeout=60)
        pids = [int(x) for x in (lab / "h0" / "pids").read_text().split()]
        assert run.returncode == 0, run.stderr
        assert len(pids) == 4  # router, mocap, leader, follower 1
        again = subprocess.run(start, capture_output=True, text=True, timeout=60)
        assert again.returncode == 1 and f"this host's fleet is running (pid {pids[0]} of pids)" in again.stderr
        assert [int(x) for x in (lab / "h0" / "pids").read_text().split()] == pids
        for pid in pids:
            os.kill(pid, signal.SIGHUP)
        time.sleep(1.0)
        for pid in pids:
            os.kill(pid, 0)  # (raises if it died of the SIGHUP)
    finally:
        for pid in pids:
            try:
                os.kill(pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + 20
        for pid in pids:
            while time.monotonic() < deadline:
                try:
                    os.kill(pid, 0)
                except ProcessLookupError:
                    break
                time.sleep(0.1)
    for pid in pids:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)


def test_a_pids_file_whose_pids_are_no_longer_the_fleets_does_not_stop_a_start(tmp_path):
    """After a reboot the pids file may name processes the system has since given those numbers:
    start.sh counts only a pid with its fleet's directory in its command line (else it refused to
    start, telling the user to kill an unrelated process)."""
    import os

    r = _cli(["hosts", str(LAB), "--host", "h0=127.0.0.1", "--host",
                        "h1=127.0.0.2", "--port", "9", "--out", str(tmp_path / "lab")])
    assert r.returncode == 0, r.stderr
    h1 = tmp_path / "lab" / "h1"
    (h1 / "pids").write_text(f"{os.getpid()}\n")  # alive, but this test's, not the fleet's
    script = (h1 / "start.sh").read_text()
    probe = script[:script.index(": > pids")] + "echo passed\n"  # the checks only: start nothing
    (h1 / "probe.sh").write_text(probe)
    run = subprocess.run(["sh", str(h1 / "probe.sh")], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0 and run.stdout == "passed\n", run.stderr


def test_start_sh_empties_router_log_itself_before_it_waits_on_it(tmp_path):
    """start.sh waits for the router's first line in router.log. The file used to be emptied only
    by the router's own redirection, in its child process, so the wait could run first: on a first
    start it said "grep: router.log: No such file or directory" (seen in a lab rehearsal), and on
    a restart it could read the last run's `router:` and `link: ... up` lines and start the robots
    before this router listened. Now the script empties router.log before it starts the router."""
    fake = tmp_path / "fake-formation"  # a router that never comes up; robots that do nothing
    fake.write_text("#!/bin/sh\nif [ \"$1\" = router ]; then sleep 0.3; echo 'formation router: error: fake' >&2; "
                    "exit 1; fi\nexit 0\n")
    fake.chmod(0o755)
    r = _cli(["hosts", str(LAB), "--host", "h0=127.0.0.1", "--host",
                        "h1=127.0.0.2", "--port", "9", "--out", str(tmp_path / "lab"), "--python", str(fake)])
    assert r.returncode == 0, r.stderr
    for host in ("h0", "h1"):
        lines = (tmp_path / "lab" / host / "start.sh").read_text().splitlines()
        router = next(i for i, line in enumerate(lines) if line.startswith(f"{fake} router "))
        assert ": > router.log" in lines[:router], host
    h1 = tmp_path / "lab" / "h1"
    run = subprocess.run(["sh", str(h1 / "start.sh")], capture_output=True, text=True, timeout=60)  # a first start
    assert run.returncode == 1 and "start.sh: the router did not come up" in run.stderr, run.stderr
    assert "No such file" not in run.stderr, run.stderr
    # a restart over the last run's log: its lines are not taken for this router's
    (h1 / "router.log").write_text("router: tcp/127.0.0.2:9 0123abcd\nlink: router 4567ef up\n")
    (h1 / "pids").unlink()
    run = subprocess.run(["sh", str(h1 / "start.sh")], capture_output=True, text=True, timeout=60)
    assert run.returncode == 1 and "start.sh: the router did not come up" in run.stderr, run.stderr
    assert len((h1 / "pids").read_text().split()) == 1  # the router only: no robot was started


def test_real_robots_of_a_scenario_without_actuator_limits_get_a_warning(tmp_path):
    """"Towards real robots" with the shipped lab-two-hosts.toml (v_max = w_max = inf, as the
    paper's simulations): the drivers passed the law's commands on unsaturated (1.24 m/s in
    `formation sim` of that file, beyond a Kobuki's 0.7). `formation hosts --no-mocap`, `formation
    run --no-mocap` and `formation driver` now say so; a file with limits gets no such line."""
    warning = (f"{LAB}: [controller] v_max = inf, w_max = inf: real bases get the law's commands unsaturated (up to "
               "the wire's 1e3); set them to your bases' limits (as paper-experiment.toml does: v_max = 0.7, w_max = 3.141592653589793)")
    r = _cli(["hosts", str(LAB), "--host", "h0=192.168.1.10", "--host",
                        "h1=192.168.1.11", "--out", str(tmp_path / "lab"), "--no-mocap"])
    assert r.returncode == 0 and r.stderr.splitlines() == [f"formation hosts: warning: {warning}"], r.stderr
    r = _hosts(tmp_path / "sim", "h0=192.168.1.10", "h1=192.168.1.11")  # a simulated world: no line
    assert r.returncode == 0 and r.stderr == "", r.stderr
    driver = subprocess.Popen([sys.executable, "-m", "deploy.cli", "driver", str(LAB), "--id", "1", "--router",
                               "tcp/127.0.0.1:9"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        first = driver.stderr.readline()  # (said before it connects: then it retries its absent router)
    finally:
        driver.kill()
        driver.wait(10)
        driver.stderr.close()
    assert first.rstrip("\n").endswith(f"driver WARNING driver 1: {warning}"), first
    from deploy.scenario import load_scenario

    assert load_scenario(LAB).unsaturated_warning() == warning
    assert load_scenario(LAB.with_name("paper-experiment.toml")).unsaturated_warning() is None


def test_start_sh_refuses_a_second_start_while_a_lab_program_of_the_first_still_runs(tmp_path):
    """A driver's pid in `pids` is the lab's base program's, whose command line need not name the
    fleet's directory: start.sh's check of a running fleet missed it, and a second start would run
    a second driver and base program beside the first. A base program recorded with lab_pid is
    checked by its start time (a pid given to another process since is no fleet's)."""
    import os
    import signal
    import time

    # a router that comes up and stays, a driver that stays (start.sh stops a start whose driver ended at once),
    # robots that end at once
    fake = tmp_path / "fake-formation"
    fake.write_text("#!/bin/sh\nif [ \"$1\" = router ]; then echo 'router: up'; exec sleep 30; fi\n"
                    "if [ \"$1\" = driver ]; then exec sleep 30; fi\nexit 0\n")
    fake.chmod(0o755)
    r = _cli(["hosts", str(LAB), "--host", "h0=127.0.0.1", "--host",
                        "h1=127.0.0.2", "--port", "9", "--out", str(tmp_path / "lab"), "--python", str(fake),
                        "--no-mocap"])
    assert r.returncode == 0, r.stderr
    h0 = tmp_path / "lab" / "h0"
    _complete_lab(h0, "  base 0 sleep 30")
    pids: list[int] = []

    def start():  # (as `sh start.sh | cat`, or over ssh: it returns, the base program left on no stream of it)
        done = subprocess.run(["sh", str(h0 / "start.sh")], capture_output=True, text=True, timeout=60)
        return done.returncode, done.stderr
    try:
        code, err = start()
        pids = [int(x) for x in (h0 / "pids").read_text().split()]
        assert code == 0, err
        base = int((h0 / "lab-pids").read_text().split()[0])
        assert base in pids and len(pids) == 5  # router, leader, follower 1, robot 0's driver and base program
        for p in (p for p in pids if p != base):  # the fleet's own processes stopped; the base program left running
            try:
                os.kill(p, signal.SIGTERM)
            except ProcessLookupError:
                pass
        time.sleep(0.2)
        again = subprocess.run(["sh", str(h0 / "start.sh")], capture_output=True, text=True, timeout=60)
        assert again.returncode == 1
        assert again.stderr.strip() == (f"start.sh: this host's fleet is running (pid {base} of lab-pids, a lab "
                                        f"program): stop it first with sh {h0 / 'stop.sh'}")
        # a pid of lab-pids whose start time is another (given to another process since) is none of the fleet's
        (h0 / "lab-pids").write_text(f"{base} 1\n")
        code, err = start()
        pids += [int(x) for x in (h0 / "pids").read_text().split()]
        assert code == 0, err
    finally:
        for p in pids:
            try:
                os.kill(p, signal.SIGKILL)
            except ProcessLookupError:
                pass


def _complete_lab(hdir: Path, *programs: str) -> None:
    """What a lab does to its start.sh under --no-mocap: lines of lab() naming its programs
    (``"  base 0 PROGRAM ..."``) in place of the placeholders."""
    lines = (hdir / "start.sh").read_text().splitlines()
    k = lines.index("lab() {")
    end = lines.index("}", k)
    assert all(line.lstrip().startswith("#") for line in lines[k + 2:end]), lines[k:end]
    lines[k + 2:end] = programs
    (hdir / "start.sh").write_text("\n".join(lines) + "\n")


def _stand_in(tmp_path: Path) -> Path:
    """A formation, and a lab program, that stay until signalled: its router says it is up. A
    process (Python, not `exec sleep`) whose command line names tmp_path, so that the test finds
    every one start.sh left running."""
    fake = tmp_path / "stand-in"
    fake.write_text(f"#!{sys.executable}\nimport sys, time\nif sys.argv[1:2] == ['router']:\n"
                    "    print('router: up', flush=True)\ntime.sleep(60)\n")
    fake.chmod(0o755)
    return fake


def _running_under(path: Path) -> set[int]:
    """The live processes whose command line names path."""
    from tests.support import pid_alive

    found = set()
    for proc in Path("/proc").iterdir():
        try:
            if proc.name.isdigit() and str(path).encode() in (proc / "cmdline").read_bytes():
                found.add(int(proc.name))
        except OSError:
            pass
    return {p for p in found if pid_alive(p)}


# `sh start.sh` under a process that reaps what the script leaves, as init does on a lab host (here
# the container's pid 1 does not: a process that ended stayed a zombie, which kill does not refuse)
_INIT = """import ctypes, json, os, subprocess, sys, time
ctypes.CDLL(None).prctl(36, 1, 0, 0, 0)  # PR_SET_CHILD_SUBREAPER: the script's orphans are this process's
run = subprocess.run([*sys.argv[3:], sys.argv[2]], capture_output=True, text=True)
with open(sys.argv[1] + ".part", "w") as f:
    json.dump([run.returncode, run.stderr], f)
os.rename(sys.argv[1] + ".part", sys.argv[1])
while True:
    try:
        os.wait()
    except ChildProcessError:
        time.sleep(0.05)
"""


def _start_under_an_init(script: Path, result: Path, shell: tuple[str, ...] = ("sh",)
                         ) -> tuple[subprocess.Popen, int, str]:
    """The init process (stop it at the end), and start.sh's exit code and stderr."""
    import json

    from tests.support import wait_until

    init = subprocess.Popen([sys.executable, "-c", _INIT, str(result), str(script), *shell])
    wait_until(lambda: result.exists() or init.poll() is not None, 60, "start.sh to end")
    code, err = json.loads(result.read_text())
    return init, code, err


def _lab_scripts(tmp_path: Path, fake: Path) -> Path:
    r = _cli(["hosts", str(LAB), "--host", "h0=127.0.0.1", "--host",
                        "h1=127.0.0.2", "--port", "9", "--out", str(tmp_path / "lab"), "--python", str(fake),
                        "--no-mocap"])
    assert r.returncode == 0, r.stderr
    return tmp_path / "lab" / "h0"


@pytest.mark.parametrize("line, error", [
    ("  base 1 /nonexistent/base-program", "robot 1's base program /nonexistent/base-program not found or not "
                                           "executable (lab() of this script): nothing was started"),
    ("  base 1 no-such-base-program", "robot 1's base program no-such-base-program not found or not executable "
                                      "(lab() of this script): nothing was started"),
    ("  base 1", "robot 1's base program (none named) not found or not executable (lab() of this script): nothing "
                 "was started"),
    ("  base 2 STAND-IN", "base 2: no robot 2 runs on host h0 (its robots: 0, 1)"),
    ("  tracker /nonexistent/tracker-program", "the tracker program /nonexistent/tracker-program not found or not "
                                               "executable (lab() of this script): nothing was started"),
])
def test_a_lab_program_that_is_not_found_stops_start_sh_before_it_starts_anything(tmp_path, line, error):
    """A base program the lab named that is not on this host (not installed, a typo) was started
    at the end of start.sh in a background pipeline: the script exited 0, and the router, the
    robots and that robot's driver ran on without its base. start.sh now checks every program of
    lab() before it starts anything: one line, exit 1, no process left."""
    import os
    import signal

    fake = _stand_in(tmp_path)
    h0 = _lab_scripts(tmp_path, fake)
    tracker = [] if line.startswith("  tracker") else [f"  tracker {fake}"]  # (named once)
    _complete_lab(h0, *tracker, f"  base 0 {fake}", line.replace("STAND-IN", str(fake)))
    try:
        run = subprocess.run(["sh", str(h0 / "start.sh")], capture_output=True, text=True, timeout=60)
        assert run.returncode == 1 and run.stderr.splitlines() == [f"start.sh: {error}"], run.stderr
        assert not (h0 / "pids").exists() and not _running_under(tmp_path)
    finally:
        for p in _running_under(tmp_path):
            os.kill(p, signal.SIGKILL)


@pytest.mark.parametrize("stop", ["stop.sh", "kill"])
def test_every_process_start_sh_starts_is_in_pids_and_stop_sh_passes_over_those_gone(tmp_path, stop):
    """The tracker program (the first of its pipeline into the bridge) was in no file: `kill $(cat
    pids)` stopped the bridge and left the tracker running (one waiting for its cameras writes
    nothing, so no SIGPIPE ends it), holding the tracker for the next start. Every process that
    start.sh starts is now in pids, a lab program in lab-pids too. And `kill $(cat pids)` said "No
    such process" of a base program that had ended with its driver: each start writes stop.sh,
    which stops those still running, without a word of the others, nor a pid the system has given
    to another process since (another start time). `kill $(cat pids)` stops the host as before."""
    import os
    import signal

    from tests.support import pid_alive, wait_until

    fake = _stand_in(tmp_path)
    h0 = _lab_scripts(tmp_path, fake)
    _complete_lab(h0, f"  tracker {fake} tracker", "  base 0 cat", f"  base 1 {fake} base")  # cat: ends with its input
    other = subprocess.Popen(["sleep", "60"])  # not the fleet's: a stop line with its pid and another start time
    init = None
    try:
        init, code, err = _start_under_an_init(h0 / "start.sh", tmp_path / "start.json")
        assert code == 0 and err == "", err
        pids = [int(x) for x in (h0 / "pids").read_text().split()]
        # router, leader, follower 1; the bridge and the tracker; robot 0's driver and cat; robot 1's driver and base
        assert len(pids) == 9 and all(pid_alive(p) for p in pids)
        assert _running_under(tmp_path) - {init.pid} <= set(pids)  # (the stand-ins, and what start.sh forked)
        cmdlines = {p: Path(f"/proc/{p}/cmdline").read_bytes().split(b"\0") for p in pids}
        tracker = next(p for p, c in cmdlines.items() if c[-2:] == [b"tracker", b""])
        driver_0 = next(p for p, c in cmdlines.items() if b"driver" in c and c[c.index(b"--id") + 1] == b"0")
        assert [int(line.split()[0]) for line in (h0 / "lab-pids").read_text().splitlines()] == [
            tracker, pids[pids.index(driver_0) + 1], pids[-1]]
        os.kill(driver_0, signal.SIGTERM)  # its base program, cat, ends with its input
        wait_until(lambda: not pid_alive(pids[pids.index(driver_0) + 1]), 10, "robot 0's base program to end")
        with open(h0 / "stop.sh", "a") as script:
            script.write(f"stop {other.pid} 1\n")
        if stop == "stop.sh":
            done = subprocess.run(["sh", str(h0 / "stop.sh")], capture_output=True, text=True, timeout=60)
            assert done.returncode == 0 and done.stdout == done.stderr == "", done.stderr
            assert other.poll() is None
        else:  # as before: the two gone said so
            done = subprocess.run(["sh", "-c", "kill $(cat pids)"], capture_output=True, text=True, timeout=60,
                                  cwd=h0)
            assert done.returncode == 1 and len(re.findall("No such process", done.stderr)) == 2, done.stderr
        wait_until(lambda: not any(pid_alive(p) for p in pids), 10, "the host's processes to stop")
        assert _running_under(tmp_path) == {init.pid}
    finally:
        for p in _running_under(tmp_path):
            os.kill(p, signal.SIGKILL)
        other.kill()
        other.wait(5)
        if init is not None:
            init.kill()
            init.wait(5)


# the scripts are POSIX sh: dash (Debian's sh), and busybox's where it is installed
_SHELLS = [pytest.param(("sh",), id="sh"),
           pytest.param(("busybox", "sh"), id="busybox",
                        marks=pytest.mark.skipif(shutil.which("busybox") is None, reason="no busybox"))]


def _kill_all_under(path: Path) -> None:
    import os
    import signal

    for p in _running_under(path):
        try:
            os.kill(p, signal.SIGKILL)
        except ProcessLookupError:
            pass


@pytest.mark.parametrize("shell", _SHELLS)
@pytest.mark.parametrize("line, fails, error, log", [
    # a program found by its first word that ends at once: python3 is there, its script is not
    ("  tracker PYTHON /missing.py", "", r"the tracker program \(pid \d+\) ended at once, exit status 2; tracker.log "
                                         "ends:", "can't open file '/missing.py'"),
    ("  base 1 sh -c 'echo cannot open /dev/ttyUSB0 >&2; exit 1'", "",
     r"robot 1's base program \(pid \d+\) ended at once, exit status 1; base-1.log ends:", "cannot open /dev/ttyUSB0"),
    # its partner: robot 0's driver, which ends at once (here the stand-in formation's)
    ("", "driver --id 0", r"robot 0's driver \(pid \d+\) ended at once, exit status 1; driver-0.log ends:",
     "driver 0: refused"),
])
def test_a_lab_program_or_its_partner_that_ends_at_once_stops_the_start(tmp_path, shell, line, fails, error, log):
    """A lab program that was found but ended at once (`tracker python3 /missing.py`: the check
    looks at the first word only; a base program that cannot open its serial port) left start.sh
    exiting 0, the router and robots running with no bridge or driver. start.sh now looks again a
    second after it starts them: a lab program, or its bridge or driver, that has ended is named
    with the end of its log, and everything this start started is stopped (exit 1)."""
    from tests.support import pid_alive

    fake = _stand_in(tmp_path)
    formation = fake
    if fails:  # a formation whose `driver ... --id 0` says why and ends
        formation = tmp_path / "stand-in-formation"
        formation.write_text(f"#!/bin/sh\nif [ \"$1 $3 $4\" = '{fails}' ]; then echo 'driver 0: refused' >&2; exit 1; "
                             f"fi\nexec {fake} \"$@\"\n")
        formation.chmod(0o755)
    h0 = _lab_scripts(tmp_path, formation)
    lab = {"tracker": f"  tracker {fake} tracker", "base 0": f"  base 0 {fake} base", "base 1": f"  base 1 {fake} base"}
    if line:  # (in place of that program's line)
        lab[line.split()[0] if line.split()[0] == "tracker" else " ".join(line.split()[:2])] = line.replace(
            "PYTHON", sys.executable)
    _complete_lab(h0, *lab.values())
    try:
        run = subprocess.run([*shell, str(h0 / "start.sh")], capture_output=True, text=True, timeout=60)
        lines = run.stderr.splitlines()
        assert run.returncode == 1 and len(lines) == 3, run.stderr
        assert re.fullmatch(f"start.sh: {error}", lines[0]) and log in lines[1], run.stderr
        assert lines[2] == "start.sh: failed: stopped what it had started"
        pids = [int(x) for x in (h0 / "pids").read_text().split()]
        assert len(pids) == 9 and not any(pid_alive(p) for p in pids) and not _running_under(tmp_path)
    finally:
        _kill_all_under(tmp_path)


@pytest.mark.parametrize("shell", _SHELLS)
def test_a_start_that_fails_once_its_router_is_up_stops_what_it_had_started(tmp_path, shell):
    """A start that failed after its router was up (here the fifo between a lab program and its
    bridge cannot be made: a `set -e` error) left the router and the robots running. From the
    moment it writes stop.sh, start.sh runs it as it fails, and says so."""
    from tests.support import pid_alive

    fake = _stand_in(tmp_path)
    h0 = _lab_scripts(tmp_path, fake)
    _complete_lab(h0, f"  tracker {fake} tracker", f"  base 0 {fake} base", f"  base 1 {fake} base")
    (h0 / "lab.fifo").mkdir()  # (rm -f lab.fifo fails: a directory)
    try:
        run = subprocess.run([*shell, str(h0 / "start.sh")], capture_output=True, text=True, timeout=60)
        assert run.returncode == 1, run.stderr
        assert run.stderr.splitlines()[-1] == "start.sh: failed: stopped what it had started", run.stderr
        pids = [int(x) for x in (h0 / "pids").read_text().split()]
        assert len(pids) == 3  # router, leader, follower 1
        assert not any(pid_alive(p) for p in pids) and not _running_under(tmp_path)
    finally:
        _kill_all_under(tmp_path)


@pytest.mark.parametrize("host, line, error", [
    # a second bridge or driver beside the first (its logs truncated) passed the check
    ("h0", "  base 0 STAND-IN", "base 0: named twice in lab()"),
    ("h0", "  tracker STAND-IN", "tracker: named twice in lab()"),
    ("h0", "  base", "base: no robot named (base ROBOT PROGRAM ...; this host's robots: 0, 1)"),
    # (it said "tracker: not found", exit 127)
    ("h1", "  tracker STAND-IN", "tracker: the mocap runs on host h0, not on host h1: name the tracker program in "
                                 "lab() of h0's start.sh"),
])
def test_a_line_of_lab_named_twice_or_not_this_hosts_is_refused_before_anything_starts(tmp_path, host, line, error):
    """A line of lab() named twice (two `tracker`, two `base 0`) passed the check and started two
    bridges or two drivers; a bare `base` said "no robot  runs on host h0"; a `tracker` on a host
    that does not run the mocap said "tracker: not found". Each is now one line of the check,
    before anything starts."""
    fake = _stand_in(tmp_path)
    hdir = _lab_scripts(tmp_path, fake).parent / host
    lab = ([f"  tracker {fake}", f"  base 0 {fake}", f"  base 1 {fake}"] if host == "h0" else
           [f"  base 2 {fake}", f"  base 3 {fake}"])
    _complete_lab(hdir, *lab, line.replace("STAND-IN", str(fake)))
    try:
        run = subprocess.run(["sh", str(hdir / "start.sh")], capture_output=True, text=True, timeout=60)
        assert run.returncode == 1 and run.stderr.splitlines() == [f"start.sh: {error}"], run.stderr
        assert not (hdir / "pids").exists() and not _running_under(tmp_path)
    finally:
        _kill_all_under(tmp_path)


def test_a_lab_left_without_a_line_for_a_program_gets_a_warning_for_each(tmp_path):
    """A lab() with no tracker line on the mocap's host, or no base line for one of the host's
    robots, is no error (a rehearsal without some base), but that robot gets no driver: a warning
    line each."""
    fake = _stand_in(tmp_path)
    h0 = _lab_scripts(tmp_path, fake)
    _complete_lab(h0, f"  base 0 {fake} base")
    try:
        run = subprocess.run(["sh", str(h0 / "start.sh")], capture_output=True, text=True, timeout=60)
        assert run.returncode == 0 and run.stderr.splitlines() == [
            "start.sh: warning: lab() has no tracker line: no bridge is started, so the robots get no frames",
            "start.sh: warning: lab() has no base line for robot 1: no driver is started for it"], run.stderr
        assert len((h0 / "pids").read_text().split()) == 5  # router, leader, follower 1, robot 0's driver and base
        done = subprocess.run(["sh", str(h0 / "stop.sh")], capture_output=True, text=True, timeout=60)
        assert done.returncode == 0 and done.stderr == "", done.stderr
    finally:
        _kill_all_under(tmp_path)


@pytest.mark.parametrize("shell", _SHELLS)
def test_stop_sh_stops_the_children_of_a_lab_program_too(tmp_path, shell):
    """A lab program `sh -c '...'` (the README's way to more than one command) was the only one of
    its processes in pids and stop.sh: what it started outlived stop.sh. A lab program now leads a
    process group of its own, which stop.sh signals."""
    from tests.support import pid_alive

    fake = _stand_in(tmp_path)
    h0 = _lab_scripts(tmp_path, fake)
    _complete_lab(h0, f"  tracker {fake} tracker", f"  base 0 sh -c '{fake} child & wait'", f"  base 1 {fake} base")
    init = None
    try:
        init, code, err = _start_under_an_init(h0 / "start.sh", tmp_path / "start.json", shell)
        assert code == 0 and err == "", err
        pids = [int(x) for x in (h0 / "pids").read_text().split()]
        child = next(p for p in _running_under(tmp_path)
                     if Path(f"/proc/{p}/cmdline").read_bytes().split(b"\0")[-2:] == [b"child", b""])
        assert child not in pids
        done = subprocess.run([*shell, str(h0 / "stop.sh")], capture_output=True, text=True, timeout=60)
        assert done.returncode == 0 and done.stderr == "", done.stderr
        assert not pid_alive(child) and not any(pid_alive(p) for p in pids)
        assert _running_under(tmp_path) == {init.pid}
    finally:
        _kill_all_under(tmp_path)
        if init is not None:
            init.kill()
            init.wait(5)


@pytest.mark.parametrize("shell", _SHELLS)
def test_stop_sh_waits_for_what_it_stops_and_names_what_outlives_it(tmp_path, shell):
    """stop.sh returned while its processes still ended, so `sh stop.sh && sh start.sh` was
    refused ("this host's fleet is running"). It now waits for them (by their start times), up to
    5 s (--wait S: S), then names those still running and exits 1; `stop.sh --kill` SIGKILLs them
    then (a lab program's whole group: a `sh -c` whose child ignores SIGTERM too) and exits 0."""
    import os

    from tests.support import pid_alive

    fake = _stand_in(tmp_path)
    slow = tmp_path / "slow"  # a tracker program that takes half a second to end
    slow.write_text(f"#!{sys.executable}\nimport signal, sys, time\n"
                    "signal.signal(signal.SIGTERM, lambda *_: (time.sleep(0.5), sys.exit(0)))\ntime.sleep(60)\n")
    deaf = tmp_path / "deaf"  # a base program that ignores SIGTERM
    deaf.write_text(f"#!{sys.executable}\nimport signal, time\nsignal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
                    "time.sleep(60)\n")
    for program in (slow, deaf):
        program.chmod(0o755)
    h0 = _lab_scripts(tmp_path, fake)
    _complete_lab(h0, f"  tracker {slow}", f"  base 0 {fake} base", f"  base 1 {fake} base")
    start, stop = (f"{' '.join(shell)} {h0 / name}" for name in ("start.sh", "stop.sh"))
    try:
        run = subprocess.run([*shell, str(h0 / "start.sh")], capture_output=True, text=True, timeout=60)
        assert run.returncode == 0, run.stderr
        again = subprocess.run(["sh", "-c", f"{stop} && {start}"], capture_output=True, text=True, timeout=60)
        assert again.returncode == 0 and again.stderr == "", again.stderr
        done = subprocess.run([*shell, str(h0 / "stop.sh")], capture_output=True, text=True, timeout=60)
        assert done.returncode == 0 and done.stderr == "" and not _running_under(tmp_path), done.stderr
        script = (h0 / "start.sh").read_text()  # (lab() edited again)
        (h0 / "start.sh").write_text(script.replace(f"  tracker {slow}\n", f"  tracker {fake} tracker\n").replace(
            f"  base 0 {fake} base\n", f"  base 0 {deaf}\n").replace(
            f"  base 1 {fake} base\n", f"  base 1 sh -c '{deaf} & wait'\n"))
        run = subprocess.run([*shell, str(h0 / "start.sh")], capture_output=True, text=True, timeout=60)
        assert run.returncode == 0, run.stderr
        base, group = (int(line.split()[0]) for line in (h0 / "lab-pids").read_text().splitlines()[1:])
        deaf_child = next(p for p in _running_under(tmp_path) if os.getpgid(p) == group and p != group)
        done = subprocess.run([*shell, str(h0 / "stop.sh")], capture_output=True, text=True, timeout=60)
        deaf_named = f"pid {base} ({sys.executable} {deaf}), pid {deaf_child} ({sys.executable} {deaf})"
        assert done.returncode == 1 and done.stderr == (
            f"stop.sh: still running 5 s after SIGTERM: {deaf_named} (sh {h0 / 'stop.sh'} --kill SIGKILLs them)\n"
        ), done.stderr
        assert pid_alive(base) and pid_alive(deaf_child) and not pid_alive(group)
        refused = subprocess.run([*shell, str(h0 / "start.sh")], capture_output=True, text=True, timeout=60)
        assert refused.returncode == 1 and refused.stderr == (
            f"start.sh: this host's fleet is running (pid {base} of lab-pids, a lab program): stop it first with "
            f"sh {h0 / 'stop.sh'}\n"), refused.stderr
        (h0 / "lab-pids").write_text("")  # (the deaf child, which outlived its program, is in still-running)
        refused = subprocess.run([*shell, str(h0 / "start.sh")], capture_output=True, text=True, timeout=60)
        assert refused.returncode == 1 and refused.stderr == (
            f"start.sh: this host's fleet is running (pid {base} of still-running, left running by stop.sh): stop it "
            f"first with sh {h0 / 'stop.sh'}\n"), refused.stderr
        for argv, said in ((["-9"], "unknown argument -9: give --kill (SIGKILL what is still running after the "
                                    "wait) and --wait S (the seconds to wait after SIGTERM, default 5)"),
                           (["--kill", "--wait"], "--wait needs a whole number of seconds, got ''"),
                           (["--wait", "0.5"], "--wait needs a whole number of seconds, got '0.5'")):
            wrong = subprocess.run([*shell, str(h0 / "stop.sh"), *argv], capture_output=True, text=True, timeout=60)
            assert wrong.returncode == 2 and wrong.stderr == f"stop.sh: {said}\n" and pid_alive(base), wrong.stderr
        t0 = time.monotonic()
        done = subprocess.run([*shell, str(h0 / "stop.sh"), "--kill", "--wait", "1"], capture_output=True, text=True,
                              timeout=60)
        assert done.returncode == 0 and done.stderr == (
            f"stop.sh: SIGKILLed, still running 1 s after SIGTERM: {deaf_named}\n"), done.stderr
        assert 1.0 <= time.monotonic() - t0 < 4.5  # (--wait 1: not the default 5 s)
        assert not _running_under(tmp_path)
        again = subprocess.run(["sh", "-c", f"{stop} --kill && {start}"], capture_output=True, text=True, timeout=60)
        assert again.returncode == 0 and again.stderr == "", again.stderr  # (nothing left to kill: no word)
    finally:
        _kill_all_under(tmp_path)


@pytest.mark.parametrize("shell", _SHELLS)
@pytest.mark.skipif(shutil.which("script") is None, reason="no script (util-linux) for a terminal")
def test_start_sh_under_job_control_on_a_terminal_keeps_its_lab_programs_pids(tmp_path, shell):
    """`sh -m start.sh` on a terminal ran each background job as a process group's leader, so
    setsid forked: the pid start.sh had of a lab program was setsid's, which ended at once, and the
    start failed ("the tracker program ... ended at once"). start.sh turns job control off."""
    import os

    from tests.support import pid_alive

    fake = _stand_in(tmp_path)
    h0 = _lab_scripts(tmp_path, fake)
    _complete_lab(h0, f"  tracker {fake} tracker", f"  base 0 {fake} base", f"  base 1 {fake} base")
    try:
        line = " ".join(shlex.quote(a) for a in (*shell, "-m", str(h0 / "start.sh")))
        run = subprocess.run(["script", "-qec", line, "/dev/null"], capture_output=True, text=True, timeout=60)
        assert run.returncode == 0, run.stdout + run.stderr
        lab = [int(x.split()[0]) for x in (h0 / "lab-pids").read_text().splitlines()]
        assert len(lab) == 3 and all(pid_alive(p) and os.getpgid(p) == p for p in lab)
        done = subprocess.run([*shell, str(h0 / "stop.sh")], capture_output=True, text=True, timeout=60)
        assert done.returncode == 0 and done.stderr == "" and not _running_under(tmp_path), done.stderr
    finally:
        _kill_all_under(tmp_path)


def test_a_zombie_of_lab_pids_is_no_running_fleet(tmp_path):
    """A lab program that has ended under a parent that does not reap it stays a zombie, whose
    start time still matched lab-pids': start.sh refused to start ("this host's fleet is
    running"). A zombie (state Z) now has no start time."""
    import time

    r = _cli(["hosts", str(LAB), "--host", "h0=127.0.0.1", "--host",
                        "h1=127.0.0.2", "--port", "9", "--out", str(tmp_path / "lab")])
    assert r.returncode == 0, r.stderr
    h1 = tmp_path / "lab" / "h1"
    zombie = subprocess.Popen(["true"])  # (not waited for until the end: a zombie of this test's)
    try:
        deadline = time.monotonic() + 10
        while (stat := Path(f"/proc/{zombie.pid}/stat").read_text().rsplit(") ", 1)[1].split())[0] != "Z":
            assert time.monotonic() < deadline
            time.sleep(0.02)
        (h1 / "lab-pids").write_text(f"{zombie.pid} {stat[19]}\n")
        script = (h1 / "start.sh").read_text()
        (h1 / "probe.sh").write_text(script[:script.index(": > pids")] + "echo passed\n")  # the checks only
        run = subprocess.run(["sh", str(h1 / "probe.sh")], capture_output=True, text=True, timeout=60)
        assert run.returncode == 0 and run.stdout == "passed\n", run.stderr
    finally:
        zombie.wait(5)


def test_hosts_with_set_writes_the_overridden_scenario_for_every_host(tmp_path):
    """`formation hosts --set`: DIR/scenario.toml, which every host's processes read, is the
    scenario with the fields set (and start.sh's digest is of that file)."""
    import hashlib

    from deploy.overrides import set_arg
    from deploy.scenario import load_scenario

    r = _cli(["hosts", str(LAB), "--host", "h0=192.168.1.10", "--host",
                        "h1=192.168.1.11", "--set", "apf.R=0.5", "--set", "controller.alpha=2", "--out",
                        str(tmp_path / "lab")])
    assert r.returncode == 0, r.stderr
    written = tmp_path / "lab" / "scenario.toml"
    want = load_scenario(LAB, [set_arg("apf.R=0.5"), set_arg("controller.alpha=2")])
    assert load_scenario(written).spec == want.spec != load_scenario(LAB).spec
    digest = hashlib.sha256(written.read_bytes()).hexdigest()
    assert digest in (tmp_path / "lab" / "h0" / "start.sh").read_text()
