"""``focalstack render``: render a scene into ``stack.exr``, ``lightfield.exr`` and PNG previews."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import click
import numpy as np

from ..recon.budget import Count
from ..recon.camera import Camera
from ..recon.errors import FocalstackError
from ..recon.files import GRIDS
from ..scenes import APERTURES

#: Most light-field pixels (open views x pixels per view, per channel) an automatic view count may
#: ask for: 2^25, a 128 MiB float32 light field per channel (the shipped disks at 11 views hold 15 M).
MAX_AUTO_LIGHTFIELD_PIXELS = 1 << 25
#: Most samples (stack and light field together) an automatic spp may trace: 2^32, about what the
#: shipped room at 512 px and its automatic views cost at 90 spp (an hour on two cores).
MAX_AUTO_SAMPLES = 1 << 32
#: The files of one render in its output folder (glob patterns): a new render replaces them all.
RENDER_SET = ("stack.exr", "lightfield.exr", "stack_sheet.png", "central_view.png", "lightfield_sheet.png",
              "previews/plane*.png")
#: Bytes a render holds per film value: the float64 sum and pass image, Mitsuba's float32 film and
#: the float32 result.
BYTES_PER_FILM_VALUE = 24


def write_previews(out: Path, stack, lightfield) -> list[Path]:
    """sRGB previews: each plane (own white level), a contact sheet of ``S_i / w_i``, the central view and all views."""
    from ..recon.files import write_png
    from ..recon.metrics import central_view
    from ..recon.plotting import contact_sheet

    written = [write_png(out / "previews" / f"plane{i:02d}.png", plane) for i, plane in enumerate(stack.data)]
    weights = stack.camera.weights.reshape(-1, *[1] * (stack.data.ndim - 1))
    # Dividing by w_i shows every plane at the scale of the mean radiance J_i, with one white level.
    written.append(write_png(out / "stack_sheet.png", contact_sheet(stack.data / weights, stack.camera.n_planes)))
    if lightfield is not None:
        cam = lightfield.camera
        q, p = central_view(cam)
        white = float(np.percentile(lightfield.data[cam.open_cells], 99.5))
        written.append(write_png(out / "central_view.png", lightfield.data[q, p], white=white))
        views = lightfield.data.reshape(-1, *lightfield.data.shape[2:])
        written.append(write_png(out / "lightfield_sheet.png", contact_sheet(views, cam.views[1]), white=white))
    return written


def parse_views(ctx, param, value: str) -> str | int:
    """``auto``, ``scene`` or a positive count (views per side, or samples per pixel for ``--spp``).

    A count may be written ``1e4``; the size checks then judge it.
    """
    text = str(value).strip().lower()
    if text in ("auto", "scene"):
        return text
    try:
        return Count().convert(text, param, ctx)
    except click.BadParameter:
        raise click.BadParameter(f"expected auto, scene or a positive integer, got {value!r}") from None


def auto_views(camera: Camera, margin: int, *,
               max_pixels: int = MAX_AUTO_LIGHTFIELD_PIXELS) -> tuple[int, str, dict]:
    r"""Views per side from :func:`focalstack.recon.adaptive.choose_sampling`, within a light-field budget.

    The count keeps the largest shift between neighbouring views,
    :math:`\max|b|\,du/dx` over the planes and the working range, at most one pixel.
    When that light field (``n_open`` views of ``(n + 2 margin)^2`` pixels) would exceed
    ``max_pixels``, the largest odd count within the budget is used and the reason says
    by how much the bound is missed. Returns the count, a one-line reason and the record
    for the provenance.
    """
    from ..recon.adaptive import MIN_VIEWS, choose_sampling, shear_per_view_px

    choice = choose_sampling(camera)
    pixels = (camera.resolution[0] + 2 * margin) * (camera.resolution[1] + 2 * margin)
    # n_open > n^2 / 2 for n >= 3 (a disc covers pi/4 of the grid), so larger counts cannot fit:
    # starting below them keeps a huge --resolution from building a camera per odd count.
    n = min(choice.views, max(MIN_VIEWS, 2 * int(math.isqrt(2 * max_pixels // pixels) // 2) + 1))
    while n > MIN_VIEWS and camera.with_grid(views=(n, n)).n_open * pixels > max_pixels:
        n -= 2
    shear = shear_per_view_px(camera, n)
    reason = f"views {n} x {n}: largest shear {shear:.3g} px per view cell"
    if n < choice.views:
        reason += (f" (the 1 px bound needs {choice.views} x {choice.views}, over the budget of "
                   f"{max_pixels / 1e6:.1f} M light-field pixels; --views {choice.views} renders it)")
    record = {"views": n, "rule": "auto", "max_shear_px": shear, "views_for_bound": choice.views,
              "lightfield_pixel_budget": max_pixels, "depth_range": list(choice.depth_range)}
    return n, reason, record


def auto_spp(scene, *, noise_target: float, pilot_spp: int, lightfield: bool,
             max_samples: int = MAX_AUTO_SAMPLES) -> tuple[int, str, dict]:
    r"""Samples per pixel for a relative noise target, from two pilot renders of the stack.

    :func:`focalstack.render.pipeline.pilot_noise` measures each plane's relative rms noise at
    ``pilot_spp`` on the scene's grid; :func:`focalstack.recon.adaptive.spp_for_noise` scales the
    worst plane's to ``noise_target`` (:math:`\sigma \propto 1/\sqrt{spp}`), capped at
    :data:`focalstack.recon.adaptive.MAX_AUTO_SPP` and at ``max_samples`` traced samples (the stack's
    ``N n^2`` pixels and, with ``lightfield``, the ``n_open (n + 2 margin)^2`` of the light
    field, per spp). Returns the spp, a one-line reason and the record for the provenance.
    """
    from ..recon.adaptive import MAX_AUTO_SPP, spp_for_noise

    from .pipeline import pilot_noise

    camera, margin = scene.camera, scene.render.margin
    pixels = camera.n_planes * camera.resolution[0] * camera.resolution[1]
    if lightfield:
        pixels += camera.n_open * (camera.resolution[0] + 2 * margin) * (camera.resolution[1] + 2 * margin)
    cap = max(1, min(MAX_AUTO_SPP, max_samples // pixels))
    pilot = pilot_noise(scene, spp=pilot_spp)
    spp, needed = spp_for_noise(pilot.noise, pilot_spp, noise_target, max_spp=cap)
    worst = int(np.argmax(pilot.noise))
    predicted = float(pilot.noise.max() * np.sqrt(pilot_spp / spp))
    reason = (f"spp {spp}: pilot 2 x {pilot_spp} spp in {pilot.seconds:.2f} s, worst plane {worst + 1} "
              f"{pilot.noise[worst]:.3g} relative noise -> {predicted:.3g} predicted (target {noise_target:g})")
    if needed > spp:
        reason += (f" (the target needs {needed} spp, over the cap of {cap} = min({MAX_AUTO_SPP}, "
                   f"{max_samples / 1e9:.2g} G samples); --spp {needed} renders it)")
    record = {"spp": spp, "spp_rule": "auto", "noise_target": noise_target, "pilot_spp": pilot_spp,
              "pilot_noise": [float(v) for v in pilot.noise], "predicted_noise": predicted, "spp_needed": needed,
              "spp_cap": cap, "pilot_seconds": round(pilot.seconds, 3)}
    return spp, reason, record


def check_render_budget(camera: Camera, settings, *, lightfield: bool, spp: int | None, pilot_spp: int) -> None:
    r"""Refuse, before any rendering, a render that cannot fit in memory or an EXR file, or runs too long.

    Memory: each film (the stack's ``N n^2`` pixels, the light field's
    ``n_open (n + 2 margin)^2``, times the colours) costs about
    :data:`BYTES_PER_FILM_VALUE` per value. Time: the traced samples, ``spp`` per film
    pixel (for ``spp=None``, the automatic choice: its two pilot stack renders of
    ``pilot_spp``; the render itself is capped at :data:`MAX_AUTO_SAMPLES`), at
    :data:`focalstack.recon.budget.RENDER_SAMPLES_PER_SECOND`.
    """
    from ..recon import budget
    from ..recon.files import MAX_CHANNELS

    colours = 3 if "rgb" in settings.variant else 1
    n_y, n_x = camera.resolution
    stack_px = camera.n_planes * n_y * n_x
    lf_px = budget.lightfield_samples(camera.n_open, camera.resolution, settings.margin) if lightfield else 0
    grid = f"{camera.views[0]} x {camera.views[1]} views ({camera.n_open} open) of {n_x + 2 * settings.margin} x " \
           f"{n_y + 2 * settings.margin} px"
    if lightfield and camera.n_open * colours > MAX_CHANNELS:
        raise FocalstackError(f"the light field of {grid} needs {camera.n_open * colours} EXR channels, more than "
                              f"the {MAX_CHANNELS} one file holds: use fewer --views or --no-lightfield")
    budget.check_memory(BYTES_PER_FILM_VALUE * colours * (stack_px + lf_px),
                        f"rendering {camera.n_planes} planes of {n_x} x {n_y} px"
                        + (f" and a light field of {grid}" if lightfield else ""),
                        "use a smaller --resolution" + (", fewer --views or --no-lightfield" if lightfield else ""))
    samples = 2 * pilot_spp * stack_px if spp is None else spp * (stack_px + lf_px)
    what = (f"the --spp auto pilot (2 x {pilot_spp} spp)" if spp is None else f"rendering {spp} spp") + \
        f" ({samples:.3g} samples at {budget.RENDER_SAMPLES_PER_SECOND:.0e} per second)"
    budget.check_time(samples / budget.RENDER_SAMPLES_PER_SECOND, what,
                      "use a smaller --pilot-spp" if spp is None else "use a smaller --spp, --resolution or --views")


@click.command()
@click.argument("scene")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="Output folder for stack.exr, lightfield.exr and the previews.")
@click.option("--spp", default="auto", show_default=True, callback=parse_views, metavar="auto|scene|N",
              help="Samples per pixel (per pixel and view for the light field). auto: for --noise-target on the "
                   "worst plane, from two pilot stack renders at --pilot-spp (recon.adaptive.spp_for_noise), at "
                   "most 1024 and 2^32 traced samples; scene: the scene file's render.spp (after -D; -D render.spp implies it); N: N.")
@click.option("--noise-target", type=click.FloatRange(min=0, min_open=True), default=0.05, show_default=True,
              help="Relative Monte Carlo noise that --spp auto aims for: rms over the pixels of the worst plane "
                   "divided by its mean signal (0.05 = 5 %).")
@click.option("--pilot-spp", type=Count(), default=4, show_default=True,
              help="Samples per pixel of each of the two pilot renders of --spp auto.")
@click.option("--seed", type=click.IntRange(0, 2**32 - 1), help="Sampler seed; the same seed gives the same files.")
@click.option("--resolution", type=Count(), help="Render N x N pixels with the same field of view.")
@click.option("--views", default="auto", show_default=True, callback=parse_views, metavar="auto|scene|N",
              help="Views per side of the aperture. auto: the fewest (odd, >= 3) for which neighbouring views "
                   "shift by at most 1 px over the planes and the working range (recon.adaptive.choose_sampling), "
                   "within a budget of 2^25 light-field pixels; scene: the scene file's camera.views (after -D; "
                   "-D camera.views or camera.du implies it); N: N x N.")
@click.option("--grid", type=click.Choice(GRIDS),
              help="Same pitch on every plane, or pitch scaled to the reference field.")
@click.option("--aperture", type=click.Choice(APERTURES),
              help="Continuous disc or the union of open light-field cells.")
@click.option("--variant", help="Mitsuba JIT variant, e.g. llvm_ad_mono or llvm_ad_rgb.")
@click.option("-D", "defines", multiple=True, metavar="KEY=VALUE",
              help="Override a scene-file entry, e.g. -D render.spp=16 -D camera.planes.count=3 (repeatable).")
@click.option("--no-lightfield", is_flag=True, help="Render the focal stack only.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
def render(scene: str, out_dir: Path, spp: str | int, noise_target: float, pilot_spp: int, seed: int | None,
           resolution: int | None, views: str | int, grid: str | None, aperture: str | None, variant: str | None,
           defines: tuple[str, ...], no_lightfield: bool, quiet: bool) -> None:
    """Render SCENE (a shipped name such as disks, room, uniform, or a .toml path) with Mitsuba.

    Writes OUT/stack.exr (one channel per plane, signal w_i J_i), OUT/lightfield.exr
    (one channel per open view, radiance on the reference plane) and sRGB previews.
    The options override the scene's [render] table (refused with a -D of the same
    key); -D overrides any key. The chosen views and spp and why (with the pilot's
    noise measurement) are printed and recorded under "sampling" in both files'
    provenance. The files are written as one set
    with one render id: an interrupted or failed render leaves the old set as it was,
    and a new one replaces every file of the old (RENDER_SET).
    """
    from .. import scenes
    from ..recon.files import write_lightfield, write_stack
    from ..recon.output import file_set, output_folder

    from . import require_renderer
    from .pipeline import render_scene

    require_renderer()
    if spp == "auto" and scenes.overrides_of(defines, "render.spp"):
        spp = "scene"  # an explicit -D render.spp is what the user asked for
        click.echo("-D render.spp sets the samples per pixel: --spp scene")
    options = {"spp": spp if isinstance(spp, int) else None, "seed": seed, "grid": grid, "aperture": aperture,
               "variant": variant}
    options = {key: value for key, value in options.items() if value is not None}
    for key, value in options.items():
        contrary = " ".join(f"-D {text}" for text in scenes.overrides_of(defines, f"render.{key}"))
        if contrary:
            raise FocalstackError(f"--{key} {value} and {contrary} both set render.{key}: give one of them")
    grid_overrides = " ".join(f"-D {text}" for text in scenes.view_grid_overrides(defines))
    if isinstance(views, int) and grid_overrides:
        raise FocalstackError(f"--views {views} and {grid_overrides} both set the view grid: give one of them "
                              "(--views scene uses the -D value)")
    loaded = scenes.load_scene(scene, defines, resolution=resolution,
                               views=views if isinstance(views, int) else None, settings=options)
    if views == "auto" and grid_overrides:
        views = "scene"  # an explicit view grid is what the user asked for, not the automatic one
        click.echo(f"{grid_overrides} sets the view grid: --views scene")
    if views == "auto":
        n, reason, sampling = auto_views(loaded.camera, loaded.render.margin)
        loaded = scenes.load_scene(scene, defines, resolution=resolution, views=n, settings=options)
    else:
        n = loaded.camera.views[0]
        rule = "scene file" if views == "scene" else "--views"
        reason = f"views {loaded.camera.views[0]} x {loaded.camera.views[1]} ({rule})"
        sampling = {"views": n, "rule": "scene" if views == "scene" else "fixed"}
    camera = loaded.camera
    check_render_budget(camera, loaded.render, lightfield=not no_lightfield,
                        spp=None if spp == "auto" else loaded.render.spp, pilot_spp=pilot_spp)
    from ..recon.adaptive import shear_per_view_px

    click.echo(f"scene {loaded.name}: {loaded.description}")
    click.echo(reason)
    output_folder(out_dir)  # an unusable --out fails now, not after the pilot or the render
    if spp == "auto":
        chosen, spp_reason, spp_record = auto_spp(loaded, noise_target=noise_target, pilot_spp=pilot_spp,
                                                      lightfield=not no_lightfield)
        loaded = replace(loaded, render=replace(loaded.render, spp=chosen))
    else:
        spp_reason = f"spp {loaded.render.spp} ({'--spp' if isinstance(spp, int) else 'scene file'})"
        spp_record = {"spp": loaded.render.spp, "spp_rule": "--spp" if isinstance(spp, int) else "scene file"}
    settings = loaded.render
    sampling |= {"max_shear_px": shear_per_view_px(camera), **spp_record}
    click.echo(spp_reason)
    click.echo(camera.describe())
    click.echo(f"{settings.variant}, {settings.spp} spp, seed {settings.seed}, grid {settings.grid}, "
               f"aperture {settings.aperture}, light-field margin {settings.margin} px")

    result = render_scene(loaded, lightfield=not no_lightfield, progress=not quiet, sampling=sampling)
    n_y, n_x = camera.resolution
    with file_set(out_dir, drop=RENDER_SET) as stage:
        write_stack(stage / "stack.exr", result.stack)
        if result.lightfield is not None:
            write_lightfield(stage / "lightfield.exr", result.lightfield)
        previews = write_previews(stage, result.stack, result.lightfield)
    click.echo(f"stack: {camera.n_planes} planes of {n_x} x {n_y} px in {result.seconds['stack']:.2f} s "
               f"({len(result.stack.provenance['passes'])} passes) -> {out_dir / 'stack.exr'}")
    if result.lightfield is not None:
        m = settings.margin
        click.echo(f"light field: {camera.n_open} views of {n_x + 2 * m} x {n_y + 2 * m} px in "
                   f"{result.seconds['lightfield']:.2f} s ({len(result.lightfield.provenance['passes'])} passes) "
                   f"-> {out_dir / 'lightfield.exr'}")
    click.echo(f"previews: {len(previews)} PNG files in {out_dir} (render {result.stack.provenance['render_id']})")
