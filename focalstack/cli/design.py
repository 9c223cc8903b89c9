"""``focalstack design``: detector placement for a working range, its predicted error, and optimised designs."""

from __future__ import annotations

import click

from focalstack.cli.params import DISTANCE, OBJECT_DISTANCE, Count, Real, common_options, warn
from focalstack.design.sampling import MIN_BLUR_SEPARATION_PX
from focalstack.errors import FocalstackError
from focalstack.output import strict_json
from focalstack.placement import RULES, image_distance, place_planes
from focalstack.plotting import plot_placement


def _camera(scene, pilot, near, far, focal_length, aperture, pixel_pitch, resolution, views):
    """The lens, aperture, pixel grid, views and working range the model needs (planes are replaced);
    ``pilot`` is the ``--from-stack`` stack or ``None``."""
    from focalstack.camera import Camera, Plane

    base = None
    if pilot is not None:
        base = pilot.camera
    elif scene:
        from focalstack.scenes import load_scene

        base = load_scene(scene).camera
    if base is None:
        missing = [name for name, v in (("--near", near), ("--far", far), ("--focal-length", focal_length),
                                        ("--aperture", aperture), ("--pixel-pitch", pixel_pitch)) if v is None]
        if missing:
            raise click.UsageError(f"Missing option {', '.join(repr(m) for m in missing)} (the predicted error needs "
                                   "a camera: or --scene NAME, or --from-stack STACK.exr)")
        planes = (Plane.opaque(float(image_distance(focal_length, near))),)
        return Camera(focal_length, aperture, pixel_pitch, (resolution or 64,) * 2, planes, views=(views or 5,) * 2,
                      working_range=(near, far))
    from dataclasses import replace

    wr = base.working_range
    near = wr[0] if near is None and wr else near
    far = wr[1] if far is None and wr else far
    if near is None or far is None:
        raise FocalstackError("the camera has no working range: give --near and --far")
    changes = dict(working_range=(near, far))
    if focal_length is not None:
        changes["focal_length"] = focal_length
    if aperture is not None:
        changes["aperture_diameter"] = aperture
    if pixel_pitch is not None:
        changes["pixel_pitch"] = pixel_pitch
    cam = replace(base, **changes)
    if resolution or views:
        cam = cam.with_grid(resolution=(resolution,) * 2 if resolution else None, views=(views,) * 2 if views else None)
    return cam


def _scene_prior(depths, pilot, contrast, exponent):
    from focalstack.design.expected_error import DepthPrior, ScenePrior

    if depths and pilot is not None:
        raise FocalstackError("give --depths or --from-stack, not both")
    if pilot is not None:
        import warnings

        from focalstack.recon.history import SolverWarning

        # The pilot's fit may warn (a scene outside the layer model): one line each, as recon prints them.
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", SolverWarning)
            prior = ScenePrior.from_stack(pilot)
        for message in dict.fromkeys(str(w.message) for w in caught):
            warn(message)
        return prior
    depth = DepthPrior.from_file(depths) if depths else None
    return ScenePrior(depth, contrast=contrast, spectral_exponent=exponent)


#: Plane displacement [m] of the table's sensitivity column.
SENSITIVITY_STEP = 10e-6


def _table(label, distances, result, focal_length):
    import numpy as np

    from focalstack.placement import object_distance

    worst = int(np.argmax(result.re))
    click.echo(f"{label}: predicted max RE {result.max_re:.4f} (mean {result.mean_re:.4f}); at its depth "
               f"{result.depths[worst] * 1e3:.1f} mm, {result.signal_re[worst]:.4f} from the scene lost on noise-free "
               "data "
               f"and {result.noise_re[worst]:.4f} from the noise")
    # The model's derivative at the worst depth: how far the max RE moves if one plane is placed 10 um deeper.
    slope = None if result.re_jacobian is None else result.re_jacobian[worst] * SENSITIVITY_STEP
    header = f"{'plane':>5}  {'image distance [mm]':>19}  {'focus distance [mm]':>19}"
    click.echo(header + ("" if slope is None else f"  {'max RE per +10 um':>17}"))
    for i, (d, z) in enumerate(zip(distances, object_distance(focal_length, np.asarray(distances)))):
        row = f"{i + 1:>5}  {d * 1e3:>19.5f}  {z * 1e3:>19.2f}"
        click.echo(row + ("" if slope is None else f"  {slope[i]:>+17.2e}"))


@common_options
@click.command()
@click.option("--near", type=DISTANCE, help="Nearest object distance of the working range [m].")
@click.option("--far", type=OBJECT_DISTANCE, help="Farthest object distance [m] ('inf' for infinity).")
@click.option("--focal-length", type=DISTANCE, help="Lens focal length [m].")
@click.option("--planes", "n_planes", type=Count(), help="Number of detector planes.")
@click.option("--rule", type=click.Choice(RULES), default="fourier", show_default=True,
              help="Equal Fourier-slice angles or equal image-distance steps.")
@click.option("--optimise", is_flag=True,
              help="Plane distances minimising the predicted max refocusing error (L-BFGS on the model's analytic "
                   "gradient).")
@click.option("--target-re", type=Real(0), help="The fewest planes whose predicted max RE is at most this.")
@click.option("--max-planes", type=Count(1, 32), default=8, show_default=True, help="Most planes --target-re tries.")
@click.option("--photons", type=Real(0, 1e15), default=1000.0, show_default=True,
              help="Photon budget: electrons per pixel for radiance 1 at weight 1 (predicted error).")
@click.option("--read-noise", type=Real(0, 1e15, low_inclusive=True), default=0.0, show_default=True,
              help="Read noise [electrons rms].")
@click.option("--min-gap", type=Real(0, 1.0, low_inclusive=True),
              help="Smallest distance between neighbouring planes [m] (--optimise, --target-re). Default: the gap "
                   f"at which any two planes' defocus blurs differ by {MIN_BLUR_SEPARATION_PX:g} px, so that no two "
                   "record the same image (it limits how many planes fit).")
@click.option("--layers", type=Count(1, 1000), default=1, show_default=True,
              help="Graphene layers per transparent plane.")
@click.option("--max-layers", type=Count(1, 1000),
              help="With --optimise: also choose the graphene layers per transparent plane, 1 to this many (the "
                   "same on every plane).")
@click.option("--aperture-range", type=(DISTANCE, DISTANCE), metavar="MIN MAX",
              help="With --optimise: also choose the aperture diameter [m] in this range, the photon budget scaled "
                   "by (D / D_camera)^2 (the same scene and exposure).")
@click.option("--depths", type=click.Path(dir_okay=False),
              help="Prior over the scene's depths: a depth map (.exr) or a text file of depths [m] "
                   "(one column) or depths and weights (two). Default: flat in 1/z over the working range.")
@click.option("--from-stack", type=click.Path(dir_okay=False),
              help="Learn the prior (layer weights, spectrum) from this pilot focal stack; also its camera.")
@click.option("--scene", help="Take the lens, aperture, pixel grid, views and working range from this scene.")
@click.option("--aperture", type=DISTANCE, help="Aperture diameter [m] (without --scene/--from-stack).")
@click.option("--pixel-pitch", type=DISTANCE, help="Pixel pitch [m] (without --scene/--from-stack).")
@click.option("--resolution", type=Count(8, 4096), help="Pixels per side of the model (default: the camera's, or 64).")
@click.option("--views", type=Count(1, 64), help="Views per side (default: the camera's, or 5).")
@click.option("--contrast", type=Real(0), default=0.5, show_default=True,
              help="Scene rms contrast of the flat or --depths prior.")
@click.option("--exponent", type=Real(0, 4, low_inclusive=True), default=1.5, show_default=True,
              help="Spectral exponent of the flat or --depths prior.")
@click.option("--predict", is_flag=True, help="Also print the predicted refocusing error of the placement.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object (metres, radians).")
@click.option("--plot", type=click.Path(dir_okay=False), help="Draw the sector and the slices (and RE) to this PNG.")
def design(near, far, focal_length, n_planes, rule, optimise, target_re, max_planes, photons, read_noise, min_gap,
           layers, max_layers, aperture_range, depths, from_stack, scene, aperture, pixel_pitch, resolution, views,
           contrast, exponent, predict, as_json, plot) -> None:
    """Place detector planes for objects between NEAR and FAR (DESIGN.md section 4).

    With --optimise, --target-re or --predict, the expected refocusing error of the default
    reconstruction is predicted in closed form (focalstack.design.expected_error) for a camera
    (--scene, --from-stack, or --aperture/--pixel-pitch), a photon budget and a prior over the
    scene's depths.
    """
    if optimise and target_re is not None:
        raise FocalstackError("give --optimise or --target-re, not both")
    searched = max_layers is not None or aperture_range is not None
    if searched and not optimise:
        raise FocalstackError("--max-layers and --aperture-range are choices of --optimise (not of --target-re or a "
                              "rule's placement)")
    if max_layers is not None and layers != 1:
        raise FocalstackError("give --layers (a given count) or --max-layers (the count chosen), not both")
    if target_re is None and n_planes is None:
        raise click.UsageError("Missing option '--planes' (or --target-re X)")
    modelled = optimise or target_re is not None or predict or depths or from_stack
    if not modelled:
        missing = [n for n, v in (("--near", near), ("--far", far), ("--focal-length", focal_length)) if v is None]
        if missing and not scene:
            raise click.UsageError(f"Missing option {', '.join(repr(m) for m in missing)}")
        if scene:
            cam = _camera(scene, None, near, far, focal_length, aperture, pixel_pitch, resolution, views)
            near, far, focal_length = *cam.working_range, cam.focal_length
        _placement(near, far, focal_length, n_planes, rule, as_json, plot)
        return
    pilot = None
    if from_stack:
        from focalstack.files import read_stack

        pilot = read_stack(from_stack)  # once: its camera and its prior
    cam = _camera(scene, pilot, near, far, focal_length, aperture, pixel_pitch, resolution, views)
    prior = _scene_prior(depths, pilot, contrast, exponent)
    if target_re is not None:
        _target(cam, prior, target_re, photons, read_noise, max_planes, min_gap, layers, as_json, plot)
        return
    from focalstack.design.figures import plot_design
    from focalstack.design.optimise import optimise_design, optimise_planes
    from focalstack.design.optimise import predict as predict_design

    near, far = cam.working_range
    search = None
    if optimise:
        if searched:
            counts = range(1, max_layers + 1) if max_layers is not None else (layers,)
            search = optimise_design(cam, n_planes, prior, photons=photons, read_noise=read_noise, min_gap=min_gap,
                                     layer_counts=counts, aperture_range=aperture_range)
            result = search.best
        else:
            result = optimise_planes(cam, n_planes, prior, photons=photons, read_noise=read_noise, min_gap=min_gap,
                                     layers=layers)
        chosen = "" if search is None else (f" ({search.layers} layer(s) per plane, D = "
                                            f"{search.aperture_diameter * 1e3:.3g} mm)")
        designs = {f"optimised{chosen}": result.optimised, f"Fourier rule{chosen}": result.rule}
        out = {"rule": "optimised", "focal_length": cam.focal_length, "near": near, "far": far,
               "photons": photons, "read_noise": read_noise, "layers": layers, "prior": prior.to_dict(),
               **(result.to_dict() if search is None else search.to_dict())}
    else:
        placement = place_planes(cam.focal_length, near, far, n_planes, rule=rule)
        predicted = predict_design(cam, placement.distances, prior, photons=photons, read_noise=read_noise,
                                   layers=layers, jacobian=True)
        designs = {f"{rule} rule": predicted}
        out = {**placement.to_dict(), "photons": photons, "read_noise": read_noise, "layers": layers,
               "prior": prior.to_dict(), "predicted": predicted.to_dict()}
    if plot:
        plot_design(cam.focal_length, (near, far), designs, plot)
    if as_json:
        click.echo(strict_json(out))
        return
    click.echo(f"f = {cam.focal_length * 1e3:.2f} mm, D = {cam.aperture_diameter * 1e3:.3g} mm, objects "
               f"{near * 1e3:.1f} mm to {far * 1e3:.1f} mm, {photons:g} photons, read noise {read_noise:g} e-, "
               f"prior {prior.to_dict()['depth'] or 'flat in 1/z'}")
    if search is not None:
        click.echo(f"{'layers':>6}  {'aperture [mm]':>13}  {'photons':>9}  {'optimised max RE':>16}  "
                   f"{'rule max RE':>11}")
        for t in search.trials:
            scores = ("planes do not fit", "") if t["max_re"] is None else (f"{t['max_re']:.4f}",
                                                                            f"{t['rule_max_re']:.4f}")
            click.echo(f"{t['layers']:>6}  {t['aperture_diameter'] * 1e3:>13.3f}  {t['photons']:>9.4g}  "
                       f"{scores[0]:>16}  {scores[1]:>11}")
        click.echo(f"chosen: {search.layers} graphene layer(s) per transparent plane, D = "
                   f"{search.aperture_diameter * 1e3:.3f} mm, {search.photons:.4g} photons")
    for label, result_ in designs.items():
        _table(label, result_.distances, result_, cam.focal_length)
    if optimise:
        click.echo(f"({result.evaluations} model evaluations with their gradients, L-BFGS; planes at least "
                   f"{result.constraints['min_gap'] * 1e6:.1f} um apart)")
    if plot:
        click.echo(f"plot: {plot}")


def _target(cam, prior, target_re, photons, read_noise, max_planes, min_gap, layers, as_json, plot):
    from focalstack.design.figures import plot_target
    from focalstack.design.optimise import planes_for_target

    answer = planes_for_target(cam, target_re, prior, photons=photons, read_noise=read_noise, max_planes=max_planes,
                               min_gap=min_gap, layers=layers)
    if plot:
        plot_target(answer, plot)
    if as_json:
        click.echo(strict_json({"photons": photons, "read_noise": read_noise, **answer.to_dict()}))
        return
    click.echo(f"{answer.n_planes} planes reach a predicted max RE of {target_re:g} at {photons:g} photons:")
    click.echo("  " + ", ".join(f"{d * 1e3:.4f}" for d in answer.distances) + " mm")
    click.echo(f"{'N':>3}  {'rule max RE':>11}  {'optimised':>9}")
    for n, r, o in zip(answer.counts, answer.rule_max_re, answer.optimised_max_re):
        click.echo(f"{n:>3}  {'-' if r is None else f'{r:.4f}':>11}  {o:>9.4f}")
    if plot:
        click.echo(f"plot: {plot}")


def _placement(near, far, focal_length, n_planes, rule, as_json, plot):
    placement = place_planes(focal_length, near, far, n_planes, rule=rule)
    if plot:
        plot_placement(placement, plot)
    if as_json:
        click.echo(strict_json(placement.to_dict()))
        return
    import numpy as np

    name = "Fourier-slice" if rule == "fourier" else "Uniform"
    click.echo(f"{name} placement: f = {focal_length * 1e3:.2f} mm, objects {near * 1e3:.1f} mm to "
               f"{far * 1e3:.1f} mm, {n_planes} plane{'s' if n_planes > 1 else ''}")
    click.echo(f"sector: {np.degrees(placement.sector[0]):.4f} to {np.degrees(placement.sector[1]):.4f} deg")
    click.echo(f"{'plane':>5}  {'image distance [mm]':>19}  {'focus distance [mm]':>19}  {'angle [deg]':>11}")
    for i, (d, z, t) in enumerate(zip(placement.distances, placement.focus_distances, placement.angles)):
        click.echo(f"{i + 1:>5}  {d * 1e3:>19.5f}  {z * 1e3:>19.2f}  {np.degrees(t):>11.4f}")
    if plot:
        click.echo(f"plot: {plot}")
