"""A recorded capture played back as devices."""

from __future__ import annotations

import pytest
import torch

from torchrecon.capture.format import Capture, FrameRecord
from torchrecon.capture.simulate import simulate_capture
from torchrecon.devices import DeviceContext, open_camera, open_display, open_tof, open_turntable
from torchrecon.errors import DeviceError
from torchrecon.sim.scenes import load_scene


@pytest.fixture(scope="module")
def recording(tmp_path_factory, tiny_scene):
    out = tmp_path_factory.mktemp("rec") / "cap"
    simulate_capture(
        load_scene(tiny_scene), out, ["black", "white", "checker:8"], seed=1, progress=False
    )
    return out


class TestReplay:
    def test_frames_by_file_then_index(self, recording):
        ctx = DeviceContext()
        cam = open_camera(f"replay:{recording}", ctx)
        cap = Capture.open(recording)
        rec = cap.manifest.frames[4]
        assert torch.equal(cam.capture(rec), cap.frame(4))
        renamed = FrameRecord(index=2, file="elsewhere.png")
        assert torch.equal(cam.capture(renamed), cap.frame(2))
        assert torch.equal(cam.capture_burst(2, rec)[1], cap.frame(4))
        assert cam.calibration().width == 40 and cam.manifest_extra()["seed"] == 1

    def test_sequential_until_exhausted(self, recording):
        cam = open_camera(f"replay:{recording}")
        n = len(Capture.open(recording))
        for _ in range(n):
            cam.capture()
        with pytest.raises(DeviceError, match=f"all {n} recorded frames were played"):
            cam.capture()

    def test_unknown_frame(self, recording):
        cam = open_camera(f"replay:{recording}")
        with pytest.raises(DeviceError, match="no frame 99"):
            cam.capture(FrameRecord(index=99, file="x.png"))

    def test_display_check_and_turntable(self, recording):
        ctx = DeviceContext()
        disp = open_display(f"replay:{recording}?check=1", ctx)
        assert disp.shape == (32, 32)
        disp.show(torch.ones(32, 32, 3))
        with pytest.raises(DeviceError, match="none of the recorded monitor images"):
            disp.show(torch.full((32, 32, 3), 0.3))
        tt = open_turntable(f"replay:{recording}", ctx)
        assert len(tt.default_angles()) == 2 and tt.rotate_to(0.5) == 0.5
        assert tt.axis() is not None and disp.monitor_calib().n_rows == 32

    def test_missing_folder(self, tmp_path):
        with pytest.raises(DeviceError, match="expected a capture folder with capture.json"):
            open_camera(f"replay:{tmp_path}")


class TestReplayToF:
    def test_plays_frames_in_order(self, tmp_path):
        from torchrecon.tof_frame import ToFFrame

        for k in range(2):
            d = torch.full((4, 5), 1.0 + k)
            ToFFrame(torch.ones(4, 5), d, torch.zeros(4, 5, 3), torch.eye(3)).save(
                tmp_path / f"v{k}.npz"
            )
        tof = open_tof(f"replay:{tmp_path}")
        assert float(tof.capture().depth[0, 0]) == 1.0 and float(tof.capture().depth[0, 0]) == 2.0
        assert torch.equal(tof.intrinsics(), torch.eye(3))
        with pytest.raises(DeviceError, match="add \\?loop=1"):
            tof.capture()
        looped = open_tof(f"replay:{tmp_path}?loop=1")
        for _ in range(3):
            looped.capture()

    def test_empty(self, tmp_path):
        with pytest.raises(DeviceError, match=r"expected ToF frames \(\*.npz\)"):
            open_tof(f"replay:{tmp_path}")
