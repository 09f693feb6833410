"""Matching: the planar homography of a dark patch, Eq. 1 correspondences, left-the-view."""

from __future__ import annotations

import math

import torch

from tests.op_testing import OpTester
from torchrecon.geometry.transforms import se3_from_rt, se3_inverse
from torchrecon.sim.tof import Table, ToFScene, dark_patch, robot_views
from torchrecon.tof.match import (
    MatchParams,
    apply_homography,
    centroid_height,
    centroid_rays_meet,
    correspondences,
    match_candidate,
    plane_homography,
)
from torchrecon.tof.segment import segment


def _patch_pair(lateral=0.2):
    scene = ToFScene(
        table=Table(albedo=0.7), objects=[dark_patch((0.75, 0.02), (0.09, 0.06), 0.4, 0.12)]
    )
    T1, T2 = robot_views(lateral=lateral, dtype=torch.float64)
    f1, f2, P, g1, _ = scene.render_pair(T1, T2, seed=2, supersample=1)
    return f1.to(dtype=torch.float32), f2.to(dtype=torch.float32), P, T1


# the alignment itself: the in-place test (which stops a patch before any alignment) is off
ALIGN = MatchParams(in_place_shift=0.0)


class TestMatchCandidate:
    def test_recovers_the_table_homography_of_a_patch(self):
        f1, f2, P, T1 = _patch_pair()
        s1, s2 = segment(f1), segment(f2)
        assert len(s1.candidates) == 1 and len(s2.candidates) == 1
        m = match_candidate(f1, f2, s1.candidates[0], s2, P, s1.enhanced, ALIGN)
        assert m.status == "matched" and m.ecc > 0.9
        # ground truth: the homography of the table plane z = 0
        T_c1_w = se3_inverse(T1)
        n1 = T_c1_w[:3, :3] @ torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
        c1 = T_c1_w[:3, 3]
        H_true = plane_homography(f1.K, f2.K, P, n1, c1)
        vs, us = torch.nonzero(s1.candidates[0].mask, as_tuple=True)
        uv = torch.stack([us, vs], -1).to(torch.float64)
        err = (apply_homography(m.H, uv) - apply_homography(H_true, uv)).norm(dim=-1)
        assert float(err.mean()) < 0.5  # pixels
        assert m.uv1.shape[0] > 0.8 * int(s1.candidates[0].area)

    def test_the_trace_holds_each_alignment_and_why_it_was_refused(self):
        """The diagnostic trace: the accepted alignment has no refusal and the match's ECC;
        with ``min_ecc`` above what it reaches, the same alignment is recorded as refused for
        its ECC (and the match is ``no_match``); the trace changes nothing of the match."""
        import dataclasses

        f1, f2, P, _ = _patch_pair()
        s1, s2 = segment(f1), segment(f2)
        trace: list[dict] = []
        m = match_candidate(f1, f2, s1.candidates[0], s2, P, s1.enhanced, ALIGN, trace=trace)
        m0 = match_candidate(f1, f2, s1.candidates[0], s2, P, s1.enhanced, ALIGN)
        assert torch.equal(m.H, m0.H) and m.ecc == m0.ecc
        tried = [t for t in trace if t["start"] == "intensity"]
        assert len(tried) == 1 and tried[0]["k"] == 0 and tried[0]["refused"] is None
        assert tried[0]["ecc"] == m.ecc and tried[0]["overlap"] >= ALIGN.min_overlap
        strict = dataclasses.replace(ALIGN, min_ecc=min(1.0, m.ecc + 0.01), unsegmented_match=False)
        trace = []
        ms = match_candidate(f1, f2, s1.candidates[0], s2, P, s1.enhanced, strict, trace=trace)
        assert ms.status == "no_match"
        first = [t for t in trace if t["start"] == "intensity"][0]
        assert first["refused"] == "ecc" and first["ecc"] == m.ecc
        # with the in-place test on, its two correlations are in the trace
        trace = []
        mi = match_candidate(f1, f2, s1.candidates[0], s2, P, s1.enhanced, trace=trace)
        assert mi.status == "in_place"
        assert trace[0]["start"] == "in_place" and trace[0]["ncc"] == mi.in_place

    def test_a_patch_is_seen_in_place(self):
        """A patch on the table is where its points say: view 2 at the predicted place
        correlates with its template better than the template with itself shifted by the
        offset threshold, so it is stopped before any alignment; a pose that moves the
        prediction away (a wrong place) does not trigger the test."""
        f1, f2, P, _ = _patch_pair()
        s1, s2 = segment(f1), segment(f2)
        m = match_candidate(f1, f2, s1.candidates[0], s2, P, s1.enhanced)
        assert m.status == "in_place" and m.uv1.shape[0] == 0
        ncc0, ncc_shift = m.in_place
        assert ncc0 > 0.9 and ncc0 >= ncc_shift
        shifted = P.clone()
        shifted[0, 3] += 0.03  # 3 cm: about 8 px at 0.9 m
        m2 = match_candidate(f1, f2, s1.candidates[0], s2, shifted, s1.enhanced)
        assert m2.status != "in_place"
        assert m2.in_place[0] < m2.in_place[1]

    def test_left_the_view(self):
        f1, f2, P, _ = _patch_pair()
        s1, s2 = segment(f1), segment(f2)
        # pretend the robot turned 60 degrees: the patch is predicted outside view 2
        R = torch.tensor(
            [[0.5, 0.0, 0.866], [0.0, 1.0, 0.0], [-0.866, 0.0, 0.5]], dtype=torch.float64
        )
        P_far = P @ se3_from_rt(R, torch.zeros(3, dtype=torch.float64))
        m = match_candidate(f1, f2, s1.candidates[0], s2, P_far, s1.enhanced)
        assert m.status == "left_view"
        assert m.uv1.shape[0] == 0


class TestCorrespondences:
    def test_known_translation(self):
        m1 = torch.zeros(20, 30, dtype=torch.bool)
        m1[5:10, 5:12] = True
        m2 = torch.zeros(20, 30, dtype=torch.bool)
        m2[7:12, 9:16] = True
        H = torch.tensor([[1.0, 0, 4], [0, 1, 2], [0, 0, 1]], dtype=torch.float64)
        ones = torch.ones(20, 30, dtype=torch.bool)
        uv1, uv2, i1, i2 = correspondences(H, m1, m2, ones, ones)
        assert uv1.shape[0] == 35
        assert torch.equal(uv2 - uv1, torch.tensor([4.0, 2.0]).expand(35, 2))
        assert torch.equal(i2, (uv2[:, 1] * 30 + uv2[:, 0]).long())

    def test_empty(self):
        m = torch.zeros(5, 5, dtype=torch.bool)
        uv1, uv2, i1, i2 = correspondences(torch.eye(3, dtype=torch.float64), m, m, m, m)
        assert uv1.shape == (0, 2) and i1.numel() == 0


def test_a_region_split_in_view_2_is_matched_as_a_whole():
    """View 2 segmented the patch in two pieces (as a glass often is): the match takes both
    pieces, and the correspondences cover the whole region, not half of it."""
    import dataclasses

    f1, f2, P, _ = _patch_pair()
    s1, s2 = segment(f1), segment(f2)
    whole = s2.candidates[0]
    vs, us = torch.nonzero(whole.mask, as_tuple=True)
    cut = float(us.double().median())
    cols = torch.arange(whole.mask.shape[1])[None, :]
    left = whole.mask & (cols <= cut)
    right = whole.mask & (cols > cut)
    pieces = [
        dataclasses.replace(
            whole, mask=m, centroid=(float(u.double().mean()), float(v.double().mean()))
        )
        for m in (left, right)
        for v, u in [torch.nonzero(m, as_tuple=True)]
    ]
    split = dataclasses.replace(s2, candidates=pieces)
    m_whole = match_candidate(f1, f2, s1.candidates[0], s2, P, s1.enhanced, ALIGN)
    m_split = match_candidate(f1, f2, s1.candidates[0], split, P, s1.enhanced, ALIGN)
    assert m_split.status == "matched"
    assert torch.equal(m_split.mask2, whole.mask)
    assert m_split.uv1.shape[0] >= 0.95 * m_whole.uv1.shape[0]


def test_template_peak_finds_a_known_translation():
    """The masked correlation search returns the translation of a blob moved by (7, -4) px."""
    import numpy as np

    from torchrecon.tof.match import template_peak

    yy, xx = np.mgrid[0:144, 0:176].astype(np.float32)
    img1 = 1 - 0.6 * np.exp(-((xx - 80) ** 2 / 60 + (yy - 70) ** 2 / 120)).astype(np.float32)
    img2 = 1 - 0.6 * np.exp(-((xx - 87) ** 2 / 60 + (yy - 66) ** 2 / 120)).astype(np.float32)
    mask = ((xx - 80) ** 2 / 150 + (yy - 70) ** 2 / 300 < 1).astype(np.uint8)
    shift, ncc = template_peak(img1, img2, mask, 20.0, 1)
    assert shift.tolist() == [7.0, -4.0] and ncc > 0.99
    assert template_peak(img1, img2, np.zeros_like(mask), 20.0, 1) is None
    # the score map it takes its maximum of: one score per shift within the disc of 20 px
    from torchrecon.tof.match import template_scores

    scores = template_scores(img1, img2, mask, 20.0, 1)
    assert scores.shape == (41, 41)
    assert scores[20 - 4, 20 + 7] == scores.max() and scores[20 - 4, 20 + 7] == ncc
    dy, dx = np.mgrid[-20:21, -20:21]
    assert (scores[dx**2 + dy**2 > 400] == -1).all() and (scores[dx**2 + dy**2 <= 400] > -1).all()


def test_a_shadow_that_ecc_misses_is_aligned_from_its_outline():
    """A dark-table glass (family ``dark``, seed 103, whose intensity alignment from the
    translation, moment and template starts diverges): aligning its outline to view 2's regions
    gives the start from which the intensity alignment reaches the glass's view-2 shadow; with
    the outline alignment off it has no match. (Both with the prediction of the points' own
    plane, ``table_plane`` off: the table's plane predicts this glass well enough that the
    intensity alignment reaches it without the outline, which is checked last. The outline
    band, a later stage, also matches it to its own shadow without the outline's start.)"""
    import dataclasses
    import math

    from torchrecon.sim.tof import family_scene
    from torchrecon.tof.checks import CHECK_NAMES, CheckThresholds
    from torchrecon.tof.pipeline import ToFConfig, detect

    scene, views = family_scene("dark", 103)
    T1, T2 = robot_views(**views)
    f1, f2, P, g1, g2 = scene.render_pair(T1, T2, seed=70103)
    glass = next(i for i, o in enumerate(scene.objects) if o.name == "glass")
    cfg0 = ToFConfig(checks=CheckThresholds(**{n: -math.inf for n in CHECK_NAMES}))
    cfg = dataclasses.replace(cfg0, match=dataclasses.replace(cfg0.match, table_plane=False))
    # (the outline band, tried after the outline, is off here: it matches this glass too, below)
    off = dataclasses.replace(
        cfg, match=dataclasses.replace(cfg.match, min_mask_ecc=1.0, outline_band=0)
    )

    def the_glass(res):
        own = g1.object_id == glass
        return max(res.detections, key=lambda d: int((d.region & own).sum()))

    d_off = the_glass(detect(f1, f2, P, off))
    assert d_off.match.status == "no_match"
    band = dataclasses.replace(cfg, match=dataclasses.replace(cfg.match, min_mask_ecc=1.0))
    d_band = the_glass(detect(f1, f2, P, band))
    assert d_band.match.status == "matched" and "outline band" in d_band.match.reason
    own2_ = g2.object_id == glass
    assert int((d_band.match.mask2 & own2_).sum()) >= 0.8 * int(d_band.match.mask2.sum())
    res = detect(f1, f2, P, cfg)
    d = the_glass(res)
    assert d.match.status == "matched" and "outline" in d.match.reason
    assert d.match.ecc >= cfg.match.min_ecc
    # the matched view-2 region is the glass's own shadow
    own2 = g2.object_id == glass
    assert int((d.match.mask2 & own2).sum()) >= 0.8 * int(d.match.mask2.sum())
    # the table plane's prediction: matched to the same shadow without the outline
    on = dataclasses.replace(cfg0, match=dataclasses.replace(cfg0.match, min_mask_ecc=1.0))
    d_on = the_glass(detect(f1, f2, P, on))
    assert d_on.match.status == "matched" and "outline" not in d_on.match.reason
    assert int((d_on.match.mask2 & own2).sum()) >= 0.8 * int(d_on.match.mask2.sum())


def test_an_alignment_whose_image_is_smaller_than_a_candidate_is_a_mismatch():
    """The patch's view-2 image (about its view-1 area) is accepted; asking for an image larger
    than it makes the same alignment a mismatch."""
    import dataclasses

    f1, f2, P, _ = _patch_pair()
    s1, s2 = segment(f1), segment(f2)
    c = s1.candidates[0]
    assert match_candidate(f1, f2, c, s2, P, s1.enhanced, ALIGN).status == "matched"
    big = dataclasses.replace(ALIGN, min_warped_area=int(1.6 * c.area), min_mask_ecc=1.0)
    m = match_candidate(f1, f2, c, s2, P, s1.enhanced, big)
    assert m.status == "no_match"


def test_a_shadow_view_2_did_not_segment_is_matched_to_its_image():
    """A plastic mug at a table's edge (family ``edge``, seed 100) has no view-2 candidate:
    aligned to view 2's image from the template's best place, its view-2 region (the aligned
    pixels closer to its shadow level than to the table's) is the mug's own shadow; with that
    alignment off it has no match."""
    import dataclasses
    import math

    from torchrecon.sim.tof import family_scene
    from torchrecon.tof.checks import CHECK_NAMES, CheckThresholds
    from torchrecon.tof.pipeline import ToFConfig, detect

    scene, views = family_scene("edge", 100)
    T1, T2 = robot_views(**views)
    f1, f2, P, g1, g2 = scene.render_pair(T1, T2, seed=70100)
    mug = next(i for i, o in enumerate(scene.objects) if o.name == "plastic_mug")
    cfg = ToFConfig(checks=CheckThresholds(**{n: -math.inf for n in CHECK_NAMES}))
    off = dataclasses.replace(cfg, match=dataclasses.replace(cfg.match, unsegmented_match=False))

    def the_mug(res):
        own = g1.object_id == mug
        return max(res.detections, key=lambda d: int((d.region & own).sum()))

    assert the_mug(detect(f1, f2, P, off)).match.status == "no_match"
    d = the_mug(detect(f1, f2, P, cfg))
    assert d.match.status == "matched" and "view 2's image" in d.match.reason
    assert d.match.target is None and d.match.ecc >= cfg.match.min_ecc
    own2 = g2.object_id == mug
    assert int((d.match.mask2 & own2).sum()) >= 0.8 * int(d.match.mask2.sum())


def test_a_region_the_frame_cuts_is_not_framed():
    import numpy as np

    from torchrecon.tof.match import _framed

    m = np.zeros((144, 176), bool)
    m[40:60, 50:80] = True
    assert _framed(m, 3)
    m[0:5, 50:60] = True  # reaches the top border
    assert not _framed(m, 3)
    assert not _framed(np.zeros((144, 176), bool), 3)


def test_the_prediction_rests_on_the_table_plane_not_on_a_tilted_fit():
    """A shadow's points lie on a plane parallel to the table; when flying or mixed pixels
    tilt the least-squares plane of a region's own points, the homography through its median
    point with the table's normal still predicts where view 2 sees it (the table homography,
    ground truth), the points' own plane does not."""
    from dataclasses import replace

    from torchrecon.tof.table import fit_table

    f1, f2, P, T1 = _patch_pair()
    s1, s2 = segment(f1), segment(f2)
    cand = s1.candidates[0]
    # the left quarter of the region reports ranges 8 cm too long (mixed pixels, multipath)
    vs, us = torch.nonzero(cand.mask, as_tuple=True)
    left = us < us.float().quantile(0.25)
    pts = f1.points.clone()
    q = pts[vs[left], us[left]]
    pts[vs[left], us[left]] = q * (1 + 0.08 / q.norm(dim=-1, keepdim=True))
    f1b = replace(f1, points=pts, depth=pts[..., 2].clone())
    T_c1_w = se3_inverse(T1)
    n_true = T_c1_w[:3, :3] @ torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    H_true = plane_homography(f1.K, f2.K, P, n_true, T_c1_w[:3, 3])
    uv = torch.stack([us, vs], -1).to(torch.float64)
    table = fit_table(f1b)
    errs = {}
    # no alignment at all: the match's H is the prediction
    only = dict(in_place_shift=0.0, search_radius=0.0, template_search=False, min_mask_ecc=1.0)
    for on in (True, False):
        p = MatchParams(table_plane=on, unsegmented_match=False, **only)
        m = match_candidate(f1b, f2, cand, s2, P, s1.enhanced, p, None, table.normal)
        assert m.status == "no_match"
        err = apply_homography(m.H, uv) - apply_homography(H_true, uv)
        errs[on] = float(err.norm(dim=-1).mean())
    assert errs[True] < 0.7, errs  # 0.35 px reached
    assert errs[False] > 4.0 * errs[True] and errs[False] > 1.5, errs  # 2.1 px


class TestCentroidHeight(OpTester):
    """Two-ray triangulation of matched pixels: points projected into two cameras come back
    at their height above a plane, with rays that meet (closed form)."""

    batch_dims = (None, None, None, 0, 0, None, None)

    def _setup(self, n, device, dtype):
        g = torch.Generator().manual_seed(0)
        K = torch.tensor([[250.0, 0, 87.5], [0, 250.0, 71.5], [0, 0, 1]], dtype=torch.float64)
        ang = 0.2
        R = torch.tensor(
            [[math.cos(ang), 0, math.sin(ang)], [0, 1, 0], [-math.sin(ang), 0, math.cos(ang)]],
            dtype=torch.float64,
        )
        T = se3_from_rt(R, torch.tensor([0.25, 0.02, 0.05], dtype=torch.float64))
        X = torch.rand(n, 3, generator=g, dtype=torch.float64) * 0.2 + torch.tensor(
            [-0.1, -0.1, 0.7], dtype=torch.float64
        )
        normal = torch.tensor([0.0, -0.8, -0.6], dtype=torch.float64)
        offset = 0.5
        uv1 = (X @ K.T)[:, :2] / X[:, 2:]
        X2 = (X - T[:3, 3]) @ T[:3, :3]  # view-2 frame: p1 = R p2 + t
        uv2 = (X2 @ K.T)[:, :2] / X2[:, 2:]
        conv = dict(device=device, dtype=dtype)
        return (K.to(**conv), K.to(**conv), T.to(**conv), uv1.to(**conv), uv2.to(**conv),
                normal.to(**conv), offset), X @ normal + offset  # fmt: skip

    def op(self, *a):
        return centroid_height(*a)

    def inputs(self, batch, device, dtype):
        return self._setup(batch, device, dtype)[0]

    def expected_shapes(self, batch):
        return [(batch,), (batch,)]

    def test_closed_form(self):
        args, h_true = self._setup(16, torch.device("cpu"), torch.float64)
        h, gap = centroid_height(*args)
        assert torch.allclose(h, h_true, atol=1e-9)
        assert float(gap.abs().max()) < 1e-9
        # a view-2 pixel moved 6 px across the (nearly horizontal) epipolar lines: the rays
        # pass about 6 px x 0.7 m / 250 px = 1.7 cm apart
        uv2 = args[4] + torch.tensor([0.0, 6.0], dtype=torch.float64)
        _, gap2 = centroid_height(*args[:4], uv2, *args[5:])
        assert float(gap2.min()) > 0.01

    def test_the_rays_meet_at_the_point_and_parallel_rays_nowhere(self):
        """``centroid_rays_meet`` (the step under ``centroid_height``) returns the 3D point
        both pixels see; two parallel rays (the same pixel, no baseline rotation, the cameras
        side by side) meet nowhere: NaN."""
        args, _ = self._setup(16, torch.device("cpu"), torch.float64)
        K1, K2, T, uv1, uv2 = args[:5]
        X, gap = centroid_rays_meet(K1, K2, T, uv1, uv2)
        g = torch.Generator().manual_seed(0)
        X_true = torch.rand(16, 3, generator=g, dtype=torch.float64) * 0.2 + torch.tensor(
            [-0.1, -0.1, 0.7], dtype=torch.float64
        )
        assert X.dtype == torch.float64 and X.shape == (16, 3)
        assert torch.allclose(X, X_true, atol=1e-9) and float(gap.max()) < 1e-9
        side = se3_from_rt(
            torch.eye(3, dtype=torch.float64), torch.tensor([0.1, 0.0, 0.0]).double()
        )
        Xp, gp = centroid_rays_meet(K1, K1, side, uv1[:1], uv1[:1])
        assert bool(torch.isnan(Xp).all()) and bool(torch.isnan(gp).all())


def test_a_shadow_matched_to_another_objects_shadow_is_refused():
    """Family ``plastic``, seed 508: view 1's plastic cup aligns best (ECC 0.97) with the
    shadow of the other cup in view 2; their centroid rays meet 11 cm below the table, which
    a solid standing on the table cannot give. With the test on, the cup is matched to its own
    view-2 shadow; with it off (inf), to the other one."""
    import dataclasses

    from torchrecon.sim.tof import family_scene
    from torchrecon.tof.checks import CHECK_NAMES, CheckThresholds
    from torchrecon.tof.pipeline import ToFConfig, detect

    scene, views = family_scene("plastic", 508)
    T1, T2 = robot_views(**views)
    f1, f2, P, g1, g2 = scene.render_pair(T1, T2, seed=70508)
    cfg = ToFConfig(checks=CheckThresholds(**{n: -math.inf for n in CHECK_NAMES}))
    off = dataclasses.replace(
        cfg, match=dataclasses.replace(cfg.match, max_centroid_below=math.inf)
    )
    own1, own2 = g1.object_id == 0, g2.object_id == 0

    def on_own_shadow(res) -> float:
        d = max(res.detections, key=lambda d: int((d.region & own1).sum()))
        assert d.match.status == "matched"
        return int((d.match.mask2 & own2).sum()) / int(d.match.mask2.sum())

    assert on_own_shadow(detect(f1, f2, P, off)) < 0.1  # 0.00: the other cup
    assert on_own_shadow(detect(f1, f2, P, cfg)) > 0.8  # 0.93


def test_a_patch_that_multipath_puts_behind_the_table_is_seen_in_place_on_the_table():
    """Family ``multipath``, seed 406: multipath lengthens the range of a dark patch's pixels,
    so the plane through its own median point lies behind the table and predicts it more than
    the in-place shift off (it was matched to itself 3.5 px away and called transparent). The
    table's own plane carries it to its place: seen in place, opaque."""
    import dataclasses

    from torchrecon.sim.tof import family_scene
    from torchrecon.tof.checks import CHECK_NAMES, CheckThresholds
    from torchrecon.tof.pipeline import ToFConfig, detect

    scene, views = family_scene("multipath", 406)
    T1, T2 = robot_views(**views)
    f1, f2, P, g1, _ = scene.render_pair(T1, T2, seed=70406)
    patch = 1  # the first of its two patches (the 296 px one next to the wine glass)
    assert scene.objects[patch].name == "patch"
    cfg = ToFConfig(checks=CheckThresholds(**{n: -math.inf for n in CHECK_NAMES}))
    off = dataclasses.replace(cfg, match=dataclasses.replace(cfg.match, in_place_table=False))
    own = g1.object_id == patch

    def the_patch(res):
        return max(res.detections, key=lambda d: int((d.region & own).sum()))

    d_off = the_patch(detect(f1, f2, P, off))
    assert d_off.match.status == "matched"
    assert d_off.scores_per_check["offset"].score > cfg.match.in_place_shift
    d = the_patch(detect(f1, f2, P, cfg))
    assert d.match.status == "in_place" and "table's plane" in d.match.reason
    assert d.verdict == "opaque"


def test_of_two_accepted_alignments_the_one_whose_centroid_rays_meet_wins():
    """Family ``textured``, seed 105: view 1's plastic cup aligns with ECC above ``min_ecc``
    both with its own view-2 shadow and with another region; the other region's correlation is
    higher, but the centroid rays to it pass 15 cm apart (0.7 cm to its own shadow). With
    ``centroid_gap_tie`` the alignment whose rays pass nearest wins; with 0, the best ECC."""
    import dataclasses

    from torchrecon.sim.tof import family_scene
    from torchrecon.tof.checks import CHECK_NAMES, CheckThresholds
    from torchrecon.tof.pipeline import ToFConfig, detect

    scene, views = family_scene("textured", 105)
    T1, T2 = robot_views(**views)
    f1, f2, P, g1, g2 = scene.render_pair(T1, T2, seed=70105)
    cup = 1
    assert scene.objects[cup].name == "plastic_cup"
    cfg = ToFConfig(checks=CheckThresholds(**{n: -math.inf for n in CHECK_NAMES}))
    off = dataclasses.replace(cfg, match=dataclasses.replace(cfg.match, centroid_gap_tie=0.0))
    own1, own2 = g1.object_id == cup, g2.object_id == cup

    def on_own_shadow(res) -> float:
        d = max(res.detections, key=lambda d: int((d.region & own1).sum()))
        assert d.match.status == "matched"
        return int((d.match.mask2 & own2).sum()) / int(d.match.mask2.sum())

    assert on_own_shadow(detect(f1, f2, P, off)) < 0.1
    assert on_own_shadow(detect(f1, f2, P, cfg)) > 0.8


def test_a_faint_shadow_is_aligned_on_its_outline_band():
    """Family ``plastic``, seed 202: a thin plastic cup's shadow is faint, and its inside is
    the table seen through the cup, which moves with the viewpoint: the intensity alignment
    with its own view-2 shadow stops below ``min_ecc`` and the cup has no match. Aligned on
    the band along its outline (its walls and the table just outside), what the changed
    background does not change, it is matched to its own shadow."""
    import dataclasses

    from torchrecon.sim.tof import family_scene
    from torchrecon.tof.checks import CHECK_NAMES, CheckThresholds
    from torchrecon.tof.pipeline import ToFConfig, detect

    scene, views = family_scene("plastic", 202)
    T1, T2 = robot_views(**views)
    f1, f2, P, g1, g2 = scene.render_pair(T1, T2, seed=70202)
    cfg = ToFConfig(checks=CheckThresholds(**{n: -math.inf for n in CHECK_NAMES}))
    off = dataclasses.replace(cfg, match=dataclasses.replace(cfg.match, outline_band=0))
    on = dataclasses.replace(cfg, match=dataclasses.replace(cfg.match, outline_band=5))

    def own_matches(res) -> list[float]:
        """Per transparent object, the share of its largest candidate's view-2 region on its
        own view-2 image (0 when not matched)."""
        out = []
        for i, o in enumerate(scene.objects):
            if not o.transparent:
                continue
            own1, own2 = g1.object_id == i, g2.object_id == i
            d = max(res.detections, key=lambda d: int((d.region & own1).sum()))
            ok = d.match is not None and d.match.status == "matched"
            out.append(int((d.match.mask2 & own2).sum()) / int(d.match.mask2.sum()) if ok else 0)
        return out

    before, after = own_matches(detect(f1, f2, P, off)), own_matches(detect(f1, f2, P, on))
    assert min(before) == 0.0  # the faint cup: no match
    assert min(after) > 0.8 and all(a >= b - 0.05 for a, b in zip(after, before))


def test_an_outline_band_alignment_whose_centroid_rays_pass_apart_is_refused():
    """Family ``clutter``, seed 600: a 400 px region of the table aligns on its outline band
    (ECC 0.65) with a plastic mug's view-2 shadow; its centroid rays pass 5.9 cm apart, which
    one solid seen twice does not give (0.2-1.4 cm on the cups the band recovers). With
    ``outline_max_gap`` the band alignment is refused; without it (inf), accepted."""
    import dataclasses

    from torchrecon.sim.tof import family_scene
    from torchrecon.tof.checks import CHECK_NAMES, CheckThresholds
    from torchrecon.tof.pipeline import ToFConfig, detect

    scene, views = family_scene("clutter", 600)
    T1, T2 = robot_views(**views)
    f1, f2, P, g1, _ = scene.render_pair(T1, T2, seed=70600)
    cfg = ToFConfig(checks=CheckThresholds(**{n: -math.inf for n in CHECK_NAMES}))
    match = dataclasses.replace(cfg.match, outline_band=5)
    on = dataclasses.replace(cfg, match=match)
    off = dataclasses.replace(cfg, match=dataclasses.replace(match, outline_max_gap=math.inf))
    table = (g1.object_id < 0) | (g1.object_id >= len(scene.objects))

    def band_matched_on_table(res) -> list:
        return [
            d
            for d in res.detections
            if d.match is not None
            and "outline band" in d.match.reason
            and int((d.region & table).sum()) > 0.9 * int(d.region.sum())
        ]

    assert len(band_matched_on_table(detect(f1, f2, P, off))) >= 1
    assert band_matched_on_table(detect(f1, f2, P, on)) == []


def test_one_context_for_every_candidate_gives_each_candidate_its_own_match():
    """:func:`match_context` converts view 2 once per pair; matching every view-1 candidate of a
    cluttered textured pair through one shared context gives, candidate by candidate, the match
    made without it (status, target, homography and ECC to the bit, correspondences, view-2
    region): nothing of one candidate's matching leaks into the next one's."""
    from torchrecon.sim.tof import family_scene
    from torchrecon.tof.match import match_context
    from torchrecon.tof.pipeline import load_config
    from torchrecon.tof.table import background_support, fit_table

    cfg = load_config(None)
    scene, views = family_scene("textured", 3)
    T1, T2 = robot_views(**views)
    f1, f2, P, _, _ = scene.render_pair(T1, T2, seed=70003)
    tables = [fit_table(f, cfg.table) for f in (f1, f2)]
    s1, s2 = (
        segment(f, cfg.segment, support=background_support(f, t, cfg.table), exclude=t.beyond)
        for f, t in zip((f1, f2), tables)
    )
    ignore = tuple(t.beyond | (t.height > cfg.table.object_height) for t in tables)
    assert len(s1.candidates) >= 3 and len(s2.candidates) >= 3
    ctx = match_context(f2, s2, s1.enhanced, cfg.match, ignore)
    P = P.to(torch.float64)
    n, off = tables[0].normal, tables[0].offset
    statuses = set()
    for cand in s1.candidates:
        m0 = match_candidate(f1, f2, cand, s2, P, s1.enhanced, cfg.match, ignore, n, off)
        m1 = match_candidate(
            f1, f2, cand, s2, P, s1.enhanced, cfg.match, ignore, n, off, context=ctx
        )
        statuses.add(m0.status)
        assert (m1.status, m1.target, m1.reason) == (m0.status, m0.target, m0.reason)
        assert torch.equal(m1.H, m0.H)
        assert m1.ecc == m0.ecc or (math.isnan(m1.ecc) and math.isnan(m0.ecc))
        assert torch.equal(m1.uv1, m0.uv1) and torch.equal(m1.uv2, m0.uv2)
        assert (m1.mask2 is None) == (m0.mask2 is None)
        if m0.mask2 is not None:
            assert torch.equal(m1.mask2, m0.mask2)
    assert "matched" in statuses  # the comparison covers accepted alignments


def test_matching_the_candidates_on_several_threads_gives_the_same_detections():
    """``match.workers``: the two views' tables and segmentations made on two threads and the
    view-1 candidates of a cluttered textured pair matched on three threads at once give,
    detection by detection, what one thread gives (both views' candidates and omissions, the
    verdict, stage, the match's homography and ECC to the bit, correspondences, the six scores,
    the cylinder)."""
    from dataclasses import replace

    from torchrecon.sim.tof import family_scene
    from torchrecon.tof.pipeline import detect, load_config

    cfg = load_config(None)
    scene, views = family_scene("textured", 3)
    T1, T2 = robot_views(**views)
    f1, f2, P, _, _ = scene.render_pair(T1, T2, seed=70003)
    one = replace(cfg, match=replace(cfg.match, workers=1))
    three = replace(cfg, match=replace(cfg.match, workers=3))
    r1, r3 = detect(f1, f2, P, one), detect(f1, f2, P, three)
    for s1, s3 in ((r1.segmentation1, r3.segmentation1), (r1.segmentation2, r3.segmentation2)):
        assert torch.equal(s1.enhanced, s3.enhanced) and s1.threshold == s3.threshold
        for c1, c3 in ((s1.candidates, s3.candidates), (s1.omitted, s3.omitted)):
            assert len(c1) == len(c3)
            assert all(
                torch.equal(a.mask, b.mask) and a.omitted == b.omitted for a, b in zip(c1, c3)
            )
    assert len(r1.detections) >= 3 and len(r3.detections) == len(r1.detections)
    statuses = set()
    for a, b in zip(r1.detections, r3.detections):
        statuses.add(a.match.status if a.match is not None else None)
        assert (a.verdict, a.stage) == (b.verdict, b.stage)
        assert torch.equal(a.region, b.region)
        assert (a.match is None) == (b.match is None)
        if a.match is not None:
            assert (a.match.status, a.match.target, a.match.reason) == (
                b.match.status,
                b.match.target,
                b.match.reason,
            )
            assert torch.equal(a.match.H, b.match.H)
            assert a.match.ecc == b.match.ecc or (
                math.isnan(a.match.ecc) and math.isnan(b.match.ecc)
            )
            assert torch.equal(a.match.uv1, b.match.uv1) and torch.equal(a.match.uv2, b.match.uv2)
        assert {k: v.score for k, v in a.scores_per_check.items()} == {
            k: v.score for k, v in b.scores_per_check.items()
        }
        assert (a.cylinder is None) == (b.cylinder is None)
        if a.cylinder is not None:
            assert torch.equal(a.cylinder.base, b.cylinder.base)
            assert a.cylinder.radius == b.cylinder.radius
    assert "matched" in statuses  # the comparison covers matched candidates


def test_dark_in_place_tells_a_moved_shadow_from_a_region_dark_where_it_is():
    """Closed form on a flat-fielded view 2 (the table at 1, dark regions at 0.4): a 20 x 20
    region whose view-2 image moved 12 px leaves its own place bright (share 0); a region whose
    own place in view 2 is still dark (a dark band of the table: the match landed elsewhere)
    gives 1; the pixels within ``margin`` of the matched region and those ignored are not
    tested, and too few tested pixels give NaN."""
    from torchrecon.tof.match import dark_in_place

    H, W = 60, 80
    eye = torch.eye(3, dtype=torch.float64)
    region = torch.zeros(H, W, dtype=torch.bool)
    region[20:40, 10:30] = True
    none = torch.zeros(H, W, dtype=torch.bool)
    # the shadow moved 12 px to the right: view 2 dark there only
    moved = torch.zeros(H, W, dtype=torch.bool)
    moved[20:40, 22:42] = True
    enh = torch.ones(H, W)
    enh[moved] = 0.4
    assert dark_in_place(region, moved, eye, enh, none, 0.4, 3) == 0.0
    # the region's own place stays dark, the match landed on another dark region
    far = torch.zeros(H, W, dtype=torch.bool)
    far[20:40, 55:75] = True
    enh2 = torch.ones(H, W)
    enh2[region | far] = 0.4
    assert dark_in_place(region, far, eye, enh2, none, 0.4, 3) == 1.0
    # half of its own place ignored (an object's surface), the rest still dark
    ign = torch.zeros(H, W, dtype=torch.bool)
    ign[20:40, 10:20] = True
    assert dark_in_place(region, far, eye, enh2, ign, 0.4, 3) == 1.0
    enh3 = enh2.clone()
    enh3[20:40, 10:20] = 1.0  # the ignored half bright: not counted either way
    assert dark_in_place(region, far, eye, enh3, ign, 0.4, 3) == 1.0
    # the mid-level: 0.75 for a region of mean ratio 0.5; 0.7 is dark, 0.8 is not
    enh4 = torch.ones(H, W)
    enh4[20:40, 10:20] = 0.7
    enh4[20:40, 20:30] = 0.8
    assert dark_in_place(region, far, eye, enh4, none, 0.5, 3) == 0.5
    # everything tested lies within the margin of the matched region: NaN
    assert math.isnan(dark_in_place(region, region, eye, enh2, none, 0.4, 3))


class TestStaticDark:
    """``static_dark``: dark in view 1 and dark at the same table point in view 2."""

    @staticmethod
    def _views(shift2: int):
        """View 1: a dark square (columns 10-20, rows 10-20) on a bright table; the table
        homography carries view-1 pixels 5 columns right; view 2 shows the square ``shift2``
        columns right of view 1."""
        e1 = torch.ones(40, 60)
        e1[10:21, 10:21] = 0.4
        e2 = torch.ones(40, 60)
        e2[10:21, 10 + shift2 : 21 + shift2] = 0.4
        H = torch.tensor([[1.0, 0.0, 5.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
        return e1, e2, H

    def test_a_dark_albedo_square_is_static_where_it_is(self):
        from torchrecon.tof.match import static_dark

        e1, e2, H = self._views(5)  # the square moves with the table: its albedo
        s = static_dark(e1, e2, H, 0.7)
        assert s.dtype == torch.bool and s.shape == e1.shape
        assert torch.equal(s, e1 < 0.7)

    def test_a_moving_shadow_is_static_only_where_it_overlaps_its_moved_self(self):
        from torchrecon.tof.match import static_dark

        # moved 11 columns in view 2, 6 more than the table: table column c of the square
        # (10..20) is dark in view 2 when c + 5 lies in 21..31, i.e. c in 16..20
        e1, e2, H = self._views(11)
        s = static_dark(e1, e2, H, 0.7)
        want = torch.zeros_like(s)
        want[10:21, 16:21] = True
        assert torch.equal(s, want)
        # moved farther than its width: nothing static
        e1, e2, H = self._views(5 + 11)
        assert not static_dark(e1, e2, H, 0.7).any()

    def test_pixels_carried_outside_view_2_or_onto_an_object_are_not_static(self):
        from torchrecon.tof.match import static_dark

        e1, e2, H = self._views(5)
        far = H.clone()
        far[0, 2] = 100.0
        assert not static_dark(e1, e2, far, 0.7).any()
        ignore2 = torch.zeros(40, 60, dtype=torch.bool)
        ignore2[:, 15:18] = True  # view-1 columns 10-12 land there
        s = static_dark(e1, e2, H, 0.7, ignore2)
        want = e1 < 0.7
        want[:, 10:13] = False
        assert torch.equal(s, want)

    def test_bad_level_and_shapes_say_what_was_expected(self):
        import pytest

        from torchrecon.errors import ShapeError
        from torchrecon.tof.match import static_dark

        e1, e2, H = self._views(5)
        with pytest.raises(ValueError, match=r"expected a level in \(0, 1\], found 1.5"):
            static_dark(e1, e2, H, 1.5)
        with pytest.raises(ValueError, match="expected ignore2 of enhanced2's shape"):
            static_dark(e1, e2, H, 0.7, torch.zeros(3, 3, dtype=torch.bool))
        with pytest.raises(ShapeError):
            static_dark(e1, e2, H[:2], 0.7)

    def test_a_rendered_dark_patch_is_static_at_the_table_homography(self):
        from torchrecon.tof.match import static_dark
        from torchrecon.tof.table import fit_table

        f1, f2, P, _ = _patch_pair()
        s1, s2 = segment(f1), segment(f2)
        t1 = fit_table(f1)
        H = plane_homography(f1.K, f2.K, P, t1.normal, -t1.offset * t1.normal)
        m = s1.candidates[0].mask
        level = 0.5 * (1 + s1.candidates[0].mean_ratio)
        share = float(static_dark(s1.enhanced, s2.enhanced, H, level)[m].float().mean())
        # the patch's albedo is dark wherever it is: all of it but its blurred outline
        assert share > 0.9, f"static share of the dark patch {share:.3f}"


class TestTrimmedTarget:
    """``match.trimmed_target``: a view-2 region that holds much more than the aligned
    region's image is cut to the part under that image (``MatchParams.trim_joined_target``)."""

    @staticmethod
    def _masks():
        import numpy as np

        m1 = np.zeros((40, 60), np.uint8)
        m1[10:20, 10:20] = 1  # 100 px
        m2 = np.zeros((40, 60), bool)
        m2[5:35, 5:55] = True  # 1500 px: the shadow joined to more
        H = np.eye(3)
        H[0, 2] = 3.0  # the region lands 3 px to the right in view 2
        return m1, m2, H

    def test_a_joined_region_is_cut_to_the_dilated_image_of_the_aligned_region(self):
        import cv2
        import numpy as np

        from torchrecon.tof.match import trimmed_target

        m1, m2, H = self._masks()
        p = MatchParams(trim_joined_target=1.5, template_margin=2)
        cut = trimmed_target(m2, m1, H, p, m2)
        image = np.zeros_like(m2)
        image[10:20, 13:23] = True  # m1 moved by H
        disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
        expected = m2 & (cv2.dilate(image.astype(np.uint8), disc) > 0)
        assert np.array_equal(cut, expected)
        assert cut[10:20, 13:23].all() and not cut[30, 50]
        # the 10 px square dilated by OpenCV's 5x5 disc (which lacks two pixels of each corner)
        assert int(cut.sum()) == 14 * 14 - 4 * 2

    def test_a_region_below_the_ratio_grown_from_pieces_or_with_the_setting_off_is_whole(self):
        import numpy as np

        from torchrecon.tof.match import trimmed_target

        m1, m2, H = self._masks()
        assert trimmed_target(m2, m1, H, MatchParams(), m2) is m2  # off by default
        # 1500 px is 15 times the aligned region's 100 px: below a ratio of 20 it stays whole
        p20 = MatchParams(trim_joined_target=20)
        assert np.array_equal(trimmed_target(m2, m1, H, p20, m2), m2)
        # a region grown from several view-2 candidates (a shadow in pieces) stays whole, and
        # so does a match onto view 2's image (no candidate)
        p = MatchParams(trim_joined_target=1.5)
        piece = m2.copy()
        piece[:, 30:] = False
        assert trimmed_target(m2, m1, H, p, piece) is m2
        assert trimmed_target(m2, m1, H, p, None) is m2
