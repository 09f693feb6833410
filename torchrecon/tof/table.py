"""The table a ToF view looks at: its plane, its extent in the image, and what lies beyond it.

A robot sees the table it works on as the dominant plane of the lower part of its view; past the
table's far edge it sees the floor (through the extended table plane, far behind it) or a wall.
A glass standing on the table reports, through itself, the table *behind* it (the ToF "shadow"):
its measured points lie on the table plane (a few mm to 2 cm behind it, from the glass's optical
path and from multipath). That gives three physical tests, each resting on one measurement:

- **beyond the table** (the measured points and the table plane): a pixel is beyond the table when
  it lies outside the image region the table occupies (the convex hull of the plane's inliers --
  a planar table top, seen from one point, is a convex region of the image) or when its measured
  point lies more than ``beyond_depth`` behind the plane (the floor seen past the table's edge);
  a candidate mostly beyond the table is background, never a detection;
- **standing on the table** (the height of the measured points above the plane): pixels more than
  ``object_height`` above it see an object's own surface, not a shadow; a dark region made of a
  shadow and a touching dark opaque object (a thermos behind a glass) is split there;
- **the same table in both views** (the pose and both planes): the robot motion must carry view
  2's table plane onto view 1's; otherwise the pose is wrong and nothing can be matched.

:func:`fit_table` finds the plane by RANSAC (seeded; hypotheses drawn from the lower half of the
image, where a robot sees its table) and refines it by least squares on the inliers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from torchrecon.config import Settings, setting
from torchrecon.errors import CalibrationError, TorchreconError
from torchrecon.shape_check import check_shape
from torchrecon.tof.segment import Segmentation, SegmentParams, _candidate
from torchrecon.tof_frame import ToFFrame


class NoTableError(TorchreconError, ValueError):
    """A ToF view in which no table plane can be found (or no usable measurement at all)."""


@dataclass
class TableParams(Settings):
    """Table-plane settings (``configs/tof/thresholds.yaml`` section ``table``)."""

    inlier_distance: float = setting(
        0.015, "m: a point this close to the plane is on the table (range noise is 4-10 mm)", gt=0
    )
    min_inlier_fraction: float = setting(
        0.2, "fraction of the valid pixels on the table below which the view has no table", min=0
    )
    iterations: int = setting(96, "RANSAC hypotheses", min=1)
    seed: int = setting(0, "RANSAC seed")
    beyond_depth: float = setting(
        0.05, "m: a point this far behind the table plane is beyond the table (floor)", gt=0
    )
    beyond_fraction: float = setting(
        0.5, "a candidate with more of its pixels beyond the table is background", min=0, max=1
    )
    object_height: float = setting(
        0.025, "m: pixels higher above the plane see an object, not a shadow", gt=0
    )
    max_shadow_height: float = setting(
        0.025,
        "m: a candidate whose median point stands higher above the table is an object's own "
        "surface, not a shadow on the table (opaque, not matched)",
        gt=0,
    )
    pose_angle: float = setting(
        4.0, "deg: largest angle between the two views' table planes under the pose", gt=0
    )
    pose_distance: float = setting(
        0.03, "m: largest offset between the two views' table planes under the pose", gt=0
    )
    min_valid_fraction: float = setting(
        0.2, "fraction of valid, unsaturated pixels below which a frame is unusable", min=0, max=1
    )
    edge_spread: float = setting(
        0.04,
        "m: a pixel whose 3x3 neighbourhood spans more height above the table straddles a "
        "depth edge (a flying "
        "or mixed pixel: its amplitude mixes an object and the table); 0: no such test",
        min=0,
    )
    support_margin: int = setting(
        2,
        "px: the background is estimated away from objects and depth edges by this margin",
        min=0,
    )


@dataclass
class TablePlane:
    """The table of one view (view camera frame, metres).

    Attributes:
        normal: ``(3,)`` unit normal, pointing to the camera side.
        offset: ``d`` of the plane ``normal . X + d = 0`` (``d > 0``: the camera is above it).
        height: ``(H, W)`` signed distance of each measured point to the plane (NaN if invalid;
            positive toward the camera, i.e. above the table).
        inliers: ``(H, W)`` bool, valid points within ``inlier_distance`` of the plane.
        region: ``(H, W)`` bool, the image region the table occupies (convex hull of the largest
            inlier components).
        beyond: ``(H, W)`` bool, pixels beyond the table (see the module docstring).
        inlier_fraction: inliers / valid pixels.
    """

    normal: torch.Tensor
    offset: torch.Tensor
    height: torch.Tensor
    inliers: torch.Tensor
    region: torch.Tensor
    beyond: torch.Tensor
    inlier_fraction: float


def check_frame(frame: ToFFrame, name: str, p: TableParams | None = None) -> None:
    """Raise one clear :class:`NoTableError` for a frame without usable measurements: too few
    valid pixels, or most pixels saturated (at the amplitude's maximum)."""
    p = p or TableParams()
    amp = frame.amplitude
    n = amp.numel()
    valid = frame.valid & torch.isfinite(amp)
    vf = float(valid.sum()) / max(n, 1)
    if vf < p.min_valid_fraction:
        raise NoTableError(
            f"ToF {name}: expected at least {100 * p.min_valid_fraction:.0f} % valid pixels "
            f"(finite positive depth), found {100 * vf:.1f} %: the frame carries no usable range"
        )
    a = amp[torch.isfinite(amp)]
    top = float(a.max()) if a.numel() else 0.0
    if top <= 0:
        raise NoTableError(f"ToF {name}: expected a positive amplitude, found none (all <= 0)")
    sat = float((a >= top * (1 - 1e-6)).sum()) / max(n, 1)
    if sat > 1 - p.min_valid_fraction:
        raise NoTableError(
            f"ToF {name}: {100 * sat:.1f} % of the pixels are saturated (amplitude at its "
            f"maximum {top:.3g}); expected a frame exposed below saturation"
        )


def _hull_region(inliers: np.ndarray) -> np.ndarray:
    """Convex hull of the inlier components that hold at least 10 % of the largest one."""
    m = cv2.morphologyEx(inliers.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    n, lab, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=4)
    out = np.zeros_like(m)
    if n <= 1:
        return out.astype(bool)
    areas = stats[1:, cv2.CC_STAT_AREA]
    keep = np.flatnonzero(areas >= 0.1 * areas.max()) + 1
    ys, xs = np.nonzero(np.isin(lab, keep))
    pts = np.stack([xs, ys], -1).astype(np.int32)
    hull = cv2.convexHull(pts)
    cv2.fillConvexPoly(out, hull, 1)
    return out.astype(bool)


def fit_table(frame: ToFFrame, params: TableParams | None = None, name: str = "view") -> TablePlane:
    """The table plane of one view (see the module docstring).

    Args:
        frame: the ToF frame, ``(H, W)`` images; device and dtype are taken from its points.
        params: settings.
        name: how errors name the view.

    Returns:
        A :class:`TablePlane`.

    Raises:
        NoTableError: fewer than ``min_inlier_fraction`` of the valid pixels on any plane.
    """
    p = params or TableParams()
    check_shape(frame.points, "H W 3", "points")
    H, W = frame.height, frame.width
    pts = frame.points
    dev, dtype = pts.device, torch.float64
    valid = frame.valid
    n_valid = int(valid.sum())
    if n_valid < 3:
        raise NoTableError(f"ToF {name}: expected a table in view, found {n_valid} valid points")
    rows = torch.arange(H, device=dev)[:, None].expand(H, W)
    flat_valid = valid.reshape(-1)
    allp = pts.reshape(-1, 3).to(dtype)
    idx_all = torch.nonzero(flat_valid, as_tuple=True)[0]
    low = torch.nonzero(flat_valid & (rows.reshape(-1) >= H // 2), as_tuple=True)[0]
    pool = low if low.numel() >= 50 else idx_all
    g = torch.Generator().manual_seed(int(p.seed))
    pick = torch.randint(0, pool.numel(), (p.iterations, 3), generator=g).to(dev)
    tri = allp[pool[pick]]  # (I, 3, 3)
    nrm = torch.linalg.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nn = nrm.norm(dim=-1, keepdim=True)
    ok = nn[:, 0] > 1e-9
    nrm = nrm / nn.clamp_min(1e-12)
    d = -(nrm * tri[:, 0]).sum(-1)
    stride = max(1, idx_all.numel() // 8000)
    sub = allp[idx_all[::stride]]
    score = ((sub @ nrm.T + d[None]).abs() < p.inlier_distance).sum(0)
    score = torch.where(ok, score, torch.full_like(score, -1))
    best = int(score.argmax())
    n, dd = nrm[best], d[best]
    for _ in range(2):  # least-squares refinement on the inliers
        dist = allp[idx_all] @ n + dd
        inl = idx_all[dist.abs() < p.inlier_distance]
        if inl.numel() < 3:
            break
        q = allp[inl]
        c = q.mean(0)
        _, _, Vh = torch.linalg.svd(q - c, full_matrices=False)
        n = Vh[-1]
        dd = -(n * c).sum()
    if dd < 0:  # orient toward the camera (the origin lies above the plane)
        n, dd = -n, -dd
    height = torch.where(
        valid, allp.reshape(H, W, 3) @ n + dd, torch.full((H, W), math.nan, dtype=dtype, device=dev)
    )
    inliers = valid & (height.abs() < p.inlier_distance)
    frac = float(inliers.sum()) / n_valid
    if frac < p.min_inlier_fraction:
        raise NoTableError(
            f"ToF {name}: no table plane: the best plane holds {100 * frac:.1f} % of the valid "
            f"points within {100 * p.inlier_distance:.1f} cm (expected >= "
            f"{100 * p.min_inlier_fraction:.0f} %)"
        )
    region = torch.from_numpy(_hull_region(inliers.cpu().numpy())).to(dev)
    beyond = ~region | (valid & (height < -p.beyond_depth))
    return TablePlane(n, dd, height, inliers, region, beyond, frac)


def background_support(frame: ToFFrame, table: TablePlane, p: TableParams | None = None):
    """``(H, W)`` bool: the pixels the local background of the amplitude is estimated from --
    the table, not beyond it, not on an object (more than ``object_height`` above the plane),
    and not on or next to a depth edge (within ``support_margin`` px of a pixel whose 3x3
    spread of the height above the table exceeds ``edge_spread``: flying and mixed pixels at an object's outline carry
    the object's brightness on the table's range, and would lift the background around it so
    that the table next to a bright box looks like a shadow)."""
    p = p or TableParams()
    bad = (table.height > p.object_height).cpu().numpy()
    if p.edge_spread > 0:
        # the spread of the height above the table, not of the range: the range of a table seen
        # at a grazing angle grows by centimetres per pixel, its height does not
        d = table.height.detach().cpu().numpy().astype(np.float32)
        fin = np.isfinite(d)
        k = np.ones((3, 3), np.uint8)
        spread = cv2.dilate(np.where(fin, d, -1e3), k) - cv2.erode(np.where(fin, d, 1e3), k)
        bad |= fin & (spread > p.edge_spread) & (spread < 100)
    if p.support_margin > 0 and bad.any():
        r = 2 * int(p.support_margin) + 1
        bad = cv2.dilate(bad.astype(np.uint8), np.ones((r, r), np.uint8)) > 0
    return ~table.beyond & ~torch.from_numpy(bad).to(table.beyond.device)


def check_pose_against_tables(
    t1: TablePlane, t2: TablePlane, T_view1_view2: torch.Tensor, p: TableParams | None = None
) -> tuple[float, float]:
    """Angle (deg) and offset (m) between view 1's table plane and view 2's carried into view 1
    by the pose; raises :class:`CalibrationError` (one line, saying by how much) when they
    exceed ``pose_angle`` / ``pose_distance``."""
    p = p or TableParams()
    T = T_view1_view2.to(torch.float64).to(t1.normal.device)
    R, t = T[:3, :3], T[:3, 3]
    n2 = R @ t2.normal
    # a point of plane 2 (view-2 frame): -d2 n2; into view 1
    x2 = R @ (-t2.offset * t2.normal) + t
    cosang = float((n2 * t1.normal).sum().clamp(-1.0, 1.0))
    ang = math.degrees(math.acos(abs(cosang)))
    # offset: distance from view 1's plane of the point of view 2's plane nearest camera 2
    dist = abs(float(t1.normal @ x2 + t1.offset))
    if ang > p.pose_angle or dist > p.pose_distance:
        raise CalibrationError(
            f"pose T_view1_view2: expected it to carry view 2's table plane onto view 1's "
            f"(within {p.pose_angle:g} deg and {100 * p.pose_distance:g} cm), found them "
            f"{ang:.1f} deg and {100 * dist:.1f} cm apart"
        )
    return ang, dist


def refine_segmentation(
    seg: Segmentation, frame: ToFFrame, table: TablePlane, sp: SegmentParams, p: TableParams
) -> Segmentation:
    """The candidates of ``seg`` checked against the table (see the module docstring): those
    mostly beyond the table go to ``omitted`` (reason ``"beyond_table"``); a candidate holding
    both a shadow part (points on or behind the plane) and a raised part (points more than
    ``object_height`` above it), each of at least ``min_area`` pixels, is split in two."""
    valid = frame.valid.cpu().numpy()
    pts = frame.points.detach().cpu().numpy()
    ratio = seg.enhanced.detach().cpu().numpy()
    beyond = table.beyond.cpu().numpy()
    raised_px = (table.height > p.object_height).cpu().numpy() & valid
    dev = frame.amplitude.device
    keep, omitted = [], list(seg.omitted)
    for c in seg.candidates:
        m = c.mask.cpu().numpy()
        if (m & beyond).sum() > p.beyond_fraction * m.sum():
            c.omitted = "beyond_table"
            omitted.append(c)
            continue
        up = m & raised_px
        flat = m & ~up
        if up.sum() < sp.min_area or flat.sum() < sp.min_area:
            keep.append(c)
            continue
        pieces = []
        for part in (flat, up):
            part = cv2.morphologyEx(
                part.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)
            )
            n, lab = cv2.connectedComponents(part, connectivity=4)
            pieces.extend(lab == k for k in range(1, n) if (lab == k).sum() >= sp.min_area)
        if len(pieces) < 2:
            keep.append(c)
            continue
        for q in pieces:
            cq = _candidate(q, valid, pts, ratio, sp, dev)
            (omitted if cq.omitted else keep).append(cq)
    info = dict(seg.info)
    info["beyond_table"] = sum(c.omitted == "beyond_table" for c in omitted)
    return Segmentation(keep, omitted, seg.enhanced, seg.dark_background, seg.threshold, info)


__all__ = [
    "background_support",
    "refine_segmentation",
    "NoTableError",
    "TableParams",
    "TablePlane",
    "check_frame",
    "fit_table",
    "check_pose_against_tables",
]
