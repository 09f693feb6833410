"""Surface ops across devices, dtypes and batches: the PNC energy terms, the denoise fit and the
ray construction of the correspondences."""

from __future__ import annotations

import pytest
import torch

from tests.op_testing import OpTester, assert_close, assert_follows, gradcheck
from torchrecon.geometry.cameras import PinholeCamera
from torchrecon.geometry.transforms import look_at
from torchrecon.surface import (
    RayCorrespondences,
    initial_depths,
    intersect_depth_map,
    local_polynomial_fit,
    pnc_term,
    sample_grid,
    single_view_energy,
    smoothness,
    snell_normals_path,
)
from torchrecon.surface.synthetic import SHAPES, SyntheticRig, trace_view, view_correspondences

F64 = torch.float64


def unit(x: torch.Tensor) -> torch.Tensor:
    return torch.nn.functional.normalize(x, dim=-1)


def camera16(size: int = 16) -> PinholeCamera:
    T = look_at(
        torch.tensor([[0.0, -0.6, 0.0]], dtype=F64),
        torch.zeros(1, 3, dtype=F64),
        torch.tensor([[0.0, 0.0, 1.0]], dtype=F64),
    )
    return PinholeCamera.from_fov(size, size, 0.3, T)


# ---------------------------------------------------------------------------- energy terms
class TestPncTerm(OpTester):
    batch_dims = (0, 0)
    differentiable = True

    def op(self, P, S):
        return pnc_term(P, S)

    def inputs(self, batch, device, dtype):
        g = self.generator()
        P = unit(torch.randn(batch, 3, generator=g, dtype=F64))
        S = unit(torch.randn(batch, 3, generator=g, dtype=F64))
        return P.to(device, dtype), S.to(device, dtype)

    def expected_shapes(self, batch):
        return [(batch,)]

    def test_known_values(self, device, dtype):
        P = torch.tensor([[0.0, 0.0, 1.0]] * 3, dtype=dtype, device=device)
        S = torch.tensor(
            [[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.6, 0.0, 0.8]], dtype=dtype, device=device
        )
        want = torch.tensor([0.0, 1.0, 0.2], dtype=dtype, device=device)
        assert_close(pnc_term(P, S), want, rtol=0.0, atol=1e-6)


class TestSnellNormalsPath(OpTester):
    """A two-interface path; the camera centre and the index are shared by the batch."""

    batch_dims = (0, 0, None, 0, None)
    differentiable = True

    def op(self, front, back, center, in_dir, ior):
        return snell_normals_path(front, back, center, in_dir, ior)

    def inputs(self, batch, device, dtype):
        g = self.generator(2)
        front = torch.randn(batch, 3, generator=g, dtype=F64) * 0.01
        back = torch.randn(batch, 3, generator=g, dtype=F64) * 0.01 + torch.tensor([0, 0.08, 0])
        center = torch.tensor([0.0, -0.6, 0.0], dtype=F64)
        in_dir = unit(
            torch.randn(batch, 3, generator=g, dtype=F64) * 0.1 + torch.tensor([0, -1.0, 0])
        )
        ior = torch.tensor(1.5, dtype=F64)
        return tuple(x.to(device, dtype) for x in (front, back, center, in_dir, ior))

    def expected_shapes(self, batch):
        return [(batch, 3), (batch, 3), (batch,)]

    def test_straight_path_gives_the_axis(self, device, dtype):
        # light along -y through two points on the y axis: both normals are the y axis
        front = torch.tensor([[0.0, -0.05, 0.0]], dtype=dtype, device=device)
        back = torch.tensor([[0.0, 0.05, 0.0]], dtype=dtype, device=device)
        c = torch.tensor([0.0, -0.6, 0.0], dtype=dtype, device=device)
        d = torch.tensor([[0.0, -1.0, 0.0]], dtype=dtype, device=device)
        S_f, S_b, seg = snell_normals_path(
            front, back, c, d, torch.tensor(1.5, dtype=dtype, device=device)
        )
        assert_follows((S_f, S_b, seg), device, dtype)
        assert_close(
            S_f.abs(),
            torch.tensor([[0.0, 1.0, 0.0]], dtype=dtype, device=device),
            rtol=0.0,
            atol=1e-6,
        )
        assert_close(
            S_b.abs(),
            torch.tensor([[0.0, 1.0, 0.0]], dtype=dtype, device=device),
            rtol=0.0,
            atol=1e-6,
        )
        assert_close(seg, torch.tensor([0.1], dtype=dtype, device=device))


class TestSmoothness(OpTester):
    batch_dims = (0, 0)
    differentiable = True

    def op(self, depth, footprint):
        return smoothness(depth, footprint, 1), smoothness(depth, footprint, 2)

    def inputs(self, batch, device, dtype):
        g = self.generator(3)
        depth = 0.6 + 0.01 * torch.randn(batch, 5, 6, generator=g, dtype=F64)
        fp = 1e-3 * (1 + torch.rand(batch, generator=g, dtype=F64))
        return depth.to(device, dtype), fp.to(device, dtype)

    def expected_shapes(self, batch):
        return [(batch,), (batch,)]

    def test_ramp_known_answer(self, device, dtype):
        x = torch.arange(6, dtype=dtype, device=device)
        depth = (0.5 + 0.002 * x).expand(2, 4, 6)  # slope 2 mm per pixel along x
        fp = torch.tensor([1e-3, 2e-3], dtype=dtype, device=device)
        e1, e2 = self.op(depth, fp)
        # order 1: mean over the x pairs of (2e-3 / f)^2 and 0 over the y pairs, halved
        assert_close(e1, torch.tensor([2.0, 0.5], dtype=dtype, device=device), rtol=1e-5, atol=0.0)
        assert_close(e2, torch.zeros(2, dtype=dtype, device=device), rtol=0.0, atol=1e-6)


class TestSampleGrid(OpTester):
    """Bilinear samples; the batch is the points, the grid is shared."""

    batch_dims = (None, 0)
    differentiable = True

    def op(self, grid, uv):
        return sample_grid(grid, uv)

    def inputs(self, batch, device, dtype):
        g = self.generator(4)
        grid = torch.randn(5, 7, 2, generator=g, dtype=F64)
        uv = torch.rand(batch, 2, generator=g, dtype=F64) * torch.tensor([5.0, 3.0]) + 0.5
        return grid.to(device, dtype), uv.to(device, dtype)

    def expected_shapes(self, batch):
        return [(batch, 2)]

    def test_bilinear_known_answer(self, device, dtype):
        grid = torch.arange(12, dtype=dtype, device=device).reshape(3, 4, 1)  # value 4 v + u
        uv = torch.tensor(
            [[0.0, 0.0], [3.0, 2.0], [1.5, 0.5], [2.25, 1.0]], dtype=dtype, device=device
        )
        want = torch.tensor([[0.0], [11.0], [3.5], [6.25]], dtype=dtype, device=device)
        assert_close(sample_grid(grid, uv), want, rtol=0.0, atol=1e-5)


class TestIntersectDepthMap(OpTester):
    """Rays into a gently curved depth map; each ray's Newton solve is its own."""

    batch_dims = (0, 0, None, None, 0)
    differentiable = True
    grad_inputs = (2,)  # the implicit gradient with respect to the depth map
    gradcheck_kwargs = {"atol": 1e-6}

    def op(self, origins, dirs, depth, cam, t0):
        tol = 1e-9 if depth.dtype == F64 else 1e-5
        return intersect_depth_map(origins, dirs, depth, cam, t0, iters=15, tol=tol)

    def inputs(self, batch, device, dtype):
        yy, xx = torch.meshgrid(torch.arange(6.0), torch.arange(6.0), indexing="ij")
        depth = (0.6 + 0.002 * torch.sin(0.7 * xx) + 0.001 * yy).to(F64)
        g = self.generator(5)
        o = torch.cat(
            [0.004 * torch.randn(batch, 1, generator=g, dtype=F64), torch.full((batch, 1), 0.3, dtype=F64),
             0.004 * torch.randn(batch, 1, generator=g, dtype=F64)], 1,
        )  # fmt: skip
        d = unit(
            torch.tensor([0.0, -1.0, 0.0], dtype=F64)
            + 0.01 * torch.randn(batch, 3, generator=g, dtype=F64)
        )
        t0 = torch.full((batch,), 0.3, dtype=F64)
        cam = camera16(6).to(device=device, dtype=dtype)
        return (
            o.to(device, dtype),
            d.to(device, dtype),
            depth.to(device, dtype),
            cam,
            t0.to(device, dtype),
        )

    def expected_shapes(self, batch):
        return [(batch,), (batch, 2), (batch,)]

    def test_all_rays_converge(self, device, dtype):
        t, uv, ok = self.op(*self.inputs(4, device, dtype))
        assert ok.dtype == torch.bool and bool(ok.all())


# ---------------------------------------------------------------------------- denoise
class TestLocalPolynomialFit(OpTester):
    """Channels are fitted independently when no residual gate couples them (the gate compares
    with the median over all fitted values)."""

    batch_dims = (2, None)
    out_dim = 2
    differentiable = True
    grad_inputs = (0,)

    def op(self, field, mask):
        return local_polynomial_fit(field, mask, window=3, degree=1, gate=None)

    def inputs(self, batch, device, dtype):
        g = self.generator(6)
        field = torch.randn(6, 7, batch, generator=g, dtype=F64)
        mask = torch.rand(6, 7, generator=g) > 0.2
        return field.to(device, dtype), mask.to(device)

    def expected_shapes(self, batch):
        return [(6, 7, batch)]

    def test_plane_is_reproduced(self, device, dtype):
        ys = torch.arange(6, dtype=dtype, device=device)
        xs = torch.arange(7, dtype=dtype, device=device)
        yy, xx = torch.meshgrid(ys, xs, indexing="ij")
        plane = torch.stack([0.125 * xx - 0.25 * yy + 1.0, 0.5 * yy], -1)
        mask = torch.ones(6, 7, dtype=torch.bool, device=device)
        out = self.op(plane, mask)  # exact data: a plane fit reproduces a plane
        assert_follows(out, device, dtype)
        assert_close(out, plane, rtol=0.0, atol=1e-5 if dtype == torch.float32 else 1e-10)


# ---------------------------------------------------------------------------- correspondences
@pytest.fixture(scope="module")
def tiny_view():
    rig = SyntheticRig(width=12, height=12)
    view = trace_view(SHAPES["sphere"](), rig, 1.5, 0.0)
    return rig, view


def _from_screen_points(rig, view, sp0, sp1, device, dtype):
    return RayCorrespondences.from_screen_points(
        sp0,
        sp1,
        view.camera.to(device=device, dtype=dtype),
        rig,
        view.monitor_poses[0].to(device, dtype),
        view.monitor_poses[1].to(device, dtype),
        valid=view.valid.to(device),
        object_mask=view.object_mask.to(device),
    )


class TestFromScreenPoints:
    def test_follows_the_screen_points(self, tiny_view, device, dtype):
        rig, view = tiny_view
        sp0, sp1 = (s.to(device, dtype) for s in view.screen_points)
        c = _from_screen_points(rig, view, sp0, sp1, device, dtype)
        assert_follows((c.in_point, c.in_dir, c.valid, c.object_mask), device, dtype)
        assert c.camera.dtype == dtype and c.camera.device.type == torch.device(device).type
        ref = view_correspondences(view, rig)
        assert torch.equal(c.valid.cpu(), ref.valid) and c.n_valid > 10
        tol = 1e-4 if dtype == torch.float32 else 1e-12
        m = ref.valid
        assert_close(c.in_dir.cpu().double()[m], ref.in_dir[m], rtol=0.0, atol=tol)
        assert_close(c.in_point.cpu().double()[m], ref.in_point[m], rtol=0.0, atol=tol)

    def test_gradcheck_in_the_screen_points(self, tiny_view):
        rig, view = tiny_view
        m = view.valid

        def rays(sp0, sp1):
            c = _from_screen_points(rig, view, sp0, sp1, "cpu", F64)
            return c.in_point[m], c.in_dir[m]

        assert gradcheck(rays, [view.screen_points[0], view.screen_points[1]], fast_mode=True)

    def test_to_moves_every_tensor(self, tiny_view, device, dtype):
        rig, view = tiny_view
        c = view_correspondences(view, rig).to(device=device, dtype=dtype)
        assert_follows((c.in_point, c.in_dir, c.valid, c.object_mask, c.axis_point), device, dtype)
        assert c.camera.dtype == dtype


class TestEnergiesFollowTheViews:
    def test_initial_depths(self, tiny_view, device, dtype):
        rig, view = tiny_view
        c = view_correspondences(view, rig).to(device=device, dtype=dtype)
        D, radius = initial_depths([c, c])
        assert_follows(D, device, dtype)
        assert D.shape == (2, 12, 12) and bool(torch.isfinite(D).all())

    def test_single_view_energy(self, tiny_view, device, dtype):
        rig, view = tiny_view
        c = view_correspondences(view, rig).to(device=device, dtype=dtype)
        D = torch.where(view.depth > 0, view.depth, torch.full_like(view.depth, 0.6)).to(
            device, dtype
        )
        t = torch.full((12, 12), 0.05, dtype=dtype, device=device)
        e, info = single_view_energy(D, t, 1.5, c, smooth_weight=1e-3)
        assert_follows((e, info["E_pnc"]), device, dtype)
        assert e.shape == () and bool(torch.isfinite(e)) and info["n_terms"] > 0

    def test_single_view_energy_gradcheck(self, tiny_view):
        rig, view = tiny_view
        c = view_correspondences(view, rig)
        D = torch.where(view.depth > 0, view.depth, torch.full_like(view.depth, 0.6))
        t = torch.full((12, 12), 0.05, dtype=F64) + 1e-3 * torch.rand(
            12, 12, dtype=F64, generator=torch.Generator().manual_seed(0)
        )

        def energy(D, t, n):
            return single_view_energy(D, t, n, c, smooth_weight=1e-3)[0]

        assert gradcheck(energy, [D, t, torch.tensor(1.5, dtype=F64)], atol=1e-5, rtol=1e-3)
