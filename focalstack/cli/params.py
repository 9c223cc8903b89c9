"""Click parameter types of the command line."""

from __future__ import annotations

import math
import os

import click

from focalstack import progress, threads
from focalstack.checks import is_integer
from focalstack.errors import FocalstackError
from focalstack.recon import registry
from focalstack.recon.problem import MAX_LAMBDA

#: Largest count any option takes: the largest integer a float64 holds exactly. Larger requests are
#: refused here, so that the size checks downstream (which estimate in floats) never overflow.
MAX_COUNT = 2**53


class Count(click.ParamType):
    """A whole-number option in ``[minimum, maximum]`` that also reads exact integers written as ``1e6``.

    ``--iterations 1e12`` then reaches the size checks (and their estimate) as the
    number the user meant, instead of failing as "not a valid integer"; anything above
    :data:`MAX_COUNT` is refused here, before any arithmetic.
    """

    name = "integer"

    def __init__(self, minimum: int = 1, maximum: int = MAX_COUNT) -> None:
        self.minimum, self.maximum = minimum, maximum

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
        if number > self.maximum:
            self.fail(f"{value!r} is too large (at most {self.maximum:.4g})", param, ctx)
        return number

    def __repr__(self) -> str:
        return f"Count(minimum={self.minimum}, maximum={self.maximum})"


class Real(click.ParamType):
    """A finite real option, optionally bounded: NaN, infinities and out-of-range values are refused here.

    Parameters
    ----------
    low, high : float or None
        Bounds; ``low`` is exclusive unless ``low_inclusive`` (``low=0``: a positive number),
        ``high`` inclusive.
    infinite : bool, default False
        Also accept ``inf`` (a far end of a working range).
    """

    name = "float"

    def __init__(self, low: float | None = None, high: float | None = None, *, low_inclusive: bool = False,
                 infinite: bool = False) -> None:
        self.low, self.high, self.low_inclusive, self.infinite = low, high, low_inclusive, infinite

    def convert(self, value, param, ctx):
        try:
            number = float(value)
        except (TypeError, ValueError):
            self.fail(f"{value!r} is not a number", param, ctx)
        if math.isnan(number) or (math.isinf(number) and not (self.infinite and number > 0)):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        if self.low is not None and not (number >= self.low if self.low_inclusive else number > self.low):
            self.fail(f"{value!r} must be {'at least' if self.low_inclusive else 'above'} {self.low:g}", param, ctx)
        if self.high is not None and math.isfinite(number) and number > self.high:
            self.fail(f"{value!r} must be at most {self.high:g}", param, ctx)
        return number

    def __repr__(self) -> str:
        return f"Real(low={self.low}, high={self.high})"


#: Bounds of a distance in metres on the command line: above a nanometre, below a light year
#: (what no optical bench or scene exceeds, and what keeps 1/distance and its square finite).
DISTANCE = Real(1e-9, 1e16)
#: An object distance [m]: a DISTANCE, or infinity (the far end of a range).
OBJECT_DISTANCE = Real(1e-9, 1e16, infinite=True)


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


# ---------------------------------------------------------------------- options every command shares
class OutputOption(click.Option):
    """``-o/--output``, which also reads the older spelling ``--out`` (left out of ``--help``)."""

    def get_help_record(self, ctx):
        shown = self.opts
        self.opts = [o for o in shown if o != "--out"]
        try:
            return super().get_help_record(ctx)
        finally:
            self.opts = shown


def output_option(*names: str, **options):
    """The option naming what a command writes (a file, a folder or a prefix): ``-o/--output``.

    ``names`` may hold the parameter's name (``"out_dir"``); ``options`` are click's.
    """
    return click.option("-o", "--output", "--out", *names, cls=OutputOption, **options)


def _quiet(ctx: click.Context, param: click.Parameter, value: bool) -> None:
    progress.set_quiet(value)
    ctx.call_on_close(lambda: progress.set_quiet(False))  # the next command of this process starts loud


def _threads(ctx: click.Context, param: click.Parameter, value: int | None) -> None:
    if value is None:
        return
    previous = os.environ.get(threads.THREADS_ENV)
    threads.set_thread_count(value)
    ctx.call_on_close(lambda: threads.set_thread_count(int(previous) if previous else None))


def common_options(command: click.Command) -> click.Command:
    """``-q/--quiet`` and ``--threads N`` on a command: every subcommand has both."""
    command = click.option("--threads", type=Count(1, 4096), expose_value=False, callback=_threads,
                           help=f"Threads for the FFTs, BLAS and Dr.Jit (default: every core, or "
                                f"${threads.THREADS_ENV}).")(command)
    return click.option("-q", "--quiet", is_flag=True, expose_value=False, callback=_quiet,
                        help="No progress output (a bar on a terminal, one line per stage in a log).")(command)


def warn(message: str) -> None:
    """One warning line on standard error, ``focalstack: warning: MESSAGE``: every command's warnings look alike."""
    click.echo(f"focalstack: warning: {message}", err=True)
