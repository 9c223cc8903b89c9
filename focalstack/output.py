"""Safe output: files appear whole or not at all, and a refused command leaves nothing behind.

Every write goes to a hidden temporary file in the target folder and is renamed
into place (:func:`atomic_path`, :func:`write_atomic`), so an interrupted run leaves
no truncated result; files that belong together (a render's stack, light field and
previews) are staged in a temporary folder and moved into place together
(:func:`file_set`). Temporary files of killed writers are removed by the next write
into their folder (:func:`clean_stale_temporaries`). Output folders are checked
(:func:`check_output_folder`) or created (:func:`output_folder`) before long work, so
that an unwritable destination fails first, in one line.
"""

from __future__ import annotations

import contextlib
import errno
import fnmatch
import json
import math
import os
import re
import secrets
import shutil
import signal
import socket
import tempfile
import threading
import time
import zlib
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

import numpy as np

from focalstack.errors import FocalstackError


def check_output_folder(folder: str | os.PathLike) -> Path:
    """Say in one line why ``folder`` could not hold output, without creating anything.

    For commands that check their input after this and must leave nothing behind when it is refused.
    """
    folder = Path(folder)
    blocker = next((p for p in (folder, *folder.parents) if p.exists() and not p.is_dir()), None)
    if blocker is not None:
        raise FocalstackError(f"cannot create the output folder {folder}: {blocker} is a file, not a folder")
    existing = next((p for p in (folder, *folder.parents) if p.exists()), None)
    if existing is not None:
        try:  # a probe, not os.access: root may "access" folders (/proc, read-only mounts) it cannot write
            with tempfile.TemporaryFile(dir=existing):
                pass
        except OSError as exc:  # an existing folder is written into, a missing one created
            verb = "write into" if existing == folder else "create"
            raise FocalstackError(f"cannot {verb} the output folder {folder}: {existing} is not writable "
                                  f"({exc.strerror or exc})") from None
    return folder


def output_folder(folder: str | os.PathLike) -> Path:
    """Create ``folder`` (and its parents) for output, or say in one line why it cannot be.

    Commands call it before long work, so that an unwritable output fails first.
    """
    folder = check_output_folder(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise FocalstackError(f"cannot create the output folder {folder}: {exc.strerror or exc}") from None
    return folder


def _same_file(a: Path, b: Path) -> bool:
    """Whether two paths name one file: the same resolved path, or one inode (a hard link)."""
    if a.resolve() == b.resolve():
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:  # one of them does not exist yet: only the resolved paths can tell
        return False


def refuse_overwrite(reads: Iterable[str | os.PathLike | None], writes: Iterable[str | os.PathLike] = (), *,
                     folders: Iterable[tuple[str | os.PathLike, Iterable[str]]] = ()) -> None:
    """Refuse, in one line and before any work, a command whose output would replace one of its inputs.

    The one rule every command follows: no path it writes, implied siblings included (the
    EXR beside a PNG), is a path it reads, after resolving links, ``..`` and hard links.

    Parameters
    ----------
    reads : iterable of path or None
        Every file the command reads (``None`` entries, unset options, are skipped).
    writes : iterable of path
        Every file it writes.
    folders : iterable of (folder, patterns)
        Output folders whose files the command chooses: an input inside ``folder`` whose path
        relative to it matches one of the glob ``patterns`` would be replaced or removed.
    """
    inputs = [Path(r) for r in reads if r is not None]
    targets = [Path(w) for w in writes]
    for i, target in enumerate(targets):
        if any(_same_file(target, other) for other in targets[:i]):
            raise FocalstackError(f"refusing to write {target} twice: give each output its own path")
    for target in targets:
        for source in inputs:
            if _same_file(target, source):
                raise FocalstackError(f"refusing to write {target}: it is the input {source}; "
                                      f"choose another output")
    for folder, patterns in folders:
        root = Path(folder).resolve()
        patterns = tuple(patterns)
        for source in inputs:
            try:
                inside = source.resolve().relative_to(root)
            except ValueError:
                continue
            if any(fnmatch.fnmatchcase(inside.as_posix(), pattern) for pattern in patterns):
                raise FocalstackError(f"refusing to write into {folder}: it would replace the input {source}; "
                                      f"choose another output folder")


#: Seconds after its last change that a temporary file or stage folder counts as abandoned
#: whatever its owner: no single write takes this long without touching it.
STALE_AFTER = 600.0
_HOST = f"{zlib.crc32(socket.gethostname().encode()):08x}"
# ".NAME.HOST-PID-RANDOM.tmp[.ext]"; the older ".NAME.RANDOM12.tmp[.ext]" has no owner.
_TEMPORARY = re.compile(r"\..+\.(?:(?P<host>[0-9a-f]{8})-(?P<pid>\d+)-[0-9a-f]{8}|[0-9a-f]{12})\.tmp(?:\.[^.]*)?")


def temporary_name(name: str, suffix: str = "") -> str:
    """A hidden temporary name for ``name`` that records this machine and process (see :func:`is_stale`)."""
    return f".{name}.{_HOST}-{os.getpid()}-{secrets.token_hex(4)}.tmp{suffix}"


def _running(pid: int) -> bool:
    if os.name != "posix":  # no signal 0 to ask with: leave it to the age rule
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # it exists but belongs to someone else
        return True
    return True


def is_stale(path: Path, *, now: float | None = None) -> bool:
    """Whether ``path`` is a temporary file or stage folder of a writer that will not finish it.

    The rule: its name has the pattern of :func:`temporary_name` and either the process
    named in it no longer runs on this machine (the name records the host, so a
    folder shared with other machines is not judged by the PIDs here) or it has not
    changed for :data:`STALE_AFTER` seconds (any host, and temporaries of older
    versions, which record no owner).
    """
    match = _TEMPORARY.fullmatch(path.name)
    if match is None:
        return False
    try:
        age = (time.time() if now is None else now) - path.lstat().st_mtime
    except FileNotFoundError:
        return False
    if age > STALE_AFTER:
        return True
    pid = match["pid"]
    return pid is not None and match["host"] == _HOST and int(pid) != os.getpid() and not _running(int(pid))


def clean_stale_temporaries(folder: str | os.PathLike) -> list[Path]:
    """Remove the stale temporaries (:func:`is_stale`) in ``folder``; return what was removed.

    Every write calls it on its folder, so a writer killed by SIGKILL leaves its
    hidden ``.tmp`` files only until the next write there.
    """
    removed = []
    try:
        entries = list(Path(folder).iterdir())
    except OSError:
        return removed
    for entry in entries:
        if is_stale(entry):
            try:
                if entry.is_dir() and not entry.is_symlink():
                    shutil.rmtree(entry)
                else:
                    entry.unlink()
            except OSError:  # another writer cleaned it, or we may not: not ours to fail on
                continue
            removed.append(entry)
    return removed


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` only on success.

    The finished file has the usual permissions (``0o666`` less the umask); stale
    temporaries in the folder are removed first (:func:`clean_stale_temporaries`).
    """
    path = Path(path)
    if path.is_dir():
        raise FocalstackError(f"cannot write {path}: it is a folder")
    output_folder(path.parent)
    clean_stale_temporaries(path.parent)
    tmp = path.parent / temporary_name(path.name, path.suffix)
    # O_EXCL never clobbers; mode 0o666 less the umask, as for any new file (mkstemp would give 0o600).
    try:
        os.close(os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666))
    except OSError as exc:  # name the user's path, not the hidden one
        raise FocalstackError(f"cannot write {path}: {exc.strerror or exc}") from None
    try:
        yield tmp
        try:
            with open(tmp, "rb+") as fh:
                os.fsync(fh.fileno())
            os.replace(tmp, path)
        except OSError as exc:
            raise FocalstackError(f"cannot write {path}: {exc.strerror or exc}") from None
    finally:
        tmp.unlink(missing_ok=True)


@contextlib.contextmanager
def file_set(folder: str | os.PathLike, *, drop: tuple[str, ...] = ()) -> Iterator[Path]:
    """Write files that belong together into ``folder`` as one set.

    Yields a hidden stage folder inside ``folder``; write the files there under their
    relative paths. When the block ends normally, every staged file is renamed onto
    the same path in ``folder`` and the old files matching the glob patterns ``drop``
    that the new set does not have are removed (so no member of an older set stays
    beside the new one). When the block fails or is interrupted, the stage is removed
    and ``folder`` keeps its old set. Errors name the paths in ``folder``, not the stage.

    The move has two steps. First every staged file goes to a hidden temporary beside
    its destination (copied where that folder lies on another file system), which can
    fail (a full disk, a read-only mount) without touching the old set. Then each is
    renamed onto its destination within its own folder, with SIGINT and SIGTERM held
    until the whole set is in place and the folder locked against another set moving
    into it at the same time (two renders into one folder leave one whole set, the later one).
    """
    folder = output_folder(folder)
    clean_stale_temporaries(folder)
    stage = folder / temporary_name("set")
    try:
        stage.mkdir()
    except OSError as exc:
        raise FocalstackError(f"cannot write into {folder}: {exc.strerror or exc}") from None
    placed: list[tuple[Path, Path]] = []  # (hidden temporary beside the destination, destination)
    try:
        try:
            yield stage
        except FocalstackError as exc:
            raise FocalstackError(str(exc).replace(str(stage), str(folder))) from None
        staged = sorted(p.relative_to(stage) for p in stage.rglob("*") if p.is_file())
        for rel in staged:  # refuse before moving anything, so that a refusal leaves the old set whole
            output_folder((folder / rel).parent)
            if (folder / rel).is_dir():
                raise FocalstackError(f"cannot write {folder / rel}: it is a folder")
        cleaned = {folder}
        for rel in staged:  # step 1: beside each destination, on its file system; the old set untouched
            target = folder / rel
            if target.parent not in cleaned:  # a killed mover's temporaries in a sub-folder
                clean_stale_temporaries(target.parent)
                cleaned.add(target.parent)
            beside = target.parent / temporary_name(target.name, target.suffix)
            placed.append((beside, target))
            try:
                try:
                    os.replace(stage / rel, beside)
                except OSError as exc:
                    if exc.errno != errno.EXDEV:
                        raise
                    shutil.copyfile(stage / rel, beside)  # another file system mounted inside the folder
            except OSError as exc:
                raise FocalstackError(f"cannot write {target}: {exc.strerror or exc}") from None
        with _locked(folder), _signals_held():  # step 2: renames within each folder, as one set
            for beside, target in placed:
                try:
                    os.replace(beside, target)
                except OSError as exc:
                    raise FocalstackError(f"cannot write {target}: {exc.strerror or exc}") from None
            for pattern in drop:
                for old in folder.glob(pattern):
                    if old.is_file() and old.relative_to(folder) not in staged:
                        old.unlink()
    finally:
        for beside, _ in placed:
            with contextlib.suppress(OSError):
                beside.unlink(missing_ok=True)
        shutil.rmtree(stage, ignore_errors=True)


@contextlib.contextmanager
def _signals_held() -> Iterator[None]:
    """Hold SIGINT and SIGTERM while the block runs and deliver them after it (main thread only).

    Python runs signal handlers in the main thread between bytecodes, so a Ctrl-C in the
    middle of a set's renames would otherwise leave part of the new set beside the old.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    previous = {}
    for signum in (signal.SIGINT, signal.SIGTERM):
        handler = signal.getsignal(signum)
        if handler is not None:  # None: set outside Python, cannot be restored
            previous[signum] = signal.signal(signum, lambda number, frame: caught.append(number))
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        for signum in dict.fromkeys(caught):
            signal.raise_signal(signum)


@contextlib.contextmanager
def _locked(folder: Path) -> Iterator[None]:
    """An exclusive advisory lock on ``folder`` (``flock`` on the folder itself: no lock file is left)."""
    try:
        import fcntl
    except ImportError:  # not POSIX: no advisory locks to take
        yield
        return
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        yield
        return
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
        except OSError:  # a file system without flock: move unlocked, as before
            pass
        yield
    finally:
        os.close(fd)  # closing releases the lock


def write_atomic(path: str | os.PathLike, writer: Callable[[Path], None]) -> Path:
    """Call ``writer(tmp)`` and move the finished file onto ``path``; an ``OSError`` names ``path``."""
    with atomic_path(path) as tmp:
        try:
            writer(tmp)
        except OSError as exc:  # e.g. a full disk: the message names the hidden temporary
            raise FocalstackError(f"cannot write {path}: {exc.strerror or exc}") from None
    return Path(path)


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8), atomically."""
    return write_atomic(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def strict_json(obj: Any, **options: Any) -> str:
    """``obj`` as strict JSON (RFC 8259): a NaN or infinite number becomes ``null``, as strict parsers need.

    Where a value can be undefined, its record says why beside it (``score``'s ``"undefined"``).
    """
    return json.dumps(_finite(obj), default=json_default, allow_nan=False, **options)


def _finite(obj: Any) -> Any:
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.ndarray):
        return _finite(obj.tolist())
    if isinstance(obj, dict):
        return {key: _finite(value) for key, value in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(value) for value in obj]
    return obj


def write_json(path: str | os.PathLike, obj: Any) -> Path:
    """Write ``obj`` as indented strict JSON (:func:`strict_json`), atomically."""
    return write_text(path, strict_json(obj, indent=2) + "\n")


def json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")
