"""The studies of issue 7: sweeps over solvers, planes, noise, failure modes and sampling.

Each study is one module with a :class:`~focalstack.studies.study.Study` named ``STUDY``:
its configurations (``quick`` for minutes on a laptop, the full one for ``make study``),
the sweep points, the task run per point (through :mod:`focalstack.studies.sweep`) and the report
written to ``<out>/<name>/`` (PNG plots, ``results.json``, ``summary.md``).
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any

from focalstack.errors import FocalstackError
from focalstack.output import file_set
from focalstack.studies.sweep import run_sweep

#: Study name -> module.
STUDIES = {
    "speed-accuracy": "focalstack.studies.speed_accuracy",
    "planes": "focalstack.studies.planes",
    "noise": "focalstack.studies.photon_noise",
    "stability": "focalstack.studies.stability",
    "adaptive": "focalstack.studies.adaptive_sampling",
    "scaling": "focalstack.studies.scaling",
    "design": "focalstack.studies.design",
}

#: The files of a study's report in ``out/<name>/`` (``points/`` and ``renders/`` are the sweep's own).
REPORT_FILES = ("summary.md", "results.json", "*.png")


def get_study(name: str):
    if name not in STUDIES:
        raise FocalstackError(f"unknown study {name!r} (choose from {', '.join(STUDIES)})")
    return importlib.import_module(STUDIES[name]).STUDY


def run_study(name: str, out: str | Path = "out/study", *, quick: bool = False, scheduler: str = "local",
              n_workers: int | None = None, progress: bool = True, **options: Any) -> dict[str, Any]:
    """Run (or resume) study ``name`` into ``out/<name>/`` and write its report.

    ``options`` override configuration entries (``resolution``, ``views`` ...). A study
    with a ``prepare`` step renders its data into the cache ``out/renders/`` first
    (:mod:`~focalstack.studies.renders`: reused by every study and rerun); an entry
    ``render_cache`` left ``None`` becomes ``out/<name>/renders`` (where the study keeps its own renders). Timing
    studies run on one local worker. Points that fail are reported after the report
    of the others has been written. The report's files are staged and moved into place
    together: an interrupted or failed report leaves the previous one whole.

    Returns
    -------
    dict
        ``{"directory", "summary", "ran", "skipped"}``.

    Raises
    ------
    FocalstackError
        After writing the report, when some points failed (one line naming them).
    """

    study = get_study(name)
    config = study.configure(quick, **options)
    unknown = sorted(k for k, v in options.items() if v is not None and k not in config)
    if unknown:  # a setting the study does not have would otherwise be dropped without a word
        raise FocalstackError(f"study {name!r} has no setting {', '.join(unknown)} "
                              f"(its settings: {', '.join(sorted(config))})")
    directory = Path(out) / name
    if "render_cache" in config and config["render_cache"] is None:  # the study keeps its renders in its folder
        config["render_cache"] = str(directory / "renders")
    if study.prepare is not None:  # renders shared by every point (and study), traced once before the sweep
        config["renders"] = str(Path(out) / "renders")
        config["render_data"] = study.prepare(config, Path(config["renders"]))
    if study.timing and scheduler == "local":
        n_workers = 1
    result = run_sweep(name, study.task, study.points(config), directory, scheduler=scheduler,
                       n_workers=n_workers, renders=study.renders(config), progress=progress)
    summary = {}
    if result.records:
        with file_set(directory, drop=REPORT_FILES) as stage:  # the report is replaced as one set, or not at all
            summary = study.report(config, result.table(), stage)
    if result.failures:
        raise FocalstackError(result.failure_summary())
    return {"directory": str(directory), "summary": summary, "ran": result.ran, "skipped": result.skipped}
