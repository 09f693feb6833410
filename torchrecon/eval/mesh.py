"""Accuracy of a reconstructed mesh against a ground-truth mesh: Chamfer and Hausdorff distance,
normal consistency and the share of the true surface within a tolerance.

Both meshes are sampled uniformly by area (trimesh, seeded: the same seed gives the same
figures), and each sample's distance to the *other mesh's surface* is measured exactly: the
nearest sample of the other mesh (scipy's ``cKDTree``) bounds it, the triangles whose centroids
lie within that bound plus the largest triangle radius (a second k-d tree) are the only ones
that can be nearer, and trimesh's vectorised ``closest_point`` measures those, in chunks. Why
not the plain sample-to-sample distance: with ``n`` samples on an area ``A`` the nearest
*sample* is about ``0.5 sqrt(A / n)`` away even on a perfect reconstruction (0.3 mm for a 10 cm
sphere and 10^5 samples), a bias as large as the 0.5 mm tolerance being measured; the surface
distance has no such floor (a mesh is 0 from itself, two concentric spheres are exactly their
radius difference apart). Why k-d trees and not chunked ``torch.cdist``: ``O(n log n)`` instead
of ``O(n^2)`` work, and the meshes live on the CPU anyway (trimesh). The normal of a sample is
the normal of its triangle; the normal it is compared with is that of the nearest triangle.

Everything is in the meshes' unit, assumed metres (docs/conventions.md); the figures are reported
in millimetres and relative to the ground truth's bounding-box diagonal.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from torchrecon.errors import ShapeError


@dataclass(frozen=True)
class MeshErrors:
    """Errors of a mesh against the ground truth (see :func:`mesh_errors`).

    Attributes:
        chamfer_mm: mean of the two directions' mean distances, millimetres.
        chamfer_rel: ``chamfer_mm`` over the ground truth's bounding-box diagonal.
        hausdorff_mm: the largest distance either way, millimetres.
        hausdorff_rel: ``hausdorff_mm`` over the bounding-box diagonal.
        normal_consistency: mean ``|cos|`` between each sample's normal and the normal of the
            nearest triangle of the other mesh, both directions averaged (1: identical).
        within_tol: share of the ground truth's samples within ``tol_mm`` of the mesh.
        tol_mm: the tolerance of ``within_tol``, millimetres.
        diagonal_mm: the ground truth's bounding-box diagonal, millimetres.
        n_samples: samples drawn on each mesh.
    """

    chamfer_mm: float
    chamfer_rel: float
    hausdorff_mm: float
    hausdorff_rel: float
    normal_consistency: float
    within_tol: float
    tol_mm: float
    diagonal_mm: float
    n_samples: int

    def as_dict(self) -> dict[str, float | int]:
        return asdict(self)

    def table(self, title: str = "mesh vs ground truth") -> str:
        """A small fixed-width table, one figure per line."""
        rows = [
            ("Chamfer (mm)", f"{self.chamfer_mm:.4f}"),
            ("Chamfer / diagonal", f"{self.chamfer_rel:.3e}"),
            ("Hausdorff (mm)", f"{self.hausdorff_mm:.4f}"),
            ("Hausdorff / diagonal", f"{self.hausdorff_rel:.3e}"),
            ("normal consistency", f"{self.normal_consistency:.4f}"),
            (f"true surface within {self.tol_mm:g} mm", f"{100.0 * self.within_tol:.1f} %"),
            ("bounding-box diagonal (mm)", f"{self.diagonal_mm:.2f}"),
            ("samples per mesh", f"{self.n_samples}"),
        ]
        width = max(len(name) for name, _ in rows)
        lines = [title, "-" * (width + 14)]
        lines += [f"{name:<{width}}  {value:>12}" for name, value in rows]
        return "\n".join(lines)


def _check_mesh(mesh, name: str) -> None:
    faces = getattr(mesh, "faces", None)
    if faces is None or not hasattr(mesh, "vertices"):
        raise ShapeError(f"{name}: expected a trimesh.Trimesh, found {type(mesh).__name__}")
    if len(faces) == 0 or not float(mesh.area) > 0.0:
        raise ShapeError(
            f"{name}: expected a mesh with a surface, found {len(faces)} faces of total area "
            f"{float(mesh.area) if len(faces) else 0.0}"
        )
    if not bool(np.isfinite(mesh.vertices).all()):
        raise ShapeError(f"{name}: expected finite vertex coordinates, found NaN/Inf")


def surface_distance(
    points: np.ndarray, mesh, n_samples: int | None = None, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Distance from points to a mesh, and the normal of the triangle they are nearest.

    Args:
        points: ``(N, 3)`` query points.
        mesh: the ``trimesh.Trimesh``.
        n_samples: samples drawn on ``mesh`` to find candidate triangles (default
            ``max(N, 20000)``); they only bound the search, the result is exact.
        seed: the sampling seed.

    Returns:
        ``dist (N,)`` and ``normal (N, 3)``: the exact distance from each point to the mesh's
        surface, and the unit normal of the triangle nearest to it.
    """
    import trimesh

    _check_mesh(mesh, "mesh")
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ShapeError(f"points: expected shape (N 3), found {pts.shape}")
    n = int(n_samples) if n_samples is not None else max(len(pts), 20000)
    samples, face = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return _distance_via_samples(pts, mesh, np.asarray(samples))


def _distance_via_samples(
    pts: np.ndarray, mesh, samples: np.ndarray, budget: int = 1 << 21
) -> tuple[np.ndarray, np.ndarray]:
    """Exact distance ``(N,)`` from ``pts (N, 3)`` to ``mesh`` and the nearest triangle's normal
    ``(N, 3)``; ``samples (M, 3)`` are points on the mesh that bound the search.

    The nearest sample bounds each point's distance; every triangle that can be nearer has its
    centroid within that bound plus the largest centroid-to-vertex radius, so the ``c`` nearest
    centroids (``c`` the count within that reach) hold the nearest triangle. The points are
    processed in chunks of about ``budget`` point-triangle pairs, in order of ``c``.
    """
    import trimesh
    from scipy.spatial import cKDTree

    bound, _ = cKDTree(samples).query(pts, k=1)
    tri = mesh.triangles
    centroid = tri.mean(axis=1)
    radius = float(np.linalg.norm(tri - centroid[:, None], axis=2).max())
    tree = cKDTree(centroid)
    reach = bound + radius * (1 + 1e-9) + 1e-12
    counts = np.maximum(tree.query_ball_point(pts, r=reach, return_length=True), 1)
    order = np.argsort(counts, kind="stable")
    dist = np.empty(len(pts))
    face = np.empty(len(pts), dtype=np.int64)
    start = 0
    while start < len(pts):  # chunks of points, not single points
        end = min(len(pts), start + max(1, budget // int(counts[order[start]])))
        end = min(end, start + max(1, budget // int(counts[order[end - 1]])))
        idx = order[start:end]
        k = int(counts[idx[-1]])
        _, cand = tree.query(pts[idx], k=k)
        cand = np.asarray(cand).reshape(len(idx), k)
        q = np.repeat(pts[idx], k, axis=0)
        closest = trimesh.triangles.closest_point(tri[cand.reshape(-1)], q)
        d = np.linalg.norm(closest - q, axis=1).reshape(len(idx), k)
        best = d.argmin(axis=1)
        rows = np.arange(len(idx))
        dist[idx] = d[rows, best]
        face[idx] = cand[rows, best]
        start = end
    return dist, np.asarray(mesh.face_normals[face])


def mesh_errors(
    mesh,
    mesh_true,
    n_samples: int = 100_000,
    seed: int = 0,
    tol_mm: float = 0.5,
) -> MeshErrors:
    """Chamfer, Hausdorff, normal consistency and completeness of ``mesh`` against ``mesh_true``.

    Args:
        mesh: the reconstruction, a ``trimesh.Trimesh`` in metres.
        mesh_true: the ground truth, a ``trimesh.Trimesh`` in metres.
        n_samples: samples drawn on each mesh (area-uniform, seeded).
        seed: the sampling seed (``seed`` for ``mesh``, ``seed + 1`` for ``mesh_true``).
        tol_mm: the tolerance of ``within_tol`` in millimetres.

    Returns:
        :class:`MeshErrors`.
    """
    _check_mesh(mesh, "mesh")
    _check_mesh(mesh_true, "mesh_true")
    if int(n_samples) < 1:
        raise ShapeError(f"n_samples: expected >= 1, found {n_samples}")
    if not (math.isfinite(float(tol_mm)) and float(tol_mm) >= 0.0):
        raise ShapeError(f"tol_mm: expected a tolerance >= 0 mm, found {tol_mm}")
    import trimesh

    pa, fa = trimesh.sample.sample_surface(mesh, int(n_samples), seed=int(seed))
    pb, fb = trimesh.sample.sample_surface(mesh_true, int(n_samples), seed=int(seed) + 1)
    pa, pb, fa, fb = (np.asarray(x) for x in (pa, pb, fa, fb))
    # a -> true mesh (accuracy), true -> a (completeness)
    d_ab, n_ab = _distance_via_samples(pa, mesh_true, pb)
    d_ba, n_ba = _distance_via_samples(pb, mesh, pa)
    cos_ab = np.abs((mesh.face_normals[fa] * n_ab).sum(axis=1))
    cos_ba = np.abs((mesh_true.face_normals[fb] * n_ba).sum(axis=1))
    diag = float(np.linalg.norm(mesh_true.bounds[1] - mesh_true.bounds[0]))
    chamfer = 0.5 * (float(d_ab.mean()) + float(d_ba.mean()))
    hausdorff = max(float(d_ab.max()), float(d_ba.max()))
    return MeshErrors(
        chamfer_mm=1e3 * chamfer,
        chamfer_rel=chamfer / diag if diag > 0 else math.nan,
        hausdorff_mm=1e3 * hausdorff,
        hausdorff_rel=hausdorff / diag if diag > 0 else math.nan,
        normal_consistency=0.5 * (float(cos_ab.mean()) + float(cos_ba.mean())),
        within_tol=float((d_ba <= 1e-3 * float(tol_mm)).mean()),
        tol_mm=float(tol_mm),
        diagonal_mm=1e3 * diag,
        n_samples=int(n_samples),
    )


__all__ = ["MeshErrors", "mesh_errors", "surface_distance"]
