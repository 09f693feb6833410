"""OpenCV ``VideoCapture`` cameras: ``opencv:0``, ``opencv:/dev/video2``, ``opencv:rtsp://...``.

Options: ``width``, ``height`` (requested size), ``exposure`` (seconds; the value handed to the
driver is ``CAP_PROP_EXPOSURE``, whose unit depends on the driver: see docs/rig.md), ``gain``,
``fps``, ``response=srgb|linear`` (how the camera encodes light: webcams output sRGB, machine
vision cameras with gamma off are linear; frames are returned linear), ``flush=N`` (frames
discarded before each capture, so the image shows the monitor as it is now, default 2),
``open_timeout``, ``timeout`` (seconds).

Every read runs in a worker thread and is abandoned after its timeout: a camera that stops
delivering frames raises :class:`~torchrecon.errors.DeviceError`, it never hangs the capture.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np
import torch

from torchrecon.devices.base import CameraBase, DeviceContext, DeviceURI, as_float_image
from torchrecon.errors import DeviceError


def srgb_to_linear(x: torch.Tensor) -> torch.Tensor:
    """The sRGB decoding curve on ``(..., C)`` values in [0, 1] (IEC 61966-2-1)."""
    return torch.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def _call_with_timeout(fn, timeout_s: float, what: str, fix: str) -> Any:
    result: dict[str, Any] = {}

    def run() -> None:
        try:
            result["value"] = fn()
        except BaseException as exc:  # re-raised in the caller's thread
            result["error"] = exc

    worker = threading.Thread(target=run, daemon=True)
    worker.start()
    worker.join(timeout_s)
    if worker.is_alive():
        raise DeviceError(f"{what}: no answer within {timeout_s:g} s; {fix}")
    if "error" in result:
        raise result["error"]
    return result.get("value")


_FIX = (
    "check the cable, that the camera shows in 'ls /dev/video*', that no other program uses it, "
    "and that your user is in the 'video' group"
)


class OpenCVCamera(CameraBase):
    """A ``cv2.VideoCapture``; ``capture`` returns linear ``(H, W, 3)`` float32 in [0, 1]."""

    def __init__(
        self,
        source: int | str,
        width: int | None = None,
        height: int | None = None,
        exposure: float | None = None,
        gain: float | None = None,
        fps: float | None = None,
        response: str = "srgb",
        flush: int = 2,
        open_timeout_s: float = 10.0,
        timeout_s: float = 5.0,
        capture_factory=None,
    ):
        import cv2

        if response not in ("srgb", "linear"):
            raise DeviceError(f"opencv:{source}: expected response=srgb|linear, found {response!r}")
        self.name = f"opencv:{source}"
        self.response = response
        self.flush = max(0, int(flush))
        self.timeout_s = float(timeout_s)
        self._cv2 = cv2
        factory = capture_factory or cv2.VideoCapture
        self.cap = _call_with_timeout(
            lambda: factory(source), open_timeout_s, f"camera {self.name}", _FIX
        )
        if self.cap is None or not self.cap.isOpened():
            raise DeviceError(f"camera {self.name}: could not open it; {_FIX}")
        try:
            self.cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
        except Exception:  # not every backend has a buffer-size knob
            pass
        if width:
            self.cap.set(cv2.CAP_PROP_FRAME_WIDTH, int(width))
        if height:
            self.cap.set(cv2.CAP_PROP_FRAME_HEIGHT, int(height))
        if fps:
            self.cap.set(cv2.CAP_PROP_FPS, float(fps))
        if exposure is not None:
            self.set_exposure(exposure)
        if gain is not None:
            self.set_gain(gain)

    def _read(self, timeout_s: float) -> np.ndarray:
        def grab():
            for _ in range(self.flush):
                self.cap.grab()
            return self.cap.read()

        ok_frame = _call_with_timeout(grab, timeout_s, f"camera {self.name}", _FIX)
        ok, frame = ok_frame if ok_frame is not None else (False, None)
        if not ok or frame is None:
            raise DeviceError(f"camera {self.name}: no frame delivered (disconnected?); {_FIX}")
        return frame

    def capture(self, frame=None, timeout_s: float | None = None) -> torch.Tensor:
        """One linear ``(H, W, 3)`` image (BGR from OpenCV turned RGB, then decoded)."""
        raw = self._read(self.timeout_s if timeout_s is None else float(timeout_s))
        if raw.ndim == 3 and raw.shape[-1] >= 3:
            raw = raw[..., 2::-1]
        img = as_float_image(np.ascontiguousarray(raw), self.name)
        return srgb_to_linear(img) if self.response == "srgb" else img

    def set_exposure(self, seconds: float) -> None:
        cv2 = self._cv2
        self.cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, 1)  # V4L2: 1 = manual
        if not self.cap.set(cv2.CAP_PROP_EXPOSURE, float(seconds)):
            raise DeviceError(f"camera {self.name}: the driver refused exposure {seconds}")

    def set_gain(self, gain: float) -> None:
        if not self.cap.set(self._cv2.CAP_PROP_GAIN, float(gain)):
            raise DeviceError(f"camera {self.name}: the driver refused gain {gain}")

    def close(self) -> None:
        if getattr(self, "cap", None) is not None:
            self.cap.release()
            self.cap = None


def open_camera(uri: DeviceURI, context: DeviceContext) -> OpenCVCamera:
    uri.check_options(
        (
            "width",
            "height",
            "exposure",
            "gain",
            "fps",
            "response",
            "flush",
            "open_timeout",
            "timeout",
        )
    )
    target = uri.target.strip()
    if not target:
        raise DeviceError(f"camera {uri.text!r}: expected opencv:INDEX, a device path or a URL")
    source: int | str = int(target) if target.isdigit() else target
    return OpenCVCamera(
        source,
        width=uri.get("width", None, int),
        height=uri.get("height", None, int),
        exposure=uri.get("exposure", None, float),
        gain=uri.get("gain", None, float),
        fps=uri.get("fps", None, float),
        response=uri.get("response", "srgb"),
        flush=uri.get("flush", 2, int),
        open_timeout_s=uri.get("open_timeout", context.timeout_s, float),
        timeout_s=uri.get("timeout", context.timeout_s, float),
    )


__all__ = ["OpenCVCamera", "srgb_to_linear", "open_camera"]
