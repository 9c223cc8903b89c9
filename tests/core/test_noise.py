"""Detector noise: unbiased, the stated variance, seeded, recorded, and refused on bad input."""

import numpy as np
import pytest

from focalstack.camera import Camera, Plane
from focalstack.errors import FocalstackError
from focalstack.files import FocalStack, read_stack, write_stack
from focalstack.noise import NOISE_KEY, NoiseModel, add_noise

SAMPLES = 200_000


def _sampling_bounds(n: int, variance: float, fourth_cumulant: float, sigmas: float = 5.0) -> tuple[float, float]:
    """5-sigma tolerances of the sample mean and the sample variance of ``n`` draws.

    ``Var(sample variance) = (2 sigma^4 + kappa_4) / n`` to leading order, with the
    fourth cumulant ``kappa_4`` of the distribution (``lambda / P^4`` for a Poisson
    count of mean ``lambda`` divided by ``P``; 0 for the Gaussian read noise).
    """
    return sigmas * np.sqrt(variance / n), sigmas * np.sqrt((2 * variance**2 + fourth_cumulant) / n)


@pytest.mark.parametrize("signal, photons, read_noise", [(0.8, 50.0, 0.0), (0.02, 1000.0, 3.0), (0.0, 10.0, 2.0)])
def test_mean_and_variance(signal, photons, read_noise):
    model = NoiseModel(photons, read_noise, seed=7)
    draws = model.apply(np.full(SAMPLES, signal))
    expected = signal / photons + (read_noise / photons) ** 2
    assert model.variance(signal) == pytest.approx(expected)
    mean_tol, var_tol = _sampling_bounds(SAMPLES, expected, photons * signal / photons**4)
    assert abs(draws.mean() - signal) < mean_tol
    assert abs(draws.var(ddof=1) - expected) < var_tol


def test_shot_noise_is_counting_statistics():
    """Without read noise every value is a whole number of electrons divided by P."""
    photons = 37.0
    draws = NoiseModel(photons, 0.0, seed=1).apply(np.linspace(0, 2, 1000))
    electrons = draws * photons
    np.testing.assert_allclose(electrons, np.round(electrons), atol=1e-9)


def test_seeded_determinism():
    signal = np.random.default_rng(0).uniform(0, 1, (3, 8, 9))
    a = NoiseModel(100.0, 2.0, seed=5).apply(signal)
    b = NoiseModel(100.0, 2.0, seed=5).apply(signal)
    c = NoiseModel(100.0, 2.0, seed=6).apply(signal)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def _stack() -> FocalStack:
    cam = Camera(0.05, 0.004, 10e-6, (6, 7), (Plane.graphene(0.052), Plane.opaque(0.053)), views=(3, 3))
    data = np.broadcast_to(cam.weights[:, None, None], (2, 6, 7)).astype(np.float32).copy()
    return FocalStack(data, cam, "matched", {"made": "test"})


def test_stack_noise_is_recorded_and_survives_a_file(tmp_path):
    stack = _stack()
    noisy = add_noise(stack, NoiseModel(500.0, 1.5, seed=3))
    assert noisy.data.shape == stack.data.shape and not np.array_equal(noisy.data, stack.data)
    path = write_stack(tmp_path / "noisy.exr", noisy)
    back = read_stack(path)
    record = back.extra[NOISE_KEY]
    assert NoiseModel.from_metadata(record) == NoiseModel(500.0, 1.5, 3)
    np.testing.assert_array_equal(back.data, noisy.data)
    with pytest.raises(FocalstackError, match="already carries"):
        add_noise(back, NoiseModel(500.0))


@pytest.mark.parametrize("kwargs, message", [
    (dict(photons=0), "photon budget"), (dict(photons=float("nan")), "photon budget"),
    (dict(photons=10, read_noise=-1), "read noise"), (dict(photons=10, seed=-2), "seed"),
    (dict(photons=10, seed=1.5), "seed"), (dict(photons="many"), "photon budget must be a finite number, got 'many'"),
])
def test_bad_parameters(kwargs, message):
    with pytest.raises(FocalstackError, match=message):
        NoiseModel(**kwargs)


@pytest.mark.parametrize("signal, message", [(np.array([0.1, -0.2]), "negative"), (np.array([np.nan]), "NaN")])
def test_bad_signal(signal, message):
    with pytest.raises(FocalstackError, match=message) as info:
        NoiseModel(10.0).apply(signal)
    assert "\n" not in str(info.value)
