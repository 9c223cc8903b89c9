r"""Total variation on the disparity layers: the edges a Gaussian prior cannot keep.

The dimensionality-gap prior (:func:`focalstack.recon.priors.prior`) is a Wiener filter:
at spatial frequencies where every plane sees a layer through a strong defocus blur it
returns almost nothing (measured on the demo disks: the error of the central view equals
the truth's own power above 0.2 cycles per pixel). Scenes made of surfaces have sharp
edges, which a sparsity prior on the gradients of the layer images restores. With the
layer images :math:`z_k(\mathbf x)` at the disparities :math:`s_k` of
:func:`~focalstack.recon.layers.layer_disparities`, the stack they make
:math:`B z` (per frequency :math:`B(f) = A(f) E(f)`, :class:`~focalstack.recon.layers.LayerBasis`)
and the plane noise variances :math:`v_i`, :func:`tv` minimises

.. math:: \tfrac12 \sum_i \frac{\|(B z)_i - y_i\|^2}{v_i}
          + \mu \sum_k \frac{\mathrm{TV}(z_k)}{\sqrt{d_k / \max_j d_j}},
          \qquad \mathrm{TV}(z_k) = \sum_{\mathbf x} \|\nabla z_k(\mathbf x)\|_2,

and returns the light field :math:`x = E z`. The layer weights :math:`d_k` are those the
prior learns from the data (empirical Bayes): a layer the scene does not occupy costs more
to use, as a Laplace prior of scale :math:`\sqrt{d_k}` would make it.

Solver: Condat-Vu primal-dual iterations (Condat, JOTA 2013), started from the prior's
posterior mean, with :math:`L = \max_f \lambda_{max}(V^{-1/2} B B^H V^{-1/2})`,
:math:`\sigma = L/8` and :math:`\tau = 0.99 / (L/2 + 8\sigma)`
(:math:`\|\nabla\|^2 \le 8`), which satisfies :math:`1/\tau - \sigma\|\nabla\|^2 > L/2`.

The weight :math:`\mu` is chosen from the data by the discrepancy principle: the
residual on the measured pixels equals the noise,
:math:`\sum_i \|(Bz)_i - y_i\|^2_{\text{measured}} / v_i = n_{pixels} N`, found by
bisection in :math:`\log\mu` over :data:`WEIGHT_RANGE`, each trial :data:`TRIAL_ITERATIONS`
iterations from the prior. The trials stop early, so the final run, converged further at
the chosen weight, ends above the noise (measured misfit over noise: 1.11 on the demo disks,
1.17 on the full-size disks, 1.57 on a noisy textured plane): it errs on the side of
regularising more. The weight is relative, :math:`\mu = \mu_{rel} \sqrt L`: the misfit is in
units of the noise and the layers in units of the data over :math:`\|V^{-1/2}B\|`, so scaling the stack
leaves :math:`\mu_{rel}`, and the choice, unchanged.
"""

from __future__ import annotations

import numpy as np
import scipy.fft as sfft

from focalstack.checks import integer, number
from focalstack.errors import FocalstackError
from focalstack.recon.history import History, Recorder
from focalstack.recon.layers import layer_images, layers_to_lightfield
from focalstack.recon.linop import LinearOperator
from focalstack.recon.operators import FocalStackOperator
from focalstack.recon.priors import PriorFit, fit_prior
from focalstack.recon.problem import Problem, Solver

#: Primal-dual steps per recorded iteration (the light field is made only when it is recorded).
STEPS_PER_ITERATION = 10
#: Bisection trials of the discrepancy principle, and recorded iterations per trial.
WEIGHT_TRIALS = 6
TRIAL_ITERATIONS = 4
#: Bracket of the relative weight ``mu_rel`` that the bisection searches (the rendered disks choose ~0.1).
WEIGHT_RANGE = (1e-4, 1e0)
#: Smallest relative layer weight ``d_k / max d`` in the TV weights: an unused layer costs at most 100x.
LAYER_WEIGHT_FLOOR = 1e-4


class LayerGradient(LinearOperator):
    r"""Periodic forward differences of ``K`` images: ``(K, P_y, P_x) -> (2, K, P_y, P_x)``.

    :math:`(\nabla z)_0 = z(x+1) - z(x)`, :math:`(\nabla z)_1 = z(y+1) - z(y)`, wrapping at
    the edges like the FFT grid the layers live on; :math:`\|\nabla\|^2 \le 8`.
    """

    def __init__(self, shape: tuple[int, int, int]) -> None:
        self.shape_in = tuple(int(n) for n in shape)
        self.shape_out = (2, *self.shape_in)

    def _forward(self, z: np.ndarray) -> np.ndarray:
        d = np.empty((2, *z.shape), dtype=z.dtype)
        np.subtract(z[..., 1:], z[..., :-1], out=d[0, ..., :-1])
        np.subtract(z[..., 0], z[..., -1], out=d[0, ..., -1])
        np.subtract(z[..., 1:, :], z[..., :-1, :], out=d[1, ..., :-1, :])
        np.subtract(z[..., 0, :], z[..., -1, :], out=d[1, ..., -1, :])
        return d

    def _adjoint(self, p: np.ndarray) -> np.ndarray:
        out = np.empty(p.shape[1:], dtype=p.dtype)
        np.subtract(p[0, ..., :-1], p[0, ..., 1:], out=out[..., 1:])
        np.subtract(p[0, ..., -1], p[0, ..., 0], out=out[..., 0])
        out[..., 1:, :] += p[1, ..., :-1, :] - p[1, ..., 1:, :]
        out[..., 0, :] += p[1, ..., -1, :] - p[1, ..., 0, :]
        return out


class _LayerProblem:
    """The weighted data term of the layers on the operator's extended FFT grid, in single precision.

    ``B(f)`` is held plane by plane, ``(N, K, F)``, so that both products stream through
    contiguous memory (measured on the full disks, K = 51 layers on a 400 x 400 grid: ten
    times faster than one batched ``einsum`` over frequencies); float32 halves the traffic
    and changes the chosen weight and the light field by less than 1e-4.
    """

    def __init__(self, operator: FocalStackOperator, y: np.ndarray, noise_variance: np.ndarray, fit: PriorFit) -> None:
        self.operator, self.fit = operator, fit
        b = fit.basis.projected
        self.shape = operator.fft_shape
        self.half = (self.shape[0], self.shape[1] // 2 + 1)
        self.b = np.ascontiguousarray(b.transpose(1, 2, 0), dtype=np.complex64)  # (N, K, F)
        self.b_conj = self.b.conj()
        self.v = np.broadcast_to(np.asarray(noise_variance, dtype=float), (y.shape[0],)).copy()
        # The data as the prior sees them (extended onto the FFT grid), back in pixels.
        self.y = sfft.irfft2(fit.data_spectrum.T.reshape(y.shape[0], *self.half), s=self.shape,
                             workers=-1).astype(np.float32)
        m = operator.margin
        self.measured = (slice(None), slice(m, m + y.shape[1]), slice(m, m + y.shape[2]))
        bw = b / np.sqrt(self.v)[None, :, None]
        self.lipschitz = float(np.linalg.eigvalsh(np.einsum("fik,fjk->fij", bw, bw.conj())).max())
        self.target = float(y[0].size * y.shape[0])  # one unit of noise per measured datum

    def stack(self, z: np.ndarray) -> np.ndarray:
        """The planes ``B z`` of layer images ``z[k, y, x]``."""
        spectrum = sfft.rfft2(z, workers=-1).reshape(z.shape[0], -1)
        planes = np.stack([np.einsum("kf,kf->f", bi, spectrum) for bi in self.b])
        return sfft.irfft2(planes.reshape(-1, *self.half), s=self.shape, workers=-1)

    def back(self, r: np.ndarray) -> np.ndarray:
        """The adjoint ``B^H r`` of planes ``r[i, y, x]``: layer images."""
        spectrum = sfft.rfft2(r, workers=-1).reshape(r.shape[0], -1)
        layers = self.b_conj[0] * spectrum[0]
        for bi, ri in zip(self.b_conj[1:], spectrum[1:]):
            layers += bi * ri
        return sfft.irfft2(layers.reshape(-1, *self.half), s=self.shape, workers=-1)

    def misfit(self, z: np.ndarray) -> tuple[float, float]:
        """``(sum over measured pixels of r^2 / v, ||r||_2 there in data units)``, accumulated in float64."""
        r = (self.stack(z) - self.y)[self.measured].astype(np.float64)
        return float((r**2 / self.v[:, None, None]).sum()), float(np.linalg.norm(r))

    def lightfield(self, z: np.ndarray) -> np.ndarray:
        return layers_to_lightfield(self.fit.basis, sfft.rfft2(z.astype(np.float64), workers=-1).reshape(z.shape[0], -1).T)


def _primal_dual(problem: _LayerProblem, z: np.ndarray, p: np.ndarray, mu: np.ndarray, steps: int):
    """``steps`` Condat-Vu iterations from ``(z, p)`` with per-layer TV weights ``mu[k]``."""
    grad = LayerGradient(z.shape)
    sigma = np.float32(problem.lipschitz / 8.0)
    tau = np.float32(0.99 / (problem.lipschitz / 2.0 + 8.0 * sigma))
    inv_v = (1.0 / problem.v[:, None, None]).astype(np.float32)
    inv_mu = (1.0 / mu[:, None, None]).astype(np.float32)
    for _ in range(steps):
        step = problem.back((problem.stack(z) - problem.y) * inv_v)
        step += grad._adjoint(p)
        z_new = z - tau * step
        p += sigma * grad._forward(2.0 * z_new - z)
        norm = np.sqrt(p[0] ** 2 + p[1] ** 2)
        norm *= inv_mu
        np.maximum(norm, 1.0, out=norm)
        p /= norm  # project onto |p| <= mu_k
        z = z_new
    return z, p


def tv(operator: FocalStackOperator, data: np.ndarray, *, noise_variance, iterations: int = 50,
       weight: float | None = None, prior_iterations: int = 12, truth: np.ndarray | None = None,
       score=None, callback=None):
    r"""Total variation on the disparity layers, started from the learned prior (module docstring).

    Parameters
    ----------
    noise_variance : float or array of N floats
        Noise variance of each plane of ``data`` (the weighted stack on the reference grid).
    iterations : int, default 50
        Recorded iterations at the chosen weight, each :data:`STEPS_PER_ITERATION`
        primal-dual steps; the weight's bisection adds ``WEIGHT_TRIALS * TRIAL_ITERATIONS``.
        A fixed count, not a convergence test: on the 128 px room (not a scene the
        defaults are reported on) the objective still falls by 0.07 to 0.5 % per iteration
        at 50, and every further iteration costs as much as the last.
    weight : float or None
        Relative TV weight ``mu_rel`` (module docstring); ``None`` chooses it by the
        discrepancy principle.
    prior_iterations : int, default 12
        EM steps of the prior that gives the start and the layer weights.

    Returns
    -------
    x, History
        ``history.notes``: the chosen weight, the bisection's trials ``(mu_rel, misfit /
        target)`` and the prior's notes.
    """
    if not isinstance(operator, FocalStackOperator):
        raise FocalstackError("the tv solver needs a FocalStackOperator (its per-frequency matrices)")
    y = operator.check_data(data)
    iterations = integer("iterations", iterations, minimum=1)
    if weight is not None:
        weight = number("tv weight", weight, low=0)  # zero would leave the layers' null space unbounded
    history = History("tv", {"iterations": iterations, "steps_per_iteration": STEPS_PER_ITERATION,
                             "choice": "discrepancy" if weight is None else "given"})
    record = Recorder(history, operator, truth, score, callback)  # before the prior: its time is the solve's
    fit = fit_prior(operator, y, noise_variance=noise_variance, iterations=prior_iterations)
    problem = _LayerProblem(operator, y, noise_variance, fit)
    relative = np.maximum(fit.weights / fit.weights.max(), LAYER_WEIGHT_FLOOR)
    per_layer = np.sqrt(problem.lipschitz / relative)  # mu_k / mu_rel
    start = layer_images(operator, fit.mean).astype(np.float32)

    def run(mu_rel: float, count: int):
        # Every run starts from the prior: the misfit is then a function of the weight alone (no
        # memory of earlier trials), which the bisection needs.
        nonlocal z
        z, p = start, np.zeros((2, *start.shape), dtype=np.float32)
        for _ in range(count):
            z, p = _primal_dual(problem, z, p, mu_rel * per_layer, STEPS_PER_ITERATION)
            misfit, norm = problem.misfit(z)
            tv_value = float((np.sqrt((LayerGradient(z.shape)._forward(z) ** 2).sum(axis=0)).sum(axis=(1, 2))
                              * per_layer).sum()) * mu_rel
            # The objective as the user's data see it: the misfit on the measured pixels only.
            record(lambda: problem.lightfield(z), norm, 0.5 * misfit + tv_value)
        return misfit

    z = start
    trials = []
    if weight is None:
        lo, hi = np.log(WEIGHT_RANGE[0]), np.log(WEIGHT_RANGE[1])
        for _ in range(WEIGHT_TRIALS):
            mid = 0.5 * (lo + hi)
            ratio = run(float(np.exp(mid)), TRIAL_ITERATIONS) / problem.target
            trials.append([float(np.exp(mid)), ratio])
            lo, hi = (mid, hi) if ratio < 1.0 else (lo, mid)  # the misfit grows with the weight
        weight = float(np.exp(0.5 * (lo + hi)))
    misfit = run(weight, iterations)
    x = problem.lightfield(z)
    history.settings["weight"] = weight
    history.notes.update(fit.notes)
    history.notes.update(weight_trials=trials, misfit_over_noise=misfit / problem.target,
                         lipschitz=problem.lipschitz)
    return x, history


# ---------------------------------------------------------------------- the record of the registry
def _run_tv(problem: Problem, *, iterations=None, lambda_=None, **common):
    # The weight is relative to the noise already (module docstring): no conversion.
    return tv(problem.operator, problem.data, noise_variance=problem.noise_variance,
              iterations=TV.iterations if iterations is None else iterations, weight=lambda_, **common)


def _recorded(iterations: int | None, lambda_: float | None) -> int:
    """The chosen weight's iterations, after the bisection's trials when the weight is chosen from the data."""
    return (TV.iterations if iterations is None else iterations) + (WEIGHT_TRIALS * TRIAL_ITERATIONS
                                                                    if lambda_ is None else 0)


TV = Solver("tv", _run_tv, "total variation on the prior's disparity layers, weight by the discrepancy principle",
            iterations=50, recorded=_recorded,
            weight_help="the TV weight relative to the square root of its data term's Lipschitz constant (default: "
                        "the discrepancy principle)",
            weight_zero="without total variation the layers' null space is unbounded; use --solver layers for "
                        "unregularised layers")
