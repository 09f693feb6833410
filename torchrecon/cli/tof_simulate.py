"""``torchrecon simulate-tof --out DIR [--scene YAML | --random SEED [--family NAME]]``: a simulated ToF view pair.

Writes ``view1.npz``, ``view2.npz`` (ToF frames, docs/tof.md), ``pose.json`` (``T_view1_view2``)
and ``ground_truth.json`` (the objects, their kind, transparency, centroid in the view-1 camera
frame, height and radius), ready for ``torchrecon tof``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from torchrecon.cli._args import positive_int, refuse_existing
from torchrecon.config import write_resolved_settings
from torchrecon.errors import FormatError
from torchrecon.fileio import atomic_write_json
from torchrecon.geometry.transforms import se3_inverse, transform_points
from torchrecon.sim.tof import FAMILIES, family_scene, load_tof_scene, random_scene, robot_views
from torchrecon.tof_frame import save_pose

OUTPUTS = ("view1.npz", "view2.npz", "pose.json", "ground_truth.json", "settings.json")


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if not args.overwrite:
        refuse_existing(out, [n for n in OUTPUTS if (out / n).exists()])
    if args.scene and args.family:
        raise FormatError("--family: expected it with --random, found it with --scene")
    if args.scene:
        scene, views = load_tof_scene(args.scene)
    elif args.family:
        scene, views = family_scene(args.family, int(args.random))
    else:
        scene, views = random_scene(int(args.random), table=args.table)
    T1, T2 = robot_views(**views)
    f1, f2, P, _, _ = scene.render_pair(
        T1, T2, seed=int(args.seed), noise=not args.no_noise, supersample=int(args.supersample)
    )
    out.mkdir(parents=True, exist_ok=True)
    f1.save(out / "view1.npz")
    f2.save(out / "view2.npz")
    save_pose(out / "pose.json", P)
    T_cam_world = se3_inverse(T1)
    objs = []
    for o in scene.objects:
        entry = {
            "kind": o.name,
            "transparent": bool(o.transparent),
            "center_xy_world": list(o.center),
        }
        if hasattr(o, "parts") or hasattr(o, "height"):
            h = o.height if hasattr(o, "height") else None
            c = transform_points(
                T_cam_world, torch.tensor([[o.center[0], o.center[1], 0.5 * h]], dtype=T1.dtype)
            )[0]
            entry.update(
                {
                    "centroid_view1": [float(x) for x in c],
                    "height": h,
                    "radius": getattr(o, "radius", None),
                }
            )
        objs.append(entry)
    doc = {"scene": scene.name, "T_world_view1": T1.tolist(), "objects": objs}
    atomic_write_json(out / "ground_truth.json", doc)
    write_resolved_settings(
        out,
        "simulate-tof",
        {"scene": args.scene, "random": args.random, "table": args.table,
         "family": args.family, "views": views,
         "seed": args.seed, "noise": not args.no_noise, "supersample": args.supersample},
    )  # fmt: skip
    print(f"wrote {', '.join(OUTPUTS)} to {out} ({len(scene.objects)} objects)")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "simulate-tof",
        help="render a simulated ToF view pair (virtual lab)",
        description="Render two ToF views of a table scene and their relative pose.",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--scene", help="ToF scene YAML (configs/tof/example_scene.yaml)")
    src.add_argument("--random", type=int, metavar="SEED", help="a random scene from this seed")
    p.add_argument(
        "--table", choices=("bright", "dark"), default="bright", help="table for --random"
    )
    p.add_argument(
        "--family",
        choices=sorted(FAMILIES),
        default=None,
        help="with --random: a scene of this family (table edge, dark, textured, clutter, "
        "plastic, multipath; docs/tof.md) instead of the plain generator",
    )
    p.add_argument("--seed", type=int, default=0, help="noise seed")
    p.add_argument("--no-noise", action="store_true", help="noise-free frames")
    p.add_argument("--supersample", type=positive_int, default=2, help="sub-rays per pixel side")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--overwrite", action="store_true")
    p.set_defaults(func=run)
