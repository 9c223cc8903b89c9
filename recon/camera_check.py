r"""Does a focal stack fit the camera its header states? The aperture check of ``focalstack recon``.

Why the aperture can be read from the data
------------------------------------------
A Lambertian layer at disparity ``s`` (pixels per view step) reaches plane ``i`` blurred
by the aperture scaled to a disc of diameter

.. math:: \rho_i(s) = |s - \kappa\,\sigma_i|\;\frac{D}{du}\ \text{pixels},
          \qquad \sigma_i = b_i\,\frac{du}{dx},

where :math:`\sigma_i` is the plane's own disparity for the stated camera and
:math:`\kappa` the ratio of the true aperture diameter to the stated one (the view grid
scales with it, so ``D / du`` stays). One depth is sharp on at most one plane and the
others see blurs that grow *linearly* with the distance of their :math:`\sigma_i`; the
slope is :math:`\kappa`. No other depth imitates it on every plane at once, so a stack with
structure at any depth tells :math:`\kappa` -- unless every blur is a pixel or two (a small
aperture, a shallow stack), where pixel-scale model errors (Monte Carlo noise, the
resampling of a physical grid, the shape of the aperture) can fake it.

The statistic: the evidence of the dimensionality-gap prior, boundary included
-------------------------------------------------------------------------------
The model is the prior of :mod:`focalstack.recon.priors`: layer ``k`` at disparity
:math:`s_k` carries a stationary Gaussian texture of spectrum :math:`P(f)\,d_k`, so the
stack is a stationary Gaussian field of ``N`` planes whose cross-spectrum at spatial
frequency ``f`` is

.. math:: K(f) = \sum_k P(f)\,d_k\,\beta_k(f)\beta_k(f)^H + s V,

:math:`\beta_k(f)` the layer's transfer to the ``N`` planes (the column ``B(f)[:, k]`` of
:class:`~focalstack.recon.layers.LayerBasis` for a stack of the light field's own aperture
cells; the disc's :math:`2 J_1(\pi\rho f)/(\pi\rho f)` times the pixel box for a stack
rendered through the continuous disc), ``V`` the stated noise and ``s`` a learned noise
scale (model error). The check compares :math:`-2\log p(y \mid \kappa)` (in nats, the
deviance; maximised over ``d`` and ``s`` by expectation-maximisation) over a ladder of
:math:`\kappa`.

The blur reaches up to a quarter of the field of view (the demo's front plane: 42 px of 151),
so the border cannot be treated as periodic: an edge- or mirror-extended stack (what the
solvers use) or a tapered one pulled the best :math:`\kappa` by 10 to 45 % on the disks
(measured). The stack is instead the ``n x n`` interior ``O`` of a periodic field on an FFT
grid ``P x P`` with a ring ``M`` as wide as the widest blur, and

.. math:: -\log p(y_O) = \log\det K_{OO} + y_O^T K_{OO}^{-1} y_O
          = \underbrace{\log\det K + \log\det (K^{-1})_{MM}}_{\approx\ (n^2/P^2)\sum_f \log\det K(f)}
          \;+\; \min_{y_M}\, y^T K^{-1} y ,

the quadratic form exact (the ring values that make the field likeliest, by conjugate
gradients preconditioned with ``K``) and the determinant by Szegő's limit (the interior's
share of the circulant's). On stacks synthesised with the operator itself this recovers
the true aperture to 1 to 2 % (measured below), against 10 to 45 % for the periodic forms.

What it costs
-------------
The stack is binned by ``r`` (the largest factor leaving :data:`MIN_BINNED_SIZE` pixels and
:data:`MIN_BINNED_BLUR` pixels of blur) and its centre cropped to :data:`MAX_BINNED_SIZE`
pixels; the ladder starts at the stated aperture and its two neighbours a factor
:data:`FACTOR_STEP` away and climbs only while the evidence keeps rising. The numbers of
:data:`MIN_FACTOR_CHANGE`, :data:`MIN_EVIDENCE` and :data:`MIN_BLUR_CHANGE` are in their comments.

Plane distances: a common scale of every ``F_i`` changes no shear :math:`b_i = F_{ref}/F_i - 1`
(nor a physical grid's magnification), so no stack can reveal it; a common scale of the
shears (the planes' spacing about the reference plane) is the same as :math:`\kappa` and is
caught as such, which the message says.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.fft as sfft

from focalstack.camera import Camera, required_margin
from focalstack.errors import FocalstackError
from focalstack.files import FocalStack
from focalstack.recon.layers import LayerBasis, disc_stack, layer_disparities, plane_disparities
from focalstack.recon.operators import FocalStackOperator
from focalstack.recon.priors import spatial_spectrum
from focalstack.recon.regularisation import frequency_multiplicity
from focalstack.recon.resample import plane_transfers, to_reference_grid
from focalstack.recon.weighting import data_weights, plane_noise

#: Ratio between neighbouring rungs of the ladder of aperture factors (the best factor is then
#: interpolated by a parabola in ``ln kappa`` through the best rung and its neighbours).
FACTOR_STEP = 1.1
#: The ladder's ends: factors of the stated aperture diameter the check can report.
FACTOR_RANGE = (0.6, 1.6)
#: Binning keeps at least this many pixels per side ...
MIN_BINNED_SIZE = 36
#: ... and at least this largest defocus blur [binned pixels]; the binned stack's centre is
#: cropped to at most :data:`MAX_BINNED_SIZE` pixels per side.
MIN_BINNED_BLUR = 8.0
MAX_BINNED_SIZE = 64
#: Difference of neighbouring layers' blur on the aperture edge [binned pixels]; at most 16 intervals
#: span the range.
LAYER_SPACING = 1.0
#: Expectation-maximisation steps at the stated aperture and at every other rung (warm-started
#: from its neighbour's weights).
FIRST_ITERATIONS, RUNG_ITERATIONS = 10, 5
#: Largest factor one EM step changes a layer weight or the noise scale by, and the smallest layer weight
#: relative to the largest.
MAX_WEIGHT_STEP, WEIGHT_FLOOR = 10.0, 1e-8
#: Conjugate-gradient steps at most per ring imputation between EM steps and for the final deviance,
#: and the fall of the deviance [nats] below which they stop.
RING_ITERATIONS, RING_TOLERANCE = 40, 0.5
#: Exponent of the spatial spectrum :math:`P(f)` (:func:`~focalstack.recon.priors.spatial_spectrum`).
SPECTRAL_EXPONENT = 1.5
#: Largest signal-to-noise ratio (power) one layer gets at one frequency: keeps ``K(f)`` invertible
#: to float64 precision on a noise-free stack (as :data:`focalstack.recon.priors.MAX_SNR`, with headroom).
MAX_SNR = 1e10
#: The fits start from a noise of at least this share of each plane's rms and learn it down to the stated
#: noise (the noise scale's floor): coarse to fine, as deterministic annealing. From the stated noise of a
#: noise-free stack, EM from uniform layer weights stalled up to 10^4 nats above the optimum in the wrong
#: depths (measured on textured planes, 48 px): 1 % still failed one depth in three, 3 % none.
INITIAL_NOISE = 3e-2
#: The stack's structure must exceed its stated noise by this factor in variance (a constant or
#: black stack carries no information on the aperture: the check says nothing).
MIN_STRUCTURE = 4.0

#: The decision rule: warn when the best factor is at least this far from 1 (ratio) ...
MIN_FACTOR_CHANGE = 1.1
#: ... the evidence for it over the stated aperture, divided by the learned noise scale (a quasi-likelihood:
#: model error inflates the deviance by it), is at least this many nats ...
MIN_EVIDENCE = 100.0
#: ... and the largest defocus blur of the working range changes by at least this many pixels of the
#: stack (below, pixel-scale model errors imitate an aperture change).
MIN_BLUR_CHANGE = 1.5


@dataclass
class CameraCheck:
    """The result of :func:`check_camera`.

    Attributes
    ----------
    checked : bool
        Whether the data could be compared at all (``reason`` says why not).
    factor : float or None
        The aperture diameter that fits the stack best, as a multiple of the stated one.
    evidence : float or None
        :math:`-2 \\log` of the likelihood ratio of the stated aperture against ``factor``'s [nats]
        (0 when the stated one fits best).
    noise_scale : float or None
        Learned noise at ``factor`` over the larger of the stated noise and :data:`INITIAL_NOISE` of each
        plane's rms (at most 1: the model explains the data to that level).
    blur_change : float or None
        Change of the largest defocus blur of the working range at ``factor`` [pixels of the stack].
    message : str or None
        One line when the stated aperture is contradicted (``warned``), else ``None``.
    profile : dict
        Rung factor -> evidence against it relative to the best rung [nats].
    settings : dict
        Binning, size, layers, aperture model, seconds.
    """

    checked: bool
    reason: str | None = None
    factor: float | None = None
    evidence: float | None = None
    noise_scale: float | None = None
    blur_change: float | None = None
    message: str | None = None
    profile: dict[str, float] = field(default_factory=dict)
    settings: dict[str, Any] = field(default_factory=dict)

    @property
    def warned(self) -> bool:
        return self.message is not None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready record (what ``extra["reconstruction"]["camera_check"]`` holds)."""
        out = dataclasses.asdict(self)
        out["warned"] = self.warned
        return out


# ---------------------------------------------------------------------- the data the check sees
@dataclass(frozen=True)
class Frame:
    """The noise-weighted, binned, cropped luminance stack the check fits.

    Attributes
    ----------
    data : ndarray, shape (N, n, n)
        Noise-weighted stack (``d_i S_i``, ``d_i = 1/sigma_i``) on the reference grid, binned and cropped.
    noise : ndarray, shape (N,)
        Its stated noise variance per pixel.
    camera : Camera
        The stated camera on the binned grid.
    weights : ndarray, shape (N,)
        ``d_i w_i``.
    aperture : {"cells", "disc"}
        :attr:`FocalStack.aperture <focalstack.files.FocalStack.aperture>`.
    binning : int
        Reference pixels per frame pixel and axis.
    magnifications : ndarray or None
        ``F_ref / F_i`` of a physical-grid stack (its resampling blurs the planes), else ``None``.
    blur : float
        Largest defocus blur of the working range on the stack's own pixels (:func:`largest_blur`).
    window : tuple of (int, int, int)
        Per axis: the stack's size, the first reference pixel the frame covers, and how many it covers.
    """

    data: np.ndarray
    noise: np.ndarray
    camera: Camera
    weights: np.ndarray
    aperture: str
    binning: int
    magnifications: np.ndarray | None
    blur: float
    window: tuple[tuple[int, int, int], tuple[int, int, int]]


def largest_blur(camera: Camera) -> float:
    """Largest defocus blur diameter [pixels] a depth of the working range (or of the planes) gets on a plane.

    :math:`\\max_{i,z} |b_i - b(z)|\\,D/dx` over the planes and the ends of the range.
    """
    s = layer_disparities(camera)
    depths = np.array([s.min(), s.max()]) * camera.pixel_pitch / camera.du
    return float(np.max(np.abs(camera.shears[:, None] - depths[None, :]))) * camera.aperture_diameter / camera.pixel_pitch


def working_frame(stack: FocalStack) -> Frame | str:
    """The :class:`Frame` of ``stack``, or a one-line reason why the data cannot be checked."""
    cam = stack.camera
    if cam.n_planes < 2:
        return "a single plane has no defocus to compare"
    try:
        noise = plane_noise(stack)
        matched = to_reference_grid(stack)
    except FocalstackError as exc:
        return f"the stack cannot be weighted: {exc}"
    factors = np.asarray(matched.extra.get("resampled", {}).get("noise_variance_factors", np.ones(cam.n_planes)))
    sigma = noise.sigma * np.sqrt(factors)
    d = data_weights("noise", cam.weights, sigma)
    data = np.asarray(matched.data, dtype=np.float64)
    if data.ndim == 4:
        data = data.mean(axis=-1)
        variance = np.ones(cam.n_planes) / stack.channels
    else:
        variance = np.ones(cam.n_planes)
    data = data * d[:, None, None]
    if not np.isfinite(data).all():
        return "the stack holds values that are not finite"
    blur = largest_blur(cam)
    n0 = min(cam.resolution)
    r = max(1, min(n0 // MIN_BINNED_SIZE, int(blur // MIN_BINNED_BLUR)))
    ny, nx = (s // r * r for s in data.shape[1:])
    oy, ox = (data.shape[1] - ny) // 2, (data.shape[2] - nx) // 2
    binned = data[:, oy:oy + ny, ox:ox + nx].reshape(cam.n_planes, ny // r, r, nx // r, r).mean(axis=(2, 4))
    n = min(MAX_BINNED_SIZE, *binned.shape[1:])
    cy, cx = (binned.shape[1] - n) // 2, (binned.shape[2] - n) // 2
    binned = binned[:, cy:cy + n, cx:cx + n]
    if n < 8:
        return f"the stack is too small ({cam.resolution[0]} x {cam.resolution[1]} px) to compare blurs"
    structure = binned.var(axis=(1, 2)) / (variance / r**2)
    if not (structure > MIN_STRUCTURE).any():
        return "the stack has no structure above its noise (constant or black): nothing to compare"
    camera = cam.with_grid(resolution=(n, n), pixel_pitch=cam.pixel_pitch * r)
    mags = cam.magnifications if stack.grid == "physical" else None
    window = ((cam.resolution[0], oy + cy * r, n * r), (cam.resolution[1], ox + cx * r, n * r))
    return Frame(binned, variance / r**2, camera, d * cam.weights, stack.aperture, r, mags, blur, window)


def plane_transfer(frame: Frame, shape: tuple[int, int]) -> np.ndarray | None:
    """Per frequency of the FFT grid ``shape`` and plane, the resampling's transfer (:func:`resampling_transfer`),
    ``(P_y (P_x//2 + 1), N)``; ``None`` for a matched-grid stack."""
    if frame.magnifications is None:
        return None
    fy, fx = sfft.fftfreq(shape[0]) / frame.binning, sfft.rfftfreq(shape[1]) / frame.binning
    (ny, y0, ly), (nx, x0, lx) = frame.window
    planes = plane_transfers(frame.magnifications, (ny, nx), fy, fx,
                             keep=(slice(y0, y0 + ly), slice(x0, x0 + lx)))
    return planes.reshape(len(planes), -1).T


# ---------------------------------------------------------------------- the model at one aperture factor
def pairs(spectrum: np.ndarray) -> np.ndarray:
    """A complex ``(F, N)`` spectrum as real ``(F, N, 2)`` (real and imaginary parts): the per-frequency
    matrices are real, and real batched products are the fast ones."""
    return np.stack([spectrum.real, spectrum.imag], axis=-1)


def unpairs(values: np.ndarray) -> np.ndarray:
    return values[..., 0] + 1j * values[..., 1]


class ApertureFit:
    """The Gaussian layer model of one aperture factor on the frame's FFT grid (see the module docstring).

    Every layer's transfer :math:`\beta_k(f)` is real (the aperture is symmetric about the axis:
    the phases of opposite cells cancel), so ``K(f)`` is a real symmetric ``N x N`` matrix.
    """

    def __init__(self, frame: Frame, factor: float, disparities: np.ndarray, margin: int,
                 transfer: np.ndarray | None = None):
        cam = frame.camera
        scaled = dataclasses.replace(cam, aperture_diameter=cam.aperture_diameter * factor, du=cam.du * factor)
        op = FocalStackOperator(scaled, margin=margin, plane_distances=cam.plane_distances, weights=frame.weights)
        self.shape = op.fft_shape
        fy, fx = sfft.fftfreq(self.shape[0]), sfft.rfftfreq(self.shape[1])
        if frame.aperture == "cells":
            b = LayerBasis(op, disparities).projected.real
        else:
            radius = np.hypot(fy[:, None], fx[None, :]).reshape(-1)
            pixel = (np.sinc(fy[:, None]) * np.sinc(fx[None, :])).reshape(-1)
            # the scaled camera: plane disparities factor * sigma_i, D / du unchanged
            b = pixel[:, None, None] * disc_stack(scaled, cam.plane_distances, frame.weights, disparities, radius)
        if transfer is not None:
            b = b * transfer[:, :, None]
        self.b = np.ascontiguousarray(b)
        self.power = spatial_spectrum(op.fft_shape, SPECTRAL_EXPONENT).reshape(-1)
        self.mult = frequency_multiplicity(op.fft_shape)
        n = frame.data.shape[1]
        self.ring = np.ones(self.shape, dtype=bool)
        self.ring[margin:margin + n, margin:margin + n] = False
        self.cells = float(np.prod(self.shape))
        self.fraction = n * n / self.cells
        self.noise = frame.noise * self.cells               # per frequency of the unnormalised spectrum
        self.root = np.sqrt(self.noise)
        self.whitened = self.b / self.root[None, :, None]
        self.gain = np.einsum("fik,fik->fk", self.whitened, self.whitened)

    # -- spectra of a field on the FFT grid and back (spatial values times P^2, the inverse of rfft2)
    def spectrum(self, field_: np.ndarray) -> np.ndarray:
        """``(F, N, 2)`` spectrum of a field ``(N, P_y, P_x)``."""
        s = sfft.rfft2(field_, workers=1)
        return pairs(s.reshape(s.shape[0], -1).T)

    def spatial(self, spectrum: np.ndarray) -> np.ndarray:
        s = unpairs(spectrum)
        return sfft.irfft2(s.T.reshape(s.shape[1], self.shape[0], -1), s=self.shape, workers=1) * self.cells

    def set(self, weights: np.ndarray, scale: float) -> None:
        r"""``K(f)`` for layer weights ``d`` and noise scale ``s``, whitened: :math:`\tilde K = V^{-1/2} K V^{-1/2} / s`."""
        prior = np.minimum(self.power[:, None] * weights[None, :] / scale, MAX_SNR / np.maximum(self.gain, 1e-300))
        k = (self.whitened * prior[:, None, :]) @ self.whitened.transpose(0, 2, 1)
        idx = np.arange(k.shape[1])
        k[:, idx, idx] += 1.0
        self.scale = scale
        self.k = k
        self.k_inverse = np.linalg.inv(k)
        self.log_det = np.linalg.slogdet(k)[1] + float(np.log(scale * self.noise).sum())

    def solve(self, spectrum: np.ndarray) -> np.ndarray:
        """:math:`K^{-1} y` per frequency."""
        return self.k_inverse @ (spectrum / self.root[:, None]) / (self.root[:, None] * self.scale)

    def apply(self, spectrum: np.ndarray) -> np.ndarray:
        """:math:`K y` per frequency."""
        return self.k @ (spectrum * self.root[:, None]) * (self.root[:, None] * self.scale)

    def on_ring(self, values: np.ndarray, operation) -> np.ndarray:
        field_ = np.zeros((values.shape[0], *self.shape))
        field_[:, self.ring] = values
        return self.spatial(operation(self.spectrum(field_)))[:, self.ring]

    def impute(self, field_: np.ndarray, iterations: int = RING_ITERATIONS) -> np.ndarray:
        r"""The ring values minimising :math:`y^T K^{-1} y` with the interior fixed (CG preconditioned by ``K``)."""
        u = field_[:, self.ring].copy()
        r = -self.spatial(self.solve(self.spectrum(field_)))[:, self.ring]
        z = self.on_ring(r, self.apply) / self.cells**2
        p = z.copy()
        rz = float((r * z).sum())
        for _ in range(iterations):
            if not rz > 0:
                break
            ap = self.on_ring(p, self.solve)
            curvature = float((p * ap).sum())
            if not curvature > 0:
                break
            alpha = rz / curvature
            u += alpha * p
            r -= alpha * ap
            if alpha * rz < RING_TOLERANCE:
                break
            z = self.on_ring(r, self.apply) / self.cells**2
            rz_new = float((r * z).sum())
            p = z + (rz_new / rz) * p
            rz = rz_new
        out = field_.copy()
        out[:, self.ring] = u
        return out

    def deviance(self, spectrum: np.ndarray, solved: np.ndarray) -> float:
        r""":math:`-2\log p(y_O)` up to a constant: Szegő's determinant plus the quadratic form."""
        quadratic = float((self.mult * (spectrum * solved).sum(axis=(1, 2))).sum())
        return self.fraction * float((self.mult * self.log_det).sum()) + quadratic

    def fit(self, field_: np.ndarray, weights: np.ndarray, scale: float, iterations: int, min_scale: float):
        r"""Expectation-maximisation on the layer weights and the noise scale, the ring re-imputed at every step.

        The layer weights take the fixed-point step of a variance component,
        :math:`d_k \leftarrow d_k \sum_f P\,(\beta_k^T K^{-1} y)^2 / (\phi \sum_f P\,\beta_k^T K^{-1}\beta_k)`
        (the deviance's stationarity condition, :math:`\phi = n^2/P^2` Szegő's share in the trace), the noise
        scale the same with ``V``; returns ``(deviance, field, weights, scale)`` after ``iterations`` steps.
        """
        deviance = math.inf
        for step in range(iterations + 1):
            self.set(weights, scale)
            field_ = self.impute(field_)
            y = self.spectrum(field_)
            ky = self.solve(y)
            deviance = self.deviance(y, ky)
            if step == iterations:
                break
            kb = self.k_inverse @ self.whitened / (self.root[:, None] * scale)
            weighted = self.mult[:, None] * self.power[:, None]
            projected = self.b.transpose(0, 2, 1) @ ky                      # (F, K, 2)
            explained = (weighted * (projected**2).sum(axis=2)).sum(axis=0)
            expected = self.fraction * (weighted * np.einsum("fik,fik->fk", self.b, kb)).sum(axis=0)
            weights = weights * np.clip(explained / np.maximum(expected, 1e-300), 1 / MAX_WEIGHT_STEP, MAX_WEIGHT_STEP)
            weights = np.maximum(weights, WEIGHT_FLOOR * weights.max())
            noise_explained = float((self.mult * ((ky**2).sum(axis=2) * (scale * self.noise)[None, :]).sum(axis=1)).sum())
            noise_expected = self.fraction * float((self.mult * np.einsum("fii->f", self.k_inverse)).sum())
            ratio = np.clip(noise_explained / max(noise_expected, 1e-300), 1 / MAX_WEIGHT_STEP, MAX_WEIGHT_STEP)
            scale = max(min_scale, scale * float(ratio))
        return deviance, field_, weights, scale


def layer_set(camera: Camera, low: float, high: float) -> np.ndarray:
    """Fixed layer disparities [binned pixels per view step] covering the working range seen through any factor.

    The same set serves every rung (a set scaled with the factor favours the rungs whose layers
    happen to meet the scene's depths: measured, biases of up to 10 %); the range is the working
    range's and the planes' disparities times the ladder's ends, the spacing :data:`LAYER_SPACING`
    pixels of blur on the aperture edge, at most 16 intervals.
    """
    s = layer_disparities(camera)
    planes = plane_disparities(camera, camera.plane_distances)
    lo, hi = min(s.min(), planes.min()), max(s.max(), planes.max())
    lo, hi = min(low * lo, high * lo), max(high * hi, low * hi)
    q, p = np.nonzero(camera.open_cells)
    steps = max(np.ptp(p), np.ptp(q), 1)
    spacing = min(LAYER_SPACING / steps, (hi - lo) / 16)
    count = int(np.ceil((hi - lo) / spacing - 1e-9)) + 1
    return np.linspace(lo, hi, count)


def aperture_profile(frame: Frame) -> dict[str, Any]:
    """The deviance over the ladder of aperture factors (see the module docstring): rungs, best factor, states."""
    low, high = FACTOR_RANGE
    cam = frame.camera
    big = dataclasses.replace(cam, aperture_diameter=cam.aperture_diameter * high, du=cam.du * high)
    margin = required_margin(big)
    disparities = layer_set(cam, low, high)
    step = math.log(FACTOR_STEP)
    lowest, highest = math.ceil(math.log(low) / step - 1e-9), math.floor(math.log(high) / step + 1e-9)
    y = frame.data
    n = y.shape[1]
    reference = np.maximum(frame.noise, (INITIAL_NOISE * y.std(axis=(1, 2))) ** 2)
    min_scale = float(np.max(frame.noise / reference))
    scaled = dataclasses.replace(frame, noise=reference)
    rungs: dict[int, float] = {}
    states: dict[int, tuple] = {}
    scales: dict[int, float] = {}
    shape = fit_shape(n, margin)
    transfer = plane_transfer(frame, shape)

    def evaluate(j: int) -> float:
        if j in rungs:
            return rungs[j]
        fit = ApertureFit(scaled, math.exp(j * step), disparities, margin, transfer)
        if fit.shape != shape:
            raise FocalstackError(f"the check's FFT grid {fit.shape} is not the planned {shape}")
        if not states:
            pads = [(0, 0)] + [(margin, size - n - margin) for size in fit.shape]
            field_ = np.pad(y, pads, mode="edge")
            spectrum = fit.spectrum(field_)
            gain = np.einsum("fik,fik->f", fit.b, fit.b) * fit.power
            excess = max(float((fit.mult * ((spectrum**2).sum(axis=(1, 2)) - fit.noise.sum())).sum()), 1e-300)
            weights = np.full(disparities.size, excess / max(float((fit.mult * gain).sum()), 1e-300))
            state, iterations = (field_, weights, max(1.0, min_scale)), FIRST_ITERATIONS
        else:
            nearest = min(states, key=lambda i: (abs(i - j), i))
            state, iterations = states[nearest], RUNG_ITERATIONS
        deviance, field_, weights, scale = fit.fit(*state, iterations, min_scale)
        rungs[j], states[j], scales[j] = deviance, (field_, weights, scale), scale
        return deviance

    evaluate(0)
    for j in (1, -1):
        if lowest <= j <= highest:
            evaluate(j)
    while True:
        best = min(rungs, key=rungs.get)
        if best == max(rungs) and best < highest:
            evaluate(best + 1)
        elif best == min(rungs) and best > lowest:
            evaluate(best - 1)
        else:
            break
    best = min(rungs, key=rungs.get)
    if best != 0:
        # The other rungs started from their neighbour's fit and went on: give the stated rung and the best
        # as many steps again, so that neither wins by its convergence alone.
        for j in (0, best):
            fit = ApertureFit(scaled, math.exp(j * step), disparities, margin, transfer)
            deviance, *state = fit.fit(*states[j], RUNG_ITERATIONS, min_scale)
            if deviance < rungs[j]:
                rungs[j], states[j], scales[j] = deviance, tuple(state), state[2]
        best = min(rungs, key=rungs.get)
    log_factor = best * step
    if best - 1 in rungs and best + 1 in rungs:
        below, at, above = rungs[best - 1], rungs[best], rungs[best + 1]
        curvature = below - 2 * at + above
        if curvature > 0:
            log_factor = (best + 0.5 * (below - above) / curvature) * step
    return {"factor": math.exp(log_factor), "evidence": rungs[0] - rungs[best], "noise_scale": scales[best],
            "stated_noise_scale": scales[0],
            "profile": {f"{math.exp(j * step):.4g}": rungs[j] - rungs[best] for j in sorted(rungs)},
            "layers": int(disparities.size), "margin": int(margin), "fft_shape": list(shape)}


def fit_shape(n: int, margin: int) -> tuple[int, int]:
    """The FFT grid of the check for an ``n``-pixel frame with ``margin`` (as the operator chooses it)."""
    size = sfft.next_fast_len(n + 2 * margin, real=True)
    return size, size


# ---------------------------------------------------------------------- the check
def aperture_message(camera: Camera, factor: float, evidence: float, blur_change: float) -> str:
    """The one-line warning for a contradicted aperture."""
    stated = camera.aperture_diameter * 1e3
    return (f"the stack fits an aperture of {factor:.2f} times the stated {stated:.4g} mm ({factor * stated:.3g} mm) "
            f"better than the stated one (evidence {evidence:.0f} nats; the largest defocus blur "
            f"{'grows' if factor > 1 else 'shrinks'} by {blur_change:.1f} px): check the camera's aperture_diameter "
            f"(or the planes' spacing about the reference plane, which scales every blur alike)")


def check_camera(stack: FocalStack) -> CameraCheck:
    """Compare ``stack`` with its stated camera against the same camera with another aperture.

    Never raises: what cannot be checked (one plane, a constant or black stack, a failure of the
    fit) comes back with ``checked=False`` and its ``reason``, and no message.

    Returns
    -------
    CameraCheck
        ``message`` is set when the stated aperture is contradicted (the decision rule):
        ``max(kappa, 1/kappa) >= MIN_FACTOR_CHANGE`` and evidence / max(1, noise scale)
        ``>= MIN_EVIDENCE`` and ``|kappa - 1| * largest_blur >= MIN_BLUR_CHANGE``.
    """
    start = time.perf_counter()
    settings: dict[str, Any] = {}
    try:
        frame = working_frame(stack)
        if isinstance(frame, str):
            return CameraCheck(False, reason=frame, settings={"seconds": time.perf_counter() - start})
        settings.update(binning=frame.binning, size=int(frame.data.shape[1]), aperture_model=frame.aperture,
                        largest_blur_px=frame.blur)
        with np.errstate(all="ignore"):
            result = aperture_profile(frame)
    except Exception as exc:  # an auxiliary check must not cost the user the reconstruction it accompanies
        settings["seconds"] = time.perf_counter() - start
        return CameraCheck(False, reason=f"the fit failed ({type(exc).__name__}: {exc})", settings=settings)
    settings.update(layers=result["layers"], margin=result["margin"], fft_shape=result["fft_shape"],
                    stated_noise_scale=result["stated_noise_scale"], seconds=time.perf_counter() - start)
    factor, evidence, scale = result["factor"], result["evidence"], result["noise_scale"]
    if not all(np.isfinite([factor, evidence, scale])):
        return CameraCheck(False, reason="the fit did not give finite numbers", settings=settings)
    blur_change = abs(factor - 1.0) * frame.blur
    warned = (max(factor, 1 / factor) >= MIN_FACTOR_CHANGE and evidence / max(1.0, scale) >= MIN_EVIDENCE
              and blur_change >= MIN_BLUR_CHANGE)
    message = aperture_message(stack.camera, factor, evidence, blur_change) if warned else None
    return CameraCheck(True, factor=factor, evidence=evidence, noise_scale=scale, blur_change=blur_change,
                       message=message, profile=result["profile"], settings=settings)
