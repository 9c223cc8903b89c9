"""``focalstack import-hci``: a light field from a folder in the HCI 4D benchmark layout."""

from __future__ import annotations

from pathlib import Path

import click

from focalstack.cli.params import common_options, output_option
from focalstack.files import write_lightfield
from focalstack.hci import read_hci
from focalstack.output import refuse_overwrite
from focalstack.progress import progress_bar


@common_options
@click.command("import-hci")
@click.argument("folder", type=click.Path(file_okay=False))
@output_option(required=True, type=click.Path(dir_okay=False), help="Light-field EXR to write.")
def import_hci(folder: str, output: str) -> None:
    """Read FOLDER (parameters.cfg, input_Cam000.png ...) as an RGB light field on our camera.

    Each benchmark camera becomes one aperture cell (du = baseline), the benchmark
    sensor the reference plane (F_ref = focal length, pixel pitch = sensor size /
    pixels) focused at the benchmark focus distance; the provenance says so in full.
    """

    inputs = sorted(Path(folder).iterdir()) if Path(folder).is_dir() else []
    refuse_overwrite(inputs, [output])
    lf = read_hci(folder, progress=lambda k: progress_bar(k, desc="views", unit="view"))
    write_lightfield(output, lf)
    cam = lf.camera
    click.echo(f"{cam.views[0]} x {cam.views[1]} views of {cam.resolution[1]} x {cam.resolution[0]} pixels, "
               f"du = {cam.du * 1e3:.3f} mm, F_ref = {cam.reference_distance * 1e3:.3f} mm, "
               f"f = {cam.focal_length * 1e3:.3f} mm, pixel {cam.pixel_pitch * 1e6:.3f} um")
    if cam.working_range is not None:
        near, far = cam.working_range
        click.echo(f"working range {near * 1e3:.1f} mm to {far * 1e3:.1f} mm (from disp_max, disp_min)")
    click.echo(f"wrote {output}")
