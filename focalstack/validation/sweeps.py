"""The sweeps of ``focalstack validate``: which cases a validation run renders, and the rows it scores.

:func:`run_validation` renders the cases of :mod:`focalstack.validation.cases`
for each sweep (one thing changed at a time from a base setting) and returns every
number of the report (:mod:`focalstack.validation.report`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from focalstack.errors import FocalstackError
from focalstack.recon.resample import to_reference_grid
from focalstack.validation.cases import Case, breaking_overrides, render_case, render_real_lens_stacks, shear_per_cell
from focalstack.validation.plane_errors import PlaneErrors

#: The sweeps :func:`run_validation` knows, in report order.
SWEEPS = ("views", "aperture", "grid", "cos4", "margin", "spp", "resolution", "break")

#: f-numbers of the real-lens cases of the breaking configuration (slow, then fast).
REAL_LENS_F_NUMBERS = (8.0, 2.0)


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
