r"""Physical-grid stacks onto the reference field of view (the first step of the data path).

Every physical plane carries the same pixels (pitch ``dx``), so plane ``i`` at image
distance ``F_i`` sees a field of view ``F_ref/F_i`` times wider than the reference
plane: its pixel centred at ``x_j`` on the plane corresponds to ``(F_ref/F_i) x_j`` on
the reference grid (``DESIGN.md`` section 3). The synthetic-focal-length model of
:mod:`focalstack.recon.operators` wants every plane on the reference pixels, so each plane is

1. scaled by ``M_i = F_ref/F_i`` about the optical axis: physical pixel ``j`` covers
   ``[M_i (x_j - dx/2), M_i (x_j + dx/2)]`` on the reference grid, and
2. box-resampled: reference pixel ``k`` gets the area-weighted mean of the physical
   pixels overlapping ``[x_k - dx/2, x_k + dx/2]`` (exact for a piecewise-constant
   image, conserving the integral; separable in ``x`` and ``y``), which crops it to
   the reference field of view.

Values are mean signal per pixel, so a uniform plane ``S_i = w_i`` stays ``w_i``. The
resampled planes integrate over ``dx / M_i`` of the physical plane instead of
``dx``; that residual blur of at most one physical pixel is the model error of this
step (a ``matched``-grid render has none).

A plane behind the reference plane (``M_i < 1``, possible when the reference is not
the last plane) sees a narrower field than the reference grid: its image covers
``M_i n`` of the ``n`` reference pixels. A border pixel that is only partly covered
gets the mean over its covered part (the row of the resampling matrix is
renormalised, so a uniform plane stays uniform, but that pixel integrates over less
than ``dx``). Once ``n (1 - M_i) / 2 >= 1`` whole border pixels receive no light at
all; there is no value to give them, so the stack is refused with a
:class:`~focalstack.errors.FocalstackError` instead (render it on the ``matched`` grid, or
take the last plane as reference).
"""

from __future__ import annotations

import numpy as np

from focalstack.errors import FocalstackError
from focalstack.files import FocalStack


def _overlap(n: int, magnification: float, *, rate: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """``O[k, j]``: length (in ``dx``) shared by reference pixel ``k`` and physical pixel ``j``; with ``rate``, also
    ``dO[k, j]/dM`` (each physical edge ``M e`` that bounds the shared length moves at ``e``)."""
    edges = np.arange(n + 1) - n / 2
    ref_lo, ref_hi = edges[:-1, None], edges[1:, None]
    phys_lo, phys_hi = magnification * edges[None, :-1], magnification * edges[None, 1:]
    overlap = np.clip(np.minimum(ref_hi, phys_hi) - np.maximum(ref_lo, phys_lo), 0.0, None)
    if not rate:
        return overlap
    moving = np.where(phys_hi < ref_hi, edges[None, 1:], 0.0) - np.where(phys_lo > ref_lo, edges[None, :-1], 0.0)
    return overlap, np.where(overlap > 0, moving, 0.0)


def uncovered_pixels(n: int, magnification: float) -> int:
    r"""Reference pixels on each side that a plane of magnification ``M`` leaves without any light.

    The plane's image spans ``[-M n/2, M n/2]`` (in ``dx`` about the axis), so the pixels
    ``k`` with ``k + 1 - n/2 <= -M n/2`` get nothing: :math:`\lfloor n (1 - M)/2 \rfloor`
    of them, 0 for ``M >= 1``.
    """
    # Counted on the overlap itself, so that it agrees with box_resampling_matrix to the last bit.
    return int(np.count_nonzero(_overlap(n, magnification).sum(axis=1) == 0)) // 2


def box_resampling_matrix(n: int, magnification: float) -> np.ndarray:
    r"""``R[k, j]``: weight of physical pixel ``j`` in reference pixel ``k`` (rows sum to 1).

    With pixel edges in units of ``dx`` about the axis, physical pixel ``j`` spans
    ``M [j - n/2, j + 1 - n/2]`` and reference pixel ``k`` spans ``[k - n/2, k + 1 - n/2]``;
    ``R[k, j]`` is their overlap divided by the covered part of pixel ``k`` (a partly covered
    border pixel, ``M < 1``, gets the mean over its covered part).

    Raises
    ------
    FocalstackError
        When ``M < 1`` leaves whole border pixels uncovered (:func:`uncovered_pixels`):
        their rows would be 0/0.
    """
    overlap = _overlap(n, magnification)
    covered = overlap.sum(axis=1, keepdims=True)
    if not covered.all():
        raise FocalstackError(f"magnification {magnification:.4g} leaves {np.count_nonzero(covered == 0) // 2} "
                              f"of {n} reference pixels on each side without any physical pixel")
    return overlap / covered


def to_reference_grid(stack: FocalStack) -> FocalStack:
    """A ``physical``-grid stack resampled onto the reference field of view (``grid = "matched"``).

    A ``matched`` stack is returned unchanged. The result records the step under
    ``extra["resampled"]``.

    Raises
    ------
    FocalstackError
        When a plane behind the reference plane leaves border pixels of the reference
        grid uncovered (see the module docstring).
    """
    if stack.grid == "matched":
        return stack
    cam = stack.camera
    ny, nx = cam.resolution
    data = np.asarray(stack.data, dtype=np.float64)
    for i, magnification in enumerate(cam.magnifications):
        missing = max(uncovered_pixels(ny, magnification), uncovered_pixels(nx, magnification))
        if missing:
            raise FocalstackError(
                f"plane {i + 1} at {cam.plane_distances[i] * 1e3:.4f} mm lies behind the reference plane "
                f"({cam.reference_distance * 1e3:.4f} mm, F_ref/F_i = {magnification:.4g}): on the physical grid it "
                f"leaves up to {missing} border pixel(s) on each side of the {ny} x {nx} reference grid without light; "
                f"render with --grid matched or take the last plane as reference")
    out = np.empty(data.shape)
    variance_factors = []
    for i, magnification in enumerate(cam.magnifications):
        ry = box_resampling_matrix(ny, magnification)
        rx = box_resampling_matrix(nx, magnification)
        # Separable: optimize=True contracts one axis at a time (matrix products, milliseconds); without it a
        # three-operand einsum loops naively (DESIGN.md section 8).
        out[i] = np.einsum("ky,yx...,jx->kj...", ry, data[i], rx, optimize=True)
        # White noise of variance s^2 leaves the box average with variance s^2 sum_j R[k, j]^2 per pixel.
        variance_factors.append(float((ry**2).sum(axis=1).mean() * (rx**2).sum(axis=1).mean()))
    note = {"from": "physical", "method": "box (pixel-area exact), scaled by F_ref/F_i about the axis",
            "magnifications": cam.magnifications.tolist(), "noise_variance_factors": variance_factors}
    return FocalStack(out, cam, "matched", stack.provenance, {**stack.extra, "resampled": note})


def sinc_derivative(t: np.ndarray) -> np.ndarray:
    r""":math:`\frac{d}{dt}\mathrm{sinc}(t) = (\cos\pi t - \mathrm{sinc}\,t)/t` of NumPy's normalised sinc
    (0 at ``t = 0``)."""
    t = np.asarray(t, dtype=float)
    safe = np.where(t != 0, t, 1.0)
    return np.where(t != 0, (np.cos(np.pi * safe) - np.sinc(safe)) / safe, 0.0)


def resampling_transfer(n: int, magnification: float, frequencies: np.ndarray, keep: slice = slice(None), *,
                        derivative: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    r"""Mean transfer function of :func:`box_resampling_matrix` over pixels ``keep`` (default all ``n``).

    A physical pixel of a plane with magnification ``M`` averages the image over ``M`` reference
    pixels and the resampling averages those again, so a reference pixel ``k`` answers
    :math:`e^{2\pi i f x}` with :math:`\mathrm{sinc}(Mf) \sum_j R_{kj} e^{2\pi i f c_j}` against the
    model's :math:`\mathrm{sinc}(f)\,e^{2\pi i f x_k}` (``c_j = M x_j`` the physical pixel's centre). The ratio,
    averaged over the kept pixels (real part: the grids are symmetric about the axis), is 1 for
    ``M = 1`` and about :math:`\mathrm{sinc}(Mf)` once the grids' phase drifts across the kept pixels.
    ``frequencies`` in cycles per reference pixel. With ``derivative``, also its derivative in ``M``
    (the overlaps' edges, the centres and the physical pixel's sinc all move with ``M``; exact between the
    magnifications at which two pixel edges meet, where the overlap has a kink).
    """
    r = box_resampling_matrix(n, magnification)[keep]     # refuses a magnification that leaves pixels unlit
    x = np.arange(n) - (n - 1) / 2
    f = np.asarray(frequencies, dtype=float)
    inward = np.exp(-2j * np.pi * np.outer(x[keep], f))
    outward = np.exp(2j * np.pi * np.outer(magnification * x, f))
    # sum_j R_kj exp(2 pi i f (c_j - x_k)), averaged over k: one matrix product per axis.
    response = (inward * (r @ outward)).mean(axis=0).real
    valid = np.abs(np.sinc(f)) > 1e-6
    model = np.where(valid, np.sinc(f), 1.0)
    ratio = np.where(valid, np.sinc(magnification * f) * response / model, 0.0)
    if not derivative:
        return ratio
    overlap, rate = _overlap(n, magnification, rate=True)
    covered = overlap.sum(axis=1, keepdims=True)
    r_rate = (rate / covered - overlap * rate.sum(axis=1, keepdims=True) / covered**2)[keep]   # d(O / covered)
    response_rate = (inward * (r_rate @ outward + r @ (outward * 2j * np.pi * np.outer(x, f)))).mean(axis=0).real
    ratio_rate = (f * sinc_derivative(magnification * f) * response
                  + np.sinc(magnification * f) * response_rate) / model
    return ratio, np.where(valid, ratio_rate, 0.0)


def axis_transfers(magnifications: np.ndarray, n: int, frequencies: np.ndarray, keep: slice = slice(None), *,
                   derivative: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """:func:`resampling_transfer` along one axis of ``n`` pixels for every plane, ``(N, F)``; a plane of
    magnification 1 (the reference plane, not resampled) gets 1 (and a derivative of 0: its magnification
    ``F_ref/F_ref`` does not change). With ``derivative``, also the derivatives in ``M``."""
    m = np.asarray(magnifications, dtype=float)
    f = np.asarray(frequencies, dtype=float)
    values, rates = np.ones((m.size, f.size)), np.zeros((m.size, f.size))
    for i in np.flatnonzero(np.abs(m - 1.0) > 1e-12):
        if derivative:
            values[i], rates[i] = resampling_transfer(n, float(m[i]), f, keep, derivative=True)
        else:
            values[i] = resampling_transfer(n, float(m[i]), f, keep)
    return (values, rates) if derivative else values


def plane_transfers(magnifications: np.ndarray, resolution: tuple[int, int], fy: np.ndarray, fx: np.ndarray, *,
                    keep: tuple[slice, slice] = (slice(None), slice(None))) -> np.ndarray:
    """:func:`resampling_transfer` of every plane of a physical-grid stack on a frequency grid: ``(N, F_y, F_x)``.

    ``magnifications`` are the planes' ``F_ref / F_i`` on a ``resolution`` = ``(n_y, n_x)`` grid, averaged
    over the pixels ``keep`` per axis (:func:`axis_transfers`); a plane of magnification 1 (the reference
    plane) is not resampled and gets 1. ``fy``, ``fx`` in cycles per reference pixel.
    """
    (ny, nx), (keep_y, keep_x) = resolution, keep
    return axis_transfers(magnifications, ny, fy, keep_y)[:, :, None] \
        * axis_transfers(magnifications, nx, fx, keep_x)[:, None, :]
