"""ToF ops across devices, dtypes and batches: the six checks, homography and matching,
segmentation and the blob reconstruction."""

from __future__ import annotations

import pytest
import torch

from tests.op_testing import OpTester, assert_close, assert_follows
from torchrecon.geometry.transforms import axis_angle_to_matrix, se3_from_rt, transform_points
from torchrecon.tof import blob_triangulation, run_checks, segment
from torchrecon.tof.checks import (
    between_score,
    kabsch,
    offset_score,
    plane_angle_score,
    plane_normal,
    reproject,
    rotation_score,
    scale_score,
    similarity_2d,
    triangulate_scales,
    twist_score,
)
from torchrecon.tof.match import apply_homography, correspondences, fit_plane, plane_homography
from torchrecon.tof.reconstruct import table_plane

F64 = torch.float64
K = torch.tensor([[120.0, 0.0, 40.0], [0.0, 120.0, 30.0], [0.0, 0.0, 1.0]], dtype=F64)
# view 2 sits 0.2 m to the side of view 1, turned toward the scene
T12 = se3_from_rt(
    axis_angle_to_matrix(torch.tensor([0.0, -0.2, 0.05], dtype=F64)),
    torch.tensor([0.2, 0.0, 0.02], dtype=F64),
)


def opaque_patch(m: int, seed: int = 0):
    """Points of an opaque surface patch seen correctly by both views (every score vanishes):
    ``q1 (M, 3)`` view-1 points, ``q2 (M, 3)`` the same points in view 2, ``uv2 (M, 2)``."""
    g = torch.Generator().manual_seed(seed)
    q1 = torch.rand(m, 3, generator=g, dtype=F64) * torch.tensor([0.2, 0.2, 0.05]) + torch.tensor(
        [-0.1, -0.1, 0.8]
    )
    q2 = transform_points(torch.linalg.inv(T12), q1)
    x = q2 @ K.T
    return q1, q2, x[:, :2] / x[:, 2:]


# ---------------------------------------------------------------------------- checks
class TestReproject(OpTester):
    batch_dims = (0, None, None)
    differentiable = True
    grad_inputs = (0, 1)

    def op(self, q1, T, K2):
        return reproject(q1, T, K2)

    def inputs(self, batch, device, dtype):
        q1, _, _ = opaque_patch(batch)
        return q1.to(device, dtype), T12.to(device, dtype), K.to(device, dtype)

    def expected_shapes(self, batch):
        return [(batch, 2)]

    def test_lands_on_the_view2_pixels(self, device, dtype):
        q1, _, uv2 = opaque_patch(6)
        p = self.op(q1.to(device, dtype), T12.to(device, dtype), K.to(device, dtype))
        assert_close(p.double().cpu(), uv2, rtol=0.0, atol=1e-3 if dtype == torch.float32 else 1e-9)


class TestTriangulateScales(OpTester):
    """Per correspondence, but a candidate needs at least 3: the batch test splits 6 into two."""

    differentiable = True
    batch_size = 6

    def op(self, q1, q2, T):
        return triangulate_scales(q1, q2, T)

    def inputs(self, batch, device, dtype):
        q1, q2, _ = opaque_patch(max(batch, 3), seed=1)
        q2 = q2 + 0.01 * torch.randn(q2.shape, generator=self.generator(), dtype=F64)
        return q1.to(device, dtype), q2.to(device, dtype), T12.to(device, dtype)

    def expected_shapes(self, batch):
        return [(batch,), (batch,), (batch, 3)]

    def test_halves_give_the_same_answer(self, dtype):
        q1, q2, T = self.inputs(6, "cpu", dtype)
        full = self.op(q1, q2, T)
        for sl in (slice(0, 3), slice(3, 6)):
            assert_close(self.op(q1[sl], q2[sl], T), tuple(x[sl] for x in full))

    def test_opaque_points_have_unit_scales(self, device, dtype):
        q1, q2, _ = opaque_patch(8, seed=1)
        q1, q2, T = q1.to(device, dtype), q2.to(device, dtype), T12.to(device, dtype)
        m1, m2, q = self.op(q1, q2, T)
        one = torch.ones(8, dtype=dtype, device=device)
        tol = 1e-4 if dtype == torch.float32 else 1e-10
        assert_close(m1, one, rtol=0.0, atol=tol)
        assert_close(m2, one, rtol=0.0, atol=tol)
        assert_close(q, q1, rtol=0.0, atol=tol)


class TestScores(OpTester):
    """The six scores of a candidate (0-dim each) and the fits under them."""

    differentiable = True
    grad_inputs = (0, 1)
    gradcheck_kwargs = {"atol": 1e-5}

    def op(self, q1, q2, uv2, T, K2):
        s, R2, t2 = similarity_2d(reproject(q1, T, K2), uv2)
        R3, t3 = kabsch(q2, q1)
        return (
            offset_score(q1, uv2, T, K2),
            rotation_score(q1, uv2, T, K2),
            scale_score(q1, q2, T),
            between_score(q1, q2, T),
            plane_normal(q1),
            plane_angle_score(q1, q2, T),
            twist_score(q1, q2, T),
            (s, R2, t2, R3, t3),
        )

    def inputs(self, batch, device, dtype):
        q1, q2, uv2 = opaque_patch(12, seed=2)
        # the gradient of the angles is finite only away from 0: tilt the patch's view-2 side
        g = torch.Generator().manual_seed(3)
        q2 = q2 + 0.003 * torch.randn(q2.shape, generator=g, dtype=F64)
        uv2 = uv2 + 0.5 * torch.randn(uv2.shape, generator=g, dtype=F64)
        return tuple(x.to(device, dtype) for x in (q1, q2, uv2, T12, K))

    def expected_shapes(self, batch):
        return [(), (), (), (), (3,), (), (), (), (2, 2), (2,), (3, 3), (3,)]

    def test_opaque_patch_scores_vanish(self, device, dtype):
        q1, q2, uv2 = opaque_patch(12, seed=2)
        args = tuple(x.to(device, dtype) for x in (q1, q2, uv2, T12, K))
        off, rot, sc, btw, _, pa, tw, (s, R2, t2, R3, t3) = self.op(*args)
        # float32: acos near 1 resolves sqrt(2 eps) = 3.5e-4 rad, 0.02 degrees
        tol = 0.1 if dtype == torch.float32 else 1e-6
        for name, v in {"offset": off, "rotation": rot, "scale": sc, "between": btw,
                        "plane_angle": pa, "twist": tw}.items():  # fmt: skip
            assert v.shape == () and abs(float(v)) < tol, name
        assert float(s) == pytest.approx(1.0, abs=1e-4)
        assert_close(R3, T12[:3, :3].to(device, dtype), rtol=0.0, atol=1e-4)
        assert_close(t3, T12[:3, 3].to(device, dtype), rtol=0.0, atol=1e-4)

    def test_run_checks_same_verdicts_in_both_dtypes(self, device):
        q1, q2, uv2 = opaque_patch(20, seed=4)
        moved = q1.clone()
        moved[:, 2] += 0.15  # view 1 measures a farther surface: a transparent object's shadow
        ref = run_checks(moved, q2, uv2, T12, K)
        for dt in (torch.float32, F64):
            got = run_checks(*(x.to(device, dt) for x in (moved, q2, uv2, T12, K)))
            assert [r.passed for r in got.values()] == [r.passed for r in ref.values()]
            for name in ref:
                assert got[name].score == pytest.approx(ref[name].score, rel=1e-3, abs=1e-3), name
        assert any(r.passed for r in ref.values())


# ---------------------------------------------------------------------------- matching
class TestApplyHomography(OpTester):
    batch_dims = (None, 0)

    def op(self, H, uv):
        return apply_homography(H, uv)

    def inputs(self, batch, device, dtype):
        n, c = fit_plane(opaque_patch(30, seed=5)[0])
        H = plane_homography(K, K, T12, n, c)
        uv = torch.rand(batch, 2, generator=self.generator(), dtype=F64) * 60
        return H.to(device), uv.to(device, dtype)

    def expected_shapes(self, batch):
        return [(batch, 2)]

    def test_plane_homography_maps_the_plane(self, device, dtype):
        q1, _, uv2 = opaque_patch(30, seed=5)
        flat = q1.clone()
        flat[:, 2] = 0.8  # a plane z = 0.8 in view 1
        q2 = transform_points(torch.linalg.inv(T12), flat)
        x2 = q2 @ K.T
        n, c = fit_plane(flat.to(device, dtype))
        assert_follows((n, c), device, dtype)
        H = plane_homography(K.to(device, dtype), K.to(device, dtype), T12.to(device, dtype), n, c)
        assert H.device.type == torch.device(device).type
        uv1 = (flat @ K.T)[:, :2] / 0.8
        got = apply_homography(H, uv1.to(device, dtype))
        assert_follows(got, device, dtype)
        assert_close(got.double().cpu(), x2[:, :2] / x2[:, 2:], rtol=0.0, atol=2e-3)

    def test_correspondences_follow_the_masks(self, device):
        H = torch.eye(3, dtype=F64, device=device)
        H[0, 2] = 2.0  # two pixels to the right
        m1 = torch.zeros(10, 12, dtype=torch.bool, device=device)
        m1[3:6, 2:5] = True
        m2 = torch.roll(m1, 2, dims=1)
        ones = torch.ones_like(m1)
        uv1, uv2, i1, i2 = correspondences(H, m1, m2, ones, ones)
        assert_follows((uv1, uv2, i1, i2), device, torch.float32)
        assert uv1.shape == (9, 2)
        assert_close(uv2 - uv1, torch.tensor([[2.0, 0.0]], device=device).expand(9, 2))


# ---------------------------------------------------------------------------- segmentation
def test_segment_follows_the_frame(glass_pair, device, dtype):
    f1 = glass_pair["f1"]
    ref = segment(f1)
    seg = segment(f1.to(device=device, dtype=dtype))
    assert_follows(seg.enhanced, device, dtype)
    assert len(seg.candidates) == len(ref.candidates) > 0
    for a, b in zip(seg.candidates, ref.candidates):
        assert a.mask.device.type == torch.device(device).type and a.mask.dtype == torch.bool
        assert torch.equal(a.mask.cpu(), b.mask.cpu())
    assert seg.label_image().device.type == torch.device(device).type
    assert_close(seg.enhanced.double().cpu(), ref.enhanced.double().cpu(), rtol=0.0, atol=1e-5)


def test_blob_triangulation_follows_the_points(device, dtype):
    """A flat region seen by view 2: the blob points lie on the measured view-2 surface."""
    H, W = 30, 40
    v, u = torch.meshgrid(torch.arange(H, dtype=F64), torch.arange(W, dtype=F64), indexing="ij")
    z2 = torch.full((H, W), 0.8, dtype=F64)
    pts2 = torch.stack([(u - 20) / 120 * z2, (v - 15) / 120 * z2, z2], -1)
    mask2 = torch.zeros(H, W, dtype=torch.bool)
    mask2[10:20, 15:25] = True
    valid2 = torch.ones(H, W, dtype=torch.bool)
    uv2 = (
        torch.stack(
            torch.meshgrid(torch.arange(15.0, 25.0), torch.arange(10.0, 20.0), indexing="xy"), -1
        )
        .reshape(-1, 2)
        .to(F64)
    )
    q1 = transform_points(T12, pts2[uv2[:, 1].long(), uv2[:, 0].long()])
    ref = blob_triangulation(q1, uv2, mask2, pts2, valid2, T12)
    args = [
        x.to(device)
        for x in (q1.to(dtype), uv2.to(dtype), mask2, pts2.to(dtype), valid2, T12.to(dtype))
    ]
    blob = blob_triangulation(*args)
    assert_follows(blob, device, dtype)
    assert blob.shape == ref.shape and ref.shape[0] >= q1.shape[0]
    assert_close(blob.double().cpu(), ref, rtol=0.0, atol=1e-4 if dtype == torch.float32 else 1e-12)
    # the blob lies between camera 2 and the surface it measured (z = 0.8 in view 2)
    z2 = transform_points(torch.linalg.inv(T12), ref)[:, 2]
    assert float(z2.max()) <= 0.8 + 1e-9 and float(z2.min()) > 0.5


def test_table_plane_follows_the_device(device, dtype):
    """A tilted table seen from the origin: the plane's normal points to the camera. The fit is
    done and returned in float64 whatever the points' dtype (a 3-vector, kept exact)."""
    H, W = 30, 40
    v, u = torch.meshgrid(torch.arange(H, dtype=F64), torch.arange(W, dtype=F64), indexing="ij")
    rays = torch.stack([(u - 20) / 120, (v - 15) / 120, torch.ones_like(u)], -1)
    n_true = torch.nn.functional.normalize(torch.tensor([0.0, -0.3, -1.0], dtype=F64), dim=0)
    depth = -0.8 / (rays @ n_true)  # the plane n . x = -0.8, n toward the camera
    pts = rays * depth[..., None]
    region = torch.zeros(H, W, dtype=torch.bool)
    region[12:18, 15:25] = True
    valid = torch.ones(H, W, dtype=torch.bool)
    n, c = table_plane(
        pts.to(device, dtype), valid.to(device), region.to(device), ~valid.to(device)
    )
    assert n.device.type == c.device.type == torch.device(device).type
    assert n.dtype == c.dtype == F64
    assert_close(n.cpu(), n_true, rtol=0.0, atol=1e-5 if dtype == torch.float32 else 1e-10)
    assert float(c.cpu() @ n_true) == pytest.approx(-0.8, abs=1e-5)
