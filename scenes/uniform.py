"""The ``uniform`` scene kind: one constant emitter, the same radiance along every ray."""

from __future__ import annotations

from typing import Any

from focalstack.camera import Camera
from focalstack.checks import check_keys
from focalstack.scenes.scene import Scene
from focalstack.scenes.tables import radiance, spectrum


def validate_uniform(tables: dict[str, Any], camera: Camera) -> dict[str, Any]:
    """``[background] radiance = 1.0`` (a number or ``[r, g, b]``; default 1)."""
    table = tables.get("background", {})
    check_keys("background", table, ("radiance",))
    return {"background": {"radiance": radiance("background.radiance", table.get("radiance", 1.0))}}


def uniform(scene: "Scene") -> dict[str, Any]:
    """A ``constant`` emitter and nothing else: the same radiance along every ray."""
    return {"background": {"type": "constant", "radiance": spectrum(scene.objects["background"]["radiance"])}}
