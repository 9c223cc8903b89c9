"""The ray-traced depth truth of the central view against the disks scene's analytic geometry."""

import numpy as np
import pytest

from focalstack import scenes
from focalstack.files import disparity_of_depth
from focalstack.render import pipeline


def analytic_depth(scene) -> tuple[np.ndarray, np.ndarray]:
    """Z of the first disk on each pixel's central ray, and how far (relative) that pixel lies from a disk edge.

    Stored pixel centre ``(x, y)`` [m] on the reference plane sends the pinhole ray ``u = v = 0`` through the
    camera-frame points ``(-x z/F_ref, -y z/F_ref, z)`` (``DESIGN.md`` section 2), that is scene-frame
    ``(x z/F_ref, -y z/F_ref)`` at distance ``z`` (the scene's ``x`` is the world's ``-x``).
    """
    camera = scene.camera
    n_y, n_x = camera.resolution
    y, x = np.meshgrid((np.arange(n_y) - (n_y - 1) / 2) * camera.pixel_pitch,
                       (np.arange(n_x) - (n_x - 1) / 2) * camera.pixel_pitch, indexing="ij")
    depth = np.full(camera.resolution, np.inf)
    margin = np.full(camera.resolution, np.inf)
    for disk in sorted(scene.objects["disks"], key=lambda d: -d["distance"]):  # the nearest disk last: in front
        z, (cx, cy), r = disk["distance"], disk["center"], disk["radius"]
        sx, sy = x * z / camera.reference_distance, -y * z / camera.reference_distance
        edge = np.hypot(sx - cx, sy - cy) / r - 1
        depth = np.where(edge <= 0, z, depth)
        margin = np.minimum(margin, np.abs(edge))
    return depth, margin


@pytest.mark.parametrize("overrides", [[], ["disks.0.distance=0.5", "disks.1.radius=0.012"]])
def test_the_depth_of_the_disks_is_their_distance(mi, overrides):
    scene = scenes.load_scene("disks", ["render.spp=1", *overrides], resolution=40, views=3)
    result = pipeline.render_scene(scene, lightfield=False)
    truth = result.depth
    expected, edge = analytic_depth(scene)
    clear = edge > 1e-4  # pixel centres on a disk's rim may round either way in float32
    assert clear.mean() > 0.95
    hit = np.isfinite(expected) & clear
    assert hit.sum() > 300 and (np.isinf(expected) & clear).sum() > 100
    np.testing.assert_array_equal(np.isinf(truth.depth[clear]), np.isinf(expected[clear]))
    np.testing.assert_allclose(truth.depth[hit], expected[hit], rtol=2e-7)  # float32 ray arithmetic
    np.testing.assert_allclose(truth.disparity[hit], disparity_of_depth(scene.camera, expected[hit]), atol=1e-5)
    assert truth.camera == scene.camera
    made = truth.provenance
    assert made["render_id"] == result.stack.provenance["render_id"] and made["rays_per_pixel"] == 1
    assert "ray cast" in made["method"]
    again = pipeline.render_scene(scene, lightfield=False).depth  # deterministic: no sampling
    assert np.array_equal(again.depth, truth.depth)
