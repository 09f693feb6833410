"""``torchrecon import``: a folder of photographs of a plan's frames into a capture folder."""

from __future__ import annotations

import argparse
from pathlib import Path

from torchrecon.cli._args import nonnegative_int, positive_int


def _share(text: str) -> float:
    """An argparse type: a number in [0, 1], else a one-line usage error."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a number in 0..1, found {text!r}")
    return value


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "import",
        help="fill a capture folder from photographs of a plan's frames taken with any camera",
        description=(
            "Make a capture folder from PHOTOS, one photograph per frame of PLAN (the folder "
            "'torchrecon patterns' wrote), so 'torchrecon matte CAPTURE' solves it. Photographs "
            "named as the plan's frames (0003_row0012.png, any image suffix) are matched by "
            "name; otherwise their natural sort order (IMG_9 before IMG_10) is the plan's frame "
            "order. Count, size, bit depth, exposure (saturated pixels per frame) and order "
            "(from the black and white reference frames) are checked before anything is "
            "written (docs/formats.md, 'Importing photographs')."
        ),
    )
    p.add_argument("photos", type=Path, help="folder of photographs (png, tif, jpg, npy, exr)")
    p.add_argument("--plan", type=Path, required=True, help="plan folder (torchrecon patterns)")
    p.add_argument(
        "--rig",
        type=Path,
        help="calibration to record: rig file, calibrated capture or rig/scene YAML "
        "(default: the plan's own)",
    )
    p.add_argument("--out", type=Path, required=True, help="capture folder to write")
    p.add_argument(
        "--response",
        choices=["linear", "srgb"],
        default="linear",
        help="how the photographs encode light (default linear: raw-converted or machine-vision "
        "images; srgb: JPEGs and ordinary camera output)",
    )
    p.add_argument(
        "--white-level",
        type=positive_int,
        help="code value of full scale (e.g. 4095 for 12-bit data stored in 16-bit files)",
    )
    p.add_argument(
        "--camera-index",
        type=nonnegative_int,
        default=0,
        help="calibrated camera that took them (default 0)",
    )
    p.add_argument(
        "--max-clipped",
        type=_share,
        default=0.5,
        help="refuse a frame with more than this share of saturated pixels (default 0.5)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace what OUT holds")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from torchrecon.capture.rig import load_rig_calib
    from torchrecon.config import write_resolved_settings
    from torchrecon.devices.photo_import import ImportSettings, import_photos
    from torchrecon.errors import FormatError

    try:
        cfg = ImportSettings(
            response=args.response,
            white_level=args.white_level,
            camera=args.camera_index,
            max_clipped=args.max_clipped,
        )
    except FormatError as exc:
        raise FormatError(f"import: {exc}") from None
    rig = load_rig_calib(args.rig) if args.rig is not None else None
    man, rep = import_photos(
        args.photos,
        args.plan,
        args.out,
        rig=rig,
        settings=cfg,
        overwrite=args.overwrite,
        progress=not args.quiet,
        report=print if args.quiet else None,
    )
    write_resolved_settings(
        args.out,
        "import",
        {"photos": args.photos, "plan": args.plan, "rig": args.rig, "config": cfg},
    )
    cam = man.cameras[cfg.camera]
    sat = f"; {len(rep.saturated)} frames with saturated pixels" if rep.saturated else ""
    print(
        f"import: {rep.n_frames} photographs of {cam.width}x{cam.height} ({rep.bit_depth}-bit, "
        f"{cfg.response}, matched by {rep.matched_by}){sat} -> {args.out} "
        f"in {rep.seconds:.1f} s; next: torchrecon matte {args.out}"
    )
    return 0
