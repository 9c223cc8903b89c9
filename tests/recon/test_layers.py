"""The stack the disparity layers make through the continuous aperture disc (recon/layers.py, ``"disc"``)."""

import dataclasses

import numpy as np
import pytest
import scipy.fft as sfft

from focalstack.camera import Camera, Plane
from focalstack.errors import FocalstackError
from focalstack.recon.layers import LayerBasis, disc_transfer, plane_disparities
from focalstack.recon.operators import FocalStackOperator


def camera(views=5):
    distances = (0.0510, 0.0525, 0.0540, 0.0560)
    planes = tuple(Plane.graphene(d) for d in distances[:-1]) + (Plane.opaque(distances[-1]),)
    return Camera(0.05, 0.006, 30e-6, (24, 24), planes, views=(views, views), working_range=(0.3, 3.0))


def test_disc_transfer_is_the_mean_of_a_plane_wave_over_the_disc():
    """2 J1(pi rho f) / (pi rho f) against the mean of exp(2 pi i f x) over a disc of diameter rho (polar quadrature)."""
    r, t = np.meshgrid((np.arange(400) + 0.5) / 400, (np.arange(256) + 0.5) / 256 * 2 * np.pi, indexing="ij")
    for diameter, frequency in [(0.0, 0.3), (3.0, 0.05), (7.5, 0.21), (12.0, 0.4)]:
        x = 0.5 * diameter * r * np.cos(t)
        mean = float((np.cos(2 * np.pi * frequency * x) * r).sum() / r.sum())   # area element r dr dt
        assert disc_transfer(diameter, frequency) == pytest.approx(mean, abs=2e-5)


def test_the_cells_converge_to_the_disc_as_they_shrink():
    """The cells' basis ``A E`` (an independent computation: box kernels summed over the open cells) tends to
    the disc's as the aperture is cut into finer cells, at the same physical disparities."""
    coarse = camera(5)
    disparities = np.array([-0.4, 0.3, 1.2, 2.5])                 # pixels per step of the 5-view grid
    disc = FocalStackOperator(coarse, margin=8, aperture="disc").layer_basis(disparities).projected
    errors = []
    for views in (5, 11, 33):
        fine = dataclasses.replace(coarse, views=(views, views), du=None)
        op = FocalStackOperator(fine, margin=8)
        assert op.fft_shape == FocalStackOperator(coarse, margin=8).fft_shape
        cells = LayerBasis(op, disparities * fine.du / coarse.du).projected
        py, px = op.fft_shape
        radius = np.hypot(sfft.fftfreq(py)[:, None], sfft.rfftfreq(px)[None, :]).reshape(-1)
        low = radius < 0.25                                          # where the layers carry the scene
        errors.append(float(np.abs(cells - disc)[low].max() / op.weights.max()))
    assert errors[0] > 0.03                                          # 5 x 5 cells: the model error it removes
    assert errors[2] < 0.25 * errors[0] and errors[2] < 0.012
    assert errors == sorted(errors, reverse=True)


def test_a_layer_at_a_plane_s_own_disparity_is_sharp_there():
    cam = camera(5)
    op = FocalStackOperator(cam, margin=8, aperture="disc")
    sigma = plane_disparities(cam, cam.plane_distances)
    b = op.layer_basis(sigma).projected                             # (F, N, K): layer k at plane k's disparity
    for i in range(cam.n_planes):
        np.testing.assert_allclose(b[:, i, i], op.weights[i], rtol=0, atol=1e-12)
    assert np.all(np.abs(b[1:, 0, -1]) < op.weights[0])              # and blurred on the others
    np.testing.assert_allclose(b[0].real, np.broadcast_to(op.weights[:, None], b.shape[1:]))  # the mean is kept


def test_an_unknown_aperture_is_refused():
    with pytest.raises(FocalstackError, match="aperture"):
        FocalStackOperator(camera(3), aperture="square")


def test_a_physical_grid_stack_carries_the_resampling_blur():
    """Through the disc, each plane's row is the matched grid's times its resampling's transfer (the reference
    plane's untouched); the cells' rows are the same on either grid."""
    from focalstack.recon.resample import plane_transfers

    cam = camera(5)
    matched = FocalStackOperator(cam, margin=8, aperture="disc").layer_basis().projected
    physical = FocalStackOperator(cam, margin=8, aperture="disc", stack_grid="physical").layer_basis().projected
    py, px = FocalStackOperator(cam, margin=8).fft_shape
    t = plane_transfers(cam.magnifications, cam.resolution, sfft.fftfreq(py), sfft.rfftfreq(px))
    t = t.reshape(cam.n_planes, -1)
    np.testing.assert_allclose(physical, matched * t.T[:, :, None], atol=1e-14)
    np.testing.assert_array_equal(physical[:, -1], matched[:, -1])
    assert np.all(t[:-1, 1:] < 1.0 + 1e-12) and t[:-1].min() < 0.9     # it blurs the resampled planes
    cells = [FocalStackOperator(cam, margin=8, stack_grid=g).layer_basis().projected for g in ("matched", "physical")]
    np.testing.assert_array_equal(*cells)                             # the cells' interpolation blurs already
