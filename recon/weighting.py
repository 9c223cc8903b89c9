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

1. the stack's noise record (:mod:`focalstack.noise`, header key ``noise``): none (a
   noise-free stack), a declared white noise, or the detector noise of ``synth --photons``
   (mean variance :math:`\bar S_i / P + (R/P)^2`);
2. the Monte Carlo variance the renderer measured and stored per plane
   (``provenance["mc_variance"]``, from the spread of its independent passes);
3. where neither is known, an estimate from the data themselves (:func:`estimate_noise`),
   robust to the structure a single image shows: the residual of Immerkaer's mask
   :math:`M = [1,-2,1] \otimes [1,-2,1] / 6` (unit gain on white noise; it cancels every
   signal that is linear in ``x`` or in ``y``, quadratic ramps included), its median
   absolute deviation (Donoho and Johnstone's robust scale, ``1.4826 MAD``) so that edges
   are outliers, not noise, taken in bins of the local signal level (noise that grows
   with the signal, as photon and Monte Carlo noise do, and is zero on a black
   background, would make one global median read none) and averaged over the bins.
   Measured: within 0.84 to 1.13 of the Monte Carlo variance of rendered disks and room
   stacks (64 and 128 px), 6e-5 to 9e-3 of the signal's rms on noise-free stacks of the
   textured disks (the texture's own finest detail: the least noise it can tell), and
   within 1.4 of added white noise from 1 % of the signal up (1e-3 at 128 px).

A floor of :data:`NOISE_FLOOR` times the plane's rms keeps the weights finite for
noise-free data: float32 rendering, resampling and storage round at about that level.
The solvers' parameter rules are made for that regime too (:mod:`focalstack.recon.regularisation`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from focalstack.errors import FocalstackError
from focalstack.files import FocalStack
from focalstack.noise import MC_VARIANCE_KEY, NOISE_KEY, NOISE_MODELS, noise_record_variance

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
        What contributed: the noise record (``"noise-free"``, ``"declared"``, ``"detector"``),
        ``"monte-carlo"``, ``"estimated"``, and ``"floor"`` where the floor was reached.
    floored : ndarray of bool, shape (N,)
        The planes whose noise is the floor :data:`NOISE_FLOOR` (all of a noise-free stack's).
    """

    sigma: np.ndarray
    sources: tuple[str, ...]
    floored: np.ndarray


#: Immerkaer's noise mask (Immerkaer, CVIU 1996), scaled to unit gain on white noise: the product of
#: second differences in x and y cancels every image that is linear in x or in y.
NOISE_MASK = np.outer([1.0, -2.0, 1.0], [1.0, -2.0, 1.0]) / 6.0
#: Bins of the local signal level over which the noise may vary, and the fewest residuals per bin.
NOISE_BINS, NOISE_BIN_SIZE = 16, 64
#: Standard deviation per median absolute deviation of a Gaussian.
MAD_TO_SIGMA = 1.482602218505602


def estimate_noise(planes: np.ndarray) -> np.ndarray:
    r"""Root-mean-square noise of each image of ``planes[i, y, x]``, estimated robustly from the data.

    With ``r = M * x`` the residual of :data:`NOISE_MASK` on the interior pixels and ``m``
    the local 3 x 3 mean, the pixels are split by ``m`` into up to :data:`NOISE_BINS`
    bins of equal count (at least :data:`NOISE_BIN_SIZE` each), and

    .. math:: \hat\sigma^2 = \sum_b \frac{n_b}{n}\,\big(1.4826\,\mathrm{median}_b |r|\big)^2 ,

    the mean over the image of a noise variance that may vary with the signal level.
    Structure only raises the estimate (the texture's finest detail, see the module
    docstring); it reads no noise on a constant image.
    """
    x = np.asarray(planes, dtype=np.float64)
    if x.shape[-2] < 3 or x.shape[-1] < 3:
        raise FocalstackError("noise estimate: planes need at least 3 x 3 pixels")
    out = np.empty(x.shape[:-2])
    for index in np.ndindex(*x.shape[:-2]):
        image = x[index]
        ny, nx = image.shape[0] - 2, image.shape[1] - 2
        windows = {(a, b): image[a:ny + a, b:nx + b] for a in range(3) for b in range(3)}  # the 3 x 3 neighbours
        residual = sum(NOISE_MASK[ab] * w for ab, w in windows.items()).ravel()
        local = sum(windows.values()).ravel() / 9.0
        order = np.argsort(local, kind="stable")
        bins = np.array_split(order, max(1, min(NOISE_BINS, residual.size // NOISE_BIN_SIZE)))
        variance = sum(b.size * (MAD_TO_SIGMA * np.median(np.abs(residual[b]))) ** 2 for b in bins)
        out[index] = np.sqrt(variance / residual.size)
    return out


def estimated_relative_noise(planes: np.ndarray, detection_weights: np.ndarray) -> float:
    r"""The noise of a stack that records none, relative to the detection weights: :math:`\min_i \hat\sigma_i / w_i`.

    Each plane's estimate :math:`\hat\sigma_i` (:func:`estimate_noise`) is the noise or its own
    finest texture, whichever is larger, and the texture differs from plane to plane (the plane a
    textured surface is in focus on shows it sharpest): the least ratio is the estimate least raised
    by texture, and the noise is taken to scale with the weights, as the Monte Carlo noise of a render
    does (the same samples per pixel on every plane). Measured on a noise-free stack of the textured
    disks, 64 px: the per-plane estimates spread 220 times in their ratio to the weights (the sharp
    plane highest), which as noise weights made ``direct`` 0.82 of the trivial error where the
    shared ratio gives 0.23.
    """
    return float(np.min(estimate_noise(planes) / np.asarray(detection_weights, dtype=np.float64)))


def plane_noise(stack: FocalStack) -> PlaneNoise:
    """Per-plane noise standard deviation of ``stack`` (see the module docstring).

    Colour stacks are reduced to the mean over channels.
    """
    data = np.asarray(stack.data, dtype=np.float64)
    if data.ndim == 4:
        data = data.mean(axis=-1)
    variance = np.zeros(stack.camera.n_planes)
    sources = []
    record = stack.extra.get(NOISE_KEY)
    if record is not None:
        variance += noise_record_variance(record, data.mean(axis=(1, 2)))
        sources.append(NOISE_MODELS[record.get("model", "poisson+gaussian")])
    recorded = stack.provenance.get(MC_VARIANCE_KEY)
    if recorded is not None:
        try:
            mc = np.asarray(recorded, dtype=np.float64)
        except (TypeError, ValueError):  # text or nested lists: not numbers
            mc = np.full(1, np.nan)
        if mc.shape != variance.shape or not (np.isfinite(mc).all() and (mc >= 0).all()):
            raise FocalstackError(f"provenance {MC_VARIANCE_KEY} must hold {variance.size} non-negative numbers, "
                                  f"got {recorded!r}")
        variance += mc
        sources.append("monte-carlo")
    if not sources:
        variance = (stack.camera.weights * estimated_relative_noise(data, stack.camera.weights)) ** 2
        sources.append("estimated")
    floor = NOISE_FLOOR * np.sqrt((data**2).mean(axis=(1, 2)))
    floored = np.sqrt(variance) <= floor
    if floored.any():
        sources.append("floor")
    sigma = np.maximum(np.sqrt(variance), floor)
    if not (sigma > 0).all():
        raise FocalstackError("noise: a plane is all zero, its noise (and weight) is undefined: is the stack black?")
    return PlaneNoise(sigma, tuple(sources), floored)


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
