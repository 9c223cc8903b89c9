"""``focalstack views``: sub-aperture views, on the grid or interpolated between grid views."""

from __future__ import annotations

import click
import numpy as np

from focalstack.cli.params import common_options, output_option
from focalstack.errors import FocalstackError
from focalstack.files import read_lightfield, view_channel, write_png
from focalstack.lightfield import products
from focalstack.output import check_output_folder, file_set, refuse_overwrite
from focalstack.plotting import contact_sheet
from focalstack.progress import progress_bar

#: The files ``views`` may write into its folder.
VIEW_FILES = ("view_*.exr", "view_*.png", "v*u*.exr", "v*u*.png", "mosaic.png")


def _aperture_point(text: str) -> tuple[float, float]:
    try:
        u, v = (float(s) for s in text.split(","))
    except ValueError:
        raise FocalstackError(f"--at wants U,V in metres (e.g. 0.0005,-0.001), got {text!r}") from None
    if not (np.isfinite(u) and np.isfinite(v)):
        raise FocalstackError(f"--at wants finite U,V in metres, got {text!r}")
    return u, v


def _mosaic(lf, images: dict[tuple[int, int], np.ndarray]) -> np.ndarray:
    """Views tiled at their grid positions (closed cells black), one pixel gap."""

    n_v, n_u = lf.camera.views
    first = next(iter(images.values()))
    cells = np.zeros((n_v * n_u, *first.shape))
    for (q, p), img in images.items():
        cells[q * n_u + p] = img
    return contact_sheet(cells, n_u, gap=1)


@common_options
@click.command()
@click.argument("lightfield", type=click.Path(dir_okay=False))
@output_option(required=True, type=click.Path(file_okay=False),
              help="Folder for the views (PNG and EXR each).")
@click.option("--at", "points", multiple=True, metavar="U,V",
              help="Aperture point in metres (viewpoint right: +U, down: +V); repeatable. "
                   "Between grid views the view is bilinear in (U, V).")
@click.option("--all", "every", is_flag=True, help="Every open grid view (v00u00 ...) and a mosaic of them.")
def views(lightfield: str, output: str, points: tuple[str, ...], every: bool) -> None:
    """Write sub-aperture views of LIGHTFIELD; by default the central one (U = V = 0)."""
    refuse_overwrite([lightfield], folders=[(output, VIEW_FILES)])
    check_output_folder(output)
    lf = read_lightfield(lightfield)
    wanted = [_aperture_point(t) for t in points]
    if not wanted and not every:
        wanted = [(0.0, 0.0)]
    # One white level for all views, so that their brightness compares.
    white = float(np.percentile(lf.interior()[lf.camera.open_cells], 99.5)) or None
    jobs = [(f"view_u{u * 1e3:+.4f}mm_v{v * 1e3:+.4f}mm", u, v, None) for u, v in wanted]
    if every:
        jobs += [(view_channel(q, p), u, v, (q, p)) for q, p, u, v in products.grid_views(lf.camera)]
    for u, v in wanted:  # check every point before writing anything
        products.view_weights(lf.camera, u, v)
    grid = {}
    with file_set(output) as stage:  # every view and the mosaic appear together or not at all
        for name, u, v, cell in progress_bar(jobs, desc="views", unit="view"):
            image = products.view(lf, u, v)
            products.write_product(stage / name, image, product="view", lightfield=lf, white=white,
                                   source=lightfield, u=u, v=v)
            if cell is not None:
                grid[cell] = image
        if grid:
            write_png(stage / "mosaic.png", _mosaic(lf, grid), white=white)
    folder = output
    click.echo(f"wrote {len(jobs)} view{'s' if len(jobs) != 1 else ''}{' and mosaic.png' if grid else ''} to {folder}")
