"""Packed PNC problems: ``B`` independent coupled problems on one grid size solved as one.

The coupled energy of :mod:`torchrecon.surface.pnc` is evaluated for ``B`` problems at once
(:func:`packed_energy`): depths ``(B, 2, H, W)``, one IOR per problem ``(B,)``, per-problem
cameras, correspondences, masks and frozen term masks, one energy per problem ``(B,)``. There is
no Python loop over the problems inside the energy: the PCA normals run on ``(2 B, H, W)`` grids,
the ray casts on ``(B, N)`` rays with per-problem projection matrices, ``grid_sample`` on a batch
of ``B`` maps. Because the problems do not interact, the gradient of the summed energy with
respect to one problem's depths is that problem's own gradient, and Adam is element-wise, so one
optimiser step on the packed parameters is one step of every problem: a packed solve gives what
the problems give solved one after the other (to float rounding; tested).

Two users: the profile searches (:func:`packed_solve` runs the candidates of a round, e.g. the
offsets ``+-h`` or the indices ``n +- h``, as one problem) and :func:`reconstruct_packed`, which
runs the whole schedule of ``P`` view pairs in lock step (every inner solve of every pair's
search packed together; with ``PNCConfig.packed_lbfgs`` the converged refinement's L-BFGS solves
and the polish too, by :func:`~torchrecon.surface.batched_lbfgs.batched_lbfgs`), with one IOR
per pair or one shared by all pairs. The coarse levels are
overhead-bound (per-op cost dominates on small tensors), which is what packing saves.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import torch
import torch.nn.functional as F

from torchrecon.errors import ShapeError, TorchreconError
from torchrecon.geometry.normals import grid_window_gather, grid_window_select, pca_normals_grid
from torchrecon.optim import Stage, StepRecord, minimize
from torchrecon.shape_check import check_shape
from torchrecon.surface import pnc
from torchrecon.surface.affine_cast import affine_rays, intersect_affine, sample_normalised
from torchrecon.surface.pnc import (
    PNCConfig,
    PNCLevel,
    pnc_term,
    robust_pnc,
    smoothness,
    snell_normals_path,
)


# ============================================================================ packed level
@dataclass
class PackedLevel:
    """``B`` problems' :class:`~torchrecon.surface.pnc.PNCLevel` s of one grid size, stacked.

    Attributes:
        rays: ``(B, 2, H, W, 3)`` pixel rays (camera z = 1); centers ``(B, 2, 3)``;
            footprint ``(B, 2)``; proj ``(B, 2, 3, 4)`` projection matrices; zrow ``(B, 2, 4)``
            the camera-z row of each view's world-to-camera transform.
        sup: ``(B, 2, H, W)`` bool, the valid correspondences.
        pix: per view ``(N_v,)`` the pixels valid in any problem; m: per view ``(B, N_v)`` valid
            in the problem; o, d: per view ``(B, N_v, 3)`` incident rays.
        t_cache: per view ``(B, N_v)`` warm starts of the ray casts or None.
        fixed: ``(front, back)`` frozen term masks ``(B, N)`` or None; n_fixed ``(B,)``.
        pca_select: ``(M,)`` the PCA windows to solve (:func:`~torchrecon.geometry.normals.
            grid_window_select` of ``sup``, set by :meth:`fix_select`) or None (found at every
            evaluation); with it the energy has no data-dependent shape inside. pca_gather:
            ``(window**2 M,)`` their pixels (:func:`~torchrecon.geometry.normals.
            grid_window_gather`, set with it): the windows gathered, not the grid unfolded.
        robust_s: ``(B,)`` the scale-adaptive robust scales held for the phase (the levels'
            :attr:`~torchrecon.surface.pnc.PNCLevel.robust_s`, where every level has one) or
            None.
        cast_tol: the ray casts' residual below which a ray meets its surface (metres;
            :func:`intersect_packed`'s ``tol``).
        seg_ref: ``(B,)`` the segment-weighted residual's lengths (the levels'
            :attr:`~torchrecon.surface.pnc.PNCLevel.seg_ref`, where any level has one) or None.
        affine_cast: the ray casts by :func:`~torchrecon.surface.affine_cast.intersect_affine`
            (the projection out of the Newton loop; ``PNCConfig.affine_cast``); affine: its
            rays' coefficients ``(2 B, n, 3)`` (both views, padded as :func:`_cast_both` pads
            them), formed at the first cast and kept (None: not yet).
    """

    rays: torch.Tensor
    centers: torch.Tensor
    footprint: torch.Tensor
    proj: torch.Tensor
    zrow: torch.Tensor
    sup: torch.Tensor
    pix: list[torch.Tensor]
    m: list[torch.Tensor]
    o: list[torch.Tensor]
    d: list[torch.Tensor]
    pca_min_valid: int = 9
    full_shape: tuple[int, int] | None = None
    t_cache: list[torch.Tensor | None] | None = None
    fixed: tuple[torch.Tensor, torch.Tensor] | None = None
    n_fixed: torch.Tensor | None = None
    pca_select: torch.Tensor | None = None
    robust_s: torch.Tensor | None = None
    pca_gather: torch.Tensor | None = None
    cast_tol: float = 1e-7
    affine_cast: bool = False
    affine: tuple[torch.Tensor, torch.Tensor] | None = None
    seg_ref: torch.Tensor | None = None

    @property
    def batch(self) -> int:
        return int(self.rays.shape[0])

    @classmethod
    def from_levels(cls, levels: Sequence[PNCLevel]) -> PackedLevel:
        """Stack ``B`` levels (one grid size; a level may appear several times)."""
        if not levels:
            raise ShapeError("levels: expected at least one level, found none")
        shapes = {tuple(lv.rays.shape) for lv in levels}
        if len(shapes) != 1:
            raise ShapeError(f"levels: expected one grid size to pack, found {sorted(shapes)}")
        uniq: dict[int, PNCLevel] = {}
        for lv in levels:
            uniq.setdefault(id(lv), lv)
        per = {}
        for key, lv in uniq.items():
            cams = [c.camera for c in lv.corr]
            per[key] = (
                torch.stack([c.projection_matrices()[0] for c in cams]).to(lv.rays),
                torch.stack([c.T_cam_world[0, 2] for c in cams]).to(lv.rays),
                torch.stack([c.valid for c in lv.corr]),
            )
        idx = [id(lv) for lv in levels]
        sup = torch.stack([per[k][2] for k in idx])  # (B, 2, H, W)
        pix, m, o, d = [], [], [], []
        for v in (0, 1):
            any_v = sup[:, v].reshape(len(idx), -1).any(0)
            pv = torch.nonzero(any_v).squeeze(1)
            pix.append(pv)
            m.append(sup[:, v].reshape(len(idx), -1)[:, pv])
            o.append(torch.stack([lv.corr[v].in_point.reshape(-1, 3)[pv] for lv in levels]))
            d.append(torch.stack([lv.corr[v].in_dir.reshape(-1, 3)[pv] for lv in levels]))
            # rays invalid in a problem (valid in another) get a harmless ray
            d[-1] = torch.where(m[-1][..., None], d[-1], levels[0].rays[v].reshape(-1, 3)[pv])
        return cls(
            rays=torch.stack([lv.rays for lv in levels]),
            centers=torch.stack([lv.centers for lv in levels]),
            footprint=torch.stack([lv.footprint for lv in levels]),
            proj=torch.stack([per[k][0] for k in idx]),
            zrow=torch.stack([per[k][1] for k in idx]),
            sup=sup, pix=pix, m=m, o=o, d=d,
            pca_min_valid=levels[0].pca_min_valid, full_shape=levels[0].full_shape,
            robust_s=(
                torch.stack([lv.robust_s for lv in levels]).to(levels[0].rays)
                if all(lv.robust_s is not None for lv in levels) else None
            ),
            seg_ref=(
                torch.tensor([lv.seg_ref for lv in levels], dtype=levels[0].rays.dtype,
                             device=levels[0].rays.device)
                if any(lv.seg_ref > 0 for lv in levels) else None
            ),
        )  # fmt: skip

    def reset_cache(self) -> None:
        self.t_cache = None

    def fix_select(self, window: int) -> None:
        """Find the PCA windows and their pixels once (:attr:`pca_select`,
        :attr:`pca_gather`): the mask is fixed for the level, so every evaluation of a solve
        uses them (the same normals, bit for bit, without a search or a whole-grid unfold)."""
        B2, H, W = 2 * self.batch, int(self.sup.shape[-2]), int(self.sup.shape[-1])
        self.pca_select = grid_window_select(self.sup.reshape(B2, H, W), window, self.pca_min_valid)
        self.pca_gather = grid_window_gather(self.pca_select, (B2, H, W), window)

    def unfreeze(self) -> None:
        self.fixed, self.n_fixed = None, None

    def take(self, idx: torch.Tensor, window: int) -> PackedLevel:
        """The problems ``idx (A,)`` (ascending) of this level as a level of ``A`` problems:
        every per-problem tensor gathered (the rays, cameras, masks, frozen term masks, robust
        scales, ray-cast warm starts), the pixel lists kept (the union over all ``B``
        problems: a problem's terms do not depend on it), the PCA windows of :meth:`fix_select`
        re-indexed (the same windows of each problem). ``window``: the PCA window the
        selection was made for."""
        check_shape(idx, "A", "idx")
        B = self.batch
        pick = lambda x: None if x is None else x.index_select(0, idx)  # noqa: E731
        sel = gat = None
        if self.pca_select is not None:
            H, W = int(self.sup.shape[-2]), int(self.sup.shape[-1])
            new = torch.full((B,), -1, dtype=torch.long, device=idx.device)
            new[idx] = torch.arange(idx.shape[0], device=idx.device)
            grid, rem = self.pca_select // (H * W), self.pca_select % (H * W)
            to = new.to(grid.device)[grid // 2]
            keep = to >= 0
            sel = (2 * to[keep] + grid[keep] % 2) * (H * W) + rem[keep]
            gat = grid_window_gather(sel, (2 * int(idx.shape[0]), H, W), window)
        return PackedLevel(
            rays=pick(self.rays), centers=pick(self.centers), footprint=pick(self.footprint),
            proj=pick(self.proj), zrow=pick(self.zrow), sup=pick(self.sup), pix=self.pix,
            m=[pick(x) for x in self.m], o=[pick(x) for x in self.o],
            d=[pick(x) for x in self.d], pca_min_valid=self.pca_min_valid,
            full_shape=self.full_shape,
            t_cache=None if self.t_cache is None else [pick(t) for t in self.t_cache],
            fixed=None if self.fixed is None else (pick(self.fixed[0]), pick(self.fixed[1])),
            n_fixed=pick(self.n_fixed), pca_select=sel, robust_s=pick(self.robust_s),
            pca_gather=gat, cast_tol=self.cast_tol, affine_cast=self.affine_cast,
            seg_ref=pick(self.seg_ref),
            affine=None if self.affine is None else tuple(
                torch.cat([x.index_select(0, idx), x.index_select(0, idx + B)])
                for x in self.affine
            ),
        )  # fmt: skip

    def put_cache(self, idx: torch.Tensor, sub: PackedLevel) -> None:
        """Write the ray-cast warm starts of ``sub`` (this level's problems ``idx``,
        :meth:`take`) back into this level's rows ``idx``."""
        if sub.t_cache is None:
            return
        if self.t_cache is None:
            self.t_cache = [None, None]
        for v, t in enumerate(sub.t_cache):
            if t is None:
                continue
            cur = self.t_cache[v]
            if cur is None:  # never cast in full (not reached: a solve's first cast is)
                continue
            cur = cur.clone()
            cur[idx] = t
            self.t_cache[v] = cur


def _project_b(x: torch.Tensor, P: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Pixels ``(B, N, 2)`` and depths ``(B, N)`` of points ``x (B, N, 3)`` by ``P (B, 3, 4)``."""
    return _project_ab(x, P[:, :, :3].transpose(1, 2), P[:, None, :, 3])


def _project_ab(
    x: torch.Tensor, At: torch.Tensor, b: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`_project_b` with the projection split once: ``At = P[:, :, :3]^T (B, 3, 3)``,
    ``b = P[:, None, :, 3] (B, 1, 3)`` (the same arithmetic; a ray cast projects many times)."""
    xh = x @ At + b
    z = xh[..., 2]
    return xh[..., :2] / pnc.nonzero_depth(z)[..., None], z


def _sample_b(grid: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """Bilinear samples of ``grid (B, H, W, C)`` at ``uv (B, N, 2)`` -> ``(B, N, C)`` (as
    :func:`~torchrecon.surface.pnc.sample_grid`, per problem)."""
    return _sample_cf(grid.permute(0, 3, 1, 2), uv)


def _sample_cf(grid_cf: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """:func:`_sample_b` of a channels-first grid ``(B, C, H, W)`` (permuted once by a caller
    that samples it many times)."""
    H, W = grid_cf.shape[-2:]
    x = 2.0 * uv[..., 0] / max(W - 1, 1) - 1.0
    y = 2.0 * uv[..., 1] / max(H - 1, 1) - 1.0
    return sample_normalised(grid_cf, torch.stack([x, y], -1))


def intersect_packed(
    o: torch.Tensor,
    d: torch.Tensor,
    depth: torch.Tensor,
    P: torch.Tensor,
    t_init: torch.Tensor,
    iters: int = 10,
    tol: float = 1e-7,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`~torchrecon.surface.pnc.intersect_depth_map` for ``B`` problems at once: rays
    ``o, d (B, N, 3)``, depth maps ``(B, H, W)``, projection matrices ``P (B, 3, 4)``, starts
    ``t_init (B, N)``. Returns ``t (B, N)`` (differentiable in ``depth``), ``uv (B, N, 2)``,
    ``ok (B, N)``."""
    check_shape(o, "B N 3", "o")
    check_shape(depth, "B H W", "depth", dims={"B": o.shape[0]})
    Dg = depth.detach()[:, None]  # (B, 1, H, W): channels first, as grid_sample takes it
    h = pnc.CAST_SLOPE_STEP
    N = o.shape[1]

    o2, d2 = o.repeat(1, 2, 1), d.repeat(1, 2, 1)  # the rays at t and t + h, built once
    At, b = P[:, :, :3].transpose(1, 2), P[:, None, :, 3]  # the projection, split once

    def g(t: torch.Tensor, grid_cf: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        o_, d_ = (o, d) if t.shape[1] == N else (o2, d2)
        uv, z = _project_ab(o_ + t[..., None] * d_, At, b)
        return z - _sample_cf(grid_cf, uv)[..., 0], uv

    with torch.no_grad():
        t = t_init.detach().clone()
        for k in range(iters + 1):
            tt = torch.cat([t, t + h], 1)
            gg, uv2 = g(tt, Dg)
            g0, g1 = gg[:, :N], gg[:, N:]
            slope = (g1 - g0) / h
            if k == iters:
                uv = uv2[:, :N]
                break
            t = pnc.cast_newton_step(t, g0, slope)
    H, W = depth.shape[-2:]
    inside = (uv[..., 0] >= 0) & (uv[..., 0] <= W - 1) & (uv[..., 1] >= 0) & (uv[..., 1] <= H - 1)
    ok = (g0.abs() < tol) & (slope.abs() > 0.05) & inside & torch.isfinite(g0)
    slope_safe = torch.where(ok, slope, torch.ones_like(slope))
    gd, _ = g(t, depth[:, None])
    t_out = t - torch.where(ok, gd - gd.detach(), torch.zeros_like(gd)) / slope_safe
    uv_out, _ = _project_ab(o + t_out[..., None] * d, At, b)
    return t_out, uv_out, ok


def _pad_rays(x: torch.Tensor, n: int) -> torch.Tensor:
    """``x (B, N_v, ...)`` padded to ``n`` entries with copies of its last one."""
    if int(x.shape[1]) == n:
        return x
    return torch.cat([x, x[:, -1:].expand(x.shape[0], n - int(x.shape[1]), *x.shape[2:])], 1)


def _affine(plv: PackedLevel) -> tuple[torch.Tensor, torch.Tensor]:
    """The rays' projection coefficients of both views ``(2 B, n, 3)`` (view 0's rays into
    view 1's map, then view 1's into view 0's; padded to ``n`` as :func:`_cast_both` pads),
    formed once per level (:attr:`PackedLevel.affine`)."""
    if plv.affine is None:
        n = max(int(plv.o[v].shape[1]) for v in (0, 1))
        H, W = int(plv.sup.shape[-2]), int(plv.sup.shape[-1])
        plv.affine = affine_rays(
            torch.cat([_pad_rays(plv.o[v], n) for v in (0, 1)]),
            torch.cat([_pad_rays(plv.d[v], n) for v in (0, 1)]),
            torch.cat([plv.proj[:, 1], plv.proj[:, 0]]), (H, W),
        )  # fmt: skip
    return plv.affine


def _cast_both(
    depths: torch.Tensor,
    plv: PackedLevel,
    t0s: Sequence[torch.Tensor],
    warms: Sequence[bool],
    newton_iters: int,
) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
    """The ray casts of both views (view ``v``'s incident rays into view ``1 - v``'s depth map,
    ``depths (B, 2, H, W)``, starts ``t0s[v] (B, N_v)``) as one :func:`intersect_packed` of
    ``2 B`` problems: the cast is a fixed chain of small ops (per-op overhead dominates on the
    coarse grids), so one chain for both views halves its cost there. The rays of the view with
    fewer pixels are padded with copies of its last ray (finite; dropped after). The same
    arithmetic per ray as two casts (tested bit for bit). Returns per view ``(t, uv, ok)``;
    with :attr:`PackedLevel.affine_cast` the casts are
    :func:`~torchrecon.surface.affine_cast.intersect_affine` 's and ``uv`` is in normalised
    grid coordinates."""
    iters = [min(newton_iters, 4) if wm else newton_iters for wm in warms]
    ns = [int(plv.o[v].shape[1]) for v in (0, 1)]
    B = depths.shape[0]
    if plv.affine_cast:
        A, C = _affine(plv)
        if iters[0] != iters[1] or min(ns) == 0:
            return [
                intersect_affine(A[v * B : (v + 1) * B, : ns[v]], C[v * B : (v + 1) * B, : ns[v]],
                                 depths[:, 1 - v], t0s[v], iters=iters[v], tol=plv.cast_tol)
                for v in (0, 1)
            ]  # fmt: skip
        t0 = torch.cat([_pad_rays(t0s[v], max(ns)) for v in (0, 1)])
        t, uv, ok = intersect_affine(
            A, C, torch.cat([depths[:, 1], depths[:, 0]]), t0, iters=iters[0], tol=plv.cast_tol
        )
    elif iters[0] != iters[1] or min(ns) == 0:
        return [
            intersect_packed(plv.o[v], plv.d[v], depths[:, 1 - v], plv.proj[:, 1 - v], t0s[v],
                             iters=iters[v], tol=plv.cast_tol)
            for v in (0, 1)
        ]  # fmt: skip
    else:
        n = max(ns)
        o = torch.cat([_pad_rays(plv.o[v], n) for v in (0, 1)])
        d = torch.cat([_pad_rays(plv.d[v], n) for v in (0, 1)])
        t0 = torch.cat([_pad_rays(t0s[v], n) for v in (0, 1)])
        t, uv, ok = intersect_packed(
            o, d, torch.cat([depths[:, 1], depths[:, 0]]),
            torch.cat([plv.proj[:, 1], plv.proj[:, 0]]), t0, iters=iters[0], tol=plv.cast_tol,
        )  # fmt: skip
    return [(t[v * B : (v + 1) * B, : ns[v]], uv[v * B : (v + 1) * B, : ns[v]],
             ok[v * B : (v + 1) * B, : ns[v]]) for v in (0, 1)]  # fmt: skip


def _normalize(x: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    return x / torch.sqrt((x * x).sum(-1, keepdim=True) + eps)


def packed_terms(
    depths: torch.Tensor,
    ior: torch.Tensor,
    plv: PackedLevel,
    window: int = 3,
    newton_iters: int = 10,
    update_cache: bool = True,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-pixel terms of ``B`` problems: ``e_front, e_back (B, N)`` (0 where masked) and
    ``ok_front, ok_back (B, N)`` for depths ``(B, 2, H, W)`` and indices ``ior (B,)``; ``N`` the
    entries of view 0 then view 1 (:attr:`PackedLevel.pix`)."""
    B, _, H, W = depths.shape
    check_shape(depths, "B 2 H W", "depths", dims={"B": plv.batch})
    pts = plv.centers[:, :, None, None, :] + depths[..., None] * plv.rays  # (B, 2, H, W, 3)
    P, P_ok = pca_normals_grid(
        pts.reshape(2 * B, H, W, 3), plv.sup.reshape(2 * B, H, W), window=window,
        viewpoint=plv.centers.reshape(2 * B, 3), min_valid=plv.pca_min_valid,
        select=plv.pca_select, gather=plv.pca_gather,
    )  # fmt: skip
    P, P_ok = P.reshape(B, 2, H, W, 3), P_ok.reshape(B, 2, H, W)
    eta = ior.reshape(B, 1, 1)
    if plv.t_cache is None:
        plv.t_cache = [None, None]
    t0s, warms = [], []
    for v in (0, 1):
        w = 1 - v
        o, d = plv.o[v], plv.d[v]
        t0 = plv.t_cache[v]
        warms.append(t0 is not None)
        if t0 is None:
            Dw = depths[:, w].detach().reshape(B, -1)
            zw = torch.where(plv.sup[:, w].reshape(B, -1), Dw, torch.nan).nanmedian(1).values
            zr = plv.zrow[:, w]  # (B, 4)
            oz = (o * zr[:, None, :3]).sum(-1) + zr[:, None, 3]
            dz = (d * zr[:, None, :3]).sum(-1)
            t0 = (zw[:, None] - oz) / torch.where(dz.abs() > 1e-6, dz, torch.ones_like(dz))
            t0 = t0.clamp_min(0)
        t0s.append(t0)
    casts = _cast_both(depths, plv, t0s, warms, newton_iters)
    ef, eb, okf, okb = [], [], [], []
    for v in (0, 1):
        w = 1 - v
        pix, o, d = plv.pix[v], plv.o[v], plv.d[v]
        t, uvw, ok = casts[v]
        if update_cache:
            plv.t_cache[v] = t.detach()
        Bp = o + t[..., None] * d
        Fp = pts[:, v].reshape(B, -1, 3)[:, pix]
        S_f, S_b, seg_len = snell_normals_path(
            Fp.reshape(-1, 3), Bp.reshape(-1, 3),
            plv.centers[:, v, None, :].expand(B, pix.shape[0], 3).reshape(-1, 3),
            d.reshape(-1, 3), eta.expand(B, pix.shape[0], 1).reshape(-1),
        )  # fmt: skip
        S_f, S_b, seg_len = S_f.reshape(B, -1, 3), S_b.reshape(B, -1, 3), seg_len.reshape(B, -1)
        ok = ok & (seg_len > 1e-6) & plv.m[v]
        grid = torch.cat(
            [P[:, w], P_ok[:, w, ..., None].to(P.dtype), plv.sup[:, w, ..., None].to(P.dtype)], -1
        )
        if plv.affine_cast:  # uvw in normalised grid coordinates
            samp = sample_normalised(grid.permute(0, 3, 1, 2), uvw)
        else:
            samp = _sample_b(grid, uvw)
        Pf = P[:, v].reshape(B, -1, 3)[:, pix]
        Pb = _normalize(samp[..., :3])
        ok_f = P_ok[:, v].reshape(B, -1)[:, pix] & ok
        ok_b = ok & (samp[..., 3] > 0.999) & (samp[..., 4] > 0.999)
        sr = 0.0 if plv.seg_ref is None else plv.seg_ref[:, None]
        ef.append(pnc.segment_weighted(pnc_term(Pf, S_f), seg_len, sr))
        eb.append(pnc.segment_weighted(pnc_term(Pb, S_b), seg_len, sr))
        okf.append(ok_f)
        okb.append(ok_b)
    ok_f, ok_b = torch.cat(okf, 1), torch.cat(okb, 1)
    if plv.fixed is not None:
        ok_f, ok_b = ok_f & plv.fixed[0], ok_b & plv.fixed[1]
    zero = torch.zeros_like(ok_f, dtype=depths.dtype)
    e_f = torch.where(ok_f, torch.cat(ef, 1), zero)
    e_b = torch.where(ok_b, torch.cat(eb, 1), zero)
    return e_f, e_b, ok_f, ok_b


def packed_energy(
    depths: torch.Tensor,
    ior: torch.Tensor,
    plv: PackedLevel,
    smooth_weight: float = 1e-3,
    smooth_order: int = 2,
    window: int = 3,
    newton_iters: int = 10,
    robust_scale: float = 0.0,
    robust_rel: float = 0.0,
    robust_quantile: float = 0.5,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The coupled energy of ``B`` problems, one per problem: ``E (B,)`` for depths
    ``(B, 2, H, W)`` and indices ``ior (B,)`` (as :func:`~torchrecon.surface.pnc.coupled_energy`
    for each problem, the same :func:`~torchrecon.surface.pnc.robust_pnc` of the residuals with
    ``robust_scale``, or with ``robust_rel > 0`` the scale-adaptive one: ``plv.robust_s`` or,
    where None, :func:`~torchrecon.surface.pnc.residual_scale` of each problem's residuals),
    and ``{"E_pnc", "E_so", "n_terms", "ok_front", "ok_back"}`` per problem."""
    e_f, e_b, ok_f, ok_b = packed_terms(depths, ior, plv, window, newton_iters)
    rs: float | torch.Tensor = float(robust_scale)
    if robust_rel > 0:
        rs = plv.robust_s
        if rs is None:
            rs = pnc.residual_scale(e_f, e_b, ok_f, ok_b, robust_rel, robust_quantile)
        rs = rs.reshape(-1, 1)
    e_f, e_b = robust_pnc(e_f, rs), robust_pnc(e_b, rs)
    n0 = plv.pix[0].shape[0]
    e_sum = (e_f[:, :n0].sum(1) + e_f[:, n0:].sum(1)) + (e_b[:, :n0].sum(1) + e_b[:, n0:].sum(1))
    n = ok_f.sum(1) + ok_b.sum(1)
    den = plv.n_fixed.clamp_min(1) if plv.fixed is not None else n.clamp_min(1)
    e_pnc = e_sum / den
    B, _, H, W = depths.shape
    e_so = (
        smoothness(
            depths.reshape(2 * B, H, W), plv.footprint.reshape(-1), smooth_order, plv.full_shape
        )
        .reshape(B, 2)
        .sum(1)
    )
    E = e_pnc + smooth_weight * e_so
    return E, {
        "E_pnc": e_pnc.detach(), "E_so": e_so.detach(), "n_terms": n,
        "ok_front": ok_f, "ok_back": ok_b,
    }  # fmt: skip


# ============================================================================ compiled energy
def _energy_core(
    xs: list[torch.Tensor], D0: torch.Tensor, radius: torch.Tensor, ior_raw: torch.Tensor,
    plv: PackedLevel, smooth_weight: float, smooth_order: int, window: int, newton_iters: int,
    robust_scale: float = 0.0, robust_rel: float = 0.0, robust_quantile: float = 0.5,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:  # fmt: skip
    """The packed energy of the depth pyramid ``xs`` (what :class:`_PackedProblem` evaluates),
    as one function of tensors: the unit :func:`torch.compile` fuses (forward and backward)."""
    size = D0.shape[-2:]
    tot = xs[0]
    for xl in xs[1:]:
        tot = tot + F.interpolate(xl, size=size, mode="bilinear", align_corners=True)
    return packed_energy(
        D0 + radius * tot, 1.0 + torch.exp(ior_raw), plv, smooth_weight, smooth_order, window,
        newton_iters, robust_scale, robust_rel, robust_quantile,
    )  # fmt: skip


_COMPILED: dict[str, object] = {}


def _compiled_energy() -> Callable | None:
    """:func:`_energy_core` compiled (inductor, static shapes), or None where compilation
    failed before."""
    if "failed" in _COMPILED:
        return None
    fn = _COMPILED.get("fn")
    if fn is None:
        import torch._dynamo

        # static shapes: one graph per (batch, grid, pixel count) of a schedule (about six per
        # pair); dynamic shapes compiled for more than 7 minutes without finishing (measured)
        cfg = torch._dynamo.config
        cfg.recompile_limit = max(int(cfg.recompile_limit), 64)
        fn = torch.compile(_energy_core, dynamic=False)
        _COMPILED["fn"] = fn
    return fn  # type: ignore[return-value]


def _compile_failed(e: Exception) -> None:
    import warnings

    _COMPILED["failed"] = True
    msg = str(e).strip().splitlines()[0][:200] if str(e).strip() else type(e).__name__
    warnings.warn(
        f"compile: torch.compile of the PNC energy failed ({type(e).__name__}: {msg}); "
        "running it eagerly", RuntimeWarning, stacklevel=3,
    )  # fmt: skip


# ============================================================================ packed solves
class _PackedProblem:
    """``B`` problems' depth pyramids (as :class:`~torchrecon.surface.pnc._LevelProblem`) at
    fixed indices."""

    def __init__(
        self, D0: torch.Tensor, radius: torch.Tensor, plv: PackedLevel, cfg: PNCConfig,
        ior_raw: torch.Tensor,
    ) -> None:  # fmt: skip
        self.D0, self.plv, self.cfg = D0, plv, cfg
        plv.affine_cast = bool(cfg.affine_cast)
        self.radius = radius.reshape(-1, 1, 1, 1)
        B, _, H, W = D0.shape
        self.size = (H, W)
        self.xs: list[torch.Tensor] = []
        s = 1
        while True:
            h, w = max(2, -(-(H - 1) // s) + 1), max(2, -(-(W - 1) // s) + 1)
            self.xs.append(torch.zeros(B, 2, h, w, dtype=D0.dtype, device=D0.device))
            self.xs[-1].requires_grad_(True)
            if h <= cfg.pyramid_min or w <= cfg.pyramid_min or not cfg.pyramid:
                break
            s *= 2
        self.ior_raw = ior_raw.detach().clone()
        self.last: dict[str, torch.Tensor] = {}

    def depths(self) -> torch.Tensor:
        tot = self.xs[0]
        for xl in self.xs[1:]:
            tot = tot + F.interpolate(xl, size=self.size, mode="bilinear", align_corners=True)
        return self.D0 + self.radius * tot

    def ior(self) -> torch.Tensor:
        return 1.0 + torch.exp(self.ior_raw)

    def energy(self) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        c = self.cfg
        plv = self.plv
        if (
            c.compile
            and plv.pca_select is not None
            and plv.fixed is not None
            and plv.t_cache is not None
            and all(t is not None for t in plv.t_cache)
            and torch.is_grad_enabled()
        ):
            fn = _compiled_energy()
            if fn is not None:
                try:
                    return fn(
                        self.xs, self.D0, self.radius, self.ior_raw, plv, c.smooth_weight,
                        c.smooth_order, c.window, c.newton_iters, c.robust_scale,
                        c.adaptive_robust_rel, c.robust_quantile,
                    )  # fmt: skip
                except Exception as e:  # noqa: BLE001 - any compiler failure: run eagerly
                    _compile_failed(e)
        return packed_energy(
            self.depths(), self.ior(), plv, c.smooth_weight, c.smooth_order, c.window,
            c.newton_iters, c.robust_scale, c.adaptive_robust_rel, c.robust_quantile,
        )  # fmt: skip

    def energy_rows(self, idx: torch.Tensor, plv: PackedLevel) -> torch.Tensor:
        """The energies ``(A,)`` of the problems ``idx (A,)`` from their rows of the pyramid,
        on ``plv`` (this level's :meth:`PackedLevel.take` of ``idx``; eager)."""
        c = self.cfg
        E, _ = _energy_core(
            [x.index_select(0, idx) for x in self.xs], self.D0.index_select(0, idx),
            self.radius.index_select(0, idx), self.ior_raw.index_select(0, idx), plv,
            c.smooth_weight, c.smooth_order, c.window, c.newton_iters, c.robust_scale,
            c.adaptive_robust_rel, c.robust_quantile,
        )  # fmt: skip
        return E

    def summed(self) -> tuple[torch.Tensor, dict]:
        E, t = self.energy()
        self.last = {"energy": E.detach(), **t}
        return E.sum(), {}

    def freeze_masks(self, _k: int = 0, _stage: Stage | None = None) -> None:
        self.plv.unfreeze()
        with torch.no_grad():
            _, t = self.energy()
        self.plv.fixed = (t["ok_front"].clone(), t["ok_back"].clone())
        self.plv.n_fixed = t["ok_front"].sum(1) + t["ok_back"].sum(1)


def packed_solve(
    D: torch.Tensor,
    iors: Sequence[float] | torch.Tensor,
    radius: torch.Tensor,
    plv: PackedLevel,
    cfg: PNCConfig,
    n: int,
    on_step: Callable[[int, dict[str, torch.Tensor]], None] | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``n`` Adam steps (the level's step ``cfg.lr`` split over the pyramid, decayed by
    ``cfg.lr_decay``, the term masks frozen at the start) of ``B`` problems from depths
    ``D (B, 2, H, W)`` at fixed indices ``iors`` (``B`` floats, or their raw parameters
    ``log(n - 1)`` as a ``(B,)`` tensor); ``radius (B,)``. The packed form of
    :func:`~torchrecon.surface.pnc._inner_solve`. Returns the energies ``(B,)`` (no gradient)
    and the depths ``(B, 2, H, W)``. ``on_step(k, parts)`` sees every step's per-problem parts
    (``energy``, ``E_pnc``, ``E_so``, ``n_terms``: ``(B,)``)."""
    if isinstance(iors, torch.Tensor):
        raw = iors.to(D)
    else:
        raw = torch.stack([pnc._raw(float(x), D) for x in iors])
    prob = _PackedProblem(D, radius.to(D), plv, cfg, raw)
    plv.reset_cache()
    if plv.pca_select is None:
        plv.fix_select(cfg.window)
    if n > 0:
        groups = [{"params": prob.xs, "lr": cfg.lr / math.sqrt(len(prob.xs))}]
        cb = None
        if on_step is not None:

            def cb(r: StepRecord) -> None:
                on_step(r.iteration, prob.last)

        minimize(
            prob.summed, groups, [Stage("adam", n, lr_decay=cfg.lr_decay)],
            on_stage_start=prob.freeze_masks, callback=cb,
            tol=cfg.stop_tol if cfg.stop_tol > 0 else None, patience=cfg.stop_patience,
        )  # fmt: skip
    plv.unfreeze()
    with torch.no_grad():
        E, _ = prob.energy()
    return E, prob.depths().detach()


def lbfgs_solve_packed(
    D: torch.Tensor,
    iors: Sequence[float],
    radius: torch.Tensor,
    plv: PackedLevel,
    cfg: PNCConfig,
    steps: int,
    tol: float | None = None,
    patience: int = 3,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`~torchrecon.surface.pnc._lbfgs_solve` of ``B`` problems at once: the depths
    ``D (B, 2, H, W)`` converged at the fixed indices ``iors`` (``B`` floats; ``radius (B,)``)
    by the batched L-BFGS (:func:`~torchrecon.surface.batched_lbfgs.batched_lbfgs`: every
    problem its own history, line search and stop, at most ``steps`` steps, the stop
    ``tol`` / ``patience``), the term masks frozen at the start and each energy scaled by its
    start. Returns the unfrozen energies ``(B,)``, the depths ``(B, 2, H, W)`` and the slopes
    ``dE/dn (B,)`` at the converged depths (the profile's slopes, as the one-problem solve)."""
    from torchrecon.surface.batched_lbfgs import batched_lbfgs

    check_shape(D, "B 2 H W", "D", dims={"B": plv.batch})
    c = replace(cfg, estimate_ior=False)
    raw = torch.stack([pnc._raw(float(x), D) for x in iors])
    prob = _PackedProblem(D, radius.to(D), plv, c, raw)
    plv.reset_cache()
    if plv.pca_select is None:
        plv.fix_select(cfg.window)
    tol_was, plv.cast_tol = plv.cast_tol, float(cfg.packed_lbfgs_cast_tol)
    prob.freeze_masks()
    if steps > 0:
        with torch.no_grad():
            E0, _ = prob.energy()
        scale = 1.0 / E0.clamp_min(1e-30)
        B = plv.batch
        # the problems an evaluation computes (None: all B, on plv itself) and their level
        cur: dict[str, object] = {"idx": None, "plv": plv}
        subs: dict[tuple[int, ...], PackedLevel] = {}

        def select(idx: torch.Tensor) -> None:  # drop the problems not searching (repack)
            old = cur["idx"]
            if old is not None:  # the warm starts of the last subset back into the level
                plv.put_cache(old, cur["plv"])  # type: ignore[arg-type]
            if int(idx.shape[0]) == B or not cfg.packed_lbfgs_repack:
                cur["idx"], cur["plv"] = None, plv
                return
            key = tuple(idx.tolist())
            sub = subs.get(key)
            if sub is None:
                sub = subs[key] = plv.take(idx, cfg.window)
            else:
                sub.t_cache = None if plv.t_cache is None else [
                    None if t is None else t.index_select(0, idx) for t in plv.t_cache
                ]  # fmt: skip
            cur["idx"], cur["plv"] = idx, sub

        def energy() -> torch.Tensor:
            idx = cur["idx"]
            if idx is None:
                return prob.energy()[0] * scale
            assert isinstance(idx, torch.Tensor)
            return prob.energy_rows(idx, cur["plv"]) * scale.index_select(0, idx)  # type: ignore[arg-type]

        def recast() -> None:  # the ray casts' warm start from the accepted points
            idx = cur["idx"]
            select(torch.arange(B, device=D.device))
            prob.energy()
            if idx is not None:
                assert isinstance(idx, torch.Tensor)
                select(idx)

        batched_lbfgs(
            energy, prob.xs, int(steps), int(cfg.lbfgs_history), 5,
            None if tol is None else float(tol), int(patience),
            on_accept=recast if cfg.packed_lbfgs_recast else None,
            select=select if cfg.packed_lbfgs_repack else None,
        )  # fmt: skip
        if cur["idx"] is not None:
            plv.put_cache(cur["idx"], cur["plv"])  # type: ignore[arg-type]
    plv.unfreeze()
    plv.reset_cache()
    Dn = prob.depths().detach()
    n_t = torch.tensor([float(x) for x in iors], dtype=D.dtype, device=D.device)
    n_t.requires_grad_(True)
    E, _ = packed_energy(
        Dn, n_t, plv, c.smooth_weight, c.smooth_order, c.window, c.newton_iters,
        c.robust_scale, c.adaptive_robust_rel, c.robust_quantile,
    )  # fmt: skip
    (g,) = torch.autograd.grad(E.sum(), n_t)
    plv.cast_tol = tol_was
    return E.detach(), Dn, g.detach()


def lbfgs_solve_levels(
    jobs: Sequence[tuple[torch.Tensor, float, float, PNCLevel]],
    cfg: PNCConfig,
    steps: int,
    tol: float | None = None,
    patience: int = 3,
) -> list[tuple[float, torch.Tensor, float]]:
    """Per job ``(depths (2, H, W), ior, radius, level)`` (one grid size) the
    :func:`lbfgs_solve_packed` result ``(energy, depths (2, H, W), dE/dn)``, the jobs solved
    ``chunk_size`` at a time as one packed problem."""
    out: list[tuple[float, torch.Tensor, float]] = []
    if not jobs:
        return out
    step = chunk_size(cfg, jobs[0][0].shape[-2:])
    for j0 in range(0, len(jobs), step):
        part = jobs[j0 : j0 + step]
        plv = PackedLevel.from_levels([lv for _, _, _, lv in part])
        D = torch.stack([Dk for Dk, _, _, _ in part])
        r = torch.tensor([rk for _, _, rk, _ in part], dtype=D.dtype, device=D.device)
        E, Dn, g = lbfgs_solve_packed(
            D, [x for _, x, _, _ in part], r, plv, cfg, steps, tol, patience
        )
        out.extend(
            (e, Dn[i], gi) for i, (e, gi) in enumerate(zip(E.tolist(), g.tolist(), strict=True))
        )
    return out


def converged_search_packed(
    Ds: Sequence[torch.Tensor],
    iors: Sequence[float],
    radii: Sequence[float],
    lvs: Sequence[PNCLevel],
    cfg: PNCConfig,
    histories: Sequence[list[dict]] | None = None,
    progress: Callable[[dict], None] | None = None,
    level: int = -1,
) -> tuple[list[torch.Tensor], list[float]]:
    """:func:`~torchrecon.surface.pnc.refine_ior_converged` of ``P`` pairs in lock step, each
    pair its own index and its own profile (depths ``Ds[p] (2, H, W)``, one grid size): every
    round's profile points of all pairs (the first solve, then ``c +- h``, then the vertices)
    are solved as one packed L-BFGS problem (:func:`lbfgs_solve_levels`), by the one search
    of :func:`~torchrecon.surface.pnc._converged_search` (``own_index=True``); ``progress``
    records carry ``"pair"`` (the position in ``Ds``). Returns the depths and the indices."""
    P = len(Ds)
    if not len(iors) == len(radii) == len(lvs) == P >= 1:
        raise ShapeError(
            f"pairs: expected as many depths, indices, radii and levels (>= 1), found {P}, "
            f"{len(iors)}, {len(radii)} and {len(lvs)}"
        )
    hs = None if histories is None else list(histories)
    Dr, ir = pnc._converged_search(
        list(Ds), [float(x) for x in iors], [float(r) for r in radii], list(lvs), cfg, hs,
        progress, level, own_index=True,
    )  # fmt: skip
    assert isinstance(ir, list)
    return Dr, ir


def polish_packed(
    Ds: Sequence[torch.Tensor],
    iors: Sequence[float],
    radii: Sequence[float],
    lvs: Sequence[PNCLevel],
    cfg: PNCConfig,
    li: int = -1,
) -> list[torch.Tensor]:
    """:func:`~torchrecon.surface.pnc.polish_depths` of ``P`` pairs (depths ``(2, H, W)``
    each, one grid size) as packed L-BFGS problems; each pair's polish kept only where its
    energy fell. Returns ``P`` depths ``(2, H, W)``."""
    jobs = list(zip(Ds, iors, radii, lvs, strict=True))
    if not jobs:
        return []
    E0 = []
    with torch.no_grad():
        for D, n, _, lv in jobs:
            lv.unfreeze()
            lv.reset_cache()
            e, _ = pnc.config_energy(
                D, torch.tensor(float(n), dtype=D.dtype, device=D.device), lv, cfg
            )
            E0.append(float(e))
    res = lbfgs_solve_levels(
        [(D, float(n), float(r), lv) for D, n, r, lv in jobs], cfg, cfg.polish_steps(li),
        float(cfg.converged_tol), int(cfg.converged_patience),
    )  # fmt: skip
    out = []
    for (D, _, _, _), e0, (E, Dn, _) in zip(jobs, E0, res, strict=True):
        ok = math.isfinite(E) and E < e0 and bool(torch.isfinite(Dn).all())
        out.append(Dn if ok else D)
    return out


def can_pack(cfg: PNCConfig) -> bool:
    """Whether the schedule of ``cfg`` runs packed (Adam profile re-fits and levels, the
    ``"profile"`` refinement, no gradient on the IOR, no L-BFGS, no crop)."""
    return (
        cfg.search_optimizer == "adam"
        and cfg.refine_optimizer == "adam"
        and cfg.refine_method in ("profile", "joint", "converged")
        and not (cfg.estimate_ior and cfg.lr_ior > 0)
        and not any(int(x) > 0 for x in cfg.lbfgs_schedule)
        and not cfg.crop
        and float(cfg.stop_tol) == 0.0
    )


# ============================================================================ thickness start
def thickness_start(
    D0: torch.Tensor,
    z_axis: torch.Tensor,
    ior: float,
    radius: float,
    lv: PNCLevel,
    cfg: PNCConfig,
) -> tuple[torch.Tensor, float, float]:
    """The answer-free start with the thickness that fits best: every scale ``s`` of
    ``cfg.init_scales`` scales the start's height above the axis depth, ``D_s = z_axis +
    s (D0 - z_axis)`` (``D0 (2, h, w)`` on the coarsest grid, ``z_axis (2,)`` each view's depth
    of the turntable axis), each is re-fitted for ``cfg.search_inner`` Adam iterations at the
    index ``ior`` -- all scales as one packed problem -- and the scaled start with the lowest
    energy is returned with its scale and that energy. The inflated start assumes a round cross-section (a
    lens 16 mm thick and 90 mm wide starts as a 90 mm ball); this lets the data say how thick
    the object is before the offset/IOR search."""
    scales = [float(x) for x in cfg.init_scales]
    zc = z_axis.to(D0).reshape(2, 1, 1)
    starts = [D0 if sc == 1.0 else zc + sc * (D0 - zc) for sc in scales]
    bank = _Bank([lv], [radius])
    res = bank.solve([(0, Ds, ior) for Ds in starts], cfg, int(cfg.search_inner))
    k = min(range(len(scales)), key=lambda j: res[j][0])
    return starts[k], scales[k], res[k][0]


# ============================================================================ packed searches
class _Bank:
    """The pairs' levels at one stride and a packed solve of any list of jobs
    ``(pair, depths (2, H, W), ior)``."""

    def __init__(self, levels: Sequence[PNCLevel], radii: Sequence[float]) -> None:
        self.levels, self.radii = list(levels), list(radii)

    def subset(self, ks: Sequence[int]) -> _Bank:
        """The bank of the pairs ``ks`` (in that order)."""
        return _Bank([self.levels[k] for k in ks], [self.radii[k] for k in ks])

    def solve(
        self,
        jobs: Sequence[tuple[int, torch.Tensor, float]],
        cfg: PNCConfig,
        n: int,
        extrapolate: bool = False,
    ) -> list[tuple[float, torch.Tensor]]:
        """Per job the energy after ``n`` Adam steps and the depths; with ``extrapolate`` the
        energy is the limit :func:`aitken_limit` extrapolates from the energies after
        ``n - 2m``, ``n - m`` and ``n`` steps (``m = n // 3``; the depths are those after
        ``n``)."""
        out: list[tuple[float, torch.Tensor]] = []
        if not jobs:
            return out
        step = chunk_size(cfg, jobs[0][1].shape[-2:])
        m = int(n) // 3
        for j0 in range(0, len(jobs), step):
            part = jobs[j0 : j0 + step]
            plv = PackedLevel.from_levels([self.levels[k] for k, _, _ in part])
            D = torch.stack([Dk for _, Dk, _ in part])
            r = torch.tensor([self.radii[k] for k, _, _ in part], dtype=D.dtype, device=D.device)
            marks: dict[int, torch.Tensor] = {}

            def on_step(it: int, parts: dict[str, torch.Tensor], marks=marks) -> None:
                if it in (n - 2 * m, n - m):
                    marks[it] = parts["energy"].detach().clone()

            use = extrapolate and m >= 2
            E, Dn = packed_solve(
                D, [x for _, _, x in part], r, plv, cfg, n, on_step if use else None
            )
            if use and len(marks) == 2:
                E = aitken_limit(marks[n - 2 * m], marks[n - m], E)
            out.extend((float(e), Dn[i]) for i, e in enumerate(E.tolist()))
        return out


def aitken_limit(
    e0: torch.Tensor, e1: torch.Tensor, e2: torch.Tensor, q_max: float = 0.9
) -> torch.Tensor:
    """The limit of a falling sequence from three equally spaced terms (Aitken's delta-squared:
    a geometric tail ``e_k = E + A q^k``): ``e2 + d2 q / (1 - q)`` with ``d1 = e1 - e0``,
    ``d2 = e2 - e1``, ``q = d2 / d1``, where both differences fall and ``0 < q <= q_max``;
    ``e2`` elsewhere (a sequence that rose, stalled or does not contract). ``(*)`` each, any
    shape; the result has ``e2``'s."""
    d1, d2 = e1 - e0, e2 - e1
    ok = (d1 < 0) & (d2 < 0)
    q = torch.where(ok, d2 / torch.where(ok, d1, torch.ones_like(d1)), torch.zeros_like(d1))
    ok = ok & (q > 0) & (q <= q_max)
    return torch.where(ok, e2 + d2 * q / (1 - torch.where(ok, q, torch.zeros_like(q))), e2)


def chunk_size(cfg: PNCConfig, size: Sequence[int]) -> int:
    """How many problems of grid ``size = (H, W)`` one packed solve takes: ``cfg.pack_pixels``
    pixels over both views (at least one problem), which bounds the memory; large grids gain
    nothing from packing anyway (their cost is proportional to the pixels)."""
    H, W = (int(x) for x in size)
    return max(1, int(cfg.pack_pixels) // max(2 * H * W, 1))


def _ior_candidates(ior: float, h: float, lo: float, hi: float) -> list[float]:
    """The three profile points of :func:`~torchrecon.surface.pnc._ior_step` (at a bound the
    step goes the other way)."""
    cn = [max(lo, ior - h), ior, min(hi, ior + h)]
    if cn[0] == ior or cn[2] == ior:
        cn = [ior - h, ior, ior] if cn[2] == ior else [ior, ior, ior + h]
        cn = [min(max(c, lo), hi) for c in cn]
        cn = sorted({*cn})
        while len(cn) < 3:
            cn.append(cn[-1])
    return cn


def _ior_step_packed(
    state: list[list], h: float, bank: _Bank, cfg: PNCConfig, inner: int, shared: bool,
    extrapolate: bool = False,
) -> None:  # fmt: skip
    """One parabola step of every pair's IOR profile, in place on ``state`` (per pair
    ``[E, D, ior]``); with ``shared`` one index for all pairs (the profile of the summed
    energy; the pairs' indices are then equal)."""
    lo, hi = (float(x) for x in cfg.ior_range)
    P = len(state)
    if shared:
        ior = state[0][2]
        cn = _ior_candidates(ior, h, lo, hi)
        res = bank.solve(
            [(k, state[k][1], x) for x in (cn[0], cn[2]) for k in range(P)], cfg, inner, extrapolate
        )
        r0, r2 = res[:P], res[P:]
        E_c = sum(s[0] for s in state)
        pool = [
            ([s[0] for s in state], [s[1] for s in state], ior),
            ([e for e, _ in r0], [d for _, d in r0], cn[0]),
            ([e for e, _ in r2], [d for _, d in r2], cn[2]),
        ]
        if len({*cn}) == 3:
            n_star = pnc._parabola_min(
                cn, [sum(e for e, _ in r0), E_c, sum(e for e, _ in r2)],
                max(lo, ior - 2 * h), min(hi, ior + 2 * h),
            )  # fmt: skip
            rv = bank.solve([(k, state[k][1], n_star) for k in range(P)], cfg, inner, extrapolate)
            pool.insert(0, ([e for e, _ in rv], [d for _, d in rv], n_star))
        es, ds, x = min(pool, key=lambda t: sum(t[0]))
        for k in range(P):
            state[k][:] = [es[k], ds[k], x]
        return
    cns = [_ior_candidates(s[2], h, lo, hi) for s in state]
    jobs = [(k, state[k][1], cns[k][j]) for k in range(P) for j in (0, 2)]
    res = bank.solve(jobs, cfg, inner, extrapolate)
    need = [k for k in range(P) if len({*cns[k]}) == 3]
    stars = {}
    for k in need:
        E_b, ior = state[k][0], state[k][2]
        stars[k] = pnc._parabola_min(
            cns[k], [res[2 * k][0], E_b, res[2 * k + 1][0]],
            max(lo, ior - 2 * h), min(hi, ior + 2 * h),
        )  # fmt: skip
    rv = bank.solve([(k, state[k][1], stars[k]) for k in need], cfg, inner, extrapolate)
    rvk = dict(zip(need, rv, strict=True))
    for k in range(P):
        E_b, D_b, ior = state[k]
        cn = cns[k]
        pool = [(E_b, D_b, ior), (*res[2 * k], cn[0]), (*res[2 * k + 1], cn[2])]
        if k in rvk:
            pool.insert(0, (*rvk[k], stars[k]))
        state[k][:] = list(min(pool, key=lambda t: t[0]))


def _every_pair(
    progress: Callable[[dict], None] | None, pairs: Sequence[int]
) -> Callable[[dict], None] | None:
    """``progress`` fed a shared record once for each of ``pairs`` (with its ``"pair"``)."""
    if progress is None:
        return None

    def each(rec: dict) -> None:
        for p in pairs:
            progress({**rec, "pair": p})

    return each


def _report(progress, k: int, rec: dict) -> None:
    if progress is not None:
        progress({**rec, "pair": k})


def fused_vertices(
    e_c: float,
    e_off: Sequence[float],
    s: float,
    ior: float,
    cn: Sequence[float],
    e_ior: Sequence[float],
    h: float,
    lo: float,
    hi: float,
) -> list[tuple[float, float]]:
    """The vertex points ``(offset, index)`` of one fused coarse-search round from the centre's
    energy ``e_c`` (offset 0, index ``ior``), the energies ``e_off`` at the offsets ``-s, +s``
    (index ``ior``) and ``e_ior`` at the indices ``cn[0], cn[2]`` (offset 0; ``cn`` the
    three candidates of :func:`_ior_candidates`): the offset's vertex ``d*`` (at most ``2 s``
    away), the index's vertex ``n*`` (at most ``2 h`` away, inside ``[lo, hi]``; none where
    the candidates are not three distinct indices) and both together -- on an energy that is a
    sum of a parabola in the offset and one in the index the last is its minimum. Returns
    ``[(d*, ior), (0, n*), (d*, n*)]`` (the first only without ``n*``)."""
    d_star = pnc._parabola_min([-s, 0.0, s], [e_off[0], e_c, e_off[1]], -2 * s, 2 * s)
    out = [(d_star, ior)]
    if len({*cn}) == 3:
        n_star = pnc._parabola_min(
            list(cn), [e_ior[0], e_c, e_ior[1]], max(lo, ior - 2 * h), min(hi, ior + 2 * h)
        )
        out += [(0.0, n_star), (d_star, n_star)]
    return out


def _record_search_round(
    state: list[list], r: int, cfg: PNCConfig, histories: list[list[dict]] | None,
    progress: Callable[[dict], None] | None,
) -> None:  # fmt: skip
    """After coarse-search round ``r``: each problem's history entry (where ``histories`` is
    given) and its progress record, from ``state`` (per problem ``[E, depths, ior]``)."""
    for k in range(len(state)):
        if histories is not None:
            histories[k].append(
                pnc._history_entry(-1, 0, "search", r, state[k][0], state[k][0], 0.0,
                                   state[k][2], 0)
            )  # fmt: skip
        _report(progress, k, pnc._phase_record(
            "IOR search", 0, r, cfg.search_rounds, state[k][0], state[k][2]))  # fmt: skip


def _fused_round(
    state: list[list], steps_d: Sequence[float], h: float, bank: _Bank, cfg: PNCConfig, inner: int
) -> None:
    """One round of the fused coarse search (``cfg.search_fused``), in place on ``state`` (per
    pair ``[E, D, ior]``): every pair's offsets ``-s, +s`` and indices ``n - h, n + h`` from its
    best depths as one packed problem, then the points of :func:`fused_vertices` as one more;
    each pair keeps its lowest point."""
    lo, hi = (float(x) for x in cfg.ior_range)
    P = len(state)
    cns = [_ior_candidates(st[2], h, lo, hi) for st in state]
    jobs = []
    for k in range(P):
        D_b, n_b = state[k][1], state[k][2]
        jobs += [(k, D_b - steps_d[k], n_b), (k, D_b + steps_d[k], n_b)]
        jobs += [(k, D_b, cns[k][0]), (k, D_b, cns[k][2])]
    res = bank.solve(jobs, cfg, inner)
    verts = []
    for k in range(P):
        e = [res[4 * k + j][0] for j in range(4)]
        verts.append(
            fused_vertices(state[k][0], e[:2], steps_d[k], state[k][2], cns[k], e[2:], h, lo, hi)
        )
    rv = bank.solve([(k, state[k][1] + d, n) for k in range(P) for d, n in verts[k]], cfg, inner)
    j = 0
    for k in range(P):
        E_b, D_b, n_b = state[k]
        pool = [(E_b, D_b, n_b)]
        pool += [(*res[4 * k + i], n) for i, n in enumerate((n_b, n_b, cns[k][0], cns[k][2]))]
        for _, n in verts[k]:
            pool.append((*rv[j], n))
            j += 1
        state[k][:] = list(min(pool, key=lambda t: t[0]))


def global_search_packed(
    Ds: Sequence[torch.Tensor],
    iors: Sequence[float],
    bank: _Bank,
    cfg: PNCConfig,
    shared_ior: bool = False,
    histories: Sequence[list[dict]] | None = None,
    progress: Callable[[dict], None] | None = None,
) -> tuple[list[torch.Tensor], list[float]]:
    """:func:`~torchrecon.surface.pnc.global_search` for ``P`` pairs at once (depths
    ``(2, H, W)`` each, on ``bank``'s levels): every round's profile points of all pairs are
    solved as one packed problem (the two offsets, then their vertices, the two indices, then
    their vertices). With ``shared_ior`` the index steps use the pairs' summed energy."""
    P = len(Ds)
    opt, n_in = cfg.search_optimizer, cfg.search_inner
    if opt != "adam":
        raise ShapeError(f"search_optimizer: the packed search runs Adam, found {opt!r}")
    step_n = cfg.search_ior
    steps_d = [cfg.search_offset * r for r in bank.radii]
    first = bank.solve([(k, Ds[k], iors[k]) for k in range(P)], cfg, n_in)
    state = [[e, d, float(iors[k])] for k, (e, d) in enumerate(first)]
    fused = cfg.search_fused and cfg.estimate_ior and cfg.search_ior > 0 and not shared_ior
    for r in range(cfg.search_rounds):
        if fused:  # the offset and the index step of the round from the same best point
            _fused_round(state, steps_d, step_n, bank, cfg, n_in)
            _record_search_round(state, r, cfg, histories, progress)
            steps_d = [0.5 * s for s in steps_d]
            step_n = 0.5 * step_n
            continue
        res = bank.solve(
            [(k, state[k][1] + s * steps_d[k], state[k][2]) for k in range(P) for s in (-1, 1)],
            cfg, n_in,
        )  # fmt: skip
        stars = [
            pnc._parabola_min(
                [-steps_d[k], 0.0, steps_d[k]], [res[2 * k][0], state[k][0], res[2 * k + 1][0]],
                -2 * steps_d[k], 2 * steps_d[k],
            )
            for k in range(P)
        ]  # fmt: skip
        rv = bank.solve([(k, state[k][1] + stars[k], state[k][2]) for k in range(P)], cfg, n_in)
        for k in range(P):
            pool = [rv[k], (state[k][0], state[k][1]), res[2 * k], res[2 * k + 1]]
            E_b, D_b = min(pool, key=lambda t: t[0])
            state[k][0], state[k][1] = E_b, D_b
        if not cfg.estimate_ior or cfg.search_ior <= 0:
            steps_d = [0.5 * s for s in steps_d]
            for k in range(P):
                _report(progress, k, pnc._phase_record(
                    "depth search", 0, r, cfg.search_rounds, state[k][0], state[k][2]))  # fmt: skip
            continue
        _ior_step_packed(state, step_n, bank, cfg, n_in, shared_ior)
        _record_search_round(state, r, cfg, histories, progress)
        steps_d = [0.5 * s for s in steps_d]
        step_n = 0.5 * step_n
    return [s[1] for s in state], [float(s[2]) for s in state]


def refine_ior_packed(
    Ds: Sequence[torch.Tensor],
    iors: Sequence[float],
    bank: _Bank,
    cfg: PNCConfig,
    shared_ior: bool = False,
    histories: Sequence[list[dict]] | None = None,
    progress: Callable[[dict], None] | None = None,
    level: int = -1,
) -> tuple[list[torch.Tensor], list[float]]:
    """:func:`~torchrecon.surface.pnc.refine_ior` for ``P`` pairs at once (each round's
    profile points of all pairs as one packed problem)."""
    c = replace(cfg, lr=cfg.lr * cfg.refine_lr_scale)
    n_in = cfg.refine_inner
    P = len(Ds)
    ex = bool(cfg.refine_extrapolate)
    first = bank.solve([(k, Ds[k], iors[k]) for k in range(P)], c, n_in, ex)
    state = [[e, d, float(iors[k])] for k, (e, d) in enumerate(first)]
    h = float(cfg.refine_ior)
    for r in range(int(cfg.refine_rounds)):
        live, sign = list(range(P)), [0.0] * P
        for _ in range(int(cfg.refine_recentre) + 1):
            centres = [state[k][2] for k in live]
            sub = bank if len(live) == P else bank.subset(live)
            _ior_step_packed([state[k] for k in live], h, sub, c, n_in, shared_ior, ex)
            for k in live:
                if histories is not None:
                    histories[k].append(
                        pnc._history_entry(-2, 0, "refine_ior", r, state[k][0], state[k][0],
                                           0.0, state[k][2], 0)
                    )  # fmt: skip
            # re-centred steps only for the pairs whose index is on the window's edge (with one
            # shared index, all of them or none)
            edge = [(k, x) for k, x in zip(live, centres, strict=True)
                    if pnc._on_window_edge(state[k][2], x, h, sign[k])]  # fmt: skip
            for k, x in edge:
                sign[k] = math.copysign(1.0, state[k][2] - x)
            live = [k for k, _ in edge]
            if not live:
                break
        for k in range(P):
            _report(progress, k, pnc._phase_record(
                "IOR refinement", level, r, int(cfg.refine_rounds), state[k][0], state[k][2]))  # fmt: skip
        h *= 0.5
    return [s[1] for s in state], [float(s[2]) for s in state]


def _level_packed(
    li: int, stride: int, D0: list[torch.Tensor], raws: list[torch.Tensor], bank: _Bank,
    cfg: PNCConfig, histories: list[list[dict]], progress: Callable[[dict], None] | None,
) -> list[torch.Tensor]:  # fmt: skip
    """The level's Adam of all pairs as one packed problem; records per pair as
    :func:`~torchrecon.surface.pnc._run_level` keeps them."""
    n = int(cfg.iters[li])
    P = len(D0)
    if n <= 0:
        return list(D0)
    every = int(cfg.history_every)
    out: list[torch.Tensor] = []
    step = chunk_size(cfg, D0[0].shape[-2:])
    for j0 in range(0, P, step):
        ks = list(range(j0, min(j0 + step, P)))
        plv = PackedLevel.from_levels([bank.levels[k] for k in ks])
        D = torch.stack([D0[k] for k in ks])
        raw = torch.stack([raws[k] for k in ks])
        ior = (1.0 + torch.exp(raw)).tolist()
        r = torch.tensor([bank.radii[k] for k in ks], dtype=D.dtype, device=D.device)

        def on_step(it: int, parts: dict[str, torch.Tensor], ks=ks, ior=ior) -> None:
            keep = it % every == 0 or it == n - 1
            if not keep and progress is None:
                return
            vals = torch.stack([parts["energy"], parts["E_pnc"], parts["E_so"],
                                parts["n_terms"].to(parts["energy"])], 1).tolist()  # fmt: skip
            for j, k in enumerate(ks):
                e, ep, es, nt = vals[j]
                rec = pnc._history_entry(li, stride, "adam", it, e, ep, es, ior[j], int(nt))
                if keep:
                    histories[k].append(rec)
                _report(progress, k, rec)

        _, Dn = packed_solve(D, raw, r, plv, cfg, n, on_step)
        out.extend(Dn)
    return out


def reconstruct_packed(
    pairs: Sequence[Sequence],
    config: PNCConfig | None = None,
    progress: Callable[[dict], None] | None = None,
    init_depths: Sequence[torch.Tensor | None] | None = None,
    shared_ior: bool = False,
) -> list:
    """The schedule of :func:`~torchrecon.surface.pnc.reconstruct` for ``P`` pairs of one image
    size in lock step, every solve of every pair packed into one problem (the coarse search's
    profile points, the levels' Adam, the fine IOR refinement's profile points). With
    ``shared_ior=False`` every result equals the pair's own :func:`reconstruct` to float
    rounding; with ``shared_ior=True`` the index steps minimise the pairs' summed energy and all
    pairs get one index. Needs :func:`can_pack` settings. Returns ``P``
    :class:`~torchrecon.surface.result.SurfaceResult` s (``elapsed_s``: the call's time per
    pair)."""
    from torchrecon.surface.result import SurfaceResult

    cfg = config or PNCConfig()
    cfg.check()
    if shared_ior and cfg.refine_method == "joint":
        raise ShapeError(
            "shared_ior: expected refine_method 'profile' or 'converged' (the joint refinement "
            "gives each pair its own index), found 'joint'"
        )
    if not can_pack(cfg):
        raise ShapeError(
            "config: expected settings the packed schedule runs (Adam re-fits, the 'profile' "
            "refinement, lr_ior 0, no L-BFGS, no crop, stop_tol 0), found others"
        )
    t_start = time.perf_counter()
    P = len(pairs)
    views_l, D_start, radii, z_refs = [], [], [], []
    for p, views in enumerate(pairs):
        try:
            vs = pnc._prepare_views(list(views), cfg)
            init = None if init_depths is None else init_depths[p]
            Ds, rad = pnc._start_depths(vs, cfg, init)
        except TorchreconError as e:
            raise type(e)(f"pair {p}: {e}") from e
        views_l.append(vs)
        D_start.append(Ds)
        radii.append(rad)
        z_refs.append(Ds.detach().median())
    sizes = {v[0].shape for v in views_l}
    if len(sizes) != 1:
        raise ShapeError(f"pairs: expected one image size to pack, found {sorted(sizes)}")
    H, W = views_l[0][0].shape
    raws = [pnc._raw(cfg.ior_init, D) for D in D_start]
    iors = [float(1.0 + torch.exp(r)) for r in raws]
    histories: list[list[dict]] = [[] for _ in range(P)]
    D_prev = list(D_start)
    cam_prev = [[v.camera for v in vs] for vs in views_l]
    n_lv = len(cfg.strides)
    for li, stride in enumerate(cfg.strides):
        lvs, cams_l, D0s = [], [], []
        for p in range(P):
            try:
                corr = pnc._level_views(views_l[p], stride)
            except TorchreconError as e:
                raise type(e)(f"pair {p}: {e}") from e
            lv = PNCLevel.build(
                corr, z_refs[p], cfg.pca_min_valid, None, cfg.segment_weight * radii[p]
            )
            cams = [c.camera for c in corr]
            D0 = torch.stack(
                [pnc._resample_depth(D_prev[p][k], cam_prev[p][k], cams[k]) for k in (0, 1)]
            )
            if li == 0:
                try:
                    pnc._check_calibration(D0, 1.0 + torch.exp(raws[p]), lv)
                except TorchreconError as e:
                    raise type(e)(f"pair {p}: {e}") from e
                if cfg.init_scales and (init_depths is None or init_depths[p] is None):
                    pnc.set_robust_scale(lv, D0, iors[p], cfg)
                    zc = pnc._pivot_depths(views_l[p])
                    D0, sc, e0 = thickness_start(D0, zc, iors[p], radii[p], lv, cfg)
                    histories[p].append(pnc._init_scale_entry(stride, sc, e0, iors[p]))
            lvs.append(lv)
            cams_l.append(cams)
            D0s.append(D0)
        bank = _Bank(lvs, radii)
        if li == 0 and cfg.search_rounds > 0:
            for p in range(P):
                pnc.set_robust_scale(lvs[p], D0s[p], iors[p], cfg)
            D0s, iors = global_search_packed(D0s, iors, bank, cfg, shared_ior, histories, progress)
            raws = [pnc._raw(x, D0s[0]) for x in iors]
        for p in range(P):
            pnc.set_robust_scale(lvs[p], D0s[p], 1.0 + torch.exp(raws[p]), cfg)
        D_new = _level_packed(li, stride, D0s, raws, bank, cfg, histories, progress)
        iors = [float(1.0 + torch.exp(r)) for r in raws]
        fin = [bool(torch.isfinite(D).all()) for D in D_new]
        if (
            cfg.estimate_ior
            and int(cfg.refine_rounds) > 0
            and li in {k % n_lv for k in cfg.refine_levels}
        ):
            idx = [p for p in range(P) if fin[p]] if not shared_ior else list(range(P))
            if idx and (not shared_ior or all(fin)):
                for p in idx:
                    pnc.set_robust_scale(lvs[p], D_new[p], iors[p], cfg)
                sub = _Bank([lvs[p] for p in idx], [radii[p] for p in idx])
                hs = [histories[p] for p in idx]

                def prog(rec: dict, idx=idx) -> None:
                    if progress is not None:
                        progress({**rec, "pair": idx[rec["pair"]]})

                if shared_ior and cfg.refine_method == "converged":
                    # one index for all: the profile of the pairs' summed converged energies
                    Dr, n_sh = pnc.refine_ior_converged_shared(
                        [D_new[p] for p in idx], iors[idx[0]], [radii[p] for p in idx],
                        [lvs[p] for p in idx], cfg, hs, _every_pair(progress, idx), li,
                    )  # fmt: skip
                    ir = [n_sh] * len(idx)
                elif cfg.refine_method == "converged" and cfg.packed_lbfgs:
                    # every pair's profile points solved as one packed L-BFGS problem
                    Dr, ir = converged_search_packed(
                        [D_new[p] for p in idx], [iors[p] for p in idx], [radii[p] for p in idx],
                        [lvs[p] for p in idx], cfg, hs, prog if progress is not None else None,
                        li,
                    )  # fmt: skip
                elif cfg.refine_method in ("joint", "converged"):
                    # one pair at a time (the stencil is a handful of evaluations without
                    # gradient; the converged points by torch.optim.LBFGS, one problem each
                    # -- packed_lbfgs packs them, above)
                    fn = (
                        pnc.refine_ior_joint
                        if cfg.refine_method == "joint"
                        else pnc.refine_ior_converged
                    )
                    Dr, ir = [], []
                    for j, p in enumerate(idx):
                        cb = None if progress is None else (lambda r, j=j: prog({**r, "pair": j}))
                        d_p, i_p = fn(D_new[p], iors[p], radii[p], lvs[p], cfg, hs[j], cb, li)
                        Dr.append(d_p)
                        ir.append(i_p)
                else:
                    Dr, ir = refine_ior_packed(
                        [D_new[p] for p in idx], [iors[p] for p in idx], sub, cfg, shared_ior,
                        hs, prog if progress is not None else None, li,
                    )  # fmt: skip
                for j, p in enumerate(idx):
                    D_new[p], iors[p] = Dr[j], ir[j]
                    raws[p] = pnc._raw(ir[j], Dr[j])
        elif pnc._final_steps(cfg, li):
            ok_p = [p for p in range(P) if fin[p]] if not shared_ior or all(fin) else []
            for p in ok_p:
                pnc.set_robust_scale(lvs[p], D_new[p], iors[p], cfg)
            if ok_p:
                Dr, ir = pnc.final_index_step(
                    [D_new[p] for p in ok_p], [iors[p] for p in ok_p], [radii[p] for p in ok_p],
                    [lvs[p] for p in ok_p], cfg, li, [histories[p] for p in ok_p], shared_ior,
                )  # fmt: skip
                for p, Dp, n_p in zip(ok_p, Dr, ir, strict=True):
                    D_new[p], iors[p], raws[p] = Dp, n_p, pnc._raw(n_p, Dp)
        elif pnc._polishes(cfg, li) and cfg.packed_lbfgs:
            ok_p = [p for p in range(P) if fin[p]]
            pol = polish_packed(
                [D_new[p] for p in ok_p], [iors[p] for p in ok_p], [radii[p] for p in ok_p],
                [lvs[p] for p in ok_p], cfg, li,
            )  # fmt: skip
            for p, Dp in zip(ok_p, pol, strict=True):
                D_new[p] = Dp
        elif pnc._polishes(cfg, li):
            for p in range(P):
                if fin[p]:
                    D_new[p] = pnc.polish_depths(D_new[p], iors[p], radii[p], lvs[p], cfg, li)
        for p in range(P):
            with torch.no_grad():
                D_new[p] = torch.where(torch.isfinite(D_new[p]), D_new[p], D0s[p])
                if not torch.isfinite(raws[p]):
                    raws[p] = pnc._raw(cfg.ior_init, D0s[p])
        D_prev, cam_prev = D_new, cams_l
    elapsed = (time.perf_counter() - t_start) / max(P, 1)
    out = []
    for p in range(P):
        views = views_l[p]
        lv = PNCLevel.build(
            views, z_refs[p], cfg.pca_min_valid, seg_ref=cfg.segment_weight * radii[p]
        )
        D_fin = torch.stack(
            [pnc._resample_depth(D_prev[p][k], cam_prev[p][k], views[k].camera) for k in (0, 1)]
        )
        with torch.no_grad():
            ior = 1.0 + torch.exp(raws[p])
            E, terms = pnc.config_energy(D_fin, ior, lv, cfg)
        try:
            pnc._check_ior_bounds(float(ior), cfg)
        except TorchreconError as e:
            raise type(e)(f"pair {p}: {e}") from e
        out.append(
            SurfaceResult.from_terms(views, D_fin, ior, terms, histories[p], cfg, elapsed, float(E))
        )
    return out


__all__ = [
    "PackedLevel",
    "packed_terms",
    "packed_energy",
    "packed_solve",
    "intersect_packed",
    "can_pack",
    "thickness_start",
    "chunk_size",
    "global_search_packed",
    "refine_ior_packed",
    "reconstruct_packed",
    "lbfgs_solve_packed",
    "lbfgs_solve_levels",
    "converged_search_packed",
    "polish_packed",
]
