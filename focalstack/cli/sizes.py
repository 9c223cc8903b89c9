"""Up-front size checks of single commands: a request refused with its estimate before any work starts.

The rules (memory share, time limit, rates) are :mod:`focalstack.limits`; these functions
estimate one command's arrays and work from its arguments.
"""

from __future__ import annotations

from focalstack.camera import required_margin
from focalstack.limits import (
    SOLVER_SAMPLES_PER_SECOND,
    SWEEP_SAMPLES_PER_SECOND,
    check_lightfield_memory,
    check_memory,
    check_time,
    lightfield_samples,
)


def check_reconstruction(camera, *, views: int | None, margin: int | None, iterations: int, channels: int) -> None:
    """Refuse a ``recon`` whose light field cannot fit in memory or whose iterations run too long.

    ``camera`` is the stack's; ``views`` (per side) and ``margin`` default to the
    stack camera's view grid and the margin its planes need; ``iterations`` is 1 for
    a solver that does not iterate. Runs before the light-field grid is built.
    """
    grid = camera.views if views is None else (views, views)
    m = required_margin(camera) if margin is None else margin
    ny, nx = camera.resolution
    check_lightfield_memory((*grid, ny + 2 * m, nx + 2 * m), channels=channels, what="recon: the light field",
                            advice="use fewer --views or a smaller --margin")
    samples = lightfield_samples(grid, camera.resolution, m)
    size = f"{grid[0]} x {grid[1]} views of {nx + 2 * m} x {ny + 2 * m} px"
    seconds = iterations * samples * channels / SOLVER_SAMPLES_PER_SECOND
    check_time(seconds, f"recon: {iterations} iteration(s) on {size} ({channels} channel(s))",
               "use fewer --iterations or --views")


def check_sweep(lightfield, depths: int) -> None:
    """Refuse a ``depth`` plane sweep whose cost volume (``depths`` float64 images of the light
    field's grid) cannot fit in memory or whose shifts of every view run too long."""
    gy, gx = lightfield.data.shape[2:4]
    size = f"{depths} depths of {gx} x {gy} px"
    check_memory(8.0 * depths * gx * gy, f"depth: the cost volume of {size}", "use fewer --depths")
    shifts = depths * lightfield.camera.n_open * gx * gy
    check_time(shifts / SWEEP_SAMPLES_PER_SECOND, f"depth: the sweep of {size} over {lightfield.camera.n_open} "
               "views", "use fewer --depths")
