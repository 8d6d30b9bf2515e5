"""`formation bridge` (poses as JSON lines in, mocap frames out) and `formation driver` (a robot's
commands out as JSON lines): their pure parts, without zenoh."""

from __future__ import annotations

import itertools
import json
import logging
import math
from pathlib import Path

import pytest

from agents import wire
from deploy.bridge import PoseBook
from deploy.driver import CommandLines
from deploy.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def avoidance():
    return load_scenario(ROOT / "deploy/scenarios/paper-avoidance.toml")


def _bodies(book, now, max_age=0.03):
    return {b.id: b for b in book.bodies(now, max_age)}


def test_the_bridge_sends_each_bodys_newest_pose_wrapped_and_the_scenarios_obstacles(avoidance):
    book = PoseBook(avoidance)
    book.feed(b'{"id": 1, "x": 0.5, "y": -1.0, "theta": 0.25}\n', 10.0)
    book.feed(b'{"id": 1, "x": 0.6, "y": -1.1, "theta": 7.0, "z": 0.1, "qw": 1.0}\n', 10.01)  # extra fields ignored
    book.feed(b'{"id": 2, "x": 1.0, "y": 2.0, "theta": 0.0, "valid": false}\n', 10.01)
    bodies = _bodies(book, 10.02)
    # robots 0 and 3, never seen, are left out (at the origin they would read as a collision)
    assert set(bodies) == {1, 2, *avoidance.obstacle_ids}
    one = bodies[1]
    assert (one.kind, one.x, one.y, one.valid) == (wire.ROBOT, 0.6, -1.1, True)
    assert one.theta == pytest.approx(7.0 - 2 * math.pi)  # wrapped to (-pi, pi]
    assert not bodies[2].valid  # the tracker said so
    for oid, (x, y) in zip(avoidance.obstacle_ids, avoidance.obstacle_positions, strict=True):
        assert (bodies[oid].kind, bodies[oid].x, bodies[oid].y, bodies[oid].valid) == (wire.OBSTACLE, x, y, True)
    assert not _bodies(book, 10.05)[1].valid  # 40 ms old, more than 3 frames at 100 Hz: stale
    # every body is one the robots accept: the frame passes the receivers' decoder
    frame = wire.MocapFrame(version=wire.PROTOCOL_VERSION, seq=0, stamp=0.0, wall=0.0, bodies=list(bodies.values()))
    assert wire.Inbox(wire.MocapFrame, logging.getLogger("test")).accept("k", wire.encode(frame)) == frame


@pytest.mark.parametrize("line, kind", [
    (b"not json\n", "not JSON"),
    (b'{"id": 1, "x": 0.5\n', "not JSON"),  # cut short
    (b'{"id": 1, "x": 0.5}\n', "invalid pose"),  # no y, theta
    (b'{"id": 1, "x": 1e999, "y": 0, "theta": 0}\n', "invalid pose"),  # inf
    (b'{"id": 1, "x": 2e4, "y": 0, "theta": 0}\n', "invalid pose"),  # beyond the wire's 1e4 m
    (b'{"id": -3, "x": 0, "y": 0, "theta": 0}\n', "invalid pose"),
    (b'{"id": 7, "x": 0, "y": 0, "theta": 0}\n', "unknown id"),
    (b'[1, 0, 0, 0]\n', "invalid pose"),
])
def test_a_bad_input_line_is_counted_logged_once_and_dropped(avoidance, caplog, line, kind):
    book = PoseBook(avoidance)
    book.feed(b'{"id": 1, "x": 0.5, "y": -1.0, "theta": 0.25}\n', 10.0)
    for _ in range(3):
        book.feed(line, 10.0)
    book.feed(b"\n", 10.0)  # blank lines are no lines
    assert book.lines == 4 and book.rejected == {kind: 3}
    assert sum("dropped an input line" in r.message for r in caplog.records) == 1
    assert _bodies(book, 10.0)[1].x == 0.5  # nothing else lost


def test_each_reason_of_an_invalid_pose_is_logged_once(avoidance, caplog):
    """(A user's trial) of 7 invalid poses of 6 kinds of mistake only the first (a missing theta)
    was logged: an x out of range, an id of 1.0 or "1" went unsaid. Each reason is said once (up
    to REASONS_SAID), a repeat only counted."""
    book = PoseBook(avoidance)
    bad = [b'{"id": 1, "x": 0.5, "y": 0.0}', b'{"id": 1, "x": 1e9, "y": 0, "theta": 0}', b'{"id": 1.0, "x": 0, "y": 0, '
           b'"theta": 0}', b'{"id": "1", "x": 0, "y": 0, "theta": 0}', b'{"id": 1, "x": 2e9, "y": 0, "theta": 0}']
    with caplog.at_level(logging.WARNING, logger="formation.bridge"):
        for line in bad:
            book.feed(line, 10.0)
    said = [r.getMessage() for r in caplog.records]
    assert len(said) == 4 and book.rejected == {"invalid pose": 5}, said  # (the two x out of range: one reason)
    assert "a pose needs theta, or the quaternion qx, qy, qz, qw" in said[0] and "`$.x`" in said[1], said
    assert all(s.endswith("later ones for this reason are only counted") for s in said), said


class _Out:
    def __init__(self):
        self.lines = []
        self.broken = False

    def __call__(self, line):
        if self.broken:
            raise BrokenPipeError
        self.lines.append(json.loads(line))


_SENT = itertools.count()


def _cmd(sender, seq, v=0.1, w=-0.2, wall=None):
    """Robot ``sender``'s command answering frame ``seq``, sent at wall ``wall`` (by default each
    one later than the one made before it, as a sender's are)."""
    wall = 1e4 + next(_SENT) * 1e-3 if wall is None else wall
    return wire.encode(wire.Command(version=wire.PROTOCOL_VERSION, sender=sender, seq=seq, stamp=seq * 0.01, wall=wall,
                                    v=v, w=w, frame_wall=0.0))


def test_the_driver_writes_each_command_then_one_stop_line_when_they_stop():
    out = _Out()
    lines = CommandLines(2, "default", 0.03, out)
    key = wire.cmd_key("default", 2)
    lines.check(0.0)  # nothing yet: no stop line (the base is stopped)
    lines.accept(key, _cmd(2, 5), 1.00)
    lines.accept(key, _cmd(3, 6), 1.005)  # another robot's command on this key: spoofed, dropped
    lines.accept(key, _cmd(2, 4), 1.006)  # older than the last: dropped
    lines.check(1.02)
    assert out.lines == [{"v": 0.1, "w": -0.2, "seq": 5, "stamp": 0.05}]
    lines.check(1.04)
    lines.check(1.50)  # once
    assert out.lines[1:] == [{"v": 0.0, "w": 0.0, "seq": -1, "stamp": None, "stop": "no command for 0.030 s"}]
    lines.accept(key, _cmd(2, 0, v=0.3), 2.0)  # a world started anew counts from 0: taken after the gap
    assert out.lines[2]["seq"] == 0 and out.lines[2]["v"] == 0.3
    assert (lines.commands, lines.stops, lines.inbox.total_rejected) == (2, 1, 2)
    assert lines.end_line() == ("driver 2: 2 command lines, 1 stop lines; dropped: 2 rejected (1 old-seq, 1 spoofed), "
                                "0 late after a stop line, 0 with no room in the base's pipe")
    out.broken = True  # the base's program ended
    lines.accept(key, _cmd(2, 1), 2.01)
    assert lines.closed.is_set()


def test_a_command_delayed_past_a_stop_line_does_not_drive_the_base_again(caplog):
    """(A user's trial) seq 7, a stop line 30 ms later, then a delayed seq 3: the stop line made
    the driver take any seq again (as a world started anew numbers from 0), and seq 3 drove the
    base. A command sent before the last one written is dropped within RESTART_AFTER_S of the stop;
    a restarted sender's, sent later, is taken, and so is any after RESTART_AFTER_S."""
    out = _Out()
    lines = CommandLines(1, "default", 0.03, out)
    key = wire.cmd_key("default", 1)
    with caplog.at_level(logging.WARNING, logger="formation.driver"):
        lines.accept(key, _cmd(1, 7, wall=100.07), 1.00)
        lines.check(1.04)  # the stop line
        lines.accept(key, _cmd(1, 3, v=0.3, wall=100.03), 1.10)  # delayed: dropped
        lines.accept(key, _cmd(1, 5, v=0.3, wall=100.05), 1.20)  # another: only counted
        lines.accept(key, _cmd(1, 8, v=0.4, wall=100.08), 1.30)  # sent after seq 7: taken
    assert [ln["seq"] for ln in out.lines] == [7, -1, 8] and out.lines[2]["v"] == 0.4
    assert lines.late == 2 and lines.commands == 2
    assert [r.getMessage() for r in caplog.records] == [
        "driver 1: dropped a command sent before the last one the base was given (seq 3, 0.040 s older): it came "
        "after the stop line; further ones are only counted"]
    assert ", 2 late after a stop line, " in lines.end_line()
    # a stop, then a restarted sender (its seqs from 0, sent later) is taken at once
    lines.check(1.40)
    lines.accept(key, _cmd(1, 0, v=0.2, wall=101.0), 1.45)
    assert out.lines[-1]["seq"] == 0 and out.lines[-1]["v"] == 0.2
    # a stop, then a sender whose clock went back: taken once RESTART_AFTER_S has passed
    lines.check(1.50)
    lines.accept(key, _cmd(1, 1, wall=50.0), 1.60)
    assert out.lines[-1]["seq"] == -1
    lines.accept(key, _cmd(1, 2, wall=50.1), 1.50 + wire.RESTART_AFTER_S)
    assert out.lines[-1]["seq"] == 2 and lines.late == 3


def test_the_bridge_reads_whole_lines_from_its_fd_and_stops_when_told(avoidance):
    """Raw reads with a timeout (a thread blocked in sys.stdin at exit aborted the interpreter)."""
    import os
    import threading
    import time

    from agents.transport import StopFlag
    from deploy.bridge import read_lines

    book = PoseBook(avoidance)
    r, w = os.pipe()
    stop, eof = StopFlag(install=False), threading.Event()
    reader = threading.Thread(target=read_lines, args=(r, book, stop, eof))
    reader.start()
    try:
        os.write(w, b'{"id": 1, "x": 0.5, "y": -1.0, "th')  # a line in two pieces
        os.write(w, b'eta": 0.25}\n{"id": 2, "x": 1.0, "y": 2.0, "theta": 0.0}\n')
        time.sleep(0.3)
        assert book.lines == 2 and not book.rejected and not eof.is_set()
        t0 = time.monotonic()
        stop.set()  # no input coming: it stops within its poll
        reader.join(2.0)
        assert not reader.is_alive() and time.monotonic() - t0 < 1.0
        assert not eof.is_set()  # stopped, not the end of the input (the bridge's last line says which)
        # at the end of the input, with a last line without its newline
        book2, eof2 = PoseBook(avoidance), threading.Event()
        r2, w2 = os.pipe()
        os.write(w2, b'{"id": 3, "x": 0.0, "y": 0.0, "theta": 0.0}\n{"id": 0, "x": 1.0, "y": 0.0, "theta": 0.0}')
        os.close(w2)
        read_lines(r2, book2, StopFlag(install=False), eof2)
        os.close(r2)
        assert book2.lines == 2 and not book2.rejected and eof2.is_set()
        assert {b.id for b in book2.bodies(time.monotonic(), 1.0)} >= {0, 3}
    finally:
        stop.set()
        reader.join(2.0)
        os.close(r)
        os.close(w)


def test_a_stopped_driver_leaves_its_base_stopped():
    out = _Out()
    lines = CommandLines(1, "default", 0.03, out)
    lines.finish()  # no command yet: the base stands, nothing to say
    assert out.lines == []
    out = _Out()
    lines = CommandLines(1, "default", 0.03, out)
    lines.accept(wire.cmd_key("default", 1), _cmd(1, 3, v=0.9, w=-2.6), 1.0)
    lines.finish()  # SIGINT / SIGTERM while the base moves
    assert out.lines[-1] == {"v": 0.0, "w": 0.0, "seq": -1, "stamp": None, "stop": "driver stopped"}
    # a command whose zenoh callback was waiting for the lock as the subscriber went: no line
    # after the last stop (the base acts on the newest line: it moved at 0.6 m/s, 2 runs in 12)
    lines.accept(wire.cmd_key("default", 1), _cmd(1, 4, v=0.6, w=0.4), 1.01)
    assert out.lines[-1]["stop"] == "driver stopped" and len(out.lines) == 2
    stopped = CommandLines(1, "default", 0.03, _Out())
    stopped.accept(wire.cmd_key("default", 1), _cmd(1, 3), 1.0)
    stopped.check(1.1)  # already stopped by the timeout: one stop line, not two
    stopped.finish()
    assert [x.get("stop") for x in stopped.write.lines] == [None, "no command for 0.030 s"]


def test_a_driver_with_another_robots_credentials_is_refused_in_one_line(tmp_path):
    import subprocess
    import sys

    creds = tmp_path / "driver-2.json"
    creds.write_text(json.dumps({"user": "driver-2", "password": "x"}))
    r = subprocess.run([sys.executable, "-m", "deploy.cli", "driver", "deploy/scenarios/paper-formation.toml", "--id",
                        "1", "--credentials", str(creds)], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 2
    assert r.stderr.strip() == (f"formation driver: error: --credentials {creds}: those of driver-2, not of driver-1 "
                                "(the router lets a driver read its own robot's commands only)")


@pytest.mark.parametrize("argv, user, role", [
    (["follower", "--id", "2"], "follower-3", "follower-2"),
    (["follower", "--id", "1"], "driver-1", "follower-1"),
    (["leader"], "follower-1", "leader"),
    (["bridge"], "driver-0", "mocap"),
    (["mocap"], "leader", "mocap"),
    (["mocap"], "injector", "mocap"),  # (it may publish frames, not read the robots' commands)
    (["driver", "--id", "1"], "follower-1", "driver-1"),
    (["record", "{tmp}/x.mcap", "--scenario"], "follower-2", "recorder"),
])
def test_a_robot_with_another_roles_credentials_is_refused_in_one_line(tmp_path, argv, user, role):
    """As the driver: a robot (or the world, a bridge, a recorder) started by hand with the wrong
    file of the run's credentials directory logged in, and the router's ACL silently let it
    publish (or receive) nothing: it ran on without a word."""
    import subprocess
    import sys

    creds = tmp_path / f"{user}.json"
    creds.write_text(json.dumps({"user": user, "password": "x"}))
    argv = [a.format(tmp=tmp_path) for a in argv]
    scenario = "deploy/scenarios/paper-formation.toml"
    args = [*argv, scenario] if argv[-1] == "--scenario" else [argv[0], scenario, *argv[1:]]
    r = subprocess.run([sys.executable, "-m", "deploy.cli", *args, "--router", "tcp/127.0.0.1:9", "--credentials",
                        str(creds)], capture_output=True, text=True, timeout=60, cwd=ROOT, stdin=subprocess.DEVNULL)
    why = {"bridge": "the router lets only the mocap's (and the injector's) credentials publish frames",
           "mocap": "the router lets only the mocap's credentials read the robots' commands",
           "driver": "the router lets a driver read its own robot's commands only",
           "record": "the router lets the recorder's credentials receive everything"}.get(
        argv[0], "the router lets a robot publish on its own keys only")
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip() == (f"formation {argv[0]}: error: --credentials {creds}: those of {user}, not of {role} "
                                f"({why})")


def test_the_driver_sees_its_base_program_end_without_writing():
    import os

    from deploy.driver import reader_gone

    r, w = os.pipe()
    try:
        assert not reader_gone(w)
        os.close(r)
        assert reader_gone(w)
    finally:
        os.close(w)


def test_a_line_too_long_is_dropped_whole_and_counted_once(avoidance):
    import os
    import threading

    from agents.transport import StopFlag
    from deploy.bridge import MAX_LINE_BYTES, read_lines

    book, eof = PoseBook(avoidance), threading.Event()
    r, w = os.pipe()
    writer = threading.Thread(target=lambda: (os.write(w, b'{"id": 1, "x": ' + b"1" * (3 * MAX_LINE_BYTES) + b"}\n"
                                                       + b'{"id": 2, "x": 1.0, "y": 2.0, "theta": 0.0}\n'),
                                              os.close(w)))
    writer.start()
    read_lines(r, book, StopFlag(install=False), eof)
    writer.join(5)
    os.close(r)
    assert book.lines == 2 and book.rejected == {"too long": 1} and eof.is_set()
    assert {b.id for b in book.bodies(1e9, math.inf)} >= {2}
    # one longer than MAX_LINE_BYTES that a second read ends (a 100 kB line was taken whole)
    for size in (MAX_LINE_BYTES + 1, 100_000):
        book, eof = PoseBook(avoidance), threading.Event()
        r, w = os.pipe()
        head = b'{"id": 1, "x": 0.5, "y": 0.5, "theta": 0.1, "pad": "'
        line = head + b"x" * (size - len(head) - 2) + b'"}'
        assert len(line) == size
        writer = threading.Thread(target=lambda: (os.write(w, line + b"\n"), os.close(w)))
        writer.start()
        read_lines(r, book, StopFlag(install=False), eof)
        writer.join(5)
        os.close(r)
        assert book.rejected == {"too long": 1} and 1 not in {b.id for b in book.bodies(1e9, math.inf)}, size


def test_a_base_that_reads_slowly_never_stalls_the_driver_and_still_gets_its_stop_line():
    """The base's pipe holds at most 4 KiB of commands it has not read (60-80 lines); beyond,
    command lines are dropped and counted, and a stop line waits for room rather than be lost.
    (A blocking pipe held 64 KiB, 10 s of old commands, and a base that stopped reading blocked
    the driver, its stop lines and its SIGTERM.)"""
    import fcntl
    import os

    from deploy.driver import PIPE_BYTES, LineOut

    r, w = os.pipe()
    out = LineOut(w)
    try:
        assert fcntl.fcntl(w, getattr(fcntl, "F_GETPIPE_SZ", 1032)) == PIPE_BYTES
        lines = CommandLines(1, "default", 0.03, out)
        key = wire.cmd_key("default", 1)
        for seq in range(200):  # 2 s of commands, nothing read
            lines.accept(key, _cmd(1, seq), 1.0 + seq * 0.01)
        assert 40 < lines.commands < 100 and lines.commands + lines.dropped == 200  # 4 KiB of lines
        lines.check(10.0)  # commands stopped: no room for the stop line yet
        assert lines.stops == 0 and lines.last_at is not None
        os.read(r, 1 << 16)  # the base reads
        lines.check(10.01)
        assert lines.stops == 1
        text = os.read(r, 1 << 16).decode()
        assert json.loads(text.splitlines()[-1])["stop"] == "no command for 0.030 s"
    finally:
        out.close()
        os.close(r)
        os.close(w)


def test_a_bridge_whose_input_ends_before_a_router_answers_stops_at_once_with_one_line():
    """The tracker's program ended (its pipe hung up) while the bridge still waited for its
    router: it ends as it does at the end of its input once connected, with one line and exit 1.
    (It went on retrying the router for its whole 30 s and then blamed the router.)"""
    import subprocess
    import sys
    import time

    from tests.support import free_port

    t0 = time.monotonic()
    with subprocess.Popen([sys.executable, "-m", "deploy.cli", "bridge", "deploy/scenarios/paper-formation.toml",
                           "--router", f"tcp/127.0.0.1:{free_port()}"], stdin=subprocess.PIPE,
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=ROOT) as proc:
        try:
            time.sleep(2.0)  # importing zenoh, then a first attempt that no router answers
            assert proc.poll() is None
            proc.stdin.write('{"id": 1, "x": 0.0, "y": 0.0, "theta": 0.0}\n')
            proc.stdin.close()
            proc.wait(timeout=20)
            err = proc.stderr.read()
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(10)
    assert proc.returncode == 1
    assert time.monotonic() - t0 < 25  # the router's patience is 30 s
    assert err.strip().splitlines()[-1] == ("formation bridge: error: the input ended before a router answered: "
                                            "nothing published")


def test_a_lost_router_is_said_once_after_a_while_and_its_return_too(caplog):
    """zenoh reconnects silently: a bridge or driver whose router stopped, or was started again by
    a new `formation run` whose new passwords refuse it, went on without a word (the bridge
    publishing into nothing, the driver waiting), while the launcher waited for their frames and
    tokens. RouterWatch says it once the loss lasts 5 s, and says when a router answers again."""
    from agents.transport import RouterWatch

    class Info:
        routers: list = ["zid"]

        def routers_zid(self):
            return list(self.routers)

    class Session:
        info = Info()

    session = Session()
    log = logging.getLogger("test.watch")
    watch = RouterWatch(session, "driver 2", "tcp/10.0.0.1:7447", log, after_s=5.0, period_s=0.5)
    with caplog.at_level(logging.WARNING, logger="test.watch"):
        for t in (0.0, 0.5, 1.0):
            watch.poll(t)
        session.info.routers = []
        for k in range(30):  # 1.5 .. 16 s
            watch.poll(1.5 + 0.5 * k)
        session.info.routers = ["zid"]
        watch.poll(20.0)
        watch.poll(21.0)
    said = [r.getMessage() for r in caplog.records]
    assert said == [
        "driver 2: no router at tcp/10.0.0.1:7447 for 5 s (stopped? a new `formation run` has new credentials, which "
        "refuse these: then start this again with the new run's)",
        "driver 2: the router at tcp/10.0.0.1:7447 answers again"], said


def test_a_driver_follows_frames_slower_than_its_rate_instead_of_stopping_between_commands(caplog):
    """A bridge at --rate 30 and a driver left at the scenario's 100 Hz: its 3-frame timeout
    (30 ms) was shorter than the commands' period (33 ms), and measured with a real fleet 189 of
    its 603 lines were stop lines, one between almost every two commands (a base driven
    stop-and-go). The driver now lengthens its timeout to 3 of the frames' own periods, with a
    warning, unless --rate says the rate."""
    key = wire.cmd_key("default", 1)

    def drive(timeout_frames):
        out = _Out()
        lines = CommandLines(1, "default", 0.03, out, timeout_frames)
        for k in range(60):  # 30 Hz commands, checked every 5 ms between them
            lines.accept(key, wire.encode(wire.Command(version=wire.PROTOCOL_VERSION, sender=1, seq=k, stamp=k / 30,
                                                       wall=k / 30, v=0.1, w=0.0, frame_wall=0.0)), k / 30)
            for j in range(1, 7):
                lines.check(k / 30 + j * 0.005)
        for j in range(1, 40):  # then they stop: one stop line, after 3 frames of 33 ms
            lines.check(59 / 30 + j * 0.005)
        return lines, [x for x in out.lines if "stop" in x]

    with caplog.at_level(logging.WARNING, logger="formation.driver"):
        learnt, stops = drive(3.0)
    # the one stop line after the last command (none between commands)
    assert len(stops) == 1 and stops[-1]["stop"] == "no command for 0.100 s", stops
    assert learnt.timeout_s == pytest.approx(0.1)
    assert [r.getMessage() for r in caplog.records] == [
        "driver 1: frames come every 0.033 s, slower than the rate this driver was given: a stop line after 0.100 s "
        "without a command (--rate HZ, the bridge's, to say so)"]
    fixed, stops = drive(None)  # --rate given: as told (a stop line between most two commands)
    assert fixed.timeout_s == 0.03 and len(stops) > 40


def test_the_role_check_lets_through_the_roles_a_process_may_take_and_users_made_by_hand(tmp_path):
    """check_role refuses only another of the run's roles: the bridge may take the injector's
    credentials, the recorder the admin's, and a user the run did not make is left to the router."""
    from agents.core.errors import FormationError
    from agents.transport import check_role

    def creds(user):
        path = tmp_path / f"{user}.json"
        path.write_text(json.dumps({"user": user, "password": "x"}))
        return path

    check_role(creds("injector"), "mocap", "why", ("injector",))
    check_role(creds("admin"), "recorder", "why", ("admin",))
    check_role(creds("alice"), "follower-1", "why")
    check_role(creds("follower-10"), "follower-10", "why")
    check_role(None, "leader", "why")  # --no-auth
    with pytest.raises(FormationError, match="those of follower-1, not of follower-10"):
        check_role(creds("follower-1"), "follower-10", "why")


def test_one_command_of_a_far_stamp_does_not_lengthen_the_drivers_timeout_and_slow_frames_lengthen_it_to_1_s():
    """The learnt timeout took any two commands' stamps: one forged (or glitched) stamp of 1e6 s
    after the last made the timeout days long, and the stop line never came. It now takes two
    agreeing periods of consecutive frames, and at most 1 s."""
    key = wire.cmd_key("default", 1)
    lines = CommandLines(1, "default", 0.03, _Out(), 3.0)

    def command(seq, stamp):
        lines.accept(key, wire.encode(wire.Command(version=wire.PROTOCOL_VERSION, sender=1, seq=seq, stamp=stamp,
                                                   wall=0.0, v=0.1, w=0.0, frame_wall=0.0)), 0.0)

    for seq, stamp in ((0, 0.0), (1, 0.01), (2, 1e6), (3, 1e6 + 0.01)):
        command(seq, stamp)
    assert lines.timeout_s == 0.03
    for seq in range(4, 8):  # a world at 0.5 Hz: 3 frames would be 6 s
        command(seq, 1e6 + 2.0 * seq)
    assert lines.timeout_s == 1.0


def test_a_driver_waiting_for_its_router_ends_when_the_program_reading_it_ends(tmp_path):
    """A driver whose base program ended while it still waited for its router retried the router
    for its whole patience (30 s) with nothing to write to; it now ends at once with one line, as
    a bridge whose tracker ends does."""
    import subprocess
    import sys
    import time

    proc = subprocess.Popen([sys.executable, "-m", "deploy.cli", "driver", "deploy/scenarios/paper-formation.toml",
                             "--id", "1", "--router", "tcp/127.0.0.1:9"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, cwd=ROOT)
    try:
        time.sleep(1.5)  # (started, waiting for the router)
        assert proc.poll() is None
        proc.stdout.close()  # the base program ends
        _, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 1
    assert err.decode().strip().splitlines()[-1] == ("formation driver: error: the program reading its commands "
                                                      "ended before a router answered")


class _FullPipe(_Out):
    """A base program that read ``room`` lines and then stopped reading."""

    def __init__(self, room):
        super().__init__()
        self.room = room

    def __call__(self, line):
        if len(self.lines) >= self.room:
            raise BlockingIOError
        super().__call__(line)


def test_a_base_program_that_stops_reading_is_said_at_the_first_dropped_line_then_every_10_s(caplog):
    """A base program that stopped reading left the base on its last line, and the driver dropped
    549 command lines without a word until its SIGTERM. It now says so at the first dropped line,
    then once every 10 s while lines are dropped (not once a line)."""
    lines = CommandLines(1, "default", 0.03, _FullPipe(room=50))
    key = wire.cmd_key("default", 1)
    with caplog.at_level(logging.WARNING, logger="formation.driver"):
        for seq in range(2550):  # 25.5 s at 100 Hz: the pipe full after 0.5 s
            lines.accept(key, _cmd(1, seq), seq * 0.01)
    said = [r.getMessage() for r in caplog.records]
    assert said == [
        "driver 1: the base program is not reading its commands as they come: its pipe is full and command lines are "
        "being dropped (it should read every line as it comes and act on the newest; on a loaded machine a base "
        "program that does may still be starved of CPU)",
        "driver 1: 1000 more command lines dropped in the last 10 s (1001 in all): the base program still does not "
        "read them, and no stop line can reach the base",
        "driver 1: 1000 more command lines dropped in the last 10 s (2001 in all): the base program still does not "
        "read them, and no stop line can reach the base"], said
    assert (lines.commands, lines.dropped) == (50, 2500)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="formation.driver"):
        lines.check(30.0)  # commands stopped: no room for the stop line either, said once
        lines.check(30.01)
    assert [r.getMessage() for r in caplog.records] == [
        "driver 1: no room in the base's pipe for a stop line: the base program is not reading (tried again until it "
        "fits)"]


def test_a_driver_that_ends_owing_its_base_a_stop_line_says_so_and_knows_it(caplog):
    """The exit code follows `lost_stop` (1): a driver that could not write its last stop line, to a
    full pipe or to a base program gone, exited 0."""
    key = wire.cmd_key("default", 1)
    full = CommandLines(1, "default", 0.03, _FullPipe(room=1))
    full.accept(key, _cmd(1, 1), 1.0)
    with caplog.at_level(logging.ERROR, logger="formation.driver"):
        full.finish(patience_s=0.05)
    assert full.lost_stop and "no room in the base's pipe for the last stop line" in caplog.text
    out = _Out()
    gone = CommandLines(1, "default", 0.03, out)
    gone.accept(key, _cmd(1, 1), 1.0)
    out.broken = True
    gone.accept(key, _cmd(1, 2), 1.01)  # the base program ended while the base moved
    gone.finish()
    assert gone.closed.is_set() and gone.lost_stop
    told = CommandLines(1, "default", 0.03, _Out())
    told.accept(key, _cmd(1, 1), 1.0)
    told.finish()
    assert not told.lost_stop and told.write.lines[-1]["stop"] == "driver stopped"
    idle = CommandLines(1, "default", 0.03, _FullPipe(room=0))
    idle.finish(patience_s=0.05)  # never moved: no stop line owed
    assert not idle.lost_stop


def test_frequent_stop_lines_are_warned_of_at_most_once_in_10_s_naming_timeout_frames(caplog):
    """With --timeout-frames 3 on a loaded machine each driver wrote hundreds of stop lines (the base
    jerks), said only at INFO at the end. More than 5 % of the last 10 s's lines now get a warning
    naming the knob, at most one in 10 s; one stop per pause gets none."""
    key = wire.cmd_key("default", 1)
    lines = CommandLines(1, "default", 0.03, _Out())
    with caplog.at_level(logging.WARNING, logger="formation.driver"):
        t = 0.0
        for seq in range(1000):  # 25 s: commands every 20 ms, and every 10th 40 ms late: a stop line before it
            t += 0.06 if seq % 10 == 9 else 0.02
            lines.check(t - 0.005)
            lines.accept(key, _cmd(1, seq), t)
    said = [r.getMessage() for r in caplog.records]
    assert len(said) == 3 and lines.stops == 100, (said, lines.stops)  # at about 0.7, 10.7 and 20.7 s
    assert said[0].startswith("driver 1: 3 of its last ") and said[0].endswith(
        "lines (10 s) were stop lines: commands come more than the timeout (0.030 s) apart, and the base stops and "
        "drives again (it jerks); raise --timeout-frames (a loaded machine's commands come late)"), said[0]
    caplog.clear()
    calm = CommandLines(1, "default", 0.03, _Out())
    with caplog.at_level(logging.WARNING, logger="formation.driver"):
        for k in range(20):  # 1 s of commands, then a pause with its stop line, 20 times
            for seq in range(100):
                calm.accept(key, _cmd(1, seq), 2.0 * k + seq * 0.01)
            calm.check(2.0 * k + 1.5)
    assert calm.stops == 20 and not caplog.records


def test_a_theta_beyond_2_pi_is_published_wrapped_and_warned_of_once_per_body_as_degrees(avoidance, caplog):
    """A tracker sending degrees (a heading of 90) was taken without a word, its theta wrapped."""
    book = PoseBook(avoidance)
    with caplog.at_level(logging.WARNING, logger="formation.bridge"):
        for k in range(3):
            book.feed(b'{"id": 1, "x": 0.5, "y": -1.0, "theta": 90}\n', 10.0 + k * 0.01)
        book.feed(b'{"id": 2, "x": 1.0, "y": 2.0, "theta": -180.0}\n', 10.0)
        book.feed(b'{"id": 3, "x": 1.0, "y": 0.0, "theta": 3.1}\n', 10.0)  # radians: nothing to say
    assert [r.getMessage() for r in caplog.records] == [
        f"bridge: body {i}: theta {t}, beyond 2 pi: is the tracker sending degrees? the bridge takes radians (published "
        "as it is; later ones of this body are only counted)" for i, t in ((1, 90), (2, -180))]
    assert _bodies(book, 10.03)[1].theta == pytest.approx(90 - 28 * math.pi)  # published, wrapped, as before
    assert book.implausible == {"theta": 4} and not book.rejected
    assert book.end_line(7, True) == ("bridge: 5 input lines (none rejected), 7 frames published (end of input); taken "
                                      "but implausible: 4 with theta beyond 2 pi")


def test_a_body_faster_than_max_speed_between_two_frames_is_published_and_warned_of_once(avoidance, caplog):
    """A replayed old line (a body 2 m away for one frame) and a tracker in millimetres were taken
    without a word, and a follower of the jumping body was commanded 7 m/s."""
    period = 0.01

    def frames(book, poses, t0=0.0):
        """One frame per entry of ``poses`` ({id: (x, y)} fed just before it), 100 Hz."""
        for k, step in enumerate(poses):
            now = 100.0 + t0 + k * period
            for bid, (x, y) in step.items():
                book.feed(json.dumps({"id": bid, "x": x, "y": y, "theta": 0.0}).encode(), now - 0.002)
            book.bodies(now, 3 * period, stamp=t0 + k * period)

    book = PoseBook(avoidance)
    obstacle = avoidance.obstacle_ids[0]
    with caplog.at_level(logging.WARNING, logger="formation.bridge"):
        # robot 1 at 1 m/s, robot 2 standing; the replayed line puts robot 1 2 m back at t = 0.50 s;
        # the obstacle's first line moves it 0.5 m from where the scenario put it (not a jump)
        steps = [{1: (0.01 * k, 0.0), 2: (1.0, 1.0)} for k in range(100)]
        steps[50] = {1: (-1.51, 0.0), 2: (1.0, 1.0)}
        steps[20][obstacle] = tuple(avoidance.obstacle_positions[0] + [0.5, 0.0])
        frames(book, steps)
        # a stale gap: robot 2 lost for 1 s, seen again 3 m away (3 m/s: fine)
        frames(book, [{2: (4.0, 1.0)}], t0=2.0)
    said = [r.getMessage() for r in caplog.records]
    assert said == ["bridge: body 1: moved 2.000 m in 0.010 s between the frames of t = 0.49 s and t = 0.50 s (200 m/s, "
                    "more than --max-speed 10 m/s): a replayed old line, another body's pose, or a tracker in "
                    "millimetres? the bridge takes metres (published as it is; later ones of this body are only "
                    "counted)"], said
    assert book.implausible == {"jump": 2}  # there and back
    assert book.end_line(101, False).endswith("frames published; taken but implausible: 2 jumps faster than 10 m/s")
    # millimetres: -1500, -2000 standing (within the wire's range), the tracker's noise of 1 mm a frame
    mm = PoseBook(avoidance, max_speed=5.0)
    with caplog.at_level(logging.WARNING, logger="formation.bridge"):
        caplog.clear()
        frames(mm, [{3: (-1500.0 + (k % 2), -2000.0)} for k in range(10)])
    assert mm.implausible == {"jump": 9, "far": 10} and len(caplog.records) == 2
    jumps = [r.getMessage() for r in caplog.records if "moved" in r.getMessage()]
    assert len(jumps) == 1 and "body 3: moved 1.000 m in 0.010 s" in jumps[0]
    assert "more than --max-speed 5 m/s" in jumps[0]
    assert _bodies(mm, 100.09)[3].x == -1500.0 + 1  # published as it is


def test_a_body_far_from_every_place_of_the_scenario_is_published_and_warned_of_once(avoidance, caplog):
    """A tracker in millimetres whose bodies stand perfectly still was taken without a word (no
    jump to see): robot 1 at (1500, -2000) for (1.5, -2.0). A body 40 m away is not warned of."""
    book = PoseBook(avoidance)
    with caplog.at_level(logging.WARNING, logger="formation.bridge"):
        for k in range(3):
            book.feed(b'{"id": 1, "x": 1500, "y": -2000, "theta": 0.1}\n', 10.0 + k * 0.01)
        book.feed(b'{"id": 2, "x": 1500, "y": -2000, "theta": 0.1, "valid": false}\n', 10.0)  # (invalid: not looked at)
        x0, y0 = avoidance.initial_poses[3, :2]
        book.feed(json.dumps({"id": 3, "x": x0 + 40.0, "y": y0, "theta": 0.0}).encode(), 10.0)
    messages = [r.getMessage() for r in caplog.records]
    assert messages == [
        "bridge: body 1: at (1500, -2000), 2497 m outside the area of the scenario's bodies and the leader's path "
        "(more than 50 m): is the tracker sending millimetres? the bridge takes metres (published as it is; later "
        "ones of this body are only counted)"], messages
    assert book.implausible == {"far": 3} and not book.rejected
    assert _bodies(book, 10.03)[1].x == 1500.0  # published as it is
    assert book.end_line(4, False).endswith("taken but implausible: 3 farther than 50 m from the scenario's area")
    # the area takes in the leader's path: a body 80 m down a straight reference is none of it
    from deploy.scenario import parse_scenario

    far_road = parse_scenario(avoidance.text.replace('w = "0.3"', 'w = "0"').replace("duration_s = 80.0", "duration_s = 1000.0"),
                              "road.toml")
    road = PoseBook(far_road)
    x0, y0, th0 = far_road.initial_poses[0]
    road.feed(json.dumps({"id": 0, "x": x0 + 80 * math.cos(th0), "y": y0 + 80 * math.sin(th0), "theta": th0}).encode(), 1.0)
    assert not road.implausible


def test_the_bridge_takes_max_speed_on_its_command_line():
    from deploy.cli import build_parser

    args = build_parser("bridge").parse_args(["bridge", "s.toml", "--max-speed", "3"])
    assert args.max_speed == 3.0
    assert build_parser("bridge").parse_args(["bridge", "s.toml"]).max_speed == 10.0


def test_a_robot_without_a_valid_pose_for_half_a_second_is_said_and_so_is_its_return(avoidance, caplog):
    """(From a user's trial) an occluded body and a tracker gone quiet for under the drivers' and
    launcher's patience showed nowhere in a headless run: their robots just stood."""
    period = 0.01
    book = PoseBook(avoidance)

    def tick(k, seen):
        now = 100.0 + k * period
        for bid in seen:
            book.feed(json.dumps({"id": bid, "x": float(bid), "y": 0.0, "theta": 0.0}).encode(), now - 0.002)
        book.bodies(now, 3 * period, stamp=k * period)

    with caplog.at_level(logging.WARNING, logger="formation.bridge"):
        for k in range(200):
            # robot 2 occluded 0.5-1.5 s; robots 1 and 3 silent 0.2 s (under LOST_SAY_S: nothing said)
            seen = [0] + ([1, 3] if not 100 <= k < 120 else []) + ([2] if not 50 <= k < 150 else [])
            tick(k, seen)
    messages = [r.getMessage() for r in caplog.records]
    assert messages == [
        "bridge: robot 2: no valid pose for 0.5 s (a line with valid false, or none fresher than --stale-frames): "
        "stopped until poses come again",
        "bridge: robot 2: valid poses again"], messages
    assert book.end_line(200, False).endswith("; robots without a valid pose for 0.5 s or more: 1 time")


def _quat_about(axis, angle):
    """The unit quaternion (qx, qy, qz, qw) of a rotation by ``angle`` about the unit ``axis``."""
    s = math.sin(angle / 2)
    return (axis[0] * s, axis[1] * s, axis[2] * s, math.cos(angle / 2))


@pytest.mark.parametrize("angle", [0.0, 0.3, 1.57, -2.5, math.pi])
def test_a_quaternion_gives_the_heading_of_the_bodys_x_axis_about_the_trackers_vertical(angle):
    from deploy.bridge import heading_of_quaternion

    def same(a, b):
        return abs(math.remainder(a - b, 2 * math.pi)) < 1e-12

    assert same(heading_of_quaternion(*_quat_about((0, 0, 1), angle)), angle)  # z up: yaw
    assert same(heading_of_quaternion(*_quat_about((0, 1, 0), angle), up="y"), angle)  # y up, about y
    # a quaternion not of norm 1 is normalised; a small tilt (roll about x) leaves the heading
    qx, qy, qz, qw = _quat_about((0, 0, 1), angle)
    assert same(heading_of_quaternion(3 * qx, 3 * qy, 3 * qz, 3 * qw), angle)
    roll = _quat_about((1, 0, 0), 0.2)  # the body rolled, then turned: q = q_yaw * q_roll
    w1, x1, y1, z1 = qw, qx, qy, qz
    w2, x2, y2, z2 = roll[3], roll[0], roll[1], roll[2]
    q = (w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2, w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
         w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2, w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2)
    assert same(heading_of_quaternion(*q), angle)
    with pytest.raises(ValueError, match="norm 0"):
        heading_of_quaternion(0.0, 0.0, 0.0, 0.0)


def _hamilton(a, b):
    """The quaternion product a * b of (qx, qy, qz, qw) tuples."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)


def _rotation(axis, angle):
    """The 3x3 rotation matrix by ``angle`` about a coordinate axis (0, 1, 2), by its own formula."""
    import numpy as np

    c, s = math.cos(angle), math.sin(angle)
    i, j = [k for k in range(3) if k != axis]
    m = np.eye(3)
    m[i, i], m[i, j], m[j, i], m[j, j] = c, -s, s, c
    if axis == 1:  # (about y the plane is z-x: the sine's sign follows the cyclic order)
        m[i, j], m[j, i] = s, -s
    return m


@pytest.mark.parametrize("seed", range(6))
def test_a_quaternion_of_any_tilt_gives_the_heading_of_the_rotated_x_axis_on_the_floor(seed):
    """(A review) the test above composes a yaw with tilts about the body's own x, which leave e_x
    where it is: 2 * atan2(qz, qw) passed it. Here the body is tilted in the world's frame too, and
    the heading is checked against the x axis rotated by the rotation matrices of the same turns,
    for a z-up tracker and a y-up one."""
    import numpy as np

    from deploy.bridge import heading_of_quaternion

    rng = np.random.default_rng(seed)
    for up, vertical in (("z", 2), ("y", 1)):
        turns = [(int(a), float(rng.uniform(-0.6, 0.6))) for a in rng.permutation(3)]  # a tilt of up to 0.6 rad a turn
        turns.append((vertical, float(rng.uniform(-math.pi, math.pi))))  # and a heading
        matrix, quat = np.eye(3), (0.0, 0.0, 0.0, 1.0)
        for axis, angle in turns:  # each turn about the world's axis: applied on the left
            unit = [0.0, 0.0, 0.0]
            unit[axis] = 1.0
            matrix = _rotation(axis, angle) @ matrix
            quat = _hamilton(_quat_about(unit, angle), quat)
        fx, fy, fz = matrix @ np.array([1.0, 0.0, 0.0])
        expected = math.atan2(fy, fx) if up == "z" else math.atan2(-fz, fx)
        got = heading_of_quaternion(*quat, up=up)
        assert abs(math.remainder(got - expected, 2 * math.pi)) < 1e-9, (up, turns, got, expected)
        assert abs(math.remainder(got - 2 * math.atan2(quat[2 if up == "z" else 1], quat[3]), 2 * math.pi)) > 1e-6


def test_the_bridge_takes_a_quaternion_and_a_y_up_tracker(avoidance, caplog):
    """(A user's trial) a tracker's quaternion was ignored, and a y-up tracker (Motive) had to be
    converted by the lab's script, with no word of how."""
    q = _quat_about((0, 0, 1), 0.8)
    book = PoseBook(avoidance)
    book.feed(json.dumps({"id": 1, "x": 0.5, "y": -1.0, "qx": q[0], "qy": q[1], "qz": q[2], "qw": q[3]}).encode(), 10.0)
    book.feed(json.dumps({"id": 2, "x": 1.0, "y": 2.0, "theta": 0.1, "qx": 0, "qy": 0, "qz": 1, "qw": 0}).encode(), 10.0)
    with caplog.at_level(logging.WARNING, logger="formation.bridge"):
        book.feed(b'{"id": 3, "x": 1.0, "y": 2.0}', 10.0)  # neither: dropped, counted
    bodies = _bodies(book, 10.0)
    assert bodies[1].theta == pytest.approx(0.8) and bodies[2].theta == pytest.approx(0.1)  # (theta first)
    assert 3 not in bodies and book.rejected == {"invalid pose": 1}
    assert "a pose needs theta, or the quaternion qx, qy, qz, qw" in caplog.records[0].getMessage()
    # y up: the floor's (x, y) are (x, -z), the heading about y; a line without z is dropped
    up = PoseBook(avoidance, up="y")
    q = _quat_about((0, 1, 0), -1.2)
    up.feed(json.dumps({"id": 1, "x": 0.5, "y": 0.1, "z": 1.5, "qx": q[0], "qy": q[1], "qz": q[2], "qw": q[3]}).encode(),
            10.0)
    up.feed(b'{"id": 2, "x": 1.0, "y": 0.1, "theta": 0.3}', 10.0)
    body = _bodies(up, 10.0)[1]
    assert (body.x, body.y) == (0.5, -1.5) and body.theta == pytest.approx(-1.2)
    assert up.rejected == {"invalid pose": 1}
    # (a review) a lost body, sent with a zero quaternion (and no z) and "valid": false, is taken
    # as lost where it last was; it was dropped as an invalid pose, its last pose left valid
    up.feed(b'{"id": 1, "x": 0.0, "y": 0.0, "qx": 0, "qy": 0, "qz": 0, "qw": 0, "valid": false}', 10.01)
    lost = _bodies(up, 10.01)[1]
    assert not lost.valid and (lost.x, lost.y) == (0.5, -1.5) and lost.theta == pytest.approx(-1.2)
    assert up.rejected == {"invalid pose": 1}
    # z and a quaternion not used are not checked: a z in millimetres under --up z drops no pose
    book.feed(b'{"id": 3, "x": 1.0, "y": 2.0, "z": 20000, "theta": 0.2}', 10.0)
    assert _bodies(book, 10.0)[3].theta == pytest.approx(0.2) and book.rejected == {"invalid pose": 1}


def test_the_bridge_takes_up_on_its_command_line():
    from deploy.cli import build_parser

    assert build_parser("bridge").parse_args(["bridge", "s.toml", "--up", "y"]).up == "y"
    assert build_parser("bridge").parse_args(["bridge", "s.toml"]).up == "z"
