"""``focalstack compare``: the report's numbers are the scores of the files it was given."""

import json
import re
import warnings

import numpy as np
import pytest
from test_recon_cli import CAMERA, smooth_lightfield

from focalstack.cli import main
from focalstack.files import LightField, read_lightfield, write_lightfield
from focalstack.lightfield.comparison import error_gain, re_figure, view_scales, views_figure
from focalstack.plotting import FLOOR_LABEL, OBJECTS_LABEL, object_depths
from focalstack.recon.metrics import TRUTH_LIMITED_FACTOR, TruthFloorWarning, recorded_truth_floor, score_lightfield
from focalstack.recon.operators import FocalStackOperator

#: Relative errors of the two reconstructions: each is the truth scaled by 1 + e.
ERRORS = {"small": 0.01, "large": 0.1}


@pytest.fixture(scope="module")
def lightfields(tmp_path_factory):
    """The truth and reconstructions ``(1 + e) truth``, whose scores are known without the metrics code.

    The refocus operator is linear, so every refocused image of ``(1 + e) L`` is ``(1 + e)`` times
    that of ``L``: RE(p) = e at every depth. Each view's error is ``e`` times the true view, so its
    PSNR is ``20 log10(R / (e rms(view)))`` with ``R`` the range of the true views.
    """
    root = tmp_path_factory.mktemp("report")
    margin = FocalStackOperator(CAMERA).margin
    truth = LightField(smooth_lightfield(CAMERA, margin).astype(np.float32), CAMERA, margin, {"scene": "test"})
    scaled = [LightField((truth.data * np.float32(1 + e)), CAMERA, margin) for e in ERRORS.values()]
    paths = [write_lightfield(root / f"{name}.exr", lf) for name, lf in zip(ERRORS, scaled)]
    write_lightfield(root / "truth.exr", truth)
    return root, truth, scaled, paths


def table_row(text, label):
    """The cells of the score table's row for ``label``."""
    line = next(t for t in text.splitlines() if t.startswith(f"| {label} |"))
    return [c.strip() for c in line.strip("|").split("|")]


def test_report_tabulates_the_scores(lightfields):
    root, truth, _, paths = lightfields
    out = root / "out"
    assert main(["compare", *map(str, paths), "--truth", str(root / "truth.exr"), "-o", str(out)]) == 0
    written = json.loads((out / "scores.json").read_text())
    scores = written["reconstructions"]
    assert written["baseline"] is None   # no --stack: no trivial baseline to score
    m = truth.margin
    views = truth.data[CAMERA.open_cells][:, m:-m, m:-m].astype(np.float64)  # the reference field of view
    data_range = views.max() - views.min()
    q, p = [int(c) for c in np.argwhere(CAMERA.open_cells).mean(axis=0).round()]
    central = truth.data[q, p, m:-m, m:-m].astype(np.float64)
    text = (out / "report.md").read_text()
    for record, (label, e) in zip(scores, ERRORS.items()):
        psnr = 20 * np.log10(data_range / (e * np.sqrt(np.mean(central**2))))
        assert record["max_re"] == pytest.approx(e, rel=1e-4) and record["mean_re"] == pytest.approx(e, rel=1e-4)
        assert all(r["re"] == pytest.approx(e, rel=1e-4) for r in record["re"])
        assert record["psnr"] == pytest.approx(psnr, abs=1e-3)
        cells = table_row(text, label)
        assert float(cells[2]) == pytest.approx(e, abs=1e-4) and float(cells[3]) == pytest.approx(e, abs=1e-4)
        assert float(cells[4]) == pytest.approx(psnr, abs=0.006)
    assert re.findall(r"\*\*(\w+)\*\* \(([0-9.]+)\)", text) == [("small", "0.0100")]  # the winner and its RE
    for figure in ("refocus_error.png", "views.png", "refocus.png"):
        assert (out / figure).read_bytes()[:4] == b"\x89PNG" and f"({figure})" in text


def test_bad_figure_argument_is_one_line(lightfields, tmp_path, capsys):
    root, _, _, paths = lightfields
    assert main(["compare", str(paths[0]), "--truth", str(root / "truth.exr"), "-o", str(tmp_path / "o"),
                 "--figure", "no-equals-sign"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "CAPTION=FILE.png" in err[0]
    assert not (tmp_path / "o" / "report.md").exists()


# ---------------------------------------------------------------------- the report's figures
#: A rendered truth's record: its predicted noise floor and the scene it was rendered from
#: (two objects inside CAMERA's working range, 0.6 m to 1.5 m, one beyond it).
RENDERED = {"scene": "disks", "sampling": {"lightfield": {"predicted_floor": {"max_re": 0.003, "psnr_min": 41.0}}},
            "scene_source": {"disks": [{"name": "front", "distance": 0.8}, {"name": "back", "distance": 1.2},
                                       {"name": "beyond", "distance": 4.0}]}}


@pytest.fixture(scope="module")
def rendered(lightfields):
    """The truth of :func:`lightfields` with a render's record, and every light field's score against it."""
    _, truth, scaled, _ = lightfields
    truth = LightField(truth.data, CAMERA, truth.margin, RENDERED)
    with pytest.warns(TruthFloorWarning, match="within 4x of the truth's own noise floor 0.003"):  # the 0.01 error
        scores = [score_lightfield(lf, truth) for lf in scaled]
    return truth, scaled, scores


def test_re_figure_draws_the_truth_floor_and_the_objects(rendered):
    truth, _, scores = rendered
    ax = re_figure(scores, list(ERRORS), CAMERA, floor=recorded_truth_floor(truth),
                   objects=object_depths(truth.provenance)).axes[0]
    floor = [line for line in ax.get_lines() if line.get_label().startswith(FLOOR_LABEL)]
    assert len(floor) == 1 and np.allclose(floor[0].get_ydata(), 0.003) and floor[0].get_linestyle() == "--"
    assert "max RE 0.003" in floor[0].get_label()
    band = [p for p in ax.patches if "limited by the truth" in p.get_label()]
    assert len(band) == 1 and band[0].get_y() + band[0].get_height() == pytest.approx(TRUTH_LIMITED_FACTOR * 0.003)
    # Errors of 0.01 and 0.1 and the floor span decades: a logarithmic axis showing all of them.
    assert ax.get_yscale() == "log" and ax.get_ylim()[0] < 0.003 and ax.get_ylim()[1] > 0.1
    assert band[0].get_y() <= ax.get_ylim()[0]  # the band reaches the bottom of the axes
    rug = [line for line in ax.get_lines() if line.get_color() == "tab:green"]
    assert [line.get_xdata()[0] for line in rug] == pytest.approx([800.0, 1200.0])  # mm; 4 m is off the sweep
    (top,) = ax.child_axes
    assert [t.get_text() for t in top.get_xticklabels()] == ["front", "back"]
    assert OBJECTS_LABEL in ax.get_legend_handles_labels()[1]


def test_re_figure_without_a_record_draws_neither(lightfields):
    _, truth, scaled, _ = lightfields
    ax = re_figure([score_lightfield(lf, truth) for lf in scaled], list(ERRORS), CAMERA,
                   floor=recorded_truth_floor(truth), objects=object_depths(truth.provenance)).axes[0]
    labels = [line.get_label() for line in ax.get_lines()]
    assert not any(label.startswith(FLOOR_LABEL) for label in labels) and OBJECTS_LABEL not in labels
    assert not ax.child_axes and not ax.patches


def test_views_figure_error_row_has_a_gain_and_a_colour_bar_and_no_empty_truth_panel(rendered):
    truth, scaled, _ = rendered
    named = [("truth", truth)] + list(zip(ERRORS, scaled))
    white, gain = view_scales(named, truth)
    fig = views_figure(named, truth, white=white, gain=gain)
    images = [ax for ax in fig.axes if ax.get_images()]
    assert len(images) == 2 * len(named) - 1  # no error panel for the truth against itself
    for ax in images:
        assert np.any(np.asarray(ax.get_images()[0].get_array()) != 0)
    errors = [ax for ax in images if "truth|" in ax.get_title()]
    assert [ax.get_title() for ax in errors] == [f"|{name} - truth| x {gain:g}" for name in ERRORS]
    assert all(ax.get_images()[0].get_clim() == pytest.approx((0, white / gain)) for ax in errors)
    bars = [ax for ax in fig.axes if ax.get_label() == "<colorbar>"]
    assert len(bars) == 2 and any("|error|" in ax.get_ylabel() and "radiance" in ax.get_ylabel() for ax in bars)
    # The gain (1, 2 or 5 times a power of ten) brings the errors' 99.5th percentile to within 2.5x of white.
    shown = [np.ma.getdata(ax.get_images()[0].get_array()) for ax in errors]
    level = np.percentile(np.concatenate([np.ravel(image) for image in shown]), 99.5)
    assert 1.0 <= white / (gain * level) < 2.5
    assert gain / 10 ** np.floor(np.log10(gain)) in (1.0, 2.0, 5.0)


@pytest.mark.parametrize("level, expected", [(0.013, 50.0), (0.1, 10.0), (0.3, 2.0), (0.6, 1.0), (2.0, 1.0),
                                             (0.0, 1.0)])
def test_error_gain_is_one_two_or_five_times_a_power_of_ten(level, expected):
    assert error_gain(1.0, [np.full((4, 4), level)]) == expected


def test_report_captions_say_what_the_figures_draw(lightfields, rendered):
    root, *_ = lightfields
    truth, *_ = rendered
    write_lightfield(root / "rendered_truth.exr", truth)
    reports = {}
    for name in ("truth.exr", "rendered_truth.exr"):
        out = root / f"captions_{name}"
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", TruthFloorWarning)
            assert main(["compare", str(root / "small.exr"), str(root / "large.exr"), "--truth", str(root / name),
                         "-o", str(out), "--figure", f"An extra figure={out.parent / 'truth.exr'}"]) == 0
        # Only the truth that records its floor can say a score is limited by it.
        assert any(issubclass(w.category, TruthFloorWarning) for w in caught) == (name == "rendered_truth.exr")
        reports[name] = (out / "report.md").read_text()
    plain, recorded = reports["truth.exr"], reports["rendered_truth.exr"]
    assert "max RE 0.0030" in recorded and "front 800.0 mm, back 1200.0 mm" in recorded and "beyond" not in recorded
    assert "records no noise floor" in plain and "green ticks" not in plain
    named = [("truth", truth)] + [(name, read_lightfield(root / f"{name}.exr")) for name in ERRORS]
    assert re.search(r"gain x (\d+)", recorded).group(1) == f"{view_scales(named, truth)[1]:g}"
    assert "](../truth.exr)" in plain  # every --figure is linked
