"""Reconstruction benchmark: operator cost and the direct solver against the original gradient descent.

Measured in one run on the ``disks`` scene camera (301 x 301 pixels, 11 x 11 views,
5 planes), with the light field from the analytic disks radiance (or ``--lightfield``,
a rendered ground truth on the same grid):

1. one forward-plus-adjoint application of the focal-stack operator relative to one
   batched ``rfft2`` + ``irfft2`` round trip over the open views of the light field
   (aim: at most 3);
2. per data case, ``direct`` at its default Tikhonov weight (that of ``focalstack
   recon``, relative to :math:`\\|A\\|^2`) against 25 iterations of ``gd``: the time of
   each, their maximum refocusing errors, and whether ``direct`` reaches ``gd``'s error.
   A speed-up (aim: 10x or better) is claimed only when it does. ``direct`` is timed
   cold (including its per-camera Gram factorisation) and warm (factorisation cached).

Data cases: ``model-consistent`` is the stack synthesised from the light field by the
very operator both solvers invert (no model error, the "inverse crime"); ``rendered``
(with ``--lightfield`` and the matching ``--stack`` of the same ``focalstack render``)
is the ray-traced stack resampled to the reference grid, so the model error counts.
Colour files are reduced to luminance.

Prints a table and writes ``--out`` (JSON).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import scipy.fft as sfft

from focalstack.recon import solvers
from focalstack.recon.commands.recon import DEFAULT_LAMBDA
from focalstack.recon.errors import FocalstackError
from focalstack.recon.files import provenance, read_lightfield, read_stack, write_json
from focalstack.recon.metrics import check_cameras, refocusing_error
from focalstack.recon.operators import FocalStackOperator
from focalstack.recon.resample import to_reference_grid
from focalstack.recon.studies.common import STACK_LABELS, luminance

#: Benchmark case -> the study's stack source it corresponds to.
CASES = {"model-consistent": "synth", "rendered": "rendered"}


def best_of(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def rendered_stack(path: str, lightfield) -> np.ndarray:
    """The ray-traced stack at ``path`` on the reference grid, after checking it belongs to ``lightfield``."""
    stack = read_stack(path)
    a, b = stack.camera, lightfield.camera
    try:
        check_cameras(a, b)
        if a.n_planes != b.n_planes or not np.allclose(a.plane_distances, b.plane_distances, rtol=1e-9, atol=0.0):
            raise FocalstackError(f"the planes differ: {a.plane_distances.tolist()} m against "
                                  f"{b.plane_distances.tolist()} m")
        if stack.channels != lightfield.channels:
            raise FocalstackError(f"{stack.channels} channel(s) against {lightfield.channels}")
    except FocalstackError as exc:
        raise FocalstackError(f"{path} is not the stack of the --lightfield's render: {exc}") from None
    return luminance(to_reference_grid(stack).data, stack.channels)


def compare_solvers(op: FocalStackOperator, stack: np.ndarray, truth: np.ndarray, lambda_relative: float,
                    repeats: int) -> dict:
    """``gd`` (25 iterations, its power iteration included) against ``direct`` at ``lambda_relative``.

    Each case starts from fresh operators, so no case inherits another's cached ``||A||^2``
    or factorisation; ``gd``'s operator has its kernels built, as a user's would.
    """
    camera, margin = op.camera, op.margin
    op_gd = FocalStackOperator(camera, margin=margin)
    op_gd.adjoint(op_gd.forward(truth))
    t0 = time.perf_counter()
    x_gd, _ = solvers.gd(op_gd, stack)
    t_gd = time.perf_counter() - t0
    re_gd = refocusing_error(x_gd, truth, camera, margin=margin)["max_re"]
    lam = lambda_relative * solvers.norm_squared(op_gd)
    op_cold = FocalStackOperator(camera, margin=margin)      # no cached factorisation
    t0 = time.perf_counter()
    x_direct, _ = solvers.direct(op_cold, stack, lambda_=lam)
    t_cold = time.perf_counter() - t0
    t_warm = best_of(lambda: solvers.direct(op_cold, stack, lambda_=lam), repeats)
    re_direct = refocusing_error(x_direct, truth, camera, margin=margin)["max_re"]
    reaches = bool(re_direct <= re_gd)
    return {"gd_s": t_gd, "gd_max_re": re_gd, "direct_cold_s": t_cold, "direct_warm_s": t_warm,
            "direct_max_re": re_direct, "direct_reaches_gd": reaches,
            "speedup_cold": t_gd / t_cold if reaches else None, "speedup_warm": t_gd / t_warm if reaches else None}


def verdict(r: dict, lambda_relative: float) -> str:
    """One honest line: direct's time at its weight, and a speed-up only where it reaches gd's error."""
    times = f"direct at weight {lambda_relative:g} ||A||^2 takes {r['direct_cold_s']:.2f} s cold, " \
            f"{r['direct_warm_s']:.2f} s warm"
    if r["direct_reaches_gd"]:
        return (f"{times}; its max RE {r['direct_max_re']:.4f} <= gd's {r['gd_max_re']:.4f}: "
                f"{r['speedup_cold']:.1f}x faster cold, {r['speedup_warm']:.1f}x warm (aim >= 10)")
    return (f"{times}; its max RE {r['direct_max_re']:.4f} is ABOVE gd's {r['gd_max_re']:.4f}: it does not reach "
            "gd's error at this weight, no speed-up claimed")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/bench/recon.json", help="JSON result file")
    parser.add_argument("--lightfield", help="rendered ground-truth light field (default: analytic disks)")
    parser.add_argument("--stack", help="the ray-traced stack of the same render as --lightfield: adds the "
                                        "'rendered' case")
    parser.add_argument("--supersample", type=int, default=1, help="rays per pixel/cell axis of the analytic field")
    parser.add_argument("--lambda", dest="lambda_", type=float, default=DEFAULT_LAMBDA["direct"],
                        help="Tikhonov weight of direct relative to ||A||^2 (default: focalstack recon's)")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    if args.stack and not args.lightfield:
        parser.error("--stack needs the --lightfield of the same render (its ground truth)")
    try:
        return run(args)
    except FocalstackError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def run(args: argparse.Namespace) -> int:
    from focalstack import scenes

    stacks = {}
    if args.lightfield:
        lf = read_lightfield(args.lightfield)
        camera, margin, truth = lf.camera, lf.margin, luminance(lf.data, lf.channels)
        source = args.lightfield
        if args.stack:
            stacks["rendered"] = rendered_stack(args.stack, lf)
    else:
        from focalstack.recon.studies.common import analytic_lightfield

        scene = scenes.load_scene("disks")
        camera = scene.camera
        margin = FocalStackOperator(camera).margin
        t0 = time.perf_counter()
        truth = analytic_lightfield(scene, margin=margin, supersample=args.supersample)
        print(f"analytic disks light field: {time.perf_counter() - t0:.1f} s")
        source = f"analytic disks, supersample {args.supersample}"
    op = FocalStackOperator(camera, margin=margin)
    stacks = {"model-consistent": op.forward(truth), **stacks}
    print(f"camera: {camera.resolution[0]} x {camera.resolution[1]} pixels, {camera.views[0]} x {camera.views[1]} "
          f"views ({camera.n_open} open), {camera.n_planes} planes, margin {margin}, FFT grid {op.fft_shape}")

    # 1. operator cost against the bare FFT round trip over the same views and grid.
    views = truth[camera.open_cells]
    t_fft = best_of(lambda: sfft.irfft2(sfft.rfft2(views, s=op.fft_shape, workers=-1), s=op.fft_shape,
                                        workers=-1), args.repeats)
    t_op = best_of(lambda: op.adjoint(op.forward(truth)), args.repeats)
    print(f"{'rfft2 + irfft2 round trip [s]':<32} {t_fft:>8.3f}")
    print(f"{'forward + adjoint [s]':<32} {t_op:>8.3f}  ratio {t_op / t_fft:.2f} (aim <= 3)")

    # 2. gd against direct, per data case.
    cases = {}
    for case, stack in stacks.items():
        r = compare_solvers(op, stack, truth, args.lambda_, args.repeats)
        cases[case] = {"data": STACK_LABELS[CASES[case]], **r}
        if case == "rendered":
            cases[case]["stack_model_error"] = float(np.linalg.norm(stack - stacks["model-consistent"])
                                                     / np.linalg.norm(stacks["model-consistent"]))
        print(f"\n[{case}] {cases[case]['data']}")
        print(f"{'gd, 25 iterations [s]':<32} {r['gd_s']:>8.2f}  max RE {r['gd_max_re']:.4f}")
        print(f"{'direct, cold [s]':<32} {r['direct_cold_s']:>8.2f}  max RE {r['direct_max_re']:.4f}")
        print(f"{'direct, warm [s]':<32} {r['direct_warm_s']:>8.2f}")
        print(verdict(r, args.lambda_))

    result = {
        "source": source, "stack": args.stack, "views": list(camera.views), "resolution": list(camera.resolution),
        "planes": camera.n_planes, "margin": margin, "fft_shape": list(op.fft_shape),
        "fft_round_trip_s": t_fft, "forward_adjoint_s": t_op, "operator_ratio": t_op / t_fft,
        "direct_lambda_relative": args.lambda_, "cases": cases,
        "provenance": provenance(benchmark="bench/recon.py"),
    }
    write_json(args.out, result)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
