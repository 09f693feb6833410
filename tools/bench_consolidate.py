"""Point consolidation on a concave shape: the hull of a bowl pulled onto noisy, incomplete
points of its true surface (the step alone, with ideal data: not the full-model pipeline).

    python tools/bench_consolidate.py                 # h_max 0.06 m
    python tools/bench_consolidate.py --h-max 0.02 0.06 0.12
    python tools/bench_consolidate.py --support ball line   # which data pulls a sample

The bowl (the lower half of a spherical shell of radius 5 cm, wall 6 mm, open at the top) is
seen by 24 views of 96 x 96 on a horizontal ring; its visual hull on a 64^3 grid fills the
concavity. The data are 8000 area samples of the true surface minus those with ``x > 3 cm`` (a
side without data), with 0.3 mm Gaussian noise. The hull mesh's vertices move along their
normals (:func:`torchrecon.fullmodel.consolidate`), the faces are kept, and the result is
compared with the true surface by :func:`torchrecon.eval.mesh_errors`. Prints one line per
support (``--support``: the default line support, or the slide's ball) and ``h_max``, and
writes JSON with ``--out``.
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np
import torch


def sdf_bowl(p: torch.Tensor, radius: float = 0.05, wall: float = 0.006) -> torch.Tensor:
    return torch.maximum((p.norm(dim=-1) - radius).abs() - wall, p[..., 2])


def ring(V: int, size: int, dist: float = 0.2):
    from torchrecon.geometry.cameras import PinholeCamera

    a = torch.arange(V, dtype=torch.float64) * 2 * math.pi / V
    eye = torch.stack([dist * torch.cos(a), dist * torch.sin(a), torch.zeros_like(a)], dim=-1)
    return PinholeCamera.looking_at(eye, torch.zeros_like(eye), size, size, math.radians(35.0))


def traced_silhouettes(cams, sdf, start: float = 0.12, steps: int = 160) -> torch.Tensor:
    o, d = cams.pixel_rays()
    o, d = o[..., 0, :], d[..., 0, :]
    t = torch.full(o.shape[:-1], start, dtype=o.dtype)
    for _ in range(steps):
        t = t + sdf(o + t[..., None] * d).clamp(min=0.0)
    return sdf(o + t[..., None] * d) < 1e-5


def truth_mesh(n: int = 200):
    import trimesh
    from skimage.measure import marching_cubes

    ax = torch.linspace(-0.06, 0.06, n, dtype=torch.float64)
    vol = sdf_bowl(torch.stack(torch.meshgrid(ax, ax, ax, indexing="ij"), -1)).numpy()
    v, f, _, _ = marching_cubes(vol, 0.0, spacing=(float(ax[1] - ax[0]),) * 3)
    mesh = trimesh.Trimesh(v - 0.06, f[:, ::-1])
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def main() -> None:
    import trimesh

    from torchrecon.eval.mesh import mesh_errors
    from torchrecon.fullmodel import ConsolidateSettings, VoxelGrid, consolidate, visual_hull

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--h-max", type=float, nargs="+", default=[0.06])
    ap.add_argument("--outer-iters", type=int, default=15)
    ap.add_argument("--support", nargs="+", default=["line"], choices=("line", "ball"))
    ap.add_argument("--out", type=str, default=None)
    args = ap.parse_args()

    cams = ring(24, 96)
    sil = traced_silhouettes(cams, sdf_bowl)
    grid = VoxelGrid.from_bounds((-0.07,) * 3, (0.07,) * 3, 64)
    hull = visual_hull(sil, cams.K, cams.T_world_cam, grid).mesh()
    truth = truth_mesh()
    pts, fidx = trimesh.sample.sample_surface(truth, 8000, seed=0)
    keep = pts[:, 0] < 0.03
    rng = np.random.default_rng(0)
    data = torch.tensor(pts[keep] + rng.normal(0.0, 3e-4, size=(int(keep.sum()), 3)))
    data_normals = torch.tensor(np.asarray(truth.face_normals)[fidx[keep]])
    x0 = torch.tensor(np.asarray(hull.vertices))
    normals = torch.tensor(np.asarray(hull.vertex_normals))
    rows = [{"step": "hull", **mesh_errors(hull, truth, n_samples=30000).as_dict()}]
    print(f"samples {len(x0)}, data points {len(data)}")
    print(
        f"hull: Chamfer {rows[0]['chamfer_mm']:.2f} mm, Hausdorff {rows[0]['hausdorff_mm']:.1f} mm"
    )
    for sup in args.support:
        for h in args.h_max:
            t0 = time.perf_counter()
            s = ConsolidateSettings(h_max=h, outer_iters=args.outer_iters, support=sup)
            res = consolidate(x0, data, s, normals=normals, data_normals=data_normals)
            dt = time.perf_counter() - t0
            moved = trimesh.Trimesh(res.points.numpy(), hull.faces, process=False)
            e = mesh_errors(moved, truth, n_samples=30000).as_dict()
            rows.append(
                {
                    "step": f"consolidated support={sup} h_max={h}",
                    "seconds": dt,
                    "outer": len(res.history),
                    **e,
                }
            )
            print(
                f"{sup} support, h_max {h}: Chamfer {e['chamfer_mm']:.2f} mm "
                f"({e['chamfer_mm'] / rows[0]['chamfer_mm']:.0%} of the hull's), Hausdorff "
                f"{e['hausdorff_mm']:.1f} mm, {len(res.history)} outer iterations, {dt:.0f} s"
            )
    if args.out:
        with open(args.out, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
