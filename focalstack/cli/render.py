"""``focalstack render``: render a scene into ``stack.exr``, ``lightfield.exr``, ``depth.exr`` and PNG previews."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import click
import numpy as np

from focalstack import limits as budget
from focalstack import scenes
from focalstack.camera import APERTURES, GRIDS, Camera
from focalstack.cli.params import Count, Real, common_options, output_option
from focalstack.design.sampling import MAX_AUTO_SPP, MIN_VIEWS, choose_sampling, shear_per_view_px, spp_for_noise
from focalstack.errors import FocalstackError
from focalstack.files import MAX_CHANNELS, write_depth_truth, write_lightfield, write_png, write_stack
from focalstack.output import file_set, output_folder
from focalstack.plotting import labelled_sheet, plane_labels, save_figure, view_sheet
from focalstack.recon.metrics import central_view
from focalstack.render import require_renderer
from focalstack.render.pipeline import pilot_noise, render_scene
from focalstack.simulation import (
    LIGHTFIELD_PILOT_SPP,
    MAX_AUTO_SAMPLES,
    TRUTH_PSNR_TARGET,
    TRUTH_RE_TARGET,
    choose_lightfield_spp,
)

#: Most light-field pixels (open views x pixels per view, per channel) an automatic view count may
#: ask for: 2^25, a 128 MiB float32 light field per channel (the shipped disks at 11 views hold 15 M).
MAX_AUTO_LIGHTFIELD_PIXELS = 1 << 25
#: The files of one render in its output folder (glob patterns): a new render replaces them all.
RENDER_SET = ("stack.exr", "lightfield.exr", "depth.exr", "stack_sheet.png", "central_view.png", "lightfield_sheet.png",
              "previews/plane*.png")
#: The light field's spp rules of ``--lightfield-spp`` besides a count.
LIGHTFIELD_SPP_RULES = ("auto", "same")
#: Bytes a render holds per film value: the float64 sum and pass image, Mitsuba's float32 film and
#: the float32 result.
BYTES_PER_FILM_VALUE = 24


def write_previews(out: Path, stack, lightfield) -> list[Path]:
    """sRGB previews: each plane (own white level), a labelled sheet of ``S_i / w_i``, the central view and all views.

    ``stack_sheet.png`` titles each plane with its number (from 1), image distance and
    weight (:func:`focalstack.plotting.plane_labels`); ``lightfield_sheet.png`` puts every
    view on its aperture cell with the view columns and rows on its axes.
    """

    written = [write_png(out / "previews" / f"plane{i:02d}.png", plane) for i, plane in enumerate(stack.data)]
    weights = stack.camera.weights.reshape(-1, *[1] * (stack.data.ndim - 1))
    # Dividing by w_i shows every plane at the scale of the mean radiance J_i, with one white level.
    written.append(save_figure(stack_sheet_figure(stack.data / weights, stack.camera), out / "stack_sheet.png"))
    if lightfield is not None:
        cam = lightfield.camera
        q, p = central_view(cam)
        white = float(np.percentile(lightfield.data[cam.open_cells], 99.5))
        written.append(write_png(out / "central_view.png", lightfield.data[q, p], white=white))
        written.append(save_figure(view_sheet(lightfield.data, white=white,
                                              title=f"all {cam.views[0]} x {cam.views[1]} views ({cam.n_open} open), "
                                                    f"margin {lightfield.margin} px"),
                                   out / "lightfield_sheet.png"))
    return written


def stack_sheet_figure(planes: np.ndarray, camera: Camera):
    """The planes ``S_i / w_i`` side by side at one white level, each labelled ``plane k: F = ... mm, w = ...``."""
    return labelled_sheet(planes, plane_labels(camera),
                          title="S_i / w_i: each plane divided by its detection weight (one white level)")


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


def parse_lightfield_spp(ctx, param, value: str) -> str | int:
    """``auto``, ``same`` or a positive count of samples per pixel and view (``1e3`` allowed)."""
    text = str(value).strip().lower()
    if text in LIGHTFIELD_SPP_RULES:
        return text
    try:
        return Count().convert(text, param, ctx)
    except click.BadParameter:
        raise click.BadParameter(f"expected auto, same or a positive integer, got {value!r}") from None


def auto_views(camera: Camera, margin: int, *,
               max_pixels: int = MAX_AUTO_LIGHTFIELD_PIXELS) -> tuple[int, str, dict]:
    r"""Views per side from :func:`focalstack.design.sampling.choose_sampling`, within a light-field budget.

    The count keeps the largest shift between neighbouring views,
    :math:`\max|b|\,du/dx` over the planes and the working range, at most one pixel.
    When that light field (``n_open`` views of ``(n + 2 margin)^2`` pixels) would exceed
    ``max_pixels``, the largest odd count within the budget is used and the reason says
    by how much the bound is missed. Returns the count, a one-line reason and the record
    for the provenance.
    """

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
    ``pilot_spp`` on the scene's grid; :func:`focalstack.design.sampling.spp_for_noise` scales the
    worst plane's to ``noise_target`` (:math:`\sigma \propto 1/\sqrt{spp}`), capped at
    :data:`focalstack.design.sampling.MAX_AUTO_SPP` and at ``max_samples`` traced samples (the stack's
    ``N n^2`` pixels and, with ``lightfield``, the ``n_open (n + 2 margin)^2`` of the light
    field, per spp). Returns the spp, a one-line reason and the record for the provenance.
    """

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


def check_render_budget(camera: Camera, settings, *, lightfield: bool, spp: int | None, pilot_spp: int,
                        lightfield_spp: int | str = "same") -> None:
    r"""Refuse, before any rendering, a render that cannot fit in memory or an EXR file, or runs too long.

    Memory: each film (the stack's ``N n^2`` pixels, the light field's
    ``n_open (n + 2 margin)^2``, times the colours) costs about
    :data:`BYTES_PER_FILM_VALUE` per value. Time: the traced samples, ``spp`` per film
    pixel (for ``spp=None``, the automatic choice: its two pilot stack renders of
    ``pilot_spp``; the render itself is capped at :data:`MAX_AUTO_SAMPLES`), at
    :data:`focalstack.limits.RENDER_SAMPLES_PER_SECOND`. The light field traces
    ``lightfield_spp`` per pixel: a count, ``"same"`` (the stack's) or ``"auto"`` (its
    two pilot renders of :data:`LIGHTFIELD_PILOT_SPP`; the render itself is capped too).
    """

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
    samples = 2 * pilot_spp * stack_px if spp is None else spp * stack_px
    parts = [f"the --spp auto pilot (2 x {pilot_spp} spp)" if spp is None else f"rendering {spp} spp"]
    if lightfield and lightfield_spp == "auto":
        samples += 2 * LIGHTFIELD_PILOT_SPP * lf_px
        parts.append(f"the --lightfield-spp auto pilot (2 x {LIGHTFIELD_PILOT_SPP} spp)")
    elif lightfield_spp == "same":
        samples += 0 if spp is None else spp * lf_px  # lf_px is 0 without a light field
    elif lightfield:
        samples += lightfield_spp * lf_px
        parts.append(f"a light field of {lightfield_spp} spp")
    what = " and ".join(parts) + f" ({samples:.3g} samples at {budget.RENDER_SAMPLES_PER_SECOND:.0e} per second)"
    advice = "use a smaller --pilot-spp" if spp is None else "use a smaller --spp, --resolution or --views"
    if lightfield and isinstance(lightfield_spp, int):
        advice += " or --lightfield-spp"
    budget.check_time(samples / budget.RENDER_SAMPLES_PER_SECOND, what, advice)


@common_options
@click.command()
@click.argument("scene")
@output_option("out_dir", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="Output folder for stack.exr, lightfield.exr and the previews.")
@click.option("--spp", default="auto", show_default=True, callback=parse_views, metavar="auto|scene|N",
              help="Samples per pixel (per pixel and view for the light field). auto: for --noise-target on the "
                   "worst plane, from two pilot stack renders at --pilot-spp (noise falls as 1/sqrt(spp)), at "
                   "most 1024 and 2^32 traced samples; scene: the scene file's render.spp (after -D; -D render.spp implies it); N: N.")
@click.option("--noise-target", type=Real(0), default=0.05, show_default=True,
              help="Relative Monte Carlo noise that --spp auto aims for: rms over the pixels of the worst plane "
                   "divided by its mean signal (0.05 = 5 %).")
@click.option("--pilot-spp", type=Count(), default=4, show_default=True,
              help="Samples per pixel of each of the two pilot renders of --spp auto.")
@click.option("--lightfield-spp", default="auto", show_default=True, callback=parse_lightfield_spp,
              metavar="auto|same|N",
              help="Samples per pixel and view of the ground-truth light field. auto: the fewest that bring the "
                   "truth's own noise floor to --truth-re-target and --truth-psnr-target, from two pilot light-field "
                   "renders at 1 spp (their difference is pure noise), at most 1024; "
                   "same: the stack's spp; N: N.")
@click.option("--truth-re-target", type=Real(0), default=TRUTH_RE_TARGET,
              show_default=True,
              help="Noise floor of the truth that --lightfield-spp auto aims for: the refocusing error of its noise, "
                   "max over the sweep depths (10 % of a reconstruction's RE raises it by 0.5 %).")
@click.option("--truth-psnr-target", type=Real(0), default=TRUTH_PSNR_TARGET,
              show_default=True,
              help="Floor of the worst view's PSNR [dB] (the truth's noise against its data range) that "
                   "--lightfield-spp auto aims for.")
@click.option("--seed", type=Count(0, 2**32 - 1), help="Sampler seed; the same seed gives the same files.")
@click.option("--resolution", type=Count(), help="Render N x N pixels with the same field of view.")
@click.option("--views", default="auto", show_default=True, callback=parse_views, metavar="auto|scene|N",
              help="Views per side of the aperture. auto: the fewest (odd, >= 3) for which neighbouring views "
                   "shift by at most 1 px over the planes and the working range, "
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
def render(scene: str, out_dir: Path, spp: str | int, noise_target: float, pilot_spp: int,
           lightfield_spp: str | int, truth_re_target: float, truth_psnr_target: float, seed: int | None,
           resolution: int | None, views: str | int, grid: str | None, aperture: str | None, variant: str | None,
           defines: tuple[str, ...], no_lightfield: bool) -> None:
    """Render SCENE (a shipped name such as disks, room, uniform, or a .toml path) with Mitsuba.

    Writes OUT/stack.exr (one channel per plane, signal w_i J_i), OUT/lightfield.exr
    (one channel per open view, radiance on the reference plane), OUT/depth.exr (the
    central view's true depth Z [m], +inf where nothing is hit, and its HCI disparity
    [px per view step], ray cast once per pixel centre) and sRGB previews.
    The options override the scene's [render] table (refused with a -D of the same
    key); -D overrides any key. The chosen views and spp and why (with the pilot's
    noise measurement) are printed and recorded under "sampling" in both files'
    provenance, the light field's spp and its predicted noise floor under
    "sampling.lightfield". The files are written as one set
    with one render id: an interrupted or failed render leaves the old set as it was,
    and a new one replaces every file of the old (its previews included).
    """

    require_renderer()
    spp = _spp_rule(spp, defines)
    options = _render_options(defines, spp=spp, seed=seed, grid=grid, aperture=aperture, variant=variant)
    loaded, reason, sampling = _load_with_views(scene, defines, resolution=resolution, views=views, options=options)
    camera = loaded.camera
    check_render_budget(camera, loaded.render, lightfield=not no_lightfield,
                        spp=None if spp == "auto" else loaded.render.spp, pilot_spp=pilot_spp,
                        lightfield_spp=lightfield_spp)

    click.echo(f"scene {loaded.name}: {loaded.description}")
    click.echo(reason)
    output_folder(out_dir)  # an unusable --out fails now, not after the pilot or the render
    loaded, spp_reason, spp_record = _choose_spp(loaded, spp, noise_target=noise_target, pilot_spp=pilot_spp,
                                                 lightfield=not no_lightfield and lightfield_spp == "same")
    settings = loaded.render
    sampling |= {"max_shear_px": shear_per_view_px(camera), **spp_record}
    click.echo(spp_reason)
    lf_spp = None
    if not no_lightfield:
        lf_spp, lf_reason, sampling["lightfield"] = choose_lightfield_spp(
            loaded, lightfield_spp, re_target=truth_re_target, psnr_target=truth_psnr_target)
        click.echo(lf_reason)
    click.echo(camera.describe())
    click.echo(_settings_line(settings, lf_spp))

    result = render_scene(loaded, lightfield=not no_lightfield, progress=True, sampling=sampling,
                          lightfield_spp=lf_spp)
    previews = _write_render_set(out_dir, result)
    _echo_written(out_dir, camera, settings, result, previews)


def _spp_rule(spp: str | int, defines: tuple[str, ...]) -> str | int:
    """The ``--spp`` rule to follow: ``scene`` (said so) where ``auto`` meets an explicit ``-D render.spp``."""
    if spp == "auto" and scenes.overrides_of(defines, "render.spp"):
        spp = "scene"  # an explicit -D render.spp is what the user asked for
        click.echo("-D render.spp sets the samples per pixel: --spp scene")
    return spp


def _render_options(defines: tuple[str, ...], *, spp: str | int, seed: int | None, grid: str | None,
                    aperture: str | None, variant: str | None) -> dict[str, str | int]:
    """The ``[render]`` keys the options set (a count for ``spp`` only), refusing any a ``-D`` sets too."""
    options = {"spp": spp if isinstance(spp, int) else None, "seed": seed, "grid": grid, "aperture": aperture,
               "variant": variant}
    options = {key: value for key, value in options.items() if value is not None}
    for key, value in options.items():
        contrary = " ".join(f"-D {text}" for text in scenes.overrides_of(defines, f"render.{key}"))
        if contrary:
            raise FocalstackError(f"--{key} {value} and {contrary} both set render.{key}: give one of them")
    return options


def _load_with_views(scene: str, defines: tuple[str, ...], *, resolution: int | None, views: str | int,
                     options: dict[str, str | int]) -> tuple[scenes.Scene, str, dict]:
    """The scene loaded with the view grid ``--views`` asks for, the one-line reason and the sampling record."""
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
    return loaded, reason, sampling


def _choose_spp(loaded: scenes.Scene, spp: str | int, *, noise_target: float, pilot_spp: int,
                lightfield: bool) -> tuple[scenes.Scene, str, dict]:
    """The scene at the stack's spp (``auto``: :func:`auto_spp`), the one-line reason and the sampling record."""
    if spp == "auto":
        chosen, spp_reason, spp_record = auto_spp(loaded, noise_target=noise_target, pilot_spp=pilot_spp,
                                                  lightfield=lightfield)
        loaded = replace(loaded, render=replace(loaded.render, spp=chosen))
    else:
        spp_reason = f"spp {loaded.render.spp} ({'--spp' if isinstance(spp, int) else 'scene file'})"
        spp_record = {"spp": loaded.render.spp, "spp_rule": "--spp" if isinstance(spp, int) else "scene file"}
    return loaded, spp_reason, spp_record


def _settings_line(settings: scenes.RenderSettings, lf_spp: int | None) -> str:
    """The one line of render settings printed before rendering."""
    return (f"{settings.variant}, {settings.spp} spp" + ("" if lf_spp is None else f" (light field {lf_spp})")
            + f", seed {settings.seed}, grid {settings.grid}, aperture {settings.aperture}, "
            f"light-field margin {settings.margin} px")


def _write_render_set(out_dir: Path, result) -> list[Path]:
    """Write the stack, the light field and the previews into ``out_dir`` as one set; return the previews."""
    with file_set(out_dir, drop=RENDER_SET) as stage:
        write_stack(stage / "stack.exr", result.stack)
        if result.lightfield is not None:
            write_lightfield(stage / "lightfield.exr", result.lightfield)
        if result.depth is not None:
            write_depth_truth(stage / "depth.exr", result.depth)
        previews = write_previews(stage, result.stack, result.lightfield)
    return previews


def _echo_written(out_dir: Path, camera: Camera, settings: scenes.RenderSettings, result,
                  previews: list[Path]) -> None:
    """Print what the render wrote: its files, their sizes and render times."""
    n_y, n_x = camera.resolution
    click.echo(f"stack: {camera.n_planes} planes of {n_x} x {n_y} px in {result.seconds['stack']:.2f} s "
               f"({len(result.stack.provenance['passes'])} passes) -> {out_dir / 'stack.exr'}")
    if result.lightfield is not None:
        m = settings.margin
        click.echo(f"light field: {camera.n_open} views of {n_x + 2 * m} x {n_y + 2 * m} px in "
                   f"{result.seconds['lightfield']:.2f} s ({len(result.lightfield.provenance['passes'])} passes) "
                   f"-> {out_dir / 'lightfield.exr'}")
    if result.depth is not None:
        valid = result.depth.valid
        span = (f", {result.depth.depth[valid].min() * 1e3:.1f} to {result.depth.depth[valid].max() * 1e3:.1f} mm"
                if valid.any() else "")
        click.echo(f"depth truth: central view, one ray per pixel, {int(valid.sum())} of {valid.size} px on a surface"
                   f"{span} in {result.seconds['depth']:.2f} s -> {out_dir / 'depth.exr'}")
    click.echo(f"previews: {len(previews)} PNG files in {out_dir} (render {result.stack.provenance['render_id']})")
