"""A set of files moves into place whole (issue 23's re-check): an interrupt in the middle of the
moves, two sets moving into one folder at once, a sub-folder on another file system, a full disk
and a read-only folder never leave part of a new set beside the old one."""

from __future__ import annotations

import errno
import os
import shutil
import signal
import tempfile
import threading
import time

import numpy as np
import pytest
from test_bad_input import CAMERA, assert_one_line_error, run

from focalstack import output
from focalstack.errors import FocalstackError
from focalstack.files import LightField, write_lightfield, write_stack
from focalstack.lightfield.synthesis import synthesize_stack
from focalstack.output import file_set, write_text

NAMES = ("a.exr", "b.exr", "c.png", "sub/d.png", "sub/e.png")


def old_set(folder):
    (folder / "sub").mkdir(parents=True, exist_ok=True)
    for name in NAMES:
        (folder / name).write_text("old")


def contents(folder):
    """Every file under ``folder``, hidden ones included, with its text."""
    return {p.relative_to(folder).as_posix(): p.read_text() for p in sorted(folder.rglob("*")) if p.is_file()}


def write_set(folder, text):
    with file_set(folder, drop=NAMES) as stage:
        for name in NAMES:
            write_text(stage / name, text)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_an_interrupt_during_the_moves_leaves_one_whole_set(tmp_path, monkeypatch, signum):
    """Ctrl-C or ``kill`` between two renames: the set is finished first, then the interrupt unwinds."""
    def terminate(number, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, terminate)
    old_set(tmp_path)
    replace = os.replace

    def interrupted(src, dst):
        replace(src, dst)
        if os.fspath(dst) == os.fspath(tmp_path / "a.exr"):  # the first of the set in place
            os.kill(os.getpid(), signum)
            time.sleep(0.01)

    monkeypatch.setattr(output.os, "replace", interrupted)
    try:
        with pytest.raises(KeyboardInterrupt):
            write_set(tmp_path, "new")
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert contents(tmp_path) in ({name: "old" for name in NAMES}, {name: "new" for name in NAMES})
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_two_sets_moving_into_one_folder_at_once_leave_one_whole_set(tmp_path, monkeypatch):
    """Two renders into one folder: whichever moves last, every file is from the same one.

    The slow mover starts first and the fast one overtakes it, the order in which unlocked
    moves would leave the first files of one set beside the last files of the other.
    """
    old_set(tmp_path)
    replace = os.replace
    both_staged = threading.Barrier(2)

    def uneven(src, dst):
        replace(src, dst)
        time.sleep(0.02 if threading.current_thread().name == "slow" else 0.001)

    monkeypatch.setattr(output.os, "replace", uneven)

    def writer(text, start):
        with file_set(tmp_path, drop=NAMES) as stage:
            for name in NAMES:
                write_text(stage / name, text)
            both_staged.wait()
            time.sleep(start)

    threads = [threading.Thread(target=writer, args=("A", 0), name="slow"),
               threading.Thread(target=writer, args=("B", 0.03), name="fast")]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    found = contents(tmp_path)
    assert found in ({name: "A" for name in NAMES}, {name: "B" for name in NAMES}), found


def across_file_systems(mounted):
    """``os.replace`` as the kernel does it when ``mounted`` is another file system: EXDEV from outside."""
    replace = os.replace

    def fake(src, dst):
        inside = [os.fspath(p).startswith(os.fspath(mounted) + os.sep) for p in (src, dst)]
        if inside[0] != inside[1]:
            raise OSError(errno.EXDEV, os.strerror(errno.EXDEV), os.fspath(src), None, os.fspath(dst))
        replace(src, dst)

    return fake


def test_a_sub_folder_on_another_file_system_gets_its_files(tmp_path, monkeypatch):
    old_set(tmp_path)
    monkeypatch.setattr(output.os, "replace", across_file_systems(tmp_path / "sub"))
    write_set(tmp_path, "new")
    assert contents(tmp_path) == {name: "new" for name in NAMES}


def test_a_full_disk_on_another_file_system_leaves_the_old_set_whole(tmp_path, monkeypatch):
    old_set(tmp_path)
    monkeypatch.setattr(output.os, "replace", across_file_systems(tmp_path / "sub"))

    def full(src, dst, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), os.fspath(dst))

    monkeypatch.setattr(shutil, "copyfile", full)
    with pytest.raises(FocalstackError) as caught:
        write_set(tmp_path, "new")
    assert str(caught.value) == f"cannot write {tmp_path / 'sub' / 'd.png'}: No space left on device"
    assert contents(tmp_path) == {name: "old" for name in NAMES}  # and no hidden temporary left


def test_a_read_only_output_folder_is_named_as_written_into(tmp_path, monkeypatch):
    """An existing folder that cannot be written is not one that 'cannot be created'."""
    probe = tempfile.TemporaryFile

    def read_only(*args, dir=None, **kwargs):
        if dir is not None and os.fspath(dir) == os.fspath(tmp_path):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS))
        return probe(*args, dir=dir, **kwargs)

    monkeypatch.setattr(output.tempfile, "TemporaryFile", read_only)
    with pytest.raises(FocalstackError) as caught:
        output.check_output_folder(tmp_path)
    assert str(caught.value) == (f"cannot write into the output folder {tmp_path}: {tmp_path} is not writable "
                                 f"(Read-only file system)")
    with pytest.raises(FocalstackError, match=f"cannot create the output folder {tmp_path / 'new'}: "):
        output.check_output_folder(tmp_path / "new")


# ---------------------------------------------------------------------- the commands, without root or mounts
@pytest.fixture()
def data(tmp_path):
    rng = np.random.default_rng(1)
    lf = LightField(rng.uniform(0.5, 1.5, (*CAMERA.views, 16, 18)) * CAMERA.open_cells[..., None, None], CAMERA, 2)
    write_lightfield(tmp_path / "T.exr", lf)
    write_stack(tmp_path / "S.exr", synthesize_stack(lf))
    return tmp_path


def files_under(folder):
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EROFS])
def test_recon_and_compare_on_a_full_disk_or_read_only_mount_keep_the_old_outputs(data, capfd, monkeypatch, code):
    """Every PNG and EXR write fails as on a full disk (or a read-only remount): one line, old files byte-identical."""
    import OpenEXR

    out = data / "out"
    assert run(["recon", data / "S.exr", "-o", out / "R.exr", "--solver", "direct", "-q"], capfd)[0] == 0
    assert run(["compare", out / "R.exr", "--truth", data / "T.exr", "-o", out / "C", "-q"], capfd)[0] == 0
    before = files_under(data)
    failure = OSError(code, os.strerror(code))

    def failing_exr(self, path):
        raise RuntimeError(f'Cannot open image file "{path}". {os.strerror(code)}.')

    def failing_bytes(self, *args, **kwargs):
        raise failure

    monkeypatch.setattr(OpenEXR.File, "write", failing_exr)
    monkeypatch.setattr(type(data), "write_bytes", failing_bytes)
    monkeypatch.setattr(type(data), "write_text", failing_bytes)
    import matplotlib.figure

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", failing_bytes)
    assert_one_line_error(*run(["recon", data / "S.exr", "-o", out / "R.exr", "--solver", "direct", "-q"], capfd),
                          os.strerror(code))
    assert_one_line_error(*run(["compare", out / "R.exr", "--truth", data / "T.exr", "-o", out / "C", "-q"], capfd),
                          os.strerror(code))
    assert files_under(data) == before
