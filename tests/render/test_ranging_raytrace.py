"""Ray-traced ranging sensor against the geometric part of the analytic model (tiny spp, seconds)."""

import json
import math
import tomllib
from dataclasses import replace

import numpy as np
import pytest

from focalstack.errors import FocalstackError
from focalstack.ranging import inversion as RI
from focalstack.ranging import model as R
from focalstack.scenes import scene_path

SPP = 4096


@pytest.fixture(scope="module")
def setup():
    return R.RangingSetup.from_scene(tomllib.loads(scene_path("ranging").read_text()))


@pytest.fixture(scope="module")
def raytrace():
    from focalstack.render.ranging_trace import raytrace_sweep  # Mitsuba is a dependency: a broken install fails

    return raytrace_sweep


@pytest.fixture
def mi_ranging(raytrace):
    """Mitsuba with the ranging plugin registered, and the ranging scene description."""
    from focalstack import render
    from focalstack.render.ranging_trace import scene_dict

    render.set_variant("llvm_ad_mono")
    import mitsuba

    return mitsuba, scene_dict


def monte_carlo_sigma(setup, signal, spp=SPP):
    """Standard deviation of a ray-traced pixel: each sample hits the source or not (render.ranging)."""
    from focalstack.render.ranging_trace import monte_carlo_variance

    return np.sqrt(monte_carlo_variance(setup, signal, spp))


def test_single_pixels_match_geometric_model(setup, raytrace):
    z = [0.1990, 0.2000, 0.2010, 0.2025]
    traced = raytrace(setup, z, spp=SPP, seed=3)[..., 0, 0]
    model = R.detector_signals(setup, z, diffraction=False)[..., 0, 0]
    sigma = monte_carlo_sigma(setup, model)
    # 5 Monte Carlo sigma plus 1 % for the O(NA^2) aperture radiometry the model neglects.
    assert np.all(np.abs(traced - model) < 5 * sigma + 0.01 * model)


def test_off_axis_array_orientation(setup, raytrace):
    arrays = setup.with_pixels((4, 4))
    lateral = (20e-6, 12e-6)  # right and up, seen from behind the camera
    traced = raytrace(arrays, [0.2010], spp=SPP, seed=5, lateral=lateral)[:, 0]
    model = R.detector_signals(arrays, [0.2010], lateral=lateral, diffraction=False)[:, 0]
    sigma = monte_carlo_sigma(arrays, model.reshape(2, -1)).reshape(model.shape)
    assert np.all(np.abs(traced - model) < 5 * sigma + 0.01 * model.max())
    row, col = np.unravel_index(np.argmax(traced[0]), traced[0].shape)
    assert col >= 2 and row <= 1  # the image is upright: right and up


def test_bad_spp_refused(setup, raytrace):
    with pytest.raises(FocalstackError, match="spp"):
        raytrace(setup, [0.2], spp=0)


def test_raytraced_inversion_within_monte_carlo_noise(setup, raytrace):
    """Ray-traced readings invert, against the geometric model, to the true distance within their MC noise."""
    spp = 65536
    cal = RI.calibrate(setup, 0.196, 0.204, samples=1601, max_standard_error=20e-6, diffraction=False)
    z = np.array([0.1995, 0.2000, 0.2005, 0.2008])
    traced = raytrace(setup, z, spp=spp, seed=11)[..., 0, 0]
    variance = monte_carlo_sigma(setup, traced, spp) ** 2
    found = cal.estimate(traced[0], traced[1], extra_variance=variance)
    assert found.valid.all(), found.reason
    # sigma_z = sigma_d / |dd/dz|, sigma_d propagated from the Monte Carlo noise of both signals.
    model = R.detector_signals(setup, z, diffraction=False)[..., 0, 0]
    slope = np.interp(z, cal.distances, np.gradient(cal.difference, cal.distances))
    sigma_z = np.sqrt(RI.difference_variance(model, monte_carlo_sigma(setup, model, spp) ** 2)) / np.abs(slope)
    assert np.all(sigma_z < 10e-6)  # a few um: tight enough to show a bias of the ray tracer or the inversion
    assert np.all(np.abs(found.distance - z) < 5 * sigma_z)


def uniform_sky(mi_ranging, setup, spp, crop=None):
    """Render both detectors under a sky of radiance 1; return the image and its analytic mean and MC sigma.

    Each pixel absorbs ``w A_p pi R^2 / F^2`` times the disc mean of ``cos^4``,
    ``F^2 / (F^2 + R^2)``; the Monte Carlo sigma follows from the disc mean of ``cos^8``.
    """
    mi, scene_dict = mi_ranging
    scene = scene_dict(setup, 0.2, spp=spp)
    del scene["source"]
    scene["background"] = {"type": "constant", "radiance": 1.0}
    if crop is not None:
        scene["sensor"]["film"] |= crop
    image = np.array(mi.render(mi.load_dict(scene), spp=spp, seed=2), dtype=np.float64)[..., 0]
    F, radius = setup.distances, setup.aperture_radius
    scale = setup.detection_weights * np.square(setup.pixel_pitches) * math.pi * radius**2 / F**2
    mean4 = F**2 / (F**2 + radius**2)
    mean8 = F**8 / (3 * radius**2) * (F**-6 - (F**2 + radius**2) ** -3.0)
    return image, scale * mean4, scale * np.sqrt((mean8 - mean4**2) / spp)


def test_on_axis_radiometry_of_a_wide_aperture(setup, mi_ranging):
    """A wide aperture (R = F/2) under a uniform sky: the pixels follow the disc mean of cos^4 within MC noise.

    There the mean of cos^4 is 0.8 and that of cos^2, (F^2/R^2) ln(1 + R^2/F^2), 0.893;
    the Monte Carlo noise of the pixel is 0.1 % at 4096 spp.
    """
    wide = replace(setup, aperture_diameter=float(setup.distances[0]))
    image, expected, sigma = uniform_sky(mi_ranging, wide, 4096)
    assert np.all(np.abs(image[0] - expected) < 5 * sigma)


def test_crop_window_renders_the_detector_it_covers(setup, mi_ranging):
    """A film crop over the back detector renders that detector (the position sample spans the crop)."""
    crop = {"crop_offset_x": 1, "crop_offset_y": 0, "crop_width": 1, "crop_height": 1}
    image, expected, sigma = uniform_sky(mi_ranging, setup, 1024, crop)
    assert abs(expected[0] / expected[1] - 1) > 0.03  # the detectors differ by 4 % (weight and distance)
    assert image.shape == (1, 1) and abs(image[0, 0] - expected[1]) < 5 * sigma[1]


@pytest.mark.slow  # 81 positions at 16384 spp
def test_cli_inverts_the_raytraced_sweep(capsys):
    from focalstack.cli import main

    assert main(["range", "ranging", "--positions", "81", "--spp", "16384", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    lo, hi = result["raytraced_usable_range"]
    z = np.array(result["distances"])
    error, bias = result["raytraced_estimate_error"], result["raytraced_bias"]
    assert len(error) == len(bias) == len(z) and "geometric" in result["raytraced_calibration"]
    inside = [k for k in range(len(z)) if lo + 50e-6 < z[k] < hi - 50e-6]
    assert len(inside) >= 15 and all(error[k] is not None for k in inside)
    # 5 sigma of the detector noise (< 20 um inside) and the Monte Carlo noise at 16384 spp (< 20 um).
    assert all(abs(error[k]) < 5 * 25e-6 for k in inside)
    analytic = result["estimate_error"]
    assert all(bias[k] == pytest.approx(error[k] - analytic[k], abs=1e-12) for k in inside if analytic[k] is not None)
