"""``focalstack view``: a static page to refocus, move through and compare light fields in the browser."""

from __future__ import annotations

import click

from focalstack.cli.params import DISTANCE, common_options, output_option
from focalstack.files import read_lightfield, read_stack
from focalstack.lightfield.viewer import VIEWER_FILES, check_inputs, page_data, write_viewer
from focalstack.output import check_output_folder, refuse_overwrite


@common_options
@click.command()
@click.argument("lightfields", metavar="LF.exr [LF2.exr ...]", nargs=-1, required=True,
                type=click.Path(dir_okay=False))
@click.option("--truth", type=click.Path(dir_okay=False),
              help="Ground-truth light field: shown beside each light field with the difference and the "
                   "refocusing-error curve.")
@click.option("--stack", type=click.Path(dir_okay=False),
              help="The measured focal stack: its planes divided by their weights.")
@click.option("--depth", type=DISTANCE, default=None,
              help="Object distance [m] the page opens at (default: where most of the first light field is "
                   "in focus, from its depth map).")
@output_option(required=True, type=click.Path(file_okay=False),
               help="Folder for index.html and its data; open index.html in any current browser (no server).")
def view(lightfields: tuple[str, ...], truth: str | None, stack: str | None, depth: float | None,
         output: str) -> None:
    """Write an interactive viewer of one or more light fields (a switch picks one): refocus (depth, click
    to focus, aperture), drag the viewpoint, zoom, depth overlay, EPI along a drawn line, PNG export,
    compare with --truth; the state lives in the URL fragment (#depth=..&u=..&v=..&aperture=..).
    """

    refuse_overwrite([*lightfields, truth, stack], folders=[(output, VIEWER_FILES)])
    check_output_folder(output)  # before the depth estimates and the scores
    fields = [read_lightfield(path) for path in lightfields]
    true = read_lightfield(truth) if truth else None
    measured = read_stack(stack) if stack else None
    check_inputs(fields, true, measured, {"lightfields": lightfields, "truth": truth, "stack": stack})
    data = page_data(fields, sources=lightfields, truth=true, stack=measured, truth_source=truth,
                     stack_source=stack, depth=depth)
    page = write_viewer(output, data)
    click.echo(f"viewer: {page}")
