"""Files that belong together: one set per render, render ids, stale temporaries, header consistency.

Issue 11: an interrupted render over an old folder must not leave a mixed stack and
light field, readers pair only files of one render (or say so), killed writers leave
no hidden files behind for good, and headers that contradict themselves are refused.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import OpenEXR
import pytest

from focalstack import output
from focalstack.camera import Camera, Plane
from focalstack.cli import main
from focalstack.errors import FocalstackError
from focalstack.files import FocalStack, LightField, read_lightfield, read_stack, write_lightfield, write_stack
from focalstack.output import file_set, write_text
from focalstack.provenance import render_of
from focalstack.recon.operators import FocalStackOperator

CAMERA = Camera(0.05, 0.006, 10e-6, (10, 12), (Plane.graphene(0.0505), Plane.opaque(0.052)), views=(3, 3))


def lightfield_and_stack(render_id):
    """A random texture on the reference plane (a Lambertian scene: every view alike) and its exact stack,
    both stamped with ``render_id``."""
    op = FocalStackOperator(CAMERA)
    rng = np.random.default_rng(1)
    truth = (1 + 0.3 * rng.standard_normal(op.grid)) * CAMERA.open_cells[..., None, None]
    made = {} if render_id is None else {"render_id": render_id}
    return (LightField(truth.astype(np.float32), CAMERA, op.margin, dict(made)),
            FocalStack(op.forward(truth).astype(np.float32), CAMERA, "matched", dict(made)))


def rewrite(path, attribute, edit):
    """Rewrite an EXR header with ``edit(meta)`` applied (a foreign or future writer)."""
    with OpenEXR.File(str(path), separate_channels=True) as exr:
        meta = json.loads(exr.header()[attribute])
        channels = {k: np.array(v.pixels) for k, v in exr.channels().items()}
    edit(meta)
    with OpenEXR.File({attribute: json.dumps(meta)}, channels) as exr:
        exr.write(str(path))


def warnings_in(err):
    return [line for line in err.splitlines() if line.startswith("focalstack: warning: ")]


# ---------------------------------------------------------------------- one set per render
def test_a_set_replaces_every_member_of_the_old_one(tmp_path):
    (tmp_path / "previews").mkdir()
    for name in ("stack.exr", "lightfield.exr", "previews/plane05.png", "notes.txt"):
        (tmp_path / name).write_text("old")
    with file_set(tmp_path, drop=("stack.exr", "lightfield.exr", "previews/plane*.png")) as stage:
        write_text(stage / "stack.exr", "new")
        write_text(stage / "previews" / "plane00.png", "new")
    assert (tmp_path / "stack.exr").read_text() == "new" and (tmp_path / "previews/plane00.png").read_text() == "new"
    # what the new set lacks is gone; what is not part of any set stays
    assert not (tmp_path / "lightfield.exr").exists() and not (tmp_path / "previews/plane05.png").exists()
    assert (tmp_path / "notes.txt").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt", "previews", "stack.exr"]


@pytest.mark.parametrize("failure", [FocalstackError("disk full"), KeyboardInterrupt()])
def test_a_failed_or_interrupted_set_leaves_the_old_set_whole(tmp_path, failure):
    for name in ("stack.exr", "lightfield.exr"):
        (tmp_path / name).write_text("old")
    with pytest.raises(type(failure)):
        with file_set(tmp_path, drop=("stack.exr", "lightfield.exr")) as stage:
            write_text(stage / "stack.exr", "new")
            raise failure
    assert [(p.name, p.read_text()) for p in sorted(tmp_path.iterdir())] == [("lightfield.exr", "old"),
                                                                              ("stack.exr", "old")]


def test_errors_inside_a_set_name_the_users_path(tmp_path):
    with pytest.raises(FocalstackError) as caught:
        with file_set(tmp_path / "out") as stage:
            (stage / "stack.exr").mkdir()
            write_text(stage / "stack.exr", "new")
    assert str(caught.value) == f"cannot write {tmp_path / 'out' / 'stack.exr'}: it is a folder"
    assert list((tmp_path / "out").iterdir()) == []


def test_openexr_write_errors_name_the_users_path(tmp_path, monkeypatch):
    """OpenEXR names the file it was given, the hidden temporary; the message must name the user's."""
    def failing_write(self, path):  # the library's own wording (e.g. a full disk)
        raise RuntimeError(f'Cannot open image file "{path}". No space left on device.')

    monkeypatch.setattr(OpenEXR.File, "write", failing_write)
    target = tmp_path / "stack.exr"
    with pytest.raises(FocalstackError) as caught:
        write_stack(target, lightfield_and_stack(None)[1])
    message = str(caught.value)
    assert f'"{target}"' in message and ".tmp" not in message and "No space left" in message
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------- stale temporaries
def dead_pid():
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def test_stale_temporaries_are_removed_by_the_next_write(tmp_path):
    host = output._HOST
    dead = tmp_path / f".stack.exr.{host}-{dead_pid()}-0123abcd.tmp.exr"
    old_format = tmp_path / ".lightfield.exr.0123456789ab.tmp.exr"  # no owner recorded: the age rule
    abandoned_stage = tmp_path / f".set.{host}-{dead_pid()}-89abcdef.tmp"
    live = tmp_path / f".stack.exr.{host}-1-0123abcd.tmp.exr"  # PID 1 runs: a writer at work
    other_host = tmp_path / f".stack.exr.{'0' * 8 if host != '0' * 8 else '1' * 8}-{dead_pid()}-0123abcd.tmp.exr"
    users = tmp_path / ".notes.tmp"
    abandoned_stage.mkdir()
    (abandoned_stage / "stack.exr").write_text("half")
    for path in (dead, old_format, live, other_host, users):
        path.write_text("half")
    long_ago = time.time() - output.STALE_AFTER - 60
    os.utime(old_format, (long_ago, long_ago))
    write_text(tmp_path / "notes.txt", "new")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([live.name, other_host.name, users.name,
                                                                 "notes.txt"])
    # the same files, unchanged for longer than STALE_AFTER, go whatever their owner
    for path in (live, other_host):
        os.utime(path, (long_ago, long_ago))
    write_text(tmp_path / "notes.txt", "newer")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([users.name, "notes.txt"])


WRITER = """
import sys, time
from pathlib import Path
from focalstack.output import write_atomic

def hang(tmp):
    tmp.write_text("half written")
    print("writing", flush=True)
    time.sleep(60)

write_atomic(Path(sys.argv[1]), hang)
"""


def test_a_writer_killed_by_sigkill_leaves_nothing_after_the_next_write(tmp_path):
    target = tmp_path / "stack.exr"
    writer = subprocess.Popen([sys.executable, "-c", WRITER, str(target)], stdout=subprocess.PIPE, text=True)
    try:
        assert writer.stdout.readline().strip() == "writing"
    finally:
        writer.send_signal(signal.SIGKILL)
        writer.wait()
        writer.stdout.close()
    left = list(tmp_path.iterdir())
    assert len(left) == 1 and left[0].name.startswith(".stack.exr.") and ".tmp" in left[0].name
    write_text(tmp_path / "notes.txt", "next write")
    assert [p.name for p in tmp_path.iterdir()] == ["notes.txt"]


# ---------------------------------------------------------------------- render ids
def test_render_of_follows_a_reconstruction_to_its_stack():
    assert render_of({"render_id": "a"}) == "a"
    assert render_of({"solver": "direct", "stack_provenance": {"render_id": "b"}}) == "b"
    assert render_of({"made": "test"}) is None and render_of(None) is None


@pytest.fixture
def two_renders(tmp_path):
    """Stack and light field of render A, and the light field of render B (same pixels, another id)."""
    lf_a, stack_a = lightfield_and_stack("aaaa")
    lf_b, _ = lightfield_and_stack("bbbb")
    return (write_stack(tmp_path / "stack.exr", stack_a), write_lightfield(tmp_path / "truth.exr", lf_a),
            write_lightfield(tmp_path / "other.exr", lf_b), tmp_path)


def test_recon_truth_warns_once_about_a_light_field_of_another_render(two_renders, capfd):
    stack, truth, other, root = two_renders
    assert main(["recon", str(stack), "-o", str(root / "rec.exr"), "--truth", str(truth)]) == 0
    assert warnings_in(capfd.readouterr().err) == []
    assert main(["recon", str(stack), "-o", str(root / "rec.exr"), "--truth", str(other)]) == 0
    found = warnings_in(capfd.readouterr().err)
    assert len(found) == 1 and str(stack) in found[0] and str(other) in found[0] and "bbbb" in found[0]


def test_score_and_compare_warn_when_the_reconstruction_is_of_another_render(two_renders, capfd):
    stack, truth, other, root = two_renders
    assert main(["recon", str(stack), "-o", str(root / "rec.exr")]) == 0  # render aaaa, through its stack
    capfd.readouterr()
    assert main(["score", str(root / "rec.exr"), "--truth", str(truth), "--json"]) == 0
    assert warnings_in(capfd.readouterr().err) == []
    assert main(["score", str(root / "rec.exr"), "--truth", str(other), "--json"]) == 0
    assert len(warnings_in(capfd.readouterr().err)) == 1
    assert main(["compare", str(root / "rec.exr"), "--truth", str(other), "--stack", str(stack),
                 "-o", str(root / "report")]) == 0
    found = warnings_in(capfd.readouterr().err)
    assert len(found) == 2 and all(str(other) in line for line in found)  # the stack's and the reconstruction's


def test_compare_refuses_a_stack_of_another_camera(two_renders, capfd):
    _, truth, _, root = two_renders
    wider = CAMERA.with_grid(pixel_pitch=12e-6)
    op = FocalStackOperator(wider)
    write_stack(root / "wider.exr", FocalStack(np.ones(op.shape_out, np.float32), wider, "matched", {}))
    status = main(["compare", str(truth), "--truth", str(truth), "--stack", str(root / "wider.exr"),
                   "-o", str(root / "report")])
    err = capfd.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1 and "pixel pitch" in err[0] and "wider.exr" in err[0]
    assert not (root / "report").exists()


# ---------------------------------------------------------------------- headers that contradict themselves
@pytest.mark.parametrize("reader, attribute", [(read_stack, "focalstack"), (read_lightfield, "lightfield")])
def test_focus_distance_must_follow_the_thin_lens(tmp_path, reader, attribute):
    lf, stack = lightfield_and_stack(None)
    path = (write_stack if attribute == "focalstack" else write_lightfield)(tmp_path / "f.exr",
                                                                            stack if attribute == "focalstack" else lf)
    meta = json.loads(OpenEXR.File(str(path)).header()[attribute])
    f = meta["camera"]["focal_length"]
    for plane in meta["planes"]:  # as written: 1/f = 1/z + 1/F
        assert 1 / plane["focus_distance"] + 1 / plane["distance"] == pytest.approx(1 / f, rel=1e-12)
    rewrite(path, attribute, lambda m: m["planes"][1].update(focus_distance=m["planes"][1]["focus_distance"]
                                                             * (1 + 1e-7)))
    reader(path)  # within the stated tolerance
    rewrite(path, attribute, lambda m: m["planes"][1].update(focus_distance=m["planes"][1]["focus_distance"]
                                                             * (1 + 1e-5)))
    with pytest.raises(FocalstackError, match=r"planes\[1\]\.focus_distance .*thin lens 1/f = 1/z \+ 1/F"):
        reader(path)


@pytest.mark.parametrize("reader, attribute", [(read_stack, "focalstack"), (read_lightfield, "lightfield")])
def test_unknown_format_versions_are_refused_and_no_version_is_version_1(tmp_path, reader, attribute):
    lf, stack = lightfield_and_stack(None)
    path = (write_stack if attribute == "focalstack" else write_lightfield)(tmp_path / "f.exr",
                                                                            stack if attribute == "focalstack" else lf)
    rewrite(path, attribute, lambda m: m.pop("version"))
    reader(path)
    rewrite(path, attribute, lambda m: m.update(version=2))
    with pytest.raises(FocalstackError, match="format version 2 is not one this focalstack reads"):
        reader(path)


def test_cli_names_an_unknown_version_in_one_line(two_renders, capfd):
    _, truth, _, root = two_renders
    rewrite(truth, "lightfield", lambda m: m.update(version=7))
    status = main(["score", str(truth), "--truth", str(truth)])
    err = capfd.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1 and "format version 7" in err[0] and str(truth) in err[0]


# ---------------------------------------------------------------------- range names its own scenes
def test_range_lists_the_ranging_scenes(capfd):
    from focalstack.scenes import available

    assert available("ranging") == ["ranging"] and "ranging" not in available()
    assert main(["range", "nowhere", "--no-raytrace"]) == 2
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "shipped ranging scenes: ranging;" in err[0] and "disks" not in err[0]
    assert main(["range", "disks", "--no-raytrace"]) == 2
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "a camera scene, not a ranging experiment" in err[0]


def test_a_set_blocked_by_a_file_where_a_folder_goes_moves_nothing(tmp_path):
    (tmp_path / "stack.exr").write_text("old")
    (tmp_path / "previews").write_text("a file where the set needs a folder")
    with pytest.raises(FocalstackError, match="previews is a file, not a folder"):
        with file_set(tmp_path, drop=("stack.exr",)) as stage:
            write_text(stage / "stack.exr", "new")
            write_text(stage / "previews" / "plane00.png", "new")
    assert (tmp_path / "stack.exr").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["previews", "stack.exr"]


def test_os_errors_while_writing_name_the_users_path(tmp_path):
    def full_disk(tmp):
        raise OSError(28, "No space left on device", str(tmp))

    with pytest.raises(FocalstackError) as caught:
        output.write_atomic(tmp_path / "report.md", full_disk)
    assert str(caught.value) == f"cannot write {tmp_path / 'report.md'}: No space left on device"
    assert list(tmp_path.iterdir()) == []
