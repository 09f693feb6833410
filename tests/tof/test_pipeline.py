"""Pipeline: bad inputs give one clear line or an explicit verdict, never a crash."""

from __future__ import annotations

import json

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
    cfg = load_config(default_config_path())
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
