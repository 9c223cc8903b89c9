"""The validation harness: the analytic model against tiny ray-traced renders of ``disks``.

One module-scoped fixture renders ``disks`` at 48 x 48 px with 3, 5 and 9 views
(light field 32 spp per view, stacks 128 spp, two seeds each, disc and open-cell
apertures); every test reads those renders. A few seconds on 2 cores.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
from conftest import VARIANT

from focalstack.camera import required_margin
from focalstack.cli import main
from focalstack.errors import FocalstackError
from focalstack.validation import cases as validate_cases
from focalstack.validation import report as validate_report
from focalstack.validation import sweeps as validate_sweeps
from focalstack.validation.plane_errors import PlaneErrors

VIEWS = (3, 5, 9)
#: Largest accepted ratio of the error to its Monte Carlo noise floor at the finest angular setting.
NOISE_FACTOR = 2.0


def rms(x):
    return float(np.sqrt(np.mean(np.square(x))))


def percents(text):
    """Every percentage quoted in ``text``, as fractions."""
    return [float(v) / 100 for v in re.findall(r"(-?[0-9.]+) %", text)]


def clause(text, needle):
    """The one clause (between semicolons or sentence ends) of ``text`` that contains ``needle``."""
    found = [c for c in re.split(r"; |\. ", text) if needle in c]
    assert len(found) == 1, (needle, found)
    return found[0]


@pytest.fixture(scope="module")
def cases(mi):
    return {v: validate_cases.render_case("disks", [f"render.variant=\"{VARIANT}\""], resolution=48, views=v, spp=32,
                                    stack_spp=128, seeds=(0, 1), variants=("disc", "cells")) for v in VIEWS}


@pytest.fixture(scope="module")
def mi():
    """The variant is set once for the module (the package conftest's fixture is per test)."""
    from focalstack import render

    render.set_variant(VARIANT)
    import mitsuba

    return mitsuba


def test_finest_views_are_within_a_factor_of_the_noise_floor(cases):
    """With 9 views the remaining error is at most NOISE_FACTOR times the noise; with 3 views it is not."""
    fine, coarse = cases[VIEWS[-1]].compare("disc"), cases[VIEWS[0]].compare("disc")
    assert rms(fine.error) <= NOISE_FACTOR * rms(fine.noise)
    assert rms(coarse.error) > 1.5 * NOISE_FACTOR * rms(coarse.noise)  # the check can tell a model error


def test_error_decreases_as_views_are_added(cases):
    errors = [rms(cases[v].compare("disc").error) for v in VIEWS]
    assert all(a > b for a, b in zip(errors, errors[1:])), errors
    # The reference plane (no shear) is explained exactly at every angular resolution: noise only.
    for v in VIEWS:
        ref = cases[v].compare("cells")
        assert ref.error[-1] <= 1.5 * ref.noise[-1]


def test_disc_and_open_cell_apertures_converge(cases):
    """The cells stack approaches the disc stack as views are added, down to the noise."""
    diffs = {v: cases[v].compare_stacks("cells", "disc") for v in VIEWS}
    coarse, fine = diffs[VIEWS[0]], diffs[VIEWS[-1]]
    assert rms(coarse.model) > 1.5 * rms(fine.model)
    assert rms(fine.error) <= 1.5 * rms(fine.noise)


def test_physical_planes_need_the_resampling(cases):
    """Compared without to_reference_grid, the magnified planes are far off; the reference plane is unchanged."""
    case = cases[VIEWS[-1]]
    resampled, raw = case.compare("disc"), case.compare("disc", resample=False)
    assert np.all(raw.error[:-1] > 4 * resampled.error[:-1])
    assert raw.error[-1] == pytest.approx(resampled.error[-1], rel=1e-9)


def traced_image(height, depth, lens_point, focal_length, distance):
    """Where the ray from an object point through a thin-lens point lands on a plane behind the lens.

    1D paraxial ray tracing: the ray leaves the object (``height`` at ``depth`` in front of the lens),
    reaches the lens at ``lens_point``, is bent by ``-lens_point / focal_length`` and travels
    ``distance`` to the plane.
    """
    slope = (lens_point - height) / depth - lens_point / focal_length
    return lens_point + slope * distance


def test_shear_per_cell_is_the_image_motion_between_neighbouring_cells(cases):
    """A point in focus on plane i, seen through two neighbouring aperture cells, lands on the reference
    plane that many pixels apart; the largest such motion over the planes is shear_per_cell."""
    cam = cases[5].camera
    f, dx, du, f_ref = cam.focal_length, cam.pixel_pitch, cam.du, cam.plane_distances[-1]
    motions = []
    for distance in cam.plane_distances:
        depth = 1 / (1 / f - 1 / distance)  # the object plane that plane i images sharply
        for height in (0.0, 0.004):
            on_plane = [traced_image(height, depth, u, f, distance) for u in (0.3 * du, 1.3 * du)]
            assert on_plane[0] == pytest.approx(on_plane[1], abs=1e-12)  # in focus: both cells agree
            on_ref = [traced_image(height, depth, u, f, f_ref) for u in (0.3 * du, 1.3 * du)]
            motions.append(abs(on_ref[1] - on_ref[0]) / dx)
    assert validate_cases.shear_per_cell(cam) == pytest.approx(max(motions), rel=1e-9)
    assert max(motions) > 0.5  # the camera has planes away from the reference one


def test_explained_region(cases):
    cam = cases[5].camera
    full = validate_cases.explained_region(cam, 100)
    assert full.all()
    inner = validate_cases.explained_region(cam, 0)
    edge = required_margin(cam)
    assert inner.sum() == (48 - 2 * edge) ** 2
    with pytest.raises(FocalstackError, match="explains no pixel"):
        validate_cases.explained_region(cam.with_grid(resolution=(edge, edge)), 0)


def test_cli_refuses_bad_input_in_one_line(tmp_path, capsys):
    assert main(["validate", "no-such-scene", "--out", str(tmp_path / "v")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown scene" in err[0]
    assert main(["validate", "disks", "--views", "3,x", "--out", str(tmp_path / "v")]) == 2
    assert not (tmp_path / "v" / "report.md").exists()


# ---------------------------------------------------------------------- the report, from synthetic numbers
def result_row(sweep, setting, error, noise, *, views=9, resolution=64, **notes):
    """A results row as run_validation writes it, for per-plane errors ``error`` and noise floors ``noise``."""
    errors = PlaneErrors(np.array(error), np.array(noise),
                                  np.sqrt(np.maximum(np.square(error) - np.square(noise), 0)), None, None)
    return {"sweep": sweep, "setting": setting, "views": views, "resolution": resolution, "n_open": 69,
            "pixel_pitch": 47e-6, "du": 6e-3 / views, "spp": 64, "stack_spp": 256, "margin": 11,
            "shear_per_cell_px": 18.0 / views, "seconds": {"stack": 0.1, "lightfield": 1.0},
            **errors.to_dict(), **notes}


def synthetic_results(raw_break_error=0.46):
    """Base (9 views) resolved on plane 2 only; the finest views and the matched grid at the noise floor."""
    brk = {"f_number": 1.0, "half_field_deg": 30.0}
    rows = [result_row("views", "9 views, disc", [0.030, 0.050], [0.025, 0.010], aperture="disc"),
            result_row("views", "21 views, disc", [0.020, 0.020], [0.020, 0.020], views=21, aperture="disc"),
            result_row("aperture", "9 views: cells vs disc stack", [0.020, 0.020], [0.001, 0.001]),
            # e = 1.4 noise: a debiased 9.80 % that must not be quoted, nor win the budget.
            result_row("resolution", "64 px, physical", [0.030, 0.030], [0.010, 0.010], views=21, grid="physical"),
            result_row("resolution", "64 px, matched", [0.14, 0.14], [0.10, 0.10], views=21, grid="matched"),
            result_row("break", "cos^4 off, resampled", [0.036, 0.030], [0.010, 0.010], **brk),
            result_row("break", "cos^4 off, not resampled", [raw_break_error, 0.030], [0.010, 0.010], **brk),
            result_row("break", "cos^4 on, resampled", [0.40, 0.39], [0.010, 0.010], **brk)]
    sizes = {"resolution": 64, "views": [9, 21], "base_views": 9, "spp": 64, "stack_spp_factor": 4, "seeds": 3,
             "spp_factors": [1.0], "resolution_factors": [1.0]}
    return {"scene": "synthetic", "overrides": [], "seeds": [0, 1, 2], "render": {}, "sizes": sizes,
            "camera": None, "rows": rows, "maps": {}}


def test_noise_floor_settings_are_never_quoted_as_model_errors(tmp_path):
    """e < 1.5 noise: 'at the noise floor' in the table and the budget; the dominant term is a resolved one."""
    results = synthetic_results()
    matched = results["rows"][4]
    assert not any(matched["resolved"]) and max(matched["model"]) == pytest.approx(0.098, abs=1e-4)
    budget = validate_report.error_budget(results)
    assert budget["spatial"] is None and budget["angular"] is None  # both rest on a noise-floor setting
    assert budget["aperture"] == pytest.approx(np.sqrt(0.02**2 - 0.001**2))
    lines = validate_report.conclusion(results)
    text = "\n".join(lines)
    assert not any(abs(v - 0.098) < 5e-5 for v in percents(text))  # the debiased 9.80 % is never quoted
    # The budget line quotes one number, the aperture term; the other two are named without one.
    budget_line = next(line for line in lines if "budget" in line)
    assert percents(budget_line) == [pytest.approx(budget["aperture"], abs=5e-5)]
    assert percents(clause(budget_line, "spatial")) == [] and percents(clause(budget_line, "angular")) == []
    assert "open cells" in clause(budget_line, "dominant")  # the aperture term, the only resolved one
    # The base setting: largest error 5.00 % against a floor of 2.50 %, model error from plane 2 alone
    # (plane 1 is at the floor).
    base_line = lines[0]
    assert percents(base_line) == pytest.approx([0.05, 0.025, np.sqrt(0.05**2 - 0.01**2)], abs=5e-5)
    report = validate_report.write_report(results, tmp_path / "r", made_by={"test": True}).read_text()
    row = [c.strip() for c in next(t for t in report.splitlines() if t.startswith("| 64 px, matched")).split("|")]
    assert not any("9.80" in c for c in row) and row.count("at the noise floor") == 1
    assert sum("floor" in c and "14.00" in c for c in row) == 2  # both planes: their error, marked floor
    assert "ideal thin lens" in report and "plano-convex" in report  # the scope names both lenses


def test_break_finding_names_what_breaks_from_the_numbers():
    """The ideal thin lens still fits; only the parts above BROKEN_RATIO x the resampled error are called broken."""
    text = validate_report._break_finding(synthetic_results())
    assert "still fits" in clause(text, "3.60 %")  # resampled, cos^4 off: 3.60 % against the base 5.00 %
    broken = clause(text, "What breaks")
    # 0.46 / 0.036 = 12.8 x and 0.40 / 0.036 = 11.1 x, both above BROKEN_RATIO = 3
    assert percents(broken) == pytest.approx([0.46, 0.40]) and re.findall(r"([0-9.]+) x", broken) == ["12.8", "11.1"]
    mild = validate_report._break_finding(synthetic_results(raw_break_error=0.05))
    assert percents(clause(mild, "What breaks")) == pytest.approx([0.40])
    kept = clause(mild, "stays within")
    assert percents(kept) == pytest.approx([0.05]) and f"{validate_report.BROKEN_RATIO:g} x" in kept  # 1.4 x: kept


def test_stacks_get_more_samples_than_the_light_field(monkeypatch):
    """run_validation renders the stacks with stack_spp_factor x spp (default 4)."""
    calls = []

    def fake_render_case(scene, overrides, **kwargs):
        calls.append(kwargs)
        raise FocalstackError("stop after the first case")

    monkeypatch.setattr(validate_sweeps, "render_case", fake_render_case)
    with pytest.raises(FocalstackError, match="stop"):
        validate_sweeps.run_validation("disks", sizes=validate_sweeps.QUICK, sweeps=("cos4",))
    assert validate_sweeps.QUICK.stack_spp_factor == 4
    assert calls[0]["spp"] == validate_sweeps.QUICK.spp and calls[0]["stack_spp"] == 4 * validate_sweeps.QUICK.spp


def test_cli_refuses_an_unwritable_out_before_rendering(tmp_path, capsys, monkeypatch):
    import focalstack.cli.validate as command

    calls = []
    monkeypatch.setattr(command, "run_validation", lambda *a, **k: calls.append(1) or {})
    blocker = tmp_path / "blocker"
    blocker.write_text("a file, not a folder")
    assert main(["validate", "disks", "--quick", "--quiet", "--out", str(blocker / "v")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot create the output folder" in err[0] and "is a file" in err[0]
    assert calls == []


def test_real_lens_finding_judges_each_aperture_against_its_thin_lens_row():
    """Broken only where the real-lens error exceeds BROKEN_RATIO x the ideal thin lens's, and it grows with D."""
    results = synthetic_results()
    for f_number, thin, real in ((8.0, 0.05, 0.06), (2.0, 0.05, 0.30)):
        notes = {"f_number": f_number, "half_field_deg": 30.0}
        results["rows"] += [result_row("break", f"f/{f_number:g}: ideal thin lens", [thin], [0.01], **notes),
                            result_row("break", f"f/{f_number:g}: real plano-convex lens", [real], [0.01], **notes)]
    text = validate_report._real_lens_finding(results)
    slow, fast = clause(text, "f/8.00"), clause(text, "f/2.00")
    # f/8: 6 % against 5 % (1.2 x, model error sqrt(0.06^2 - 0.01^2)): holds; f/2: 30 % against 5 % (6.0 x): broken.
    assert percents(slow) == pytest.approx([0.06, 0.05, np.sqrt(0.06**2 - 0.01**2)], abs=5e-5)
    assert "1.2 x" in slow and "holds" in slow and "wrong" not in slow
    assert percents(fast) == pytest.approx([0.30, 0.05, np.sqrt(0.30**2 - 0.01**2)], abs=5e-5)
    assert "6.0 x" in fast and "wrong" in fast and "holds" not in fast
    assert "grows" in text  # 30 % at f/2 against 6 % at f/8
    assert validate_report._real_lens_finding(results) in "\n".join(validate_report.conclusion(results))


def test_real_lens_cases_get_exactly_their_f_number():
    # room's synthetic 160 mm aperture is faster than any real-lens case: it must be set, not kept
    from focalstack.scenes import load_scene
    from focalstack.validation.cases import breaking_overrides

    kept = load_scene("room", breaking_overrides("room", f_number=8.0)).camera
    exact = load_scene("room", breaking_overrides("room", f_number=8.0, exact_aperture=True)).camera
    assert kept.aperture_diameter == pytest.approx(0.16)
    assert exact.focal_length / exact.aperture_diameter == pytest.approx(8.0)


def test_a_report_is_replaced_as_one_set_or_not_at_all(tmp_path, monkeypatch):
    """A report that fails half-way (after its first figures) leaves the old report byte-identical."""
    out = tmp_path / "r"
    validate_report.write_report(synthetic_results(), out, made_by={"run": 1})
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert {"report.md", "results.json"} < set(before) and any(n.endswith(".png") for n in before)

    def broken(*args, **kwargs):
        raise FocalstackError("the disk is full")

    monkeypatch.setattr(validate_report, "conclusion", broken)  # after every figure is drawn
    with pytest.raises(FocalstackError, match="full"):
        validate_report.write_report(synthetic_results(), out, made_by={"run": 2})
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_cli_leaves_no_folder_when_the_validation_fails(tmp_path, capsys, monkeypatch):
    def failing(*args, **kwargs):
        raise FocalstackError("the renderer ran out of memory")

    import focalstack.cli.validate as command

    monkeypatch.setattr(command, "run_validation", failing)
    assert main(["validate", "disks", "--quick", "--quiet", "--out", str(tmp_path / "v" / "w")]) == 2
    assert "out of memory" in capsys.readouterr().err and not (tmp_path / "v").exists()
