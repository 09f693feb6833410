"""Run a capture plan on devices, resumably: ``torchrecon acquire``.

For each frame of the plan (a plan folder written by ``torchrecon patterns``, or monitor image
specs such as ``black white checker:32``): show its monitor image, wait the settle time, capture
(optionally the mean of a burst), write the frame atomically and update ``capture.json``
atomically, so the folder is a valid (partial) capture after every frame. The frames, their
file names and their indices are exactly those ``torchrecon simulate`` gives the same plan, so
an acquisition on the simulated devices reproduces a simulated capture frame for frame.

Next to ``capture.json`` the file ``acquire.json`` keeps the acquisition's own state (format
``torchrecon.acquire`` version 1): the planned frame records, the devices, settle time and burst,
whether it completed, and the warnings (saturated or dark frames) it printed. ``--resume``
checks that the plan is the same and takes only the frames whose files are not there yet
(frame files are written atomically, so a file that exists is complete).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from tqdm.auto import tqdm

from torchrecon.capture.format import (
    MANIFEST_NAME,
    CameraCalib,
    CaptureManifest,
    FrameRecord,
    MonitorCalib,
    write_frame,
)
from torchrecon.capture.rig import RigCalib
from torchrecon.capture.simulate import (
    MonitorFrame,
    assign_frames,
    monitor_frames_from_specs,
    plan_patterns_of,
    prepare_output,
    select_indices,
    store_monitor_images,
)
from torchrecon.config import check_header
from torchrecon.devices.prompt import ask_terminal
from torchrecon.devices.protocols import Camera, Display, ToFSensor, Turntable
from torchrecon.errors import DeviceError, FormatError, TorchreconError
from torchrecon.fileio import (
    atomic_write_json,
    image_size,
    read_image,
    read_json,
)
from torchrecon.geometry.turntable import TurntableAxis

STATE_NAME = "acquire.json"
STATE_FORMAT = "torchrecon.acquire"
STATE_VERSION = 1
SATURATED_FRACTION = 0.01  # warn when more than this fraction of pixels is at 1
DARK_MAXIMUM = 1.0 / 255.0  # warn when the whole frame stays below this (monitor not black)
ANGLE_TOLERANCE = 0.5 * 3.141592653589793 / 180.0  # a turntable must reach 0.5 degree


@dataclass
class AcquireReport:
    """What an acquisition did: frames taken now, frames found from before, warnings."""

    planned: int
    taken: int
    skipped: int
    warnings: list[str] = field(default_factory=list)
    seconds: float = 0.0


def plan_records(
    mframes: Sequence[MonitorFrame],
    n_cameras: int,
    positions: Sequence[int],
    angles: Sequence[float],
) -> list[tuple[FrameRecord, MonitorFrame]]:
    """The frame records of a plan over views ``cameras x positions x angles``, numbered and
    named exactly as :func:`torchrecon.capture.simulate.simulate_capture` numbers them."""
    views = [(c, p, float(a)) for c in range(n_cameras) for p in positions for a in angles]
    return assign_frames(mframes, views)


def _placeholder_camera(index: int, height: int, width: int) -> CameraCalib:
    f = float(max(width, height))
    K = torch.tensor(
        [[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]],
        dtype=torch.float64,
    )
    return CameraCalib(f"cam{index}", K, torch.eye(4, dtype=torch.float64), width, height)


def _load_monitor_image(
    m: MonitorFrame, shape: tuple[int, int] | None, gamma: float, fallback=None
) -> torch.Tensor:
    if m.spec is not None:
        shape = shape or fallback
        if shape is None:
            raise DeviceError(
                f"acquire: the named monitor image {m.spec!r} needs the monitor size; "
                "give a display that knows it (tk:, sim:) or a --rig file with the monitor"
            )
        return m.load(shape[0], shape[1], gamma)
    if shape is None:
        if m.plan is not None:
            shape = m.plan.shape  # a plan's frame, at the plan's size
        else:
            return read_image(m.image_path, channels=3)
    return m.load(shape[0], shape[1], gamma)


def _state_doc(planned, devices, settle_s, burst, encoding, complete, warnings) -> dict:
    return {
        "format": STATE_FORMAT,
        "version": STATE_VERSION,
        "complete": bool(complete),
        "encoding": encoding,
        "settle_s": float(settle_s),
        "burst": int(burst),
        "devices": devices,
        "planned": [r.to_json() for r in planned],
        "warnings": list(warnings),
    }


def read_state(out: str | os.PathLike) -> dict | None:
    """The ``acquire.json`` of a capture folder, or None where there is none."""
    path = Path(out) / STATE_NAME
    if not path.is_file():
        return None
    doc = read_json(path, "acquisition state")
    check_header(doc, STATE_FORMAT, STATE_VERSION, str(path), "acquisition state")
    return doc


def _frame_ok(path: Path, cam: CameraCalib | None) -> bool:
    if not path.is_file():
        return False
    if cam is None:
        return True
    try:
        h, w, _ = image_size(path)
    except (FormatError, ValueError, OSError):
        return False
    return (h, w) == (cam.height, cam.width)


def frame_warnings(record: FrameRecord, image: torch.Tensor, shown_max: float) -> list[str]:
    """Saturated and dark-frame warnings for one captured ``(H, W, 3)`` image."""
    out = []
    sat = float((image >= 1.0).float().mean())
    if sat > SATURATED_FRACTION:
        out.append(
            f"frame {record.index} ({record.file}): {100 * sat:.1f}% of pixels saturated; "
            "shorten the exposure or lower the gain"
        )
    if float(image.max()) < DARK_MAXIMUM and shown_max > 0:
        out.append(
            f"frame {record.index} ({record.file}): all dark (maximum below 1/255) under a lit "
            "monitor; is the lens covered, the monitor off, or the exposure far too short?"
        )
    return out


@dataclass
class _Session:
    """The state of one acquisition: the devices, the calibration found so far, the frames done.

    ``acquire_capture`` builds it in steps (calibration, plan, output folder) and then runs
    it; each step is a function of its own below.
    """

    out: Path
    cameras: list[Camera]
    display: Display
    turntable: Turntable | None
    cam_calibs: list[CameraCalib | None]
    monitor: MonitorCalib | None
    tt_axis: TurntableAxis | None
    planned_pairs: list[tuple[FrameRecord, MonitorFrame]]
    plan_patterns: dict | None
    monitor_positions: list[int]
    devices: dict
    encoding: str
    settle_s: float
    burst: int
    timeout_s: float | None
    warnings: list[str] = field(default_factory=list)
    done: set[int] = field(default_factory=set)
    extra: dict = field(default_factory=dict)

    @property
    def planned(self) -> list[FrameRecord]:
        return [r for r, _ in self.planned_pairs]

    def manifest_now(self) -> CaptureManifest:
        cams = [
            c if c is not None else _placeholder_camera(i, 1, 1)
            for i, c in enumerate(self.cam_calibs)
        ]
        return CaptureManifest(
            cameras=cams,
            frames=[r for r in self.planned if r.index in self.done],
            monitor=self.monitor,
            turntable=self.tt_axis,
            patterns=self.plan_patterns,
            encoding=self.encoding,
            source="acquire",
            extra=self.extra,
        )

    def display_frame(self, m: MonitorFrame, shape: tuple[int, int] | None) -> torch.Tensor:
        """Show plan frame ``m`` through the display's ``show_frame`` (where it has one) and
        return the image shown."""
        if shape is not None and tuple(shape) != m.plan.shape:
            raise FormatError(
                f"capture plan: its monitor images are {m.plan.n_cols}x{m.plan.n_rows}, the "
                f"monitor has {shape[1]}x{shape[0]} pixels; make the plan for this monitor"
            )
        show_frame = getattr(self.display, "show_frame", None)
        if show_frame is None:  # a user's display with show() only
            image = m.plan.images(int(m.plan_index))
            self.display.show(image, self.timeout_s)
            return image
        return show_frame(m.plan, int(m.plan_index), self.timeout_s)

    def save_state(self, complete: bool) -> None:
        atomic_write_json(
            self.out / STATE_NAME,
            _state_doc(
                self.planned,
                self.devices,
                self.settle_s,
                self.burst,
                self.encoding,
                complete,
                self.warnings,
            ),
        )


def _check_options(cameras: list, burst: int, settle_s: float, timeout_s: float | None) -> None:
    if not cameras:
        raise DeviceError("acquire: expected at least one camera, found none")
    if burst < 1:
        raise TorchreconError(f"acquire: expected --burst >= 1, found {burst}")
    if settle_s < 0 or (timeout_s is not None and timeout_s <= 0):
        raise TorchreconError(
            f"acquire: expected settle >= 0 and timeout > 0, found {settle_s} and {timeout_s}"
        )


def _known_calibration(
    rig: RigCalib, cameras: list[Camera], display: Display, turntable: Turntable | None
) -> tuple[list[CameraCalib | None], MonitorCalib | None, TurntableAxis | None]:
    """What is known before the first frame: the devices' own calibration, overridden by the
    rig file's."""
    monitor = rig.monitor if rig.monitor is not None else display.monitor_calib()
    cam_calibs: list[CameraCalib | None] = []
    for i, cam in enumerate(cameras):
        c = rig.cameras[i] if rig.cameras is not None and i < len(rig.cameras) else None
        cam_calibs.append(c if c is not None else cam.calibration())
    tt_axis = rig.turntable
    if tt_axis is None and turntable is not None:
        tt_axis = turntable.axis()
    return cam_calibs, monitor, tt_axis


def _planned_views(
    plan: Sequence[str],
    encoding: str,
    n_cameras: int,
    monitor: MonitorCalib | None,
    monitor_positions: Sequence[int] | None,
    angles: Sequence[float] | None,
    turntable: Turntable | None,
) -> tuple[list[MonitorFrame], list[tuple[FrameRecord, MonitorFrame]], dict | None, list[int]]:
    """The monitor frames of the plan and its frame records over every camera, monitor
    position and angle."""
    mframes = monitor_frames_from_specs(list(plan), encoding)
    plan_patterns = plan_patterns_of(list(plan))
    n_pos = len(monitor.positions) if monitor is not None else 1
    monitor_positions = select_indices(monitor_positions, n_pos, "monitor positions")
    if angles is None:
        angles = (turntable.default_angles() if turntable is not None else None) or [0.0]
    angles = [float(a) for a in angles]
    if turntable is None and any(abs(a - angles[0]) > 0 for a in angles):
        raise TorchreconError(
            "acquire: several turntable angles need a --turntable (manual: to turn it by hand)"
        )
    pairs = plan_records(mframes, n_cameras, list(monitor_positions), angles)
    return mframes, pairs, plan_patterns, list(monitor_positions)


def _prepare_folder(
    out: Path, planned: list[FrameRecord], encoding: str, resume: bool, overwrite: bool
) -> tuple[list[str], CaptureManifest | None]:
    """Check (``resume``) or clear (``overwrite``) the output folder; returns the warnings and
    the manifest an interrupted run left there."""
    state = read_state(out) if out.is_dir() else None
    warnings: list[str] = []
    old_manifest: CaptureManifest | None = None
    if resume and state is not None:
        if state.get("encoding", encoding) != encoding:
            raise TorchreconError(
                f"acquire --resume: {out} uses encoding {state.get('encoding')}, not {encoding}"
            )
        if state["planned"] != [r.to_json() for r in planned]:
            old = state["planned"]
            new = [r.to_json() for r in planned]
            where = next(
                (i for i, (a, b) in enumerate(zip(old, new)) if a != b), min(len(old), len(new))
            )
            raise TorchreconError(
                f"acquire --resume: {out} was started with another plan or other views "
                f"({len(old)} planned frames there, {len(new)} now; first difference at frame "
                f"{where}); use the same plan and options, or --overwrite to start over"
            )
        warnings = list(state.get("warnings", []))
        if (out / MANIFEST_NAME).is_file():
            old_manifest = CaptureManifest.load(out)
    elif resume and out.is_dir() and any(out.iterdir()):
        raise TorchreconError(
            f"acquire --resume: {out} holds no interrupted acquisition ({STATE_NAME} missing); "
            "pass --overwrite to replace what is there"
        )
    else:
        if state is not None and not overwrite:
            n_done = sum((out / r["file"]).is_file() for r in state["planned"])
            raise TorchreconError(
                f"output {out} holds an acquisition ({n_done} of {len(state['planned'])} frames); "
                "pass --resume to continue it or --overwrite to start over"
            )
        prepare_output(out, overwrite)
        (out / STATE_NAME).unlink(missing_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    return warnings, old_manifest


def _adopt_old_manifest(s: _Session, old: CaptureManifest) -> None:
    """Keep what an interrupted run learned (placeholder camera sizes, calibration)."""
    for i, c in enumerate(s.cam_calibs):
        seen = any(f.camera == i for f in old.frames)
        if c is None and seen and i < len(old.cameras):
            s.cam_calibs[i] = old.cameras[i]
    s.monitor = s.monitor if s.monitor is not None else old.monitor
    s.tt_axis = s.tt_axis if s.tt_axis is not None else old.turntable


def _monitor_shape(s: _Session) -> tuple[tuple[int, int] | None, float, Any]:
    """``(shape, gamma, fallback shape)`` of the images to show; the display must match the
    calibrated monitor."""
    display, monitor = s.display, s.monitor
    if monitor is not None and display.shape is not None:
        if tuple(display.shape) != (monitor.n_rows, monitor.n_cols):
            raise DeviceError(
                f"display {getattr(display, 'name', '?')}: it has {display.shape[1]}x{display.shape[0]} "
                f"pixels, the monitor calibration says {monitor.n_cols}x{monitor.n_rows}; "
                "show on the calibrated screen or recalibrate"
            )
    gamma = monitor.gamma if monitor is not None else 2.2
    fallback = getattr(display, "fallback_shape", None)
    shape = (monitor.n_rows, monitor.n_cols) if monitor is not None else display.shape
    return shape, gamma, fallback


def _take_frame(s: _Session, rec: FrameRecord, say: Callable[[str], None]) -> torch.Tensor:
    """Capture one frame (or the mean of a burst) and check it against the calibration."""
    cam = s.cameras[rec.camera]
    if s.burst > 1:
        img = cam.capture_burst(s.burst, rec, s.timeout_s).to(torch.float32).mean(0)
    else:
        img = cam.capture(rec, s.timeout_s)
    if img.dim() != 3 or img.shape[-1] != 3:
        raise DeviceError(
            f"camera {cam.name}: expected an (H, W, 3) image, found {tuple(img.shape)}"
        )
    if not bool(torch.isfinite(img).all()):
        raise DeviceError(f"camera {cam.name}: frame {rec.index} has NaN/Inf pixels")
    h, w = int(img.shape[0]), int(img.shape[1])
    calib = s.cam_calibs[rec.camera]
    if calib is None:
        s.cam_calibs[rec.camera] = _placeholder_camera(rec.camera, h, w)
        say(
            f"acquire: camera {rec.camera} ({cam.name}) is uncalibrated; capture.json "
            "gets a placeholder K until 'torchrecon calibrate camera' is run"
        )
    elif (h, w) != (calib.height, calib.width):
        raise DeviceError(
            f"camera {cam.name}: frame {rec.index} is {w}x{h}, the calibration "
            f"says {calib.width}x{calib.height}"
        )
    return img


def _run_frames(
    s: _Session,
    ask: Callable[[str, float | None], str],
    human_timeout_s: float | None,
    say: Callable[[str], None],
    sleep: Callable[[float], None],
    bar,
) -> int:
    """Take every frame not done yet, grouped by (monitor position, angle), each monitor image
    shown once; returns the number taken."""
    groups: dict[tuple[int, float], list[tuple[FrameRecord, MonitorFrame]]] = {}
    for rec, m in s.planned_pairs:
        if rec.index not in s.done:
            groups.setdefault((rec.monitor_position, rec.turntable_angle), []).append((rec, m))
    shape, gamma, fallback = _monitor_shape(s)
    taken = 0
    cur_pos: int | None = None
    cur_angle: float | None = None
    for (p, a), items in groups.items():
        if p != cur_pos and (len(s.monitor_positions) > 1 or p != 0):
            if not s.display.move_to_position(p, s.timeout_s):
                ask(
                    f"move the monitor to calibrated position {p}, then press Enter",
                    human_timeout_s,
                )
        cur_pos = p
        if s.turntable is not None and a != cur_angle:
            reached = float(s.turntable.rotate_to(a, s.timeout_s))
            if abs(reached - a) > ANGLE_TOLERANCE:
                raise DeviceError(
                    f"turntable {s.turntable.name}: asked for {a:.4f} rad, it reports {reached:.4f} rad"
                )
            cur_angle = a
        by_image: dict[int, tuple[MonitorFrame, list[FrameRecord]]] = {}
        for rec, m in items:
            by_image.setdefault(id(m), (m, []))[1].append(rec)
        for m, recs in by_image.values():
            if m.plan is not None and m.image_path is None:  # a plan's frame: the display takes
                image = s.display_frame(m, shape)  # the plan (no image file is read)
            else:
                image = _load_monitor_image(m, shape, gamma, fallback)
                s.display.show(image, s.timeout_s)
            if s.settle_s > 0:
                sleep(s.settle_s)
            shown_max = float(image.max())
            for rec in recs:
                img = _take_frame(s, rec, say)
                write_frame(s.out, rec, img.clamp(0.0, 1.0), s.encoding)
                s.done.add(rec.index)
                taken += 1
                s.manifest_now().save(s.out)
                for line in frame_warnings(rec, img, shown_max):
                    s.warnings.append(line)
                    say(line)
                bar.update(1)
    return taken


def acquire_capture(
    plan: Sequence[str],
    out: str | os.PathLike,
    cameras: Sequence[Camera],
    display: Display,
    turntable: Turntable | None = None,
    *,
    rig: RigCalib | None = None,
    monitor_positions: Sequence[int] | None = None,
    angles: Sequence[float] | None = None,
    encoding: str = "png16",
    settle_s: float = 0.0,
    burst: int = 1,
    timeout_s: float | None = None,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool = True,
    device_names: dict | None = None,
    ask: Callable[[str, float | None], str] | None = None,
    human_timeout_s: float | None = 600.0,
    report: Callable[[str], None] | None = None,
    sleep: Callable[[float], None] = time.sleep,
) -> tuple[CaptureManifest, AcquireReport]:
    """Take the frames of ``plan`` with the given devices into the capture folder ``out``.

    Args:
        plan: monitor image specs or one plan folder (as ``torchrecon simulate --patterns``).
        out: the capture folder.
        cameras: :class:`~torchrecon.devices.protocols.Camera` objects; a frame's ``camera``
            field is its position in this list.
        display: the :class:`~torchrecon.devices.protocols.Display` that shows the monitor images.
        turntable: a :class:`~torchrecon.devices.protocols.Turntable` or None (object fixed).
        rig: calibration to write into the manifest (else what the devices report).
        monitor_positions: monitor position indices (default all calibrated positions, or 0).
        angles: turntable angles in radians (default the turntable's ``default_angles()``, or 0).
        encoding: ``png16``, ``png8`` or ``npy``.
        settle_s: seconds to wait after a monitor image is shown before capturing.
        burst: images averaged per frame (noise falls as ``1/sqrt(burst)``).
        timeout_s: the limit of every device wait; None: each device's own (set when it was
            opened: the URI's ``timeout`` option or the session's ``DeviceContext.timeout_s``).
        resume: continue an interrupted acquisition in ``out`` (same plan), taking only
            the frames not yet written.
        overwrite: replace whatever capture ``out`` holds.
        device_names: URIs of the devices, kept in ``acquire.json``.
        ask: ``ask(message, timeout)`` for what a person must do (move the monitor); default
            a terminal prompt.
        report: where warnings go as they happen (default ``tqdm.write``).

    Returns:
        ``(manifest, report)``: the final ``capture.json`` (``source`` = ``"acquire"``) and what
        was done.

    Raises:
        DeviceError: a device failed or timed out (what was taken stays; rerun with ``resume``).
    """
    t0 = time.perf_counter()
    out = Path(out)
    cameras = list(cameras)
    _check_options(cameras, burst, settle_s, timeout_s)
    say = report or tqdm.write
    cam_calibs, monitor, tt_axis = _known_calibration(
        rig or RigCalib(), cameras, display, turntable
    )
    mframes, pairs, plan_patterns, positions = _planned_views(
        plan, encoding, len(cameras), monitor, monitor_positions, angles, turntable
    )
    s = _Session(
        out=out,
        cameras=cameras,
        display=display,
        turntable=turntable,
        cam_calibs=cam_calibs,
        monitor=monitor,
        tt_axis=tt_axis,
        planned_pairs=pairs,
        plan_patterns=plan_patterns,
        monitor_positions=positions,
        devices=device_names
        or {
            "cameras": [getattr(c, "name", "?") for c in cameras],
            "display": getattr(display, "name", "?"),
            "turntable": None if turntable is None else getattr(turntable, "name", "?"),
        },
        encoding=encoding,
        settle_s=settle_s,
        burst=burst,
        timeout_s=timeout_s,
    )
    s.warnings, old_manifest = _prepare_folder(out, s.planned, encoding, resume, overwrite)
    if old_manifest is not None:
        _adopt_old_manifest(s, old_manifest)
    shape, gamma, fallback = _monitor_shape(s)
    s.done = {
        r.index for r in s.planned if resume and _frame_ok(out / r.file, cam_calibs[r.camera])
    }
    skipped = len(s.done)
    # Keep the shown monitor images with the capture (once each), as simulate does.
    store_monitor_images(out, mframes, lambda m: _load_monitor_image(m, shape, gamma, fallback))
    for dev in [*cameras, display, turntable]:
        if dev is not None and hasattr(dev, "manifest_extra"):
            for k, v in dev.manifest_extra().items():
                s.extra.setdefault(k, v)
    s.save_state(False)
    if all(c is not None for c in s.cam_calibs):
        s.manifest_now().save(out)

    bar = tqdm(
        total=len(pairs), initial=skipped, desc="acquire", unit="frame", disable=not progress
    )
    try:
        taken = _run_frames(s, ask or ask_terminal, human_timeout_s, say, sleep, bar)
    except DeviceError as exc:
        s.save_state(False)
        raise DeviceError(
            f"{exc}; {len(s.done)} of {len(pairs)} frames are saved in {out}: fix the device "
            "and rerun with --resume"
        ) from None
    except BaseException:
        s.save_state(False)
        raise
    finally:
        bar.close()

    manifest = s.manifest_now()
    manifest.save(out)
    s.save_state(True)
    return manifest, AcquireReport(len(pairs), taken, skipped, s.warnings, time.perf_counter() - t0)


def acquire_tof(
    sensor: ToFSensor, out: str | os.PathLike, frames: int = 1, timeout_s: float | None = None
):
    """Take ``frames`` ToF frames from ``sensor`` and save their average as one ToFFrame ``.npz``.

    Depth, points and amplitude are averaged per pixel over the frames where the pixel is
    valid (NaN where it never is). Returns the saved :class:`~torchrecon.tof_frame.ToFFrame`
    (amplitude ``(H, W)``, depth ``(H, W)``, points ``(H, W, 3)``, K ``(3, 3)``).
    """
    from torchrecon.tof_frame import ToFFrame

    if frames < 1:
        raise TorchreconError(f"acquire-tof: expected --frames >= 1, found {frames}")
    shots = [sensor.capture(timeout_s) for _ in range(frames)]
    if len({(f.height, f.width) for f in shots}) != 1:
        raise DeviceError(
            f"tof {getattr(sensor, 'name', '?')}: the frames changed size during the burst"
        )
    valid = torch.stack([f.valid for f in shots]).to(torch.float32)  # (N, H, W)
    n = valid.sum(0)
    depth = torch.stack([torch.nan_to_num(f.depth.float(), nan=0.0) for f in shots])
    points = torch.stack([torch.nan_to_num(f.points.float(), nan=0.0) for f in shots])
    nan = torch.tensor(float("nan"))
    mean_depth = torch.where(n > 0, (depth * valid).sum(0) / n.clamp_min(1), nan)
    mean_points = torch.where(
        (n > 0)[..., None], (points * valid[..., None]).sum(0) / n.clamp_min(1)[..., None], nan
    )
    amplitude = torch.stack([f.amplitude.float() for f in shots]).mean(0)
    meta = dict(shots[0].meta)
    meta.update({"frames_averaged": frames, "sensor": getattr(sensor, "name", "?")})
    frame = ToFFrame(amplitude, mean_depth, mean_points, shots[0].K, meta)
    frame.save(out)
    return frame


__all__ = [
    "STATE_NAME",
    "AcquireReport",
    "plan_records",
    "frame_warnings",
    "read_state",
    "acquire_capture",
    "acquire_tof",
]
