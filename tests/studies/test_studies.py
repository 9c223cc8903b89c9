"""The studies in tiny configurations: geometry of the analytic source, and each report's consistency."""

import json
import warnings

import numpy as np
import pytest

from focalstack.cli import main
from focalstack.design.sampling import DesignWarning, check_design, choose_sampling, views_for_shear
from focalstack.errors import FocalstackError
from focalstack.scenes.analytic import analytic_lightfield
from focalstack.studies import run_study
from focalstack.studies.analysis import pareto_front, power_law_fit
from focalstack.studies.problems import make_problem, problem_point, solve
from focalstack.studies.stability import CASES
from focalstack.studies.study import study_scene

TINY = dict(quick=True, scheduler="sync", progress=False)


def results(directory):
    return json.loads((directory / "results.json").read_text())


# ---------------------------------------------------------------------- the analytic source
def test_analytic_disk_moves_by_its_shear_per_view():
    """A lone disk at distance z shifts by (F_ref/F(z) - 1) du/dx pixels per view step (DESIGN.md 2)."""
    from dataclasses import replace

    scene = study_scene("disks", resolution=40, views=5)
    disk = {**scene.objects["disks"][0], "center": [0.0, 0.0], "radiance": [1.0, 1.0]}
    lone = replace(scene, objects={"disks": [disk]})
    L = analytic_lightfield(lone, margin=0, supersample=4)
    cam = scene.camera
    f, z = cam.focal_length, disk["distance"]
    expected = (cam.reference_distance / (1 / (1 / f - 1 / z)) - 1) * cam.du / cam.pixel_pitch
    xs = np.arange(L.shape[-1])
    centroid = [(L[2, p].sum(axis=0) * xs).sum() / L[2, p].sum() for p in range(5)]
    np.testing.assert_allclose(np.diff(centroid), expected, rtol=0.03)
    assert expected > 0.5  # a farther object than the reference focus moves right, and visibly
    ys = np.arange(L.shape[-2])
    rows = [(L[q, 2].sum(axis=1) * ys).sum() / L[q, 2].sum() for q in range(5)]
    np.testing.assert_allclose(np.diff(rows), expected, rtol=0.03)
    # On the reference grid the disk has radius r F_ref / z (its image r F(z)/z, scaled by F_ref/F(z)).
    radius_px = disk["radius"] * cam.reference_distance / z / cam.pixel_pitch
    assert L[2, 2].sum() == pytest.approx(np.pi * radius_px**2, rel=0.01)  # radiance 1: the sum is the area


def test_analytic_problem_is_consistent_with_the_model():
    problem = make_problem(problem_point(resolution=16, views=5, supersample=2))
    assert problem.truth.shape == problem.operator.shape_in
    np.testing.assert_allclose(problem.stack, problem.operator.forward(problem.truth))
    assert problem.max_re(problem.truth) == 0.0
    with pytest.raises(FocalstackError, match="needs a disks scene"):
        make_problem(problem_point(scene="room", resolution=16, views=3))


# ---------------------------------------------------------------------- analysis helpers
def test_pareto_front_on_a_known_answer():
    times, errors = [1, 2, 3, 4, 2.5], [5, 3, 3, 1, 4]
    assert pareto_front(times, errors) == [0, 1, 3]


def test_study_solve_is_the_library_pipeline():
    """A study's solve gives what reconstruct() gives on the same stack, and scores the light field it returns."""
    from focalstack.recon.reconstruct import reconstruct

    problem = make_problem(problem_point(resolution=16, views=5, supersample=2))
    for solver in ("direct", "gd"):
        run = solve(problem, solver)
        lf = reconstruct(problem.focal_stack, solver=solver, margin=problem.operator.margin)
        np.testing.assert_allclose(run["x"], lf.data, rtol=1e-5, atol=1e-6 * float(np.abs(lf.data).max()))
        assert run["max_re_curve"][-1] == pytest.approx(run["max_re"], rel=1e-9)
        assert run["max_re"] == pytest.approx(problem.refocusing_error(run["x"])["max_re"], rel=1e-9)
        assert len(run["time"]) == run["history"].iterations and np.all(np.diff(run["time"]) >= 0)
        assert run["setup_seconds"] <= run["time"][0] <= run["seconds"]


def test_power_law_fit_recovers_a_known_law_through_noise():
    """Points drawn from y = 0.5 N^-1.5 with 5 % log-normal scatter give back a, b and the scatter."""
    rng = np.random.default_rng(11)
    n = np.geomspace(2, 64, 400)
    y = 0.5 * n**-1.5 * np.exp(rng.normal(0, 0.05, n.size))
    fit = power_law_fit(n, y)
    # The slope's standard error is 0.05 / (std(ln n) sqrt(400)) = 0.0025: 4 sigma.
    assert fit["b"] == pytest.approx(1.5, abs=0.01) and fit["a"] == pytest.approx(0.5, rel=0.04)
    assert fit["rms_log_residual"] == pytest.approx(0.05, rel=0.1)
    assert 0.98 < fit["r2"] < 1.0  # the scatter is small against the 3.5 decades of the law
    flat = power_law_fit(n, np.exp(rng.normal(0, 0.05, n.size)))  # no law at all
    assert abs(flat["b"]) < 0.01 and flat["r2"] < 0.05


# ---------------------------------------------------------------------- adaptive chooser and checks
def test_choose_sampling_meets_its_shear_bound():
    cam = study_scene("disks", resolution=32, views=1).camera
    choice = choose_sampling(cam)
    assert choice.views % 2 == 1 and choice.max_shear_px <= 1.0
    smaller = views_for_shear(cam, max_shear_px=1.0) - 2
    assert smaller < 3 or cam.aperture_diameter / smaller * 0.1413 / cam.pixel_pitch > 1.0
    assert choose_sampling(cam, max_shear_px=0.5).views >= 2 * choice.views - 1


def test_check_design_warns_on_a_single_plane():
    cam = study_scene("disks", resolution=16, views=3, planes=1).camera
    with pytest.warns(DesignWarning, match="single plane records no depth"):
        assert check_design(cam)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert check_design(study_scene("disks", resolution=16, views=5).camera, warn=False) == []


# ---------------------------------------------------------------------- the studies
def test_speed_accuracy_front_is_non_dominated_and_complete(tmp_path):
    run_study("speed-accuracy", tmp_path, resolution=12, scenes=[["disks", "analytic"]], **TINY)
    out = results(tmp_path / "speed-accuracy")
    rows, summary = out["rows"], out["summary"]["disks-analytic"]
    runs = {(r["solver"], r["weighting"]) for r in rows}
    assert runs == {("trivial", "-"), *map(tuple, out["config"]["runs"])}
    assert {s for s, _ in runs} == {"trivial", "prior", "direct", "layers", "fista", "gd", "cg"}  # tv: full only
    assert {("gd", "none"), ("gd", "paper"), ("gd", "noise")} <= runs
    # The front runs over every iteration of every curve: none of its points is dominated, every other one is.
    everything = [(t, e) for r in rows for t, e in zip(r["time"], r["max_re_curve"])]
    front = {(p["seconds"], p["max_re"]) for p in summary["pareto"]}
    for t, e in everything:
        dominated = any(o[0] <= t and o[1] <= e and (o[0] < t or o[1] < e) for o in everything)
        assert ((t, e) in front) == (not dominated)
    for r in rows:  # the history is scored on the returned light field, after every iteration
        assert r["max_re_curve"][-1] == pytest.approx(r["max_re"], rel=1e-9)
        assert len(r["time"]) == max(r["iterations"], 1) and r["time"][-1] == pytest.approx(r["seconds"], rel=1e-6)
    trivial = summary["trivial"]["max_re"]
    assert all(r["over_trivial"] == pytest.approx(r["max_re"] / trivial) for r in rows)
    # Unweighted, the opaque plane drowns the transparent ones (issue 10): gd then barely beats doing nothing.
    by = {(r["solver"], r["weighting"]): r for r in rows}
    assert by["gd", "none"]["max_re"] > 0.6 * trivial
    assert by["gd", "paper"]["max_re"] < 0.3 * by["gd", "none"]["max_re"]
    fastest = summary["fastest_at_gd25_accuracy"]
    assert fastest["max_re"] <= summary["gd25"]["max_re"] and fastest["seconds"] <= summary["gd25"]["seconds"]
    assert (tmp_path / "speed-accuracy" / "pareto_disks-analytic.png").stat().st_size > 0
    text = (tmp_path / "speed-accuracy" / "summary.md").read_text()
    assert f"{summary['gd25']['max_re']:.4f}" in text and f"Trivial baseline: max RE {trivial:.4f}" in text


@pytest.mark.slow
def test_planes_fit_reproduces_its_points(tmp_path, drjit_threads):
    run_study("planes", tmp_path, scene="disks", resolution=16, views=3, spp=4, lightfield_spp=8,
              counts=[2, 3, 4, 5, 8], runs=[["gd", "paper", 8]], **TINY)
    out = results(tmp_path / "planes")
    assert {(r["source"], r["stack"]) for r in out["rows"]} == {("render", "rendered")}
    for rule in ("fourier", "uniform"):
        fit = out["summary"]["fits_photons"][f"gd/{rule}"]
        n, re = np.array(fit["counts"][:-1]), np.array(fit["max_re"][:-1]) - fit["max_re"][-1]
        assert fit["offset"] == fit["max_re"][-1] and list(fit["counts"]) == [2, 3, 4, 5, 8]
        assert fit["dropped"] == 0, "every RE above the N = 8 offset at this size"
        # The stored law is the least-squares line through these points: its log residuals satisfy
        # the normal equations (orthogonal to 1 and to ln N), and no nearby line fits better.
        residual = np.log(re) - np.log(fit["a"]) + fit["b"] * np.log(n)
        assert abs(residual.sum()) < 1e-9 and abs((residual * np.log(n)).sum()) < 1e-9
        for da, db in ((1.01, 0), (1, 0.01), (0.99, -0.01)):
            worse = np.log(re) - np.log(fit["a"] * da) + (fit["b"] + db) * np.log(n)
            assert np.sum(worse**2) > np.sum(residual**2)
        assert fit["rms_log_residual"] == pytest.approx(np.sqrt(np.mean(residual**2)), rel=1e-9)
        assert fit["b_ci"][0] < fit["b"] < fit["b_ci"][1]
    # The light budget is fixed: the photon budget is the same for every design.
    assert {r["photons"] for r in out["rows"]} == {1e5}
    text = (tmp_path / "planes" / "summary.md").read_text()
    assert "score no better than the trivial baseline" in text
    assert "the two rules' planes lie at most" in text  # 0.3-3 m: the rules can be told apart
    # The photoreal figure of the scene's own design (5 Fourier planes), its stereo baseline the aperture's.
    real = out["summary"]["photoreal"]
    assert (tmp_path / "planes" / "photoreal.png").stat().st_size > 0 and "photoreal.png" in text
    assert [p["plane"] for p in real["planes"]] == [1, 5] and real["stereo"]["baseline_cm"] > 0
    assert 0 < real["all_in_focus_quality"]["ssim"] <= 1 and real["crop"]["size"] == 16
    kept = list((tmp_path / "renders").glob("stack-*fourier5*/reconstruction-prior.exr"))
    assert len(kept) == 1, "the reconstruction is cached beside its stack: a rerun of the report solves nothing"


@pytest.mark.slow
def test_noise_best_layers_is_the_minimum(tmp_path):
    from focalstack.recon.registry import SOLVERS

    run_study("noise", tmp_path, resolution=12, photons=[1e2, 1e6], **TINY)
    out = results(tmp_path / "noise")
    rows = out["rows"]
    assert {r["source"] for r in rows} == {"analytic", "render"}
    for name in ("disks-analytic", "disks-render"):
        group = [r for r in rows if f"{r['scene']}-{r['source']}" == name]
        summary = out["summary"][name]
        for solver, per in summary["best_layers"]["per_budget"].items():
            for budget, layers in per.items():
                at = [r for r in group if r["solver"] == solver and f"{r['photons']:g}" == budget]
                assert layers == min(at, key=lambda r: r["max_re"])["layers"]
        trivial = {(r["layers"], r["photons"]): r["max_re"] for r in group if r["solver"] == "trivial"}
        for solver, count in summary["beats_trivial"].items():
            assert count == sum(r["max_re"] < trivial[r["layers"], r["photons"]] for r in group
                                if r["solver"] == solver)
    # Each group states its data: synthesised with an exact truth, or ray traced with its truth's noise floor.
    text = (tmp_path / "noise" / "summary.md").read_text()
    assert out["summary"]["disks-analytic"]["floor_max_re"] is None and "Data: synthesised" in text
    floor = out["summary"]["disks-render"]["floor_max_re"]
    assert 0 < floor < 1 and f"truth noise floor max RE {floor:.4f}" in text and "12 x 12 px, 7 x 7 views" in text
    # The data-chosen parameters never fit the noise: direct's weight (GCV, with the discrepancy principle
    # above it) leaves the noise less the degrees of freedom its fit uses (measured: 0.90 of it at least; the
    # clip only adds), and an early stop happens by the time the residual reaches the noise.
    for r in rows:
        if r["solver"] == "direct":
            assert r["residual_over_delta"] > 0.8
        if r["solver"] in ("fista", "cg") and r["stopped_at"] < SOLVERS[r["solver"]].iterations:
            assert r["residual_over_delta"] <= 1.0 + 1e-9


@pytest.mark.slow
def test_stability_every_boundary_carries_a_message(tmp_path):
    run_study("stability", tmp_path, resolution=12, scenes=[["disks", "analytic"]], **TINY)  # at scale: elsewhere
    out = results(tmp_path / "stability")
    found = out["summary"]["boundaries"]
    assert set(found) == set(CASES)
    for case, b in found.items():
        assert b["first_detected"] is not None, case
        assert b["message"] and "\n" not in b["message"]
        assert b["silent_garbage"] == []
    for r in out["rows"]:
        assert r["detected"] == bool(r["messages"])
        if r["max_re"] is None:  # refused: the refusal is the message
            assert r["messages"][-1].startswith("error: ")
    assert found["step"]["first_detected"] == 1.01 and "convergence limit" in found["step"]["message"]
    # direct without regularisation on noise-free data at 32 px: the default cut-off is sound, a tiny one
    # gives garbage after the non-negativity clip, and that row now says so.
    rcond = {r["value"]: r for r in out["rows"] if r["case"] == "rcond"}
    assert rcond[1e-5]["max_re"] < 0.05 and not rcond[1e-5]["detected"]
    assert rcond[1e-10]["max_re"] > out["config"]["garbage_re"] and "clipping" in rcond[1e-10]["messages"][0]
    assert found["rcond"]["first_detected"] == 1e-8


def test_adaptive_choice_meets_target_cheaper_than_fine(tmp_path):
    run_study("adaptive", tmp_path, resolution=12, **TINY)
    out = results(tmp_path / "adaptive")
    verdict = out["summary"]["disks"]
    assert verdict["meets_target"] and verdict["auto_model_error"] <= out["config"]["accuracy_target"]
    assert verdict["cost_ratio_fine_over_auto"] > 1
    errors = {r["views"]: r["model_error"] for r in out["rows"]}
    assert errors[max(errors)] < errors[min(errors)]  # finer angular sampling models the stack better


def test_adaptive_rendered_scene_scores_above_its_noise_floor(tmp_path, drjit_threads):
    run_study("adaptive", tmp_path, scenes=[["disks", "render"]], render_resolution=12, render_spp=4,
              render_views=[3, 5], render_fine_views={"disks": 5}, **TINY)
    out = results(tmp_path / "adaptive")
    rows, verdict = out["rows"], out["summary"]["disks-render"]
    assert {r["stack"] for r in rows} == {"rendered"} and "ray-traced" in verdict["data"]
    for r in rows:  # two seeds: the raw error splits into the noise floor and the angular-sampling part
        assert r["noise_floor"] > 0 and r["render_seconds"] > 0
        assert r["model_error"] ** 2 == pytest.approx(max(r["raw_model_error"] ** 2 - r["noise_floor"] ** 2, 0),
                                                      abs=1e-12)
    by_views = {r["views"]: r for r in rows}
    auto, fine = by_views[verdict["auto_views"]], by_views[verdict["fine_views"]]
    assert verdict["meets_target"] == (auto["model_error"] <= out["config"]["accuracy_target"])
    assert verdict["cost_ratio_fine_over_auto"] == pytest.approx(fine["samples"] / auto["samples"])
    assert verdict["auto_noise_floor"] == auto["noise_floor"]
    assert verdict["resolved"] == (auto["noise_floor"] <= out["config"]["accuracy_target"])
    summary = (tmp_path / "adaptive" / "summary.md").read_text()
    for r in (auto, fine):  # the summary quotes this run's numbers: model error and noise floor of both settings
        assert f"{r['model_error']:.4f}" in summary and f"{r['noise_floor']:.4f}" in summary


@pytest.mark.slow
def test_cli_study_resumes_and_reports_bad_names(tmp_path, capsys, drjit_threads):
    args = ["study", "stability", "--quick", "--scheduler", "sync", "--no-progress", "--resolution", "12",
            "--out", str(tmp_path)]
    assert main(args) == 0
    assert "points run, 0 reused" in capsys.readouterr().out
    assert main(args) == 0
    assert " 0 points run" in capsys.readouterr().out
    assert main(["study", "nonsense"]) == 2
    assert "nonsense" in capsys.readouterr().err


# ---------------------------------------------------------------------- rendered data (Mitsuba, tiny renders)
RENDER = dict(scene="disks", source="render", resolution=16, views=3, spp=4)


def test_render_points_use_the_ray_traced_stack_of_their_render():
    from focalstack.recon.resample import to_reference_grid
    from focalstack.studies.problems import STACK_LABELS, _rendered
    from focalstack.studies.summary import data_label

    point = problem_point(**RENDER)
    assert point["stack"] == "rendered" and problem_point()["stack"] == "synth"
    problem = make_problem(point)
    assert problem.stack_source == "rendered"
    _, rendered = _rendered("disks", 16, 3, 5, "fourier", 1, 4)
    assert rendered.stack.grid == "physical"  # the scene's own grid, as the camera records it
    np.testing.assert_array_equal(problem.stack, to_reference_grid(rendered.stack).data)
    assert problem.focal_stack is rendered.stack  # the library's pipeline gets the stack the camera delivers
    # The ray-traced data differ from the operator's prediction by the model error, which the score then sees.
    synth = make_problem({**point, "stack": "synth"})
    assert synth.stack_source == "synth"
    np.testing.assert_array_equal(synth.stack, problem.operator.forward(problem.truth))
    model_error = np.linalg.norm(problem.stack - synth.stack) / np.linalg.norm(synth.stack)
    assert 0.01 < model_error < 0.5
    assert data_label([point, problem_point()]) == f"{STACK_LABELS['rendered']}; {STACK_LABELS['synth']}"
    with pytest.raises(FocalstackError, match="rendered stack needs source='render'"):
        problem_point(stack="rendered")
    with pytest.raises(FocalstackError, match="unknown stack"):
        make_problem({**point, "stack": "both"})


@pytest.mark.slow
def test_speed_accuracy_labels_its_data_per_scene(tmp_path, drjit_threads):
    run_study("speed-accuracy", tmp_path, scenes=[["disks", "analytic"], ["disks", "render"]], **TINY,
              **{k: v for k, v in RENDER.items() if k not in ("scene", "source")})
    out = results(tmp_path / "speed-accuracy")
    stacks = {(r["source"], r["stack"]) for r in out["rows"]}
    assert stacks == {("analytic", "synth"), ("render", "rendered")}
    text = (tmp_path / "speed-accuracy" / "summary.md").read_text()
    analytic, rendered = out["summary"]["disks-analytic"]["data"], out["summary"]["disks-render"]["data"]
    assert analytic in text and rendered in text
    assert analytic == "model-consistent data (no model error)" and rendered.startswith("ray-traced stack")


def load_bench():
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("bench_recon", Path(__file__).parents[2] / "bench" / "recon.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    return bench


def test_bench_times_solvers_at_the_better_of_two_errors():
    """Known curves: the target is the lower final error, each time the first iteration at or below it."""
    bench = load_bench()
    slow = {"solver": "gd", "time": [1.0, 2.0, 3.0], "max_re_curve": [0.5, 0.3, 0.2]}
    fast = {"solver": "direct", "time": [0.5], "max_re_curve": [0.25]}
    pair = bench.equal_error(fast, slow)
    assert pair["target_max_re"] == 0.2 and pair["seconds"] == [None, 3.0] and pair["speedup"] is None
    assert "direct not reached, gd 3 s: no speed-up claimed" in bench.verdict(pair)
    # At the worse error (0.25) both get there: gd after its third iteration.
    assert pair["target_max_re_at_worse"] == 0.25 and pair["seconds_at_worse"] == [0.5, 3.0]
    assert pair["speedup_at_worse"] == 6.0
    better = {"solver": "prior", "time": [0.5], "max_re_curve": [0.3]}
    rising = {**slow, "max_re_curve": [0.5, 0.3, 0.35]}
    pair = bench.equal_error(better, rising)  # gd reaches 0.3 after its second iteration, prior after 0.5 s
    assert pair["target_max_re"] == 0.3 and pair["seconds"] == [0.5, 2.0] and pair["speedup"] == 4.0
    assert "prior 4x faster" in bench.verdict(pair)
    # A curve that dips below the target before its end reaches it there, not at its end.
    dipping = {"solver": "cg", "time": [1.0, 2.0], "max_re_curve": [0.1, 0.4]}
    assert bench.equal_error(dipping, better)["seconds"] == [1.0, 0.5]


def test_bench_compares_model_consistent_and_rendered_data_honestly(tmp_path, capsys):
    from focalstack.files import write_lightfield, write_stack
    from focalstack.studies.problems import _rendered

    bench = load_bench()
    _, rendered = _rendered("disks", 16, 3, 5, "fourier", 1, 4)
    lf, stack = write_lightfield(tmp_path / "lf.exr", rendered.lightfield), write_stack(tmp_path / "s.exr",
                                                                                         rendered.stack)
    args = ["--lightfield", str(lf), "--stack", str(stack), "--out", str(tmp_path / "b.json"), "--repeats", "1",
            "--solvers", "direct,fista,gd"]
    assert bench.main(args) == 0
    out = json.loads((tmp_path / "b.json").read_text())
    cases = out["cases"]
    assert set(cases) == {"model-consistent", "rendered"}
    assert cases["model-consistent"]["data"] == "model-consistent data (no model error)"
    assert cases["rendered"]["data"].startswith("ray-traced stack")
    assert cases["rendered"]["stack_model_error"] > 0.01
    printed = capsys.readouterr().out
    for c in cases.values():
        assert set(c["solvers"]) == {"direct", "fista", "gd"} and len(c["pairs"]) == 3
        assert c["trivial"]["max_re"] > 0
        for run in c["solvers"].values():  # the curve ends at the score of the returned light field
            assert run["max_re_curve"][-1] == pytest.approx(run["max_re"], rel=1e-6)
            assert run["time"][-1] == pytest.approx(run["seconds"], rel=1e-6)
        for pair in c["pairs"]:
            a, b = (c["solvers"][name] for name in pair["pair"])
            winner = 0 if a["max_re_curve"][-1] <= b["max_re_curve"][-1] else 1
            assert pair["seconds"][winner] is not None  # the better solver always reaches its own error
            assert None not in pair["seconds_at_worse"]  # and both reach the worse one
            assert bench.verdict(pair) in printed
    # The end-to-end ratio divides the CLI's time by a round trip over the light field, both of this run.
    e2e = out["end_to_end"]
    cam, margin = rendered.lightfield.camera, rendered.lightfield.margin
    assert e2e["lightfield_shape"] == [cam.n_open, 16 + 2 * margin, 16 + 2 * margin]
    assert e2e["ratio"] == pytest.approx(e2e["cli_s"] / e2e["fft_round_trip_s"])
    assert set(e2e["stages_s"]) >= {"read", "resample", "gram eigen", "write"}
    assert f"end-to-end ratio {e2e['ratio']:.2f}" in printed
    # A stack of another render is refused in one line, before anything is written.
    other = _rendered("disks", 16, 3, 3, "fourier", 1, 4)[1].stack
    write_stack(tmp_path / "other.exr", other)
    assert bench.main([*args[:2], "--stack", str(tmp_path / "other.exr"), "--out", str(tmp_path / "c.json")]) == 2
    err = capsys.readouterr().err
    assert "is not the stack of the --lightfield's render" in err and err.count("\n") == 1
    assert not (tmp_path / "c.json").exists()
    with pytest.raises(SystemExit):
        bench.main(["--stack", str(stack), "--solvers", "gd"])


def test_a_study_report_is_replaced_as_one_set_or_not_at_all(tmp_path, monkeypatch):
    """A report that fails after drawing its figures leaves the previous report byte-identical, points kept."""
    import dataclasses

    from focalstack.studies import speed_accuracy

    options = dict(resolution=12, scenes=[["disks", "analytic"]], **TINY)
    run_study("speed-accuracy", tmp_path, **options)
    folder = tmp_path / "speed-accuracy"
    before = {p.relative_to(folder): p.read_bytes() for p in folder.rglob("*") if p.is_file()}
    assert {"summary.md", "results.json", "pareto_disks-analytic.png"} <= {str(p) for p in before}

    def failing_report(config, rows, directory):
        speed_accuracy.report(config, rows, directory)  # every file written, then the disk fills up
        raise FocalstackError("no space left on device")

    monkeypatch.setattr(speed_accuracy, "STUDY", dataclasses.replace(speed_accuracy.STUDY, report=failing_report))
    with pytest.raises(FocalstackError, match="no space"):
        run_study("speed-accuracy", tmp_path, **options)
    assert {p.relative_to(folder): p.read_bytes() for p in folder.rglob("*") if p.is_file()} == before


def test_noise_report_draws_a_panel_without_points(tmp_path):
    """A group whose rows lack a solver (its points failed or were removed) gets a 'no points' panel, not a crash."""
    from focalstack.studies import photon_noise

    config = photon_noise.configure(True, scenes=[["disks", "analytic"], ["room", "analytic"]], layers=[1],
                                    photons=[1e2, 1e4], solvers=["trivial", "gd"])
    rows = [{"scene": scene, "source": "analytic", "solver": solver, "layers": 1, "photons": p,
             "max_re": 0.1 / (1 + np.log10(p)), "weight": None, "stopped_at": None, "residual_over_delta": None,
             "stack_snr": 10.0, "seconds": 0.01, "warnings": [], "data": "synthesised"}
            for scene, solvers in (("disks", ("trivial", "gd")), ("room", ("trivial",)))
            for solver in solvers for p in (1e2, 1e4)]
    summary = photon_noise.report(config, rows, tmp_path)
    assert (tmp_path / "noise.png").is_file() and summary["room-analytic"]["beats_trivial"]["gd"] == 0


def test_errors_within_four_times_the_truth_floor_are_marked():
    from focalstack.studies.summary import truth_limited, truth_limited_sentence

    rows = [{"max_re": 0.0399, "max_re_photons": 0.05}, {"max_re": 0.04, "max_re_photons": 0.01}, {"max_re": None}]
    marked = truth_limited(rows, 0.01, ("max_re", "max_re_photons"))
    assert [r["truth_limited"] for r in marked] == ["max_re", "max_re_photons", "-"]
    assert [r["truth_limited"] for r in truth_limited(rows, None)] == ["-", "-", "-"]  # an exact truth
    assert "below 0.0400" in truth_limited_sentence(0.01) and truth_limited_sentence(None) == ""
