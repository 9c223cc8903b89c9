"""How the open views of a light field tile one Mitsuba film (shared by the sensor and the pipeline; no Mitsuba)."""

from __future__ import annotations

import math


def tile_grid(n_open: int) -> tuple[int, int]:
    """``(rows, columns)`` of tiles for ``n_open`` views: near-square, fewer than ``columns`` spare tiles."""
    columns = math.ceil(math.sqrt(n_open))
    return math.ceil(n_open / columns), columns
