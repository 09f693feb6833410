"""The capture format: round trips, validation messages, atomic writes."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from torchrecon.capture import (
    CameraCalib,
    Capture,
    CaptureManifest,
    FrameRecord,
    MonitorCalib,
    frame_suffix,
    write_frame,
)
from torchrecon.errors import FormatError
from torchrecon.fileio import read_image, write_image
from torchrecon.geometry import PinholeCamera, look_at


def _manifest(
    n_frames: int = 3, width: int = 8, height: int = 6, encoding: str = "png16"
) -> CaptureManifest:
    T = look_at(
        torch.tensor([0.0, -1.0, 0.0], dtype=torch.float64), torch.zeros(3, dtype=torch.float64)
    )
    cam = PinholeCamera.from_fov(width, height, math.radians(50), T)
    mon = MonitorCalib(
        n_rows=32,
        n_cols=48,
        width_m=0.3,
        height_m=0.2,
        positions=[torch.eye(4, dtype=torch.float64)],
    )
    suffix = frame_suffix(encoding)
    frames = [
        FrameRecord(index=i, file=f"frames/{i:06d}{suffix}", pattern={"kind": "test", "t": i})
        for i in range(n_frames)
    ]
    return CaptureManifest(
        cameras=[CameraCalib.from_camera(cam)],
        frames=frames,
        monitor=mon,
        encoding=encoding,
        source="test",
    )


def _write(tmp_path, manifest: CaptureManifest, seed: int = 0) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    cam = manifest.cameras[0]
    imgs = []
    for f in manifest.frames:
        img = torch.rand(cam.height, cam.width, 3, generator=g)
        write_frame(tmp_path, f, img, manifest.encoding)
        imgs.append(img)
    manifest.save(tmp_path)
    return imgs


class TestImageIO:
    @pytest.mark.parametrize(
        ("suffix", "encoding", "tol"),
        [
            (".png", "png16", 0.5 / 65535 + 1e-7),
            (".png", "png8", 0.5 / 255 + 1e-7),
            (".npy", None, 0.0),
        ],
    )
    def test_round_trip(self, tmp_path, suffix, encoding, tol):
        img = torch.rand(5, 7, 3, generator=torch.Generator().manual_seed(1))
        path = tmp_path / f"x{suffix}"
        write_image(path, img, encoding)
        back = read_image(path)
        assert back.dtype == torch.float32 and back.shape == (5, 7, 3)
        assert float((back - img).abs().max()) <= tol

    def test_16bit_png_keeps_16_bits(self, tmp_path):
        # values that differ by one 16-bit step must stay distinct (an 8-bit reader merges them)
        img = torch.full((2, 2, 3), 30000 / 65535.0)
        img[0, 0] = 30001 / 65535.0
        write_image(tmp_path / "a.png", img, "png16")
        back = read_image(tmp_path / "a.png")
        assert round(float(back[0, 0, 0]) * 65535) == 30001
        assert round(float(back[1, 1, 0]) * 65535) == 30000

    def test_rgb_order(self, tmp_path):
        img = torch.zeros(1, 1, 3)
        img[..., 0] = 1.0  # pure red
        write_image(tmp_path / "r.png", img, "png8")
        import cv2

        raw = cv2.imread(str(tmp_path / "r.png"), cv2.IMREAD_UNCHANGED)
        assert raw[0, 0, 2] == 255 and raw[0, 0, 0] == 0  # OpenCV stores BGR
        assert float(read_image(tmp_path / "r.png")[0, 0, 0]) == 1.0

    def test_nan_refused(self, tmp_path):
        img = torch.zeros(2, 2, 3)
        img[0, 0, 0] = float("nan")
        with pytest.raises(FormatError, match="finite"):
            write_image(tmp_path / "n.png", img)
        assert not (tmp_path / "n.png").exists()

    def test_atomic_write_mode_follows_umask(self, tmp_path):
        import os

        old = os.umask(0o022)
        try:
            write_image(tmp_path / "m.png", torch.zeros(2, 2, 3))
        finally:
            os.umask(old)
        assert (tmp_path / "m.png").stat().st_mode & 0o777 == 0o644

    def test_missing_file(self, tmp_path):
        with pytest.raises(FormatError, match="expected a file"):
            read_image(tmp_path / "none.png")


class TestCaptureManifest:
    def test_json_round_trip(self, tmp_path):
        m = _manifest()
        m.save(tmp_path)
        back = CaptureManifest.load(tmp_path)
        assert back.to_json() == m.to_json()
        assert torch.equal(back.cameras[0].K, m.cameras[0].K)
        assert torch.equal(back.monitor.positions[0], m.monitor.positions[0])

    def test_no_temp_files_left(self, tmp_path):
        _manifest().save(tmp_path)
        assert sorted(p.name for p in tmp_path.iterdir()) == ["capture.json"]

    def _bad(self, tmp_path, mutate) -> str:
        d = _manifest().to_json()
        mutate(d)
        (tmp_path / "capture.json").write_text(json.dumps(d))
        with pytest.raises(FormatError) as exc:
            CaptureManifest.load(tmp_path)
        return str(exc.value)

    def test_wrong_version(self, tmp_path):
        msg = self._bad(tmp_path, lambda d: d.update(version=99))
        assert "version 1" in msg and "99" in msg

    def test_wrong_format(self, tmp_path):
        assert "torchrecon.capture" in self._bad(tmp_path, lambda d: d.update(format="other"))

    def test_unknown_field(self, tmp_path):
        msg = self._bad(tmp_path, lambda d: d.update(colour="blue"))
        assert "unknown field" in msg and "colour" in msg

    def test_unknown_frame_field(self, tmp_path):
        msg = self._bad(tmp_path, lambda d: d["frames"][1].update(exposure=3))
        assert "frames[1]" in msg and "exposure" in msg

    def test_bad_K(self, tmp_path):
        msg = self._bad(tmp_path, lambda d: d["cameras"][0].update(K=[[1, 0], [0, 1]]))
        assert "cameras[0].K" in msg and "3x3" in msg

    def test_missing_field(self, tmp_path):
        msg = self._bad(tmp_path, lambda d: d["cameras"][0].pop("width"))
        assert "cameras[0]" in msg and "'width'" in msg

    def test_duplicate_index(self, tmp_path):
        msg = self._bad(tmp_path, lambda d: d["frames"][2].update(index=0))
        assert "frames[2].index" in msg and "repeats" in msg

    def test_bad_camera_reference(self, tmp_path):
        msg = self._bad(tmp_path, lambda d: d["frames"][0].update(camera=3))
        assert "frames[0].camera" in msg

    def test_path_escape(self, tmp_path):
        msg = self._bad(tmp_path, lambda d: d["frames"][0].update(file="../x.png"))
        assert "inside the capture folder" in msg

    @pytest.mark.parametrize(
        ("path", "value", "field"),
        [
            (("monitor", "gamma"), "abc", "monitor.gamma"),
            (("monitor", "brightness"), [1], "monitor.brightness"),
            (("frames", 0, "camera"), "x", "frames[0].camera"),
            (("frames", 0, "camera"), 0.7, "frames[0].camera"),
            (("frames", 1, "monitor_position"), "1", "frames[1].monitor_position"),
            (("frames", 0, "camera"), True, "frames[0].camera"),
        ],
    )
    def test_wrongly_typed_values(self, tmp_path, path, value, field):
        def mutate(d):
            node = d
            for key in path[:-1]:
                node = node[key]
            node[path[-1]] = value

        assert field in self._bad(tmp_path, mutate)

    def test_monitor_image_path_escape(self, tmp_path):
        msg = self._bad(tmp_path, lambda d: d["frames"][0].update(monitor_image="../../etc/passwd"))
        assert "frames[0].monitor_image" in msg and "inside the capture folder" in msg

    def test_turntable_fields(self, tmp_path):
        assert "unknown field" in self._bad(tmp_path, lambda d: d.update(turntable={"foo": 1}))
        msg = self._bad(tmp_path, lambda d: d.update(turntable={"axis_point": [0, 0, 0]}))
        assert "turntable" in msg and "axis_dir" in msg
        msg = self._bad(
            tmp_path, lambda d: d.update(turntable={"axis_point": [0, 0], "axis_dir": [0, 0, 1]})
        )
        assert "turntable.axis_point" in msg and "3 finite numbers" in msg

    def test_turntable_round_trip(self, tmp_path):
        from torchrecon.geometry.turntable import TurntableAxis

        m = _manifest()
        doc = {"axis_point": [0.0, 0.1, 0.0], "axis_dir": [0.0, 0.0, 1.0]}
        m.turntable = doc  # a mapping assigned later is parsed when written
        m.save(tmp_path)
        back = CaptureManifest.load(tmp_path).turntable
        assert isinstance(back, TurntableAxis) and back == TurntableAxis.from_json(doc)
        assert back.to_json() == doc
        assert CaptureManifest(m.cameras, m.frames, turntable=doc).turntable == back
        m.turntable = {"axis_point": [0.0, 0.1, 0.0], "axis_dir": [0.0, 0.0, 0.0]}
        with pytest.raises(FormatError, match="turntable.axis_dir: expected a non-zero"):
            m.save(tmp_path)

    def test_non_rigid_pose(self, tmp_path):
        def scale(d):
            T = d["cameras"][0]["T_world_cam"]
            for i in range(3):
                T[i][i] = 2.0 * T[i][i]

        assert "rigid" in self._bad(tmp_path, scale)

    def test_degenerate_K(self, tmp_path):
        msg = self._bad(
            tmp_path, lambda d: d["cameras"][0].update(K=[[0, 0, 1], [0, 1, 1], [0, 0, 1]])
        )
        assert "cameras[0].K" in msg and "fx, fy > 0" in msg

    def test_invalid_json(self, tmp_path):
        (tmp_path / "capture.json").write_text("{ not json")
        with pytest.raises(FormatError, match="invalid JSON at line 1"):
            CaptureManifest.load(tmp_path)


class TestCapture:
    @pytest.mark.parametrize("encoding", ["png16", "npy"])
    def test_frames_round_trip(self, tmp_path, encoding):
        m = _manifest(encoding=encoding)
        imgs = _write(tmp_path, m)
        cap = Capture.open(tmp_path)
        frames = cap.frames()
        assert frames.shape == (3, 6, 8, 3)
        tol = 0.5 / 65535 + 1e-7 if encoding == "png16" else 0.0
        assert float((frames - torch.stack(imgs)).abs().max()) <= tol
        cam = cap.camera(0)
        assert torch.allclose(cam.K[0].double(), m.cameras[0].K, atol=1e-6)

    def test_missing_frame_named(self, tmp_path):
        m = _manifest()
        _write(tmp_path, m)
        (tmp_path / m.frames[1].file).unlink()
        with pytest.raises(FormatError) as exc:
            Capture.open(tmp_path)
        assert "1 of 3 frame files missing" in str(exc.value) and "frames/000001.png" in str(
            exc.value
        )

    def test_wrong_size_named(self, tmp_path):
        m = _manifest()
        _write(tmp_path, m)
        write_image(tmp_path / m.frames[2].file, torch.zeros(4, 4, 3))
        with pytest.raises(FormatError) as exc:
            Capture.open(tmp_path)
        assert "frame 2" in str(exc.value) and "4x4" in str(exc.value) and "8x6" in str(exc.value)

    def test_nan_frame_named(self, tmp_path):
        m = _manifest(encoding="npy")
        _write(tmp_path, m)
        bad = np.zeros((6, 8, 3), np.float32)
        bad[1, 1, 1] = np.nan
        np.save(tmp_path / m.frames[0].file, bad)
        cap = Capture.open(tmp_path)
        with pytest.raises(FormatError, match="frame 0 .* NaN/Inf"):
            cap.frame(0)

    def test_validate_reports_saturated_and_dark(self, tmp_path):
        m = _manifest()
        _write(tmp_path, m)
        write_image(tmp_path / m.frames[0].file, torch.ones(6, 8, 3))
        write_image(tmp_path / m.frames[1].file, torch.zeros(6, 8, 3))
        report = Capture.open(tmp_path).validate()
        assert report.saturated == {0: 1.0}
        assert report.dark == [1]
        assert any("saturated" in line for line in report.lines())

    def test_not_a_folder(self, tmp_path):
        with pytest.raises(FormatError, match="expected a folder"):
            Capture.open(tmp_path / "nothing")
