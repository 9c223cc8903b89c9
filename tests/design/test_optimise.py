"""Optimised plane placement and the fewest planes for a target, on a small model."""

import json

import numpy as np
import pytest
from test_expected_error import small_camera

from focalstack.cli import main
from focalstack.design.expected_error import DepthPrior, ScenePrior, design_camera
from focalstack.design.optimise import (
    distances_of,
    distinct_image_gap,
    image_range,
    optimise_planes,
    parameters_of,
    planes_for_target,
)
from focalstack.design.sampling import MIN_BLUR_SEPARATION_PX, check_design
from focalstack.errors import FocalstackError

SMALL = ["--near", "0.3", "--far", "3", "--focal-length", "0.05", "--aperture", "0.006", "--pixel-pitch", "60e-6",
         "--resolution", "16", "--views", "3"]


def test_parameters_round_trip_and_constraints():
    low, high, gap = 0.050, 0.060, 1e-4
    d = np.array([0.0512, 0.0530, 0.0560, 0.0599])
    free = high - low - 3 * gap
    np.testing.assert_allclose(distances_of(parameters_of(d, low, high, gap), low, free, gap), d, atol=1e-15)
    for t in np.random.default_rng(0).normal(size=(50, 5)) * 5:
        x = distances_of(t, low, free, gap)
        assert low <= x[0] and x[-1] <= high and np.all(np.diff(x) >= gap * (1 - 1e-9))


def test_optimum_no_worse_than_the_rule_and_feasible():
    cam = small_camera()
    result = optimise_planes(cam, 3, photons=1000, min_gap=2e-4, max_evaluations=60)
    low, high = image_range(cam)
    assert result.optimised.max_re <= result.rule.max_re * (1 + 1e-12)
    d = result.distances
    assert low <= d[0] and d[-1] <= high and np.all(np.diff(d) >= 2e-4 * (1 - 1e-9))


def test_the_distinct_image_gap_keeps_every_pair_apart():
    """Any design whose neighbours are at least the gap apart, anywhere in the image range, has no two planes
    the design check calls the same image; at the near end of the range a pair at the gap is just past the
    bound, by the pair's ratio of distances (the blur gap is D gap / (dx F_first) there)."""
    cam = small_camera()
    gap = distinct_image_gap(cam)
    low, high = image_range(cam)
    free = high - low - 3 * gap
    for t in np.random.default_rng(1).normal(size=(200, 5)) * 4:
        d = distances_of(t, low, free, gap)
        assert not [m for m in check_design(design_camera(cam, d), warn=False) if "same image" in m]
    pair = design_camera(cam, [high - gap, high])
    blur = pair.shears * pair.aperture_diameter / pair.pixel_pitch
    assert abs(blur[1] - blur[0]) == pytest.approx(MIN_BLUR_SEPARATION_PX * high / (high - gap), rel=1e-9)


def test_the_default_gap_is_the_distinct_image_gap():
    """Without ``min_gap`` the optimum keeps its planes the distinct-image gap apart and records that gap; a
    lower gap given is the user's (a duplicated focus is theirs to ask for)."""
    cam = small_camera()
    prior = ScenePrior(DepthPrior.from_histogram(np.array([0.5]), np.array([1.0])))
    result = optimise_planes(cam, 3, prior, photons=300, max_evaluations=60)
    assert result.constraints["min_gap"] == pytest.approx(distinct_image_gap(cam))
    assert np.diff(result.distances).min() >= distinct_image_gap(cam) * (1 - 1e-9)
    given = optimise_planes(cam, 3, prior, photons=300, min_gap=1e-6, max_evaluations=10)
    assert given.constraints["min_gap"] == pytest.approx(1e-6)


def test_a_spiked_prior_pulls_the_planes_to_its_depth():
    """All the scene at 0.5 m: the optimised design puts its planes closer to that depth's image than the rule."""
    cam = small_camera()
    prior = ScenePrior(DepthPrior.from_histogram(np.array([0.5]), np.array([1.0])))
    result = optimise_planes(cam, 3, prior, photons=300, max_evaluations=80)
    target = 1 / (1 / 0.05 - 1 / 0.5)
    assert np.abs(result.distances - target).mean() < np.abs(result.rule_distances - target).mean()
    assert result.optimised.max_re < result.rule.max_re


def test_target_gives_the_smallest_count():
    cam = small_camera()
    answer = planes_for_target(cam, 0.06, photons=1000, max_planes=3, max_evaluations=30)
    assert answer.counts == [1, 2, 3]
    assert answer.optimised_max_re[answer.n_planes - 1] <= 0.06
    assert all(r > 0.06 for r in answer.optimised_max_re[:answer.n_planes - 1])
    with pytest.raises(FocalstackError, match="no design"):
        planes_for_target(cam, 1e-4, photons=1000, max_planes=2, max_evaluations=10)


def test_cli_optimise_json_and_plot(tmp_path, capsys):
    plot = tmp_path / "opt.png"
    assert main(["design", *SMALL, "--planes", "2", "--optimise", "--json", "--plot", str(plot)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out["distances"]) == 2 and out["predicted"]["max_re"] <= out["rule_predicted"]["max_re"]
    assert plot.read_bytes()[:4] == b"\x89PNG"


def test_cli_predict_from_depth_file(tmp_path, capsys):
    depths = tmp_path / "d.txt"
    depths.write_text("0.5 1\n1.5 2\n")
    assert main(["design", *SMALL, "--planes", "3", "--predict", "--depths", str(depths), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["rule"] == "fourier" and 0 < out["predicted"]["max_re"] < 1


@pytest.mark.parametrize("extra, message", [
    (["--planes", "3", "--optimise", "--target-re", "0.1"], "not both"),
    (["--target-re", "1e-5", "--max-planes", "1"], "no design"),
    (["--planes", "60", "--optimise", "--min-gap", "1e-3"], "do not fit"),
    (["--planes", "3", "--optimise", "--depths", "{tmp}/far.txt"], "outside the working range"),
    (["--planes", "3", "--optimise", "--depths", "{tmp}/missing.txt"], "no such depth file"),
])
def test_cli_bad_input_is_one_line(extra, message, tmp_path, capsys):
    (tmp_path / "far.txt").write_text("10\n20\n")
    args = ["design", *SMALL, *[a.replace("{tmp}", str(tmp_path)) for a in extra]]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0] and err[0].startswith("focalstack: error:")


def test_cli_from_stack(tmp_path, capsys):
    """A pilot stack gives the camera and the prior (its layer weights learned by empirical Bayes)."""
    from focalstack.files import FocalStack, write_stack
    from focalstack.noise import declare_noise
    from focalstack.recon.operators import FocalStackOperator

    cam = small_camera(n_planes=3, resolution=16)
    op = FocalStackOperator(cam)
    rng = np.random.default_rng(0)
    lf = np.zeros(op.shape_in)
    lf[:] = 1 + 0.5 * (rng.random(op.shape_in[2:]) > 0.5)   # one Lambertian layer at the reference plane
    data = op.forward(lf) + rng.normal(0, 1e-3, op.shape_out)
    stack = declare_noise(FocalStack(data.astype(np.float32), cam, "matched"), np.full(3, 1e-3))
    write_stack(tmp_path / "pilot.exr", stack)
    assert main(["design", "--from-stack", str(tmp_path / "pilot.exr"), "--planes", "3", "--optimise",
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["prior"]["depth"] == "pilot stack" and out["predicted"]["max_re"] <= out["rule_predicted"]["max_re"]
