"""RayCorrespondences: incident rays from screen points, masks, file format, bad input."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchrecon.errors import CalibrationError, FormatError, ShapeError
from torchrecon.surface.correspondences import FORMAT_VERSION, RayCorrespondences
from torchrecon.surface.synthetic import view_correspondences


def _line_distance(p, o, d):
    rel = p - o
    return (rel - (rel * d).sum(-1, keepdim=True) * d).norm(dim=-1)


class TestFromScreenPoints:
    def test_exact_incident_rays(self, sphere32):
        rig, _, gts, views = sphere32
        for g, v in zip(gts, views):
            m = v.valid
            assert v.n_valid > 200
            # the incident direction equals the traced one, and the true back point is on it
            err = (v.in_dir - g.in_dir)[m].norm(dim=-1).max()
            assert float(err) < 1e-9
            dist = _line_distance(g.back_point[m], v.in_point[m], v.in_dir[m])
            assert float(dist.max()) < 1e-9

    def test_direct_view_pixels_are_not_object(self, sphere32):
        rig, _, gts, _ = sphere32
        g = gts[0]
        # without a silhouette, pixels seeing the monitor directly are recognised and dropped
        cam = g.camera
        uv = cam.pixel_grid().reshape(1, -1, 2)
        o, d = cam.rays(uv)
        sps = []
        for T in g.monitor_poses:
            n, p0 = T[:3, 2], T[:3, 3]
            t = ((p0 - o) * n).sum(-1) / (d * n).sum(-1)
            q = o + t[..., None] * d
            sps.append(rig.monitor_to_pixel(q[0], T).reshape(cam.height, cam.width, 2))
        obj = g.object_mask
        sp0 = torch.where(obj[..., None], g.screen_points[0], sps[0])
        sp1 = torch.where(obj[..., None], g.screen_points[1], sps[1])
        valid = g.valid | ~obj
        c = RayCorrespondences.from_screen_points(
            sp0, sp1, cam, rig, g.monitor_poses[0], g.monitor_poses[1], valid=valid
        )
        assert c.counts["direct"] == int((~obj).sum())
        assert bool((c.valid == g.valid).all())

    def test_nan_screen_points_are_masked_and_counted(self, sphere32):
        rig, _, gts, _ = sphere32
        g = gts[0]
        sp = g.screen_points[0].clone()
        ys, xs = torch.nonzero(g.valid, as_tuple=True)
        sp[ys[:5], xs[:5]] = float("nan")
        c = RayCorrespondences.from_screen_points(
            sp, g.screen_points[1], g.camera, rig, *g.monitor_poses, valid=g.valid,
            object_mask=g.object_mask,
        )  # fmt: skip
        assert c.counts["nan"] == 5
        assert c.n_valid == int(g.valid.sum()) - 5
        assert bool(torch.isfinite(c.in_point).all() and torch.isfinite(c.in_dir).all())

    def test_monitor_positions_too_close(self, sphere32):
        rig, _, gts, _ = sphere32
        g = gts[0]
        T0 = g.monitor_poses[0]
        with pytest.raises(CalibrationError, match="monitor positions.*apart"):
            RayCorrespondences.from_screen_points(
                g.screen_points[0], g.screen_points[1], g.camera, rig, T0, T0.clone()
            )

    def test_wrong_calibration_rays_never_meet(self, sphere32):
        rig, _, gts, _ = sphere32
        g = gts[0]
        T1 = g.monitor_poses[1].clone()
        T1[0, 3] += 0.2  # the far monitor is believed 20 cm to the side
        c = RayCorrespondences.from_screen_points(
            g.screen_points[0], g.screen_points[1], g.camera, rig, g.monitor_poses[0], T1,
            valid=g.valid, object_mask=g.object_mask, max_gap=0.05,
        )  # fmt: skip
        assert c.counts["ray_gap"] > 0.5 * int(g.valid.sum())

    def test_bad_shapes(self, sphere32):
        rig, _, gts, _ = sphere32
        g = gts[0]
        with pytest.raises(ShapeError, match="screen_points_near"):
            RayCorrespondences.from_screen_points(
                g.screen_points[0][:-1], g.screen_points[1], g.camera, rig, *g.monitor_poses
            )
        with pytest.raises(ShapeError, match="monitor"):
            RayCorrespondences.from_screen_points(
                g.screen_points[0], g.screen_points[1], g.camera, object(), *g.monitor_poses
            )


class TestSubsample:
    def test_pixels_and_rays_match(self, sphere32):
        _, _, _, views = sphere32
        v = views[0]
        s = v.subsample(2)
        assert s.shape == (16, 16)
        assert torch.allclose(s.exit_dir, v.exit_dir[::2, ::2], atol=1e-12)
        assert bool((s.valid == v.valid[::2, ::2]).all())


class TestFile:
    def test_round_trip(self, sphere32, tmp_path):
        _, _, _, views = sphere32
        v = views[1]
        p = tmp_path / "back.npz"
        v.save(p)
        w = RayCorrespondences.load(p)
        assert bool((w.valid == v.valid).all())
        assert torch.allclose(w.in_point, v.in_point) and torch.allclose(w.in_dir, v.in_dir)
        assert torch.allclose(w.camera.K, v.camera.K)
        assert torch.allclose(w.camera.T_world_cam, v.camera.T_world_cam)
        assert w.turntable_angle == pytest.approx(v.turntable_angle)
        assert torch.allclose(w.axis_dir, v.axis_dir)
        assert w.counts == v.counts
        z = np.load(p)
        assert int(z["version"]) == FORMAT_VERSION
        assert np.allclose(z["exit_dir"], v.exit_dir.numpy())

    def test_bad_files(self, sphere32, tmp_path):
        _, _, _, views = sphere32
        with pytest.raises(FileNotFoundError):
            RayCorrespondences.load(tmp_path / "missing.npz")
        (tmp_path / "junk.npz").write_bytes(b"not a zip")
        with pytest.raises(FormatError, match="junk.npz"):
            RayCorrespondences.load(tmp_path / "junk.npz")
        p = tmp_path / "v.npz"
        views[0].save(p)
        z = dict(np.load(p))
        z["version"] = np.array(99)
        np.savez(tmp_path / "v99.npz", **z)
        with pytest.raises(FormatError, match="version.*99"):
            RayCorrespondences.load(tmp_path / "v99.npz")
        z = dict(np.load(p))
        del z["in_dir"]
        np.savez(tmp_path / "nodir.npz", **z)
        with pytest.raises(FormatError, match="in_dir"):
            RayCorrespondences.load(tmp_path / "nodir.npz")


class TestFromTraces:
    def test_virtual_lab_screen_points_match_ground_truth(self):
        sim = pytest.importorskip("torchrecon.sim")
        import math

        scene = sim.load_scene(
            "configs/scenes/sphere_2pos.yaml",
            {
                "rig": {
                    "camera": {"width": 24, "height": 24, "fov_x": 0.25},
                    "turntable": {
                        "axis_point": [0, 0, 0.1],
                        "axis_dir": [0, 0, 1],
                        "angles": [0.0, math.pi],
                    },
                },
                "supersample": 1,
            },
        )
        for a in (0.0, math.pi):
            tr = [scene.trace(0, k, a, dtype=torch.float64) for k in (0, 1)]
            T_obj_world = torch.linalg.inv(scene.rig.turntable.transform(a, tr[0].back_point))
            ex = RayCorrespondences.from_traces(*tr, T_obj_world=T_obj_world, exact=True)
            me = RayCorrespondences.from_traces(*tr, T_obj_world=T_obj_world)
            m = ex.valid & me.valid
            assert int(m.sum()) > 50
            assert float((ex.in_dir - me.in_dir)[m].norm(dim=-1).max()) < 1e-9
            assert float(_line_distance(me.in_point, ex.in_point, ex.in_dir)[m].max()) < 1e-9


def test_view_correspondences_noise_is_seeded(sphere32):
    rig, _, gts, _ = sphere32
    a = view_correspondences(gts[0], rig, 0.5, torch.Generator().manual_seed(3))
    b = view_correspondences(gts[0], rig, 0.5, torch.Generator().manual_seed(3))
    assert torch.equal(a.in_dir, b.in_dir)
    assert not torch.allclose(a.in_dir, view_correspondences(gts[0], rig).in_dir)
