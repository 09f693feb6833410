"""``torchrecon tof VIEW1 VIEW2 --pose POSE --out DIR``: detect transparent objects in a ToF pair.

Writes into DIR:

- ``detections.json``: one entry per view-1 candidate (verdict, stage, the six scores with their
  thresholds, the grasp cylinder, the match), the per-stage counts, format version;
- ``detections.ply``: the reconstructed points of the transparent detections (view-1 camera
  frame), coloured per detection, and ``cylinders.ply``: the grasp cylinders as meshes;
- ``overlay.png``: the view-1 amplitude with the candidates labelled (green transparent, red opaque,
  grey unmatched/left the view) and the cylinders' outlines;
- ``config.yaml``: the resolved thresholds (a ToF config, readable by ``--config``);
- ``settings.json``: the resolved settings of the run (inputs, threads, thresholds).

Nothing is overwritten unless ``--overwrite``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from torchrecon.cli._args import add_overrides_option, positive_int, refuse_existing
from torchrecon.config import dump_yaml, parse_overrides, write_resolved_settings
from torchrecon.fileio import atomic_write_bytes, encode_ply
from torchrecon.tof.pipeline import DetectionResult, default_config_path, detect, load_config
from torchrecon.tof_frame import ToFFrame, load_pose

OUTPUTS = (
    "detections.json",
    "detections.ply",
    "cylinders.ply",
    "overlay.png",
    "config.yaml",
    "settings.json",
)
FRAME = "the view-1 camera frame (OpenCV: x right, y down, z forward, origin at the camera centre), metres"
_COLORS = {
    "transparent": (60, 220, 60),
    "opaque": (60, 60, 230),
    "no_match": (160, 160, 160),
    "left_view": (200, 160, 60),
}


def _empty_ply() -> bytes:
    return b"ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\nend_header\n"


def points_ply(result: DetectionResult) -> bytes:
    """PLY bytes of the transparent detections' points, one colour per detection."""
    pts, cols = [], []
    rng = np.random.default_rng(0)
    for d in result.transparent:
        p = d.points.detach().cpu().numpy().astype(np.float64)
        if p.shape[0] == 0:
            continue
        c = np.concatenate([rng.integers(60, 255, 3), [255]]).astype(np.uint8)
        pts.append(p)
        cols.append(np.repeat(c[None], p.shape[0], 0))
    if not pts:
        return encode_ply(np.zeros((0, 3)), colors=np.zeros((0, 4), dtype=np.uint8))
    return encode_ply(np.concatenate(pts), colors=np.concatenate(cols))


def cylinders_ply(result: DetectionResult) -> bytes:
    """PLY bytes of the grasp cylinders as one mesh (trimesh)."""
    import trimesh

    meshes = []
    for d in result.transparent:
        c = d.cylinder
        if c is None:
            continue
        axis = c.axis.detach().cpu().numpy().astype(np.float64)
        T = trimesh.geometry.align_vectors([0, 0, 1], axis)
        T[:3, 3] = c.center.detach().cpu().numpy()
        meshes.append(
            trimesh.creation.cylinder(radius=c.radius, height=c.height, transform=T, sections=24)
        )
    if not meshes:
        return _empty_ply()
    return trimesh.util.concatenate(meshes).export(file_type="ply")


def overlay_png(frame: ToFFrame, result: DetectionResult) -> bytes:
    """PNG bytes: the view-1 amplitude with candidates and cylinder outlines, 3x enlarged."""
    import cv2

    a = frame.amplitude.detach().cpu().numpy()
    hi = float(np.percentile(a, 99.5)) or 1.0
    img = cv2.cvtColor((np.clip(a / hi, 0, 1) * 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)
    for d in result.detections:
        m = d.region.detach().cpu().numpy()
        col = np.array(_COLORS.get(d.verdict, (255, 255, 255)), dtype=np.float32)
        img[m] = (0.45 * img[m] + 0.55 * col).astype(np.uint8)
    s = 3
    img = cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_NEAREST)
    K = frame.K.detach().cpu().double().numpy()
    font, size = cv2.FONT_HERSHEY_SIMPLEX, 0.4
    for d in result.detections:
        u, v = d.centroid_uv
        label = d.verdict.replace("_", " ")  # the whole verdict, centred, kept inside the image
        (tw, th), _ = cv2.getTextSize(label, font, size, 1)
        x = int(np.clip(u * s - tw / 2, 0, max(img.shape[1] - tw, 0)))
        y = int(np.clip(v * s + th / 2, th, img.shape[0] - 1))
        cv2.putText(img, label, (x, y), font, size, (255, 255, 255), 1)
        c = d.cylinder
        if c is None:
            continue
        axis = c.axis.detach().cpu().double().numpy()
        e1 = np.cross(axis, [1.0, 0, 0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(axis, e1)
        ang = np.linspace(0, 2 * np.pi, 40)
        for z in (0.0, c.height):
            ring = (
                c.base.detach().cpu().double().numpy()[None]
                + z * axis
                + c.radius * (np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2)
            )
            uvw = ring @ K.T
            uv = (uvw[:, :2] / uvw[:, 2:] * s).round().astype(np.int32)
            cv2.polylines(img, [uv.reshape(-1, 1, 2)], True, (0, 255, 255), 1)
    ok, buf = cv2.imencode(".png", img)
    return buf.tobytes()


def run(args: argparse.Namespace) -> int:
    torch.set_num_threads(args.threads)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"--out {out}: exists and is not a folder")
    if not args.overwrite:
        refuse_existing(out, [n for n in OUTPUTS if (out / n).exists()])
    cfg_path = args.config if args.config else default_config_path()
    cfg = load_config(cfg_path, parse_overrides(args.overrides))  # settings before data
    f1 = ToFFrame.load(args.view1)
    f2 = ToFFrame.load(args.view2)
    T = load_pose(args.pose)
    res = detect(f1, f2, T, cfg)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / "detections.json", res.to_json().encode())
    atomic_write_bytes(out / "detections.ply", points_ply(res))
    atomic_write_bytes(out / "cylinders.ply", cylinders_ply(res))
    overlay = overlay_png(f1, res)
    atomic_write_bytes(out / "overlay.png", overlay)
    atomic_write_bytes(out / "config.yaml", dump_yaml(cfg).encode())
    settings_path = write_resolved_settings(
        out,
        "tof",
        {"view1": args.view1, "view2": args.view2, "pose": args.pose, "config_file": cfg_path,
         "threads": args.threads, "config": cfg},
    )  # fmt: skip
    counts = res.stage_counts()
    print(
        f"{len(res.detections)} candidates, {len(res.transparent)} transparent "
        f"(stages: {', '.join(f'{k} {v}' for k, v in counts.items())}) -> {out}"
    )
    cyls = [d.cylinder for d in res.transparent if d.cylinder is not None]
    if cyls:
        print(f"  grasp cylinders, centres in {FRAME}:")
    for c in cyls:
        x, y, z = (float(v) for v in c.center)
        print(
            f"  transparent: centre (x, y, z) = ({x:.3f}, {y:.3f}, {z:.3f}) m (view-1 camera "
            f"frame), radius {c.radius:.3f} m, height {c.height:.3f} m"
        )
    if args.report:
        from torchrecon.report.commands import write_tof_report

        print(f"report -> {write_tof_report(out, f1, res, overlay, settings_path)}")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "tof",
        help="detect and reconstruct transparent objects from two ToF frames",
        description="Detect and reconstruct transparent objects from two ToF views and their relative pose.",
    )
    p.add_argument("view1", help="first ToF frame (.npz, see docs/tof.md)")
    p.add_argument("view2", help="second ToF frame (.npz)")
    p.add_argument(
        "--pose", required=True, help="relative pose T_view1_view2 (.json, .npy or 4x4 text)"
    )
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument(
        "--config", default=None, help="thresholds YAML (default configs/tof/thresholds.yaml)"
    )
    add_overrides_option(p, "ToF settings", "checks.offset=2.5")
    p.add_argument("--threads", type=positive_int, default=2, help="torch CPU threads")
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    p.add_argument(
        "--report", action="store_true", help="write report.html (and report_assets/) into --out"
    )
    p.set_defaults(func=run)
