"""A recording's run (mocap_sim.recording.run_from_topics) where followers skipped ticks, as a
follower running in real time does when it is late: the last estimate stands, moved along its
rates, for up to ESTIMATE_HOLD_S; longer gaps stay unknown."""

from __future__ import annotations

import numpy as np
import pytest

from agents import wire
from deploy.record import to_json_obj
from deploy.scenario import load_scenario
from mocap_sim import metrics
from mocap_sim.recording import ESTIMATE_HOLD_S, run_from_topics

V = wire.PROTOCOL_VERSION
DT = 0.01


def _topics(sc, ticks: int, published):
    """Frames 0..ticks-1, every follower's command for each, and, for follower i, an estimate at
    each tick k with published(i, k)."""
    fleet = sc.spec.fleet
    topics: dict[str, list] = {}

    def add(key, msg):
        topics.setdefault(key, []).append((len(topics.get(key, [])), to_json_obj(msg)))

    for k in range(ticks):
        bodies = [wire.Body(id=b, kind=wire.ROBOT, x=float(b), y=0.0, theta=0.0, valid=True)
                  for b in range(sc.n_followers + 1)]
        add(wire.frame_key(fleet), wire.MocapFrame(version=V, seq=k, stamp=k * DT, wall=k * DT, bodies=bodies, dt=DT))
        for i in range(1, sc.n_followers + 1):
            add(wire.cmd_key(fleet, i), wire.Command(version=V, sender=i, seq=k, stamp=k * DT, wall=k * DT, v=0.1,
                                                     w=0.0, frame_wall=k * DT))
            if published(i, k):  # valid at t_k+1, moving at (1, -2) m/s and 0.5 rad/s
                add(wire.estimate_key(fleet, i), wire.Estimate(
                    version=V, sender=i, seq=k, stamp=(k + 1) * DT, wall=0.0, x=i + (k + 1) * DT, y=-2 * (k + 1) * DT,
                    theta=0.5 * (k + 1) * DT, v=0.3, w=0.1, dx=1.0, dy=-2.0, dtheta=0.5))
    return topics


def _write_recording(path, scenario_toml: str, messages: dict[str, list]) -> None:
    """An MCAP file as the recorder writes one: the scenario as metadata, a JSON channel per key,
    its messages [(log_time_ns, obj or raw bytes)] in that order."""
    import json

    from mcap.writer import Writer

    with path.open("wb") as f:
        w = Writer(f)
        w.start()
        w.add_metadata("scenario", {"toml": scenario_toml})
        schema = w.register_schema("x", "jsonschema", b"{}")
        for key, items in messages.items():
            ch = w.register_channel(key, "json", schema)
            for log_time, obj in items:
                data = obj if isinstance(obj, bytes) else json.dumps(obj).encode()
                w.add_message(ch, log_time=log_time, data=data, publish_time=log_time)
        w.finish()


def test_skipped_ticks_hold_the_last_estimate_moved_along_its_rates(scenarios_dir):
    sc = load_scenario(scenarios_dir / "paper-formation.toml")
    hold_ticks = int(round(ESTIMATE_HOLD_S / DT))
    # follower 1 every tick; follower 2 every third; follower 3 stops at tick 10
    run = run_from_topics(sc, _topics(sc, 60, lambda i, k: i == 1 or (i == 2 and k % 3 == 0) or (i == 3 and k < 10)))
    t = run.t
    est = run.est
    truth = np.stack([np.arange(1, 4)[None, :] + t[:, None], np.broadcast_to(-2 * t[:, None], (60, 3)),
                      np.broadcast_to(0.5 * t[:, None], (60, 3))], axis=-1)
    # nothing was published before tick 0: its command was made from the scenario's initial estimate
    np.testing.assert_array_equal(est[0], sc.initial_estimates)
    known_1 = slice(1, None)
    np.testing.assert_allclose(est[known_1, 0, :3], truth[known_1, 0], atol=1e-12)  # as published
    np.testing.assert_allclose(est[2:, 1, :3], truth[2:, 1], atol=1e-12)  # gaps of 2 ticks: extrapolated exactly
    assert np.all(est[2:, 1, 3] == 0.3) and np.all(est[2:, 1, 4] == 0.1)  # velocities held
    last = 10  # follower 3's last estimate is valid at tick 10; it stands for hold_ticks more
    np.testing.assert_allclose(est[1:last + hold_ticks + 1, 2, :3], truth[1:last + hold_ticks + 1, 2], atol=1e-12)
    assert np.isnan(est[last + hold_ticks + 1:, 2]).all()  # then it is unknown
    # the observer error leaves it out there (unknown), and counts followers 1 and 2
    later = slice(last + hold_ticks + 1, None)
    np.testing.assert_array_equal(run.observer_error[later],
                                  metrics.observer_error(est[later, :2], run.leader_state[later]))
    assert run.observer_error[0] == metrics.observer_error(sc.initial_estimates, run.leader_state[0])


def test_estimates_moving_along_their_rates_are_rebuilt_exactly_from_a_quarter_of_ticks_missing(scenarios_dir):
    sc = load_scenario(scenarios_dir / "paper-formation.toml")
    full = run_from_topics(sc, _topics(sc, 60, lambda i, k: True))
    skipping = run_from_topics(sc, _topics(sc, 60, lambda i, k: (k + i) % 4 != 0))  # a quarter of ticks missed
    np.testing.assert_allclose(skipping.est[1:], full.est[1:], atol=1e-12)


def test_a_command_applied_across_a_pause_is_not_stale():
    """A frame reports the command applied over the step after the frame before it: a pause in
    between (its frames numbered, no step) makes the command no older. A command more than 3
    frames older than the frame it was applied after is stale."""
    from deploy.faults import stale_command_ticks

    def frame(seq, cmd_seq):
        return {"seq": seq, "bodies": [{"kind": wire.ROBOT, "cmd_seq": cmd_seq}, {"kind": wire.OBSTACLE, "cmd_seq": -1}]}

    resumed = [frame(9, 8), frame(10, 9), frame(31, 10), frame(32, 31)]  # frames 11-30 paused
    assert stale_command_ticks(resumed, 3) == 0
    assert stale_command_ticks([frame(30, 29), frame(31, 27), frame(32, 26)], 3) == 1  # 31 - 26 > 3
    assert stale_command_ticks([frame(5, 4), frame(6, -1)], 3) == 0  # -1: stopped, nothing applied


def test_malformed_recorded_messages_are_counted_and_left_out(scenarios_dir, tmp_path):
    """A recording is a file anyone can write: each message is checked as the wire's decoder
    checks it (its type for the topic, every field, its sender) and a bad one is counted, logged
    and left out; the rest of the run is kept."""
    import json

    from mocap_sim.recording import load_recording, run_from_recording

    sc = load_scenario(scenarios_dir / "paper-formation.toml")
    topics = _topics(sc, 20, lambda i, k: True)
    frame_key, est_key = wire.frame_key(sc.spec.fleet), wire.estimate_key(sc.spec.fleet, 1)
    good = topics[frame_key][3][1]
    bad = {
        frame_key: [b"\xff not json", json.dumps([1, 2, 3]).encode(), json.dumps({"seq": 0}).encode(),
                    json.dumps({**good, "seq": "a"}).encode(), json.dumps({**good, "stamp": float("nan")}).encode(),
                    json.dumps({**good, "bodies": [{"kind": "x"}]}).encode(),
                    json.dumps({**good, "version": V + 1}).encode()],
        est_key: [json.dumps({**topics[est_key][0][1], "sender": 2}).encode(),  # robot 2's estimate on 1's key
                  json.dumps(topics[frame_key][0][1]).encode()],  # a frame on an estimate key
    }
    path = tmp_path / "x.mcap"
    messages = {key: [(n, obj) for n, (_, obj) in enumerate(items)] for key, items in topics.items()}
    for key, items in bad.items():
        messages[key] = messages.get(key, []) + [(5, data) for data in items]
    messages[frame_key].insert(11, (10, good))  # and a well-formed frame of an old seq: counted with them
    _write_recording(path, (scenarios_dir / "paper-formation.toml").read_text(), messages)
    rejected: dict = {}
    _, loaded = load_recording(path, rejected)
    assert rejected == {frame_key: 8, est_key: 2}
    assert [m for _, m in loaded[frame_key]] == [m for _, m in topics[frame_key]]
    run = run_from_recording(path)
    assert run.metrics["rejected_messages"] == 10 and run.metrics["frames"] == 20


def test_a_recording_whose_telemetry_has_no_per_body_gains_writes_no_gains_csv(scenarios_dir, tmp_path):
    """Telemetry from before Telemetry.gains says nothing of the gains per body: unknown, not
    "all at gain_init" (that read as "no gain moved")."""
    from mocap_sim.report import write_gains

    sc = load_scenario(scenarios_dir / "paper-formation.toml")
    topics = _topics(sc, 5, lambda i, k: True)
    fleet = sc.spec.fleet
    for i in range(1, sc.n_followers + 1):
        for k in range(5):
            tel = to_json_obj(wire.Telemetry(
                version=V, sender=i, seq=k, stamp=k * DT, wall=0.0, ex=0, ey=0, x_e=0, y_e=0, th_e=0, grad_x=0, grad_y=0,
                gain_min=0.5, gain_max=1.0, xi_x=0, xi_y=0, links=[], watchdog="ok", compute_ms=0, latency_ms=0,
                rejected=0, gains=[wire.BodyGain(id=0, gain=0.5)]))
            if i == 1:
                del tel["gains"]  # follower 1 runs the older code
            topics.setdefault(wire.telemetry_key(fleet, i), []).append((k, tel))
    run = run_from_topics(sc, topics)
    assert np.isnan(run.gains[:, 0]).all()  # follower 1: unknown
    assert (run.gains[:, 1, 0] == 0.5).all() and (run.gains[:, 1, 1] == sc.spec.apf.gain_init).all()
    assert np.isnan(run.gains[:, 1, 2]).all()  # follower 2's own slot
    assert write_gains(run, tmp_path / "gains.csv")
    assert (tmp_path / "gains.csv").read_text().splitlines()[0] == "t,gain_2_0,gain_3_0"
    run.gains[:, 1:] = np.nan  # nobody's known: no file, and an earlier one is removed
    assert not write_gains(run, tmp_path / "gains.csv") and not (tmp_path / "gains.csv").exists()


def test_a_recording_too_large_for_its_gains_keeps_none_and_writes_no_gains_csv(scenarios_dir, tmp_path, monkeypatch):
    """Per-body gains are kept up to the simulator's cap (T x N x B values); a longer recording
    keeps only gain_min/gain_max, and says nothing of the pairs rather than something wrong."""
    from mocap_sim import recording
    from mocap_sim.report import write_gains

    sc = load_scenario(scenarios_dir / "paper-formation.toml")
    fleet = sc.spec.fleet

    def topics_with_gains():
        topics = _topics(sc, 5, lambda i, k: True)
        for i in range(1, sc.n_followers + 1):
            topics[wire.telemetry_key(fleet, i)] = [(k, to_json_obj(wire.Telemetry(
                version=V, sender=i, seq=k, stamp=k * DT, wall=0.0, ex=0, ey=0, x_e=0, y_e=0, th_e=0, grad_x=0,
                grad_y=0, gain_min=0.5, gain_max=1.0, xi_x=0, xi_y=0, links=[], watchdog="ok", compute_ms=0,
                latency_ms=0, rejected=0, gains=[wire.BodyGain(id=0, gain=0.5)]))) for k in range(5)]
        return topics

    size = 5 * sc.n_followers * len(sc.body_ids)
    monkeypatch.setattr(recording, "GAINS_KEPT_MAX", size)  # just fits
    run = run_from_topics(sc, topics_with_gains())
    assert run.gains is not None and (run.gains[:, :, 0] == 0.5).all() and (run.gain_min == 0.5).all()
    monkeypatch.setattr(recording, "GAINS_KEPT_MAX", size - 1)
    run = run_from_topics(sc, topics_with_gains())
    assert run.gains is None and (run.gain_min == 0.5).all() and (run.gain_max == 1.0).all()
    assert not write_gains(run, tmp_path / "gains.csv") and not (tmp_path / "gains.csv").exists()


def test_a_truncated_recording_gives_what_it_holds_or_one_error(scenarios_dir, tmp_path):
    """A recorder killed mid-write (or a disk full) leaves a file cut anywhere: the complete chunks
    before the cut are read, and a cut that leaves none is a RecordingError (one line), never a
    traceback (a cut inside a record header raised struct.error)."""
    import json

    from mcap.writer import Writer

    from mocap_sim.recording import RecordingError, load_recording

    sc = load_scenario(scenarios_dir / "paper-formation.toml")
    topics = _topics(sc, 60, lambda i, k: True)
    frame_key = wire.frame_key(sc.spec.fleet)
    path = tmp_path / "x.mcap"
    with path.open("wb") as f:
        w = Writer(f, chunk_size=2048)
        w.start()
        w.add_metadata("scenario", {"toml": (scenarios_dir / "paper-formation.toml").read_text()})
        sid = w.register_schema("x", "jsonschema", b"{}")
        channels = {key: w.register_channel(key, "json", sid) for key in topics}
        for key, items in topics.items():
            for n, (_, obj) in enumerate(items):
                w.add_message(channels[key], log_time=n, data=json.dumps(obj).encode(), publish_time=n)
        w.finish()
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    read = []
    for size in range(0, len(data), 61):
        cut.write_bytes(data[:size])
        try:
            _, loaded = load_recording(cut)
        except RecordingError as exc:
            assert "\n" not in str(exc)
            continue
        frames = [m for _, m in loaded.get(frame_key, [])]
        assert frames == [m for _, m in topics[frame_key]][:len(frames)]  # a prefix of what was written
        read.append(len(frames))
    assert read and read == sorted(read) and max(read) == 60  # more of the file, more of the run


def test_a_bridge_started_again_numbers_frames_from_0_and_each_run_keeps_its_own_messages(scenarios_dir):
    """A mocap bridge started again mid-run numbers its frames from 0 again, so two frames share
    each seq: a command goes to the frame whose wall clock it echoes, an estimate and telemetry
    to the frame recorded nearest in time. (Matched by seq alone, the first run's messages went
    to the second run's frames and the first run had none.)"""
    sc = load_scenario(scenarios_dir / "paper-formation.toml")
    fleet = sc.spec.fleet
    n = sc.n_followers
    topics: dict[str, list] = {}

    def add(key, log_time, msg):
        topics.setdefault(key, []).append((log_time, to_json_obj(msg)))

    ticks = 30
    for run, start_ns in ((0, 0), (1, 5_000_000_000)):  # the second run 5 s later, from seq 0, 10 ticks longer
        for k in range(ticks + 10 * run):
            log_ns = start_ns + k * 10_000_000
            wall = 1000.0 + start_ns * 1e-9 + k * DT
            bodies = [wire.Body(id=b, kind=wire.ROBOT, x=float(b), y=0.0, theta=0.0, valid=True) for b in range(n + 1)]
            add(wire.frame_key(fleet), log_ns, wire.MocapFrame(version=V, seq=k, stamp=k * DT, wall=wall, bodies=bodies,
                                                               dt=DT))
            for i in range(1, n + 1):
                add(wire.cmd_key(fleet, i), log_ns + 1_000_000, wire.Command(
                    version=V, sender=i, seq=k, stamp=k * DT, wall=wall, v=0.1 + run, w=0.0, frame_wall=wall))
                if not (run == 1 and k == ticks - 1):  # the second run's estimate for its tick 30 is lost:
                    add(wire.estimate_key(fleet, i), log_ns + 1_000_000, wire.Estimate(  # the first run's must not stand in
                        version=V, sender=i, seq=k, stamp=(k + 1) * DT, wall=wall, x=10.0 * run, y=0.0, theta=0.0,
                        v=0.3, w=0.1, dx=0.0, dy=0.0, dtheta=0.0))
                add(wire.telemetry_key(fleet, i), log_ns + 1_000_000, wire.Telemetry(
                    version=V, sender=i, seq=k, stamp=k * DT, wall=wall, ex=0, ey=0, x_e=0, y_e=0, th_e=0, grad_x=0,
                    grad_y=0, gain_min=0.5 + run, gain_max=2.0, xi_x=0, xi_y=0, links=[], watchdog="ok",
                    compute_ms=0, latency_ms=0, rejected=0))
    for items in topics.values():
        items.sort(key=lambda x: x[0])
    run = run_from_topics(sc, topics)
    assert run.t.shape == (2 * ticks + 10,)
    first, second = slice(0, ticks), slice(ticks, None)
    assert (run.cmd[first, 1:, 0] == 0.1).all() and (run.cmd[second, 1:, 0] == 1.1).all()
    assert (run.gain_min[first] == 0.5).all() and (run.gain_min[second] == 1.5).all()
    # estimate k is valid at tick k + 1 of its own run; tick 0 of each run has the initial estimate
    np.testing.assert_array_equal(run.est[0], sc.initial_estimates)
    np.testing.assert_array_equal(run.est[ticks], sc.initial_estimates)
    assert (run.est[1:ticks, :, 0] == 0.0).all() and (run.est[ticks + 1:, :, 0] == 10.0).all()


def test_a_recording_started_late_has_no_estimate_before_its_first_message(scenarios_dir):
    """Only a run's tick 0 (stamped 0) takes the scenario's initial estimate: a recording whose
    first frame is a later tick (the recorder started late) knows nothing of the estimates then."""
    sc = load_scenario(scenarios_dir / "paper-formation.toml")
    topics = _topics(sc, 30, lambda i, k: True)
    key = wire.frame_key(sc.spec.fleet)
    topics[key] = topics[key][5:]  # the first recorded frame is tick 5
    run = run_from_topics(sc, topics)
    assert run.t[0] == 5 * DT and not np.isnan(run.est[0]).any()  # (estimate 4, valid at tick 5, was recorded)
    topics = {k: [(n, m) for n, m in v if k == key or m["seq"] >= 5] for k, v in topics.items()}
    run = run_from_topics(sc, topics)
    assert np.isnan(run.est[0]).all() and not np.isnan(run.est[1]).any()


def test_a_recordings_nan_before_first_poses_and_estimates_is_no_divergence(scenarios_dir):
    """(A review) diverged_at_s, shared with `formation report`, read 0.0 for a recording whose
    robot was not tracked for its first ticks, and 0.26 for one whose estimates came late: NaN
    there is no blow-up. It is the simulator's only."""
    sc = load_scenario(scenarios_dir / "paper-formation.toml")
    topics = _topics(sc, 60, lambda i, k: True)
    key = wire.frame_key(sc.spec.fleet)
    for _, frame in topics[key][:10]:  # follower 3 untracked for the first 10 frames
        frame["bodies"] = [b for b in frame["bodies"] if b["id"] != 3]
    run = run_from_topics(sc, topics)
    assert np.isnan(run.min_distance[0])  # (what the report sees)
    assert run.metrics["diverged_at_s"] is None and run.metrics["min_distance_m"] == 1.0
    # a recording started late: no estimate of its first tick (the report takes its observer error as inf)
    topics = {k: [(n, m) for n, m in v if m["seq"] >= 5] for k, v in _topics(sc, 60, lambda i, k: True).items()}
    run = run_from_topics(sc, topics)
    assert np.isnan(run.observer_error[0]) and run.metrics["diverged_at_s"] is None


def test_after_a_world_reset_the_first_tick_has_the_initial_estimate_not_the_old_runs_last(scenarios_dir):
    """A world reset (the simulated mocap) numbers its frames on, and restarts their time: the old
    run's last estimate, numbered for the frame after it, is valid at the old run's next tick and
    is not the new run's tick 0, which shows the initial estimate of every follower that answered
    it (one that did not stays unknown)."""
    sc = load_scenario(scenarios_dir / "paper-formation.toml")
    fleet = sc.spec.fleet
    topics: dict[str, list] = {}

    def add(key, msg):
        topics.setdefault(key, []).append((len(topics.get(key, [])), to_json_obj(msg)))

    for seq in range(40):
        k = seq % 20  # the world is reset at seq 20
        bodies = [wire.Body(id=b, kind=wire.ROBOT, x=float(b), y=0.0, theta=0.0, valid=True)
                  for b in range(sc.n_followers + 1)]
        add(wire.frame_key(fleet), wire.MocapFrame(version=V, seq=seq, stamp=k * DT, wall=seq * DT, bodies=bodies, dt=DT))
        for i in range(1, sc.n_followers + 1):
            if not (seq == 20 and i == 3):  # follower 3 missed the new run's first tick
                add(wire.cmd_key(fleet, i), wire.Command(version=V, sender=i, seq=seq, stamp=k * DT, wall=seq * DT,
                                                         v=0.1, w=0.0, frame_wall=seq * DT))
            add(wire.estimate_key(fleet, i), wire.Estimate(
                version=V, sender=i, seq=seq, stamp=(k + 1) * DT, wall=0.0, x=99.0, y=0.0, theta=0.0, v=0.3, w=0.1,
                dx=0.0, dy=0.0, dtheta=0.0))
    run = run_from_topics(sc, topics)
    np.testing.assert_array_equal(run.est[20, :2], sc.initial_estimates[:2])
    assert np.isnan(run.est[20, 2]).all()
    assert (run.est[21:, :, 0] == 99.0).all() and (run.est[1:20, :, 0] == 99.0).all()


def test_the_closest_approach_of_a_recording_with_a_world_reset_says_which_run_it_was_in(scenarios_dir):
    """Across a world reset every run's time starts at 0 again, so closest_at_s alone does not say
    when the closest approach was: the metrics also name its run (``closest_run`` of ``runs``)."""
    sc = load_scenario(scenarios_dir / "paper-formation.toml")
    fleet = sc.spec.fleet
    topics: dict[str, list] = {}
    for seq in range(60):
        k = seq % 20  # resets at seq 20 and 40: three runs
        near = seq == 25  # robots 1 and 2 come within 0.2 m at t = 0.05 s of the second run
        bodies = [wire.Body(id=b, kind=wire.ROBOT, x=1.2 if near and b == 2 else float(b), y=0.0, theta=0.0,
                            valid=True) for b in range(sc.n_followers + 1)]
        frame = wire.MocapFrame(version=V, seq=seq, stamp=k * DT, wall=seq * DT, bodies=bodies, dt=DT)
        topics.setdefault(wire.frame_key(fleet), []).append((seq, to_json_obj(frame)))
    run = run_from_topics(sc, topics)
    m = run.metrics
    assert (m["closest_pair"], m["closest_at_s"], m["closest_run"], m["runs"]) == ("1-2", 0.05, 2, 3)
    assert m["min_distance_m"] == pytest.approx(0.2)

    topics[wire.frame_key(fleet)] = topics[wire.frame_key(fleet)][20:40]  # the second run alone
    m = run_from_topics(sc, topics).metrics
    assert m["closest_at_s"] == 0.05 and "closest_run" not in m and "runs" not in m


def test_a_frame_the_robots_dropped_for_its_old_seq_is_no_frame_of_the_recorded_run(scenarios_dir, tmp_path):
    """The recorder keeps every message that decodes, whatever its seq; the robots drop a frame
    numbered no later than the last they took, within wire.RESTART_AFTER_S of it. One such frame
    (put with the injector's credential on a running fleet: body 1 on obstacle 101, seq 1, stamp
    1 s, while the world was at seq 7750) made the run's fault report read 3 collisions and 2 world
    resets where the world counted none. It is left out and counted, and so is a frame of another dt
    than the world's, as the robots drop it; a world started again later (a mocap bridge restarted:
    seq from 0, seconds on) is kept."""
    from mocap_sim.recording import run_from_recording

    sc = load_scenario(scenarios_dir / "paper-avoidance.toml")  # obstacle 101 at (0, 0)
    fleet = sc.spec.fleet
    key = wire.frame_key(fleet)

    def frame(seq, stamp, robots, dt=DT):
        bodies = [wire.Body(id=b, kind=wire.ROBOT, x=x, y=y, theta=0.0, valid=True) for b, (x, y) in robots.items()]
        bodies += [wire.Body(id=o, kind=wire.OBSTACLE, x=float(p[0]), y=float(p[1]), theta=0.0, valid=True)
                   for o, p in zip(sc.obstacle_ids, sc.obstacle_positions)]
        return to_json_obj(wire.MocapFrame(version=V, seq=seq, stamp=stamp, wall=0.0, bodies=bodies, dt=dt))

    apart = {b: (3.0 * b - 5.0, 3.0) for b in range(sc.n_followers + 1)}  # robots 3 m apart, far from the obstacles
    items = [(k * 10_000_000, frame(100 + k, k * DT, apart)) for k in range(50)]
    items.insert(25, (245_000_000, frame(1, 1.0, {**apart, 1: (0.0, 0.0)})))  # forged: robot 1 on obstacle 101
    # forged too: the next frame's number, robot 2 on obstacle 101, a dt of 10 s (the robots drop it,
    # wire.FramePeriod, and take the world's frame of that number, recorded after it)
    items.insert(40, (385_000_000, frame(100 + 39, 0.39, {**apart, 2: (0.0, 0.0)}, dt=10.0)))
    later = 50 * 10_000_000 + 3_000_000_000  # 3 s after the last: a world numbering from 0 again
    items += [(later + k * 10_000_000, frame(k, k * DT, apart)) for k in range(10)]
    path = tmp_path / "x.mcap"
    _write_recording(path, (scenarios_dir / "paper-avoidance.toml").read_text(), {key: items})
    m = run_from_recording(path).metrics
    assert m["collisions"] == 0 and m["min_distance_m"] == pytest.approx(3.0)
    assert m["frames"] == 60 and m["runs"] == 2 and m["rejected_messages"] == 2


def test_a_command_or_estimate_replayed_with_an_old_seq_is_not_what_the_run_applied(scenarios_dir, tmp_path):
    """The world (and a driver) takes a robot's commands, and its neighbours its estimates, in
    increasing seq only (wire.Inbox). Forged copies of follower 1's command and estimate of tick
    5, other values and put 0.1 s later, were what the report showed at tick 5 (v 9.0 where the
    world had applied 0.1); they are left out and counted, as the forged frames are, and so is a
    command numbered for a frame not yet published. A robot's
    stream numbered from 0 again after RESTART_AFTER_S (a bridge started again) is still taken."""
    from mocap_sim.recording import run_from_recording, taken

    sc = load_scenario(scenarios_dir / "paper-formation.toml")
    fleet = sc.spec.fleet
    topics = _topics(sc, 20, lambda i, k: True)
    log = {key: [(k * 10_000_000 + (key != wire.frame_key(fleet)) * 1_000_000, m) for k, (_, m) in enumerate(items)]
           for key, items in topics.items()}
    cmd, est = wire.cmd_key(fleet, 1), wire.estimate_key(fleet, 1)
    forged_cmd = dict(log[cmd][5][1], v=9.0)
    forged_est = dict(log[est][5][1], x=-50.0)
    log[cmd].insert(16, (155_000_000, forged_cmd))
    log[est].insert(16, (155_000_000, forged_est))
    # and a command for a frame 50 ticks ahead: the world drops it (wire.Inbox's seq_limit); taken,
    # it would have hidden the genuine commands of the next 2 s
    log[cmd].insert(3, (25_000_000, dict(log[cmd][3][1], seq=53, v=7.0)))
    path = tmp_path / "x.mcap"
    _write_recording(path, (scenarios_dir / "paper-formation.toml").read_text(), log)
    run = run_from_recording(path)
    assert run.cmd[5, 1, 0] == 0.1 and (run.cmd[:, 1:, 0] == 0.1).all()
    assert run.est[6, 0, 0] == pytest.approx(1 + 6 * DT)
    assert run.metrics["rejected_messages"] == 3

    restarted = [(0, {"seq": 7}), (1_000_000, {"seq": 8}), (3_000_000_000, {"seq": 0}), (3_010_000_000, {"seq": 0})]
    assert taken(restarted) == (restarted[:3], 1)


def test_a_recording_that_starts_mid_run_is_said_so_by_the_report(tmp_path, scenarios_dir):
    """A recorder started after the world (the README's multi-host step 5, done late): the report
    gave a settle time of null and a short duration, without a word that the run's start is not
    in the file."""
    import subprocess
    import sys

    sc = load_scenario(scenarios_dir / "paper-formation.toml")
    fleet = sc.spec.fleet
    frames = []
    for k in range(1000, 1100):  # from t = 10 s
        bodies = [wire.Body(id=b, kind=wire.ROBOT, x=float(b), y=0.0, theta=0.0, valid=True)
                  for b in range(sc.n_followers + 1)]
        frames.append((int(k * DT * 1e9), to_json_obj(wire.MocapFrame(version=V, seq=k, stamp=k * DT, wall=k * DT,
                                                                     bodies=bodies, dt=DT))))
    path = tmp_path / "late.mcap"
    _write_recording(path, (scenarios_dir / "paper-formation.toml").read_text(), {wire.frame_key(fleet): frames})
    r = subprocess.run([sys.executable, "-m", "deploy.cli", "report", str(path), "--no-figures"], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert (f"formation report: warning: {path} starts at t = 10.00 s (frame 1000): the run's first seconds are not "
            "in it") in r.stderr, r.stderr
