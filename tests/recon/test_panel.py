"""The issue-18 panel at its smallest (``bench/panel.py --quick``): every data-chosen default near its best.

Slow tier: it ray traces the ``disks`` and the ``room`` at 48 px (once, into the test's render cache) and
sweeps each solver's parameter with the truth. The full panel (48 and 64 px) is ``make bench``'s.
"""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]


def load_panel():
    spec = importlib.util.spec_from_file_location("panel", ROOT / "bench" / "panel.py")
    panel = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(panel)
    return panel


@pytest.fixture(scope="module", params=["disks", "room"])
def panel_rows(request, tmp_path_factory):
    """``(panel module, {data: row})`` of one scene of the small panel."""
    panel = load_panel()
    _, resolution, views = next(s for s in panel.QUICK_SCENES if s[0] == request.param)
    cache = tmp_path_factory.getbasetemp() / "panel-renders"
    stack, truth, _ = panel.panel_data(cache, request.param, resolution, views)
    return panel, {name: panel.evaluate(case, truth, progress=lambda text: None)
                   for name, case in panel.panel_stacks(stack, truth).items()}


@pytest.mark.slow
def test_the_weight_and_iteration_defaults_stay_within_their_bound(panel_rows, request):
    panel, rows = panel_rows
    if request.node.callspec.params["panel_rows"] == "disks":
        request.applymarker(pytest.mark.xfail(strict=True, reason="issue 18 open: tv's risk estimate picks 0.00114 "
                                              "on the noise-free disks, where 0.00056 is best (max RE 0.0079 against "
                                              "0.0061: 1.29x)"))
    failures = [f"{name} {solver}: default {s['default']:.4f} against best {s['best']:.4f}"
                for name, row in rows.items() for solver, s in row["solvers"].items()
                if s["ratio"] > panel.RATIO_LIMIT]
    assert not failures, failures


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="issue 18 open: tv ends worse than prior at 1e4 photons, on the disks "
                                       "and on the room (Stein's estimate of the stack's risk picks its weight)")
def test_tv_and_the_default_solver_meet_their_references(panel_rows):
    panel, rows = panel_rows
    failures = []
    for name, row in rows.items():
        tv = row["solvers"]["tv"]
        if tv["default"] > row["prior"]:
            failures.append(f"{name}: tv {tv['default']:.4f} against prior {row['prior']:.4f}")
        if row["default_solver"]["max_re"] >= row["trivial"]:
            failures.append(f"{name}: the default solver {row['default_solver']['max_re']:.4f} against the trivial "
                            f"light field {row['trivial']:.4f}")
        if row["default_solver"]["max_re"] > row["gd_paper"]:
            failures.append(f"{name}: the default solver {row['default_solver']['max_re']:.4f} against gd (paper) "
                            f"{row['gd_paper']:.4f}")
    assert not failures, failures


def test_the_laplace_factor_is_the_least_worst_ratio_of_its_sweeps(monkeypatch):
    """Two held-out sweeps, parabolas in log weight with their minima at 1x and 4x the rule's weight: the
    factor of least worst ratio lies halfway between in log (2x the shipped factor), where both ratios are equal."""
    monkeypatch.syspath_prepend(str(ROOT / "bench"))
    spec = importlib.util.spec_from_file_location("laplace_factor", ROOT / "bench" / "laplace_factor.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    weights = np.logspace(-4, 0, 161)
    cases = []
    for optimum in (1.0, 4.0):
        rule = 0.01
        re = 0.02 * (1 + np.log(weights / (rule * optimum)) ** 2)
        cases.append({"rule_weight": rule, "best": 0.02, "sweep": list(zip(weights, re))})
    assert bench.interpolated_re(cases[0]["sweep"], 0.01) == pytest.approx(0.02, rel=1e-3)
    worst = [bench.worst_ratio(cases, f) for f in bench.FACTORS]
    chosen = bench.FACTORS[int(np.argmin(worst))]
    assert chosen / bench.LAPLACE_FACTOR == pytest.approx(2.0, rel=0.03)
    assert min(worst) == pytest.approx(1 + np.log(2.0) ** 2, rel=1e-2)
