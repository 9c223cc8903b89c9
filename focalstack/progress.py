"""Progress on long work: a bar on a terminal, one line per stage in files and pipes, nothing when quiet.

Every long loop of the toolkit reports through :func:`progress_bar`, which returns an object
with tqdm's interface (iteration, ``update``, ``set_postfix_str``, ``close``, a context
manager). Where stderr is a terminal it is a tqdm bar that clears itself when done; where
stderr is a file or a pipe (a log, CI, ``| tee``) it prints one line when the stage ends,
``recon (prior): 12 iterations in 5.3 s``, with no carriage returns; when the run is quiet
(the CLI's ``-q/--quiet``, :func:`set_quiet`, or tqdm's own ``TQDM_DISABLE=1``) it prints
nothing. A stage that fails prints nothing either: the error's one line stays the last word.
"""

from __future__ import annotations

import os
import sys
import time
from typing import Any, Iterable, Iterator

_state = {"quiet": False}


def set_quiet(quiet: bool) -> None:
    """Silence (or restore) every progress report of this process."""
    _state["quiet"] = bool(quiet)


def is_quiet() -> bool:
    """Whether progress is silenced (:func:`set_quiet` or ``TQDM_DISABLE``)."""
    return _state["quiet"] or os.environ.get("TQDM_DISABLE", "").lower() in ("1", "true", "yes")


class StageLine:
    """tqdm's interface without a bar: one line on stderr when the stage ends, ``desc: n unit in t``.

    For files and pipes, where a bar's carriage returns become hundreds of lines.
    """

    def __init__(self, iterable: Iterable[Any] | None = None, *, total: float | None = None, desc: str = "",
                 unit: str = "it") -> None:
        self.iterable = iterable
        self.total = total
        self.desc = desc
        self.unit = unit
        self.n = 0
        self.postfix = ""
        self._start = time.perf_counter()
        self._closed = False

    def __iter__(self) -> Iterator[Any]:
        for item in self.iterable:
            yield item
            self.n += 1
        self.close()

    def __enter__(self) -> StageLine:
        return self

    def __exit__(self, kind, value, trace) -> None:
        if kind is None:
            self.close()
        else:  # the error's own line is what the user reads
            self._closed = True

    def update(self, n: float = 1) -> None:
        self.n += n

    def set_postfix_str(self, text: str = "", refresh: bool = True) -> None:
        self.postfix = str(text)

    def set_description(self, desc: str | None = None, refresh: bool = True) -> None:
        self.desc = desc or ""

    def refresh(self) -> None:
        """Nothing to redraw: the line is printed once, at the end."""

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        count = f"{self.n:g}" if self.total is None or self.n == self.total else f"{self.n:g} of {self.total:g}"
        seconds = time.perf_counter() - self._start
        unit = self.unit if self.n == 1 or self.unit.endswith("s") else f"{self.unit}s"
        postfix = f" ({self.postfix})" if self.postfix else ""
        print(f"{self.desc}: {count} {unit} in {seconds:.1f} s{postfix}", file=sys.stderr, flush=True)


def progress_bar(iterable: Iterable[Any] | None = None, *, total: float | None = None, desc: str = "",
                 unit: str = "it", enabled: bool = True, **options: Any):
    """A progress report for one stage of work: a tqdm bar, a :class:`StageLine`, or a silent tqdm.

    Parameters
    ----------
    iterable : iterable, optional
        What the stage loops over (else call ``update`` on the result).
    total : float, optional
        Steps of the stage (default ``len(iterable)`` where it has one).
    desc, unit : str, keyword-only
        The stage's name and what a step is (``"view"``, ``"sample"``).
    enabled : bool, keyword-only
        ``False`` silences this stage alone.
    options
        Further tqdm options for the terminal bar (``unit_scale``, ``bar_format``).
    """
    from tqdm import tqdm

    if total is None and hasattr(iterable, "__len__"):
        total = len(iterable)
    if not enabled or is_quiet():
        return tqdm(iterable, total=total, disable=True)
    if sys.stderr.isatty():
        return tqdm(iterable, total=total, desc=desc, unit=unit, leave=False, **options)
    return StageLine(iterable, total=total, desc=desc, unit=unit)
