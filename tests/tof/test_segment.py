"""Segmentation: dark regions of known extent, dark tables, empty images, NaN depths."""

from __future__ import annotations

import numpy as np
import torch

from torchrecon.tof.segment import SegmentParams, _split_defects, _split_region, segment
from torchrecon.tof_frame import ToFFrame

K = torch.tensor([[250.0, 0, 87.5], [0, 250.0, 71.5], [0, 0, 1]])


def _plane_frame(amplitude: torch.Tensor, depth: float = 0.9) -> ToFFrame:
    H, W = amplitude.shape
    v, u = torch.meshgrid(
        torch.arange(H, dtype=torch.float32), torch.arange(W, dtype=torch.float32), indexing="ij"
    )
    pts = torch.stack(
        [(u - 87.5) / 250 * depth, (v - 71.5) / 250 * depth, torch.full_like(u, depth)], -1
    )
    return ToFFrame(amplitude, pts[..., 2].clone(), pts, K)


def _with_dark_box(level: float, dark: float, box=(60, 40, 84, 70)):
    g = torch.Generator().manual_seed(0)
    a = torch.full((144, 176), level) * (1 + 0.01 * torch.randn(144, 176, generator=g))
    u0, v0, u1, v1 = box
    a[v0:v1, u0:u1] = dark
    truth = torch.zeros(144, 176, dtype=torch.bool)
    truth[v0:v1, u0:u1] = True
    return a, truth


def _iou(a, b):
    return float((a & b).sum()) / float((a | b).sum())


class TestSegment:
    def test_finds_a_dark_region_of_known_extent(self):
        a, truth = _with_dark_box(0.5, 0.2)
        seg = segment(_plane_frame(a))
        assert not seg.dark_background
        assert len(seg.candidates) == 1
        c = seg.candidates[0]
        assert _iou(c.mask, truth) > 0.9
        assert abs(c.centroid[0] - 71.5) < 1.0 and abs(c.centroid[1] - 54.5) < 1.0
        assert abs(c.mean_ratio - 0.4) < 0.05  # dark / background

    def test_dark_table_adaptation(self):
        a, truth = _with_dark_box(0.06, 0.03)
        seg = segment(_plane_frame(a))
        assert seg.dark_background
        assert len(seg.candidates) == 1 and _iou(seg.candidates[0].mask, truth) > 0.9

    def test_uniform_image_has_no_candidates(self):
        a, _ = _with_dark_box(0.5, 0.5)
        seg = segment(_plane_frame(a))
        assert seg.candidates == []
        assert int(seg.label_image().max()) == 0

    def test_nan_depths_are_masked(self):
        a, truth = _with_dark_box(0.5, 0.2)
        f = _plane_frame(a)
        f.depth[:, :30] = float("nan")
        f.points[:, :30] = float("nan")
        seg = segment(f)
        assert len(seg.candidates) == 1 and _iou(seg.candidates[0].mask, truth) > 0.9
        assert not bool(seg.candidates[0].mask[:, :30].any())

    def test_non_convex_region_is_omitted(self):
        a = torch.full((144, 176), 0.5)
        a[40:48, 40:100] = 0.2  # an L of two bars
        a[40:100, 40:48] = 0.2
        seg = segment(_plane_frame(a), SegmentParams(open_size=1))
        assert seg.candidates == []
        assert any(c.omitted == "convexity" for c in seg.omitted)

    def test_two_blobs_joined_by_a_bridge_are_split(self):
        a = torch.full((144, 176), 0.5)
        a[50:80, 40:64] = 0.2
        a[50:80, 90:114] = 0.2
        a[62:66, 64:90] = 0.2  # a thin bridge
        seg = segment(_plane_frame(a), SegmentParams(open_size=1))
        assert len(seg.candidates) == 2

    def test_glass_in_simulation(self, glass_pair):
        seg = segment(glass_pair["f1"])
        truth = glass_pair["g1"].object_id == 0
        best = max(_iou(c.mask, truth) for c in seg.candidates)
        assert best > 0.7

    def test_two_overlapping_objects_are_cut_between_their_concavities(self):
        # two upright "glasses" side by side, one standing further back (staggered in v): the
        # union has no valley in its row/column histograms, only two concavities where the
        # outlines meet
        left = np.zeros((144, 176), bool)
        left[40:90, 44:66] = True
        right = np.zeros((144, 176), bool)
        right[55:100, 66:88] = True
        union = left | right
        p = SegmentParams()
        assert len(_split_region(union, p)) == 1  # no histogram valley
        pieces = _split_defects(union, p)
        assert len(pieces) == 2
        ious = sorted(
            max(_iou(torch.from_numpy(q), torch.from_numpy(t)) for q in pieces)
            for t in (left, right)
        )
        assert ious[0] > 0.9
        assert sum(int(q.sum()) for q in pieces) == int(union.sum())
        assert len(_split_defects(union, SegmentParams(defect_depth=0.0))) == 1

    def test_convex_or_stubbed_region_is_not_cut(self):
        v, u = np.mgrid[0:144, 0:176]
        ellipse = ((u - 88) / 14.0) ** 2 + ((v - 70) / 30.0) ** 2 <= 1
        assert len(_split_defects(ellipse, SegmentParams())) == 1
        stub = np.zeros((144, 176), bool)
        stub[50:80, 40:64] = True
        stub[62:66, 64:78] = True  # a short stub: trimming it is not a split
        assert len(_split_defects(stub, SegmentParams())) == 1


def test_a_region_joined_to_what_the_coarse_level_does_not_see_keeps_its_confirmed_part():
    """A dark box joined to a fine mesh of faint dark lines (the darker squares or grain of a
    textured table) forms one level-0 region the coarse level confirms for a third only: the
    former rule dropped the whole region (the box with it); now the confirmed part is kept."""
    a = torch.full((144, 176), 0.5)
    mesh = torch.zeros(144, 176, dtype=torch.bool)
    for v in range(40, 104, 8):
        mesh[v : v + 2, 30:150] = True
    for u in range(30, 150, 8):
        mesh[40:104, u : u + 2] = True
    a[mesh] = 0.35
    box = torch.zeros_like(mesh)
    box[56:86, 70:94] = True
    a[box] = 0.2
    former = segment(_plane_frame(a), SegmentParams(open_size=1, pyramid_trim=False))
    assert former.candidates == []
    seg = segment(_plane_frame(a), SegmentParams(open_size=1))
    assert len(seg.candidates) == 1
    c = seg.candidates[0].mask
    assert float((c & box).sum()) / float(box.sum()) > 0.95
    assert _iou(c, box) > 0.65  # the box and the mesh lines within 2 px of it


def test_a_large_dark_table_region_is_thresholded_again_and_keeps_its_shadows():
    """On a dark table (family ``multipath``, seed 303) the table's shading joins the shadows of
    three plastic mugs into one region above a quarter of the image, omitted as ``large``;
    thresholded again at its own level, each mug's shadow is a candidate of its own."""
    import dataclasses

    from torchrecon.sim.tof import family_scene, robot_views
    from torchrecon.tof.pipeline import ToFConfig
    from torchrecon.tof.table import background_support, fit_table

    scene, views = family_scene("multipath", 303)
    T1, _ = robot_views(**views)
    f1, g1 = scene.render(T1, seed=70303)
    cfg = ToFConfig()
    table = fit_table(f1, cfg.table)
    support = background_support(f1, table, cfg.table)
    mugs = [g1.object_id == i for i, o in enumerate(scene.objects) if o.transparent]
    assert len(mugs) == 3

    def covered(seg):
        return [
            any(int((c.mask & m).sum()) >= 0.5 * int(c.mask.sum()) for c in seg.candidates)
            for m in mugs
            if int(m.sum()) >= cfg.segment.min_area
        ]

    off = segment(
        f1,
        dataclasses.replace(cfg.segment, large_reseed=False),
        support=support,
        exclude=table.beyond,
    )
    assert any(c.omitted == "large" for c in off.omitted)
    assert not any(covered(off))
    on = segment(f1, cfg.segment, support=support, exclude=table.beyond)
    assert on.dark_background
    assert covered(on) and all(covered(on))
