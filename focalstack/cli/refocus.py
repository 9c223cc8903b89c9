"""``focalstack refocus``: a light field refocused to a depth, or an all-in-focus image."""

from __future__ import annotations

import click

from focalstack.camera import refocus_distance
from focalstack.cli.params import DISTANCE, OBJECT_DISTANCE, Count, common_options, output_option, warn
from focalstack.cli.sizes import check_sweep
from focalstack.errors import FocalstackError
from focalstack.files import read_lightfield
from focalstack.lightfield import products
from focalstack.output import check_output_folder, file_set, refuse_overwrite
from focalstack.progress import progress_bar


@common_options
@click.command()
@click.argument("lightfield", type=click.Path(dir_okay=False))
@output_option(required=True, type=click.Path(dir_okay=False),
              help="Output PNG; the linear EXR goes beside it with the same name.")
@click.option("--depth", type=OBJECT_DISTANCE, help="Object distance to focus on [m].")
@click.option("--image-distance", type=DISTANCE, help="Image distance of the virtual plane behind the lens [m].")
@click.option("--all-in-focus", "fusion", type=click.Choice(products.FUSIONS),
              help="Instead of one depth: the central view, or every pixel refocused at its own depth.")
@click.option("--depths", type=Count(), default=32, show_default=True,
              help="Plane-sweep steps of the depth estimate behind --all-in-focus fusion.")
def refocus(lightfield: str, output: str, depth: float | None, image_distance: float | None,
            fusion: str | None, depths: int) -> None:
    """Refocus LIGHTFIELD (an EXR light field) to an object or image distance.

    Exactly one of --depth, --image-distance and --all-in-focus is needed.
    """
    if sum(x is not None for x in (depth, image_distance, fusion)) != 1:
        raise FocalstackError("give exactly one of --depth, --image-distance or --all-in-focus")
    stem = products.output_stem(output)
    refuse_overwrite([lightfield], [stem.parent / f"{stem.name}.png", stem.parent / f"{stem.name}.exr"])
    check_output_folder(stem.parent)
    lf = read_lightfield(lightfield)
    if fusion is None:
        distance = refocus_distance(lf.camera, object_distance_m=depth, image_distance_m=image_distance)
        image = products.refocus(lf, image_distance=distance)
        z = float(products.depth_of_shear(lf.camera, lf.camera.reference_distance / distance - 1))
        settings = {"image_distance": distance, "object_distance": z}
        click.echo(f"refocused to F = {distance * 1e3:.4f} mm (objects at {z * 1e3:.1f} mm)")
        near, far = lf.camera.working_range or (z, z)
        if not near <= z <= far:  # computable, but outside the depths the camera was designed to focus
            warn(f"objects at {z * 1e3:.1f} mm lie outside the camera's working range {near:g}-{far:g} m (the "
                 f"depths its focal stack covers)")
    else:
        if fusion == "fusion":
            check_sweep(lf, depths)  # the plane sweep's cost volume, refused with its estimate

            bar = lambda steps: progress_bar(steps, desc="plane sweep", unit="depth")  # noqa: E731
            image = products.all_in_focus(lf, method="fusion", depths=depths, progress=bar)
        else:
            image = products.all_in_focus(lf, method="central")
        settings = {"all_in_focus": fusion, "depths": depths if fusion == "fusion" else None}
    with file_set(stem.parent) as stage:  # the EXR and its PNG appear together or not at all
        written = products.write_product(stage / stem.name, image, product="refocus", lightfield=lf,
                                         source=lightfield, **settings)
    click.echo("wrote " + ", ".join(str(stem.parent / p.name) for p in written))
