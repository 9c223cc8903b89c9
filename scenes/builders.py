"""Scene builders: one per scene kind, from validated object tables to Mitsuba entries.

Each :class:`Builder` names the top-level tables of its kind, checks them
(``validate(tables, camera) -> objects``: lengths in metres, the scene-file frame of
a person behind the camera, ``x`` right, ``y`` up, ``z`` in front of the lens) and
turns the checked objects into ``mi.load_dict`` entries (``build(scene) -> dict``).
Mitsuba's world is the camera frame of ``DESIGN.md`` section 2, right-handed with
``+z`` along the optical axis and ``+y`` up, so a scene point ``(x, y, z)`` sits at
world ``(-x, y, z)`` (:func:`focalstack.scenes.frame.to_world`).

The kinds live in their own modules (:mod:`~focalstack.scenes.uniform`,
:mod:`~focalstack.scenes.disks`, :mod:`~focalstack.scenes.room`). ``build`` needs the
Mitsuba variant to be set already; ``validate`` and the NumPy and trimesh helpers
(:func:`~focalstack.scenes.disks.disk_texture`,
:func:`~focalstack.scenes.textures.texture_image`,
:func:`~focalstack.scenes.room.room_meshes`) do not import Mitsuba.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from focalstack.camera import Camera
from focalstack.scenes.disks import disks, validate_disks
from focalstack.scenes.room import room, validate_room
from focalstack.scenes.scene import Scene
from focalstack.scenes.uniform import uniform, validate_uniform


@dataclass(frozen=True)
class Builder:
    """A scene kind: the tables it reads, how they are checked, how they are built."""

    tables: tuple[str, ...]
    validate: Callable[[dict[str, Any], Camera], dict[str, Any]]
    build: Callable[["Scene"], dict[str, Any]]


#: Scene kinds by the name ``[scene] builder`` gives.
BUILDERS: dict[str, Builder] = {
    "uniform": Builder(("background",), validate_uniform, uniform),
    "disks": Builder(("disks",), validate_disks, disks),
    "room": Builder(("materials", "objects", "lights", "environment"), validate_room, room),
}
