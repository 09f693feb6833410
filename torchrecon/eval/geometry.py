"""Geometric accuracy metrics: depth RMSE, angular difference of normals, IOR error, and
point-set distances (Chamfer, Hausdorff) for the full-model stage.

All functions are batched tensor operations, take device/dtype from their inputs and ignore
masked-out entries; an empty mask gives NaN (there is nothing to measure), never an error.
"""

from __future__ import annotations

import math

import torch

from torchrecon.errors import ShapeError
from torchrecon.shape_check import check_shape


def _mask(mask: torch.Tensor | None, like: torch.Tensor, name: str) -> torch.Tensor:
    if mask is None:
        return torch.ones(like.shape, dtype=torch.bool, device=like.device)
    if mask.shape != like.shape:
        raise ShapeError(f"{name}: expected shape {tuple(like.shape)}, found {tuple(mask.shape)}")
    return mask.to(torch.bool)


def depth_rmse(
    depth: torch.Tensor, depth_true: torch.Tensor, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """Root-mean-square depth error over ``mask``.

    Args:
        depth, depth_true: ``(*, H, W)`` depth maps (metres).
        mask: ``(*, H, W)`` bool; ``None``: every pixel where both are finite.

    Returns:
        ``()`` RMSE in metres (NaN if the mask is empty).
    """
    check_shape(depth, "* H W", "depth")
    if depth.shape != depth_true.shape:
        raise ShapeError(
            f"depth_true: expected shape {tuple(depth.shape)}, found {tuple(depth_true.shape)}"
        )
    m = _mask(mask, depth, "mask") & torch.isfinite(depth) & torch.isfinite(depth_true)
    d = torch.where(m, depth - depth_true, torch.zeros_like(depth))
    n = m.sum()
    return torch.sqrt((d * d).sum() / n) if int(n) else torch.full((), math.nan, dtype=depth.dtype)


def angular_error(
    normals: torch.Tensor, normals_true: torch.Tensor, unsigned: bool = True
) -> torch.Tensor:
    """Angle (radians) between normals ``(*, 3)`` -> ``(*)``; ``unsigned`` ignores orientation
    (the angle to the nearer of ``n`` and ``-n``). Inputs need not be unit length."""
    check_shape(normals, "* 3", "normals")
    if normals.shape != normals_true.shape:
        raise ShapeError(
            f"normals_true: expected shape {tuple(normals.shape)}, found {tuple(normals_true.shape)}"
        )
    a = torch.nn.functional.normalize(normals, dim=-1)
    b = torch.nn.functional.normalize(normals_true, dim=-1)
    c = (a * b).sum(-1)
    if unsigned:
        c = c.abs()
    # atan2 of |a x b| and a.b is accurate at small angles (acos is not)
    s = torch.linalg.cross(a, b).norm(dim=-1)
    return torch.atan2(s, c)


def mean_angular_difference(
    normals: torch.Tensor,
    normals_true: torch.Tensor,
    mask: torch.Tensor | None = None,
    degrees: bool = True,
    unsigned: bool = True,
) -> torch.Tensor:
    """Average angular difference (AAD, the paper's normal metric) over ``mask``.

    Args:
        normals, normals_true: ``(*, 3)``.
        mask: ``(*)`` bool; ``None``: all finite, non-zero pairs.
        degrees: return degrees (default) or radians.

    Returns:
        ``()`` the mean angle (NaN if the mask is empty).
    """
    check_shape(normals, "* 3", "normals")
    ok = (
        torch.isfinite(normals).all(-1)
        & torch.isfinite(normals_true).all(-1)
        & (normals.norm(dim=-1) > 0)
        & (normals_true.norm(dim=-1) > 0)
    )
    m = _mask(mask, ok, "mask") & ok
    ang = angular_error(
        torch.where(m[..., None], normals, torch.ones_like(normals)),
        torch.where(m[..., None], normals_true, torch.ones_like(normals_true)),
        unsigned,
    )
    n = m.sum()
    if not int(n):
        return torch.full((), math.nan, dtype=normals.dtype)
    out = torch.where(m, ang, torch.zeros_like(ang)).sum() / n
    return torch.rad2deg(out) if degrees else out


def ior_error(ior: float | torch.Tensor, ior_true: float | torch.Tensor) -> float:
    """Absolute refractive-index error ``|n - n_true|``."""
    return float(abs(float(ior) - float(ior_true)))


def _nearest_dist(a: torch.Tensor, b: torch.Tensor, chunk: int) -> torch.Tensor:
    out = []
    for s in range(0, a.shape[0], chunk):
        out.append(torch.cdist(a[s : s + chunk], b).min(dim=1).values)
    return torch.cat(out) if out else a.new_zeros(0)


def chamfer_distance(
    a: torch.Tensor, b: torch.Tensor, chunk: int = 4096
) -> tuple[torch.Tensor, torch.Tensor]:
    """Symmetric Chamfer distance between point sets ``a (N, 3)`` and ``b (M, 3)``.

    Returns ``(chamfer, hausdorff)``: the mean of the two mean nearest-neighbour distances, and
    the largest nearest-neighbour distance either way (metres). Brute force in chunks of
    ``chunk`` query points, so memory stays at ``chunk * M`` distances.
    """
    check_shape(a, "N 3", "a")
    check_shape(b, "M 3", "b")
    if a.shape[0] == 0 or b.shape[0] == 0:
        raise ShapeError(
            f"chamfer_distance: expected non-empty point sets, found {a.shape[0]} and {b.shape[0]} points"
        )
    dab = _nearest_dist(a, b, chunk)
    dba = _nearest_dist(b, a, chunk)
    return 0.5 * (dab.mean() + dba.mean()), torch.maximum(dab.max(), dba.max())


def hausdorff_distance(a: torch.Tensor, b: torch.Tensor, chunk: int = 4096) -> torch.Tensor:
    """Symmetric Hausdorff distance between ``a (N, 3)`` and ``b (M, 3)`` (metres)."""
    return chamfer_distance(a, b, chunk)[1]


def surface_metrics(
    depth: torch.Tensor,
    pca_normals: torch.Tensor,
    snell_normals: torch.Tensor,
    valid: torch.Tensor,
    depth_true: torch.Tensor,
    normals_true: torch.Tensor,
    valid_true: torch.Tensor,
    ior: float | None = None,
    ior_true: float | None = None,
    diameter: float | None = None,
) -> dict[str, float]:
    """The surface stage's metrics over pixels valid in both the result and the truth.

    Args:
        depth, valid: ``(*, H, W)`` reconstructed depths and their mask.
        pca_normals, snell_normals: ``(*, H, W, 3)`` reconstructed normals.
        depth_true, normals_true, valid_true: the ground truth, same shapes.
        ior, ior_true: estimated and true refractive index (optional).
        diameter: object diameter (metres) to express the RMSE relative to it (optional).

    Returns:
        ``{"depth_rmse_m", "depth_rmse_rel", "aad_pca_deg", "aad_snell_deg", "ior_error",
        "n_pixels"}`` (missing inputs give NaN).
    """
    m = valid.to(torch.bool) & valid_true.to(torch.bool)
    rmse = float(depth_rmse(depth, depth_true, m))
    out = {
        "depth_rmse_m": rmse,
        "depth_rmse_rel": rmse / diameter if diameter else math.nan,
        "aad_pca_deg": float(mean_angular_difference(pca_normals, normals_true, m)),
        "aad_snell_deg": float(mean_angular_difference(snell_normals, normals_true, m)),
        "ior_error": ior_error(ior, ior_true)
        if ior is not None and ior_true is not None
        else math.nan,
        "n_pixels": int(m.sum()),
    }
    return out


__all__ = [
    "surface_metrics",
    "depth_rmse",
    "angular_error",
    "mean_angular_difference",
    "ior_error",
    "chamfer_distance",
    "hausdorff_distance",
]
