r"""Plane distances that minimise the predicted refocusing error, and the fewest planes for a target.

:func:`optimise_planes` minimises the largest expected refocusing error over the working range
(:func:`~focalstack.design.expected_error.expected_refocusing_error`) over the plane distances,
under the constraints of a real stack: the planes ordered, neighbours at least ``min_gap`` apart (by default
:func:`distinct_image_gap`: no two planes record the same image),
all within the image range of the working range ``[F_far, F_near]``, the last one the opaque
reference plane. The constraints are built into the parameters: with ``L = F_near - F_far -
(N-1) min_gap`` the free length, the ``N + 1`` slacks (before the first plane, the ``N - 1`` gaps
beyond ``min_gap``, after the last) are ``L softmax(t)`` of ``N + 1`` free numbers ``t``, so every
``t`` is a feasible design. The optimiser is derivative-free (SciPy's Nelder-Mead, started from the
Fourier rule and from uniform spacing) on a smooth maximum, the :math:`\ell_{16}` mean of the errors
over the sweep; the design returned is the one with the smallest true maximum met on the way. No
analytic gradient is used: the maximum over depths is not smooth, and each evaluation is a fraction
of a second at design sizes.

:func:`planes_for_target` answers "how many planes for a refocusing error of X": the predicted
maximum RE for ``N = 1 .. max_planes`` by the Fourier rule and by optimised placement, and the
smallest ``N`` whose optimised design reaches the target.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from focalstack.camera import Camera
from focalstack.checks import integer, number
from focalstack.design.expected_error import (
    ExpectedError,
    ScenePrior,
    design_camera,
    detector_variance,
    expected_refocusing_error,
)
from focalstack.design.sampling import MIN_BLUR_SEPARATION_PX
from focalstack.errors import FocalstackError
from focalstack.placement import MIN_PLANE_GAP, image_distance, place_planes
from focalstack.recon.metrics import sweep_depths

#: Exponent of the smooth maximum.
SMOOTH_MAX = 16.0
#: Objective evaluations per start.
MAX_EVALUATIONS = 250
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
                "method": "Nelder-Mead (derivative-free) on the l16 mean of the predicted RE"}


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


def distances_of(t: np.ndarray, low: float, free: float, min_gap: float) -> np.ndarray:
    """Plane distances of the free parameters ``t`` (``N + 1`` of them; module docstring)."""
    e = np.exp(t - t.max())
    slack = free * e / e.sum()
    gaps = np.concatenate([[slack[0]], slack[1:-1] + min_gap])
    return low + np.cumsum(gaps)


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


def _noise(cam: Camera, scene: ScenePrior, photons: float, read_noise: float) -> np.ndarray:
    return detector_variance(cam, photons, read_noise, scene.mean_radiance)


def predict(camera: Camera, distances, scene: ScenePrior, *, photons: float, read_noise: float = 0.0,
            layers: int = 1, depths=None, grid=None) -> ExpectedError:
    """Expected error of ``camera`` with its planes at ``distances`` under the detector noise of ``photons``."""
    cam = design_camera(camera, distances, layers=layers)
    return expected_refocusing_error(cam, scene, noise_variance=_noise(cam, scene, photons, read_noise),
                                     depths=depths, grid=grid)


def optimise_planes(camera: Camera, n_planes: int, scene: ScenePrior | None = None, *, photons: float,
                    read_noise: float = 0.0, min_gap: float | None = None, layers: int = 1, grid=None,
                    max_evaluations: int = MAX_EVALUATIONS) -> OptimisedDesign:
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
    best = {"max": np.inf, "distances": rule, "count": 0}

    def objective(t: np.ndarray) -> float:
        d = distances_of(t, low, free, min_gap)
        result = predict(camera, d, scene, depths=sweep, **coarse)
        best["count"] += 1
        if result.max_re < best["max"]:
            best.update(max=result.max_re, distances=d)
        return float(np.log(np.mean(result.re**SMOOTH_MAX)) / SMOOTH_MAX)

    if n == 1:
        # one plane: only its position; a scan of the range is cheaper and sure
        for d in np.linspace(low, high, 33):
            result = predict(camera, [d], scene, depths=sweep, **coarse)
            best["count"] += 1
            if result.max_re < best["max"]:
                best.update(max=result.max_re, distances=np.array([d]))
    else:
        starts = [rule, place_planes(camera.focal_length, near, far, n, rule="uniform").distances]
        for start in starts:
            if np.diff(start).min() < min_gap:
                start = low + (np.arange(n) + 0.5) * (high - low) / n  # evenly spaced: the widest gaps
            minimize(objective, parameters_of(start, low, high, min_gap), method="Nelder-Mead",
                     options={"maxfev": int(max_evaluations), "xatol": 1e-3, "fatol": 1e-5})
    distances = np.asarray(best["distances"], dtype=float)
    optimised = predict(camera, distances, scene, **kwargs)
    rule_result = predict(camera, rule, scene, **kwargs)
    if rule_result.max_re < optimised.max_re and (n == 1 or np.diff(rule).min() >= min_gap):
        distances, optimised = rule, rule_result  # the full sweep can reorder two near-equal designs
    return OptimisedDesign(distances, optimised, rule_result, rule, best["count"],
                           {"image_range": [low, high], "min_gap": min_gap})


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
                      grid=None, max_evaluations: int = MAX_EVALUATIONS // 2) -> TargetAnswer:
    """The smallest ``N <= max_planes`` whose optimised design's predicted max RE is at most ``target_re``.

    The curve goes on to ``max_planes`` for both placements, or to the most planes ``min_gap`` (default
    :func:`distinct_image_gap`) lets into the image range (the rule's needs the Fourier rule's distances to
    respect ``min_gap``; where they do not, its entry is ``None``). Raises a
    :class:`~focalstack.errors.FocalstackError` when no ``N`` reaches the target.
    """
    target = number("target RE", target_re, low=0)
    max_planes = integer("max planes", max_planes, minimum=1)
    scene = ScenePrior() if scene is None else scene
    min_gap = resolved_min_gap(camera, min_gap)
    low, high = image_range(camera)
    counts, rule_re, opt_re = [], [], []
    found, distances = None, None
    for n in range(1, max_planes + 1):
        if high - low - (n - 1) * min_gap <= 0:
            break
        result = optimise_planes(camera, n, scene, photons=photons, read_noise=read_noise, min_gap=min_gap,
                                 layers=layers, grid=grid, max_evaluations=max_evaluations)
        rule_ok = n == 1 or np.diff(result.rule_distances).min() >= min_gap
        counts.append(n)
        rule_re.append(result.rule.max_re if rule_ok else None)
        opt_re.append(result.optimised.max_re)
        if found is None and result.optimised.max_re <= target:
            found, distances = n, result.distances
    if found is None:
        best = min(opt_re) if opt_re else float("nan")
        raise FocalstackError(f"no design of 1 to {counts[-1] if counts else 0} planes reaches a predicted max RE of "
                              f"{target:g} at {photons:g} photons (best {best:.3g}): raise the photon budget, allow "
                              f"more planes (--max-planes) or relax the target")
    return TargetAnswer(target, found, distances, counts, rule_re, opt_re, min_gap)
