"""Analysis of study results: Pareto fronts and power-law fits."""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from ..errors import FocalstackError


def pareto_front(times: Sequence[float], errors: Sequence[float]) -> list[int]:
    """Indices of the non-dominated points (lower time and lower error both better), by time.

    A point is dominated when another is no worse in both and better in one.
    """
    t, e = np.asarray(times, float), np.asarray(errors, float)
    keep = []
    for i in range(len(t)):
        dominated = np.any((t <= t[i]) & (e <= e[i]) & ((t < t[i]) | (e < e[i])))
        if not dominated:
            keep.append(i)
    return sorted(keep, key=lambda i: (t[i], e[i]))


def power_law_fit(n: Sequence[float], y: Sequence[float], *, confidence: float = 0.95) -> dict[str, float]:
    r"""Least-squares fit of :math:`y = a n^{-b}` in log-log space, with a confidence interval on ``b``.

    The interval is :math:`b \pm t_{(1+c)/2,\,m-2}\, s_b`, with :math:`s_b` the standard error
    of the slope, :math:`s_b^2 = \sum_k r_k^2 / ((m-2) \sum_k (\ln n_k - \overline{\ln n})^2)`,
    for ``m`` points and log residuals :math:`r_k` (Student's t: the scatter is estimated from
    the same points); infinite with two points.

    Returns ``a``, ``b``, ``b_low``, ``b_high`` (the ``confidence`` interval), ``r2``
    (coefficient of determination of ``log y``) and ``rms_log_residual`` (natural-log
    units: 0.1 is about 10 % scatter).
    """
    from scipy import stats

    n, y = np.asarray(n, float), np.asarray(y, float)
    if len(n) < 2 or not ((n > 0).all() and (y > 0).all()):
        raise FocalstackError("a power-law fit needs at least two points with positive values")
    ln, ly = np.log(n), np.log(y)
    slope, intercept = np.polyfit(ln, ly, 1)
    fitted = intercept + slope * ln
    ss_res = float(((ly - fitted) ** 2).sum())
    ss_tot = float(((ly - ly.mean()) ** 2).sum())
    spread = float(((ln - ln.mean()) ** 2).sum())
    dof = len(n) - 2
    half = (float(stats.t.ppf(0.5 + confidence / 2, dof)) * math.sqrt(ss_res / dof / spread)
            if dof > 0 and spread > 0 else math.inf)
    return {"a": float(np.exp(intercept)), "b": float(-slope), "b_low": float(-slope) - half,
            "b_high": float(-slope) + half, "r2": 1.0 - ss_res / ss_tot if ss_tot > 0 else 1.0,
            "rms_log_residual": math.sqrt(ss_res / len(n))}
