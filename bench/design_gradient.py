"""The camera designer's analytic gradient against central differences, and the search it drives (issue 20).

On the cameras of ``focalstack study design`` (``room``, ``disks-far``: 64 px, 5 x 5 views; no render is needed)
with the flat prior and 5 planes at 1000 photons, the Fourier rule's distances moved off the rule (so that no
swept depth is focused on the reference plane, a kink of the refocusing):

- **jacobian**: the model's derivative of every depth's expected RE in every plane's distance
  (``expected_refocusing_error(..., jacobian=True)``) against central differences of the model (step
  ``--step`` m, ``2 N`` more evaluations), on the search grid (32 per axis) and the full one: the largest
  disagreement relative to each column's largest entry, and the time of one analytic Jacobian over the
  time of the central differences' evaluations (ratios measured in one run, the fastest of ``--repeats``);
- **search**: :func:`~focalstack.design.optimise.optimise_planes` (L-BFGS on that gradient) from the rule:
  model evaluations, wall time and the predicted max RE over the rule's.

Prints a table and writes the numbers, with provenance, to ``--out``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from focalstack.design.expected_error import ScenePrior
from focalstack.design.optimise import OPTIMISE_GRID, optimise_planes, predict
from focalstack.output import write_json
from focalstack.placement import place_planes
from focalstack.provenance import provenance
from focalstack.recon.metrics import sweep_depths
from focalstack.studies.study import study_scene

#: Offsets [m] of the five planes from the Fourier rule's (transparent planes deeper, the reference plane less deep).
OFF_RULE = np.array([40e-6, 25e-6, 15e-6, 30e-6, -20e-6])


def fastest(function, repeats: int) -> tuple[float, object]:
    best, value = np.inf, None
    for _ in range(repeats):
        start = time.perf_counter()
        value = function()
        best = min(best, time.perf_counter() - start)
    return best, value


def measure(scene: str, photons: float, step: float, repeats: int) -> dict:
    camera = study_scene(scene, resolution=64, views=5).camera
    near, far = camera.working_range
    distances = place_planes(camera.focal_length, near, far, 5, rule="fourier").distances + OFF_RULE
    prior, sweep = ScenePrior(), sweep_depths(camera)
    rows = []
    for grid in ((OPTIMISE_GRID, OPTIMISE_GRID), tuple(camera.resolution)):
        def evaluate(d, jacobian=False):
            return predict(camera, d, prior, photons=photons, depths=sweep, grid=grid, jacobian=jacobian)

        analytic_s, result = fastest(lambda: evaluate(distances, jacobian=True), repeats)

        def differences():
            columns = []
            for e in np.eye(distances.size) * step:
                columns.append((evaluate(distances + e).re - evaluate(distances - e).re) / (2 * step))
            return np.stack(columns, axis=1)

        finite_s, finite = fastest(differences, repeats)
        scale = np.abs(finite).max(axis=0)
        rows.append({"grid": list(grid), "analytic_s": analytic_s, "finite_difference_s": finite_s,
                     "time_ratio": analytic_s / finite_s,
                     "largest_relative_difference": float((np.abs(result.re_jacobian - finite).max(axis=0)
                                                           / scale).max())})
    start = time.perf_counter()
    search = optimise_planes(camera, 5, prior, photons=photons)
    return {"scene": scene, "distances": distances.tolist(), "jacobian": rows,
            "search": {"evaluations": search.evaluations, "seconds": time.perf_counter() - start,
                       "max_re": search.optimised.max_re, "rule_max_re": search.rule.max_re,
                       "ratio": search.optimised.max_re / search.rule.max_re,
                       "distances": search.distances.tolist()}}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/bench/design_gradient.json"))
    parser.add_argument("--scene", action="append", dest="scenes", help="Scenes (repeatable; default room, disks-far).")
    parser.add_argument("--photons", type=float, default=1000.0)
    parser.add_argument("--step", type=float, default=1e-8, help="Central-difference step [m].")
    parser.add_argument("--repeats", type=int, default=2, help="Timed repeats (the fastest counts).")
    args = parser.parse_args()
    results = [measure(name, args.photons, args.step, args.repeats) for name in (args.scenes or ("room", "disks-far"))]
    print(f"{'scene':<10} {'grid':>7} {'analytic [s]':>12} {'differences [s]':>15} {'ratio':>6} {'largest diff':>12}")
    for res in results:
        for row in res["jacobian"]:
            print(f"{res['scene']:<10} {row['grid'][0]:>7} {row['analytic_s']:>12.3f} "
                  f"{row['finite_difference_s']:>15.3f} {row['time_ratio']:>6.2f} "
                  f"{row['largest_relative_difference']:>12.1e}")
    print(f"\n{'scene':<10} {'evaluations':>11} {'seconds':>8} {'optimised / rule':>16}")
    for res in results:
        s = res["search"]
        print(f"{res['scene']:<10} {s['evaluations']:>11} {s['seconds']:>8.1f} {s['ratio']:>16.3f}")
    write_json(args.out, {"settings": vars(args) | {"out": str(args.out)}, "results": results,
                          "provenance": provenance()})
    print(f"\nwritten: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
