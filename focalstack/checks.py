"""Argument checks shared by the whole package, each raising a one-line :class:`FocalstackError`.

One owner per kind of value, so that every function that takes a count, a number or a
choice words its refusal the same way. ``name`` is what the message calls the value
(``"iterations"``, ``"disks sensor: views"``, ``"scene.toml: objects.disks[0].distance"``).

Booleans are refused where numbers are expected: ``True`` is an ``int`` in Python, and a
flag passed for a count is a bug, not a request for one.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np

from focalstack.errors import FocalstackError


def is_integer(value: Any) -> bool:
    """True for a Python or NumPy integer that is not a boolean."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def is_number(value: Any) -> bool:
    """True for a Python or NumPy integer or float that is not a boolean."""
    return is_integer(value) or isinstance(value, (float, np.floating))


def integer(name: str, value: Any, *, minimum: int | None = None, maximum: int | None = None) -> int:
    """``value`` as an ``int`` after checking it is an integer in ``[minimum, maximum]``.

    Parameters
    ----------
    name : str
        What the message calls the value.
    value : object
        The value to check.
    minimum, maximum : int, optional
        Inclusive bounds (none by default).

    Raises
    ------
    FocalstackError
        ``"<name> must be <a positive integer | a non-negative integer | an integer >= m |
        an integer in [m, M]>, got <value>"``.
    """
    low_ok = minimum is None or (is_integer(value) and value >= minimum)
    high_ok = maximum is None or (is_integer(value) and value <= maximum)
    if not (is_integer(value) and low_ok and high_ok):
        raise FocalstackError(f"{name} must be {_integer_range(minimum, maximum)}, got {value!r}")
    return int(value)


def integer_pair(name: str, value: Any, *, minimum: int = 1) -> tuple[int, int]:
    """``(rows, columns)`` from one integer (a square) or a two-element sequence of integers.

    Parameters
    ----------
    name : str
        What the message calls the value.
    value : int or sequence of two int
        One count for both axes, or ``[rows, columns]``.
    minimum : int, default 1
        Inclusive lower bound of each count.

    Raises
    ------
    FocalstackError
        ``"<name> must be <a positive integer | ...> or a pair [rows, columns] of them, got <value>"``.
    """
    pair = (value, value) if is_integer(value) else value
    try:
        rows, columns = pair
    except (TypeError, ValueError):
        rows = columns = None
    if not all(is_integer(n) and n >= minimum for n in (rows, columns)):
        raise FocalstackError(f"{name} must be {_integer_range(minimum, None)} or a pair [rows, columns] of them, "
                              f"got {value!r}")
    return int(rows), int(columns)


def _integer_range(minimum: int | None, maximum: int | None) -> str:
    if maximum is not None:
        return f"an integer in [{minimum}, {maximum}]" if minimum is not None else f"an integer <= {maximum}"
    if minimum == 1:
        return "a positive integer"
    if minimum == 0:
        return "a non-negative integer"
    return f"an integer >= {minimum}" if minimum is not None else "an integer"


def number(name: str, value: Any, *, low: float | None = None, high: float | None = None,
           low_inclusive: bool = False, high_inclusive: bool = True) -> float:
    """``value`` as a finite ``float`` after checking it lies between ``low`` and ``high``.

    Parameters
    ----------
    name : str
        What the message calls the value.
    value : object
        The value to check: a Python or NumPy number, not a boolean or a string.
    low, high : float, optional
        Bounds (none by default); ``low`` is exclusive unless ``low_inclusive``, ``high``
        inclusive unless ``high_inclusive=False``. ``low=0`` asks for a positive number.

    Raises
    ------
    FocalstackError
        When ``value`` is not a number, not finite, or out of bounds (the message gives the
        interval).
    """
    if not is_number(value) or not math.isfinite(value):
        raise FocalstackError(f"{name} must be a finite number, got {value!r}")
    if low is not None and not (value >= low if low_inclusive else value > low):
        raise FocalstackError(f"{name} must be {'>=' if low_inclusive else '>'} {low:g}, got {value!r}")
    if high is not None and not (value <= high if high_inclusive else value < high):
        raise FocalstackError(f"{name} must be {'<=' if high_inclusive else '<'} {high:g}, got {value!r}")
    return float(value)



def vector(name: str, value: Any, length: int, **bounds: Any) -> tuple[float, ...]:
    """``value`` as a tuple of ``length`` floats after checking each entry with :func:`number`.

    Parameters
    ----------
    name : str
        What the message calls the value; entry ``k`` is called ``name[k]``.
    value : object
        The value to check: a list (a TOML array) or tuple of ``length`` numbers.
    length : int
        The number of entries.
    **bounds
        ``low``, ``high``, ``low_inclusive``, ``high_inclusive`` of :func:`number`, for every entry.

    Raises
    ------
    FocalstackError
        ``"<name> must be a list of <length> numbers, got <value>"``, or the message of
        :func:`number` for the first bad entry.
    """
    if not isinstance(value, (list, tuple)) or len(value) != length:
        raise FocalstackError(f"{name} must be a list of {length} numbers, got {value!r}")
    return tuple(number(f"{name}[{k}]", v, **bounds) for k, v in enumerate(value))

def choice(name: str, value: Any, choices: Sequence[str]) -> str:
    """``value`` after checking it is one of ``choices``.

    Raises
    ------
    FocalstackError
        ``"unknown <name> <value> (choose from a, b, c)"``.
    """
    if not isinstance(value, str) or value not in choices:
        raise FocalstackError(f"unknown {name} {value!r} (choose from {', '.join(choices)})")
    return value


def nonnegative_number(name: str, value: Any) -> float:
    """``value`` as a finite ``float >= 0`` (a weight, a tolerance, a cut-off)."""
    return number(name, value, low=0, low_inclusive=True)


def check_keys(section: str, table: Mapping[str, Any], allowed: Sequence[str],
               required: Sequence[str] = ()) -> None:
    """Refuse unknown and missing keys of a scene-file or metadata table."""
    if not isinstance(table, Mapping):
        raise FocalstackError(f"{section} must be a table, got {type(table).__name__}")
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise FocalstackError(f"{section}: unknown key {unknown[0]!r} (allowed: {', '.join(allowed)})")
    missing = [k for k in required if k not in table]
    if missing:
        raise FocalstackError(f"{section}: missing key {missing[0]!r}")
