"""``torchrecon composite``: render a matte in front of a new monitor image."""

from __future__ import annotations

import argparse
import time
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "composite",
        help="composite a matte over a new background (the photo the camera would take)",
        description=(
            "Show BACKGROUND on the monitor through the matte: OUT = F + rho * W_row W_col B per "
            "pixel and channel. BACKGROUND is an image of display values (it is resized to the "
            "monitor's resolution when it differs, area interpolation)."
        ),
    )
    p.add_argument("matte", type=Path, help="matte file (.npz) from 'torchrecon matte'")
    p.add_argument("background", type=Path, help="background image (PNG, display values)")
    p.add_argument("--out", type=Path, required=True, help="output image (.png 16-bit or .npy)")
    p.add_argument("--encoding", choices=["png16", "png8"], default="png16", help="PNG bit depth")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import cv2
    import torch
    from tqdm.auto import tqdm

    from torchrecon.errors import TorchreconError
    from torchrecon.fileio import read_image, write_image
    from torchrecon.matting.matte import Matte

    if args.out.exists() and not args.overwrite:
        raise TorchreconError(f"output {args.out} exists; pass --overwrite to replace it")
    t0 = time.perf_counter()
    m = Matte.load(args.matte)
    bg = read_image(args.background, channels=3)
    resized = ""
    if tuple(bg.shape[:2]) != (m.n_rows, m.n_cols):
        resized = f" (resized from {bg.shape[1]}x{bg.shape[0]})"
        bg = torch.from_numpy(
            cv2.resize(bg.numpy(), (m.n_cols, m.n_rows), interpolation=cv2.INTER_AREA)
        ).reshape(m.n_rows, m.n_cols, -1)
    h, w, c = m.shape
    bar = tqdm(total=h, desc="composite", unit="row", disable=args.quiet)
    rows = max(1, (1 << 16) // (w * c))
    parts = []
    light = bg.clamp(0, 1) ** float(m.gamma)
    for a in range(0, h, rows):
        sub = Matte(
            m.F[a : a + rows], m.rho[a : a + rows], m.row_idx[a : a + rows],
            m.row_w[a : a + rows], m.col_idx[a : a + rows], m.col_w[a : a + rows],
            m.valid[a : a + rows], m.flags[a : a + rows], m.residual[a : a + rows],
            m.n_rows, m.n_cols, m.gamma,
        )  # fmt: skip
        parts.append(sub.composite_linear(light).clamp(0, 1))
        bar.update(parts[-1].shape[0])
    bar.close()
    img = torch.cat(parts)
    write_image(args.out, img, args.encoding if args.out.suffix.lower() == ".png" else None)
    inv = int((~m.valid.all(-1)).sum())
    print(
        f"composite: {w}x{h} image over a {m.n_cols}x{m.n_rows} background{resized}; "
        f"{inv} invalid pixels composited from their solved weights; "
        f"{time.perf_counter() - t0:.1f} s -> {args.out}"
    )
    return 0
