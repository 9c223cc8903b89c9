r"""``adaptive``: model no more than the scene needs.

:func:`focalstack.design.sampling.choose_sampling` picks the views per side from the scene's depth
range (largest shift between neighbouring views about one pixel), the samples per pixel
for a Monte Carlo noise target from a pilot light field, and whether the planes may skip
the resampling to the reference grid. The study checks the view choice against fixed
settings on the analytic ``disks`` scene, and on ``room`` and ``disks`` rendered with
Mitsuba at study size:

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

Rendered scenes (``render_scenes``, source ``"render"``): the reference is the ray-traced
stack itself (continuous disc aperture, no angular sampling), and each ``n``-view model
predicts it from the light field rendered at ``n`` views. Both carry Monte Carlo noise, so
every setting is rendered with two seeds ``a``, ``b``: the noise floor of the model error is
:math:`\epsilon_0^2 = (\|P_a - P_b\|^2 + \|S_a - S_b\|^2) / (2 \|S_a\|^2)` (``P = W A_n L_n``),
and the angular-sampling error compared with the target is
:math:`\sqrt{\max(\bar\epsilon^2 - \epsilon_0^2, 0)}`, :math:`\bar\epsilon^2` the mean
squared raw error of the two seeds. The max RE compares the reconstruction from ``S_a``
with the fixed fine setting's rendered light field; cost adds the light-field render time.
"""

from __future__ import annotations

import math
import time
import warnings
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from focalstack import scenes
from focalstack.design.sampling import Sampling, choose_sampling
from focalstack.lightfield.products import luminance
from focalstack.plotting import new_figure, save_figure
from focalstack.recon import solvers
from focalstack.recon.metrics import refocusing_images, sweep_depths
from focalstack.recon.operators import FocalStackOperator
from focalstack.recon.resample import to_reference_grid
from focalstack.render.pipeline import render_scene
from focalstack.studies.problems import Problem, make_problem, problem_point
from focalstack.studies.study import Study, study_scene
from focalstack.studies.summary import config_lines, data_label, data_statement, markdown_table, write_report

NAME = "adaptive"


def configure(quick: bool, **options: Any) -> dict[str, Any]:
    config = {"scenes": [["disks", "analytic"]] if quick else [["disks", "analytic"], ["room", "render"],
                                                                ["disks", "render"]],
              "resolution": 16 if quick else 32, "supersample": 2, "spp": 16,
              "views": [3, 5, 7, 9, 11, 15] if quick else [3, 5, 7, 9, 11, 13, 15, 19],
              "fixed_fine_views": 15, "reference_views": 21 if quick else 27, "max_shear_px": 1.0,
              "accuracy_target": 0.03, "noise_target": 0.01, "report_scenes": ["disks", "room"],
              "render_resolution": 32, "render_spp": 64, "render_views": [3, 5, 7, 9, 11, 15],
              "render_fine_views": {"room": 9, "disks": 15}, "render_seeds": [0, 1]}
    config.update({k: v for k, v in options.items() if v is not None and k in config})
    return config


def auto_views(scene: str, config: dict[str, Any], source: str = "analytic") -> int:
    resolution = config["render_resolution" if source == "render" else "resolution"]
    camera = study_scene(scene, resolution=resolution, views=1).camera
    return choose_sampling(camera, max_shear_px=config["max_shear_px"]).views


def fine_views(scene: str, source: str, config: dict[str, Any]) -> int:
    """The fixed fine setting the automatic choice is compared with."""
    return int(config["render_fine_views"][scene]) if source == "render" else int(config["fixed_fine_views"])


def points(config: dict[str, Any]) -> list[dict[str, Any]]:
    out = []
    for scene, source in config["scenes"]:
        fine, auto = fine_views(scene, source, config), auto_views(scene, config, source)
        if source == "render":
            counts = sorted({*(n for n in config["render_views"] if n <= fine), fine, auto})
            out += [problem_point(scene=scene, source=source, resolution=config["render_resolution"], views=n,
                                  spp=config["render_spp"], fine_views=fine, seeds=list(config["render_seeds"]))
                    for n in counts]
            continue
        counts = sorted({*config["views"], fine, auto})
        out += [problem_point(scene=scene, source=source, resolution=config["resolution"], views=n,
                              supersample=config["supersample"], spp=config["spp"],
                              reference_views=config["reference_views"]) for n in counts]
    return out


def solve_and_score(problem, stack: np.ndarray, reference) -> tuple[float, float, list[str]]:
    """Reconstruct ``stack`` with the problem's operator (``direct``, weight ``1e-6 ||A||^2``).

    Returns the max RE of the refocused reconstruction against ``reference``'s refocused
    truth over ``reference``'s depth sweep, the solve time [s] and the solver warnings.
    """
    op = problem.operator
    start = time.perf_counter()
    with warnings.catch_warnings():  # kept in the row instead of printed
        warnings.simplefilter("ignore", solvers.SolverWarning)
        x, history = solvers.direct(op, stack, lambda_=1e-6 * op.norm_squared())
    seconds = time.perf_counter() - start
    rec = refocusing_images(x, problem.camera, depths=reference.depths, margin=op.margin)
    true = refocusing_images(reference.truth, reference.camera, depths=reference.depths,
                             margin=reference.operator.margin)
    re = np.sqrt(((rec - true) ** 2).sum(axis=(1, 2)) / (true**2).sum(axis=(1, 2)))
    return float(re.max()), seconds, list(history.notes.get("warnings", []))


def cost(problem) -> dict[str, Any]:
    cam, op = problem.camera, problem.operator
    return {"n_open": cam.n_open, "samples": cam.n_open * int(np.prod(op.grid)),
            "shear_per_view_px": float(np.abs(cam.shears).max() * cam.du / cam.pixel_pitch)}


def task(point: dict[str, Any]) -> dict[str, Any]:
    if point["source"] == "render":
        return render_task(point)
    ref = make_problem({**point, "views": point["reference_views"]})
    problem = make_problem(point)
    op = problem.operator
    if op.margin != ref.operator.margin:  # compare on the same grid: both margins follow the same planes
        raise ValueError(f"margins differ: {op.margin} against the reference's {ref.operator.margin}")
    model_error = float(np.linalg.norm(problem.stack - ref.stack) / np.linalg.norm(ref.stack))
    max_re, seconds, notes = solve_and_score(problem, ref.stack, ref)
    return {"model_error": model_error, "max_re": max_re, **cost(problem), "seconds": seconds, "warnings": notes}


@lru_cache(maxsize=4)
def rendered_problem(scene: str, resolution: int, views: int, spp: int, seed: int, re_depths: int) -> Problem:
    """The scene rendered with ``seed`` at study size: its ray-traced stack (on the reference grid) and light field.

    As the ``render`` source of :func:`focalstack.studies.problems.make_problem`, with the seed
    free; ``setup_seconds`` is the light-field render time.
    """

    shown = study_scene(scene, resolution=resolution, views=views,
                        overrides=[f"render.spp={int(spp)}", f"render.seed={int(seed)}"])
    rendered = render_scene(shown, lightfield=True)
    lf, cam = rendered.lightfield, shown.camera
    stack = luminance(to_reference_grid(rendered.stack).data, rendered.stack.channels)
    return Problem(cam, FocalStackOperator(cam, margin=lf.margin), luminance(lf.data, lf.channels), stack,
                   sweep_depths(cam, count=re_depths), rendered.seconds["lightfield"], "rendered")


def render_task(point: dict[str, Any]) -> dict[str, Any]:
    """A rendered setting: model error against the ray-traced stack above its Monte Carlo noise floor."""
    def problem(views: int, seed: int) -> Problem:
        return rendered_problem(point["scene"], point["resolution"], views, point["spp"], seed, point["re_depths"])

    a, b = (problem(point["views"], seed) for seed in point["seeds"])
    predicted = [p.operator.forward(p.truth) for p in (a, b)]
    norm = float(np.linalg.norm(a.stack))
    mean_sq = sum(float(np.linalg.norm(y - p.stack)) ** 2 for y, p in zip(predicted, (a, b))) / 2 / norm**2
    floor_sq = (float(np.linalg.norm(predicted[0] - predicted[1])) ** 2
                + float(np.linalg.norm(a.stack - b.stack)) ** 2) / 2 / norm**2
    max_re, seconds, notes = solve_and_score(a, a.stack, problem(point["fine_views"], point["seeds"][0]))
    return {"model_error": math.sqrt(max(mean_sq - floor_sq, 0.0)), "raw_model_error": math.sqrt(mean_sq),
            "noise_floor": math.sqrt(floor_sq), "max_re": max_re, **cost(a), "seconds": seconds,
            "render_seconds": a.setup_seconds, "warnings": notes}


def report(config: dict[str, Any], rows: list[dict[str, Any]], directory: Path) -> dict[str, Any]:
    data = _data_description(config, rows)
    summary: dict[str, Any] = {"data": data, "choices": _choices(config)}
    md = ["# Scene-adapted sampling\n", config_lines(config), "", f"Data: {data}.\n",
          f"Sizes and sampling: {data_statement(rows)}.\n"]
    md += _choice_lines(summary["choices"])
    for scene, source in config["scenes"]:
        sub = sorted((r for r in rows if r["scene"] == scene and r["source"] == source), key=lambda r: r["views"])
        if not sub:
            continue
        key = scene if source == "analytic" else f"{scene}-render"
        summary[key], lines = _report_scene(config, key, scene, source, sub, directory)
        md += lines
    write_report(directory, NAME, config, rows, summary, "\n".join(md))
    return summary


def _data_description(config: dict[str, Any], rows: list[dict[str, Any]]) -> str:
    """What the data of the analytic and of the rendered scenes are, as one phrase."""
    analytic = [r for r in rows if r["source"] == "analytic"]
    return "; ".join(
        ([f"analytic scenes: {data_label(analytic)} of the {config['reference_views']}-view operator, which the "
          "n-view models miss by their angular sampling only"] if analytic else []) +
        (["rendered scenes: the ray-traced stack, predicted from each n-view rendered light field"]
         if len(analytic) < len(rows) else []))


def _choices(config: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The automatic sampling choice of every report scene, at study size and at its shipped size."""
    choices = {}
    for name in config["report_scenes"]:
        choice = _study_choice(name, config)
        full = scenes.load_scene(name).camera
        at_native = choose_sampling(full, max_shear_px=config["max_shear_px"])
        choices[name] = {"study_grid": choice.to_dict(), "shipped_grid": at_native.to_dict(),
                         "shipped_views": list(full.views)}
    return choices


def _study_choice(name: str, config: dict[str, Any]) -> Sampling:
    """The sampling choice for scene ``name`` at study size (disks scenes: with a pilot for the spp too)."""
    scene = study_scene(name, resolution=config["resolution"], views=1)
    if scene.builder == "disks":
        pilot_problem = make_problem(problem_point(scene=name, resolution=config["resolution"],
                                                   views=auto_views(name, config),
                                                   supersample=config["supersample"]))
        return choose_sampling(pilot_problem.camera, max_shear_px=config["max_shear_px"],
                               pilot=pilot_problem.truth, pilot_margin=pilot_problem.operator.margin,
                               noise_target=config["noise_target"])
    return choose_sampling(scene.camera, max_shear_px=config["max_shear_px"])


def _choice_lines(choices: dict[str, dict[str, Any]]) -> list[str]:
    """The report's table of the automatic choices, study and shipped grid of each scene."""
    md = ["## Automatic choices\n", "| scene | grid | views | shift per view [px] | spp for noise target | "
          "magnification-free | field-edge shift [px] |", "|---|---|---|---|---|---|---|"]
    for name, c in choices.items():
        for label, s in (("study", c["study_grid"]), ("shipped", c["shipped_grid"])):
            md.append(f"| {name} | {label} | {s['views']} | {s['max_shear_px']:.3f} | {s['spp'] or '-'} | "
                      f"{s['magnification_free']} | {s['edge_shift_px']:.2f} |")
    md.append("")
    return md


def _report_scene(config: dict[str, Any], key: str, scene: str, source: str, sub: list[dict[str, Any]],
                  directory: Path) -> tuple[dict[str, Any], list[str]]:
    """Judge one scene's automatic views against its fixed fine setting, draw it; return the verdict and lines."""
    auto, fine_n = auto_views(scene, config, source), fine_views(scene, source, config)
    a = next(r for r in sub if r["views"] == auto)
    fine = next(r for r in sub if r["views"] == fine_n)
    verdict = _verdict(sub, a, fine, auto=auto, target=config["accuracy_target"], source=source)
    _plot_scene(sub, fine, directory / f"adaptive_{key}.png", auto=auto, target=config["accuracy_target"],
                source=source)
    return verdict, _scene_lines(config, key, sub, a, fine, verdict, auto=auto, source=source)


def _verdict(sub: list[dict[str, Any]], a: dict[str, Any], fine: dict[str, Any], *, auto: int, target: float,
             source: str) -> dict[str, Any]:
    """The summary of one scene: errors and costs of the automatic and the fine setting, target met or not."""
    verdict = {"data": data_label(sub), "auto_views": auto, "auto_model_error": a["model_error"],
               "auto_max_re": a["max_re"], "fine_views": fine["views"], "fine_model_error": fine["model_error"],
               "fine_max_re": fine["max_re"], "meets_target": a["model_error"] <= target,
               "cost_ratio_fine_over_auto": fine["samples"] / a["samples"],
               "time_ratio_fine_over_auto": fine["seconds"] / a["seconds"]}
    if source == "render":
        # Below a noise floor above the target the subtraction cannot tell the settings apart.
        verdict |= {"resolved": a["noise_floor"] <= target,
                    "auto_noise_floor": a["noise_floor"], "fine_noise_floor": fine["noise_floor"],
                    "render_time_ratio_fine_over_auto": fine["render_seconds"] / a["render_seconds"]}
    return verdict


def _plot_scene(sub: list[dict[str, Any]], fine: dict[str, Any], path: Path, *, auto: int, target: float,
                source: str) -> None:
    """Write one scene's chart: errors against views per side, and model error against cost."""
    fig = new_figure(10, 4)
    ax1, ax2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    n = [r["views"] for r in sub]
    ax1.plot(n, [r["model_error"] for r in sub], "o-", label="stack model error" +
             (" (above the noise floor)" if source == "render" else ""))
    if source == "render":
        ax1.plot(n, [r["noise_floor"] for r in sub], "^:", label="Monte Carlo noise floor")
    ax1.plot(n, [r["max_re"] for r in sub], "s--", label="max RE of the reconstruction")
    ax1.axhline(target, color="k", ls=":", lw=0.8, label=f"target {target:g}")
    ax1.axvline(auto, color="tab:green", lw=1, label=f"automatic: {auto} views")
    ax1.axvline(fine["views"], color="tab:red", lw=1, ls="--", label=f"fixed fine: {fine['views']} views")
    ax1.set_yscale("log")
    ax1.set_xlabel("views per side")
    ax1.legend(fontsize=7, title=data_label(sub), title_fontsize=7)
    ax2.plot([r["samples"] for r in sub], [max(r["model_error"], 1e-6) for r in sub], "o-")
    for r in sub:
        ax2.annotate(str(r["views"]), (r["samples"], max(r["model_error"], 1e-6)), fontsize=7)
    ax2.set_xscale("log")
    ax2.set_yscale("log")
    ax2.set_xlabel("light-field samples (cost)")
    ax2.set_ylabel("stack model error")
    save_figure(fig, path)


def _reference_sentence(config: dict[str, Any], a: dict[str, Any], fine: dict[str, Any],
                        verdict: dict[str, Any], *, source: str) -> str:
    """The sentence on what one scene's settings are compared against (rendered: with the noise floors)."""
    if source != "render":
        return f"Reference: {config['reference_views']} views per side."
    target = config["accuracy_target"]
    return (f"Reference: the ray-traced stack ({config['render_resolution']} px, {config['render_spp']} spp, "
            f"seeds {config['render_seeds']}); model error above the Monte Carlo noise floor (auto "
            f"{a['noise_floor']:.4f}, fine {fine['noise_floor']:.4f}); light-field render time "
            f"{verdict['render_time_ratio_fine_over_auto']:.1f}x for the fine setting."
            + ("" if verdict["resolved"] else f" The noise floor exceeds the target {target:g}: the verdict "
               "is not resolved at this spp (raise render_spp)."))


def _scene_lines(config: dict[str, Any], key: str, sub: list[dict[str, Any]], a: dict[str, Any],
                 fine: dict[str, Any], verdict: dict[str, Any], *, auto: int, source: str) -> list[str]:
    """One scene's section of the report: chart, data, the verdict in words and the table of settings."""
    target = config["accuracy_target"]
    ref = _reference_sentence(config, a, fine, verdict, source=source)
    return [f"## {key}\n", f"![adaptive](adaptive_{key}.png)\n", f"Data: {verdict['data']}.\n",
            f"Automatic choice: {auto} views per side, model error {a['model_error']:.4f} "
            f"({'meets' if verdict['meets_target'] else 'misses'} the target {target:g}), max RE "
            f"{a['max_re']:.4f}; the fixed fine setting of {fine['views']} views reaches {fine['model_error']:.4f} "
            f"(max RE {fine['max_re']:.4f}) at {verdict['cost_ratio_fine_over_auto']:.1f}x the light-field samples "
            f"and {verdict['time_ratio_fine_over_auto']:.1f}x the reconstruction time. {ref}\n",
            markdown_table(sub, ["views", "n_open", "shear_per_view_px", "model_error",
                                 *(["raw_model_error", "noise_floor", "render_seconds"] if source == "render"
                                   else []), "max_re", "samples", "seconds"],
                           formats={"shear_per_view_px": ".3f", "model_error": ".4f", "max_re": ".4f",
                                    "raw_model_error": ".4f", "noise_floor": ".4f", "render_seconds": ".2f",
                                    "seconds": ".4f"}), ""]


STUDY = Study(NAME, configure, points, task, report)
