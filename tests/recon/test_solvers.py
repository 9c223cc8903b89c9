"""Solvers against closed-form answers, and against each other."""

import warnings

import numpy as np
import pytest

from focalstack.camera import Camera, Plane
from focalstack.errors import FocalstackError
from focalstack.recon import registry
from focalstack.recon.linop import LinearOperator
from focalstack.recon.operators import FocalStackOperator
from focalstack.recon.solvers import (
    CLIP_RESIDUAL_FLOOR,
    CLIP_RESIDUAL_LIMIT,
    RCOND,
    SolverWarning,
    cg,
    direct,
    fista,
    gd,
)


class Matrix(LinearOperator):
    def __init__(self, a):
        self.a = a
        self.shape_in, self.shape_out = (a.shape[1],), (a.shape[0],)

    def _forward(self, x):
        return self.a @ x

    def _adjoint(self, y):
        return self.a.T @ y


def dense(op):
    n = int(np.prod(op.shape_in))
    return np.stack([op.forward(e.reshape(op.shape_in)).ravel() for e in np.eye(n)], axis=1)


def small_camera(distances=(0.0526, 0.0528, 0.053), views=(3, 3), resolution=(5, 6)):
    planes = tuple(Plane.graphene(d) for d in distances[:-1]) + (Plane.opaque(distances[-1]),)
    return Camera(0.05, 0.006, 10e-6, resolution, planes, views=views)


RNG = np.random.default_rng(7)
A = RNG.random((6, 10))        # underdetermined, positive: the minimum-norm solution is unique
Y = RNG.random(6)


def test_projected_gd_and_fista_converge_to_the_nonnegative_least_squares_solution():
    """Oracle: scipy's active-set NNLS (Lawson-Hanson), an independent algorithm."""
    from scipy.optimize import nnls

    a = RNG.standard_normal((12, 8))   # overdetermined, mixed signs: the constraint is active somewhere
    y = RNG.standard_normal(12)
    expected, _ = nnls(a, y)
    assert (expected == 0).any() and (expected > 0).any()
    x_gd, history_gd = gd(Matrix(a), y, iterations=4000)
    x_fista, history_fista = fista(Matrix(a), y, iterations=4000)
    np.testing.assert_allclose(x_gd, expected, atol=1e-6)
    np.testing.assert_allclose(x_fista, expected, atol=1e-6)
    # Projected gradient with step 1/L decreases the objective monotonically; FISTA reaches it sooner.
    assert np.all(np.diff(history_gd.residual) <= 1e-12)
    first = lambda h: next(k for k, r in enumerate(h.residual) if r <= h.residual[-1] * (1 + 1e-6))  # noqa: E731
    assert first(history_fista) < first(history_gd) / 3


def test_gd_without_projection_converges_to_the_least_squares_solution():
    a = RNG.standard_normal((12, 8))
    y = RNG.standard_normal(12)
    x, history = gd(Matrix(a), y, iterations=4000, nonnegative=False)
    np.testing.assert_allclose(x, np.linalg.lstsq(a, y, rcond=None)[0], atol=1e-8)
    # The history is of the returned array: its last residual is the residual of x.
    assert history.residual[-1] == pytest.approx(np.linalg.norm(a @ x - y), rel=1e-12)


def test_gd_starts_from_the_least_squares_multiple_of_the_backprojection():
    """One step of size 0 leaves x_0: c A^T y with the c that minimises ||c A A^T y - y|| (scalar least squares)."""
    op = Matrix(A)
    x, _ = gd(op, Y, iterations=1, step=1e-300, nonnegative=False)
    b = A @ (A.T @ Y)
    c = np.linalg.lstsq(b[:, None], Y, rcond=None)[0][0]
    np.testing.assert_allclose(x, c * (A.T @ Y), rtol=1e-12)
    # Scale-free: the same start for data times 1000.
    x_big, _ = gd(op, 1000 * Y, iterations=1, step=1e-300, nonnegative=False)
    np.testing.assert_allclose(x_big, 1000 * x, rtol=1e-12)


def test_steps_past_the_convergence_limit_are_refused():
    limit = 2.0 / np.linalg.norm(A, 2) ** 2
    for solver in (gd, fista):
        with pytest.raises(FocalstackError, match="convergence limit"):
            solver(Matrix(A), Y, step=1.001 * limit)


def test_norm_of_the_focal_stack_operator_bounds_its_dense_spectral_norm():
    """||A||^2 from the spectrum (free) against the largest singular value of the dense matrix."""
    op = FocalStackOperator(small_camera(resolution=(6, 7)), margin=2)
    exact = np.linalg.norm(dense(op), 2) ** 2
    bound = op.norm_squared()
    assert exact <= bound * (1 + 1e-12) and bound <= 1.3 * exact


@pytest.mark.parametrize("lam", [0.0, 0.05])
def test_cg_matches_closed_form(lam):
    x, history = cg(Matrix(A), Y, lambda_=lam, tol=1e-12, iterations=50)
    expected = np.linalg.pinv(A) @ Y if lam == 0 else np.linalg.solve(A.T @ A + lam * np.eye(10), A.T @ Y)
    np.testing.assert_allclose(x, expected, atol=1e-9)
    assert history.notes["stopped"] == "tolerance" and history.iterations <= 12


def test_direct_matches_dense_tikhonov():
    op = FocalStackOperator(small_camera(), boundary="periodic", margin=2)
    rng = np.random.default_rng(1)
    y = rng.random(op.shape_out)
    lam = 1e-3 * op.norm_squared()
    x, history = direct(op, y, lambda_=lam, nonnegative=False)
    a = dense(op)
    open_columns = np.repeat(op.camera.open_cells.ravel(), np.prod(op.grid))
    expected = np.zeros(a.shape[1])
    ao = a[:, open_columns]
    expected[open_columns] = np.linalg.solve(ao.T @ ao + lam * np.eye(ao.shape[1]), ao.T @ y.ravel())
    np.testing.assert_allclose(x.ravel(), expected, atol=1e-9 * np.abs(expected).max())
    assert history.iterations == 1


def test_cg_and_direct_reach_the_same_minimum_norm_solution():
    op = FocalStackOperator(small_camera(), boundary="periodic", margin=2)
    z = np.random.default_rng(2).random(op.shape_out)
    y = op.forward(op.adjoint(z))        # data whose minimum-norm solution is A^T z
    minimum_norm = op.adjoint(z)
    x_direct, _ = direct(op, y, nonnegative=False)
    x_cg, history = cg(op, y, tol=1e-10, iterations=400)
    scale = np.abs(minimum_norm).max()
    np.testing.assert_allclose(x_direct, minimum_norm, atol=1e-6 * scale)
    np.testing.assert_allclose(x_cg, minimum_norm, atol=1e-4 * scale)
    np.testing.assert_allclose(x_cg, x_direct, atol=1e-4 * scale)


def test_exact_recovery_when_determined():
    """Two views, two planes: per frequency A(f) is 2 x 2 and invertible except at f_x = 0.

    At ``f_x = 0`` both views look the same to every plane, so a truth whose row means
    (the ``f_x = 0`` part) agree between the views is recovered exactly.
    """
    op = FocalStackOperator(small_camera((0.0528, 0.053), views=(1, 2), resolution=(5, 11)),
                            boundary="periodic", margin=3)
    truth = np.random.default_rng(3).random(op.shape_in)
    truth += 0.5 - truth.mean(axis=3, keepdims=True)
    x_direct, _ = direct(op, op.forward(truth), nonnegative=False)
    np.testing.assert_allclose(x_direct, truth, atol=1e-10)
    x_cg, _ = cg(op, op.forward(truth), tol=1e-13, iterations=300)
    np.testing.assert_allclose(x_cg, truth, atol=1e-6)


def test_direct_beats_gd_on_the_physical_boundary():
    """Zero boundary, mirror-extended data: direct fits the interior far better than 25 gd steps."""
    cam = small_camera((0.0505, 0.0515, 0.053), views=(3, 3), resolution=(24, 24))
    op = FocalStackOperator(cam)
    yy, xx = np.mgrid[:op.grid[0], :op.grid[1]]
    scene = 1 + 0.5 * np.sin(xx / 3.0) * np.cos(yy / 4.0)
    truth = np.where(cam.open_cells[..., None, None], scene, 0.0)
    y = op.forward(truth)
    x_gd, h_gd = gd(op, y)
    x_direct, h_direct = direct(op, y, lambda_=1e-8)
    assert h_direct.residual[-1] < 0.1 * h_gd.residual[-1]
    assert h_direct.residual[-1] < 1e-3 * np.linalg.norm(y)


def test_direct_warns_when_the_clip_breaks_an_amplified_solution():
    """Disks at 32 px, noise-free, lambda 0: rcond 1e-10 amplifies the mirror seams; the clip then fails."""
    from focalstack.studies.problems import make_problem, problem_point

    problem = make_problem(problem_point(scene="disks", source="analytic", resolution=32, views=7, supersample=2))
    op, y = problem.operator, problem.stack
    with pytest.warns(SolverWarning, match="clipping the negative values"):
        x_bad, h_bad = direct(op, y, rcond=1e-10)
    assert problem.max_re(x_bad) > 0.5 and h_bad.notes["warnings"]
    assert h_bad.notes["residual_before_clip"] < 1e-3 < CLIP_RESIDUAL_LIMIT * np.linalg.norm(y) < h_bad.residual[-1]
    x_bad_raw, _ = direct(op, y, rcond=1e-10, nonnegative=False)
    assert problem.max_re(x_bad_raw) < 0.02  # unclipped, the amplified components are invisible to refocusing
    with warnings.catch_warnings():
        warnings.simplefilter("error", SolverWarning)
        x, history = direct(op, y)
    assert history.settings["rcond"] == RCOND["zero"] and history.notes["warnings"] == []
    assert problem.max_re(x) < 0.05 and history.notes["amplification"] < 1.5


def _disks_32():
    from focalstack.studies.problems import make_problem, problem_point

    return make_problem(problem_point(scene="disks", source="analytic", resolution=32, views=7, supersample=2))


def test_direct_default_weight_is_at_least_as_accurate_as_gd():
    """Noise-free disks, 32 px, 7x7 views: RE of direct at the CLI weight (1e-4 ||A||^2) against 25 gd steps."""
    problem = _disks_32()
    op, y = problem.operator, problem.stack
    scale = op.norm_squared()
    with warnings.catch_warnings():
        warnings.simplefilter("error", SolverWarning)     # the CLI default solves cleanly
        x_direct, _ = direct(op, y, lambda_=1e-4 * scale)
    x_gd, _ = gd(op, y, iterations=25)
    assert problem.max_re(x_direct) <= problem.max_re(x_gd)


def test_direct_warns_on_a_tenfold_clip_rise_below_the_absolute_limit():
    """rcond 3e-7 on the disks: the clip takes the residual from 0.02 % to 8 %, under the absolute 10 % rise."""
    problem = _disks_32()
    op, y = problem.operator, problem.stack
    with pytest.warns(SolverWarning, match="clipping the negative values"):
        x, history = direct(op, y, rcond=3e-7)
    before, after = history.notes["residual_before_clip"], history.residual[-1] / np.linalg.norm(y)
    assert after < before + CLIP_RESIDUAL_LIMIT and after > max(10 * before, CLIP_RESIDUAL_FLOOR)
    assert problem.max_re(x) > 0.07    # the warning is deserved: the clipped light field refocuses badly


def test_history_score_and_callback():
    op = FocalStackOperator(small_camera(), margin=2)
    truth = np.random.default_rng(5).random(op.shape_in)
    truth[~op.camera.open_cells] = 0
    seen = []
    x, history = cg(op, op.forward(truth), iterations=5, truth=truth, callback=lambda k, x, h: seen.append(k))
    assert seen == [1, 2, 3, 4, 5] and len(history.score) == 5 and len(history.time) == 5
    assert history.score[-1] < history.score[0] and np.all(np.diff(history.time) >= 0)
    assert set(history.to_dict()) >= {"time", "residual", "objective", "max_re"}


@pytest.mark.parametrize("call, message", [
    (lambda op, y: registry.get_solver("magic"), "unknown solver"),
    (lambda op, y: cg(op, y[:1]), "shape"),
    (lambda op, y: cg(op, y * np.nan), "NaN"),
    (lambda op, y: gd(op, y, iterations=0), "iterations"),
    (lambda op, y: direct(op, y, lambda_=-1), "lambda"),
    (lambda op, y: gd(op, np.zeros_like(y)), "black"),
    (lambda op, y: direct(Matrix(A), Y), "FocalStackOperator"),
])
def test_bad_solver_input(call, message):
    op = FocalStackOperator(small_camera(), margin=1)
    with pytest.raises(FocalstackError, match=message):
        call(op, np.ones(op.shape_out))


# ---------------------------------------------------------------------- the data-chosen Tikhonov weight
def dense_gcv(a, y, lam):
    """GCV of Tikhonov on a dense matrix: ||(I - H) y||^2 / trace(I - H)^2, H = A (A^T A + lam)^-1 A^T."""
    hat = a @ np.linalg.solve(a.T @ a + lam * np.eye(a.shape[1]), a.T)
    residual = y - hat @ y
    return float(residual @ residual) / float(np.trace(np.eye(a.shape[0]) - hat)) ** 2


def test_gcv_weight_is_the_minimiser_of_the_dense_gcv_function():
    """On a periodic operator (whose per-frequency form is exact), the closed-form GCV search finds the weight
    that minimises GCV computed from the dense matrix (an independent computation: hat matrix and trace)."""
    from focalstack.recon.regularisation import frequency_multiplicity, gcv_weight

    op = FocalStackOperator(small_camera(), boundary="periodic", margin=2)
    rng = np.random.default_rng(3)
    truth = rng.random(op.shape_in)
    truth[~op.camera.open_cells] = 0
    y = op.forward(truth) + 0.02 * rng.standard_normal(op.shape_out)
    eigenvalues, vectors = op.gram_eigen
    n = op.plane_distances.size
    coeff = np.einsum("yxik,iyx->yxk", vectors.conj(), op.extended_spectrum(y))
    chosen = gcv_weight(eigenvalues.reshape(-1, n), coeff.reshape(-1, n), frequency_multiplicity(op.fft_shape))
    a = dense(op)[:, np.repeat(op.camera.open_cells.ravel(), np.prod(op.grid))]
    grid = op.norm_squared() * np.logspace(-6, 1, 36)
    values = [dense_gcv(a, y.ravel(), lam) for lam in grid]
    best = grid[int(np.argmin(values))]
    assert best / 1.6 < chosen < best * 1.6  # the dense grid's own spacing is a factor 1.58
    assert dense_gcv(a, y.ravel(), chosen) <= min(values) * (1 + 1e-6)


def test_the_amplification_cap_raises_only_a_weight_that_would_amplify():
    from focalstack.recon.regularisation import MAX_AMPLIFICATION, amplification, data_chosen_weight

    op = FocalStackOperator(small_camera(), margin=2)
    rng = np.random.default_rng(4)
    eigenvalues = np.abs(rng.standard_normal((50, 3))) * np.logspace(-8, 0, 50)[:, None]
    coefficients = rng.standard_normal((50, 3)) + 1j * rng.standard_normal((50, 3))
    multiplicity = np.ones(50)
    assert amplification(eigenvalues, coefficients, multiplicity, 1e-12) > MAX_AMPLIFICATION
    assert amplification(eigenvalues, coefficients, multiplicity, 1e6) < 1e-3  # it falls as the weight grows
    # Through data_chosen_weight (on an operator grid of that size): never above the cap.
    grid = np.prod(op.fft_shape[:1]) * (op.fft_shape[1] // 2 + 1)
    ev = np.abs(rng.standard_normal((grid, 3))) * np.logspace(-9, 0, grid)[:, None]
    co = rng.standard_normal((grid, 3)) * (1 + np.logspace(0, 4, grid))[:, None]
    weight, record = data_chosen_weight(op, ev, co)
    assert record["amplification"] <= MAX_AMPLIFICATION * (1 + 1e-6)
    assert weight >= record["gcv"] and record["capped"] == (weight > record["gcv"])


def test_the_noise_free_weights_of_direct_and_layers_hold_on_model_consistent_data():
    """Noise-free data (the discrepancy principle has no noise to aim at): the data-chosen weights of direct and
    layers come within 1.25 of the best of a sweep (the issue-18 bound) on the analytic disks."""
    from focalstack.recon.metrics import score_lightfield
    from focalstack.recon.reconstruct import reconstruct

    stack, truth = _noise_free_disks()
    for solver in ("direct", "layers"):
        default = score_lightfield(reconstruct(stack, solver=solver), truth)["max_re"]
        best = min(score_lightfield(reconstruct(stack, solver=solver, lambda_=w), truth)["max_re"]
                   for w in np.logspace(-7, 1, 17))
        assert default <= 1.25 * best, (solver, default, best)


def _noise_free_disks():
    from focalstack.camera import required_margin
    from focalstack.files import LightField
    from focalstack.lightfield.synthesis import synthesize_stack
    from focalstack.scenes.analytic import analytic_lightfield
    from focalstack.studies.study import study_scene

    scene = study_scene("disks", resolution=32, views=5)
    truth = LightField(analytic_lightfield(scene), scene.camera, required_margin(scene.camera))
    return synthesize_stack(truth), truth
