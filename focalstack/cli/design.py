"""``focalstack design``: detector placement for a working range."""

from __future__ import annotations

import click

from focalstack.cli.params import DISTANCE, OBJECT_DISTANCE, Count, common_options
from focalstack.output import strict_json
from focalstack.placement import RULES, place_planes
from focalstack.plotting import plot_placement


@common_options
@click.command()
@click.option("--near", type=DISTANCE, required=True, help="Nearest object distance of the working range [m].")
@click.option("--far", type=OBJECT_DISTANCE, required=True, help="Farthest object distance [m] ('inf' for infinity).")
@click.option("--focal-length", type=DISTANCE, required=True, help="Lens focal length [m].")
@click.option("--planes", "n_planes", type=Count(), required=True, help="Number of detector planes.")
@click.option("--rule", type=click.Choice(RULES), default="fourier", show_default=True,
              help="Equal Fourier-slice angles or equal image-distance steps.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object (metres, radians).")
@click.option("--plot", type=click.Path(dir_okay=False), help="Draw the sector and the slices to this PNG.")
def design(near: float, far: float, focal_length: float, n_planes: int, rule: str, as_json: bool,
           plot: str | None) -> None:
    """Place detector planes for objects between NEAR and FAR (DESIGN.md section 4)."""
    placement = place_planes(focal_length, near, far, n_planes, rule=rule)
    if plot:

        plot_placement(placement, plot)
    if as_json:
        click.echo(strict_json(placement.to_dict()))
        return
    import numpy as np

    name = "Fourier-slice" if rule == "fourier" else "Uniform"
    click.echo(f"{name} placement: f = {focal_length * 1e3:.2f} mm, objects {near * 1e3:.1f} mm to "
               f"{far * 1e3:.1f} mm, {n_planes} plane{'s' if n_planes > 1 else ''}")
    click.echo(f"sector: {np.degrees(placement.sector[0]):.4f} to {np.degrees(placement.sector[1]):.4f} deg")
    click.echo(f"{'plane':>5}  {'image distance [mm]':>19}  {'focus distance [mm]':>19}  {'angle [deg]':>11}")
    for i, (d, z, t) in enumerate(zip(placement.distances, placement.focus_distances, placement.angles)):
        click.echo(f"{i + 1:>5}  {d * 1e3:>19.5f}  {z * 1e3:>19.2f}  {np.degrees(t):>11.4f}")
    if plot:
        click.echo(f"plot: {plot}")
