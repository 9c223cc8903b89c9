"""Click parameter types of the command line."""

from __future__ import annotations

import math

import click

from focalstack.checks import is_integer
from focalstack.errors import FocalstackError
from focalstack.recon import registry
from focalstack.recon.problem import MAX_LAMBDA


class Count(click.ParamType):
    """A positive integer option that also reads exact integers written as ``1e6``.

    ``--iterations 1e12`` then reaches the size checks (and their estimate) as the
    number the user meant, instead of failing as "not a valid integer".
    """

    name = "integer"

    def __init__(self, minimum: int = 1) -> None:
        self.minimum = minimum

    def convert(self, value, param, ctx):
        if is_integer(value):
            number = int(value)
        else:
            text = str(value).strip()
            try:
                number = int(text)
            except ValueError:
                try:
                    real = float(text)
                except ValueError:
                    real = math.nan
                if not (math.isfinite(real) and real == int(real)):
                    self.fail(f"{value!r} is not a whole number", param, ctx)
                number = int(real)
        if number < self.minimum:
            self.fail(f"{value!r} must be at least {self.minimum}", param, ctx)
        return number

    def __repr__(self) -> str:
        return f"Count(minimum={self.minimum})"


class SolverName(click.ParamType):
    """A solver of :data:`focalstack.recon.registry.SOLVERS`, looked up when the option is read.

    The registry is read at every use, not when the command is defined, so a solver
    registered at run time (:func:`focalstack.recon.registry.register`) is a valid choice
    and shows in the help.
    """

    name = "solver"

    def get_metavar(self, param: click.Parameter, ctx: click.Context) -> str:
        return "[" + "|".join(registry.names()) + "]"

    def convert(self, value, param, ctx):
        try:
            return registry.get_solver(str(value)).name
        except FocalstackError as exc:
            self.fail(str(exc), param, ctx)

    def shell_complete(self, ctx, param, incomplete):
        from click.shell_completion import CompletionItem

        return [CompletionItem(name) for name in registry.names() if name.startswith(incomplete)]


class RegistryHelp(click.Option):
    """An option whose help is written when it is shown, by ``help_from()``, from the solver registry."""

    def __init__(self, *args, help_from, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.help_from = help_from

    def get_help_record(self, ctx: click.Context) -> tuple[str, str] | None:
        self.help = self.help_from()
        return super().get_help_record(ctx)


def solver_help() -> str:
    """``--solver``'s help: every registered solver with its one-line summary."""
    return "; ".join(f"{s.name}: {s.summary}" for s in registry.SOLVERS.values()) + "."


def iterations_help() -> str:
    """``--iterations``' help: each iterative solver's default limit."""
    limits = ", ".join(f"{s.name} {s.iterations}" for s in registry.SOLVERS.values() if s.iterative)
    return (f"Most iterations (default {limits}; fista and cg stop at the noise level first; prior: EM steps); "
            f"not for {', '.join(s.name for s in registry.SOLVERS.values() if not s.iterative)}.")


def weight_help() -> str:
    """``--lambda``'s help: what it sets for each solver that takes a weight."""
    each = "; ".join(f"{s.name}: {s.weight_help}" for s in registry.SOLVERS.values() if s.takes_weight)
    return f"Regularisation weight, at most {MAX_LAMBDA:g}. {each}."
