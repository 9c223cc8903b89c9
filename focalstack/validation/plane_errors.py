r"""Relative errors per plane of a predicted against a measured focal stack, with their Monte Carlo noise floor.

Both stacks come from ``K >= 2`` independent renders (the analytic model applied to a
rendered light field against a ray-traced stack, in :mod:`focalstack.validation.cases`,
or two renderers against each other). Pure NumPy: no Mitsuba.

Monte Carlo noise floor
-----------------------
Every setting is rendered ``K >= 2`` times with independent seeds. With
``r_k = W A L_k - S_k`` the residual of render ``k`` (the light field and the stack
of one render are independent, their seed streams differ), the reported numbers of
plane ``i`` on the region ``R`` the model explains are

.. math::

    e_i = \frac{\|\bar r\|_R}{\|\bar S\|_R}, \qquad
    n_i = \frac{1}{\|\bar S\|_R}\Big(\sum_R \frac{s^2}{K}\Big)^{1/2}, \qquad
    m_i = \sqrt{\max(e_i^2 - n_i^2,\ 0)},

``\bar r`` and ``\bar S`` the means over the renders and ``s^2`` the per-pixel sample
variance of the ``r_k`` (``ddof = 1``). ``n_i`` is the expected relative norm of
the noise left in ``\bar r`` (``E\|\bar r\|^2 = \|b\|^2 + \sum s^2/K`` for a model bias
``b``), so ``m_i`` is the noise-debiased model error. An error ``e_i`` below
:data:`NOISE_FLOOR_RATIO` ``n_i`` is not a model error: the report calls that plane
*at the noise floor* and never quotes its ``m_i``; a setting none of whose planes
rise above the floor is at the noise floor as a whole.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from focalstack.errors import FocalstackError

#: ``e_i < NOISE_FLOOR_RATIO * n_i``: plane ``i`` is at the noise floor (no model error is quoted).
NOISE_FLOOR_RATIO = 1.5


@dataclass(frozen=True)
class PlaneErrors:
    """Relative errors per plane with their Monte Carlo noise floor (module docstring).

    Attributes
    ----------
    error : ndarray, (N,)
        ``e_i``: relative norm of the render-averaged residual.
    noise : ndarray, (N,)
        ``n_i``: relative norm of the Monte Carlo noise left in that residual.
    model : ndarray, (N,)
        ``m_i = sqrt(max(e_i^2 - n_i^2, 0))``: the noise-debiased model error.
    residual : ndarray, (N, n_y, n_x(, c))
        The render-averaged residual ``mean_k (predicted_k - measured_k)`` (zero outside the region).
    noise_map : ndarray, (N, n_y, n_x(, c))
        Per-pixel standard deviation of that mean, ``s / sqrt(K)``.
    """

    error: np.ndarray
    noise: np.ndarray
    model: np.ndarray
    residual: np.ndarray = field(repr=False)
    noise_map: np.ndarray = field(repr=False)

    @property
    def worst_plane(self) -> int:
        return int(np.argmax(self.model))

    @property
    def resolved(self) -> np.ndarray:
        """``e_i >= NOISE_FLOOR_RATIO n_i``: the planes whose model error rises above the noise floor."""
        return self.error >= NOISE_FLOOR_RATIO * self.noise

    def to_dict(self) -> dict[str, list]:
        return {"error": self.error.tolist(), "noise": self.noise.tolist(), "model": self.model.tolist(),
                "resolved": self.resolved.tolist()}


def plane_errors(predicted: Sequence[np.ndarray], measured: Sequence[np.ndarray], *,
                 region: np.ndarray | None = None) -> PlaneErrors:
    r"""Per-plane relative error of ``predicted`` against ``measured`` and its noise floor.

    Parameters
    ----------
    predicted, measured : sequence of ndarray
        ``K >= 2`` independent renders of each, ``[i, y, x(, c)]``; pair ``k`` is one
        realisation of the residual ``predicted[k] - measured[k]``. A prediction
        without noise may be repeated.
    region : ndarray of bool, (n_y, n_x), optional
        Pixels scored (default all).

    Returns
    -------
    PlaneErrors
        Accumulated in float64; norms over ``y, x`` (and colour).
    """
    if len(predicted) != len(measured) or len(measured) < 2:
        raise FocalstackError("plane_errors needs the same number (at least 2) of predicted and measured renders")
    p = np.stack([np.asarray(a, dtype=np.float64) for a in predicted])
    s = np.stack([np.asarray(a, dtype=np.float64) for a in measured])
    if p.shape != s.shape:
        raise FocalstackError(f"predicted stacks {p.shape[1:]} and measured stacks {s.shape[1:]} differ in shape")
    k = p.shape[0]
    if region is None:
        region = np.ones(s.shape[2:4], dtype=bool)
    keep = region.reshape(region.shape + (1,) * (s.ndim - 4))
    residuals = (p - s) * keep
    mean = residuals.mean(axis=0)
    noise_map = np.sqrt(residuals.var(axis=0, ddof=1) / k)
    axes = tuple(range(1, mean.ndim))
    signal = np.sqrt(np.sum((s.mean(axis=0) * keep) ** 2, axis=axes))
    if not np.all(signal > 0):
        raise FocalstackError(f"plane {int(np.argmin(signal))} is black on the scored region: no relative error")
    error = np.sqrt(np.sum(mean**2, axis=axes)) / signal
    noise = np.sqrt(np.sum(noise_map**2, axis=axes)) / signal
    model = np.sqrt(np.maximum(error**2 - noise**2, 0.0))
    return PlaneErrors(error, noise, model, mean, noise_map)
