"""Optimised plane placement and the fewest planes for a target, on a small model."""

import json
from dataclasses import replace

import numpy as np
import pytest
from test_expected_error import small_camera

from focalstack.cli import main
from focalstack.design.expected_error import DepthPrior, ScenePrior, design_camera
from focalstack.design.optimise import (
    distances_jacobian,
    distances_of,
    distinct_image_gap,
    image_range,
    optimise_design,
    optimise_planes,
    parameters_of,
    planes_for_target,
    predict,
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


def test_cli_from_a_constant_or_black_stack(tmp_path, capsys):
    """A stack from elsewhere with no content (constant, no noise record) still designs, the pilot fit's warning in
    one line, as ``recon`` prints it; a black one is refused in one line, exit 2."""
    from focalstack.files import FocalStack, write_stack

    cam = small_camera(n_planes=3, resolution=16)
    for name, value in (("constant", 0.4), ("black", 0.0)):
        data = np.full((3, 16, 16), value, dtype=np.float32) * cam.weights[:, None, None].astype(np.float32)
        write_stack(tmp_path / f"{name}.exr", FocalStack(data, cam, "matched"))
    assert main(["design", "--from-stack", str(tmp_path / "constant.exr"), "--planes", "2", "--optimise",
                 "--json"]) == 0
    captured = capsys.readouterr()
    assert 0 < json.loads(captured.out)["predicted"]["max_re"] < 1
    assert all(line.startswith(("focalstack: warning: ", "design (")) for line in captured.err.strip().splitlines())
    assert main(["design", "--from-stack", str(tmp_path / "black.exr"), "--planes", "2", "--optimise"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "black" in err[0]


def test_the_parameters_jacobian_is_the_derivative_of_the_distances():
    low, high, gap = 0.050, 0.060, 1e-4
    free = high - low - 3 * gap
    t = np.random.default_rng(2).normal(size=5)
    step = 1e-6
    oracle = np.stack([(distances_of(t + e, low, free, gap) - distances_of(t - e, low, free, gap)) / (2 * step)
                       for e in np.eye(5) * step], axis=1)
    np.testing.assert_allclose(distances_jacobian(t, free), oracle, atol=1e-12)


def test_no_random_feasible_design_beats_the_optimum():
    """The gradient search's design against 60 random feasible designs of the same constraints (the search space
    sampled, an oracle of the optimiser's own claim): none has a lower predicted max RE."""
    cam = small_camera()
    prior = ScenePrior(DepthPrior.from_histogram(np.array([0.4, 0.5, 2.0]), np.array([1.0, 2.0, 1.0])))
    result = optimise_planes(cam, 3, prior, photons=300, min_gap=2e-4)
    low, high = image_range(cam)
    free = high - low - 2 * 2e-4
    rng = np.random.default_rng(5)
    sampled = [predict(cam, distances_of(t, low, free, 2e-4), prior, photons=300).max_re
               for t in rng.normal(size=(60, 4)) * 2]
    assert result.optimised.max_re <= min(sampled)
    assert result.optimised.max_re < result.rule.max_re


def test_the_layer_search_takes_the_best_count():
    """``layer_counts``: each count of graphene layers per transparent plane is the optimum of its own search (the
    same as ``optimise_planes`` at that count), and the chosen one is the lowest; at 300 photons the front planes
    gain from more light: two layers beat one."""
    cam = small_camera()
    search = optimise_design(cam, 3, photons=300, layer_counts=(1, 2), max_evaluations=20)
    assert [t["layers"] for t in search.trials] == [1, 2]
    for t in search.trials:
        alone = optimise_planes(cam, 3, photons=300, layers=t["layers"], max_evaluations=20)
        assert t["max_re"] == pytest.approx(alone.optimised.max_re, rel=1e-12)
    assert search.trials[1]["max_re"] < search.trials[0]["max_re"] and search.layers == 2
    assert search.best.optimised.max_re == min(t["max_re"] for t in search.trials)


@pytest.mark.slow
def test_the_aperture_search_against_a_scan():
    """``aperture_range``: the bounded search's aperture against a scan of nine apertures over the range (each
    optimised alone, with the photon budget of the same exposure, P (D/D0)^2): within 2 % of the scan's best."""
    cam = small_camera()
    search = optimise_design(cam, 3, photons=300, aperture_range=(0.003, 0.009), max_evaluations=30)
    assert 0.003 <= search.aperture_diameter <= 0.009
    assert search.photons == pytest.approx(300 * (search.aperture_diameter / 0.006) ** 2)
    scan = [optimise_planes(replace(cam, aperture_diameter=d, du=None), 3, photons=300 * (d / 0.006) ** 2,
                            max_evaluations=30).optimised.max_re for d in np.linspace(0.003, 0.009, 9)]
    assert search.best.optimised.max_re <= min(scan) * 1.02


def test_cli_search_of_layers_and_aperture(capsys):
    args = ["design", *SMALL, "--planes", "2", "--optimise", "--max-layers", "2", "--json"]
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["layers"] in (1, 2) and len(out["search"]) == 2 and out["aperture_diameter"] == pytest.approx(0.006)
    for extra, message in ((["--max-layers", "2"], "choices of --optimise"),
                           (["--target-re", "0.1", "--aperture-range", "0.004", "0.008"], "choices of --optimise"),
                           (["--optimise", "--max-layers", "2", "--layers", "3"], "not both"),
                           (["--optimise", "--aperture-range", "0.008", "0.004"], "increasing")):
        assert main(["design", *SMALL, "--planes", "2", *extra]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0]


def test_apertures_where_the_planes_do_not_fit_are_skipped_and_none_is_refused():
    """Each aperture takes its own distinct-image gap (wider for a smaller aperture): where the planes do not fit
    the trial is recorded without a score; when they fit at none the search refuses in one line. A given
    ``--layers`` count is the one searched with the aperture."""
    cam = small_camera()
    with pytest.raises(FocalstackError, match="fit at no aperture"):
        optimise_design(cam, 3, photons=300, aperture_range=(1e-4, 2e-4))
    search = optimise_design(cam, 3, photons=300, layer_counts=(3,), aperture_range=(2e-4, 0.006),
                             max_evaluations=8)
    skipped = [t for t in search.trials if t["max_re"] is None]
    assert skipped and all(t["aperture_diameter"] < 0.003 for t in skipped)
    assert {t["layers"] for t in search.trials} == {3} and search.layers == 3


@pytest.mark.parametrize("extra, stage", [(["--planes", "2", "--optimise"], "design (2 planes): "),
                                          (["--planes", "2", "--optimise", "--max-layers", "2"],
                                           "design (2 planes, layers and aperture): 2 trials"),
                                          (["--target-re", "0.2", "--max-planes", "2"],
                                           "design (planes for the target): ")])
def test_cli_searches_report_their_stage_and_quiet_silences_it(extra, stage, capsys):
    """Into a pipe each search prints one line when its stage ends; ``-q`` prints nothing; a search that fails
    leaves its error's one line alone (the bad-input test above)."""
    assert main(["design", *SMALL, *extra, "--json"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(stage) and " in " in err[0]
    assert main(["design", "-q", *SMALL, *extra, "--json"]) == 0
    assert capsys.readouterr().err == ""
    assert main(["design", *SMALL, "--planes", "3", "--optimise", "--aperture-range", "1e-4", "2e-4"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "fit at no aperture" in err[0]
