"""The inputs of the full-model stage: the views of a turntable capture, as a user has them.

:class:`TurntableViews` holds, per view, the silhouette ``(H, W)``, the intrinsics ``K (3, 3)``,
the pose ``T_world_cam (4, 4)`` (camera to world, OpenCV axes, metres) and optionally the
surface stage's :class:`~torchrecon.surface.RayCorrespondences` (two monitor positions: the
incident ray is known) or, for data with one monitor position, the screen point that each pixel
sees through the object. All poses are in the **object frame** (the frame in which the object
stands still; the turntable's turn is folded into the poses), which is also the frame of the
correspondences the surface stage saves.

Three ways in (docs/formats.md, "Full-model views"):

- in memory: :meth:`TurntableViews.from_views` (lists, one entry per view, checked);
- a folder: :func:`write_views_folder` / :func:`read_views_folder` (``views.json`` index with
  format ``torchrecon.turntable_views`` version 1, a silhouette PNG per view, the surface
  stage's correspondence ``.npz`` per view where there is one);
- the HDF5 layout that the DRT and NeTO projects publish their captures in:
  :func:`read_drt_h5` (needs ``h5py``: ``pip install torchrecon[h5]``);
- a turntable capture folder (``capture.json`` and frames) with the mattes solved per view and
  monitor position (``torchrecon matte``): :func:`read_capture_views`.

Every check names the view it refuses, in one line.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from torchrecon.config import check_header
from torchrecon.errors import FormatError, ShapeError
from torchrecon.fileio import atomic_save_npz, atomic_write_json, read_image, read_json, write_image
from torchrecon.geometry.cameras import PinholeCamera
from torchrecon.surface import RayCorrespondences

FORMAT_NAME = "torchrecon.turntable_views"
FORMAT_VERSION = 1
INDEX_NAME = "views.json"

# tolerances of the checks (float64 inputs; float32 inputs are read in float64 first)
RIGID_TOL = 1e-4  # |R^T R - I|, |det R - 1|
POSE_TOL_M = 1e-5  # correspondences' camera vs the view's pose: translation (m)
POSE_TOL_ROT = 1e-5  # ... rotation entries
K_RTOL = 1e-5  # ... intrinsics, relative to the focal length


def _boolean_like(mask: torch.Tensor | np.ndarray, where: str) -> torch.Tensor:
    """``(H, W)`` bool from a bool mask or one whose values are only 0 and one other value
    (1, 255, 65535 or 1.0): anything else is refused."""
    m = torch.as_tensor(np.asarray(mask)) if not isinstance(mask, torch.Tensor) else mask
    if m.dtype == torch.bool:
        return m
    if m.dim() == 3 and m.shape[-1] == 1:
        m = m[..., 0]
    vals = torch.unique(m.detach().cpu().to(torch.float64))
    nonzero = vals[vals != 0]
    if not bool(torch.isfinite(vals).all()) or nonzero.numel() > 1 or bool((nonzero < 0).any()):
        shown = ", ".join(f"{float(v):g}" for v in vals[:5]) + (", ..." if vals.numel() > 5 else "")
        raise ShapeError(
            f"{where}: expected a boolean-like mask (0 and one positive value), found values {shown}"
        )
    return m != 0


def _check_rigid(T: torch.Tensor, where: str) -> None:
    """One-line error unless ``T (4, 4)`` is a rigid transform (rotation, translation)."""
    T64 = T.detach().to(torch.float64)
    if not bool(torch.isfinite(T64).all()):
        raise ShapeError(f"{where}: expected a finite 4x4 pose, found NaN/Inf")
    R = T64[:3, :3]
    orth = float((R.T @ R - torch.eye(3, dtype=torch.float64, device=R.device)).abs().max())
    det = float(torch.linalg.det(R))
    last = T64[3] - torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64, device=T.device)
    if orth > RIGID_TOL or abs(det - 1.0) > RIGID_TOL or float(last.abs().max()) > 1e-9:
        raise ShapeError(
            f"{where}: expected a rigid pose (R^T R = I, det R = 1, last row 0 0 0 1), "
            f"found |R^T R - I| = {orth:.2g}, det R = {det:.6g}, last row {T64[3].tolist()}"
        )


def _check_K(K: torch.Tensor, where: str) -> None:
    K64 = K.detach().to(torch.float64)
    ok = (
        bool(torch.isfinite(K64).all())
        and float(K64[0, 0]) > 0
        and float(K64[1, 1]) > 0
        and float(K64[1, 0].abs() + K64[2, 0].abs() + K64[2, 1].abs()) == 0.0
        and float(K64[2, 2]) == 1.0
    )
    if not ok:
        raise ShapeError(
            f"{where}: expected an upper-triangular K with fx, fy > 0 and K[2, 2] = 1, "
            f"found {K64.tolist()}"
        )


def _check_correspondence_camera(
    c: RayCorrespondences, K: torch.Tensor, T: torch.Tensor, size: tuple[int, int], where: str
) -> None:
    """One-line error unless the correspondences were taken by the view's camera."""
    if c.shape != size:
        raise ShapeError(
            f"{where}: expected correspondences of the view's size {size}, found {c.shape}"
        )
    Kc = c.camera.K[0].detach().to(torch.float64).cpu()
    Tc = c.camera.T_world_cam[0].detach().to(torch.float64).cpu()
    K64, T64 = K.detach().to(torch.float64).cpu(), T.detach().to(torch.float64).cpu()
    dK = float((Kc - K64).abs().max()) / float(K64[0, 0])
    dt = float((Tc[:3, 3] - T64[:3, 3]).abs().max())
    dR = float((Tc[:3, :3] - T64[:3, :3]).abs().max())
    if dK > K_RTOL or dt > POSE_TOL_M or dR > POSE_TOL_ROT:
        raise ShapeError(
            f"{where}: expected correspondences taken by the view's camera, found a camera that "
            f"differs by {dt:.3g} m, rotation entries {dR:.3g}, K {dK:.3g} (relative)"
        )


@dataclass
class TurntableViews:
    """The ``V`` views of a turntable capture (see the module doc).

    Attributes:
        silhouettes: ``(V, H, W)`` bool, True where the pixel sees the object.
        K: ``(V, 3, 3)`` intrinsics (OpenCV, pixel centres at integer coordinates).
        T_world_cam: ``(V, 4, 4)`` camera-to-world poses in the object frame, metres.
        correspondences: per view the surface stage's correspondences or ``None``; or ``None``
            for none at all. Their cameras must be the views' cameras.
        screen_points: ``(V, H, W, 3)`` for data with one monitor position: the world point on
            the screen that each pixel sees through the object (metres), or ``None``.
        screen_valid: ``(V, H, W)`` bool, where ``screen_points`` is set (``None`` with it).
        names: one name per view (``view_000`` ... by default), used in errors and file names.
    """

    silhouettes: torch.Tensor
    K: torch.Tensor
    T_world_cam: torch.Tensor
    correspondences: list[RayCorrespondences | None] | None = None
    screen_points: torch.Tensor | None = None
    screen_valid: torch.Tensor | None = None
    names: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        sil = self.silhouettes
        if sil.dim() != 3:
            raise ShapeError(f"silhouettes: expected shape (V, H, W), found {tuple(sil.shape)}")
        V, H, W = sil.shape
        if not self.names:
            self.names = [f"view_{v:03d}" for v in range(V)]
        if len(self.names) != V:
            raise ShapeError(f"names: expected {V} view names, found {len(self.names)}")
        if sil.dtype != torch.bool:
            self.silhouettes = torch.stack(
                [_boolean_like(sil[v], f"{self.names[v]}: silhouette") for v in range(V)]
            )
        if self.K.dim() == 2:
            self.K = self.K.unsqueeze(0).expand(V, 3, 3).clone()
        if tuple(self.K.shape) != (V, 3, 3) or not self.K.is_floating_point():
            raise ShapeError(
                f"K: expected floats of shape ({V}, 3, 3), found {tuple(self.K.shape)}"
            )
        if tuple(self.T_world_cam.shape) != (V, 4, 4) or not self.T_world_cam.is_floating_point():
            raise ShapeError(
                f"T_world_cam: expected floats of shape ({V}, 4, 4), found {tuple(self.T_world_cam.shape)}"
            )
        if self.K.dtype != self.T_world_cam.dtype or self.K.device != self.T_world_cam.device:
            raise ShapeError("K, T_world_cam: expected one dtype and device")
        for v in range(V):
            _check_K(self.K[v], f"{self.names[v]}: K")
            _check_rigid(self.T_world_cam[v], f"{self.names[v]}: T_world_cam")
        if self.correspondences is not None:
            if len(self.correspondences) != V:
                raise ShapeError(
                    f"correspondences: expected one entry (or None) per view ({V}), "
                    f"found {len(self.correspondences)}"
                )
            for v, c in enumerate(self.correspondences):
                if c is not None:
                    _check_correspondence_camera(
                        c,
                        self.K[v],
                        self.T_world_cam[v],
                        (H, W),
                        f"{self.names[v]}: correspondences",
                    )
        if (self.screen_points is None) != (self.screen_valid is None):
            raise ShapeError("screen_points, screen_valid: expected both or neither")
        if self.screen_points is not None:
            if tuple(self.screen_points.shape) != (V, H, W, 3):
                raise ShapeError(
                    f"screen_points: expected shape ({V}, {H}, {W}, 3), found {tuple(self.screen_points.shape)}"
                )
            if tuple(self.screen_valid.shape) != (V, H, W) or self.screen_valid.dtype != torch.bool:
                raise ShapeError(f"screen_valid: expected bool of shape ({V}, {H}, {W})")

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_views(
        cls,
        silhouettes: Sequence[torch.Tensor | np.ndarray],
        K: Sequence[torch.Tensor] | torch.Tensor,
        T_world_cam: Sequence[torch.Tensor] | torch.Tensor,
        correspondences: Sequence[RayCorrespondences | None] | None = None,
        names: Sequence[str] | None = None,
    ) -> TurntableViews:
        """Build from per-view lists, refusing views of a different size (named) and masks
        that are not boolean-like. ``K`` may be one ``(3, 3)`` for all views."""
        V = len(silhouettes)
        if V == 0:
            raise ShapeError("silhouettes: expected at least one view, found none")
        names = list(names) if names is not None else [f"view_{v:03d}" for v in range(V)]
        masks = []
        for v, s in enumerate(silhouettes):
            m = _boolean_like(s, f"{names[v]}: silhouette")
            if m.dim() != 2:
                raise ShapeError(f"{names[v]}: silhouette: expected (H, W), found {tuple(m.shape)}")
            if masks and tuple(m.shape) != tuple(masks[0].shape):
                raise ShapeError(
                    f"{names[v]}: silhouette: expected the size of {names[0]} "
                    f"{tuple(masks[0].shape)}, found {tuple(m.shape)}"
                )
            masks.append(m)
        T = T_world_cam if isinstance(T_world_cam, torch.Tensor) else torch.stack(list(T_world_cam))
        Kt = K if isinstance(K, torch.Tensor) else torch.stack(list(K))
        sil = torch.stack(masks).to(T.device)
        corr = list(correspondences) if correspondences is not None else None
        return cls(sil, Kt.to(T), T, corr, names=names)

    # ------------------------------------------------------------------ derived
    @property
    def n_views(self) -> int:
        return int(self.silhouettes.shape[0])

    @property
    def image_size(self) -> tuple[int, int]:
        """``(H, W)``."""
        return int(self.silhouettes.shape[1]), int(self.silhouettes.shape[2])

    @property
    def cameras(self) -> PinholeCamera:
        """The ``V`` cameras as one batched :class:`PinholeCamera`."""
        H, W = self.image_size
        return PinholeCamera(self.K, self.T_world_cam, W, H)

    def to(
        self, device: torch.device | str | None = None, dtype: torch.dtype | None = None
    ) -> TurntableViews:
        """Moved to ``device``; floating tensors take ``dtype`` (masks stay bool)."""
        corr = (
            None
            if self.correspondences is None
            else [
                None if c is None else c.to(device=device, dtype=dtype)
                for c in self.correspondences
            ]
        )
        sp = (
            None
            if self.screen_points is None
            else self.screen_points.to(device=device, dtype=dtype)
        )
        sv = None if self.screen_valid is None else self.screen_valid.to(device=device)
        return TurntableViews(
            self.silhouettes.to(device=device),
            self.K.to(device=device, dtype=dtype),
            self.T_world_cam.to(device=device, dtype=dtype),
            corr,
            sp,
            sv,
            list(self.names),
        )


# ---------------------------------------------------------------------------------- the folder
def write_views_folder(views: TurntableViews, folder: str | os.PathLike) -> Path:
    """Write ``views`` as a folder (docs/formats.md, "Full-model views"); returns the index path.

    Every file is written atomically and the index ``views.json`` last, so an interrupted write
    leaves no index and the folder is not read as a capture.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    H, W = views.image_size
    entries = []
    for v, name in enumerate(views.names):
        mask_name = f"{name}_mask.png"
        sil = views.silhouettes[v].detach().cpu().to(torch.float32)[..., None]
        write_image(folder / mask_name, sil, encoding="png8")
        entry = {
            "name": name,
            "silhouette": mask_name,
            "K": views.K[v].detach().cpu().to(torch.float64).tolist(),
            "T_world_cam": views.T_world_cam[v].detach().cpu().to(torch.float64).tolist(),
            "correspondences": None,
            "screen_points": None,
        }
        c = None if views.correspondences is None else views.correspondences[v]
        if c is not None:
            entry["correspondences"] = f"{name}_corr.npz"
            c.save(folder / entry["correspondences"])
        if views.screen_points is not None:
            entry["screen_points"] = f"{name}_screen.npz"
            atomic_save_npz(
                folder / entry["screen_points"],
                screen_points=views.screen_points[v].detach().cpu().to(torch.float64).numpy(),
                valid=views.screen_valid[v].detach().cpu().numpy().astype(np.uint8),
            )
        entries.append(entry)
    index = folder / INDEX_NAME
    atomic_write_json(
        index,
        {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "units": "m",
            "frame": "object",
            "image_size": [H, W],
            "views": entries,
        },
    )
    return index


def _matrix(entry: dict, key: str, shape: tuple[int, int], where: str) -> torch.Tensor:
    try:
        m = torch.tensor(entry[key], dtype=torch.float64)
    except (KeyError, TypeError, ValueError) as e:
        raise FormatError(
            f"{where}: expected a {shape[0]}x{shape[1]} matrix {key!r}, found {e}"
        ) from None
    if tuple(m.shape) != shape:
        raise FormatError(f"{where}: expected {key!r} of shape {shape}, found {tuple(m.shape)}")
    return m


def read_views_folder(
    folder: str | os.PathLike, dtype: torch.dtype = torch.float64, device=None
) -> TurntableViews:
    """Read a folder written by :func:`write_views_folder` (or by another tool following
    docs/formats.md). Refuses a missing index, a wrong format or version, views of another
    size, masks that are not boolean-like, poses that are not rigid and correspondences taken by
    another camera than the view's, each in one line naming the view."""
    folder = Path(folder)
    index = folder / INDEX_NAME
    if not index.is_file():
        raise FormatError(f"{folder}: expected a views folder with {INDEX_NAME}, found none")
    d = read_json(index, "views index")
    check_header(d, FORMAT_NAME, FORMAT_VERSION, str(index), "views index")
    if not isinstance(d.get("views"), list) or not d["views"]:
        raise FormatError(f"{index}: expected a non-empty list 'views', found {d.get('views')!r}")
    size = d.get("image_size")
    if not (isinstance(size, list) and len(size) == 2):
        raise FormatError(f"{index}: expected 'image_size' [H, W], found {size!r}")
    H, W = int(size[0]), int(size[1])
    masks, Ks, Ts, corr, names, sps, svs = [], [], [], [], [], [], []
    for v, e in enumerate(d["views"]):
        name = str(e.get("name", f"view_{v:03d}"))
        where = f"{index}: {name}"
        img = read_image(folder / str(e.get("silhouette")), channels=1)[..., 0]
        m = _boolean_like(img, f"{name}: silhouette")
        if tuple(m.shape) != (H, W):
            raise ShapeError(
                f"{name}: silhouette: expected the capture's size {(H, W)}, found {tuple(m.shape)}"
            )
        masks.append(m)
        Ks.append(_matrix(e, "K", (3, 3), where))
        Ts.append(_matrix(e, "T_world_cam", (4, 4), where))
        names.append(name)
        cf = e.get("correspondences")
        corr.append(
            None if cf is None else RayCorrespondences.load(folder / str(cf), dtype, device)
        )
        sf = e.get("screen_points")
        if sf is not None:
            z = np.load(folder / str(sf), allow_pickle=False)
            sps.append(torch.as_tensor(z["screen_points"]))
            svs.append(torch.as_tensor(z["valid"] != 0))
    if sps and len(sps) != len(masks):
        raise FormatError(f"{index}: expected screen points for every view or none")
    return TurntableViews(
        torch.stack(masks).to(device),
        torch.stack(Ks).to(dtype=dtype, device=device),
        torch.stack(Ts).to(dtype=dtype, device=device),
        corr if any(c is not None for c in corr) else None,
        torch.stack(sps).to(dtype=dtype, device=device) if sps else None,
        torch.stack(svs).to(device) if svs else None,
        names,
    )


# ---------------------------------------------------------------------------------- DRT / NeTO
def _h5py():
    try:
        import h5py
    except ImportError:
        raise FormatError(
            "read_drt_h5: expected the optional package h5py (pip install torchrecon[h5]), found none"
        ) from None
    return h5py


def read_drt_h5(
    path: str | os.PathLike,
    *,
    unit_m: float = 1e-3,
    dtype: torch.dtype = torch.float64,
    device=None,
    ray_tol: float = 1e-4,
) -> TurntableViews:
    """Import a capture in the HDF5 layout of the DRT and NeTO projects (docs/formats.md).

    Conversions: ``T_world_cam = inverse(cam_proj)`` (``cam_proj`` is world to camera);
    translations and screen points times ``unit_m`` (the published files are in millimetres,
    the default); ``cam_k`` is used as is, since DRT's pixel ray ``R_c2w K^-1 (x, y, 1)`` with
    pixels at integer coordinates is the OpenCV pinhole with pixel centres at integer
    coordinates of this project (x right, y down, z forward). The ``mask`` (0/1 or 0/255) is the
    silhouette; ``screen_position`` (``(V, H*W, 3)`` row-major or ``(V, H, W, 3)``) becomes
    ``screen_points``, valid where its x component is not 0. Where the file has
    ``ray_origin``/``ray_dir``, they are checked against the poses (origin = camera centre,
    direction = the pixel ray, within ``ray_tol`` relative): rays from another camera are refused
    naming the view. There is one monitor position, so no incident ray and no
    ``RayCorrespondences``.
    """
    h5py = _h5py()
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: expected a DRT HDF5 file, found none")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise FormatError(f"{path}: expected an HDF5 file, found {e}") from None
    with f:
        for k in ("cam_proj", "cam_k", "mask"):
            if k not in f:
                raise FormatError(f"{path}: missing dataset {k!r} (DRT layout)")
        proj = torch.as_tensor(np.asarray(f["cam_proj"], dtype=np.float64))
        K = torch.as_tensor(np.asarray(f["cam_k"], dtype=np.float64))
        mask = np.asarray(f["mask"])
        sp = np.asarray(f["screen_position"], dtype=np.float64) if "screen_position" in f else None
        ro = np.asarray(f["ray_origin"], dtype=np.float64) if "ray_origin" in f else None
        rd = np.asarray(f["ray_dir"], dtype=np.float64) if "ray_dir" in f else None
    if proj.dim() != 3 or tuple(proj.shape[1:]) != (4, 4):
        raise FormatError(
            f"{path}: 'cam_proj': expected shape (V, 4, 4), found {tuple(proj.shape)}"
        )
    if tuple(K.shape) != (3, 3):
        raise FormatError(f"{path}: 'cam_k': expected shape (3, 3), found {tuple(K.shape)}")
    V = proj.shape[0]
    if mask.ndim == 4 and mask.shape[-1] == 1:
        mask = mask[..., 0]
    if mask.ndim != 3 or mask.shape[0] != V:
        raise FormatError(f"{path}: 'mask': expected shape ({V}, H, W), found {mask.shape}")
    H, W = mask.shape[1:]
    names = [f"view_{v:03d}" for v in range(V)]
    for v in range(V):
        _check_rigid(proj[v], f"{path}: {names[v]}: cam_proj")
    T = torch.linalg.inv(proj)
    T[:, 3] = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64)
    T[:, :3, 3] *= unit_m
    sil = torch.stack([_boolean_like(mask[v], f"{names[v]}: mask") for v in range(V)])

    def per_pixel(a: np.ndarray, key: str) -> torch.Tensor:
        if a.shape == (V, H * W, 3):
            a = a.reshape(V, H, W, 3)
        if a.shape != (V, H, W, 3):
            raise FormatError(
                f"{path}: {key!r}: expected shape ({V}, {H * W}, 3) or ({V}, {H}, {W}, 3), found {a.shape}"
            )
        return torch.as_tensor(a)

    if ro is not None and rd is not None:
        cams = PinholeCamera(K.expand(V, 3, 3), T, W, H)
        o_ref, d_ref = cams.pixel_rays()
        o_ref, d_ref = o_ref[..., 0, :], d_ref[..., 0, :]
        o = per_pixel(ro, "ray_origin") * unit_m
        d = per_pixel(rd, "ray_dir")
        d = d / d.norm(dim=-1, keepdim=True).clamp_min(1e-300)
        scale = float(T[:, :3, 3].norm(dim=-1).max()) or 1.0
        for v in range(V):
            do = float((o[v] - o_ref[v]).norm(dim=-1).max()) / scale
            dd = float((d[v] - d_ref[v]).norm(dim=-1).max())
            if not (math.isfinite(do) and math.isfinite(dd)) or do > ray_tol or dd > ray_tol:
                raise ShapeError(
                    f"{path}: {names[v]}: expected rays of the camera given by cam_proj and cam_k, "
                    f"found rays that differ by {dd:.3g} (direction) and {do:.3g} (origin, relative)"
                )
    screen = valid = None
    if sp is not None:
        screen = per_pixel(sp, "screen_position")
        valid = screen[..., 0] != 0
        screen = torch.where(valid[..., None], screen * unit_m, torch.zeros_like(screen))
    views = TurntableViews(sil, K.expand(V, 3, 3).clone(), T, None, screen, valid, names)
    return views.to(device=device, dtype=dtype)


def read_capture_views(
    capture: str | os.PathLike,
    mattes: str | os.PathLike | Sequence[str | os.PathLike],
    *,
    camera: int = 0,
    positions: tuple[int, int] = (0, 1),
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
) -> TurntableViews:
    """The views of a turntable capture from its mattes: per view the surface stage's
    correspondences (:func:`torchrecon.surface.correspondences_from_capture`: the capture's
    camera and monitor, each view brought into the object frame by the turntable axis), the
    silhouette (the correspondences' ``object_mask``: the pixels whose ray the object deflects)
    and the camera of the correspondences (object frame).

    Args:
        capture: the capture folder (``capture.json``).
        mattes: a folder of matte ``.npz`` files or a list of them, each recording its view
            (``meta["view"]``: ``turntable_angle``, ``monitor_position``, as ``torchrecon matte``
            writes them); every view needs one matte at each of ``positions``.
        camera: the capture's camera that took the mattes.
        positions: the (near, far) monitor positions.
        dtype, device: of the views.

    Returns:
        :class:`TurntableViews` with ``V`` = the views the mattes cover (ascending), named
        ``view_003_45deg`` (index and angle).

    Raises:
        FormatError: no matte, a matte that does not record its view or names no view of the
            capture, a view without both positions (named).
    """
    from torchrecon.capture.format import CaptureManifest, view_angles
    from torchrecon.matting import Matte
    from torchrecon.surface import correspondences_from_capture

    root = Path(capture)
    man = CaptureManifest.load(root)
    angles = view_angles(man.frames) or [0.0]
    if isinstance(mattes, (str, os.PathLike)):
        files = sorted(Path(mattes).glob("*.npz"))
        where = f"mattes {mattes}"
    else:
        files = [Path(f) for f in mattes]
        where = "mattes"
    if not files:
        raise FormatError(f"{where}: expected matte .npz files (torchrecon matte), found none")
    by_view = {}
    for f in files:
        m = Matte.load(f)
        rec = (m.meta or {}).get("view") or {}
        a, pos = rec.get("turntable_angle"), rec.get("monitor_position")
        if a is None or pos is None:
            raise FormatError(
                f"{f}: expected a matte that records its view (turntable_angle, "
                f"monitor_position, as torchrecon matte writes them), found none"
            )
        err = [abs((float(a) - b + math.pi) % (2 * math.pi) - math.pi) for b in angles]
        v = min(range(len(angles)), key=err.__getitem__)
        if err[v] > math.radians(0.1):
            raise FormatError(
                f"{f}: the matte's view at {math.degrees(float(a)):.4g}deg is not a view of "
                f"capture {root}"
            )
        by_view[(v, int(pos))] = m
    views = sorted({v for v, _ in by_view})
    corr = correspondences_from_capture(
        man, by_view, views, camera=camera, positions=positions, dtype=dtype, device=device
    )
    names = [f"view_{v:03d}_{math.degrees(angles[v]):.4g}deg" for v in views]
    return TurntableViews.from_views(
        [c.object_mask for c in corr],
        torch.stack([c.camera.K[0] for c in corr]),
        torch.stack([c.camera.T_world_cam[0] for c in corr]),
        corr,
        names,
    )


__all__ = [
    "TurntableViews",
    "read_capture_views",
    "write_views_folder",
    "read_views_folder",
    "read_drt_h5",
    "FORMAT_NAME",
    "FORMAT_VERSION",
]
