"""Ray casts into depth maps with the projection taken out of the Newton loop.

A point ``o + t d`` of an incident ray projects by ``P = [M | b]`` to the homogeneous pixel
``xh(t) = (M o + b) + t (M d)``: affine in ``t``. The rays, their cameras and the grid size are
fixed for a level, so the two ``(B, N, 3)`` coefficient tensors (:func:`affine_rays`, in the
normalised coordinates ``grid_sample`` takes, ``x = 2 u / (W - 1) - 1``) are formed once per
level, and every Newton step of a cast costs an add, a multiply, a divide and one
``grid_sample`` of ``2 N`` points (the residual at ``t`` and at ``t + h``) instead of a batched
3 x 3 product, a projection, a coordinate conversion and a concatenation per step
(:func:`torchrecon.surface.packed.intersect_packed`: the same iteration, the same stops and the
same flags; values equal to float rounding, tested). The differentiable step at the end is one
``grid_sample`` with the gradient through the depth map and the projection's derivative at the
converged ``t`` (analytic, no re-projection in the graph).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from torchrecon.shape_check import check_shape
from torchrecon.surface.pnc import CAST_SLOPE_STEP, cast_newton_step, nonzero_depth


def affine_rays(
    o: torch.Tensor, d: torch.Tensor, P: torch.Tensor, size: tuple[int, int]
) -> tuple[torch.Tensor, torch.Tensor]:
    """The coefficients of the rays' projections in normalised grid coordinates.

    Args:
        o, d: ``(B, N, 3)`` ray origins and directions (world).
        P: ``(B, 3, 4)`` projection matrices of the cameras whose depth maps the rays meet.
        size: ``(H, W)`` of those depth maps.

    Returns:
        ``A, C (B, N, 3)``: ``A + t C`` is the point ``o + t d`` as ``(x z, y z, z)`` with
        ``(x, y)`` the ``grid_sample`` coordinates (``align_corners=True``) and ``z`` the
        camera depth.
    """
    check_shape(o, "B N 3", "o")
    check_shape(d, "B N 3", "d", dims={"B": o.shape[0], "N": o.shape[1]})
    check_shape(P, "B 3 4", "P", dims={"B": o.shape[0]})
    H, W = int(size[0]), int(size[1])
    At, b = P[:, :, :3].transpose(1, 2), P[:, None, :, 3]
    s = torch.tensor(
        [2.0 / max(W - 1, 1), 2.0 / max(H - 1, 1), 1.0], dtype=o.dtype, device=o.device
    )
    # (x_n z, y_n z, z) = (s_x u z - z, s_y v z - z, z): one 3 x 3 map on the homogeneous pixel
    T = torch.diag(s)
    T[2, :2] = -1.0
    Ao = (o @ At + b) @ T
    Cd = (d @ At) @ T
    return Ao, Cd


def intersect_affine(
    A: torch.Tensor,
    C: torch.Tensor,
    depth: torch.Tensor,
    t_init: torch.Tensor,
    iters: int = 10,
    tol: float = 1e-7,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Where rays meet depth maps, by Newton steps on ``g(t) = z(t) - depth(uv(t))`` (the
    iteration of :func:`torchrecon.surface.packed.intersect_packed`: a finite-difference slope,
    the step clipped to 5 cm, ``t >= 0``).

    Args:
        A, C: ``(B, N, 3)`` the rays' projections (:func:`affine_rays`).
        depth: ``(B, H, W)`` depth maps (the gradient flows into them).
        t_init: ``(B, N)`` starts.
        iters: Newton steps.
        tol: the residual (metres) below which a ray meets its surface.

    Returns:
        ``t (B, N)`` (differentiable in ``depth``), the met points' normalised grid
        coordinates ``(B, N, 2)`` (differentiable through ``t``) and ``ok (B, N)`` bool (the
        residual below ``tol``, a slope steeper than 0.05, inside the grid, finite).
    """
    check_shape(A, "B N 3", "A")
    check_shape(C, "B N 3", "C", dims={"B": A.shape[0], "N": A.shape[1]})
    check_shape(depth, "B H W", "depth", dims={"B": A.shape[0]})
    check_shape(t_init, "B N", "t_init", dims={"B": A.shape[0], "N": A.shape[1]})
    B, N = int(A.shape[0]), int(A.shape[1])
    h = CAST_SLOPE_STEP
    Dg = depth.detach()[:, None]
    hs = torch.tensor([0.0, h], dtype=A.dtype, device=A.device)
    A2, C2 = A[:, :, None, :], C[:, :, None, :]  # (B, N, 1, 3): t and t + h as one batch
    with torch.no_grad():
        t = t_init.detach()
        for k in range(iters + 1):
            xh = A2 + (t[..., None] + hs)[..., None] * C2  # (B, N, 2, 3)
            z = xh[..., 2]
            gr = xh[..., :2] / nonzero_depth(z)[..., None]
            samp = F.grid_sample(
                Dg, gr.reshape(B, 2 * N, 1, 2), mode="bilinear", padding_mode="border",
                align_corners=True,
            ).reshape(B, N, 2)  # fmt: skip
            gg = z - samp
            g0 = gg[..., 0]
            slope = (gg[..., 1] - g0) / h
            if k == iters:
                break
            t = cast_newton_step(t, g0, slope)
        grid = gr[:, :, 0]  # (B, N, 2) at t
        inside = grid.abs().amax(-1) <= 1.0
        ok = (g0.abs() < tol) & (slope.abs() > 0.05) & inside & torch.isfinite(g0)
        inv_slope = torch.where(ok, 1.0 / torch.where(ok, slope, torch.ones_like(slope)), 0.0)
        # d grid / d t at t: (C_xy z - xh_xy C_z) / z^2
        x0 = xh[:, :, 0]
        z0 = nonzero_depth(x0[..., 2])
        dgrid = (C[..., :2] - grid * C[..., 2:]) / z0[..., None]
    s = F.grid_sample(
        depth[:, None], grid.reshape(B, N, 1, 2), mode="bilinear", padding_mode="border",
        align_corners=True,
    ).reshape(B, N)  # fmt: skip
    dt = (s - s.detach()) * inv_slope  # 0 in value; d t / d depth = d depth(uv) / d depth / slope
    return t + dt, grid + dt[..., None] * dgrid, ok


def sample_normalised(grid_cf: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
    """Bilinear samples ``(B, N, C)`` of ``grid_cf (B, C, H, W)`` at normalised coordinates
    ``g (B, N, 2)`` (border padding, ``align_corners=True``)."""
    B, N = int(g.shape[0]), int(g.shape[1])
    out = F.grid_sample(
        grid_cf, g.reshape(B, N, 1, 2).to(grid_cf.dtype), mode="bilinear",
        padding_mode="border", align_corners=True,
    )  # fmt: skip
    return out[..., 0].transpose(1, 2)
