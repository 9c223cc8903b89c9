"""``focalstack synth``: a focal stack from any light field, through the analytic model, with detector noise."""

from __future__ import annotations

import click

from focalstack.cli.params import Count, Real, common_options, output_option
from focalstack.errors import FocalstackError
from focalstack.files import read_lightfield, write_stack
from focalstack.lightfield import synthesis
from focalstack.noise import NoiseModel, nonnegative_signal
from focalstack.output import refuse_overwrite
from focalstack.placement import RULES

#: Most planes ``--planes`` places: far beyond any stack of graphene layers (each takes 2.3 % of the light).
MAX_PLANES = 1000


def _plane_spec(text: str, f_ref: float):
    """``auto``, a count, or distances with ``ref`` standing for the light field's ``F_ref``."""
    if text == "auto":
        return text
    if "," not in text and text.strip().lower() != "ref":
        try:  # a count, written 5 or 5e0
            return Count(minimum=1, maximum=MAX_PLANES).convert(text, None, None)
        except click.BadParameter as exc:
            if "whole number" not in exc.message:
                raise FocalstackError(f"--planes: {exc.message}") from None
    try:
        return [f_ref if s.strip().lower() == "ref" else float(s) for s in text.split(",")]
    except ValueError:
        raise FocalstackError(f"--planes wants auto, a count or image distances F1,F2,... in metres (ref: the light "
                              f"field's reference plane), got {text!r}") from None


@common_options
@click.command()
@click.argument("lightfield", type=click.Path(dir_okay=False))
@output_option(required=True, type=click.Path(dir_okay=False), help="Focal-stack EXR to write.")
@click.option("--planes", default="auto", show_default=True,
              help="auto (the light field's planes), a count N (placed by --rule over the working range, "
                   "scaled so the last is the light field's reference plane) or image distances F1,F2,... [m], "
                   "one of them the reference plane: 'ref' or its distance to 1e-6.")
@click.option("--rule", type=click.Choice(RULES), default="fourier", show_default=True, help="Placement rule for a count.")
@click.option("--layers", type=Count(), help="Graphene layers per transparent plane (default 1).")
@click.option("--photons", type=Real(0),
              help="Photon budget: expected electrons per pixel for radiance 1 at weight 1 (enables noise).")
@click.option("--read-noise", type=Real(0, low_inclusive=True), default=0.0, show_default=True, help="Read noise [electrons rms].")
@click.option("--seed", type=Count(0), default=0, show_default=True, help="Seed of the noise generator.")
def synth(lightfield: str, output: str, planes: str, rule: str, layers: int | None, photons: float | None,
          read_noise: float, seed: int) -> None:
    """Simulate the stack the camera would record of LIGHTFIELD (S = W A L, DESIGN.md section 3).

    Without --photons the stack is noise-free; with it each pixel gets Poisson shot
    noise and Gaussian read noise (DESIGN.md section 1), recorded in the header.
    """

    if photons is None and read_noise:
        raise FocalstackError("--read-noise needs --photons (read noise is in electrons)")
    noise = None if photons is None else NoiseModel(photons, read_noise, seed)
    refuse_overwrite([lightfield], [output])
    lf = read_lightfield(lightfield)
    if noise is not None:
        nonnegative_signal(lf.data, lightfield)  # names the file, not the stack made from it
    spec = _plane_spec(planes, lf.camera.reference_distance)
    stack = synthesis.synthesize_stack(lf, planes=spec, rule=rule, layers=layers, noise=noise,
                                       source=lightfield)
    write_stack(output, stack)
    record = stack.extra["synth"]
    click.echo(stack.camera.describe())
    if "covered_range" in record:
        near, far = record["covered_range"]
        z_ref = stack.camera.focus_distances[-1]
        click.echo(f"note: the light field's reference plane is focused at {z_ref * 1e3:.1f} mm, inside the working range: the {rule} rule's planes cover {near * 1e3:.1f} to "
                   f"{far * 1e3:.1f} mm (planes in front of the reference plane cannot focus nearer)")
    elif record.get("scale", 1.0) != 1.0:
        click.echo(f"note: the {rule} rule's planes were scaled by {record['scale']:.6f} onto the light field's "
                   "reference plane (slice angles kept, focus distances moved)")
    border = record["boundary"]["unexplained_border_px"]
    if border:
        click.echo(f"note: the light field's margin is {record['boundary']['margin']} px, the planes need "
                   f"{record['boundary']['required_margin']}: the outer {border} px see zeros beyond the grid")
    if noise is not None:
        click.echo(f"noise: {photons:g} photons at weight 1, read noise {read_noise:g} e-, seed {seed}")
    click.echo(f"wrote {output}")
