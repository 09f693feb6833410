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

import torch

from torchrecon.errors import FormatError

NAMED = ("black", "white", "gray:V", "checker[:N]", "coords")


def _compensate(linear: torch.Tensor, gamma: float) -> torch.Tensor:
    return linear.clamp(0.0, 1.0) ** (1.0 / gamma)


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
    return _compensate(img, gamma)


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
        return _compensate(torch.full((n_rows, n_cols, 3), v, dtype=dtype, device=device), gamma)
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


__all__ = ["checkerboard", "coordinate_image", "named_monitor_image", "is_named", "NAMED"]
