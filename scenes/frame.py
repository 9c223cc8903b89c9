"""The scene frame: where a scene-file point sits in Mitsuba's world, and what the camera can see of it.

Scene files describe objects as seen by a person behind the camera: ``x`` right, ``y``
up, ``z`` in front of the lens, metres. Mitsuba's world is the camera frame of
``DESIGN.md`` section 2, right-handed with ``+z`` along the optical axis and ``+y`` up,
so a scene point ``(x, y, z)`` sits at world ``(-x, y, z)`` (:func:`to_world`).
:func:`mitsuba_mesh` needs the Mitsuba variant to be set; the rest is NumPy.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from focalstack.camera import Camera
from focalstack.errors import FocalstackError
from focalstack.placement import image_distance

if TYPE_CHECKING:
    import trimesh


def to_world(points: Any) -> np.ndarray:
    """Scene-file points ``(x, y, z)`` (viewer's right, up, depth) to Mitsuba world ``(-x, y, z)``."""
    return np.asarray(points, dtype=float) * np.array([-1.0, 1.0, 1.0])


def visible_half_width(camera: Camera, z: float) -> tuple[float, float]:
    r"""Half-widths ``(h_y, h_x)`` [m] of the region at object distance ``z`` that reaches any plane.

    A point at lateral offset ``x`` images at ``-x F_z/z`` (``F_z = 1/(1/f - 1/z)``);
    a ray through aperture point ``a`` meets plane ``F`` at ``-x F/z + a (1 - F/F_z)``,
    so some ray lands on the plane's half-width ``W/2`` iff
    :math:`|x| \le (z/F) (W/2 + (D/2) |1 - F/F_z|)`. The widest plane counts.
    """
    f_z = float(image_distance(camera.focal_length, z))
    out = []
    for n in camera.resolution:
        half = n * camera.pixel_pitch / 2
        out.append(max(z / F * (half + camera.aperture_diameter / 2 * abs(1 - F / f_z))
                       for F in camera.plane_distances))
    return out[0], out[1]


def check_bounds(where: str, camera: Camera, lower: Any, upper: Any) -> None:
    """Refuse an object (axis-aligned bounds, scene frame, metres) the camera cannot image.

    It must lie beyond the focal length, inside ``camera.working_range`` when the
    camera has one, and not entirely outside the visible field.
    """
    (x0, y0, z0), (x1, y1, z1) = lower, upper
    if z0 <= 0:
        raise FocalstackError(f"{where} reaches z = {z0:.4g} m: it lies behind the lens (z must be > 0)")
    if z0 <= camera.focal_length:
        raise FocalstackError(f"{where} reaches z = {z0:.4g} m, inside the focal length "
                              f"{camera.focal_length:.4g} m: the lens forms no real image of it")
    if camera.working_range is not None:
        near, far = camera.working_range
        if z0 < near or z1 > far:
            raise FocalstackError(f"{where} spans z = {z0:.4g} to {z1:.4g} m, outside the working range "
                                  f"[{near:.4g}, {far:.4g}] m")
    h_y, h_x = visible_half_width(camera, z1)
    if x0 > h_x or x1 < -h_x or y0 > h_y or y1 < -h_y:
        raise FocalstackError(f"{where} lies entirely outside the field of view (|x| <= {h_x:.4g} m, "
                              f"|y| <= {h_y:.4g} m at z = {z1:.4g} m): check its units and signs")


def mitsuba_mesh(name: str, mesh: "trimesh.Trimesh", bsdf: dict[str, Any]) -> Any:
    """A ``mi.Mesh`` of a scene-frame trimesh, mirrored to the world frame."""
    import mitsuba as mi

    # x -> -x is a reflection: reverse each triangle's corners to keep its front side outward.
    order = mesh.faces[:, ::-1].ravel()
    positions = to_world(mesh.vertices[order])
    normals = to_world(mesh.vertex_normals[order])
    props = mi.Properties()
    props["bsdf"] = mi.load_dict(bsdf)
    out = mi.Mesh(name, len(order), len(order) // 3, props, has_vertex_normals=True, has_vertex_texcoords=True)
    params = mi.traverse(out)
    params["vertex_positions"] = mi.Float(positions.astype(np.float32).ravel())
    params["vertex_normals"] = mi.Float(normals.astype(np.float32).ravel())
    params["vertex_texcoords"] = mi.Float(np.asarray(mesh.visual.uv, np.float32)[order].ravel())
    params["faces"] = mi.UInt32(np.arange(len(order), dtype=np.uint32))
    params.update()
    return out
