"""A newcomer's first hour (issue 22): one flag style, quiet logs, thread control, ``info``, honest counts."""

from __future__ import annotations

import importlib
import json
import os
import re
import subprocess
import sys

import click
import numpy as np
import pytest
from test_bad_input import CAMERA, run

from focalstack import threads
from focalstack.cli import COMMANDS
from focalstack.cli.params import OutputOption
from focalstack.files import LightField, write_lightfield, write_stack
from focalstack.lightfield.synthesis import synthesize_stack
from focalstack.noise import declare_noise


def command(name):
    module, attribute = COMMANDS[name].split(":")
    return getattr(importlib.import_module(module), attribute)


@pytest.fixture()
def files(tmp_path):
    rng = np.random.default_rng(2)
    lf = LightField(rng.uniform(0.5, 1.5, (*CAMERA.views, 16, 18)) * CAMERA.open_cells[..., None, None], CAMERA, 2)
    write_lightfield(tmp_path / "LF.exr", lf)
    write_stack(tmp_path / "S.exr", declare_noise(synthesize_stack(lf), 1e-3))
    return tmp_path


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_every_command_has_quiet_and_threads(name):
    options = {o for p in command(name).params for o in p.opts}
    assert {"-q", "--quiet", "--threads"} <= options


#: Commands whose output is named by an option (the others print, or write beside --plot).
WRITERS = ("compare", "depth", "import-hci", "import-matlab", "range", "recon", "refocus", "render", "stereo",
           "study", "synth", "validate", "view", "views")


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_every_output_is_dash_o_and_out_is_a_hidden_alias(name):
    outputs = [p for p in command(name).params if isinstance(p, OutputOption)]
    assert len(outputs) == (1 if name in WRITERS else 0)
    for option in outputs:
        assert option.opts[:3] == ["-o", "--output", "--out"]
        shown = option.get_help_record(click.Context(command(name)))[0]
        assert shown.startswith("-o, --output") and "--out " not in shown and "--out," not in shown


def test_out_still_works_as_the_older_spelling(files, capfd):
    assert run(["synth", files / "LF.exr", "--out", files / "s.exr"], capfd)[0] == 0
    assert (files / "s.exr").is_file()


def focalstack_in_a_pipe(*args):
    """Run the CLI as a user's log would: stderr a pipe, not a terminal."""
    done = subprocess.run([sys.executable, "-m", "focalstack", *map(str, args)], capture_output=True, text=True,
                          env={**os.environ, "TQDM_DISABLE": ""}, timeout=300)
    return done.returncode, done.stdout, done.stderr


def test_progress_into_a_pipe_is_one_line_per_stage_without_carriage_returns(files):
    status, out, err = focalstack_in_a_pipe("recon", files / "S.exr", "-o", files / "r.exr", "--solver", "fista",
                                            "--no-camera-check")
    assert status == 0, err
    assert "\r" not in err and "\r" not in out
    stage = [line for line in err.splitlines() if line.startswith("recon (fista):")]
    assert len(stage) == 1 and " iterations in " in stage[0], err
    status, out, err = focalstack_in_a_pipe("recon", files / "S.exr", "-o", files / "q.exr", "--solver", "fista",
                                            "--no-camera-check", "-q")
    assert status == 0 and err == "", err
    assert "wrote" in out  # quiet silences progress, not the results


def test_a_failed_stage_prints_only_its_error(files, capfd, monkeypatch):
    from focalstack.cli import views as views_command
    from focalstack.errors import FocalstackError

    def failing(*args, **kwargs):
        raise FocalstackError("the disk is full")

    monkeypatch.setattr(views_command.products, "write_product", failing)
    status, _, err = run(["views", files / "LF.exr", "-o", files / "v"], capfd)
    assert status == 2 and err.strip().splitlines() == ["focalstack: error: the disk is full"]


def test_threads_limit_the_command_and_are_restored_after_it(files, capfd, monkeypatch):
    from focalstack.cli import info as info_command

    seen = []
    read = info_command.read_any
    monkeypatch.setattr(info_command, "read_any", lambda path: seen.append(threads.thread_count()) or read(path))
    monkeypatch.delenv(threads.THREADS_ENV, raising=False)
    assert run(["info", files / "S.exr", "--threads", "1"], capfd)[0] == 0
    assert seen == [1] and threads.THREADS_ENV not in os.environ
    assert threads.thread_count() == (os.cpu_count() or 1)


def test_threads_reach_blas():
    from threadpoolctl import threadpool_info

    try:
        threads.set_thread_count(1)
        assert threads.thread_count() == 1
        assert all(pool["num_threads"] == 1 for pool in threadpool_info() if pool["user_api"] == "blas")
    finally:
        threads.set_thread_count(None)
    assert threads.thread_count() == (os.cpu_count() or 1)


def test_a_bad_thread_count_is_one_line(monkeypatch, files, capfd):
    status, _, err = run(["info", files / "S.exr", "--threads", "0"], capfd)
    assert status == 2 and "--threads" in err and len(err.strip().splitlines()) == 1
    monkeypatch.setenv(threads.THREADS_ENV, "many")
    with pytest.raises(Exception, match="FOCALSTACK_THREADS must be a positive whole number"):
        threads.thread_count()


def test_info_says_what_a_stack_holds(files, capfd):
    status, out, err = run(["info", files / "S.exr"], capfd)
    assert status == 0, err
    lines = out.splitlines()
    assert lines[0] == (f"{files / 'S.exr'}: focal stack: {CAMERA.n_planes} planes of 14 x 12 px, matched grid, "
                        "summed over the light field's cells, 1 channel")
    assert "noise: declared: sigma 0.001" in lines
    status, out, _ = run(["info", files / "S.exr", "--json"], capfd)
    facts = json.loads(out)
    assert facts["kind"] == "focal stack" and len(facts["planes"]) == CAMERA.n_planes
    np.testing.assert_allclose([p["image_distance_m"] for p in facts["planes"]], CAMERA.plane_distances)
    np.testing.assert_allclose([p["detection_weight"] for p in facts["planes"]], CAMERA.weights)
    assert facts["noise"]["model"] == "gaussian"


def test_info_on_a_light_field_and_a_product(files, capfd):
    status, out, _ = run(["info", files / "LF.exr"], capfd)
    assert status == 0 and out.splitlines()[0].startswith(f"{files / 'LF.exr'}: light field: 3 x 3 views")
    assert run(["refocus", files / "LF.exr", "-o", files / "r.png", "--depth", "1"], capfd)[0] == 0
    status, out, _ = run(["info", files / "r.exr"], capfd)
    assert status == 0 and out.startswith(f"{files / 'r.exr'}: refocus image") and '"object_distance": 1.0' in out


def test_info_on_a_ground_truth_depth(files, capfd):
    from focalstack.files import DepthTruth, disparity_of_depth, write_depth_truth

    depth = np.full(CAMERA.resolution, np.inf)
    depth[3:9, 2:10] = 0.8  # a plate at 0.8 m, nothing behind it
    write_depth_truth(files / "D.exr", DepthTruth(depth, disparity_of_depth(CAMERA, depth), CAMERA))
    status, out, err = run(["info", files / "D.exr"], capfd)
    assert status == 0, err
    assert out.splitlines()[0] == f"{files / 'D.exr'}: ground-truth depth of the central view, 14 x 12 px, 48 pixels " \
                                  f"on a surface (29%)"
    assert "depth 0.8 - 0.8 m" in out
    facts = json.loads(run(["info", files / "D.exr", "--json"], capfd)[1])
    assert facts["valid_pixels"] == 48 and facts["disparity_range_px"][0] == pytest.approx(
        float(disparity_of_depth(CAMERA, 0.8)), rel=1e-6)


@pytest.mark.parametrize("content, message", [(b"not an exr", "not a readable OpenEXR file"),
                                              (None, "not one of focalstack's")])
def test_info_refuses_what_is_not_ours_in_one_line(files, capfd, content, message):
    import OpenEXR

    path = files / "x.exr"
    if content is None:  # a valid EXR from elsewhere
        OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION}, {"Y": np.zeros((4, 4), np.float32)}).write(str(path))
    else:
        path.write_bytes(content)
    status, _, err = run(["info", path], capfd)
    assert status == 2 and message in err and len(err.strip().splitlines()) == 1


def test_recon_counts_what_each_solver_does(files, capfd):
    """prior: EM steps, one closed-form solve, then the finite field's conjugate-gradient steps; tv: EM steps, the
    conjugate-gradient steps of its start, then its iterations; fista: its iterations against its limit."""
    status, out, _ = run(["recon", files / "S.exr", "-o", files / "p.exr", "--no-camera-check"], capfd)
    assert status == 0 and "prior (noise weighting):" in out
    assert re.search(r" EM steps for the layer prior, then a closed-form solve, then \d+ conjugate-gradient steps? "
                     r"on the finite field", out) and "iteration" not in out
    status, out, _ = run(["recon", files / "S.exr", "-o", files / "t.exr", "--solver", "tv", "--iterations", "2",
                          "--no-camera-check"], capfd)
    assert status == 0 and re.search(r" EM steps for the layer prior, then \d+ conjugate-gradient steps? on the finite "
                                     r"field, then 2 iterations of 10 steps", out)
    status, out, _ = run(["recon", files / "S.exr", "-o", files / "f.exr", "--solver", "fista", "--iterations", "3",
                          "--no-camera-check"], capfd)
    assert status == 0 and "fista (noise weighting): 3 iterations," in out
