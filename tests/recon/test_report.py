"""``focalstack compare``: the report's numbers are the scores of the files it was given."""

import json

import numpy as np
import pytest

from focalstack.recon.cli import main
from focalstack.recon.files import LightField, write_lightfield
from focalstack.recon.metrics import score_lightfield
from focalstack.recon.operators import FocalStackOperator

from test_recon_cli import CAMERA, smooth_lightfield


@pytest.fixture(scope="module")
def lightfields(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    margin = FocalStackOperator(CAMERA).margin
    truth = LightField(smooth_lightfield(CAMERA, margin).astype(np.float32), CAMERA, margin, {"scene": "test"})
    rng = np.random.default_rng(1)
    noisy = [LightField((truth.data + s * rng.standard_normal(truth.data.shape)).astype(np.float32), CAMERA, margin)
             for s in (0.01, 0.1)]
    paths = [write_lightfield(root / name, lf) for name, lf in zip(("small.exr", "large.exr"), noisy)]
    write_lightfield(root / "truth.exr", truth)
    return root, truth, noisy, paths


def test_report_tabulates_the_scores(lightfields):
    root, truth, noisy, paths = lightfields
    out = root / "out"
    assert main(["compare", *map(str, paths), "--truth", str(root / "truth.exr"), "-o", str(out)]) == 0
    scores = json.loads((out / "scores.json").read_text())["reconstructions"]
    for record, lf in zip(scores, noisy):
        expected = score_lightfield(lf, truth)
        assert record["max_re"] == pytest.approx(expected["max_re"], rel=1e-6)
        assert record["psnr"] == pytest.approx(expected["psnr"], rel=1e-6)
    assert scores[0]["max_re"] < scores[1]["max_re"]  # ten times the noise scores worse
    text = (out / "report.md").read_text()
    assert f"{scores[0]['max_re']:.4f}" in text and f"{scores[1]['max_re']:.4f}" in text
    assert "Lowest maximum refocusing error: **small**" in text
    for figure in ("refocus_error.png", "views.png", "refocus.png"):
        assert (out / figure).read_bytes()[:4] == b"\x89PNG" and f"({figure})" in text


def test_bad_figure_argument_is_one_line(lightfields, tmp_path, capsys):
    root, _, _, paths = lightfields
    assert main(["compare", str(paths[0]), "--truth", str(root / "truth.exr"), "-o", str(tmp_path / "o"),
                 "--figure", "no-equals-sign"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "CAPTION=FILE.png" in err[0]
    assert not (tmp_path / "o" / "report.md").exists()
