"""The relative pose ``T_view1_view2`` of two ToF views from matched 3D points (Kabsch)."""

from __future__ import annotations

import math
from typing import Any

import torch

from torchrecon.calib.board import Board, detect_board
from torchrecon.errors import CalibrationError
from torchrecon.shape_check import check_shape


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
        frame1, frame2: :class:`~torchrecon.tof_frame.ToFFrame` (amplitude ``(H, W)``, points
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


def rotation_angle_deg(R: torch.Tensor) -> float:
    """Rotation angle of a ``(3, 3)`` matrix in degrees (for reports)."""
    c = (float(torch.diagonal(R).sum()) - 1.0) / 2.0
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))
