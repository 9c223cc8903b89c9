r"""Depth-map scores of the HCI 4D light-field benchmark (Honauer et al., ACCV 2016), as pure functions.

The benchmark scores an estimated disparity map ``d`` against the ground truth ``g``
(pixels of shift per view step) over the valid pixels ``V``:

.. math:: \mathrm{MSE} \times 100 = \frac{100}{|V|} \sum_{x \in V} (d(x) - g(x))^2, \qquad
          \mathrm{BadPix}(t) = \frac{|\{x \in V : |d(x) - g(x)| > t\}|}{|V|}

for the thresholds ``t`` = 0.01, 0.03 and 0.07 px (the benchmark prints BadPix as a
percentage; these functions return the fraction). The valid pixels are those where the
truth is finite (and a ``mask``, when given, is true). An estimate that is not finite at a
valid pixel counts as infinitely wrong: it is a bad pixel at every threshold and makes
the MSE infinite. Every function takes arrays of one shape, keyword-only options, does not
modify its inputs and accumulates in float64.
"""

from __future__ import annotations

import numpy as np

#: The benchmark's BadPix thresholds [px per view step].
BADPIX_THRESHOLDS = (0.01, 0.03, 0.07)


def _pair(estimate, truth, mask) -> tuple[np.ndarray, np.ndarray]:
    """The estimate and truth (float64) at the valid pixels, flattened."""
    estimate = np.asarray(estimate, dtype=np.float64)
    truth = np.asarray(truth, dtype=np.float64)
    if estimate.shape != truth.shape:
        raise ValueError(f"the estimate has shape {estimate.shape}, the truth {truth.shape}")
    valid = np.isfinite(truth)
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != truth.shape:
            raise ValueError(f"the mask has shape {mask.shape}, the truth {truth.shape}")
        valid &= mask
    return estimate[valid], truth[valid]


def valid_pixels(truth, *, mask=None) -> int:
    """How many pixels are scored: finite truth (and ``mask``)."""
    valid = np.isfinite(np.asarray(truth, dtype=np.float64))
    return int((valid if mask is None else valid & np.asarray(mask, dtype=bool)).sum())


def _errors(estimate, truth, mask) -> np.ndarray:
    d, g = _pair(estimate, truth, mask)
    with np.errstate(invalid="ignore", over="ignore"):
        error = np.abs(d - g)
    return np.where(np.isfinite(error), error, np.inf)


def mse_x100(estimate, truth, *, mask=None) -> float:
    """100 times the mean squared disparity error over the valid pixels; NaN when there are none."""
    error = _errors(estimate, truth, mask)
    if error.size == 0:
        return float("nan")
    with np.errstate(over="ignore"):
        return float(100.0 * np.mean(np.square(error), dtype=np.float64))


def badpix(estimate, truth, *, threshold: float = 0.07, mask=None) -> float:
    """Fraction of the valid pixels whose absolute disparity error exceeds ``threshold``; NaN when there are none."""
    threshold = float(threshold)
    if not (np.isfinite(threshold) and threshold >= 0):
        raise ValueError(f"the BadPix threshold must be a finite number >= 0, got {threshold}")
    error = _errors(estimate, truth, mask)
    if error.size == 0:
        return float("nan")
    return float(np.count_nonzero(error > threshold) / error.size)


def disparity_scores(estimate, truth, *, thresholds=BADPIX_THRESHOLDS, mask=None) -> dict:
    """The benchmark's scores of one disparity map.

    Returns
    -------
    dict
        ``mse_x100``, ``badpix`` (threshold as text, ``"0.07"``, to fraction),
        ``valid_pixels`` and ``pixels`` (the image size).
    """
    return {"mse_x100": mse_x100(estimate, truth, mask=mask),
            "badpix": {f"{float(t):g}": badpix(estimate, truth, threshold=t, mask=mask) for t in thresholds},
            "valid_pixels": valid_pixels(truth, mask=mask), "pixels": int(np.asarray(truth).size)}
