"""Reconstruction of a transparent candidate (section VI of the paper) and its grasp primitive.

1. **Blob triangulation** (Eqs. 11-12). The planar matching pairs each view-1 pixel of the region
   with one view-2 pixel; triangulating only those pairs gives a plane (the mean of the two
   shadows, the paper's Fig. 9). To fill the object's volume, each view-1 pixel's ray is also
   triangulated with the rays of the view-2 region pixels in the same image row as its match, up
   to half the row's width away (Eq. 12), and a pair is kept when the two rays pass within
   ``max_gap`` of each other and the point is closer to the second camera than the planar
   reconstruction (the paper's green dots). All pairs are formed at once (no loop over pixels).

2. **Grasp primitive: an upright cylinder** (centre, radius, height) standing on the table.
   The table plane comes from the measured points around the candidate (they are correct: only
   the glass is wrong). The glass's shadow in each view is, by construction of a ToF camera with
   the emitter at the lens, exactly the set of table points whose line of sight crosses the
   object. For an upright cylinder ``(c, R, h)`` that set has a closed form: the table point
   ``X`` is in the shadow of camera ``C`` when the part of the segment ``C -> X`` lower than ``h``
   passes within ``R`` of the axis. The cylinder is fitted to *both* shadows (the view-1 region
   and its match in view 2) by a coarse-to-fine grid search minimising the number of
   disagreeing pixels, started at the blob's centre. This replaces the paper's hand-tuned blob
   extents (the blob is kept as the point set) and is stated in docs/tof.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import torch

from torchrecon.config import Settings, setting
from torchrecon.shape_check import check_shape
from torchrecon.tof.checks import triangulate_scales
from torchrecon.tof.match import fit_plane


@dataclass
class ReconstructParams(Settings):
    """Reconstruction settings (``configs/tof/thresholds.yaml`` section ``reconstruct``)."""

    max_gap: float = setting(0.015, "m, ray-ray distance for a blob pair", min=0)
    ring: int = setting(8, "px around the region used for the table plane", min=1)
    search_xy: float = setting(0.05, "m, half-width of the centre search", min=0)
    radius_range: tuple[float, float] = setting((0.015, 0.07), "m, cylinder radii searched", gt=0)
    height_range: tuple[float, float] = setting((0.03, 0.3), "m, cylinder heights searched", gt=0)
    grid_xy: int = setting(9, "coarse grid of the cylinder search (per axis)", min=1)
    grid_r: int = setting(6, "coarse grid of the radius search", min=1)
    grid_h: int = setting(8, "coarse grid of the height search", min=1)
    pixel_stride: int = setting(2, "every n-th pixel of the shadow zone is used in the fit", min=1)
    max_centroid_above_top: float = setting(
        0.06,
        "m: a match whose view-1 centroid and its image in view 2 triangulate more than this "
        "above the top of the cylinder fitted to both shadows is a mismatch (one solid seen "
        "twice: its silhouette centroids' rays meet inside it, between the table and its top; "
        "one pixel of disparity is 1.4-2 cm at 0.8-1.2 m); inf turns the test off",
        gt=0,
    )
    refuse_framed_at_radius_bound: bool = setting(
        True,
        "a view-1 region the image border cuts (within match.template_margin px of it) whose "
        "cylinder fit ends at the largest radius searched is not reported: its outline is "
        "partly the frame's, not a silhouette, and no cylinder of the searched radii explains "
        "its shadows",
    )
    refuse_framed_at_height_bound: bool = setting(
        False,
        "a view-1 region the image border cuts (within match.template_margin px of it) whose "
        "cylinder fit ends at the lowest height searched is not reported: its outline is "
        "partly the frame's, and the fit that explains its shadows is held by the search's "
        "bound, not by a solid (refuse_framed_at_radius_bound at the other bound)",
    )
    refuse_part_at_radius_bound: bool = setting(
        False,
        "a part of a region cut along view 2's pieces (match.split_by_view2) whose cylinder "
        "fit ends at the largest radius searched is not reported: the cut is its outline "
        "there, not a silhouette, and no cylinder of the searched radii explains its shadows",
    )
    refuse_table_edge_at_radius_bound: float = setting(
        1.0,
        "a view-1 region whose outline runs along the table's edge (this fraction of its "
        "outline pixels or more next to pixels beyond the table) and whose cylinder fit ends "
        "at the largest radius searched is not reported: that part of its outline is the "
        "table's edge, not a silhouette, as the frame's is for refuse_framed_at_radius_bound; "
        "1: off",
        min=0,
        max=1,
    )
    max_detection_height: float = setting(
        float("inf"),
        "m: a detection whose median point stands higher above the table, and whose outline "
        "nowhere touches the table's edge, is not reported: a shadow reports the table behind "
        "the glass, its points on the plane or behind it (a piece of an opaque object's foot "
        "stands above it); at the table's edge the glass may show the wall behind; inf: off",
        gt=0,
    )
    one_solid_per_view2_region: bool = setting(
        False,
        "of the detections matched onto the same view-2 candidate whose cylinders coincide "
        "(the axis of one within the larger radius of the other's) only the one the gate "
        "trusts most (without the gate: the larger region) is reported: one solid seen "
        "through one view-2 shadow, reported once",
    )
    max_dark_in_place: float = setting(
        1.0,
        "share: a transparent detection is not reported when more than this share of its "
        "region's own place in view 2 (its points carried by their plane's homography, away "
        "from the matched view-2 region and from object surfaces) stays dark (below the "
        "mid-level between the region's mean ratio and the table's): a glass's shadow moves "
        "with the glass and leaves the table it covered bright, a region dark by its surface "
        "(the table's dark far band, dark squares) stays dark where it is; 1: off",
        min=0,
        max=1,
    )
    max_static_share: float = setting(
        1.0,
        "share: a transparent detection is not reported when more than this share of its "
        "pixels is dark at the same table point in both views (static_dark at static_level, "
        "view 1's table homography) and those pixels' median point lies less than "
        "min_static_depth behind the table: a surface dark by its albedo stays dark where it "
        "is and reports the table's own depth, a glass's shadow is seen through the glass's "
        "walls, whose extra optical path puts its points behind the table; 1: off",
        min=0,
        max=1,
    )
    static_level: float = setting(
        0.85,
        "enhanced ratio below which a pixel counts as dark for max_static_share, in both "
        "views (the segmentation's hysteresis level)",
        gt=0,
        max=1,
    )
    min_static_depth: float = setting(
        0.001,
        "m: how far behind the table the median point of a region's static dark pixels must "
        "lie for max_static_share to keep it (two glass walls of 1.5-2.5 mm add (n - 1) L of "
        "2-3 mm of optical path, about 1 mm below the plane at the views' incidence)",
        min=0,
    )
    max_albedo_ratio: float = setting(
        float("inf"),
        "a transparent detection is not reported when the median table albedo of its region "
        "(the amplitude divided by view 1's table plane's falloff cos / s^2, "
        "torchrecon.tof.albedo) exceeds this many times that of the table around it "
        "(albedo_ring px): a glass's shadow returns at most T_F^4 = 0.85 of the table's light "
        "(four surfaces at n = 1.5), a region as bright as its table in albedo is the table, "
        "dark in the image only by the falloff (the far band) or a neighbour's multipath; "
        "inf: off",
        gt=0,
    )
    albedo_ring: tuple[int, int] = setting(
        (3, 15),
        "px: the ring around a region that max_albedo_ratio compares it with (beyond the first "
        "distance, within the second), on the table's own pixels of no candidate",
        min=0,
    )
    lift_solid: bool = setting(
        False,
        "also fit a solid lifted off the table (a wine glass's bowl on its thin stem, whose "
        "shadow falls behind the glass), started where the centroid rays of the region and of "
        "its match meet (inside the solid seen twice); kept when its solid stands off the "
        "table and it leaves at least lift_min_gain fewer shadow pixels unexplained than the "
        "standing fit; decided after every refusal (those rest on the standing fit); the reported "
        "cylinder stands on the table up to the solid's top (the stem holds it)",
    )
    bottom_range: tuple[float, float] = setting(
        (0.04, 0.14), "m, bottoms of the lifted solids searched (lift_solid)", min=0
    )
    grid_b: int = setting(3, "coarse grid of the lifted solid's bottom (lift_solid)", min=1)
    stem_radius: float = setting(
        0.005,
        "m, radius of the stem a lifted solid stands on, its shadow fitted with it (a wine "
        "glass's stem is 4.5 mm); 0: no stem (lift_solid)",
        min=0,
    )
    lift_min_gain: float = setting(
        0.05,
        "share of the shadow pixels (both views) the lifted fit must explain beyond the "
        "standing fit to replace it (lift_solid)",
        min=0,
    )
    max_detection_height_se: float = setting(
        float("inf"),
        "standard errors: a detection whose median point stands more than this many standard "
        "errors of that median above the table, and whose outline nowhere touches the table's "
        "edge, is not reported (the standard error from the points' own spread, 1.25 sigma / "
        "sqrt(N), sigma the 10th-90th percentile spread of their heights / 2.56): a shadow's "
        "points lie on the plane up to their noise, an object's surface stands above it; "
        "inf: off",
        gt=0,
    )


@dataclass
class Cylinder:
    """An upright cylinder standing on the table, in the view-1 camera frame.

    Attributes:
        center: ``(3,)`` centre of the cylinder (half-way up its axis).
        base: ``(3,)`` the axis' foot on the table.
        axis: ``(3,)`` unit up direction (the table normal).
        radius: metres. height: metres (the top above the table).
        fit_error: fraction of disagreeing shadow pixels at the optimum.
        bottom: metres, the lowest height of the solid whose shadows were fitted (0: it
            stands on the table; above 0: a lifted solid, a wine glass's bowl, reported as
            standing on the table up to its top).
    """

    center: torch.Tensor
    base: torch.Tensor
    axis: torch.Tensor
    radius: float
    height: float
    fit_error: float
    bottom: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        return {
            "center": [float(x) for x in self.center],
            "base": [float(x) for x in self.base],
            "axis": [float(x) for x in self.axis],
            "radius": self.radius,
            "height": self.height,
            "fit_error": self.fit_error,
            "bottom": self.bottom,
        }


def blob_triangulation(
    q1: torch.Tensor,
    uv2: torch.Tensor,
    mask2: torch.Tensor,
    points2: torch.Tensor,
    valid2: torch.Tensor,
    T_view1_view2: torch.Tensor,
    max_gap: float = 0.015,
) -> torch.Tensor:
    """Eqs. 11-12: the 3D blob of a candidate, view-1 camera frame, ``(N, 3)``.

    Args:
        q1: ``(M, 3)`` measured view-1 points of the correspondences (their rays are used).
        uv2: ``(M, 2)`` matched view-2 pixels.
        mask2: ``(H, W)`` bool matched view-2 region. points2: ``(H, W, 3)`` view-2 points.
        valid2: ``(H, W)`` bool valid view-2 points.
        T_view1_view2: ``(4, 4)``.
        max_gap: maximum distance between the two rays of a kept pair (m).
    """
    dims = check_shape(q1, "M 3", "q1")
    check_shape(uv2, "M 2", "uv2", dims=dims)
    hw = check_shape(mask2, "H W", "mask2")
    check_shape(points2, "H W 3", "points2", dims=hw)
    H, W = mask2.shape
    m = mask2 & valid2
    u2 = uv2[:, 0].round().long()
    v2 = uv2[:, 1].round().long().clamp(0, H - 1)
    row_w = mask2.sum(1)  # (H,) width of each region row
    half = int((0.5 * row_w.max()).ceil().item()) if row_w.numel() else 0
    deltas = torch.arange(-half, half + 1, device=q1.device)
    cols = u2[:, None] + deltas[None]  # (M, D)
    limit = (0.5 * row_w[v2]).unsqueeze(-1)
    inb = (cols >= 0) & (cols < W) & (deltas[None].abs() <= limit)
    cols_c = cols.clamp(0, W - 1)
    rows = v2[:, None].expand_as(cols_c)
    ok = inb & m[rows, cols_c]
    qa = q1[:, None, :].expand(-1, deltas.numel(), -1)[ok]
    qb = points2[rows[ok], cols_c[ok]].to(q1)
    if qa.shape[0] < 3:
        return q1.new_zeros(0, 3)
    m1, m2, pts = triangulate_scales(qa, qb, T_view1_view2.to(q1))
    T = T_view1_view2.to(q1)
    a_pts = m1.unsqueeze(-1) * qa
    b_pts = T[:3, 3] + m2.unsqueeze(-1) * (qb @ T[:3, :3].T)
    gap = (a_pts - b_pts).norm(dim=-1)
    # the planar point of each correspondence (delta = 0) and the camera-2 distance
    _, _, planar = triangulate_scales(q1, points2[v2, u2.clamp(0, W - 1)].to(q1), T)
    pl = planar[:, None, :].expand(-1, deltas.numel(), -1)[ok]
    c2 = T[:3, 3]
    closer = (pts - c2).norm(dim=-1) <= (pl - c2).norm(dim=-1) + 1e-9
    keep = (gap <= max_gap) & closer & (m1 > 0) & (m2 > 0)
    return pts[keep]


def table_plane(
    points1: torch.Tensor,
    valid1: torch.Tensor,
    region: torch.Tensor,
    exclude: torch.Tensor,
    ring: int = 8,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The table plane around a region, view-1 frame: unit normal (pointing to the camera) and a point.

    Fitted to the valid measured points of a ``ring``-pixel band around ``region`` that are not in
    ``exclude`` (other candidates), with one round of outlier rejection (2 cm). Falls back to
    the region's own points when the band has fewer than 10 points.
    """
    check_shape(points1, "H W 3", "points1")
    r = region.detach().cpu().numpy().astype(np.uint8)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * ring + 1, 2 * ring + 1))
    band = (cv2.dilate(r, k) > 0) & ~(r > 0)
    band_t = torch.from_numpy(band).to(region.device) & valid1 & ~exclude
    pts = points1[band_t].to(torch.float64)
    if pts.shape[0] < 10:
        pts = points1[region & valid1].to(torch.float64)
    n, c = fit_plane(pts)
    dist = ((pts - c) @ n).abs()
    inl = dist < 0.02
    if int(inl.sum()) >= 3:
        n, c = fit_plane(pts[inl])
    return n, c


def _shadow_masks(
    X: torch.Tensor,
    C: torch.Tensor,
    centers: torch.Tensor,
    R: torch.Tensor,
    h: torch.Tensor,
    b: torch.Tensor | None = None,
) -> torch.Tensor:
    """Whether table points ``X (P, 2)`` (table frame, z = 0) are shadowed from camera
    ``C (3,)`` by upright cylinders ``centers (Q, 2)``, ``R (Q,)``, tops ``h (Q,)`` and bottoms
    ``b (Q,)`` (None: 0, standing on the table): ``(Q, P)`` bool.

    The part of the segment ``C -> X`` between heights ``b`` and ``h`` runs, in the table
    plane, from ``C + s0 D`` to ``C + s1 D`` with ``D = X - C``, ``s0 = 1 - h / C_z`` and
    ``s1 = 1 - b / C_z``; with ``E = centre - C`` the closest point of it to the axis is
    ``C + lam D``, ``lam = s0 + t (s1 - s0)``, ``t`` clamped to [0, 1], so the squared distance
    is ``|E|^2 - 2 lam E.D + lam^2 |D|^2`` (one matmul for E.D).
    """
    Hc = C[2]
    D = X - C[:2]  # (P, 2)
    E = centers - C[:2]  # (Q, 2)
    dd = (D * D).sum(-1).clamp_min(1e-12)  # (P,)
    ed = E @ D.T  # (Q, P)
    s0 = 1 - (h / Hc).clamp(0.0, 1.0)[:, None]  # (Q, 1)
    s1 = torch.ones_like(s0) if b is None else 1 - (b / Hc).clamp(0.0, 1.0)[:, None]
    f = (s1 - s0).clamp_min(0.0)
    t = ((ed - s0 * dd) / (f * dd).clamp_min(1e-12)).clamp(0.0, 1.0)
    lam = s0 + t * f
    d2 = (E * E).sum(-1, keepdim=True) - 2 * lam * ed + lam * lam * dd
    return d2 <= (R * R)[:, None]


def _shadow_errors(
    X: torch.Tensor,
    lab: torch.Tensor,
    C: torch.Tensor,
    centers: torch.Tensor,
    R: torch.Tensor,
    h: torch.Tensor,
    max_elements: int = 1 << 22,
    b: torch.Tensor | None = None,
    stem: float = 0.0,
) -> torch.Tensor:
    """The number of table points ``X (P, 2)`` whose shadow state from camera ``C (3,)``
    disagrees with ``lab (P,)`` bool, for every upright cylinder of the grid ``centers (Q, 2)``
    x ``R (NR,)`` x (top ``h``, bottom ``b``) ``(NH,)`` (``b`` None: 0, standing on the table):
    ``(Q, NR, NH)`` float32 (the counts of :func:`_shadow_masks`). ``stem`` > 0: a lifted
    solid stands on a coaxial stem of that radius from the table to its bottom (a wine glass).

    The closest point of the shadowing segment to the axis is ``C + lam D`` with
    ``lam = clamp(E.D / |D|^2, s0, s1)`` (:func:`_shadow_masks`'s clamped ``t`` written out), so
    the squared distance is ``|E|^2 + |D|^2 lam (lam - 2 E.D / |D|^2)``: the terms depending on
    the centre are shared by every radius and height, those depending on the height by every
    radius, and a radius only moves the threshold ``R^2 - |E|^2``. The points are taken label by
    label (a shadowed point disagrees when no cylinder covers it, an unshadowed one when it is
    covered), so each count is one comparison per point and radius. Chunked over the centres so
    that no temporary exceeds ``max_elements``."""
    Hc = C[2]
    D = X - C[:2]  # (P, 2)
    dd = (D * D).sum(-1).clamp_min(1e-12)  # (P,)
    s0 = 1 - (h / Hc).clamp(0.0, 1.0)  # (NH,)
    s1 = torch.ones_like(s0) if b is None else 1 - (b / Hc).clamp(0.0, 1.0)
    out = torch.zeros(centers.shape[0], R.shape[0], h.shape[0], dtype=X.dtype, device=X.device)
    step = max(1, max_elements // max(R.shape[0] * X.shape[0], 1))
    lab = lab.to(torch.bool)
    sel = (torch.nonzero(~lab).squeeze(-1), torch.nonzero(lab).squeeze(-1))
    n_in = int(sel[1].numel())  # the shadowed points
    dds = (dd[sel[0]], dd[sel[1]])
    for i0 in range(0, centers.shape[0], step):
        E = centers[i0 : i0 + step] - C[:2]  # (q, 2)
        a = (E @ D.T) / dd  # (q, P)
        thr = (R * R)[None, :] - (E * E).sum(-1, keepdim=True)  # (q, NR)
        a_s = (a[:, sel[0]], a[:, sel[1]])
        thr_s = stem * stem - (E * E).sum(-1, keepdim=True)  # (q, 1)
        for j in range(h.shape[0]):
            covered = []
            for a_l, dd_l in zip(a_s, dds):
                lam = torch.clamp(a_l, min=float(s0[j]), max=float(s1[j]))
                g = dd_l * lam * (lam - 2 * a_l)  # (q, P_label)
                cov = g[:, None, :] <= thr[:, :, None]  # (q, NR, P_label)
                if stem > 0 and float(s1[j]) < 1:
                    # the stem below the lifted solid: its segment part below the bottom
                    lam_s = torch.clamp(a_l, min=float(s1[j]), max=1.0)
                    cov = cov | (dd_l * lam_s * (lam_s - 2 * a_l) <= thr_s)[:, None, :]
                covered.append(cov.sum(-1, dtype=torch.int32))
            out[i0 : i0 + step, :, j] = (covered[0] + (n_in - covered[1])).to(X.dtype)
    return out


def fit_upright_cylinder(
    rays: list[tuple[torch.Tensor, torch.Tensor]],
    labels: list[torch.Tensor],
    plane_n: torch.Tensor,
    plane_c: torch.Tensor,
    init_xy: torch.Tensor,
    params: ReconstructParams | None = None,
    lifted: bool = False,
) -> Cylinder:
    """Fit an upright cylinder on the table to the shadows seen by several cameras.

    Args:
        rays: per view, ``(origin (3,), directions (P, 3))`` of the pixels considered, in the
            view-1 frame.
        labels: per view, ``(P,)`` bool: the pixel is in the shadow (candidate region).
        plane_n, plane_c: the table plane (view-1 frame), normal pointing up (to the camera).
        init_xy: ``(3,)`` a point near the object (e.g. the blob centroid), view-1 frame.
        params: search ranges.
        lifted: search solids lifted off the table too (bottoms over ``params.bottom_range``,
            ``params.grid_b`` of them, the table's 0 among them): a wine glass's bowl. The
            returned cylinder stands on the table up to the solid's top, its ``bottom`` the
            solid's.

    Returns:
        The :class:`Cylinder` with the fewest disagreeing pixels (coarse-to-fine grid search).
    """
    p = params or ReconstructParams()
    dt = torch.float64
    n = plane_n.to(dt)
    c0 = plane_c.to(dt)
    # table frame: z along n, x/y any orthonormal pair
    e1 = torch.linalg.cross(n, torch.tensor([1.0, 0.0, 0.0], dtype=dt, device=n.device))
    if float(e1.norm()) < 1e-6:
        e1 = torch.linalg.cross(n, torch.tensor([0.0, 1.0, 0.0], dtype=dt, device=n.device))
    e1 = e1 / e1.norm()
    e2 = torch.linalg.cross(n, e1)
    Rt = torch.stack([e1, e2, n])  # rows: table axes in view-1 coordinates

    def to_table(x):
        return (x.to(dt) - c0) @ Rt.T

    views = []
    for (o, d), lab in zip(rays, labels):
        o_t = to_table(o[None])[0]
        d_t = d.to(dt) @ Rt.T
        t = -o_t[2] / d_t[:, 2].clamp(max=-1e-9)
        X = o_t[None, :2] + t[:, None] * d_t[:, :2]
        ok = (d_t[:, 2] < 0) & (t > 0)
        views.append((o_t, X[ok], lab[ok]))
    g = to_table(init_xy[None])[0][:2]
    lo_r, hi_r = p.radius_range
    lo_h, hi_h = p.height_range
    lo_b, hi_b = p.bottom_range if lifted else (0.0, 0.0)
    n_b = max(p.grid_b, 1) if lifted else 1
    stem = float(p.stem_radius) if lifted else 0.0
    f32 = torch.float32
    views32 = [(o.to(f32), X.to(f32), lab) for o, X, lab in views]
    total = sum(int(lab.sum()) for _, _, lab in views)
    dev = g.device

    def pairs(tops: torch.Tensor, bots: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        # (top, bottom) hypotheses, tops varying fastest within a bottom; a lifted solid
        # keeps at least the lowest height searched between its bottom and top
        bb, tt = torch.meshgrid(bots, tops, indexing="ij")
        tt, bb = tt.reshape(-1), bb.reshape(-1)
        ok = (bb <= 0) | (tt - bb >= lo_h - 1e-6)
        return tt[ok], bb[ok]

    def evaluate(centers, cr, tops, bots):
        # (centres, radii, (top, bottom) pairs) of the grid, flattened in meshgrid order
        err = torch.zeros(centers.shape[0], cr.shape[0], tops.shape[0], dtype=f32, device=dev)
        b_arg = bots if lifted else None
        for o_t, X, lab in views32:
            err += _shadow_errors(X, lab, o_t, centers, cr, tops, b=b_arg, stem=stem)
        return err.reshape(-1)

    # coarse grid, then three refinements around the best hypothesis
    span, n_xy, n_r, n_h = p.search_xy, p.grid_xy, p.grid_r, p.grid_h
    cr = torch.linspace(lo_r, hi_r, n_r, dtype=f32, device=dev)
    ch_ = torch.linspace(lo_h, hi_h, n_h, dtype=f32, device=dev)
    cb = torch.linspace(lo_b, hi_b, n_b, dtype=f32, device=dev)
    if lifted and float(cb[0]) > 0:
        cb = torch.cat([cb.new_zeros(1), cb])  # standing on the table is one hypothesis
    step_r, step_h = float(cr[1] - cr[0]), float(ch_[1] - ch_[0])
    step_b = float(cb[-1] - cb[-2]) / 2 if cb.numel() > 1 else 0.0
    best_c, err_best = g.to(f32), float("inf")
    best_r, best_h, best_b = float(cr[n_r // 2]), float(ch_[n_h // 2]), 0.0
    unit = torch.tensor([-1.0, 0.0, 1.0], device=dev)
    for level in range(4):
        gx = torch.linspace(-span, span, n_xy, dtype=f32, device=dev)
        if level > 0:
            cr = (best_r + unit * step_r).clamp(lo_r, hi_r)
            ch_ = (best_h + unit * step_h).clamp(lo_h, hi_h)
            cb = (best_b + unit * step_b).clamp(0.0, hi_b) if lifted else cb
        tops, bots = pairs(ch_, cb)
        n_p = int(tops.shape[0])
        gcx, gcy = torch.meshgrid(best_c[0] + gx, best_c[1] + gx, indexing="ij")
        centers = torch.stack([gcx.reshape(-1), gcy.reshape(-1)], -1)
        err = evaluate(centers, cr, tops, bots)
        k = int(err.argmin())
        if float(err[k]) <= err_best:
            err_best = float(err[k])
            ic, rem = divmod(k, cr.shape[0] * n_p)
            ir, ip = divmod(rem, n_p)
            best_c, best_r = centers[ic], float(cr[ir])
            best_h, best_b = float(tops[ip]), float(bots[ip])
        span = span / (n_xy - 1) * 2 if level == 0 else span / 2
        n_xy = 5
        step_r, step_h, step_b = step_r / 2, step_h / 2, step_b / 2
    best_c = best_c.to(dt)
    base = c0 + best_c[0] * e1 + best_c[1] * e2
    center = base + 0.5 * best_h * n
    return Cylinder(
        center=center,
        base=base,
        axis=n,
        radius=best_r,
        height=best_h,
        fit_error=err_best / max(total, 1),
        bottom=max(best_b, 0.0),
    )


__all__ = [
    "ReconstructParams",
    "Cylinder",
    "blob_triangulation",
    "table_plane",
    "fit_upright_cylinder",
]
