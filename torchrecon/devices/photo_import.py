"""Photographs taken with any camera and capture software, into a capture folder:
``torchrecon import PHOTOS --plan PLAN --out CAPTURE``.

The plan folder (``torchrecon patterns``) says which monitor image each frame shows; the user
shows them with a program of their own (``patterns --write-images`` writes them as PNGs), takes
one photograph per frame, and puts the photographs in one folder. Which photograph is which
frame:

- **by name**, when the photographs carry the plan's frame names (``0003_row0012.png``: the
  stem of the frame's ``file`` in the plan, any image suffix, case ignored): every frame must
  have its photograph;
- **else by order**: the photographs in natural sort order (``IMG_9`` before ``IMG_10``; case
  ignored) are the plan's frames in frame order; their number must be the plan's.

Validated before anything is written, each failure one line naming the photograph:

- count (by order) or missing/extra names (by name);
- one size and one bit depth for the whole folder (8-bit, 16-bit or float), and the size of the
  calibrated camera;
- not the plan's monitor images themselves (a folder of the images to show, not photographs of
  them: they have the monitor's size and equal the plan's images);
- exposure: the share of pixels at the maximum code value (saturated) is counted per frame; more
  than ``warn_saturated`` (1 %) is a warning, more than ``max_clipped`` (50 %) is refused; a
  folder of 16-bit files whose brightest value is below 1/8 of the range is a warning (12-bit
  data in 16-bit files: give ``white_level``);
- order, from the plan's reference frames: under the all-black and all-white monitor a camera
  pixel sees the least and the most light of any frame, so the white photograph must be brighter
  than the black one where the monitor lights the scene, and every other photograph must lie
  between them there (the coded patterns emit between none and all of white). A photograph
  outside that range at more than ``max_out_of_range`` (20 %) of the lit pixels is refused: the
  photographs are in another order, or the exposure changed during the capture. The order of
  two coded frames among themselves is not checked here (their residual flags it in the matte).

Saturated pixels stay at 1.0 in the capture, so ``torchrecon matte`` flags them
(``FLAG_SATURATED``) rather than solving them wrong.
"""

from __future__ import annotations

import os
import re
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import torch

from torchrecon.capture.format import MANIFEST_NAME, CaptureManifest, FrameRecord
from torchrecon.capture.monitor_images import PLAN_SCHEME, PlanImages
from torchrecon.capture.rig import RigCalib
from torchrecon.capture.simulate import prepare_output
from torchrecon.config import Settings, setting
from torchrecon.errors import FormatError, TorchreconError
from torchrecon.fileio import atomic_write_bytes, to_unit_float, write_image

PHOTO_SUFFIXES = (".png", ".tif", ".tiff", ".jpg", ".jpeg", ".npy", ".exr")
LIT_CONTRAST = 0.05  # white - black above this (linear units of full scale): the monitor lights it


@dataclass
class ImportSettings(Settings):
    """How ``torchrecon import`` reads and checks the photographs (``settings.json`` records
    it)."""

    response: Literal["linear", "srgb"] = setting(
        "linear", "how the photographs encode light: linear (raw-converted, machine vision) or srgb"
    )
    white_level: int | None = setting(
        None, "code value of full scale (e.g. 4095 for 12-bit data in 16-bit files)", min=1
    )
    camera: int = setting(0, "which calibrated camera took the photographs", min=0)
    warn_saturated: float = setting(
        0.01, "warn when more than this share of a frame's pixels is saturated", min=0, max=1
    )
    max_clipped: float = setting(
        0.5, "refuse a frame with more than this share of pixels saturated", min=0, max=1
    )
    max_out_of_range: float = setting(
        0.2,
        "refuse a photograph outside black..white at more than this share of the lit pixels",
        min=0,
        max=1,
    )
    tolerance: float = setting(
        0.03, "noise allowance of the order check (linear units of full scale)", min=0
    )


@dataclass
class ImportReport:
    """What an import found: how photographs were matched, their depth, the warnings."""

    n_frames: int
    matched_by: str  # "name" or "order"
    bit_depth: str  # "8", "16" or "float"
    saturated: dict[int, float] = field(default_factory=dict)  # frame index -> share > warn
    warnings: list[str] = field(default_factory=list)
    seconds: float = 0.0


def natural_key(name: str) -> list:
    """Sort key: digit runs compare as numbers, the rest case-insensitively (``IMG_9 < IMG_10``)."""
    return [int(p) if p.isdigit() else p.lower() for p in re.split(r"(\d+)", name)]


def list_photos(folder: str | os.PathLike) -> list[Path]:
    """The image files of ``folder`` (not hidden, suffix in :data:`PHOTO_SUFFIXES`), naturally
    sorted."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FormatError(f"photos: expected a folder of photographs at {folder}, found none")
    files = [
        p
        for p in folder.iterdir()
        if p.is_file() and not p.name.startswith(".") and p.suffix.lower() in PHOTO_SUFFIXES
    ]
    return sorted(files, key=lambda p: natural_key(p.name))


def match_photos(
    photos: list[Path], frames: list[FrameRecord], where: str
) -> tuple[list[Path], str]:
    """One photograph per frame, by name where the photographs carry the frames' names, else by
    natural order; returns ``(photo per frame, "name" | "order")``."""
    stems = {Path(f.file).stem.lower(): i for i, f in enumerate(frames)}
    by_stem: dict[str, Path] = {}
    for p in photos:
        key = p.stem.lower()
        if key in by_stem:
            raise FormatError(
                f"{where}: {by_stem[key].name} and {p.name} are the same frame's name"
            )
        by_stem[key] = p
    named = [k for k in by_stem if k in stems]
    if named:
        missing = [Path(f.file).stem for f in frames if Path(f.file).stem.lower() not in by_stem]
        extra = [by_stem[k].name for k in by_stem if k not in stems]
        if missing or extra:
            what = []
            if missing:
                more = f" and {len(missing) - 4} more" if len(missing) > 4 else ""
                what.append(
                    f"{len(missing)} frames have no photograph ({', '.join(missing[:4])}{more})"
                )
            if extra:
                more = f" and {len(extra) - 4} more" if len(extra) > 4 else ""
                what.append(
                    f"{len(extra)} photographs are no frame of the plan ({', '.join(extra[:4])}{more})"
                )
            raise FormatError(
                f"{where}: photographs named as the plan's frames, but {'; '.join(what)}"
            )
        return [by_stem[Path(f.file).stem.lower()] for f in frames], "name"
    if len(photos) != len(frames):
        raise FormatError(
            f"{where}: expected {len(frames)} photographs (one per frame of the plan, in natural "
            f"order, or named as its frames), found {len(photos)}"
        )
    return list(photos), "order"


def _read_raw(path: Path) -> np.ndarray:
    """The file's pixels as stored, ``(H, W, C)`` (C in 1, 3; RGB order)."""
    import cv2

    if path.suffix.lower() == ".npy":
        try:
            arr = np.load(path, allow_pickle=False)
        except (ValueError, OSError) as exc:
            raise FormatError(f"photo {path}: not a readable .npy image ({exc})") from None
    else:
        arr = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if arr is None:
            raise FormatError(f"photo {path}: OpenCV could not read this image")
        if arr.ndim == 3 and arr.shape[-1] in (3, 4):
            arr = arr[..., [2, 1, 0]]
    if arr.ndim == 2:
        arr = arr[..., None]
    if arr.ndim != 3 or arr.shape[-1] not in (1, 3, 4):
        raise FormatError(f"photo {path}: expected an (H, W[, C]) image, found shape {arr.shape}")
    return arr[..., :3]


def _depth(arr: np.ndarray) -> str:
    if arr.dtype == np.uint8:
        return "8"
    if arr.dtype == np.uint16:
        return "16"
    if arr.dtype in (np.float32, np.float64, np.float16):
        return "float"
    return str(arr.dtype)


class _Reader:
    """Reads photographs as linear float ``(H, W, 3)`` tensors, saturation counted per file."""

    def __init__(self, cfg: ImportSettings):
        self.cfg = cfg

    def full_scale(self, arr: np.ndarray) -> float:
        if self.cfg.white_level is not None:
            return float(self.cfg.white_level)
        return {np.dtype(np.uint8): 255.0, np.dtype(np.uint16): 65535.0}.get(arr.dtype, 1.0)

    def saturated(self, arr: np.ndarray) -> float:
        """Share of pixels with a channel at full scale."""
        code = self.full_scale(arr)
        if arr.dtype.kind == "u" and code > np.iinfo(arr.dtype).max:
            return 0.0
        return float(np.count_nonzero((arr >= code).any(-1))) / float(arr.shape[0] * arr.shape[1])

    def grey(self, arr: np.ndarray, pixels: np.ndarray) -> np.ndarray:
        """Linear light averaged over the channels at flat pixel indices ``pixels``: ``(P,)``."""
        x = arr.reshape(-1, arr.shape[-1])[pixels].astype(np.float32) / self.full_scale(arr)
        x = np.clip(x, 0.0, 1.0)
        if self.cfg.response == "srgb":
            x = np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)
        if x.shape[-1] == 1:
            return x[:, 0]
        return (x[:, 0] + x[:, 1] + x[:, 2]) / np.float32(3.0)  # fast, unlike mean(-1)

    def linear(self, arr: np.ndarray) -> tuple[torch.Tensor, float]:
        """``(image (H, W, 3) float32 linear in [0, 1], share of pixels saturated)``."""
        scale = self.full_scale(arr)
        x = torch.from_numpy(np.ascontiguousarray(arr).astype(np.float32)) / scale
        sat = float((x >= 1.0).any(-1).float().mean())
        x = x.clamp(0.0, 1.0)
        if x.shape[-1] == 1:
            x = x.expand(*x.shape[:2], 3)
        if self.cfg.response == "srgb":
            from torchrecon.devices.opencv import srgb_to_linear

            x = srgb_to_linear(x)
        return x.contiguous(), sat


def _frame_name(rec: FrameRecord) -> str:
    pat = rec.pattern or {}
    kind = pat.get("kind", "?")
    if kind in ("row", "col"):
        return f"frame {rec.index} ({kind} t={pat.get('t')})"
    if kind == "gray":
        return f"frame {rec.index} (gray {pat.get('level')})"
    if kind == "named":
        return f"frame {rec.index} ({pat.get('spec')})"
    return f"frame {rec.index} ({kind})"


def _reference_positions(frames: list[FrameRecord]) -> tuple[int | None, int | None]:
    def kind(f: FrameRecord) -> str | None:
        pat = f.pattern or {}
        return pat.get("spec") if pat.get("kind") == "named" else pat.get("kind")

    black = next((i for i, f in enumerate(frames) if kind(f) == "black"), None)
    white = next((i for i, f in enumerate(frames) if kind(f) == "white"), None)
    return black, white


def _check_not_monitor_images(
    photos: list[Path], raw0: np.ndarray, images: PlanImages | None, where: str
) -> None:
    """Refuse a folder of the plan's own monitor images (they have the monitor's size and equal
    the plan's images of their frames)."""
    if images is None or tuple(raw0.shape[:2]) != images.shape:
        return
    coded = [i for i, f in enumerate(images.frames) if (f or {}).get("kind") in ("row", "col")]
    probe = (coded or list(range(len(images))))[:3]
    for i in probe:
        shown = torch.from_numpy(to_unit_float(np.ascontiguousarray(_read_raw(photos[i]))))
        if shown.shape[-1] == 1:
            shown = shown.expand(*shown.shape[:2], 3)
        if tuple(shown.shape) != (*images.shape, 3):
            return
        if float((shown - images.images(i)).abs().max()) > 1.0 / 255 + 1e-6:
            return
    raise FormatError(
        f"{where}: these are the plan's monitor images, not photographs of them "
        f"({photos[probe[0]].name} equals the image its frame shows, pixel for pixel); show them "
        "on the monitor and photograph each"
    )


def import_photos(
    photos: str | os.PathLike,
    plan: str | os.PathLike,
    out: str | os.PathLike,
    *,
    rig: RigCalib | None = None,
    settings: ImportSettings | None = None,
    overwrite: bool = False,
    progress: bool = True,
    report=None,
) -> tuple[CaptureManifest, ImportReport]:
    """Fill the capture folder ``out`` from a folder of photographs of ``plan``'s frames.

    Args:
        photos: the folder of photographs (see the module doc for the naming rule).
        plan: the plan folder (or its capture.json) written by ``torchrecon patterns``.
        out: the capture folder to write (frames + capture.json, ``source: "import"``).
        rig: the calibration to record (default: the plan's own cameras, monitor, turntable).
        settings: :class:`ImportSettings` (response, white level, camera, thresholds).
        overwrite: replace what ``out`` holds.
        progress: show a progress bar.
        report: where warnings go as they are found (default ``tqdm.write``).

    Returns:
        ``(manifest, report)``. Frames are copied byte for byte where the photographs are linear
        PNGs at full scale; otherwise decoded and written as 16-bit PNGs (float photographs as
        ``.npy``).

    Raises:
        FormatError: one line naming the photograph (see the module doc); nothing is written.
    """
    from tqdm.auto import tqdm

    t0 = time.perf_counter()
    cfg = settings or ImportSettings()
    say = report or tqdm.write
    photos, out = Path(photos), Path(out)
    plan_root = Path(plan).parent if Path(plan).name == MANIFEST_NAME else Path(plan)
    where = f"photos {photos}"
    if not (plan_root / MANIFEST_NAME).is_file():
        raise FormatError(
            f"--plan {plan}: expected a plan folder with capture.json (torchrecon patterns), found none"
        )
    pman = CaptureManifest.load(plan_root)
    if not pman.frames:
        raise FormatError(f"--plan {plan}: the plan has no frames")
    rig = rig or RigCalib(cameras=pman.cameras, monitor=pman.monitor, turntable=pman.turntable)
    cams = rig.cameras or pman.cameras
    if cfg.camera >= len(cams):
        raise TorchreconError(
            f"import: expected a camera index in 0..{len(cams) - 1}, found {cfg.camera}"
        )
    cam = cams[cfg.camera]
    mon = rig.monitor if rig.monitor is not None else pman.monitor
    if (
        mon is not None
        and pman.monitor is not None
        and (mon.n_rows, mon.n_cols)
        != (
            pman.monitor.n_rows,
            pman.monitor.n_cols,
        )
    ):
        raise TorchreconError(
            f"import --rig: its monitor has {mon.n_cols}x{mon.n_rows} pixels, the plan was made "
            f"for {pman.monitor.n_cols}x{pman.monitor.n_rows}"
        )
    images = None
    if pman.patterns is not None and pman.patterns.get("scheme") == PLAN_SCHEME:
        images = PlanImages.from_manifest(pman, str(plan_root / MANIFEST_NAME))
    files, matched_by = match_photos(list_photos(photos), list(pman.frames), where)
    reader = _Reader(cfg)

    # ---- pass 1: sizes, depths, monitor images, exposure, order (nothing written yet)
    raw0 = _read_raw(files[0])
    _check_not_monitor_images(files, raw0, images, where)
    depth0, shape0 = _depth(raw0), raw0.shape[:2]
    if depth0 not in ("8", "16", "float"):
        raise FormatError(
            f"{where}: {files[0].name}: expected 8-bit, 16-bit or float pixels, found {depth0}"
        )
    if tuple(shape0) != (cam.height, cam.width):
        raise FormatError(
            f"{where}: the photographs are {shape0[1]}x{shape0[0]}, the calibrated camera "
            f"'{cam.name}' is {cam.width}x{cam.height}; photograph at the calibrated size (or "
            "calibrate the camera at this size)"
        )
    recs = pman.frames
    b_pos, w_pos = _reference_positions(recs)
    lit_idx = b_lit = w_lit = tol = None
    if b_pos is not None and w_pos is not None:
        every = np.arange(int(shape0[0]) * int(shape0[1]))
        b = reader.grey(_read_raw(files[b_pos]), every)
        w = reader.grey(_read_raw(files[w_pos]), every)
        lit, reversed_ = (w - b) > LIT_CONTRAST, (b - w) > LIT_CONTRAST
        n_lit, n_rev = int(lit.sum()), int(reversed_.sum())
        if n_lit < max(1, n_rev) or n_lit < 0.002 * lit.size:
            raise FormatError(
                f"{where}: {files[w_pos].name} ({_frame_name(recs[w_pos])}) should be the "
                f"brightest photograph and {files[b_pos].name} ({_frame_name(recs[b_pos])}) the "
                f"darkest, but the white one is brighter at {100 * n_lit / lit.size:.1f}% "
                f"of the pixels and darker at {100 * n_rev / lit.size:.1f}%: the "
                "photographs are not in the plan's order (or the monitor was off)"
            )
        lit_idx = np.flatnonzero(lit)
        b_lit, w_lit = b[lit_idx], w[lit_idx]
        tol = cfg.tolerance + 0.05 * (w_lit - b_lit)
    rep = ImportReport(len(recs), matched_by, depth0)
    peak = 0.0
    bar = tqdm(total=2 * len(recs), desc="import: checking", unit="photo", disable=not progress)
    gray_means: list[tuple[float, float, int]] = []
    for i, (rec, path) in enumerate(zip(recs, files)):
        raw = _read_raw(path)
        if _depth(raw) != depth0:
            raise FormatError(
                f"{where}: {path.name} has {_depth(raw)}-bit pixels, {files[0].name} "
                f"{depth0}-bit: one bit depth for the whole capture"
            )
        if raw.shape[:2] != shape0:
            raise FormatError(
                f"{where}: {path.name} is {raw.shape[1]}x{raw.shape[0]}, {files[0].name} "
                f"{shape0[1]}x{shape0[0]}: one size for the whole capture"
            )
        if depth0 != "float":
            peak = max(peak, float(raw.max()))
        sat = reader.saturated(raw)
        if sat > cfg.max_clipped:
            raise FormatError(
                f"{where}: {path.name} ({_frame_name(rec)}) is {100 * sat:.0f}% clipped (pixels at "
                f"full scale); shorten the exposure or lower the gain and retake the capture"
            )
        if sat > cfg.warn_saturated:
            rep.saturated[rec.index] = sat
            line = (
                f"{path.name} ({_frame_name(rec)}): {100 * sat:.1f}% of pixels saturated "
                "(flagged in the matte); shorten the exposure"
            )
            rep.warnings.append(line)
            say(line)
        if lit_idx is not None and i not in (b_pos, w_pos):
            v = reader.grey(raw, lit_idx)
            share = float(np.count_nonzero((v < b_lit - tol) | (v > w_lit + tol))) / lit_idx.size
            if share > cfg.max_out_of_range:
                raise FormatError(
                    f"{where}: {path.name} ({_frame_name(rec)}) is darker than the black or "
                    f"brighter than the white photograph at {100 * share:.0f}% of the pixels the "
                    "monitor lights: the photographs are not in the plan's order, or the "
                    "exposure changed during the capture (switch auto exposure off)"
                )
            if (rec.pattern or {}).get("kind") == "gray":
                rel = float(((v - b_lit) / (w_lit - b_lit)).mean())
                gray_means.append((float((rec.pattern or {})["level"]), rel, i))
        bar.update(1)
    gray_means.sort()
    for (l0, m0, i0), (l1, m1, i1) in zip(gray_means, gray_means[1:]):
        if m1 <= m0:
            raise FormatError(
                f"{where}: {files[i1].name} (grey {l1:g}) is no brighter than {files[i0].name} "
                f"(grey {l0:g}): the photographs are not in the plan's order"
            )
    if depth0 == "16" and cfg.white_level is None and peak < 65535 / 8:
        line = (
            f"{where}: the brightest value of the 16-bit photographs is {int(peak)} of 65535: "
            "if the camera stores 12- or 14-bit data unscaled, pass --white-level 4095 (or 16383)"
        )
        rep.warnings.append(line)
        say(line)

    # ---- pass 2: write the capture
    prepare_output(out, overwrite)
    copy = cfg.response == "linear" and cfg.white_level is None and depth0 in ("8", "16")
    encoding = (
        {"8": "png8", "16": "png16"}[depth0] if copy else ("npy" if depth0 == "float" else "png16")
    )
    records = []
    bar.set_description_str("import: writing")
    try:
        for rec, path in zip(recs, files):
            suffix = ".npy" if encoding == "npy" else ".png"
            file = str(Path(rec.file).with_suffix(suffix))
            if copy and path.suffix.lower() == ".png":
                atomic_write_bytes(out / file, path.read_bytes())
            else:
                img, _ = reader.linear(_read_raw(path))
                write_image(out / file, img, encoding if suffix == ".png" else None)
            records.append(
                FrameRecord(
                    index=rec.index,
                    file=file,
                    camera=cfg.camera,
                    monitor_position=rec.monitor_position,
                    turntable_angle=rec.turntable_angle,
                    pattern=rec.pattern,
                )
            )
            bar.update(1)
    except BaseException:
        shutil.rmtree(out / "frames", ignore_errors=True)
        raise
    finally:
        bar.close()
    manifest = CaptureManifest(
        cameras=list(cams),
        frames=records,
        monitor=mon,
        turntable=rig.turntable if rig.turntable is not None else pman.turntable,
        patterns=pman.patterns,
        encoding=encoding,
        source="import",
        extra={
            "import": {
                "photos": str(photos),
                "matched_by": matched_by,
                "bit_depth": depth0,
                "response": cfg.response,
                "white_level": cfg.white_level,
                "copied": copy,
                "saturated": {str(k): round(v, 6) for k, v in rep.saturated.items()},
                "photo_files": [p.name for p in files],
            }
        },
    )
    manifest.save(out)
    rep.seconds = time.perf_counter() - t0
    return manifest, rep


__all__ = [
    "PHOTO_SUFFIXES",
    "ImportSettings",
    "ImportReport",
    "natural_key",
    "list_photos",
    "match_photos",
    "import_photos",
]
