import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.core.controller import ControllerParams, body_errors, control_law, tanhc
from agents.core.errors import ParameterError


def test_tanhc_continuous_at_zero():
    x = np.array([-1e-2, -1e-3, -1e-4, -1e-9, 0.0, 1e-9, 1e-4, 1e-3, 1e-2])
    y = tanhc(x)
    assert y[4] == 1.0
    assert np.all(np.abs(y - 1.0) <= np.abs(x) ** 2 / 3 + 1e-15)
    # both sides of the series switch agree with the closed form
    xs = np.array([0.999e-3, 1.001e-3])
    assert np.allclose(tanhc(xs), np.tanh(xs) / xs, rtol=1e-14, atol=0)
    assert np.all(np.isfinite(tanhc(np.array([0.0, 50.0, -50.0]))))


@settings(max_examples=200, deadline=None)
@given(st.floats(-50, 50))
def test_tanhc_matches_definition(x):
    if x != 0:
        assert np.isclose(tanhc(np.array(x)), np.tanh(x) / x, rtol=1e-12)


def test_body_frame_rotation_eq16():
    xe, ye, the = body_errors(np.array([1.0, 0.0]), np.array(np.pi / 2), np.array(np.pi / 2 + 0.1))
    assert np.isclose(xe, 0.0) and np.isclose(ye, -1.0) and np.isclose(the, 0.1)
    _, _, wrapped = body_errors(np.zeros(2), np.array(3.0), np.array(-3.0))
    assert np.isclose(wrapped, 2 * np.pi - 6.0)


def test_proposed_law_eq17():
    p = ControllerParams(alpha=0.3, beta=0.6, v_max=np.inf, w_max=np.inf)
    v, w = control_law(p, np.array(1.0), np.array(0.5), np.array(0.2), np.array(0.1), np.array(0.3))
    assert np.isclose(v, 0.1 * np.cos(0.2) + 0.3)
    assert np.isclose(w, 0.3 + 0.6 * 0.2 + np.tanh(0.2) / 0.2 * 0.5 * 0.1)


@pytest.mark.parametrize("name", ["kanayama", "jiang"])
def test_baselines_vanish_at_zero_error(name):
    p = ControllerParams(name=name)
    v, w = control_law(p, np.array(0.0), np.array(0.0), np.array(0.0), np.array(0.4), np.array(0.2))
    assert np.isclose(v, 0.4) and np.isclose(w, 0.2)


def test_saturation_after_the_law():
    v, w = ControllerParams(v_max=0.7, w_max=np.pi).saturate(np.array([2.0, -2.0]), np.array([5.0, -0.1]))
    assert v.tolist() == [0.7, -0.7] and w.tolist() == [np.pi, -0.1]
    v, w = np.array([2.0]), np.array([-9.0])
    out = ControllerParams(v_max=np.inf, w_max=np.inf).saturate(v, w)
    assert out[0] is v and out[1] is w  # unsaturated: as they came


def test_bad_controller_refused():
    with pytest.raises(ParameterError, match="controller must be one of"):
        ControllerParams(name="pid")
    with pytest.raises(ParameterError, match="alpha"):
        ControllerParams(alpha=-1.0)
