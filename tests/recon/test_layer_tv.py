"""Total variation on the disparity layers: its gradient, its exact ADMM step, its convergence and its weight rule
(the edges it keeps on a ray-traced stack are tested in tests/render/test_reconstruct_rendered.py).

Oracles: the periodic Laplacian's eigenvalues, a dense K x K solve per frequency, an L-BFGS minimisation of the
Huber-smoothed objective written out here, the focal-stack operator's own forward map, the stack times 1000, and
the noise-free stack (the risk the risk estimate estimates).
"""

import numpy as np
import pytest
import scipy.fft as sfft
from scipy.optimize import minimize
from scipy.stats import spearmanr

from focalstack.camera import Camera, Plane
from focalstack.errors import FocalstackError
from focalstack.files import FocalStack
from focalstack.noise import NoiseModel, add_noise, declare_noise
from focalstack.recon.layer_tv import (
    LAPLACE_FACTOR,
    RISK_STEPS,
    RISK_WEIGHTS,
    WEIGHT_RANGE,
    ADMMState,
    LayerGradient,
    ScaledLayers,
    admm_steps,
    gradient_power,
    laplace_weight,
    log_parabola_minimum,
    risk_weight,
    tv,
)
from focalstack.recon.linop import dot_test
from focalstack.recon.metrics import refocusing_score
from focalstack.recon.operators import FocalStackOperator
from focalstack.recon.priors import SPECTRAL_EXPONENTS, fit_prior, prior
from focalstack.recon.reconstruct import problem, reconstruct

CAMERA = Camera(0.05, 0.006, 20e-6, (48, 48),
                (Plane.graphene(0.0516), Plane.graphene(0.0533), Plane.graphene(0.0551), Plane.opaque(0.0589)),
                views=(5, 5), working_range=(0.3, 3.0))
#: A camera small enough for dense and L-BFGS oracles: 3 planes, 3 x 3 views, 12 x 12 pixels.
TINY = Camera(0.05, 0.006, 20e-6, (12, 12), (Plane.graphene(0.0520), Plane.graphene(0.0530), Plane.opaque(0.0540)),
              views=(3, 3), working_range=(0.7, 1.3))
#: Its plane's disparity, mid-way through its five layers (0.3 to 3.8 pixels per view step).
TINY_DISPARITY = 2.0
#: Disparity [pixels per view step] of the test plane: 0.8 of the shear of a plane focused at F = 54.5 mm.
PLANE_DISPARITY = 0.8 * (CAMERA.reference_distance / 0.0545 - 1) * CAMERA.du / CAMERA.pixel_pitch


def plane_lightfield(camera, margin, disparity, rng, smooth=0.5):
    """A Lambertian plane at ``disparity`` pixels per view step: a smooth random texture (of amplitude ``smooth``)
    with sharp steps, shifted into view (q, p) by exact Fourier shifts and averaged over the cell (7 x 7
    sub-shifts)."""
    ny, nx = camera.resolution[0] + 2 * margin, camera.resolution[1] + 2 * margin
    fy, fx = np.fft.fftfreq(ny)[:, None], np.fft.fftfreq(nx)[None, :]
    noise = rng.standard_normal((ny, nx)) + 1j * rng.standard_normal((ny, nx))
    texture = np.fft.ifft2(noise / (np.hypot(fy, fx) * 50 + 1) ** 2).real
    texture = 1.0 + smooth * texture / np.abs(texture).max() + 0.3 * (np.indices((ny, nx))[1] % 16 < 8)
    base = np.fft.fft2(texture)
    nv, nu = camera.views
    out = np.zeros((nv, nu, ny, nx))
    sub = (np.arange(7) - 3) / 7
    for q, p in np.argwhere(camera.open_cells):
        shifts = [np.exp(-2j * np.pi * disparity * (fx * (p - (nu - 1) / 2 + a) + fy * (q - (nv - 1) / 2 + b)))
                  for a in sub for b in sub]
        out[q, p] = np.fft.ifft2(base * np.mean(shifts, axis=0)).real
    return out


def plane_problem(camera, disparity=PLANE_DISPARITY, noise_variance=None, seed=2, smooth=0.5):
    """A textured Lambertian plane through the model: operator, stack and truth (noise-free unless given)."""
    op = FocalStackOperator(camera)
    truth = plane_lightfield(camera, op.margin, disparity, np.random.default_rng(seed), smooth)
    stack = op.forward(truth)
    if noise_variance is not None:
        stack = stack + np.sqrt(noise_variance) * np.random.default_rng(seed + 1).standard_normal(stack.shape)
    return op, stack, truth


@pytest.fixture(scope="module")
def tiny():
    """The scaled layers of the tiny camera's noisy plane, and their prior start."""
    op, stack, _ = plane_problem(TINY, TINY_DISPARITY, noise_variance=1e-4)
    fit = fit_prior(op, stack, noise_variance=1e-4)
    layers = ScaledLayers(op, stack, fit)
    return layers, layers.prior_start().astype(np.float32)


def test_layer_gradient_is_periodic_differences_with_norm_eight():
    grad = LayerGradient((2, 6, 8))
    assert dot_test(grad, rng=0, rtol=1e-12) < 1e-12
    # The checkerboard is the top eigenvector of the periodic Laplacian D^T D (eigenvalue 4 + 4).
    z = np.indices((6, 8)).sum(axis=0) % 2 * 2.0 - 1.0
    z = np.stack([z, -z])
    np.testing.assert_allclose(grad.adjoint(grad.forward(z)), 8.0 * z)
    ramp = np.tile(np.arange(8.0), (2, 6, 1))
    d = grad.forward(ramp)
    np.testing.assert_array_equal(d[1], 0.0)
    np.testing.assert_array_equal(d[0][..., :-1], 1.0)
    np.testing.assert_array_equal(d[0][..., -1], -7.0)  # wraps like the FFT grid


def test_gradient_power_is_the_periodic_laplacians_spectrum():
    """D^T D of every Fourier mode of a 6 x 8 grid, applied in space, is the mode times |d(f)|^2."""
    grad = LayerGradient((1, 6, 8))
    power = gradient_power((6, 8)).reshape(6, 5)
    y, x = np.indices((6, 8))
    for j, fy in enumerate(np.fft.fftfreq(6)):
        for i, fx in enumerate(np.fft.rfftfreq(8)):
            mode = np.cos(2 * np.pi * (fx * x + fy * y))[None]
            np.testing.assert_allclose(grad.adjoint(grad.forward(mode)), power[j, i] * mode, atol=1e-12)


def test_the_admm_step_is_the_dense_solve_of_every_frequency(tiny):
    r"""(B~^H B~ + rho |d|^2 I) zeta(f) = B~^H s(f) + rho g(f) for a whitened stack s on the FFT grid (the stack
    split's), solved densely; at f = 0 the least-squares fit of the means nearest the start (a pseudo-inverse)."""
    layers, start = tiny
    rng = np.random.default_rng(0)
    g = rng.standard_normal(start.shape).astype(np.float32)
    rho = 0.37
    s0 = sfft.rfft2(start.astype(float)).reshape(start.shape[0], -1)[:, 0]
    stack = 100.0 * rng.standard_normal((layers.y.shape[0], *layers.shape))  # a whitened stack on the FFT grid
    data = layers.projected(stack)
    zeta, seen = layers.solve(g, rho, data, layers.mean_fit(s0, data))
    b = whitened_basis(layers)
    y = sfft.rfft2(stack).reshape(stack.shape[0], -1).T
    gs = sfft.rfft2(g.astype(float)).reshape(g.shape[0], -1).T
    power = gradient_power(layers.shape)
    k = g.shape[0]
    expected = np.empty_like(gs)
    for f in range(1, gs.shape[0]):
        bh = b[f].conj().T
        expected[f] = np.linalg.solve(bh @ b[f] + rho * power[f] * np.eye(k), bh @ y[f] + rho * gs[f])
    expected[0] = s0 + np.linalg.pinv(b[0], rcond=1e-9) @ (y[0] - b[0] @ s0)
    got = sfft.rfft2(zeta.astype(float)).reshape(k, -1).T
    scale = np.abs(expected).max()
    np.testing.assert_allclose(got, expected, atol=2e-5 * scale)
    # What the data see of it, W^H zeta: the whitened stack it makes, U Sigma W^H zeta, is B~ zeta.
    stack = np.einsum("fij,jf->fi", layers.u, layers.singular * seen)
    np.testing.assert_allclose(stack, np.einsum("fik,fk->fi", b, expected), atol=2e-5 * np.abs(y).max())


def whitened_basis(layers):
    """B~(f) = V^-1/2 B(f) C^-1, ``(F, N, K)``, from the fit's basis."""
    return layers.fit.basis.projected / np.sqrt(layers.noise)[None, :, None] / layers.scale[None, None, :]


def measured(layers, images):
    """The measured field of images on the FFT grid (the operator's margin cut off)."""
    m, (ny, nx) = layers.operator.margin, layers.y.shape[1:]
    return images[..., m:m + ny, m:m + nx]


def objective(layers, zeta, mu_rel, smoothing=0.0):
    """0.5 ||M B~ zeta - y~||^2 on the measured pixels plus mu_rel * sum |grad zeta| (Huber-smoothed with
    smoothing > 0), written out with dense per-frequency products, the field cut out of the FFT grid and np.roll
    differences."""
    k = zeta.shape[0]
    spectrum = sfft.rfft2(zeta).reshape(k, -1).T
    stack = sfft.irfft2(np.einsum("fik,fk->fi", whitened_basis(layers), spectrum).T.reshape(-1, *layers.half),
                        s=layers.shape)
    residual = measured(layers, stack) - layers.y / np.sqrt(layers.noise)[:, None, None]
    dx, dy = np.roll(zeta, -1, axis=2) - zeta, np.roll(zeta, -1, axis=1) - zeta
    return 0.5 * float((residual**2).sum()) + mu_rel * float(np.sqrt(dx**2 + dy**2 + smoothing**2).sum())


def admm_objectives(layers, start, mu_rel, iterations, steps=10):
    """The objective (written out here) after every ``steps`` ADMM steps from ``start``."""
    state = ADMMState.start(layers, start)
    values = []
    for _ in range(iterations):
        admm_steps(layers, state, mu_rel, steps)
        values.append(objective(layers, state.zeta.astype(float), mu_rel))
    return np.array(values)


def test_admm_converges_to_one_minimum_from_the_prior_and_from_zero(tiny):
    """The objective is convex: from the prior's layers and from zero layers ADMM reaches the same value; from the
    prior it is within 1 % of it after 100 steps, and it settles (no rise beyond 1e-5 after 200). Measured: 0.2 %
    after 100 steps, the two within 7e-6 after 600, rises below 3e-6."""
    layers, start = tiny
    mu_rel = 0.1
    from_prior = admm_objectives(layers, start, mu_rel, 60)
    from_zero = admm_objectives(layers, np.zeros_like(start), mu_rel, 60)
    assert from_prior[-1] == pytest.approx(from_zero[-1], rel=2e-5)
    assert objective(layers, start.astype(float), mu_rel) > from_prior[0] > from_prior[-1]
    assert from_prior[9] < 1.01 * from_prior[-1]
    assert np.all(np.diff(from_prior[20:]) < 1e-5 * from_prior[-1])


@pytest.mark.slow
def test_admm_reaches_the_minimum_that_lbfgs_finds_on_the_smoothed_objective(tiny):
    """L-BFGS on the Huber smoothing (|t| -> sqrt(t^2 + e^2), within e a term) brackets the minimum: ADMM's
    objective after 100 steps is below that of the L-BFGS point and above the smoothed minimum less e per term."""
    layers, start = tiny
    mu_rel, eps = 0.1, 0.1
    k = start.shape[0]
    b = whitened_basis(layers)
    y = layers.y / np.sqrt(layers.noise)[:, None, None]
    half, shape = layers.half, layers.shape

    def value_and_gradient(flat):
        zeta = flat.reshape(start.shape)
        spectrum = sfft.rfft2(zeta).reshape(k, -1).T
        full = sfft.irfft2(np.einsum("fik,fk->fi", b, spectrum).T.reshape(-1, *half), s=shape)
        r = np.zeros_like(full)
        measured(layers, r)[...] = measured(layers, full) - y
        back = sfft.irfft2(np.einsum("fik,fi->fk", b.conj(), sfft.rfft2(r).reshape(r.shape[0], -1).T).T
                           .reshape(k, *half), s=shape)
        dx, dy = np.roll(zeta, -1, axis=2) - zeta, np.roll(zeta, -1, axis=1) - zeta
        norm = np.sqrt(dx**2 + dy**2 + eps**2)
        px, py = dx / norm, dy / norm
        div = (np.roll(px, 1, axis=2) - px) + (np.roll(py, 1, axis=1) - py)
        value = 0.5 * float((r**2).sum()) + mu_rel * float(norm.sum())
        return value, (back + mu_rel * div).ravel()

    smooth = minimize(value_and_gradient, start.astype(float).ravel(), jac=True, method="L-BFGS-B",
                      options=dict(maxiter=3000, ftol=1e-15, gtol=1e-10))
    lower = smooth.fun - mu_rel * eps * start.size
    upper = objective(layers, smooth.x.reshape(start.shape), mu_rel)
    values = admm_objectives(layers, start, mu_rel, 10)
    assert lower < values[-1] < upper, (lower, values, upper)


def test_the_recorded_misfit_is_the_operators(tiny):
    """The history's residual is ||A x - y|| of the returned light field through the FocalStackOperator,
    and its misfit in the learned noise is what the notes say."""
    layers, _ = tiny
    op, y = layers.operator, layers.y
    x, history = tv(op, y, noise_variance=1e-4, weight=0.05, iterations=3)
    r = op.forward(x) - y
    assert history.residual[-1] == pytest.approx(np.linalg.norm(r), rel=1e-4)
    misfit = float((r**2 / layers.noise[:, None, None]).sum()) / r.size
    assert history.notes["misfit_over_noise"] == pytest.approx(misfit, rel=1e-4)
    assert history.settings["weight"] == 0.05 and history.settings["choice"] == "given"


def test_the_laplace_weight_is_its_factor_over_the_mean_summed_gradient_of_a_sinusoid():
    """A sinusoid of amplitude a and period P along x in two layers: each layer's forward differences have
    magnitude 2 a sin(pi/P) |cos|, whose mean over a period is (4 a / pi) sin(pi / P); summed over the layers,
    twice that. Empty layers add no gradient, so they leave the weight as it is."""
    period, amplitude = 256, 30.0
    x = np.arange(period)
    zeta = np.broadcast_to(amplitude * np.sin(2 * np.pi * x / period), (2, 16, period)).copy()
    expected = LAPLACE_FACTOR / (2 * 4 * amplitude / np.pi * np.sin(np.pi / period))
    assert laplace_weight(zeta) == pytest.approx(expected, rel=1e-3)
    padded = np.concatenate([zeta, np.zeros((5, 16, period))])
    assert laplace_weight(padded) == pytest.approx(laplace_weight(zeta), rel=1e-12)
    assert laplace_weight(np.ones((2, 8, 8))) == WEIGHT_RANGE[1]        # no gradient: the largest weight
    assert laplace_weight(1e9 * zeta) == WEIGHT_RANGE[0]                 # clipped


def test_the_chosen_weight_improves_on_the_prior_it_starts_from():
    """On a noisy textured plane, over seven noise draws: tv with its Laplace weight beats the prior's finite-field
    mean, where it starts, on most and in the median. Measured (max RE, seeds 2 to 8): better on 6 of 7, median
    ratio 0.87; the one worse draw is seed 2, 0.164 against 0.119 (on this 12 px field the weight's best lies at
    1e-3 there, where the rule picks 0.03). The weight against the best of a sweep is the panel's measure
    (``bench/panel.py``, tests/recon/test_panel.py)."""
    ratios = []
    for seed in range(2, 9):
        op, stack, truth = plane_problem(TINY, TINY_DISPARITY, noise_variance=1e-4, seed=seed)
        x, history = tv(op, stack, noise_variance=1e-4)
        assert history.settings["choice"] == "laplace"
        score = refocusing_score(truth, TINY, margin=op.margin)
        ratios.append(score(x) / score(prior(op, stack, noise_variance=1e-4)[0]))
    assert sum(r < 1 for r in ratios) >= 5 and np.median(ratios) < 0.95, ratios


@pytest.fixture(scope="module")
def noise_free_plane():
    """The tiny camera's plane, noise-free (its stated noise the float32 floor, 1e-12 of the signal power), with
    tv's answers by both weight rules and the score of the prior's finite-field mean, where tv starts."""
    op, stack, truth = plane_problem(TINY, TINY_DISPARITY)
    floor = 1e-12 * (stack**2).mean(axis=(1, 2))
    score = refocusing_score(truth, TINY, margin=op.margin)
    answers = {rule: tv(op, stack, noise_variance=floor, weight_rule=rule) for rule in ("laplace", "risk")}
    return answers, score, score(prior(op, stack, noise_variance=floor)[0])


def test_a_noise_free_stack_chooses_a_weight_inside_the_bracket(noise_free_plane):
    """Both rules target the noise the prior learns (model error included), not the floor, which no weight
    reaches: a finite light field and a weight inside the bracket."""
    answers, _, _ = noise_free_plane
    for x, history in answers.values():
        assert np.isfinite(x).all()
        assert WEIGHT_RANGE[0] * 1.1 < history.settings["weight"] < WEIGHT_RANGE[1] / 1.1


@pytest.mark.xfail(strict=True, reason="issue 18 open: on this noise-free 12 px plane both rules pick weights "
                                       "far above the best (Laplace 0.073, risk 0.024: max RE 0.041 and 0.035, where "
                                       "1e-4 reaches 0.0052 and the prior's finite-field mean 0.0060)")
def test_a_noise_free_stack_keeps_the_prior_quality(noise_free_plane):
    """tv by the risk estimate (the registry's rule for a noise-free stack) is no worse than where it starts."""
    answers, score, prior_score = noise_free_plane
    assert score(answers["risk"][0]) <= prior_score * 1.02, (score(answers["risk"][0]), prior_score)


@pytest.mark.filterwarnings("error::RuntimeWarning:focalstack.recon.layer_tv")
def test_a_constant_scene_reconstructs_to_the_constant():
    """A uniform radiance: every gradient is zero (the shrinkage divides by nothing), B~(0) has rank one, and
    the data leave no misfit to aim at; no floating-point warning here, no NaN, and the views come back uniform."""
    op = FocalStackOperator(TINY)
    truth = np.ones(op.shape_in)
    stack = op.forward(truth)
    x, history = tv(op, stack, noise_variance=1e-12 * (stack**2).mean(axis=(1, 2)))
    assert np.isfinite(x).all() and np.isfinite(history.objective).all()
    m = op.margin
    views = x[TINY.open_cells][:, m:-m, m:-m]
    np.testing.assert_allclose(views, 1.0, atol=1e-3)


def test_the_weight_and_light_field_are_scale_free():
    """The stack times 1000 (the noise estimated from the data in both): the same weight, the light field times 1000."""
    op = FocalStackOperator(TINY)
    truth = plane_lightfield(TINY, op.margin, TINY_DISPARITY, np.random.default_rng(3))
    stack = add_noise(FocalStack(op.forward(truth), TINY, "matched"), NoiseModel(5e4, 2.0, seed=4))
    small = FocalStack(stack.data, TINY, "matched")
    big = FocalStack(stack.data * 1000.0, TINY, "matched")
    a, b = reconstruct(small, solver="tv"), reconstruct(big, solver="tv")
    ha, hb = a.extra["reconstruction"]["history"], b.extra["reconstruction"]["history"]
    assert hb["settings"]["weight"] == pytest.approx(ha["settings"]["weight"], rel=1e-6)
    np.testing.assert_allclose(b.data, 1000.0 * a.data, rtol=1e-4, atol=1e-4 * 1000 * np.abs(a.data).max())


def test_a_given_weight_is_used_and_recorded():
    op = FocalStackOperator(TINY)
    truth = plane_lightfield(TINY, op.margin, TINY_DISPARITY, np.random.default_rng(2))
    stack = add_noise(FocalStack(op.forward(truth), TINY, "matched"), NoiseModel(5e4, 2.0, seed=4))
    rec = reconstruct(stack, solver="tv", lambda_=0.03, iterations=2)
    history = rec.extra["reconstruction"]["history"]
    assert history["settings"]["choice"] == "given" and history["settings"]["weight"] == 0.03
    assert len(history["residual"]) == 2


@pytest.mark.slow  # 13 s: two chains of 20 steps at every candidate, and the true risk over 4 noise draws
def test_the_risk_estimate_follows_the_true_risk_of_the_predicted_stack():
    """Stein's estimate from one probe against the risk it estimates, measured with the noise-free stack: the
    same chain of candidate weights (RISK_STEPS ADMM steps each, warm), the misfit of its predicted stack to
    the noise-free one in the learned noise. 48 px, 4 planes (9216 data): measured within 0.021 per datum at
    every candidate (0.041 with 10 steps a candidate), nearly the same order (Spearman 0.98)."""
    op, clean, _ = plane_problem(CAMERA)
    _, y, _ = plane_problem(CAMERA, noise_variance=1e-4)
    fit = fit_prior(op, y, noise_variance=1e-4)
    layers = ScaledLayers(op, y, fit)
    start = layers.prior_start()
    weight, estimated = risk_weight(layers, start)
    state = ADMMState.start(layers, start)
    true = {}
    for w in RISK_WEIGHTS:
        admm_steps(layers, state, w, RISK_STEPS)
        true[w] = float((((layers.prediction(state.seen) - clean) ** 2) / layers.noise[:, None, None]).mean())
    difference = max(abs(estimated[w] - true[w]) for w in RISK_WEIGHTS)
    assert difference < 0.05, (estimated, true)
    assert spearmanr([estimated[w] for w in RISK_WEIGHTS], [true[w] for w in RISK_WEIGHTS])[0] > 0.9
    best = min(true, key=true.get)
    assert best / 10**0.5 <= weight <= best * 10**0.5, (weight, true)


def test_the_parabola_through_the_least_value_and_its_neighbours_gives_its_vertex():
    """Values of an exact parabola in log10 of the keys: its vertex; at the grid's end, the end; a vertex
    beyond half a step, half a step."""
    keys = [10.0 ** (-k / 2) for k in range(6)]
    assert log_parabola_minimum({k: (np.log10(k) + 1.3) ** 2 for k in keys}) == pytest.approx(10**-1.3)
    assert log_parabola_minimum({k: np.log10(k) ** 2 for k in keys}) == 1.0
    flat = {k: 1.0 for k in keys} | {keys[2]: 0.0}
    assert log_parabola_minimum(flat) == pytest.approx(keys[2])
    skewed = {k: 5.0 for k in keys} | {keys[2]: 0.0, keys[3]: 0.0}
    assert log_parabola_minimum(skewed) in (pytest.approx(keys[2] / 10**0.25), pytest.approx(keys[3] * 10**0.25))


def test_the_registry_estimates_the_risk_for_white_noise_and_keeps_the_laplace_rule_otherwise():
    """A detector's noise record (white, of known variance) takes the risk estimate, deterministically; the same
    data declared noise-free too (the learned misfit is its noise); without the record (noise estimated from the
    data), the Laplace rule."""
    op = FocalStackOperator(TINY)
    truth = plane_lightfield(TINY, op.margin, TINY_DISPARITY, np.random.default_rng(2))
    recorded = add_noise(FocalStack(op.forward(truth), TINY, "matched"), NoiseModel(5e4, 2.0, seed=4))
    runs = [reconstruct(recorded, solver="tv").extra["reconstruction"]["history"] for _ in range(2)]
    assert runs[0]["settings"]["choice"] == "risk"
    assert runs[0]["settings"]["weight"] == runs[1]["settings"]["weight"]
    assert len(runs[0]["notes"]["risk_estimates"]) == len(RISK_WEIGHTS)
    noise_free = declare_noise(FocalStack(op.forward(truth), TINY, "matched"), 0.0)
    assert reconstruct(noise_free, solver="tv").extra["reconstruction"]["history"]["settings"]["choice"] == "risk"
    bare = FocalStack(recorded.data, TINY, "matched")
    assert reconstruct(bare, solver="tv").extra["reconstruction"]["history"]["settings"]["choice"] == "laplace"


def test_the_prior_chooses_its_spectrum_by_the_risk_for_white_noise_and_by_the_evidence_otherwise():
    """A stack with a detector's record (white noise) takes the exponent of least risk estimate, the same stack
    without it the least negative log evidence; each records why. An unknown rule is refused in one line."""
    op = FocalStackOperator(TINY)
    truth = plane_lightfield(TINY, op.margin, TINY_DISPARITY, np.random.default_rng(2))
    recorded = add_noise(FocalStack(op.forward(truth), TINY, "matched"), NoiseModel(5e4, 2.0, seed=4))
    notes = reconstruct(recorded, solver="prior").extra["reconstruction"]["history"]["notes"]
    risks = {float(e): r for e, r in notes["exponent_risk"].items()}
    assert notes["exponent_rule"] == "risk" and sorted(risks) == sorted(SPECTRAL_EXPONENTS)
    assert notes["spectral_exponent"] == min(risks, key=risks.get)
    bare = reconstruct(FocalStack(recorded.data, TINY, "matched"), solver="prior")
    bare_notes = bare.extra["reconstruction"]["history"]["notes"]
    evidence = {float(e): v for e, v in bare_notes["exponent_evidence"].items()}
    assert bare_notes["exponent_rule"] == "evidence" and not bare_notes["exponent_risk"]
    assert bare_notes["spectral_exponent"] == min(evidence, key=evidence.get)
    prob = problem(recorded)[1][0]
    with pytest.raises(FocalstackError, match="exponent rule must be one of evidence, risk"):
        fit_prior(prob.operator, prob.data, noise_variance=prob.noise_variance, exponent_rule="bayes")
