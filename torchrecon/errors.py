"""The torchrecon exception family.

Every error a user can cause is one of these, with a message that says what was expected,
what was found and where (file, frame, field). The CLI prints them as one line and exits
non-zero.
"""

from __future__ import annotations


class TorchreconError(Exception):
    """Base class of every error torchrecon raises on purpose."""


class ShapeError(TorchreconError, ValueError):
    """A tensor has the wrong shape, dtype or device for the function it was given to."""


class FormatError(TorchreconError, ValueError):
    """A file on disk (capture, matte, scene, config) does not follow its documented format."""


class CalibrationError(TorchreconError, ValueError):
    """Calibration data is missing, inconsistent or physically impossible."""


class DeviceError(TorchreconError, RuntimeError):
    """A camera, display, turntable or sensor is absent, failed or timed out."""


__all__ = ["TorchreconError", "ShapeError", "FormatError", "CalibrationError", "DeviceError"]


class OutputExistsError(TorchreconError, FileExistsError):
    """A command's output is already on disk and ``--overwrite`` was not given."""
