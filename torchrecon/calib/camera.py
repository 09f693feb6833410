"""Camera intrinsics and distortion from board photos (Zhang's method through ``cv2.calibrateCamera``)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from torchrecon.calib.board import Board, detect_board
from torchrecon.calib.opencv_bridge import opencv, se3_from_opencv
from torchrecon.errors import CalibrationError

RMS_GOOD = 0.5  # pixels: a well-taken calibration
RMS_ACCEPTABLE = 1.0  # pixels: usable, but retake the worst views


def judge_rms(rms: float) -> str:
    """``"good"`` (< 0.5 px), ``"acceptable"`` (< 1 px) or ``"poor"`` for an RMS error."""
    return "good" if rms < RMS_GOOD else "acceptable" if rms < RMS_ACCEPTABLE else "poor"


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
    cv2 = opencv()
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
        poses.append(se3_from_opencv(cv2.Rodrigues(r)[0], t))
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
