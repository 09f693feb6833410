"""OpenCV, OAK (depthai) and Tk backends: what runs without the hardware, and the clear errors."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest
import torch

from torchrecon.devices import open_camera, open_display, open_tof
from torchrecon.devices.opencv import OpenCVCamera, srgb_to_linear
from torchrecon.errors import DeviceError


class FakeVideoCapture:
    def __init__(self, source, frames=None, hang=False):
        self.source = source
        self.frames = (
            frames if frames is not None else [np.full((6, 8, 3), (0, 128, 255), np.uint8)]
        )
        self.hang = hang
        self.props = {}
        self.grabs = 0

    def isOpened(self):
        return self.source != 99

    def set(self, prop, value):
        self.props[prop] = value
        return True

    def grab(self):
        self.grabs += 1
        return True

    def read(self):
        if self.hang:
            import time

            time.sleep(1.0)
        if not self.frames:
            return False, None
        return True, self.frames[0]

    def release(self):
        self.frames = []


class TestOpenCVCamera:
    def test_bgr_to_linear_rgb(self):
        cam = OpenCVCamera(0, capture_factory=FakeVideoCapture, exposure=0.01, flush=3)
        img = cam.capture()
        assert img.shape == (6, 8, 3)
        assert float(img[0, 0, 0]) == pytest.approx(1.0) and float(img[0, 0, 2]) == 0.0
        assert float(img[0, 0, 1]) == pytest.approx(float(srgb_to_linear(torch.tensor(128 / 255))))
        assert cam.cap.grabs == 3
        lin = OpenCVCamera(0, capture_factory=FakeVideoCapture, response="linear")
        assert float(lin.capture()[0, 0, 1]) == pytest.approx(128 / 255)

    def test_srgb_known_values(self):
        x = torch.tensor([0.0, 0.04045, 0.5, 1.0], dtype=torch.float64)
        y = srgb_to_linear(x)
        assert y[0] == 0 and y[1] == pytest.approx(0.04045 / 12.92) and y[3] == pytest.approx(1.0)
        assert float(y[2]) == pytest.approx(0.214041, abs=1e-6)

    def test_not_opened(self):
        with pytest.raises(
            DeviceError, match="camera opencv:99: could not open it; check the cable"
        ):
            OpenCVCamera(99, capture_factory=FakeVideoCapture)

    def test_frame_timeout(self):
        cam = OpenCVCamera(
            0, capture_factory=lambda s: FakeVideoCapture(s, hang=True), timeout_s=0.05
        )
        with pytest.raises(DeviceError, match="no answer within 0.05 s"):
            cam.capture()

    def test_disconnected(self):
        cam = OpenCVCamera(0, capture_factory=lambda s: FakeVideoCapture(s, frames=[]))
        with pytest.raises(DeviceError, match="no frame delivered"):
            cam.capture()

    def test_real_videocapture_on_a_video_file(self, tmp_path):
        import cv2

        path = tmp_path / "clip.avi"
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (32, 24))
        if not writer.isOpened():
            pytest.skip("this OpenCV build cannot write MJPG .avi files")
        for k in range(3):
            frame = np.zeros((24, 32, 3), np.uint8)
            frame[..., 2] = 60 * (k + 1)  # red rises frame by frame (BGR order on disk)
            writer.write(frame)
        writer.release()
        cam = open_camera(f"opencv:{path}?flush=0&response=linear")
        reds = [float(cam.capture()[..., 0].mean()) for _ in range(3)]
        assert reds == pytest.approx([60 / 255, 120 / 255, 180 / 255], abs=3 / 255)
        with pytest.raises(DeviceError, match="no frame delivered"):  # the end of the clip
            cam.capture()
        cam.close()

    def test_absent_real_device(self):
        # a device path that cannot exist: OpenCV fails fast, the error is one clear line
        with pytest.raises(
            DeviceError, match=r"camera opencv:/nonexistent/video9: could not open it"
        ):
            open_camera("opencv:/nonexistent/video9?open_timeout=5")


def _has_depthai() -> bool:
    try:
        import depthai  # noqa: F401
    except ImportError:
        return False
    return True


class TestOak:
    @pytest.mark.skipif(
        _has_depthai(), reason="depthai is installed; the missing-extra message cannot be shown"
    )
    def test_missing_extra_message(self):
        with pytest.raises(
            DeviceError, match=r"^oak: .*depthai v3.*pip install 'torchrecon\[oak\]'.*udev"
        ):
            open_camera("oak:")
        with pytest.raises(DeviceError, match=r"^oak-tof: .*torchrecon\[oak\]"):
            open_tof("oak-tof:")

    @pytest.mark.skipif(not _has_depthai(), reason="depthai (extra [oak]) is not installed")
    def test_absent_device_is_one_line(self):
        import depthai as dai

        if dai.Device.getAllAvailableDevices():
            pytest.skip("an OAK device is attached; this test checks the no-device message")
        with pytest.raises(DeviceError, match="no OAK device found; .*udev rule"):
            open_camera("oak:")

    def test_tof_frame_from_depth(self):
        from torchrecon.devices.depthai import tof_frame_from_depth

        K = torch.tensor([[100.0, 0, 2.0], [0, 100.0, 1.0], [0, 0, 1]])
        depth = torch.full((3, 5), 2.0)
        depth[0, 0] = 0.0
        f = tof_frame_from_depth(depth, torch.ones(3, 5), K, {})
        assert torch.isnan(f.depth[0, 0]) and not bool(f.valid[0, 0]) and bool(f.valid[1, 2])
        assert torch.allclose(f.points[1, 4], torch.tensor([2 * 2 / 100.0, 0.0, 2.0]))


def _display_available() -> str | None:
    if os.environ.get("DISPLAY"):
        return None
    if shutil.which("Xvfb"):
        return None
    return "no X display and no Xvfb to start one"


class TestTk:
    def test_xrandr_parse(self):
        from torchrecon.devices.display_tk import parse_xrandr_monitors

        text = "Monitors: 2\n 0: +*eDP-1 1920/344x1080/194+0+0  eDP-1\n 1: +HDMI-1 2560/597x1440/336+1920+0  HDMI-1\n"
        assert parse_xrandr_monitors(text) == [(0, 0, 1920, 1080), (1920, 0, 2560, 1440)]

    def test_ppm(self):
        from torchrecon.devices.display_tk import image_to_ppm

        img = torch.zeros(2, 3, 3)
        img[1, 2] = torch.tensor([1.0, 0.5, 0.0])
        data = image_to_ppm(img)
        assert data.startswith(b"P6 3 2 255\n") and data[-3:] == bytes([255, 128, 0])

    def test_no_display_message(self, monkeypatch):
        monkeypatch.delenv("DISPLAY", raising=False)
        with pytest.raises(DeviceError, match="no X display .*files:DIR"):
            open_display("tk:0")

    @pytest.mark.skipif(_display_available() is not None, reason=_display_available() or "")
    def test_shows_full_screen(self):
        import subprocess
        import time

        proc = None
        env_display = os.environ.get("DISPLAY")
        if not env_display:
            proc = subprocess.Popen(
                ["Xvfb", ":97", "-screen", "0", "64x48x24"], stderr=subprocess.DEVNULL
            )
            time.sleep(1.0)
        try:
            d = open_display(
                "tk:0?frames=0" + ("" if env_display else "&display=:97&x=0&y=0&width=64&height=48")
            )
            rows, cols = d.shape
            img = torch.rand(rows, cols, 3, generator=torch.Generator().manual_seed(0))
            d.show(img)
            assert d.root.winfo_ismapped() and (d.root.winfo_width(), d.root.winfo_height()) == (
                cols,
                rows,
            )
            # the window shows this image, pixel for pixel (8-bit)
            photo = d._photo
            assert (photo.width(), photo.height()) == (cols, rows)
            for r, c in [(0, 0), (rows - 1, cols - 1), (rows // 2, cols // 3)]:
                want = tuple(int(round(float(v) * 255)) for v in img[r, c])
                assert tuple(photo.get(c, r)) == want
            d.close()
        finally:
            if proc is not None:
                proc.terminate()
                proc.wait(5)
