r"""Regularisation chosen from the data: the noise on the operator's FFT grid and the Tikhonov weight.

The per-frequency solvers (:func:`~focalstack.recon.solvers.direct`,
:func:`~focalstack.recon.priors.layers`, :func:`~focalstack.recon.priors.prior`) work on the
``rfft2`` grid of a :class:`~focalstack.recon.operators.FocalStackOperator`; there the noise
of plane ``i`` (variance ``v_i`` per pixel) has variance ``v_i P_y P_x`` per frequency and
every column but the DC (and Nyquist) one stands for two frequencies of the full spectrum.

The Tikhonov weight of ``direct`` and ``layers`` (:func:`data_chosen_weight`) combines
generalised cross-validation (Golub, Heath and Wahba, 1979), which needs no noise level and so
holds where the noise is zero, with Morozov's discrepancy principle where the noise is known,
and is capped so that the solution is at most :data:`MAX_AMPLIFICATION` times as large as the
data warrant: on the noise-free and low-noise disks GCV alone picked ``layers`` weights that
made errors 7 to 8 times the best of a sweep (their layers beyond the two disks are free in the
data); the cap keeps them.
"""

from __future__ import annotations

import numpy as np

from focalstack.errors import FocalstackError
from focalstack.recon.operators import FocalStackOperator


def frequency_multiplicity(fft_shape: tuple[int, int]) -> np.ndarray:
    """How often each frequency of the ``rfft2`` grid of ``fft_shape`` stands in the full spectrum, flattened:
    1 for the DC and Nyquist columns, else 2 (their conjugates are left out)."""
    py, px = fft_shape
    count = np.full(px // 2 + 1, 2.0)
    count[0] = 1.0
    if px % 2 == 0:
        count[-1] = 1.0
    return np.broadcast_to(count, (py, count.size)).reshape(-1)


def noise_spectrum(operator: FocalStackOperator, noise_variance) -> np.ndarray:
    """Per-plane noise variance of the unnormalised spectrum: ``v_i * P_y * P_x``."""
    n = operator.plane_distances.size
    v = np.broadcast_to(np.asarray(noise_variance, dtype=float), (n,))
    if not (np.isfinite(v).all() and (v > 0).all()):
        raise FocalstackError(f"noise_variance must be {n} positive numbers, got {np.asarray(noise_variance).tolist()}")
    return v * float(np.prod(operator.fft_shape))


def _filter_sums(eigenvalues: np.ndarray, coefficients: np.ndarray, multiplicity: np.ndarray):
    """Non-negative eigenvalues and the squared coefficients counted with their frequencies' multiplicity."""
    return np.maximum(eigenvalues, 0.0), np.abs(coefficients) ** 2 * multiplicity[:, None]


#: The weights :func:`discrepancy_weight` searches, relative to the largest eigenvalue.
DISCREPANCY_RANGE = (1e-16, 1e8)


def discrepancy_weight(eigenvalues: np.ndarray, coefficients: np.ndarray, multiplicity: np.ndarray,
                       target: float) -> float:
    r"""The ``lambda`` whose Tikhonov residual equals ``target`` (the discrepancy principle).

    Per frequency the residual of :math:`(G + \lambda)^{-1}`-filtered data is
    :math:`\sum_k (\lambda / (\sigma_k + \lambda))^2 |c_k|^2`, with ``G = U diag(sigma) U^H``
    and ``c = U^H y``; it grows monotonically with ``lambda``, so bisection in
    :math:`\log\lambda` finds the root. ``eigenvalues`` and ``coefficients`` are
    ``(F, N)``, ``multiplicity`` ``(F,)`` (rfft columns counted twice).

    Returns the smallest weight tried (:data:`DISCREPANCY_RANGE` times the largest eigenvalue)
    when even that leaves more than ``target`` (model error above the noise), and the largest
    when the data are all noise.
    """
    sig, c2 = _filter_sums(eigenvalues, coefficients, multiplicity)
    top = float(sig.max())

    def residual(lam: float) -> float:
        return float(((lam / (sig + lam)) ** 2 * c2).sum())

    lo, hi = np.log(top * DISCREPANCY_RANGE[0]), np.log(top * DISCREPANCY_RANGE[1])
    if residual(np.exp(lo)) >= target:
        return float(np.exp(lo))
    if residual(np.exp(hi)) <= target:
        return float(np.exp(hi))
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if residual(np.exp(mid)) < target else (lo, mid)
    return float(np.exp(0.5 * (lo + hi)))


#: Most the solution's norm may exceed the data's (both through the operator's largest gain): the
#: amplification :math:`\sqrt{\sigma_{max}}\,\|x\|/\|y\|`. Measured at the best weight of a sweep:
#: 1.07 to 1.64 (disks and room, ``layers``); where GCV failed, 7.3 and 7.8.
MAX_AMPLIFICATION = 2.0
#: The weights :func:`gcv_weight` searches, relative to the largest eigenvalue (a log grid, then refined).
GCV_RANGE = (1e-12, 1e2)


def gcv_weight(eigenvalues: np.ndarray, coefficients: np.ndarray, multiplicity: np.ndarray) -> float:
    r"""The Tikhonov weight that minimises the generalised cross-validation function.

    .. math:: \mathrm{GCV}(\lambda) = \frac{\sum_{f,k} m_f\, (\lambda/(\sigma_k + \lambda))^2\, |c_k|^2}
                                          {\big(\sum_{f,k} m_f\, \lambda/(\sigma_k + \lambda)\big)^2}

    over the frequencies ``f`` (multiplicity ``m_f``) and the eigenpairs ``(sigma_k, U_k)`` of
    each frequency's Gram matrix, ``c = U^H y``: the residual over the degrees of freedom the
    fit leaves, squared. ``eigenvalues`` and ``coefficients`` are ``(F, N)``. Searched on a
    log grid over :data:`GCV_RANGE` times the largest eigenvalue, then refined by golden section.
    """
    sig, c2 = _filter_sums(eigenvalues, coefficients, multiplicity)
    dof = np.broadcast_to(multiplicity[:, None], sig.shape)
    top = float(sig.max())
    if not top > 0:
        raise FocalstackError("the operator sees nothing: every eigenvalue of its Gram matrices is zero")

    def gcv(log_lam: float) -> float:
        lam = np.exp(log_lam)
        filt = lam / (sig + lam)
        return float((filt**2 * c2).sum()) / max(float((filt * dof).sum()), 1e-300) ** 2

    grid = np.log(top) + np.linspace(np.log(GCV_RANGE[0]), np.log(GCV_RANGE[1]), 57)
    k = int(np.argmin([gcv(t) for t in grid]))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]
    ratio = (np.sqrt(5.0) - 1.0) / 2.0
    for _ in range(30):
        a, b = hi - ratio * (hi - lo), lo + ratio * (hi - lo)
        lo, hi = (lo, b) if gcv(a) < gcv(b) else (a, hi)
    return float(np.exp(0.5 * (lo + hi)))


def amplification(eigenvalues: np.ndarray, coefficients: np.ndarray, multiplicity: np.ndarray,
                  weight: float) -> float:
    r""":math:`\sqrt{\sigma_{max}}\,\|x_\lambda\| / \|y\|` of the Tikhonov solution of weight ``weight``:
    :math:`\|x_\lambda\|^2 = \sum m_f\, \sigma_k |c_k|^2 / (\sigma_k + \lambda)^2` (about 1 for a light
    field no larger than the data require; it only falls as the weight grows)."""
    sig, c2 = _filter_sums(eigenvalues, coefficients, multiplicity)
    norm_y = float(np.sqrt(c2.sum()))
    if norm_y == 0:
        return 0.0
    return float(np.sqrt(sig.max() * (sig * c2 / (sig + weight) ** 2).sum())) / norm_y


def data_chosen_weight(operator: FocalStackOperator, eigenvalues: np.ndarray, coefficients: np.ndarray,
                       noise_variance=None) -> tuple[float, dict]:
    r"""The Tikhonov weight of ``direct`` and ``layers`` chosen from the data, and how it was chosen.

    With the noise known (``noise_variance`` per plane), the geometric mean of the weights of
    :func:`gcv_weight` and of the discrepancy principle (:func:`discrepancy_weight`, residual equal
    to the noise), whose biases are opposite: the discrepancy principle ignores the degrees of
    freedom the fit uses and over-smooths (measured: 1.36 times the best error on the room at low
    photon noise), GCV reads the mirror-extended stack's correlations as signal and under-smooths
    (1.75 times on a noisy textured plane); their geometric mean was within 1.2 of the best on both.
    Without a noise (``None``: a noise-free stack, whose stated noise is the float floor), or where the
    discrepancy principle's weight is below GCV's (the stated noise is below the model's own error, so
    the bias the mean corrects is not there), GCV alone.
    Then raised where needed (bisection in log weight) until the :func:`amplification` is at most
    :data:`MAX_AMPLIFICATION`. ``eigenvalues`` and ``coefficients`` are ``(F, N)`` over the
    flattened frequencies of ``operator``'s grid. Returns the weight and a record (``rule``,
    ``gcv``, ``discrepancy``, ``capped``, ``amplification``).
    """
    multiplicity = frequency_multiplicity(operator.fft_shape)
    gcv = gcv_weight(eigenvalues, coefficients, multiplicity)
    record: dict = {"rule": "gcv", "gcv": gcv, "capped": False}
    weight = gcv
    if noise_variance is not None:
        target = float(noise_spectrum(operator, noise_variance).sum()) * float(np.prod(operator.fft_shape))
        discrepancy = discrepancy_weight(eigenvalues, coefficients, multiplicity, target)
        record["discrepancy"] = discrepancy
        # Below the data's own inconsistency (the mirror-extended stack's seams, float rounding) the
        # discrepancy principle has no weight to give: it returns its smallest, and GCV decides alone.
        # Below GCV's weight it fits a noise smaller than the model's own error (the disks at 1e6 photons:
        # 1e-4 times GCV's weight, 9 times the best error), the opposite of the bias the mean corrects.
        if discrepancy > max(DISCREPANCY_RANGE[0] * float(np.max(eigenvalues)) * (1 + 1e-9), gcv):
            weight = float(np.sqrt(gcv * discrepancy))
            record["rule"] = "gcv+discrepancy"
    gain = amplification(eigenvalues, coefficients, multiplicity, weight)
    if gain > MAX_AMPLIFICATION:
        lo, hi = np.log(weight), np.log(float(np.max(eigenvalues)) * GCV_RANGE[1])
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if amplification(eigenvalues, coefficients, multiplicity, np.exp(mid)) > \
                MAX_AMPLIFICATION else (lo, mid)
        weight = float(np.exp(hi))
        gain = amplification(eigenvalues, coefficients, multiplicity, weight)
        record["capped"] = True
    record["amplification"] = gain
    return weight, record
