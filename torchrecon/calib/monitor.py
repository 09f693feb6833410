"""The monitor's pose from a checkerboard shown on it (``cv2.solvePnP``), a board's pose, the screen mask."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from torchrecon.calib.board import Board, detect_board
from torchrecon.calib.camera import judge_rms
from torchrecon.calib.opencv_bridge import gray_u8, opencv, se3_from_opencv
from torchrecon.errors import CalibrationError
from torchrecon.shape_check import check_shape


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
    cv2 = opencv()
    check_shape(K, "3 3", "K")
    rc = monitor_checker_corners(n_rows, n_cols, square_px)  # (R, C, 2)
    R_, C_ = rc.shape[:2]
    gray = gray_u8(image)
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
    est = _pnp_pose(obj, np.ascontiguousarray(uv.reshape(-1, 1, 2)), K, distortion)
    if est is None:
        raise CalibrationError("calibrate monitor: solvePnP failed on the detected corners")
    if est.rms > max_rms:
        raise CalibrationError(
            f"calibrate monitor: RMS reprojection error {est.rms:.2f} px exceeds {max_rms:g} px"
        )
    return est


def board_pose(
    image: torch.Tensor | np.ndarray,
    board: Board,
    K: torch.Tensor,
    distortion: Sequence[float] | torch.Tensor,
) -> PoseEstimate | None:
    """``T_cam_board`` from one photo of ``board`` with a calibrated camera (``cv2.solvePnP``);
    None when the board is not found. ``image`` ``(H, W[, 3])``, ``K`` ``(3, 3)``."""
    check_shape(K, "3 3", "K")
    det = detect_board(image, board)
    if det is None:
        return None
    uv, ids = det
    obj = board.object_points()[ids].numpy()
    return _pnp_pose(obj, np.ascontiguousarray(uv.numpy().reshape(-1, 1, 2)), K, distortion)


def _pnp_pose(
    obj: np.ndarray, img: np.ndarray, K: torch.Tensor, distortion: Sequence[float] | torch.Tensor
) -> PoseEstimate | None:
    """The pose of a plane's points ``obj (N, 3)`` seen at pixels ``img (N, 1, 2)`` by a camera
    ``K (3, 3)`` with OpenCV ``distortion``: ``cv2.solvePnP`` (IPPE, a planar target) refined by
    Levenberg-Marquardt, with its RMS reprojection error; None when solvePnP fails."""
    cv2 = opencv()
    Kn = K.detach().cpu().double().numpy()
    dist = np.asarray(torch.as_tensor(distortion, dtype=torch.float64).cpu().numpy()).reshape(-1)
    ok, rvec, tvec = cv2.solvePnP(obj, img, Kn, dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        return None
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, Kn, dist, rvec, tvec)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, Kn, dist)
    rms = float(np.sqrt(np.mean(np.sum((proj - img) ** 2, axis=-1))))
    return PoseEstimate(
        se3_from_opencv(cv2.Rodrigues(rvec)[0], tvec), rms, len(obj), judge_rms(rms)
    )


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
