"""The ray casts with the projection out of the Newton loop (torchrecon.surface.affine_cast)
against intersect_packed (points, flags, gradients), and the packed energy with them
(PNCConfig.affine_cast) against the energy without."""

from __future__ import annotations

import math

import pytest
import torch

from torchrecon.surface import packed, pnc
from torchrecon.surface.affine_cast import affine_rays, intersect_affine
from torchrecon.surface.pnc import PNCConfig, PNCLevel

from .conftest import truth_depths


def _plane_rays(B: int, N: int, gen: torch.Generator, dtype=torch.float64):
    """Rays from ``z = 0`` towards a camera at ``z = 1`` looking down ``-z`` at a depth map of
    wavy planes (every ray meets it), with the camera's projection ``(B, 3, 4)``."""
    H = W = 17
    f = 20.0
    K = torch.tensor([[f, 0.0, (W - 1) / 2], [0.0, f, (H - 1) / 2], [0.0, 0.0, 1.0]], dtype=dtype)
    # world -> camera: x_c = x, y_c = -y, z_c = 1 - z (camera at z = 1 looking down)
    Rt = torch.tensor([[1.0, 0, 0, 0], [0, -1.0, 0, 0], [0, 0, -1.0, 1.0]], dtype=dtype)
    P = (K @ Rt).expand(B, 3, 4).contiguous()
    o = torch.zeros(B, N, 3, dtype=dtype)
    o[..., :2] = (torch.rand(B, N, 2, generator=gen, dtype=dtype) - 0.5) * 0.5
    d = torch.zeros(B, N, 3, dtype=dtype)
    d[..., :2] = (torch.rand(B, N, 2, generator=gen, dtype=dtype) - 0.5) * 0.2
    d[..., 2] = 1.0
    d = d / d.norm(dim=-1, keepdim=True)
    yy, xx = torch.meshgrid(
        torch.arange(H, dtype=dtype), torch.arange(W, dtype=dtype), indexing="ij"
    )
    depth = 0.6 + 0.01 * torch.sin(xx / 3)[None] + 0.01 * torch.cos(yy / 4)[None]
    depth = depth + 0.02 * torch.rand(B, 1, 1, generator=gen, dtype=dtype)
    return o, d, P, depth.expand(B, H, W).contiguous()


class TestAffineCast:
    @pytest.mark.parametrize("iters", [3, 10])
    def test_same_points_flags_and_gradients_as_intersect_packed(self, iters):
        gen = torch.Generator().manual_seed(3)
        o, d, P, depth = _plane_rays(3, 40, gen)
        t0 = torch.full((3, 40), 0.3, dtype=o.dtype)
        D1 = depth.clone().requires_grad_(True)
        D2 = depth.clone().requires_grad_(True)
        t_r, uv_r, ok_r = packed.intersect_packed(o, d, D1, P, t0, iters=iters, tol=1e-6)
        A, C = affine_rays(o, d, P, depth.shape[-2:])
        t_a, g_a, ok_a = intersect_affine(A, C, D2, t0, iters=iters, tol=1e-6)
        assert torch.equal(ok_r, ok_a)
        assert int(ok_a.sum()) > 60  # the casts converge on most of the 120 rays
        H, W = depth.shape[-2:]
        uv_a = torch.stack([(g_a[..., 0] + 1) * (W - 1) / 2, (g_a[..., 1] + 1) * (H - 1) / 2], -1)
        assert torch.allclose(t_a, t_r, rtol=0, atol=1e-12)
        assert torch.allclose(uv_a, uv_r, rtol=0, atol=1e-9)
        # the gradient through t and the met points (a random linear read-out of both)
        w_t = torch.randn(t_r.shape, generator=gen, dtype=o.dtype)
        w_uv = torch.randn(uv_r.shape, generator=gen, dtype=o.dtype)
        (g_r,) = torch.autograd.grad((w_t * t_r).sum() + (w_uv * uv_r).sum(), D1)
        (g_f,) = torch.autograd.grad((w_t * t_a).sum() + (w_uv * uv_a).sum(), D2)
        assert float(g_r.abs().max()) > 1.0
        assert torch.allclose(g_f, g_r, rtol=1e-8, atol=1e-8 * float(g_r.abs().max()))

    def test_rays_that_miss_are_flagged_as_the_reference_flags_them(self):
        gen = torch.Generator().manual_seed(5)
        o, d, P, depth = _plane_rays(2, 30, gen)
        d[:, :10, :2] *= 40.0  # steep rays that leave the grid
        d = d / d.norm(dim=-1, keepdim=True)
        t0 = torch.full((2, 30), 0.3, dtype=o.dtype)
        _, _, ok_r = packed.intersect_packed(o, d, depth, P, t0, iters=10, tol=1e-6)
        A, C = affine_rays(o, d, P, depth.shape[-2:])
        _, _, ok_a = intersect_affine(A, C, depth, t0, iters=10, tol=1e-6)
        assert not bool(ok_r[:, :10].all())
        assert torch.equal(ok_r, ok_a)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_packed_energy_with_affine_casts_equals_the_energy_without(sphere32, ellipsoid32, dtype):
    """Two problems (the sphere and the ellipsoid, 32 px, the true depths): the energy, its term
    masks and its gradient equal with the affine casts to the rounding of the dtype (float32:
    with the 1e-5 m cast tolerance, at most 0.2 % of the terms flip)."""
    probs = []
    for _, _, gts, views in (sphere32, ellipsoid32):
        views = [v.to(dtype=dtype) for v in views]
        D = truth_depths(gts, views).to(dtype)
        probs.append((D, PNCLevel.build(views, D.median(), 9)))
    D = torch.stack([p[0] for p in probs])
    n = torch.tensor([1.5, 1.48], dtype=dtype)
    out = []
    for fused in (False, True):
        plv = packed.PackedLevel.from_levels([p[1] for p in probs])
        plv.fix_select(3)
        plv.affine_cast = fused
        # float32: the 1e-5 m tolerance of the smooth packed energy (at 1e-7 a few per cent of
        # the rays sit at float32's rounding of the residual and flip either way)
        plv.cast_tol = 1e-7 if dtype == torch.float64 else 1e-5
        Dk = D.clone().requires_grad_(True)
        E, parts = packed.packed_energy(Dk, n, plv, 1e-5)
        (g,) = torch.autograd.grad(E.sum(), Dk)
        # a second evaluation from the casts' warm starts (the solves' case)
        E2, _ = packed.packed_energy(Dk.detach() + 1e-5, n, plv, 1e-5)
        out.append((E.detach(), g, parts, E2))
    (E0, g0, p0, E20), (E1, g1, p1, E21) = out
    flips = int((p0["ok_front"] != p1["ok_front"]).sum() + (p0["ok_back"] != p1["ok_back"]).sum())
    if dtype == torch.float64:
        assert flips == 0
    else:
        assert flips <= 0.002 * int(p0["n_terms"].sum())
    assert int(p0["n_terms"].min()) > 300
    # float32: an energy of 3e-5 from terms 1 - |P . S| read 1.1e-4 apart at most (measured)
    rel = 1e-9 if dtype == torch.float64 else 3e-4
    assert torch.allclose(E1, E0, rtol=rel, atol=0)
    assert torch.allclose(E21, E20, rtol=rel, atol=0)
    assert torch.allclose(
        g1, g0, rtol=0, atol=(1e-7 if dtype == torch.float64 else 1e-2) * float(g0.abs().max())
    )


def test_config_flags_reach_the_packed_level(sphere32):
    _, _, gts, views = sphere32
    D = truth_depths(gts, views)
    lv = PNCLevel.build(views, D.median(), 9)
    plv = packed.PackedLevel.from_levels([lv])
    cfg = PNCConfig(affine_cast=True)
    packed._PackedProblem(D[None], torch.tensor([0.05]), plv, cfg, torch.stack([pnc._raw(1.5, D)]))
    assert plv.affine_cast
    plv.fix_select(3)
    packed.packed_energy(D[None], torch.tensor([1.5], dtype=D.dtype), plv)
    assert plv.affine is not None and plv.affine[0].shape[0] == 2
    sub = plv.take(torch.tensor([0]), 3)
    assert sub.affine_cast and torch.equal(sub.affine[0], plv.affine[0])
    assert math.isfinite(
        float(packed.packed_energy(D[None], torch.tensor([1.5], dtype=D.dtype), sub)[0])
    )


def test_one_warm_view_and_one_cold_view(sphere32):
    """A level whose casts start warm in one view and cold in the other (two casts of their
    own step counts, view by view): the same energy and masks as the default casts."""
    _, _, gts, views = sphere32
    D = truth_depths(gts, views)
    lv = PNCLevel.build(views, D.median(), 9)
    out = []
    for fused in (False, True):
        plv = packed.PackedLevel.from_levels([lv])
        plv.fix_select(3)
        plv.affine_cast = fused
        n = torch.tensor([1.5], dtype=D.dtype)
        packed.packed_energy(D[None], n, plv, 1e-5)
        plv.t_cache = [plv.t_cache[0], None]
        E, parts = packed.packed_energy(D[None] + 1e-5, n, plv, 1e-5)
        out.append((E, parts))
    (E0, p0), (E1, p1) = out
    assert torch.equal(p0["ok_front"], p1["ok_front"]) and torch.equal(p0["ok_back"], p1["ok_back"])
    assert int(p0["n_terms"][0]) > 300
    assert torch.allclose(E1, E0, rtol=1e-9, atol=0)
