"""``focalstack info``: what a focal stack or light field holds, in a few lines instead of its JSON header."""

from __future__ import annotations

from pathlib import Path

import click

from focalstack.cli.params import common_options
from focalstack.describe import depth_summary, describe_lines, read_any, summary
from focalstack.files import DepthTruth
from focalstack.output import strict_json


@common_options
@click.command()
@click.argument("path", metavar="FILE.exr", type=click.Path(dir_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Print the facts as one JSON object.")
def info(path: str, as_json: bool) -> None:
    """Print what FILE.exr holds (a focal stack, light field, ground-truth depth or product image): its kind,
    camera, planes or views, render id, noise and provenance."""
    item = read_any(path)
    if isinstance(item, tuple):  # a product image (refocus, views, stereo, depth)
        channels, meta = item
        facts = {"file": str(path), "kind": "image", "product": meta.get("product"), "channels": sorted(channels),
                 "settings": meta.get("settings"), "provenance": meta.get("provenance", {})}
        source = facts["provenance"].get("source_provenance", {})
        lines = [f"{path}: {facts['product']} image, channels {', '.join(facts['channels'])}",
                 f"settings: {strict_json(facts['settings'])}",
                 f"from a light field made by: {source.get('command', '?')}"]
    elif isinstance(item, DepthTruth):
        facts, lines = depth_summary(path, item)
    else:
        facts = summary(Path(path), item)
        lines = describe_lines(facts, item)
    click.echo(strict_json(facts, indent=2) if as_json else "\n".join(lines))
