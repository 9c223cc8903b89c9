"""Operator algebra (``.H``, ``@``, ``+``, ``-``, scalar ``*``, ``Diagonal``, ``Identity``) and ``to_scipy``.

Oracles: dense matrices drawn here and the composite's matrix built column by column from unit
vectors (never the composite's own formula), the dense least-squares solution of ``numpy.linalg``,
and SciPy's ``lsmr`` (an independent Krylov method) against our CGLS.
"""

from functools import lru_cache

import numpy as np
import pytest
from scipy.sparse.linalg import aslinearoperator, lsmr

from focalstack.camera import Camera, Plane
from focalstack.errors import FocalstackError
from focalstack.files import FocalStack
from focalstack.recon.linop import (
    AdjointOperator,
    Diagonal,
    Identity,
    LinearOperator,
    ProductOperator,
    ScaledOperator,
    SumOperator,
    dot_test,
)
from focalstack.recon.operators import FocalStackOperator, refocus_operator
from focalstack.recon.reconstruct import problem
from focalstack.recon.solvers import cg, gd


class Dense(LinearOperator):
    """A matrix acting on C-order flattened arrays of ``shape_in``, giving arrays of ``shape_out``."""

    def __init__(self, matrix, shape_in, shape_out):
        assert matrix.shape == (np.prod(shape_out), np.prod(shape_in))
        self.matrix, self.shape_in, self.shape_out = matrix, tuple(shape_in), tuple(shape_out)

    def _forward(self, x):
        return (self.matrix @ x.ravel()).reshape(self.shape_out)

    def _adjoint(self, y):
        return (self.matrix.T @ y.ravel()).reshape(self.shape_in)


def materialise(op):
    """The matrix of ``op`` on flattened vectors: column ``k`` is ``A e_k``."""
    n = int(np.prod(op.shape_in))
    return np.stack([op.forward(e.reshape(op.shape_in)).ravel() for e in np.eye(n)], axis=1)


@lru_cache
def matrix_of_f():
    """The matrix of :data:`F` (90 x 2754), once: row ``k`` is ``F^T e_k`` (90 adjoints, not 2754
    forwards; the adjoint is exact, ``test_operators.py`` dot-tests it)."""
    n = int(np.prod(F.shape_out))
    return np.stack([F.adjoint(e.reshape(F.shape_out)).ravel() for e in np.eye(n)])


def top_eigenvalue(matrix):
    """Largest eigenvalue of ``M^T M``, from the small Gram matrix ``M M^T``."""
    return float(np.linalg.eigvalsh(matrix @ matrix.T)[-1])


def camera(resolution=(5, 6), views=(3, 3), distances=(0.0522, 0.0526, 0.053)):
    planes = tuple(Plane.graphene(d) for d in distances[:-1]) + (Plane.opaque(distances[-1]),)
    return Camera(0.05, 0.006, 10e-6, resolution, planes, views=views)


RNG = np.random.default_rng(11)
MA = RNG.standard_normal((6, 12))
MB = RNG.standard_normal((12, 5))
A = Dense(MA, (3, 4), (2, 3))          # (3, 4) -> (2, 3)
B = Dense(MB, (5,), (3, 4))            # (5,) -> (3, 4)
A2 = Dense(RNG.standard_normal((6, 12)), (3, 4), (2, 3))
W = RNG.uniform(0.5, 2.0, (2, 1))      # broadcast over the last axis of A's output
CAM = camera()
F = FocalStackOperator(CAM)
D = Diagonal(np.array([1 / 0.03, 2.0, 0.7])[:, None, None], F.shape_out)


#: name -> (composite, its dense matrix computed from the pieces' dense matrices)
CASES = {
    "adjoint": (lambda: A.H, lambda: MA.T),
    "product": (lambda: A @ B, lambda: MA @ MB),
    "sum": (lambda: A + A2, lambda: MA + A2.matrix),
    "difference": (lambda: A - A2, lambda: MA - A2.matrix),
    "scalar-left": (lambda: 2.5 * A, lambda: 2.5 * MA),
    "scalar-right": (lambda: A * -0.5, lambda: -0.5 * MA),
    "numpy-scalar": (lambda: np.float64(3.0) * A, lambda: 3.0 * MA),
    "negation": (lambda: -A, lambda: -MA),
    "diagonal": (lambda: Diagonal(W, (2, 3)) @ A, lambda: np.diag(np.broadcast_to(W, (2, 3)).ravel()) @ MA),
    "identity": (lambda: Identity((2, 3)) @ A @ Identity((3, 4)), lambda: MA),
    "nested": (lambda: (A @ B).H @ (3 * A - A2).H.H @ B, lambda: (MA @ MB).T @ (3 * MA - A2.matrix) @ MB),
    "adjoint-of-product": (lambda: (A @ B).H, lambda: MB.T @ MA.T),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_composite_matrix_is_the_algebra_of_the_dense_matrices(name):
    build, expected = CASES[name]
    op = build()
    assert isinstance(op, LinearOperator)
    assert op.shape == expected().shape == (np.prod(op.shape_out), np.prod(op.shape_in))
    np.testing.assert_allclose(materialise(op), expected(), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(materialise(op.H), expected().T, rtol=1e-13, atol=1e-13)
    x = RNG.standard_normal(op.shape_in)
    np.testing.assert_allclose(op.normal(x).ravel(), expected().T @ expected() @ x.ravel(), rtol=1e-12, atol=1e-12)
    for seed in range(3):
        assert dot_test(op, rng=seed, rtol=1e-12) <= 1e-12


def test_product_applies_the_right_operator_first():
    x = RNG.standard_normal(B.shape_in)
    np.testing.assert_allclose((A @ B).forward(x), A.forward(B.forward(x)), rtol=1e-14)
    np.testing.assert_allclose(A @ (B @ x), (A @ B).forward(x), rtol=1e-14)   # A @ array is A.forward(array)


#: Composites of the real focal-stack operator: every one passes the dot-test to float64 round-off.
FOCAL = {
    "F.H": lambda: F.H,
    "D @ F": lambda: D @ F,
    "F.H @ D": lambda: F.H @ D,
    "(D @ F).H @ (D @ F)": lambda: (D @ F).H @ (D @ F),
    "F + F": lambda: F + F,
    "F - 0.25 F": lambda: F - 0.25 * F,
    "-2 D @ F": lambda: -2 * D @ F,
    "F - refocus stack": lambda: F - FocalStackOperator(CAM, margin=F.margin, plane_distances=CAM.plane_distances,
                                                        weights=[1.0, 1.0, 1.0]),
    "refocus @ F.H": lambda: refocus_operator(CAM, 0.0524, margin=F.margin) @ F.H,
    "periodic D @ F": lambda: (Diagonal(np.arange(1.0, 4.0)[:, None, None], (3, *F.grid))
                               @ FocalStackOperator(CAM, margin=F.margin, boundary="periodic")),
}


@pytest.mark.parametrize("name", sorted(FOCAL))
def test_dot_test_of_focal_stack_composites(name):
    op = FOCAL[name]()
    for seed in range(3):
        assert dot_test(op, rng=seed, rtol=1e-12) <= 1e-12


def test_diagonal_at_focal_stack_operator_is_the_matrix_product():
    """``D @ F`` against diag(d) times the matrix of the bare operator, both materialised from unit vectors."""
    d = np.broadcast_to(D.weights, F.shape_out).ravel()
    np.testing.assert_allclose(materialise(D @ F), d[:, None] * matrix_of_f(), rtol=1e-13, atol=1e-15)


def test_data_weighting_is_diagonal_at_the_operator():
    """``Diagonal(d) @ A`` is the weighted operator ``reconstruct.problem`` builds (weights folded into the kernels)."""
    lf = np.random.default_rng(3).uniform(0.2, 1.0, F.shape_in)
    noisy = F.forward(lf) + 1e-3 * np.random.default_rng(4).standard_normal(F.shape_out)
    stack = FocalStack(noisy.astype(np.float32), CAM, "matched")
    _, (prob,), record = problem(stack, weighting="noise")
    d = np.asarray(record["data_weights"])
    assert np.ptp(d) > 0.1 * d.max()                       # a weighting that matters
    bare = FocalStackOperator(CAM, margin=prob.operator.margin)
    weighted = Diagonal(d[:, None, None], bare.shape_out) @ bare
    x = RNG.standard_normal(bare.shape_in)
    y = RNG.standard_normal(bare.shape_out)
    np.testing.assert_allclose(weighted.forward(x), prob.operator.forward(x), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(weighted.adjoint(y), prob.operator.adjoint(y), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(prob.data, d[:, None, None] * stack.data.astype(np.float64), rtol=1e-12)
    # The solvers take the composite: CGLS on both forms of the problem gives the same iterates (a few
    # steps: round-off, different in the two forms, grows along the iteration of an ill-posed problem).
    x_composite, _ = cg(weighted, prob.data, iterations=8, tol=0.0)
    x_folded, _ = cg(prob.operator, prob.data, iterations=8, tol=0.0)
    np.testing.assert_allclose(x_composite, x_folded, rtol=1e-8, atol=1e-10 * np.abs(x_folded).max())


def test_bare_operators_keep_their_spectral_norm_and_composites_get_power_iteration():
    """``norm_squared``: closed form on the bare operator (an upper bound), power iteration on a composite."""
    sigma = top_eigenvalue(matrix_of_f())
    bound = F.norm_squared()
    assert bound == pytest.approx(float(np.sum(F.weights**2)) / CAM.n_open, rel=1e-15)
    assert sigma <= bound * (1 + 1e-12)
    weighted = D @ F
    d = np.broadcast_to(D.weights, F.shape_out).ravel()
    sigma_weighted = top_eigenvalue(d[:, None] * matrix_of_f())
    assert weighted.norm_squared(iterations=300) == pytest.approx(sigma_weighted, rel=1e-6)
    # Power iteration approaches from below; the top singular values of F lie close together (slow).
    assert 0.999 * 4 * sigma <= (2.0 * F).norm_squared(iterations=300) <= 4 * sigma * (1 + 1e-12)
    x, history = gd(weighted, weighted.forward(np.ones(F.shape_in)), iterations=3)   # a step from the estimate
    assert np.all(np.diff(history.residual) < 0)


@pytest.mark.parametrize("build, message", [
    (lambda: A @ A, r"cannot compose .* output shape \(2, 3\) is not the left one's input shape \(3, 4\)"),
    (lambda: B @ A, r"cannot compose"),
    (lambda: A + B, r"cannot add .* shapes \(3, 4\) -> \(2, 3\) and \(5,\) -> \(3, 4\) differ"),
    (lambda: A - A.H, r"cannot add"),
    (lambda: F @ D, r"cannot compose FocalStackOperator"),
    (lambda: D @ F.H, r"cannot compose"),
    (lambda: F + FocalStackOperator(CAM, margin=F.margin + 1), r"cannot add"),
    (lambda: Diagonal(np.ones(4), (2, 3)), r"Diagonal weights of shape \(4,\) do not broadcast to \(2, 3\)"),
    (lambda: Diagonal(np.ones((3, 1)), (1, 4)), r"do not broadcast to \(1, 4\)"),
    (lambda: Diagonal([1.0, np.nan]), r"Diagonal weights must be finite real numbers"),
    (lambda: Diagonal([1 + 1j]), r"finite real numbers"),
    (lambda: Diagonal(np.ones(3), (3, 0)), r"Diagonal shape must be a tuple of positive integers"),
    (lambda: Identity((2.0, 3)), r"Identity shape must be a tuple of positive integers"),
    (lambda: np.inf * A, r"operator scale must be a finite number"),
    (lambda: (A @ B).forward(np.ones((3, 4))), r"ProductOperator input has shape \(3, 4\), expected \(5,\)"),
    (lambda: A.H.adjoint(np.ones((2, 3))), r"AdjointOperator adjoint input has shape \(2, 3\), expected \(3, 4\)"),
])
def test_mismatches_are_refused_in_one_line(build, message):
    with pytest.raises(FocalstackError, match=message) as info:
        build()
    assert "\n" not in str(info.value)


def test_algebra_types_and_what_it_refuses():
    assert A.H.H is A and isinstance(A.H, AdjointOperator)
    assert isinstance(A @ B, ProductOperator) and isinstance(A + A2, SumOperator)
    assert isinstance(2 * A, ScaledOperator) and isinstance(np.float32(2) * A, ScaledOperator)
    assert isinstance(F @ F.H, ProductOperator)       # the real operator gets the algebra by inheritance
    for bad in (lambda: "2" * A, lambda: A * A, lambda: A + 1.0, lambda: True * A, lambda: A @ [1.0]):
        with pytest.raises(TypeError):
            bad()


def test_to_scipy_is_the_operator_on_flattened_vectors():
    for op in (A @ B, D @ F):
        s = op.to_scipy()
        assert s.shape == op.shape and s.dtype == np.float64
        x = RNG.standard_normal(op.shape[1])
        y = RNG.standard_normal(op.shape[0])
        np.testing.assert_allclose(s.matvec(x), op.forward(x.reshape(op.shape_in)).ravel(), rtol=1e-14)
        np.testing.assert_allclose(s.rmatvec(y), op.adjoint(y.reshape(op.shape_out)).ravel(), rtol=1e-14)
        np.testing.assert_allclose(s.T @ y, s.rmatvec(y), rtol=1e-14)
        np.testing.assert_allclose(aslinearoperator(s).matvec(x[:, None])[:, 0], s.matvec(x), rtol=1e-14)
    np.testing.assert_allclose((A @ B).to_scipy() @ np.eye(5), MA @ MB, rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("lam", [0.0, 1e-3])
def test_scipy_lsmr_on_the_focal_stack_operator_matches_cg_and_dense_least_squares(lam):
    """``lsmr(A.to_scipy(), y, damp=sqrt(lambda))`` and ``cg(A, y, lambda_=lambda)`` solve the same problem.

    Oracle: the dense minimiser of ``||Ax - y||^2 + lambda ||x||^2`` of least norm, from the dual
    (``N n_pixels``-sized) system of ``A`` materialised from unit vectors.
    Both iterative solutions are within ``1e-9`` (relative, in norm) of it; measured: ``3e-13`` (lsmr)
    and ``3e-12`` (cg), for a Gram matrix of condition number ``9e3``.
    """
    op = Diagonal(np.array([1 / 0.03, 1 / 0.03, 1.0])[:, None, None], F.shape_out) @ F   # the "paper" weighting
    truth = np.random.default_rng(5).uniform(0.0, 1.0, F.shape_in)
    y = op.forward(truth) + 0.01 * np.random.default_rng(6).standard_normal(op.shape_out)
    matrix = np.broadcast_to(op.left.weights, F.shape_out).ravel()[:, None] * matrix_of_f()   # 90 x 2754
    # The least-norm minimiser is in the row space: x = M^T (M M^T + lambda)^+ y, a 90 x 90 system.
    gram = matrix @ matrix.T
    expected = matrix.T @ (np.linalg.pinv(gram, rcond=1e-13, hermitian=True) if lam == 0
                           else np.linalg.inv(gram + lam * np.eye(len(gram)))) @ y.ravel()
    result = lsmr(op.to_scipy(), y.ravel(), damp=np.sqrt(lam), atol=1e-14, btol=1e-14, maxiter=5000)
    x_lsmr = result[0]
    x_cg, history = cg(op, y, lambda_=lam, iterations=5000, tol=1e-13)
    assert history.notes["stopped"] == "tolerance"
    scale = np.linalg.norm(expected)
    assert np.linalg.norm(x_lsmr - expected) <= 1e-9 * scale
    assert np.linalg.norm(x_cg.ravel() - expected) <= 1e-9 * scale
    assert np.linalg.norm(x_cg.ravel() - x_lsmr) <= 1e-9 * scale
