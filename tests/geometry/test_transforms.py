"""SE(3) helpers, axis-angle conversions, look_at."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchrecon.errors import ShapeError
from torchrecon.geometry.transforms import (
    axis_angle_to_matrix,
    is_rigid,
    look_at,
    matrix_to_axis_angle,
    se3_from_rt,
    se3_inverse,
    transform_directions,
    transform_points,
)

SETTINGS = settings(max_examples=60, deadline=None)
coord = st.floats(-3.0, 3.0, allow_nan=False)
rotvec = st.tuples(coord, coord, coord).filter(
    lambda v: 1e-3 < math.sqrt(sum(x * x for x in v)) < 3.0
)
transl = st.tuples(coord, coord, coord)


def _T(rv, t, dtype=torch.float64):
    R = axis_angle_to_matrix(torch.tensor(rv, dtype=dtype))
    return se3_from_rt(R, torch.tensor(t, dtype=dtype))


class TestSe3FromRt:
    def test_layout_and_broadcast(self):
        R = torch.eye(3).expand(4, 3, 3)
        t = torch.arange(3.0)
        T = se3_from_rt(R, t)
        assert T.shape == (4, 4, 4)
        assert torch.equal(T[:, :3, 3], t.expand(4, 3))
        assert torch.equal(T[:, 3], torch.tensor([0, 0, 0, 1.0]).expand(4, 4))

    def test_bad_input(self):
        with pytest.raises(ShapeError, match="R:"):
            se3_from_rt(torch.eye(4), torch.zeros(3))


class TestSe3Inverse:
    @SETTINGS
    @given(rv=rotvec, t=transl)
    def test_round_trips(self, rv, t):
        T = _T(rv, t)
        eye = torch.eye(4, dtype=torch.float64)
        torch.testing.assert_close(T @ se3_inverse(T), eye, atol=1e-12, rtol=0)
        torch.testing.assert_close(se3_inverse(se3_inverse(T)), T, atol=1e-12, rtol=0)
        torch.testing.assert_close(se3_inverse(T), torch.linalg.inv(T), atol=1e-12, rtol=0)

    @SETTINGS
    @given(rv1=rotvec, t1=transl, rv2=rotvec, t2=transl)
    def test_compose(self, rv1, t1, rv2, t2):
        A, B = _T(rv1, t1), _T(rv2, t2)
        torch.testing.assert_close(
            se3_inverse(A @ B), se3_inverse(B) @ se3_inverse(A), atol=1e-12, rtol=0
        )
        p = torch.tensor([[0.3, -1.0, 2.0]], dtype=torch.float64)
        torch.testing.assert_close(
            transform_points(A @ B, p), transform_points(A, transform_points(B, p))
        )

    def test_dtype_device(self, device, dtype):
        T = _T((0.1, 0.2, 0.3), (1, 2, 3)).to(device, dtype)
        Ti = se3_inverse(T)
        assert Ti.dtype == dtype and Ti.device.type == device.type
        assert bool(is_rigid(Ti))


class TestTransformPoints:
    def test_matches_homogeneous_product(self):
        T = _T((0.3, -0.2, 0.5), (1.0, -2.0, 0.5))
        g = torch.Generator().manual_seed(0)
        p = torch.randn(10, 3, generator=g, dtype=torch.float64)
        ph = torch.cat([p, torch.ones(10, 1, dtype=torch.float64)], -1)
        torch.testing.assert_close(transform_points(T, p), (ph @ T.T)[:, :3])

    def test_batched(self):
        T = torch.stack([_T((0.1, 0, 0), (1, 0, 0)), _T((0, 0.2, 0), (0, 1, 0))])
        p = torch.randn(2, 5, 3, dtype=torch.float64)
        out = transform_points(T, p)
        for b in range(2):
            torch.testing.assert_close(out[b], transform_points(T[b], p[b]))

    def test_gradcheck(self):
        T = _T((0.3, -0.2, 0.5), (1.0, -2.0, 0.5)).requires_grad_()
        p = torch.randn(4, 3, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(transform_points, (T, p))

    def test_bad_input(self):
        with pytest.raises(ShapeError, match="T:"):
            transform_points(torch.eye(3), torch.zeros(2, 3))


class TestTransformDirections:
    def test_ignores_translation(self):
        T = _T((0.3, -0.2, 0.5), (10.0, -20.0, 5.0))
        d = torch.randn(6, 3, dtype=torch.float64)
        torch.testing.assert_close(transform_directions(T, d), d @ T[:3, :3].T)
        torch.testing.assert_close(transform_directions(T, d).norm(dim=-1), d.norm(dim=-1))


class TestAxisAngle:
    def test_known_rotation(self):
        R = axis_angle_to_matrix(torch.tensor([0.0, 0.0, math.pi / 2], dtype=torch.float64))
        torch.testing.assert_close(
            R @ torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64),
            torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64),
        )

    @SETTINGS
    @given(rv=rotvec)
    def test_round_trip(self, rv):
        v = torch.tensor(rv, dtype=torch.float64)
        if float(v.norm()) > math.pi - 1e-3:
            return  # axis-angle is not unique at pi
        torch.testing.assert_close(
            matrix_to_axis_angle(axis_angle_to_matrix(v)), v, atol=1e-7, rtol=0
        )
        assert bool(
            is_rigid(se3_from_rt(axis_angle_to_matrix(v), torch.zeros(3, dtype=torch.float64)))
        )

    def test_batch_shape(self):
        v = torch.randn(2, 3, 3)
        assert axis_angle_to_matrix(v).shape == (2, 3, 3, 3)
        assert matrix_to_axis_angle(axis_angle_to_matrix(v)).shape == (2, 3, 3)

    def test_bad_input(self):
        with pytest.raises(ShapeError, match="axis_angle"):
            axis_angle_to_matrix(torch.zeros(4))


class TestLookAt:
    def test_axes(self):
        eye = torch.tensor([[2.0, -3.0, 1.0]], dtype=torch.float64)
        target = torch.tensor([[0.0, 0.5, 0.2]], dtype=torch.float64)
        up = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
        T = look_at(eye, target, up)[0]
        x, y, z = T[:3, 0], T[:3, 1], T[:3, 2]
        torch.testing.assert_close(z, (target[0] - eye[0]) / (target[0] - eye[0]).norm())
        assert float(x @ up) == pytest.approx(0.0, abs=1e-12)  # x is horizontal
        assert float(y @ up) < 0  # image y points down
        torch.testing.assert_close(torch.linalg.cross(x, y), z)  # right-handed
        torch.testing.assert_close(T[:3, 3], eye[0])
        assert bool(is_rigid(T))

    def test_level_camera(self):
        # looking along +y with z up: camera x = world +x, camera y = world -z
        T = look_at(torch.zeros(3), torch.tensor([0.0, 1.0, 0.0]))
        torch.testing.assert_close(T[:3, :3], torch.tensor([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]))

    def test_parallel_up_raises(self):
        with pytest.raises(ShapeError, match="up"):
            look_at(torch.zeros(3), torch.tensor([0.0, 0.0, 2.0]))
        with pytest.raises(ShapeError, match="target different from eye"):
            look_at(torch.ones(2, 3), torch.ones(2, 3))


class TestIsRigid:
    def test_detects_non_rigid(self):
        T = _T((0.1, 0.2, 0.3), (1, 2, 3))
        assert bool(is_rigid(T))
        S = T.clone()
        S[:3, :3] *= 1.1
        M = T.clone()
        M[:3, 0] *= -1  # reflection, det -1
        L = T.clone()
        L[3, 0] = 0.5
        assert not bool(is_rigid(S)) and not bool(is_rigid(M)) and not bool(is_rigid(L))
