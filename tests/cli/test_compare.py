"""``focalstack compare`` with ``--stack`` and ``--refocus-depth`` on the analytic disks scene.

The oracles: the disks' positions and distances in the scene file (where each disk is sharp
when refocused), the definition of the trivial baseline (a matched stack's reference plane
divided by its weight is the truth refocused on the reference plane, so the baseline's
refocused image there is exact), and the scores of the light fields computed directly.
"""

import json
import re

import numpy as np
import pytest
from test_comparison import table_row

from focalstack.cli import main
from focalstack.files import FocalStack, LightField, read_image_exr, write_lightfield, write_stack
from focalstack.lightfield.products import PRODUCT_ATTRIBUTE
from focalstack.recon.metrics import score_lightfield
from focalstack.recon.reconstruct import reconstruct, trivial_lightfield
from focalstack.studies.problems import make_problem, problem_point
from focalstack.studies.study import study_scene

POINT = dict(scene="disks", source="analytic", resolution=64, views=7, supersample=2)


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    """Truth, noise-free matched stack, a ``direct`` reconstruction and the report of ``compare`` on them."""
    root = tmp_path_factory.mktemp("compare")
    problem = make_problem(problem_point(**POINT))
    cam = problem.camera
    truth = LightField(problem.truth.astype(np.float32), cam, problem.operator.margin, {"scene": "disks"})
    stack = FocalStack(problem.stack.astype(np.float32), cam, "matched", {"scene": "disks"})
    write_lightfield(root / "truth.exr", truth)
    write_stack(root / "stack.exr", stack)
    write_lightfield(root / "direct.exr", reconstruct(stack, solver="direct"))
    disks = study_scene(POINT["scene"], resolution=POINT["resolution"], views=POINT["views"], planes=5,
                        rule="fourier", layers=1).objects["disks"]
    depths = [d["distance"] for d in disks] + [float(cam.focus_distances[cam.reference_index])]
    out = root / "out"
    args = ["compare", str(root / "direct.exr"), "--truth", str(root / "truth.exr"), "--stack",
            str(root / "stack.exr"), "-o", str(out)]
    assert main(args + [a for z in depths for a in ("--refocus-depth", str(z))]) == 0
    return root, out, truth, stack, disks, depths


def refocused(out, name, depth):
    """The refocused image ``compare`` wrote for ``name`` at ``depth`` [m]."""
    return read_image_exr(out / "refocus" / f"{name}_{depth * 1e3:.1f}mm.exr", PRODUCT_ATTRIBUTE)[0]["Y"]


def test_baseline_row_is_the_trivial_light_field_scored(report):
    root, out, truth, stack, _, _ = report
    expected = score_lightfield(trivial_lightfield(stack, margin=truth.margin), truth)
    scores = json.loads((out / "scores.json").read_text())
    baseline, (direct,) = scores["baseline"], scores["reconstructions"]
    assert baseline["max_re"] == pytest.approx(expected["max_re"], rel=1e-9)
    assert baseline["psnr"] == pytest.approx(expected["psnr"], rel=1e-9)
    text = (out / "report.md").read_text()
    cells = table_row(text, "trivial baseline")
    assert float(cells[2]) == pytest.approx(expected["max_re"], abs=1e-4) and float(cells[3]) == 1.0
    # direct beats the baseline here, and its fraction is the ratio of the two scores
    fraction = float(table_row(text, "direct")[3])
    assert fraction == pytest.approx(direct["max_re"] / baseline["max_re"], abs=1e-3) and fraction < 0.5
    assert text.index("| trivial baseline |") < text.index("| direct |")
    lines = text.splitlines()
    separator = lines[lines.index(next(t for t in lines if t.startswith("| reconstruction |"))) + 1]
    assert separator.count("|") == len(cells) + 1   # one alignment cell per column


def test_parameters_are_those_the_file_records(report):
    root, out, *_ = report
    from focalstack.files import read_lightfield

    settings = read_lightfield(root / "direct.exr").extra["reconstruction"]["history"]["settings"]
    text = (out / "report.md").read_text()
    cell = next(t for t in reversed(text.splitlines()) if t.startswith("| direct |"))  # the parameters table
    assert float(re.search(r"lambda ([0-9.e+-]+)", cell).group(1)) == pytest.approx(settings["lambda"], rel=5e-3)


def gradient_energy(image, mask):
    gy, gx = np.gradient(image.astype(np.float64))
    return float(np.sum((gx**2 + gy**2)[mask]))


def disk_masks(camera, disks):
    """Pixels well inside each disk's image in the central view (the back one where the front does not hide it)."""
    ny, nx = camera.resolution
    rows, cols = np.mgrid[:ny, :nx]
    inside = []
    for d in disks:  # pinhole projection through the lens centre onto the reference plane
        k = camera.reference_distance / (d["distance"] * camera.pixel_pitch)
        col, row = (nx - 1) / 2 + d["center"][0] * k, (ny - 1) / 2 - d["center"][1] * k
        inside.append((np.hypot(rows - row, cols - col), d["radius"] * k))
    (r_front, big_front), (r_back, big_back) = inside
    return r_front < 0.8 * big_front, (r_back < 0.8 * big_back) & (r_front > 1.1 * big_front)


def test_refocused_images_are_sharp_at_each_disks_depth(report):
    _, out, truth, _, disks, depths = report
    assert [d["name"] for d in disks] == ["front", "back"]
    masks = disk_masks(truth.camera, disks)
    for name in ("truth", "direct"):
        images = [refocused(out, name, z) for z in depths[:2]]
        assert all(image.shape == truth.camera.resolution for image in images)
        for k, mask in enumerate(masks):   # each disk is sharper at its own depth than at the other's
            assert mask.sum() > 50
            assert gradient_energy(images[k], mask) > 1.5 * gradient_energy(images[1 - k], mask), (name, k)
    baseline = [refocused(out, "trivial_baseline", z) for z in depths[:2]]   # a wrong light field fails it
    assert all(gradient_energy(baseline[k], m) < 1.5 * gradient_energy(baseline[1 - k], m) for k, m in enumerate(masks))
    names = {p.name for p in (out / "refocus").iterdir()}
    assert len(names) == 3 * 3 * 2   # truth, baseline, direct at three depths, EXR and PNG


def test_baseline_is_exact_on_the_reference_plane_only(report):
    """Every baseline view is S_ref / w_ref = the truth refocused on the reference plane; elsewhere it blurs."""
    _, out, _, _, _, depths = report
    front, _, reference = depths
    np.testing.assert_allclose(refocused(out, "trivial_baseline", reference), refocused(out, "truth", reference),
                               rtol=1e-4, atol=1e-5)
    error = np.linalg.norm(refocused(out, "trivial_baseline", front) - refocused(out, "truth", front))
    assert error > 0.1 * np.linalg.norm(refocused(out, "truth", front))


def test_refocus_depth_inside_the_focal_length_is_refused(report, tmp_path, capsys):
    root, *_ = report
    assert main(["compare", str(root / "direct.exr"), "--truth", str(root / "truth.exr"), "-o", str(tmp_path / "o"),
                 "--refocus-depth", "0.01"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "0.01" in err[0] and "focal length" in err[0]
    assert not (tmp_path / "o").exists()
