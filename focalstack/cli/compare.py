"""``focalstack compare``: several reconstructions against the truth, as one report."""

from __future__ import annotations

from pathlib import Path

import click

from focalstack.camera import check_same_camera, refocus_distance
from focalstack.cli.params import OBJECT_DISTANCE, common_options, output_option
from focalstack.files import read_lightfield, read_stack
from focalstack.lightfield.comparison import REPORT_FILES
from focalstack.lightfield.comparison import compare as write_report
from focalstack.output import check_output_folder, refuse_overwrite
from focalstack.progress import progress_bar
from focalstack.provenance import warn_if_different_renders


def _figure(ctx: click.Context, param: click.Parameter, values: tuple[str, ...]) -> list[tuple[str, str]]:
    pairs = []
    for text in values:
        caption, sep, path = text.partition("=")
        if not sep or not caption or not Path(path).is_file():
            raise click.BadParameter(f"{text!r}: expected CAPTION=FILE.png with an existing file")
        pairs.append((caption, path))
    return pairs


def _crop(ctx: click.Context, param: click.Parameter, text: str | None) -> tuple[int, int, int] | None:
    if text is None:
        return None
    parts = text.split(",")
    if len(parts) != 3 or not all(p.strip().isdigit() for p in parts) or int(parts[2]) < 7:
        raise click.BadParameter(f"{text!r}: expected X,Y,SIZE in pixels (whole numbers, SIZE at least 7)")
    return tuple(int(p) for p in parts)


@common_options
@click.command()
@click.argument("lightfields", metavar="LF.exr...", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--truth", required=True, type=click.Path(dir_okay=False), help="Ground-truth light field (EXR).")
@click.option("--stack", type=click.Path(dir_okay=False),
              help="The measured focal stack: shown in the report, and its trivial baseline (every view = "
                   "S_ref / w_ref) scored as the first row.")
@output_option("out", required=True, type=click.Path(file_okay=False), help="Folder for report.md and figures.")
@click.option("--figure", "figures", multiple=True, callback=_figure, metavar="CAPTION=FILE.png",
              help="Add a figure to the report (repeatable).")
@click.option("--title", default="Reconstruction report", show_default=True, help="Report title.")
@click.option("--refocus-depth", "refocus_depths", type=OBJECT_DISTANCE, multiple=True, metavar="METRES",
              help="Object distance [m] to refocus truth, baseline and every reconstruction at (repeatable; "
                   "default: the near end, middle and far end of the working range).")
@click.option("--photoreal", is_flag=True,
              help="Add the original study's Fig. 4b-e for the reconstruction of lowest max RE (needs --stack): "
                   "photoreal.png and photoreal.json.")
@click.option("--photoreal-crop", callback=_crop, metavar="X,Y,SIZE",
              help="The occlusion crop of --photoreal [px of the field of view] (default: the window with the "
                   "largest depth discontinuity in the truth's depth map).")
def compare(lightfields: tuple[str, ...], truth: str, stack: str | None, out: str,
            figures: list[tuple[str, str]], title: str, refocus_depths: tuple[float, ...], photoreal: bool,
            photoreal_crop: tuple[int, int, int] | None) -> None:
    """Score every LF.exr against --truth and write OUT/report.md with its figures.

    The report tabulates time, maximum and mean refocusing error, PSNR and SSIM of
    each reconstruction (and, with --stack, of the trivial baseline, with each max RE
    as a fraction of the baseline's) and the parameters each file records, draws RE
    against depth, the central views side by side with their errors and the refocused
    images at every --refocus-depth (also written to OUT/refocus/); scores.json holds
    the numbers. --photoreal adds the original study's photoreal figure (stack planes 1 and 5,
    all-in-focus images, occlusion crops with PSNR and SSIM, left/central/right views with the
    occluder's disparity, the stereo pair at the largest baseline) as photoreal.png.
    """
    if (photoreal or photoreal_crop) and not stack:
        raise click.UsageError("--photoreal needs --stack (the figure shows the measured planes)")
    if photoreal_crop and not photoreal:
        raise click.UsageError("--photoreal-crop needs --photoreal")
    refuse_overwrite([*lightfields, truth, stack, *(path for _, path in figures)], folders=[(out, REPORT_FILES)])
    check_output_folder(out)
    true = read_lightfield(truth)
    for z in refocus_depths:  # refused before anything is written
        refocus_distance(true.camera, object_distance_m=z)
    measured = None
    if stack:
        measured = read_stack(stack)
        check_same_camera(measured.camera, true.camera, aspects=("optics", "planes"),
                          what=f"{stack} is from another camera than {truth} in")
        warn_if_different_renders(measured, true, stack, truth)
    recs = [(Path(p), read_lightfield(p)) for p in progress_bar(lightfields, desc="reading", unit="file")]
    for path, rec in recs:
        warn_if_different_renders(rec, true, path, truth)
    report = write_report(recs, true, out, stack=measured, figures=figures, title=title,
                          refocus_depths=refocus_depths, photoreal=photoreal, photoreal_crop=photoreal_crop)
    click.echo(f"report: {report}")
