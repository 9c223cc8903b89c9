r"""What each plane's data is worth: its noise, and the data weighting of every solver.

A stack ``S = W A L + n`` is fitted by minimising :math:`\|D (W A L - S)\|^2` with a
diagonal per-plane weighting ``D = diag(d_i)``. Three choices (``--weighting``):

``"none"``
    :math:`d_i = 1`: the residual of every plane counts in signal units, so the opaque
    plane (``w = 0.91``) drowns the transparent ones (``w = 0.03``) by ``(0.91/0.03)^2``.
``"paper"``
    :math:`d_i = 1/w_i`: the original study's problem :math:`\|A L - W^{-1} S\|^2`. It is
    the noise weighting when a plane's noise scales with its weight, which is the case for
    Monte Carlo noise (every plane is rendered with the same samples per pixel, so the
    relative noise of ``J_i`` is the same on every plane).
``"noise"``
    :math:`d_i = 1/\sigma_i`, the inverse standard deviation of plane ``i``'s noise in
    signal units (:func:`plane_noise`). The weighted residual is then in units of the
    noise, and a solver can read its regularisation from it (a residual of about one per
    datum is the noise floor).

The noise of a plane (:func:`plane_noise`) adds, per plane, what is known about it:

1. the detector noise of :mod:`focalstack.noise` when the stack records one
   (``extra["noise"]``): mean variance :math:`\bar S_i / P + (R/P)^2`;
2. the Monte Carlo variance the renderer measured and stored per plane
   (``provenance["mc_variance"]``, from the spread of its independent passes);
3. where neither is known, an estimate from the data themselves: the finest diagonal
   Haar detail :math:`(x_{00} - x_{10} - x_{01} + x_{11})/2` of white noise has the
   noise's variance and cancels every linear ramp of the signal; its mean square is the
   plane's mean noise variance, whatever the noise's spatial variation (rendered noise
   is zero on black or flat regions, so a median, as in Donoho and Johnstone's robust
   estimator, would see none). The signal's own finest detail (edges) biases it upward,
   which errs on the side of regularising more. Measured on the demo's disks
   (two renders with different seeds): within 3 % of the true Monte Carlo noise on the
   opaque plane and 6 % on the transparent ones.

A floor of :data:`NOISE_FLOOR` times the plane's rms keeps the weights finite for
noise-free (synthesised) data: float32 rendering, resampling and storage round at
about that level, and the per-frequency solves stay well conditioned.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from focalstack.errors import FocalstackError
from focalstack.files import FocalStack
from focalstack.noise import MC_VARIANCE_KEY, NOISE_KEY, NoiseModel

WEIGHTINGS = ("none", "paper", "noise")

#: Noise floor relative to a plane's rms: float32 arithmetic (eps 1.2e-7) accumulated over a render,
#: a resampling and a write; it caps the per-frequency signal-to-noise ratio at 1e12 in power.
NOISE_FLOOR = 1e-6


@dataclass(frozen=True)
class PlaneNoise:
    """Noise standard deviation of each plane, in signal units, and where it came from.

    Attributes
    ----------
    sigma : ndarray, shape (N,)
        Per-plane noise standard deviation on the stack's own grid.
    sources : tuple of str
        What contributed: ``"detector"``, ``"monte-carlo"``, ``"estimated"``, ``"floor"``.
    """

    sigma: np.ndarray
    sources: tuple[str, ...]


def haar_noise(planes: np.ndarray) -> np.ndarray:
    r"""Root-mean-square noise of each image of ``planes[i, y, x]``, estimated from the data.

    :math:`\hat\sigma^2 = \mathrm{mean}(d^2)` with ``d`` the finest diagonal Haar detail of
    non-overlapping 2 x 2 blocks, which has the variance of white noise and cancels every
    linear ramp of the signal.
    """
    x = np.asarray(planes, dtype=np.float64)
    ny, nx = (x.shape[-2] // 2) * 2, (x.shape[-1] // 2) * 2
    if ny == 0 or nx == 0:
        raise FocalstackError("noise estimate: planes need at least 2 x 2 pixels")
    b = x[..., :ny, :nx]
    detail = (b[..., 0::2, 0::2] - b[..., 1::2, 0::2] - b[..., 0::2, 1::2] + b[..., 1::2, 1::2]) / 2
    return np.sqrt((detail**2).mean(axis=(-2, -1)))


def plane_noise(stack: FocalStack) -> PlaneNoise:
    """Per-plane noise standard deviation of ``stack`` (see the module docstring).

    Colour stacks are reduced to the mean over channels.
    """
    data = np.asarray(stack.data, dtype=np.float64)
    if data.ndim == 4:
        data = data.mean(axis=-1)
    variance = np.zeros(stack.camera.n_planes)
    sources = []
    if NOISE_KEY in stack.extra:
        model = NoiseModel.from_metadata(stack.extra[NOISE_KEY])
        variance += model.variance(np.maximum(data.mean(axis=(1, 2)), 0.0))
        sources.append("detector")
    recorded = stack.provenance.get(MC_VARIANCE_KEY)
    if recorded is not None:
        mc = np.asarray(recorded, dtype=np.float64)
        if mc.shape != variance.shape or not (np.isfinite(mc).all() and (mc >= 0).all()):
            raise FocalstackError(f"provenance {MC_VARIANCE_KEY} must hold {variance.size} non-negative numbers, "
                                  f"got {recorded!r}")
        variance += mc
        sources.append("monte-carlo")
    if not sources:
        variance = haar_noise(data) ** 2
        sources.append("estimated")
    floor = NOISE_FLOOR * np.sqrt((data**2).mean(axis=(1, 2)))
    if (np.sqrt(variance) < floor).any():
        sources.append("floor")
    sigma = np.maximum(np.sqrt(variance), floor)
    if not (sigma > 0).all():
        raise FocalstackError("noise: a plane is all zero, its noise (and weight) is undefined: is the stack black?")
    return PlaneNoise(sigma, tuple(sources))


def data_weights(weighting: str, detection_weights: np.ndarray, sigma: np.ndarray | None = None) -> np.ndarray:
    r"""Per-plane factors ``d_i`` of the weighted residual :math:`\|D(WAL - S)\|`.

    Parameters
    ----------
    weighting : {"none", "paper", "noise"}
    detection_weights : ndarray
        ``w_i`` of the planes.
    sigma : ndarray or None
        Noise standard deviation per plane (needed for ``"noise"``), on the grid the data are on.
    """
    w = np.asarray(detection_weights, dtype=np.float64)
    if weighting == "none":
        return np.ones_like(w)
    if weighting == "paper":
        return 1.0 / w
    if weighting == "noise":
        if sigma is None:
            raise FocalstackError("the noise weighting needs the planes' noise")
        return 1.0 / np.asarray(sigma, dtype=np.float64)
    raise FocalstackError(f"unknown weighting {weighting!r} (choose from {', '.join(WEIGHTINGS)})")
