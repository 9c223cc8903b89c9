"""The Laplace rule's one constant, chosen on scenes the panel does not report.

``tv``'s weight on a stack whose noise is a Monte Carlo record or an estimate is
``mu = kappa / mean(sum_k |grad zeta_k|)`` (:func:`focalstack.recon.layer_tv.laplace_weight`): linear in
the factor ``kappa`` (:data:`~focalstack.recon.layer_tv.LAPLACE_FACTOR`). This bench ray traces the
held-out scenes ``disks-spread``, ``disks-far`` (disks) and ``shelf`` (a path-traced still life, made for
this) at the panel's two sizes (48 px x 5 x 5 views and 64 px x 7 x 7, the panel's samples per pixel;
:mod:`panel`'s cache), takes each render with its Monte Carlo record and without it, and for each of the
twelve stacks solves ``tv`` at its default and sweeps its weight with the truth (:func:`panel.sweep_weight`).
The factor it reports is the one of least worst ratio ``max RE(kappa) / best max RE`` over the twelve, read
from the sweeps (piecewise linear in ``log mu``); then every stack is solved again at that factor's weight,
so that the ratios it prints are measured, not read. The panel's scenes (``disks``, ``room``) never enter the choice.

Writes ``--out`` (JSON: every sweep, the factors' worst ratios, the chosen factor's measured ratios)
and the markdown table beside it (``.md``), and prints the table.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np
from panel import FLOOR_LIMITED, max_re, panel_data, panel_stacks, sweep_weight

from focalstack.output import write_json, write_text
from focalstack.provenance import provenance
from focalstack.recon.layer_tv import LAPLACE_FACTOR
from focalstack.recon.reconstruct import reconstruct, trivial_lightfield

#: The held-out scenes and sizes (scene, pixels, views per side), and the stacks of each.
HELD_OUT = tuple((scene, *size) for size in ((48, 5), (64, 7)) for scene in ("disks-spread", "disks-far", "shelf"))
DATA = ("rendered", "norecord")
#: Factors tried on the sweeps (log grid).
FACTORS = np.logspace(-0.5, 1.0, 151)


def interpolated_re(sweep: list, weight: float) -> float:
    """Max RE of a sweep ``[(weight, max RE), ...]`` at ``weight``, piecewise linear in ``log weight``."""
    w, re = np.asarray(sweep, dtype=np.float64).T
    return float(np.interp(np.log(weight), np.log(w), re))


def worst_ratio(cases: list[dict[str, Any]], factor: float) -> float:
    """The largest ``max RE / best`` over ``cases`` at ``factor``, read from their sweeps."""
    return max(interpolated_re(c["sweep"], c["rule_weight"] * factor / LAPLACE_FACTOR) / c["best"] for c in cases)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("out/bench/laplace_factor.json"),
                        help="JSON to write (and .md)")
    parser.add_argument("--cache", type=Path, default=Path("out/bench/renders"), help="render cache folder")
    args = parser.parse_args(argv)
    cases, stacks = [], []
    for scene, resolution, views in HELD_OUT:
        stack, truth, floor = panel_data(args.cache, scene, resolution, views)
        for name, case in panel_stacks(stack, truth).items():
            if name not in DATA:
                continue
            lf = reconstruct(case, solver="tv")
            weight = lf.extra["reconstruction"]["history"]["settings"]["weight"]
            best_at, best, sweep = sweep_weight(case, truth, "tv", weight)
            cases.append({"scene": scene, "resolution": resolution, "views": views, "data": name,
                          "truth_floor": floor, "trivial": max_re(trivial_lightfield(case, margin=truth.margin), truth),
                          "rule_weight": weight, "rule_max_re": max_re(lf, truth),
                          "prior": max_re(reconstruct(case, solver="prior"), truth),
                          "best_at": best_at, "best": best, "sweep": sweep})
            stacks.append((case, truth))
            print(f"{scene} {resolution} px, {name}: rule {weight:.3g} -> {cases[-1]['rule_max_re']:.4f}, "
                  f"best {best_at:.3g} -> {best:.4f}", flush=True)
    worst = [worst_ratio(cases, f) for f in FACTORS]
    chosen = float(FACTORS[int(np.argmin(worst))])
    for c, (case, truth) in zip(cases, stacks):
        c["chosen_weight"] = c["rule_weight"] * chosen / LAPLACE_FACTOR
        c["chosen_max_re"] = max_re(reconstruct(case, solver="tv", lambda_=c["chosen_weight"]), truth)
    result = {"shipped_factor": LAPLACE_FACTOR, "chosen_factor": chosen, "chosen_worst_read": min(worst),
              "shipped_worst_measured": max(c["rule_max_re"] / c["best"] for c in cases),
              "chosen_worst_measured": max(c["chosen_max_re"] / c["best"] for c in cases),
              "factors": [[float(f), w] for f, w in zip(FACTORS, worst)], "cases": cases,
              "provenance": provenance(benchmark="laplace_factor")}
    text = table(result)
    write_json(args.out, result)
    write_text(args.out.with_suffix(".md"), text + "\n")
    print(text)
    return 0


def table(result: dict[str, Any]) -> str:
    """The markdown table: per held-out stack, the shipped factor's and the chosen one's max RE against the best."""
    shipped, chosen = result["shipped_factor"], result["chosen_factor"]
    lines = [f"Laplace factor: shipped {shipped:.3g}, least worst ratio on the held-out stacks {chosen:.3g} "
             f"(worst measured {result['shipped_worst_measured']:.2f} and {result['chosen_worst_measured']:.2f})", "",
             f"| case | truth floor | trivial | prior | best (weight) | factor {shipped:.3g}: max RE (weight) | "
             f"ratio | "
             f"factor {chosen:.3g}: max RE (weight) | ratio |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for c in result["cases"]:
        # Within FLOOR_LIMITED of the truth's own render noise a score is limited by the truth (the panel's mark).
        mark = lambda value: ", truth-limited" if value < FLOOR_LIMITED * c["truth_floor"] else ""  # noqa: E731
        prior = f"{c['prior']:.4f}" + (" (truth-limited)" if mark(c["prior"]) else "")
        lines.append(f"| {c['scene']} {c['resolution']} px, {c['data']} | {c['truth_floor']:.4f} | "
                     f"{c['trivial']:.4f} | {prior} | {c['best']:.4f} ({c['best_at']:.3g}) | "
                     f"{c['rule_max_re']:.4f} ({c['rule_weight']:.3g}{mark(c['rule_max_re'])}) | "
                     f"{c['rule_max_re'] / c['best']:.2f} | "
                     f"{c['chosen_max_re']:.4f} ({c['chosen_weight']:.3g}{mark(c['chosen_max_re'])}) | "
                     f"{c['chosen_max_re'] / c['best']:.2f} |")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
