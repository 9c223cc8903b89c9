"""Ray-traced ranging sweep: a small disc source moved along the axis in front of the ``ranging_pair`` sensor.

One Mitsuba scene is built; the source, a Lambertian ``disk`` area emitter of the
pinhole's diameter facing the lens, is moved between renders by updating its
``to_world`` through ``mi.traverse`` (an opaque parameter, so every position reuses
the compiled kernels). Each render returns both detectors' absorbed power, turned
into photocurrent with the detector responsivity so that the result compares
directly with :func:`focalstack.ranging.model.detector_signals`.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from focalstack import checks
from focalstack.errors import FocalstackError
from focalstack.progress import progress_bar
from focalstack.ranging.model import RangingSetup
from focalstack.render import set_variant


def _source_transform(setup: RangingSetup, distance: float, lateral: tuple[float, float]):
    import mitsuba as mi

    # Disks face +z; turned round they face the lens. Scene x (right, seen from behind) is world -x.
    return (mi.ScalarTransform4f().translate([-lateral[0], lateral[1], distance])
            .rotate([1, 0, 0], 180).scale(setup.source_diameter / 2))


def source_radiance(setup: RangingSetup) -> float:
    """Radiance ``P / (pi A)`` [W m^-2 sr^-1] of the Lambertian disc radiating ``source_power`` into its hemisphere."""
    return setup.source_power / (math.pi * math.pi * (setup.source_diameter / 2) ** 2)


def monte_carlo_variance(setup: RangingSetup, signals: np.ndarray, spp: int) -> np.ndarray:
    r"""Variance [A^2] of ray-traced pixel signals ``[detector, ...]`` from the ``spp`` samples of each pixel.

    A sample (uniform on the pixel and the lens) carries
    :math:`S_\mathrm{full} = \rho_i L A_p \pi R^2 \cos^4\theta / F_i^2` when its ray
    meets the source and 0 otherwise, so with ``cos^4 ~ 1`` (paraxial) it is a
    Bernoulli variable of mean ``S``: the pixel mean has variance
    :math:`S (S_\mathrm{full} - S) / \mathrm{spp}`.
    """
    signals = np.asarray(signals, dtype=float)
    full = (setup.responsivities * source_radiance(setup) * np.square(setup.pixel_pitches)
            * math.pi * setup.aperture_radius**2 / setup.distances**2)
    full = full.reshape(2, *[1] * (signals.ndim - 1))
    return np.maximum(signals * (full - signals), 0.0) / spp


def scene_dict(setup: RangingSetup, distance: float, *, lateral: tuple[float, float] = (0.0, 0.0),
               spp: int = 1024) -> dict:
    """The ``mi.load_dict`` description: sensor, the source at ``distance`` [m] and a direct-emission integrator."""
    if setup.source_diameter <= 0:
        raise FocalstackError("ray tracing needs a source of positive diameter")
    rows, cols = setup.pixels
    weights = setup.detection_weights
    radiance = source_radiance(setup)
    return {
        "type": "scene",
        "integrator": {"type": "path", "max_depth": 1},  # only light seen directly: the source
        "sensor": {
            "type": "ranging_pair",
            "focal_length": setup.focal_length,
            "aperture_diameter": setup.aperture_diameter,
            "front_distance": float(setup.distances[0]), "back_distance": float(setup.distances[1]),
            "front_pitch": setup.pixel_pitches[0], "back_pitch": setup.pixel_pitches[1],
            "front_weight": float(weights[0]), "back_weight": float(weights[1]),
            "film": {"type": "hdrfilm", "width": 2 * cols, "height": rows, "pixel_format": "luminance",
                     "rfilter": {"type": "box"}},
            "sampler": {"type": "independent", "sample_count": int(spp)},
        },
        "source": {"type": "disk", "to_world": _source_transform(setup, distance, lateral),
                   "emitter": {"type": "area", "radiance": radiance}},
    }


def raytrace_sweep(setup: RangingSetup, distances: Sequence[float], *, spp: int, seed: int = 0,
                   lateral: tuple[float, float] = (0.0, 0.0), variant: str = "llvm_ad_mono",
                   progress: bool = False) -> np.ndarray:
    """Ray-traced photocurrent of every pixel, ``[detector, distance, row, column]`` [A].

    Parameters
    ----------
    setup : RangingSetup
    distances : sequence of float
        Object distances of the source [m].
    spp : int, keyword-only
        Samples per pixel and position.
    seed : int, keyword-only
        Seed of the first render; position ``k`` uses ``seed + k`` (independent noise).
    lateral : (float, float), keyword-only
        Source position across the axis [m] (x right, y up, seen from behind the camera).
    variant : str, keyword-only
        A JIT Mitsuba variant.
    progress : bool, keyword-only
        Report progress (:func:`focalstack.progress.progress_bar`).
    """
    import mitsuba as mi

    spp = checks.integer("spp", spp, minimum=1)
    distances = [float(z) for z in distances]
    if not distances or min(distances) <= setup.focal_length:
        raise FocalstackError(f"source distances must lie beyond the focal length {setup.focal_length} m")
    set_variant(variant)
    scene = mi.load_dict(scene_dict(setup, distances[0], lateral=lateral, spp=spp))
    params = mi.traverse(scene)
    rows, cols = setup.pixels
    out = np.empty((2, len(distances), rows, cols))
    scale = setup.responsivities / setup.detection_weights  # A per absorbed W
    for k, z in enumerate(progress_bar(distances, desc="ray tracing", unit="position", enabled=progress)):
        params["source.to_world"] = mi.Transform4f(_source_transform(setup, z, lateral))
        params.update()
        image = np.array(mi.render(scene, spp=spp, seed=seed + k), dtype=np.float64)[..., 0]
        out[0, k], out[1, k] = image[:, :cols] * scale[0], image[:, cols:] * scale[1]
    return out
