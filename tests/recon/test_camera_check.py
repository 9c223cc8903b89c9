"""The aperture check of ``focalstack recon`` (:mod:`focalstack.recon.camera_check`).

Oracles independent of the check: stacks synthesised with the analytic model (``synthesize_stack``,
i.e. ``FocalStackOperator``) from the closed-form light field of the ``disks`` scene seen by a camera
whose aperture is 0.8 or 1.2 times the one the stack's header states; the header's camera is the
scene's. A stated camera that is right must pass silently, noise-free and with photon noise.
"""

import dataclasses
import json

import numpy as np
import pytest

from focalstack.camera import required_margin
from focalstack.cli import main
from focalstack.files import FocalStack, LightField, read_lightfield, read_stack, write_stack
from focalstack.lightfield.synthesis import synthesize_stack
from focalstack.noise import NoiseModel
from focalstack.recon.camera_check import (
    MIN_BLUR_CHANGE,
    MIN_EVIDENCE,
    MIN_FACTOR_CHANGE,
    check_camera,
    largest_blur,
)
from focalstack.recon.reconstruct import reconstruct
from focalstack.recon.resample import box_resampling_matrix, resampling_transfer
from focalstack.scenes.analytic import analytic_lightfield
from focalstack.studies.study import study_scene

#: The disks at 36 px and 5 x 5 views: the largest defocus blur is 11.4 px, so a 20 % error of the
#: aperture changes it by 2.3 px (above MIN_BLUR_CHANGE), and a check takes 1.5 to 5 s.
RESOLUTION, VIEWS = 36, 5
PHOTONS = 1e4


def disks_stack(factor: float, noise: NoiseModel | None = None) -> FocalStack:
    """The stack of the disks seen through ``factor`` times the scene's aperture, with the scene's camera in its header."""
    scene = study_scene("disks", resolution=RESOLUTION, views=VIEWS)
    stated = scene.camera
    true = dataclasses.replace(stated, aperture_diameter=stated.aperture_diameter * factor, du=None)
    margin = required_margin(true)
    lf = analytic_lightfield(dataclasses.replace(scene, camera=true), margin=margin, supersample=2)
    stack = synthesize_stack(LightField(lf.astype(np.float32), true, margin, {"made": "test"}), noise=noise)
    return dataclasses.replace(stack, camera=stated)


@pytest.fixture(scope="module")
def stacks():
    return {(factor, photons): disks_stack(factor, None if photons is None else NoiseModel(photons, 0.0, 3))
            for factor in (0.8, 1.0, 1.2) for photons in (None, PHOTONS)}


# ---------------------------------------------------------------------- the decision
@pytest.mark.parametrize("photons", [None, PHOTONS], ids=["noise-free", "photon-noise"])
def test_the_stated_aperture_passes_silently(stacks, photons):
    check = check_camera(stacks[(1.0, photons)])
    assert check.checked and check.message is None and not check.warned
    assert check.factor == pytest.approx(1.0, abs=0.03)   # measured: 1.004 noise-free, 1.005 with photons
    assert check.evidence == 0.0 and check.profile["1"] == 0.0
    record = json.loads(json.dumps(check.to_dict()))     # JSON-ready, as extra["reconstruction"] stores it
    assert record["warned"] is False and record["settings"]["aperture_model"] == "cells"


@pytest.mark.parametrize("factor", [0.8, 1.2])
@pytest.mark.parametrize("photons", [None, PHOTONS], ids=["noise-free", "photon-noise"])
def test_a_misstated_aperture_warns_in_one_line(stacks, factor, photons):
    check = check_camera(stacks[(factor, photons)])
    assert check.checked and check.warned
    # Measured: 0.820 / 1.194 noise-free, 0.795 / 1.203 with 1e4 photons.
    assert check.factor == pytest.approx(factor, abs=0.04)
    assert max(check.factor, 1 / check.factor) >= MIN_FACTOR_CHANGE and check.blur_change >= MIN_BLUR_CHANGE
    assert check.evidence / max(1.0, check.noise_scale) >= MIN_EVIDENCE
    message = check.message
    assert "\n" not in message and "aperture_diameter" in message and f"{check.factor:.2f} times" in message
    assert "6 mm" in message and ("shrinks" if factor < 1 else "grows") in message


def test_a_constant_or_black_stack_says_nothing():
    camera = study_scene("disks", resolution=16, views=3).camera
    for value in (0.5, 0.0):
        stack = FocalStack(np.full((camera.n_planes, 16, 16), value, dtype=np.float32), camera, "matched")
        check = check_camera(stack)
        assert not check.checked and check.message is None and check.reason
    # One plane: no defocus to compare.
    single = camera.with_planes(camera.planes[-1:], reference_distance=camera.reference_distance)
    assert not check_camera(FocalStack(np.ones((1, 16, 16), np.float32), single, "matched")).checked


# ---------------------------------------------------------------------- its parts
def test_the_resampling_transfer_matches_a_resampled_sinusoid():
    """Physical pixels of a plane magnified by M average M reference pixels; resampled back they pass
    exp(2 pi i f x) with sinc(f) times the transfer (1 for M = 1)."""
    n, keep = 96, slice(8, 88)
    frequencies = np.array([0.05, 0.15, 0.3])
    assert np.allclose(resampling_transfer(n, 1.0, frequencies, keep), 1.0)
    m = 1.141
    x = np.arange(n) - (n - 1) / 2
    edges = m * (np.arange(n + 1) - n / 2)                   # physical pixel edges on the reference grid
    measured = []
    for f in frequencies:
        # mean of exp(2 pi i f t) over each physical pixel, then the box resampling
        phys = (np.exp(2j * np.pi * f * edges[1:]) - np.exp(2j * np.pi * f * edges[:-1])) / (2j * np.pi * f * np.diff(edges))
        resampled = box_resampling_matrix(n, m) @ phys
        measured.append((resampled[keep] * np.exp(-2j * np.pi * f * x[keep])).mean().real / np.sinc(f))
    assert np.allclose(resampling_transfer(n, m, frequencies, keep), measured, atol=1e-12)
    assert np.all(np.asarray(measured) < 1.0)                # it blurs


def test_the_largest_blur_is_the_front_plane_at_the_far_end():
    camera = study_scene("disks", resolution=16, views=3).camera
    # The largest blur: the front plane of the working range's far end, D |b| / dx.
    assert largest_blur(camera) == pytest.approx(
        float(np.max(np.abs(camera.shears[:, None] - np.array([-0.0175, 0.159])[None]))) * 0.006 / camera.pixel_pitch,
        rel=0.02)


# ---------------------------------------------------------------------- where it runs
def test_reconstruct_records_the_check_and_its_warning(stacks):
    lf = reconstruct(stacks[(0.8, None)], solver="direct", camera_check=True)
    record = lf.extra["reconstruction"]
    assert record["camera_check"]["warned"] and record["camera_check"]["factor"] == pytest.approx(0.8, abs=0.04)
    assert record["warnings"] == [record["camera_check"]["message"]]
    skipped = reconstruct(stacks[(1.0, None)], solver="direct").extra["reconstruction"]  # off by default
    assert "camera_check" not in skipped and "warnings" not in skipped


def test_focalstack_recon_prints_the_warning_once(stacks, tmp_path, capsys):
    write_stack(tmp_path / "stack.exr", stacks[(1.2, PHOTONS)])
    assert main(["recon", str(tmp_path / "stack.exr"), "-o", str(tmp_path / "lf.exr"), "--solver", "direct"]) == 0
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if "fits an aperture" in line]
    assert len(lines) == 1 and lines[0].startswith("focalstack: warning: the stack fits an aperture of 1.")
    stored = read_lightfield(tmp_path / "lf.exr").extra["reconstruction"]["camera_check"]
    assert stored["warned"] and stored["message"] in lines[0]


# ---------------------------------------------------------------------- ray-traced stacks
@pytest.mark.slow
def test_a_ray_traced_stack_passes_and_its_misstated_header_warns(tmp_path_factory):
    """The disks ray traced through the continuous disc at 64 px, 7 x 7 views, 32 spp (Monte Carlo noise):
    the panel's render (``bench/panel.py``), into the session's render cache."""
    from focalstack.studies.renders import RenderSpec, ensure_stack, prepare, truth_design

    spec = RenderSpec("disks", 64, 7, 32, 64, 0)
    cache = tmp_path_factory.getbasetemp() / "panel-renders"
    rule, count = truth_design(spec)
    prepare(cache, spec, [(rule, count)])
    stack = read_stack(ensure_stack(cache, spec, rule, count))
    right = check_camera(stack)
    assert right.checked and not right.warned and right.settings["aperture_model"] == "disc"
    assert right.factor == pytest.approx(1.0, abs=0.03)        # measured 0.994
    camera = stack.camera
    wrong = dataclasses.replace(camera, aperture_diameter=camera.aperture_diameter / 0.8, du=camera.du / 0.8)
    check = check_camera(dataclasses.replace(stack, camera=wrong))
    assert check.warned and check.factor == pytest.approx(0.8, abs=0.04)   # measured 0.809


@pytest.mark.slow
def test_the_stability_study_catches_a_20_percent_aperture_error(tmp_path):
    """The quick configuration's ray-traced disks (48 px, 5 x 5 views, 8 spp), its ``camera`` case only."""
    from focalstack.studies import run_study

    run_study("stability", tmp_path, quick=True, scheduler="sync", progress=False,
              scenes=[["disks", "render"]], scale_cases=["camera"])
    out = json.loads((tmp_path / "stability" / "results.json").read_text())
    rows = {r["value"]: r for r in out["rows"]}
    assert rows[0.2]["camera_warning"] and rows[0.2]["detected"]
    assert any("fits an aperture" in m for m in rows[0.2]["messages"])
    assert rows[0.2]["camera_factor"] == pytest.approx(1 / 1.2, abs=0.04)   # measured 0.855
    assert rows[0.0]["camera_warning"] is False                              # the right camera: silent
    camera = out["summary"]["at_scale"]["camera_check"]
    assert camera["caught"]["0.2"] is True and camera["false_alarms"] == []
    text = (tmp_path / "stability" / "summary.md").read_text()
    assert "The aperture check" in text and "| 0.2 | 0.833 | yes |" in text
