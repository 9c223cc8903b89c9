"""Up-front size checks: the memory and time a request needs, refused with the estimate.

A command estimates its largest arrays (from their shapes) and its work (from a
stated rate) before it starts, and refuses in one line what cannot fit in memory
or would run for longer than :func:`time_limit`, naming the estimate and how to
proceed. The estimates are deliberately optimistic (fast rates, the main arrays
only), so a refusal means the request is hopeless, not merely slow.
"""

from __future__ import annotations

import math
import os

from focalstack.errors import FocalstackError

#: Share of the available memory one command may plan to fill: the rest is left for the
#: temporaries the estimates leave out and for the other programs on the machine.
MEMORY_SHARE = 0.5
#: Longest estimated run [hours] a command starts unless ``FOCALSTACK_MAX_HOURS`` says otherwise.
DEFAULT_MAX_HOURS = 48.0
#: Environment variable that raises (or lowers) the time limit, in hours.
MAX_HOURS_ENV = "FOCALSTACK_MAX_HOURS"

#: Traced samples per second of a Mitsuba render (LLVM, all cores): an upper bound; the
#: shipped room at 512 px traces about 1.2 M per second on two cores.
RENDER_SAMPLES_PER_SECOND = 1e7
#: Light-field samples (views x pixels) one solver iteration processes per second, per
#: channel: an upper bound; one CGLS iteration (two FFT operator passes) of a 3.8 M sample
#: light field takes about 0.3 s on two cores (1.4e7 per second).
SOLVER_SAMPLES_PER_SECOND = 1e8
#: Light-field samples the plane sweep of ``depth`` shifts per second: an upper bound
#: (a cubic-spline shift of every view per depth).
SWEEP_SAMPLES_PER_SECOND = 1e8


def available_memory() -> int | None:
    """Memory this process can fill without swapping [bytes]: ``MemAvailable`` of
    ``/proc/meminfo``, else the physical memory; ``None`` where neither is known."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):  # no sysconf (Windows): no check
        return None


def time_limit() -> float:
    """Longest run a command starts [s]: ``FOCALSTACK_MAX_HOURS`` (hours) or :data:`DEFAULT_MAX_HOURS`."""
    text = os.environ.get(MAX_HOURS_ENV)
    if text is None:
        return DEFAULT_MAX_HOURS * 3600.0
    try:
        hours = float(text)
    except ValueError:
        hours = math.nan
    if not hours > 0:
        raise FocalstackError(f"{MAX_HOURS_ENV}={text!r} must be a positive number of hours")
    return hours * 3600.0


def format_bytes(n: float) -> str:
    """``n`` bytes in decimal units: ``'11 GB'``, ``'3.2 TB'``."""
    for unit, size in (("EB", 1e18), ("PB", 1e15), ("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{n:.0f} bytes"


def format_seconds(s: float) -> str:
    """A duration in the largest sensible unit: ``'40 s'``, ``'3.5 hours'``, ``'2e+04 years'``."""
    for unit, size in (("years", 3.156e7), ("days", 86400.0), ("hours", 3600.0), ("minutes", 60.0)):
        if s >= 2 * size:
            return f"{s / size:.3g} {unit}"
    return f"{s:.3g} s"


def check_memory(nbytes: float, what: str, advice: str) -> None:
    """Refuse, in one line, a request whose arrays take more than :data:`MEMORY_SHARE` of the available memory.

    Parameters
    ----------
    nbytes : float
        Estimated peak of the request's arrays [bytes].
    what : str
        What needs it, e.g. ``"render --views 10000: the light field (78 M views of 38 x 38 px)"``.
    advice : str
        How to proceed, e.g. ``"use fewer views or --no-lightfield"``.
    """
    available = available_memory()
    if available is None:
        return
    if not nbytes <= MEMORY_SHARE * available:
        raise FocalstackError(f"{what} needs about {format_bytes(nbytes)}, more than {MEMORY_SHARE:.0%} of the "
                              f"{format_bytes(available)} of memory available: {advice}")


def check_time(seconds: float, what: str, advice: str) -> None:
    """Refuse, in one line, a request estimated to run longer than :func:`time_limit`.

    ``seconds`` is the estimate (from one of the rates above), ``what`` names the work
    and its size, ``advice`` how to make it smaller.
    """
    limit = time_limit()
    if not seconds <= limit:
        raise FocalstackError(f"{what} would take at least {format_seconds(seconds)}, over the limit of "
                              f"{format_seconds(limit)}: {advice} (or set {MAX_HOURS_ENV} to allow longer runs)")


def lightfield_samples(views: tuple[int, int] | int, resolution: tuple[int, int], margin: int) -> int:
    """Samples of a light field of ``views`` cells of ``(n_y + 2 margin) x (n_x + 2 margin)`` pixels (one channel)."""
    cells = views if isinstance(views, int) else views[0] * views[1]
    return cells * (resolution[0] + 2 * margin) * (resolution[1] + 2 * margin)


#: Light-field-sized float64 arrays a solver holds (iterate, residual, direction, spectrum).
SOLVER_COPIES = 4


def check_lightfield_memory(shape: tuple[int, ...], *, channels: int = 1, what: str = "a light field",
                            advice: str = "use fewer views or a smaller margin") -> None:
    """Refuse a light-field grid ``(n_v, n_u, g_y, g_x)`` whose solver arrays cannot fit in memory.

    A solve holds :data:`SOLVER_COPIES` float64 copies of one channel and the float32 result of
    every channel (:func:`check_memory`, the one memory rule of the package).
    """
    nv, nu, gy, gx = shape
    samples = nv * nu * gy * gx
    check_memory(samples * (8 * SOLVER_COPIES + 4 * channels),
                 f"{what} of {nv} x {nu} views of {gx} x {gy} px", advice)


