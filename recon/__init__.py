"""focalstack reconstruction core: camera, placement, files, operators, solvers, metrics.

Depends on NumPy and SciPy only; nothing here imports Mitsuba.
"""

from .camera import GRAPHENE_ABSORPTION, Camera, Plane
from .errors import FocalstackError
from .files import FocalStack, LightField, read_lightfield, read_stack, write_lightfield, write_stack
from .placement import place_planes

__all__ = [
    "GRAPHENE_ABSORPTION", "Camera", "Plane", "FocalstackError", "FocalStack", "LightField",
    "read_lightfield", "read_stack", "write_lightfield", "write_stack", "place_planes",
]
