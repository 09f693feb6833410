"""``torchrecon patterns``: write the capture.json (and, on request, the monitor images) of a
matting capture plan."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from torchrecon.capture.rig import RigCalib

from torchrecon.cli._args import FRAME_ENCODINGS, nonnegative_int, positive_float, positive_int


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "patterns",
        help="write the capture plan (capture.json; --write-images: the monitor PNGs) of an environment matte",
        description=(
            "Make a seeded frequency(+phase) capture plan for the rig's monitor and write a "
            "capture.json that lists, frame by frame, the pattern shown and the file its "
            "photograph must get (docs/formats-matting.md). The plan defines every monitor "
            "image: 'acquire' and 'simulate' render them on the fly; --write-images also writes "
            "them as PNGs (monitor resolution, gamma pre-compensated) for another program to "
            "show. Fill the frames in with any camera ('torchrecon acquire PLAN ...', or your "
            "own software and 'torchrecon import PHOTOS --plan PLAN') or renderer "
            "('torchrecon simulate SCENE --patterns PLAN') and solve with 'torchrecon matte'."
        ),
    )
    p.add_argument(
        "--rig",
        type=Path,
        required=True,
        help="rig file (calibrate writes it), a calibrated capture, or a rig/scene YAML (cameras + monitor)",
    )
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument(
        "--images", type=positive_int, help="total photographs M (black/white/grey included)"
    )
    g.add_argument("--full", action="store_true", help="every frame of both periods (DFT baseline)")
    p.add_argument("--out", type=Path, required=True, help="plan folder to write")
    p.add_argument(
        "--regions",
        type=positive_int,
        default=4,
        help="phase regions per axis (1 = no phase; default 4)",
    )
    p.add_argument("--xi", type=positive_float, default=0.5, help="pattern amplitude (default 0.5)")
    p.add_argument("--seed", type=int, default=0, help="seed of the frame subsets Omega")
    p.add_argument(
        "--gray", type=nonnegative_int, default=0, help="grey-ramp frames for a gamma check"
    )
    p.add_argument(
        "--bits",
        type=int,
        choices=[8, 16],
        default=8,
        help="monitor image bit depth (default 8: what a normal monitor displays)",
    )
    p.add_argument(
        "--encoding",
        choices=FRAME_ENCODINGS,
        default="png16",
        help="encoding the photographs are to be stored in (default png16)",
    )
    p.add_argument(
        "--write-images",
        action="store_true",
        help="also write every monitor image as a PNG into OUT/monitor/ (for a player of your "
        "own; about 1.3 MB each at 1024x1024); by default the plan alone defines them",
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing plan in OUT")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def write_plan_folder(
    rig: RigCalib,
    plan,
    out: Path,
    *,
    bits: int = 8,
    encoding: str = "png16",
    overwrite: bool = False,
    progress: bool = True,
    write_images: bool = False,
):
    """Write ``plan`` for ``rig`` into ``out`` (capture.json, and the monitor PNGs with
    ``write_images``); returns the manifest.

    ``rig`` is the calibration (:func:`torchrecon.capture.rig.load_rig_calib` reads it from a
    rig file, a capture or a virtual-lab YAML); it must hold the monitor and the cameras.
    ``plan`` is a :class:`torchrecon.matting.plan.CapturePlan`; its ``patterns`` entry records
    the display gamma and bits, so the images follow from capture.json alone
    (:func:`torchrecon.capture.monitor_images.monitor_image`).

    Each monitor image is written atomically, by a few threads (the PNG encoder releases the
    GIL); capture.json last, so an interrupted run leaves no manifest.
    """
    from concurrent.futures import ThreadPoolExecutor

    import torch
    from tqdm.auto import tqdm

    from torchrecon.capture.format import (
        MANIFEST_NAME,
        CaptureManifest,
        FrameRecord,
        frame_suffix,
    )
    from torchrecon.capture.monitor_images import PlanImages
    from torchrecon.errors import TorchreconError
    from torchrecon.fileio import write_image

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise TorchreconError(f"output {out}: expected a folder, found a file")
    if (out / MANIFEST_NAME).exists() and not overwrite:
        raise TorchreconError(f"output {out} already holds a capture.json; pass --overwrite")
    out.mkdir(parents=True, exist_ok=True)
    mon = rig.monitor
    if mon is None or not rig.cameras:
        raise TorchreconError(
            "patterns --rig: expected a rig with the monitor and the cameras calibrated, found "
            f"{'no monitor' if mon is None else 'no cameras'} (run 'torchrecon calibrate' first)"
        )
    suffix = frame_suffix(encoding)
    patterns = plan.to_json()
    patterns["display"] = {"bits": int(bits), "gamma": float(mon.gamma), "precompensated": True}
    records = []
    for i, pat in enumerate(plan.frames):
        kind = pat["kind"]
        tag = f"{kind}{pat['t']:04d}" if kind in ("row", "col") else kind
        if kind == "gray":
            tag = f"gray{int(round(1000 * pat['level'])):03d}"
        records.append(
            FrameRecord(
                index=i,
                file=f"frames/{i:04d}_{tag}{suffix}",
                pattern=dict(pat),
                monitor_image=f"monitor/{i:04d}_{tag}.png" if write_images else None,
            )
        )
    if write_images:
        images = PlanImages.from_plan(patterns, [dict(p) for p in plan.frames])
        enc = "png8" if bits == 8 else "png16"
        bar = tqdm(total=len(records), desc="patterns", unit="image", disable=not progress)
        batch = 8
        with ThreadPoolExecutor(max_workers=max(1, min(4, torch.get_num_threads()))) as pool:
            for start in range(0, len(records), batch):
                recs = records[start : start + batch]
                imgs = images.images([r.index for r in recs])
                jobs = [
                    pool.submit(write_image, out / r.monitor_image, img, enc)
                    for r, img in zip(recs, imgs)
                ]
                for job in jobs:
                    job.result()
                bar.update(len(recs))
        bar.close()
    note = "photograph frame i into frames[i].file while its monitor image is shown" + (
        " (monitor_image)"
        if write_images
        else "; the plan defines the images (torchrecon.capture.monitor_images.monitor_image)"
    )
    manifest = CaptureManifest(
        cameras=list(rig.cameras),
        frames=records,
        monitor=mon,
        turntable=rig.turntable,
        patterns=patterns,
        encoding=encoding,
        source="patterns",
        extra={"note": note},
    )
    manifest.save(out)
    return manifest


def run(args: argparse.Namespace) -> int:
    from torchrecon.capture.rig import load_rig_calib
    from torchrecon.config import write_resolved_settings
    from torchrecon.errors import TorchreconError
    from torchrecon.matting.plan import make_plan

    t0 = time.perf_counter()
    rig = load_rig_calib(args.rig)
    mon = rig.monitor
    if mon is None:
        raise TorchreconError(
            f"patterns --rig {args.rig}: expected a rig with a calibrated monitor, found none "
            "(run 'torchrecon calibrate monitor' first)"
        )
    plan = make_plan(
        mon.n_rows,
        mon.n_cols,
        args.images,
        regions=args.regions,
        xi=args.xi,
        seed=args.seed,
        full=args.full,
        n_gray=args.gray,
    )
    write_plan_folder(
        rig,
        plan,
        args.out,
        bits=args.bits,
        encoding=args.encoding,
        overwrite=args.overwrite,
        progress=not args.quiet,
        write_images=args.write_images,
    )
    write_resolved_settings(
        args.out,
        "patterns",
        {"rig": args.rig, "images": args.images, "full": args.full, "regions": args.regions,
         "xi": args.xi, "seed": args.seed, "gray": args.gray, "bits": args.bits,
         "encoding": args.encoding, "write_images": args.write_images},
    )  # fmt: skip
    where = (
        f"monitor images and capture.json written to {args.out}"
        if args.write_images
        else f"capture.json written to {args.out} (monitor images made from the plan as "
        "shown; --write-images to write them as PNGs)"
    )
    print(
        f"patterns: {plan.n_images} monitor images ({plan.omega_row.numel()} row, "
        f"{plan.omega_col.numel()} column of periods {plan.row.period}/{plan.col.period}, "
        f"{plan.row.regions} phase regions, seed {plan.seed}) for a {mon.n_cols}x{mon.n_rows} "
        f"monitor, measurement cost {plan.measurement_cost:.3f}; {where} "
        f"in {time.perf_counter() - t0:.1f} s"
    )
    return 0
