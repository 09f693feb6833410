"""Calibration on synthetic photos rendered with a known camera (OpenCV projection + warping)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchrecon.calib import (
    Board,
    calibrate_camera,
    detect_board,
    fit_gamma,
    judge_rms,
    monitor_checker_corners,
    monitor_pose,
    monitor_rc_to_metric,
    rigid_from_points,
    samples,
    turntable_axis,
)
from torchrecon.capture.rig import RigFile, apply_to_capture
from torchrecon.errors import CalibrationError, FormatError
from torchrecon.geometry.transforms import axis_angle_to_matrix

W, H = 640, 480
K_TRUE = np.array([[600.0, 0.0, 322.5], [0.0, 605.0, 238.0], [0.0, 0.0, 1.0]])
DIST_TRUE = np.array([-0.12, 0.05, 0.001, -0.0015, 0.0])
BOARD = Board(cols=9, rows=6, square_m=0.025)


def _pose(rvec, tvec) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rvec, float))[0]
    T[:3, 3] = tvec
    return T


def render_plane(texture, tex_from_plane, T_cam_plane, K, dist, w=W, h=H, ss=2):
    """Photo of a textured plane (the library's renderer with this file's default size)."""
    return samples.render_plane(texture, tex_from_plane, T_cam_plane, K, dist, w, h, ss)


def board_photo(T_cam_board, K=K_TRUE, dist=DIST_TRUE, px=40, margin=40, w=W, h=H):
    tex = BOARD.render(px, margin)
    off = margin + px - 0.5

    def tex_from_plane(x, y):
        return off + x / BOARD.square_m * px, off + y / BOARD.square_m * px

    return render_plane(tex, tex_from_plane, T_cam_board, K, dist, w, h)


def board_views(n=8, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        rvec = rng.normal(0, 0.35, 3)
        rvec[2] = rng.normal(0, 0.2)
        T = _pose(rvec, [0, 0, 0])
        centre = T[:3, :3] @ np.array([4 * 0.025, 2.5 * 0.025, 0])
        T[:3, 3] = (
            np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.04, 0.04), rng.uniform(0.35, 0.5)])
            - centre
        )
        out.append(T)
    return out


@pytest.fixture(scope="module")
def calib_photos():
    poses = board_views(8)
    return poses, [board_photo(T) for T in poses]


class TestDetectBoard:
    def test_corners_match_projection(self, calib_photos):
        poses, photos = calib_photos
        det = detect_board(photos[0], BOARD)
        assert det is not None
        uv, ids = det
        obj = BOARD.object_points().numpy()
        rvec = cv2.Rodrigues(poses[0][:3, :3])[0]
        proj, _ = cv2.projectPoints(obj, rvec, poses[0][:3, 3], K_TRUE, DIST_TRUE)
        err = np.linalg.norm(proj.reshape(-1, 2)[ids.numpy()] - uv.numpy(), axis=-1)
        assert err.max() < 0.25

    def test_not_found(self):
        assert detect_board(np.full((120, 160), 0.5), BOARD) is None


class TestCalibrateCamera:
    def test_recovers_known_camera(self, calib_photos):
        _, photos = calib_photos
        res = calibrate_camera([torch.from_numpy(p).float() for p in photos], BOARD)
        assert res.width == W and res.height == H and len(res.used) == 8
        assert res.rms < 0.1 and res.verdict == "good"
        K = res.K.numpy()
        assert abs(K[0, 0] - 600) < 1.0 and abs(K[1, 1] - 605) < 1.0
        assert abs(K[0, 2] - 322.5) < 1.0 and abs(K[1, 2] - 238) < 1.0
        d = res.distortion.numpy()
        assert abs(d[0] - DIST_TRUE[0]) < 0.02 and abs(d[1] - DIST_TRUE[1]) < 0.05
        # the distortion field it found agrees with the true one over the image
        grid = np.stack(
            np.meshgrid(np.linspace(80, W - 80, 9), np.linspace(60, H - 60, 7)), -1
        ).reshape(-1, 1, 2)
        und_true = cv2.undistortPoints(grid, K_TRUE, DIST_TRUE, P=K_TRUE)
        und_est = cv2.undistortPoints(grid, K, d, P=K_TRUE)
        assert np.abs(und_true - und_est).max() < 1.0
        calib = res.to_calib("cam0")
        assert calib.distortion == pytest.approx(list(d))
        assert "good" in res.summary()

    def test_too_few_views(self, calib_photos):
        _, photos = calib_photos
        blank = np.full((H, W), 0.5)
        with pytest.raises(CalibrationError, match="found in 1 of 3 photos"):
            calibrate_camera([photos[0], blank, blank], BOARD)

    def test_rms_judged(self, calib_photos):
        _, photos = calib_photos
        with pytest.raises(CalibrationError, match="exceeds 0.001 px; worst: photo"):
            calibrate_camera(photos[:4], BOARD, max_rms=0.001)

    def test_mixed_sizes(self, calib_photos):
        _, photos = calib_photos
        with pytest.raises(CalibrationError, match="one image size"):
            calibrate_camera([photos[0], photos[1][:200]], BOARD)

    def test_judge(self):
        assert [judge_rms(x) for x in (0.2, 0.7, 3.0)] == ["good", "acceptable", "poor"]

    def test_bad_board(self):
        with pytest.raises(CalibrationError, match="kind"):
            Board(9, 6, 0.02, kind="dots")


@pytest.mark.skipif(not hasattr(cv2, "aruco"), reason="cv2.aruco is not in this OpenCV build")
class TestCharuco:
    def test_detects_charuco(self):
        board = Board(cols=7, rows=5, square_m=0.03, kind="charuco", marker_m=0.022)
        tex = board.render(60, 30)
        T = _pose([0.2, -0.15, 0.05], [-0.1, -0.07, 0.45])

        def tex_from_plane(x, y):
            return 30 + x / 0.03 * 60 - 0.5, 30 + y / 0.03 * 60 - 0.5

        photo = render_plane(tex, tex_from_plane, T, K_TRUE, np.zeros(5))
        det = detect_board(photo, board)
        assert det is not None
        uv, ids = det
        obj = board.object_points().numpy()[ids.numpy()]
        proj, _ = cv2.projectPoints(obj, cv2.Rodrigues(T[:3, :3])[0], T[:3, 3], K_TRUE, np.zeros(5))
        assert np.linalg.norm(proj.reshape(-1, 2) - uv.numpy(), axis=-1).max() < 0.5

    def test_calibrates_from_charuco(self):
        board = Board(cols=7, rows=5, square_m=0.03, kind="charuco", marker_m=0.022)
        tex = board.render(60, 30)

        def tex_from_plane(x, y):
            return 30 + x / 0.03 * 60 - 0.5, 30 + y / 0.03 * 60 - 0.5

        rng = np.random.default_rng(5)
        photos = []
        for _ in range(8):
            rvec = rng.normal(0, 0.45, 3)
            R = cv2.Rodrigues(rvec)[0]
            t = np.array(
                [rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), rng.uniform(0.45, 0.55)]
            )
            T = _pose(rvec, t - R @ np.array([0.105, 0.075, 0.0]))
            photos.append(render_plane(tex, tex_from_plane, T, K_TRUE, DIST_TRUE))
        res = calibrate_camera(photos, board)
        K = res.K.numpy()
        assert len(res.used) == 8 and res.rms < 0.15  # reached 0.062 px
        # reached: fx 598.9, fy 603.7, cx 321.5, cy 239.4
        assert abs(K[0, 0] - 600) < 2.5 and abs(K[1, 1] - 605) < 2.5
        assert abs(K[0, 2] - 322.5) < 2.5 and abs(K[1, 2] - 238) < 2.5


class TestMonitorPose:
    def test_recovers_pose(self):
        n_rows, n_cols, wm, hm, sq = 600, 800, 0.40, 0.30, 50
        from torchrecon.capture.monitor_images import checkerboard

        tex = checkerboard(n_rows, n_cols, sq).numpy()[..., 0] * 255.0
        T_true = _pose([0.15, -0.25, 0.03], [0.02, -0.01, 0.7])

        def tex_from_plane(x, y):  # monitor metric -> (col, row)
            return x / (wm / n_cols) + (n_cols - 1) / 2, y / (hm / n_rows) + (n_rows - 1) / 2

        photo = render_plane(tex, tex_from_plane, T_true, K_TRUE, DIST_TRUE)
        est = monitor_pose(photo, torch.from_numpy(K_TRUE), DIST_TRUE, n_rows, n_cols, wm, hm, sq)
        dt = np.linalg.norm(est.T[:3, 3].numpy() - T_true[:3, 3])
        dR = cv2.Rodrigues(est.T[:3, :3].numpy() @ T_true[:3, :3].T)[0]
        assert dt < 1e-3 and np.degrees(np.linalg.norm(dR)) < 0.1
        assert est.rms < 0.3 and est.n_points == 11 * 15

    def test_corner_layout(self):
        rc = monitor_checker_corners(64, 96, 16)
        assert rc.shape == (3, 5, 2)
        assert rc[0, 0].tolist() == [15.5, 15.5] and rc[-1, -1].tolist() == [47.5, 79.5]
        p = monitor_rc_to_metric(
            torch.tensor([[31.5, 47.5]], dtype=torch.float64), 64, 96, 0.3, 0.2
        )
        assert torch.allclose(p, torch.zeros(1, 3, dtype=torch.float64), atol=1e-12)

    def test_not_found(self):
        with pytest.raises(CalibrationError, match="not found"):
            monitor_pose(np.zeros((100, 100)), torch.eye(3), [0] * 5, 64, 64, 0.2, 0.2, 16)


class TestFitGamma:
    def test_known_answer(self):
        v = torch.linspace(0, 1, 11)
        m = 0.02 + 0.8 * v.double() ** 2.4
        fit = fit_gamma(v, m)
        assert fit.gamma == pytest.approx(2.4, abs=1e-4)
        assert fit.brightness == pytest.approx(0.8, abs=1e-4)
        assert fit.black == pytest.approx(0.02, abs=1e-4) and fit.rms < 1e-6

    def test_images_and_noise(self):
        g = torch.Generator().manual_seed(0)
        v = torch.linspace(0, 1, 9)
        imgs = (0.7 * v.double() ** 2.2)[:, None, None, None] + 0.002 * torch.randn(
            9, 8, 8, 3, generator=g, dtype=torch.float64
        )
        fit = fit_gamma(v, imgs)
        assert abs(fit.gamma - 2.2) < 0.03

    def test_saturated(self):
        v = torch.linspace(0, 1, 6)
        with pytest.raises(CalibrationError, match="saturated"):
            fit_gamma(v, v.double().clamp(max=0.3) * 4)


class TestTurntableAxis:
    def test_recovers_axis(self):
        axis = torch.tensor([0.1, -0.95, 0.2], dtype=torch.float64)
        axis = axis / axis.norm()
        point = torch.tensor([0.02, 0.05, 0.6], dtype=torch.float64)
        T0 = torch.from_numpy(_pose([0.3, 0.1, -0.2], [-0.05, 0.0, 0.55]))
        angles = torch.tensor([0.0, 0.3, 0.7, 1.1, 1.6], dtype=torch.float64)
        Ts = []
        for a in angles:
            R = axis_angle_to_matrix(axis * a)
            Tr = torch.eye(4, dtype=torch.float64)
            Tr[:3, :3] = R
            Tr[:3, 3] = point - R @ point
            Ts.append(Tr @ T0)
        fit = turntable_axis(torch.stack(Ts), BOARD.object_points())
        assert torch.allclose(fit.axis_dir, axis, atol=1e-9)
        off = fit.axis_point - point
        assert float((off - (off @ axis) * axis).norm()) < 1e-9
        assert torch.allclose(fit.angles, angles, atol=1e-9) and fit.rms_m < 1e-9
        w = fit.to_world(torch.eye(4, dtype=torch.float64))
        assert w.dir.tolist() == pytest.approx(axis.tolist())
        assert float((w.point - fit.axis_point).norm()) < 1e-12

    def test_not_a_rotation(self):
        T = torch.eye(4, dtype=torch.float64).repeat(4, 1, 1)
        T[:, :3, 3] = torch.randn(
            4, 3, generator=torch.Generator().manual_seed(1), dtype=torch.float64
        )
        with pytest.raises(CalibrationError):
            turntable_axis(T, BOARD.object_points())

    def test_too_few(self):
        with pytest.raises(CalibrationError, match=">= 3"):
            turntable_axis(torch.eye(4).repeat(2, 1, 1), BOARD.object_points())


class TestProperties:
    @settings(max_examples=25, deadline=None)
    @given(
        axis=st.tuples(*[st.floats(-1, 1)] * 3).filter(lambda v: sum(x * x for x in v) > 0.05),
        step=st.floats(0.15, 0.6),
        seed=st.integers(0, 2**16),
    )
    def test_turntable_axis_any_axis(self, axis, step, seed):
        g = torch.Generator().manual_seed(seed)
        n = torch.tensor(axis, dtype=torch.float64)
        n = n / n.norm()
        point = torch.randn(3, generator=g, dtype=torch.float64) * 0.1
        T0 = torch.eye(4, dtype=torch.float64)
        T0[:3, :3] = axis_angle_to_matrix(torch.randn(3, generator=g, dtype=torch.float64))
        T0[:3, 3] = torch.randn(3, generator=g, dtype=torch.float64) * 0.1
        Ts = []
        for k in range(4):
            R = axis_angle_to_matrix(n * step * k)
            Tr = torch.eye(4, dtype=torch.float64)
            Tr[:3, :3], Tr[:3, 3] = R, point - R @ point
            Ts.append(Tr @ T0)
        fit = turntable_axis(torch.stack(Ts), BOARD.object_points())
        assert torch.allclose(fit.axis_dir, n, atol=1e-7)
        off = fit.axis_point - point
        assert float((off - (off @ n) * n).norm()) < 1e-7
        assert torch.allclose(fit.angles, step * torch.arange(4, dtype=torch.float64), atol=1e-7)

    @settings(max_examples=25, deadline=None)
    @given(rot=st.tuples(*[st.floats(-3, 3)] * 3), seed=st.integers(0, 2**16))
    def test_rigid_round_trip(self, rot, seed):
        g = torch.Generator().manual_seed(seed)
        p2 = torch.randn(12, 3, generator=g, dtype=torch.float64)
        R = axis_angle_to_matrix(torch.tensor(rot, dtype=torch.float64))
        t = torch.randn(3, generator=g, dtype=torch.float64)
        T, rms = rigid_from_points(p2 @ R.T + t, p2)
        assert torch.allclose(T[:3, :3], R, atol=1e-9) and torch.allclose(T[:3, 3], t, atol=1e-9)
        assert rms < 1e-9


class TestRigidFromPoints:
    def test_known_pose(self):
        g = torch.Generator().manual_seed(3)
        p2 = torch.randn(30, 3, generator=g, dtype=torch.float64)
        R = axis_angle_to_matrix(torch.tensor([0.2, -0.4, 0.9], dtype=torch.float64))
        t = torch.tensor([0.3, -0.1, 0.05], dtype=torch.float64)
        p1 = p2 @ R.T + t
        p1[0] = float("nan")
        T, rms = rigid_from_points(p1, p2)
        assert torch.allclose(T[:3, :3], R, atol=1e-10) and torch.allclose(T[:3, 3], t, atol=1e-10)
        assert rms < 1e-10

    def test_device_and_dtype_follow_inputs(self, device, dtype):
        g = torch.Generator().manual_seed(4)
        p2 = torch.randn(10, 3, generator=g, dtype=dtype).to(device)
        T, _ = rigid_from_points(p2 + 1.0, p2)
        assert T.device.type == device.type
        assert torch.allclose(T[:3, 3].cpu(), torch.ones(3, dtype=T.dtype), atol=1e-4)
        Ts = torch.eye(4, dtype=dtype).repeat(3, 1, 1)
        for k in range(3):
            Ts[k, :3, :3] = axis_angle_to_matrix(torch.tensor([0.0, 0.0, 0.3 * k], dtype=dtype))
        fit = turntable_axis(Ts.to(device), BOARD.object_points().to(device))
        assert fit.axis_dir.device.type == device.type
        assert torch.allclose(
            fit.axis_dir.cpu(), torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64), atol=1e-4
        )

    def test_collinear(self):
        p = torch.stack([torch.arange(5.0), torch.zeros(5), torch.zeros(5)], -1).double()
        with pytest.raises(CalibrationError, match="collinear"):
            rigid_from_points(p, p)


class TestToFPoseFromMarker:
    def test_recovers_relative_pose(self):
        from torchrecon.calib import tof_pose_from_marker
        from torchrecon.tof_frame import ToFFrame

        w, h = 320, 240
        K = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])
        T_world_board = np.eye(4)
        T_world_cam1 = _pose([0.05, -0.05, 0.0], [0.1, 0.06, -0.5])
        T_world_cam2 = _pose([0.0, -0.15, 0.05], [0.17, 0.05, -0.48])

        def view(T_world_cam):
            T_cam_board = np.linalg.inv(T_world_cam) @ T_world_board
            amp = board_photo(T_cam_board, K=K, dist=np.zeros(5), w=w, h=h)
            v, u = np.mgrid[0:h, 0:w].astype(np.float64)
            rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
            n, t = T_cam_board[:3, 2], T_cam_board[:3, 3]
            depth = (n @ t) / (rays @ n)
            pts = rays * depth[..., None]
            return ToFFrame(
                torch.from_numpy(amp).float(),
                torch.from_numpy(pts[..., 2]).float(),
                torch.from_numpy(pts).float(),
                torch.from_numpy(K).float(),
            )

        T, rms = tof_pose_from_marker(view(T_world_cam1), view(T_world_cam2), BOARD)
        T_true = np.linalg.inv(T_world_cam1) @ T_world_cam2
        # reached: 0.012 mm, residual RMS 0.08 mm, rotation < 0.01 degree (exact point maps)
        assert np.abs(T.numpy()[:3, 3] - T_true[:3, 3]).max() < 1e-4 and rms < 5e-4
        dR = cv2.Rodrigues(T.numpy()[:3, :3] @ T_true[:3, :3].T)[0]
        assert np.degrees(np.linalg.norm(dR)) < 0.05


class TestRigFile:
    def test_round_trip_and_apply(self, tmp_path):
        from torchrecon.capture.format import CameraCalib, CaptureManifest, FrameRecord

        cam = CameraCalib(
            "cam0",
            torch.eye(3, dtype=torch.float64),
            torch.eye(4, dtype=torch.float64),
            8,
            6,
            [0.1, 0, 0, 0, 0],
        )
        rig = RigFile(
            cameras=[cam],
            turntable={"axis_point": [0, 0, 0.1], "axis_dir": [0, 0, 1]},
            reports={"camera": {"rms": 0.2}},
        )
        rig.save(tmp_path / "rig.json")
        back = RigFile.load(tmp_path / "rig.json")
        assert back.cameras[0].distortion == [0.1, 0, 0, 0, 0]
        assert back.turntable.dir.tolist() == [0, 0, 1]
        old = CameraCalib(
            "cam0",
            torch.diag(torch.tensor([2.0, 2.0, 1.0], dtype=torch.float64)),
            torch.eye(4, dtype=torch.float64),
            8,
            6,
        )
        CaptureManifest(cameras=[old], frames=[FrameRecord(0, "frames/a.png")]).save(
            tmp_path / "cap"
        )
        apply_to_capture(tmp_path / "cap", back)
        m = CaptureManifest.load(tmp_path / "cap")
        assert float(m.cameras[0].K[0, 0]) == 1.0 and m.turntable.to_json()["axis_point"] == [
            0,
            0,
            0.1,
        ]

    def test_bad_file(self, tmp_path):
        (tmp_path / "r.json").write_text(
            '{"format": "torchrecon.rig", "version": 1, "turntable": {"axis_point": [0, 0], "axis_dir": [0, 0, 1]}}'
        )
        with pytest.raises(
            FormatError, match=r"turntable.axis_point: expected 3 finite numbers, found \[0, 0\]"
        ):
            RigFile.load(tmp_path / "r.json")
        (tmp_path / "s.json").write_text('{"format": "other"}')
        with pytest.raises(FormatError, match="expected format 'torchrecon.rig'"):
            RigFile.load(tmp_path / "s.json")

    def test_size_mismatch(self, tmp_path):
        from torchrecon.capture.format import CameraCalib, CaptureManifest, FrameRecord

        a = CameraCalib(
            "cam0", torch.eye(3, dtype=torch.float64), torch.eye(4, dtype=torch.float64), 8, 6
        )
        b = CameraCalib(
            "cam0", torch.eye(3, dtype=torch.float64), torch.eye(4, dtype=torch.float64), 16, 12
        )
        CaptureManifest(cameras=[a], frames=[FrameRecord(0, "f.png")]).save(tmp_path)
        with pytest.raises(CalibrationError, match="8x6, the calibration is for 16x12"):
            apply_to_capture(tmp_path, RigFile(cameras=[b]))


# ------------------------------------------------------------------ the calibrate CLI end to end
EMPTY_SCENE = {
    "name": "bare",
    "rig": {
        "camera": {"width": 160, "height": 120, "fov_x": 0.8},
        "cameras": [
            {
                "name": "cam0",
                "eye": [0.02, -0.6, 0.11],
                "target": [0.0, 0.2, 0.1],
                "up": [0.0, 0.0, 1.0],
            }
        ],
        "monitor": {
            "n_rows": 240,
            "n_cols": 320,
            "width_m": 0.4,
            "height_m": 0.3,
            "center": [0.0, 0.2, 0.1],
            "normal": [0.0, 1.0, 0.0],
            "up": [0.0, 0.0, 1.0],
            "gamma": 2.4,
            "brightness": 0.8,
        },
        "monitor_positions": [0.0],
    },
    "objects": [],
    "ambient": [0.01, 0.01, 0.01],
    "noise_sigma": 0.0,
    "supersample": 2,
}


@pytest.fixture(scope="module")
def bare_lab(tmp_path_factory):
    """The virtual lab with no object: the camera sees the monitor directly."""
    import yaml

    from torchrecon.devices import open_camera

    root = tmp_path_factory.mktemp("bare")
    scene = root / "bare.yaml"
    scene.write_text(yaml.safe_dump(EMPTY_SCENE))
    rig = RigFile(cameras=[open_camera(f"sim:{scene}").calibration()])
    rig.save(root / "rig.json")
    return scene, root / "rig.json"


class TestCalibrateCLI:
    def test_monitor_pose_from_the_virtual_lab(self, bare_lab, tmp_path, capsys):
        from torchrecon.cli import main
        from torchrecon.devices import open_display

        scene, rig = bare_lab
        sim = ["--camera", f"sim:{scene}", "--display", f"sim:{scene}", "--quiet"]
        assert main(["acquire", "checker:40", *sim, "--out", str(tmp_path / "c")]) == 0
        photo = tmp_path / "c" / "frames" / "0000_checker_40.png"
        assert (
            main(
                [
                    "calibrate",
                    "monitor",
                    str(photo),
                    "--square-px",
                    "40",
                    "--rig",
                    str(rig),
                    "--monitor-rows",
                    "240",
                    "--monitor-cols",
                    "320",
                    "--width-m",
                    "0.4",
                    "--height-m",
                    "0.3",
                ]
            )
            == 0
        )
        assert "RMS reprojection error" in capsys.readouterr().out
        got = RigFile.load(rig).monitor.positions[0]
        true = open_display(f"sim:{scene}").monitor_calib().positions[0]
        # reached: 0.13 mm and 0.70 degrees at 160x120 (0.25 degrees at 320x240)
        assert float((got[:3, 3] - true[:3, 3]).norm()) < 1e-3  # metres, at 0.8 m
        dR = got[:3, :3] @ true[:3, :3].T
        assert math.degrees(math.acos(min(1.0, (float(torch.diagonal(dR).sum()) - 1) / 2))) < 1.0

    def test_gamma_from_the_virtual_lab(self, bare_lab, tmp_path, capsys):
        from torchrecon.cli import main

        scene, rig = bare_lab
        ramp = tmp_path / "ramp"
        assert (
            main(
                [
                    "calibrate",
                    "gamma-ramp",
                    "--out",
                    str(ramp),
                    "--monitor-rows",
                    "240",
                    "--monitor-cols",
                    "320",
                    "--levels",
                    "7",
                ]
            )
            == 0
        )
        photos = sorted(str(p) for p in ramp.glob("*.png"))
        sim = ["--camera", f"sim:{scene}", "--display", f"sim:{scene}", "--quiet"]
        assert main(["acquire", *photos, *sim, "--out", str(tmp_path / "g")]) == 0
        capsys.readouterr()
        assert main(["calibrate", "gamma", str(tmp_path / "g"), "--rig", str(rig)]) == 0
        assert "calibrate gamma: gamma 2.4" in capsys.readouterr().out
        mon = RigFile.load(rig).monitor
        rep = RigFile.load(rig).reports["gamma"]
        assert abs(mon.gamma - 2.4) < 0.01 and abs(rep["black"] - 0.01) < 0.005

    def test_camera_and_turntable_from_photos(self, tmp_path, capsys, calib_photos):
        from torchrecon.cli import main
        from torchrecon.fileio import write_image

        for k, photo in enumerate(calib_photos[1][:5]):
            write_image(
                tmp_path / "cam" / f"b{k}.png",
                torch.from_numpy(photo).float()[..., None].expand(H, W, 3),
                "png16",
            )
        rig = tmp_path / "rig.json"
        board = ["--cols", "9", "--rows", "6", "--square", "0.025"]
        assert main(["calibrate", "camera", str(tmp_path / "cam"), *board, "--rig", str(rig)]) == 0
        assert "(good) over 5 views" in capsys.readouterr().out
        # a board lying on a turntable, seen from 50 degrees above; the axis is the camera's
        # -y axis through (0, 0.02, 0.47)
        axis = np.array([0.0, -1.0, 0.0])
        centre = np.array([0.0, 0.02, 0.47])
        R0 = cv2.Rodrigues(np.array([0.9, 0.0, 0.0]))[0]
        T0 = np.eye(4)
        T0[:3, :3], T0[:3, 3] = R0, np.array([0.0, 0.02, 0.45]) - R0 @ np.array([0.1, 0.0625, 0.0])
        for k, a in enumerate([0.0, 0.25, 0.5, 0.75]):
            R = cv2.Rodrigues(axis * a)[0]
            Tr = np.eye(4)
            Tr[:3, :3], Tr[:3, 3] = R, centre - R @ centre
            write_image(
                tmp_path / "tt" / f"a{k}.png",
                torch.from_numpy(board_photo(Tr @ T0)).float()[..., None].expand(H, W, 3),
                "png16",
            )
        assert (
            main(["calibrate", "turntable", str(tmp_path / "tt"), *board, "--rig", str(rig)]) == 0
        )
        out = capsys.readouterr().out
        assert "circle-fit RMS" in out and "(good)" in out
        reached = RigFile.load(rig).reports["turntable"]["angles_deg"]
        assert reached == pytest.approx([math.degrees(a) for a in (0.0, 0.25, 0.5, 0.75)], abs=0.1)
        tt = RigFile.load(rig).turntable
        d = tt.dir.numpy()
        assert np.degrees(np.arccos(min(1.0, abs(d @ axis)))) < 1.0 and d @ axis > 0
        off = tt.point.numpy() - centre
        assert np.linalg.norm(off - (off @ axis) * axis) < 3e-3

    def test_tof_pose_given_and_errors(self, tmp_path, capsys):
        from torchrecon.cli import main
        from torchrecon.tof_frame import ToFFrame, load_pose, save_pose

        f = ToFFrame(torch.ones(4, 5), torch.ones(4, 5), torch.zeros(4, 5, 3), torch.eye(3))
        f.save(tmp_path / "v1.npz")
        f.save(tmp_path / "v2.npz")
        T = torch.eye(4, dtype=torch.float64)
        T[0, 3] = 0.3
        save_pose(tmp_path / "robot.json", T)
        args = [
            "calibrate",
            "tof-pose",
            str(tmp_path / "v1.npz"),
            str(tmp_path / "v2.npz"),
            "--out",
            str(tmp_path / "pose.json"),
            "--rig",
            str(tmp_path / "rig.json"),
        ]
        assert main([*args, "--given", str(tmp_path / "robot.json")]) == 0
        assert "views 0.300 m apart (given)" in capsys.readouterr().out
        assert torch.equal(load_pose(tmp_path / "pose.json"), T)
        assert RigFile.load(tmp_path / "rig.json").tof["T_view1_view2"][0][3] == 0.3
        assert main(args) == 2
        assert "give --given POSE or the board" in capsys.readouterr().err

    def test_monitor_needs_a_camera(self, tmp_path, capsys):
        from torchrecon.cli import main

        assert (
            main(
                [
                    "calibrate",
                    "monitor",
                    str(tmp_path / "x.png"),
                    "--square-px",
                    "8",
                    "--rig",
                    str(tmp_path / "r.json"),
                ]
            )
            == 2
        )
        assert (
            "no calibrated camera 0; run 'torchrecon calibrate camera' first"
            in capsys.readouterr().err
        )


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (
            ["camera", "p.png", "--cols", "0", "--rows", "6", "--square", "0.025"],
            "positive integer",
        ),
        (["camera", "p.png", "--cols", "9", "--rows", "6", "--square", "-1"], "a number > 0"),
        (
            [
                "camera",
                "p.png",
                "--cols",
                "9",
                "--rows",
                "6",
                "--square",
                "0.02",
                "--camera-index",
                "-1",
            ],
            "integer >= 0",
        ),
        (
            ["gamma-ramp", "--out", "r", "--monitor-rows", "0", "--monitor-cols", "4"],
            "positive integer",
        ),
    ],
)
def test_calibrate_refuses_out_of_range_numbers(args, expected, capsys):
    """Numbers a calibration step cannot use are refused by the parser, in one line."""
    from torchrecon.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["calibrate", *args])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert expected in err


class TestCalibrationSamples:
    """``calibrate sample`` writes photos whose calibration gives back the recorded truth."""

    def test_every_step_recovers_the_truth(self, tmp_path, capsys):
        import json
        import shlex

        from torchrecon.cli import main

        out = tmp_path / "samples"
        assert main(["calibrate", "sample", "--out", str(out)]) == 0
        printed = capsys.readouterr().out
        commands = (out / "commands.txt").read_text().splitlines()
        assert len(commands) == 3 and all(c in printed for c in commands)
        for c in commands:
            argv = shlex.split(c)
            assert argv[0] == "torchrecon"
            assert main(argv[1:]) == 0, c
        truth = json.loads((out / "truth.json").read_text())
        rig = RigFile.load(out / "rig.json")
        cam = rig.cameras[0]
        K = cam.K.numpy()
        # reached: every entry of K within 0.41 px (8 photos, seed 0)
        assert np.abs(K - np.array(truth["K"])).max() < 1.0
        T_true = np.array(truth["monitor"]["T_cam_monitor"])
        T_got = rig.monitor.positions[0].numpy()
        # reached: 0.56 mm at 0.75 m
        assert np.linalg.norm(T_got[:3, 3] - T_true[:3, 3]) < 2e-3
        d = rig.turntable.dir.numpy()
        axis = np.array(truth["turntable"]["axis_dir_cam"])
        assert np.degrees(np.arccos(min(1.0, d @ axis))) < 0.5
        off = rig.turntable.point.numpy() - np.array(truth["turntable"]["axis_point_cam"])
        assert np.linalg.norm(off - (off @ axis) * axis) < 2e-3
        reached = rig.reports["turntable"]["angles_deg"]
        assert reached == pytest.approx(truth["turntable"]["angles_deg"], abs=0.2)

    def test_refuses_a_folder_with_files(self, tmp_path, capsys):
        from torchrecon.cli import main

        (tmp_path / "x.txt").write_text("x")
        assert main(["calibrate", "sample", "--out", str(tmp_path)]) == 2
        assert "expected a new or empty folder" in capsys.readouterr().err

    def test_deterministic(self, tmp_path):
        a = samples.write_calibration_samples(tmp_path / "a", seed=3, n_camera=2)
        b = samples.write_calibration_samples(tmp_path / "b", seed=3, n_camera=2)
        assert a == b
        for name in ("board_00.png", "board_01.png"):
            assert (tmp_path / "a" / "camera" / name).read_bytes() == (
                tmp_path / "b" / "camera" / name
            ).read_bytes()
