"""Monitor images generated from a capture plan: equal to what ``patterns --write-images``
writes (and to the matting stage's ``CapturePlan.display_image``), bit for bit after the display
quantisation; plan folders without image files work for simulate, acquire and replay."""

from __future__ import annotations

import json
import shutil

import pytest
import torch

from tests.devices.scenes import write_scene
from torchrecon.capture.format import Capture, CaptureManifest
from torchrecon.capture.monitor_images import PlanImages, monitor_image
from torchrecon.capture.rig import RigCalib
from torchrecon.capture.simulate import simulate_capture
from torchrecon.cli import main
from torchrecon.cli.patterns import write_plan_folder
from torchrecon.errors import FormatError
from torchrecon.fileio import encode_image
from torchrecon.matting.plan import make_plan
from torchrecon.sim.scenes import load_scene


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> str:
    return write_scene(
        tmp_path_factory.mktemp("mi") / "one.yaml",
        **{"rig.turntable": None, "rig.monitor_positions": [0.0]},
    )


@pytest.fixture(scope="module")
def plans(tmp_path_factory, scene):
    """The same 14-image plan (2 grey frames) written without and with its monitor PNGs."""
    root = tmp_path_factory.mktemp("plans")
    args = ["patterns", "--rig", scene, "--images", "14", "--gray", "2", "--quiet"]
    assert main([*args, "--out", str(root / "bare")]) == 0
    assert main([*args, "--out", str(root / "png"), "--write-images"]) == 0
    return root / "bare", root / "png"


class TestEqualToTheWrittenImages:
    @pytest.mark.parametrize(
        "shape, images, regions, gray",
        [((64, 64), 40, 4, 3), ((37, 53), 30, 2, 2), ((20, 90), 16, 1, 0)],
    )
    @pytest.mark.parametrize("bits", [8, 16])
    @pytest.mark.parametrize("gamma", [2.2, 1.0, 1.8])
    def test_every_frame_equals_the_plan_display_image(
        self, shape, images, regions, gray, bits, gamma
    ):
        plan = make_plan(*shape, images, regions=regions, n_gray=gray, seed=3)
        got = monitor_image(plan, list(range(plan.n_images)), gamma=gamma, bits=bits)
        assert got.shape == (plan.n_images, *shape, 3) and got.dtype == torch.float32
        for i, pat in enumerate(plan.frames):
            assert torch.equal(got[i], plan.display_image(pat, gamma, bits)), (i, pat)

    def test_a_1024_monitor_plan(self):
        # the benchmark's monitor: a sample of the 320-image plan's frames, whole images
        plan = make_plan(1024, 1024, 320, seed=0)
        idx = [0, 1, 2, 3, 100, 160, 161, 250, 319]
        got = monitor_image(plan, idx, gamma=2.2, bits=8)
        for j, i in enumerate(idx):
            assert torch.equal(got[j], plan.display_image(plan.frames[i], 2.2, 8))

    def test_batched_single_and_deterministic(self):
        plan = make_plan(24, 40, 20, n_gray=1)
        batch = monitor_image(plan, [7, 2, 15, 2], gamma=2.2)
        assert torch.equal(batch[1], batch[3])
        for j, i in enumerate([7, 2, 15, 2]):
            assert torch.equal(batch[j], monitor_image(plan, i, gamma=2.2))
        assert torch.equal(batch, monitor_image(plan, torch.tensor([7, 2, 15, 2]), gamma=2.2))
        f64 = monitor_image(plan, [7], gamma=2.2, dtype=torch.float64)
        assert f64.dtype == torch.float64 and torch.equal(f64.float(), batch[:1])

    def test_png_bytes_equal_to_the_writer_of_the_images(self, plans):
        """Each PNG ``--write-images`` writes is, byte for byte, the encoding of the matting
        stage's display image of its frame (what every plan folder held before)."""
        bare, png = plans
        man = CaptureManifest.load(png)
        plan = make_plan(man.monitor.n_rows, man.monitor.n_cols, 14, n_gray=2)
        assert man.patterns == {**plan.to_json(), "display": man.patterns["display"]}
        for i, f in enumerate(man.frames):
            want = encode_image(
                plan.display_image(plan.frames[i], man.monitor.gamma, 8), ".png", "png8"
            )
            assert (png / f.monitor_image).read_bytes() == want, f.monitor_image

    def test_plan_folder_without_images(self, plans):
        bare, png = plans
        man_b, man_p = CaptureManifest.load(bare), CaptureManifest.load(png)
        assert all(f.monitor_image is None for f in man_b.frames)
        assert not (bare / "monitor").exists()
        assert [f.file for f in man_b.frames] == [f.file for f in man_p.frames]
        assert man_b.patterns == man_p.patterns  # gamma and bits recorded: the images follow
        imgs = PlanImages.from_manifest(man_b)
        assert len(imgs) == 14 and imgs.gamma == man_b.monitor.gamma and imgs.bits == 8
        from torchrecon.fileio import read_image

        for i, f in enumerate(man_p.frames):
            assert torch.equal(monitor_image(man_b, i), read_image(png / f.monitor_image, 3))


class TestBadPlans:
    def test_other_scheme_version_and_fields(self):
        good = make_plan(16, 16, 10).to_json()
        with pytest.raises(FormatError, match="scheme"):
            PlanImages.from_plan({**good, "scheme": "gray-code"})
        with pytest.raises(FormatError, match="version"):
            PlanImages.from_plan({**good, "version": 7})
        with pytest.raises(FormatError, match=r"patterns\.xi: expected 0 < xi <= 0.5"):
            PlanImages.from_plan({**good, "xi": 0.9})
        with pytest.raises(FormatError, match=r"patterns\.row: expected regions"):
            PlanImages.from_plan({**good, "row": {"regions": 4, "period": 3}})

    def test_frames_out_of_range_or_from_files(self):
        plan = PlanImages.from_plan(make_plan(16, 16, 10).to_json())
        with pytest.raises(FormatError, match=r"expected frames 0\.\.9, found 10"):
            plan.images(10)
        with pytest.raises(FormatError, match="row frame id t: expected 0..8, found 99"):
            PlanImages.from_plan(make_plan(16, 16, 10).to_json(), [{"kind": "row", "t": 99}])
        img = PlanImages.from_plan(make_plan(16, 16, 10).to_json(), [{"kind": "image"}])
        assert not img.renders(0)
        with pytest.raises(FormatError, match="needs its monitor image file"):
            img.images(0)


class TestConsumersOfPlanFolders:
    def test_simulate_is_identical_with_and_without_image_files(self, tmp_path, scene, plans):
        bare, png = plans
        sc = load_scene(scene)
        simulate_capture(sc, tmp_path / "a", [str(bare)], seed=2, progress=False)
        simulate_capture(sc, tmp_path / "b", [str(png)], seed=2, progress=False)
        ma, mb = CaptureManifest.load(tmp_path / "a"), CaptureManifest.load(tmp_path / "b")
        assert len(ma.frames) == 14 and [f.file for f in ma.frames] == [f.file for f in mb.frames]
        for f in ma.frames:
            assert (tmp_path / "a" / f.file).read_bytes() == (tmp_path / "b" / f.file).read_bytes()
        assert not (tmp_path / "a" / "monitor").exists()  # no 430 MB copied into each capture

    def test_wrong_monitor_image_file_is_one_line(self, tmp_path, scene, plans):
        _, png = plans
        plan = tmp_path / "plan"
        shutil.copytree(png, plan)
        man = CaptureManifest.load(plan)
        a, b = man.frames[5].monitor_image, man.frames[6].monitor_image
        (plan / a).write_bytes((png / b).read_bytes())  # frame 5's file holds frame 6's image
        rc = main(
            ["simulate", scene, "--patterns", str(plan), "--out", str(tmp_path / "c"), "--quiet"]
        )
        assert rc == 2

        with pytest.raises(
            FormatError, match=r"is not the image of its frame's pattern \{'kind': 'row'"
        ):
            simulate_capture(load_scene(scene), tmp_path / "d", [str(plan)], progress=False)

    def test_missing_monitor_image_file_is_one_line(self, tmp_path, plans, scene):
        _, png = plans
        plan = tmp_path / "plan"
        shutil.copytree(png, plan)
        (plan / CaptureManifest.load(plan).frames[3].monitor_image).unlink()
        with pytest.raises(
            FormatError,
            match="frame 3: monitor image .* is missing .*drop the frame's monitor_image",
        ):
            simulate_capture(load_scene(scene), tmp_path / "d", [str(plan)], progress=False)

    def test_plan_of_another_monitor_is_refused(self, tmp_path, plans, scene):
        bare, _ = plans
        plan = tmp_path / "plan"
        shutil.copytree(bare, plan)
        doc = json.loads((plan / "capture.json").read_text())
        other = make_plan(16, 16, 14, n_gray=2)
        doc["patterns"] = {**other.to_json(), "display": doc["patterns"]["display"]}
        for f, pat in zip(doc["frames"], other.frames):
            f["pattern"] = pat
        (plan / "capture.json").write_text(json.dumps(doc))
        with pytest.raises(
            FormatError, match="its monitor images are 16x16, the monitor has 32x32"
        ):
            simulate_capture(load_scene(scene), tmp_path / "d", [str(plan)], progress=False)

    def test_replay_check_accepts_the_plan_images(self, tmp_path, scene, plans):
        bare, _ = plans
        simulate_capture(load_scene(scene), tmp_path / "sim", [str(bare)], seed=2, progress=False)
        args = ["acquire", str(bare), "--camera", f"replay:{tmp_path / 'sim'}",
                "--display", f"replay:{tmp_path / 'sim'}?check=1", "--out", str(tmp_path / "acq"),
                "--quiet"]  # fmt: skip
        assert main(args) == 0
        a, b = Capture.open(tmp_path / "sim"), Capture.open(tmp_path / "acq")
        assert torch.equal(a.frames(), b.frames())
        from torchrecon.devices import open_display

        disp = open_display(f"replay:{tmp_path / 'sim'}?check=1")
        disp.show(monitor_image(CaptureManifest.load(bare), 9))
        with pytest.raises(Exception, match="none of the recorded monitor images"):
            disp.show(torch.full((32, 32, 3), 0.3))


def test_write_plan_folder_default_writes_no_images(tmp_path, scene):
    rig = RigCalib.from_virtual_rig(load_scene(scene).rig)
    man = write_plan_folder(rig, make_plan(32, 32, 10), tmp_path / "p", progress=False)
    assert all(f.monitor_image is None for f in man.frames)
    assert sorted(p.name for p in (tmp_path / "p").iterdir()) == ["capture.json"]


class TestGammaFromAPlanCapture:
    """``calibrate gamma`` reads the shown images through ``shown_image``: a plan's grey frames
    need no monitor image files, and a wrong or missing file is one line naming the frame."""

    @pytest.fixture(scope="class")
    @classmethod
    def gray_capture(cls, tmp_path_factory):
        import yaml

        from tests.calib.test_calib import EMPTY_SCENE

        root = tmp_path_factory.mktemp("gamma")
        scene = root / "bare.yaml"
        scene.write_text(
            yaml.safe_dump(
                {
                    **EMPTY_SCENE,
                    "rig": {
                        **EMPTY_SCENE["rig"],
                        "camera": {"width": 40, "height": 30, "fov_x": 0.8},
                    },
                }
            )
        )
        args = ["patterns", "--rig", str(scene), "--images", "12", "--gray", "6", "--quiet"]
        assert main([*args, "--out", str(root / "plan")]) == 0
        sim = ["simulate", str(scene), "--patterns", str(root / "plan"), "--quiet"]
        assert main([*sim, "--out", str(root / "cap")]) == 0
        return root

    def test_gamma_of_the_scene_from_plan_grey_frames(self, gray_capture, capsys):
        rig = gray_capture / "rig.json"
        assert main(["calibrate", "gamma", str(gray_capture / "cap"), "--rig", str(rig)]) == 0
        from torchrecon.capture.rig import RigFile

        assert abs(RigFile.load(rig).monitor.gamma - 2.4) < 0.01

    def test_wrong_or_missing_monitor_image_entry(self, gray_capture, tmp_path, capsys):
        from torchrecon.fileio import write_image

        cap = tmp_path / "cap"
        shutil.copytree(gray_capture / "cap", cap)
        doc = json.loads((cap / "capture.json").read_text())
        doc["frames"][3]["monitor_image"] = "monitor/m3.png"
        (cap / "capture.json").write_text(json.dumps(doc))
        rig = ["--rig", str(tmp_path / "rig.json")]
        assert main(["calibrate", "gamma", str(cap), *rig]) == 2
        err = capsys.readouterr().err.strip()
        assert err.endswith("frame 3: its monitor image monitor/m3.png is missing"), err
        write_image(cap / "monitor/m3.png", torch.full((240, 320, 3), 0.9), "png8")
        assert main(["calibrate", "gamma", str(cap), *rig]) == 2
        err = capsys.readouterr().err.strip()
        assert (
            "frame 3: its monitor image monitor/m3.png is not the image of its pattern {'kind': 'gray'"
            in err
        )


def test_acquire_of_a_bare_plan_on_a_display_with_show_only(tmp_path, scene, plans):
    """A user's display without ``show_frame`` is handed the plan's images through ``show``."""
    from torchrecon.capture.acquire import acquire_capture
    from torchrecon.devices import DeviceContext, open_camera, open_display

    bare, _ = plans
    ctx = DeviceContext()
    sim = open_display(f"sim:{scene}", ctx)

    class ShowOnly:  # the Display protocol and nothing more
        name = "show-only"
        shape = sim.shape

        def show(self, image, timeout_s=None):
            sim.show(image, timeout_s)

        def move_to_position(self, position, timeout_s=None):
            return True

        def monitor_calib(self):
            return sim.monitor_calib()

        def close(self):
            pass

    cam = open_camera(f"sim:{scene}?seed=2", ctx)
    acquire_capture([str(bare)], tmp_path / "acq", [cam], ShowOnly(), progress=False)
    simulate_capture(load_scene(scene), tmp_path / "sim", [str(bare)], seed=2, progress=False)
    assert torch.equal(
        Capture.open(tmp_path / "acq").frames(), Capture.open(tmp_path / "sim").frames()
    )
