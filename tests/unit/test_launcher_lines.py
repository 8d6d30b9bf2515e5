"""The lines `formation run` prints for its user: the ready-to-paste `formation fault` command and,
with --no-mocap, where a bridge and the base drivers connect. Built from a real Launcher (its run
directory and credentials made; no process started)."""

from __future__ import annotations

import argparse
import logging
import re
import shlex
import sys
from pathlib import Path

import pytest

from deploy.launch import Launcher, add_parser, default_speed
from deploy.scenario import load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parents[2]


def _launcher(tmp_path, scenario_path, *argv: str) -> Launcher:
    p = argparse.ArgumentParser()
    p.add_argument("--log-level", default="WARNING")
    add_parser(p)
    args = p.parse_args([str(scenario_path), "--run-dir", str(tmp_path / "run"), "--port", "17000", *argv])
    default_speed(args)  # (as deploy.launch.main does)
    launcher = Launcher(args, load_scenario(args.scenario, args.overrides))  # (as main does)
    if launcher.auth:
        launcher._make_security()
    return launcher


def test_the_fault_line_is_one_command_of_this_installation_for_this_run(tmp_path):
    launcher = _launcher(tmp_path, ROOT / "deploy/scenarios/paper-formation.toml")
    argv = shlex.split(launcher.fault_example())
    formation = Path(sys.executable).parent / "formation"
    prefix = [str(formation)] if formation.exists() else [sys.executable, "-m", "deploy.cli"]
    creds = (tmp_path / "run" / "credentials" / "operator.json").resolve()
    assert argv == [*prefix, "fault", "drop_link", "--link", "1", "2", "--duration", "5", "--scenario",
                    str((ROOT / "deploy/scenarios/paper-formation.toml").resolve()), "--router",
                    "tcp/127.0.0.1:17000", "--credentials", str(creds)]
    assert creds.exists()


def test_the_fault_line_without_auth_and_for_a_fleet_without_follower_links(tmp_path):
    """A fleet whose followers are all pinned and share no edge: the leader's links are dropped."""
    text = (ROOT / "deploy/scenarios/paper-formation.toml").read_text()
    assert parse_scenario(text, "x").spec.graph.edges  # (paper-formation has follower links: made edgeless below)
    edgeless = re.sub(r"(?m)^edges\s*=.*$", "edges = []", text)
    edgeless = re.sub(r"(?m)^pinned\s*=.*$", "pinned = [1, 2, 3]", edgeless)
    path = tmp_path / "star.toml"
    path.write_text(edgeless)
    launcher = _launcher(tmp_path, path, "--no-auth")
    argv = shlex.split(launcher.fault_example())
    assert argv[argv.index("fault") + 1:argv.index("--scenario")] == ["drop_leader_link", "--duration", "5"]
    assert "--credentials" not in argv


@pytest.mark.parametrize("auth", [True, False])
def test_no_mocap_says_where_the_bridge_and_the_drivers_connect(tmp_path, capsys, auth):
    """On the router of the mocap's host: here the second of two (port P + 1)."""
    text = (ROOT / "deploy/scenarios/lab-two-hosts.toml").read_text()
    assert '"mocap" = "h0"' in text
    path = tmp_path / "two-hosts.toml"
    path.write_text(text.replace('"mocap" = "h0"', '"mocap" = "h1"'))
    launcher = _launcher(tmp_path, path, "--no-mocap", *(() if auth else ("--no-auth",)))
    launcher._announce_bridges()
    mocap_line, drivers_line = capsys.readouterr().out.splitlines()
    creds = tmp_path / "run" / "credentials"
    fleet = launcher.fleet
    assert mocap_line == (f"mocap: not started (--no-mocap): the robots wait for frames on formation/v1/{fleet}/"
                          f"mocap/frame through tcp/127.0.0.1:17001"
                          + (f", credentials {launcher.security.credentials['mocap']}" if auth else ""))
    assert drivers_line == (f"drivers: robot <i> (0 = leader) reads its commands on formation/v1/{fleet}/robot/<i>/cmd"
                            + (f", credentials {launcher.security.credentials_dir}/driver-<i>.json" if auth else ""))
    if auth:
        assert Path(launcher.security.credentials["mocap"]).parent.resolve() == creds.resolve()
        assert (creds / "driver-0.json").exists() and (creds / f"driver-{launcher.sc.n_followers}.json").exists()


@pytest.mark.parametrize("first_t, warned", [(0.04, False), (2.0, False), (512.3, True)])
def test_no_mocap_warns_once_of_a_first_frame_stamped_long_after_0(tmp_path, capsys, first_t, warned):
    launcher = _launcher(tmp_path, ROOT / "deploy/scenarios/paper-formation.toml", "--no-mocap", "--no-auth")
    launcher._check_first_stamp()  # no frame yet: nothing to say, and the check is still to come
    launcher.status.t, launcher.status.frames = first_t, 1
    launcher._check_first_stamp()
    launcher.status.t, launcher.status.frames = first_t + 600.0, 2
    launcher._check_first_stamp()  # (once: later frames are later, of course)
    err = capsys.readouterr().err.splitlines()
    assert err == ([f"formation run: warning: the first frame is stamped t = {first_t:.2f} s: --duration, the fault "
                    "plan and the leader's reference count on the frames' stamps, which a bridge starts at 0 when "
                    "the robots start"] if warned else [])


def test_no_mocap_with_a_duration_says_once_that_it_waits_for_frames_that_stopped(tmp_path, capsys):
    """(A user's trial) the tracker ended at t = 24.77 s of a --duration 25 run, and the launcher
    waited for ever, its status line saying "no frames for N s": a lab script waiting on it hung."""
    import time

    launcher = _launcher(tmp_path, ROOT / "deploy/scenarios/paper-formation.toml", "--no-mocap", "--no-auth",
                         "--duration", "25")
    launcher._check_frames_stopped()  # no frame yet: nothing to say (the robots wait for the first)
    launcher.status.t, launcher.status.frames, launcher.status.frame_at = 24.77, 2477, time.monotonic() - 5.0
    launcher._check_frames_stopped()  # 5 s: not yet
    assert capsys.readouterr().out == ""
    launcher.status.frame_at = time.monotonic() - 11.0
    launcher._check_frames_stopped()
    launcher._check_frames_stopped()  # (once)
    out = capsys.readouterr().out.splitlines()
    assert out == ["note: no frame for 11 s at t = 24.77 s of --duration 25: the run ends when a frame's stamp reaches "
                   "it, so it waits for the bridge's frames (the bridge's token is gone: it ended, or lost its router); "
                   "Ctrl-C ends it"], out
    # the bridge up (its token, the mocap's): the tracker's program went quiet
    quiet = _launcher(tmp_path / "q", ROOT / "deploy/scenarios/paper-formation.toml", "--no-mocap", "--no-auth",
                      "--duration", "25")
    quiet.status.presence = type("P", (), {"snapshot": lambda self: {"0", "1", "2", "3", "mocap"}})()
    quiet.status.t, quiet.status.frames, quiet.status.frame_at = 3.0, 300, time.monotonic() - 12.0
    quiet._check_frames_stopped()
    assert "(the bridge is up: has the tracker's program gone quiet?)" in capsys.readouterr().out
    # without --duration the run goes on until Ctrl-C anyway: nothing to say
    plain = _launcher(tmp_path / "b", ROOT / "deploy/scenarios/paper-formation.toml", "--no-mocap", "--no-auth")
    plain.status.t, plain.status.frames, plain.status.frame_at = 24.77, 2477, time.monotonic() - 60.0
    plain._check_frames_stopped()
    assert capsys.readouterr().out == ""


def test_the_status_line_says_when_frames_stop_and_counts_the_drivers(tmp_path, capsys):
    import time

    from agents import wire

    launcher = _launcher(tmp_path, ROOT / "deploy/scenarios/paper-formation.toml", "--no-mocap", "--no-auth")
    st = launcher.status

    class _Presence:
        def __init__(self, names):
            self.names = names

        def snapshot(self):
            return set(self.names)

    st.presence = _Presence({"0", "1", "2", "3", "mocap", "driver-0", "driver-1", "driver-3"})
    assert st.line(4) == "waiting for the first frame: robots alive 4/4  drivers 3/4  bridge up"

    def frame(seq, t):
        return wire.MocapFrame(version=wire.PROTOCOL_VERSION, seq=seq, stamp=t, wall=0.0, bodies=[
            wire.Body(id=i, kind=wire.ROBOT, x=float(i), y=0.0, theta=0.0, valid=True) for i in range(4)])

    st.on_frame(frame(0, 6.73))
    assert st.line(4).startswith("t =    6.73 s") and st.line(4).endswith("robots alive 4/4  drivers 3/4  bridge up")
    st.frame_at = time.monotonic() - 3.2  # then nothing for 3 s: a bridge, world or router down
    assert st.line(4) == "no frames for 3 s since t = 6.73 s  robots alive 4/4  drivers 3/4  bridge up"
    # (a chaos run's line in a router restart read `robots alive 0/4` and no word why)
    assert st.line(4, "router restarting (a fault)") == (
        "no frames for 3 s since t = 6.73 s  robots alive 4/4  drivers 3/4  bridge up  router restarting (a fault)")
    st.presence = _Presence({"0", "1", "2", "3", "driver-0", "driver-1", "driver-3"})  # the bridge's token went
    assert st.line(4) == "no frames for 3 s since t = 6.73 s  robots alive 4/4  drivers 3/4  no bridge"
    st.presence = _Presence({"0", "1", "2", "3", "mocap", "driver-0", "driver-1", "driver-3"})
    st.frame_dt = 2.0  # a world at 0.5 Hz: 3.2 s between frames is its way (3 periods: 6 s)
    assert st.line(4).startswith("t =    6.73 s")
    st.speed = 4.0  # the same at --speed 4: a frame every 0.5 s of wall time
    assert st.line(4).startswith("no frames for 3 s")
    st.frame_dt, st.speed = 0.01, 1.0
    launcher._sample_status()
    assert capsys.readouterr().out == ""
    st.on_frame(frame(1, 0.0))  # a bridge started again: its clock from 0
    launcher._sample_status()
    launcher._sample_status()  # (said once)
    assert capsys.readouterr().out == (
        "note: the frames' time went back from 6.73 s to 0.00 s (a world reset, or a bridge started again): the run's "
        "clock starts over, and --duration and the fault plan count on it\n")
    assert st.line(4).startswith("t =    0.00 s")
    world = _launcher(tmp_path / "w", ROOT / "deploy/scenarios/paper-formation.toml", "--no-auth")
    world.status.presence = st.presence
    assert world.status.line(4) == "waiting for the first frame: robots alive 4/4"  # the world's run: no drivers


def test_a_run_dir_used_before_gets_its_own_recording_and_no_earlier_fault_report(tmp_path, capsys):
    """The launcher records a run with faults into its --run-dir. A --run-dir used before holds
    that earlier run.mcap and faults.json: the recorder, which refuses an existing file, would stop
    the run, and the fault report would read the earlier recording. The launcher's own files are
    replaced, with a note."""
    run = tmp_path / "run"
    run.mkdir()
    (run / "run.mcap").write_bytes(b"an earlier recording")
    (run / "faults.json").write_text("{}")
    launcher = _launcher(tmp_path, ROOT / "deploy/scenarios/paper-avoidance-faults.toml")
    assert launcher.record_path == str(run / "run.mcap")
    assert not (run / "run.mcap").exists() and not (run / "faults.json").exists()
    assert f"{run / 'run.mcap'} of an earlier run in this --run-dir is replaced" in capsys.readouterr().err


def test_a_child_that_exits_non_zero_is_reported_with_its_last_error_line(tmp_path):
    """The launcher's line for a crashed child names why (its last ERROR line), not just its log:
    a mocap that ends a run whose bodies left the wire's range said only 'exited with 1'."""
    from deploy.launch import last_error

    log = tmp_path / "mocap.log"
    log.write_text("2026-12-18 20:00:00,000 mocap WARNING something minor\n"
                   "2026-12-18 20:00:01,000 mocap ERROR tick 5, t = 0.050 s: body 2 is at (1.2e+04, 0) ...\n"
                   + "2026-12-18 20:00:02,000 mocap INFO closing\n" * 500)
    assert last_error(log) == "tick 5, t = 0.050 s: body 2 is at (1.2e+04, 0) ..."
    log.write_text("2026-12-18 20:00:00,000 mocap INFO fine\n"
                   "2026-12-18 20:00:00,100 mocap WARNING a peer said: ERROR x\n")  # (not an ERROR line)
    assert last_error(log) is None and last_error(tmp_path / "missing.log") is None
    # a command's one-line error, or an uncaught exception after an older ERROR line: the later one
    log.write_text("2026-12-18 20:00:00,000 follower ERROR decode failed once\n"
                   "formation follower: error: zenoh: cannot reach the router\n")
    assert last_error(log) == "zenoh: cannot reach the router"
    log.write_text("2026-12-18 20:00:00,000 follower ERROR decode failed once\n"
                   "Traceback (most recent call last):\n  File \"x.py\", line 1, in <module>\n    f()\n"
                   "ValueError: the real reason\n")
    assert last_error(log) == "ValueError: the real reason"


def _holding_launcher(launch, sent, disagree=()):
    """What Launcher._release_hold reads of its launcher: a world held at hold 300 (t = 3 s)."""
    from types import SimpleNamespace

    return SimpleNamespace(status=SimpleNamespace(hold=300, t=3.0), _released=-1, _release_at=None, _hold_seen=None,
                           _settled_after=None,
                           injector=SimpleNamespace(world_control=lambda action, hold: sent.append((action, hold)),
                                                    awaits_world_at=lambda t: False, carried_out=1),
                           _tokens_disagree=lambda: list(disagree),
                           HOLD_SETTLE_S=launch.Launcher.HOLD_SETTLE_S, RELEASE_RETRY_S=launch.Launcher.RELEASE_RETRY_S,
                           HOLD_TOKENS_WAIT_S=launch.Launcher.HOLD_TOKENS_WAIT_S)


def test_a_hold_waits_for_a_restarted_followers_token(monkeypatch, caplog):
    """A lockstep plan's restart: the new process took 0.3-0.6 s to hold its token, and the world,
    released 0.2 s after the restart, went on without it (it joined on a tick of the machine's).
    The hold now lasts until the tokens agree with the processes, then HOLD_SETTLE_S; at most
    HOLD_TOKENS_WAIT_S, then with a warning."""
    from deploy import launch

    sent = []
    clock = [100.0]
    monkeypatch.setattr(launch.time, "monotonic", lambda: clock[0])
    disagree = [3]
    me = _holding_launcher(launch, sent, disagree)
    for dt in (0.0, 0.2, 0.5):  # follower 3's new process not up yet
        clock[0] = 100.0 + dt
        launch.Launcher._release_hold(me)
    assert sent == []
    disagree.clear()  # its token is up
    clock[0] = 100.55
    launch.Launcher._release_hold(me)
    clock[0] = 100.7
    launch.Launcher._release_hold(me)
    assert sent == []  # the settle time, from the token on
    clock[0] = 100.76
    launch.Launcher._release_hold(me)
    assert sent == [("release", 300)]

    sent.clear()
    me = _holding_launcher(launch, sent, [2])  # a token that never comes
    clock[0] = 200.0
    launch.Launcher._release_hold(me)
    clock[0] = 200.0 + launch.Launcher.HOLD_TOKENS_WAIT_S
    with caplog.at_level("WARNING", logger="formation.run"):
        launch.Launcher._release_hold(me)
    assert "followers [2] still disagree" in caplog.text
    clock[0] += launch.Launcher.HOLD_SETTLE_S
    launch.Launcher._release_hold(me)
    assert sent == [("release", 300)]


def test_the_tokens_that_disagree_with_their_processes():
    from types import SimpleNamespace

    from deploy import launch

    running = {1: True, 2: False, 3: True, 4: True}
    me = SimpleNamespace(status=SimpleNamespace(alive={"0", "1", "2", "mocap", "4"}), sc=SimpleNamespace(n_followers=4),
                         injector=SimpleNamespace(partitioned=lambda: {4}), follower_running=running.get)
    # 2 killed but its token still up, 3 restarted and not up yet; 4 cut off by a partition: aside
    assert launch.Launcher._tokens_disagree(me) == [2, 3]
    me.status.alive = {"1", "3"}
    assert launch.Launcher._tokens_disagree(me) == []
    running[4] = False
    assert launch.Launcher._tokens_disagree(me) == []  # (partitioned)


def test_a_release_the_world_does_not_show_is_sent_again(monkeypatch):
    """A lockstep plan's restart_router: the release of the world's hold went while the router
    it had just killed was down, was lost, and the world held for ever (t stood at 3.00 s)."""
    from deploy import launch

    sent = []
    clock = [100.0]
    monkeypatch.setattr(launch.time, "monotonic", lambda: clock[0])
    me = _holding_launcher(launch, sent)
    release = launch.Launcher._release_hold
    for dt in (0.0, 0.1, 0.15):  # the hold seen; released after HOLD_SETTLE_S
        clock[0] = 100.0 + dt
        release(me)
    assert sent == []
    clock[0] = 100.2
    release(me)
    assert sent == [("release", 300)]
    clock[0] = 100.6
    release(me)  # still held, 0.4 s on: not yet again
    assert sent == [("release", 300)]
    clock[0] = 100.75
    release(me)  # lost: again
    assert sent == [("release", 300)] * 2
    me.status.hold = -1  # the world runs on
    clock[0] = 102.0
    release(me)
    assert len(sent) == 2


def test_the_status_takes_the_newest_frame_that_decodes(tmp_path):
    """The launcher looks at the frames 20 times a second and took the newest sample on the frame
    key: a bad one after the last frame hid it (under a flood of garbage on that key its clock, the
    fault plan's, stood still). It takes the newest that decodes, and counts the ones after it."""
    from types import SimpleNamespace

    from agents import wire

    launcher = _launcher(tmp_path, ROOT / "deploy/scenarios/paper-formation.toml", "--no-auth")
    st = launcher.status
    key = wire.frame_key("default")

    def frame(seq, t):
        return wire.encode(wire.MocapFrame(version=wire.PROTOCOL_VERSION, seq=seq, stamp=t, wall=0.0, bodies=[]))

    class Ring:
        def __init__(self, payloads):
            self.samples = [SimpleNamespace(key_expr=key, payload=SimpleNamespace(to_bytes=lambda p=p: p))
                            for p in payloads]

        def try_recv(self):
            return self.samples.pop(0) if self.samples else None
    inbox = wire.Inbox(wire.MocapFrame, logging.getLogger("test"))
    st.sample(Ring([frame(7, 0.07), frame(8, 0.08), b"\xc1", b"garbage"]), inbox)
    assert st.t == 0.08 and st.frames == 1 and inbox.total_rejected == 2
    st.sample(Ring([b"\xc1"]), inbox)
    assert st.t == 0.08 and st.frames == 1


def test_a_run_that_saw_no_frame_ends_with_a_line_that_says_so(tmp_path):
    """`formation run --no-mocap` stopped before any bridge published (or with a bridge holding
    another run's credentials) ended with `end: t = 0.00 s, E = nan, min distance inf m ...`."""
    launcher = _launcher(tmp_path, ROOT / "deploy/scenarios/paper-formation.toml", "--no-mocap", "--headless")
    assert launcher.end_line(None) == ("end: no frame came (--no-mocap: no bridge published on "
                                       "formation/v1/default/mocap/frame, with this run's credentials?)")
    world = _launcher(tmp_path / "w", ROOT / "deploy/scenarios/paper-formation.toml", "--headless")
    assert world.end_line({"min_distance_m": None, "collision_frames": 0, "ticks": 0}) == "end: no frame came"
    # a run with frames keeps its line
    line = world.end_line({"min_distance_m": 0.5, "collision_frames": 0, "ticks": 10})
    assert line.startswith("end: t = ") and line.endswith("collisions 0 ticks, frames 10"), line
    # its E the mocap's, of the last frame's true poses, as the rest of the line (and as `formation
    # sim`'s final_E): the sampled frames' E carries the pose noise (a review's 0.07685 for 0.07528)
    world.status.E = 0.07685
    line = world.end_line({"min_distance_m": 0.5, "collision_frames": 0, "ticks": 10, "final_E": 0.0752836})
    assert ", E = 0.07528, " in line, line
    assert ", E = 0.07685, " in world.end_line({"min_distance_m": 0.5, "collision_frames": 0, "ticks": 10,
                                                "final_E": None})


def _idle_run_parser(monkeypatch) -> argparse.ArgumentParser:
    """`formation run`'s parser, with deploy.launch.main's checks and lines and no process started
    (its Launcher one that runs nothing)."""
    from deploy import launch

    class Idle:
        def __init__(self, args, scenario):
            pass

        def run(self):
            return 0

    monkeypatch.setattr(launch, "Launcher", Idle)
    p = argparse.ArgumentParser()
    add_parser(p)
    return p


def test_a_fault_the_run_ends_before_gets_no_warning_about_its_effect(tmp_path, capsys, monkeypatch):
    """`formation run paper-avoidance-faults.toml --duration 2` said its three faults were not
    injected, then warned that the first one (a drop at 15 s) would cut follower 3 off the
    leader. Only the faults the run meets are weighed (with a --duration the drop comes)."""
    from deploy import launch

    p = _idle_run_parser(monkeypatch)
    scenario = ROOT / "deploy/scenarios/paper-avoidance-faults.toml"
    for duration, cut_off in (("2", False), ("20", True)):
        args = p.parse_args([str(scenario), "--headless", "--run-dir", str(tmp_path / "run"), "--duration", duration])
        assert launch.main(args) == 0
        err = capsys.readouterr().err
        assert "not injected" in err  # (at 20 s: the kill at 30 s and the garbage at 45 s)
        assert ("$.faults[0] (drop_link at 15 s for 10 s) leaves follower 3 with no path" in err) == cut_off, err


def test_the_warning_of_faults_the_run_ends_before_names_the_file(tmp_path, capsys, monkeypatch):
    """It read `formation run: warning: $.faults[2] at 45 s starts after ...`, the one line of the
    run's warnings without the file its path is in (the cut-off warning below it has it)."""
    from deploy import launch

    p = _idle_run_parser(monkeypatch)
    scenario = ROOT / "deploy/scenarios/paper-avoidance-faults.toml"
    args = p.parse_args([str(scenario), "--headless", "--lockstep", "--run-dir", str(tmp_path / "run"),
                         "--duration", "40"])
    assert launch.main(args) == 0
    assert (f"formation run: warning: {scenario}: $.faults[2] at 45 s starts after the run's last frame (t = 40 s, "
            "--duration 40): not injected") in capsys.readouterr().err.splitlines()


def test_a_run_dir_that_cannot_be_made_is_named_as_given(tmp_path):
    """`--run-dir /proc/x` was refused as "--run-dir /proc/x/logs: ...", a path the user never gave."""
    from agents.core.errors import FormationError

    (tmp_path / "file").write_text("")
    run_dir = tmp_path / "file" / "run"
    p = argparse.ArgumentParser()
    add_parser(p)
    args = p.parse_args([str(ROOT / "deploy/scenarios/paper-formation.toml"), "--run-dir", str(run_dir)])
    args.speed = 1.0
    with pytest.raises(FormationError, match=f"^--run-dir {re.escape(str(run_dir))}: cannot make the directory: "):
        Launcher(args, load_scenario(args.scenario))


def test_headless_says_the_dashboards_options_are_not_used_and_the_dashboard_gets_its_defaults(tmp_path, capsys,
                                                                                              monkeypatch):
    """`run --headless --host 8.8.8.8` started a fleet without a word: the address, refused
    without --headless, was silently unused. Now a warning names the unused options; without
    them nothing is said, and a launcher gets the dashboard's default address and port."""
    from deploy import launch

    seen = []

    class Idle:
        def __init__(self, args, scenario):
            seen.append((args.host, args.dashboard_port))

        def run(self):
            return 0

    monkeypatch.setattr(launch, "Launcher", Idle)
    p = argparse.ArgumentParser()
    add_parser(p)
    scenario = str(ROOT / "deploy/scenarios/paper-formation.toml")
    for extra, warning in (([], None), (["--host", "8.8.8.8"], "--host is not used"),
                           (["--host", "8.8.8.8", "--dashboard-port", "9000"], "--host and --dashboard-port are not used")):
        assert launch.main(p.parse_args([scenario, "--headless", "--run-dir", str(tmp_path / "run"), *extra])) == 0
        err = capsys.readouterr().err
        if warning is None:
            assert "--headless" not in err, err
        else:
            assert f"formation run: warning: --headless starts no dashboard: {warning}\n" in err, err
    assert seen == [(None, None), ("8.8.8.8", None), ("8.8.8.8", 9000)]  # (the launcher fills in the defaults)
    launcher = _launcher(tmp_path, scenario)
    assert (launcher.args.host, launcher.args.dashboard_port) == (launch.DASHBOARD_HOST, launch.DASHBOARD_PORT) == \
        ("127.0.0.1", 8080)
    assert _launcher(tmp_path, scenario, "--host", "0.0.0.0", "--dashboard-port", "9000").args.dashboard_port == 9000


def test_no_mocap_with_set_names_the_scenario_file_the_bridge_and_the_drivers_are_to_read(tmp_path, capsys):
    """(From a user's trial) `run --no-mocap --set controller.v_max=0.7` wrote RUN_DIR/scenario.toml for
    its own processes; the bridge and the drivers, given the original file, ran without the field."""
    launcher = _launcher(tmp_path, ROOT / "deploy/scenarios/paper-formation.toml", "--no-mocap", "--no-auth",
                         "--set", "controller.v_max=0.7")
    launcher._announce_bridges()
    lines = capsys.readouterr().out.splitlines()
    assert lines[2] == (f"scenario: {(tmp_path / 'run' / 'scenario.toml').resolve()}, the scenario with the --set "
                        "fields: give this one to the bridge and the drivers")
    assert "v_max = 0.7" in (tmp_path / "run" / "scenario.toml").read_text()
