"""A self-contained static page to explore a light field in the browser (``focalstack view``).

The page (``index.html`` and ``viewer.js`` of ``viewer-page/``) refocuses by the same
shift-and-add as :func:`focalstack.lightfield.products.refocus` on WebGL2 and reads every
number from ``data.js``, a script that sets ``window.FOCALSTACK``: a page opened from
the file system cannot ``fetch()`` its neighbours, but it may load scripts. Nothing
leaves the file system.

Light fields travel as 8 bits per sample on a square-root scale,
``x = lo + (b / 255)^2 (hi - lo)``, which keeps the relative precision roughly even
over the dark and bright parts and the data near 1 byte per sample before compression.
"""

from __future__ import annotations

import base64
import json
import zlib
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from focalstack.camera import check_same_camera
from focalstack.errors import FocalstackError
from focalstack.files import FocalStack, LightField
from focalstack.lightfield import products
from focalstack.output import check_output_folder, file_set, json_default
from focalstack.recon.metrics import check_comparable, score_lightfield

#: The page's own files, copied unchanged into the output folder.
PAGE_FILES = ("index.html", "viewer.js")
#: Depth samples of the click-to-focus estimate (plane sweep over the working range).
SWEEP_DEPTHS = 32


def _pack(array: np.ndarray) -> str:
    """The array's bytes, zlib-compressed (the page inflates them with ``DecompressionStream``), in base64."""
    return base64.b64encode(zlib.compress(np.ascontiguousarray(array).tobytes(), 9)).decode("ascii")


def _unpack(text: str, dtype: type) -> np.ndarray:
    return np.frombuffer(zlib.decompress(base64.b64decode(text)), dtype=dtype)


def encode(data: np.ndarray) -> dict[str, Any]:
    """8-bit square-root code of ``data``: ``{"lo", "hi", "bytes"}`` (see the module docstring)."""
    data = np.asarray(data, dtype=np.float64)
    lo, hi = float(data.min()), float(data.max())
    span = hi - lo if hi > lo else 1.0
    code = np.round(255.0 * np.sqrt((data - lo) / span)).astype(np.uint8)
    return {"lo": lo, "hi": lo + span, "bytes": _pack(code)}


def decode(entry: dict[str, Any], shape: tuple[int, ...]) -> np.ndarray:
    """Inverse of :func:`encode` (what the page computes), for tests and checks."""
    code = _unpack(entry["bytes"], np.uint8).reshape(shape)
    return entry["lo"] + (code / 255.0) ** 2 * (entry["hi"] - entry["lo"])


def white_level(lightfield: LightField) -> float:
    """Linear value shown as white at exposure 0: the 99.5th percentile of the open views, as ``views`` uses."""
    return float(np.percentile(lightfield.interior()[lightfield.camera.open_cells], 99.5)) or 1.0


def depth_range(lightfield: LightField) -> tuple[float, float]:
    """Near and far object distance [m] of the depth slider: the plane sweep's range."""
    shears = products.sweep_shears(lightfield.camera, 3)
    near, far = (float(z) for z in products.depth_of_shear(lightfield.camera, shears[[0, -1]]))
    return near, far


def _lightfield_entry(lightfield: LightField) -> dict[str, Any]:
    cam = lightfield.camera
    return encode(lightfield.data[cam.open_cells])  # (n_open, gy, gx[, c]) in row-major cell order


def check_inputs(lightfield: LightField, truth: LightField | None, stack: FocalStack | None,
                 paths: dict[str, str]) -> None:
    """Refuse, in one line naming the file, a truth or a stack of another camera than the light field's."""
    if truth is not None:
        try:
            check_comparable(lightfield, truth)
        except FocalstackError as exc:
            raise FocalstackError(f"--truth {paths['truth']} does not match {paths['lightfield']}: {exc}") from None
    if stack is not None:
        check_same_camera(stack.camera, lightfield.camera, aspects=("optics", "planes"),
                          what=f"{paths['stack']} is from another camera than {paths['lightfield']} in")
        if stack.channels != lightfield.channels:
            raise FocalstackError(f"{paths['stack']} has {stack.channels} channels against {lightfield.channels} "
                                  f"of {paths['lightfield']}")


def page_data(lightfield: LightField, *, truth: LightField | None = None, stack: FocalStack | None = None,
              source: str = "", truth_source: str | None = None, stack_source: str | None = None) -> dict[str, Any]:
    """Everything the page needs, as one JSON-able dictionary (``window.FOCALSTACK``)."""
    cam = lightfield.camera
    near, far = depth_range(lightfield)
    estimate = products.depth_map(lightfield, depths=SWEEP_DEPTHS)
    depth = np.where(np.isfinite(estimate.depth), estimate.depth, far).astype(np.float32)
    q, p = np.nonzero(cam.open_cells)
    data: dict[str, Any] = {
        "source": str(source),
        "camera": {
            "focal_length": cam.focal_length, "reference_distance": cam.reference_distance,
            "pixel_pitch": cam.pixel_pitch, "du": cam.du, "resolution": list(cam.resolution),
            "views": list(cam.views), "cells": [[int(a), int(b)] for a, b in zip(q, p)],
            "u": [float(cam.u_coords[b]) for b in p], "v": [float(cam.v_coords[a]) for a in q],
            "aperture_diameter": cam.aperture_diameter, "working_range": [near, far],
        },
        "margin": lightfield.margin, "channels": lightfield.channels,
        "white": white_level(lightfield),
        "lightfield": _lightfield_entry(lightfield),
        "depth_map": _pack(depth),
        "header": {"camera": cam.to_metadata(), "provenance": lightfield.provenance, "extra": lightfield.extra},
    }
    if truth is not None:

        scored = score_lightfield(lightfield, truth)
        data["truth"] = {"source": str(truth_source), "margin": truth.margin, **_lightfield_entry(truth)}
        data["score"] = {"re": scored["re"], "max_re": scored["max_re"], "psnr": scored["psnr"]}
    if stack is not None:
        weights = np.asarray(stack.camera.weights, dtype=np.float64)
        shape = (-1,) + (1,) * (stack.data.ndim - 1)
        data["stack"] = {"source": str(stack_source), "grid": stack.grid, "weights": weights.tolist(),
                         "distances": stack.camera.plane_distances.tolist(),
                         **encode(stack.data / weights.reshape(shape))}
    return data


#: The files of a viewer, relative to its folder.
VIEWER_FILES = (*PAGE_FILES, "data.js")


def write_viewer(folder: str | Path, data: dict[str, Any]) -> Path:
    """Write ``index.html``, ``viewer.js`` and ``data.js`` into ``folder`` as one set; returns the page."""
    folder = check_output_folder(folder)
    page = resources.files(__package__).joinpath("viewer-page")
    script = "window.FOCALSTACK = " + json.dumps(data, separators=(",", ":"), default=json_default) + ";\n"
    with file_set(folder) as stage:
        for name in PAGE_FILES:
            (stage / name).write_bytes(page.joinpath(name).read_bytes())
        (stage / "data.js").write_text(script, encoding="ascii")
    return folder / "index.html"

