"""Scene descriptions: TOML files of camera, planes, render settings and objects.

A scene file ``scenes/<name>.toml`` (SI metres) holds the tables

``[scene]``
    ``builder`` (required: a kind of :data:`focalstack.scenes.BUILDERS`), ``name``
    (default: the file stem) and ``description``.
``[camera]``
    exactly the keys of :meth:`focalstack.camera.Camera.from_scene`.
``[render]``
    the :class:`RenderSettings`; every key is optional (:data:`RENDER_DEFAULTS`).
builder tables
    the objects of the scene kind (``[[disks]]``, ``[[objects]]`` ...), checked by
    the builder.

Objects are described as seen by a person standing behind the camera: ``x`` to the
right, ``y`` up, ``z`` the distance in front of the lens. Mitsuba's world frame is the
camera frame of ``DESIGN.md`` section 2 (lens at the origin, optical axis ``+z``,
``+y`` up, right-handed), so the builders place a scene point ``(x, y, z)`` at world
``(-x, y, z)``.
"""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path
from typing import Any, Mapping, Sequence

from focalstack import checks
from focalstack.camera import APERTURES, GRIDS, Camera, kernel_reach
from focalstack.checks import check_keys
from focalstack.errors import FocalstackError
from focalstack.scenes.builders import BUILDERS
from focalstack.scenes.scene import RENDER_DEFAULTS, VARIANT_PATTERN, RenderSettings, Scene

#: Folder of the shipped scene files.
SCENE_DIR = Path(__file__).resolve().parent

def available(kind: str | None = None) -> list[str]:
    """Names of the shipped scenes of ``kind`` (``SCENE_DIR/*.toml``): camera scenes for ``None``, else the
    experiments of that ``[scene] kind`` (``"ranging"``)."""
    return sorted(p.stem for p in SCENE_DIR.glob("*.toml") if _kind(tomllib.loads(p.read_text("utf-8"))) == kind)


def _kind(source: Mapping[str, Any]) -> str | None:
    """``[scene] kind`` of a parsed scene file: ``None`` for camera scenes."""
    table = source.get("scene")
    return table.get("kind") if isinstance(table, Mapping) else None


def scene_path(name_or_path: str | Path, kind: str | None = None) -> Path:
    """The file of a shipped scene name (``"disks"``) or of a path to a ``.toml`` file.

    An unknown name is refused with the shipped scenes of ``kind`` (see :func:`available`).
    """
    text = str(name_or_path)
    if text.endswith(".toml") or "/" in text or Path(text).is_file():
        path = Path(text)
        if not path.is_file():
            raise FocalstackError(f"{path}: no such scene file")
        return path
    path = SCENE_DIR / f"{text}.toml"
    if not path.is_file():
        what = "scenes" if kind is None else f"{kind} scenes"
        raise FocalstackError(f"unknown scene {text!r} (shipped {what}: {', '.join(available(kind)) or 'none'}; "
                              "or give a path to a .toml file)")
    return path


def load_scene(name_or_path: str | Path, overrides: Sequence[str] = (), *, resolution: int | None = None,
               views: int | None = None, settings: Mapping[str, Any] | None = None) -> Scene:
    """Read, override, scale and validate a scene file.

    Parameters
    ----------
    name_or_path : str or Path
        A shipped scene name (see :func:`available`) or a path to a ``.toml`` file.
    overrides : sequence of str
        ``"key=value"`` strings (the CLI's ``-D``): a dotted key into the TOML, with
        integers indexing arrays of tables (``"render.spp=16"``,
        ``"camera.planes.count=3"``, ``"disks.0.distance=0.5"``); the value is a TOML
        literal (``[1, 2]``, ``{type = "direct"}``, ``true``) or else a bare string.
        Missing tables on the way are created; a key the schema does not know is
        refused by the validation.
    resolution : int, optional
        Render ``N x N`` pixels with the same field of view: the pitch becomes
        ``dx * max(n_y, n_x) / N``.
    views : int, optional
        Sample the same aperture with ``N x N`` views; ``du = D / N`` is re-derived.
        Refused together with an override of ``camera.views`` or ``camera.du``
        (:func:`view_grid_overrides`), which it would silently replace.
    settings : mapping, optional
        ``[render]`` entries set by a command's own options (``--spp`` ...), applied
        after ``overrides``; error messages list only ``overrides`` (what the user
        typed after ``-D``). Refusing an option that contradicts a ``-D`` is the
        command's job (:func:`overrides_of`).

    Returns
    -------
    Scene

    Raises
    ------
    FocalstackError
        One line naming the file and the key: unreadable or malformed TOML, a bad
        override, unknown or missing keys, out-of-range values.
    """
    path = scene_path(name_or_path)
    where = path.name if path.parent == SCENE_DIR else str(path)
    try:
        source = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise FocalstackError(f"{where}: malformed TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise FocalstackError(f"{where}: cannot read the scene file: {exc}") from None
    if _kind(source) == "ranging":  # another instrument, with its own reader
        raise FocalstackError(f"{where}: a ranging experiment, not a camera scene: use 'focalstack range {path.stem}'")
    plain = copy.deepcopy(source)
    if views is not None and view_grid_overrides(overrides):
        raise FocalstackError(f"{where}: views={views} and -D {' '.join(view_grid_overrides(overrides))} both set "
                              "the view grid: give one of them")
    for text in overrides:
        _apply_override(source, text, where)
    defined = copy.deepcopy(source)
    if settings:
        table = source.setdefault("render", {})
        if not isinstance(table, dict):
            raise FocalstackError(f"{where}: render must be a table, got {table!r}")
        table.update(copy.deepcopy(dict(settings)))
    try:
        return _validate(source, path, resolution, views, BUILDERS)
    except FocalstackError as exc:
        if overrides and _valid(plain, path, BUILDERS) and (
                not settings or not _valid(defined, path, BUILDERS)):
            raise FocalstackError(f"{where} with -D {' '.join(overrides)}: {exc}") from None
        # the file itself is wrong, or a command option's value is: the message names the key
        raise FocalstackError(f"{where}: {exc}") from None


def _valid(source: dict[str, Any], path: Path, kinds: Mapping[str, Any]) -> bool:
    try:
        _validate(copy.deepcopy(source), path, None, None, kinds)
    except FocalstackError:
        return False
    return True


#: The key (and so the Mitsuba id) of the sensor in :func:`mitsuba_scene`'s dictionary.
SENSOR_ID = "sensor"


def mitsuba_scene(scene: Scene, sensor: Mapping[str, Any]) -> dict[str, Any]:
    """The ``mi.load_dict`` dictionary of the whole scene with ``sensor`` under :data:`SENSOR_ID`.

    The Mitsuba variant must be set already (``render.set_variant``); the builder
    turns the scene's objects into shapes, emitters, materials and textures.
    """
    entries = BUILDERS[scene.builder].build(scene)
    return {"type": "scene", "integrator": copy.deepcopy(scene.render.integrator), **entries,
            SENSOR_ID: dict(sensor)}


# ---------------------------------------------------------------------- overrides
def planes_override(distances: Sequence[float], layers: int = 1) -> str:
    """The ``-D`` override that puts planes at ``distances`` [m] (the last the opaque reference plane), each
    transparent one of ``layers`` graphene layers."""
    return "camera.planes=[" + ", ".join(f"{{distance = {float(d)!r}, layers = {int(layers)}}}" for d in distances) + "]"


def parse_override(text: str) -> tuple[list[str], Any]:
    """Split ``"a.b.c=value"`` into the key path and the value (a TOML literal, else a string)."""
    key, sep, value = str(text).partition("=")
    key, value = key.strip(), value.strip()
    parts = key.split(".")
    if not sep or not key or not all(p.strip() for p in parts):
        raise FocalstackError(f"-D {text}: expected key=value with a dotted key, e.g. render.spp=16")
    try:
        parsed = tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value
    return [p.strip() for p in parts], parsed


def overrides_of(overrides: Sequence[str], *keys: str) -> list[str]:
    """The ``-D`` overrides that set one of the dotted ``keys`` (``"render.spp"``) or an entry inside it."""
    wanted = [key.split(".") for key in keys]
    found = []
    for text in overrides:
        parts = [part.strip() for part in str(text).partition("=")[0].split(".")]
        if any(parts[:len(key)] == key for key in wanted):
            found.append(text)
    return found


def view_grid_overrides(overrides: Sequence[str]) -> list[str]:
    """The ``-D`` overrides that set the light-field view grid (``camera.views`` or ``camera.du``)."""
    return overrides_of(overrides, "camera.views", "camera.du")


def _apply_override(source: dict[str, Any], text: str, where: str) -> None:
    try:
        parts, value = parse_override(text)
    except FocalstackError as exc:
        raise FocalstackError(f"{where}: {exc}") from None
    node: Any = source
    for depth, part in enumerate(parts):
        last = depth == len(parts) - 1
        here = ".".join(parts[:depth]) or "the top level"
        if isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise FocalstackError(f"{where}: -D {text}: {here} is an array of {len(node)} entries: "
                                      f"index it with 0 to {len(node) - 1}, not {part!r}")
            part = int(part)
        elif not isinstance(node, dict):
            raise FocalstackError(f"{where}: -D {text}: {here} is a value, not a table")
        if last:
            node[part] = value
        else:
            if isinstance(node, dict) and part not in node:
                node[part] = {}
            node = node[part]


# ---------------------------------------------------------------------- validation
def _validate(source: dict[str, Any], path: Path, resolution: int | None, views: int | None,
              kinds: Mapping[str, Any]) -> Scene:
    for table in ("scene", "camera"):
        if table not in source:
            raise FocalstackError(f"missing table [{table}]")
    meta = source["scene"]
    check_keys("scene", meta, ("name", "description", "builder"), ("builder",))
    kind = meta["builder"]
    if kind not in kinds:
        raise FocalstackError(f"scene.builder: unknown builder {kind!r} (choose from {', '.join(sorted(kinds))})")
    builder = kinds[kind]
    check_keys("top level", source, ("scene", "camera", "render", *builder.tables))
    for key in ("name", "description"):
        if key in meta and not isinstance(meta[key], str):
            raise FocalstackError(f"scene.{key} must be a string, got {meta[key]!r}")

    camera = _camera(source["camera"])
    if resolution is not None or views is not None:
        camera = _scaled(camera, resolution, views)
        grid = source["camera"]
        grid.update(resolution=list(camera.resolution), pixel_pitch=camera.pixel_pitch)
        if views is not None:
            grid.update(views=list(camera.views))
            grid.pop("du", None)
    render = _render_settings(source.get("render", {}), camera)
    objects = builder.validate({t: source[t] for t in builder.tables if t in source}, camera)
    return Scene(name=meta.get("name", path.stem), path=path, description=meta.get("description", ""),
                 builder=kind, camera=camera, render=render, objects=objects, source=source)


def _camera(table: Any) -> Camera:
    try:
        return Camera.from_scene(table)
    except (TypeError, ValueError) as exc:  # FocalstackError is a ValueError; unpacking a scalar is a TypeError
        message = str(exc)
        raise FocalstackError(message if message.startswith("camera") else f"camera: {message}") from None


def _scaled(camera: Camera, resolution: int | None, views: int | None) -> Camera:
    for name, n in (("resolution", resolution), ("views", views)):
        if n is not None:
            checks.integer(f"--{name}", n, minimum=1)
    pitch = None if resolution is None else camera.pixel_pitch * max(camera.resolution) / resolution
    return camera.with_grid(resolution=None if resolution is None else (resolution, resolution),
                            pixel_pitch=pitch, views=None if views is None else (views, views))


def _render_settings(table: Any, camera: Camera) -> RenderSettings:
    check_keys("render", table, tuple(RENDER_DEFAULTS))
    s = {**RENDER_DEFAULTS, **table}
    spp = checks.integer("render.spp", s["spp"], minimum=1)
    seed = checks.integer("render.seed", s["seed"], minimum=0, maximum=2**32 - 1)
    if not isinstance(s["variant"], str) or not VARIANT_PATTERN.fullmatch(s["variant"]):
        raise FocalstackError(f"render.variant must name a Mitsuba JIT variant such as llvm_ad_mono, "
                              f"llvm_ad_rgb or cuda_ad_rgb, got {s['variant']!r}")
    for key, choices in (("grid", GRIDS), ("aperture", APERTURES)):
        checks.choice(f"render.{key}", s[key], choices)
    if not isinstance(s["cos4"], bool):
        raise FocalstackError(f"render.cos4 must be true or false, got {s['cos4']!r}")
    margin = s["margin"]
    if margin == "auto":
        # Largest defocus blur radius |b_i| D/2 of a plane, in reference pixels, plus one.
        margin = kernel_reach(camera.shears, camera.aperture_diameter / 2, camera.pixel_pitch)
    elif not checks.is_integer(margin) or margin < 0:
        raise FocalstackError(f"render.margin must be \"auto\" or a non-negative integer of pixels, got {margin!r}")
    integrator = s["integrator"]
    if not isinstance(integrator, dict) or not isinstance(integrator.get("type"), str) or not integrator["type"]:
        raise FocalstackError(f"render.integrator must be a table with a 'type' (e.g. {{type = \"path\"}}), "
                              f"got {integrator!r}")
    depth = integrator.get("max_depth", -1)
    if not checks.is_integer(depth) or depth < -1:
        raise FocalstackError(f"render.integrator.max_depth must be an integer >= -1 (-1: unlimited), got {depth!r}")
    return RenderSettings(spp=spp, seed=seed, variant=s["variant"], grid=s["grid"], aperture=s["aperture"],
                          cos4=s["cos4"], margin=int(margin), integrator=copy.deepcopy(integrator))
