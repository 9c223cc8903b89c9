r"""``planes``: maximum refocusing error against the number of planes, Fourier-slice and uniform.

Every design sees the same light: the photon budget ``P`` (expected electrons per pixel
for radiance 1 at detection weight 1, :mod:`focalstack.recon.noise`) is held fixed, so the total
light entering the lens is the same for every ``N`` and each extra graphene plane takes
its 2.3 % from the planes behind it. The reconstruction is the ``direct`` solver with
its Tikhonov weight chosen by the discrepancy principle; the noise-free error (weight
``1e-6 ||A||^2``) is reported beside it. Both are fitted with :math:`RE = a N^{-b}` per
placement rule.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .. import solvers
from ..plotting import new_figure, save_figure
from .common import (Study, auto_regularised, config_lines, data_label, make_problem, markdown_table,
                     noisy_stack, power_law_fit, problem_point, write_report)

NAME = "planes"
RULES = ("fourier", "uniform")


def configure(quick: bool, **options: Any) -> dict[str, Any]:
    config = {"scenes": [["disks", "analytic"]], "resolution": 20 if quick else 32, "views": 7,
              "supersample": 2 if quick else 3, "spp": 16, "counts": [2, 3, 4, 5, 7, 10], "rules": list(RULES),
              "photons": 1e5, "seeds": [0] if quick else [0, 1, 2]}
    config.update({k: v for k, v in options.items() if v is not None and k in config})
    return config


def points(config: dict[str, Any]) -> list[dict[str, Any]]:
    common = {k: config[k] for k in ("resolution", "views", "supersample", "spp")}
    return [problem_point(scene=scene, source=source, planes=n, rule=rule, photons=config["photons"], seed=seed,
                          **common)
            for scene, source in config["scenes"] for rule in config["rules"] for n in config["counts"]
            for seed in config["seeds"]]


def task(point: dict[str, Any]) -> dict[str, Any]:
    problem = make_problem(point)
    op = problem.operator
    clean, _ = solvers.direct(op, problem.stack, lambda_=1e-6 * solvers.norm_squared(op))
    data, delta = noisy_stack(problem, point["photons"], seed=point["seed"])
    noisy = auto_regularised("direct", op, data, delta)
    return {"max_re": problem.max_re(noisy["x"]), "max_re_clean": problem.max_re(clean),
            "lambda_rel": noisy["weight"] / solvers.norm_squared(op),
            "total_weight": float(problem.camera.weights.sum()),
            "plane_distances": problem.camera.plane_distances.tolist()}


def _mean_by_count(rows: list[dict[str, Any]], key: str) -> tuple[np.ndarray, np.ndarray]:
    counts = sorted({r["planes"] for r in rows})
    return np.array(counts, float), np.array([np.mean([r[key] for r in rows if r["planes"] == n]) for n in counts])


def report(config: dict[str, Any], rows: list[dict[str, Any]], directory: Path) -> dict[str, Any]:
    data = data_label(rows)
    summary: dict[str, Any] = {"data": data}
    fig = new_figure(7, 5)
    ax = fig.add_subplot(1, 1, 1)
    md = ["# Refocusing error against the number of planes\n", config_lines(config), "", f"Data: {data}.\n",
          f"Fixed light budget: photon budget P = {config['photons']:g} for every design; `direct` with the "
          "discrepancy-principle weight (noisy) and with a 1e-6 ||A||^2 weight (noise-free).\n",
          "![RE against N](planes.png)\n",
          "| rule | data | a | b | R^2 | rms log residual |", "|---|---|---|---|---|---|"]
    for rule, colour in zip(RULES, ("tab:blue", "tab:orange")):
        sub = [r for r in rows if r["rule"] == rule]
        if len(sub) < 2:
            continue
        summary[rule] = {}
        for key, style, label in (("max_re", "o-", "noisy"), ("max_re_clean", "s:", "noise-free")):
            n, re = _mean_by_count(sub, key)
            fit = power_law_fit(n, re)
            summary[rule][label] = {**fit, "counts": n.tolist(), "max_re": re.tolist()}
            ax.plot(n, re, style, color=colour, label=f"{rule}, {label}")
            grid = np.linspace(n.min(), n.max(), 50)
            ax.plot(grid, fit["a"] * grid ** -fit["b"], "-", color=colour, lw=0.6, alpha=0.6)
            md.append(f"| {rule} | {label} | {fit['a']:.4g} | {fit['b']:.3f} | {fit['r2']:.3f} | "
                      f"{fit['rms_log_residual']:.3f} |")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("number of planes N")
    ax.set_ylabel("maximum refocusing error (mean over seeds)")
    ax.set_xticks(config["counts"], [str(n) for n in config["counts"]])
    ax.legend(fontsize=8, title=f"{data}\nthin lines: fit a N^-b", title_fontsize=8)
    save_figure(fig, directory / "planes.png")
    md += ["", markdown_table(rows, ["rule", "planes", "seed", "max_re", "max_re_clean", "lambda_rel",
                                     "total_weight"],
                              formats={"max_re": ".4f", "max_re_clean": ".4f", "lambda_rel": ".3g",
                                       "total_weight": ".4f"})]
    write_report(directory, NAME, config, rows, summary, "\n".join(md))
    return summary


STUDY = Study(NAME, configure, points, task, report)
