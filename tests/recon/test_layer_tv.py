"""Total variation on the disparity layers: its gradient operator and its options (the edges it keeps on a
ray-traced stack are tested in tests/render/test_reconstruct_rendered.py)."""

import numpy as np
from test_reconstruct import CAMERA, PLANE_DISPARITY, plane_lightfield

from focalstack.files import FocalStack
from focalstack.noise import NoiseModel, add_noise
from focalstack.recon.layer_tv import LayerGradient
from focalstack.recon.linop import dot_test
from focalstack.recon.operators import FocalStackOperator
from focalstack.recon.reconstruct import reconstruct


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


def test_a_given_weight_is_used_and_recorded():
    op = FocalStackOperator(CAMERA)
    truth = plane_lightfield(CAMERA, op.margin, PLANE_DISPARITY, np.random.default_rng(2))
    stack = add_noise(FocalStack(op.forward(truth), CAMERA, "matched"), NoiseModel(5e4, 2.0, seed=4))
    rec = reconstruct(stack, solver="tv", lambda_=0.03, iterations=2)
    history = rec.extra["reconstruction"]["history"]
    assert history["settings"]["choice"] == "given" and history["settings"]["weight"] == 0.03
    assert history["notes"]["weight_trials"] == [] and len(history["residual"]) == 2
