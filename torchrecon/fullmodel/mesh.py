"""The final mesh: watertight and oriented, from the final oriented points, trimmed to the hull.

Two ways, chosen by :class:`MeshSettings` ``method`` (default ``"implicit"``: measured more
accurate and far faster on the test bowl, docs/fullmodel.md):

- ``"poisson"``: screened Poisson reconstruction (Kazhdan and Hoppe 2013) of the oriented points
  through pymeshlab (``pip install torchrecon[mesh]``), a maintained binding of MeshLab's own
  implementation; the vertices outside the visual hull are then moved onto the hull's surface
  (the object lies inside the hull, and Poisson may bulge where points are sparse). If the
  result is not watertight, the implicit method below is used and the fallback is recorded.
- ``"implicit"`` (no extra dependency): marching cubes (scikit-image) on the signed distance to
  the oriented points (the mean over the ``k`` nearest points of the distance to their tangent
  planes, after Hoppe et al. 1992), intersected with the hull's signed distance, on the hull's
  grid padded by one voxel: watertight by construction.

Both take their normals, by default (``normals="pca"``), from the points themselves: the
smallest principal axis of each point's ``normal_k`` nearest points, turned to agree with an
orientation reference (the pipeline's: the hull mesh's outward normal where each vertex
started). The loop's model is the hull's mesh with moved vertices, and where it was pushed
deep into a concavity it folds: on the 48^3 saddle 14 % of its faces turned over, 8.5 % of its
vertex normals pointed into the object, and the implicit built on them closed sheets over the
hollow (the loop's 1.00 mm to 1.18 mm, Hausdorff 22 mm; at 256 x 256 0.20 mm to 2.12 mm); the
points' own tangent planes oriented by the start's normals give 0.88 mm and 0.20 mm
(docs/fullmodel.md, "The saddle's mesh step: folds turn the normals over").

The mesh is exported as PLY, OBJ and GLB (trimesh, written atomically), and
:func:`preview_images` renders shaded turntable previews (embree ray casting through trimesh).
"""

from __future__ import annotations

import io
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from torchrecon.config import Settings, setting
from torchrecon.errors import TorchreconError
from torchrecon.fileio import atomic_write_bytes, write_image
from torchrecon.fullmodel.hull import VisualHull, VoxelGrid
from torchrecon.shape_check import check_shape


@dataclass
class MeshSettings(Settings):
    """Settings of :func:`final_mesh`."""

    method: str = setting(
        "implicit",
        "poisson (pymeshlab) or implicit (marching cubes)",
        choices=("poisson", "implicit"),
    )
    depth: int = setting(8, "octree depth of screened Poisson", min=4, max=12)
    k: int = setting(8, "nearest points averaged by the implicit's signed distance", min=1)
    normals: str = setting(
        "pca",
        "the mesh step's normals: pca (the points' own tangent planes, each turned to agree "
        "with the orientation reference) or given (the normals passed in: the moved model's "
        "vertex normals, which turn over where the moved mesh folds)",
        choices=("pca", "given"),
    )
    normal_k: int = setting(
        24, "nearest points (itself included) of each point's tangent plane (normals pca)", min=3
    )
    trim: bool = setting(True, "keep the mesh inside the visual hull")
    trim_margin: float = setting(
        1.0,
        "the implicit mesh is cut by the hull grown by this many voxels: the hull's voxel "
        "distance is a staircase, and cutting on it exactly puts the steps on the surface "
        "wherever the model lies on the hull (0: the hull itself)",
        min=0,
        max=8,
    )
    min_part: float = setting(
        0.01,
        "closed pieces of the mesh smaller than this share of the largest piece's volume are "
        "dropped (the implicit's stray bubbles; 0: keep all)",
        min=0,
        max=1,
    )


def drop_small_parts(mesh, min_part: float) -> tuple[object, int]:
    """``mesh`` without its connected pieces whose enclosed volume is below ``min_part`` times
    the largest piece's, and how many were dropped. The implicit's level set leaves small closed
    bubbles where the points' tangent planes disagree (at 256 x 256 the dish's mesh had 33-42
    pieces, all but one below 0.6 % of its volume: docs/fullmodel.md); each piece of a
    watertight mesh is closed, so what is kept stays watertight."""
    if min_part <= 0:
        return mesh, 0
    parts = mesh.split(only_watertight=False)
    if len(parts) < 2:
        return mesh, 0
    vols = [abs(float(p.volume)) for p in parts]
    big = max(vols)
    keep = [p for p, v in zip(parts, vols, strict=True) if v >= min_part * big]
    if len(keep) == len(parts):
        return mesh, 0
    import trimesh

    return trimesh.util.concatenate(keep), len(parts) - len(keep)


def hull_signed_distance(hull: VisualHull) -> torch.Tensor:
    """``(Nx, Ny, Nz)`` signed distance (metres) to the hull's surface, negative inside (exact
    Euclidean transforms of the voxel mask, scipy; the hull's dtype and device)."""
    from scipy.ndimage import distance_transform_edt

    m = hull.mask.detach().cpu().numpy()
    pad = np.pad(m, 1)
    d_in = distance_transform_edt(pad)[1:-1, 1:-1, 1:-1]
    d_out = distance_transform_edt(~pad)[1:-1, 1:-1, 1:-1]
    sd = np.where(m, -(d_in - 0.5), d_out - 0.5) * hull.grid.voxel_size
    return torch.from_numpy(sd).to(hull.occupancy)


def sample_volume(volume: torch.Tensor, grid: VoxelGrid, points: torch.Tensor) -> torch.Tensor:
    """Trilinear values ``(N,)`` of ``volume (Nx, Ny, Nz)`` at world ``points (N, 3)`` (voxel
    centres as samples; outside the grid the border value is repeated). Differentiable."""
    import torch.nn.functional as F

    check_shape(points, "N 3", "points")
    o = torch.as_tensor(grid.origin, dtype=points.dtype, device=points.device)
    ijk = (points - o) / grid.voxel_size - 0.5
    shape = torch.tensor(grid.shape, dtype=points.dtype, device=points.device)
    g = 2.0 * ijk / (shape - 1).clamp_min(1) - 1.0
    # grid_sample's (x, y, z) index (W, H, D) of a (D, H, W) volume: volume axes (i, j, k) -> (k, j, i)
    vol = volume.to(points)[None, None]  # (1, 1, Nx, Ny, Nz) = (N, C, D, H, W)
    out = F.grid_sample(
        vol,
        g[:, [2, 1, 0]].reshape(1, -1, 1, 1, 3),
        mode="bilinear",
        padding_mode="border",
        align_corners=True,
    )
    return out.reshape(-1)


def _trim_to_hull(mesh, sd: torch.Tensor, grid: VoxelGrid):
    """Move the vertices outside the hull (signed distance > 0) onto its surface."""
    v = torch.as_tensor(np.asarray(mesh.vertices), dtype=torch.float64).requires_grad_(True)
    d = sample_volume(sd.to(torch.float64), grid, v)
    (g,) = torch.autograd.grad(d.sum(), v)
    with torch.no_grad():
        g = g / g.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        out = d > 0
        v2 = torch.where(out[:, None], v - d[:, None] * g, v)
    mesh.vertices = v2.numpy()
    return mesh, int(out.sum())


def _poisson(points: np.ndarray, normals: np.ndarray, depth: int):
    try:
        import pymeshlab
    except ImportError:
        raise TorchreconError(
            "mesh: screened Poisson needs pymeshlab (pip install torchrecon[mesh]); "
            "or use --set mesh.method=implicit"
        ) from None
    import trimesh

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=points, v_normals_matrix=normals))
    ms.generate_surface_reconstruction_screened_poisson(depth=int(depth), preclean=True)
    m = ms.current_mesh()
    return trimesh.Trimesh(m.vertex_matrix(), m.face_matrix(), process=True)


def implicit_volume(
    points: torch.Tensor, normals: torch.Tensor, grid: VoxelGrid, k: int = 8
) -> torch.Tensor:
    """``(Nx, Ny, Nz)`` signed distance to the oriented points on the grid's voxel centres: the
    mean of ``(x - p_i) . n_i`` over the ``k`` nearest points (negative inside)."""
    from scipy.spatial import cKDTree

    P = points.detach().cpu().to(torch.float64).numpy()
    N = normals.detach().cpu().to(torch.float64).numpy()
    tree = cKDTree(P)
    idx_all = torch.arange(grid.n_voxels)
    c = grid.centers(idx_all, dtype=torch.float64).numpy()
    out = np.empty(len(c))
    step = 1 << 18
    kk = min(int(k), len(P))
    for s in range(0, len(c), step):  # chunks: bounded memory
        q = c[s : s + step]
        _, idx = tree.query(q, k=kk)
        idx = idx.reshape(len(q), kk)
        out[s : s + step] = ((q[:, None, :] - P[idx]) * N[idx]).sum(-1).mean(-1)
    return torch.from_numpy(out.reshape(grid.shape))


def pca_normals(points: torch.Tensor, reference: torch.Tensor, k: int = 24) -> torch.Tensor:
    """Unit normals ``(N, 3)`` of ``points (N, 3)``: the direction of least spread of each
    point's ``k`` nearest points (itself included; Hoppe et al. 1992), its sign chosen to agree
    with ``reference (N, 3)`` (any outward direction per point, e.g. where it started on the
    hull). Unlike a moved mesh's vertex normals they do not turn over where the mesh folds:
    they depend on where the points are, not on how they are connected. scipy's ``cKDTree``
    for the neighbours, one batched ``eigh``; the points' dtype and device."""
    from scipy.spatial import cKDTree

    check_shape(points, "N 3", "points")
    check_shape(reference, "N 3", "reference", dims={"N": points.shape[0]})
    n = points.shape[0]
    kk = min(int(k), n)
    if kk < 3:
        raise TorchreconError(f"mesh: expected at least 3 points for tangent planes, found {n}")
    P = points.detach().cpu().to(torch.float64).numpy()
    _, idx = cKDTree(P).query(P, k=kk)
    x = points.detach().to(torch.float64)
    nb = x[torch.as_tensor(np.asarray(idx, dtype=np.int64), device=x.device)]  # (N, k, 3)
    c = nb - nb.mean(1, keepdim=True)
    _, vec = torch.linalg.eigh(c.transpose(1, 2) @ c)  # ascending eigenvalues
    nrm = vec[..., 0]
    sign = torch.where((nrm * reference.to(nrm)).sum(-1) < 0, -1.0, 1.0).to(nrm)
    return (nrm * sign[:, None]).to(points)


def final_mesh(
    points: torch.Tensor,
    normals: torch.Tensor,
    hull: VisualHull,
    settings: MeshSettings | None = None,
    *,
    orient: torch.Tensor | None = None,
) -> tuple[object, dict]:
    """A watertight, outward-oriented ``trimesh.Trimesh`` (metres) from the oriented
    ``points (N, 3)``, ``normals (N, 3)`` (unit, outward), kept inside ``hull``.

    With ``settings.normals == "pca"`` (the default) the mesh is built on the points' own
    tangent planes (:func:`pca_normals`) turned to agree with ``orient (N, 3)`` (an outward
    direction per point; default ``normals``); ``"given"`` uses ``normals`` as they are.

    Returns the mesh and a record ``{"method", "normals", "fallback", "trimmed_vertices",
    "dropped_parts", "faces", "watertight"}`` (``dropped_parts``: the small closed pieces removed,
    :func:`drop_small_parts`).

    Raises:
        TorchreconError: no points, or a mesh that is not watertight (nothing is written).
    """
    from torchrecon.fullmodel.hull import hull_mesh

    s = settings or MeshSettings()
    check_shape(points, "N 3", "points")
    check_shape(normals, "N 3", "normals", dims={"N": points.shape[0]})
    if points.shape[0] < 4:
        raise TorchreconError(f"mesh: expected oriented points, found {points.shape[0]}")
    if orient is not None:
        check_shape(orient, "N 3", "orient", dims={"N": points.shape[0]})
    if s.normals == "pca":
        normals = pca_normals(points, normals if orient is None else orient, s.normal_k)
    sd = hull_signed_distance(hull)
    rec = {"method": s.method, "normals": s.normals, "fallback": None, "trimmed_vertices": 0}
    mesh = None
    if s.method == "poisson":
        P = points.detach().cpu().to(torch.float64).numpy()
        N = normals.detach().cpu().to(torch.float64).numpy()
        mesh = _poisson(P, N, s.depth)
        if s.trim:
            mesh, rec["trimmed_vertices"] = _trim_to_hull(mesh, sd, hull.grid)
        if not mesh.is_watertight or mesh.volume <= 0:
            rec["fallback"] = "implicit (Poisson's mesh was not watertight)"
            mesh = None
    if mesh is None:
        vol = implicit_volume(points, normals, hull.grid, s.k)
        if s.trim:
            vol = torch.maximum(vol, sd.to(vol) - s.trim_margin * hull.grid.voxel_size)
        # marching cubes of the inside (negative) as an occupancy-like level set at 0
        mesh = hull_mesh(-vol, hull.grid, level=0.0)
    if mesh.volume < 0:
        mesh.invert()
    mesh, rec["dropped_parts"] = drop_small_parts(mesh, s.min_part)
    rec["faces"] = int(len(mesh.faces))
    rec["watertight"] = bool(mesh.is_watertight)
    if not rec["watertight"]:
        raise TorchreconError(
            f"mesh: expected a watertight mesh, found one with {len(mesh.faces)} faces that is "
            f"not (method {rec['method']}); nothing written"
        )
    return mesh, rec


def export_mesh(
    mesh,
    out_dir: str | os.PathLike,
    stem: str = "model",
    formats: Sequence[str] = ("ply", "obj", "glb"),
) -> list[Path]:
    """Write ``stem.ply``, ``stem.obj`` and ``stem.glb`` (``formats``) into ``out_dir``
    (each atomically)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for ext in formats:
        data = mesh.export(file_type=ext)
        if isinstance(data, str):
            data = data.encode()
        p = out / f"{stem}.{ext}"
        atomic_write_bytes(p, bytes(data))
        paths.append(p)
    return paths


def preview_images(
    mesh,
    n: int = 8,
    size: int = 256,
    axis: Sequence[float] = (0.0, 0.0, 1.0),
    elevation_deg: float = 20.0,
) -> list[np.ndarray]:
    """``n`` shaded renders ``(size, size, 3)`` float32 in ``[0, 1]`` of ``mesh`` from cameras around ``axis``
    (through the mesh's centre) at ``elevation_deg``: headlight Lambert shading of the face
    normals, by embree ray casting."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    centre = np.asarray(mesh.bounds).mean(0)
    radius = float(np.linalg.norm(np.ptp(mesh.bounds, axis=0))) / 2
    u = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    w = np.cross(a, u)
    fov = math.radians(30.0)
    dist = radius / math.sin(fov / 2) * 1.05
    s = (np.arange(size) + 0.5) / size * 2 - 1
    py, px = np.meshgrid(s, s, indexing="ij")
    el = math.radians(elevation_deg)
    imgs = []
    for k in range(n):
        th = 2 * math.pi * k / n
        back = math.cos(el) * (math.cos(th) * u + math.sin(th) * w) + math.sin(el) * a
        eye = centre + dist * back
        fwd = -back
        right = np.cross(fwd, a)
        right /= np.linalg.norm(right)
        up = np.cross(right, fwd)
        t = math.tan(fov / 2)
        d = fwd[None] + t * (px.reshape(-1, 1) * right[None] - py.reshape(-1, 1) * up[None])
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        o = np.broadcast_to(eye, d.shape)
        tri = mesh.ray.intersects_first(o, d)
        img = np.full(len(d), 0.12)
        hit = tri >= 0
        fn = mesh.face_normals[tri[hit]]
        img[hit] = 0.15 + 0.85 * np.abs((fn * d[hit]).sum(-1))
        rgb = np.stack([img * 0.80, img * 0.90, img * 1.00], -1).reshape(size, size, 3)
        imgs.append(np.clip(rgb, 0, 1).astype(np.float32))
    return imgs


def write_previews(
    mesh, out_dir: str | os.PathLike, n: int = 8, size: int = 256, axis=(0.0, 0.0, 1.0)
) -> list[Path]:
    """:func:`preview_images` written as ``view_00.png`` ... into ``out_dir`` (atomically)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for k, img in enumerate(preview_images(mesh, n, size, axis)):
        p = out / f"view_{k:02d}.png"
        write_image(p, img, encoding="png8")
        paths.append(p)
    return paths


def mesh_bytes(mesh, ext: str) -> bytes:
    """The mesh encoded as ``ext`` (ply, obj, glb) in memory."""
    buf = io.BytesIO()
    data = mesh.export(file_type=ext)
    buf.write(data.encode() if isinstance(data, str) else data)
    return buf.getvalue()


__all__ = [
    "MeshSettings",
    "drop_small_parts",
    "final_mesh",
    "pca_normals",
    "export_mesh",
    "preview_images",
    "write_previews",
    "hull_signed_distance",
    "sample_volume",
    "implicit_volume",
]
