r"""The expected refocusing error of a camera design, in closed form (no Monte Carlo).

The scene model is the Gaussian light-field prior of :func:`focalstack.recon.priors.prior`: the
light field is a sum of Lambertian layers at disparities :math:`s_k` spanning the working range,
and at every spatial frequency ``f`` of a periodic ``n_y x n_x`` grid the layer coefficients are
independent, :math:`z_k(f) \sim \mathcal{CN}(0, c_k(f))`. A design (lens, aperture, plane
distances, graphene layers, photon budget, read noise) records, per frequency,

.. math:: y(f) = B(f)\,z(f) + n(f), \qquad B = W A(f) E(f), \qquad n \sim \mathcal{CN}(0, V),

with :math:`E(f)` the layers of :mod:`focalstack.recon.layers` and :math:`A(f)E(f)` the stack they
make through the continuous aperture disc (``aperture="disc"``, a camera's stack and a render's:
each layer blurred by the disc, :func:`~focalstack.recon.layers.disc_transfer`), or through the
light field's open cells (``"cells"``, the exact box kernels of :mod:`focalstack.recon.operators`: a
synthesised stack), and :math:`V = \mathrm{diag}(v_i)\,n_y n_x` (white noise of variance
``v_i`` per reference pixel, unnormalised FFT). The default reconstruction is the posterior mean
with the estimator's prior :math:`C_e = \mathrm{diag}(c^e_k(f))`,
:math:`\hat z = G y`, :math:`G = C_e B^H (B C_e B^H + V)^{-1}`. Its error
:math:`z - \hat z = (I - GB) z - G n` has, for a truth of covariance :math:`C_t`, the covariance

.. math:: \Sigma(f) = (I - GB)\,C_t\,(I - GB)^H + G V G^H

(:math:`= C - C B^H (B C B^H + V)^{-1} B C`, the posterior covariance, when :math:`C_e = C_t = C`).
Refocusing to object depth ``z_p`` is the row :math:`h_p(f) = A_p(f) E(f)` (one virtual plane of
weight 1), so the expected refocusing error of ``DESIGN.md`` section 5 is

.. math:: RE(z_p)^2 \approx \frac{\sum_f h_p \Sigma h_p^H}{\sum_f h_p C_t h_p^H},

the ratio of the expected squared norms (sums over the full spectrum; the norms of many
pixels concentrate, so the expectation of the ratio is this ratio to :math:`O(1/\sqrt{n_y n_x})`).
Only ``N x N`` systems are solved, per frequency: seconds at the seed's sizes.

The prior (:class:`ScenePrior`): layer weights :math:`d_k` from a distribution of the scene's
content over :math:`1/z` (:class:`DepthPrior`; flat over the working range by default, a depth
histogram, or the weights learned from a pilot stack by the prior's empirical Bayes), the
spectrum :math:`P(f) = (|f|^2 + f_0^2)^{-\gamma}` (``f_0 = 1/max(n_y, n_x)``, as in
:func:`~focalstack.recon.priors.spatial_spectrum`), scaled so that the layers' pixel variance is
:math:`(c\,\mu)^2` (``contrast`` ``c``, ``mean_radiance`` ``mu``); the DC term of the truth is the
mean, :math:`|z(0)|^2 = (\mu\,n_y n_x)^2`. The estimator uses :math:`c^e_k = a\,d_k P(f)` at every
frequency, DC included (what ``prior`` does once its empirical Bayes has found the weights), with
the per-layer cap :data:`~focalstack.recon.priors.MAX_SNR` of its solver.

Noise: the detector model of :mod:`focalstack.noise`, :math:`v_i = w_i\mu/P + (R/P)^2` (photon budget
``P``, read noise ``R`` electrons), or given variances (a rendered stack's Monte Carlo noise).

What it leaves out, and so what a measurement adds to it:

* model error: a scene that is not a sum of Lambertian layers at the grid's disparities
  (occlusion edges, non-Lambertian surfaces), the field edges (the model is periodic: it predicts the
  loss of an unbounded field, while the reconstruction extends the stack by its edges and its
  deconvolution carries that guess inwards; measured below, the largest part of the signal term's gap), the resampling of a physical-grid stack (its noise is taken white, times the variance
  factor the resampling leaves where given), and the prior's learned noise scale (its model error);
* the truth's own noise: a rendered ground truth carries Monte Carlo noise, which adds about its
  noise floor in quadrature (``truth_floor_max_re`` of ``focalstack score``; 0.003 at the sizes of
  the checks in ``tests/design``);
* the non-Gaussian scene: the error is the expectation over the Gaussian prior; a given scene is
  one draw, whose RE varies about it (the Monte Carlo test measures that spread). ``truth_layers`` gives the
  model one known scene instead (:func:`layer_spectra`), which takes the prior's statistics out of a comparison:
  on ``disks-far`` at 48 px (``bench/design_gap.py``) the signal part is then still predicted at about half
  the measured one (0.011 / 0.020 on the rule's design, 0.017 / 0.041 on a 10 um-gap optimum). On a stack the
  layers describe exactly but for the field's edges (those layers on black beyond the field) the fit's
  closed form of the stack extended by its edges loses 0.020 / 0.036, and the same fit with the data only on
  the field (:mod:`focalstack.recon.finite_field`, ``prior``'s default solve since) 0.011 / 0.018: the finite
  field, not the scene's statistics, was the largest part of the gap;
* that ``prior`` re-learns its layer weights on every stack: the estimator here is the pilot's.

Measured by ``focalstack study design`` (64 px, 5 x 5 views, 5 planes, 2048-spp stacks at 1000 photons,
pilot prior; ``prior``'s finite-field solve; the gradient search's designs): the rule's stacks within 1.33x
(0.092 / 0.074 room, 0.027 / 0.025 disks-far, 0.051 / 0.038 disks-spread), the optimised designs at 1.34x
(room), 0.94x (disks-far) and 1.12x (disks-spread) of their measured max RE; over the six designs Spearman 0.94,
largest error 34 %.
The study also measures the split of :attr:`ExpectedError.signal_re` and :attr:`ExpectedError.noise_re`
(``prior``'s fit held; the numbers in the README): the detector noise's part is predicted well on those
designs, the signal's part of the disks' optimised designs is not.
Earlier, with the cells' layer model in both the prediction and the reconstruction
(disks, 48 px, 5 x 5 views, prior learned from the rule's 5-plane stack, 9 designs: the rule
at 2 to 7 planes, uniform at 3 and 5, perturbed, clustered): rendered at 2 spp (noise-dominated),
predicted against measured max RE ranks with Spearman 0.98, within 13 % (median ratio 0.97); at
16 spp 0.73 and 24 % (median 0.91), where the reconstruction's model error dominates (the same
stack at 16, 256 and 1024 spp measures 0.048, 0.049, 0.051); analytic stacks of the rendered light
field with photon noise (300 and 3000 photons): 0.92 each, within 21 % and 28 %. The prediction
depends on the pilot's learned layer weights: a pilot whose EM spreads the weights over the range
(a 1000-photon synthetic stack) predicted half the measured error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Sequence

import numpy as np
import scipy.fft as sfft

from focalstack.camera import APERTURES, Camera, Plane, aperture_reach, kernel_reach, shear_of_distance
from focalstack.checks import choice, integer, number
from focalstack.errors import FocalstackError
from focalstack.placement import image_distance
from focalstack.recon.layers import (
    disc_offsets,
    disc_stack,
    disc_transfer_rate,
    layer_disparities,
    layer_factor_rates,
    layer_factors,
)
from focalstack.recon.metrics import sweep_depths
from focalstack.recon.operators import box_kernel, box_kernel_rate
from focalstack.recon.priors import MAX_SNR, capped_prior, spatial_spectrum
from focalstack.recon.regularisation import frequency_multiplicity
from focalstack.recon.resample import axis_transfers, sinc_derivative
from focalstack.threads import thread_count

#: Default spectral exponent (the evidence picks 1.5 on the disks, 2 on the room).
DEFAULT_EXPONENT = 1.5
#: Default rms contrast of the scene's radiance relative to its mean.
DEFAULT_CONTRAST = 0.5
#: Frequencies per block of the evaluation (memory: blocks of ``depths x layers`` complex numbers).
BLOCK = 4096
#: Points of a flat depth prior (linearly binned onto each design's layers).
FLAT_POINTS = 512
#: Tolerance [relative to the range in 1/z] for depths at the ends of the working range.
RANGE_TOLERANCE = 1e-6


# ---------------------------------------------------------------------- the scene's depths
@dataclass(frozen=True)
class DepthPrior:
    r"""How the scene's content is distributed over inverse depth :math:`1/z` [1/m].

    Point masses ``masses`` (summing to 1) at ``inverse_depths``; :meth:`layer_weights` bins
    them linearly onto a design's disparity layers (mass-conserving, so a spike stays a spike).
    """

    inverse_depths: np.ndarray
    masses: np.ndarray
    source: str = "flat"

    def __post_init__(self) -> None:
        t = np.atleast_1d(np.asarray(self.inverse_depths, dtype=float))
        m = np.atleast_1d(np.asarray(self.masses, dtype=float))
        if t.shape != m.shape or t.size == 0:
            raise FocalstackError("depth prior: give one mass per depth, at least one")
        if not (np.isfinite(t).all() and np.isfinite(m).all() and (m >= 0).all() and m.sum() > 0):
            raise FocalstackError("depth prior: depths must be finite and masses non-negative, not all zero")
        object.__setattr__(self, "inverse_depths", t)
        object.__setattr__(self, "masses", m / m.sum())

    @classmethod
    def flat(cls, near: float, far: float, points: int = FLAT_POINTS) -> "DepthPrior":
        """Uniform in :math:`1/z` over ``[near, far]`` (the prior without information)."""
        t = np.linspace(1.0 / far, 1.0 / near, integer("points", points, minimum=2))
        return cls(t, np.ones_like(t), "flat")

    @classmethod
    def from_depths(cls, depths: np.ndarray, *, bins: int = 256, source: str = "depths") -> "DepthPrior":
        """From object distances [m] (a depth map or a list; non-finite entries, the background, dropped)."""
        z = np.asarray(depths, dtype=float).ravel()
        z = z[np.isfinite(z) & (z > 0)]
        if z.size == 0:
            raise FocalstackError("depth prior: no finite positive depth given")
        t = 1.0 / z
        if np.ptp(t) == 0:
            return cls(t[:1], np.ones(1), source)
        counts, edges = np.histogram(t, bins=integer("bins", bins, minimum=1))
        return cls((edges[:-1] + edges[1:]) / 2, counts.astype(float), source)

    @classmethod
    def from_histogram(cls, depths: np.ndarray, weights: np.ndarray, *, source: str = "histogram") -> "DepthPrior":
        """From a histogram: object distances [m] and their (relative) weights."""
        z = np.asarray(depths, dtype=float)
        if not (np.isfinite(z).all() and (z > 0).all()):
            raise FocalstackError("depth prior: histogram depths must be finite and positive [m]")
        return cls(1.0 / z, np.asarray(weights, dtype=float), source)

    @classmethod
    def from_file(cls, path) -> "DepthPrior":
        """From a depth map (``depth.exr`` of ``focalstack render``) or a text file of object distances [m]:
        one column (a list of depths), or two (depth, weight: a histogram); ``,`` or blanks between."""
        from pathlib import Path

        path = Path(path)
        if not path.is_file():
            raise FocalstackError(f"{path}: no such depth file")
        if path.suffix.lower() == ".exr":
            from focalstack.files import read_depth_truth

            return cls.from_depths(read_depth_truth(path).depth, source=str(path))
        try:
            table = np.loadtxt(path, delimiter="," if path.suffix.lower() == ".csv" else None, ndmin=2,
                               comments="#")
        except ValueError as exc:
            raise FocalstackError(f"{path}: not a table of depths [m] (one column) or depths and weights "
                                  f"(two): {exc}") from None
        if table.size == 0 or table.shape[1] not in (1, 2):
            raise FocalstackError(f"{path}: give one column of depths [m] or two (depth, weight), "
                                  f"got {table.shape[1] if table.size else 0}")
        if table.shape[1] == 1:
            return cls.from_depths(table[:, 0], source=str(path))
        return cls.from_histogram(table[:, 0], table[:, 1], source=str(path))

    def check_within(self, near: float, far: float) -> None:
        """Refuse a prior with mass outside the working range ``[near, far]``."""
        lo, hi = 1.0 / far, 1.0 / near
        tol = RANGE_TOLERANCE * (hi - lo)
        outside = (self.masses > 0) & ((self.inverse_depths < lo - tol) | (self.inverse_depths > hi + tol))
        if outside.any():
            z = 1.0 / self.inverse_depths[outside]
            raise FocalstackError(f"the depth prior puts {self.masses[outside].sum():.3g} of its mass at "
                                  f"{z.min():.4g} to {z.max():.4g} m, outside the working range "
                                  f"[{near:.4g}, {far:.4g}] m: widen the range or trim the depths")

    def layer_weights(self, camera: Camera, disparities: np.ndarray) -> np.ndarray:
        """Masses binned linearly onto the layers at ``disparities`` of ``camera`` (sum 1)."""
        weights = layer_shares(camera, disparities, self.inverse_depths) @ self.masses
        return weights / weights.sum()

    def to_dict(self) -> dict:
        return {"source": self.source, "inverse_depths": self.inverse_depths.tolist(), "masses": self.masses.tolist()}


def layer_shares(camera: Camera, disparities: np.ndarray, inverse_depths: np.ndarray) -> np.ndarray:
    """How content at ``inverse_depths`` :math:`1/z` [1/m] (any shape ``S``) splits over the layers at
    ``disparities`` of ``camera``: linearly between the two layers about it (clipped to the end layers), shares
    ``(K, *S)`` summing to 1 over the layers, as the layers interpolate a depth between them."""
    t_layers = inverse_depth_of_disparity(camera, disparities)
    t = np.asarray(inverse_depths, dtype=float)
    shares = np.zeros((t_layers.size, *t.shape))
    if t_layers.size == 1:
        shares[0] = 1.0
        return shares
    order = np.argsort(t_layers)
    grid = t_layers[order]
    t = np.clip(t, grid[0], grid[-1])
    j = np.clip(np.searchsorted(grid, t, side="right") - 1, 0, grid.size - 2)
    frac = (t - grid[j]) / (grid[j + 1] - grid[j])
    for k in range(grid.size - 1):   # into the sorted grid's slots, then back to the layers' own order
        shares[order[k]] += np.where(j == k, 1.0 - frac, 0.0)
        shares[order[k + 1]] += np.where(j == k, frac, 0.0)
    return shares


def inverse_depth_of_disparity(camera: Camera, disparity: np.ndarray) -> np.ndarray:
    r""":math:`1/z` [1/m] of a layer at ``disparity`` (the layers' sign, the opposite of the HCI disparity of
    :func:`focalstack.files.disparity_of_depth`): :math:`1/f - (1 + s\,dx/du)/F_{ref}` (linear in ``s``)."""
    s = np.asarray(disparity, dtype=float)
    return 1.0 / camera.focal_length - (1.0 + s * camera.pixel_pitch / camera.du) / camera.reference_distance


@dataclass(frozen=True)
class ScenePrior:
    """The Gaussian scene model the expected error averages over (module docstring).

    Attributes
    ----------
    depth : DepthPrior or None
        The content's distribution over 1/z; ``None`` is flat over the camera's working range.
    mean_radiance : float
        ``mu``: the scene's mean radiance (sets the photon noise and the DC term).
    contrast : float
        ``c``: rms of the layers' radiance fluctuation over ``mu``.
    spectral_exponent : float
        ``gamma`` of :math:`P(f) = (|f|^2 + f_0^2)^{-\\gamma}`.
    radial_spectrum : (ndarray, ndarray) or None
        A measured spectrum instead of the power law, for the truth: ``(|f|, psd)``, the layers'
        power per pixel (the periodogram over the pixel count) against radial frequency
        [cycles per pixel], interpolated in log-log (constant beyond its ends); the DC stays the mean. ``contrast`` then
        follows from it.
    """

    depth: DepthPrior | None = None
    mean_radiance: float = 1.0
    contrast: float = DEFAULT_CONTRAST
    spectral_exponent: float = DEFAULT_EXPONENT
    notes: dict = field(default_factory=dict, compare=False)
    radial_spectrum: tuple[np.ndarray, np.ndarray] | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        number("mean radiance", self.mean_radiance, low=0)
        number("contrast", self.contrast, low=0)
        number("spectral exponent", self.spectral_exponent, low=0, low_inclusive=True)

    @classmethod
    def from_stack(cls, stack) -> "ScenePrior":
        """Learn the prior from a pilot focal stack: the layer weights, spectral exponent and scale of
        :func:`~focalstack.recon.priors.fit_prior` (empirical Bayes), the mean radiance from the reference plane.

        The learned weights become a :class:`DepthPrior` over 1/z, so other designs (another
        reference plane, other layers) can use them; ``notes`` keep the learned noise scale.
        """
        from focalstack.recon.priors import fit_prior
        from focalstack.recon.reconstruct import problem

        matched, problems, _ = problem(stack)
        prob = problems[0]
        op = prob.operator
        fit = fit_prior(op, prob.data, noise_variance=prob.noise_variance)
        cam = stack.camera
        data = np.asarray(matched.data, dtype=np.float64)
        reference = data[cam.reference_index] if data.ndim == 3 else data[cam.reference_index].mean(axis=-1)
        mean = float(reference.mean()) / float(cam.weights[cam.reference_index])
        if not mean > 0:
            raise FocalstackError("the pilot stack is black: no prior can be learned from it")
        npix = float(np.prod(op.fft_shape))
        mult = frequency_multiplicity(op.fft_shape)
        variance = float((mult * fit.power).sum() - fit.power[0]) * float(fit.weights.sum()) / npix**2
        depth = DepthPrior(inverse_depth_of_disparity(cam, fit.basis.disparities), fit.weights, "pilot stack")
        notes = {"noise_scale": float(fit.notes["noise_scale"]), "model_error": float(fit.notes["model_error"])}
        # The truth's spectrum: the power law the evidence fits overstates the lowest frequencies of a
        # scene on black by 10x (measured on the disks); the posterior mean's own spectrum does not.
        views = fit.lightfield[cam.open_cells]
        m = op.margin
        views = views[:, m:m + cam.resolution[0], m:m + cam.resolution[1]]
        return cls(depth, mean, math.sqrt(variance) / mean, float(fit.notes["spectral_exponent"]), notes,
                   radial_power(views))

    def depth_prior(self, camera: Camera) -> DepthPrior:
        if camera.working_range is None:
            raise FocalstackError("the expected error needs the camera's working range")
        near, far = camera.working_range
        if not math.isfinite(far):
            raise FocalstackError("the expected error needs a finite far end of the working range")
        prior = DepthPrior.flat(near, far) if self.depth is None else self.depth
        prior.check_within(near, far)
        return prior

    def to_dict(self) -> dict:
        return {"depth": None if self.depth is None else self.depth.source, "mean_radiance": self.mean_radiance,
                "contrast": self.contrast, "spectral_exponent": self.spectral_exponent, **self.notes}


#: Radial bins of :func:`radial_power`, up to the corner of the spectrum.
RADIAL_BINS = 32


def radial_power(images: np.ndarray, bins: int = RADIAL_BINS) -> tuple[np.ndarray, np.ndarray]:
    """Mean Hann-windowed periodogram per pixel (``|FFT|^2 / n_pixels``, each image's mean removed) of ``images[..., y, x]``
    in radial bins of frequency [cycles per pixel]: ``(bin centres, power)``, empty bins filled by their
    neighbours; what :attr:`ScenePrior.radial_spectrum` takes."""
    x = np.asarray(images, dtype=float)
    x = x.reshape(-1, *x.shape[-2:])
    ny, nx = x.shape[-2:]
    # A Hann window: the image is not periodic, and its edges would leak power into the lowest frequencies.
    window = np.outer(np.hanning(ny + 2)[1:-1], np.hanning(nx + 2)[1:-1])
    centred = (x - x.mean(axis=(1, 2), keepdims=True)) * window
    power = (np.abs(sfft.fft2(centred)) ** 2).mean(axis=0) / (ny * nx) / float((window**2).mean())
    radius = np.hypot(*np.meshgrid(sfft.fftfreq(ny), sfft.fftfreq(nx), indexing="ij"))
    edges = np.linspace(0.0, math.sqrt(0.5) + 1e-9, bins + 1)
    index = np.clip(np.digitize(radius.ravel(), edges) - 1, 0, bins - 1)
    counts = np.bincount(index, minlength=bins)
    sums = np.bincount(index, weights=power.ravel(), minlength=bins)
    radii = np.bincount(index, weights=radius.ravel(), minlength=bins)
    sums[0] -= power[0, 0]                      # the DC (the removed mean) is not part of the spectrum
    counts[0] -= 1
    filled = counts > 0
    # each bin's power stands at the mean radius of its frequencies (the spectrum is steep at low f)
    return radii[filled] / counts[filled], sums[filled] / counts[filled]


def layer_spectra(camera: Camera, image: np.ndarray, depth: np.ndarray) -> np.ndarray:
    r"""One known scene as disparity layers, :math:`z_k(f)`, what :func:`expected_refocusing_error` takes as
    ``truth_layers``: ``image`` (the central view's radiance, ``n_y x n_x``) split over the layers of ``camera`` by
    its ``depth`` map [m] (:func:`layer_shares`; a pixel with no finite depth, the background, goes to the
    farthest layer; a depth that is not finite and positive, an invalid pixel, too), unnormalised ``rfft2`` per
    layer, ``(K, n_y, n_x // 2 + 1)``. The layers are the central view's: what an occluder hides in that view is
    missing from them, the scene they make is periodic, and a rendered view, already averaged over its aperture
    cell, is averaged again by the layers' light field (the cell's :math:`\\mathrm{sinc}(s_k f)` of
    :mod:`~focalstack.recon.layers`): a scene a little smoother than the truth at large disparities (5-6 % of
    the image of a disk at 2.5-3 px per view step). A comparison made with them compares that scene."""
    image = np.asarray(image, dtype=float)
    depth = np.asarray(depth, dtype=float)
    if image.shape != tuple(camera.resolution) or depth.shape != image.shape:
        raise FocalstackError(f"layer spectra: the image {image.shape} and depth map {depth.shape} must be the "
                              f"camera's {tuple(camera.resolution)} pixels")
    inverse = np.where(np.isfinite(depth) & (depth > 0), 1.0 / np.where(depth > 0, depth, 1.0), 0.0)
    shares = layer_shares(camera, layer_disparities(camera), inverse)
    return sfft.rfft2(shares * image, workers=thread_count())


# ---------------------------------------------------------------------- the per-frequency matrices
def _kernel_spectra(camera: Camera, shears: np.ndarray, reach: int, coords: np.ndarray, freqs: np.ndarray, *,
                    rate: bool = False) -> np.ndarray:
    """DTFT of the box kernels of :func:`~focalstack.recon.operators.box_kernel` (with ``rate``, of their derivatives
    in the shear, :func:`~focalstack.recon.operators.box_kernel_rate`): ``(P, cells, F)``."""
    kernel = box_kernel_rate if rate else box_kernel
    taps = kernel(shears[:, None], coords[None, :], cell_pitch=camera.du, pixel_pitch=camera.pixel_pitch,
                  reach=reach)                                                 # (P, cells, 2r+1)
    n = np.arange(-reach, reach + 1)
    return np.einsum("pcn,nf->pcf", taps, np.exp(-2j * np.pi * n[:, None] * freqs[None, :]), optimize=True)


class LayerMatrices:
    """``M(f) = sum_(q,p) open  w_i/n_open Ky[i,q] Kx[i,p] Ey[q,k] Ex[p,k]`` for rows ``i`` (planes, or refocused
    images) at image ``distances``, row by row of ``f_y``; with ``rates``, also its derivatives in the rows' shears
    and the layers' disparities (:meth:`tangent`)."""

    def __init__(self, camera: Camera, distances: np.ndarray, weights: np.ndarray, disparities: np.ndarray,
                 fy: np.ndarray, fx: np.ndarray, *, rates: bool = False) -> None:
        nv, nu = camera.views
        pc, qc = np.arange(nu) - (nu - 1) / 2, np.arange(nv) - (nv - 1) / 2
        shears = shear_of_distance(camera.reference_distance, distances)
        reach = kernel_reach(shears, aperture_reach(camera), camera.pixel_pitch)
        scale = (np.asarray(weights, dtype=float) / camera.n_open)[:, None, None]
        ky = _kernel_spectra(camera, shears, reach, camera.v_coords, fy) * scale
        kx = _kernel_spectra(camera, shears, reach, camera.u_coords, fx)
        ey, ex = layer_factors(qc, disparities, fy), layer_factors(pc, disparities, fx)
        if rates:
            dky = _kernel_spectra(camera, shears, reach, camera.v_coords, fy, rate=True) * scale
            dkx = _kernel_spectra(camera, shears, reach, camera.u_coords, fx, rate=True)
            dey, dex = layer_factor_rates(qc, disparities, fy), layer_factor_rates(pc, disparities, fx)
        self.rows, self.rates = [], []
        for q in range(nv):
            ps = np.flatnonzero(camera.open_cells[q])
            if ps.size == 0:
                continue
            along_x = np.einsum("ipx,pkx->ikx", kx[:, ps], ex[ps], optimize=True)   # (P, K, Fx)
            self.rows.append((ky[:, q, None, :] * ey[q][None], along_x))             # (P, K, Fy), (P, K, Fx)
            if rates:   # per unit rate of each row's shear, and of each layer's disparity
                self.rates.append((dky[:, q, None, :] * ey[q][None], ky[:, q, None, :] * dey[q][None],
                                   np.einsum("ipx,pkx->ikx", dkx[:, ps], ex[ps], optimize=True),
                                   np.einsum("ipx,pkx->ikx", kx[:, ps], dex[ps], optimize=True)))

    def block(self, y: slice) -> np.ndarray:
        """``(Fy_block, Fx, P, K)``."""
        out = 0
        for along_y, along_x in self.rows:
            out = out + along_y[:, :, y, None] * along_x[:, :, None, :]
        return np.moveaxis(out, (0, 1), (-2, -1))

    def tangent(self, y: slice, shear_rate: np.ndarray, disparity_rate: np.ndarray) -> np.ndarray:
        """The derivative of :meth:`block` when the rows' shears move at ``shear_rate`` ``(P,)`` and the layers'
        disparities at ``disparity_rate`` ``(K,)``: ``(Fy_block, Fx, P, K)`` (the product rule over the four
        factors)."""
        b = np.asarray(shear_rate, dtype=float)[:, None, None]
        s = np.asarray(disparity_rate, dtype=float)[None, :, None]
        out = 0
        for (along_y, along_x), (y_shear, y_layer, x_shear, x_layer) in zip(self.rows, self.rates):
            d_y = (b * y_shear[:, :, y] + s * y_layer[:, :, y])[..., None] * along_x[:, :, None, :]
            d_x = along_y[:, :, y, None] * (b * x_shear + s * x_layer)[:, :, None, :]
            out = out + d_y + d_x
        return np.moveaxis(out, (0, 1), (-2, -1))


class DiscMatrices:
    """The layers through the aperture disc (:func:`~focalstack.recon.layers.disc_stack`, the ``"disc"`` basis of
    :mod:`focalstack.recon.layers`), row by row of ``f_y``; with ``physical``, each plane's resampling blur too;
    with ``rates``, its derivatives (:meth:`tangent`)."""

    def __init__(self, camera: Camera, distances: np.ndarray, weights: np.ndarray, disparities: np.ndarray,
                 fy: np.ndarray, fx: np.ndarray, *, physical: bool = False, rates: bool = False) -> None:
        self.camera, self.distances, self.weights, self.disparities = camera, distances, weights, disparities
        self.radius = np.hypot(fy[:, None], fx[None, :])
        self.offsets = disc_offsets(camera, distances, disparities)                              # (N, K) pixels
        self.transfers = self.axes = None
        self.cached = (None, None, None)
        if physical:    # per axis, (N, F) each, with their derivatives in the magnification for ``rates``
            magnifications = camera.reference_distance / np.asarray(distances, dtype=float)
            ny, nx = camera.resolution
            axes = [axis_transfers(magnifications, n, f, derivative=True) if rates
                    else (axis_transfers(magnifications, n, f), None) for n, f in ((ny, fy), (nx, fx))]
            (ty, _), (tx, _) = axes
            self.transfers = np.moveaxis(ty[:, :, None] * tx[:, None, :], 0, -1)                  # (Fy, Fx, N)
            self.axes = axes if rates else None

    def block(self, y: slice) -> np.ndarray:
        """``(Fy_block, Fx, P, K)``."""
        b = disc_stack(self.camera, self.distances, self.weights, self.disparities, self.radius[y]).astype(complex)
        return b if self.transfers is None else b * self.transfers[y][..., None]

    def tangent(self, y: slice, shear_rate: np.ndarray, disparity_rate: np.ndarray) -> np.ndarray:
        r"""The derivative of :meth:`block` when the planes' shears :math:`b_i` move at ``shear_rate`` ``(N,)`` and the
        layers' disparities at ``disparity_rate`` ``(K,)``: the blur :math:`\rho_{ik} = |s_k - b_i du/dx| D/du`
        moves the disc's transfer, and the magnification :math:`M_i = 1 + b_i` the resampling's."""
        cam = self.camera
        b = np.asarray(shear_rate, dtype=float)
        rho_rate = np.sign(self.offsets) * (np.asarray(disparity_rate, dtype=float)[None, :]
                                            - b[:, None] * cam.du / cam.pixel_pitch) * (cam.aperture_diameter / cam.du)
        if self.cached[0] != (y.start, y.stop):     # the transfers and their slopes: one block, every tangent
            radius, w = self.radius[y][..., None, None], np.asarray(self.weights, dtype=float)[:, None]
            self.cached = ((y.start, y.stop),
                           disc_stack(self.camera, self.distances, self.weights, self.disparities, self.radius[y]),
                           w * disc_transfer_rate(np.abs(self.offsets), radius))
        _, value, slope = self.cached
        rate = slope * rho_rate                                                                   # (Fy_b, Fx, N, K)
        if self.transfers is None:
            return rate.astype(complex)
        (ty, dty), (tx, dtx) = self.axes
        product_rate = dty[:, y, None] * tx[:, None, :] + ty[:, y, None] * dtx[:, None, :]
        transfer_rate = b[None, None, :] * np.moveaxis(product_rate, 0, -1)                       # (Fy_b, Fx, N)
        return (rate * self.transfers[y][..., None] + value * transfer_rate[..., None]).astype(complex)


# ---------------------------------------------------------------------- the result
@dataclass(frozen=True)
class ExpectedError:
    """The expected refocusing error of one design over a depth sweep.

    Attributes
    ----------
    depths : ndarray
        Object distances [m] of the sweep.
    re : ndarray
        Expected refocusing error at each depth.
    max_re, mean_re : float
    distances : ndarray
        The design's plane distances [m].
    noise_variance : ndarray
        Noise variance per plane and reference pixel, in signal units.
    disparities, layer_weights : ndarray
        The layers of the design's prior (weights sum to 1); with ``truth_layers``, each layer's share of that
        scene's power (its DC included).
    error_power, signal_power : ndarray
        Expected squared norms of the refocused error and of the refocused truth at each depth
        (in the unnormalised FFT's units: :math:`n_y n_x` times the sum of squares over the image).
    signal_error_power : ndarray
        The part of ``error_power`` the signal makes, :math:`\\sum_f |h (I - G B)|^2 c^t`: what the estimator
        loses of the truth (blur, the layers the data do not separate) on noise-free data; with ``truth_layers``,
        that scene's own loss :math:`\\sum_f |h (I - G B) z|^2`.
    noise_error_power : ndarray, shape (depths, N)
        The part each plane's noise makes, :math:`\\sum_f |h G_i|^2` (the reconstruction applied to that plane's
        noise alone); ``error_power`` is ``signal_error_power`` plus their sum over the planes.
    re_jacobian : ndarray, shape (depths, N), or None
        :math:`\\partial RE(z_p) / \\partial F_i` [1/m]: how each depth's expected error moves with each plane's
        distance (``jacobian=True`` of :func:`expected_refocusing_error`), else ``None``.
    """

    depths: np.ndarray
    re: np.ndarray
    max_re: float
    mean_re: float
    distances: np.ndarray
    noise_variance: np.ndarray
    disparities: np.ndarray
    layer_weights: np.ndarray
    error_power: np.ndarray
    signal_power: np.ndarray
    signal_error_power: np.ndarray
    noise_error_power: np.ndarray
    re_jacobian: np.ndarray | None = None

    @property
    def signal_re(self) -> np.ndarray:
        """The refocusing error of the reconstruction of noise-free data, at each depth."""
        return np.sqrt(self.signal_error_power / self.signal_power)

    @property
    def noise_re(self) -> np.ndarray:
        """The refocusing error the noise alone makes, at each depth (``re`` is it and :attr:`signal_re` in
        quadrature)."""
        return self.noise_re_of(np.ones(self.noise_error_power.shape[1]))

    def noise_re_of(self, share: np.ndarray) -> np.ndarray:
        """The refocusing error, at each depth, of the part ``share[i]`` (0 to 1) of each plane's noise variance:
        the reconstruction is linear, so each plane's part scales with its variance (a stack's detector noise
        apart from its Monte Carlo noise, for example)."""
        return np.sqrt(self.noise_error_power @ np.asarray(share, dtype=float) / self.signal_power)

    def to_dict(self) -> dict:
        return {"depths": self.depths.tolist(), "re": self.re.tolist(), "max_re": self.max_re,
                "mean_re": self.mean_re, "signal_re": self.signal_re.tolist(), "noise_re": self.noise_re.tolist(),
                "distances": self.distances.tolist(), "noise_variance": self.noise_variance.tolist(),
                **({} if self.re_jacobian is None else {"re_jacobian_per_m": self.re_jacobian.tolist()})}


# ---------------------------------------------------------------------- designs and noise
def design_camera(camera: Camera, distances: Sequence[float], *, layers: int | Sequence[int] = 1,
                  quantum_efficiency: float | None = None) -> Camera:
    """``camera`` with planes at ``distances`` [m] (ascending): graphene planes of ``layers`` sheets, the last
    opaque (the reference plane), keeping the lens, grid and working range."""
    d = np.asarray(distances, dtype=float)
    counts = np.broadcast_to(np.asarray(layers), (d.size,))
    qe = camera.planes[-1].absorption if quantum_efficiency is None else quantum_efficiency
    planes = [Plane.graphene(float(x), int(k)) for x, k in zip(d[:-1], counts[:-1])] + [Plane.opaque(float(d[-1]), qe)]
    return replace(camera, planes=tuple(planes), reference_distance=None)


def detector_variance(camera: Camera, photons: float, read_noise: float = 0.0, mean_radiance: float = 1.0) -> np.ndarray:
    r"""Noise variance per pixel of each plane, :math:`w_i\mu/P + (R/P)^2` (:mod:`focalstack.noise`)."""
    p = number("photons", photons, low=0)
    r = number("read noise", read_noise, low=0, low_inclusive=True)
    return camera.weights * mean_radiance / p + (r / p) ** 2


#: Aliases summed in the spectrum of resampled noise.
ALIASES = 4


def resampled_noise_shape(magnification: float, freqs: np.ndarray) -> np.ndarray:
    r"""Spectrum of unit white noise of a physical-grid plane after box resampling to the reference grid, per axis.

    A physical pixel spans ``M`` reference pixels, so the noise is piecewise constant on cells of
    ``M`` pixels (at a phase that drifts over the field) and then averaged over each reference pixel:

    .. math:: \Phi_M(f) = M \sum_k \mathrm{sinc}^2(M (f + k))\,\mathrm{sinc}^2(f + k),

    ``M`` times white at low frequencies (fewer, larger noise samples) and below it near Nyquist; its mean
    over ``f`` is close to the variance factor the resampling records. ``M = 1`` (the reference plane,
    not resampled) is white.
    """
    f = np.asarray(freqs, dtype=float)
    if abs(magnification - 1.0) < 1e-12:
        return np.ones_like(f)
    k = np.arange(-ALIASES, ALIASES + 1)[:, None]
    return magnification * (np.sinc(magnification * (f + k)) ** 2 * np.sinc(f + k) ** 2).sum(axis=0)


def resampled_noise_shape_rate(magnification: float, freqs: np.ndarray) -> np.ndarray:
    r""":math:`\partial \Phi_M / \partial M` of :func:`resampled_noise_shape`:
    :math:`\sum_k [\mathrm{sinc}^2(M g) + 2 M g\,\mathrm{sinc}(M g)\,\mathrm{sinc}'(M g)]\,\mathrm{sinc}^2(g)`,
    ``g = f + k``; 0 at ``M = 1`` (the reference plane, whose magnification does not change)."""
    f = np.asarray(freqs, dtype=float)
    if abs(magnification - 1.0) < 1e-12:
        return np.zeros_like(f)
    g = f + np.arange(-ALIASES, ALIASES + 1)[:, None]
    mg = magnification * g
    return ((np.sinc(mg) ** 2 + 2 * mg * np.sinc(mg) * sinc_derivative(mg)) * np.sinc(g) ** 2).sum(axis=0)


def _grid(camera: Camera, grid: Sequence[int] | None) -> tuple[int, int]:
    if grid is None:
        return tuple(int(n) for n in camera.resolution)
    g = tuple(int(n) for n in grid)
    if len(g) != 2 or min(g) < 2:
        raise FocalstackError(f"the frequency grid must be two sizes of at least 2, got {list(grid)}")
    return g


def expected_error_of_stack(stack, scene: ScenePrior | None = None, *, depths: Sequence[float] | None = None,
                            estimator: ScenePrior | None = None,
                            truth_layers: np.ndarray | None = None) -> ExpectedError:
    """:func:`expected_refocusing_error` of ``stack``'s reconstruction as the stack is: its camera, the noise it
    records or shows (:func:`~focalstack.recon.weighting.plane_noise`), its pixel grid and its aperture model."""
    from focalstack.recon.weighting import plane_noise

    return expected_refocusing_error(stack.camera, scene, noise_variance=plane_noise(stack).sigma ** 2, depths=depths,
                                     estimator=estimator, pixel_grid=stack.grid, aperture=stack.aperture,
                                     truth_layers=truth_layers)


def expected_refocusing_error(camera: Camera, scene: ScenePrior | None = None, *,
                              noise_variance: Sequence[float] | np.ndarray | None = None,
                              photons: float | None = None, read_noise: float = 0.0,
                              depths: Sequence[float] | None = None, grid: Sequence[int] | None = None,
                              estimator: ScenePrior | None = None, pixel_grid: str = "physical",
                              aperture: str = "disc", truth_layers: np.ndarray | None = None,
                              jacobian: bool = False) -> ExpectedError:
    """Expected refocusing error of the posterior-mean reconstruction of ``camera``'s stack (module docstring).

    Parameters
    ----------
    camera : Camera
        The design: lens, aperture, planes (the last the reference plane), view grid, working range.
    scene : ScenePrior or None
        The truth's statistics; default flat over the working range.
    noise_variance : array of N floats or None, keyword-only
        Noise variance per plane and reference pixel [signal units]; or give ``photons``.
    photons, read_noise : float, keyword-only
        Photon budget and read noise [electrons] of :func:`detector_variance`.
    depths : sequence of float or None, keyword-only
        Object distances [m] of the sweep; default :func:`focalstack.recon.metrics.sweep_depths` (evenly over the working range).
    grid : (int, int) or None, keyword-only
        Periodic frequency grid; default the camera's resolution.
    estimator : ScenePrior or None, keyword-only
        The prior the reconstruction uses; default the truth's (what empirical Bayes learns), with the
        power-law spectrum where the truth's is measured (``prior`` fits only a power law).
    pixel_grid : {"physical", "matched"}, keyword-only
        ``"physical"`` (the instrument, and a rendered stack): every plane has the reference plane's
        pixel pitch, the noise variances are per physical pixel and the planes are resampled to the
        reference grid before the solve, which blurs them (:func:`~focalstack.recon.resample.plane_transfers`,
        in the disc's basis, as the reconstruction's) and colours their noise (:func:`resampled_noise_shape`);
        ``"matched"``: white noise per reference pixel.
    aperture : {"disc", "cells"}, keyword-only
        How the stack integrates the aperture (:attr:`focalstack.files.FocalStack.aperture`): ``"disc"``
        (a camera, and ``focalstack render``) or ``"cells"`` (a stack synthesised from a light field).
        The refocused images are the light field's cells' either way (the refocusing error's definition).
    truth_layers : ndarray or None, keyword-only
        One known scene's layers :math:`z_k(f)`, complex ``(K, n_y, n_x // 2 + 1)`` on the camera's grid
        (:func:`layer_spectra`), in place of draws of the prior: the signal term is then that scene's own loss,
        :math:`\\sum_f |h (I - G B) z|^2` (exact for a scene the layers describe; ``scene`` then sets only the
        estimator's default and the noise's mean radiance). What is left between it and a measurement is not the
        prior's statistics.
    jacobian : bool, keyword-only
        Also :attr:`ExpectedError.re_jacobian`, the derivative of every depth's error in every plane's distance, in
        closed form (forward mode, one tangent per plane; :class:`PosteriorTangents`): it moves the plane's row of
        ``B`` and its noise's colour and, for the reference plane, the whole grid (every plane's blur and
        magnification, the layers' disparities, the refocused rows). Exact while the design keeps its number of
        layers (which steps with ``F_ref``) and no swept depth is focused on the reference plane (a kink).
    """
    scene = ScenePrior() if scene is None else scene
    estimator = replace(scene, radial_spectrum=None) if estimator is None else estimator
    depth_prior = scene.depth_prior(camera)
    if depths is None:
        depths = sweep_depths(camera)
    depths = np.atleast_1d(np.asarray(depths, dtype=float))
    if not (np.isfinite(depths).all() and (depths > camera.focal_length).all()):
        raise FocalstackError("sweep depths must be finite object distances beyond the focal length [m]")
    n = camera.n_planes
    shot_variance = np.zeros(n)   # the part of the noise that moves with the planes' weights
    if noise_variance is None:
        if photons is None:
            raise FocalstackError("the expected error needs the noise: a photon budget or the noise variances")
        noise_variance = detector_variance(camera, photons, read_noise, scene.mean_radiance)
        shot_variance = camera.weights * scene.mean_radiance / photons
    v = np.broadcast_to(np.asarray(noise_variance, dtype=float), (n,)).copy()
    if not (np.isfinite(v).all() and (v > 0).all()):
        raise FocalstackError(f"noise variances must be {n} positive numbers (zero noise: use a tiny one), got "
                              f"{v.tolist()}")
    disparities = layer_disparities(camera)
    d_true = depth_prior.layer_weights(camera, disparities)
    d_est = estimator.depth_prior(camera).layer_weights(camera, disparities)
    ny, nx = _grid(camera, grid)
    npix = float(ny * nx)
    fy, fx = sfft.fftfreq(ny), sfft.rfftfreq(nx)
    mult = frequency_multiplicity((ny, nx)).reshape(ny, fx.size)
    if truth_layers is not None:
        truth_layers = np.asarray(truth_layers, dtype=complex)
        if truth_layers.shape != (disparities.size, ny, fx.size) or not np.isfinite(truth_layers).all():
            raise FocalstackError(f"the truth's layers must be {disparities.size} layers x {ny} x {fx.size} finite "
                                  f"spectra (layer_spectra on the camera's grid), got shape {truth_layers.shape}")
        d_true = np.einsum("kyx,yx->k", np.abs(truth_layers) ** 2, mult)
        if not d_true.sum() > 0:
            raise FocalstackError("the truth's layers are black: the refocusing error is undefined")
        d_true = d_true / d_true.sum()

    def spectrum(prior: ScenePrior) -> tuple[np.ndarray, float]:
        if prior.radial_spectrum is not None:
            radius, psd = (np.asarray(a, dtype=float) for a in prior.radial_spectrum)
            log_psd = np.log(np.maximum(psd, 1e-300))   # log-log: a power law stays a power law
            r = np.hypot(fy[:, None], fx[None, :])
            return np.exp(np.interp(np.log(np.maximum(r, 1e-300)), np.log(radius), log_psd)) * npix, 1.0
        shape = spatial_spectrum((ny, nx), prior.spectral_exponent)
        nonzero = float((mult * shape).sum() - shape[0, 0])
        scale = (prior.contrast * prior.mean_radiance) ** 2 * npix**2 / nonzero
        return shape, scale

    shape_t, scale_t = spectrum(scene)
    shape_e, scale_e = spectrum(estimator)
    if pixel_grid not in ("physical", "matched"):
        raise FocalstackError(f"pixel grid must be 'physical' or 'matched', got {pixel_grid!r}")
    if choice("aperture", aperture, APERTURES) == "disc":  # as the reconstruction's basis (recon/layers.py)
        stack = DiscMatrices(camera, camera.plane_distances, camera.weights, disparities, fy, fx,
                             physical=pixel_grid == "physical", rates=jacobian)
    else:
        stack = LayerMatrices(camera, camera.plane_distances, camera.weights, disparities, fy, fx, rates=jacobian)
    depth_images = image_distance(camera.focal_length, depths)
    refocus = LayerMatrices(camera, depth_images, np.ones(depths.size), disparities, fy, fx, rates=jacobian)
    if pixel_grid == "physical":
        shape_y = np.array([resampled_noise_shape(m, fy) for m in camera.magnifications])   # (N, Fy)
        shape_x = np.array([resampled_noise_shape(m, fx) for m in camera.magnifications])   # (N, Fx)
    else:
        shape_y, shape_x = np.ones((n, fy.size)), np.ones((n, fx.size))
    if jacobian:   # the noise colour's derivatives in the magnifications (none on the matched grid)
        rate_y, rate_x = np.zeros_like(shape_y), np.zeros_like(shape_x)
        if pixel_grid == "physical":
            rate_y = np.array([resampled_noise_shape_rate(m, fy) for m in camera.magnifications])
            rate_x = np.array([resampled_noise_shape_rate(m, fx) for m in camera.magnifications])
    rates = parameter_rates(camera, disparities, depth_images) if jacobian else []
    error_rate, power_rate = np.zeros((depths.size, n)), np.zeros((depths.size, n))
    signal_err = np.zeros(depths.size)
    noise_err = np.zeros((depths.size, n))
    power = np.zeros(depths.size)
    rows = max(1, BLOCK // fx.size)
    for start in range(0, ny, rows):
        y = slice(start, min(ny, start + rows))
        colour = (shape_y[:, y, None] * shape_x[:, None, :]).reshape(n, -1).T          # (F, N)
        noise = v * npix * colour
        b = stack.block(y).reshape(-1, n, disparities.size) / np.sqrt(noise)[..., None]  # whitened B: (F, N, K)
        h = refocus.block(y).reshape(-1, depths.size, disparities.size)          # (F, D, K)
        if truth_layers is None:
            ct = (shape_t[y].reshape(-1, 1) * scale_t) * d_true                   # (F, K)
            if start == 0:
                ct[0] = (scene.mean_radiance * npix) ** 2 * d_true                # the DC: the mean
        ce_uncapped = (shape_e[y].reshape(-1, 1) * scale_e) * d_est
        ce = capped_prior(b, ce_uncapped)                                        # as the solver caps it
        m = mult[y].reshape(-1)
        bc = b * ce[:, None, :]
        cy = np.einsum("fik,fjk->fij", bc, b.conj())
        cy[:, np.arange(n), np.arange(n)] += 1.0
        q = np.einsum("fdk,fik->fdi", h * ce[:, None, :], b.conj())              # h C_e B^H: (F, D, N)
        hg = np.linalg.solve(cy.conj().transpose(0, 2, 1), q.conj().transpose(0, 2, 1)).conj().transpose(0, 2, 1)
        residual = h - np.einsum("fdi,fik->fdk", hg, b)                           # h (I - G B)
        if truth_layers is None:   # independent layers: the expectation over the prior
            signal_err += m @ np.einsum("fdk,fk->fd", np.abs(residual) ** 2, ct)
            power += m @ np.einsum("fdk,fk->fd", np.abs(h) ** 2, ct)
        else:                      # one scene: its layers' cross terms too
            zt = truth_layers[:, y].reshape(disparities.size, -1).T                # (F, K)
            signal_err += m @ np.abs(np.einsum("fdk,fk->fd", residual, zt)) ** 2
            power += m @ np.abs(np.einsum("fdk,fk->fd", h, zt)) ** 2
        noise_err += np.einsum("f,fdi->di", m, np.abs(hg) ** 2)   # whitened: each plane's noise is unit per frequency
        if rates:
            tangents = PosteriorTangents(b, h, ce, ce_uncapped, hg, residual, cy,
                                         ct if truth_layers is None else None, zt if truth_layers is not None else None)
        for j, rate in enumerate(rates):
            shape_rate = rate.plane_shears[:, None, None] * (rate_y[:, y, None] * shape_x[:, None, :]
                                                       + shape_y[:, y, None] * rate_x[:, None, :])
            noise_rate = npix * (shot_variance * rate.weights * colour + v * shape_rate.reshape(n, -1).T)  # (F, N)
            db = stack.tangent(y, rate.plane_shears, rate.disparities).reshape(b.shape) / np.sqrt(noise)[..., None] \
                + b * (rate.weights - noise_rate / (2 * noise))[..., None]
            dh = refocus.tangent(y, rate.depth_shears, rate.disparities).reshape(h.shape) if rate.moves_grid else None
            error_part, power_part = tangents.along(db, dh)
            error_rate[:, j] += m @ error_part
            power_rate[:, j] += m @ power_part
    err = signal_err + noise_err.sum(axis=1)
    re = np.sqrt(err / power)
    jac = re[:, None] / 2 * (error_rate / err[:, None] - power_rate / power[:, None]) if jacobian else None
    return ExpectedError(depths, re, float(re.max()), float(re.mean()), camera.plane_distances, v,
                         disparities, d_true, err, power, signal_err, noise_err, jac)


@dataclass(frozen=True)
class ParameterRate:
    """How the model's geometry moves with one plane's distance ``F_j``.

    Attributes
    ----------
    plane_shears : ndarray, shape (N,)
        :math:`\\partial b_i / \\partial F_j` [1/m] of the planes' shears :math:`b_i = F_{ref}/F_i - 1`, also the
        rates of their magnifications :math:`M_i = 1 + b_i`.
    weights : ndarray, shape (N,)
        :math:`\\partial \\log w_i / \\partial F_j` [1/m] of the detection weights (:math:`w_i \\propto M_i^2`,
        :attr:`~focalstack.camera.Camera.weights`).
    disparities : ndarray, shape (K,)
        :math:`\\partial s_k / \\partial F_j` [pixels per view step per m] of the layers' disparities.
    depth_shears : ndarray, shape (D,)
        :math:`\\partial b_p / \\partial F_j` [1/m] of the refocused depths' shears.
    moves_grid : bool
        Whether ``F_j`` is the reference plane's (then every entry above moves).
    """

    plane_shears: np.ndarray
    weights: np.ndarray
    disparities: np.ndarray
    depth_shears: np.ndarray
    moves_grid: bool


def parameter_rates(camera: Camera, disparities: np.ndarray, depth_images: np.ndarray) -> list[ParameterRate]:
    r"""One :class:`ParameterRate` per plane. Moving plane ``j`` changes its own shear,
    :math:`\partial b_j/\partial F_j = -F_{ref}/F_j^2`; moving the reference plane also changes every shear by
    :math:`1/F_i` (its own stays 0) and every layer's disparity: the layers stay at their inverse depths (they span
    the working range), so :math:`s_k = (F_{ref}/F_k - 1)\,du/dx` moves at :math:`(s_k + du/dx)/F_{ref}`."""
    distances = camera.plane_distances
    f_ref, per_step = camera.reference_distance, camera.du / camera.pixel_pitch
    out = []
    for j in range(distances.size):
        moves_grid = j == camera.reference_index
        plane = (1.0 / distances if moves_grid else np.zeros_like(distances))
        plane[j] -= f_ref / distances[j] ** 2
        out.append(ParameterRate(plane, 2 * plane / camera.magnifications,
                                 (disparities + per_step) / f_ref * moves_grid, (1.0 / depth_images) * moves_grid,
                                 moves_grid))
    return out


class PosteriorTangents:
    r"""Per frequency, the derivatives of the refocused error power and of the refocused truth's power at each depth
    along a tangent of the whitened stack ``b`` ``(F, N, K)`` and of the refocusing rows ``h`` ``(F, D, K)``
    (:meth:`along`); built once per block of frequencies from the evaluation's own products.

    With :math:`C_y = B C_e B^H + I`, :math:`hG = h C_e B^H C_y^{-1}` and :math:`r = h - hG\,B`:

    .. math:: \dot C_y = \dot B C_e B^H + B \dot C_e B^H + B C_e \dot B^H, \quad
              \dot{(hG)} = (\dot h C_e B^H + h \dot C_e B^H + h C_e \dot B^H - hG\,\dot C_y)\,C_y^{-1}, \quad
              \dot r = \dot h - \dot{(hG)}\,B - hG\,\dot B;

    the error :math:`\sum_k |r_k|^2 c^t_k + \sum_i |hG_i|^2` moves at
    :math:`2\,\mathrm{Re}(\sum_k \bar r_k \dot r_k c^t_k + \sum_i \overline{hG_i}\,\dot{(hG)}_i)` (one scene ``zt``:
    :math:`2\,\mathrm{Re}(\overline{r z}\,\dot r z)`), the truth's power at
    :math:`2\,\mathrm{Re}\sum_k \bar h_k \dot h_k c^t_k`.
    :math:`\dot C_e` is the cap's (:func:`~focalstack.recon.priors.capped_prior`): a capped layer's variance is
    ``MAX_SNR`` over its gain :math:`\sum_i |B_{ik}|^2`, which moves with ``B``.
    """

    def __init__(self, b: np.ndarray, h: np.ndarray, ce: np.ndarray, ce_uncapped: np.ndarray, hg: np.ndarray,
                 residual: np.ndarray, cy: np.ndarray, ct: np.ndarray | None = None,
                 zt: np.ndarray | None = None) -> None:
        """``b`` ``(F, N, K)`` the whitened stack, ``h`` ``(F, D, K)`` the refocusing rows, ``ce`` and ``ce_uncapped``
        ``(F, K)`` the estimator's layer variances after and before the cap, ``hg`` ``(F, D, N)``, ``residual``
        ``(F, D, K)`` and ``cy`` ``(F, N, N)`` the evaluation's :math:`hG`, :math:`r` and :math:`C_y`; the truth as
        its layer variances ``ct`` ``(F, K)`` or one scene's layers ``zt`` ``(F, K)``."""
        self.b, self.h, self.ce, self.hg, self.residual, self.ct, self.zt = b, h, ce, hg, residual, ct, zt
        self.b_h = b.conj().transpose(0, 2, 1)                                    # (F, K, N)
        self.gain = np.einsum("fik,fik->fk", b, b.conj()).real
        self.capped = ce < ce_uncapped
        self.cy_inverse = np.linalg.inv(cy)
        self.h_ce = h * ce[:, None, :]
        if zt is not None:
            self.rz, self.hz = np.einsum("fdk,fk->fd", residual, zt), np.einsum("fdk,fk->fd", h, zt)

    def along(self, db: np.ndarray, dh: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(error rate, power rate)``, ``(F, D)`` each, along ``db`` (and ``dh``; ``None``: the rows do not move)."""
        b, h, ce, hg = self.b, self.h, self.ce, self.hg
        gain_rate = 2 * np.einsum("fik,fik->fk", b.conj(), db).real
        dce = np.where(self.capped, -MAX_SNR * gain_rate / np.maximum(self.gain, 1e-300) ** 2, 0.0)
        db_h = db.conj().transpose(0, 2, 1)
        dcy = (db * ce[:, None, :] + b * dce[:, None, :]) @ self.b_h + (b * ce[:, None, :]) @ db_h
        dq = self.h_ce @ db_h + (h * dce[:, None, :]) @ self.b_h
        if dh is not None:
            dq += (dh * ce[:, None, :]) @ self.b_h
        dhg = (dq - hg @ dcy) @ self.cy_inverse
        dr = -(dhg @ b) - hg @ db
        if dh is not None:
            dr += dh
        noise_rate = 2 * (hg.conj() * dhg).real.sum(axis=-1)
        if self.zt is None:
            error = 2 * (self.residual.conj() * dr).real @ self.ct[..., None]
            power = np.zeros_like(error) if dh is None else 2 * (h.conj() * dh).real @ self.ct[..., None]
            return error[..., 0] + noise_rate, power[..., 0]
        zt = self.zt[..., None]
        error = 2 * (self.rz.conj() * (dr @ zt)[..., 0]).real + noise_rate
        power = np.zeros_like(error) if dh is None else 2 * (self.hz.conj() * (dh @ zt)[..., 0]).real
        return error, power
