"""``focalstack info``: what a focal stack or light field holds, in a few lines instead of its JSON header."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click
import numpy as np

from focalstack.cli.params import common_options
from focalstack.errors import FocalstackError
from focalstack.files import FocalStack, LightField, header_attributes, read_image_exr, read_lightfield, read_stack
from focalstack.lightfield.products import PRODUCT_ATTRIBUTE
from focalstack.noise import MC_VARIANCE_KEY, NOISE_KEY, NOISE_MODELS
from focalstack.output import strict_json
from focalstack.provenance import render_of


def read_any(path: str) -> FocalStack | LightField | tuple[dict[str, Any], dict[str, Any]]:
    """The focal stack, light field or product image (``(channels, metadata)``) in ``path``."""
    attributes = header_attributes(path)  # the header alone: a large light field is read once
    if "focalstack" in attributes:
        return read_stack(path)
    if "lightfield" in attributes:
        return read_lightfield(path)
    if PRODUCT_ATTRIBUTE in attributes:
        return read_image_exr(path, PRODUCT_ATTRIBUTE)
    raise FocalstackError(f"{path}: an OpenEXR file, but not one of focalstack's (its header has no "
                          f"'focalstack', 'lightfield' or '{PRODUCT_ATTRIBUTE}' attribute)")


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


def summary(path: str, item: FocalStack | LightField) -> dict[str, Any]:
    """The facts ``info`` prints, as JSON types."""
    cam, made = item.camera, item.provenance
    out: dict[str, Any] = {"file": str(path), "kind": "focal stack" if isinstance(item, FocalStack) else "light field",
                           "channels": item.channels, "shape": list(item.data.shape)}
    if isinstance(item, FocalStack):
        out["grid"] = item.grid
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


def _lines(facts: dict[str, Any], item: FocalStack | LightField) -> list[str]:
    cam = item.camera
    ny, nx = cam.resolution
    if isinstance(item, FocalStack):
        head = f"focal stack: {cam.n_planes} planes of {nx} x {ny} px, {item.grid} grid"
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


@common_options
@click.command()
@click.argument("path", metavar="FILE.exr", type=click.Path(dir_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Print the facts as one JSON object.")
def info(path: str, as_json: bool) -> None:
    """Print what FILE.exr holds: its kind, camera, planes or views, render id, noise and provenance."""
    item = read_any(path)
    if isinstance(item, tuple):  # a product image (refocus, views, stereo, depth)
        channels, meta = item
        facts = {"file": str(path), "kind": "image", "product": meta.get("product"), "channels": sorted(channels),
                 "settings": meta.get("settings"), "provenance": meta.get("provenance", {})}
        source = facts["provenance"].get("source_provenance", {})
        lines = [f"{path}: {facts['product']} image, channels {', '.join(facts['channels'])}",
                 f"settings: {strict_json(facts['settings'])}",
                 f"from a light field made by: {source.get('command', '?')}"]
    else:
        facts = summary(Path(path), item)
        lines = _lines(facts, item)
    click.echo(strict_json(facts, indent=2) if as_json else "\n".join(lines))
