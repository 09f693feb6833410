"""The turntable axis from board poses at several angles: board corners move on circles about it."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from torchrecon.errors import CalibrationError
from torchrecon.geometry.turntable import TurntableAxis
from torchrecon.shape_check import check_shape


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

    def to_world(self, T_world_cam: torch.Tensor) -> TurntableAxis:
        """The axis in the world, given the camera pose ``T_world_cam (4, 4)`` (float64)."""
        R, t = T_world_cam[:3, :3].double(), T_world_cam[:3, 3].double()
        return TurntableAxis(R @ self.axis_point.double() + t, R @ self.axis_dir.double())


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
