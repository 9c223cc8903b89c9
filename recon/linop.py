r"""Linear operators with known shapes, a forward map and its exact adjoint, and their algebra.

The convention follows PyLops / SigPy: an operator :math:`A` maps arrays of shape
``shape_in`` to arrays of shape ``shape_out``; :meth:`LinearOperator.forward`
computes :math:`A x`, :meth:`LinearOperator.adjoint` computes :math:`A^T y` (real
operators, so the adjoint is the transpose) and :meth:`LinearOperator.normal`
computes :math:`A^T A x`. :func:`dot_test` checks
:math:`\langle A x, y\rangle = \langle x, A^T y\rangle` on random vectors, which every
operator of the package passes to about ``1e-12`` in float64.

Shapes. ``shape_in`` is PyLops' ``dims`` (the model), ``shape_out`` its ``dimsd`` (the
data); the matrix of the operator on flattened (C-order) vectors has
``shape = (prod(shape_out), prod(shape_in))``, the ``shape`` of
:class:`scipy.sparse.linalg.LinearOperator` and of a PyLops operator. :meth:`LinearOperator.to_scipy`
gives that flattened view, so SciPy's ``lsqr`` / ``lsmr`` / ``cg`` (and PyLops, which
wraps SciPy operators with ``pylops.aslinearoperator``) run on any operator here.

Algebra (every result is again a :class:`LinearOperator` with its own shapes, exact
adjoint and :meth:`~LinearOperator.normal`, so :func:`dot_test` and every solver of
:mod:`focalstack.recon.solvers` take it):

* ``A.H`` -- :math:`A^T`, from ``A.shape_out`` to ``A.shape_in`` (``A.H.H`` is ``A``);
* ``A @ B`` -- :math:`AB`, ``B`` first, from ``B.shape_in`` to ``A.shape_out``;
  its adjoint is :math:`B^T A^T`;
* ``A + B``, ``A - B`` -- :math:`A \pm B`, both with the same ``shape_in`` and ``shape_out``;
* ``c * A``, ``A * c``, ``-A`` -- :math:`cA` for a finite real number ``c``;
* ``A @ x`` for an array ``x`` -- ``A.forward(x)``, as in PyLops.

Incompatible shapes are refused in one line (:class:`~focalstack.errors.FocalstackError`).
:class:`Diagonal` multiplies elementwise by fixed weights and :class:`Identity` is the
identity, so the per-plane data weighting :math:`D = \mathrm{diag}(d_i)` of
:mod:`focalstack.recon.weighting` is one composition on a focal-stack operator ``A``::

    D = Diagonal(d[:, None, None], A.shape_out)    # d_i broadcast over each plane's pixels
    weighted = D @ A                               # min ||D (A x - S)||: data D S

which is the operator :func:`focalstack.recon.reconstruct.problem` builds with the weights
folded into the kernels. The solvers that use the operator's spectrum (``direct``,
``prior``, ``layers``, ``tv``, and the closed-form :math:`\|A\|^2` of
:meth:`~LinearOperator.norm_squared`) need a bare
:class:`~focalstack.recon.operators.FocalStackOperator`; ``cg``, ``gd`` and ``fista`` take
any operator (the last two estimate :math:`\|A\|^2` of a composite by power iteration).

Operators act on single-channel arrays; :func:`apply_per_channel` maps any
function of such arrays over a trailing colour axis.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np

from focalstack.checks import is_integer, is_number, number
from focalstack.errors import FocalstackError


class LinearOperator:
    """Base class: a real linear map between arrays of fixed shapes.

    Subclasses set ``shape_in``, ``shape_out`` and ``dtype`` and implement
    :meth:`_forward` and :meth:`_adjoint`; the public methods check shapes and
    finiteness so that a wrong array fails with one line instead of deep inside
    an FFT. Every subclass gets the algebra of the module docstring (``.H``, ``@``,
    ``+``, ``-``, scalar ``*``) and :meth:`to_scipy` for free.

    Attributes
    ----------
    shape_in : tuple of int
        Shape of the arrays the operator acts on.
    shape_out : tuple of int
        Shape of its results.
    dtype : numpy.dtype
        Floating type of the computation (float64).
    """

    shape_in: tuple[int, ...]
    shape_out: tuple[int, ...]
    dtype = np.dtype(np.float64)
    #: NumPy defers to the operator, so ``numpy.float64(2) * A`` scales ``A`` instead of making an object array.
    __array_ufunc__ = None

    @property
    def shape(self) -> tuple[int, int]:
        """``(prod(shape_out), prod(shape_in))``: the matrix shape on flattened vectors (SciPy, PyLops)."""
        return math.prod(self.shape_out), math.prod(self.shape_in)

    @property
    def H(self) -> LinearOperator:
        """The adjoint :math:`A^T` as an operator (``shape_out -> shape_in``); ``A.H.H`` is ``A``."""
        return AdjointOperator(self)

    def __matmul__(self, other: Any) -> Any:
        if isinstance(other, LinearOperator):
            return ProductOperator(self, other)
        if isinstance(other, np.ndarray):
            return self.forward(other)
        return NotImplemented

    def __add__(self, other: Any) -> Any:
        return SumOperator(self, other) if isinstance(other, LinearOperator) else NotImplemented

    def __sub__(self, other: Any) -> Any:
        return SumOperator(self, -other) if isinstance(other, LinearOperator) else NotImplemented

    def __mul__(self, other: Any) -> Any:
        return ScaledOperator(other, self) if is_number(other) else NotImplemented

    __rmul__ = __mul__

    def __neg__(self) -> LinearOperator:
        return ScaledOperator(-1.0, self)

    def to_scipy(self):
        """This operator as a :class:`scipy.sparse.linalg.LinearOperator` on flattened vectors.

        ``matvec(v)`` is ``forward(v.reshape(shape_in)).ravel()`` and ``rmatvec`` the same
        with the adjoint (C order both ways); ``shape`` is :attr:`shape` and ``dtype``
        float64. SciPy's ``lsqr``, ``lsmr``, ``cg`` and ``svds``, and PyLops through
        ``pylops.aslinearoperator``, take it as it is.
        """
        from scipy.sparse.linalg import LinearOperator as ScipyOperator

        return ScipyOperator(self.shape, dtype=self.dtype,
                             matvec=lambda v: self.forward(np.reshape(v, self.shape_in)).ravel(),
                             rmatvec=lambda v: self.adjoint(np.reshape(v, self.shape_out)).ravel())

    def forward(self, x: np.ndarray) -> np.ndarray:
        """``A x`` for ``x`` of shape ``shape_in``."""
        return self._forward(self.checked(x, self.shape_in, "input"))

    def adjoint(self, y: np.ndarray) -> np.ndarray:
        """``A^T y`` for ``y`` of shape ``shape_out``."""
        return self._adjoint(self.checked(y, self.shape_out, "adjoint input"))

    def normal(self, x: np.ndarray) -> np.ndarray:
        """``A^T A x``, the gradient of ``||A x||^2 / 2``."""
        return self.adjoint(self.forward(x))

    def check_data(self, data: np.ndarray) -> np.ndarray:
        """The data ``y`` of a problem ``min ||A x - y||`` as float64 of ``shape_out`` (:meth:`checked`)."""
        return self.checked(data, self.shape_out, "data")

    def norm_squared(self, iterations: int = 30, rng: int = 0) -> float:
        r""":math:`\|A\|^2`, the largest eigenvalue of :math:`A^T A`, by ``iterations`` power steps (cached).

        An estimate from below; operators that know theirs in closed form override this
        (:meth:`focalstack.recon.operators.FocalStackOperator.norm_squared`, an upper bound).
        """
        cached = self.__dict__.get("_norm_squared_estimate")
        if cached is not None and cached[0] >= iterations:
            return cached[1]
        x = np.random.default_rng(rng).standard_normal(self.shape_in)
        x /= np.linalg.norm(x)
        estimate = 0.0
        for _ in range(iterations):
            z = self.normal(x)
            estimate = float(np.linalg.norm(z))
            if estimate == 0:
                raise FocalstackError("the operator maps everything to zero")
            x = z / estimate
        self._norm_squared_estimate = (iterations, estimate)
        return estimate

    def _forward(self, x: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _adjoint(self, y: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def checked(self, a: np.ndarray, shape: tuple[int, ...], what: str) -> np.ndarray:
        """``a`` as a float64 array of ``shape``, or a one-line refusal naming ``what`` (wrong shape, NaN, inf)."""
        a = np.asarray(a)
        if a.shape != tuple(shape):
            raise FocalstackError(f"{type(self).__name__} {what} has shape {a.shape}, expected {tuple(shape)}")
        a = a.astype(self.dtype, copy=False)
        if not np.isfinite(a).all():
            raise FocalstackError(f"{type(self).__name__} {what} contains NaN or infinite values")
        return a

    def __repr__(self) -> str:
        return f"{type(self).__name__}(shape_in={self.shape_in}, shape_out={self.shape_out})"


def _shape(shape: Any, what: str) -> tuple[int, ...]:
    """``shape`` as a tuple of positive integers, or a one-line refusal."""
    dims = tuple(shape) if isinstance(shape, (tuple, list)) else (shape,)
    if not dims or not all(is_integer(n) and n > 0 for n in dims):
        raise FocalstackError(f"{what} must be a tuple of positive integers, got {shape!r}")
    return tuple(int(n) for n in dims)


class Identity(LinearOperator):
    """The identity on arrays of shape ``shape``: ``shape_in = shape_out = shape``."""

    def __init__(self, shape: tuple[int, ...]) -> None:
        self.shape_in = self.shape_out = _shape(shape, "Identity shape")

    def _forward(self, x: np.ndarray) -> np.ndarray:
        return x.copy()

    _adjoint = _forward


class Diagonal(LinearOperator):
    r"""Elementwise weights: :math:`(D x)[k] = w[k]\,x[k]`, self-adjoint.

    Parameters
    ----------
    weights : array_like
        Finite real weights, broadcastable to ``shape`` (``d[:, None, None]`` weights the
        planes of a stack ``(N, n_y, n_x)``).
    shape : tuple of int or None
        ``shape_in = shape_out``; default ``weights.shape``.

    Examples
    --------
    The data weighting of :mod:`focalstack.recon.weighting` on a focal-stack operator ``A``:
    ``Diagonal(d[:, None, None], A.shape_out) @ A``.
    """

    def __init__(self, weights: Any, shape: tuple[int, ...] | None = None) -> None:
        w = np.asarray(weights)
        if not (np.issubdtype(w.dtype, np.number) and np.isrealobj(w)) or not np.isfinite(w).all():
            raise FocalstackError("Diagonal weights must be finite real numbers")
        self.shape_in = self.shape_out = _shape(w.shape if shape is None else shape, "Diagonal shape")
        try:
            fits = np.broadcast_shapes(w.shape, self.shape_in) == self.shape_in
        except ValueError:
            fits = False
        if not fits:
            raise FocalstackError(f"Diagonal weights of shape {w.shape} do not broadcast to {self.shape_in}")
        self.weights = w.astype(self.dtype)

    def _forward(self, x: np.ndarray) -> np.ndarray:
        return self.weights * x

    _adjoint = _forward


class AdjointOperator(LinearOperator):
    """:math:`A^T` of ``operator`` (``A.H``): forward is ``A``'s adjoint and the reverse."""

    def __init__(self, operator: LinearOperator) -> None:
        self.operator = operator
        self.shape_in, self.shape_out = operator.shape_out, operator.shape_in

    @property
    def H(self) -> LinearOperator:
        return self.operator

    def _forward(self, x: np.ndarray) -> np.ndarray:
        return self.operator._adjoint(x)

    def _adjoint(self, y: np.ndarray) -> np.ndarray:
        return self.operator._forward(y)

    def __repr__(self) -> str:
        return f"{self.operator!r}.H"


class ProductOperator(LinearOperator):
    """:math:`AB` (``A @ B``): ``B`` first; its adjoint is :math:`B^T A^T`."""

    def __init__(self, left: LinearOperator, right: LinearOperator) -> None:
        if tuple(left.shape_in) != tuple(right.shape_out):
            raise FocalstackError(f"cannot compose {left!r} @ {right!r}: the right operator's output shape "
                                  f"{tuple(right.shape_out)} is not the left one's input shape {tuple(left.shape_in)}")
        self.left, self.right = left, right
        self.shape_in, self.shape_out = right.shape_in, left.shape_out

    def _forward(self, x: np.ndarray) -> np.ndarray:
        return self.left._forward(self.right._forward(x))

    def _adjoint(self, y: np.ndarray) -> np.ndarray:
        return self.right._adjoint(self.left._adjoint(y))

    def __repr__(self) -> str:
        return f"({self.left!r} @ {self.right!r})"


class SumOperator(LinearOperator):
    """:math:`A + B` (``A + B``) of two operators with the same ``shape_in`` and ``shape_out``."""

    def __init__(self, first: LinearOperator, second: LinearOperator) -> None:
        if (tuple(first.shape_in), tuple(first.shape_out)) != (tuple(second.shape_in), tuple(second.shape_out)):
            raise FocalstackError(f"cannot add {first!r} and {second!r}: shapes {tuple(first.shape_in)} -> "
                                  f"{tuple(first.shape_out)} and {tuple(second.shape_in)} -> "
                                  f"{tuple(second.shape_out)} differ")
        self.first, self.second = first, second
        self.shape_in, self.shape_out = first.shape_in, first.shape_out

    def _forward(self, x: np.ndarray) -> np.ndarray:
        return self.first._forward(x) + self.second._forward(x)

    def _adjoint(self, y: np.ndarray) -> np.ndarray:
        return self.first._adjoint(y) + self.second._adjoint(y)

    def __repr__(self) -> str:
        return f"({self.first!r} + {self.second!r})"


class ScaledOperator(LinearOperator):
    """:math:`cA` (``c * A``, ``A * c``, ``-A``) for a finite real number ``c``."""

    def __init__(self, scale: float, operator: LinearOperator) -> None:
        self.scale = number("operator scale", scale)
        self.operator = operator
        self.shape_in, self.shape_out = operator.shape_in, operator.shape_out

    def _forward(self, x: np.ndarray) -> np.ndarray:
        return self.scale * self.operator._forward(x)

    def _adjoint(self, y: np.ndarray) -> np.ndarray:
        return self.scale * self.operator._adjoint(y)

    def __repr__(self) -> str:
        return f"{self.scale:g} * {self.operator!r}"


def dot_test(operator: LinearOperator, *, rng: np.random.Generator | int | None = None,
             rtol: float = 1e-6) -> float:
    r"""Check that ``operator.adjoint`` is the adjoint of ``operator.forward``.

    Draws standard normal ``x`` (``shape_in``) and ``y`` (``shape_out``) in float64 and
    compares both sides of :math:`\langle A x, y\rangle = \langle x, A^T y\rangle`.

    Parameters
    ----------
    operator : LinearOperator
        The operator to test.
    rng : numpy.random.Generator or int or None
        Random source (or seed) for the test vectors.
    rtol : float, default 1e-6
        Largest accepted relative mismatch.

    Returns
    -------
    float
        The scale-free mismatch
        :math:`|\langle Ax,y\rangle - \langle x,A^Ty\rangle| / (|\langle Ax,y\rangle| + |\langle x,A^Ty\rangle|)`.

    Raises
    ------
    FocalstackError
        When the mismatch exceeds ``rtol``.
    """
    rng = np.random.default_rng(rng)
    x = rng.standard_normal(operator.shape_in)
    y = rng.standard_normal(operator.shape_out)
    lhs = float(np.vdot(operator.forward(x).astype(np.float64), y))
    rhs = float(np.vdot(x, operator.adjoint(y).astype(np.float64)))
    scale = abs(lhs) + abs(rhs)
    mismatch = abs(lhs - rhs) / scale if scale > 0 else 0.0
    if not mismatch <= rtol:
        raise FocalstackError(f"dot-test failed for {operator!r}: <Ax,y> = {lhs:.12g} but <x,A^T y> = {rhs:.12g} "
                              f"(relative mismatch {mismatch:.2e} > {rtol:.0e})")
    return mismatch


def apply_per_channel(fn: Callable[[np.ndarray], np.ndarray], x: np.ndarray, channel_axis: int = -1) -> np.ndarray:
    """Apply a single-channel function to each slice of ``x`` along ``channel_axis``.

    The results are stacked back along the same axis, so ``apply_per_channel(op.forward,
    rgb_light_field)`` gives an RGB stack.
    """
    x = np.asarray(x)
    slices = [fn(np.take(x, c, axis=channel_axis)) for c in range(x.shape[channel_axis])]
    return np.stack(slices, axis=channel_axis)
