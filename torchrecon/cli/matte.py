"""``torchrecon matte``: solve the environment matte of a capture folder."""

from __future__ import annotations

import argparse
import time
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "matte",
        help="solve the environment matte (F, rho, W_row, W_col) of a capture",
        description=(
            "Read CAPTURE (capture.json + frames, with the plan written by 'torchrecon patterns'), "
            "check its frames against the plan, solve every pixel and colour channel and write "
            "the matte (docs/formats-matting.md)."
        ),
    )
    p.add_argument("capture", type=Path, help="capture folder")
    p.add_argument(
        "--solver",
        choices=["cs", "greedy", "fista", "dft"],
        default="cs",
        help="cs/greedy: greedy group-sparse (default); fista: L1 by FISTA (slow); "
        "dft: full-sampling baseline (needs a --full plan)",
    )
    p.add_argument("--out", type=Path, required=True, help="matte file to write (.npz)")
    p.add_argument("--width", type=int, default=5, help="adjacent lines per group window")
    p.add_argument("--groups", type=int, default=2, help="windows per pixel")
    p.add_argument("--chunk", type=int, default=49152, help="pixel-channels per chunk")
    p.add_argument("--camera", type=int, default=None, help="view: camera index")
    p.add_argument("--monitor-position", type=int, default=None, help="view: monitor position")
    p.add_argument("--angle", type=float, default=None, help="view: turntable angle (rad)")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--overwrite", action="store_true", help="replace an existing matte")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import torch
    from tqdm.auto import tqdm

    from torchrecon.errors import TorchreconError
    from torchrecon.matting.matte import extract_matte

    out = args.out if args.out.suffix == ".npz" else args.out.with_name(args.out.name + ".npz")
    if out.exists() and not args.overwrite:
        raise TorchreconError(f"output {out} exists; pass --overwrite to replace it")
    if args.threads:
        torch.set_num_threads(args.threads)
    view = None
    if args.camera is not None or args.monitor_position is not None or args.angle is not None:
        view = {
            "camera": args.camera or 0,
            "monitor_position": args.monitor_position or 0,
            "turntable_angle": args.angle or 0.0,
        }
    t0 = time.perf_counter()
    bar = tqdm(desc="matte", unit="px", unit_scale=True, disable=args.quiet)
    try:
        m = extract_matte(
            args.capture,
            args.solver,
            view=view,
            progress=bar,
            width=args.width,
            groups=args.groups,
            chunk=args.chunk,
        )
    finally:
        bar.close()
    path = m.save(out)
    s = m.summary()
    el = time.perf_counter() - t0
    gamma = m.meta.get("gamma_estimated")
    gtxt = f", gamma estimated {gamma:.3f} (calibrated {m.gamma:.3f})" if gamma else ""
    print(
        f"matte: solved {s['solved']} of {s['pixels']} pixels x {m.shape[2]} channels "
        f"({args.solver}, {m.meta['n_images']} images); invalid {s['invalid']} "
        f"(dark {s['dark']}, saturated {s['saturated']}, residual {s['residual_flagged']}); "
        f"mean residual {s['mean_residual']:.4f}; {el:.1f} s (solve {m.meta['solve_seconds']:.1f} s)"
        f"{gtxt} -> {path}"
    )
    return 0
