"""The rig file: what calibration measured, in one JSON file every command with ``--rig`` reads.

Format ``torchrecon.rig`` version 1, JSON, written atomically. It holds the calibrated
``cameras`` (the :class:`~torchrecon.capture.format.CameraCalib` JSON of capture.json),
``monitor`` (:class:`~torchrecon.capture.format.MonitorCalib` JSON), ``turntable``
(``axis_point``, ``axis_dir`` world metres) and ``tof`` (``T_view1_view2``), plus ``reports``
(what each calibration measured). ``torchrecon acquire --rig RIG.json`` copies it into the
capture's ``capture.json``; :func:`apply_to_capture` writes it into an existing capture. The
calibration algorithms that fill it live in :mod:`torchrecon.calib`; the file is a capture-layer
format so that acquisition can read it without importing the calibration stage.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from torchrecon.capture.format import (
    MANIFEST_NAME,
    CameraCalib,
    CaptureManifest,
    MonitorCalib,
    rig_calibration,
)
from torchrecon.config import check_header, check_keys
from torchrecon.errors import CalibrationError, FormatError
from torchrecon.fileio import atomic_write_json, read_json
from torchrecon.geometry.turntable import TurntableAxis
from torchrecon.sim.scenes import load_rig

RIG_FORMAT = "torchrecon.rig"
RIG_VERSION = 1


@dataclass
class RigFile:
    """The calibrated rig on disk (see the module doc). Every field is optional."""

    cameras: list[CameraCalib] = field(default_factory=list)
    monitor: MonitorCalib | None = None
    turntable: TurntableAxis | None = None
    tof: dict | None = None  # {"T_view1_view2": 4x4}
    reports: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.turntable = TurntableAxis.coerce(self.turntable, "rig file turntable")

    def to_json(self) -> dict:
        return {
            "format": RIG_FORMAT,
            "version": RIG_VERSION,
            "cameras": [c.to_json() for c in self.cameras],
            "monitor": None if self.monitor is None else self.monitor.to_json(),
            "turntable": None if self.turntable is None else self.turntable.to_json(),
            "tof": self.tof,
            "reports": self.reports,
        }

    @classmethod
    def from_json(cls, d: Any, where: str) -> RigFile:
        check_header(d, RIG_FORMAT, RIG_VERSION, where, "rig file")
        check_keys(
            d, ("format", "version", "cameras", "monitor", "turntable", "tof", "reports"), where
        )
        cams = d.get("cameras") or []
        if not isinstance(cams, list):
            raise FormatError(f"{where}.cameras: expected a list, found {type(cams).__name__}")
        tt = TurntableAxis.coerce(d.get("turntable"), f"{where}.turntable")
        mon = d.get("monitor")
        return cls(
            cameras=[CameraCalib.from_json(c, f"{where}.cameras[{i}]") for i, c in enumerate(cams)],
            monitor=None if mon is None else MonitorCalib.from_json(mon, f"{where}.monitor"),
            turntable=tt,
            tof=d.get("tof"),
            reports=d.get("reports") or {},
        )

    @classmethod
    def load(cls, path: str | os.PathLike) -> RigFile:
        return cls.from_json(read_json(path, "rig file"), str(path))

    @classmethod
    def load_or_new(cls, path: str | os.PathLike) -> RigFile:
        return cls.load(path) if Path(path).is_file() else cls()

    def save(self, path: str | os.PathLike) -> Path:
        atomic_write_json(path, self.to_json())
        return Path(path)


def apply_to_capture(capture_dir: str | os.PathLike, rig: RigFile) -> Path:
    """Write the rig's cameras/monitor/turntable into an existing ``capture.json`` (atomically).

    Camera image sizes must agree with the capture's; the monitor must keep as many positions
    as the frames use.
    """
    m = CaptureManifest.load(capture_dir)
    if rig.cameras:
        if len(rig.cameras) != len(m.cameras):
            raise CalibrationError(
                f"{capture_dir}: the capture has {len(m.cameras)} camera(s), the rig {len(rig.cameras)}"
            )
        for old, new in zip(m.cameras, rig.cameras):
            if (old.width, old.height) != (new.width, new.height):
                raise CalibrationError(
                    f"{capture_dir}: camera {old.name} is {old.width}x{old.height}, "
                    f"the calibration is for {new.width}x{new.height}"
                )
        m.cameras = list(rig.cameras)
    if rig.monitor is not None:
        m.monitor = rig.monitor
    if rig.turntable is not None:
        m.turntable = rig.turntable
    return m.save(capture_dir)


@dataclass
class RigCalib:
    """The calibration a command takes from ``--rig`` (cameras, monitor, turntable axis).

    Any field left None is asked from the devices (``Camera.calibration()``,
    ``Display.monitor_calib()``, ``Turntable.axis()``).
    """

    cameras: list[CameraCalib] | None = None
    monitor: MonitorCalib | None = None
    turntable: TurntableAxis | None = None

    def __post_init__(self) -> None:
        self.turntable = TurntableAxis.coerce(self.turntable, "rig turntable")

    @classmethod
    def from_virtual_rig(cls, rig: Any) -> RigCalib:
        """From a virtual-lab :class:`~torchrecon.sim.scenes.Rig` (exact calibration)."""
        cameras, monitor, turntable = rig_calibration(rig)
        return cls(cameras, monitor, turntable)


def load_rig_calib(path: str | os.PathLike | None) -> RigCalib:
    """The one reader behind every ``--rig``: the calibration in ``path``.

    ``path`` is a rig file (``torchrecon.rig`` JSON, as ``torchrecon calibrate`` writes it),
    a capture folder or ``capture.json`` whose calibration is reused, or a virtual-lab rig or
    scene YAML (its exact calibration). None gives an empty :class:`RigCalib`.

    Raises:
        FormatError: the file is none of these, or is malformed (naming the file and field).
    """
    if path is None:
        return RigCalib()
    p = Path(path)
    if p.is_dir() or p.name == MANIFEST_NAME:
        m = CaptureManifest.load(p)
        return RigCalib(m.cameras, m.monitor, m.turntable)
    if p.suffix.lower() in (".yaml", ".yml"):
        return RigCalib.from_virtual_rig(load_rig(p))
    if p.suffix.lower() != ".json":
        raise FormatError(
            f"--rig {p}: expected a rig file (.json), a capture folder or a rig/scene YAML, "
            f"found suffix {p.suffix or '(none)'!r}"
        )
    rf = RigFile.load(p)
    return RigCalib(rf.cameras or None, rf.monitor, rf.turntable)


__all__ = ["RIG_FORMAT", "RIG_VERSION", "RigFile", "RigCalib", "apply_to_capture", "load_rig_calib"]
