"""Sample calibration photos with a known answer: photographs of a plane (a board, a monitor
showing ``checker:N``) rendered through an OpenCV camera with distortion, and
:func:`write_calibration_samples`, the folder that lets every ``torchrecon calibrate`` step be
tried without a rig.

The renderer is exact up to the supersampling: every supersampled pixel is undistorted
(``cv2.undistortPoints``), its ray is intersected with the plane ``z = 0`` of ``T_cam_plane``
and the plane's texture is looked up bilinearly (``cv2.remap``); the samples are then averaged
(``cv2.INTER_AREA``). The tests of the calibration use the same renderer, so the figures that
:func:`write_calibration_samples` records in ``truth.json`` are what the calibration reaches on
photos like these.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from torchrecon.calib.board import Board
from torchrecon.calib.opencv_bridge import opencv

TexFromPlane = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]

_RAYS: dict[tuple, np.ndarray] = {}


def _normalised_rays(K: np.ndarray, dist: np.ndarray, w: int, h: int, ss: int) -> np.ndarray:
    """``(h*ss*w*ss, 2)`` undistorted normalised coordinates of the supersampled pixels (cached
    per camera: the calibration tests render many photos through one camera)."""
    cv2 = opencv()
    Ks = K.astype(np.float64).copy()
    Ks[:2] *= ss
    Ks[0, 2] += 0.5 * (ss - 1)
    Ks[1, 2] += 0.5 * (ss - 1)
    key = (Ks.tobytes(), dist.tobytes(), w, h, ss)
    if key not in _RAYS:
        if len(_RAYS) > 8:
            _RAYS.clear()
        vv, uu = np.mgrid[0 : h * ss, 0 : w * ss].astype(np.float64)
        pts = np.stack([uu.ravel(), vv.ravel()], -1).reshape(-1, 1, 2)
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-9)
        _RAYS[key] = cv2.undistortPoints(pts, Ks, dist, None, None, None, crit).reshape(-1, 2)
    return _RAYS[key]


def render_plane(
    texture: np.ndarray,
    tex_from_plane: TexFromPlane,
    T_cam_plane: np.ndarray,
    K: np.ndarray,
    dist: np.ndarray | list[float],
    w: int,
    h: int,
    ss: int = 2,
    background: float = 128.0,
) -> np.ndarray:
    """A grey photo ``(h, w)`` in [0, 1] of a textured plane.

    Args:
        texture: ``(Ht, Wt)`` 8-bit-range grey values (0..255).
        tex_from_plane: plane metres ``(x, y)`` -> texture pixel ``(u, v)`` (column, row).
        T_cam_plane: ``(4, 4)`` plane-to-camera pose (the plane is its ``z = 0``).
        K: ``(3, 3)`` intrinsics; dist: OpenCV distortion coefficients (4, 5 or more).
        w, h: the photo's size; ss: supersampling per axis.
        background: grey level (0..255) where the ray misses the texture.
    """
    cv2 = opencv()
    d = np.asarray(dist, dtype=np.float64).reshape(-1)
    xn = _normalised_rays(np.asarray(K, np.float64), d, w, h, ss)
    M = np.asarray(T_cam_plane, np.float64)[:3][:, [0, 1, 3]]
    b = np.linalg.solve(M, np.stack([xn[:, 0], xn[:, 1], np.ones(len(xn))], 0))
    bx, by = b[0] / b[2], b[1] / b[2]
    tu, tv = tex_from_plane(bx, by)
    img = cv2.remap(
        texture.astype(np.float32),
        tu.reshape(h * ss, w * ss).astype(np.float32),
        tv.reshape(h * ss, w * ss).astype(np.float32),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=float(background),
    )
    img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
    return img / 255.0


def board_photo(
    board: Board,
    T_cam_board: np.ndarray,
    K: np.ndarray,
    dist: np.ndarray | list[float],
    w: int,
    h: int,
    px: int = 40,
    margin: int = 40,
) -> np.ndarray:
    """A grey photo ``(h, w)`` of a checkerboard ``board`` at ``T_cam_board`` (board frame:
    origin at the first inner corner, :meth:`Board.object_points`)."""
    if board.kind != "checkerboard":
        raise ValueError("board_photo: renders checkerboards only")
    tex = board.render(px, margin)
    off = margin + px - 0.5

    def tex_from_plane(x, y):
        return off + x / board.square_m * px, off + y / board.square_m * px

    return render_plane(tex, tex_from_plane, T_cam_board, K, dist, w, h)


def monitor_photo(
    n_rows: int,
    n_cols: int,
    width_m: float,
    height_m: float,
    square_px: int,
    T_cam_monitor: np.ndarray,
    K: np.ndarray,
    dist: np.ndarray | list[float],
    w: int,
    h: int,
) -> np.ndarray:
    """A grey photo ``(h, w)`` of the monitor showing the ``checker:square_px`` image, in the
    monitor frame of :func:`~torchrecon.calib.monitor_rc_to_metric` (a dark room: black
    around the screen)."""
    from torchrecon.capture.monitor_images import checkerboard

    tex = checkerboard(n_rows, n_cols, square_px).numpy()[..., 0] * 255.0

    def tex_from_plane(x, y):
        return x / (width_m / n_cols) + (n_cols - 1) / 2, y / (height_m / n_rows) + (n_rows - 1) / 2

    return render_plane(tex, tex_from_plane, T_cam_monitor, K, dist, w, h, background=10.0)


def _pose(rvec, tvec) -> np.ndarray:
    """``(4, 4)`` pose of rotation vector ``rvec (3,)`` (Rodrigues) and translation ``tvec (3,)``."""
    cv2 = opencv()
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rvec, np.float64).reshape(3, 1))[0]
    T[:3, 3] = tvec
    return T


# the sample rig: a 640 x 480 camera with real-lens distortion, a 9 x 6 board of 25 mm squares,
# a 1024 x 768 monitor of 0.40 x 0.30 m at 0.75 m, a turntable 0.45 m in front of the camera
SAMPLE_SIZE = (640, 480)
SAMPLE_K = np.array([[600.0, 0.0, 322.5], [0.0, 605.0, 238.0], [0.0, 0.0, 1.0]])
SAMPLE_DIST = np.array([-0.12, 0.05, 0.001, -0.0015, 0.0])
SAMPLE_BOARD = Board(cols=9, rows=6, square_m=0.025)
SAMPLE_MONITOR = {"n_rows": 768, "n_cols": 1024, "width_m": 0.40, "height_m": 0.30}
SAMPLE_SQUARE_PX = 64


def _board_poses(n: int, rng: np.random.Generator, board: Board) -> list[np.ndarray]:
    """``n`` board poses 0.35-0.5 m in front of the camera, tilted up to ~20 degrees."""
    c, r = board.corner_grid
    centre_b = np.array([(c - 1) / 2 * board.square_m, (r - 1) / 2 * board.square_m, 0.0])
    out = []
    for _ in range(n):
        rvec = rng.normal(0.0, 0.35, 3)
        rvec[2] = rng.normal(0.0, 0.2)
        T = _pose(rvec, [0.0, 0.0, 0.0])
        want = np.array(
            [rng.uniform(-0.05, 0.05), rng.uniform(-0.04, 0.04), rng.uniform(0.35, 0.5)]
        )
        T[:3, 3] = want - T[:3, :3] @ centre_b
        out.append(T)
    return out


def write_calibration_samples(
    out: str | os.PathLike, seed: int = 0, n_camera: int = 8, turntable_deg: float = 15.0
) -> dict:
    """Write sample photos for ``calibrate camera``, ``calibrate monitor`` and ``calibrate
    turntable`` with their true answers, into ``out``:

    - ``camera/board_NN.png``: ``n_camera`` photos of :data:`SAMPLE_BOARD` (16-bit PNG);
    - ``monitor/checker_64.png``: the monitor showing ``checker:64``, seen whole;
    - ``turntable/angle_NN.png``: the board lying on a turntable, turned by ``turntable_deg``
      between photos (4 photos), seen from 50 degrees above;
    - ``truth.json``: the camera (``K``, ``distortion``), the monitor pose ``T_cam_monitor`` and
      the turntable axis (camera frame, metres), and the flags the commands need;
    - ``commands.txt``: the commands that calibrate a rig file from them.

    Deterministic per ``seed``. Returns the ``truth.json`` content.
    """
    from torchrecon.fileio import atomic_write_json, atomic_write_text, write_image

    cv2 = opencv()
    root = Path(out)
    w, h = SAMPLE_SIZE
    rng = np.random.default_rng(seed)
    board = SAMPLE_BOARD

    def save(path: Path, grey: np.ndarray) -> None:
        rgb = torch.from_numpy(grey).float()[..., None].expand(h, w, 3)
        write_image(path, rgb, "png16")

    for k, T in enumerate(_board_poses(n_camera, rng, board)):
        save(
            root / "camera" / f"board_{k:02d}.png",
            board_photo(board, T, SAMPLE_K, SAMPLE_DIST, w, h),
        )

    m = SAMPLE_MONITOR
    T_cam_monitor = _pose([0.12, -0.2, 0.02], [0.01, -0.005, 0.75])
    save(
        root / "monitor" / f"checker_{SAMPLE_SQUARE_PX}.png",
        monitor_photo(
            m["n_rows"], m["n_cols"], m["width_m"], m["height_m"], SAMPLE_SQUARE_PX,
            T_cam_monitor, SAMPLE_K, SAMPLE_DIST, w, h,
        ),
    )  # fmt: skip

    # the turntable: its axis is the camera's -y axis through (0, 0.02, 0.47); the board lies
    # on the table, its first corner 0.1 m / 0.0625 m off the axis
    axis = np.array([0.0, -1.0, 0.0])
    centre = np.array([0.0, 0.02, 0.47])
    r0 = np.array([0.9, 0.0, 0.0])
    R0 = cv2.Rodrigues(r0)[0]
    T0 = _pose(r0, np.array([0.0, 0.02, 0.45]) - R0 @ np.array([0.1, 0.0625, 0.0]))
    angles = [math.radians(turntable_deg) * k for k in range(4)]
    for k, a in enumerate(angles):
        R = cv2.Rodrigues(axis * a)[0]
        Tr = _pose(axis * a, centre - R @ centre)
        save(
            root / "turntable" / f"angle_{k:02d}.png",
            board_photo(board, Tr @ T0, SAMPLE_K, SAMPLE_DIST, w, h),
        )

    flags = f"--cols {board.cols} --rows {board.rows} --square {board.square_m}"
    mon = (
        f"--square-px {SAMPLE_SQUARE_PX} --monitor-rows {m['n_rows']} --monitor-cols {m['n_cols']} "
        f"--width-m {m['width_m']} --height-m {m['height_m']}"
    )
    truth = {
        "format": "torchrecon.calibration_samples",
        "version": 1,
        "seed": seed,
        "image_size": [w, h],
        "K": SAMPLE_K.tolist(),
        "distortion": SAMPLE_DIST.tolist(),
        "board": {"cols": board.cols, "rows": board.rows, "square_m": board.square_m},
        "monitor": dict(m, square_px=SAMPLE_SQUARE_PX, T_cam_monitor=T_cam_monitor.tolist()),
        "turntable": {
            "axis_point_cam": centre.tolist(),
            "axis_dir_cam": axis.tolist(),
            "angles_deg": [math.degrees(a) for a in angles],
        },
        "note": "camera frame = the rig's world frame: calibrate camera leaves the camera at the origin",
    }
    atomic_write_json(root / "truth.json", truth)
    commands = "\n".join(
        [
            f"torchrecon calibrate camera {root / 'camera'} {flags} --rig {root / 'rig.json'}",
            f"torchrecon calibrate monitor {root / 'monitor' / f'checker_{SAMPLE_SQUARE_PX}.png'} "
            f"{mon} --rig {root / 'rig.json'}",
            f"torchrecon calibrate turntable {root / 'turntable'} {flags} --rig {root / 'rig.json'}",
        ]
    )
    atomic_write_text(root / "commands.txt", commands + "\n")
    return truth
