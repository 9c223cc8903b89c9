"""``focalstack render``: render a scene into ``stack.exr``, ``lightfield.exr`` and PNG previews."""

from __future__ import annotations

import json
from pathlib import Path

import click
import numpy as np

from recon.files import GRIDS
from scenes import APERTURES


def contact_sheet(images: np.ndarray, columns: int, gap: int = 2) -> np.ndarray:
    """Tile ``images[k, y, x(, c)]`` row-major on a grid of ``columns``, separated by ``gap`` black pixels."""
    count, height, width = images.shape[:3]
    rows = -(-count // columns)
    sheet = np.zeros((rows * (height + gap) - gap, columns * (width + gap) - gap, *images.shape[3:]),
                     dtype=np.float64)
    for k, image in enumerate(images):
        r, c = divmod(k, columns)
        sheet[r * (height + gap):r * (height + gap) + height, c * (width + gap):c * (width + gap) + width] = image
    return sheet


def write_previews(out: Path, stack, lightfield) -> list[Path]:
    """sRGB previews: each plane (own white level), a contact sheet of ``S_i / w_i``, the central view and all views."""
    from recon.files import write_png

    written = [write_png(out / "previews" / f"plane{i:02d}.png", plane) for i, plane in enumerate(stack.data)]
    weights = stack.camera.weights.reshape(-1, *[1] * (stack.data.ndim - 1))
    # Dividing by w_i shows every plane at the scale of the mean radiance J_i, with one white level.
    written.append(write_png(out / "stack_sheet.png", contact_sheet(stack.data / weights, stack.camera.n_planes)))
    if lightfield is not None:
        cam = lightfield.camera
        q, p = cam.views[0] // 2, cam.views[1] // 2
        if not cam.open_cells[q, p]:  # even grids: the open cell nearest the centre
            cells = np.argwhere(cam.open_cells)
            centre = (np.asarray(cam.views) - 1) / 2
            q, p = cells[np.argmin(np.hypot(*(cells - centre).T))]
        white = float(np.percentile(lightfield.data[cam.open_cells], 99.5))
        written.append(write_png(out / "central_view.png", lightfield.data[q, p], white=white))
        views = lightfield.data.reshape(-1, *lightfield.data.shape[2:])
        written.append(write_png(out / "lightfield_sheet.png", contact_sheet(views, cam.views[1]), white=white))
    return written


@click.command()
@click.argument("scene")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="Output folder for stack.exr, lightfield.exr and the previews.")
@click.option("--spp", type=click.IntRange(min=1), help="Samples per pixel (per pixel and view for the light field).")
@click.option("--seed", type=click.IntRange(0, 2**32 - 1), help="Sampler seed; the same seed gives the same files.")
@click.option("--resolution", type=click.IntRange(min=1), help="Render N x N pixels with the same field of view.")
@click.option("--views", type=click.IntRange(min=1), help="Render N x N views of the same aperture.")
@click.option("--grid", type=click.Choice(GRIDS),
              help="Same pitch on every plane, or pitch scaled to the reference field.")
@click.option("--aperture", type=click.Choice(APERTURES),
              help="Continuous disc or the union of open light-field cells.")
@click.option("--variant", help="Mitsuba JIT variant, e.g. llvm_ad_mono or llvm_ad_rgb.")
@click.option("-D", "defines", multiple=True, metavar="KEY=VALUE",
              help="Override a scene-file entry, e.g. -D render.spp=16 -D camera.planes.count=3 (repeatable).")
@click.option("--no-lightfield", is_flag=True, help="Render the focal stack only.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
def render(scene: str, out_dir: Path, spp: int | None, seed: int | None, resolution: int | None,
           views: int | None, grid: str | None, aperture: str | None, variant: str | None,
           defines: tuple[str, ...], no_lightfield: bool, quiet: bool) -> None:
    """Render SCENE (a shipped name such as disks, room, uniform, or a .toml path) with Mitsuba.

    Writes OUT/stack.exr (one channel per plane, signal w_i J_i), OUT/lightfield.exr
    (one channel per open view, radiance on the reference plane) and sRGB previews.
    The options override the scene's [render] table; -D overrides any key.
    """
    import scenes
    from recon.files import write_lightfield, write_stack

    from .pipeline import render_scene

    options = {"spp": spp, "seed": seed, "grid": grid, "aperture": aperture, "variant": variant}
    # The options win over -D; JSON numbers and strings are TOML literals.
    overrides = list(defines) + [f"render.{key}={json.dumps(value)}" for key, value in options.items()
                                 if value is not None]
    loaded = scenes.load_scene(scene, overrides, resolution=resolution, views=views)
    camera, settings = loaded.camera, loaded.render
    click.echo(f"scene {loaded.name}: {loaded.description}")
    click.echo(camera.describe())
    click.echo(f"{settings.variant}, {settings.spp} spp, seed {settings.seed}, grid {settings.grid}, "
               f"aperture {settings.aperture}, light-field margin {settings.margin} px")

    result = render_scene(loaded, lightfield=not no_lightfield, progress=not quiet)
    n_y, n_x = camera.resolution
    stack_path = write_stack(out_dir / "stack.exr", result.stack)
    click.echo(f"stack: {camera.n_planes} planes of {n_x} x {n_y} px in {result.seconds['stack']:.2f} s "
               f"({len(result.stack.provenance['passes'])} passes) -> {stack_path}")
    if result.lightfield is not None:
        lf_path = write_lightfield(out_dir / "lightfield.exr", result.lightfield)
        m = settings.margin
        click.echo(f"light field: {camera.n_open} views of {n_x + 2 * m} x {n_y + 2 * m} px in "
                   f"{result.seconds['lightfield']:.2f} s ({len(result.lightfield.provenance['passes'])} passes) "
                   f"-> {lf_path}")
    previews = write_previews(out_dir, result.stack, result.lightfield)
    click.echo(f"previews: {len(previews)} PNG files in {out_dir}")
