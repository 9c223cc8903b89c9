"""HCI 4D light-field benchmark import, on small benchmark-layout folders written here.

``write_benchmark`` shifts a texture by a disparity ``d`` pixels per camera step in the
importer's convention (camera ``k`` in row ``k // n_x``, top first, and column
``k % n_x``, left first; a near object, ``d > 0``, moving left as the column grows and
up as the row grows): it tests orientation, colour and refusals. The sign itself is
checked by ``simulate_camera_array``, which projects a plane at a known depth through
the benchmark's own camera-array geometry, independently of the importer.
"""

import json

import numpy as np
import pytest
from PIL import Image

from focalstack.cli import main
from focalstack.errors import FocalstackError
from focalstack.files import read_depth_truth, read_image_exr, read_lightfield
from focalstack.hci import read_hci, read_hci_truth, read_parameters, read_pfm
from focalstack.lightfield import products
from focalstack.lightfield.products import PRODUCT_ATTRIBUTE

PARAMETERS = """\
[intrinsics]
focal_length_mm = 100
image_resolution_x_px = {width}
image_resolution_y_px = {height}
sensor_size_mm = 35
fstop = 100

[extrinsics]
focus_distance_m = 2
center_cam_x_m = 0.0
center_cam_y_m = -2.0
center_cam_z_m = 0.5
center_cam_rx_rad = 1.5
center_cam_ry_rad = 0.0
center_cam_rz_rad = 0.0
baseline_mm = 50.0
num_cams_x = {nx}
num_cams_y = {ny}

[meta]
disp_min = -2.0
disp_max = 2.0
frustum_disp_min = -2.5
frustum_disp_max = 2.5
depth_map_scale = 10.0
scene = plane
category = test
authors = focalstack tests
"""


def texture(x, y, seed):
    rng = np.random.default_rng(seed)
    kx, ky = rng.uniform(-0.1, 0.1, (2, 8))
    phase = rng.uniform(0, 2 * np.pi, 8)
    return 0.45 + 0.3 * np.mean([np.cos(2 * np.pi * (a * x + b * y) + p) for a, b, p in zip(kx, ky, phase)], axis=0)


def write_pfm(path, image, *, little_endian=True):
    """A one-channel PFM as the benchmark writes it: rows bottom to top, scale -1 for little-endian."""
    image = np.asarray(image, dtype="<f4" if little_endian else ">f4")
    header = f"Pf\n{image.shape[1]} {image.shape[0]}\n{-1.0 if little_endian else 1.0}\n".encode()
    path.write_bytes(header + np.flipud(image).tobytes())


def write_benchmark(folder, *, disparity=1.0, cams=(3, 4), size=(28, 36), parameters=None, truth=None):
    """A benchmark-layout folder; returns the linear RGB views ``[row, column, y, x, c]``.

    ``truth``: ``True`` writes the views' own disparity as ``gt_disp_lowres.pfm``, an array writes that.
    """
    folder.mkdir(parents=True, exist_ok=True)
    ny, nx = cams
    height, width = size
    if truth is not None:
        write_pfm(folder / "gt_disp_lowres.pfm", np.full(size, disparity) if truth is True else truth)
    (folder / "parameters.cfg").write_text(parameters if parameters is not None else
                                           PARAMETERS.format(width=width, height=height, nx=nx, ny=ny))
    y, x = np.meshgrid(np.arange(height), np.arange(width), indexing="ij")
    views = np.empty((ny, nx, height, width, 3))
    for k in range(ny * nx):
        row, col = divmod(k, nx)
        # Content at x0 appears at x0 - d (col - centre): sample the texture at x + d (col - centre).
        xs, ys = x + disparity * (col - (nx - 1) / 2), y + disparity * (row - (ny - 1) / 2)
        linear = np.stack([texture(xs, ys, 1), texture(xs, ys, 2), np.full_like(xs, 0.2, dtype=float)], axis=-1)
        encoded = np.round(np.where(linear <= 0.0031308, 12.92 * linear,
                                    1.055 * linear ** (1 / 2.4) - 0.055) * 255).astype(np.uint8)
        Image.fromarray(encoded).save(folder / f"input_Cam{k:03d}.png")
        decoded = encoded / 255.0
        views[row, col] = np.where(decoded <= 0.04045, decoded / 12.92, ((decoded + 0.055) / 1.055) ** 2.4)
    return views


def test_camera_mapping(tmp_path):
    write_benchmark(tmp_path)
    params = read_parameters(tmp_path)
    cam = params.camera()
    assert cam.views == (3, 4) and cam.resolution == (28, 36) and cam.n_open == 12
    assert cam.du == pytest.approx(0.05) and cam.reference_distance == pytest.approx(0.1)
    assert cam.pixel_pitch == pytest.approx(0.035 / 36)
    assert cam.focus_distances[-1] == pytest.approx(2.0)
    # The benchmark's disparity and our shear agree: d px per camera step is -d px per view step here.
    for d in (-1.7, 0.0, 0.6, 2.0):
        shear = products.shear_of_depth(cam, params.depth(d))
        assert float(shear) * cam.du / cam.pixel_pitch == pytest.approx(-d, rel=1e-9, abs=1e-12)
    near, far = cam.working_range
    assert near == pytest.approx(float(params.depth(2.0))) and far == pytest.approx(float(params.depth(-2.0)))


def test_views_orientation_colour_and_provenance(tmp_path):
    views = write_benchmark(tmp_path)
    lf = read_hci(tmp_path)
    assert lf.data.shape == (3, 4, 28, 36, 3) and lf.margin == 0
    np.testing.assert_allclose(lf.data, views, atol=1e-6)
    assert lf.provenance["hci_parameters"]["extrinsics"]["baseline_mm"] == "50.0"
    assert "baseline_mm" in lf.provenance["hci_mapping"]["du"]


@pytest.mark.parametrize("disparity", [1.2, -0.8])
def test_depth_of_an_imported_plane(tmp_path, disparity):
    """End to end: the depth map of the imported views is the benchmark's depth of that disparity."""
    write_benchmark(tmp_path, disparity=disparity)
    lf = read_hci(tmp_path)
    params = read_parameters(tmp_path)
    result = products.depth_map(lf, depths=17)
    inner = result.depth[5:-5, 5:-5]
    truth = float(params.depth(disparity))
    assert np.median(np.abs(1 / inner - 1 / truth)) < 0.02 * abs(1 / float(params.depth(1)) - 1 / 2)


def test_cli_import_and_refusals(tmp_path, capsys):
    write_benchmark(tmp_path / "scene")
    out = tmp_path / "lf.exr"
    assert main(["import-hci", str(tmp_path / "scene"), "-o", str(out)]) == 0
    assert "du = 50.000 mm" in capsys.readouterr().out
    lf = read_lightfield(out)
    assert lf.camera.views == (3, 4) and lf.channels == 3
    assert lf.provenance["importer"] == "focalstack.hci"


def _replace(text, old, new):
    assert old in text
    return text.replace(old, new)


GOOD = PARAMETERS.format(width=36, height=28, nx=4, ny=3)


@pytest.mark.parametrize("parameters, message", [
    ("this is not an ini file\n", "malformed parameters file"),
    (_replace(GOOD, "[extrinsics]", "[outside]"), r"missing section \[extrinsics\]"),
    (_replace(GOOD, "baseline_mm = 50.0\n", ""), "missing baseline_mm"),
    (_replace(GOOD, "sensor_size_mm = 35", "sensor_size_mm = wide"), "is not a number"),
    (_replace(GOOD, "num_cams_x = 4", "num_cams_x = 4.5"), "is not an integer"),
    (_replace(GOOD, "focus_distance_m = 2", "focus_distance_m = 0"), "focused at infinity"),
    (_replace(GOOD, "baseline_mm = 50.0", "baseline_mm = -50.0"), "baseline_mm must be > 0, got -50.0"),
    (_replace(GOOD, "disp_min = -2.0", "disp_min = 3.0"), "smaller than disp_max"),
    (_replace(GOOD, "scene = plane", "scene = plane\nscene = again"), "malformed parameters file"),
])
def test_malformed_parameters_are_refused_in_one_line(tmp_path, capsys, parameters, message):
    write_benchmark(tmp_path / "scene", parameters=parameters)
    with pytest.raises(FocalstackError, match=message) as info:
        read_hci(tmp_path / "scene")
    assert "\n" not in str(info.value)
    out = tmp_path / "lf.exr"
    assert main(["import-hci", str(tmp_path / "scene"), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "error" in err and not out.exists()


def test_missing_extra_and_wrong_size_views(tmp_path):
    write_benchmark(tmp_path)
    (tmp_path / "input_Cam005.png").unlink()
    with pytest.raises(FocalstackError, match="input_Cam005.png is missing"):
        read_hci(tmp_path)
    write_benchmark(tmp_path)
    Image.new("RGB", (36, 28)).save(tmp_path / "input_Cam012.png")
    with pytest.raises(FocalstackError, match="input_Cam012.png lies beyond"):
        read_hci(tmp_path)
    (tmp_path / "input_Cam012.png").unlink()
    Image.new("RGB", (30, 28)).save(tmp_path / "input_Cam003.png")
    with pytest.raises(FocalstackError, match="30 x 28 pixels"):
        read_hci(tmp_path)
    (tmp_path / "input_Cam003.png").write_bytes(b"not a png")
    with pytest.raises(FocalstackError, match="not a readable PNG"):
        read_hci(tmp_path)
    with pytest.raises(FocalstackError, match="not a folder"):
        read_hci(tmp_path / "nowhere")


# ---------------------------------------------------------------------- the sign, against the camera array itself
def simulate_camera_array(folder, depth, *, cams=5, size=(40, 48), focal_length=0.1, sensor=0.035, baseline=0.05,
                          focus=2.0, supersample=4):
    """Views of a textured plane at ``depth`` [m] by the benchmark's camera array, by pinhole projection.

    Independent of the importer: the geometry is the benchmark's Blender set-up (Honauer et al. 2016,
    lightfield-analysis/blender-addon). Cameras are parallel pinholes in a plane, ``baseline`` apart,
    created row by row from the top-left one as seen from behind them (camera ``k`` at
    ``x = b (k % n - (n-1)/2)`` to the right, ``y = b ((n-1)/2 - k // n)`` up) and written as
    ``input_Cam{k:03d}.png``; each sensor is shifted by ``-x f / focus`` (and ``-y f / focus``) so that
    the focus plane projects to the same pixel in every view (zero disparity there); images upright,
    ``sensor`` spanning the larger image side. A world point ``(X, Y, depth)`` thus lands at sensor
    coordinate ``f (X - x) / depth + x f / focus`` (right), and each pixel is the mean of the texture
    over its footprint on the plane.
    """
    folder.mkdir(parents=True, exist_ok=True)
    height, width = size
    pitch = sensor / max(size)
    (folder / "parameters.cfg").write_text(
        _replace(_replace(PARAMETERS.format(width=width, height=height, nx=cams, ny=cams), "focal_length_mm = 100",
                          f"focal_length_mm = {focal_length * 1e3:g}"), "focus_distance_m = 2",
                 f"focus_distance_m = {focus:g}"))
    sub = (np.arange(supersample) + 0.5) / supersample
    cols = (np.arange(width)[:, None] + sub[None, :]).ravel()
    rows = (np.arange(height)[:, None] + sub[None, :]).ravel()
    rng = np.random.default_rng(4)
    waves = rng.uniform(-1, 1, (12, 2)) * 2 * np.pi / 0.08  # features of about 4 cm on the plane
    phases = rng.uniform(0, 2 * np.pi, 12)
    for k in range(cams * cams):
        x_cam = baseline * (k % cams - (cams - 1) / 2)
        y_cam = baseline * ((cams - 1) / 2 - k // cams)
        right = (cols - width / 2) * pitch  # sensor coordinates of the sub-pixel samples
        up = (height / 2 - rows) * pitch
        X = x_cam + depth * (right - x_cam * focal_length / focus) / focal_length
        Y = y_cam + depth * (up - y_cam * focal_length / focus) / focal_length
        Xg, Yg = np.meshgrid(X, Y)
        value = 0.4 + 0.25 * np.mean([np.cos(a * Xg + b * Yg + p) for (a, b), p in zip(waves, phases)], axis=0)
        value = value.reshape(height, supersample, width, supersample).mean(axis=(1, 3))
        encoded = np.where(value <= 0.0031308, 12.92 * value, 1.055 * value ** (1 / 2.4) - 0.055)
        Image.fromarray(np.round(np.repeat(encoded[..., None], 3, axis=2) * 255).astype(np.uint8)).save(
            folder / f"input_Cam{k:03d}.png")


@pytest.mark.parametrize("depth", [1.6, 2.6])
def test_a_plane_at_a_known_depth_imports_at_that_depth(tmp_path, depth):
    """Views simulated from the benchmark's camera geometry, imported and swept: the plane is found at its depth.

    Nearer (1.6 m) and farther (2.6 m) than the 2 m focus: a sign error in the import would put
    the plane at the mirror depth (2.67 m and 1.13 m) instead.
    """
    simulate_camera_array(tmp_path / "scene", depth)
    assert main(["import-hci", str(tmp_path / "scene"), "-o", str(tmp_path / "lf.exr")]) == 0
    assert main(["depth", str(tmp_path / "lf.exr"), "-o", str(tmp_path / "plane"), "--depths", "17"]) == 0
    channels, _ = read_image_exr(tmp_path / "plane_depth.exr", PRODUCT_ATTRIBUTE)
    found = np.median(channels["Z"][6:-6, 6:-6])
    assert found == pytest.approx(depth, rel=0.02)


# ---------------------------------------------------------------------- the benchmark's ground truth
def test_import_writes_the_true_depth_and_depth_scores_against_it(tmp_path, capsys):
    """The views move by d = 1.2 px per camera step; gt_disp_lowres.pfm says so; the sweep is scored on it."""
    write_benchmark(tmp_path / "scene", disparity=1.2, truth=True)
    lf_path = tmp_path / "lf.exr"
    assert main(["import-hci", str(tmp_path / "scene"), "-o", str(lf_path)]) == 0
    out = capsys.readouterr().out
    assert "ground truth gt_disp_lowres.pfm: disparity 1.200 to 1.200 px" in out and "lf-depth.exr" in out
    truth = read_depth_truth(tmp_path / "lf-depth.exr")
    params = read_parameters(tmp_path / "scene")
    np.testing.assert_allclose(truth.disparity, 1.2, rtol=1e-6)
    np.testing.assert_allclose(truth.depth, float(params.depth(1.2)), rtol=1e-6)  # the benchmark's own relation
    assert truth.camera == read_lightfield(lf_path).camera
    assert truth.provenance["importer"] == "focalstack.hci" and "gt_disp_lowres.pfm" in truth.provenance["source"]
    prefix = tmp_path / "est"
    assert main(["depth", str(lf_path), "-o", str(prefix), "--depths", "33", "--truth",
                 str(tmp_path / "lf-depth.exr"), "--json"]) == 0
    scores = json.loads(capsys.readouterr().out)["scores"]
    assert scores["valid_pixels"] == 28 * 36
    # 8-bit views of a smooth texture, 3 x 4 cameras: most pixels within 0.07 px, edges included.
    assert scores["badpix"]["0.07"] < 0.25 and scores["mse_x100"] < 1.0, scores


def test_the_ground_truth_is_read_upright_in_either_byte_order(tmp_path):
    ramp = np.linspace(-1.5, 1.5, 28)[:, None] * np.ones((1, 36))  # the top row holds -1.5
    for little in (True, False):
        write_benchmark(tmp_path, truth=ramp)
        write_pfm(tmp_path / "gt_disp_lowres.pfm", ramp, little_endian=little)
        np.testing.assert_allclose(read_pfm(tmp_path / "gt_disp_lowres.pfm"), ramp, rtol=1e-6)
        truth = read_hci_truth(tmp_path)
        np.testing.assert_allclose(truth.disparity[0], -1.5, rtol=1e-6)
        np.testing.assert_allclose(truth.depth[0], float(read_parameters(tmp_path).depth(-1.5)), rtol=1e-6)
    (tmp_path / "gt_disp_lowres.pfm").unlink()
    assert read_hci_truth(tmp_path) is None


@pytest.mark.parametrize("damage, message", [
    (lambda p: p.write_bytes(p.read_bytes()[:-10]), "need 4032 bytes of data, the file has 4022"),
    (lambda p: p.write_bytes(b"PF\n36 28\n-1.0\n" + bytes(3 * 4032)), "a colour PFM"),
    (lambda p: p.write_bytes(b"P6\n36 28\n255\n" + bytes(3024)), "not a PFM image"),
    (lambda p: write_pfm(p, np.zeros((20, 36))), "36 x 20 pixels, but the views are 36 x 28"),
    (lambda p: write_pfm(p, np.where(np.eye(28, 36) > 0, np.nan, 0.0)), "NaN or infinite"),
])
def test_a_bad_ground_truth_is_refused_in_one_line_and_nothing_written(tmp_path, capsys, damage, message):
    write_benchmark(tmp_path / "scene", truth=True)
    damage(tmp_path / "scene" / "gt_disp_lowres.pfm")
    out = tmp_path / "out"
    assert main(["import-hci", str(tmp_path / "scene"), "-o", str(out / "lf.exr")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err and "gt_disp_lowres.pfm" in err, err
    assert not out.exists()
