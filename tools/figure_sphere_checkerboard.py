"""Render the glass sphere against a checkerboard monitor (docs/images/sphere_checkerboard.png).

The monitor shows a black/white checkerboard whose white squares are tinted red in the top-left
quadrant and green in the top-right one, so the inversion by the sphere (a ball lens) is
visible: inside the sphere the board appears magnified and upside down (red and green at the
bottom, swapped left-right), and a dark rim surrounds it where strongly bent rays miss the
monitor.

    python tools/figure_sphere_checkerboard.py --out docs/images/sphere_checkerboard.png
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from torchrecon.sim import load_scene

ROOT = Path(__file__).resolve().parents[1]


def checkerboard(n_rows: int, n_cols: int, squares: int = 16) -> torch.Tensor:
    """(n_rows, n_cols, 3) display values: a checkerboard with tinted top quadrants."""
    r = torch.arange(n_rows)[:, None]
    c = torch.arange(n_cols)[None, :]
    white = (((r * squares) // n_rows + (c * squares) // n_cols) % 2 == 0).float()
    img = white[..., None].expand(n_rows, n_cols, 3).clone()
    top = r < n_rows // 2
    left = c < n_cols // 2
    tint_red = torch.tensor([1.0, 0.15, 0.15])
    tint_green = torch.tensor([0.15, 1.0, 0.15])
    img = torch.where((top & left)[..., None], img * tint_red, img)
    img = torch.where((top & ~left)[..., None], img * tint_green, img)
    return img


def _write_png(path: Path, bgr: np.ndarray) -> None:
    ok, buf = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    if not ok:
        raise RuntimeError(f"could not encode {path}")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    with os.fdopen(fd, "wb") as fh:
        fh.write(buf.tobytes())
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "docs" / "images" / "sphere_checkerboard.png"))
    ap.add_argument("--width", type=int, default=480)
    ap.add_argument("--height", type=int, default=360)
    ap.add_argument("--supersample", type=int, default=3)
    args = ap.parse_args(argv)
    torch.set_num_threads(2)
    scene = load_scene(
        ROOT / "configs" / "scenes" / "sphere.yaml",
        overrides={
            "rig": {"camera": {"width": args.width, "height": args.height}},
            "supersample": args.supersample,
        },
    )
    t0 = time.perf_counter()
    result = scene.trace()
    m = result.monitor
    img = result.render(checkerboard(m.n_rows, m.n_cols))
    dt = time.perf_counter() - t0
    display = (img.clamp(0, 1) ** (1 / 2.2) * 255 + 0.5).to(torch.uint8).numpy()
    out = Path(args.out)
    _write_png(out, display[..., ::-1])
    info = {
        "out": str(out),
        "size": [args.width, args.height],
        "samples_per_pixel": args.supersample**2,
        "seconds": round(dt, 2),
        "bytes": out.stat().st_size,
        "object_pixels": int(result.hit.sum()),
        "dark_rim_pixels": int((result.hit & (result.rho().amax(-1) == 0)).sum()),
    }
    print(json.dumps(info))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
