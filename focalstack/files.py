"""Focal stacks and light fields, and their OpenEXR files (``DESIGN.md`` section 7).

A focal stack is one EXR with a channel per plane (``plane00.Y`` or
``plane00.R/G/B``) and its description as JSON under the header attribute
``focalstack``; a light field has a channel per open view (``v00u00.Y``) and its
description under ``lightfield``. Every write is atomic (:mod:`focalstack.output`)
and records its provenance (:mod:`focalstack.provenance`). Every read checks the
metadata against the pixels and refuses format versions it does not know.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Mapping

import numpy as np

from focalstack.camera import APERTURES, GRIDS, Camera, shear_of_distance
from focalstack.checks import integer, is_number, number
from focalstack.errors import FocalstackError
from focalstack.output import json_default, write_atomic
from focalstack.placement import image_distance, object_distance
from focalstack.plotting import contact_sheet, srgb8

FORMAT_VERSION = 1
#: Format versions the readers understand; a file without a version is version 1.
READABLE_VERSIONS = (1,)
#: Largest relative difference between a header's ``focus_distance`` and the thin-lens
#: ``1/(1/f - 1/F)`` of its plane that a reader accepts (the JSON round trip is exact).
FOCUS_RTOL = 1e-6
_COLOUR = {1: ("Y",), 3: ("R", "G", "B")}


# ---------------------------------------------------------------------- containers
@dataclass
class FocalStack:
    """Detected signal of every plane, ``data[i, y, x]`` (``[..., c]`` for RGB).

    ``grid`` is ``"physical"`` (identical pixels on every plane) or ``"matched"``
    (every plane resampled or rendered onto the reference field of view).
    ``extra`` carries further header entries (noise model, solver settings ...); among them
    ``"aperture"``, how the planes integrated the lens aperture (:attr:`aperture`).
    """

    data: np.ndarray
    camera: Camera
    grid: str = "physical"
    provenance: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.grid not in GRIDS:
            raise FocalstackError(f"grid must be one of {', '.join(GRIDS)}, got {self.grid!r}")
        expected = (self.camera.n_planes, *self.camera.resolution)
        _check_shape("focal stack", self.data, expected)

    @property
    def channels(self) -> int:
        return 1 if self.data.ndim == 3 else self.data.shape[-1]

    @property
    def aperture(self) -> str:
        """How the planes integrated the aperture: ``"disc"`` or ``"cells"`` (:data:`~focalstack.camera.APERTURES`).

        ``"disc"``: every pixel integrates the continuous aperture disc of diameter ``D``, as a camera
        does and ``focalstack render`` does by default; ``"cells"``: the sum over the light field's open
        aperture cells, ``W A L`` (``focalstack synth``, the original study's code, ``render --aperture
        cells``). A header states it as ``extra["aperture"]`` (any writer may), a render as
        ``extra["render"]["aperture"]``; a stack that states neither is taken as ``"cells"``, the model
        every synthesised stack follows.

        Raises
        ------
        FocalstackError
            For a stated aperture that is neither.
        """
        render = self.extra.get("render")
        stated = self.extra.get("aperture", render.get("aperture") if isinstance(render, dict) else None)
        if stated is None:
            return "cells"
        if stated not in APERTURES:
            raise FocalstackError(f"the stack's header states aperture {stated!r}: choose from {', '.join(APERTURES)}")
        return stated

    def __repr__(self) -> str:
        ny, nx = self.camera.resolution
        return (f"FocalStack({self.camera.n_planes} planes of {nx} x {ny} px, {_channels(self.channels)}, "
                f"{self.grid} grid{_render(self.provenance)})")

    def _repr_png_(self) -> bytes:
        """The planes side by side, each at its own white level (a notebook shows this)."""

        planes = np.stack([_unit_white(p) for p in np.asarray(self.data, dtype=np.float64)])
        return png_bytes(contact_sheet(planes, columns=self.camera.n_planes), white=1.0)


@dataclass
class LightField:
    """In-camera light field on the reference plane, ``data[v, u, y, x]`` (``[..., c]`` for RGB).

    The spatial grid is the camera's resolution plus ``margin`` pixels on every
    side; closed aperture cells hold zeros.
    """

    data: np.ndarray
    camera: Camera
    margin: int = 0
    provenance: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.margin = integer("margin [pixels]", self.margin, minimum=0)
        ny, nx = self.camera.resolution
        expected = (*self.camera.views, ny + 2 * self.margin, nx + 2 * self.margin)
        _check_shape("light field", self.data, expected)

    @property
    def channels(self) -> int:
        return 1 if self.data.ndim == 4 else self.data.shape[-1]

    def __repr__(self) -> str:
        ny, nx = self.camera.resolution
        nv, nu = self.camera.views
        return (f"LightField({nu} x {nv} views of {nx} x {ny} px, margin {self.margin}, {_channels(self.channels)}"
                f"{_render(self.provenance)})")

    def _repr_png_(self) -> bytes:
        """The central view (a notebook shows this)."""
        nv, nu = self.camera.views
        return png_bytes(self.interior()[nv // 2, nu // 2])

    def interior(self) -> np.ndarray:
        """The light field on the camera's field of view, without the margin."""
        m = self.margin
        if m == 0:
            return self.data
        return self.data[:, :, m:-m, m:-m]


def _channels(count: int) -> str:
    return f"{count} channel{'s' if count > 1 else ''}"


def _render(record: Mapping[str, Any]) -> str:
    """``, render <id>`` for a repr, where the file records one."""
    own = record.get("render_id") if isinstance(record, Mapping) else None
    return f", render {own}" if isinstance(own, str) else ""


def _unit_white(image: np.ndarray) -> np.ndarray:
    """``image`` over its 99.5th percentile (a transparent plane holds 2 % of the reference's light)."""
    white = float(np.percentile(image, 99.5)) if image.size else 0.0
    return image / white if white > 0 else image


def _check_shape(what: str, data: np.ndarray, expected: tuple[int, ...]) -> None:
    if not isinstance(data, np.ndarray):
        raise FocalstackError(f"{what} data must be a NumPy array")
    ok = data.shape == expected or (data.ndim == len(expected) + 1 and data.shape[:-1] == expected
                                    and data.shape[-1] == 3)
    if not ok:
        raise FocalstackError(f"{what} has shape {data.shape}, but its camera needs {expected} (or with 3 colours)")


# ---------------------------------------------------------------------- EXR core
#: Most channels one OpenEXR file holds (the library counts them in 16 bits).
MAX_CHANNELS = 32767


@contextlib.contextmanager
def _native_output() -> Iterator[list[str]]:
    """Collect what OpenEXR prints while the block runs: on file descriptors 1 and 2 (its C
    core) and on ``sys.stdout`` / ``sys.stderr`` (its Python binding's warnings).

    The lines go into the yielded list when the block ends, for the one-line error
    message; the caller passes them on (to stderr) when nothing failed.
    """
    lines: list[str] = []
    sys.stdout.flush()
    sys.stderr.flush()
    saved = {fd: os.dup(fd) for fd in (1, 2)}
    python = io.StringIO()
    with tempfile.TemporaryFile() as sink:
        for fd in saved:
            os.dup2(sink.fileno(), fd)
        try:
            with contextlib.redirect_stdout(python), contextlib.redirect_stderr(python):
                yield lines
        finally:
            _flush_c_stdio()  # C's stdout buffer may still hold the library's lines
            for fd, copy in saved.items():
                os.dup2(copy, fd)
                os.close(copy)
            sink.seek(0)
            text = sink.read().decode(errors="replace") + python.getvalue()
            lines.extend(line for line in text.splitlines() if line.strip())


def _flush_c_stdio() -> None:
    import ctypes

    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError, TypeError):  # no C library to ask (e.g. Windows): nothing buffered there
        pass


def _echo(lines: list[str]) -> None:
    if lines:
        print("\n".join(lines), file=sys.stderr)


def _write_exr(path: Path, channels: Mapping[str, np.ndarray], attribute: str, meta: Mapping[str, Any]) -> Path:
    import OpenEXR

    if len(channels) > MAX_CHANNELS:
        raise FocalstackError(f"cannot write {path}: {len(channels)} channels, but an OpenEXR file holds at most "
                              f"{MAX_CHANNELS}")
    header = {
        "compression": OpenEXR.ZIP_COMPRESSION,
        "type": OpenEXR.scanlineimage,
        attribute: json.dumps(meta, default=json_default),
    }
    pixels = {name: np.ascontiguousarray(img, dtype=np.float32) for name, img in channels.items()}

    def writer(tmp: Path) -> None:
        with _native_output() as native:
            try:
                with OpenEXR.File(header, pixels) as exr:
                    exr.write(str(tmp))
            except Exception as exc:  # OpenEXR raises RuntimeError, the details go to fd 2
                failure = exc
            else:
                failure = None
        if failure is not None:
            detail = (native[0] if native else str(failure)).replace(str(tmp), str(path))
            raise FocalstackError(f"cannot write {path}: {detail}") from None
        _echo([line.replace(str(tmp), str(path)) for line in native])

    return write_atomic(path, writer)


def _open_exr(path: Path, *, header_only: bool = False) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The header and (unless ``header_only``) the channels of an EXR file, or a one-line refusal."""
    import OpenEXR

    if not path.is_file():
        raise FocalstackError(f"{path}: no such file")
    with _native_output() as native:
        try:
            with OpenEXR.File(str(path), separate_channels=True, header_only=header_only) as exr:
                header = dict(exr.header())  # the File owns its header dict and clears it on close
                channels = {} if header_only else {name: np.array(ch.pixels) for name, ch in exr.channels().items()}
        except Exception as exc:  # OpenEXR reports truncation and foreign formats as RuntimeError
            failure = exc
        else:
            failure = None
    if failure is not None:
        # The library's first line names the damage; the exception often only says "0 parts".
        detail = native[0].removeprefix(f"{path}: ") if native else str(failure)
        raise FocalstackError(f"{path}: not a readable OpenEXR file (truncated or corrupt?): {detail}") from None
    _echo(native)
    return header, channels


def header_attributes(path: str | os.PathLike) -> list[str]:
    """The names of an EXR file's header attributes (``focalstack``, ``lightfield`` ...), pixels unread."""
    return sorted(_open_exr(Path(path), header_only=True)[0])


#: Header attribute -> what a file with it holds (the hint of a reader handed another kind of file).
_KINDS = {"focalstack": "focal stack", "lightfield": "light field", "depth": "ground-truth depth map",
          "product": "product image (refocus, views, depth estimate ...)"}


def _read_exr(path: str | os.PathLike, attribute: str, what: str) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    path = Path(path)
    header, channels = _open_exr(path)
    if attribute not in header:
        other = [kind for a, kind in _KINDS.items() if a in header and a != attribute]
        hint = f"; it is a {other[0]}" if other else ""
        raise FocalstackError(f"{path}: not a focalstack {what}: the header has no '{attribute}' attribute{hint}")
    try:
        meta = json.loads(header[attribute])
    except (TypeError, ValueError) as exc:
        raise FocalstackError(f"{path}: the '{attribute}' header is not valid JSON: {exc}") from None
    except RecursionError:  # JSON nested thousands deep: no header of ours is
        raise FocalstackError(f"{path}: the '{attribute}' header is nested too deeply to be one of ours") from None
    if not isinstance(meta, dict):
        raise FocalstackError(f"{path}: the '{attribute}' header must hold a JSON object")
    for key in ("camera", "provenance"):  # what every reader looks into
        if key in meta and not isinstance(meta[key], dict):
            raise FocalstackError(f"{path}: metadata {key!r} must be a JSON object, got {type(meta[key]).__name__}")
    return meta, channels


def _gather(path: Path, channels: dict[str, np.ndarray], names: list[str], colours: tuple[str, ...],
            shape: tuple[int, int]) -> np.ndarray:
    """Stack channels ``name.colour`` into ``[len(names), *shape, (c)]`` and check them."""
    wanted = [f"{n}.{c}" for n in names for c in colours]
    missing = [w for w in wanted if w not in channels]
    if missing:
        raise FocalstackError(f"{path}: channel {missing[0]!r} is missing: the metadata does not match the pixels")
    extra = sorted(set(channels) - set(wanted))
    if extra:
        raise FocalstackError(f"{path}: unexpected channel {extra[0]!r}: the metadata does not match the pixels")
    # Every size is checked before the array is made: a header claiming 1e12 pixels fails here, in one line.
    for name in wanted:
        if channels[name].shape != shape:
            raise FocalstackError(f"{path}: channel {name} is {channels[name].shape[1]} x {channels[name].shape[0]} "
                                  f"pixels, the metadata says {shape[1]} x {shape[0]}")
    out = np.empty((len(names), *shape, len(colours)), dtype=np.float32)
    for i, n in enumerate(names):
        for c, colour in enumerate(colours):
            out[i, ..., c] = channels[f"{n}.{colour}"]
    if not np.isfinite(out).all():
        bad = int(np.flatnonzero(~np.isfinite(out).reshape(len(names), -1).all(axis=1))[0])
        raise FocalstackError(f"{path}: channel {names[bad]} contains NaN or infinite values")
    return out[..., 0] if len(colours) == 1 else out


def _colours(path: Path, meta: Mapping[str, Any]) -> tuple[str, ...]:
    n = meta.get("channels", 1)
    if n not in _COLOUR:
        raise FocalstackError(f"{path}: metadata 'channels' must be 1 or 3, got {n!r}")
    return _COLOUR[n]


def _check_version(path: Path, meta: Mapping[str, Any]) -> None:
    version = meta.get("version", 1)
    if isinstance(version, bool) or version not in READABLE_VERSIONS:
        known = ", ".join(map(str, READABLE_VERSIONS))
        raise FocalstackError(f"{path}: format version {version!r} is not one this focalstack reads ({known}): "
                              "written by a newer version?")


def _camera(path: Path, meta: Mapping[str, Any]) -> Camera:
    """The camera of a header, with each plane's recorded ``focus_distance`` checked against the thin lens."""
    try:
        camera = Camera.from_metadata(meta)
    except FocalstackError as exc:
        raise FocalstackError(f"{path}: {exc}") from None
    for i, (plane, z) in enumerate(zip(meta["planes"], camera.focus_distances)):
        recorded = plane.get("focus_distance")
        if recorded is None:
            continue
        if not is_number(recorded) or not math.isclose(recorded, z, rel_tol=FOCUS_RTOL):
            raise FocalstackError(
                f"{path}: metadata planes[{i}].focus_distance is {recorded!r} m but its distance "
                f"{camera.plane_distances[i]} m and the focal length {camera.focal_length} m give {z:.9g} m "
                f"(thin lens 1/f = 1/z + 1/F, relative tolerance {FOCUS_RTOL:g}): inconsistent metadata")
    return camera


_STACK_KEYS = ("format", "version", "channels", "camera", "planes", "reference_distance", "grid", "provenance")
_LF_KEYS = ("format", "version", "channels", "camera", "planes", "reference_distance", "du", "views",
            "open_cells", "margin", "provenance")


# ---------------------------------------------------------------------- focal stacks
def plane_channel(i: int) -> str:
    return f"plane{i:02d}"


def write_stack(path: str | os.PathLike, stack: FocalStack) -> Path:
    """Write a focal stack atomically; the header records camera, planes, grid and provenance."""
    meta = {"format": "focalstack", "version": FORMAT_VERSION, "channels": stack.channels,
            **stack.camera.to_metadata(), "grid": stack.grid, "provenance": stack.provenance, **stack.extra}
    colours = _COLOUR[stack.channels]
    data = stack.data if stack.channels > 1 else stack.data[..., None]
    channels = {f"{plane_channel(i)}.{c}": data[i, ..., k]
                for i in range(stack.camera.n_planes) for k, c in enumerate(colours)}
    return _write_exr(Path(path), channels, "focalstack", meta)


def read_stack(path: str | os.PathLike) -> FocalStack:
    """Read and check a focal stack written by :func:`write_stack`."""
    path = Path(path)
    meta, channels = _read_exr(path, "focalstack", "focal stack")
    _check_version(path, meta)
    camera = _camera(path, meta)
    data = _gather(path, channels, [plane_channel(i) for i in range(camera.n_planes)], _colours(path, meta),
                   camera.resolution)
    grid = meta.get("grid")
    if grid not in GRIDS:
        raise FocalstackError(f"{path}: metadata 'grid' must be one of {', '.join(GRIDS)}, got {grid!r}")
    extra = {k: v for k, v in meta.items() if k not in _STACK_KEYS}
    return FocalStack(data, camera, grid, meta.get("provenance", {}), extra)


# ---------------------------------------------------------------------- light fields
def view_channel(q: int, p: int) -> str:
    return f"v{q:02d}u{p:02d}"


def write_lightfield(path: str | os.PathLike, lightfield: LightField) -> Path:
    """Write the open views of a light field atomically, with ``du``, the view grid and the margin."""
    cam = lightfield.camera
    cells = np.argwhere(cam.open_cells)
    meta = {"format": "lightfield", "version": FORMAT_VERSION, "channels": lightfield.channels,
            **cam.to_metadata(), "du": cam.du, "views": list(cam.views), "open_cells": cells.tolist(),
            "margin": lightfield.margin, "provenance": lightfield.provenance, **lightfield.extra}
    colours = _COLOUR[lightfield.channels]
    data = lightfield.data if lightfield.channels > 1 else lightfield.data[..., None]
    channels = {f"{view_channel(q, p)}.{c}": data[q, p, ..., k] for q, p in cells for k, c in enumerate(colours)}
    return _write_exr(Path(path), channels, "lightfield", meta)


def read_lightfield(path: str | os.PathLike) -> LightField:
    """Read and check a light field written by :func:`write_lightfield`; closed cells come back as zeros."""
    path = Path(path)
    meta, channels = _read_exr(path, "lightfield", "light field")
    _check_version(path, meta)
    for key in ("du", "views", "open_cells", "margin"):
        if key not in meta:
            raise FocalstackError(f"{path}: metadata is missing {key!r}")
    camera = _camera(path, meta)
    if meta["views"] != list(camera.views):
        raise FocalstackError(f"{path}: metadata 'views' {meta['views']!r} differs from the camera's "
                              f"{list(camera.views)}")
    du = number(f"{path}: metadata 'du'", meta["du"], low=0)
    if not isinstance(meta["open_cells"], list) or not all(isinstance(c, list) for c in meta["open_cells"]):
        raise FocalstackError(f"{path}: metadata 'open_cells' must be a list of [row, column] pairs")
    if not np.isclose(du, camera.du, rtol=1e-9):
        raise FocalstackError(f"{path}: metadata 'du' {meta['du']} differs from the camera's {camera.du}")
    cells = np.argwhere(camera.open_cells).tolist()
    if sorted(map(list, meta["open_cells"])) != cells:
        raise FocalstackError(f"{path}: metadata 'open_cells' does not match the aperture of the camera")
    margin = integer(f"{path}: metadata 'margin'", meta["margin"], minimum=0)
    ny, nx = camera.resolution
    views = _gather(path, channels, [view_channel(q, p) for q, p in cells], _colours(path, meta),
                    (ny + 2 * margin, nx + 2 * margin))
    data = np.zeros((*camera.views, *views.shape[1:]), dtype=np.float32)
    data[camera.open_cells] = views
    extra = {k: v for k, v in meta.items() if k not in _LF_KEYS}
    return LightField(data, camera, margin, meta.get("provenance", {}), extra)


# ---------------------------------------------------------------------- ground-truth depth
#: Header attribute of a ground-truth depth file, and its two channels.
DEPTH_ATTRIBUTE = "depth"
DEPTH_CHANNELS = ("Z", "disparity")
#: Relative tolerance of a depth file's disparity against that of its ``Z`` (both stored as float32),
#: relative to the disparity scale ``1 + F_ref du / (dx z)`` of each pixel.
DISPARITY_RTOL = 1e-5
_DEPTH_KEYS = ("format", "version", "camera", "planes", "reference_distance", "channels_meaning", "provenance")
_DEPTH_MEANING = {
    "Z": "object distance [m] along the optical axis (camera frame) of the first surface met by the ray from the "
         "aperture centre (u = v = 0) through the pixel centre; +inf where the ray meets nothing",
    "disparity": "HCI disparity [px per view step]: d = -(F_ref/F(Z) - 1) du/dx, positive for objects nearer than "
                 "the reference plane's focus; where Z = +inf, the disparity of infinity (or below it)",
}


def disparity_scale(camera: Camera) -> float:
    r"""``K = F_ref du / dx`` [m px]: the disparity is :math:`d = K (1/z - 1/z_{ref})` pixels per view step."""
    return camera.reference_distance * camera.du / camera.pixel_pitch


def disparity_of_depth(camera: Camera, depth: float | np.ndarray) -> np.ndarray:
    r"""Disparity in the HCI sense [px per view step] of objects at ``depth`` [m] (``inf`` allowed).

    An object imaged at ``F`` moves by ``(F_ref/F - 1) du/dx`` pixels per view step
    (``DESIGN.md`` section 2); the HCI benchmark counts the opposite direction, so

    .. math:: d = -(F_{ref}/F - 1)\,\frac{du}{dx} = K\Big(\frac1z - \frac1{z_{ref}}\Big), \qquad K = \frac{F_{ref}\,du}{dx},

    with ``1/F = 1/f - 1/z``: positive for objects nearer than the reference plane's focus
    ``z_ref``, zero there, ``-K/z_ref`` at infinity. Depths at or inside the focal length are refused.
    """
    depth = np.asarray(depth, dtype=float)
    if np.any(~(depth > camera.focal_length)):
        raise FocalstackError(f"object distances must lie beyond the focal length {camera.focal_length} m, "
                              f"got {np.atleast_1d(depth).min():.6g} m")
    shear = shear_of_distance(camera.reference_distance, image_distance(camera.focal_length, depth))
    return -shear * camera.du / camera.pixel_pitch


def depth_of_disparity(camera: Camera, disparity: float | np.ndarray) -> np.ndarray:
    """Object distance [m] of an HCI disparity (inverse of :func:`disparity_of_depth`); ``inf`` at or below infinity's."""
    shear = -np.asarray(disparity, dtype=float) * camera.pixel_pitch / camera.du
    with np.errstate(divide="ignore", invalid="ignore"):
        distance = camera.reference_distance / (1.0 + shear)
        z = object_distance(camera.focal_length, distance)
    return np.where((distance > camera.focal_length) & np.isfinite(z) & (z > 0), z, np.inf)


@dataclass
class DepthTruth:
    """Ground-truth depth of the central view on a camera's field of view (``n_y x n_x``, float64).

    The central view is the pinhole at the aperture centre ``u = v = 0``, the point the
    plane sweep of :func:`focalstack.lightfield.products.depth_map` shears about.

    Attributes
    ----------
    depth : ndarray
        ``Z`` [m], the distance along the optical axis of the first surface on each
        pixel's central ray; ``+inf`` where that ray meets nothing (an invalid pixel).
    disparity : ndarray
        HCI disparity [px per view step] (:func:`disparity_of_depth`); where ``Z`` is
        ``+inf`` the disparity of infinity (a benchmark file may hold less).
    camera : Camera
        The camera whose central view this is.
    provenance, extra : dict
        How it was made; further header entries.
    """

    depth: np.ndarray
    disparity: np.ndarray
    camera: Camera
    provenance: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("depth", "disparity"):
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if value.shape != self.camera.resolution:
                raise FocalstackError(f"the depth truth's {name} has shape {value.shape}, but its camera needs "
                                      f"{self.camera.resolution}")
            setattr(self, name, value)
        problem = _depth_problem(self.depth, self.disparity, self.camera)
        if problem is not None:
            raise FocalstackError(f"depth truth: {problem}")

    @classmethod
    def from_depth(cls, depth: np.ndarray, camera: Camera, provenance: dict[str, Any] | None = None,
                   extra: dict[str, Any] | None = None) -> "DepthTruth":
        """The truth of a depth map ``Z`` [m] (``+inf`` where nothing is hit), its disparity derived."""
        depth = np.asarray(depth, dtype=np.float64)
        return cls(depth, disparity_of_depth(camera, depth), camera, dict(provenance or {}), dict(extra or {}))

    @classmethod
    def from_disparity(cls, disparity: np.ndarray, camera: Camera, provenance: dict[str, Any] | None = None,
                       extra: dict[str, Any] | None = None) -> "DepthTruth":
        """The truth of an HCI disparity map, its depth derived (:func:`depth_of_disparity`)."""
        disparity = np.asarray(disparity, dtype=np.float64)
        return cls(depth_of_disparity(camera, disparity), disparity, camera, dict(provenance or {}), dict(extra or {}))

    @property
    def valid(self) -> np.ndarray:
        """Pixels with a finite depth (their central ray met a surface)."""
        return np.isfinite(self.depth)

    def __repr__(self) -> str:
        ny, nx = self.camera.resolution
        return f"DepthTruth({nx} x {ny} px, {int(self.valid.sum())} valid{_render(self.provenance)})"


def _depth_problem(depth: np.ndarray, disparity: np.ndarray, camera: Camera) -> str | None:
    """Why a pair of ``Z`` and disparity maps is not a depth truth of ``camera`` (``None`` when it is)."""
    if np.isnan(depth).any() or np.isnan(disparity).any():
        which = "Z" if np.isnan(depth).any() else "disparity"
        return f"channel {which} contains NaN values"
    if not np.isfinite(disparity).all():
        return "channel disparity contains infinite values"
    finite = np.isfinite(depth)
    if (depth == -np.inf).any() or (depth[finite] <= camera.focal_length).any():
        low = float(np.min(depth))
        return (f"channel Z holds {low:.6g} m, not an object distance beyond the focal length "
                f"{camera.focal_length} m (or +inf)")
    scale = disparity_scale(camera)
    z_ref = float(object_distance(camera.focal_length, camera.reference_distance))
    expected = disparity_of_depth(camera, depth)
    tolerance = DISPARITY_RTOL * (1.0 + scale / np.where(finite, depth, np.inf) + scale / z_ref)
    bad = np.where(finite, np.abs(disparity - expected) > tolerance, disparity > expected + tolerance)
    if bad.any():
        k = np.unravel_index(int(np.argmax(bad)), bad.shape)
        return (f"the disparity {disparity[k]:.6g} px at row {k[0]}, column {k[1]} is not that of its Z "
                f"{depth[k]:.6g} m ({expected[k]:.6g} px with this camera): metadata and pixels disagree")
    return None


def write_depth_truth(path: str | os.PathLike, truth: DepthTruth) -> Path:
    """Write a ground-truth depth map atomically: channels ``Z`` [m] and ``disparity`` [px], float32.

    ``Z`` is ``+inf`` (an IEEE infinity in the file) where the central ray meets nothing.
    The header ``depth`` holds the camera, the meaning of each channel and the provenance.
    """
    meta = {"format": "depth", "version": FORMAT_VERSION, **truth.camera.to_metadata(),
            "channels_meaning": _DEPTH_MEANING, "provenance": truth.provenance, **truth.extra}
    return _write_exr(Path(path), {"Z": truth.depth, "disparity": truth.disparity}, DEPTH_ATTRIBUTE, meta)


def read_depth_truth(path: str | os.PathLike) -> DepthTruth:
    """Read and check a depth map written by :func:`write_depth_truth`; any other file is refused in one line."""
    path = Path(path)
    meta, channels = _read_exr(path, DEPTH_ATTRIBUTE, "ground-truth depth map")
    _check_version(path, meta)
    if meta.get("format") != "depth":
        raise FocalstackError(f"{path}: metadata 'format' must be 'depth', got {meta.get('format')!r}")
    camera = _camera(path, meta)
    names = sorted(channels)
    if names != sorted(DEPTH_CHANNELS):
        raise FocalstackError(f"{path}: a depth map has the channels {', '.join(DEPTH_CHANNELS)}, this file "
                              f"{', '.join(names) or 'none'}")
    ny, nx = camera.resolution
    for name in DEPTH_CHANNELS:
        if channels[name].shape != camera.resolution:
            raise FocalstackError(f"{path}: channel {name} is {channels[name].shape[1]} x {channels[name].shape[0]} "
                                  f"pixels, the metadata says {nx} x {ny}")
    depth, disparity = (channels[name].astype(np.float64) for name in DEPTH_CHANNELS)
    problem = _depth_problem(depth, disparity, camera)  # what DepthTruth would refuse, named by the file
    if problem:
        raise FocalstackError(f"{path}: {problem}")
    extra = {k: v for k, v in meta.items() if k not in _DEPTH_KEYS}
    return DepthTruth(depth, disparity, camera, meta.get("provenance", {}), extra)


# ---------------------------------------------------------------------- previews
def png_bytes(image: np.ndarray, *, white: float | None = None) -> bytes:
    """A linear image as the bytes of an 8-bit sRGB PNG (:func:`~focalstack.plotting.srgb8`).

    ``white`` is the linear value shown as full white (default: the 99.5th
    percentile, so a few hot pixels do not darken the preview).
    """
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(srgb8(image, white)).save(buffer, format="PNG")
    return buffer.getvalue()


def write_png(path: str | os.PathLike, image: np.ndarray, *, white: float | None = None) -> Path:
    """Write a linear image as an 8-bit sRGB PNG (:func:`png_bytes`), atomically."""
    encoded = png_bytes(image, white=white)
    return write_atomic(path, lambda tmp: Path(tmp).write_bytes(encoded))


# ---------------------------------------------------------------------- single images
def write_image_exr(path: str | os.PathLike, image: np.ndarray, meta_attribute: str, meta: Mapping[str, Any], *,
                    channels: tuple[str, ...] | None = None) -> Path:
    """Write one image (a product: refocused image, view, depth map ...) as EXR, atomically.

    ``image`` is ``(H, W)`` (channel ``Y``), ``(H, W, 3)`` (``R, G, B``) or
    ``(H, W, k)`` with ``k`` names in ``channels``; ``meta`` goes as JSON under the
    header attribute ``meta_attribute`` and should carry a
    :func:`~focalstack.provenance.provenance` record.
    """
    image = np.asarray(image)
    planes = image[..., None] if image.ndim == 2 else image
    if planes.ndim != 3:
        raise FocalstackError(f"an image must be (H, W) or (H, W, channels), got shape {image.shape}")
    names = channels if channels is not None else _COLOUR.get(planes.shape[-1])
    if names is None or len(names) != planes.shape[-1]:
        raise FocalstackError(f"an image of {planes.shape[-1]} channels needs as many channel names, got {names!r}")
    return _write_exr(Path(path), {n: planes[..., k] for k, n in enumerate(names)}, meta_attribute, meta)


def read_image_exr(path: str | os.PathLike, meta_attribute: str) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Read an image written by :func:`write_image_exr`: ``(channels by name, metadata)``."""
    meta, channels = _read_exr(path, meta_attribute, "image")
    return channels, meta
