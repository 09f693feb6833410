"""Batched triangulation: linear DLT from V views, the point nearest to V rays, ray-plane hits.

OpenCV's ``cv2.triangulatePoints`` and kornia's ``triangulate_points`` handle two views only, so
the V-view DLT is written here in torch: all ``B x N`` homogeneous systems are stacked and solved
by one batched SVD. Pixels follow the OpenCV convention (docs/conventions.md); ``P = K [R | t]``
maps homogeneous world points to homogeneous pixels, as :meth:`PinholeCamera.projection_matrices`
returns it.
"""

from __future__ import annotations

import torch

from torchrecon.errors import ShapeError
from torchrecon.shape_check import check_shape


def _view_normaliser(uv: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Hartley normalisation per view: ``T (B, V, 3, 3)`` maps the weighted pixels of each view
    to zero mean and mean distance sqrt(2)."""
    ws = w.sum(-1, keepdim=True).clamp_min(torch.finfo(uv.dtype).tiny)  # (B, V, 1)
    mean = (uv * w.unsqueeze(-1)).sum(-2) / ws  # (B, V, 2)
    dist = ((uv - mean.unsqueeze(-2)).norm(dim=-1) * w).sum(-1, keepdim=True) / ws  # (B, V, 1)
    s = (2.0**0.5) / dist.clamp_min(1e-12)
    T = torch.zeros(*uv.shape[:2], 3, 3, dtype=uv.dtype, device=uv.device)
    T[..., 0, 0] = s[..., 0]
    T[..., 1, 1] = s[..., 0]
    T[..., :2, 2] = -s * mean
    T[..., 2, 2] = 1.0
    return T


def triangulate_dlt(
    P: torch.Tensor,
    uv: torch.Tensor,
    weights: torch.Tensor | None = None,
    return_valid: bool = False,
) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
    """Linear (DLT) triangulation of ``N`` points seen in ``V`` views, all at once.

    Each view contributes the rows ``w (u P_3 - P_1)`` and ``w (v P_3 - P_2)`` of a ``(2V, 4)``
    homogeneous system per point; its right singular vector of the smallest singular value is the
    homogeneous point. Pixels and projection matrices are Hartley-normalised per view first (the
    answer is then independent of the pixel units and well conditioned in float32).

    Args:
        P: projection matrices ``(B, V, 3, 4)`` (world to pixels).
        uv: pixel coordinates ``(B, V, N, 2)``.
        weights: ``(B, V, N)`` non-negative weights; 0 means "not seen in this view". ``None``:
            all ones.
        return_valid: also return the validity mask.

    Returns:
        World points ``(B, N, 3)``; where a point has fewer than 2 views with positive weight, or
        its solution lies at infinity, it is NaN. With ``return_valid``, also ``valid (B, N)``.
        Differentiable in ``P``, ``uv`` and ``weights`` where the solution is unique.
    """
    dims = check_shape(P, "B V 3 4", "P")
    check_shape(uv, "B V N 2", "uv", dims=dims)
    B, V, N = dims["B"], dims["V"], dims["N"]
    if V < 2:
        raise ShapeError(f"P: expected at least 2 views to triangulate, found V={V}")
    if weights is None:
        weights = torch.ones(B, V, N, dtype=uv.dtype, device=uv.device)
    check_shape(weights, "B V N", "weights", dims=dims)
    if P.dtype != uv.dtype or P.device != uv.device:
        raise ShapeError(
            f"uv: expected {P.dtype} on {P.device} like P, found {uv.dtype} on {uv.device}"
        )
    w = weights.to(uv.dtype)
    # finite data only: unseen pixels may hold NaN
    seen = (w > 0) & torch.isfinite(uv).all(-1)
    w = torch.where(seen, w, torch.zeros_like(w))
    uv = torch.where(seen.unsqueeze(-1), uv, torch.zeros_like(uv))
    T = _view_normaliser(uv, seen.to(uv.dtype))
    uvn = uv @ T[..., :2, :2].transpose(-1, -2) + T[..., None, :2, 2]
    Pn = T @ P  # (B, V, 3, 4)
    # rows (B, V, N, 2, 4)
    P1, P2, P3 = Pn[:, :, None, 0, :], Pn[:, :, None, 1, :], Pn[:, :, None, 2, :]
    r1 = uvn[..., 0:1] * P3 - P1
    r2 = uvn[..., 1:2] * P3 - P2
    A = torch.stack([r1, r2], dim=-2) * w[..., None, None]  # (B, V, N, 2, 4)
    A = A.permute(0, 2, 1, 3, 4).reshape(B, N, 2 * V, 4)
    # Scale each system to unit Frobenius norm (same solution, safer SVD).
    A = A / A.flatten(-2).norm(dim=-1).clamp_min(torch.finfo(A.dtype).tiny)[..., None, None]
    _, _, Vh = torch.linalg.svd(A, full_matrices=False)
    X = Vh[..., -1, :]  # (B, N, 4)
    wh = X[..., 3:]
    n_views = seen.sum(1)  # (B, N)
    scale = X[..., :3].norm(dim=-1, keepdim=True)
    valid = (n_views >= 2) & (wh.abs() > 1e3 * torch.finfo(X.dtype).eps * scale).squeeze(-1)
    wh_safe = torch.where(valid.unsqueeze(-1), wh, torch.ones_like(wh))
    pts = X[..., :3] / wh_safe
    pts = torch.where(valid.unsqueeze(-1), pts, torch.full_like(pts, float("nan")))
    return (pts, valid) if return_valid else pts


def closest_point_between_rays(
    origins: torch.Tensor,
    dirs: torch.Tensor,
    weights: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The point with the least (weighted) sum of squared distances to ``V`` rays, closed form.

    Solves ``sum_i w_i (I - d_i d_i^T) (p - o_i) = 0`` (``d_i`` normalised here). The rays are
    treated as infinite lines. When the lines are (nearly) parallel the system is singular; a
    ridge of ``eps * trace`` toward the weighted mean origin then picks the point of the common
    line closest to it, so the result stays finite.

    Args:
        origins: ``(*, V, 3)`` ray origins.
        dirs: ``(*, V, 3)`` ray directions (any non-zero length).
        weights: ``(*, V)`` non-negative weights, ``None`` for ones.

    Returns:
        ``points (*, 3)`` and ``residual (*)``: the weighted root-mean-square distance from the
        point to the lines (metres). Differentiable.
    """
    dims = check_shape(origins, "* V 3", "origins")
    check_shape(dirs, "* V 3", "dirs", dims=dims)
    if origins.shape != dirs.shape:
        raise ShapeError(
            f"dirs: expected the shape of origins {tuple(origins.shape)}, found {tuple(dirs.shape)}"
        )
    if weights is None:
        weights = torch.ones(origins.shape[:-1], dtype=origins.dtype, device=origins.device)
    check_shape(weights, "* V", "weights", dims=dims)
    if weights.shape != origins.shape[:-1]:
        raise ShapeError(
            f"weights: expected shape {tuple(origins.shape[:-1])}, found {tuple(weights.shape)}"
        )
    d = dirs / dirs.norm(dim=-1, keepdim=True).clamp_min(torch.finfo(dirs.dtype).tiny)
    w = weights.to(origins.dtype)
    eye = torch.eye(3, dtype=origins.dtype, device=origins.device)
    proj = eye - d.unsqueeze(-1) * d.unsqueeze(-2)  # (*, V, 3, 3)
    wsum = w.sum(-1, keepdim=True).clamp_min(torch.finfo(w.dtype).tiny)  # (*, 1)
    o_mean = (w.unsqueeze(-1) * origins).sum(-2) / wsum
    A = (w[..., None, None] * proj).sum(-3) / wsum.unsqueeze(-1)  # (*, 3, 3)
    rel = origins - o_mean.unsqueeze(-2)
    b = (w[..., None, None] * proj @ rel.unsqueeze(-1)).sum(-3).squeeze(-1) / wsum  # (*, 3)
    ridge = torch.finfo(origins.dtype).eps * 10.0
    A_r = A + ridge * eye
    x = torch.linalg.solve(A_r, b.unsqueeze(-1)).squeeze(-1)
    p = o_mean + x
    # distances from p to each line
    diff = p.unsqueeze(-2) - origins
    perp = diff - (diff * d).sum(-1, keepdim=True) * d
    dist2 = (perp * perp).sum(-1)
    ms = (w * dist2).sum(-1) / wsum.squeeze(-1)
    tiny = torch.finfo(ms.dtype).tiny
    residual = torch.where(ms > tiny, torch.sqrt(torch.where(ms > tiny, ms, 1.0)), 0.0)
    return p, residual


def ray_plane_intersection(
    origins: torch.Tensor,
    dirs: torch.Tensor,
    plane_point: torch.Tensor,
    plane_normal: torch.Tensor,
    eps: float = 1e-9,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Intersect rays ``o + t d`` with planes through ``plane_point`` with normal ``plane_normal``.

    Args:
        origins: ``(*, 3)`` ray origins.
        dirs: ``(*, 3)`` ray directions (not necessarily unit; ``t`` is in units of ``|d|``).
        plane_point: a point on the plane, ``(3,)`` or broadcastable to ``(*, 3)``.
        plane_normal: the plane normal (any length, either orientation), same broadcasting.
        eps: rays with ``|dot(d, n)| <= eps |d| |n|`` count as parallel to the plane.

    Returns:
        ``t (*)`` the signed ray parameter (0 where parallel), ``points (*, 3)`` = ``o + t d``
        and ``valid (*)``: not parallel and ``t > 0`` (the plane lies ahead of the origin).
        Always finite; differentiable.
    """
    check_shape(origins, "* 3", "origins")
    check_shape(dirs, "* 3", "dirs")
    check_shape(plane_point, "* 3", "plane_point")
    check_shape(plane_normal, "* 3", "plane_normal")
    try:
        shape = torch.broadcast_shapes(
            origins.shape, dirs.shape, plane_point.shape, plane_normal.shape
        )
    except RuntimeError as e:
        raise ShapeError(
            f"ray_plane_intersection: expected broadcastable (*, 3) inputs, found origins "
            f"{tuple(origins.shape)}, dirs {tuple(dirs.shape)}, plane_point "
            f"{tuple(plane_point.shape)}, plane_normal {tuple(plane_normal.shape)}"
        ) from e
    n = plane_normal.to(origins)
    denom = (dirs * n).sum(-1)
    num = ((plane_point.to(origins) - origins) * n).sum(-1)
    parallel = denom.abs() <= eps * dirs.norm(dim=-1) * n.norm(dim=-1)
    t = torch.where(parallel, torch.zeros_like(num), num / torch.where(parallel, 1.0, denom))
    t = t.expand(shape[:-1])
    points = origins + t.unsqueeze(-1) * dirs
    valid = (~parallel & (t > 0)).expand(shape[:-1])
    return t, points.expand(shape), valid


__all__ = ["triangulate_dlt", "closest_point_between_rays", "ray_plane_intersection"]
