"""TurntableAxis: the one turntable model and its sign convention."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchrecon.errors import FormatError, ShapeError
from torchrecon.geometry.transforms import is_rigid, rotation_about_axis, transform_points
from torchrecon.geometry.turntable import TurntableAxis

F64 = torch.float64
DEVICES = [
    "cpu",
    pytest.param("cuda", marks=pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA")),
]
SETTINGS = settings(max_examples=60, deadline=None)
coord = st.floats(-2.0, 2.0, allow_nan=False)
vec = st.tuples(coord, coord, coord)
direction = vec.filter(lambda v: math.sqrt(sum(x * x for x in v)) > 1e-2)
angle = st.floats(-7.0, 7.0, allow_nan=False)


class TestSignConvention:
    def test_positive_angle_is_counter_clockwise_seen_from_the_tip(self):
        # dir = +z, seen from above: +x turns toward +y by a quarter turn
        ax = TurntableAxis([0.0, 0.0, 0.0], [0.0, 0.0, 1.0])
        p = transform_points(
            ax.T_world_obj(math.pi / 2), torch.tensor([[1.0, 0.0, 0.0]], dtype=F64)
        )
        torch.testing.assert_close(
            p, torch.tensor([[0.0, 1.0, 0.0]], dtype=F64), atol=1e-12, rtol=0
        )
        # flipping the axis flips the sense
        flipped = TurntableAxis([0.0, 0.0, 0.0], [0.0, 0.0, -1.0])
        q = transform_points(
            flipped.T_world_obj(math.pi / 2), torch.tensor([[1.0, 0.0, 0.0]], dtype=F64)
        )
        torch.testing.assert_close(
            q, torch.tensor([[0.0, -1.0, 0.0]], dtype=F64), atol=1e-12, rtol=0
        )

    def test_closed_form_off_origin(self):
        c, s = math.cos(0.3), math.sin(0.3)
        ax = TurntableAxis([1.0, 2.0, 0.5], [0.0, 0.0, 2.0])  # dir is normalised
        R = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=F64)
        p0 = torch.tensor([1.0, 2.0, 0.5], dtype=F64)
        T = ax.T_world_obj(0.3)
        torch.testing.assert_close(T[:3, :3], R, atol=1e-12, rtol=0)
        torch.testing.assert_close(T[:3, 3], p0 - R @ p0, atol=1e-12, rtol=0)
        torch.testing.assert_close(ax.dir, torch.tensor([0.0, 0.0, 1.0], dtype=F64))

    def test_half_turn_about_x(self):
        ax = TurntableAxis([0.0, 0.0, 0.0], [1.0, 0.0, 0.0])
        T = ax.T_world_obj(math.pi)
        torch.testing.assert_close(
            T[:3, :3], torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=F64)), atol=1e-12, rtol=0
        )

    def test_same_as_rotation_about_axis_bit_for_bit(self):
        g = torch.Generator().manual_seed(0)
        for dtype in (torch.float32, F64):
            for _ in range(20):
                ax = TurntableAxis(
                    torch.randn(3, generator=g, dtype=F64), torch.randn(3, generator=g, dtype=F64)
                )
                a = float(3 * torch.randn(1, generator=g))
                p = ax.point.to(dtype)
                ref = rotation_about_axis(p, ax.dir.to(p), a)
                assert torch.equal(ax.to(dtype=dtype).T_world_obj(a), ref)
                assert torch.equal(
                    ax.to(dtype=dtype).T_obj_world(a), rotation_about_axis(p, ax.dir.to(p), -a)
                )


class TestBatchDeviceDtype:
    @pytest.mark.parametrize("device", DEVICES)
    @pytest.mark.parametrize("dtype", [torch.float32, F64])
    def test_batched_angles(self, device, dtype):
        ax = TurntableAxis(
            torch.tensor([0.1, 0.0, 0.2], dtype=dtype, device=device),
            torch.tensor([0.0, 1.0, 1.0], dtype=dtype, device=device),
        )
        a = torch.linspace(-3.0, 3.0, 6, dtype=dtype, device=device).reshape(2, 3)
        T = ax.T_world_obj(a)
        assert T.shape == (2, 3, 4, 4) and T.dtype == dtype and T.device.type == device
        assert bool(is_rigid(T, atol=1e-5).all())
        for i in range(2):
            for j in range(3):
                torch.testing.assert_close(T[i, j], ax.T_world_obj(float(a[i, j])))

    def test_dtype_and_device_follow_a_tensor_angle(self):
        ax = TurntableAxis([0.0, 0.0, 0.0], [0.0, 0.0, 1.0])
        assert ax.dtype == F64
        assert ax.T_world_obj(torch.tensor([0.5], dtype=torch.float32)).dtype == torch.float32
        assert ax.T_world_obj(0.5).dtype == F64
        assert ax.T_world_obj(torch.tensor(1)).dtype == F64  # an integer angle: the axis dtype

    def test_tensor_inputs_keep_their_dtype(self):
        ax = TurntableAxis(torch.zeros(3), torch.tensor([0.0, 0.0, 3.0]))
        assert ax.dtype == torch.float32 and float(ax.dir.norm()) == pytest.approx(1.0)
        assert ax.to(dtype=F64).point.dtype == F64

    def test_gradient_through_the_angle(self):
        ax = TurntableAxis([0.1, -0.2, 0.0], [0.3, 0.0, 1.0])
        a = torch.tensor([0.7, -1.2], dtype=F64, requires_grad=True)
        p = torch.tensor([[0.4, 0.5, 0.6]], dtype=F64)
        assert torch.autograd.gradcheck(lambda x: transform_points(ax.T_world_obj(x), p), (a,))


class TestProperties:
    @SETTINGS
    @given(point=vec, d=direction, a=angle, b=angle)
    def test_composition_adds_angles(self, point, d, a, b):
        ax = TurntableAxis(point, d)
        torch.testing.assert_close(
            ax.T_world_obj(a) @ ax.T_world_obj(b), ax.T_world_obj(a + b), atol=1e-10, rtol=0
        )

    @SETTINGS
    @given(point=vec, d=direction, a=angle)
    def test_round_trip_and_inverse(self, point, d, a):
        ax = TurntableAxis(point, d)
        eye = torch.eye(4, dtype=F64)
        torch.testing.assert_close(ax.T_world_obj(a) @ ax.T_obj_world(a), eye, atol=1e-10, rtol=0)
        torch.testing.assert_close(
            ax.T_obj_world(a), torch.linalg.inv(ax.T_world_obj(a)), atol=1e-10, rtol=0
        )
        assert bool(is_rigid(ax.T_world_obj(a), atol=1e-9))

    @SETTINGS
    @given(point=vec, d=direction, a=angle, s=st.floats(-3.0, 3.0, allow_nan=False))
    def test_points_on_the_axis_stay_fixed(self, point, d, a, s):
        ax = TurntableAxis(point, d)
        on_axis = (ax.point + s * ax.dir)[None]
        torch.testing.assert_close(
            transform_points(ax.T_world_obj(a), on_axis), on_axis, atol=1e-10, rtol=0
        )

    @SETTINGS
    @given(point=vec, d=direction, a=angle, q=vec)
    def test_distance_to_the_axis_and_height_are_kept(self, point, d, a, q):
        ax = TurntableAxis(point, d)
        p = torch.tensor([q], dtype=F64)
        p2 = transform_points(ax.T_world_obj(a), p)
        rel, rel2 = p - ax.point, p2 - ax.point
        torch.testing.assert_close(rel2 @ ax.dir, rel @ ax.dir, atol=1e-10, rtol=0)
        torch.testing.assert_close(rel2.norm(dim=-1), rel.norm(dim=-1), atol=1e-10, rtol=0)


class TestJson:
    def test_round_trip(self):
        ax = TurntableAxis([0.0, 0.1, 0.2], [0.0, 0.0, 1.0])
        d = ax.to_json()
        assert d == {"axis_point": [0.0, 0.1, 0.2], "axis_dir": [0.0, 0.0, 1.0]}
        assert TurntableAxis.from_json(d) == ax
        assert TurntableAxis.coerce(d) == ax and TurntableAxis.coerce(ax) is ax
        assert TurntableAxis.coerce(None) is None

    @pytest.mark.parametrize(
        "doc, words",
        [
            ([1, 2], "expected an object"),
            ({"axis_point": [0, 0, 0]}, "missing required field 'axis_dir'"),
            (
                {"axis_point": [0, 0, 0], "axis_dir": [0, 0, 1], "speed": 2},
                "unknown field(s) ['speed']",
            ),
            (
                {"axis_point": [0, 0], "axis_dir": [0, 0, 1]},
                "here.axis_point: expected 3 finite numbers",
            ),
            (
                {"axis_point": [0, 0, 0], "axis_dir": [0, 0, float("nan")]},
                "here.axis_dir: expected 3 finite",
            ),
            (
                {"axis_point": [0, 0, 0], "axis_dir": [0, True, 1]},
                "here.axis_dir: expected 3 finite",
            ),
            (
                {"axis_point": [0, 0, 0], "axis_dir": [0, 0, 0]},
                "here.axis_dir: expected a non-zero",
            ),
        ],
    )
    def test_errors_name_the_field(self, doc, words):
        with pytest.raises(FormatError) as e:
            TurntableAxis.from_json(doc, "here")
        assert words in str(e.value) and "\n" not in str(e.value)

    def test_bad_tensors(self):
        with pytest.raises(ShapeError, match="non-zero"):
            TurntableAxis([0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
        with pytest.raises(ShapeError, match="TurntableAxis.point"):
            TurntableAxis(torch.zeros(2), torch.ones(3))
        with pytest.raises(ShapeError, match="finite"):
            TurntableAxis([0.0, math.inf, 0.0], [0.0, 0.0, 1.0])
