"""``speed-accuracy``: reconstruction time against maximum refocusing error, for every solver.

Each point is one solver with one iteration count or regularisation weight on one scene.
Weights are relative to :math:`\\|A\\|^2` (Tikhonov) or to :math:`\\max A^T y` (TV), so the
grid means the same on every scene. Analytic scenes are solved from model-consistent
data (the stack synthesised by the operator the solvers invert: no model error);
rendered scenes from the ray-traced stack of the same render (model error included),
as each report says. Two times are measured: ``seconds`` with the
operator's per-camera precomputation (kernels, power iteration, the direct solver's
factorisation) included, and ``seconds_warm`` for a second solve that reuses it. The
Pareto front (no other point both faster and more accurate) is drawn over the warm
times, with the original study's 25-iteration gradient descent marked.
"""

from __future__ import annotations

import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from .. import solvers
from ..operators import FocalStackOperator
from ..plotting import new_figure, save_figure
from .common import (Study, config_lines, data_label, make_problem, markdown_table, pareto_front, problem_point,
                     write_report)

NAME = "speed-accuracy"
COLOURS = {"direct": "tab:blue", "cg": "tab:orange", "gd": "tab:green", "tv": "tab:red"}


def configure(quick: bool, **options: Any) -> dict[str, Any]:
    config = {
        "scenes": [["disks", "analytic"]] if quick else [["disks", "analytic"], ["room", "render"]],
        "resolution": 24 if quick else 32, "views": 7, "supersample": 2 if quick else 3, "spp": 16,
        "direct_lambdas": [0.0, 1e-6, 1e-4, 1e-2] if quick else [0.0, 1e-8, 1e-6, 1e-4, 1e-3, 1e-2],
        "cg_iterations": [3, 10, 30] if quick else [2, 5, 10, 25, 50, 100],
        "cg_lambdas": [0.0] if quick else [0.0, 1e-4],
        "gd_iterations": [5, 25, 100] if quick else [5, 10, 25, 50, 100, 200],
        "tv_iterations": [20, 60] if quick else [25, 50, 100, 200],
        "tv_weights": [1e-4] if quick else [1e-5, 1e-4, 1e-3],
    }
    config.update({k: v for k, v in options.items() if v is not None and k in config})
    return config


def points(config: dict[str, Any]) -> list[dict[str, Any]]:
    common = {k: config[k] for k in ("resolution", "views", "supersample", "spp")}
    out = []
    for scene, source in config["scenes"]:
        base = problem_point(scene=scene, source=source, **common)
        out += [{**base, "solver": "direct", "iterations": 1, "weight": lam} for lam in config["direct_lambdas"]]
        out += [{**base, "solver": "cg", "iterations": k, "weight": lam}
                for lam in config["cg_lambdas"] for k in config["cg_iterations"]]
        out += [{**base, "solver": "gd", "iterations": k, "weight": 0.0} for k in config["gd_iterations"]]
        out += [{**base, "solver": "tv", "iterations": k, "weight": mu}
                for mu in config["tv_weights"] for k in config["tv_iterations"]]
    return out


def _solve(operator: FocalStackOperator, data: np.ndarray, point: dict[str, Any]) -> tuple[np.ndarray, list[str]]:
    """The point's solve and the solver's warnings (kept in the row, not printed)."""
    name, k, weight = point["solver"], point["iterations"], point["weight"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", solvers.SolverWarning)
        if name == "direct":
            x, history = solvers.direct(operator, data, lambda_=weight * solvers.norm_squared(operator))
        elif name == "cg":
            x, history = solvers.cg(operator, data, iterations=k, tol=0.0,
                                    lambda_=weight * solvers.norm_squared(operator))
        elif name == "gd":
            x, history = solvers.gd(operator, data, iterations=k)
        else:
            x, history = solvers.tv(operator, data, iterations=k,
                                    weight=weight * float(np.abs(operator.adjoint(data)).max()))
    return x, list(history.notes.get("warnings", []))


def task(point: dict[str, Any]) -> dict[str, Any]:
    """Solve one point twice (cold operator, then warm) and score it."""
    problem = make_problem(point)
    start = time.perf_counter()
    operator = FocalStackOperator(problem.camera, margin=problem.operator.margin)
    _solve(operator, problem.stack, point)
    cold = time.perf_counter() - start
    start = time.perf_counter()
    x, messages = _solve(operator, problem.stack, point)
    warm = time.perf_counter() - start
    score = problem.refocusing_error(x)
    return {"seconds": cold, "seconds_warm": warm, "max_re": score["max_re"], "mean_re": score["mean_re"],
            "warnings": messages}


def report(config: dict[str, Any], rows: list[dict[str, Any]], directory: Path) -> dict[str, Any]:
    summary: dict[str, Any] = {}
    md = [f"# Speed against accuracy\n", config_lines(config), ""]
    scenes = [s for s, _ in config["scenes"] if any(r["scene"] == s for r in rows)]
    for scene in scenes:
        sub = [r for r in rows if r["scene"] == scene]
        data = data_label(sub)
        front = pareto_front([r["seconds_warm"] for r in sub], [r["max_re"] for r in sub])
        for i, r in enumerate(sub):
            r["pareto"] = i in front
        baseline = next((r for r in sub if r["solver"] == "gd" and r["iterations"] == 25), None)
        fig = new_figure(7, 5)
        ax = fig.add_subplot(1, 1, 1)
        for name, colour in COLOURS.items():
            pts = [r for r in sub if r["solver"] == name]
            ax.scatter([r["seconds_warm"] for r in pts], [r["max_re"] for r in pts], color=colour, label=name, s=25)
        ax.plot([sub[i]["seconds_warm"] for i in front], [sub[i]["max_re"] for i in front], "k--", lw=1,
                label="Pareto front")
        if baseline is not None:
            ax.scatter([baseline["seconds_warm"]], [baseline["max_re"]], marker="*", s=250, facecolor="none",
                       edgecolor="k", label="gd, 25 iterations (original study)")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("reconstruction time, warm operator [s]")
        ax.set_ylabel("maximum refocusing error")
        ax.set_title(f"{scene}: {config['resolution']}^2 px, {config['views']}^2 views")
        ax.legend(fontsize=8, title=data, title_fontsize=8)
        save_figure(fig, directory / f"pareto_{scene}.png")
        best = [sub[i] for i in front]
        entry = {"data": data,
                 "pareto": [{k: r[k] for k in ("solver", "iterations", "weight", "seconds_warm", "max_re")}
                            for r in best]}
        if baseline is not None:
            entry["gd25"] = {"seconds_warm": baseline["seconds_warm"], "max_re": baseline["max_re"]}
            better = [r for r in sub if r["max_re"] <= baseline["max_re"]]
            fastest = min(better, key=lambda r: r["seconds_warm"])
            entry["fastest_at_gd25_accuracy"] = {k: fastest[k] for k in ("solver", "iterations", "weight",
                                                                          "seconds_warm", "max_re")}
            entry["speedup_over_gd25"] = baseline["seconds_warm"] / fastest["seconds_warm"]
        summary[scene] = entry
        md += [f"## {scene}\n", f"Data: {data}.\n", f"![Pareto front](pareto_{scene}.png)\n"]
        if baseline is not None:
            f = entry["fastest_at_gd25_accuracy"]
            md.append(f"The original 25-iteration `gd` reaches max RE {baseline['max_re']:.4f} in "
                      f"{baseline['seconds_warm'] * 1e3:.1f} ms; the fastest point at least as accurate is "
                      f"`{f['solver']}` (iterations {f['iterations']}, weight {f['weight']:g}) with max RE "
                      f"{f['max_re']:.4f} in {f['seconds_warm'] * 1e3:.1f} ms, "
                      f"{entry['speedup_over_gd25']:.1f}x faster.\n")
        md.append(markdown_table(sub, ["solver", "iterations", "weight", "seconds", "seconds_warm", "max_re",
                                       "mean_re", "pareto"],
                                 formats={"seconds": ".4f", "seconds_warm": ".4f", "max_re": ".4f", "mean_re": ".4f",
                                          "weight": "g"}))
        warned = [r for r in sub if r.get("warnings")]
        if warned:
            md.append(f"\n{len(warned)} point(s) finished with a solver warning, kept in `results.json`: "
                      + ", ".join(f"`{r['solver']}` (iterations {r['iterations']}, weight {r['weight']:g})"
                                  for r in warned) + ".")
        md.append("")
    md.append("Times come from one worker process (points never share cores); `seconds` includes the "
              "per-camera precomputation, `seconds_warm` reuses it.")
    write_report(directory, NAME, config, rows, summary, "\n".join(md))
    return summary


STUDY = Study(NAME, configure, points, task, report, timing=True)
