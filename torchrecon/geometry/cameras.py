"""Batched pinhole cameras in the OpenCV convention.

Convention (docs/conventions.md): camera x right, y down, z forward; the pixel ``(u, v)`` has its
centre at integer coordinates (pixel ``(0, 0)`` covers ``[-0.5, 0.5]^2``); ``K`` is 3x3; the pose
is ``T_world_cam`` (4x4, camera to world). Depth means the camera-frame z coordinate, not the
ray length. Units are metres.

A :class:`PinholeCamera` holds a batch of ``B`` cameras that share one image size, in the style of
PyTorch3D's camera classes: every method broadcasts over that batch. Per-camera inputs have a
leading batch dim of ``B`` or 1; a single camera (``B = 1``) also accepts any batch of inputs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch

from torchrecon.errors import ShapeError
from torchrecon.geometry.transforms import (
    look_at,
    se3_inverse,
    transform_directions,
    transform_points,
)
from torchrecon.shape_check import check_same_device_dtype, check_shape

if TYPE_CHECKING:
    import kornia

# OpenCV (x right, y down, z forward) <-> OpenGL/Blender (x right, y up, z backward).
_CV_FROM_GL = torch.diag(torch.tensor([1.0, -1.0, -1.0, 1.0]))


@dataclass
class PinholeCamera:
    """A batch of pinhole cameras.

    Attributes:
        K: intrinsics ``(B, 3, 3)``.
        T_world_cam: poses ``(B, 4, 4)``, camera-to-world.
        width: image width in pixels (shared by the batch).
        height: image height in pixels.
    """

    K: torch.Tensor
    T_world_cam: torch.Tensor
    width: int
    height: int

    def __post_init__(self) -> None:
        if self.K.dim() == 2:
            self.K = self.K.unsqueeze(0)
        if self.T_world_cam.dim() == 2:
            self.T_world_cam = self.T_world_cam.unsqueeze(0)
        dims = check_shape(self.K, "B 3 3", "PinholeCamera.K")
        check_shape(self.T_world_cam, "B 4 4", "PinholeCamera.T_world_cam", dims=dict(dims))
        check_same_device_dtype(
            self.K, self.T_world_cam, names=("PinholeCamera.K", "PinholeCamera.T_world_cam")
        )
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ShapeError(
                f"PinholeCamera: expected a positive image size, found {self.width}x{self.height}"
            )
        self.width = int(self.width)
        self.height = int(self.height)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_fov(
        cls,
        width: int,
        height: int,
        fov_x: float,
        T_world_cam: torch.Tensor,
    ) -> PinholeCamera:
        """Square-pixel cameras with horizontal field of view ``fov_x`` (radians), principal
        point at the image centre ``((W - 1) / 2, (H - 1) / 2)``."""
        if not 0.0 < float(fov_x) < math.pi:
            raise ShapeError(f"fov_x: expected a field of view in (0, pi) radians, found {fov_x}")
        T = T_world_cam if T_world_cam.dim() == 3 else T_world_cam.unsqueeze(0)
        check_shape(T, "B 4 4", "T_world_cam")
        f = 0.5 * width / math.tan(0.5 * fov_x)
        K = torch.tensor(
            [[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]],
            dtype=T.dtype,
            device=T.device,
        ).expand(T.shape[0], 3, 3)
        return cls(K.clone(), T, width, height)

    @classmethod
    def looking_at(
        cls,
        eye: torch.Tensor,
        target: torch.Tensor,
        width: int,
        height: int,
        fov_x: float,
        up: torch.Tensor | None = None,
    ) -> PinholeCamera:
        """Cameras at ``eye (B, 3)`` looking at ``target (B, 3)`` (see :func:`look_at`)."""
        return cls.from_fov(width, height, fov_x, look_at(eye, target, up))

    @classmethod
    def from_opengl(
        cls, K: torch.Tensor, T_world_cam_gl: torch.Tensor, width: int, height: int
    ) -> PinholeCamera:
        """Cameras from an OpenGL/Blender pose (x right, y up, looking down -z).

        ``K`` must already be in OpenCV pixel convention (the principal point measured from the
        top-left pixel centre).
        """
        flip = _CV_FROM_GL.to(T_world_cam_gl)
        return cls(K, T_world_cam_gl @ flip, width, height)

    def to_opengl_pose(self) -> torch.Tensor:
        """Poses ``(B, 4, 4)`` in the OpenGL convention (inverse of :meth:`from_opengl`)."""
        return self.T_world_cam @ _CV_FROM_GL.to(self.T_world_cam)

    @classmethod
    def from_params(
        cls,
        fx,
        fy,
        cx,
        cy,
        T_world_cam: torch.Tensor,
        width: int,
        height: int,
        skew=0.0,
        pixel_corner: bool = False,
    ) -> PinholeCamera:
        """Cameras from OpenCV-style intrinsics ``(fx, fy, cx, cy)`` (floats or ``(B,)`` tensors).

        With ``pixel_corner=True`` the principal point is given in the pixel-corner convention
        (pixel ``(0, 0)`` covers ``[0, 1]^2``, as in OpenGL/Blender/COLMAP-style image
        coordinates) and is shifted by ``-0.5`` into the OpenCV centre convention.
        """
        T = T_world_cam if T_world_cam.dim() == 3 else T_world_cam.unsqueeze(0)
        check_shape(T, "B 4 4", "T_world_cam")
        K = intrinsics_matrix(fx, fy, cx, cy, skew, dtype=T.dtype, device=T.device)
        if pixel_corner:
            K = intrinsics_from_pixel_corner(K)
        if K.dim() == 2:
            K = K.unsqueeze(0)
        K = K.expand(T.shape[0], 3, 3) if K.shape[0] == 1 else K
        return cls(K.clone(), T, width, height)

    def intrinsics_params(self) -> torch.Tensor:
        """``(B, 4)`` OpenCV-style ``(fx, fy, cx, cy)`` (see :func:`intrinsics_params`)."""
        return intrinsics_params(self.K)

    def to_kornia(self) -> kornia.geometry.camera.PinholeCamera:
        """The same cameras as a ``kornia.geometry.camera.PinholeCamera``.

        kornia uses the same pixel convention (``K`` applied to camera-frame points) and stores
        the world-to-camera extrinsics, so ``K`` is padded to 4x4 and the pose is inverted;
        ``project`` and ``unproject`` then agree with ours.
        """
        from kornia.geometry.camera import PinholeCamera as KorniaPinhole

        B = self.batch_size
        K4 = torch.eye(4, dtype=self.dtype, device=self.device).repeat(B, 1, 1)
        K4[:, :3, :3] = self.K
        h = torch.full((B,), float(self.height), dtype=self.dtype, device=self.device)
        w = torch.full((B,), float(self.width), dtype=self.dtype, device=self.device)
        return KorniaPinhole(K4, self.T_cam_world, h, w)

    @classmethod
    def from_kornia(cls, camera: kornia.geometry.camera.PinholeCamera) -> PinholeCamera:
        """Cameras from a ``kornia.geometry.camera.PinholeCamera`` (inverse of :meth:`to_kornia`).

        kornia allows a height/width per camera; here they must be equal across the batch.
        """
        K = camera.intrinsics[:, :3, :3]
        T_world_cam = se3_inverse(camera.extrinsics)
        hs, ws = camera.height.reshape(-1), camera.width.reshape(-1)
        if bool((hs != hs[0]).any()) or bool((ws != ws[0]).any()):
            raise ShapeError(
                "from_kornia: expected one image size for the whole batch, found heights "
                f"{hs.tolist()} and widths {ws.tolist()}"
            )
        return cls(K.clone(), T_world_cam, int(ws[0].item()), int(hs[0].item()))

    # ------------------------------------------------------------------ properties
    @property
    def batch_size(self) -> int:
        return int(self.K.shape[0])

    @property
    def device(self) -> torch.device:
        return self.K.device

    @property
    def dtype(self) -> torch.dtype:
        return self.K.dtype

    @property
    def T_cam_world(self) -> torch.Tensor:
        """World-to-camera transforms ``(B, 4, 4)``."""
        return se3_inverse(self.T_world_cam)

    @property
    def centers(self) -> torch.Tensor:
        """Camera centres in world coordinates ``(B, 3)``."""
        return self.T_world_cam[:, :3, 3]

    def projection_matrices(self) -> torch.Tensor:
        """``P = K [R | t]`` mapping homogeneous world points to pixels, ``(B, 3, 4)``."""
        return self.K @ self.T_cam_world[:, :3, :]

    def to(
        self, device: torch.device | str | None = None, dtype: torch.dtype | None = None
    ) -> PinholeCamera:
        return PinholeCamera(
            self.K.to(device=device, dtype=dtype),
            self.T_world_cam.to(device=device, dtype=dtype),
            self.width,
            self.height,
        )

    def __getitem__(self, idx) -> PinholeCamera:
        if isinstance(idx, int):
            idx = slice(idx, idx + 1 if idx != -1 else None)
        return PinholeCamera(self.K[idx], self.T_world_cam[idx], self.width, self.height)

    def __len__(self) -> int:
        return self.batch_size

    # ------------------------------------------------------------------ geometry
    def _check_batch(self, x: torch.Tensor, spec: str, name: str) -> torch.Tensor:
        check_shape(x, spec, name)
        if x.shape[0] not in (1, self.batch_size) and self.batch_size != 1:
            raise ShapeError(
                f"{name}: expected batch size 1 or {self.batch_size} (the cameras), found {x.shape[0]}"
            )
        return x

    def world_to_camera(self, p_world: torch.Tensor) -> torch.Tensor:
        """Camera-frame points ``(B, N, 3)`` from world points ``(B, N, 3)``."""
        self._check_batch(p_world, "B N 3", "p_world")
        return transform_points(self.T_cam_world, p_world)

    def project(
        self, p_world: torch.Tensor, eps: float = 1e-12
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Project world points ``(B, N, 3)``.

        Returns:
            ``uv (B, N, 2)`` pixel coordinates and ``depth (B, N)`` (camera z; points with
            ``depth <= 0`` are behind the camera and their ``uv`` is meaningless).
        """
        p_cam = self.world_to_camera(p_world)
        z = p_cam[..., 2]
        z_safe = torch.where(z.abs() < eps, torch.full_like(z, eps), z)
        xy = p_cam[..., :2] / z_safe.unsqueeze(-1)
        fx, fy = self.K[:, 0, 0, None], self.K[:, 1, 1, None]
        cx, cy, s = self.K[:, 0, 2, None], self.K[:, 1, 2, None], self.K[:, 0, 1, None]
        u = fx * xy[..., 0] + s * xy[..., 1] + cx
        v = fy * xy[..., 1] + cy
        return torch.stack([u, v], dim=-1), z

    def pixels_to_camera_directions(self, uv: torch.Tensor) -> torch.Tensor:
        """Camera-frame directions with z = 1 through pixels ``uv (B, N, 2)``, ``(B, N, 3)``."""
        self._check_batch(uv, "B N 2", "uv")
        fx, fy = self.K[:, 0, 0, None], self.K[:, 1, 1, None]
        cx, cy, s = self.K[:, 0, 2, None], self.K[:, 1, 2, None], self.K[:, 0, 1, None]
        y = (uv[..., 1] - cy) / fy
        x = (uv[..., 0] - cx - s * y) / fx
        return torch.stack([x, y, torch.ones_like(x)], dim=-1)

    def unproject(self, uv: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        """World points ``(B, N, 3)`` at camera depth ``depth (B, N)`` behind pixels ``uv (B, N, 2)``."""
        dims = check_shape(depth, "B N", "depth")
        check_shape(uv, "B N 2", "uv", dims=dims)
        p_cam = self.pixels_to_camera_directions(uv) * depth.unsqueeze(-1)
        return transform_points(self.T_world_cam, p_cam)

    def rays(self, uv: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """World rays through pixels ``uv (B, N, 2)``.

        Returns:
            ``origins (B, N, 3)`` (the camera centres) and unit ``directions (B, N, 3)`` pointing
            away from the camera, into the scene.
        """
        d_cam = self.pixels_to_camera_directions(uv)
        d_world = torch.nn.functional.normalize(
            transform_directions(self.T_world_cam, d_cam), dim=-1
        )
        origins = self.centers.unsqueeze(1).expand_as(d_world)
        return origins, d_world

    def pixel_grid(self) -> torch.Tensor:
        """Integer pixel centres ``(H, W, 2)`` as ``(u, v)`` in the cameras' dtype/device."""
        v, u = torch.meshgrid(
            torch.arange(self.height, dtype=self.dtype, device=self.device),
            torch.arange(self.width, dtype=self.dtype, device=self.device),
            indexing="ij",
        )
        return torch.stack([u, v], dim=-1)

    def pixel_rays(self, offsets: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Rays through every pixel, optionally at sub-pixel offsets (supersampling).

        Args:
            offsets: ``(S, 2)`` offsets in pixels added to each pixel centre (e.g. a stratified
                pattern in ``[-0.5, 0.5)^2``); ``None`` means the centres only (``S = 1``).

        Returns:
            ``origins`` and unit ``directions`` of shape ``(B, H, W, S, 3)``.
        """
        if offsets is None:
            offsets = torch.zeros(1, 2, dtype=self.dtype, device=self.device)
        check_shape(offsets, "S 2", "offsets")
        S = offsets.shape[0]
        grid = self.pixel_grid()
        uv = grid[:, :, None, :] + offsets.to(grid)[None, None]
        uv = uv.reshape(1, -1, 2).expand(self.batch_size, -1, -1)
        o, d = self.rays(uv)
        shape = (self.batch_size, self.height, self.width, S, 3)
        return o.reshape(shape), d.reshape(shape)


def intrinsics_matrix(
    fx, fy, cx, cy, skew=0.0, dtype: torch.dtype | None = None, device=None
) -> torch.Tensor:
    """``K`` from OpenCV-style parameters: ``(3, 3)`` for floats, ``(*, 3, 3)`` for ``(*)`` tensors.

    ``K = [[fx, skew, cx], [0, fy, cy], [0, 0, 1]]``, principal point in the pixel-centre
    convention (pixel ``(0, 0)`` has its centre at ``(0, 0)``).
    """
    ref = next((x for x in (fx, fy, cx, cy, skew) if isinstance(x, torch.Tensor)), None)
    if dtype is None:
        dtype = ref.dtype if ref is not None else torch.get_default_dtype()
    if device is None and ref is not None:
        device = ref.device
    vals = [torch.as_tensor(x, dtype=dtype, device=device) for x in (fx, fy, cx, cy, skew)]
    try:
        fx_, fy_, cx_, cy_, s_ = torch.broadcast_tensors(*vals)
    except RuntimeError as e:
        raise ShapeError(
            f"intrinsics_matrix: expected broadcastable fx, fy, cx, cy, skew, found shapes "
            f"{[tuple(v.shape) for v in vals]}"
        ) from e
    z, o = torch.zeros_like(fx_), torch.ones_like(fx_)
    rows = [
        torch.stack([fx_, s_, cx_], -1),
        torch.stack([z, fy_, cy_], -1),
        torch.stack([z, z, o], -1),
    ]
    return torch.stack(rows, -2)


def intrinsics_params(K: torch.Tensor) -> torch.Tensor:
    """``(*, 4)`` OpenCV-style ``(fx, fy, cx, cy)`` from ``K (*, 3, 3)`` (skew is ``K[..., 0, 1]``)."""
    check_shape(K, "* 3 3", "K")
    return torch.stack([K[..., 0, 0], K[..., 1, 1], K[..., 0, 2], K[..., 1, 2]], dim=-1)


def intrinsics_from_pixel_corner(K_corner: torch.Tensor) -> torch.Tensor:
    """OpenCV (pixel-centre) ``K (*, 3, 3)`` from one whose principal point is measured in the
    pixel-corner convention (pixel ``(0, 0)`` covers ``[0, 1]^2``): ``c = c_corner - 0.5``."""
    check_shape(K_corner, "* 3 3", "K_corner")
    K = K_corner.clone()
    K[..., 0, 2] = K_corner[..., 0, 2] - 0.5
    K[..., 1, 2] = K_corner[..., 1, 2] - 0.5
    return K


def intrinsics_to_pixel_corner(K: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`intrinsics_from_pixel_corner`: ``c_corner = c + 0.5``."""
    check_shape(K, "* 3 3", "K")
    K_corner = K.clone()
    K_corner[..., 0, 2] = K[..., 0, 2] + 0.5
    K_corner[..., 1, 2] = K[..., 1, 2] + 0.5
    return K_corner


def stratified_offsets(n_per_side: int, dtype=torch.float32, device=None) -> torch.Tensor:
    """A regular ``n x n`` grid of sub-pixel offsets in ``(-0.5, 0.5)^2``, ``(n*n, 2)``.

    ``n = 1`` gives the pixel centre; the mean of the offsets is always zero, so supersampled
    quantities stay centred on the pixel.
    """
    if n_per_side < 1:
        raise ShapeError(f"stratified_offsets: expected n_per_side >= 1, found {n_per_side}")
    t = (torch.arange(n_per_side, dtype=dtype, device=device) + 0.5) / n_per_side - 0.5
    gy, gx = torch.meshgrid(t, t, indexing="ij")
    return torch.stack([gx.reshape(-1), gy.reshape(-1)], dim=-1)


__all__ = [
    "PinholeCamera",
    "stratified_offsets",
    "intrinsics_matrix",
    "intrinsics_params",
    "intrinsics_from_pixel_corner",
    "intrinsics_to_pixel_corner",
]
