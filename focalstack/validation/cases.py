r"""The cases of the validation of the analytic focal-stack model against the ray tracer (issue 5).

For a scene, the ground-truth light field ``L`` and the focal stack ``S`` are rendered
with Mitsuba (:func:`focalstack.render.pipeline.render_scene`), the analytic operator of
``DESIGN.md`` section 3 (:class:`focalstack.recon.operators.FocalStackOperator`, synthetic form)
is applied to the rendered light field, and the prediction is compared plane by
plane with the ray-traced stack (resampled to the reference grid with
:func:`focalstack.recon.resample.to_reference_grid` unless stated). Every setting is
rendered ``K >= 2`` times with independent seeds, so that each error comes with its
Monte Carlo noise floor (:func:`focalstack.validation.plane_errors.plane_errors`).

Scope
-----
Every sweep renders through an ideal thin lens, the same lens as the model's, so it
measures the model's discretisation (views, pixels, aperture cells), its
magnification-free form, the missing ``cos^4`` and the boundary. Only the breaking
configuration also renders through a real (plano-convex BK7) glass lens, which adds
the aberrations of a real lens: the paraxial thin-lens assumption itself.

The shear per view cell
-----------------------
The angular discretisation error of a plane grows with how far its image moves
within one aperture cell, ``|b_i| du / dx`` pixels (``b_i = F_ref/F_i - 1``); the
report expresses the angular resolution a scene needs through the largest of
these, :func:`shear_per_cell`.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from focalstack import scenes
from focalstack.camera import Camera, required_margin
from focalstack.errors import FocalstackError
from focalstack.files import FocalStack, LightField
from focalstack.provenance import provenance
from focalstack.recon.linop import apply_per_channel
from focalstack.recon.operators import FocalStackOperator
from focalstack.recon.resample import to_reference_grid
from focalstack.render import pipeline, set_variant
from focalstack.render.lens import PlanoConvexLens
from focalstack.render.pipeline import render_scene
from focalstack.validation.plane_errors import PlaneErrors, plane_errors

#: Stack variants: name -> render keys (``[render]`` table of the scene file).
STACK_VARIANTS: dict[str, dict[str, Any]] = {
    "disc": {"grid": "physical", "aperture": "disc", "cos4": False},
    "cells": {"grid": "physical", "aperture": "cells", "cos4": False},
    "matched": {"grid": "matched", "aperture": "disc", "cos4": False},
    "cos4": {"grid": "physical", "aperture": "disc", "cos4": True},
}


# ---------------------------------------------------------------------- geometry of the comparison
def shear_per_cell(camera: Camera) -> float:
    """Largest image motion within one aperture cell, ``max_i |b_i| du / dx`` [pixels]."""
    return float(np.max(np.abs(camera.shears)) * camera.du / camera.pixel_pitch)


def explained_region(camera: Camera, margin: int) -> np.ndarray:
    """Boolean ``(n_y, n_x)`` mask of the stack pixels a light field with ``margin`` pixels explains.

    Pixel ``m`` of a plane reads the light field up to :func:`focalstack.recon.operators.required_margin`
    pixels away; with a smaller margin the outer ``required - margin`` pixels see the
    zero boundary of the operator and are left out.
    """
    deficit = max(0, required_margin(camera) - int(margin))
    ny, nx = camera.resolution
    if 2 * deficit >= min(ny, nx):
        raise FocalstackError(f"a light-field margin of {margin} px explains no pixel of the "
                              f"{nx} x {ny} field (the planes need {required_margin(camera)} px)")
    mask = np.zeros((ny, nx), dtype=bool)
    mask[deficit:ny - deficit, deficit:nx - deficit] = True
    return mask


def model_stack(lightfield: LightField) -> np.ndarray:
    """``W A L``: the stack the analytic model predicts from a rendered light field (reference grid).

    Colour light fields are mapped channel by channel; the result is float64
    ``[i, y, x(, c)]``.
    """
    op = FocalStackOperator(lightfield.camera, margin=lightfield.margin)
    data = np.asarray(lightfield.data, dtype=np.float64)
    return op.forward(data) if lightfield.channels == 1 else apply_per_channel(op.forward, data)


# ---------------------------------------------------------------------- rendering a case
@dataclass
class Case:
    """One grid (resolution, views, spp, margin) of a scene rendered with ``K`` seeds.

    ``stacks[name][k]`` is stack variant ``name`` (:data:`STACK_VARIANTS`) of render
    ``k``; ``lightfields[k]`` the light field of render ``k``; ``seconds`` the summed
    wall time per render kind.
    """

    camera: Camera
    spp: int
    stack_spp: int
    margin: int
    stacks: dict[str, list[FocalStack]]
    lightfields: list[LightField]
    seconds: dict[str, float]
    _models: list[np.ndarray] | None = field(default=None, repr=False)

    @property
    def models(self) -> list[np.ndarray]:
        """``W A L_k`` of each rendered light field (computed once)."""
        if self._models is None:
            self._models = [model_stack(lf) for lf in self.lightfields]
        return self._models

    def compare(self, variant: str = "disc", *, resample: bool = True, region: str = "explained") -> PlaneErrors:
        """Model against stack ``variant``; ``resample=False`` skips :func:`to_reference_grid`.

        ``region`` is ``"explained"`` (:func:`explained_region`) or ``"full"``.
        """
        measured = [to_reference_grid(s).data if resample else s.data for s in self.stacks[variant]]
        mask = explained_region(self.camera, self.margin) if region == "explained" else None
        return plane_errors(self.models, measured, region=mask)

    def compare_stacks(self, predicted: str, measured: str) -> PlaneErrors:
        """Stack variant ``predicted`` against ``measured`` (both resampled to the reference grid)."""
        return plane_errors([to_reference_grid(s).data for s in self.stacks[predicted]],
                            [to_reference_grid(s).data for s in self.stacks[measured]])


def load_case_scene(scene: str, overrides: Sequence[str], *, resolution: int | None, views: int | None,
                    **render_keys: Any):
    """:func:`focalstack.scenes.load_scene` with ``render.<key>`` overrides for ``render_keys`` (JSON -> TOML literals)."""

    extra = [f"render.{key}={json.dumps(value)}" for key, value in render_keys.items() if value is not None]
    return scenes.load_scene(scene, [*overrides, *extra], resolution=resolution, views=views)


def render_case(scene: str, overrides: Sequence[str] = (), *, resolution: int | None = None,
                views: int | None = None, spp: int, stack_spp: int | None = None, seeds: Sequence[int],
                margin: int | str = "auto",
                variants: Sequence[str] = ("disc",), progress: Callable[[str], None] | None = None) -> Case:
    """Render the light field and the stack ``variants`` of a scene once per seed.

    Parameters
    ----------
    scene : str
        Shipped scene name or ``.toml`` path.
    overrides : sequence of str
        ``-D key=value`` overrides applied before the case's own settings.
    resolution, views : int, optional
        Grid scaling of :func:`focalstack.scenes.load_scene` (same field, same aperture).
    spp : int
        Samples per pixel and view of the light field.
    stack_spp : int, optional
        Samples per pixel of the stacks (default ``spp``): stacks are cheap, and more
        samples there lower the noise floor of stack-to-stack comparisons.
    seeds : sequence of int
        At least two seeds; render ``k`` uses ``seeds[k]`` for both of its renders.
    margin : int or "auto"
        Light-field margin [pixels].
    variants : sequence of str
        Keys of :data:`STACK_VARIANTS`; the light field comes with the first.
    progress : callable, optional
        Called with a short label before each render.
    """

    if len(seeds) < 2:
        raise FocalstackError("a validation case needs at least two seeds (the noise floor)")
    unknown = [v for v in variants if v not in STACK_VARIANTS]
    if unknown or not variants:
        raise FocalstackError(f"unknown stack variant {unknown[0] if unknown else None!r} "
                              f"(choose from {', '.join(STACK_VARIANTS)})")
    stacks: dict[str, list[FocalStack]] = {v: [] for v in variants}
    lightfields: list[LightField] = []
    seconds = {"stack": 0.0, "lightfield": 0.0}
    camera = margin_px = None
    stack_spp = stack_spp or spp
    for seed in seeds:
        for j, variant in enumerate(variants):
            loaded = load_case_scene(scene, overrides, resolution=resolution, views=views, spp=stack_spp,
                                     seed=seed, margin=margin, **STACK_VARIANTS[variant])
            together = j == 0 and stack_spp == spp  # the pipeline renders the stack with the light field
            if progress is not None:
                progress(f"{variant}{' and light field' if together else ''}, seed {seed}")
            result = render_scene(loaded, lightfield=together)
            stacks[variant].append(result.stack)
            seconds["stack"] += result.seconds["stack"]
            if j == 0:
                if not together:
                    if progress is not None:
                        progress(f"light field, seed {seed}")
                    result = render_scene(load_case_scene(scene, overrides, resolution=resolution, views=views,
                                                          spp=spp, seed=seed, margin=margin))
                lightfields.append(result.lightfield)
                seconds["lightfield"] += result.seconds["lightfield"]
            camera, margin_px = loaded.camera, loaded.render.margin
    return Case(camera, spp, stack_spp, margin_px, stacks, lightfields, seconds)


# ---------------------------------------------------------------------- the configuration that breaks the model
def breaking_overrides(scene: str, overrides: Sequence[str] = (), *, half_field_deg: float = 30.0,
                       f_number: float = 1.0, exact_aperture: bool = False) -> list[str]:
    """Overrides that turn a scene into a fast, wide-field camera.

    The aperture grows to ``D = f / f_number`` (unless it is already larger; with
    ``exact_aperture`` it is set to that, as a real lens of that f-number needs) and the
    pixel pitch so that the reference plane sees ``+-half_field_deg`` degrees; the
    ``disks`` scene's disks are scaled with the field so that they still fill it.
    The renderer's lens stays the ideal thin lens of the model, so the refocusing
    transform itself still holds; what such angles break are the model's
    simplifications: the magnification-free form (physical planes compared without
    resampling) and the missing off-axis ``cos^4`` fall-off.
    """
    loaded = load_case_scene(scene, overrides, resolution=None, views=None)
    cam = loaded.camera
    aperture = cam.focal_length / f_number if exact_aperture else max(cam.aperture_diameter, cam.focal_length / f_number)
    width = 2 * cam.reference_distance * math.tan(math.radians(half_field_deg))
    pitch = width / max(cam.resolution)
    out = [*overrides, f"camera.aperture_diameter={aperture!r}", f"camera.pixel_pitch={pitch!r}"]
    if loaded.builder == "disks":
        scale = pitch / cam.pixel_pitch
        for i, disk in enumerate(loaded.source.get("disks", [])):
            out += [f"disks.{i}.radius={disk['radius'] * scale!r}",
                    f"disks.{i}.center={[c * scale for c in disk['center']]!r}",
                    f"disks.{i}.ring_periods={[p * scale for p in disk['ring_periods']]!r}"]
    return out


#: Integrator of the real-lens renders: two refractions plus room for internal reflections.
REAL_LENS_INTEGRATOR = {"type": "path", "max_depth": 8}


def render_real_lens_stacks(scene: str, overrides: Sequence[str] = (), *, resolution: int | None = None,
                            views: int | None = None, spp: int, seeds: Sequence[int],
                            progress: Callable[[str], None] | None = None) -> list[FocalStack]:
    """Stacks of ``scene`` ray-traced through a real glass lens instead of the ideal thin lens, one per seed.

    The scene gets a :class:`focalstack.render.lens.PlanoConvexLens` (BK7) of the camera's
    ``f`` and stop ``D`` and the focal-stack sensor traces straight in-camera rays
    (``lens="none"``, disc aperture, physical grid, no ``cos^4``); the integrator is
    :data:`REAL_LENS_INTEGRATOR`. The data are divided by the lens's paraxial Fresnel
    transmission, so that the stacks compare with the model of an ideally coated lens;
    what remains is aberration, vignetting by the glass and the angle dependence of
    the Fresnel losses.
    """

    out = []
    for seed in seeds:
        loaded = load_case_scene(scene, overrides, resolution=resolution, views=views, spp=spp, seed=seed,
                                 **STACK_VARIANTS["disc"])
        camera, variant = loaded.camera, loaded.render.variant
        set_variant(variant)
        lens = PlanoConvexLens(camera.focal_length, camera.aperture_diameter)
        scene_dict = scenes.mitsuba_scene(loaded, pipeline.stack_sensor(camera, variant) | {"lens": "none"})
        scene_dict |= {"integrator": dict(REAL_LENS_INTEGRATOR), **lens.entries()}
        mi_scene = pipeline.load(scene_dict)
        if progress is not None:
            progress(f"real lens f/{lens.f_number:.3g}, seed {seed}")
        passes = pipeline.render_passes(mi_scene, mi_scene.sensors()[0], spp, seed, pipeline.STACK_STREAM)
        image, plan = passes.image, passes.plan
        data = (pipeline.film_to_stack(image, camera) / lens.fresnel_transmission).astype(np.float32)
        record = provenance(scene=loaded.name, scene_source=loaded.source, spp=spp, seed=seed, variant=variant,
                            integrator=REAL_LENS_INTEGRATOR, passes=plan, seed_stream=pipeline.STACK_STREAM,
                            lens={"type": "plano-convex", "ior": lens.ior, "radius": lens.radius,
                                  "thickness": lens.thickness, "z_back": lens.z_back,
                                  "fresnel_transmission_divided_out": lens.fresnel_transmission})
        out.append(FocalStack(data, camera, "physical", record, {"render": {"lens": "real"}}))
    return out
