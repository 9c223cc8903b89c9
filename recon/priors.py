r"""Light-field priors solved frequency by frequency: the dimensionality gap and disparity layers.

Both solvers work on the disparity layers of :mod:`focalstack.recon.layers`, which span the
camera's working range (:func:`~focalstack.recon.layers.layer_disparities`), spaced so that
neighbouring layers differ by at most one pixel across the open aperture.

Both solvers work in the layer coefficients :math:`z(f) \in \mathbb C^K` of one
frequency: the stack sees :math:`B(f) = A(f) E(f)` (``N x K``), and the light field is
:math:`x(f) = E(f) z(f)`. Like :func:`focalstack.recon.solvers.direct`, they run on the
circulant FFT grid with the stack extended beyond its edges (:meth:`~focalstack.recon.operators.FocalStackOperator.extended_spectrum`),
so only ``N x N`` systems are solved.

:func:`prior` -- the dimensionality-gap Wiener filter
    Levin and Durand (CVPR 2010): the spectrum of a Lambertian scene inside the working
    range lies on a 3D subset of the 4D light-field spectrum. As a Gaussian prior
    :math:`z_k(f) \sim \mathcal{CN}(0, P(f)\,d_k)` with the spatial spectrum
    :math:`P(f) = (|f|^2 + f_0^2)^{-\gamma}` and layer weights ``d_k``, and plane noise of
    variance :math:`v_i`, the posterior mean is

    .. math:: x(f) = E\,P D B^H \big(B\,P D\,B^H + V\big)^{-1} y(f),

    an ``N x N`` solve per frequency. No weight is tuned: ``V`` is the noise of the
    weighted data (:mod:`focalstack.recon.weighting`) and the layer weights are
    learned from the data by expectation-maximisation on the marginal likelihood
    (empirical Bayes), which finds the depths present in the scene:

    .. math:: d_k \leftarrow \mathrm{mean}_f\,\frac{|\mu_k(f)|^2 + \Sigma_{kk}(f)}{P(f)}.

    A noise scale is learned beside them (MacKay's update). It starts from the larger of the
    stated noise and the data's own estimate and never falls below the stated noise, so a
    noise-free stack (whose stated noise is the float floor) is fitted at the level of its
    model error: the noise the data show. The exponent :math:`\gamma` is chosen among
    :data:`SPECTRAL_EXPONENTS` after a short EM for each: by the evidence, or, where the noise
    is white and known, by the risk estimate of the stack it predicts
    (:class:`~focalstack.recon.risk.RiskEstimate`), since the evidence rates the Gaussian model
    and not the light field it returns.

    The learning runs on the extended stack; the returned light field, by default, does not: it is the
    posterior mean of the learned prior with the data only on the stack's pixels
    (:func:`finite_field_mean`, :mod:`focalstack.recon.finite_field`), conjugate gradients started from the
    closed form above, so that the extension beyond the field is not read as data.

:func:`layers` -- Fourier disparity layers
    Le Pendu, Guillemot and Smolic (IEEE TIP 2019): the light field is the sum of the
    ``K`` layers, each shifted into every view; per frequency
    :math:`\min_z \|B z - y\|^2 + \lambda \|z\|^2`, i.e.
    :math:`z = B^H (B B^H + \lambda)^{-1} y`, with ``lambda`` chosen as for ``direct``
    (:func:`~focalstack.recon.regularisation.data_chosen_weight`) when not given.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np
import scipy.fft as sfft

from focalstack.checks import choice, integer, nonnegative_number
from focalstack.errors import FocalstackError
from focalstack.recon.finite_field import MAX_ITERATIONS, TOLERANCE, FiniteFieldSystem, conjugate_gradients
from focalstack.recon.history import History, Recorder, SolverWarning
from focalstack.recon.layers import LayerBasis, layer_disparities, layers_to_lightfield
from focalstack.recon.operators import FocalStackOperator
from focalstack.recon.problem import Problem, Solver
from focalstack.recon.regularisation import data_chosen_weight, frequency_multiplicity, noise_spectrum
from focalstack.recon.risk import RiskEstimate
from focalstack.recon.weighting import estimate_noise


def capped_prior(whitened: np.ndarray, prior: np.ndarray) -> np.ndarray:
    """The layer variances ``prior`` ``(F, K)`` with none above :data:`MAX_SNR` over the noise: each layer's gain
    :math:`\\sum_i |\\tilde B_{ik}|^2` through the noise-whitened basis ``whitened`` ``(F, N, K)`` times its variance
    at most ``MAX_SNR`` (finite where a layer reaches no plane)."""
    gain = np.einsum("fik,fik->fk", whitened, whitened.conj()).real
    return np.minimum(prior, MAX_SNR / np.maximum(gain, MAX_SNR / np.finfo(np.float64).max))


def _posterior(b: np.ndarray, prior: np.ndarray, noise: np.ndarray, y: np.ndarray, *, covariance: bool = False):
    r"""Per frequency :math:`\mu = C B^H (B C B^H + V)^{-1} y`, ``C = diag(prior)``.

    ``b`` is ``(F, N, K)``, ``prior`` ``(F, K)``, ``noise`` ``(N,)``, ``y`` ``(F, N)``. With
    ``covariance``, also the posterior variances :math:`\Sigma_{kk}` ``(F, K)`` and
    :math:`\log\det` of the data covariance plus the quadratic form (the negative log
    evidence, up to constants).

    Solved in the noise-whitened form :math:`\tilde B = V^{-1/2} B`, :math:`\tilde y = V^{-1/2} y`,
    :math:`\mu = C \tilde B^H (\tilde B C \tilde B^H + I)^{-1} \tilde y`, whose eigenvalues are at
    least 1, and no layer is given more than :data:`MAX_SNR` over the noise at any frequency: so
    the system stays solvable however small the noise is (a noise-free stack), where
    ``B C B^H + V`` becomes numerically singular.
    """
    scale = 1.0 / np.sqrt(noise)
    bw = b * scale[None, :, None]
    yw = y * scale[None, :]
    prior = capped_prior(bw, prior)
    bc = bw * prior[:, None, :]
    cy = np.einsum("fik,fjk->fij", bc, bw.conj())
    cy[:, np.arange(noise.size), np.arange(noise.size)] += 1.0
    if not covariance:
        g = np.linalg.solve(cy, yw[..., None])[..., 0]
        return np.einsum("fik,fi->fk", bc.conj(), g)
    solved = np.linalg.solve(cy, np.concatenate([yw[..., None], bc], axis=2))   # Cy^-1 [y, B C] in one solve
    g, solved = solved[..., 0], solved[..., 1:]
    mu = np.einsum("fik,fi->fk", bc.conj(), g)
    var = prior - np.einsum("fik,fik->fk", bc.conj(), solved).real
    logdet = np.linalg.slogdet(cy)[1] + float(np.log(noise).sum())
    nll = float((logdet + np.einsum("fi,fi->f", yw.conj(), g).real).sum())
    return mu, np.maximum(var, 0.0), nll


def spatial_spectrum(fft_shape: tuple[int, int], exponent: float = 1.0) -> np.ndarray:
    r""":math:`P(f) = (|f|^2 + f_0^2)^{-\gamma}` on the rfft grid of ``fft_shape``, ``f_0`` the lowest non-zero
    frequency: ``(P_y, P_x // 2 + 1)``."""
    py, px = fft_shape
    fy, fx = sfft.fftfreq(py), sfft.rfftfreq(px)
    f0 = 1.0 / max(py, px)
    return (fy[:, None] ** 2 + fx[None, :] ** 2 + f0**2) ** -exponent


#: Exponent on the EM update ratio of the layer weights (1: plain EM). Measured on the demo disks:
#: 10 steps at 3 end where 30 plain steps do (the same layer weights and max RE), with the evidence falling.
RELAXATION = 3.0

#: Exponents of the spatial power spectrum the evidence chooses among (natural images: about 1 to 2).
SPECTRAL_EXPONENTS = (1.0, 1.5, 2.0)
#: EM steps per exponent before the choice.
SELECTION_ITERATIONS = 6
#: The rules that choose the exponent (:func:`fit_prior`'s ``exponent_rule``).
EXPONENT_RULES = ("evidence", "risk")
#: What :func:`prior` returns: the posterior mean with the data on the stack's pixels only (``"finite"``,
#: :func:`finite_field_mean`), or the closed form of the stack extended by its edges (``"extended"``).
FIELDS = ("finite", "extended")
#: Learned noise scale above which the prior warns that the data do not follow its model. Measured:
#: 1 to 1.3 on rendered disks and room (demo, full size, 128 px room), 8.3 on a scene whose parallax
#: differs in x and y (no Lambertian layer explains it).
MISFIT_NOISE_SCALE = 3.0
#: ... and when the model error it adds is at least this share of the data's rms: a noise-free stack
#: states only the float floor, so any scale is large there. Measured: noise-free stacks of the disks
#: and the room, 0 to 0.6 % (64 and 128 px); the sheared-parallax scene with photon noise, 1.0 %.
MISFIT_RELATIVE_ERROR = 0.008
#: Smallest layer weight relative to the largest.
WEIGHT_FLOOR = 1e-8
#: Largest signal-to-noise ratio (in power) the posterior gives one layer at one frequency: float64
#: keeps 1 + 1e12 exact to 1e-4, and no stored stack is that precise (float32: about 1e14 at best).
MAX_SNR = 1e12
#: Degrees of freedom per frequency (on average) a fit must leave for the noise update of the EM: below
#: it the fit is exact to rounding (a noise-free stack with more layers than planes) and the residual
#: says nothing about the noise (measured: a noise-free 2-plane stack of the 301 px disks drove the
#: scale to 1e307 and the noise to infinity without it).
MIN_NOISE_DOF = 1e-3
#: Relative eigenvalue below which ``layers`` at ``lambda = 0`` treats a direction as unreached.
RCOND = 1e-12
#: Largest factor one EM step may change a layer weight by (before the over-relaxation's power): a
#: noise scale that moves by orders of magnitude in one step must not throw the weights with it.
MAX_WEIGHT_STEP = 10.0


def expectation_maximisation(b, yf, power, noise, multiplicity, iterations, weights=None, noise_scale=1.0,
                             min_noise_scale=1.0):
    r"""EM steps for the layer weights and the noise scale (empirical Bayes of :func:`prior`).

    Parameters
    ----------
    b : ndarray, shape (F, N, K)
        Per frequency, the stack's response to each of ``K`` layers (``LayerBasis.projected``).
    yf : ndarray, shape (F, N)
        The stack's spectrum.
    power : ndarray, shape (F,)
        Spatial power spectrum :math:`P(f)`; layer ``k``'s prior variance is :math:`P(f) d_k`.
    noise : ndarray, shape (N,)
        Noise variance of each plane's spectrum, before the scale.
    multiplicity : ndarray, shape (F,)
        How often each frequency counts (the rfft's mirrored halves).
    iterations : int
    weights : ndarray of K floats or None
        Start; ``None``: uniform weights whose expected data power matches the measured power above
        the noise.
    noise_scale, min_noise_scale : float
        Start of the noise scale and its floor. Each step sets it by MacKay's rule, the weighted
        residual over the degrees of freedom the fit leaves, :math:`\sum_f (N - \gamma_f)`,
        :math:`\gamma_f = \sum_k (1 - \Sigma_{kk} / C_{kk})`, and keeps it where the fit leaves
        fewer than :data:`MIN_NOISE_DOF` per frequency (an exact fit measures no noise).

    Returns
    -------
    weights : ndarray of K floats
    noise_scale : float
    evidence : list of float
        The negative log evidence before each step.
    """
    if weights is None:
        gain = np.einsum("fik,fik->f", b, b.conj()).real * power
        excess = max(float((multiplicity * ((np.abs(yf) ** 2).sum(axis=1) - noise.sum())).sum()), 1e-300)
        weights = np.full(b.shape[2], excess / max(float((multiplicity * gain).sum()), 1e-300))
    evidence = []
    for _ in range(iterations):
        prior_var = power[:, None] * weights
        mu, var, nll = _posterior(b, prior_var, noise_scale * noise, yf, covariance=True)
        evidence.append(nll)
        second = (np.abs(mu) ** 2 + var) / power[:, None]
        update = np.maximum((multiplicity[:, None] * second).sum(axis=0) / multiplicity.sum(), 1e-300)
        # Over-relaxed EM (a power of the EM ratio): plain EM moves the weights by a few per cent a step.
        weights = weights * np.clip(update / weights, 1 / MAX_WEIGHT_STEP, MAX_WEIGHT_STEP) ** RELAXATION
        weights = np.maximum(weights, WEIGHT_FLOOR * weights.max())  # a pruned layer keeps a finite prior
        # The noise the data show (model error included; MacKay's update): weighted residual over the
        # degrees of freedom the fit leaves, gamma = sum_k (1 - var_k / prior_k) per frequency.
        residual = np.abs(yf - np.einsum("fik,fk->fi", b, mu)) ** 2 / noise
        dof = np.maximum(yf.shape[1] - (1.0 - var / prior_var).sum(axis=1), 0.0)
        total_dof = float((multiplicity * dof).sum())
        # A fit that leaves (to rounding) no degrees of freedom, more layers than planes on a noise-free
        # stack, measures no noise: its residual over ~0 would throw the scale to infinity. Keep the scale.
        if total_dof > MIN_NOISE_DOF * float(multiplicity.sum()):
            # Never below the stated noise: it is measured, and model error only adds to it.
            noise_scale = max(min_noise_scale, float((multiplicity * residual.sum(axis=1)).sum()) / total_dof)
    return weights, noise_scale, evidence


@dataclass(frozen=True)
class PriorFit:
    """The dimensionality-gap prior fitted to one stack (what :func:`prior` and the layer TV share).

    Attributes
    ----------
    basis : LayerBasis
    data_spectrum : ndarray, shape (F, N)
        Extended stack spectrum over the flattened rfft grid (``mode="edge"``).
    noise : ndarray, shape (N,)
        Noise variance of the unnormalised spectrum, times the learned ``noise_scale``.
    power : ndarray, shape (F,)
        :math:`P(f)` of the chosen spectral exponent.
    weights : ndarray, shape (K,)
        Learned layer weights :math:`d_k` (absolute).
    notes : dict
        Disparities, normalised weights, evidence per EM step, noise scale, exponent.
    """

    basis: LayerBasis
    data_spectrum: np.ndarray
    noise: np.ndarray
    power: np.ndarray
    weights: np.ndarray
    notes: dict

    @cached_property
    def mean(self) -> np.ndarray:
        """Posterior mean of the layer coefficients :math:`z(f)` given :attr:`data_spectrum`, ``(F, K)``."""
        return _posterior(self.basis.projected, self.power[:, None] * self.weights, self.noise, self.data_spectrum)

    @property
    def lightfield(self) -> np.ndarray:
        """The light field of :attr:`mean` (``x = E z``)."""
        return layers_to_lightfield(self.basis, self.mean)

    @cached_property
    def finite_field_system(self) -> FiniteFieldSystem:
        """The normal equations of this prior with the data only on the stack's pixels
        (:class:`~focalstack.recon.finite_field.FiniteFieldSystem`), its layer variances capped as :attr:`mean`'s.
        Held once per fit: it does not depend on the data, and its preconditioner's set-up (a ``K x K`` inverse
        per frequency) is the costly part of a solve (1.3-1.9 s of the demo's 4.7 s), which a held fit's
        several solves (``focalstack.studies.design.error_parts``) would otherwise repeat."""
        whitened = self.basis.projected / np.sqrt(self.noise)[None, :, None]
        return FiniteFieldSystem(self.basis, self.noise, capped_prior(whitened, self.power[:, None] * self.weights))

    def for_data(self, y: np.ndarray) -> PriorFit:
        """The same prior (layer weights, spectrum, noise) for other data ``y`` on the same grid (its
        :attr:`mean` theirs): the fit as a linear map of the data, as a risk estimate probes it."""
        return replace(self, data_spectrum=_flat_spectrum(self.basis.operator, y, "edge"))


def finite_field_mean(fit: PriorFit, data: np.ndarray, *, tolerance: float = TOLERANCE,
                      max_iterations: int = MAX_ITERATIONS) -> tuple[np.ndarray, dict]:
    r"""The posterior mean of the layers of ``fit``'s prior given ``data`` (the weighted stack, ``(N, n_y, n_x)``)
    on its measured pixels only (:mod:`focalstack.recon.finite_field`), by conjugate gradients from the closed
    form of the stack extended by its edges (:attr:`PriorFit.mean` of ``fit.for_data(data)``): where that
    extension guesses right (a scene on black inside the field, a constant stack) the solve starts at its answer
    and ends within a few steps. The prior's mean is the stack's level :math:`\bar L` (the constant light field
    that fits the data best, weighted as the data term weights them; :math:`u = \bar L + \delta` with the
    Gaussian prior on :math:`\delta`), so that beyond the field, where no datum reaches, the layers tend to
    that level and not to black: a constant stack is reconstructed exactly (with a zero mean its views sagged
    by about 1 % towards the field's edges).

    Parameters
    ----------
    fit : PriorFit
        The prior (layer variances, capped as the closed form caps them, and noise) and its basis; the operator
        must have the zero boundary.
    data : ndarray
        The stack the fit's operator measures.
    tolerance, max_iterations : keyword-only
        Of :func:`~focalstack.recon.finite_field.conjugate_gradients`.

    Returns
    -------
    coefficients, notes
        The layer spectra ``(F, K)`` on the fit's flattened rfft grid (what
        :func:`~focalstack.recon.layers.layers_to_lightfield` takes), and ``iterations`` with the relative
        ``residual`` after each and the ``level``.
    """
    system = fit.finite_field_system
    y = np.asarray(data, dtype=np.float64)
    expected = (system.stack_shape[0], *fit.basis.operator.camera.resolution)
    if y.shape != expected or not np.isfinite(y).all():
        raise FocalstackError(f"the finite-field solve needs the finite stack the fit's operator measures, "
                              f"{expected}, got {y.shape}")
    # The prior's mean is the stack's level, not black: the constant light field that fits the data best
    # (weighted least squares; a constant image in any one layer is one). Beyond the field, where no datum
    # reaches, the layers then tend to that level instead of sagging to zero at the field's edges.
    unit = np.zeros(system.shape)
    unit[0] = 1.0
    constant = system.stack(unit)
    level = float(np.vdot(constant, system.weighted(y)) / np.vdot(constant, system.weighted(constant)))
    start = system.images(fit.for_data(y).mean) - level * unit
    deviation = system.stack_adjoint(system.weighted(y - level * constant))
    layers, residuals = conjugate_gradients(system, deviation, start=start,
                                            reference=system.stack_adjoint(system.weighted(y)), tolerance=tolerance,
                                            max_iterations=max_iterations)
    return system.spectrum(layers + level * unit), {"iterations": len(residuals), "residual": residuals,
                                                    "level": level}


def finite_field_record(notes: dict) -> dict:
    """What a history keeps of a :func:`finite_field_mean` solve's ``notes``: its ``iterations``, the ``level`` and
    the last relative ``residual`` (0 where the start was the answer)."""
    return {"iterations": notes["iterations"], "level": notes["level"],
            "residual": notes["residual"][-1] if notes["residual"] else 0.0}


def _flat_spectrum(operator: FocalStackOperator, y: np.ndarray, mode: str) -> np.ndarray:
    """The stack's extended spectrum (:meth:`~focalstack.recon.operators.FocalStackOperator.extended_spectrum`)
    over the flattened rfft grid, ``(F, N)``: what the per-frequency solves take."""
    spectrum = operator.extended_spectrum(y, mode=mode)
    return spectrum.reshape(spectrum.shape[0], -1).T


def _stack_risk(operator: FocalStackOperator, b: np.ndarray, y: np.ndarray, spectra: tuple[np.ndarray, np.ndarray],
                prior_variance: np.ndarray, noise: np.ndarray, risk: RiskEstimate) -> float:
    """The risk estimate of the posterior mean's stack, from the data's and the probed data's spectra ``(F, N)``."""
    shape = (y.shape[0], operator.fft_shape[0], -1)
    stacks = [operator.stack_of_spectrum(np.einsum("fik,fk->if", b, _posterior(b, prior_variance, noise, yf))
                                         .reshape(shape)) for yf in spectra]
    return risk.per_datum(stacks[0] - y, *stacks)


def fit_prior(operator: FocalStackOperator, y: np.ndarray, *, noise_variance, iterations: int = 12,
              disparities: np.ndarray | None = None, spectral_exponent: float | None = None,
              exponent_rule: str = "evidence") -> PriorFit:
    """Learn the layer weights, noise scale and spectral exponent of :func:`prior` from the data ``y``.

    ``exponent_rule`` chooses the exponent among :data:`SPECTRAL_EXPONENTS` after the short EM of each:
    ``"evidence"`` (least negative log evidence) or ``"risk"`` (least risk estimate of the posterior mean's
    stack, :class:`~focalstack.recon.risk.RiskEstimate` in ``noise_variance``: for white noise of known
    variance only, where it holds; module docstring).
    """
    if exponent_rule not in EXPONENT_RULES:
        raise FocalstackError(f"exponent rule must be one of {', '.join(EXPONENT_RULES)}, got {exponent_rule!r}")
    basis = operator.layer_basis(disparities)
    # The noise the EM starts from: the stated noise, or the data's own estimate where that is larger
    # (a noise-free stack states only the float floor); the learned scale never falls below the stated noise.
    stated = np.broadcast_to(np.asarray(noise_variance, dtype=float), (y.shape[0],))
    reference = np.maximum(stated, estimate_noise(y) ** 2)
    min_scale = float(np.max(stated / reference))
    noise = noise_spectrum(operator, reference)
    b = basis.projected
    yf = _flat_spectrum(operator, y, "edge")
    multiplicity = frequency_multiplicity(operator.fft_shape)
    exponents = SPECTRAL_EXPONENTS if spectral_exponent is None else (float(spectral_exponent),)
    # Empirical Bayes over the spectrum's exponent too: a short EM for each, then the one the data find likeliest
    # (lowest negative log evidence) goes on, or where the noise is known and white the one of least risk: the
    # evidence rates the Gaussian model, not the light field it returns (measured on bench/panel.py's stacks: the
    # evidence picks 2 on the disks, 1 to 1.5 on the room; on the 64 px disks at 1e4 photons its 2 gives max RE
    # 0.048, the risk's 1 0.037).
    trials = {}
    for exponent in exponents:
        power = spatial_spectrum(operator.fft_shape, exponent).reshape(-1)
        state = expectation_maximisation(b, yf, power, noise, multiplicity,
                                          min(iterations, SELECTION_ITERATIONS) if len(exponents) > 1 else iterations,
                                          min_noise_scale=min_scale)
        trials[exponent] = (power, *state)
    exponent = min(trials, key=lambda e: trials[e][3][-1] if trials[e][3] else 0.0)
    risks = {}
    if exponent_rule == "risk" and len(trials) > 1:
        risk = RiskEstimate(y, stated, whitened=True)
        spectra = (yf, _flat_spectrum(operator, risk.data, "edge"))
        risks = {e: _stack_risk(operator, b, y, spectra, power[:, None] * weights, scale * noise, risk)
                 for e, (power, weights, scale, _) in trials.items()}
        exponent = min(risks, key=risks.get)
    power, weights, noise_scale, evidence = trials[exponent]
    if len(exponents) > 1 and iterations > SELECTION_ITERATIONS:
        weights, noise_scale, more = expectation_maximisation(b, yf, power, noise, multiplicity,
                                                               iterations - SELECTION_ITERATIONS, weights, noise_scale,
                                                               min_scale)
        evidence = evidence + more
    notes = dict(disparities=basis.disparities.tolist(), layer_weights=(weights / weights.max()).tolist(),
                 negative_log_evidence=evidence, noise_scale=noise_scale, spectral_exponent=exponent,
                 exponent_evidence={str(e): (trial[3][-1] if trial[3] else None) for e, trial in trials.items()},
                 exponent_rule=exponent_rule, exponent_risk={str(e): r for e, r in risks.items()},
                 warnings=[])
    # The model error the learned noise adds, relative to the data: what tells a misfit from a tiny stated noise.
    model_error = float(np.sqrt(max(noise_scale - 1.0, 0.0) * reference.mean() / max(np.mean(y**2), 1e-300)))
    notes["model_error"] = model_error
    if noise_scale > MISFIT_NOISE_SCALE and model_error > MISFIT_RELATIVE_ERROR:
        fit_layers = basis.disparities.size
        message = (f"prior: the data need {noise_scale:.3g} times the noise the stack records to fit the layer model "
                   f"(rendered Lambertian scenes need 1 to 1.3): the scene is outside the model (not Lambertian, "
                   f"outside the working range, another camera, or between the depths of its {fit_layers} layers, "
                   f"too coarse for it); compare with --solver direct")
        notes["warnings"].append(message)
        warnings.warn(message, SolverWarning, stacklevel=3)
    return PriorFit(basis, yf, noise_scale * noise, power, weights, notes)


def prior(operator: FocalStackOperator, data: np.ndarray, *, noise_variance, iterations: int = 12,
          disparities: np.ndarray | None = None, spectral_exponent: float | None = None,
          exponent_rule: str = "evidence", field: str = "finite", truth: np.ndarray | None = None, score=None,
          callback=None):
    r"""Dimensionality-gap Wiener filter with layer weights learned from the data (empirical Bayes).

    Parameters
    ----------
    noise_variance : float or array of N floats
        Noise variance of each plane of ``data`` (the weighted stack on the reference grid).
    iterations : int, default 12
        Expectation-maximisation steps for the layer weights ``d_k`` (0: uniform
        weights, scaled to the data's power).
    disparities : ndarray or None
        Layer disparities [pixels per view step]; default :func:`layer_disparities`.
    spectral_exponent : float or None
        :math:`\gamma` of :func:`spatial_spectrum`; ``None`` picks it among
        :data:`SPECTRAL_EXPONENTS` after :data:`SELECTION_ITERATIONS` EM steps by ``exponent_rule``.
    exponent_rule : {"evidence", "risk"}, default "evidence"
        :func:`fit_prior`'s: the evidence, or the risk estimate (white noise of known variance only).
    field : {"finite", "extended"}, default "finite"
        The posterior mean of the learned prior with the data only on the stack's pixels
        (:func:`finite_field_mean`), or the closed form of the stack extended by its edges, which reads the
        extension as data (:attr:`PriorFit.mean`, the start of the finite-field solve; the same where the
        operator's boundary is periodic). Measured on ``bench/panel.py``'s 20 stacks: the same max RE to
        within 0.0001 on 15 and better on the disks' noise-free and photon-noise stacks, whose scene reaches
        the field's edges (48 px: 0.0146 -> 0.0090, 0.0330 -> 0.0326, 0.0118 -> 0.0109; 64 px: 0.0086 ->
        0.0049, 0.0365 -> 0.0362, 0.0085 -> 0.0077); ``prior``'s time 1.5 to 2.5 times the closed form's on the
        disks' rendered stacks there (0.35 -> 0.87 s at 48 px), 1.8 times on the demo's (``make demo``: 10.6 s
        against 6.0 s).

    Returns
    -------
    x, History
        ``history.notes`` holds the layer disparities, the learned weights and the
        negative log evidence per EM step (it must fall).
    """
    if not isinstance(operator, FocalStackOperator):
        raise FocalstackError("the prior solver needs a FocalStackOperator (its per-frequency matrices)")
    y = operator.check_data(data)
    iterations = integer("iterations", iterations, minimum=0)
    field = choice("field", field, FIELDS)
    history = History("prior", {"iterations": iterations, "field": field})
    record = Recorder(history, operator, truth, score, callback)  # before the fit: its time is the solve's
    fit = fit_prior(operator, y, noise_variance=noise_variance, iterations=iterations, disparities=disparities,
                    spectral_exponent=spectral_exponent, exponent_rule=exponent_rule)
    history.settings["layers"] = int(fit.basis.disparities.size)
    if field == "finite" and operator.boundary == "zero":
        coefficients, solve = finite_field_mean(fit, y)
        fit.notes["finite_field"] = finite_field_record(solve)
        x = layers_to_lightfield(fit.basis, coefficients)
    else:
        x = fit.lightfield
    norm = float(np.linalg.norm(operator.forward(x) - y))
    history.notes.update(fit.notes)
    record(x, norm, 0.5 * norm**2)
    return x, history


def layers(operator: FocalStackOperator, data: np.ndarray, *, lambda_: float | None = None, noise_variance=None,
           disparities: np.ndarray | None = None, truth: np.ndarray | None = None, score=None, callback=None):
    r"""Fourier disparity layers: :math:`z(f) = B^H (B B^H + \lambda)^{-1} y(f)`, views ``x = E z``.

    Parameters
    ----------
    lambda_ : float or None
        Absolute weight (units of ``||B||^2``); ``None`` chooses it from the data
        (:func:`~focalstack.recon.regularisation.data_chosen_weight`).
    noise_variance : float or array of N floats or None
        Noise variance of each plane for the discrepancy principle; ``None`` (noise unknown or
        zero) leaves the weight to cross-validation.
    """
    start = time.perf_counter()
    if not isinstance(operator, FocalStackOperator):
        raise FocalstackError("the layers solver needs a FocalStackOperator (its per-frequency matrices)")
    y = operator.check_data(data)
    if disparities is None:
        # One Tikhonov weight for every layer: a layer the scene does not need costs the fit (the room at
        # 48 px, noise-free: 0.0044 with its 2 layers, 0.0052 with 4), where prior learns it a weight near zero.
        disparities = layer_disparities(operator.camera, min_count=2)
    basis = operator.layer_basis(disparities)
    b = basis.projected
    yf = _flat_spectrum(operator, y, "symmetric")
    sigma, vectors = np.linalg.eigh(np.einsum("fik,fjk->fij", b, b.conj()))
    coeff = np.einsum("fik,fi->fk", vectors.conj(), yf)
    choice: dict = {"rule": "given"}
    if lambda_ is None:
        lam, choice = data_chosen_weight(operator, sigma, coeff, noise_variance)
    else:
        lam = nonnegative_number("lambda", lambda_)
    history = History("layers", {"lambda": lam, "layers": int(basis.disparities.size), "choice": choice["rule"]})
    history.notes["weight_choice"] = choice
    record = Recorder(history, operator, truth, score, callback, start=start)
    # At lambda = 0 the minimum-norm fit: directions the layers do not reach (sigma ~ 0) are left out.
    denominator = np.maximum(sigma, 0.0) + lam
    reached = denominator > RCOND * float(denominator.max())
    dual = np.einsum("fik,fk->fi", vectors, np.where(reached, coeff / np.where(reached, denominator, 1.0), 0.0))
    z = np.einsum("fik,fi->fk", b.conj(), dual)
    x = layers_to_lightfield(basis, z)
    norm = float(np.linalg.norm(operator.forward(x) - y))
    history.notes["disparities"] = basis.disparities.tolist()
    record(x, norm, 0.5 * norm**2)
    return x, history


# ---------------------------------------------------------------------- the records of the registry
def exponent_rule_for(problem: Problem) -> str:
    """The spectrum's choice for a problem: the risk estimate where the noise is white and known, else the evidence."""
    return "risk" if problem.noise_white else "evidence"


def _settings(problem: Problem, iterations: int | None) -> dict:
    """What the registry's ``prior`` gives :func:`fit_prior` for a problem (:func:`problem_fit`, :func:`_run_prior`)."""
    return {"noise_variance": problem.noise_variance, "iterations": PRIOR.iterations if iterations is None else iterations,
            "exponent_rule": exponent_rule_for(problem)}


def problem_fit(problem: Problem, *, iterations: int | None = None) -> PriorFit:
    """The fit the registry's ``prior`` solver makes of ``problem`` (its defaults): the linear map of the data its
    solve then applies (:meth:`PriorFit.for_data`)."""
    return fit_prior(problem.operator, problem.data, **_settings(problem, iterations))


def _run_prior(problem: Problem, *, iterations=None, lambda_=None, **common):
    return prior(problem.operator, problem.data, **_settings(problem, iterations), **common)


def _run_layers(problem: Problem, *, iterations=None, lambda_=None, **common):
    lam = None if lambda_ is None else lambda_ * problem.operator.norm_squared()
    return layers(problem.operator, problem.data, lambda_=lam, noise_variance=problem.stated_noise, **common)


#: The default solver: its iterations are EM steps, recorded as one solve.
PRIOR = Solver("prior", _run_prior, "dimensionality-gap prior, layer weights learned from the data (empirical Bayes)",
               iterations=12, recorded=lambda iterations, lambda_: 1)
LAYERS = Solver("layers", _run_layers, "Fourier disparity layers, weight by cross-validation and the noise",
                weight_help="the Tikhonov weight relative to ||A||^2 (default: as for direct)")
