"""Pictures of a run as ``uint8`` RGB arrays: colour maps, the screen-point flow field, strips.

Every function takes tensors or arrays (any device, any float dtype) and returns a NumPy
``(H, W, 3)`` ``uint8`` image; nothing loops over pixels.
"""

from __future__ import annotations

import numpy as np
import torch

from torchrecon.errors import ShapeError

BAD = np.array([40, 40, 40], dtype=np.uint8)  # colour of invalid pixels


def _np(x: torch.Tensor | np.ndarray) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().numpy()
    return np.asarray(x)


def to_rgb8(image: torch.Tensor | np.ndarray) -> np.ndarray:
    """``(H, W)``, ``(H, W, 1)`` or ``(H, W, 3)`` floats in [0, 1] (or ``uint8``) -> ``(H, W, 3)``
    ``uint8``."""
    a = _np(image)
    if a.ndim == 2:
        a = a[..., None]
    if a.ndim != 3 or a.shape[-1] not in (1, 3, 4):
        raise ShapeError(f"report image: expected (H, W), (H, W, 1|3|4), found {tuple(a.shape)}")
    a = a[..., :3]
    if a.shape[-1] == 1:
        a = np.repeat(a, 3, -1)
    if a.dtype != np.uint8:
        a = (np.clip(np.nan_to_num(a.astype(np.float64)), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    return np.ascontiguousarray(a)


def colormap(
    values: torch.Tensor | np.ndarray,
    valid: torch.Tensor | np.ndarray | None = None,
    vmin: float | None = None,
    vmax: float | None = None,
    cmap: str = "magma",
) -> tuple[np.ndarray, float, float]:
    """``(H, W)`` values -> ``(H, W, 3)`` ``uint8`` through a matplotlib colour map.

    The range defaults to the 1st-99th percentile of the valid values; invalid (and non-finite)
    pixels are dark grey. Returns the image and the range used.
    """
    from matplotlib import colormaps

    v = _np(values).astype(np.float64)
    if v.ndim != 2:
        raise ShapeError(f"report colormap: expected (H, W) values, found {tuple(v.shape)}")
    ok = np.isfinite(v) if valid is None else (_np(valid).astype(bool) & np.isfinite(v))
    if ok.any():
        lo = float(np.percentile(v[ok], 1)) if vmin is None else vmin
        hi = float(np.percentile(v[ok], 99)) if vmax is None else vmax
    else:
        lo, hi = 0.0, 1.0
    if hi <= lo:
        hi = lo + 1e-12
    t = np.clip((np.nan_to_num(v) - lo) / (hi - lo), 0.0, 1.0)
    rgb = (colormaps[cmap](t)[..., :3] * 255.0 + 0.5).astype(np.uint8)
    rgb[~ok] = BAD
    return rgb, lo, hi


def flow_field(
    screen_points: torch.Tensor | np.ndarray,
    valid: torch.Tensor | np.ndarray,
    direct: torch.Tensor | np.ndarray | None = None,
    max_px: float | None = None,
) -> tuple[np.ndarray, float]:
    """The screen-point flow as a colour wheel image (hue: direction, saturation: length).

    Args:
        screen_points: ``(H, W, 2)`` monitor (col, row) each pixel sees (through the object).
        valid: ``(H, W)`` bool.
        direct: ``(H, W)`` bool pixels whose rays miss the object (the direct view of the
            monitor); the camera-to-monitor map is an affine fit over them (default: all valid
            pixels), and the flow is each screen point minus that map, i.e. what the object bends.
        max_px: flow length of full saturation (default: the 99th percentile).

    Returns:
        ``(H, W, 3)`` ``uint8`` and the ``max_px`` used.
    """
    import cv2

    s = _np(screen_points).astype(np.float64)
    ok = _np(valid).astype(bool) & np.isfinite(s).all(-1)
    if s.ndim != 3 or s.shape[-1] != 2 or ok.shape != s.shape[:2]:
        raise ShapeError(
            f"report flow: expected (H, W, 2) screen points and (H, W) valid, found "
            f"{tuple(s.shape)} and {tuple(ok.shape)}"
        )
    H, W = ok.shape
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float64)
    A = np.stack([xx, yy, np.ones_like(xx)], -1)
    fit = ok if direct is None else (ok & _np(direct).astype(bool))
    if fit.sum() < 3:
        fit = ok
    flow = np.zeros_like(s)
    if fit.sum() >= 3:
        coef, *_ = np.linalg.lstsq(A[fit], s[fit], rcond=None)
        flow = s - A @ coef
    mag = np.linalg.norm(flow, axis=-1)
    if max_px is None:
        max_px = float(np.percentile(mag[ok], 99)) if ok.any() else 1.0
    max_px = max(max_px, 1e-9)
    # OpenCV's hue runs 0-179 (2 degrees a step): round, then wrap 180 to 0
    hue = np.round((np.degrees(np.arctan2(flow[..., 1], flow[..., 0])) % 360.0) / 2.0) % 180.0
    hsv = np.stack([hue, np.clip(mag / max_px, 0, 1) * 255.0, np.full_like(mag, 255.0)], -1).astype(
        np.uint8
    )
    rgb = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    rgb[~ok] = BAD
    return rgb, max_px


def strip(images: list[np.ndarray], height: int = 96, gap: int = 2) -> np.ndarray:
    """Images side by side, each scaled to ``height`` rows: ``(height, sum W_i + gaps, 3)``."""
    import cv2

    if not images:
        raise ShapeError("report strip: expected at least one image, found none")
    tiles = []
    for im in images:
        im = to_rgb8(im)
        w = max(1, round(im.shape[1] * height / im.shape[0]))
        tiles.append(cv2.resize(im, (w, height), interpolation=cv2.INTER_AREA))
        tiles.append(np.full((height, gap, 3), 255, np.uint8))
    return np.concatenate(tiles[:-1], 1)


def upscale(image: np.ndarray, min_width: int = 240) -> np.ndarray:
    """Nearest-neighbour enlargement of a small image to at least ``min_width`` columns."""
    import cv2

    k = max(1, int(np.ceil(min_width / image.shape[1])))
    if k == 1:
        return image
    return cv2.resize(image, None, fx=k, fy=k, interpolation=cv2.INTER_NEAREST)
