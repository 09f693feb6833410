"""Captures on disk: the capture.json manifest, frames, and simulated ground truth."""

from torchrecon.capture.format import (
    FORMAT_VERSION,
    CameraCalib,
    Capture,
    CaptureManifest,
    FrameRecord,
    MonitorCalib,
    ValidationReport,
    frame_suffix,
    write_frame,
)
from torchrecon.fileio import read_image, write_image

__all__ = [
    "FORMAT_VERSION",
    "CameraCalib",
    "Capture",
    "CaptureManifest",
    "FrameRecord",
    "MonitorCalib",
    "ValidationReport",
    "frame_suffix",
    "write_frame",
    "read_image",
    "write_image",
]
