r"""Regularisation chosen from the data: the noise on the operator's FFT grid and Morozov's discrepancy principle.

The per-frequency solvers (:func:`~focalstack.recon.solvers.direct`,
:func:`~focalstack.recon.priors.layers`, :func:`~focalstack.recon.priors.prior`) work on the
``rfft2`` grid of a :class:`~focalstack.recon.operators.FocalStackOperator`; there the noise
of plane ``i`` (variance ``v_i`` per pixel) has variance ``v_i P_y P_x`` per frequency and
every column but the DC (and Nyquist) one stands for two frequencies of the full spectrum.
The discrepancy principle then picks the Tikhonov weight whose residual equals the noise.
"""

from __future__ import annotations

import numpy as np

from focalstack.errors import FocalstackError
from focalstack.recon.operators import FocalStackOperator


def frequency_multiplicity(operator: FocalStackOperator) -> np.ndarray:
    """How often each frequency of the operator's ``rfft2`` grid stands in the full spectrum, flattened:
    1 for the DC and Nyquist columns, else 2 (their conjugates are left out)."""
    py, px = operator.fft_shape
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


def discrepancy_weight(eigenvalues: np.ndarray, coefficients: np.ndarray, multiplicity: np.ndarray,
                       target: float) -> float:
    r"""The ``lambda`` whose Tikhonov residual equals ``target`` (the discrepancy principle).

    Per frequency the residual of :math:`(G + \lambda)^{-1}`-filtered data is
    :math:`\sum_k (\lambda / (\sigma_k + \lambda))^2 |c_k|^2`, with ``G = U diag(sigma) U^H``
    and ``c = U^H y``; it grows monotonically with ``lambda``, so bisection in
    :math:`\log\lambda` finds the root. ``eigenvalues`` and ``coefficients`` are
    ``(F, N)``, ``multiplicity`` ``(F,)`` (rfft columns counted twice).

    Returns the smallest weight tried (``1e-16`` of the largest eigenvalue) when even
    that leaves more than ``target`` (model error above the noise), and the largest
    (``1e8`` of it) when the data are all noise.
    """
    sig = np.maximum(eigenvalues, 0.0)
    c2 = np.abs(coefficients) ** 2 * multiplicity[:, None]
    top = float(sig.max())

    def residual(lam: float) -> float:
        return float(((lam / (sig + lam)) ** 2 * c2).sum())

    lo, hi = np.log(top * 1e-16), np.log(top * 1e8)
    if residual(np.exp(lo)) >= target:
        return float(np.exp(lo))
    if residual(np.exp(hi)) <= target:
        return float(np.exp(hi))
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if residual(np.exp(mid)) < target else (lo, mid)
    return float(np.exp(0.5 * (lo + hi)))


#: Smallest data-chosen Tikhonov weight of ``direct`` and ``layers``, relative to the largest eigenvalue
#: (``||A||^2``). Noise-free, model-consistent stacks make the discrepancy principle pick ~1e-12, which
#: amplifies the mirror seams' inconsistency: max RE 0.35 at 1e-5 and 0.064 at 1e-3 on the demo disks'
#: model-consistent stack, 0.0036 and 0.0048 on the room's; rendered stacks' weights lie above it
#: (0.05 on the demo disks), so it changes nothing there.
MIN_DISCREPANCY_WEIGHT = 1e-3


def data_chosen_weight(operator: FocalStackOperator, eigenvalues: np.ndarray, coefficients: np.ndarray,
                       noise_variance) -> float:
    """The Tikhonov weight of ``direct`` and ``layers`` chosen from the data.

    :func:`discrepancy_weight` against the noise of ``noise_variance`` (per plane) on the
    operator's extended FFT grid, and at least :data:`MIN_DISCREPANCY_WEIGHT` times the largest
    eigenvalue. ``eigenvalues`` and ``coefficients`` are ``(F, N)`` over the flattened frequencies.
    """
    target = float(noise_spectrum(operator, noise_variance).sum()) * float(np.prod(operator.fft_shape))
    weight = discrepancy_weight(eigenvalues, coefficients, frequency_multiplicity(operator), target)
    # A noise estimate under the model error (noise-free data, whose mirror seams are inconsistent)
    # would otherwise pick a weight that amplifies it.
    return max(weight, MIN_DISCREPANCY_WEIGHT * float(np.max(eigenvalues)))
