r"""Total variation on the disparity layers: the edges a Gaussian prior cannot keep.

The dimensionality-gap prior (:func:`focalstack.recon.priors.prior`) is a Wiener filter:
at spatial frequencies where every plane sees a layer through a strong defocus blur it
returns almost nothing (measured on the demo disks: the error of the central view equals
the truth's own power above 0.2 cycles per pixel). Scenes made of surfaces have sharp
edges, which a sparsity prior on the gradients of the layer images restores. With the
layer images :math:`z_k(\mathbf x)` at the disparities :math:`s_k` of
:func:`~focalstack.recon.layers.layer_disparities`, the stack they make
:math:`B z` (per frequency :math:`B(f) = A(f) E(f)`, :class:`~focalstack.recon.layers.LayerBasis`)
and the noise variances :math:`\hat v_i` the prior learns for the planes, :func:`tv` minimises

.. math:: \tfrac12 \sum_i \frac{\|M (B z)_i - y_i\|^2}{\hat v_i}
          + \mu \sum_k \frac{\mathrm{TV}(z_k)}{\sqrt{d_k / \max_j d_j}},
          \qquad \mathrm{TV}(z_k) = \sum_{\mathbf x} \|\nabla z_k(\mathbf x)\|_2,

over layer images on the operator's FFT grid, where ``M`` cuts the stack they make to the measured pixels
(the finite field, as :func:`~focalstack.recon.priors.prior`'s default solve has it: beyond the field no datum
is read, and the layers there follow the data inside through the blur and the total variation alone), and
returns the light field :math:`x = E z`. The layer weights :math:`d_k` are those the prior learns
from the data (empirical Bayes): a layer the scene does not occupy costs more to use, as a Laplace
prior of scale :math:`\sqrt{d_k}` would make it. :math:`\hat v_i` is the prior's learned noise
(:attr:`~focalstack.recon.priors.PriorFit.noise`): the noise the data show, model error included,
never below the recorded noise. On a noise-free stack the recorded noise is a float32 floor (about
:math:`10^{-12}` of the signal power) that no layer model fits to; :math:`\hat v_i` is the misfit
the layers leave.

Scaled layers. With :math:`L = \max_f \lambda_{max}(\hat V^{-1/2} B B^H \hat V^{-1/2})`,
:math:`\mu = \mu_{rel}\sqrt L` and :math:`\zeta_k = c_k z_k`,
:math:`C = \mathrm{diag}(c_k)`, :math:`c_k = \sqrt{L \max_j d_j / d_k}`, the problem is

.. math:: \tfrac12 \|M \tilde B \zeta - \tilde y\|^2 + \mu_{rel} \sum_k \mathrm{TV}(\zeta_k),
          \qquad \tilde B(f) = \hat V^{-1/2} B(f)\, C^{-1}, \quad \|\tilde B\| \le 1,
          \quad \tilde y = \hat V^{-1/2} y:

the data in units of their noise and one weight for every layer. Scaling the stack leaves
:math:`\tilde B`, :math:`\tilde y` and :math:`\zeta`, and so :math:`\mu_{rel}` and its choice, unchanged.

Solver: ADMM (Boyd et al., Found. Trends Mach. Learn. 3, 2011) on two splits, :math:`q = \nabla\zeta` and the
stack on the whole grid :math:`s = \tilde B\zeta`, as Almeida and Figueiredo (IEEE TIP 22, 2013) deconvolve
images with unknown boundaries: the cut ``M`` then acts on :math:`s` alone, pixel by pixel, and the
:math:`\zeta` step stays diagonal on the FFT grid. With the scaled duals :math:`u` and :math:`v`, the penalty
:math:`\rho = \kappa\,\mu_{rel}` (:data:`PENALTY`) of the gradient split and :math:`\eta` (:data:`DATA_PENALTY`,
in units of the data's weight) of the stack split, started from the prior's finite-field posterior mean
(:func:`~focalstack.recon.priors.finite_field_mean`):

.. math:: \zeta &\leftarrow \arg\min_\zeta \tfrac\eta2\|\tilde B\zeta - s + v\|^2
                  + \tfrac\rho2 \|\nabla\zeta - q + u\|^2, \\
          s &\leftarrow t + M^T\frac{\tilde y - M t}{1 + \eta}, \quad t = \tilde B\zeta + v, \qquad
          v \leftarrow t - s \qquad \text{(the data where the stack has pixels, } t \text{ beyond them)}, \\
          q &\leftarrow \mathrm{shrink}(\nabla\zeta + u,\ \mu_{rel}/\rho), \qquad
          \mathrm{shrink}(w, t) = w \max(0, 1 - t / \|w\|_2) \text{ per pixel and layer}, \\
          u &\leftarrow u + \nabla\zeta - q .

The periodic gradient is diagonal on the FFT grid too, :math:`|d(f)|^2 = 4\sin^2\pi f_x + 4\sin^2\pi f_y`
(:func:`gradient_power`), so the :math:`\zeta` step is one ``K x K`` system per frequency,
:math:`(\tilde B^H\tilde B + \rho'|d|^2 I)\,\hat\zeta = \tilde B^H\hat r + \rho'\,\hat g` with
:math:`\rho' = \rho/\eta`, :math:`r = s - v` and :math:`g = \nabla^T(q - u)`. ``N << K``: with the thin SVD
:math:`\tilde B = U\Sigma W^H` (``W`` is ``K x N``) the Woodbury identity makes it diagonal,

.. math:: \hat\zeta = W\Big[\frac{\Sigma U^H\hat r + \rho' a}{\Sigma^2 + \rho'|d|^2} - \frac{a}{|d|^2}\Big]
          + \frac{\hat g}{|d|^2}, \qquad a = W^H \hat g,

exact and without a solve in the iterations (:class:`ScaledLayers`). At :math:`f = 0`, :math:`|d| = 0`:
total variation does not see the layers' means, so :math:`\hat\zeta(0)` is set at every step to the
least-squares fit of :math:`\hat r(0)` nearest the start's means (the pseudo-inverse of :math:`\tilde B(0)`,
whose rank is one: every layer's mean reaches plane ``i`` with the same weight). Measured on the 12 px plane
of tests/recon/test_layer_tv.py at :math:`\mu_{rel} = 0.1`: the objective within 0.2 % of its limit after 100
ADMM steps. The stack split adds two FFTs of the ``N`` planes a step to the two of the ``K`` layers. Read on
the whole grid instead, the stack extended by its edges (what this solver did before), the data term needs no
split and ADMM was within 0.5 % after 20 steps, but of another problem: the edges read as data held the
noise-free disks of ``bench/panel.py`` at 0.0193 (48 px) and 0.0084 (64 px) at best over a weight sweep, where
the finite field reaches 0.0061 and 0.0040.

Two rules choose the weight :math:`\mu_{rel}` from the data; the registry takes the risk estimate where its
noise model holds (white noise of known variance: a detector's record or a declared noise; or a noise-free
stack, whose learned noise is the layers' misfit) and the Laplace rule elsewhere (a Monte Carlo record, per
plane and heavy-tailed; noise estimated from the data).

Risk. With the prior's fit held fixed, :func:`risk_weight` estimates the risk of the predicted stack
(Stein's unbiased risk estimate, one Monte Carlo probe for the divergence) for each of :data:`RISK_WEIGHTS`,
warm-started from weight to weight, and keeps the least (refined in :math:`\log\mu`). Measured on the 20
stacks of ``bench/panel.py`` against the best of a sweep with the truth: within 1.21x on 11 of its 12
white-noise and noise-free stacks, 1.29x on the noise-free 48 px disks (0.00114 against the best 0.00056); on
the rendered stacks it picked too small a weight for the room (1.31x at 48 px, with the data on the stack
extended by its edges: the stack does not see the light-field error a larger weight removes), which is why the
Monte Carlo records keep the Laplace rule. On the held-out disks (README, "Beyond the panel") it holds at 1e4
photons (1.00-1.07x) but not at high signal (noise-free 1.11-2.31x, 1e6 photons 1.13-1.36x), where it picks
weights 2 to 300 times the best (noise-free best 1e-5 to 3e-4, at or below the least candidate). It costs
``2 x 8 x`` :data:`RISK_STEPS` ADMM steps, 3.2 times the solve's own 100, and the probed data's finite-field
start.

Laplace. The objective is the negative log posterior of a Laplace prior on the scene's gradients in its
layers, :math:`p \propto \exp(-\sum_k \|\nabla\zeta_k\|_2 / b)` per pixel, with the data in units of their
noise, so :math:`\mu_{rel} = 1/b`. The scale is estimated from the prior's posterior mean as the gradient
per pixel summed over the layers (:func:`laplace_weight`):

.. math:: \mu_{rel} = \kappa \,/\, \overline{\textstyle\sum_k \|\nabla\zeta_{0,k}(\mathbf x)\|_2}

over every pixel of the start :math:`\zeta_0`, clipped to :data:`WEIGHT_RANGE`, with one factor
:math:`\kappa` (:data:`LAPLACE_FACTOR`), chosen on scenes the panel of ``bench/panel.py`` does not report
(``bench/laplace_factor.py``: ``disks-spread``, ``disks-far`` and the still life ``shelf`` at the panel's two
sizes, with and without their Monte Carlo record, the factor of least worst ratio to a sweep's best): there
:math:`\kappa = 1.86` is within 1.18 times the best max RE on all twelve stacks, where the 3.6 chosen before on
the panel's own 64 px disks was 1.81 times on the 64 px ``disks-spread``. Each stack's own best factor lies anywhere
from 1.0 to 4.8 over the twelve (the disks mostly 1.0 to 1.9, the shelf 2 to 4.7): no one factor fits every scene. It needs no trial solve. The sum makes the weight independent of how many layers the
working range is cut into: empty layers add nothing, where the maximum-likelihood scale of a per-layer law,
:math:`\hat b = \overline{\|\nabla\zeta_k\|}/2` over layers and pixels (the rule this one replaced, with
the scale taken twice that), falls with every layer added, and :math:`K` grows with the views and the
resolution (8 layers at 48 px x 5 x 5 views, 26 on the demo's 151 px x 11 x 11, 50 at 301 px x 11 x 11).
Measured, weight and max RE against the best of a sweep: the demo's stack 0.030 and 0.0192 (with the factor
3.6: 0.057 and 0.0199; with the edges extended and the factor 5: 0.068 and 0.0205, the per-layer rule 0.357 and
0.048, best 0.03 and 0.019); the
full-size disks (301 px, 11 x 11 views, edges extended, factor 5) 0.117 and 0.022 (per-layer: 1.17 and 0.069;
best 0.1 and 0.022); on the panel's eight ray-traced stacks within 1.11 times the best everywhere (3.6: 1.17). Before either, the discrepancy
principle on the learned noise missed the best weight by up to 1.6 times on the panel: there the best
weight's misfit lies anywhere from 0.2 to 1.3 times the learned noise.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import scipy.fft as sfft

from focalstack.checks import integer, number
from focalstack.errors import FocalstackError
from focalstack.recon.history import History, Recorder
from focalstack.recon.layers import layer_images, layers_to_lightfield
from focalstack.recon.linop import LinearOperator
from focalstack.recon.operators import FocalStackOperator
from focalstack.recon.priors import PriorFit, finite_field_mean, finite_field_record, fit_prior
from focalstack.recon.problem import Problem, Solver
from focalstack.recon.risk import RiskEstimate
from focalstack.threads import thread_count

#: ADMM steps per recorded iteration (the light field is made only when it is recorded).
STEPS_PER_ITERATION = 10
#: Range of the data-chosen relative weight ``mu_rel`` (:func:`laplace_weight`; a constant scene has no
#: gradient, and any weight gives its light field).
WEIGHT_RANGE = (1e-5, 1e1)
#: The Laplace rule's factor (:func:`laplace_weight`), chosen on held-out scenes by ``bench/laplace_factor.py``
#: (module docstring).
LAPLACE_FACTOR = 1.86
#: Smallest relative layer weight ``d_k / max d`` in the TV weights: an unused layer costs at most 100x.
LAYER_WEIGHT_FLOOR = 1e-4
#: ADMM penalty over the weight where it starts, ``kappa = rho / mu_rel``: the shrinkage threshold is
#: ``1 / kappa`` noise units per pixel. Measured on the 64 px disks, the objective above its limit after 20
#: to 25 steps for kappa = 0.03 / 0.1 / 0.3: 0.5 / 0.9 / 4 % at mu_rel = 0.1, 0.7 / 0.9 / 12 % at mu_rel = 1.
#: The residual balancing moves it where the data need another (0.0005 on the noise-free 64 px room,
#: 0.12 on its rendered stack).
PENALTY = 0.03
#: ADMM penalty of the stack split over the data's weight, ``eta`` (noise units: the data term's Hessian is 1). Measured
#: on the 12 px plane of tests/recon/test_layer_tv.py, the objective above its limit after 100 steps for eta = 0.01 /
#: 0.03 / 0.1 / 1: 1.4 / 0.8 / 5.4 / 22 % at mu_rel = 0.01, 0.6 / 0.2 / 0.4 / 10 % at 0.1, 1.1 / 0.4 / 0.3 / 0.7 % at 1.
#: At 1 the split is the data imputed beyond the field from the last step's stack (majorise-minimise), which holds
#: the extension nearly where it was.
DATA_PENALTY = 0.03
#: Singular values of B~(0) below this fraction of the largest are its null space (exactly rank one).
DC_RANK_TOLERANCE = 1e-9
#: Ratio of the relative residuals beyond which the penalty is rebalanced (Boyd et al. use 10).
BALANCE = 10.0
#: Weights the risk estimate compares (:func:`risk_weight`): half decades from 1 down, each candidate's ADMM
#: started from the last (smoother) one's iterates. The panel's best weights lie in 3e-4 .. 0.3.
RISK_WEIGHTS = tuple(10.0 ** (-k / 2) for k in range(8))
#: ADMM steps per candidate weight of the risk search. Measured on the 12 white-noise and noise-free stacks of
#: ``bench/panel.py``: 10 steps picked badly on two (the 48 px disks at 1e6 photons 0.0116, the 64 px at 1e4 0.0345),
#: where 20 reach 0.0064 and 0.0286 (the stack split converges more slowly than the edge-extended data did).
RISK_STEPS = 20
#: The rules that choose an unset weight (:func:`tv`'s ``weight_rule``).
WEIGHT_RULES = ("laplace", "risk")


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


def gradient_power(shape: tuple[int, int]) -> np.ndarray:
    r""":math:`|d(f)|^2 = 4\sin^2(\pi f_x) + 4\sin^2(\pi f_y)` on the flattened ``rfft2`` grid of ``shape``.

    The eigenvalues of :math:`\nabla^T\nabla` (the periodic 5-point Laplacian) of
    :class:`LayerGradient`: a forward difference multiplies frequency ``f`` by
    :math:`e^{2\pi i f} - 1`, of modulus :math:`2|\sin\pi f|`.
    """
    fy, fx = sfft.fftfreq(shape[0]), sfft.rfftfreq(shape[1])
    return (4 * np.sin(np.pi * fy[:, None]) ** 2 + 4 * np.sin(np.pi * fx[None, :]) ** 2).reshape(-1)


class ScaledLayers:
    r"""The data term of the scaled layers :math:`\zeta` per frequency, and its exact ADMM step.

    Parameters
    ----------
    operator : FocalStackOperator
    y : ndarray, shape (N, n_y, n_x)
        The measured stack (the data term and the misfit the history notes are taken on it).
    fit : PriorFit
        The prior fitted to ``y``: its learned noise, layer basis and weights, and the start.

    Attributes
    ----------
    field : tuple of slices
        Where the measured stack lies on the FFT grid (``M``; the whole grid for a periodic operator).
    measured : ndarray, shape (N, n_y, n_x)
        :math:`\tilde y`, the stack in units of its learned noise.
    start : ndarray, shape (F, K)
        The prior's posterior mean of ``y``, where ADMM starts; ``start_notes`` its solve's record.
    noise : ndarray, shape (N,)
        Learned noise variance per pixel, :math:`\hat v_i`.
    lipschitz : float
        :math:`L`, the largest eigenvalue of the whitened data term over all frequencies.
    scale : ndarray, shape (K,)
        :math:`c_k`: ``zeta_k = c_k z_k``.
    singular : ndarray, shape (N, F)
        :math:`\Sigma` of :math:`\tilde B(f) = U\Sigma W^H`, per frequency of the flattened rfft grid.
    target : float
        One noise variance per measured datum: the misfit of a fit at the noise.
    """

    def __init__(self, operator: FocalStackOperator, y: np.ndarray, fit: PriorFit) -> None:
        self.operator, self.fit, self.y = operator, fit, y
        self.shape = operator.fft_shape
        self.half = (self.shape[0], self.shape[1] // 2 + 1)
        self.pixels = float(np.prod(self.shape))
        self.noise = fit.noise / self.pixels  # fit.noise is the unnormalised spectrum's
        whitened = fit.basis.projected / np.sqrt(self.noise)[None, :, None]
        self.lipschitz = float(np.linalg.eigvalsh(np.einsum("fik,fjk->fij", whitened, whitened.conj())).max())
        relative = np.maximum(fit.weights / fit.weights.max(), LAYER_WEIGHT_FLOOR)
        self.scale = np.sqrt(self.lipschitz / relative)
        u, singular, wh = np.linalg.svd(whitened / self.scale, full_matrices=False)
        self.singular = np.ascontiguousarray(singular.T)
        # W^H plane by plane, (N, K, F): both products stream through contiguous memory; complex64
        # halves the traffic (the iterates are float32 already).
        self.wh = np.ascontiguousarray(wh.transpose(1, 2, 0), dtype=np.complex64)
        self.w = self.wh.conj()
        self.u = u
        # The measured pixels on the FFT grid; periodic data cover the grid.
        self.field = operator.interior if operator.boundary == "zero" else (slice(None),) * 3
        self._pose(y, fit)
        self.power = gradient_power(self.shape)
        self.power[0] = 1.0  # f = 0 is the means' fit (mean_fit), set apart
        self.inverse_power = (1.0 / self.power).astype(np.float32)
        self.target = float(y[0].size * y.shape[0])

    def _pose(self, y: np.ndarray, fit: PriorFit) -> None:
        """Set the data ``y``, the prior fitted to them (or held for them), the whitened stack :attr:`measured` and
        the start: the prior's posterior mean of ``y`` with the data on the stack's pixels only
        (:func:`~focalstack.recon.priors.finite_field_mean`, its record in :attr:`start_notes`), or its closed form
        where they cover the grid."""
        self.y, self.fit = y, fit
        self.measured = y / np.sqrt(self.noise)[:, None, None]  # y~: the stack in units of its noise
        if self.operator.boundary != "zero":
            self.start, self.start_notes = fit.mean, {}
            return
        self.start, solve = finite_field_mean(fit, y)
        self.start_notes = finite_field_record(solve)

    def for_data(self, y: np.ndarray) -> ScaledLayers:
        """The same scaled problem (operator, factorisation, noise, the prior's fit held:
        :meth:`~focalstack.recon.priors.PriorFit.for_data`) for other data ``y``, started from the held prior's
        posterior mean of ``y``: the risk estimate's probe, without a new SVD."""
        other = copy.copy(self)
        other._pose(y, self.fit.for_data(y))
        return other

    def whitened_stack(self, seen: np.ndarray) -> np.ndarray:
        r""":math:`\tilde B\zeta` on the whole FFT grid (``(N, P_y, P_x)``, noise units) from :math:`W^H\hat\zeta`
        (``seen``)."""
        return sfft.irfft2(np.einsum("fij,jf->if", self.u, self.singular * seen).reshape(-1, *self.half),
                           s=self.shape, workers=thread_count())

    def projected(self, stack: np.ndarray) -> np.ndarray:
        r""":math:`U^H\hat s` (``(N, F)``) of a whitened stack ``s`` on the FFT grid: what :meth:`solve` takes as data."""
        spectrum = sfft.rfft2(stack, workers=thread_count()).reshape(stack.shape[0], -1)
        return np.einsum("fij,if->jf", self.u.conj(), spectrum)

    def spectrum(self, zeta: np.ndarray) -> np.ndarray:
        """Flattened ``rfft2`` of layer images ``(K, P_y, P_x)``: ``(K, F)``."""
        return sfft.rfft2(zeta, workers=thread_count()).reshape(zeta.shape[0], -1)

    def images(self, spectrum: np.ndarray) -> np.ndarray:
        """Layer images from their flattened spectra ``(K, F)``."""
        return sfft.irfft2(spectrum.reshape(-1, *self.half), s=self.shape, workers=thread_count())

    def mean_fit(self, origin: np.ndarray, data: np.ndarray) -> np.ndarray:
        r""":math:`\hat\zeta(0)`: the least-squares fit of the means of ``data`` (:math:`U^H\hat{\tilde y}`,
        ``(N, F)``) nearest the layer means ``origin`` (``(K,)``, those of the start; module docstring)."""
        s, wh = self.singular[:, 0], self.wh[..., 0].astype(complex)
        seen = s > DC_RANK_TOLERANCE * s.max()
        fitted = np.divide(data[:, 0], s, out=np.zeros_like(data[:, 0]), where=seen)
        return origin + wh.conj().T @ np.where(seen, fitted - wh @ origin, 0.0)

    def solve(self, g: np.ndarray, rho: float, data: np.ndarray, mean: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r"""The ADMM step :math:`(\tilde B^H\tilde B + \rho\nabla^T\nabla)^{-1}(\tilde B^H\tilde y + \rho g)`.

        ``g`` is :math:`\nabla^T(q - u)`, ``(K, P_y, P_x)``; ``data`` is :math:`U^H\hat{\tilde y}` (``(N, F)``:
        :meth:`projected` of the stack split less its dual); ``mean`` is :math:`\hat\zeta(0)`.
        Returns the layer images ``zeta`` (float32) and :math:`W^H\hat\zeta` ``(N, F)``, what the
        data see of them.
        """
        spectrum = self.spectrum(g)
        a = np.einsum("nkf,kf->nf", self.wh, spectrum)
        seen = (self.singular * data + rho * a) / (self.singular**2 + rho * self.power)
        coefficients = (seen - a / self.power).astype(np.complex64)
        spectrum *= self.inverse_power
        for column, c in zip(self.w, coefficients):
            spectrum += column * c
        spectrum[:, 0] = mean
        seen[:, 0] = self.wh[..., 0] @ mean
        return self.images(spectrum), seen

    def prediction(self, seen: np.ndarray) -> np.ndarray:
        r"""The stack :math:`B z` on the measured pixels, in data units, from :math:`W^H\hat\zeta` (``seen``)."""
        planes = np.einsum("fij,jf->if", self.u, self.singular * seen) * np.sqrt(self.noise)[:, None]
        return self.operator.stack_of_spectrum(planes.reshape(-1, *self.half))

    def data_terms(self, seen: np.ndarray) -> tuple[float, float, float]:
        r"""``(misfit on the measured pixels / target, its norm in data units, the data term)`` of the layers the
        data see as ``seen`` (:math:`W^H\hat\zeta`): the data term is half the misfit in noise units."""
        r = self.prediction(seen) - self.y
        misfit = float((r**2 / self.noise[:, None, None]).sum())
        return misfit / self.target, float(np.linalg.norm(r)), 0.5 * misfit

    def prior_start(self) -> np.ndarray:
        """The prior's posterior mean (:attr:`start`: its finite-field mean, or its closed form where the data cover
        the grid) as scaled layer images ``zeta``: where ADMM starts."""
        return layer_images(self.operator, self.start) * self.scale[:, None, None]

    def lightfield(self, zeta: np.ndarray) -> np.ndarray:
        """The light field ``x = E z`` of the scaled layer images."""
        z = zeta.astype(np.float64) / self.scale[:, None, None]
        return layers_to_lightfield(self.fit.basis, self.spectrum(z).T)


@dataclass
class ADMMState:
    r"""The iterates of :func:`admm_steps`: scaled layers ``zeta``, split ``q`` (their gradient) and its scaled dual
    ``u``, split ``stack`` (their whitened stack :math:`\tilde B\zeta` on the FFT grid) and its scaled dual
    ``stack_dual``, the layer means ``origin`` the means' fit keeps nearest (:meth:`ScaledLayers.mean_fit`), the
    penalty over the weight ``kappa = rho / mu_rel``, and :math:`W^H\hat\zeta` (``seen``)."""

    zeta: np.ndarray
    q: np.ndarray
    u: np.ndarray
    stack: np.ndarray
    stack_dual: np.ndarray
    origin: np.ndarray
    kappa: float = PENALTY
    seen: np.ndarray | None = None

    @classmethod
    def start(cls, layers: ScaledLayers, zeta: np.ndarray) -> ADMMState:
        """ADMM from the scaled layer images ``zeta`` (``(K, P_y, P_x)``) of ``layers``: both splits at their values
        there, the duals zero."""
        zeta = np.asarray(zeta, dtype=np.float32)
        q = LayerGradient(zeta.shape).forward(zeta)
        spectrum = layers.spectrum(zeta.astype(np.float64))
        stack = layers.whitened_stack(np.einsum("nkf,kf->nf", layers.wh, spectrum))
        return cls(zeta, q, np.zeros_like(q), stack, np.zeros_like(stack), spectrum[:, 0])


def admm_steps(layers: ScaledLayers, state: ADMMState, mu_rel: float, steps: int, *, balance: bool = True) -> float:
    """``steps`` ADMM iterations at weight ``mu_rel`` (module docstring), in place; returns the TV term.

    With ``balance``, the penalty then follows the residuals (Wohlberg's relative residual balancing):
    doubled when the relative primal residual ``||grad zeta - q|| / max(||grad zeta||, ||q||)`` exceeds
    :data:`BALANCE` times the relative dual residual ``||grad^T (q - q_prev)|| / ||grad^T u||``, halved in
    the opposite case; the scaled dual ``u`` is rescaled with it.
    """
    grad = LayerGradient(state.zeta.shape)
    rho = state.kappa * mu_rel
    threshold = np.float32(1.0 / state.kappa)  # mu_rel / rho
    field, eta = layers.field, DATA_PENALTY
    for step in range(steps):
        data = layers.projected(state.stack - state.stack_dual)
        mean = layers.mean_fit(state.origin, data)
        state.zeta, state.seen = layers.solve(grad._adjoint(state.q - state.u), rho / eta, data, mean)
        # The stack split: the data where the stack has pixels, free beyond them (module docstring).
        target = layers.whitened_stack(state.seen) + state.stack_dual
        state.stack = target.copy()
        state.stack[field] = (layers.measured + eta * target[field]) / (1.0 + eta)
        state.stack_dual = target - state.stack
        gradient = grad._forward(state.zeta)
        state.u += gradient  # u + grad zeta: what the shrinkage acts on
        # In place: the arrays are K layers of the FFT grid twice over, and fresh ones cost page faults.
        shrink = np.hypot(state.u[0], state.u[1])  # becomes max(0, 1 - threshold / |u + grad zeta|)
        np.maximum(shrink, threshold, out=shrink)
        np.divide(threshold, shrink, out=shrink)
        np.subtract(1.0, shrink, out=shrink)
        if step == steps - 1:
            previous = state.q.copy()  # for the dual residual
        np.multiply(state.u, shrink, out=state.q)
        state.u -= state.q
    if balance:
        tiny = np.finfo(np.float32).tiny
        primal = np.linalg.norm(gradient - state.q) / max(np.linalg.norm(gradient), np.linalg.norm(state.q), tiny)
        dual = np.linalg.norm(grad._adjoint(state.q - previous)) / max(np.linalg.norm(grad._adjoint(state.u)), tiny)
        if primal > BALANCE * dual:
            state.kappa *= 2.0
            state.u /= 2.0
        elif dual > BALANCE * primal:
            state.kappa /= 2.0
            state.u *= 2.0
    return mu_rel * float(np.hypot(gradient[0], gradient[1]).sum(dtype=np.float64))


def laplace_weight(zeta: np.ndarray) -> float:
    r"""The relative TV weight :math:`\kappa / \overline{\sum_k \|\nabla\zeta_k\|_2}` of scaled layer images
    ``zeta`` (``(K, P_y, P_x)``, periodic differences as :class:`LayerGradient`, the mean over pixels of the
    gradient summed over the layers, :math:`\kappa` = :data:`LAPLACE_FACTOR`), clipped to :data:`WEIGHT_RANGE`
    (module docstring: the Laplace scale of the scene's gradients)."""
    g = LayerGradient(zeta.shape).forward(np.asarray(zeta, dtype=np.float64))
    mean = float(np.hypot(g[0], g[1]).sum(axis=0).mean(dtype=np.float64))
    return float(np.clip(LAPLACE_FACTOR / mean, *WEIGHT_RANGE)) if mean > 0 else WEIGHT_RANGE[1]


def risk_weight(layers: ScaledLayers, start: np.ndarray) -> tuple[float, dict[float, float]]:
    r"""The weight of least estimated prediction risk among :data:`RISK_WEIGHTS` (module docstring).

    ``start`` is :meth:`ScaledLayers.prior_start` of ``layers``. With the prior's fit held fixed, the stack
    the layers predict, :math:`\hat y(y)`, is a map of the data alone; for white Gaussian noise of variance
    :math:`v_i` Stein's unbiased risk estimate of :math:`E\|\hat y - B z_{true}\|^2_{V^{-1}}` per datum is

    .. math:: \mathrm{SURE} = \frac1n\Big(\|\hat y(y) - y\|^2_{V^{-1}} - n
              + \frac2\epsilon\, b^T V^{-1/2}\big(\hat y(y + \epsilon V^{1/2} b) - \hat y(y)\big)\Big),

    with the divergence from one Gaussian probe (:class:`~focalstack.recon.risk.RiskEstimate`, weighted by the
    noise, :math:`\epsilon` its ``SURE_STEP``). Each candidate runs :data:`RISK_STEPS` ADMM steps on the data
    and on the probed data, from the last candidate's iterates. The minimum is refined by a parabola through
    it and its neighbours in :math:`\log\mu`, kept within half a grid step.

    Returns
    -------
    weight, risks
        The chosen relative weight and the estimated risk of every candidate (per datum, noise units).
    """
    y = layers.y
    risk = RiskEstimate(y, layers.noise, whitened=True)
    probed = layers.for_data(risk.data)
    chains = [(problem, ADMMState.start(problem, z)) for problem, z in ((layers, start), (probed, probed.prior_start()))]
    risks = {}
    for weight in RISK_WEIGHTS:
        predictions = []
        for problem, state in chains:
            admm_steps(problem, state, weight, RISK_STEPS)
            predictions.append(problem.prediction(state.seen))
        risks[weight] = risk.per_datum(predictions[0] - y, *predictions)
    return log_parabola_minimum(risks), risks


def log_parabola_minimum(values: dict[float, float]) -> float:
    """The key of the least value, moved to the vertex of the parabola through it and its neighbours in
    ``log10`` of the keys (an even grid), by at most half a grid step."""
    keys = sorted(values)
    j = min(range(len(keys)), key=lambda i: values[keys[i]])
    if j in (0, len(keys) - 1):
        return keys[j]
    t = np.log10(keys[j - 1:j + 2])
    r = [values[k] for k in keys[j - 1:j + 2]]
    curvature = r[0] - 2.0 * r[1] + r[2]
    if not curvature > 0:
        return keys[j]
    step = (t[2] - t[0]) / 2.0
    shift = float(np.clip(step / 2.0 * (r[0] - r[2]) / curvature, -step / 2.0, step / 2.0))
    return float(10.0 ** (t[1] + shift))


def tv(operator: FocalStackOperator, data: np.ndarray, *, noise_variance, iterations: int = 10,
       weight: float | None = None, weight_rule: str = "laplace", prior_iterations: int = 12,
       truth: np.ndarray | None = None, score=None, callback=None):
    r"""Total variation on the disparity layers, data on the stack's pixels only, started from the learned prior's
    finite-field mean (module docstring).

    Parameters
    ----------
    noise_variance : float or array of N floats
        Noise variance of each plane of ``data`` (the weighted stack on the reference grid).
    iterations : int, default 10
        Recorded iterations, each :data:`STEPS_PER_ITERATION` ADMM steps.
    weight : float or None
        Relative TV weight ``mu_rel`` (module docstring); ``None`` chooses it by ``weight_rule``.
    weight_rule : {"laplace", "risk"}, default "laplace"
        The choice of an unset ``weight``: the Laplace scale of the prior's layer gradients
        (:func:`laplace_weight`, no trial solve), or the least estimated risk (:func:`risk_weight`,
        :data:`RISK_STEPS` ADMM steps on the data and on a probe per candidate), valid for white noise of
        known variance and for noise-free stacks (module docstring: which the registry gives which).
    prior_iterations : int, default 12
        EM steps of the prior that gives the start, the layer weights and the learned noise.

    Returns
    -------
    x, History
        ``history.notes``: the final ``misfit_over_noise`` on the measured pixels (in units of the
        learned noise), ``lipschitz``, ``penalty``, the prior's notes and ``finite_field`` (the start's
        conjugate-gradient solve: ``iterations``, ``level``, ``residual``); ``history.settings["weight"]`` is the
        weight used.
    """
    if not isinstance(operator, FocalStackOperator):
        raise FocalstackError("the tv solver needs a FocalStackOperator (its per-frequency matrices)")
    y = operator.check_data(data)
    iterations = integer("iterations", iterations, minimum=1)
    if weight is not None:
        weight = number("tv weight", weight, low=0)  # zero would leave the layers' null space unbounded
    if weight_rule not in WEIGHT_RULES:
        raise FocalstackError(f"tv weight rule must be one of {', '.join(WEIGHT_RULES)}, got {weight_rule!r}")
    history = History("tv", {"iterations": iterations, "steps_per_iteration": STEPS_PER_ITERATION,
                             "choice": weight_rule if weight is None else "given"})
    record = Recorder(history, operator, truth, score, callback)  # before the prior: its time is the solve's
    # The prior's spectrum by its evidence, also where the prior solver takes the risk's (white noise): with
    # the risk's, tv measured worse on the panel's disks at 1e6 photons (max RE 0.0085 and 0.0058 against
    # 0.0064 and 0.0053 at 48 and 64 px), better at 1e4 (0.0329 and 0.0254 against 0.0334 and 0.0286), the
    # room the same.
    fit = fit_prior(operator, y, noise_variance=noise_variance, iterations=prior_iterations)
    layers = ScaledLayers(operator, y, fit)
    start = layers.prior_start()
    state = ADMMState.start(layers, start)

    if weight is None and weight_rule == "risk":
        weight, risks = risk_weight(layers, start)
        history.notes["risk_estimates"] = {f"{w:.3g}": r for w, r in risks.items()}
    elif weight is None:
        weight = laplace_weight(start)
    for i in range(iterations):
        # The penalty follows the residuals for the first half of the iterations only: ADMM converges
        # whatever the penalty, as long as it changes finitely often.
        tv_term = admm_steps(layers, state, weight, STEPS_PER_ITERATION, balance=i < iterations // 2)
        ratio, norm, data_term = layers.data_terms(state.seen)
        record(lambda: layers.lightfield(state.zeta), norm, data_term + tv_term)
    history.settings["weight"] = weight
    history.notes.update(fit.notes)
    if layers.start_notes:
        history.notes["finite_field"] = layers.start_notes
    history.notes.update(misfit_over_noise=ratio, learned_noise=layers.noise.tolist(),
                         lipschitz=layers.lipschitz, penalty=state.kappa)
    return layers.lightfield(state.zeta), history


# ---------------------------------------------------------------------- the record of the registry
def _run_tv(problem: Problem, *, iterations=None, lambda_=None, **common):
    # The weight is relative to the noise already (module docstring): no conversion. The risk estimate
    # holds where its noise model does: white noise of known variance, or none.
    rule = "risk" if problem.noise_white or problem.noise_at_floor else "laplace"
    return tv(problem.operator, problem.data, noise_variance=problem.noise_variance,
              iterations=TV.iterations if iterations is None else iterations, weight=lambda_, weight_rule=rule,
              **common)


TV = Solver("tv", _run_tv, "total variation on the prior's disparity layers, weight by the least risk estimate "
                         "(white or no noise) or their gradients' Laplace scale",
            iterations=10,
            weight_help="the TV weight relative to the square root of its data term's Lipschitz constant in the "
                        "noise the prior learns (default: the least risk estimate for white or no noise, the Laplace "
                        "scale of the prior's layer gradients otherwise)",
            weight_zero="without total variation the layers' null space is unbounded; use --solver layers for "
                        "unregularised layers")
