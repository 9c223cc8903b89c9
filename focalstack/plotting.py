"""Figures, drawn with Matplotlib's object API (no global pyplot state) and saved atomically."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from focalstack.output import write_atomic
from focalstack.placement import Placement

#: Resolution of every saved figure [dots per inch].
DPI = 150
#: Widest contact-sheet figure [pixels at :data:`DPI`]: larger sheets are shown downsampled.
MAX_SHEET_PIXELS = 4096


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
    """Save as PNG (:data:`DPI` dpi) through a temporary file."""
    return write_atomic(path, lambda tmp: fig.savefig(tmp, format="png", dpi=DPI))


# ---------------------------------------------------------------------- contact sheets
def srgb8(image: np.ndarray, white: float | None = None) -> np.ndarray:
    """A linear image as 8-bit sRGB: the encoding of every preview and figure (:func:`focalstack.files.png_bytes`).

    ``white`` is the linear value shown as full white (default: the 99.5th percentile, so a few hot
    pixels do not darken the image).
    """
    import colour

    image = np.asarray(image, dtype=np.float64)
    if white is None:
        white = float(np.percentile(image, 99.5)) if image.size else 1.0
    scaled = np.clip(image / (white if white > 0 else 1.0), 0.0, 1.0)
    return np.round(colour.cctf_encoding(scaled, function="sRGB") * 255).astype(np.uint8)


def _show_srgb(ax, encoded: np.ndarray) -> None:
    """Show an 8-bit sRGB image (grey or RGB) pixel for pixel, without ticks."""
    if encoded.ndim == 2:
        ax.imshow(encoded, cmap="gray", vmin=0, vmax=255, interpolation="nearest")
    else:
        ax.imshow(encoded, interpolation="nearest")
    ax.set_xticks([])
    ax.set_yticks([])


def plane_labels(camera) -> list[str]:
    """``plane k: F = ... mm, w = ...`` for every plane of ``camera``, counted from 1 as the CLI does."""
    return [f"plane {i + 1}: F = {d * 1e3:.3f} mm, w = {w:.3g}"
            for i, (d, w) in enumerate(zip(camera.plane_distances, camera.weights))]


def labelled_sheet(images: np.ndarray, labels: Sequence[str], *, columns: int | None = None,
                   white: float | None = None, title: str | None = None):
    """The images side by side (``columns`` per row, default all), each titled by its label, in sRGB.

    Every tile shares the linear white ``white`` (default: the 99.5th percentile of all of
    them); a tile is shown at about its own pixel size (at least 1.9 in wide, so that a
    label of a small image stays legible). Returns the figure.
    """
    images = np.asarray(images, dtype=np.float64)
    if len(labels) != len(images):
        raise ValueError(f"{len(images)} images need as many labels, got {len(labels)}")
    count, height, width = images.shape[:3]
    columns = count if columns is None else max(1, min(columns, count))
    rows = -(-count // columns)
    if white is None:
        white = float(np.percentile(images, 99.5)) if images.size else 1.0
    tile = max(1.9, min(width, MAX_SHEET_PIXELS // columns) / DPI)
    fig = new_figure(tile * columns, rows * (tile * height / width + 0.35) + (0.3 if title else 0.0))
    axes = np.atleast_2d(fig.subplots(rows, columns, squeeze=False))
    for k, ax in enumerate(axes.flat):
        if k >= count:
            ax.set_axis_off()
            continue
        _show_srgb(ax, srgb8(images[k], white))
        name, _, rest = labels[k].partition(": ")  # "plane 1: F = ..." on two lines: a small tile stays legible
        ax.set_title(f"{name}\n{rest}" if rest else name, fontsize=7)
    if title:
        fig.suptitle(title, fontsize=9)
    return fig


def view_sheet(views: np.ndarray, *, white: float | None = None, title: str | None = None):
    """Every view ``views[v, u, y, x(, c)]`` on its place of the aperture grid, in sRGB; returns the figure.

    One sheet, 2 black pixels between the views (closed cells are black), the view column
    and row of each tile (counted from 0, as the files store them: column 0 the leftmost
    viewpoint, row 0 the top one) on the axes.
    """
    views = np.asarray(views, dtype=np.float64)
    n_v, n_u, height, width = views.shape[:4]
    gap = 2
    sheet = contact_sheet(views.reshape(-1, *views.shape[2:]), n_u, gap=gap)
    if white is None:
        white = float(np.percentile(sheet, 99.5)) if sheet.size else 1.0
    inches = max(4.0, min(sheet.shape[1], MAX_SHEET_PIXELS) / DPI)
    fig = new_figure(inches + 0.8, inches * sheet.shape[0] / sheet.shape[1] + 0.9)
    ax = fig.add_subplot()
    _show_srgb(ax, srgb8(sheet, white))
    step = max(1, math.ceil(max(n_u, n_v) / 16))  # at most 16 tick labels a side
    ax.set_xticks([(width + gap) * p + (width - 1) / 2 for p in range(0, n_u, step)], range(0, n_u, step))
    ax.set_yticks([(height + gap) * q + (height - 1) / 2 for q in range(0, n_v, step)], range(0, n_v, step))
    ax.tick_params(labelsize=7, length=0)
    ax.set_xlabel("view column u (0: leftmost viewpoint)", fontsize=8)
    ax.set_ylabel("view row v (0: top viewpoint)", fontsize=8)
    if title:
        ax.set_title(title, fontsize=9)
    return fig


# ---------------------------------------------------------------------- refocusing-error plots
#: Legend label of the truth's noise-floor line on a refocusing-error plot.
FLOOR_LABEL = "truth noise floor"
#: Legend label of the rug of object depths on a refocusing-error plot.
OBJECTS_LABEL = "object depths (scene)"


def object_depths(record: Any) -> list[tuple[str, float]]:
    """``(name, distance [m])`` of each object a render's provenance records, nearest first.

    Read from the scene source a render records (``scene_source``: the scene file after
    its ``-D`` overrides): a disk's ``distance``, a solid object's centre ``center[2]``.
    Anything else (a light field not rendered here, a scene kind without objects) gives an
    empty list: nothing is guessed.
    """
    source = record.get("scene_source") if isinstance(record, Mapping) else None
    if not isinstance(source, Mapping):
        return []
    found = []
    for table in ("disks", "objects"):
        entries = source.get(table)
        for k, entry in enumerate(entries if isinstance(entries, list) else []):
            if not isinstance(entry, Mapping):
                continue
            centre = entry.get("center")
            z = entry.get("distance") if table == "disks" else (
                centre[2] if isinstance(centre, list) and len(centre) == 3 else None)
            if isinstance(z, (int, float)) and not isinstance(z, bool) and math.isfinite(z) and z > 0:
                found.append((str(entry.get("name", f"{table}[{k}]")), float(z)))
    return sorted(found, key=lambda item: item[1])


def mark_truth_floor(ax, floor: float | None, *, depths: np.ndarray | None = None, per_depth: np.ndarray | None = None,
                     limited_factor: float | None = None, source: str = "predicted") -> None:
    """The truth's own noise floor on a refocusing-error axes (depths in mm): nothing when unknown.

    A dashed line labelled :data:`FLOOR_LABEL`: at ``per_depth`` over ``depths`` [m] where the
    floor was measured per depth, else horizontal at the max-RE ``floor``. With
    ``limited_factor``, the band below that multiple of the floor is shaded: a score inside
    it is limited by the truth's noise, not by the reconstruction.
    """
    if floor is None or not np.isfinite(floor):
        return
    label = f"{FLOOR_LABEL} ({source}, max RE {floor:.2g})"
    if per_depth is not None and depths is not None:
        ax.plot(np.asarray(depths) * 1e3, per_depth, ls="--", color="black", lw=1.0, label=label)
    else:
        ax.axhline(floor, ls="--", color="black", lw=1.0, label=label)
    if limited_factor:
        # From zero on a linear axis; on a logarithmic one (set before this call) from far below the floor.
        bottom = 0.0 if ax.get_yscale() == "linear" else floor * 1e-3
        ax.axhspan(bottom, limited_factor * floor, color="grey", alpha=0.15, lw=0,
                   label=f"limited by the truth (RE < {limited_factor:g} x floor)")


def mark_objects(ax, objects: Sequence[tuple[str, float]], *, span: tuple[float, float] | None = None):
    """The objects' depths (``(name, metres)``) on an axes of depths in mm: a rug at the bottom, names on top.

    Each object inside ``span`` (metres; default: the axes' current x range) gets a short
    tick at the bottom (one legend entry, :data:`OBJECTS_LABEL`) and its name as a tick
    label of a secondary x axis along the top. Returns that axis (``None`` when no object is shown).
    """
    low, high = (np.asarray(span) * 1e3) if span is not None else ax.get_xlim()
    shown = [(name, z * 1e3) for name, z in objects if low <= z * 1e3 <= high]
    for k, (_, z) in enumerate(shown):
        ax.axvline(z, ymin=0.0, ymax=0.06, color="tab:green", lw=2.0, label=OBJECTS_LABEL if k == 0 else None)
    if not shown:
        return None
    top = ax.secondary_xaxis("top")
    top.set_xticks([z for _, z in shown], [name for name, _ in shown])
    top.tick_params(axis="x", colors="tab:green", labelsize=7, labelrotation=90, length=4, width=1.5)
    return top


# ---------------------------------------------------------------------- placement
def placement_figure(placement: Placement):
    """The working-range sector and each plane's sampling line in the ``(w_x, w_u)`` plane; returns the figure.

    Plane ``i`` samples the line through the origin at ``theta_i`` from the
    ``w_u`` axis; ``theta = pi/2`` (the reference plane) is the ``w_x`` axis. The
    left panel is fitted to the sector (with a 10 % margin; its ``w_u`` axis is
    stretched when the sector is narrow, so the angles are not to scale), the right
    one shows the slice angles and the bins.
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
    (x_low, x_high), (y_low, y_high) = sector_extent(placement)
    pad_x, pad_y = 0.1 * (x_high - x_low), 0.1 * (y_high - y_low)
    full.set_xlim(x_low - pad_x, x_high + pad_x)
    full.set_ylim(y_low - pad_y, y_high + pad_y)
    full.set_xlabel(r"$\omega_u$ (normalised" + (", stretched)" if x_high - x_low < 0.5 * (y_high - y_low) else ")"))
    full.set_ylabel(r"$\omega_x$ (normalised)")
    full.legend(loc="lower right", fontsize=8)
    pad = 0.08 * (t_near - t_far)
    zoom.set_xlim(deg(t_far - pad), deg(t_near + pad))
    zoom.set_yticks([])
    zoom.set_xlabel(r"slice angle $\theta$ from the $\omega_u$ axis [deg] (shaded: working range; dotted: bins)")
    name = "Fourier-slice" if placement.rule == "fourier" else "uniform"
    fig.suptitle(f"{name} placement, f = {placement.focal_length * 1e3:.0f} mm, "
                 f"objects {placement.near:.3g} m to {placement.far:.3g} m, {len(placement.distances)} planes")
    return fig


def sector_extent(placement: Placement) -> tuple[tuple[float, float], tuple[float, float]]:
    """``((w_u min, max), (w_x min, max))`` of the sector and the slices on the unit circle (both signs)."""
    angles = np.r_[np.linspace(*placement.sector, 181), placement.angles]
    u, x = np.cos(angles), np.sin(angles)
    u_ext, x_ext = max(float(np.abs(u).max()), 1e-3), max(float(np.abs(x).max()), 1e-3)
    return (-u_ext, u_ext), (-x_ext, x_ext)


def plot_placement(placement: Placement, path: str | os.PathLike) -> Path:
    """Draw :func:`placement_figure` to the PNG ``path``."""
    return save_figure(placement_figure(placement), path)
