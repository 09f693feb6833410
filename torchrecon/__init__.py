"""torchrecon: capture and reconstruction of transparent objects as batched PyTorch operations."""

from torchrecon.errors import (
    CalibrationError,
    DeviceError,
    FormatError,
    ShapeError,
    TorchreconError,
)
from torchrecon.shape_check import check_shape

__version__ = "0.1.0"

__all__ = [
    "CalibrationError",
    "DeviceError",
    "FormatError",
    "ShapeError",
    "TorchreconError",
    "check_shape",
    "__version__",
]
