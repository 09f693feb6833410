"""``torchrecon demo``: the pipeline on the virtual lab, no hardware needed.

For now it simulates a glass sphere in front of a monitor (checkerboard and coordinate images),
reads the capture back and prints what it made. Later stages extend it.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

DEFAULT_SCENE = Path(__file__).resolve().parents[2] / "configs" / "scenes" / "sphere.yaml"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run the pipeline on the virtual lab and print what it made")
    p.add_argument(
        "--scene", type=Path, default=None, help=f"scene YAML (default {DEFAULT_SCENE.name})"
    )
    p.add_argument(
        "--out", type=Path, default=None, help="output folder (default: a temporary folder)"
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing output")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from torchrecon.capture import Capture
    from torchrecon.capture.ground_truth import load_ground_truth
    from torchrecon.capture.simulate import simulate_capture
    from torchrecon.errors import TorchreconError
    from torchrecon.sim.scenes import load_scene

    scene_path = args.scene or DEFAULT_SCENE
    if not scene_path.is_file():
        raise TorchreconError(
            f"demo: expected a scene file at {scene_path}, found none (pass --scene)"
        )
    out = args.out or Path(tempfile.mkdtemp(prefix="torchrecon-demo-"))
    t0 = time.perf_counter()
    scene = load_scene(scene_path)
    simulate_capture(
        scene,
        out,
        ["black", "white", "checker:32", "coords"],
        cameras=[0],
        monitor_positions=[0],
        angles=[0],
        overwrite=args.overwrite,
        progress=False,
    )
    cap = Capture.open(out)
    report = cap.validate()
    _, gt = load_ground_truth(out)
    mask = gt[0].arrays["object_mask"]
    rho = gt[0].arrays["weight"].sum(dim=-1).mean(dim=-1)  # (H, W): mean over channels
    inside = mask > 0.5
    print(f"demo: scene '{scene.name}' simulated in {time.perf_counter() - t0:.1f} s -> {out}")
    print(
        f"  capture.json: {len(cap)} frames of {cap.manifest.cameras[0].width}x{cap.manifest.cameras[0].height}"
    )
    for i, f in enumerate(cap.manifest.frames):
        img = cap.frame(i)
        print(f"  frame {f.index} {f.file:32s} mean {float(img.mean()):.3f}  pattern {f.pattern}")
    print(
        f"  ground truth: object covers {int(inside.sum())} pixels; mean attenuation rho inside "
        f"{float(rho[inside].mean()) if bool(inside.any()) else float('nan'):.3f}"
    )
    for line in report.lines():
        print(f"  note: {line}")
    return 0
