"""EXR files of DESIGN.md section 7: round trips, metadata, and refusal of bad files."""

import json

import numpy as np
import OpenEXR
import pytest

from focalstack.camera import Camera, Plane
from focalstack.errors import FocalstackError
from focalstack.files import (
    FocalStack,
    LightField,
    read_lightfield,
    read_stack,
    write_lightfield,
    write_png,
    write_stack,
)
from focalstack.output import atomic_path
from focalstack.provenance import provenance


@pytest.fixture
def camera():
    return Camera(0.05, 0.006, 10e-6, (12, 16), (Plane.graphene(0.053), Plane.graphene(0.056, 2),
                                                  Plane.opaque(0.058)), views=(5, 5), working_range=(0.3, 3.0))


def random_stack(camera, colours=None, seed=0):
    rng = np.random.default_rng(seed)
    shape = (camera.n_planes, *camera.resolution) + ((colours,) if colours else ())
    return FocalStack(rng.random(shape, dtype=np.float32), camera, "physical", provenance(scene="test", seed=seed))


def random_lightfield(camera, colours=None, margin=2, seed=0):
    rng = np.random.default_rng(seed)
    ny, nx = camera.resolution
    shape = (*camera.views, ny + 2 * margin, nx + 2 * margin) + ((colours,) if colours else ())
    data = rng.random(shape, dtype=np.float32)
    data[~camera.open_cells] = 0
    return LightField(data, camera, margin, provenance(scene="test"))


@pytest.mark.parametrize("colours", [None, 3])
def test_stack_round_trip(tmp_path, camera, colours):
    stack = random_stack(camera, colours)
    stack.extra["noise"] = {"photons": 100.0}
    path = write_stack(tmp_path / "stack.exr", stack)
    back = read_stack(path)
    np.testing.assert_array_equal(back.data, stack.data)
    assert back.camera == camera and back.grid == "physical"
    assert back.provenance["scene"] == "test" and back.extra == {"noise": {"photons": 100.0}}
    with OpenEXR.File(str(path), separate_channels=True) as exr:
        names = set(exr.channels())
        meta = json.loads(exr.header()["focalstack"])
    suffixes = ["Y"] if colours is None else ["R", "G", "B"]
    assert names == {f"plane{i:02d}.{c}" for i in range(3) for c in suffixes}
    for key in ("focal_length", "aperture_diameter", "pixel_pitch", "resolution"):
        assert key in meta["camera"]
    assert {"distance", "absorption", "transmission", "weight"} <= set(meta["planes"][0])
    assert meta["reference_distance"] == 0.058 and meta["grid"] == "physical"
    assert meta["planes"][1]["weight"] == pytest.approx(camera.weights[1])


@pytest.mark.parametrize("colours", [None, 3])
def test_lightfield_round_trip(tmp_path, camera, colours):
    lf = random_lightfield(camera, colours)
    back = read_lightfield(write_lightfield(tmp_path / "lf.exr", lf))
    np.testing.assert_array_equal(back.data, lf.data)
    assert back.margin == 2 and back.camera == camera
    assert back.interior().shape[2:4] == camera.resolution
    with OpenEXR.File(str(tmp_path / "lf.exr"), separate_channels=True) as exr:
        meta = json.loads(exr.header()["lightfield"])
        n_channels = len(exr.channels())
    assert n_channels == camera.n_open * (1 if colours is None else 3)  # closed cells are not stored
    assert meta["views"] == [5, 5] and meta["du"] == camera.du and meta["margin"] == 2
    assert sorted(map(tuple, meta["open_cells"])) == sorted(map(tuple, np.argwhere(camera.open_cells).tolist()))
    assert "provenance" in meta


def test_the_aperture_a_stack_states(tmp_path, camera):
    stack = random_stack(camera)
    assert stack.aperture == "cells"                                   # nothing stated: the synthesised model
    rendered = FocalStack(stack.data, camera, "physical", {}, {"render": {"aperture": "disc", "cos4": False}})
    assert rendered.aperture == "disc"
    declared = FocalStack(stack.data, camera, "physical", {}, {"aperture": "disc", "render": {"aperture": "cells"}})
    assert declared.aperture == "disc"                                 # a declaration outranks the render record
    write_stack(tmp_path / "s.exr", declared)
    assert read_stack(tmp_path / "s.exr").aperture == "disc"          # and survives the file
    with pytest.raises(FocalstackError, match="states aperture 'square'"):
        FocalStack(stack.data, camera, "physical", {}, {"aperture": "square"}).aperture


def test_truncated_file_refused(tmp_path, camera):
    path = write_stack(tmp_path / "stack.exr", random_stack(camera))
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(FocalstackError, match="not a readable OpenEXR file"):
        read_stack(path)


def test_not_an_exr_refused(tmp_path):
    path = tmp_path / "x.exr"
    path.write_text("hello")
    with pytest.raises(FocalstackError, match="not a readable OpenEXR"):
        read_stack(path)


def test_missing_file_refused(tmp_path):
    with pytest.raises(FocalstackError, match="no such file"):
        read_lightfield(tmp_path / "nope.exr")


def test_foreign_exr_refused(tmp_path):
    path = tmp_path / "foreign.exr"
    with OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION}, {"R": np.zeros((4, 4), np.float32)}) as exr:
        exr.write(str(path))
    with pytest.raises(FocalstackError, match="no 'focalstack' attribute"):
        read_stack(path)


def test_stack_read_as_lightfield_says_what_it_is(tmp_path, camera):
    path = write_stack(tmp_path / "stack.exr", random_stack(camera))
    with pytest.raises(FocalstackError, match="it is a focal stack"):
        read_lightfield(path)


def rewrite(path, attribute, edit, channels_edit=None):
    """Rewrite an EXR with edited metadata and/or channels (simulating foreign writers)."""
    with OpenEXR.File(str(path), separate_channels=True) as exr:
        meta = json.loads(exr.header()[attribute])
        channels = {k: np.array(v.pixels) for k, v in exr.channels().items()}
    edit(meta)
    if channels_edit:
        channels_edit(channels)
    with OpenEXR.File({attribute: json.dumps(meta)}, channels) as exr:
        exr.write(str(path))


@pytest.mark.parametrize("edit, message", [
    (lambda m: m.pop("camera"), "missing key 'camera'"),
    (lambda m: m.pop("grid"), "'grid' must be one of"),
    (lambda m: [p.pop("weight") for p in m["planes"]] and m["planes"].pop(0), "unexpected channel .plane02.Y."),
    (lambda m: m["planes"][0].update(weight=0.5), "inconsistent metadata"),
    (lambda m: m["planes"][1].update(transmission=1.5), r"planes\[1\]\.transmission must be <= 1, got 1\.5"),
    (lambda m: m["camera"].update(resolution=[12, 15]), "metadata says"),
    (lambda m: m["camera"].update(lens="zeiss"), "unknown key 'lens'"),
])
def test_bad_stack_metadata_refused(tmp_path, camera, edit, message):
    path = write_stack(tmp_path / "stack.exr", random_stack(camera))
    rewrite(path, "focalstack", edit)
    with pytest.raises(FocalstackError, match=message):
        read_stack(path)


@pytest.mark.parametrize("edit, message", [
    (lambda m: m.pop("margin"), "missing 'margin'"),
    (lambda m: m.update(du=m["du"] * 2), "'du'"),
    (lambda m: m.update(views=[3, 3]), "'views'"),
    (lambda m: m.update(open_cells=m["open_cells"][:-1]), "open_cells"),
    (lambda m: m.update(margin=3), "metadata says"),
])
def test_bad_lightfield_metadata_refused(tmp_path, camera, edit, message):
    path = write_lightfield(tmp_path / "lf.exr", random_lightfield(camera))
    rewrite(path, "lightfield", edit)
    with pytest.raises(FocalstackError, match=message):
        read_lightfield(path)


def test_nan_refused(tmp_path, camera):
    path = write_stack(tmp_path / "stack.exr", random_stack(camera))

    def poison(channels):
        channels["plane01.Y"][3, 4] = np.nan

    rewrite(path, "focalstack", lambda m: None, poison)
    with pytest.raises(FocalstackError, match="plane01 contains NaN"):
        read_stack(path)


def test_invalid_json_refused(tmp_path):
    path = tmp_path / "bad.exr"
    with OpenEXR.File({"lightfield": "{not json"}, {"v00u00.Y": np.zeros((2, 2), np.float32)}) as exr:
        exr.write(str(path))
    with pytest.raises(FocalstackError, match="not valid JSON"):
        read_lightfield(path)


def test_wrong_shape_refused(camera):
    with pytest.raises(FocalstackError, match="shape"):
        FocalStack(np.zeros((2, 12, 16), np.float32), camera)
    with pytest.raises(FocalstackError, match="shape"):
        LightField(np.zeros((5, 5, 12, 16), np.float32), camera, margin=1)


def test_atomic_write_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "out.exr"
    target.write_bytes(b"previous result")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_bytes(b"half")
            raise RuntimeError("interrupted")
    assert target.read_bytes() == b"previous result"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.exr"]


def test_png_preview(tmp_path):
    from PIL import Image

    img = np.linspace(0, 1, 64).reshape(8, 8)
    path = write_png(tmp_path / "a.png", img, white=1.0)
    pixels = np.asarray(Image.open(path))
    assert pixels.shape == (8, 8) and pixels[0, 0] == 0 and pixels[-1, -1] == 255
    # sRGB encoding: linear 0.5 encodes to about 188 of 255
    mid = write_png(tmp_path / "b.png", np.full((2, 2), 0.5), white=1.0)
    assert abs(int(np.asarray(Image.open(mid))[0, 0]) - 188) <= 1
