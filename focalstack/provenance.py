"""Provenance: how a file was made, and which render its pixels come from (``DESIGN.md`` section 7).

Every output file records a :func:`provenance` dictionary; the files of one render
share a render id (:func:`new_render_id`), which lets commands that combine two files
warn when they come from different renders (:func:`warn_if_different_renders`).
"""

from __future__ import annotations

import datetime as _dt
import os
import platform
import secrets
import sys
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from focalstack.files import FocalStack, LightField


def provenance(**made_by: Any) -> dict[str, Any]:
    """How a file was made: the command line, versions, time, plus what the caller adds."""
    from importlib import metadata

    def version(dist: str) -> str | None:
        try:
            return metadata.version(dist)
        except metadata.PackageNotFoundError:
            return None

    record = {
        "tool": "focalstack",
        "version": version("focalstack"),
        "command": " ".join([_program(), *sys.argv[1:]]),
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": version("scipy"),
        "openexr": version("openexr"),
    }
    record.update(made_by)
    return record


def _program() -> str:
    """The program's name as a user types it: ``python -m focalstack`` runs ``__main__.py``."""
    name = Path(sys.argv[0]).name
    return "focalstack" if name == "__main__.py" and Path(sys.argv[0]).parent.name == "focalstack" else name


def new_render_id() -> str:
    """A random id for one render, recorded as ``render_id`` in the provenance of all its files."""
    return secrets.token_hex(8)


def render_of(record: Any) -> str | None:
    """The render id of the render a file's pixels come from: its own ``render_id``, else its stack's.

    A reconstruction records its stack's provenance under ``stack_provenance``; files
    from before render ids, or not from a render, give ``None``.
    """
    if not isinstance(record, Mapping):
        return None
    own = record.get("render_id")
    return own if isinstance(own, str) else render_of(record.get("stack_provenance"))


def warn_if_different_renders(first: FocalStack | LightField, second: FocalStack | LightField,
                              first_name: str | os.PathLike, second_name: str | os.PathLike) -> bool:
    """Warn in one line on stderr when two files come from different renders; say whether it warned.

    Both must carry a render id (:func:`render_of`): files without one are not judged.
    """
    ids = render_of(first.provenance), render_of(second.provenance)
    if None in ids or ids[0] == ids[1]:
        return False
    print(f"focalstack: warning: {first_name} and {second_name} come from different renders (render ids "
          f"{ids[0]} and {ids[1]}): they do not describe the same scene and noise", file=sys.stderr)
    return True
