"""``focalstack import-matlab``: a light field and/or focal stack made by the original study's MATLAB code."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import click

from focalstack.cli.params import DISTANCE, Count, Real, common_options, output_option
from focalstack.errors import FocalstackError
from focalstack.files import write_lightfield, write_stack
from focalstack.matlab import (
    LIGHTFIELD_VARIABLES,
    ORIENTATIONS,
    STACK_VARIABLES,
    UNITS,
    WHAT,
    MatlabCamera,
    camera_arguments,
    merge_camera_tables,
    read_camera_file,
    read_matlab,
)
from focalstack.noise import declare_noise
from focalstack.output import check_output_folder, file_set, refuse_overwrite


def _numbers(name: str, text: str | None) -> list[float] | None:
    if text is None:
        return None
    try:
        return [float(t) for t in text.replace(",", " ").split()]
    except ValueError:
        raise FocalstackError(f"{name} must be numbers separated by commas, got {text!r}") from None


def _noise(text: str) -> str | float:
    """``none``, ``estimate`` or a standard deviation in their stack's units."""
    if text in ("none", "estimate"):
        return text
    try:
        sigma = float(text)
    except ValueError:
        sigma = float("nan")
    if not sigma >= 0 or sigma == float("inf"):
        raise FocalstackError(f"--noise wants none, estimate or a non-negative standard deviation in their stack's "
                              f"units, got {text!r}")
    return sigma


def _outputs(mat_file: str, output: str, stack_output: str | None, what: str, camera_file: str | None) -> tuple[Path | None, Path | None]:
    """The light field's and the stack's paths, checked before any work."""
    if stack_output is not None and what != "both":
        raise FocalstackError("--stack-output is for --what both (with --what stack, -o names the stack)")
    source = Path(mat_file)
    out = Path(output)
    if what == "lightfield":
        paths = (out, None)
    elif what == "stack":
        paths = (None, out)
    else:
        stack = Path(stack_output) if stack_output is not None else out.with_name(f"{out.stem}-stack{out.suffix or '.exr'}")
        if stack.resolve().parent != out.resolve().parent:
            raise FocalstackError(f"--stack-output {stack} must lie in the folder of -o {out}: the two files are "
                                  f"written as one set")
        paths = (out, stack)
    refuse_overwrite([source, camera_file], [p for p in paths if p is not None])
    for path in paths:
        if path is None:
            continue
        if path.is_dir():
            raise FocalstackError(f"cannot write {path}: it is a folder")
        check_output_folder(path.parent)
    return paths


@common_options
@click.command("import-matlab")
@click.argument("mat_file", type=click.Path(dir_okay=False))
@output_option(required=True, type=click.Path(dir_okay=False),
              help="EXR to write: the light field (--what lightfield or both) or the stack (--what stack).")
@click.option("--stack-output", type=click.Path(dir_okay=False),
              help="With --what both: the stack's EXR, in the folder of -o (default: -o's name + '-stack').")
@click.option("--what", type=click.Choice(WHAT), default="both", show_default=True, help="What to import.")
@click.option("--lightfield-variable", metavar="NAME",
              help=f"Their lf(x, y, u, v) (default: the first of {', '.join(LIGHTFIELD_VARIABLES)} in MAT_FILE).")
@click.option("--stack-variable", metavar="NAME",
              help=f"Their fs(x, y, i) (default: the first of {', '.join(STACK_VARIABLES)} in MAT_FILE).")
@click.option("--camera", "camera_file", type=click.Path(dir_okay=False),
              help="TOML with their Camera(...) arguments (nx, ny, nu, nv, dx, dy, du, dv, focalLen, apeSize, "
                   "focalStackDis, refDis), unit, workRange and a [planes] table (layers, absorption, transmission, "
                   "quantum_efficiency).")
@click.option("--camera-variable", metavar="NAME",
              help="A cell array of their Camera(...) name-value pairs in MAT_FILE (calculate.m saves it as argCam).")
@click.option("--unit", type=click.Choice(tuple(UNITS)), help="Unit of their lengths (their default: mm).")
@click.option("--nx", type=Count(), help="nx: pixels along x.")
@click.option("--ny", type=Count(), help="ny: pixels along y.")
@click.option("--nu", type=Count(), help="nu: aperture cells along u.")
@click.option("--nv", type=Count(), help="nv: aperture cells along v.")
@click.option("--dx", type=DISTANCE, help="dx: pixel pitch.")
@click.option("--dy", type=DISTANCE, help="dy: must equal dx.")
@click.option("--du", type=DISTANCE, help="du: aperture-cell pitch.")
@click.option("--dv", type=DISTANCE, help="dv: must equal du.")
@click.option("--focal-length", type=DISTANCE, help="focalLen: lens focal length.")
@click.option("--aperture-size", type=DISTANCE, help="apeSize: aperture diameter.")
@click.option("--focal-stack-distances", metavar="F1,F2,...", help="focalStackDis: image distances of the planes.")
@click.option("--reference-distance", type=DISTANCE, help="refDis: the light field's plane (default: the last plane).")
@click.option("--work-range", metavar="NEAR,FAR", help="workRange: object distances of the working range.")
@click.option("--layers", type=Count(), help="Our planes: graphene layers of each transparent plane (default 1).")
@click.option("--absorption", type=Real(0, 1), help="Our planes: absorption of each transparent plane (instead of --layers).")
@click.option("--transmission", type=Real(0, 1), help="Our planes: transmission of each transparent plane (default 1 - a).")
@click.option("--quantum-efficiency", type=Real(0, 1), help="Our planes: absorption of the opaque last plane (default 1).")
@click.option("--noise", "noise_text", default="estimate", show_default=True, metavar="none|estimate|SIGMA",
              help="What the stack's noise is: none (their trueFS = A * trueLF, noise-free), estimate (no record: "
                   "recon estimates it from the data) or SIGMA, the standard deviation of white noise they added "
                   "(FS + SIGMA randn), in their stack's units; recorded in the stack's header.")
@click.option("--orientation", type=click.Choice(ORIENTATIONS), default="inverted", show_default=True,
              help="inverted: their images are inverted on the detector, as their code makes them (rotated by 180 "
                   "degrees here, views kept); upright: already upright (views reversed instead).")
def import_matlab(mat_file: str, output: str, stack_output: str | None, what: str, lightfield_variable: str | None,
                  stack_variable: str | None, camera_file: str | None, camera_variable: str | None,
                  unit: str | None, nx, ny, nu, nv, dx, dy, du, dv, focal_length, aperture_size,
                  focal_stack_distances, reference_distance, work_range, layers, absorption, transmission,
                  quantum_efficiency, noise_text: str, orientation: str) -> None:
    """Read MAT_FILE (their lf(x, y, u, v) and/or fs(x, y, i)) as our light field and/or focal stack.

    Their camera comes from --camera-variable (the argCam their calculate.m saves), then
    --camera (a TOML file), then the options, each overriding the one before; lengths
    are in their unit (--unit, default mm), the files in metres. Axes, view order, their
    summed stack units (divided by n_open dx dy du dv, times our planes' weights w_i),
    aperture cells and reference plane are converted; the provenance says how.
    """
    paths = _outputs(mat_file, output, stack_output, what, camera_file)
    noise = _noise(noise_text)
    if noise != "estimate" and what == "lightfield":
        raise FocalstackError("--noise describes the focal stack: use it with --what stack or both")
    options = {"unit": unit, "nx": nx, "ny": ny, "nu": nu, "nv": nv, "dx": dx, "dy": dy, "du": du, "dv": dv,
               "focalLen": focal_length, "apeSize": aperture_size,
               "focalStackDis": _numbers("--focal-stack-distances", focal_stack_distances),
               "refDis": reference_distance, "workRange": _numbers("--work-range", work_range)}
    options = {k: v for k, v in options.items() if v is not None}
    planes = {"layers": layers, "absorption": absorption, "transmission": transmission,
              "quantum_efficiency": quantum_efficiency}
    planes = {k: v for k, v in planes.items() if v is not None}
    if planes:
        options["planes"] = planes
    sources = []
    tables = []
    if camera_variable is not None:
        tables.append(camera_arguments(mat_file, camera_variable))
        sources.append(f"{mat_file}:{camera_variable}")
    if camera_file is not None:
        tables.append(read_camera_file(camera_file))
        sources.append(camera_file)
    if options:
        tables.append(options)
        sources.append("command-line options")
    if not tables:
        raise FocalstackError("describe their camera: --camera FILE.toml, --camera-variable argCam, or the options "
                              "--nx ... --focal-length ... (see --help)")
    camera = MatlabCamera.from_table(merge_camera_tables(*tables), " + ".join(sources))
    result = read_matlab(mat_file, camera, what=what, lightfield_variable=lightfield_variable,
                         stack_variable=stack_variable, orientation=orientation, camera_source=sources)
    lf_path, stack_path = paths
    if noise != "estimate":
        # Their sum units become ours by the same factor as the stack: w_i / (n_open dx dy du dv).
        sigma = 0.0 if noise == "none" else noise * result.stack.camera.weights / (camera.n_open * camera.cell_volume)
        result = replace(result, stack=declare_noise(result.stack, sigma))
    if what == "both":
        with file_set(lf_path.parent) as stage:
            write_lightfield(stage / lf_path.name, result.lightfield)
            write_stack(stage / stack_path.name, result.stack)
    elif what == "lightfield":
        write_lightfield(lf_path, result.lightfield)
    else:
        write_stack(stack_path, result.stack)
    click.echo(f"their camera: {camera.describe()}")
    for label, item, path in (("light field", result.lightfield, lf_path), ("focal stack", result.stack, stack_path)):
        if item is None:
            continue
        cam = item.camera
        click.echo(f"{label} {result.variables['lightfield' if item is result.lightfield else 'stack']!r}: "
                   f"F_ref = {cam.reference_distance * 1e3:.4f} mm, pixel {cam.pixel_pitch * 1e6:.4f} um, "
                   f"{cam.views[0]} x {cam.views[1]} views (du = {cam.du * 1e3:.4f} mm, {cam.n_open} open)"
                   + (f", weights {', '.join(f'{w:.4g}' for w in cam.weights)}" if item is result.stack else ""))
        click.echo(f"wrote {path}")
