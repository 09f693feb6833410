"""``torchrecon acquire``: run a capture plan on real (or simulated) devices, resumably."""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Literal

from torchrecon.cli._args import (
    FRAME_ENCODINGS,
    ViewSelection,
    add_monitor_positions_option,
    add_views_option,
    nonnegative_float,
    parse_views,
    positive_float,
    positive_int,
    refuse_existing,
)
from torchrecon.config import Settings, setting


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "acquire",
        help="run a capture plan on cameras, a display and a turntable (resumable)",
        description=(
            "For each frame of PLAN show its monitor image on --display, wait --settle seconds, "
            "capture with --camera (the mean of --burst images), write the frame and update "
            "OUT/capture.json atomically. An interrupted run continues with --resume and takes "
            "only the missing frames. Devices are URIs: sim:SCENE.yaml, replay:DIR, opencv:0, "
            "oak:, tk:1, files:DIR, serial:/dev/ttyUSB0, manual: (docs/rig.md)."
        ),
    )
    p.add_argument(
        "plan",
        nargs="+",
        metavar="PLAN",
        help="a plan folder written by 'torchrecon patterns', or monitor images "
        "(black, white, gray:V, checker[:N], coords, image files)",
    )
    _add_device_options(p)
    p.add_argument("--out", type=Path, required=True, help="capture folder to write")
    p.add_argument(
        "--config",
        type=Path,
        default=None,
        help="rig config YAML (configs/rigs/real_*.yaml): camera, display, turntable, rig, "
        "settle, burst, exposure, gain, timeout, encoding, views (or angles_deg), "
        "monitor_positions; "
        "command-line flags override it",
    )
    p.add_argument(
        "--rig",
        type=Path,
        default=None,
        help="rig file (calibrate writes it) or a calibrated capture to copy calibration from",
    )
    _add_capture_options(p)
    p.add_argument(
        "--resume", action="store_true", help="continue an interrupted acquisition in OUT"
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing capture in OUT")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    _register_acquire_tof(sub)


def _add_device_options(p: argparse.ArgumentParser) -> None:
    """--camera, --display, --turntable: the devices, as URIs."""
    p.add_argument(
        "--camera",
        action="append",
        default=None,
        metavar="URI",
        help="camera URI; repeat for several cameras (frame 'camera' = position in this list)",
    )
    p.add_argument(
        "--display", default=None, metavar="URI", help="display URI (tk:1, files:DIR, sim:...)"
    )
    p.add_argument(
        "--turntable",
        default=None,
        metavar="URI",
        help="turntable URI (serial:..., manual:, sim:...)",
    )


def _add_capture_options(p: argparse.ArgumentParser) -> None:
    """Which views to take and how: positions, views, encoding, settle, burst, exposure,
    gain, timeout."""
    add_monitor_positions_option(p, "default all calibrated")
    add_views_option(
        p,
        None,
        "indices count the turntable's own angles, angles in degrees are visited as given "
        "(default the turntable's angles)",
    )
    p.add_argument(
        "--encoding", choices=FRAME_ENCODINGS, default=None, help="frame encoding (png16)"
    )
    p.add_argument(
        "--settle",
        type=nonnegative_float,
        default=None,
        metavar="S",
        help="seconds between showing an image and capturing (default 0.2; 0 when every camera is sim: or replay:)",
    )
    p.add_argument(
        "--burst", type=positive_int, default=None, metavar="N", help="images averaged per frame"
    )
    p.add_argument(
        "--exposure",
        type=positive_float,
        default=None,
        metavar="S",
        help="set every camera's exposure (seconds)",
    )
    p.add_argument("--gain", type=float, default=None, help="set every camera's gain")
    p.add_argument(
        "--timeout",
        type=positive_float,
        default=None,
        metavar="S",
        help="limit of every device wait (default 10 s)",
    )


def _register_acquire_tof(sub: argparse._SubParsersAction) -> None:
    t = sub.add_parser(
        "acquire-tof",
        help="take one (averaged) frame from a ToF sensor",
        description="Take --frames frames from SENSOR (oak-tof:, replay:DIR) and save their "
        "per-pixel average as a ToF frame (.npz, docs/tof.md) for 'torchrecon tof'.",
    )
    t.add_argument("sensor", metavar="URI", help="ToF sensor URI, e.g. oak-tof:")
    t.add_argument("--out", type=Path, required=True, help="ToF frame file to write (.npz)")
    t.add_argument("--frames", type=positive_int, default=1, help="frames averaged (default 1)")
    t.add_argument(
        "--timeout", type=positive_float, default=10.0, metavar="S", help="limit of each wait"
    )
    t.add_argument("--overwrite", action="store_true", help="replace an existing file")
    t.set_defaults(func=run_tof)


def run_tof(args: argparse.Namespace) -> int:
    from torchrecon.capture.acquire import acquire_tof
    from torchrecon.devices.base import DeviceContext, open_tof

    if args.out.exists() and not args.overwrite:
        refuse_existing(args.out, [args.out])
    sensor = open_tof(args.sensor, DeviceContext(timeout_s=args.timeout))
    try:
        frame = acquire_tof(sensor, args.out, args.frames)
    finally:
        sensor.close()
    print(
        f"acquire-tof: {frame.width}x{frame.height}, {int(frame.valid.sum())} valid pixels, "
        f"{args.frames} frame(s) averaged -> {args.out}"
    )
    return 0


@dataclass
class AcquireSettings(Settings):
    """A rig config file of ``acquire --config`` (``configs/rigs/real_*.yaml``); every field is
    optional, and a command-line flag overrides it."""

    field_word: ClassVar[str] = "key"

    camera: str | list[str] | None = setting(None, "camera URI, or a list of them")
    display: str | None = setting(None, "display URI")
    turntable: str | None = setting(None, "turntable URI")
    rig: str | None = setting(None, "rig file or calibrated capture (relative to the working dir)")
    settle: float | None = setting(None, "seconds between showing an image and capturing", min=0)
    burst: int | None = setting(None, "images averaged per frame", min=1)
    exposure: float | None = setting(None, "every camera's exposure (seconds)", gt=0)
    gain: float | None = setting(None, "every camera's gain", min=0)
    timeout: float | None = setting(None, "seconds, limit of every device wait", gt=0)
    encoding: Literal["png16", "png8", "npy"] | None = setting(None, "frame encoding")
    views: str | None = setting(None, "turntable views, as --views takes them ('0:360:30deg')")
    angles_deg: list[float] | None = setting(None, "turntable angles (degrees; or use views)")
    monitor_positions: list[int] | None = setting(None, "monitor position indices", min=0)


CONFIG_KEYS = {
    "camera": "camera",
    "display": "display",
    "turntable": "turntable",
    "rig": "rig",
    "settle": "settle",
    "burst": "burst",
    "exposure": "exposure",
    "gain": "gain",
    "timeout": "timeout",
    "encoding": "encoding",
    "views": "views",
    "angles_deg": "views",
    "monitor_positions": "monitor_positions",
}
DEFAULTS = {"burst": 1, "timeout": 10.0, "encoding": "png16"}  # settle: see run()


def apply_config(args: argparse.Namespace) -> None:
    """Fill the options not given on the command line from ``--config``, then the defaults."""
    from torchrecon.errors import FormatError

    cfg = AcquireSettings()
    if args.config is not None:
        if not args.config.is_file():
            raise FormatError(
                f"acquire --config: expected a YAML file at {args.config}, found none"
            )
        cfg = AcquireSettings.from_yaml(args.config)
    for key, attr in CONFIG_KEYS.items():
        value = getattr(cfg, key)
        if getattr(args, attr) is not None or value is None:
            continue
        if key == "camera" and isinstance(value, str):
            value = [value]
        elif key == "angles_deg":
            value = ViewSelection(tuple(float(a) for a in value), f"{value} (angles_deg)")
        elif key == "views":
            value = parse_views(str(value))
        elif key == "rig":
            value = Path(value)
        setattr(args, attr, value)
    for attr, value in DEFAULTS.items():
        if getattr(args, attr) is None:
            setattr(args, attr, value)
    if not args.camera or not args.display:
        raise FormatError(
            "acquire: expected --camera and --display (or a --config that names them)"
        )


def _view_angles(views: ViewSelection | None, turntable, uri: str | None) -> list[float] | None:
    """The turntable angles (radians) ``--views`` names; None: the turntable's own."""
    if views is None or views.is_all:
        return None
    known = (turntable.default_angles() if turntable is not None else None) or []
    if not known:
        return views.angles_rad()  # indices are refused: there are no angles to count
    out = []
    for item in views.items:
        if isinstance(item, int):
            one = ViewSelection((item,), views.text).resolve(known, f"turntable {uri}")[0]
            out.append(float(known[one]))
        else:
            out.append(math.radians(item))
    return out


def run(args: argparse.Namespace) -> int:
    from torchrecon.capture.acquire import acquire_capture
    from torchrecon.capture.rig import load_rig_calib
    from torchrecon.config import write_resolved_settings
    from torchrecon.devices.base import DeviceContext, open_camera, open_display, open_turntable

    apply_config(args)
    t0 = time.perf_counter()
    settle = args.settle
    if settle is None:  # nothing to wait for on simulated or replayed cameras
        settle = 0.0 if all(u.startswith(("sim:", "replay:")) for u in args.camera) else 0.2
    context = DeviceContext(timeout_s=args.timeout)
    rig = load_rig_calib(args.rig)
    opened = []
    try:
        cameras = []
        for uri in args.camera:
            cam = open_camera(uri, context)
            opened.append(cam)
            cameras.append(cam)
            if args.exposure is not None:
                cam.set_exposure(args.exposure)
            if args.gain is not None:
                cam.set_gain(args.gain)
        display = open_display(args.display, context)
        opened.append(display)
        turntable = None
        if args.turntable:
            turntable = open_turntable(args.turntable, context)
            opened.append(turntable)
        angles = _view_angles(args.views, turntable, args.turntable)
        try:
            manifest, report = acquire_capture(
                args.plan,
                args.out,
                cameras,
                display,
                turntable,
                rig=rig,
                monitor_positions=args.monitor_positions,
                angles=angles,
                encoding=args.encoding,
                settle_s=settle,
                burst=args.burst,
                resume=args.resume,
                overwrite=args.overwrite,
                progress=not args.quiet,
                device_names={
                    "cameras": list(args.camera),
                    "display": args.display,
                    "turntable": args.turntable,
                },
            )
        except KeyboardInterrupt:
            print(
                f"torchrecon acquire: interrupted; the frames taken are saved in {args.out}, "
                "continue with the same command and --resume",
                file=sys.stderr,
            )
            return 130
    finally:
        for dev in reversed(opened):
            try:
                dev.close()
            except Exception:  # closing must not hide the real error
                pass
    write_resolved_settings(
        args.out,
        "acquire",
        {k: getattr(args, k) for k in ("plan", "camera", "display", "turntable", "config", "rig",
                                       "monitor_positions", "encoding", "settle",
                                       "burst", "exposure", "gain", "timeout", "resume")}
        | {"settle_used": settle, "views": None if args.views is None else args.views.text},
    )  # fmt: skip
    cam = manifest.cameras[0]
    print(
        f"acquire: {len(manifest.frames)} frames of {cam.width}x{cam.height} -> {args.out} "
        f"({report.taken} taken, {report.skipped} already there, {len(report.warnings)} warnings, "
        f"{time.perf_counter() - t0:.1f} s)"
    )
    return 0
