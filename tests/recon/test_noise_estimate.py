"""The noise a stack's data show, where nothing records it: the robust estimate, and the records that replace it.

Oracles: white noise of known standard deviation added to noise-free stacks of the analytic ``disks`` scene
(textured disks with sharp edges, computed in closed form, no Monte Carlo), signal-dependent noise whose
variance is known pixel by pixel, and images the mask cancels exactly (ramps, constants).
"""

import numpy as np
import pytest

from focalstack.camera import required_margin
from focalstack.errors import FocalstackError
from focalstack.files import FocalStack, LightField, read_stack, write_stack
from focalstack.lightfield.synthesis import synthesize_stack
from focalstack.noise import NoiseModel, declare_noise, noise_record_variance
from focalstack.recon.weighting import estimate_noise, plane_noise
from focalstack.scenes.analytic import analytic_lightfield
from focalstack.studies.study import study_scene


@pytest.fixture(scope="module")
def clean_stack():
    """The noise-free stack of the analytic disks at 64 px, 7 x 7 views (model-consistent, exact)."""
    scene = study_scene("disks", resolution=64, views=7)
    lf = LightField(analytic_lightfield(scene), scene.camera, required_margin(scene.camera))
    return synthesize_stack(lf)


def rms(planes):
    return np.sqrt((np.asarray(planes, dtype=float) ** 2).mean(axis=(-2, -1)))


@pytest.mark.parametrize("level", [1e-4, 1e-3, 1e-2, 3e-2, 1e-1])
def test_the_estimate_reads_added_white_noise_and_never_less(clean_stack, level):
    """Estimate over added noise: never below 0.9; within 1.5 once the noise is over the texture's finest detail
    (1 % of the signal at 64 px); below, the estimate is the texture's own floor, which the noise-free stack shows."""
    data = np.asarray(clean_stack.data, dtype=float)
    sigma = level * rms(data)
    noisy = data + np.random.default_rng(1).standard_normal(data.shape) * sigma[:, None, None]
    ratio = estimate_noise(noisy) / sigma
    floor = estimate_noise(data)
    assert (ratio >= 0.9).all(), ratio
    if level >= 1e-2:
        assert (ratio <= 1.5).all(), ratio
    assert (estimate_noise(noisy) <= 1.1 * np.hypot(sigma, 1.5 * floor)).all()


def test_a_noise_free_stack_of_a_textured_scene_reads_almost_no_noise(clean_stack):
    """The mean square of a finest detail (the old estimate) reads the disks' edges as 1-4 % of the signal; the
    robust estimate stays under 1 % on every plane and under 0.5 % on the reference plane."""
    data = np.asarray(clean_stack.data, dtype=float)
    relative = estimate_noise(data) / rms(data)
    assert (relative < 0.01).all() and relative[-1] < 0.005, relative


def test_signal_dependent_noise_is_averaged_over_the_image():
    """Photon-like noise (variance proportional to the signal) on an image half black, half bright: the estimate is
    the image's mean noise variance, where one global median would read the black half's zero."""
    rng = np.random.default_rng(2)
    signal = np.zeros((3, 96, 96))
    signal[:, :, 48:] = np.linspace(0.5, 2.0, 3)[:, None, None]
    variance = 1e-3 * signal
    noisy = signal + rng.standard_normal(signal.shape) * np.sqrt(variance)
    np.testing.assert_allclose(estimate_noise(noisy), np.sqrt(variance.mean(axis=(1, 2))), rtol=0.1)


def test_the_mask_cancels_ramps_and_constants():
    y, x = np.mgrid[:32, :40].astype(float)
    images = np.stack([np.full((32, 40), 3.0), 0.5 * x + 2 * y + 1, 0.01 * x**2 + 0.02 * y**2, np.zeros((32, 40))])
    np.testing.assert_allclose(estimate_noise(images), 0.0, atol=1e-12)
    with pytest.raises(FocalstackError, match="at least 3 x 3"):
        estimate_noise(np.zeros((1, 2, 5)))


# ---------------------------------------------------------------------- records replace the estimate
def test_synth_records_that_it_is_noise_free_and_the_solvers_read_it(clean_stack, tmp_path):
    assert clean_stack.extra["noise"]["model"] == "none"
    write_stack(tmp_path / "s.exr", clean_stack)
    noise = plane_noise(read_stack(tmp_path / "s.exr"))
    assert noise.sources == ("noise-free", "floor")
    np.testing.assert_allclose(noise.sigma, 1e-6 * rms(clean_stack.data), rtol=1e-5)  # the float32 floor


def test_detector_noise_replaces_the_noise_free_record(clean_stack):
    noisy = synthesize_stack(LightField(np.ones((7, 7, 64 + 2 * 15, 64 + 2 * 15)), clean_stack.camera, 15),
                             noise=NoiseModel(1e4, 2.0, seed=3))
    assert noisy.extra["noise"]["model"] == "poisson+gaussian"
    assert plane_noise(noisy).sources == ("detector",)
    with pytest.raises(FocalstackError, match="already carries noise"):
        from focalstack.noise import add_noise

        add_noise(noisy, NoiseModel(10.0))


def test_a_writer_declares_its_noise_and_it_survives_a_file(clean_stack, tmp_path):
    """declare_noise: per-plane white noise in signal units (the header's documented record); zero is noise-free."""
    sigma = np.linspace(1e-3, 5e-3, clean_stack.camera.n_planes)
    stack = declare_noise(FocalStack(clean_stack.data, clean_stack.camera, "matched"), sigma)
    write_stack(tmp_path / "d.exr", stack)
    again = read_stack(tmp_path / "d.exr")
    assert again.extra["noise"] == stack.extra["noise"] and again.extra["noise"]["model"] == "gaussian"
    noise = plane_noise(again)
    assert noise.sources == ("declared",)
    np.testing.assert_allclose(noise.sigma, sigma)
    assert declare_noise(again, 0.0).extra["noise"]["model"] == "none"
    with pytest.raises(FocalstackError, match="sigma must be one or 5 finite non-negative numbers"):
        declare_noise(again, [1.0, -1.0, 0, 0, 0])


@pytest.mark.parametrize("record, message", [
    ({"model": "laplace"}, "unknown model 'laplace'"),
    ({"model": "gaussian", "sigma": [0.1, 0.2]}, "sigma must be 5 finite non-negative numbers"),
    ({"model": "gaussian", "sigma": [0.1, 0.2, "x", 0.1, 0.1]}, "sigma must be 5"),
    ({"model": "none", "sigma": [1]}, "unknown key 'sigma'"),
    ({"model": "poisson+gaussian", "photons": -1, "read_noise": 0, "seed": 0}, "photon budget"),
    ("none", "must be a table"),
])
def test_a_malformed_noise_record_is_refused_in_one_line(record, message):
    with pytest.raises(FocalstackError, match=message):
        noise_record_variance(record, np.ones(5))
