"""The product commands: refocus, views, stereo, depth, synth (import-hci is in test_hci.py)."""

import json

import numpy as np
import pytest
from test_products import CAMERA, planar_lightfield

from focalstack.camera import Camera
from focalstack.cli import main
from focalstack.files import (
    DEPTH_ATTRIBUTE,
    DepthTruth,
    disparity_of_depth,
    read_image_exr,
    read_lightfield,
    read_stack,
    write_depth_truth,
    write_image_exr,
    write_lightfield,
    write_stack,
)
from focalstack.lightfield import synthesis
from focalstack.lightfield.products import PRODUCT_ATTRIBUTE

PNG = b"\x89PNG\r\n\x1a\n"
COMMANDS = ("refocus", "views", "stereo", "depth", "synth", "import-hci")


@pytest.fixture(scope="module")
def lf_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("lf") / "plane.exr"
    lf = planar_lightfield(CAMERA, 1.0, margin=6)
    lf.provenance = {"made": "test_products_cli"}
    write_lightfield(path, lf)
    return path


@pytest.mark.parametrize("command", COMMANDS)
def test_help(command, capsys):
    assert main([command, "--help"]) == 0
    assert "Usage:" in capsys.readouterr().out


def test_refocus_writes_png_and_exr_with_provenance(lf_path, tmp_path, capsys):
    out = tmp_path / "focus.png"
    assert main(["refocus", str(lf_path), "-o", str(out), "--depth", "1.0"]) == 0
    assert "objects at 1000.0 mm" in capsys.readouterr().out
    assert out.read_bytes()[:8] == PNG
    channels, meta = read_image_exr(tmp_path / "focus.exr", PRODUCT_ATTRIBUTE)
    assert channels["Y"].shape == CAMERA.resolution
    assert meta["product"] == "refocus" and meta["settings"]["object_distance"] == pytest.approx(1.0)
    assert meta["provenance"]["source_provenance"] == {"made": "test_products_cli"}
    assert main(["refocus", str(lf_path), "-o", str(tmp_path / "aif.png"), "--all-in-focus", "central"]) == 0
    centre = read_lightfield(lf_path).interior()[2, 2]
    np.testing.assert_array_equal(read_image_exr(tmp_path / "aif.exr", PRODUCT_ATTRIBUTE)[0]["Y"], centre)


def test_views_at_points_and_all(lf_path, tmp_path):
    out = tmp_path / "views"
    assert main(["views", str(lf_path), "-o", str(out), "--at", "0.0005,0", "--all"]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert "view_u+0.5000mm_v+0.0000mm.png" in names and "mosaic.png" in names
    assert sum(n.endswith(".exr") for n in names) == 1 + CAMERA.n_open
    lf = read_lightfield(lf_path)
    mid = read_image_exr(out / "view_u+0.5000mm_v+0.0000mm.exr", PRODUCT_ATTRIBUTE)[0]["Y"]
    np.testing.assert_allclose(mid, 0.5 * (lf.interior()[2, 2] + lf.interior()[2, 3]), rtol=1e-6)


def test_stereo_outputs(lf_path, tmp_path, capsys):
    prefix = tmp_path / "pair"
    assert main(["stereo", str(lf_path), "-o", str(prefix), "--baseline", "0.002"]) == 0
    assert "disparity x_right - x_left" in capsys.readouterr().out
    for name in ("pair_left.png", "pair_left.exr", "pair_right.png", "pair_right.exr", "pair_sbs.png",
                 "pair_anaglyph.png"):
        assert (tmp_path / name).stat().st_size > 0


def test_depth_outputs(lf_path, tmp_path):
    prefix = tmp_path / "scene"
    assert main(["depth", str(lf_path), "-o", str(prefix), "--depths", "9"]) == 0
    channels, meta = read_image_exr(tmp_path / "scene_depth.exr", PRODUCT_ATTRIBUTE)
    assert set(channels) == {"Z", "confidence"}
    assert np.median(channels["Z"]) == pytest.approx(1.0, rel=5e-3)
    assert len(meta["settings"]["depths"]) == 9
    assert (tmp_path / "scene_depth.png").read_bytes()[:8] == PNG
    assert (tmp_path / "scene_all_in_focus.exr").exists() and (tmp_path / "scene_all_in_focus.png").exists()


def test_synth_with_noise_records_everything(lf_path, tmp_path, capsys):
    out = tmp_path / "stack.exr"
    args = ["synth", str(lf_path), "-o", str(out), "--planes", "4", "--rule", "uniform", "--photons", "2000",
            "--read-noise", "3", "--seed", "11"]
    assert main(args) == 0
    assert "scaled by" in capsys.readouterr().out
    stack = read_stack(out)
    assert stack.grid == "matched" and stack.camera.n_planes == 4
    assert stack.camera.reference_distance == pytest.approx(CAMERA.reference_distance)
    assert stack.extra["noise"]["photons"] == 2000 and stack.extra["noise"]["seed"] == 11
    assert stack.extra["synth"]["rule"] == "uniform" and stack.provenance["source"] == str(lf_path)
    again = tmp_path / "again.exr"
    assert main([*args[:3], str(again), *args[4:]]) == 0
    np.testing.assert_array_equal(read_stack(again).data, stack.data)
    assert main(["synth", str(lf_path), "-o", str(tmp_path / "clean.exr")]) == 0
    clean = read_stack(tmp_path / "clean.exr")
    assert clean.camera == CAMERA and clean.extra["noise"]["model"] == "none"  # synth records that it added none


@pytest.fixture(scope="module")
def truth_path(lf_path):
    """The plane's true depth, 1 m, with a corner where the central ray meets nothing."""
    depth = np.full(CAMERA.resolution, 1.0)
    depth[:4, :5] = np.inf
    return write_depth_truth(lf_path.parent / "plane-depth.exr", DepthTruth.from_depth(depth, CAMERA, {"made": "test"}))


def test_depth_scores_against_the_truth(lf_path, truth_path, tmp_path, capsys):
    prefix = tmp_path / "scene"
    assert main(["depth", str(lf_path), "-o", str(prefix), "--depths", "17", "--truth", str(truth_path)]) == 0
    out = capsys.readouterr().out
    valid = CAMERA.resolution[0] * CAMERA.resolution[1] - 20
    assert f"disparity against {truth_path} ({valid} of {valid + 20} px): MSE x 100" in out
    text = (tmp_path / "scene_depth_scores.json").read_text()
    assert "Infinity" not in text and "NaN" not in text
    saved = json.loads(text)
    scores = saved["scores"]
    assert scores["valid_pixels"] == valid and set(scores["badpix"]) == {"0.01", "0.03", "0.07"}
    # A noise-free textured plane inside the sweep: every pixel within 0.01 px of its true disparity
    # (measured: MSE x 100 = 1e-4, no bad pixel).
    assert scores["badpix"]["0.01"] < 0.01 and scores["mse_x100"] < 0.01, scores
    assert saved["truth"] == str(truth_path) and saved["confident"]["valid_pixels"] <= valid
    # The estimate's disparity is the figure of its depth: the JSON's scores follow from the EXR's Z.
    z = read_image_exr(tmp_path / "scene_depth.exr", PRODUCT_ATTRIBUTE)[0]["Z"]
    error = np.abs(disparity_of_depth(CAMERA, z) - disparity_of_depth(CAMERA, 1.0))[np.isfinite(
        read_image_exr(truth_path, DEPTH_ATTRIBUTE)[0]["Z"])]
    assert np.mean(error > 0.07) == pytest.approx(scores["badpix"]["0.07"], abs=2 / valid)
    assert main(["depth", str(lf_path), "-o", str(tmp_path / "again"), "--depths", "17", "--truth", str(truth_path),
                 "--json", "-q"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["scores"] == scores and (tmp_path / "again_depth_scores.json").is_file()
    # A later run without --truth replaces the set: no score of the earlier run stays beside it.
    assert main(["depth", str(lf_path), "-o", str(prefix), "--depths", "17", "-q"]) == 0
    assert not (tmp_path / "scene_depth_scores.json").exists() and (tmp_path / "scene_depth.exr").is_file()


def test_scores_markdown_for_the_demo_report(lf_path, truth_path, tmp_path):
    from focalstack.cli.depth import scores_markdown

    assert main(["depth", str(lf_path), "-o", str(tmp_path / "a"), "--depths", "9", "--truth", str(truth_path),
                 "-q"]) == 0
    scores = json.loads((tmp_path / "a_depth_scores.json").read_text())["scores"]
    text = scores_markdown([("plane", tmp_path / "a_depth_scores.json")], figure="a_depth.png")
    assert "## Depth from the light field" in text and "![" in text and "(a_depth.png)" in text
    row = next(line for line in text.splitlines() if line.startswith("| plane |"))
    assert row.split(" | ")[1:4] == [str(scores["valid_pixels"]), f"{scores['mse_x100']:.4f}",
                                     f"{scores['badpix']['0.01']:.4f}"]


def _truth_variants(folder):
    """Depth truths a score must refuse: other camera, NaN pixels, a stack and a light field."""
    other = Camera.from_scene({"focal_length": 0.05, "aperture_diameter": 0.005, "pixel_pitch": 20e-6,
                               "resolution": [20, 24], "views": [5, 5], "working_range": [0.5, 3.0],
                               "planes": {"rule": "fourier", "count": 3}})
    write_depth_truth(folder / "small.exr", DepthTruth.from_depth(np.ones(other.resolution), other))
    z = np.ones(CAMERA.resolution)
    z[3, 3] = np.nan
    header = {"format": "depth", **CAMERA.to_metadata(), "provenance": {}}
    write_image_exr(folder / "nan.exr", np.stack([z, disparity_of_depth(CAMERA, np.ones_like(z))], -1),
                    DEPTH_ATTRIBUTE, header, channels=("Z", "disparity"))
    write_stack(folder / "stack.exr", synthesis.synthesize_stack(planar_lightfield(CAMERA, 1.0)))


@pytest.mark.parametrize("truth, message", [
    ("{inputs}/small.exr", "is the depth of another camera than {lf}, in resolution: (20, 24) against (40, 48)"),
    ("{inputs}/nan.exr", "{inputs}/nan.exr: channel Z contains NaN values"),
    ("{inputs}/stack.exr", "{inputs}/stack.exr: not a focalstack ground-truth depth map: the header has no 'depth' "
                           "attribute; it is a focal stack"),
    ("{lf}", "it is a light field"),
    ("{inputs}/missing.exr", "no such file"),
    ("{out}/d_depth.exr", "refusing to write {out}/d_depth.exr: it is the input"),
    ("{out}/d_depth_scores.json", "refusing to write {out}/d_depth_scores.json: it is the input"),
])
def test_a_bad_depth_truth_is_one_line_and_writes_nothing(lf_path, tmp_path, capsys, truth, message):
    inputs, out = tmp_path / "inputs", tmp_path / "out"
    inputs.mkdir()
    out.mkdir()
    _truth_variants(inputs)
    names = dict(inputs=inputs, out=out, lf=lf_path)
    truth_file = truth.format(**names)
    if truth_file.startswith(str(out)):  # an input where the output goes: a valid truth under that name
        write_depth_truth(truth_file, DepthTruth.from_depth(np.ones(CAMERA.resolution), CAMERA))
    before = sorted(out.iterdir())
    assert main(["depth", str(lf_path), "-o", str(out / "d"), "--depths", "5", "--truth", truth_file]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message.format(**names) in err, err
    assert sorted(out.iterdir()) == before


@pytest.mark.parametrize("args, message", [
    (["refocus", "{lf}", "-o", "{out}/x.png"], "exactly one of"),
    (["refocus", "{lf}", "-o", "{out}/x.png", "--depth", "1", "--image-distance", "0.06"], "exactly one of"),
    (["refocus", "{lf}", "-o", "{out}/x.png", "--depth", "0.01"], "inside the focal length"),
    (["refocus", "{out}/missing.exr", "-o", "{out}/x.png", "--depth", "1"], "no such file"),
    (["refocus", "{stack}", "-o", "{out}/x.png", "--depth", "1"], "it is a focal stack"),
    (["views", "{lf}", "-o", "{out}/v", "--at", "0.001"], "U,V in metres"),
    (["views", "{lf}", "-o", "{out}/v", "--at", "0.0019,0.0019"], "closed aperture cell"),
    (["stereo", "{lf}", "-o", "{out}/s", "--baseline", "0.01"], "does not fit the aperture"),
    (["depth", "{lf}", "-o", "{out}/d", "--window", "4"], "odd"),
    (["depth", "{lf}", "-o", "{out}/d", "--near", "2", "--far", "1"], "near < far"),
    (["synth", "{lf}", "-o", "{out}/s.exr", "--read-noise", "2"], "needs --photons"),
    (["synth", "{lf}", "-o", "{out}/s.exr", "--planes", "0.05x"], "--planes wants"),
    (["synth", "{lf}", "-o", "{out}/s.exr", "--planes", "0.052,0.053"], "reference plane"),
    (["synth", "{lf}", "-o", "{out}/s.exr", "--photons", "-5"], "'--photons'"),
])
def test_bad_input_is_one_line_and_writes_nothing(lf_path, tmp_path, capsys, args, message):
    stack_path = tmp_path / "stack.exr"
    if "{stack}" in args:
        write_stack(stack_path, synthesis.synthesize_stack(read_lightfield(lf_path)))
    out = tmp_path / "out"
    out.mkdir()
    argv = [a.format(lf=lf_path, out=out, stack=stack_path) for a in args]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err
    assert list(out.iterdir()) == []
