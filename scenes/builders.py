"""Scene builders: one per scene kind, from validated object tables to Mitsuba entries.

Each :class:`Builder` names the top-level tables of its kind, checks them
(``validate(tables, camera) -> objects``: lengths in metres, the scene-file frame of
a person behind the camera, ``x`` right, ``y`` up, ``z`` in front of the lens) and
turns the checked objects into ``mi.load_dict`` entries (``build(scene) -> dict``).
Mitsuba's world is the camera frame of ``DESIGN.md`` section 2, right-handed with
``+z`` along the optical axis and ``+y`` up, so a scene point ``(x, y, z)`` sits at
world ``(-x, y, z)`` (:func:`to_world`).

``build`` needs the Mitsuba variant to be set already; ``validate`` and the NumPy
and trimesh helpers (:func:`disk_texture`, :func:`texture_image`,
:func:`room_meshes`) do not import Mitsuba.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable, Mapping

import numpy as np

from ..recon.camera import Camera, check_keys
from ..recon.errors import FocalstackError
from ..recon.placement import image_distance

if TYPE_CHECKING:
    import trimesh

    from . import Scene


@dataclass(frozen=True)
class Builder:
    """A scene kind: the tables it reads, how they are checked, how they are built."""

    tables: tuple[str, ...]
    validate: Callable[[dict[str, Any], Camera], dict[str, Any]]
    build: Callable[["Scene"], dict[str, Any]]


# ---------------------------------------------------------------------- value checks
def _number(where: str, value: Any, *, low: float | None = 0.0, high: float | None = None,
            inclusive: bool = False) -> float:
    """A finite number above ``low`` (``>=`` when ``inclusive``) and at most ``high``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise FocalstackError(f"{where} must be a finite number, got {value!r}")
    if low is not None and not (value >= low if inclusive else value > low):
        raise FocalstackError(f"{where} must be {'>=' if inclusive else '>'} {low:g}, got {value!r}")
    if high is not None and value > high:
        raise FocalstackError(f"{where} must be <= {high:g}, got {value!r}")
    return float(value)


def _vector(where: str, value: Any, n: int, **bounds: Any) -> tuple[float, ...]:
    if not isinstance(value, list) or len(value) != n:
        raise FocalstackError(f"{where} must be a list of {n} numbers, got {value!r}")
    return tuple(_number(f"{where}[{k}]", v, **bounds) for k, v in enumerate(value))


def _integer(where: str, value: Any, low: int, high: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise FocalstackError(f"{where} must be an integer in [{low}, {high}], got {value!r}")
    return value


def _choice(where: str, value: Any, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise FocalstackError(f"{where} must be one of {', '.join(choices)}, got {value!r}")
    return value


def _radiance(where: str, value: Any) -> float | tuple[float, float, float]:
    """Emitted radiance: one non-negative number (grey) or ``[r, g, b]``."""
    if isinstance(value, list):
        return _vector(where, value, 3, inclusive=True)  # type: ignore[return-value]
    return _number(where, value, inclusive=True)


def _table_list(where: str, value: Any) -> list[Mapping[str, Any]]:
    if not isinstance(value, list) or not value or not all(isinstance(v, Mapping) for v in value):
        raise FocalstackError(f"{where} must be a non-empty array of tables ([[{where}]])")
    return value


def _spectrum(value: float | tuple[float, ...]) -> dict[str, Any]:
    """A Mitsuba spectrum dictionary: uniform for a number, ``rgb`` for a triple."""
    if isinstance(value, tuple):
        return {"type": "rgb", "value": list(value)}
    return {"type": "uniform", "value": value}


# ---------------------------------------------------------------------- placement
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


# ---------------------------------------------------------------------- uniform
def validate_uniform(tables: dict[str, Any], camera: Camera) -> dict[str, Any]:
    """``[background] radiance = 1.0`` (a number or ``[r, g, b]``; default 1)."""
    table = tables.get("background", {})
    check_keys("background", table, ("radiance",))
    return {"background": {"radiance": _radiance("background.radiance", table.get("radiance", 1.0))}}


def uniform(scene: "Scene") -> dict[str, Any]:
    """A ``constant`` emitter and nothing else: the same radiance along every ray."""
    return {"background": {"type": "constant", "radiance": _spectrum(scene.objects["background"]["radiance"])}}


# ---------------------------------------------------------------------- disks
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
    for i, d in enumerate(_table_list("disks", tables.get("disks"))):
        where = f"disks[{i}]"
        check_keys(where, d, ("name", "center", "distance", "radius", "ring_periods", "radiance"),
                   ("center", "distance", "radius", "ring_periods"))
        disk = {
            "name": str(d.get("name", f"disk{i}")),
            "center": _vector(f"{where}.center", d["center"], 2, low=None),
            "distance": _number(f"{where}.distance", d["distance"]),
            "radius": _number(f"{where}.radius", d["radius"]),
            "ring_periods": _vector(f"{where}.ring_periods", d["ring_periods"], 2),
            "radiance": _vector(f"{where}.radiance", d.get("radiance", [1.0, 2.0]), 2, inclusive=True),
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


# ---------------------------------------------------------------------- room
MATERIALS = ("diffuse", "plastic", "roughplastic", "conductor", "roughconductor")
PATTERNS = ("checker", "stripes", "wood", "marble")
SHAPES = {"box": ("size",), "sphere": ("radius",), "cylinder": ("radius", "height")}
#: Conductor names of Mitsuba's built-in complex index of refraction tables.
METALS = ("a-C", "Ag", "Al", "AlAs", "AlSb", "Au", "Be", "Cr", "CsI", "Cu", "Cu2O", "CuO", "d-C", "Hg",
          "HgTe", "Ir", "K", "Li", "MgO", "Mo", "Na_palik", "Nb", "Ni_palik", "Rh", "Se", "SiC", "SnTe",
          "Ta", "Te", "ThF4", "TiC", "TiN", "TiO2", "VC", "V_palik", "VN", "W", "none")


def _texture_spec(where: str, t: Any) -> dict[str, Any]:
    check_keys(where, t, ("pattern", "colors", "size", "resolution", "seed"), ("pattern", "colors", "size"))
    colors = t["colors"]
    if not isinstance(colors, list) or len(colors) != 2:
        raise FocalstackError(f"{where}.colors must be two [r, g, b] reflectances, got {colors!r}")
    return {
        "pattern": _choice(f"{where}.pattern", t["pattern"], PATTERNS),
        "colors": tuple(_vector(f"{where}.colors[{k}]", c, 3, inclusive=True, high=1.0) for k, c in enumerate(colors)),
        "size": _number(f"{where}.size", t["size"]),
        "resolution": _integer(f"{where}.resolution", t.get("resolution", 512), 8, 8192),
        "seed": _integer(f"{where}.seed", t.get("seed", 0), 0, 2**32 - 1),
    }


def _material(where: str, m: Any) -> dict[str, Any]:
    if not isinstance(m, Mapping):
        raise FocalstackError(f"{where} must be a table")
    kind = _choice(f"{where}.type", m.get("type"), MATERIALS)
    metal = kind.endswith("conductor")
    allowed = ("type", "metal") if metal else ("type", "color", "texture")
    if kind.startswith("rough"):
        allowed += ("roughness",)
    check_keys(where, m, allowed, ("type", "metal") if metal else ("type",))
    out: dict[str, Any] = {"type": kind}
    if metal:
        out["metal"] = _choice(f"{where}.metal", m["metal"], METALS)
    elif ("color" in m) == ("texture" in m):
        raise FocalstackError(f"{where}: give either color or texture")
    elif "color" in m:
        out["color"] = _vector(f"{where}.color", m["color"], 3, inclusive=True, high=1.0)
    else:
        out["texture"] = _texture_spec(f"{where}.texture", m["texture"])
    if kind.startswith("rough"):
        out["roughness"] = _number(f"{where}.roughness", m.get("roughness", 0.1), high=1.0)
    return out


def validate_room(tables: dict[str, Any], camera: Camera) -> dict[str, Any]:
    """``[materials.NAME]``, ``[[objects]]``, ``[[lights]]`` and an optional ``[environment]``.

    - material: ``type`` (one of :data:`MATERIALS`); ``color = [r, g, b]`` or
      ``texture = {pattern, colors, size [m per tile], resolution, seed}`` for the
      dielectric-coated and diffuse ones, ``metal`` (:data:`METALS`) for conductors,
      ``roughness`` (GGX alpha, default 0.1) for the rough ones.
    - object: ``name``, ``shape`` (box with ``size = [w, h, d]``, sphere with
      ``radius``, cylinder with ``radius`` and ``height``, axis vertical),
      ``center = [x, y, z]``, ``yaw`` [deg] (default 0; positive turns the face
      towards the lens to the viewer's right) and ``material``. Every object must
      lie in the working range and be visible (:func:`check_bounds`).
    - light: a one-sided rectangle ``size = [w, h]`` at ``center`` facing ``target``
      with ``radiance`` (number or ``[r, g, b]``); lights may sit outside the view.
    - environment: ``radiance`` of a constant fill emitter (default: none).
    """
    materials_table = tables.get("materials")
    if not isinstance(materials_table, Mapping) or not materials_table:
        raise FocalstackError("materials must be a table of named materials ([materials.NAME])")
    materials = {name: _material(f"materials.{name}", m) for name, m in materials_table.items()}
    objects, names = [], set()
    for i, o in enumerate(_table_list("objects", tables.get("objects"))):
        where = f"objects[{i}]"
        shape = _choice(f"{where}.shape", o.get("shape"), tuple(SHAPES))
        check_keys(where, o, ("name", "shape", "center", "yaw", "material", *SHAPES[shape]),
                   ("name", "shape", "center", "material", *SHAPES[shape]))
        if not isinstance(o["name"], str) or o["name"] in names:
            raise FocalstackError(f"{where}.name must be a unique string, got {o['name']!r}")
        names.add(o["name"])
        if o["material"] not in materials:
            raise FocalstackError(f"{where}.material {o['material']!r} is not defined "
                                  f"(materials: {', '.join(materials)})")
        obj = {"name": o["name"], "shape": shape, "material": o["material"],
               "center": _vector(f"{where}.center", o["center"], 3, low=None),
               "yaw": _number(f"{where}.yaw", o.get("yaw", 0.0), low=-360.0, high=360.0, inclusive=True)}
        if shape == "box":
            obj["size"] = _vector(f"{where}.size", o["size"], 3)
        else:
            obj["radius"] = _number(f"{where}.radius", o["radius"])
            if shape == "cylinder":
                obj["height"] = _number(f"{where}.height", o["height"])
        lower, upper = object_mesh(obj).bounds
        check_bounds(f"{where} ({obj['name']})", camera, lower, upper)
        objects.append(obj)
    lights = []
    for i, light in enumerate(_table_list("lights", tables.get("lights"))):
        where = f"lights[{i}]"
        check_keys(where, light, ("center", "target", "size", "radiance"), ("center", "target", "size", "radiance"))
        item = {"center": _vector(f"{where}.center", light["center"], 3, low=None),
                "target": _vector(f"{where}.target", light["target"], 3, low=None),
                "size": _vector(f"{where}.size", light["size"], 2),
                "radiance": _radiance(f"{where}.radiance", light["radiance"])}
        if np.allclose(item["center"], item["target"]):
            raise FocalstackError(f"{where}: target must differ from center")
        lights.append(item)
    environment = tables.get("environment", {})
    check_keys("environment", environment, ("radiance",))
    out = {"materials": materials, "objects": objects, "lights": lights}
    if "radiance" in environment:
        out["environment"] = {"radiance": _radiance("environment.radiance", environment["radiance"])}
    return out


def _periodic_noise(n: int, rng: np.random.Generator, beta: float, stretch: float = 1.0) -> np.ndarray:
    """Tileable ``n x n`` noise in ``[-1, 1]``: white noise with power ``~ |k|^-beta``.

    Filtering in the discrete Fourier domain makes the noise periodic, so the
    texture repeats without seams; ``stretch`` > 1 elongates features along rows.
    """
    k = np.fft.fftfreq(n, 1 / n)
    ky, kx = np.meshgrid(k / stretch, k, indexing="ij")
    k2 = ky**2 + kx**2
    k2[0, 0] = np.inf  # no mean
    amplitude = k2 ** (-beta / 4)
    field = np.fft.ifft2(np.fft.fft2(rng.standard_normal((n, n))) * amplitude).real
    return field / np.abs(field).max()


@functools.lru_cache(maxsize=32)
def _texture_cached(pattern: str, colors: tuple[tuple[float, ...], ...], resolution: int, seed: int) -> np.ndarray:
    n = resolution
    t, s = np.meshgrid((np.arange(n) + 0.5) / n, (np.arange(n) + 0.5) / n, indexing="ij")  # rows, columns
    rng = np.random.default_rng(seed)
    if pattern == "checker":
        mix = (np.floor(2 * s) + np.floor(2 * t)) % 2
    elif pattern == "stripes":
        mix = np.floor(2 * s) % 2
    elif pattern == "wood":
        # growth rings along the columns, bent by smooth noise stretched along the grain
        grain = _periodic_noise(n, rng, beta=4.0, stretch=6.0)
        mix = (0.5 + 0.5 * np.sin(2 * np.pi * (6 * s + 0.8 * grain))) ** 3
        mix = np.clip(mix + 0.08 * _periodic_noise(n, rng, beta=1.5), 0, 1)
    else:  # marble: sine veins along the diagonal, displaced by fractal turbulence
        turbulence = _periodic_noise(n, rng, beta=3.5)
        mix = np.sqrt(0.5 + 0.5 * np.sin(2 * np.pi * (2 * (s + t) + 1.5 * turbulence)))
    c0, c1 = (np.array(c) for c in colors)
    image = (c0 + mix[..., None] * (c1 - c0)).astype(np.float32)
    image.setflags(write=False)  # shared by the cache
    return image


def texture_image(spec: Mapping[str, Any]) -> np.ndarray:
    """One tileable tile ``[row, column, rgb]`` of linear reflectance of a texture spec (cached).

    Patterns on the tile ``(s, t) in [0, 1)^2``: ``checker`` 2 x 2 squares,
    ``stripes`` one stripe pair along ``s``, ``wood`` ``sin^3`` rings with noise,
    ``marble`` diagonal veins displaced by turbulence of power ``~ |k|^-3.5``. The tile covers
    ``spec["size"]`` metres of surface (see :func:`object_mesh` for the mapping).
    """
    return _texture_cached(spec["pattern"], tuple(spec["colors"]), spec["resolution"], spec["seed"])


def _yaw_matrix(degrees: float) -> np.ndarray:
    a = math.radians(degrees)
    return np.array([[math.cos(a), 0, -math.sin(a)], [0, 1, 0], [math.sin(a), 0, math.cos(a)]])


def object_mesh(obj: Mapping[str, Any]) -> "trimesh.Trimesh":
    """The object as a trimesh in the scene frame, with per-corner normals and surface uv [m].

    Corners are unshared (three per face) so that every face carries its own
    normal and uv: boxes are flat-shaded with planar uv per face, spheres smooth
    with (longitude, latitude) arc lengths, cylinders smooth on the side with
    (arc length, height) and planar caps. ``mesh.vertex_normals`` and
    ``mesh.visual.uv`` hold them.
    """
    import trimesh

    shape = obj["shape"]
    if shape == "box":
        base = trimesh.creation.box(extents=obj["size"])
    elif shape == "sphere":
        base = trimesh.creation.icosphere(subdivisions=4, radius=obj["radius"])
    else:
        base = trimesh.creation.cylinder(radius=obj["radius"], height=obj["height"], sections=96)
        base.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))  # axis z -> y
    corners = base.vertices[base.faces]                     # (faces, 3, 3) in the object frame
    face_n = np.broadcast_to(base.face_normals[:, None, :], corners.shape)
    x, y, z = corners[..., 0], corners[..., 1], corners[..., 2]
    if shape == "box":
        normals = face_n
        axis = np.abs(face_n).argmax(axis=-1)
        uv = np.where((axis == 0)[..., None], np.stack([z, y], -1),
                      np.where((axis == 1)[..., None], np.stack([x, z], -1), np.stack([x, y], -1)))
    else:
        radius = obj["radius"]
        around = np.hypot(x, z)
        side = np.abs(face_n[..., 1]) < 0.5 if shape == "cylinder" else np.ones(x.shape, bool)
        if shape == "sphere":
            normals = corners / radius
            height = radius * np.arcsin(np.clip(y / radius, -1, 1))
        else:
            radial = np.stack([x, np.zeros_like(x), z], -1) / np.maximum(around, 1e-12)[..., None]
            normals = np.where(side[..., None], radial, face_n)
            height = y
        angle = np.arctan2(x, z)
        # faces across the seam angle = +-pi: unwrap their corners onto one side
        wraps = (angle.max(axis=1) - angle.min(axis=1)) > np.pi
        angle = np.where(wraps[:, None] & (angle < 0), angle + 2 * np.pi, angle)
        uv = np.where(side[..., None], np.stack([radius * angle, height], -1), np.stack([x, z], -1))
    rotation = _yaw_matrix(obj["yaw"])
    positions = corners.reshape(-1, 3) @ rotation.T + np.asarray(obj["center"])
    mesh = trimesh.Trimesh(positions, np.arange(len(positions)).reshape(-1, 3), process=False,
                           vertex_normals=normals.reshape(-1, 3) @ rotation.T,
                           visual=trimesh.visual.TextureVisuals(uv=uv.reshape(-1, 2)))
    return mesh


def room_meshes(objects: Mapping[str, Any]) -> dict[str, "trimesh.Trimesh"]:
    """The room's objects as trimeshes in the scene frame, by name."""
    return {o["name"]: object_mesh(o) for o in objects["objects"]}


def _bsdf(material: Mapping[str, Any]) -> dict[str, Any]:
    import mitsuba as mi

    kind = material["type"]
    out: dict[str, Any] = {"type": kind}
    if kind.endswith("conductor"):
        out["material"] = material["metal"]
    else:
        if "texture" in material:
            spec = material["texture"]
            tile = np.array(texture_image(spec))  # mi.Bitmap needs a writable copy of the cached tile
            albedo = {"type": "bitmap", "bitmap": mi.Bitmap(tile), "raw": True,
                      "to_uv": mi.ScalarTransform3f().scale([1 / spec["size"], 1 / spec["size"]])}
        else:
            albedo = {"type": "rgb", "value": list(material["color"])}
        out["reflectance" if kind == "diffuse" else "diffuse_reflectance"] = albedo
    if kind.startswith("rough"):
        out |= {"distribution": "ggx", "alpha": material["roughness"]}
    return out


def _mitsuba_mesh(name: str, mesh: "trimesh.Trimesh", bsdf: dict[str, Any]) -> Any:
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


def room(scene: "Scene") -> dict[str, Any]:
    """Textured trimesh objects, rectangular area lights and an optional constant fill light."""
    import mitsuba as mi

    objects = scene.objects
    entries: dict[str, Any] = {}
    for obj, mesh in zip(objects["objects"], room_meshes(objects).values()):
        entries[obj["name"]] = _mitsuba_mesh(obj["name"], mesh, _bsdf(objects["materials"][obj["material"]]))
    for i, light in enumerate(objects["lights"]):
        origin, target = to_world(light["center"]), to_world(light["target"])
        axis = (target - origin) / np.linalg.norm(target - origin)
        up = [0.0, 1.0, 0.0] if abs(axis[1]) < 0.99 else [0.0, 0.0, 1.0]
        w, h = light["size"]
        entries[f"light{i}"] = {
            "type": "rectangle",
            "to_world": mi.ScalarTransform4f().look_at(origin=origin.tolist(), target=target.tolist(), up=up)
            @ mi.ScalarTransform4f().scale([w / 2, h / 2, 1.0]),
            "emitter": {"type": "area", "radiance": _spectrum(light["radiance"])},
        }
    if "environment" in objects:
        entries["environment"] = {"type": "constant", "radiance": _spectrum(objects["environment"]["radiance"])}
    return entries


# ---------------------------------------------------------------------- a real lens
#: Refractive index of Schott N-BK7 at the helium d line (587.6 nm).
BK7_IOR = 1.5168
#: Glass semi-diameter in units of the surface radius ``R``, and the edge thickness in units of ``R``.
LENS_SEMI_DIAMETER, LENS_EDGE_THICKNESS = 0.8, 0.1


@dataclass(frozen=True)
class PlanoConvexLens:
    r"""A thick plano-convex glass lens, convex side to the object, with the paraxial focal length ``f``.

    Design (lengths in metres, camera frame, object space at ``z > 0``): the front
    surface is a sphere of radius ``R`` with its vertex at ``z_front``, the back surface
    the plane ``z_back``; the centre thickness is ``t = z_front - z_back``. The thick-lens
    lensmaker's equation

    .. math:: \frac{1}{f} = (n - 1)\Big[\frac{1}{R_1} - \frac{1}{R_2}
              + \frac{(n - 1)\,t}{n R_1 R_2}\Big], \qquad R_1 = R,\ R_2 = \infty

    gives ``R = (n - 1) f`` for any ``t``. The principal planes lie at
    ``h = -f (n-1) t / (n R_2) = 0`` from the front vertex (``H`` on the front vertex)
    and ``h' = -f (n-1) t / (n R_1) = -t/n`` from the back vertex (``H'`` a distance
    ``t/n`` inside the glass). The lens is placed with ``H'`` on the aperture plane
    ``z = 0``, so image distances ``F`` count from ``H'`` exactly as in the thin-lens model;
    what is left is ``H`` at ``z = delta = t (n-1)/n`` instead of 0: the lens focuses
    plane ``F`` on ``z = 1/(1/f - 1/F) + delta``, a residual image-side defocus of
    ``(F/z)^2 delta`` (4 um for ``f = 50 mm``, ``t = 13 mm``, ``z = 0.5 m``).

    The focal-stack sensor with ``lens="none"`` traces the straight in-camera ray
    from the detector point through the aperture point ``(-u, -v, 0)``: the stop (and
    exit pupil) is the disc of diameter ``D`` on ``z = 0``, inside the glass
    between ``z_back = -t/n`` and the front surface. The glass semi-diameter is
    ``0.8 R`` and the edge ``0.1 R`` thick; the camera must be slower than
    ``f/(1.6 (n - 1))`` so that the stop fits (f/1.21 for BK7).

    Attributes
    ----------
    focal_length, aperture_diameter, ior : float
        ``f`` [m], stop diameter ``D`` [m], glass index ``n`` (air outside).
    radius, thickness, semi_diameter : float
        ``R``, ``t`` and the glass semi-diameter [m].
    """

    focal_length: float
    aperture_diameter: float
    ior: float = BK7_IOR

    def __post_init__(self) -> None:
        _number("lens.focal_length", self.focal_length)
        _number("lens.aperture_diameter", self.aperture_diameter)
        _number("lens.ior", self.ior, low=1.0)
        if self.aperture_diameter / 2 > 0.95 * self.semi_diameter:
            raise FocalstackError(f"a plano-convex lens of f = {self.focal_length * 1e3:.4g} mm and n = {self.ior:g} "
                                  f"is at most {2 * 0.95 * self.semi_diameter * 1e3:.4g} mm wide: the stop of "
                                  f"{self.aperture_diameter * 1e3:.4g} mm (f/{self.f_number:.3g}) does not fit; "
                                  f"use f/{self.focal_length / (1.9 * self.semi_diameter):.3g} or slower")

    @property
    def f_number(self) -> float:
        return self.focal_length / self.aperture_diameter

    @property
    def radius(self) -> float:
        return (self.ior - 1) * self.focal_length

    @property
    def semi_diameter(self) -> float:
        return LENS_SEMI_DIAMETER * self.radius

    @property
    def thickness(self) -> float:
        r = self.radius
        return r - math.sqrt(r * r - self.semi_diameter**2) + LENS_EDGE_THICKNESS * r

    @property
    def z_back(self) -> float:
        """``z`` of the flat back face [m]: ``H'`` (``t/n`` in front of it) on the aperture plane."""
        return -self.thickness / self.ior

    @property
    def z_front(self) -> float:
        """``z`` of the front vertex [m], also the object-side principal plane ``H``: ``delta = t (n-1)/n``."""
        return self.z_back + self.thickness

    @property
    def fresnel_transmission(self) -> float:
        r"""Paraxial transmission of the uncoated lens, ``(1 - r_0)^2`` with ``r_0 = ((n-1)/(n+1))^2`` per face."""
        return (1 - ((self.ior - 1) / (self.ior + 1)) ** 2) ** 2

    def mesh(self, *, rings: int = 96, sections: int = 256) -> "trimesh.Trimesh":
        """The closed glass mesh in the scene frame, with per-corner normals (smooth on the sphere).

        The front cap is tessellated on ``rings`` circles equally spaced in ``sin``
        of the polar angle and ``sections`` azimuths: the largest facet deviates from
        the sphere by about ``(2 pi rho / sections)^2 / (8 R)`` (a few um here).
        """
        import trimesh

        r, rho, c = self.radius, self.semi_diameter, self.z_front - self.radius  # c: centre of curvature
        phi = np.linspace(0, 2 * np.pi, sections, endpoint=False)
        ring = np.linspace(0, rho, rings + 1)
        # vertices: cap apex, cap rings, back centre, back rim (z_back)
        ring_xyz = [np.stack([a * np.cos(phi), a * np.sin(phi), np.full(sections, c + math.sqrt(r * r - a * a))], -1)
                    for a in ring[1:]]
        rim_back = np.stack([rho * np.cos(phi), rho * np.sin(phi), np.full(sections, self.z_back)], -1)
        vertices = np.concatenate([[[0.0, 0.0, self.z_front]], *ring_xyz, [[0.0, 0.0, self.z_back]], rim_back])
        k = np.arange(sections)
        k1 = (k + 1) % sections
        at = lambda i, j: 1 + i * sections + j  # noqa: E731 (vertex of cap ring i, azimuth j)
        cap = [np.stack([np.zeros(sections, int), at(0, k), at(0, k1)], -1)]
        for i in range(rings - 1):
            cap += [np.stack([at(i, k), at(i + 1, k), at(i + 1, k1)], -1), np.stack([at(i, k), at(i + 1, k1), at(i, k1)], -1)]
        back_centre = 1 + rings * sections
        rim = back_centre + 1 + k
        rim1 = back_centre + 1 + k1
        side = [np.stack([at(rings - 1, k), rim, rim1], -1), np.stack([at(rings - 1, k), rim1, at(rings - 1, k1)], -1)]
        back = [np.stack([np.full(sections, back_centre), rim1, rim], -1)]
        n_cap = sum(len(f) for f in cap)
        n_side = sum(len(f) for f in side)
        faces = np.concatenate(cap + side + back)
        corners = vertices[faces]
        face_n = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        face_n /= np.linalg.norm(face_n, axis=-1, keepdims=True)
        normals = np.broadcast_to(face_n[:, None, :], corners.shape).copy()
        normals[:n_cap] = (corners[:n_cap] - [0.0, 0.0, c]) / r  # the sphere's own normals
        radial = corners[n_cap:n_cap + n_side] * [1.0, 1.0, 0.0]
        normals[n_cap:n_cap + n_side] = radial / np.linalg.norm(radial, axis=-1, keepdims=True)
        positions = corners.reshape(-1, 3)
        return trimesh.Trimesh(positions, np.arange(len(positions)).reshape(-1, 3), process=False,
                               vertex_normals=normals.reshape(-1, 3),
                               visual=trimesh.visual.TextureVisuals(uv=positions[:, :2]))

    def entries(self) -> dict[str, Any]:
        """The ``mi.load_dict`` entry of the glass: the mesh with a smooth ``dielectric`` (air outside).

        Render it with the focal-stack sensor's ``lens="none"`` and a path integrator of
        ``max_depth >= 3`` (two refractions; 8 leaves room for internal reflections).
        """
        bsdf = {"type": "dielectric", "int_ior": self.ior, "ext_ior": 1.0}
        return {"real_lens": _mitsuba_mesh("real_lens", self.mesh(), bsdf)}


#: Scene kinds by the name ``[scene] builder`` gives.
BUILDERS: dict[str, Builder] = {
    "uniform": Builder(("background",), validate_uniform, uniform),
    "disks": Builder(("disks",), validate_disks, disks),
    "room": Builder(("materials", "objects", "lights", "environment"), validate_room, room),
}
