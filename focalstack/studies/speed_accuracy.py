"""``speed-accuracy``: reconstruction time against maximum refocusing error, for every solver.

Each point is one solver with one data weighting on one scene, solved through the
library's pipeline (:func:`focalstack.studies.problems.solve`: the weighted problem of
:func:`focalstack.recon.reconstruct.problem` and
:func:`~focalstack.recon.reconstruct.solve_problem`) with every parameter chosen from the
data, as ``focalstack recon`` does. Its maximum refocusing error is recorded after every
iteration, so each run draws a curve of time against error; its time includes the
solver's own precomputation (the Gram eigen-decomposition of ``direct``, ``prior`` and
``layers``, the weight choice), not the scoring. Every solver runs with the default
weighting, and ``gd`` also with ``none`` and ``paper`` to show what the weighting does.
The trivial baseline (every view ``S_ref / w_ref``,
:func:`~focalstack.recon.reconstruct.trivial_lightfield`) is a row and a line on every
chart. The Pareto front (no other point, of any curve, both faster and more accurate)
runs over every iteration of every curve and the baseline.

Analytic scenes are solved from model-consistent data (the stack synthesised by the
operator the solvers invert: no model error); rendered scenes from their ray-traced
stack (model error and Monte Carlo noise included), as each report says, with the
truth ray traced once at its own spp into the render cache shared with the other
studies (:mod:`focalstack.studies.renders`) and its noise floor stated beside the
errors. The full configuration runs the shipped ``disks`` (301 px, 11 x 11 views) and
``room`` (512 px, 9 x 9 views) at their own sizes; there a sweep of 25 refocused
depths costs several iterations, so the curves are scored after the sparse iterations
of :func:`~focalstack.studies.problems.sparse_iteration` (and the last).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from focalstack.plotting import mark_truth_floor, new_figure, save_figure
from focalstack.recon.metrics import TRUTH_LIMITED_FACTOR
from focalstack.recon.reconstruct import DEFAULT_WEIGHTING, trivial_lightfield
from focalstack.studies.analysis import pareto_front
from focalstack.studies.problems import make_problem, problem_point, render_spec, solve
from focalstack.studies.renders import prepare as prepare_renders
from focalstack.studies.renders import truth_design
from focalstack.studies.study import Study
from focalstack.studies.summary import (
    config_lines,
    data_label,
    markdown_table,
    render_data_sentence,
    truth_limited,
    truth_limited_sentence,
    write_report,
)

NAME = "speed-accuracy"
COLOURS = {"prior": "tab:purple", "direct": "tab:blue", "layers": "tab:cyan", "fista": "tab:olive",
           "gd": "tab:green", "cg": "tab:orange", "tv": "tab:red", "trivial": "k"}
LINES = {DEFAULT_WEIGHTING: "-", "paper": "--", "none": ":"}

#: The runs of every configuration: each solver with the default weighting, gd with the other two.
RUNS = [[s, DEFAULT_WEIGHTING] for s in ("prior", "direct", "layers", "fista", "gd", "cg")] + \
    [["gd", "paper"], ["gd", "none"]]


def configure(quick: bool, **options: Any) -> dict[str, Any]:
    """Scenes are ``[name, source]`` at the configuration's ``resolution`` and ``views``, or
    ``[name, source, resolution, views]`` (full: the shipped sizes); rendered ones come from the cache,
    stacks at ``spp``, truths at ``lightfield_spp``, their noise floor ``floor`` (per scene name or one
    for all: ``"measured"`` by a second render, ``"predicted"`` from pilots)."""
    config = {
        "scenes": [["disks", "analytic"], ["disks", "render"], ["room", "render"]] if quick else
        [["disks", "render", 301, 11], ["room", "render", 512, 9]],
        "resolution": 32, "views": 7, "supersample": 2,
        "spp": 16 if quick else 32, "lightfield_spp": 32, "render_seed": 0,
        "floor": "measured" if quick else {"disks": "measured", "room": "predicted"},
        "curve": "every" if quick else "sparse",
        "runs": RUNS if quick else RUNS + [["tv", DEFAULT_WEIGHTING]],
    }
    config.update({k: v for k, v in options.items() if v is not None and k in config})
    return config


def _scene_points(config: dict[str, Any]) -> list[dict[str, Any]]:
    """The problem point of every scene of ``config`` (cached renders: the truth's own design)."""
    out = []
    for scene, source, *size in config["scenes"]:
        resolution, views = size if size else (config["resolution"], config["views"])
        keys = dict(scene=scene, source=source, resolution=resolution, views=views,
                    supersample=config["supersample"], spp=config["spp"])
        if source == "render":
            keys |= {"lightfield_spp": config["lightfield_spp"], "render_seed": config["render_seed"],
                     "renders": config.get("renders")}
            rule, count = truth_design(render_spec(keys))
            keys |= {"rule": rule, "planes": count}
        out.append(problem_point(**keys))
    return out


def prepare(config: dict[str, Any], renders: Path) -> dict[str, Any]:
    """Each rendered scene's truth and stack, ray traced into the cache (once); what the report says of them."""
    floors = config["floor"]
    out = {}
    for p in _scene_points({**config, "renders": str(renders)}):
        if p["source"] == "render":
            floor = floors if isinstance(floors, str) else floors.get(p["scene"], "predicted")
            out[p["scene"]] = prepare_renders(renders, render_spec(p), [(p["rule"], p["planes"])], floor=floor)
    return out


def points(config: dict[str, Any]) -> list[dict[str, Any]]:
    out = []
    for base in _scene_points(config):
        base = {**base, "curve": config["curve"]}
        out.append({**base, "solver": "trivial", "weighting": "-"})
        out += [{**base, "solver": s, "weighting": w} for s, w in config["runs"]]
    return out


def label(row: dict[str, Any]) -> str:
    return "trivial" if row["solver"] == "trivial" else f"{row['solver']} ({row['weighting']})"


def task(point: dict[str, Any]) -> dict[str, Any]:
    """Solve one point once (cold: its precomputation included) and score it after every iteration."""
    problem = make_problem(point)
    if point["solver"] == "trivial":
        start = time.perf_counter()
        x = trivial_lightfield(problem.focal_stack, margin=problem.operator.margin).data
        seconds = time.perf_counter() - start
        re = problem.refocusing_error(x)
        return {"seconds": seconds, "setup_seconds": seconds, "iterations": 0, "max_re": re["max_re"],
                "mean_re": re["mean_re"], "time": [seconds], "max_re_curve": [re["max_re"]], "settings": {},
                "warnings": []}
    run = solve(problem, point["solver"], weighting=point["weighting"], curve=point.get("curve", "every"))
    history = run["history"]
    return {"seconds": run["seconds"], "setup_seconds": run["setup_seconds"], "iterations": history.iterations,
            "max_re": run["max_re"], "mean_re": problem.refocusing_error(run["x"])["mean_re"], "time": run["time"],
            "max_re_curve": run["max_re_curve"], "settings": history.settings,
            "warnings": list(history.notes.get("warnings", []))}


def curve_points(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Every scored (run, iteration) of ``rows``: a solver could stop at any of them."""
    return [{"run": label(r), "iteration": k + 1 if r["solver"] != "trivial" else 0, "seconds": t, "max_re": e}
            for r in rows for k, (t, e) in enumerate(zip(r["time"], r["max_re_curve"])) if e is not None]


def time_to_reach(front: list[dict[str, Any]], trivial: dict[str, Any] | None,
                  fractions: tuple[float, ...] = (1.0, 0.8, 0.6, 0.5, 0.4, 0.3, 0.25, 0.2)) -> list[dict[str, Any]]:
    """For max RE targets (``fractions`` of the trivial baseline's): the first Pareto point at or below each.

    The front is sorted by time with falling error, so its first point below a target is
    the fastest way any run reaches it.
    """
    if trivial is None:
        return []
    out = []
    for f in fractions:
        target = f * trivial["max_re"]
        first = next((p for p in front if p["max_re"] <= target), None)
        if first is not None:
            out.append({"max_re_target": target, "fraction_of_trivial": f, **first})
    return out


def report(config: dict[str, Any], rows: list[dict[str, Any]], directory: Path) -> dict[str, Any]:
    summary: dict[str, Any] = {}
    md = _intro_lines(config)
    keys = list(dict.fromkeys((r["scene"], r["source"]) for r in rows))
    for scene, source in keys:
        sub = [r for r in rows if (r["scene"], r["source"]) == (scene, source)]
        summary[f"{scene}-{source}"], lines = _report_scene(config, scene, source, sub, directory)
        md += lines
    md.append("`over_trivial`: max RE over the trivial baseline's (below 1: the reconstruction beats doing nothing). "
              "Points never share cores (one worker process).")
    write_report(directory, NAME, config, rows, summary, "\n".join(md))
    return summary


def _intro_lines(config: dict[str, Any]) -> list[str]:
    """The report's title, configuration and what every run and curve is."""
    return ["# Speed against accuracy\n", config_lines({k: v for k, v in config.items()
                                                       if k not in ("render_data", "renders")}), "",
            "Every solver with its data-chosen parameters (as `focalstack recon`), the default weighting "
            f"`{DEFAULT_WEIGHTING}`, and `gd` also with `paper` and `none`. Times: one worker, the solver's "
            "precomputation included, scoring excluded; each curve is the max RE after "
            + ("every iteration" if config["curve"] == "every" else
               "iterations 1, 2, 3, 4, 6, 8, 12, 16, 24 ... and the last") + ".\n"]


def _report_scene(config: dict[str, Any], scene: str, source: str, sub: list[dict[str, Any]],
                  directory: Path) -> tuple[dict[str, Any], list[str]]:
    """Mark the Pareto runs of one scene's rows, draw its chart; return its summary entry and report lines."""
    name = f"{scene}-{source}"
    data = data_label(sub)
    size = f"{sub[0]['resolution']} x {sub[0]['resolution']} px, {sub[0]['views']} x {sub[0]['views']} views"
    sentence, floor = _data_sentence(config, scene, source, sub, size)
    trivial = next((r for r in sub if r["solver"] == "trivial"), None)
    everything = curve_points(sub)
    front = _mark_pareto(sub, everything, trivial)
    _plot_curves(sub, front, floor, directory / f"pareto_{name}.png", title=f"{scene} ({source}): {size}",
                 data=data)
    entry = _scene_entry(sub, everything, front, trivial, data=data, sentence=sentence, floor=floor)
    return entry, _scene_lines(scene, source, sub, entry, trivial, data=data, sentence=sentence)


def _data_sentence(config: dict[str, Any], scene: str, source: str, sub: list[dict[str, Any]],
                   size: str) -> tuple[str, float | None]:
    """The sentence on where a scene's data come from, and its truth's noise floor (max RE; none if exact)."""
    floor = None
    if source == "render" and scene in config.get("render_data", {}):
        sentence, floor, _ = render_data_sentence(config["render_data"][scene])
    else:
        sentence = (f"Data: synthesised: the closed-form light field of `{scene}` ({size}, supersampled "
                    f"{sub[0]['supersample']}x) and its stack W A L, model-consistent; the truth is exact "
                    "(no noise floor)." if source == "analytic" else f"Data: ray traced in this process ({size}).")
    return sentence, floor


def _mark_pareto(sub: list[dict[str, Any]], everything: list[dict[str, Any]],
                 trivial: dict[str, Any] | None) -> list[dict[str, Any]]:
    """The Pareto front of every curve point; marks each row ``pareto`` and sets its ``over_trivial``."""
    front = [everything[i] for i in pareto_front([p["seconds"] for p in everything],
                                                 [p["max_re"] for p in everything])]
    finals = {(p["run"], p["iteration"]) for p in front}
    for r in sub:
        r["pareto"] = (label(r), r["iterations"]) in finals
        r["over_trivial"] = r["max_re"] / trivial["max_re"] if trivial else None
    return front


def _plot_curves(sub: list[dict[str, Any]], front: list[dict[str, Any]], floor: float | None, path: Path, *,
                 title: str, data: str) -> None:
    """Write one scene's chart: each run's curve of time against max RE, the baseline, the front, the floor."""
    fig = new_figure(7, 5)
    ax = fig.add_subplot(1, 1, 1)
    for r in sub:
        if r["solver"] == "trivial":
            ax.axhline(r["max_re"], color="k", lw=0.8, ls="-.")
            ax.scatter([r["seconds"]], [r["max_re"]], color="k", marker="s", s=30, label="trivial baseline")
            continue
        colour = COLOURS.get(r["solver"], "tab:gray")
        scored = [(t, e) for t, e in zip(r["time"], r["max_re_curve"]) if e is not None]
        ax.plot(*zip(*scored), LINES.get(r["weighting"], "-"), color=colour, lw=1)
        ax.scatter([r["seconds"]], [r["max_re"]], color=colour, s=25, label=label(r))
    ax.plot([p["seconds"] for p in front], [p["max_re"] for p in front], "k--", lw=0.8, alpha=0.6,
            label="Pareto front")
    ax.set_xscale("log")
    ax.set_yscale("log")
    mark_truth_floor(ax, floor, limited_factor=TRUTH_LIMITED_FACTOR)
    ax.set_xlabel("reconstruction time [s]")
    ax.set_ylabel("maximum refocusing error")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, title=data, title_fontsize=7, ncol=2)
    save_figure(fig, path)


def _best(sub: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The solved run (not the baseline) with the lowest max RE, if any."""
    solved = [r for r in sub if r["solver"] != "trivial"]
    return min(solved, key=lambda r: r["max_re"]) if solved else None


def _gd25(sub: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The ``gd`` run with the default weighting (25 iterations), if any."""
    return next((r for r in sub if r["solver"] == "gd" and r["weighting"] == DEFAULT_WEIGHTING), None)


def _scene_entry(sub: list[dict[str, Any]], everything: list[dict[str, Any]], front: list[dict[str, Any]],
                 trivial: dict[str, Any] | None, *, data: str, sentence: str, floor: float | None) -> dict[str, Any]:
    """One scene's summary: data, front, time to reach each target, every run, the baseline, best and gd."""
    best, gd25 = _best(sub), _gd25(sub)
    entry: dict[str, Any] = {"data": data, "data_sentence": sentence, "floor_max_re": floor, "pareto": front,
                             "time_to_reach": time_to_reach(front, trivial),
                             "runs": {label(r): {k: r[k] for k in ("seconds", "iterations", "max_re",
                                                                   "over_trivial")} for r in sub}}
    if trivial is not None:
        entry["trivial"] = {"seconds": trivial["seconds"], "max_re": trivial["max_re"]}
    if best is not None:
        entry["best"] = {"run": label(best), "seconds": best["seconds"], "max_re": best["max_re"],
                         "over_trivial": best["over_trivial"]}
    if gd25 is not None:
        entry["gd25"] = {"seconds": gd25["seconds"], "max_re": gd25["max_re"]}
        fastest = min((p for p in everything if p["max_re"] <= gd25["max_re"]), key=lambda p: p["seconds"])
        entry["fastest_at_gd25_accuracy"] = fastest
        entry["speedup_over_gd25"] = gd25["seconds"] / fastest["seconds"]
    return entry


def _scene_lines(scene: str, source: str, sub: list[dict[str, Any]], entry: dict[str, Any],
                 trivial: dict[str, Any] | None, *, data: str, sentence: str) -> list[str]:
    """One scene's section of the report: data, chart, time to reach, best and gd, the table, warnings."""
    name = f"{scene}-{source}"
    best, gd25 = _best(sub), _gd25(sub)
    md = [f"## {scene} ({source})\n", f"{sentence} Stack: {data}.\n", f"![Pareto front](pareto_{name}.png)\n"]
    if entry["time_to_reach"]:
        md += ["Time to reach each max RE (the first point of the Pareto front at or below it):\n",
               markdown_table(entry["time_to_reach"], ["max_re_target", "run", "iteration", "seconds", "max_re"],
                              formats={"max_re_target": ".3f", "seconds": ".3g", "max_re": ".4f"}), ""]
    if trivial is not None and best is not None:
        md.append(f"Trivial baseline: max RE {trivial['max_re']:.4f}. Best: `{label(best)}` with max RE "
                  f"{best['max_re']:.4f} ({best['over_trivial']:.2f}x the baseline's) in "
                  f"{best['seconds']:.3g} s.\n")
    if gd25 is not None:
        f = entry["fastest_at_gd25_accuracy"]
        md.append(f"`gd` (25 iterations, {DEFAULT_WEIGHTING} weighting) reaches max RE {gd25['max_re']:.4f} in "
                  f"{gd25['seconds']:.3g} s; the first point of any curve at least as accurate is `{f['run']}` "
                  f"after {f['iteration']} iteration(s), max RE {f['max_re']:.4f} in {f['seconds']:.3g} s, "
                  f"{entry['speedup_over_gd25']:.3g}x faster.\n")
    table = truth_limited([{**r, "run": label(r)} for r in sub], entry["floor_max_re"])
    if entry["floor_max_re"] is not None:
        md.append(truth_limited_sentence(entry["floor_max_re"]) + "\n")
    md.append(markdown_table(table, ["run", "iterations", "seconds", "max_re", "over_trivial", "mean_re",
                                     "pareto", "truth_limited"],
                             formats={"seconds": ".4f", "max_re": ".4f", "over_trivial": ".3f",
                                      "mean_re": ".4f"}))
    warned = [r for r in sub if r.get("warnings")]
    if warned:
        md.append(f"\n{len(warned)} run(s) finished with a solver warning, kept in `results.json`: "
                  + ", ".join(f"`{label(r)}`" for r in warned) + ".")
    md.append("")
    return md


STUDY = Study(NAME, configure, points, task, report, timing=True, prepare=prepare)
