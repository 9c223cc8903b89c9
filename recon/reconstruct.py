r"""From a focal stack to a light field in one call: the pipeline the CLI, studies and benchmarks share.

:func:`reconstruct` resamples a physical-grid stack to the reference field of view,
weights every plane by what its data are worth (:mod:`focalstack.recon.weighting`),
chooses every regularisation weight and iteration count from the data, solves each
colour channel and returns a :class:`~focalstack.files.LightField` whose
``extra["reconstruction"]`` says how it was made.

Parameter choice without the truth. With the data weighted by ``d_i``, plane ``i``'s
noise has variance :math:`v_i = d_i^2 \sigma_i^2 \rho_i` on the reference grid
(:math:`\sigma_i` from :func:`~focalstack.recon.weighting.plane_noise`, :math:`\rho_i`
the variance the box resampling leaves). A fit whose residual falls below the noise
fits noise, and one far above it leaves signal behind, so

* ``direct`` and ``layers`` take the Tikhonov weight of generalised cross-validation and, where the
  noise is known, the geometric mean of it and Morozov's discrepancy principle, capped in the light
  field's amplification (:func:`~focalstack.recon.regularisation.data_chosen_weight`);
* ``cg`` and ``fista`` start from the reference views and stop at the least risk estimate (SURE) for
  white noise of known variance, when their residual reaches the noise otherwise, and run every
  iteration on a noise-free stack (:class:`~focalstack.recon.problem.Problem` says which);
* ``gd`` runs the original study's 25 steps;
* ``prior`` needs no weight: its layer weights and noise scale are learned from the data
  (empirical Bayes), the noise never below the stated one;
* ``tv`` starts from the prior and takes the total-variation weight of least risk estimate (SURE of the
  predicted stack, the prior's fit held) for white noise of known variance and for a noise-free stack,
  and otherwise that of a Laplace prior on the gradients of the prior's layers, its scale estimated from
  them (empirical Bayes).

Everything is scale-free: multiplying the stack by any factor multiplies the noise
estimate by the same factor and leaves the weighted problem, and so every choice,
unchanged (for ``weighting="none"`` and ``"paper"`` too, since ``v_i`` scales with the data).
"""

from __future__ import annotations

import warnings
from typing import Any, Callable

import numpy as np

from focalstack.camera import check_same_camera
from focalstack.errors import FocalstackError
from focalstack.files import FocalStack, LightField
from focalstack.provenance import provenance
from focalstack.recon.camera_check import check_camera
from focalstack.recon.history import SolverWarning, progress_callback
from focalstack.recon.metrics import crop_to_margin, refocusing_score
from focalstack.recon.operators import FocalStackOperator, reference_views
from focalstack.recon.problem import Problem
from focalstack.recon.registry import DEFAULT_SOLVER, get_solver
from focalstack.recon.resample import to_reference_grid
from focalstack.recon.weighting import data_weights, plane_noise

#: Default data weighting: "paper" and "noise" measure alike on rendered stacks (Monte Carlo noise scales
#: with w_i) and "noise" also covers detector noise, so it is the default; "none" ignores the transparent planes.
DEFAULT_WEIGHTING = "noise"


def trivial_lightfield(stack: FocalStack, *, margin: int = 0) -> LightField:
    """The answer every reconstruction must beat: every view is ``S_ref / w_ref``.

    The reference plane resampled to the reference grid, divided by its weight, copied
    into every open view (mirror-extended into the margin); closed cells are zero.
    """
    matched = to_reference_grid(stack)
    cam = stack.camera
    reference = np.asarray(matched.data[cam.reference_index], dtype=np.float64) / cam.weights[cam.reference_index]
    data = reference_views(reference, cam.open_cells, margin).astype(np.float32)
    record = {"solver": "trivial", "definition": "every view = S_ref / w_ref"}
    return LightField(data, cam, margin, provenance(solver="trivial"), {"reconstruction": record})


def problem(stack: FocalStack, *, weighting: str = DEFAULT_WEIGHTING, views: int | None = None,
            margin: int | None = None) -> tuple[FocalStack, list[Problem], dict[str, Any]]:
    """The weighted problem of every channel of ``stack`` (resampled to the reference grid).

    Returns the resampled stack, one :class:`Problem` per channel (sharing one operator, whose layer
    basis follows the stack's :attr:`~focalstack.files.FocalStack.aperture`) and a record of the
    weighting: the data weights, the noise and where it came from, the aperture model.
    """
    if not np.any(stack.data):  # whatever its noise record says, a stack of zeros holds no light field
        raise FocalstackError("every plane of the stack is zero: is the stack black? There is no light field "
                              "to reconstruct")
    noise = plane_noise(stack)
    matched = to_reference_grid(stack)
    factors = np.asarray(matched.extra.get("resampled", {}).get("noise_variance_factors",
                                                                 np.ones(stack.camera.n_planes)))
    sigma = noise.sigma * np.sqrt(factors)
    camera = stack.camera if views is None else stack.camera.with_grid(views=(views, views))
    d = data_weights(weighting, camera.weights, sigma)
    op = FocalStackOperator(camera, margin=margin, plane_distances=camera.plane_distances, weights=d * camera.weights,
                            aperture=stack.aperture, stack_grid=stack.grid)
    data = np.asarray(matched.data, dtype=np.float64)
    channels = [data] if data.ndim == 3 else [data[..., c] for c in range(data.shape[-1])]
    variance = (d * sigma) ** 2
    white = set(noise.sources) <= {"detector", "declared", "floor"} and not noise.floored.all()
    problems = [Problem(op, channel * d[:, None, None], variance, bool(noise.floored.all()), white)
                for channel in channels]
    record = {"weighting": weighting, "data_weights": d.tolist(), "noise_sigma": sigma.tolist(),
              "noise_sources": list(noise.sources), "aperture": op.aperture, "stack_grid": op.stack_grid}
    return matched, problems, record


def solve_problem(solver: str, prob: Problem, *, iterations: int | None = None, lambda_: float | None = None,
                  truth: np.ndarray | None = None, score: Callable | None = None,
                  callback: Callable | None = None) -> tuple[np.ndarray, Any]:
    """Solve one :class:`~focalstack.recon.problem.Problem` with the registered ``solver``, every unset
    parameter chosen from the data (``lambda_`` relative, as ``--lambda``)."""
    record = get_solver(solver)
    record.check(iterations=iterations, lambda_=lambda_)
    return record.run(prob, iterations=iterations, lambda_=lambda_, truth=truth, score=score, callback=callback)


def reconstruct(stack: FocalStack, *, solver: str = DEFAULT_SOLVER, weighting: str = DEFAULT_WEIGHTING,
                views: int | None = None, margin: int | None = None, iterations: int | None = None,
                lambda_: float | None = None, truth: LightField | None = None,
                progress: Callable[[int], None] | None = None, source: str | None = None,
                camera_check: bool = False) -> LightField:
    """Reconstruct the light field of ``stack`` on the reference plane, per colour channel.

    Parameters
    ----------
    stack : FocalStack
        Physical- or matched-grid stack.
    solver : str, default :data:`~focalstack.recon.DEFAULT_SOLVER`
        A solver of :data:`focalstack.recon.registry.SOLVERS`.
    weighting : {"none", "paper", "noise"}, default :data:`DEFAULT_WEIGHTING`
    views : int or None
        Reconstruct on a ``views x views`` grid (default: the stack camera's).
    margin : int or None
        Extra light-field pixels per side (default: the largest shear's reach).
    iterations, lambda_ : optional
        Override the data-chosen iteration limit / regularisation weight (relative to the
        weighted operator's ``||A||^2``, at most :data:`~focalstack.recon.problem.MAX_LAMBDA`).
    truth : LightField or None
        Record the maximum refocusing error after every iteration (never used to choose anything).
    progress : callable or None
        Called with 1 after every iteration of every channel (a progress bar).
    source : str or None
        Path of the stack, for the provenance.
    camera_check : bool, default False
        Check that the stack fits its stated aperture (:func:`~focalstack.recon.camera_check.check_camera`,
        which ``focalstack recon`` runs by default): its record goes under ``"camera_check"`` and its message,
        if any, under ``"warnings"`` (which ``focalstack recon`` prints). It costs a few seconds whatever the
        stack's size (binned to at most 64 px), more than a small solve: sweeps and studies leave it off.

    Returns
    -------
    LightField
        float32, with ``extra["reconstruction"]``: solver, weighting record, margin,
        views, each channel's history, the camera check and its warnings.
    """
    get_solver(solver).check(iterations=iterations, lambda_=lambda_)
    _, problems, weighting_record = problem(stack, weighting=weighting, views=views, margin=margin)
    op = problems[0].operator
    true_data = None
    if truth is not None:
        check_same_camera(op.camera, truth.camera, aspects=("grid",), what="the light fields differ in")
        if truth.channels != stack.channels:
            raise FocalstackError(f"the true light field has {truth.channels} channel(s), the stack {stack.channels}")
        common = min(op.margin, truth.margin)
        true_data = np.asarray(crop_to_margin(truth.data, truth.margin, common), dtype=np.float64)
    result = np.zeros((*op.shape_in, len(problems)), dtype=np.float32)
    histories = []
    for c, prob in enumerate(problems):
        score = None
        if true_data is not None:
            truth_c = true_data if true_data.ndim == 4 else true_data[..., c]
            score_true = refocusing_score(truth_c, op.camera, margin=common)
            score = lambda x, s=score_true: s(crop_to_margin(x, op.margin, common))  # noqa: E731
        callback = None if progress is None else progress_callback(progress)
        with warnings.catch_warnings():  # kept in the history notes; the CLI prints them once
            warnings.simplefilter("ignore", SolverWarning)
            x, history = solve_problem(solver, prob, iterations=iterations, lambda_=lambda_, score=score,
                                       callback=callback)
        result[..., c] = x
        histories.append(history.to_dict())
    record = {"solver": solver, **weighting_record, "margin": op.margin, "views": list(op.camera.views),
              "resampled": stack.grid == "physical", "stack": source,
              "history": histories if len(problems) > 1 else histories[0]}
    if camera_check:  # does the stack fit its stated aperture? (focalstack.recon.camera_check; never raises)
        check = check_camera(stack)
        record["camera_check"] = check.to_dict()
        record["warnings"] = [check.message] if check.message else []
    data = result if stack.channels > 1 else result[..., 0]
    made = provenance(stack=source, stack_provenance=stack.provenance, solver=solver, weighting=weighting)
    return LightField(data, op.camera, op.margin, made, {"reconstruction": record})
