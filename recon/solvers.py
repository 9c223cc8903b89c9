r"""Light field from a focal stack: solvers with one signature.

``solver(operator, data, *, <options>, truth=None, score=None, callback=None) -> (x, History)``

* :func:`gd` -- the original study's gradient descent on :math:`\tfrac12\|Ax-y\|^2`: start
  from the least-squares multiple of :math:`A^T y`, fixed step :math:`1/\|A\|^2`, 25
  iterations, optionally projected onto :math:`x \ge 0` at every step.
* :func:`fista` -- the same problem, accelerated (Beck and Teboulle, 2009) and projected
  onto :math:`x \ge 0`, stopped when the residual reaches the noise (``stop_residual``) or at
  the least risk estimate (``risk_variance``, :class:`~focalstack.recon.risk.RiskEstimate`).
* :func:`cg` -- CGLS (conjugate gradients on the normal equations) for
  :math:`\min \|Ax-y\|^2 + \lambda\|x\|^2`, stopped as :func:`fista` or when
  :math:`\|A^T r - \lambda x\|` falls below ``tol`` times :math:`\|A^T y\|`.
* :func:`direct` -- the same Tikhonov / minimum-norm problem solved frequency by
  frequency on the circulant grid of a :class:`~focalstack.recon.operators.FocalStackOperator`
  through the ``N x N`` dual systems :math:`x(f) = A(f)^H (A(f)A(f)^H + \lambda)^{+} y(f)`,
  with :math:`\lambda` chosen from the data when not given
  (:func:`~focalstack.recon.regularisation.data_chosen_weight`).
* :func:`~focalstack.recon.priors.prior` and :func:`~focalstack.recon.priors.layers` --
  light-field priors (dimensionality gap, disparity layers), in :mod:`focalstack.recon.priors`;
  :func:`~focalstack.recon.layer_tv.tv` -- total variation on those layers.

Every solver returns a :class:`~focalstack.recon.history.History` with, per iteration, the elapsed time, the
data residual :math:`\|Ax-y\|`, the objective and, when ``truth`` or ``score`` is
given, the score (by default the maximum refocusing error of :mod:`focalstack.recon.metrics`),
all of the iterate the solver returns after that iteration.
``callback(iteration, x, history)`` runs after every iteration (a progress bar).
"""

from __future__ import annotations

import time
import warnings
from typing import Any, Callable

import numpy as np

from focalstack.checks import integer, nonnegative_number, number
from focalstack.errors import FocalstackError
from focalstack.recon.history import Callback, History, Recorder, Score, SolverWarning
from focalstack.recon.linop import LinearOperator
from focalstack.recon.operators import FocalStackOperator
from focalstack.recon.problem import Problem, Solver
from focalstack.recon.regularisation import data_chosen_weight
from focalstack.recon.risk import RiskEstimate

#: Safety factor on ``||A||^2`` in the step check of ``gd`` and ``fista``: exact (an upper bound) for a
#: FocalStackOperator, but estimated from below by power iteration for other operators.
POWER_SAFETY = 1.01
#: A start of an iteration as a (linear) function of its data: ``x_0 = start(y)``.
Start = Callable[[np.ndarray], np.ndarray]

#: ``direct``'s pseudo-inverse cut-off on the Gram eigenvalues, relative to the largest, per boundary.
#: A component with eigenvalue ``sigma`` is amplified by ``1/sqrt(sigma)``: data errors at a relative
#: level ``eps`` grow to ``eps / sqrt(rcond)`` of the solution. Periodic data are consistent up to
#: float32 storage (``eps ~ 1e-6`` with headroom): ``1e-10``. Mirror-extended (zero-boundary) data are
#: inconsistent at the seams by ``eps ~ 3e-4`` (measured: the interior residual of the unclipped
#: solve on the disks problem, 12 to 48 px); keeping ``eps / sqrt(rcond) <= 0.1`` gives ``1e-5``.
RCOND = {"periodic": 1e-10, "zero": 1e-5}
#: ``direct`` warns when the non-negativity clip raises the relative data residual ``||A x - y|| / ||y||``
#: by more than this (absolute rise) ...
CLIP_RESIDUAL_LIMIT = 0.1
#: ... or multiplies it by more than this factor, ending above :data:`CLIP_RESIDUAL_FLOOR`: a rise from
#: 0.02 % to 8 % stays under the absolute limit but is a failure all the same.
CLIP_RESIDUAL_FACTOR = 10.0
#: Relative residual after the clip below which it never counts as a failure. Measured on the analytic
#: disks problem (24 to 48 px, 7x7 views, rcond 1e-5 to 1e-10): the residual after the clip tracks the
#: maximum refocusing error within 10 %, and noise-free data leave only ~3e-4 before the clip, so every
#: clip multiplies the residual; a well-posed solve still ends at 1 to 5 % (3.3 % RE at 32 px), the
#: amplified ones at 6 to 70 %. 5 % separates them.
CLIP_RESIDUAL_FLOOR = 0.05


def scaled_backprojection(operator: LinearOperator, y: np.ndarray) -> np.ndarray:
    r"""The least-squares multiple of :math:`A^T y`: :math:`c\,A^T y` with
    :math:`c = \langle A A^T y, y\rangle / \|A A^T y\|^2` (minimises :math:`\|c A A^T y - y\|`)."""
    x = operator.adjoint(y)
    ax = operator.forward(x)
    energy = float(np.vdot(ax, ax))
    if energy == 0:
        raise FocalstackError("A^T y is zero: is the stack black?")
    return x * (float(np.vdot(ax, y)) / energy)


# ---------------------------------------------------------------------- gd, fista
def _step(operator: LinearOperator, step: float | None) -> tuple[float, float]:
    """``(tau, L)``: the step (default ``1/L``) checked against the convergence limit ``2/L``."""
    lipschitz = operator.norm_squared()
    tau = 1.0 / lipschitz if step is None else number("step", step, low=0)
    if tau >= 2.0 / (POWER_SAFETY * lipschitz):
        raise FocalstackError(f"step {tau:.3g} is at or past the convergence limit 2/||A||^2 = "
                              f"{2 / lipschitz:.3g} (1 % margin): the iteration would diverge")
    return tau, lipschitz


def gd(operator: LinearOperator, data: np.ndarray, *, iterations: int = 25, step: float | None = None,
       nonnegative: bool = True, truth: np.ndarray | None = None, score: Score | None = None,
       callback: Callback | None = None) -> tuple[np.ndarray, History]:
    r"""Gradient descent of the original study on :math:`\tfrac12\|Ax - y\|^2`.

    :math:`x_0 = c A^T y` (:func:`scaled_backprojection`),
    :math:`x_{k+1} = P(x_k - \tau A^T(Ax_k - y))` with ``P`` the projection onto
    :math:`x \ge 0` (``nonnegative``) or the identity. The weighting of the problem
    (``operator`` and ``data`` already weighted) decides which planes count.

    Parameters
    ----------
    iterations : int, default 25
        Number of steps (the original study's 25).
    step : float or None
        Step ``tau``; default ``1 / ||A||^2`` (:meth:`~focalstack.recon.linop.LinearOperator.norm_squared`;
        convergent below ``2 / ||A||^2``).
    nonnegative : bool, default True
        Project onto non-negative light fields at every step.
    """
    y = operator.check_data(data)
    iterations = integer("iterations", iterations, minimum=1)
    tau, lipschitz = _step(operator, step)
    history = History("gd", {"iterations": iterations, "step": tau, "nonnegative": bool(nonnegative)})
    history.notes["norm_squared"] = lipschitz
    record = Recorder(history, operator, truth, score, callback)
    x = scaled_backprojection(operator, y)
    if nonnegative:
        np.maximum(x, 0.0, out=x)
    r = operator.forward(x) - y
    for _ in range(iterations):
        x -= tau * operator.adjoint(r)
        if nonnegative:
            np.maximum(x, 0.0, out=x)
        r = operator.forward(x) - y
        norm = float(np.linalg.norm(r))
        record(x, norm, 0.5 * norm**2)
    return x, history


#: The iterations the risk may rise before a stop.
SURE_PATIENCE = 10


class _Fista:
    """One FISTA sequence on data ``y``: its iterate, momentum point and momentum count."""

    def __init__(self, operator: LinearOperator, y: np.ndarray, tau: float, start: Start | None) -> None:
        self.operator, self.y, self.tau = operator, y, tau
        self.x = np.maximum(scaled_backprojection(operator, y) if start is None else start(y), 0.0)
        self.z, self.t, self.previous = self.x.copy(), 1.0, np.inf

    def step(self, restart: bool | None = None) -> tuple[np.ndarray, bool]:
        """One step; returns ``A x`` of the new iterate and whether the momentum was restarted (``restart``
        imposes the decision of another sequence: a shadow solve follows its main one)."""
        op = self.operator
        x_new = np.maximum(self.z - self.tau * op.adjoint(op.forward(self.z) - self.y), 0.0)
        prediction = op.forward(x_new)
        norm = float(np.linalg.norm(prediction - self.y))
        restarted = norm > self.previous if restart is None else restart
        # Adaptive restart: momentum that raises the residual is dropped.
        t_new = 1.0 if restarted else 0.5 * (1.0 + np.sqrt(1.0 + 4.0 * self.t * self.t))
        self.z = x_new + ((self.t - 1.0) / t_new) * (x_new - self.x)
        self.x, self.t, self.previous = x_new, t_new, norm
        return prediction, restarted


class _Stop:
    """Where an iteration stops: the noise's norm (discrepancy principle) or the least risk estimate."""

    def __init__(self, history: History, stop_residual: float | None, risk: RiskEstimate | None) -> None:
        self.history, self.stop_residual, self.risk = history, stop_residual, risk
        self.best, self.best_iterate, self.best_index = np.inf, None, 0
        history.settings["stop"] = "risk" if risk is not None else "noise" if stop_residual else "none"
        history.notes["stopped"] = "iterations"

    def __call__(self, x: np.ndarray, norm: float, residual=None, prediction=None, shadow=None) -> bool:
        """Whether to stop after this iteration (its iterate ``x``, residual norm and, with a risk, its predictions)."""
        if self.stop_residual is not None and norm <= self.stop_residual:
            self.history.notes["stopped"] = "noise level"
            return True
        if self.risk is None:
            return False
        value = self.risk(residual, prediction, shadow)
        self.history.notes.setdefault("risk_estimate", []).append(value)
        if value < self.best:
            self.best, self.best_iterate, self.best_index = value, x.copy(), self.history.iterations
        elif self.history.iterations - self.best_index >= SURE_PATIENCE:
            self.history.notes["stopped"] = "risk estimate"
            return True
        return False

    def result(self, x: np.ndarray) -> np.ndarray:
        """The iterate to return: the least risk's (the history is cut there; its time keeps the look-ahead's cost)."""
        if self.risk is None or self.best_iterate is None or self.best_index == self.history.iterations:
            return x
        h, k = self.history, self.best_index
        h.notes["iterations_run"] = h.iterations
        total = h.time[-1]
        del h.time[k:], h.residual[k:], h.objective[k:], h.score[k:]
        h.time[-1] = total
        return self.best_iterate


def fista(operator: LinearOperator, data: np.ndarray, *, iterations: int = 200, stop_residual: float | None = None,
          risk_variance: np.ndarray | None = None, step: float | None = None, start: Start | None = None,
          truth: np.ndarray | None = None, score: Score | None = None,
          callback: Callback | None = None) -> tuple[np.ndarray, History]:
    r"""Accelerated projected gradient (FISTA) for :math:`\min_{x \ge 0} \tfrac12\|Ax - y\|^2`.

    .. math:: x_k = P_+\big(z_k - \tau A^T(A z_k - y)\big), \quad
              t_{k+1} = \tfrac{1 + \sqrt{1 + 4 t_k^2}}{2}, \quad
              z_{k+1} = x_k + \tfrac{t_k - 1}{t_{k+1}} (x_k - x_{k-1}),

    from :math:`x_0 = z_1 = P_+(s(y))` (``start``; default the scaled back-projection :math:`c A^T y`),
    with a restart (``t = 1``) whenever the residual
    grows (O'Donoghue and Candes, 2015).

    Parameters
    ----------
    iterations : int, default 200
        Most iterations.
    stop_residual : float or None
        Stop once :math:`\|Ax - y\|` is at most this (the noise's norm: early stopping
        by the discrepancy principle).
    risk_variance : float or array of N floats or None
        Per-plane variance of white noise in ``data``: stop at the least risk estimate instead
        (:class:`~focalstack.recon.risk.RiskEstimate`). With neither, every iteration runs.
    step : float or None
        Default ``1 / ||A||^2``.
    start : callable or None
        The start as a linear function of the data, ``s(y)`` (the risk estimate's shadow solve starts from
        ``s`` of its perturbed data); the registry passes the reference views
        (:meth:`~focalstack.recon.operators.FocalStackOperator.reference_views`: every view the reference plane
        over its weight, exact for a scene with no depth).
    """
    y = operator.check_data(data)
    iterations = integer("iterations", iterations, minimum=1)
    tau, lipschitz = _step(operator, step)
    history = History("fista", {"iterations": iterations, "step": tau, "stop_residual": stop_residual})
    record = Recorder(history, operator, truth, score, callback)
    risk = None if risk_variance is None else RiskEstimate(y, risk_variance)
    main = _Fista(operator, y, tau, start)
    shadow = None if risk is None else _Fista(operator, risk.data, tau, start)
    stop = _Stop(history, stop_residual, risk)
    for _ in range(iterations):
        prediction, restarted = main.step()
        residual = prediction - y
        norm = float(np.linalg.norm(residual))
        record(main.x, norm, 0.5 * norm**2)
        if stop(main.x, norm, residual, prediction, None if shadow is None else shadow.step(restarted)[0]):
            break
    return stop.result(main.x), history


# ---------------------------------------------------------------------- cg
class _Cgls:
    r"""One CGLS sequence on data ``y`` for :math:`\min \|Ax - y\|^2 + \lambda\|x\|^2`, from ``start(y)`` or zero."""

    def __init__(self, operator: LinearOperator, y: np.ndarray, lam: float, start: Start | None) -> None:
        self.operator, self.lam = operator, lam
        self.x = np.zeros(operator.shape_in) if start is None else start(y)
        self.r = y - operator.forward(self.x)
        self.s = operator.adjoint(self.r) - lam * self.x
        self.p = self.s.copy()
        self.gamma = float(np.vdot(self.s, self.s))
        self.gamma_new = self.gamma

    def step(self) -> np.ndarray:
        """One step; returns the new residual ``y - A x``."""
        q = self.operator.forward(self.p)
        alpha = self.gamma / (float(np.vdot(q, q)) + self.lam * float(np.vdot(self.p, self.p)))
        self.x += alpha * self.p
        self.r -= alpha * q
        self.s = self.operator.adjoint(self.r) - self.lam * self.x
        self.gamma_new = float(np.vdot(self.s, self.s))
        return self.r

    def advance(self) -> None:
        """The next search direction (after a step that did not stop)."""
        if self.gamma > 0:
            self.p = self.s + (self.gamma_new / self.gamma) * self.p
        self.gamma = self.gamma_new


def cg(operator: LinearOperator, data: np.ndarray, *, iterations: int = 100, tol: float = 1e-6,
       lambda_: float = 0.0, stop_residual: float | None = None, risk_variance: np.ndarray | None = None,
       start: Start | None = None, truth: np.ndarray | None = None, score: Score | None = None,
       callback: Callback | None = None) -> tuple[np.ndarray, History]:
    r"""CGLS for :math:`\min_x \|Ax - y\|^2 + \lambda \|x\|^2`, starting from :math:`x_0 = s(y)` (``start``)
    or zero. With :math:`\lambda = 0` it converges to :math:`x_0 + A^+(y - A x_0)`, the least-squares
    solution nearest the start: from the reference views (the registry's start) a constant scene gives a
    constant light field, where the minimum-norm solution (from zero) leaves the views the planes do not
    determine darker; early stopping keeps it near the start.

    Parameters
    ----------
    iterations : int, default 100
        Most iterations.
    tol : float, default 1e-6
        Stop once :math:`\|A^T(y - Ax) - \lambda x\| \le` ``tol`` :math:`\|A^T y\|`.
    lambda_ : float, default 0
        Tikhonov weight (absolute, in the units of :math:`\|A\|^2`).
    stop_residual : float or None
        Also stop once :math:`\|y - Ax\|` is at most this (the noise's norm: CGLS is
        itself a regularisation, and its iterates past the noise level fit noise).
    risk_variance : float or array of N floats or None
        Per-plane variance of white noise in ``data``: stop at the least risk estimate instead
        (:class:`~focalstack.recon.risk.RiskEstimate`, with a shadow CGLS on the perturbed data).
    start : callable or None
        The start as a linear function of the data (as :func:`fista`'s); default zero.
    """
    y = operator.check_data(data)
    iterations = integer("iterations", iterations, minimum=1)
    lam = nonnegative_number("lambda", lambda_)
    tol = nonnegative_number("tol", tol)
    history = History("cg", {"iterations": iterations, "tol": tol, "lambda": lam, "stop_residual": stop_residual})
    record = Recorder(history, operator, truth, score, callback)
    risk = None if risk_variance is None else RiskEstimate(y, risk_variance)
    stop = _Stop(history, stop_residual, risk)
    main = _Cgls(operator, y, lam, start)
    if main.gamma == 0:  # recorded as one step, so that every history has its start's residual and time
        history.notes["stopped"] = "the start fits the data"
        norm = float(np.linalg.norm(operator.forward(main.x) - y))
        record(main.x, norm, 0.5 * norm**2 + 0.5 * lam * float(np.vdot(main.x, main.x)))
        return main.x, history
    shadow = None if risk is None else _Cgls(operator, risk.data, lam, start)
    converged = tol * float(np.linalg.norm(operator.adjoint(y)))
    for _ in range(iterations):
        residual = main.step()
        norm = float(np.linalg.norm(residual))
        record(main.x, norm, 0.5 * norm**2 + 0.5 * lam * float(np.vdot(main.x, main.x)))
        if np.sqrt(main.gamma_new) <= converged:
            history.notes["stopped"] = "tolerance"
            break
        shadow_prediction = None
        if shadow is not None:
            shadow.step()
            shadow_prediction = risk.data - shadow.r
        if stop(main.x, norm, -residual, y - residual, shadow_prediction):
            break
        main.advance()
        if shadow is not None:
            shadow.advance()
    return stop.result(main.x), history


# ---------------------------------------------------------------------- direct
def direct(operator: FocalStackOperator, data: np.ndarray, *, lambda_: float | None = 0.0, noise_variance: Any = None,
           rcond: float | None = None, nonnegative: bool = True, truth: np.ndarray | None = None,
           score: Score | None = None, callback: Callback | None = None) -> tuple[np.ndarray, History]:
    r"""Tikhonov / minimum-norm least squares, solved per spatial frequency.

    On the operator's FFT grid the light-field-to-stack map is diagonal in frequency:
    one ``N x n_open`` matrix ``A(f)`` (:meth:`FocalStackOperator.spectral_forward`). The
    solution of :math:`\min \|A(f)x - y(f)\|^2 + \lambda\|x\|^2` with least norm is

    .. math:: x(f) = A(f)^H\, U(f)\, \mathrm{diag}\big(g(\sigma_k(f))\big)\, U(f)^H\, y(f),
              \qquad g(\sigma) = \begin{cases} 1/(\sigma + \lambda) & \sigma > \mathrm{rcond}\,\sigma_{max} \\
                                              0 & \text{otherwise} \end{cases}

    with :math:`A(f)A(f)^H = U \,\mathrm{diag}(\sigma)\, U^H` (eigen-decomposed once per
    operator and cached; only ``N x N`` systems, never ``n_open x n_open``).
    The cut-off at ``rcond`` is applied for ``lambda = 0`` only (see ``rcond``).

    Boundary: for ``boundary="periodic"`` operators this is the exact minimiser. For the
    physical ``"zero"`` boundary the stack covers only the interior of the FFT grid;
    it is extended to the whole grid by mirror reflection at its edges (which keeps
    the extension continuous, so the wrap-around seam sits outside the field of view)
    and the circulant problem on that grid is solved; the light field is then
    cropped to the operator's grid. The result is exact away from the margin and
    close to the zero-boundary least-squares solution at the field edge.

    Parameters
    ----------
    lambda_ : float or None, default 0
        Tikhonov weight (absolute, like :func:`cg`); ``None`` chooses it from the data
        (:func:`~focalstack.recon.regularisation.data_chosen_weight`: generalised cross-validation,
        with the discrepancy principle where the noise is known, capped in amplification), in
        closed form per frequency.
    noise_variance : float or array of N floats or None
        Noise variance of each plane of ``data`` for the discrepancy principle; ``None`` (noise
        unknown or zero) leaves the weight to cross-validation.
    rcond : float or None, default None
        With ``lambda_ = 0``: eigenvalues below ``rcond`` times the largest over all
        frequencies count as zero (the minimum-norm pseudo-inverse; e.g. at ``f = 0``
        every plane sees only the sum of the views). With ``lambda_ > 0`` every
        eigenvalue is kept, so a weight below ``rcond/4`` of the largest amplifies the
        components near ``lambda_`` by up to ``1/(2 sqrt(lambda))``, more than the
        pseudo-inverse's cut-off does. ``None``: :data:`RCOND` of the operator's
        boundary, set by how consistent its data are.
    nonnegative : bool, default True
        Clip the light field to non-negative values at the end.

    Warns
    -----
    SolverWarning
        When the clip leaves the data unexplained: with :math:`\rho = \|Ax - y\|/\|y\|`
        before and :math:`\rho'` after it, when :math:`\rho' > \rho +` :data:`CLIP_RESIDUAL_LIMIT`
        or :math:`\rho' > \max(` :data:`CLIP_RESIDUAL_FACTOR` :math:`\rho,` :data:`CLIP_RESIDUAL_FLOOR` :math:`)`
        (a tenfold rise to a meaningful level; a residual the regularisation leaves on
        purpose, :math:`\rho \approx \rho'`, is no failure). Weakly constrained components (small eigenvalues, amplified
        data errors) are nearly invisible to the operator and to refocusing, but they
        are large and of both signs; clipping them away breaks their cancellation. The
        message is also kept in ``history.notes["warnings"]``, next to the residuals
        before and after the clip and the amplification
        :math:`\sqrt{\sigma_{max}}\,\|x\| / \|y\|` (about 1 for a light field no larger
        than the data require).
    """
    start = time.perf_counter()
    if not isinstance(operator, FocalStackOperator):
        raise FocalstackError("the direct solver needs a FocalStackOperator (its per-frequency matrices)")
    y = operator.check_data(data)
    rcond = RCOND[operator.boundary] if rcond is None else nonnegative_number("rcond", rcond)
    eigenvalues, vectors = operator.gram_eigen
    spectrum = operator.extended_spectrum(y)                             # (N, P_y, P_xr)
    coeff = np.einsum("yxik,iyx->yxk", vectors.conj(), spectrum)         # U^H y
    choice: dict[str, Any] = {"rule": "given"}
    if lambda_ is None:
        n = operator.plane_distances.size
        lam, choice = data_chosen_weight(operator, eigenvalues.reshape(-1, n), coeff.reshape(-1, n), noise_variance)
    else:
        lam = nonnegative_number("lambda", lambda_)
    history = History("direct", {"lambda": lam, "rcond": rcond, "nonnegative": bool(nonnegative),
                                 "choice": choice["rule"]})
    history.notes["weight_choice"] = choice
    record = Recorder(history, operator, truth, score, callback, start=start)
    # Tikhonov is defined for every eigenvalue; only the pseudo-inverse (lambda = 0) needs a cut-off.
    keep = eigenvalues > (rcond * eigenvalues.max() if lam == 0 else -np.inf)
    gain = np.where(keep, 1.0 / (np.where(keep, np.maximum(eigenvalues, 0.0), 1.0) + lam), 0.0)
    dual = np.einsum("yxik,yxk->iyx", vectors, gain * coeff)            # (A A^H + lam)^+ y
    x = operator.from_spectrum(operator.spectral_adjoint(dual))
    scale = float(np.linalg.norm(y)) or 1.0
    notes = history.notes
    notes["rank_deficient_fraction"] = float(1.0 - keep.mean())
    notes["amplification"] = float(np.sqrt(eigenvalues.max()) * np.linalg.norm(x)) / scale
    notes["warnings"] = []
    if nonnegative:
        notes["residual_before_clip"] = float(np.linalg.norm(operator.forward(x) - y)) / scale
        np.maximum(x, 0.0, out=x)
    norm = float(np.linalg.norm(operator.forward(x) - y))
    # Warn on what the clip adds: a residual the regularisation leaves on purpose is no failure.
    if nonnegative and _clip_failed(notes["residual_before_clip"], norm / scale):
        message = (f"direct: after clipping the negative values the light field leaves {norm / scale:.0%} of the "
                   f"stack unexplained ({notes['residual_before_clip']:.2g} before the clip; light-field norm "
                   f"{notes['amplification']:.3g} times the data's): weakly constrained components were amplified; "
                   f"regularise (lambda > 0) or raise rcond (now {rcond:g})")
        notes["warnings"].append(message)
        warnings.warn(message, SolverWarning, stacklevel=2)
    record(x, norm, 0.5 * norm**2 + 0.5 * lam * float(np.vdot(x, x)))
    return x, history


def _clip_failed(before: float, after: float) -> bool:
    """Whether the clip raised the relative residual ``before -> after`` enough to warn (see :func:`direct`)."""
    return (after > before + CLIP_RESIDUAL_LIMIT
            or after > max(CLIP_RESIDUAL_FACTOR * before, CLIP_RESIDUAL_FLOOR))


# ---------------------------------------------------------------------- the records of the registry
def _absolute(problem: Problem, lambda_: float | None) -> float | None:
    """A weight relative to the weighted ``||A||^2`` (the CLI's ``--lambda``) in the units the solvers take."""
    return None if lambda_ is None else lambda_ * problem.operator.norm_squared()


def _run_direct(problem: Problem, *, iterations=None, lambda_=None, **common):
    return direct(problem.operator, problem.data, lambda_=_absolute(problem, lambda_),
                  noise_variance=problem.stated_noise, **common)


def _run_gd(problem: Problem, *, iterations=None, lambda_=None, **common):
    return gd(problem.operator, problem.data, iterations=GD.iterations if iterations is None else iterations, **common)


def _stops(problem: Problem, iterations: int | None) -> dict[str, Any]:
    """The default's stop (an explicit count runs exactly that many steps): the least risk estimate for white noise
    of known variance (a detector or declared noise), the noise's norm otherwise, none for a noise-free stack."""
    if iterations is not None or problem.noise_at_floor:
        return {}
    if problem.noise_white:
        return {"risk_variance": problem.noise_variance}
    return {"stop_residual": problem.noise_norm}


def _run_fista(problem: Problem, *, iterations=None, lambda_=None, **common):
    return fista(problem.operator, problem.data, iterations=FISTA.iterations if iterations is None else iterations,
                 start=problem.operator.reference_views, **_stops(problem, iterations), **common)


def _run_cg(problem: Problem, *, iterations=None, lambda_=None, **common):
    return cg(problem.operator, problem.data, iterations=CG.iterations if iterations is None else iterations,
              lambda_=_absolute(problem, lambda_) or 0.0, start=problem.operator.reference_views,
              **(_stops(problem, iterations) if lambda_ is None else {}), **common)


DIRECT = Solver("direct", _run_direct, "Tikhonov per frequency, weight by cross-validation and the noise",
                weight_help="the Tikhonov weight relative to ||A||^2 (default: generalised cross-validation with "
                            "the discrepancy principle, capped in amplification)")
FISTA = Solver("fista", _run_fista, "accelerated projected gradient (L >= 0), stopped at the noise or the least "
                                     "risk estimate", iterations=200)
#: The original study's 25 steps.
GD = Solver("gd", _run_gd, "the original study's 25-step gradient descent (L >= 0)", iterations=25)
CG = Solver("cg", _run_cg, "CGLS, stopped at the noise or the least risk estimate", iterations=200,
            weight_help="a Tikhonov weight relative to ||A||^2 (default 0, stopped at the noise)")
