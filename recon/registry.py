"""Every solver the pipeline runs, by name: one :class:`~focalstack.recon.problem.Solver` record each.

A new solver is one module that defines its function and its record, plus one line in
:data:`SOLVERS` below; ``focalstack recon --solver``, its help, the option checks and
:func:`~focalstack.recon.reconstruct.reconstruct` all read this registry. A solver of
one's own can also be added at run time with :func:`register`.
"""

from __future__ import annotations

from focalstack.errors import FocalstackError
from focalstack.recon.layer_tv import TV
from focalstack.recon.priors import LAYERS, PRIOR
from focalstack.recon.problem import Solver
from focalstack.recon.solvers import CG, DIRECT, FISTA, GD

#: The solvers by name, best first (measured on the rendered disks and room).
SOLVERS: dict[str, Solver] = {s.name: s for s in (TV, PRIOR, DIRECT, LAYERS, FISTA, GD, CG)}

#: What ``reconstruct`` and ``focalstack recon`` run when no solver is named.
DEFAULT_SOLVER = "prior"


def names() -> tuple[str, ...]:
    """The registered solvers' names, in registry order."""
    return tuple(SOLVERS)


def get_solver(name: str) -> Solver:
    """The record of the solver called ``name``, or a one-line refusal listing the others."""
    if name not in SOLVERS:
        raise FocalstackError(f"unknown solver {name!r} (choose from {', '.join(SOLVERS)})")
    return SOLVERS[name]


def register(solver: Solver) -> Solver:
    """Add ``solver`` to the registry (a name that is taken is refused); returns it."""
    if not isinstance(solver, Solver):
        raise FocalstackError(f"a solver is registered as a focalstack.recon.problem.Solver, got {type(solver).__name__}")
    if solver.name in SOLVERS:
        raise FocalstackError(f"a solver called {solver.name!r} is registered already")
    SOLVERS[solver.name] = solver
    return solver
