"""What every study is: a :class:`Study` (its configurations, sweep task and report).

The parts a study is made of live beside it: :mod:`~focalstack.recon.studies.problems` (scenes,
light fields, stacks, noise and the library pipeline's solve),
:mod:`~focalstack.recon.studies.analysis` (Pareto fronts, power laws) and
:mod:`~focalstack.recon.studies.reports` (tables, labels and the written report).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable


@dataclass
class Study:
    """One study: its configurations, its sweep task and its report.

    Attributes
    ----------
    name : str
    configure : callable
        ``configure(quick, **options) -> dict`` of settings (JSON types).
    points : callable
        ``points(config) -> list of dict``.
    task : callable
        The module-level sweep task ``task(point) -> dict``.
    report : callable
        ``report(config, rows, directory) -> dict`` of summary numbers; writes the
        plots and the markdown summary.
    timing : bool
        The task measures time: run it on one worker so that points do not share cores.
    prepare : callable or None
        ``prepare(config, renders) -> dict``: ray trace what the points share into the
        render cache folder ``renders`` (:mod:`~focalstack.recon.studies.renders`) before the
        sweep, once; returns what the report states about the data (under
        ``config["render_data"]``). Its points find the folder as ``config["renders"]``.
    """

    name: str
    configure: Callable[..., dict[str, Any]]
    points: Callable[[dict[str, Any]], list[dict[str, Any]]]
    task: Callable[[dict[str, Any]], dict[str, Any]]
    report: Callable[[dict[str, Any], list[dict[str, Any]], Path], dict[str, Any]]
    timing: bool = False
    prepare: Callable[[dict[str, Any], Path], dict[str, Any]] | None = None

    def renders(self, config: dict[str, Any]) -> bool:
        """Whether a configuration renders with Mitsuba (its ``scenes`` hold ``[name, source]`` pairs)."""
        return self.prepare is not None or any(source == "render" for _, source in config.get("scenes", []))
