"""Dataclass settings from config mappings, with unknown keys refused in one clear line."""

from __future__ import annotations

from dataclasses import fields
from typing import Any, TypeVar

from torchrecon.errors import FormatError

T = TypeVar("T")


def checked_settings(
    cls: type[T], d: dict[str, Any] | None, where: str, what: str = "setting"
) -> dict[str, Any]:
    """A copy of ``d`` (``None`` = empty) whose keys are all fields of the dataclass ``cls``.

    Raises:
        FormatError: naming ``where``, the unknown keys and the allowed ones.
    """
    d = dict(d or {})
    names = {f.name for f in fields(cls)}
    bad = sorted(set(d) - names)
    if bad:
        raise FormatError(f"{where}: unknown {what}(s) {bad}; expected some of {sorted(names)}")
    return d


__all__ = ["checked_settings"]
