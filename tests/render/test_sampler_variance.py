"""The pipeline's sampler: the spread of its passes predicts the error against a high-spp reference.

The weighting divides each plane's residual by the Monte Carlo variance the render records
(``mc_variance``, ``mc_variance_per_view``), which is the spread of independently seeded passes
(:func:`focalstack.render.pipeline.render_passes`). That holds only for a sampler whose passes
are independent and unbiased (issue 21: ``stratified`` and ``ldsampler`` passes under-predict the
error by 15-70 % at some pass sizes). Oracle: a reference of many more samples, its own
variance subtracted.
"""

import numpy as np
import pytest

from focalstack import scenes
from focalstack.render import pipeline


def error_over_predicted(mi, sensor_dict, scene, to_array, *, spp=4, passes=8, reference_spp=256):
    """Mean squared error of the passes' mean against the reference over the mean predicted variance."""
    mi_scene = pipeline.load(scenes.mitsuba_scene(scene, sensor_dict))
    sensor = mi_scene.sensors()[0]
    seed = scene.render.seed
    films = np.stack([to_array(np.array(mi.render(mi_scene, sensor=sensor, spp=spp, seed=pipeline.pass_seed(seed, 0, k)),
                                        dtype=np.float64)) for k in range(passes)])
    plan = pipeline.render_passes(mi_scene, sensor, reference_spp, seed, 7, min_passes=8)
    reference, reference_var = to_array(plan.image), to_array(plan.variance)
    predicted = films.var(axis=0, ddof=1) / passes
    error = (films.mean(axis=0) - reference) ** 2 - reference_var
    return float(error.mean() / predicted.mean())


@pytest.mark.parametrize("what", ["stack", "lightfield"])
def test_pass_spread_predicts_the_error(mi, what):
    scene = scenes.load_scene("disks", resolution=32, views=3)
    camera, settings = scene.camera, scene.render
    if what == "stack":
        sensor = pipeline.stack_sensor(camera, settings.variant, grid=settings.grid, aperture=settings.aperture)
        to_array = lambda image: pipeline.film_to_stack(image, camera).astype(np.float64)  # noqa: E731
    else:
        sensor = pipeline.lightfield_sensor(camera, settings.variant, margin=settings.margin)
        to_array = lambda image: pipeline.film_to_lightfield(  # noqa: E731
            image, camera, settings.margin)[camera.open_cells].astype(np.float64)
    assert sensor["sampler"] == {"type": pipeline.SAMPLER}
    ratio = error_over_predicted(mi, sensor, scene, to_array)
    # The bench's bound for a default sampler: the weighting's variance is right to 20 %.
    assert 0.8 < ratio < 1.2, f"{pipeline.SAMPLER}: error / predicted variance = {ratio:.3f}"
