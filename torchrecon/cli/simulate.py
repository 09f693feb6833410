"""``torchrecon simulate``: render a virtual-lab scene into a capture folder (+ ground truth)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from torchrecon.cli._args import (
    FRAME_ENCODINGS,
    add_monitor_positions_option,
    add_overrides_option,
    add_views_option,
    nonnegative_float,
    parse_indices,
    parse_views,
    positive_float,
    positive_int,
)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "simulate",
        help="render a virtual-lab scene under monitor images into a capture folder",
        description=(
            "Render SCENE (a YAML file, see docs/virtual_lab.md) under the given monitor images and "
            "write a capture folder (capture.json + frames, docs/formats.md) with the scene's "
            "ground truth in OUT/ground_truth/."
        ),
    )
    p.add_argument("scene", type=Path, help="scene YAML, e.g. configs/scenes/sphere.yaml")
    p.add_argument(
        "--patterns",
        nargs="+",
        required=True,
        metavar="SPEC",
        help="monitor images: black, white, gray:V, checker[:N], coords, image files, "
        "or one plan folder written by 'torchrecon patterns'",
    )
    p.add_argument("--out", type=Path, required=True, help="capture folder to write")
    p.add_argument(
        "--cameras", type=parse_indices, default=None, help="camera indices (default all)"
    )
    add_monitor_positions_option(p, "default all")
    add_views_option(p, parse_views("all"), "default all the scene's")
    p.add_argument("--encoding", choices=FRAME_ENCODINGS, default="png16", help="frame encoding")
    p.add_argument(
        "--noise",
        type=nonnegative_float,
        default=None,
        help="camera noise sigma (fraction of white); default the scene's",
    )
    p.add_argument(
        "--footprints",
        choices=["samples", "dense"],
        default="samples",
        help="samples: the scene's fixed supersample**2 rays per pixel; dense: adaptively "
        "supersampled pixel footprints (a pixel is refined while neighbouring samples land more "
        "than --gap monitor pixels apart), as unkind as a real lens where the light spreads "
        "(the matting benchmark's captures; slower)",
    )
    p.add_argument(
        "--max-supersample",
        type=_side,
        default=16,
        metavar="N",
        help="dense footprints: the most rays per pixel side (2..64; default 16)",
    )
    p.add_argument(
        "--gap",
        type=positive_float,
        default=1.0,
        help="dense footprints: refine while neighbouring samples land more than this many "
        "monitor pixels apart (default 1)",
    )
    p.add_argument("--seed", type=int, default=0, help="camera noise seed")
    p.add_argument("--no-ground-truth", action="store_true", help="do not write OUT/ground_truth/")
    p.add_argument("--overwrite", action="store_true", help="replace an existing capture in OUT")
    add_overrides_option(p, "scene", "rig.camera.width=64")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _side(text: str) -> int:
    v = positive_int(text)
    if not 2 <= v <= 64:
        raise argparse.ArgumentTypeError(f"expected 2..64 rays per pixel side, found {v}")
    return v


def run(args: argparse.Namespace) -> int:
    from torchrecon.capture.simulate import simulate_capture
    from torchrecon.config import parse_overrides, write_resolved_settings
    from torchrecon.sim.scenes import load_scene

    t0 = time.perf_counter()
    overrides = parse_overrides(args.overrides)
    scene = load_scene(args.scene, overrides or None)
    tt = scene.rig.turntable
    angles = args.views.resolve(
        list(tt.angles) if tt is not None else [0.0], f"scene {scene.name!r}"
    )
    manifest = simulate_capture(
        scene,
        args.out,
        args.patterns,
        cameras=args.cameras,
        monitor_positions=args.monitor_positions,
        angles=None if args.views.is_all else angles,
        encoding=args.encoding,
        seed=args.seed,
        noise_sigma=args.noise,
        ground_truth=not args.no_ground_truth,
        overwrite=args.overwrite,
        progress=not args.quiet,
        footprints=args.footprints,
        max_supersample=args.max_supersample,
        gap=args.gap,
    )
    write_resolved_settings(
        args.out,
        "simulate",
        {"scene": args.scene, "overrides": overrides, "patterns": args.patterns,
         "cameras": args.cameras, "monitor_positions": args.monitor_positions,
         "views": args.views.text, "encoding": args.encoding, "noise": args.noise,
         "seed": args.seed, "ground_truth": not args.no_ground_truth,
         "footprints": args.footprints, "max_supersample": args.max_supersample,
         "gap": args.gap},
    )  # fmt: skip
    cam = manifest.cameras[0]
    views = {(f.camera, f.monitor_position, f.turntable_angle) for f in manifest.frames}
    print(
        f"simulate: scene '{scene.name}': {len(manifest.frames)} frames of {cam.width}x{cam.height} "
        f"over {len(views)} view(s) -> {args.out} ({time.perf_counter() - t0:.1f} s)"
    )
    mesh = Path(args.out) / "ground_truth" / "mesh.ply"
    if not args.no_ground_truth and mesh.is_file():
        print(f"simulate: ground-truth mesh (object frame, metres) -> {mesh}")
    return 0
