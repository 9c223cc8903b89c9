"""A self-contained static page to explore light fields in the browser (``focalstack view``).

The page (``index.html`` and ``viewer.js`` of ``viewer-page/``) refocuses by the same
shift-and-add as :func:`focalstack.lightfield.products.refocus` on WebGL2 (on the CPU in a
2D canvas where WebGL2 is missing or its context is lost) and reads every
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
from typing import Any, Sequence

import numpy as np

from focalstack.camera import check_same_camera
from focalstack.describe import describe_lines, summary
from focalstack.errors import FocalstackError
from focalstack.files import FocalStack, LightField
from focalstack.lightfield import products
from focalstack.output import check_output_folder, file_set, json_default
from focalstack.progress import progress_bar
from focalstack.recon.metrics import check_comparable, recorded_truth_floor, score_lightfield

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


def best_focus_depth(estimate: products.DepthMap, *, low_confidence: float) -> float:
    """Object distance [m] where most of the scene is in focus: the mode of the depth map over its sweep.

    Each pixel whose confidence reaches ``low_confidence`` votes, with its confidence,
    for the sweep step nearest its shear; the page opens at the winning step's depth. A
    scene with no confident pixel opens at the middle of the sweep (in ``1/z``).
    """
    shears = estimate.sweep_shears
    step = np.abs(estimate.shear[..., None] - shears).argmin(axis=-1)
    votes = np.where(estimate.confidence >= low_confidence, estimate.confidence, 0.0)
    tally = np.bincount(step.ravel(), weights=votes.ravel(), minlength=shears.size)
    best = int(tally.argmax()) if tally.max() > 0 else shears.size // 2
    return float(estimate.sweep_depths[best])


#: Confidence below which the page marks a pixel's depth as unreliable (no texture to match).
LOW_CONFIDENCE = 0.2


def _lightfield_entry(lightfield: LightField, source: str) -> dict[str, Any]:
    """The open views (``(n_open, gy, gx[, c])`` in row-major cell order, 8-bit coded) and the file's facts."""
    return {"source": str(source), "margin": lightfield.margin, **encode(lightfield.data[lightfield.camera.open_cells]),
            "facts": describe_lines(summary(source, lightfield), lightfield), "header": _header(lightfield)}


def _header(item: FocalStack | LightField) -> dict[str, Any]:
    return {"camera": item.camera.to_metadata(), "provenance": item.provenance, "extra": item.extra}


def _reconstruction_entry(lightfield: LightField, source: str, truth: LightField | None) -> dict[str, Any]:
    """A light field the page can show: its views, its depth map for click-to-focus and the overlay, its score."""
    far = depth_range(lightfield)[1]
    estimate = products.depth_map(lightfield, depths=SWEEP_DEPTHS)
    depth = np.where(np.isfinite(estimate.depth), estimate.depth, far).astype(np.float32)
    entry = {**_lightfield_entry(lightfield, source), "depth_map": _pack(depth),
             "confidence": _pack(estimate.confidence.astype(np.float32)),
             "best_depth": best_focus_depth(estimate, low_confidence=LOW_CONFIDENCE)}
    if truth is not None:
        scored = score_lightfield(lightfield, truth)
        entry["score"] = {"re": scored["re"], "max_re": scored["max_re"], "psnr": scored["psnr"]}
    return entry


def check_inputs(lightfields: Sequence[LightField], truth: LightField | None, stack: FocalStack | None,
                 paths: dict[str, Any]) -> None:
    """Refuse, in one line naming the file, light fields, a truth or a stack of different cameras."""
    first, first_path = lightfields[0], paths["lightfields"][0]
    for lightfield, path in zip(lightfields[1:], paths["lightfields"][1:]):
        try:
            check_comparable(lightfield, first)
        except FocalstackError as exc:
            raise FocalstackError(f"{path} does not match {first_path}: {exc}") from None
    if truth is not None:
        try:
            check_comparable(first, truth)
        except FocalstackError as exc:
            raise FocalstackError(f"--truth {paths['truth']} does not match {first_path}: {exc}") from None
    if stack is not None:
        check_same_camera(stack.camera, first.camera, aspects=("optics", "planes"),
                          what=f"{paths['stack']} is from another camera than {first_path} in")
        if stack.channels != first.channels:
            raise FocalstackError(f"{paths['stack']} has {stack.channels} channels against {first.channels} "
                                  f"of {first_path}")


def page_data(lightfields: Sequence[LightField], *, sources: Sequence[str], truth: LightField | None = None,
              stack: FocalStack | None = None, truth_source: str | None = None, stack_source: str | None = None,
              depth: float | None = None, progress: bool = True) -> dict[str, Any]:
    """Everything the page needs, as one JSON-able dictionary (``window.FOCALSTACK``).

    ``depth`` [m] is where the page opens (default: the first light field's depth of best
    focus, :func:`best_focus_depth`); a fragment in the page's address overrides it.
    """
    first = lightfields[0]
    cam = first.camera
    near, far = depth_range(first)
    if depth is not None and not near * (1 - 1e-9) <= depth <= far * (1 + 1e-9):
        raise FocalstackError(f"--depth {depth:g} m is outside the light field's working range "
                              f"{near:.4g} - {far:.4g} m (the page's depth slider)")
    q, p = np.nonzero(cam.open_cells)
    entries = [_reconstruction_entry(lf, source, truth)
               for lf, source in progress_bar(list(zip(lightfields, sources)), desc="viewer: depth maps and scores",
                                              unit="light field", enabled=progress)]
    data: dict[str, Any] = {
        "camera": {
            "focal_length": cam.focal_length, "reference_distance": cam.reference_distance,
            "pixel_pitch": cam.pixel_pitch, "du": cam.du, "resolution": list(cam.resolution),
            "views": list(cam.views), "cells": [[int(a), int(b)] for a, b in zip(q, p)],
            "u": [float(cam.u_coords[b]) for b in p], "v": [float(cam.v_coords[a]) for a in q],
            "aperture_diameter": cam.aperture_diameter, "working_range": [near, far],
        },
        "channels": first.channels,
        "white": white_level(first),
        "low_confidence": LOW_CONFIDENCE,
        "start_depth": float(np.clip(entries[0]["best_depth"] if depth is None else depth, near, far)),
        "lightfields": entries,
    }
    if truth is not None:
        data["truth"] = {**_lightfield_entry(truth, str(truth_source)), "floor": recorded_truth_floor(truth)}
    if stack is not None:
        weights = np.asarray(stack.camera.weights, dtype=np.float64)
        shape = (-1,) + (1,) * (stack.data.ndim - 1)
        data["stack"] = {"source": str(stack_source), "grid": stack.grid, "weights": weights.tolist(),
                         "distances": stack.camera.plane_distances.tolist(),
                         "facts": describe_lines(summary(str(stack_source), stack), stack), "header": _header(stack),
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

