r"""The problems the studies solve: scenes and light fields, stacks, noise, and the library pipeline's solve.

Light-field sources
-------------------
``"analytic"``
    The light field of a ``disks``-builder scene computed in closed form by
    :func:`focalstack.scenes.analytic.analytic_lightfield` (no Mitsuba: this is what the
    tests use).
``"render"``
    The scene rendered with Mitsuba through :func:`focalstack.render.pipeline.render_scene`
    (any shipped scene, e.g. ``room``; colour is reduced to luminance).

Stacks
------
``"rendered"`` (the default of the ``render`` source)
    The ray-traced stack of the same render as the light field, on the scene's grid
    (``physical`` for the shipped scenes, resampled onto the reference field of view
    with :func:`focalstack.recon.resample.to_reference_grid`): the data a camera would record, so
    the model error of the analytic operator (continuous aperture against its cells,
    Monte Carlo noise, the resampling blur) shows in the score.
``"synth"`` (the default, and the only choice, of the ``analytic`` source)
    ``S = W A L`` from the true light field with the very operator every solver
    inverts: model-consistent data, free of model error (the "inverse crime"). Every
    report labels such points with :data:`STACK_LABELS`
    (:func:`focalstack.studies.summary.data_label`).

The regularisation of every solve is chosen from the data by the library itself
(:func:`focalstack.recon.reconstruct.problem` and
:func:`~focalstack.recon.reconstruct.solve_problem`, see :func:`solve`): the studies
have no choice rule of their own.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field, replace
from functools import lru_cache
from typing import Any, Mapping, Sequence

import numpy as np

from focalstack import checks
from focalstack.camera import Camera, Plane
from focalstack.errors import FocalstackError
from focalstack.files import FocalStack, read_stack
from focalstack.lightfield.products import luminance
from focalstack.noise import NoiseModel, add_noise
from focalstack.provenance import provenance
from focalstack.recon.history import SolverWarning
from focalstack.recon.metrics import refocusing_error_of_images, refocusing_images, sweep_depths
from focalstack.recon.operators import FocalStackOperator
from focalstack.recon.reconstruct import DEFAULT_WEIGHTING, solve_problem
from focalstack.recon.reconstruct import problem as weighted_problem
from focalstack.recon.resample import to_reference_grid
from focalstack.render.pipeline import render_scene
from focalstack.scenes.analytic import analytic_lightfield
from focalstack.studies.renders import RenderSpec, design_truth, ensure_stack
from focalstack.studies.study import study_scene

SOURCES = ("analytic", "render")

#: The stack each light-field source gets when a point names none: a render brings its own ray-traced stack.
DEFAULT_STACK = {"analytic": "synth", "render": "rendered"}

#: What the data of each stack source are, as every report, summary and legend states it.
STACK_LABELS = {"synth": "model-consistent data (no model error)",
                "rendered": "ray-traced stack (model error included)"}

#: Default keys of a problem point: the scene, how its light field is made, and where its stack comes from
#: (``stack=None``: :data:`DEFAULT_STACK` of the source).
PROBLEM_DEFAULTS: dict[str, Any] = {
    "scene": "disks", "source": "analytic", "resolution": 24, "views": 7, "supersample": 3,
    "planes": 5, "rule": "fourier", "layers": 1, "re_depths": 25, "spp": 16, "stack": None,
}


@lru_cache(maxsize=4)
def _rendered(scene_name: str, resolution: int, views: int, planes: int, rule: str, layers: int, spp: int):
    """Render once per worker process and settings (tasks of one sweep share it), on the scene's own grid."""

    scene = study_scene(scene_name, resolution=resolution, views=views, planes=planes, rule=rule, layers=layers,
                        overrides=[f"render.spp={spp}"])
    return scene, render_scene(scene, lightfield=True)


def render_spec(point: Mapping[str, Any]):
    """The :class:`~focalstack.studies.renders.RenderSpec` of a cached-render point (or configuration).

    ``lightfield_spp`` (the truth's) defaults to the stack's ``spp``; ``render_seed`` to 0; ``truth_extra_margin``
    (:attr:`~focalstack.studies.renders.RenderSpec.extra_margin`) to 0; ``own_truths``
    (:attr:`~focalstack.studies.renders.RenderSpec.own_truths`) to false.
    """

    return RenderSpec(point["scene"], int(point["resolution"]), int(point["views"]), int(point["spp"]),
                      int(point.get("lightfield_spp") or point["spp"]), int(point.get("render_seed", 0)),
                      int(point.get("truth_extra_margin", 0)), bool(point.get("own_truths", False)))


def cached_render(point: Mapping[str, Any]):
    """Scene, ray-traced stack (luminance, the camera's grid) and truth on its reference plane of a point
    whose ``renders`` names a render cache (:mod:`focalstack.studies.renders`, filled by the study's
    ``prepare``; a missing stack is rendered now)."""

    spec = render_spec(point)
    rule, count = str(point["rule"]), int(point["planes"])
    stack = read_stack(ensure_stack(point["renders"], spec, rule, count))
    if stack.channels > 1:
        stack = replace(stack, data=luminance(stack.data, stack.channels))
    scene, truth = design_truth(str(point["renders"]), spec, rule, count)
    return scene, stack, truth


@lru_cache(maxsize=2)
def _truth_images(renders: str, spec, rule: str, count: int, re_depths: int) -> np.ndarray:
    """The refocused truth of a cached design, once per worker process (a sweep at full size costs
    as much as several solver iterations, and every solver of a design shares it)."""

    scene, truth = design_truth(renders, spec, rule, count)
    images = refocusing_images(truth.data, scene.camera, depths=sweep_depths(scene.camera, count=re_depths),
                               margin=truth.margin)
    images.setflags(write=False)
    return images


# ---------------------------------------------------------------------- problems
@dataclass
class Problem:
    """A camera, its operator, the true light field and the noise-free stack.

    Attributes
    ----------
    camera : Camera
    operator : FocalStackOperator
        ``S = W A L`` on the light-field grid with ``margin``.
    truth : ndarray
        True ``L[v, u, y, x]`` (float64) with the operator's margin.
    stack : ndarray
        Noise-free data ``S[i, y, x]`` (float64) on the reference grid.
    depths : ndarray
        Object distances [m] of the refocusing-error sweep.
    setup_seconds : float
        Time to make the light field, the operator and the stack [s].
    stack_source : {"synth", "rendered"}
        Where :attr:`stack` comes from (:data:`STACK_LABELS`).
    focal_stack : FocalStack or None
        The stack as a camera delivers it, the input of the library's pipeline
        (:func:`solve`): the ray-traced stack on the scene's grid (luminance), or
        :attr:`stack` on the matched grid.
    """

    camera: Camera
    operator: FocalStackOperator
    truth: np.ndarray
    stack: np.ndarray
    depths: np.ndarray
    setup_seconds: float = 0.0
    stack_source: str = "synth"
    focal_stack: FocalStack | None = None
    _truth_images: np.ndarray | None = field(default=None, repr=False)

    def max_re(self, light_field: np.ndarray) -> float:
        """Maximum refocusing error of ``light_field`` over :attr:`depths` (truth refocused once)."""
        return self.refocusing_error(light_field)["max_re"]

    def refocusing_error(self, light_field: np.ndarray) -> dict[str, Any]:
        """:func:`focalstack.recon.metrics.refocusing_error` of ``light_field``, the truth refocused once."""

        def images(lf: np.ndarray) -> np.ndarray:
            return refocusing_images(lf, self.camera, depths=self.depths, margin=self.operator.margin)

        if self._truth_images is None:
            self._truth_images = images(self.truth)
        return refocusing_error_of_images(self.depths, images(light_field) - self._truth_images, self._truth_images)


def problem_point(**keys: Any) -> dict[str, Any]:
    """A point of :data:`PROBLEM_DEFAULTS` with ``keys`` replaced (unknown keys kept for the study).

    The stack source is resolved (:data:`DEFAULT_STACK`), so that the point record says
    which data its scores come from.

    Raises
    ------
    FocalstackError
        For an unknown light-field source or stack, or a rendered stack without a render.
    """
    p = {**PROBLEM_DEFAULTS, **keys}
    if p["source"] not in SOURCES:
        raise FocalstackError(f"unknown light-field source {p['source']!r} (choose from {', '.join(SOURCES)})")
    if p["stack"] is None:
        p["stack"] = DEFAULT_STACK[p["source"]]
    if p["stack"] not in STACK_LABELS:
        raise FocalstackError(f"unknown stack {p['stack']!r} (choose from {', '.join(STACK_LABELS)})")
    if p["stack"] == "rendered" and p["source"] != "render":
        raise FocalstackError("a rendered stack needs source='render' (the analytic source renders nothing)")
    return p


def with_planes(camera: Camera, distances: Sequence[float], layers: int = 1) -> Camera:
    """``camera`` with graphene planes at ``distances`` [m] (the last opaque), referenced on the last."""
    distances = [float(d) for d in distances]
    planes = [Plane.graphene(d, layers) for d in distances[:-1]] + [Plane.opaque(distances[-1])]
    return camera.with_planes(planes, reference_distance=distances[-1])


def make_problem(point: Mapping[str, Any], *, camera: Camera | None = None) -> Problem:
    """The problem of a point's scene keys (see :data:`PROBLEM_DEFAULTS`).

    ``camera`` replaces the scene's camera (same lens and grid, other planes or
    aperture) for the analytic source.
    """
    p = problem_point(**point)
    start = time.perf_counter()
    if p["source"] == "analytic":
        scene = study_scene(p["scene"], resolution=p["resolution"], views=p["views"], planes=p["planes"],
                            rule=p["rule"], layers=p["layers"])
        cam = scene.camera if camera is None else camera
        truth, operator = _analytic(scene, cam, p["supersample"])
        stack = operator.forward(truth)
        focal_stack = FocalStack(stack, cam, "matched", provenance(synthesised="W A L of the analytic light field"))
    elif p.get("renders"):
        if camera is not None:
            raise FocalstackError("a replacement camera needs the analytic source (the render fixes the camera)")
        scene, focal_stack, truth_lf = cached_render(p)
        cam = scene.camera
        operator = FocalStackOperator(cam, margin=truth_lf.margin)
        truth = truth_lf.data
        if p["stack"] == "rendered":

            stack = to_reference_grid(focal_stack).data
        else:
            stack = operator.forward(truth)
            focal_stack = FocalStack(stack, cam, "matched", provenance(synthesised="W A L of the rendered light field"))

        depths = sweep_depths(cam, count=int(p["re_depths"]))
        images = _truth_images(p["renders"], render_spec(p), str(p["rule"]), int(p["planes"]), int(p["re_depths"]))
        return Problem(cam, operator, truth, stack, depths, time.perf_counter() - start, p["stack"], focal_stack,
                       images)
    else:
        if camera is not None:
            raise FocalstackError("a replacement camera needs the analytic source (the render fixes the camera)")
        scene, rendered = _rendered(p["scene"], p["resolution"], p["views"], p["planes"], p["rule"], p["layers"],
                                    p["spp"])
        cam, lf = scene.camera, rendered.lightfield
        operator = FocalStackOperator(cam, margin=lf.margin)
        truth = luminance(lf.data, lf.channels)
        if p["stack"] == "rendered":

            focal_stack = rendered.stack if rendered.stack.channels == 1 else \
                replace(rendered.stack, data=luminance(rendered.stack.data, rendered.stack.channels))
            stack = to_reference_grid(focal_stack).data
        else:
            stack = operator.forward(truth)
            focal_stack = FocalStack(stack, cam, "matched", provenance(synthesised="W A L of the rendered light field"))

    depths = sweep_depths(cam, count=int(p["re_depths"]))
    return Problem(cam, operator, truth, stack, depths, time.perf_counter() - start, p["stack"], focal_stack)


@lru_cache(maxsize=8)
def _analytic(scene, camera: Camera, supersample: int) -> tuple[np.ndarray, FocalStackOperator]:
    """Analytic light field (on ``camera``'s reference plane and grid) and operator, cached per process."""
    shown = replace(scene, camera=camera)
    operator = FocalStackOperator(camera)
    truth = analytic_lightfield(shown, margin=operator.margin, supersample=supersample)
    truth.setflags(write=False)
    return truth, operator


# ---------------------------------------------------------------------- noise and the library's solve
def noisy_stack(problem: Problem, photons: float, *, read_noise: float = 0.0, seed: int = 0):
    """The problem's noise-free stack :attr:`Problem.stack` with detector noise, and its variance per pixel.

    The variance is estimated from the data themselves, clipped at zero, as a user
    without the truth would: :math:`\\sigma^2 = \\max(\\tilde s, 0)/P + (R/P)^2`.
    """

    model = NoiseModel(photons, read_noise, seed)
    data = model.apply(np.maximum(problem.stack, 0.0))
    return data, model.variance(np.maximum(data, 0.0))


def noisy_focal_stack(problem: Problem, photons: float, *, read_noise: float = 0.0, seed: int = 0) -> FocalStack:
    """The problem's focal stack with detector noise (on its own grid, as the camera adds it), recorded in it."""

    stack = problem.focal_stack
    return add_noise(replace(stack, data=np.maximum(stack.data, 0.0)), NoiseModel(photons, read_noise, seed))


def solve(problem: Problem, solver: str, *, weighting: str | None = None, stack: FocalStack | None = None,
          iterations: int | None = None, curve: str = "every") -> dict[str, Any]:
    """Solve a study problem through the library's pipeline, every parameter chosen from the data.

    :func:`focalstack.recon.reconstruct.problem` weights ``stack`` (default: the problem's
    :attr:`Problem.focal_stack`) on the problem's grid and margin, and
    :func:`~focalstack.recon.reconstruct.solve_problem` solves it, scoring the maximum
    refocusing error (never used to choose anything) after the iterations ``curve``
    names (:data:`CURVES`): ``"every"`` one, the ``"sparse"`` ones of
    :func:`sparse_iteration` (a sweep at full size costs as much as
    several iterations; ``None`` at the others), or ``"none"`` (an empty curve). The returned light field is
    always scored; the curve's last entry is its score.

    Returns
    -------
    dict
        ``x``, ``history`` (the solver's), ``problem`` (the weighted one), ``seconds``
        (wall time of the solve, its precomputation included, scoring excluded),
        ``setup_seconds`` (before the first iteration), ``time`` (``setup_seconds`` plus
        the history's times), ``max_re_curve``, and ``max_re``, ``mean_re`` and ``re`` (per
        depth) of the returned light field.
    """
    checks.choice("curve", curve, CURVES)
    stack = problem.focal_stack if stack is None else stack
    _, (prob, *_), _ = weighted_problem(stack, weighting=weighting or DEFAULT_WEIGHTING,
                                        margin=problem.operator.margin)
    scoring = [0.0]
    calls = [0]

    def score(x: np.ndarray) -> float:
        calls[0] += 1
        if curve == "sparse" and not sparse_iteration(calls[0]):
            return math.nan  # the history's score must be a number; the curve says None (JSON null)
        start = time.perf_counter()
        value = problem.max_re(x)
        scoring[0] += time.perf_counter() - start
        return value

    start = time.perf_counter()
    with warnings.catch_warnings():  # kept in the history's notes
        warnings.simplefilter("ignore", SolverWarning)
        x, history = solve_problem(solver, prob, iterations=iterations, score=None if curve == "none" else score)
    seconds = time.perf_counter() - start - scoring[0]
    setup = max(seconds - history.time[-1], 0.0)
    final = problem.refocusing_error(x)
    scores = [None if math.isnan(v) else v for v in history.score]
    if scores:
        scores[-1] = final["max_re"]
    return {"x": x, "history": history, "problem": prob, "seconds": seconds, "setup_seconds": setup,
            "time": [setup + t for t in history.time], "max_re_curve": scores, "max_re": final["max_re"],
            "mean_re": final["mean_re"], "re": np.asarray(final["re"]).tolist()}


#: Which iterations :func:`solve` scores.
CURVES = ("every", "sparse", "none")


def sparse_iteration(k: int) -> bool:
    """Whether iteration ``k`` (from 1) is on a sparse curve: 1, 2, 3, 4, 6, 8, 12, 16, 24 ... (2^j and 3 2^j)."""
    return k >> ((k & -k).bit_length() - 1) in (1, 3)
