"""Argument types shared by several subcommands (not a subcommand: no ``register``)."""

from __future__ import annotations

import argparse


def parse_indices(text: str | None) -> list[int] | None:
    """``"all"`` (or None) -> None; ``"0,2,3"`` -> ``[0, 2, 3]``; anything else -> argparse error."""
    if text is None or text == "all":
        return None
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected 'all' or comma-separated indices, found {text!r}"
        ) from None


# ----------------------------------------------------------------------- bounded numbers
def _number(text: str, kind: type, what: str, ok) -> int | float:
    try:
        value = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, found {text!r}") from None
    if kind is float and value != value:  # NaN
        raise argparse.ArgumentTypeError(f"expected {what}, found {text!r}")
    if not ok(value):
        raise argparse.ArgumentTypeError(f"expected {what}, found {text}")
    return value


def positive_int(text: str) -> int:
    """An argparse type: an integer >= 1 (thread counts, sizes), else a one-line usage error."""
    return _number(text, int, "a positive integer", lambda v: v >= 1)


def nonnegative_int(text: str) -> int:
    """An argparse type: an integer >= 0."""
    return _number(text, int, "an integer >= 0", lambda v: v >= 0)


def positive_float(text: str) -> float:
    """An argparse type: a finite number > 0."""
    return _number(text, float, "a number > 0", lambda v: 0 < v < float("inf"))


def nonnegative_float(text: str) -> float:
    """An argparse type: a finite number >= 0 (noise levels)."""
    return _number(text, float, "a number >= 0", lambda v: 0 <= v < float("inf"))
