"""Bad input to every NumPy-side command: one line ``focalstack: error: ...``, exit 2, no output file.

Each case is a failure a user meets (damaged or foreign files, outputs that cannot be
written, absurd sizes); the fixtures are tiny so the whole module runs in seconds.
"""

from __future__ import annotations

import os
import stat

import numpy as np
import OpenEXR
import pytest

from focalstack.camera import Camera, Plane
from focalstack.cli import main
from focalstack.errors import FocalstackError
from focalstack.files import MAX_CHANNELS, LightField, read_lightfield, write_image_exr, write_lightfield, write_stack
from focalstack.lightfield.synthesis import synthesize_stack
from focalstack.ranging.model import RangingSetup
from focalstack.recon.operators import FocalStackOperator

CAMERA = Camera.from_scene({"focal_length": 0.05, "aperture_diameter": 0.004, "pixel_pitch": 20e-6,
                            "resolution": [12, 14], "views": 3, "working_range": [0.5, 3.0],
                            "planes": {"rule": "fourier", "count": 3}})


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A light field, its stack, a truncated copy of each and a plain EXR without our metadata."""
    d = tmp_path_factory.mktemp("inputs")
    rng = np.random.default_rng(0)
    lf = LightField(rng.uniform(0.5, 1.5, (*CAMERA.views, 16, 18)) * CAMERA.open_cells[..., None, None], CAMERA, 2)
    write_lightfield(d / "lf.exr", lf)
    write_stack(d / "stack.exr", synthesize_stack(lf))
    for name in ("lf", "stack"):
        raw = (d / f"{name}.exr").read_bytes()
        (d / f"{name}_truncated.exr").write_bytes(raw[:len(raw) // 2])
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, {"Y": np.ones((4, 4), np.float32)}) as exr:
        exr.write(str(d / "foreign.exr"))
    (d / "a_file").write_text("not a folder")
    return d


def run(args, capfd):
    """Exit status and the captured (stdout, stderr), read at the file-descriptor level."""
    status = main([str(a) for a in args])
    return (status, *capfd.readouterr())


def assert_one_line_error(status, out, err, *needles):
    lines = err.strip().splitlines()
    assert status == 2 and len(lines) == 1 and lines[0].startswith("focalstack: error: "), (status, out, err)
    assert "Warning" not in out and "Traceback" not in err
    for needle in needles:
        assert needle in lines[0], lines[0]


def no_files_under(folder):
    return [p for p in folder.rglob("*") if p.is_file()]


@pytest.mark.parametrize("command", [["refocus", "{lf}", "-o", "{out}/r.png", "--depth", "1"],
                                     ["synth", "{lf}", "-o", "{out}/s.exr"],
                                     ["score", "{lf}", "--truth", "{lf}"],
                                     ["recon", "{stack}", "-o", "{out}/l.exr"]])
def test_truncated_exr_is_one_line_naming_the_damage(files, tmp_path, capfd, command):
    """OpenEXR prints its own diagnosis on fds 1 and 2; it must end up inside the one line."""
    lf, stack = files / "lf_truncated.exr", files / "stack_truncated.exr"
    args = [a.format(lf=lf, stack=stack, out=tmp_path) for a in command]
    status, out, err = run(args, capfd)
    assert_one_line_error(status, out, err, "truncated or corrupt")
    assert not no_files_under(tmp_path)


def test_foreign_and_swapped_files_are_named(files, tmp_path, capfd):
    assert_one_line_error(*run(["views", files / "foreign.exr", "-o", tmp_path / "v"], capfd), "no 'lightfield'")
    assert_one_line_error(*run(["depth", files / "stack.exr", "-o", tmp_path / "d"], capfd), "it is a focal stack")
    assert_one_line_error(*run(["recon", files / "lf.exr", "-o", tmp_path / "l.exr"], capfd), "it is a light field")
    assert not no_files_under(tmp_path)


@pytest.mark.parametrize("command", [["refocus", "{lf}", "--depth", "1", "-o", "{bad}/r.png"],
                                     ["views", "{lf}", "-o", "{bad}/views"],
                                     ["stereo", "{lf}", "--baseline", "0.001", "-o", "{bad}/pair"],
                                     ["depth", "{lf}", "--depths", "3", "-o", "{bad}/d"],
                                     ["synth", "{lf}", "-o", "{bad}/s.exr"],
                                     ["recon", "{stack}", "-o", "{bad}/l.exr"],
                                     ["design", "--near", "0.3", "--far", "3", "--focal-length", "0.05",
                                      "--planes", "3", "--plot", "{bad}/p.png"],
                                     ["study", "planes", "--quick", "--scheduler", "sync", "--out", "{bad}"]])
def test_output_under_a_file_fails_before_any_work(files, capfd, command):
    """The message names the file in the way; no progress bar or temporary name leaks out."""
    args = [a.format(lf=files / "lf.exr", stack=files / "stack.exr", bad=files / "a_file" / "sub") for a in command]
    status, out, err = run(args, capfd)
    assert_one_line_error(status, out, err, "a_file is a file, not a folder")
    assert ".tmp" not in err and "%|" not in err


def test_study_refuses_workers_before_creating_folders(tmp_path, capfd):
    assert_one_line_error(*run(["study", "planes", "--workers", "0", "--out", tmp_path / "st"], capfd), "--workers")
    assert_one_line_error(*run(["study", "planes", "--resolution", "0", "--out", tmp_path / "st"], capfd),
                          "--resolution")
    assert not (tmp_path / "st").exists()


def test_outputs_are_readable_by_others(files, tmp_path):
    """Atomic writes must not keep the temporary file's private 0o600 mode."""
    old = os.umask(0o022)
    try:
        write_lightfield(tmp_path / "lf.exr", read_lightfield(files / "lf.exr"))
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "lf.exr").stat().st_mode) == 0o644


def test_too_many_channels_for_one_exr(tmp_path):
    """OpenEXR counts channels in 16 bits: refuse before the library fails half-way."""
    names = tuple(f"c{k:05d}" for k in range(MAX_CHANNELS + 1))
    with pytest.raises(FocalstackError, match=f"{MAX_CHANNELS + 1} channels, but an OpenEXR file holds at most"):
        write_image_exr(tmp_path / "many.exr", np.zeros((1, 1, len(names))), "product", {}, channels=names)
    assert not no_files_under(tmp_path)


def test_operator_refuses_a_light_field_larger_than_memory():
    with pytest.raises(FocalstackError, match="a light field of 3 x 3 views of .* px needs about .* of memory available"):
        FocalStackOperator(CAMERA, margin=10**6)
    with pytest.raises(FocalstackError, match="fewer views"):
        FocalStackOperator(CAMERA.with_grid(views=3000))


def test_non_numeric_plane_values_are_named():
    """Plane values are checked by the camera (or ranging set-up), which names the plane."""
    with pytest.raises(FocalstackError, match=r"planes\[0\]\.distance must be a finite number, got 'a'"):
        Camera(0.05, 0.004, 20e-6, 8, (Plane.graphene("a"), Plane.opaque(0.0525)))
    with pytest.raises(FocalstackError, match=r"planes\[0\]\.transmission must be <= 1, got 1\.5"):
        Camera(0.05, 0.004, 20e-6, 8, (Plane.graphene(0.0515, transmission=1.5), Plane.opaque(0.0525)))
    camera = Camera(0.05, 0.004, 20e-6, 8, (Plane(0.0515, 0.5, 0.5), Plane.opaque(0.0525)))
    assert all(isinstance(p.distance, float) for p in camera.planes)
    with pytest.raises(FocalstackError, match=r"detectors\[0\]\.transmission must be a finite number, got 'a'"):
        RangingSetup(0.05, 0.01, (Plane.graphene(0.06, transmission="a"), Plane.opaque(0.061)), (1e-3, 1e-3),
                     1e-4, 633e-9, 1e-3, 1e-3)
    with pytest.raises(FocalstackError, match=r"detectors\[1\]\.pixel_pitch must be a finite number, got 'x'"):
        RangingSetup(0.05, 0.01, (Plane.graphene(0.06), Plane.opaque(0.061)), (1e-3, "x"), 1e-4, 633e-9, 1e-3, 1e-3)


def test_recon_into_an_unwritable_folder_fails_before_the_solve(files, capfd):
    """/proc is listed as writable to root (os.access) but takes no files: the probe says so at once."""
    status, out, err = run(["recon", files / "stack.exr", "-o", "/proc/focalstack_test.exr"], capfd)
    assert_one_line_error(status, out, err, "/proc is not writable")
    assert "%|" not in err
