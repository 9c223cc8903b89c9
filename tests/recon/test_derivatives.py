"""The analytic derivatives of the model's building blocks (what the camera designer's gradient is made of)
against central differences of the functions themselves, away from their kinks."""

import numpy as np
import pytest

from focalstack.recon.layers import disc_transfer, disc_transfer_rate, layer_factor_rates, layer_factors
from focalstack.recon.operators import box_kernel, box_kernel_rate
from focalstack.recon.resample import axis_transfers, resampling_transfer, sinc_derivative

STEP = 1e-6


def central(function, x):
    return (function(x + STEP) - function(x - STEP)) / (2 * STEP)


def test_sinc_derivative():
    t = np.linspace(-3.3, 3.3, 41)
    np.testing.assert_allclose(sinc_derivative(t), central(np.sinc, t), atol=1e-8)
    assert sinc_derivative(0.0) == 0.0
    # zeros of the derivative at the sinc's extrema: tan(pi t) = pi t, t = 1.4303 (a known root)
    assert abs(sinc_derivative(1.4302967)) < 1e-6


@pytest.mark.parametrize("diameter", [0.0, 1e-4, 0.7, 3.3, 12.0])
def test_disc_transfer_rate(diameter):
    f = np.linspace(0.0, 0.7, 29)
    expected = central(lambda rho: disc_transfer(np.abs(rho), f), diameter) if diameter > STEP else 0.0 * f
    np.testing.assert_allclose(disc_transfer_rate(diameter, f), expected, atol=1e-8)
    # small blur: 2 J1(x)/x = 1 - x^2/8 + ..., so the slope in rho is -pi^2 f^2 rho / 4
    np.testing.assert_allclose(disc_transfer_rate(1e-4, f), -np.pi**2 * f**2 * 1e-4 / 4, rtol=1e-6, atol=1e-18)


def test_layer_factor_rates():
    f = np.linspace(-0.5, 0.5, 17)
    centres = np.arange(5) - 2.0
    s = np.array([-1.3, 0.0, 0.2, 2.1])
    numerical = np.stack([central(lambda x: layer_factors(centres, np.where(np.arange(4) == k, x, s), f)[:, k], s[k])
                          for k in range(4)], axis=1)
    np.testing.assert_allclose(layer_factor_rates(centres, s, f), numerical, atol=1e-8)


@pytest.mark.parametrize("shear", [0.013, -0.021, 0.31])
@pytest.mark.parametrize("centre", [-2e-3, 0.5e-3])
def test_box_kernel_rate(shear, centre):
    kw = dict(cell_pitch=1e-3, pixel_pitch=50e-6, reach=20)
    numerical = central(lambda b: box_kernel(b, centre, **kw), shear)
    np.testing.assert_allclose(box_kernel_rate(shear, centre, **kw), numerical, atol=2e-4 * np.abs(numerical).max())
    # the kernel sums to 1 whatever the shear, so its derivative sums to 0
    assert abs(box_kernel_rate(shear, centre, **kw).sum()) < 1e-9


@pytest.mark.parametrize("n, magnification", [(16, 1.013), (33, 1.07), (33, 1.2), (64, 1.004)])
def test_resampling_transfer_rate(n, magnification):
    f = np.linspace(-0.5, 0.5, 23)
    value, rate = resampling_transfer(n, magnification, f, derivative=True)
    np.testing.assert_array_equal(value, resampling_transfer(n, magnification, f))
    numerical = central(lambda m: resampling_transfer(n, m, f), magnification)
    np.testing.assert_allclose(rate, numerical, atol=1e-5 * max(1.0, np.abs(numerical).max()))


def test_the_reference_plane_is_not_resampled_and_does_not_move():
    f = np.linspace(0, 0.5, 9)
    values, rates = axis_transfers(np.array([1.05, 1.0]), 32, f, derivative=True)
    assert np.array_equal(values[1], np.ones_like(f)) and not rates[1].any() and rates[0].any()


def test_a_plane_that_leaves_pixels_unlit_is_refused_with_or_without_the_derivative():
    from focalstack.errors import FocalstackError

    for derivative in (False, True):
        with pytest.raises(FocalstackError, match="without any physical pixel"):
            resampling_transfer(16, 0.8, np.linspace(0, 0.5, 3), derivative=derivative)
