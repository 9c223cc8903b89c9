"""Import of light fields and stacks made by the original study's MATLAB code (``focalstack.matlab``).

The reference here is an independent NumPy implementation of *their* forward model, written
from a reading of their ``GfocalStack.m`` (``compute_g`` and ``forward_project``): arrays x
first (``lf[x, y, u, v]``, ``fs[x, y, i]``), their shear ``b = 1 - F_ref/F_i``, their
unnormalised kernel (area ``dx du`` per axis) summed over the open cells, their ``du`` as
given, the kernel sampled on the image grid and applied by MATLAB's ``conv2(..., 'same')``
with the kernel of the mirrored cell. Light fields in their convention come from their
continuous model (``cmpContLF.m``: the object seen at ``-(d/D) x + (1 - d/f + d/D) u``,
point-sampled as ``cmpDiscLF.m`` does) or from their benchmark importer (``importLF.m``:
each upright view rotated by 180 degrees, then transposed).

The camera is their sideboard camera (``calculate.m`` lines 8-15: f = 50 mm, apeSize = 160 mm,
9 x 9 cells of du = 20 mm, dx = 0.04 mm, refDis focused at 2.2 m, 5 planes by their even
Fourier-slice rule over 1971.58-2555.45 mm) at 65 instead of 511 pixels.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.io
from scipy.optimize import brentq
from scipy.signal import convolve2d

from focalstack.camera import GRAPHENE_ABSORPTION, check_same_camera
from focalstack.cli import main
from focalstack.errors import FocalstackError
from focalstack.files import read_lightfield, read_stack
from focalstack.matlab import MatlabCamera, camera_arguments, read_matlab
from focalstack.placement import place_planes
from focalstack.recon.operators import FocalStackOperator

F = 50.0                        # focalLen [mm]
WORK_RANGE = (1971.58, 2555.45)  # calculate.m line 9: [19.7158 25.5545]*100 [mm]
REF_FOCUS = 2200.0              # calculate.m line 14: refDis = 1/(1/f - 1/2200)


def their_fourier_slice_planes(f, work_range, n):
    """Their 'even Fourier slice' distances (setFocalStackDis.m), solved here with brentq [mm]."""
    far, near = max(work_range), min(work_range)
    f_far, f_near = 1 / (1 / f - 1 / far), 1 / (1 / f - 1 / near)

    def angle_far(b):
        return math.atan(1 / (b / f - b / far - 1))

    def angle_near(b):
        return math.pi + math.atan(1 / (b / f - b / near - 1))

    beta = brentq(lambda b: (angle_near(b) - angle_far(b)) / (2 * n) - (angle_near(b) - math.pi / 2),
                  f_far * (1 + 1e-12), f_near * (1 - 1e-12), xtol=1e-14, rtol=1e-15)
    step = (angle_near(beta) - angle_far(beta)) / n
    theta = angle_far(beta) + step / 2 + np.arange(n) * step
    with np.errstate(divide="ignore"):
        out = beta * np.tan(theta) / (1 + np.tan(theta))
    out[-1] = beta  # theta_N = pi/2: tan is infinite there
    return out


PLANES = their_fourier_slice_planes(F, WORK_RANGE, 5)


def sideboard(n=65, **changes):
    """Their sideboard camera's Camera(...) arguments at n pixels (mm)."""
    table = {"nx": n, "ny": n, "dx": 0.04, "dy": 0.04, "nu": 9, "nv": 9, "du": 20.0, "dv": 20.0,
             "focalLen": F, "apeSize": 160.0, "focalStackDis": PLANES.tolist(),
             "refDis": 1 / (1 / F - 1 / REF_FOCUS), "workRange": list(WORK_RANGE)}
    table.update(changes)
    return {k: v for k, v in table.items() if v is not None}


# ---------------------------------------------------------------------- their model, in NumPy
def their_axis(n, pitch):
    """Camera.m createAxes: pitch * (-(n-1)/2 : (n-1)/2)."""
    return pitch * (np.arange(n) - (n - 1) / 2)


def their_reference(cam):
    """refDis, by default max(focalStackDis) (Camera.m lines 15-16)."""
    return cam["refDis"] if "refDis" in cam else max(cam["focalStackDis"])


def their_open_cells(cam):
    """apeMask(iu, iv): cell centre inside the aperture disc."""
    u, v = their_axis(cam["nu"], cam["du"]), their_axis(cam["nv"], cam["dv"])
    return u[:, None] ** 2 + v[None, :] ** 2 <= (cam["apeSize"] / 2) ** 2


def ramp_integral(x, u, pitch, b):
    """Integral over u' in [0, u] of the overlap length of the pixel box [-pitch/2, pitch/2] with the
    basis box of width ``pitch`` centred at ``x - b u'`` (b != 0)."""
    t = u - x / b
    saturation = pitch / abs(b)  # beyond it the boxes no longer overlap: the integral stays at its full area
    inside = pitch * np.abs(t) - abs(b) * t**2 / 2
    return np.sign(t) * np.where(np.abs(t) <= saturation, inside, pitch * saturation / 2)


def their_kernel_1d(n, pitch, n_cells, cell_pitch, b):
    """Their kernel along one axis: st[ix, iu] = integral over cell iu of the overlap, on the image grid."""
    x = their_axis(n, pitch)[:, None]
    u = their_axis(n_cells, cell_pitch)[None, :]
    if b == 0:
        overlap = np.clip(pitch - np.abs(x), 0, None)
        return overlap * cell_pitch + 0 * u
    return ramp_integral(x, u + cell_pitch / 2, pitch, b) - ramp_integral(x, u - cell_pitch / 2, pitch, b)


def conv_same_matrix(kernel, n):
    """MATLAB conv(a, kernel, 'same') as a matrix: out[i] = sum_k a[k] kernel[i - k + len(kernel) // 2]."""
    i, k = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    idx = i - k + len(kernel) // 2
    inside = (idx >= 0) & (idx < len(kernel))
    return np.where(inside, kernel[np.clip(idx, 0, len(kernel) - 1)], 0.0)


def their_forward(lf, cam):
    """fs(x, y, i) = sum over open (iu, iv) of conv2(lf(:, :, iu, iv), g(:, :, nu+1-iu, nv+1-iv, i), 'same').

    g = st_h(x, u) st_v(y, v) is separable, so conv2 with it is one 'same' convolution per axis.
    """
    nx, ny, nu, nv = lf.shape
    ref = their_reference(cam)
    is_open = their_open_cells(cam)
    fs = np.zeros((nx, ny, len(cam["focalStackDis"])))
    for i, plane in enumerate(cam["focalStackDis"]):
        z = 1 / (1 / cam["focalLen"] - 1 / plane)
        lens = 1 / (1 / z + 1 / ref)
        b = ref / lens - ref / cam["focalLen"]   # = 1 - F_ref/F_i, in their order of operations (0 on F_ref)
        gx = their_kernel_1d(nx, cam["dx"], nu, cam["du"], b)
        gy = their_kernel_1d(ny, cam["dy"], nv, cam["dv"], b)
        for iu in range(nu):
            for iv in range(nv):
                if is_open[iu, iv]:
                    mx = conv_same_matrix(gx[:, nu - 1 - iu], nx)
                    my = conv_same_matrix(gy[:, nv - 1 - iv], ny)
                    fs[:, :, i] += mx @ lf[:, :, iu, iv] @ my.T
    return fs


def their_continuous_lightfield(cam, objects):
    """cmpContLF + cmpDiscLF: objects (function of object x, y; (offset x, offset y, depth)) point-sampled
    at the grid centres; nearer objects hide farther ones."""
    x, y = their_axis(cam["nx"], cam["dx"]), their_axis(cam["ny"], cam["dy"])
    u, v = their_axis(cam["nu"], cam["du"]), their_axis(cam["nv"], cam["dv"])
    X, Y, U, V = np.meshgrid(x, y, u, v, indexing="ij")
    ref, f = their_reference(cam), cam["focalLen"]
    lf = np.zeros(X.shape)
    seen = np.zeros(X.shape, dtype=bool)
    for texture, (ox, oy, d) in sorted(objects, key=lambda o: o[1][2]):
        along_x, along_u = -d / ref, 1 - d / f + d / ref
        value = texture(along_x * X + along_u * U - ox, along_x * Y + along_u * V - oy)
        show = ~seen & (value != 0)
        lf[show] = value[show]
        seen |= show
    return lf


def ring_disk(radius, period):
    """A disk of rings, finer on one half (their Disk of calculate.m lines 34-35, scaled)."""
    def texture(x, y):
        r = np.hypot(x, y)
        rings = np.where(x > -y, np.cos(np.pi * r / period) > 0, np.cos(2 / 3 * np.pi * r / period) > 0)
        return (1.0 + rings) * (r < radius)
    return texture


def two_ring_disks(cam):
    """Ring disks in front of (2.0 m) and behind (2.45 m) the reference focus, over a dim background."""
    return their_continuous_lightfield(cam, [(ring_disk(30, 4), (-8, -8, 2000)), (ring_disk(35, 5), (10, 12, 2450)),
                                             (lambda x, y: 0.2 + 0 * x, (0, 0, 1e5))])


def write_mat(path, **arrays):
    scipy.io.savemat(str(path), arrays)
    return path


def toml_value(value):
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, (list, tuple, np.ndarray)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    return repr(int(value)) if isinstance(value, (int, np.integer)) else repr(float(value))


def camera_toml(path, table):
    lines = []
    for key, value in table.items():
        if isinstance(value, dict):
            continue
        lines.append(f"{key} = {toml_value(value)}")
    for key, value in table.items():
        if isinstance(value, dict):
            lines.append(f"[{key}]")
            lines += [f"{k} = {toml_value(v)}" for k, v in value.items()]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def disks():
    """Their sideboard camera, the two ring disks in their convention and their stack of them."""
    cam = sideboard()
    lf = two_ring_disks(cam)
    return cam, lf, their_forward(lf, cam)


def relative_error(a, b):
    return float(np.abs(a - b).max() / np.abs(b).max())


# ---------------------------------------------------------------------- the reference is theirs
def test_their_planes_are_our_fourier_slice_rule():
    ours = place_planes(F * 1e-3, WORK_RANGE[0] * 1e-3, WORK_RANGE[1] * 1e-3, 5).distances * 1e3
    np.testing.assert_allclose(PLANES, ours, rtol=1e-10)


def test_the_separable_reference_is_their_2d_conv2_same():
    """forward_project literally: conv2(lf(:, :, iu, iv), g(:, :, nu+1-iu, nv+1-iv, i), 'same') with the 2D
    kernel g = st_h .* st_v, summed over the open cells, equals the separable reference above."""
    cam = sideboard(n=21, focalStackDis=[PLANES[0], PLANES[-1]])
    lf = np.random.default_rng(1).random((21, 21, 9, 9))
    is_open = their_open_cells(cam)
    for i, plane in enumerate(cam["focalStackDis"]):
        b = 1 - cam["refDis"] / plane
        g = np.einsum("xu,yv->xyuv", their_kernel_1d(21, 0.04, 9, 20.0, b), their_kernel_1d(21, 0.04, 9, 20.0, b))
        literal = sum(convolve2d(lf[:, :, iu, iv], g[:, :, 8 - iu, 8 - iv], mode="same")
                      for iu in range(9) for iv in range(9) if is_open[iu, iv])
        np.testing.assert_allclose(their_forward(lf, cam)[:, :, i], literal, rtol=1e-12)
    # Their kernel integrates to dx du per cell: a uniform light field gives n_open dx dy du dv.
    g = their_kernel_1d(65, 0.04, 9, 20.0, 1 - cam["refDis"] / PLANES[0])
    np.testing.assert_allclose(g.sum(axis=0), 0.04 * 20.0, rtol=1e-12)


# ---------------------------------------------------------------------- the import
#: Agreement of our S = W A L of the imported light field with their imported stack, as the largest
#: difference over the largest value: measured 1.9e-14 (1.2e-15 with the reference on the last plane;
#: single planes up to 5.5e-14, the round-off of their kernel's difference of antiderivatives at small
#: shears); the issue measured 1e-14.
TOLERANCE = 1e-12


@pytest.mark.parametrize("orientation", ["inverted", "upright"])
def test_our_model_of_the_imported_lightfield_is_their_imported_stack(tmp_path, disks, orientation):
    """refDis (focused at 2.2 m) is none of the planes: the light field keeps it, the stack refers to F_N."""
    cam, lf, fs = disks
    mat = write_mat(tmp_path / "lf_complex.mat", trueLF=lf, trueFS=fs)
    got = read_matlab(mat, MatlabCamera.from_table(cam), orientation=orientation)
    light, stack = got.lightfield, got.stack
    assert got.variables == {"lightfield": "trueLF", "stack": "trueFS"}
    assert light.camera.reference_distance == pytest.approx(cam["refDis"] * 1e-3, rel=1e-12)
    assert light.camera.n_planes == 1 and light.margin == 0 and stack.grid == "matched"
    assert stack.camera.reference_distance == pytest.approx(PLANES[-1] * 1e-3, rel=1e-12)
    assert stack.camera.pixel_pitch == pytest.approx(0.04e-3 * PLANES[-1] / cam["refDis"], rel=1e-12)
    op = FocalStackOperator(light.camera, margin=0, plane_distances=stack.camera.plane_distances,
                            weights=stack.camera.weights)
    assert relative_error(op @ light.data, stack.data) < TOLERANCE
    # Without the view reversal (or the image rotation) the shear has the wrong sign.
    assert relative_error(op @ light.data[::-1, ::-1], stack.data) > 0.05


def test_one_camera_when_the_reference_is_the_last_plane(tmp_path, disks):
    """Their default refDis = max(focalStackDis) (Camera.m): one camera for both files."""
    cam = sideboard(refDis=None)
    lf = two_ring_disks(cam)
    mat = write_mat(tmp_path / "lf.mat", lf=lf, fs=their_forward(lf, cam))
    got = read_matlab(mat, MatlabCamera.from_table(cam))
    assert got.variables == {"lightfield": "lf", "stack": "fs"}
    check_same_camera(got.lightfield.camera, got.stack.camera)
    assert got.lightfield.camera.reference_distance == pytest.approx(PLANES[-1] * 1e-3, rel=1e-12)
    op = FocalStackOperator(got.lightfield.camera, margin=0)
    assert relative_error(op @ got.lightfield.data, got.stack.data) < TOLERANCE


def test_uniform_scene_gives_the_weights(tmp_path):
    """Their stack of radiance 1 is n_open dx dy du dv; ours is S_i = w_i (graphene planes, opaque last)."""
    cam = sideboard(planes={"layers": 2, "quantum_efficiency": 0.8})
    lf = np.ones((65, 65, 9, 9))
    fs = their_forward(lf, cam)
    n_open = int(their_open_cells(cam).sum())
    assert n_open == 49
    assert fs[32, 32, 0] == pytest.approx(n_open * 0.04**2 * 20.0**2, rel=1e-12)
    stack = read_matlab(write_mat(tmp_path / "u.mat", trueFS=fs), MatlabCamera.from_table(cam), what="stack").stack
    a = 1 - (1 - GRAPHENE_ABSORPTION) ** 2
    passed = (1 - a) ** np.arange(5)
    expected = np.append(np.full(4, a), 0.8) * passed * (PLANES[-1] / PLANES) ** 2
    np.testing.assert_allclose(stack.camera.weights, expected, rtol=1e-12)
    reach = 12  # pixels: max |b| u_edge / dx + 1 is about 9
    interior = stack.data[:, reach:-reach, reach:-reach]
    np.testing.assert_allclose(interior, np.broadcast_to(expected[:, None, None], interior.shape), rtol=1e-12)


@pytest.mark.parametrize("depth", [2000.0, 2450.0])
def test_a_feature_moves_as_design_section_2_says(tmp_path, depth):
    """Nearer than the reference focus (2.2 m): left as the view column grows, up as the view row grows,
    by (F_ref/F_obj - 1) du/dx pixels per view step; farther: the other way. Upright: placed right of and
    below the axis, it is seen right of and below the centre."""
    cam = sideboard()
    offset = (10.0, 6.0)
    blob = lambda x, y: np.exp(-(x**2 + y**2) / (2 * 4.0**2))  # noqa: E731
    lf = their_continuous_lightfield(cam, [(blob, (*offset, depth))])
    light = read_matlab(write_mat(tmp_path / "blob.mat", trueLF=lf), MatlabCamera.from_table(cam),
                        what="lightfield").lightfield
    data = light.data
    ys, xs = np.mgrid[0:65, 0:65] - 32.0

    def centre(q, p):
        w = data[q, p]
        return float((w * xs).sum() / w.sum()), float((w * ys).sum() / w.sum())

    f_obj = 1 / (1 / F - 1 / depth)
    expected = (cam["refDis"] / f_obj - 1) * 20.0 / 0.04
    along_u = np.polyfit(np.arange(9), [centre(4, p)[0] for p in range(9)], 1)[0]
    along_v = np.polyfit(np.arange(9), [centre(q, 4)[1] for q in range(9)], 1)[0]
    assert along_u == pytest.approx(expected, rel=2e-3) and along_v == pytest.approx(expected, rel=2e-3)
    assert (along_u < 0) == (depth < REF_FOCUS)
    x0, y0 = centre(4, 4)
    magnification = cam["refDis"] / depth
    assert x0 == pytest.approx(offset[0] * magnification / 0.04, abs=0.05)
    assert y0 == pytest.approx(offset[1] * magnification / 0.04, abs=0.05)


def test_their_benchmark_import_comes_back_upright(tmp_path):
    """importLF.m turns upright benchmark views V[row, col] into camLF(:, :, iv, iu) = rot90(V(iu, iv), 2).';
    our import undoes it: the (cropped) upright views, in their order, closed cells zero."""
    cam = sideboard(n=33)
    rng = np.random.default_rng(3)
    views = rng.random((9, 9, 34, 34))                       # the benchmark's 512 px crop to 511: 34 -> 33
    lf = np.zeros((33, 33, 9, 9))
    is_open = their_open_cells(cam)
    for iu in range(9):
        for iv in range(9):
            if is_open[iu, iv]:
                lf[:, :, iv, iu] = np.rot90(views[iu, iv, :-1, :-1], 2).T
    light = read_matlab(write_mat(tmp_path / "hci.mat", trueLF=lf), MatlabCamera.from_table(cam),
                        what="lightfield").lightfield
    expected = views[:, :, :-1, :-1] * light.camera.open_cells[:, :, None, None]
    np.testing.assert_array_equal(light.data, expected)


def test_a_lightfield_alone_and_a_stack_alone(tmp_path, disks):
    cam, lf, fs = disks
    # A light field needs only its plane: refDis without focalStackDis.
    alone = sideboard(focalStackDis=None)
    light = read_matlab(write_mat(tmp_path / "lf.mat", lf=lf), MatlabCamera.from_table(alone),
                        what="lightfield").lightfield
    assert light.camera.n_planes == 1 and light.camera.reference_distance == pytest.approx(cam["refDis"] * 1e-3)
    got = read_matlab(write_mat(tmp_path / "fs.mat", FS=fs), MatlabCamera.from_table(cam), what="stack")
    assert got.lightfield is None and got.variables == {"stack": "FS"}
    assert got.stack.data.shape == (5, 65, 65) and "noise" not in got.stack.extra
    # One plane: MATLAB saves fs(x, y, 1) as a matrix.
    one = sideboard(focalStackDis=[PLANES[-1]], refDis=None)
    single = read_matlab(write_mat(tmp_path / "one.mat", trueFS=fs[:, :, -1]), MatlabCamera.from_table(one),
                         what="stack").stack
    assert single.data.shape == (1, 65, 65)


def test_provenance_records_the_source_variables_camera_and_conversions(tmp_path, disks):
    cam, lf, fs = disks
    lf = lf * their_open_cells(cam)
    lf[:, :, 0, 0] = 1.0  # a closed corner cell with data: dropped and counted
    mat = write_mat(tmp_path / "lf_complex.mat", trueLF=lf, trueFS=fs)
    got = read_matlab(mat, MatlabCamera.from_table(cam), camera_source="test")
    for record in (got.lightfield.provenance, got.stack.provenance):
        assert record["source"] == str(mat.resolve()) and record["importer"] == "focalstack.matlab"
        assert record["matlab_variables"] == {"lightfield": "trueLF", "stack": "trueFS"}
        assert record["matlab_camera"]["unit"] == "mm" and record["matlab_camera"]["apeSize"] == 160.0
        conversion = record["matlab_conversion"]
        assert conversion["n_open"] == 49 and "rotated by 180" in conversion["views"]
        assert "none of the planes" in conversion["reference_plane"] and conversion["cell_volume_unit"] == "mm^4"
    assert got.lightfield.provenance["matlab_closed_cells_with_data"] == 1
    assert not got.lightfield.data[0, 0].any()


def test_camera_from_their_argcam_cell_array(tmp_path, disks):
    cam, lf, fs = disks
    arg_cam = np.empty(26, dtype=object)
    pairs = [(k, cam[k]) for k in ("nx", "ny", "dx", "dy", "nu", "nv", "du", "dv", "focalLen", "apeSize",
                                   "focalStackDis", "refDis")] + [("unit", "mm")]
    for k, (key, value) in enumerate(pairs):
        arg_cam[2 * k], arg_cam[2 * k + 1] = key, (np.asarray(value, dtype=float) if key != "unit" else value)
    mat = write_mat(tmp_path / "ws.mat", trueLF=lf, trueFS=fs, argCam=arg_cam.reshape(1, -1))
    table = camera_arguments(mat, "argCam")
    assert table["nx"] == 65 and isinstance(table["nx"], int) and table["focalStackDis"] == pytest.approx(PLANES)
    ours = read_matlab(mat, MatlabCamera.from_table(table))
    reference = read_matlab(mat, MatlabCamera.from_table({k: v for k, v in cam.items() if k != "workRange"}))
    np.testing.assert_array_equal(ours.stack.data, reference.stack.data)


def test_a_stack_their_kernel_cut_short_is_refused(tmp_path):
    """Their kernel spans (n - 1)/2 pixels each way; at 9 pixels the planes shear light beyond it."""
    cam = sideboard(n=9)
    mat = write_mat(tmp_path / "small.mat", trueFS=np.ones((9, 9, 5)))
    with pytest.raises(FocalstackError, match="their kernel spans only 4 pixels each way"):
        read_matlab(mat, MatlabCamera.from_table(cam), what="stack")


def test_their_camera_is_checked():
    for changes, message in [({"dy": 0.05}, "dx = 0.04 and dy = 0.05 mm differ"),
                             ({"focalStackDis": [51.2, 51.1]}, "must increase strictly"),
                             ({"apeMask": 1}, "unknown key 'apeMask'"),
                             ({"unit": "inch"}, "unknown"),
                             ({"nx": 0}, "nx must be a positive integer"),
                             ({"focalStackDis": None, "refDis": None}, "give focalStackDis")]:
        with pytest.raises(FocalstackError, match=message):
            MatlabCamera.from_table(sideboard(**changes))


# ---------------------------------------------------------------------- the command line
@pytest.fixture(scope="module")
def inputs(tmp_path_factory, disks):
    cam, lf, fs = disks
    d = tmp_path_factory.mktemp("matlab")
    write_mat(d / "lf_complex.mat", trueLF=lf, trueFS=fs)
    camera_toml(d / "sideboard.toml", {"unit": "mm", **sideboard(), "planes": {"layers": 1}})
    return d


def test_cli_writes_the_light_field_and_the_stack_as_one_set(tmp_path, inputs, capsys):
    out = tmp_path / "sideboard.exr"
    assert main(["import-matlab", str(inputs / "lf_complex.mat"), "-o", str(out),
                 "--camera", str(inputs / "sideboard.toml")]) == 0
    printed = capsys.readouterr().out
    assert "wrote" in printed and "49 open" in printed
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sideboard-stack.exr", "sideboard.exr"]
    light, stack = read_lightfield(out), read_stack(tmp_path / "sideboard-stack.exr")
    assert light.provenance["importer"] == stack.provenance["importer"] == "focalstack.matlab"
    op = FocalStackOperator(light.camera, margin=0, plane_distances=stack.camera.plane_distances,
                            weights=stack.camera.weights)
    assert relative_error(op @ light.data.astype(np.float64), stack.data) < 1e-6  # float32 files


def test_cli_declares_the_stacks_noise_in_our_units(tmp_path, inputs):
    """--noise none records a noise-free stack; --noise SIGMA (their FS + SIGMA randn) becomes w_i SIGMA / (n_open
    dx dy du dv) per plane, the factor of the stack itself; the default records nothing (recon estimates it)."""
    args = ["import-matlab", str(inputs / "lf_complex.mat"), "--what", "stack", "--camera", str(inputs / "sideboard.toml")]
    assert main([*args, "-o", str(tmp_path / "free.exr"), "--noise", "none"]) == 0
    assert read_stack(tmp_path / "free.exr").extra["noise"]["model"] == "none"
    assert main([*args, "-o", str(tmp_path / "plain.exr")]) == 0
    assert "noise" not in read_stack(tmp_path / "plain.exr").extra
    assert main([*args, "-o", str(tmp_path / "noisy.exr"), "--noise", "0.5"]) == 0
    noisy, plain = read_stack(tmp_path / "noisy.exr"), read_stack(tmp_path / "plain.exr")
    cam = sideboard()
    open_cells = sum(1 for u in (np.arange(9) - 4) * cam["du"] for v in (np.arange(9) - 4) * cam["du"]
                     if u * u + v * v <= (cam["apeSize"] / 2) ** 2)
    expected = 0.5 * noisy.camera.weights / (open_cells * cam["dx"] ** 2 * cam["du"] ** 2)
    np.testing.assert_allclose(noisy.extra["noise"]["sigma"], expected, rtol=1e-12)
    np.testing.assert_array_equal(noisy.data, plain.data)
    assert main([*args, "-o", str(tmp_path / "bad.exr"), "--noise", "-1"]) == 2 and not (tmp_path / "bad.exr").exists()


def test_cli_options_describe_the_camera(tmp_path, inputs, capsys):
    """Options alone (in their unit: their stack is a sum in unit^4); and options override the TOML file."""
    cam = sideboard()
    out = tmp_path / "stack.exr"
    args = ["--nx", "65", "--ny", "65", "--nu", "9", "--nv", "9", "--dx", "0.04", "--du", "20",
            "--focal-length", "50", "--aperture-size", "160", "--reference-distance", repr(cam["refDis"]),
            "--focal-stack-distances", ",".join(repr(float(d)) for d in PLANES), "--work-range", "1971.58,2555.45",
            "--layers", "3"]
    assert main(["import-matlab", str(inputs / "lf_complex.mat"), "-o", str(out), "--what", "stack", *args]) == 0
    by_options = read_stack(out)
    assert main(["import-matlab", str(inputs / "lf_complex.mat"), "-o", str(tmp_path / "again.exr"), "--what",
                 "stack", "--camera", str(inputs / "sideboard.toml"), "--layers", "3"]) == 0
    by_file = read_stack(tmp_path / "again.exr")
    check_same_camera(by_options.camera, by_file.camera)
    assert by_file.camera.planes[0].layers == 3
    np.testing.assert_allclose(by_options.data, by_file.data, rtol=1e-6)


@pytest.mark.parametrize("case, message", [
    ("missing variable", "no variable 'nothere'"),
    ("no default variable", "no light-field variable (tried trueLF"),
    ("wrong dimensions", "has 3 dimensions"),
    ("shape against the camera", "but the camera makes a light field lf(x, y, u, v) 65 x 65 x 9 x 9"),
    ("nan", "NaN or infinite"),
    ("unknown camera key", "unknown key 'focal_length'"),
    ("non-increasing distances", "must increase strictly"),
    ("output is the input", "it is the input"),
    ("even pixels with a stack", "nx = 64 is even"),
    ("v7.3 file", "v7.3"),
    ("not a mat file", "not a readable MAT file"),
    ("stack output elsewhere", "must lie in the folder of -o"),
    ("no camera", "describe their camera"),
])
def test_cli_refuses_bad_input_in_one_line_and_writes_nothing(tmp_path, inputs, disks, capsys, case, message):
    cam, lf, fs = disks
    d = tmp_path / "in"
    d.mkdir()
    mat = inputs / "lf_complex.mat"
    camera = ["--camera", str(inputs / "sideboard.toml")]
    out = tmp_path / "out" / "result.exr"
    extra = []
    if case == "missing variable":
        extra = ["--lightfield-variable", "nothere"]
    elif case == "no default variable":
        mat = write_mat(d / "other.mat", something=np.zeros((2, 2)))
    elif case == "wrong dimensions":
        mat = write_mat(d / "bad.mat", trueLF=lf[:, :, :, 0])
        extra = ["--what", "lightfield"]
    elif case == "shape against the camera":
        mat = write_mat(d / "bad.mat", trueLF=lf[:-2])
        extra = ["--what", "lightfield"]
    elif case == "nan":
        bad = fs.copy()
        bad[3, 4, 1] = np.nan
        mat = write_mat(d / "bad.mat", trueLF=lf, trueFS=bad)
    elif case == "unknown camera key":
        camera = ["--camera", str(camera_toml(d / "cam.toml", {**sideboard(), "focal_length": 0.05}))]
    elif case == "non-increasing distances":
        camera = ["--camera", str(camera_toml(d / "cam.toml", sideboard(focalStackDis=list(PLANES[::-1]))))]
    elif case == "output is the input":
        mat = write_mat(d / "copy.mat", trueLF=lf, trueFS=fs)
        out = mat
        extra = ["--what", "stack"]
    elif case == "even pixels with a stack":
        mat = write_mat(d / "even.mat", trueLF=lf[:-1, :-1], trueFS=fs[:-1, :-1])
        camera = ["--camera", str(camera_toml(d / "cam.toml", sideboard(n=64)))]
    elif case == "v7.3 file":
        header = b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Mon Jan  1 00:00:00 2024 HDF5 schema 1.00 ."
        mat = d / "v73.mat"
        mat.write_bytes(header.ljust(116, b" ") + b"\0" * 8 + b"\x00\x02IM" + b"\0" * 512)
    elif case == "not a mat file":
        mat = d / "text.mat"
        mat.write_text("not a MAT file at all\n" * 20)
    elif case == "stack output elsewhere":
        extra = ["--stack-output", str(tmp_path / "elsewhere" / "stack.exr")]
    elif case == "no camera":
        camera = []
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    assert main(["import-matlab", str(mat), "-o", str(out), *camera, *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("focalstack: error:") and message in err[0], err
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before
