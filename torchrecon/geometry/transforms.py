"""Rigid transforms (SE(3)) as batched 4x4 matrices.

Convention: ``T_a_b`` maps coordinates in frame ``b`` to frame ``a``: ``p_a = T_a_b @ p_b``.
Poses of cameras are ``T_world_cam``. Every function broadcasts over leading dimensions and
takes device and dtype from its inputs.
"""

from __future__ import annotations

import torch
from kornia.geometry.conversions import axis_angle_to_rotation_matrix, rotation_matrix_to_axis_angle

from torchrecon.errors import ShapeError
from torchrecon.shape_check import check_shape


def se3_from_rt(R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Build ``(*, 4, 4)`` transforms from rotations ``(*, 3, 3)`` and translations ``(*, 3)``."""
    check_shape(R, "* 3 3", "R")
    check_shape(t, "* 3", "t")
    batch = torch.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    T = torch.zeros(*batch, 4, 4, dtype=R.dtype, device=R.device)
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def se3_inverse(T: torch.Tensor) -> torch.Tensor:
    """Invert rigid transforms ``(*, 4, 4)`` in closed form (``R^T``, ``-R^T t``)."""
    check_shape(T, "* 4 4", "T")
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Rt = R.transpose(-1, -2)
    return se3_from_rt(Rt, -(Rt @ t.unsqueeze(-1)).squeeze(-1))


def transform_points(T: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """Apply ``T (*, 4, 4)`` to points ``p (*, N, 3)``; returns ``(*, N, 3)``.

    The batch dims of ``T`` and ``p`` (all but the last two of ``p``) broadcast.
    """
    check_shape(T, "* 4 4", "T")
    check_shape(p, "* 3", "p")
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    return (p @ R.transpose(-1, -2)) + t.unsqueeze(-2)


def transform_directions(T: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
    """Rotate directions ``d (*, N, 3)`` by the rotation part of ``T (*, 4, 4)``."""
    check_shape(T, "* 4 4", "T")
    check_shape(d, "* 3", "d")
    return d @ T[..., :3, :3].transpose(-1, -2)


def axis_angle_to_matrix(axis_angle: torch.Tensor) -> torch.Tensor:
    """Rotation matrices ``(*, 3, 3)`` from axis-angle vectors ``(*, 3)`` (radians; kornia)."""
    check_shape(axis_angle, "* 3", "axis_angle")
    flat = axis_angle.reshape(-1, 3)
    return axis_angle_to_rotation_matrix(flat).reshape(*axis_angle.shape[:-1], 3, 3)


def matrix_to_axis_angle(R: torch.Tensor) -> torch.Tensor:
    """Axis-angle vectors ``(*, 3)`` from rotation matrices ``(*, 3, 3)`` (kornia)."""
    check_shape(R, "* 3 3", "R")
    flat = R.reshape(-1, 3, 3)
    return rotation_matrix_to_axis_angle(flat).reshape(*R.shape[:-2], 3)


def rotation_about_axis(
    axis_point: torch.Tensor, axis_dir: torch.Tensor, angle: float | torch.Tensor
) -> torch.Tensor:
    """The rigid transform ``(4, 4)`` rotating by ``angle`` (radians, right-handed about
    ``axis_dir``) about the line through ``axis_point (3,)`` with direction ``axis_dir (3,)``."""
    check_shape(axis_point, "3", "axis_point")
    check_shape(axis_dir, "3", "axis_dir")
    k = axis_dir / axis_dir.norm()
    R = axis_angle_to_matrix(k * torch.as_tensor(angle, dtype=k.dtype, device=k.device))
    return se3_from_rt(R, axis_point - R @ axis_point)


def look_at(
    eye: torch.Tensor, target: torch.Tensor, up: torch.Tensor | None = None
) -> torch.Tensor:
    """Camera poses ``T_world_cam (*, 4, 4)`` in the OpenCV convention looking from ``eye`` at ``target``.

    The camera's +z points at the target, +y points as close to ``-up`` as possible (image y is
    down), +x completes a right-handed frame. ``up`` defaults to world ``(0, 0, 1)``; it must not
    be parallel to the viewing direction.

    Args:
        eye: camera centres ``(*, 3)`` in world coordinates.
        target: looked-at points ``(*, 3)``.
        up: world up direction ``(*, 3)``.
    """
    check_shape(eye, "* 3", "eye")
    check_shape(target, "* 3", "target")
    if up is None:
        up = torch.tensor([0.0, 0.0, 1.0], dtype=eye.dtype, device=eye.device)
    view = target - eye
    if bool((view.norm(dim=-1) < 1e-12).any()):
        raise ShapeError("look_at: expected target different from eye, found them equal")
    z = torch.nn.functional.normalize(view, dim=-1)
    x = torch.linalg.cross(z, up.expand_as(z))
    if bool((x.norm(dim=-1) < 1e-9).any()):
        raise ShapeError("look_at: expected an up vector not parallel to the viewing direction")
    x = torch.nn.functional.normalize(x, dim=-1)
    y = torch.linalg.cross(z, x)
    R = torch.stack([x, y, z], dim=-1)  # columns are the camera axes in world coordinates
    return se3_from_rt(R, eye)


def is_rigid(T: torch.Tensor, atol: float = 1e-4) -> torch.Tensor:
    """Whether each ``(*, 4, 4)`` matrix is a proper rigid transform (orthonormal R, det +1)."""
    check_shape(T, "* 4 4", "T")
    R = T[..., :3, :3]
    eye = torch.eye(3, dtype=T.dtype, device=T.device)
    ortho = (R @ R.transpose(-1, -2) - eye).abs().amax(dim=(-1, -2)) <= atol
    det = (torch.linalg.det(R) - 1).abs() <= atol
    last = (
        (T[..., 3, :] - torch.tensor([0, 0, 0, 1.0], dtype=T.dtype, device=T.device)).abs().amax(-1)
    )
    return ortho & det & (last <= atol)


__all__ = [
    "se3_from_rt",
    "se3_inverse",
    "transform_points",
    "transform_directions",
    "axis_angle_to_matrix",
    "matrix_to_axis_angle",
    "look_at",
    "rotation_about_axis",
    "is_rigid",
]
