r"""Depth ranging with two stacked transparent detectors: distances from their signals.

The model of the signals, ``S_i(z)`` for a source at object distance ``z``, is
:mod:`focalstack.ranging.model`; this module reads distances back from signals:
the peaks and widths of swept curves, a calibration table of the model, the range
estimate of a reading and the 3D localisation of a source from detector-array images.

The inversion uses the normalised difference ``d = (S_1 - S_2)/(S_1 + S_2)``, which
does not depend on the source power and rises monotonically from the near
conjugate ``z_2`` to the far one ``z_1`` (and a little beyond). Beyond its extrema
``d`` turns back, so one ``d`` value can come from a source inside and from one
outside; the calibrated source power breaks the tie: a measurement whose two
total signal does not match the model's at the estimated distance (tested against
the detector noise) is reported as outside the usable range instead of being ranged.
This needs the source power to be known (calibrated), as for the pinhole here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np
from scipy.interpolate import PchipInterpolator

from focalstack.checks import number
from focalstack.errors import FocalstackError
from focalstack.noise import NoiseModel
from focalstack.ranging.model import RangingSetup, detector_signals


# ---------------------------------------------------------------------- curve features
def find_peaks(distances: Sequence[float], signals: np.ndarray) -> np.ndarray:
    """Sub-sample peak position of each curve by a parabola through the maximum and its neighbours.

    Parameters
    ----------
    distances : array_like
        Strictly monotonic sample positions [m].
    signals : ndarray
        ``[curve, sample]``.

    Returns
    -------
    ndarray
        Peak position of each curve [m].

    Raises
    ------
    FocalstackError
        When a maximum lies on the first or last sample: the sweep does not bracket it.
    """
    z = np.asarray(distances, dtype=float)
    signals = np.atleast_2d(np.asarray(signals, dtype=float))
    peaks = np.empty(len(signals))
    for c, s in enumerate(signals):
        k = int(np.argmax(s))
        if k in (0, len(s) - 1):
            raise FocalstackError(f"the signal of detector {c + 1} peaks at the end of the sweep "
                                  f"({z[k] * 1e3:.3f} mm): widen the sweep to bracket it")
        coeff = np.polyfit(z[k - 1:k + 2] - z[k], s[k - 1:k + 2], 2)
        peaks[c] = z[k] - coeff[1] / (2 * coeff[0]) if coeff[0] < 0 else z[k]
    return peaks


def full_width_half_maximum(distances: Sequence[float], signal: Sequence[float]) -> float:
    """Axial FWHM of one curve [m], the half-maximum crossings linearly interpolated (NaN when not bracketed)."""
    z, s = np.asarray(distances, dtype=float), np.asarray(signal, dtype=float)
    k = int(np.argmax(s))
    half = s[k] / 2
    below = np.flatnonzero(s < half)
    left, right = below[below < k], below[below > k]
    if not len(left) or not len(right):
        return math.nan
    i, j = left[-1], right[0]
    z_left = z[i] + (half - s[i]) * (z[i + 1] - z[i]) / (s[i + 1] - s[i])
    z_right = z[j - 1] + (half - s[j - 1]) * (z[j] - z[j - 1]) / (s[j] - s[j - 1])
    return float(abs(z_right - z_left))


def normalised_difference(s1: np.ndarray, s2: np.ndarray) -> np.ndarray:
    """``(S1 - S2) / (S1 + S2)``, NaN where the total is not positive."""
    s1, s2 = np.asarray(s1, dtype=float), np.asarray(s2, dtype=float)
    total = s1 + s2
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(total > 0, (s1 - s2) / np.where(total > 0, total, 1.0), np.nan)


def difference_variance(signals: np.ndarray, variance: np.ndarray) -> np.ndarray:
    r"""Variance of the normalised difference from independent errors of both signals (first order).

    :math:`\sigma_d^2 = 4 (S_2^2 \sigma_1^2 + S_1^2 \sigma_2^2) / (S_1 + S_2)^4`;
    ``signals`` and ``variance`` are ``[detector, ...]``.
    """
    s, v = np.asarray(signals, dtype=float), np.asarray(variance, dtype=float)
    return 4.0 * (s[1] ** 2 * v[0] + s[0] ** 2 * v[1]) / (s[0] + s[1]) ** 4


# ---------------------------------------------------------------------- inversion
@dataclass(frozen=True)
class RangeEstimate:
    """Distances estimated from detector readings.

    ``distance`` is NaN where ``reason`` says why no estimate is given (the
    source lies outside the usable range); ``reason`` is ``""`` for a valid estimate.
    """

    distance: np.ndarray
    reason: tuple[str, ...]

    @property
    def valid(self) -> np.ndarray:
        return np.isfinite(self.distance)


@dataclass(frozen=True)
class RangeCalibration:
    r"""The model's two signals on a dense grid, their normalised difference and the usable range.

    Build it with :func:`calibrate`. The usable range is the part of the interval
    between the extrema of ``d(z)`` (where ``d`` is strictly monotonic) in which the
    predicted standard error of the estimate,
    :math:`\sigma_z = \sigma_d / |\mathrm dd/\mathrm dz|` with :math:`\sigma_d`
    propagated from the shot and read noise of both signals, stays below
    ``max_standard_error``.
    """

    distances: np.ndarray
    signals: np.ndarray
    standard_error: np.ndarray
    usable_range: tuple[float, float]
    noise: NoiseModel
    consistency: float
    _inverse: PchipInterpolator = field(repr=False)
    _model: PchipInterpolator = field(repr=False)

    @property
    def difference(self) -> np.ndarray:
        return normalised_difference(self.signals[0], self.signals[1])

    def inside(self, z: np.ndarray) -> np.ndarray:
        z = np.asarray(z, dtype=float)
        return (z >= self.usable_range[0]) & (z <= self.usable_range[1])

    @property
    def difference_range(self) -> tuple[float, float]:
        """Smallest and largest normalised difference inside the usable range."""
        lo, hi = sorted(self._inverse.x[[0, -1]])
        return float(lo), float(hi)

    def invert(self, d: np.ndarray) -> np.ndarray:
        """Distance [m] of normalised differences ``d`` by monotone interpolation; NaN outside the range."""
        d = np.asarray(d, dtype=float)
        lo, hi = self.difference_range
        return np.where((d >= lo) & (d <= hi), self._inverse(np.clip(np.nan_to_num(d), lo, hi)), np.nan)

    def estimate(self, s1: np.ndarray, s2: np.ndarray, *, extra_variance: np.ndarray | None = None) -> RangeEstimate:
        """Object distances from the two detector signals (same units as the calibration).

        A reading whose normalised difference falls outside the usable range's, or
        whose total signal ``S_1 + S_2`` differs from the model's at the estimated
        distance by more than ``consistency`` standard deviations (shot and read
        noise of both detectors, plus the model total's change over the estimate's
        standard error), gets NaN and a reason instead of a distance.

        ``extra_variance`` (``[detector, reading]``, signal units squared) is noise
        the readings carry besides the detector's, e.g. the Monte Carlo noise of
        ray-traced signals: it adds to the total's variance and, through
        :func:`difference_variance`, to the estimate's standard error in that test.
        """
        s1, s2 = np.atleast_1d(np.asarray(s1, dtype=float)), np.atleast_1d(np.asarray(s2, dtype=float))
        d = normalised_difference(s1, s2)
        lo, hi = self.difference_range
        z = self.invert(d)
        at = np.where(np.isfinite(z), z, self.usable_range[0])
        total = self._model(at).sum(axis=0)
        error_variance = np.interp(at, self.distances, self.standard_error) ** 2
        extra_total = 0.0
        if extra_variance is not None:
            extra = np.broadcast_to(np.asarray(extra_variance, dtype=float), (2, len(d)))
            extra_total = extra.sum(axis=0)
            slope = np.interp(at, self.distances, np.gradient(self.difference, self.distances))
            error_variance = error_variance + difference_variance(np.stack([s1, s2]), extra) / slope**2
        # The total's noise plus what the distance error does to the model total.
        spread = np.sqrt(error_variance) * self._model.derivative()(at).sum(axis=0)
        deviation = np.abs(s1 + s2 - total) / np.sqrt(self.noise.variance(np.maximum(total, 0.0)) + spread**2
                                                     + self.noise.variance(0.0) + extra_total)
        reasons = []
        for dk, zk, ck in zip(d, z, deviation):
            if not np.isfinite(dk):
                reasons.append("no signal on either detector")
            elif not np.isfinite(zk):
                reasons.append(f"normalised difference {dk:+.4f} lies outside the usable range's "
                               f"[{lo:+.4f}, {hi:+.4f}]")
            elif ck > self.consistency:
                reasons.append(f"total signal {ck:.1f} sigma from the model's at the estimated distance: "
                               "the source lies outside the usable range")
            else:
                reasons.append("")
        return RangeEstimate(np.where([not r for r in reasons], z, np.nan), tuple(reasons))


def calibrate(setup: RangingSetup, near: float, far: float, *, samples: int = 1201,
              max_standard_error: float, consistency: float = 5.0, diffraction: bool = True) -> RangeCalibration:
    """Tabulate the model between ``near`` and ``far`` and find the usable range.

    Parameters
    ----------
    setup : RangingSetup
        Single-pixel detectors or arrays (the array totals are used).
    near, far : float
        Object distances bracketing both conjugates [m].
    samples : int, keyword-only
        Grid points of the table.
    max_standard_error : float, keyword-only
        Largest acceptable noise-induced standard error of an estimate [m].
    consistency : float, keyword-only
        Number of standard deviations beyond which two signals are judged inconsistent.
    diffraction : bool, keyword-only
        Calibrate with the diffraction spot (for measured or noisy model data) or
        without (for geometric ray tracing).
    """
    z_i = setup.conjugates
    if not (setup.focal_length < near < z_i.min() and z_i.max() < far):
        raise FocalstackError(f"the calibration range [{near}, {far}] m must bracket both conjugates "
                              f"({z_i[1]:.6f} m and {z_i[0]:.6f} m)")
    number("max_standard_error", max_standard_error, low=0)
    z = np.linspace(near, far, int(samples))
    signals = detector_signals(setup, z, diffraction=diffraction).sum(axis=(2, 3))
    noise = setup.noise()
    d = normalised_difference(*signals)
    var = noise.variance(signals)
    sigma_d = np.sqrt(difference_variance(signals, var))
    slope = np.gradient(d, z)
    with np.errstate(divide="ignore"):
        standard_error = sigma_d / np.abs(slope)
    # Strictly monotonic run of d around the mid-conjugate, then the part accurate enough.
    mid = int(np.argmin(np.abs(z - z_i.mean())))
    step = np.sign(np.diff(d))
    lo = mid
    while lo > 0 and step[lo - 1] == step[mid]:
        lo -= 1
    hi = mid
    while hi < len(step) and step[hi] == step[mid]:
        hi += 1
    good = np.zeros(len(z), bool)
    good[lo + 1:hi] = standard_error[lo + 1:hi] <= max_standard_error  # extrema excluded: slope 0 there
    if not good[mid]:
        raise FocalstackError(f"no usable range: the standard error at the mid-conjugate is "
                              f"{standard_error[mid] * 1e6:.2f} um, above the {max_standard_error * 1e6:.2f} um allowed")
    a = mid
    while a > 0 and good[a - 1]:
        a -= 1
    b = mid
    while b < len(z) - 1 and good[b + 1]:
        b += 1
    order = slice(a, b + 1) if step[mid] > 0 else slice(b, a - 1 if a else None, -1)
    inverse = PchipInterpolator(d[order], z[order])
    model = PchipInterpolator(z, signals, axis=1)
    return RangeCalibration(z, signals, standard_error, (float(z[a]), float(z[b])), noise, float(consistency),
                            inverse, model)


# ---------------------------------------------------------------------- 3D localisation
@dataclass(frozen=True)
class Localisation:
    """Estimated source positions ``(x, y, z)`` [m] (NaN rows: outside the usable range) and their errors."""

    truth: np.ndarray
    estimate: np.ndarray
    reason: tuple[str, ...]

    @property
    def error(self) -> np.ndarray:
        return self.estimate - self.truth

    def summary(self) -> dict[str, Any]:
        err = self.error[np.isfinite(self.estimate).all(axis=1)]
        rms = np.sqrt(np.mean(err**2, axis=0)) if len(err) else np.full(3, np.nan)
        worst = np.max(np.abs(err), axis=0) if len(err) else np.full(3, np.nan)
        return {"rms_error": dict(zip("xyz", rms.tolist())), "max_abs_error": dict(zip("xyz", worst.tolist())),
                "located": int(len(err)), "positions": len(self.truth)}


def centroid(image: np.ndarray, setup: RangingSetup, detector: int) -> np.ndarray:
    """Signal-weighted centroid ``(x, y)`` of one detector image in stored coordinates [m]."""
    y_edges, x_edges = setup.pixel_edges(detector)
    xc, yc = 0.5 * (x_edges[1:] + x_edges[:-1]), 0.5 * (y_edges[1:] + y_edges[:-1])
    total = image.sum()
    return np.array([(image.sum(axis=0) * xc).sum() / total, (image.sum(axis=1) * yc).sum() / total])


def localise(setup: RangingSetup, calibration: RangeCalibration, images: np.ndarray, *,
             diffraction: bool = True, probe: float = 1e-6) -> tuple[np.ndarray, str]:
    r"""Estimate a source's ``(x, y, z)`` [m] from the two detector-array images ``[detector, row, column]``.

    1. ``z`` from the normalised difference of the array totals through
       ``calibration`` (built on the same arrays, for a source on the axis).
    2. Each image's centroid ``c_i`` is the chief-ray image ``(x, -y) F_i / z``
       shrunk by the finite array; the shrink factor ``g_i`` (centroid per unit of
       image displacement) comes from the model at the estimated ``z`` for a source
       displaced by ``probe`` [m], so :math:`\hat x_i = c_{i,x} \hat z / (F_i g_{i,x})`.
       The planes are averaged with weights ``S_i^2`` (the brighter, sharper image
       is trusted more).
    3. One correction of ``z`` for the lateral position, ``dz = (d - d_model)/d'``
       with the model at ``(x, y, z)``, then the total-signal test of
       :meth:`RangeCalibration.estimate` with the model there. The centroid's
       residual lateral bias (tens of um for sources ~20 um off the axis) can fail
       that test for sources inside the range: they are then reported as outside,
       never mis-ranged.

    Returns
    -------
    position : ndarray
        ``(x, y, z)`` as seen from behind the camera, NaN when not located.
    reason : str
        Empty, or why no estimate was given.
    """
    totals = images.sum(axis=(-2, -1))
    d = float(normalised_difference(totals[0], totals[1]))
    z = float(calibration.invert(d))
    if not np.isfinite(z):
        lo, hi = calibration.difference_range
        return np.full(3, np.nan), f"normalised difference {d:+.4f} lies outside the usable range's [{lo:+.4f}, {hi:+.4f}]"
    probe_images = detector_signals(setup, z, lateral=(probe, probe), diffraction=diffraction)[:, 0]
    per_plane = []
    for i in range(2):
        expected = np.array([probe, -probe]) * setup.distances[i] / z
        c = centroid(images[i], setup, i) / (centroid(probe_images[i], setup, i) / expected)
        per_plane.append(np.array([c[0], -c[1]]) * z / setup.distances[i])
    weights = totals**2 / np.sum(totals**2)
    xy = weights[0] * per_plane[0] + weights[1] * per_plane[1]
    model = detector_signals(setup, z, lateral=(xy[0], xy[1]), diffraction=diffraction)[:, 0].sum(axis=(-2, -1))
    slope = float(np.interp(z, calibration.distances, np.gradient(calibration.difference, calibration.distances)))
    z += (d - float(normalised_difference(model[0], model[1]))) / slope
    model = detector_signals(setup, z, lateral=(xy[0], xy[1]), diffraction=diffraction)[:, 0].sum(axis=(-2, -1))
    sigma = math.sqrt(float(calibration.noise.variance(model.sum())) + float(calibration.noise.variance(0.0)))
    deviation = abs(totals.sum() - model.sum()) / sigma
    if deviation > calibration.consistency:
        return np.full(3, np.nan), (f"total signal {deviation:.1f} sigma from the model's at the estimated "
                                    "position: the source lies outside the usable range")
    return np.array([xy[0], xy[1], z]), ""
