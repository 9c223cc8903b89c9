"""Figures, drawn with Matplotlib's object API (no global pyplot state) and saved atomically."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .files import write_atomic
from .placement import Placement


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
    ``w_u`` axis; ``theta = pi/2`` (the reference plane) is the ``w_x`` axis.
    """
    fig = new_figure(6.0, 5.0)
    ax = fig.add_subplot()
    t_far, t_near = placement.sector
    wedge = np.linspace(t_far, t_near, 100)
    for sign in (1, -1):
        ax.fill(np.r_[0, sign * np.cos(wedge), 0], np.r_[0, sign * np.sin(wedge), 0], color="tab:blue",
                alpha=0.15, lw=0, label="working range" if sign == 1 else None)
    for i, (theta, z) in enumerate(zip(placement.angles, placement.focus_distances)):
        c, s = np.cos(theta), np.sin(theta)
        ax.plot([-c, c], [-s, s], color="tab:red", lw=1.5, label="planes" if i == 0 else None)
        ax.annotate(f"{i + 1}: {z * 1e3:.0f} mm", (1.02 * c, 1.02 * s), fontsize=8)
    ax.set_xlim(-1.25, 1.25)
    ax.set_ylim(-1.1, 1.1)
    ax.set_aspect("equal")
    ax.set_xlabel(r"$\omega_u$ (normalised)")
    ax.set_ylabel(r"$\omega_x$ (normalised)")
    name = "Fourier-slice" if placement.rule == "fourier" else "uniform"
    ax.set_title(f"{name} placement, f = {placement.focal_length * 1e3:.0f} mm, "
                 f"{placement.near:.2g} m to {placement.far:.2g} m")
    ax.legend(loc="lower right", fontsize=8)
    return save_figure(fig, path)
