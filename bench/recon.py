"""Reconstruction benchmark: operator cost and the direct solver against the original gradient descent.

Measured in one run on the ``disks`` scene camera (301 x 301 pixels, 11 x 11 views,
5 planes), with the light field from the analytic disks radiance (or ``--lightfield``,
a rendered ground truth on the same grid), and the stack synthesised from it:

1. one forward-plus-adjoint application of the focal-stack operator relative to one
   batched ``rfft2`` + ``irfft2`` round trip over the open views of the light field
   (aim: at most 3);
2. the time ``direct`` needs to reach the maximum refocusing error of 25 iterations
   of ``gd``, relative to ``gd`` (aim: 10x faster or better). ``direct`` is timed
   cold (including its per-camera Gram factorisation) and warm (factorisation cached).

Prints a table and writes ``--out`` (JSON).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import scipy.fft as sfft

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from recon.files import provenance, read_lightfield, write_json  # noqa: E402
from recon.metrics import refocusing_error  # noqa: E402
from recon.operators import FocalStackOperator  # noqa: E402
from recon import solvers  # noqa: E402


def best_of(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/bench/recon.json", help="JSON result file")
    parser.add_argument("--lightfield", help="rendered ground-truth light field (default: analytic disks)")
    parser.add_argument("--supersample", type=int, default=1, help="rays per pixel/cell axis of the analytic field")
    parser.add_argument("--lambda", dest="lambda_", type=float, default=1e-4,
                        help="Tikhonov weight of direct relative to ||A||^2")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)

    import scenes

    if args.lightfield:
        lf = read_lightfield(args.lightfield)
        camera, margin, truth = lf.camera, lf.margin, lf.data.astype(np.float64)
        source = args.lightfield
    else:
        from recon.studies.common import analytic_lightfield

        scene = scenes.load_scene("disks")
        camera = scene.camera
        op = FocalStackOperator(camera)
        margin = op.margin
        t0 = time.perf_counter()
        truth = analytic_lightfield(scene, margin=margin, supersample=args.supersample)
        print(f"analytic disks light field: {time.perf_counter() - t0:.1f} s")
        source = f"analytic disks, supersample {args.supersample}"
    op = FocalStackOperator(camera, margin=margin)
    stack = op.forward(truth)
    print(f"camera: {camera.resolution[0]} x {camera.resolution[1]} pixels, {camera.views[0]} x {camera.views[1]} "
          f"views ({camera.n_open} open), {camera.n_planes} planes, margin {margin}, FFT grid {op.fft_shape}")

    # 1. operator cost against the bare FFT round trip over the same views and grid.
    views = truth[camera.open_cells]
    t_fft = best_of(lambda: sfft.irfft2(sfft.rfft2(views, s=op.fft_shape, workers=-1), s=op.fft_shape,
                                        workers=-1), args.repeats)
    t_op = best_of(lambda: op.adjoint(op.forward(truth)), args.repeats)

    # 2. gd (25 iterations, including its power iteration) against direct.
    t0 = time.perf_counter()
    x_gd, h_gd = solvers.gd(op, stack)
    t_gd = time.perf_counter() - t0
    re_gd = refocusing_error(x_gd, truth, camera, margin=margin)["max_re"]
    lam = args.lambda_ * solvers.norm_squared(op)
    op_cold = FocalStackOperator(camera, margin=margin)      # no cached factorisation
    t0 = time.perf_counter()
    x_direct, _ = solvers.direct(op_cold, stack, lambda_=lam)
    t_direct_cold = time.perf_counter() - t0
    t_direct_warm = best_of(lambda: solvers.direct(op_cold, stack, lambda_=lam), args.repeats)
    re_direct = refocusing_error(x_direct, truth, camera, margin=margin)["max_re"]
    reaches = re_direct <= re_gd

    result = {
        "source": source, "views": list(camera.views), "resolution": list(camera.resolution),
        "planes": camera.n_planes, "margin": margin, "fft_shape": list(op.fft_shape),
        "fft_round_trip_s": t_fft, "forward_adjoint_s": t_op, "operator_ratio": t_op / t_fft,
        "gd_s": t_gd, "gd_max_re": re_gd, "direct_lambda_relative": args.lambda_,
        "direct_cold_s": t_direct_cold, "direct_warm_s": t_direct_warm, "direct_max_re": re_direct,
        "direct_reaches_gd": bool(reaches),
        "speedup_cold": t_gd / t_direct_cold if reaches else None,
        "speedup_warm": t_gd / t_direct_warm if reaches else None,
        "provenance": provenance(benchmark="bench/recon.py"),
    }
    rows = [
        ("rfft2 + irfft2 round trip [s]", f"{t_fft:.3f}", ""),
        ("forward + adjoint [s]", f"{t_op:.3f}", f"ratio {t_op / t_fft:.2f} (aim <= 3)"),
        ("gd, 25 iterations [s]", f"{t_gd:.2f}", f"max RE {re_gd:.4f}"),
        ("direct, cold [s]", f"{t_direct_cold:.2f}", f"max RE {re_direct:.4f}"),
        ("direct, warm [s]", f"{t_direct_warm:.2f}", ""),
    ]
    for name, value, note in rows:
        print(f"{name:<32} {value:>8}  {note}")
    if reaches:
        print(f"direct reaches gd's RE {t_gd / t_direct_cold:.1f}x faster cold, {t_gd / t_direct_warm:.1f}x warm "
              "(aim >= 10)")
    else:
        print(f"direct does NOT reach gd's RE ({re_direct:.4f} > {re_gd:.4f}) at lambda {args.lambda_}")
    write_json(args.out, result)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
