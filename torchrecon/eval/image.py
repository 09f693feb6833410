"""Image metrics (PSNR, RMSE, masked) and a procedural natural-looking test image."""

from __future__ import annotations

import math

import torch

from torchrecon.errors import ShapeError
from torchrecon.shape_check import check_shape


def _mask_of(a: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    if mask is None:
        return torch.ones(a.shape[:2], dtype=torch.bool, device=a.device)
    check_shape(mask, f"{a.shape[0]} {a.shape[1]}", "mask")
    return mask.to(torch.bool)


def mse(a: torch.Tensor, b: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Mean squared error over the pixels in ``mask`` (all channels).

    Args:
        a, b: ``(H, W, C)`` images.
        mask: ``(H, W)`` bool (default: every pixel).

    Returns:
        scalar tensor.
    """
    dims = check_shape(a, "H W C", "a")
    check_shape(b, "H W C", "b", dims)
    m = _mask_of(a, mask)
    if not bool(m.any()):
        raise ShapeError("mse: expected a mask with at least one pixel, found an empty mask")
    d = (a - b.to(a.dtype))[m]
    return (d * d).mean()


def psnr(
    a: torch.Tensor, b: torch.Tensor, mask: torch.Tensor | None = None, peak: float = 1.0
) -> float:
    """Peak signal-to-noise ratio in dB, ``10 log10(peak^2 / MSE)`` over ``mask``.

    Args:
        a, b: ``(H, W, C)``; mask: ``(H, W)`` bool or None; peak: the signal's peak value.

    Returns:
        PSNR in dB (``inf`` for identical images).
    """
    e = float(mse(a, b, mask))
    return math.inf if e == 0 else 10.0 * math.log10(peak * peak / e)


def rmse(a: torch.Tensor, b: torch.Tensor, mask: torch.Tensor | None = None) -> float:
    """Root mean squared error over ``mask`` (see :func:`mse`)."""
    return float(mse(a, b, mask).sqrt())


def natural_background(
    height: int,
    width: int,
    seed: int = 0,
    n_shapes: int = 24,
    dtype: torch.dtype = torch.float32,
    device=None,
) -> torch.Tensor:
    """A procedural natural-looking colour image: smooth multi-scale coloured noise, gradients
    and soft-edged discs/bars (no downloads, fully determined by ``seed``).

    Returns:
        ``(height, width, 3)`` in ``[0, 1]`` (display values).
    """
    g = torch.Generator(device="cpu").manual_seed(int(seed))
    img = torch.zeros(3, height, width, dtype=torch.float64)
    # multi-scale smooth noise (1/f-like amplitude)
    for level, amp in ((4, 0.5), (8, 0.3), (16, 0.2), (48, 0.12), (128, 0.06)):
        base = torch.rand(1, 3, level, level, generator=g, dtype=torch.float64) - 0.5
        up = torch.nn.functional.interpolate(
            base, size=(height, width), mode="bicubic", align_corners=False
        )[0]
        img += amp * up
    yy, xx = torch.meshgrid(
        torch.linspace(0, 1, height, dtype=torch.float64),
        torch.linspace(0, 1, width, dtype=torch.float64),
        indexing="ij",
    )
    col = torch.rand(3, 2, generator=g, dtype=torch.float64)
    img += 0.35 * (col[:, 0, None, None] * yy + col[:, 1, None, None] * (1 - xx))
    soft = 1.5 / max(height, width)
    for _ in range(int(n_shapes)):
        cx, cy, r = torch.rand(3, generator=g, dtype=torch.float64).tolist()
        r = 0.03 + 0.15 * r
        colour = torch.rand(3, generator=g, dtype=torch.float64)
        if torch.rand(1, generator=g).item() < 0.6:
            d = torch.sqrt((xx - cx) ** 2 + (yy - cy) ** 2) - r
        else:
            ang = math.pi * torch.rand(1, generator=g).item()
            u = (xx - cx) * math.cos(ang) + (yy - cy) * math.sin(ang)
            v = -(xx - cx) * math.sin(ang) + (yy - cy) * math.cos(ang)
            d = torch.maximum(u.abs() - r, v.abs() - 0.25 * r)
        alpha = torch.sigmoid(-d / soft)[None] * 0.85
        img = img * (1 - alpha) + colour[:, None, None] * alpha
    img = img - img.amin(dim=(1, 2), keepdim=True)
    img = img / img.amax(dim=(1, 2), keepdim=True).clamp_min(1e-9)
    img = 0.05 + 0.9 * img
    return img.permute(1, 2, 0).contiguous().to(dtype=dtype, device=device)


__all__ = ["mse", "psnr", "rmse", "natural_background"]
