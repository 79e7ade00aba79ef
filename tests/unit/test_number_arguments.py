"""The command-line number types take ASCII digits with an optional sign (and for floats a
point, an exponent, inf/nan) and nothing else, for every type built on them: a digit
separator ("1_0") or surrounding whitespace is refused by the integer types as by the float
ones, and a float may start with its point (".5")."""

from __future__ import annotations

import argparse

import pytest

from fincontroller.cliutil import (
    fifo_priority,
    finite_float,
    non_negative_int,
    positive_int,
    positive_seconds,
)


@pytest.mark.parametrize("parse", [positive_int, non_negative_int, fifo_priority])
@pytest.mark.parametrize("text", ["1_0", "3 ", " 3", "3\n", "\u0663", "+"])
def test_the_integer_types_refuse_what_python_int_would_take(parse, text: str) -> None:
    with pytest.raises(argparse.ArgumentTypeError, match="not an integer"):
        parse(text)


def test_the_integer_types_take_plain_and_signed_digits() -> None:
    assert positive_int("12") == 12 and positive_int("+7") == 7
    assert non_negative_int("0") == 0 and fifo_priority("99") == 99


@pytest.mark.parametrize(("text", "value"), [(".5", 0.5), ("-.25", -0.25), ("5.", 5.0),
                                             ("1e-3", 0.001), ("+2.5E2", 250.0)])  # fmt: skip
def test_the_float_types_take_a_leading_or_trailing_point_and_an_exponent(text, value) -> None:
    assert finite_float(text) == value
    if value > 0:
        assert positive_seconds(text) == value


@pytest.mark.parametrize("text", ["1_0.5", "0.5 ", ".", "1e", "e3"])
def test_the_float_types_refuse_anything_else(text: str) -> None:
    with pytest.raises(argparse.ArgumentTypeError, match="not a number"):
        finite_float(text)
