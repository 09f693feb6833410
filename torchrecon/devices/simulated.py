"""The virtual lab as devices: ``sim:SCENE.yaml`` cameras, display and turntable.

All ``sim:`` devices opened with the same scene file in one :class:`DeviceContext` share one
:class:`SimLab`: the display sets the monitor image and position, the turntable sets the angle,
and a camera renders the scene's view as it stands, exactly as ``torchrecon simulate`` does
(the same noise-free render, then Gaussian noise drawn from
:func:`torchrecon.capture.simulate.frame_generator` ``(seed, frame index, burst exposure)``, then clipped to
[0, 1]). So ``torchrecon acquire`` on sim devices writes the same frames as ``simulate``.

URI options:

- camera: ``sim:SCENE.yaml?camera=0&seed=0&noise=0.005`` (camera index in the scene, noise
  seed, noise sigma as a fraction of white; default the scene's);
- display: ``sim:SCENE.yaml`` (its monitor; positions are moved by the lab itself);
- turntable: ``sim:SCENE.yaml`` (the scene's turntable angles are the default angles).
"""

from __future__ import annotations

from collections import OrderedDict
from pathlib import Path
from typing import Any

import torch

from torchrecon.capture.format import CameraCalib, FrameRecord, MonitorCalib, rig_calibration
from torchrecon.capture.simulate import frame_generator
from torchrecon.devices.base import (
    CameraBase,
    DeviceBase,
    DeviceContext,
    DeviceURI,
    DisplayBase,
    TurntableBase,
)
from torchrecon.errors import DeviceError
from torchrecon.geometry.turntable import TurntableAxis
from torchrecon.shape_check import check_shape


class SimLab:
    """One virtual-lab scene and its current state (monitor image/position, turntable angle).

    Traces are cached per ``(camera, monitor_position, angle)`` (the last ``cache`` of them).
    """

    def __init__(self, scene: Any, cache: int = 4):
        self.scene = scene
        self.image: torch.Tensor | None = None  # (n_rows, n_cols, 3) display values
        self.monitor_position = 0
        self.angle = 0.0
        self._traces: OrderedDict[tuple[int, int, float], Any] = OrderedDict()
        self._cache = max(1, int(cache))

    @classmethod
    def from_path(cls, path: str | Path) -> SimLab:
        from torchrecon.sim.scenes import load_scene

        p = Path(path)
        if not p.is_file():
            raise DeviceError(
                f"sim:{path}: expected a scene YAML file, found none (e.g. sim:configs/scenes/sphere.yaml)"
            )
        return cls(load_scene(p))

    def trace(self, camera: int) -> Any:
        key = (int(camera), int(self.monitor_position), float(self.angle))
        if key not in self._traces:
            self._traces[key] = self.scene.trace(
                camera=key[0], monitor_position=key[1], turntable_angle=key[2]
            )
            while len(self._traces) > self._cache:
                self._traces.popitem(last=False)
        self._traces.move_to_end(key)
        return self._traces[key]


def _lab(uri: DeviceURI, context: DeviceContext) -> SimLab:
    if not uri.target:
        raise DeviceError(
            f"{uri.text!r}: expected sim:SCENE.yaml (e.g. sim:configs/scenes/sphere.yaml)"
        )
    key = f"sim:{Path(uri.target).resolve()}"
    return context.get_or_create(key, lambda: SimLab.from_path(uri.target))


class SimCamera(CameraBase):
    """Camera ``camera`` of a :class:`SimLab`; ``capture`` renders ``(H, W, 3)`` in [0, 1]."""

    def __init__(
        self, lab: SimLab, camera: int = 0, seed: int = 0, noise_sigma: float | None = None
    ):
        n = lab.scene.rig.cameras.batch_size
        if not 0 <= camera < n:
            raise DeviceError(f"sim camera: expected a camera index in 0..{n - 1}, found {camera}")
        self.lab = lab
        self.camera = int(camera)
        self.seed = int(seed)
        self.noise_sigma = float(lab.scene.noise_sigma if noise_sigma is None else noise_sigma)
        self.name = f"sim:{lab.scene.name}#cam{camera}"
        self._count = 0

    def _one(self, index: int, k: int) -> torch.Tensor:
        from torchrecon.capture.simulate import render_monitor_images

        if self.lab.image is None:
            raise DeviceError(f"camera {self.name}: nothing is shown on the simulated monitor yet")
        trace = self.lab.trace(self.camera)
        img = render_monitor_images(trace, self.lab.image[None].to(trace.weight.dtype), clip=False)[
            0
        ]
        if self.noise_sigma > 0:
            noise = torch.randn(
                img.shape, generator=frame_generator(self.seed, index, k), dtype=img.dtype
            )
            img = img + self.noise_sigma * noise
        return img.clamp(0.0, 1.0).to(torch.float32)

    def _index(self, frame: FrameRecord | None) -> int:
        if frame is not None:
            return int(frame.index)
        self._count += 1
        return self._count - 1

    def capture(
        self, frame: FrameRecord | None = None, timeout_s: float | None = None
    ) -> torch.Tensor:
        """``(H, W, 3)``: the frame ``frame.index`` gets the noise ``simulate`` gives it."""
        return self._one(self._index(frame), 0)

    def capture_burst(
        self, n: int, frame: FrameRecord | None = None, timeout_s: float | None = None
    ) -> torch.Tensor:
        """``(n, H, W, 3)``; image 0 is :meth:`capture`'s, the others have fresh noise."""
        if n < 1:
            raise DeviceError(f"camera {self.name}: expected a burst of at least 1, found {n}")
        idx = self._index(frame)
        return torch.stack([self._one(idx, k) for k in range(n)])

    def calibration(self) -> CameraCalib:
        return CameraCalib.from_camera(self.lab.scene.rig.cameras, self.camera, f"cam{self.camera}")

    def manifest_extra(self) -> dict:
        return {"scene": self.lab.scene.name, "seed": self.seed, "noise_sigma": self.noise_sigma}


class SimDisplay(DisplayBase):
    """The scene's monitor; ``show`` takes ``(n_rows, n_cols, 3)`` display values."""

    def __init__(self, lab: SimLab):
        self.lab = lab
        self.name = f"sim:{lab.scene.name}#monitor"

    @property
    def shape(self) -> tuple[int, int]:
        m = self.lab.scene.rig.monitor
        return int(m.n_rows), int(m.n_cols)

    def show(self, image: torch.Tensor, timeout_s: float | None = None) -> None:
        n_rows, n_cols = self.shape
        check_shape(image, f"{n_rows} {n_cols} 3", "monitor image")
        self.lab.image = image.detach().to("cpu", torch.float32).clamp(0.0, 1.0)

    def move_to_position(self, position: int, timeout_s: float | None = None) -> bool:
        n = len(self.lab.scene.rig.monitor_positions)
        if not 0 <= position < n:
            raise DeviceError(
                f"display {self.name}: expected a position in 0..{n - 1}, found {position}"
            )
        self.lab.monitor_position = int(position)
        return True

    def monitor_calib(self) -> MonitorCalib:
        return rig_calibration(self.lab.scene.rig)[1]


class SimTurntable(TurntableBase):
    """The scene's turntable (or a virtual one at angle 0 when the scene has none)."""

    def __init__(self, lab: SimLab):
        self.lab = lab
        self.name = f"sim:{lab.scene.name}#turntable"

    def rotate_to(self, angle: float, timeout_s: float | None = None) -> float:
        self.lab.angle = float(angle)
        return self.lab.angle

    def angle(self) -> float:
        return self.lab.angle

    def default_angles(self) -> list[float] | None:
        tt = self.lab.scene.rig.turntable
        return None if tt is None else [float(a) for a in tt.angles]

    def axis(self) -> TurntableAxis | None:
        tt = self.lab.scene.rig.turntable
        return None if tt is None else tt.axis


class SimToF(DeviceBase):
    """The ToF virtual lab (:mod:`torchrecon.sim.tof`): ``sim:TOF_SCENE.yaml?view=1``.

    ``view`` 1 or 2 is the robot's first or second pose of the scene's ``views`` section
    (:func:`torchrecon.sim.tof.robot_views`); frame ``k`` of a session gets the noise of
    ``Generator(seed * 1000 + k)``.
    """

    def __init__(
        self,
        path: str | Path,
        view: int = 1,
        seed: int = 0,
        supersample: int = 2,
        noise: bool = True,
    ):
        from torchrecon.sim.tof import load_tof_scene, robot_views

        p = Path(path)
        if not p.is_file():
            raise DeviceError(
                f"tof sim:{path}: expected a ToF scene YAML file, found none (e.g. configs/tof/example_scene.yaml)"
            )
        if view not in (1, 2):
            raise DeviceError(f"tof sim:{path}: expected view=1 or view=2, found {view}")
        self.scene, views = load_tof_scene(p)
        self.T_world_cam = robot_views(**views, dtype=torch.float64)[view - 1]
        self.view, self.seed, self.supersample, self.noise = (
            view,
            int(seed),
            int(supersample),
            bool(noise),
        )
        self.name = f"sim:{self.scene.name}#tof{view}"
        self._count = 0

    def capture(self, timeout_s: float | None = None):
        """One ToFFrame (amplitude ``(H, W)``, depth ``(H, W)``, points ``(H, W, 3)``, K)."""
        g = torch.Generator().manual_seed(self.seed * 1000 + self._count)
        self._count += 1
        frame, _ = self.scene.render(
            self.T_world_cam.to(torch.float32),
            generator=g,
            noise=self.noise,
            supersample=self.supersample,
        )
        frame.meta.update({"sensor": self.name, "view": self.view})
        return frame

    def intrinsics(self) -> torch.Tensor:
        return self.scene.sensor.K(torch.float64)

    def pose(self) -> torch.Tensor:
        """``T_world_cam (4, 4)`` of this view (what a robot's odometry would report)."""
        return self.T_world_cam.clone()


def open_camera(uri: DeviceURI, context: DeviceContext) -> SimCamera:
    uri.check_options(("camera", "seed", "noise"))
    return SimCamera(
        _lab(uri, context),
        camera=uri.get("camera", 0, int),
        seed=uri.get("seed", 0, int),
        noise_sigma=uri.get("noise", None, float),
    )


def open_display(uri: DeviceURI, context: DeviceContext) -> SimDisplay:
    uri.check_options(())
    return SimDisplay(_lab(uri, context))


def open_turntable(uri: DeviceURI, context: DeviceContext) -> SimTurntable:
    uri.check_options(())
    return SimTurntable(_lab(uri, context))


def open_tof(uri: DeviceURI, context: DeviceContext) -> SimToF:
    uri.check_options(("view", "seed", "supersample", "noise"))
    return SimToF(
        uri.target,
        view=uri.get("view", 1, int),
        seed=uri.get("seed", 0, int),
        supersample=uri.get("supersample", 2, int),
        noise=uri.get("noise", True, bool),
    )


__all__ = [
    "SimLab",
    "SimCamera",
    "SimDisplay",
    "SimTurntable",
    "SimToF",
    "open_tof",
    "open_camera",
    "open_display",
    "open_turntable",
]
