"""Where the expected-error model misses the optimised designs of ``focalstack study design`` (issue 20).

The study's 64 px optimum of the flat prior on ``disks-far``, with a minimum gap of 10 um (before the default
distinct-image gap), measured 1.57x the rule's max RE where the model predicted 0.84x. This script renders,
at 48 px and 5 x 5 views (stacks at ``--spp``, detector noise of ``--photons`` added, seed 0), the rule's 5
planes, that optimum and two variants of it (without its duplicated plane; with its reference plane moved back
to the rule's) and the study's optimum of the pilot prior at that gap, reconstructs each with ``prior`` and
reports:

``trivial`` / ``truth floor``
    the light field every reconstruction must beat (every view the stack's S_ref / w_ref) and the rendered
    truth's own noise floor as its render recorded it (a score within 4x of it is the truth's, not the solve's);
``measured``
    the max RE against the rendered truth of ``prior``'s fit with its closed form of the stack extended by its
    edges (``field="extended"``, the default solve before the finite field below);
``signal`` / ``noise``
    the max RE of that solve's fit held (a linear map of the data) applied to the stack before its detector noise
    and to that noise alone, the noise-free part weighted as the noisy stack is;
``measured inside`` / ``signal inside``
    the same with the refocused images' outer band (:data:`INSIDE_BAND_PX`) left out:
    what the field's edges add, which the periodic model does not see;
``pilot weights``
    the same solve with the layer weights of the pilot (the rule's noisy stack) in place of those ``prior``
    re-learns on the design's stack: what the model assumes of the estimator;
``predicted``
    the model with the pilot prior (as ``study design`` predicts), then with the truth's own radial spectrum
    (``ScenePrior.radial_spectrum`` of the truth's views) and with the truth's own depth map as its depths;
    its signal part (``signal_re``), to set beside the measured one;
``in-model signal`` / ``in-model signal inside``
    the held fit's loss on a stack the layer model describes exactly (the truth's layers below, on black beyond
    the field, through the fit's own disc basis) against those layers' light field: what the reconstruction of
    a finite field loses that the periodic model does not see, with no ray tracing, occlusion or prior left;
``finite field`` / ``finite field signal`` / ``finite field in-model signal``
    the same fit's prior with the data only on the stack's pixels (:func:`~focalstack.recon.priors.finite_field_mean`,
    ``prior``'s default solve) on the noisy stack, on the stack before its detector noise and on the in-model
    stack: what the reconstruction of the finite field gives, and whether it meets the periodic model;
``truth's layers``
    the model given the truth itself as layers in place of the prior (``truth_layers``: its central view split
    by its depth map, :func:`~focalstack.design.expected_error.layer_spectra`), and that prediction's signal
    part: the loss the model computes for this very scene, with no prior statistics left to blame.

Writes ``--out`` (JSON) and prints a table. About a minute on 2 cores.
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
import scipy.fft as sfft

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
from focalstack.recon.layers import layers_to_lightfield
from focalstack.recon.metrics import (
    recorded_truth_floor,
    refocusing_error_of_images,
    refocusing_images,
    score_lightfield,
    sweep_depths,
)
from focalstack.recon.operators import FocalStackOperator
from focalstack.recon.priors import finite_field_mean
from focalstack.recon.reconstruct import trivial_lightfield
from focalstack.scenes import planes_override
from focalstack.studies.design import held_prior_fit, with_layer_weights

#: Band [pixels] at the refocused images' edges the ``inside`` rows leave out: the rule's light-field margin at
#: this size (the designs' own are 7 to 10), the same for every design so that the rows compare.
INSIDE_BAND_PX = 8
#: Black border [pixels] about the field of the in-model scene: wider than the largest blur of its stacks.
IN_MODEL_BORDER = 32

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
    """The max RE with the refocused images' outer :data:`INSIDE_BAND_PX` left out: the model is periodic, the
    reconstruction guesses what lies beyond the stack's field from its edges."""
    cam, m, band = truth.camera, truth.margin, INSIDE_BAND_PX
    t = np.asarray(truth.data, dtype=float)
    inside = (slice(None), slice(band, cam.resolution[0] - band), slice(band, cam.resolution[1] - band))
    depths = sweep_depths(cam)
    diff, true = (refocusing_images(a, cam, depths=depths, margin=m)[inside] for a in (x - t, t))
    return float(refocusing_error_of_images(depths, diff, true)["max_re"])


def in_model(fit, layers: np.ndarray) -> tuple[np.ndarray, LightField]:
    """The truth's own layers as a scene on black beyond the field (a border of :data:`IN_MODEL_BORDER`), through
    the layer model's stack (the fit's disc basis and data weights) and its light field, both cut to the field
    the solve sees: data the model describes exactly but for the field's edges, which the periodic model omits."""
    operator = fit.basis.operator
    cam, b, m = operator.camera, IN_MODEL_BORDER, operator.margin
    ny, nx = cam.resolution
    wide = FocalStackOperator(cam, boundary="periodic", margin=b, plane_distances=operator.plane_distances,
                              weights=operator.weights, aperture=operator.aperture, stack_grid=operator.stack_grid)
    basis = wide.layer_basis(fit.basis.disparities)
    images = sfft.irfft2(layers, s=cam.resolution)
    z = sfft.rfft2(np.pad(images, ((0, 0), (b, b), (b, b)))).reshape(layers.shape[0], -1).T
    spectrum = np.einsum("fik,fk->if", basis.projected, z).reshape(wide.weights.size, wide.fft_shape[0], -1)
    stack = wide.stack_of_spectrum(spectrum)[:, b:b + ny, b:b + nx]
    lightfield = layers_to_lightfield(basis, z)[:, :, b - m:b + ny + m, b - m:b + nx + m]
    return stack, LightField(lightfield.astype(np.float32), cam, m, {}, {})


def truth_layers(noisy, truth: LightField, depth: np.ndarray) -> np.ndarray:
    """The truth's central view split over the layers by its depth map [m] (``layer_spectra``)."""
    cam, m = noisy.camera, truth.margin
    centre = np.asarray(truth.data, dtype=float)[(cam.views[0] - 1) // 2, (cam.views[1] - 1) // 2]
    return layer_spectra(cam, centre[m:m + cam.resolution[0], m:m + cam.resolution[1]], depth)


def measure(stack, noisy, truth: LightField, pilot: ScenePrior, layers: np.ndarray) -> dict[str, float]:
    """The solve's max RE, its parts with the fit held, the solve with the pilot's layer weights, and the held
    fit's loss on the in-model stack of the truth's layers."""
    fit, data, clean = held_prior_fit(noisy, stack)
    operator = fit.basis.operator
    pilot_fit = with_layer_weights(fit, pilot)
    model_stack, model_truth = in_model(fit, layers)
    stacks = {"data": data, "clean": clean, "in-model": model_stack}
    held = {name: fit.for_data(y).lightfield for name, y in stacks.items()}
    finite = {name: layers_to_lightfield(fit.basis, finite_field_mean(fit, y)[0]) for name, y in stacks.items()}
    floor = recorded_truth_floor(truth)
    return {"trivial": max_re(trivial_lightfield(noisy, margin=operator.margin).data, operator, truth),
            "truth floor": float("nan") if floor is None else floor,
            "measured": max_re(held["data"], operator, truth),
            "signal": max_re(held["clean"], operator, truth),
            "measured inside": max_re_inside(held["data"], operator, truth),
            "signal inside": max_re_inside(held["clean"], operator, truth),
            "noise": max_re(np.asarray(truth.data) + fit.for_data(data - clean).lightfield, operator, truth),
            "pilot weights": max_re(pilot_fit.for_data(data).lightfield, operator, truth),
            "in-model signal": max_re(held["in-model"], operator, model_truth),
            "in-model signal inside": max_re_inside(held["in-model"], operator, model_truth),
            "finite field": max_re(finite["data"], operator, truth),
            "finite field signal": max_re(finite["clean"], operator, truth),
            "finite field in-model signal": max_re(finite["in-model"], operator, model_truth)}


def predict(noisy, truth: LightField, depth: DepthPrior, pilot: ScenePrior, layers: np.ndarray) -> dict[str, float]:
    cam = noisy.camera
    m = truth.margin
    inside = (slice(m, m + cam.resolution[0]), slice(m, m + cam.resolution[1]))
    views = np.asarray(truth.data)[cam.open_cells][(slice(None), *inside)]
    estimator = replace(pilot, radial_spectrum=None)
    scenes = {"predicted": pilot, "predicted, truth's spectrum": replace(pilot, radial_spectrum=radial_power(views)),
              "predicted, truth's depths": replace(pilot, depth=depth)}
    out = {name: expected_error_of_stack(noisy, scene, estimator=estimator) for name, scene in scenes.items()}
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
            before = replace(stack, data=np.maximum(stack.data, 0.0))
            noisy = add_noise(before, NoiseModel(args.photons, 0.0, 0))
            pilot = ScenePrior.from_stack(noisy) if pilot is None else pilot  # the rule's stack comes first
            depth = read_depth_truth(depth_file).depth
            layers = truth_layers(noisy, truth, depth)
            depths = DepthPrior.from_depths(depth, source=str(depth_file))
            rows[name] = {**measure(before, noisy, truth, pilot, layers), **predict(noisy, truth, depths, pilot, layers)}
            print(f"{name:38s} " + "  ".join(f"{key} {value:.4f}" for key, value in rows[name].items()), flush=True)
    write_json(args.out, {"scene": args.scene, "spp": args.spp, "photons": args.photons, "rows": rows,
                          "provenance": provenance(script="bench/design_gap.py")})
    return 0


if __name__ == "__main__":
    sys.exit(main())
