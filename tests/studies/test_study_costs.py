"""The scaling study (exponent fits and report) and the stability study at scale (ray-traced disks)."""

import json

import numpy as np
import pytest

from focalstack.studies import run_study
from focalstack.studies.scaling import LINEAR_LIMIT, exponents

TINY = dict(quick=True, scheduler="sync", progress=False)


def results(directory):
    return json.loads((directory / "results.json").read_text())


# ---------------------------------------------------------------------- the exponents
def test_scaling_exponents_flag_a_quadratic_step_and_pass_a_linear_one():
    """Synthetic timings: one step linear plus a fixed overhead, one quadratic, one that allocates nothing."""
    rng = np.random.default_rng(2)
    sizes = np.geomspace(1e4, 3e6, 6)
    rows = [{"size": float(n), "steps": {
        "forward": {"seconds": 1e-8 * n * np.exp(rng.normal(0, 0.05)) + 1e-4, "bytes": 8 * n},
        "direct:setup": {"seconds": 1e-12 * n**2 * np.exp(rng.normal(0, 0.05)), "bytes": 16 * n},
        "gd:iteration": {"seconds": 2e-8 * n**1.5, "bytes": 0}}} for n in sizes]
    fits = exponents(rows)
    assert fits["forward"]["time"]["exponent"] < LINEAR_LIMIT and not fits["forward"]["superlinear"]
    assert fits["forward"]["memory"]["exponent"] == pytest.approx(1.0, abs=1e-9)
    quad = fits["direct:setup"]
    assert quad["time"]["low"] < 2.0 < quad["time"]["high"] and quad["time"]["exponent"] == pytest.approx(2, abs=0.05)
    assert quad["superlinear"] and quad["significant"] and quad["expected"]
    g = fits["gd:iteration"]
    assert g["time"]["exponent"] == pytest.approx(1.5, abs=1e-9) and g["superlinear"] and not g["expected"]
    assert g["memory"] is None  # nothing allocated: no exponent


# ---------------------------------------------------------------------- the scaling study itself
@pytest.mark.slow
def test_scaling_study_measures_every_step_and_reports_its_exponents(tmp_path, drjit_threads):
    grids = [[12, 3], [16, 3], [20, 5]]
    run_study("scaling", tmp_path, grids=grids, solvers=["direct", "gd"], repeats=1, **TINY)
    out = results(tmp_path / "scaling")
    rows, summary = sorted(out["rows"], key=lambda r: r["size"]), out["summary"]
    text = (tmp_path / "scaling" / "summary.md").read_text()
    steps = ["render_stack", "render_lightfield", "resample", "forward", "adjoint",
             "direct:setup", "direct:iteration", "gd:setup", "gd:iteration"]
    for (res, views), r in zip(grids, rows):
        assert r["size"] == res**2 * views**2
        assert set(r["steps"]) == set(steps)
        planes = r["planes"]
        stack = r["steps"]["render_stack"]
        assert stack["samples"] == out["config"]["spp"] * planes * res**2  # every stack pixel of every plane
        # tracemalloc sees the arrays each step makes: at least the stack it returns (forward), the light field
        # (adjoint; float64 on the operator's grid).
        assert r["steps"]["forward"]["bytes"] >= 8 * planes * res**2
        assert r["steps"]["adjoint"]["bytes"] >= 8 * np.prod(r["light_field_shape"])
        assert all(r["steps"][s]["seconds"] > 0 for s in steps if not s.endswith(":setup"))
    assert set(summary["exponents"]) == set(steps)
    assert summary["sizes"] == [r["size"] for r in rows]
    assert "ray-traced" in text and f"{out['config']['spp']} spp" in text and "12 px x 3^2 views" in text
    for step, fit in summary["exponents"].items():
        assert f"| {step} |" in text
        if fit["time"] is not None:
            assert f"{fit['time']['exponent']:.2f} [" in text  # the summary quotes this run's exponents
    assert (tmp_path / "scaling" / "scaling.png").is_file()


# ---------------------------------------------------------------------- stability at scale
@pytest.mark.slow
def test_stability_at_scale_rows_carry_the_users_messages(tmp_path, drjit_threads):
    options = dict(scenes=[["disks", "render"]], scale_resolution=24, scale_views=3, scale_spp=4,
                   scale_lightfield_spp=2)
    run_study("stability", tmp_path, **options, **TINY)
    out = results(tmp_path / "stability")
    rows, scale = out["rows"], out["summary"]["at_scale"]
    assert rows and {r["stack"] for r in rows} == {"rendered"} and "ray-traced" in scale["data"]
    assert "24 px" in scale["data"] and "4 spp" in scale["data"]
    by = {(r["case"], r["value"]): r for r in rows}
    for r in rows:
        assert r["detected"] == bool(r["messages"]) and all("\n" not in m for m in r["messages"])
    assert by[("step", 0.99)]["max_re"] is not None
    refused = by[("step", 1.01)]
    assert any("convergence limit" in m for m in refused["messages"]) and refused["max_re"] is None
    assert any("single plane" in m for m in by[("planes", 1)]["messages"])
    assert any("record the same image" in m for m in by[("coincident", 1e-4)]["messages"])
    assert any("outside the working range" in m for m in by[("outside", 1.0)]["messages"])
    assert by[("outside", -0.2)]["messages"][-1].startswith("error: ")
    b = scale["boundaries"]
    assert b["step"]["first_detected"] == 1.01 and b["planes"]["first_detected"] == 1
    text = (tmp_path / "stability" / "summary.md").read_text()
    assert "At scale: ray-traced disks" in text and b["step"]["message"].replace("|", "\\|") in text
    # The renders are kept: a fresh run (points removed) renders nothing and gets the same numbers.
    renders = sorted((tmp_path / "stability" / "renders").iterdir())
    assert renders and all(p.suffix == ".pkl" for p in renders)
    stamps = {p: p.stat().st_mtime_ns for p in renders}
    for p in (tmp_path / "stability" / "points").iterdir():
        p.unlink()
    run_study("stability", tmp_path, **options, **TINY)
    assert {p: p.stat().st_mtime_ns for p in sorted((tmp_path / "stability" / "renders").iterdir())} == stamps
    again = {(r["case"], r["value"]): r["max_re"] for r in results(tmp_path / "stability")["rows"]}
    assert again == {k: r["max_re"] for k, r in by.items()}
