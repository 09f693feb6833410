"""Argument types shared by several subcommands (not a subcommand: no ``register``)."""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path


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


# ---------------------------------------------------------------------------- naming views
VIEW_TOLERANCE_DEG = 0.1  # how near a named angle must be to a view's angle
VIEWS_HELP = (
    "turntable views: 'all', view indices '0,2', or angles in degrees '180deg', "
    "'0deg,180deg', '0:360:45deg' (start:stop:step, stop excluded), matched to within "
    f"{VIEW_TOLERANCE_DEG} degree"
)


@dataclass(frozen=True)
class ViewSelection:
    """The turntable views named on a command line (``--views``).

    A view is one turntable angle of a scene or capture; view ``i`` is the ``i``-th angle (in the
    order the scene lists them, or the order they first appear in ``capture.json``). Each item is a
    view index (an int) or an angle in degrees (a float); ``items`` None means every view.
    """

    items: tuple[int | float, ...] | None = None
    text: str = "all"

    @property
    def is_all(self) -> bool:
        return self.items is None

    def resolve(
        self, angles: Sequence[float], where: str, tolerance_deg: float = VIEW_TOLERANCE_DEG
    ) -> list[int]:
        """Indices into ``angles`` (the views' angles, radians) of the views named.

        Raises:
            TorchreconError: for an index out of range, or an angle no view is within
                ``tolerance_deg`` of (naming the nearest views), in one line naming ``where``.
        """
        from torchrecon.errors import TorchreconError

        n = len(angles)
        if self.items is None:
            return list(range(n))
        deg = [math.degrees(float(a)) for a in angles]
        out: list[int] = []
        for item in self.items:
            if isinstance(item, int):
                if not 0 <= item < n:
                    raise TorchreconError(
                        f"--views {self.text}: {where} has {n} view(s) (indices 0..{n - 1}), "
                        f"found index {item}"
                    )
                out.append(item)
                continue
            dist = [abs(_wrap_deg(d - item)) for d in deg]
            best = min(range(n), key=dist.__getitem__) if n else None
            if best is None or dist[best] > tolerance_deg:
                near = sorted(range(n), key=dist.__getitem__)[:2]
                names = ", ".join(f"view {i} at {deg[i]:.4g}deg" for i in near) or "no views"
                raise TorchreconError(
                    f"--views {self.text}: {where} has no view at {item:g}deg (within "
                    f"{tolerance_deg:g} degree); nearest: {names}"
                )
            out.append(best)
        return out

    def angles_rad(self) -> list[float] | None:
        """The named angles in radians where every item is an angle (None for ``all``).

        Raises:
            TorchreconError: if an item is a view index (there are no views to index yet).
        """
        from torchrecon.errors import TorchreconError

        if self.items is None:
            return None
        if any(isinstance(i, int) for i in self.items):
            raise TorchreconError(
                f"--views {self.text}: view indices need known turntable angles; name the "
                "angles in degrees instead, e.g. '0deg,90deg' or '0:360:30deg'"
            )
        return [math.radians(float(i)) for i in self.items]


def _wrap_deg(d: float) -> float:
    """``d`` degrees wrapped to (-180, 180]."""
    w = math.fmod(d, 360.0)
    if w > 180.0:
        w -= 360.0
    elif w <= -180.0:
        w += 360.0
    return w


def _degree_items(body: str) -> list[float]:
    if ":" in body:
        parts = [float(x) for x in body.split(":")]
        if len(parts) != 3 or not parts[2] > 0 or not all(map(math.isfinite, parts)):
            raise ValueError
        start, stop, step = parts
        n = int(math.floor((stop - start) / step - 1e-9)) + 1
        return [start + k * step for k in range(max(n, 0))]
    v = float(body)
    if not math.isfinite(v):
        raise ValueError
    return [v]


def parse_views(text: str | None) -> ViewSelection:
    """``--views`` text -> :class:`ViewSelection`: ``"all"`` (or None), view indices ``"0,2"``,
    angles in degrees ``"180deg"``, ``"0deg,180deg"``, ``"0:360:45deg"``; items may be mixed.
    Anything else is an argparse error naming the item."""
    if text is None or text.strip() == "all":
        return ViewSelection()
    items: list[int | float] = []
    for raw in text.split(","):
        item = raw.strip()
        if not item:
            continue
        try:
            if item.endswith("deg"):
                items += _degree_items(item[: -len("deg")])
            else:
                items.append(int(item))
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected 'all', view indices (0,2) or angles in degrees (180deg, "
                f"0:360:45deg), found {item!r} in {text!r}"
            ) from None
    if not items:
        raise argparse.ArgumentTypeError(f"expected at least one view, found {text!r}")
    return ViewSelection(tuple(items), text)


def add_views_option(
    p: argparse.ArgumentParser, default: ViewSelection | None, detail: str
) -> None:
    """``--views VIEWS`` (into ``args.views``, a :class:`ViewSelection`, or ``default``); its help
    is :data:`VIEWS_HELP` then ``detail`` (what the command does with it, its default)."""
    p.add_argument(
        "--views",
        type=parse_views,
        default=default,
        metavar="VIEWS",
        help=f"{VIEWS_HELP}; {detail}",
    )


def add_monitor_positions_option(p: argparse.ArgumentParser, default_help: str) -> None:
    """``--monitor-positions 0,2`` (into ``args.monitor_positions``: a list of indices, None for
    all); ``default_help`` says which positions are taken without it."""
    p.add_argument(
        "--monitor-positions",
        type=parse_indices,
        default=None,
        help=f"monitor position indices ({default_help})",
    )


#: the frame encodings a command can write (``--encoding``; a capture may also hold exr frames)
FRAME_ENCODINGS = ("png16", "png8", "npy")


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


# ----------------------------------------------------------------------- settings overrides
def add_overrides_option(p: argparse.ArgumentParser, what: str, example: str) -> None:
    """``--set KEY=VALUE`` (repeatable, into ``args.overrides``): override a field of ``what``
    (e.g. ``"PNCConfig"``); the settings layer (:func:`torchrecon.config.parse_overrides`) reads
    VALUE as YAML and names a wrong key as an override, not as the file's."""
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help=f"override a {what} field, e.g. --set {example} (VALUE is YAML); repeatable",
    )


def refuse_existing(out: str | Path, existing: Sequence[str | Path], alternative: str = "") -> None:
    """Every command's one line when its output is already there: ``--out OUT: NAME exists
    (pass --overwrite to replace it)``, with ``(and K more)`` where several are, and an
    ``alternative`` (``"or --resume ..."``) where the command has one. Nothing when
    ``existing`` is empty (the caller lists only what exists and was not asked to be replaced)."""
    if not existing:
        return
    from torchrecon.errors import OutputExistsError

    more = f" (and {len(existing) - 1} more)" if len(existing) > 1 else ""
    alt = f"; {alternative}" if alternative else ""
    raise OutputExistsError(
        f"--out {out}: {existing[0]}{more} exists (pass --overwrite to replace it{alt})"
    )
