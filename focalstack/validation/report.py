"""The report of ``focalstack validate``: tables, figures and plain-language findings from the numbers.

Everything here reads the results of :func:`focalstack.validation.sweeps.run_validation`
(rows of :class:`focalstack.validation.plane_errors.PlaneErrors`) and renders nothing: a
plane at the noise floor (:data:`focalstack.validation.plane_errors.NOISE_FLOOR_RATIO`) is
named as such and never quoted as a model error.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from focalstack.camera import Camera
from focalstack.output import file_set, write_json, write_text
from focalstack.plotting import new_figure, save_figure
from focalstack.validation.plane_errors import NOISE_FLOOR_RATIO
from focalstack.validation.sweeps import SWEEPS

#: In the breaking configuration, an error above this multiple of its reference counts as broken.
BROKEN_RATIO = 3.0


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


#: The files a validation report consists of (an older report's files the new one lacks are removed).
REPORT_FILES = ("report.md", "results.json", "*.png")


def write_report(results: Mapping[str, Any], out: str | Path, *, made_by: Mapping[str, Any]) -> Path:
    """Write ``report.md``, ``results.json`` and the figures of a validation run into ``out``, as one set.

    The conclusion is assembled from ``results`` only; ``made_by`` is the
    :func:`focalstack.provenance.provenance` record. The files are staged and moved into
    ``out`` together (:func:`focalstack.output.file_set`): a failure leaves the old report whole.
    """
    with file_set(out, drop=REPORT_FILES) as stage:
        _write_report(results, stage, made_by)
    return Path(out) / "report.md"


def _write_report(results: Mapping[str, Any], out: Path, made_by: Mapping[str, Any]) -> None:
    lines = [f"# Validation of the analytic model against ray tracing: `{results['scene']}`", ""]
    lines += _camera_lines(results)
    lines += _scope_lines(results)
    lines += _sweep_sections(results, out)
    if "base" in results["maps"]:
        _plot_map(results["maps"]["base"], out / "error_map.png")
        lines += ["## Error map of the worst plane (base setting)", "", "![worst plane](error_map.png)", ""]
    lines += ["## Conclusion", "", *conclusion(results), ""]
    lines += ["## Provenance", "", "```json", json.dumps(made_by, indent=2), "```", ""]
    text = "\n".join(lines)
    plain = {k: v for k, v in results.items() if k != "maps"}
    write_json(out / "results.json", {"provenance": dict(made_by), **plain})
    write_text(out / "report.md", text)


def _camera_lines(results: Mapping[str, Any]) -> list[str]:
    """The report's description of the base camera (nothing when the results hold none)."""
    camera = Camera.from_metadata(results["camera"]) if results.get("camera") else None
    if camera is None:
        return []
    return ["Base camera (the field of view is the scene's; sweeps change one thing at a time):", "",
            "```", camera.describe(), "```", ""]


def _scope_lines(results: Mapping[str, Any]) -> list[str]:
    """The report's scope, the sizes of the run and how to read a table cell."""
    sizes = results["sizes"]
    return ["Scope: the ray tracer's lens is an ideal thin lens, the same lens as the model's, in every sweep but "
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


def _sweep_titles(sizes: Mapping[str, Any]) -> dict[str, str]:
    """The section title of each sweep."""
    return {"views": "Angular resolution (views per side; disc and open-cell apertures)",
            "aperture": "Aperture: stack rendered with the union of open cells against the disc stack",
            "grid": "Grid: physical planes (resampled, or compared directly) against matched planes",
            "cos4": "Off-axis cos^4 fall-off in the renderer (the model has none)",
            "margin": "Light-field margin",
            "spp": "Samples per pixel (the noise floor)",
            "resolution": f"Spatial resolution at fixed field ({sizes['views'][-1]} views)",
            "break": "Configuration built to break the model: fast lens, wide field"}


def _sweep_sections(results: Mapping[str, Any], out: Path) -> list[str]:
    """Write the figures of every sweep that ran; return their report sections (table, figures, slopes)."""
    sizes = results["sizes"]
    titles = _sweep_titles(sizes)
    lines: list[str] = []
    for sweep in SWEEPS:
        chosen = [r for r in results["rows"] if r["sweep"] == sweep]
        if not chosen:
            continue
        lines += [f"## {titles[sweep]}", "", *_table(chosen), ""]
        if sweep == "views":
            lines += _views_figure(chosen, out)
        if sweep == "resolution":
            lines += _resolution_figure(chosen, out, finest=sizes["views"][-1])
        if sweep == "break" and "break" in results["maps"]:
            lines += _break_maps(results, chosen, out)
    return lines


def _views_figure(chosen: Sequence[Mapping[str, Any]], out: Path) -> list[str]:
    """Write the error against ``du`` (disc aperture); return its lines with the fitted slope."""
    disc = [r for r in chosen if r.get("aperture") == "disc"]
    slope = _plot_sweep(disc, "du", "aperture cell pitch du [m]", out / "error_vs_du.png",
                        "error against du (disc aperture)")
    return ["![error against du](error_vs_du.png)", "",
            f"Fitted log-log slope of the max-plane model error against `du`: "
            f"{'n/a' if slope is None else f'{slope:.2f}'}.", ""]


def _resolution_figure(chosen: Sequence[Mapping[str, Any]], out: Path, *, finest: int) -> list[str]:
    """Write the error against ``dx`` (physical grid); return its lines with the physical and matched slopes."""
    phys = [r for r in chosen if r.get("grid") == "physical"]
    slope = _plot_sweep(phys, "pixel_pitch", "pixel pitch dx [m]", out / "error_vs_dx.png",
                        f"error against dx ({finest} views, physical grid)")
    matched = [r for r in chosen if r.get("grid") == "matched"]
    ms = loglog_slope([r["pixel_pitch"] for r in matched], [_max_model(r) for r in matched])
    return ["![error against dx](error_vs_dx.png)", "",
            f"Fitted log-log slope of the max-plane model error against `dx`: physical grid "
            f"{'n/a' if slope is None else f'{slope:.2f}'}, matched grid {'n/a' if ms is None else f'{ms:.2f}'}.",
            ""]


def _break_maps(results: Mapping[str, Any], chosen: Sequence[Mapping[str, Any]], out: Path) -> list[str]:
    """Write the error maps of the breaking configuration and its real lenses; return their lines."""
    _plot_map(results["maps"]["break"], out / "break_map.png")
    r = chosen[0]
    lines = [f"f/{r['f_number']:.2f}, half field of view {r['half_field_deg']:.1f} deg.", "",
             "![breaking configuration: worst plane](break_map.png)", ""]
    for key in [k for k in results["maps"] if k.startswith("real f/")]:
        name = f"real_lens_f{key.split('/')[1]}_map.png"
        _plot_map(results["maps"][key], out / name)
        lines += [f"![{key}: worst plane]({name})", ""]
    return lines


def conclusion(results: Mapping[str, Any]) -> list[str]:
    """Plain-language findings; every number comes from ``results``.

    Settings at the noise floor are named as such; no term of the error budget and
    no dominant term rests on them.
    """
    budget = error_budget(results)
    findings = [_base_finding(results), _budget_finding(budget), _angular_finding(results),
                _magnification_finding(results, budget), _cos4_finding(results, budget),
                _break_finding(results) if _rows(results, "break") else None,
                _real_lens_finding(results) if _rows(results, "break", "real plano-convex lens") else None,
                _margin_finding(results, budget), _spp_finding(results)]
    return [line for line in findings if line is not None]


def _base_finding(results: Mapping[str, Any]) -> str | None:
    """The finding on the base setting: its largest plane error, noise floor and model error (None: not run)."""
    base = [r for r in _rows(results, "views", "disc") if r["views"] == results["sizes"]["base_views"]]
    if not base:
        return None
    b = base[0]
    m = _max_model(b)
    return (f"- At the base setting ({b['views']} views, {b['resolution']} px, {b['spp']} spp light field, "
            f"{b['stack_spp']} spp stacks, shear {b['shear_per_cell_px']:.2f} px per view cell) the largest "
            f"plane error is {_pct(max(b['error']))} against a noise floor of {_pct(max(b['noise']))}; "
            + (f"the noise-debiased model error (planes above the noise floor) is {_pct(m)}." if m is not None
               else f"every plane is at the noise floor (e < {NOISE_FLOOR_RATIO:g} x noise), so no model "
                    f"error can be quoted at these sample counts."))


def _budget_finding(budget: Mapping[str, float | None]) -> str | None:
    """The finding on the error budget's modelled terms and the dominant one (None: none of them ran)."""
    modelled = {k: budget[k] for k in ("angular", "spatial", "aperture") if k in budget}
    if not modelled:
        return None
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
    return text


def _angular_finding(results: Mapping[str, Any]) -> str | None:
    """The finding on the shear per view cell, and views per side, each error target needs (None: no views sweep)."""
    views = _rows(results, "views", "disc")
    if not (views and results.get("camera")):
        return None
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
    return text


def _magnification_finding(results: Mapping[str, Any], budget: Mapping[str, float | None]) -> str | None:
    """The finding on comparing physical planes without resampling (None: no grid sweep)."""
    if "magnification" not in budget:
        return None
    grid = _rows(results, "grid")
    mag = budget["magnification"]
    return (f"- Physical planes must be resampled: compared directly with the magnification-free model the "
            f"error is {_pct(max(grid[1]['error']))} instead of {_pct(max(grid[0]['error']))} (shift at the "
            f"field edge of the most magnified plane: {_edge_shift(results):.1f} px), so the magnification "
            f"term is {'at the noise floor' if mag is None else _pct(mag)}.")


def _cos4_finding(results: Mapping[str, Any], budget: Mapping[str, float | None]) -> str | None:
    """The finding on what the cos^4 fall-off adds against the noise floor (None: no cos4 sweep)."""
    if "cos4" not in budget:
        return None
    noise = max(_rows(results, "cos4")[0]["noise"])
    added = budget["cos4"]
    return ("- cos^4 fall-off at the base field "
            + (f"is not resolved: the comparison is at the noise floor ({_pct(noise)})." if added is None
               else f"adds {_pct(added)} to the model error, {'below' if added < noise else 'above'} "
                    f"the noise floor ({_pct(noise)})."))


def _margin_finding(results: Mapping[str, Any], budget: Mapping[str, float | None]) -> str | None:
    """The finding on a light field without margin, on the full field and the explained region (None: no sweep)."""
    if "margin" not in budget:
        return None
    explained = _rows(results, "margin", "explained")[0]
    added = budget["margin"]
    return ("- A light field without margin leaves the field edge unexplained: "
            + ("on the full field the difference is at the noise floor" if added is None
               else f"it adds {_pct(added)} on the full field")
            + f"; scored on the region the model explains, the model error is {_model_text(explained)}.")


def _spp_finding(results: Mapping[str, Any]) -> str | None:
    """The finding on how the noise floor and the model error change with spp (None: fewer than two settings)."""
    spp = _rows(results, "spp")
    if len(spp) < 2:
        return None
    slope = loglog_slope([r["spp"] for r in spp], [max(r["noise"]) for r in spp])
    return (f"- The noise floor falls with spp with a log-log slope of "
            f"{'n/a' if slope is None else f'{slope:.2f}'} (Monte Carlo: -0.5); the model error is "
            + ", ".join(f"{_model_text(r)} ({r['spp']} spp)" for r in spp) + ".")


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
