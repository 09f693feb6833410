"""Ray-ray correspondences: for every camera pixel, the exit ray and the incident ray.

The light that reaches camera pixel ``i`` leaves the monitor along the *incident ray*
``(in_point, in_dir)``, refracts at the object's back surface, crosses it, refracts again at the
front surface and travels along the *exit ray* to the camera centre. The camera gives the exit
ray (``exit_origin`` = the camera centre, ``exit_dir`` = the pixel ray, pointing into the
scene); the two screen points of the pixel, measured with the monitor at two known positions,
give the incident ray.

All quantities are in the **object frame**: the world frame with the turntable at angle 0. A
view taken with the object turned by ``a`` is expressed there by moving the camera and the
monitor by the inverse turn (``T_obj_world``), so the front and the back views share one frame.

On disk (``save``/``load``): one ``.npz`` file, format ``torchrecon.RayCorrespondences``
version 1, documented field by field in docs/surface.md.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from torchrecon.config import check_header
from torchrecon.errors import CalibrationError, FormatError, ShapeError
from torchrecon.fileio import atomic_save_npz
from torchrecon.geometry.cameras import PinholeCamera
from torchrecon.shape_check import check_shape
from torchrecon.tensor_dataclass import TensorDataclass

FORMAT_NAME = "torchrecon.RayCorrespondences"
FORMAT_VERSION = 1


def _fill_holes(mask: torch.Tensor, max_area: int) -> torch.Tensor:
    """Fill holes (background components not touching the border) of area <= ``max_area``."""
    from skimage.morphology import remove_small_holes

    m = mask.detach().cpu().numpy().astype(bool)
    if not m.any():
        return mask
    filled = remove_small_holes(m, max_size=max_area)
    return torch.as_tensor(filled, device=mask.device)


def _grow_rim(obj: torch.Tensor, direct: torch.Tensor) -> torch.Tensor:
    """Add the object's rim to a silhouette found from bent rays: pixels next to the object whose
    light never reached the monitor (no screen point, total internal reflection) are object too.
    The silhouette grows into every pixel that is not a direct view of the monitor, by at most a
    quarter of the object's equivalent radius (a dark rim is never thicker; growth also stops at
    direct-view pixels, the background)."""
    area = int(obj.sum())
    if area == 0:
        return obj
    steps = max(1, int(math.ceil(0.25 * math.sqrt(area / math.pi))))
    free = ~direct
    cur = obj
    for _ in range(steps):
        grown = F.max_pool2d(cur[None, None].float(), 3, stride=1, padding=1)[0, 0] > 0.5
        nxt = cur | (grown & free)
        if bool((nxt == cur).all()):
            break
        cur = nxt
    return cur


@dataclass
class RayCorrespondences(TensorDataclass):
    """Per-pixel ray-ray correspondences of one view (one camera, one turntable angle).

    A :class:`~torchrecon.tensor_dataclass.TensorDataclass` with batch shape ``(H, W)``:
    ``.to``, ``.detach`` and ``.replace`` come from the fields (the camera and the axis are
    moved, not indexed). Pixel subsets are taken with :meth:`subsample`, which keeps the camera
    consistent with the grid.

    Attributes:
        camera: the view's :class:`PinholeCamera` (batch 1) in the object frame; image ``H x W``.
        in_point: ``(H, W, 3)`` a point of the incident ray (the screen point at the monitor
            position nearer to the object), object frame, metres.
        in_dir: ``(H, W, 3)`` unit direction in which the light travels along the incident ray
            (from the monitor toward the object).
        valid: ``(H, W)`` bool: the pixel has a usable correspondence.
        object_mask: ``(H, W)`` bool: the pixel sees the object (silhouette); ``valid`` is a
            subset. Used for the initialisation.
        turntable_angle: the turn of the object in this view (radians), for the record.
        axis_point, axis_dir: ``(3,)`` the turntable axis in the object frame, or ``None``.
        counts: how many pixels were masked and why (``{"nan": 3, "short_baseline": 0, ...}``).
    """

    camera: PinholeCamera
    in_point: torch.Tensor
    in_dir: torch.Tensor
    valid: torch.Tensor
    object_mask: torch.Tensor
    turntable_angle: float = 0.0
    axis_point: torch.Tensor | None = None
    axis_dir: torch.Tensor | None = None
    counts: dict[str, int] = field(default_factory=dict)

    _event_dims = {"in_point": 1, "in_dir": 1}
    _unbatched = ("camera", "axis_point", "axis_dir")

    def __post_init__(self) -> None:
        if not isinstance(self.camera, PinholeCamera) or self.camera.batch_size != 1:
            raise ShapeError("camera: expected a PinholeCamera with batch size 1")
        H, W = self.camera.height, self.camera.width
        dims = {"H": H, "W": W}
        check_shape(self.in_point, "H W 3", "RayCorrespondences.in_point", dims=dims)
        check_shape(self.in_dir, "H W 3", "RayCorrespondences.in_dir", dims=dims)
        check_shape(self.valid, "H W", "RayCorrespondences.valid", dims=dims)
        check_shape(self.object_mask, "H W", "RayCorrespondences.object_mask", dims=dims)
        if self.valid.dtype != torch.bool or self.object_mask.dtype != torch.bool:
            raise ShapeError("RayCorrespondences: expected bool valid and object_mask")
        finite = torch.isfinite(self.in_point).all(-1) & torch.isfinite(self.in_dir).all(-1)
        n_bad = int((self.valid & ~finite).sum())
        if n_bad:
            self.counts["nan"] = self.counts.get("nan", 0) + n_bad
        self.valid = self.valid & finite
        zero = torch.zeros_like(self.in_point)
        self.in_point = torch.where(self.valid[..., None], self.in_point, zero)
        self.in_dir = torch.where(self.valid[..., None], self.in_dir, zero)
        self.object_mask = self.object_mask | self.valid
        super().__post_init__()

    # ------------------------------------------------------------------ derived
    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)`` the image size (the batch shape of the per-pixel fields)."""
        return self.camera.height, self.camera.width

    @property
    def exit_origin(self) -> torch.Tensor:
        """``(H, W, 3)`` the camera centre (where the exit rays end), object frame."""
        H, W = self.shape
        return self.camera.centers[0].expand(H, W, 3)

    @property
    def exit_dir(self) -> torch.Tensor:
        """``(H, W, 3)`` unit pixel-ray directions from the camera into the scene (the light
        travels along ``-exit_dir``)."""
        _, d = self.camera.pixel_rays()
        return d[0, :, :, 0]

    @property
    def n_valid(self) -> int:
        return int(self.valid.sum())

    def subsample(self, stride: int) -> RayCorrespondences:
        """Every ``stride``-th pixel in both directions (exact, no averaging): pixel ``(u, v)``
        of the result is pixel ``(stride u, stride v)`` here; ``K`` is scaled to match."""
        if stride == 1:
            return self
        K = self.camera.K.clone()
        K[:, :2, :] = K[:, :2, :] / stride
        H, W = self.shape
        h, w = (H + stride - 1) // stride, (W + stride - 1) // stride
        cam = PinholeCamera(K, self.camera.T_world_cam, w, h)
        s = slice(None, None, stride)
        return RayCorrespondences(
            cam,
            self.in_point[s, s],
            self.in_dir[s, s],
            self.valid[s, s],
            self.object_mask[s, s],
            self.turntable_angle,
            self.axis_point,
            self.axis_dir,
            {},
        )

    def crop(self, y0: int, y1: int, x0: int, x1: int) -> RayCorrespondences:
        """Rows ``y0:y1`` and columns ``x0:x1`` (exact): pixel ``(u, v)`` of the result is pixel
        ``(x0 + u, y0 + v)`` here; the principal point is shifted to match. Counts are dropped
        (they describe the whole image)."""
        H, W = self.shape
        if not (0 <= y0 < y1 <= H and 0 <= x0 < x1 <= W):
            raise ShapeError(
                f"crop: expected 0 <= y0 < y1 <= {H} and 0 <= x0 < x1 <= {W}, found "
                f"rows {y0}:{y1}, columns {x0}:{x1}"
            )
        if (y0, y1, x0, x1) == (0, H, 0, W):
            return self
        K = self.camera.K.clone()
        K[:, 0, 2] = K[:, 0, 2] - x0
        K[:, 1, 2] = K[:, 1, 2] - y0
        cam = PinholeCamera(K, self.camera.T_world_cam, x1 - x0, y1 - y0)
        r, c = slice(y0, y1), slice(x0, x1)
        return RayCorrespondences(
            cam,
            self.in_point[r, c],
            self.in_dir[r, c],
            self.valid[r, c],
            self.object_mask[r, c],
            self.turntable_angle,
            self.axis_point,
            self.axis_dir,
            {},
        )

    def smoothed(
        self, window: int = 5, degree: int = 2, edge_window: int | None = None
    ) -> RayCorrespondences:
        """The incident rays denoised by masked local polynomial regression
        (:func:`~torchrecon.surface.denoise.local_polynomial_fit` of ``in_point`` and ``in_dir``
        over the valid pixels of each ``window x window`` neighbourhood; directions renormalised).
        With ``edge_window`` (odd, below ``window``), the window shrinks near the valid region's
        edge, down to ``edge_window`` (:func:`~torchrecon.surface.denoise.edge_adaptive_fit`).
        Masks, camera and counts are unchanged; ``window <= 1`` returns ``self``."""
        if window <= 1:
            return self
        from torchrecon.surface.denoise import edge_adaptive_fit, local_polynomial_fit

        v = self.valid
        if edge_window is not None and edge_window < window:
            p = edge_adaptive_fit(self.in_point, v, window, edge_window, degree)
            d = edge_adaptive_fit(self.in_dir, v, window, edge_window, degree)
            d = d / d.norm(dim=-1, keepdim=True).clamp_min(1e-12)
            return self.replace(in_point=p, in_dir=d, counts=dict(self.counts))
        p = local_polynomial_fit(self.in_point, v, window, degree)
        d = local_polynomial_fit(self.in_dir, v, window, degree)
        d = d / d.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        return self.replace(in_point=p, in_dir=d, counts=dict(self.counts))

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_screen_points(
        cls,
        screen_points_near: torch.Tensor,
        screen_points_far: torch.Tensor,
        camera: PinholeCamera,
        monitor: Any,
        T_world_monitor_near: torch.Tensor,
        T_world_monitor_far: torch.Tensor,
        valid: torch.Tensor | None = None,
        object_mask: torch.Tensor | None = None,
        T_obj_world: torch.Tensor | None = None,
        turntable_angle: float = 0.0,
        axis_point: torch.Tensor | None = None,
        axis_dir: torch.Tensor | None = None,
        min_baseline: float = 1e-3,
        direct_tol: float | None = None,
        max_gap: float | None = None,
    ) -> RayCorrespondences:
        """Incident rays from the screen points of one view at two monitor positions.

        Args:
            screen_points_near, screen_points_far: ``(H, W, 2)`` monitor (row, col) seen by each
                pixel at the two monitor positions (pixel centres at integers; NaN = none).
            camera: the camera (batch 1) in the WORLD frame of the rig.
            monitor: anything with ``n_rows, n_cols, width_m, height_m`` (the virtual lab's
                ``Monitor``, the capture's ``MonitorCalib``). Monitor frame: origin at the screen
                centre, +x along columns, +y along rows, +z away from the viewer.
            T_world_monitor_near, T_world_monitor_far: ``(4, 4)`` monitor poses of the two
                positions.
            valid: ``(H, W)`` or ``(2, H, W)`` bool (e.g. from the mattes); ``None``: all finite.
            object_mask: ``(H, W)`` bool silhouette; ``None``: pixels whose incident ray misses
                the camera centre by more than ``direct_tol`` (the object bent it), holes filled,
                grown by the adjoining pixels without a screen point (the dark rim).
            T_obj_world: ``(4, 4)`` world-to-object transform (the inverse of the turntable's
                object transform at this view's angle); ``None``: identity.
            min_baseline: shortest distance (metres) between a pixel's two screen points that
                still fixes a direction; shorter ones are masked (``short_baseline``), and if
                the two monitor poses are closer than this a :class:`CalibrationError` is raised.
            direct_tol: distance (metres) from the camera centre under which an incident ray
                counts as a direct view of the monitor; default 3 monitor pixels scaled by the
                extrapolation from the monitor to the camera.
            max_gap: largest distance (metres) between the incident and exit lines; pixels with
                a larger gap are masked (``ray_gap``: their rays never meet, e.g. a wrong
                calibration). Default: a quarter of the camera-to-monitor distance.

        Returns:
            the view's :class:`RayCorrespondences` in the object frame.
        """
        H, W = camera.height, camera.width
        dims = {"H": H, "W": W}
        T0, T1, shift = _check_screen_inputs(
            screen_points_near, screen_points_far, dims, monitor,
            T_world_monitor_near, T_world_monitor_far, min_baseline,
        )  # fmt: skip
        dt, dev = screen_points_near.dtype, screen_points_near.device
        counts: dict[str, int] = {"pixels": H * W}
        v = _input_mask(valid, screen_points_near, screen_points_far, dims, counts)
        sp0 = torch.where(v[..., None], screen_points_near, torch.zeros_like(screen_points_near))
        sp1 = torch.where(v[..., None], screen_points_far, torch.zeros_like(screen_points_far))
        cam, q0, q1 = _to_object_frame(
            camera.to(dtype=dt, device=dev),
            _pixel_to_world(monitor, sp0, T0),
            _pixel_to_world(monitor, sp1, T1),
            T_obj_world,
        )
        near, d_in, base = _incident_lines(q0, q1, cam.centers[0])
        short = v & (base < min_baseline)
        counts["short_baseline"] = int(short.sum())
        v = v & ~short
        # distance of the camera centre from the incident line
        rel = cam.centers[0] - near
        dist_c = (rel - (rel * d_in).sum(-1, keepdim=True) * d_in).norm(dim=-1)
        L = float((T0[:3, 3] - camera.centers[0].to(T0)).norm())
        if direct_tol is None:
            pitch = max(monitor.width_m / monitor.n_cols, monitor.height_m / monitor.n_rows)
            direct_tol = 3.0 * pitch * max(1.0, L / max(shift, min_baseline))
        if object_mask is None:
            obj = _silhouette(v & (dist_c > direct_tol), v, H * W)
        else:
            check_shape(object_mask, "H W", "object_mask", dims=dims)
            obj = object_mask.to(device=dev, dtype=torch.bool)
        gap = _line_gap(rel, d_in, cam, dist_c)
        far_gap = v & obj & (gap > (0.25 * L if max_gap is None else max_gap))
        counts["ray_gap"] = int(far_gap.sum())
        v = v & ~far_gap
        counts["direct"] = int((v & ~obj).sum())
        v = v & obj
        counts["valid"] = int(v.sum())
        counts["object"] = int(obj.sum())
        axp = None if axis_point is None else torch.as_tensor(axis_point).to(dtype=dt, device=dev)
        axd = None if axis_dir is None else torch.as_tensor(axis_dir).to(dtype=dt, device=dev)
        return cls(cam, near, d_in, v, obj, float(turntable_angle), axp, axd, counts)

    @classmethod
    def from_mattes(
        cls,
        matte_near: Any,
        matte_far: Any,
        camera: PinholeCamera,
        monitor: Any,
        T_world_monitor_near: torch.Tensor,
        T_world_monitor_far: torch.Tensor,
        channel: int | None = None,
        **kwargs: Any,
    ) -> RayCorrespondences:
        """Correspondences from two mattes (one per monitor position) of one view.

        Each matte needs ``screen_points() -> (H, W, C, 2)`` and a ``valid`` mask ``(H, W)`` or
        ``(H, W, C)``; the screen points are averaged over the channels (or one ``channel``
        is taken). Other arguments as :meth:`from_screen_points`.
        """
        sps, vals = [], []
        for m in (matte_near, matte_far):
            sp = m.screen_points()
            check_shape(sp, "H W C 2", "matte.screen_points()")
            sp = sp.mean(dim=2) if channel is None else sp[:, :, channel]
            val = getattr(m, "valid", None)
            if val is None:
                val = torch.isfinite(sp).all(-1)
            elif val.dim() == 3:
                val = val.all(-1) if channel is None else val[..., channel]
            sps.append(sp)
            vals.append(val.to(torch.bool))
        return cls.from_screen_points(
            sps[0],
            sps[1],
            camera,
            monitor,
            T_world_monitor_near,
            T_world_monitor_far,
            valid=torch.stack(vals),
            **kwargs,
        )

    @classmethod
    def from_traces(
        cls,
        trace_near: Any,
        trace_far: Any,
        T_obj_world: torch.Tensor | None = None,
        exact: bool = False,
        turntable_angle: float = 0.0,
        axis_point: torch.Tensor | None = None,
        axis_dir: torch.Tensor | None = None,
        **kwargs: Any,
    ) -> RayCorrespondences:
        """Correspondences from the virtual lab (two ``TraceResult`` of one camera and angle).

        ``exact=False``: through the traces' ``screen_points()`` (weight-averaged over the
        pixel footprint, as a matte would measure them), exactly like real data.
        ``exact=True``: from the centre ray's ground truth (``back_point`` and ``-monitor_dir``
        give the incident ray exactly), valid where the centre ray crossed two interfaces
        without total internal reflection.
        """
        cam = trace_near.camera
        if exact:
            ok = trace_near.hit & (trace_near.n_interfaces == 2) & ~trace_near.tir
            p = trace_near.back_point
            d = -trace_near.monitor_dir
            dt = p.dtype
            cam = cam.to(dtype=dt, device=p.device)
            if T_obj_world is not None:
                To = torch.as_tensor(T_obj_world).to(p)
                p = p @ To[:3, :3].T + To[:3, 3]
                d = d @ To[:3, :3].T
                cam = PinholeCamera(cam.K, To @ cam.T_world_cam, cam.width, cam.height)
            counts = {
                "pixels": ok.numel(),
                "valid": int(ok.sum()),
                "object": int(trace_near.hit.sum()),
            }
            return cls(
                cam, p, d, ok.clone(), trace_near.hit.clone(), float(turntable_angle),
                axis_point, axis_dir, counts,
            )  # fmt: skip
        sp0 = trace_near.screen_points().mean(dim=2)
        sp1 = trace_far.screen_points().mean(dim=2)
        v0 = (trace_near.rho() > 0).all(-1) & trace_near.on_monitor.all(-1).all(-1)
        v1 = (trace_far.rho() > 0).all(-1) & trace_far.on_monitor.all(-1).all(-1)
        mon0, mon1 = trace_near.monitor, trace_far.monitor
        return cls.from_screen_points(
            sp0,
            sp1,
            cam.to(dtype=sp0.dtype, device=sp0.device),
            mon0,
            mon0.T_world_monitor,
            mon1.T_world_monitor,
            valid=torch.stack([v0, v1]),
            object_mask=trace_near.object_mask >= 1.0,
            T_obj_world=T_obj_world,
            turntable_angle=turntable_angle,
            axis_point=axis_point,
            axis_dir=axis_dir,
            **kwargs,
        )

    # ------------------------------------------------------------------ files
    def save(self, path: str | os.PathLike) -> None:
        """Write one ``.npz`` (format version 1, see docs/surface.md), atomically."""

        def a(x: torch.Tensor) -> np.ndarray:
            return x.detach().cpu().numpy()

        nan3 = np.full(3, np.nan)
        atomic_save_npz(
            path,
            format=np.array(FORMAT_NAME),
            version=np.array(FORMAT_VERSION),
            K=a(self.camera.K[0]).astype(np.float64),
            T_world_cam=a(self.camera.T_world_cam[0]).astype(np.float64),
            image_size=np.array([self.camera.height, self.camera.width], dtype=np.int64),
            exit_origin=a(self.exit_origin).astype(np.float64),
            exit_dir=a(self.exit_dir).astype(np.float64),
            in_point=a(self.in_point).astype(np.float64),
            in_dir=a(self.in_dir).astype(np.float64),
            valid=a(self.valid).astype(np.uint8),
            object_mask=a(self.object_mask).astype(np.uint8),
            turntable_angle=np.array(self.turntable_angle, dtype=np.float64),
            axis_point=nan3 if self.axis_point is None else a(self.axis_point).astype(np.float64),
            axis_dir=nan3 if self.axis_dir is None else a(self.axis_dir).astype(np.float64),
            counts=np.array(json.dumps(self.counts)),
        )

    @classmethod
    def load(
        cls, path: str | os.PathLike, dtype: torch.dtype = torch.float64, device=None
    ) -> RayCorrespondences:
        """Read a file written by :meth:`save` (or by another tool following docs/surface.md)."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such correspondence file")
        try:
            z = np.load(path, allow_pickle=False)
        except Exception as e:  # noqa: BLE001 - any unreadable file is a format error
            raise FormatError(f"{path}: expected an .npz correspondence file, found {e}") from e
        need = (
            "format",
            "version",
            "K",
            "T_world_cam",
            "image_size",
            "in_point",
            "in_dir",
            "valid",
        )
        for k in need:
            if k not in z.files:
                raise FormatError(f"{path}: missing field {k!r} (format {FORMAT_NAME})")
        header = {"format": str(z["format"]), "version": int(z["version"])}
        check_header(header, FORMAT_NAME, FORMAT_VERSION, str(path), "correspondence file")
        H, W = (int(x) for x in z["image_size"])

        def t(k: str) -> torch.Tensor:
            return torch.as_tensor(z[k]).to(dtype=dtype, device=device)

        for k, shp in (("in_point", (H, W, 3)), ("in_dir", (H, W, 3)), ("valid", (H, W)), ("K", (3, 3)), ("T_world_cam", (4, 4))):  # fmt: skip
            if tuple(z[k].shape) != shp:
                raise FormatError(
                    f"{path}: field {k!r}: expected shape {shp}, found {tuple(z[k].shape)}"
                )
        cam = PinholeCamera(t("K"), t("T_world_cam"), W, H)
        valid = torch.as_tensor(z["valid"] != 0, device=device)
        obj = (
            torch.as_tensor(z["object_mask"] != 0, device=device)
            if "object_mask" in z.files
            else valid.clone()
        )
        axp = t("axis_point") if "axis_point" in z.files else None
        axd = t("axis_dir") if "axis_dir" in z.files else None
        if axp is not None and not bool(torch.isfinite(axp).all()):
            axp = None
        if axd is not None and not bool(torch.isfinite(axd).all()):
            axd = None
        d = t("in_dir")
        n = d.norm(dim=-1)
        bad = valid & ((n - 1).abs() > 1e-3)
        if bool(bad.any()):
            raise FormatError(
                f"{path}: field 'in_dir': expected unit vectors where valid, found {int(bad.sum())} others"
            )
        counts = json.loads(str(z["counts"])) if "counts" in z.files else {}
        angle = float(z["turntable_angle"]) if "turntable_angle" in z.files else 0.0
        return cls(cam, t("in_point"), d, valid, obj, angle, axp, axd, counts)


# ---------------------------------------------------------------------------- from_screen_points
def _check_screen_inputs(
    sp_near: torch.Tensor,
    sp_far: torch.Tensor,
    dims: dict[str, int],
    monitor: Any,
    T_world_monitor_near: torch.Tensor,
    T_world_monitor_far: torch.Tensor,
    min_baseline: float,
) -> tuple[torch.Tensor, torch.Tensor, float]:
    """The screen points' shapes, the monitor's attributes and the two monitor poses checked;
    returns the poses ``(4, 4)`` in the screen points' dtype and the shift between them."""
    check_shape(sp_near, "H W 2", "screen_points_near", dims=dims)
    check_shape(sp_far, "H W 2", "screen_points_far", dims=dims)
    for name in ("n_rows", "n_cols", "width_m", "height_m"):
        if not hasattr(monitor, name):
            raise ShapeError(f"monitor: expected an object with {name}, found {monitor!r}")
    if not sp_near.is_floating_point():
        raise ShapeError(f"screen_points_near: expected a float tensor, found {sp_near.dtype}")
    dt, dev = sp_near.dtype, sp_near.device
    T0 = torch.as_tensor(T_world_monitor_near).to(dtype=dt, device=dev)
    T1 = torch.as_tensor(T_world_monitor_far).to(dtype=dt, device=dev)
    check_shape(T0, "4 4", "T_world_monitor_near")
    check_shape(T1, "4 4", "T_world_monitor_far")
    shift = float((T1[:3, 3] - T0[:3, 3]).norm())
    rot = float((T1[:3, :3] - T0[:3, :3]).abs().max())
    if shift < min_baseline and rot < 1e-3:
        raise CalibrationError(
            f"monitor positions: expected two poses at least {min_baseline} m apart to "
            f"triangulate the incident rays, found {shift:.3g} m"
        )
    return T0, T1, shift


def _input_mask(
    valid: torch.Tensor | None,
    sp_near: torch.Tensor,
    sp_far: torch.Tensor,
    dims: dict[str, int],
    counts: dict[str, int],
) -> torch.Tensor:
    """``(H, W)`` the pixels with a screen point at both positions (``valid`` ``(H, W)`` or
    ``(2, H, W)``, and finite); counts ``no_screen_point`` and ``nan``."""
    dev = sp_near.device
    if valid is None:
        v = torch.ones(dims["H"], dims["W"], dtype=torch.bool, device=dev)
    else:
        if valid.dim() == 3:
            check_shape(valid, "2 H W", "valid", dims=dims)
            v = valid[0] & valid[1]
        else:
            check_shape(valid, "H W", "valid", dims=dims)
            v = valid
        v = v.to(device=dev, dtype=torch.bool)
    counts["no_screen_point"] = int((~v).sum())
    finite = torch.isfinite(sp_near).all(-1) & torch.isfinite(sp_far).all(-1)
    counts["nan"] = int((v & ~finite).sum())
    return v & finite


def _to_object_frame(
    cam: PinholeCamera, q0: torch.Tensor, q1: torch.Tensor, T_obj_world: torch.Tensor | None
) -> tuple[PinholeCamera, torch.Tensor, torch.Tensor]:
    """The camera and the screen points ``(H, W, 3)`` moved by ``T_obj_world`` (None: as is)."""
    if T_obj_world is None:
        return cam, q0, q1
    To = torch.as_tensor(T_obj_world).to(dtype=q0.dtype, device=q0.device)
    check_shape(To, "4 4", "T_obj_world")
    q0 = q0 @ To[:3, :3].T + To[:3, 3]
    q1 = q1 @ To[:3, :3].T + To[:3, 3]
    return PinholeCamera(cam.K, To @ cam.T_world_cam, cam.width, cam.height), q0, q1


def _incident_lines(
    q0: torch.Tensor, q1: torch.Tensor, c: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The incident rays through the two screen points ``(H, W, 3)``: the light travels from the
    far point (from the camera centre ``c``) to the near one, then on to the object. Returns the
    near points, the unit directions and the baselines ``(H, W)``."""
    far_is_1 = (q1 - c).norm(dim=-1) >= (q0 - c).norm(dim=-1)
    near = torch.where(far_is_1[..., None], q0, q1)
    far = torch.where(far_is_1[..., None], q1, q0)
    diff = near - far
    base = diff.norm(dim=-1)
    d_in = diff / base.clamp_min(torch.finfo(diff.dtype).tiny).unsqueeze(-1)
    return near, d_in, base


def _silhouette(bent: torch.Tensor, v: torch.Tensor, n_pixels: int) -> torch.Tensor:
    """The object mask from the pixels whose rays the object bent: holes filled, the dark rim
    grown in (see :func:`_grow_rim`)."""
    obj = _fill_holes(bent, max(1, n_pixels // 50))
    return _grow_rim(obj, v & ~obj)


def _line_gap(
    rel: torch.Tensor, d_in: torch.Tensor, cam: PinholeCamera, dist_c: torch.Tensor
) -> torch.Tensor:
    """``(H, W)`` distance between each incident line and the pixel's exit line (its ray);
    ``rel`` is the camera centre minus the near points, ``dist_c`` the centre's distance from
    the incident line (the gap of parallel lines)."""
    _, d_exit = cam.pixel_rays()
    d_exit = d_exit[0, :, :, 0]
    nrm = torch.linalg.cross(d_in, d_exit)
    nn = nrm.norm(dim=-1)
    return torch.where(nn > 1e-9, (rel * nrm).sum(-1).abs() / nn.clamp_min(1e-12), dist_c)


def _pixel_to_world(monitor: Any, rc: torch.Tensor, T_world_monitor: torch.Tensor) -> torch.Tensor:
    """World points ``(*, 3)`` of monitor coordinates ``rc (*, 2)`` (row, col) at a pose."""
    pr, pc = monitor.height_m / monitor.n_rows, monitor.width_m / monitor.n_cols
    x = (rc[..., 1] - (monitor.n_cols - 1) / 2.0) * pc
    y = (rc[..., 0] - (monitor.n_rows - 1) / 2.0) * pr
    p = torch.stack([x, y, torch.zeros_like(x)], -1)
    T = T_world_monitor.to(rc)
    return p @ T[:3, :3].T + T[:3, 3]


__all__ = ["RayCorrespondences", "FORMAT_NAME", "FORMAT_VERSION"]
