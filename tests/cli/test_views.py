"""One way to name a view in every command: ``--views`` (all, indices, degrees with a tolerance),
``matte`` over a multi-view capture (one matte per view, recorded in its metadata) and the
surface views built from a capture by the library."""

from __future__ import annotations

import argparse
import math

import pytest
import torch

from tests.devices.scenes import write_scene
from torchrecon.capture.format import CaptureManifest, view_angles
from torchrecon.cli import main
from torchrecon.cli._args import parse_views
from torchrecon.errors import FormatError, TorchreconError
from torchrecon.geometry.transforms import rotation_about_axis
from torchrecon.matting.matte import Matte
from torchrecon.surface import RayCorrespondences, correspondences_from_capture

Q = ["--quiet"]


class TestParseViews:
    def test_forms(self):
        assert parse_views("all").is_all and parse_views(None).is_all
        assert parse_views("0,2").items == (0, 2)
        assert parse_views("180deg").items == (180.0,)
        assert parse_views("0deg, 180deg").items == (0.0, 180.0)
        assert parse_views("0:360:90deg").items == (0.0, 90.0, 180.0, 270.0)
        assert parse_views("1,-45.5deg").items == (1, -45.5)
        items = parse_views("0deg,1").items
        assert isinstance(items[0], float) and isinstance(items[1], int)

    @pytest.mark.parametrize(
        "text", ["3.1416", "pi", "180rad", "-", "0:10deg", "0:10:0deg", ",", "nandeg"]
    )
    def test_bad_text_is_an_argparse_error(self, text):
        with pytest.raises(argparse.ArgumentTypeError, match="expected"):
            parse_views(text)

    def test_resolve_indices_and_degrees(self):
        angles = [0.0, math.pi / 2, math.pi, 3 * math.pi / 2]
        assert parse_views("all").resolve(angles, "x") == [0, 1, 2, 3]
        assert parse_views("2,0").resolve(angles, "x") == [2, 0]
        assert parse_views("90deg,180.05deg").resolve(angles, "x") == [1, 2]
        assert parse_views("360deg,-90deg").resolve(angles, "x") == [0, 3]  # angles wrap
        # the old pitfall: a radian value typed to 4 digits names the view by its degrees
        assert parse_views(f"{math.degrees(3.1416):.3f}deg").resolve(angles, "x") == [2]

    def test_near_miss_names_the_nearest_views(self):
        angles = [0.0, math.pi / 2, math.pi]
        with pytest.raises(TorchreconError) as e:
            parse_views("100deg").resolve(angles, "capture cap")
        msg = str(e.value)
        assert "capture cap has no view at 100deg" in msg and "view 1 at 90deg" in msg
        assert "view 2 at 180deg" in msg and "\n" not in msg

    def test_index_out_of_range(self):
        with pytest.raises(
            TorchreconError, match=r"has 2 view\(s\) \(indices 0..1\), found index 5"
        ):
            parse_views("5").resolve([0.0, 1.0], "scene 'x'")

    def test_angles_rad(self):
        assert parse_views("all").angles_rad() is None
        assert parse_views("0:90:45deg").angles_rad() == [0.0, math.pi / 4]
        with pytest.raises(TorchreconError, match="name the angles in degrees"):
            parse_views("0,1").angles_rad()


class TestAcquireViews:
    class _Table:
        def __init__(self, angles):
            self.angles = angles

        def default_angles(self):
            return self.angles

    def test_indices_count_the_turntables_angles_and_degrees_are_taken_as_given(self):
        from torchrecon.cli.acquire import _view_angles

        table = self._Table([0.0, math.pi])
        assert _view_angles(None, table, "sim:") is None
        assert _view_angles(parse_views("all"), table, "sim:") is None
        assert _view_angles(parse_views("1"), table, "sim:") == [math.pi]
        assert _view_angles(parse_views("0,45deg"), table, "sim:") == [0.0, math.pi / 4]
        with pytest.raises(TorchreconError, match="found index 2"):
            _view_angles(parse_views("2"), table, "sim:")
        # a turntable without its own angles (or none): degrees only
        assert _view_angles(
            parse_views("0:90:30deg"), self._Table(None), "serial:"
        ) == pytest.approx([0.0, math.pi / 6, math.pi / 3])
        with pytest.raises(TorchreconError, match="in degrees"):
            _view_angles(parse_views("1"), None, None)

    def test_cli_takes_the_views_named(self, tmp_path, capsys):
        scene = write_scene(tmp_path / "scene.yaml")
        base = ["acquire", "black", "white", "--camera", f"sim:{scene}", "--display",
                f"sim:{scene}", "--turntable", f"sim:{scene}", *Q]  # fmt: skip
        assert main([*base, "--out", str(tmp_path / "a"), "--views", "1"]) == 0
        man = CaptureManifest.load(tmp_path / "a")
        assert [f.turntable_angle for f in man.frames] == [math.pi] * 4  # 2 positions x 2 images
        assert main([*base, "--out", str(tmp_path / "b"), "--views", "90deg"]) == 0
        assert {f.turntable_angle for f in CaptureManifest.load(tmp_path / "b").frames} == {
            math.pi / 2
        }
        assert main([*base, "--out", str(tmp_path / "c"), "--views", "4"]) == 2
        assert "found index 4" in capsys.readouterr().err

    def test_config_angles_deg_and_views(self, tmp_path):
        from torchrecon.cli.acquire import apply_config

        keys = ("camera", "display", "turntable", "rig", "settle", "burst", "exposure", "gain",
                "timeout", "encoding", "views", "monitor_positions")  # fmt: skip
        for text, want in (("angles_deg: [0, 90]", (0.0, 90.0)), ("views: '1,45deg'", (1, 45.0))):
            cfg = tmp_path / "rig.yaml"
            cfg.write_text(f"camera: 'sim:x'\ndisplay: 'sim:x'\n{text}\n")
            args = argparse.Namespace(config=cfg, **{k: None for k in keys})
            apply_config(args)
            assert args.views.items == want


@pytest.fixture(scope="module")
def four_views(tmp_path_factory):
    """A tiny capture with 2 turntable angles (0, pi) x 2 monitor positions and its 4 mattes."""
    root = tmp_path_factory.mktemp("views")
    scene = write_scene(root / "scene.yaml")
    plan, cap = root / "plan", root / "cap"
    assert main(["patterns", "--rig", scene, "--images", "16", "--out", str(plan), *Q]) == 0
    assert main(["simulate", scene, "--patterns", str(plan), "--out", str(cap), *Q]) == 0
    assert main(["matte", str(cap), "--out", str(root / "m.npz"), *Q]) == 0
    return root, scene, plan, cap


class TestSimulateViews:
    def test_one_view_by_index(self, four_views, tmp_path):
        _, scene, plan, _ = four_views
        out = tmp_path / "c"
        args = ["simulate", scene, "--patterns", str(plan), "--out", str(out), "--views", "1"]
        assert main([*args, "--no-ground-truth", *Q]) == 0
        man = CaptureManifest.load(out)
        assert {f.turntable_angle for f in man.frames} == {math.pi}

    def test_near_miss_is_one_line(self, four_views, tmp_path, capsys):
        _, scene, plan, _ = four_views
        args = ["simulate", scene, "--patterns", str(plan), "--out", str(tmp_path / "c")]
        assert main([*args, "--views", "90deg", *Q]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "no view at 90deg" in err and "view 0 at 0deg" in err


class TestMatteViews:
    def test_every_view_one_matte_each(self, four_views):
        root, _, _, cap = four_views
        assert view_angles(CaptureManifest.load(cap).frames) == [0.0, math.pi]
        for v, angle in enumerate((0.0, math.pi)):
            for p in (0, 1):
                m = Matte.load(root / f"m.view{v}.pos{p}.npz")
                assert m.meta["view"] == {
                    "index": v,
                    "camera": 0,
                    "monitor_position": p,
                    "turntable_angle": angle,
                    "turntable_angle_deg": math.degrees(angle),
                }
        assert not (root / "m.npz").exists()

    def test_library_records_the_view(self, four_views):
        """``extract_matte`` (no CLI) records the view it solved, the first frame's by default."""
        from torchrecon.matting import MattingConfig
        from torchrecon.matting.matte import extract_matte

        _, _, _, cap = four_views
        cfg = MattingConfig(chunk=4096)
        m = extract_matte(cap, cfg)
        assert m.meta["view"] == {
            "camera": 0,
            "monitor_position": 0,
            "turntable_angle": 0.0,
            "turntable_angle_deg": 0.0,
        }
        view = {"camera": 0, "monitor_position": 1, "turntable_angle": math.pi}
        m = extract_matte(cap, cfg, view=view)
        assert m.meta["view"] == dict(view, turntable_angle_deg=180.0)

    def test_one_view_asked_for(self, four_views, tmp_path, capsys):
        _, _, _, cap = four_views
        out = tmp_path / "one.npz"
        args = [
            "matte",
            str(cap),
            "--out",
            str(out),
            "--views",
            "180deg",
            "--monitor-position",
            "1",
        ]
        assert main([*args, *Q]) == 0
        assert capsys.readouterr().out.startswith("matte: solved")
        m = Matte.load(out)
        assert m.meta["view"]["index"] == 1 and m.meta["view"]["monitor_position"] == 1

    def test_same_matte_as_the_multi_view_run(self, four_views, tmp_path):
        root, _, _, cap = four_views
        out = tmp_path / "v0.npz"
        assert (
            main(
                [
                    "matte",
                    str(cap),
                    "--out",
                    str(out),
                    "--views",
                    "0",
                    "--monitor-position",
                    "0",
                    *Q,
                ]
            )
            == 0
        )
        a, b = Matte.load(out), Matte.load(root / "m.view0.pos0.npz")
        assert torch.equal(a.row_w, b.row_w) and torch.equal(a.F, b.F)

    def test_several_views_asked_for(self, four_views, tmp_path):
        _, _, _, cap = four_views
        out = tmp_path / "pos0.npz"
        assert main(["matte", str(cap), "--out", str(out), "--monitor-position", "0", *Q]) == 0
        assert sorted(p.name for p in tmp_path.glob("*.npz")) == [
            "pos0.view0.pos0.npz",
            "pos0.view1.pos0.npz",
        ]

    def test_errors(self, four_views, tmp_path, capsys):
        _, _, _, cap = four_views
        base = ["matte", str(cap), "--out", str(tmp_path / "x.npz"), *Q]
        assert main([*base, "--views", "181deg"]) == 2
        err = capsys.readouterr().err.strip()
        assert "no view at 181deg" in err and "nearest: view 1 at 180deg" in err
        assert main([*base, "--views", "2"]) == 2
        assert "found index 2" in capsys.readouterr().err
        assert main([*base, "--monitor-position", "3"]) == 2
        assert "monitor positions [0, 1]" in capsys.readouterr().err
        with pytest.raises(SystemExit):  # an argparse error (exit 2): radians are not a form
            main([*base, "--views", "3.1416"])
        (tmp_path / "x.view0.pos1.npz").write_bytes(b"")
        assert main(base) == 2
        err = capsys.readouterr().err
        assert "x.view0.pos1.npz" in err and "--overwrite" in err


class TestSurfaceViewsFromCapture:
    def _mattes(self, root):
        return {(v, p): Matte.load(root / f"m.view{v}.pos{p}.npz") for v in (0, 1) for p in (0, 1)}

    def test_library_matches_the_hand_built_views(self, four_views):
        root, _, _, cap = four_views
        mattes = self._mattes(root)
        views = correspondences_from_capture(cap, mattes, dtype=torch.float64)
        assert [v.turntable_angle for v in views] == [0.0, math.pi]
        man = CaptureManifest.load(cap)
        cc = man.cameras[0]
        from torchrecon.geometry.cameras import PinholeCamera

        cam = PinholeCamera(cc.K, cc.T_world_cam, cc.width, cc.height)
        axp = man.turntable.point
        axd = man.turntable.dir
        for k, angle in enumerate((0.0, math.pi)):
            ref = RayCorrespondences.from_mattes(
                mattes[(k, 0)], mattes[(k, 1)], cam, man.monitor, man.monitor.positions[0],
                man.monitor.positions[1], T_obj_world=rotation_about_axis(axp, axd, -angle),
                turntable_angle=angle, axis_point=axp, axis_dir=axd,
            )  # fmt: skip
            assert torch.equal(views[k].in_point, ref.in_point)
            assert torch.equal(views[k].in_dir, ref.in_dir)
            assert torch.equal(views[k].valid, ref.valid)
        # the front view (angle 0) sees the ball from -y; the back view from +y, in the object frame
        assert (
            float(views[0].camera.T_world_cam[0, 1, 3])
            < 0
            < float(views[1].camera.T_world_cam[0, 1, 3])
        )

    def test_only_some_views(self, four_views):
        root, _, _, cap = four_views
        mattes = self._mattes(root)
        (back,) = correspondences_from_capture(CaptureManifest.load(cap), mattes, [1])
        assert back.turntable_angle == math.pi and back.in_point.dtype == torch.float32

    def test_errors(self, four_views):
        root, _, _, cap = four_views
        mattes = self._mattes(root)
        swapped = {(0, 0): mattes[(1, 0)], (0, 1): mattes[(0, 1)]}
        with pytest.raises(
            FormatError, match="solved for the view at 180deg, expected the view at 0deg"
        ):
            correspondences_from_capture(cap, swapped)
        with pytest.raises(FormatError, match="monitor position 1, expected 0"):
            correspondences_from_capture(cap, {(0, 0): mattes[(0, 1)], (0, 1): mattes[(0, 1)]})
        with pytest.raises(FormatError, match="expected a matte of view 1 at monitor position 1"):
            correspondences_from_capture(cap, {k: v for k, v in mattes.items() if k != (1, 1)})
        with pytest.raises(FormatError, match="view 2: expected 0..1"):
            correspondences_from_capture(cap, mattes, [2])
        with pytest.raises(FormatError, match="camera: expected 0..0"):
            correspondences_from_capture(cap, mattes, camera=1)

    def test_cli_views(self, four_views, tmp_path, capsys):
        root, _, _, cap = four_views
        ins = [str(root / f"m.view{v}.pos{p}.npz") for v in (0, 1) for p in (0, 1)]
        base = ["surface", *ins, "--capture", str(cap), "--out", str(tmp_path / "s"), *Q]
        assert main([*base, "--views", "0,0"]) == 2
        assert "expected two different views" in capsys.readouterr().err
        assert main([*base, "--views", "0deg,90deg"]) == 2
        assert "no view at 90deg" in capsys.readouterr().err
        two = ["surface", "f.npz", "b.npz", "--views", "0,1", "--out", str(tmp_path / "t"), *Q]
        assert main(two) == 2 and "correspondence files already hold" in capsys.readouterr().err
        assert main([*base, "--views", "1,0"]) == 2  # the mattes were solved for views 0 then 1
        assert "solved for the view at 0deg, expected the view at 180deg" in capsys.readouterr().err


class TestMatteInterrupted:
    """Ctrl-C in ``matte``: what was kept and how to go on, status 130, no traceback; ``--resume``
    solves only the views not finished with the same settings."""

    def _count_solves(self, monkeypatch, interrupt_at: int | None = None) -> list:
        import torchrecon.cli.matte as matte_cli

        calls, solve = [], matte_cli._solve_view

        def counted(*a, **k):
            calls.append(a[4])
            if interrupt_at is not None and len(calls) == interrupt_at:
                raise KeyboardInterrupt
            return solve(*a, **k)

        monkeypatch.setattr(matte_cli, "_solve_view", counted)
        return calls

    def test_keeps_finished_views_and_resumes(self, four_views, tmp_path, capsys, monkeypatch):
        root, _, _, cap = four_views
        out = tmp_path / "m.npz"
        base = ["matte", str(cap), "--out", str(out), *Q]
        self._count_solves(monkeypatch, interrupt_at=3)
        assert main(base) == 130
        err = capsys.readouterr().err.strip()
        kept = [tmp_path / "m.view0.pos0.npz", tmp_path / "m.view0.pos1.npz"]
        assert f"interrupted; kept the 2 finished of 4 mattes ({kept[0]}, {kept[1]})" in err
        assert "the same command with --resume" in err and "Traceback" not in err
        assert len(err.splitlines()) == 1
        assert all(p.is_file() for p in kept) and not list(tmp_path.glob("m.view1.*"))
        assert main(base) == 2 and "--resume" in capsys.readouterr().err
        calls = self._count_solves(monkeypatch)
        assert main([*base, "--resume"]) == 0
        assert calls == [tmp_path / "m.view1.pos0.npz", tmp_path / "m.view1.pos1.npz"]
        assert f"matte: kept {kept[0]} (finished before with the same settings)" in (
            capsys.readouterr().out
        )
        for v in (0, 1):  # the same mattes as one uninterrupted run
            for p in (0, 1):
                name = f"m.view{v}.pos{p}.npz"
                a, b = Matte.load(tmp_path / name), Matte.load(root / name)
                assert torch.equal(a.F, b.F) and torch.equal(a.row_w, b.row_w)
        # other settings: nothing is kept
        calls = self._count_solves(monkeypatch)
        assert main([*base, "--resume", "--groups", "1"]) == 0
        assert len(calls) == 4
        assert "again (unfinished, or made with other settings)" in capsys.readouterr().out

    def test_interrupted_before_any_matte(self, four_views, tmp_path, capsys, monkeypatch):
        _, _, _, cap = four_views
        self._count_solves(monkeypatch, interrupt_at=1)
        argv = ["matte", str(cap), "--out", str(tmp_path / "m.npz"), "--views", "0"]
        assert main([*argv, "--monitor-position", "0", *Q]) == 130
        err = capsys.readouterr().err
        assert "interrupted; kept nothing" in err and "Traceback" not in err
        assert not list(tmp_path.iterdir())
