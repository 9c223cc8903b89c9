"""The ground truth's own spp (``render --lightfield-spp``) and its Monte Carlo noise floor.

The oracle throughout is the measured spread of independent renders: two light fields of
one scene with different seeds differ by pure noise, computed here straight from the
pixels (refocused with the sweep operator, or per view), not through the function under test.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from focalstack import scenes
from focalstack.cli import main
from focalstack.files import read_lightfield, read_stack
from focalstack.recon.metrics import refocusing_images, sweep_depths, truth_noise_floor
from focalstack.render import pipeline

SMALL = ["--resolution", "24", "--views", "3", "--spp", "4", "--quiet"]


def run(capsys, *args):
    status = main(list(args))
    out, err = capsys.readouterr()
    return status, out, err


def measured_floor(a, b):
    """Max over the sweep of ||F_p (a - b)|| / (sqrt 2 ||F_p b||), and the worst view's PSNR of (a - b) / sqrt 2."""
    cam, m = b.camera, b.margin
    depths = sweep_depths(cam)
    diff = refocusing_images(a.data.astype(np.float64) - b.data, cam, depths=depths, margin=m)
    ref = refocusing_images(b.data, cam, depths=depths, margin=m)
    re = np.sqrt((diff**2).sum(axis=(1, 2)) / 2) / np.sqrt((ref**2).sum(axis=(1, 2)))
    views_a, views_b = a.interior()[cam.open_cells].astype(np.float64), b.interior()[cam.open_cells]
    mse = ((views_a - views_b) ** 2).mean(axis=(1, 2)) / 2
    psnr = 10 * np.log10(float(views_b.max() - views_b.min()) ** 2 / mse)
    return float(re.max()), float(psnr.min())


@pytest.mark.parametrize("targets, binding", [(["--truth-re-target", "0.01", "--truth-psnr-target", "20"], "RE"),
                                              (["--truth-re-target", "0.05", "--truth-psnr-target", "32"], "PSNR")])
def test_auto_lightfield_spp_meets_the_truth_floor_and_is_recorded(tmp_path, capsys, mi, targets, binding):
    status, out, _ = run(capsys, "render", "disks", "--out", str(tmp_path / "a"), "--seed", "1", *SMALL, *targets)
    assert status == 0, out
    first = read_lightfield(tmp_path / "a" / "lightfield.exr")
    record = first.provenance["sampling"]["lightfield"]
    spp = record["spp"]
    assert record["spp_rule"] == "auto" and first.provenance["spp"] == spp and spp < record["spp_cap"]
    assert read_stack(tmp_path / "a" / "stack.exr").provenance["spp"] == 4  # the stack keeps --spp
    assert record["binding"] == f"the {binding} floor" and record["pilot_spp"] == 1
    re_target, psnr_target = record["re_target"], record["psnr_target_db"]
    assert f"light-field spp {spp}: pilot 2 x 1 spp in" in out
    # A second render at that spp with another seed: the spread of the two is the truth's noise.
    status, out, _ = run(capsys, "render", "disks", "--out", str(tmp_path / "b"), "--seed", "2", *SMALL,
                         "--lightfield-spp", str(spp))
    assert status == 0, out
    second = read_lightfield(tmp_path / "b" / "lightfield.exr")
    assert second.provenance["sampling"]["lightfield"] == {"spp": spp, "spp_rule": "--lightfield-spp"}
    re, psnr = measured_floor(first, second)
    if binding == "RE":  # within the sampling error of 576-pixel estimates (pilot and check)
        assert 0.8 * re_target < re < 1.25 * re_target and psnr > psnr_target - 1
    else:
        assert abs(psnr - psnr_target) < 1.0 and re < re_target
    assert record["predicted_floor"]["max_re"] <= re_target * (1 + 1e-12)
    # The passes' spread, recorded per open view, is the variance the two renders differ by.
    recorded = np.array(first.provenance[pipeline.VIEW_VARIANCE_KEY])
    views = (first.data.astype(np.float64) - second.data)[first.camera.open_cells]
    assert recorded.shape == (first.camera.n_open,) and len(first.provenance["passes"]) > 1
    assert np.allclose(recorded, (views**2).mean(axis=(1, 2)) / 2, rtol=0.3)


def test_truth_floor_is_the_error_against_the_noise_free_field_and_falls_as_one_over_sqrt_spp(mi):
    scene = scenes.load_scene("disks", resolution=24, views=3)

    def truth(spp, seed):
        from dataclasses import replace

        loaded = replace(scene, render=replace(scene.render, seed=seed))
        return pipeline.render_scene(loaded, lightfield_spp=spp).lightfield

    floors = {spp: truth_noise_floor(truth(spp, 1), truth(spp, 2)) for spp in (4, 64)}
    for floor in floors.values():
        assert np.isfinite(floor["max_re"]) and 0 < floor["mean_re"] <= floor["max_re"]
        assert np.isfinite(floor["psnr_central"]) and floor["psnr_min"] <= floor["psnr_central"]
        assert floor["max_re"] == pytest.approx(floor["pair"]["max_re"] / np.sqrt(2))
    # rms noise falls as 1/sqrt(spp): 16 x the spp, a quarter of the RE and 12.04 dB more PSNR
    assert floors[4]["max_re"] / floors[64]["max_re"] == pytest.approx(4, rel=0.15)
    assert floors[64]["psnr_min"] - floors[4]["psnr_min"] == pytest.approx(12.04, abs=1.0)
    # The floor (pair / sqrt 2) is the RE of one truth against the noise-free field (a 1024-spp
    # render, whose own noise adds 1/64 of the variance of the 16-spp ones).
    low_a, low_b, reference = truth(16, 3), truth(16, 4), truth(1024, 5)
    floor = truth_noise_floor(low_a, low_b)["max_re"]
    against_reference = truth_noise_floor(low_a, reference)["pair"]["max_re"]
    assert against_reference == pytest.approx(floor, rel=0.15)


def test_score_reports_the_truth_floor_beside_the_error(tmp_path, capsys, mi):
    for name, seed in (("a", 1), ("b", 2)):
        assert run(capsys, "render", "disks", "--out", str(tmp_path / name), "--seed", str(seed), *SMALL,
                   "--lightfield-spp", "8")[0] == 0
    a, b = tmp_path / "a" / "lightfield.exr", tmp_path / "b" / "lightfield.exr"
    status, out, _ = run(capsys, "score", str(a), "--truth", str(b), "--truth-floor", str(a), "--json")
    assert status == 0, out
    result = json.loads(out)
    # a truth scored against another is the pair: its RE is sqrt 2 times the floor
    assert result["truth_floor"]["max_re"] == pytest.approx(result["max_re"] / np.sqrt(2))
    assert result["truth_floor"]["psnr"] == pytest.approx(result["psnr"] + 10 * np.log10(2))
    status, out, _ = run(capsys, "score", str(a), "--truth", str(b), "--truth-floor", str(a))
    assert status == 0 and f"noise floor of the truth (against {a}, pair / sqrt 2): max RE" in out


@pytest.mark.parametrize("args, needle", [
    (["--lightfield-spp", "0"], "expected auto, same or a positive integer, got '0'"),
    (["--lightfield-spp", "1.5"], "expected auto, same or a positive integer, got '1.5'"),
    (["--lightfield-spp", "scene"], "expected auto, same or a positive integer, got 'scene'"),
    (["--truth-re-target", "0"], "--truth-re-target"),
    (["--truth-psnr-target", "-3"], "--truth-psnr-target"),
    (["--lightfield-spp", "1e9"], "a light field of 1000000000 spp"),
])
def test_bad_lightfield_spp_options_fail_in_one_line(tmp_path, capfd, args, needle):
    out = tmp_path / "render"
    status = main(["render", "disks", "--out", str(out), "--quiet", *args])
    lines = capfd.readouterr().err.strip().splitlines()
    assert status == 2 and len(lines) == 1 and lines[0].startswith("focalstack: error: "), lines
    assert needle in lines[0], lines[0]
    assert not out.exists()


def test_same_lightfield_spp_is_the_stacks(tmp_path, capsys, mi):
    status, out, _ = run(capsys, "render", "disks", "--out", str(tmp_path), "--seed", "1", *SMALL,
                         "--lightfield-spp", "same")
    assert status == 0, out
    made = read_lightfield(tmp_path / "lightfield.exr").provenance
    assert made["spp"] == 4 and made["sampling"]["lightfield"] == {"spp": 4, "spp_rule": "same as the stack"}
    assert "light-field spp 4 (same as the stack)" in out


def test_the_python_api_renders_the_truth_as_the_command_line_does(mi, capsys, tmp_path):
    """focalstack.render_scene chooses the truth's spp for its floor (as render --lightfield-spp auto), unlike
    the low-level pipeline, which renders the truth at the stack's spp; a score near that floor warns."""
    import warnings

    import focalstack
    from focalstack.recon.metrics import TruthFloorWarning, score_lightfield

    scene = scenes.load_scene("disks", ["render.spp=4"], resolution=24, views=3)
    rendered = focalstack.render_scene(scene, truth_re_target=0.02)
    chosen = rendered.lightfield.provenance["sampling"]["lightfield"]
    assert chosen["spp_rule"] == "auto" and rendered.lightfield.provenance["spp"] == chosen["spp"] > 4
    assert rendered.stack.provenance["spp"] == 4
    # The same choice as the command line's at the same seed (the pilots are seeded).
    assert run(capsys, "render", "disks", "-o", str(tmp_path), *SMALL, "--spp", "4", "--truth-re-target", "0.02")[0] == 0
    assert read_lightfield(tmp_path / "lightfield.exr").provenance["spp"] == chosen["spp"]
    # The truth scored against itself sits at zero error, far inside its floor: the score says the truth limits it.
    with pytest.warns(TruthFloorWarning, match="within 4x of the truth's own noise floor"):
        result = score_lightfield(rendered.lightfield, rendered.lightfield)
    assert result["truth_floor_max_re"] == pytest.approx(chosen["predicted_floor"]["max_re"])
    trivial = focalstack.trivial_lightfield(rendered.stack)
    with warnings.catch_warnings():
        warnings.simplefilter("error", TruthFloorWarning)  # an error far above the floor: no warning
        assert score_lightfield(trivial, rendered.lightfield)["max_re"] > 2 * result["truth_floor_max_re"]
