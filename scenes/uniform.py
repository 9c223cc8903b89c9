"""The ``uniform`` scene kind: one constant emitter, the same radiance along every ray."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from ..recon.camera import Camera, check_keys
from .tables import radiance, spectrum

if TYPE_CHECKING:
    from . import Scene


def validate_uniform(tables: dict[str, Any], camera: Camera) -> dict[str, Any]:
    """``[background] radiance = 1.0`` (a number or ``[r, g, b]``; default 1)."""
    table = tables.get("background", {})
    check_keys("background", table, ("radiance",))
    return {"background": {"radiance": radiance("background.radiance", table.get("radiance", 1.0))}}


def uniform(scene: "Scene") -> dict[str, Any]:
    """A ``constant`` emitter and nothing else: the same radiance along every ray."""
    return {"background": {"type": "constant", "radiance": spectrum(scene.objects["background"]["radiance"])}}
