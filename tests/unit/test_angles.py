"""agents.core.angles.sincos and sinc: the sine and cosine, and sin(x)/x, from one tangent of the half angle."""

import numpy as np
import pytest

from agents.core.angles import cos, sinc, sincos


@pytest.mark.parametrize("scale", [1e-6, np.pi, 4 * np.pi, 1e6])
def test_sincos_is_within_3_4e_16_of_np_sin_and_cos(rng, scale):
    x = rng.uniform(-scale, scale, 200_000)
    s, c = sincos(x)
    assert np.abs(s - np.sin(x)).max() <= 3.4e-16
    assert np.abs(c - np.cos(x)).max() <= 3.4e-16
    near_zero = np.abs(np.sin(x)) < 1e-3  # the sine keeps its relative accuracy there
    if near_zero.any():
        assert (np.abs(s - np.sin(x))[near_zero] <= 4 * np.spacing(np.abs(np.sin(x)))[near_zero]).all()


def test_sincos_edges():
    k = np.arange(-8, 9)
    x = np.concatenate([k * np.pi / 2, [0.0, -0.0, 1e-300, -5e-324]])
    s, c = sincos(x)
    assert np.abs(s - np.sin(x)).max() <= 3.4e-16 and np.abs(c - np.cos(x)).max() <= 3.4e-16
    s0, c0 = sincos(np.array([0.0, -0.0]))
    assert list(s0) == [0.0, 0.0] and list(np.signbit(s0)) == [False, True] and list(c0) == [1.0, 1.0]
    assert sincos(1e-300)[0] == 1e-300  # the sine of a tiny angle is the angle
    with np.errstate(invalid="ignore"):
        s, c = sincos(np.array([np.nan, np.inf, -np.inf]))
    assert np.isnan(s).all() and np.isnan(c).all()


def test_sincos_gives_the_same_bits_whatever_the_shape_layout_and_length(rng):
    """What lets a batch give the numbers of its runs alone: an element's sine and cosine do not
    depend on the array around it (numpy's SIMD tan included: lengths that are no multiple of
    its vector width, strided and Fortran-ordered views, 0-d arrays and Python floats)."""
    x = rng.uniform(-4, 4, 6000)
    ref_s, ref_c = sincos(x)
    for n in (1, 2, 3, 5, 7, 8, 9, 17, 33):
        for start in (0, 1, 13):
            s, c = sincos(x[start:start + n])
            assert np.array_equal(s, ref_s[start:start + n]) and np.array_equal(c, ref_c[start:start + n])
    s, c = sincos(x[::7])
    assert np.array_equal(s, ref_s[::7]) and np.array_equal(c, ref_c[::7])
    f = np.asfortranarray(x.reshape(1000, 2, 3))
    s, c = sincos(f[..., 2])
    assert s.flags.f_contiguous  # laid out like its input
    assert np.array_equal(s, ref_s.reshape(1000, 2, 3)[..., 2]) and np.array_equal(c, ref_c.reshape(1000, 2, 3)[..., 2])
    for i in (0, 1, 2999):
        s, c = sincos(float(x[i]))
        assert s.shape == () and s == ref_s[i] and c == ref_c[i]


@pytest.mark.parametrize("scale", [1e-6, 0.02, np.pi, 4 * np.pi, 1e6])
def test_sinc_is_within_4_ulp_of_np_sin_over_x(rng, scale):
    x = rng.uniform(-scale, scale, 200_000)
    x = np.concatenate([x, np.pi * rng.integers(-4, 5, 20_000) + rng.uniform(-1e-6, 1e-6, 20_000)])  # near sin's zeros
    ref = np.sin(x) / x
    assert (np.abs(sinc(x) - ref) <= 4 * np.spacing(np.abs(ref))).all()


def test_sinc_edges_and_shapes(rng):
    x = np.array([0.0, -0.0, 5e-324, -5e-324, 1e-300])  # 0 and a half that underflows: the limit, 1
    assert list(sinc(x)) == [1.0] * 5
    assert sinc(0.0) == 1.0 and sinc(0.0).shape == ()
    with np.errstate(invalid="ignore"):
        assert np.isnan(sinc(np.array([np.nan, np.inf, -np.inf]))).all()
    x = rng.uniform(-4, 4, 3000)
    x[::5] = 0.0
    ref = sinc(x)
    for n in (1, 2, 3, 7, 9, 33):
        assert np.array_equal(sinc(x[1:1 + n]), ref[1:1 + n])
    f = np.asfortranarray(x.reshape(500, 2, 3))
    assert np.array_equal(sinc(f[..., 1]), ref.reshape(500, 2, 3)[..., 1])
    assert all(sinc(float(x[i])) == ref[i] for i in (0, 1, 2))


def test_cos_alone_is_sincos_cosine(rng):
    x = np.concatenate([rng.uniform(-1e3, 1e3, 5000), [0.0, -0.0, np.pi, -np.pi]])
    assert np.array_equal(cos(x), sincos(x)[1])
    assert np.array_equal(cos(np.asfortranarray(x[:4998].reshape(2, 3, 833))[:, 1]),
                          sincos(x[:4998].reshape(2, 3, 833)[:, 1])[1])
    assert cos(0.3).shape == () and cos(0.3) == sincos(0.3)[1]
