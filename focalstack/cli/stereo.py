"""``focalstack stereo``: a stereo pair for a baseline in metres, side by side and as an anaglyph."""

from __future__ import annotations

from pathlib import Path

import click
import numpy as np

from focalstack.cli.params import Real, common_options, output_option
from focalstack.files import read_lightfield, write_png
from focalstack.lightfield import products
from focalstack.output import check_output_folder, file_set, refuse_overwrite


@common_options
@click.command()
@click.argument("lightfield", type=click.Path(dir_okay=False))
@output_option("prefix", required=True, type=click.Path(dir_okay=False),
              help="Prefix: writes PREFIX_left/right (.png, .exr), PREFIX_sbs.png, PREFIX_anaglyph.png.")
@click.option("--baseline", type=Real(0, low_inclusive=True), required=True, help="Distance between the two viewpoints [m].")
def stereo(lightfield: str, prefix: str, baseline: float) -> None:
    """Views at U = -B/2 and U = +B/2 of LIGHTFIELD, for parallel (side by side) or red-cyan viewing."""
    stem = Path(prefix)
    views = {side: f"{stem.name}_{side}" for side in ("left", "right")}  # each written as .exr and .png
    pictures = {kind: f"{stem.name}_{kind}.png" for kind in ("sbs", "anaglyph")}
    names = [f"{base}.{ext}" for base in views.values() for ext in ("exr", "png")] + list(pictures.values())
    refuse_overwrite([lightfield], [stem.parent / n for n in names])
    check_output_folder(stem.parent)
    lf = read_lightfield(lightfield)
    left, right = products.stereo_pair(lf, baseline)
    white = float(np.percentile(np.concatenate([left.ravel(), right.ravel()]), 99.5)) or None
    with file_set(stem.parent) as stage:  # the six files appear together or not at all
        for side, image, u in (("left", left, -baseline / 2), ("right", right, baseline / 2)):
            products.write_product(stage / views[side], image, product=f"stereo {side}", lightfield=lf,
                                   white=white, source=lightfield, baseline=baseline, u=u, v=0.0)
        write_png(stage / pictures["sbs"], products.side_by_side(left, right), white=white)
        write_png(stage / pictures["anaglyph"], products.anaglyph(left, right), white=white)
    written = [stem.parent / n for n in names]
    cam = lf.camera
    click.echo(f"baseline {baseline * 1e3:.4f} mm (largest possible {products.max_stereo_baseline(cam) * 1e3:.4f} mm)")
    if cam.working_range is not None:
        near, far = (float(products.shear_of_depth(cam, z)) * baseline / cam.pixel_pitch for z in cam.working_range)
        click.echo(f"disparity x_right - x_left: {near:+.2f} px at the near end to {far:+.2f} px at the far end "
                   "of the working range")
    click.echo("wrote " + ", ".join(map(str, written)))
