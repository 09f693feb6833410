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
