r"""What the studies share: scenes and light fields, problems, the library pipeline's solve, reports.

Light-field sources
-------------------
``"analytic"``
    The radiance of a ``disks``-builder scene (:func:`focalstack.scenes.builders.disk_radiance`)
    carried through the thin-lens geometry of ``DESIGN.md`` section 2 into
    ``L[v, u, y, x]`` on the reference plane, averaged over each pixel and aperture
    cell by supersampling. No Mitsuba: this is what the tests use.
``"render"``
    The scene rendered with Mitsuba through :func:`focalstack.render.pipeline.render_scene`
    (any shipped scene, e.g. ``room``; colour is reduced to luminance).

Ray geometry of the analytic source: the stored ray through reference-plane point
``x`` and aperture point ``u`` crosses the image plane ``F_o`` of an object at
distance ``z`` (``1/F_o = 1/f - 1/z``) at ``s = alpha x + (alpha - 1) u``,
``alpha = F_o / F_ref``, which is the scene-frame point ``X = s z / F_o`` (and
``Y = -s_y z / F_o``: stored rows grow downwards, the scene's ``y`` upwards). The
nearest disk the ray meets is the one seen; the background is black.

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
    report labels such points with :data:`STACK_LABELS`.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ..camera import Camera, Plane
from ..errors import FocalstackError
from ..files import FocalStack
from ..operators import FocalStackOperator, required_margin
from ..output import write_json, write_text
from ..provenance import provenance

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


# ---------------------------------------------------------------------- scenes and light fields
def study_scene(scene: str, *, resolution: int, views: int, planes: int | None = None, rule: str | None = None,
                layers: int | None = None, overrides: Sequence[str] = ()):
    """A shipped scene at study size: ``resolution`` pixels and ``views`` views per side, same optics.

    ``planes``, ``rule`` and ``layers`` replace the scene's placement table (its planes
    must be a placement rule, as in the shipped scenes).
    """
    from ... import scenes

    extra = [f"camera.planes.{k}={json.dumps(v)}"
             for k, v in (("count", planes), ("rule", rule), ("layers", layers)) if v is not None]
    return scenes.load_scene(scene, [*extra, *overrides], resolution=resolution, views=views)


def lightfield_rays(camera: Camera, margin: int, supersample: int):
    """Sub-sample offsets of the rect basis: ``s`` per pixel axis and per cell axis, centred.

    Returns ``(x, y, offsets)``: supersampled reference-plane coordinates of the grid with
    ``margin`` [m] (``n s`` values per axis) and the ``s`` cell offsets in units of ``du``.
    """
    s = int(supersample)
    offsets = (np.arange(s) + 0.5) / s - 0.5
    ny, nx = camera.resolution
    dx = camera.pixel_pitch

    def axis(n: int) -> np.ndarray:
        centres = dx * (np.arange(n + 2 * margin) - (n + 2 * margin - 1) / 2)
        return (centres[:, None] + dx * offsets[None, :]).ravel()

    return axis(nx), axis(ny), offsets


def analytic_lightfield(scene, *, margin: int | None = None, supersample: int = 3) -> np.ndarray:
    r"""The light field of a ``disks`` scene, ``L[v, u, y, x]`` on the reference plane, float64.

    Each sample is the mean over ``supersample^4`` rays (``s x s`` in the pixel, ``s x s``
    in the aperture cell) of the radiance of the nearest disk the ray meets; closed cells
    are zero. ``margin`` defaults to :func:`focalstack.recon.operators.required_margin`.
    """
    from ...scenes.builders import disk_radiance

    if scene.builder != "disks":
        raise FocalstackError(f"the analytic source needs a disks scene, {scene.name!r} is built by "
                              f"{scene.builder!r}: use source='render'")
    cam = scene.camera
    margin = required_margin(cam) if margin is None else int(margin)
    s = int(supersample)
    if s < 1:
        raise FocalstackError(f"supersample must be a positive integer, got {supersample!r}")
    xs, ys, offsets = lightfield_rays(cam, margin, s)
    f, f_ref = cam.focal_length, cam.reference_distance
    disks = sorted(scene.objects["disks"], key=lambda d: d["distance"])  # nearest first: it hides the others
    ny, nx = len(ys) // s, len(xs) // s
    out = np.zeros((*cam.views, ny, nx))
    for q, p in np.argwhere(cam.open_cells):
        total = np.zeros((len(ys), len(xs)))
        for dv in offsets:
            for du in offsets:
                u = cam.u_coords[p] + du * cam.du
                v = cam.v_coords[q] + dv * cam.du
                seen = np.zeros(total.shape, dtype=bool)
                for disk in disks:
                    z = disk["distance"]
                    # X = z x / F_ref + (z / F_ref - z / f + 1) u, and Y with the row axis flipped.
                    tilt = z / f_ref - z / f + 1.0
                    X = (z * xs / f_ref + tilt * u)[None, :] - disk["center"][0]
                    Y = -(z * ys / f_ref + tilt * v)[:, None] - disk["center"][1]
                    inside = (X**2 + Y**2 <= disk["radius"] ** 2) & ~seen
                    radiance = disk_radiance(disk, np.broadcast_to(X, total.shape), np.broadcast_to(Y, total.shape))
                    total += np.where(inside, radiance, 0.0)
                    seen |= inside
        out[q, p] = total.reshape(ny, s, nx, s).mean(axis=(1, 3)) / s**2
    return out


def luminance(data: np.ndarray, channels: int) -> np.ndarray:
    """Rec. 709 luminance of colour data (float64); single-channel data as they are."""
    from ..products import LUMINANCE

    data = np.asarray(data, dtype=np.float64)
    return data @ LUMINANCE if channels > 1 else data


@lru_cache(maxsize=4)
def _rendered(scene_name: str, resolution: int, views: int, planes: int, rule: str, layers: int, spp: int):
    """Render once per worker process and settings (tasks of one sweep share it), on the scene's own grid."""
    from ...render.pipeline import render_scene

    scene = study_scene(scene_name, resolution=resolution, views=views, planes=planes, rule=rule, layers=layers,
                        overrides=[f"render.spp={spp}"])
    return scene, render_scene(scene, lightfield=True)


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
    _score: Callable[[np.ndarray], float] | None = field(default=None, repr=False)

    def max_re(self, light_field: np.ndarray) -> float:
        """Maximum refocusing error of ``light_field`` over :attr:`depths` (truth refocused once)."""
        if self._score is None:
            from ..metrics import refocusing_score

            self._score = refocusing_score(self.truth, self.camera, depths=self.depths, margin=self.operator.margin)
        return self._score(light_field)

    def refocusing_error(self, light_field: np.ndarray) -> dict[str, Any]:
        from ..metrics import refocusing_error

        return refocusing_error(light_field, self.truth, self.camera, depths=self.depths,
                                margin=self.operator.margin)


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


def data_label(rows: Sequence[Mapping[str, Any]]) -> str:
    """What the stacks of ``rows`` (points or report rows) are: their :data:`STACK_LABELS`, in order of appearance."""
    sources = dict.fromkeys(problem_point(**r)["stack"] for r in rows)
    return "; ".join(STACK_LABELS[s] for s in sources)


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
    else:
        if camera is not None:
            raise FocalstackError("a replacement camera needs the analytic source (the render fixes the camera)")
        scene, rendered = _rendered(p["scene"], p["resolution"], p["views"], p["planes"], p["rule"], p["layers"],
                                    p["spp"])
        cam, lf = scene.camera, rendered.lightfield
        operator = FocalStackOperator(cam, margin=lf.margin)
        truth = luminance(lf.data, lf.channels)
        if p["stack"] == "rendered":
            from ..resample import to_reference_grid

            focal_stack = rendered.stack if rendered.stack.channels == 1 else \
                replace(rendered.stack, data=luminance(rendered.stack.data, rendered.stack.channels))
            stack = to_reference_grid(focal_stack).data
        else:
            stack = operator.forward(truth)
            focal_stack = FocalStack(stack, cam, "matched", provenance(synthesised="W A L of the rendered light field"))
    from ..metrics import sweep_depths

    depths = sweep_depths(cam, count=int(p["re_depths"]))
    return Problem(cam, operator, truth, stack, depths, time.perf_counter() - start, p["stack"], focal_stack)


@lru_cache(maxsize=8)
def _analytic(scene, camera: Camera, supersample: int) -> tuple[np.ndarray, FocalStackOperator]:
    """Analytic light field (on ``camera``'s reference plane and grid) and operator, cached per process."""
    from dataclasses import replace

    shown = replace(scene, camera=camera)
    operator = FocalStackOperator(camera)
    truth = analytic_lightfield(shown, margin=operator.margin, supersample=supersample)
    truth.setflags(write=False)
    return truth, operator


# ---------------------------------------------------------------------- noise and automatic regularisation
def noisy_stack(problem: Problem, photons: float, *, read_noise: float = 0.0, seed: int = 0):
    """A noisy stack and its expected noise norm ``delta = sqrt(sum Var)`` (from the noisy data).

    The variance is estimated from the data themselves, clipped at zero, as a user
    without the truth would: :math:`\\delta^2 = \\sum \\max(\\tilde s, 0)/P + (R/P)^2`.
    """
    from ..noise import NoiseModel

    model = NoiseModel(photons, read_noise, seed)
    data = model.apply(np.maximum(problem.stack, 0.0))
    delta = float(np.sqrt(model.variance(np.maximum(data, 0.0)).sum()))
    return data, delta


def solve(problem: Problem, solver: str, *, weighting: str | None = None, stack: FocalStack | None = None,
          iterations: int | None = None) -> dict[str, Any]:
    """Solve a study problem through the library's pipeline, every parameter chosen from the data.

    :func:`focalstack.recon.reconstruct.problem` weights ``stack`` (default: the problem's
    :attr:`Problem.focal_stack`) on the problem's grid and margin, and
    :func:`~focalstack.recon.reconstruct.solve_problem` solves it, scoring the maximum
    refocusing error after every iteration (never used to choose anything).

    Returns
    -------
    dict
        ``x``, ``history`` (the solver's), ``problem`` (the weighted one), ``seconds``
        (wall time of the solve, its precomputation included, scoring excluded),
        ``setup_seconds`` (before the first iteration), ``time`` (``setup_seconds`` plus
        the history's times), ``max_re_curve`` and ``max_re`` (of the returned light field).
    """
    import warnings

    from ..reconstruct import DEFAULT_WEIGHTING, problem as weighted_problem, solve_problem
    from ..solvers import SolverWarning

    stack = problem.focal_stack if stack is None else stack
    _, (prob, *_), _ = weighted_problem(stack, weighting=weighting or DEFAULT_WEIGHTING,
                                        margin=problem.operator.margin)
    scoring = [0.0]

    def score(x: np.ndarray) -> float:
        start = time.perf_counter()
        value = problem.max_re(x)
        scoring[0] += time.perf_counter() - start
        return value

    start = time.perf_counter()
    with warnings.catch_warnings():  # kept in the history's notes
        warnings.simplefilter("ignore", SolverWarning)
        x, history = solve_problem(solver, prob, iterations=iterations, score=score)
    seconds = time.perf_counter() - start - scoring[0]
    setup = max(seconds - history.time[-1], 0.0)
    return {"x": x, "history": history, "problem": prob, "seconds": seconds, "setup_seconds": setup,
            "time": [setup + t for t in history.time], "max_re_curve": list(history.score),
            "max_re": problem.max_re(x)}


def noisy_focal_stack(problem: Problem, photons: float, *, read_noise: float = 0.0, seed: int = 0) -> FocalStack:
    """The problem's focal stack with detector noise (on its own grid, as the camera adds it), recorded in it."""
    from ..noise import NoiseModel, add_noise

    stack = problem.focal_stack
    return add_noise(replace(stack, data=np.maximum(stack.data, 0.0)), NoiseModel(photons, read_noise, seed))


# ---------------------------------------------------------------------- analysis
def pareto_front(times: Sequence[float], errors: Sequence[float]) -> list[int]:
    """Indices of the non-dominated points (lower time and lower error both better), by time.

    A point is dominated when another is no worse in both and better in one.
    """
    t, e = np.asarray(times, float), np.asarray(errors, float)
    keep = []
    for i in range(len(t)):
        dominated = np.any((t <= t[i]) & (e <= e[i]) & ((t < t[i]) | (e < e[i])))
        if not dominated:
            keep.append(i)
    return sorted(keep, key=lambda i: (t[i], e[i]))


def power_law_fit(n: Sequence[float], y: Sequence[float]) -> dict[str, float]:
    r"""Least-squares fit of :math:`y = a n^{-b}` in log-log space.

    Returns ``a``, ``b``, ``r2`` (coefficient of determination of ``log y``) and
    ``rms_log_residual`` (natural-log units: 0.1 is about 10 % scatter).
    """
    n, y = np.asarray(n, float), np.asarray(y, float)
    if len(n) < 2 or not ((n > 0).all() and (y > 0).all()):
        raise FocalstackError("a power-law fit needs at least two points with positive values")
    ln, ly = np.log(n), np.log(y)
    slope, intercept = np.polyfit(ln, ly, 1)
    fitted = intercept + slope * ln
    ss_res = float(((ly - fitted) ** 2).sum())
    ss_tot = float(((ly - ly.mean()) ** 2).sum())
    return {"a": float(np.exp(intercept)), "b": float(-slope), "r2": 1.0 - ss_res / ss_tot if ss_tot > 0 else 1.0,
            "rms_log_residual": math.sqrt(ss_res / len(n))}


# ---------------------------------------------------------------------- outputs
@dataclass
class Study:
    """One study: its configurations, its sweep task and its report.

    Attributes
    ----------
    name : str
    configure : callable
        ``configure(quick, **options) -> dict`` of settings (JSON types).
    points : callable
        ``points(config) -> list of dict``.
    task : callable
        The module-level sweep task ``task(point) -> dict``.
    report : callable
        ``report(config, rows, directory) -> dict`` of summary numbers; writes the
        plots and the markdown summary.
    timing : bool
        The task measures time: run it on one worker so that points do not share cores.
    """

    name: str
    configure: Callable[..., dict[str, Any]]
    points: Callable[[dict[str, Any]], list[dict[str, Any]]]
    task: Callable[[dict[str, Any]], dict[str, Any]]
    report: Callable[[dict[str, Any], list[dict[str, Any]], Path], dict[str, Any]]
    timing: bool = False

    def renders(self, config: dict[str, Any]) -> bool:
        """Whether a configuration renders with Mitsuba (its ``scenes`` hold ``[name, source]`` pairs)."""
        return any(source == "render" for _, source in config.get("scenes", []))


def markdown_table(rows: Sequence[Mapping[str, Any]], columns: Sequence[str], *,
                   formats: Mapping[str, str] | None = None) -> str:
    """A GitHub markdown table of ``columns`` (``formats`` maps a column to a format spec)."""
    formats = formats or {}

    def cell(row: Mapping[str, Any], c: str) -> str:
        v = row.get(c, "")
        if v is None:
            return "-"
        if c in formats and isinstance(v, (int, float)) and not isinstance(v, bool):
            return format(v, formats[c])
        return str(v).replace("|", "\\|")

    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(cell(r, c) for c in columns) + " |" for r in rows]
    return "\n".join(lines)


def write_report(directory: Path, study: str, config: Mapping[str, Any], rows: Sequence[Mapping[str, Any]],
                 summary: Mapping[str, Any], markdown: str) -> None:
    """``results.json`` (config, every row, the summary, provenance) and ``summary.md``."""
    write_json(directory / "results.json", {"study": study, "config": dict(config), "summary": dict(summary),
                                            "rows": list(rows), "provenance": provenance(study=study)})
    text = markdown.rstrip() + "\n\n" + f"_Made by `{provenance()['command']}`; every number above comes from " \
        f"`results.json` of this run (points under `points/`)._\n"
    write_text(directory / "summary.md", text)


def config_lines(config: Mapping[str, Any]) -> str:
    """The settings of a run as a compact markdown line."""
    return "Settings: " + ", ".join(f"`{k}={json.dumps(v)}`" for k, v in config.items())
