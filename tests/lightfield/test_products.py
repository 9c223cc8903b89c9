"""Light-field products on analytic light fields: views, stereo, depth, refocus, all-in-focus.

A textured plane at object distance ``z`` has the shear ``b = F_ref/F_obj - 1`` and
the light field ``L[v, u, y, x] = T(x - b u / dx, y - b v / dx)`` (pixels), with a
smooth texture ``T`` given in closed form so that every shifted view is exact.
"""

import numpy as np
import pytest
from scipy import ndimage, optimize

from focalstack.camera import Camera
from focalstack.errors import FocalstackError
from focalstack.files import LightField
from focalstack.lightfield import products
from focalstack.noise import NoiseModel


def make_camera(views=(5, 5), resolution=(40, 48), planes=3) -> Camera:
    """f = 50 mm, D = 5 mm, 20 um pixels: about -0.8 px (0.5 m) to +3.6 px (3 m) of disparity per view."""
    return Camera.from_scene({"focal_length": 0.05, "aperture_diameter": 0.005, "pixel_pitch": 20e-6,
                              "resolution": list(resolution), "views": list(views), "working_range": [0.5, 3.0],
                              "planes": {"rule": "fourier", "count": planes}})


def texture(x: np.ndarray, y: np.ndarray, seed: int = 1) -> np.ndarray:
    """A smooth random texture (sum of cosines up to 0.12 cycles per pixel), mean 1."""
    rng = np.random.default_rng(seed)
    kx, ky = rng.uniform(-0.12, 0.12, (2, 12))
    phase = rng.uniform(0, 2 * np.pi, 12)
    return 1 + 0.5 * np.mean([np.cos(2 * np.pi * (a * x + b * y) + p) for a, b, p in zip(kx, ky, phase)], axis=0)


def planar_lightfield(camera: Camera, depth: float, *, margin: int = 0, colour: bool = False) -> LightField:
    """The light field of a textured fronto-parallel plane at ``depth`` [m]."""
    b = float(products.shear_of_depth(camera, depth))
    ny, nx = (n + 2 * margin for n in camera.resolution)
    y, x = np.meshgrid(np.arange(ny) - (ny - 1) / 2, np.arange(nx) - (nx - 1) / 2, indexing="ij")
    data = np.zeros((*camera.views, ny, nx) + ((3,) if colour else ()))
    for q, p, u, v in products.grid_views(camera):
        xs, ys = x - b * u / camera.pixel_pitch, y - b * v / camera.pixel_pitch
        view = texture(xs, ys)
        data[q, p] = np.stack([view, texture(xs, ys, seed=2), 0.5 * view], axis=-1) if colour else view
    return LightField(data, camera, margin)


CAMERA = make_camera()


# ---------------------------------------------------------------------- views
def _linear_lightfield(camera: Camera) -> LightField:
    rng = np.random.default_rng(4)
    base, slope_u, slope_v = rng.normal(size=(3, *camera.resolution))
    u = camera.u_coords[None, :, None, None]
    v = camera.v_coords[:, None, None, None]
    data = (base + slope_u * u / camera.du + slope_v * v / camera.du) * camera.open_cells[:, :, None, None]
    return LightField(data, camera)


def test_views_are_exact_at_grid_views():
    lf = _linear_lightfield(CAMERA)
    for q, p, u, v in products.grid_views(CAMERA):
        assert np.array_equal(products.view(lf, u, v), lf.data[q, p])


@pytest.mark.parametrize("u, v", [(0.3e-3, 0.0), (-0.55e-3, 0.8e-3), (1.25e-3, -0.5e-3), (0.0, -1.7e-3)])
def test_views_are_bilinear_between_grid_views(u, v):
    """A light field linear in (u, v) is reproduced exactly anywhere inside the open cells."""
    lf = _linear_lightfield(CAMERA)
    rng = np.random.default_rng(4)
    base, slope_u, slope_v = rng.normal(size=(3, *CAMERA.resolution))
    np.testing.assert_allclose(products.view(lf, u, v), base + slope_u * u / CAMERA.du + slope_v * v / CAMERA.du,
                               atol=1e-12)


def test_view_midpoint_is_the_mean_of_its_neighbours():
    lf = planar_lightfield(CAMERA, 1.0)
    mid = products.view(lf, 0.5 * CAMERA.du, 0.0)
    np.testing.assert_allclose(mid, 0.5 * (lf.data[2, 2] + lf.data[2, 3]), rtol=1e-12)


@pytest.mark.parametrize("u, v, message", [(1.8e-3, 1.8e-3, "closed aperture cell"), (2.5e-3, 0.0, "outside the view grid")])
def test_views_refuse_closed_cells_and_points_outside(u, v, message):
    with pytest.raises(FocalstackError, match=message):
        products.view(planar_lightfield(CAMERA, 1.0), u, v)


# ---------------------------------------------------------------------- stereo
def _disparity(left: np.ndarray, right: np.ndarray, crop: int = 10) -> float:
    """The shift s [px] that best maps the left image onto the right one: right(x) = left(x - s)."""
    inner = (slice(crop, -crop), slice(crop, -crop))

    def misfit(s):
        return float(np.sum((ndimage.shift(left, (0, s), order=3, mode="nearest")[inner] - right[inner]) ** 2))

    coarse = np.arange(-9, 9.01, 0.25)  # the misfit has side minima: bracket the global one first
    best = coarse[np.argmin([misfit(s) for s in coarse])]
    return optimize.minimize_scalar(misfit, bounds=(best - 0.25, best + 0.25), method="bounded",
                                    options={"xatol": 1e-5}).x


@pytest.mark.parametrize("depth, steps, tolerance", [
    (0.52, 2.0, 1e-3), (1.0, 2.0, 1e-3), (2.0, 2.0, 1e-3),  # grid views at u = -du, +du: exact shifts
    (0.52, 1.5, 0.1), (1.0, 1.5, 0.1),  # interpolated views are blends of neighbours: nearly shifts
])
def test_stereo_disparity_sign_and_size(depth, steps, tolerance):
    """x_right - x_left = (F_ref/F_obj - 1) B / dx: negative for objects nearer than the reference focus."""
    lf = planar_lightfield(CAMERA, depth)
    baseline = steps * CAMERA.du
    left, right = products.stereo_pair(lf, baseline)
    image_distance = 1 / (1 / CAMERA.focal_length - 1 / depth)  # thin lens, independent of products
    expected = (CAMERA.reference_distance / image_distance - 1) * baseline / CAMERA.pixel_pitch
    assert np.sign(expected) == (-1 if depth < CAMERA.focus_distances[-1] else 1)
    assert _disparity(left, right) == pytest.approx(expected, abs=tolerance)


def test_stereo_baseline_must_fit_the_aperture():
    assert products.max_stereo_baseline(CAMERA) == pytest.approx(4 * CAMERA.du)
    lf = planar_lightfield(CAMERA, 1.0)
    with pytest.raises(FocalstackError, match="does not fit the aperture.*4.0000 mm"):
        products.stereo_pair(lf, 4.5e-3)
    with pytest.raises(FocalstackError, match="positive"):
        products.stereo_pair(lf, -1e-3)
    single_column = make_camera(views=(5, 1))
    assert products.max_stereo_baseline(single_column) == 0


def test_anaglyph_and_side_by_side_layout():
    left, right = np.full((4, 5), 0.2), np.full((4, 5), 0.7)
    red_cyan = products.anaglyph(left, right)
    assert red_cyan.shape == (4, 5, 3)
    np.testing.assert_array_equal(red_cyan[..., 0], left)
    np.testing.assert_array_equal(red_cyan[..., 1:], np.stack([right, right], axis=-1))
    pair = products.side_by_side(left, right)
    assert pair.shape == (4, 10) and np.array_equal(pair[:, :5], left) and np.array_equal(pair[:, 5:], right)
    with pytest.raises(FocalstackError, match="differ in shape"):
        products.anaglyph(left, right[:, :4])


# ---------------------------------------------------------------------- depth
@pytest.mark.parametrize("depth", [0.55, 0.9, 1.6, 2.6])
def test_depth_map_recovers_planar_scenes(depth):
    lf = planar_lightfield(CAMERA, depth, margin=4)
    result = products.depth_map(lf, depths=16)
    assert result.depth.shape == CAMERA.resolution
    inner = (slice(4, -4), slice(4, -4))
    error = np.abs(result.depth[inner] / depth - 1)
    assert np.median(error) < 2e-3
    assert np.percentile(error, 95) < 1e-2
    assert result.confidence[inner].mean() > 0.8
    # The estimate is consistent with its own shear and image distance through the thin lens.
    np.testing.assert_allclose(1 / CAMERA.focal_length - 1 / result.image_distance, 1 / result.depth, rtol=1e-9)


def test_depth_map_of_a_colour_light_field_and_a_flat_scene():
    lf = planar_lightfield(CAMERA, 1.2, margin=4, colour=True)
    result = products.depth_map(lf, depths=12)
    assert np.median(np.abs(result.depth / 1.2 - 1)) < 5e-3
    flat = LightField(np.ones((*CAMERA.views, *CAMERA.resolution)) * CAMERA.open_cells[..., None, None], CAMERA)
    assert np.all(products.depth_map(flat, depths=8).confidence < 1e-6)


@pytest.mark.parametrize("flat_value, sigma", [(0.0, 0.0), (0.7, 0.0), (0.0, 0.01), (0.7, 0.01)])
def test_confidence_is_low_without_texture_and_high_on_it(flat_value, sigma):
    """Left half: a textured plane at 1 m; right half: constant (black or grey), both with the same noise.

    The flat half's cost curve holds only the noise's fluctuation over the sweep, which the noise level
    (the median residual at the best depth, floored at 1e-3 of the white level) dwarfs; the texture's
    dip stands far above it. Columns from 44 on lie beyond the sweep's reach of the texture (at most
    3.6 px per view step over two steps, plus the 5 px window).
    """
    camera = make_camera(views=(5, 5), resolution=(40, 64))
    lf = planar_lightfield(camera, 1.0, margin=4)
    data = lf.data.copy()
    data[..., data.shape[-1] // 2:] = flat_value
    data = (data + np.random.default_rng(0).normal(0, sigma, data.shape)) * camera.open_cells[..., None, None]
    result = products.depth_map(LightField(data, camera, 4), depths=16)
    textured, flat = result.confidence[:, 4:26], result.confidence[:, 44:]
    assert flat.max() < 0.2 and flat.mean() < 0.05, (flat.max(), flat.mean())
    assert textured.mean() > 0.9 and np.percentile(textured, 5) > 0.6, (textured.mean(), textured.min())
    # Where the confidence is high, the depth is right.
    assert np.median(np.abs(result.depth[:, 4:26] / 1.0 - 1)) < 0.01


def test_confidence_from_a_cost_curve_by_hand():
    """Two pixels, three sweep steps: contrast mean - min = 2 and 0; noise = median of the minima = 0.5."""
    cost = np.array([[[1.0, 0.5]], [[4.0, 0.5]], [[4.0, 0.5]]])  # [k, y, x]
    confidence, noise = products.depth_confidence(cost, white=0.0, kappa=4.0)
    assert noise == pytest.approx(0.75)  # median of the minima 1.0 and 0.5
    np.testing.assert_allclose(confidence, [[2.0 / (2.0 + 4.0 * 0.75), 0.0]])
    confidence, _ = products.depth_confidence(cost, white=100.0, kappa=1.0, texture_floor=0.01)
    np.testing.assert_allclose(confidence, [[2.0 / (2.0 + 0.75 + 1.0), 0.0]])  # floor (0.01 * 100)^2 = 1
    assert np.all(products.depth_confidence(np.zeros((3, 2, 2)), white=0.0)[0] == 0)  # black: no confidence


def test_depth_map_reports_the_hci_disparity():
    lf = planar_lightfield(CAMERA, 0.52, margin=4)
    result = products.depth_map(lf, depths=16)
    np.testing.assert_allclose(result.disparity, -result.shear * CAMERA.du / CAMERA.pixel_pitch)
    expected = -(CAMERA.reference_distance / (1 / (1 / CAMERA.focal_length - 1 / 0.52)) - 1) * CAMERA.du / 20e-6
    assert expected > 0  # 0.52 m is nearer than the reference focus (580.5 mm)
    assert np.median(result.disparity[6:-6, 6:-6]) == pytest.approx(expected, abs=0.01)


def test_depth_map_bad_inputs():
    lf = planar_lightfield(CAMERA, 1.0)
    with pytest.raises(FocalstackError, match="odd"):
        products.depth_map(lf, window=4)
    with pytest.raises(FocalstackError, match="at least 3"):
        products.depth_map(lf, depths=2)
    with pytest.raises(FocalstackError, match="focal length"):
        products.depth_map(lf, depths=[0.02, 1.0, 2.0])
    single = make_camera(views=(1, 1))
    with pytest.raises(FocalstackError, match="at least 2 open views"):
        products.depth_map(LightField(np.ones((1, 1, *single.resolution)), single))


# ---------------------------------------------------------------------- refocus and all-in-focus
@pytest.mark.parametrize("depth", [0.55, 1.0, 1.5])
def test_refocus_at_the_object_depth_is_sharpest(depth):
    """Contrast peaks at the object's shear, on a sweep of 0.5 px of disparity per view step.

    (The cell box of the model blurs by |b| du / dx, which flattens the peak on much finer sweeps.)
    """
    lf = planar_lightfield(CAMERA, depth, margin=8)
    b_true = float(products.shear_of_depth(CAMERA, depth))
    candidates = b_true + 0.5 * CAMERA.pixel_pitch / CAMERA.du * np.arange(-3, 4)
    contrast = [np.var(products.refocus(lf, image_distance=CAMERA.reference_distance / (1 + b))) for b in candidates]
    assert int(np.argmax(contrast)) == 3


def test_refocus_at_the_reference_plane_returns_the_views_mean_and_uniform_stays_uniform():
    lf = planar_lightfield(CAMERA, CAMERA.focus_distances[-1])  # all views identical
    np.testing.assert_allclose(products.refocus(lf, image_distance=CAMERA.reference_distance), lf.data[2, 2],
                               atol=1e-12)
    uniform = LightField(np.ones((*CAMERA.views, 40 + 16, 48 + 16)) * CAMERA.open_cells[..., None, None], CAMERA, 8)
    np.testing.assert_allclose(products.refocus(uniform, object_distance=0.7), 1.0, atol=1e-12)
    with pytest.raises(FocalstackError, match="exactly one"):
        products.refocus(uniform)


def test_colour_refocus_is_per_channel():
    lf = planar_lightfield(CAMERA, 0.8, margin=4, colour=True)
    rgb = products.refocus(lf, object_distance=0.8)
    green = LightField(lf.data[..., 1], CAMERA, 4)
    np.testing.assert_allclose(rgb[..., 1], products.refocus(green, object_distance=0.8), atol=1e-12)


def test_all_in_focus_fusion_is_sharp_and_less_noisy_than_the_central_view():
    clean = planar_lightfield(CAMERA, 1.4, margin=4)
    centre = products.all_in_focus(clean, method="central")
    np.testing.assert_array_equal(centre, clean.data[2, 2, 4:-4, 4:-4])
    depth = products.depth_map(clean, depths=12)
    inner = (slice(4, -4), slice(4, -4))
    fused = products.all_in_focus(clean, depth=depth)
    assert np.abs(fused - centre)[inner].max() < 5e-3
    noisy = LightField(NoiseModel(200.0, seed=2).apply(clean.data), CAMERA, 4)
    error_fused = np.std((products.all_in_focus(noisy, depth=depth) - centre)[inner])
    error_centre = np.std((products.all_in_focus(noisy, method="central") - centre)[inner])
    # Averaging n_open = 21 views: the noise falls by about sqrt(21) = 4.6.
    assert error_centre / error_fused > 3.5
