"""How many threads the toolkit's parallel parts use: the FFTs, BLAS and Dr.Jit's pool.

One setting for all three, the environment variable ``FOCALSTACK_THREADS`` (default: every
core), set by the CLI's ``--threads`` or :func:`set_thread_count`. It is an environment
variable so that the processes the toolkit starts (a study's Dask workers) inherit it; a
rendering sweep task still pins Dr.Jit to one thread per worker.
"""

from __future__ import annotations

import os
import sys

from focalstack.errors import FocalstackError

#: The environment variable that holds the thread count.
THREADS_ENV = "FOCALSTACK_THREADS"


def thread_count() -> int:
    """Threads for the FFTs, BLAS and Dr.Jit: ``FOCALSTACK_THREADS`` or, unset, the number of cores."""
    text = os.environ.get(THREADS_ENV, "").strip()
    if not text:
        return os.cpu_count() or 1
    try:
        count = int(text)
    except ValueError:
        count = 0
    if count < 1:
        raise FocalstackError(f"{THREADS_ENV} must be a positive whole number of threads, got {text!r}")
    return count


def set_thread_count(count: int | None) -> None:
    """Use ``count`` threads from now on (``None``: every core), in this process and the ones it starts.

    Applies at once to BLAS (threadpoolctl) and, when it is loaded, to Dr.Jit's pool; the
    FFTs read :func:`thread_count` at every call.
    """
    if count is None:
        os.environ.pop(THREADS_ENV, None)
    else:
        os.environ[THREADS_ENV] = str(int(count))
    apply_thread_count()


def apply_thread_count() -> None:
    """Give BLAS and (when loaded) Dr.Jit the current :func:`thread_count`."""
    from threadpoolctl import threadpool_limits

    count = thread_count()
    threadpool_limits(limits=count)
    if "drjit" in sys.modules:  # loaded by a renderer: resize its pool too
        sys.modules["drjit"].set_thread_count(count)
