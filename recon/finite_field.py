r"""The posterior mean of the disparity layers with the data only where the stack has pixels.

:func:`~focalstack.recon.priors.prior` solves on the circulant FFT grid, the stack extended beyond
its edges (:meth:`~focalstack.recon.operators.FocalStackOperator.extended_spectrum`): the extension is
a guess, read as data, and the deconvolution carries it inwards. Here the same Gaussian prior (the
layer variances :math:`c_k(f)` and the noise :math:`v_i` of a :class:`~focalstack.recon.priors.PriorFit`)
meets the data only on the measured pixels: with the layer images :math:`u_k` on the FFT grid
(``P_y x P_x``, :math:`n_F` pixels), :math:`T_i u = M\,\mathcal F^{-1}(\sum_k B_{ik} \hat u_k)` the
stack they make cut to the measured field ``M``, the posterior mean minimises

.. math:: J(u) = \sum_i \frac{n_F}{\tilde v_i} \|T_i u - y_i\|^2 + \sum_f m_f \sum_k \frac{|\hat u_k(f)|^2}{c_k(f)}

(:math:`\tilde v_i = n_F v_i`, the noise of the unnormalised spectrum as the fit holds it; :math:`m_f`
the rfft grid's multiplicities, so the last term is :math:`u^T C^{-1} u`). Its normal equations
:math:`(T^T W T + C^{-1}) u = T^T W y` are solved by conjugate gradients, preconditioned by the same
system without the cut (the closed form of ``prior``, an ``K x K`` solve per frequency): where the
field were the whole grid the first step would be the answer.

This module holds the system and the solver; :func:`~focalstack.recon.priors.finite_field_mean` poses it for a
fitted prior (with the stack's mean level as the prior's mean, and the closed form as the start) and
:func:`~focalstack.recon.priors.prior` returns its answer by default (``field="finite"``). The hyperparameters
are still learned on the extended stack (the EM is periodic); ``tv`` starts from this mean and reads the data on the
same pixels (:mod:`focalstack.recon.layer_tv`).

Measured (``bench/design_gap.py``, ``disks-far`` at 48 px, 5 x 5 views, 256 spp, 1000 photons; the
held fit's hyperparameters): max RE 0.0372 -> 0.0339 on the rule's 5 planes, 0.0541 -> 0.0425 and
0.0383 -> 0.0312 on two optimised designs; on a stack the layer model describes exactly but for the
field's edges, the loss of the noise-free scene falls from 0.020 / 0.036 / 0.028 to 0.011 / 0.018 /
0.013, what :mod:`focalstack.design.expected_error` predicts for an unbounded field (0.011 / 0.017 / 0.010).
Where the scene lies on black well inside the field, the extension guesses right and nothing changes: on the
demo's disks (``make demo``, 151 px, 11 x 11 views) max RE 0.0407 either way.
"""

from __future__ import annotations

import warnings

import numpy as np
import scipy.fft as sfft

from focalstack.checks import integer, number
from focalstack.errors import FocalstackError
from focalstack.recon.history import SolverWarning
from focalstack.recon.layers import LayerBasis
from focalstack.threads import thread_count

#: Relative residual of the normal equations at which the solve stops.
TOLERANCE = 3e-5
#: Most conjugate-gradient iterations.
MAX_ITERATIONS = 500


class FiniteFieldSystem:
    """The normal equations of :math:`J` (module docstring), on real layer images ``(K, P_y, P_x)``.

    Parameters
    ----------
    basis : LayerBasis
        The layers and their per-frequency matrices :math:`B(f)` ``(F, N, K)``; its operator must have the zero
        boundary (a field with edges).
    noise : array of N floats
        :math:`\tilde v_i`, each plane's noise variance of the unnormalised spectrum.
    variance : ndarray, shape (F, K)
        :math:`c_k(f)`, the layer variances (as the closed form uses them: capped).

    Attributes
    ----------
    shape : (K, P_y, P_x)
        The unknowns: one real image per layer on the FFT grid.
    field : tuple of slices
        Where the measured stack ``(N, n_y, n_x)`` lies on the grid (the operator's margin).
    """

    def __init__(self, basis: LayerBasis, noise, variance: np.ndarray) -> None:
        operator = basis.operator
        if operator.boundary != "zero":
            raise FocalstackError("the finite-field solve needs the operator's zero boundary (a field with edges)")
        self.grid = operator.fft_shape
        self.pixels = float(np.prod(self.grid))
        self.b = basis.projected                                            # (F, N, K)
        n_planes, n_layers = self.b.shape[1:]
        self.shape = (n_layers, *self.grid)
        self.noise = np.broadcast_to(np.asarray(noise, dtype=float), (n_planes,))
        self.variance = np.asarray(variance, dtype=float)
        if self.variance.shape != (self.b.shape[0], n_layers) or not (self.variance > 0).all():
            raise FocalstackError(f"the layer variances must be positive, one per frequency and layer "
                                  f"{(self.b.shape[0], n_layers)}, got {self.variance.shape}")
        self.field = operator.interior
        self.stack_shape = (n_planes, *self.grid)
        whitened = self.b / np.sqrt(self.noise)[None, :, None]
        normal = np.einsum("fik,fil->fkl", whitened.conj(), whitened)
        normal[:, np.arange(n_layers), np.arange(n_layers)] += 1.0 / self.variance
        # The K x K inverse, not Woodbury's N x N form C - C B~^H (I + B~ C B~^H)^-1 B~ C: that form's
        # subtraction cancels where a layer's gain times its variance nears MAX_SNR (a noise-free stack), and the
        # preconditioned residual then read ~0 (the noise-free 48 px panel disks stopped after one step, max RE
        # 0.0146 against 0.0090); its set-up was 0.15 s against 1.3-1.9 s on the demo's stack.
        self.periodic_inverse = np.linalg.inv(normal)                        # (F, K, K)

    def spectrum(self, images: np.ndarray) -> np.ndarray:
        """Flattened ``rfft2`` of images on the grid, ``(F, count)``."""
        return sfft.rfft2(images, workers=thread_count()).reshape(images.shape[0], -1).T

    def images(self, spectrum: np.ndarray) -> np.ndarray:
        """The images of a flattened spectrum ``(F, count)``: the inverse of :meth:`spectrum`."""
        return sfft.irfft2(spectrum.T.reshape(spectrum.shape[1], self.grid[0], -1), s=self.grid,
                           workers=thread_count())

    def stack(self, layers: np.ndarray) -> np.ndarray:
        """:math:`T u`: the measured field of the stack the layer images make, ``(N, n_y, n_x)``."""
        return self.images(np.einsum("fik,fk->fi", self.b, self.spectrum(layers)))[self.field]

    def stack_adjoint(self, stack: np.ndarray) -> np.ndarray:
        """:math:`T^T r`: a measured-field stack back onto the layer images (zero beyond the field)."""
        placed = np.zeros(self.stack_shape)
        placed[self.field] = stack
        return self.images(np.einsum("fik,fi->fk", self.b.conj(), self.spectrum(placed)))

    def weighted(self, stack: np.ndarray) -> np.ndarray:
        """:math:`W r`: each plane over its pixel noise variance."""
        return stack * (self.pixels / self.noise)[:, None, None]

    def normal(self, layers: np.ndarray) -> np.ndarray:
        """:math:`(T^T W T + C^{-1}) u`."""
        prior = self.pixels * self.images(self.spectrum(layers) / self.variance)
        return self.stack_adjoint(self.weighted(self.stack(layers))) + prior

    def precondition(self, residual: np.ndarray) -> np.ndarray:
        """The periodic system's inverse: per frequency :math:`(B^H V^{-1} B + C^{-1})^{-1}`."""
        return self.images(np.einsum("fkl,fl->fk", self.periodic_inverse, self.spectrum(residual))) / self.pixels


def conjugate_gradients(system, rhs: np.ndarray, *, start: np.ndarray | None = None,
                        reference: np.ndarray | None = None, tolerance: float = TOLERANCE,
                        max_iterations: int = MAX_ITERATIONS) -> tuple[np.ndarray, list[float]]:
    r"""Preconditioned conjugate gradients on ``system.normal`` (symmetric positive definite) with the
    preconditioner ``system.precondition`` (:math:`M`), from ``start`` (default zero): the solution of
    ``normal(x) = rhs`` and the residual after each iteration relative to ``reference`` (default ``rhs``), both
    in the preconditioner's norm (:math:`\sqrt{r^T M r / b^T M b}`, the same scale whatever the start; a
    problem posed for a deviation from a known part gives the whole problem's right-hand side as the
    reference, so that the tolerance keeps its meaning). A solve that stops at ``max_iterations`` warns
    (:class:`~focalstack.recon.history.SolverWarning`)."""
    tolerance = number("tolerance", tolerance, low=0)
    max_iterations = integer("max iterations", max_iterations, minimum=1)
    x = np.zeros_like(rhs) if start is None else np.array(start, dtype=float)
    residuals: list[float] = []
    reference = rhs if reference is None else reference
    scale = float(np.vdot(reference, system.precondition(reference)))
    residual = rhs - system.normal(x) if start is not None else rhs.copy()
    step = system.precondition(residual)
    product = float(np.vdot(residual, step))
    if scale <= 0 or product <= tolerance**2 * scale:
        return x, residuals
    direction = step.copy()
    for _ in range(max_iterations):
        image = system.normal(direction)
        length = product / float(np.vdot(direction, image))
        x += length * direction
        residual -= length * image
        step = system.precondition(residual)
        previous, product = product, float(np.vdot(residual, step))
        residuals.append(float(np.sqrt(max(product, 0.0) / scale)))
        if residuals[-1] <= tolerance:
            break
        direction = step + (product / previous) * direction
    else:
        warnings.warn(f"conjugate gradients: relative residual {residuals[-1]:.2g} after {max_iterations} "
                      f"iterations (tolerance {tolerance:g})", SolverWarning, stacklevel=2)
    return x, residuals
