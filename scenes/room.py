"""The ``room`` scene kind: textured trimesh objects, rectangular area lights and an optional fill light.

:func:`validate_room`, :func:`object_mesh` and :func:`room_meshes` need NumPy and
trimesh; :func:`room` needs the Mitsuba variant to be set.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, Mapping

import numpy as np

from focalstack import checks
from focalstack.camera import Camera
from focalstack.checks import check_keys
from focalstack.errors import FocalstackError
from focalstack.scenes.frame import check_bounds, mitsuba_mesh, to_world
from focalstack.scenes.scene import Scene
from focalstack.scenes.tables import radiance, spectrum, table_list
from focalstack.scenes.textures import texture_image, texture_spec

if TYPE_CHECKING:
    import trimesh


MATERIALS = ("diffuse", "plastic", "roughplastic", "conductor", "roughconductor")
SHAPES = {"box": ("size",), "sphere": ("radius",), "cylinder": ("radius", "height")}
#: Conductor names of Mitsuba's built-in complex index of refraction tables.
METALS = ("a-C", "Ag", "Al", "AlAs", "AlSb", "Au", "Be", "Cr", "CsI", "Cu", "Cu2O", "CuO", "d-C", "Hg",
          "HgTe", "Ir", "K", "Li", "MgO", "Mo", "Na_palik", "Nb", "Ni_palik", "Rh", "Se", "SiC", "SnTe",
          "Ta", "Te", "ThF4", "TiC", "TiN", "TiO2", "VC", "V_palik", "VN", "W", "none")


def _material(where: str, m: Any) -> dict[str, Any]:
    if not isinstance(m, Mapping):
        raise FocalstackError(f"{where} must be a table")
    kind = checks.choice(f"{where}.type", m.get("type"), MATERIALS)
    metal = kind.endswith("conductor")
    allowed = ("type", "metal") if metal else ("type", "color", "texture")
    if kind.startswith("rough"):
        allowed += ("roughness",)
    check_keys(where, m, allowed, ("type", "metal") if metal else ("type",))
    out: dict[str, Any] = {"type": kind}
    if metal:
        out["metal"] = checks.choice(f"{where}.metal", m["metal"], METALS)
    elif ("color" in m) == ("texture" in m):
        raise FocalstackError(f"{where}: give either color or texture")
    elif "color" in m:
        out["color"] = checks.vector(f"{where}.color", m["color"], 3, low=0.0, low_inclusive=True, high=1.0)
    else:
        out["texture"] = texture_spec(f"{where}.texture", m["texture"])
    if kind.startswith("rough"):
        out["roughness"] = checks.number(f"{where}.roughness", m.get("roughness", 0.1), low=0.0, high=1.0)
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
    for i, o in enumerate(table_list("objects", tables.get("objects"))):
        where = f"objects[{i}]"
        shape = checks.choice(f"{where}.shape", o.get("shape"), tuple(SHAPES))
        check_keys(where, o, ("name", "shape", "center", "yaw", "material", *SHAPES[shape]),
                   ("name", "shape", "center", "material", *SHAPES[shape]))
        if not isinstance(o["name"], str) or o["name"] in names:
            raise FocalstackError(f"{where}.name must be a unique string, got {o['name']!r}")
        names.add(o["name"])
        if o["material"] not in materials:
            raise FocalstackError(f"{where}.material {o['material']!r} is not defined "
                                  f"(materials: {', '.join(materials)})")
        obj = {"name": o["name"], "shape": shape, "material": o["material"],
               "center": checks.vector(f"{where}.center", o["center"], 3),
               "yaw": checks.number(f"{where}.yaw", o.get("yaw", 0.0), low=-360.0, high=360.0,
                                     low_inclusive=True)}
        if shape == "box":
            obj["size"] = checks.vector(f"{where}.size", o["size"], 3, low=0.0)
        else:
            obj["radius"] = checks.number(f"{where}.radius", o["radius"], low=0.0)
            if shape == "cylinder":
                obj["height"] = checks.number(f"{where}.height", o["height"], low=0.0)
        lower, upper = object_mesh(obj).bounds
        check_bounds(f"{where} ({obj['name']})", camera, lower, upper)
        objects.append(obj)
    lights = []
    for i, light in enumerate(table_list("lights", tables.get("lights"))):
        where = f"lights[{i}]"
        check_keys(where, light, ("center", "target", "size", "radiance"), ("center", "target", "size", "radiance"))
        item = {"center": checks.vector(f"{where}.center", light["center"], 3),
                "target": checks.vector(f"{where}.target", light["target"], 3),
                "size": checks.vector(f"{where}.size", light["size"], 2, low=0.0),
                "radiance": radiance(f"{where}.radiance", light["radiance"])}
        if np.allclose(item["center"], item["target"]):
            raise FocalstackError(f"{where}: target must differ from center")
        lights.append(item)
    environment = tables.get("environment", {})
    check_keys("environment", environment, ("radiance",))
    out = {"materials": materials, "objects": objects, "lights": lights}
    if "radiance" in environment:
        out["environment"] = {"radiance": radiance("environment.radiance", environment["radiance"])}
    return out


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


def room(scene: "Scene") -> dict[str, Any]:
    """Textured trimesh objects, rectangular area lights and an optional constant fill light."""
    import mitsuba as mi

    objects = scene.objects
    entries: dict[str, Any] = {}
    for obj, mesh in zip(objects["objects"], room_meshes(objects).values()):
        entries[obj["name"]] = mitsuba_mesh(obj["name"], mesh, _bsdf(objects["materials"][obj["material"]]))
    for i, light in enumerate(objects["lights"]):
        origin, target = to_world(light["center"]), to_world(light["target"])
        axis = (target - origin) / np.linalg.norm(target - origin)
        up = [0.0, 1.0, 0.0] if abs(axis[1]) < 0.99 else [0.0, 0.0, 1.0]
        w, h = light["size"]
        entries[f"light{i}"] = {
            "type": "rectangle",
            "to_world": mi.ScalarTransform4f().look_at(origin=origin.tolist(), target=target.tolist(), up=up)
            @ mi.ScalarTransform4f().scale([w / 2, h / 2, 1.0]),
            "emitter": {"type": "area", "radiance": spectrum(light["radiance"])},
        }
    if "environment" in objects:
        entries["environment"] = {"type": "constant", "radiance": spectrum(objects["environment"]["radiance"])}
    return entries
