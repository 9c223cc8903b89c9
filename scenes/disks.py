"""The ``disks`` scene kind: patterned Lambertian disks facing the lens on black (the original study's scene).

:func:`validate_disks`, :func:`disk_radiance` and :func:`disk_texture` are NumPy;
:func:`disks` needs the Mitsuba variant to be set.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from focalstack import checks
from focalstack.camera import Camera
from focalstack.checks import check_keys
from focalstack.scenes.frame import check_bounds, to_world
from focalstack.scenes.scene import Scene
from focalstack.scenes.tables import table_list

#: Polar texels of the disk pattern: the half-plane boundary ``x = -y`` lies at the
#: angles 3/8 and 7/8 of a turn, on texel edges of 8 angular rows.
DISK_ANGULAR_TEXELS = 8
#: Radial texels when the ring edges do not fall on a finer exact grid (texel ``R/8192``).
DISK_MAX_RADIAL_TEXELS = 8192


def validate_disks(tables: dict[str, Any], camera: Camera) -> dict[str, Any]:
    """``[[disks]]``: ``center = [x, y]``, ``distance``, ``radius``, ``ring_periods``, ``radiance``.

    ``ring_periods = [P_a, P_b]`` [m] are the ring periods of the half ``x > -y``
    and of the other half, ``radiance = [L_0, L_1]`` the radiance between and on
    the rings (see :func:`disk_radiance`); ``name`` is optional.
    """
    checked = []
    for i, d in enumerate(table_list("disks", tables.get("disks"))):
        where = f"disks[{i}]"
        check_keys(where, d, ("name", "center", "distance", "radius", "ring_periods", "radiance"),
                   ("center", "distance", "radius", "ring_periods"))
        disk = {
            "name": str(d.get("name", f"disk{i}")),
            "center": checks.vector(f"{where}.center", d["center"], 2),
            "distance": checks.number(f"{where}.distance", d["distance"], low=0.0),
            "radius": checks.number(f"{where}.radius", d["radius"], low=0.0),
            "ring_periods": checks.vector(f"{where}.ring_periods", d["ring_periods"], 2, low=0.0),
            "radiance": checks.vector(f"{where}.radiance", d.get("radiance", [1.0, 2.0]), 2, low=0.0,
                                      low_inclusive=True),
        }
        (cx, cy), r, z = disk["center"], disk["radius"], disk["distance"]
        check_bounds(where, camera, (cx - r, cy - r, z), (cx + r, cy + r, z))
        checked.append(disk)
    return {"disks": checked}


def disk_radiance(disk: Mapping[str, Any], x: np.ndarray, y: np.ndarray) -> np.ndarray:
    r"""Emitted radiance of a disk at offsets ``(x, y)`` [m] from its centre (viewer's frame).

    .. math:: L = L_0 + (L_1 - L_0)\,[\cos(2\pi r / P) > 0], \quad
              P = P_a \text{ where } x > -y, \text{ else } P_b,

    with ``r = sqrt(x^2 + y^2)``, and 0 outside the radius. The original study's
    disks have ``P_a = 2 mm``, ``P_b = 3 mm``, ``L_0 = 1``, ``L_1 = 2``.
    """
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    r = np.hypot(x, y)
    period = np.where(x > -y, *disk["ring_periods"])
    low, high = disk["radiance"]
    on_ring = np.cos(2 * np.pi * r / period) > 0
    return np.where(r <= disk["radius"], np.where(on_ring, high, low), 0.0)


def radial_texels(radius: float, periods: tuple[float, float]) -> int:
    """Fewest radial texels that put every ring edge on a texel edge, else the maximum.

    The edges ``cos(2 pi r/P) = 0`` lie at ``r = P (k + 1/4)`` and ``P (k + 3/4)``;
    with them on texel edges, nearest lookup at texel centres is exact.
    """
    edges = np.concatenate([np.arange(P / 4, radius, P / 2) for P in periods]) / radius
    scaled = np.arange(1, DISK_MAX_RADIAL_TEXELS + 1)[:, None] * edges
    exact = np.flatnonzero(np.all(np.abs(scaled - np.round(scaled)) < 1e-6, axis=1))
    return int(exact[0]) + 1 if exact.size else DISK_MAX_RADIAL_TEXELS


def disk_texture(disk: Mapping[str, Any]) -> np.ndarray:
    """The disk's radiance on Mitsuba's polar ``(u, v) = (r/R, angle/2 pi)`` grid, ``T[v, u]``.

    Mitsuba's ``disk`` shape reads a bitmap at ``row = floor(v n_v)``, ``column =
    floor(u n_u)``; :func:`disks` orients the shape so that its local axes are the
    viewer's ``x`` and ``y``. Each texel holds :func:`disk_radiance` at its centre.
    For the shipped disks (32 radial x 8 angular texels; ring edges every 0.25 mm)
    no texel straddles an edge, so the texture is the exact pattern; periods without
    such a grid get texels of ``R/8192`` (1 um for ``R = 8 mm``), far below the
    camera's pixel footprint ``dx z / F_ref`` of about 80 um on the disks.
    """
    n_u, n_v = radial_texels(disk["radius"], disk["ring_periods"]), DISK_ANGULAR_TEXELS
    r = (np.arange(n_u) + 0.5) / n_u * disk["radius"]
    phi = (np.arange(n_v) + 0.5) / n_v * 2 * np.pi
    return disk_radiance(disk, np.outer(np.cos(phi), r), np.outer(np.sin(phi), r)).astype(np.float32)


def disks(scene: "Scene") -> dict[str, Any]:
    """Patterned Lambertian ``area`` emitters on black, one-sided ``disk`` shapes facing the lens.

    The unit disk faces local ``+z``; ``diag(-R, R, -R)`` turns it to face ``-z``
    (the lens) and maps its local ``(x, y)`` to world ``(-R x, R y)``, that is
    scene-frame ``(R x, R y)``: the polar texture angle is the viewer's angle.
    """
    import mitsuba as mi

    entries = {}
    for d in scene.objects["disks"]:
        r = d["radius"]
        centre = to_world([*d["center"], d["distance"]])
        texture = {"type": "bitmap", "bitmap": mi.Bitmap(disk_texture(d)), "raw": True,
                   "filter_type": "nearest", "wrap_mode": "clamp"}
        entries[d["name"]] = {
            "type": "disk",
            "to_world": mi.ScalarTransform4f().translate(centre.tolist()).scale([-r, r, -r]),
            "emitter": {"type": "area", "radiance": texture},
            "bsdf": {"type": "diffuse", "reflectance": {"type": "uniform", "value": 0.0}},
        }
    return entries
