"""The monitor's response ``measured = black + brightness * value ** gamma`` from photos of a grey ramp."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from torchrecon.errors import CalibrationError


@dataclass
class GammaFit:
    """``measured = black + brightness * value ** gamma`` (linear camera units)."""

    gamma: float
    brightness: float
    black: float
    rms: float


def fit_gamma(values: torch.Tensor, measured: torch.Tensor) -> GammaFit:
    """Fit the monitor response to a grey ramp.

    Args:
        values: ``(N,)`` display values shown, in [0, 1] (N >= 4, including some above 0.5).
        measured: ``(N,)`` mean linear camera value of the screen region per photo (or
            ``(N, H, W[, C])`` photos, averaged over everything).

    Returns:
        :class:`GammaFit` (least squares, ``scipy.optimize.least_squares``).
    """
    from scipy.optimize import least_squares

    v = torch.as_tensor(values, dtype=torch.float64).reshape(-1)
    m = torch.as_tensor(measured, dtype=torch.float64)
    if m.dim() > 1:
        m = m.reshape(m.shape[0], -1).mean(-1)
    if v.numel() != m.numel() or v.numel() < 4:
        raise CalibrationError(
            f"calibrate gamma: expected >= 4 grey levels with one measurement each, found {v.numel()} and {m.numel()}"
        )
    if not (bool(torch.isfinite(m).all()) and float(v.min()) >= 0 and float(v.max()) <= 1):
        raise CalibrationError("calibrate gamma: values must be in [0, 1] and measurements finite")
    if float(m.max()) >= 0.98:
        raise CalibrationError(
            f"calibrate gamma: the brightest grey is saturated ({float(m.max()):.3f}); shorten the exposure"
        )
    vn, mn = v.numpy(), m.numpy()
    span = float(mn.max() - mn.min())
    if span < 1e-3:
        raise CalibrationError(
            "calibrate gamma: the photos do not change with the grey level (monitor off?)"
        )

    def resid(p):
        g, b, k = p
        return k + b * np.power(np.clip(vn, 0, 1), g) - mn

    sol = least_squares(
        resid, x0=[2.2, span, float(mn.min())], bounds=([0.3, 0.0, -1.0], [5.0, 10.0, 1.0])
    )
    g, b, k = (float(x) for x in sol.x)
    return GammaFit(g, b, k, float(np.sqrt(np.mean(sol.fun**2))))
