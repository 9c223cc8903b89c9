"""What every solver returns beside its light field: a per-iteration :class:`History`.

:class:`Recorder` fills it (time, residual, objective, the score against a truth, the
callback) so that every solver records the same things the same way; the time excludes
scoring and callbacks, so that timings compare with and without a truth.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from focalstack.errors import FocalstackError
from focalstack.recon.linop import LinearOperator
from focalstack.recon.metrics import refocusing_score
from focalstack.recon.operators import FocalStackOperator


class SolverWarning(UserWarning):
    """A solve that finished but whose light field does not explain the data it was given."""

Callback = Callable[[int, np.ndarray, "History"], None]
Score = Callable[[np.ndarray], float]


@dataclass
class History:
    """Per-iteration record of a solve.

    Attributes
    ----------
    solver : str
        Solver name.
    settings : dict
        The options it ran with (JSON-serialisable).
    time : list of float
        Seconds of solving since the start, after each iteration (scoring and
        callbacks excluded, so that timings compare with and without a truth).
    residual : list of float
        Data residual ``||A x - y||_2``.
    objective : list of float
        The objective the solver minimises.
    score : list of float
        Score after each iteration (max refocusing error by default); empty without truth.
    notes : dict
        Solver-specific facts (step size, stop reason, iterations run ...).
    """

    solver: str
    settings: dict[str, Any]
    time: list[float] = field(default_factory=list)
    residual: list[float] = field(default_factory=list)
    objective: list[float] = field(default_factory=list)
    score: list[float] = field(default_factory=list)
    notes: dict[str, Any] = field(default_factory=dict)

    @property
    def iterations(self) -> int:
        return len(self.residual)

    def to_dict(self) -> dict[str, Any]:
        return {"solver": self.solver, "settings": self.settings, "time": self.time, "residual": self.residual,
                "objective": self.objective, "max_re": self.score, "notes": self.notes}


class Recorder:
    """Fills a History: time, residual, objective, score, then the callback.

    ``start`` (a ``time.perf_counter()`` reading, default now) is when the solve began, so that
    a solver's set-up (a Gram eigen-decomposition, a weight choice) counts in its time.
    """

    def __init__(self, history: History, operator: LinearOperator, truth, score, callback, *,
                 start: float | None = None) -> None:
        if score is None and truth is not None:
            score = default_score(operator, truth)
        self.history, self.score, self.callback = history, score, callback
        self.start = time.perf_counter() if start is None else start
        self.excluded = 0.0  # seconds spent scoring and in callbacks: not part of the solve

    def __call__(self, x: np.ndarray | Callable[[], np.ndarray], residual: float, objective: float) -> None:
        """Record one iteration; ``x`` may be a function that makes the iterate (made only if needed)."""
        h = self.history
        now = time.perf_counter()
        h.time.append(now - self.start - self.excluded)
        h.residual.append(float(residual))
        h.objective.append(float(objective))
        wanted = self.score is not None or getattr(self.callback, "wants_iterate", self.callback is not None)
        if callable(x):
            x = x() if wanted else None
        if self.score is not None:
            h.score.append(float(self.score(x)))
        if self.callback is not None:
            self.callback(h.iterations, x, h)
        self.excluded += time.perf_counter() - now


def progress_callback(step: Callable[[int], None]) -> Callback:
    """A callback that only counts iterations (``step(1)`` each): solvers need not make the iterate for it."""
    def callback(iteration: int, x: np.ndarray | None, history: History) -> None:
        step(1)

    callback.wants_iterate = False
    return callback


def default_score(operator: LinearOperator, truth: np.ndarray) -> Score:
    """Max refocusing error against ``truth`` over the default sweep (needs a FocalStackOperator)."""

    if not isinstance(operator, FocalStackOperator):
        raise FocalstackError("a truth-based score needs a FocalStackOperator; pass score= for other operators")
    truth = operator.checked(truth, operator.shape_in, "truth")
    return refocusing_score(truth, operator.camera, margin=operator.margin)
