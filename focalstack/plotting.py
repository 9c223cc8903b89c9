"""Figures, drawn with Matplotlib's object API (no global pyplot state) and saved atomically."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from focalstack.output import write_atomic
from focalstack.placement import Placement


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


def new_figure(width: float = 6.0, height: float = 4.5):
    """A Matplotlib figure on the Agg canvas, independent of any display."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig, path: str | os.PathLike) -> Path:
    """Save as PNG (150 dpi) through a temporary file."""
    return write_atomic(path, lambda tmp: fig.savefig(tmp, format="png", dpi=150))


def plot_placement(placement: Placement, path: str | os.PathLike) -> Path:
    """The working-range sector and each plane's sampling line in the ``(w_x, w_u)`` plane.

    Plane ``i`` samples the line through the origin at ``theta_i`` from the
    ``w_u`` axis; ``theta = pi/2`` (the reference plane) is the ``w_x`` axis. The
    left panel shows the whole plane, the right one zooms in on the sector, which
    is narrow when the planes are close together.
    """
    fig = new_figure(11.0, 4.8)
    full, zoom = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    t_far, t_near = placement.sector
    wedge = np.linspace(t_far, t_near, 100)
    for sign in (1, -1):
        full.fill(np.r_[0, sign * np.cos(wedge), 0], np.r_[0, sign * np.sin(wedge), 0], color="tab:blue",
                  alpha=0.2, lw=0, label="working range" if sign == 1 else None)
    n = len(placement.angles)
    deg = np.degrees
    zoom.axvspan(deg(t_far), deg(t_near), color="tab:blue", alpha=0.2, lw=0)
    for edge in deg(t_far + np.arange(n + 1) * (t_near - t_far) / n):
        zoom.axvline(edge, color="tab:blue", lw=0.6, ls=":")
    for i, (theta, z) in enumerate(zip(placement.angles, placement.focus_distances)):
        c, s = np.cos(theta), np.sin(theta)
        full.plot([-c, c], [-s, s], color="tab:red", lw=1.2, label="planes" if i == 0 else None)
        zoom.axvline(deg(theta), color="tab:red", lw=1.5)
        zoom.text(deg(theta), 0.5, f" plane {i + 1}: F = {placement.distances[i] * 1e3:.3f} mm, "
                  f"focus {z * 1e3:.0f} mm", rotation=90, ha="right", va="center", fontsize=8)
    full.set_xlim(-1.1, 1.1)
    full.set_ylim(-1.1, 1.1)
    full.set_aspect("equal")
    full.set_xlabel(r"$\omega_u$ (normalised)")
    full.set_ylabel(r"$\omega_x$ (normalised)")
    full.legend(loc="lower right", fontsize=8)
    pad = 0.08 * (t_near - t_far)
    zoom.set_xlim(deg(t_far - pad), deg(t_near + pad))
    zoom.set_yticks([])
    zoom.set_xlabel(r"slice angle $\theta$ from the $\omega_u$ axis [deg] (shaded: working range; dotted: bins)")
    name = "Fourier-slice" if placement.rule == "fourier" else "uniform"
    fig.suptitle(f"{name} placement, f = {placement.focal_length * 1e3:.0f} mm, "
                 f"objects {placement.near:.3g} m to {placement.far:.3g} m, {len(placement.distances)} planes")
    return save_figure(fig, path)
