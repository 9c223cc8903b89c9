"""Per-plane relative errors with their Monte Carlo noise floor (recon.plane_errors), on synthetic stacks.

No renderer: the oracles are a known bias under noise and the empirical spread of many noisy trials.
"""

from __future__ import annotations

import numpy as np
import pytest

from focalstack.errors import FocalstackError
from focalstack.validation.plane_errors import plane_errors


def test_plane_errors_recovers_a_known_bias_through_the_noise():
    """Two noisy copies of truth + bias: the debiased error is the bias."""
    rng = np.random.default_rng(3)
    truth = rng.uniform(1, 2, (2, 64, 64))
    bias = 0.05 * truth
    measured = [truth + rng.normal(0, 0.1, truth.shape) for _ in range(2)]
    predicted = [truth + bias] * 2
    e = plane_errors(predicted, measured)
    assert e.model == pytest.approx(0.05, rel=0.1)
    assert np.all(e.error > e.model)
    with pytest.raises(FocalstackError, match="at least 2"):
        plane_errors(predicted[:1], measured[:1])


def test_noise_floor_is_the_spread_of_the_error_over_realisations():
    """Without bias, the floor is what the measured error scatters by: the empirical spread of many renders.

    Each of 400 trials draws K = 3 noisy renders of a 24 x 24 plane; the oracle is the rms, over the
    trials, of the relative norm of the mean residual (its spread around zero), which the floor of
    a single trial must match on average, and the debiased model error must vanish.
    """
    rng = np.random.default_rng(5)
    truth = rng.uniform(1, 2, (1, 24, 24))
    sigma = 0.05 * (1 + truth)  # a noise level that varies over the field
    trials = [[truth + sigma * rng.standard_normal(truth.shape) for _ in range(3)] for _ in range(400)]
    results = [plane_errors([truth] * 3, measured) for measured in trials]
    spread = [np.linalg.norm(np.mean(measured, axis=0) - truth) / np.linalg.norm(truth) for measured in trials]
    empirical = np.sqrt(np.mean(np.square(spread)))
    assert np.sqrt(np.mean([r.noise[0] ** 2 for r in results])) == pytest.approx(empirical, rel=0.03)
    assert np.sqrt(np.mean([r.error[0] ** 2 for r in results])) == pytest.approx(empirical, rel=0.03)
    assert np.mean([r.model[0] for r in results]) < 0.3 * empirical  # no bias: mostly at the floor


def test_the_region_scores_only_its_pixels_like_a_crop():
    """A masked comparison equals the same comparison of the cropped stacks; outside it, the residual is zero.

    Colour stacks ``[i, y, x, c]``: the mask broadcasts over the channels.
    """
    rng = np.random.default_rng(7)
    truth = rng.uniform(1, 2, (2, 20, 20, 3))
    measured = [truth + rng.normal(0, 0.01, truth.shape) for _ in range(3)]
    predicted = [truth * 1.02] * 3
    spoiled = [p.copy() for p in predicted]
    for p in spoiled:
        p[:, :4] += 100.0  # a wrong border that the region leaves out
    region = np.zeros((20, 20), dtype=bool)
    region[4:, :] = True
    masked = plane_errors(spoiled, measured, region=region)
    cropped = plane_errors([p[:, 4:] for p in predicted], [m[:, 4:] for m in measured])
    np.testing.assert_allclose(masked.error, cropped.error, rtol=1e-12)
    np.testing.assert_allclose(masked.noise, cropped.noise, rtol=1e-12)
    assert np.all(masked.residual[:, :4] == 0) and masked.residual.shape == truth.shape
    assert masked.resolved.all() and masked.model == pytest.approx(0.02, rel=0.15)


def test_refuses_mismatched_shapes_and_black_planes():
    ones = np.ones((2, 8, 8))
    with pytest.raises(FocalstackError, match="differ in shape"):
        plane_errors([ones, ones], [ones[:, :4], ones[:, :4]])
    black = ones.copy()
    black[1] = 0
    with pytest.raises(FocalstackError, match="plane 1 is black"):
        plane_errors([ones, ones], [black, black])
