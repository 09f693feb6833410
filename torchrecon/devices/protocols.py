"""The four device protocols a rig is made of, typed structurally (``typing.Protocol``).

- :class:`Camera`: capture one image or a burst (float32 ``(H, W, 3)`` linear in [0, 1]),
  exposure/gain where the backend can, its calibration if known;
- :class:`Display`: show a monitor image full-screen and return once it is on the screen;
- :class:`Turntable`: rotate the object to an angle (radians) and report the angle;
- :class:`ToFSensor`: one time-of-flight frame (amplitude, depth, points, intrinsics).

This module imports nothing from torchrecon, so every layer may type against it: the capture
layer's ``acquire`` takes these protocols, the backends in :mod:`torchrecon.devices` implement
them, and a user's own device needs no torchrecon base class (any object with these methods
passes ``isinstance(obj, Camera)``).
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import torch


@runtime_checkable
class Camera(Protocol):
    """A camera. ``capture`` returns float32 ``(H, W, 3)`` linear RGB in [0, 1]."""

    name: str

    def capture(self, frame: Any | None = None, timeout_s: float | None = None) -> torch.Tensor:
        """One image ``(H, W, 3)``. ``frame`` is the :class:`~torchrecon.capture.FrameRecord`
        being taken: synthetic and replay backends use it (noise seed, which recorded frame),
        real cameras ignore it."""
        ...

    def capture_burst(
        self, n: int, frame: Any | None = None, timeout_s: float | None = None
    ) -> torch.Tensor:
        """``n`` images ``(n, H, W, 3)``."""
        ...

    def set_exposure(self, seconds: float) -> None: ...

    def set_gain(self, gain: float) -> None: ...

    def calibration(self) -> Any | None:
        """A :class:`~torchrecon.capture.CameraCalib` if the backend knows one, else None."""
        ...

    def close(self) -> None: ...


@runtime_checkable
class Display(Protocol):
    """A monitor showing images full-screen.

    Optional (not part of the protocol, so a display with ``show`` only still passes):
    ``show_frame(plan, index, timeout_s) -> image``, frame ``index`` of a capture plan made from
    the plan (``DisplayBase`` has it; ``acquire`` uses it where present)."""

    name: str

    @property
    def shape(self) -> tuple[int, int] | None:
        """``(n_rows, n_cols)`` monitor pixels, None when the backend cannot know."""
        ...

    def show(self, image: torch.Tensor, timeout_s: float | None = None) -> None:
        """Show ``(n_rows, n_cols, 3)`` display values in [0, 1]; return once it is shown."""
        ...

    def move_to_position(self, position: int, timeout_s: float | None = None) -> bool:
        """Put the monitor at calibrated position ``position``; False if a person must do it."""
        ...

    def monitor_calib(self) -> Any | None:
        """A :class:`~torchrecon.capture.MonitorCalib` if known, else None."""
        ...

    def close(self) -> None: ...


@runtime_checkable
class Turntable(Protocol):
    """A turntable under the object; angles in radians."""

    name: str

    def rotate_to(self, angle: float, timeout_s: float | None = None) -> float:
        """Rotate to ``angle`` and return the angle reached (as reported by the device)."""
        ...

    def angle(self) -> float: ...

    def default_angles(self) -> list[float] | None:
        """The angles a capture visits by default (the simulated scene's), or None."""
        ...

    def axis(self) -> Any | None:
        """The :class:`~torchrecon.geometry.turntable.TurntableAxis` (world metres) if known."""
        ...

    def close(self) -> None: ...


@runtime_checkable
class ToFSensor(Protocol):
    """A time-of-flight camera returning :class:`~torchrecon.tof_frame.ToFFrame` objects."""

    name: str

    def capture(self, timeout_s: float | None = None) -> Any:
        """One ``ToFFrame`` (amplitude ``(H, W)``, depth ``(H, W)``, points ``(H, W, 3)``, K)."""
        ...

    def intrinsics(self) -> torch.Tensor | None:
        """``(3, 3)`` K if known."""
        ...

    def close(self) -> None: ...


__all__ = ["Camera", "Display", "Turntable", "ToFSensor"]
