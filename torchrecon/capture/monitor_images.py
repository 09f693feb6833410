"""Named monitor test images: black, white, grey, checkerboard, coordinate-encoding.

All functions return DISPLAY values ``(n_rows, n_cols, 3)`` in ``[0, 1]`` (what is sent to the
monitor); where the intended emitted light is not binary, the values are pre-compensated for the
monitor gamma so that the emitted radiance ``brightness * value ** gamma`` is the intended one.

Specs understood by :func:`named_monitor_image` (and by ``torchrecon simulate --patterns``):

- ``black``, ``white``, ``gray:V`` (emitted radiance ``V`` of white, ``0 <= V <= 1``),
- ``checker`` or ``checker:N`` (squares of ``N`` monitor pixels, default 64),
- ``coords``: red = column / (n_cols - 1), green = row / (n_rows - 1) in emitted radiance, blue 0;
  photographing it tells which monitor pixel each camera pixel sees.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch

from torchrecon.config import check_header
from torchrecon.errors import FormatError

NAMED = ("black", "white", "gray:V", "checker[:N]", "coords")


def checkerboard(
    n_rows: int, n_cols: int, square: int = 64, dtype=torch.float32, device=None
) -> torch.Tensor:
    """A checkerboard ``(n_rows, n_cols, 3)`` of ``square``-pixel squares, white at the top-left."""
    r = torch.arange(n_rows, device=device) // square
    c = torch.arange(n_cols, device=device) // square
    board = ((r[:, None] + c[None, :]) % 2 == 0).to(dtype)
    return board[..., None].expand(n_rows, n_cols, 3).clone()


def coordinate_image(
    n_rows: int, n_cols: int, gamma: float = 1.0, dtype=torch.float32, device=None
) -> torch.Tensor:
    """Red encodes the column, green the row (linear emitted radiance), ``(n_rows, n_cols, 3)``."""
    r = torch.arange(n_rows, dtype=dtype, device=device) / max(n_rows - 1, 1)
    c = torch.arange(n_cols, dtype=dtype, device=device) / max(n_cols - 1, 1)
    img = torch.zeros(n_rows, n_cols, 3, dtype=dtype, device=device)
    img[..., 0] = c[None, :]
    img[..., 1] = r[:, None]
    return to_display(img, gamma, None)


def named_monitor_image(
    spec: str, n_rows: int, n_cols: int, gamma: float = 1.0, dtype=torch.float32, device=None
) -> torch.Tensor:
    """The monitor image a spec names (see the module doc), ``(n_rows, n_cols, 3)`` display values."""
    name, _, arg = spec.partition(":")
    if name == "black":
        return torch.zeros(n_rows, n_cols, 3, dtype=dtype, device=device)
    if name == "white":
        return torch.ones(n_rows, n_cols, 3, dtype=dtype, device=device)
    if name in ("gray", "grey"):
        try:
            v = float(arg)
        except ValueError:
            raise FormatError(
                f"pattern {spec!r}: expected gray:V with a number 0 <= V <= 1"
            ) from None
        if not 0.0 <= v <= 1.0:
            raise FormatError(f"pattern {spec!r}: expected 0 <= V <= 1, found {v}")
        return to_display(
            torch.full((n_rows, n_cols, 3), v, dtype=dtype, device=device), gamma, None
        )
    if name == "checker":
        try:
            square = int(arg) if arg else 64
        except ValueError:
            raise FormatError(f"pattern {spec!r}: expected checker:N with an integer N") from None
        if square <= 0:
            raise FormatError(f"pattern {spec!r}: expected a positive square size, found {square}")
        return checkerboard(n_rows, n_cols, square, dtype, device)
    if name == "coords":
        return coordinate_image(n_rows, n_cols, gamma, dtype, device)
    raise FormatError(
        f"pattern {spec!r}: expected one of {', '.join(NAMED)}, an image file or a plan folder"
    )


def is_named(spec: str) -> bool:
    return spec.partition(":")[0] in ("black", "white", "gray", "grey", "checker", "coords")


# --------------------------------------------------------------------------- plan images
PLAN_SCHEME = "frequency-phase"  # the pattern scheme of torchrecon.matting.plan
PLAN_VERSION = 1
_PLAN_KINDS = ("black", "white", "gray", "row", "col", "named")


def line_cosines(n: int, regions: int, period: int, t: torch.Tensor) -> torch.Tensor:
    """The zero-mean frequency(+phase) code ``cos(2 pi f_l t / N + phi_l)`` of one monitor axis.

    The code of docs/formats-matting.md (and of the matting stage's ``LineCode``): line ``l`` of
    ``n`` has frequency ``f_l = l mod m + 1`` and phase ``phi_l = 2 pi (l // m) / k`` with
    ``m = ceil(n / k)`` (``k = regions``), at frame ``t`` of period ``N``. The phases are float64
    and ``f t`` is reduced modulo ``N`` in integers first (exact even for large ``t``).

    Args:
        n, regions, period: the axis's lines ``n``, phase regions ``k`` and period ``N``.
        t: ``(M,)`` integer frame ids.

    Returns:
        ``(M, n)`` float64 on ``t``'s device.
    """
    lines = torch.arange(n, device=t.device)
    m = -(-int(n) // int(regions))
    freq = lines % m + 1
    phase = (lines // m).to(torch.float64) * (2 * math.pi / regions)
    ft = (t.to(torch.long)[:, None] * freq[None, :]) % int(period)
    arg = ft.to(torch.float64) * (2 * math.pi / int(period)) + phase[None, :]
    return torch.cos(arg)


def line_light(
    n: int, regions: int, period: int, xi: float, t: torch.Tensor, dtype=torch.float32
) -> torch.Tensor:
    """Linear light ``xi (cos(2 pi f_l t / N + phi_l) + 1)`` of the ``n`` lines of one axis at
    frame ids ``t (M,)``: ``(M, n)`` in ``[0, 2 xi]`` (units of white), computed in float64 and
    given in ``dtype`` (:func:`line_cosines` gives the code)."""
    return (float(xi) * (line_cosines(n, regions, period, t) + 1.0)).to(dtype)


def to_display(linear: torch.Tensor, gamma: float, bits: int | None = 8) -> torch.Tensor:
    """Display values whose emitted light is ``linear`` (monitor gamma pre-compensated).

    Args:
        linear: ``(*)`` wanted light in units of the monitor's white, in ``[0, 1]``.
        gamma: the monitor's ``emitted = brightness * value ** gamma`` exponent.
        bits: quantise to this many bits per channel (8 for a normal monitor); None: no rounding.

    Returns:
        ``(*)`` display values in ``[0, 1]`` (multiples of ``1 / (2**bits - 1)`` when quantised).
    """
    v = linear.clamp(0.0, 1.0) ** (1.0 / float(gamma))
    if bits is not None:
        q = float(2 ** int(bits) - 1)
        v = torch.round(v * q) / q
    return v


def _plan_int(d: dict, key: str, where: str, minimum: int = 1) -> int:
    v = d.get(key)
    if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
        raise FormatError(f"{where}.{key}: expected an integer >= {minimum}, found {v!r}")
    return v


@dataclass(frozen=True)
class PlanImages:
    """The monitor images of a frequency(+phase) capture plan, generated from the plan itself.

    What ``torchrecon patterns --write-images`` writes, without the files: the ``patterns``
    field of a plan's capture.json (docs/formats-matting.md) plus the frames' ``pattern``
    objects define every monitor image, so displays and the virtual lab render them on the fly.
    Equal, after the display quantisation (8 or 16 bits), to the images the matting stage's
    ``CapturePlan.display_image`` makes (tested value for value).

    Attributes:
        n_rows, n_cols: monitor pixels.
        xi: pattern amplitude.
        row, col: ``(regions, period)`` of each axis's code.
        frames: one pattern object per frame, in frame order (``{"kind": "row", "t": 12}``...).
        gamma: the display gamma the images are pre-compensated for.
        bits: display quantisation (8, 16, or None for unquantised values).
    """

    n_rows: int
    n_cols: int
    xi: float
    row: tuple[int, int]
    col: tuple[int, int]
    frames: tuple[dict, ...]
    gamma: float = 2.2
    bits: int | None = 8

    @classmethod
    def from_plan(
        cls,
        patterns: dict,
        frames: Sequence[dict] | None = None,
        *,
        gamma: float | None = None,
        bits: int | None | str = "plan",
        where: str = "patterns",
    ) -> PlanImages:
        """Read the ``patterns`` field of a capture.json.

        Args:
            patterns: the plan (scheme ``frequency-phase`` version 1).
            frames: the frames' ``pattern`` objects in frame order (default the plan's canonical
                order: black, white, grey levels, row then column frames).
            gamma: the display gamma (default the one the plan records in ``display``, else 2.2).
            bits: display bits (default the plan's ``display.bits``, else 8).
            where: named in errors.

        Raises:
            FormatError: another scheme or version, or a field missing or out of range.
        """
        if not isinstance(patterns, dict):
            raise FormatError(f"{where}: expected the pattern plan object, found {patterns!r}")
        check_header(patterns, PLAN_SCHEME, PLAN_VERSION, where, "plan", format_key="scheme")
        n_rows, n_cols = _plan_int(patterns, "n_rows", where), _plan_int(patterns, "n_cols", where)
        xi = patterns.get("xi")
        if isinstance(xi, bool) or not isinstance(xi, (int, float)) or not 0 < xi <= 0.5:
            raise FormatError(f"{where}.xi: expected 0 < xi <= 0.5, found {xi!r}")
        axes = []
        for name, n in (("row", n_rows), ("col", n_cols)):
            a = patterns.get(name)
            if not isinstance(a, dict):
                raise FormatError(f"{where}.{name}: expected an object, found {a!r}")
            k = _plan_int(a, "regions", f"{where}.{name}")
            period = _plan_int(a, "period", f"{where}.{name}")
            if k > n or period <= 2 * (-(-n // k)):
                raise FormatError(
                    f"{where}.{name}: expected regions <= {n} and period > 2 ceil(n / regions), "
                    f"found regions {k}, period {period}"
                )
            axes.append((k, period))
        display = patterns.get("display") or {}
        if gamma is None:
            gamma = float(display.get("gamma", 2.2))
        if bits == "plan":
            bits = display.get("bits", 8)
        if bits is not None and bits not in (8, 16):
            raise FormatError(f"{where}.display.bits: expected 8 or 16, found {bits!r}")
        if frames is None:
            frames = [{"kind": "black"}, {"kind": "white"}]
            frames += [{"kind": "gray", "level": float(v)} for v in patterns.get("gray_levels", [])]
            frames += [{"kind": "row", "t": int(t)} for t in patterns.get("omega_row", [])]
            frames += [{"kind": "col", "t": int(t)} for t in patterns.get("omega_col", [])]
        out = cls(n_rows, n_cols, float(xi), axes[0], axes[1], tuple(frames), float(gamma), bits)
        for i in range(len(out.frames)):
            out._check_frame(i, f"{where}: frame {i}")
        return out

    @classmethod
    def from_manifest(cls, manifest: Any, where: str = "capture.json") -> PlanImages:
        """The plan of a capture (or plan folder) manifest, over its frames in manifest order;
        the gamma and bits are the plan's (else the monitor's gamma and 8 bits)."""
        if manifest.patterns is None:
            raise FormatError(
                f"{where}: expected a 'patterns' field (the capture plan), found none"
            )
        display = manifest.patterns.get("display") or {}
        gamma = display.get("gamma")
        if gamma is None and manifest.monitor is not None:
            gamma = manifest.monitor.gamma
        return cls.from_plan(
            manifest.patterns,
            [f.pattern or {} for f in manifest.frames],
            gamma=gamma,
            where=f"{where}: patterns",
        )

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def shape(self) -> tuple[int, int]:
        """``(n_rows, n_cols)``."""
        return (self.n_rows, self.n_cols)

    def renders(self, index: int) -> bool:
        """Whether frame ``index``'s image follows from the plan (not an outside image file)."""
        return (self.frames[index] or {}).get("kind") in _PLAN_KINDS

    def _check_frame(self, i: int, where: str) -> None:
        pat = self.frames[i] or {}
        kind = pat.get("kind")
        if kind in ("row", "col"):
            t, period = pat.get("t"), (self.row if kind == "row" else self.col)[1]
            if isinstance(t, bool) or not isinstance(t, int) or not 0 <= t < period:
                raise FormatError(
                    f"{where}: {kind} frame id t: expected 0..{period - 1}, found {t!r}"
                )
        elif kind == "gray":
            lvl = pat.get("level")
            if isinstance(lvl, bool) or not isinstance(lvl, (int, float)) or not 0 <= lvl <= 1:
                raise FormatError(f"{where}: gray level: expected 0 <= level <= 1, found {lvl!r}")
        elif kind == "named" and not isinstance(pat.get("spec"), str):
            raise FormatError(f"{where}: named pattern: expected a 'spec' string")

    def describe(self, index: int) -> dict:
        """What defines frame ``index``'s image, JSON-ready: ``{"frame", "pattern", "code"}``
        with ``code`` = ``n_rows``, ``n_cols``, ``xi``, ``row``/``col`` (``regions``,
        ``period``), ``gamma``, ``bits`` (docs/formats-matting.md gives the formula)."""
        return {
            "frame": int(index),
            "pattern": dict(self.frames[index] or {}),
            "code": {
                "scheme": PLAN_SCHEME,
                "n_rows": self.n_rows,
                "n_cols": self.n_cols,
                "xi": self.xi,
                "row": {"regions": self.row[0], "period": self.row[1]},
                "col": {"regions": self.col[0], "period": self.col[1]},
                "gamma": self.gamma,
                "bits": self.bits,
            },
        }

    def images(
        self, indices: int | Sequence[int] | torch.Tensor, dtype=torch.float32, device=None
    ) -> torch.Tensor:
        """Display values of frames ``indices``: ``(B, n_rows, n_cols, 3)`` in ``[0, 1]`` (an int
        gives ``(n_rows, n_cols, 3)``); deterministic, computed per monitor line then broadcast.

        Raises:
            FormatError: an index out of range, or a frame whose image is an outside file.
        """
        single = isinstance(indices, int)
        idx = [int(indices)] if single else [int(i) for i in torch.as_tensor(indices).flatten()]
        shape = (self.n_rows, self.n_cols, 3)
        out = torch.empty((len(idx), *shape), dtype=dtype, device=device)
        groups: dict[str, list[tuple[int, int]]] = {}
        for j, i in enumerate(idx):
            if not 0 <= i < len(self.frames):
                raise FormatError(f"plan images: expected frames 0..{len(self) - 1}, found {i}")
            pat = self.frames[i] or {}
            kind = pat.get("kind")
            if kind in ("row", "col"):
                groups.setdefault(kind, []).append((j, int(pat["t"])))
            elif kind in ("black", "white"):
                out[j] = to_display(
                    torch.full(shape, float(kind == "white"), dtype=torch.float32), self.gamma,
                    self.bits,
                ).to(dtype)  # fmt: skip
            elif kind == "gray":  # grey frames are display values (as the plan defines them)
                out[j] = float(pat["level"])
            elif kind == "named":
                out[j] = named_monitor_image(pat["spec"], self.n_rows, self.n_cols, self.gamma)
            else:
                raise FormatError(
                    f"plan images: frame {i} ({kind!r}) is not generated from the plan; it needs "
                    "its monitor image file"
                )
        for kind, items in groups.items():
            n, (k, period) = (self.n_rows, self.row) if kind == "row" else (self.n_cols, self.col)
            t = torch.tensor([t for _, t in items], device=device)
            v = to_display(line_light(n, k, period, self.xi, t), self.gamma, self.bits)
            v = v.to(dtype)
            pos = torch.tensor([j for j, _ in items], device=out.device)
            if kind == "row":
                out[pos] = v[:, :, None, None].expand(-1, -1, self.n_cols, 3)
            else:
                out[pos] = v[:, None, :, None].expand(-1, self.n_rows, -1, 3)
        return out[0] if single else out


def monitor_image(
    plan: Any,
    index: int | Sequence[int] | torch.Tensor,
    *,
    gamma: float | None = None,
    bits: int | None | str = "plan",
    dtype=torch.float32,
    device=None,
) -> torch.Tensor:
    """The monitor image(s) of frame(s) ``index`` of a plan, made from the plan itself.

    Args:
        plan: a :class:`PlanImages`, a capture / plan-folder ``CaptureManifest`` (its
            ``patterns`` and frames), a ``patterns`` mapping (canonical frame order), or the
            matting stage's ``CapturePlan`` (anything with ``to_json()`` and ``frames``; give
            ``gamma``: it does not record one).
        index: a frame position (``(n_rows, n_cols, 3)``) or a sequence of them
            (``(B, n_rows, n_cols, 3)``).
        gamma, bits: override the display gamma / bits the plan records.

    Returns:
        Display values in ``[0, 1]``, equal to what ``torchrecon patterns --write-images``
        writes (after its quantisation).
    """
    if not isinstance(plan, PlanImages):
        if hasattr(plan, "frames") and hasattr(plan, "patterns"):  # a CaptureManifest
            plan = PlanImages.from_manifest(plan)
        elif hasattr(plan, "to_json") and hasattr(plan, "frames"):  # a CapturePlan
            plan = PlanImages.from_plan(plan.to_json(), list(plan.frames), gamma=gamma, bits=bits)
        else:
            plan = PlanImages.from_plan(plan, gamma=gamma, bits=bits)
    if gamma is not None or bits != "plan":
        plan = dataclasses.replace(
            plan,
            gamma=plan.gamma if gamma is None else float(gamma),
            bits=plan.bits if bits == "plan" else bits,
        )
    return plan.images(index, dtype, device)


def shown_image(root: Any, manifest: Any, position: int, plan: PlanImages | None = None):
    """The monitor image frame ``manifest.frames[position]`` of the capture in folder ``root``
    showed, ``(n_rows, n_cols, 3)`` display values, or None when the capture does not say.

    Its ``monitor_image`` file where it has one (checked against the plan where the plan defines
    the frame: a file that is another frame's image is refused), else the plan's own image of
    the frame. ``plan``: the capture's :class:`PlanImages` when already made.

    Raises:
        FormatError: one line naming the frame: the file is missing or unreadable, or it is not
            the image of the frame's pattern.
    """
    from pathlib import Path

    from torchrecon.fileio import read_image

    rec = manifest.frames[position]
    if plan is None and manifest.patterns is not None:
        if manifest.patterns.get("scheme") == PLAN_SCHEME:
            plan = PlanImages.from_manifest(manifest, f"{root}/capture.json")
    planned = plan.images(position) if plan is not None and plan.renders(position) else None
    if rec.monitor_image is None:
        return planned
    path = Path(root) / rec.monitor_image
    where = f"capture {root}: frame {rec.index}"
    if not path.is_file():
        raise FormatError(f"{where}: its monitor image {rec.monitor_image} is missing")
    try:
        img = read_image(path, channels=3)
    except FormatError as exc:
        raise FormatError(f"{where}: monitor image {rec.monitor_image}: {exc}") from None
    if planned is not None:
        bits = plan.bits or 16
        if img.shape != planned.shape or float((img - planned).abs().max()) > 0.5 / (2**bits - 1):
            raise FormatError(
                f"{where}: its monitor image {rec.monitor_image} is not the image of its pattern "
                f"{rec.pattern}"
            )
    return img


__all__ = [
    "checkerboard",
    "coordinate_image",
    "named_monitor_image",
    "is_named",
    "NAMED",
    "PlanImages",
    "monitor_image",
    "shown_image",
    "line_cosines",
    "line_light",
    "to_display",
]
