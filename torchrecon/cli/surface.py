"""``torchrecon surface``: both surfaces and the IOR of a transparent object from two views.

Inputs, either

- two correspondence files (``front.npz back.npz``, format ``torchrecon.RayCorrespondences``),
  or one folder holding ``front.npz`` and ``back.npz``; or
- four matte files ``FRONT_NEAR FRONT_FAR BACK_NEAR BACK_FAR`` with ``--capture DIR``, whose
  ``capture.json`` gives the camera, the two monitor positions and the turntable;
  ``--views`` names the front and back views (default: the views the mattes record).

Writes ``surface.npz``, ``summary.json``, ``front.ply``, ``back.ply``, ``points.ply`` and
``settings.json`` (the resolved settings) into ``--out``.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import replace
from pathlib import Path

import torch

from torchrecon.cli._args import (
    VIEWS_HELP,
    ViewSelection,
    add_overrides_option,
    nonnegative_float,
    nonnegative_int,
    parse_views,
    positive_float,
    positive_int,
)
from torchrecon.config import (
    deep_merge,
    load_yaml_mapping,
    parse_overrides,
    write_resolved_settings,
)
from torchrecon.errors import FormatError, ShapeError

DEFAULT_VIEWS = "0deg,180deg"


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "surface",
        help="reconstruct front and back surfaces and the IOR (position-normal consistency)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("inputs", nargs="+", metavar="CORRESPONDENCES_OR_MATTES")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--capture", help="capture folder (calibration) when the inputs are mattes")
    p.add_argument(
        "--views",
        type=parse_views,
        default=None,
        metavar="VIEWS",
        help=f"the front and back views of the four mattes, two of: {VIEWS_HELP}; default the "
        f"views the mattes record, else {DEFAULT_VIEWS}",
    )
    p.add_argument("--camera", type=int, default=0, help="camera index in the capture (mattes)")
    p.add_argument("--config", help="YAML/JSON file of PNCConfig fields")
    add_overrides_option(p, "PNCConfig", "smooth_weight=1e-4")
    p.add_argument("--ior-init", type=float, help="starting refractive index")
    p.add_argument("--fixed-ior", action="store_true", help="keep the IOR at --ior-init")
    p.add_argument(
        "--init",
        type=_init_choice,
        metavar="{inflate,slab,prior:CHECKPOINT}",
        help="initial surfaces: inflate, slab, or prior:CHECKPOINT (a train-prior checkpoint)",
    )
    p.add_argument("--smooth", type=nonnegative_float, help="smoothness weight lambda")
    p.add_argument(
        "--denoise",
        type=nonnegative_int,
        help="window of the incident-ray denoising fit (default 7; 0 = off, for exact data)",
    )
    p.add_argument("--scale", type=positive_float, default=1.0, help="scale every iteration count")
    p.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    p.add_argument("--threads", type=positive_int, help="torch CPU threads")
    p.add_argument("--overwrite", action="store_true", help="replace an existing result")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--report", action="store_true", help="write report.html into --out")
    p.set_defaults(func=run)


def _init_choice(text: str) -> str:
    """An argparse type: ``inflate``, ``slab`` or ``prior:CHECKPOINT``."""
    if text in ("inflate", "slab") or (text.startswith("prior:") and len(text) > 6):
        return text
    raise argparse.ArgumentTypeError(f"expected inflate, slab or prior:CHECKPOINT, found {text!r}")


def _load_config(args):
    """The PNC settings: the ``--config`` file (or the defaults), ``--set`` overrides, then the
    dedicated flags; all checked by :meth:`PNCConfig.from_dict`."""
    from torchrecon.surface.pnc import PNCConfig

    overrides = parse_overrides(args.overrides)
    if args.config and not Path(args.config).is_file():
        raise FileNotFoundError(f"{args.config}: no such config file")
    where = str(args.config) if args.config else "surface settings"
    d = load_yaml_mapping(args.config, "PNC config") if args.config else {}
    if overrides:
        PNCConfig.check_overrides(overrides)
        d = deep_merge(d, overrides)
    flags = {
        "ior_init": args.ior_init,
        "init": None if (args.init or "").startswith("prior:") else args.init,
        "smooth_weight": args.smooth,
        "denoise_window": args.denoise,
    }
    d.update({k: v for k, v in flags.items() if v is not None})
    if args.fixed_ior:
        d.update(estimate_ior=False, search_ior=0.0)
    cfg = PNCConfig.from_dict(d, where)
    if args.scale != 1.0:
        cfg = replace(
            cfg,
            iters=tuple(max(1, round(i * args.scale)) for i in cfg.iters),
            lbfgs_iters=tuple(round(i * args.scale) for i in cfg.lbfgs_iters),
        )
    return cfg


def _views_from_inputs(args, dtype):
    from torchrecon.surface.correspondences import RayCorrespondences

    ins = [Path(x) for x in args.inputs]
    if len(ins) == 1 and ins[0].is_dir():
        ins = [ins[0] / "front.npz", ins[0] / "back.npz"]
    if len(ins) == 2:
        if args.views is not None:
            raise FormatError(
                "surface --views: names the views of four matte inputs; correspondence files "
                "already hold their view"
            )
        return [RayCorrespondences.load(p, dtype=dtype) for p in ins]
    if len(ins) == 4:
        if not args.capture:
            raise FormatError(
                "surface: expected --capture CAPTURE (the calibration) with four matte inputs"
            )
        return _views_from_mattes(ins, Path(args.capture), args, dtype)
    raise FormatError(
        f"surface: expected two correspondence files, one folder with front.npz and back.npz, "
        f"or four mattes; found {len(ins)} inputs"
    )


def _views_from_mattes(ins, capture_dir, args, dtype):
    from torchrecon.capture.format import CaptureManifest, view_angles
    from torchrecon.matting.matte import Matte
    from torchrecon.surface.from_capture import correspondences_from_capture

    man = CaptureManifest.load(capture_dir)
    mattes = [Matte.load(p) for p in ins]
    angles = view_angles(man.frames)
    views = args.views
    if views is None:  # the views the mattes were solved for, else the front and the back
        rec = [(m.meta.get("view") or {}).get("turntable_angle") for m in mattes]
        if rec[0] is not None and rec[2] is not None:
            views = ViewSelection((math.degrees(rec[0]), math.degrees(rec[2])), "(from the mattes)")
        else:
            views = parse_views(DEFAULT_VIEWS)
    idx = views.resolve(angles, f"capture {capture_dir}")
    if len(idx) != 2 or idx[0] == idx[1]:
        raise FormatError(
            f"surface --views {views.text}: expected two different views (front, back) for the "
            f"four mattes, found {len(idx)} ({idx})"
        )
    by_view = {(v, p): mattes[2 * k + j] for k, v in enumerate(idx) for j, p in enumerate((0, 1))}
    return correspondences_from_capture(man, by_view, idx, camera=args.camera, dtype=dtype)


def run(args) -> int:
    from tqdm import tqdm

    from torchrecon.surface.pnc import reconstruct

    out = Path(args.out)
    if (out / "surface.npz").exists() and not args.overwrite:
        raise FileExistsError(f"{out / 'surface.npz'} exists (use --overwrite to replace it)")
    if args.threads:
        torch.set_num_threads(args.threads)
    dtype = getattr(torch, args.dtype)
    cfg = _load_config(args)
    views = _views_from_inputs(args, dtype)
    for k, v in enumerate(views):
        if v.n_valid == 0:
            raise ShapeError(f"{args.inputs[min(k, len(args.inputs) - 1)]}: no valid pixels")
    total = sum(cfg.iters) + sum(cfg.lbfgs_iters or ())
    bar = tqdm(total=total, desc="surface", unit="it", disable=args.quiet, leave=False)

    def progress(rec: dict) -> None:
        bar.update(1)
        bar.set_postfix(E=f"{rec['energy']:.3g}", ior=f"{rec['ior']:.4f}", lvl=rec["level"])

    init_depths = None
    if (args.init or "").startswith("prior:"):  # the prior only changes where PNC starts
        from torchrecon.prior import prior_depths

        init_depths = prior_depths(args.init[len("prior:") :], views)
    try:
        res = reconstruct(views, cfg, progress=progress, init_depths=init_depths)
    finally:
        bar.close()
    res.save(out)
    write_resolved_settings(
        out,
        "surface",
        {"inputs": args.inputs, "capture": args.capture,
         "views": None if args.views is None else args.views.text,
         "camera": args.camera, "dtype": args.dtype, "init": args.init, "config": cfg},
    )  # fmt: skip
    s = res.summary()
    solved = "+".join(str(n) for n in s["solved_pixels"])
    valid_in = "+".join(str(c.get("valid_in", 0)) for c in s["counts"])
    masked = {}
    for c in s["counts"]:
        for k in ("nan", "short_baseline", "ray_gap", "no_screen_point", "masked_back"):
            masked[k] = masked.get(k, 0) + int(c.get(k, 0))
    print(
        f"surface: ior {s['ior']:.4f}, energy {s['energy']:.3g}, solved {solved} of {valid_in} "
        f"valid px, masked {json.dumps(masked)}, {s['elapsed_s']:.1f} s -> {out}"
    )
    if args.report:
        from torchrecon.report.commands import write_surface_report

        print(f"surface: report -> {write_surface_report(out, res, out / 'settings.json')}")
    return 0
