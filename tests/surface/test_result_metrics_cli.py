"""SurfaceResult files, the geometry metrics, and the ``torchrecon surface`` command."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from torchrecon.cli import main
from torchrecon.errors import FormatError, ShapeError
from torchrecon.eval.geometry import (
    angular_error,
    chamfer_distance,
    depth_rmse,
    hausdorff_distance,
    ior_error,
    mean_angular_difference,
    surface_metrics,
)
from torchrecon.matting.matte import Matte
from torchrecon.surface.pnc import PNCConfig, reconstruct
from torchrecon.surface.result import SurfaceResult

TINY = PNCConfig(strides=(1,), iters=(4,), search_rounds=0)


@pytest.fixture(scope="module")
def tiny_result(sphere32):
    return reconstruct(sphere32[3], TINY)


class TestSurfaceResult:
    def test_save_load_round_trip(self, tiny_result, tmp_path):
        r = tiny_result
        r.save(tmp_path)
        for f in ("surface.npz", "summary.json", "front.ply", "back.ply", "points.ply"):
            assert (tmp_path / f).is_file()
        s = SurfaceResult.load(tmp_path)
        assert torch.allclose(s.depth, r.depth) and torch.equal(s.valid, r.valid)
        assert torch.allclose(s.snell_normals_back, r.snell_normals_back)
        assert s.ior == pytest.approx(r.ior) and s.history == r.history
        assert torch.allclose(s.depth_back, r.depth[1])
        cloud = trimesh.load(tmp_path / "front.ply")
        assert len(cloud.vertices) == int(r.valid[0].sum())
        assert np.allclose(np.asarray(cloud.vertices), r.points[0][r.valid[0]].numpy())
        summ = json.loads((tmp_path / "summary.json").read_text())
        assert summ["solved_pixels"] == [int(r.valid[0].sum()), int(r.valid[1].sum())]

    def test_ply_carries_the_pca_normals(self, tiny_result, tmp_path):
        r = tiny_result
        r.save(tmp_path)
        head, body = (tmp_path / "back.ply").read_bytes().split(b"end_header\n")
        assert b"format binary_little_endian 1.0" in head
        assert head.count(b"property float") == 6 and b"property float nz" in head
        data = np.frombuffer(body, dtype="<f4").reshape(-1, 6)
        m = r.valid[1]
        assert np.allclose(data[:, :3], r.points[1][m].numpy(), atol=1e-6)
        assert np.allclose(data[:, 3:], r.pca_normals[1][m].numpy(), atol=1e-6)

    def test_ply_writer_checks_and_colours(self, tmp_path):
        from torchrecon.fileio import encode_ply, write_ply

        p = torch.rand(4, 3)
        c = np.full((4, 3), 7, dtype=np.uint8)
        write_ply(tmp_path / "c.ply", p, colors=c)
        cloud = trimesh.load(tmp_path / "c.ply")
        assert np.allclose(cloud.vertices, p.numpy(), atol=1e-6)
        assert (np.asarray(cloud.colors)[:, :3] == 7).all()
        with pytest.raises(ShapeError, match=r"points: expected shape \(N, 3\)"):
            encode_ply(torch.zeros(4, 2))
        with pytest.raises(ShapeError, match="normals"):
            encode_ply(p, normals=torch.zeros(3, 3))
        with pytest.raises(ShapeError, match="colors: expected uint8"):
            encode_ply(p, colors=np.zeros((4, 3)))

    def test_points_are_on_the_camera_rays(self, tiny_result):
        r = tiny_result
        for v in (0, 1):
            cam = r.camera(v)
            uv, z = cam.project(r.points[v][r.valid[v]][None])
            assert torch.allclose(z[0], r.depth[v][r.valid[v]], atol=1e-9)

    def test_bad_file(self, tmp_path):
        with pytest.raises(FileNotFoundError):
            SurfaceResult.load(tmp_path)
        np.savez(tmp_path / "surface.npz", format=np.array("other"))
        with pytest.raises(FormatError, match="format"):
            SurfaceResult.load(tmp_path)


class TestMetrics:
    def test_depth_rmse(self):
        a = torch.zeros(2, 3, 4, dtype=torch.float64)
        b = a.clone()
        b[0, 0, 0] = 3.0
        b[1, 2, 3] = 4.0
        assert float(depth_rmse(b, a)) == pytest.approx(math.sqrt(25 / 24))
        m = torch.zeros(2, 3, 4, dtype=torch.bool)
        m[0, 0, 0] = m[1, 2, 3] = True
        assert float(depth_rmse(b, a, m)) == pytest.approx(math.sqrt(12.5))
        assert math.isnan(float(depth_rmse(b, a, torch.zeros_like(m))))
        with pytest.raises(ShapeError, match="depth_true"):
            depth_rmse(a, a[0])

    def test_angles(self):
        n = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]], dtype=torch.float64)
        t = torch.tensor(
            [[0.0, math.sin(0.2), math.cos(0.2)], [0.0, 0.0, -2.0], [0.0, 1.0, 0.0]],
            dtype=torch.float64,
        )
        a = angular_error(n, t)
        assert torch.allclose(a, torch.tensor([0.2, 0.0, math.pi / 2], dtype=torch.float64))
        assert float(angular_error(n, t, unsigned=False)[1]) == pytest.approx(math.pi)
        aad = mean_angular_difference(n, t, torch.tensor([True, True, False]))
        assert float(aad) == pytest.approx(math.degrees(0.1))
        assert ior_error(1.497, 1.5) == pytest.approx(0.003)

    def test_chamfer_hausdorff(self):
        g = torch.Generator().manual_seed(0)
        a = torch.randn(50, 3, generator=g, dtype=torch.float64)
        b = a + torch.tensor([0.0, 0.0, 1e-3], dtype=torch.float64)
        ch, hd = chamfer_distance(a, b, chunk=7)
        assert float(ch) == pytest.approx(1e-3, rel=1e-6) and float(hd) == pytest.approx(
            1e-3, rel=1e-6
        )
        c = torch.cat([a, torch.tensor([[10.0, 0.0, 0.0]], dtype=torch.float64)])
        assert float(hausdorff_distance(a, c)) > 5
        with pytest.raises(ShapeError):
            chamfer_distance(a, a[:0])

    def test_surface_metrics_on_truth(self, sphere32):
        _, sh, gts, _ = sphere32
        d = torch.stack([g.depth for g in gts])
        n = torch.stack([g.front_normal for g in gts])
        v = torch.stack([g.valid for g in gts])
        m = surface_metrics(d, n, n, v, d, n, v, 1.5, 1.5, sh.diameter)
        assert m["depth_rmse_m"] == 0 and m["aad_pca_deg"] < 1e-6 and m["ior_error"] == 0
        assert m["n_pixels"] == int(v.sum())


class TestCli:
    def test_end_to_end(self, sphere32, tmp_path, capsys):
        views = sphere32[3]
        views[0].save(tmp_path / "front.npz")
        views[1].save(tmp_path / "back.npz")
        cfg = tmp_path / "cfg.yaml"
        cfg.write_text("strides: [1]\niters: [3]\nsearch_rounds: 0\n")
        out = tmp_path / "out"
        rc = main(["surface", str(tmp_path), "--out", str(out), "--config", str(cfg), "--quiet"])
        assert rc == 0
        line = capsys.readouterr().out.strip().splitlines()[-1]
        assert line.startswith("surface: ior") and "valid px" in line
        r = SurfaceResult.load(out)
        assert r.depth.shape == (2, 32, 32)
        assert json.loads((out / "settings.json").read_text())["settings"]["config"]["iters"] == [3]
        # an existing result is not overwritten without --overwrite
        rc = main(
            [
                "surface",
                str(tmp_path / "front.npz"),
                str(tmp_path / "back.npz"),
                "--out",
                str(out),
                "--quiet",
            ]
        )
        assert rc == 2
        assert "exists" in capsys.readouterr().err

    def test_errors_are_one_line(self, tmp_path, capsys):
        rc = main(
            [
                "surface",
                str(tmp_path / "nope.npz"),
                str(tmp_path / "nope2.npz"),
                "--out",
                str(tmp_path / "o"),
            ]
        )
        err = capsys.readouterr().err.strip()
        assert rc == 2 and len(err.splitlines()) == 1 and "nope.npz" in err
        rc = main(["surface", "a", "b", "c", "--out", str(tmp_path / "o")])
        assert rc == 2 and "found 3 inputs" in capsys.readouterr().err
        bad = tmp_path / "bad.yaml"
        bad.write_text("nonsense_field: 1\n")
        (tmp_path / "d").mkdir()
        rc = main(
            ["surface", str(tmp_path / "d"), "--out", str(tmp_path / "o"), "--config", str(bad)]
        )
        assert rc == 2 and "nonsense_field" in capsys.readouterr().err

    def test_settings_are_checked(self, tmp_path, capsys):
        """--config, --set and the flags all go through PNCConfig.from_dict."""
        (tmp_path / "d").mkdir()
        base = ["surface", str(tmp_path / "d"), "--out", str(tmp_path / "o")]
        assert main([*base, "--set", "smoth_weight=1e-4"]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "--set: unknown field 'smoth_weight'" in err
        bad = tmp_path / "bad.yaml"
        bad.write_text("iters: 3\n")
        assert main([*base, "--config", str(bad)]) == 2
        assert f"{bad}: field 'iters': expected a list of integers, found 3" in (
            capsys.readouterr().err
        )
        for flag, value in (("--threads", "-2"), ("--scale", "0"), ("--smooth", "-1")):
            with pytest.raises(SystemExit) as info:
                main([*base, flag, value])
            err = capsys.readouterr().err
            assert info.value.code == 2 and f"argument {flag}: expected" in err


@pytest.mark.slow
class TestCliFromMattes:
    """The whole chain through the command line: patterns -> a simulated capture with two
    monitor positions and the object turned 0 and pi -> four mattes -> surface from the four
    mattes and the capture's calibration."""

    def test_four_mattes_and_a_capture(self, tmp_path, capsys):
        import yaml

        root = Path(__file__).resolve().parents[2]
        scene = yaml.safe_load((root / "configs/scenes/sphere_2pos.yaml").read_text())
        scene["rig"]["camera"] = {"width": 96, "height": 72, "fov_x": 0.30}
        scene["rig"]["turntable"] = {
            "axis_point": [0.0, 0.0, 0.1],
            "axis_dir": [0.0, 0.0, 1.0],
            "angles": [0.0, math.pi],
        }
        sp = tmp_path / "scene.yaml"
        sp.write_text(yaml.safe_dump(scene))
        plan, cap = tmp_path / "plan", tmp_path / "cap"
        q = ["--quiet"]
        assert main(["patterns", "--rig", str(sp), "--images", "120", "--out", str(plan), *q]) == 0
        assert main(["simulate", str(sp), "--patterns", str(plan), "--out", str(cap), *q]) == 0
        # one command solves the four views (2 turntable angles x 2 monitor positions), one
        # matte each, named by view index and monitor position, each recording its view
        assert main(["matte", str(cap), "--out", str(tmp_path / "m.npz"), *q]) == 0
        mattes = [str(tmp_path / f"m.view{v}.pos{p}.npz") for v in (0, 1) for p in (0, 1)]
        back_far = Matte.load(mattes[3]).meta["view"]
        assert back_far["index"] == 1 and back_far["monitor_position"] == 1
        assert back_far["turntable_angle"] == math.pi and back_far["turntable_angle_deg"] == 180.0
        cfg = tmp_path / "cfg.yaml"
        cfg.write_text("strides: [2, 1]\niters: [60, 30]\n")
        out = tmp_path / "surf"
        rc = main(
            ["surface", *mattes, "--capture", str(cap), "--out", str(out), "--config", str(cfg), *q]
        )
        assert rc == 0
        line = capsys.readouterr().out.strip().splitlines()[-1]
        assert line.startswith("surface: ior")
        r = SurfaceResult.load(out)
        # every solved point should lie on the ball (radius 50 mm about (0, 0, 0.1)), whichever
        # view it came from: the ball is symmetric about the turntable axis
        c = torch.tensor([0.0, 0.0, 0.1], dtype=r.points.dtype)
        dist = ((r.points - c).norm(dim=-1) - 0.05)[r.valid].abs()
        assert int(r.valid.sum()) > 1000
        # reached: median 0.65 mm, 90th percentile 0.83 mm, IOR 1.494 (96 x 72 pixels, 120
        # images per matte; 0.37 mm and 1.484 without the fine-grid IOR refinement; before the
        # silhouette included the dark rim: 3.3 mm and 1.385)
        assert float(dist.median()) < 1e-3
        assert float(dist.quantile(0.9)) < 1.5e-3
        assert abs(r.ior - 1.5) < 0.03
        # the same mattes as a list of pairs (the only pair of this capture): the same result
        out2 = tmp_path / "pairs"
        rc = main(
            ["surface", *mattes, "--capture", str(cap), "--out", str(out2), "--config", str(cfg),
             "--pairs", "all", *q]
        )  # fmt: skip
        assert rc == 0
        lines = capsys.readouterr().out.strip().splitlines()
        assert lines[-1].startswith("surface: 1 pair(s)")
        listing = json.loads((out2 / "pairs.json").read_text())["pairs"]
        assert [(p["front"], p["back"]) for p in listing] == [(0, 1)]
        r2 = SurfaceResult.load(out2 / listing[0]["folder"])
        assert torch.allclose(r2.depth, r.depth, atol=1e-9) and r2.ior == pytest.approx(r.ior)
        assert json.loads((out2 / "settings.json").read_text())["settings"]["pairs"] == "all"
