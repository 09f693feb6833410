"""URI parsing, the backend registry and base classes for the devices.

A rig is four kinds of device, each a small protocol (:mod:`torchrecon.devices.protocols`):

- :class:`Camera`: capture one image or a burst (float32 ``(H, W, 3)`` linear in [0, 1]),
  exposure/gain where the backend can, its calibration if known;
- :class:`Display`: show a monitor image full-screen and return once it is on the screen;
- :class:`Turntable`: rotate the object to an angle (radians) and report the angle;
- :class:`ToFSensor`: one time-of-flight frame (amplitude, depth, points, intrinsics).

Backends are chosen by a URI-like string, ``SCHEME:TARGET[?key=value&...]``::

    sim:configs/scenes/sphere.yaml?camera=0&seed=0   the virtual lab
    replay:DIR                                        a capture folder played back
    opencv:0   opencv:/dev/video2   opencv:rtsp://... an OpenCV VideoCapture
    oak:       oak-tof:                               Luxonis OAK (depthai v3, extra [oak])
    tk:1                                              full-screen Tk window on screen 1
    files:DIR?timeout=60                              images for an external player
    serial:/dev/ttyUSB0?baud=115200                   serial turntable
    manual:                                           turn by hand, press Enter

A user adds a backend without editing the library, either in code::

    from torchrecon.devices import register_backend
    register_backend("camera", "mycam", "mypackage.mycam:open_camera")   # or the callable

or from an installed package through the entry-point group ``torchrecon.devices`` with names
``KIND.SCHEME`` (e.g. ``camera.mycam = "mypackage.mycam:open_camera"``). A factory is called as
``factory(uri: DeviceURI, context: DeviceContext)`` and returns the device.

Every wait a device does has a timeout; a device that is not there raises
:class:`~torchrecon.errors.DeviceError` with one line naming the backend and the likely fix.
"""

from __future__ import annotations

import importlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import parse_qsl

import torch

from torchrecon.config import check_keys, convert, parse_yaml
from torchrecon.devices.protocols import Camera, Display, ToFSensor, Turntable
from torchrecon.errors import DeviceError, FormatError
from torchrecon.geometry.turntable import TurntableAxis

KINDS = ("camera", "display", "turntable", "tof")
DEFAULT_TIMEOUT_S = 10.0


# --------------------------------------------------------------------------- URIs
@dataclass(frozen=True)
class DeviceURI:
    """A parsed device string ``SCHEME:TARGET[?key=value&...]``."""

    scheme: str
    target: str
    options: dict[str, str] = field(default_factory=dict)
    text: str = ""

    def get(self, key: str, default: Any = None, kind: type = str) -> Any:
        """Option ``key`` converted to ``kind`` by the settings layer (as a settings file's field
        is: YAML scalars, ints accepted for floats; ``bool`` also accepts 1/0/on/off).

        Raises:
            DeviceError: one line naming the device, the option and what was expected.
        """
        if key not in self.options:
            return default
        raw = self.options[key]
        if kind is str:
            return raw
        where = f"device {self.text!r}"
        try:
            value = parse_yaml(raw, where) if raw.strip() else raw
            if kind is bool and value in (0, 1):
                value = bool(value)
            return convert(value, kind, where, key, what="option")
        except FormatError as exc:
            raise DeviceError(str(exc)) from None

    def check_options(self, allowed: tuple[str, ...]) -> None:
        """Refuse options the backend does not know (one line naming them and the allowed)."""
        try:
            check_keys(self.options, allowed, f"device {self.text!r}", what="option")
        except FormatError as exc:
            raise DeviceError(str(exc)) from None


def parse_uri(text: str) -> DeviceURI:
    """Split ``SCHEME:TARGET?k=v&k2=v2``; the scheme is lower-cased, the target kept verbatim.

    URLs inside the target (``opencv:rtsp://host/stream``) are kept whole: only the last ``?``
    whose tail is ``key=value`` pairs starts the options.
    """
    if not isinstance(text, str) or ":" not in text:
        raise DeviceError(
            f"device {text!r}: expected SCHEME:TARGET (e.g. opencv:0, sim:scene.yaml, tk:1)"
        )
    scheme, _, rest = text.partition(":")
    scheme = scheme.strip().lower()
    if not scheme:
        raise DeviceError(f"device {text!r}: expected a scheme before ':' (e.g. opencv:0)")
    target, options = rest, {}
    if "?" in rest:
        head, _, tail = rest.rpartition("?")
        pairs = parse_qsl(tail, keep_blank_values=True)
        if pairs and all(k for k, _ in pairs):
            target, options = head, dict(pairs)
    return DeviceURI(scheme, target, options, text)


# --------------------------------------------------------------------------- context
@dataclass
class DeviceContext:
    """What the devices of one session share: objects keyed by name (the simulated backends
    share one virtual lab per scene), the default timeout, and how to ask the user something."""

    timeout_s: float = DEFAULT_TIMEOUT_S
    shared: dict[str, Any] = field(default_factory=dict)
    ask: Callable[[str, float | None], str] | None = None  # (message, timeout) -> answer

    def get_or_create(self, key: str, make: Callable[[], Any]) -> Any:
        if key not in self.shared:
            self.shared[key] = make()
        return self.shared[key]


# --------------------------------------------------------------------------- helpers
class DeviceBase:
    """Defaults shared by the built-in backends (context manager, close, unsupported knobs)."""

    name: str = "device"

    def close(self) -> None:
        pass

    def manifest_extra(self) -> dict:
        """Entries this device adds to ``capture.json``'s ``extra`` (empty by default)."""
        return {}

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class CameraBase(DeviceBase):
    """Default ``capture_burst`` (repeated ``capture``) and knobs that say they are unsupported."""

    def capture(self, frame: Any | None = None, timeout_s: float | None = None) -> torch.Tensor:
        raise NotImplementedError

    def capture_burst(
        self, n: int, frame: Any | None = None, timeout_s: float | None = None
    ) -> torch.Tensor:
        if n < 1:
            raise DeviceError(f"camera {self.name}: expected a burst of at least 1, found {n}")
        return torch.stack([self.capture(frame, timeout_s) for _ in range(n)])

    def set_exposure(self, seconds: float) -> None:
        raise DeviceError(f"camera {self.name}: this backend cannot set the exposure")

    def set_gain(self, gain: float) -> None:
        raise DeviceError(f"camera {self.name}: this backend cannot set the gain")

    def calibration(self):
        return None


class DisplayBase(DeviceBase):
    @property
    def shape(self) -> tuple[int, int] | None:
        return None

    def show_frame(self, plan: Any, index: int, timeout_s: float | None = None) -> torch.Tensor:
        """Show frame ``index`` of a capture plan (a
        :class:`~torchrecon.capture.monitor_images.PlanImages`) and return the image shown,
        ``(n_rows, n_cols, 3)`` display values. ``acquire`` calls it for a plan's frames (no
        image file is read); by default the image is made from the plan and handed to
        ``show``. A backend may instead hand the plan on (the ``files:`` display tells the
        player the pattern)."""
        image = plan.images(int(index))
        self.show(image, timeout_s)
        return image

    def move_to_position(self, position: int, timeout_s: float | None = None) -> bool:
        return False

    def monitor_calib(self):
        return None


class TurntableBase(DeviceBase):
    _angle: float = 0.0

    def angle(self) -> float:
        return self._angle

    def default_angles(self) -> list[float] | None:
        return None

    def axis(self) -> TurntableAxis | None:
        return None


def wait_until(
    predicate: Callable[[], bool],
    timeout_s: float,
    what: str,
    fix: str = "",
    poll_s: float = 0.02,
    sleep: Callable[[float], None] = time.sleep,
    clock: Callable[[], float] = time.monotonic,
) -> None:
    """Poll ``predicate`` until it is true; :class:`DeviceError` naming ``what`` after
    ``timeout_s`` seconds (never waits for ever)."""
    end = clock() + float(timeout_s)
    while not predicate():
        if clock() >= end:
            tail = f"; {fix}" if fix else ""
            raise DeviceError(f"{what}: timed out after {timeout_s:g} s{tail}")
        sleep(poll_s)


def as_float_image(arr, name: str) -> torch.Tensor:
    """A numpy/torch image (H, W[, C]) uint8/uint16/float -> float32 ``(H, W, 3)`` in [0, 1]."""
    import numpy as np

    from torchrecon.fileio import to_unit_float

    a = arr.numpy() if isinstance(arr, torch.Tensor) else np.asarray(arr)
    f = to_unit_float(a)
    if f.ndim == 2:
        f = f[..., None]
    if f.ndim != 3 or f.shape[-1] not in (1, 3, 4):
        raise DeviceError(f"camera {name}: expected an (H, W[, C]) image, found shape {a.shape}")
    if f.shape[-1] == 1:
        f = np.repeat(f, 3, axis=-1)
    return torch.from_numpy(np.ascontiguousarray(f[..., :3]))


# --------------------------------------------------------------------------- registry
Factory = Callable[[DeviceURI, DeviceContext], Any]

_BUILTIN: dict[str, dict[str, str]] = {
    "camera": {
        "sim": "torchrecon.devices.simulated:open_camera",
        "replay": "torchrecon.devices.replay:open_camera",
        "opencv": "torchrecon.devices.opencv:open_camera",
        "oak": "torchrecon.devices.depthai:open_camera",
    },
    "display": {
        "sim": "torchrecon.devices.simulated:open_display",
        "replay": "torchrecon.devices.replay:open_display",
        "tk": "torchrecon.devices.display_tk:open_display",
        "files": "torchrecon.devices.display_files:open_display",
        "none": "torchrecon.devices.display_files:open_null_display",
    },
    "turntable": {
        "sim": "torchrecon.devices.simulated:open_turntable",
        "replay": "torchrecon.devices.replay:open_turntable",
        "serial": "torchrecon.devices.turntable_serial:open_turntable",
        "manual": "torchrecon.devices.turntable_manual:open_turntable",
    },
    "tof": {
        "oak-tof": "torchrecon.devices.depthai:open_tof",
        "sim": "torchrecon.devices.simulated:open_tof",
        "replay": "torchrecon.devices.replay:open_tof",
    },
}
_USER: dict[str, dict[str, Factory | str]] = {k: {} for k in KINDS}
_ENTRY_POINTS_LOADED = False


def register_backend(kind: str, scheme: str, factory: Factory | str) -> None:
    """Add (or replace) the backend ``scheme`` for devices of ``kind``.

    Args:
        kind: one of ``camera``, ``display``, ``turntable``, ``tof``.
        scheme: the URI scheme, e.g. ``"mycam"`` for ``mycam:...``.
        factory: ``factory(uri: DeviceURI, context: DeviceContext) -> device`` or its
            ``"module:function"`` path (imported on first use).
    """
    if kind not in KINDS:
        raise DeviceError(f"register_backend: expected kind in {KINDS}, found {kind!r}")
    _USER[kind][scheme.lower()] = factory


def _load_entry_points() -> None:
    global _ENTRY_POINTS_LOADED
    if _ENTRY_POINTS_LOADED:
        return
    _ENTRY_POINTS_LOADED = True
    from importlib.metadata import entry_points

    for ep in entry_points(group="torchrecon.devices"):
        kind, _, scheme = ep.name.partition(".")
        if kind in KINDS and scheme and scheme.lower() not in _USER[kind]:
            _USER[kind][scheme.lower()] = ep.value


def backends(kind: str) -> list[str]:
    """The schemes known for ``kind`` (built-in and registered)."""
    _load_entry_points()
    return sorted(set(_BUILTIN.get(kind, {})) | set(_USER.get(kind, {})))


def _resolve(factory: Factory | str) -> Factory:
    if callable(factory):
        return factory
    module, _, func = str(factory).partition(":")
    return getattr(importlib.import_module(module), func)


def open_device(kind: str, uri: str | DeviceURI, context: DeviceContext | None = None) -> Any:
    """Open the device of ``kind`` named by ``uri`` (see the module doc)."""
    if kind not in KINDS:
        raise DeviceError(f"open_device: expected kind in {KINDS}, found {kind!r}")
    parsed = uri if isinstance(uri, DeviceURI) else parse_uri(uri)
    _load_entry_points()
    factory = _USER[kind].get(parsed.scheme) or _BUILTIN[kind].get(parsed.scheme)
    if factory is None:
        raise DeviceError(
            f"{kind} {parsed.text!r}: unknown backend '{parsed.scheme}'; "
            f"known: {', '.join(backends(kind))} (or register one with register_backend)"
        )
    return _resolve(factory)(parsed, context or DeviceContext())


def open_camera(uri: str, context: DeviceContext | None = None) -> Camera:
    return open_device("camera", uri, context)


def open_display(uri: str, context: DeviceContext | None = None) -> Display:
    return open_device("display", uri, context)


def open_turntable(uri: str, context: DeviceContext | None = None) -> Turntable:
    return open_device("turntable", uri, context)


def open_tof(uri: str, context: DeviceContext | None = None) -> ToFSensor:
    return open_device("tof", uri, context)


__all__ = [
    "KINDS",
    "DEFAULT_TIMEOUT_S",
    "DeviceURI",
    "parse_uri",
    "DeviceContext",
    "Camera",
    "Display",
    "Turntable",
    "ToFSensor",
    "DeviceBase",
    "CameraBase",
    "DisplayBase",
    "TurntableBase",
    "wait_until",
    "as_float_image",
    "register_backend",
    "backends",
    "open_device",
    "open_camera",
    "open_display",
    "open_turntable",
    "open_tof",
]
