"""Stein's unbiased risk estimate of a predicted stack (recon/risk.py), against the risk in closed form.

Oracle: the risk of a linear smoother in closed form. For ``yhat = H y`` with ``y = mu + n``, ``n ~ N(0, V)``,
``E ||H y - mu||^2_W = ||H mu - mu||^2_W + tr(W H V H^T)``; for a periodic 3 x 3 box blur per plane,
``tr(W H V H^T) = sum_i w_i v_i P sum_k h_k^2 = sum_i w_i v_i P / 9`` (``P`` pixels a plane).
"""

import numpy as np
import pytest
from scipy.ndimage import uniform_filter

from focalstack.recon.risk import RiskEstimate

#: Per-plane noise variances and the noise-free stack: a smooth ramp with a sharp square.
VARIANCE = np.array([0.01, 0.04, 0.09])
SHAPE = (3, 48, 48)


def clean_stack():
    yy, xx = np.indices(SHAPE[1:])
    plane = 1.0 + xx / 48.0 + ((abs(xx - 24) < 8) & (abs(yy - 24) < 8))
    return np.stack([plane * (i + 1) for i in range(SHAPE[0])])


def blur(stack):
    return np.stack([uniform_filter(p, size=3, mode="wrap") for p in stack])


@pytest.mark.parametrize("whitened", [False, True])
def test_the_estimate_of_a_box_blur_is_its_risk_in_closed_form(whitened):
    """Averaged over 200 noise draws (each with its own probe), SURE of the blurred stack against the closed form,
    within three standard errors; and each draw's estimate scatters about the risk by its own noise only."""
    mu = clean_stack()
    w = 1.0 / VARIANCE if whitened else np.ones(3)
    pixels = np.prod(SHAPE[1:])
    bias = float(sum(w[i] * ((blur(mu)[i] - mu[i]) ** 2).sum() for i in range(3)))
    expected = bias + float((w * VARIANCE).sum()) * pixels / 9.0
    estimates = []
    for seed in range(200):
        y = mu + np.sqrt(VARIANCE)[:, None, None] * np.random.default_rng(seed).standard_normal(SHAPE)
        risk = RiskEstimate(y, VARIANCE, whitened=whitened, seed=1000 + seed)
        prediction = blur(y)
        estimates.append(risk(prediction - y, prediction, blur(risk.data)))
    mean, error = np.mean(estimates), np.std(estimates) / np.sqrt(len(estimates))
    assert abs(mean - expected) < 3 * error, (mean, expected, error)
    assert np.std(estimates) < 0.1 * expected


def test_the_whitened_estimate_per_datum_is_zero_for_the_noise_free_stack_in_expectation():
    """Predicting the noise-free stack itself (a map that ignores the data): misfit ||n||^2_{V^-1} minus n, no
    divergence, so per datum a zero-mean number of standard deviation sqrt(2 / n)."""
    mu = clean_stack()
    y = mu + np.sqrt(VARIANCE)[:, None, None] * np.random.default_rng(5).standard_normal(SHAPE)
    risk = RiskEstimate(y, VARIANCE, whitened=True)
    assert abs(risk.per_datum(mu - y, mu, mu)) < 4 * np.sqrt(2.0 / y.size)
