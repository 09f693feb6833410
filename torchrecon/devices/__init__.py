"""Devices: cameras, displays, turntables and ToF sensors behind small protocols.

Backends are chosen by URI strings (``sim:SCENE.yaml``, ``replay:DIR``, ``opencv:0``, ``oak:``,
``oak-tof:``, ``tk:1``, ``files:DIR``, ``serial:/dev/ttyUSB0``, ``manual:``); see
:mod:`torchrecon.devices.base` for the protocols and how to register a new backend. Backend
modules are imported only when a URI names them, so optional packages (depthai, pyserial,
tkinter) are needed only by the rigs that use them.
"""

from torchrecon.devices.base import (
    DEFAULT_TIMEOUT_S,
    Camera,
    CameraBase,
    DeviceBase,
    DeviceContext,
    DeviceURI,
    Display,
    DisplayBase,
    ToFSensor,
    Turntable,
    TurntableBase,
    backends,
    open_camera,
    open_device,
    open_display,
    open_tof,
    open_turntable,
    parse_uri,
    register_backend,
    wait_until,
)

__all__ = [
    "DEFAULT_TIMEOUT_S",
    "Camera",
    "CameraBase",
    "DeviceBase",
    "DeviceContext",
    "DeviceURI",
    "Display",
    "DisplayBase",
    "ToFSensor",
    "Turntable",
    "TurntableBase",
    "backends",
    "open_camera",
    "open_device",
    "open_display",
    "open_tof",
    "open_turntable",
    "parse_uri",
    "register_backend",
    "wait_until",
]
