"""``focalstack depth``: metric depth with a confidence, by a plane sweep over the light field."""

from __future__ import annotations

from pathlib import Path

import click
import numpy as np

from focalstack.cli.params import DISTANCE, OBJECT_DISTANCE, Count, common_options, output_option
from focalstack.cli.sizes import check_sweep
from focalstack.files import read_lightfield
from focalstack.lightfield import products
from focalstack.output import check_output_folder, file_set, refuse_overwrite
from focalstack.plotting import new_figure, save_figure
from focalstack.progress import progress_bar


def plot_depth(result: products.DepthMap, path: str | Path) -> Path:
    """Depth [m] and confidence side by side, with colour bars."""

    ny, nx = result.depth.shape
    fig = new_figure(10.0, 4.0 * ny / nx + 1.0)
    finite = result.sweep_depths[np.isfinite(result.sweep_depths)]
    depth = np.where(np.isfinite(result.depth), result.depth, np.nan)
    for k, (image, title, cmap, limits) in enumerate((
            (depth, "depth [m] (blank: at infinity)", "viridis_r", (finite.min(), finite.max())),
            (result.confidence, "confidence", "gray", (0.0, 1.0)))):
        ax = fig.add_subplot(1, 2, k + 1)
        shown = ax.imshow(image, cmap=cmap, vmin=limits[0], vmax=limits[1], interpolation="nearest")
        ax.set_title(title)
        ax.set_xticks([])
        ax.set_yticks([])
        fig.colorbar(shown, ax=ax, shrink=0.85)
    fig.suptitle(f"plane sweep over {result.sweep_shears.size} depths, {result.window} x {result.window} window")
    return save_figure(fig, path)


@common_options
@click.command()
@click.argument("lightfield", type=click.Path(dir_okay=False))
@output_option("prefix", required=True, type=click.Path(dir_okay=False),
              help="Prefix: writes PREFIX_depth.exr (Z [m], confidence), PREFIX_depth.png (figure) "
                   "and PREFIX_all_in_focus (.png, .exr).")
@click.option("--depths", type=Count(), default=32, show_default=True,
              help="Sweep steps, even in 1/depth across the range.")
@click.option("--near", type=DISTANCE, help="Near end of the sweep [m] (default: the camera's working range).")
@click.option("--far", type=OBJECT_DISTANCE, help="Far end of the sweep [m] (default: the camera's working range).")
@click.option("--window", type=Count(), default=5, show_default=True, help="Odd side of the cost window [pixels].")
def depth(lightfield: str, prefix: str, depths: int, near: float | None, far: float | None, window: int) -> None:
    """Estimate the object distance of every pixel of LIGHTFIELD.

    Each view is read at x + b u for a sweep of shears b = F_ref/F - 1; the depth
    is where the views agree best (least variance across views), refined between
    sweep steps and converted to metres with the thin lens 1/F = 1/f - 1/z.
    """

    stem = Path(prefix)
    names = [f"{stem.name}_depth.exr", f"{stem.name}_depth.png", f"{stem.name}_all_in_focus.exr",
             f"{stem.name}_all_in_focus.png"]
    refuse_overwrite([lightfield], [stem.parent / n for n in names])
    check_output_folder(stem.parent)
    lf = read_lightfield(lightfield)
    check_sweep(lf, depths)
    bar = lambda steps: progress_bar(steps, desc="plane sweep", unit="depth")  # noqa: E731
    result = products.depth_map(lf, depths=depths, near=near, far=far, window=window, progress=bar)
    settings = {"source": lightfield, "depths": result.sweep_depths.tolist(), "window": window,
                "method": "plane sweep, variance across views, cubic-spline view interpolation"}
    fused = products.all_in_focus(lf, method="fusion", depth=result)
    with file_set(stem.parent) as stage:  # the four files appear together or not at all
        products.write_product(stage / f"{stem.name}_depth", np.stack([result.depth, result.confidence], axis=-1),
                               product="depth", lightfield=lf, channels=("Z", "confidence"), png=False, **settings)
        plot_depth(result, stage / f"{stem.name}_depth.png")
        products.write_product(stage / f"{stem.name}_all_in_focus", fused, product="all in focus", lightfield=lf,
                               **settings)
    written = [stem.parent / n for n in names]
    finite = result.depth[np.isfinite(result.depth)]
    if finite.size:
        q = np.percentile(finite, [5, 50, 95])
        click.echo(f"depth 5/50/95 %: {q[0] * 1e3:.1f} / {q[1] * 1e3:.1f} / {q[2] * 1e3:.1f} mm, "
                   f"mean confidence {result.confidence.mean():.3f}")
    click.echo("wrote " + ", ".join(map(str, written)))
