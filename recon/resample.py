r"""Physical-grid stacks onto the reference field of view (the first step of the data path).

Every physical plane carries the same pixels (pitch ``dx``), so plane ``i`` at image
distance ``F_i`` sees a field of view ``F_ref/F_i`` times wider than the reference
plane: its pixel centred at ``x_j`` on the plane corresponds to ``(F_ref/F_i) x_j`` on
the reference grid (``DESIGN.md`` section 3). The synthetic-focal-length model of
:mod:`recon.operators` wants every plane on the reference pixels, so each plane is

1. scaled by ``M_i = F_ref/F_i`` about the optical axis: physical pixel ``j`` covers
   ``[M_i (x_j - dx/2), M_i (x_j + dx/2)]`` on the reference grid, and
2. box-resampled: reference pixel ``k`` gets the area-weighted mean of the physical
   pixels overlapping ``[x_k - dx/2, x_k + dx/2]`` (exact for a piecewise-constant
   image, conserving the integral; separable in ``x`` and ``y``), which crops it to
   the reference field of view.

Values are mean signal per pixel, so a uniform plane ``S_i = w_i`` stays ``w_i``. The
resampled planes integrate over ``dx / M_i`` of the physical plane instead of
``dx``; that residual blur of at most one physical pixel is the model error of this
step (a ``matched``-grid render has none). A plane behind the reference plane
(``M_i < 1``) cannot fill the reference field: its outer pixels average over the
covered part only.
"""

from __future__ import annotations

import numpy as np

from .files import FocalStack


def box_resampling_matrix(n: int, magnification: float) -> np.ndarray:
    r"""``R[k, j]``: weight of physical pixel ``j`` in reference pixel ``k`` (rows sum to 1).

    With pixel edges in units of ``dx`` about the axis, physical pixel ``j`` spans
    ``M [j - n/2, j + 1 - n/2]`` and reference pixel ``k`` spans ``[k - n/2, k + 1 - n/2]``;
    ``R[k, j]`` is their overlap divided by the covered part of pixel ``k``.
    """
    edges = np.arange(n + 1) - n / 2
    ref_lo, ref_hi = edges[:-1, None], edges[1:, None]
    phys_lo, phys_hi = magnification * edges[None, :-1], magnification * edges[None, 1:]
    overlap = np.clip(np.minimum(ref_hi, phys_hi) - np.maximum(ref_lo, phys_lo), 0.0, None)
    return overlap / overlap.sum(axis=1, keepdims=True)


def to_reference_grid(stack: FocalStack) -> FocalStack:
    """A ``physical``-grid stack resampled onto the reference field of view (``grid = "matched"``).

    A ``matched`` stack is returned unchanged. The result records the step under
    ``extra["resampled"]``.
    """
    if stack.grid == "matched":
        return stack
    cam = stack.camera
    ny, nx = cam.resolution
    data = np.asarray(stack.data, dtype=np.float64)
    out = np.empty(data.shape)
    for i, magnification in enumerate(cam.magnifications):
        ry = box_resampling_matrix(ny, magnification)
        rx = box_resampling_matrix(nx, magnification)
        out[i] = np.einsum("ky,yx...,jx->kj...", ry, data[i], rx)
    note = {"from": "physical", "method": "box (pixel-area exact), scaled by F_ref/F_i about the axis",
            "magnifications": cam.magnifications.tolist()}
    return FocalStack(out, cam, "matched", stack.provenance, {**stack.extra, "resampled": note})
