"""``focalstack compare``: several reconstructions against the truth, as one report."""

from __future__ import annotations

from pathlib import Path

import click


def _figure(ctx: click.Context, param: click.Parameter, values: tuple[str, ...]) -> list[tuple[str, str]]:
    pairs = []
    for text in values:
        caption, sep, path = text.partition("=")
        if not sep or not caption or not Path(path).is_file():
            raise click.BadParameter(f"{text!r}: expected CAPTION=FILE.png with an existing file")
        pairs.append((caption, path))
    return pairs


@click.command()
@click.argument("lightfields", metavar="LF.exr...", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--truth", required=True, type=click.Path(dir_okay=False), help="Ground-truth light field (EXR).")
@click.option("--stack", type=click.Path(dir_okay=False), help="The measured focal stack, shown in the report.")
@click.option("-o", "--out", required=True, type=click.Path(file_okay=False), help="Folder for report.md and figures.")
@click.option("--figure", "figures", multiple=True, callback=_figure, metavar="CAPTION=FILE.png",
              help="Add a figure to the report (repeatable).")
@click.option("--title", default="Reconstruction report", show_default=True, help="Report title.")
def compare(lightfields: tuple[str, ...], truth: str, stack: str | None, out: str,
            figures: list[tuple[str, str]], title: str) -> None:
    """Score every LF.exr against --truth and write OUT/report.md with its figures.

    The report tabulates time, maximum and mean refocusing error, PSNR and SSIM of
    each reconstruction, draws RE against depth, the central views with their
    errors and refocused images across the working range; scores.json holds the
    numbers.
    """
    from tqdm import tqdm

    from ..files import read_lightfield, read_stack
    from ..report import compare as write_report

    true = read_lightfield(truth)
    recs = [(Path(p), read_lightfield(p)) for p in tqdm(lightfields, desc="reading", unit="file", leave=False)]
    report = write_report(recs, true, out, stack=read_stack(stack) if stack else None, figures=figures, title=title)
    click.echo(f"report: {report}")
