"""``focalstack compare``: the report's numbers are the scores of the files it was given."""

import json
import re

import numpy as np
import pytest
from test_recon_cli import CAMERA, smooth_lightfield

from focalstack.cli import main
from focalstack.files import LightField, write_lightfield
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
