"""The distributed fleet for real: a zenoh router on loopback, one OS process per robot."""

from __future__ import annotations

import json
import logging
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from agents import wire
from agents.transport import open_client
from deploy.scenario import load_scenario
from mocap_sim.recording import load_recording, run_from_recording
from mocap_sim.report import run_from_sim
from mocap_sim.sim import simulate

from tests.support import router_subscriptions

from .fleet import SCENARIOS, FleetRun, pid_alive, wait_until

pytestmark = pytest.mark.slow


def test_lockstep_run_reproduces_the_simulator(tmp_path):
    """`run --lockstep` of paper-formation (no noise) gives `formation sim`'s trajectories to 1e-6."""
    rec = tmp_path / "run.mcap"
    with FleetRun(SCENARIOS / "paper-formation.toml", "--lockstep", "--duration", "12", "--record", str(rec),
                  run_dir=tmp_path / "run") as fleet:
        assert fleet.wait(120) == 0, "\n".join(fleet.lines)
    run = run_from_recording(rec)
    sc = load_scenario(SCENARIOS / "paper-formation.toml")
    ref = simulate(sc, duration=12.0)
    poses = ref.trajectory.poses[:, 0]
    assert run.poses.shape == poses.shape  # every frame recorded, none missing
    d = run.poses - poses
    d[..., 2] = np.angle(np.exp(1j * d[..., 2]))
    assert np.abs(d).max() < 1e-6
    assert np.nanmax(np.abs(run.cmd - ref.trajectory.cmd[:, 0])) < 1e-6
    assert np.abs(run.E - ref.E[:, 0]).max() < 1e-6
    # the report's other series mean the same in both: the gains a tick's command used (over the
    # bodies around, from the followers' telemetry) and the observers' error
    sim_run = run_from_sim(ref)
    for got, want in ((run.gain_min, sim_run.gain_min), (run.gain_max, sim_run.gain_max)):
        assert np.isfinite(got).mean() > 0.99
        assert np.nanmax(np.abs(got - want)) < 1e-6
    assert sim_run.gain_min.min() < 1.0 < sim_run.gain_max.max(), "the dynamic gains moved"
    known = ~np.isnan(run.gains[:, :, 0])  # the ticks whose telemetry was recorded
    assert known.mean() > 0.99 and np.array_equal(np.isnan(run.gains[known]), np.isnan(sim_run.gains[known]))
    assert np.nanmax(np.abs(run.gains - sim_run.gains)) < 1e-6  # every pair's gain (telemetry's `gains`)
    assert np.nanmax(np.abs(run.observer_error - sim_run.observer_error)) < 1e-6


def test_a_lockstep_run_given_a_speed_keeps_to_it_and_is_still_the_simulators_run(tmp_path):
    """`run --lockstep --speed K` (to watch a deterministic run) went as fast as the robots answered,
    the --speed unused without a word. The world now publishes no faster than K times real time,
    and the run stays `formation sim`'s."""
    rec = tmp_path / "run.mcap"
    speed = 0.2
    with FleetRun(SCENARIOS / "paper-formation.toml", "--lockstep", "--speed", f"{speed}", "--duration", "1",
                  "--record", str(rec), run_dir=tmp_path / "run") as fleet:
        assert fleet.wait(120) == 0, "\n".join(fleet.lines)
    sc, topics = load_recording(rec)
    frames = [m for _t, m in topics[wire.frame_key(sc.spec.fleet)]]
    simulated = frames[-1]["stamp"] - frames[0]["stamp"]
    assert simulated > 0.98
    # (a lower bound only: a slow machine answers later, never sooner; unpaced it took about 1 s)
    assert frames[-1]["wall"] - frames[0]["wall"] >= 0.98 * simulated / speed
    run = run_from_recording(rec)
    ref = simulate(sc, duration=1.0)
    d = run.poses - ref.trajectory.poses[:, 0]
    d[..., 2] = np.angle(np.exp(1j * d[..., 2]))
    assert np.abs(d).max() < 1e-6


def test_a_lockstep_run_with_set_runs_every_process_on_the_overridden_scenario(tmp_path):
    """`run --set`: the launcher hands its processes the scenario with the fields set
    (RUN_DIR/scenario.toml), so the lockstep run is `formation sim --set`'s, not the file's.
    Acceleration limits among them: each follower process ramps its commands from its last
    one as the simulator does from the world's."""
    from deploy.overrides import set_arg

    sets = ["controller.alpha=2", "apf.R=0.5", "followers.3.xi=[-1.2, -0.8]", "controller.accel_v_max=1",
            "controller.accel_w_max=2"]
    rec = tmp_path / "run.mcap"
    argv = [a for s in sets for a in ("--set", s)]
    with FleetRun(SCENARIOS / "paper-formation.toml", *argv, "--lockstep", "--duration", "4", "--record", str(rec),
                  run_dir=tmp_path / "run") as fleet:
        assert fleet.wait(120) == 0, "\n".join(fleet.lines)
    sc = load_scenario(SCENARIOS / "paper-formation.toml", [set_arg(s) for s in sets])
    assert load_scenario(tmp_path / "run" / "scenario.toml").spec == sc.spec
    recorded, _ = load_recording(rec)
    assert recorded.spec == sc.spec
    run = run_from_recording(rec)
    ref = simulate(sc, duration=4.0).trajectory.poses[:, 0]
    plain = simulate(load_scenario(SCENARIOS / "paper-formation.toml"), duration=4.0).trajectory.poses[:, 0]
    assert run.poses.shape == ref.shape
    d = run.poses - ref
    d[..., 2] = np.angle(np.exp(1j * d[..., 2]))
    assert np.abs(d).max() < 1e-6
    assert np.abs(run.poses[..., :2] - plain[..., :2]).max() > 0.05  # (the fields set made another run)
    steps = np.abs(np.diff(run.cmd[:, 1:], axis=0))  # the followers' commands, tick to tick
    assert steps[..., 0].max() <= 0.01 + 1e-9 and steps[..., 1].max() <= 0.02 + 1e-9
    assert np.abs(run.cmd[:, 1:, 0]).max() > 0.3  # (driving, by steps of at most accel dt)


def _imperfect_mocap_scenario(tmp_path) -> Path:
    """paper-formation with pose noise, one frame of latency and 30 % per-body dropout."""
    text = (SCENARIOS / "paper-formation.toml").read_text()
    assert text.count("\nrate_hz = 100.0\n") == 1
    text = text.replace("\nrate_hz = 100.0\n", "\nrate_hz = 100.0\nnoise_xy_m = 0.002\nnoise_theta_rad = 0.005\n"
                        "latency_frames = 1\ndropout = 0.3\nseed = 7\n")
    path = tmp_path / "noisy.toml"
    path.write_text(text)
    return path


def test_lockstep_run_reproduces_the_simulator_with_an_imperfect_mocap(tmp_path):
    """The same discrete time under imperfect sensing: with pose noise, one frame of latency and
    30 % per-body dropout (the mocap process draws the simulator's frames from the same seed), a
    lockstep run gives `formation sim`'s commands to 1e-6, watchdog stops of the leader and the
    followers included (measured 4.4e-14; before the simulated leader's watchdog went through
    pose_is_stale, the leader parted from it at tick 70). The recording's poses are the mocap's
    measurements, so the commands are what is compared: the same commands in the same world are
    the same true poses."""
    scenario = _imperfect_mocap_scenario(tmp_path)
    rec = tmp_path / "run.mcap"
    with FleetRun(scenario, "--lockstep", "--duration", "6", "--record", str(rec), run_dir=tmp_path / "run") as fleet:
        assert fleet.wait(120) == 0, "\n".join(fleet.lines)
    run = run_from_recording(rec)
    ref = simulate(load_scenario(scenario), duration=6.0)
    cmd_ref = ref.trajectory.cmd[:, 0]
    assert run.cmd.shape == cmd_ref.shape == (601, 4, 2) and not np.isnan(run.cmd).any()
    assert np.abs(run.cmd - cmd_ref).max() < 1e-6
    # the run did meet what it is about: frames without a body, watchdog stops, noisy poses
    stopped = ref.trajectory.stopped[:, 0]
    leader_blind = (cmd_ref[1:, 0, 0] == 0.0) & (ref.leader_ref[1:, 0] != 0.0)  # v_L(0) = 0 does not count
    assert stopped.any() and leader_blind.any()
    assert np.abs(run.poses - ref.trajectory.poses[:, 0]).max() > 1e-3


def _lockstep_run_with_world_control(tmp_path, sc_path: Path, actions: list[str], *, duration: float = 4.0):
    """A lockstep run of ``duration`` s in which the operator sends ``actions`` (WorldControl,
    0.5 s of wall time apart) once the run is at t = 1.5 s; the recording's path and the run."""
    sc = load_scenario(sc_path)
    rec = tmp_path / "run.mcap"
    stamps: list[float] = []
    with FleetRun(sc_path, "--lockstep", "--duration", f"{duration:g}", "--record", str(rec),
                  run_dir=tmp_path / "run") as fleet:
        with open_client([fleet.endpoint], fleet.creds("admin")) as watch, \
                open_client([fleet.endpoint], fleet.creds("operator")) as operator:
            inbox = wire.Inbox(wire.MocapFrame, logging.getLogger("test"), check_seq=False)

            def on_frame(sample):
                msg = inbox.accept(str(sample.key_expr), sample.payload.to_bytes())
                if msg is not None:
                    stamps.append(msg.stamp)

            sub = watch.declare_subscriber(wire.frame_key(sc.spec.fleet), on_frame)
            wait_until(lambda: stamps and stamps[-1] >= 1.5, 60, "the run at t = 1.5 s")
            for k, action in enumerate(actions):
                if k:
                    time.sleep(0.5)
                operator.put(wire.ctl_mocap_key(sc.spec.fleet),
                             wire.encode(wire.WorldControl(version=wire.PROTOCOL_VERSION, action=action)))
            n = len(stamps)
            wait_until(lambda: len(stamps) > n + 10, 30, "frames after the last control message")
            sub.undeclare()
        assert fleet.wait(120) == 0, "\n".join(fleet.lines)
    return rec, fleet


def test_a_world_reset_starts_the_lockstep_run_again_from_tick_0(tmp_path):
    """A reset (the dashboard's, on the mocap's control key) mid-run: the world, its noise, the
    leader and every follower start again, so what follows is `formation sim` from t = 0 again, to
    1e-6, with the imperfect mocap above (measured 3.4e-14 in 12 runs, 4 of them with a CPU hog).
    Before, a follower that read the reset frame after a quicker neighbour had answered it dropped
    that sample with the old run's, and its next tick went without it: 0.025-0.06 off from the
    second tick after the reset, in 2 of 9 runs (tests/unit/test_follower_node.py has the case)."""
    scenario = _imperfect_mocap_scenario(tmp_path)
    rec, _ = _lockstep_run_with_world_control(tmp_path, scenario, ["reset"])
    run = run_from_recording(rec)
    back = np.flatnonzero(np.diff(run.t) < 0)
    assert back.size == 1, "one reset"
    k = int(back[0]) + 1
    assert run.t[k] == 0.0 and run.t[k - 1] >= 1.5 and run.t[-1] >= 4.0 - 1e-9
    cmd_ref = simulate(load_scenario(scenario), duration=4.0).trajectory.cmd[:, 0]
    after = len(run.t) - k
    assert not np.isnan(run.cmd).any()
    assert np.abs(run.cmd[:k] - cmd_ref[:k]).max() < 1e-6  # before the reset
    assert np.abs(run.cmd[k:] - cmd_ref[:after]).max() < 1e-6  # and after it, from t = 0


def test_a_paused_lockstep_run_goes_on_as_if_it_had_not_paused(tmp_path):
    """Pause, 0.5 s, resume (the dashboard's buttons) mid-run: the run is `formation sim`'s to 1e-6
    (measured 3.4e-14). Before, a pause that came while the world waited for a tick's commands
    skipped that tick's step, the first frame after the resume repeated its time, and every
    follower stepped it again from an estimate moved back along its rates: 0.16-0.18 off from the
    pause on, in 5 of 5 runs, also without mocap noise."""
    scenario = _imperfect_mocap_scenario(tmp_path)
    rec, fleet = _lockstep_run_with_world_control(tmp_path, scenario, ["pause", "resume"])
    _, topics = load_recording(rec)
    frames = [m for _, m in topics[wire.frame_key(load_scenario(scenario).spec.fleet)]]
    paused = sum(bool(f.get("paused")) for f in frames)
    assert paused >= 10, "the world paused"
    # no robot answers a paused frame, and none is counted as having missed one
    stats = fleet.mocap_stats()
    assert stats["paused_frames"] >= paused and stats["ticks"] >= len(frames)  # (a recording may miss a frame)
    assert all(s["missed"] == 0 for s in stats["robots"].values()), stats["robots"]
    run = run_from_recording(rec)  # the frames that were not paused
    assert np.all(np.diff(run.t) > 0) and run.t[-1] >= 4.0 - 1e-9
    cmd_ref = simulate(load_scenario(scenario), duration=4.0).trajectory.cmd[:, 0]
    assert run.cmd.shape == cmd_ref.shape and not np.isnan(run.cmd).any()
    assert np.abs(run.cmd - cmd_ref).max() < 1e-6


def test_a_run_at_another_frame_rate_steps_every_robot_at_it(tmp_path):
    """`run --rate 50 --lockstep` (the scenario says 100 Hz): every robot takes its step from the
    frames' period, so the run reproduces `formation sim --dt 0.02` to 1e-6."""
    rec = tmp_path / "run.mcap"
    with FleetRun(SCENARIOS / "paper-formation.toml", "--rate", "50", "--lockstep", "--duration", "6",
                  "--record", str(rec), run_dir=tmp_path / "run") as fleet:
        assert fleet.wait(120) == 0, "\n".join(fleet.lines)
    run = run_from_recording(rec)
    assert run.metrics["dt_s"] == 0.02 and np.allclose(np.diff(run.t), 0.02)
    ref = simulate(load_scenario(SCENARIOS / "paper-formation.toml"), dt=0.02, duration=6.0)
    assert run.poses.shape == ref.trajectory.poses[:, 0].shape == (301, 4, 3)
    d = run.poses - ref.trajectory.poses[:, 0]
    d[..., 2] = np.angle(np.exp(1j * d[..., 2]))
    assert np.abs(d).max() < 1e-6
    assert np.abs(run.E - ref.E[:, 0]).max() < 1e-6
    stats = fleet.mocap_stats()
    assert stats["ticks"] >= 300 and all(s["answered"] >= 300 for s in stats["robots"].values())
    # the launcher's last line: the mocap's count over every frame (true poses), not a sample
    end = [line for line in fleet.lines if line.startswith("end: ")]
    assert len(end) == 1, fleet.lines[-10:]
    closest = ref.metrics()["min_distance_m"]
    assert stats["min_distance_m"] == pytest.approx(closest, abs=1e-6) and stats["collision_frames"] == 0
    assert f"min distance {closest:.3f} m" in end[0] and "collisions 0 ticks" in end[0], end[0]
    assert f"frames {stats['ticks']}" in end[0] and "t = 6.0" in end[0], end[0]


# The real-time run's speed. 5 (2 ms ticks) held on this machine most of 2026-12-18 (the figures
# below), then, the machine slower (paper-avoidance at 258 us a tick in-process instead of 181),
# failed with E(40) = 1.0, 7.5 and 7.9, the last two with the previous landing's code as well: the
# processes could not keep 2 ms ticks. This is a test of the distributed fleet, not of the
# machine's speed; speed 5 is measured by hand, with the command in the README.
REAL_TIME_SPEED = 2.0


def test_avoidance_in_real_time_matches_in_process_run(tmp_path):
    """paper-avoidance distributed in real time (REAL_TIME_SPEED) for its full 80 s: no collision,
    E(40 s) close to the sim."""
    rec = tmp_path / "run.mcap"
    with FleetRun(SCENARIOS / "paper-avoidance.toml", "--speed", str(REAL_TIME_SPEED), "--duration", "80", "--record", str(rec),
                  run_dir=tmp_path / "run") as fleet:
        assert fleet.wait(240) == 0, "\n".join(fleet.lines)
    run = run_from_recording(rec)
    m = run.metrics
    assert m["collisions"] == 0 and m["min_distance_m"] > 0.33
    assert run.t[-1] >= 80.0 - 1e-9
    sc = load_scenario(SCENARIOS / "paper-avoidance.toml")
    ref = simulate(sc, duration=80.0)
    k_run = int(np.searchsorted(run.t, 40.0))
    k_ref = int(np.searchsorted(ref.t, 40.0))
    e_run, e_ref = run.E[k_run], ref.E[k_ref, 0]
    # Figures at --speed 5. There (2 ms ticks) every command reaches the world one or more ticks late, so the
    # formation forms later than in process (E(40) = 6.7e-4 there; E starts at 35). Measured E(40):
    # 0.0008-0.0033 in 6 runs early on 2026-12-18; 0.023-0.058 in 5 runs hours later (a sixth
    # failed the old tolerance of 0.05, its value not kept), when the machine's frame-to-command
    # latency was 5.4 ms at the median (99 % of commands late; the command-only floor 2.66 ms,
    # against 1.8-2.0 earlier). Once the launcher sampled frames (11 % of a core less): 0.0006-0.0008
    # in 5 runs, 0.0009-0.0013 in 2 beside a CPU hog (before: 0.013-0.040). Tolerance: 0.1.
    assert abs(e_run - e_ref) <= 0.1, (e_run, e_ref)
    # The followers skip ticks at this speed; their observers still converge as in process (1.18 s)
    # and stay there: under 0.05 in at least 98 % of the ticks after 5 s. (Not "settled to the
    # end": a robot whose command comes more than 3 frames late, 6 ms at this speed, is stopped by
    # the world, and a leader stopped for a few ticks under load takes every estimate past 0.05
    # for half a second, measured; an observer that converged late or drifted fails this.)
    after = run.observer_error[run.t >= 5.0]
    share = float(np.mean(after < 0.05))
    assert share >= 0.98, (share, m["observer_settle_time_s"])
    stats = fleet.mocap_stats()
    assert all(s["answered"] > 0 for s in stats["robots"].values())


def _zid_of(session: zenoh.Session, fleet: FleetRun, robot: int) -> str:
    """The zenoh id of robot `robot`'s session, from the router's view of its liveliness token."""
    token = wire.alive_key("default", robot)
    prefix = f"@/{fleet.router_zid}/router/token/"
    for reply in session.get(prefix + "**", timeout=2.0):
        if reply.ok is not None and str(reply.ok.key_expr)[len(prefix):] == token:
            clients = json.loads(reply.ok.payload.to_bytes())["clients"]
            assert len(clients) == 1
            return clients[0]
    raise AssertionError(f"no token {token} at the router")


def test_topology_is_enforced_at_the_router(tmp_path):
    """In the chain leader->1, 1-2, 2-3, follower 3 holds no subscription on follower 1's estimate
    key, checked in the router's admin space, and holds the one on follower 2's."""
    with FleetRun(SCENARIOS / "paper-formation.toml", "--duration", "30", run_dir=tmp_path / "run") as fleet:
        fleet.wait_for_robots(4)
        with open_client([fleet.endpoint], fleet.creds("admin")) as s:
            fleet.router_zid = str(s.info.routers_zid()[0])
            def tokens():
                return [r for r in s.liveliness().get(wire.alive_prefix("default") + "**", timeout=1.0) if r.ok]

            wait_until(lambda: len(tokens()) >= 5, 30, what="every liveliness token")
            z3 = _zid_of(s, fleet, 3)
            z2 = _zid_of(s, fleet, 2)
            def subscribed():
                subs = router_subscriptions(s, fleet.router_zid)
                return subs if z3 in subs.get(wire.estimate_key("default", 2), []) else None

            subs = wait_until(subscribed, 30, what="follower 3's subscription on follower 2")
            est1 = wire.estimate_key("default", 1)
            assert z3 not in subs.get(est1, [])
            assert z2 in subs.get(est1, [])  # the positive control: 2 does listen to 1
            holders = {k: v for k, v in subs.items() if z3 in v}
            assert "estimate" not in " ".join(k for k in holders if k != wire.estimate_key("default", 2))
            assert not any("*" in k and "estimate" in k for k in holders)
            assert wire.leader_key("default") not in holders  # 3 is not pinned


def test_one_process_per_robot_and_clean_exit_on_sigterm(tmp_path):
    with FleetRun(SCENARIOS / "paper-formation.toml", run_dir=tmp_path / "run") as fleet:
        fleet.wait_for_robots(4)
        kids = fleet.wait_for_children(6, 30)
        followers = [p for p, c in kids.items() if " follower " in c]
        leaders = [p for p, c in kids.items() if " leader " in c]
        assert len(followers) == 3 and len(leaders) == 1
        assert len({c.split("--id")[1].split()[0] for p, c in kids.items() if p in followers}) == 3
        t0 = time.monotonic()
        for pid in kids:
            os.kill(pid, signal.SIGTERM)
        exit_times = {}
        while len(exit_times) < len(kids) and time.monotonic() - t0 < 5:
            for pid in kids:
                if pid not in exit_times and not pid_alive(pid):
                    exit_times[pid] = time.monotonic() - t0
            time.sleep(0.01)
        slow = {kids[p]: t for p, t in exit_times.items() if t > 1.0}
        assert len(exit_times) == len(kids) and not slow, (exit_times, slow)


def test_no_orphan_after_sigkill_of_the_launcher(tmp_path):
    with FleetRun(SCENARIOS / "paper-formation.toml", run_dir=tmp_path / "run") as fleet:
        fleet.wait_for_robots(4)
        kids = fleet.wait_for_children(6, 30)
        assert len(kids) == 6  # router, mocap, leader, 3 followers (headless, no recorder)
        fleet.proc.send_signal(signal.SIGKILL)
        fleet.proc.wait(5)
        try:
            wait_until(lambda: not any(pid_alive(p) for p in kids), 10, what="every child to exit")
        except AssertionError:  # say who stayed and what its log says, then stop it
            alive = {p: c for p, c in kids.items() if pid_alive(p)}
            logs = {f.name: f.read_text(errors="replace")[-600:] for f in (tmp_path / "run" / "logs").glob("*.log")}
            for p in alive:
                try:
                    os.kill(p, signal.SIGKILL)
                except ProcessLookupError:
                    pass
            raise AssertionError(f"still alive 10 s after the launcher's SIGKILL: {alive}; logs: {logs}") from None
