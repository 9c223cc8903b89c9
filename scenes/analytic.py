r"""The analytic light field of a ``disks`` scene: no Mitsuba, what the studies and tests use.

The radiance of the disks (:func:`focalstack.scenes.disks.disk_radiance`) is carried
through the thin-lens geometry of ``DESIGN.md`` section 2 into ``L[v, u, y, x]`` on the
reference plane, averaged over each pixel and aperture cell by supersampling.

Ray geometry: the stored ray through reference-plane point ``x`` and aperture point ``u``
crosses the image plane ``F_o`` of an object at distance ``z`` (``1/F_o = 1/f - 1/z``) at
``s = alpha x + (alpha - 1) u``, ``alpha = F_o / F_ref``, which is the scene-frame point
``X = s z / F_o`` (and ``Y = -s_y z / F_o``: stored rows grow downwards, the scene's ``y``
upwards). The nearest disk the ray meets is the one seen; the background is black.
"""

from __future__ import annotations

import numpy as np

from focalstack import checks
from focalstack.camera import Camera, required_margin
from focalstack.errors import FocalstackError
from focalstack.scenes.disks import disk_radiance


def lightfield_rays(camera: Camera, margin: int, supersample: int):
    """Sub-sample offsets of the rect basis: ``s`` per pixel axis and per cell axis, centred.

    Returns ``(x, y, offsets)``: supersampled reference-plane coordinates of the grid with
    ``margin`` [m] (``n s`` values per axis) and the ``s`` cell offsets in units of ``du``.
    """
    s = int(supersample)
    offsets = (np.arange(s) + 0.5) / s - 0.5
    ny, nx = camera.resolution
    dx = camera.pixel_pitch

    def axis(n: int) -> np.ndarray:
        centres = dx * (np.arange(n + 2 * margin) - (n + 2 * margin - 1) / 2)
        return (centres[:, None] + dx * offsets[None, :]).ravel()

    return axis(nx), axis(ny), offsets


def analytic_lightfield(scene, *, margin: int | None = None, supersample: int = 3) -> np.ndarray:
    r"""The light field of a ``disks`` scene, ``L[v, u, y, x]`` on the reference plane, float64.

    Each sample is the mean over ``supersample^4`` rays (``s x s`` in the pixel, ``s x s``
    in the aperture cell) of the radiance of the nearest disk the ray meets; closed cells
    are zero. ``margin`` defaults to :func:`focalstack.recon.operators.required_margin`.
    """
    if scene.builder != "disks":
        raise FocalstackError(f"the analytic source needs a disks scene, {scene.name!r} is built by "
                              f"{scene.builder!r}: use source='render'")
    cam = scene.camera
    margin = required_margin(cam) if margin is None else int(margin)
    s = checks.integer("supersample", supersample, minimum=1)
    xs, ys, offsets = lightfield_rays(cam, margin, s)
    f, f_ref = cam.focal_length, cam.reference_distance
    disks = sorted(scene.objects["disks"], key=lambda d: d["distance"])  # nearest first: it hides the others
    ny, nx = len(ys) // s, len(xs) // s
    out = np.zeros((*cam.views, ny, nx))
    for q, p in np.argwhere(cam.open_cells):
        total = np.zeros((len(ys), len(xs)))
        for dv in offsets:
            for du in offsets:
                u = cam.u_coords[p] + du * cam.du
                v = cam.v_coords[q] + dv * cam.du
                seen = np.zeros(total.shape, dtype=bool)
                for disk in disks:
                    z = disk["distance"]
                    # X = z x / F_ref + (z / F_ref - z / f + 1) u, and Y with the row axis flipped.
                    tilt = z / f_ref - z / f + 1.0
                    X = (z * xs / f_ref + tilt * u)[None, :] - disk["center"][0]
                    Y = -(z * ys / f_ref + tilt * v)[:, None] - disk["center"][1]
                    inside = (X**2 + Y**2 <= disk["radius"] ** 2) & ~seen
                    radiance = disk_radiance(disk, np.broadcast_to(X, total.shape), np.broadcast_to(Y, total.shape))
                    total += np.where(inside, radiance, 0.0)
                    seen |= inside
        out[q, p] = total.reshape(ny, s, nx, s).mean(axis=(1, 3)) / s**2
    return out
