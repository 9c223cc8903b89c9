"""A comparison report: reconstructions scored against the ground truth, as markdown and figures.

Every number in the report is computed here from the files given; nothing is
written into the text by hand. Used by ``focalstack compare`` and ``make demo``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .files import FocalStack, LightField, write_json, write_text
from .metrics import UNDEFINED_QUALITY, central_view, crop_to_margin, refocusing_images, score_lightfield
from .plotting import new_figure, save_figure


def _label(lf: LightField, path: Path) -> str:
    """``solver (settings)`` from the reconstruction record, else the file name."""
    record = lf.extra.get("reconstruction")
    if not record:
        return path.stem
    settings = record.get("history", {}).get("settings", {})
    iterations = len(record.get("history", {}).get("time", []))
    detail = f"{iterations} it" if record["solver"] != "direct" else f"lambda {settings.get('lambda', 0):.2g}"
    return f"{record['solver']} ({detail})"


def _seconds(lf: LightField) -> float | None:
    times = lf.extra.get("reconstruction", {}).get("history", {}).get("time")
    return float(times[-1]) if times else None


def _number(value: float | None, digits: int) -> str:
    """A table cell: ``value`` to ``digits`` decimals, ``n/a`` when undefined."""
    return "n/a" if value is None else f"{value:.{digits}f}"


def _grey(image: np.ndarray) -> np.ndarray:
    return image if image.ndim == 2 else image @ np.array([0.2126, 0.7152, 0.0722])


def _plot_re(scores: Sequence[dict], labels: Sequence[str], camera, path: Path) -> None:
    fig = new_figure(7.0, 4.2)
    ax = fig.add_subplot()
    for score, label in zip(scores, labels):
        depths = [p["depth"] * 1e3 for p in score["re"]]
        ax.plot(depths, [p["re"] for p in score["re"]], "o-", ms=3, label=f"{label}: max {score['max_re']:.3f}")
    for i, z in enumerate(camera.focus_distances):
        ax.axvline(z * 1e3, color="grey", lw=0.8, ls=":", label="plane focus distances" if i == 0 else None)
    ax.set_xlabel("refocus object distance [mm]")
    ax.set_ylabel(r"refocusing error $\|F_p L - F_p L_{true}\| / \|F_p L_{true}\|$")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save_figure(fig, path)


def _image_grid(rows: Sequence[tuple[str, Sequence[np.ndarray]]], columns: Sequence[str], path: Path, *,
                white: float) -> None:
    """Rows of images with shared linear grey scale ``[0, white]``; the last column may be an error map."""
    fig = new_figure(2.3 * len(columns), 2.4 * len(rows))
    axes = np.atleast_2d(fig.subplots(len(rows), len(columns), squeeze=False))
    for r, (name, images) in enumerate(rows):
        for c, image in enumerate(images):
            ax = axes[r, c]
            ax.imshow(_grey(image), cmap="gray", vmin=0, vmax=white, interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(columns[c], fontsize=9)
            if c == 0:
                ax.set_ylabel(name, fontsize=9)
    save_figure(fig, path)


def compare(reconstructions: Sequence[tuple[Path, LightField]], truth: LightField, out: str | os.PathLike, *,
            stack: FocalStack | None = None, figures: Sequence[tuple[str, str]] = (),
            title: str = "Reconstruction report") -> Path:
    """Score each reconstruction against ``truth`` and write ``out/report.md`` with its figures.

    Writes ``scores.json`` (the numbers of :func:`focalstack.recon.metrics.score_lightfield`
    per reconstruction), ``refocus_error.png`` (RE against depth), ``views.png``
    (central views and their errors), ``refocus.png`` (refocused images at the
    near end, middle and far end of the sweep) and, given the stack, ``stack.png``
    (each plane divided by its weight). ``figures`` adds ``(caption, path)`` images.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    camera = truth.camera
    labels = [_label(lf, path) for path, lf in reconstructions]
    scores = [score_lightfield(lf, truth) for _, lf in reconstructions]
    _plot_re(scores, labels, camera, out / "refocus_error.png")

    cq, cp = central_view(camera)
    true_view = truth.interior()[cq, cp]
    white = float(np.percentile(_grey(true_view), 99.5)) or 1.0
    view_rows = [("truth", [true_view, np.zeros_like(true_view)])]
    view_rows += [(label, [lf.interior()[cq, cp], np.abs(lf.interior()[cq, cp] - true_view)])
                  for label, (_, lf) in zip(labels, reconstructions)]
    _image_grid(view_rows, ["central view", "|error|"], out / "views.png", white=white)

    depths = np.asarray(scores[0]["sweep"]["depths"]) if scores else np.array([])
    picks = depths[[0, len(depths) // 2, -1]] if depths.size >= 3 else depths
    margin = min([truth.margin] + [lf.margin for _, lf in reconstructions])
    refocus_rows = [(name, list(refocusing_images(crop_to_margin(lf.data, lf.margin, margin), camera, depths=picks,
                                                  margin=margin)))
                    for name, lf in [("truth", truth)] + [(label, lf) for label, (_, lf) in
                                                          zip(labels, reconstructions)]]
    _image_grid(refocus_rows, [f"refocused at {z * 1e3:.0f} mm" for z in picks], out / "refocus.png",
                white=white)

    if stack is not None:
        planes = [stack.data[i] / w for i, w in enumerate(stack.camera.weights)]
        _image_grid([("S_i / w_i", planes)], [f"plane {i + 1}: {z * 1e3:.0f} mm" for i, z in
                                               enumerate(stack.camera.focus_distances)], out / "stack.png",
                    white=float(np.percentile(_grey(planes[-1]), 99.5)) or 1.0)

    records = [{"file": str(path), "label": label, "seconds": _seconds(lf),
                **{k: v for k, v in score.items() if k not in ("sweep", "quality")}}
               for (path, lf), label, score in zip(reconstructions, labels, scores)]
    write_json(out / "scores.json", {"truth": truth.provenance, "reconstructions": records})

    lines = [f"# {title}", "", "## Camera", "", "```", camera.describe(), "```", ""]
    if truth.provenance:
        made = truth.provenance
        lines += [f"Ground truth: scene `{made.get('scene', '?')}`, {made.get('spp', '?')} spp, seed "
                  f"{made.get('seed', '?')}, variant `{made.get('variant', '?')}`, light-field margin "
                  f"{truth.margin} px.", ""]
    lines += ["## Scores", "",
              "Refocusing error (RE) over the sweep of "
              f"{len(depths)} object depths from {depths[0] * 1e3:.0f} mm to {depths[-1] * 1e3:.0f} mm; "
              "PSNR and SSIM of the central view and the mean over all open views.", "",
              "| reconstruction | time [s] | max RE | mean RE | PSNR [dB] | SSIM | mean PSNR [dB] | mean SSIM |",
              "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in records:
        seconds = "" if r["seconds"] is None else f"{r['seconds']:.2f}"
        quality = [_number(r[k], digits) for k, digits in (("psnr", 2), ("ssim", 4), ("psnr_mean", 2),
                                                               ("ssim_mean", 4))]
        lines.append(f"| {r['label']} | {seconds} | {r['max_re']:.4f} | {r['mean_re']:.4f} | {' | '.join(quality)} |")
    if any("undefined" in r for r in records):
        lines += ["", f"n/a: {UNDEFINED_QUALITY}; the refocusing error is defined."]
    if records:
        best = min(records, key=lambda r: r["max_re"])
        lines += ["", f"Lowest maximum refocusing error: **{best['label']}** ({best['max_re']:.4f})."]
    lines += ["", "![refocusing error against depth](refocus_error.png)", "",
              "## Images", "", "Central view and its absolute error (same grey scale as the truth):", "",
              "![central views](views.png)", "", "Refocused images across the working range:", "",
              "![refocused images](refocus.png)", ""]
    if stack is not None:
        lines += ["The measured focal stack, each plane divided by its detection weight:", "",
                  "![focal stack](stack.png)", ""]
    for caption, figure in figures:
        lines += [f"{caption}:", "", f"![{caption}]({os.path.relpath(figure, out)})", ""]
    text = "\n".join(lines)
    return write_text(out / "report.md", text)
