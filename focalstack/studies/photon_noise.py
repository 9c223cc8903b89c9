r"""``noise``: refocusing error against the photon budget, for 1 to 3 graphene layers and every solver.

More layers make each transparent plane absorb more, :math:`a = 1 - (1 - 0.023)^k`:
the front planes collect more signal and pass less on. For each photon budget ``P``
(:mod:`focalstack.noise`; the opaque plane collects about ``P`` electrons per unit radiance)
detector noise is added to the stack the camera delivers and recorded in it, and each
solver reconstructs it through the library's pipeline
(:func:`focalstack.studies.problems.solve`) with its parameters chosen from the data: the
noise weighting reads the recorded detector model, ``direct`` and ``layers`` take the
discrepancy-principle weight, ``fista`` and ``cg`` stop when the residual reaches the noise,
``gd`` runs its 25 steps and ``prior`` learns its layer weights. The trivial baseline
(every view ``S_ref / w_ref`` of the same noisy stack) is a row of every setting. Data:
the analytic disks (model-consistent stack) and the disks rendered with each layer count
(ray-traced stack, Monte Carlo noise under the detector noise).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from focalstack.plotting import mark_truth_floor, new_figure, save_figure
from focalstack.recon.metrics import TRUTH_LIMITED_FACTOR
from focalstack.recon.reconstruct import trivial_lightfield
from focalstack.recon.resample import to_reference_grid
from focalstack.studies.problems import make_problem, noisy_focal_stack, problem_point, solve
from focalstack.studies.renders import predicted_noise_floor
from focalstack.studies.study import Study, study_scene
from focalstack.studies.summary import (
    config_lines,
    data_label,
    markdown_table,
    truth_limited,
    truth_limited_sentence,
    write_report,
)

NAME = "noise"
SOLVERS = ("trivial", "prior", "direct", "layers", "fista", "gd", "cg")


def configure(quick: bool, **options: Any) -> dict[str, Any]:
    config = {"scenes": [["disks", "analytic"], ["disks", "render"]], "resolution": 20 if quick else 24, "views": 7,
              "supersample": 2 if quick else 3, "spp": 16,
              "photons": [1e2, 1e4, 1e6] if quick else [1e2, 1e3, 1e4, 1e5, 1e6],
              "layers": [1, 2, 3], "solvers": list(SOLVERS) if quick else [*SOLVERS, "tv"], "seed": 0}
    config.update({k: v for k, v in options.items() if v is not None and k in config})
    return config


def points(config: dict[str, Any]) -> list[dict[str, Any]]:
    common = {k: config[k] for k in ("resolution", "views", "supersample", "spp")}
    return [problem_point(scene=scene, source=source, layers=k, photons=p, solver=s, seed=config["seed"], **common)
            for scene, source in config["scenes"] for k in config["layers"] for p in config["photons"]
            for s in config["solvers"]]


def task(point: dict[str, Any]) -> dict[str, Any]:
    problem = make_problem(point)
    stack = noisy_focal_stack(problem, point["photons"], seed=point["seed"])
    noisy = np.asarray(to_reference_grid(stack).data, dtype=np.float64)
    out = {"stack_snr": float(np.linalg.norm(problem.stack) / np.linalg.norm(noisy - problem.stack)),
           "front_absorption": float(problem.camera.absorptions[0]),
           "last_plane_weight": float(problem.camera.weights[-1])}
    if point["solver"] == "trivial":
        start = time.perf_counter()
        x = trivial_lightfield(stack, margin=problem.operator.margin).data
        return {**out, "max_re": problem.max_re(x), "weight": None, "stopped_at": None, "residual_over_delta": None,
                "seconds": time.perf_counter() - start, "warnings": []}
    fit = solve(problem, point["solver"], stack=stack)
    history, prob = fit["history"], fit["problem"]
    lam = history.settings.get("lambda")
    return {**out, "max_re": fit["max_re"],
            "weight": None if lam is None else lam / prob.operator.norm_squared(),
            "stopped_at": history.iterations, "residual_over_delta": history.residual[-1] / prob.noise_norm,
            "seconds": fit["seconds"], "warnings": list(history.notes.get("warnings", []))}


def best_layers(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per solver and photon budget the layer count with the lowest error; overall, the lowest geometric mean."""
    out: dict[str, Any] = {"per_budget": {}, "overall": {}}
    for s in dict.fromkeys(r["solver"] for r in rows):
        sub = [r for r in rows if r["solver"] == s]
        per = {}
        for p in sorted({r["photons"] for r in sub}):
            at = [r for r in sub if r["photons"] == p]
            per[f"{p:g}"] = min(at, key=lambda r: r["max_re"])["layers"]
        out["per_budget"][s] = per
        means = {k: float(np.exp(np.mean([np.log(r["max_re"]) for r in sub if r["layers"] == k])))
                 for k in sorted({r["layers"] for r in sub})}
        out["overall"][s] = {"layers": min(means, key=means.get), "geometric_mean_max_re": means}
    return out


def _data_and_floor(config: dict[str, Any], scene: str, source: str) -> tuple[str, float | None]:
    """What a group's data are (synthesised or ray traced, sizes, spp) and its truth's noise floor (max RE).

    A rendered truth's floor is predicted from two pilot renders
    (:func:`focalstack.studies.renders.predicted_noise_floor`) of the scene with one
    graphene layer: its light field does not depend on the planes' absorption.
    """
    size = f"{config['resolution']} x {config['resolution']} px, {config['views']} x {config['views']} views"
    if source == "analytic":
        return (f"Data: synthesised: the closed-form light field of `{scene}` ({size}, supersampled "
                f"{config['supersample']}x) and its stack W A L; the truth is exact (no noise floor).", None)

    floor = predicted_noise_floor(study_scene(scene, resolution=config["resolution"], views=config["views"]),
                                  config["spp"])
    return (f"Data: ray traced (Mitsuba 3): `{scene}`, {size}, stack and light field of each layer count at "
            f"{config['spp']} spp; truth noise floor max RE {floor['max_re']:.4f} ({floor['method']}).",
            floor["max_re"])


def report(config: dict[str, Any], rows: list[dict[str, Any]], directory: Path) -> dict[str, Any]:
    groups = list(dict.fromkeys((r["scene"], r["source"]) for r in rows))
    solvers_run = [s for s in config["solvers"] if any(r["solver"] == s for r in rows)]
    summary: dict[str, Any] = {"data": data_label(rows)}
    md = ["# Refocusing error against photon budget and graphene layers\n", config_lines(config), "",
          "Every solver with its parameters chosen from the data (`residual_over_delta`: final residual over the "
          "expected noise norm of the weighted problem; `stopped_at`: iterations run; `weight`: Tikhonov weight "
          "relative to ||A||^2). `trivial`: every view S_ref / w_ref of the same noisy stack.\n"]
    fig = new_figure(3.2 * len(solvers_run), 3.2 * len(groups))
    styles = {1: "o-", 2: "s--", 3: "^:"}
    for g, (scene, source) in enumerate(groups):
        name = f"{scene}-{source}"
        group = [r for r in rows if (r["scene"], r["source"]) == (scene, source)]
        data = data_label(group)
        described, floor = _data_and_floor(config, scene, source)
        for j, s in enumerate(solvers_run):
            ax = fig.add_subplot(len(groups), len(solvers_run), g * len(solvers_run) + j + 1)
            plotted = []
            for k in config["layers"]:
                sub = sorted((r for r in group if r["solver"] == s and r["layers"] == k), key=lambda r: r["photons"])
                ax.plot([r["photons"] for r in sub], [r["max_re"] for r in sub], styles.get(k, "x-"),
                        label=f"{k} layer{'s' if k > 1 else ''}")
                plotted += [r["max_re"] for r in sub]
            if any(value > 0 for value in plotted):  # a log axis needs a positive value
                ax.set_xscale("log")
                ax.set_yscale("log")
                mark_truth_floor(ax, floor, limited_factor=TRUTH_LIMITED_FACTOR)
            else:
                ax.text(0.5, 0.5, "no points", transform=ax.transAxes, ha="center", va="center", fontsize=8)
            ax.set_title(f"{s}: {scene} ({source})", fontsize=8)
            ax.set_xlabel("photon budget P", fontsize=7)
            if j == 0:
                ax.set_ylabel("maximum refocusing error", fontsize=7)
                ax.legend(fontsize=6, title=data, title_fontsize=6)
        best = best_layers(group)
        trivial = {(r["layers"], r["photons"]): r["max_re"] for r in group if r["solver"] == "trivial"}
        beaten = {s: sum(r["max_re"] < trivial.get((r["layers"], r["photons"]), np.inf) for r in group
                         if r["solver"] == s)
                  for s in solvers_run if s != "trivial"}
        settings = len({(r["layers"], r["photons"]) for r in group})
        summary[name] = {"data": data, "data_statement": described, "floor_max_re": floor, "best_layers": best,
                         "beats_trivial": beaten, "settings": settings}
        md += [f"## {scene} ({source})\n", f"{described} Stack: {data}.\n",
               "| solver | best overall | geometric-mean max RE for 1 / 2 / 3 layers | best per budget | "
               "settings where it beats the trivial baseline |", "|---|---|---|---|---|"]
        for s, b in best["overall"].items():
            means = " / ".join(f"{v:.4f}" for v in b["geometric_mean_max_re"].values())
            per = ", ".join(f"P={p}: {k}" for p, k in best["per_budget"][s].items())
            md.append(f"| {s} | {b['layers']} | {means} | {per} | "
                      f"{'-' if s == 'trivial' else f'{beaten[s]} of {settings}'} |")
        md += ["", truth_limited_sentence(floor), "",
               markdown_table(truth_limited(group, floor), ["solver", "layers", "photons", "max_re", "weight", "stopped_at",
                                          "residual_over_delta", "stack_snr", "truth_limited", "seconds"],
                                  formats={"max_re": ".4f", "weight": ".3g", "residual_over_delta": ".3f",
                                           "stack_snr": ".3g", "seconds": ".3f", "photons": "g"}), ""]
    save_figure(fig, directory / "noise.png")
    md.insert(3, "![noise](noise.png)\n")
    write_report(directory, NAME, config, rows, summary, "\n".join(md))
    return summary


STUDY = Study(NAME, configure, points, task, report)
