"""Analysis of study results: Pareto fronts and power-law fits."""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from focalstack.errors import FocalstackError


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


def power_law_fit(n: Sequence[float], y: Sequence[float], *, offset: float = 0.0,
                  confidence: float = 0.95) -> dict[str, Any]:
    r"""Least-squares fit of :math:`y - c = a n^{-b}` in log-log space, with a confidence interval on ``b``.

    The offset :math:`c` is given, not fitted (the original study takes the value at
    the largest ``n``; points with :math:`y \le c` carry no power law and are left out,
    counted in ``dropped``). With :math:`k` points and the straight line
    :math:`\log(y - c) = \log a - b \log n`, the standard error of the slope is
    :math:`s_b = \sqrt{(\sum r^2 / (k - 2)) / \sum (\log n - \overline{\log n})^2}`
    and the interval :math:`b \pm t_{(1+q)/2,\,k-2}\, s_b` (Student's t, level
    ``confidence`` = q): exact for independent Gaussian scatter in :math:`\log y`.

    Returns
    -------
    dict
        ``a``, ``b``, ``offset``, ``r2`` (of :math:`\log(y - c)`), ``rms_log_residual``
        (natural-log units: 0.1 is about 10 % scatter), ``points`` (used), ``dropped``,
        ``b_stderr``, ``b_ci`` ([low, high]; ``None`` with fewer than three points) and
        ``confidence``.

    Raises
    ------
    FocalstackError
        With fewer than two usable points (positive ``n`` and ``y > offset``).
    """
    from scipy import stats

    n, y = np.asarray(n, float), np.asarray(y, float) - float(offset)
    use = (n > 0) & (y > 0)
    if use.sum() < 2:
        raise FocalstackError("a power-law fit needs at least two points with positive n and values above the offset")
    ln, ly = np.log(n[use]), np.log(y[use])
    slope, intercept = np.polyfit(ln, ly, 1)
    fitted = intercept + slope * ln
    ss_res = float(((ly - fitted) ** 2).sum())
    ss_tot = float(((ly - ly.mean()) ** 2).sum())
    k = int(use.sum())
    stderr = ci = None
    if k > 2:
        stderr = math.sqrt(ss_res / (k - 2) / float(((ln - ln.mean()) ** 2).sum()))
        half = float(stats.t.ppf((1 + confidence) / 2, k - 2)) * stderr
        ci = [float(-slope - half), float(-slope + half)]
    return {"a": float(np.exp(intercept)), "b": float(-slope), "offset": float(offset),
            "r2": 1.0 - ss_res / ss_tot if ss_tot > 0 else 1.0, "rms_log_residual": math.sqrt(ss_res / k),
            "points": k, "dropped": int(len(n) - k), "b_stderr": stderr, "b_ci": ci, "confidence": confidence}
