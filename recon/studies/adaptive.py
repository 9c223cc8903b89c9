r"""``adaptive``: model no more than the scene needs.

:func:`recon.adaptive.choose_sampling` picks the views per side from the scene's depth
range (largest shift between neighbouring views about one pixel), the samples per pixel
for a Monte Carlo noise target from a pilot light field, and whether the planes may skip
the resampling to the reference grid. The study checks the view choice against fixed
settings on the analytic ``disks`` scene:

* reference: the stack of a light field with ``reference_views`` per side (fine cells
  approach the continuous disc aperture), :math:`S_{ref} = W A_{ref} L_{ref}`: data
  consistent with the reference operator (no ray-tracing model error), which the
  ``n``-view models miss by their angular sampling only;
* for each view count ``n`` (the automatic one among them): the model error
  :math:`\|W A_n L_n - S_{ref}\| / \|S_{ref}\|` of the stack predicted from the ``n``-view
  light field, and the maximum refocusing error of a reconstruction from
  :math:`S_{ref}` (``direct``, weight ``1e-6 ||A||^2``), refocused images compared with
  the reference light field's over the depth sweep;
* cost: light-field samples (``n_open`` x pixels, what a render traces per spp and what a
  reconstruction solves for) and the reconstruction time.
"""

from __future__ import annotations

import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from .. import solvers
from ..adaptive import choose_sampling
from ..metrics import refocusing_images
from ..plotting import new_figure, save_figure
from .common import (Study, config_lines, data_label, make_problem, markdown_table, problem_point, study_scene,
                     write_report)

NAME = "adaptive"


def configure(quick: bool, **options: Any) -> dict[str, Any]:
    config = {"scenes": [["disks", "analytic"]], "resolution": 16 if quick else 32, "supersample": 2, "spp": 16,
              "views": [3, 5, 7, 9, 11, 15] if quick else [3, 5, 7, 9, 11, 13, 15, 19],
              "fixed_fine_views": 15, "reference_views": 21 if quick else 27, "max_shear_px": 1.0,
              "accuracy_target": 0.03, "noise_target": 0.01, "report_scenes": ["disks", "room"]}
    config.update({k: v for k, v in options.items() if v is not None and k in config})
    return config


def auto_views(scene: str, config: dict[str, Any]) -> int:
    camera = study_scene(scene, resolution=config["resolution"], views=1).camera
    return choose_sampling(camera, max_shear_px=config["max_shear_px"]).views


def points(config: dict[str, Any]) -> list[dict[str, Any]]:
    out = []
    for scene, source in config["scenes"]:
        counts = sorted({*config["views"], config["fixed_fine_views"], auto_views(scene, config)})
        out += [problem_point(scene=scene, source=source, resolution=config["resolution"], views=n,
                              supersample=config["supersample"], spp=config["spp"],
                              reference_views=config["reference_views"]) for n in counts]
    return out


def task(point: dict[str, Any]) -> dict[str, Any]:
    ref = make_problem({**point, "views": point["reference_views"]})
    problem = make_problem(point)
    op = problem.operator
    if op.margin != ref.operator.margin:  # compare on the same grid: both margins follow the same planes
        raise ValueError(f"margins differ: {op.margin} against the reference's {ref.operator.margin}")
    model_error = float(np.linalg.norm(problem.stack - ref.stack) / np.linalg.norm(ref.stack))
    start = time.perf_counter()
    with warnings.catch_warnings():  # kept in the row instead of printed
        warnings.simplefilter("ignore", solvers.SolverWarning)
        x, history = solvers.direct(op, ref.stack, lambda_=1e-6 * solvers.norm_squared(op))
    seconds = time.perf_counter() - start
    rec = refocusing_images(x, problem.camera, depths=ref.depths, margin=op.margin)
    true = refocusing_images(ref.truth, ref.camera, depths=ref.depths, margin=op.margin)
    re = np.sqrt(((rec - true) ** 2).sum(axis=(1, 2)) / (true**2).sum(axis=(1, 2)))
    cam = problem.camera
    return {"model_error": model_error, "max_re": float(re.max()), "n_open": cam.n_open,
            "samples": cam.n_open * int(np.prod(op.grid)), "seconds": seconds,
            "shear_per_view_px": float(np.abs(cam.shears).max() * cam.du / cam.pixel_pitch),
            "warnings": list(history.notes.get("warnings", []))}


def report(config: dict[str, Any], rows: list[dict[str, Any]], directory: Path) -> dict[str, Any]:
    data = (f"reference stack: {data_label(rows)} of the {config['reference_views']}-view operator; the n-view "
            "models differ from it by their angular sampling only")
    summary: dict[str, Any] = {"data": data, "choices": {}}
    md = ["# Scene-adapted sampling\n", config_lines(config), "", f"Data: {data}.\n"]
    for name in config["report_scenes"]:
        scene = study_scene(name, resolution=config["resolution"], views=1)
        if scene.builder == "disks":
            pilot_problem = make_problem(problem_point(scene=name, resolution=config["resolution"],
                                                       views=auto_views(name, config),
                                                       supersample=config["supersample"]))
            choice = choose_sampling(pilot_problem.camera, max_shear_px=config["max_shear_px"],
                                     pilot=pilot_problem.truth, pilot_margin=pilot_problem.operator.margin,
                                     noise_target=config["noise_target"])
        else:
            choice = choose_sampling(scene.camera, max_shear_px=config["max_shear_px"])
        import scenes

        full = scenes.load_scene(name).camera
        at_native = choose_sampling(full, max_shear_px=config["max_shear_px"])
        summary["choices"][name] = {"study_grid": choice.to_dict(), "shipped_grid": at_native.to_dict(),
                                    "shipped_views": list(full.views)}
    md += ["## Automatic choices\n", "| scene | grid | views | shift per view [px] | spp for noise target | "
           "magnification-free | field-edge shift [px] |", "|---|---|---|---|---|---|---|"]
    for name, c in summary["choices"].items():
        for label, s in (("study", c["study_grid"]), ("shipped", c["shipped_grid"])):
            md.append(f"| {name} | {label} | {s['views']} | {s['max_shear_px']:.3f} | {s['spp'] or '-'} | "
                      f"{s['magnification_free']} | {s['edge_shift_px']:.2f} |")
    md.append("")
    for scene, _ in config["scenes"]:
        sub = sorted((r for r in rows if r["scene"] == scene), key=lambda r: r["views"])
        if not sub:
            continue
        auto = auto_views(scene, config)
        a = next(r for r in sub if r["views"] == auto)
        fine = next(r for r in sub if r["views"] == config["fixed_fine_views"])
        target = config["accuracy_target"]
        verdict = {"auto_views": auto, "auto_model_error": a["model_error"], "auto_max_re": a["max_re"],
                   "fine_views": fine["views"], "fine_model_error": fine["model_error"], "fine_max_re": fine["max_re"],
                   "meets_target": a["model_error"] <= target, "cost_ratio_fine_over_auto": fine["samples"] / a["samples"],
                   "time_ratio_fine_over_auto": fine["seconds"] / a["seconds"]}
        summary[scene] = verdict
        fig = new_figure(10, 4)
        ax1, ax2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
        n = [r["views"] for r in sub]
        ax1.plot(n, [r["model_error"] for r in sub], "o-", label="stack model error")
        ax1.plot(n, [r["max_re"] for r in sub], "s--", label="max RE of the reconstruction")
        ax1.axhline(target, color="k", ls=":", lw=0.8, label=f"target {target:g}")
        ax1.axvline(auto, color="tab:green", lw=1, label=f"automatic: {auto} views")
        ax1.axvline(fine["views"], color="tab:red", lw=1, ls="--", label=f"fixed fine: {fine['views']} views")
        ax1.set_yscale("log")
        ax1.set_xlabel("views per side")
        ax1.legend(fontsize=7, title=data_label(sub), title_fontsize=7)
        ax2.plot([r["samples"] for r in sub], [r["model_error"] for r in sub], "o-")
        for r in sub:
            ax2.annotate(str(r["views"]), (r["samples"], r["model_error"]), fontsize=7)
        ax2.set_xscale("log")
        ax2.set_yscale("log")
        ax2.set_xlabel("light-field samples (cost)")
        ax2.set_ylabel("stack model error")
        save_figure(fig, directory / f"adaptive_{scene}.png")
        md += [f"## {scene}\n", f"![adaptive](adaptive_{scene}.png)\n",
               f"Automatic choice: {auto} views per side, model error {a['model_error']:.4f} "
               f"({'meets' if verdict['meets_target'] else 'misses'} the target {target:g}), max RE "
               f"{a['max_re']:.4f}; the fixed fine setting of {fine['views']} views reaches {fine['model_error']:.4f} "
               f"(max RE {fine['max_re']:.4f}) at {verdict['cost_ratio_fine_over_auto']:.1f}x the light-field samples "
               f"and {verdict['time_ratio_fine_over_auto']:.1f}x the reconstruction time. Reference: "
               f"{config['reference_views']} views per side.\n",
               markdown_table(sub, ["views", "n_open", "shear_per_view_px", "model_error", "max_re", "samples",
                                    "seconds"],
                              formats={"shear_per_view_px": ".3f", "model_error": ".4f", "max_re": ".4f",
                                       "seconds": ".4f"}), ""]
    write_report(directory, NAME, config, rows, summary, "\n".join(md))
    return summary


STUDY = Study(NAME, configure, points, task, report)
