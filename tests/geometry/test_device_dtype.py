"""Geometry ops across devices, dtypes and batches (where the per-module tests check one device
or one dtype only): optics, transforms, triangulation, eigenvectors, neighbours, cameras."""

from __future__ import annotations

import torch

from tests.op_testing import OpTester, assert_close, assert_follows
from torchrecon.geometry import (
    PinholeCamera,
    axis_angle_to_matrix,
    closest_point_between_rays,
    depth_to_points,
    face_against,
    fresnel_transmittance,
    intrinsics_matrix,
    knn_indices,
    look_at,
    matrix_to_axis_angle,
    pca_normals_points,
    ray_plane_intersection,
    reflect,
    refract,
    se3_from_rt,
    se3_inverse,
    smallest_eigenvector,
    snell_normal,
    stratified_offsets,
    transform_directions,
    transform_points,
    triangulate_dlt,
)

F64 = torch.float64


def unit(x: torch.Tensor) -> torch.Tensor:
    return torch.nn.functional.normalize(x, dim=-1)


def randn(*shape, seed=0):
    return torch.randn(*shape, generator=torch.Generator().manual_seed(seed), dtype=F64)


def incident_pairs(batch, seed=0):
    """Unit incident directions and normals at incidence below 60 degrees (no TIR at 1.5)."""
    n = unit(randn(batch, 3, seed=seed))
    d = unit(-n + 0.5 * unit(randn(batch, 3, seed=seed + 1)))
    return d, n


# ---------------------------------------------------------------------------- optics
class TestReflect(OpTester):
    batch_dims = (0, 0)
    differentiable = True

    def op(self, d, n):
        return reflect(d, n)

    def inputs(self, batch, device, dtype):
        return tuple(x.to(device, dtype) for x in incident_pairs(batch))

    def expected_shapes(self, batch):
        return [(batch, 3)]

    def test_known_answer(self, device, dtype):
        d = unit(torch.tensor([[1.0, 0.0, -1.0]], dtype=dtype, device=device))
        n = torch.tensor([[0.0, 0.0, 1.0]], dtype=dtype, device=device)
        assert_close(
            reflect(d, n), unit(torch.tensor([[1.0, 0.0, 1.0]], dtype=dtype, device=device))
        )


class TestRefract(OpTester):
    batch_dims = (0, 0)
    differentiable = True

    def op(self, d, n):
        return refract(d, n, 1 / 1.5)

    def inputs(self, batch, device, dtype):
        return tuple(x.to(device, dtype) for x in incident_pairs(batch, seed=2))

    def expected_shapes(self, batch):
        return [(batch, 3), (batch,)]

    def test_tangential_component_scales_by_eta(self, device, dtype):
        d, n = self.inputs(6, device, dtype)
        t, tir = self.op(d, n)
        tan_d = d - (d * n).sum(-1, keepdim=True) * n
        tan_t = t - (t * n).sum(-1, keepdim=True) * n
        assert not bool(tir.any())
        assert_close(tan_t, tan_d / 1.5, rtol=0.0, atol=1e-6)


class TestSnellNormal(OpTester):
    batch_dims = (0, 0)
    differentiable = True

    def op(self, d_in, d_out):
        return snell_normal(d_in, d_out, 1 / 1.5)

    def inputs(self, batch, device, dtype):
        d, n = incident_pairs(batch, seed=3)
        t, _ = refract(d, n, 1 / 1.5)
        return d.to(device, dtype), t.to(device, dtype)

    def expected_shapes(self, batch):
        return [(batch, 3)]

    def test_recovers_the_normal(self, device, dtype):
        d, n = incident_pairs(5, seed=3)
        t, _ = refract(d, n, 1 / 1.5)
        m = self.op(d.to(device, dtype), t.to(device, dtype))
        assert_follows(m, device, dtype)
        assert_close(
            (m.double().cpu() * n).sum(-1).abs(), torch.ones(5, dtype=F64), rtol=0.0, atol=1e-5
        )


class TestFresnelAndFacing(OpTester):
    batch_dims = (0, 0, 0)
    differentiable = True
    grad_inputs = (0,)

    def op(self, cos_i, n, d):
        return fresnel_transmittance(cos_i, 1 / 1.5), face_against(n, d)

    def inputs(self, batch, device, dtype):
        c = torch.linspace(0.3, 0.95, batch, dtype=F64)
        n, d = unit(randn(batch, 3, seed=4)), unit(randn(batch, 3, seed=5))
        return c.to(device, dtype), n.to(device, dtype), d.to(device, dtype)

    def expected_shapes(self, batch):
        return [(batch,), (batch, 3)]

    def test_normal_incidence_and_orientation(self, device, dtype):
        T = fresnel_transmittance(torch.ones(1, dtype=dtype, device=device), 1 / 1.5)
        assert_close(T, torch.tensor([0.96], dtype=dtype, device=device))
        n = torch.tensor([[0.0, 0.0, 1.0]], dtype=dtype, device=device)
        assert_close(face_against(n, n), -n)
        assert_close(face_against(n, -n), n)


# ---------------------------------------------------------------------------- transforms
class TestRotations(OpTester):
    batch_dims = (0,)
    differentiable = True

    def op(self, aa):
        R = axis_angle_to_matrix(aa)
        return R, matrix_to_axis_angle(R)

    def inputs(self, batch, device, dtype):
        aa = unit(randn(batch, 3, seed=6)) * torch.linspace(0.2, 2.5, batch, dtype=F64)[:, None]
        return (aa.to(device, dtype),)

    def expected_shapes(self, batch):
        return [(batch, 3, 3), (batch, 3)]

    def test_round_trip_and_known_matrix(self, device, dtype):
        (aa,) = self.inputs(4, device, dtype)
        R, back = self.op(aa)
        assert_close(back, aa, rtol=0.0, atol=1e-5)
        Rz = axis_angle_to_matrix(
            torch.tensor([0.0, 0.0, torch.pi / 2], dtype=dtype, device=device)
        )
        want = torch.tensor(
            [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], dtype=dtype, device=device
        )
        assert_close(Rz, want, rtol=0.0, atol=1e-6)


class TestRigidTransforms(OpTester):
    batch_dims = (0, 0, 0)
    differentiable = True

    def op(self, aa, t, p):
        T = se3_from_rt(axis_angle_to_matrix(aa), t)
        return T, se3_inverse(T), transform_points(T, p), transform_directions(T, p)

    def inputs(self, batch, device, dtype):
        aa, t, p = randn(batch, 3, seed=7), randn(batch, 3, seed=8), randn(batch, 5, 3, seed=9)
        return aa.to(device, dtype), t.to(device, dtype), p.to(device, dtype)

    def expected_shapes(self, batch):
        return [(batch, 4, 4), (batch, 4, 4), (batch, 5, 3), (batch, 5, 3)]

    def test_inverse_undoes_the_transform(self, device, dtype):
        aa, t, p = self.inputs(3, device, dtype)
        T, Ti, q, _ = self.op(aa, t, p)
        assert_close(transform_points(Ti, q), p, rtol=0.0, atol=1e-5)
        assert_close(
            T @ Ti, torch.eye(4, dtype=dtype, device=device).expand(3, 4, 4), rtol=0.0, atol=1e-5
        )


class TestLookAt(OpTester):
    batch_dims = (0, 0, 0)
    differentiable = True

    def op(self, eye, target, up):
        return look_at(eye, target, up)

    def inputs(self, batch, device, dtype):
        eye = randn(batch, 3, seed=10) + torch.tensor([0.0, -3.0, 0.0])
        target = 0.1 * randn(batch, 3, seed=11)
        up = torch.tensor([0.0, 0.0, 1.0], dtype=F64).expand(batch, 3)
        return eye.to(device, dtype), target.to(device, dtype), up.to(device, dtype)

    def expected_shapes(self, batch):
        return [(batch, 4, 4)]

    def test_camera_z_points_at_the_target(self, device, dtype):
        eye, target, up = self.inputs(3, device, dtype)
        T = self.op(eye, target, up)
        assert_close(T[:, :3, 2], unit(target - eye))
        assert_close(T[:, :3, 3], eye)


# ---------------------------------------------------------------------------- triangulation
def _rig(batch_cams=3):
    eyes = torch.tensor([[0.0, -2.0, 0.3], [1.0, -1.8, 0.0], [-1.0, -1.9, -0.2]], dtype=F64)[
        :batch_cams
    ]
    T = look_at(eyes, torch.zeros(batch_cams, 3, dtype=F64))
    return PinholeCamera.from_fov(64, 48, 0.6, T)


class TestTriangulateDLT(OpTester):
    """Batches of problems ``(B, V, 3, 4)`` x ``(B, V, N, 2)``."""

    batch_dims = (0, 0)

    def op(self, P, uv):
        return triangulate_dlt(P, uv)

    def inputs(self, batch, device, dtype):
        cams = _rig()
        X = 0.2 * randn(batch, 6, 3, seed=12)
        uv = torch.stack([cams.project(x[None].expand(3, -1, -1))[0] for x in X])
        P = cams.projection_matrices()[None].expand(batch, -1, -1, -1)
        return P.to(device, dtype), uv.to(device, dtype)

    def expected_shapes(self, batch):
        return [(batch, 6, 3)]

    def test_noiseless_exact(self, device, dtype):
        P, uv = self.inputs(2, device, dtype)
        X = 0.2 * randn(2, 6, 3, seed=12)
        assert_close(
            self.op(P, uv).double().cpu(),
            X,
            rtol=0.0,
            atol=1e-4 if dtype == torch.float32 else 1e-10,
        )


class TestClosestPointBetweenRays(OpTester):
    batch_dims = (0, 0)
    differentiable = True

    def op(self, o, d):
        return closest_point_between_rays(o, d)

    def inputs(self, batch, device, dtype):
        X = 0.2 * randn(batch, 1, 3, seed=13)
        o = randn(batch, 3, 3, seed=14) + torch.tensor([0.0, -2.0, 0.0])
        d = unit(X - o + 0.01 * randn(batch, 3, 3, seed=15))
        return o.to(device, dtype), d.to(device, dtype)

    def expected_shapes(self, batch):
        return [(batch, 3), (batch,)]


class TestRayPlaneIntersection(OpTester):
    batch_dims = (0, 0, None, None)
    differentiable = True

    def op(self, o, d, pp, pn):
        return ray_plane_intersection(o, d, pp, pn)

    def inputs(self, batch, device, dtype):
        o = randn(batch, 3, seed=16) + torch.tensor([0.0, 0.0, -2.0])
        d = unit(torch.tensor([0.0, 0.0, 1.0]) + 0.2 * randn(batch, 3, seed=17))
        pp, pn = torch.tensor([0.0, 0.0, 0.5], dtype=F64), torch.tensor([0.0, 0.1, 1.0], dtype=F64)
        return tuple(x.to(device, dtype) for x in (o, d, pp, pn))

    def expected_shapes(self, batch):
        return [(batch,), (batch, 3), (batch,)]


# ---------------------------------------------------------------------------- normals
class TestSmallestEigenvector(OpTester):
    batch_dims = (0,)

    def op(self, C):
        return smallest_eigenvector(C)

    def canonical(self, out):
        v, lam = out  # the sign of v is arbitrary: fix it by its largest entry
        s = torch.sign(v.gather(-1, v.abs().argmax(-1, keepdim=True)))
        return v * s, lam

    @staticmethod
    def spd(batch):
        """Symmetric matrices of eigenvalues 0.1, 1, 3 and their eigenvectors (columns of Q)."""
        Q, _ = torch.linalg.qr(randn(batch, 3, 3, seed=18))
        lam = torch.tensor([0.1, 1.0, 3.0], dtype=F64)
        return (Q * lam[None, None]) @ Q.transpose(1, 2), Q

    def inputs(self, batch, device, dtype):
        return (self.spd(batch)[0].to(device, dtype),)

    def expected_shapes(self, batch):
        return [(batch, 3), (batch, 3)]

    def test_known_spectrum(self, device, dtype):
        C, Q = self.spd(3)
        C = C.to(device, dtype)
        v, lam = self.op(C)
        assert_follows((v, lam), device, dtype)
        assert_close(
            lam,
            torch.tensor([0.1, 1.0, 3.0], dtype=dtype, device=device).expand(3, 3),
            rtol=1e-5,
            atol=1e-6,
        )
        assert_close(
            (v.double().cpu() * Q[:, :, 0]).sum(-1).abs(),
            torch.ones(3, dtype=F64),
            rtol=0.0,
            atol=1e-5,
        )


def _sphere_points(n=200, seed=19):
    return unit(randn(n, 3, seed=seed)) * 0.05


def test_knn_indices_follow_the_device(device, dtype):
    pts = _sphere_points()[None].to(device, dtype)
    idx = knn_indices(pts, pts, 5, method="brute")
    assert idx.dtype == torch.long and idx.device.type == device.type and idx.shape == (1, 200, 5)
    assert torch.equal(idx[0, :, 0].cpu(), torch.arange(200))  # each point is its own nearest
    if device.type == "cpu":
        assert torch.equal(knn_indices(pts, pts, 5, method="kdtree")[..., 0], idx[..., 0])


def test_pca_normals_points_follow_the_inputs(device, dtype):
    pts = _sphere_points()[None].to(device, dtype)
    n, ok = pca_normals_points(pts, k=12, return_valid=True, method="brute")
    assert_follows((n, ok), device, dtype)
    radial = (n[0].double().cpu() * unit(pts[0].double().cpu())).sum(-1)
    assert float(radial[ok[0].cpu()].min()) > 0.9  # outward, close to radial


def test_pca_normals_points_batch_invariance(dtype):
    pts = torch.stack([_sphere_points(seed=20), _sphere_points(seed=21)]).to(dtype)
    n = pca_normals_points(pts, k=12, method="brute")
    for b in range(2):
        assert_close(pca_normals_points(pts[b : b + 1], k=12, method="brute"), n[b : b + 1])


# ---------------------------------------------------------------------------- cameras
def test_camera_rays_and_depth_points_follow_the_camera(device, dtype):
    cams = _rig(2).to(device=device, dtype=dtype)
    offs = stratified_offsets(2, dtype=dtype, device=device)
    o, d = cams.pixel_rays(offs)
    assert o.shape == (2, 48, 64, 4, 3)
    pts = depth_to_points(torch.full((2, 48, 64), 2.0, dtype=dtype, device=device), cams)
    K = intrinsics_matrix(torch.tensor(50.0, dtype=dtype, device=device), 50.0, 31.5, 23.5)
    assert_follows((offs, o, d, pts, K), device, dtype)
    # the pixel-centre ray through depth 2 lands on the unprojected point
    _, dc = cams.pixel_rays()
    z = (dc[..., 0, :] * cams.T_world_cam[:, None, None, :3, 2]).sum(-1)
    assert_close(o[..., 0, :] + (2.0 / z)[..., None] * dc[..., 0, :], pts, rtol=0.0, atol=1e-5)


def test_camera_batch_invariance(dtype):
    cams = _rig(3).to(dtype=dtype)
    p = (0.2 * randn(3, 7, 3, seed=22)).to(dtype)
    uv, z = cams.project(p)
    for b in range(3):
        uv1, z1 = cams[b].project(p[b : b + 1])
        assert_close((uv1, z1), (uv[b : b + 1], z[b : b + 1]))
