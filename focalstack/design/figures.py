"""Figures of a design: the Fourier sector with the chosen slices and the predicted refocusing error."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from focalstack.placement import image_distance, slice_angle
from focalstack.plotting import new_figure, save_figure


def design_figure(focal_length: float, working_range, designs: dict):
    """Left: the working-range sector and each design's slices in the ``(w_x, w_u)`` plane (angles to scale
    relative to each design's own reference plane); right: predicted RE against depth.

    ``designs`` maps a label to an :class:`~focalstack.design.expected_error.ExpectedError`.
    """
    fig = new_figure(11.0, 4.6)
    sector, curve = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    near, far = working_range
    colours = ["tab:red", "tab:green", "tab:purple", "tab:orange"]
    f_far, f_near = float(image_distance(focal_length, far)), float(image_distance(focal_length, near))
    for (label, result), colour in zip(designs.items(), colours):
        f_ref = float(result.distances[-1])
        t_far, t_near = float(slice_angle(f_far / f_ref)), float(slice_angle(f_near / f_ref))
        sector.axvspan(np.degrees(t_far), np.degrees(t_near), color=colour, alpha=0.08, lw=0)
        for i, theta in enumerate(slice_angle(result.distances / f_ref)):
            sector.axvline(np.degrees(theta), color=colour, lw=1.5, ls="-",
                           ymin=0.5 if colour == colours[0] else 0.0, ymax=1.0 if colour == colours[0] else 0.5,
                           label=label if i == 0 else None)
        curve.plot(result.depths, result.re, color=colour, marker=".", label=f"{label}: max {result.max_re:.4f}")
    sector.set_yticks([])
    sector.set_xlabel(r"slice angle $\theta$ [deg] (shaded: each design's working-range sector)")
    sector.legend(loc="lower left", fontsize=8)
    curve.set_xlabel("object distance [m]")
    curve.set_ylabel("predicted refocusing error")
    curve.set_ylim(bottom=0)
    curve.legend(fontsize=8)
    fig.suptitle(f"f = {focal_length * 1e3:.0f} mm, objects {near:.3g} m to {far:.3g} m")
    return fig


def plot_design(focal_length: float, working_range, designs: dict, path: str | os.PathLike) -> Path:
    """Draw :func:`design_figure` to the PNG ``path``."""
    return save_figure(design_figure(focal_length, working_range, designs), path)


def target_figure(answer):
    """Predicted max RE against the number of planes, rule and optimised, with the target."""
    fig = new_figure(6.0, 4.2)
    ax = fig.add_subplot(1, 1, 1)
    rule = [np.nan if r is None else r for r in answer.rule_max_re]
    ax.plot(answer.counts, rule, "o-", color="tab:blue", label="Fourier rule")
    ax.plot(answer.counts, answer.optimised_max_re, "s-", color="tab:red", label="optimised")
    ax.axhline(answer.target, color="k", ls=":", label=f"target {answer.target:g}")
    ax.set_xlabel("number of planes N")
    ax.set_ylabel("predicted max refocusing error")
    ax.legend(fontsize=8)
    return fig


def plot_target(answer, path: str | os.PathLike) -> Path:
    return save_figure(target_figure(answer), path)
