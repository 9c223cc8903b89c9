"""The written part of a study: markdown tables, the settings line, data labels, ``results.json`` and ``summary.md``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping, Sequence

from focalstack.output import write_json, write_text
from focalstack.provenance import provenance
from focalstack.recon.metrics import TRUTH_LIMITED_FACTOR
from focalstack.studies.problems import STACK_LABELS, problem_point
from focalstack.studies.renders import floor_value


def data_label(rows: Sequence[Mapping[str, Any]]) -> str:
    """What the stacks of ``rows`` (points or report rows) are: their :data:`STACK_LABELS`, in order of appearance."""
    sources = dict.fromkeys(problem_point(**r)["stack"] for r in rows)
    return "; ".join(STACK_LABELS[s] for s in sources)


def data_statement(rows: Sequence[Mapping[str, Any]]) -> str:
    """What the points of ``rows`` were computed from, per light-field source: data, sizes and sampling.

    E.g. ``"model-consistent data (no model error), analytic disks at 24 px x 7^2 views, no Monte Carlo
    sampling; ray-traced stack (model error included), disks ray traced at 24 px x 7^2 views, 16 spp (stack)"``.
    """
    parts = []
    for source in dict.fromkeys(r["source"] for r in rows):
        sub = [r for r in rows if r["source"] == source]
        scenes = ", ".join(dict.fromkeys(r["scene"] for r in sub))
        sizes = ", ".join(f"{res} px x {v}^2 views" for res, v in
                          sorted({(r["resolution"], r["views"]) for r in sub}))
        if source == "render":
            spp = "/".join(str(s) for s in sorted({r["spp"] for r in sub}))
            parts.append(f"{data_label(sub)}, {scenes} ray traced at {sizes}, {spp} spp (stack)")
        else:
            parts.append(f"{data_label(sub)}, analytic {scenes} at {sizes}, no Monte Carlo sampling")
    return "; ".join(parts)


def markdown_table(rows: Sequence[Mapping[str, Any]], columns: Sequence[str], *,
                   formats: Mapping[str, str] | None = None) -> str:
    """A GitHub markdown table of ``columns`` (``formats`` maps a column to a format spec)."""
    formats = formats or {}

    def cell(row: Mapping[str, Any], c: str) -> str:
        v = row.get(c, "")
        if v is None:
            return "-"
        if c in formats and isinstance(v, (int, float)) and not isinstance(v, bool):
            return format(v, formats[c])
        return str(v).replace("|", "\\|")

    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(cell(r, c) for c in columns) + " |" for r in rows]
    return "\n".join(lines)


def truth_limited(rows: Sequence[Mapping[str, Any]], floor: float | None,
                  keys: Sequence[str] = ("max_re",)) -> list[dict[str, Any]]:
    """``rows``, each with a ``truth_limited`` entry: those of ``keys`` within the truth-limited band.

    An error below :data:`~focalstack.recon.metrics.TRUTH_LIMITED_FACTOR` times the
    truth's own noise floor (max RE) measures the truth's Monte Carlo noise as much as
    the reconstruction: the project's rule marks it. ``"-"`` where none is, or where the
    truth is exact (``floor`` is ``None``).
    """
    def marked(row: Mapping[str, Any]) -> str:
        hits = [k for k in keys if floor is not None and isinstance(row.get(k), (int, float))
                and not isinstance(row.get(k), bool) and row[k] < TRUTH_LIMITED_FACTOR * floor]
        return ", ".join(hits) or "-"

    return [{**row, "truth_limited": marked(row)} for row in rows]


def truth_limited_sentence(floor: float | None) -> str:
    """What the ``truth_limited`` column means, with the floor's value (empty for an exact truth)."""
    if floor is None:
        return ""
    return (f"`truth_limited`: the errors below {TRUTH_LIMITED_FACTOR:g} x the truth's own noise floor (max RE "
            f"{floor:.4f}, so below {TRUTH_LIMITED_FACTOR * floor:.4f}): they are limited by the truth, not by the "
            "reconstruction; the figures shade that band.")


def write_report(directory: Path, study: str, config: Mapping[str, Any], rows: Sequence[Mapping[str, Any]],
                 summary: Mapping[str, Any], markdown: str) -> None:
    """``results.json`` (config, every row, the summary, provenance) and ``summary.md``."""
    write_json(directory / "results.json", {"study": study, "config": dict(config), "summary": dict(summary),
                                            "rows": list(rows), "provenance": provenance(study=study)})
    text = markdown.rstrip() + "\n\n" + f"_Made by `{provenance()['command']}`; every number above comes from " \
        f"`results.json` of this run (points under `points/`)._\n"
    write_text(directory / "summary.md", text)


def config_lines(config: Mapping[str, Any]) -> str:
    """The settings of a run as a compact markdown line."""
    return "Settings: " + ", ".join(f"`{k}={json.dumps(v)}`" for k, v in config.items())


def _other_planes(d: Mapping[str, Any]) -> str:
    """How the other designs of :func:`render_data_sentence`'s record get their truth: their own light fields
    (``own_truths``) or the truth resampled along the rays."""
    own = d.get("own_truths", {})
    if own:
        floors = [floor_value(d, design=design)[0] for design in d["designs"] if design != d["truth_design"]]
        seconds = sum(float(o["lightfield_seconds"] or 0.0) for o in own.values())
        return (f", {len(own)} other design(s) scored against a light field ray traced on its own reference plane "
                f"at the same spp ({seconds:.1f} s in all; their floors max RE {min(floors):.4f}-{max(floors):.4f}, "
                "each beside its own design). ")
    if any(design != d["truth_design"] for design in d["designs"]):
        return ", other designs' reference planes by resampling along the rays. "
    return ". "


def render_data_sentence(d: Mapping[str, Any]) -> tuple[str, float, str]:
    """What cached renders are (:func:`focalstack.studies.renders.describe`: ray traced, sizes, spp,
    the truth's noise floor) as a summary states them; and the floor's max RE and how it was obtained."""

    floor, method = floor_value(d)
    mean_floor, _ = floor_value(d, "mean_re")
    how = d["floor"][method]["method"]
    text = (f"Data: {d['data']}: `{d['scene']}`, {d['resolution']} x {d['resolution']} px, {d['views']} x "
            f"{d['views']} views ({d['open_views']} open); every stack at {d['stack_spp']} spp, the ground-truth "
            f"light field once at {d['lightfield_spp']} spp (rendered on the reference plane of "
            f"{d['truth_design'][0]} {d['truth_design'][1]}, {d['truth_margin']} px margin, "
            f"{d['lightfield_seconds']} s)"
            + _other_planes(d)
            + f"Truth noise floor: max RE {floor:.4f}, mean RE {mean_floor:.4f} ({method}: {how}).")
    if method == "predicted":
        text += " No second truth render was made at this size (it would cost as much as the truth)."
    return text, floor, method
