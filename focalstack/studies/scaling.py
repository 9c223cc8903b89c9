r"""``scaling``: the cost of every step of the pipeline against the light field's size, on this machine.

Each point is one grid of the ``disks`` scene, ``resolution`` pixels and ``views`` views per
side; its size is :math:`n = n_{px}^2 n_{views}^2` (pixels times views of the light field, its
margin left out). On it the study times

``render_stack``, ``render_lightfield``
    Mitsuba renders of the focal stack and of the light field at fixed spp (also given per
    traced sample: the stack's samples grow with the pixels only, not with the views);
``resample``
    :func:`focalstack.recon.resample.to_reference_grid` of the ray-traced physical-grid stack;
``forward``, ``adjoint``
    one application of the weighted :class:`~focalstack.recon.operators.FocalStackOperator`
    and of its adjoint;
``<solver>:setup``, ``<solver>:iteration``
    every solver of :data:`focalstack.recon.registry.SOLVERS` through
    :func:`~focalstack.recon.reconstruct.solve_problem`, cold (a fresh operator, so that no
    cached Gram eigen-decomposition is reused), with at most ``iterations`` iterations: the
    set-up is the time before the solver's first recorded iteration (``direct``: the
    per-frequency eigen-decompositions; the iterative solvers: the step size or the prior's
    fit), the iteration time the rest divided by the iterations recorded.

Memory: for the NumPy steps the peak of :mod:`tracemalloc` above its level at the start of
the step (a separate, untimed run: tracing slows allocation); for the renders the growth of
the peak resident set (``ru_maxrss``) of a fresh subprocess over its level after imports and
scene loading (the light field's includes the stack's render before it, whose film is the
smaller). Fast steps take the median of ``repeats`` runs, solvers one cold run.

For each step the exponent :math:`p` of :math:`t \propto n^p` (and of the memory) is fitted by
least squares in log-log space with its 95 % interval
(:func:`~focalstack.studies.analysis.power_law_fit`); a step whose time exponent is above
:data:`LINEAR_LIMIT` is flagged (the goal is linear for all but ``direct``'s per-frequency set-up).
Timings run on one worker process; Dr.Jit renders on one thread.
"""

from __future__ import annotations

import json
import math
import pickle
import resource
import statistics
import subprocess
import sys
import tempfile
import time
import tracemalloc
import warnings
from pathlib import Path
from typing import Any, Callable

from focalstack import scenes
from focalstack.errors import FocalstackError
from focalstack.plotting import new_figure, save_figure
from focalstack.recon import registry
from focalstack.recon.reconstruct import problem, solve_problem
from focalstack.recon.registry import SOLVERS
from focalstack.recon.resample import to_reference_grid
from focalstack.render.pipeline import render_scene
from focalstack.studies.analysis import power_law_fit
from focalstack.studies.study import Study
from focalstack.studies.summary import config_lines, markdown_table, write_report
from focalstack.studies.sweep import pin_drjit_threads

NAME = "scaling"

#: Largest time exponent counted as linear.
LINEAR_LIMIT = 1.1
#: Steps allowed above :data:`LINEAR_LIMIT`: direct's set-up eigen-decomposes one N x N Gram matrix per frequency.
EXPECTED_SUPERLINEAR = ("direct:setup",)


def configure(quick: bool, **options: Any) -> dict[str, Any]:

    config = {"scene": "disks",
              "grids": [[16, 3], [24, 5], [32, 7], [48, 7]] if quick else
              [[24, 5], [32, 7], [48, 7], [64, 9], [96, 9], [128, 11]],
              "spp": 64, "lightfield_spp": 8, "solvers": list(SOLVERS), "iterations": 3,
              "repeats": 3 if quick else 5}
    config.update({k: v for k, v in options.items() if v is not None and k in config})
    return config


def points(config: dict[str, Any]) -> list[dict[str, Any]]:
    common = {k: config[k] for k in ("scene", "spp", "lightfield_spp", "solvers", "iterations", "repeats")}
    return [{**common, "resolution": int(r), "views": int(v)} for r, v in config["grids"]]


# ---------------------------------------------------------------------- measuring
def _maxrss_bytes() -> int:
    """Peak resident set of this process [B] (Linux reports KiB, macOS bytes)."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(peak if sys.platform == "darwin" else peak * 1024)


def _render_child() -> None:
    """Subprocess body: render the stack, then stack and light field; report times and ru_maxrss growth."""

    spec = json.loads(sys.argv[1])
    pin_drjit_threads(1)
    scene = scenes.load_scene(spec["scene"], [f"render.spp={spec['spp']}"], resolution=spec["resolution"],
                              views=spec["views"])
    base = _maxrss_bytes()
    stack_seconds = []
    for _ in range(spec["repeats"]):  # the median leaves out the first call's kernel compilation
        stack_only = render_scene(scene, lightfield=False)
        stack_seconds.append(stack_only.seconds["stack"])
    after_stack = _maxrss_bytes()
    field_seconds = []
    for _ in range(spec["repeats"]):
        both = render_scene(scene, lightfield=True, lightfield_spp=spec["lightfield_spp"])
        field_seconds.append(both.seconds["lightfield"])
    cam, lf = scene.camera, both.lightfield
    with open(spec["stack_path"], "wb") as fh:
        pickle.dump(stack_only.stack, fh)
    json.dump({"render_stack": {"seconds": statistics.median(stack_seconds), "bytes": after_stack - base,
                                "samples": spec["spp"] * cam.n_planes * cam.resolution[0] * cam.resolution[1]},
               "render_lightfield": {"seconds": statistics.median(field_seconds), "bytes": _maxrss_bytes() - base,
                                     "samples": spec["lightfield_spp"] * lf.data.shape[-1] * lf.data.shape[-2]
                                     * cam.n_open}}, sys.stdout)


def _render(point: dict[str, Any]):
    """Render the point's scene in a fresh subprocess: its measurements and the ray-traced stack."""
    with tempfile.TemporaryDirectory() as tmp:
        spec = {k: point[k] for k in ("scene", "resolution", "views", "spp", "lightfield_spp", "repeats")}
        spec["stack_path"] = str(Path(tmp) / "stack.pkl")
        code = "from focalstack.studies.scaling import _render_child; _render_child()"
        done = subprocess.run([sys.executable, "-c", code, json.dumps(spec)], capture_output=True, text=True)
        if done.returncode != 0:
            raise FocalstackError(f"the render subprocess failed: {done.stderr.strip().splitlines()[-1:]}")
        with open(spec["stack_path"], "rb") as fh:
            stack = pickle.load(fh)
    return json.loads(done.stdout.strip().splitlines()[-1]), stack


def _peak_bytes(run: Callable[[], Any]) -> int:
    """Peak of the memory ``run()`` allocates through NumPy and Python above the level at its start [B]."""
    tracemalloc.start()
    try:
        start = tracemalloc.get_traced_memory()[0]
        tracemalloc.reset_peak()
        run()
        return tracemalloc.get_traced_memory()[1] - start
    finally:
        tracemalloc.stop()


def median_seconds(run: Callable[[], Any], repeats: int) -> float:
    """Median wall time [s] of ``repeats`` calls of ``run`` (robust to the odd slow call on a shared machine)."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def task(point: dict[str, Any]) -> dict[str, Any]:
    """Time and measure every step on one grid; ``steps`` maps a step to its seconds and bytes."""
    import numpy as np


    steps, repeats = {}, int(point["repeats"])
    rendered, stack = _render(point)
    for name, r in rendered.items():
        steps[name] = {"seconds": r["seconds"], "bytes": r["bytes"], "samples": r["samples"],
                       "seconds_per_sample": r["seconds"] / r["samples"]}
    steps["resample"] = {"seconds": median_seconds(lambda: to_reference_grid(stack), repeats),
                         "bytes": _peak_bytes(lambda: to_reference_grid(stack))}
    prob = problem(stack)[1][0]
    op = prob.operator
    x = np.random.default_rng(0).random(op.shape_in)
    y = prob.data
    for name, run in (("forward", lambda: op.forward(x)), ("adjoint", lambda: op.adjoint(y))):
        run()  # first call: plans and kernels
        steps[name] = {"seconds": median_seconds(run, repeats), "bytes": _peak_bytes(run)}
    iterations = {}
    for solver in point["solvers"]:
        limit = point["iterations"] if registry.get_solver(solver).iterative else None
        with warnings.catch_warnings():  # a warning on this data is no cost
            warnings.simplefilter("ignore")
            fresh = problem(stack)[1][0]  # a new operator: nothing cached from an earlier solve
            start = time.perf_counter()
            _, history = solve_problem(solver, fresh, iterations=limit)
            seconds = time.perf_counter() - start
            fresh = problem(stack)[1][0]
            peak = _peak_bytes(lambda: solve_problem(solver, fresh, iterations=limit))
        solving = history.time[-1]
        iterations[solver] = history.iterations
        steps[f"{solver}:setup"] = {"seconds": max(seconds - solving, 0.0), "bytes": peak}
        steps[f"{solver}:iteration"] = {"seconds": solving / max(len(history.time), 1), "bytes": peak}
    cam = stack.camera
    return {"size": cam.resolution[0] * cam.resolution[1] * cam.views[0] * cam.views[1],
            "light_field_shape": list(op.shape_in), "planes": cam.n_planes, "open_views": cam.n_open,
            "iterations_run": iterations, "steps": steps}


# ---------------------------------------------------------------------- fits and report
def exponents(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    r"""Per step: the exponents :math:`p` of time and memory, :math:`\propto n^p`, with 95 % intervals.

    A memory of zero (a step that allocates nothing beyond its inputs) has no exponent.
    """
    out = {}
    for step in _ordered(rows):
        have = [r for r in rows if step in r["steps"]]
        n = [r["size"] for r in have]
        entry: dict[str, Any] = {"points": len(have)}
        for key, field in (("time", "seconds"), ("memory", "bytes")):
            values = [r["steps"][step][field] for r in have]
            if len(have) < 2 or min(values) <= 0:
                entry[key] = None
                continue
            fit = power_law_fit(n, values)  # y = a n^-b: the exponent is -b
            low, high = fit["b_ci"] or (-math.inf, math.inf)  # two points: no scatter estimate
            entry[key] = {"exponent": -fit["b"], "low": -high, "high": -low, "r2": fit["r2"]}
        timing = entry["time"]
        entry["superlinear"] = timing is not None and timing["exponent"] > LINEAR_LIMIT
        entry["significant"] = timing is not None and timing["low"] > LINEAR_LIMIT  # the whole interval above
        entry["expected"] = step in EXPECTED_SUPERLINEAR
        out[step] = entry
    return out


def _ordered(rows: list[dict[str, Any]]) -> list[str]:
    """The steps of ``rows`` in pipeline order (renders, resampling, operator, then the solvers as listed)."""

    order = ["render_stack", "render_lightfield", "resample", "forward", "adjoint"]
    order += [f"{s}:{part}" for s in SOLVERS for part in ("setup", "iteration")]
    found = dict.fromkeys(s for r in rows for s in r["steps"])
    return sorted(found, key=lambda s: order.index(s) if s in order else len(order))


def _interval(fit: dict[str, Any] | None) -> str:
    return "-" if fit is None else f"{fit['exponent']:.2f} [{fit['low']:.2f}, {fit['high']:.2f}]"


def _colour(k: int):
    """The ``k``-th of 20 distinct colours (one per step, the same in both panels)."""
    from matplotlib import colormaps

    return colormaps["tab20"](k % 20)


def report(config: dict[str, Any], rows: list[dict[str, Any]], directory: Path) -> dict[str, Any]:

    rows = sorted(rows, key=lambda r: r["size"])
    fits = exponents(rows)
    sizes = [r["size"] for r in rows]
    fig = new_figure(12, 5)
    colours = {step: _colour(k) for k, step in enumerate(fits)}
    for j, (field, label) in enumerate((("seconds", "time [s]"), ("bytes", "memory peak [B]"))):
        ax = fig.add_subplot(1, 2, j + 1)
        for step in fits:
            have = [r for r in rows if step in r["steps"]]
            values = [r["steps"][step][field] for r in have]
            if min(values) > 0:
                ax.plot([r["size"] for r in have], values, "o-" if ":" not in step else ".--", lw=1, ms=3,
                        color=colours[step], label=step)
        first = rows[0]["steps"]["forward"][field]
        ax.plot(sizes, [first * n / sizes[0] for n in sizes], "k:", lw=2, label="linear (n^1) from forward")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("pixels x views")
        ax.set_ylabel(label)
        ax.legend(fontsize=6, ncol=2, loc="upper left")
    fig.suptitle(f"cost of each step, {config['scene']} (ray-traced stack), one worker", fontsize=9)
    save_figure(fig, directory / "scaling.png")

    flagged = [s for s, f in fits.items() if f["superlinear"]]
    unexpected = [s for s in flagged if not fits[s]["expected"]]
    grids = ", ".join(f"{r['resolution']} px x {r['views']}^2 views" for r in rows)
    md = ["# Cost of each step against pixels x views\n", config_lines(config), "",
          f"Data: ray-traced `{config['scene']}` (Mitsuba, {config['spp']} spp for the stack, "
          f"{config['lightfield_spp']} spp per view for the light field; solved from the ray-traced stack), "
          f"at {grids}: "
          f"n = {sizes[0]} to {sizes[-1]} pixels x views ({sizes[-1] / sizes[0]:.3g}x).\n",
          "Times on this machine, one worker process and one render thread; the machine is shared, so "
          "absolute times are inflated and noisy, the exponents less so. Memory: tracemalloc peak above the "
          "step's start for the NumPy steps (a solver's is that of its whole solve, shown on both its rows); "
          "growth of ru_maxrss of a fresh render subprocess for the renders (\"-\": no growth over the "
          "imports' level at some size).\n",
          "![scaling](scaling.png)\n", "## Exponents (time, memory ~ n^p, 95 % interval)\n"]
    def above(f: dict[str, Any]) -> str:
        if not f["superlinear"]:
            return "no"
        word = "yes (expected)" if f["expected"] else "**yes**"
        return word + ("" if f["significant"] else f", interval reaches {LINEAR_LIMIT}")

    table = [{"step": s, "time": _interval(f["time"]), "memory": _interval(f["memory"]),
              f"above {LINEAR_LIMIT}": above(f)} for s, f in fits.items()]
    md.append(markdown_table(table, ["step", "time", "memory", f"above {LINEAR_LIMIT}"]))
    significant = [s for s in unexpected if fits[s]["significant"]]
    md.append(f"\nSteps with a time exponent above {LINEAR_LIMIT}: "
              + (", ".join(f"`{s}` ({fits[s]['time']['exponent']:.2f})" for s in flagged) or "none")
              + (f"; not expected: {', '.join(f'`{s}`' for s in unexpected)}" if unexpected else "")
              + (f"; with the whole interval above {LINEAR_LIMIT}: "
                 + (", ".join(f"`{s}`" for s in significant) or "none") if unexpected else "") + ".")
    md += ["", "## Measurements\n"]
    per_size = [{"n": r["size"], "step": s, "seconds": v["seconds"], "MiB": v["bytes"] / 2**20,
                 "per sample [ns]": v["seconds_per_sample"] * 1e9 if "seconds_per_sample" in v else None}
                for r in rows for s, v in sorted(r["steps"].items(), key=lambda kv: list(fits).index(kv[0]))]
    md.append(markdown_table(per_size, ["n", "step", "seconds", "MiB", "per sample [ns]"],
                             formats={"seconds": ".4g", "MiB": ".4g", "per sample [ns]": ".3g"}))
    summary = {"data": f"ray-traced {config['scene']}", "sizes": sizes, "exponents": fits,
               "superlinear": flagged, "unexpected_superlinear": unexpected,
               "significantly_superlinear": significant}
    write_report(directory, NAME, config, rows, summary, "\n".join(md))
    return summary


STUDY = Study(NAME, configure, points, task, report, timing=True)
