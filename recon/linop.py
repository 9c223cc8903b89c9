r"""Linear operators with known shapes, a forward map and its exact adjoint.

The convention follows PyLops / SigPy: an operator :math:`A` maps arrays of shape
``shape_in`` to arrays of shape ``shape_out``; :meth:`LinearOperator.forward`
computes :math:`A x`, :meth:`LinearOperator.adjoint` computes :math:`A^T y` (real
operators, so the adjoint is the transpose) and :meth:`LinearOperator.normal`
computes :math:`A^T A x`. :func:`dot_test` checks
:math:`\langle A x, y\rangle = \langle x, A^T y\rangle` on random vectors, which every
operator of the package passes to about ``1e-12`` in float64.

Operators act on single-channel arrays; :func:`apply_per_channel` maps any
function of such arrays over a trailing colour axis.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from .errors import FocalstackError


class LinearOperator:
    """Base class: a real linear map between arrays of fixed shapes.

    Subclasses set ``shape_in``, ``shape_out`` and ``dtype`` and implement
    :meth:`_forward` and :meth:`_adjoint`; the public methods check shapes and
    finiteness so that a wrong array fails with one line instead of deep inside
    an FFT.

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

    def forward(self, x: np.ndarray) -> np.ndarray:
        """``A x`` for ``x`` of shape ``shape_in``."""
        return self._forward(self._checked(x, self.shape_in, "input"))

    def adjoint(self, y: np.ndarray) -> np.ndarray:
        """``A^T y`` for ``y`` of shape ``shape_out``."""
        return self._adjoint(self._checked(y, self.shape_out, "adjoint input"))

    def normal(self, x: np.ndarray) -> np.ndarray:
        """``A^T A x``, the gradient of ``||A x||^2 / 2``."""
        return self.adjoint(self.forward(x))

    def _forward(self, x: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _adjoint(self, y: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _checked(self, a: np.ndarray, shape: tuple[int, ...], what: str) -> np.ndarray:
        a = np.asarray(a)
        if a.shape != tuple(shape):
            raise FocalstackError(f"{type(self).__name__} {what} has shape {a.shape}, expected {tuple(shape)}")
        a = a.astype(self.dtype, copy=False)
        if not np.isfinite(a).all():
            raise FocalstackError(f"{type(self).__name__} {what} contains NaN or infinite values")
        return a

    def __repr__(self) -> str:
        return f"{type(self).__name__}(shape_in={self.shape_in}, shape_out={self.shape_out})"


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
