r"""Validation of the analytic focal-stack model against the ray tracer (issue 5).

For a scene, the ground-truth light field ``L`` and the focal stack ``S`` are rendered
with Mitsuba (:func:`focalstack.render.pipeline.render_scene`), the analytic operator of
``DESIGN.md`` section 3 (:class:`focalstack.recon.operators.FocalStackOperator`, synthetic form)
is applied to the rendered light field, and the prediction is compared plane by
plane with the ray-traced stack (resampled to the reference grid with
:func:`focalstack.recon.resample.to_reference_grid` unless stated).

Monte Carlo noise floor
-----------------------
Every setting is rendered ``K >= 2`` times with independent seeds. With
``r_k = W A L_k - S_k`` the residual of render ``k`` (the light field and the stack
of one render are independent, their seed streams differ), the reported numbers of
plane ``i`` on the region ``R`` the model explains are

.. math::

    e_i = \frac{\|\bar r\|_R}{\|\bar S\|_R}, \qquad
    n_i = \frac{1}{\|\bar S\|_R}\Big(\sum_R \frac{s^2}{K}\Big)^{1/2}, \qquad
    m_i = \sqrt{\max(e_i^2 - n_i^2,\ 0)},

``\bar r`` and ``\bar S`` the means over the renders and ``s^2`` the per-pixel sample
variance of the ``r_k`` (``ddof = 1``). ``n_i`` is the expected relative norm of
the noise left in ``\bar r`` (``E\|\bar r\|^2 = \|b\|^2 + \sum s^2/K`` for a model bias
``b``), so ``m_i`` is the noise-debiased model error. An error ``e_i`` below
:data:`NOISE_FLOOR_RATIO` ``n_i`` is not a model error: the report calls that plane
*at the noise floor* and never quotes its ``m_i``; a setting none of whose planes
rise above the floor is at the noise floor as a whole.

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
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ..recon.camera import Camera
from ..recon.errors import FocalstackError
from ..recon.files import FocalStack, LightField
from ..recon.linop import apply_per_channel
from ..recon.operators import FocalStackOperator, required_margin
from ..recon.resample import to_reference_grid

#: The sweeps :func:`run_validation` knows, in report order.
SWEEPS = ("views", "aperture", "grid", "cos4", "margin", "spp", "resolution", "break")

#: ``e_i < NOISE_FLOOR_RATIO * n_i``: plane ``i`` is at the noise floor (no model error is quoted).
NOISE_FLOOR_RATIO = 1.5

#: In the breaking configuration, an error above this multiple of its reference counts as broken.
BROKEN_RATIO = 3.0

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


# ---------------------------------------------------------------------- errors with their noise floor
@dataclass(frozen=True)
class PlaneErrors:
    """Relative errors per plane with their Monte Carlo noise floor (module docstring).

    Attributes
    ----------
    error : ndarray, (N,)
        ``e_i``: relative norm of the render-averaged residual.
    noise : ndarray, (N,)
        ``n_i``: relative norm of the Monte Carlo noise left in that residual.
    model : ndarray, (N,)
        ``m_i = sqrt(max(e_i^2 - n_i^2, 0))``: the noise-debiased model error.
    residual : ndarray, (N, n_y, n_x(, c))
        The render-averaged residual ``mean_k (predicted_k - measured_k)`` (zero outside the region).
    noise_map : ndarray, (N, n_y, n_x(, c))
        Per-pixel standard deviation of that mean, ``s / sqrt(K)``.
    """

    error: np.ndarray
    noise: np.ndarray
    model: np.ndarray
    residual: np.ndarray = field(repr=False)
    noise_map: np.ndarray = field(repr=False)

    @property
    def worst_plane(self) -> int:
        return int(np.argmax(self.model))

    @property
    def resolved(self) -> np.ndarray:
        """``e_i >= NOISE_FLOOR_RATIO n_i``: the planes whose model error rises above the noise floor."""
        return self.error >= NOISE_FLOOR_RATIO * self.noise

    def to_dict(self) -> dict[str, list]:
        return {"error": self.error.tolist(), "noise": self.noise.tolist(), "model": self.model.tolist(),
                "resolved": self.resolved.tolist()}


def plane_errors(predicted: Sequence[np.ndarray], measured: Sequence[np.ndarray], *,
                 region: np.ndarray | None = None) -> PlaneErrors:
    r"""Per-plane relative error of ``predicted`` against ``measured`` and its noise floor.

    Parameters
    ----------
    predicted, measured : sequence of ndarray
        ``K >= 2`` independent renders of each, ``[i, y, x(, c)]``; pair ``k`` is one
        realisation of the residual ``predicted[k] - measured[k]``. A prediction
        without noise may be repeated.
    region : ndarray of bool, (n_y, n_x), optional
        Pixels scored (default all).

    Returns
    -------
    PlaneErrors
        Accumulated in float64; norms over ``y, x`` (and colour).
    """
    if len(predicted) != len(measured) or len(measured) < 2:
        raise FocalstackError("plane_errors needs the same number (at least 2) of predicted and measured renders")
    p = np.stack([np.asarray(a, dtype=np.float64) for a in predicted])
    s = np.stack([np.asarray(a, dtype=np.float64) for a in measured])
    if p.shape != s.shape:
        raise FocalstackError(f"predicted stacks {p.shape[1:]} and measured stacks {s.shape[1:]} differ in shape")
    k = p.shape[0]
    if region is None:
        region = np.ones(s.shape[2:4], dtype=bool)
    keep = region.reshape(region.shape + (1,) * (s.ndim - 4))
    residuals = (p - s) * keep
    mean = residuals.mean(axis=0)
    noise_map = np.sqrt(residuals.var(axis=0, ddof=1) / k)
    axes = tuple(range(1, mean.ndim))
    signal = np.sqrt(np.sum((s.mean(axis=0) * keep) ** 2, axis=axes))
    if not np.all(signal > 0):
        raise FocalstackError(f"plane {int(np.argmin(signal))} is black on the scored region: no relative error")
    error = np.sqrt(np.sum(mean**2, axis=axes)) / signal
    noise = np.sqrt(np.sum(noise_map**2, axis=axes)) / signal
    model = np.sqrt(np.maximum(error**2 - noise**2, 0.0))
    return PlaneErrors(error, noise, model, mean, noise_map)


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
    from .. import scenes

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
    from .pipeline import render_scene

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


#: f-numbers of the real-lens cases of the breaking configuration (slow, then fast).
REAL_LENS_F_NUMBERS = (8.0, 2.0)
#: Integrator of the real-lens renders: two refractions plus room for internal reflections.
REAL_LENS_INTEGRATOR = {"type": "path", "max_depth": 8}


def render_real_lens_stacks(scene: str, overrides: Sequence[str] = (), *, resolution: int | None = None,
                            views: int | None = None, spp: int, seeds: Sequence[int],
                            progress: Callable[[str], None] | None = None) -> list[FocalStack]:
    """Stacks of ``scene`` ray-traced through a real glass lens instead of the ideal thin lens, one per seed.

    The scene gets a :class:`focalstack.scenes.builders.PlanoConvexLens` (BK7) of the camera's
    ``f`` and stop ``D`` and the focal-stack sensor traces straight in-camera rays
    (``lens="none"``, disc aperture, physical grid, no ``cos^4``); the integrator is
    :data:`REAL_LENS_INTEGRATOR`. The data are divided by the lens's paraxial Fresnel
    transmission, so that the stacks compare with the model of an ideally coated lens;
    what remains is aberration, vignetting by the glass and the angle dependence of
    the Fresnel losses.
    """
    from .. import scenes
    from ..scenes.builders import PlanoConvexLens

    from . import pipeline, set_variant
    from ..recon.provenance import provenance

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


# ---------------------------------------------------------------------- sweeps
@dataclass(frozen=True)
class Sizes:
    """Grid sizes of a validation run.

    Attributes
    ----------
    resolution : int
        Base pixels per side (the field of view is the scene's).
    views : tuple of int
        Views per side of the angular sweep, ascending.
    base_views : int
        Views of the base setting (``aperture``, ``grid``, ``cos4``, ``margin``, ``spp``).
    spp : int
        Base samples per pixel and view of the light field.
    stack_spp_factor : int
        Samples per pixel of the stacks in units of ``spp``: a stack render costs a
        small fraction of a light-field render and its noise dominates the residual,
        so more stack samples are the cheap way to lower the noise floor.
    spp_factors : tuple of float
        ``spp`` multipliers of the ``spp`` sweep.
    resolution_factors : tuple of float
        Resolution multipliers of the ``resolution`` sweep (pitch ``dx / factor``).
    seeds : int
        Renders per setting (the noise floor).
    """

    resolution: int
    views: tuple[int, ...]
    base_views: int
    spp: int
    stack_spp_factor: int = 4
    spp_factors: tuple[float, ...] = (0.25, 1.0, 4.0)
    resolution_factors: tuple[float, ...] = (0.5, 1.0, 2.0)
    seeds: int = 2

    def __post_init__(self) -> None:
        if self.resolution < 8 or self.spp < 1 or self.stack_spp_factor < 1 or self.seeds < 2:
            raise FocalstackError("validation sizes need resolution >= 8, spp >= 1, a stack spp factor >= 1 "
                                  "and at least 2 seeds")
        if not self.views or any(v < 1 for v in self.views) or list(self.views) != sorted(set(self.views)):
            raise FocalstackError(f"views must be distinct positive counts in ascending order, got {list(self.views)}")
        if self.base_views not in self.views:
            raise FocalstackError(f"base views {self.base_views} is not one of the sweep {list(self.views)}")


#: Sizes of ``focalstack validate --quick`` and of the full run.
QUICK = Sizes(resolution=32, views=(3, 5, 9), base_views=5, spp=32, spp_factors=(0.5, 2.0),
              resolution_factors=(0.5, 1.0, 2.0))
FULL = Sizes(resolution=64, views=(5, 7, 9, 11, 15, 21), base_views=9, spp=64)


def run_validation(scene: str, *, sizes: Sizes = FULL, overrides: Sequence[str] = (), seed: int = 0,
                   sweeps: Sequence[str] = SWEEPS, progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run the validation sweeps of ``scene`` and return every number of the report.

    Returns
    -------
    dict
        ``"rows"``: one entry per (sweep, setting) with the camera grid, the shear per
        view cell, render times and the per-plane ``error``/``noise``/``model`` of
        :class:`PlaneErrors`; ``"maps"``: error maps (worst plane) of the base setting
        and of the breaking configuration; ``"camera"``, ``"sizes"``, ``"scene"``.
    """
    bad = [s for s in sweeps if s not in SWEEPS]
    if bad:
        raise FocalstackError(f"unknown sweep {bad[0]!r} (choose from {', '.join(SWEEPS)})")
    seeds = [seed + k for k in range(sizes.seeds)]
    rows: list[dict[str, Any]] = []
    maps: dict[str, dict[str, Any]] = {}
    say = progress or (lambda text: None)

    def case(label: str, *, views: int, resolution: int = sizes.resolution, spp: int = sizes.spp,
             margin: int | str = "auto", variants: Sequence[str] = ("disc",), extra: Sequence[str] = ()) -> Case:
        say(f"{label}: {resolution} px, {views} views, {spp} spp")
        return render_case(scene, [*overrides, *extra], resolution=resolution, views=views, spp=spp,
                           stack_spp=spp * sizes.stack_spp_factor, seeds=seeds, margin=margin, variants=variants,
                           progress=lambda what: say(f"  {label}: {what}"))

    def row(sweep: str, setting: str, c: Case, errors: PlaneErrors, **notes: Any) -> dict[str, Any]:
        cam = c.camera
        entry = {"sweep": sweep, "setting": setting, "resolution": cam.resolution[1], "views": cam.views[1],
                 "n_open": cam.n_open, "pixel_pitch": cam.pixel_pitch, "du": cam.du, "spp": c.spp,
                 "stack_spp": c.stack_spp, "margin": c.margin, "shear_per_cell_px": shear_per_cell(cam),
                 "seconds": {k: round(v / len(seeds), 3) for k, v in c.seconds.items()},
                 **errors.to_dict(), **notes}
        rows.append(entry)
        return entry

    wanted = set(sweeps)
    base: Case | None = None
    view_cases: dict[int, Case] = {}
    sweep_views = bool(wanted & {"views", "aperture"})
    if sweep_views or wanted & {"grid", "cos4", "margin", "spp"}:
        for v in sizes.views if sweep_views else (sizes.base_views,):
            variants = ["disc"] + (["cells"] if "aperture" in wanted else [])
            if v == sizes.views[-1] and "resolution" in wanted:
                variants.append("matched")
            if v == sizes.base_views:
                variants += (["matched"] if "grid" in wanted and "matched" not in variants else []) + \
                    (["cos4"] if "cos4" in wanted else [])
            view_cases[v] = case(f"views {v}", views=v, variants=variants)
        base = view_cases[sizes.base_views]
    if "views" in wanted:
        for v, c in view_cases.items():
            row("views", f"{v} views, disc", c, c.compare("disc"), aperture="disc")
            if "cells" in c.stacks:
                row("views", f"{v} views, cells", c, c.compare("cells"), aperture="cells")
    if "aperture" in wanted:
        for v, c in view_cases.items():
            row("aperture", f"{v} views: cells vs disc stack", c, c.compare_stacks("cells", "disc"))
    if base is not None:
        worst = base.compare("disc")
        maps["base"] = _error_map(base, "disc", worst, title=f"base setting ({sizes.base_views} views)")
    if "grid" in wanted:
        row("grid", "physical, resampled (to_reference_grid)", base, base.compare("disc"), grid="physical")
        row("grid", "physical, not resampled", base, base.compare("disc", resample=False), grid="physical")
        row("grid", "matched", base, base.compare("matched"), grid="matched")
    if "cos4" in wanted:
        row("cos4", "cos^4 off", base, base.compare("disc"), cos4=False)
        row("cos4", "cos^4 on", base, base.compare("cos4"), cos4=True)
    if "margin" in wanted:
        row("margin", f"{base.margin} px (auto), full field", base, base.compare("disc", region="full"))
        zero = case("margin 0", views=sizes.base_views, margin=0)
        row("margin", "0 px, full field", zero, zero.compare("disc", region="full"))
        row("margin", "0 px, explained region", zero, zero.compare("disc"))
    if "spp" in wanted:
        for spp in sorted({max(1, round(sizes.spp * f)) for f in sizes.spp_factors} | {sizes.spp}):
            c = base if spp == sizes.spp else case(f"spp {spp}", views=sizes.base_views, spp=spp)
            row("spp", f"{spp} spp", c, c.compare("disc"))
    if "resolution" in wanted:
        finest = sizes.views[-1]
        for factor in sizes.resolution_factors:
            n = max(8, round(sizes.resolution * factor))
            c = view_cases.get(finest) if n == sizes.resolution and finest in view_cases else \
                case(f"resolution {n}", views=finest, resolution=n, variants=("disc", "matched"))
            row("resolution", f"{n} px, physical", c, c.compare("disc"), grid="physical")
            if "matched" in c.stacks:
                row("resolution", f"{n} px, matched", c, c.compare("matched"), grid="matched")
    if "break" in wanted:
        extra = breaking_overrides(scene, overrides)
        c = case("break", views=sizes.base_views, variants=("disc", "cos4"), extra=extra[len(overrides):])
        notes = {"f_number": c.camera.focal_length / c.camera.aperture_diameter,
                 "half_field_deg": math.degrees(math.atan(c.camera.field_of_view[1] / 2
                                                          / c.camera.reference_distance))}
        row("break", "cos^4 off, resampled", c, c.compare("disc"), **notes)
        row("break", "cos^4 off, not resampled", c, c.compare("disc", resample=False), **notes)
        cos4 = c.compare("cos4")
        row("break", "cos^4 on, resampled", c, cos4, **notes)
        maps["break"] = _error_map(c, "cos4", cos4, title="breaking configuration (cos^4 on)")
        for f_number in REAL_LENS_F_NUMBERS:  # a real glass lens against the model of the ideal light field
            extra = breaking_overrides(scene, overrides, f_number=f_number, exact_aperture=True)[len(overrides):]
            c = case(f"real lens f/{f_number:g}", views=sizes.base_views, extra=extra)
            c.stacks["real"] = render_real_lens_stacks(
                scene, [*overrides, *extra], resolution=sizes.resolution, views=sizes.base_views,
                spp=sizes.spp * sizes.stack_spp_factor, seeds=seeds, progress=lambda what: say(f"  {what}"))
            notes = {"f_number": c.camera.focal_length / c.camera.aperture_diameter,
                     "half_field_deg": math.degrees(math.atan(c.camera.field_of_view[1] / 2
                                                              / c.camera.reference_distance))}
            row("break", f"f/{f_number:g}: ideal thin lens", c, c.compare("disc"), lens="thin", **notes)
            real = c.compare("real")
            row("break", f"f/{f_number:g}: real plano-convex lens", c, real, lens="real", **notes)
            maps[f"real f/{f_number:g}"] = _error_map(c, "real", real, title=f"real lens f/{f_number:g}")
    first = next(iter(view_cases.values()), None)
    rendered = {} if first is None else {k: first.stacks["disc"][0].provenance.get(k)
                                         for k in ("variant", "integrator", "mitsuba", "drjit")}
    return {"scene": scene, "overrides": list(overrides), "seeds": seeds, "render": rendered,
            "sizes": {k: getattr(sizes, k) for k in sizes.__dataclass_fields__},
            "camera": base.camera.to_metadata() if base is not None else None, "rows": rows, "maps": maps}


def _error_map(c: Case, variant: str, errors: PlaneErrors, *, title: str) -> dict[str, Any]:
    """The worst plane's measured image, prediction, residual and noise (colour: luminance mean)."""
    i = errors.worst_plane
    measured = np.mean([to_reference_grid(s).data[i] for s in c.stacks[variant]], axis=0)
    predicted = np.mean([m[i] for m in c.models], axis=0)
    flat = (lambda a: a.mean(axis=-1)) if measured.ndim == 3 else (lambda a: a)
    return {"title": title, "plane": i, "variant": variant, "measured": flat(measured), "model": flat(predicted),
            "residual": flat(errors.residual[i]), "noise": flat(errors.noise_map[i]),
            "error": float(errors.error[i]), "noise_floor": float(errors.noise[i])}


# ---------------------------------------------------------------------- report
def _max_model(row: Mapping[str, Any]) -> float | None:
    """Largest model error ``m_i`` over the planes above the noise floor; None: the row is at the noise floor."""
    values = [m for m, above in zip(row["model"], row["resolved"]) if above]
    return float(max(values)) if values else None


def _model_text(row: Mapping[str, Any]) -> str:
    value = _max_model(row)
    return "at the noise floor" if value is None else _pct(value)


def _rows(results: Mapping[str, Any], sweep: str, match: str = "") -> list[dict[str, Any]]:
    return [r for r in results["rows"] if r["sweep"] == sweep and match in r["setting"]]


def loglog_slope(x: Sequence[float], y: Sequence[float]) -> float | None:
    """Least-squares slope of ``log y`` against ``log x`` over the points with ``y > 0`` (None if < 2).

    Points with ``y`` None (a setting at the noise floor) are left out.
    """
    pts = [(a, b) for a, b in zip(x, y) if b is not None and a > 0 and b > 0]
    if len(pts) < 2 or len({a for a, _ in pts}) < 2:
        return None
    return float(np.polyfit(np.log([a for a, _ in pts]), np.log([b for _, b in pts]), 1)[0])


def error_budget(results: Mapping[str, Any]) -> dict[str, float | None]:
    """Size of each model-error term at the base setting (max over planes, noise-debiased).

    ``angular``: the part of the base error that more views remove; ``spatial``: the
    matched-grid error at the finest views (rect basis in ``x``: one pixel of extra
    blur on sheared planes); ``aperture``: cells against disc stacks; ``resampling``:
    physical-resampled against matched; ``magnification``: physical planes compared
    without resampling; ``cos4``: what ``cos^4`` adds; ``margin``: what a zero
    margin adds on the full field. Terms whose sweep did not run are left out; a term
    that rests on a setting at the noise floor (:data:`NOISE_FLOOR_RATIO`) is None.
    """
    out: dict[str, float | None] = {}
    quad = lambda a, b: math.sqrt(max(a * a - b * b, 0.0))  # noqa: E731 (difference in quadrature)

    def term(name: str, combine: Callable[..., float], *settings: Mapping[str, Any]) -> None:
        values = [_max_model(r) for r in settings]
        out[name] = None if None in values else combine(*values)

    alone = lambda a: a  # noqa: E731
    views = _rows(results, "views", "disc")
    base_views = results["sizes"]["base_views"]
    base = [r for r in views if r["views"] == base_views]
    if base and views:
        term("angular", quad, base[0], views[-1])
    matched = [r for r in _rows(results, "resolution", "matched") if r["resolution"] == results["sizes"]["resolution"]]
    if matched:
        term("spatial", alone, matched[0])
    cells = [r for r in _rows(results, "aperture") if r["views"] == base_views]
    if cells:
        term("aperture", alone, cells[0])
    grid = {r["setting"].split(",")[0] + ("" if "not" not in r["setting"] else " raw"): r
            for r in _rows(results, "grid")}
    if grid:
        term("resampling", lambda a, b: abs(a - b), grid["physical"], grid["matched"])
        term("magnification", quad, grid["physical raw"], grid["physical"])
    cos4 = _rows(results, "cos4")
    if cos4:
        term("cos4", quad, cos4[1], cos4[0])
    margin = _rows(results, "margin")
    if margin:
        term("margin", quad, margin[1], margin[0])
    return out


def needed_shear(results: Mapping[str, Any], target: float) -> float | None:
    """Largest shear per view cell [px] whose max-plane model error is at most ``target``.

    Interpolated log-log between the views-sweep points that bracket ``target``, over
    the settings above the noise floor; None when none of them reaches it.
    """
    pts = sorted(((r["shear_per_cell_px"], _max_model(r)) for r in _rows(results, "views", "disc")
                  if _max_model(r) is not None), reverse=True)
    for (s0, e0), (s1, e1) in zip(pts, pts[1:]):
        if e0 <= target:
            return s0
        if e1 <= target:
            if e1 <= 0 or e0 <= e1:
                return s1
            t = (math.log(target) - math.log(e1)) / (math.log(e0) - math.log(e1))
            return float(math.exp(math.log(s1) + t * (math.log(s0) - math.log(s1))))
    return pts[0][0] if pts and pts[0][1] <= target else None


def _pct(x: float) -> str:
    return f"{100 * x:.2f} %"


def _table(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    n = len(rows[0]["error"])
    head = ("| setting | views | px | dx [um] | du [mm] | spp (LF, stack) | shear/cell [px] | "
            + " | ".join(f"plane {i + 1}: e (noise)" for i in range(n)) + " | max model error | render s (stack, LF) |")
    lines = [head, "|" + "---|" * (8 + n + 1)]
    for r in rows:
        cells = " | ".join(f"{_pct(e)} ({_pct(s)}){'' if above else ' floor'}"
                           for e, s, above in zip(r["error"], r["noise"], r["resolved"]))
        sec = r["seconds"]
        lines.append(f"| {r['setting']} | {r['views']} | {r['resolution']} | {r['pixel_pitch'] * 1e6:.2f} | "
                     f"{r['du'] * 1e3:.3f} | {r['spp']}, {r['stack_spp']} | {r['shear_per_cell_px']:.2f} | {cells} | "
                     f"{_model_text(r)} | {sec.get('stack', 0):.2f}, {sec.get('lightfield', 0):.2f} |")
    return lines


def _plot_sweep(rows: Sequence[Mapping[str, Any]], key: str, label: str, path: Path, title: str) -> float | None:
    """Log-log error against ``key`` per plane (total; debiased above the noise floor), slope of the maximum."""
    from ..recon.plotting import new_figure, save_figure

    x = np.array([r[key] for r in rows])
    fig = new_figure(6.4, 4.6)
    ax = fig.add_subplot(1, 1, 1)
    n = len(rows[0]["error"])
    for i in range(n):
        line, = ax.loglog(x, [r["model"][i] if r["resolved"][i] and r["model"][i] > 0 else np.nan for r in rows],
                          "o-", label=f"plane {i + 1} model")
        ax.loglog(x, [r["error"][i] for r in rows], ":", color=line.get_color(), lw=0.8)
    noise = [max(r["noise"]) for r in rows]
    ax.loglog(x, noise, "k--", label="noise floor (max plane)")
    worst = [_max_model(r) for r in rows]
    slope = loglog_slope(x, worst)
    if slope is not None:
        ax.loglog(x, [np.nan if w is None else w for w in worst], "ks-", ms=4, lw=1.5,
                  label=f"max model error, slope {slope:.2f}")
    ax.set_xlabel(label)
    ax.set_ylabel("relative error (dotted: with noise; planes at the noise floor left out)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    save_figure(fig, path)
    return slope


def _plot_map(m: Mapping[str, Any], path: Path) -> Path:
    from ..recon.plotting import new_figure, save_figure

    fig = new_figure(12.0, 3.4)
    lim = float(np.max(np.abs(m["residual"]))) or 1.0
    panels = (("ray traced", m["measured"], "gray", None), ("model W A L", m["model"], "gray", None),
              ("residual (mean of seeds)", m["residual"], "RdBu_r", lim), ("noise sigma", m["noise"], "magma", None))
    for k, (name, image, cmap, v) in enumerate(panels):
        ax = fig.add_subplot(1, 4, k + 1)
        shown = ax.imshow(image, cmap=cmap, vmin=-v if v else None, vmax=v)
        ax.set_title(name, fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
        fig.colorbar(shown, ax=ax, shrink=0.8)
    fig.suptitle(f"{m['title']}: plane {m['plane'] + 1}, error {_pct(m['error'])}, noise {_pct(m['noise_floor'])}",
                 fontsize=10)
    return save_figure(fig, path)


def write_report(results: Mapping[str, Any], out: str | Path, *, made_by: Mapping[str, Any]) -> Path:
    """Write ``report.md``, ``results.json`` and the figures of a validation run into ``out``.

    The conclusion is assembled from ``results`` only; ``made_by`` is the
    :func:`focalstack.recon.files.provenance` record.
    """
    from ..recon.output import output_folder, write_atomic, write_json

    out = output_folder(out)
    rows = results["rows"]
    sizes = results["sizes"]
    lines = [f"# Validation of the analytic model against ray tracing: `{results['scene']}`", ""]
    camera = Camera.from_metadata(results["camera"]) if results.get("camera") else None
    if camera is not None:
        lines += ["Base camera (the field of view is the scene's; sweeps change one thing at a time):", "",
                  "```", camera.describe(), "```", ""]
    lines += ["Scope: the ray tracer's lens is an ideal thin lens, the same lens as the model's, in every sweep but "
              "the breaking configuration. The sweeps measure the model's discretisation (views, pixels, aperture "
              "cells), its magnification-free form, the missing cos^4 fall-off and the field boundary; the breaking "
              "configuration adds a real plano-convex glass lens, whose aberrations (spherical, coma, field curvature, "
              "distortion) test the paraxial thin-lens assumption itself.", "",
              f"Sizes: {sizes['resolution']} px base, views {list(sizes['views'])} (base {sizes['base_views']}), "
              f"{sizes['spp']} spp per view for the light field and {sizes['spp'] * sizes['stack_spp_factor']} spp for "
              f"the stacks, {sizes['seeds']} independent renders per setting (seeds {results['seeds']}). "
              f"Overrides: {' '.join(results['overrides']) or 'none'}.", "",
              "Each cell gives `e (noise)`: `e` is the relative error of the model `W A L` (applied to the rendered "
              "light field) against the ray-traced stack on the field the model explains, averaged over the renders; "
              "`noise` is the Monte Carlo noise left in that average (from the spread of the renders). The model error "
              f"is `sqrt(e^2 - noise^2)`. A plane with `e < {NOISE_FLOOR_RATIO:g} noise` is marked `floor`: it is at the "
              "noise floor and no model error is quoted for it; the max model error is taken over the other planes, and "
              "a setting with every plane at the floor is at the noise floor as a whole. Render times are wall "
              "seconds per seed: all stack variants of the setting together, then the light field (the first render of "
              "a session includes the kernel compilation).", ""]
    names = {"views": "Angular resolution (views per side; disc and open-cell apertures)",
             "aperture": "Aperture: stack rendered with the union of open cells against the disc stack",
             "grid": "Grid: physical planes (resampled, or compared directly) against matched planes",
             "cos4": "Off-axis cos^4 fall-off in the renderer (the model has none)",
             "margin": "Light-field margin",
             "spp": "Samples per pixel (the noise floor)",
             "resolution": f"Spatial resolution at fixed field ({sizes['views'][-1]} views)",
             "break": "Configuration built to break the model: fast lens, wide field"}
    for sweep in SWEEPS:
        chosen = [r for r in rows if r["sweep"] == sweep]
        if not chosen:
            continue
        lines += [f"## {names[sweep]}", "", *_table(chosen), ""]
        if sweep == "views":
            disc = [r for r in chosen if r.get("aperture") == "disc"]
            slope = _plot_sweep(disc, "du", "aperture cell pitch du [m]", out / "error_vs_du.png",
                                "error against du (disc aperture)")
            lines += [f"![error against du](error_vs_du.png)", "",
                      f"Fitted log-log slope of the max-plane model error against `du`: "
                      f"{'n/a' if slope is None else f'{slope:.2f}'}.", ""]
        if sweep == "resolution":
            phys = [r for r in chosen if r.get("grid") == "physical"]
            slope = _plot_sweep(phys, "pixel_pitch", "pixel pitch dx [m]", out / "error_vs_dx.png",
                                f"error against dx ({sizes['views'][-1]} views, physical grid)")
            matched = [r for r in chosen if r.get("grid") == "matched"]
            ms = loglog_slope([r["pixel_pitch"] for r in matched], [_max_model(r) for r in matched])
            lines += [f"![error against dx](error_vs_dx.png)", "",
                      f"Fitted log-log slope of the max-plane model error against `dx`: physical grid "
                      f"{'n/a' if slope is None else f'{slope:.2f}'}, matched grid {'n/a' if ms is None else f'{ms:.2f}'}.",
                      ""]
        if sweep == "break" and "break" in results["maps"]:
            _plot_map(results["maps"]["break"], out / "break_map.png")
            r = chosen[0]
            lines += [f"f/{r['f_number']:.2f}, half field of view {r['half_field_deg']:.1f} deg.", "",
                      "![breaking configuration: worst plane](break_map.png)", ""]
            for key in [k for k in results["maps"] if k.startswith("real f/")]:
                name = f"real_lens_f{key.split('/')[1]}_map.png"
                _plot_map(results["maps"][key], out / name)
                lines += [f"![{key}: worst plane]({name})", ""]
    if "base" in results["maps"]:
        _plot_map(results["maps"]["base"], out / "error_map.png")
        lines += ["## Error map of the worst plane (base setting)", "", "![worst plane](error_map.png)", ""]
    lines += ["## Conclusion", "", *conclusion(results), ""]
    lines += ["## Provenance", "", "```json", json.dumps(made_by, indent=2), "```", ""]
    text = "\n".join(lines)
    plain = {k: v for k, v in results.items() if k != "maps"}
    write_json(out / "results.json", {"provenance": dict(made_by), **plain})
    return write_atomic(out / "report.md", lambda tmp: tmp.write_text(text))


def conclusion(results: Mapping[str, Any]) -> list[str]:
    """Plain-language findings; every number comes from ``results``.

    Settings at the noise floor are named as such; no term of the error budget and
    no dominant term rests on them.
    """
    budget = error_budget(results)
    sizes = results["sizes"]
    lines = []
    base = [r for r in _rows(results, "views", "disc") if r["views"] == sizes["base_views"]]
    if base:
        b = base[0]
        m = _max_model(b)
        lines.append(f"- At the base setting ({b['views']} views, {b['resolution']} px, {b['spp']} spp light field, "
                     f"{b['stack_spp']} spp stacks, shear {b['shear_per_cell_px']:.2f} px per view cell) the largest "
                     f"plane error is {_pct(max(b['error']))} against a noise floor of {_pct(max(b['noise']))}; "
                     + (f"the noise-debiased model error (planes above the noise floor) is {_pct(m)}." if m is not None
                        else f"every plane is at the noise floor (e < {NOISE_FLOOR_RATIO:g} x noise), so no model "
                             f"error can be quoted at these sample counts."))
    modelled = {k: budget[k] for k in ("angular", "spatial", "aperture") if k in budget}
    if modelled:
        words = {"angular": "angular discretisation (removed by more views)",
                 "spatial": "the spatial rect basis (one pixel of extra blur on sheared planes, seen on matched planes)",
                 "aperture": "the disc against the union of open cells"}
        resolved = sorted(((k, v) for k, v in modelled.items() if v is not None), key=lambda kv: -kv[1])
        floor = [k for k, v in modelled.items() if v is None]
        text = ("- Error budget at the base setting (max over the planes above the noise floor): "
                + "; ".join([f"{words[k]} {_pct(v)}" for k, v in resolved]
                            + [f"{words[k]} at the noise floor" for k in floor]) + ".")
        if resolved:
            text += (f" The dominant term{' of those above the noise floor' if floor else ''} is "
                     f"{words[resolved[0][0]]}.")
        else:
            text += " No term rises above the noise floor, so none is dominant at these sample counts."
        if budget.get("spatial") is not None and budget.get("resampling") is not None:
            text += (f" On physical planes the box resampling blurs the rendered stack as well, which partly cancels "
                     f"the model's extra blur: physical and matched planes differ by {_pct(budget['resampling'])} "
                     f"in model error at the base setting.")
        lines.append(text)
    views = _rows(results, "views", "disc")
    if views and results.get("camera"):
        cam = Camera.from_metadata(results["camera"])
        spread = float(np.max(np.abs(cam.shears)) * cam.aperture_diameter / cam.pixel_pitch)
        values = [v for v in map(_max_model, views) if v is not None]
        parts = []
        for target in (0.01, 0.02, 0.05):
            s = needed_shear(results, target)
            if s is None:
                parts.append(f"{_pct(target)}: not reached by the settings above the noise floor"
                             + (f" (lowest {_pct(min(values))})" if values else ""))
            else:
                parts.append(f"{_pct(target)}: at most {s:.2f} px per view cell, i.e. at least "
                             f"{math.ceil(spread / s)} views per side at {cam.resolution[1]} px")
        text = "- Angular resolution needed (max-plane model error): " + "; ".join(parts) + "."
        if len(values) < len(views):
            text += f" {len(views) - len(values)} of the {len(views)} settings are at the noise floor and left out."
        lines.append(text)
    if "magnification" in budget:
        grid = _rows(results, "grid")
        mag = budget["magnification"]
        lines.append(f"- Physical planes must be resampled: compared directly with the magnification-free model the "
                     f"error is {_pct(max(grid[1]['error']))} instead of {_pct(max(grid[0]['error']))} (shift at the "
                     f"field edge of the most magnified plane: {_edge_shift(results):.1f} px), so the magnification "
                     f"term is {'at the noise floor' if mag is None else _pct(mag)}.")
    if "cos4" in budget:
        noise = max(_rows(results, "cos4")[0]["noise"])
        added = budget["cos4"]
        lines.append("- cos^4 fall-off at the base field "
                     + (f"is not resolved: the comparison is at the noise floor ({_pct(noise)})." if added is None
                        else f"adds {_pct(added)} to the model error, {'below' if added < noise else 'above'} "
                             f"the noise floor ({_pct(noise)})."))
    if _rows(results, "break"):
        lines.append(_break_finding(results))
    if _rows(results, "break", "real plano-convex lens"):
        lines.append(_real_lens_finding(results))
    if "margin" in budget:
        explained = _rows(results, "margin", "explained")[0]
        added = budget["margin"]
        lines.append("- A light field without margin leaves the field edge unexplained: "
                     + ("on the full field the difference is at the noise floor" if added is None
                        else f"it adds {_pct(added)} on the full field")
                     + f"; scored on the region the model explains, the model error is {_model_text(explained)}.")
    spp = _rows(results, "spp")
    if len(spp) >= 2:
        slope = loglog_slope([r["spp"] for r in spp], [max(r["noise"]) for r in spp])
        lines.append(f"- The noise floor falls with spp with a log-log slope of "
                     f"{'n/a' if slope is None else f'{slope:.2f}'} (Monte Carlo: -0.5); the model error is "
                     + ", ".join(f"{_model_text(r)} ({r['spp']} spp)" for r in spp) + ".")
    return lines


def _break_finding(results: Mapping[str, Any]) -> str:
    """What the breaking configuration breaks, each part judged by :data:`BROKEN_RATIO` on the largest plane error.

    The reference of the resampled, cos^4-free comparison is the base setting; the
    references of the magnification-free form (not resampled) and of the missing
    cos^4 are that resampled, cos^4-free comparison of the same configuration.
    """
    peak = lambda r: max(r["error"])  # noqa: E731
    fits = _rows(results, "break", "cos^4 off, resampled")[0]
    base = [r for r in _rows(results, "views", "disc") if r["views"] == results["sizes"]["base_views"]]
    holds = not base or peak(fits) <= BROKEN_RATIO * peak(base[0])
    text = (f"- Breaking configuration (f/{fits['f_number']:.2f}, half field of view {fits['half_field_deg']:.1f} "
            f"deg): the renderer's lens is an ideal thin lens like the model's, so a wide aperture and field test the "
            f"model's simplifications, not a paraxial approximation. Resampled and rendered without cos^4, the model "
            f"{'still fits' if holds else 'no longer fits'}: largest plane error {_pct(peak(fits))}, model error {_model_text(fits)}"
            + (f" (base setting: {_pct(peak(base[0]))}, model error {_model_text(base[0])})." if base else "."))
    parts = {"the magnification-free form applied without resampling": _rows(results, "break", "not resampled")[0],
             "the missing cos^4 fall-off": _rows(results, "break", "cos^4 on")[0]}
    broken = [f"{name} ({_pct(peak(r))}, {peak(r) / peak(fits):.1f} x)" for name, r in parts.items()
              if peak(r) > BROKEN_RATIO * peak(fits)]
    kept = [f"{name} ({_pct(peak(r))})" for name, r in parts.items() if peak(r) <= BROKEN_RATIO * peak(fits)]
    text += (" What breaks is " + " and ".join(broken) if broken else " Neither simplification breaks")
    if kept:
        text += f"; {' and '.join(kept)} stays within {BROKEN_RATIO:g} x of the resampled, cos^4-free error"
    return text + ". The aberrations of a real lens are judged separately, with the glass lens below."


def _real_lens_finding(results: Mapping[str, Any]) -> str:
    """Whether the paraxial thin-lens assumption holds for a real lens, per aperture, by :data:`BROKEN_RATIO`.

    Each real-lens stack is judged against the ideal thin-lens stack of the same
    configuration (same light field, same model): the real lens breaks the model when
    its largest plane error exceeds ``BROKEN_RATIO`` times the thin-lens one.
    """
    peak = lambda r: max(r["error"])  # noqa: E731
    parts = []
    for real in _rows(results, "break", "real plano-convex lens"):
        thin = _rows(results, "break", real["setting"].split(":")[0] + ": ideal thin lens")[0]
        broken = peak(real) > BROKEN_RATIO * peak(thin)
        parts.append(f"at f/{real['f_number']:.2f} the largest plane error is {_pct(peak(real))} through the real lens "
                     f"against {_pct(peak(thin))} through the ideal one ({peak(real) / peak(thin):.1f} x, model error "
                     f"{_model_text(real)}): the paraxial thin-lens model {'is visibly wrong' if broken else 'holds'}")
    half = _rows(results, "break", "real plano-convex lens")[0]["half_field_deg"]
    text = (f"- Real lens (plano-convex BK7 singlet of the same f, stop at the rear principal plane, half field "
            f"{half:.1f} deg, paraxial Fresnel loss divided out): " + "; ".join(parts) + ".")
    errors = [peak(r) for r in sorted(_rows(results, "break", "real plano-convex lens"), key=lambda r: -r["f_number"])]
    if len(errors) >= 2:
        text += (" The error grows with the aperture (spherical aberration, with field curvature and distortion at "
                 "the field edge)." if errors[-1] > errors[0] else " The error does not grow with the aperture here.")
    return text


def _edge_shift(results: Mapping[str, Any]) -> float:
    """Shift [px] of the field edge of the most magnified plane without resampling: ``(M - 1) n / 2``."""
    cam = Camera.from_metadata(results["camera"])
    return float((cam.magnifications.max() - 1) * cam.resolution[1] / 2)
