r"""``noise``: refocusing error against the photon budget, for 1 to 3 graphene layers and every solver.

More layers make each transparent plane absorb more, :math:`a = 1 - (1 - 0.023)^k`:
the front planes collect more signal and pass less on. For each photon budget ``P``
(:mod:`focalstack.recon.noise`; the opaque plane collects about ``P`` electrons per unit radiance)
each solver runs with its regularisation chosen by the discrepancy principle
:math:`\|Ax - y\| = \delta` (:func:`focalstack.recon.studies.common.auto_regularised`: Tikhonov
weight for ``direct``, TV weight for ``tv``, early stopping for ``cg`` and ``gd``),
where :math:`\delta^2` is the expected noise energy estimated from the data.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..plotting import new_figure, save_figure
from .common import (Study, auto_regularised, config_lines, data_label, make_problem, markdown_table,
                     noisy_stack, problem_point, write_report)

NAME = "noise"
SOLVERS = ("direct", "cg", "gd", "tv")


def configure(quick: bool, **options: Any) -> dict[str, Any]:
    config = {"scenes": [["disks", "analytic"]], "resolution": 20 if quick else 24, "views": 7,
              "supersample": 2 if quick else 3, "spp": 16,
              "photons": [1e2, 1e4, 1e6] if quick else [1e2, 1e3, 1e4, 1e5, 1e6],
              "layers": [1, 2, 3], "solvers": list(SOLVERS), "seed": 0, "tv_iterations": 30 if quick else 40}
    config.update({k: v for k, v in options.items() if v is not None and k in config})
    return config


def points(config: dict[str, Any]) -> list[dict[str, Any]]:
    common = {k: config[k] for k in ("resolution", "views", "supersample", "spp")}
    return [problem_point(scene=scene, source=source, layers=k, photons=p, solver=s, seed=config["seed"],
                          tv_iterations=config["tv_iterations"], **common)
            for scene, source in config["scenes"] for k in config["layers"] for p in config["photons"]
            for s in config["solvers"]]


def task(point: dict[str, Any]) -> dict[str, Any]:
    problem = make_problem(point)
    data, delta = noisy_stack(problem, point["photons"], seed=point["seed"])
    fit = auto_regularised(point["solver"], problem.operator, data, delta, tv_iterations=point["tv_iterations"])
    snr = float(np.linalg.norm(problem.stack) / np.linalg.norm(data - problem.stack))
    return {"max_re": problem.max_re(fit["x"]), "weight": fit["weight"], "stopped_at": fit["iterations"],
            "residual_over_delta": fit["residual"] / delta, "stack_snr": snr, "seconds": fit["seconds"],
            "front_absorption": float(problem.camera.absorptions[0]),
            "last_plane_weight": float(problem.camera.weights[-1])}


def best_layers(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per solver and photon budget the layer count with the lowest error; overall, the lowest geometric mean."""
    out: dict[str, Any] = {"per_budget": {}, "overall": {}}
    for s in sorted({r["solver"] for r in rows}):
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


def report(config: dict[str, Any], rows: list[dict[str, Any]], directory: Path) -> dict[str, Any]:
    solvers_run = [s for s in config["solvers"] if any(r["solver"] == s for r in rows)]
    data = data_label(rows)
    fig = new_figure(4 * len(solvers_run), 4)
    styles = {1: "o-", 2: "s--", 3: "^:"}
    for j, s in enumerate(solvers_run):
        ax = fig.add_subplot(1, len(solvers_run), j + 1)
        for k in config["layers"]:
            sub = sorted((r for r in rows if r["solver"] == s and r["layers"] == k), key=lambda r: r["photons"])
            ax.plot([r["photons"] for r in sub], [r["max_re"] for r in sub], styles.get(k, "x-"),
                    label=f"{k} layer{'s' if k > 1 else ''}")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(s)
        ax.set_xlabel("photon budget P")
        if j == 0:
            ax.set_ylabel("maximum refocusing error")
        ax.legend(fontsize=8, title=data if j == 0 else None, title_fontsize=7)
    save_figure(fig, directory / "noise.png")
    best = best_layers(rows)
    summary = {"data": data, "best_layers": best}
    md = ["# Refocusing error against photon budget and graphene layers\n", config_lines(config), "",
          f"Data: {data}.\n",
          "Regularisation chosen automatically by the discrepancy principle (`residual_over_delta` near 1 "
          "when it was met; early stopping reports `stopped_at`).\n", "![noise](noise.png)\n", "## Best layer count\n",
          "| solver | best overall | geometric-mean max RE for 1 / 2 / 3 layers | best per budget |",
          "|---|---|---|---|"]
    for s, b in best["overall"].items():
        means = " / ".join(f"{v:.4f}" for v in b["geometric_mean_max_re"].values())
        per = ", ".join(f"P={p}: {k}" for p, k in best["per_budget"][s].items())
        md.append(f"| {s} | {b['layers']} | {means} | {per} |")
    md += ["", markdown_table(rows, ["solver", "layers", "photons", "max_re", "weight", "stopped_at",
                                     "residual_over_delta", "stack_snr", "seconds"],
                              formats={"max_re": ".4f", "weight": ".3g", "residual_over_delta": ".3f",
                                       "stack_snr": ".3g", "seconds": ".3f", "photons": "g"})]
    write_report(directory, NAME, config, rows, summary, "\n".join(md))
    return summary


STUDY = Study(NAME, configure, points, task, report)
