"""argparse types shared by the command line and the benchmarks' option groups: a bad value is a
one-line usage error naming it."""

from __future__ import annotations

import argparse


def _number(value: str) -> float:
    try:
        return float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {value!r}") from None


def non_negative(value: str) -> float:
    """A float >= 0."""
    x = _number(value)
    if not x >= 0:
        raise argparse.ArgumentTypeError(f"must be >= 0: {value!r}")
    return x


def positive(value: str) -> float:
    """A float > 0."""
    x = _number(value)
    if not x > 0:
        raise argparse.ArgumentTypeError(f"must be > 0: {value!r}")
    return x


def positive_int(value: str) -> int:
    """An integer >= 1."""
    try:
        n = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {value!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1: {value!r}")
    return n
