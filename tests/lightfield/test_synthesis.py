"""Synthetic focal stacks ``S = W A L`` of analytic light fields (textured planes, see test_products)."""

import numpy as np
import pytest
from test_products import CAMERA, planar_lightfield

from focalstack.camera import Camera
from focalstack.errors import FocalstackError
from focalstack.files import LightField
from focalstack.lightfield import synthesis
from focalstack.noise import NoiseModel
from focalstack.placement import place_planes


def test_synthesized_stack_of_a_uniform_scene_is_the_weights():
    cam = CAMERA
    margin = 12
    uniform = LightField(np.ones((*cam.views, 40 + 2 * margin, 48 + 2 * margin)) * cam.open_cells[..., None, None],
                         cam, margin)
    stack = synthesis.synthesize_stack(uniform)
    assert stack.grid == "matched" and stack.camera == cam
    np.testing.assert_allclose(stack.data, cam.weights[:, None, None] * np.ones((1, 40, 48)), rtol=1e-10)
    assert stack.extra["synth"]["boundary"]["unexplained_border_px"] == 0


def test_synthesized_planes_focus_where_they_should():
    """A plane at the focus distance of stack plane 1 is sharpest on plane 1 (after dividing by w_1)."""
    lf = planar_lightfield(CAMERA, float(CAMERA.focus_distances[0]), margin=10)
    stack = synthesis.synthesize_stack(lf)
    contrast = [np.var(s / w) for s, w in zip(stack.data, CAMERA.weights)]
    assert int(np.argmax(contrast)) == 0


def test_synthesis_planes_by_rule_keep_the_slice_angles():
    lf_camera = CAMERA
    cam, record = synthesis.synthesis_planes(lf_camera, 4, rule="uniform", layers=2)
    rule = place_planes(0.05, 0.5, 3.0, 4, rule="uniform").distances
    assert cam.reference_distance == lf_camera.reference_distance == cam.plane_distances[-1]
    np.testing.assert_allclose(cam.plane_distances / cam.plane_distances[-1], rule / rule[-1], rtol=1e-12)
    assert record["scale"] == pytest.approx(lf_camera.reference_distance / rule[-1])
    assert all(p.layers == 2 for p in cam.planes[:-1])
    same, _ = synthesis.synthesis_planes(lf_camera, 3)  # the light field's own Fourier design: no scaling
    np.testing.assert_allclose(same.plane_distances, lf_camera.plane_distances, rtol=1e-12)


def test_synthesis_with_noise_and_bad_planes():
    lf = planar_lightfield(CAMERA, 1.0, margin=2)
    noisy = synthesis.synthesize_stack(lf, planes=[0.052, CAMERA.reference_distance], noise=NoiseModel(1e3, 2.0, 9))
    assert noisy.camera.n_planes == 2 and noisy.extra["noise"]["photons"] == 1e3
    assert noisy.extra["synth"]["boundary"]["unexplained_border_px"] > 0
    with pytest.raises(FocalstackError, match="reference plane"):
        synthesis.synthesize_stack(lf, planes=[0.052, 0.053])
    no_range = Camera(0.05, 0.005, 20e-6, (40, 48), CAMERA.planes, views=(5, 5))
    with pytest.raises(FocalstackError, match="working range"):
        synthesis.synthesis_planes(no_range, 4)
