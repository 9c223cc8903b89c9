"""The shared argument checks: what they accept, what they refuse and how they say it."""

import numpy as np
import pytest

from focalstack import checks
from focalstack.errors import FocalstackError


@pytest.mark.parametrize("value", [3, np.int64(3), np.uint8(3)])
def test_integer_accepts_python_and_numpy_integers(value):
    assert checks.integer("n", value, minimum=1) == 3
    assert type(checks.integer("n", value)) is int


@pytest.mark.parametrize("value, minimum, maximum, words", [
    (True, 1, None, "n must be a positive integer, got True"),
    (0, 1, None, "n must be a positive integer, got 0"),
    (-1, 0, None, "n must be a non-negative integer, got -1"),
    (2.0, 2, None, "n must be an integer >= 2, got 2.0"),
    ("3", None, None, "n must be an integer, got '3'"),
    (9, 1, 8, "n must be an integer in [1, 8], got 9"),
])
def test_integer_refusals_name_the_value_and_the_range(value, minimum, maximum, words):
    with pytest.raises(FocalstackError) as error:
        checks.integer("n", value, minimum=minimum, maximum=maximum)
    assert str(error.value) == words


def test_number_bounds_and_types():
    assert checks.number("x", np.float32(0.5), low=0, high=1) == 0.5
    assert checks.number("x", 0, low=0, low_inclusive=True) == 0.0
    for value, words in [(0, "x must be > 0, got 0"), (1.5, "x must be <= 1, got 1.5"),
                         (float("nan"), "x must be a finite number, got nan"),
                         (False, "x must be a finite number, got False"),
                         ("1", "x must be a finite number, got '1'")]:
        with pytest.raises(FocalstackError, match=f"^{__import__('re').escape(words)}$"):
            checks.number("x", value, low=0, high=1)
    with pytest.raises(FocalstackError, match="x must be < 1, got 1"):
        checks.number("x", 1, high=1, high_inclusive=False)


def test_choice():
    assert checks.choice("solver", "cg", ("cg", "gd")) == "cg"
    with pytest.raises(FocalstackError, match=r"^unknown solver 'sgd' \(choose from cg, gd\)$"):
        checks.choice("solver", "sgd", ("cg", "gd"))


def test_vector_checks_its_length_and_every_entry():
    assert checks.vector("c", [1, 2.5], 2, low=0) == (1.0, 2.5)
    assert checks.vector("c", (np.float64(-1), 0), 2) == (-1.0, 0.0)  # no bounds: any finite numbers
    for value, words in [([1.0], "c must be a list of 2 numbers, got [1.0]"),
                         ("1, 2", "c must be a list of 2 numbers, got '1, 2'"),
                         ([1.0, 0.0], "c[1] must be > 0, got 0.0"),
                         ([True, 1.0], "c[0] must be a finite number, got True")]:
        with pytest.raises(FocalstackError) as error:
            checks.vector("c", value, 2, low=0)
        assert str(error.value) == words


def test_integer_pair_takes_a_square_or_rows_and_columns():
    assert checks.integer_pair("views", 3) == (3, 3)
    assert checks.integer_pair("views", [np.int64(2), 5]) == (2, 5)
    assert all(type(n) is int for n in checks.integer_pair("views", (np.uint8(2), 5)))
    for value in [(3, 2.5), (0, 10), True, (True, 2), "ab", (1, 2, 3), None]:
        with pytest.raises(FocalstackError) as error:
            checks.integer_pair("views", value)
        assert str(error.value) == f"views must be a positive integer or a pair [rows, columns] of them, got {value!r}"
    with pytest.raises(FocalstackError, match=r"^pixels must be an integer >= 2 or a pair"):
        checks.integer_pair("pixels", (1, 4), minimum=2)
