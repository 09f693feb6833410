"""Screen points as the surface stage's input, with a check of their pixel conventions.

A user who brings screen points from elsewhere (another matting code, a renderer) gives, per
view, the monitor pixel ``(row, col)`` each camera pixel sees at the two monitor positions, the
monitor poses and the camera. The usual slips are a half-pixel shift (pixel centres at
``.5`` instead of integers: every incident ray moves by half a monitor pixel) and swapped
rows and columns (centimetres). Both show on the pixels that see the monitor directly: their
incident lines must be their own camera rays (through the camera centre). :func:`check_conventions` tries the slips
on those pixels and names the one that fits (:class:`ConventionCheck`).

The file (``.npz``, format ``torchrecon.ScreenPoints``, version 1; docs/formats.md) holds one
view: ``screen_points_near``, ``screen_points_far`` ``(H, W, 2)`` (row, col; NaN where none),
optional ``valid`` ``(H, W)`` or ``(2, H, W)``, the camera ``K (3, 3)``, ``T_world_cam (4, 4)``,
``image_size (2,)``, the monitor ``monitor_size_px (2,)`` (rows, cols), ``monitor_size_m (2,)``
(height, width), ``T_world_monitor_near``, ``T_world_monitor_far (4, 4)``, and optionally
``T_obj_world (4, 4)``, ``turntable_angle ()``, ``axis_point``, ``axis_dir (3,)``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import torch

from torchrecon.errors import CalibrationError, FormatError
from torchrecon.geometry.cameras import PinholeCamera
from torchrecon.surface.correspondences import RayCorrespondences, _pixel_to_world

FORMAT_NAME = "torchrecon.ScreenPoints"
FORMAT_VERSION = 1

#: the conventions tried: (name, row shift, column shift, rows and columns swapped)
SLIPS: tuple[tuple[str, float, float, bool], ...] = tuple(
    (
        ("as given" if (dr, dc, sw) == (0.0, 0.0, False) else
         " and ".join(
             [*(["rows and columns swapped"] if sw else []),
              *([f"rows shifted by {dr:+.1f} px"] if dr else []),
              *([f"columns shifted by {dc:+.1f} px"] if dc else [])]
         )),
        dr, dc, sw,
    )
    for sw in (False, True) for dr in (0.0, -0.5, 0.5) for dc in (0.0, -0.5, 0.5)
)  # fmt: skip


@dataclass
class ConventionCheck:
    """What :func:`check_conventions` found.

    Attributes:
        slip: the name of the convention that fits the direct pixels best (``"as given"`` when
            the input is right), e.g. ``"rows shifted by +0.5 px"``: the screen points should be
            corrected by it.
        row_shift, col_shift, swapped: that convention (add the shifts after the swap).
        distance_m: median distance (metres) of the direct pixels' screen points from their
            camera rays under it; ``distance_given_m`` as given.
        n_direct: how many pixels were used.
    """

    slip: str
    row_shift: float
    col_shift: float
    swapped: bool
    distance_m: float
    distance_given_m: float
    n_direct: int

    @property
    def ok(self) -> bool:
        return self.slip == "as given"

    def apply(self, sp: torch.Tensor) -> torch.Tensor:
        """Screen points ``(..., 2)`` corrected by the slip found."""
        out = sp.flip(-1) if self.swapped else sp
        return out + torch.tensor(
            [self.row_shift, self.col_shift], dtype=sp.dtype, device=sp.device
        )


def _ray_distance(
    sp0: torch.Tensor, sp1: torch.Tensor, monitor: Any, T0: torch.Tensor, T1: torch.Tensor,
    c: torch.Tensor, d: torch.Tensor,
) -> torch.Tensor:  # fmt: skip
    """``(N,)`` mean distance of the two screen points ``(N, 2)`` from the pixels' camera rays
    (centre ``c``, unit directions ``d (N, 3)``): 0 for a direct view of the monitor, whose
    incident line is the pixel's own ray through the camera centre."""
    out = 0.0
    for sp, T in ((sp0, T0), (sp1, T1)):
        rel = _pixel_to_world(monitor, sp, T) - c
        out = out + 0.5 * (rel - (rel * d).sum(-1, keepdim=True) * d).norm(dim=-1)
    return out


def check_conventions(
    screen_points_near: torch.Tensor,
    screen_points_far: torch.Tensor,
    camera: PinholeCamera,
    monitor: Any,
    T_world_monitor_near: torch.Tensor,
    T_world_monitor_far: torch.Tensor,
    valid: torch.Tensor | None = None,
    direct_share: float = 0.2,
) -> ConventionCheck:
    """Which pixel convention the screen points follow, from the pixels that see the monitor
    directly (their incident lines are their own camera rays, through the camera centre).

    Under each convention of :data:`SLIPS` every valid pixel's two screen points are placed on
    the monitor and their distance from the pixel's camera ray measured; the ``direct_share``
    of the pixels nearest their rays stand for the direct views (the background is a large
    share of any capture) and their median distance scores the convention. (The distance from
    the camera centre alone would miss a row/column swap on a rig whose camera faces the
    monitor's centre: the swap maps lines through the centre to lines through the centre.) The input is taken as given unless another convention brings that median below
    half of the given one and by more than a tenth of a monitor pixel.

    Args:
        screen_points_near, screen_points_far: ``(H, W, 2)`` monitor (row, col) per pixel.
        camera: the camera (batch 1) in the rig's world frame.
        monitor: ``n_rows, n_cols, width_m, height_m``.
        T_world_monitor_near, T_world_monitor_far: ``(4, 4)`` the two monitor poses.
        valid: ``(H, W)`` or ``(2, H, W)`` bool; ``None``: the finite screen points.
        direct_share: the share of the valid pixels taken as direct views.

    Returns:
        a :class:`ConventionCheck`.

    Raises:
        CalibrationError: fewer than 10 pixels with screen points at both positions.
    """
    sp0, sp1 = screen_points_near, screen_points_far
    v = torch.isfinite(sp0).all(-1) & torch.isfinite(sp1).all(-1)
    if valid is not None:
        vv = valid.to(device=sp0.device, dtype=torch.bool)
        v = v & (vv[0] & vv[1] if vv.dim() == 3 else vv)
    n = int(v.sum())
    if n < 10:
        raise CalibrationError(
            f"screen points: expected at least 10 pixels with screen points at both monitor "
            f"positions to check their conventions, found {n}"
        )
    dt = sp0.dtype
    T0 = torch.as_tensor(T_world_monitor_near).to(dtype=dt, device=sp0.device)
    T1 = torch.as_tensor(T_world_monitor_far).to(dtype=dt, device=sp0.device)
    cam = camera.to(dtype=dt, device=sp0.device)
    c = cam.centers[0]
    _, dirs = cam.pixel_rays()
    dirs = dirs.reshape(cam.height, cam.width, 3)[v]
    p0, p1 = sp0[v], sp1[v]
    k = max(1, int(direct_share * n))
    scores = []
    for name, dr, dc, sw in SLIPS:
        shift = torch.tensor([dr, dc], dtype=dt, device=sp0.device)
        q0 = (p0.flip(-1) if sw else p0) + shift
        q1 = (p1.flip(-1) if sw else p1) + shift
        d = _ray_distance(q0, q1, monitor, T0, T1, c, dirs)
        near = torch.topk(d, k, largest=False).values
        scores.append((float(near.median()), name, dr, dc, sw))
    given = scores[0][0]
    best = min(scores, key=lambda s: s[0])
    pitch = max(monitor.width_m / monitor.n_cols, monitor.height_m / monitor.n_rows)
    if not (best[0] < 0.5 * given and given - best[0] > 0.1 * pitch):
        best = scores[0]
    return ConventionCheck(best[1], best[2], best[3], best[4], best[0], given, k)


def save_screen_points(
    path: str | os.PathLike,
    screen_points_near: torch.Tensor,
    screen_points_far: torch.Tensor,
    camera: PinholeCamera,
    monitor: Any,
    T_world_monitor_near: torch.Tensor,
    T_world_monitor_far: torch.Tensor,
    valid: torch.Tensor | None = None,
    T_obj_world: torch.Tensor | None = None,
    turntable_angle: float = 0.0,
    axis_point: torch.Tensor | None = None,
    axis_dir: torch.Tensor | None = None,
) -> Path:
    """Write one view's screen points as a ``torchrecon.ScreenPoints`` file (atomically)."""
    from torchrecon.fileio import atomic_save_npz

    def a(x: Any) -> np.ndarray:
        return np.asarray(torch.as_tensor(x).detach().cpu().numpy(), dtype=np.float64)

    arrays = {
        "format": np.array(FORMAT_NAME), "version": np.array(FORMAT_VERSION),
        "screen_points_near": a(screen_points_near), "screen_points_far": a(screen_points_far),
        "K": a(camera.K[0]), "T_world_cam": a(camera.T_world_cam[0]),
        "image_size": np.array([camera.height, camera.width]),
        "monitor_size_px": np.array([monitor.n_rows, monitor.n_cols]),
        "monitor_size_m": np.array([monitor.height_m, monitor.width_m], dtype=np.float64),
        "T_world_monitor_near": a(T_world_monitor_near),
        "T_world_monitor_far": a(T_world_monitor_far),
        "turntable_angle": np.array(float(turntable_angle)),
    }  # fmt: skip
    if valid is not None:
        arrays["valid"] = torch.as_tensor(valid).cpu().numpy().astype(np.uint8)
    for k, x in (("T_obj_world", T_obj_world), ("axis_point", axis_point), ("axis_dir", axis_dir)):
        if x is not None:
            arrays[k] = a(x)
    p = Path(path)
    atomic_save_npz(p, **arrays)
    return p


def load_screen_points(
    path: str | os.PathLike, dtype: torch.dtype = torch.float64, check: bool = True
) -> tuple[RayCorrespondences, ConventionCheck]:
    """One view's :class:`RayCorrespondences` from a ``torchrecon.ScreenPoints`` file, and the
    convention check of its screen points.

    Raises:
        FormatError: not such a file, a field missing or of the wrong shape, NaN in the camera
            or the poses; with ``check``, a convention slip (naming it and the fix).
    """
    p = Path(path)
    if not p.is_file():
        raise FormatError(f"{p}: no such screen-points file")
    try:
        z = np.load(p, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise FormatError(
            f"{p}: expected a {FORMAT_NAME} .npz file, found unreadable data ({e})"
        ) from None
    with z:
        if "format" not in z or str(z["format"]) != FORMAT_NAME:
            raise FormatError(f"{p}: expected format {FORMAT_NAME}, found {z.get('format')}")
        if int(z["version"]) != FORMAT_VERSION:
            raise FormatError(f"{p}: expected version {FORMAT_VERSION}, found {int(z['version'])}")
        need = ("screen_points_near", "screen_points_far", "K", "T_world_cam", "image_size",
                "monitor_size_px", "monitor_size_m", "T_world_monitor_near", "T_world_monitor_far")  # fmt: skip
        miss = [k for k in need if k not in z]
        if miss:
            raise FormatError(f"{p}: expected the fields {', '.join(miss)}, found none")
        d = {k: z[k] for k in z.files}
    H, W = (int(x) for x in d["image_size"])
    shapes = {"screen_points_near": (H, W, 2), "screen_points_far": (H, W, 2), "K": (3, 3),
              "T_world_cam": (4, 4), "T_world_monitor_near": (4, 4), "T_world_monitor_far": (4, 4)}  # fmt: skip
    for k, s in shapes.items():
        if tuple(d[k].shape) != s:
            raise FormatError(f"{p}: {k}: expected shape {s}, found {tuple(d[k].shape)}")
    for k in ("K", "T_world_cam", "T_world_monitor_near", "T_world_monitor_far", "T_obj_world"):
        if k in d and not np.isfinite(d[k]).all():
            raise FormatError(f"{p}: {k}: expected finite values, found NaN or Inf")

    def t(k: str) -> torch.Tensor:
        return torch.as_tensor(np.asarray(d[k], dtype=np.float64)).to(dtype)

    cam = PinholeCamera(t("K"), t("T_world_cam"), W, H)
    rows, cols = (int(x) for x in d["monitor_size_px"])
    hm, wm = (float(x) for x in d["monitor_size_m"])
    mon = SimpleNamespace(n_rows=rows, n_cols=cols, height_m=hm, width_m=wm)
    valid = torch.as_tensor(d["valid"]).bool() if "valid" in d else None
    sp0, sp1 = t("screen_points_near"), t("screen_points_far")
    chk = check_conventions(
        sp0, sp1, cam, mon, t("T_world_monitor_near"), t("T_world_monitor_far"), valid
    )
    if check and not chk.ok:
        raise FormatError(
            f"{p}: screen points: the pixels that see the monitor directly fit the convention "
            f"'{chk.slip}' (their screen points lie {1e3 * chk.distance_m:.3g} mm from their camera "
            f"rays against {1e3 * chk.distance_given_m:.3g} mm as given): correct the "
            f"screen points by it (or pass --no-convention-check)"
        )
    corr = RayCorrespondences.from_screen_points(
        sp0, sp1, cam, mon, t("T_world_monitor_near"), t("T_world_monitor_far"), valid=valid,
        T_obj_world=t("T_obj_world") if "T_obj_world" in d else None,
        turntable_angle=float(d.get("turntable_angle", 0.0)),
        axis_point=t("axis_point") if "axis_point" in d else None,
        axis_dir=t("axis_dir") if "axis_dir" in d else None,
    )  # fmt: skip
    return corr, chk


__all__ = [
    "ConventionCheck",
    "SLIPS",
    "check_conventions",
    "load_screen_points",
    "save_screen_points",
    "FORMAT_NAME",
    "FORMAT_VERSION",
]
