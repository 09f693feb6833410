"""The visual hull: batched space carving on a voxel grid, and its mesh.

The silhouettes of ``V`` calibrated views carve a volume: a voxel survives when its centre
projects inside the silhouette of every view. The result is complete (it contains the object)
but misses every concavity that no silhouette can see; the later steps of the full-model stage
start from it.

Conventions (docs/conventions.md): OpenCV pinhole cameras (x right, y down, z forward), pixel
centres at integer coordinates, poses ``T_world_cam`` (camera to world), metres.

Choices made here (docs/fullmodel.md gives the reasons):

- **Outside an image is outside the silhouette.** A view carves every voxel that projects
  outside its image or lies behind its camera. The method needs the whole object in every view;
  a voxel that a view cannot see is therefore not object, and the hull stays bounded.
- **Sampling at the voxel centre**, nearest pixel (``sampling="nearest"``: occupancy 0 or 1) or
  bilinear (``sampling="bilinear"``: the silhouette as a 0/1 image interpolated at the projected
  centre, a voxel survives while every view gives more than 0.5). The bilinear values make a
  soft occupancy whose 0.5 level set lies between voxel centres, so marching cubes gives a
  smoother mesh than the stair-steps of a 0/1 volume.
- **Tolerance**: ``tolerance_px`` dilates every silhouette by that many pixels (a square
  structuring element) before carving, for calibration error.
- **Coarse to fine, exact**: cubes of ``2^L`` voxels that a view sees wholly outside its
  silhouette are carved at once and cubes wholly inside are kept for that view, judged with
  chessboard distance maps of the silhouettes and a conservative bound on the cube's projected
  size; only the cubes near a silhouette's rim are split, down to single voxels. The result is
  exactly that of looking up every voxel centre in every view (tested), at a cost that grows with
  the hull's surface, not its volume. Chunks of ``chunk_voxels`` cells bound the memory.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from torchrecon.errors import ShapeError, TorchreconError
from torchrecon.geometry.cameras import PinholeCamera
from torchrecon.shape_check import check_same_device_dtype, check_shape

_FACES = ("x-min", "x-max", "y-min", "y-max", "z-min", "z-max")


@dataclass(frozen=True)
class VoxelGrid:
    """An axis-aligned box of cubic voxels in world coordinates.

    The voxel ``[i, j, k]`` (``i`` along world x, ``j`` along y, ``k`` along z) is the cube
    from ``origin + [i, j, k] * voxel_size`` to ``origin + [i + 1, j + 1, k + 1] * voxel_size``;
    its centre is ``origin + ([i, j, k] + 0.5) * voxel_size``. Volumes on the grid have shape
    ``(Nx, Ny, Nz) = shape``.

    Attributes:
        origin: the box's minimum corner ``(x, y, z)`` in metres.
        voxel_size: the edge of one voxel in metres.
        shape: the number of voxels ``(Nx, Ny, Nz)`` along world x, y, z.
    """

    origin: tuple[float, float, float]
    voxel_size: float
    shape: tuple[int, int, int]

    def __post_init__(self) -> None:
        origin = tuple(float(o) for o in self.origin)
        shape = tuple(int(n) for n in self.shape)
        if len(origin) != 3 or not all(math.isfinite(o) for o in origin):
            raise ShapeError(
                f"VoxelGrid.origin: expected 3 finite coordinates, found {self.origin}"
            )
        if len(shape) != 3 or min(shape) < 1:
            raise ShapeError(
                f"VoxelGrid.shape: expected 3 positive voxel counts, found {self.shape}"
            )
        size = float(self.voxel_size)
        if not (math.isfinite(size) and size > 0.0):
            raise TorchreconError(
                f"VoxelGrid.voxel_size: expected a positive size in metres, found {self.voxel_size}"
            )
        object.__setattr__(self, "origin", origin)
        object.__setattr__(self, "shape", shape)
        object.__setattr__(self, "voxel_size", size)

    @classmethod
    def from_bounds(
        cls,
        lo: tuple[float, float, float] | torch.Tensor,
        hi: tuple[float, float, float] | torch.Tensor,
        resolution: int,
    ) -> VoxelGrid:
        """The grid of cubic voxels covering the box ``[lo, hi]`` (metres) with ``resolution``
        voxels along its longest side (the other sides get as many as cover them)."""
        lo_t = [float(v) for v in lo]
        hi_t = [float(v) for v in hi]
        if len(lo_t) != 3 or len(hi_t) != 3:
            raise ShapeError(f"VoxelGrid.from_bounds: expected 3D corners, found {lo} and {hi}")
        ext = [h - low for low, h in zip(lo_t, hi_t)]
        if min(ext) <= 0.0:
            raise TorchreconError(
                f"VoxelGrid.from_bounds: expected hi > lo on every axis, found lo={lo_t}, hi={hi_t}"
            )
        if int(resolution) < 1:
            raise TorchreconError(
                f"VoxelGrid.from_bounds: expected a positive resolution, found {resolution}"
            )
        size = max(ext) / int(resolution)
        shape = tuple(max(1, math.ceil(e / size - 1e-9)) for e in ext)
        return cls(tuple(lo_t), size, shape)

    @property
    def n_voxels(self) -> int:
        return self.shape[0] * self.shape[1] * self.shape[2]

    @property
    def bounds(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """The box's minimum and maximum corners in metres."""
        hi = tuple(o + n * self.voxel_size for o, n in zip(self.origin, self.shape))
        return self.origin, hi

    def centers(
        self,
        index: torch.Tensor,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str | None = None,
    ) -> torch.Tensor:
        """World centres ``(N, 3)`` of the voxels with flat (C-order) indices ``index (N,)``."""
        check_shape(index, "N", "index")
        ny, nz = self.shape[1], self.shape[2]
        index = index.to(device=device, dtype=torch.int64)
        ijk = torch.stack([index // (ny * nz), (index // nz) % ny, index % nz], dim=-1)
        origin = torch.tensor(self.origin, dtype=dtype, device=index.device)
        return origin + (ijk.to(dtype) + 0.5) * self.voxel_size

    def index_to_world(self, ijk: torch.Tensor) -> torch.Tensor:
        """World points ``(*, 3)`` of fractional voxel indices ``ijk (*, 3)`` (the centre of
        voxel ``[i, j, k]`` is at integer ``ijk``)."""
        check_shape(ijk, "* 3", "ijk")
        origin = torch.tensor(self.origin, dtype=ijk.dtype, device=ijk.device)
        return origin + (ijk + 0.5) * self.voxel_size


@dataclass
class VisualHull:
    """The carved volume of :func:`visual_hull`.

    Attributes:
        occupancy: ``(Nx, Ny, Nz)`` soft occupancy in ``[0, 1]`` (the inputs' float dtype and
            device); a voxel belongs to the hull where it is ``> 0.5``.
        grid: the voxel grid.
        iou: ``(V,)`` the share of each view's silhouette that the hull's projection explains,
            its IoU with that projection (see :func:`reprojection_iou`; near 1 for consistent
            views).
    """

    occupancy: torch.Tensor
    grid: VoxelGrid
    iou: torch.Tensor

    @property
    def mask(self) -> torch.Tensor:
        """``(Nx, Ny, Nz)`` bool: the voxels of the hull."""
        return self.occupancy > 0.5

    @property
    def volume(self) -> float:
        """The hull's volume in cubic metres (voxel count times voxel volume)."""
        return float(self.mask.sum()) * self.grid.voxel_size**3

    def mesh(self):
        """The hull's surface as a watertight ``trimesh.Trimesh`` (see :func:`hull_mesh`)."""
        return hull_mesh(self.occupancy, self.grid)


# ---------------------------------------------------------------------------------- inputs
def _cameras(
    silhouettes: torch.Tensor, K: torch.Tensor, T_world_cam: torch.Tensor
) -> tuple[torch.Tensor, PinholeCamera]:
    """Checked boolean silhouettes ``(V, H, W)`` and the ``V`` cameras."""
    dims = check_shape(silhouettes, "V H W", "silhouettes")
    check_shape(T_world_cam, "V 4 4", "T_world_cam", dims=dims)
    if K.dim() == 2:
        check_shape(K, "3 3", "K")
        K = K.unsqueeze(0).expand(dims["V"], 3, 3)
    check_shape(K, "V 3 3", "K", dims=dims)
    if not K.is_floating_point():
        raise ShapeError(f"K: expected a floating-point tensor, found dtype {K.dtype}")
    check_same_device_dtype(K, T_world_cam, names=("K", "T_world_cam"))
    if silhouettes.device != K.device:
        raise ShapeError(
            f"silhouettes: expected device {K.device} like K, found {silhouettes.device}"
        )
    if not (bool(torch.isfinite(K).all()) and bool(torch.isfinite(T_world_cam).all())):
        raise ShapeError("K, T_world_cam: expected finite camera parameters, found NaN/Inf")
    sil = silhouettes if silhouettes.dtype == torch.bool else silhouettes > 0.5
    cams = PinholeCamera(K.contiguous(), T_world_cam, dims["W"], dims["H"])
    return sil, cams


def _check_views(sil: torch.Tensor, min_views: int) -> None:
    V = sil.shape[0]
    if V < min_views:
        raise TorchreconError(
            f"silhouettes: expected at least {min_views} views to carve a hull, found {V}"
        )
    empty = torch.nonzero(~sil.flatten(1).any(dim=1)).flatten().tolist()
    if empty:
        raise TorchreconError(
            f"silhouettes: expected the object in every view, found empty silhouettes in views {empty}"
        )


def _dilate(sil: torch.Tensor, radius: int) -> torch.Tensor:
    """``(V, H, W)`` bool silhouettes dilated by a ``(2 radius + 1)^2`` square."""
    if radius <= 0:
        return sil
    x = sil.to(torch.float32).unsqueeze(1)
    return F.max_pool2d(x, 2 * radius + 1, stride=1, padding=radius).squeeze(1) > 0.5


# ---------------------------------------------------------------------------------- carving
def _view_values(
    p_world: torch.Tensor,
    P: torch.Tensor,
    sil_v: torch.Tensor,
    sil_flat: torch.Tensor,
    width: int,
    height: int,
    sampling: str,
) -> torch.Tensor:
    """Silhouette values ``(N,)`` in ``[0, 1]`` of one view at world points ``(N, 3)``.

    ``P (3, 4)`` is the view's projection matrix ``K [R | t]``; ``sil_v (H, W)`` its silhouette
    as floats (bilinear) and ``sil_flat (H * W,)`` as bools (nearest). Points behind the camera
    or outside the image get 0.
    """
    uvw = p_world @ P[:, :3].T + P[:, 3]
    z = uvw[:, 2]
    in_front = z > 0
    z_safe = torch.where(in_front, z, torch.ones_like(z))
    u = uvw[:, 0] / z_safe
    v = uvw[:, 1] / z_safe
    if sampling == "nearest":
        ui = torch.floor(u + 0.5)
        vi = torch.floor(v + 0.5)
        inside = in_front & (ui >= 0) & (ui <= width - 1) & (vi >= 0) & (vi <= height - 1)
        flat = vi.clamp(0, height - 1).to(torch.int64) * width + ui.clamp(0, width - 1).to(
            torch.int64
        )
        return (sil_flat[flat] & inside).to(p_world.dtype)
    # bilinear, zero outside the image (align_corners=True: -1 and 1 are the corner pixel centres)
    gx = 2.0 * u / max(width - 1, 1) - 1.0
    gy = 2.0 * v / max(height - 1, 1) - 1.0
    grid = torch.stack([gx, gy], dim=-1).view(1, 1, -1, 2)
    val = F.grid_sample(
        sil_v[None, None], grid, mode="bilinear", padding_mode="zeros", align_corners=True
    ).view(-1)
    return torch.where(in_front, val, torch.zeros_like(val))


def _distance_maps(sil: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Chessboard distances ``(V, H, W)`` (int64, on the silhouettes' device): from each pixel to
    the nearest silhouette pixel (0 on the silhouette), and to the nearest pixel that is not
    silhouette, counting the ring just outside the image as not silhouette.

    Computed with scipy's exact chamfer transform on the CPU (a few milliseconds per view) and
    moved to the silhouettes' device.
    """
    import numpy as np
    from scipy.ndimage import distance_transform_cdt

    s = sil.detach().cpu().numpy()
    V, H, W = s.shape
    big = H + W + 2
    d_out = np.full((V, H, W), big, dtype=np.int64)
    d_in = np.zeros((V, H, W), dtype=np.int64)
    for v in range(V):  # one transform per view
        if s[v].any():
            d_out[v] = distance_transform_cdt(~s[v], metric="chessboard")
        padded = np.pad(s[v], 1, mode="constant", constant_values=False)
        d_in[v] = distance_transform_cdt(padded, metric="chessboard")[1:-1, 1:-1]
    return torch.from_numpy(d_out).to(sil.device), torch.from_numpy(d_in).to(sil.device)


def _classify_cells(
    centres: torch.Tensor,
    rho: float,
    cams: PinholeCamera,
    d_out: torch.Tensor,
    d_in: torch.Tensor,
    margin: int,
    known: torch.Tensor,
) -> torch.Tensor:
    """Which cells are carved by some view, and in which views the others lie wholly inside
    the silhouette.

    A cell is a cube of fine voxels whose centres lie within ``rho`` (metres) of ``centres
    (N, 3)``. In each view their projections lie within ``r`` pixels of the centre's projection,
    ``r = f rho (1 + |x / z|) / (z - rho)`` per image axis (the derivative of the perspective
    division, bounded over the cell), so their nearest pixels lie within the chessboard distance
    ``k = floor(r) + 1`` of the centre's nearest pixel (``+ margin`` for the four pixels that a
    bilinear lookup reads). No silhouette pixel within ``k``: every voxel of the cell is carved;
    only silhouette pixels within ``k``: none is carved by that view.

    Args:
        known: ``(N, V)`` bool, updated in place: the views already known to see the whole
            cell inside their silhouette (inherited from the parent cell; not tested again).

    Returns:
        ``outside (N,)`` bool. A cell neither outside nor inside in every view (``known`` all
        True) must be split.
    """
    n = centres.shape[0]
    V, H, W = d_out.shape
    T_cw = cams.T_cam_world
    K = cams.K
    outside = torch.zeros(n, dtype=torch.bool, device=centres.device)
    alive = torch.arange(n, device=centres.device)
    for v in range(V):
        if alive.numel() == 0:
            break
        sel = alive[~known[alive, v]]
        p = centres[sel] @ T_cw[v, :3, :3].T + T_cw[v, :3, 3]
        z = p[:, 2]
        ok = z > rho * 1.000001 + 1e-12
        zs = torch.where(ok, z, torch.ones_like(z))
        a, b = p[:, 0] / zs, p[:, 1] / zs
        fx, fy, s = K[v, 0, 0].abs(), K[v, 1, 1].abs(), K[v, 0, 1]
        u = K[v, 0, 0] * a + s * b + K[v, 0, 2]
        w = K[v, 1, 1] * b + K[v, 1, 2]
        lever = rho / (zs - rho).clamp(min=1e-12)
        r = torch.maximum(
            (fx * (1 + a.abs()) + s.abs() * (1 + b.abs())) * lever, fy * (1 + b.abs()) * lever
        )
        # a little slack (1e-3 px) so that rounding in float arithmetic never breaks the bound
        k = torch.floor(r * (1 + 1e-4) + 1e-3).clamp(max=H + W).to(torch.int64) + 1 + margin
        qi = torch.floor(u + 0.5).clamp(-(H + W), 2 * (H + W)).to(torch.int64)
        qj = torch.floor(w + 0.5).clamp(-(H + W), 2 * (H + W)).to(torch.int64)
        in_img = (qi >= 0) & (qi <= W - 1) & (qj >= 0) & (qj <= H - 1)
        zero = torch.zeros_like(qi)
        to_rect = torch.maximum(
            torch.maximum(-qi, qi - (W - 1)).clamp(min=0),
            torch.maximum(-qj, qj - (H - 1)).clamp(min=0),
        )
        flat = qj.clamp(0, H - 1) * W + qi.clamp(0, W - 1)
        dout = torch.where(in_img, d_out[v].flatten()[flat], to_rect)
        din = torch.where(in_img, d_in[v].flatten()[flat], zero)
        out_v = (ok & (dout > k)) | (z + rho <= 0)
        in_v = ok & (din > k)
        known[sel[in_v], v] = True
        outside[sel[out_v]] = True
        alive = alive[~outside[alive]]
    return outside


def _cell_centres(cells: torch.Tensor, level: int, grid: VoxelGrid, dtype) -> torch.Tensor:
    """World centres ``(N, 3)`` of the fine voxel centres' bounding box of level-``level`` cells
    ``cells (N, 3)`` (voxel index ranges ``[c 2^L, (c + 1) 2^L)``)."""
    side = 1 << level
    idx = cells.to(dtype) * side + (side - 1) / 2.0
    return grid.index_to_world(idx)


def carve(
    silhouettes: torch.Tensor,
    K: torch.Tensor,
    T_world_cam: torch.Tensor,
    grid: VoxelGrid,
    *,
    sampling: str = "bilinear",
    tolerance_px: int = 0,
    chunk_voxels: int = 1 << 18,
) -> torch.Tensor:
    """Carve the grid with the silhouettes of ``V`` views (no consistency checks: see
    :func:`visual_hull`).

    Coarse to fine: cubes of ``2^L`` voxels a side that some view sees wholly outside its
    silhouette are carved at once, cubes wholly inside every silhouette are kept at once, and only
    the others are split, down to single voxels, which are sampled at their centres in every view.
    The bounds that decide a cube are conservative (see ``_classify_cells``), so the result is
    exactly that of sampling every voxel centre in every view.

    Args:
        silhouettes: ``(V, H, W)`` bool (or numbers, ``> 0.5`` is object).
        K: intrinsics ``(V, 3, 3)`` or one ``(3, 3)`` for all views.
        T_world_cam: camera poses ``(V, 4, 4)`` (camera to world, OpenCV axes).
        grid: the voxel grid.
        sampling: ``"nearest"`` (0/1 occupancy) or ``"bilinear"`` (soft occupancy).
        tolerance_px: dilate the silhouettes by this many pixels first (``>= 0``).
        chunk_voxels: cells or voxels processed at once (bounds the memory).

    Returns:
        ``(Nx, Ny, Nz)`` occupancy in the dtype of ``K`` on the device of the inputs: the
        smallest silhouette value of each voxel centre over all views (``> 0.5``: in the hull).
    """
    sil, cams = _cameras(silhouettes, K, T_world_cam)
    if sampling not in ("nearest", "bilinear"):
        raise TorchreconError(f"sampling: expected 'nearest' or 'bilinear', found {sampling!r}")
    if int(tolerance_px) < 0:
        raise TorchreconError(f"tolerance_px: expected >= 0 pixels, found {tolerance_px}")
    chunk = int(chunk_voxels)
    if chunk < 1:
        raise TorchreconError(f"chunk_voxels: expected >= 1, found {chunk_voxels}")
    sil = _dilate(sil, int(tolerance_px))
    dtype, device = cams.dtype, cams.device
    d_out, d_in = _distance_maps(sil)
    margin = 1 if sampling == "bilinear" else 0
    shape = torch.tensor(grid.shape, device=device)
    top = max(0, math.ceil(math.log2(max(grid.shape) / 16.0)))
    n_top = [-(-n // (1 << top)) for n in grid.shape]
    cells = torch.stack(
        torch.meshgrid(*[torch.arange(n, device=device) for n in n_top], indexing="ij"), dim=-1
    ).reshape(-1, 3)
    inside = torch.zeros(grid.shape, dtype=torch.bool, device=device)
    known = torch.zeros(cells.shape[0], sil.shape[0], dtype=torch.bool, device=device)
    children = torch.stack(
        torch.meshgrid(*[torch.arange(2, device=device)] * 3, indexing="ij"), dim=-1
    ).reshape(8, 3)
    for level in range(top, 0, -1):
        side = 1 << level
        rho = math.sqrt(3.0) * (side - 1) / 2.0 * grid.voxel_size
        split, split_known = [], []
        for start in range(0, cells.shape[0], chunk):
            part, part_known = cells[start : start + chunk], known[start : start + chunk]
            out_c = _classify_cells(
                _cell_centres(part, level, grid, dtype), rho, cams, d_out, d_in, margin, part_known
            )
            in_c = part_known.all(dim=1) & ~out_c
            keep = ~out_c & ~in_c
            split.append(part[keep])
            split_known.append(part_known[keep])
            _fill(inside, part[in_c], side)
        if not split:  # nothing left to split
            break
        cells = (torch.cat(split)[:, None, :] * 2 + children[None]).reshape(-1, 3)
        known = torch.cat(split_known).repeat_interleave(8, dim=0)
        in_grid = (cells * (side // 2) < shape).all(dim=-1)  # the child starts in the grid
        cells, known = cells[in_grid], known[in_grid]
    occ = inside.to(dtype).flatten()
    P = cams.projection_matrices()
    sil_f = sil.to(dtype)
    sil_flat = sil.flatten(1)
    ny, nz = grid.shape[1], grid.shape[2]
    for start in range(0, cells.shape[0], chunk):
        part, part_known = cells[start : start + chunk], known[start : start + chunk]
        flat = (part[:, 0] * ny + part[:, 1]) * nz + part[:, 2]
        centres = grid.centers(flat, dtype=dtype, device=device)
        value = torch.ones(flat.shape[0], dtype=dtype, device=device)
        for v in range(sil.shape[0]):
            # views that see the voxel inside (value 1) and voxels already at 0 need no lookup
            sel = torch.nonzero(~part_known[:, v] & (value > 0)).flatten()
            val = _view_values(
                centres[sel], P[v], sil_f[v], sil_flat[v], cams.width, cams.height, sampling
            )
            value[sel] = torch.minimum(value[sel], val)
        occ[flat] = value
    return occ.view(grid.shape)


def _fill(volume: torch.Tensor, cells: torch.Tensor, side: int) -> None:
    """Set the voxels of the cubes ``cells (N, 3)`` of ``side`` voxels in ``volume (Nx, Ny, Nz)``."""
    if cells.shape[0] == 0:
        return
    coarse = torch.zeros(
        [-(-n // side) for n in volume.shape], dtype=torch.bool, device=volume.device
    )
    coarse[cells[:, 0], cells[:, 1], cells[:, 2]] = True
    fine = coarse.repeat_interleave(side, 0).repeat_interleave(side, 1).repeat_interleave(side, 2)
    volume |= fine[: volume.shape[0], : volume.shape[1], : volume.shape[2]]


# ---------------------------------------------------------------------------------- checks
def _boundary_faces(mask: torch.Tensor) -> list[str]:
    """Names of the grid faces that the occupied voxels of ``mask (Nx, Ny, Nz)`` touch."""
    sides = [
        mask[0], mask[-1], mask[:, 0], mask[:, -1], mask[:, :, 0], mask[:, :, -1]
    ]  # fmt: skip
    return [name for name, side in zip(_FACES, sides) if bool(side.any())]


def _shell(mask: torch.Tensor) -> torch.Tensor:
    """``(Nx, Ny, Nz)`` bool: occupied voxels with at least one empty 6-neighbour (or on the
    grid's boundary)."""
    m = F.pad(mask.to(torch.uint8), (1, 1, 1, 1, 1, 1)).to(torch.bool)
    c = m[1:-1, 1:-1, 1:-1]
    full = (
        m[:-2, 1:-1, 1:-1] & m[2:, 1:-1, 1:-1] & m[1:-1, :-2, 1:-1] & m[1:-1, 2:, 1:-1]
        & m[1:-1, 1:-1, :-2] & m[1:-1, 1:-1, 2:]
    )  # fmt: skip
    return c & ~full


def reprojection_iou(
    mask: torch.Tensor,
    grid: VoxelGrid,
    silhouettes: torch.Tensor,
    K: torch.Tensor,
    T_world_cam: torch.Tensor,
) -> torch.Tensor:
    """How well each view agrees with a carved volume: the share of its silhouette that the
    volume's projection explains.

    The projection is rendered by splatting the centres of the volume's surface voxels (one
    pixel each), closing the gaps between neighbours with a morphological closing as wide as a
    voxel's footprint in that view, and dilating by half a footprint (whole pixels only: a carve
    by voxel centres lies up to about half a voxel inside the silhouettes). A carve never
    projects outside a silhouette it was carved with, so this share is the intersection over
    union of the silhouette and the projection; it is near 1 for consistent views, whatever the
    voxel size.

    Args:
        mask: ``(Nx, Ny, Nz)`` bool occupied voxels on ``grid``.
        grid: the voxel grid.
        silhouettes, K, T_world_cam: the views, as for :func:`carve`.

    Returns:
        ``(V,)`` the explained share (IoU) per view in the dtype of ``K`` (0 where the volume is
        empty).
    """
    sil, cams = _cameras(silhouettes, K, T_world_cam)
    check_shape(mask, "X Y Z", "mask")
    if tuple(mask.shape) != grid.shape:
        raise ShapeError(f"mask: expected the grid's shape {grid.shape}, found {tuple(mask.shape)}")
    V, H, W = sil.shape
    idx = torch.nonzero(_shell(mask.to(torch.bool)).flatten()).flatten()
    iou = torch.zeros(V, dtype=cams.dtype, device=cams.device)
    if idx.numel() == 0:
        return iou
    centres = grid.centers(idx, dtype=cams.dtype, device=cams.device)
    f_max = cams.K[:, :2, :2].abs().amax(dim=(-1, -2))
    for v in range(V):
        uv, z = cams[v].project(centres[None])
        uv, z = uv[0], z[0]
        ui = torch.floor(uv[:, 0] + 0.5)
        vi = torch.floor(uv[:, 1] + 0.5)
        ok = (z > 0) & (ui >= 0) & (ui <= W - 1) & (vi >= 0) & (vi <= H - 1)
        img = torch.zeros(H * W, dtype=torch.float32, device=cams.device)
        img[vi[ok].to(torch.int64) * W + ui[ok].to(torch.int64)] = 1.0
        img = img.view(1, 1, H, W)
        z_front = z[z > 0] if bool((z > 0).any()) else torch.ones(1, dtype=z.dtype)
        footprint = float(f_max[v]) * grid.voxel_size  # pixels times depth
        r = math.ceil(0.5 * math.sqrt(3.0) * footprint / float(z_front.min()))
        if r > 0:  # closing: fills the gaps between the splats
            img = F.max_pool2d(img, 2 * r + 1, stride=1, padding=r)
            img = -F.max_pool2d(-img, 2 * r + 1, stride=1, padding=r)
        r_half = math.floor(0.5 * footprint / float(z_front.median()))
        if r_half > 0:  # half a voxel: the carve's own inward error
            img = F.max_pool2d(img, 2 * r_half + 1, stride=1, padding=r_half)
        proj = img[0, 0] > 0.5
        inter = (proj & sil[v]).sum()
        iou[v] = inter.to(cams.dtype) / sil[v].sum().clamp(min=1).to(cams.dtype)
    return iou


def visual_hull(
    silhouettes: torch.Tensor,
    K: torch.Tensor,
    T_world_cam: torch.Tensor,
    grid: VoxelGrid,
    *,
    sampling: str = "bilinear",
    tolerance_px: int = 0,
    min_views: int = 3,
    min_iou: float = 0.85,
    max_drop: float = 0.05,
    chunk_voxels: int = 1 << 18,
) -> VisualHull:
    """The visual hull of ``V`` views, checked.

    Carves the grid (:func:`carve`), then refuses, each with a one-line
    :class:`~torchrecon.errors.TorchreconError` that names the views or faces:

    - fewer than ``min_views`` views, or views with an empty silhouette;
    - a carve that leaves no voxel (poses that do not look at the object, or no common volume);
    - a hull that touches the grid's boundary (the grid does not contain the object: the faces
      are named);
    - views whose silhouette disagrees with the hull: the IoU of the silhouette with the hull's
      projection (:func:`reprojection_iou`) below ``min_iou``, or more than ``max_drop`` below
      the median view's IoU. For consistent views the hull explains every silhouette (IoU near
      1, less only by the voxels' and pixels' quantisation, which all views share); an object
      that moved between views, or a wrong turntable axis, carves away what the other views saw,
      most of all in the views that are wrong. The named views are those that disagree most; a
      view next to (or, seen from a turntable, opposite) a wrong one may be named with it.

    Args:
        silhouettes: ``(V, H, W)`` bool (or numbers, ``> 0.5`` is object).
        K: intrinsics ``(V, 3, 3)`` or ``(3, 3)``.
        T_world_cam: camera poses ``(V, 4, 4)``.
        grid: the voxel grid, which must contain the object with a margin.
        sampling, tolerance_px, chunk_voxels: see :func:`carve`.
        min_views: the fewest views accepted.
        min_iou: the lowest silhouette/hull IoU accepted per view.
        max_drop: how far below the median IoU a view may fall (1 and ``min_iou=0`` turn the
            check off).

    Returns:
        The :class:`VisualHull` (occupancy, grid, per-view IoU).
    """
    sil, _ = _cameras(silhouettes, K, T_world_cam)
    _check_views(sil, int(min_views))
    occ = carve(
        silhouettes,
        K,
        T_world_cam,
        grid,
        sampling=sampling,
        tolerance_px=tolerance_px,
        chunk_voxels=chunk_voxels,
    )
    mask = occ > 0.5
    if not bool(mask.any()):
        raise TorchreconError(
            f"visual hull: expected a non-empty carve, found no voxel inside all {sil.shape[0]} "
            f"silhouettes on the grid {grid.bounds} (do the poses look at the object?)"
        )
    faces = _boundary_faces(mask)
    if faces:
        raise TorchreconError(
            f"visual hull: expected a grid that contains the object, found the hull touching the "
            f"grid's {', '.join(faces)} face(s) of the box {grid.bounds}: enlarge the grid there"
        )
    iou = reprojection_iou(mask, grid, silhouettes, K, T_world_cam)
    median = float(iou.median())
    floor = max(float(min_iou), median - float(max_drop))
    bad = torch.nonzero(iou < floor).flatten().tolist()
    if bad:
        detail = ", ".join(f"{v} ({float(iou[v]):.2f})" for v in bad)
        raise TorchreconError(
            f"visual hull: expected every silhouette to agree with the hull (IoU >= {floor:.2f}: "
            f">= {min_iou} and within {max_drop} of the median {median:.2f}), found views {bad} "
            f"disagreeing (view (IoU): {detail}): did the object move, or is the turntable axis "
            f"or a pose wrong?"
        )
    return VisualHull(occ, grid, iou)


# ---------------------------------------------------------------------------------- mesh
def hull_mesh(occupancy: torch.Tensor, grid: VoxelGrid, level: float = 0.5):
    """The surface of an occupancy volume as a watertight ``trimesh.Trimesh``.

    Marching cubes (scikit-image, Lewiner) at ``level`` on the volume padded by one empty voxel
    on every side, so the surface is closed even where the volume reaches the grid's boundary.
    The vertices are in world coordinates (metres) and the faces are oriented outward (positive
    volume).

    Args:
        occupancy: ``(Nx, Ny, Nz)`` occupancy (bool or float; inside is above ``level``).
        grid: the voxel grid the volume lives on.
        level: the iso-level (0.5 for :func:`carve`'s occupancy).

    Returns:
        ``trimesh.Trimesh`` in metres.
    """
    import numpy as np
    import trimesh
    from skimage.measure import marching_cubes

    check_shape(occupancy, "X Y Z", "occupancy")
    if tuple(occupancy.shape) != grid.shape:
        raise ShapeError(
            f"occupancy: expected the grid's shape {grid.shape}, found {tuple(occupancy.shape)}"
        )
    vol = occupancy.detach().to("cpu", torch.float32).numpy()
    if not float(vol.max()) > level:
        raise TorchreconError(
            f"hull_mesh: expected some occupancy above the level {level}, found an empty volume"
        )
    vol = np.pad(vol, 1, mode="constant", constant_values=min(0.0, float(vol.min())))
    verts, faces, _, _ = marching_cubes(vol, level=level, method="lewiner")
    verts = np.asarray(grid.origin) + (verts - 1.0 + 0.5) * grid.voxel_size
    # marching cubes already shares the vertices of neighbouring cubes; trimesh's processing
    # would also merge distinct vertices closer than its tolerance (two edge crossings that
    # land within 1e-8 m of each other), which leaves edges with four faces: not processed
    mesh = trimesh.Trimesh(vertices=verts, faces=faces, process=False)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


__all__ = ["VoxelGrid", "VisualHull", "carve", "visual_hull", "reprojection_iou", "hull_mesh"]


# ---------------------------------------------------------------------------------- depth
def _occupancy_at(occupancy: torch.Tensor, grid: VoxelGrid, p: torch.Tensor) -> torch.Tensor:
    """Trilinear occupancy ``(...)`` at world points ``p (..., 3)`` (voxel centres as samples,
    0 outside the grid)."""
    o = torch.as_tensor(grid.origin, dtype=p.dtype, device=p.device)
    shape = torch.tensor(grid.shape, dtype=p.dtype, device=p.device)
    g = 2.0 * ((p - o) / grid.voxel_size - 0.5) / (shape - 1).clamp_min(1) - 1.0
    # grid_sample's (x, y, z) index (W, H, D) of a (D, H, W) volume: axes (i, j, k) -> (k, j, i)
    out = F.grid_sample(
        occupancy.to(p)[None, None],
        g[..., [2, 1, 0]].reshape(1, -1, 1, 1, 3),
        mode="bilinear",
        padding_mode="zeros",
        align_corners=True,
    )
    return out.reshape(p.shape[:-1])


def _march(
    hull: VisualHull,
    c: torch.Tensor,
    d: torch.Tensor,
    step: float,
    chunk_samples: int,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Rays ``c + t d`` (``(N, 3)`` each, ``t >= 0``) marched through the box of the hull's
    voxels in steps of ``step`` voxels: the ``t`` of the first crossing of the soft occupancy's
    0.5 level (linear between the two samples that bracket it; 0 where none), whether there is
    one, and the number of entries (rising crossings) along the ray, all ``(N,)``."""
    dtype, device = d.dtype, d.device
    g = hull.grid
    idx = torch.nonzero(hull.mask)
    o = torch.as_tensor(g.origin, dtype=dtype, device=device)
    lo = o + (idx.min(0).values.to(device=device, dtype=dtype) - 1.0) * g.voxel_size
    hi = o + (idx.max(0).values.to(device=device, dtype=dtype) + 2.0) * g.voxel_size
    # the slab test against the hull's box: t in [t0, t1] along c + t d
    inv = 1.0 / torch.where(d.abs() < 1e-12, torch.full_like(d, 1e-12), d)
    ta, tb = (lo - c) * inv, (hi - c) * inv
    t0 = torch.minimum(ta, tb).amax(-1).clamp_min(0.0)
    t1 = torch.maximum(ta, tb).amin(-1)
    dt = step * g.voxel_size / d.norm(dim=-1)  # per ray, in units of t
    n_steps = ((t1 - t0) / dt).ceil().clamp_min(0)
    n_max = int(n_steps.max()) + 2 if n_steps.numel() else 2
    rows = max(1, int(chunk_samples) // n_max)
    out_t = torch.zeros(c.shape[0], dtype=dtype, device=device)
    out_h = torch.zeros(c.shape[0], dtype=torch.bool, device=device)
    out_n = torch.zeros(c.shape[0], dtype=torch.long, device=device)
    ks = torch.arange(n_max, dtype=dtype, device=device)
    for s in range(0, c.shape[0], rows):
        sl = slice(s, s + rows)
        t = t0[sl, None] + ks[None] * dt[sl, None]  # (n, S)
        inside_box = t <= t1[sl, None] + dt[sl, None]
        p = c[sl, None, :] + t[..., None] * d[sl, None, :]
        val = _occupancy_at(hull.occupancy, g, p)
        val = torch.where(inside_box, val, torch.zeros_like(val))
        above = val > 0.5
        any_hit = above.any(-1)
        first = above.to(torch.int8).argmax(-1)  # first sample above the level
        prev = (first - 1).clamp_min(0)
        v1 = val.gather(1, first[:, None])[:, 0]
        v0 = val.gather(1, prev[:, None])[:, 0]
        ta_, tb_ = t.gather(1, prev[:, None])[:, 0], t.gather(1, first[:, None])[:, 0]
        w = ((0.5 - v0) / (v1 - v0).clamp_min(1e-12)).clamp(0.0, 1.0)
        tc = torch.where(first > 0, ta_ + w * (tb_ - ta_), tb_)
        out_t[sl] = torch.where(any_hit, tc, torch.zeros_like(tc))
        out_h[sl] = any_hit
        out_n[sl] = above[:, :1].sum(-1) + (above[:, 1:] & ~above[:, :-1]).sum(-1)
    return out_t, out_h, out_n


def hull_ray_entries(
    hull: VisualHull,
    origins: torch.Tensor,
    dirs: torch.Tensor,
    *,
    step: float = 0.5,
    chunk_samples: int = 1 << 22,
) -> torch.Tensor:
    """How many times each ray ``origins + t dirs`` (``t >= 0``; ``(N, 3)`` each, world frame)
    enters the hull: the rising crossings of the soft occupancy's 0.5 level, sampled every
    ``step`` voxels (chunks of ``chunk_samples`` samples bound the memory). Returns ``(N,)``
    int64.

    A ray that enters the hull more than once meets the object (which the hull contains) in
    more than one piece, or not at all in one of them: for a two-refraction path (in through one
    surface, out through the other) a camera ray and an incident ray each enter once. The hull
    fills what its silhouettes cannot see, so a count of 1 does not prove a single piece; a
    count above 1 proves a gap, up to features thinner than ``step`` voxels.
    """
    check_shape(origins, "N 3", "origins")
    check_shape(dirs, "N 3", "dirs", dims={"N": origins.shape[0]})
    if origins.shape[0] == 0 or not bool(hull.mask.any()):
        return torch.zeros(origins.shape[0], dtype=torch.long, device=origins.device)
    return _march(hull, origins, dirs, step, chunk_samples)[2]


def hull_depth(
    hull: VisualHull,
    camera: PinholeCamera,
    mask: torch.Tensor | None = None,
    *,
    step: float = 0.5,
    chunk_samples: int = 1 << 22,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The hull's depth map seen by one camera: the camera-z depth of the first crossing of the
    soft occupancy's 0.5 level (the level the hull's mesh is drawn at) along each pixel's ray.

    Each ray is marched through the box of the hull's voxels in steps of ``step`` voxels,
    batched over the rays (chunks of ``chunk_samples`` samples bound the memory); the crossing
    is placed by linear interpolation between the two samples that bracket it.

    Args:
        hull: the :class:`VisualHull`.
        camera: a :class:`~torchrecon.geometry.cameras.PinholeCamera` of batch 1, in the hull's
            frame; image ``H x W``.
        mask: optional ``(H, W)`` bool, the pixels to render (default: all).
        step: the marching step in voxels.
        chunk_samples: the most samples (rays times steps) evaluated at once.

    Returns:
        ``depth (H, W)`` (the camera's dtype and device; 0 where no hit) and ``hit (H, W)`` bool.
    """
    if not isinstance(camera, PinholeCamera) or camera.batch_size != 1:
        raise ShapeError("hull_depth: expected a PinholeCamera with batch size 1")
    H, W = camera.height, camera.width
    dtype, device = camera.dtype, camera.device
    if mask is None:
        mask = torch.ones(H, W, dtype=torch.bool, device=device)
    check_shape(mask, "H W", "mask", dims={"H": H, "W": W})
    mask = mask.to(device=device, dtype=torch.bool)
    depth = torch.zeros(H, W, dtype=dtype, device=device)
    hit = torch.zeros(H, W, dtype=torch.bool, device=device)
    if not bool(hull.mask.any()) or not bool(mask.any()):
        return depth, hit
    uv = camera.pixel_grid()[mask]  # (N, 2)
    d_cam = camera.pixels_to_camera_directions(uv[None])[0]  # (N, 3), z = 1
    T = camera.T_world_cam[0]
    d = d_cam @ T[:3, :3].T  # world direction per unit of camera depth
    c = T[:3, 3].expand_as(d)
    out_d, out_h, _ = _march(hull, c, d, step, chunk_samples)
    depth[mask] = out_d
    hit[mask] = out_h
    return depth, hit
