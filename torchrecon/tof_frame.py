"""``ToFFrame``: one time-of-flight frame (amplitude, depth, points, intrinsics) and its file format.

On the ground floor of the package (it imports no stage), because both the virtual lab
(:mod:`torchrecon.sim.tof` makes frames) and the ToF stage (:mod:`torchrecon.tof` reads them)
and the device layer need it.

A frame holds what an SR4000-like sensor delivers, in the camera frame (OpenCV convention: x
right, y down, z forward, metres):

- ``amplitude (H, W)``: the active-illumination intensity, float, linear (any positive scale;
  the simulator's scale puts a bright table at about 0.5);
- ``depth (H, W)``: camera z of the measured point, metres; NaN where the sensor gave nothing;
- ``points (H, W, 3)``: the measured 3D point of each pixel in the camera frame; NaN where
  invalid;
- ``K (3, 3)``: pinhole intrinsics of the amplitude/depth grid.

On disk (docs/tof.md) a frame is one ``.npz`` with the arrays ``amplitude``, ``depth``,
``points``, ``K`` (float32, float32, float32, float64) and ``header``, a JSON string with
``format = "torchrecon.tof_frame"``, ``version = 1``, ``width``, ``height``, ``units = "m"``,
``frame = "camera_opencv"`` and free-form ``sensor`` / ``meta``. A relative pose between two
frames is a JSON file ``{"format": "torchrecon.tof_pose", "version": 1, "T_view1_view2": 4x4}``
(``p_view1 = T_view1_view2 @ p_view2``) or a plain 4x4 text/``.npy`` matrix.
"""

from __future__ import annotations

import io
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from torchrecon.config import check_header
from torchrecon.errors import FormatError, ShapeError
from torchrecon.fileio import atomic_write_bytes, atomic_write_json
from torchrecon.shape_check import check_shape

FRAME_FORMAT = "torchrecon.tof_frame"
FRAME_VERSION = 1
POSE_FORMAT = "torchrecon.tof_pose"
POSE_VERSION = 1


def _atomic_write(path: Path, write) -> None:
    """Write through ``write(fileobj)`` into memory, then atomically to ``path``."""
    buf = io.BytesIO()
    write(buf)
    atomic_write_bytes(path, buf.getvalue())


@dataclass
class ToFFrame:
    """One ToF frame in the camera frame.

    Attributes:
        amplitude: ``(H, W)`` float intensity of the active illumination.
        depth: ``(H, W)`` camera z in metres; NaN (or <= 0) where invalid.
        points: ``(H, W, 3)`` measured points in the camera frame; NaN where invalid.
        K: ``(3, 3)`` intrinsics.
        meta: free-form JSON-serialisable information (sensor, scene, pose).
    """

    amplitude: torch.Tensor
    depth: torch.Tensor
    points: torch.Tensor
    K: torch.Tensor
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        dims = check_shape(self.amplitude, "H W", "ToFFrame.amplitude")
        check_shape(self.depth, "H W", "ToFFrame.depth", dims=dims)
        check_shape(self.points, "H W 3", "ToFFrame.points", dims=dims)
        check_shape(self.K, "3 3", "ToFFrame.K")
        if not bool(torch.isfinite(self.amplitude).all()):
            raise ShapeError("ToFFrame.amplitude: expected finite values, found NaN/Inf")

    @property
    def height(self) -> int:
        return int(self.amplitude.shape[0])

    @property
    def width(self) -> int:
        return int(self.amplitude.shape[1])

    @property
    def valid(self) -> torch.Tensor:
        """``(H, W)`` bool: finite positive depth and finite points (NaN depths are masked)."""
        return torch.isfinite(self.depth) & (self.depth > 0) & torch.isfinite(self.points).all(-1)

    def to(self, device=None, dtype=None) -> ToFFrame:
        return ToFFrame(
            self.amplitude.to(device=device, dtype=dtype),
            self.depth.to(device=device, dtype=dtype),
            self.points.to(device=device, dtype=dtype),
            self.K.to(device=device, dtype=dtype),
            dict(self.meta),
        )

    # ------------------------------------------------------------------ disk
    def save(self, path: str | os.PathLike) -> Path:
        """Write the frame as ``.npz`` atomically; returns the path."""
        path = Path(path)
        header = {
            "format": FRAME_FORMAT,
            "version": FRAME_VERSION,
            "width": self.width,
            "height": self.height,
            "units": "m",
            "frame": "camera_opencv",
            "meta": self.meta,
        }
        arrays = {
            "amplitude": self.amplitude.detach().cpu().numpy().astype(np.float32),
            "depth": self.depth.detach().cpu().numpy().astype(np.float32),
            "points": self.points.detach().cpu().numpy().astype(np.float32),
            "K": self.K.detach().cpu().numpy().astype(np.float64),
            "header": np.array(json.dumps(header)),
        }
        _atomic_write(path, lambda f: np.savez_compressed(f, **arrays))
        return path

    @classmethod
    def load(
        cls, path: str | os.PathLike, dtype: torch.dtype = torch.float32, device=None
    ) -> ToFFrame:
        """Read a frame written by :meth:`save` (or by any tool following docs/tof.md).

        Raises:
            FileNotFoundError: no such file.
            FormatError: not a ToF frame, wrong version, missing array or inconsistent shapes.
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"ToF frame {path}: no such file")
        try:
            data = np.load(path, allow_pickle=False)
        except Exception as exc:  # zip/npz errors of many kinds
            raise FormatError(f"ToF frame {path}: expected an .npz file, found {exc}") from exc
        with data:
            for key in ("header", "amplitude", "depth", "points", "K"):
                if key not in data.files:
                    raise FormatError(f"ToF frame {path}: expected array '{key}', found none")
            try:
                header = json.loads(str(data["header"]))
            except json.JSONDecodeError as exc:
                raise FormatError(f"ToF frame {path}: header is not JSON ({exc})") from exc
            check_header(header, FRAME_FORMAT, FRAME_VERSION, f"ToF frame {path}", "ToF frame")
            arrs = {
                k: torch.from_numpy(np.asarray(data[k]))
                for k in ("amplitude", "depth", "points", "K")
            }
        h, w = header.get("height"), header.get("width")
        if tuple(arrs["amplitude"].shape) != (h, w):
            raise FormatError(
                f"ToF frame {path}: header says {w}x{h}, amplitude has shape {tuple(arrs['amplitude'].shape)}"
            )
        try:
            return cls(
                *(
                    arrs[k].to(device=device, dtype=dtype)
                    for k in ("amplitude", "depth", "points", "K")
                ),
                meta=dict(header.get("meta") or {}),
            )
        except ShapeError as exc:
            raise FormatError(f"ToF frame {path}: {exc}") from exc


def save_pose(path: str | os.PathLike, T_view1_view2: torch.Tensor) -> Path:
    """Write a relative pose ``(4, 4)`` (``p_view1 = T @ p_view2``) as JSON, atomically."""
    check_shape(T_view1_view2, "4 4", "T_view1_view2")
    path = Path(path)
    doc = {
        "format": POSE_FORMAT,
        "version": POSE_VERSION,
        "T_view1_view2": T_view1_view2.detach().cpu().double().tolist(),
    }
    atomic_write_json(path, doc)
    return path


def load_pose(path: str | os.PathLike, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """Read a relative pose ``T_view1_view2 (4, 4)`` from JSON (:func:`save_pose`), ``.npy`` or text.

    Only the shape and finiteness are checked here; rigidity is checked by the pipeline.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"pose {path}: no such file")
    try:
        if path.suffix == ".json":
            doc = json.loads(path.read_text())
            if isinstance(doc, dict):
                if "format" in doc:  # a bare {"T_view1_view2": ...} is read too
                    check_header(doc, POSE_FORMAT, POSE_VERSION, f"pose {path}", "pose")
                mat = doc.get("T_view1_view2")
                if mat is None:
                    raise FormatError(f"pose {path}: expected field 'T_view1_view2', found none")
            else:
                mat = doc
            T = np.asarray(mat, dtype=np.float64)
        elif path.suffix == ".npy":
            T = np.load(path, allow_pickle=False).astype(np.float64)
        else:
            T = np.loadtxt(path, dtype=np.float64)
    except FormatError:
        raise
    except Exception as exc:
        raise FormatError(f"pose {path}: expected a 4x4 matrix, could not read it ({exc})") from exc
    if T.shape != (4, 4):
        raise FormatError(f"pose {path}: expected a 4x4 matrix, found shape {T.shape}")
    if not np.isfinite(T).all():
        raise FormatError(f"pose {path}: expected finite values, found NaN/Inf")
    return torch.from_numpy(T).to(dtype)


__all__ = ["ToFFrame", "save_pose", "load_pose", "FRAME_FORMAT", "FRAME_VERSION"]
