"""Planar calibration targets (checkerboard, ChArUco) and their detection in photos."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from torchrecon.calib.opencv_bridge import gray_u8, opencv
from torchrecon.errors import CalibrationError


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
        cv2 = opencv()
        if not hasattr(cv2, "aruco"):
            raise CalibrationError(
                "board: ChArUco needs cv2.aruco (opencv-contrib or OpenCV >= 4.7)"
            )
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.cols, self.rows), self.square_m, self.marker_m, d)

    def render(self, px_per_square: int, margin_px: int = 0) -> np.ndarray:
        """An 8-bit image of the board (white margin); checkerboard corner (0, 0) lies at pixel
        ``(margin + px - 0.5, margin + px - 0.5)``, black square at the top-left."""
        cv2 = opencv()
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
    cv2 = opencv()
    gray = gray_u8(image)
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
