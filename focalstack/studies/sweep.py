"""Parameter sweeps that resume: one Dask task and one JSON file per point.

A sweep is a list of *points* (JSON-serialisable dicts of parameters) and a pure,
module-level *task* function ``task(point) -> dict`` of results. Every point is
run as one task and writes ``<directory>/points/<key>.json`` atomically, ``key``
being a stable hash of the point's parameters (:func:`point_key`). A point whose
file exists is not run again, so an interrupted sweep picks up where it stopped,
and the table of results is read back from the point files in the order of the
point list, whichever order the tasks finished in.

Every record also says which code made it (:func:`code_version`: the focalstack
version and, when the package runs from a git checkout, the commit). A record made
by other code is not reused: the point is computed again (the progress output says
so once) and, until it is, left out of the results. Uncommitted edits do not change
the commit: after editing a task without committing, start a fresh sweep folder.

Schedulers
----------
``"local"`` (default)
    a ``dask.distributed.LocalCluster`` of spawned worker processes, one thread
    each, ``n_workers`` at most the number of CPU cores;
``"sync"``
    every point in this process, one after the other (tests, debugging);
an address (``"tcp://host:8786"``)
    the ``dask.distributed`` scheduler already running there; its workers must
    be able to import the task's module.

A point whose task raises is reported as a :class:`PointFailure` (its
parameters, the one-line error and the traceback, also written to
``points/<key>.error.json``) and the other points carry on; a failed point has
no result file, so the next run retries it.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import subprocess
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

from focalstack.checks import integer
from focalstack.errors import FocalstackError
from focalstack.output import json_default, output_folder, write_json
from focalstack.progress import progress_bar
from focalstack.provenance import provenance
from focalstack.render.llvm import configure

#: The scheduler names :func:`run_sweep` understands besides an address.
SCHEDULERS = ("local", "sync")

#: Hex digits of the point key (64 bits: collisions are not a concern at sweep sizes).
KEY_LENGTH = 16

Task = Callable[[dict[str, Any]], Mapping[str, Any]]


# ---------------------------------------------------------------------- points
def normalise_point(point: Mapping[str, Any]) -> dict[str, Any]:
    """The point as plain JSON types (tuples become lists, NumPy scalars numbers).

    Raises
    ------
    FocalstackError
        When the point is not a mapping with string keys, or holds something JSON
        cannot represent, or a non-finite number.
    """
    if not isinstance(point, Mapping) or not all(isinstance(k, str) for k in point):
        raise FocalstackError(f"a sweep point must be a dict with string keys, got {point!r}")
    try:
        text = json.dumps(dict(point), sort_keys=True, default=json_default, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise FocalstackError(f"sweep point {point!r} is not JSON-serialisable: {exc}") from None
    return json.loads(text)


def point_key(point: Mapping[str, Any]) -> str:
    """Stable hash of a point's parameters: SHA-256 of its canonical JSON, shortened.

    Canonical means sorted keys, no whitespace and Python's shortest round-trip
    float repr, so the key depends on the values only, not on the dict order or
    the process; ``1`` and ``1.0`` are different points.
    """
    text = json.dumps(normalise_point(point), sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()[:KEY_LENGTH]


def describe_point(point: Mapping[str, Any]) -> str:
    """``a=1, b=x`` in the point's key order (normalised points have sorted keys)."""
    return ", ".join(f"{k}={v}" for k, v in point.items())


#: Failed points named in :meth:`SweepResult.failure_summary` (the rest are counted).
FAILURES_SHOWN = 3


def code_version() -> dict[str, str | None]:
    """``{"focalstack": version, "commit": git HEAD}`` of the code running now (``None`` where unknown).

    The commit is read only when this module is a tracked file of a git checkout (an
    editable install); an installed copy has none. Computed once per process.
    """
    return dict(_code_version())


@functools.lru_cache(maxsize=1)
def _code_version() -> dict[str, str | None]:
    from importlib import metadata

    try:
        version = metadata.version("focalstack")
    except metadata.PackageNotFoundError:
        version = None
    here = Path(__file__).resolve()

    def git(*args: str) -> str | None:
        try:
            done = subprocess.run(["git", "-C", str(here.parent), *args], capture_output=True, text=True, timeout=10)
        except (OSError, subprocess.SubprocessError):
            return None
        return done.stdout.strip() if done.returncode == 0 else None

    tracked = git("ls-files", "--error-unmatch", here.name) is not None
    return {"focalstack": version, "commit": git("rev-parse", "HEAD") if tracked else None}


def is_current(record: Mapping[str, Any]) -> bool:
    """Whether a point record was made by the code running now (records without ``code`` were not)."""
    return record.get("code") == code_version()


# ---------------------------------------------------------------------- results
@dataclass(frozen=True)
class PointFailure:
    """A point whose task raised.

    Attributes
    ----------
    key : str
        The point key.
    point : dict
        Its parameters.
    error : str
        ``ExceptionType: message`` on one line.
    traceback : str
        The formatted traceback from the worker.
    """

    key: str
    point: dict[str, Any]
    error: str
    traceback: str

    def __str__(self) -> str:
        return f"point {self.key} ({describe_point(self.point)}): {self.error}"


@dataclass
class SweepResult:
    """What :func:`run_sweep` did and found.

    Attributes
    ----------
    name : str
        The sweep's name.
    directory : Path
        Where its point files live (``directory/points``).
    records : list of dict
        One record per finished point, in the order of the point list:
        ``{"key", "point", "result", "elapsed_s", "code", "provenance"}``.
    failures : list of PointFailure
        Points whose task raised in this run, in the order of the point list.
    ran, skipped : int
        Points computed in this run, and points found already done.
    stale : int
        Of ``ran``, the points whose earlier record was made by other code (:func:`code_version`).
    """

    name: str
    directory: Path
    records: list[dict[str, Any]]
    failures: list[PointFailure] = field(default_factory=list)
    ran: int = 0
    skipped: int = 0
    stale: int = 0

    def table(self) -> list[dict[str, Any]]:
        """One flat row per finished point: its parameters, then its results."""
        return table_rows(self.records)

    def failure_summary(self) -> str:
        """One line naming every failed point, empty when none failed."""
        if not self.failures:
            return ""
        total = len(self.records) + len(self.failures)
        shown = "; ".join(str(f) for f in self.failures[:FAILURES_SHOWN])
        more = len(self.failures) - FAILURES_SHOWN
        if more > 0:
            shown += f"; and {more} more (points/*.error.json)"
        return (f"sweep {self.name!r}: {len(self.failures)} of {total} points failed (the other results are "
                f"saved under {self.directory / 'points'}; rerun to retry): {shown}")


def table_rows(records: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Flatten point records into rows ``{**point, **result}``.

    Raises
    ------
    FocalstackError
        When a result reuses a parameter's name (the row would be ambiguous).
    """
    rows = []
    for record in records:
        clash = sorted(set(record["point"]) & set(record["result"]))
        if clash:
            raise FocalstackError(f"point {record['key']}: result key {clash[0]!r} is also a parameter name")
        rows.append({**record["point"], **record["result"]})
    return rows


def points_dir(directory: str | os.PathLike) -> Path:
    return Path(directory) / "points"


def point_path(directory: str | os.PathLike, key: str) -> Path:
    return points_dir(directory) / f"{key}.json"


def read_record(path: str | os.PathLike) -> dict[str, Any]:
    """Read one point file and check its shape."""
    path = Path(path)
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise FocalstackError(f"{path}: not a readable sweep point file: {exc}") from None
    if not isinstance(record, dict) or not {"key", "point", "result"} <= set(record):
        raise FocalstackError(f"{path}: not a sweep point file (needs key, point and result)")
    if record["key"] != path.stem or point_key(record["point"]) != record["key"]:
        raise FocalstackError(f"{path}: its key does not match its parameters (file renamed or edited?)")
    return record


def load_records(directory: str | os.PathLike, points: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The current records of the finished ``points``, in the order of ``points``.

    Missing points and records made by other code (:func:`is_current`) are left out.
    """
    records = []
    for point in points:
        path = point_path(directory, point_key(point))
        if path.is_file():
            record = read_record(path)
            if is_current(record):
                records.append(record)
    return records


# ---------------------------------------------------------------------- running one point
def pin_drjit_threads(threads: int = 1) -> None:
    """Limit Dr.Jit's thread pool (after pointing Dr.Jit at a usable libLLVM).

    Rendering tasks call this so that ``n_workers`` renders share the cores
    instead of each spawning a pool the size of the machine.
    """

    configure()  # before Dr.Jit loads
    import drjit as dr

    dr.set_thread_count(int(threads))


def _task_name(task: Task) -> str:
    return f"{getattr(task, '__module__', '?')}:{getattr(task, '__qualname__', repr(task))}"


def run_point(task: Task, point: dict[str, Any], directory: str, sweep: str, renders: bool = False,
              threads: int = 1, code: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Run ``task(point)`` and write its record; what every worker executes.

    ``code`` is the driver's :func:`code_version`, stamped on the record: a sweep's
    records say which code launched it, also when a spawned worker starts after a
    commit made while the sweep runs (default: this process's version).

    Returns ``{"key", "ok": True, "record"}`` or, when the task raises,
    ``{"key", "ok": False, "error", "traceback"}`` (also written to
    ``points/<key>.error.json``). Never raises for a failing task, so one bad
    point cannot take the others down.
    """
    key = point_key(point)
    error_path = points_dir(directory) / f"{key}.error.json"
    start = time.perf_counter()
    try:
        if renders:
            pin_drjit_threads(threads)
        result = task(dict(point))
        if not isinstance(result, Mapping):
            raise TypeError(f"the task returned {type(result).__name__}, not a dict of results")
        result = normalise_point(result)  # JSON types now, so a result that cannot be stored fails here
    except Exception as exc:  # noqa: BLE001 (reported per point; the sweep goes on)
        message = f"{type(exc).__name__}: {exc}".replace("\n", " ")
        trace = traceback.format_exc()
        write_json(error_path, {"key": key, "point": point, "error": message, "traceback": trace,
                                "provenance": provenance(sweep=sweep, task=_task_name(task))})
        return {"key": key, "ok": False, "error": message, "traceback": trace}
    record = {"key": key, "point": point, "result": result, "elapsed_s": time.perf_counter() - start,
              "code": dict(code) if code is not None else code_version(),
              "provenance": provenance(sweep=sweep, task=_task_name(task), pid=os.getpid())}
    write_json(point_path(directory, key), record)
    error_path.unlink(missing_ok=True)
    return {"key": key, "ok": True, "record": record}


# ---------------------------------------------------------------------- the sweep
def _progress(total: int, name: str, enabled: bool):
    return progress_bar(total=total, desc=name, unit="point", enabled=enabled)


def _local_workers(n_workers: int | None) -> int:
    """Worker processes of a local cluster: ``min(2, cores)`` by default, at most the cores."""
    cores = os.cpu_count() or 1
    workers = min(cores, 2) if n_workers is None else n_workers
    return integer(f"n_workers (this machine has {cores} CPU cores)", workers, minimum=1, maximum=cores)


def _client(scheduler: str, n_workers: int | None):
    """A ``dask.distributed`` client and the cluster it owns (``None`` for a remote scheduler)."""
    import dask
    from distributed import Client, LocalCluster

    if scheduler != "local":
        try:
            return Client(scheduler, timeout="10s"), None
        except (OSError, TimeoutError, ValueError) as exc:
            raise FocalstackError(f"cannot reach the Dask scheduler at {scheduler!r}: {exc}") from None
    workers = _local_workers(n_workers)
    # Spawned processes: a forked worker would inherit Dr.Jit's and the FFT's thread pools in a bad state.
    with dask.config.set({"distributed.worker.multiprocessing-method": "spawn"}):
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=":0")  # any free port: no clash with a running cluster
    return Client(cluster), cluster


def run_sweep(name: str, task: Task, points: Sequence[Mapping[str, Any]], directory: str | os.PathLike, *,
              scheduler: str = "local", n_workers: int | None = None, renders: bool = False, threads: int = 1,
              progress: bool = True) -> SweepResult:
    """Run every point of a sweep that has no result file yet.

    Parameters
    ----------
    name : str
        Sweep name (progress bar, provenance, messages).
    task : callable
        ``task(point) -> dict`` of JSON-serialisable results; a module-level
        function, so that worker processes can import it, and pure: the same
        point gives the same result (timings aside).
    points : sequence of dict
        The parameters of each point; no two may be equal.
    directory : path
        Sweep folder; point files go to ``directory/points/<key>.json``.
    scheduler : {"local", "sync"} or str, keyword-only
        See the module docstring; any other string is a scheduler address.
    n_workers : int or None, keyword-only
        Worker processes of the local cluster (default ``min(2, cores)``).
    renders : bool, keyword-only
        The task renders with Mitsuba: pin Dr.Jit to ``threads`` threads in the task.
    threads : int, keyword-only
        Dr.Jit threads per rendering task.
    progress : bool, keyword-only
        Report progress as points finish (:func:`focalstack.progress.progress_bar`).

    Returns
    -------
    SweepResult
        Records of all finished points (this run's and earlier ones) in point order,
        and this run's failures.

    Raises
    ------
    FocalstackError
        For duplicate or non-JSON points, an unknown scheduler or one that
        cannot be reached. A failing task does not raise: see ``failures``.
    """
    if not callable(task):
        raise FocalstackError(f"sweep {name!r}: the task must be callable, got {task!r}")
    normal = [normalise_point(p) for p in points]
    keys = _unique_keys(name, normal)
    _check_scheduler(scheduler, n_workers)
    directory = Path(directory)
    output_folder(points_dir(directory))
    todo, stale = _todo(directory, normal, keys)
    if stale and progress:
        print(f"sweep {name!r}: {stale} saved point(s) were made by other code (now {code_version()}); "
              f"computing them again", file=sys.stderr)
    args = (str(directory), name, renders, threads, code_version())
    outcomes: dict[str, dict[str, Any]] = {}
    if todo and scheduler == "sync":
        outcomes = _run_here(task, todo, args, name=name, progress=progress)
    elif todo:
        outcomes = _run_on_dask(task, todo, args, name=name, scheduler=scheduler, n_workers=n_workers,
                                progress=progress)
    failures = [PointFailure(k, p, outcomes[k]["error"], outcomes[k]["traceback"])
                for p, k in zip(normal, keys) if k in outcomes and not outcomes[k]["ok"]]
    return SweepResult(name, directory, load_records(directory, normal), failures,
                       ran=len(todo), skipped=len(normal) - len(todo), stale=stale)


def _unique_keys(name: str, normal: Sequence[dict[str, Any]]) -> list[str]:
    """The key of every normalised point, refusing two equal points."""
    keys = [point_key(p) for p in normal]
    seen: dict[str, int] = {}
    for i, key in enumerate(keys):
        if key in seen:
            raise FocalstackError(f"sweep {name!r}: points {seen[key]} and {i} are the same ({describe_point(normal[i])})")
        seen[key] = i
    return keys


def _check_scheduler(scheduler: str, n_workers: int | None) -> None:
    """Refuse an unknown scheduler, or a local worker count the machine cannot give, before any folder exists."""
    if scheduler not in SCHEDULERS and "://" not in str(scheduler):
        raise FocalstackError(f"unknown scheduler {scheduler!r}: use local, sync or an address like tcp://host:8786")
    if scheduler == "local":
        _local_workers(n_workers)  # refuse before creating any folder


def _todo(directory: Path, normal: Sequence[dict[str, Any]], keys: Sequence[str]) -> tuple[list[dict[str, Any]], int]:
    """The points without a current record, and how many of them have a record made by other code."""
    done = {k for k in keys if point_path(directory, k).is_file()}
    current = {record["key"] for record in load_records(directory, [p for p, k in zip(normal, keys) if k in done])}
    todo = [p for p, k in zip(normal, keys) if k not in current]
    return todo, len(done - current)


def _run_here(task: Task, todo: Sequence[dict[str, Any]], args: tuple, *, name: str,
              progress: bool) -> dict[str, dict[str, Any]]:
    """Run the points one after the other in this process; the outcome of each, by key."""
    outcomes: dict[str, dict[str, Any]] = {}
    with _progress(len(todo), name, progress) as bar:
        for point in todo:
            outcome = run_point(task, point, *args)
            outcomes[outcome["key"]] = outcome
            bar.update()
    return outcomes


def _quiet_shutdown() -> None:
    """In a worker: nothing logged about the cluster's shutdown.

    Not the tasks an interruption cancels (``distributed.worker.state_machine`` warns of each) and not a
    heartbeat that meets the closed scheduler (``distributed.worker`` logs an error with its traceback: about
    one interrupted run in five, measured by ``test_an_interrupted_study_says_one_line``, and now and then
    after a run that finished: CI's fuzz of ``study --resolution``). Every outcome was collected before.
    """
    import logging

    logging.getLogger("distributed").setLevel(logging.CRITICAL)


def _quiet(client) -> None:
    """Run :func:`_quiet_shutdown` on every worker still reachable (one that died has nothing to say)."""
    try:
        client.run(_quiet_shutdown)
    except Exception:  # noqa: BLE001 (a worker lost or a scheduler closing: nothing left to silence)
        pass


def _run_on_dask(task: Task, todo: Sequence[dict[str, Any]], args: tuple, *, name: str, scheduler: str,
                 n_workers: int | None, progress: bool) -> dict[str, dict[str, Any]]:
    """Run the points as Dask tasks (a local cluster or a scheduler's); the outcome of each, by key."""
    from distributed import as_completed

    outcomes: dict[str, dict[str, Any]] = {}
    client, cluster = _client(scheduler, n_workers)
    try:
        futures = {client.submit(run_point, task, point, *args, key=f"{name}-{key}", pure=False): key
                   for point, key in ((p, point_key(p)) for p in todo)}
        with _progress(len(todo), name, progress) as bar:
            for future in as_completed(futures):
                try:
                    outcome = future.result()
                except Exception as exc:  # noqa: BLE001 (a worker died: KilledWorker, lost connection ...)
                    outcome = {"key": futures[future], "ok": False, "traceback": "",
                               "error": f"{type(exc).__name__}: {exc}".replace("\n", " ")}
                outcomes[outcome["key"]] = outcome
                bar.update()
    finally:
        if cluster is not None:  # our own workers: their shutdown is not worth a log line
            _quiet(client)
        client.close()
        if cluster is not None:
            cluster.close()
    return outcomes
