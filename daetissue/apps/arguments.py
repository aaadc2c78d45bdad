"""Argument types of the command line: each turns a string into a checked value or
refuses it with one line naming the value (argparse prints it after the option).

Imported by :mod:`daetissue.apps.cli`, which builds every command's parser and
imports a command's module only when that command runs.  No numpy: ``daetissue --help``
imports nothing heavy (issue 18).
"""

import argparse
import math


def _number(text, test, rule):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not test(value):
        raise argparse.ArgumentTypeError(f"{text} must be {rule}")
    return value


def positive(text):
    """A finite number > 0."""
    return _number(text, lambda v: v > 0 and math.isfinite(v), "> 0")


def nonnegative(text):
    """A finite number >= 0."""
    return _number(text, lambda v: 0 <= v < math.inf, ">= 0")


def unit(text):
    """A number in [0, 1]."""
    return _number(text, lambda v: 0 <= v <= 1, "in [0, 1]")


def count(text):
    """An integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text} must be >= 1")
    return value


def name_value(text, bounds=False):
    """``NAME=VALUE`` -> (name, float), or with ``bounds`` ``NAME=LO:HI`` -> (name,
    (lo, hi)), an empty side unbounded."""
    name, eq, value = text.partition("=")
    form = "NAME=LO:HI" if bounds else "NAME=VALUE"
    if not eq or not name:
        raise argparse.ArgumentTypeError(f"{text!r}: expected {form}")
    try:
        if bounds:
            lo, colon, hi = value.partition(":")
            if not colon:
                raise ValueError
            return name, (float(lo) if lo else -math.inf, float(hi) if hi else math.inf)
        return name, float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected {form} with numbers "
                                         f"(an empty LO or HI is unbounded)") from None
