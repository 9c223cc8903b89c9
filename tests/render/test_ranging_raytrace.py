"""Ray-traced ranging sensor against the geometric part of the analytic model (tiny spp, seconds)."""

import math
import tomllib

import numpy as np
import pytest

from recon import ranging as R
from recon.errors import FocalstackError
from scenes import scene_path

SPP = 4096


@pytest.fixture(scope="module")
def setup():
    return R.RangingSetup.from_scene(tomllib.loads(scene_path("ranging").read_text()))


@pytest.fixture(scope="module")
def raytrace():
    pytest.importorskip("mitsuba")
    from render.ranging import raytrace_sweep

    return raytrace_sweep


def monte_carlo_sigma(setup, signal, pixels=1):
    """Standard deviation of the estimate: each sample hits the source with probability ``h``.

    ``h`` is the signal over the signal if every ray through the pixel and the lens
    saw the source's radiance (cos^4 ~ 1 here).
    """
    radiance = setup.source_power / (math.pi**2 * (setup.source_diameter / 2) ** 2)
    full = (setup.responsivities[:, None] * radiance * np.array(setup.pixel_pitches)[:, None] ** 2
            * math.pi * setup.aperture_radius**2 / setup.distances[:, None] ** 2)
    hit = np.clip(signal / full, 1e-6, 1)
    return signal * np.sqrt((1 - hit) / (hit * SPP))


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
