"""Where the expected-error model misses the optimised designs of ``focalstack study design`` (issue 20).

The study's 64 px optimum of the flat prior on ``disks-far`` measures 1.57x the rule's max RE where the model
predicted 0.84x. This script renders, at 48 px and 5 x 5 views (stacks at ``--spp``, detector noise of
``--photons`` added, seed 0), the rule's 5 planes, that optimum and two variants of it (without its duplicated
plane; with its reference plane moved back to the rule's) and the study's optimum of the pilot prior,
reconstructs each with ``prior`` and reports:

``measured``
    the default solve's max RE against the rendered truth;
``signal`` / ``noise``
    the max RE of the solve's fit held (a linear map of the data) applied to the stack before its detector noise
    and to that noise alone, the noise-free part weighted as the noisy stack is;
``measured inside`` / ``signal inside``
    the same with the refocused images' outer band (as wide as the light field's margin, 8 px here) left out:
    what the field's edges add, which the periodic model does not see;
``pilot weights``
    the same solve with the layer weights of the pilot (the rule's noisy stack) in place of those ``prior``
    re-learns on the design's stack: what the model assumes of the estimator;
``predicted``
    the model with the pilot prior (as ``study design`` predicts), then with the truth's own radial spectrum
    (``ScenePrior.radial_spectrum`` of the truth's views) and with the truth's own depth map as its depths;
    its signal part (``signal_re``), to set beside the measured one;
``truth's layers``
    the model given the truth itself as layers in place of the prior (``truth_layers``: its central view split
    by its depth map, :func:`~focalstack.design.expected_error.layer_spectra`), and that prediction's signal
    part: the loss the model computes for this very scene, with no prior statistics left to blame.

Writes ``--out`` (JSON) and prints a table. About 20 s on 2 cores.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from focalstack.cli import main as cli
from focalstack.design.expected_error import (
    DepthPrior,
    ScenePrior,
    expected_error_of_stack,
    layer_spectra,
    radial_power,
)
from focalstack.files import LightField, read_depth_truth, read_lightfield, read_stack
from focalstack.noise import NoiseModel, add_noise
from focalstack.output import write_json
from focalstack.provenance import provenance
from focalstack.recon.metrics import refocusing_error_of_images, refocusing_images, score_lightfield, sweep_depths
from focalstack.scenes import planes_override
from focalstack.studies.design import held_prior_fit

#: Plane distances [mm] of the designs; ``rule`` is the scene's own (the Fourier rule's 5 planes).
DESIGNS = {"rule": None,
           "optimised (flat prior, 64 px study)": (53.1915, 55.9812, 56.9433, 56.9533, 60.0000),
           "without its duplicated plane": (53.1915, 55.9812, 56.9433, 60.0000),
           "its reference plane at the rule's": (53.1915, 55.9812, 56.9433, 56.9533, 58.9468),
           "optimised (pilot prior, 64 px study)": (50.8695, 54.3532, 54.4078, 54.4206, 59.9966)}


def render(scene: str, folder: Path, distances, spp: int) -> tuple:
    extra = [] if distances is None else ["-D", planes_override([d * 1e-3 for d in distances])]
    with contextlib.redirect_stdout(io.StringIO()):
        assert cli(["render", scene, "-o", str(folder), "--resolution", "48", "--views", "5", "--spp", str(spp), "-q",
                    *extra]) == 0
    return read_stack(folder / "stack.exr"), read_lightfield(folder / "lightfield.exr"), folder / "depth.exr"


def max_re(x: np.ndarray, operator, truth: LightField) -> float:
    return float(score_lightfield(LightField(x.astype(np.float32), operator.camera, operator.margin, {}, {}),
                                  truth)["max_re"])


def max_re_inside(x: np.ndarray, operator, truth: LightField) -> float:
    """The max RE with the refocused images' outer band, as wide as the light field's margin, left out: the
    model is periodic, the reconstruction guesses what lies beyond the stack's field from its edges."""
    cam, m, band = truth.camera, truth.margin, operator.margin
    t = np.asarray(truth.data, dtype=float)
    inside = (slice(None), slice(band, cam.resolution[0] - band), slice(band, cam.resolution[1] - band))
    depths = sweep_depths(cam)
    diff, true = (refocusing_images(a, cam, depths=depths, margin=m)[inside] for a in (x - t, t))
    return float(refocusing_error_of_images(depths, diff, true)["max_re"])


def measure(stack, noisy, truth: LightField, pilot: ScenePrior) -> dict[str, float]:
    """The solve's max RE, its parts with the fit held, and the solve with the pilot's layer weights."""
    fit, data, clean = held_prior_fit(noisy, stack)
    operator = fit.basis.operator
    cam = operator.camera
    weights = pilot.depth_prior(cam).layer_weights(cam, fit.basis.disparities)
    pilot_fit = replace(fit, weights=weights / weights.sum() * fit.weights.sum())
    return {"measured": max_re(fit.for_data(data).lightfield, operator, truth),
            "signal": max_re(fit.for_data(clean).lightfield, operator, truth),
            "measured inside": max_re_inside(fit.for_data(data).lightfield, operator, truth),
            "signal inside": max_re_inside(fit.for_data(clean).lightfield, operator, truth),
            "noise": max_re(np.asarray(truth.data) + fit.for_data(data - clean).lightfield, operator, truth),
            "pilot weights": max_re(pilot_fit.for_data(data).lightfield, operator, truth)}


def predict(noisy, truth: LightField, depth_file: Path, pilot: ScenePrior) -> dict[str, float]:
    cam = noisy.camera
    m = truth.margin
    inside = (slice(m, m + cam.resolution[0]), slice(m, m + cam.resolution[1]))
    views = np.asarray(truth.data)[cam.open_cells][(slice(None), *inside)]
    estimator = replace(pilot, radial_spectrum=None)
    scenes = {"predicted": pilot, "predicted, truth's spectrum": replace(pilot, radial_spectrum=radial_power(views)),
              "predicted, truth's depths": replace(pilot, depth=DepthPrior.from_file(depth_file))}
    out = {name: expected_error_of_stack(noisy, scene, estimator=estimator) for name, scene in scenes.items()}
    centre = np.asarray(truth.data, dtype=float)[(cam.views[0] - 1) // 2, (cam.views[1] - 1) // 2][inside]
    layers = layer_spectra(cam, centre, read_depth_truth(depth_file).depth)
    out["truth's layers"] = expected_error_of_stack(noisy, pilot, estimator=estimator, truth_layers=layers)
    return {**{name: float(e.max_re) for name, e in out.items()},
            "predicted signal": float(out["predicted"].signal_re.max()),
            "truth's layers signal": float(out["truth's layers"].signal_re.max())}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="disks-far")
    parser.add_argument("--spp", type=int, default=256)
    parser.add_argument("--photons", type=float, default=1000.0)
    parser.add_argument("--out", type=Path, default=Path("out/bench/design_gap.json"))
    args = parser.parse_args(argv)
    rows, pilot = {}, None
    with tempfile.TemporaryDirectory() as tmp:
        for k, (name, distances) in enumerate(DESIGNS.items()):
            stack, truth, depth_file = render(args.scene, Path(tmp) / str(k), distances, args.spp)
            noisy = add_noise(replace(stack, data=np.maximum(stack.data, 0.0)), NoiseModel(args.photons, 0.0, 0))
            before = replace(stack, data=np.maximum(stack.data, 0.0))
            pilot = ScenePrior.from_stack(noisy) if pilot is None else pilot  # the rule's stack comes first
            rows[name] = {**measure(before, noisy, truth, pilot), **predict(noisy, truth, depth_file, pilot)}
            print(f"{name:38s} " + "  ".join(f"{key} {value:.4f}" for key, value in rows[name].items()), flush=True)
    write_json(args.out, {"scene": args.scene, "spp": args.spp, "photons": args.photons, "rows": rows,
                          "provenance": provenance(script="bench/design_gap.py")})
    return 0


if __name__ == "__main__":
    sys.exit(main())
