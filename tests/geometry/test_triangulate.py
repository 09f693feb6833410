"""Triangulation: V-view DLT, closest point to rays, ray-plane intersection."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchrecon.errors import ShapeError
from torchrecon.geometry.cameras import PinholeCamera
from torchrecon.geometry.triangulate import (
    closest_point_between_rays,
    ray_plane_intersection,
    triangulate_dlt,
)

SETTINGS = settings(max_examples=50, deadline=None)


def _rig(V=4, dtype=torch.float64, device="cpu"):
    """V cameras on an arc 2 m from the origin, looking at it, 640x480, 60 degree FOV."""
    ang = torch.linspace(0, 1.2, V, dtype=dtype, device=device)
    eye = torch.stack([2 * torch.sin(ang), -2 * torch.cos(ang), 0.3 + 0 * ang], -1)
    target = torch.zeros(V, 3, dtype=dtype, device=device)
    return PinholeCamera.looking_at(eye, target, 640, 480, math.radians(60))


def _points(N, seed=0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    return ((torch.rand(N, 3, generator=g, dtype=torch.float64) - 0.5) * 0.5).to(dtype)


class TestTriangulateDlt:
    def test_noiseless_exact(self, device, dtype):
        cams = _rig(dtype=dtype, device=device)
        X = _points(200, dtype=dtype).to(device)
        uv, _ = cams.project(X[None].expand(4, -1, -1))
        Xh = triangulate_dlt(cams.projection_matrices()[None], uv[None])
        assert Xh.shape == (1, 200, 3) and Xh.dtype == dtype and Xh.device.type == device.type
        tol = 2e-6 if dtype == torch.float32 else 1e-12  # measured 3.4e-7 / 5e-16
        torch.testing.assert_close(Xh[0], X, atol=tol, rtol=0)

    def test_noise_within_first_order_bound(self):
        """With pixel noise sigma the error follows the first-order covariance
        sigma^2 (J^T J)^-1 of the projection Jacobian J (the DLT is near maximum likelihood)."""
        cams = _rig()
        P = cams.projection_matrices()
        N, sigma = 2000, 0.5
        X = _points(N)
        uv, _ = cams.project(X[None].expand(4, -1, -1))

        def proj(x):
            q = P @ torch.cat([x, torch.ones(1, dtype=x.dtype)])
            return (q[:, :2] / q[:, 2:]).reshape(-1)

        J = torch.func.vmap(torch.func.jacrev(proj))(X)  # (N, 2V, 3)
        cov = sigma**2 * torch.linalg.inv(J.transpose(-1, -2) @ J)
        g = torch.Generator().manual_seed(1)
        noisy = uv + sigma * torch.randn(uv.shape, generator=g, dtype=uv.dtype)
        e = triangulate_dlt(P[None], noisy[None])[0] - X
        m2 = (e[:, None, :] @ torch.linalg.solve(cov, e[:, :, None])).reshape(-1)
        # chi-square with 3 dof: mean 3 (measured 3.14); max over 2000 draws (measured 19.5)
        assert 0.8 < float(m2.mean()) / 3 < 1.25
        assert float(m2.max()) < 35.0

    def test_matches_opencv_two_views(self):
        cams = _rig(2)
        X = _points(50)
        uv, _ = cams.project(X[None].expand(2, -1, -1))
        P = cams.projection_matrices()
        Xcv = cv2.triangulatePoints(P[0].numpy(), P[1].numpy(), uv[0].T.numpy(), uv[1].T.numpy())
        Xh = triangulate_dlt(P[None], uv[None])[0]
        np.testing.assert_allclose(Xh.numpy(), (Xcv[:3] / Xcv[3]).T, atol=1e-10)

    def test_weights_drop_views(self):
        cams = _rig(4)
        X = _points(30)
        uv, _ = cams.project(X[None].expand(4, -1, -1))
        uv = uv.clone()
        uv[2:, :10] = float("nan")  # points 0..9 unseen in views 2, 3
        w = torch.ones(1, 4, 30, dtype=torch.float64)
        w[0, 2:, :10] = 0
        w[0, 1:, 10:12] = 0  # points 10, 11 seen once only
        Xh, valid = triangulate_dlt(
            cams.projection_matrices()[None], uv[None], w, return_valid=True
        )
        assert not valid[0, 10:12].any() and torch.isnan(Xh[0, 10:12]).all()
        mask = valid[0]
        assert int(mask.sum()) == 28
        torch.testing.assert_close(Xh[0][mask], X[mask], atol=1e-12, rtol=0)

    def test_weight_reduces_outlier_influence(self):
        cams = _rig(4)
        X = _points(20)
        uv, _ = cams.project(X[None].expand(4, -1, -1))
        bad = uv.clone()
        bad[0] += 5.0  # view 0 off by 5 pixels
        w = torch.ones(1, 4, 20, dtype=torch.float64)
        e_full = (triangulate_dlt(cams.projection_matrices()[None], bad[None])[0] - X).norm(dim=-1)
        w[0, 0] = 0.01
        e_w = (triangulate_dlt(cams.projection_matrices()[None], bad[None], w)[0] - X).norm(dim=-1)
        assert (e_w < 0.1 * e_full).all()

    def test_batch_invariance(self):
        cams = _rig(3)
        X = torch.stack([_points(10, 0), _points(10, 1)])
        P = cams.projection_matrices()
        uv = torch.stack([cams.project(X[b][None].expand(3, -1, -1))[0] for b in range(2)])
        uv = uv + 0.3 * torch.randn(
            uv.shape, dtype=uv.dtype, generator=torch.Generator().manual_seed(2)
        )
        Xh = triangulate_dlt(P[None].expand(2, -1, -1, -1), uv)
        for b in range(2):
            torch.testing.assert_close(Xh[b : b + 1], triangulate_dlt(P[None], uv[b : b + 1]))

    def test_pixel_unit_invariance(self):
        """Rescaling the image (pixels and K together) does not change the answer."""
        cams = _rig(3)
        X = _points(10)
        uv, _ = cams.project(X[None].expand(3, -1, -1))
        uv = uv + 0.4 * torch.randn(
            uv.shape, dtype=uv.dtype, generator=torch.Generator().manual_seed(3)
        )
        S = torch.diag(torch.tensor([10.0, 10.0, 1.0], dtype=torch.float64))
        P = cams.projection_matrices()
        torch.testing.assert_close(
            triangulate_dlt((S @ P)[None], 10 * uv[None]), triangulate_dlt(P[None], uv[None])
        )

    def test_gradcheck(self):
        cams = _rig(3)
        X = _points(3)
        uv, _ = cams.project(X[None].expand(3, -1, -1))
        g = torch.Generator().manual_seed(4)
        uv = (uv + 0.5 * torch.randn(uv.shape, dtype=uv.dtype, generator=g))[None]
        P = cams.projection_matrices()[None]
        w = torch.rand(1, 3, 3, dtype=torch.float64, generator=g) + 0.5
        inputs = (P.clone().requires_grad_(), uv.requires_grad_(), w.requires_grad_())
        assert torch.autograd.gradcheck(triangulate_dlt, inputs)

    def test_bad_input(self):
        with pytest.raises(ShapeError, match="P"):
            triangulate_dlt(torch.zeros(1, 2, 3, 3), torch.zeros(1, 2, 5, 2))
        with pytest.raises(ShapeError, match="uv"):
            triangulate_dlt(torch.zeros(1, 2, 3, 4), torch.zeros(1, 3, 5, 2))
        with pytest.raises(ShapeError, match="weights"):
            triangulate_dlt(torch.zeros(1, 2, 3, 4), torch.zeros(1, 2, 5, 2), torch.ones(1, 2, 4))
        with pytest.raises(ShapeError, match="at least 2 views"):
            triangulate_dlt(torch.zeros(1, 1, 3, 4), torch.zeros(1, 1, 5, 2))


class TestClosestPointBetweenRays:
    def test_rays_through_a_point(self, device, dtype):
        cams = _rig(dtype=dtype, device=device)
        X = _points(100, dtype=dtype).to(device)
        uv, _ = cams.project(X[None].expand(4, -1, -1))
        o, d = cams.rays(uv)  # (V, N, 3)
        p, res = closest_point_between_rays(o.transpose(0, 1), d.transpose(0, 1))
        assert p.shape == (100, 3) and res.shape == (100,) and p.dtype == dtype
        tol = 5e-5 if dtype == torch.float32 else 1e-12  # measured 1.5e-5 / 3e-14
        torch.testing.assert_close(p, X, atol=tol, rtol=0)
        assert float(res.max()) < tol

    def test_two_skew_lines(self):
        o = torch.tensor([[0.0, 0, 0], [0.0, 0, 1.0]], dtype=torch.float64)
        d = torch.tensor([[1.0, 0, 0], [0.0, 3.0, 0]], dtype=torch.float64)  # any length
        p, res = closest_point_between_rays(o, d)
        torch.testing.assert_close(p, torch.tensor([0.0, 0.0, 0.5], dtype=torch.float64))
        assert float(res) == pytest.approx(0.5)

    def test_weights(self):
        o = torch.tensor([[0.0, 0, 0], [0.0, 0, 1.0], [5.0, 5.0, 5.0]], dtype=torch.float64)
        d = torch.tensor([[1.0, 0, 0], [0.0, 1.0, 0], [1.0, 1.0, 0.0]], dtype=torch.float64)
        p, res = closest_point_between_rays(o, d, torch.tensor([1.0, 1.0, 0.0]).double())
        p2, res2 = closest_point_between_rays(o[:2], d[:2])
        torch.testing.assert_close(p, p2)
        torch.testing.assert_close(res, res2)
        # weighting toward the first line pulls the point onto it
        p3, _ = closest_point_between_rays(o[:2], d[:2], torch.tensor([3.0, 1.0]).double())
        torch.testing.assert_close(p3, torch.tensor([0.0, 0.0, 0.25], dtype=torch.float64))

    def test_parallel_rays_stay_finite(self):
        o = torch.tensor([[0.0, 0, 0], [1.0, 0, 0]])
        d = torch.tensor([[0.0, 0, 1], [0.0, 0, 1]])
        p, res = closest_point_between_rays(o, d)
        assert torch.isfinite(p).all()
        torch.testing.assert_close(p, torch.tensor([0.5, 0.0, 0.0]))
        assert float(res) == pytest.approx(0.5)

    @SETTINGS
    @given(
        x=st.tuples(*[st.floats(-2, 2) for _ in range(3)]),
        seed=st.integers(0, 10_000),
        V=st.integers(2, 6),
    )
    def test_recovers_point(self, x, seed, V):
        g = torch.Generator().manual_seed(seed)
        X = torch.tensor(x, dtype=torch.float64)
        d = torch.randn(V, 3, generator=g, dtype=torch.float64)
        d = d / d.norm(dim=-1, keepdim=True)
        if float(torch.linalg.cross(d[0], d[1]).norm()) < 0.1:
            return  # nearly parallel lines: ill-conditioned
        t = torch.randn(V, 1, generator=g, dtype=torch.float64) * 3
        p, res = closest_point_between_rays(X - t * d, d)
        torch.testing.assert_close(p, X, atol=1e-9, rtol=0)
        assert float(res) < 1e-9

    def test_gradcheck(self):
        g = torch.Generator().manual_seed(5)
        o = torch.randn(4, 3, 3, generator=g, dtype=torch.float64).requires_grad_()
        d = torch.randn(4, 3, 3, generator=g, dtype=torch.float64).requires_grad_()
        w = torch.rand(4, 3, generator=g, dtype=torch.float64).add(0.5).requires_grad_()
        assert torch.autograd.gradcheck(closest_point_between_rays, (o, d, w))

    def test_bad_input(self):
        with pytest.raises(ShapeError, match="dirs"):
            closest_point_between_rays(torch.zeros(2, 3), torch.zeros(3, 3))
        with pytest.raises(ShapeError, match="weights"):
            closest_point_between_rays(torch.zeros(2, 3), torch.ones(2, 3), torch.ones(3))


class TestRayPlaneIntersection:
    def test_known_answers(self, device, dtype):
        o = torch.zeros(4, 3, device=device, dtype=dtype)
        d = torch.tensor([[0, 0, 1], [0, 0, -1], [1, 0, 0], [0, 1, 1]], device=device, dtype=dtype)
        pp = torch.tensor([0.0, 0.0, 2.0], device=device, dtype=dtype)
        pn = torch.tensor([0.0, 0.0, -3.0], device=device, dtype=dtype)  # any length/orientation
        t, p, valid = ray_plane_intersection(o, d, pp, pn)
        assert t.dtype == dtype and p.device.type == device.type
        torch.testing.assert_close(
            t, torch.tensor([2.0, -2.0, 0.0, 2.0], device=device, dtype=dtype)
        )
        torch.testing.assert_close(p[3], torch.tensor([0.0, 2.0, 2.0], device=device, dtype=dtype))
        assert valid.tolist() == [True, False, False, True]
        assert torch.isfinite(p).all()

    def test_points_lie_on_plane(self):
        g = torch.Generator().manual_seed(6)
        o = torch.randn(50, 3, generator=g, dtype=torch.float64)
        d = torch.randn(50, 3, generator=g, dtype=torch.float64)
        pp = torch.randn(50, 3, generator=g, dtype=torch.float64)
        pn = torch.randn(50, 3, generator=g, dtype=torch.float64)
        t, p, _ = ray_plane_intersection(o, d, pp, pn)
        torch.testing.assert_close(((p - pp) * pn).sum(-1), torch.zeros(50, dtype=torch.float64))
        torch.testing.assert_close(p, o + t[:, None] * d)

    def test_broadcast_shapes(self):
        o = torch.zeros(2, 5, 3)
        d = torch.tensor([0.0, 0.0, 1.0]).expand(2, 5, 3)
        t, p, valid = ray_plane_intersection(
            o, d, torch.tensor([0.0, 0, 1]), torch.tensor([0.0, 0, 1])
        )
        assert t.shape == valid.shape == (2, 5) and p.shape == (2, 5, 3)

    def test_gradcheck(self):
        g = torch.Generator().manual_seed(7)
        args = [
            torch.randn(5, 3, generator=g, dtype=torch.float64).requires_grad_() for _ in range(4)
        ]
        assert torch.autograd.gradcheck(lambda *a: ray_plane_intersection(*a)[:2], args)

    def test_bad_input(self):
        with pytest.raises(ShapeError, match="plane_normal"):
            ray_plane_intersection(torch.zeros(3), torch.ones(3), torch.zeros(3), torch.zeros(2))
        with pytest.raises(ShapeError, match="broadcastable"):
            ray_plane_intersection(
                torch.zeros(4, 3), torch.ones(5, 3), torch.zeros(3), torch.ones(3)
            )
