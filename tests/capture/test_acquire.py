"""``acquire`` on the simulated devices reproduces ``simulate``; interrupted, it resumes to the
same capture; device failures and odd frames are reported clearly."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch

from tests.devices.scenes import write_scene
from torchrecon.capture.acquire import STATE_NAME, acquire_capture, read_state
from torchrecon.capture.format import Capture, CaptureManifest
from torchrecon.capture.rig import RigCalib
from torchrecon.capture.simulate import simulate_capture
from torchrecon.cli import main
from torchrecon.devices import base as devbase
from torchrecon.devices.base import (
    CameraBase,
    DeviceContext,
    DisplayBase,
    TurntableBase,
    open_camera,
    open_display,
    open_turntable,
    register_backend,
)
from torchrecon.errors import DeviceError, TorchreconError
from torchrecon.fileio import read_image
from torchrecon.sim.scenes import load_scene

SPECS = ["black", "white", "checker:4", "coords", "gray:0.4"]


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    root = tmp_path_factory.mktemp("acq_scenes")
    return {
        "views": write_scene(root / "views.yaml"),  # 2 monitor positions x 2 angles
        "one": write_scene(
            root / "one.yaml", **{"rig.turntable": None, "rig.monitor_positions": [0.0]}
        ),
    }


@pytest.fixture(scope="module")
def simulated(tmp_path_factory, scenes):
    out = tmp_path_factory.mktemp("sim") / "cap"
    simulate_capture(load_scene(scenes["views"]), out, SPECS, seed=11, progress=False)
    return out


def sim_devices(scene: str, seed: int = 11):
    ctx = DeviceContext()
    return (
        open_camera(f"sim:{scene}?seed={seed}", ctx),
        open_display(f"sim:{scene}", ctx),
        open_turntable(f"sim:{scene}", ctx),
    )


def assert_same_capture(a: Path, b: Path) -> None:
    ma, mb = CaptureManifest.load(a).to_json(), CaptureManifest.load(b).to_json()
    assert mb["source"] == "acquire"
    ma.pop("source"), mb.pop("source")
    assert ma == mb
    for f in CaptureManifest.load(a).frames:
        assert (a / f.file).read_bytes() == (b / f.file).read_bytes(), f.file
        if f.monitor_image:
            assert (a / f.monitor_image).read_bytes() == (b / f.monitor_image).read_bytes()


class Flaky(CameraBase):
    """Wraps a camera; raises ``error`` on capture number ``after`` (counting from 0)."""

    def __init__(self, inner, after: int, error: BaseException):
        self.inner, self.after, self.error = inner, after, error
        self.name = "flaky"
        self.count = 0

    def capture(self, frame=None, timeout_s=None):
        if self.count == self.after:
            raise self.error
        self.count += 1
        return self.inner.capture(frame, timeout_s)

    def calibration(self):
        return self.inner.calibration()

    def manifest_extra(self):
        return self.inner.manifest_extra()


class TestIdenticalToSimulate:
    def test_four_views(self, tmp_path, scenes, simulated):
        cam, disp, tt = sim_devices(scenes["views"])
        manifest, report = _acquire(SPECS, tmp_path / "acq", [cam], disp, tt)
        assert len(manifest.frames) == 20 and report.taken == 20 and report.skipped == 0
        assert {(f.monitor_position, f.turntable_angle) for f in manifest.frames} == {
            (p, a) for p in (0, 1) for a in (0.0, math.pi)
        }
        assert_same_capture(simulated, tmp_path / "acq")
        state = read_state(tmp_path / "acq")
        assert state["complete"] and len(state["planned"]) == 20
        # the white frames saturate (monitor at full brightness): reported as they happen
        assert any("white" in w and "saturated" in w for w in report.warnings)

    def test_cli_with_patterns_plan(self, tmp_path, scenes, capsys):
        scene = scenes["one"]
        assert (
            main(
                [
                    "patterns",
                    "--rig",
                    scene,
                    "--images",
                    "10",
                    "--out",
                    str(tmp_path / "plan"),
                    "--quiet",
                ]
            )
            == 0
        )
        assert (
            main(
                [
                    "simulate",
                    scene,
                    "--patterns",
                    str(tmp_path / "plan"),
                    "--out",
                    str(tmp_path / "sim"),
                    "--seed",
                    "4",
                    "--quiet",
                ]
            )
            == 0
        )
        args = [
            "acquire",
            str(tmp_path / "plan"),
            "--camera",
            f"sim:{scene}?seed=4",
            "--display",
            f"sim:{scene}",
            "--out",
            str(tmp_path / "acq"),
            "--quiet",
        ]
        assert main(args) == 0
        assert "acquire: 10 frames of 40x30" in capsys.readouterr().out
        assert_same_capture(tmp_path / "sim", tmp_path / "acq")
        assert (
            CaptureManifest.load(tmp_path / "acq").patterns
            == CaptureManifest.load(tmp_path / "plan").patterns
        )

    def test_replay_of_a_capture_reproduces_it(self, tmp_path, simulated):
        ctx = DeviceContext()
        uri = f"replay:{simulated}"
        _acquire(
            SPECS,
            tmp_path / "again",
            [open_camera(uri, ctx)],
            open_display(f"{uri}?check=1", ctx),
            open_turntable(uri, ctx),
        )
        assert_same_capture(simulated, tmp_path / "again")

    def test_two_cameras(self, tmp_path):
        cams = [
            {
                "name": "cam0",
                "eye": [0.0, -0.6, 0.1],
                "target": [0.0, 0.0, 0.1],
                "up": [0.0, 0.0, 1.0],
            },
            {
                "name": "cam1",
                "eye": [0.1, -0.6, 0.12],
                "target": [0.0, 0.0, 0.1],
                "up": [0.0, 0.0, 1.0],
            },
        ]
        scene = write_scene(
            tmp_path / "two.yaml",
            **{"rig.turntable": None, "rig.monitor_positions": [0.0], "rig.cameras": cams},
        )
        simulate_capture(
            load_scene(scene), tmp_path / "sim", ["white", "checker:8"], seed=2, progress=False
        )
        ctx = DeviceContext()
        cameras = [open_camera(f"sim:{scene}?camera={i}&seed=2", ctx) for i in (0, 1)]
        m, _ = _acquire(
            ["white", "checker:8"],
            tmp_path / "acq",
            cameras,
            open_display(f"sim:{scene}", ctx),
        )
        assert [f.camera for f in m.frames] == [0, 0, 1, 1]
        assert_same_capture(tmp_path / "sim", tmp_path / "acq")


class TestResume:
    @pytest.mark.parametrize("error", [DeviceError("camera flaky: unplugged"), KeyboardInterrupt()])
    def test_interrupted_then_resumed_is_identical(self, tmp_path, scenes, simulated, error):
        out = tmp_path / "acq"
        cam, disp, tt = sim_devices(scenes["views"])
        flaky = Flaky(cam, after=7, error=error)
        with pytest.raises(type(error)) as info:
            _acquire(SPECS, out, [flaky], disp, tt)
        if isinstance(error, DeviceError):
            assert "7 of 20 frames are saved" in str(info.value) and "--resume" in str(info.value)
        partial = Capture.open(out)  # a valid capture of the frames taken so far
        assert len(partial) == 7 and not read_state(out)["complete"]
        with pytest.raises(
            TorchreconError, match=r"holds an acquisition \(7 of 20 frames\); pass --resume"
        ):
            _acquire(SPECS, out, [cam], disp, tt)
        counter = Flaky(sim_devices(scenes["views"])[0], after=-1, error=error)
        cam2, disp2, tt2 = sim_devices(scenes["views"])
        counter.inner = cam2
        _, report = _acquire(SPECS, out, [counter], disp2, tt2, resume=True)
        assert (report.skipped, report.taken, counter.count) == (7, 13, 13)
        assert_same_capture(simulated, out)
        # resuming a complete capture takes nothing
        _, again = _acquire(SPECS, out, [counter], disp2, tt2, resume=True)
        assert (again.skipped, again.taken, counter.count) == (20, 0, 13)

    def test_cli_device_failure_then_resume(self, tmp_path, scenes, simulated, monkeypatch, capsys):
        monkeypatch.setattr(devbase, "_USER", {k: {} for k in devbase.KINDS})

        def flaky_factory(uri, ctx):
            inner = open_camera(f"sim:{uri.target}?seed=11", ctx)
            return Flaky(inner, uri.get("after", 0, int), DeviceError("camera flaky: vanished"))

        register_backend("camera", "flaky", flaky_factory)
        scene = scenes["views"]
        base = [
            *SPECS,
            "--display",
            f"sim:{scene}",
            "--turntable",
            f"sim:{scene}",
            "--out",
            str(tmp_path / "acq"),
            "--quiet",
        ]
        assert main(["acquire", "--camera", f"flaky:{scene}?after=12", *base]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "camera flaky: vanished; 12 of 20 frames are saved" in err
        assert main(["acquire", "--camera", f"sim:{scene}?seed=11", "--resume", *base]) == 0
        assert "(8 taken, 12 already there" in capsys.readouterr().out
        assert_same_capture(simulated, tmp_path / "acq")

    def test_resume_refuses_other_plan(self, tmp_path, scenes):
        cam, disp, tt = sim_devices(scenes["views"])
        out = tmp_path / "acq"
        with pytest.raises(KeyboardInterrupt):
            _acquire(SPECS, out, [Flaky(cam, 2, KeyboardInterrupt())], disp, tt)
        with pytest.raises(TorchreconError, match="started with another plan or other views"):
            _acquire(["black", "white"], out, [cam], disp, tt, resume=True)
        with pytest.raises(TorchreconError, match="uses encoding png16, not npy"):
            _acquire(SPECS, out, [cam], disp, tt, resume=True, encoding="npy")

    def test_resume_refuses_foreign_folder(self, tmp_path, scenes, simulated):
        cam, disp, tt = sim_devices(scenes["views"])
        with pytest.raises(
            TorchreconError, match=f"holds no interrupted acquisition \\({STATE_NAME} missing\\)"
        ):
            _acquire(SPECS, simulated, [cam], disp, tt, resume=True)
        with pytest.raises(TorchreconError, match="not empty; pass --overwrite"):
            _acquire(SPECS, simulated, [cam], disp, tt)


# ---------------------------------------------------------------- fake real-rig devices
class ConstCamera(CameraBase):
    """An uncalibrated camera returning ``values[k]`` for its k-th image ``(H, W, 3)``."""

    def __init__(self, values, shape=(6, 8)):
        self.values, self.shape, self.k, self.name = list(values), shape, 0, "const"

    def capture(self, frame=None, timeout_s=None):
        v = self.values[self.k % len(self.values)]
        self.k += 1
        return torch.full((*self.shape, 3), float(v))


class ListDisplay(DisplayBase):
    def __init__(self, shape=(4, 4)):
        self._shape, self.shown, self.name = shape, [], "list"

    @property
    def shape(self):
        return self._shape

    def show(self, image, timeout_s=None):
        self.shown.append(image.clone())


class StuckTurntable(TurntableBase):
    name = "stuck"

    def rotate_to(self, angle, timeout_s=None):
        return 0.0


def _acquire(*args, **kwargs):
    """``acquire_capture`` without a progress bar and, unless given, without reports."""
    kwargs.setdefault("progress", False)
    kwargs.setdefault("report", lambda s: None)
    return acquire_capture(*args, **kwargs)


def _acquire_white(out, display=None, **kwargs):
    """The smallest acquisition: one white frame into ``out``, taken by a camera that always
    sees 0.5, shown on ``display`` (default a :class:`ListDisplay`)."""
    display = ListDisplay() if display is None else display
    return _acquire(["white"], out, [ConstCamera([0.5])], display, **kwargs)


def _monitor(n_pos=1):
    from torchrecon.capture.format import MonitorCalib

    return MonitorCalib(4, 4, 0.1, 0.1, [torch.eye(4, dtype=torch.float64)] * n_pos)


class TestRealRigBehaviour:
    def test_burst_mean_and_placeholder_calibration(self, tmp_path):
        cam, disp, said = ConstCamera([0.2, 0.4, 0.9]), ListDisplay(), []
        manifest, _ = _acquire(
            ["white", "black"],
            tmp_path / "c",
            [cam],
            disp,
            burst=3,
            encoding="npy",
            report=said.append,
        )
        img = read_image(tmp_path / "c" / manifest.frames[0].file)
        assert torch.allclose(img, torch.full_like(img, 0.5)) and cam.k == 6
        c = manifest.cameras[0]
        assert (c.width, c.height) == (8, 6) and float(c.K[0, 2]) == 3.5
        assert any("uncalibrated" in s for s in said)
        assert [float(s.mean()) for s in disp.shown] == [1.0, 0.0]

    def test_dark_and_saturated_reported(self, tmp_path):
        said = []
        _acquire(
            ["white", "black", "white"],
            tmp_path / "c",
            [ConstCamera([0.0, 0.0, 1.0])],
            ListDisplay(),
            report=said.append,
        )
        assert len(said) == 3  # placeholder note, dark under white, saturated
        assert "frame 0" in said[1] and "all dark" in said[1]
        assert "frame 2" in said[2] and "100.0% of pixels saturated" in said[2]

    def test_black_frame_under_black_monitor_is_not_a_warning(self, tmp_path):
        _, rep = _acquire(
            ["black"],
            tmp_path / "c",
            [ConstCamera([0.0])],
            ListDisplay(),
        )
        assert rep.warnings == []

    def test_person_moves_the_monitor(self, tmp_path):
        asked = []
        rig = RigCalib(monitor=_monitor(2))
        m, _ = _acquire_white(
            tmp_path / "c",
            rig=rig,
            ask=lambda msg, t: asked.append(msg) or "",
        )
        assert [f.monitor_position for f in m.frames] == [0, 1]
        assert asked == [
            "move the monitor to calibrated position 0, then press Enter",
            "move the monitor to calibrated position 1, then press Enter",
        ]

    def test_display_size_must_match_calibration(self, tmp_path):
        with pytest.raises(
            DeviceError, match="display list: it has 6x5 pixels, the monitor calibration says 4x4"
        ):
            _acquire(
                ["white"],
                tmp_path / "c",
                [ConstCamera([0.5])],
                ListDisplay((5, 6)),
                rig=RigCalib(monitor=_monitor()),
            )

    def test_turntable_that_does_not_turn(self, tmp_path):
        with pytest.raises(
            DeviceError,
            match=r"turntable stuck: asked for 1.5708 rad, it reports 0.0000 rad; 1 of 2 frames",
        ):
            _acquire_white(
                tmp_path / "c",
                turntable=StuckTurntable(),
                angles=[0.0, math.pi / 2],
            )

    def test_monitor_position_out_of_range(self, tmp_path):
        with pytest.raises(
            TorchreconError, match=r"^monitor positions: expected indices in 0\.\.1, found 2$"
        ):
            _acquire_white(
                tmp_path / "c", rig=RigCalib(monitor=_monitor(2)), monitor_positions=[0, 2]
            )
        assert not (tmp_path / "c").exists()
        with pytest.raises(TorchreconError, match=r"expected indices in 0\.\.0, found 1$"):
            _acquire_white(tmp_path / "d", monitor_positions=[1])  # no monitor: one position

    def test_angles_need_a_turntable(self, tmp_path):
        with pytest.raises(TorchreconError, match="several turntable angles need a --turntable"):
            _acquire_white(
                tmp_path / "c",
                angles=[0.0, 1.0],
            )

    def test_named_image_needs_monitor_size(self, tmp_path):
        from torchrecon.devices.display_files import FilesDisplay, NullDisplay

        with pytest.raises(DeviceError, match="needs the monitor size"):
            _acquire(
                ["checker:2"],
                tmp_path / "c",
                [ConstCamera([0.5])],
                FilesDisplay(tmp_path / "p"),
            )
        # the 'none:' display shows nothing: named images are drawn tiny, photos are taken
        m, _ = _acquire_white(
            tmp_path / "d",
            NullDisplay(),
        )
        assert len(m.frames) == 1 and read_image(
            tmp_path / "d" / m.frames[0].monitor_image
        ).shape == (8, 8, 3)

    def test_files_display_timeout_is_one_clear_line(self, tmp_path):
        from torchrecon.devices.display_files import FilesDisplay

        disp = FilesDisplay(tmp_path / "player", shape=(4, 4), timeout_s=0.05)
        with pytest.raises(DeviceError) as info:
            _acquire_white(tmp_path / "c", disp)
        msg = str(info.value)
        assert (
            "\n" not in msg
            and "no player confirmed image 1" in msg
            and "0 of 1 frames are saved" in msg
        )

    def test_wrong_size_after_calibration(self, tmp_path, scenes):
        calib = open_camera(f"sim:{scenes['one']}").calibration()
        with pytest.raises(DeviceError, match="frame 0 is 8x6, the calibration says 40x30"):
            _acquire_white(
                tmp_path / "c",
                rig=RigCalib(cameras=[calib]),
            )

    def test_rig_file_calibration_goes_into_manifest(self, tmp_path):
        from torchrecon.capture.format import CameraCalib
        from torchrecon.capture.rig import RigFile, load_rig_calib

        K = torch.tensor([[9.0, 0, 3.5], [0, 9.0, 2.5], [0, 0, 1]], dtype=torch.float64)
        cam = CameraCalib("left", K, torch.eye(4, dtype=torch.float64), 8, 6, [0.01, 0, 0, 0, 0])
        RigFile(
            cameras=[cam],
            monitor=_monitor(),
            turntable={"axis_point": [0, 0, 0], "axis_dir": [0, 0, 1]},
        ).save(tmp_path / "rig.json")
        rig = load_rig_calib(tmp_path / "rig.json")
        m, _ = _acquire_white(
            tmp_path / "c",
            rig=rig,
        )
        saved = json.loads((tmp_path / "c" / "capture.json").read_text())
        assert (
            saved["cameras"][0]["name"] == "left" and saved["cameras"][0]["distortion"][0] == 0.01
        )
        assert saved["turntable"]["axis_dir"] == [0, 0, 1] and m.monitor.n_rows == 4


class TestConfig:
    @pytest.mark.parametrize("path", sorted(Path("configs/rigs").glob("real_*.yaml")))
    def test_example_rigs_are_valid(self, path):
        import argparse

        from torchrecon.cli.acquire import apply_config
        from torchrecon.devices.base import backends, parse_uri

        args = argparse.Namespace(
            config=path,
            **{
                k: None
                for k in (
                    "camera",
                    "display",
                    "turntable",
                    "rig",
                    "settle",
                    "burst",
                    "exposure",
                    "gain",
                    "timeout",
                    "encoding",
                    "views",
                    "monitor_positions",
                )
            },
        )
        apply_config(args)
        assert parse_uri(args.camera[0]).scheme in backends("camera")
        assert parse_uri(args.display).scheme in backends("display")
        if args.turntable:
            assert parse_uri(args.turntable).scheme in backends("turntable")
        assert args.settle >= 0 and args.burst >= 1 and args.timeout > 0

    def test_config_drives_acquire_and_flags_override(self, tmp_path, scenes, capsys):
        scene = scenes["one"]
        cfg = tmp_path / "rig.yaml"
        cfg.write_text(
            f"camera: 'sim:{scene}?seed=2'\ndisplay: 'sim:{scene}'\nburst: 1\nencoding: png8\n"
        )
        assert (
            main(
                [
                    "acquire",
                    "black",
                    "white",
                    "--config",
                    str(cfg),
                    "--out",
                    str(tmp_path / "a"),
                    "--encoding",
                    "npy",
                    "--quiet",
                ]
            )
            == 0
        )
        m = CaptureManifest.load(tmp_path / "a")
        assert m.encoding == "npy" and m.extra["seed"] == 2
        cfg.write_text("camera: 'sim:x.yaml'\nlens: 50mm\n")
        assert main(["acquire", "black", "--config", str(cfg), "--out", str(tmp_path / "b")]) == 2
        assert "unknown key 'lens'" in capsys.readouterr().err
        cfg.write_text("camera: 'sim:x.yaml'\nburst: two\n")
        assert main(["acquire", "black", "--config", str(cfg), "--out", str(tmp_path / "b")]) == 2
        assert f"{cfg}: key 'burst': expected an integer or null, found 'two'" in (
            capsys.readouterr().err
        )
        cfg.write_text("camera: 'sim:x.yaml'\nsettle: -0.5\n")
        assert main(["acquire", "black", "--config", str(cfg), "--out", str(tmp_path / "b")]) == 2
        assert "key 'settle': expected >= 0, found -0.5" in capsys.readouterr().err


class TestAcquireToF:
    def test_average_over_valid_frames(self, tmp_path, capsys):
        from torchrecon.tof_frame import ToFFrame

        nan = float("nan")
        for k, d in enumerate(([1.0, nan], [3.0, nan], [2.0, 5.0])):
            depth = torch.tensor([d])
            pts = torch.stack([torch.zeros(1, 2), torch.zeros(1, 2), depth], -1)
            ToFFrame(torch.full((1, 2), float(k)), depth, pts, torch.eye(3)).save(
                tmp_path / "rec" / f"f{k}.npz"
            )
        out = tmp_path / "view1.npz"
        assert (
            main(["acquire-tof", f"replay:{tmp_path / 'rec'}", "--frames", "3", "--out", str(out)])
            == 0
        )
        assert "2 valid pixels, 3 frame(s) averaged" in capsys.readouterr().out
        f = ToFFrame.load(out)
        assert f.depth.tolist() == [[2.0, 5.0]] and float(f.points[0, 1, 2]) == 5.0
        assert f.amplitude.tolist() == [[1.0, 1.0]] and f.meta["frames_averaged"] == 3
        assert main(["acquire-tof", f"replay:{tmp_path / 'rec'}", "--out", str(out)]) == 2
        assert "exists (pass --overwrite" in capsys.readouterr().err


class TestMissingDevices:
    @pytest.mark.parametrize(
        "camera, display, expected",
        [
            (
                "opencv:/nonexistent/video7?open_timeout=5",
                "none:",
                "camera opencv:/nonexistent/video7: could not open it; check the cable",
            ),
            ("SIM", "tk:1", "display tk: no X display (DISPLAY is not set)"),
            ("oak:", "none:", "oak: the Luxonis OAK backend needs depthai v3"),
            ("cam0:", "none:", "camera 'cam0:': unknown backend 'cam0'; known:"),
        ],
    )
    def test_one_clear_line(self, tmp_path, capsys, monkeypatch, scenes, camera, display, expected):
        if camera == "oak:":
            try:
                import depthai  # noqa: F401

                pytest.skip("depthai is installed: the missing-extra message cannot be shown")
            except ImportError:
                pass
        monkeypatch.delenv("DISPLAY", raising=False)
        camera = f"sim:{scenes['one']}" if camera == "SIM" else camera
        args = [
            "acquire",
            "white",
            "--camera",
            camera,
            "--display",
            display,
            "--out",
            str(tmp_path / "o"),
            "--quiet",
        ]
        assert main(args) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and expected in err


class TestFilesDisplayEndToEnd:
    def test_each_frame_photographs_the_image_shown(self, tmp_path):
        """A player thread shows each requested image; the camera 'photographs' what the player
        shows now, so a frame taken before its image was confirmed would differ."""
        import threading
        import time

        from torchrecon.devices.display_files import FilesDisplay
        from torchrecon.fileio import read_json

        root = tmp_path / "player"
        screen: dict = {"image": None}
        stop = threading.Event()

        def player():
            last = 0
            while not stop.is_set():
                try:
                    req = read_json(root / "request.json")
                except Exception:
                    time.sleep(0.002)
                    continue
                if req["seq"] != last:
                    time.sleep(0.01)  # the player is slow
                    screen["image"] = read_image(root / req["image"])
                    (root / "shown.tmp").write_text(str(req["seq"]))
                    (root / "shown.tmp").replace(root / "shown")
                    last = req["seq"]
                time.sleep(0.002)

        class ScreenCamera(CameraBase):
            name = "screen"

            def capture(self, frame=None, timeout_s=None):
                return screen["image"].clone()

        root.mkdir()
        t = threading.Thread(target=player, daemon=True)
        t.start()
        try:
            disp = FilesDisplay(root, shape=(4, 4), timeout_s=5, poll_s=0.002)
            specs = ["black", "white", "gray:0.5", "checker:2"]
            m, _ = _acquire(
                specs,
                tmp_path / "c",
                [ScreenCamera()],
                disp,
                encoding="png8",
            )
        finally:
            stop.set()
            t.join(2)
        for f in m.frames:
            shown = read_image(tmp_path / "c" / f.monitor_image)  # kept at 16 bits, shown at 8
            assert torch.allclose(read_image(tmp_path / "c" / f.file), shown, atol=0.5 / 255)
