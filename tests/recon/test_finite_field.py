"""The posterior mean with the data only on the measured field (recon/finite_field.py) against independent oracles."""

import copy
from dataclasses import replace

import numpy as np
import pytest
import scipy.fft as sfft

from focalstack.camera import Camera, Plane
from focalstack.errors import FocalstackError
from focalstack.recon.finite_field import TOLERANCE, conjugate_gradients
from focalstack.recon.layers import layers_to_lightfield
from focalstack.recon.operators import FocalStackOperator
from focalstack.recon.priors import finite_field_mean, fit_prior, prior


def camera(resolution=16):
    distances = (0.0512, 0.0530, 0.0560)
    planes = tuple(Plane.graphene(d) for d in distances[:-1]) + (Plane.opaque(distances[-1]),)
    return Camera(0.05, 0.006, 60e-6, (resolution, resolution), planes, views=(3, 3), working_range=(0.3, 3.0))


def layered_scene(op, rng, *, border):
    """Layer images that are black within ``border`` pixels of the FFT grid's edge, and their stack on the
    whole grid through the disc basis (the scene the layer model describes, cut by the field only)."""
    basis = op.layer_basis()
    k = basis.disparities.size
    images = np.zeros((k, *op.fft_shape))
    images[:, border:-border, border:-border] = rng.uniform(0.0, 1.0, (k, op.fft_shape[0] - 2 * border,
                                                                      op.fft_shape[1] - 2 * border))
    z = sfft.rfft2(images).reshape(k, -1).T
    full = sfft.irfft2(np.einsum("fik,fk->fi", basis.projected, z).T.reshape(-1, op.fft_shape[0], op.fft_shape[1] // 2 + 1),
                       s=op.fft_shape)
    return z, full


def fitted(resolution=16, seed=0, noise=1e-4):
    op = FocalStackOperator(camera(resolution), aperture="disc")
    rng = np.random.default_rng(seed)
    z, full = layered_scene(op, rng, border=3)
    m = op.margin
    ny, nx = op.camera.resolution
    y = full[:, m:m + ny, m:m + nx] + rng.normal(0.0, np.sqrt(noise), (full.shape[0], ny, nx))
    return op, fit_prior(op, y, noise_variance=noise, iterations=4), y, z, full


def test_stack_adjoint_and_symmetric_normal_equations():
    """<T u, r> = <u, T^T r>, and the normal operator is symmetric and positive."""
    op, fit, *_ = fitted()
    system = fit.finite_field_system
    rng = np.random.default_rng(3)
    u, v = rng.standard_normal(system.shape), rng.standard_normal(system.shape)
    r = rng.standard_normal((3, *op.camera.resolution))
    assert np.vdot(system.stack(u), r) == pytest.approx(np.vdot(u, system.stack_adjoint(r)), rel=1e-10)
    assert np.vdot(u, system.normal(v)) == pytest.approx(np.vdot(system.normal(u), v), rel=1e-10)
    assert np.vdot(u, system.normal(u)) > 0


def test_the_uncut_field_is_the_closed_form():
    """With the field the whole grid, the solve is the closed form of ``prior`` (the per-frequency N x N
    solve of recon/priors.py) on the whole grid's data, and the preconditioner makes it one step."""
    op, fit, _, _, full = fitted()
    system = copy.copy(fit.finite_field_system)   # the fit's own is held: cut this one only
    system.field = (slice(None),) * 3
    layers, residuals = conjugate_gradients(system, system.stack_adjoint(system.weighted(full)), tolerance=1e-10)
    closed = replace(fit, data_spectrum=sfft.rfft2(full).reshape(full.shape[0], -1).T)
    np.testing.assert_allclose(system.spectrum(layers), closed.mean, rtol=1e-8, atol=1e-8 * np.abs(closed.mean).max())
    assert len(residuals) <= 2


@pytest.fixture(scope="module")
def dense_cut_solve():
    """A cut system at 8 px, its right-hand side and the answer of a dense solve of its normal equations
    (assembled column by column)."""
    op, fit, y, *_ = fitted(resolution=8)
    system = fit.finite_field_system
    size = int(np.prod(system.shape))
    dense = np.column_stack([system.normal(e.reshape(system.shape)).ravel() for e in np.eye(size)])
    rhs = system.stack_adjoint(system.weighted(y))
    return system, rhs, np.linalg.solve(dense, rhs.ravel()).reshape(system.shape)


def test_conjugate_gradients_solve_the_cut_system(dense_cut_solve):
    """On the cut field the solve meets a dense solve of the same normal equations."""
    system, rhs, expected = dense_cut_solve
    layers, residuals = conjugate_gradients(system, rhs, tolerance=1e-11, max_iterations=2000)
    np.testing.assert_allclose(layers, expected, atol=1e-8 * np.abs(expected).max())
    assert residuals[-1] <= 1e-11


def test_the_cut_field_recovers_what_the_extension_guesses():
    """A scene the layers describe, with content up to the field's edges: its light field is recovered better
    with the data where they are than from the stack extended by its edges (the closed form)."""
    op, fit, y, z, _ = fitted(resolution=24, seed=1)
    coefficients, notes = finite_field_mean(fit, y)
    truth = layers_to_lightfield(fit.basis, z)
    error_finite = np.linalg.norm(layers_to_lightfield(fit.basis, coefficients) - truth)
    error_periodic = np.linalg.norm(fit.lightfield - truth)
    assert error_finite < 0.9 * error_periodic, (error_finite, error_periodic)   # 0.79 here (seeds 0-3: 0.68-0.79)
    assert notes["iterations"] == len(notes["residual"]) and notes["residual"][-1] <= TOLERANCE
    # prior's default solve is this one; its closed form of the stack extended by its edges is the start.
    x, history = prior(op, y, noise_variance=1e-4, iterations=4)
    extended, _ = prior(op, y, noise_variance=1e-4, iterations=4, field="extended")
    np.testing.assert_allclose(extended, fit.lightfield, rtol=0, atol=1e-12 * np.abs(extended).max())
    assert np.linalg.norm(x - truth) < 0.9 * np.linalg.norm(extended - truth)
    assert history.notes["finite_field"]["iterations"] >= 1


def test_a_start_at_the_solution_takes_no_step(dense_cut_solve):
    """Started at the answer of its system (the dense solve), the solve stops before its first step."""
    system, rhs, expected = dense_cut_solve
    layers, residuals = conjugate_gradients(system, rhs, start=expected, tolerance=1e-8)
    assert residuals == [] and np.array_equal(layers, expected)


@pytest.mark.parametrize("noise", [1e-4, 0.0])
@pytest.mark.filterwarnings("ignore::focalstack.recon.history.SolverWarning")  # a constant stack's misfit
def test_a_constant_stack_is_a_constant_light_field(noise):
    """A constant scene (the stack ``w_i c`` on every pixel, noisy or noise-free): every open view is the
    constant; the layers beyond the field, which no datum sees, do not pull the field's edges towards black."""
    op = FocalStackOperator(camera(24), aperture="disc")
    level = 0.37
    y = np.asarray(op.weights, dtype=float)[:, None, None] * level * np.ones(op.shape_out)
    x, history = prior(op, y, noise_variance=max(noise, 1e-12), iterations=4)
    views = x[op.camera.open_cells]
    np.testing.assert_allclose(views, level, rtol=1e-4)


@pytest.mark.filterwarnings("ignore::focalstack.recon.history.SolverWarning")  # a constant stack's misfit
def test_bad_input_is_refused():
    op, fit, y, *_ = fitted()
    with pytest.raises(FocalstackError, match="finite stack"):
        finite_field_mean(fit, y[:, :-1])
    with pytest.raises(FocalstackError, match="finite stack"):
        finite_field_mean(fit, np.where(y > 0.5, np.nan, y))
    periodic = FocalStackOperator(camera(), aperture="disc", boundary="periodic", margin=8)
    with pytest.raises(FocalstackError, match="zero boundary"):
        fit_prior(periodic, np.ones(periodic.shape_out), noise_variance=1e-4, iterations=1).finite_field_system
    system = fit.finite_field_system
    with pytest.raises(FocalstackError, match="layer variances must be positive"):
        type(system)(fit.basis, fit.noise, np.zeros_like(system.variance))
