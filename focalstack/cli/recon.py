"""``focalstack recon``: a light field from a focal stack (``DESIGN.md`` section 3)."""

from __future__ import annotations

import click

from focalstack.cli.params import (
    Count,
    Real,
    RegistryHelp,
    SolverName,
    common_options,
    iterations_help,
    output_option,
    solver_help,
    warn,
    weight_help,
)
from focalstack.cli.sizes import check_reconstruction
from focalstack.files import read_lightfield, read_stack, write_lightfield
from focalstack.output import check_output_folder, refuse_overwrite
from focalstack.progress import progress_bar
from focalstack.provenance import warn_if_different_renders
from focalstack.recon import registry
from focalstack.recon.problem import MAX_LAMBDA
from focalstack.recon.reconstruct import DEFAULT_WEIGHTING, reconstruct
from focalstack.recon.weighting import WEIGHTINGS


@common_options
@click.command()
@click.argument("stack_path", metavar="STACK.exr", type=click.Path(dir_okay=False))
@output_option(required=True, type=click.Path(dir_okay=False), help="Light field to write (EXR).")
@click.option("--solver", cls=RegistryHelp, help_from=solver_help, type=SolverName(), default=registry.DEFAULT_SOLVER,
              show_default=True)
@click.option("--weighting", type=click.Choice(WEIGHTINGS), default=DEFAULT_WEIGHTING, show_default=True,
              help="Per-plane data weighting: noise (1/sigma_i, from the detector model, the render's Monte Carlo "
                   "variance or the data), paper (1/w_i, the original study's) or none.")
@click.option("--iterations", cls=RegistryHelp, help_from=iterations_help, type=Count())
@click.option("--lambda", "lambda_", cls=RegistryHelp, help_from=weight_help, type=Real(0, MAX_LAMBDA, low_inclusive=True))
@click.option("--views", type=Count(), help="Reconstruct on an N x N view grid (default: the stack camera's).")
@click.option("--margin", type=Count(minimum=0), help="Extra light-field pixels per side (default: the largest shear).")
@click.option("--truth", type=click.Path(dir_okay=False),
              help="True light field: record the maximum refocusing error after every iteration (never used "
                   "to choose a parameter).")
@click.option("--camera-check/--no-camera-check", default=True, show_default=True,
              help="Check that the stack fits its stated aperture and warn in one line where it does not.")
def recon(stack_path: str, output: str, solver: str, weighting: str, iterations: int | None,
          lambda_: float | None, views: int | None, margin: int | None, truth: str | None,
          camera_check: bool) -> None:
    """Reconstruct the light field on the reference plane from STACK.exr.

    A physical-grid stack is first resampled to the reference field of view (each
    plane scaled by F_ref/F_i about the axis, box filter, cropped). Every plane's
    residual is weighted by its noise, every parameter is chosen from the data, and
    LF.exr records the solver, the weighting, the parameters and the history.
    """
    import contextlib
    from pathlib import Path

    record = registry.get_solver(solver)
    record.check(iterations=iterations, lambda_=lambda_)
    refuse_overwrite([stack_path, truth], [output])
    check_output_folder(Path(output).parent)  # an unusable -o fails now, not after the solve
    stack = read_stack(stack_path)
    check_reconstruction(stack.camera, views=views, margin=margin, channels=stack.channels,
                         iterations=iterations or record.iterations or 1)
    true_lf = None
    if truth is not None:
        true_lf = read_lightfield(truth)
        warn_if_different_renders(stack, true_lf, stack_path, truth)
    steps = record.recorded_iterations(iterations=iterations, lambda_=lambda_) * stack.channels
    with contextlib.ExitStack() as opened:
        bars = []  # opened at the first iteration, so that a refused input prints only its error line

        def progress(n: int) -> None:
            if not bars:
                bars.append(opened.enter_context(progress_bar(total=steps, desc=f"recon ({solver})",
                                                              unit="iteration")))
            bars[0].update(n)

        lf = reconstruct(stack, solver=solver, weighting=weighting, views=views, margin=margin,
                         iterations=iterations, lambda_=lambda_, truth=true_lf, progress=progress,
                         source=stack_path, camera_check=camera_check)
    made = lf.extra["reconstruction"]
    histories = made["history"] if isinstance(made["history"], list) else [made["history"]]
    last = histories[-1]
    summary = f"{solver} ({weighting} weighting): {_work_done(record, last)}"
    for key in ("lambda", "stopped"):
        value = last["settings"].get(key, last["notes"].get(key))
        if value is not None:
            summary += f", {key} {value:.4g}" if isinstance(value, float) else f", {key}: {value}"
    if last["max_re"]:
        summary += f", max refocusing error {last['max_re'][-1]:.4g}"
    summary += f", {last['time'][-1]:.2f} s" if last["time"] else ""
    write_lightfield(output, lf)  # after the summary: nothing after the write can fail
    click.echo(summary)
    # The solves' warnings, once each, then the camera check's (focalstack.recon.camera_check).
    for message in dict.fromkeys([*(m for h in histories for m in h["notes"].get("warnings", [])),
                                  *made.get("warnings", [])]):
        warn(message)
    click.echo(f"wrote {output} ({lf.camera.views[0]} x {lf.camera.views[1]} views, margin {lf.margin})")


def _work_done(record, history) -> str:
    """What the solve did, counted in the units it works in: EM steps, the conjugate-gradient steps of the
    finite-field solve (``prior``'s answer after its closed form, ``tv``'s start), iterations (of steps), a
    closed-form solve."""
    settings, notes = history["settings"], history["notes"]
    parts, em = [], len(notes.get("negative_log_evidence", []))
    if em:  # the layer prior's empirical Bayes (prior, and tv's start)
        parts.append(f"{em} EM step{'s' if em != 1 else ''} for the layer prior")
    finite, steps = None, notes.get("finite_field", {}).get("iterations")
    if steps is not None:  # the layer prior's posterior mean with the data only on the stack's pixels
        finite = f"{steps} conjugate-gradient step{'s' if steps != 1 else ''} on the finite field"
    runs = len(history["residual"])
    if record.iterative and not (runs == 1 and settings.get("iterations") == em):  # prior iterates EM only
        text = f"{runs} iteration{'s' if runs != 1 else ''}"
        if settings.get("steps_per_iteration"):
            text += f" of {settings['steps_per_iteration']} steps"
        if settings.get("iterations") and runs < settings["iterations"]:
            text += f" (limit {settings['iterations']})"
        parts += [finite, text] if finite else [text]
    else:
        parts += ["a closed-form solve", finite] if finite else ["a closed-form solve"]
    return ", then ".join(parts)
