"""Ground truth of a simulated capture, stored beside it in ``DIR/ground_truth/``.

No pipeline stage reads this folder; tests, metrics and benchmarks do. Layout::

    DIR/ground_truth/
      ground_truth.json     {"format": "torchrecon.ground_truth", "version": 1, "scene": ..., "views": [...]}
      view_000.npz          the virtual lab's TraceResult fields for one (camera, monitor position, angle)
      mesh.ply              scenes with a turntable: the transparent objects' surface (binary PLY
                            triangle mesh, object frame = world at turntable angle 0, metres,
                            outward faces); the manifest names it under "mesh"

Each view entry: ``camera``, ``monitor_position``, ``turntable_angle`` (radians), ``file``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from torchrecon.config import check_header
from torchrecon.errors import FormatError
from torchrecon.fileio import atomic_save_npz, atomic_write_bytes, atomic_write_json, read_json

GT_FORMAT = "torchrecon.ground_truth"
GT_VERSION = 1
GT_DIRNAME = "ground_truth"
GT_MANIFEST = "ground_truth.json"
GT_MESH = "mesh.ply"


@dataclass
class GroundTruthView:
    camera: int
    monitor_position: int
    turntable_angle: float
    arrays: dict[str, torch.Tensor]  # TraceResult.as_dict() tensors
    scalars: dict[str, float | int | str]


def _split(d: dict) -> tuple[dict[str, np.ndarray], dict]:
    arrays, scalars = {}, {}
    for k, v in d.items():
        if isinstance(v, torch.Tensor):
            arrays[k] = v.detach().cpu().numpy()
        elif isinstance(v, np.ndarray):
            arrays[k] = v
        elif isinstance(v, (int, float, str, bool)) or v is None:
            scalars[k] = v
        # anything else (objects such as a Monitor) is recorded elsewhere in the capture
    return arrays, scalars


def save_ground_truth(
    capture_root: str | os.PathLike,
    scene_name: str,
    views: list[GroundTruthView],
    mesh=None,
) -> Path:
    """Write ``capture_root/ground_truth/`` (npz per view, the ``mesh`` (a ``trimesh.Trimesh``
    in the object frame, metres) as ``mesh.ply`` when given, then the manifest; all atomic)."""
    root = Path(capture_root) / GT_DIRNAME
    extra = {}
    if mesh is not None:
        atomic_write_bytes(root / GT_MESH, mesh.export(file_type="ply"))
        extra = {"mesh": GT_MESH, "mesh_frame": "object", "units": "m"}
    entries = []
    for i, view in enumerate(views):
        name = f"view_{i:03d}.npz"
        arrays, scalars = _split(view.arrays)
        atomic_save_npz(root / name, **arrays)
        entries.append(
            {
                "camera": view.camera,
                "monitor_position": view.monitor_position,
                "turntable_angle": view.turntable_angle,
                "file": name,
                "scalars": {**scalars, **view.scalars},
            }
        )
    path = root / GT_MANIFEST
    atomic_write_json(
        path,
        {
            "format": GT_FORMAT,
            "version": GT_VERSION,
            "scene": scene_name,
            "views": entries,
            **extra,
        },
    )
    return path


def load_ground_truth_mesh(capture_root: str | os.PathLike):
    """The ground-truth mesh of a simulated capture (``trimesh.Trimesh``, object frame,
    metres), or ``None`` when its manifest names none."""
    import trimesh

    root = Path(capture_root)
    if root.name != GT_DIRNAME:
        root = root / GT_DIRNAME
    meta = read_json(root / GT_MANIFEST, "ground truth manifest")
    name = meta.get("mesh") if isinstance(meta, dict) else None
    if name is None:
        return None
    try:
        return trimesh.load(str(root / str(name)), file_type="ply", force="mesh", process=False)
    except Exception as exc:  # trimesh raises many kinds
        raise FormatError(
            f"{root / str(name)}: could not read the ground-truth mesh ({exc})"
        ) from None


def load_ground_truth(capture_root: str | os.PathLike) -> tuple[str, list[GroundTruthView]]:
    """Read ``capture_root/ground_truth/``; returns the scene name and the views."""
    root = Path(capture_root)
    if root.name != GT_DIRNAME:
        root = root / GT_DIRNAME
    meta = read_json(root / GT_MANIFEST, "ground truth manifest")
    where = str(root / GT_MANIFEST)
    if not isinstance(meta, dict):
        raise FormatError(f"{where}: expected a JSON object, found {type(meta).__name__}")
    check_header(meta, GT_FORMAT, GT_VERSION, where, "ground truth")
    views = []
    entries = meta.get("views", [])
    if not isinstance(entries, list):
        raise FormatError(f"{where}: expected 'views' to be a list, found {type(entries).__name__}")
    for i, e in enumerate(entries):
        try:
            with np.load(root / e["file"], allow_pickle=False) as z:
                arrays = {k: torch.from_numpy(z[k]) for k in z.files}
            view = GroundTruthView(
                camera=int(e["camera"]),
                monitor_position=int(e["monitor_position"]),
                turntable_angle=float(e["turntable_angle"]),
                arrays=arrays,
                scalars=dict(e.get("scalars", {})),
            )
        except (KeyError, TypeError, OSError, ValueError) as exc:
            raise FormatError(
                f"{where}: views[{i}] could not be read ({type(exc).__name__}: {exc})"
            ) from None
        views.append(view)
    return str(meta.get("scene", "")), views


__all__ = [
    "GroundTruthView",
    "save_ground_truth",
    "load_ground_truth",
    "load_ground_truth_mesh",
    "GT_DIRNAME",
    "GT_MESH",
]
