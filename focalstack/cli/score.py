"""``focalstack score``: refocusing error sweep and view quality of a reconstruction."""

from __future__ import annotations

import warnings
from typing import Sequence

import click
import numpy as np

from focalstack.cli.params import common_options, warn
from focalstack.errors import FocalstackError
from focalstack.files import read_lightfield
from focalstack.output import refuse_overwrite, strict_json
from focalstack.plotting import mark_objects, mark_truth_floor, new_figure, object_depths, save_figure
from focalstack.provenance import warn_if_different_renders
from focalstack.recon.metrics import TRUTH_LIMITED_FACTOR, TruthFloorWarning, score_lightfield, truth_noise_floor


@common_options
@click.command()
@click.argument("lightfield", metavar="LF.exr", type=click.Path(dir_okay=False))
@click.option("--truth", required=True, type=click.Path(dir_okay=False), help="Ground-truth light field (EXR).")
@click.option("--json", "as_json", is_flag=True,
              help='Print one JSON object: "re" (list of {"depth", "re"}), "max_re", "mean_re", "psnr", "ssim" '
                   '(null with "undefined" for a constant truth).')
@click.option("--plot", type=click.Path(dir_okay=False), help="Draw RE against depth and PSNR per view to this PNG.")
@click.option("--truth-floor", "other_truth", type=click.Path(dir_okay=False), metavar="OTHER_TRUTH.exr",
              help="A second render of the truth with another seed: report the truth's own Monte Carlo noise floor "
                   "(the pair's error over sqrt 2) beside the scores.")
def score(lightfield: str, truth: str, as_json: bool, plot: str | None, other_truth: str | None) -> None:
    """Score LF.exr against --truth on the reference field of view.

    RE(z) = ||F_z L - F_z L_true|| / ||F_z L_true|| for 25 object depths across the
    camera's working range (the refocus operator F_z works on the margin both light
    fields share), then PSNR and SSIM of every sub-aperture view; "psnr" and "ssim"
    in the JSON are those of the central view.

    With --truth-floor, OTHER_TRUTH.exr (the same scene rendered with another seed)
    is scored against --truth: its RE over sqrt(2), and its PSNR plus 3.01 dB, are the
    noise floor of one truth, the score a perfect reconstruction would get. It adds
    in quadrature (RE^2 = RE_rec^2 + RE_floor^2), so an RE near the floor says the
    truth, not the reconstruction, limits the score ("truth_floor" in the JSON).
    """

    refuse_overwrite([lightfield, truth, other_truth], [plot] if plot else [])
    reconstruction, true = read_lightfield(lightfield), read_lightfield(truth)
    floor = None
    if other_truth:
        other = read_lightfield(other_truth)
        if other.data.shape == true.data.shape and np.array_equal(other.data, true.data):
            raise FocalstackError(f"{other_truth} is identical to {truth}: the noise floor needs a second render "
                                  f"of the scene with another seed")
        floor = truth_noise_floor(other, true)
    warn_if_different_renders(reconstruction, true, lightfield, truth)  # a reconstruction's render is its stack's
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", TruthFloorWarning)
        result = score_lightfield(reconstruction, true, truth_floor=None if floor is None else floor["max_re"])
    sweep, quality = result.pop("sweep"), result.pop("quality")
    if floor is not None:
        result["truth_floor"] = {"max_re": floor["max_re"], "mean_re": floor["mean_re"],
                                 "psnr": floor["psnr_central"], "psnr_min": floor["psnr_min"], "pair": floor["pair"],
                                 "re": [float(e) for e in floor["re"]]}
    if plot:
        save_figure(score_figure(sweep, quality, floor=result["truth_floor_max_re"],
                                 floor_per_depth=None if floor is None else floor["re"],
                                 objects=object_depths(true.provenance)), plot)
    if as_json:
        click.echo(strict_json(result))
    else:
        _print_scores(sweep, quality, floor, other_truth, plot)
    for warning in caught:
        warn(str(warning.message))


def _print_scores(sweep: dict, quality: dict, floor: dict | None, other_truth, plot) -> None:
    """The text form of ``score``: the error per depth, the views' quality, the truth's floor."""
    click.echo(f"refocusing error over {len(sweep['depths'])} depths "
               f"({sweep['depths'][0] * 1e3:.1f} to {sweep['depths'][-1] * 1e3:.1f} mm): "
               f"max {sweep['max_re']:.4f}, mean {sweep['mean_re']:.4f}")
    click.echo(f"{'depth [mm]':>11}  {'RE':>8}")
    for z, e in zip(sweep["depths"], sweep["re"]):
        click.echo(f"{z * 1e3:>11.1f}  {e:>8.4f}")
    if "undefined" in quality:
        click.echo(quality["undefined"])
    else:
        click.echo(f"central view {tuple(quality['central_view'])}: PSNR {quality['psnr_central']:.2f} dB, "
                   f"SSIM {quality['ssim_central']:.4f}; mean over views: PSNR {quality['psnr_mean']:.2f} dB, "
                   f"SSIM {quality['ssim_mean']:.4f}")
    if floor is not None:
        view = "" if floor["psnr_central"] is None else f"; central-view PSNR {floor['psnr_central']:.2f} dB"
        click.echo(f"noise floor of the truth (against {other_truth}, pair / sqrt 2): max RE {floor['max_re']:.4f}, "
                   f"mean {floor['mean_re']:.4f}{view}")
    if plot:
        click.echo(f"plot: {plot}")


def score_figure(sweep: dict, quality: dict, *, floor: float | None = None,
                 floor_per_depth: np.ndarray | None = None, objects: Sequence[tuple[str, float]] = ()):
    """RE against depth (with the truth's noise floor and the objects' depths) and PSNR per view; the figure.

    ``floor`` is the truth's max-RE floor, ``floor_per_depth`` the floor at each sweep depth
    where ``--truth-floor`` measured it (else the floor is the render's prediction, a
    horizontal line); ``objects`` (``(name, metres)``) are marked where they lie in the sweep.
    """
    fig = new_figure(10.0, 4.0)
    ax_re, ax_views = fig.subplots(1, 2, width_ratios=[1.4, 1])
    ax_re.plot(np.asarray(sweep["depths"]) * 1e3, sweep["re"], "o-", ms=3, label="refocusing error")
    mark_truth_floor(ax_re, floor, depths=None if floor_per_depth is None else sweep["depths"],
                     per_depth=floor_per_depth, limited_factor=TRUTH_LIMITED_FACTOR,
                     source="predicted" if floor_per_depth is None else "measured")
    mark_objects(ax_re, objects, span=(float(np.min(sweep["depths"])), float(np.max(sweep["depths"]))))
    ax_re.set_ylim(bottom=0)
    if len(ax_re.get_legend_handles_labels()[1]) > 1:
        ax_re.legend(fontsize=7)
    ax_re.set_xlabel("object distance [mm]")
    ax_re.set_ylabel("refocusing error")
    ax_re.set_title(f"max {sweep['max_re']:.3f}, mean {sweep['mean_re']:.3f}")
    ax_re.grid(alpha=0.3)
    ax_views.set_xlabel("view column u")
    ax_views.set_ylabel("view row v")
    if "undefined" in quality:
        ax_views.set_title("PSNR undefined (constant truth)")
    else:
        finite = np.where(np.isfinite(quality["psnr"]), quality["psnr"], np.nan)
        image = ax_views.imshow(finite, cmap="viridis")
        ax_views.set_title("PSNR per view [dB]")
        fig.colorbar(image, ax=ax_views).set_label("PSNR [dB]")
    return fig
