"""A validated scene: the camera, how it is rendered, and the builder's objects (what a scene file describes)."""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from focalstack.camera import Camera

#: Values of the ``[render]`` keys a scene file leaves out.
RENDER_DEFAULTS: dict[str, Any] = {
    "spp": 64,
    "seed": 0,
    "variant": "llvm_ad_mono",
    "grid": "physical",
    "aperture": "disc",
    "cos4": False,
    "margin": "auto",
    "integrator": {"type": "path", "max_depth": 8},
}

# Dr.Jit (JIT) variants: the sensors are vectorised and run on the LLVM or CUDA backend.
VARIANT_PATTERN = re.compile(r"(llvm|cuda)_(ad_)?(mono|rgb|spectral)(_polarized)?(_double)?")


@dataclass(frozen=True)
class RenderSettings:
    """How a scene is rendered.

    Parameters
    ----------
    spp : int
        Samples per pixel (focal stack) or per pixel and view (light field).
    seed : int
        Seed of Mitsuba's sampler, in ``[0, 2^32)``.
    variant : str
        Mitsuba JIT variant (``llvm_*`` or ``cuda_*``), e.g. ``"llvm_ad_mono"``.
    grid : {"physical", "matched"}
        Identical pixels on every plane, or pitch ``dx F_i / F_ref`` so that every
        plane covers the reference field of view.
    aperture : {"disc", "cells"}
        Continuous aperture disc, or the union of the open light-field cells.
    cos4 : bool
        Apply the off-axis ``cos^4`` fall-off in the focal-stack sensor.
    margin : int
        Extra light-field pixels on every side, resolved from ``"auto"`` as
        ``ceil(max_i |b_i| (D/2) / dx) + 1``: the largest defocus blur radius of a
        plane, in reference pixels, plus one.
    integrator : dict
        The Mitsuba integrator dictionary (``{"type": "path", "max_depth": 8}``).
    """

    spp: int
    seed: int
    variant: str
    grid: str
    aperture: str
    cos4: bool
    margin: int
    integrator: dict[str, Any] = field(hash=False)


@dataclass(frozen=True)
class Scene:
    """A validated scene file.

    ``objects`` holds the builder's tables after validation and defaults (lengths
    in metres, scene-file frame); ``source`` is the whole parsed TOML after the
    ``-D`` overrides and the grid scaling, so that writing it back out and loading
    it again gives the same scene (for provenance).
    """

    name: str
    path: Path
    description: str
    builder: str
    camera: Camera
    render: RenderSettings
    objects: dict[str, Any] = field(hash=False)
    source: dict[str, Any] = field(hash=False, repr=False)
