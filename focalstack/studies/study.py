"""What every study is: a :class:`Study` (its configurations, sweep task and report).

The parts a study is made of live beside it: :mod:`~focalstack.studies.problems` (scenes,
light fields, stacks, noise and the library pipeline's solve),
:mod:`~focalstack.studies.analysis` (Pareto fronts, power laws) and
:mod:`~focalstack.studies.summary` (tables, labels and the written report).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

from focalstack import scenes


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
        render cache folder ``renders`` (:mod:`~focalstack.studies.renders`) before the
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


def study_scene(scene: str, *, resolution: int, views: int, planes: int | None = None, rule: str | None = None,
                layers: int | None = None, overrides: Sequence[str] = ()):
    """A shipped scene at study size: ``resolution`` pixels and ``views`` views per side, same optics.

    ``planes``, ``rule`` and ``layers`` replace the scene's placement table (its planes
    must be a placement rule, as in the shipped scenes).
    """
    extra = [f"camera.planes.{k}={json.dumps(v)}"
             for k, v in (("count", planes), ("rule", rule), ("layers", layers)) if v is not None]
    return scenes.load_scene(scene, [*extra, *overrides], resolution=resolution, views=views)
