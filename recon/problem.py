r"""What a solver is given and what it is: the weighted :class:`Problem` of one channel, and the :class:`Solver` record.

A :class:`Solver` is everything the pipeline (:func:`focalstack.recon.reconstruct.reconstruct`),
the command line (``focalstack recon --solver``) and the studies need to know about one
solver: the function that solves a :class:`Problem` with every unset parameter chosen from
the data, its default iteration limit, which overrides it takes and its one-line help. The
records live beside their solvers (:mod:`~focalstack.recon.solvers`,
:mod:`~focalstack.recon.priors`, :mod:`~focalstack.recon.layer_tv`) and are collected in
:mod:`focalstack.recon.registry`, so a new solver is one module and one registry line.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from focalstack.errors import FocalstackError
from focalstack.recon.operators import FocalStackOperator

#: Largest weight relative to ||A||^2: Tikhonov shrinks every frequency of the solution by at least
#: 1 + lambda, so beyond 1e6 the light field is below float32 round-off of the data scale.
MAX_LAMBDA = 1e6


@dataclass(frozen=True)
class Problem:
    """One channel's weighted problem ``min ||A x - y||``: operator, data and noise.

    Attributes
    ----------
    operator : FocalStackOperator
        ``D W A`` (detection weights times data weights).
    data : ndarray
        ``D S`` on the reference grid.
    noise_variance : ndarray, shape (N,)
        Per-plane noise variance of ``data``.
    noise_at_floor : bool, default False
        Every plane's noise is the float floor (a noise-free stack): a rule that aims at the
        noise has none to aim at.
    noise_white : bool, default False
        The noise is white with the stated variance per pixel (a detector or a declared noise
        record), as a risk estimate needs; Monte Carlo noise and estimated noise are not known to be.
    """

    operator: FocalStackOperator
    data: np.ndarray
    noise_variance: np.ndarray
    noise_at_floor: bool = False
    noise_white: bool = False

    @property
    def stated_noise(self) -> np.ndarray | None:
        """The noise variance for the rules that aim at it, ``None`` when it is only the floor."""
        return None if self.noise_at_floor else self.noise_variance

    @property
    def noise_norm(self) -> float:
        """Expected norm of the noise, :math:`\\sqrt{\\sum_i v_i n_{pixels}}`: where a fit starts to fit noise."""
        pixels = float(np.prod(self.data.shape[1:]))
        return float(np.sqrt(self.noise_variance.sum() * pixels))


#: ``run(problem, *, iterations, lambda_, truth, score, callback) -> (x, History)``.
Run = Callable[..., tuple[np.ndarray, Any]]


@dataclass(frozen=True)
class Solver:
    """A solver as the pipeline, the CLI and the studies see it.

    Parameters
    ----------
    name : str
        What ``--solver`` and ``reconstruct(solver=...)`` call it.
    run : callable
        ``run(problem, *, iterations, lambda_, truth, score, callback) -> (x, History)``:
        solves a :class:`Problem`; ``iterations`` and ``lambda_`` are ``None`` unless the
        user set them, and then every parameter is chosen from the data. ``lambda_`` is
        relative (to the weighted ``||A||^2``, or as ``weight_help`` says).
    summary : str
        One line for ``--solver``'s help: what it is and how it chooses its parameters.
    iterations : int or None, default None
        Default iteration limit; ``None`` for a solver that does not iterate (``--iterations``
        is then refused).
    weight_help : str or None, default None
        What ``--lambda`` sets, for the help; ``None`` when the solver takes no weight.
    weight_zero : str or None, default None
        Why ``--lambda 0`` is refused (a weight without which the problem is unbounded); ``None``
        allows it.
    recorded : callable or None, default None
        ``recorded(iterations, lambda_) -> int``: the iterations one channel's history holds
        (a progress bar's length), from the user's overrides; default the iteration limit,
        or 1 for a solver that does not iterate.
    """

    name: str
    run: Run
    summary: str
    iterations: int | None = None
    weight_help: str | None = None
    weight_zero: str | None = None
    recorded: Callable[[int | None, float | None], int] | None = None

    @property
    def iterative(self) -> bool:
        return self.iterations is not None

    @property
    def takes_weight(self) -> bool:
        return self.weight_help is not None

    def check(self, *, iterations: int | None = None, lambda_: float | None = None) -> None:
        """Refuse, in one line, an override this solver does not take (before any work is done)."""
        if lambda_ is not None:
            if not self.takes_weight:
                raise FocalstackError(f"--lambda does not apply to {self.name} (its parameters come from the data)")
            if not (np.isfinite(lambda_) and 0 <= lambda_ <= MAX_LAMBDA):
                raise FocalstackError(f"--lambda must be a non-negative number up to {MAX_LAMBDA:g} (relative to "
                                      f"||A||^2: beyond, the regularisation outweighs the data at every frequency and "
                                      f"the light field comes out numerically zero; useful weights lie near 1e-6 to "
                                      f"1e-1), got {lambda_:g}")
            if lambda_ == 0 and self.weight_zero is not None:
                raise FocalstackError(f"--lambda must be positive for {self.name}: {self.weight_zero}")
        if iterations is not None and not self.iterative:
            raise FocalstackError(f"--iterations does not apply to the {self.name} solver (it does not iterate)")

    def recorded_iterations(self, *, iterations: int | None = None, lambda_: float | None = None) -> int:
        """How many iterations one channel's history records (at most): the length of a progress bar."""
        if self.recorded is not None:
            return self.recorded(iterations, lambda_)
        if not self.iterative:
            return 1
        return self.iterations if iterations is None else iterations
