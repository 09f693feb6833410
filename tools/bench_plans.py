"""Cost of capture plans and of importing photographs: prints a table, writes JSON.

Rows:

- ``patterns`` for a plan of ``--images`` frames on the benchmark monitor (1024x1024, from
  ``configs/scenes/sphere_640.yaml``): capture.json only (the default) and with
  ``--write-images`` (the PNGs every plan folder held before), seconds and bytes;
- a monitor image made from the plan on the fly (what a display is given), per image;
- ``torchrecon import`` of as many 640x480 16-bit photographs: synthetic photographs of the
  monitor seen directly (each camera pixel one monitor pixel, ambient 0.02, gain 0.8, noise
  sigma 0.005, seeded), so the order checks see real patterns; seconds and peak memory.

Usage::

    python tools/bench_plans.py [--images 320] [--json runs/bench_plans.json]
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]


def _size(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def main(argv: list[str] | None = None) -> int:
    from torchrecon.capture.format import CaptureManifest
    from torchrecon.capture.monitor_images import PlanImages
    from torchrecon.capture.rig import load_rig_calib
    from torchrecon.cli.patterns import write_plan_folder
    from torchrecon.devices.photo_import import import_photos
    from torchrecon.fileio import write_image
    from torchrecon.matting.plan import make_plan

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=320)
    ap.add_argument("--rig", type=Path, default=ROOT / "configs/scenes/sphere_640.yaml")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--keep", type=Path, default=None, help="work here and keep the files")
    args = ap.parse_args(argv)

    work = Path(args.keep or tempfile.mkdtemp(prefix="bench_plans_"))
    rows: list[tuple[str, float, str]] = []
    rig = load_rig_calib(args.rig)
    mon, cam = rig.monitor, rig.cameras[0]
    plan = make_plan(mon.n_rows, mon.n_cols, args.images, seed=0)

    t0 = time.perf_counter()
    write_plan_folder(rig, plan, work / "plan", overwrite=True, progress=False)
    rows.append(("patterns, capture.json only (s)", time.perf_counter() - t0, "default"))
    rows.append(("  plan folder (MB)", _size(work / "plan") / 1e6, ""))
    t0 = time.perf_counter()
    write_plan_folder(
        rig, plan, work / "plan_png", overwrite=True, progress=False, write_images=True
    )
    rows.append(("patterns --write-images (s)", time.perf_counter() - t0, "before: the only way"))
    rows.append(("  plan folder (MB)", _size(work / "plan_png") / 1e6, ""))

    images = PlanImages.from_manifest(CaptureManifest.load(work / "plan"))
    t0 = time.perf_counter()
    n_probe = min(16, len(images))
    for i in range(n_probe):
        images.images(i)
    rows.append(
        (
            "monitor image from the plan, per image (ms)",
            1e3 * (time.perf_counter() - t0) / n_probe,
            "on the fly",
        )
    )

    # synthetic photographs: the camera sees the monitor directly
    photos = work / "photos"
    shutil.rmtree(photos, ignore_errors=True)
    photos.mkdir(parents=True)
    rr = (torch.arange(cam.height) * (mon.n_rows - 1) // max(cam.height - 1, 1)).long()
    cc = (torch.arange(cam.width) * (mon.n_cols - 1) // max(cam.width - 1, 1)).long()
    g = torch.Generator().manual_seed(0)
    t0 = time.perf_counter()
    for k in range(len(images)):
        shown = images.images(k)[rr][:, cc]  # (H, W, 3) display values
        light = shown.clamp(0, 1) ** images.gamma
        photo = 0.02 + 0.8 * light + 0.005 * torch.randn(light.shape, generator=g)
        write_image(photos / f"IMG_{k + 1}.png", photo.clamp(0, 1), "png16")
    make_s = time.perf_counter() - t0

    t0 = time.perf_counter()
    import_photos(photos, work / "plan", work / "capture", overwrite=True, progress=False)
    rows.append(
        (
            f"import {len(images)} photographs {cam.width}x{cam.height} 16-bit (s)",
            time.perf_counter() - t0,
            f"(made in {make_s:.1f} s)",
        )
    )
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    rows.append(("  peak memory of this process (MB)", peak, ""))

    width = max(len(r[0]) for r in rows)
    for name, value, note in rows:
        print(f"{name:<{width}}  {value:10.2f}  {note}")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"images": args.images, "rows": rows}, indent=1))
    if args.keep is None:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
