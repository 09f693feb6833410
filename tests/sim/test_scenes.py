"""Scene/rig YAML loading, monitor conventions, turntable and ground-truth round trips."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from tests.sim.helpers import camera, fronto_monitor, glass_ball, scene
from torchrecon.errors import FormatError, ShapeError
from torchrecon.sim import Monitor, Sphere, TraceResult, TransparentObject, load_rig, load_scene

F64 = torch.float64
ROOT = Path(__file__).resolve().parents[2]
SCENES = sorted((ROOT / "configs" / "scenes").glob("*.yaml"))
SMALL = {"camera": {"width": 40, "height": 30}}


def _small(path: Path) -> dict:
    data = yaml.safe_load(path.read_text())
    return {"rig_overrides": SMALL} if isinstance(data["rig"], str) else {"rig": SMALL}


class TestMonitor:
    def test_frame_convention(self):
        """+x along columns, +y along rows (down), +z = x cross y away from the viewer."""
        m = fronto_monitor(n_rows=10, n_cols=20, width_m=0.2, height_m=0.1)
        p00 = m.pixel_to_world(torch.tensor([0.0, 0.0], dtype=F64))
        p01 = m.pixel_to_world(torch.tensor([0.0, 1.0], dtype=F64))
        p10 = m.pixel_to_world(torch.tensor([1.0, 0.0], dtype=F64))
        torch.testing.assert_close(p01 - p00, torch.tensor([0.01, 0.0, 0.0], dtype=F64))
        torch.testing.assert_close(p10 - p00, torch.tensor([0.0, 0.0, -0.01], dtype=F64))
        centre = m.pixel_to_world(torch.tensor([4.5, 9.5], dtype=F64))
        torch.testing.assert_close(centre, m.T_world_monitor[:3, 3])
        x, y, z = m.T_world_monitor[:3, 0], m.T_world_monitor[:3, 1], m.T_world_monitor[:3, 2]
        torch.testing.assert_close(torch.linalg.cross(x, y), z)

    def test_round_trip(self, dtype):
        m = fronto_monitor()
        rc = torch.rand(5, 7, 2, dtype=dtype) * 60
        back = m.world_to_pixel(m.pixel_to_world(rc))
        assert back.dtype == dtype
        torch.testing.assert_close(back, rc, atol=1e-4 if dtype == torch.float32 else 1e-10, rtol=0)

    def test_active_area(self):
        m = fronto_monitor(n_rows=4, n_cols=6)
        rc = torch.tensor([[-0.5, -0.5], [3.5, 5.5], [-0.51, 0.0], [0.0, 5.51]])
        assert m.in_active_area(rc).tolist() == [True, True, False, False]

    def test_bad(self):
        with pytest.raises(ShapeError, match="n_rows"):
            Monitor(0, 4, 0.1, 0.1, torch.eye(4))
        with pytest.raises(ShapeError, match="T_world_monitor"):
            Monitor(4, 4, 0.1, 0.1, torch.eye(3))


class TestConfigs:
    @pytest.mark.parametrize("path", SCENES, ids=[p.stem for p in SCENES])
    def test_every_scene_loads_and_traces(self, path):
        sc = load_scene(path, overrides=_small(path))
        r = sc.trace()
        assert r.weight.shape == (30, 40, 3, sc.supersample**2)
        assert bool(r.hit.any()), "the object is in view"
        assert bool(torch.isfinite(r.weight).all()) and bool(torch.isfinite(r.depth).all())
        assert float(r.rho().max()) <= 1.0 + 1e-5

    def test_required_scenes_exist(self):
        names = {p.stem for p in SCENES}
        assert {"sphere", "sphere_640", "ellipsoid", "glass", "blob", "torus_knot"} <= names
        assert len(load_scene(ROOT / "configs/scenes/sphere_2pos.yaml").rig.monitor_positions) == 2
        blob = load_scene(ROOT / "configs/scenes/blob.yaml")
        assert blob.rig.turntable is not None and len(blob.rig.turntable.angles) == 8
        big = load_scene(ROOT / "configs/scenes/sphere_640.yaml")
        assert (big.rig.cameras.width, big.rig.cameras.height) == (640, 480)
        assert (big.rig.monitor.n_rows, big.rig.monitor.n_cols) == (1024, 1024)

    def test_overrides(self):
        sc = load_scene(
            ROOT / "configs/scenes/sphere.yaml",
            overrides={"rig": {"camera": {"width": 64, "height": 48}, "monitor": {"n_rows": 128}}},
        )
        assert (sc.rig.cameras.width, sc.rig.cameras.height, sc.rig.monitor.n_rows) == (64, 48, 128)

    def test_load_rig(self):
        rig = load_rig(ROOT / "configs/rigs/default.yaml")
        assert len(rig.cameras) == 1 and rig.monitor.n_rows == 512
        # the camera looks at the object through the monitor's centre
        uv, z = rig.cameras.project(rig.monitor.T_world_monitor[:3, 3].reshape(1, 1, 3))
        torch.testing.assert_close(uv[0, 0], torch.tensor([159.5, 119.5], dtype=F64))

    def test_second_monitor_position_moves_back(self):
        sc = load_scene(ROOT / "configs/scenes/sphere_2pos.yaml", overrides={"rig": SMALL})
        T0, T1 = sc.rig.monitor_positions
        torch.testing.assert_close(T1[:3, 3] - T0[:3, 3], 0.05 * T0[:3, 2])
        r0, r1 = sc.trace(monitor_position=0), sc.trace(monitor_position=1)
        torch.testing.assert_close(r1.monitor.T_world_monitor, T1)
        # a direct view: the further monitor is seen through a larger footprint; the centre
        # of the image is the same monitor point
        assert not torch.allclose(r0.screen_points(), r1.screen_points())


def _write(tmp_path, data, name="scene.yaml"):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data))
    return p


def _base_scene():
    return yaml.safe_load((ROOT / "configs/scenes/sphere.yaml").read_text())


class TestBadYaml:
    """Every user error names the file and the field."""

    def _expect(self, tmp_path, data, field, match=None):
        p = _write(tmp_path, data)
        with pytest.raises(FormatError) as info:
            load_scene(p)
        msg = str(info.value)
        assert str(p) in msg and f"'{field}'" in msg, msg
        if match:
            assert match in msg, msg
        assert "\n" not in msg

    def test_missing_radius(self, tmp_path):
        d = _base_scene()
        del d["objects"][0]["shape"]["radius"]
        self._expect(tmp_path, d, "objects[0].shape.radius", "missing")

    def test_wrong_type(self, tmp_path):
        d = _base_scene()
        d["rig"]["monitor"]["n_rows"] = "many"
        self._expect(tmp_path, d, "rig.monitor.n_rows", "integer")

    def test_bad_vector(self, tmp_path):
        d = _base_scene()
        d["objects"][0]["shape"]["center"] = [0.0, 1.0]
        self._expect(tmp_path, d, "objects[0].shape.center", "3 numbers")

    def test_unknown_field(self, tmp_path):
        d = _base_scene()
        d["objects"][0]["colour"] = "blue"
        self._expect(tmp_path, d, "objects[0].colour", "unknown field")

    def test_unknown_shape(self, tmp_path):
        d = _base_scene()
        d["objects"][0]["shape"] = {"type": "teapot"}
        self._expect(tmp_path, d, "objects[0].shape.type", "teapot")

    def test_bad_values(self, tmp_path):
        d = _base_scene()
        d["objects"][0]["ior"] = 0.5
        self._expect(tmp_path, d, "objects[0].ior", ">= 1")
        d = _base_scene()
        d["tir"] = "bounce"
        self._expect(tmp_path, d, "tir", "drop")
        d = _base_scene()
        d["objects"][0]["shape"]["radius"] = -1
        self._expect(tmp_path, d, "objects[0].shape.radius", "> 0")
        d = _base_scene()
        d["rig"]["camera"]["fov_x"] = 4.0
        self._expect(tmp_path, d, "rig.cameras[0].fov_x", "radians")

    def test_missing_mesh_file(self, tmp_path):
        d = _base_scene()
        d["objects"][0]["shape"] = {"type": "mesh", "file": "nothere.obj"}
        self._expect(tmp_path, d, "objects[0].shape.file", "nothere.obj")

    def test_not_yaml(self, tmp_path):
        p = tmp_path / "broken.yaml"
        p.write_text("name: [unclosed\n")
        with pytest.raises(FormatError, match="broken.yaml.*YAML"):
            load_scene(p)
        with pytest.raises(FormatError, match="no.yaml"):
            load_scene(tmp_path / "no.yaml")

    def test_override_errors_name_the_override(self, tmp_path):
        p = _write(tmp_path, _base_scene())
        with pytest.raises(FormatError) as info:
            load_scene(p, {"rig": {"camera": {"widht": 64}}})
        msg = str(info.value)
        assert msg.startswith("--set rig.camera.widht: unknown field"), msg
        assert str(p) not in msg
        with pytest.raises(FormatError, match=r"^--set supersample: expected an integer"):
            load_scene(p, {"supersample": "x"})
        with pytest.raises(FormatError, match=r"^--set noise_sigma: expected >= 0, found -1"):
            load_scene(p, {"noise_sigma": -1})
        # a scene whose rig is a file: overrides of it go under rig_overrides
        d = _base_scene()
        (tmp_path / "rig.yaml").write_text(yaml.safe_dump({"rig": d["rig"]}))
        d["rig"] = "rig.yaml"
        p2 = _write(tmp_path, d, "with_rig_file.yaml")
        with pytest.raises(
            FormatError, match=r"^--set rig_overrides\.camera\.heigth: unknown field"
        ):
            load_scene(p2, {"rig_overrides": {"camera": {"heigth": 8}}})
        assert load_scene(p2, {"rig_overrides": {"camera": {"height": 8}}}).rig.cameras.height == 8
        # a typo in the file itself still names the file
        d = _base_scene()
        d["supersampel"] = 2
        self._expect(tmp_path, d, "supersampel", "unknown field")

    def test_mesh_from_file(self, tmp_path):
        import trimesh

        trimesh.creation.icosphere(subdivisions=3, radius=1.0).export(tmp_path / "ball.ply")
        d = _base_scene()
        d["objects"][0]["shape"] = {
            "type": "mesh",
            "file": "ball.ply",
            "scale": 0.05,
            "translate": [0.0, 0.0, 0.1],
        }
        d["rig"]["camera"].update(width=32, height=24)
        sc = load_scene(_write(tmp_path, d))
        assert bool(sc.trace().hit.any())


class TestTurntable:
    def test_rotation_moves_the_object(self):
        """An off-axis sphere rotated by theta about z equals the sphere placed at the rotated
        centre."""
        from torchrecon.sim import Turntable

        theta = 0.7
        c = torch.tensor([0.03, 0.0, 0.1], dtype=F64)
        sc = scene([TransparentObject(Sphere(c, 0.02), 1.5, 1.0)], cam=camera(width=40, height=32))
        sc.rig.turntable = Turntable(
            torch.tensor([0.0, 0.0, 0.0]), torch.tensor([0.0, 0.0, 1.0]), [theta]
        )
        rc = torch.tensor([c[0] * math.cos(theta), c[0] * math.sin(theta), c[2]], dtype=F64)
        moved = scene(
            [TransparentObject(Sphere(rc, 0.02), 1.5, 1.0)], cam=camera(width=40, height=32)
        )
        a = sc.trace(turntable_angle=theta, dtype=F64)
        b = moved.trace(dtype=F64)
        torch.testing.assert_close(a.screen_points(), b.screen_points(), atol=1e-9, rtol=0)
        torch.testing.assert_close(a.front_normal, b.front_normal, atol=1e-9, rtol=0)
        torch.testing.assert_close(a.depth, b.depth, atol=1e-9, rtol=0)
        assert not torch.equal(a.hit, sc.trace(dtype=F64).hit)

    def test_no_turntable(self):
        with pytest.raises(ShapeError, match="turntable"):
            scene([glass_ball()]).trace(turntable_angle=0.3)


class TestGroundTruth:
    def test_depth_and_front_point(self):
        sc = scene([glass_ball()], cam=camera(width=24, height=20))
        r = sc.trace(dtype=F64)
        # the front point is on the sphere, its depth the camera z
        c = torch.tensor([0.0, 0.0, 0.1], dtype=F64)
        fp = r.front_point[r.hit]
        torch.testing.assert_close(
            (fp - c).norm(dim=-1), torch.full((fp.shape[0],), 0.05, dtype=F64)
        )
        uv, z = r.camera.project(fp[None])
        torch.testing.assert_close(z[0], r.depth[r.hit])
        torch.testing.assert_close(uv[0], r.camera.pixel_grid()[r.hit], atol=1e-9, rtol=0)
        # silhouette: mask 1 inside, 0 outside, fractional on the rim with supersampling
        rs = scene([glass_ball()], cam=camera(width=24, height=20), supersample=3).trace()
        m = rs.object_mask
        assert float(m.max()) == 1.0 and float(m.min()) == 0.0
        assert bool(((m > 0) & (m < 1)).any())

    def test_as_dict_round_trip(self, tmp_path):
        r = scene([glass_ball()], cam=camera(width=16, height=12), supersample=2).trace()
        path = tmp_path / "gt.npz"
        np.savez(
            path,
            **{
                k: (v.numpy() if isinstance(v, torch.Tensor) else v) for k, v in r.as_dict().items()
            },
        )
        with np.load(path) as z:
            back = TraceResult.from_dict(dict(z))
        for k in ("monitor_rc", "weight", "hit", "depth", "n_interfaces", "back_normal"):
            assert torch.equal(getattr(back, k), getattr(r, k)), k
        torch.testing.assert_close(back.monitor.T_world_monitor, r.monitor.T_world_monitor)
        torch.testing.assert_close(back.camera.K, r.camera.K)
        img = torch.rand(r.monitor.n_rows, r.monitor.n_cols, 3)
        torch.testing.assert_close(back.render(img), r.render(img))
        with pytest.raises(FormatError, match="weight"):
            TraceResult.from_dict({k: v for k, v in r.as_dict().items() if k != "weight"})

    def test_centre_ray_truth_independent_of_supersampling(self):
        """The centre-ray fields are the same whether the samples include the centre (S = 1,
        reused) or not (S = 4, traced separately)."""
        a = scene([glass_ball(absorption=1.0)], cam=camera(width=20, height=16), supersample=1)
        b = scene([glass_ball(absorption=1.0)], cam=camera(width=20, height=16), supersample=2)
        ra, rb = a.trace(dtype=F64), b.trace(dtype=F64)
        for k in (
            "hit",
            "depth",
            "front_point",
            "back_normal",
            "monitor_dir",
            "n_interfaces",
            "tir",
        ):
            assert torch.equal(getattr(ra, k), getattr(rb, k)), k
