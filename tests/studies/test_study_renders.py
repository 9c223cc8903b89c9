"""The studies' render cache (one truth, one stack per design, paired), the offset power law and its
interval, and what the planes and speed-accuracy reports state about their data."""

import json

import numpy as np
import pytest

from focalstack.errors import FocalstackError
from focalstack.files import read_stack
from focalstack.lightfield.products import luminance
from focalstack.provenance import warn_if_different_renders
from focalstack.recon.metrics import refocusing_error, sweep_depths
from focalstack.studies import renders as R
from focalstack.studies import run_study
from focalstack.studies.analysis import power_law_fit

TINY = dict(quick=True, scheduler="sync", progress=False)
DESIGNS = [("fourier", 2), ("fourier", 5), ("uniform", 3)]


def files(root):
    return {p: p.stat().st_mtime_ns for p in root.rglob("*") if p.is_file()}


# ---------------------------------------------------------------------- the cache
def test_render_cache_traces_each_render_once_and_pairs_them(tmp_path, capsys):
    spec = R.RenderSpec("disks", 16, 3, 4, 8)
    before = R.TRACED.copy()
    R.prepare(tmp_path, spec, DESIGNS)
    traced = R.TRACED - before
    # One truth (its render's stack is the scene's own design, fourier 5), the two other stacks, two pilots.
    assert traced == {"truth": 1, "stack": 2, "pilot": 2}
    written = files(tmp_path)
    described = R.prepare(tmp_path, spec, DESIGNS)  # a rerun (another study, a resumed run) traces nothing
    assert R.TRACED - before == traced and files(tmp_path) == written
    assert described["lightfield_spp"] == 8 and described["stack_spp"] == 4 and described["data"].startswith("ray traced")
    from focalstack.files import read_lightfield, read_stack

    truth = read_lightfield(R.truth_dir(tmp_path, spec) / "lightfield.exr")
    assert truth.provenance["spp"] == 8
    for rule, count in DESIGNS:
        stack = read_stack(R.stack_dir(tmp_path, spec, rule, count) / "stack.exr")
        assert stack.provenance["spp"] == 4 and stack.camera.n_planes == count
        assert not warn_if_different_renders(stack, truth, "stack", "truth")
    assert capsys.readouterr().err == ""
    with pytest.raises(FocalstackError, match="floor"):
        R.ensure_truth(tmp_path, spec, floor="guessed")
    # The check the pairing passes can fail: a stack rendered on its own, without the truth's id, warns.
    from focalstack.render.pipeline import render_scene

    alone = render_scene(spec.scene_for("fourier", 2), lightfield=False).stack
    assert warn_if_different_renders(alone, truth, "stack", "truth")
    assert "different renders" in capsys.readouterr().err


def test_truth_on_another_reference_plane_matches_a_direct_render(tmp_path):
    """Resampling along the rays agrees with the light field ray traced on that plane (to its noise), and
    taking the truth's samples as they are, on the wrong plane, does not."""
    from focalstack.render.pipeline import render_scene

    spec = R.RenderSpec("disks", 32, 5, 4, 64)
    R.prepare(tmp_path, spec, [("fourier", 2)], floor="measured")
    floor = json.loads((R.truth_dir(tmp_path, spec) / "floor.json").read_text())["measured"]["max_re"]
    scene, moved = R.design_truth(str(tmp_path), spec, "fourier", 2)
    assert moved.provenance["resampled"]["scale"] != 1.0 and moved.camera == scene.camera
    direct = render_scene(spec.scene_for("fourier", 2, "render.seed=7"), lightfield=True, lightfield_spp=64).lightfield
    direct = luminance(direct.data, direct.channels)

    def re(data):
        return refocusing_error(data, direct, scene.camera, depths=sweep_depths(scene.camera), margin=moved.margin)

    resampled = re(moved.data)["max_re"]
    truth = R.load_truth(str(R.truth_dir(tmp_path, spec) / "lightfield.exr"))
    k = truth.margin - moved.margin
    naive = re(luminance(truth.data, 1)[:, :, k:k + direct.shape[2], k:k + direct.shape[3]])["max_re"]
    pair = np.sqrt(2) * floor  # two independent renders differ by this much at best
    # Measured: 0.018 against a pair's 0.009 (the spline's error on these near-Nyquist rings) and 0.126 naive.
    assert pair < resampled < 2.5 * pair and resampled < naive / 4


def test_design_truth_at_the_truths_own_plane_is_a_crop(tmp_path):
    spec = R.RenderSpec("disks", 16, 3, 4, 8)
    R.prepare(tmp_path, spec, [("fourier", 5)])
    scene, same = R.design_truth(str(tmp_path), spec, "fourier", 5)
    truth = R.load_truth(str(R.truth_dir(tmp_path, spec) / "lightfield.exr"))
    k = truth.margin - same.margin
    assert k > 0 and same.provenance["resampled"]["scale"] == 1.0
    np.testing.assert_array_equal(same.data, truth.data[:, :, k:-k, k:-k])


def test_own_truths_score_a_design_against_its_own_plane(tmp_path):
    """With ``own_truths`` a design on another reference plane is scored against that plane's light field: the
    same numbers a direct render of its scene gives (renders are deterministic), with its own floor, and its
    stack is paired with it; the truth's own design keeps the shared truth."""
    from focalstack.render.pipeline import render_scene

    spec = R.RenderSpec("disks", 16, 3, 4, 8, own_truths=True)
    R.prepare(tmp_path, spec, [("fourier", 2), ("fourier", 5)])
    assert R.has_own_truth(spec, "fourier", 2) and not R.has_own_truth(spec, "fourier", 5)
    scene, own = R.design_truth(str(tmp_path), spec, "fourier", 2)
    direct = render_scene(spec.scene_for("fourier", 2, f"render.seed={spec.seed}"), lightfield=True,
                          lightfield_spp=spec.lightfield_spp).lightfield
    assert own.provenance["own_plane"] and own.margin == direct.margin and own.camera == scene.camera
    np.testing.assert_array_equal(own.data, luminance(direct.data, direct.channels))
    stack = read_stack(R.ensure_stack(tmp_path, spec, "fourier", 2))
    own_path = R.own_truth_dir(tmp_path, spec, "fourier", 2) / "lightfield.exr"
    assert stack.provenance["truth"] == str(own_path)
    assert stack.provenance["render_id"] == R.load_truth(str(own_path)).provenance["render_id"]
    description = R.describe(tmp_path, spec, [("fourier", 2), ("fourier", 5)])
    own_floor = json.loads((R.own_truth_dir(tmp_path, spec, "fourier", 2) / "floor.json").read_text())
    assert R.floor_value(description, design=("fourier", 2))[0] == own_floor["predicted"]["max_re"]
    assert R.floor_value(description, design=("fourier", 5)) == R.floor_value(description)
    # Without the option the same design is resampled from the shared truth.
    _, moved = R.design_truth(str(tmp_path), R.RenderSpec("disks", 16, 3, 4, 8), "fourier", 2)
    assert "resampled" in moved.provenance and not np.array_equal(moved.data, own.data)


def test_predicted_noise_floor_matches_a_second_render(tmp_path):
    """Two 2-spp pilots scaled by sqrt(2 / spp) predict what a second render at spp measures."""
    spec = R.RenderSpec("disks", 32, 5, 4, 64)
    R.prepare(tmp_path, spec, [], floor="measured")
    record = json.loads((R.truth_dir(tmp_path, spec) / "floor.json").read_text())
    predicted, measured = record["predicted"], record["measured"]
    assert predicted["max_re"] == pytest.approx(measured["max_re"], rel=0.15)
    assert predicted["mean_re"] == pytest.approx(measured["mean_re"], rel=0.15)
    np.testing.assert_allclose(predicted["re"], measured["re"], rtol=0.25)
    # Not a constant: at a quarter of the samples the floor doubles.
    quarter = R.predicted_noise_floor(R._truth_scene(spec, 0), 16)
    assert quarter["max_re"] == pytest.approx(2 * predicted["max_re"], rel=1e-9)


# ---------------------------------------------------------------------- the fit
def test_offset_power_law_interval_has_its_coverage():
    """y = c + a N^-b with 5 % log-normal scatter on y - c: the 95 % interval of b holds the true b in about 95 %
    of 400 draws, and its standard error is scipy.stats.linregress's (an independent implementation)."""
    from scipy import stats

    rng = np.random.default_rng(3)
    n = np.array([2, 3, 4, 5, 10])
    hits = 0
    for _ in range(400):
        y = 0.05 + 0.6 * n**-1.3 * np.exp(rng.normal(0, 0.05, n.size))
        fit = power_law_fit(n, y, offset=0.05)
        hits += fit["b_ci"][0] <= 1.3 <= fit["b_ci"][1]
    assert 0.92 <= hits / 400 <= 0.98
    line = stats.linregress(np.log(n), np.log(y - 0.05))
    assert fit["b"] == pytest.approx(-line.slope, rel=1e-12) and fit["b_stderr"] == pytest.approx(line.stderr, rel=1e-9)
    exact = power_law_fit(n, 0.05 + 0.6 * n**-1.3, offset=0.05)
    assert exact["b"] == pytest.approx(1.3, rel=1e-12) and exact["b_ci"][1] - exact["b_ci"][0] < 1e-9
    below = power_law_fit([2, 3, 4, 5], [0.3, 0.2, 0.1, 0.04], offset=0.1)  # 0.1 and 0.04 carry no law
    assert below["dropped"] == 2 and below["points"] == 2 and below["b_ci"] is None
    with pytest.raises(FocalstackError, match="at least two points"):
        power_law_fit([2, 3], [0.1, 0.2], offset=0.15)


# ---------------------------------------------------------------------- the reports
PLANES = dict(scene="disks", resolution=16, views=3, spp=4, lightfield_spp=8, counts=[2, 3, 4, 6], rules=["uniform"],
              runs=[["gd", "paper", 6], ["direct", "noise", 3]], synth_solvers=["gd"], **TINY)


@pytest.mark.slow  # a second planes run (5 s)
def test_planes_with_own_truths_scores_each_design_beside_its_own_floor(tmp_path, drjit_threads, capsys):
    """``focalstack study planes --own-truths``: every design of another reference plane than the truth's gets its
    own ray-traced truth, and the table's floor column is that truth's floor, design by design."""
    from focalstack.cli import main

    options = {k: v for k, v in PLANES.items() if k not in TINY}
    run_study("planes", tmp_path, own_truths=True, **options, **TINY)
    out = json.loads((tmp_path / "planes" / "results.json").read_text())
    data = out["summary"]["data"]
    own = data["own_truths"]
    assert out["config"]["own_truths"] and set(own) == {f"uniform{n}" for n in PLANES["counts"]}  # none on its plane
    assert len(list((tmp_path / "renders").glob("truth-disks-16px-3v-uniform*-own-*"))) == len(PLANES["counts"])
    text = (tmp_path / "planes" / "summary.md").read_text()
    for n in PLANES["counts"]:
        floor = R.floor_value(data, design=("uniform", n))[0]
        assert floor == own[f"uniform{n}"]["floor"]["predicted"]["max_re"] and f"| {floor:.4f} |" in text
    assert main(["study", "noise", "--quick", "--own-truths", "-o", str(tmp_path / "n")]) == 2
    assert "no setting own_truths" in capsys.readouterr().err


def test_planes_report_states_its_data_fit_and_floor(tmp_path, drjit_threads):
    run_study("planes", tmp_path, **PLANES)
    out = json.loads((tmp_path / "planes" / "results.json").read_text())
    rows, summary = out["rows"], out["summary"]
    assert {(r["solver"], r["planes"]) for r in rows} == {(s, n) for s in ("trivial", "gd") for n in (2, 3, 4, 6)} | {
        ("direct", n) for n in (2, 3)}  # each run up to its largest N, and the baseline once per design
    trivial = {r["planes"]: r for r in rows if r["solver"] == "trivial"}
    for r in rows:  # every point beside its design's trivial baseline, with and without detector noise
        assert r["max_re_trivial"] == trivial[r["planes"]]["max_re"]
        assert r["max_re_trivial_photons"] == trivial[r["planes"]]["max_re_photons"]
    assert all(len(r["re"]) == len(r["re_photons"]) == 25 for r in rows)
    for r in rows:
        assert r["max_re"] == pytest.approx(max(r["re"])) and r["mean_re"] == pytest.approx(np.mean(r["re"]))
    fit = summary["fits"]["gd/uniform"]
    assert "direct/uniform" not in summary["fits"]  # two counts make no law with an offset
    by_n = {r["planes"]: r["max_re"] for r in rows if r["solver"] == "gd"}
    assert fit["counts"] == [2, 3, 4, 6] and fit["max_re"] == [by_n[n] for n in (2, 3, 4, 6)]
    if "no_fit" not in fit:  # the law is fitted to RE(N) - RE(N_max) below N_max
        assert fit["offset"] == by_n[6] and fit["points"] + fit["dropped"] == 3
    text = (tmp_path / "planes" / "summary.md").read_text()
    floor = summary["floor_max_re"]
    assert summary["floor_method"] == "measured" and floor > 0
    for phrase in ("ray traced (Mitsuba 3)", "16 x 16 px", "3 x 3 views", "every stack at 4 spp",
                   "light field once at 8 spp", f"max RE {floor:.4f}", "second render"):
        assert phrase in text
    assert f"| {floor:.4f} |" in text  # every point's RE beside the floor
    # An RE within 4x of the floor is marked in the table (the figures shade the band).
    assert f"below 4 x the truth's own noise floor (max RE {floor:.4f}" in text and "| truth_limited |" in text
    limited = sum(r["max_re"] < 4 * floor for r in rows) + sum(r["max_re_photons"] < 4 * floor for r in rows)
    marks = text.count("| max_re |") + text.count("| max_re_photons |") - 2  # less the table header's names
    assert marks + 2 * text.count("| max_re, max_re_photons |") == limited
    for name in ("planes.png", "re_depth.png", "re_depth_photons.png", "re_depth_synth.png"):
        assert (tmp_path / "planes" / name).stat().st_size > 0
    # The original study's setting (A L of the truth, no noise): gd's every step helps there, so it beats the
    # ray-traced stack's gd at every N, and the three data's exponents are compared.
    for r in rows:
        if r["solver"] == "gd":
            assert r["max_re_synth"] < r["max_re"] and r["max_re_synth"] < r["max_re_trivial_synth"]
    assert "Exponents on the three data" in text or "nothing to compare" in text


def test_speed_accuracy_states_the_floor_of_its_rendered_scenes(tmp_path, drjit_threads):
    run_study("speed-accuracy", tmp_path, scenes=[["disks", "render", 16, 3]], spp=4, lightfield_spp=8,
              runs=[["direct", "noise"], ["gd", "paper"]], **TINY)
    out = json.loads((tmp_path / "speed-accuracy" / "results.json").read_text())
    entry = out["summary"]["disks-render"]
    text = (tmp_path / "speed-accuracy" / "summary.md").read_text()
    assert entry["floor_max_re"] > 0 and f"max RE {entry['floor_max_re']:.4f}" in text
    assert "ray traced (Mitsuba 3): `disks`, 16 x 16 px, 3 x 3 views" in text and "Trivial baseline" in text
    assert "| truth_limited |" in text and f"below 4 x the truth's own noise floor (max RE {entry['floor_max_re']:.4f}" in text
    for target in entry["time_to_reach"]:  # the fastest point of any curve at or below each target
        reached = [p for p in entry["pareto"] if p["max_re"] <= target["max_re_target"]]
        assert target["seconds"] == min(p["seconds"] for p in reached)


def test_sparse_curve_scores_the_iterations_it_names_and_the_last():
    from focalstack.studies.problems import make_problem, problem_point, solve

    problem = make_problem(problem_point(resolution=12, views=3, supersample=1))
    every = solve(problem, "gd", curve="every")["max_re_curve"]
    sparse = solve(problem, "gd", curve="sparse")["max_re_curve"]
    scored = [k for k, e in enumerate(sparse, 1) if e is not None]
    assert scored == [1, 2, 3, 4, 6, 8, 12, 16, 24, 25] and len(sparse) == len(every) == 25
    np.testing.assert_allclose([sparse[k - 1] for k in scored], [every[k - 1] for k in scored], rtol=1e-12)
    assert solve(problem, "gd", curve="none")["max_re_curve"] == []
    with pytest.raises(FocalstackError, match="curve"):
        solve(problem, "gd", curve="some")
