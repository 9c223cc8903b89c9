"""``focalstack depth``: metric depth with a confidence, by a plane sweep over the light field."""

from __future__ import annotations

from pathlib import Path

import click
import numpy as np

from focalstack.camera import check_same_camera
from focalstack.cli.params import DISTANCE, OBJECT_DISTANCE, Count, common_options, output_option
from focalstack.cli.sizes import check_sweep
from focalstack.files import DepthTruth, read_depth_truth, read_lightfield
from focalstack.lightfield import products
from focalstack.lightfield.depth_scores import BADPIX_THRESHOLDS, disparity_scores
from focalstack.output import check_output_folder, file_set, refuse_overwrite, strict_json, write_json
from focalstack.plotting import new_figure, save_figure
from focalstack.progress import progress_bar
from focalstack.provenance import warn_if_different_renders

#: Confidence from which a pixel counts as confident in the scores' ``confident`` subset.
CONFIDENT = 0.5


def plot_depth(result: products.DepthMap, path: str | Path, truth: DepthTruth | None = None,
               scores: dict | None = None) -> Path:
    """Depth [m] and confidence side by side, with colour bars; with ``truth``, the disparity error too."""

    ny, nx = result.depth.shape
    panels = 2 if truth is None else 3
    fig = new_figure(5.0 * panels, 4.0 * ny / nx + 1.0)
    finite = result.sweep_depths[np.isfinite(result.sweep_depths)]
    depth = np.where(np.isfinite(result.depth), result.depth, np.nan)
    shown_panels = [(depth, "depth [m] (blank: at infinity)", "viridis_r", (finite.min(), finite.max())),
                    (result.confidence, "confidence", "gray", (0.0, 1.0))]
    if truth is not None:
        error = np.where(truth.valid, np.abs(result.disparity - truth.disparity), np.nan)
        bad = scores["badpix"][f"{BADPIX_THRESHOLDS[-1]:g}"] if scores else float("nan")
        shown_panels.append((error, f"|disparity error| [px] (blank: no truth)\nBadPix 0.07 = {bad:.3f}",
                             "magma", (0.0, max(0.3, 3 * BADPIX_THRESHOLDS[-1]))))
    for k, (image, title, cmap, limits) in enumerate(shown_panels):
        ax = fig.add_subplot(1, panels, k + 1)
        shown = ax.imshow(image, cmap=cmap, vmin=limits[0], vmax=limits[1], interpolation="nearest")
        ax.set_title(title)
        ax.set_xticks([])
        ax.set_yticks([])
        fig.colorbar(shown, ax=ax, shrink=0.85)
    fig.suptitle(f"plane sweep over {result.sweep_shears.size} depths, {result.window} x {result.window} window")
    return save_figure(fig, path)


@common_options
@click.command()
@click.argument("lightfield", type=click.Path(dir_okay=False))
@output_option("prefix", required=True, type=click.Path(dir_okay=False),
              help="Prefix: writes PREFIX_depth.exr (Z [m], confidence), PREFIX_depth.png (figure) "
                   "and PREFIX_all_in_focus (.png, .exr).")
@click.option("--depths", type=Count(), default=32, show_default=True,
              help="Sweep steps, even in 1/depth across the range.")
@click.option("--near", type=DISTANCE, help="Near end of the sweep [m] (default: the camera's working range).")
@click.option("--far", type=OBJECT_DISTANCE, help="Far end of the sweep [m] (default: the camera's working range).")
@click.option("--window", type=Count(), default=5, show_default=True, help="Odd side of the cost window [pixels].")
@click.option("--truth", type=click.Path(dir_okay=False), metavar="DEPTH.exr",
              help="Ground-truth depth (render's depth.exr, import-hci's LF-depth.exr): score the estimate as the HCI "
                   "benchmark does (disparity MSE x 100, BadPix 0.01/0.03/0.07) into PREFIX_depth_scores.json.")
@click.option("--json", "as_json", is_flag=True,
              help='Print one JSON object instead of text: "depth" (5/50/95 % [m]), "mean_confidence", "noise" and, '
                   'with --truth, "scores" (and "confident": the same over confidence >= 0.5).')
def depth(lightfield: str, prefix: str, depths: int, near: float | None, far: float | None, window: int,
          truth: str | None, as_json: bool) -> None:
    """Estimate the object distance of every pixel of LIGHTFIELD.

    Each view is read at x + b u for a sweep of shears b = F_ref/F - 1; the depth
    is where the views agree best (least variance across views), refined between
    sweep steps and converted to metres with the thin lens 1/F = 1/f - 1/z. The
    confidence compares the cost curve's dip with the noise (near 0 without texture).

    With --truth, the estimate's disparity d = -b du/dx (pixels per view step,
    positive nearer than the reference focus) is scored against the truth's over
    the pixels with a finite true depth: MSE x 100 and BadPix (fraction of pixels
    with |error| > 0.01, 0.03, 0.07 px), printed and written to
    PREFIX_depth_scores.json (strict JSON).
    """

    stem = Path(prefix)
    depth_base, fused_base = f"{stem.name}_depth", f"{stem.name}_all_in_focus"  # each .exr and .png
    scores_name = f"{stem.name}_depth_scores.json"
    names = [f"{base}.{ext}" for base in (depth_base, fused_base) for ext in ("exr", "png")]
    names += [scores_name] if truth else []
    refuse_overwrite([lightfield, truth], [stem.parent / n for n in names])
    check_output_folder(stem.parent)
    lf = read_lightfield(lightfield)
    true = None
    if truth:
        true = read_depth_truth(truth)
        check_same_camera(true.camera, lf.camera, aspects=("grid",),
                          what=f"{truth} is the depth of another camera than {lightfield}, in")
        warn_if_different_renders(lf, true, lightfield, truth)
    check_sweep(lf, depths)
    bar = lambda steps: progress_bar(steps, desc="plane sweep", unit="depth")  # noqa: E731
    result = products.depth_map(lf, depths=depths, near=near, far=far, window=window, progress=bar)
    settings = {"source": lightfield, "depths": result.sweep_depths.tolist(), "window": window,
                "method": "plane sweep, variance across views, cubic-spline view interpolation"}
    fused = products.all_in_focus(lf, method="fusion", depth=result)
    summary = _summary(result, lightfield, truth, true)
    # The files appear together or not at all; an older run's scores do not stay beside a run without --truth.
    with file_set(stem.parent, drop=(scores_name,)) as stage:
        products.write_product(stage / depth_base, np.stack([result.depth, result.confidence], axis=-1),
                               product="depth", lightfield=lf, channels=("Z", "confidence"), png=False, **settings)
        plot_depth(result, stage / f"{depth_base}.png", true, summary.get("scores"))
        products.write_product(stage / fused_base, fused, product="all in focus", lightfield=lf, **settings)
        if true is not None:
            write_json(stage / scores_name, summary)
    written = [stem.parent / n for n in names]
    if as_json:
        click.echo(strict_json(summary))
        return
    q = summary["depth"]
    if q["p50"] is not None:
        click.echo(f"depth 5/50/95 %: {q['p5'] * 1e3:.1f} / {q['p50'] * 1e3:.1f} / {q['p95'] * 1e3:.1f} mm, "
                   f"mean confidence {result.confidence.mean():.3f}")
    if true is not None:
        click.echo(_score_line(f"against {truth}", summary["scores"]))
        click.echo(_score_line(f"confidence >= {CONFIDENT:g}", summary["confident"]))
    click.echo("wrote " + ", ".join(map(str, written)))


def _summary(result: products.DepthMap, lightfield: str, truth: str | None, true: DepthTruth | None) -> dict:
    """What ``--json`` prints and PREFIX_depth_scores.json holds (non-finite numbers become null)."""
    finite = result.depth[np.isfinite(result.depth)]
    q = np.percentile(finite, [5, 50, 95]) if finite.size else [None] * 3
    summary = {"source": lightfield, "depth": dict(zip(("p5", "p50", "p95"), q)),
               "mean_confidence": float(result.confidence.mean()), "noise": result.noise}
    if true is not None:
        summary["truth"] = truth
        summary["disparity"] = ("HCI disparity [px per view step], d = -(F_ref/F - 1) du/dx, positive nearer than "
                                "the reference focus; scored over the pixels whose true depth is finite")
        summary["scores"] = disparity_scores(result.disparity, true.disparity, mask=true.valid)
        summary["confident"] = {"min_confidence": CONFIDENT, **disparity_scores(
            result.disparity, true.disparity, mask=true.valid & (result.confidence >= CONFIDENT))}
        if not summary["scores"]["valid_pixels"]:
            summary["undefined"] = f"{truth} has no pixel with a finite depth: nothing to score"
    return summary


def _score_line(what: str, scores: dict) -> str:
    """One line of HCI scores (``n/a`` where undefined)."""
    fmt = lambda v: "n/a" if v is None or not np.isfinite(v) else f"{v:.4f}"  # noqa: E731
    bad = " / ".join(fmt(v) for v in scores["badpix"].values())
    return (f"disparity {what} ({scores['valid_pixels']} of {scores['pixels']} px): MSE x 100 "
            f"{fmt(scores['mse_x100'])}, BadPix {' / '.join(scores['badpix'])} {bad}")


def scores_markdown(rows: list[tuple[str, str | Path]], *, figure: str | None = None) -> str:
    """A Markdown section of depth scores: one table row per ``(label, PREFIX_depth_scores.json)``.

    The demo appends it to its report (``make demo``); ``figure`` is a depth figure's path
    relative to the report.
    """
    import json

    lines = ["", "## Depth from the light field (HCI benchmark scores)", "",
             "Plane sweep of `focalstack depth` against the ray-traced depth of the central view "
             "(`render`'s depth.exr), on disparity [px per view step] over the pixels with a surface; "
             f"BadPix is the fraction with |error| above the threshold; the confident pixels have confidence "
             f">= {CONFIDENT:g}.", "",
             "| light field | pixels | MSE x 100 | BadPix 0.01 | BadPix 0.03 | BadPix 0.07 | confident pixels | "
             "BadPix 0.07 (confident) |", "|---|---:|---:|---:|---:|---:|---:|---:|"]
    fmt = lambda v: "n/a" if v is None else f"{v:.4f}"  # noqa: E731
    for label, path in rows:
        summary = json.loads(Path(path).read_text(encoding="utf-8"))
        s, c = summary["scores"], summary["confident"]
        bad = " | ".join(fmt(s["badpix"].get(f"{t:g}")) for t in BADPIX_THRESHOLDS)
        lines.append(f"| {label} | {s['valid_pixels']} | {fmt(s['mse_x100'])} | {bad} | {c['valid_pixels']} | "
                     f"{fmt(c['badpix'].get(f'{BADPIX_THRESHOLDS[-1]:g}'))} |")
    if figure:
        lines += ["", f"![Depth, confidence and disparity error of the first row]({figure})"]
    return "\n".join(lines) + "\n"
