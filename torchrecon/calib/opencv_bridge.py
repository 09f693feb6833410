"""The few conversions between torch tensors and OpenCV's arrays that every calibration needs."""

from __future__ import annotations

import numpy as np
import torch

from torchrecon.errors import CalibrationError


def opencv():
    import cv2

    return cv2


def gray_u8(image: torch.Tensor | np.ndarray, name: str = "image") -> np.ndarray:
    """``(H, W)`` / ``(H, W, C)`` float in [0, 1] or uint8 -> 8-bit grey for OpenCV detectors."""
    a = image.detach().cpu().numpy() if isinstance(image, torch.Tensor) else np.asarray(image)
    if a.ndim == 3:
        if a.shape[-1] == 1:
            a = a[..., 0]
        elif a.shape[-1] in (3, 4):
            a = (
                a[..., :3].mean(-1)
                if a.dtype != np.uint8
                else opencv().cvtColor(a[..., :3], opencv().COLOR_RGB2GRAY)
            )
        else:
            raise CalibrationError(f"{name}: expected (H, W) or (H, W, 3), found shape {a.shape}")
    if a.ndim != 2:
        raise CalibrationError(f"{name}: expected (H, W) or (H, W, 3), found shape {a.shape}")
    if a.dtype == np.uint8:
        return a
    if a.dtype == np.uint16:
        return (a / 257.0).round().astype(np.uint8)
    a = a.astype(np.float64)
    if not np.isfinite(a).all():
        a = np.nan_to_num(a, nan=0.0)
    return np.clip(np.rint(a * 255.0), 0, 255).astype(np.uint8)


def se3_from_opencv(R: np.ndarray, t: np.ndarray) -> torch.Tensor:
    """``(4, 4)`` float64 pose from an OpenCV rotation ``(3, 3)`` and translation ``(3,)``."""
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = torch.from_numpy(np.asarray(R, dtype=np.float64))
    T[:3, 3] = torch.from_numpy(np.asarray(t, dtype=np.float64).reshape(3))
    return T
