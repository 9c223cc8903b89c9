"""The Monte Carlo variance a render records per plane, against the spread of independent renders."""

import numpy as np
import pytest

from focalstack.noise import MC_VARIANCE_KEY
from focalstack.recon.weighting import plane_noise
from focalstack.render import pipeline


@pytest.mark.parametrize("spp", [1, 2, 64, 160])
def test_min_passes_splits_into_powers_of_two(spp):
    plan = pipeline.pass_plan(1000, spp, min_passes=2)
    assert sum(plan) == spp and all(n & (n - 1) == 0 for n in plan)
    assert len(plan) >= (2 if spp > 1 else 1)


def test_recorded_variance_is_the_spread_between_two_seeds(mi):
    """Oracle: two renders with other seeds; Var(S_a - S_b) = 2 Var(S) pixel by pixel."""
    from focalstack import scenes

    def render(seed):
        scene = scenes.load_scene("disks", ["render.spp=16", f"render.seed={seed}"], resolution=48, views=3)
        return pipeline.render_scene(scene, lightfield=False).stack

    a, b = render(1), render(2)
    spread = ((a.data.astype(float) - b.data) ** 2).mean(axis=(1, 2)) / 2
    recorded = (np.array(a.provenance[MC_VARIANCE_KEY]) + np.array(b.provenance[MC_VARIANCE_KEY])) / 2
    # 5 planes of 48^2 px: the spread is itself known to a few per cent; the pass estimate (1 dof per pixel) too.
    np.testing.assert_allclose(recorded, spread, rtol=0.15)
    # And the solvers' noise is what the render measured, not an estimate from the image.
    noise = plane_noise(a)
    assert noise.sources == ("monte-carlo",)
    np.testing.assert_allclose(noise.sigma**2, a.provenance[MC_VARIANCE_KEY], rtol=1e-12)
