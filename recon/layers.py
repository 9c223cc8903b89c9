r"""Disparity layers: the light field of Lambertian layers at fixed disparities, on an operator's FFT grid.

A Lambertian layer at image distance ``F_obj`` appears in view ``(q, p)`` shifted by
``s (p - (n_u - 1)/2)`` pixels along ``x`` (and ``s (q - (n_v - 1)/2)`` along ``y``), with
the disparity :math:`s = (F_{ref}/F_{obj} - 1)\,du/dx` pixels per view step (``DESIGN.md``
section 2). A light-field sample averages over its aperture cell, so the shift is also
averaged over one view step: in the spatial Fourier domain (``f`` in cycles per pixel)
layer ``k`` seen by cell ``(q, p)`` is

.. math:: E_{(q,p),k}(f) = e^{-2\pi i s_k (f_x \bar p + f_y \bar q)}\,
          \mathrm{sinc}(s_k f_x)\,\mathrm{sinc}(s_k f_y), \qquad \bar p = p - \tfrac{n_u - 1}{2}.

The light field the layers make is :math:`x(f) = E(f) z(f)`. The stack they make, :math:`B(f)`
(``N x K`` per frequency), depends on how the planes integrated the aperture
(:attr:`FocalStackOperator.aperture <focalstack.recon.operators.FocalStackOperator>`, from
:attr:`focalstack.files.FocalStack.aperture`):

``"cells"``
    :math:`B(f) = A(f) E(f)`: the sum over the open cells of the light field, each cell's
    light taken at its centre's shear (the operator of :mod:`~focalstack.recon.operators`), as a
    stack synthesised from a light field is.
``"disc"``
    The continuous aperture disc of diameter ``D``, as a camera and the ray tracer integrate it.
    Seen from plane ``i`` (its own disparity :math:`\sigma_i = b_i\,du/dx`), the layer moves by
    :math:`(s_k - \sigma_i)\,u/du` pixels as the aperture point ``u`` crosses the disc, so the
    plane sees the layer blurred by a uniform disc of diameter
    :math:`\rho_{ik} = |s_k - \sigma_i|\,D/du` pixels:

    .. math:: B_{ik}(f) = w_i\,\frac{2 J_1(\pi \rho_{ik} |f|)}{\pi \rho_{ik} |f|}
              \qquad (:func:`disc_transfer`),

    exact for a Lambertian layer (the layer image is the pixel-averaged texture, shifted without
    loss). The cell model instead moves each cell's light as a whole, which misses the layer's motion
    *within* a cell, :math:`|s_k - \sigma_i|` pixels, and replaces the disc by the union of the open
    cells. Measured on ray-traced stacks (5 x 5 views, 64 px, the design study's rule stacks at 16 spp
    and 1000 photons, with the resampling blur below): ``prior``'s max RE 0.132 -> 0.040 on ``disks-far``
    (disparities up to 4 px per view step), 0.083 -> 0.049 on ``disks-spread``, 0.160 -> 0.155 on the
    Monte-Carlo-limited ``room``; on the 301 px wide disks (9 x 9 views) 0.067 -> 0.017 with 10 planes.
    The cells' basis converges to this one as the cells shrink (``tests/recon/test_layers.py``).

A stack recorded on the ``"physical"`` pixel grid (``stack_grid`` of the operator) was resampled to the
reference grid: each plane's physical pixels, ``M_i = F_ref/F_i`` reference pixels wide, averaged again
over the reference pixels, blur it beyond the model's pixel; the disc's basis multiplies plane ``i``'s row
by that blur's mean transfer (:func:`~focalstack.recon.resample.plane_transfers`; 1 on the reference
plane). The cells' basis does not: its linear interpolation of every sub-pixel shift blurs about as much
already (with the transfer too, ``prior`` on the 48 px rendered disks measured 0.085 against 0.047).
Measured with the disc's basis on ray-traced physical-grid disks (32 spp): ``prior`` 0.0335 -> 0.0265
(64 px, 7 x 7 views) and 0.043 -> 0.031 (48 px, 5 x 5), ``tv`` 0.036 -> 0.025 and 0.054 -> 0.038.

The priors (:mod:`focalstack.recon.priors`) and the layer total variation (:mod:`focalstack.recon.layer_tv`)
solve for the layers ``z``. A :class:`~focalstack.recon.operators.FocalStackOperator` builds and caches its
:class:`LayerBasis` (:meth:`~focalstack.recon.operators.FocalStackOperator.layer_basis`).
"""

from __future__ import annotations

import numpy as np
import scipy.fft as sfft
from scipy.special import j0, j1

from focalstack.camera import shear_of_distance
from focalstack.errors import FocalstackError
from focalstack.recon.resample import plane_transfers, sinc_derivative
from focalstack.threads import thread_count

#: Fewest layers over the working range by default. Where its disparities span less than two spacings (the
#: room at 48 px and 5 x 5 views: 2 layers, at 64 px: 3) the layers at the ends alone blur everything between
#: them; ``prior``, which learns a weight per layer, with at least 4 (measured, ray-traced and synthesised
#: room stacks of the panel): 48 px at 1e4 photons 0.117 -> 0.044, at 1e6 0.024 -> 0.010, rendered 0.112 ->
#: 0.102; 64 px at 1e6 0.0145 -> 0.0091; 8 layers measured the same as 4.
MIN_LAYERS = 4


def layer_disparities(camera, *, spacing: float | None = None, min_count: int = MIN_LAYERS) -> np.ndarray:
    r"""Disparities ``s_k`` [pixels per view step] spanning the working range.

    The range is the camera's ``working_range`` (object distances), else the planes'
    focus distances; ``spacing`` defaults to two over the number of view steps across
    the open aperture, so neighbouring layers differ by at most one pixel at its edge
    (half that spacing measured no better on the disks and room scenes, at twice the cost),
    and there are at least ``min_count`` (:data:`MIN_LAYERS`).
    """
    f, f_ref = camera.focal_length, camera.reference_distance
    if camera.working_range is not None:
        image = np.array([1.0 / (1.0 / f - 1.0 / z) for z in camera.working_range])
    else:
        image = camera.plane_distances
    shears = f_ref / image - 1.0
    per_step = camera.du / camera.pixel_pitch
    lo, hi = float(shears.min()) * per_step, float(shears.max()) * per_step
    q, p = np.nonzero(camera.open_cells)
    steps = max(np.ptp(p), np.ptp(q), 1)
    spacing = 2.0 / steps if spacing is None else float(spacing)
    if not spacing > 0:
        raise FocalstackError(f"layer spacing must be positive, got {spacing!r}")
    count = max(int(np.ceil((hi - lo) / spacing - 1e-9)) + 1, int(min_count), 2)
    return np.linspace(lo, hi, count)


def layer_factors(centres: np.ndarray, disparities: np.ndarray, frequencies: np.ndarray) -> np.ndarray:
    r""":math:`E` along one axis, ``(views, K, F)``: the phase of layer ``k``'s shift in the view at ``centres``
    (view steps from the centre) times its cell's :math:`\mathrm{sinc}(s_k f)` (module docstring)."""
    c = np.asarray(centres, dtype=float)[:, None, None]
    s = np.asarray(disparities, dtype=float)[None, :, None]
    return np.exp(-2j * np.pi * c * s * frequencies) * np.sinc(s * frequencies)


def layer_factor_rates(centres: np.ndarray, disparities: np.ndarray, frequencies: np.ndarray) -> np.ndarray:
    r""":math:`\partial E / \partial s_k` of :func:`layer_factors`, ``(views, K, F)`` [per pixel per view step]."""
    c = np.asarray(centres, dtype=float)[:, None, None]
    s = np.asarray(disparities, dtype=float)[None, :, None]
    f = np.asarray(frequencies, dtype=float)
    phase = np.exp(-2j * np.pi * c * s * f)
    return phase * (-2j * np.pi * c * f * np.sinc(s * f) + f * sinc_derivative(s * f))


def disc_transfer(diameter: np.ndarray, frequency: np.ndarray) -> np.ndarray:
    r"""Transfer function :math:`2 J_1(\pi\rho f)/(\pi\rho f)` of a uniform disc blur of diameter ``rho`` [pixels].

    ``diameter`` and ``frequency`` (radial, cycles per pixel) broadcast against each other; 1 at
    :math:`\rho f = 0` (the blur keeps the mean).
    """
    arg = np.pi * np.asarray(diameter, dtype=float) * np.asarray(frequency, dtype=float)
    safe = np.where(arg > 1e-8, arg, 1.0)
    return np.where(arg > 1e-8, 2.0 * j1(safe) / safe, 1.0)


def disc_transfer_rate(diameter: np.ndarray, frequency: np.ndarray) -> np.ndarray:
    r""":math:`\partial/\partial\rho` of :func:`disc_transfer` [per pixel]: with :math:`x = \pi\rho f`,
    :math:`\frac{d}{dx} \frac{2 J_1(x)}{x} = -\frac{2 J_2(x)}{x}`, so :math:`-2\pi f\,J_2(x)/x`
    (0 at :math:`x = 0`, where the transfer is flat in ``rho``)."""
    f = np.asarray(frequency, dtype=float)
    arg = np.pi * np.asarray(diameter, dtype=float) * f
    safe = np.where(arg > 1e-3, arg, 1.0)
    j2 = 2.0 * j1(safe) / safe - j0(safe)   # the recurrence: scipy's j0, j1 are ten times faster than jv(2, .)
    return np.where(arg > 1e-3, -2.0 * np.pi * f * j2 / safe, -np.pi * f * arg / 4)   # J_2(x) = x^2/8 + O(x^4)


def plane_disparities(camera, plane_distances: np.ndarray) -> np.ndarray:
    r"""Each plane's own disparity :math:`\sigma_i = b_i\,du/dx` [pixels per view step]: a layer at it is sharp there."""
    return shear_of_distance(camera.reference_distance, np.asarray(plane_distances, dtype=float)) * camera.du \
        / camera.pixel_pitch


def disc_offsets(camera, plane_distances: np.ndarray, disparities: np.ndarray) -> np.ndarray:
    r""":math:`(s_k - \sigma_i)\,D/du` [pixels], ``(N, K)``: the signed diameter of the disc blur of layer ``k`` on
    plane ``i`` (:func:`disc_stack` takes its size)."""
    return (np.asarray(disparities, dtype=float)[None, :] - plane_disparities(camera, plane_distances)[:, None]) \
        * (camera.aperture_diameter / camera.du)


def disc_stack(camera, plane_distances: np.ndarray, weights: np.ndarray, disparities: np.ndarray,
               radius: np.ndarray) -> np.ndarray:
    r"""The stack of unit layers through the aperture disc, :math:`w_i\,2 J_1(\pi\rho_{ik} f)/(\pi\rho_{ik} f)`.

    :math:`\rho_{ik} = |s_k - \sigma_i|\,D/du` pixels (module docstring, :func:`disc_offsets`) for the planes at
    ``plane_distances`` of detection weights ``weights`` and the layers at ``disparities``; ``radius`` the radial
    frequencies [cycles per pixel], of any shape. Returns ``radius.shape + (N, K)``.
    """
    blur = np.abs(disc_offsets(camera, plane_distances, disparities))                           # (N, K) pixels
    radius = np.asarray(radius, dtype=float)[..., None, None]
    return np.asarray(weights, dtype=float)[:, None] * disc_transfer(blur, radius)


class LayerBasis:
    """Disparity layers on the FFT grid of ``operator``: ``E(f)`` and the stack they make, ``B(f)`` (module docstring).

    Attributes
    ----------
    disparities : ndarray, shape (K,)
    ex, ey : ndarray
        Separable factors of ``E``: ``ex[p, k, f_x]`` and ``ey[q, k, f_y]``.
    projected : ndarray, shape (Py * Pxr, N, K)
        ``B(f)`` per frequency of the flattened rfft grid, for the operator's ``aperture``.
    """

    def __init__(self, operator, disparities: np.ndarray) -> None:
        cam = operator.camera
        self.operator = operator
        self.disparities = s = np.asarray(disparities, dtype=float)
        py, px = operator.fft_shape
        fy, fx = sfft.fftfreq(py), sfft.rfftfreq(px)
        nv, nu = cam.views
        pc = np.arange(nu) - (nu - 1) / 2
        qc = np.arange(nv) - (nv - 1) / 2
        self.ex, self.ey = layer_factors(pc, s, fx), layer_factors(qc, s, fy)
        n = operator.plane_distances.size
        if operator.aperture == "disc":
            radius = np.hypot(fy[:, None], fx[None, :]).reshape(-1)
            b = disc_stack(cam, operator.plane_distances, operator.weights, s, radius).astype(complex)
            if operator.stack_grid == "physical":
                magnifications = cam.reference_distance / operator.plane_distances
                b *= plane_transfers(magnifications, cam.resolution, fy, fx).reshape(n, -1).T[:, :, None]
        else:
            b = np.zeros((n, s.size, py, fx.size), dtype=complex)
            for q, _, ps in operator.view_rows:
                along_x = np.einsum("ipx,pkx->ikx", operator.kernel_spectra_x[:, ps], self.ex[ps], optimize=True)
                b += (operator.kernel_spectra_y[:, q, None, :] * self.ey[q][None])[..., None] * along_x[:, :, None, :]
            b = b.transpose(2, 3, 0, 1).reshape(-1, n, s.size)
        self.projected = np.ascontiguousarray(b)

    def synthesise(self, coefficients: np.ndarray) -> np.ndarray:
        """Light-field spectrum ``x(f) = E(f) z(f)`` of the open views from ``z[k, f_y, f_x]``."""
        op = self.operator
        out = np.empty((len(op.cells), *coefficients.shape[1:]), dtype=complex)
        for q, rows, ps in op.view_rows:
            out[rows] = np.einsum("pkx,kyx->pyx", self.ex[ps], self.ey[q][:, :, None] * coefficients, optimize=True)
        return out


def layer_images(operator, coefficients: np.ndarray) -> np.ndarray:
    """Real layer images ``z[k, y, x]`` on the FFT grid from their flattened spectra ``(F, K)``."""
    return sfft.irfft2(coefficients.T.reshape(coefficients.shape[1], operator.fft_shape[0], -1),
                       s=operator.fft_shape, workers=thread_count())


def layers_to_lightfield(basis: LayerBasis, coefficients: np.ndarray) -> np.ndarray:
    """The light field ``x = E z`` of the layer coefficients ``(F, K)`` (flattened rfft grid)."""
    op = basis.operator
    return op.from_spectrum(basis.synthesise(coefficients.T.reshape(coefficients.shape[1], op.fft_shape[0], -1)))
