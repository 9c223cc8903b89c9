"""The issue-18 panel at its smallest (``bench/panel.py --quick``): every data-chosen default near its best.

Slow tier: it ray traces the ``disks`` and the ``room`` at 48 px (once, into the test's render cache) and
sweeps each solver's parameter with the truth. The full panel (48 and 64 px) is ``make bench``'s.
"""

import importlib.util
from pathlib import Path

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
@pytest.mark.xfail(strict=True, reason="issue 18 open: tv ends worse than prior on the disks (rendered, without "
                                       "their record, at 1e4 photons) and on the room at 1e4 photons")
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
