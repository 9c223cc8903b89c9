"""Refocusing error, PSNR, SSIM and view quality."""

import math

import numpy as np
import pytest

from focalstack.camera import Camera, Plane
from focalstack.errors import FocalstackError
from focalstack.files import FocalStack, LightField
from focalstack.recon.metrics import psnr, refocusing_error, ssim, sweep_depths, view_quality
from focalstack.recon.operators import refocus_operator
from focalstack.recon.resample import box_resampling_matrix, to_reference_grid, uncovered_pixels

CAMERA = Camera(0.05, 0.006, 10e-6, (12, 14), (Plane.graphene(0.0505), Plane.opaque(0.053)), views=(3, 3),
                working_range=(0.6, 1.5))


def test_sweep_depths():
    np.testing.assert_allclose(sweep_depths(CAMERA), np.linspace(0.6, 1.5, 25))
    plain = Camera(0.05, 0.006, 10e-6, (4, 4), CAMERA.planes, views=(3, 3))
    d = sweep_depths(plain)
    assert d[0] == pytest.approx(plain.focus_distances.min()) and d[-1] == pytest.approx(plain.focus_distances.max())


def test_refocusing_error_is_zero_for_truth_and_matches_its_definition():
    rng = np.random.default_rng(0)
    truth = rng.random((3, 3, 16, 18))
    assert refocusing_error(truth, truth, CAMERA, margin=2)["max_re"] == 0
    rec = truth + 0.1 * rng.standard_normal(truth.shape)
    result = refocusing_error(rec, truth, CAMERA, margin=2, depths=[0.8, 1.2])
    for z, re in zip(result["depths"], result["re"]):
        op = refocus_operator(CAMERA, 1 / (1 / 0.05 - 1 / z), margin=2)
        expected = np.linalg.norm(op.forward(rec) - op.forward(truth)) / np.linalg.norm(op.forward(truth))
        assert re == pytest.approx(expected, rel=1e-12)
    assert result["max_re"] == max(result["re"]) and result["mean_re"] == pytest.approx(np.mean(result["re"]))
    # A constant scale error 1.1 gives RE = 0.1 at every depth.
    np.testing.assert_allclose(refocusing_error(1.1 * truth, truth, CAMERA, margin=2)["re"], 0.1, rtol=1e-9)
    with pytest.raises(FocalstackError, match="black"):
        refocusing_error(truth, np.zeros_like(truth), CAMERA, margin=2)


def test_psnr_ssim_analytic():
    a = np.zeros((16, 16))
    b = a.copy()
    b[::2] = 1.0                       # range 1, MSE 0.5
    assert psnr(b, a) == pytest.approx(10 * np.log10(1 / 0.5))
    assert psnr(b, b) == float("inf") and ssim(b, b) == pytest.approx(1.0)
    assert ssim(b, a + 0.5) < 0.5
    with pytest.raises(FocalstackError, match="shapes"):
        psnr(b[:4], a)
    with pytest.raises(FocalstackError, match="reconstruction contains NaN"):
        ssim(b, a * np.nan)
    with pytest.raises(FocalstackError, match="data_range must be positive"):
        psnr(a, b)                     # a constant truth has no data range


def test_psnr_takes_the_truth_first_as_scikit_image():
    """``psnr(image_true, image_test)``: a constant error e on a truth of range R gives 20 log10(R / e)."""
    truth = np.linspace(0.0, 4.0, 64 * 48).reshape(64, 48)   # R = 4
    test = truth + 0.01                                       # e = 0.01
    assert psnr(truth, test) == pytest.approx(20 * math.log10(4.0 / 0.01), rel=1e-12)   # 52.04 dB
    assert psnr(truth, test, data_range=1.0) == pytest.approx(20 * math.log10(1.0 / 0.01), rel=1e-12)
    # The default range is the truth's: a test image twice as bright has twice the range, and the
    # (symmetric) MSE is scored 20 log10(2) = 6.02 dB higher when that image is taken for the truth.
    brighter = 2 * truth
    assert psnr(brighter, truth) - psnr(truth, brighter) == pytest.approx(20 * math.log10(2.0), rel=1e-12)
    with pytest.raises(TypeError):
        psnr(truth, test, 4.0)         # data_range is keyword-only, as in scikit-image
    # scikit-image's own PSNR, given the same data range (its default is the dtype's range).
    from skimage.metrics import peak_signal_noise_ratio

    noisy = truth + np.random.default_rng(3).normal(0, 0.05, truth.shape)
    assert psnr(truth, noisy) == pytest.approx(peak_signal_noise_ratio(truth, noisy, data_range=4.0), rel=1e-12)
    assert psnr(truth, 1.1 * truth, data_range=2.0) == pytest.approx(
        peak_signal_noise_ratio(truth, 1.1 * truth, data_range=2.0), rel=1e-12)


def test_psnr_accumulates_in_float64():
    """float32 images score exactly as their float64 copies (a float32 mean of the squares would not)."""
    rng = np.random.default_rng(5)
    truth = (1000 + rng.random((256, 256))).astype(np.float32)
    test = truth + rng.normal(0, 1e-3, truth.shape).astype(np.float32)
    expected = psnr(truth.astype(np.float64), test.astype(np.float64))
    assert psnr(truth, test) == expected
    float32_mse = float(np.mean((test - truth) ** 2, dtype=np.float32))
    assert float32_mse != float(np.mean((test.astype(np.float64) - truth) ** 2))  # so float32 sums would fail above


def test_view_quality_uses_the_field_of_view():
    rng = np.random.default_rng(1)
    truth = LightField(rng.random((3, 3, 16, 18)), CAMERA, margin=2)
    noisy = truth.data.copy()
    noisy[:, :, :2] += 5.0                 # only the margin is wrong: the scores ignore it
    q = view_quality(LightField(noisy, CAMERA, margin=2), truth)
    assert q["psnr_central"] == float("inf") and q["ssim_mean"] == pytest.approx(1.0)
    assert np.isnan(q["psnr"][~CAMERA.open_cells]).all()


def test_box_resampling_conserves_and_maps_the_axis():
    r = box_resampling_matrix(9, 1.2)
    np.testing.assert_allclose(r.sum(axis=1), 1.0)
    np.testing.assert_allclose(r[:, ::-1][::-1], r)      # symmetric about the axis
    assert r[4, 4] == pytest.approx(1.0)                 # the central pixel lies inside the wider physical pixel
    # A uniform physical plane stays uniform: S_i = w_i survives resampling.
    stack = FocalStack(np.broadcast_to(CAMERA.weights[:, None, None], (2, 12, 14)).copy(), CAMERA, "physical")
    matched = to_reference_grid(stack)
    assert matched.grid == "matched"
    np.testing.assert_allclose(matched.data, stack.data)
    # A linear ramp in physical pixels becomes the ramp scaled by F_i/F_ref about the axis.
    x = np.arange(14) - 6.5
    ramp = FocalStack(np.broadcast_to(x, (2, 12, 14)).copy(), CAMERA, "physical")
    out = to_reference_grid(ramp).data
    for i, m in enumerate(CAMERA.magnifications):
        np.testing.assert_allclose(out[i, 5, 2:-2], x[2:-2] / m, atol=0.5 * (1 - 1 / m) + 1e-12)


def test_a_plane_behind_a_middle_reference_is_resampled_or_refused_never_nan():
    """Reference in the middle: the plane behind it (M < 1) cannot fill the reference field."""
    planes = (Plane.graphene(0.0505), Plane.graphene(0.051), Plane.opaque(0.053))
    small = Camera(0.05, 0.006, 10e-6, (12, 14), planes, views=(3, 3), reference_distance=0.051)
    m_behind = small.magnifications[2]                    # 0.962: n (1 - M) / 2 < 1 at 12 and 14 px
    assert m_behind < 1 and 14 * (1 - m_behind) / 2 < 1
    # Every border pixel is partly covered: rows renormalised to the covered part, uniform stays uniform.
    r = box_resampling_matrix(14, m_behind)
    np.testing.assert_allclose(r.sum(axis=1), 1.0)
    stack = FocalStack(np.broadcast_to(small.weights[:, None, None], (3, 12, 14)).copy(), small, "physical")
    np.testing.assert_allclose(to_reference_grid(stack).data, stack.data)
    # 0.97 over 100 px: n (1 - M)/2 = 1.5, one whole pixel per side gets no light; 0.98 exactly 1.
    assert [uncovered_pixels(100, m) for m in (0.97, 0.98, 0.985, 1.2)] == [1, 1, 0, 0]
    with pytest.raises(FocalstackError, match="leaves 1 of 100 reference pixels on each side"):
        box_resampling_matrix(100, 0.97)
    wide = FocalStack(np.ones((3, 60, 100)), small.with_grid(resolution=(60, 100)), "physical")
    with pytest.raises(FocalstackError, match=r"plane 3 at 53\.0000 mm lies behind the reference plane .*"
                                              r"1 border pixel\(s\) .* --grid matched") as info:
        to_reference_grid(wide)
    assert "\n" not in str(info.value)
