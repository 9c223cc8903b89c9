"""The reconstruction pipeline: noise estimates, data weighting, data-chosen parameters, the light-field prior.

Oracles: noise of known variance, light fields built by shifting a texture (a Lambertian plane, made
here with explicit Fourier shifts, not with the solvers' layer basis), the noise model's own draws.
"""

import numpy as np
import pytest

from focalstack.camera import Camera, Plane
from focalstack.files import FocalStack, LightField
from focalstack.noise import NoiseModel, add_noise
from focalstack.recon.metrics import psnr, score_lightfield
from focalstack.recon.operators import FocalStackOperator
from focalstack.recon.reconstruct import problem, reconstruct, trivial_lightfield
from focalstack.recon.weighting import data_weights, plane_noise

CAMERA = Camera(0.05, 0.006, 20e-6, (48, 48),
                (Plane.graphene(0.0516), Plane.graphene(0.0533), Plane.graphene(0.0551), Plane.opaque(0.0589)),
                views=(5, 5), working_range=(0.3, 3.0))


def texture(shape, rng, smooth=2.0):
    """A random non-negative texture with a 1/f-like spectrum."""
    fy, fx = np.fft.fftfreq(shape[0])[:, None], np.fft.fftfreq(shape[1])[None, :]
    spectrum = (rng.standard_normal(shape) + 1j * rng.standard_normal(shape)) / (np.hypot(fy, fx) * 50 + 1) ** smooth
    image = np.fft.ifft2(spectrum).real
    return 1.0 + 0.6 * image / np.abs(image).max()


def plane_lightfield(camera, margin, disparity, rng):
    """A Lambertian plane at ``disparity`` pixels per view step: view (q, p) is the texture shifted by
    disparity * (p - c, q - c), averaged over the cell (mean of 81 sub-shifts), by exact Fourier shifts."""
    ny, nx = camera.resolution[0] + 2 * margin, camera.resolution[1] + 2 * margin
    base = np.fft.fft2(texture((ny, nx), rng))
    fy, fx = np.fft.fftfreq(ny)[:, None], np.fft.fftfreq(nx)[None, :]
    nv, nu = camera.views
    out = np.zeros((nv, nu, ny, nx))
    sub = (np.arange(9) - 4) / 9
    for q, p in np.argwhere(camera.open_cells):
        views = [np.fft.ifft2(base * np.exp(-2j * np.pi * disparity * (fx * (p - (nu - 1) / 2 + a)
                                                                     + fy * (q - (nv - 1) / 2 + b)))).real
                 for a in sub for b in sub]
        out[q, p] = np.mean(views, axis=0)
    return out


def test_plane_noise_of_a_noisy_stack_is_the_spread_of_its_draws():
    """Two draws of the detector model: Var(a - b) / 2 is each plane's noise variance."""
    op = FocalStackOperator(CAMERA)
    clean = FocalStack(op.forward(plane_lightfield(CAMERA, op.margin, 1.0, np.random.default_rng(1))),
                       CAMERA, "matched")
    a = add_noise(clean, NoiseModel(2000.0, 3.0, seed=1))
    b = add_noise(clean, NoiseModel(2000.0, 3.0, seed=2))
    spread = ((a.data - b.data) ** 2).mean(axis=(1, 2)) / 2
    noise = plane_noise(a)
    assert noise.sources == ("detector",)
    np.testing.assert_allclose(noise.sigma**2, spread, rtol=0.1)


def test_weightings():
    w = CAMERA.weights
    np.testing.assert_allclose(data_weights("none", w), 1)
    np.testing.assert_allclose(data_weights("paper", w) * w, 1)
    np.testing.assert_allclose(data_weights("noise", w, np.array([1, 2, 4, 8.0])), [1, 0.5, 0.25, 0.125])


#: Disparity [pixels per view step] of the test plane: 0.8 of the shear of a plane focused at F = 54.5 mm.
PLANE_DISPARITY = 0.8 * (CAMERA.reference_distance / 0.0545 - 1) * CAMERA.du / CAMERA.pixel_pitch


@pytest.fixture(scope="module")
def noisy_plane():
    """A textured Lambertian plane inside the working range, through the model, with detector noise."""
    op = FocalStackOperator(CAMERA)
    truth = plane_lightfield(CAMERA, op.margin, PLANE_DISPARITY, np.random.default_rng(2))
    stack = add_noise(FocalStack(op.forward(truth), CAMERA, "matched"), NoiseModel(5e4, 2.0, seed=3))
    return stack, LightField(truth.astype(np.float32), CAMERA, op.margin)


# tv (12 s: its risk search on white noise) in the slow tier: the fast one has it on the rendered disks
# (test_reconstruct_rendered.py).
@pytest.mark.parametrize("solver, factor", [pytest.param("tv", 0.4, marks=pytest.mark.slow), ("prior", 0.4),
                                            ("direct", 0.4), ("layers", 0.4)])
def test_the_spectral_solvers_beat_the_trivial_light_field_of_a_plane(noisy_plane, solver, factor):
    """Model-consistent data with photon noise; the rendered disks are in tests/render/test_reconstruct_rendered.py."""
    stack, truth = noisy_plane
    trivial = score_lightfield(trivial_lightfield(stack, margin=truth.margin), truth)["max_re"]
    score = score_lightfield(reconstruct(stack, solver=solver), truth)["max_re"]
    assert score < factor * trivial, (score, trivial)


@pytest.mark.filterwarnings("ignore:prior. the data need:UserWarning")  # one layer fits the field's edges badly
def test_one_layer_fits_best_at_the_planes_disparity(noisy_plane):
    """The layer model's geometry (sign and scale of the parallax) against a plane built by explicit
    sub-cell shifts: scanning one layer's disparity, the views match best at the plane's own."""
    from focalstack.recon.priors import prior

    stack, truth = noisy_plane
    _, (prob,), _ = problem(stack)
    inner = truth.margin + 12  # away from the field's edges, where the extension of the stack shows

    def mean_view_psnr(disparity):
        x, _ = prior(prob.operator, prob.data, noise_variance=prob.noise_variance, disparities=np.array([disparity]),
                     iterations=5)
        crop = (slice(inner, -inner),) * 2
        return np.mean([psnr(truth.data[q, p][crop], x[q, p][crop], data_range=2.0)
                        for q, p in np.argwhere(CAMERA.open_cells)])

    scan = PLANE_DISPARITY + np.array([-2.0, -1.0, -0.5, 0.0, 0.5, 1.0, 2.0, -2 * PLANE_DISPARITY])
    quality = [mean_view_psnr(s) for s in scan]
    assert abs(scan[int(np.argmax(quality))] - PLANE_DISPARITY) <= 0.5, dict(zip(scan.round(2), np.round(quality, 1)))
    assert max(quality) > 27
    assert quality[-1] < max(quality) - 5  # the mirrored parallax (-s): far off


# tv (8 s) in the slow tier: the fast one checks its weight's scale on a smaller stack (test_layer_tv.py).
@pytest.mark.parametrize("solver", [pytest.param("tv", marks=pytest.mark.slow), "prior", "direct", "layers", "fista",
                                    "gd", pytest.param("cg", marks=[pytest.mark.slow, pytest.mark.xfail(
    reason="machine-dependent: with no record, this photon-noise stack's noise is estimated as the least "
           "sigma_i / w_i (the reference plane's), 5x below the transparent planes' true noise; cg never reaches "
           "that noise's norm and runs all 200 iterations, where rounding differs between the scales "
           "(issue 18, noted)")])])
def test_defaults_are_scale_free(noisy_plane, solver):
    """The same stack times 1000: every data-chosen parameter is the same and the light field scales."""
    stack, _ = noisy_plane
    big = FocalStack(stack.data * 1000.0, stack.camera, stack.grid, stack.provenance,
                     {k: v for k, v in stack.extra.items() if k != "noise"})
    small = FocalStack(stack.data, stack.camera, stack.grid, stack.provenance,
                       {k: v for k, v in stack.extra.items() if k != "noise"})  # both: the noise estimated from data
    a = reconstruct(small, solver=solver)
    b = reconstruct(big, solver=solver)
    ha, hb = a.extra["reconstruction"]["history"], b.extra["reconstruction"]["history"]
    assert len(ha["residual"]) == len(hb["residual"])
    np.testing.assert_allclose(b.data, 1000.0 * a.data, rtol=1e-4, atol=1e-4 * 1000 * np.abs(a.data).max())


def test_the_data_chosen_tikhonov_weights_are_near_their_best_on_a_noisy_plane(noisy_plane):
    """direct and layers choose their weight by generalised cross-validation: within 1.25 of the best max RE of
    a sweep of the weight (the sweep uses the truth; the choice never does)."""
    stack, truth = noisy_plane
    for solver in ("direct", "layers"):
        lf = reconstruct(stack, solver=solver)
        assert lf.extra["reconstruction"]["history"]["settings"]["choice"] == "gcv+discrepancy"
        default = score_lightfield(lf, truth)["max_re"]
        best = min(score_lightfield(reconstruct(stack, solver=solver, lambda_=w), truth)["max_re"]
                   for w in np.logspace(-7, 1, 17))
        assert default <= 1.25 * best, (solver, default, best)


def test_prior_evidence_falls_as_the_em_learns(noisy_plane):
    stack, _ = noisy_plane
    history = reconstruct(stack, solver="prior").extra["reconstruction"]["history"]
    evidence = history["notes"]["negative_log_evidence"]
    assert len(evidence) == 12 and evidence[-1] < evidence[0]


def test_prior_warns_on_a_scene_outside_its_model(recwarn):
    """Parallax of 1.5 px per view step along x and 0.5 along y: no Lambertian layer explains it."""
    camera = Camera(0.05, 0.006, 10e-6, (20, 22), (Plane.graphene(0.0505), Plane.graphene(0.0515),
                                                    Plane.opaque(0.053)), views=(3, 3), working_range=(0.6, 1.5))
    op = FocalStackOperator(camera)
    yy, xx = np.mgrid[:op.grid[0], :op.grid[1]].astype(float)
    truth = np.zeros(op.shape_in)
    for q, p in np.argwhere(camera.open_cells):
        shift = 1.5 * (p - 1) + 0.5 * (q - 1)
        truth[q, p] = 1.0 + 0.4 * np.sin((xx + shift) / 2.5) * np.cos((yy - shift) / 3.0)
    stack = add_noise(FocalStack(op.forward(truth), camera, "matched"), NoiseModel(1e6, 0.0, seed=1))
    notes = reconstruct(stack, solver="prior").extra["reconstruction"]["history"]["notes"]
    assert notes["noise_scale"] > 3 and any("outside the model" in m for m in notes["warnings"])
    # Noise-free and with no record, the estimate finds (almost) no noise, and the misfit is all model error
    # (1.8 % of the signal): the same warning.
    clean = FocalStack(op.forward(truth), camera, "matched")
    record = reconstruct(clean, solver="prior").extra["reconstruction"]
    assert record["noise_sources"] == ["estimated"]
    assert max(record["noise_sigma"]) < 1e-3 * float(np.sqrt(np.mean(clean.data**2)))
    assert record["history"]["notes"]["model_error"] > 0.01
    assert any("outside the model" in m for m in record["history"]["notes"]["warnings"])


def test_prior_does_not_warn_on_a_plane_inside_the_working_range(noisy_plane):
    stack, _ = noisy_plane
    notes = reconstruct(stack, solver="prior").extra["reconstruction"]["history"]["notes"]
    assert notes["noise_scale"] < 3 and not notes["warnings"]
