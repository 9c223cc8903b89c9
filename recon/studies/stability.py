r"""``stability``: where each method fails, and whether the toolkit says so.

Every case sweeps one parameter from benign to extreme on the analytic ``disks`` scene:

``step``
    gradient-descent step as a multiple of the convergence limit :math:`2/\|A\|^2`;
``planes``
    the number of planes (Fourier-slice placement);
``coincident``
    plane 2 moved towards plane 3 until only a fraction of their gap is left;
``outside``
    all planes shifted in image distance by a multiple of ``F_near - F_far`` (the
    working range stays), so that they focus outside it;
``aperture``
    the aperture diameter as a multiple of the scene's, at a fixed view count;
``noise``
    the photon budget, reconstructed with ``direct`` and no regularisation;
``rcond``
    ``direct``'s pseudo-inverse cut-off on noise-free data, no regularisation: too small a
    cut-off amplifies the mirror extension's seam errors into large components of both
    signs that the final non-negativity clip turns into garbage (from about 32 px).

A row is *detected* when the toolkit raised a :class:`~focalstack.recon.errors.FocalstackError` or
produced a message (:func:`focalstack.recon.adaptive.check_design`,
:func:`focalstack.recon.adaptive.check_noise_amplification`, a
:class:`~focalstack.recon.solvers.SolverWarning` of the solve). A row is *garbage* when its maximum
refocusing error exceeds ``garbage_re``; the study checks that no garbage row is silent,
and tabulates, per case, the first value at which a failure is reported.
"""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path
from typing import Any

from .. import solvers
from ..adaptive import DesignWarning, check_design, check_noise_amplification
from ..errors import FocalstackError
from ..placement import image_distance
from .common import Study
from .problems import make_problem, noisy_stack, problem_point, study_scene, with_planes
from .reports import config_lines, data_label, markdown_table, write_report

NAME = "stability"

#: Case -> (values from benign to extreme, what the value means).
CASES: dict[str, tuple[list[float], str]] = {
    "step": ([0.5, 0.9, 0.99, 1.01, 1.1, 2.0], "gd step / (2/||A||^2)"),
    "planes": ([5, 3, 2, 1], "number of planes"),
    "coincident": ([1.0, 0.3, 0.1, 0.01, 1e-4], "remaining fraction of the plane 2-3 gap"),
    "outside": ([0.0, 0.1, 0.3, 1.0, -0.2], "plane shift / (F_near - F_far)"),
    "aperture": ([1.0, 0.3, 0.05, 3.0, 10.0], "aperture / scene aperture"),
    "noise": ([1e9, 1e7, 1e5, 1e3], "photon budget P, no regularisation"),
    "rcond": ([1e-5, 1e-8, 1e-10, 1e-12], "direct rcond, noise-free, no regularisation"),
}


def configure(quick: bool, **options: Any) -> dict[str, Any]:
    config = {"scenes": [["disks", "analytic"]], "resolution": 20 if quick else 32, "views": 7,
              "supersample": 2, "spp": 16, "cases": list(CASES), "garbage_re": 0.5}
    config.update({k: v for k, v in options.items() if v is not None and k in config})
    return config


#: Smallest resolution [px] of a case whose failure only shows on larger grids (rcond: from about 32 px).
MIN_RESOLUTION = {"rcond": 32}


def points(config: dict[str, Any]) -> list[dict[str, Any]]:
    common = {k: config[k] for k in ("views", "supersample", "spp")}
    return [problem_point(scene=scene, source=source, case=case, value=value,
                          resolution=max(config["resolution"], MIN_RESOLUTION.get(case, 0)), **common)
            for scene, source in config["scenes"] for case in config["cases"] for value in CASES[case][0]]


def _camera(point: dict[str, Any]):
    """The nominal camera of the point's scene with the case's change applied."""
    case, value = point["case"], point["value"]
    planes = int(value) if case == "planes" else point["planes"]
    cam = study_scene(point["scene"], resolution=point["resolution"], views=point["views"], planes=planes).camera
    d = cam.plane_distances
    if case == "coincident":
        d = d.copy()
        d[1] = d[2] - value * (d[2] - d[1])
        cam = with_planes(cam, d)
    elif case == "outside":
        near, far = cam.working_range
        span = float(image_distance(cam.focal_length, near) - image_distance(cam.focal_length, far))
        cam = with_planes(cam, d + value * span)
    elif case == "aperture":
        cam = dataclasses.replace(cam, aperture_diameter=cam.aperture_diameter * value, du=None)
    return cam


def task(point: dict[str, Any]) -> dict[str, Any]:
    """Run the case; every toolkit error or message is caught and recorded."""
    messages: list[str] = []
    max_re = None
    try:
        with warnings.catch_warnings():  # the messages are collected from the return values instead
            warnings.simplefilter("ignore", DesignWarning)
            warnings.simplefilter("ignore", solvers.SolverWarning)
            camera = _camera(point)
            messages += check_design(camera)
            problem = make_problem(point, camera=camera)
            op = problem.operator
            if point["case"] == "step":
                x, _ = solvers.gd(op, problem.stack, step=point["value"] * 2 / solvers.norm_squared(op))
            elif point["case"] == "noise":
                data, variance = noisy_stack(problem, point["value"])
                x, history = solvers.direct(op, data)
                messages += history.notes["warnings"]
                _, message = check_noise_amplification(lambda y: solvers.direct(op, y, nonnegative=False)[0], data,
                                                       variance, warn=False)
                messages += [message] if message else []
            else:
                options = ({"rcond": point["value"]} if point["case"] == "rcond"
                           else {"lambda_": 1e-6 * solvers.norm_squared(op)})
                x, history = solvers.direct(op, problem.stack, **options)
                messages += history.notes["warnings"]
            max_re = problem.max_re(x)
    except FocalstackError as exc:
        messages.append(f"error: {exc}")
    return {"max_re": max_re, "detected": bool(messages), "messages": messages}


def boundaries(rows: list[dict[str, Any]], garbage_re: float) -> dict[str, Any]:
    """Per case: the first value with a reported failure, and the silent garbage rows (should be none)."""
    out = {}
    for case in dict.fromkeys(r["case"] for r in rows):
        order = CASES[case][0]
        sub = sorted((r for r in rows if r["case"] == case), key=lambda r: order.index(r["value"]))
        first = next((r for r in sub if r["detected"]), None)
        out[case] = {
            "meaning": CASES[case][1],
            "first_detected": None if first is None else first["value"],
            "re_there": None if first is None else first["max_re"],
            "message": None if first is None else first["messages"][0],
            "silent_garbage": [r["value"] for r in sub
                               if not r["detected"] and r["max_re"] is not None and r["max_re"] > garbage_re],
        }
    return out


def report(config: dict[str, Any], rows: list[dict[str, Any]], directory: Path) -> dict[str, Any]:
    from ..plotting import new_figure, save_figure

    found = boundaries(rows, config["garbage_re"])
    data = data_label(rows)
    cases = list(found)
    fig = new_figure(3.2 * len(cases), 3.4)
    for j, case in enumerate(cases):
        ax = fig.add_subplot(1, len(cases), j + 1)
        sub = [r for r in rows if r["case"] == case]
        for r in sub:
            y = r["max_re"] if r["max_re"] is not None else config["garbage_re"] * 4
            ax.scatter([r["value"]], [y], marker="x" if r["detected"] else "o",
                       color="tab:red" if r["detected"] else "tab:green", s=40)
        ax.axhline(config["garbage_re"], color="k", lw=0.6, ls=":")
        ax.set_xscale("log" if min(abs(r["value"]) for r in sub) > 0 else "symlog")
        ax.set_yscale("log")
        ax.set_title(case, fontsize=9)
        ax.set_xlabel(CASES[case][1], fontsize=7)
    fig.suptitle(f"max RE per case (red x: failure reported; dotted: garbage threshold; refused points drawn "
                 f"above it); {data}", fontsize=9)
    save_figure(fig, directory / "stability.png")
    silent = sum(len(b["silent_garbage"]) for b in found.values())
    md = ["# Where the methods fail\n", config_lines(config), "", f"Data: {data}.\n",
          f"Garbage: max RE > {config['garbage_re']}. Silent garbage rows: **{silent}**.\n",
          "![stability](stability.png)\n", "## Boundaries\n",
          "| case | parameter | first value reported | max RE there | message |", "|---|---|---|---|---|"]
    for case, b in found.items():
        re = "-" if b["re_there"] is None else f"{b['re_there']:.4f}"
        md.append(f"| {case} | {b['meaning']} | {b['first_detected']} | {re} | {b['message'] or '-'} |")
    table = [{**r, "messages": " / ".join(r["messages"]) or "-"} for r in rows]
    md += ["", "## Every row\n", markdown_table(table, ["case", "value", "max_re", "detected", "messages"],
                                               formats={"max_re": ".4f", "value": "g"})]
    summary = {"data": data, "boundaries": found, "silent_garbage": silent}
    write_report(directory, NAME, config, rows, summary, "\n".join(md))
    return summary


STUDY = Study(NAME, configure, points, task, report)
