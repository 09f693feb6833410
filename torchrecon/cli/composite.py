"""``torchrecon composite``: render a matte in front of a new monitor image."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import torch

NAMED_BACKGROUNDS = ("natural[:SEED]", "black", "white", "gray:V", "checker[:N]", "coords")
FITS = ("crop", "pad", "stretch")


def named_background(spec: str, n_rows: int, n_cols: int, gamma: float) -> torch.Tensor | None:
    """The background a name gives, ``(n_rows, n_cols, 3)`` display values; None if not a name."""
    from torchrecon.capture.monitor_images import is_named, named_monitor_image
    from torchrecon.errors import FormatError

    name, _, arg = spec.partition(":")
    if name == "natural":
        from torchrecon.eval.image import natural_background

        try:
            seed = int(arg) if arg else 0
        except ValueError:
            raise FormatError(
                f"background {spec!r}: expected natural:SEED with an integer SEED"
            ) from None
        return natural_background(n_rows, n_cols, seed=seed)
    if is_named(spec):
        return named_monitor_image(spec, n_rows, n_cols, gamma)
    return None


def fit_image(img: torch.Tensor, n_rows: int, n_cols: int, fit: str) -> tuple[torch.Tensor, str]:
    """``img`` ``(h, w, C)`` fitted to ``(n_rows, n_cols, C)`` by ``fit`` (crop, pad, stretch).

    Returns the fitted image and a note of what was done ("" where nothing was).
    """
    import cv2
    import torch

    h, w = int(img.shape[0]), int(img.shape[1])
    if (h, w) == (n_rows, n_cols):
        return img, ""

    def scale(a: torch.Tensor, rows: int, cols: int) -> torch.Tensor:
        out = cv2.resize(a.contiguous().numpy(), (cols, rows), interpolation=cv2.INTER_AREA)
        return torch.from_numpy(out).reshape(rows, cols, -1).to(a.dtype)

    # the image's box of the monitor's aspect (crop) and the monitor's box of the image's (pad)
    crop_h, crop_w = min(h, round(w * n_rows / n_cols)), min(w, round(h * n_cols / n_rows))
    same_aspect = (crop_h, crop_w) == (h, w)
    if fit == "stretch" or same_aspect:
        how = "stretched" if not same_aspect else "scaled (same aspect ratio)"
        return scale(img, n_rows, n_cols), f"{how} from {w}x{h} to {n_cols}x{n_rows}"
    if fit == "crop":
        a, b = (h - crop_h) // 2, (w - crop_w) // 2
        out = scale(img[a : a + crop_h, b : b + crop_w], n_rows, n_cols)
        return out, (
            f"centre-cropped from {w}x{h} to {crop_w}x{crop_h} (the monitor's aspect ratio), "
            f"then scaled to {n_cols}x{n_rows}; --fit pad or stretch to keep all of it"
        )
    if fit == "pad":
        s = min(n_rows / h, n_cols / w)
        rows, cols = max(1, min(n_rows, round(h * s))), max(1, min(n_cols, round(w * s)))
        out = torch.zeros(n_rows, n_cols, img.shape[2], dtype=img.dtype)
        a, b = (n_rows - rows) // 2, (n_cols - cols) // 2
        out[a : a + rows, b : b + cols] = scale(img, rows, cols)
        return out, (
            f"scaled from {w}x{h} to {cols}x{rows} and padded with black to {n_cols}x{n_rows}"
        )
    from torchrecon.errors import FormatError

    raise FormatError(f"fit: expected one of {', '.join(FITS)}, found {fit!r}")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "composite",
        help="composite a matte over a new background (the photo the camera would take)",
        description=(
            "Show BACKGROUND on the monitor through the matte: OUT = F + rho * W_row W_col B per "
            "pixel and channel. BACKGROUND is an image file of display values or a named "
            "background rendered at the matte's monitor size: natural[:SEED] (a procedural "
            "natural-looking image), black, white, gray:V, checker[:N], coords. An image file of "
            "another size is fitted to the monitor by --fit (area interpolation) and the line "
            "printed at the end says what was done."
        ),
    )
    p.add_argument("matte", type=Path, help="matte file (.npz) from 'torchrecon matte'")
    p.add_argument(
        "background",
        help="background: an image file (PNG, display values) or a name: "
        + ", ".join(NAMED_BACKGROUNDS),
    )
    p.add_argument(
        "--fit",
        choices=FITS,
        default="crop",
        help="an image of another aspect ratio: crop (default: centre-crop to the monitor's "
        "aspect, then scale), pad (scale to fit inside, black borders) or stretch (scale each "
        "axis on its own)",
    )
    p.add_argument("--out", type=Path, required=True, help="output image (.png 16-bit or .npy)")
    p.add_argument("--encoding", choices=["png16", "png8"], default="png16", help="PNG bit depth")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import torch
    from tqdm.auto import tqdm

    from torchrecon.cli._args import refuse_existing
    from torchrecon.errors import TorchreconError
    from torchrecon.fileio import read_image, write_image
    from torchrecon.matting.matte import Matte
    from torchrecon.matting.patterns import emitted

    if args.out.exists() and not args.overwrite:
        refuse_existing(args.out, [args.out])
    t0 = time.perf_counter()
    m = Matte.load(args.matte)
    bg = named_background(str(args.background), m.n_rows, m.n_cols, float(m.gamma))
    if bg is not None:
        what = f"the named background {args.background!r}"
    else:
        path = Path(args.background)
        if not path.is_file():
            raise TorchreconError(
                f"background {args.background!r}: expected an image file or a name "
                f"({', '.join(NAMED_BACKGROUNDS)}), found neither"
            )
        bg, note = fit_image(read_image(path, channels=3), m.n_rows, m.n_cols, args.fit)
        what = f"{path}" + (f" ({note})" if note else "")
    h, w, c = m.shape
    bar = tqdm(total=h, desc="composite", unit="row", disable=args.quiet)
    rows = max(1, (1 << 16) // (w * c))
    parts = []
    light = emitted(bg, m.gamma)
    for a in range(0, h, rows):
        sub = m.rows(a, a + rows)
        parts.append(sub.composite_linear(light).clamp(0, 1))
        bar.update(parts[-1].shape[0])
    bar.close()
    img = torch.cat(parts)
    write_image(args.out, img, args.encoding if args.out.suffix.lower() == ".png" else None)
    inv = int((~m.valid.all(-1)).sum())
    print(
        f"composite: {w}x{h} image over {what} on the {m.n_cols}x{m.n_rows} monitor; "
        f"{inv} invalid pixels composited from their solved weights; "
        f"{time.perf_counter() - t0:.1f} s -> {args.out}"
    )
    return 0
