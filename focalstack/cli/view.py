"""``focalstack view``: a static page to refocus, move through and compare a light field in the browser."""

from __future__ import annotations

import click

from focalstack.cli.params import common_options, output_option
from focalstack.files import read_lightfield, read_stack
from focalstack.lightfield.viewer import VIEWER_FILES, check_inputs, page_data, write_viewer
from focalstack.output import check_output_folder, refuse_overwrite


@common_options
@click.command()
@click.argument("lightfield", metavar="LF.exr", type=click.Path(dir_okay=False))
@click.option("--truth", type=click.Path(dir_okay=False),
              help="Ground-truth light field: shown beside LF.exr with the difference and the refocusing-error curve.")
@click.option("--stack", type=click.Path(dir_okay=False),
              help="The measured focal stack: its planes divided by their weights.")
@output_option(required=True, type=click.Path(file_okay=False),
              help="Folder for index.html and its data; open index.html in any current browser (no server).")
def view(lightfield: str, truth: str | None, stack: str | None, output: str) -> None:
    """Write an interactive viewer of LF.exr: refocus (depth, click to focus, aperture), drag the
    viewpoint, compare with --truth; the state lives in the URL fragment (#depth=..&u=..&v=..&aperture=..).
    """

    refuse_overwrite([lightfield, truth, stack], folders=[(output, VIEWER_FILES)])
    check_output_folder(output)  # before the depth estimate and the score
    lf = read_lightfield(lightfield)
    true = read_lightfield(truth) if truth else None
    measured = read_stack(stack) if stack else None
    check_inputs(lf, true, measured, {"lightfield": lightfield, "truth": truth, "stack": stack})
    data = page_data(lf, truth=true, stack=measured, source=lightfield, truth_source=truth, stack_source=stack)
    page = write_viewer(output, data)
    click.echo(f"viewer: {page}")
