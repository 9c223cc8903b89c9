r"""``planes``: maximum refocusing error against the number of planes, Fourier-slice and uniform.

Every design sees the same light: the photon budget ``P`` (expected electrons per pixel
for radiance 1 at detection weight 1, :mod:`focalstack.recon.noise`) is held fixed, so the total
light entering the lens is the same for every ``N`` and each extra graphene plane takes
its 2.3 % from the planes behind it. Detector noise is added to the stack the camera
delivers (:func:`focalstack.recon.noise.add_noise`, recorded in the stack), and each solver
reconstructs it through the library's pipeline with its parameters chosen from the data
(:func:`focalstack.recon.studies.problems.solve`: the default weighting, the discrepancy
principle for ``direct``, the learned prior for ``prior``); the same solve of the stack
without detector noise is reported beside it. Both are fitted with :math:`RE = a N^{-b}`
per data source, solver and placement rule. Data: the analytic disks (model-consistent
stack) and the disks rendered with every design (ray-traced stack, with its Monte Carlo
noise under the detector noise).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .. import solvers
from ..plotting import new_figure, save_figure
from ..reconstruct import trivial_lightfield
from .analysis import power_law_fit
from .common import Study
from .problems import make_problem, noisy_focal_stack, problem_point, solve
from .reports import config_lines, data_label, markdown_table, write_report

NAME = "planes"
RULES = ("fourier", "uniform")


def configure(quick: bool, **options: Any) -> dict[str, Any]:
    config = {"scenes": [["disks", "analytic"], ["disks", "render"]], "resolution": 20 if quick else 32, "views": 7,
              "supersample": 2 if quick else 3, "spp": 16, "counts": [2, 3, 4, 5, 7, 10], "rules": list(RULES),
              "photons": 1e5, "seeds": [0] if quick else [0, 1, 2], "solvers": ["direct", "prior"]}
    config.update({k: v for k, v in options.items() if v is not None and k in config})
    return config


def points(config: dict[str, Any]) -> list[dict[str, Any]]:
    common = {k: config[k] for k in ("resolution", "views", "supersample", "spp")}
    return [problem_point(scene=scene, source=source, planes=n, rule=rule, photons=config["photons"], seed=seed,
                          solver=s, **common)
            for scene, source in config["scenes"] for rule in config["rules"] for n in config["counts"]
            for seed in config["seeds"] for s in config["solvers"]]


def task(point: dict[str, Any]) -> dict[str, Any]:
    problem = make_problem(point)
    clean = solve(problem, point["solver"])
    stack = noisy_focal_stack(problem, point["photons"], seed=point["seed"])
    noisy = solve(problem, point["solver"], stack=stack)
    trivial = problem.max_re(trivial_lightfield(stack, margin=problem.operator.margin).data)
    lam = noisy["history"].settings.get("lambda")
    return {"max_re": noisy["max_re"], "max_re_clean": clean["max_re"], "max_re_trivial": trivial,
            "over_trivial": noisy["max_re"] / trivial,
            "lambda_rel": None if lam is None else lam / solvers.norm_squared(noisy["problem"].operator),
            "warnings": list(noisy["history"].notes.get("warnings", [])),
            "total_weight": float(problem.camera.weights.sum()),
            "plane_distances": problem.camera.plane_distances.tolist()}


def _mean_by_count(rows: list[dict[str, Any]], key: str) -> tuple[np.ndarray, np.ndarray]:
    counts = sorted({r["planes"] for r in rows})
    return np.array(counts, float), np.array([np.mean([r[key] for r in rows if r["planes"] == n]) for n in counts])


def report(config: dict[str, Any], rows: list[dict[str, Any]], directory: Path) -> dict[str, Any]:
    summary: dict[str, Any] = {"data": data_label(rows)}
    groups = list(dict.fromkeys((r["scene"], r["source"]) for r in rows))
    fig = new_figure(6 * len(groups), 5)
    md = ["# Refocusing error against the number of planes\n", config_lines(config), "",
          f"Fixed light budget: photon budget P = {config['photons']:g} for every design; each solver with its "
          "data-chosen parameters on the stack with detector noise (noisy) and without it (no detector noise).\n",
          "![RE against N](planes.png)\n",
          "| data | solver | rule | stack | a | b | R^2 | rms log residual |", "|---|---|---|---|---|---|---|---|"]
    colours = {("fourier", "direct"): "tab:blue", ("uniform", "direct"): "tab:orange",
               ("fourier", "prior"): "tab:purple", ("uniform", "prior"): "tab:red"}
    for j, (scene, source) in enumerate(groups):
        name = f"{scene}-{source}"
        group = [r for r in rows if (r["scene"], r["source"]) == (scene, source)]
        data = data_label(group)
        summary[name] = {"data": data}
        ax = fig.add_subplot(1, len(groups), j + 1)
        for solver in dict.fromkeys(r["solver"] for r in group):
            summary[name][solver] = {}
            for rule in RULES:
                sub = [r for r in group if r["rule"] == rule and r["solver"] == solver]
                if len(sub) < 2:
                    continue
                summary[name][solver][rule] = {}
                colour = colours.get((rule, solver), "tab:gray")
                for key, style, label in (("max_re", "o-", "noisy"), ("max_re_clean", "s:", "no detector noise")):
                    n, re = _mean_by_count(sub, key)
                    fit = power_law_fit(n, re)
                    summary[name][solver][rule][label] = {**fit, "counts": n.tolist(), "max_re": re.tolist()}
                    ax.plot(n, re, style, color=colour, label=f"{solver}, {rule}, {label}")
                    grid = np.linspace(n.min(), n.max(), 50)
                    ax.plot(grid, fit["a"] * grid ** -fit["b"], "-", color=colour, lw=0.6, alpha=0.6)
                    md.append(f"| {name} | {solver} | {rule} | {label} | {fit['a']:.4g} | {fit['b']:.3f} | "
                              f"{fit['r2']:.3f} | {fit['rms_log_residual']:.3f} |")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("number of planes N")
        ax.set_ylabel("maximum refocusing error (mean over seeds)")
        ax.set_xticks(config["counts"], [str(n) for n in config["counts"]])
        ax.set_title(f"{scene} ({source})", fontsize=9)
        ax.legend(fontsize=6, title=f"{data}\nthin lines: fit a N^-b", title_fontsize=7)
    save_figure(fig, directory / "planes.png")
    worse = [r for r in rows if r["over_trivial"] >= 1]
    md += ["", f"{len(worse)} of {len(rows)} noisy point(s) score no better than the trivial baseline (every view "
           f"S_ref / w_ref of the same noisy stack, `max_re_trivial`); {sum(bool(r['warnings']) for r in rows)} "
           "finished with a solver warning (kept in `results.json`).\n",
           markdown_table(rows, ["source", "solver", "rule", "planes", "seed", "max_re", "max_re_clean",
                                 "max_re_trivial", "over_trivial", "lambda_rel", "total_weight"],
                          formats={"max_re": ".4f", "max_re_clean": ".4f", "max_re_trivial": ".4f",
                                   "over_trivial": ".3g", "lambda_rel": ".3g", "total_weight": ".4f"})]
    write_report(directory, NAME, config, rows, summary, "\n".join(md))
    return summary


STUDY = Study(NAME, configure, points, task, report)
