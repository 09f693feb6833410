"""Atomic file writing and image reading/writing shared by every stage.

Nothing on disk is ever left half-written: every writer writes a temporary file in the target's
folder and renames it into place (``os.replace`` is atomic on POSIX and Windows).

Point clouds are written as binary PLY by :func:`write_ply` (positions, optional normals and
colours).

Images are float32 ``(H, W, C)`` tensors in ``[0, 1]``, linear, channels RGB. On disk:

- ``.png``: 8- or 16-bit (``encoding="png8" | "png16"``), read with OpenCV's ``IMREAD_UNCHANGED``
  so 16-bit files keep their 16 bits (Pillow through imageio silently drops to 8);
- ``.npy``: float32, exact;
- ``.exr``: float32 through OpenCV when it was built with OpenEXR support.
"""

from __future__ import annotations

import io
import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from torchrecon.errors import FormatError, ShapeError
from torchrecon.image_values import to_unit_float
from torchrecon.shape_check import check_shape

os.environ.setdefault("OPENCV_IO_ENABLE_OPENEXR", "1")
import cv2  # noqa: E402  (the environment variable must be set before the import)

IMAGE_SUFFIXES = (".png", ".npy", ".exr")


def _file_mode() -> int:
    """``0o666`` less the process umask: the mode ``open()`` would give a new file."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temp file in the same folder, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, _file_mode())  # mkstemp creates 0600; give the file the usual mode
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike, obj: Any) -> None:
    """Write ``obj`` as indented JSON atomically."""
    atomic_write_text(path, json.dumps(obj, indent=1, sort_keys=False) + "\n")


def read_json(path: str | os.PathLike, what: str = "JSON file") -> Any:
    """Read JSON, raising :class:`FormatError` naming the file and line on a syntax error."""
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{what}: expected a file at {path}, found none")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise FormatError(
            f"{path}: invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}"
        ) from None


def atomic_save_npz(path: str | os.PathLike, **arrays: np.ndarray) -> None:
    """``np.savez_compressed`` to ``path`` atomically."""
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def encode_ply(
    points: torch.Tensor | np.ndarray,
    normals: torch.Tensor | np.ndarray | None = None,
    colors: torch.Tensor | np.ndarray | None = None,
) -> bytes:
    """A point cloud as binary little-endian PLY bytes (the one PLY writer of the project).

    Args:
        points: ``(N, 3)`` positions (metres), written as float32 ``x y z``.
        normals: optional ``(N, 3)`` normals, written as float32 ``nx ny nz``.
        colors: optional ``(N, 3)`` or ``(N, 4)`` uint8 colours (RGB or RGBA), written as
            ``red green blue [alpha]``.
    """

    def arr(x: torch.Tensor | np.ndarray) -> np.ndarray:
        return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)

    p = arr(points)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ShapeError(f"points: expected shape (N, 3), found {tuple(p.shape)}")
    n = p.shape[0]
    fields: list[tuple[str, str, np.ndarray]] = [
        (k, "<f4", p[:, i]) for i, k in enumerate(("x", "y", "z"))
    ]
    if normals is not None:
        nm = arr(normals)
        if nm.shape != (n, 3):
            raise ShapeError(f"normals: expected shape ({n}, 3), found {tuple(nm.shape)}")
        fields += [(k, "<f4", nm[:, i]) for i, k in enumerate(("nx", "ny", "nz"))]
    if colors is not None:
        c = arr(colors)
        if c.ndim != 2 or c.shape[0] != n or c.shape[1] not in (3, 4) or c.dtype != np.uint8:
            raise ShapeError(
                f"colors: expected uint8 of shape ({n}, 3) or ({n}, 4), found {c.dtype} "
                f"{tuple(c.shape)}"
            )
        names = ("red", "green", "blue", "alpha")[: c.shape[1]]
        fields += [(k, "u1", c[:, i]) for i, k in enumerate(names)]
    rec = np.empty(n, dtype=[(k, t) for k, t, _ in fields])
    for k, _, v in fields:
        rec[k] = v
    kinds = {"<f4": "float", "u1": "uchar"}
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {n}"]
    header += [f"property {kinds[t]} {k}" for k, t, _ in fields]
    header.append("end_header")
    return ("\n".join(header) + "\n").encode("ascii") + rec.tobytes()


def write_ply(
    path: str | os.PathLike,
    points: torch.Tensor | np.ndarray,
    normals: torch.Tensor | np.ndarray | None = None,
    colors: torch.Tensor | np.ndarray | None = None,
) -> None:
    """Write a point cloud ``(N, 3)`` (optional normals, colours; see :func:`encode_ply`) as a
    binary PLY file, atomically."""
    atomic_write_bytes(path, encode_ply(points, normals, colors))


def _to_numpy_image(image: torch.Tensor | np.ndarray) -> np.ndarray:
    if isinstance(image, torch.Tensor):
        check_shape(image, "H W C", "image")
        image = image.detach().to("cpu", torch.float32).numpy()
    if image.ndim != 3:
        raise FormatError(f"image: expected shape (H, W, C), found {image.shape}")
    return image


def encode_image(
    image: torch.Tensor | np.ndarray, suffix: str, encoding: str | None = None
) -> bytes:
    """Encode a float ``(H, W, C)`` image in ``[0, 1]`` for a file with the given suffix.

    Args:
        image: ``(H, W, C)`` with C in {1, 3, 4}, RGB(A) order.
        suffix: ``.png``, ``.npy`` or ``.exr``.
        encoding: for PNG, ``"png8"`` or ``"png16"`` (default ``"png16"``).
    """
    arr = _to_numpy_image(image)
    if not np.isfinite(arr).all():
        raise FormatError("image: expected finite values, found NaN/Inf")
    suffix = suffix.lower()
    if suffix == ".npy":
        buf = io.BytesIO()
        np.save(buf, arr.astype(np.float32))
        return buf.getvalue()
    bgr = arr[..., ::-1] if arr.shape[-1] in (3, 4) else arr
    if arr.shape[-1] == 4:
        bgr = arr[..., [2, 1, 0, 3]]
    bgr = np.ascontiguousarray(bgr)
    if suffix == ".png":
        enc = encoding or "png16"
        if enc not in ("png8", "png16"):
            raise FormatError(f"image encoding: expected png8 or png16 for .png, found {enc!r}")
        scale, dt = (255.0, np.uint8) if enc == "png8" else (65535.0, np.uint16)
        q = np.clip(np.rint(np.clip(bgr, 0.0, 1.0) * scale), 0, scale).astype(dt)
        ok, data = cv2.imencode(".png", q)
    elif suffix == ".exr":
        try:
            ok, data = cv2.imencode(".exr", bgr.astype(np.float32))
        except cv2.error:
            raise FormatError(
                "image: this OpenCV build cannot write .exr (no OpenEXR codec); use .npy for float frames"
            ) from None
    else:
        raise FormatError(f"image: expected a suffix in {IMAGE_SUFFIXES}, found {suffix!r}")
    if not ok:
        raise FormatError(f"image: OpenCV could not encode {suffix}")
    return data.tobytes()


def write_image(
    path: str | os.PathLike, image: torch.Tensor | np.ndarray, encoding: str | None = None
) -> None:
    """Write a float ``(H, W, C)`` image atomically; the format follows the suffix (see module doc)."""
    path = Path(path)
    atomic_write_bytes(path, encode_image(image, path.suffix, encoding))


def read_image(
    path: str | os.PathLike, channels: int | None = None, *, stored: bool = False
) -> torch.Tensor:
    """Read an image as float32 ``(H, W, C)`` in ``[0, 1]`` (RGB order).

    8-bit PNGs are divided by 255, 16-bit by 65535; ``.npy``/``.exr`` are returned as stored.
    ``channels=3`` expands a grey image to RGB; ``channels=1`` keeps only the first channel.
    ``stored``: 8- and 16-bit images keep their stored values as uint8 / uint16 (half or a
    quarter of the float32 memory; :func:`to_unit_float` gives the same float32 values later).
    """
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"image: expected a file at {path}, found none")
    suffix = path.suffix.lower()
    if suffix == ".npy":
        try:
            arr = np.load(path, allow_pickle=False)
        except (ValueError, OSError) as exc:
            raise FormatError(f"{path}: not a readable .npy image ({exc})") from None
        arr = arr.astype(np.float32)
        if arr.ndim == 2:
            arr = arr[..., None]
    elif suffix in (".png", ".exr", ".tif", ".tiff", ".jpg", ".jpeg"):
        try:
            raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        except cv2.error:
            raw = None
        if raw is None:
            raise FormatError(
                f"{path}: OpenCV could not read this image (for .exr it needs OpenEXR support)"
            )
        arr = raw if stored and raw.dtype in (np.uint8, np.uint16) else to_unit_float(raw)
        if arr.ndim == 2:
            arr = arr[..., None]
        elif arr.shape[-1] == 3:
            arr = arr[..., ::-1]
        elif arr.shape[-1] == 4:
            arr = arr[..., [2, 1, 0, 3]]
    else:
        raise FormatError(
            f"{path}: expected an image with suffix .png, .npy, .exr, .tif or .jpg, found {suffix!r}"
        )
    if arr.ndim != 3:
        raise FormatError(f"{path}: expected an (H, W, C) image, found shape {arr.shape}")
    if channels is not None and arr.shape[-1] != channels:
        if arr.shape[-1] == 1 and channels == 3:
            arr = np.repeat(arr, 3, axis=-1)
        elif arr.shape[-1] >= channels:
            arr = arr[..., :channels]
        else:
            raise FormatError(f"{path}: expected {channels} channels, found {arr.shape[-1]}")
    return torch.from_numpy(np.ascontiguousarray(arr))


def image_size(path: str | os.PathLike) -> tuple[int, int, int]:
    """``(height, width, channels)`` of an image file without converting it to float."""
    path = Path(path)
    if path.suffix.lower() == ".npy":
        arr = np.load(path, mmap_mode="r", allow_pickle=False)
        shape = arr.shape
    else:
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise FormatError(f"{path}: OpenCV could not read this image")
        shape = raw.shape
    return int(shape[0]), int(shape[1]), int(shape[2]) if len(shape) == 3 else 1


__all__ = [
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_write_json",
    "atomic_save_npz",
    "encode_ply",
    "write_ply",
    "read_json",
    "encode_image",
    "write_image",
    "read_image",
    "image_size",
    "to_unit_float",
]
