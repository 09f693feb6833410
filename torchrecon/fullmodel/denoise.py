"""Noisy pair points smoothed along their normals, gated on their measured noise.

The surface stage's points from noisy correspondences scatter about the surface (0.23-0.34 mm
median at 256 x 256 with 0.5 monitor px of noise, docs/fullmodel.md), and each consolidation
sample's pull is a weighted median of a cluster of about 10 of them, which keeps about a third
of that spread. Here each point is moved along its own normal by the weighted mean offset of
its neighbours (a bilateral filter on points): the neighbours within ``radius`` whose normals
face its way, weighted by a Gaussian of their distance and, so that another sheet a little
deeper (a thin part's other face, a neighbouring limb) does not pull, by a Gaussian of their
offset along the normal whose scale is a multiple of the measured noise.

**The gate.** The noise is measured on the points themselves (:func:`pair_noise`): every
point's distance to the quadric fitted through its ``k`` nearest points **of the same pair**
(both views of a pair, only the neighbours facing its way), as a robust scale ``1.4826 x
median``, corrected for the quadric's fit (a quadric, so that a curved exact surface reads
zero). Within one pair the surface stage's depth maps are smooth where the correspondences are
exact, so the measure is the correspondences' pixel-to-pixel noise, not the pairs'
misalignment (points of other pairs are left out of it). The smoothing acts only
where that noise is at least ``noise_min``: below it the points are returned as they are (the
same tensor), so any input whose noise lies below the gate runs exactly as without the
setting.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch

from torchrecon.config import Settings, setting
from torchrecon.errors import ShapeError
from torchrecon.geometry.normals import knn_indices
from torchrecon.shape_check import check_shape


@dataclass
class PointDenoiseSettings(Settings):
    """Settings of :func:`denoise_pair_points` (``FullModelSettings.denoise``); lengths in
    voxels of the hull's grid."""

    noise_min: float | None = setting(
        None,
        "smooth the pair points only where their measured noise (pair_noise, voxels) is at "
        "least this; None: off (docs/fullmodel.md)",
        gt=0,
    )
    k: int = setting(
        24, "nearest points of the same pair in each quadric of the noise measure", min=8
    )
    radius: float = setting(2.0, "neighbourhood radius of the smoothing (voxels)", gt=0, max=20)
    neighbours: int = setting(64, "nearest points of the smoothing at most", min=2, max=512)
    range_sigmas: float = setting(
        8.0,
        "scale of the smoothing's offset kernel, in measured noise sigmas: a neighbour whose "
        "offset along the normal is far beyond it (another sheet) does not pull (the measure "
        "reads only the points' pixel-to-pixel noise, the offsets between pairs are larger: 8 "
        "measured best of 3, 5, 8 on the 256 px noisy ring and figurine, docs/fullmodel.md)",
        gt=0,
    )
    cos_min: float = setting(
        0.5, "a neighbour counts only where its normal's cosine with the point's is above this",
        min=-1, max=1,
    )  # fmt: skip
    iters: int = setting(
        3, "smoothing passes (the neighbourhoods fixed; 1, 2, 3 measured: docs/fullmodel.md)",
        min=1, max=10,
    )  # fmt: skip
    hull_clip: float | None = setting(
        None,
        "where the gate opens: a point farther than this many voxels outside the visual hull "
        "is moved back along its normal to this distance (clip_to_hull; the object lies inside "
        "its hull), where hull_clip_at says; None: off (docs/fullmodel.md)",
        min=0,
        max=5,
    )
    hull_clip_at: str = setting(
        "before",
        "hull_clip before the smoothing ('before': the outside points do not pull their "
        "neighbours) or after it ('after')",
        choices=("before", "after"),
    )


@dataclass
class PointNoise:
    """The measured noise of a point cloud (:func:`pair_noise`).

    Attributes:
        sigma: the pooled robust scale (m) of the points' distances to their local quadrics.
        per_pair: ``{pair index: sigma (m)}``.
        residuals: ``(N,)`` each point's distance to its local quadric (m; NaN where fewer than
            8 facing points in its fit).
    """

    sigma: float
    per_pair: dict[int, float]
    residuals: torch.Tensor


def _surface_residuals(p: torch.Tensor, n: torch.Tensor, k: int, cos_min: float) -> torch.Tensor:
    """``(M,)`` distances of the points ``p (M, 3)`` (normals ``n (M, 3)``) to the quadric
    ``w = a u^2 + b u v + c v^2 + d u + e v + f`` fitted by least squares through themselves
    and their ``k`` nearest facing neighbours, in the frame of their PCA plane centred on the
    point (so the distance is ``|f|``): a quadric, so a curved surface's exact points read
    (almost) zero."""
    m = p.shape[0]
    kk = min(k + 1, m)
    idx = knn_indices(p[None], p[None], kk)[0]  # (M, kk), the point itself first
    q = p[idx]  # (M, kk, 3); the point itself first
    w = ((n[idx] * n[:, None, :]).sum(-1) > cos_min).to(p.dtype)
    W = w.sum(-1)
    c = (w[..., None] * q).sum(1) / W.clamp_min(1)[:, None]
    d = (q - c[:, None, :]) * w[..., None]
    frame = torch.linalg.eigh(d.transpose(1, 2) @ (q - c[:, None, :])).eigenvectors  # (M, 3, 3)
    loc = (q - p[:, None, :]) @ frame  # (M, kk, 3): w (the normal), then u, v
    wn, u, v = loc[..., 0], loc[..., 1], loc[..., 2]
    A = torch.stack([u * u, u * v, v * v, u, v, torch.ones_like(u)], -1) * w[..., None]
    scale = (u * u + v * v).mean(-1).clamp_min(1e-30)  # a ridge at the neighbourhood's scale
    ridge = torch.diag(torch.tensor([1e-9, 1e-9, 1e-9, 1e-9, 1e-9, 0.0], dtype=p.dtype))
    AtA = A.transpose(1, 2) @ A + ridge.to(p.device) * (scale * scale)[:, None, None]
    coef = torch.linalg.solve(AtA, (A * (wn * w)[..., None]).sum(1, keepdim=True).transpose(1, 2))
    r = coef[:, 5, 0].abs()
    return torch.where(W >= 8, r, torch.full_like(r, float("nan")))


def pair_noise(
    points: torch.Tensor,
    normals: torch.Tensor,
    pair: torch.Tensor,
    k: int = 24,
    cos_min: float = 0.5,
) -> PointNoise:
    """The noise of pair points ``points (N, 3)`` (normals ``(N, 3)``, pair index ``pair
    (N,)``) about their local quadrics (:func:`_surface_residuals`), each pair measured on its
    own points (module doc).

    The robust scale is ``1.4826 x median(r) / sqrt(1 - 6 / (k + 1))``: for points spread with
    a Gaussian of ``sigma`` about a surface, the distance of each to a quadric fitted through
    ``k + 1`` of them (6 parameters, the point among them) has about ``sigma^2 (1 - 6 / (k +
    1))`` of variance (a choice checked on synthetic caps: 0.1 and 0.3 mm read 0.105 and
    0.333 mm, tests/fullmodel/test_denoise.py). Returns a :class:`PointNoise`; a pair with
    fewer than ``k + 1`` points is left out (its residuals NaN).
    """
    check_shape(points, "N 3", "points")
    check_shape(normals, "N 3", "normals", dims={"N": points.shape[0]})
    check_shape(pair, "N", "pair", dims={"N": points.shape[0]})
    res = torch.full((points.shape[0],), float("nan"), dtype=points.dtype, device=points.device)
    fix = 1.4826 / math.sqrt(1.0 - 6.0 / (k + 1))
    per: dict[int, float] = {}
    for j in torch.unique(pair).tolist():  # a few pairs: one plane fit per pair, batched
        sel = torch.nonzero(pair == j)[:, 0]
        if sel.numel() < k + 1:
            continue
        r = _surface_residuals(points[sel], normals[sel], k, cos_min)
        res[sel] = r
        ok = r[torch.isfinite(r)]
        if ok.numel():
            per[int(j)] = float(fix * ok.median())
    ok = res[torch.isfinite(res)]
    sigma = float(fix * ok.median()) if ok.numel() else 0.0
    return PointNoise(sigma, per, res)


def smooth_along_normals(
    points: torch.Tensor,
    normals: torch.Tensor,
    radius: float,
    range_scale: float,
    *,
    neighbours: int = 64,
    cos_min: float = 0.5,
    iters: int = 1,
    chunk: int = 1 << 15,
) -> torch.Tensor:
    """``points (N, 3)`` moved along their unit ``normals (N, 3)`` by the weighted mean offset
    of their neighbours (a bilateral filter; module doc): ``(N, 3)``, the inputs' dtype and
    device.

    The neighbours are the ``neighbours`` nearest points within ``radius`` (m) whose normals'
    cosine with the point's is above ``cos_min``; the weight of neighbour ``j`` of point ``i``
    is ``exp(-(|p_j - p_i| / radius)^2) exp(-t_ij^2 / (2 range_scale^2))``, ``t_ij = (p_j
    - p_i) . n_i`` its offset along the normal. The point itself is its own first neighbour
    (offset 0) and the mean's denominator holds one more unit weight, so a point counts twice
    toward staying put. ``iters`` passes with the neighbourhoods found once.
    """
    check_shape(points, "N 3", "points")
    check_shape(normals, "N 3", "normals", dims={"N": points.shape[0]})
    if not (radius > 0 and range_scale > 0):
        raise ShapeError(
            f"smooth_along_normals: expected radius > 0 and range_scale > 0, found {radius} "
            f"and {range_scale}"
        )
    N = points.shape[0]
    kk = min(int(neighbours), N)
    n = normals / normals.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    pts = points.detach()
    idx = knn_indices(pts[None], pts[None], kk)[0]  # (N, kk), the point itself first
    dist = (pts[idx] - pts[:, None, :]).norm(dim=-1)
    ok = dist < radius
    w_space = torch.exp(-((dist / radius) ** 2)) * ok.to(points.dtype)
    p = points.detach().clone()
    for _ in range(int(iters)):
        out = p.clone()
        for a in range(0, N, chunk):  # chunks of points: bounded memory
            sl = slice(a, min(N, a + chunk))
            ii, ni = idx[sl], n[sl]
            t = ((p[ii] - p[sl, None, :]) * ni[:, None, :]).sum(-1)  # (c, k)
            w = w_space[sl] * ((n[ii] * ni[:, None, :]).sum(-1) > cos_min).to(p.dtype)
            w = w * torch.exp(-0.5 * (t / range_scale) ** 2)
            move = (w * t).sum(-1) / (1.0 + w.sum(-1))  # one more unit weight at offset 0
            out[sl] = p[sl] + move[:, None] * ni
        p = out
    return p


def clip_to_hull(
    points: torch.Tensor,
    normals: torch.Tensor,
    outside: torch.Tensor,
    limit: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``points (N, 3)`` whose distance outside the visual hull ``outside (N,)`` (m, positive
    outside: the hull's signed distance at the points) is above ``limit`` (m) moved back along
    their unit ``normals (N, 3)`` by the excess ``outside - limit``; the others unchanged.

    The object lies inside its hull, so a point well outside it is wrong; the move is along
    the point's own normal (its surface's outward direction), by the excess measured along the
    hull's: where the two differ by an angle ``a`` the point ends ``(1 - cos a)`` of the excess
    short of ``limit`` (never past it). Returns ``(points (N, 3), moved (N,) bool)``, the
    inputs' dtype and device."""
    check_shape(points, "N 3", "points")
    check_shape(normals, "N 3", "normals", dims={"N": points.shape[0]})
    check_shape(outside, "N", "outside", dims={"N": points.shape[0]})
    if not limit >= 0:
        raise ShapeError(f"clip_to_hull: expected a limit >= 0, found {limit}")
    n = normals / normals.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    excess = (outside.to(points) - limit).clamp_min(0.0)
    return points - excess[:, None] * n, excess > 0


@dataclass
class DenoiseRecord:
    """What :func:`denoise_pair_points` did: ``noise`` the measure (:class:`PointNoise`),
    ``applied`` whether the gate let the smoothing act, ``moved_median`` the points' median
    move (m; 0 where not applied), ``clipped`` how many points ``hull_clip`` moved."""

    noise: PointNoise
    applied: bool
    moved_median: float
    clipped: int = 0


def denoise_pair_points(
    points: torch.Tensor,
    normals: torch.Tensor,
    pair: torch.Tensor,
    settings: PointDenoiseSettings,
    voxel: float,
    signed_distance: Callable[[torch.Tensor], torch.Tensor] | None = None,
) -> tuple[torch.Tensor, DenoiseRecord]:
    """The pair points ``points (N, 3)`` (normals ``(N, 3)``, pair index ``(N,)``) smoothed
    along their normals where their measured noise is at least ``settings.noise_min`` voxels of
    size ``voxel`` (m); below the gate (or with ``noise_min`` None) ``points`` itself is
    returned. With ``settings.hull_clip`` (and only where the gate opens) the points farther
    outside the hull than that are moved back first (:func:`clip_to_hull`; or after, with
    ``hull_clip_at`` 'after'), ``signed_distance(p (M, 3)) -> (M,)`` giving the hull's signed
    distance (m, positive outside). Returns ``(points (N, 3), DenoiseRecord)``."""
    s = settings
    if s.hull_clip is not None and signed_distance is None:
        raise ShapeError("denoise.hull_clip: expected the hull's signed distance, found none")
    noise = pair_noise(points, normals, pair, s.k, s.cos_min)
    if s.noise_min is None or not noise.sigma >= s.noise_min * voxel:
        return points, DenoiseRecord(noise, False, 0.0)
    out, clipped = points, 0

    def clip(p: torch.Tensor) -> tuple[torch.Tensor, int]:
        q, moved = clip_to_hull(p, normals, signed_distance(p).to(p), s.hull_clip * voxel)
        return q, int(moved.sum())

    if s.hull_clip is not None and s.hull_clip_at == "before":
        out, clipped = clip(out)
    out = smooth_along_normals(
        out, normals, s.radius * voxel, s.range_sigmas * noise.sigma,
        neighbours=s.neighbours, cos_min=s.cos_min, iters=s.iters,
    )  # fmt: skip
    if s.hull_clip is not None and s.hull_clip_at == "after":
        out, clipped = clip(out)
    moved = float((out - points).norm(dim=-1).median()) if points.shape[0] else 0.0
    return out, DenoiseRecord(noise, True, moved, clipped)


__all__ = [
    "DenoiseRecord",
    "clip_to_hull",
    "PointDenoiseSettings",
    "PointNoise",
    "denoise_pair_points",
    "pair_noise",
    "smooth_along_normals",
]
