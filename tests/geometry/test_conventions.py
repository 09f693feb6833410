"""One test per checkable statement of docs/conventions.md (the names match the brackets there)."""

from __future__ import annotations

import math

import pytest
import torch

from torchrecon.errors import ShapeError
from torchrecon.geometry import (
    PinholeCamera,
    axis_angle_to_matrix,
    closest_point_between_rays,
    depth_to_points,
    face_against,
    fresnel_transmittance,
    intrinsics_from_pixel_corner,
    intrinsics_matrix,
    intrinsics_to_pixel_corner,
    look_at,
    pca_normals_grid,
    pca_normals_points,
    reflect,
    refract,
    se3_from_rt,
    se3_inverse,
    snell_normal,
    transform_points,
    triangulate_dlt,
)

F64 = torch.float64


def _cam(dtype=F64):
    R = axis_angle_to_matrix(torch.tensor([0.2, -0.3, 0.1], dtype=dtype))
    T = se3_from_rt(R, torch.tensor([0.5, 1.0, -0.2], dtype=dtype))
    return PinholeCamera(intrinsics_matrix(200.0, 210.0, 31.5, 23.5, dtype=dtype), T, 64, 48)


def _cam_frame_point(cam, p_cam):
    return transform_points(cam.T_world_cam, p_cam)


def test_shape_errors_name_the_argument():
    cam = _cam()
    with pytest.raises(ShapeError, match=r"^p_world: expected shape \(B N 3\), found \(2, 5, 2\)"):
        cam.project(torch.zeros(2, 5, 2, dtype=F64))
    with pytest.raises(ShapeError, match=r"^points: expected shape \(B H W 3\)"):
        pca_normals_grid(torch.zeros(4, 4, 3), torch.ones(4, 4, dtype=torch.bool))
    with pytest.raises(ShapeError, match=r"^uv: "):
        triangulate_dlt(torch.zeros(1, 2, 3, 4), torch.zeros(1, 2, 5, 3))


def test_single_camera_broadcasts():
    cam = _cam()
    p = torch.randn(3, 4, 3, dtype=F64) + torch.tensor([0.5, 1.0, 2.0], dtype=F64)
    uv, _ = cam.project(p)
    assert uv.shape == (3, 4, 2)
    two = PinholeCamera(cam.K.expand(2, 3, 3), cam.T_world_cam.expand(2, 4, 4), 64, 48)
    with pytest.raises(ShapeError, match="batch size 1 or 2"):
        two.project(p)


def test_camera_axes():
    cam = _cam()
    cx, cy = 31.5, 23.5
    uv, z = cam.project(
        _cam_frame_point(
            cam, torch.tensor([[[0.1, 0, 1.0], [0, 0.1, 1.0], [0, 0, 1.0]]], dtype=F64)
        )
    )
    assert float(uv[0, 0, 0]) > cx and float(uv[0, 0, 1]) == pytest.approx(cy)  # +x is right
    assert float(uv[0, 1, 1]) > cy and float(uv[0, 1, 0]) == pytest.approx(cx)  # +y is down
    assert float(z[0, 2]) == pytest.approx(1.0)  # +z is forward


def test_pixel_centres_are_integers():
    cam = PinholeCamera.from_fov(4, 2, 1.0, torch.eye(4, dtype=F64))
    g = cam.pixel_grid()
    assert torch.equal(g[..., 0], torch.tensor([[0.0, 1, 2, 3], [0, 1, 2, 3]], dtype=F64))
    assert torch.equal(g[..., 1], torch.tensor([[0.0, 0, 0, 0], [1, 1, 1, 1]], dtype=F64))
    # the image spans [-0.5, W - 0.5]: the principal point of from_fov is the centre (W - 1) / 2
    assert float(cam.K[0, 0, 2]) == 1.5 and float(cam.K[0, 1, 2]) == 0.5
    # the borders of the image are at -fov/2 and +fov/2
    d = cam.pixels_to_camera_directions(torch.tensor([[[-0.5, 0.5], [3.5, 0.5]]], dtype=F64))
    torch.testing.assert_close(
        torch.atan(d[0, :, 0]), torch.tensor([-0.5, 0.5], dtype=F64), atol=1e-12, rtol=0
    )


def test_principal_point_is_optical_axis():
    cam = _cam()
    _, d = cam.rays(torch.tensor([[[31.5, 23.5]]], dtype=F64))
    torch.testing.assert_close(d[0, 0], cam.T_world_cam[0, :3, 2])


def test_depth_is_camera_z():
    cam = _cam()
    uv = torch.tensor([[[2.0, 40.0]]], dtype=F64)  # far off-axis
    p = cam.unproject(uv, torch.tensor([[3.0]], dtype=F64))
    p_cam = transform_points(cam.T_cam_world, p)
    assert float(p_cam[0, 0, 2]) == pytest.approx(3.0)
    assert float(p_cam.norm()) > 3.0  # not the ray length
    # depth_to_points follows the same rule
    pts = depth_to_points(torch.full((1, 48, 64), 3.0, dtype=F64), cam, frame="camera")
    assert (pts[..., 2] == 3.0).all()


def test_behind_camera():
    cam = _cam()
    p = _cam_frame_point(cam, torch.tensor([[[0.1, 0.2, -2.0]]], dtype=F64))
    uv, z = cam.project(p)
    assert float(z) == pytest.approx(-2.0) and torch.isfinite(uv).all()


def test_camera_rays_point_into_the_scene():
    cam = _cam()
    o, d = cam.pixel_rays()
    torch.testing.assert_close(o[0, 0, 0, 0], cam.centers[0])
    z_axis = cam.T_world_cam[0, :3, 2]
    assert ((d @ z_axis) > 0).all()
    torch.testing.assert_close(d.norm(dim=-1), torch.ones(d.shape[:-1], dtype=F64))


def test_frame_naming():
    T_world_cam = _cam().T_world_cam[0]
    T_cam_obj = se3_from_rt(
        axis_angle_to_matrix(torch.tensor([0.0, 0.5, 0.0], dtype=F64)),
        torch.tensor([0.0, 0.0, 2.0], dtype=F64),
    )
    p_obj = torch.tensor([[0.1, 0.2, 0.3]], dtype=F64)
    p_cam = transform_points(T_cam_obj, p_obj)
    p_world = transform_points(T_world_cam, p_cam)
    torch.testing.assert_close(transform_points(T_world_cam @ T_cam_obj, p_obj), p_world)
    torch.testing.assert_close(transform_points(se3_inverse(T_world_cam), p_world), p_cam)


def test_pose_columns_are_camera_axes():
    cam = _cam()
    T = cam.T_world_cam[0]
    torch.testing.assert_close(cam.centers[0], T[:3, 3])
    for axis in range(3):
        e = torch.zeros(1, 1, 3, dtype=F64)
        e[..., axis] = 1.0
        d_world = transform_points(T, e)[0, 0] - T[:3, 3]
        torch.testing.assert_close(d_world, T[:3, axis])
    P = cam.projection_matrices()[0]
    torch.testing.assert_close(P, cam.K[0] @ se3_inverse(T)[:3])


def test_look_at_convention():
    eye = torch.tensor([1.0, -2.0, 0.5], dtype=F64)
    target = torch.tensor([0.0, 0.0, 0.2], dtype=F64)
    T = look_at(eye, target)
    cam = PinholeCamera.from_fov(64, 48, 1.0, T)
    uv, z = cam.project(target[None, None])
    torch.testing.assert_close(uv[0, 0], torch.tensor([31.5, 23.5], dtype=F64))  # centred
    # a point above the target (world +z is up by default) appears higher in the image
    uv_up, _ = cam.project((target + torch.tensor([0, 0, 0.1], dtype=F64))[None, None])
    assert float(uv_up[0, 0, 1]) < 23.5
    x, y, zz = T[:3, 0], T[:3, 1], T[:3, 2]
    torch.testing.assert_close(torch.linalg.cross(x, y), zz)


def test_opengl_converter():
    T_gl = _cam().T_world_cam[0]
    cam = PinholeCamera.from_opengl(_cam().K[0], T_gl, 64, 48)
    # OpenGL camera looks down its -z, with +y up
    torch.testing.assert_close(cam.T_world_cam[0, :3, 2], -T_gl[:3, 2])
    torch.testing.assert_close(cam.T_world_cam[0, :3, 1], -T_gl[:3, 1])
    torch.testing.assert_close(cam.T_world_cam[0, :3, 0], T_gl[:3, 0])
    torch.testing.assert_close(cam.to_opengl_pose()[0], T_gl)


def test_pixel_corner_converter():
    K = intrinsics_matrix(200.0, 210.0, 31.5, 23.5, dtype=F64)
    Kc = intrinsics_to_pixel_corner(K)
    torch.testing.assert_close(Kc[:2, 2], torch.tensor([32.0, 24.0], dtype=F64))
    torch.testing.assert_close(Kc[:2, :2], K[:2, :2])
    torch.testing.assert_close(intrinsics_from_pixel_corner(Kc), K)


def test_kornia_converter():
    cam = _cam()
    kc = cam.to_kornia()
    torch.testing.assert_close(kc.extrinsics, cam.T_cam_world)
    p = _cam_frame_point(cam, torch.tensor([[[0.1, -0.1, 2.0]]], dtype=F64))
    torch.testing.assert_close(kc.project(p), cam.project(p)[0])


def test_eta_convention():
    theta = math.radians(30)
    d = torch.tensor([math.sin(theta), 0.0, -math.cos(theta)], dtype=F64)
    n = torch.tensor([0.0, 0.0, 1.0], dtype=F64)
    t_in, _ = refract(d, n, 1 / 1.5)  # air -> glass: toward the normal
    t_out, _ = refract(d, n, 1.5)  # glass -> air: away from the normal
    assert float(t_in[0]) < math.sin(theta) < float(t_out[0])
    assert float(t_in[2]) < 0 and float(t_out[2]) < 0  # both continue along the light's way
    crit = math.asin(1 / 1.5)
    for ang, expect in ((crit - 1e-3, False), (crit + 1e-3, True)):
        dd = torch.tensor([math.sin(ang), 0.0, -math.cos(ang)], dtype=F64)
        assert bool(refract(dd, n, 1.5)[1]) is expect
        assert (
            float(fresnel_transmittance(torch.tensor(math.cos(ang), dtype=F64), 1.5)) == 0
        ) is expect


def test_normals_either_orientation():
    g = torch.Generator().manual_seed(0)
    d = torch.nn.functional.normalize(torch.randn(20, 3, generator=g, dtype=F64), dim=-1)
    n = torch.nn.functional.normalize(torch.randn(20, 3, generator=g, dtype=F64), dim=-1)
    torch.testing.assert_close(refract(d, n, 0.7)[0], refract(d, -n, 0.7)[0])
    torch.testing.assert_close(reflect(d, n), reflect(d, -n))
    t, tir = refract(d, n, 0.7)
    m = snell_normal(d, t, 0.7)
    assert ((m * d).sum(-1) < 0).all()
    torch.testing.assert_close(m, face_against(n, d), atol=1e-7, rtol=0)


def test_snell_normal_pitfall():
    """At an exit point: the light leaves glass along -r (r = the camera pixel ray)."""
    n_out = torch.nn.functional.normalize(torch.tensor([0.3, -0.2, -1.0], dtype=F64), dim=0)
    r = torch.nn.functional.normalize(torch.tensor([0.1, 0.05, 1.0], dtype=F64), dim=0)
    # trace the camera ray backwards into the glass
    back, tir = refract(r, n_out, 1 / 1.5)
    assert not bool(tir)
    d_inside = -back  # the light's direction inside the glass
    # the light's Snell normal: from d_inside to -r, eta = n_glass / n_air
    m = snell_normal(d_inside, -r, 1.5)
    torch.testing.assert_close(m, -n_out, atol=1e-12, rtol=0)  # faces the inside
    m_back = snell_normal(r, -d_inside, 1 / 1.5)
    torch.testing.assert_close(m_back, n_out, atol=1e-12, rtol=0)
    wrong = snell_normal(d_inside, r, 1.5)
    err = math.degrees(math.acos(min(1.0, abs(float(wrong @ n_out)))))
    assert err > 15.0  # 18.7 degrees here; more at steeper incidence


def test_grid_normal_orientation():
    v, u = torch.meshgrid(torch.arange(4.0, dtype=F64), torch.arange(4.0, dtype=F64), indexing="ij")
    pts = torch.stack([0.01 * u, 0.01 * v, 1.0 + 0.2 * 0.01 * u], -1)[None]
    valid = torch.ones(1, 4, 4, dtype=torch.bool)
    n, _ = pca_normals_grid(pts, valid)
    assert (n[..., 2] < 0).all()  # toward -z by default
    vp = torch.tensor([[0.0, 0.0, 5.0]], dtype=F64)
    n_vp, _ = pca_normals_grid(pts, valid, viewpoint=vp)
    assert ((n_vp * (vp[:, None, None] - pts)).sum(-1) >= 0).all()
    valid[0, 0, 0] = False
    valid[0, 0, 1] = False
    valid[0, 1, 0] = False
    n2, ok = pca_normals_grid(pts, valid)
    assert not bool(ok[0, 0, 0]) and torch.equal(n2[0, 0, 0], torch.zeros(3, dtype=F64))


def test_point_normal_orientation():
    g = torch.Generator().manual_seed(1)
    p = torch.nn.functional.normalize(torch.randn(1, 400, 3, generator=g, dtype=F64), dim=-1)
    p = p + torch.tensor([3.0, 0.0, 0.0], dtype=F64)
    n = pca_normals_points(p, k=10)
    assert ((n * (p - p.mean(1, keepdim=True))).sum(-1) >= 0).all()
    n_vp = pca_normals_points(p, k=10, viewpoint=torch.tensor([3.0, 0.0, 0.0], dtype=F64))
    assert ((n_vp * (torch.tensor([3.0, 0.0, 0.0], dtype=F64) - p)).sum(-1) >= 0).all()


def test_dtype_device_follow_inputs(device, dtype):
    cam = _cam().to(device=device, dtype=dtype)
    p = torch.tensor([[[0.5, 1.0, 2.0]]], device=device, dtype=dtype)
    outs = [
        *cam.project(p),
        depth_to_points(torch.ones(1, 48, 64, device=device, dtype=dtype), cam),
        refract(p, p, 0.8)[0],
        fresnel_transmittance(p[..., 0].clamp(0, 1), 0.8),
        closest_point_between_rays(
            p.expand(1, 2, 3), torch.eye(3, device=device, dtype=dtype)[None, :2]
        )[0],
    ]
    for o in outs:
        assert o.dtype == dtype and o.device.type == device.type


def test_geometry_is_deterministic():
    g = torch.Generator().manual_seed(2)
    p = torch.randn(1, 300, 3, generator=g, dtype=F64)
    torch.testing.assert_close(
        pca_normals_points(p, k=8), pca_normals_points(p, k=8), atol=0, rtol=0
    )
