"""Parameter choice against its optimum (issue 18): every data-chosen default beside the best a sweep finds.

The panel is what a user brings: for each scene and size (by default the ``disks`` and the
``room`` at 48 px x 5 x 5 and 64 px x 7 x 7 views, ray traced once into the render cache of
:mod:`focalstack.studies.renders`), five stacks of the same truth:

``rendered``
    the ray-traced stack with the Monte Carlo variance its render records;
``norecord``
    the same stack with that record removed: a stack from elsewhere, whose noise is estimated
    from the data (:func:`focalstack.recon.weighting.estimate_noise`);
``synth``
    ``S = W A L`` of the truth (:func:`focalstack.lightfield.synthesis.synthesize_stack`):
    model-consistent and noise-free, the original study's own setting, recorded as such;
``photons1e4``, ``photons1e6``
    the same with detector noise at a photon budget of 1e4 and 1e6 (read noise 0), recorded.

For every solver with a parameter (``direct``, ``layers``, ``tv``: the weight; ``fista``,
``cg``: the iteration count) the default (chosen from the data, never from the truth) is
scored, then the parameter is swept with the truth: weights on a log grid refined around its
best, iteration counts along one run of :data:`SWEEP_ITERATIONS` iterations scored after
each. The ratio ``default / best`` of their maximum refocusing errors is the measure (the
issue's limit: :data:`RATIO_LIMIT`). Beside them: the trivial baseline (every view
``S_ref / w_ref``), the original study's 25-step ``gd`` with the ``paper`` weighting, which the
default solver must match or beat, ``prior``, which ``tv`` must match or beat (and whose solve time
``tv``'s is given as a multiple of, in the same process), and the truth's own
noise floor (predicted from pilot renders); an error within :data:`FLOOR_LIMITED` of the floor is
marked as limited by the truth. The floor applies to the ray-traced stacks only: the synthesised ones
are made from the truth, which is then their exact answer.

Writes ``--out`` (JSON: every score, parameter and sweep) and the markdown table beside it
(``.md``), and prints the table. Colour renders are reduced to luminance.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from focalstack.files import FocalStack, LightField, read_stack
from focalstack.lightfield.products import luminance
from focalstack.lightfield.synthesis import synthesize_stack
from focalstack.noise import MC_VARIANCE_KEY, NoiseModel
from focalstack.output import write_json, write_text
from focalstack.provenance import provenance
from focalstack.recon.metrics import score_lightfield
from focalstack.recon.reconstruct import reconstruct, trivial_lightfield
from focalstack.recon.registry import DEFAULT_SOLVER
from focalstack.studies.renders import RenderSpec, design_truth, ensure_stack, prepare, truth_design

#: (scene, pixels, views per side) of ``--quick`` (the slow test tier's) and of the default panel
#: (``--scenes disks:128:9,room:128:9`` adds the next size: about 20 minutes a case on 2 cores).
QUICK_SCENES = (("disks", 48, 5), ("room", 48, 5))
SCENES = (*QUICK_SCENES, ("disks", 64, 7), ("room", 64, 7))
#: Samples per pixel of the stacks and of the truth light field.
STACK_SPP, TRUTH_SPP = 32, 64
#: The data of every scene (module docstring) and the photon budgets of the detector-noise cases.
DATA = ("rendered", "norecord", "synth", "photons1e4", "photons1e6")
PHOTONS = {"photons1e4": 1e4, "photons1e6": 1e6}
#: The data whose truth is a render of its own (with a noise floor); the others are synthesised from it.
RENDERED_DATA = ("rendered", "norecord")
#: Solvers whose weight is swept, and those whose iteration count is.
WEIGHT_SOLVERS = ("direct", "layers", "tv")
ITERATION_SOLVERS = ("fista", "cg")
#: Coarse log grids of the relative weights (``--lambda``) swept, per solver.
WEIGHT_GRIDS = {"direct": np.logspace(-8, 2, 21), "layers": np.logspace(-8, 2, 21), "tv": np.logspace(-3, 0.5, 8)}
#: Iterations of the run whose every iterate is scored.
SWEEP_ITERATIONS = 200
#: The issue's limit on default over best.
RATIO_LIMIT = 1.25
#: An error within this factor of the truth's own noise floor is limited by the truth.
FLOOR_LIMITED = 4.0


def max_re(lightfield: LightField, truth: LightField) -> float:
    return float(score_lightfield(lightfield, truth)["max_re"])


def panel_data(cache: Path, scene: str, resolution: int, views: int) -> tuple[FocalStack, LightField, float]:
    """The ray-traced stack (luminance), its truth on the stack's reference plane and the truth's noise floor."""
    spec = RenderSpec(scene, resolution, views, STACK_SPP, TRUTH_SPP, 0)
    rule, count = truth_design(spec)
    description = prepare(cache, spec, [(rule, count)])
    stack = read_stack(ensure_stack(cache, spec, rule, count))
    if stack.channels > 1:
        stack = replace(stack, data=luminance(stack.data, stack.channels))
    _, truth = design_truth(str(cache), spec, rule, count)
    floors = description["floor"]
    floor = float(floors["measured" if "measured" in floors else "predicted"]["max_re"])
    return stack, truth, floor


def panel_stacks(stack: FocalStack, truth: LightField) -> dict[str, FocalStack]:
    """The five stacks of :data:`DATA` from one render."""
    synth = synthesize_stack(truth)
    out = {"rendered": stack,
           "norecord": replace(stack, provenance={k: v for k, v in stack.provenance.items() if k != MC_VARIANCE_KEY}),
           "synth": synth}
    for name, photons in PHOTONS.items():
        out[name] = synthesize_stack(truth, noise=NoiseModel(photons, 0.0, seed=1))
    return out


def chosen_parameter(lightfield: LightField, solver: str) -> float | int | None:
    """The parameter a default solve chose, in the units its sweep uses (relative weights, iteration counts)."""
    record = lightfield.extra["reconstruction"]
    history = record["history"]
    if solver in ITERATION_SOLVERS:
        return len(history["residual"])
    if solver == "tv":
        return history["settings"]["weight"]
    # direct and layers record the absolute weight on the weighted problem: relative to its ||A||^2.
    weighted = np.asarray(record["data_weights"]) * lightfield.camera.weights
    return history["settings"]["lambda"] / (float((weighted**2).sum()) / lightfield.camera.n_open)


def sweep_weight(stack: FocalStack, truth: LightField, solver: str, chosen: float) -> tuple[float, float, list]:
    """Best max RE over the weight: the coarse grid, the default's own weight, then two refinements around the best."""
    scores: dict[float, float] = {}

    def score(weight: float) -> float:
        if weight not in scores:
            scores[weight] = max_re(reconstruct(stack, solver=solver, lambda_=float(weight)), truth)
        return scores[weight]

    for weight in [*WEIGHT_GRIDS[solver], chosen]:
        score(float(weight))
    step = float(np.log10(WEIGHT_GRIDS[solver][1] / WEIGHT_GRIDS[solver][0]))
    for _ in range(2):
        step /= 2
        best = min(scores, key=scores.get)
        for weight in (best * 10**-step, best * 10**step):
            score(float(weight))
    best = min(scores, key=scores.get)
    return best, scores[best], sorted(scores.items())


def sweep_iterations(stack: FocalStack, truth: LightField, solver: str) -> tuple[int, float, list]:
    """Best max RE over the iteration count: one run of :data:`SWEEP_ITERATIONS`, every iterate scored."""
    run = reconstruct(stack, solver=solver, iterations=SWEEP_ITERATIONS, truth=truth)
    curve = run.extra["reconstruction"]["history"]["max_re"]
    k = int(np.argmin(curve))
    return k + 1, float(curve[k]), [float(v) for v in curve]


def timed_default(stack: FocalStack, solver: str) -> tuple[LightField, float]:
    """``solver``'s reconstruction of ``stack`` at its defaults and its wall time [s]."""
    started = time.perf_counter()
    lf = reconstruct(stack, solver=solver)
    return lf, time.perf_counter() - started


def evaluate(stack: FocalStack, truth: LightField, *, solvers=(*WEIGHT_SOLVERS, *ITERATION_SOLVERS),
             progress=print) -> dict[str, Any]:
    """Every row of one panel case: the baselines, the default solver, and each solver's default against its best."""
    row: dict[str, Any] = {"trivial": max_re(trivial_lightfield(stack, margin=truth.margin), truth),
                           "gd_paper": max_re(reconstruct(stack, solver="gd", weighting="paper"), truth)}
    default, seconds = timed_default(stack, DEFAULT_SOLVER)
    row["default_solver"] = {"solver": DEFAULT_SOLVER, "max_re": max_re(default, truth), "seconds": seconds,
                             "noise_sources": default.extra["reconstruction"]["noise_sources"]}
    if DEFAULT_SOLVER == "prior":
        row["prior"], row["prior_seconds"] = row["default_solver"]["max_re"], row["default_solver"]["seconds"]
    else:
        prior, row["prior_seconds"] = timed_default(stack, "prior")
        row["prior"] = max_re(prior, truth)
    row["solvers"] = {}
    for solver in solvers:
        lf, seconds = timed_default(stack, solver)
        chosen = chosen_parameter(lf, solver)
        default_re = max_re(lf, truth)
        if solver in ITERATION_SOLVERS:
            best_at, best_re, sweep = sweep_iterations(stack, truth, solver)
        else:
            best_at, best_re, sweep = sweep_weight(stack, truth, solver, chosen)
        best_re = min(best_re, default_re)  # the default is a point of its own sweep
        row["solvers"][solver] = {"default": default_re, "chosen": chosen, "best": best_re, "best_at": best_at,
                                  "ratio": default_re / best_re, "seconds": seconds, "sweep": sweep}
        progress(f"  {solver}: default {default_re:.4f} ({chosen:.3g}), best {best_re:.4f} ({best_at:.3g}), "
                 f"ratio {default_re / best_re:.2f}")
    return row


def rescore_default(row: dict[str, Any], stack: FocalStack, truth: LightField, solver: str) -> None:
    """Replace ``solver``'s default in ``row`` by a new solve (its rule changed), keeping its sweep: valid while
    the solver with its parameter given is unchanged. ``prior`` is timed again beside it, in this process."""
    prior, row["prior_seconds"] = timed_default(stack, "prior")
    row["prior"] = max_re(prior, truth)
    lf, seconds = timed_default(stack, solver)
    entry = row["solvers"][solver]
    default_re = max_re(lf, truth)
    chosen = chosen_parameter(lf, solver)
    # The sweep's points are solves with the parameter given (the old default's included): still valid.
    best_at, best_re = (chosen, default_re) if default_re < entry["best"] else (entry["best_at"], entry["best"])
    entry.update(default=default_re, chosen=chosen, best=best_re, best_at=best_at, ratio=default_re / best_re,
                 seconds=seconds, rescored=True)


def table(results: list[dict[str, Any]]) -> str:
    """The markdown table: case, solver, default, best, ratio; the baselines and the floor per case."""
    lines = ["| case | solver | default max RE | its parameter | best max RE | best parameter | ratio | |",
             "|---|---|---:|---:|---:|---:|---:|---|"]
    for r in results:
        case = f"{r['scene']} {r['resolution']} px, {r['data']}"
        floor = r["truth_floor"]
        # The synthesised stacks are made from the truth itself: its render noise is no floor for them.
        rendered = r["data"] in RENDERED_DATA
        limited = lambda value: " (truth-limited)" if rendered and value < FLOOR_LIMITED * floor else ""  # noqa: E731
        d = r["default_solver"]
        lines.append(f"| {case} | trivial / gd (paper) / {d['solver']} (default) / prior | "
                     f"{r['trivial']:.4f} / {r['gd_paper']:.4f} / {d['max_re']:.4f}{limited(d['max_re'])} / "
                     f"{r['prior']:.4f} | | | | "
                     f"{'ok' if d['max_re'] <= r['gd_paper'] else 'worse than gd'} | "
                     f"{f'truth floor {floor:.4f}' if rendered else 'exact truth (synthesised)'} |")
        for solver, s in r["solvers"].items():
            verdict = "ok" if s["ratio"] <= RATIO_LIMIT else f"over {RATIO_LIMIT}"
            if solver == "tv":
                verdict += (", worse than prior" if s["default"] > r["prior"] else "") + \
                    f", {s['seconds'] / r['prior_seconds']:.1f}x prior's time"
            lines.append(f"| {case} | {solver} | {s['default']:.4f}{limited(s['default'])} | {s['chosen']:.3g} | "
                         f"{s['best']:.4f} | {s['best_at']:.3g} | {s['ratio']:.2f} | {verdict} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("out/bench/panel.json"), help="JSON to write (and .md)")
    parser.add_argument("--cache", type=Path, default=Path("out/bench/renders"), help="render cache folder")
    parser.add_argument("--quick", action="store_true", help=f"the small panel {QUICK_SCENES} only")
    parser.add_argument("--scenes", help="comma-separated scene:pixels:views (default: the panel's)")
    parser.add_argument("--data", default=",".join(DATA), help=f"comma-separated data (default: {','.join(DATA)})")
    parser.add_argument("--solvers", default=",".join((*WEIGHT_SOLVERS, *ITERATION_SOLVERS)),
                        help="comma-separated solvers whose parameter is swept")
    parser.add_argument("--resume", action="store_true", help="keep the finished cases of an earlier --out")
    parser.add_argument("--rescore", metavar="SOLVER",
                        help="re-solve only SOLVER's default in every case of an earlier --out (its rule changed), "
                             "keeping its sweep, and write the table again")
    args = parser.parse_args(argv)
    data = [d for d in args.data.split(",") if d]
    unknown = sorted(set(data) - set(DATA))
    if unknown:
        parser.error(f"unknown data {unknown[0]!r} (choose from {', '.join(DATA)})")
    solvers = [s for s in args.solvers.split(",") if s]
    for s in solvers:
        if s not in (*WEIGHT_SOLVERS, *ITERATION_SOLVERS):
            parser.error(f"--solvers: {s!r} has no swept parameter (choose from "
                         f"{', '.join((*WEIGHT_SOLVERS, *ITERATION_SOLVERS))})")
    scenes = QUICK_SCENES if args.quick else SCENES
    if args.scenes:
        try:
            scenes = [(name, int(n), int(v)) for name, n, v in (item.split(":") for item in args.scenes.split(","))]
        except ValueError:
            parser.error(f"--scenes wants scene:pixels:views,..., got {args.scenes!r}")
    if args.rescore:
        return rescore(args.out, args.cache, args.rescore)
    # Every finished case is written at once (an interrupted panel loses at most the case it was on);
    # --resume keeps the cases of an earlier run with the same solvers.
    results = []
    if args.resume and args.out.exists():
        earlier = json.loads(args.out.read_text())
        results = [r for r in earlier["panel"] if sorted(r["solvers"]) == sorted(solvers)]
    done = {(r["scene"], r["resolution"], r["views"], r["data"]) for r in results}
    for scene, resolution, views in scenes:
        if all((scene, resolution, views, name) in done for name in data):
            continue
        stack, truth, floor = panel_data(args.cache, scene, resolution, views)
        for name, case in panel_stacks(stack, truth).items():
            if name not in data or (scene, resolution, views, name) in done:
                continue
            print(f"{scene} {resolution} px, {views} x {views} views, {name}", flush=True)
            row = evaluate(case, truth, solvers=solvers, progress=lambda text: print(text, flush=True))
            results.append({"scene": scene, "resolution": resolution, "views": views, "data": name,
                            "truth_floor": floor, **row})
            write(args.out, results)
    write(args.out, results)
    print(table(results))
    return 0


def rescore(out: Path, cache: Path, solver: str) -> int:
    """``--rescore``: :func:`rescore_default` on every case of ``out``, each written as it is done."""
    results = json.loads(out.read_text())["panel"]
    for key in dict.fromkeys((r["scene"], r["resolution"], r["views"]) for r in results):
        stack, truth, _ = panel_data(cache, *key)
        cases = panel_stacks(stack, truth)
        for row in (r for r in results if (r["scene"], r["resolution"], r["views"]) == key):
            rescore_default(row, cases[row["data"]], truth, solver)
            s = row["solvers"][solver]
            print(f"{key[0]} {key[1]} px, {row['data']}: {solver} default {s['default']:.4f} ({s['chosen']:.3g}), "
                  f"best {s['best']:.4f}, ratio {s['ratio']:.2f}", flush=True)
            write(out, results)
    print(table(results))
    return 0


def write(out: Path, results: list[dict[str, Any]]) -> None:
    """The JSON of ``results`` and its markdown table beside it (``.md``), each replaced in one step."""
    write_json(out, {"panel": results, "ratio_limit": RATIO_LIMIT, "floor_limited": FLOOR_LIMITED,
                     "provenance": provenance(benchmark="panel")})
    write_text(out.with_suffix(".md"), table(results) + "\n")


if __name__ == "__main__":
    sys.exit(main())
