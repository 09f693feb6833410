"""``torchrecon matte``: solve the environment matte of a capture folder."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from torchrecon.cli._args import positive_int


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
        default=None,
        help="cs/greedy: greedy group-sparse (default); fista: L1 by FISTA (slow); "
        "dft: full-sampling baseline (needs a --full plan)",
    )
    p.add_argument("--out", type=Path, required=True, help="matte file to write (.npz)")
    p.add_argument(
        "--width", type=positive_int, default=None, help="adjacent lines per group window (5)"
    )
    p.add_argument("--groups", type=positive_int, default=None, help="windows per pixel (2)")
    p.add_argument(
        "--chunk", type=positive_int, default=None, help="pixel-channels per chunk (49152)"
    )
    p.add_argument(
        "--config", type=Path, default=None, help="YAML file of MattingConfig fields (docs)"
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a MattingConfig field, e.g. --set residual_factor=8 (VALUE is YAML)",
    )
    p.add_argument("--camera", type=int, default=None, help="view: camera index")
    p.add_argument("--monitor-position", type=int, default=None, help="view: monitor position")
    p.add_argument("--angle", type=float, default=None, help="view: turntable angle (rad)")
    p.add_argument("--threads", type=positive_int, default=None, help="torch CPU threads")
    p.add_argument("--overwrite", action="store_true", help="replace an existing matte")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def settings_name(matte_path: Path) -> str:
    """The resolved-settings file written next to a matte: ``NAME.settings.json``."""
    return f"{matte_path.stem}.settings.json"


def matting_config(args: argparse.Namespace):
    """The :class:`MattingConfig` of a run: ``--config`` (or the defaults), then ``--set``,
    then the flags given; all checked by the settings layer."""
    from torchrecon.config import parse_overrides
    from torchrecon.matting.config import MattingConfig

    cfg = MattingConfig.from_yaml(args.config, parse_overrides(args.overrides))
    flags = {"solver": args.solver, "width": args.width, "groups": args.groups, "chunk": args.chunk}
    given = {k: v for k, v in flags.items() if v is not None}
    return cfg.replace(**given) if given else cfg


def run(args: argparse.Namespace) -> int:
    import torch
    from tqdm.auto import tqdm

    from torchrecon.config import write_resolved_settings
    from torchrecon.errors import TorchreconError
    from torchrecon.matting.matte import extract_matte

    out = args.out if args.out.suffix == ".npz" else args.out.with_name(args.out.name + ".npz")
    if out.exists() and not args.overwrite:
        raise TorchreconError(f"output {out} exists; pass --overwrite to replace it")
    cfg = matting_config(args)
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
        m = extract_matte(args.capture, cfg, view=view, progress=bar)
    finally:
        bar.close()
    path = m.save(out)
    write_resolved_settings(
        out.parent,
        "matte",
        {"capture": args.capture, "out": path, "view": view, "threads": args.threads,
         "config": cfg},
        name=settings_name(path),
    )  # fmt: skip
    s = m.summary()
    el = time.perf_counter() - t0
    gamma = m.meta.get("gamma_estimated")
    gtxt = f", gamma estimated {gamma:.3f} (calibrated {m.gamma:.3f})" if gamma else ""
    print(
        f"matte: solved {s['solved']} of {s['pixels']} pixels x {m.shape[2]} channels "
        f"({cfg.solver}, {m.meta['n_images']} images); invalid {s['invalid']} "
        f"(dark {s['dark']}, saturated {s['saturated']}, residual {s['residual_flagged']}); "
        f"mean residual {s['mean_residual']:.4f}; {el:.1f} s (solve {m.meta['solve_seconds']:.1f} s)"
        f"{gtxt} -> {path}"
    )
    return 0
