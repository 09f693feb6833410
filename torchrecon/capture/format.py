"""The on-disk capture format: a folder with ``capture.json`` and frame images.

Field by field in docs/formats.md. In short::

    DIR/
      capture.json        # this manifest (format "torchrecon.capture", version 1)
      frames/...          # one image per frame, paths relative to DIR
      monitor/...         # optional: the monitor images that were shown
      ground_truth/       # simulated captures only; never read by any stage (see ground_truth.py)

:class:`CaptureManifest` is the parsed ``capture.json``; :class:`Capture` adds lazy, validated
access to the frames. Unknown fields, a wrong format version, missing frames, images whose size
disagrees with the calibration and non-finite pixels each raise :class:`FormatError` naming the
file, frame and field.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from torchrecon.config import check_header, check_keys, convert, describe_type
from torchrecon.errors import FormatError
from torchrecon.fileio import atomic_write_json, image_size, read_image, read_json, write_image
from torchrecon.geometry.cameras import PinholeCamera
from torchrecon.geometry.transforms import is_rigid
from torchrecon.geometry.turntable import TurntableAxis

FORMAT_NAME = "torchrecon.capture"
FORMAT_VERSION = 1
MANIFEST_NAME = "capture.json"
ENCODINGS = ("png8", "png16", "npy", "exr")


def _matrix(value: Any, rows: int, cols: int, where: str) -> torch.Tensor:
    try:
        t = torch.tensor(value, dtype=torch.float64)
    except (TypeError, ValueError):
        raise FormatError(
            f"{where}: expected a {rows}x{cols} matrix of numbers, found {value!r}"
        ) from None
    if tuple(t.shape) != (rows, cols):
        raise FormatError(f"{where}: expected a {rows}x{cols} matrix, found shape {tuple(t.shape)}")
    if not bool(torch.isfinite(t).all()):
        raise FormatError(f"{where}: expected finite numbers, found NaN/Inf")
    return t


def _check_rigid(T: torch.Tensor, where: str) -> None:
    if not bool(is_rigid(T, atol=1e-6)):
        raise FormatError(
            f"{where}: expected a rigid transform (orthonormal rotation, det +1, last row 0 0 0 1)"
        )


def _rigid_matrix(value: Any, where: str) -> torch.Tensor:
    T = _matrix(value, 4, 4, where)
    _check_rigid(T, where)
    return T


def _require(d: dict, key: str, kind: type | tuple[type, ...], where: str) -> Any:
    """``d[key]`` checked (and converted) by the settings layer; ``(int, float)`` means a number."""
    if key not in d:
        raise FormatError(f"{where}: missing required field '{key}'")
    tp = float if kind == (int, float) else kind
    try:
        return convert(d[key], tp, where, key)
    except FormatError:  # the manifest names a field by its dotted path
        raise FormatError(
            f"{where}.{key}: expected {describe_type(tp)}, found {d[key]!r}"
        ) from None


def _no_unknown(d: dict, allowed: Sequence[str], where: str) -> None:
    check_keys(d, allowed, where)


def _positive_int(d: dict, key: str, where: str) -> int:
    v = _require(d, key, int, where)
    if v <= 0:
        raise FormatError(f"{where}.{key}: expected a positive integer, found {v}")
    return v


@dataclass
class CameraCalib:
    """One camera: OpenCV pinhole intrinsics, distortion and pose (``T_world_cam``, metres)."""

    name: str
    K: torch.Tensor  # (3, 3)
    T_world_cam: torch.Tensor  # (4, 4)
    width: int
    height: int
    distortion: list[float] = field(default_factory=list)  # OpenCV order k1 k2 p1 p2 [k3 ...]

    _FIELDS = ("name", "K", "T_world_cam", "width", "height", "distortion")

    def to_camera(self, dtype: torch.dtype = torch.float32, device=None) -> PinholeCamera:
        """A batch-1 :class:`PinholeCamera` (distortion is not applied; undistort frames first)."""
        return PinholeCamera(
            self.K.to(dtype=dtype, device=device)[None],
            self.T_world_cam.to(dtype=dtype, device=device)[None],
            self.width,
            self.height,
        )

    @classmethod
    def from_camera(
        cls, camera: PinholeCamera, index: int = 0, name: str | None = None
    ) -> CameraCalib:
        return cls(
            name or f"cam{index}",
            camera.K[index].detach().to("cpu", torch.float64),
            camera.T_world_cam[index].detach().to("cpu", torch.float64),
            camera.width,
            camera.height,
        )

    def to_json(self) -> dict:
        return {
            "name": self.name,
            "K": self.K.tolist(),
            "T_world_cam": self.T_world_cam.tolist(),
            "width": self.width,
            "height": self.height,
            "distortion": list(self.distortion),
        }

    @classmethod
    def from_json(cls, d: Any, where: str) -> CameraCalib:
        if not isinstance(d, dict):
            raise FormatError(f"{where}: expected an object, found {type(d).__name__}")
        _no_unknown(d, cls._FIELDS, where)
        dist = d.get("distortion", [])
        if not isinstance(dist, list) or not all(isinstance(x, (int, float)) for x in dist):
            raise FormatError(f"{where}.distortion: expected a list of numbers, found {dist!r}")
        K = _matrix(_require(d, "K", list, where), 3, 3, f"{where}.K")
        if not (K[0, 0] > 0 and K[1, 1] > 0 and torch.equal(K[2], K.new_tensor([0.0, 0.0, 1.0]))):
            raise FormatError(
                f"{where}.K: expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, "
                f"found {K.tolist()}"
            )
        return cls(
            name=_require(d, "name", str, where),
            K=K,
            T_world_cam=_rigid_matrix(
                _require(d, "T_world_cam", list, where), f"{where}.T_world_cam"
            ),
            width=_positive_int(d, "width", where),
            height=_positive_int(d, "height", where),
            distortion=[float(x) for x in dist],
        )


@dataclass
class MonitorCalib:
    """The monitor: pixel grid, physical size, one pose per monitor position, response.

    The monitor frame: origin at the screen centre, +x along increasing column, +y along
    increasing row (down the screen), +z away from the viewer. ``emitted = brightness *
    value ** gamma`` for a display value in [0, 1].
    """

    n_rows: int
    n_cols: int
    width_m: float
    height_m: float
    positions: list[torch.Tensor]  # each (4, 4) T_world_monitor
    gamma: float = 2.2
    brightness: float = 1.0

    _FIELDS = ("n_rows", "n_cols", "width_m", "height_m", "positions", "gamma", "brightness")

    def to_json(self) -> dict:
        return {
            "n_rows": self.n_rows,
            "n_cols": self.n_cols,
            "width_m": self.width_m,
            "height_m": self.height_m,
            "positions": [p.tolist() for p in self.positions],
            "gamma": self.gamma,
            "brightness": self.brightness,
        }

    @classmethod
    def from_json(cls, d: Any, where: str) -> MonitorCalib:
        if not isinstance(d, dict):
            raise FormatError(f"{where}: expected an object, found {type(d).__name__}")
        _no_unknown(d, cls._FIELDS, where)
        positions = _require(d, "positions", list, where)
        if not positions:
            raise FormatError(f"{where}.positions: expected at least one monitor pose, found none")
        out = cls(
            n_rows=_positive_int(d, "n_rows", where),
            n_cols=_positive_int(d, "n_cols", where),
            width_m=float(_require(d, "width_m", (int, float), where)),
            height_m=float(_require(d, "height_m", (int, float), where)),
            positions=[
                _matrix(p, 4, 4, f"{where}.positions[{i}]") for i, p in enumerate(positions)
            ],
            gamma=float(_require(d, "gamma", (int, float), where)) if "gamma" in d else 2.2,
            brightness=float(_require(d, "brightness", (int, float), where))
            if "brightness" in d
            else 1.0,
        )
        for key in ("width_m", "height_m", "gamma", "brightness"):
            v = getattr(out, key)
            if not (math.isfinite(v) and v > 0):
                raise FormatError(f"{where}.{key}: expected a positive number, found {v}")
        return out


@dataclass
class FrameRecord:
    """One photograph: its file and what was shown / where everything was when it was taken."""

    index: int
    file: str  # relative to the capture folder
    camera: int = 0
    monitor_position: int = 0
    turntable_angle: float = 0.0  # radians
    pattern: dict = field(
        default_factory=dict
    )  # owned by the pattern scheme (docs/formats-matting.md)
    monitor_image: str | None = None  # relative path of the monitor image shown, if stored

    _FIELDS = (
        "index",
        "file",
        "camera",
        "monitor_position",
        "turntable_angle",
        "pattern",
        "monitor_image",
    )

    def to_json(self) -> dict:
        d = {
            "index": self.index,
            "file": self.file,
            "camera": self.camera,
            "monitor_position": self.monitor_position,
            "turntable_angle": self.turntable_angle,
            "pattern": self.pattern,
        }
        if self.monitor_image is not None:
            d["monitor_image"] = self.monitor_image
        return d

    @classmethod
    def from_json(cls, d: Any, where: str) -> FrameRecord:
        if not isinstance(d, dict):
            raise FormatError(f"{where}: expected an object, found {type(d).__name__}")
        _no_unknown(d, cls._FIELDS, where)
        file = _require(d, "file", str, where)
        if os.path.isabs(file) or ".." in Path(file).parts:
            raise FormatError(
                f"{where}.file: expected a path inside the capture folder, found {file!r}"
            )
        pattern = d.get("pattern", {})
        if not isinstance(pattern, dict):
            raise FormatError(f"{where}.pattern: expected an object, found {pattern!r}")
        mi = d.get("monitor_image")
        if mi is not None and (
            not isinstance(mi, str) or os.path.isabs(mi) or ".." in Path(mi).parts
        ):
            raise FormatError(
                f"{where}.monitor_image: expected a path inside the capture folder, found {mi!r}"
            )
        angle = d.get("turntable_angle", 0.0)
        if (
            isinstance(angle, bool)
            or not isinstance(angle, (int, float))
            or not math.isfinite(angle)
        ):
            raise FormatError(
                f"{where}.turntable_angle: expected a finite number (radians), found {angle!r}"
            )
        return cls(
            index=_require(d, "index", int, where),
            file=file,
            camera=_require(d, "camera", int, where) if "camera" in d else 0,
            monitor_position=_require(d, "monitor_position", int, where)
            if "monitor_position" in d
            else 0,
            turntable_angle=float(angle),
            pattern=pattern,
            monitor_image=mi,
        )


@dataclass
class CaptureManifest:
    """The parsed ``capture.json`` (see docs/formats.md)."""

    cameras: list[CameraCalib]
    frames: list[FrameRecord]
    monitor: MonitorCalib | None = None
    turntable: TurntableAxis | None = None  # world metres (a JSON-style mapping is parsed)
    patterns: dict | None = None  # the pattern scheme and capture plan (docs/formats-matting.md)
    encoding: str = "png16"  # how frames are (to be) stored: png8 | png16 | npy | exr
    source: str = "unknown"  # simulate | acquire | patterns | import | ...
    extra: dict = field(default_factory=dict)  # free-form, kept verbatim
    version: int = FORMAT_VERSION

    _FIELDS = (
        "format",
        "version",
        "source",
        "encoding",
        "cameras",
        "monitor",
        "turntable",
        "patterns",
        "frames",
        "extra",
    )

    def __post_init__(self) -> None:
        self.turntable = TurntableAxis.coerce(self.turntable, "capture manifest: turntable")

    # ------------------------------------------------------------------ json
    def to_json(self) -> dict:
        return {
            "format": FORMAT_NAME,
            "version": self.version,
            "source": self.source,
            "encoding": self.encoding,
            "cameras": [c.to_json() for c in self.cameras],
            "monitor": None if self.monitor is None else self.monitor.to_json(),
            "turntable": _turntable_json(self.turntable),
            "patterns": self.patterns,
            "frames": [f.to_json() for f in self.frames],
            "extra": self.extra,
        }

    @classmethod
    def from_json(cls, d: Any, where: str = MANIFEST_NAME) -> CaptureManifest:
        if not isinstance(d, dict):
            raise FormatError(f"{where}: expected a JSON object, found {type(d).__name__}")
        version = check_header(d, FORMAT_NAME, FORMAT_VERSION, where, "capture.json")
        _no_unknown(d, cls._FIELDS, where)
        cams = _require(d, "cameras", list, where)
        if not cams:
            raise FormatError(f"{where}.cameras: expected at least one camera, found none")
        cameras = [CameraCalib.from_json(c, f"{where}.cameras[{i}]") for i, c in enumerate(cams)]
        frames_json = _require(d, "frames", list, where)
        frames = [
            FrameRecord.from_json(f, f"{where}.frames[{i}]") for i, f in enumerate(frames_json)
        ]
        monitor = d.get("monitor")
        monitor = None if monitor is None else MonitorCalib.from_json(monitor, f"{where}.monitor")
        encoding = d.get("encoding", "png16")
        if encoding not in ENCODINGS:
            raise FormatError(f"{where}.encoding: expected one of {ENCODINGS}, found {encoding!r}")
        turntable = TurntableAxis.coerce(d.get("turntable"), f"{where}.turntable")
        for key in ("patterns", "extra"):
            v = d.get(key)
            if v is not None and not isinstance(v, dict):
                raise FormatError(
                    f"{where}.{key}: expected an object or null, found {type(v).__name__}"
                )
        m = cls(
            cameras=cameras,
            frames=frames,
            monitor=monitor,
            turntable=turntable,
            patterns=d.get("patterns"),
            encoding=encoding,
            source=str(d.get("source", "unknown")),
            extra=d.get("extra") or {},
            version=version,
        )
        m.check_consistency(where)
        return m

    def check_consistency(self, where: str = MANIFEST_NAME) -> None:
        """Cross-field checks: unique frame indices and files, valid camera/monitor references."""
        seen_idx: dict[int, int] = {}
        seen_file: dict[str, int] = {}
        n_pos = 0 if self.monitor is None else len(self.monitor.positions)
        for i, f in enumerate(self.frames):
            w = f"{where}.frames[{i}]"
            if f.index in seen_idx:
                raise FormatError(
                    f"{w}.index: frame index {f.index} repeats frames[{seen_idx[f.index]}]"
                )
            seen_idx[f.index] = i
            if f.file in seen_file:
                raise FormatError(
                    f"{w}.file: {f.file!r} is also the file of frames[{seen_file[f.file]}]"
                )
            seen_file[f.file] = i
            if not 0 <= f.camera < len(self.cameras):
                raise FormatError(
                    f"{w}.camera: expected 0..{len(self.cameras) - 1}, found {f.camera}"
                )
            if self.monitor is not None and not 0 <= f.monitor_position < n_pos:
                raise FormatError(
                    f"{w}.monitor_position: expected 0..{n_pos - 1}, found {f.monitor_position}"
                )

    # ------------------------------------------------------------------ disk
    def save(self, root: str | os.PathLike) -> Path:
        """Validate and write ``root/capture.json`` atomically; returns its path.

        The manifest is validated exactly as :meth:`load` would read it, so nothing invalid is
        ever written."""
        path = Path(root) / MANIFEST_NAME
        data = self.to_json()
        CaptureManifest.from_json(data, f"{path} (being written)")
        atomic_write_json(path, data)
        return path

    @classmethod
    def load(cls, root: str | os.PathLike) -> CaptureManifest:
        """Read and validate ``root/capture.json`` (``root`` may also be the json file itself)."""
        root = Path(root)
        path = root if root.suffix == ".json" else root / MANIFEST_NAME
        return cls.from_json(read_json(path, "capture manifest"), str(path))


def view_angles(frames: Sequence[Any]) -> list[float]:
    """The turntable angles (radians) of a capture's views: view ``i`` is the ``i``-th distinct
    ``turntable_angle`` in the order the frame records (``frames``) first show it."""
    out: list[float] = []
    for f in frames:
        a = float(f.turntable_angle)
        if not any(abs(a - b) < 1e-9 for b in out):
            out.append(a)
    return out


def _turntable_json(value: TurntableAxis | dict | None) -> dict | None:
    """The ``turntable`` field of capture.json (a mapping assigned after construction is
    checked too)."""
    axis = TurntableAxis.coerce(value, "capture manifest: turntable")
    return None if axis is None else axis.to_json()


def rig_calibration(rig: Any) -> tuple[list[CameraCalib], MonitorCalib, TurntableAxis | None]:
    """The calibration fields of a capture from a rig (a virtual-lab ``Rig`` or anything with
    ``cameras`` (PinholeCamera), ``monitor`` (n_rows, n_cols, width_m, height_m, gamma,
    brightness), ``monitor_positions`` and ``turntable`` (a
    :class:`~torchrecon.geometry.turntable.TurntableAxis`, anything with ``axis_point`` and
    ``axis_dir``, or None).

    Returns:
        ``(cameras, monitor, turntable)`` for :class:`CaptureManifest`.
    """
    names = list(getattr(rig, "camera_names", None) or [])
    cams = rig.cameras
    cameras = [
        CameraCalib.from_camera(cams, i, names[i] if i < len(names) else f"cam{i}")
        for i in range(cams.batch_size)
    ]
    m = rig.monitor
    monitor = MonitorCalib(
        n_rows=int(m.n_rows),
        n_cols=int(m.n_cols),
        width_m=float(m.width_m),
        height_m=float(m.height_m),
        positions=[
            torch.as_tensor(T).detach().to("cpu", torch.float64) for T in rig.monitor_positions
        ],
        gamma=float(m.gamma),
        brightness=float(m.brightness),
    )
    tt = getattr(rig, "turntable", None)
    if tt is not None and not isinstance(tt, TurntableAxis):
        tt = getattr(tt, "axis", None) or TurntableAxis(tt.axis_point, tt.axis_dir)
    turntable = None if tt is None else tt.to("cpu", torch.float64)
    return cameras, monitor, turntable


@dataclass
class ValidationReport:
    """What :meth:`Capture.validate` found that is worth telling but not fatal."""

    n_frames: int
    saturated: dict[int, float] = field(
        default_factory=dict
    )  # frame index -> fraction of pixels >= 1
    dark: list[int] = field(default_factory=list)  # frame indices whose maximum is below 1/255

    def lines(self) -> list[str]:
        out = []
        for idx, frac in self.saturated.items():
            out.append(f"frame {idx}: {100 * frac:.1f}% of pixels saturated")
        for idx in self.dark:
            out.append(f"frame {idx}: all dark (maximum below 1/255)")
        return out


class Capture:
    """A capture folder: the manifest plus lazily loaded, validated frames.

    Frames are float32 ``(H, W, C)`` tensors in ``[0, 1]``, linear, RGB.
    """

    def __init__(self, root: str | os.PathLike, manifest: CaptureManifest):
        self.root = Path(root)
        self.manifest = manifest

    @classmethod
    def open(cls, root: str | os.PathLike, check_files: bool = True) -> Capture:
        """Open a capture folder; with ``check_files`` every frame file must exist and have the
        size of its camera (read from the file headers, cheap)."""
        root = Path(root)
        if root.suffix == ".json":
            root = root.parent
        if not root.is_dir():
            raise FormatError(f"capture: expected a folder at {root}, found none")
        cap = cls(root, CaptureManifest.load(root))
        if check_files:
            cap.check_files()
        return cap

    def __len__(self) -> int:
        return len(self.manifest.frames)

    def camera(
        self, index: int = 0, dtype: torch.dtype = torch.float32, device=None
    ) -> PinholeCamera:
        return self.manifest.cameras[index].to_camera(dtype, device)

    def frame_path(self, record: FrameRecord) -> Path:
        return self.root / record.file

    def check_files(self) -> None:
        """Missing frame files and image sizes that disagree with the calibration -> FormatError."""
        missing = [f for f in self.manifest.frames if not self.frame_path(f).is_file()]
        if missing:
            names = ", ".join(f"{f.index} ({f.file})" for f in missing[:5])
            more = f" and {len(missing) - 5} more" if len(missing) > 5 else ""
            raise FormatError(
                f"capture {self.root}: {len(missing)} of {len(self)} frame files missing: {names}{more}"
            )
        for f in self.manifest.frames:
            cam = self.manifest.cameras[f.camera]
            h, w, _ = image_size(self.frame_path(f))
            if (h, w) != (cam.height, cam.width):
                raise FormatError(
                    f"capture {self.root}: frame {f.index} ({f.file}) is {w}x{h}, "
                    f"expected {cam.width}x{cam.height} (camera '{cam.name}')"
                )

    def _load(self, record: FrameRecord, stored: bool = False) -> torch.Tensor:
        img = read_image(self.frame_path(record), channels=3, stored=stored)
        cam = self.manifest.cameras[record.camera]
        if tuple(img.shape[:2]) != (cam.height, cam.width):
            raise FormatError(
                f"capture {self.root}: frame {record.index} ({record.file}) is "
                f"{img.shape[1]}x{img.shape[0]}, expected {cam.width}x{cam.height}"
            )
        if img.is_floating_point() and not bool(torch.isfinite(img).all()):
            bad = int((~torch.isfinite(img)).sum())
            raise FormatError(
                f"capture {self.root}: frame {record.index} ({record.file}) has {bad} NaN/Inf values"
            )
        return img

    def frame(self, i: int, stored: bool = False) -> torch.Tensor:
        """The ``i``-th frame of the manifest (position in ``frames``, not its index), ``(H, W, C)``.

        ``stored``: an 8- or 16-bit image keeps its stored uint8 / uint16 values (divide by 255
        or 65535 for the float32 frame; ``read_image``); other images are float32 as usual."""
        return self._load(self.manifest.frames[i], stored)

    def frames(self, positions: Sequence[int] | None = None) -> torch.Tensor:
        """Frames stacked to ``(T, H, W, C)`` (all of them by default; one camera size required)."""
        positions = range(len(self)) if positions is None else positions
        imgs = [self.frame(i) for i in positions]
        if not imgs:
            raise FormatError(f"capture {self.root}: no frames selected")
        return torch.stack(imgs)

    def validate(self) -> ValidationReport:
        """Read every frame: NaN/Inf and wrong sizes raise; saturated and dark frames are reported."""
        report = ValidationReport(len(self))
        for i, rec in enumerate(self.manifest.frames):
            img = self.frame(i)
            sat = float((img >= 1.0).float().mean())
            if sat > 0.01:
                report.saturated[rec.index] = sat
            if float(img.max()) < 1.0 / 255.0:
                report.dark.append(rec.index)
        return report


def write_frame(
    root: str | os.PathLike, record: FrameRecord, image: torch.Tensor, encoding: str
) -> None:
    """Write one frame image atomically where ``record.file`` says (``encoding`` for PNGs)."""
    path = Path(root) / record.file
    write_image(path, image, encoding if path.suffix.lower() == ".png" else None)


def frame_suffix(encoding: str) -> str:
    """The file suffix frames of an encoding get: png8/png16 -> .png, npy -> .npy, exr -> .exr."""
    if encoding not in ENCODINGS:
        raise FormatError(f"encoding: expected one of {ENCODINGS}, found {encoding!r}")
    return ".png" if encoding.startswith("png") else f".{encoding}"


__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "MANIFEST_NAME",
    "ENCODINGS",
    "CameraCalib",
    "MonitorCalib",
    "FrameRecord",
    "CaptureManifest",
    "Capture",
    "ValidationReport",
    "write_frame",
    "frame_suffix",
    "rig_calibration",
    "view_angles",
    "read_image",
    "write_image",
]
