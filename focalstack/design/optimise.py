r"""Plane distances that minimise the predicted refocusing error, and the fewest planes for a target.

:func:`optimise_planes` minimises the largest expected refocusing error over the working range
(:func:`~focalstack.design.expected_error.expected_refocusing_error`) over the plane distances,
under the constraints of a real stack: the planes ordered, neighbours at least ``min_gap`` apart (by default
:func:`distinct_image_gap`: no two planes record the same image),
all within the image range of the working range ``[F_far, F_near]``, the last one the opaque
reference plane. The constraints are built into the parameters: with ``L = F_near - F_far -
(N-1) min_gap`` the free length, the ``N + 1`` slacks (before the first plane, the ``N - 1`` gaps
beyond ``min_gap``, after the last) are ``L softmax(t)`` of ``N + 1`` free numbers ``t``, so every
``t`` is a feasible design. The objective is a smooth maximum, the :math:`\ell_{16}` mean of the errors over
the sweep, :math:`\Phi = \frac1p \log \frac1D \sum_p RE_p^{16}`; its gradient is analytic: the model's own
derivative of every depth's error in every plane's distance (``jacobian=True``, forward mode through the
per-frequency posterior), times :math:`\partial\Phi/\partial RE_p = RE_p^{15} / \sum_q RE_q^{16}`, times the
softmax's Jacobian :func:`distances_jacobian`. SciPy's L-BFGS runs from the Fourier rule and from uniform
spacing; the design returned is the one with the smallest true maximum met on the way.

:func:`planes_for_target` answers "how many planes for a refocusing error of X": the predicted
maximum RE for ``N = 1 .. max_planes`` by the Fourier rule and by optimised placement, and the
smallest ``N`` whose optimised design reaches the target.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np
from scipy.optimize import minimize

from focalstack.camera import Camera
from focalstack.checks import integer, number
from focalstack.design.expected_error import (
    ExpectedError,
    ScenePrior,
    design_camera,
    expected_refocusing_error,
)
from focalstack.design.sampling import MIN_BLUR_SEPARATION_PX
from focalstack.errors import FocalstackError
from focalstack.placement import MIN_PLANE_GAP, image_distance, place_planes
from focalstack.progress import progress_bar
from focalstack.recon.metrics import sweep_depths

#: Exponent of the smooth maximum.
SMOOTH_MAX = 16.0
#: Objective evaluations (each with its gradient) per start.
MAX_EVALUATIONS = 60
#: Largest frequency grid per axis while optimising (the result is re-evaluated on the full grid).
OPTIMISE_GRID = 32
#: Softmax floor of a slack that is zero in a starting design.
SLACK_FLOOR = 1e-3


@dataclass(frozen=True)
class OptimisedDesign:
    """The optimised plane distances and the rule's, with their predicted errors.

    Attributes
    ----------
    distances : ndarray
        Optimised image distances [m], ascending; the last is the reference plane.
    optimised, rule : ExpectedError
        Predicted error of the optimised design and of the Fourier rule at the same ``N``.
    evaluations : int
        Objective evaluations used.
    constraints : dict
        ``image_range`` [m] and ``min_gap`` [m].
    """

    distances: np.ndarray
    optimised: ExpectedError
    rule: ExpectedError
    rule_distances: np.ndarray
    evaluations: int
    constraints: dict

    def to_dict(self) -> dict:
        return {"distances": self.distances.tolist(), "predicted": self.optimised.to_dict(),
                "rule_distances": self.rule_distances.tolist(), "rule_predicted": self.rule.to_dict(),
                "evaluations": self.evaluations, "constraints": self.constraints,
                "method": "L-BFGS with the model's analytic gradient, on the l16 mean of the predicted RE"}


def image_range(camera: Camera) -> tuple[float, float]:
    """``(F_far, F_near)`` [m]: where planes focused inside the working range lie."""
    if camera.working_range is None:
        raise FocalstackError("optimising a design needs the camera's working range")
    near, far = camera.working_range
    return float(image_distance(camera.focal_length, far)), float(image_distance(camera.focal_length, near))


def distinct_image_gap(camera: Camera) -> float:
    r"""A plane gap [m] at which any two neighbouring planes in the image range record different images: their
    defocus blurs differ by at least :data:`~focalstack.design.sampling.MIN_BLUR_SEPARATION_PX`, the bound
    below which :func:`~focalstack.design.sampling.check_design` reports "they record the same image" (the
    gap that just meets it at the range's near end, :math:`s\,dx\,F_{near}/(D + s\,dx)`, is 0.4 % smaller on
    the disks' camera at 64 px).

    Plane ``i``'s blur on the reference grid is :math:`(F_{ref}/F_i - 1)\,D/dx` pixels, so neighbours differ by
    :math:`F_{ref} D\,\Delta F / (dx\,F_i F_{i+1}) \ge D\,\Delta F / (dx\,F_{near})` (the reference plane is
    the last, :math:`F_{ref} \ge F_{i+1}`, and :math:`F_i \le F_{near}`, the image range's end): a gap of
    :math:`s\,dx\,F_{near} / D` keeps every pair at least :math:`s` pixels apart. More light at one focus is
    what more graphene layers on a plane give (``layers``), not a second plane beside it.
    """
    return MIN_BLUR_SEPARATION_PX * camera.pixel_pitch * image_range(camera)[1] / camera.aperture_diameter


def _check_feasible(n: int, low: float, high: float, min_gap: float) -> float:
    free = high - low - (n - 1) * min_gap
    if not free > 0:
        raise FocalstackError(f"{n} planes at least {min_gap * 1e3:.4g} mm apart do not fit in the image range "
                              f"{low * 1e3:.4f} to {high * 1e3:.4f} mm ({(high - low) * 1e3:.4g} mm): use fewer planes "
                              "or a smaller --min-gap")
    return free


def keeps_gap(distances: np.ndarray, min_gap: float) -> bool:
    """Whether neighbouring planes at ``distances`` [m] are at least ``min_gap`` [m] apart (one plane always is)."""
    return np.size(distances) == 1 or float(np.diff(distances).min()) >= min_gap


def distances_of(t: np.ndarray, low: float, free: float, min_gap: float) -> np.ndarray:
    """Plane distances of the free parameters ``t`` (``N + 1`` of them; module docstring)."""
    e = np.exp(t - t.max())
    slack = free * e / e.sum()
    gaps = np.concatenate([[slack[0]], slack[1:-1] + min_gap])
    return low + np.cumsum(gaps)


def distances_jacobian(t: np.ndarray, free: float) -> np.ndarray:
    r""":math:`\partial F_i / \partial t_b` of :func:`distances_of`, ``(N, N + 1)``: with the slacks
    :math:`\ell_a = L\,\sigma_a(t)`, :math:`\partial \ell_a/\partial t_b = \ell_a(\delta_{ab} - \sigma_b)` and
    :math:`F_i = F_{low} + \sum_{a \le i} \ell_a + i\,g`."""
    e = np.exp(t - t.max())
    share = e / e.sum()
    slack = free * share
    d_slack = slack[:, None] * (np.eye(t.size) - share[None, :])         # (N + 1, N + 1)
    return np.cumsum(d_slack, axis=0)[:-1]


def parameters_of(distances: np.ndarray, low: float, high: float, min_gap: float) -> np.ndarray:
    """The inverse of :func:`distances_of` (slacks floored at :data:`SLACK_FLOOR` of the free length)."""
    d = np.asarray(distances, dtype=float)
    slack = np.concatenate([[d[0] - low], np.diff(d) - min_gap, [high - d[-1]]])
    free = high - low - (d.size - 1) * min_gap
    return np.log(np.maximum(slack, SLACK_FLOOR * free))


def resolved_min_gap(camera: Camera, min_gap: float | None) -> float:
    """``min_gap`` [m] as given (at least :data:`~focalstack.placement.MIN_PLANE_GAP`), or
    :func:`distinct_image_gap` for ``None``."""
    if min_gap is None:
        return distinct_image_gap(camera)
    return max(number("min gap [m]", min_gap, low=0, low_inclusive=True), MIN_PLANE_GAP)


def predict(camera: Camera, distances, scene: ScenePrior, *, photons: float, read_noise: float = 0.0,
            layers: int = 1, depths=None, grid=None, jacobian: bool = False) -> ExpectedError:
    """Expected error of ``camera`` with its planes at ``distances`` under the detector noise of ``photons`` (with
    ``jacobian``, its derivative in the distances too:
    :attr:`~focalstack.design.expected_error.ExpectedError.re_jacobian`)."""
    cam = design_camera(camera, distances, layers=layers)
    return expected_refocusing_error(cam, scene, photons=photons, read_noise=read_noise, depths=depths, grid=grid,
                                     jacobian=jacobian)


def optimise_planes(camera: Camera, n_planes: int, scene: ScenePrior | None = None, *, photons: float,
                    read_noise: float = 0.0, min_gap: float | None = None, layers: int = 1, grid=None,
                    max_evaluations: int = MAX_EVALUATIONS, progress: bool = True) -> OptimisedDesign:
    """Plane distances minimising the predicted max RE (module docstring).

    Parameters
    ----------
    camera : Camera
        Lens, aperture, pixel grid, views and working range (its planes are replaced).
    n_planes : int
        Number of planes ``N`` (the last opaque).
    scene : ScenePrior or None
        The prior; default flat over the working range.
    photons, read_noise : float, keyword-only
        Photon budget and read noise [electrons] (:mod:`focalstack.noise`).
    min_gap : float or None, keyword-only
        Smallest distance between neighbouring planes [m]; ``None``: :func:`distinct_image_gap`, so that no two
        planes record the same image.
    layers : int, keyword-only
        Graphene layers per transparent plane.
    grid : (int, int) or None, keyword-only
        Frequency grid of the model (default the camera's resolution); the search runs on at most
        :data:`OPTIMISE_GRID` per axis, the designs returned are evaluated on ``grid``.
    progress : bool, keyword-only
        Report the search's model evaluations (:func:`~focalstack.progress.progress_bar`); ``False`` where a
        caller reports its own stages.
    """
    scene = ScenePrior() if scene is None else scene
    n = integer("the number of planes", n_planes, minimum=1)
    min_gap = resolved_min_gap(camera, min_gap)
    number("photons", photons, low=0)
    low, high = image_range(camera)
    free = _check_feasible(n, low, high, min_gap)
    near, far = camera.working_range
    scene.depth_prior(camera)  # refuse a prior outside the working range before any work
    sweep = sweep_depths(camera)  # the scored sweep: a coarser one misses the peak near z_near
    rule = place_planes(camera.focal_length, near, far, n, rule="fourier").distances
    kwargs = dict(photons=photons, read_noise=read_noise, layers=layers, grid=grid)
    coarse = dict(kwargs, grid=tuple(min(OPTIMISE_GRID, g) for g in (grid or camera.resolution)))
    best = {"max": np.inf, "distances": rule}
    count, candidates = 0, []

    def objective(t: np.ndarray) -> tuple[float, np.ndarray]:
        d = distances_of(t, low, free, min_gap)
        nonlocal count
        result = predict(camera, d, scene, depths=sweep, jacobian=True, **coarse)
        count += 1
        bar.update()
        if result.max_re < best["max"]:
            best.update(max=result.max_re, distances=d)
        power = result.re**SMOOTH_MAX
        gradient = (power / result.re) / power.sum() @ result.re_jacobian @ distances_jacobian(t, free)
        return float(np.log(np.mean(power)) / SMOOTH_MAX), gradient

    with progress_bar(desc=f"design ({n} planes)", unit="evaluation", enabled=progress) as bar:
        if n == 1:
            # one plane: only its position; a scan of the range is cheaper and sure
            for d in np.linspace(low, high, 33):
                result = predict(camera, [d], scene, depths=sweep, **coarse)
                count += 1
                bar.update()
                if result.max_re < best["max"]:
                    best.update(max=result.max_re, distances=np.array([d]))
            candidates.append(best["distances"])
        else:
            starts = [rule, place_planes(camera.focal_length, near, far, n, rule="uniform").distances]
            for start in starts:
                if not keeps_gap(start, min_gap):
                    start = low + (np.arange(n) + 0.5) * (high - low) / n  # evenly spaced: the widest gaps
                best["max"] = np.inf
                minimize(objective, parameters_of(start, low, high, min_gap), jac=True, method="L-BFGS-B",
                         options={"maxfun": int(max_evaluations), "ftol": 1e-7, "gtol": 1e-7})
                candidates.append(best["distances"])
    rule_result = predict(camera, rule, scene, jacobian=True, **kwargs)
    # Each start's best on the search grid, judged on the full one (the grids can order near-equal designs
    # differently), and the rule where it is feasible; with their derivatives, the placement's sensitivity.
    judged = [(predict(camera, d, scene, jacobian=True, **kwargs), np.asarray(d, dtype=float)) for d in candidates]
    if keeps_gap(rule, min_gap):
        judged.append((rule_result, rule))
    optimised, distances = min(judged, key=lambda pair: pair[0].max_re)
    return OptimisedDesign(distances, optimised, rule_result, rule, count,
                           {"image_range": [low, high], "min_gap": min_gap})


@dataclass(frozen=True)
class DesignSearch:
    """The best design over the graphene layers per plane and the aperture, with every trial.

    Attributes
    ----------
    best : OptimisedDesign
        The optimised plane distances of the best trial (its ``rule`` at that trial's layers and aperture).
    layers : int
        Graphene layers per transparent plane of the best trial.
    aperture_diameter, photons : float
        Its aperture [m] and the photon budget there.
    trials : list of dict
        ``layers``, ``aperture_diameter`` [m], ``photons``, ``max_re`` (optimised) and ``rule_max_re`` per trial;
        both ``None`` for an aperture at which the planes do not fit (its distinct-image gap too wide).
    """

    best: OptimisedDesign
    layers: int
    aperture_diameter: float
    photons: float
    trials: list

    def to_dict(self) -> dict:
        return {**self.best.to_dict(), "layers": self.layers, "aperture_diameter": self.aperture_diameter,
                "photons_at_aperture": self.photons, "search": self.trials}


#: Relative tolerance of the aperture search (of the range's width).
APERTURE_TOLERANCE = 0.01


def optimise_design(camera: Camera, n_planes: int, scene: ScenePrior | None = None, *, photons: float,
                    read_noise: float = 0.0, min_gap: float | None = None, layer_counts: Sequence[int] = (1,),
                    aperture_range: tuple[float, float] | None = None, grid=None,
                    max_evaluations: int = MAX_EVALUATIONS, progress: bool = True) -> DesignSearch:
    r""":func:`optimise_planes` also over the graphene layers per transparent plane and the aperture diameter.

    Each count of ``layer_counts`` (the same on every transparent plane: each sheet takes 2.3 % more of the light
    from the planes behind it and gives its own plane that much more) is optimised, and with ``aperture_range``
    the aperture too, by a bounded scalar search of the optimised max RE (SciPy's ``minimize_scalar``, to
    :data:`APERTURE_TOLERANCE` of the range; both ends tried as well). The photon budget is that of the same scene
    and exposure through each aperture, :math:`P\,(D/D_0)^2` with ``D_0`` the camera's: a wider aperture gathers
    more light and sees more parallax. Each aperture's error is against its own refocused images (what its light
    field refocuses to).

    Parameters
    ----------
    camera, n_planes, scene, photons, read_noise, grid, max_evaluations
        As :func:`optimise_planes` (``photons`` at the camera's own aperture ``D_0``).
    min_gap : float or None, keyword-only
        As :func:`optimise_planes`; ``None`` is each aperture's own :func:`distinct_image_gap` (an aperture at
        which the planes then do not fit is skipped).
    layer_counts : sequence of int, keyword-only
        Graphene layers per transparent plane to try (one plane: only the first, the plane is opaque).
    aperture_range : (float, float) or None, keyword-only
        ``(D_min, D_max)`` [m] to search, or ``None``: the camera's aperture.
    progress : bool, keyword-only
        Report the trials (:func:`~focalstack.progress.progress_bar`).

    Returns
    -------
    DesignSearch
    """
    from scipy.optimize import minimize_scalar

    counts = [integer("graphene layers", k, minimum=1) for k in layer_counts]
    n = integer("the number of planes", n_planes, minimum=1)
    if not counts:
        raise FocalstackError("give at least one count of graphene layers to try")
    counts = counts[:1] if n == 1 else counts
    number("photons", photons, low=0)
    d0 = camera.aperture_diameter
    if aperture_range is not None:
        lo, hi = (number("aperture diameter [m]", d, low=0) for d in aperture_range)
        if not lo < hi:
            raise FocalstackError(f"the aperture range must be two increasing diameters, got {lo:g} and {hi:g} m")
    low, high = image_range(camera)
    trials, designs = [], []

    def trial(diameter: float, layers: int) -> float:
        cam = camera if diameter == d0 else replace(camera, aperture_diameter=float(diameter), du=None)
        budget = photons * (diameter / d0) ** 2
        entry = {"layers": layers, "aperture_diameter": float(diameter), "photons": budget, "max_re": None,
                 "rule_max_re": None}
        trials.append(entry)
        bar.update()
        try:
            _check_feasible(n, low, high, resolved_min_gap(cam, min_gap))
        except FocalstackError:     # this aperture's distinct-image gap leaves no room for the planes
            designs.append(None)
            return np.inf
        result = optimise_planes(cam, n, scene, photons=budget, read_noise=read_noise, min_gap=min_gap,
                                 layers=layers, grid=grid, max_evaluations=max_evaluations, progress=False)
        entry.update(max_re=result.optimised.max_re, rule_max_re=result.rule.max_re)
        designs.append(result)
        return result.optimised.max_re

    with progress_bar(desc=f"design ({n} planes, layers and aperture)", unit="trial", enabled=progress) as bar:
        for layers in counts:
            if aperture_range is None:
                trial(d0, layers)
                continue
            trial(lo, layers)
            trial(hi, layers)
            minimize_scalar(lambda d: trial(d, layers), bounds=(lo, hi), method="bounded",
                            options={"xatol": APERTURE_TOLERANCE * (hi - lo)})
        scores = [np.inf if t["max_re"] is None else t["max_re"] for t in trials]
        if not np.isfinite(min(scores)):   # inside the stage, as above
            raise FocalstackError(f"{n} planes fit at no aperture tried: their distinct-image gap is too wide; use "
                                  "fewer planes, a wider aperture range or a smaller --min-gap")
    index = int(np.argmin(scores))
    best = trials[index]
    return DesignSearch(designs[index], best["layers"], best["aperture_diameter"], best["photons"], trials)


@dataclass(frozen=True)
class TargetAnswer:
    """The fewest planes that reach a target, and the curve of predicted max RE against ``N``."""

    target: float
    n_planes: int | None
    distances: np.ndarray | None
    counts: list
    rule_max_re: list
    optimised_max_re: list
    min_gap: float

    def to_dict(self) -> dict:
        return {"target_re": self.target, "n_planes": self.n_planes, "min_gap": self.min_gap,
                "distances": None if self.distances is None else self.distances.tolist(),
                "curve": [{"n_planes": n, "rule_max_re": r, "optimised_max_re": o}
                          for n, r, o in zip(self.counts, self.rule_max_re, self.optimised_max_re)]}


def planes_for_target(camera: Camera, target_re: float, scene: ScenePrior | None = None, *, photons: float,
                      read_noise: float = 0.0, max_planes: int = 8, min_gap: float | None = None, layers: int = 1,
                      grid=None, max_evaluations: int = MAX_EVALUATIONS // 2,
                      progress: bool = True) -> TargetAnswer:
    """The smallest ``N <= max_planes`` whose optimised design's predicted max RE is at most ``target_re``.

    The curve goes on to ``max_planes`` for both placements, or to the most planes ``min_gap`` (default
    :func:`distinct_image_gap`) lets into the image range (the rule's needs the Fourier rule's distances to
    respect ``min_gap``; where they do not, its entry is ``None``). Raises a
    :class:`~focalstack.errors.FocalstackError` when no ``N`` reaches the target. ``progress`` reports each ``N``
    (:func:`~focalstack.progress.progress_bar`).
    """
    target = number("target RE", target_re, low=0)
    max_planes = integer("max planes", max_planes, minimum=1)
    scene = ScenePrior() if scene is None else scene
    min_gap = resolved_min_gap(camera, min_gap)
    low, high = image_range(camera)
    counts, rule_re, opt_re = [], [], []
    found, distances = None, None
    with progress_bar(total=max_planes, desc="design (planes for the target)", unit="count",
                      enabled=progress) as bar:
        for n in range(1, max_planes + 1):
            if high - low - (n - 1) * min_gap <= 0:
                break
            result = optimise_planes(camera, n, scene, photons=photons, read_noise=read_noise, min_gap=min_gap,
                                     layers=layers, grid=grid, max_evaluations=max_evaluations, progress=False)
            bar.update()
            rule_ok = keeps_gap(result.rule_distances, min_gap)
            counts.append(n)
            rule_re.append(result.rule.max_re if rule_ok else None)
            opt_re.append(result.optimised.max_re)
            if found is None and result.optimised.max_re <= target:
                found, distances = n, result.distances
        if found is None:   # inside the stage: a failed stage reports nothing, the error's line is the last word
            best = min(opt_re) if opt_re else float("nan")
            raise FocalstackError(f"no design of 1 to {counts[-1] if counts else 0} planes reaches a predicted max RE "
                                  f"of {target:g} at {photons:g} photons (best {best:.3g}): raise the photon budget, "
                                  f"allow more planes (--max-planes) or relax the target")
    return TargetAnswer(target, found, distances, counts, rule_re, opt_re, min_gap)
