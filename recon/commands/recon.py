"""``focalstack recon``: a light field from a focal stack (``DESIGN.md`` section 3)."""

from __future__ import annotations

import warnings

import click
import numpy as np

from ..budget import Count, check_reconstruction
from ..errors import FocalstackError
from ..solvers import SOLVERS

#: Default regularisation relative to ||A||^2 (Tikhonov for direct and cg, TV for tv).
# direct's 1e-4: on the demo's rendered disks (151 px, 11 x 11 views, 32 spp) max RE is 0.237, 0.129, 0.055,
# 0.071 and 0.167 for 1e-2 ... 1e-6; the noise study picks the weight by the discrepancy principle instead.
DEFAULT_LAMBDA = {"direct": 1e-4, "cg": 0.0, "tv": 1e-3}
DEFAULT_ITERATIONS = {"gd": 25, "cg": 100, "tv": 100}
#: Largest relative weight: Tikhonov shrinks every frequency of the solution by at least 1 + lambda,
#: so beyond 1e6 the light field is below float32 round-off of the data scale.
MAX_LAMBDA = 1e6


@click.command()
@click.argument("stack_path", metavar="STACK.exr", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="Light field to write (EXR).")
@click.option("--solver", type=click.Choice(SOLVERS), default="direct", show_default=True,
              help="Fourier-domain direct solve, CGLS, the original gradient descent, or TV (primal-dual).")
@click.option("--iterations", type=Count(), help="Iterations of gd (25), cg (100) or tv (100).")
@click.option("--lambda", "lambda_", type=float,
              help="Regularisation weight relative to ||A||^2: Tikhonov for direct (1e-4) and cg (0), "
                   "total variation for tv (1e-3); ignored by gd.")
@click.option("--views", type=Count(), help="Reconstruct on an N x N view grid (default: the stack camera's).")
@click.option("--margin", type=Count(minimum=0), help="Extra light-field pixels per side (default: the largest shear).")
@click.option("--truth", type=click.Path(dir_okay=False),
              help="True light field: record the maximum refocusing error after every iteration.")
def recon(stack_path: str, output: str, solver: str, iterations: int | None, lambda_: float | None,
          views: int | None, margin: int | None, truth: str | None) -> None:
    """Reconstruct the light field on the reference plane from STACK.exr.

    A physical-grid stack is first resampled to the reference field of view (each
    plane scaled by F_ref/F_i about the axis, box filter, cropped). The light field
    covers the field of view plus MARGIN pixels, so that every stack pixel is
    explained; LF.exr records the solver, its settings and the per-iteration history.
    """
    from tqdm import tqdm

    from ..files import LightField, provenance, read_lightfield, read_stack, write_lightfield
    from ..metrics import check_cameras, crop_to_margin, refocusing_score
    from ..operators import FocalStackOperator
    from ..resample import to_reference_grid
    from ..solvers import SolverWarning, norm_squared, solve

    if solver == "gd" and lambda_ is not None:
        raise FocalstackError("--lambda does not apply to gd (the original study's unregularised descent)")
    if solver == "direct" and iterations is not None:
        raise FocalstackError("--iterations does not apply to the direct solver")
    stack = read_stack(stack_path)
    check_reconstruction(stack.camera, views=views, margin=margin, channels=stack.channels,
                         iterations=1 if solver == "direct" else iterations or DEFAULT_ITERATIONS[solver])
    matched = to_reference_grid(stack)
    camera = stack.camera if views is None else stack.camera.with_grid(views=views)
    op = FocalStackOperator(camera, margin=margin)
    options: dict = {}
    if solver != "direct":
        options["iterations"] = DEFAULT_ITERATIONS[solver] if iterations is None else iterations
    relative = DEFAULT_LAMBDA.get(solver) if lambda_ is None else lambda_
    if solver != "gd":
        if not (np.isfinite(relative) and 0 <= relative <= MAX_LAMBDA):
            raise FocalstackError(f"--lambda must be a non-negative number up to {MAX_LAMBDA:g} (relative to ||A||^2: "
                                  f"beyond, the regularisation outweighs the data at every frequency and the light "
                                  f"field comes out numerically zero; useful weights lie near 1e-6 to 1e-1), got "
                                  f"{relative:g}")
        absolute = relative * norm_squared(op)
        options["weight" if solver == "tv" else "lambda_"] = absolute
    score = None
    if truth is not None:
        true_lf = read_lightfield(truth)
        check_cameras(camera, true_lf.camera)
        if true_lf.channels != stack.channels:
            raise FocalstackError(f"{truth} has {true_lf.channels} channel(s), the stack {stack.channels}")
        common = min(op.margin, true_lf.margin)
        true_data = np.asarray(crop_to_margin(true_lf.data, true_lf.margin, common), dtype=np.float64)
    channels = stack.channels
    data = matched.data if channels > 1 else matched.data[..., None]
    steps = options.get("iterations", 1) * channels
    result = np.zeros((*op.shape_in, channels), dtype=np.float32)
    histories = []
    with tqdm(total=steps, desc=f"recon ({solver})", unit="it", leave=False) as bar:
        for c in range(channels):
            if truth is not None:
                truth_c = true_data if true_data.ndim == 4 else true_data[..., c]
                score_true = refocusing_score(truth_c, camera, margin=common)
                score = lambda x, s=score_true: s(crop_to_margin(x, op.margin, common))  # noqa: E731
            with warnings.catch_warnings():  # printed below as one line each, from the history notes
                warnings.simplefilter("ignore", SolverWarning)
                x, history = solve(solver, op, data[..., c], score=score,
                                   callback=lambda k, x, h: bar.update(1), **options)
            if solver == "direct":
                bar.update(1)
            result[..., c] = x
            histories.append(history.to_dict())
    record = {"solver": solver, "lambda_relative": None if solver == "gd" else relative,
              "margin": op.margin, "views": list(camera.views), "stack": stack_path,
              "resampled": stack.grid == "physical", "truth": truth,
              "history": histories if channels > 1 else histories[0]}
    lf = LightField(result if channels > 1 else result[..., 0], camera, op.margin,
                    provenance(stack=stack_path, stack_provenance=stack.provenance, solver=solver),
                    {"reconstruction": record})
    write_lightfield(output, lf)
    last = histories[-1]
    summary = f"{solver}: {len(last['residual'])} iteration(s), residual {last['residual'][-1]:.4g}"
    if last["max_re"]:
        summary += f", max refocusing error {last['max_re'][-1]:.4g}"
    click.echo(f"{summary}, {last['time'][-1]:.2f} s")
    for message in dict.fromkeys(m for h in histories for m in h["notes"].get("warnings", [])):
        click.echo(f"focalstack: warning: {message}", err=True)
    click.echo(f"wrote {output} ({camera.views[0]} x {camera.views[1]} views, margin {op.margin})")
