"""Rig calibration with OpenCV underneath: camera, monitor pose, monitor gamma, turntable axis,
relative pose of two ToF views; and the rig file they write.

- :func:`calibrate_camera`: intrinsics + distortion from photos of a checkerboard (or a ChArUco
  board where ``cv2.aruco`` exists), Zhang's method through ``cv2.calibrateCamera``; the RMS
  reprojection error is reported and judged (:func:`judge_rms`).
- :func:`monitor_pose`: the monitor's pose from one photo of a checkerboard shown ON the monitor
  (``torchrecon`` named image ``checker:N``), ``cv2.solvePnP`` on the known pixel pitch.
- :func:`fit_gamma`: ``measured = black + brightness * value ** gamma`` from photos of a grey
  ramp (``scipy.optimize.least_squares``).
- :func:`turntable_axis`: the axis from board poses at several turntable angles: every board
  corner moves on a circle about the axis (plane fit + algebraic circle fit, all corners at once).
- :func:`rigid_from_points` / :func:`tof_pose_from_marker`: ``T_view1_view2`` of two ToF views
  from matched 3D points (Kabsch), e.g. the corners of a board seen in both amplitude images.

The rig file (format ``torchrecon.rig`` version 1, JSON, written atomically) holds the
calibrated ``cameras`` (the :class:`~torchrecon.capture.format.CameraCalib` JSON of
capture.json), ``monitor`` (:class:`~torchrecon.capture.format.MonitorCalib` JSON), ``turntable``
(``axis_point``, ``axis_dir`` world metres) and ``tof`` (``T_view1_view2``), plus ``reports``
(what each calibration measured). ``torchrecon acquire --rig RIG.json`` copies it into the
capture's ``capture.json``; :func:`apply_to_capture` writes it into an existing capture.

Conventions: OpenCV pinhole (x right, y down, z forward), poses ``T_a_b`` map points of frame b
into frame a, metres, radians. The board frame: origin at the first inner corner, x along the
board's first corner row, z into the board. The monitor frame: origin at the screen centre, x
along increasing column, y along increasing row, z away from the viewer; pixel centres at
integer (row, col).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from torchrecon.errors import CalibrationError, FormatError
from torchrecon.shape_check import check_shape

RIG_FORMAT = "torchrecon.rig"
RIG_VERSION = 1
RMS_GOOD = 0.5  # pixels: a well-taken calibration
RMS_ACCEPTABLE = 1.0  # pixels: usable, but retake the worst views


# --------------------------------------------------------------------------- helpers
def _cv2():
    import cv2

    return cv2


def _gray_u8(image: torch.Tensor | np.ndarray, name: str = "image") -> np.ndarray:
    """``(H, W)`` / ``(H, W, C)`` float in [0, 1] or uint8 -> 8-bit grey for OpenCV detectors."""
    a = image.detach().cpu().numpy() if isinstance(image, torch.Tensor) else np.asarray(image)
    if a.ndim == 3:
        if a.shape[-1] == 1:
            a = a[..., 0]
        elif a.shape[-1] in (3, 4):
            a = (
                a[..., :3].mean(-1)
                if a.dtype != np.uint8
                else _cv2().cvtColor(a[..., :3], _cv2().COLOR_RGB2GRAY)
            )
        else:
            raise CalibrationError(f"{name}: expected (H, W) or (H, W, 3), found shape {a.shape}")
    if a.ndim != 2:
        raise CalibrationError(f"{name}: expected (H, W) or (H, W, 3), found shape {a.shape}")
    if a.dtype == np.uint8:
        return a
    if a.dtype == np.uint16:
        return (a / 257.0).round().astype(np.uint8)
    a = a.astype(np.float64)
    if not np.isfinite(a).all():
        a = np.nan_to_num(a, nan=0.0)
    return np.clip(np.rint(a * 255.0), 0, 255).astype(np.uint8)


def _se3(R: np.ndarray, t: np.ndarray) -> torch.Tensor:
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = torch.from_numpy(np.asarray(R, dtype=np.float64))
    T[:3, 3] = torch.from_numpy(np.asarray(t, dtype=np.float64).reshape(3))
    return T


def _rvec_tvec(T: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    Tn = T.detach().cpu().double().numpy()
    rvec, _ = _cv2().Rodrigues(Tn[:3, :3])
    return rvec, Tn[:3, 3].reshape(3, 1)


# --------------------------------------------------------------------------- boards
@dataclass(frozen=True)
class Board:
    """A planar calibration target.

    Args:
        cols, rows: INNER corners along the board's width and height (a board of 10 x 7
            squares has 9 x 6 inner corners). For ChArUco: the number of SQUARES.
        square_m: square side in metres.
        kind: ``"checkerboard"`` or ``"charuco"``.
        marker_m: ChArUco marker side (metres).
        dictionary: ChArUco ArUco dictionary name (``DICT_4X4_50`` ...).
    """

    cols: int
    rows: int
    square_m: float
    kind: str = "checkerboard"
    marker_m: float = 0.0
    dictionary: str = "DICT_4X4_50"

    def __post_init__(self) -> None:
        if self.kind not in ("checkerboard", "charuco"):
            raise CalibrationError(
                f"board: expected kind checkerboard or charuco, found {self.kind!r}"
            )
        if self.cols < 2 or self.rows < 2 or not self.square_m > 0:
            raise CalibrationError(
                f"board: expected >= 2 x 2 corners and a positive square, found {self.cols} x {self.rows}, {self.square_m} m"
            )
        if self.kind == "charuco" and not 0 < self.marker_m < self.square_m:
            raise CalibrationError(
                f"board: ChArUco needs 0 < marker_m < square_m, found {self.marker_m} and {self.square_m}"
            )

    @property
    def corner_grid(self) -> tuple[int, int]:
        """``(cols, rows)`` of inner corners (ChArUco: squares minus one)."""
        if self.kind == "charuco":
            return self.cols - 1, self.rows - 1
        return self.cols, self.rows

    def object_points(self) -> torch.Tensor:
        """``(N, 3)`` float64 corner positions in the board frame, row by row (z = 0).

        Checkerboard: the origin is the first inner corner. ChArUco: OpenCV's board frame (the
        origin at the board's outer corner, corner k at ``((k % (cols-1)) + 1, k // (cols-1) + 1)``
        squares)."""
        if self.kind == "charuco":
            pts = np.asarray(self._charuco().getChessboardCorners(), dtype=np.float64)
            return torch.from_numpy(pts.reshape(-1, 3))
        c, r = self.corner_grid
        j, i = torch.meshgrid(torch.arange(c), torch.arange(r), indexing="xy")
        p = torch.stack([j.reshape(-1), i.reshape(-1)], -1).to(torch.float64) * self.square_m
        return torch.cat([p, torch.zeros(len(p), 1, dtype=torch.float64)], -1)

    def _charuco(self):
        cv2 = _cv2()
        if not hasattr(cv2, "aruco"):
            raise CalibrationError(
                "board: ChArUco needs cv2.aruco (opencv-contrib or OpenCV >= 4.7)"
            )
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.cols, self.rows), self.square_m, self.marker_m, d)

    def render(self, px_per_square: int, margin_px: int = 0) -> np.ndarray:
        """An 8-bit image of the board (white margin); checkerboard corner (0, 0) lies at pixel
        ``(margin + px - 0.5, margin + px - 0.5)``, black square at the top-left."""
        cv2 = _cv2()
        if self.kind == "charuco":
            w, h = self.cols * px_per_square, self.rows * px_per_square
            img = self._charuco().generateImage((w, h))
        else:
            nr, nc = self.rows + 1, self.cols + 1
            yy, xx = np.mgrid[0 : nr * px_per_square, 0 : nc * px_per_square]
            img = np.where(((yy // px_per_square) + (xx // px_per_square)) % 2 == 0, 0, 255).astype(
                np.uint8
            )
        if margin_px:
            img = cv2.copyMakeBorder(
                img, margin_px, margin_px, margin_px, margin_px, cv2.BORDER_CONSTANT, value=255
            )
        return img


def detect_board(
    image: torch.Tensor | np.ndarray, board: Board
) -> tuple[torch.Tensor, torch.Tensor] | None:
    """Sub-pixel board corners in one image.

    Args:
        image: ``(H, W)`` or ``(H, W, 3)``, float in [0, 1] or uint8.
        board: the target.

    Returns:
        ``(uv (N, 2) float64 pixel coordinates, ids (N,) long)`` -- ``ids`` index
        :meth:`Board.object_points` -- or None when the board is not found.
    """
    cv2 = _cv2()
    gray = _gray_u8(image)
    if board.kind == "charuco":
        detector = cv2.aruco.CharucoDetector(board._charuco())
        corners, ids, _, _ = detector.detectBoard(gray)
        if ids is None or len(ids) < 6:  # fewer corners do not constrain a view's pose well
            return None
        return (
            torch.from_numpy(corners.reshape(-1, 2).astype(np.float64)),
            torch.from_numpy(ids.reshape(-1).astype(np.int64)),
        )
    size = board.corner_grid
    ok, corners = cv2.findChessboardCornersSB(
        gray, size, flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
    )
    if not ok:
        ok, corners = cv2.findChessboardCorners(
            gray, size, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        )
        if not ok:
            return None
        crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
        corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), crit)
    uv = corners.reshape(-1, 2).astype(np.float64)
    uv = _canonical_order(gray, uv, size)
    return torch.from_numpy(uv), torch.arange(len(uv))


def _canonical_order(gray: np.ndarray, uv: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """OpenCV may list a checkerboard's corners from either end. Order them so that the square
    diagonally outside corner 0 is black (the board origin convention of :meth:`Board.render`);
    for boards whose two ends look alike this changes nothing."""
    c, r = size
    g = uv.reshape(r, c, 2)
    outward = -0.5 * ((g[0, 1] - g[0, 0]) + (g[1, 0] - g[0, 0]))
    far = -0.5 * ((g[-1, -2] - g[-1, -1]) + (g[-2, -1] - g[-1, -1]))

    def sample(p):
        x, y = int(round(p[0])), int(round(p[1]))
        if 0 <= y < gray.shape[0] and 0 <= x < gray.shape[1]:
            return float(gray[y, x])
        return 128.0

    first, last = sample(g[0, 0] + outward), sample(g[-1, -1] + far)
    if first > last:  # corner 0 sits at the white end: list from the other end
        return np.ascontiguousarray(g[::-1, ::-1].reshape(-1, 2))
    return uv


def judge_rms(rms: float) -> str:
    """``"good"`` (< 0.5 px), ``"acceptable"`` (< 1 px) or ``"poor"`` for an RMS error."""
    return "good" if rms < RMS_GOOD else "acceptable" if rms < RMS_ACCEPTABLE else "poor"


# --------------------------------------------------------------------------- camera
@dataclass
class CameraCalibration:
    """Result of :func:`calibrate_camera`.

    Attributes:
        K: ``(3, 3)``; distortion: ``(D,)`` OpenCV order k1 k2 p1 p2 k3; T_cam_board:
        ``(V, 4, 4)`` board pose per used view; per_view_rms: ``(V,)`` pixels.
    """

    K: torch.Tensor
    distortion: torch.Tensor
    rms: float
    per_view_rms: torch.Tensor
    T_cam_board: torch.Tensor
    width: int
    height: int
    used: list[int]  # which input images had the board
    verdict: str

    def to_calib(self, name: str = "cam0", T_world_cam: torch.Tensor | None = None):
        from torchrecon.capture.format import CameraCalib

        return CameraCalib(
            name,
            self.K.clone(),
            torch.eye(4, dtype=torch.float64) if T_world_cam is None else T_world_cam.double(),
            self.width,
            self.height,
            [float(x) for x in self.distortion],
        )

    def summary(self) -> str:
        worst = int(torch.argmax(self.per_view_rms)) if len(self.per_view_rms) else -1
        return (
            f"RMS reprojection error {self.rms:.3f} px ({self.verdict}) over {len(self.used)} views; "
            f"fx={float(self.K[0, 0]):.1f} fy={float(self.K[1, 1]):.1f} cx={float(self.K[0, 2]):.1f} "
            f"cy={float(self.K[1, 2]):.1f}; worst view {self.used[worst] if worst >= 0 else '-'} "
            f"({float(self.per_view_rms[worst]) if worst >= 0 else 0:.3f} px)"
        )


def calibrate_camera(
    images: Sequence[torch.Tensor | np.ndarray],
    board: Board,
    *,
    min_views: int = 3,
    max_rms: float = RMS_ACCEPTABLE,
    distortion: str = "k1k2p1p2k3",
) -> CameraCalibration:
    """Intrinsics and distortion from photos of ``board`` (Zhang's method, ``cv2.calibrateCamera``).

    Args:
        images: each ``(H, W)`` or ``(H, W, 3)`` (float [0, 1] or uint8), one size.
        board: the target.
        min_views: fewest images with the board found.
        max_rms: RMS reprojection error (pixels) above which the result is refused.
        distortion: ``"k1k2p1p2k3"`` (5 coefficients), ``"k1k2p1p2"`` (k3 fixed at 0) or
            ``"none"``.

    Raises:
        CalibrationError: too few views with the board, mixed sizes, or RMS above ``max_rms``
            (the message names the worst views).
    """
    cv2 = _cv2()
    if not images:
        raise CalibrationError("calibrate camera: expected photos of the board, found none")
    sizes = {tuple(np.asarray(im.shape[:2])) for im in images}
    if len(sizes) != 1:
        raise CalibrationError(f"calibrate camera: expected one image size, found {sorted(sizes)}")
    h, w = (int(x) for x in next(iter(sizes)))
    obj_all = board.object_points().numpy().astype(np.float32)
    obj, img, used = [], [], []
    for i, im in enumerate(images):
        det = detect_board(im, board)
        if det is None:
            continue
        uv, ids = det
        obj.append(obj_all[ids.numpy()])
        img.append(uv.numpy().astype(np.float32).reshape(-1, 1, 2))
        used.append(i)
    if len(used) < min_views:
        raise CalibrationError(
            f"calibrate camera: the board ({board.cols}x{board.rows} inner corners) was found in "
            f"{len(used)} of {len(images)} photos, expected at least {min_views}; check --cols/--rows "
            "(INNER corners), focus and lighting"
        )
    flags = 0
    if distortion == "k1k2p1p2":
        flags |= cv2.CALIB_FIX_K3
    elif distortion == "none":
        flags |= (
            cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST
        )
    elif distortion != "k1k2p1p2k3":
        raise CalibrationError(f"calibrate camera: unknown distortion model {distortion!r}")
    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(obj, img, (w, h), None, None, flags=flags)
    per_view, poses = [], []
    for o, p, r, t in zip(obj, img, rvecs, tvecs):
        proj, _ = cv2.projectPoints(o, r, t, K, dist)
        per_view.append(float(np.sqrt(np.mean(np.sum((proj - p) ** 2, axis=-1)))))
        poses.append(_se3(cv2.Rodrigues(r)[0], t))
    result = CameraCalibration(
        K=torch.from_numpy(K.astype(np.float64)),
        distortion=torch.from_numpy(dist.reshape(-1).astype(np.float64)),
        rms=float(rms),
        per_view_rms=torch.tensor(per_view, dtype=torch.float64),
        T_cam_board=torch.stack(poses),
        width=w,
        height=h,
        used=used,
        verdict=judge_rms(float(rms)),
    )
    if result.rms > max_rms:
        order = torch.argsort(result.per_view_rms, descending=True)[:3].tolist()
        worst = ", ".join(f"photo {used[k]} ({per_view[k]:.2f} px)" for k in order)
        raise CalibrationError(
            f"calibrate camera: RMS reprojection error {result.rms:.2f} px exceeds {max_rms:g} px; "
            f"worst: {worst}; retake blurred or badly detected photos"
        )
    return result


# --------------------------------------------------------------------------- monitor pose
def monitor_checker_corners(n_rows: int, n_cols: int, square_px: int) -> torch.Tensor:
    """Continuous (row, col) ``(R, C, 2)`` of the inner corners of the ``checker:square_px``
    monitor image: corner (i, j) sits between pixels, at ``((i+1) s - 0.5, (j+1) s - 0.5)``."""
    nr, nc = n_rows // square_px - 1, n_cols // square_px - 1
    if n_rows % square_px:
        nr = n_rows // square_px
    if n_cols % square_px:
        nc = n_cols // square_px
    if nr < 2 or nc < 2:
        raise CalibrationError(
            f"monitor pattern: checker:{square_px} on {n_cols}x{n_rows} has too few corners"
        )
    i = torch.arange(1, nr + 1, dtype=torch.float64) * square_px - 0.5
    j = torch.arange(1, nc + 1, dtype=torch.float64) * square_px - 0.5
    return torch.stack(torch.meshgrid(i, j, indexing="ij"), -1)


def monitor_rc_to_metric(
    rc: torch.Tensor, n_rows: int, n_cols: int, width_m: float, height_m: float
) -> torch.Tensor:
    """Monitor (row, col) ``(*, 2)`` -> ``(*, 3)`` points in the monitor frame (metres, z = 0)."""
    x = (rc[..., 1] - (n_cols - 1) / 2.0) * (width_m / n_cols)
    y = (rc[..., 0] - (n_rows - 1) / 2.0) * (height_m / n_rows)
    return torch.stack([x, y, torch.zeros_like(x)], -1)


@dataclass
class PoseEstimate:
    """A pose ``T`` ``(4, 4)`` with its RMS reprojection error (pixels) and point count."""

    T: torch.Tensor
    rms: float
    n_points: int
    verdict: str


def monitor_pose(
    image: torch.Tensor | np.ndarray,
    K: torch.Tensor,
    distortion: Sequence[float] | torch.Tensor,
    n_rows: int,
    n_cols: int,
    width_m: float,
    height_m: float,
    square_px: int,
    max_rms: float = 2.0,
) -> PoseEstimate:
    """``T_cam_monitor`` from one photo of the ``checker:square_px`` image shown on the monitor.

    The detected grid's orientation is resolved by requiring the monitor's columns to run
    left-to-right in the photo (a camera facing an upright monitor); OpenCV's 180-degree
    ambiguity is resolved that way.

    Args:
        image: ``(H, W[, 3])`` the photo; K: ``(3, 3)``; distortion: OpenCV coefficients.
        n_rows, n_cols, width_m, height_m: the monitor's pixels and active area.
        square_px: the checker square in monitor pixels.

    Returns:
        :class:`PoseEstimate` with ``T`` = ``T_cam_monitor``.
    """
    cv2 = _cv2()
    check_shape(K, "3 3", "K")
    rc = monitor_checker_corners(n_rows, n_cols, square_px)  # (R, C, 2)
    R_, C_ = rc.shape[:2]
    gray = _gray_u8(image)
    ok, corners = cv2.findChessboardCornersSB(
        gray, (C_, R_), flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
    )
    if not ok:
        raise CalibrationError(
            f"calibrate monitor: the {C_}x{R_}-corner checkerboard (checker:{square_px}) was not found "
            "in the photo; is the whole screen in view, in focus and not saturated?"
        )
    uv = corners.reshape(R_, C_, 2).astype(np.float64)
    if (uv[:, -1, 0] - uv[:, 0, 0]).mean() < 0:  # columns must run left to right
        uv = uv[::-1, ::-1]
    obj = monitor_rc_to_metric(rc, n_rows, n_cols, width_m, height_m).reshape(-1, 3).numpy()
    img = np.ascontiguousarray(uv.reshape(-1, 1, 2))
    Kn = K.detach().cpu().double().numpy()
    dist = np.asarray(torch.as_tensor(distortion, dtype=torch.float64).cpu().numpy()).reshape(-1)
    ok, rvec, tvec = cv2.solvePnP(obj, img, Kn, dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise CalibrationError("calibrate monitor: solvePnP failed on the detected corners")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, Kn, dist, rvec, tvec)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, Kn, dist)
    rms = float(np.sqrt(np.mean(np.sum((proj - img) ** 2, axis=-1))))
    if rms > max_rms:
        raise CalibrationError(
            f"calibrate monitor: RMS reprojection error {rms:.2f} px exceeds {max_rms:g} px"
        )
    return PoseEstimate(_se3(cv2.Rodrigues(rvec)[0], tvec), rms, len(obj), judge_rms(rms))


def board_pose(
    image: torch.Tensor | np.ndarray,
    board: Board,
    K: torch.Tensor,
    distortion: Sequence[float] | torch.Tensor,
) -> PoseEstimate | None:
    """``T_cam_board`` from one photo of ``board`` with a calibrated camera (``cv2.solvePnP``);
    None when the board is not found. ``image`` ``(H, W[, 3])``, ``K`` ``(3, 3)``."""
    cv2 = _cv2()
    check_shape(K, "3 3", "K")
    det = detect_board(image, board)
    if det is None:
        return None
    uv, ids = det
    obj = board.object_points()[ids].numpy()
    img = np.ascontiguousarray(uv.numpy().reshape(-1, 1, 2))
    Kn = K.detach().cpu().double().numpy()
    dist = np.asarray(torch.as_tensor(distortion, dtype=torch.float64).cpu().numpy()).reshape(-1)
    ok, rvec, tvec = cv2.solvePnP(obj, img, Kn, dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        return None
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, Kn, dist, rvec, tvec)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, Kn, dist)
    rms = float(np.sqrt(np.mean(np.sum((proj - img) ** 2, axis=-1))))
    return PoseEstimate(_se3(cv2.Rodrigues(rvec)[0], tvec), rms, len(obj), judge_rms(rms))


def screen_mask(photos: torch.Tensor, fraction: float = 0.5) -> torch.Tensor:
    """``(H, W)`` bool: pixels of ``photos (N, H, W[, C])`` that change by more than ``fraction``
    of the largest change between the darkest and brightest photo (where the screen is seen)."""
    p = photos.double()
    if p.dim() == 4:
        p = p.mean(-1)
    check_shape(p, "N H W", "photos")
    mean = p.reshape(p.shape[0], -1).mean(-1)
    diff = p[int(torch.argmax(mean))] - p[int(torch.argmin(mean))]
    top = float(diff.max())
    if top <= 0:
        raise CalibrationError(
            "calibrate gamma: the photos do not change with the grey level (monitor off?)"
        )
    return diff > fraction * top


# --------------------------------------------------------------------------- gamma
@dataclass
class GammaFit:
    """``measured = black + brightness * value ** gamma`` (linear camera units)."""

    gamma: float
    brightness: float
    black: float
    rms: float


def fit_gamma(values: torch.Tensor, measured: torch.Tensor) -> GammaFit:
    """Fit the monitor response to a grey ramp.

    Args:
        values: ``(N,)`` display values shown, in [0, 1] (N >= 4, including some above 0.5).
        measured: ``(N,)`` mean linear camera value of the screen region per photo (or
            ``(N, H, W[, C])`` photos, averaged over everything).

    Returns:
        :class:`GammaFit` (least squares, ``scipy.optimize.least_squares``).
    """
    from scipy.optimize import least_squares

    v = torch.as_tensor(values, dtype=torch.float64).reshape(-1)
    m = torch.as_tensor(measured, dtype=torch.float64)
    if m.dim() > 1:
        m = m.reshape(m.shape[0], -1).mean(-1)
    if v.numel() != m.numel() or v.numel() < 4:
        raise CalibrationError(
            f"calibrate gamma: expected >= 4 grey levels with one measurement each, found {v.numel()} and {m.numel()}"
        )
    if not (bool(torch.isfinite(m).all()) and float(v.min()) >= 0 and float(v.max()) <= 1):
        raise CalibrationError("calibrate gamma: values must be in [0, 1] and measurements finite")
    if float(m.max()) >= 0.98:
        raise CalibrationError(
            f"calibrate gamma: the brightest grey is saturated ({float(m.max()):.3f}); shorten the exposure"
        )
    vn, mn = v.numpy(), m.numpy()
    span = float(mn.max() - mn.min())
    if span < 1e-3:
        raise CalibrationError(
            "calibrate gamma: the photos do not change with the grey level (monitor off?)"
        )

    def resid(p):
        g, b, k = p
        return k + b * np.power(np.clip(vn, 0, 1), g) - mn

    sol = least_squares(
        resid, x0=[2.2, span, float(mn.min())], bounds=([0.3, 0.0, -1.0], [5.0, 10.0, 1.0])
    )
    g, b, k = (float(x) for x in sol.x)
    return GammaFit(g, b, k, float(np.sqrt(np.mean(sol.fun**2))))


# --------------------------------------------------------------------------- turntable
@dataclass
class AxisFit:
    """A rotation axis in the frame of the poses given (usually the camera).

    Attributes: axis_point ``(3,)`` (the axis point nearest the mean corner), axis_dir ``(3,)``
    unit (right-handed: the object turns by +angle about it), angles ``(V,)`` radians relative
    to view 0, rms_m: circle-fit residual (metres).
    """

    axis_point: torch.Tensor
    axis_dir: torch.Tensor
    angles: torch.Tensor
    rms_m: float

    def to_world(self, T_world_cam: torch.Tensor) -> dict:
        R, t = T_world_cam[:3, :3].double(), T_world_cam[:3, 3].double()
        return {
            "axis_point": (R @ self.axis_point + t).tolist(),
            "axis_dir": (R @ self.axis_dir).tolist(),
        }


def turntable_axis(T_cam_board: torch.Tensor, board_points: torch.Tensor) -> AxisFit:
    """The turntable axis from board poses at several turntable angles.

    Every board point moves on a circle about the axis: the circles' common normal is the
    axis direction (smallest principal direction of all centred trajectories), each circle's
    centre (algebraic fit in the plane) lies on the axis.

    Args:
        T_cam_board: ``(V, 4, 4)`` board poses, V >= 3, angles spread over >= 30 degrees.
        board_points: ``(N, 3)`` points in the board frame (e.g. :meth:`Board.object_points`).
    """
    check_shape(T_cam_board, "V 4 4", "T_cam_board")
    check_shape(board_points, "N 3", "board_points")
    T = T_cam_board.double()
    V = T.shape[0]
    if V < 3:
        raise CalibrationError(f"calibrate turntable: expected >= 3 board poses, found {V}")
    P = board_points.double().to(T.device)
    X = torch.einsum("vij,nj->vni", T[:, :3, :3], P) + T[:, None, :3, 3]  # (V, N, 3)
    centred = X - X.mean(0, keepdim=True)
    _, S, Vh = torch.linalg.svd(centred.reshape(-1, 3), full_matrices=False)
    n = Vh[-1]
    if float(S[1]) < 1e-9 or float(S[-1] / S[1]) > 0.2:
        raise CalibrationError(
            "calibrate turntable: the board poses do not lie on circles about one axis "
            f"(plane-fit ratio {float(S[-1] / max(S[1], 1e-12)):.2f}); turn the table by >= 30 degrees in total"
        )
    # orient n with the rotation sense (relative rotation axes of view v vs view 0)
    Rrel = T[1:, :3, :3] @ T[0, :3, :3].transpose(-1, -2)
    w = torch.stack(
        [
            Rrel[:, 2, 1] - Rrel[:, 1, 2],
            Rrel[:, 0, 2] - Rrel[:, 2, 0],
            Rrel[:, 1, 0] - Rrel[:, 0, 1],
        ],
        -1,
    )
    if float((w @ n).sum()) < 0:
        n = -n
    # in-plane basis and Kasa circle fit per point, batched over the N points
    a = (
        torch.linalg.cross(n, torch.tensor([1.0, 0.0, 0.0], dtype=n.dtype, device=n.device))
        if abs(float(n[0])) < 0.9
        else torch.linalg.cross(n, torch.tensor([0.0, 1.0, 0.0], dtype=n.dtype, device=n.device))
    )
    a = a / a.norm()
    b = torch.linalg.cross(n, a)
    u, v_ = X @ a, X @ b  # (V, N)
    A = torch.stack([u, v_, torch.ones_like(u)], -1).permute(1, 0, 2)  # (N, V, 3)
    rhs = (u**2 + v_**2).T[..., None]  # (N, V, 1)
    sol = torch.linalg.lstsq(A, rhs).solution[..., 0]  # (N, 3)
    cu, cv = sol[:, 0] / 2, sol[:, 1] / 2
    radius = torch.sqrt((sol[:, 2] + cu**2 + cv**2).clamp_min(0))
    resid = torch.sqrt((u.T - cu[:, None]) ** 2 + (v_.T - cv[:, None]) ** 2) - radius[:, None]
    h = (X @ n).mean(0)  # (N,) height along the axis per point
    centres = cu[:, None] * a + cv[:, None] * b + h[:, None] * n  # (N, 3) on the axis
    c0 = centres.mean(0)
    xm = X.reshape(-1, 3).mean(0)
    axis_point = c0 + ((xm - c0) @ n) * n
    # angles of view v relative to view 0: signed rotation about n
    ang = torch.atan2((w @ n), Rrel.diagonal(dim1=-2, dim2=-1).sum(-1) - 1)
    angles = torch.cat([torch.zeros(1, dtype=ang.dtype, device=ang.device), ang])
    return AxisFit(axis_point, n, angles, float(resid.pow(2).mean().sqrt()))


# --------------------------------------------------------------------------- ToF relative pose
def rigid_from_points(p_view1: torch.Tensor, p_view2: torch.Tensor) -> tuple[torch.Tensor, float]:
    """``T_view1_view2 (4, 4)`` with ``p_view1 ~ T @ p_view2`` (Kabsch, no scale) and the RMS
    residual (metres). Points ``(N, 3)``, N >= 3, not collinear; non-finite rows are ignored."""
    check_shape(p_view1, "N 3", "p_view1")
    check_shape(p_view2, "N 3", "p_view2", dims={"N": p_view1.shape[0]})
    ok = torch.isfinite(p_view1).all(-1) & torch.isfinite(p_view2).all(-1)
    A, B = p_view1[ok].double(), p_view2[ok].double()
    if len(A) < 3:
        raise CalibrationError(f"ToF pose: expected >= 3 valid point pairs, found {len(A)}")
    ca, cb = A.mean(0), B.mean(0)
    H = (B - cb).T @ (A - ca)
    U, S, Vt = torch.linalg.svd(H)
    if float(S[1]) < 1e-12 * max(float(S[0]), 1e-30):
        raise CalibrationError("ToF pose: the points are collinear; the pose is not determined")
    d = torch.sign(torch.linalg.det(Vt.T @ U.T))
    D = torch.diag(torch.tensor([1.0, 1.0, float(d)], dtype=A.dtype, device=A.device))
    R = Vt.T @ D @ U.T
    t = ca - R @ cb
    T = torch.eye(4, dtype=A.dtype, device=A.device)
    T[:3, :3], T[:3, 3] = R, t
    rms = float(((B @ R.T + t - A) ** 2).sum(-1).mean().sqrt())
    return T, rms


def _sample_points(points: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """Bilinear sample of a point map ``(H, W, 3)`` at ``uv (N, 2)`` (NaN stays NaN)."""
    H, W, _ = points.shape
    u, v = uv[:, 0].clamp(0, W - 1.000001), uv[:, 1].clamp(0, H - 1.000001)
    u0, v0 = u.floor().long(), v.floor().long()
    fu, fv = (u - u0).to(points.dtype)[:, None], (v - v0).to(points.dtype)[:, None]
    p = points
    return (
        p[v0, u0] * (1 - fu) * (1 - fv)
        + p[v0, u0 + 1] * fu * (1 - fv)
        + p[v0 + 1, u0] * (1 - fu) * fv
        + p[v0 + 1, u0 + 1] * fu * fv
    )


def tof_pose_from_marker(frame1: Any, frame2: Any, board: Board) -> tuple[torch.Tensor, float]:
    """``T_view1_view2`` from a board seen in the amplitude images of two ToF frames: detect the
    corners in both, read their 3D points from each frame's point map, Kabsch.

    Args:
        frame1, frame2: :class:`~torchrecon.tof.frame.ToFFrame` (amplitude ``(H, W)``, points
            ``(H, W, 3)``).
        board: the target (seen whole in both views).
    """
    dets = []
    for k, f in enumerate((frame1, frame2)):
        amp = f.amplitude.double()
        amp = amp / max(float(torch.quantile(amp[torch.isfinite(amp)], 0.99)), 1e-12)
        det = detect_board(amp.clamp(0, 1), board)
        if det is None:
            raise CalibrationError(
                f"ToF pose: the board was not found in the amplitude image of view {k + 1}"
            )
        dets.append(det)
    (uv1, id1), (uv2, id2) = dets
    common = sorted(set(id1.tolist()) & set(id2.tolist()))
    m1 = {int(i): n for n, i in enumerate(id1.tolist())}
    m2 = {int(i): n for n, i in enumerate(id2.tolist())}
    i1 = torch.tensor([m1[c] for c in common], dtype=torch.long)
    i2 = torch.tensor([m2[c] for c in common], dtype=torch.long)
    p1 = _sample_points(frame1.points.double(), uv1[i1])
    p2 = _sample_points(frame2.points.double(), uv2[i2])
    return rigid_from_points(p1, p2)


# --------------------------------------------------------------------------- rig file
@dataclass
class RigFile:
    """The calibrated rig on disk (see the module doc). Every field is optional."""

    cameras: list = field(default_factory=list)  # CameraCalib
    monitor: Any | None = None  # MonitorCalib
    turntable: dict | None = None
    tof: dict | None = None  # {"T_view1_view2": 4x4}
    reports: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return {
            "format": RIG_FORMAT,
            "version": RIG_VERSION,
            "cameras": [c.to_json() for c in self.cameras],
            "monitor": None if self.monitor is None else self.monitor.to_json(),
            "turntable": self.turntable,
            "tof": self.tof,
            "reports": self.reports,
        }

    @classmethod
    def from_json(cls, d: Any, where: str) -> RigFile:
        from torchrecon.capture.format import CameraCalib, MonitorCalib

        if not isinstance(d, dict) or d.get("format") != RIG_FORMAT:
            found = d.get("format") if isinstance(d, dict) else type(d).__name__
            raise FormatError(f"{where}: expected format '{RIG_FORMAT}', found {found!r}")
        if d.get("version") != RIG_VERSION:
            raise FormatError(
                f"{where}: expected version {RIG_VERSION}, found {d.get('version')!r}"
            )
        unknown = sorted(
            set(d) - {"format", "version", "cameras", "monitor", "turntable", "tof", "reports"}
        )
        if unknown:
            raise FormatError(f"{where}: unknown field(s) {unknown}")
        cams = d.get("cameras") or []
        if not isinstance(cams, list):
            raise FormatError(f"{where}.cameras: expected a list, found {type(cams).__name__}")
        tt = d.get("turntable")
        if tt is not None:
            for key in ("axis_point", "axis_dir"):
                val = tt.get(key) if isinstance(tt, dict) else None
                if not (
                    isinstance(val, list)
                    and len(val) == 3
                    and all(isinstance(x, (int, float)) for x in val)
                ):
                    raise FormatError(f"{where}.turntable.{key}: expected 3 numbers, found {val!r}")
        mon = d.get("monitor")
        return cls(
            cameras=[CameraCalib.from_json(c, f"{where}.cameras[{i}]") for i, c in enumerate(cams)],
            monitor=None if mon is None else MonitorCalib.from_json(mon, f"{where}.monitor"),
            turntable=tt,
            tof=d.get("tof"),
            reports=d.get("reports") or {},
        )

    @classmethod
    def load(cls, path: str | os.PathLike) -> RigFile:
        from torchrecon.fileio import read_json

        return cls.from_json(read_json(path, "rig file"), str(path))

    @classmethod
    def load_or_new(cls, path: str | os.PathLike) -> RigFile:
        return cls.load(path) if Path(path).is_file() else cls()

    def save(self, path: str | os.PathLike) -> Path:
        from torchrecon.fileio import atomic_write_json

        atomic_write_json(path, self.to_json())
        return Path(path)


def apply_to_capture(capture_dir: str | os.PathLike, rig: RigFile) -> Path:
    """Write the rig's cameras/monitor/turntable into an existing ``capture.json`` (atomically).

    Camera image sizes must agree with the capture's; the monitor must keep as many positions
    as the frames use.
    """
    from torchrecon.capture.format import CaptureManifest

    m = CaptureManifest.load(capture_dir)
    if rig.cameras:
        if len(rig.cameras) != len(m.cameras):
            raise CalibrationError(
                f"{capture_dir}: the capture has {len(m.cameras)} camera(s), the rig {len(rig.cameras)}"
            )
        for old, new in zip(m.cameras, rig.cameras):
            if (old.width, old.height) != (new.width, new.height):
                raise CalibrationError(
                    f"{capture_dir}: camera {old.name} is {old.width}x{old.height}, "
                    f"the calibration is for {new.width}x{new.height}"
                )
        m.cameras = list(rig.cameras)
    if rig.monitor is not None:
        m.monitor = rig.monitor
    if rig.turntable is not None:
        m.turntable = dict(rig.turntable)
    return m.save(capture_dir)


def rotation_angle_deg(R: torch.Tensor) -> float:
    """Rotation angle of a ``(3, 3)`` matrix in degrees (for reports)."""
    c = (float(torch.diagonal(R).sum()) - 1.0) / 2.0
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


__all__ = [
    "RIG_FORMAT",
    "RIG_VERSION",
    "Board",
    "detect_board",
    "judge_rms",
    "CameraCalibration",
    "calibrate_camera",
    "monitor_checker_corners",
    "monitor_rc_to_metric",
    "PoseEstimate",
    "monitor_pose",
    "board_pose",
    "screen_mask",
    "GammaFit",
    "fit_gamma",
    "AxisFit",
    "turntable_axis",
    "rigid_from_points",
    "tof_pose_from_marker",
    "RigFile",
    "apply_to_capture",
    "rotation_angle_deg",
]
