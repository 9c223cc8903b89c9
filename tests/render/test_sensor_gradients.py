r"""Differentiable sensor parameters: Dr.Jit's automatic derivative of a rendered stack against finite differences.

The scene is a wall at depth ``Z`` whose emitted radiance is a linear ramp ``a + b X``
across the field of view (and far beyond the blur), so every sample's value depends
smoothly on the plane distances (no visibility edges, which plain AD misses). A ray
of pixel ``x`` on plane ``F`` from aperture point ``u`` meets the wall at
``X = -u (1 - Z/z) - x Z/F`` (``z`` the plane's focus distance), so the mean pixel
value is ``a - b x Z/F``. For a loss ``S = sum_x c_x m(x)`` with zero-sum weights
``c_x`` that gives the analytic oracle ``dS/dF = -S/F``.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import VARIANT, make_camera, scene_dict

from focalstack.errors import FocalstackError
from focalstack.render import pipeline

SPP, SEED, STEP = 256, 7, 2e-5  # STEP [m]: 2 % of F - f, well above float32 rounding of the loss


def ramp_wall(mi, depth, half_size=0.1, texels=256):
    """A square emitter facing the lens at ``depth`` [m] of radiance ``1 + 0.5 x/half_size`` (bilinear: exact)."""
    ramp = 1.0 + 0.5 * np.linspace(-1, 1, texels)
    tile = np.tile(ramp, (texels, 1)).astype(np.float32)
    to_world = (mi.ScalarTransform4f().translate([0, 0, depth]).rotate([0, 1, 0], 180)
                .scale([half_size, half_size, 1]))
    return {"type": "rectangle", "to_world": to_world, "bsdf": {"type": "diffuse", "reflectance": 0.0},
            "emitter": {"type": "area", "radiance": {"type": "bitmap", "bitmap": mi.Bitmap(tile[..., None]),
                                                     "raw": True, "filter_type": "bilinear"}}}


def test_plane_distance_gradient_matches_finite_difference_and_the_ramp(mi):
    import drjit as dr

    # A 1 mm aperture keeps the aperture term (zero mean, but per-sample noise) near the signal.
    camera = make_camera((0.0505, 0.0515), diameter=0.001, pitch=100e-6, resolution=8)
    scene = pipeline.load(scene_dict(pipeline.stack_sensor(camera, VARIANT), ramp_wall(mi, 1.0)))
    params = mi.traverse(scene)
    key = "sensor.distances"
    n = camera.resolution[1]
    columns = np.arange(n) - (n - 1) / 2  # zero-sum weights c_x, the same on both planes
    weights = np.broadcast_to(np.tile(columns, camera.n_planes), (n, camera.n_planes * n))[..., None]
    pattern = mi.TensorXf(weights.astype(np.float32))
    start = params[key].numpy().copy()

    dr.enable_grad(params[key])
    params.update()
    # seed_grad is the seed of the differentiated render: the finite differences use the same samples.
    image = mi.render(scene, params=params, spp=SPP, seed=SEED + 1, seed_grad=SEED)
    dr.backward(dr.sum(image * pattern, axis=None))
    gradient = dr.grad(params[key]).numpy()

    def loss(distances):
        params[key] = mi.Float64(distances)
        params.update()
        return float(np.sum(np.array(mi.render(scene, spp=SPP, seed=SEED), dtype=np.float64) * weights))

    for plane in range(camera.n_planes):
        step = np.zeros_like(start)
        step[plane] = STEP
        finite = (loss(start + step) - loss(start - step)) / (2 * STEP)
        assert gradient[plane] == pytest.approx(finite, rel=0.01)  # same samples: rounding and O(h^2) only
        # The analytic ramp: dS/dF = -S/F, within the Monte Carlo noise of the aperture term.
        plane_weights = np.zeros_like(weights)
        plane_weights[:, plane * n:(plane + 1) * n] = weights[:, plane * n:(plane + 1) * n]
        image = np.array(mi.render(scene, spp=SPP, seed=SEED), dtype=np.float64)
        assert abs(gradient[plane]) > 0
        assert -np.sum(image * plane_weights) / start[plane] == pytest.approx(gradient[plane], rel=0.03)


def test_traverse_exposes_the_geometry_and_parameters_changed_checks_it(mi):
    camera = make_camera((0.051, 0.0515))
    scene = pipeline.load(scene_dict(pipeline.stack_sensor(camera, VARIANT), background=1.0))
    params = mi.traverse(scene.sensors()[0])
    for name, value in (("distances", camera.plane_distances), ("focal_length", [camera.focal_length]),
                        ("aperture_diameter", [camera.aperture_diameter])):
        assert np.array_equal(params[name].numpy(), value)
        assert params.flags(name) & mi.ParamFlags.NonDifferentiable == 0
    params["distances"] = mi.Float64([0.0515, 0.051])
    with pytest.raises(FocalstackError, match="strictly increasing"):
        params.update()


def sensor_description(mi, sensor):
    if sensor == "ranging_pair":
        import tomllib

        from focalstack.ranging.model import RangingSetup
        from focalstack.render.ranging_trace import scene_dict as ranging_scene
        from focalstack.scenes import scene_path

        setup = RangingSetup.from_scene(tomllib.loads(scene_path("ranging").read_text()))
        return ranging_scene(setup, 1.0, spp=1)["sensor"]
    camera = make_camera((0.051, 0.0515), resolution=8)
    if sensor == "focalstack":
        return pipeline.stack_sensor(camera, VARIANT)
    return pipeline.lightfield_sensor(camera, VARIANT)


@pytest.mark.parametrize("sensor", ["focalstack", "lightfield", "ranging_pair"])
def test_particle_tracer_methods_are_refused_by_name(mi, sensor):
    plugin = pipeline.load(scene_dict(sensor_description(mi, sensor), background=1.0)).sensors()[0]
    it = mi.Interaction3f()
    with pytest.raises(FocalstackError, match=f"{sensor} sensor: sample_direction is not supported"):
        plugin.sample_direction(it, mi.Point2f(0.5, 0.5))
    with pytest.raises(FocalstackError, match=f"{sensor} sensor: pdf_direction is not supported"):
        plugin.pdf_direction(it, mi.DirectionSample3f())


def test_a_particle_tracer_render_names_the_sensor(mi):
    """Mitsuba wraps the plugin's error; the cause is our one-line refusal, not an obscure failure."""
    scene = scene_dict(sensor_description(mi, "focalstack"), background=1.0) | {"integrator": {"type": "ptracer"}}
    with pytest.raises(Exception) as error:
        mi.render(pipeline.load(scene), spp=1)
    causes = []
    cause = error.value
    while cause is not None:
        causes.append(cause)
        cause = cause.__cause__
    assert any(isinstance(c, FocalstackError) and "focalstack sensor: sample_direction is not supported" in str(c)
               for c in causes)


@pytest.mark.parametrize("sensor, changes", [
    ("focalstack", {"distances": [0.0508, 0.0512], "focal_length": 0.0495, "aperture_diameter": 0.006}),
    ("lightfield", {"distance": 0.0512, "focal_length": 0.0495}),
    ("ranging_pair", {"front_distance": 0.205, "back_distance": 0.215, "focal_length": 0.198,
                      "aperture_diameter": 0.02}),
])
def test_traversed_geometry_renders_as_a_sensor_built_with_it(mi, sensor, changes):
    """``parameters_changed`` rederives everything: the updated sensor renders bit for bit as a fresh one."""
    description = sensor_description(mi, sensor)
    scene = pipeline.load(scene_dict(description, ramp_wall(mi, 1.0)))
    params = mi.traverse(scene)
    for name, value in changes.items():
        params[f"sensor.{name}"] = mi.Float64(np.atleast_1d(value))
    params.update()
    fresh = description | {name: (", ".join(map(str, value)) if isinstance(value, list) else value)
                           for name, value in changes.items()}
    reference = pipeline.load(scene_dict(fresh, ramp_wall(mi, 1.0)))
    before = np.array(mi.render(pipeline.load(scene_dict(description, ramp_wall(mi, 1.0))), spp=4, seed=3))
    updated, rebuilt = (np.array(mi.render(s, spp=4, seed=3)) for s in (scene, reference))
    assert np.array_equal(updated, rebuilt)
    assert not np.array_equal(updated, before)
