r"""Disparity layers: the light field of Lambertian layers at fixed disparities, on an operator's FFT grid.

A Lambertian layer at image distance ``F_obj`` appears in view ``(q, p)`` shifted by
``s (p - (n_u - 1)/2)`` pixels along ``x`` (and ``s (q - (n_v - 1)/2)`` along ``y``), with
the disparity :math:`s = (F_{ref}/F_{obj} - 1)\,du/dx` pixels per view step (``DESIGN.md``
section 2). A light-field sample averages over its aperture cell, so the shift is also
averaged over one view step: in the spatial Fourier domain (``f`` in cycles per pixel)
layer ``k`` seen by cell ``(q, p)`` is

.. math:: E_{(q,p),k}(f) = e^{-2\pi i s_k (f_x \bar p + f_y \bar q)}\,
          \mathrm{sinc}(s_k f_x)\,\mathrm{sinc}(s_k f_y), \qquad \bar p = p - \tfrac{n_u - 1}{2}.

The stack the layers make is :math:`B(f) = A(f) E(f)` (``N x K`` per frequency) and the light
field :math:`x(f) = E(f) z(f)`: what the priors (:mod:`focalstack.recon.priors`) and the layer
total variation (:mod:`focalstack.recon.layer_tv`) solve for. A
:class:`~focalstack.recon.operators.FocalStackOperator` builds and caches its
:class:`LayerBasis` (:meth:`~focalstack.recon.operators.FocalStackOperator.layer_basis`).
"""

from __future__ import annotations

import numpy as np
import scipy.fft as sfft

from focalstack.errors import FocalstackError
from focalstack.threads import thread_count


def layer_disparities(camera, *, spacing: float | None = None) -> np.ndarray:
    r"""Disparities ``s_k`` [pixels per view step] spanning the working range.

    The range is the camera's ``working_range`` (object distances), else the planes'
    focus distances; ``spacing`` defaults to two over the number of view steps across
    the open aperture, so neighbouring layers differ by at most one pixel at its edge
    (half that spacing measured no better on the disks and room scenes, at twice the cost).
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
    count = max(int(np.ceil((hi - lo) / spacing - 1e-9)) + 1, 2)
    return np.linspace(lo, hi, count)


class LayerBasis:
    """Disparity layers on the FFT grid of ``operator``: ``E(f)`` and ``B(f) = A(f) E(f)``.

    Attributes
    ----------
    disparities : ndarray, shape (K,)
    ex, ey : ndarray
        Separable factors of ``E``: ``ex[p, k, f_x]`` and ``ey[q, k, f_y]``.
    projected : ndarray, shape (Py * Pxr, N, K)
        ``B(f)`` per frequency of the flattened rfft grid.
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
        self.ex = np.exp(-2j * np.pi * pc[:, None, None] * s[None, :, None] * fx) * np.sinc(s[:, None] * fx)
        self.ey = np.exp(-2j * np.pi * qc[:, None, None] * s[None, :, None] * fy) * np.sinc(s[:, None] * fy)
        n = operator.plane_distances.size
        b = np.zeros((n, s.size, py, fx.size), dtype=complex)
        for q, _, ps in operator.view_rows:
            along_x = np.einsum("ipx,pkx->ikx", operator.kernel_spectra_x[:, ps], self.ex[ps], optimize=True)
            b += (operator.kernel_spectra_y[:, q, None, :] * self.ey[q][None])[..., None] * along_x[:, :, None, :]
        self.projected = np.ascontiguousarray(b.transpose(2, 3, 0, 1)).reshape(-1, n, s.size)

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
