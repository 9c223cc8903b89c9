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

At scale (the ``["disks", "render"]`` entry of ``scenes``) the same boundaries are checked on the
ray-traced ``disks`` at its full size (``scale_resolution`` px, ``scale_views`` views; the light
field rendered as the truth), with the cases of :data:`SCALE_CASES`: ``step``, ``noise`` and
``rcond`` as above on the resampled ray-traced stack; ``planes``, ``coincident`` and
``outside`` on a stack ray traced with the changed planes; and

``views``
    fewer views per side over the same aperture (the ray-traced truth on that grid);
``camera``
    the right stack reconstructed with the aperture diameter misstated by a relative error
    (the camera file does not match the camera: the view spacing and so every shear in
    pixels are off; a common scale of all plane distances would change no shear);

the last five solved as a user would, by the library's pipeline (``direct`` with the data-chosen
weight, :func:`focalstack.studies.problems.solve`). Every render is made once and kept
under ``<out>/stability/renders/`` (:func:`rendered_disks`).

A row is *detected* when the toolkit raised a :class:`~focalstack.errors.FocalstackError` or
produced a message (:func:`focalstack.design.sampling.check_design`,
:func:`focalstack.design.sampling.check_noise_amplification`, a
:class:`~focalstack.recon.solvers.SolverWarning` of the solve, or, on the rows solved by the pipeline,
the aperture check :func:`focalstack.recon.camera_check.check_camera` that ``focalstack recon`` runs).
Those rows record whether the check warned (``camera_warning``) and the aperture factor it fitted
(``camera_factor``); the summary lists, per misstatement of the ``camera`` case, whether it was caught,
and the check's warnings on the rows whose camera is stated right (false alarms).

A row is *garbage* when its maximum refocusing error exceeds ``garbage_re``; the study checks that no
garbage row is silent, and tabulates, per case, the first value at which a failure is reported.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import pickle
import re
import warnings
from pathlib import Path
from typing import Any

from focalstack.camera import kernel_reach
from focalstack.design.sampling import DesignWarning, check_design, check_noise_amplification
from focalstack.errors import FocalstackError
from focalstack.lightfield.products import luminance
from focalstack.output import atomic_path
from focalstack.placement import image_distance
from focalstack.plotting import new_figure, save_figure
from focalstack.recon import solvers
from focalstack.recon.camera_check import check_camera
from focalstack.recon.metrics import sweep_depths
from focalstack.recon.operators import FocalStackOperator
from focalstack.recon.resample import to_reference_grid
from focalstack.render.pipeline import render_scene
from focalstack.studies.problems import Problem, make_problem, noisy_stack, problem_point, solve, with_planes
from focalstack.studies.study import Study, study_scene
from focalstack.studies.summary import config_lines, data_label, markdown_table, write_report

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


#: The cases at scale, on the ray-traced disks: case -> (values from benign to extreme, meaning). The
#: ``views`` values above ``scale_views`` are dropped.
SCALE_CASES: dict[str, tuple[list[float], str]] = {
    "step": ([0.99, 1.01, 2.0], CASES["step"][1]),
    "planes": CASES["planes"],
    "coincident": ([1.0, 0.1, 1e-4], CASES["coincident"][1]),
    "outside": ([0.0, 0.3, 1.0, -0.2], CASES["outside"][1]),
    "views": ([11, 7, 5, 3], "views per side over the same aperture"),
    "camera": ([0.0, 0.01, 0.05, 0.2], "relative error of the stated aperture diameter"),
    "noise": CASES["noise"],
    "rcond": CASES["rcond"],
}

#: The cases at scale solved by the library's pipeline (the others as in the analytic study).
PIPELINE_CASES = ("planes", "coincident", "outside", "views", "camera")


def configure(quick: bool, **options: Any) -> dict[str, Any]:
    config = {"scenes": [["disks", "analytic"], ["disks", "render"]], "resolution": 20 if quick else 32, "views": 7,
              "supersample": 2, "spp": 16, "cases": list(CASES), "garbage_re": 0.5,
              "scale_resolution": 48 if quick else 301, "scale_views": 5 if quick else 11,
              "scale_spp": 8 if quick else 16, "scale_lightfield_spp": 4, "scale_cases": list(SCALE_CASES),
              "render_cache": None}
    config.update({k: v for k, v in options.items() if v is not None and k in config})
    return config


#: Smallest resolution [px] of a case whose failure only shows on larger grids (rcond: from about 32 px).
MIN_RESOLUTION = {"rcond": 32}


def scale_values(config: dict[str, Any]) -> dict[str, list[float]]:
    """The values of every case at scale, benign to extreme (view counts up to ``scale_views``)."""
    out = {case: list(SCALE_CASES[case][0]) for case in config["scale_cases"]}
    if "views" in out:
        out["views"] = sorted({config["scale_views"], *(v for v in out["views"] if v < config["scale_views"])},
                              reverse=True)
    return out


def points(config: dict[str, Any]) -> list[dict[str, Any]]:
    common = {k: config[k] for k in ("views", "supersample", "spp")}
    out = []
    for scene, source in config["scenes"]:
        if source == "render":
            scale = {"resolution": config["scale_resolution"], "views": config["scale_views"],
                     "spp": config["scale_spp"], "lightfield_spp": config["scale_lightfield_spp"],
                     "render_cache": config["render_cache"]}
            out += [problem_point(scene=scene, source=source, case=case, value=value, **scale)
                    for case, values in scale_values(config).items() for value in values]
            continue
        out += [problem_point(scene=scene, source=source, case=case, value=value,
                              resolution=max(config["resolution"], MIN_RESOLUTION.get(case, 0)), **common)
                for case in config["cases"] for value in CASES[case][0]]
    return out


def _camera(point: dict[str, Any]):
    """The nominal camera of the point's scene with the case's change applied."""
    case, value = point["case"], point["value"]
    planes = int(value) if case == "planes" else point["planes"]
    views = int(value) if case == "views" else point["views"]
    cam = study_scene(point["scene"], resolution=point["resolution"], views=views, planes=planes).camera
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
    elif case == "camera":
        cam = dataclasses.replace(cam, aperture_diameter=cam.aperture_diameter * (1 + value), du=None)
    return cam


# ---------------------------------------------------------------------- at scale: ray-traced disks
def _cache_key(record: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(record, sort_keys=True, default=str).encode()).hexdigest()[:16]


def rendered_disks(folder: str | Path, camera, *, spp: int, lightfield_spp: int):
    """The ray-traced focal stack and light field of ``disks`` seen by ``camera``, each rendered once.

    Kept in ``folder`` as pickles written atomically, named by a hash of what makes them:
    the stack by the whole camera and ``spp``; the light field by what it depends on (lens,
    aperture, grid, views, reference plane, margin) and ``lightfield_spp``, so that cameras
    that differ only in their other planes share one truth. The margin is the scene's
    ``"auto"`` one for ``camera``. Seed 0 (the scene's).

    Returns
    -------
    (FocalStack, LightField)
        On ``camera``'s physical grid / reference plane.
    """

    folder = Path(folder)
    margin = kernel_reach(camera.shears, camera.aperture_diameter / 2, camera.pixel_pitch)
    view = {k: getattr(camera, k) for k in ("focal_length", "aperture_diameter", "pixel_pitch", "resolution",
                                            "views", "du", "reference_distance")}
    planes = [p.to_dict() for p in camera.planes]
    paths = {"stack": folder / f"stack-{_cache_key({**view, 'planes': planes, 'spp': spp})}.pkl",
             "lightfield": folder / f"lightfield-{_cache_key({**view, 'margin': margin, 'spp': lightfield_spp})}.pkl"}
    missing = [name for name, path in paths.items() if not path.is_file()]
    if missing:

        scene = study_scene("disks", resolution=camera.resolution[0], views=camera.views[0])
        scene = dataclasses.replace(scene, camera=camera,
                                    render=dataclasses.replace(scene.render, spp=int(spp), margin=margin))
        rendered = render_scene(scene, lightfield="lightfield" in missing, lightfield_spp=lightfield_spp)
        for name in missing:
            with atomic_path(paths[name]) as tmp, open(tmp, "wb") as fh:
                pickle.dump(getattr(rendered, name), fh)
    loaded = []
    for name in ("stack", "lightfield"):
        with open(paths[name], "rb") as fh:
            loaded.append(pickle.load(fh))
    return tuple(loaded)


def _rendered_problem(point: dict[str, Any], stated) -> Problem:
    """The problem of a point at scale: the ray-traced truth and stack of its true camera, read with ``stated``."""

    true = _camera({**point, "value": 0.0}) if point["case"] == "camera" else stated
    stack, lf = rendered_disks(point["render_cache"], true, spp=point["spp"], lightfield_spp=point["lightfield_spp"])
    focal_stack = dataclasses.replace(stack, data=luminance(stack.data, stack.channels), camera=stated)
    data = to_reference_grid(focal_stack).data
    return Problem(true, FocalStackOperator(stated, margin=lf.margin), luminance(lf.data, lf.channels), data,
                   sweep_depths(true, count=int(point["re_depths"])), stack_source="rendered",
                   focal_stack=focal_stack)


def _kind(message: str) -> str:
    """A message with its numbers replaced by ``#``: what it says, not how much."""
    return re.sub(r"\d+(\.\d+)?(e[-+]?\d+)?", "#", message)


def task(point: dict[str, Any]) -> dict[str, Any]:
    """Run the case; every toolkit error or message is caught and recorded.

    At scale the messages of a kind the nominal design already gets (the same text but for
    its numbers, e.g. on the angular sampling) are kept apart as ``standing``: the user was
    told that much before the case changed anything, so they report no failure of the case.
    """
    messages: list[str] = []
    max_re = None
    rendered = point["source"] == "render"
    aperture_check: dict[str, Any] = {"camera_warning": None, "camera_factor": None}  # set where the check runs
    try:
        with warnings.catch_warnings():  # the messages are collected from the return values instead
            warnings.simplefilter("ignore", DesignWarning)
            warnings.simplefilter("ignore", solvers.SolverWarning)
            camera = _camera(point)
            messages += check_design(camera)
            problem = _rendered_problem(point, camera) if rendered else make_problem(point, camera=camera)
            op = problem.operator
            if rendered and point["case"] in PIPELINE_CASES:
                run = solve(problem, "direct")
                messages += run["history"].notes["warnings"]
                x = run["x"]
                # The aperture check `focalstack recon` runs on the stack it is given (never raises).
                check = check_camera(problem.focal_stack)
                aperture_check = {"camera_warning": check.warned, "camera_factor": check.factor}
                messages += [check.message] if check.message else []
            elif point["case"] == "step":
                x, _ = solvers.gd(op, problem.stack, step=point["value"] * 2 / op.norm_squared())
            elif point["case"] == "noise":
                data, variance = noisy_stack(problem, point["value"])
                x, history = solvers.direct(op, data)
                messages += history.notes["warnings"]
                _, message = check_noise_amplification(lambda y: solvers.direct(op, y, nonnegative=False)[0], data,
                                                       variance, warn=False)
                messages += [message] if message else []
            else:
                options = ({"rcond": point["value"]} if point["case"] == "rcond"
                           else {"lambda_": 1e-6 * op.norm_squared()})
                x, history = solvers.direct(op, problem.stack, **options)
                messages += history.notes["warnings"]
            max_re = problem.max_re(x)
    except FocalstackError as exc:
        messages.append(f"error: {exc}")
    standing = []
    if rendered:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DesignWarning)
            nominal = {_kind(m) for m in check_design(_camera({**point, "case": None}))}
        standing = [m for m in messages if _kind(m) in nominal]
        messages = [m for m in messages if _kind(m) not in nominal]
    return {"max_re": max_re, "detected": bool(messages), "messages": messages, "standing": standing, **aperture_check}


def camera_check_summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Whether the aperture check caught each misstatement of the ``camera`` case, and its false alarms.

    ``caught`` maps each relative error of the stated aperture (``value``, 0 excluded) to whether the
    check warned; ``factors`` to the aperture factor it fitted (the truth is ``1 / (1 + value)``);
    ``false_alarms`` lists ``(case, value)`` of the checked rows with a right camera that warned.
    """
    checked = [r for r in rows if r.get("camera_warning") is not None]
    misstated = sorted((r for r in checked if r["case"] == "camera" and r["value"] != 0), key=lambda r: r["value"])
    return {"caught": {str(r["value"]): r["camera_warning"] for r in misstated},
            "factors": {str(r["value"]): r["camera_factor"] for r in misstated},
            "false_alarms": [[r["case"], r["value"]] for r in checked
                             if r["camera_warning"] and not (r["case"] == "camera" and r["value"] != 0)],
            "checked_rows": len(checked)}


def boundaries(rows: list[dict[str, Any]], garbage_re: float,
               cases: dict[str, tuple[list[float], str]] | None = None) -> dict[str, Any]:
    """Per case: the first value with a reported failure, and the silent garbage rows (should be none).

    ``cases`` maps a case to its values (benign to extreme) and their meaning (default :data:`CASES`).
    """
    cases = CASES if cases is None else cases
    out = {}
    for case in dict.fromkeys(r["case"] for r in rows):
        order = cases[case][0]
        sub = sorted((r for r in rows if r["case"] == case), key=lambda r: order.index(r["value"]))
        first = next((r for r in sub if r["detected"]), None)
        out[case] = {
            "meaning": cases[case][1],
            "first_detected": None if first is None else first["value"],
            "re_there": None if first is None else first["max_re"],
            "message": None if first is None else first["messages"][0],
            "silent_garbage": [r["value"] for r in sub
                               if not r["detected"] and r["max_re"] is not None and r["max_re"] > garbage_re],
        }
    return out


def _section(rows: list[dict[str, Any]], cases: dict[str, tuple[list[float], str]], garbage_re: float,
             directory: Path, figure: str, data: str) -> tuple[dict[str, Any], list[str]]:
    """Boundaries, figure and tables of one set of rows; returns the boundaries and the markdown lines."""

    found = boundaries(rows, garbage_re, cases)
    names = list(found)
    fig = new_figure(3.2 * len(names), 3.4)
    for j, case in enumerate(names):
        ax = fig.add_subplot(1, len(names), j + 1)
        sub = [r for r in rows if r["case"] == case]
        for r in sub:
            y = r["max_re"] if r["max_re"] is not None else garbage_re * 4
            ax.scatter([r["value"]], [y], marker="x" if r["detected"] else "o",
                       color="tab:red" if r["detected"] else "tab:green", s=40)
        ax.axhline(garbage_re, color="k", lw=0.6, ls=":")
        ax.set_xscale("log" if min(abs(r["value"]) for r in sub) > 0 else "symlog")
        ax.set_yscale("log")
        ax.set_title(case, fontsize=9)
        ax.set_xlabel(cases[case][1], fontsize=7)
    fig.suptitle(f"max RE per case (red x: failure reported; dotted: garbage threshold; refused points drawn "
                 f"above it); {data}", fontsize=9)
    save_figure(fig, directory / figure)
    silent = sum(len(b["silent_garbage"]) for b in found.values())
    where = ", ".join(f"{c} = {b['silent_garbage']}" for c, b in found.items() if b["silent_garbage"])
    md = [f"Data: {data}.\n", f"Garbage: max RE > {garbage_re}. Silent garbage rows: **{silent}**"
          + (f" ({where})" if silent else "") + ".\n",
          f"![stability]({figure})\n", "### Boundaries\n",
          "| case | parameter | first value reported | max RE there | message |", "|---|---|---|---|---|"]
    for case, b in found.items():
        re = "-" if b["re_there"] is None else f"{b['re_there']:.4f}"
        md.append(f"| {case} | {b['meaning']} | {b['first_detected']} | {re} | {b['message'] or '-'} |")
    table = [{**r, "messages": " / ".join(r["messages"]) or "-"} for r in rows]
    md += ["", "### Every row (the messages a user gets)\n",
           markdown_table(table, ["case", "value", "max_re", "detected", "messages"],
                          formats={"max_re": ".4f", "value": "g"}), ""]
    return found, md


def report(config: dict[str, Any], rows: list[dict[str, Any]], directory: Path) -> dict[str, Any]:
    analytic = [r for r in rows if r["source"] != "render"]
    scaled = [r for r in rows if r["source"] == "render"]
    md = ["# Where the methods fail\n", config_lines(config), ""]
    summary: dict[str, Any] = {}
    if analytic:
        data = (f"{data_label(analytic)}; analytic disks, {config['resolution']} px "
                f"(rcond: {max(config['resolution'], MIN_RESOLUTION['rcond'])} px), {config['views']}^2 views, "
                f"supersampling {config['supersample']}, no Monte Carlo sampling")
        found, lines = _section(analytic, CASES, config["garbage_re"], directory, "stability.png", data)
        md += ["## Analytic disks\n", *lines]
        summary.update(data=data, boundaries=found,
                       silent_garbage=sum(len(b["silent_garbage"]) for b in found.values()))
    if scaled:
        data = (f"{data_label(scaled)}; disks ray traced at {config['scale_resolution']} px, "
                f"{config['scale_views']}^2 views (fewer in the views case), stack {config['scale_spp']} spp, "
                f"light field (the truth) {config['scale_lightfield_spp']} spp per view")
        cases = {c: (v, SCALE_CASES[c][1]) for c, v in scale_values(config).items()}
        found, lines = _section(scaled, cases, config["garbage_re"], directory, "stability_at_scale.png", data)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DesignWarning)
            standing = check_design(_camera({**scaled[0], "case": None}))  # the nominal design's own messages
        md += ["## At scale: ray-traced disks\n",
               f"`step`, `noise` and `rcond` as on the analytic disks; {', '.join(f'`{c}`' for c in PIPELINE_CASES)} "
               "solved by the library's pipeline (`direct`, data-chosen weight), as `focalstack recon` would.\n",
               "Messages the nominal full-size design itself gets (those of the same kinds, numbers aside, are "
               "kept apart on every row as `standing`, not counted as reporting a failure): " + (" / ".join(f"\"{m}\"" for m in standing) or "none") + ".\n",
               *lines]
        summary["at_scale"] = {"data": data, "boundaries": found, "standing_messages": standing,
                               "silent_garbage": sum(len(b["silent_garbage"]) for b in found.values())}
        camera = camera_check_summary(scaled)
        summary["at_scale"]["camera_check"] = camera
        if camera["checked_rows"]:
            md += ["### The aperture check (`focalstack recon`'s camera check)\n",
                   "| stated aperture error | true / stated | caught | fitted factor |", "|---|---|---|---|"]
            for value, caught in camera["caught"].items():
                factor = camera["factors"][value]
                md.append(f"| {float(value):g} | {1 / (1 + float(value)):.3f} | {'yes' if caught else '**no**'} | "
                          f"{'-' if factor is None else f'{factor:.3f}'} |")
            alarms = ", ".join(f"{c} = {v:g}" for c, v in camera["false_alarms"]) or "none"
            md += ["", f"False alarms on the {camera['checked_rows'] - len(camera['caught'])} rows whose camera is "
                   f"stated right: {alarms}.\n"]
    write_report(directory, NAME, config, rows, summary, "\n".join(md))
    return summary


STUDY = Study(NAME, configure, points, task, report)
