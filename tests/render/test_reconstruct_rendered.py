"""Reconstructions of a ray-traced stack (Mitsuba), scored against the ray-traced light field.

The stack is rendered on the physical grid, so resampling, the continuous aperture against its
cells and Monte Carlo noise all separate it from the analytic model the solvers invert.
"""

import pytest

from focalstack.recon.metrics import score_lightfield
from focalstack.recon.reconstruct import reconstruct, trivial_lightfield
from focalstack.render import pipeline


@pytest.fixture(scope="module")
def rendered():
    from focalstack import render, scenes

    render.set_variant("llvm_ad_mono")
    scene = scenes.load_scene("disks", ["render.spp=32", "render.seed=5"], resolution=64, views=7)
    out = pipeline.render_scene(scene)
    trivial = score_lightfield(trivial_lightfield(out.stack, margin=out.lightfield.margin), out.lightfield)
    return out.stack, out.lightfield, trivial["max_re"]


#: Largest max RE as a fraction of the trivial light field's (every view = S_ref / w_ref).
FACTORS = {"tv": 0.3, "prior": 0.3, "direct": 0.4, "layers": 0.4, "fista": 0.4, "gd": 0.4}


@pytest.mark.parametrize("solver", sorted(FACTORS))
def test_every_solver_beats_the_trivial_light_field(rendered, solver):
    stack, truth, trivial = rendered
    score = score_lightfield(reconstruct(stack, solver=solver), truth)["max_re"]
    assert score < FACTORS[solver] * trivial, (score, trivial)


def test_weighting_by_noise_uses_the_transparent_planes(rendered):
    """Unweighted, the opaque plane (w = 0.91) drowns the four transparent ones (w = 0.03): gd's 25 steps
    then stay near the trivial answer; weighted by the noise the render measured they do not."""
    stack, truth, trivial = rendered
    assert stack.provenance["mc_variance"]
    scores = {w: score_lightfield(reconstruct(stack, solver="gd", weighting=w), truth)["max_re"]
              for w in ("none", "paper", "noise")}
    assert scores["none"] > 0.7 * trivial
    assert scores["paper"] < 0.4 * trivial and scores["noise"] < 0.4 * trivial, scores


def test_the_prior_finds_the_rendered_scene_inside_its_model(rendered):
    """No misfit warning: the learned noise scale stays near the Monte Carlo noise the render measured."""
    stack, truth, _ = rendered
    notes = reconstruct(stack, solver="prior").extra["reconstruction"]["history"]["notes"]
    assert 0.2 < notes["noise_scale"] < 3 and not notes["warnings"]


def test_tv_keeps_the_edges_the_prior_blurs(rendered):
    """The disks' sharp ring edges: the prior (a Wiener filter) loses the frequencies every plane sees
    defocused; total variation on its layers restores them (measured: 28.5 dB against 26.8 dB, max RE 0.023
    against 0.027, both through the aperture disc the stack was rendered with)."""
    stack, truth, _ = rendered
    tv = score_lightfield(reconstruct(stack, solver="tv"), truth)
    prior = score_lightfield(reconstruct(stack, solver="prior"), truth)
    assert tv["psnr"] > prior["psnr"] + 0.5, (tv["psnr"], prior["psnr"])
    assert tv["max_re"] < prior["max_re"], (tv["max_re"], prior["max_re"])
