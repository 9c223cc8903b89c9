"""What a focal stack, light field or product image holds, in a few facts instead of its JSON header.

``focalstack info`` prints them; the viewer's camera panel shows the same lines.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from focalstack.errors import FocalstackError
from focalstack.files import (
    DEPTH_ATTRIBUTE,
    DepthTruth,
    FocalStack,
    LightField,
    header_attributes,
    read_depth_truth,
    read_image_exr,
    read_lightfield,
    read_stack,
)
from focalstack.lightfield.products import PRODUCT_ATTRIBUTE
from focalstack.noise import MC_VARIANCE_KEY, NOISE_KEY, NOISE_MODELS
from focalstack.provenance import render_of


def read_any(path: str) -> FocalStack | LightField | DepthTruth | tuple[dict[str, Any], dict[str, Any]]:
    """The focal stack, light field, ground-truth depth or product image (``(channels, metadata)``) in ``path``."""
    attributes = header_attributes(path)  # the header alone: a large light field is read once
    if "focalstack" in attributes:
        return read_stack(path)
    if "lightfield" in attributes:
        return read_lightfield(path)
    if DEPTH_ATTRIBUTE in attributes:
        return read_depth_truth(path)
    if PRODUCT_ATTRIBUTE in attributes:
        return read_image_exr(path, PRODUCT_ATTRIBUTE)
    raise FocalstackError(f"{path}: an OpenEXR file, but not one of focalstack's (its header has no "
                          f"'focalstack', 'lightfield', '{DEPTH_ATTRIBUTE}' or '{PRODUCT_ATTRIBUTE}' attribute)")


def depth_summary(path: str, truth: DepthTruth) -> tuple[dict[str, Any], list[str]]:
    """The facts of a ground-truth depth map (``render``'s ``depth.exr``, ``import-hci``'s) and their lines."""
    ny, nx = truth.camera.resolution
    valid = np.isfinite(truth.depth)
    facts: dict[str, Any] = {"file": str(path), "kind": "ground-truth depth", "resolution": [ny, nx],
                             "valid_pixels": int(valid.sum()), "render_id": render_of(truth.provenance)}
    lines = [f"{path}: ground-truth depth of the central view, {nx} x {ny} px, {facts['valid_pixels']} pixels "
             f"on a surface ({valid.mean():.0%})"]
    if valid.any():
        facts["depth_range_m"] = [float(truth.depth[valid].min()), float(truth.depth[valid].max())]
        facts["disparity_range_px"] = [float(truth.disparity[valid].min()), float(truth.disparity[valid].max())]
        lines.append(f"depth {facts['depth_range_m'][0]:.4g} - {facts['depth_range_m'][1]:.4g} m, disparity "
                     f"{facts['disparity_range_px'][0]:.3g} to {facts['disparity_range_px'][1]:.3g} px per view step")
    lines.append(f"render id: {facts['render_id'] or 'none'}")
    return facts, lines


def noise_summary(item: FocalStack | LightField) -> dict[str, Any]:
    """What the file records about its noise: a noise record, a Monte Carlo variance, or nothing."""
    record = item.extra.get(NOISE_KEY)
    if isinstance(record, dict) and record.get("model") in NOISE_MODELS:
        return {"source": NOISE_MODELS[record["model"]], **record}
    variance = item.provenance.get(MC_VARIANCE_KEY)
    if variance is not None:
        sigma = np.sqrt(np.asarray(variance, dtype=np.float64))
        return {"source": "Monte Carlo (spread of the render's passes)", "sigma": sigma.tolist()}
    return {"source": "none recorded (recon estimates it from the data)"}


#: What ``info`` says of a stack's :attr:`~focalstack.files.FocalStack.aperture`.
APERTURE_MEANING = {"disc": "through the aperture disc", "cells": "summed over the light field's cells"}


def summary(path: str, item: FocalStack | LightField) -> dict[str, Any]:
    """The facts ``info`` prints, as JSON types."""
    cam, made = item.camera, item.provenance
    out: dict[str, Any] = {"file": str(path), "kind": "focal stack" if isinstance(item, FocalStack) else "light field",
                           "channels": item.channels, "shape": list(item.data.shape)}
    if isinstance(item, FocalStack):
        out["grid"] = item.grid
        out["aperture"] = item.aperture
        out["planes"] = [{"plane": i + 1, "image_distance_m": float(cam.plane_distances[i]),
                          "focus_distance_m": float(cam.focus_distances[i]),
                          "transmission": float(cam.transmissions[i]), "detection_weight": float(cam.weights[i])} for i in range(cam.n_planes)]
    else:
        out["views"] = list(cam.views)
        out["open_views"] = int(cam.open_cells.sum())
        out["margin"] = item.margin
    out["camera"] = {"focal_length_m": cam.focal_length, "aperture_diameter_m": cam.aperture_diameter,
                     "pixel_pitch_m": cam.pixel_pitch, "resolution": list(cam.resolution),
                     "working_range_m": list(cam.working_range) if cam.working_range else None}
    out["render_id"] = render_of(made)
    noise = noise_summary(item)
    recorded = isinstance(item, FocalStack) or NOISE_KEY in item.extra or MC_VARIANCE_KEY in made
    out["noise"] = noise if recorded else None  # a reconstruction has no noise of its own to record
    made_by = item.extra.get("reconstruction")
    if isinstance(made_by, dict):
        out["reconstruction"] = {k: made_by.get(k) for k in ("solver", "weighting", "stack")}
    out["provenance"] = {k: made.get(k) for k in ("tool", "version", "command", "created", "scene", "seed",
                                                    "spp", "variant") if made.get(k) is not None}
    return out


def describe_lines(facts: dict[str, Any], item: FocalStack | LightField) -> list[str]:
    """The facts of :func:`summary` as the lines ``focalstack info`` prints."""
    cam = item.camera
    ny, nx = cam.resolution
    if isinstance(item, FocalStack):
        head = (f"focal stack: {cam.n_planes} planes of {nx} x {ny} px, {item.grid} grid, "
                f"{APERTURE_MEANING[facts['aperture']]}")
    else:
        head = (f"light field: {cam.views[1]} x {cam.views[0]} views ({facts['open_views']} open) of "
                f"{nx} x {ny} px, margin {item.margin} px")
    lines = [f"{facts['file']}: {head}, {item.channels} channel{'s' if item.channels > 1 else ''}",
             *cam.describe().splitlines()]
    if cam.working_range:
        lines.append(f"working range {cam.working_range[0]:g} - {cam.working_range[1]:g} m")
    if facts["noise"] is not None:
        noise = facts["noise"]
        detail = ""
        if "sigma" in noise:
            sigma = np.atleast_1d(noise["sigma"])
            spread = sigma.min() != sigma.max()
            detail = f": sigma {sigma.min():.3g} to {sigma.max():.3g}" if spread else f": sigma {sigma[0]:.3g}"
        elif "photons" in noise:
            detail = f": {noise['photons']:g} photons, read noise {noise.get('read_noise', 0):g} e-"
        lines.append(f"noise: {noise['source']}{detail}")
    if "reconstruction" in facts:
        r = facts["reconstruction"]
        lines.append(f"reconstruction: {r['solver']} ({r['weighting']} weighting) of {r['stack']}")
    made = facts["provenance"]
    lines.append(f"render id: {facts['render_id'] or 'none'}" + (f", scene {made['scene']}" if "scene" in made else ""))
    if made:
        lines.append(f"made by {made.get('tool', '?')} {made.get('version', '')} on {made.get('created', '?')}: "
                     f"{made.get('command', '?')}")
    return lines
