"""Reconstruction benchmark (issue 10): the CLI's end-to-end cost and the solvers at equal error.

Every number is a ratio of times measured in this one run, on one data set (a rendered
focal stack and the ground-truth light field of the same render):

1. **End to end.** ``focalstack recon STACK --solver direct`` run in-process through the
   real CLI (read, resample, weight, solve, write; median of ``--repeats`` runs), divided
   by one ``scipy.fft.rfft2`` + ``irfft2`` round trip over an array of the light field's
   shape (open views x the light-field grid with its margin; median of the repeats).
   The issue's aim is at most 10. The same ratio over the operator's padded FFT grid
   (fast sizes, so a cheaper round trip and a stricter ratio) is reported beside it, and
   one run of the CLI as a subprocess (interpreter start and imports included). One
   instrumented pass through the same library calls times each stage: read, resample,
   weighting and operator, the Gram eigen-decomposition, the solve (parameter choice,
   then filtering) and the write.
2. **Solvers at equal error**, per data case. Each solver (default: every one;
   ``--solvers`` to choose) solves the weighted problem of
   :func:`focalstack.recon.reconstruct.problem` with its data-chosen parameters
   (:func:`~focalstack.recon.reconstruct.solve_problem`), on a fresh operator, so that
   each pays its own precomputation. Its maximum refocusing error is recorded after every
   iteration; the time to reach an error is the solve's setup (all it spends before its
   first iteration) plus ``history.time`` up to the first iteration at or below it
   (scoring excluded). For every pair of solvers, the target is the better of their two
   final errors, and the speed-up is the ratio of their times to reach it; a solver that
   never reaches it is "not reached" and no speed-up is claimed (the times to the worse of
   the two errors, which both reach, are printed beside it). The trivial baseline
   (:func:`~focalstack.recon.reconstruct.trivial_lightfield`, every view ``S_ref / w_ref``)
   is a row of every case.

Data cases: ``rendered`` is the ray-traced stack (model error and Monte Carlo noise
included); ``model-consistent`` is the stack the operator synthesises from the true
light field (no model error, the "inverse crime"), labelled so in every output.
Colour files are reduced to luminance.

Inputs: ``--stack`` and ``--lightfield``; by default ``out/disks/stack.exr`` and
``out/disks/lightfield.exr`` as ``make render`` writes them (the full disks scene), which
are rendered first with ``focalstack render disks -o out/disks`` when missing (about
4 minutes on 2 cores). On the full scene the whole benchmark takes about 40 minutes on
2 cores, mostly scoring every iteration and ``prior``; ``--cases`` and ``--solvers``
trim it. Prints a table and writes ``--out`` (JSON).
"""

from __future__ import annotations

import argparse
import itertools
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import scipy.fft as sfft

from focalstack.camera import check_same_camera
from focalstack.errors import FocalstackError
from focalstack.files import FocalStack, LightField, read_lightfield, read_stack, write_lightfield
from focalstack.lightfield.products import luminance
from focalstack.output import write_json
from focalstack.provenance import provenance
from focalstack.recon import solvers
from focalstack.recon.metrics import crop_to_margin, refocusing_score, score_lightfield
from focalstack.recon.operators import FocalStackOperator
from focalstack.recon.reconstruct import problem, solve_problem, trivial_lightfield
from focalstack.recon.registry import SOLVERS
from focalstack.recon.resample import to_reference_grid
from focalstack.studies.problems import STACK_LABELS
from focalstack.studies.scaling import median_seconds

#: Where ``make render`` writes the disks scene, and the files the benchmark takes from there by default.
DEFAULT_DIR = Path("out/disks")

#: Solvers benchmarked by default: every one (``tv`` against ``prior``, the solve it starts from, is
#: issue 18's cost measure: at most 3x its time at the same or better error).
DEFAULT_SOLVERS = tuple(SOLVERS)

#: Benchmark case -> the study's stack source it corresponds to (same labels as the studies').
CASES = {"rendered": "rendered", "model-consistent": "synth"}

#: The issue's aim for the end-to-end ratio.
AIM = 10.0


def fft_round_trip(shape: tuple[int, ...], repeats: int, grid: tuple[int, int] | None = None) -> float:
    """Median seconds of one ``rfft2`` + ``irfft2`` over a float64 array of ``shape`` (padded to ``grid``)."""
    views = np.random.default_rng(0).standard_normal(shape)
    s = shape[-2:] if grid is None else grid
    return median_seconds(lambda: sfft.irfft2(sfft.rfft2(views, s=s, workers=-1), s=s, workers=-1), repeats)


# ---------------------------------------------------------------------- inputs
def luminance_stack(stack: FocalStack) -> FocalStack:
    if stack.channels == 1:
        return stack
    return FocalStack(luminance(stack.data, stack.channels), stack.camera, stack.grid, stack.provenance, stack.extra)


def luminance_lightfield(lf: LightField) -> LightField:
    if lf.channels == 1:
        return lf
    return LightField(luminance(lf.data, lf.channels), lf.camera, lf.margin, lf.provenance, lf.extra)


def check_same_render(stack: FocalStack, lightfield: LightField, path: str) -> None:
    """Refuse a stack that is not of the light field's render (camera, planes, channels), in one line."""
    a, b = stack.camera, lightfield.camera
    try:
        check_same_camera(a, b, aspects=("grid",), what="the light fields differ in")
        if a.n_planes != b.n_planes or not np.allclose(a.plane_distances, b.plane_distances, rtol=1e-9, atol=0.0):
            raise FocalstackError(f"the planes differ: {a.plane_distances.tolist()} m against "
                                  f"{b.plane_distances.tolist()} m")
        if stack.channels != lightfield.channels:
            raise FocalstackError(f"{stack.channels} channel(s) against {lightfield.channels}")
    except FocalstackError as exc:
        raise FocalstackError(f"{path} is not the stack of the --lightfield's render: {exc}") from None


def model_consistent_stack(truth: LightField) -> FocalStack:
    """``S = W A L`` on the reference grid from the true light field (the operator every solver inverts)."""
    op = FocalStackOperator(truth.camera, margin=truth.margin)
    data = op.forward(np.asarray(truth.data, dtype=np.float64)).astype(np.float32)
    return FocalStack(data, truth.camera, "matched", provenance(synthesised="W A L from the true light field"))


def default_inputs(stack: str | None, lightfield: str | None) -> tuple[str, str]:
    """The files to use: those given, else ``out/disks`` (rendered first when missing)."""
    if stack is not None:
        return stack, lightfield or str(Path(stack).with_name("lightfield.exr"))
    stack, lightfield = str(DEFAULT_DIR / "stack.exr"), lightfield or str(DEFAULT_DIR / "lightfield.exr")
    if not (Path(stack).exists() and Path(lightfield).exists()):
        print(f"rendering the disks scene into {DEFAULT_DIR} (focalstack render disks, about 4 minutes)")
        subprocess.run([sys.executable, "-m", "focalstack", "render", "disks", "-o", str(DEFAULT_DIR)], check=True)
    return stack, lightfield


# ---------------------------------------------------------------------- 1. end to end
def end_to_end(stack_path: str, repeats: int, subprocess_run: bool = True) -> dict:
    """The CLI's ``direct`` reconstruction timed end to end, its stages, and the FFT round trip it is held to."""
    from focalstack.cli import main as cli

    with tempfile.TemporaryDirectory() as tmp:
        out = str(Path(tmp) / "direct.exr")
        args = ["recon", stack_path, "-o", out, "--solver", "direct"]

        def run_cli() -> None:
            if cli(args) != 0:
                raise FocalstackError(f"focalstack recon {stack_path} --solver direct failed")

        cli_s = median_seconds(run_cli, repeats)
        written = Path(out).stat().st_size
        sub_s = None
        if subprocess_run:
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "focalstack", *args], check=True, capture_output=True)
            sub_s = time.perf_counter() - t0
        stages, shapes = stage_times(stack_path, Path(tmp) / "stages.exr", repeats)
    t_fft = fft_round_trip(shapes["lightfield"], repeats)
    t_fft_grid = fft_round_trip(shapes["lightfield"], repeats, grid=shapes["fft_grid"])
    largest = max(stages, key=stages.get)
    return {"command": f"focalstack recon {stack_path} -o LF.exr --solver direct",
            "cli_s": cli_s, "cli_subprocess_s": sub_s, "output_bytes": written,
            "fft_round_trip_s": t_fft, "fft_round_trip_grid_s": t_fft_grid,
            "ratio": cli_s / t_fft, "ratio_padded_grid": cli_s / t_fft_grid, "aim": AIM,
            "stages_s": stages, "stages_over_cli": sum(stages.values()) / cli_s, "dominant_stage": largest,
            "dominant_fraction": stages[largest] / sum(stages.values()),
            "lightfield_shape": list(shapes["lightfield"]), "fft_grid": list(shapes["fft_grid"])}


def stage_times(stack_path: str, out: Path, repeats: int) -> tuple[dict[str, float], dict[str, tuple]]:
    """The calls ``reconstruct`` makes, each stage timed (median of ``repeats`` passes; channels in turn)."""
    passes = []
    for _ in range(repeats):
        stages = {}
        t0 = time.perf_counter()
        stack = read_stack(stack_path)
        stages["read"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        to_reference_grid(stack)
        stages["resample"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        _, problems, _ = problem(stack)  # noise estimate, resampling (again), weights, operator
        stages["weighting + operator"] = time.perf_counter() - t0
        op = problems[0].operator
        t0 = time.perf_counter()
        op.gram_eigen  # cached on the operator: the solve below reuses it
        stages["gram eigen"] = time.perf_counter() - t0
        stages["solve: weight choice"] = stages["solve: filter + clip"] = 0.0
        result = []
        for prob in problems:
            t0 = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", solvers.SolverWarning)
                x, history = solve_problem("direct", prob)
            total = time.perf_counter() - t0
            stages["solve: filter + clip"] += history.time[-1]  # from the chosen weight to the clipped light field
            stages["solve: weight choice"] += total - history.time[-1]  # the data's spectrum, the discrepancy weight
            result.append(x.astype(np.float32))
        data = result[0] if len(result) == 1 else np.stack(result, axis=-1)
        lf = LightField(data, op.camera, op.margin, provenance(benchmark="bench/recon.py"))
        t0 = time.perf_counter()
        write_lightfield(out, lf)
        stages["write"] = time.perf_counter() - t0
        passes.append(stages)
    medians = {k: statistics.median(p[k] for p in passes) for k in passes[0]}
    # problem() resamples as well: what it adds is the noise estimate, the weights and the operator.
    medians["weighting + operator"] = max(medians["weighting + operator"] - medians["resample"], 0.0)
    return medians, {"lightfield": (op.camera.n_open, *op.shape_in[2:]), "fft_grid": tuple(op.fft_shape)}


# ---------------------------------------------------------------------- 2. solvers at equal error
def solver_curve(solver: str, stack: FocalStack, truth: LightField) -> dict:
    """One solver's run on ``stack``: its setup, per-iteration times and max RE, and the final scores."""
    _, (prob, *_), _ = problem(stack)
    op = prob.operator
    op.adjoint(op.forward(np.zeros(op.shape_in)))  # kernels built, as every solver's first step needs them
    common = min(op.margin, truth.margin)
    score_true = refocusing_score(crop_to_margin(np.asarray(truth.data, np.float64), truth.margin, common),
                                  op.camera, margin=common)
    scoring = [0.0]

    def score(x: np.ndarray) -> float:
        t0 = time.perf_counter()
        value = score_true(crop_to_margin(x, op.margin, common))
        scoring[0] += time.perf_counter() - t0
        return value

    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", solvers.SolverWarning)
        x, history = solve_problem(solver, prob, score=score)
    wall = time.perf_counter() - t0 - scoring[0]
    setup = max(wall - history.time[-1], 0.0)  # before the first iteration: Gram eigen, weight choice, start
    final = score_lightfield(LightField(x.astype(np.float32), op.camera, op.margin), truth)
    return {"solver": solver, "seconds": wall, "setup_s": setup, "iterations": history.iterations,
            "time": [setup + t for t in history.time], "max_re_curve": history.score,
            "max_re": final["max_re"], "psnr": final["psnr"], "settings": history.settings,
            "warnings": history.notes.get("warnings", [])}


def time_to_reach(run: dict, target: float) -> float | None:
    """Seconds until ``run``'s max RE first falls to ``target``; ``None`` when it never does."""
    return next((t for t, e in zip(run["time"], run["max_re_curve"]) if e <= target), None)


def equal_error(a: dict, b: dict) -> dict:
    """``a`` against ``b`` at the better of their final errors: each one's time to reach it, and the speed-up.

    The same at the worse of the two errors (which both reach) is kept beside it: how much
    sooner the more accurate solver gets as far as the other.
    """
    finals = (a["max_re_curve"][-1], b["max_re_curve"][-1])
    out = {"pair": [a["solver"], b["solver"]]}
    for key, target in (("", min(finals)), ("_at_worse", max(finals))):
        ta, tb = time_to_reach(a, target), time_to_reach(b, target)
        out.update({f"target_max_re{key}": target, f"seconds{key}": [ta, tb],
                    f"speedup{key}": tb / ta if ta is not None and tb is not None and ta > 0 else None})
    return out


def verdict(pair: dict) -> str:
    """One line: each solver's time to the common error, and a speed-up only where both reach it."""
    (a, b), (ta, tb) = pair["pair"], pair["seconds"]

    def when(t):
        return "not reached" if t is None else f"{t:.3g} s"

    line = f"{a} vs {b} at max RE {pair['target_max_re']:.4f}: {a} {when(ta)}, {b} {when(tb)}"
    line += ": no speed-up claimed" if pair["speedup"] is None else f": {a} {pair['speedup']:.3g}x faster"
    wa, wb = pair["seconds_at_worse"]
    return line + f" (at the worse max RE {pair['target_max_re_at_worse']:.4f}: {a} {when(wa)}, {b} {when(wb)})"


def compare_case(stack: FocalStack, truth: LightField, names: tuple[str, ...]) -> dict:
    trivial = score_lightfield(trivial_lightfield(stack, margin=truth.margin), truth)
    runs = {s: solver_curve(s, stack, truth) for s in names}
    pairs = [equal_error(runs[a], runs[b]) for a, b in itertools.combinations(names, 2)]
    return {"trivial": {"max_re": trivial["max_re"], "psnr": trivial["psnr"]}, "solvers": runs, "pairs": pairs}


# ---------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/bench/recon.json", help="JSON result file")
    parser.add_argument("--stack", help=f"rendered focal stack (default: {DEFAULT_DIR}/stack.exr, rendered "
                                        "when missing)")
    parser.add_argument("--lightfield", help="its ground-truth light field (default: lightfield.exr beside --stack)")
    parser.add_argument("--solvers", default=",".join(DEFAULT_SOLVERS),
                        help=f"comma-separated solvers to compare (default: {','.join(DEFAULT_SOLVERS)})")
    parser.add_argument("--cases", default=",".join(CASES),
                        help=f"comma-separated data cases of the solver comparison (default: {','.join(CASES)})")
    parser.add_argument("--repeats", type=int, default=3, help="runs of each timed step (median)")
    args = parser.parse_args(argv)
    names = tuple(s.strip() for s in args.solvers.split(",") if s.strip())
    unknown = [s for s in names if s not in SOLVERS]
    if unknown or len(names) < 2:
        parser.error(f"--solvers needs two or more of {', '.join(SOLVERS)}, got {args.solvers!r}")
    cases = tuple(c.strip() for c in args.cases.split(",") if c.strip())
    if not cases or any(c not in CASES for c in cases):
        parser.error(f"--cases takes one or more of {', '.join(CASES)}, got {args.cases!r}")
    if args.repeats < 1:
        parser.error("--repeats must be at least 1")
    try:
        return run(args, names, cases)
    except FocalstackError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def run(args: argparse.Namespace, names: tuple[str, ...], case_names: tuple[str, ...]) -> int:
    stack_path, lf_path = default_inputs(args.stack, args.lightfield)
    stack, lf = read_stack(stack_path), read_lightfield(lf_path)
    check_same_render(stack, lf, stack_path)
    cam = stack.camera
    print(f"{stack_path}: {cam.resolution[0]} x {cam.resolution[1]} px, {cam.views[0]} x {cam.views[1]} views "
          f"({cam.n_open} open), {cam.n_planes} planes, {stack.channels} channel(s); truth {lf_path}")

    e2e = end_to_end(stack_path, args.repeats)
    print(f"\n[end to end] {e2e['command']}")
    print(f"{'CLI, in-process (median) [s]':<36} {e2e['cli_s']:>8.3f}")
    if e2e["cli_subprocess_s"] is not None:
        print(f"{'CLI, subprocess (once) [s]':<36} {e2e['cli_subprocess_s']:>8.3f}")
    shape = " x ".join(map(str, e2e["lightfield_shape"]))
    print(f"{'rfft2 + irfft2, ' + shape + ' [s]':<36} {e2e['fft_round_trip_s']:>8.3f}")
    print(f"{'  same, padded to ' + ' x '.join(map(str, e2e['fft_grid'])) + ' [s]':<36} "
          f"{e2e['fft_round_trip_grid_s']:>8.3f}")
    print(f"end-to-end ratio {e2e['ratio']:.2f} (aim <= {AIM:g}); over the padded grid {e2e['ratio_padded_grid']:.2f}")
    for stage, seconds in e2e["stages_s"].items():
        print(f"  {stage:<34} {seconds:>8.3f}  {seconds / e2e['cli_s']:>6.1%} of the CLI run")
    print(f"  dominant stage: {e2e['dominant_stage']} ({e2e['dominant_fraction']:.0%} of the stages)")

    truth = luminance_lightfield(lf)
    stacks = {"rendered": luminance_stack(stack), "model-consistent": model_consistent_stack(truth)}
    cases = {}
    for case in case_names:
        data = stacks[case]
        result = {"data": STACK_LABELS[CASES[case]], **compare_case(data, truth, names)}
        if case == "rendered":
            synth = to_reference_grid(stacks["model-consistent"]).data.astype(np.float64)
            rendered = to_reference_grid(data).data.astype(np.float64)
            result["stack_model_error"] = float(np.linalg.norm(rendered - synth) / np.linalg.norm(synth))
        cases[case] = result
        print(f"\n[{case}] {result['data']}")
        print(f"{'solver':<10} {'max RE':>8} {'PSNR':>7} {'iters':>6} {'setup [s]':>10} {'total [s]':>10}")
        print(f"{'trivial':<10} {result['trivial']['max_re']:>8.4f} {result['trivial']['psnr']:>7.2f}")
        for r in result["solvers"].values():
            print(f"{r['solver']:<10} {r['max_re']:>8.4f} {r['psnr']:>7.2f} {r['iterations']:>6d} "
                  f"{r['setup_s']:>10.3f} {r['seconds']:>10.3f}")
        for pair in result["pairs"]:
            print(verdict(pair))
    out = {"stack": stack_path, "lightfield": lf_path, "views": list(cam.views), "resolution": list(cam.resolution),
           "planes": cam.n_planes, "end_to_end": e2e, "cases": cases, "solvers": list(names),
           "provenance": provenance(benchmark="bench/recon.py")}
    write_json(args.out, out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
