"""The design study (issue 20, item 4): the optimised placement against the rule's, by ray tracing."""

import json

import numpy as np
import pytest

from focalstack.design.expected_error import design_camera
from focalstack.design.sampling import check_design
from focalstack.scenes import load_scene
from focalstack.studies import run_study
from focalstack.studies.design import TARGETS, base_camera, misses, spacing_verdict, verdicts
from focalstack.studies.problems import render_spec
from focalstack.studies.renders import explicit_design, explicit_distances, stack_dir


def test_the_design_scenes_put_their_disks_at_depths_unlike_the_disks_scene():
    near = load_scene("disks")
    far, spread = load_scene("disks-far"), load_scene("disks-spread")
    assert far.camera.working_range == spread.camera.working_range == near.camera.working_range
    assert min(d["distance"] for d in far.objects["disks"]) > 1.5 * max(d["distance"] for d in near.objects["disks"])
    # disks-spread: both ends and the middle of the 0.3-3 m range, each disk scaled with its distance
    depths = sorted(d["distance"] for d in spread.objects["disks"])
    assert depths[0] < 0.4 and 0.7 < depths[1] < 1.2 and depths[2] > 2.0
    radii = [d["radius"] / d["distance"] for d in spread.objects["disks"]]
    assert max(radii) < 1.5 * min(radii)


def test_explicit_design_round_trips_and_names_its_own_folder(tmp_path):
    rule, count = explicit_design([0.051, 0.0512, 0.05125])
    assert count == 3 and explicit_distances(rule) == [0.051, 0.0512, 0.05125]
    assert explicit_distances("fourier") is None
    spec = render_spec({"scene": "disks", "resolution": 16, "views": 3, "spp": 2})
    assert stack_dir(tmp_path, spec, "fourier", 3).name == "stack-disks-16px-3v-fourier3-2spp-s0"
    assert stack_dir(tmp_path, spec, rule, count).name.startswith("stack-disks-16px-3v-at3-")
    scene = spec.scene_for(rule, count)
    np.testing.assert_allclose(scene.camera.plane_distances, [0.051, 0.0512, 0.05125])


def _entry(ratio, model_ratio, parts, variants):
    """A :func:`comparison` entry of one scene and prior: the rule's max RE 1 and the optimum's ``ratio``; ``parts``:
    per part (measured over predicted on the rule, on the optimum); ``variants``: the optimum over the rule with the
    estimator changed; ``model_ratio``: the optimum over the rule on the model's own data."""
    entry = {}
    for i, design in enumerate(("rule", "optimised")):
        entry[design] = {"measured_parts": {part: q[i] * 0.01 for part, q in parts.items()},
                         "predicted_parts": {part: 0.01 for part in parts}}
    return entry | {"ratio_measured": ratio, "ratio_predicted": 0.8, "ratio_predicted_stack": 0.82,
                    "ratio_model_measured": model_ratio, "ratio_model_predicted": 0.84,
                    "ratio_pilot_weights": variants[0], "ratio_converged_em": variants[1]}


def test_misses_name_each_target_missed_and_the_part_that_moved_it():
    """Known answers: a scene that meets its target is not listed; for one that misses, the shift of each part is its
    measured-over-predicted on the optimum over that on the rule, the larger (in log) is the cause, and the estimator
    or the model's own data is named where the target is met with it."""
    compared = {"a": {"pilot": _entry(0.80, 0.9, {"signal": (1, 1), "noise": (1, 1)}, (0.8, 0.8)),
                      "flat": _entry(1.30, 0.95, {"signal": (0.5, 1.0), "noise": (1.0, 1.2)}, (1.2, 0.99))},
                "b": {"pilot": _entry(1.10, 0.9, {"signal": (1.0, 1.1), "noise": (1.0, 0.5)}, (1.1, 1.2)),
                      "flat": _entry(1.00, 1.0, {"signal": (1, 1), "noise": (1, 1)}, (1, 1))}}
    found = {(m["scene"], m["prior"]): m for m in misses(compared, {"a": {"predicted": 1.2}, "b": {"predicted": 0.9}})}
    assert set(found) == {("a", "flat"), ("b", "pilot")}   # a/pilot at 0.80 <= 0.85, b/flat at 1.00 match the rule
    a, b = found["a", "flat"], found["b", "pilot"]
    assert a["parts"]["signal"]["shift"] == pytest.approx(2.0) and a["parts"]["noise"]["shift"] == pytest.approx(1.2)
    assert a["cause"] == "signal" and a["estimator"] and a["model_met"]   # converged EM 0.99, model's data 0.95 <= 1
    assert a["scene_predicted"] == 1.2 and a["scene_foreseen"]   # told the scene, the model foresees a's flat miss
    assert "scene_predicted" not in b                               # ... a question for the flat prior only
    assert b["cause"] == "noise" and b["parts"]["noise"]["shift"] == pytest.approx(0.5)
    assert not b["estimator"] and not b["model_met"]                   # 1.1, 1.2 and 0.9 all above 0.85
    assert a["target"] == TARGETS["flat"] == 1.0 and b["target"] == TARGETS["pilot"] == 0.85
    v = verdicts(compared, "ratio_model_measured")
    assert v["pilot_ratios"] == [0.9, 0.9] and v["pilot_at_most_0.85"] == 0 and v["pilot_never_5pc_worse"]
    assert v["flat_ratios"] == [0.95, 1.0] and v["flat_matches_or_beats"]
    # the original study's claim, answered per scene from the flat optimum's two ratios
    assert spacing_verdict(0.79, 0.77) == "the rule is beaten by 21 % ray traced and by 23 % on the model's data"
    assert spacing_verdict(1.05, 0.80) == "the rule is beaten by 20 % on the model's data"
    assert spacing_verdict(1.39, 1.0) == "the rule is not beaten"


@pytest.mark.slow
def test_quick_design_study(tmp_path, drjit_threads):
    """The quick study: predicted and measured max RE of both designs on both scenes and priors."""
    run_study("design", tmp_path, quick=True, scheduler="sync", progress=False)
    out = json.loads((tmp_path / "design" / "results.json").read_text())
    scenes = out["summary"]["scenes"]
    assert set(scenes) == {"room", "disks-far", "disks-spread"}
    for scene, priors in scenes.items():
        assert set(priors) == {"flat", "pilot"}
        for prior, entry in priors.items():
            for design in ("rule", "optimised"):
                x = entry[design]
                assert all(0 < x[k] < 10 for k in ("predicted", "predicted_stack", "measured", "trivial")), (scene, prior, x)
                d = np.array(x["distances"])
                assert d.size == 3 and np.all(np.diff(d) > 0)
            # the default gap: no two planes of the optimum record the same image, by the toolkit's own check
            assert out["config"]["min_gap"] is None
            assert np.diff(entry["optimised"]["distances"]).min() >= entry["min_gap"] * (1 - 1e-9)
            camera = design_camera(base_camera(out["config"], scene), entry["optimised"]["distances"])
            assert not [m for m in check_design(camera, warn=False) if "record the same image" in m]
            # the optimiser never does worse than the rule in its own objective
            assert entry["optimised"]["predicted"] <= entry["rule"]["predicted"] * (1 + 1e-9)
            assert entry["ratio_measured"] == pytest.approx(entry["optimised"]["measured"] / entry["rule"]["measured"])
            assert [s["sigma_m"] for s in entry["sensitivity"]] == [10e-6, 50e-6]
            # The measured parts are the held fit's reconstruction of the stack before its detector noise and of
            # that noise: the held fit reproduces the default solve, so by linearity the two errors sum to its error
            # at every depth, and the triangle inequality bounds its max by theirs from both sides.
            for design in ("rule", "optimised"):
                x = entry[design]
                parts = x["measured_parts"]
                assert parts["consistency"] < 1e-9, parts
                low, high = abs(parts["signal"] - parts["noise"]), parts["signal"] + parts["noise"]
                assert low - 1e-9 <= x["measured"] <= high + 1e-9, (x["measured"], parts)
                assert x["predicted_parts"]["noise"] > 0 and x["predicted_parts"]["signal"] > 0
    # one measured rule per scene: the same stack scored once, whatever the prior
    for priors in scenes.values():
        assert priors["flat"]["rule"]["measured"] == priors["pilot"]["rule"]["measured"]
    text = (tmp_path / "design" / "summary.md").read_text()
    assert "| scene | prior | design |" in text and "optimised / rule" in text and "| trivial |" in text
    assert "## Where the error comes from" in text and "| measured_signal |" in text
    # the trivial light field is scored on each design's own stack: the rule's once, whatever the prior
    for priors in scenes.values():
        assert priors["flat"]["rule"]["trivial"] == priors["pilot"]["rule"]["trivial"]
    # Each measured error stands beside the floor of the truth it is scored against (its design's own, with
    # own_truths), marked where it is within 4x of it.
    assert out["config"]["own_truths"]
    floors = {(r["scene"], r["design"]): r["floor_max_re"] for r in out["rows"]}
    assert "| truth floor |" in text and all(f"| {f:.4f} |" in text for f in floors.values())
    limited = [x["measured"] for s, p in scenes.items() for prior, e in p.items() for design, x in
               (("rule", e["rule"]), (prior, e["optimised"])) if x["measured"] < 4 * floors[s, design]]
    assert text.count("(truth-limited)") == len(limited)
    for priors in scenes.values():
        for e in priors.values():
            parts = e["optimised"]["measured_parts"]
            assert 0 < parts["pilot_weights"] < 10  # the default solve with the pilot's layer weights held
            assert 0 < parts["converged_em"] < 10   # ... and with its EM run to convergence
            # the model's own data: each design's W A L of its truth, with its own ratio and prediction
            model = [e[d]["model_measured"] for d in ("rule", "optimised")]
            assert all(0 < m < 10 for m in model)
            assert all(0 < e[d]["model_predicted"] < 10 for d in ("rule", "optimised"))
            assert e["ratio_model_measured"] == pytest.approx(model[1] / model[0])
            assert all(0 < e[d]["model_trivial"] < 10 for d in ("rule", "optimised"))
    # Every target missed is explained in the report, one line each, and only those.
    missed = [(s, prior) for s, p in scenes.items() for prior, e in p.items() if e["ratio_measured"] > TARGETS[prior]]
    assert [(m["scene"], m["prior"]) for m in out["summary"]["misses"]] == missed
    assert "## Why a target is missed" in text and all(f"- {s}, {prior} prior: measured" in text for s, prior in missed)
    assert "On the model's own data (below: no model error)" in text
    assert "Is equal angular spacing optimal without prior information" in text
    # every solve on the model's data beside its trivial light field: those that do not beat it are counted and named
    solves = {(r["scene"], r["design"]): r["model_data"] for r in out["rows"]}
    lost = sum(m["max_re"] >= m["trivial_max_re"] for m in solves.values())
    assert f"{lost} of {len(solves)} solves on the model's data score no better than their trivial light field" in text
    # Item 1's agreement over the designs, recomputed here from the table's own numbers.
    from scipy.stats import rankdata

    for prior, a in out["summary"]["agreement"].items():
        pairs = np.array([(e[prior][d]["predicted_stack"], e[prior][d]["measured"]) for e in scenes.values()
                          for d in ("rule", "optimised")])
        ranks = [rankdata(c) for c in pairs.T]
        assert a["designs"] == 6 and a["spearman"] == pytest.approx(np.corrcoef(*ranks)[0, 1])
        assert a["largest_error"] == pytest.approx(np.abs(pairs[:, 0] / pairs[:, 1] - 1).max())
        assert f"{prior} prior, 6 designs: Spearman {a['spearman']:.2f}" in text
    # The flat optimum as the pilot prior sees it: the measured side is the flat entry's own ratio, the predicted
    # side the pilot's prediction of the two stacks, each named in the report.
    seen = out["summary"]["flat_optimum_seen_by_pilot"]
    assert set(seen) == set(scenes)
    rows = {(r["scene"], r["design"]): r for r in out["rows"]}
    for scene, r in seen.items():
        assert r["measured"] == pytest.approx(scenes[scene]["flat"]["ratio_measured"])
        pilot_of = [rows[scene, design]["predicted_stack"]["pilot"] for design in ("flat", "rule")]
        assert r["predicted"] == pytest.approx(pilot_of[0] / pilot_of[1])
        assert f"{scene} {r['predicted']:.3f} (measured {r['measured']:.3f})" in text
    # The same fit's closed form of the extended stack beside the default solve, its ratios from its own numbers.
    for row in out["summary"]["extended"]:
        e = scenes[row["scene"]][row["prior"]]
        assert row["ratio"] == pytest.approx(e["ratio_measured"])
        extended = [e[d]["measured_parts"]["extended"] for d in ("rule", "optimised")]
        assert all(0 < f < 10 for f in extended) and row["ratio_extended"] == pytest.approx(extended[1] / extended[0])
    assert "| ratio_extended |" in text
