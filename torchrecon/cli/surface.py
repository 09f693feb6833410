"""``torchrecon surface``: both surfaces and the IOR of a transparent object from two views.

Inputs, either

- two correspondence files (``front.npz back.npz``, format ``torchrecon.RayCorrespondences``),
  or one folder holding ``front.npz`` and ``back.npz``; or
- four matte files ``FRONT_NEAR FRONT_FAR BACK_NEAR BACK_FAR`` with ``--capture DIR``, whose
  ``capture.json`` gives the camera, the two monitor positions and the turntable.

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

from torchrecon.cli._args import nonnegative_float, nonnegative_int, positive_float, positive_int
from torchrecon.config import (
    deep_merge,
    load_yaml_mapping,
    parse_overrides,
    write_resolved_settings,
)
from torchrecon.errors import FormatError, ShapeError
from torchrecon.geometry.transforms import rotation_about_axis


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
        "--angles",
        type=float,
        nargs=2,
        default=(0.0, math.pi),
        help="turntable angles of the front and back mattes (radians; default 0 and pi)",
    )
    p.add_argument("--camera", type=int, default=0, help="camera index in the capture (mattes)")
    p.add_argument("--config", help="YAML/JSON file of PNCConfig fields")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a PNCConfig field, e.g. --set smooth_weight=1e-4 (VALUE is YAML); repeatable",
    )
    p.add_argument("--ior-init", type=float, help="starting refractive index")
    p.add_argument("--fixed-ior", action="store_true", help="keep the IOR at --ior-init")
    p.add_argument("--init", choices=("inflate", "slab"), help="initial surfaces")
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
    p.set_defaults(func=run)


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
        "init": args.init,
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
    from torchrecon.capture.format import CaptureManifest
    from torchrecon.geometry.cameras import PinholeCamera
    from torchrecon.matting.matte import Matte
    from torchrecon.surface.correspondences import RayCorrespondences

    man = CaptureManifest.load(capture_dir)
    if man.monitor is None or len(man.monitor.positions) < 2:
        raise FormatError(f"{capture_dir}: expected a monitor with two positions in capture.json")
    if not 0 <= args.camera < len(man.cameras):
        raise FormatError(f"--camera: expected 0..{len(man.cameras) - 1}, found {args.camera}")
    cc = man.cameras[args.camera]
    cam = PinholeCamera(
        torch.as_tensor(cc.K, dtype=dtype), torch.as_tensor(cc.T_world_cam, dtype=dtype),
        cc.width, cc.height,
    )  # fmt: skip
    tt = man.turntable or {}
    axp = torch.as_tensor(tt.get("axis_point", [0.0, 0.0, 0.0]), dtype=dtype)
    axd = torch.as_tensor(tt.get("axis_dir", [0.0, 0.0, 1.0]), dtype=dtype)
    axd = axd / axd.norm()
    views = []
    for k, angle in enumerate(args.angles):
        m_near, m_far = Matte.load(ins[2 * k]), Matte.load(ins[2 * k + 1])
        T_obj_world = rotation_about_axis(axp, axd, -angle)
        views.append(
            RayCorrespondences.from_mattes(
                m_near,
                m_far,
                cam,
                man.monitor,
                man.monitor.positions[0],
                man.monitor.positions[1],
                T_obj_world=T_obj_world,
                turntable_angle=angle,
                axis_point=axp,
                axis_dir=axd,
            )  # fmt: skip
        )
    return views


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

    try:
        res = reconstruct(views, cfg, progress=progress)
    finally:
        bar.close()
    res.save(out)
    write_resolved_settings(
        out,
        "surface",
        {"inputs": args.inputs, "capture": args.capture, "angles": args.angles,
         "camera": args.camera, "dtype": args.dtype, "config": cfg},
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
    return 0
