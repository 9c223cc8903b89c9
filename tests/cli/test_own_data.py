"""Nothing a user types destroys their data: outputs never replace inputs, reports are one set,
headers and numbers cannot crash a command (issue 23's cases, one test each)."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import OpenEXR
import pytest
from test_bad_input import CAMERA, assert_one_line_error, run

from focalstack.files import FocalStack, LightField, write_lightfield, write_stack
from focalstack.lightfield.synthesis import synthesize_stack


def digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture()
def files(tmp_path):
    rng = np.random.default_rng(1)
    lf = LightField(rng.uniform(0.5, 1.5, (*CAMERA.views, 16, 18)) * CAMERA.open_cells[..., None, None], CAMERA, 2)
    write_lightfield(tmp_path / "LF.exr", lf)
    write_lightfield(tmp_path / "T.exr", lf)
    write_stack(tmp_path / "S.exr", synthesize_stack(lf))
    return tmp_path


@pytest.mark.parametrize("command", [
    ["refocus", "LF.exr", "-o", "LF.png", "--depth", "1"],       # the EXR beside the PNG is the input
    ["refocus", "LF.exr", "-o", "LF.exr", "--depth", "1"],
    ["recon", "S.exr", "-o", "S.exr"],
    ["recon", "S.exr", "-o", "T.exr", "--truth", "T.exr"],
    ["synth", "LF.exr", "-o", "LF.exr"],
    ["score", "LF.exr", "--truth", "T.exr", "--plot", "LF.exr"],
    ["score", "LF.exr", "--truth", "T.exr", "--plot", "T.exr"],
    ["score", "LF.exr", "--truth", "T.exr", "--plot", "./sub/../T.exr"],
    ["stereo", "LF.exr", "-o", "LF", "--baseline", "0.0005"],    # fine: LF_left.exr ... are new
    ["depth", "LF.exr", "-o", "x", "--depths", "4"],
])
def test_an_output_that_is_an_input_is_refused_before_any_work(files, capfd, monkeypatch, command):
    monkeypatch.chdir(files)
    (files / "sub").mkdir()
    before = {p.name: digest(p) for p in files.glob("*.exr")}
    status, out, err = run(command, capfd)
    if command[0] in ("stereo", "depth"):
        assert status == 0, err
    else:
        assert_one_line_error(status, out, err, "refusing to write")
    assert {name: digest(files / name) for name in before} == before


def test_a_folder_output_refuses_to_replace_an_input(files, capfd, monkeypatch):
    monkeypatch.chdir(files)
    (files / "report").mkdir()
    (files / "report" / "views.png").write_bytes(b"my figure")
    assert_one_line_error(*run(["compare", "LF.exr", "--truth", "T.exr", "-o", "report",
                                "--figure", "mine=report/views.png"], capfd), "would replace the input")
    assert (files / "report" / "views.png").read_bytes() == b"my figure"


def test_a_report_is_one_set(files, capfd):
    out = files / "report"
    assert run(["compare", files / "LF.exr", "--truth", files / "T.exr", "--stack", files / "S.exr", "-o", out],
               capfd)[0] == 0
    first = {p.relative_to(out): digest(p) for p in out.rglob("*") if p.is_file()}
    assert {"report.md", "scores.json", "stack.png"} <= {str(p) for p in first}
    # Refused: a depth inside the focal length. The old set is left whole, nothing new beside it.
    assert_one_line_error(*run(["compare", files / "LF.exr", "--truth", files / "T.exr", "-o", out,
                                "--refocus-depth", "0.01"], capfd), "focal length")
    assert {p.relative_to(out): digest(p) for p in out.rglob("*") if p.is_file()} == first
    # A new report without --stack replaces the old one, and its stack figure goes with it.
    assert run(["compare", files / "LF.exr", "--truth", files / "T.exr", "-o", out], capfd)[0] == 0
    assert not (out / "stack.png").exists() and (out / "report.md").exists()
    assert not [p for p in out.iterdir() if p.name.startswith(".")]


def test_a_report_on_a_constant_scene_is_written(tmp_path, capfd):
    """The baseline of a constant scene is exact (max RE 0): its fraction is n/a, not a ZeroDivisionError."""
    lf = LightField(np.ones((*CAMERA.views, 16, 18)) * CAMERA.open_cells[..., None, None], CAMERA, 2)
    write_lightfield(tmp_path / "T.exr", lf)
    write_stack(tmp_path / "S.exr", synthesize_stack(lf))
    assert run(["compare", tmp_path / "T.exr", "--truth", tmp_path / "T.exr", "--stack", tmp_path / "S.exr",
                "-o", tmp_path / "r"], capfd)[0] == 0
    assert "n/a" in (tmp_path / "r" / "report.md").read_text()


def edit_header(path, attribute, change):
    with OpenEXR.File(str(path)) as exr:
        header = dict(exr.header())
        channels = {name: np.array(ch.pixels) for name, ch in exr.channels().items()}
    header[attribute] = change(header[attribute])
    with OpenEXR.File(header, channels) as exr:
        exr.write(str(path))


def set_key(key, value, section=None):
    def change(text):
        meta = json.loads(text)
        (meta if section is None else meta[section])[key] = value
        return json.dumps(meta)
    return change


@pytest.mark.parametrize("name, attribute, change, needle", [
    ("S.exr", "focalstack", lambda text: "[" * 100_000 + "]" * 100_000, "nested too deeply"),
    ("LF.exr", "lightfield", lambda text: '{"a": ' * 100_000 + "1" + "}" * 100_000, "nested too deeply"),
    ("S.exr", "focalstack", set_key("provenance", "a string"), "'provenance' must be a JSON object"),
    ("S.exr", "focalstack", set_key("mc_variance", "x", "provenance"), "mc_variance"),
    ("LF.exr", "lightfield", set_key("du", "wide"), "'du'"),
    ("LF.exr", "lightfield", set_key("views", 3), "'views'"),
])
def test_a_hand_edited_header_is_named_in_one_line(files, tmp_path, capfd, name, attribute, change, needle):
    edit_header(files / name, attribute, change)
    command = (["recon", files / name, "-o", tmp_path / "out.exr"] if name == "S.exr"
               else ["views", files / name, "-o", tmp_path / "v"])
    assert_one_line_error(*run(command, capfd), needle)
    assert not (tmp_path / "out.exr").exists() and not (tmp_path / "v").exists()


@pytest.mark.parametrize("solver", ["cg", "fista", "direct", "layers", "prior", "tv", "gd"])
def test_a_black_stack_is_refused_by_every_solver_and_nothing_is_written(tmp_path, capfd, solver):
    stack = synthesize_stack(LightField(np.ones((*CAMERA.views, 16, 18)) * CAMERA.open_cells[..., None, None],
                                        CAMERA, 2))
    # A Monte Carlo record of its own: the noise of the weighting is then defined, and only the data say black.
    write_stack(tmp_path / "black.exr", FocalStack(np.zeros_like(stack.data), stack.camera, stack.grid,
                                                   {"mc_variance": [1e-4] * stack.camera.n_planes}))
    assert_one_line_error(*run(["recon", tmp_path / "black.exr", "-o", tmp_path / "lf.exr", "--solver", solver],
                               capfd), "black")
    assert not (tmp_path / "lf.exr").exists()


def test_nonsense_is_refused(files, capfd):
    assert_one_line_error(*run(["design", "--near", "1e10", "--far", "inf", "--focal-length", "0.05",
                                "--planes", "5"], capfd), "closer than")
    assert_one_line_error(*run(["score", files / "LF.exr", "--truth", files / "T.exr", "--truth-floor",
                                files / "T.exr"], capfd), "identical")
    assert_one_line_error(*run(["refocus", files / "LF.exr", "-o", files / "r.png", "--image-distance", "1e308"],
                               capfd), "--image-distance")
    assert_one_line_error(*run(["refocus", files / "LF.exr", "-o", files / "r.png", "--image-distance", "0.04"],
                               capfd), "image distance")


def test_layers_without_regularisation_is_the_minimum_norm_fit(files, tmp_path, capfd):
    status, _, err = run(["recon", files / "S.exr", "-o", tmp_path / "l.exr", "--solver", "layers", "--lambda",
                          "0", "--no-camera-check"], capfd)
    assert status == 0 and "RuntimeWarning" not in err, err


def test_json_is_strict(files, capfd):
    """A perfect score has an infinite PSNR: strict JSON says null."""
    status, out, _ = run(["score", files / "LF.exr", "--truth", files / "T.exr", "--json"], capfd)
    assert status == 0
    record = json.loads(out, parse_constant=lambda name: pytest.fail(f"non-strict JSON constant {name}"))
    assert record["psnr"] is None


def test_sigterm_unwinds_like_ctrl_c_and_leaves_the_old_set(files, capfd, monkeypatch):
    """``kill`` (SIGTERM) mid-write: exit 143, one line, the old views kept and no stage left behind."""
    import os
    import signal

    from focalstack.lightfield import products

    out = files / "views"
    assert run(["views", files / "LF.exr", "-o", out, "--all"], capfd)[0] == 0
    before = {p.relative_to(out): digest(p) for p in out.rglob("*") if p.is_file()}
    written, write = [], products.write_product

    def killed_after_the_first_view(path, *args, **kwargs):
        if written:
            os.kill(os.getpid(), signal.SIGTERM)
        written.append(write(path, *args, **kwargs))

    monkeypatch.setattr(products, "write_product", killed_after_the_first_view)
    status, _, err = run(["views", files / "LF.exr", "-o", out, "--all"], capfd)
    assert len(written) == 1 and status == 128 + signal.SIGTERM
    assert err.strip().splitlines()[-1] == ("focalstack: error: terminated; finished outputs are kept, "
                                            "partial ones were discarded")
    assert {p.relative_to(out): digest(p) for p in out.rglob("*") if p.is_file()} == before
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # the handler lives only while a command runs


@pytest.mark.slow
@pytest.mark.parametrize("signame, status", [("SIGINT", 130), ("SIGTERM", 143)])
def test_an_interrupted_study_says_one_line(tmp_path, signame, status):
    """On a real Dask cluster: no worker warnings about the tasks the interruption cancels."""
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "study"
    child = subprocess.Popen([sys.executable, "-m", "focalstack", "study", "noise", "--quick", "--out", str(out),
                              "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 120
    while not any((out / "noise" / "points").glob("*.json")) and time.monotonic() < deadline:
        time.sleep(0.2)  # until the workers are running points
    child.send_signal(getattr(signal, signame))
    _, err = child.communicate(timeout=120)
    lines = [line for line in err.splitlines() if line.strip()]
    assert child.returncode == status and len(lines) == 1 and lines[0].startswith("focalstack: error: "), err
    assert not (out / "noise" / "summary.md").exists()


def test_a_refocus_outside_the_working_range_runs_and_says_so(files, capfd):
    """Objects at 10 m are a real focus, outside the camera's 0.5-3 m range: done, with a warning."""
    status, out, err = run(["refocus", files / "LF.exr", "-o", files / "r.png", "--depth", "10"], capfd)
    assert status == 0 and "objects at 10000.0 mm" in out
    assert err.strip().splitlines() == [line for line in err.strip().splitlines() if "warning" in line]
    assert "outside the camera's working range 0.5-3 m" in err
    status, _, err = run(["refocus", files / "LF.exr", "-o", files / "r.png", "--depth", "1"], capfd)
    assert status == 0 and "warning" not in err
