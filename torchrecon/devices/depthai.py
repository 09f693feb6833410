"""Luxonis OAK cameras and the OAK ToF sensor through depthai v3: ``oak:`` and ``oak-tof:``.

The optional extra ``[oak]`` (``pip install 'torchrecon[oak]'``) installs depthai; it is
imported only when an ``oak`` URI is opened. On Linux the device needs the Movidius udev rule
(:data:`UDEV_RULE`), else it is found but cannot be opened.

- ``oak:[DEVICE_ID]?socket=CAM_A&width=1920&height=1080&exposure=0.01&iso=100&response=srgb``:
  a pipeline with a ``Camera`` node on the board socket and one RGB output queue; intrinsics
  come from the device's factory calibration (``readCalibration().getCameraIntrinsics``);
  exposure (seconds) and ISO are set through the camera's initial control.
- ``oak-tof:[DEVICE_ID]?socket=AUTO&fps=30``: a ``ToF`` node; its depth (millimetres) and
  amplitude outputs become a :class:`~torchrecon.tof_frame.ToFFrame` (metres, points from the
  intrinsics, NaN where the depth is 0).

Every queue read polls ``tryGet`` against a timeout; a device that is not there raises a one-line
:class:`~torchrecon.errors.DeviceError` naming the backend and the fix.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch

from torchrecon.devices.base import CameraBase, DeviceBase, DeviceContext, DeviceURI, as_float_image
from torchrecon.errors import DeviceError

UDEV_RULE = (
    'echo \'SUBSYSTEM=="usb", ATTRS{idVendor}=="03e7", MODE="0666"\' | '
    "sudo tee /etc/udev/rules.d/80-movidius.rules && sudo udevadm control --reload-rules "
    "&& sudo udevadm trigger"
)
_NO_DEVICE_FIX = (
    "plug it into a USB3 port (or check the PoE link) and, on Linux, install the udev rule: "
    + UDEV_RULE
)


def import_depthai(backend: str = "oak") -> Any:
    """``import depthai`` (v3), or a one-line :class:`DeviceError` naming the extra."""
    try:
        import depthai as dai
    except ImportError:
        raise DeviceError(
            f"{backend}: the Luxonis OAK backend needs depthai v3, which is not installed; "
            "pip install 'torchrecon[oak]' (then install the udev rule, see docs/rig.md)"
        ) from None
    major = str(getattr(dai, "__version__", "0")).split(".")[0]
    if not major.isdigit() or int(major) < 3:
        raise DeviceError(
            f"{backend}: found depthai {getattr(dai, '__version__', '?')}, expected v3; "
            "pip install -U 'torchrecon[oak]'"
        )
    return dai


def _open_device(dai: Any, device_id: str, backend: str) -> Any:
    try:
        available = dai.Device.getAllAvailableDevices()
    except Exception as exc:  # the XLink layer failing is a missing device too
        raise DeviceError(f"{backend}: cannot list OAK devices ({exc}); {_NO_DEVICE_FIX}") from None
    if not available:
        raise DeviceError(f"{backend}: no OAK device found; {_NO_DEVICE_FIX}")
    try:
        if device_id:
            return dai.Device(dai.DeviceInfo(device_id))
        return dai.Device()
    except Exception as exc:
        raise DeviceError(
            f"{backend}: found an OAK device but could not open it ({str(exc).splitlines()[0]}); "
            f"{_NO_DEVICE_FIX}"
        ) from None


def _get(queue: Any, timeout_s: float, what: str) -> Any:
    end = time.monotonic() + timeout_s
    while True:
        msg = queue.tryGet()
        if msg is not None:
            return msg
        if time.monotonic() >= end:
            raise DeviceError(
                f"{what}: no frame within {timeout_s:g} s (device unplugged or USB bandwidth too low?)"
            )
        time.sleep(0.002)


def _socket(dai: Any, name: str, backend: str) -> Any:
    try:
        return getattr(dai.CameraBoardSocket, name.upper())
    except AttributeError:
        raise DeviceError(
            f"{backend}: unknown board socket {name!r} (CAM_A, CAM_B, CAM_C, AUTO)"
        ) from None


class OakCamera(CameraBase):
    """An OAK colour camera; ``capture`` returns linear ``(H, W, 3)`` float32."""

    def __init__(
        self,
        device_id: str = "",
        socket: str = "CAM_A",
        width: int = 1920,
        height: int = 1080,
        exposure: float | None = None,
        iso: int = 100,
        response: str = "srgb",
        timeout_s: float = 10.0,
        flush: int = 2,
    ):
        dai = import_depthai("oak")
        self.name = f"oak:{device_id}"
        self.timeout_s = float(timeout_s)
        self.response = response
        self.flush = max(0, int(flush))
        self.device = _open_device(dai, device_id, "oak")
        self.socket = _socket(dai, socket, "oak")
        self.size = (int(width), int(height))
        self.pipeline = dai.Pipeline(self.device)
        cam = self.pipeline.create(dai.node.Camera).build(self.socket)
        if exposure is not None:
            cam.initialControl.setManualExposure(int(round(exposure * 1e6)), int(iso))
        out = cam.requestOutput(self.size, type=dai.ImgFrame.Type.RGB888i)
        self.queue = out.createOutputQueue(maxSize=2, blocking=False)
        self.pipeline.start()
        self._calib = None

    def capture(self, frame=None, timeout_s: float | None = None) -> torch.Tensor:
        t = self.timeout_s if timeout_s is None else float(timeout_s)
        for _ in range(self.flush):
            _get(self.queue, t, f"camera {self.name}")
        msg = _get(self.queue, t, f"camera {self.name}")
        img = as_float_image(np.ascontiguousarray(msg.getFrame()), self.name)
        if self.response == "srgb":
            from torchrecon.devices.opencv import srgb_to_linear

            img = srgb_to_linear(img)
        return img

    def calibration(self):
        if self._calib is None:
            from torchrecon.capture.format import CameraCalib

            calib = self.device.readCalibration()
            K = torch.tensor(
                calib.getCameraIntrinsics(self.socket, self.size[0], self.size[1]),
                dtype=torch.float64,
            )
            dist = [float(x) for x in calib.getDistortionCoefficients(self.socket)][:8]
            self._calib = CameraCalib(
                "cam0", K, torch.eye(4, dtype=torch.float64), self.size[0], self.size[1], dist
            )
        return self._calib

    def close(self) -> None:
        for obj in ("pipeline", "device"):
            h = getattr(self, obj, None)
            if h is not None:
                try:
                    (h.stop if obj == "pipeline" else h.close)()
                except Exception:
                    pass
                setattr(self, obj, None)


class OakToF(DeviceBase):
    """The OAK ToF sensor; ``capture`` returns a ToFFrame (metres, NaN where invalid)."""

    def __init__(
        self, device_id: str = "", socket: str = "AUTO", fps: float = 30.0, timeout_s: float = 10.0
    ):
        dai = import_depthai("oak-tof")
        self.name = f"oak-tof:{device_id}"
        self.timeout_s = float(timeout_s)
        self.device = _open_device(dai, device_id, "oak-tof")
        self.pipeline = dai.Pipeline(self.device)
        self.socket = _socket(dai, socket, "oak-tof")
        tof = self.pipeline.create(dai.node.ToF).build(boardSocket=self.socket, fps=float(fps))
        self.q_depth = tof.depth.createOutputQueue(maxSize=1, blocking=False)
        self.q_amp = tof.amplitude.createOutputQueue(maxSize=1, blocking=False)
        self.pipeline.start()
        self._K: torch.Tensor | None = None

    def capture(self, timeout_s: float | None = None):

        t = self.timeout_s if timeout_s is None else float(timeout_s)
        depth_mm = np.asarray(
            _get(self.q_depth, t, f"tof {self.name}").getFrame(), dtype=np.float32
        )
        amp = np.asarray(_get(self.q_amp, t, f"tof {self.name}").getFrame(), dtype=np.float32)
        h, w = depth_mm.shape[:2]
        K = self.intrinsics(w, h)
        return tof_frame_from_depth(
            torch.from_numpy(depth_mm / 1000.0), torch.from_numpy(amp), K, {"sensor": self.name}
        )

    def intrinsics(
        self, width: int | None = None, height: int | None = None
    ) -> torch.Tensor | None:
        if self._K is None and width is not None:
            calib = self.device.readCalibration()
            self._K = torch.tensor(
                calib.getCameraIntrinsics(self.socket, width, height), dtype=torch.float64
            )
        return self._K

    def close(self) -> None:
        OakCamera.close(self)  # same pipeline/device handles


def tof_frame_from_depth(
    depth_m: torch.Tensor, amplitude: torch.Tensor, K: torch.Tensor, meta: dict
):
    """A ToFFrame from a depth map ``(H, W)`` metres (0 = invalid), amplitude ``(H, W)``, K ``(3, 3)``."""
    from torchrecon.tof_frame import ToFFrame

    H, W = depth_m.shape
    K = K.to(torch.float32)
    v, u = torch.meshgrid(
        torch.arange(H, dtype=torch.float32), torch.arange(W, dtype=torch.float32), indexing="ij"
    )
    d = torch.where(
        depth_m > 0,
        depth_m.to(torch.float32),
        torch.full_like(depth_m, float("nan"), dtype=torch.float32),
    )
    x = (u - K[0, 2]) / K[0, 0] * d
    y = (v - K[1, 2]) / K[1, 1] * d
    points = torch.stack([x, y, d], dim=-1)
    amp = torch.nan_to_num(amplitude.to(torch.float32), nan=0.0)
    return ToFFrame(amp, d, points, K, dict(meta))


def open_camera(uri: DeviceURI, context: DeviceContext) -> OakCamera:
    uri.check_options(
        ("socket", "width", "height", "exposure", "iso", "response", "timeout", "flush")
    )
    return OakCamera(
        uri.target.strip(),
        socket=uri.get("socket", "CAM_A"),
        width=uri.get("width", 1920, int),
        height=uri.get("height", 1080, int),
        exposure=uri.get("exposure", None, float),
        iso=uri.get("iso", 100, int),
        response=uri.get("response", "srgb"),
        timeout_s=uri.get("timeout", context.timeout_s, float),
        flush=uri.get("flush", 2, int),
    )


def open_tof(uri: DeviceURI, context: DeviceContext) -> OakToF:
    uri.check_options(("socket", "fps", "timeout"))
    return OakToF(
        uri.target.strip(),
        socket=uri.get("socket", "AUTO"),
        fps=uri.get("fps", 30.0, float),
        timeout_s=uri.get("timeout", context.timeout_s, float),
    )


__all__ = [
    "UDEV_RULE",
    "import_depthai",
    "OakCamera",
    "OakToF",
    "tof_frame_from_depth",
    "open_camera",
    "open_tof",
]
