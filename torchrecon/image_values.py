"""Stored image values as linear floats: the one rule every stage reads frames by.

uint8 and uint16 frames hold stored values, read as ``value / 255`` and ``value / 65535`` in
float32; float frames are linear values already and pass unchanged (their dtype kept). The numpy
form serves the file readers, the torch form the stages that keep integer frames on the device
(the matting stage's chunks, the tracer's monitor images) and convert them only when used.
"""

from __future__ import annotations

import numpy as np
import torch

from torchrecon.errors import ShapeError

#: The largest stored value of each integer dtype a frame may have: ``linear = value / max``.
STORED_MAX: dict[torch.dtype, float] = {torch.uint8: 255.0, torch.uint16: 65535.0}


def to_unit_float(arr: np.ndarray) -> np.ndarray:
    """An image array as float32 in [0, 1]: uint8 / 255, uint16 / 65535, floats as they are
    (cast to float32; same shape)."""
    if arr.dtype == np.uint8:
        return arr.astype(np.float32) / 255.0
    if arr.dtype == np.uint16:
        return arr.astype(np.float32) / 65535.0
    return arr.astype(np.float32)


def to_unit_float_tensor(x: torch.Tensor, what: str = "image values") -> torch.Tensor:
    """A tensor of any shape as linear float values: float tensors unchanged (dtype and
    device kept), uint8 / uint16 divided by 255 / 65535 in float32 (the same float32 numbers
    :func:`to_unit_float` gives); any other dtype is a one-line :class:`ShapeError` naming
    ``what``."""
    if x.is_floating_point():
        return x
    top = STORED_MAX.get(x.dtype)
    if top is None:
        raise ShapeError(f"{what}: expected float, uint8 or uint16, found {x.dtype}")
    return x.to(torch.float32) / top
