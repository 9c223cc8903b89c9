"""The closed-form expected refocusing error against independent oracles."""

import numpy as np
import pytest
import scipy.fft as sfft

from focalstack.camera import Camera, Plane
from focalstack.design.expected_error import (
    DepthPrior,
    ScenePrior,
    design_camera,
    expected_refocusing_error,
    inverse_depth_of_disparity,
    layer_spectra,
    radial_power,
    resampled_noise_shape,
)
from focalstack.errors import FocalstackError
from focalstack.files import disparity_of_depth
from focalstack.placement import image_distance, place_planes
from focalstack.recon.layers import layer_disparities, layers_to_lightfield
from focalstack.recon.operators import FocalStackOperator, refocus_operator


def small_camera(n_planes=3, resolution=16, views=3, rule="fourier", working_range=(0.3, 3.0)):
    distances = place_planes(0.05, *working_range, n_planes, rule=rule).distances
    planes = [Plane.graphene(float(d)) for d in distances[:-1]] + [Plane.opaque(float(distances[-1]))]
    return Camera(0.05, 0.006, 60e-6, (resolution, resolution), tuple(planes), views=(views, views),
                  working_range=working_range)


@pytest.mark.parametrize("aperture", ["cells", "disc"])
def test_matrices_match_the_layer_basis(aperture):
    """The per-frequency stack matrices are those of the reconstruction's own layer basis, for either aperture."""
    from focalstack.design.expected_error import DiscMatrices, LayerMatrices

    cam = small_camera(resolution=12, views=5)
    op = FocalStackOperator(cam, boundary="periodic", margin=6, aperture=aperture)
    basis = op.layer_basis()
    py, px = op.fft_shape
    matrices = {"cells": LayerMatrices, "disc": DiscMatrices}[aperture]
    ours = matrices(cam, cam.plane_distances, cam.weights, basis.disparities, sfft.fftfreq(py), sfft.rfftfreq(px))
    b = ours.block(slice(0, py)).reshape(-1, cam.n_planes, basis.disparities.size)
    np.testing.assert_allclose(b, basis.projected, atol=1e-14)


DRAWS = 40


def written_out_prior(grid, contrast, exponent, weights):
    """The estimator's prior :math:`c^e_k(f)` on ``grid`` (flattened rfft grid, ``(F, K)``), written out here from
    the module docstring's definition (mean radiance 1)."""
    npix = float(np.prod(grid))
    fy, fx = sfft.fftfreq(grid[0]), sfft.rfftfreq(grid[1])
    shape = (fy[:, None] ** 2 + fx[None, :] ** 2 + (1 / max(grid)) ** 2) ** -exponent
    mult = np.where(np.arange(fx.size) == 0, 1.0, 2.0)
    if grid[1] % 2 == 0:
        mult[-1] = 1.0
    scale = contrast**2 * npix**2 / ((mult * shape).sum() - shape[0, 0])
    return (shape.reshape(-1, 1) * scale) * weights


def written_out_posterior_mean(basis, ce, variance):
    """The posterior mean light field of a periodic stack, solved frequency by frequency in the pixel domain's
    FFT (``C B^H (B C B^H + V)^{-1} y``): the reconstruction the model describes, without the model's code."""
    b = basis.projected
    npix = float(np.prod(basis.operator.fft_shape))
    bc = b * ce[:, None, :]
    cy = np.einsum("fik,fjk->fij", bc, b.conj()) + np.diag(np.asarray(variance) * npix)

    def posterior_mean(stack):
        yf = sfft.rfft2(stack).reshape(b.shape[1], -1).T
        return layers_to_lightfield(basis, np.einsum("fik,fi->fk", bc.conj(), np.linalg.solve(cy, yf[..., None])[..., 0]))

    return posterior_mean


def test_monte_carlo_agrees():
    """Sample light fields from the prior, simulate noisy stacks with the pixel-domain operator, reconstruct
    with the posterior mean and measure RE: the closed form is inside the Monte Carlo error, and so is its
    noise part (the posterior mean of the noise alone)."""
    cam = small_camera(resolution=14, views=3)
    op = FocalStackOperator(cam, boundary="periodic", margin=5)
    grid = op.fft_shape
    basis = op.layer_basis()
    scene = ScenePrior(DepthPrior.from_histogram(np.array([0.5, 0.9, 2.0]), np.array([1.0, 2.0, 1.0])),
                       mean_radiance=1.0, contrast=0.6, spectral_exponent=1.0)
    variance = np.array([2e-4, 3e-4, 4e-3])
    depths = np.array([0.35, 0.6, 1.5])
    model = expected_refocusing_error(cam, scene, noise_variance=variance, depths=depths, grid=grid,
                                      pixel_grid="matched", aperture="cells")
    npix = float(np.prod(grid))
    d = model.layer_weights
    ce = written_out_prior(grid, 0.6, 1.0, d)
    ct = ce.copy()
    ct[0] = npix**2 * d
    refocus = [refocus_operator(cam, float(image_distance(0.05, z)), margin=5, boundary="periodic") for z in depths]
    posterior_mean = written_out_posterior_mean(basis, ce, variance)
    rng = np.random.default_rng(1)
    ratios = []
    for _ in range(DRAWS):
        white = sfft.rfft2(rng.standard_normal((d.size, *grid)))
        z = (np.sqrt(ct / npix).T.reshape(d.size, grid[0], -1) * white).reshape(d.size, -1).T
        x = layers_to_lightfield(basis, z)
        n = rng.standard_normal(op.shape_out) * np.sqrt(variance)[:, None, None]
        last = np.zeros_like(n)
        last[-1] = n[-1]   # the reference plane's noise alone
        xr, xn, xl = posterior_mean(op.forward(x) + n), posterior_mean(n), posterior_mean(last)
        ratios.append([(np.sum((r.forward(xr) - r.forward(x)) ** 2), np.sum(r.forward(x) ** 2),
                        np.sum(r.forward(xn) ** 2), np.sum(r.forward(xl) ** 2)) for r in refocus])
    ratios = np.array(ratios) * npix                           # (draws, depths, 4), in the FFT's units
    for measured, expected in ((ratios[..., 0], model.error_power), (ratios[..., 1], model.signal_power),
                               (ratios[..., 2], model.noise_error_power.sum(axis=1)),
                               (ratios[..., 3], model.noise_error_power[:, -1])):
        error = measured.std(0) / np.sqrt(len(measured))
        assert np.all(np.abs(measured.mean(0) - expected) < 4 * error), (measured.mean(0), expected, error)
    # the error itself is tight: a few per cent after 40 draws
    assert np.all(ratios[..., 0].std(0) / np.sqrt(len(ratios)) / model.error_power < 0.05)


def test_single_plane_limit():
    """One plane, all the scene on its own focus: a scalar Wiener filter per frequency, written out here."""
    near = 0.5
    f_ref = float(image_distance(0.05, near))
    cam = Camera(0.05, 0.006, 60e-6, (16, 16), (Plane.opaque(f_ref, 0.8),), views=(3, 3), working_range=(near, 2.0))
    scene = ScenePrior(DepthPrior.from_histogram(np.array([near]), np.array([1.0])), mean_radiance=2.0,
                       contrast=0.3, spectral_exponent=2.0)
    result = expected_refocusing_error(cam, scene, photons=50.0, read_noise=2.0, depths=[near])
    w = cam.weights[0]
    assert w == pytest.approx(0.8)
    v = (w * 2.0 / 50 + (2.0 / 50) ** 2) * 256
    fy, fx = sfft.fftfreq(16), sfft.rfftfreq(16)
    shape = (fy[:, None] ** 2 + fx[None, :] ** 2 + (1 / 16) ** 2) ** -2.0
    mult = np.where((np.arange(9) == 0) | (np.arange(9) == 8), 1.0, 2.0)
    scale = (0.3 * 2.0) ** 2 * 256**2 / ((mult * shape).sum() - shape[0, 0])
    ce = shape * scale
    ct = ce.copy()
    ct[0, 0] = (2.0 * 256) ** 2
    g = ce * w / (w**2 * ce + v)
    err = (1 - g * w) ** 2 * ct + g**2 * v
    expected = np.sqrt((mult * err).sum() / (mult * ct).sum())
    assert result.re[0] == pytest.approx(expected, rel=1e-9)
    # its two parts: the filter on the noise alone, and on the noise-free data
    assert result.noise_re[0] == pytest.approx(np.sqrt((mult * g**2 * v).sum() / (mult * ct).sum()), rel=1e-9)
    assert result.signal_re[0] == pytest.approx(np.sqrt((mult * (1 - g * w) ** 2 * ct).sum() / (mult * ct).sum()),
                                                rel=1e-9)
    # a share of the noise: its part scales with the variance, the filter held
    assert result.noise_re_of([0.25])[0] == pytest.approx(result.noise_re[0] / 2, rel=1e-12)


def test_more_photons_lower_error():
    cam = small_camera()
    res = [expected_refocusing_error(cam, photons=p).max_re for p in (10, 100, 1000, 1e4)]
    assert all(a > b for a, b in zip(res, res[1:]))


def test_an_added_plane_never_raises_the_error():
    """A plane added in front, the others' weights and noise unchanged: more data, no higher error; and
    as its noise grows the error returns to that of the stack without it."""
    base = small_camera(n_planes=3)
    a0, extra = 0.023, 0.0505
    qe = 0.9
    t = [1 - p.absorption / (1 - a0) for p in base.planes[:-1]]
    planes = [Plane(p.distance, p.absorption, ti) for p, ti in zip(base.planes[:-1], t)]
    without = base.with_planes(planes + [Plane.opaque(base.planes[-1].distance, qe)])
    compensated = [Plane(p.distance, p.absorption / (1 - a0), ti) for p, ti in zip(base.planes[:-1], t)]
    planes_with = [Plane(extra, a0, 1 - a0)] + compensated + [Plane.opaque(base.planes[-1].distance, qe / (1 - a0))]
    with_ = base.with_planes(planes_with)
    np.testing.assert_allclose(with_.weights[1:], without.weights)
    v = 1e-3 * without.weights
    e0 = expected_refocusing_error(without, noise_variance=v)
    for noise in (1e-4, 1e-2, 1.0, 1e6):
        e1 = expected_refocusing_error(with_, noise_variance=np.concatenate([[noise], v]))
        assert np.all(e1.re <= e0.re * (1 + 1e-9))
    np.testing.assert_allclose(e1.re, e0.re, rtol=1e-5)


def test_more_planes_by_the_rule_not_worse():
    """The Fourier rule at a fixed photon budget: 5 planes are no worse than 2."""
    few, many = small_camera(n_planes=2), small_camera(n_planes=5)
    assert expected_refocusing_error(many, photons=300).max_re <= expected_refocusing_error(few, photons=300).max_re


def test_depth_prior_binning_and_range():
    cam = small_camera()
    s = np.array([0.0, 0.5, 1.0])
    t = inverse_depth_of_disparity(cam, s)
    np.testing.assert_allclose(-disparity_of_depth(cam, 1 / t), s, atol=1e-12)  # HCI's sign is the layers' opposite
    prior = DepthPrior(np.array([t[0] * 0.75 + t[1] * 0.25]), np.array([2.0]))
    np.testing.assert_allclose(prior.layer_weights(cam, s), [0.75, 0.25, 0.0])
    with pytest.raises(FocalstackError, match="outside the working range"):
        expected_refocusing_error(cam, ScenePrior(DepthPrior.from_depths(np.array([0.1, 0.5]))), photons=100)
    with pytest.raises(FocalstackError, match="noise"):
        expected_refocusing_error(cam)


def test_design_camera_keeps_lens_and_grid():
    cam = small_camera()
    new = design_camera(cam, [0.051, 0.052, 0.053, 0.058], layers=2)
    assert new.n_planes == 4 and new.reference_distance == 0.058 and new.resolution == cam.resolution
    assert new.planes[0].layers == 2 and new.planes[-1].transmission == 0.0


@pytest.mark.slow
def test_seconds_at_the_seed_size():
    """The seed's disks camera (301 px, 11 x 11 views) in well under a minute even on loaded cores."""
    import time

    from focalstack.scenes import load_scene

    cam = load_scene("disks").camera
    start = time.perf_counter()
    result = expected_refocusing_error(cam, photons=1000, depths=np.linspace(0.3, 3.0, 5))
    assert time.perf_counter() - start < 30
    assert 0 < result.max_re < 1


def test_resampled_noise_matches_the_resampling():
    """The coloured noise of a resampled plane has the variance factor the resampling itself records."""
    from focalstack.files import FocalStack
    from focalstack.recon.resample import to_reference_grid

    cam = small_camera(n_planes=4, resolution=32)
    stack = FocalStack(np.ones((4, 32, 32), dtype=np.float32), cam, "physical", {}, {})
    factors = to_reference_grid(stack).extra["resampled"]["noise_variance_factors"]
    f = np.fft.fftfreq(512)
    model = [resampled_noise_shape(m, f).mean() ** 2 for m in cam.magnifications]
    np.testing.assert_allclose(model, factors, rtol=0.2)
    assert model[-1] == 1.0


def test_radial_power_of_white_noise_is_flat():
    centres, power = radial_power(np.random.default_rng(0).standard_normal((8, 64, 64)) * 0.3)
    assert np.all(np.diff(centres) > 0)
    np.testing.assert_allclose(power, 0.09, rtol=0.3)
    assert abs(power.mean() / 0.09 - 1) < 0.05


def test_a_known_scene_gives_its_own_loss():
    """Given one scene's layers (``truth_layers``), the signal term is that scene's exact loss: the posterior
    mean (written out, pixel domain) applied to the scene's own noise-free stack, refocused and compared with its
    refocused light field, depth by depth. The scene is no draw of the prior: a bright square on one layer, a
    ramp on another."""
    cam = small_camera(resolution=14, views=3)
    op = FocalStackOperator(cam, boundary="periodic", margin=5)
    grid = op.fft_shape
    basis = op.layer_basis()
    k = basis.disparities.size
    images = np.zeros((k, *grid))
    images[0, 4:12, 6:15] = 2.0
    images[-1] = np.linspace(0.0, 1.0, grid[1])[None, :] + 0.3
    z = sfft.rfft2(images).reshape(k, -1).T
    x = layers_to_lightfield(basis, z)
    estimator = ScenePrior(contrast=0.6, spectral_exponent=1.0)
    variance = np.array([2e-4, 3e-4, 4e-3])
    depths = np.array([0.35, 0.6, 1.5])
    model = expected_refocusing_error(cam, estimator, noise_variance=variance, depths=depths, grid=grid,
                                      pixel_grid="matched", aperture="cells", truth_layers=sfft.rfft2(images))
    ce = written_out_prior(grid, 0.6, 1.0, estimator.depth_prior(cam).layer_weights(cam, basis.disparities))
    xr = written_out_posterior_mean(basis, ce, variance)(op.forward(x))
    npix = float(np.prod(grid))
    refocus = [refocus_operator(cam, float(image_distance(0.05, d)), margin=5, boundary="periodic") for d in depths]
    lost = np.array([np.sum((r.forward(xr) - r.forward(x)) ** 2) for r in refocus]) * npix
    kept = np.array([np.sum(r.forward(x) ** 2) for r in refocus]) * npix
    np.testing.assert_allclose(model.signal_power, kept, rtol=1e-9)
    np.testing.assert_allclose(model.signal_error_power, lost, rtol=1e-6)
    with pytest.raises(FocalstackError, match="truth's layers"):
        expected_refocusing_error(cam, estimator, noise_variance=variance, grid=grid, truth_layers=z.T[:-1])


def test_layer_spectra_split_the_view_by_its_depths():
    """A constant view at one layer's depth is all in that layer, its DC the mean times the pixel count; halfway
    between two layers it splits in two; no depth (the background) is the farthest layer's."""
    cam = small_camera(resolution=8)
    s = layer_disparities(cam)
    t = inverse_depth_of_disparity(cam, s)
    image = np.full((8, 8), 2.0)
    on = layer_spectra(cam, image, np.full((8, 8), 1 / t[1]))
    assert on[1, 0, 0] == pytest.approx(2.0 * 64) and np.abs(np.delete(on, 1, axis=0)).max() < 1e-9
    between = layer_spectra(cam, image, np.full((8, 8), 2 / (t[1] + t[2])))
    np.testing.assert_allclose(between[[1, 2], 0, 0], 64.0)
    far = layer_spectra(cam, image, np.full((8, 8), np.inf))
    assert far[np.argmin(t), 0, 0] == pytest.approx(2.0 * 64)
    with pytest.raises(FocalstackError, match="layer spectra"):
        layer_spectra(cam, image[:4], np.full((4, 8), 1.0))
    # two regions at two layers' depths: each layer's image is the view where its depth is, zero elsewhere
    rng = np.random.default_rng(2)
    textured = rng.uniform(0.5, 1.5, (8, 8))
    left = np.zeros((8, 8), dtype=bool)
    left[:, :3] = True
    left[5:, 3:5] = True
    depth = np.where(left, 1 / t[0], 1 / t[2])
    images = sfft.irfft2(layer_spectra(cam, textured, depth), s=(8, 8))
    np.testing.assert_allclose(images[0], np.where(left, textured, 0.0), atol=1e-12)
    np.testing.assert_allclose(images[2], np.where(left, 0.0, textured), atol=1e-12)
    np.testing.assert_allclose(np.delete(images, [0, 2], axis=0), 0.0, atol=1e-12)
    with pytest.raises(FocalstackError, match="black"):
        expected_refocusing_error(cam, noise_variance=1e-3, truth_layers=np.zeros_like(on))


def finite_jacobian(evaluate, distances, step=1e-8):
    """Central differences of ``evaluate(distances).re`` in each distance: the oracle of ``re_jacobian``."""
    columns = []
    for j in range(distances.size):
        e = np.zeros_like(distances)
        e[j] = step
        columns.append((evaluate(distances + e).re - evaluate(distances - e).re) / (2 * step))
    return np.stack(columns, axis=1)


@pytest.mark.parametrize("pixel_grid, aperture, photons", [("physical", "disc", 300.0), ("matched", "disc", 300.0),
                                                           ("physical", "cells", 300.0), ("matched", "cells", 30.0),
                                                           ("physical", "disc", 1e8)])
def test_the_jacobian_is_the_derivative_in_every_plane_distance(pixel_grid, aperture, photons):
    """``re_jacobian`` against central differences of the model, for each aperture model and pixel grid, at low
    and at high signal (1e8 photons; the prior's cap, which binds near 1e12 here, is tested on its own below):
    the reference plane's column moves the whole grid
    (its layers' disparities, every blur and magnification, the refocused rows), the others one row each. The
    design is off the rule so that no swept depth is focused on the reference plane (a kink of the refocusing)."""
    cam = small_camera()
    distances = place_planes(0.05, 0.3, 3.0, 4, rule="fourier").distances - np.array([1e-4, 3e-5, 2e-5, 4e-5])
    scene = ScenePrior(DepthPrior.from_histogram(np.array([0.5, 1.2]), np.array([1.0, 2.0])))

    def evaluate(d, jacobian=False):
        return expected_refocusing_error(design_camera(cam, d), scene, photons=photons, pixel_grid=pixel_grid,
                                         aperture=aperture, jacobian=jacobian)

    result = evaluate(distances, jacobian=True)
    assert evaluate(distances).re_jacobian is None
    np.testing.assert_array_equal(result.re, evaluate(distances).re)   # the tangents leave the value alone
    oracle = finite_jacobian(evaluate, distances)
    assert result.re_jacobian.shape == (result.depths.size, 4)
    scale = np.abs(oracle).max(axis=0)
    assert (scale > 0).all()
    np.testing.assert_allclose(result.re_jacobian, oracle, atol=1e-5 * scale.max())
    np.testing.assert_allclose(np.abs(result.re_jacobian - oracle).max(axis=0) / scale, 0, atol=1e-4)


def test_the_jacobian_of_one_known_scene_and_of_given_noise():
    """With one scene's layers (``truth_layers``) the signal term's derivative has the layers' cross terms; with
    the noise variances given (a stack's), they stay as given while the planes move."""
    cam = small_camera(resolution=12)
    distances = place_planes(0.05, 0.3, 3.0, 3, rule="uniform").distances - np.array([2e-4, 1e-4, 3e-5])
    probe = design_camera(cam, distances)
    k = layer_disparities(probe).size
    rng = np.random.default_rng(3)
    layers = sfft.rfft2(rng.random((k, 12, 12)) * (rng.random((k, 1, 1)) > 0.4))
    for kwargs in (dict(truth_layers=layers, photons=500.0), dict(noise_variance=[1e-3, 2e-3, 5e-4])):
        def evaluate(d, jacobian=False):
            return expected_refocusing_error(design_camera(cam, d), jacobian=jacobian, **kwargs)

        result, oracle = evaluate(distances, jacobian=True), finite_jacobian(evaluate, distances)
        np.testing.assert_allclose(result.re_jacobian, oracle, atol=1e-5 * np.abs(oracle).max())



def test_the_posterior_tangents_follow_the_cap():
    """:class:`PosteriorTangents` along a random tangent of ``b`` and ``h`` against central differences of the
    error and signal powers written out (:math:`C_e` capped at ``MAX_SNR`` over each layer's gain,
    :math:`hG = h C_e B^H (B C_e B^H + I)^{-1}`), with the cap binding on about half the layers: the cap's own
    derivative is part of the tangent."""
    from focalstack.design.expected_error import PosteriorTangents
    from focalstack.recon.priors import MAX_SNR

    rng = np.random.default_rng(4)
    f, n, k, d = 5, 3, 6, 2
    cplx = lambda *shape: rng.normal(size=shape) + 1j * rng.normal(size=shape)  # noqa: E731
    b, db, h, dh = cplx(f, n, k), cplx(f, n, k), cplx(f, d, k), cplx(f, d, k)
    gain = np.einsum("fik,fik->fk", b, b.conj()).real
    uncapped = MAX_SNR / gain * np.where(rng.random((f, k)) < 0.5, 0.3, 3.0)   # half above the cap
    ct = rng.random((f, k))

    def powers(b, h):
        ce = np.minimum(uncapped, MAX_SNR / np.einsum("fik,fik->fk", b, b.conj()).real)
        cy = np.einsum("fik,fk,fjk->fij", b, ce, b.conj()) + np.eye(n)
        hg = np.einsum("fdk,fk,fik->fdi", h, ce, b.conj()) @ np.linalg.inv(cy)
        r = h - hg @ b
        error = np.einsum("fdk,fk->fd", np.abs(r) ** 2, ct) + (np.abs(hg) ** 2).sum(axis=-1)
        return error, np.einsum("fdk,fk->fd", np.abs(h) ** 2, ct), ce, cy, hg, r

    error, power, ce, cy, hg, r = powers(b, h)
    assert 0.3 < (ce < uncapped).mean() < 0.7
    tangent = PosteriorTangents(b, h, ce, uncapped, hg, r, cy, ct).along(db, dh)
    step = 1e-7
    plus, minus = powers(b + step * db, h + step * dh), powers(b - step * db, h - step * dh)
    for got, i in zip(tangent, (0, 1)):
        np.testing.assert_allclose(got, (plus[i] - minus[i]) / (2 * step), rtol=1e-6, atol=1e-9 * np.abs(got).max())
