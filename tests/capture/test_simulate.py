"""Simulated captures: frames equal the virtual lab's render, noise is per-frame deterministic,
plans are followed, ground truth round-trips, outputs are never silently overwritten."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from torchrecon.capture import CameraCalib, Capture, CaptureManifest, FrameRecord
from torchrecon.capture.ground_truth import load_ground_truth
from torchrecon.capture.monitor_images import coordinate_image, named_monitor_image
from torchrecon.capture.simulate import frame_generator, simulate_capture
from torchrecon.cli import main
from torchrecon.errors import FormatError, TorchreconError
from torchrecon.fileio import read_image, write_image
from torchrecon.sim.scenes import load_scene

SCENES = Path(__file__).resolve().parents[2] / "configs" / "scenes"
SMALL = {
    "rig": {"camera": {"width": 48, "height": 36}, "monitor": {"n_rows": 64, "n_cols": 64}},
    "supersample": 1,
}
PNG16 = 0.5 / 65535 + 1e-6


@pytest.fixture(scope="module")
def scene():
    return load_scene(SCENES / "sphere.yaml", SMALL)


@pytest.fixture(scope="module")
def trace(scene):
    return scene.trace()


class TestSimulateCapture:
    def test_frames_equal_render(self, tmp_path, scene, trace):
        m = simulate_capture(
            scene, tmp_path, ["black", "white", "checker:8"], noise_sigma=0.0, progress=False
        )
        cap = Capture.open(tmp_path)
        assert len(cap) == 3 and m.source == "simulate"
        imgs = torch.stack(
            [named_monitor_image(s, 64, 64) for s in ("black", "white", "checker:8")]
        )
        expected = trace.render(imgs)
        assert float((cap.frames() - expected).abs().max()) <= PNG16
        # the sphere is in the picture: the white frame differs inside the object
        assert float(expected[1][trace.object_mask > 0.5].mean()) < 0.99

    def test_manifest_carries_calibration(self, tmp_path, scene):
        simulate_capture(scene, tmp_path, ["white"], progress=False)
        m = CaptureManifest.load(tmp_path)
        assert torch.allclose(m.cameras[0].K, scene.rig.cameras.K[0].double())
        assert torch.allclose(m.monitor.positions[0], scene.rig.monitor_positions[0].double())
        assert (m.monitor.n_rows, m.monitor.n_cols) == (64, 64)
        assert (
            m.frames[0].monitor_image is not None
            and (tmp_path / m.frames[0].monitor_image).is_file()
        )

    def test_noise_is_per_frame_deterministic(self, tmp_path, scene):
        a = simulate_capture(
            scene, tmp_path / "a", ["black", "white", "coords"], seed=3, batch=1, progress=False
        )
        simulate_capture(
            scene, tmp_path / "b", ["black", "white", "coords"], seed=3, batch=8, progress=False
        )
        simulate_capture(
            scene, tmp_path / "c", ["black", "white", "coords"], seed=4, progress=False
        )
        for f in a.frames:
            fa = (tmp_path / "a" / f.file).read_bytes()
            assert fa == (tmp_path / "b" / f.file).read_bytes()
            assert fa != (tmp_path / "c" / f.file).read_bytes()

    def test_noise_level(self, tmp_path, scene, trace):
        simulate_capture(
            scene, tmp_path, ["gray:0.25"], noise_sigma=0.02, seed=1, encoding="npy", progress=False
        )
        img = Capture.open(tmp_path).frame(0)
        clean = trace.render(named_monitor_image("gray:0.25", 64, 64, scene.rig.monitor.gamma))
        resid = (img - clean)[clean > 0.1]
        assert abs(float(resid.std()) - 0.02) < 0.002
        g = frame_generator(1, 0)
        assert torch.equal(
            torch.randn(5, generator=g), torch.randn(5, generator=frame_generator(1, 0))
        )

    def test_row_fast_path_matches_general_render(self, trace):
        from torchrecon.capture.simulate import render_monitor_images

        rows = torch.rand(2, 64, 1, 3, generator=torch.Generator().manual_seed(0)).expand(
            2, 64, 64, 3
        )
        general = trace.render(rows.contiguous())
        assert torch.allclose(render_monitor_images(trace, rows.contiguous()), general, atol=1e-5)
        cols = rows.transpose(1, 2).contiguous()
        assert torch.allclose(render_monitor_images(trace, cols), trace.render(cols), atol=1e-5)

    def test_ground_truth_round_trip(self, tmp_path, scene, trace):
        simulate_capture(scene, tmp_path, ["black"], progress=False)
        name, views = load_ground_truth(tmp_path)
        assert name == scene.name and len(views) == 1
        for key in ("monitor_rc", "weight", "object_mask", "front_point", "back_normal"):
            assert torch.equal(views[0].arrays[key], trace.as_dict()[key]), key

    def test_two_monitor_positions(self, tmp_path):
        scene = load_scene(SCENES / "sphere_2pos.yaml", SMALL)
        m = simulate_capture(scene, tmp_path, ["coords"], noise_sigma=0.0, progress=False)
        assert [f.monitor_position for f in m.frames] == [0, 1]
        assert len({f.file for f in m.frames}) == 2
        cap = Capture.open(tmp_path)
        # the moved monitor is seen differently through the sphere
        assert float((cap.frame(0) - cap.frame(1)).abs().max()) > 0.05

    def test_follows_a_plan(self, tmp_path, scene, trace):
        plan = tmp_path / "plan"
        images = [
            coordinate_image(64, 64),
            torch.rand(64, 64, 3, generator=torch.Generator().manual_seed(2)),
        ]
        frames = []
        for i, img in enumerate(images):
            write_image(plan / f"monitor/m{i}.png", img, "png16")
            frames.append(
                FrameRecord(
                    index=i,
                    file=f"photos/p{i}.png",
                    pattern={"kind": "custom", "i": i},
                    monitor_image=f"monitor/m{i}.png",
                )
            )

        CaptureManifest(
            cameras=[CameraCalib.from_camera(scene.rig.cameras)],
            frames=frames,
            patterns={"scheme": "custom", "n": 2},
            source="patterns",
        ).save(plan)
        out = tmp_path / "cap"
        m = simulate_capture(scene, out, [str(plan)], noise_sigma=0.0, progress=False)
        assert [f.file for f in m.frames] == ["photos/p0.png", "photos/p1.png"]
        assert m.patterns == {"scheme": "custom", "n": 2}
        assert [f.pattern for f in m.frames] == [
            {"kind": "custom", "i": 0},
            {"kind": "custom", "i": 1},
        ]
        shown = torch.stack(
            [read_image(plan / f"monitor/m{i}.png") for i in range(2)]
        )  # as quantised
        expected = trace.render(shown)
        assert float((Capture.open(out).frames() - expected).abs().max()) <= PNG16

    def test_saturates_once_after_noise(self, tmp_path):
        # the true radiance is 1.5 everywhere: a sensor with noise saturates every pixel
        bright = load_scene(SCENES / "sphere.yaml", {**SMALL, "ambient": [0.5, 0.5, 0.5]})
        simulate_capture(
            bright, tmp_path, ["white"], noise_sigma=0.05, encoding="npy", progress=False
        )
        img = Capture.open(tmp_path).frame(0)
        outside = bright.trace().object_mask == 0
        assert float((img[outside] == 1.0).float().mean()) == 1.0

    def test_plan_on_a_turntable_scene(self, tmp_path):
        scene = load_scene(
            SCENES / "glass.yaml", {**SMALL, "rig": {**SMALL["rig"], "monitor_positions": [0.0]}}
        )
        plan = tmp_path / "plan"
        frames = []
        for i in range(2):
            write_image(plan / f"monitor/m{i}.png", torch.full((64, 64, 3), 0.3 * (i + 1)), "png8")
            frames.append(
                FrameRecord(index=i, file=f"photos/p{i}.png", monitor_image=f"monitor/m{i}.png")
            )
        CaptureManifest(cameras=[CameraCalib.from_camera(scene.rig.cameras)], frames=frames).save(
            plan
        )
        m = simulate_capture(
            scene, tmp_path / "cap", [str(plan)], angles=[0, 1, 2], noise_sigma=0.0, progress=False
        )
        angles = list(scene.rig.turntable.angles)[:3]
        assert len(m.frames) == 6 and len({f.file for f in m.frames}) == 6
        assert [f.turntable_angle for f in m.frames] == [a for a in angles for _ in range(2)]
        assert m.frames[2].file == "photos/v01/p0.png"
        _, gt = load_ground_truth(tmp_path / "cap")
        assert [v.turntable_angle for v in gt] == angles

    def test_refuses_to_overwrite(self, tmp_path, scene):
        simulate_capture(scene, tmp_path, ["black"], progress=False)
        with pytest.raises(TorchreconError, match="--overwrite"):
            simulate_capture(scene, tmp_path, ["white"], progress=False)
        simulate_capture(scene, tmp_path, ["white"], overwrite=True, progress=False)
        assert CaptureManifest.load(tmp_path).frames[0].pattern["spec"] == "white"

    def test_bad_pattern_names_what_is_allowed(self, tmp_path, scene):
        with pytest.raises(FormatError, match="checker"):
            simulate_capture(scene, tmp_path, ["stripes"], progress=False)
        with pytest.raises(FormatError, match="gray:V"):
            simulate_capture(scene, tmp_path, ["gray:x"], progress=False)

    def test_wrong_size_monitor_image(self, tmp_path, scene):
        write_image(tmp_path / "small.png", torch.zeros(8, 8, 3))
        with pytest.raises(FormatError, match="64x64"):
            simulate_capture(scene, tmp_path / "o", [str(tmp_path / "small.png")], progress=False)


class TestSimulateCLI:
    def test_end_to_end(self, tmp_path, capsys):
        rc = main(
            [
                "simulate",
                str(SCENES / "sphere.yaml"),
                "--out",
                str(tmp_path / "c"),
                "--patterns",
                "black",
                "checker:8",
                "--set",
                "rig.camera.width=48",
                "--set",
                "rig.camera.height=36",
                "--set",
                "supersample=1",
                "--quiet",
            ]
        )
        assert rc == 0
        assert "2 frames of 48x36" in capsys.readouterr().out
        cap = Capture.open(tmp_path / "c")
        assert cap.frame(1).shape == (36, 48, 3)

    def test_existing_output_is_one_line_error(self, tmp_path, capsys):
        args = [
            "simulate",
            str(SCENES / "sphere.yaml"),
            "--out",
            str(tmp_path),
            "--patterns",
            "black",
            "--set",
            "rig.camera.width=16",
            "--set",
            "rig.camera.height=12",
            "--quiet",
        ]
        (tmp_path / "x").write_text("occupied")
        assert main(args) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--overwrite" in err[0]

    def test_bad_set(self, tmp_path, capsys):
        assert (
            main(
                [
                    "simulate",
                    str(SCENES / "sphere.yaml"),
                    "--out",
                    str(tmp_path / "o"),
                    "--patterns",
                    "black",
                    "--set",
                    "novalue",
                ]
            )
            == 2
        )
        assert "KEY=VALUE" in capsys.readouterr().err


class TestDenseFootprints:
    """``footprints="dense"``: the frames of the adaptively supersampled trace (the matting
    benchmark's unkind lab), the ground truth of the fixed one."""

    SMALL_RIM = {
        "rig": {"camera": {"width": 40, "height": 30}, "monitor": {"n_rows": 64, "n_cols": 64}}
    }

    def test_frames_equal_the_dense_render(self, tmp_path):
        sc = load_scene(SCENES / "sphere_rim.yaml", self.SMALL_RIM)
        specs = ["black", "white", "checker:4"]
        m = simulate_capture(
            sc, tmp_path, specs, noise_sigma=0.0, progress=False, footprints="dense",
            max_supersample=8,
        )  # fmt: skip
        assert m.extra["footprints"] == "dense" and m.extra["max_supersample"] == 8
        imgs = torch.stack([named_monitor_image(s, 64, 64) for s in specs])
        dense = sc.trace_footprints(max_supersample=8).render(imgs)
        frames = Capture.open(tmp_path).frames()
        assert float((frames - dense).abs().max()) <= PNG16
        # the dense frames are not the fixed-sample ones: the rim pixels integrate more rays
        fixed = sc.trace().render(imgs)
        assert float((frames - fixed).abs().max()) > 0.01
        # the ground truth is the fixed trace's
        _, views = load_ground_truth(tmp_path)
        assert torch.allclose(
            torch.as_tensor(views[0].arrays["object_mask"]).float(), sc.trace().object_mask.float()
        )

    def test_cli_bounds(self, tmp_path, capsys):
        args = ["simulate", str(SCENES / "sphere_rim.yaml"), "--out", str(tmp_path / "o"),
                "--patterns", "black", "--footprints", "dense"]  # fmt: skip
        for bad, says in ((["--max-supersample", "1"], "2..64"), (["--gap", "0"], "--gap")):
            with pytest.raises(SystemExit) as exc:
                main([*args, *bad])
            assert exc.value.code == 2 and says in capsys.readouterr().err
        assert not (tmp_path / "o").exists()
