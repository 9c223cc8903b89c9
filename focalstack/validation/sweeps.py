"""The sweeps of ``focalstack validate``: which cases a validation run renders, and the rows it scores.

:func:`run_validation` renders the cases of :mod:`focalstack.validation.cases`
for each sweep (one thing changed at a time from a base setting) and returns every
number of the report (:mod:`focalstack.validation.report`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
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
    run = _Run(scene, sizes, overrides, [seed + k for k in range(sizes.seeds)], progress or (lambda text: None))
    wanted = set(sweeps)
    view_cases = _render_view_cases(run, wanted)
    base = view_cases.get(sizes.base_views)
    if "views" in wanted:
        _score_views(run, view_cases)
    if "aperture" in wanted:
        _score_aperture(run, view_cases)
    if base is not None:
        worst = base.compare("disc")
        run.maps["base"] = _error_map(base, "disc", worst, title=f"base setting ({sizes.base_views} views)")
    if "grid" in wanted:
        _score_grid(run, base)
    if "cos4" in wanted:
        _score_cos4(run, base)
    if "margin" in wanted:
        _score_margin(run, base)
    if "spp" in wanted:
        _score_spp(run, base)
    if "resolution" in wanted:
        _score_resolution(run, view_cases)
    if "break" in wanted:
        _score_break(run)
        for f_number in REAL_LENS_F_NUMBERS:  # a real glass lens against the model of the ideal light field
            _score_real_lens(run, f_number)
    return _results(run, view_cases, base)


@dataclass
class _Run:
    """What one validation run renders with, and the rows and error maps it has scored so far."""

    scene: str
    sizes: Sizes
    overrides: Sequence[str]
    seeds: list[int]
    say: Callable[[str], None]
    rows: list[dict[str, Any]] = field(default_factory=list)
    maps: dict[str, dict[str, Any]] = field(default_factory=dict)

    def case(self, label: str, *, views: int, resolution: int | None = None, spp: int | None = None,
             margin: int | str = "auto", variants: Sequence[str] = ("disc",), extra: Sequence[str] = ()) -> Case:
        """Render one case of the run (announced by ``label``), at the base resolution and spp unless given."""
        resolution = self.sizes.resolution if resolution is None else resolution
        spp = self.sizes.spp if spp is None else spp
        self.say(f"{label}: {resolution} px, {views} views, {spp} spp")
        return render_case(self.scene, [*self.overrides, *extra], resolution=resolution, views=views, spp=spp,
                           stack_spp=spp * self.sizes.stack_spp_factor, seeds=self.seeds, margin=margin,
                           variants=variants, progress=lambda what: self.say(f"  {label}: {what}"))

    def row(self, sweep: str, setting: str, c: Case, errors: PlaneErrors, **notes: Any) -> dict[str, Any]:
        """Append (and return) the results row of one setting: its camera grid, render times and errors."""
        cam = c.camera
        entry = {"sweep": sweep, "setting": setting, "resolution": cam.resolution[1], "views": cam.views[1],
                 "n_open": cam.n_open, "pixel_pitch": cam.pixel_pitch, "du": cam.du, "spp": c.spp,
                 "stack_spp": c.stack_spp, "margin": c.margin, "shear_per_cell_px": shear_per_cell(cam),
                 "seconds": {k: round(v / len(self.seeds), 3) for k, v in c.seconds.items()},
                 **errors.to_dict(), **notes}
        self.rows.append(entry)
        return entry


def _view_variants(sizes: Sizes, views: int, wanted: set[str]) -> list[str]:
    """The stack variants the case with ``views`` views renders for the ``wanted`` sweeps."""
    variants = ["disc"] + (["cells"] if "aperture" in wanted else [])
    if views == sizes.views[-1] and "resolution" in wanted:
        variants.append("matched")
    if views == sizes.base_views:
        variants += (["matched"] if "grid" in wanted and "matched" not in variants else []) + \
            (["cos4"] if "cos4" in wanted else [])
    return variants


def _render_view_cases(run: _Run, wanted: set[str]) -> dict[int, Case]:
    """Render the cases of the angular sweep (or the base setting alone), keyed by views per side."""
    sizes = run.sizes
    view_cases: dict[int, Case] = {}
    sweep_views = bool(wanted & {"views", "aperture"})
    if sweep_views or wanted & {"grid", "cos4", "margin", "spp"}:
        for v in sizes.views if sweep_views else (sizes.base_views,):
            view_cases[v] = run.case(f"views {v}", views=v, variants=_view_variants(sizes, v, wanted))
    return view_cases


def _score_views(run: _Run, view_cases: dict[int, Case]) -> None:
    """Score the ``views`` sweep: each angular setting's disc (and open-cell) stack against the model."""
    for v, c in view_cases.items():
        run.row("views", f"{v} views, disc", c, c.compare("disc"), aperture="disc")
        if "cells" in c.stacks:
            run.row("views", f"{v} views, cells", c, c.compare("cells"), aperture="cells")


def _score_aperture(run: _Run, view_cases: dict[int, Case]) -> None:
    """Score the ``aperture`` sweep: the open-cell stack against the disc stack at each angular setting."""
    for v, c in view_cases.items():
        run.row("aperture", f"{v} views: cells vs disc stack", c, c.compare_stacks("cells", "disc"))


def _score_grid(run: _Run, base: Case) -> None:
    """Score the ``grid`` sweep: physical planes resampled and not, and the matched grid."""
    run.row("grid", "physical, resampled (to_reference_grid)", base, base.compare("disc"), grid="physical")
    run.row("grid", "physical, not resampled", base, base.compare("disc", resample=False), grid="physical")
    run.row("grid", "matched", base, base.compare("matched"), grid="matched")


def _score_cos4(run: _Run, base: Case) -> None:
    """Score the ``cos4`` sweep: the base setting rendered without and with the cos^4 fall-off."""
    run.row("cos4", "cos^4 off", base, base.compare("disc"), cos4=False)
    run.row("cos4", "cos^4 on", base, base.compare("cos4"), cos4=True)


def _score_margin(run: _Run, base: Case) -> None:
    """Score the ``margin`` sweep: the automatic margin on the full field, and a zero margin (renders it)."""
    run.row("margin", f"{base.margin} px (auto), full field", base, base.compare("disc", region="full"))
    zero = run.case("margin 0", views=run.sizes.base_views, margin=0)
    run.row("margin", "0 px, full field", zero, zero.compare("disc", region="full"))
    run.row("margin", "0 px, explained region", zero, zero.compare("disc"))


def _score_spp(run: _Run, base: Case) -> None:
    """Score the ``spp`` sweep, rendering every sample count other than the base one."""
    sizes = run.sizes
    for spp in sorted({max(1, round(sizes.spp * f)) for f in sizes.spp_factors} | {sizes.spp}):
        c = base if spp == sizes.spp else run.case(f"spp {spp}", views=sizes.base_views, spp=spp)
        run.row("spp", f"{spp} spp", c, c.compare("disc"))


def _score_resolution(run: _Run, view_cases: dict[int, Case]) -> None:
    """Score the ``resolution`` sweep at the finest views, rendering every resolution not yet rendered."""
    sizes = run.sizes
    finest = sizes.views[-1]
    for factor in sizes.resolution_factors:
        n = max(8, round(sizes.resolution * factor))
        c = view_cases.get(finest) if n == sizes.resolution and finest in view_cases else \
            run.case(f"resolution {n}", views=finest, resolution=n, variants=("disc", "matched"))
        run.row("resolution", f"{n} px, physical", c, c.compare("disc"), grid="physical")
        if "matched" in c.stacks:
            run.row("resolution", f"{n} px, matched", c, c.compare("matched"), grid="matched")


def _break_notes(c: Case) -> dict[str, float]:
    """The f-number and half field of view [deg] of a breaking-configuration case, the notes of its rows."""
    return {"f_number": c.camera.focal_length / c.camera.aperture_diameter,
            "half_field_deg": math.degrees(math.atan(c.camera.field_of_view[1] / 2
                                                     / c.camera.reference_distance))}


def _score_break(run: _Run) -> None:
    """Render and score the breaking configuration through the ideal thin lens, with its error map."""
    extra = breaking_overrides(run.scene, run.overrides)
    c = run.case("break", views=run.sizes.base_views, variants=("disc", "cos4"), extra=extra[len(run.overrides):])
    notes = _break_notes(c)
    run.row("break", "cos^4 off, resampled", c, c.compare("disc"), **notes)
    run.row("break", "cos^4 off, not resampled", c, c.compare("disc", resample=False), **notes)
    cos4 = c.compare("cos4")
    run.row("break", "cos^4 on, resampled", c, cos4, **notes)
    run.maps["break"] = _error_map(c, "cos4", cos4, title="breaking configuration (cos^4 on)")


def _score_real_lens(run: _Run, f_number: float) -> None:
    """Render and score the breaking configuration at ``f_number`` through the thin and the real lens."""
    sizes = run.sizes
    extra = breaking_overrides(run.scene, run.overrides, f_number=f_number, exact_aperture=True)[len(run.overrides):]
    c = run.case(f"real lens f/{f_number:g}", views=sizes.base_views, extra=extra)
    c.stacks["real"] = render_real_lens_stacks(
        run.scene, [*run.overrides, *extra], resolution=sizes.resolution, views=sizes.base_views,
        spp=sizes.spp * sizes.stack_spp_factor, seeds=run.seeds, progress=lambda what: run.say(f"  {what}"))
    notes = _break_notes(c)
    run.row("break", f"f/{f_number:g}: ideal thin lens", c, c.compare("disc"), lens="thin", **notes)
    real = c.compare("real")
    run.row("break", f"f/{f_number:g}: real plano-convex lens", c, real, lens="real", **notes)
    run.maps[f"real f/{f_number:g}"] = _error_map(c, "real", real, title=f"real lens f/{f_number:g}")


def _results(run: _Run, view_cases: dict[int, Case], base: Case | None) -> dict[str, Any]:
    """The result of the run: its settings, the render provenance of its first case, the rows and maps."""
    first = next(iter(view_cases.values()), None)
    rendered = {} if first is None else {k: first.stacks["disc"][0].provenance.get(k)
                                         for k in ("variant", "integrator", "mitsuba", "drjit")}
    sizes = run.sizes
    return {"scene": run.scene, "overrides": list(run.overrides), "seeds": run.seeds, "render": rendered,
            "sizes": {k: getattr(sizes, k) for k in sizes.__dataclass_fields__},
            "camera": base.camera.to_metadata() if base is not None else None, "rows": run.rows, "maps": run.maps}


def _error_map(c: Case, variant: str, errors: PlaneErrors, *, title: str) -> dict[str, Any]:
    """The worst plane's measured image, prediction, residual and noise (colour: luminance mean)."""
    i = errors.worst_plane
    measured = np.mean([to_reference_grid(s).data[i] for s in c.stacks[variant]], axis=0)
    predicted = np.mean([m[i] for m in c.models], axis=0)
    flat = (lambda a: a.mean(axis=-1)) if measured.ndim == 3 else (lambda a: a)
    return {"title": title, "plane": i, "variant": variant, "measured": flat(measured), "model": flat(predicted),
            "residual": flat(errors.residual[i]), "noise": flat(errors.noise_map[i]),
            "error": float(errors.error[i]), "noise_floor": float(errors.noise[i])}
