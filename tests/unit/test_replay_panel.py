"""What the panel of a replay says at the end of the recording (a viser server on loopback, no
browser, no router)."""

from __future__ import annotations

import time

from dashboard.model import SceneModel
from dashboard.replay import Replay, events_from_topics
from tests.unit.test_dashboard_model import _recorded_run, formation_sc  # noqa: F401 (a fixture)

PORT = 17490  # (viser takes the next free port if it is busy)


def test_at_the_end_of_a_replay_the_frame_rate_says_no_frame_comes(formation_sc):  # noqa: F811
    """The replay's clock stops at its end, and the model's rate (frames over its last 2 s of
    clock) stood at the recording's last rate for good, beside "end of the recording". It says
    0 Hz, and the rate the recording ended at; while the replay plays, and after a seek back, the
    recording's rate as before."""
    from dashboard import app

    replay = Replay(events_from_topics(_recorded_run(formation_sc)), lambda: SceneModel.from_scenario(formation_sc),
                    speed=20.0)  # (3 s of a 100 Hz recording)
    dash = app.Dashboard(port=PORT, scenario=formation_sc, replay=replay)
    try:
        dash.tick()
        deadline = time.monotonic() + 30
        rates = []
        while not replay.at_end and time.monotonic() < deadline:
            time.sleep(0.02)
            dash.tick()
            rates.append(dash.panel.frame_rate.value)
        assert replay.at_end
        assert dash.panel.world.value == "end of the recording"
        assert dash.panel.frame_rate.value == "0 Hz (ended at 100.0 Hz)"
        assert "100.0 Hz" in rates[:-1]  # (while it played)
        with dash.lock:
            dash.model = replay.seek(1.0)
        dash.tick()
        # paused after the seek: no frame comes (the rate of the last 2 s played stood there)
        assert dash.panel.world.value == "replay paused" and dash.panel.frame_rate.value == "0 Hz (replay paused)"
    finally:
        dash.close()


def test_the_replay_line_gives_the_recorded_and_the_simulated_length(formation_sc):  # noqa: F811
    """`formation dashboard --replay` prints its length: the timeline's (wall) seconds and the
    frames' simulated span, which differ for a run at --speed 2 (a user took the one for the other)."""
    replay = Replay(events_from_topics(_recorded_run(formation_sc, speed=2.0)), lambda: SceneModel.from_scenario(formation_sc))
    assert replay.sim_span == (0.0, 2.99)
    assert replay.describe() == ("1.5 s recorded, its first frame at simulated t = 0.00 s, its last at 2.99 s, 1204 "
                                 "messages up to its last frame")
    no_frames = Replay([ev for ev in events_from_topics(_recorded_run(formation_sc, ticks=3)) if ev.key.endswith("alive")
                        or "telemetry" in ev.key], lambda: SceneModel.from_scenario(formation_sc))
    assert no_frames.sim_span is None and no_frames.describe().startswith("0.0 s recorded, ")


def test_the_frame_rate_label(formation_sc):  # noqa: F811
    from dashboard.render import frame_rate_label

    model = SceneModel.from_scenario(formation_sc)
    for replay in (None, "playing", "ended"):  # (no frame at all: it read "0.0 Hz" as a world stopped)
        assert frame_rate_label(model.scene(0.0).panel, replay=replay) == "-"
    replay = Replay(events_from_topics(_recorded_run(formation_sc, ticks=10)), lambda: SceneModel.from_scenario(formation_sc))
    replay.feed_until(model, replay.duration)
    p = model.scene(replay.now).panel
    assert frame_rate_label(p, replay="playing") == "-"  # (0.09 s of frames: too few for a rate)
    assert frame_rate_label(p, replay="ended") == "0 Hz"
    assert frame_rate_label(p, replay="paused") == "0 Hz (replay paused)"
