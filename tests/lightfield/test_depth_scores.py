"""HCI benchmark depth scores on small cases worked out by hand."""

import math

import numpy as np
import pytest

from focalstack.lightfield.depth_scores import BADPIX_THRESHOLDS, badpix, disparity_scores, mse_x100, valid_pixels

TRUTH = np.array([[0.0, 1.0], [2.0, np.inf]])
#: Errors 0.005, -0.02, 0.1 on the three finite pixels; the fourth has no truth and is not scored.
ESTIMATE = np.array([[0.005, 0.98], [2.1, 7.0]])


def test_mse_x100_by_hand():
    # 100 * (0.005^2 + 0.02^2 + 0.1^2) / 3 = 100 * 0.010425 / 3
    assert mse_x100(ESTIMATE, TRUTH) == pytest.approx(100 * 0.010425 / 3, rel=1e-12)
    assert mse_x100(TRUTH, TRUTH) == 0.0


@pytest.mark.parametrize("threshold, expected", [(0.0, 3 / 3), (0.01, 2 / 3), (0.03, 1 / 3), (0.07, 1 / 3),
                                                 (0.1 + 1e-9, 0 / 3)])
def test_badpix_by_hand(threshold, expected):
    assert badpix(ESTIMATE, TRUTH, threshold=threshold) == pytest.approx(expected)


def test_an_error_at_the_threshold_is_not_bad():
    assert badpix(np.array([0.5]), np.array([0.0]), threshold=0.5) == 0.0  # |error| > t, not >=


def test_mask_nonfinite_estimates_and_empty_sets():
    mask = np.array([[True, False], [True, True]])
    # Scored: errors 0.005 and 0.1.
    assert mse_x100(ESTIMATE, TRUTH, mask=mask) == pytest.approx(100 * (0.005**2 + 0.1**2) / 2)
    assert badpix(ESTIMATE, TRUTH, threshold=0.07, mask=mask) == 0.5
    assert valid_pixels(TRUTH) == 3 and valid_pixels(TRUTH, mask=mask) == 2
    broken = ESTIMATE.copy()
    broken[0, 0] = np.nan  # an estimate that is no number is infinitely wrong
    assert badpix(broken, TRUTH, threshold=0.07) == pytest.approx(2 / 3) and mse_x100(broken, TRUTH) == math.inf
    nothing = np.full((2, 2), np.inf)
    assert math.isnan(mse_x100(ESTIMATE, nothing)) and math.isnan(badpix(ESTIMATE, nothing))


def test_inputs_are_not_changed_and_shapes_must_agree():
    estimate, truth = ESTIMATE.copy(), TRUTH.copy()
    disparity_scores(estimate, truth)
    assert np.array_equal(estimate, ESTIMATE) and np.array_equal(truth, TRUTH)
    with pytest.raises(ValueError, match="shape"):
        mse_x100(np.zeros(3), np.zeros(4))
    with pytest.raises(ValueError, match="mask"):
        badpix(ESTIMATE, TRUTH, mask=np.ones(3, bool))
    with pytest.raises(ValueError, match="threshold"):
        badpix(ESTIMATE, TRUTH, threshold=-1)


def test_float32_inputs_accumulate_in_float64():
    """A million errors of 1e-4 in float32: the float64 mean is exact to float32's rounding of 1e-4."""
    truth = np.zeros(10**6, dtype=np.float32)
    estimate = np.full(10**6, 1e-4, dtype=np.float32)
    assert mse_x100(estimate, truth) == pytest.approx(100 * float(np.float32(1e-4)) ** 2, rel=1e-12)


def test_disparity_scores_collects_the_benchmark_set():
    scores = disparity_scores(ESTIMATE, TRUTH)
    assert list(scores["badpix"]) == ["0.01", "0.03", "0.07"] == [f"{t:g}" for t in BADPIX_THRESHOLDS]
    assert scores["badpix"]["0.01"] == pytest.approx(2 / 3) and scores["valid_pixels"] == 3 and scores["pixels"] == 4
    assert scores["mse_x100"] == pytest.approx(100 * 0.010425 / 3)
