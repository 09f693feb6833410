"""PinholeCamera and the intrinsics converters."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchrecon.errors import ShapeError
from torchrecon.geometry.cameras import (
    PinholeCamera,
    intrinsics_from_pixel_corner,
    intrinsics_matrix,
    intrinsics_params,
    intrinsics_to_pixel_corner,
    stratified_offsets,
)
from torchrecon.geometry.transforms import axis_angle_to_matrix, se3_from_rt

SETTINGS = settings(max_examples=60, deadline=None)


def _K(fx=100.0, fy=110.0, cx=32.0, cy=24.0, dtype=torch.float64):
    return intrinsics_matrix(fx, fy, cx, cy, dtype=dtype)


def _pose(rv=(0.1, -0.2, 0.3), t=(0.5, -0.1, 0.2), dtype=torch.float64):
    return se3_from_rt(
        axis_angle_to_matrix(torch.tensor(rv, dtype=dtype)), torch.tensor(t, dtype=dtype)
    )


def _cams(dtype=torch.float64):
    T = torch.stack([_pose(), _pose((0.0, 0.4, 0.0), (-0.3, 0.0, 0.1))]).to(dtype)
    K = torch.stack([_K(), _K(90.0, 90.0, 30.5, 20.0)]).to(dtype)
    return PinholeCamera(K, T, 64, 48)


class TestConstruction:
    def test_unbatched_inputs_get_a_batch(self):
        cam = PinholeCamera(_K(), torch.eye(4, dtype=torch.float64), 64, 48)
        assert cam.K.shape == (1, 3, 3) and cam.T_world_cam.shape == (1, 4, 4) and len(cam) == 1

    def test_bad_input(self):
        with pytest.raises(ShapeError, match="PinholeCamera.K"):
            PinholeCamera(torch.zeros(3, 4), torch.eye(4), 4, 4)
        with pytest.raises(ShapeError, match="T_world_cam"):
            PinholeCamera(torch.eye(3).expand(2, 3, 3), torch.eye(4).expand(3, 4, 4), 4, 4)
        with pytest.raises(ShapeError, match="dtype"):
            PinholeCamera(torch.eye(3), torch.eye(4, dtype=torch.float64), 4, 4)
        with pytest.raises(ShapeError, match="image size"):
            PinholeCamera(torch.eye(3), torch.eye(4), 0, 4)
        with pytest.raises(ShapeError, match="fov_x"):
            PinholeCamera.from_fov(4, 4, 4.0, torch.eye(4))

    def test_indexing(self):
        cams = _cams()
        assert len(cams[1]) == 1 and torch.equal(cams[-1].K, cams.K[1:])
        assert torch.equal(cams[0:2].T_world_cam, cams.T_world_cam)


class TestProject:
    def test_known_pixel(self):
        cam = PinholeCamera(_K(), torch.eye(4, dtype=torch.float64), 64, 48)
        uv, z = cam.project(torch.tensor([[[0.1, -0.2, 2.0]]], dtype=torch.float64))
        torch.testing.assert_close(uv, torch.tensor([[[37.0, 13.0]]], dtype=torch.float64))
        torch.testing.assert_close(z, torch.tensor([[2.0]], dtype=torch.float64))

    def test_known_pixel_moved_camera(self):
        # camera at (1, 2, 3) with identity rotation: the world point (1, 2, 5) is on the axis
        T = se3_from_rt(torch.eye(3, dtype=torch.float64), torch.tensor([1.0, 2.0, 3.0]).double())
        cam = PinholeCamera(_K(), T, 64, 48)
        uv, z = cam.project(torch.tensor([[[1.0, 2.0, 5.0]]], dtype=torch.float64))
        torch.testing.assert_close(uv, torch.tensor([[[32.0, 24.0]]], dtype=torch.float64))
        assert float(z) == 2.0

    def test_skew(self):
        K = _K()
        K[0, 1] = 5.0
        cam = PinholeCamera(K, torch.eye(4, dtype=torch.float64), 64, 48)
        uv, _ = cam.project(torch.tensor([[[0.1, -0.2, 2.0]]], dtype=torch.float64))
        assert float(uv[0, 0, 0]) == pytest.approx(37.0 + 5.0 * (-0.1))
        p = cam.unproject(uv, torch.tensor([[2.0]], dtype=torch.float64))
        torch.testing.assert_close(p, torch.tensor([[[0.1, -0.2, 2.0]]], dtype=torch.float64))

    def test_behind_camera_has_negative_depth(self):
        cam = PinholeCamera(_K(), torch.eye(4, dtype=torch.float64), 64, 48)
        uv, z = cam.project(
            torch.tensor([[[0.1, 0.1, -1.0], [0.0, 0.0, 0.0]]], dtype=torch.float64)
        )
        assert float(z[0, 0]) < 0 and float(z[0, 1]) == 0
        assert torch.isfinite(uv).all()

    def test_matches_projection_matrix(self):
        cams = _cams()
        p = torch.randn(2, 7, 3, dtype=torch.float64) * 0.2 + torch.tensor([0.0, 0.0, 2.0]).double()
        ph = torch.cat([p, torch.ones(2, 7, 1, dtype=torch.float64)], -1)
        x = ph @ cams.projection_matrices().transpose(-1, -2)
        uv, _ = cams.project(p)
        torch.testing.assert_close(uv, x[..., :2] / x[..., 2:])

    def test_batch_invariance(self):
        cams = _cams()
        p = torch.randn(2, 5, 3, dtype=torch.float64) + torch.tensor([0.0, 0.0, 3.0]).double()
        uv, z = cams.project(p)
        for b in range(2):
            uvb, zb = cams[b].project(p[b : b + 1])
            torch.testing.assert_close(uv[b : b + 1], uvb)
            torch.testing.assert_close(z[b : b + 1], zb)
        # one point set broadcast to both cameras
        uv1, _ = cams.project(p[:1])
        torch.testing.assert_close(uv1[1], cams[1].project(p[:1])[0][0])

    def test_dtype_device(self, device, dtype):
        cams = _cams().to(device=device, dtype=dtype)
        p = torch.tensor([[[0.0, 0.0, 2.0]]], device=device, dtype=dtype)
        uv, z = cams.project(p)
        assert uv.shape == (2, 1, 2) and uv.dtype == dtype and uv.device.type == device.type
        ref, _ = _cams().project(p.double().cpu())
        torch.testing.assert_close(uv.double().cpu(), ref, atol=1e-4, rtol=1e-5)

    def test_gradcheck(self):
        cams = _cams()
        K = cams.K.clone().requires_grad_()
        T = cams.T_world_cam.clone().requires_grad_()
        p = torch.randn(2, 4, 3, dtype=torch.float64) * 0.3 + torch.tensor([0, 0, 2.0]).double()
        p.requires_grad_()

        def f(K, T, p):
            return PinholeCamera(K, T, 64, 48).project(p)

        assert torch.autograd.gradcheck(f, (K, T, p))

    def test_bad_input(self):
        cams = _cams()
        with pytest.raises(ShapeError, match="p_world"):
            cams.project(torch.zeros(2, 5, 2))
        with pytest.raises(ShapeError, match="p_world.*batch size"):
            cams.project(torch.zeros(3, 5, 3))


class TestUnproject:
    @SETTINGS
    @given(
        u=st.floats(-10.0, 70.0),
        v=st.floats(-10.0, 60.0),
        d=st.floats(0.05, 50.0),
    )
    def test_round_trip(self, u, v, d):
        cams = _cams()
        uv = torch.tensor([[[u, v]]], dtype=torch.float64).expand(2, 1, 2)
        depth = torch.full((2, 1), d, dtype=torch.float64)
        p = cams.unproject(uv, depth)
        uv2, z = cams.project(p)
        torch.testing.assert_close(uv2, uv, atol=1e-9, rtol=1e-9)
        torch.testing.assert_close(z, depth, atol=1e-9, rtol=1e-9)

    def test_bad_input(self):
        cams = _cams()
        with pytest.raises(ShapeError, match="uv"):
            cams.unproject(torch.zeros(2, 5, 2, dtype=torch.float64), torch.ones(2, 4).double())
        with pytest.raises(ShapeError, match="depth"):
            cams.unproject(torch.zeros(2, 5, 2, dtype=torch.float64), torch.ones(2, 5, 1).double())


class TestRays:
    def test_unit_directions_through_pixels(self):
        cams = _cams()
        uv = torch.tensor([[[3.0, 4.0], [60.0, 40.0]]], dtype=torch.float64).expand(2, 2, 2)
        o, d = cams.rays(uv)
        torch.testing.assert_close(d.norm(dim=-1), torch.ones(2, 2, dtype=torch.float64))
        torch.testing.assert_close(o, cams.centers[:, None].expand(2, 2, 3))
        uv2, z = cams.project(o + 2.5 * d)
        torch.testing.assert_close(uv2, uv)
        assert (z > 0).all()

    def test_pixel_rays_shape_and_centre(self):
        cam = PinholeCamera.from_fov(5, 3, 1.0, torch.eye(4, dtype=torch.float64))
        o, d = cam.pixel_rays()
        assert o.shape == d.shape == (1, 3, 5, 1, 3)
        # the principal point is the image centre ((W-1)/2, (H-1)/2) = pixel (2, 1)
        torch.testing.assert_close(
            d[0, 1, 2, 0], torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
        )
        off = stratified_offsets(2, dtype=torch.float64)
        _, d4 = cam.pixel_rays(off)
        assert d4.shape == (1, 3, 5, 4, 3)
        torch.testing.assert_close(
            cam.project(d4[0, 1, 2][None] * 2.0)[0][0], torch.tensor([[2.0, 1.0]]).double() + off
        )


class TestPixelGrid:
    def test_integer_centres(self):
        cam = PinholeCamera.from_fov(4, 3, 1.0, torch.eye(4))
        g = cam.pixel_grid()
        assert g.shape == (3, 4, 2)
        assert torch.equal(g[2, 3], torch.tensor([3.0, 2.0]))  # (u, v) = (column, row)


class TestStratifiedOffsets:
    @pytest.mark.parametrize("n", [1, 2, 3, 4])
    def test_mean_zero_inside_pixel(self, n):
        off = stratified_offsets(n, dtype=torch.float64)
        assert off.shape == (n * n, 2)
        torch.testing.assert_close(off.mean(0), torch.zeros(2, dtype=torch.float64))
        assert (off.abs() < 0.5).all()

    def test_bad_input(self):
        with pytest.raises(ShapeError, match="n_per_side"):
            stratified_offsets(0)


class TestFromFov:
    def test_edge_of_image_at_half_fov(self):
        fov = math.radians(70)
        cam = PinholeCamera.from_fov(640, 480, fov, torch.eye(4, dtype=torch.float64))
        # the left edge of the image is u = -0.5 (the outer border of pixel 0)
        d = cam.pixels_to_camera_directions(torch.tensor([[[-0.5, 239.5]]], dtype=torch.float64))
        assert math.atan2(-float(d[0, 0, 0]), 1.0) == pytest.approx(fov / 2, abs=1e-12)


class TestOpenGL:
    def test_round_trip_and_axes(self):
        T_gl = _pose()
        cam = PinholeCamera.from_opengl(_K(), T_gl, 64, 48)
        torch.testing.assert_close(cam.to_opengl_pose()[0], T_gl)
        # a point in front of an OpenGL camera (its -z) has positive OpenCV depth, and a point
        # above it (its +y) is in the upper half of the image (v < cy)
        p_front = (T_gl @ torch.tensor([0.0, 0.1, -2.0, 1.0], dtype=torch.float64))[:3]
        uv, z = cam.project(p_front[None, None])
        assert float(z) == pytest.approx(2.0) and float(uv[0, 0, 1]) < 24.0


class TestIntrinsicsConverters:
    def test_matrix_params_round_trip(self):
        fx = torch.tensor([100.0, 200.0])
        K = intrinsics_matrix(fx, 110.0, 32.0, 24.0)
        assert K.shape == (2, 3, 3) and K.dtype == torch.float32
        torch.testing.assert_close(
            intrinsics_params(K), torch.tensor([[100.0, 110, 32, 24], [200.0, 110, 32, 24]])
        )

    def test_pixel_corner_shift(self):
        K = _K()
        Kc = intrinsics_to_pixel_corner(K)
        assert float(Kc[0, 2]) == 32.5 and float(Kc[1, 2]) == 24.5
        torch.testing.assert_close(intrinsics_from_pixel_corner(Kc), K)

    def test_pixel_corner_projection_agrees(self):
        # in the corner convention, the pixel-centre coordinates are ours + 0.5
        Kc = intrinsics_to_pixel_corner(_K())
        cam = PinholeCamera.from_params(
            *intrinsics_params(Kc).tolist(),
            torch.eye(4, dtype=torch.float64),
            64,
            48,
            pixel_corner=True,
        )
        p = torch.tensor([[[0.1, 0.2, 1.5]]], dtype=torch.float64)
        uv, _ = cam.project(p)
        x = Kc @ p[0, 0]
        torch.testing.assert_close(uv[0, 0] + 0.5, x[:2] / x[2])

    def test_bad_input(self):
        with pytest.raises(ShapeError, match="broadcastable"):
            intrinsics_matrix(torch.ones(2), torch.ones(3), 0.0, 0.0)
        with pytest.raises(ShapeError, match="K"):
            intrinsics_params(torch.eye(4))


class TestKornia:
    def test_round_trip_and_same_projection(self):
        cams = _cams()
        kc = cams.to_kornia()
        p = torch.randn(2, 6, 3, dtype=torch.float64) * 0.3 + torch.tensor([0, 0, 2.0]).double()
        torch.testing.assert_close(kc.project(p), cams.project(p)[0])
        back = PinholeCamera.from_kornia(kc)
        torch.testing.assert_close(back.K, cams.K)
        torch.testing.assert_close(back.T_world_cam, cams.T_world_cam)
        assert (back.width, back.height) == (64, 48)
