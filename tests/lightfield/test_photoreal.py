"""The photoreal figure (the original study's Fig. 4b-e) on two textured planes at known depths.

The left half of the scene is a plane at NEAR_Z that occludes one at FAR_Z (``test_viewer.two_planes``):
the occlusion edge lies between the columns 31 and 32 of the central view, and the near plane's shift
between the views at ``u = -B/2`` and ``+B/2`` is ``(F_ref/F_near - 1) B / dx`` by the thin lens.
"""

import json

import numpy as np
import pytest
from test_viewer import CAMERA, NEAR_Z, two_planes

from focalstack.cli import main
from focalstack.files import LightField, write_lightfield, write_stack
from focalstack.lightfield import products, synthesis
from focalstack.lightfield.photoreal import photoreal_figure
from focalstack.output import strict_json

EDGE = (CAMERA.resolution[1] - 1) / 2  # the occlusion edge's column in the central view


@pytest.fixture(scope="module")
def data():
    truth = two_planes(CAMERA, margin=12)
    noise = np.random.default_rng(0).normal(0, 0.02, truth.data.shape) * CAMERA.open_cells[..., None, None]
    rec = LightField(truth.data + noise, CAMERA, truth.margin, {"made": "test_photoreal"})
    return synthesis.synthesize_stack(truth), rec, truth


def near_shift(baseline: float) -> float:
    """The near plane's shift x_right - x_left [px], from the thin lens (independent of products)."""
    image_distance = 1 / (1 / CAMERA.focal_length - 1 / NEAR_Z)
    return (CAMERA.reference_distance / image_distance - 1) * baseline / CAMERA.pixel_pitch


def test_numbers_match_independent_computations(data):
    stack, rec, truth = data
    fig, numbers = photoreal_figure(stack, rec, truth)
    assert fig.axes
    json.loads(strict_json(numbers))  # strict JSON as written
    crop = numbers["crop"]
    assert crop["x"] <= EDGE - 1 and crop["x"] + crop["size"] >= EDGE + 2  # the crop holds the occlusion edge
    assert "largest depth discontinuity" in crop["chosen"]
    stereo = numbers["stereo"]
    baseline = (CAMERA.views[1] - 1) * CAMERA.du  # the whole open row at v = 0
    assert stereo["baseline_m"] == pytest.approx(baseline) and stereo["baseline_cm"] == pytest.approx(baseline * 100)
    assert stereo["u_m"] == pytest.approx([-baseline / 2, 0, baseline / 2])
    expected = near_shift(baseline)
    assert stereo["truth_px"] == pytest.approx(expected, abs=0.25)
    assert stereo["reconstruction_px"] == pytest.approx(expected, abs=0.25)
    assert stereo["occluder_depth_m"] == pytest.approx(NEAR_Z, rel=0.05)
    # PSNR and SSIM of the crop, recomputed with scikit-image on the same luminance crops and data range.
    from skimage.metrics import peak_signal_noise_ratio, structural_similarity

    window = (slice(crop["y"], crop["y"] + crop["size"]), slice(crop["x"], crop["x"] + crop["size"]))
    fused = {name: products.all_in_focus(lf, method="fusion", depth=products.depth_map(lf))
             for name, lf in (("rec", rec), ("truth", truth))}
    truth_grey = fused["truth"]
    assert numbers["data_range"] == pytest.approx(np.percentile(truth_grey, 99.5) - truth_grey.min())
    quality = numbers["crop_quality"]
    a, b = fused["truth"][window], fused["rec"][window]
    assert quality["psnr_db"] == pytest.approx(peak_signal_noise_ratio(a, b, data_range=numbers["data_range"]))
    assert quality["ssim"] == pytest.approx(structural_similarity(a, b, data_range=numbers["data_range"]))
    assert 30 < quality["psnr_db"] < 80 and quality["ssim"] > 0.95


def test_truth_against_itself_is_strict_json(data):
    stack, _, truth = data
    _, numbers = photoreal_figure(stack, truth, truth, crop=(20, 10, 16))
    assert numbers["crop"] == {"x": 20, "y": 10, "size": 16, "chosen": "given"}
    assert numbers["crop_quality"]["psnr_db"] is None and "infinite" in numbers["crop_quality"]["undefined"]
    assert numbers["crop_quality"]["ssim"] == pytest.approx(1.0)
    assert numbers["stereo"]["difference_px"] == 0
    assert "Infinity" not in strict_json(numbers) and "NaN" not in strict_json(numbers)


@pytest.mark.slow  # 8 s, three reports; the figure's numbers are checked in the fast tier above
def test_compare_writes_the_figure_into_the_set(data, tmp_path, capsys):
    stack, rec, truth = data
    paths = {name: tmp_path / f"{name}.exr" for name in ("rec", "truth", "stack")}
    write_lightfield(paths["rec"], rec)
    write_lightfield(paths["truth"], truth)
    write_stack(paths["stack"], stack)
    out = tmp_path / "report"
    args = ["compare", str(paths["rec"]), "--truth", str(paths["truth"]), "-o", str(out)]
    assert main([*args, "--photoreal"]) == 2  # no stack: refused, nothing written
    assert "--photoreal needs --stack" in capsys.readouterr().err and not out.exists()
    assert main([*args, "--stack", str(paths["stack"]), "--photoreal"]) == 0
    assert (out / "photoreal.png").read_bytes()[:4] == b"\x89PNG"
    numbers = json.loads((out / "photoreal.json").read_text())
    assert json.loads((out / "scores.json").read_text())["photoreal"] == numbers
    assert numbers["stereo"]["truth_px"] == pytest.approx(near_shift(numbers["stereo"]["baseline_m"]), abs=0.25)
    text = (out / "report.md").read_text()
    assert "## Photoreal figure" in text and "(photoreal.png)" in text
    assert f"Stereo baseline {numbers['stereo']['baseline_cm']:.3g} cm" in text
    # A later report without the option replaces the set: the figure goes with it.
    assert main([*args, "--stack", str(paths["stack"])]) == 0
    assert not (out / "photoreal.png").exists() and not (out / "photoreal.json").exists()
    assert main([*args, "--stack", str(paths["stack"]), "--photoreal", "--photoreal-crop", "60,40,16"]) == 2
    assert "photoreal crop" in capsys.readouterr().err and not (out / "photoreal.png").exists()
