"""Ground-truth depth files: the disparity relation against the thin lens by hand, round trips, refusals."""

import numpy as np
import pytest

from focalstack.camera import Camera, Plane
from focalstack.errors import FocalstackError
from focalstack.files import (
    DEPTH_ATTRIBUTE,
    DepthTruth,
    FocalStack,
    depth_of_disparity,
    disparity_of_depth,
    read_depth_truth,
    read_image_exr,
    write_depth_truth,
    write_image_exr,
    write_stack,
)
from focalstack.provenance import provenance


@pytest.fixture
def camera():
    return Camera(0.05, 0.006, 10e-6, (12, 16), (Plane.graphene(0.053), Plane.opaque(0.058)), views=(5, 5),
                  working_range=(0.3, 3.0))


def test_disparity_of_depth_by_hand(camera):
    """d = -(F_ref/F - 1) du/dx with 1/F = 1/f - 1/z, worked out here without the library's helpers."""
    f, F_ref, du, dx = 0.05, 0.058, camera.du, 10e-6
    for z in (0.4, 0.725, 2.0):
        F = 1 / (1 / f - 1 / z)
        expected = -(F_ref / F - 1) * du / dx
        assert float(disparity_of_depth(camera, z)) == pytest.approx(expected, rel=1e-12)
        assert float(depth_of_disparity(camera, expected)) == pytest.approx(z, rel=1e-12)
    z_ref = 1 / (1 / f - 1 / F_ref)  # the reference plane's focus: no disparity; nearer: positive
    assert float(disparity_of_depth(camera, z_ref)) == pytest.approx(0, abs=1e-9)
    assert disparity_of_depth(camera, 0.33) > 0 > disparity_of_depth(camera, 2.0)  # z_ref = 362.5 mm
    at_infinity = -(F_ref / f - 1) * du / dx
    assert float(disparity_of_depth(camera, np.inf)) == pytest.approx(at_infinity)
    assert depth_of_disparity(camera, at_infinity - 1.0) == np.inf  # beyond infinity
    with pytest.raises(FocalstackError, match="beyond the focal length"):
        disparity_of_depth(camera, 0.04)


def _truth(camera):
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.4, 2.5, camera.resolution)
    depth[:3, :4] = np.inf
    return DepthTruth.from_depth(depth, camera, provenance(scene="test"))


def test_round_trip_keeps_infinity_camera_and_provenance(camera, tmp_path):
    truth = _truth(camera)
    write_depth_truth(tmp_path / "depth.exr", truth)
    back = read_depth_truth(tmp_path / "depth.exr")
    assert back.camera == camera and back.provenance["scene"] == "test"
    assert np.array_equal(np.isinf(back.depth), np.isinf(truth.depth)) and back.valid.sum() == truth.depth.size - 12
    np.testing.assert_allclose(back.depth[back.valid], truth.depth[truth.valid], rtol=1e-7)
    np.testing.assert_allclose(back.disparity, truth.disparity, rtol=1e-6, atol=1e-6)
    meaning = read_image_exr(tmp_path / "depth.exr", DEPTH_ATTRIBUTE)[1]["channels_meaning"]
    assert "+inf where the ray meets nothing" in meaning["Z"] and "HCI disparity" in meaning["disparity"]


def test_a_truth_needs_its_camera_shape_and_no_nan(camera):
    with pytest.raises(FocalstackError, match="shape"):
        DepthTruth.from_depth(np.ones((3, 3)), camera)
    depth = np.full(camera.resolution, 1.0)
    depth[2, 2] = np.nan
    with pytest.raises(FocalstackError, match="NaN"):
        DepthTruth(depth, np.zeros(camera.resolution), camera)
    with pytest.raises(FocalstackError, match="not that of its Z"):
        DepthTruth(np.full(camera.resolution, 1.0), np.zeros(camera.resolution), camera)


def _raw_depth_file(path, camera, z, disparity, **meta):
    """A file with the depth header of our writer but pixels chosen by the test."""
    header = {"format": "depth", "version": 1, **camera.to_metadata(), "provenance": {}, **meta}
    write_image_exr(path, np.stack([z, disparity], axis=-1), DEPTH_ATTRIBUTE, header, channels=("Z", "disparity"))
    return path


def test_bad_files_are_refused_in_one_line(camera, tmp_path):
    good = write_depth_truth(tmp_path / "good.exr", _truth(camera))
    ones = np.ones(camera.resolution)
    cases = []
    truncated = tmp_path / "truncated.exr"
    truncated.write_bytes(good.read_bytes()[:300])
    cases.append((truncated, "not a readable OpenEXR"))
    foreign = tmp_path / "foreign.exr"
    foreign.write_bytes(b"P6\n2 2\n255\n" + bytes(12))
    cases.append((foreign, "not a readable OpenEXR"))
    stack = write_stack(tmp_path / "stack.exr", FocalStack(np.ones((2, *camera.resolution), np.float32), camera))
    cases.append((stack, "it is a focal stack"))
    nan = ones.copy()
    nan[1, 1] = np.nan
    cases.append((_raw_depth_file(tmp_path / "nan.exr", camera, nan, disparity_of_depth(camera, ones)), "NaN"))
    inside = ones * 0.01
    cases.append((_raw_depth_file(tmp_path / "inside.exr", camera, inside, ones), "beyond the focal length"))
    cases.append((_raw_depth_file(tmp_path / "mismatch.exr", camera, ones, ones * 0.0), "not that of its Z"))
    other = Camera(0.05, 0.006, 10e-6, (8, 8), camera.planes, views=(5, 5))
    cases.append((_raw_depth_file(tmp_path / "size.exr", other, ones, disparity_of_depth(camera, ones)),
                  "channel Z is 16 x 12 pixels, the metadata says 8 x 8"))
    cases.append((_raw_depth_file(tmp_path / "newer.exr", camera, ones, disparity_of_depth(camera, ones), version=9),
                  "format version 9"))
    write_image_exr(tmp_path / "one.exr", ones, DEPTH_ATTRIBUTE, {"format": "depth", **camera.to_metadata()})
    cases.append((tmp_path / "one.exr", "has the channels Z, disparity"))
    for path, message in cases:
        with pytest.raises(FocalstackError, match=message) as info:
            read_depth_truth(path)
        assert "\n" not in str(info.value) and str(path) in str(info.value), str(info.value)
