"""A comparison report: reconstructions scored against the ground truth, as markdown and figures.

Every number in the report is computed here from the files given; nothing is
written into the text by hand. Used by ``focalstack compare`` and ``make demo``.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from focalstack.errors import FocalstackError
from focalstack.files import FocalStack, LightField
from focalstack.lightfield.photoreal import photoreal_figure, photoreal_lines
from focalstack.lightfield.products import refocus, write_product
from focalstack.output import file_set, write_json, write_text
from focalstack.plotting import mark_objects, mark_truth_floor, new_figure, object_depths, save_figure
from focalstack.recon.metrics import (
    TRUTH_LIMITED_FACTOR,
    UNDEFINED_QUALITY,
    central_view,
    recorded_truth_floor,
    score_lightfield,
)
from focalstack.recon.reconstruct import trivial_lightfield


def _histories(record: dict[str, Any]) -> list[dict[str, Any]]:
    """The per-channel solve histories of a reconstruction record (none for a file without one)."""
    history = record.get("history")
    if not history:
        return []
    return history if isinstance(history, list) else [history]


def _labels(reconstructions: Sequence[tuple[Path, LightField]]) -> list[str]:
    """The solver of each reconstruction record (else the file name); the file name too where solvers repeat."""
    solvers = [lf.extra.get("reconstruction", {}).get("solver") or path.stem for path, lf in reconstructions]
    return [s if solvers.count(s) == 1 or s == path.stem else f"{s} ({path.stem})"
            for s, (path, _) in zip(solvers, reconstructions)]


def _seconds(lf: LightField) -> float | None:
    """Solving time [s] of every channel together (resampling and scoring excluded)."""
    times = [h["time"][-1] for h in _histories(lf.extra.get("reconstruction", {})) if h.get("time")]
    return float(sum(times)) if times else None


#: Label of the trivial baseline's row.
BASELINE = "trivial baseline"

#: How each solver's parameters are chosen when none is given (``focalstack.recon.reconstruct``).
CHOICES = {"gcv": "generalised cross-validation", "gcv+discrepancy": "cross-validation and discrepancy principle",
           "laplace": "Laplace scale of the prior's summed layer gradients", "risk": "least risk estimate (SURE)",
           "discrepancy": "discrepancy principle", "given": "given"}


def _choice(settings: dict[str, Any], notes: dict[str, Any]) -> str:
    """How a weight was chosen, in words (a rule this module does not know is shown by its name)."""
    rule = settings.get("choice", "given")
    capped = ", raised to the amplification cap" if notes.get("weight_choice", {}).get("capped") else ""
    return CHOICES.get(rule, rule) + capped


def _parameters(record: dict[str, Any]) -> str:
    """The parameters a reconstruction ran with, as its record holds them (colour: ``R: ...; G: ...; B: ...``)."""
    if record.get("solver") == "trivial":
        return "none: " + record.get("definition", "every view = S_ref / w_ref")
    texts = []
    for h in _histories(record):
        settings, notes, solver = h.get("settings", {}), h.get("notes", {}), record.get("solver")
        parts = []
        if solver in ("direct", "layers") or settings.get("lambda"):  # cg: only a given, non-zero weight
            parts.append(f"lambda {settings['lambda']:.3g} ({_choice(settings, notes)})")
        if solver in ("prior", "layers"):
            parts.append(f"{settings.get('layers')} disparity layers")
        if solver == "prior":
            parts.append(f"{settings.get('iterations')} EM steps, learned noise scale "
                         f"{notes.get('noise_scale', float('nan')):.3g}")
        if solver in ("gd", "fista", "cg"):
            stop = notes.get("stopped", "fixed count")
            parts.append(f"{len(h.get('residual', []))} of {settings.get('iterations')} iterations (stop: {stop})")
        if solver in ("gd", "fista") and settings.get("step") is not None:
            parts.append(f"step {settings['step']:.3g}")
        if solver == "tv":
            parts.append(f"TV weight {settings.get('weight', float('nan')):.3g} ({_choice(settings, notes)}, misfit "
                         f"{notes.get('misfit_over_noise', float('nan')):.2f} x noise) on "
                         f"{len(notes.get('disparities', []))} layers, {settings.get('iterations')} x "
                         f"{settings.get('steps_per_iteration')} steps from the prior")
        if settings.get("nonnegative"):
            parts.append("L >= 0")
        texts.append(", ".join(parts))
    if len(texts) > 1:
        texts = [f"{name}: {t}" for name, t in zip("RGB" if len(texts) == 3 else map(str, range(len(texts))), texts)]
    return f"{record.get('weighting', '?')} weighting; " + "; ".join(texts)


def _number(value: float | None, digits: int) -> str:
    """A table cell: ``value`` to ``digits`` decimals, ``n/a`` when undefined."""
    return "n/a" if value is None else f"{value:.{digits}f}"


def _grey(image: np.ndarray) -> np.ndarray:
    return image if image.ndim == 2 else image @ np.array([0.2126, 0.7152, 0.0722])


def re_figure(scores: Sequence[dict], labels: Sequence[str], camera, *, floor: float | None = None,
              objects: Sequence[tuple[str, float]] = ()):
    """Refocusing error against depth for every row, with the truth's floor and the objects; returns the figure.

    ``floor`` is the truth's recorded max-RE noise floor
    (:func:`focalstack.recon.metrics.recorded_truth_floor`): a dashed line, with the band
    below :data:`~focalstack.recon.metrics.TRUTH_LIMITED_FACTOR` times it shaded (a score
    there is limited by the truth); ``objects`` (``(name, metres)``,
    :func:`focalstack.plotting.object_depths`) a named rug at the bottom. Either is left
    out when unknown.
    """
    fig = new_figure(9.5, 4.6)
    ax = fig.add_subplot()
    for score, label in zip(scores, labels):
        depths = [p["depth"] * 1e3 for p in score["re"]]
        ax.plot(depths, [p["re"] for p in score["re"]], "o-", ms=3, label=f"{label}: max {score['max_re']:.3f}")
    for i, z in enumerate(camera.focus_distances):
        ax.axvline(z * 1e3, color="grey", lw=0.8, ls=":", label="plane focus distances" if i == 0 else None)
    errors = [p["re"] for score in scores for p in score["re"]] + ([] if floor is None else [floor])
    # Logarithmic where every value is positive: the baseline, the solvers and the floor span decades.
    logarithmic = bool(errors) and min(errors) > 0
    if logarithmic:
        ax.set_yscale("log")
        ax.set_ylim(min(errors) / 1.6, max(errors) * 1.6)
    mark_truth_floor(ax, floor, limited_factor=TRUTH_LIMITED_FACTOR)
    sweep = [p["depth"] for score in scores for p in score["re"]]
    if sweep:
        mark_objects(ax, objects, span=(min(sweep), max(sweep)))
    ax.set_xlabel("refocus object distance [mm]")
    ax.set_ylabel(r"refocusing error $\|F_p L - F_p L_{true}\| / \|F_p L_{true}\|$")
    if not logarithmic:
        ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3, which="both" if logarithmic else "major")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return fig


@dataclass(frozen=True)
class GridRow:
    """One row of :func:`image_grid`: its name, its images (``None``: an empty panel), grey scale and colour bar.

    The images are shown linearly on ``[0, white]``; ``bar`` labels the row's colour bar
    (none when ``None``); ``titles`` replace the column names above this row's panels.
    """

    name: str
    images: Sequence[np.ndarray | None]
    white: float
    bar: str | None = None
    titles: Sequence[str] | None = None


def image_grid(rows: Sequence[GridRow], columns: Sequence[str]):
    """Rows of grey images, each row on its own linear scale with its colour bar; returns the figure.

    The first row is titled with ``columns`` (a row with ``titles`` gets its own); an image
    given as ``None`` leaves its panel empty and unframed.
    """
    fig = new_figure(2.3 * len(columns) + 0.9, 2.4 * len(rows))
    axes = np.atleast_2d(fig.subplots(len(rows), len(columns), squeeze=False))
    for r, row in enumerate(rows):
        shown = None
        for c, image in enumerate(row.images):
            ax = axes[r, c]
            if image is None:
                ax.set_axis_off()
                continue
            shown = ax.imshow(_grey(image), cmap="gray", vmin=0, vmax=row.white, interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if row.titles is not None:
                ax.set_title(row.titles[c], fontsize=8)
            elif r == 0:
                ax.set_title(columns[c], fontsize=9)
            if all(i is None for i in row.images[:c]):  # the row's first image
                ax.set_ylabel(row.name, fontsize=9)
        if row.bar and shown is not None:
            fig.colorbar(shown, ax=list(axes[r]), shrink=0.9, pad=0.02).set_label(row.bar, fontsize=8)
    return fig


#: Gains an error row may be shown at: 1, 2 and 5 times a power of ten.
_GAIN_STEPS = (1.0, 2.0, 5.0)


def error_gain(white: float, errors: Sequence[np.ndarray]) -> float:
    """The gain (1, 2 or 5 times a power of ten, at least 1) that brings ``errors`` near the views' ``white``.

    The largest such gain at which the 99.5th percentile of the errors stays at or below
    ``white``; 1 when there is no error (or no white).
    """
    values = np.concatenate([np.ravel(_grey(e)) for e in errors]) if len(errors) else np.zeros(0)
    level = float(np.percentile(values, 99.5)) if values.size else 0.0
    if not (level > 0 and white > 0 and np.isfinite(level)) or level >= white:
        return 1.0
    ratio = white / level
    decade = 10.0 ** math.floor(math.log10(ratio))
    return max(step * decade for step in _GAIN_STEPS if step * decade <= ratio * (1 + 1e-12))


def _file_names(names: Sequence[str]) -> list[str]:
    """File-name stems for ``names``: unsafe characters replaced, repeats numbered."""
    safe = ["".join(c if c.isalnum() or c in "-_." else "_" for c in n) for n in names]
    return [n if safe.count(n) == 1 else f"{n}_{k}" for k, n in enumerate(safe)]


def _refocus_images(named: Sequence[tuple[str, LightField]], depths: Sequence[float], folder: Path, *,
                    white: float) -> list[list[np.ndarray]]:
    """Every light field refocused at every object distance, written as ``folder/NAME_ZZZmm.exr`` / ``.png``.

    The images are :func:`focalstack.lightfield.products.refocus` (what ``focalstack refocus
    --depth`` writes); the PNGs share the linear white ``white``. Returns ``images[depth][k]``.
    """

    images = [[refocus(lf, object_distance=z) for _, lf in named] for z in depths]
    for z, row in zip(depths, images):
        for stem, (_, lf), image in zip(_file_names([n for n, _ in named]), named, row):
            write_product(folder / f"{stem}_{z * 1e3:.1f}mm", image, product="refocus", lightfield=lf, white=white,
                          object_distance=float(z))
    return images


#: The files a report consists of, relative to its folder: what ``compare`` writes and replaces.
REPORT_FILES = ("report.md", "scores.json", "refocus_error.png", "views.png", "refocus.png", "stack.png",
                "refocus/*.exr", "refocus/*.png", "photoreal.png", "photoreal.json")


def compare(reconstructions: Sequence[tuple[Path, LightField]], truth: LightField, out: str | os.PathLike, *,
            stack: FocalStack | None = None, figures: Sequence[tuple[str, str]] = (),
            title: str = "Reconstruction report", refocus_depths: Sequence[float] = (), photoreal: bool = False,
            photoreal_crop: tuple[int, int, int] | None = None) -> Path:
    """Score each reconstruction against ``truth`` and write ``out/report.md`` with its figures.

    Given the measured ``stack``, the trivial baseline
    (:func:`focalstack.recon.reconstruct.trivial_lightfield`: every view is ``S_ref / w_ref``)
    is scored too, as the first row and the answer every solver must beat. Writes
    ``scores.json`` (the numbers of :func:`focalstack.recon.metrics.score_lightfield` per
    reconstruction and for the baseline), ``refocus_error.png`` (RE against depth),
    ``views.png`` (central views and their errors side by side), ``refocus.png`` and
    ``refocus/NAME_ZZZmm.exr``/``.png`` (truth, baseline and every reconstruction refocused
    at each of ``refocus_depths`` [m], default the near end, middle and far end of the
    sweep) and, given the stack, ``stack.png`` (each plane divided by its weight).
    ``figures`` adds ``(caption, path)`` images. ``photoreal`` (it needs the stack) adds the
    original study's Fig. 4b-e for the reconstruction of lowest max RE
    (:func:`focalstack.lightfield.photoreal.photoreal_figure`, its crop ``photoreal_crop`` =
    ``(x0, y0, size)`` or chosen from the truth's depth map): ``photoreal.png``, its numbers in
    ``photoreal.json`` and under ``photoreal`` in ``scores.json``, and a section of the report.
    """
    out = Path(out)
    camera = truth.camera
    rows, stack = _rows(reconstructions, truth, stack)
    scores = [score_lightfield(lf, truth) for _, lf, _ in rows]
    named = [("truth", truth)] + [(label, lf) for label, lf, _ in rows]
    depths, picks = _refocus_picks(scores, refocus_depths)
    records = _records(rows, scores)
    baseline = records.pop(0) if stack is not None else None
    floor = recorded_truth_floor(truth)
    objects = [(name, z) for name, z in object_depths(truth.provenance)
               if depths.size and depths.min() <= z <= depths.max()]
    white, gain = view_scales(named, truth)
    lines = [f"# {title}", "", "## Camera", "", "```", camera.describe(), "```", ""]
    lines += _truth_lines(truth)
    lines += _score_lines(depths, baseline, records)
    lines += _image_lines(baseline, picks, stack, figures, out, floor=floor, objects=objects, gain=gain)
    real = None
    if photoreal:
        if stack is None or not records:
            raise FocalstackError("the photoreal figure needs the measured stack and a reconstruction")
        best = min(range(len(records)), key=lambda k: records[k]["max_re"])
        label, lf, _ = rows[best + (1 if baseline is not None else 0)]
        real = photoreal_figure(stack, lf, truth, crop=photoreal_crop, label=label)
        lines += photoreal_lines(real[1])
    # The report is one set: staged, then moved into place with every figure, replacing an older
    # report's files (those of the older set that this one lacks are removed); a failure leaves the old one.
    with file_set(out, drop=REPORT_FILES) as stage:
        save_figure(re_figure(scores, [label for label, _, _ in rows], camera, floor=floor, objects=objects),
                    stage / "refocus_error.png")
        save_figure(views_figure(named, truth, white=white, gain=gain), stage / "views.png")
        _write_refocus_figures(named, picks, stage, white=white)
        if stack is not None:
            _write_stack_figure(stack, stage / "stack.png")
        if real is not None:
            save_figure(real[0], stage / "photoreal.png")
            write_json(stage / "photoreal.json", real[1])
        write_json(stage / "scores.json", {"truth": truth.provenance, "baseline": baseline,
                                           "reconstructions": records, "refocus_depths": picks.tolist(),
                                           **({} if real is None else {"photoreal": real[1]})})
        write_text(stage / "report.md", "\n".join(lines))
    return out / "report.md"


def _rows(reconstructions: Sequence[tuple[Path, LightField]], truth: LightField,
          stack: FocalStack | None) -> tuple[list[tuple[str, LightField, str | None]], FocalStack | None]:
    """The ``(label, light field, file)`` rows to score (the trivial baseline first, given a stack) and the stack."""
    camera = truth.camera
    labels = _labels(reconstructions)
    rows = list(zip(labels, [lf for _, lf in reconstructions], [str(path) for path, _ in reconstructions]))
    if stack is not None:
        if stack.camera.views != camera.views:  # the view grid samples the light field; the stack does not fix it
            stack = replace(stack, camera=stack.camera.with_grid(views=camera.views))
        rows.insert(0, (BASELINE, trivial_lightfield(stack, margin=truth.margin), None))
    return rows, stack


#: Colour-bar label of an image row: what the light field holds.
RADIANCE_UNITS = "radiance (the scene's units)"


def _central_views(named: Sequence[tuple[str, LightField]], truth: LightField) -> tuple[list[np.ndarray], np.ndarray]:
    """The central view of every light field in ``named`` and the truth's, on the reference field of view."""
    cq, cp = central_view(truth.camera)
    return [lf.interior()[cq, cp] for _, lf in named], truth.interior()[cq, cp]


def view_scales(named: Sequence[tuple[str, LightField]], truth: LightField) -> tuple[float, float]:
    """The grey scale's white (the truth's central view, 99.5th percentile) and the error rows' gain.

    ``named`` starts with the truth; the gain (:func:`error_gain`) is that of the reconstructions'
    errors (the trivial baseline's, much larger, may saturate; the others' when there is nothing else).
    """
    views, true_view = _central_views(named, truth)
    white = float(np.percentile(_grey(true_view), 99.5)) or 1.0
    errors = {name: np.abs(v - true_view) for (name, _), v in zip(named[1:], views[1:])}
    chosen = [e for name, e in errors.items() if name != BASELINE] or list(errors.values())
    return white, error_gain(white, chosen)


def views_figure(named: Sequence[tuple[str, LightField]], truth: LightField, *, white: float, gain: float):
    """The central views (grey scale ``[0, white]``) over their absolute errors at ``gain``; returns the figure.

    ``named`` starts with the truth, whose error panel (against itself) is left empty. The
    error row shows ``[0, white / gain]``: its colour bar is in the light field's units and
    every panel's title states the gain.
    """
    views, true_view = _central_views(named, truth)
    names = [name for name, _ in named]
    errors = [None] + [np.abs(v - true_view) for v in views[1:]]
    return image_grid([GridRow("central view", views, white, RADIANCE_UNITS),
                       GridRow(f"|error| x {gain:g}", errors, white / gain, f"|error| [{RADIANCE_UNITS}]",
                               titles=[""] + [f"|{n} - truth| x {gain:g}" for n in names[1:]])], names)


def _refocus_picks(scores: Sequence[dict], refocus_depths: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """The depths [m] of the RE sweep and those to refocus at (given, else the near end, middle and far end)."""
    depths = np.asarray(scores[0]["sweep"]["depths"]) if scores else np.array([])
    picks = np.asarray(refocus_depths, dtype=float) if len(refocus_depths) else (
        depths[[0, len(depths) // 2, -1]] if depths.size >= 3 else depths)
    return depths, picks


def _write_refocus_figures(named: Sequence[tuple[str, LightField]], picks: np.ndarray, out: Path, *,
                           white: float) -> None:
    """Write ``out/refocus/`` (every light field refocused at every pick) and their grid ``out/refocus.png``."""
    refocused = _refocus_images(named, picks, out / "refocus", white=white)
    save_figure(image_grid([GridRow(f"refocused at {z * 1e3:.1f} mm", images, white, RADIANCE_UNITS)
                            for z, images in zip(picks, refocused)], [name for name, _ in named]),
                out / "refocus.png")


def _write_stack_figure(stack: FocalStack, path: Path) -> None:
    """Write the measured focal stack, each plane divided by its detection weight."""
    planes = [stack.data[i] / w for i, w in enumerate(stack.camera.weights)]
    white = float(np.percentile(_grey(planes[-1]), 99.5)) or 1.0
    save_figure(image_grid([GridRow("S_i / w_i", planes, white, RADIANCE_UNITS)],
                           [f"plane {i + 1}: {z * 1e3:.0f} mm" for i, z in enumerate(stack.camera.focus_distances)]),
                path)


def _records(rows: Sequence[tuple[str, LightField, str | None]], scores: Sequence[dict]) -> list[dict[str, Any]]:
    """The ``scores.json`` record of each row: file, label, solve time, parameters and scores."""
    return [{"file": path, "label": label, "seconds": _seconds(lf),
             "parameters": _parameters(lf.extra["reconstruction"]) if "reconstruction" in lf.extra else None,
             **{k: v for k, v in score.items() if k not in ("sweep", "quality")}}
            for (label, lf, path), score in zip(rows, scores)]


def _truth_lines(truth: LightField) -> list[str]:
    """Report lines on how the ground truth was rendered and its predicted noise floor (none without provenance)."""
    lines: list[str] = []
    if truth.provenance:
        made = truth.provenance
        lines += [f"Ground truth: scene `{made.get('scene', '?')}`, {made.get('spp', '?')} spp, seed "
                  f"{made.get('seed', '?')}, variant `{made.get('variant', '?')}`, light-field margin "
                  f"{truth.margin} px.", ""]
        predicted = made.get("sampling", {}).get("lightfield", {}).get("predicted_floor")
        if predicted:  # rendered with --lightfield-spp auto
            view = "" if predicted["psnr_min"] is None else f", worst-view PSNR {predicted['psnr_min']:.1f} dB"
            lines += [f"Its Monte Carlo noise floor, predicted by its pilot (`focalstack render --lightfield-spp "
                      f"auto`): max RE {predicted['max_re']:.4f}{view}.", ""]
    return lines


def _score_lines(depths: np.ndarray, baseline: dict[str, Any] | None, records: list[dict[str, Any]]) -> list[str]:
    """Report lines of the ``Scores`` section: what is scored, the table, the best row and the parameters."""
    lines = ["## Scores", "",
             "Refocusing error (RE) over the sweep of "
             f"{len(depths)} object depths from {depths[0] * 1e3:.0f} mm to {depths[-1] * 1e3:.0f} mm; "
             "PSNR and SSIM of the central view and the mean over all open views; time: the solve, every "
             "channel (resampling and file input/output excluded)."]
    if baseline is not None:
        lines += ["", f"The first row, the **{BASELINE}**, is no reconstruction at all: every view is the reference "
                  "plane divided by its weight, S_ref / w_ref. It is the answer to beat; `/ baseline` is each "
                  "reconstruction's max RE as a fraction of the baseline's (below 1: better)."]
    lines += _table_lines(baseline, records)
    if any("undefined" in r for r in records + ([baseline] if baseline else [])):
        lines += ["", f"n/a: {UNDEFINED_QUALITY}; the refocusing error is defined."]
    if records:
        best = min(records, key=lambda r: r["max_re"])
        lines += ["", f"Lowest maximum refocusing error: **{best['label']}** ({best['max_re']:.4f})."]
    lines += _parameter_lines(baseline, records)
    return lines


def _table_lines(baseline: dict[str, Any] | None, records: list[dict[str, Any]]) -> list[str]:
    """The markdown table of scores, one row per record (the baseline first, with a ``/ baseline`` column)."""
    fraction = [] if baseline is None else ["/ baseline"]
    lines = ["", "| " + " | ".join(["reconstruction", "time [s]", "max RE", *fraction, "mean RE", "PSNR [dB]", "SSIM",
                                    "mean PSNR [dB]", "mean SSIM"]) + " |",
             "|---|" + "---:|" * (7 + len(fraction))]
    for r in ([baseline] if baseline else []) + records:
        cells = [r["label"], "" if r["seconds"] is None else f"{r['seconds']:.2f}", f"{r['max_re']:.4f}"]
        # A baseline with no error (a constant scene the reference plane holds exactly) has no fraction.
        cells += [f"{r['max_re'] / baseline['max_re']:.3f}" if baseline["max_re"] > 0 else "n/a" for _ in fraction]
        cells += [f"{r['mean_re']:.4f}"] + [_number(r[k], digits) for k, digits in
                                             (("psnr", 2), ("ssim", 4), ("psnr_mean", 2), ("ssim_mean", 4))]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _parameter_lines(baseline: dict[str, Any] | None, records: list[dict[str, Any]]) -> list[str]:
    """The markdown table of the parameters each record ran with (nothing when none records any)."""
    described = [r for r in ([baseline] if baseline else []) + records if r["parameters"]]
    if not described:
        return []
    return (["", "Parameters, as each file records them (every one chosen from the data unless marked "
             "given; lambda on the weighted problem):", "", "| reconstruction | parameters |", "|---|---|"]
            + [f"| {r['label']} | {r['parameters']} |" for r in described])


def _re_caption(floor: float | None, objects: Sequence[tuple[str, float]]) -> str:
    """What the refocusing-error figure draws besides the scores, in words (only what it draws)."""
    parts = ["Refocusing error against depth; dotted: the planes' focus distances"]
    if floor is not None:
        parts.append(f"dashed: the truth's own noise floor as its render predicted it (max RE {floor:.4f}), the "
                     f"band below {TRUTH_LIMITED_FACTOR:g} x the floor shaded: a score there is limited by the truth")
    else:
        parts.append("the truth records no noise floor (a render with `--lightfield-spp auto` does; "
                     "`focalstack score --truth-floor` measures one)")
    if objects:
        parts.append("green ticks, named along the top: the scene's objects at the depths its render records ("
                     + ", ".join(f"{name} {z * 1e3:.1f} mm" for name, z in objects) + ")")
    return "; ".join(parts) + ":"


def _image_lines(baseline: dict[str, Any] | None, picks: np.ndarray, stack: FocalStack | None,
                 figures: Sequence[tuple[str, str]], out: Path, *, floor: float | None = None,
                 objects: Sequence[tuple[str, float]] = (), gain: float = 1.0) -> list[str]:
    """Report lines that show the figures: RE against depth, the ``Images`` section and the extra ``figures``."""
    lines = ["", _re_caption(floor, objects), "", "![refocusing error against depth](refocus_error.png)", "",
             "## Images", "", "Central view of the truth, " + ("the baseline, " if baseline else "") +
             "and each reconstruction, on the truth's grey scale, and below each reconstruction its absolute "
             f"error against the truth, shown at gain x {gain:g} (chosen for the reconstructions; the colour bars give "
             "the values, larger errors saturate):", "",
             "![central views](views.png)", "",
             "Refocused at " + ", ".join(f"{z * 1e3:.1f} mm" for z in picks) + " (`refocus/`: each image as EXR "
             "and PNG); a wrong light field shows as blur or ghosts where the truth is sharp:", "",
             "![refocused images](refocus.png)", ""]
    if stack is not None:
        lines += ["The measured focal stack, each plane divided by its detection weight:", "",
                  "![focal stack](stack.png)", ""]
    for caption, figure in figures:
        lines += [f"{caption}:", "", f"![{caption}]({os.path.relpath(figure, out)})", ""]
    return lines
