"""Values that more than one builder reads from its tables: arrays of tables and emitted radiance."""

from __future__ import annotations

from typing import Any, Mapping

from focalstack import checks
from focalstack.errors import FocalstackError


def radiance(where: str, value: Any) -> float | tuple[float, float, float]:
    """Emitted radiance: one non-negative number (grey) or ``[r, g, b]``."""
    if isinstance(value, list):
        return checks.vector(where, value, 3, low=0.0, low_inclusive=True)  # type: ignore[return-value]
    return checks.number(where, value, low=0.0, low_inclusive=True)


def table_list(where: str, value: Any) -> list[Mapping[str, Any]]:
    """A non-empty TOML array of tables (``[[where]]``), as given."""
    if not isinstance(value, list) or not value or not all(isinstance(v, Mapping) for v in value):
        raise FocalstackError(f"{where} must be a non-empty array of tables ([[{where}]])")
    return value


def spectrum(value: float | tuple[float, ...]) -> dict[str, Any]:
    """A Mitsuba spectrum dictionary: uniform for a number, ``rgb`` for a triple."""
    if isinstance(value, tuple):
        return {"type": "rgb", "value": list(value)}
    return {"type": "uniform", "value": value}
