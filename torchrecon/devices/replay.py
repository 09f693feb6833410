"""A capture folder played back as devices: ``replay:DIR``.

For tests and for re-solving: acquiring a plan with ``--camera replay:DIR --display replay:DIR``
returns, for each frame of the plan, the recorded photograph with the same file name (or, when
the plan names files differently, the same frame index). The display accepts any image of the
recorded monitor's size; with ``replay:DIR?check=1`` it also insists that the shown image is the
recorded ``monitor_image`` of a frame (for a capture of a plan without monitor image files: the
image the plan defines for one of its frames), which catches a plan that does not match the
recording. ToF sensors: ``replay:DIR`` plays the ``*.npz`` ToF frames of a folder in name
order (``?loop=1`` to start over at the end).

Camera options: ``camera=K`` (which recorded camera's calibration to report, default 0).
"""

from __future__ import annotations

from pathlib import Path

import torch

from torchrecon.capture.format import Capture, FrameRecord
from torchrecon.devices.base import (
    CameraBase,
    DeviceBase,
    DeviceContext,
    DeviceURI,
    DisplayBase,
    TurntableBase,
)
from torchrecon.errors import DeviceError, FormatError
from torchrecon.geometry.turntable import TurntableAxis
from torchrecon.shape_check import check_shape


def _capture(uri: DeviceURI, context: DeviceContext) -> Capture:
    root = Path(uri.target)
    if not (root / "capture.json").is_file():
        raise DeviceError(
            f"{uri.text!r}: expected a capture folder with capture.json at {root}, found none"
        )
    return context.get_or_create(f"replay:{root.resolve()}", lambda: Capture.open(root))


class ReplayCamera(CameraBase):
    """Plays back the frames of a recorded capture, ``(H, W, 3)`` float32."""

    def __init__(self, capture: Capture, camera: int = 0):
        self.cap = capture
        n = len(capture.manifest.cameras)
        if not 0 <= camera < n:
            raise DeviceError(
                f"replay {capture.root}: expected camera in 0..{n - 1}, found {camera}"
            )
        self.camera = camera
        self.name = f"replay:{capture.root}"
        self._by_file = {f.file: i for i, f in enumerate(capture.manifest.frames)}
        self._by_index = {f.index: i for i, f in enumerate(capture.manifest.frames)}
        self._next = 0

    def _position(self, frame: FrameRecord | None) -> int:
        if frame is None:
            if self._next >= len(self.cap):
                raise DeviceError(
                    f"camera {self.name}: all {len(self.cap)} recorded frames were played"
                )
            self._next += 1
            return self._next - 1
        if frame.file in self._by_file:
            return self._by_file[frame.file]
        if frame.index in self._by_index:
            return self._by_index[frame.index]
        raise DeviceError(
            f"camera {self.name}: the recording has no frame {frame.index} ({frame.file}); "
            "is it a capture of the same plan?"
        )

    def capture(
        self, frame: FrameRecord | None = None, timeout_s: float | None = None
    ) -> torch.Tensor:
        try:
            return self.cap.frame(self._position(frame))
        except FormatError as exc:
            raise DeviceError(f"camera {self.name}: {exc}") from None

    def capture_burst(
        self, n: int, frame: FrameRecord | None = None, timeout_s: float | None = None
    ):
        """``(n, H, W, 3)``: the recorded frame repeated (a recording has one image per frame)."""
        if n < 1:
            raise DeviceError(f"camera {self.name}: expected a burst of at least 1, found {n}")
        img = self.capture(frame, timeout_s)
        return img[None].expand(n, *img.shape).clone()

    def calibration(self):
        return self.cap.manifest.cameras[self.camera]

    def manifest_extra(self) -> dict:
        return dict(self.cap.manifest.extra)


class ReplayDisplay(DisplayBase):
    """Accepts the monitor images; ``check=1`` compares them with the recorded ones."""

    def __init__(self, capture: Capture, check: bool = False):
        self.cap = capture
        self.check = check
        self.name = f"replay:{capture.root}#monitor"
        self.last: torch.Tensor | None = None
        self.shown: list[torch.Tensor] = []
        self._plan = None  # the capture's PlanImages, made on the first check that needs it
        self._plan_next = 0

    @property
    def shape(self) -> tuple[int, int] | None:
        m = self.cap.manifest.monitor
        return None if m is None else (m.n_rows, m.n_cols)

    def show(self, image: torch.Tensor, timeout_s: float | None = None) -> None:
        shape = self.shape
        spec = "H W 3" if shape is None else f"{shape[0]} {shape[1]} 3"
        check_shape(image, spec, "monitor image")
        self.last = image.detach().to("cpu", torch.float32)
        if self.check and not self._is_recorded(self.last):
            raise DeviceError(
                f"display {self.name}: the shown image is none of the recorded monitor images"
            )

    def _is_recorded(self, image: torch.Tensor) -> bool:
        """Whether ``image`` is a recorded ``monitor_image`` file or, for a capture of a plan
        without them, the image the plan defines for one of its frames (the frame after the
        last match is tried first, so a capture in order costs one image per show)."""
        from torchrecon.fileio import read_image

        man = self.cap.manifest
        for rel in sorted({f.monitor_image for f in man.frames if f.monitor_image is not None}):
            ref = read_image(self.cap.root / rel, channels=3)
            if ref.shape == image.shape and float((ref - image).abs().max()) <= 1.0 / 255:
                return True
        if self._plan is None and man.patterns is not None:
            from torchrecon.capture.monitor_images import PLAN_SCHEME, PlanImages

            if man.patterns.get("scheme") == PLAN_SCHEME:
                self._plan = PlanImages.from_manifest(man, f"{self.cap.root}/capture.json")
        plan = self._plan
        if plan is None or plan.shape != tuple(image.shape[:2]):
            return False
        n = len(plan)
        order = [(self._plan_next + k) % n for k in range(n)]
        order = [i for i in order if plan.renders(i) and man.frames[i].monitor_image is None]
        for start in range(0, len(order), 8):
            chunk = order[start : start + 8]
            refs = plan.images(chunk)
            hit = ((refs - image).abs().flatten(1).amax(1) <= 1.0 / 255).nonzero()
            if hit.numel():
                self._plan_next = chunk[int(hit[0, 0])] + 1
                return True
        return False

    def move_to_position(self, position: int, timeout_s: float | None = None) -> bool:
        return True

    def monitor_calib(self):
        return self.cap.manifest.monitor


class ReplayTurntable(TurntableBase):
    """Reports the angle it was asked for; default angles are the recorded ones."""

    def __init__(self, capture: Capture):
        self.cap = capture
        self.name = f"replay:{capture.root}#turntable"

    def rotate_to(self, angle: float, timeout_s: float | None = None) -> float:
        self._angle = float(angle)
        return self._angle

    def default_angles(self) -> list[float] | None:
        seen: list[float] = []
        for f in self.cap.manifest.frames:
            if f.turntable_angle not in seen:
                seen.append(f.turntable_angle)
        return seen

    def axis(self) -> TurntableAxis | None:
        return self.cap.manifest.turntable


class ReplayToF(DeviceBase):
    """Plays the ToF frames (``*.npz``, :class:`~torchrecon.tof_frame.ToFFrame`) of a folder."""

    def __init__(self, root: Path, loop: bool = False):
        self.root = Path(root)
        self.files = sorted(self.root.glob("*.npz"))
        if not self.files:
            raise DeviceError(
                f"tof replay:{root}: expected ToF frames (*.npz) in the folder, found none"
            )
        self.loop = loop
        self.name = f"replay:{root}"
        self._next = 0
        self._K = None

    def capture(self, timeout_s: float | None = None):
        from torchrecon.tof_frame import ToFFrame

        if self._next >= len(self.files):
            if not self.loop:
                raise DeviceError(
                    f"tof {self.name}: all {len(self.files)} frames were played (add ?loop=1)"
                )
            self._next = 0
        frame = ToFFrame.load(self.files[self._next])
        self._next += 1
        self._K = frame.K
        return frame

    def intrinsics(self) -> torch.Tensor | None:
        if self._K is None:
            from torchrecon.tof_frame import ToFFrame

            self._K = ToFFrame.load(self.files[0]).K
        return self._K


def open_camera(uri: DeviceURI, context: DeviceContext) -> ReplayCamera:
    uri.check_options(("camera",))
    return ReplayCamera(_capture(uri, context), camera=uri.get("camera", 0, int))


def open_display(uri: DeviceURI, context: DeviceContext) -> ReplayDisplay:
    uri.check_options(("check",))
    return ReplayDisplay(_capture(uri, context), check=uri.get("check", False, bool))


def open_turntable(uri: DeviceURI, context: DeviceContext) -> ReplayTurntable:
    uri.check_options(())
    return ReplayTurntable(_capture(uri, context))


def open_tof(uri: DeviceURI, context: DeviceContext) -> ReplayToF:
    uri.check_options(("loop",))
    root = Path(uri.target)
    if not root.is_dir():
        raise DeviceError(
            f"tof {uri.text!r}: expected a folder of ToF frames at {root}, found none"
        )
    return ReplayToF(root, loop=uri.get("loop", False, bool))


__all__ = [
    "ReplayCamera",
    "ReplayDisplay",
    "ReplayTurntable",
    "ReplayToF",
    "open_camera",
    "open_display",
    "open_turntable",
    "open_tof",
]
