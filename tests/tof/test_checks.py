"""The six inconsistency checks on constructed cases with known answers."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchrecon.errors import ShapeError
from torchrecon.geometry.transforms import (
    axis_angle_to_matrix,
    look_at,
    se3_from_rt,
    se3_inverse,
    transform_points,
)
from torchrecon.tof.checks import (
    CHECK_NAMES,
    CheckThresholds,
    between_score,
    kabsch,
    offset_score,
    plane_angle_score,
    reproject,
    rotation_score,
    run_checks,
    scale_score,
    similarity_2d,
    triangulate_scales,
    twist_about_normal_score,
    twist_score,
)

D = torch.float64
K = torch.tensor([[250.0, 0, 87.5], [0, 250.0, 71.5], [0, 0, 1]], dtype=D)


def _rig():
    """Two cameras above a table (z = 0) looking at (0.75, 0, 0); the second moved 0.25 m sideways."""
    tgt = torch.tensor([0.75, 0.0, 0.0], dtype=D)
    e1 = torch.tensor([0.1, 0.0, 0.5], dtype=D)
    T1 = look_at(e1, tgt)
    T2 = look_at(e1 + torch.tensor([0.0, 0.25, 0.0], dtype=D), tgt)
    return T1, T2, se3_inverse(T1) @ T2


def _project(T_world_cam, X_world):
    x = transform_points(se3_inverse(T_world_cam), X_world) @ K.T
    return x[:, :2] / x[:, 2:]


def _to_table(T_world_cam, X_world):
    """Where the ray from the camera through X meets the table plane z = 0 (world)."""
    c = T_world_cam[:3, 3]
    d = X_world - c
    t = -c[2] / d[:, 2]
    return c + t[:, None] * d


def opaque_patch():
    """A flat patch on the table seen correctly by both views (exact correspondences)."""
    T1, T2, P = _rig()
    g = torch.Generator().manual_seed(0)
    xy = torch.rand(200, 2, generator=g, dtype=D) * 0.06 + torch.tensor([0.72, -0.03], dtype=D)
    X = torch.cat([xy, torch.zeros(200, 1, dtype=D)], -1)
    q1 = transform_points(se3_inverse(T1), X)
    q2 = transform_points(se3_inverse(T2), X)
    return q1, q2, _project(T2, X), P


def glass_shadow():
    """An upright cylinder surface: each view measures the table point behind it (a shadow)."""
    T1, T2, P = _rig()
    g = torch.Generator().manual_seed(1)
    ang = torch.rand(300, generator=g, dtype=D) * math.pi - math.pi  # the half facing the cameras
    z = torch.rand(300, generator=g, dtype=D) * 0.12
    X = torch.stack([0.75 + 0.035 * torch.cos(ang), 0.035 * torch.sin(ang), z], -1)
    q1 = transform_points(se3_inverse(T1), _to_table(T1, X))
    q2 = transform_points(se3_inverse(T2), _to_table(T2, X))
    return q1, q2, _project(T2, X), P, transform_points(se3_inverse(T1), X)


class TestOpaquePatch:
    def test_all_scores_vanish_and_no_check_says_transparent(self):
        q1, q2, uv2, P = opaque_patch()
        res = run_checks(q1, q2, uv2, P, K)
        assert res["offset"].score < 1e-8
        assert res["rotation"].score < 1e-6
        assert res["scale"].score < 1e-9
        assert res["between"].score == 0.0
        assert res["twist"].score < 1e-5
        assert not any(r.passed for r in res.values())

    def test_noisy_patch_stays_below_default_thresholds(self):
        q1, q2, uv2, P = opaque_patch()
        g = torch.Generator().manual_seed(2)
        q1n = q1 + 0.003 * torch.randn(q1.shape, generator=g, dtype=D)
        q2n = q2 + 0.003 * torch.randn(q2.shape, generator=g, dtype=D)
        res = run_checks(q1n, q2n, uv2, P, K)
        for name in ("offset", "rotation", "scale", "between", "twist"):
            assert not res[name].passed, (name, res[name].score)


class TestGlassShadow:
    def test_triangulation_recovers_the_object_points(self):
        q1, q2, _, P, X1 = glass_shadow()
        m1, m2, q_tri = triangulate_scales(q1, q2, P)
        assert torch.allclose(q_tri, X1, atol=1e-9)
        assert torch.allclose(m1, X1.norm(dim=-1) / q1.norm(dim=-1), atol=1e-9)
        assert bool((m1 < 1).all() and (m2 < 1).all())

    def test_midpoint_agrees_with_the_shared_least_squares_ray_point(self):
        from torchrecon.geometry.triangulate import closest_point_between_rays

        q1, q2, _, P, _ = glass_shadow()
        g = torch.Generator().manual_seed(5)
        q2 = q2 + 0.01 * torch.randn(q2.shape, generator=g, dtype=D)  # skew rays
        _, _, q_tri = triangulate_scales(q1, q2, P)
        origins = torch.stack([torch.zeros_like(q1), P[:3, 3].expand_as(q1)], 1)
        dirs = torch.stack([q1, q2 @ P[:3, :3].T], 1)
        ref, _ = closest_point_between_rays(origins, dirs)
        assert torch.allclose(q_tri, ref, atol=1e-7)

    def test_every_check_says_transparent(self):
        q1, q2, uv2, P, X1 = glass_shadow()
        res = run_checks(q1, q2, uv2, P, K)
        assert list(res) == list(CHECK_NAMES)
        assert all(r.passed for r in res.values()), {k: v.score for k, v in res.items()}
        # triangulated = true object points, so the fraction is that of points 1 cm above the table
        expect_between = float(((q1.norm(dim=-1) - X1.norm(dim=-1)) > 0.01).double().mean())
        assert abs(res["between"].score - expect_between) < 1e-12 and expect_between > 0.8
        # the shadow lies in the table plane, the triangulated points on a vertical surface
        assert res["plane_angle"].score > 60.0
        m1, m2, _ = triangulate_scales(q1, q2, P)
        expect = torch.maximum((1 - m1).abs(), (1 - m2).abs()).median()
        assert abs(res["scale"].score - float(expect)) < 1e-12

    def test_offset_is_the_mean_reprojection_distance(self):
        q1, _, uv2, P, _ = glass_shadow()
        manual = (reproject(q1, P, K) - uv2).norm(dim=-1).mean()
        assert abs(float(offset_score(q1, uv2, P, K)) - float(manual)) < 1e-12
        assert float(manual) > 5.0


class TestSimilarity2D:
    def test_recovers_known_similarity(self):
        g = torch.Generator().manual_seed(3)
        src = torch.rand(50, 2, generator=g, dtype=D) * 40
        th = math.radians(12.0)
        R = torch.tensor([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]], dtype=D)
        dst = 1.3 * src @ R.T + torch.tensor([4.0, -2.0], dtype=D)
        s, Rf, t = similarity_2d(src, dst)
        assert abs(float(s) - 1.3) < 1e-10
        assert torch.allclose(Rf, R, atol=1e-10)
        assert torch.allclose(t, torch.tensor([4.0, -2.0], dtype=D), atol=1e-9)

    def test_rotation_score_of_a_rotated_reprojection(self):
        q1, q2, uv2, P = opaque_patch()
        p_hat = reproject(q1, P, K)
        c = p_hat.mean(0)
        th = math.radians(7.0)
        R = torch.tensor([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]], dtype=D)
        uv_rot = (p_hat - c) @ R.T + c
        assert abs(float(rotation_score(q1, uv_rot, P, K)) - 7.0) < 1e-8


class TestKabsch:
    @settings(max_examples=25, deadline=None)
    @given(
        st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3),
        st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3),
    )
    def test_recovers_rigid_motion(self, aa, t):
        g = torch.Generator().manual_seed(4)
        src = torch.rand(30, 3, generator=g, dtype=D)
        R = axis_angle_to_matrix(torch.tensor(aa, dtype=D))
        dst = src @ R.T + torch.tensor(t, dtype=D)
        Rf, tf = kabsch(src, dst)
        assert torch.allclose(Rf, R, atol=1e-8)
        assert torch.allclose(tf, torch.tensor(t, dtype=D), atol=1e-8)

    def test_twist_angle(self):
        q1, _, _, P = opaque_patch()
        ang = math.radians(15.0)
        Rz = axis_angle_to_matrix(torch.tensor([0.0, ang, 0.0], dtype=D))
        T = se3_from_rt(Rz, torch.zeros(3, dtype=D))
        # view-2 points that, moved into view 1, are q1 rotated by 15 degrees
        q2 = transform_points(se3_inverse(P), transform_points(T, q1))
        assert abs(float(twist_score(q1, q2, P)) - 15.0) < 1e-6

    def test_the_twist_about_the_normal_of_a_mirrored_flat_set(self):
        """Flat correspondences (a shadow on the table) turned by 20 degrees about the table's
        normal and mirrored about their long axis (as a refracted view of the table can be): the 3D
        Kabsch twist is a half-turn about an axis in the plane (180 degrees, above twist_max),
        the twist about the normal is the 20 degrees in closed form (for a set longer along
        the mirror axis the best proper 2D rotation of R(a) M is R(a)); without the mirror
        both are 20 degrees."""
        _, _, P = _rig()
        n = torch.tensor([0.2, -0.3, 0.9], dtype=D)
        n = n / n.norm()
        e1 = torch.linalg.cross(n, torch.tensor([1.0, 0.0, 0.0], dtype=D))
        e1 = e1 / e1.norm()
        e2 = torch.linalg.cross(n, e1)
        # a 6 x 2 cm grid, longer along e1 (its second moments diagonal in e1, e2)
        gx, gy = torch.meshgrid(
            torch.linspace(-0.03, 0.03, 13, dtype=D),
            torch.linspace(-0.01, 0.01, 5, dtype=D),
            indexing="ij",
        )
        xy = torch.stack([gx.reshape(-1), gy.reshape(-1)], -1)
        c = torch.tensor([0.0, 0.05, 0.8], dtype=D)
        q1 = c + xy[:, :1] * e1 + xy[:, 1:] * e2
        a = math.radians(20.0)
        R2 = torch.tensor([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]], dtype=D)
        for mirror, twist3d in ((False, 20.0), (True, 180.0)):
            m = xy * torch.tensor([1.0, -1.0 if mirror else 1.0], dtype=D)
            # view-2 points whose image in view 1 is the set turned (and mirrored) in the plane
            uv = m @ R2.T
            moved = c + uv[:, :1] * e1 + uv[:, 1:] * e2 + 0.01 * n
            q2 = transform_points(se3_inverse(P), moved)
            # twist_score aligns P q2 onto q1: the inverse motion, the same angle
            assert abs(float(twist_score(q1, q2, P)) - twist3d) < 1e-6
            assert abs(float(twist_about_normal_score(q1, q2, P, n)) - 20.0) < 1e-6
            res = run_checks(
                q1,
                q2,
                _project_view2(P, moved),
                P,
                K,
                CheckThresholds(twist_max_about_normal=True),
                n,
            )
            assert abs(res["twist"].bound_score - 20.0) < 1e-6
            assert abs(res["twist"].score - twist3d) < 1e-6
            assert res["twist"].passed  # 20 degrees: above the 3-degree threshold, below 60
            plain = run_checks(q1, q2, _project_view2(P, moved), P, K, CheckThresholds(), n)
            assert plain["twist"].passed is (not mirror)  # the 3D twist tested: 180 > 60


def _project_view2(P, X_view1):
    """Pixels of view-1 points in view 2."""
    x = transform_points(se3_inverse(P), X_view1) @ K.T
    return x[:, :2] / x[:, 2:]


class TestGradcheck:
    def test_scores_are_differentiable(self):
        q1, q2, uv2, P, _ = glass_shadow()
        q1, q2, uv2 = q1[:20].clone(), q2[:20].clone(), uv2[:20].clone()
        assert torch.autograd.gradcheck(
            lambda a: offset_score(a, uv2, P, K), (q1.requires_grad_(),)
        )
        assert torch.autograd.gradcheck(
            lambda a, b: triangulate_scales(a, b, P)[2], (q1, q2.requires_grad_())
        )
        assert torch.autograd.gradcheck(lambda a, b: plane_angle_score(a, b, P), (q1, q2))
        assert torch.autograd.gradcheck(lambda a, b: twist_score(a, b, P), (q1, q2))
        assert torch.autograd.gradcheck(
            lambda a: rotation_score(q1, a, P, K), (uv2.requires_grad_(),)
        )


class TestBadInput:
    def test_too_few_correspondences(self):
        q1, q2, uv2, P = opaque_patch()
        with pytest.raises(ShapeError, match="at least 3 correspondences, found 2"):
            run_checks(q1[:2], q2[:2], uv2[:2], P, K)

    def test_mismatched_lengths(self):
        q1, q2, uv2, P = opaque_patch()
        with pytest.raises(ShapeError, match="q2"):
            scale_score(q1, q2[:-1], P)
        with pytest.raises(ShapeError, match="uv2"):
            run_checks(q1, q2, uv2[:-1], P, K)

    def test_unknown_threshold_name(self):
        from torchrecon.errors import FormatError

        with pytest.raises(FormatError, match="unknown threshold"):
            CheckThresholds.from_dict({"ofset": 3.0})

    def test_between_margin(self):
        q1, q2, _, P, _ = glass_shadow()
        assert float(between_score(q1, q2, P, margin=10.0)) == 0.0


def test_physical_thresholds_sit_between_an_opaque_patch_and_a_glass(glass_pair):
    """The physical thresholds rest on the noise of an opaque surface: a dark patch on the
    table scores below every one of them (each check says opaque), the glass above every one."""
    import math

    from torchrecon.tof.checks import CHECK_NAMES, CheckThresholds, physical_thresholds
    from torchrecon.tof.match import MatchParams
    from torchrecon.tof.pipeline import ToFConfig, detect

    g1 = glass_pair["g1"]
    # the checks themselves: the in-place test, which stops the patch before them, is off
    open_cfg = ToFConfig(
        checks=CheckThresholds(**{n: -math.inf for n in CHECK_NAMES}),
        match=MatchParams(in_place_shift=0.0),
    )
    res = detect(glass_pair["f1"], glass_pair["f2"], glass_pair["P"], open_cfg)
    th = physical_thresholds()
    seen = set()
    for d in res.detections:
        if not d.scores_per_check:
            continue
        obj = int(torch.mode(g1.object_id[d.region]).values)
        seen.add(obj)
        scores = {n: d.scores_per_check[n].score for n in CHECK_NAMES}
        if obj == 0:  # the glass
            assert all(scores[n] > getattr(th, n) for n in CHECK_NAMES), scores
        elif obj == 1:  # the patch
            assert all(scores[n] < getattr(th, n) for n in CHECK_NAMES), scores
    assert seen >= {0, 1}


def test_a_patch_on_the_table_is_seen_in_place_and_the_glass_is_not(glass_pair):
    """The in-place test rests on the offset check's threshold: view 2 shows the dark patch at
    the place its measured points predict (it correlates there better than its template with
    itself shifted 2 px), so it is opaque before any alignment; the glass's shadow moved."""
    from torchrecon.tof.pipeline import detect

    g1 = glass_pair["g1"]
    res = detect(glass_pair["f1"], glass_pair["f2"], glass_pair["P"])
    verdicts = {}
    for d in res.detections:
        obj = int(torch.mode(g1.object_id[d.region]).values)
        verdicts.setdefault(obj, []).append((d.verdict, d.match.status if d.match else None))
    assert ("opaque", "in_place") in verdicts[1], verdicts
    assert all(st != "in_place" for _, st in verdicts[0]), verdicts
    assert any(v == "transparent" for v, _ in verdicts[0]), verdicts
    patch = next(d for d in res.detections if d.match and d.match.status == "in_place")
    ncc0, ncc_shift = patch.match.in_place
    assert ncc0 >= ncc_shift and "in place" in patch.match.reason
