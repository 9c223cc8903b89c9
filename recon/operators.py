r"""The focal-stack forward model ``S = W A L`` and refocusing (``DESIGN.md`` section 3).

Synthetic-focal-length form
---------------------------
With every plane resampled to the reference field of view
(:func:`focalstack.recon.resample.to_reference_grid`), plane ``i`` at image distance ``F_i``
is a pure shear of the reference-plane light field with
:math:`b_i = F_{ref}/F_i - 1` (``Camera.shears``):

.. math:: J_i(x) = \frac{1}{|\Omega|}\int_\Omega l_{ref}(x + b_i u, u)\,du .

A light-field sample ``L[q, p, k, j]`` is the mean radiance over pixel ``(k, j)``
and aperture cell ``(q, p)`` (rect basis), so pixel ``m`` of plane ``i`` is

.. math:: J_i[m] = \frac{1}{n_{open}} \sum_{(q,p)\ open} (L[q,p] * g^y_{i,q} \otimes g^x_{i,p})[m],

where, in pixel units with :math:`c = b_i u_p / dx` and :math:`h = |b_i|\,du / (2\,dx)`,

.. math:: g^x_{i,p}[n] = \frac{1}{2h}\int_{-h}^{h} \Lambda(n + c + s)\,ds, \qquad
          \Lambda(t) = \max(0, 1 - |t|).

:math:`\Lambda` is the overlap of the pixel box with a basis box shifted by ``t``
pixels; averaging it over the cell (a shift range of width ``2h``) gives the
trapezoid-against-box integral of the exact model. The kernel sums to 1, so a
uniform radiance 1 gives ``J_i = 1`` and ``S_i = w_i`` away from the edges. Its
centre sits at ``n = -c``: ``J_i[m]`` reads view ``p`` at ``m + b_i u_p / dx``. An
object at image distance ``F_obj`` sits at ``x_0 + (F_ref/F_obj - 1) u`` in view
``u`` (``DESIGN.md`` section 2: a nearer object moves left as ``u`` grows), so it is
sharp exactly on the plane with ``b_i = F_ref/F_obj - 1``. The ``y`` kernel is the
same with ``v_q``.

Boundary
--------
The light field is zero outside its grid of ``n + 2 margin`` pixels per axis and
the stack is the interior ``n`` pixels. The convolutions run as batched real 2D
FFTs zero-padded to ``P >= n + margin + R`` (``R`` the kernel reach), which makes
the circular convolution equal the linear one on the interior: the operator is
exact, and its adjoint (correlation, then zero outside the light-field grid) is
exact too. ``boundary="periodic"`` instead makes the light-field grid itself
periodic and returns the whole grid; that circulant operator is exactly diagonal
in the 2D Fourier domain (one ``N x n_open`` matrix per frequency), which is what
the ``direct`` solver inverts.

All operators act on single-channel float64 arrays; map colour data with
:func:`focalstack.recon.linop.apply_per_channel`. Being
:class:`~focalstack.recon.linop.LinearOperator` subclasses, they compose (``Diagonal(d) @ op``,
``op.H``, ``op1 - op2``) and ``op.to_scipy()`` hands them to SciPy's ``lsqr`` / ``lsmr``.
"""

from __future__ import annotations

from functools import cached_property
from typing import Sequence

import numpy as np
import scipy.fft as sfft

from focalstack.camera import (
    APERTURES,
    GRIDS,
    Camera,
    aperture_reach,
    kernel_reach,
    plane_distances_or_default,
    required_margin,
    shear_of_distance,
)
from focalstack.checks import choice, integer
from focalstack.errors import FocalstackError
from focalstack.limits import check_lightfield_memory
from focalstack.recon.layers import LayerBasis, layer_disparities
from focalstack.recon.linop import LinearOperator
from focalstack.threads import thread_count

BOUNDARIES = ("zero", "periodic")


def reference_views(reference: np.ndarray, open_cells: np.ndarray, margin: int) -> np.ndarray:
    """The light field whose every open view is ``reference`` (one image, ``(H, W)`` or ``(H, W, C)``),
    mirror-extended by ``margin`` pixels per side; closed cells are zero.

    With ``reference = S_ref / w_ref`` this is the trivial answer every reconstruction must beat
    (:func:`focalstack.recon.reconstruct.trivial_lightfield`) and the start of the iterative solvers
    (:meth:`FocalStackOperator.reference_views`): exact for a scene with no depth, a constant one included.
    """
    pads = [(margin, margin), (margin, margin)] + [(0, 0)] * (reference.ndim - 2)
    image = np.pad(reference, pads, mode="symmetric")
    out = np.zeros((*open_cells.shape, *image.shape), dtype=image.dtype)
    out[open_cells] = image
    return out


# ---------------------------------------------------------------------- exact box kernels
def _triangle(t: np.ndarray) -> np.ndarray:
    return np.maximum(0.0, 1.0 - np.abs(t))


def _triangle_mean(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Mean of the triangle ``max(0, 1 - |t|)`` over ``[lo, hi]``, exactly.

    The triangle is linear between its kinks -1, 0, 1, so the trapezoid rule on
    the interval split at the kinks is exact; dividing the weighted sum by the
    interval length keeps it a convex combination, stable for tiny intervals.
    """
    points = [lo] + [np.clip(k, lo, hi) for k in (-1.0, 0.0, 1.0)] + [hi]
    width = hi - lo
    area = sum((b - a) * (_triangle(a) + _triangle(b)) / 2 for a, b in zip(points[:-1], points[1:]))
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = area / width
    return np.where(width > 0, mean, _triangle(lo))


def box_kernel(shear: float | np.ndarray, cell_centre: float | np.ndarray, *, cell_pitch: float,
               pixel_pitch: float, reach: int) -> np.ndarray:
    r"""1D kernel ``g[n]``, ``n = -reach .. reach``, of one aperture cell on a sheared plane.

    .. math:: g[n] = \frac{1}{du}\int_{u_p - du/2}^{u_p + du/2} \Lambda\!\left(n + \frac{b u}{dx}\right) du

    is the mean over pixel ``m`` and aperture cell ``p`` of the rect basis function
    of light-field pixel ``m - n`` sheared by ``b u`` (``Lambda`` is the pixel box
    correlated with the basis box).

    Parameters
    ----------
    shear : float or ndarray
        ``b = F_ref/F - 1`` (dimensionless); broadcast against ``cell_centre``.
    cell_centre : float or ndarray
        Aperture-cell centre ``u_p`` [m].
    cell_pitch : float
        Aperture-cell pitch ``du`` [m].
    pixel_pitch : float
        Pixel pitch ``dx`` [m].
    reach : int
        Largest offset kept; entries beyond it are dropped (choose it with
        :func:`kernel_reach`).

    Returns
    -------
    ndarray
        Shape ``broadcast(shear, cell_centre).shape + (2 reach + 1,)``, each kernel
        summing to 1 when ``reach`` covers its support.
    """
    b = np.asarray(shear, dtype=float)[..., None]
    centre = b * np.asarray(cell_centre, dtype=float)[..., None] / pixel_pitch
    half = np.abs(b) * cell_pitch / (2 * pixel_pitch)
    n = np.arange(-reach, reach + 1, dtype=float)
    return _triangle_mean(n + centre - half, n + centre + half)


def box_kernel_rate(shear: float | np.ndarray, cell_centre: float | np.ndarray, *, cell_pitch: float,
                    pixel_pitch: float, reach: int) -> np.ndarray:
    r""":math:`\partial g[n] / \partial b` of :func:`box_kernel` (same arguments and shape).

    :math:`g` is the mean of :math:`\Lambda` over ``[lo, hi]`` (``lo, hi = n + b u_p/dx \mp |b|\,du/(2 dx)``), so
    :math:`dg = [(\Lambda(hi) - g)\,d\,hi - (\Lambda(lo) - g)\,d\,lo] / (hi - lo)`. At ``b = 0`` the kernel
    has a kink (it grows as :math:`|b|`); its two one-sided derivatives differ and 0 is returned.
    """
    b = np.asarray(shear, dtype=float)[..., None]
    u = np.asarray(cell_centre, dtype=float)[..., None] / pixel_pitch
    half = np.abs(b) * cell_pitch / (2 * pixel_pitch)
    n = np.arange(-reach, reach + 1, dtype=float)
    lo, hi = n + b * u - half, n + b * u + half
    mean = _triangle_mean(lo, hi)
    spread = np.sign(b) * cell_pitch / (2 * pixel_pitch)      # d half / d b
    width = hi - lo
    with np.errstate(invalid="ignore", divide="ignore"):
        rate = ((_triangle(hi) - mean) * (u + spread) - (_triangle(lo) - mean) * (u - spread)) / width
    return np.where(width > 0, rate, 0.0)


# ---------------------------------------------------------------------- the operator
class FocalStackOperator(LinearOperator):
    r"""``S = W A L``: light field on the reference grid to focal stack (synthetic form).

    Parameters
    ----------
    camera : Camera
        Optics and light-field grid (``views``, ``du``, ``resolution``, ``pixel_pitch``).
    margin : int or None
        Extra light-field pixels on every side; ``None`` is :func:`required_margin`.
    plane_distances : sequence of float or None
        Image distances ``F_i`` of the planes [m], any order; default the camera's.
    weights : sequence of float or None
        Detection weights ``w_i``; default ``camera.weights`` (which needs the
        default planes).
    boundary : {"zero", "periodic"}
        ``"zero"``: light field zero outside its grid, output the ``n_y x n_x``
        interior (the physical model). ``"periodic"``: the light-field grid wraps
        around and the output is the whole ``(n_y + 2m) x (n_x + 2m)`` grid.

    Attributes
    ----------
    shape_in : (n_v, n_u, n_y + 2m, n_x + 2m)
        Light field ``L[v, u, y, x]``; closed cells are ignored on forward and zero
        on the adjoint.
    shape_out : (N, n_y, n_x)
        Stack ``S[i, y, x]`` (``boundary="zero"``).
    interior : tuple of slice
        Where the ``n_y x n_x`` measured pixels lie on the FFT grid, ``(N, P_y, P_x)``: at offset ``margin``.
    shears, weights, plane_distances : ndarray
        Per plane.
    cells : ndarray, shape (n_open, 2)
        ``(q, p)`` of every open cell, row by row.
    view_rows : list of (int, slice, ndarray)
        Per view row ``q``: the slice of its cells in ``cells`` and their columns ``p``.
    kernels_y, kernels_x : ndarray
        The box kernels ``g^y[i, q, n]`` and ``g^x[i, p, n]``, ``n = -reach .. reach``.
    kernel_spectra_y, kernel_spectra_x : ndarray
        Their spectra on the FFT grid, ``(N, n_v, P_y)`` (with ``w_i / n_open`` folded in)
        and ``(N, n_u, P_x // 2 + 1)``: ``A(f)[i, (q, p)] = Ky[i, q](f_y) Kx[i, p](f_x)``.
    aperture : {"cells", "disc"}
        How the stack these data are integrated the aperture (:attr:`focalstack.files.FocalStack.aperture`,
        default ``"cells"``). The operator itself is the cells' model, ``W A L`` of the light field's
        cells, either way; the aperture sets the stack the disparity layers make
        (:meth:`layer_basis`, :mod:`focalstack.recon.layers`).
    stack_grid : {"matched", "physical"}
        The pixel grid the stack was recorded on (:attr:`focalstack.files.FocalStack.grid`, default
        ``"matched"``): a ``"physical"`` one was resampled to the reference grid, which blurs each plane
        but the reference one (:func:`~focalstack.recon.resample.plane_transfers`); the layer basis
        carries that blur, the light-field operator does not.
    """

    def __init__(self, camera: Camera, *, margin: int | None = None,
                 plane_distances: Sequence[float] | np.ndarray | None = None,
                 weights: Sequence[float] | np.ndarray | None = None, boundary: str = "zero",
                 aperture: str = "cells", stack_grid: str = "matched") -> None:
        self.camera = camera
        self.boundary = choice("boundary", boundary, BOUNDARIES)
        self.aperture = choice("aperture", aperture, APERTURES)
        self.stack_grid = choice("stack grid", stack_grid, GRIDS)
        self.plane_distances = plane_distances_or_default(camera, plane_distances)
        n_planes = self.plane_distances.size
        if weights is None:
            if plane_distances is not None:
                raise FocalstackError("weights are needed when plane_distances are given")
            weights = camera.weights
        self.weights = np.atleast_1d(np.asarray(weights, dtype=float))
        if self.weights.shape != (n_planes,) or not np.isfinite(self.weights).all():
            raise FocalstackError(f"weights must be {n_planes} finite numbers, got {np.asarray(weights).tolist()}")
        if margin is None:
            margin = required_margin(camera, self.plane_distances)
        self.margin = m = integer("margin [pixels]", margin, minimum=0)
        self.shears = shear_of_distance(camera.reference_distance, self.plane_distances)
        ny, nx = camera.resolution
        nv, nu = camera.views
        self.grid = (ny + 2 * m, nx + 2 * m)
        self.interior = (slice(None), slice(m, m + ny), slice(m, m + nx))
        self.shape_in = (nv, nu, *self.grid)
        self.shape_out = (n_planes, ny, nx) if boundary == "zero" else (n_planes, *self.grid)
        check_lightfield_memory(self.shape_in)
        self.reach = kernel_reach(self.shears, aperture_reach(camera), camera.pixel_pitch)
        if boundary == "zero":
            # No wrap-around reaches the interior once P >= n + m + R; the kernel's 2R + 1 taps must fit.
            self.fft_shape = tuple(sfft.next_fast_len(max(g, n + m + self.reach, 2 * self.reach + 1), real=True)
                                   for g, n in zip(self.grid, (ny, nx)))
        else:
            if 2 * self.reach + 1 > min(self.grid):
                raise FocalstackError(f"the periodic grid {self.grid} is smaller than the kernel width "
                                      f"{2 * self.reach + 1}: use a larger margin")
            self.fft_shape = self.grid
        self.cells = np.argwhere(camera.open_cells)
        # Cells of one view row are contiguous in self.cells: (row q, slice of its cells, their columns p).
        self.view_rows = []
        for q in np.unique(self.cells[:, 0]):
            idx = np.flatnonzero(self.cells[:, 0] == q)
            ps = self.cells[idx, 1]
            self.view_rows.append((int(q), slice(idx[0], idx[-1] + 1), ps))
        self._build_kernels()
        self._layer_basis: tuple[bytes, LayerBasis] | None = None

    def _build_kernels(self) -> None:
        cam, r = self.camera, self.reach
        py, px = self.fft_shape
        b = self.shears[:, None]
        common = dict(cell_pitch=cam.du, pixel_pitch=cam.pixel_pitch, reach=r)
        gy = box_kernel(b, cam.v_coords[None, :], **common)       # (N, n_v, 2r+1)
        gx = box_kernel(b, cam.u_coords[None, :], **common)       # (N, n_u, 2r+1)
        offsets = np.arange(-r, r + 1)
        placed_y = np.zeros((*gy.shape[:2], py))
        placed_y[..., offsets % py] = gy
        placed_x = np.zeros((*gx.shape[:2], px))
        placed_x[..., offsets % px] = gx
        scale = self.weights / self.camera.n_open
        self.kernel_spectra_y = sfft.fft(placed_y, axis=-1) * scale[:, None, None]     # (N, n_v, P_y), W and 1/n_open folded in
        self.kernel_spectra_x = sfft.rfft(placed_x, axis=-1)                           # (N, n_u, P_x//2 + 1)
        self.kernels_y, self.kernels_x = gy, gx

    # ------------------------------------------------------------------ spectral pieces
    def to_spectrum(self, light_field: np.ndarray) -> np.ndarray:
        """``rfft2`` of the open views on the FFT grid: ``(n_open, P_y, P_x//2 + 1)``."""
        views = light_field[self.cells[:, 0], self.cells[:, 1]]
        return sfft.rfft2(views, s=self.fft_shape, workers=thread_count())

    def from_spectrum(self, spectrum: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`to_spectrum` onto the light-field grid (closed cells zero)."""
        views = sfft.irfft2(spectrum, s=self.fft_shape, workers=thread_count())
        out = np.zeros(self.shape_in)
        out[self.cells[:, 0], self.cells[:, 1]] = views[:, :self.grid[0], :self.grid[1]]
        return out

    def spectral_forward(self, spectrum: np.ndarray) -> np.ndarray:
        r"""Per frequency ``S(f) = A(f) L(f)``: ``(n_open, P_y, P_xr) -> (N, P_y, P_xr)``.

        ``A(f)[i, (q,p)] = w_i / n_open * Ky[i,q](f_y) * Kx[i,p](f_x)``; contracted one
        view row at a time (the x kernels first, then the row's y kernel).
        """
        out = np.zeros((self.plane_distances.size, *spectrum.shape[1:]), dtype=complex)
        for q, rows, ps in self.view_rows:
            partial = np.einsum("ipx,pyx->iyx", self.kernel_spectra_x[:, ps], spectrum[rows], optimize=True)
            out += self.kernel_spectra_y[:, q, :, None] * partial
        return out

    def spectral_adjoint(self, spectrum: np.ndarray) -> np.ndarray:
        """Per frequency ``A(f)^H S(f)``: ``(N, P_y, P_xr) -> (n_open, P_y, P_xr)``."""
        out = np.empty((len(self.cells), *spectrum.shape[1:]), dtype=complex)
        kx = self.kernel_spectra_x.conj()
        for q, rows, ps in self.view_rows:
            along_y = self.kernel_spectra_y[:, q, :, None].conj() * spectrum
            out[rows] = np.einsum("ipx,iyx->pyx", kx[:, ps], along_y, optimize=True)
        return out

    @cached_property
    def gram(self) -> np.ndarray:
        r"""``G(f) = A(f) A(f)^H`` for every frequency: ``(P_y, P_xr, N, N)``, Hermitian.

        Separable sums: ``G_ij = sum_q Ky_iq conj(Ky_jq) sum_{p open in row q} Kx_ip conj(Kx_jp)``.
        Computed once per operator and cached.
        """
        n = self.plane_distances.size
        g = np.zeros((self.fft_shape[0], self.kernel_spectra_x.shape[-1], n, n), dtype=complex)
        for q, _, ps in self.view_rows:
            kx = self.kernel_spectra_x[:, ps]
            gx = np.einsum("ipx,jpx->xij", kx, kx.conj())
            gy = self.kernel_spectra_y[:, q, None, :] * self.kernel_spectra_y[None, :, q, :].conj()    # (i, j, y)
            g += gy.transpose(2, 0, 1)[:, None] * gx[None]
        return g

    @cached_property
    def gram_eigen(self) -> tuple[np.ndarray, np.ndarray]:
        """Eigen-decomposition ``(sigma, U)`` of every frequency's Gram matrix :attr:`gram` (cached)."""
        return np.linalg.eigh(self.gram)

    def norm_squared(self, iterations: int = 30, rng: int = 0) -> float:
        r""":math:`\|A\|^2`, read off the spectrum for free (``iterations`` and ``rng`` are unused).

        Every kernel is non-negative and sums to one, so :math:`|A(f)| \le A(0)` entry by
        entry and :math:`\|A\|^2 \le \|A(0)\|^2 = \|w\|^2 / n_{open}` (the zero-boundary
        operator is a restriction of the circulant one), with equality for a uniform light
        field far from the edges: an upper bound, which is what a step size needs.
        """
        return float(np.sum(self.weights**2)) / self.camera.n_open

    def extended_spectrum(self, data: np.ndarray, *, mode: str = "symmetric") -> np.ndarray:
        """``rfft2`` of a stack extended from its interior onto the FFT grid: ``(N, P_y, P_xr)``.

        ``mode="symmetric"`` mirrors the stack at its edges (continuous, so the wrap-around seam
        lies outside the field of view): what :func:`~focalstack.recon.solvers.direct` and
        :func:`~focalstack.recon.priors.layers` solve. ``mode="edge"`` repeats each plane's edge
        pixels outwards instead: a mirror image has the mirrored parallax (disparity ``-s`` for a
        layer at ``s``), which the disparity layers of :func:`~focalstack.recon.priors.prior` can
        explain only by weighting the nearest layers of the range, and repeated edges have no
        parallax across the edge. Measured (max RE): full-size disks 0.097 mirrored, 0.054 ramped
        to zero; demo disks 0.040 for both and for edges; a bright-edged synthetic scene 0.18
        mirrored, 0.86 ramped to zero, 0.13 with edges. On ``direct`` and ``layers`` anything but
        the mirror measured worse (demo: 0.066 against 0.053).
        """
        if self.boundary == "zero":
            m = self.margin
            pads = [(0, 0)] + [(m, size - n - m) for size, n in zip(self.fft_shape, data.shape[1:])]
            if mode not in ("symmetric", "edge"):
                raise FocalstackError(f"extension mode must be 'symmetric' or 'edge', got {mode!r}")
            data = np.pad(data, pads, mode=mode)
        return sfft.rfft2(data, workers=thread_count())

    def layer_basis(self, disparities: np.ndarray | None = None) -> LayerBasis:
        """The :class:`~focalstack.recon.layers.LayerBasis` of disparity layers on this operator's grid, cached.

        ``disparities`` default to :func:`~focalstack.recon.layers.layer_disparities` of the
        camera. One basis is kept at a time (it is the size of ``N x K`` spectra), so the colour
        channels of one stack, which share the operator, build it once.
        """
        d = layer_disparities(self.camera) if disparities is None else np.asarray(disparities, dtype=float)
        key = d.tobytes()
        if self._layer_basis is None or self._layer_basis[0] != key:
            self._layer_basis = (key, LayerBasis(self, d))
        return self._layer_basis[1]

    def reference_views(self, data: np.ndarray) -> np.ndarray:
        """:func:`reference_views` of the plane with the least shear divided by its weight: the light field
        with no depth that explains that plane of ``data`` (shape ``shape_out``) exactly; shape ``shape_in``."""
        y = self.check_data(data)
        index = int(np.argmin(np.abs(self.shears)))
        pad = (self.grid[0] - y.shape[1]) // 2
        return reference_views(y[index] / self.weights[index], self.camera.open_cells, pad)

    def embed(self, stack: np.ndarray) -> np.ndarray:
        """Place a stack on the FFT grid: the interior at offset ``margin``, the rest zero."""
        if self.boundary == "periodic":
            return stack
        out = np.zeros((stack.shape[0], *self.fft_shape))
        out[self.interior] = stack
        return out

    def stack_of_spectrum(self, spectrum: np.ndarray) -> np.ndarray:
        """The stack on the measured pixels from its spectrum on the FFT grid, ``(N, P_y, P_xr)``: the inverse
        of :meth:`extended_spectrum` on the interior."""
        stack = sfft.irfft2(spectrum, s=self.fft_shape, workers=thread_count())
        return stack if self.boundary == "periodic" else stack[self.interior]

    # ------------------------------------------------------------------ LinearOperator
    def _forward(self, x: np.ndarray) -> np.ndarray:
        return self.stack_of_spectrum(self.spectral_forward(self.to_spectrum(x)))

    def _adjoint(self, y: np.ndarray) -> np.ndarray:
        spectrum = sfft.rfft2(self.embed(y), s=self.fft_shape, workers=thread_count())
        return self.from_spectrum(self.spectral_adjoint(spectrum))

    def __repr__(self) -> str:
        return (f"FocalStackOperator({self.plane_distances.size} planes, views {self.camera.views}, "
                f"margin {self.margin}, boundary {self.boundary!r}, aperture {self.aperture!r}, stack grid {self.stack_grid!r}, "
                f"shape_in={self.shape_in}, "
                f"shape_out={self.shape_out})")


def refocus_operator(camera: Camera, image_distance: float, *, margin: int | None = None,
                     boundary: str = "zero") -> FocalStackOperator:
    """The image a single virtual plane at ``image_distance`` [m] would record, weight 1.

    Output shape ``(1, n_y, n_x)``; ``margin`` must match the light field's margin
    (``None``: the margin this plane's shear needs).
    """
    return FocalStackOperator(camera, margin=margin, plane_distances=[image_distance], weights=[1.0],
                              boundary=boundary)
