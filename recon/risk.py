r"""Stein's unbiased risk estimate of a predicted stack: how far a reconstruction's stack is from the noise-free one.

For data ``y`` with white Gaussian noise of variance ``v_i`` per pixel of plane ``i`` and any map of the data to
a predicted stack, :math:`\hat\mu(y) = A x(y)`, Stein's lemma makes

.. math:: \mathrm{SURE} = \|\hat\mu(y) - y\|^2 - \mathrm{tr}\,V + 2\,\mathrm{tr}(V J),
          \qquad \mathrm{tr}(V J) \approx b^T\big(\hat\mu(y + \epsilon b) - \hat\mu(y)\big)/\epsilon,

an unbiased estimate of :math:`E\|\hat\mu - A x_{true}\|^2` (:math:`J` the map's Jacobian), with the divergence
from one shadow solve on data perturbed by a probe ``b ~ N(0, V)`` (Ramani, Blu and Unser, IEEE Trans. Image
Process. 17, 2008; ``eps`` = :data:`SURE_STEP`). Weighted by the noise (``whitened``), every residual and the
probe's response are divided by ``v_i``, the trace becomes the number of data, and the estimate is that of
:math:`E\|\hat\mu - A x_{true}\|^2_{V^{-1}}`, each datum by what it is worth.

It needs the noise to be white with the stated variance (detector noise, a declared noise): Monte Carlo noise is
zero on a black background and large on bright surfaces. The solvers use it to stop an iteration
(:func:`~focalstack.recon.solvers.fista`, :func:`~focalstack.recon.solvers.cg`), to choose a weight
(:func:`~focalstack.recon.layer_tv.risk_weight`) and to choose the prior's spectrum
(:func:`~focalstack.recon.priors.fit_prior`).
"""

from __future__ import annotations

import numpy as np

#: Perturbation of the shadow solve, in units of the noise: large enough that float32 iterates (relative
#: precision 6e-8 of stacks up to 1e4 noise units) keep the divergence, small enough for a map that is not linear.
SURE_STEP = 0.05


class RiskEstimate:
    """Monte Carlo SURE of predicted stacks of ``data`` (module docstring).

    Parameters
    ----------
    data : ndarray, shape (N, H, W)
        The stack.
    variance : float or array of N floats
        Noise variance per pixel of each plane.
    whitened : bool, default False
        Weight each datum by its noise (module docstring).
    seed : int, default 0
        Seed of the probe: the same data give the same estimates.

    Attributes
    ----------
    data : ndarray
        The perturbed data ``y + eps b`` for the shadow solve.
    """

    def __init__(self, data: np.ndarray, variance, *, whitened: bool = False, seed: int = 0) -> None:
        v = np.broadcast_to(np.asarray(variance, dtype=float), (data.shape[0],))
        self.probe = np.random.default_rng(seed).standard_normal(data.shape) * np.sqrt(v)[:, None, None]
        self.weights = 1.0 / v[:, None, None] if whitened else np.ones((data.shape[0], 1, 1))
        self.trace = float(data.size) if whitened else float(v.sum()) * float(np.prod(data.shape[1:]))
        self.size = data.size
        self.data = data + SURE_STEP * self.probe

    def __call__(self, residual: np.ndarray, prediction: np.ndarray, shadow_prediction: np.ndarray) -> float:
        """SURE from the residual ``A x - y`` and both predictions ``A x`` (of the data and of :attr:`data`)."""
        divergence = float(np.vdot(self.probe * self.weights, shadow_prediction - prediction)) / SURE_STEP
        return float(np.vdot(residual * self.weights, residual)) - self.trace + 2.0 * divergence

    def per_datum(self, residual: np.ndarray, prediction: np.ndarray, shadow_prediction: np.ndarray) -> float:
        """The estimate divided by the number of data (whitened: 0 for a prediction as good as the noise-free stack)."""
        return self(residual, prediction, shadow_prediction) / self.size
