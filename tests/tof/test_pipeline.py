"""Pipeline: bad inputs give one clear line or an explicit verdict, never a crash."""

from __future__ import annotations

import json
import math

import pytest
import torch

from torchrecon.errors import CalibrationError, FormatError, ShapeError
from torchrecon.geometry.transforms import se3_from_rt
from torchrecon.tof.pipeline import STAGES, ToFConfig, default_config_path, detect, load_config
from torchrecon.tof_frame import ToFFrame


class TestBadInput:
    def test_frames_of_different_sizes(self, empty_pair):
        f1, f2, P = empty_pair
        small = ToFFrame(f2.amplitude[:100], f2.depth[:100], f2.points[:100], f2.K)
        with pytest.raises(
            ShapeError, match=r"expected view 2 of the size of view 1 \(176x144\), found 176x100"
        ):
            detect(f1, small, P)

    def test_pose_not_rigid(self, empty_pair):
        f1, f2, P = empty_pair
        bad = P.clone()
        bad[:3, :3] *= 1.1
        with pytest.raises(CalibrationError, match="expected a rigid transform"):
            detect(f1, f2, bad)

    def test_pose_with_nan(self, empty_pair):
        f1, f2, P = empty_pair
        bad = P.clone()
        bad[0, 3] = float("nan")
        with pytest.raises(CalibrationError, match="finite"):
            detect(f1, f2, bad)

    def test_no_candidates_is_an_empty_valid_result(self, empty_pair):
        f1, f2, P = empty_pair
        res = detect(f1, f2, P)
        assert res.detections == []
        doc = json.loads(res.to_json())
        assert doc["detections"] == [] and doc["stage_counts"] == {s: 0 for s in STAGES}

    def test_nan_depths_are_masked(self, glass_pair):
        f1 = glass_pair["f1"]
        depth, pts = f1.depth.clone(), f1.points.clone()
        g = torch.Generator().manual_seed(0)
        holes = torch.rand(depth.shape, generator=g) < 0.1
        depth[holes] = float("nan")
        pts[holes] = float("nan")
        holey = ToFFrame(f1.amplitude, depth, pts, f1.K)
        res = detect(holey, glass_pair["f2"], glass_pair["P"])
        assert len(res.detections) >= 1
        for d in res.detections:
            assert bool(torch.isfinite(d.points).all())

    def test_candidate_left_the_view(self, glass_pair):
        # a pose that turns the camera 70 degrees: every candidate is predicted outside view 2
        c, s = 0.342, 0.940
        R = torch.tensor([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]], dtype=torch.float64)
        P = glass_pair["P"].to(torch.float64) @ se3_from_rt(R, torch.zeros(3, dtype=torch.float64))
        # such a pose does not carry view 2's table onto view 1's: refused by default, in one
        # line saying by how much ...
        with pytest.raises(CalibrationError, match=r"table plane.*deg and .* cm apart"):
            detect(glass_pair["f1"], glass_pair["f2"], P)
        # ... and, with that test switched off, every candidate is predicted outside view 2
        cfg = ToFConfig()
        cfg.table.pose_angle, cfg.table.pose_distance = 180.0, 100.0
        res = detect(glass_pair["f1"], glass_pair["f2"], P, cfg)
        assert res.detections and all(d.verdict == "left_view" for d in res.detections)
        assert all(d.to_dict()["match"]["status"] == "left_view" for d in res.detections)

    def test_bad_config(self, tmp_path):
        p = tmp_path / "c.yaml"
        p.write_text("checks: {offset: 3.0, twirl: 2.0}\n")
        with pytest.raises(FormatError, match="unknown threshold"):
            load_config(p)

    @pytest.mark.parametrize(
        ("section", "bad"),
        [
            ("reconstruct", "max_static_share: 1.5"),
            ("reconstruct", "static_level: 0.0"),
            ("reconstruct", "min_static_depth: -0.001"),
            ("match", "low_overlap_max_gap: -0.01"),
            ("match", "min_overlap_low: 1.5"),
            ("match", "min_overlap_low: -0.1"),
        ],
    )
    def test_bad_bounded_setting(self, tmp_path, section, bad):
        p = tmp_path / "c.yaml"
        p.write_text(f"{section}: {{{bad}}}\n")
        with pytest.raises(FormatError, match=bad.split(":")[0]) as e:
            load_config(p)
        assert "c.yaml" in str(e.value) and "\n" not in str(e.value)

    def test_config_round_trip(self, tmp_path):
        import yaml

        cfg = ToFConfig()
        p = tmp_path / "c.yaml"
        p.write_text(yaml.safe_dump(cfg.to_dict()))
        assert load_config(p).checks == cfg.checks


class TestViewTwoParts:
    """A region holding two glasses one behind the other, which view 2 sees apart."""

    def test_cylinders_closer_than_a_radius_are_one_object(self):
        from torchrecon.tof.pipeline import _groups
        from torchrecon.tof.reconstruct import Cylinder

        def cyl(x: float, y: float, r: float = 0.04) -> Cylinder:
            base = torch.tensor([x, y, 0.0], dtype=torch.float64)
            up = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
            return Cylinder(base + 0.05 * up, base, up, r, 0.1, 0.0)

        # 3 cm apart (less than the 4 cm radius): one object; the third is 9 cm away; a height
        # difference along the axis does not count
        c = [cyl(0.0, 0.0), cyl(0.03, 0.0), cyl(0.0, 0.09), None]
        assert sorted(map(sorted, _groups(c))) == [[0, 1], [2], [3]]
        lifted = Cylinder(
            c[0].center + 0.5 * c[0].axis, c[0].base + 0.5 * c[0].axis, c[0].axis, 0.04, 0.1, 0.0
        )
        assert sorted(map(sorted, _groups([c[0], lifted]))) == [[0, 1]]
        assert sorted(map(sorted, _groups([cyl(0.0, 0.0, 0.02), cyl(0.03, 0.0, 0.02)]))) == [
            [0],
            [1],
        ]

    def test_two_wine_glasses_in_one_region_are_found_apart(self):
        """Family ``dark``, seed 109: two wine glasses one behind the other form one view-1
        region (no concavity between them), which view 2 segments in two. Split along view
        2's candidates, each glass has a transparent detection of its own; with the split off,
        the back glass has none. The detections stay one per view-1 candidate."""
        import dataclasses

        from torchrecon.sim.tof import family_scene, robot_views

        scene, views = family_scene("dark", 109)
        T1, T2 = robot_views(**views)
        f1, f2, P, g1, _ = scene.render_pair(T1, T2, seed=70109)
        cfg = load_config(default_config_path())
        off = dataclasses.replace(cfg, match=dataclasses.replace(cfg.match, split_by_view2=False))
        glasses = [i for i, o in enumerate(scene.objects) if o.name == "wine_glass"]
        assert len(glasses) >= 2

        def found(res, i):
            own = g1.object_id == i
            return any(
                d.verdict == "transparent"
                and int((d.region & own).sum()) >= 0.6 * int(d.region.sum())
                for d in res.detections
            )

        res = detect(f1, f2, P, cfg)
        assert len(res.detections) == len(res.segmentation1.candidates)
        for d, c in zip(res.detections, res.segmentation1.candidates):
            assert torch.equal(d.region, c.mask)
        n_on = sum(found(res, i) for i in glasses)
        n_off = sum(found(detect(f1, f2, P, off), i) for i in glasses)
        assert n_on == n_off + 1 and n_on >= 2
        assert any("view 2 sees apart" in d.match.reason for d in res.detections if d.match)


def test_a_match_whose_centroid_rays_meet_above_the_cylinder_is_refused():
    """Family ``plastic``, seed 500: a table region at the image's top border, on no object,
    is aligned onto the shadow of the cup below it in view 2 (38 px from its prediction) and
    passes the gate. The rays of its centroid and of its image meet 15 cm above the top of the
    cylinder fitted to both shadows, which one solid seen twice cannot give (its centroid
    rays meet inside it): refused as a mismatch. The cup itself, whose centroid rays meet
    below its cylinder's top, is found with and without the test."""
    import dataclasses
    import math

    from torchrecon.sim.tof import family_scene, robot_views

    scene, views = family_scene("plastic", 500)
    T1, T2 = robot_views(**views)
    f1, f2, P, g1, _ = scene.render_pair(T1, T2, seed=70500)
    # the albedo refusal refuses this region too (its albedo 1.0 times the table's around it)
    cfg = _albedo_off(load_config(default_config_path()))
    off = dataclasses.replace(
        cfg, reconstruct=dataclasses.replace(cfg.reconstruct, max_centroid_above_top=math.inf)
    )
    on_objects = g1.object_id >= 0

    def background(res) -> list:
        return [
            d
            for d in res.detections
            if int((d.region & on_objects).sum()) < 0.3 * int(d.region.sum())
        ]

    def cups_found(res) -> int:
        return sum(
            any(
                d.verdict == "transparent"
                and int((d.region & (g1.object_id == i)).sum()) >= 0.6 * int(d.region.sum())
                for d in res.detections
            )
            for i, o in enumerate(scene.objects)
            if getattr(o, "transparent", True) and o.name in ("plastic_cup", "plastic_mug")
        )

    res_off, res_on = detect(f1, f2, P, off), detect(f1, f2, P, cfg)
    bg_off = [d for d in background(res_off) if d.verdict == "transparent"]
    assert len(bg_off) == 1 and bg_off[0].centroid_above_top > 0.1  # 0.156 m
    bg_on = background(res_on)
    assert all(d.verdict != "transparent" for d in bg_on)
    refused = [d for d in bg_on if "above the top of the fitted cylinder" in d.match.reason]
    assert len(refused) == 1 and refused[0].verdict == "no_match"
    assert cups_found(res_on) == cups_found(res_off) >= 1
    found = [d for d in res_on.detections if d.verdict == "transparent"]
    assert found and all(d.centroid_above_top <= 0.06 for d in found)
    assert all(d.to_dict()["centroid_above_top_m"] is not None for d in found)


def test_a_region_the_frame_cuts_that_needs_the_widest_cylinder_is_refused():
    """Family ``multipath``, seed 709: the dark band along the table's far edge, joined to a
    wine glass's top and cut by the image's right border, is on no object; it aligns with the
    glass's view-2 shadow and passes the gate, and the cylinder that best explains both its
    shadows is the widest searched (7 cm). Its outline is partly the frame's, and no cylinder
    of the searched radii explains it: refused. Both glasses are found with and without the
    rule."""
    import dataclasses

    from torchrecon.sim.tof import family_scene, robot_views

    scene, views = family_scene("multipath", 709)
    T1, T2 = robot_views(**views)
    f1, f2, P, g1, _ = scene.render_pair(T1, T2, seed=70709)
    cfg = load_config(default_config_path())
    off = dataclasses.replace(
        cfg,
        reconstruct=dataclasses.replace(cfg.reconstruct, refuse_framed_at_radius_bound=False),
    )
    on_objects = (g1.object_id >= 0) & (g1.object_id < len(scene.objects))
    W = f1.width

    def background(res) -> list:
        return [
            d
            for d in res.detections
            if int((d.region & on_objects).sum()) < 0.3 * int(d.region.sum())
        ]

    def glasses_found(res) -> int:
        return sum(
            any(
                d.verdict == "transparent"
                and int((d.region & (g1.object_id == i)).sum()) >= 0.5 * int(d.region.sum())
                for d in res.detections
            )
            for i in range(len(scene.objects))
        )

    res_off, res_on = detect(f1, f2, P, off), detect(f1, f2, P, cfg)
    bg_off = [d for d in background(res_off) if d.verdict == "transparent"]
    assert len(bg_off) == 1
    assert bg_off[0].cylinder.radius >= cfg.reconstruct.radius_range[1] - 1e-9
    assert bool(bg_off[0].region[:, W - 1].any())  # the frame cuts it
    assert all(d.verdict != "transparent" for d in background(res_on))
    assert any("image border cuts" in d.match.reason for d in background(res_on))
    assert glasses_found(res_on) == glasses_found(res_off) == 2


def _family_pair(family: str, seed: int):
    """A benchmark scene of ``torchrecon.sim.tof.FAMILIES`` rendered as tools/bench_tof.py does
    (noise seed = seed + 70000), with the shipped configuration."""
    from torchrecon.sim.tof import family_scene, robot_views

    scene, views = family_scene(family, seed)
    T1, T2 = robot_views(**views)
    f1, f2, P, g1, g2 = scene.render_pair(T1, T2, seed=70000 + seed)
    return scene, f1, f2, P, g1, g2, load_config(default_config_path())


def _albedo_off(cfg):
    """``cfg`` without the albedo refusal (``reconstruct.max_albedo_ratio``, shipped since it
    was measured), for the tests of another refusal of a region it refuses too."""
    import dataclasses

    return dataclasses.replace(
        cfg, reconstruct=dataclasses.replace(cfg.reconstruct, max_albedo_ratio=math.inf)
    )


def _found(res, scene, g1, kinds=None) -> set[int]:
    """The transparent objects (indices) one of whose regions, mostly on them, is classified
    transparent."""
    out = set()
    for i, o in enumerate(scene.objects):
        if not o.transparent or (kinds and o.name not in kinds):
            continue
        own = g1.object_id == i
        if any(
            d.verdict == "transparent" and int((d.region & own).sum()) >= 0.5 * int(d.region.sum())
            for d in res.detections
        ):
            out.add(i)
    return out


def _on_nothing_transparent(res, scene, g1) -> list:
    """Detections classified transparent with less than 30 % of their region on a transparent
    object (on the background, a patch or an opaque object)."""
    on_t = torch.zeros_like(g1.object_id, dtype=torch.bool)
    for i, o in enumerate(scene.objects):
        if o.transparent:
            on_t |= g1.object_id == i
    return [
        d
        for d in res.detections
        if d.verdict == "transparent" and int((d.region & on_t).sum()) < 0.3 * int(d.region.sum())
    ]


def test_the_twist_bound_about_the_table_normal_keeps_a_glass_whose_3d_twist_is_a_half_turn():
    """Family ``dark``, seed 108: a glass's shadow, correctly matched (gate probability 0.95),
    has a 3D twist of 174 degrees (above the 60-degree bound: a mismatch) but turns 15
    degrees about the table's normal; its correspondences are flat (smallest singular value
    of their cross-covariance 0.2 mm^2 against 632 and 5578), so the 3D rotation is a
    half-turn about an axis in the table plane. With the bound tested about the normal
    (``checks.twist_max_about_normal``) both glasses are found, without it one."""
    import dataclasses

    scene, f1, f2, P, g1, _, cfg = _family_pair("dark", 108)
    assert cfg.checks.twist_max_about_normal
    off = dataclasses.replace(
        cfg, checks=dataclasses.replace(cfg.checks, twist_max_about_normal=False)
    )
    res_on, res_off = detect(f1, f2, P, cfg), detect(f1, f2, P, off)
    assert len(_found(res_on, scene, g1)) == 2
    assert len(_found(res_off, scene, g1)) == 1
    got = [d for d in res_on.detections if d.verdict == "transparent" and d.scores_per_check]
    tw = max(got, key=lambda d: d.scores_per_check["twist"].score).scores_per_check["twist"]
    assert tw.score > cfg.checks.twist_max > tw.bound_score
    assert _on_nothing_transparent(res_on, scene, g1) == []


def test_a_view_2_region_standing_above_the_table_is_no_shadows_match():
    """Family ``edge``, seed 311: a wine glass's region is aligned (ECC above ``min_ecc``)
    onto a view-2 region whose median point stands 9 cm above view 2's table, a thermos's
    own surface, not a shadow (a shadow reports the table behind the glass, in view 2 as in
    view 1). With ``match.view2_on_table`` (opt-in: on the seen seed sets it also let a patch
    and a box of ``textured`` 700 match elsewhere, and lost a wine glass of ``clutter`` 702)
    such view-2 regions are omitted before
    matching (reason ``above_table``) and no match lands on one; without it one does."""
    import dataclasses

    from torchrecon.tof.table import fit_table

    scene, f1, f2, P, g1, g2, off = _family_pair("edge", 311)
    assert not off.match.view2_on_table
    cfg = dataclasses.replace(off, match=dataclasses.replace(off.match, view2_on_table=True))
    table2 = fit_table(f2, cfg.table)

    def raised_targets(res) -> list[float]:
        out = []
        for d in res.detections:
            if d.match is None or d.match.status != "matched":
                continue
            h = table2.height[d.match.mask2 & f2.valid]
            h = h[torch.isfinite(h)]
            if h.numel() and float(h.median()) > cfg.table.max_shadow_height:
                out.append(float(h.median()))
        return out

    res_on, res_off = detect(f1, f2, P, cfg), detect(f1, f2, P, off)
    assert raised_targets(res_on) == []
    assert len(raised_targets(res_off)) >= 1 and max(raised_targets(res_off)) > 0.05
    assert any(c.omitted == "above_table" for c in res_on.segmentation2.omitted)
    assert _found(res_on, scene, g1) >= _found(res_off, scene, g1) - {
        i for i, o in enumerate(scene.objects) if o.name == "wine_glass"
    }
    assert _on_nothing_transparent(res_on, scene, g1) == []


def test_a_detection_standing_above_the_table_away_from_its_edge_is_refused():
    """Family ``plastic``, seed 202: a 149 px piece of a box's foot, matched onto a mug's
    view-2 shadow, passes the gate (its twist about the table's normal is 2 degrees); its
    median point stands 1.5 cm above the table and its outline nowhere touches the table's
    edge, where a shadow's points report the table behind the glass, on the plane or behind
    it (the 708 correctly matched shadows accepted on the seen seed sets: 99 % below 0.42 cm,
    at most 0.89 cm away from the table's edge). With ``reconstruct.max_detection_height`` =
    1 cm it is refused; both plastic objects are found with and without the test."""
    import dataclasses
    import math

    scene, f1, f2, P, g1, _, cfg = _family_pair("plastic", 202)
    assert cfg.reconstruct.max_detection_height == pytest.approx(0.01)
    off = dataclasses.replace(
        cfg, reconstruct=dataclasses.replace(cfg.reconstruct, max_detection_height=math.inf)
    )
    res_on, res_off = detect(f1, f2, P, cfg), detect(f1, f2, P, off)
    box = next(i for i, o in enumerate(scene.objects) if o.name == "box")
    on_box = [
        d
        for d in res_off.detections
        if d.verdict == "transparent"
        and int((d.region & (g1.object_id == box)).sum()) >= 0.3 * int(d.region.sum())
    ]
    assert len(on_box) == 1
    assert not any(
        d.verdict == "transparent"
        and int((d.region & (g1.object_id == box)).sum()) >= 0.3 * int(d.region.sum())
        for d in res_on.detections
    )
    assert any("away from its edge" in d.match.reason for d in res_on.detections if d.match)
    assert len(_found(res_on, scene, g1)) == len(_found(res_off, scene, g1)) == 2


def test_a_region_along_the_table_edge_that_needs_the_widest_cylinder_is_refused():
    """Family ``multipath``, seed 805: the dark band along the far edge of a dark table, joined
    to a plastic cup's top (28 % of its 1143 px on the cup), aligns onto the cup's view-2
    region and passes the gate; 31 % of its outline runs along the table's edge and the
    cylinder that best explains both its shadows is the widest searched (7 cm): refused
    with ``reconstruct.refuse_table_edge_at_radius_bound`` = 0.25 (opt-in: on the fit seeds
    it also refuses a plastic cup of ``multipath`` 10, 41 % of its outline on the edge). The
    mug and the cup are found with and without the rule (the mug's region needs the widest
    cylinder too, 18 % of its outline on the edge)."""
    import dataclasses

    scene, f1, f2, P, g1, _, off = _family_pair("multipath", 805)
    off = _albedo_off(off)  # which refuses this band too (albedo 1.07 times the table's)
    assert off.reconstruct.refuse_table_edge_at_radius_bound == 1.0
    cfg = dataclasses.replace(
        off,
        reconstruct=dataclasses.replace(off.reconstruct, refuse_table_edge_at_radius_bound=0.25),
    )
    res_on, res_off = detect(f1, f2, P, cfg), detect(f1, f2, P, off)
    bg_off = _on_nothing_transparent(res_off, scene, g1)
    assert len(bg_off) == 1
    assert bg_off[0].cylinder.radius >= cfg.reconstruct.radius_range[1] - 1e-9
    assert _on_nothing_transparent(res_on, scene, g1) == []
    assert any("table's edge" in d.match.reason for d in res_on.detections if d.match)
    assert len(_found(res_on, scene, g1)) == len(_found(res_off, scene, g1)) == 2


def test_the_table_edge_fraction_of_a_region_is_the_share_of_its_outline_there():
    from torchrecon.tof.pipeline import table_edge_fraction

    beyond = torch.zeros(144, 176, dtype=torch.bool)
    beyond[:40] = True  # the table ends at row 40
    m = torch.zeros(144, 176, dtype=torch.bool)
    m[40:60, 50:70] = True  # 20 x 20: its top row borders the region beyond
    assert table_edge_fraction(m, beyond) == pytest.approx(20 / 76)
    m2 = torch.zeros_like(m)
    m2[80:100, 50:70] = True
    assert table_edge_fraction(m2, beyond) == 0.0
    assert table_edge_fraction(torch.zeros_like(m), beyond) == 0.0


def test_a_pair_frame_holds_the_frames_valid_mask_computed_once(glass_pair):
    """``detect`` reads each frame's valid mask once per pair (``_pair_frame``): the same mask
    as the frame's own, for a frame with invalid pixels; the same tensors, not copies."""
    from torchrecon.tof.pipeline import _pair_frame

    f = glass_pair["f1"]
    depth = f.depth.clone()
    depth[10:20, 30:60] = float("nan")
    depth[0, :5] = -1.0
    g = ToFFrame(f.amplitude, depth, f.points, f.K, dict(f.meta))
    pf = _pair_frame(g)
    assert torch.equal(pf.valid, g.valid) and not bool(pf.valid[10:20, 30:60].any())
    assert pf.valid is pf.valid  # computed once
    assert pf.points is g.points and pf.depth is g.depth and pf.K is g.K


def _bound_refusals(cfg, on: bool, min_probability: float = 0.1):
    """``cfg`` with the gate's bar at ``min_probability`` (standing in for a gate trained without
    the scene's family, which gives these regions 0.52-0.54) and the two bound refusals
    ``refuse_framed_at_height_bound`` and ``refuse_part_at_radius_bound`` on or off."""
    import dataclasses

    return dataclasses.replace(
        cfg,
        classify=dataclasses.replace(cfg.classify, min_probability=min_probability),
        reconstruct=dataclasses.replace(
            cfg.reconstruct, refuse_framed_at_height_bound=on, refuse_part_at_radius_bound=on
        ),
    )


def test_a_region_the_frame_cuts_that_needs_the_lowest_cylinder_is_refused():
    """Family ``clutter``, seed 910: a background region touching an object and cut by the
    image's right border aligns into view 2 and passes the gate at a lowered bar (0.15; the
    gate trained without ``clutter`` gives it 0.54); the cylinder that best explains both its
    shadows is the lowest searched (3 cm): held by the search's bound, not by a solid.
    ``refuse_framed_at_height_bound`` refuses it; the glass is found either way."""
    scene, f1, f2, P, g1, _, cfg = _family_pair("clutter", 910)
    cfg = _albedo_off(cfg)  # which refuses this region too
    res_off = detect(f1, f2, P, _bound_refusals(cfg, False))
    res_on = detect(f1, f2, P, _bound_refusals(cfg, True))
    bg_off = _on_nothing_transparent(res_off, scene, g1)
    assert len(bg_off) == 1
    assert bg_off[0].cylinder.height <= cfg.reconstruct.height_range[0] + 1e-6
    assert _on_nothing_transparent(res_on, scene, g1) == []
    assert any("lowest height searched" in d.match.reason for d in res_on.detections if d.match)
    assert len(_found(res_on, scene, g1)) == len(_found(res_off, scene, g1)) >= 1


def test_a_part_of_a_region_view_2_sees_apart_that_needs_the_widest_cylinder_is_refused():
    """Family ``multipath``, seed 903: a background region 3.4 cm from the nearest object is one
    of two parts of a region that view 2 sees apart (``split_by_view2``); it passes the gate at
    a lowered bar (0.23; the gate trained without ``multipath`` gives it 0.52) and its cylinder
    is the widest searched (7 cm). The cut along view 2's pieces is its outline there, not a
    silhouette: ``refuse_part_at_radius_bound`` refuses it; the glasses are found either way."""
    scene, f1, f2, P, g1, _, cfg = _family_pair("multipath", 903)
    res_off = detect(f1, f2, P, _bound_refusals(cfg, False))
    res_on = detect(f1, f2, P, _bound_refusals(cfg, True))
    bg_off = _on_nothing_transparent(res_off, scene, g1)
    assert len(bg_off) == 1
    assert bg_off[0].cylinder.radius >= cfg.reconstruct.radius_range[1] - 1e-9
    assert "view 2 sees apart" in bg_off[0].match.reason
    assert _on_nothing_transparent(res_on, scene, g1) == []
    assert any("view 2 sees apart whose" in d.match.reason for d in res_on.detections if d.match)
    assert len(_found(res_on, scene, g1)) == len(_found(res_off, scene, g1)) >= 2


def _with(cfg, ecc_epsilon: float = 1e-3, **reconstruct):
    """``cfg`` with the ECC's convergence threshold and reconstruction settings replaced."""
    import dataclasses

    return dataclasses.replace(
        cfg,
        match=dataclasses.replace(cfg.match, ecc_epsilon=ecc_epsilon),
        reconstruct=dataclasses.replace(cfg.reconstruct, **reconstruct),
    )


def test_height_standard_errors_in_closed_form():
    """Heights spread evenly over [m - s, m + s]: the 10th-90th percentile spread is 1.6 s,
    so the standard error of the median is 1.2533 (1.6 s / 2.563) / sqrt(N)."""
    from torchrecon.tof.pipeline import height_standard_errors

    n, m, s = 101, 0.004, 0.01
    h = torch.linspace(m - s, m + s, n, dtype=torch.float64)
    se = 1.2533 * 1.6 * s / 2.563 / n**0.5
    assert height_standard_errors(h) == pytest.approx(m / se, rel=1e-9)
    assert height_standard_errors(-h) == pytest.approx(-m / se, rel=1e-9)
    assert height_standard_errors(torch.full((10,), 0.002)) == float("inf")
    assert height_standard_errors(torch.zeros(10)) == 0.0
    assert height_standard_errors(torch.tensor([0.1, 0.2])) != height_standard_errors(
        torch.tensor([0.1, 0.2])
    )  # NaN: fewer than 3 heights


def test_a_detection_standing_standard_errors_above_the_table_is_refused():
    """Family ``textured``, seed 607 (two boxes, no glass), with ``match.ecc_epsilon`` 1e-3: a
    72 px region at a box's foot is matched onto the table in view 2 and passes the gate (0.47);
    its points' median stands 0.90 cm above the table (under the 1 cm of
    ``max_detection_height``) and 6.9 standard errors of that median (spread 2.2 cm, 72
    points): ``max_detection_height_se`` 6 refuses it. Without it the box is called
    transparent."""
    scene, f1, f2, P, g1, _, cfg = _family_pair("textured", 607)
    res_off = detect(f1, f2, P, _with(cfg, max_detection_height_se=float("inf")))
    res_on = detect(f1, f2, P, _with(cfg, max_detection_height_se=6.0))
    assert len(_on_nothing_transparent(res_off, scene, g1)) == 1
    assert _on_nothing_transparent(res_on, scene, g1) == []
    why = [
        d.match.reason for d in res_on.detections if d.match and "standard errors" in d.match.reason
    ]
    assert len(why) == 1 and "6.9 standard errors" in why[0]


def test_a_glass_whose_shadow_stands_a_little_above_the_table_is_kept():
    """Family ``textured``, seed 500, with ``match.ecc_epsilon`` 1e-3: a glass found by one
    region whose points' median stands 0.12 cm above the table, 4.5 standard errors of that
    median (the highest of the objects found by a single region on the seen sets): found with
    ``max_detection_height_se`` 6 as without it."""
    scene, f1, f2, P, g1, _, cfg = _family_pair("textured", 500)
    res_off = detect(f1, f2, P, _with(cfg, max_detection_height_se=float("inf")))
    res_on = detect(f1, f2, P, _with(cfg, max_detection_height_se=6.0))
    found = _found(res_off, scene, g1)
    assert len(found) >= 1 and _found(res_on, scene, g1) == found
    assert not any(d.match and "standard errors" in d.match.reason for d in res_on.detections)


def test_claimed_twice_refuses_the_second_report_of_one_solid():
    """Three detections on view-2 candidate 0 and one on candidate 1: the best ranked on 0
    is kept, the one whose axis lies within the larger radius of it is refused, the one 20 cm
    away is kept; alone on its candidate, or with no target, a detection is kept."""
    from torchrecon.tof.pipeline import claimed_twice

    z = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)

    def b(x):
        return torch.tensor([x, 0.0, 0.0], dtype=torch.float64)

    targets = [0, 0, 0, 1, None]
    bases = [b(0.0), b(0.03), b(0.2), b(0.0), b(0.0)]
    radii = [0.04, 0.035, 0.04, 0.04, 0.04]
    rank = [(0.99, 900.0), (0.65, 80.0), (0.5, 300.0), (0.1, 50.0), (0.0, 10.0)]
    assert claimed_twice(targets, bases, [z] * 5, radii, rank) == {1}
    # a tie in probability goes to the larger region
    rank2 = [(0.9, 100.0), (0.9, 200.0), (0.5, 300.0), (0.1, 50.0), (0.0, 10.0)]
    assert claimed_twice(targets, bases, [z] * 5, radii, rank2) == {0}


def test_a_second_region_reporting_the_solid_of_a_view_2_shadow_is_refused():
    """Family ``plastic``, seed 1210, with ``match.ecc_epsilon`` 1e-3: an 80 px region at a
    thermos's foot and the plastic cup's shadow are both matched onto the cup's view-2
    shadow; the thermos region passes the gate (0.65, the cup's 0.99) and its cylinder stands
    3.3 cm from the cup's (radii 4.9 and 4.1 cm): the same solid reported twice.
    ``one_solid_per_view2_region`` refuses the thermos region; the cup is found either way."""
    scene, f1, f2, P, g1, _, cfg = _family_pair("plastic", 1210)
    res_off = detect(f1, f2, P, _with(cfg, one_solid_per_view2_region=False))
    res_on = detect(f1, f2, P, _with(cfg, one_solid_per_view2_region=True))
    assert len(_on_nothing_transparent(res_off, scene, g1)) == 1
    assert _on_nothing_transparent(res_on, scene, g1) == []
    assert any("one solid, reported once" in d.match.reason for d in res_on.detections if d.match)
    assert _found(res_on, scene, g1) == _found(res_off, scene, g1) != set()


def test_two_solids_on_one_view_2_shadow_are_both_kept():
    """Family ``clutter``, seed 510, with ``match.ecc_epsilon`` 1e-3: two glasses' regions are
    matched onto one view-2 candidate, their cylinders 24 cm apart (not one solid):
    ``one_solid_per_view2_region`` keeps both, the objects found are the same."""
    scene, f1, f2, P, g1, _, cfg = _family_pair("clutter", 510)
    res_off = detect(f1, f2, P, _with(cfg, one_solid_per_view2_region=False))
    res_on = detect(f1, f2, P, _with(cfg, one_solid_per_view2_region=True))
    tr = [d for d in res_off.transparent if d.match.target is not None]
    targets = [d.match.target for d in tr]
    assert len(targets) > len(set(targets))  # two detections share a view-2 candidate
    assert len(_found(res_off, scene, g1)) >= 2
    assert _found(res_on, scene, g1) == _found(res_off, scene, g1)
    assert len(res_on.transparent) == len(res_off.transparent)


def test_a_shadow_aligned_at_a_low_correlation_whose_centroid_rays_meet_is_matched():
    """Family ``dark``, seed 1 (a fit seed): a glass's 609 px shadow whose best intensity
    alignment reaches ECC 0.43 (below ``min_ecc`` 0.5) has no match in view 2 with
    ``match.low_ecc_max_gap`` 0. With 1 cm that alignment is accepted, the rays of the
    region's centroid and of its image passing 0.5 cm apart; the region is then found
    transparent and its cylinder's centre lies 0.07 cm from the glass's (within 0.5 cm); every
    other region keeps its verdict (the shipped thresholds file has the test on, at 2 cm)."""
    import dataclasses

    from torchrecon.geometry.transforms import se3_inverse, transform_points
    from torchrecon.sim.tof import family_scene, robot_views

    scene, views = family_scene("dark", 1)
    T1, T2 = robot_views(**views)
    f1, f2, P, g1, _ = scene.render_pair(T1, T2, seed=70001)
    cfg = load_config(default_config_path())
    assert cfg.match.low_ecc_max_gap == 0.02 and cfg.match.min_ecc_low == 0.2
    # the footprint starts (on in the shipped file) align this shadow too: off, to test the
    # low-correlation match alone
    cfg = dataclasses.replace(cfg, match=dataclasses.replace(cfg.match, footprint_heights=()))
    _, _, (a, b) = _one_change(cfg, f1, f2, P, off={"low_ecc_max_gap": 0.0}, low_ecc_max_gap=0.01)
    assert a.verdict == "no_match" and b.verdict == "transparent"
    assert b.match.reason.startswith("accepted at a low correlation")
    assert cfg.match.min_ecc_low <= b.match.ecc < cfg.match.min_ecc
    ids = g1.object_id[b.region]
    obj = int(ids[ids >= 0].mode().values)
    assert scene.objects[obj].transparent and int((ids == obj).sum()) >= 0.8 * int(b.region.sum())
    gt = transform_points(se3_inverse(T1), torch.tensor([scene.objects[obj].centroid]))[0]
    assert float((b.cylinder.center.double().cpu() - gt.double()).norm()) < 0.005


def test_a_shadow_view_2_sees_joined_to_a_larger_region_is_matched_from_its_footprint():
    """Family ``dark``, seed 408 (a seen test seed): a plastic cup's 1199 px shadow whose view-2
    image is joined to a 2015 px region (the cup 591 px of it) has no match in view 2 without
    ``match.footprint_heights``: ECC diverges from the joined region's centroid and moments.
    From the place one solid 3-12 cm above the table puts the centroid in view 2, the template
    aligns onto that region (ECC 0.36, the centroid rays 0.4 cm apart); the view-2 region
    matched is the part under the aligned footprint, and the cup is found with its cylinder's
    centre 0.7 cm from the cup's (within 1 cm); no region on nothing transparent is added."""
    import dataclasses

    from torchrecon.geometry.transforms import se3_inverse, transform_points

    scene, f1, f2, P, g1, _, cfg = _family_pair("dark", 408)
    heights = (0.03, 0.06, 0.09, 0.12)
    off = dataclasses.replace(cfg, match=dataclasses.replace(cfg.match, footprint_heights=()))
    on = dataclasses.replace(cfg, match=dataclasses.replace(cfg.match, footprint_heights=heights))
    res_off, res_on = detect(f1, f2, P, off), detect(f1, f2, P, on)
    new = _found(res_on, scene, g1) - _found(res_off, scene, g1)
    assert len(new) == 1
    obj = new.pop()
    d = next(
        d
        for d in res_on.transparent
        if int((d.region & (g1.object_id == obj)).sum()) >= 0.5 * int(d.region.sum())
        and "footprint" in d.match.reason
    )
    assert d.match.mask2 is not None and d.match.target is not None
    joined = res_on.segmentation2.candidates[d.match.target].mask
    assert int(d.match.mask2.sum()) < int(joined.sum())  # the part under the footprint
    gt = transform_points(
        se3_inverse(_T1("dark", 408)), torch.tensor([scene.objects[obj].centroid])
    )
    assert float((d.cylinder.center.double().cpu() - gt[0].double()).norm()) < 0.01
    assert len(_on_nothing_transparent(res_on, scene, g1)) == len(
        _on_nothing_transparent(res_off, scene, g1)
    )


def _one_change(cfg, f1, f2, P, off=None, **match):
    """The detections of a pair with the match settings ``off`` (dict; None: the
    configuration's) and with ``match`` replaced, and the one detection whose verdict or region
    changes: ``(off, on, (a, b))``."""
    import dataclasses

    on = dataclasses.replace(cfg, match=dataclasses.replace(cfg.match, **match))
    cfg_off = dataclasses.replace(cfg, match=dataclasses.replace(cfg.match, **(off or {})))
    res_off, res_on = detect(f1, f2, P, cfg_off), detect(f1, f2, P, on)
    assert len(res_off.detections) == len(res_on.detections)
    changed = [
        (a, b)
        for a, b in zip(res_off.detections, res_on.detections)
        if a.verdict != b.verdict or bool((a.region != b.region).any())
    ]
    assert len(changed) == 1, f"expected one detection changed, found {len(changed)}"
    return res_off, res_on, changed[0]


def _detection_of(family: str, seed: int, scene, g1, name: str):
    """For the object ``name`` of a family scene: ``(detection(res), error(d))``, the
    transparent detection whose region lies at least half on that object's view-1 pixels, and
    the distance (m) of a detection's cylinder centre from the object's true centroid."""
    from torchrecon.geometry.transforms import se3_inverse, transform_points

    k = next(i for i, o in enumerate(scene.objects) if o.name == name)
    gt = transform_points(
        se3_inverse(_T1(family, seed)), torch.tensor([scene.objects[k].centroid])
    )[0]

    def detection(res):
        own = g1.object_id == k
        return next(
            d for d in res.transparent if int((d.region & own).sum()) >= 0.5 * int(d.region.sum())
        )

    def error(d) -> float:
        return float((d.cylinder.center.double().cpu() - gt.double()).norm())

    return detection, error


def _centre_error(scene, g1, d, family: str, seed: int) -> float:
    """The distance (m) of a detection's cylinder centre from the centroid of the object most
    of its region lies on (view 1's camera frame)."""
    from torchrecon.geometry.transforms import se3_inverse, transform_points

    ids = g1.object_id[d.region]
    obj = int(ids[ids >= 0].mode().values)
    gt = transform_points(
        se3_inverse(_T1(family, seed)), torch.tensor([scene.objects[obj].centroid])
    )[0]
    return float((d.cylinder.center.double().cpu() - gt.double()).norm())


@pytest.mark.parametrize(
    "family, seed, kind, tol",
    [
        ("multipath", 700, "plastic_cup", 0.005),
        ("textured", 901, "plastic_mug", 0.01),
        ("multipath", 1106, "glass", 0.006),
    ],
)
def test_a_shadow_view_2_holds_in_pieces_is_matched_when_its_centroid_rays_meet(
    family, seed, kind, tol
):
    """Seen test seeds ``multipath`` 700 and ``textured`` 901: a plastic cup's (mug's) shadow
    whose view-2 image the segmentation holds in pieces (its faint parts dropped) aligns at
    ECC 0.97 on its outline band, but only 33 % (37 %) of the aligned region lies on view 2's
    candidates (``min_overlap`` 0.5): no match in view 2 with ``match.low_overlap_max_gap`` 0
    (the shipped file). With 2 cm the alignment is accepted, its centroid rays passing 1.5 cm
    (0.2 cm) apart; the object is then found transparent, its cylinder's centre 0.2 cm (0.8 cm)
    from the object's centroid; no other detection changes. ``multipath`` 1106: a glass inside
    a 6305 px view-2 region aligned from a footprint start (ECC 0.52, overlap 0.48, rays 0.6 cm
    apart), its centre 0.5 cm from the glass's."""
    scene, f1, f2, P, g1, _, cfg = _family_pair(family, seed)
    assert cfg.match.low_overlap_max_gap == 0
    res_off, res_on, (a, b) = _one_change(cfg, f1, f2, P, low_overlap_max_gap=0.02)
    assert a.verdict == "no_match" and b.verdict == "transparent"
    assert b.match.reason.startswith("accepted at a low overlap")
    ov = float(b.match.reason.split(", overlap ")[1].split(")")[0])
    assert cfg.match.min_overlap_low <= ov < cfg.match.min_overlap
    assert b.match.ecc >= cfg.match.min_ecc
    # the match's centroid gap is the one its reason quotes, within low_overlap_max_gap
    gap_cm = float(b.match.reason.split("rays ")[1].split(" cm")[0])
    assert abs(100 * b.match.centroid_gap - gap_cm) < 0.006 and b.match.centroid_gap <= 0.02
    new = _found(res_on, scene, g1) - _found(res_off, scene, g1)
    assert [scene.objects[i].name for i in new] == [kind]
    assert _centre_error(scene, g1, b, family, seed) < tol
    assert len(_on_nothing_transparent(res_on, scene, g1)) == 0


def test_a_shadow_aligned_on_its_outline_band_at_a_low_correlation_is_matched():
    """Fresh-set seed ``multipath`` 1710 of the last round (now seen): a plastic cup's 1858 px
    shadow whose whole-template alignment diverges aligns on its outline band at ECC 0.29
    (below ``min_ecc``), the rays of its centroid and of its image 0.1 cm apart, 60 % of it on
    a view-2 candidate: no match in view 2 without ``match.low_ecc_band`` (``low_ecc_max_gap``
    2 cm then takes whole-template alignments only). With it (the shipped file) the cup is
    found transparent, its cylinder's centre 0.4 cm from the cup's centroid (within 0.6 cm); no
    other detection changes."""
    scene, f1, f2, P, g1, _, cfg = _family_pair("multipath", 1710)
    assert cfg.match.low_ecc_band and cfg.match.low_ecc_max_gap == 0.02
    res_off, res_on, (a, b) = _one_change(
        cfg, f1, f2, P, off={"low_ecc_band": False}, low_ecc_band=True
    )
    assert a.verdict == "no_match" and b.verdict == "transparent"
    assert b.match.reason.startswith("accepted at a low correlation")
    assert cfg.match.min_ecc_low <= b.match.ecc < cfg.match.min_ecc
    new = _found(res_on, scene, g1) - _found(res_off, scene, g1)
    assert [scene.objects[i].name for i in new] == ["plastic_cup"]
    assert _centre_error(scene, g1, b, "multipath", 1710) < 0.006
    assert len(_on_nothing_transparent(res_on, scene, g1)) == 0


def _T1(family: str, seed: int) -> torch.Tensor:
    """View 1's camera pose of a benchmark scene (world from camera)."""
    from torchrecon.sim.tof import family_scene, robot_views

    return robot_views(**family_scene(family, seed)[1])[0]


def test_a_background_region_whose_own_place_stays_dark_in_view_2_is_refused_when_asked():
    """Family ``multipath``, seed 1505 (the last round's fresh set, seen now): two parts of the
    table's dark far band (940 and 928 px, touching a glass) are aligned onto the band's
    other parts in view 2 and accepted by the shipped gate; their own place in view 2, away
    from the matched region, stays dark (every tested pixel below the mid-level). With
    ``reconstruct.max_dark_in_place`` 0.9 (opt-in: on the seen sets it also refuses true
    shadows whose own place another shadow covers) they are refused and the glass stays
    found."""
    scene, f1, f2, P, g1, _, cfg = _family_pair("multipath", 1505)
    cfg = _albedo_off(cfg)  # which refuses the three regions too
    assert cfg.reconstruct.max_dark_in_place == 1.0
    import dataclasses

    on = dataclasses.replace(
        cfg, reconstruct=dataclasses.replace(cfg.reconstruct, max_dark_in_place=0.9)
    )
    res_off, res_on = detect(f1, f2, P, cfg), detect(f1, f2, P, on)
    bg_off, bg_on = (
        _on_nothing_transparent(res_off, scene, g1),
        _on_nothing_transparent(res_on, scene, g1),
    )
    assert len(bg_on) <= len(bg_off) - 2
    assert all(math.isnan(d.dark_in_place) for d in res_off.detections)
    refused = [d for d in res_on.detections if d.match and "stays dark" in d.match.reason]
    assert len(refused) >= 2 and all(d.dark_in_place > 0.9 for d in refused)
    assert _found(res_on, scene, g1) == _found(res_off, scene, g1)


def test_a_background_region_dark_at_the_same_table_point_on_the_table_is_refused_when_asked():
    """Family ``multipath``, seed 1611 (a fresh set of an earlier round, seen now): the shipped
    gate accepts a 914 px background region touching an object (the table's dark band). Of its
    pixels 99 % are dark (below 0.85) at the same table point in view 2 too, and their median
    point lies on the table (0.2 mm from it), where a glass's shadow, seen through its walls,
    lies behind it. With ``reconstruct.max_static_share`` 0.9 (opt-in) it is refused with that
    reason, and every glass found without the refusal stays found."""
    scene, f1, f2, P, g1, _, cfg = _family_pair("multipath", 1611)
    assert cfg.reconstruct.max_static_share == 1.0
    import dataclasses

    on = dataclasses.replace(
        cfg, reconstruct=dataclasses.replace(cfg.reconstruct, max_static_share=0.9)
    )
    res_off, res_on = detect(f1, f2, P, cfg), detect(f1, f2, P, on)
    bg_off = _on_nothing_transparent(res_off, scene, g1)
    assert len(bg_off) == 1 and int(bg_off[0].region.sum()) > 800
    assert _on_nothing_transparent(res_on, scene, g1) == []
    assert all(math.isnan(d.static_share) for d in res_off.detections)
    refused = [d for d in res_on.detections if d.match and "same table point" in d.match.reason]
    assert len(refused) >= 1
    for d in refused:
        assert d.static_share > 0.9 and not d.static_height < -0.001, (
            d.static_share,
            d.static_height,
        )
    # the accepted shadows' static pixels lie behind the table or are a smaller share
    for d in res_on.detections:
        if d.verdict == "transparent":
            assert d.static_share <= 0.9 or d.static_height < -0.001
    assert _found(res_on, scene, g1) == _found(res_off, scene, g1)


def test_a_shadow_view_2_sees_joined_to_another_is_fitted_on_its_own_part():
    """Family ``plastic``, seed 109 (a seen test seed): view 2 segments the mug's and the cup's
    shadows as one 1523 px region, and the mug's 421 px shadow is matched onto it. The
    cylinder fitted to the mug's shadow and that whole region stands 14.6 cm from the mug.
    With ``match.trim_joined_target`` 2 the view-2 region matched is the part under the
    aligned shadow (412 px), and the mug's cylinder stands 2.5 cm from it (within 5 cm); the
    same objects are found, no region on nothing transparent is added."""
    import dataclasses

    scene, f1, f2, P, g1, _, cfg = _family_pair("plastic", 109)
    assert cfg.match.trim_joined_target == 0.0
    on = dataclasses.replace(cfg, match=dataclasses.replace(cfg.match, trim_joined_target=2.0))
    res_off, res_on = detect(f1, f2, P, cfg), detect(f1, f2, P, on)
    mug_detection, error = _detection_of("plastic", 109, scene, g1, "plastic_mug")

    d_off, d_on = mug_detection(res_off), mug_detection(res_on)
    joined = res_off.segmentation2.candidates[d_off.match.target].mask
    assert bool(d_off.match.mask2.eq(joined).all())  # the whole joined region
    assert d_on.match.target == d_off.match.target
    assert int(d_on.match.mask2.sum()) < 0.5 * int(joined.sum())  # its part under the shadow
    assert error(d_off) > 0.1  # 14.6 cm
    assert error(d_on) < 0.04  # 2.5 cm
    assert _found(res_on, scene, g1) == _found(res_off, scene, g1)
    assert len(_on_nothing_transparent(res_on, scene, g1)) == len(
        _on_nothing_transparent(res_off, scene, g1)
    )


def test_a_shadow_two_regions_claim_goes_to_the_nearer_rays_and_the_other_finds_its_own():
    """Family ``edge``, seed 310 (a seen test seed): the plastic mug's 522 px shadow and a
    glass's region are both matched onto view-2 candidate 0, the glass's shadow (ECC 0.94
    against 0.90: the centroid-ray tie keeps the mug's wrong alignment, its rays 1.5 cm apart),
    and the mug's cylinder stands 32.6 cm from it. With ``match.one_to_one_shared`` 0.5 the
    two claims share the same pixels of that shadow; it goes to the glass's claim, whose rays
    pass nearer, and the mug's region is matched again without it: onto its own shadow, its
    rays 0.01 cm apart, its cylinder 0.6 cm from the mug (within 1 cm). The same objects are
    found, no region on nothing transparent is added."""
    import dataclasses

    scene, f1, f2, P, g1, _, cfg = _family_pair("edge", 310)
    off = dataclasses.replace(cfg, match=dataclasses.replace(cfg.match, one_to_one_shared=0.0))
    on = dataclasses.replace(cfg, match=dataclasses.replace(cfg.match, one_to_one_shared=0.5))
    res_off, res_on = detect(f1, f2, P, off), detect(f1, f2, P, on)
    mug_detection, error = _detection_of("edge", 310, scene, g1, "plastic_mug")

    d_off, d_on = mug_detection(res_off), mug_detection(res_on)
    others_off = [d for d in res_off.detections if d is not d_off and d.match is not None]
    assert any(d.match.target == d_off.match.target for d in others_off)  # claimed twice
    assert d_on.match.target != d_off.match.target
    assert "given to view-1 candidate" in d_on.match.reason
    assert d_on.match.centroid_gap < d_off.match.centroid_gap
    assert error(d_off) > 0.2  # 32.6 cm
    assert error(d_on) < 0.01  # 0.6 cm
    assert _found(res_on, scene, g1) == _found(res_off, scene, g1)
    assert len(_on_nothing_transparent(res_on, scene, g1)) == len(
        _on_nothing_transparent(res_off, scene, g1)
    )


def test_the_table_dark_by_its_falloff_is_not_reported_with_the_albedo_refusal():
    """Family ``multipath``, seed 1505 (a seen test seed): with the albedo refusal off the
    shipped gate accepts three background regions (928, 534 and 940 px) on the table's far
    band, between the wall and a glass or a thermos, dark in the amplitude image by the
    falloff and the neighbours' multipath. Divided by the table plane's falloff their albedo
    is 1.03-1.07 times that of the table around them, where a glass's shadow returns at most
    T_F^4 = 0.85 (four surfaces at n = 1.5): with the shipped ``reconstruct.max_albedo_ratio``
    0.9 they are refused with that reason, the wine glass's 1147 px shadow (0.86) is kept,
    and every glass found without the refusal stays found."""
    import dataclasses

    scene, f1, f2, P, g1, _, cfg = _family_pair("multipath", 1505)
    assert cfg.reconstruct.max_albedo_ratio == 0.9
    off = dataclasses.replace(
        cfg, reconstruct=dataclasses.replace(cfg.reconstruct, max_albedo_ratio=math.inf)
    )
    res_off, res_on = detect(f1, f2, P, off), detect(f1, f2, P, cfg)
    bg_off = _on_nothing_transparent(res_off, scene, g1)
    assert sorted(int(d.region.sum()) for d in bg_off) == [534, 928, 940]
    assert all(math.isnan(d.albedo_ratio) for d in res_off.detections)
    assert _on_nothing_transparent(res_on, scene, g1) == []
    refused = [
        d for d in res_on.detections if d.match and "times that of the table" in d.match.reason
    ]
    assert sorted(int(d.region.sum()) for d in refused) == [534, 928, 940]
    for d in refused:
        assert 1.0 < d.albedo_ratio < 1.1, d.albedo_ratio
    # the shadows kept are darker in albedo than the table around them
    kept = [d for d in res_on.detections if d.verdict == "transparent"]
    assert kept and all(d.albedo_ratio <= 0.9 for d in kept)
    assert any(int(d.region.sum()) == 1147 and 0.85 < d.albedo_ratio for d in kept)
    assert _found(res_on, scene, g1) == _found(res_off, scene, g1)
