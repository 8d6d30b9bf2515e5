"""Follow the fleet keeps the zoom and orbit a user chooses (dashboard.app.CameraFollow).

A browser review found it did not: ten wheel turns zoomed far with Follow off and barely with it
on, and a Fit in a narrow tab was undone. The camera was placed each update at the fleet with
the offset of the tab's last report, which undid what the tab had not reported yet."""

from __future__ import annotations

import time

import numpy as np

import pytest

from dashboard.app import CameraFollow


@pytest.fixture(autouse=True)
def _every_move(monkeypatch):
    """These tests move the fleet by centimetres: placed on every move (the slack has its test)."""
    monkeypatch.setattr(CameraFollow, "SLACK", 0.0)


class _Camera:
    """viser's camera handle as the follow sees it: a set moves look-at along and stamps the
    state; a report from the tab replaces it."""

    def __init__(self, position, look_at):
        self._position, self._look_at = np.asarray(position, float), np.asarray(look_at, float)
        self.update_timestamp = time.time()
        self.placed = 0

    @property
    def position(self):
        return self._position

    @position.setter
    def position(self, p):
        p = np.asarray(p, float)
        self._look_at = self._look_at + (p - self._position)
        self._position = p
        self.update_timestamp = time.time()
        self.placed += 1

    @property
    def look_at(self):
        return self._look_at

    @look_at.setter
    def look_at(self, a):
        self._look_at = np.asarray(a, float)
        self.update_timestamp = time.time()

    def report(self, position, look_at):
        """What the tab tells the server (after our last set)."""
        self._position, self._look_at = np.asarray(position, float), np.asarray(look_at, float)
        self.update_timestamp = time.time() + 1e-3


def test_the_camera_follows_the_fleet_at_the_offset_the_user_chose():
    rel = np.array([-3.0, 0.0, 4.0])
    cam = _Camera(rel, [0.0, 0.0, 0.0])
    follow = CameraFollow(rel)
    t0 = time.time()
    centre = np.array([0.1, 0.0, 0.0])
    follow.step(cam, centre, t0)
    assert np.allclose(cam.look_at, centre) and np.allclose(cam.position - cam.look_at, rel)
    # the tab echoes where it was before that placement (the same offset): no user there
    cam.report(rel, [0.0, 0.0, 0.0])
    centre = np.array([0.2, 0.0, 0.0])
    follow.step(cam, centre, t0 + 0.05)
    assert np.allclose(cam.look_at, centre) and np.allclose(cam.position - cam.look_at, rel)
    # the user zooms in: the tab reports a shorter offset; it is left alone while the wheel turns
    zoomed = rel / 2
    cam.report(centre + zoomed, centre)
    placed = cam.placed
    for k, t in enumerate((0.1, 0.2, 0.3)):
        zoomed = zoomed * 0.9
        cam.report(centre + zoomed, centre)
        follow.step(cam, centre + [0.05 * (k + 1), 0.0, 0.0], t0 + t)
    assert cam.placed == placed  # (the old follow placed it each time, with the offset of the last report)
    follow.step(cam, centre + [0.2, 0.0, 0.0], t0 + 0.3 + CameraFollow.USER_HOLD_S + 0.01)
    assert np.allclose(cam.position - cam.look_at, zoomed) and np.allclose(cam.look_at, centre + [0.2, 0.0, 0.0])


def test_a_fit_is_not_undone_by_reports_of_the_camera_before_it():
    before = np.array([-3.0, 0.0, 4.0])
    cam = _Camera(before, [0.0, 0.0, 0.0])
    t0 = time.time()
    fit = np.array([-6.0, 0.0, 8.0])
    cam.position = np.array([0.0, 0.0, 0.0]) + fit  # what the Fit button's update does
    cam.look_at = np.zeros(3)
    follow = CameraFollow(fit, fitted_at=time.time())
    cam.report(before, [0.0, 0.0, 0.0])  # in flight when the fit went out
    follow.step(cam, np.array([0.1, 0.0, 0.0]), t0 + 0.05)
    assert np.allclose(cam.position - cam.look_at, fit)  # put back to the fit, not taken as the user's
    cam.report(np.array([0.1, 0.0, 0.0]) + fit * 0.8, [0.1, 0.0, 0.0])  # later: the user zooms
    follow.step(cam, np.array([0.2, 0.0, 0.0]), t0 + CameraFollow.FIT_GRACE_S + 0.1)
    follow.step(cam, np.array([0.3, 0.0, 0.0]), t0 + CameraFollow.FIT_GRACE_S + 0.2 + CameraFollow.USER_HOLD_S)
    assert np.allclose(cam.position - cam.look_at, fit * 0.8)


def test_the_echo_of_a_placement_sent_before_a_wheel_turn_does_not_undo_it():
    """(From a review) a placement at offset B was on its way when the user turned the wheel to
    C; the report of C was taken, then the tab applied the placement and reported B, which,
    differing from C, was taken as the user's too: the turn was lost."""
    b = np.array([-3.0, 0.0, 4.0])
    cam = _Camera(b, [0.0, 0.0, 0.0])
    follow = CameraFollow(b)
    t0 = time.time()
    follow.step(cam, np.array([0.1, 0.0, 0.0]), t0)  # placement at B, on its way to the tab
    c = b * 0.7
    cam.report(np.array([0.05, 0.0, 0.0]) + c, [0.05, 0.0, 0.0])  # the wheel turn, reported first
    follow.step(cam, np.array([0.15, 0.0, 0.0]), t0 + 0.05)
    cam.report(np.array([0.1, 0.0, 0.0]) + b, [0.1, 0.0, 0.0])  # then the tab applies our placement
    follow.step(cam, np.array([0.2, 0.0, 0.0]), t0 + 0.1)
    follow.step(cam, np.array([0.3, 0.0, 0.0]), t0 + 0.1 + CameraFollow.USER_HOLD_S)
    assert np.allclose(cam.position - cam.look_at, c) and np.allclose(cam.look_at, [0.3, 0.0, 0.0])


def test_the_camera_is_placed_again_once_the_fleet_drifts_a_few_percent_of_its_distance(monkeypatch):
    """Each placement undoes a wheel turn the tab has not reported yet, so the camera lets the
    fleet drift SLACK of its distance before it follows (placed each update, 2 of 10 turns kept)."""
    monkeypatch.setattr(CameraFollow, "SLACK", 0.03)
    rel = np.array([-3.0, 0.0, 4.0])  # 5 m: the camera follows once the centre is 0.15 m off
    cam = _Camera(rel, [0.0, 0.0, 0.0])
    follow = CameraFollow(rel)
    t0 = time.time()
    follow.step(cam, np.array([0.1, 0.0, 0.0]), t0)
    assert cam.placed == 0
    follow.step(cam, np.array([0.16, 0.0, 0.0]), t0 + 0.05)
    assert cam.placed == 1 and np.allclose(cam.look_at, [0.16, 0.0, 0.0])
