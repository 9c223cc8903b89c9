r"""``planes``: refocusing error against the number of planes, Fourier-slice and uniform, at the original scale.

The original study's experiment on a ray-traced scene: the ``room`` (512 px of 40 um,
9 x 9 views, 160 mm aperture, working range 1.97-2.56 m in the full configuration) is
ray traced once as the ground-truth light field, and the focal stack of every design
(N = 2, 3, 4, 5, 10, 20 planes placed by the Fourier-slice rule and by uniform
spacing) on its own (:mod:`focalstack.studies.renders`: a disk cache shared with
the other studies and reruns). Each stack is reconstructed through the library's
pipeline (:func:`focalstack.studies.problems.solve`) by the original 25-step
``gd`` with the ``paper`` weighting and by the best solvers that fit the time budget
(each run of the configuration names the largest N it is run for), and scored by the
maximum and mean refocusing error over 25 depths of the working range, beside the
truth's own noise floor.

Three data per design: the ray-traced stack as rendered (its Monte Carlo noise only);
the same stack at a fixed photon budget ``P`` (expected electrons per pixel for
radiance 1 at detection weight 1, :mod:`focalstack.noise`): the total light
entering the lens is the same for every ``N``, each extra graphene plane takes its
2.3 % from the planes behind it, and the detector noise is added to the stack as the
camera delivers it (:func:`focalstack.noise.add_noise`); and the original study's own
setting, ``trueFS = A * trueLF``: the analytic model applied to the same ray-traced truth
(model-consistent, noise-free, declared so; :func:`original_setting_stack`), for ``gd``
and the solvers of ``synth_solvers``. :func:`agreement` compares the fitted exponents of
the three data.

Over the room's narrow working range the two rules put the planes within a fraction of
a micrometre of each other, so they cannot be told apart there; the same study on a wide
range, ``focalstack study planes --scene disks -o out/study-wide`` (301 px)
(0.3-3 m: the rules differ by millimetres), can (:func:`rules_sentence` states both).

``direct``'s max RE there is not monotone in N (full run, Fourier planes: 0.071 at N = 5,
0.185 at 10, 0.082 at 20): its data-chosen weight (GCV with the discrepancy principle)
under-regularises ray-traced stacks, whose residual against the true light field is 1.1-2.2
times the recorded Monte Carlo sigma (the model's error adds to the noise the discrepancy
principle aims at). The best of a sweep of ``lambda_`` gives 0.048, 0.041, 0.041 (1.5x, 4.5x,
2.0x better; issue 18).

The fit is the original study's,
:math:`\max RE(N) - \max RE(N_{max}) = a N^{-b}` over the counts below the largest
(:func:`focalstack.studies.analysis.power_law_fit`, with the 95 % interval of
``b``), per data, solver and rule.

Why ``gd`` (paper weighting) scores near the trivial baseline here (issue 21, item 2),
measured on ``room`` at 128 px (the same field in 160 um pixels, 5 Fourier planes), truth at
128 spp, two renders (``focalstack render room --resolution 128 --views 9 --spp 148
--lightfield-spp 128 --seed 0`` and ``--views 11 --spp 32 --seed 1``), each stack
reconstructed on both truths' view grids (``focalstack recon --solver gd --weighting paper
--views V --iterations K``), max RE after K = 1, 5, 25 steps against the trivial baseline:

=========  =====  =======  =====  =====  =====
stack spp  views  trivial  K=1    K=5    K=25
=========  =====  =======  =====  =====  =====
148        9      0.119    0.092  0.077  0.082
148        11     0.118    0.089  0.074  0.080
32         9      0.190    0.112  0.142  0.170
32         11     0.189    0.109  0.139  0.168
synth      9      0.120    0.096  0.054  0.015
=========  =====  =======  =====  =====  =====

The view grid changes nothing (0.003); the stack's samples decide. The room's path-traced
stack carries Monte Carlo noise of 31 % rms of the signal per pixel at 32 spp (14 % at 148,
from the recorded ``mc_variance``); ``gd`` is the original study's fixed 25 steps with no
regulariser and no stopping rule, so after its first steps it fits that noise
(semi-convergence: best at one step at 32 spp, at 5-10 at 148), while on noise-free
model-consistent data (``synth``, the original study's setting) every step helps. The
baseline rises with the noise too (its reference plane is noisy). Not a defect of ``gd``:
the study's stacks at 32 spp are too noisy for 25 unregularised steps. Each design records its
stack's noise (``stack_noise``) and the summary states it.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import colormaps

from focalstack import scenes
from focalstack.errors import FocalstackError
from focalstack.files import FocalStack, read_lightfield, read_stack, write_lightfield
from focalstack.lightfield.photoreal import photoreal_figure, photoreal_lines
from focalstack.noise import MC_VARIANCE_KEY, NOISE_KEY, noise_free_record
from focalstack.plotting import mark_truth_floor, new_figure, save_figure
from focalstack.provenance import provenance
from focalstack.recon.metrics import TRUTH_LIMITED_FACTOR
from focalstack.recon.reconstruct import reconstruct, trivial_lightfield
from focalstack.studies.analysis import power_law_fit
from focalstack.studies.problems import make_problem, noisy_focal_stack, problem_point, render_spec, solve
from focalstack.studies.renders import ensure_stack, floor_value, load_truth, stack_dir, truth_design, truth_dir
from focalstack.studies.renders import prepare as prepare_renders
from focalstack.studies.study import Study
from focalstack.studies.summary import (
    config_lines,
    markdown_table,
    render_data_sentence,
    truth_limited,
    truth_limited_sentence,
    write_report,
)

NAME = "planes"
RULES = ("fourier", "uniform")
#: The three data of every design: the ray-traced stack, the same stack at the fixed photon budget, and the
#: original study's setting (the stack the model makes of the truth, ``A L``: model-consistent, noise-free).
DATA = {"": "ray-traced stack (Monte Carlo noise only)", "_photons": "fixed photon budget (detector noise added)",
        "_synth": "original setting: A L of the truth (model-consistent, noise-free)"}


def configure(quick: bool, **options: Any) -> dict[str, Any]:
    """Full: the original scale (9 x 9 views, the scene's own resolution: the room's 512 px, the disks' 301 px);
    quick: the same study at 24 px and 5 x 5 views (minutes)."""
    scene = options.get("scene") or "room"
    config = {"scene": scene, "resolution": 24 if quick else scenes.load_scene(scene).camera.resolution[0],
              "views": 5 if quick else 9,
              "spp": 4 if quick else 32, "lightfield_spp": 16 if quick else 32, "render_seed": 0,
              # Each design scored against its own ray-traced truth (RenderSpec.own_truths), not the resampled one.
              "own_truths": False,
              "floor": "measured" if quick else "predicted",
              "counts": [2, 3, 4, 5, 10, 20], "rules": list(RULES),
              # [solver, weighting, largest N]: the cost of a solve grows with N (measured in the summary).
              "runs": [["gd", "paper", 20], ["direct", "noise", 20], ["prior", "noise", 20 if quick else 5]],
              # The solvers also run at the fixed photon budget (the trivial baseline always does).
              "photon_solvers": ["gd", "direct", "prior"] if quick else ["gd", "direct"],
              # And in the original study's setting (A L of the truth, no noise).
              "synth_solvers": ["gd", "direct", "prior"] if quick else ["gd", "prior"],
              "photons": 1e5, "seeds": [0],
              # The original study's photoreal figure: the scene's own design solved in colour (None: none).
              "photoreal_solver": "prior"}
    config.update({k: v for k, v in options.items() if v is not None and k in config})
    return config


def designs(config: dict[str, Any]) -> list[tuple[str, int]]:
    return [(rule, n) for rule in config["rules"] for n in config["counts"]]


def prepare(config: dict[str, Any], renders: Path) -> dict[str, Any]:
    """The truth and every design's stack, ray traced into the cache (once)."""
    return prepare_renders(renders, render_spec(config), designs(config), floor=config["floor"])


def points(config: dict[str, Any]) -> list[dict[str, Any]]:
    """Per design: the trivial baseline, then each run up to its largest N (cheap designs first)."""
    common = {k: config[k] for k in ("resolution", "views", "spp", "lightfield_spp", "render_seed", "renders",
                                     "own_truths")}
    runs = [["trivial", "-", max(config["counts"])], *config["runs"]]
    return [problem_point(scene=config["scene"], source="render", planes=n, rule=rule, photons=config["photons"],
                          seed=seed, solver=solver, weighting=weighting,
                          photon_budget=solver == "trivial" or solver in config["photon_solvers"],
                          original_setting=solver == "trivial" or solver in config.get("synth_solvers", ()), **common)
            for rule, n in sorted(designs(config), key=lambda d: d[1]) for solver, weighting, largest in runs
            if n <= largest for seed in config["seeds"]]


def task(point: dict[str, Any]) -> dict[str, Any]:
    problem = make_problem(point)
    out: dict[str, Any] = {"depths": problem.depths.tolist(), "total_weight": float(problem.camera.weights.sum()),
                           "plane_distances": problem.camera.plane_distances.tolist()}
    stacks = {"": problem.focal_stack}
    out["stack_noise"] = stack_noise(problem.focal_stack)
    if point["photon_budget"]:
        stacks["_photons"] = noisy_focal_stack(problem, point["photons"], seed=point["seed"])
    if point.get("original_setting"):
        stacks["_synth"] = original_setting_stack(problem)
    for suffix, stack in stacks.items():
        if point["solver"] == "trivial":
            start = time.perf_counter()
            x = trivial_lightfield(stack, margin=problem.operator.margin).data
            run = {"seconds": time.perf_counter() - start, "iterations": 0, "warnings": [],
                   **problem.refocusing_error(x)}
        else:
            run = solve(problem, point["solver"], weighting=point["weighting"], stack=stack, curve="none")
            run |= {"iterations": run["history"].iterations,
                    "warnings": list(run["history"].notes.get("warnings", []))}
        out |= {f"{key}{suffix}": run[key] for key in ("max_re", "mean_re", "seconds", "iterations", "warnings")}
        out[f"re{suffix}"] = np.asarray(run["re"]).tolist()
    return out


def original_setting_stack(problem) -> FocalStack:
    """The original study's stack of a design, ``trueFS = A * trueLF``: the model applied to the ray-traced truth.

    Model-consistent and noise-free, and declared so (a noise record of none), so that
    every data-chosen parameter knows there is no noise to stop at.
    """
    data = problem.operator.forward(problem.truth)
    return FocalStack(data, problem.camera, "matched", provenance(synthesised="A L of the ray-traced truth"),
                      {NOISE_KEY: noise_free_record()})


def stack_noise(stack) -> list[float] | None:
    """Relative rms Monte Carlo noise per pixel of each plane, ``sqrt(mc_variance_i) / mean(S_i)``; ``None`` unrecorded."""
    variance = stack.provenance.get(MC_VARIANCE_KEY)
    if variance is None:
        return None
    data = np.asarray(stack.data, dtype=np.float64)
    mean = data.reshape(data.shape[0], -1).mean(axis=1)
    return [float(np.sqrt(v) / m) if m > 0 else None for v, m in zip(variance, mean)]


def gd_sentence(config: dict[str, Any], rows: list[dict[str, Any]]) -> str:
    """What the data say about ``gd`` (paper weighting) against the trivial baseline, with the stacks' noise."""
    noise = [n for r in rows if r["solver"] == "trivial" for n in (r.get("stack_noise") or []) if n is not None]
    gd = [r for r in rows if r["solver"] == "gd" and "max_re_trivial" in r]
    if not gd:
        return ""
    ahead = [r["max_re_trivial"] / r["max_re"] for r in gd if r["max_re"] > 0]
    text = (f"`gd` (paper weighting, the original study's fixed 25 steps: no regulariser, no stopping rule) on the "
            f"ray-traced stacks: {min(ahead):.2f}-{max(ahead):.2f} x better than the trivial baseline in max RE.")
    if noise:
        text += (f" Those stacks at {config['spp']} spp carry Monte Carlo noise of {np.median(noise):.0%} rms of the "
                 "signal per pixel (median over the planes, from their recorded variance), which 25 unregularised "
                 "steps fit: on the room at 128 px its max RE after 1 / 5 / 25 steps is 0.11 / 0.14 / 0.17 at 32 spp "
                 "(baseline 0.19), 0.09 / 0.08 / 0.08 at 148 spp (baseline 0.12) and 0.10 / 0.05 / 0.015 on "
                 "noise-free synthesised data, whatever the view grid (9 or 11 views: within 0.003; "
                 "`focalstack.studies.planes` has the table).")
    return text + "\n"


def times_sentence(rows: list[dict[str, Any]]) -> str:
    """Each solver's median solve time on the ray-traced stacks at the smallest and the largest N it ran for."""
    parts = []
    for solver in dict.fromkeys(r["solver"] for r in rows if r["solver"] != "trivial"):
        timed = [r for r in rows if r["solver"] == solver and "seconds" in r]
        counts = sorted({r["planes"] for r in timed})
        if counts:
            at = [float(np.median([r["seconds"] for r in timed if r["planes"] == n])) for n in (counts[0], counts[-1])]
            parts.append(f"`{solver}` {at[0]:.3g} s at N = {counts[0]}, {at[1]:.3g} s at N = {counts[-1]}")
    return ("Median solve time, one worker of two: " + "; ".join(parts) + ".") if parts else ""


def rules_sentence(rows: list[dict[str, Any]]) -> str:
    """How far apart the two rules put the planes, and what that changes in max RE, per datum and solver.

    The rules can only be told apart where they differ: over a narrow working range they
    put the planes within a fraction of a micrometre of each other.
    """
    by_design = {(r["rule"], r["planes"]): r for r in rows if "plane_distances" in r}
    counts = sorted(n for rule, n in by_design if rule == "fourier" and ("uniform", n) in by_design)
    if not counts:
        return ""
    gaps = [float(np.max(np.abs(np.subtract(by_design["fourier", n]["plane_distances"],
                                            by_design["uniform", n]["plane_distances"])))) for n in counts]
    text = (f"Per design, the two rules' planes lie at most {min(gaps) * 1e6:.3g}-{max(gaps) * 1e6:.3g} um apart "
            f"(N = {counts[0]}-{counts[-1]}).")
    solvers = list(dict.fromkeys(r["solver"] for r in rows))
    table = []
    for suffix, label in DATA.items():
        cells = []
        for solver in solvers:
            pairs: dict[int, dict[str, float]] = {}
            for r in rows:
                if r["solver"] == solver and f"max_re{suffix}" in r:
                    pairs.setdefault(r["planes"], {})[r["rule"]] = r[f"max_re{suffix}"]
            ratios = [p["uniform"] / p["fourier"] for n, p in sorted(pairs.items())
                      if {"uniform", "fourier"} <= p.keys() and p["fourier"] > 0]
            cells.append(f"{np.exp(np.mean(np.log(ratios))):.3f} ({min(ratios):.3f}-{max(ratios):.3f})"
                         if ratios else "-")
        if any(c != "-" for c in cells):
            table.append(f"| {label} | " + " | ".join(cells) + " |")
    if table:
        text += (" Uniform over Fourier-slice max RE, geometric mean (range) over N; above 1, the Fourier-slice rule is "
                 "better:\n\n"
                 "| data | " + " | ".join(f"`{s}`" for s in solvers) + " |\n|---|" + "---|" * len(solvers) + "\n"
                 + "\n".join(table))
    return text + "\n"


def photoreal(config: dict[str, Any]) -> tuple[Any, dict[str, Any]] | None:
    """The original study's photoreal figure (its Fig. 4b-e) on this study's data: ``(figure, numbers)``.

    The scene's own design (the truth's reference plane: the room's five Fourier-slice
    planes, as in the original figure), its ray-traced stack reconstructed in colour by
    ``config["photoreal_solver"]`` (``None``: no figure) and shown against the colour truth
    (:func:`focalstack.lightfield.photoreal.photoreal_figure`). The reconstruction is kept
    beside the stack in the render cache, so a rerun of the report solves nothing.
    """
    solver = config.get("photoreal_solver")
    if not solver:
        return None
    spec, renders = render_spec(config), Path(config["renders"])
    rule, count = truth_design(spec)
    stack = read_stack(ensure_stack(renders, spec, rule, count))
    truth = load_truth(str(truth_dir(renders, spec) / "lightfield.exr"))
    path = stack_dir(renders, spec, rule, count) / f"reconstruction-{solver}.exr"
    if path.exists():
        rec = read_lightfield(path)
    else:
        rec = reconstruct(stack, solver=solver)
        write_lightfield(path, rec)
    histories = rec.extra["reconstruction"]["history"]
    histories = histories if isinstance(histories, list) else [histories]
    figure, numbers = photoreal_figure(stack, rec, truth, label=f"{solver}, {rule} N = {count}")
    numbers["solve_seconds"] = float(sum(h["time"][-1] for h in histories if h["time"]))
    return figure, numbers


def fits(rows: list[dict[str, Any]], suffix: str) -> dict[str, dict[str, Any]]:
    """The fit of max RE(N) - max RE(N_max) = a N^-b for each solver and rule (counts below the largest)."""
    out: dict[str, dict[str, Any]] = {}
    rows = [r for r in rows if f"max_re{suffix}" in r and r["solver"] != "trivial"]  # the baseline has no law
    for solver in dict.fromkeys(r["solver"] for r in rows):
        for rule in dict.fromkeys(r["rule"] for r in rows):
            sub = [r for r in rows if r["solver"] == solver and r["rule"] == rule]
            counts = sorted({r["planes"] for r in sub})
            if len(counts) < 3:
                continue
            re = [float(np.mean([r[f"max_re{suffix}"] for r in sub if r["planes"] == n])) for n in counts]
            entry: dict[str, Any] = {"counts": counts, "max_re": re, "offset_count": counts[-1]}
            try:
                entry |= power_law_fit(counts[:-1], re[:-1], offset=re[-1])
            except FocalstackError as exc:  # no law (every RE at or below the offset): said so
                entry["no_fit"] = str(exc)
            out[f"{solver}/{rule}"] = entry
    return out


def _ci(fit: dict[str, Any]) -> str:
    if "no_fit" in fit:
        return "no fit"
    ci = fit.get("b_ci")
    return f"{fit['b']:.2f} [{ci[0]:.2f}, {ci[1]:.2f}]" if ci else f"{fit['b']:.2f} (2 points: no interval)"


def report(config: dict[str, Any], rows: list[dict[str, Any]], directory: Path) -> dict[str, Any]:
    trivial = {(r["rule"], r["planes"], r["seed"]): r for r in rows if r["solver"] == "trivial"}
    rows = [{**r, **{f"max_re_trivial{k}": trivial[r["rule"], r["planes"], r["seed"]][f"max_re{k}"] for k in DATA
                     if (r["rule"], r["planes"], r["seed"]) in trivial}} for r in rows]
    sentence, floor, method = render_data_sentence(config["render_data"])
    summary: dict[str, Any] = {"data": config["render_data"], "floor_max_re": floor, "floor_method": method}
    md = ["# Refocusing error against the number of planes\n", config_lines(
        {k: v for k, v in config.items() if k not in ("render_data", "renders")}), "", sentence + "\n",
        f"Each stack reconstructed through the library's pipeline with every parameter chosen from the data; "
        f"scored over {len(rows[0]['depths'])} depths of the working range. Runs: "
        + ", ".join(f"`{s}` ({w} weighting) for N <= {n}" for s, w, n in config["runs"])
        + f"; at the fixed photon budget P = {config['photons']:g} (every design): "
        + ", ".join(f"`{s}`" for s in config["photon_solvers"]) + "; in the original study's setting (the stack "
        "`A L` of the truth, model-consistent and noise-free, declared so): "
        + ", ".join(f"`{s}`" for s in config.get("synth_solvers", ())) + ". `tv` is not run here: at 512 px and five "
        "planes one solve took 338 s against 57 s for `gd` (shared 2-core machine). " + times_sentence(rows) + "\n",
        gd_sentence(config, rows), rules_sentence(rows),
        "![max RE against N](planes.png)\n"]
    for suffix, label in DATA.items():
        summary["fits" + suffix] = fits(rows, suffix)
    solved = [r for r in rows if r["solver"] != "trivial"]
    md += ["## Fitted max RE(N) - max RE(N_max) = a N^-b (95 % interval of b)\n",
           "| data | solver | rule | N_max | max RE(N_max) | a | b [95 % CI] | R^2 |", "|---|---|---|---|---|---|---|---|"]
    for suffix, label in DATA.items():
        for key, fit in summary["fits" + suffix].items():
            solver, rule = key.split("/")
            md.append(f"| {label} | {solver} | {rule} | {fit['offset_count']} | {fit['max_re'][-1]:.4f} | "
                      + ("- | no fit | - |" if "no_fit" in fit else
                         f"{fit['a']:.3g} | {_ci(fit)} | {fit['r2']:.3f} |"))
    summary["agreement"] = agreement(summary)
    md += ["", agreement_sentence(summary["agreement"])]
    real = photoreal(config)
    if real is not None:
        save_figure(real[0], directory / "photoreal.png")
        summary["photoreal"] = real[1]
        md += ["", *photoreal_lines(real[1], heading="## The original study's photoreal figure (Fig. 4b-e)",
                                    chosen=f"the scene's own design, solved in {real[1]['solve_seconds']:.3g} s")]
    _plot_counts(rows, summary, directory / "planes.png")
    for suffix, label in DATA.items():
        name = f"re_depth{suffix}.png"
        _plot_depths([r for r in solved if f"re{suffix}" in r], suffix, label, floor, directory / name)
        md += ["", f"## RE against depth, {label}\n", f"![RE against depth]({name})\n"]
    photons = [r for r in solved if "max_re_photons" in r and "max_re_trivial_photons" in r]
    worse = [r for r in photons if r["max_re_photons"] >= r["max_re_trivial_photons"]]
    md += ["", "## Every point\n",
           f"`floor`: the noise floor of the truth each design is scored against (the shared truth's max RE "
           f"{floor:.4f}, or its own with `own_truths`): a perfect reconstruction scores about "
           f"sqrt(RE^2 + floor^2). {len(worse)} of {len(photons)} photon-budget point(s) score no better than the "
           "trivial baseline (every view S_ref / w_ref of the same stack; its rows are `trivial`). Runs at the "
           f"photon budget: {', '.join(config['photon_solvers'])} (and the baseline). Seconds: one solve on one "
           "worker (of two sharing the machine).\n",
           truth_limited_sentence(floor) + "\n",
           markdown_table([truth_limited([{**r, "floor": f}], f, ("max_re", "max_re_photons"))[0] for r in rows
                           for f in [floor_value(config["render_data"], design=(r["rule"], r["planes"]))[0]]],
                          ["rule", "planes", "solver", "weighting", "max_re", "mean_re", "floor", "max_re_trivial",
                           "max_re_photons", "mean_re_photons", "max_re_trivial_photons", "max_re_synth",
                           "max_re_trivial_synth", "truth_limited", "seconds", "seconds_photons"],
                          formats={k: ".4f" for k in ("max_re", "mean_re", "floor", "max_re_trivial", "max_re_photons",
                                                      "mean_re_photons", "max_re_trivial_photons", "max_re_synth",
                                                      "max_re_trivial_synth")}
                          | {"seconds": ".1f", "seconds_photons": ".1f"})]
    write_report(directory, NAME, config, rows, summary, "\n".join(md))
    return summary


def agreement(summary: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Per solver and rule fitted on several data: the exponents ``b`` with their intervals, and whether they agree.

    Two data agree when their 95 % intervals of ``b`` overlap; a datum without a fit or
    an interval is left out of the verdict (and listed as such).
    """
    out: dict[str, dict[str, Any]] = {}
    keys = dict.fromkeys(k for suffix in DATA for k in summary["fits" + suffix])
    for key in keys:
        fitted = {suffix: summary["fits" + suffix].get(key) for suffix in DATA}
        intervals = {suffix: f["b_ci"] for suffix, f in fitted.items() if f and "no_fit" not in f and f.get("b_ci")}
        if len(intervals) < 2:
            continue
        low, high = max(ci[0] for ci in intervals.values()), min(ci[1] for ci in intervals.values())
        out[key] = {"b": {suffix: fitted[suffix]["b"] for suffix in intervals}, "b_ci": intervals,
                    "agree": bool(low <= high), "without_interval": [s for s in DATA if s not in intervals]}
    return out


def agreement_sentence(entries: dict[str, dict[str, Any]]) -> str:
    """Where the data agree on the law's exponent and where they part, and the likely reason."""
    if not entries:
        return "No solver and rule has intervals of b on two data: nothing to compare.\n"
    names = {"": "ray traced", "_photons": "photon budget", "_synth": "original setting"}
    parts = []
    for key, e in entries.items():
        values = ", ".join(f"{names[s]} {b:.2f} [{e['b_ci'][s][0]:.2f}, {e['b_ci'][s][1]:.2f}]" for s, b in e["b"].items())
        parts.append(f"`{key}`: b = {values}: {'the intervals overlap' if e['agree'] else 'they part'}")
    parted = [k for k, e in entries.items() if not e["agree"]]
    why = (" Where they part, the noise decides: the original setting has none, so more planes keep helping, while "
           "the ray-traced and photon-budget stacks reach their noise (Monte Carlo, detector) after a few planes and "
           "the law flattens (`gd` has no regulariser to stop at it)." if parted else "")
    return "Exponents on the three data: " + "; ".join(parts) + "." + why + "\n"


def _plot_counts(rows: list[dict[str, Any]], summary: dict[str, Any], path: Path) -> None:
    fig = new_figure(6 * len(DATA), 5)
    colours = dict(zip(dict.fromkeys(r["solver"] for r in rows), ("tab:green", "tab:blue", "tab:purple", "tab:red",
                                                                  "tab:olive", "tab:cyan", "tab:orange")))
    for j, (suffix, label) in enumerate(DATA.items()):
        ax = fig.add_subplot(1, len(DATA), j + 1)
        for key, fit in summary["fits" + suffix].items():
            solver, rule = key.split("/")
            style = "o-" if rule == "fourier" else "s--"
            ax.plot(fit["counts"], fit["max_re"], style, color=colours[solver], label=f"{solver}, {rule}, b = {_ci(fit)}")
            if "no_fit" not in fit:
                grid = np.linspace(min(fit["counts"]), max(fit["counts"]), 60)
                ax.plot(grid, fit["max_re"][-1] + fit["a"] * grid ** -fit["b"], "-", color=colours[solver], lw=0.6)
        ax.set_xscale("log")
        if suffix != "_synth":  # A L of the truth is scored against that truth: its noise is no floor there
            mark_truth_floor(ax, summary.get("floor_max_re"), limited_factor=TRUTH_LIMITED_FACTOR)
        ax.set_xlabel("number of planes N")
        ax.set_ylabel("maximum refocusing error")
        counts = sorted({r["planes"] for r in rows})
        ax.set_xticks(counts, [str(n) for n in counts])
        ax.set_xticks([], minor=True)  # the log axis' own minor labels ("6 x 10^0") would sit among the counts
        ax.set_title(label, fontsize=9)
        ax.legend(fontsize=6, title="thin: max RE(N_max) + a N^-b", title_fontsize=7)
    save_figure(fig, path)


def _plot_depths(rows: list[dict[str, Any]], suffix: str, label: str, floor: float, path: Path) -> None:
    """One panel per rule and solver, one curve per N: the form of the original study's figure."""
    panels = list(dict.fromkeys((r["rule"], r["solver"]) for r in rows))
    columns = len(dict.fromkeys(s for _, s in panels))
    lines = -(-len(panels) // columns)
    fig = new_figure(4.5 * columns, 3.6 * lines)
    counts = sorted({r["planes"] for r in rows})
    cmap = colormaps["viridis"]
    for k, (rule, solver) in enumerate(panels):
        ax = fig.add_subplot(lines, columns, k + 1)
        for r in sorted((r for r in rows if (r["rule"], r["solver"]) == (rule, solver)), key=lambda r: r["planes"]):
            ax.plot(r["depths"], r[f"re{suffix}"], color=cmap(counts.index(r["planes"]) / max(len(counts) - 1, 1)),
                    lw=1, label=f"N = {r['planes']}")
        if suffix != "_synth":
            mark_truth_floor(ax, floor, limited_factor=TRUTH_LIMITED_FACTOR)
        ax.set_title(f"{solver}, {rule} planes", fontsize=9)
        ax.set_xlabel("object distance [m]")
        ax.set_ylabel("refocusing error")
        ax.legend(fontsize=6, ncol=2)
    fig.suptitle(label, fontsize=9)
    save_figure(fig, path)


STUDY = Study(NAME, configure, points, task, report, prepare=prepare)
