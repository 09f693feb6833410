"""Where a model's error lies on the true surface: seen by the pairs or not, side or cap.

The Chamfer distance of :func:`torchrecon.eval.mesh_errors` is the mean of two directions over
area-uniform samples: the model's samples to the truth (accuracy) and the truth's samples to
the model (completeness). :func:`region_errors` splits that same sum over regions of the true
surface, so that the regions' shares add up to the whole figure:

- a truth sample is **seen** when a point of the pairs (the surface stage's kept points) lies
  within ``radius`` of it (one voxel of the hull's grid in the benchmark), else **unseen**;
- it is a **cap** (top or bottom) when its normal lies within ``cap_deg`` of the turntable axis
  (``|n . axis| >= cos(cap_deg)``), else **side**;
- a model sample takes the region of the truth sample nearest to it.

Region ``r`` carries ``0.5 * (sum_{b in r} d(b, model) / N_b + sum_{a in r} d(a, truth) / N_a)``
of the Chamfer distance; the four carry it all. This tells whether the error left is where the
pairs saw the surface (better points would help) or where they did not (more pairs would).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from torchrecon.errors import ShapeError

REGIONS = ("seen side", "seen cap", "unseen side", "unseen cap")


def region_labels(
    points: np.ndarray,
    normals: np.ndarray,
    seen_points: np.ndarray | None,
    axis: np.ndarray,
    radius: float,
    cap_deg: float = 45.0,
) -> np.ndarray:
    """``(N,)`` int64 region of each truth sample (an index into :data:`REGIONS`).

    Args:
        points: ``(N, 3)`` samples on the true surface (metres).
        normals: ``(N, 3)`` their unit normals.
        seen_points: ``(M, 3)`` the pairs' kept points (``None`` or ``M = 0``: nothing seen).
        axis: ``(3,)`` the turntable axis's direction (any length but 0).
        radius: a sample within this distance of a seen point is seen (metres, > 0).
        cap_deg: a sample whose normal lies within this angle of the axis is a cap.
    """
    from scipy.spatial import cKDTree

    pts = np.asarray(points, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or nrm.shape != pts.shape:
        raise ShapeError(
            f"points, normals: expected two (N, 3) arrays, found {pts.shape} and {nrm.shape}"
        )
    a = np.asarray(axis, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or not np.isfinite(a).all() or float(np.linalg.norm(a)) == 0.0:
        raise ShapeError(f"axis: expected a non-zero direction (3,), found {a.tolist()}")
    if not (math.isfinite(float(radius)) and float(radius) > 0):
        raise ShapeError(f"radius: expected a distance > 0 m, found {radius}")
    if not 0.0 <= float(cap_deg) <= 90.0:
        raise ShapeError(f"cap_deg: expected an angle in [0, 90] degrees, found {cap_deg}")
    a = a / np.linalg.norm(a)
    cap = np.abs(nrm @ a) >= math.cos(math.radians(float(cap_deg)))
    seen = np.zeros(len(pts), dtype=bool)
    if seen_points is not None and len(seen_points):
        sp = np.asarray(seen_points, dtype=np.float64).reshape(-1, 3)
        d, _ = cKDTree(sp).query(pts, k=1, distance_upper_bound=float(radius))
        seen = np.isfinite(d)
    return np.where(seen, 0, 2) + cap.astype(np.int64)


def region_errors(
    mesh: Any,
    truth: Any,
    seen_points: np.ndarray | None,
    axis: np.ndarray,
    radius: float,
    n_samples: int = 20000,
    seed: int = 0,
    cap_deg: float = 45.0,
) -> dict[str, Any]:
    """The Chamfer distance of ``mesh`` to ``truth`` split over the regions of the truth.

    The samples are those of :func:`torchrecon.eval.mesh_errors` with the same ``n_samples``
    and ``seed`` (``seed`` on ``mesh``, ``seed + 1`` on ``truth``) and the distances exact, so
    ``chamfer_mm`` is its figure and the regions' ``chamfer_mm`` add up to it.

    Args:
        mesh: the model, a ``trimesh.Trimesh`` (metres).
        truth: the true surface, a ``trimesh.Trimesh`` (metres).
        seen_points: ``(M, 3)`` the pairs' kept points, or ``None``.
        axis: ``(3,)`` the turntable axis's direction.
        radius: the seen test's distance (metres).
        n_samples: samples on each mesh.
        seed: the sampling seed.
        cap_deg: see :func:`region_labels`.

    Returns:
        ``{"chamfer_mm", "regions": {name: {"area_share", "chamfer_mm", "chamfer_share",
        "truth_to_model_mm", "model_to_truth_mm"}}}``: per region its share of the truth's
        area, the part of the Chamfer distance it carries (mm, and as a share of the whole),
        and the mean distances of its truth samples to the model and of the model samples
        assigned to it to the truth (mm; NaN for a region without samples).
    """
    import trimesh
    from scipy.spatial import cKDTree

    from torchrecon.eval import surface_distance

    if int(n_samples) < 1:
        raise ShapeError(f"n_samples: expected >= 1, found {n_samples}")
    pa, _ = trimesh.sample.sample_surface(mesh, int(n_samples), seed=int(seed))
    pb, fb = trimesh.sample.sample_surface(truth, int(n_samples), seed=int(seed) + 1)
    pa, pb = np.asarray(pa), np.asarray(pb)
    d_ab, _ = surface_distance(pa, truth, seed=int(seed) + 1)
    d_ba, _ = surface_distance(pb, mesh, seed=int(seed))
    lab_b = region_labels(pb, np.asarray(truth.face_normals)[fb], seen_points, axis, radius,
                          cap_deg)  # fmt: skip
    _, nn = cKDTree(pb).query(pa, k=1)
    lab_a = lab_b[nn]
    total = 0.5 * (float(d_ab.mean()) + float(d_ba.mean()))
    out: dict[str, Any] = {"chamfer_mm": 1e3 * total, "regions": {}}
    for r, name in enumerate(REGIONS):
        sa, sb = lab_a == r, lab_b == r
        part = 0.5 * (float(d_ab[sa].sum()) / len(pa) + float(d_ba[sb].sum()) / len(pb))
        out["regions"][name] = {
            "area_share": float(sb.mean()),
            "chamfer_mm": 1e3 * part,
            "chamfer_share": part / total if total > 0 else math.nan,
            "truth_to_model_mm": 1e3 * float(d_ba[sb].mean()) if sb.any() else math.nan,
            "model_to_truth_mm": 1e3 * float(d_ab[sa].mean()) if sa.any() else math.nan,
        }
    return out


def format_regions(tag: str, rec: dict[str, Any]) -> str:
    """One line per region of :func:`region_errors`'s record, under a header line ``tag``."""
    lines = [f"    {tag}: Chamfer {rec['chamfer_mm']:.3f} mm"]
    for name in REGIONS:
        r = rec["regions"][name]
        lines.append(
            f"      {name:<12} {100 * r['area_share']:5.1f} % of the area, carries "
            f"{r['chamfer_mm']:.3f} mm ({100 * r['chamfer_share']:4.1f} % of the Chamfer); "
            f"truth -> model {r['truth_to_model_mm']:.3f} mm, model -> truth "
            f"{r['model_to_truth_mm']:.3f} mm"
        )
    return "\n".join(lines)


__all__ = ["REGIONS", "region_labels", "region_errors", "format_regions"]
