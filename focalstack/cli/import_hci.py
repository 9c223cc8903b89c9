"""``focalstack import-hci``: a light field (and its true depth) from a folder in the HCI 4D benchmark layout."""

from __future__ import annotations

from pathlib import Path

import click

from focalstack.cli.params import common_options, output_option
from focalstack.files import write_depth_truth, write_lightfield
from focalstack.hci import HCI_DISPARITY, read_hci, read_hci_truth, read_parameters
from focalstack.output import check_output_folder, file_set, refuse_overwrite
from focalstack.progress import progress_bar


def depth_output(output: str | Path) -> Path:
    """The depth truth's path beside the light field ``LF.exr``: ``LF-depth.exr``."""
    out = Path(output)
    return out.with_name(f"{out.stem}-depth{out.suffix or '.exr'}")


@common_options
@click.command("import-hci")
@click.argument("folder", type=click.Path(file_okay=False))
@output_option(required=True, type=click.Path(dir_okay=False),
               help="Light-field EXR to write (and LF-depth.exr beside it where the folder has gt_disp_lowres.pfm).")
def import_hci(folder: str, output: str) -> None:
    """Read FOLDER (parameters.cfg, input_Cam000.png ...) as an RGB light field on our camera.

    Each benchmark camera becomes one aperture cell (du = baseline), the benchmark
    sensor the reference plane (F_ref = focal length, pixel pitch = sensor size /
    pixels) focused at the benchmark focus distance; the provenance says so in full.
    Where FOLDER has the ground truth gt_disp_lowres.pfm, it is written beside the
    light field as LF-depth.exr (disparity as it is, Z through the same mapping),
    the truth that `focalstack depth LF.exr --truth LF-depth.exr` scores against.
    """

    inputs = sorted(Path(folder).iterdir()) if Path(folder).is_dir() else []
    has_truth = (Path(folder) / HCI_DISPARITY).is_file()
    depth_path = depth_output(output)
    refuse_overwrite(inputs, [output, *([depth_path] if has_truth else [])])
    check_output_folder(Path(output).parent)
    parameters = read_parameters(folder)  # once, for the truth's camera and the views'
    truth = read_hci_truth(folder, parameters.camera()) if has_truth else None  # checked before the views are read
    lf = read_hci(folder, parameters=parameters, progress=lambda k: progress_bar(k, desc="views", unit="view"))
    with file_set(Path(output).parent) as stage:  # the light field and its depth appear together or not at all
        write_lightfield(stage / Path(output).name, lf)
        if truth is not None:
            write_depth_truth(stage / depth_path.name, truth)
    cam = lf.camera
    click.echo(f"{cam.views[0]} x {cam.views[1]} views of {cam.resolution[1]} x {cam.resolution[0]} pixels, "
               f"du = {cam.du * 1e3:.3f} mm, F_ref = {cam.reference_distance * 1e3:.3f} mm, "
               f"f = {cam.focal_length * 1e3:.3f} mm, pixel {cam.pixel_pitch * 1e6:.3f} um")
    if cam.working_range is not None:
        near, far = cam.working_range
        click.echo(f"working range {near * 1e3:.1f} mm to {far * 1e3:.1f} mm (from disp_max, disp_min)")
    if truth is not None:
        d = truth.disparity
        click.echo(f"ground truth {HCI_DISPARITY}: disparity {d.min():.3f} to {d.max():.3f} px per view step, "
                   f"{int(truth.valid.sum())} of {d.size} px at a finite depth")
    click.echo(f"wrote {output}" + (f", {depth_path}" if truth is not None else ""))
