"""``torchrecon demo``: the pipeline on the virtual lab, no hardware needed.

1. simulates a glass sphere in front of a monitor showing a checkerboard and a coordinate image,
   reads the capture back and prints what it made;
2. environment matting: writes a compressive capture plan for the monitor, simulates its
   photographs, solves the matte, composites the sphere onto a background it never saw and
   compares with the virtual lab's own render of that background.

Everything goes to ``--out`` (a temporary folder by default).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from torchrecon.cli._args import positive_int

DEFAULT_SCENE = Path(__file__).resolve().parents[2] / "configs" / "scenes" / "sphere.yaml"
# small enough to run in well under a minute on 2 CPU cores
DEMO_SIZE = {
    "rig": {
        "camera": {"width": 160, "height": 120},
        "monitor": {"n_rows": 256, "n_cols": 256, "brightness": 0.9},
    }
}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run the pipeline on the virtual lab and print what it made")
    p.add_argument(
        "--scene", type=Path, default=None, help=f"scene YAML (default {DEFAULT_SCENE.name})"
    )
    p.add_argument(
        "--out", type=Path, default=None, help="output folder (default: a temporary folder)"
    )
    p.add_argument(
        "--images",
        type=positive_int,
        default=120,
        help="photographs of the matting plan (default 120)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing output")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import torch

    from torchrecon.capture import Capture
    from torchrecon.capture.rig import RigCalib
    from torchrecon.capture.simulate import prepare_output, simulate_capture
    from torchrecon.cli.patterns import write_plan_folder
    from torchrecon.config import write_resolved_settings
    from torchrecon.errors import TorchreconError
    from torchrecon.eval.image import natural_background
    from torchrecon.eval.matting import composite_psnr, screen_point_error
    from torchrecon.fileio import write_image
    from torchrecon.matting.matte import extract_matte
    from torchrecon.matting.plan import make_plan
    from torchrecon.sim.scenes import load_scene

    scene_path = args.scene or DEFAULT_SCENE
    if not scene_path.is_file():
        raise TorchreconError(
            f"demo: expected a scene file at {scene_path}, found none (pass --scene)"
        )
    out = args.out or Path(tempfile.mkdtemp(prefix="torchrecon-demo-"))
    prepare_output(out, args.overwrite)
    write_resolved_settings(
        out, "demo", {"scene": scene_path, "images": args.images, "overrides": DEMO_SIZE}
    )
    t0 = time.perf_counter()
    scene = load_scene(scene_path, DEMO_SIZE)
    mon = scene.rig.monitor

    # 1. a capture under test images
    simulate_capture(
        scene, out / "capture", ["black", "white", "checker:32", "coords"], cameras=[0],
        monitor_positions=[0], angles=[0], progress=False,
    )  # fmt: skip
    cap = Capture.open(out / "capture")
    cam = cap.manifest.cameras[0]
    print(
        f"demo: scene '{scene.name}', camera {cam.width}x{cam.height}, monitor {mon.n_cols}x{mon.n_rows}"
    )
    print(f"  1. capture: {len(cap)} frames -> {out / 'capture'}")
    for i, f in enumerate(cap.manifest.frames):
        print(f"     {f.file:28s} mean {float(cap.frame(i).mean()):.3f}  ({f.pattern['spec']})")
    for line in cap.validate().lines():
        print(f"     note: {line}")

    # 2. environment matting from a compressive plan
    plan = make_plan(mon.n_rows, mon.n_cols, args.images, regions=4, seed=0)
    write_plan_folder(RigCalib.from_virtual_rig(scene.rig), plan, out / "plan", progress=False)
    simulate_capture(scene, out / "matting_capture", [str(out / "plan")], cameras=[0],
                     monitor_positions=[0], angles=[0], progress=False)  # fmt: skip
    t1 = time.perf_counter()
    matte = extract_matte(out / "matting_capture")
    t_matte = time.perf_counter() - t1
    matte.save(out / "matte.npz")
    trace = scene.trace()
    background = natural_background(mon.n_rows, mon.n_cols, seed=7)
    composite = matte.composite(background)
    reference = trace.render(background)
    write_image(out / "composite.png", composite, "png8")
    write_image(out / "reference.png", reference, "png8")
    inside = trace.object_mask > 0.5
    scores = composite_psnr(composite, reference, inside)
    valid = matte.valid & (trace.rho() > 0) & inside[..., None]
    err = screen_point_error(matte.screen_points(), trace.screen_points(), valid)
    s = matte.summary()
    print(
        f"  2. matting: {plan.n_images} photographs (measurement cost {plan.measurement_cost:.3f}), "
        f"solved in {t_matte:.1f} s; {s['solved']} of {s['pixels']} pixels solved, "
        f"{s['invalid']} flagged invalid (dark {s['dark']}, saturated {s['saturated']}, residual {s['residual_flagged']})"
    )
    print(
        f"     composite onto an unseen background: PSNR {scores['object']:.1f} dB inside the object, "
        f"{scores['all']:.1f} dB whole image; median screen-point error {err['median']:.3f} monitor px"
    )
    print(
        f"     -> {out / 'matte.npz'}, {out / 'composite.png'} (reference: {out / 'reference.png'})"
    )
    print(f"demo: done in {time.perf_counter() - t0:.1f} s (threads: {torch.get_num_threads()})")
    return 0
