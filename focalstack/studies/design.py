r"""``design``: the optimised plane placement of ``focalstack design --optimise`` checked by ray tracing.

Issue 20, item 4. On scenes the expected-error model (:mod:`focalstack.design.expected_error`) was not
developed on (it was developed on ``disks``): the ``room``, ``disks-far`` (the disks scene's two disks
moved to 1.2 m and 2.6 m, the far half of the working range, where the disks were at 0.47 m and 0.65 m)
and ``disks-spread`` (three disks at 0.35 m, 0.9 m and 2.4 m: both ends and the middle), each at study size, with ``N`` planes and a photon budget ``P``:

1. the truth light field is ray traced once and the stack of the Fourier rule's ``N`` planes
   (:mod:`focalstack.studies.renders`); that stack with the detector noise of ``P`` (seed
   ``pilot_seed``) is the **pilot** stack, from which :meth:`ScenePrior.from_stack` learns the prior
   (the ``--from-stack`` path of ``focalstack design``);
2. :func:`~focalstack.design.optimise.optimise_planes` places the ``N`` planes for the **flat** prior
   (none: flat over the working range in 1/z) and for the **pilot** prior, at the same ``N`` and ``P``;
   each optimised design is ray traced into the cache (an :func:`~focalstack.studies.renders.explicit_design`),
   its stack and its truth, the light field on its own reference plane (``own_truths``). The truth resampled
   there instead lay 0.0108 max RE from that light field on the disks-far optima, of which the two renders'
   floors (0.0038 and 0.0058) explain 0.0069: the resampling's own 0.008 counted against the optima alone;
3. every design's stack gets the detector noise of ``P`` (seed ``seed``, another draw than the pilot's)
   and is reconstructed by the pipeline's default solver (:func:`focalstack.studies.problems.solve`),
   scored by its max RE over the working range against the truth (**measured**);
4. where a target is missed, the report says why, measured (:func:`misses`): the same stack with the
   estimator changed (the pilot's layer weights held, its EM run to convergence: :func:`error_parts`), the
   error split as the model splits its prediction, and the design on the model's own data
   (:func:`model_data`: ``W A L`` of its truth with the same noise, no model error). On the full configuration
   the optimised designs meet the pilot prior's targets on the model's own data (0.77x, 0.83x, 0.84x the rule)
   and on the ray-traced stacks meet "never 5 % worse" but reach 0.85x on the room only (0.79x, 1.04x, 0.94x):
   the forward model's error against ray tracing on the optimised designs, not the optimiser's search, is what
   the misses measure.

Two predictions per design and prior: ``predicted``, the number the optimiser minimised (detector noise
of ``P`` only, the model's grid), and ``predicted_stack``, the model given what the reconstruction sees
(the stack's per-plane noise, Monte Carlo included, as :func:`focalstack.recon.weighting.plane_noise`
estimates it, on the stack's pixel grid), combined with the truth's own noise floor in quadrature as in
``tests/design/test_agreement.py``. The rule's stack is one render, scored once; its prediction is made
under each prior. The tolerance of a fabricated stack is predicted only (measuring it would cost a render
per draw): ``draws`` random perturbations of the optimised distances by ``N(0, sigma^2)`` per plane for
each ``sigma`` of ``tolerances`` (re-ordered; a plane may leave the image range, as a misplaced one would), their predicted max RE against
the unperturbed design's.

The optimiser runs with its default minimum gap (``min_gap`` ``None``:
:func:`~focalstack.design.optimise.distinct_image_gap`, at which no two planes record the same image; 51 um
on the room's camera at 64 px, 235 um on the disks scenes'). With a gap of 10 um instead, the disks' optima
put two or three planes at that gap, planes :func:`~focalstack.design.sampling.check_design` reports as
recording the same image, and measured 1.25x to 1.57x the rule's max RE (the model's gains there were in
the finite field it does not model, ``bench/design_gap.py``); with none (a gap of
:data:`~focalstack.placement.MIN_PLANE_GAP`) two of the room's three planes were a few nanometres apart.
"""

from __future__ import annotations

import json
import warnings
from dataclasses import replace
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from focalstack.design.expected_error import ScenePrior, expected_error_of_stack
from focalstack.design.optimise import optimise_planes, predict
from focalstack.design.sampling import MIN_BLUR_SEPARATION_PX
from focalstack.files import FocalStack, read_stack
from focalstack.lightfield.products import luminance
from focalstack.noise import MC_VARIANCE_KEY, NoiseModel, add_noise
from focalstack.recon.history import SolverWarning
from focalstack.recon.layers import layers_to_lightfield
from focalstack.recon.metrics import TRUTH_LIMITED_FACTOR
from focalstack.recon.priors import finite_field_mean, problem_fit
from focalstack.recon.reconstruct import problem as weighted_problem
from focalstack.recon.reconstruct import trivial_lightfield
from focalstack.recon.registry import DEFAULT_SOLVER
from focalstack.recon.resample import to_reference_grid
from focalstack.recon.weighting import plane_noise
from focalstack.studies.problems import make_problem, noisy_focal_stack, problem_point, solve
from focalstack.studies.renders import (
    RenderSpec,
    describe,
    ensure_stack,
    ensure_truth,
    explicit_design,
    floor_value,
)
from focalstack.studies.study import Study, study_scene
from focalstack.studies.summary import config_lines, markdown_table, render_data_sentence, write_report

NAME = "design"
PRIORS = ("flat", "pilot")
#: The designs of every scene: the rule's, and the optimum under each prior.
DESIGNS = ("rule", *PRIORS)
#: Item 4's targets on the optimum's max RE over the rule's, per prior (the pilot's on two scenes of three), and
#: the most the pilot prior's optimum may lose on any scene.
TARGETS = {"pilot": 0.85, "flat": 1.0}
PILOT_WORST = 1.05
#: The variants of the default solve :func:`error_parts` measures beside it, in the report's table.
SOLVE_VARIANTS = ("extended", "pilot_weights", "converged_em")


def configure(quick: bool, **options: Any) -> dict[str, Any]:
    """Full: 64 px, 5 x 5 views, 5 planes, stacks at 2048 spp; quick: 24 px, 3 x 3 views, 3 planes, 4 spp (minutes).

    The full stacks' Monte Carlo noise must stay below the detector noise of ``photons`` that the optimiser
    designs for: at 16 spp the room's reference plane carried 5.5 times the detector's sigma of 1000 photons,
    and the model given the stacks' real noise predicted the optimised designs at 1.0 to 1.3 times the rule's,
    as they measured (the study then compared the Monte Carlo noise, the same for every design). At 2048 spp
    it is about half the detector's sigma on every scene's reference plane and under a tenth on the others.
    """
    config = {"scenes": ["room", "disks-far", "disks-spread"], "resolution": 24 if quick else 64, "views": 3 if quick else 5,
              "spp": 4 if quick else 2048, "lightfield_spp": 16 if quick else 256, "render_seed": 0,
              "truth_extra_margin": 4 if quick else 8, "own_truths": True, "planes": 3 if quick else 5,
              "photons": 1000.0, "min_gap": None,
              "read_noise": 0.0, "seed": 0, "pilot_seed": 1, "tolerances": [10e-6, 50e-6],
              "draws": 8 if quick else 32}
    config.update({k: v for k, v in options.items() if v is not None and k in config})
    return config


def spec_of(config: dict[str, Any], scene: str) -> RenderSpec:
    return RenderSpec(scene, int(config["resolution"]), int(config["views"]), int(config["spp"]),
                      int(config["lightfield_spp"]), int(config["render_seed"]), int(config["truth_extra_margin"]),
                      bool(config["own_truths"]))


@lru_cache(maxsize=4)
def pilot_prior(renders: str, spec: RenderSpec, planes: int, photons: float, read_noise: float,
                seed: int) -> ScenePrior:
    """The prior learned from the pilot stack: the rule's rendered stack with the detector noise of ``photons``."""
    stack = read_stack(ensure_stack(renders, spec, "fourier", planes))
    if stack.channels > 1:
        stack = replace(stack, data=luminance(stack.data, stack.channels))
    noisy = add_noise(replace(stack, data=np.maximum(stack.data, 0.0)), NoiseModel(photons, read_noise, seed))
    return ScenePrior.from_stack(noisy)


def prior_of(config: dict[str, Any], scene: str, name: str) -> ScenePrior:
    if name == "flat":
        return ScenePrior()
    return pilot_prior(config["renders"], spec_of(config, scene), int(config["planes"]), float(config["photons"]),
                       float(config["read_noise"]), int(config["pilot_seed"]))


def base_camera(config: dict[str, Any], scene: str):
    """The scene's camera at study size (its planes are replaced by each design)."""
    return study_scene(scene, resolution=int(config["resolution"]), views=int(config["views"])).camera


def sensitivity(camera, distances, prior: ScenePrior, config: dict[str, Any], base_max_re: float) -> list[dict]:
    """Predicted max RE of random perturbations of ``distances`` (module docstring), per tolerance."""
    rng = np.random.default_rng(int(config["seed"]))
    out = []
    for sigma in config["tolerances"]:
        values = []
        for _ in range(int(config["draws"])):
            d = np.sort(np.asarray(distances) + rng.normal(0.0, sigma, len(distances)))
            values.append(predict(camera, d, prior, photons=config["photons"], read_noise=config["read_noise"]).max_re)
        v = np.array(values)
        out.append({"sigma_m": float(sigma), "mean_max_re": float(v.mean()), "worst_max_re": float(v.max()),
                    "mean_ratio": float(v.mean() / base_max_re), "worst_ratio": float(v.max() / base_max_re)})
    return out


def prepare(config: dict[str, Any], renders: Path) -> dict[str, Any]:
    """Per scene: the truth, the rule's stack (the pilot), the optimised designs of each prior and their stacks."""
    out: dict[str, Any] = {}
    config = {**config, "renders": str(renders)}
    n = int(config["planes"])
    for scene in config["scenes"]:
        spec = spec_of(config, scene)
        ensure_truth(renders, spec, floor="predicted")
        ensure_stack(renders, spec, "fourier", n)
        cam = base_camera(config, scene)
        designs: dict[str, Any] = {}
        for name in PRIORS:
            prior = prior_of(config, scene, name)
            result = optimise_planes(cam, n, prior, photons=config["photons"], read_noise=config["read_noise"],
                                     min_gap=config["min_gap"], progress=False)
            rule_key, count = explicit_design(result.distances)
            ensure_stack(renders, spec, rule_key, count)
            designs[name] = {"distances": result.distances.tolist(), "rule_distances": result.rule_distances.tolist(),
                             "min_gap": result.constraints["min_gap"],
                             "predicted": result.optimised.max_re, "rule_predicted": result.rule.max_re,
                             "evaluations": result.evaluations, "rule": rule_key,
                             "prior": prior.depth.source if prior.depth is not None else "flat",
                             "sensitivity": sensitivity(cam, result.distances, prior, config, result.optimised.max_re)}
        data = describe(renders, spec, [["fourier", n], *[[d["rule"], n] for d in designs.values()]])
        out[scene] = {"designs": designs, "data": data}
    return out


def points(config: dict[str, Any]) -> list[dict[str, Any]]:
    common = {k: config[k] for k in ("resolution", "views", "spp", "lightfield_spp", "render_seed",
                                     "truth_extra_margin", "own_truths", "renders", "photons", "read_noise", "seed",
                                     "planes",
                                     "pilot_seed")}
    out = []
    for scene in config["scenes"]:
        designs = config["render_data"][scene]["designs"]
        for design in DESIGNS:
            rule = "fourier" if design == "rule" else designs[design]["rule"]
            out.append(problem_point(scene=scene, source="render", rule=rule, design=design, **common))
    return out


def weighted_prior_problem(noisy: FocalStack, before: FocalStack, *, margin: int | None = None):
    """The problem ``prior`` solves for ``noisy`` (:func:`~focalstack.recon.reconstruct.problem`) and the data of
    ``before`` (the same stack before its detector noise) weighted as ``noisy``'s are, on the reference grid:
    ``(problem, clean)``."""
    _, (prob, *_), record = weighted_problem(noisy, margin=margin)
    weights = np.asarray(record["data_weights"])[:, None, None]
    return prob, np.asarray(to_reference_grid(before).data, dtype=np.float64) * weights


def held_prior_fit(noisy: FocalStack, before: FocalStack, *, margin: int | None = None):
    """``prior``'s fit of ``noisy`` (:func:`~focalstack.recon.priors.problem_fit`, the registry's settings) and the
    data of ``noisy`` and of ``before`` (:func:`weighted_prior_problem`): ``(fit, data, clean)``. Held, the fit is a
    linear map of the data (:meth:`~focalstack.recon.priors.PriorFit.for_data`)."""
    prob, clean = weighted_prior_problem(noisy, before, margin=margin)
    return problem_fit(prob), prob.data, clean


def with_layer_weights(fit, scene: ScenePrior):
    """``prior``'s fit with the layer weights of ``scene`` (its depth prior on the fit's layers, scaled to the
    fit's total) in place of those it learned, the rest held: the reconstruction a design made for ``scene``
    assumes."""
    cam = fit.basis.operator.camera
    weights = scene.depth_prior(cam).layer_weights(cam, fit.basis.disparities)
    return replace(fit, weights=weights / weights.sum() * fit.weights.sum())


#: EM steps of :func:`error_parts`' ``converged_em``. Measured on the full study's stacks (64 px, 2048 spp): the
#: max RE at 150, 300 and 600 steps agree within 0.0002 on the rule's and the optima's of disks-far and
#: disks-spread, where the default's 12 steps leave up to 0.007 (the disks-far pilot optimum: 0.0322 at 12 steps,
#: 0.0265 at 40, 0.0251 at 300); the negative log evidence still falls by about 10 a hundred steps there.
CONVERGED_EM_STEPS = 300


def error_parts(problem, stack, solved: np.ndarray, *, layer_prior: ScenePrior | None = None) -> dict[str, float]:
    """The max RE of ``prior``'s reconstruction split as the model splits its prediction
    (:attr:`~focalstack.design.expected_error.ExpectedError.signal_re`, ``noise_re_of``): with its fit to
    ``stack`` held (the posterior mean is then a linear map of the data, to the tolerance of its solve), applied
    to the stack before its detector noise (``signal``: what the reconstruction loses of the truth, with the
    render's Monte Carlo noise, the model error and the truth's own noise) and to that noise alone (``noise``),
    both weighted as the noisy stack is. ``consistency``: how far the held fit's reconstruction of ``stack`` lies
    from ``solved``, the default solve's light field (max abs difference over its max abs: zero where the split
    is of that solve). ``extended``: the max RE of the same fit's closed form of the stack extended by its edges
    (``prior``'s ``field="extended"``, which reads the extension as data). With ``layer_prior``,
    ``pilot_weights``: the max RE of the default solve with that prior's layer weights in place of those the fit
    learned from ``stack`` (the spectrum and noise it learned held): the reconstruction the design was optimised
    for, whose prior is the pilot's. ``converged_em``: the max RE of the default solve whose empirical Bayes runs
    :data:`CONVERGED_EM_STEPS` EM steps instead of the default's 12 (:data:`~focalstack.recon.priors.PRIOR`):
    what the estimator learns when its EM is not cut short.
    """
    before = replace(problem.focal_stack, data=np.maximum(problem.focal_stack.data, 0.0))
    with warnings.catch_warnings():  # as the default solve does: its warnings are not the split's
        warnings.simplefilter("ignore", SolverWarning)
        prob, clean = weighted_prior_problem(stack, before, margin=problem.operator.margin)
        fit, data = problem_fit(prob), prob.data

        def light_field(f, y: np.ndarray) -> np.ndarray:   # the finite-field posterior mean of fit f on data y
            return layers_to_lightfield(f.basis, finite_field_mean(f, y)[0])

        whole, signal, noise = (light_field(fit, y) for y in (data, clean, data - clean))
        parts = {"signal": problem.max_re(signal), "noise": problem.max_re(problem.truth + noise),
                 "consistency": float(np.abs(whole - solved).max() / max(np.abs(solved).max(), np.finfo(float).tiny)),
                 "extended": problem.max_re(fit.for_data(data).lightfield)}
        if layer_prior is not None:
            parts["pilot_weights"] = problem.max_re(light_field(with_layer_weights(fit, layer_prior), data))
        parts["converged_em"] = problem.max_re(light_field(problem_fit(prob, iterations=CONVERGED_EM_STEPS), data))
    return parts


def task(point: dict[str, Any]) -> dict[str, Any]:
    problem = make_problem(point)
    stack = noisy_focal_stack(problem, point["photons"], read_noise=point["read_noise"], seed=point["seed"])
    run = solve(problem, DEFAULT_SOLVER, stack=stack, curve="none")
    parts = error_parts(problem, stack, run["x"], layer_prior=prior_of(point, point["scene"], "pilot"))
    spec = spec_of(point, point["scene"])
    design = [point["rule"], point["planes"]]
    floor, _ = floor_value(describe(point["renders"], spec, [design]), design=design)
    noise = plane_noise(stack).sigma ** 2
    # each plane's share of Monte Carlo noise in the variance the model is given: it stays in the measured signal part
    monte_carlo = np.clip(np.asarray(stack.provenance.get(MC_VARIANCE_KEY, np.zeros(noise.size))) / noise, 0.0, 1.0)
    predicted, predicted_parts = {}, {}
    for name in PRIORS:
        result = expected_error_of_stack(stack, prior_of(point, point["scene"], name), depths=problem.depths)
        predicted[name] = float(np.hypot(result.max_re, floor))
        signal = np.hypot(result.signal_re, result.noise_re_of(monte_carlo)).max()
        predicted_parts[name] = {"signal": float(np.hypot(signal, floor)),
                                 "noise": float(result.noise_re_of(1.0 - monte_carlo).max())}
    trivial = problem.max_re(trivial_lightfield(stack, margin=problem.operator.margin).data)
    return {"solver": DEFAULT_SOLVER, "max_re": run["max_re"], "trivial_max_re": trivial, "mean_re": run["mean_re"],
            "re": run["re"],
            "depths": problem.depths.tolist(), "plane_distances": problem.camera.plane_distances.tolist(),
            "floor_max_re": floor, "predicted_stack": predicted, "predicted_parts": predicted_parts,
            "measured_parts": parts, "model_data": model_data(point), "seconds": run["seconds"]}


def model_data(point: dict[str, Any]) -> dict[str, Any]:
    """The design on the model's own data: the stack ``W A L`` of its ray-traced truth (the analytic forward model,
    its open cells: no model error) with the same detector noise, reconstructed by the default solver and scored
    against that truth, which is its exact answer (no floor), beside the trivial light field of that stack (every view
    its S_ref / w_ref) and the model's prediction for that stack per prior. Where the ray-traced stacks miss the
    prediction and these do not, the forward model's error against ray tracing on that design is the difference."""
    problem = make_problem({**point, "stack": "synth"})
    stack = noisy_focal_stack(problem, point["photons"], read_noise=point["read_noise"], seed=point["seed"])
    run = solve(problem, DEFAULT_SOLVER, stack=stack, curve="none")
    return {"max_re": run["max_re"],
            "trivial_max_re": problem.max_re(trivial_lightfield(stack, margin=problem.operator.margin).data),
            "predicted": {name: expected_error_of_stack(stack, prior_of(point, point["scene"], name),
                                                        depths=problem.depths).max_re for name in PRIORS}}


def comparison(config: dict[str, Any], rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per scene and prior: the rule's and the optimum's predicted and measured max RE, and their ratios."""
    by = {(r["scene"], r["design"]): r for r in rows}
    out: dict[str, Any] = {}
    for scene in config["scenes"]:
        designs = config["render_data"][scene]["designs"]
        out[scene] = {}
        for prior in PRIORS:
            rule, opt = by.get((scene, "rule")), by.get((scene, prior))
            if rule is None or opt is None:
                continue
            d = designs[prior]
            entry = {design: {"distances": distances, "predicted": predicted,
                              "predicted_stack": row["predicted_stack"][prior], "measured": row["max_re"],
                              "trivial": row["trivial_max_re"], "predicted_parts": row["predicted_parts"][prior],
                              "measured_parts": row["measured_parts"], "floor": row["floor_max_re"],
                              "model_measured": row["model_data"]["max_re"],
                              "model_trivial": row["model_data"]["trivial_max_re"],
                              "model_predicted": row["model_data"]["predicted"][prior]}
                     for design, row, distances, predicted in (
                         ("rule", rule, d["rule_distances"], d["rule_predicted"]),
                         ("optimised", opt, d["distances"], d["predicted"]))}
            entry["sensitivity"] = d["sensitivity"]
            entry["min_gap"] = d["min_gap"]
            entry["ratio_predicted"] = d["predicted"] / d["rule_predicted"]
            entry["ratio_predicted_stack"] = entry["optimised"]["predicted_stack"] / entry["rule"]["predicted_stack"]
            entry["ratio_measured"] = opt["max_re"] / rule["max_re"]
            for key in ("model_measured", "model_predicted"):
                entry[f"ratio_{key}"] = entry["optimised"][key] / entry["rule"][key]
            for key in SOLVE_VARIANTS:
                entry[f"ratio_{key}"] = (entry["optimised"]["measured_parts"][key]
                                         / entry["rule"]["measured_parts"][key])
            out[scene][prior] = entry
    return out


def verdicts(summary: dict[str, Any], key: str = "ratio_measured") -> dict[str, Any]:
    """Item 4's targets on the ratios ``key`` (the ray-traced stacks' measured ones by default;
    ``ratio_model_measured``: the model's own data's): pilot prior at most 0.85x on two scenes and never 5 % worse;
    flat prior at most 1x (matches or beats the rule)."""
    pilot = [s["pilot"][key] for s in summary.values() if "pilot" in s]
    flat = [s["flat"][key] for s in summary.values() if "flat" in s]
    return {"pilot_at_most_0.85": sum(r <= TARGETS["pilot"] for r in pilot), "pilot_scenes": len(pilot),
            "pilot_never_5pc_worse": bool(all(r <= PILOT_WORST for r in pilot)),
            "flat_matches_or_beats": bool(all(r <= TARGETS["flat"] for r in flat)), "flat_ratios": flat,
            "pilot_ratios": pilot}


def spacing_verdict(ray_traced: float, model_data: float) -> str:
    """Whether the flat prior's optimum beats the rule (ratios below 1), and by how much, on the ray-traced stacks
    and on the model's own data."""
    beaten = [f"by {100 * (1 - r):.0f} % {where}" for r, where in ((ray_traced, "ray traced"),
                                                                   (model_data, "on the model's data")) if r < 1]
    return "the rule is beaten " + " and ".join(beaten) if beaten else "the rule is not beaten"


def verdict_sentence(v: dict[str, Any]) -> str:
    """Item 4's targets as the report states them, for one :func:`verdicts`."""
    def ratios(values: list[float]) -> str:
        return ", ".join(f"{r:.3f}" for r in values)

    return (f"with the pilot prior the optimum is at most 0.85x the rule on {v['pilot_at_most_0.85']} of "
            f"{v['pilot_scenes']} scene(s) (target: two of three), never more than 5 % worse: "
            f"{'yes' if v['pilot_never_5pc_worse'] else 'no'} (ratios {ratios(v['pilot_ratios'])}); with the flat "
            f"prior it matches or beats the rule on every scene: {'yes' if v['flat_matches_or_beats'] else 'no'} "
            f"(ratios {ratios(v['flat_ratios'])})")


#: Item 1's agreement of the predicted with the measured max RE: rank correlation and largest relative error.
AGREEMENT_SPEARMAN, AGREEMENT_ERROR = 0.8, 0.3


def agreement(summary: dict[str, Any]) -> dict[str, Any]:
    """Per prior, over every scene's rule and optimised design: the Spearman correlation of ``predicted_stack``
    with ``measured``, the largest ``|predicted / measured - 1|``, and whether both meet item 1's bounds."""
    from scipy.stats import spearmanr

    out = {}
    for prior in PRIORS:
        pairs = [(s[prior][d]["predicted_stack"], s[prior][d]["measured"]) for s in summary.values() if prior in s
                 for d in ("rule", "optimised")]
        if len(pairs) < 3:
            continue
        p, m = np.array(pairs).T
        rho, error = float(spearmanr(p, m).statistic), float(np.max(np.abs(p / m - 1)))
        out[prior] = {"designs": len(pairs), "spearman": rho, "largest_error": error,
                      "met": bool(rho >= AGREEMENT_SPEARMAN and error <= AGREEMENT_ERROR)}
    return out


def flat_optimum_seen_by_pilot(rows: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Per scene, the flat prior's optimum over the rule as the pilot prior predicts it (each with its stack's own
    noise) and as measured: whether the model, told the scene, foresees what the flat optimum does on it."""
    by = {(r["scene"], r["design"]): r for r in rows}
    return {scene: {"predicted": by[scene, "flat"]["predicted_stack"]["pilot"]
                    / by[scene, "rule"]["predicted_stack"]["pilot"],
                    "measured": by[scene, "flat"]["max_re"] / by[scene, "rule"]["max_re"]}
            for scene, design in by if design == "rule" and (scene, "flat") in by}


def extended_rows(compared: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per scene and prior: the rule's and the optimum's max RE with the default solve and with the
    same fit's closed form of the stack extended by its edges, and the optimum over the rule for each."""
    rows = []
    for scene, priors in compared.items():
        for prior, e in priors.items():
            default = [e[d]["measured"] for d in ("rule", "optimised")]
            row = {"scene": scene, "prior": prior, "rule": default[0], "optimised": default[1],
                   "ratio": default[1] / default[0]}
            for key in SOLVE_VARIANTS:
                row |= {f"{d}_{key}": e[d]["measured_parts"][key] for d in ("rule", "optimised")}
                row[f"ratio_{key}"] = e[f"ratio_{key}"]
            rows.append(row)
    return rows


def trivial_sentence(compared: dict[str, Any]) -> str:
    """How many of the model's-data solves (one per scene and design) score no better than their trivial light
    field, and which."""
    solves = {(scene, design if design == "rule" else prior): e[design] for scene, priors in compared.items()
              for prior, e in priors.items() for design in ("rule", "optimised")}
    lost = [f"{scene} {design} ({x['model_measured']:.4f} against {x['model_trivial']:.4f})"
            for (scene, design), x in solves.items() if x["model_measured"] >= x["model_trivial"]]
    return (f"{len(lost)} of {len(solves)} solves on the model's data score no better than their trivial light field"
            + (f": {', '.join(lost)}." if lost else "."))


def model_rows(compared: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per scene and prior: the rule's and the optimum's max RE on the model's own data
    (:func:`model_data`), measured and predicted, and the optimum over the rule of each, beside the ray-traced
    stacks' ratios."""
    return [{"scene": scene, "prior": prior,
             **{f"{design}_{key}": e[design][f"model_{key}"] for design in ("rule", "optimised")
                for key in ("measured", "predicted", "trivial")},
             "ratio_measured": e["ratio_model_measured"], "ratio_predicted": e["ratio_model_predicted"],
             "ray_traced_measured": e["ratio_measured"], "ray_traced_predicted": e["ratio_predicted_stack"]}
            for scene, priors in compared.items() for prior, e in priors.items()]



def misses(compared: dict[str, Any],
           seen_by_pilot: dict[str, dict[str, float]] | None = None) -> list[dict[str, Any]]:
    """Why each scene and prior that misses its target (:data:`TARGETS`) does, measured.

    Each entry: the optimum over the rule as the optimiser predicted it (``optimised_for``), as the model predicts
    it given the stacks (``predicted``; ``foreseen`` where that misses the target too: the stacks' Monte Carlo
    noise and the truths' floors are what the optimiser does not see) and measured; with the estimator changed
    (``pilot_weights``, ``converged_em``; ``estimator`` where one of them meets the target); per part of the error
    (``signal``, ``noise``) the measured over the predicted on each design, and ``shift``, the optimum's over the
    rule's of that: the factor by which the part moved the measured ratio from the predicted one (1: the part is
    predicted alike on both designs), the larger in ``|log|`` being ``cause``; and the ratio on the model's own
    data (:func:`model_data`: ``model_measured``, ``model_predicted``), ``model_met`` where it meets the target: the
    miss is then the forward model's error against ray tracing. For the flat prior, with ``seen_by_pilot``
    (:func:`flat_optimum_seen_by_pilot`), ``scene_predicted``: its optimum over the rule as the model predicts it
    told the scene (the pilot prior), ``scene_foreseen`` where that misses the target too: the scene is not spread
    evenly over 1/z, as the flat prior assumes."""
    out = []
    for scene, priors in compared.items():
        for prior, e in priors.items():
            if e["ratio_measured"] <= TARGETS[prior]:
                continue
            variants = {key: e[f"ratio_{key}"] for key in ("pilot_weights", "converged_em")}
            parts = {part: {design: e[design]["measured_parts"][part] / e[design]["predicted_parts"][part]
                            for design in ("rule", "optimised")} for part in ("signal", "noise")}
            for q in parts.values():
                q["shift"] = q["optimised"] / q["rule"]
            out.append({"scene": scene, "prior": prior, "target": TARGETS[prior], "measured": e["ratio_measured"],
                        "optimised_for": e["ratio_predicted"], "predicted": e["ratio_predicted_stack"],
                        "foreseen": bool(e["ratio_predicted_stack"] > TARGETS[prior]), **variants, "parts": parts,
                        "model_measured": e["ratio_model_measured"], "model_predicted": e["ratio_model_predicted"],
                        "model_met": bool(e["ratio_model_measured"] <= TARGETS[prior]),
                        **({"scene_predicted": seen_by_pilot[scene]["predicted"],
                            "scene_foreseen": bool(seen_by_pilot[scene]["predicted"] > TARGETS[prior])}
                           if prior == "flat" and seen_by_pilot and scene in seen_by_pilot else {}),
                        "estimator": bool(min(variants.values()) <= TARGETS[prior]),
                        "cause": max(parts, key=lambda part: abs(np.log(parts[part]["shift"])))})
    return out


def miss_sentence(miss: dict[str, Any]) -> str:
    """One line of the report for one :func:`misses` entry."""
    signal, noise = miss["parts"]["signal"], miss["parts"]["noise"]
    return (f"- {miss['scene']}, {miss['prior']} prior: measured {miss['measured']:.3f}x the rule (target "
            f"{miss['target']:g}x), optimised for {miss['optimised_for']:.3f}x and predicted {miss['predicted']:.3f}x "
            "given the stacks"
            + (": the model given the stacks' own noise and the truths' floors foresees the miss." if miss["foreseen"]
               else ".")
            + (f" Told the scene (the pilot prior) the model predicts this design at {miss['scene_predicted']:.3f}x"
               + (": it foresees the miss, the scene not being spread evenly over 1/z as the flat prior assumes."
                  if miss["scene_foreseen"] else ".") if "scene_predicted" in miss else "")
            + " The estimator: with the pilot's "
            f"layer weights held {miss['pilot_weights']:.3f}x, with its EM run to convergence "
            f"({CONVERGED_EM_STEPS} steps) {miss['converged_em']:.3f}x: "
            + ("the target is met with one of them." if miss["estimator"] else "the target is missed with both.")
            + f" The model: measured over predicted, signal part {signal['rule']:.2f} on the rule and "
              f"{signal['optimised']:.2f} on the optimum, noise part {noise['rule']:.2f} and {noise['optimised']:.2f}; "
              f"the {miss['cause']} part moved the ratio most (by {miss['parts'][miss['cause']]['shift']:.2f}x). "
              f"On the model's own data (each design's `W A L` of its truth, the same noise): measured "
              f"{miss['model_measured']:.3f}x, predicted {miss['model_predicted']:.3f}x"
            + (": the target is met there, so the miss is the forward model's error against ray tracing on these "
               "designs (the disc's layer model, the physical grid's resampling, the render's Monte Carlo noise)."
               if miss["model_met"] else ": the target is missed there too."))


def parts_rows(compared: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per scene, prior and design: the predicted and measured signal and noise parts of the max RE."""
    return [{"scene": scene, "prior": prior, "design": design,
             **{f"{kind}_{part}": e[design][f"{kind}_parts"][part] for kind in ("predicted", "measured")
                for part in ("signal", "noise")}}
            for scene, priors in compared.items() for prior, e in priors.items() for design in ("rule", "optimised")
]


def report(config: dict[str, Any], rows: list[dict[str, Any]], directory: Path) -> dict[str, Any]:
    compared = comparison(config, rows)
    seen = flat_optimum_seen_by_pilot(rows)
    summary: dict[str, Any] = {"scenes": compared, "verdicts": verdicts(compared),
                               "model_data_verdicts": verdicts(compared, "ratio_model_measured"),
                               "agreement": agreement(compared),
                               "flat_optimum_seen_by_pilot": seen,
                               "extended": extended_rows(compared), "misses": misses(compared, seen),
                               "solver": DEFAULT_SOLVER}
    shown = {k: v for k, v in config.items() if k not in ("render_data", "renders")}
    md = ["# The optimised design against the rule, by ray tracing\n", config_lines(shown), ""]
    for scene in config["scenes"]:
        md.append(render_data_sentence(config["render_data"][scene]["data"])[0] + "\n")
    md += [f"Each stack with the detector noise of P = {config['photons']:g} photons (read noise "
           f"{config['read_noise']:g}) reconstructed by the default solver `{DEFAULT_SOLVER}` and scored over "
           f"{len(rows[0]['depths'])} depths. `predicted`: what the optimiser minimised (detector noise only); "
           "`predicted (stack)`: the model given the stack's own noise (Monte Carlo included) and the truth's "
           "noise floor in quadrature; `measured`: the reconstruction against the truth; `trivial`: the light "
           "field whose every view is the stack's S_ref / w_ref, which every reconstruction must beat.\n",
           "The optimiser's minimum gap between planes: " + ", ".join(
               f"{scene} {1e6 * config['render_data'][scene]['designs'][PRIORS[0]]['min_gap']:.1f} um"
               for scene in config["scenes"])
           + (f" (the distinct-image gap: no two planes' defocus blurs within {MIN_BLUR_SEPARATION_PX:g} px)"
              if config["min_gap"] is None
              else " (given)") + ".\n",
           f"A measured error below {TRUTH_LIMITED_FACTOR:g} x the floor of the truth it is scored against is marked "
           "truth-limited.\n",
           "| scene | prior | design | distances [mm] | predicted | predicted (stack) | measured | trivial | "
           "truth floor |",
           "|---|---|---|---|---|---|---|---|---|"]
    table = []
    for scene, priors in compared.items():
        for prior, e in priors.items():
            for design in ("rule", "optimised"):
                x = e[design]
                floor = x["floor"]
                limited = " (truth-limited)" if floor is not None and x["measured"] < TRUTH_LIMITED_FACTOR * floor else ""
                md.append(f"| {scene} | {prior} | {design} | {', '.join(f'{d * 1e3:.4f}' for d in x['distances'])} | "
                          f"{x['predicted']:.4f} | {x['predicted_stack']:.4f} | {x['measured']:.4f}{limited} | "
                          f"{x['trivial']:.4f} | {'-' if floor is None else f'{floor:.4f}'} |")
            md.append(f"| {scene} | {prior} | optimised / rule | | {e['ratio_predicted']:.3f} | "
                      f"{e['ratio_predicted_stack']:.3f} | {e['ratio_measured']:.3f} | | |")
            for s in e["sensitivity"]:
                table.append({"scene": scene, "prior": prior, "sigma_um": s["sigma_m"] * 1e6,
                              "optimised_predicted": e["optimised"]["predicted"], **s})
    v = summary["verdicts"]
    md += ["", f"Targets (issue 20, item 4), measured on the ray-traced stacks: {verdict_sentence(v)}. On the model's "
           f"own data (below: no model error): {verdict_sentence(summary['model_data_verdicts'])}.\n",
           "The flat prior's optimum is the design for a scene spread evenly over 1/z. Told the scene (the pilot "
           "prior), the model predicts it over the rule as: " + "; ".join(
               f"{scene} {r['predicted']:.3f} (measured {r['measured']:.3f})"
               for scene, r in summary["flat_optimum_seen_by_pilot"].items()) + ".\n",
           "Is equal angular spacing optimal without prior information (the original study's claim)? The flat "
           "prior's optimum over the rule, on the ray-traced stacks and on the model's own data: " + "; ".join(
               f"{scene} {e['flat']['ratio_measured']:.3f} and {e['flat']['ratio_model_measured']:.3f} "
               f"({spacing_verdict(e['flat']['ratio_measured'], e['flat']['ratio_model_measured'])})"
               for scene, e in compared.items() if "flat" in e) + ".\n",
           "Agreement of `predicted (stack)` with `measured` over this study's designs of every scene, against "
           "item 1's bounds (Spearman >= 0.8, within 30 %; item 1's own check is `tests/design/test_agreement.py`'s "
           "eight designs per scene: the rule at 2 to 7 planes, uniform, perturbed and clustered): " + "; ".join(
               f"{prior} prior, {a['designs']} designs: Spearman {a['spearman']:.2f}, largest error "
               f"{100 * a['largest_error']:.0f} % ({'met' if a['met'] else 'not met'})"
               for prior, a in summary["agreement"].items()) + ".\n",
           "## Where the error comes from\n",
           "The max RE over depths of each part of `prior`'s error, measured with its fit to the noisy stack held "
           "(a linear map of the data) on the stack before its detector noise (`signal`: the scene lost, with the "
           "render's Monte Carlo noise, the model error and the truth's floor) and on that noise alone (`noise`), and "
           "predicted alike (`signal`: the model's signal term with the Monte Carlo share of the stack's noise and the "
           "truth's floor in quadrature; `noise`: the detector's share).\n",
           markdown_table(parts_rows(compared), ["scene", "prior", "design", "predicted_signal", "measured_signal",
                                                 "predicted_noise", "measured_noise"],
                          formats={k: ".4f" for k in ("predicted_signal", "measured_signal", "predicted_noise",
                                                      "measured_noise")}),
           "",
           "The default solve (the data only on the stack's pixels, `focalstack.recon.finite_field`) beside the "
           "same fit's closed form of the stack extended by its edges (`prior`'s `field=\"extended\"`, which reads "
           "the extension as data), beside the default solve with the pilot prior's layer weights in place of "
           "those the fit learns from the design's own stack (`pilot_weights`: the reconstruction the optimiser "
           "assumed; the rest of the fit held), and beside the default solve whose EM runs "
           f"{CONVERGED_EM_STEPS} steps instead of 12 (`converged_em`):\n",
           markdown_table(summary["extended"],
                          ["scene", "prior", "rule", "optimised", "ratio",
                           *(f"{d}_{k}" for k in SOLVE_VARIANTS for d in ("rule", "optimised", "ratio"))],
                          formats={k: ".4f" for k in ("rule", "optimised")}
                          | {f"{d}_{k}": ".4f" for k in SOLVE_VARIANTS for d in ("rule", "optimised")}
                          | {"ratio": ".3f"} | {f"ratio_{k}": ".3f" for k in SOLVE_VARIANTS}),
           "",
           "The same designs on the model's own data: each design's stack `W A L` of its ray-traced truth (the "
           "analytic forward model through its open cells, no model error) with the same detector noise, "
           "reconstructed by the default solver and scored against that truth (its exact answer), beside the "
           "model's prediction for that stack and that stack's trivial light field; the ray-traced stacks' ratios "
           f"beside them. {trivial_sentence(compared)}\n",
           markdown_table(model_rows(compared),
                          ["scene", "prior", "rule_measured", "rule_predicted", "rule_trivial", "optimised_measured",
                           "optimised_predicted", "optimised_trivial", "ratio_measured", "ratio_predicted",
                           "ray_traced_measured", "ray_traced_predicted"],
                          formats={f"{d}_{k}": ".4f" for d in ("rule", "optimised")
                                   for k in ("measured", "predicted", "trivial")}
                          | {k: ".3f" for k in ("ratio_measured", "ratio_predicted", "ray_traced_measured",
                                                "ray_traced_predicted")}),
           "",
           "## Why a target is missed\n",
           *([miss_sentence(m) for m in summary["misses"]] or ["Every target is met."]),
           "",
           f"## Plane placement tolerance (predicted, {config['draws']} draws per sigma)\n",
           markdown_table(table, ["scene", "prior", "sigma_um", "optimised_predicted", "mean_max_re", "worst_max_re",
                                  "mean_ratio", "worst_ratio"],
                          formats={"sigma_um": ".0f", "optimised_predicted": ".4f", "mean_max_re": ".4f",
                                   "worst_max_re": ".4f", "mean_ratio": ".3f", "worst_ratio": ".3f"})]
    summary["sensitivity"] = table
    write_report(directory, NAME, config, rows, json.loads(json.dumps(summary)), "\n".join(md))
    return summary


STUDY = Study(NAME, configure, points, task, report, prepare=prepare)
