"""``focalstack recon`` and ``focalstack score`` end to end on a small synthetic scene."""

import json

import numpy as np
import pytest

from focalstack.camera import Camera, Plane
from focalstack.cli import main
from focalstack.cli.score import score_figure
from focalstack.files import FocalStack, LightField, read_lightfield, write_lightfield, write_stack
from focalstack.plotting import FLOOR_LABEL, object_depths
from focalstack.recon.metrics import score_lightfield
from focalstack.recon.operators import FocalStackOperator, refocus_operator

CAMERA = Camera(0.05, 0.006, 10e-6, (20, 22),
                (Plane.graphene(0.0505), Plane.graphene(0.0515), Plane.opaque(0.053)), views=(3, 3),
                working_range=(0.6, 1.5))


def smooth_lightfield(camera, margin):
    """Two textured layers at different depths: each view is the scene shifted by its parallax."""
    op = FocalStackOperator(camera, margin=margin)
    yy, xx = np.mgrid[:op.grid[0], :op.grid[1]].astype(float)
    out = np.zeros(op.shape_in)
    for q, p in np.argwhere(camera.open_cells):
        shift = 1.5 * (p - 1) + 0.5 * (q - 1)
        out[q, p] = 1.0 + 0.4 * np.sin((xx + shift) / 2.5) * np.cos((yy - shift) / 3.0)
    return out


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    root = tmp_path_factory.mktemp("recon")
    op = FocalStackOperator(CAMERA)
    truth = smooth_lightfield(CAMERA, op.margin)
    write_lightfield(root / "truth.exr", LightField(truth.astype(np.float32), CAMERA, op.margin, {"made": "test"}))
    stack = op.forward(truth)
    write_stack(root / "stack.exr", FocalStack(stack.astype(np.float32), CAMERA, "matched", {"made": "test"}))
    return root, truth, stack


@pytest.mark.parametrize("command", ["recon", "score"])
def test_help(command, capsys):
    assert main([command, "--help"]) == 0
    assert "Usage:" in capsys.readouterr().out


def test_recon_records_solver_and_history_and_refits_the_stack(files, capsys):
    root, truth, stack = files
    out = root / "direct.exr"
    assert main(["recon", str(root / "stack.exr"), "-o", str(out), "--solver", "direct", "--weighting", "paper",
                 "--lambda", "1e-6", "--truth", str(root / "truth.exr")]) == 0
    assert "max refocusing error" in capsys.readouterr().out
    lf = read_lightfield(out)
    record = lf.extra["reconstruction"]
    assert record["solver"] == "direct" and record["history"]["settings"]["lambda"] == pytest.approx(1e-6 * CAMERA.n_planes / CAMERA.n_open)
    assert record["weighting"] == "paper" and np.allclose(record["data_weights"], 1 / CAMERA.weights)
    assert len(record["history"]["max_re"]) == 1 and lf.provenance["stack_provenance"] == {"made": "test"}
    # Refocusing the reconstruction at a measured plane (with its weight) returns the measured image.
    for i, (d, w) in enumerate(zip(CAMERA.plane_distances, CAMERA.weights)):
        image = w * refocus_operator(CAMERA, d, margin=lf.margin).forward(lf.data.astype(float))[0]
        assert np.linalg.norm(image - stack[i]) < 2e-3 * np.linalg.norm(stack[i])


@pytest.mark.parametrize("solver, extra", [("gd", []), ("cg", ["--iterations", "5"]), ("tv", ["--iterations", "5"])])
def test_recon_iterative_solvers(files, solver, extra):
    root, truth, stack = files
    out = root / f"{solver}.exr"
    assert main(["recon", str(root / "stack.exr"), "-o", str(out), "--solver", solver, "--views", "3",
                 "--margin", "4", *extra]) == 0
    lf = read_lightfield(out)
    history = lf.extra["reconstruction"]["history"]
    expected = {"gd": 25, "cg": 5, "tv": 5}
    assert lf.margin == 4 and len(history["residual"]) == expected[solver]
    if solver == "tv":  # starts from the prior's fit and regularises it: the residual grows
        assert 0 < history["settings"]["weight"] and history["settings"]["choice"] == "laplace"
    else:
        assert history["residual"][-1] < history["residual"][0]


def test_score_json_and_plot(files, capsys):
    root, truth, stack = files
    main(["recon", str(root / "stack.exr"), "-o", str(root / "rec.exr"), "--solver", "direct"])
    capsys.readouterr()
    plot = root / "score.png"
    assert main(["score", str(root / "rec.exr"), "--truth", str(root / "truth.exr"), "--json",
                 "--plot", str(plot)]) == 0
    result = json.loads(capsys.readouterr().out)
    assert set(result) >= {"re", "max_re", "mean_re", "psnr", "ssim"}
    assert len(result["re"]) == 25 and result["re"][0]["depth"] == pytest.approx(0.6)
    assert 0 < result["max_re"] < 0.2 and result["mean_re"] <= result["max_re"]
    assert plot.read_bytes()[:4] == b"\x89PNG"
    # A perfect reconstruction scores RE = 0 and infinite PSNR, which strict JSON writes as null.
    assert main(["score", str(root / "truth.exr"), "--truth", str(root / "truth.exr"), "--json"]) == 0
    perfect = json.loads(capsys.readouterr().out)
    assert perfect["max_re"] == 0 and perfect["psnr"] is None and perfect["ssim"] == pytest.approx(1.0)


def _nan_stack(root):
    data = np.ones((3, 20, 22), np.float32)
    data[1, 3, 4] = np.nan
    write_stack(root / "nan.exr", FocalStack(data, CAMERA, "matched"))
    return root / "nan.exr"


def _other_truth(root):
    cam = CAMERA.with_grid(views=5)
    write_lightfield(root / "other.exr", LightField(np.ones((5, 5, 20, 22), np.float32), cam))
    return root / "other.exr"


def _plain_exr(root):
    import OpenEXR

    path = root / "plain.exr"
    with OpenEXR.File({"type": OpenEXR.scanlineimage}, {"Y": np.ones((4, 4), np.float32)}) as exr:
        exr.write(str(path))
    return path


@pytest.mark.parametrize("make_args, message", [
    (lambda r: ["recon", str(r / "truth.exr"), "-o", str(r / "bad.exr")], "not a focalstack focal stack"),
    (lambda r: ["recon", str(_nan_stack(r)), "-o", str(r / "bad.exr")], "NaN"),
    (lambda r: ["recon", str(r / "stack.exr"), "-o", str(r / "bad.exr"), "--truth", str(_other_truth(r))],
     "differ in views"),
    (lambda r: ["recon", str(r / "stack.exr"), "-o", str(r / "bad.exr"), "--solver", "gd", "--lambda", "1"],
     "does not apply to gd"),
    (lambda r: ["recon", str(r / "stack.exr"), "-o", str(r / "bad.exr"), "--solver", "tv", "--lambda", "0"],
     "must be positive for tv"),
    (lambda r: ["recon", str(r / "stack.exr"), "-o", str(r / "bad.exr"), "--margin", "-2"], "margin"),
    (lambda r: ["score", str(_plain_exr(r)), "--truth", str(r / "truth.exr")], "no 'lightfield' attribute"),
    (lambda r: ["score", str(r / "truth.exr"), "--truth", str(_other_truth(r))], "differ in views"),
    (lambda r: ["score", str(r / "stack.exr"), "--truth", str(r / "truth.exr")], "it is a focal stack"),
])
def test_bad_input_is_one_line_and_writes_nothing(files, capsys, make_args, message):
    root = files[0]
    assert main(make_args(root)) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err and err.startswith("focalstack: error:")
    assert not (root / "bad.exr").exists()


def test_score_plot_marks_the_truth_floor_and_the_objects(files):
    """``score --plot``: the floor line at the recorded (or measured, per depth) floor, the objects named."""
    _, truth, _ = files
    margin = FocalStackOperator(CAMERA).margin
    true = LightField(truth, CAMERA, margin, {"scene_source": {"disks": [{"name": "near", "distance": 0.7}]},
                                             "sampling": {"lightfield": {"predicted_floor": {"max_re": 0.002}}}})
    result = score_lightfield(LightField(truth * 1.05, CAMERA, margin), true)
    objects = object_depths(true.provenance)
    fig = score_figure(result["sweep"], result["quality"], floor=result["truth_floor_max_re"], objects=objects)
    ax = fig.axes[0]
    (floor,) = [line for line in ax.get_lines() if line.get_label().startswith(FLOOR_LABEL)]
    assert np.allclose(floor.get_ydata(), 0.002) and "predicted" in floor.get_label()
    assert [t.get_text() for t in ax.child_axes[0].get_xticklabels()] == ["near"]
    assert any(a.get_label() == "<colorbar>" and a.get_ylabel() == "PSNR [dB]" for a in fig.axes)
    measured = np.linspace(0.001, 0.003, len(result["sweep"]["depths"]))
    ax = score_figure(result["sweep"], result["quality"], floor=0.003, floor_per_depth=measured).axes[0]
    (floor,) = [line for line in ax.get_lines() if line.get_label().startswith(FLOOR_LABEL)]
    assert np.allclose(floor.get_ydata(), measured) and np.allclose(floor.get_xdata(),
                                                                    np.asarray(result["sweep"]["depths"]) * 1e3)
    assert "measured" in floor.get_label() and not ax.child_axes
