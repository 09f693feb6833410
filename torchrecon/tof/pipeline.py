"""The ToF detection pipeline: segment -> match -> six checks -> reconstruct (ICRA 2011 paper).

``detect(frame1, frame2, T_view1_view2)`` returns a :class:`DetectionResult` with one
:class:`Detection` per view-1 candidate: its region, a verdict, the per-check scores, and points
(the reconstructed blob for a transparent object, the measured points otherwise), plus an
upright-cylinder grasp primitive for transparent objects.

Verdicts: ``"transparent"`` (passed all six checks; with the learned gate of
:mod:`torchrecon.tof.classify` on (section ``classify`` holds weights): its probability, the
``offset`` and ``between`` checks and the twist bound), ``"opaque"`` (failed a check, ``stage``
says which, or the gate; or stands above the table, or is seen in place in view 2,
``match.reason`` says so), ``"no_match"`` (no alignment into view 2), ``"left_view"`` (the
candidate is not inside view 2).

A matched candidate whose view-2 region holds several view-2 candidates is cut along their
images (:func:`view2_parts`: two glasses one behind the other, one region in view 1 and two in
view 2); the parts replace it when their cylinders stand apart (section ``match``,
``split_by_view2``), and ``DetectionResult.segmentation1`` then lists the parts, so the
detections stay one per view-1 candidate.
"""

from __future__ import annotations

import json
import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, ClassVar

import cv2
import numpy as np
import torch
from scipy import ndimage

from torchrecon.config import Settings, setting
from torchrecon.errors import CalibrationError, ShapeError
from torchrecon.geometry.transforms import is_rigid
from torchrecon.shape_check import check_shape
from torchrecon.tof.albedo import albedo_ratio, table_albedo
from torchrecon.tof.assign import one_to_one_matches
from torchrecon.tof.checks import CHECK_NAMES, CheckResult, CheckThresholds, run_checks
from torchrecon.tof.classify import (
    CandidateClassifier,
    ClassifierParams,
    candidate_features,
    gate_accepts,
)
from torchrecon.tof.match import (
    Match,
    MatchParams,
    _framed,
    apply_homography,
    centroid_height,
    centroid_rays_meet,
    correspondences,
    dark_in_place,
    match_candidate,
    match_context,
    plane_homography,
    static_dark,
)
from torchrecon.tof.reconstruct import (
    Cylinder,
    ReconstructParams,
    blob_triangulation,
    fit_upright_cylinder,
    table_plane,
)
from torchrecon.tof.segment import (
    Candidate,
    Segmentation,
    SegmentParams,
    _candidate,
    segment,
)
from torchrecon.tof.table import (
    TableParams,
    TablePlane,
    background_support,
    check_frame,
    check_pose_against_tables,
    fit_table,
    refine_segmentation,
)
from torchrecon.tof_frame import ToFFrame

STAGES = ("segmented", "matched", *CHECK_NAMES)


class _PairFrame(ToFFrame):
    """A frame of one :func:`detect` call whose ``valid`` mask is computed once (every stage
    reads it, per candidate; the frame's tensors are not changed during the call)."""

    @property
    def valid(self) -> torch.Tensor:
        v = self.__dict__.get("_valid")
        if v is None:
            v = self.__dict__["_valid"] = ToFFrame.valid.fget(self)
        return v


def _pair_frame(frame: ToFFrame) -> ToFFrame:
    """``frame`` as a :class:`_PairFrame` (the same tensors, not copied)."""
    return _PairFrame(frame.amplitude, frame.depth, frame.points, frame.K, frame.meta)


@dataclass
class ToFConfig(Settings):
    """All settings of the pipeline (one YAML file, ``configs/tof/thresholds.yaml``)."""

    settings_format: ClassVar[str | None] = "torchrecon.tof_config"
    settings_version: ClassVar[int] = 1

    segment: SegmentParams = setting(doc="candidate segmentation", default_factory=SegmentParams)
    table: TableParams = setting(doc="the table plane and its tests", default_factory=TableParams)
    match: MatchParams = setting(doc="matching into view 2", default_factory=MatchParams)
    checks: CheckThresholds = setting(doc="the six checks", default_factory=CheckThresholds)
    reconstruct: ReconstructParams = setting(
        doc="blob and cylinder reconstruction", default_factory=ReconstructParams
    )
    classify: ClassifierParams = setting(
        doc="the learned gate on matched candidates (off without weights)",
        default_factory=ClassifierParams,
    )
    info: dict[str, Any] = setting(doc="free-form notes (kept verbatim)", default_factory=dict)


def load_config(
    path: str | os.PathLike | None = None, overrides: dict[str, Any] | None = None
) -> ToFConfig:
    """Read a ToF config YAML; ``None`` gives the packaged defaults of the dataclasses.

    ``overrides`` (a nested mapping, see :func:`torchrecon.config.parse_overrides`) go on top.
    """
    if path is not None and not Path(path).is_file():
        raise FileNotFoundError(f"ToF config {path}: no such file")
    return ToFConfig.from_yaml(path, overrides)


def default_config_path() -> Path | None:
    """``configs/tof/thresholds.yaml`` of a source checkout, if present."""
    p = Path(__file__).resolve().parents[2] / "configs" / "tof" / "thresholds.yaml"
    return p if p.is_file() else None


@dataclass
class Detection:
    """One view-1 candidate and what the pipeline concluded.

    Attributes:
        region: ``(H, W)`` bool mask in view 1.
        verdict: ``"transparent"``, ``"opaque"``, ``"no_match"`` or ``"left_view"``.
        scores_per_check: ``{name: CheckResult}`` of the checks that ran (all six once matched).
        points: ``(N, 3)`` view-1 camera frame: the blob (transparent) or the measured points.
        stage: the last stage the candidate survived (one of :data:`STAGES`).
        cylinder: the grasp primitive (transparent only).
        match: the :class:`Match` into view 2.
        centroid_uv: ``(u, v)`` pixel centroid of the region.
        probability: the learned gate's probability of "transparent" (NaN when it did not run:
            no weights, or not matched).
        centroid_above_top: metres by which the two-ray triangulation of the region's centroid
            and its image in view 2 lies above the top of the cylinder fitted to both shadows
            (negative: below the top; NaN when no cylinder was fitted), see
            ``ReconstructParams.max_centroid_above_top``.
        dark_in_place: of a matched candidate, the share of its own place in view 2 (away
            from the matched view-2 region) that stays dark (:func:`dark_in_place`; NaN when
            not matched or too few pixels), see ``ReconstructParams.max_dark_in_place``.
        static_share: of a matched candidate, the share of its pixels dark at the same table
            point in both views (:func:`static_dark`), and ``static_height`` the median height
            (m) above view 1's table of those pixels' points; NaN unless
            ``ReconstructParams.max_static_share`` is on.
        albedo_ratio: of a candidate the gate (or the checks) accepted, the median table albedo
            of its region over that of the table around it (:func:`~torchrecon.tof.albedo.
            albedo_ratio`); NaN unless ``ReconstructParams.max_albedo_ratio`` is on (or too
            few pixels around it).
    """

    region: torch.Tensor
    verdict: str
    scores_per_check: dict[str, CheckResult]
    points: torch.Tensor
    stage: str
    cylinder: Cylinder | None = None
    match: Match | None = None
    centroid_uv: tuple[float, float] = (math.nan, math.nan)
    probability: float = math.nan
    centroid_above_top: float = math.nan
    dark_in_place: float = math.nan
    static_share: float = math.nan
    static_height: float = math.nan
    albedo_ratio: float = math.nan

    def to_dict(self) -> dict[str, Any]:
        ys, xs = torch.nonzero(self.region, as_tuple=True)
        return {
            "verdict": self.verdict,
            "stage": self.stage,
            "centroid_uv": list(self.centroid_uv),
            "area_px": int(self.region.sum()),
            "bbox_uv": [int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1]
            if xs.numel()
            else None,
            "scores": {k: v.as_dict() for k, v in self.scores_per_check.items()},
            "probability": self.probability if math.isfinite(self.probability) else None,
            "centroid_above_top_m": self.centroid_above_top
            if math.isfinite(self.centroid_above_top)
            else None,
            "n_points": int(self.points.shape[0]),
            "points_centroid": [float(x) for x in self.points.mean(0)]
            if self.points.shape[0]
            else None,
            "cylinder": self.cylinder.as_dict() if self.cylinder is not None else None,
            "match": None
            if self.match is None
            else {
                "status": self.match.status,
                "target": self.match.target,
                "ecc": self.match.ecc if math.isfinite(self.match.ecc) else None,
                "homography": self.match.H.tolist(),
                "n_correspondences": int(self.match.uv1.shape[0]),
                "reason": self.match.reason,
            },
        }


@dataclass
class DetectionResult:
    """Everything :func:`detect` found for one view pair."""

    detections: list[Detection]
    segmentation1: Segmentation
    segmentation2: Segmentation

    @property
    def transparent(self) -> list[Detection]:
        return [d for d in self.detections if d.verdict == "transparent"]

    def stage_counts(self) -> dict[str, int]:
        """How many candidates survived each stage (the paper's Fig. 12)."""
        order = {s: i for i, s in enumerate(STAGES)}
        return {s: sum(order[d.stage] >= i for d in self.detections) for i, s in enumerate(STAGES)}

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": "torchrecon.tof_detections",
            "version": 1,
            "dark_background": [
                self.segmentation1.dark_background,
                self.segmentation2.dark_background,
            ],
            "n_candidates": [
                len(self.segmentation1.candidates),
                len(self.segmentation2.candidates),
            ],
            "stage_counts": self.stage_counts(),
            "detections": [d.to_dict() for d in self.detections],
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1)


def validate_inputs(frame1: ToFFrame, frame2: ToFFrame, T_view1_view2: torch.Tensor) -> None:
    """Raise one clear error for frames of different sizes or sensors, or a pose that is not
    rigid."""
    if (frame1.height, frame1.width) != (frame2.height, frame2.width):
        raise ShapeError(
            f"ToF frames: expected view 2 of the size of view 1 ({frame1.width}x{frame1.height}), "
            f"found {frame2.width}x{frame2.height}"
        )
    s1, s2 = (f.meta.get("sensor") if isinstance(f.meta, dict) else None for f in (frame1, frame2))
    if s1 is not None and s2 is not None and s1 != s2:
        raise ShapeError(
            f"ToF frames: expected both views from one sensor (the robot's camera), found "
            f"view 1 from {s1!r} and view 2 from {s2!r}"
        )
    K1, K2 = frame1.K.to(torch.float64).cpu(), frame2.K.to(torch.float64).cpu()
    rel = float((K1 - K2).abs().max() / K1.abs().max().clamp_min(1e-12))
    if rel > 1e-3:
        raise ShapeError(
            "ToF frames: expected both views from one sensor (the same intrinsics K), found "
            f"fx, fy, cx, cy = {[round(float(K1[i, j]), 3) for i, j in ((0, 0), (1, 1), (0, 2), (1, 2))]} "
            f"in view 1 and {[round(float(K2[i, j]), 3) for i, j in ((0, 0), (1, 1), (0, 2), (1, 2))]} in view 2"
        )
    check_shape(T_view1_view2, "4 4", "T_view1_view2")
    T = T_view1_view2.to(torch.float64)
    if not bool(torch.isfinite(T).all()):
        raise CalibrationError("pose T_view1_view2: expected finite values, found NaN/Inf")
    if not bool(is_rigid(T, atol=1e-3)):
        R = T[:3, :3]
        err = float((R @ R.T - torch.eye(3, dtype=T.dtype, device=T.device)).abs().max())
        det = float(torch.linalg.det(R))
        raise CalibrationError(
            "pose T_view1_view2: expected a rigid transform (orthonormal rotation, det +1, last row "
            f"0 0 0 1), found |R R^T - I| = {err:.3g}, det R = {det:.4g}, last row {T[3].tolist()}"
        )


def table_edge_fraction(mask: torch.Tensor, beyond: torch.Tensor) -> float:
    """The fraction of the outline pixels of ``mask (H, W)`` (those with a 4- or 8-neighbour
    outside it) that have a pixel beyond the table (``beyond (H, W)``) in their 3 x 3
    neighbourhood: how much of the region's outline is the table's edge."""
    k = np.ones((3, 3), np.uint8)
    m = mask.detach().cpu().numpy().astype(np.uint8)
    outline = (m > 0) & ~(cv2.erode(m, k) > 0)
    if not outline.any():
        return 0.0
    near = cv2.dilate(beyond.detach().cpu().numpy().astype(np.uint8), k) > 0
    return float(near[outline].mean())


def height_standard_errors(h: torch.Tensor) -> float:
    """How many standard errors of their median the heights ``h (N,)`` (m, finite) stand above
    the table: ``median / (1.2533 sigma / sqrt(N))``, ``sigma`` the spread between their 10th
    and 90th percentiles over 2.563 (a normal's sigma); NaN for fewer than 3 heights, inf for
    heights with no spread above the plane."""
    if h.numel() < 3:
        return math.nan
    hd = h.detach().to(torch.float64)
    q = torch.quantile(hd, torch.tensor([0.1, 0.9], dtype=torch.float64, device=hd.device))
    se = 1.2533 * float(q[1] - q[0]) / 2.563 / math.sqrt(hd.numel())
    med = float(hd.median())
    if se <= 0:
        return math.inf if med > 0 else 0.0
    return med / se


def omit_raised(
    seg: Segmentation, frame: ToFFrame, table: TablePlane, max_height: float
) -> Segmentation:
    """``seg`` with the candidates whose median point stands more than ``max_height`` (m)
    above ``table`` moved to ``omitted`` (reason ``"above_table"``): an object's own surface,
    not a shadow (a shadow reports the table behind the glass)."""
    keep, omitted = [], list(seg.omitted)
    for c in seg.candidates:
        h = table.height[c.mask & frame.valid]
        h = h[torch.isfinite(h)]
        if h.numel() and float(h.median()) > max_height:
            omitted.append(replace(c, omitted="above_table"))
        else:
            keep.append(c)
    if len(keep) == len(seg.candidates):
        return seg
    info = dict(seg.info)
    info["above_table"] = len(seg.candidates) - len(keep)
    return replace(seg, candidates=keep, omitted=omitted, info=info)


def _reconstruct(
    frame1: ToFFrame,
    frame2: ToFFrame,
    det_mask: torch.Tensor,
    mask2: torch.Tensor,
    match: Match,
    seg1: Segmentation,
    T: torch.Tensor,
    cfg: ReconstructParams,
    unknown: tuple[torch.Tensor, torch.Tensor] | None = None,
    lift_from: Cylinder | None = None,
) -> tuple[torch.Tensor, Cylinder | None]:
    """The blob and the grasp cylinder of one transparent candidate. ``unknown``: per view,
    ``(H, W)`` bool pixels whose shadow state cannot be seen (an object surface above the
    table, other candidates, beyond the table); they take no part in the cylinder fit.
    ``lift_from``: the standing cylinder already fitted to these shadows; instead of fitting
    it again, the lifted solid is fitted (``reconstruct.lift_solid``) and the better kept."""
    q1 = frame1.points.reshape(-1, 3)[match.idx1]
    blob = blob_triangulation(q1, match.uv2, mask2, frame2.points, frame2.valid, T, cfg.max_gap)
    others = torch.zeros_like(det_mask) if unknown is None else unknown[0].clone()
    for c in seg1.candidates:
        if not torch.equal(c.mask, det_mask):
            others |= c.mask
    n, c = table_plane(frame1.points, frame1.valid, det_mask, others, cfg.ring)
    init = (
        blob.to(torch.float64).median(0).values
        if blob.shape[0] >= 3
        else q1.to(torch.float64).mean(0)
    )
    import cv2
    import numpy as np

    rays, labels = [], []
    Td = T.to(torch.float64)
    unknown = unknown or (torch.zeros_like(det_mask), torch.zeros_like(mask2))
    for frame, mask, origin, R, unk in (
        (
            frame1,
            det_mask,
            torch.zeros_like(Td[:3, 3]),
            torch.eye(3, dtype=Td.dtype, device=Td.device),
            unknown[0],
        ),
        (frame2, mask2, Td[:3, 3], Td[:3, :3], unknown[1]),
    ):
        m = mask.detach().cpu().numpy().astype(np.uint8)
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * cfg.ring + 1, 2 * cfg.ring + 1))
        zone = torch.from_numpy(cv2.dilate(m, k) > 0).to(mask.device) & (mask | ~unk)
        vs, us = torch.nonzero(zone, as_tuple=True)
        sel = (
            ((vs + us) % cfg.pixel_stride) == 0
            if cfg.pixel_stride > 1
            else torch.ones_like(vs, dtype=torch.bool)
        )
        vs, us = vs[sel], us[sel]
        Kinv = torch.linalg.inv(frame.K.to(torch.float64))
        pix = torch.stack([us, vs, torch.ones_like(us)], -1).to(torch.float64)
        d = (pix @ Kinv.T) @ R.T
        rays.append((origin.to(n.device), d.to(n.device)))
        labels.append(mask[vs, us])
    if lift_from is not None:
        cyl = _lifted_if_better(
            frame1, frame2, det_mask, match, T, rays, labels, n, c, lift_from, cfg
        )
        return blob, cyl
    return blob, fit_upright_cylinder(rays, labels, n, c, init, cfg)


def _lifted_if_better(
    frame1: ToFFrame,
    frame2: ToFFrame,
    det_mask: torch.Tensor,
    match: Match,
    T: torch.Tensor,
    rays: list[tuple[torch.Tensor, torch.Tensor]],
    labels: list[torch.Tensor],
    n: torch.Tensor,
    c: torch.Tensor,
    standing: Cylinder,
    cfg: ReconstructParams,
) -> Cylinder:
    """``reconstruct.lift_solid``: the cylinder fitted to the shadows with solids lifted off
    the table searched too (a wine glass's bowl on its stem), started at the point where the
    centroid rays of the region and of its image in view 2 meet (inside the solid seen
    twice), when its solid stands off the table (bottom above 0) and it leaves
    ``lift_min_gain`` of the shadow pixels fewer unexplained than the ``standing`` fit; else
    ``standing``."""
    vs, us = torch.nonzero(det_mask, as_tuple=True)
    if vs.numel() == 0:
        return standing
    uv1 = torch.stack([us.double().mean(), vs.double().mean()])[None]
    uv2 = apply_homography(match.H.to(uv1), uv1)
    meet = centroid_rays_meet(frame1.K, frame2.K, T, uv1, uv2)[0][0].to(n.device)
    if not bool(torch.isfinite(meet).all()):
        return standing
    lifted = fit_upright_cylinder(rays, labels, n, c, meet, cfg, lifted=True)
    # a standing solid the lifted search finds from its other start is not what it is for
    # (it moved plastic mugs by 7 cm on the seen sets): only a solid off the table replaces
    if lifted.bottom > 0 and lifted.fit_error <= standing.fit_error - cfg.lift_min_gain:
        return lifted
    return standing


def view2_parts(
    cand: Candidate,
    match: Match | None,
    seg1: Segmentation,
    seg2: Segmentation,
    frame1: ToFFrame,
    frame2: ToFFrame,
    p: SegmentParams,
    max_corr_dist: float = 2.0,
    min_correspondences: int = 20,
    margin: int = 3,
) -> list[tuple[Candidate, Match]]:
    """The view-1 parts of a candidate whose matched view-2 region holds several view-2
    candidates, or ``[]``.

    Two glasses one behind the other overlap in view 1 and form one region without a
    concavity between them; the robot's motion moves their shadows by different amounts, so
    view 2 often sees them apart. Each view-2 candidate of the matched region is carried back
    into view 1 by the match's homography; a region pixel takes the candidate whose image
    covers it (the nearest one where none does; a candidate whose image covers less than
    ``defect_min_fraction`` of the region gives its pixels to its neighbours). The parts are
    returned only when there are at least two, each passes the segmentation's shape tests,
    keeps ``defect_min_fraction`` of the region and has ``min_correspondences``, and the
    images cover half of the region. A region within ``margin`` px of the image border is not
    cut (the frame cuts it: its outline is the frame's; a table part at the top border of
    classic seed 3311 was a background false positive).

    Args:
        cand: the view-1 candidate; ``match`` its match (``mask2`` the view-2 region).
        seg1, seg2: the two views' segmentations. frame1, frame2: the two frames.
        p: the segmentation settings. max_corr_dist, min_correspondences, margin
            (``template_margin``): as in :class:`MatchParams`.

    Returns:
        ``(part, match)`` pairs: the part as a :class:`Candidate` (mask ``(H, W)`` bool, on the
        frame's device) and its :class:`Match`: the region's homography onto the view-2
        candidates whose images it holds, with its own correspondences.
    """
    if match is None or match.mask2 is None or match.status != "matched":
        return []
    ins = [k for k, c in enumerate(seg2.candidates) if not bool((c.mask & ~match.mask2).any())]
    inside = [seg2.candidates[k].mask for k in ins]
    if len(inside) < 2:
        return []
    region = cand.mask.cpu().numpy()
    if not _framed(region, margin):
        return []
    H, W = region.shape
    Hm = match.H.detach().cpu().numpy().astype(np.float64)
    cover = np.zeros((len(inside), H, W), bool)
    for k, mk in enumerate(inside):
        # dst(x) = src(H x): view 2's candidate seen from view 1
        w = cv2.warpPerspective(
            mk.cpu().numpy().astype(np.uint8),
            Hm,
            (W, H),
            flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
        )
        cover[k] = (w > 0) & region
    hit = cover.any(0)
    if hit.sum() < 0.5 * region.sum():
        return []
    lab = np.where(hit, cover.argmax(0) + 1, 0)
    # a view-2 piece too small to be a part of its own goes to its neighbours
    small = np.bincount(lab.ravel(), minlength=len(inside) + 1) < (
        p.defect_min_fraction * cand.area
    )
    small[0] = True
    lab = np.where(small[lab], 0, lab)
    if not lab.any():
        return []
    _, (iy, ix) = ndimage.distance_transform_edt(lab == 0, return_indices=True)
    full = np.where(region, lab[iy, ix], 0)
    labels = [k for k in range(1, len(inside) + 1) if bool((full == k).any())]
    pieces = [full == k for k in labels]
    if len(pieces) < 2:
        return []
    ratio = seg1.enhanced.detach().cpu().numpy()
    valid = frame1.valid.cpu().numpy()
    pts = frame1.points.detach().cpu().numpy()
    parts = [_candidate(q, valid, pts, ratio, p, cand.mask.device) for q in pieces]
    if any(c.omitted for c in parts) or min(c.area for c in parts) < (
        p.defect_min_fraction * cand.area
    ):
        return []
    # each view-2 candidate goes with the part its image covers most; the part's match is the
    # region's homography onto those candidates (Eq. 1's correspondences drawn again)
    own = [int(np.argmax([(cover[j] & q).sum() for q in pieces])) for j in range(len(inside))]
    out = []
    for i, (part, lab_i) in enumerate(zip(parts, labels)):
        mask2 = torch.zeros_like(match.mask2)
        for j in range(len(inside)):
            if own[j] == i:
                mask2 |= inside[j]
        if not bool(mask2.any()):
            return []
        uv1, uv2, i1, i2 = correspondences(
            match.H, part.mask, mask2, frame1.valid, frame2.valid, max_corr_dist
        )
        if uv1.shape[0] < min_correspondences:
            return []
        why = f"part {i + 1} of {len(parts)} of a region view 2 sees apart"
        m = Match("matched", ins[lab_i - 1], match.H, match.ecc, uv1, uv2, i1, i2, why, mask2=mask2)
        m.in_place = match.in_place
        m.H_in_place = match.H_in_place
        out.append((part, m))
    return out


def _axes_within_radius(
    base: torch.Tensor, axis: torch.Tensor, other: torch.Tensor, radius: float
) -> bool:
    """Whether the point ``other (3,)`` lies within ``radius`` (m) of the line through
    ``base (3,)`` along the unit ``axis (3,)`` (measured across the axis): two cylinders fitted
    to one solid."""
    d = (other - base).to(torch.float64)
    ax = axis.to(d)
    return float((d - (d @ ax) * ax).norm()) <= radius


def _groups(cylinders: list[Cylinder | None]) -> list[list[int]]:
    """Indices grouped by object: cylinders whose axes lie within the larger radius of each
    other (across the table normal) are one object fitted twice (a glass view 2 segmented in
    pieces); ``None`` (no cylinder could be fitted) stays alone."""
    n = len(cylinders)
    root = list(range(n))

    def find(i: int) -> int:
        while root[i] != i:
            i = root[i]
        return i

    for i in range(n):
        for j in range(i + 1, n):
            a, b = cylinders[i], cylinders[j]
            if a is None or b is None:
                continue
            if _axes_within_radius(a.base, a.axis, b.base, max(a.radius, b.radius)):
                root[find(j)] = find(i)
    out: dict[int, list[int]] = {}
    for i in range(n):
        out.setdefault(find(i), []).append(i)
    return list(out.values())


def _with_reason(reason: str, more: str) -> str:
    """A match's ``reason`` with ``more`` appended (``"; "`` between, none before the first)."""
    return (reason + "; " if reason else "") + more


def claimed_twice(
    targets: list[int | None],
    bases: list[torch.Tensor | None],
    axes: list[torch.Tensor | None],
    radii: list[float],
    rank: list[tuple[float, float]],
) -> set[int]:
    """The accepted detections that report again the solid of a better ranked one: matched onto
    the same view-2 candidate, with a cylinder whose axis lies within the larger radius of the
    better one's (across its axis), as :func:`_groups` calls one object fitted twice.

    Args:
        targets: per accepted detection, the view-2 candidate its match landed on (None: none,
            or view 2's image: never refused).
        bases, axes: ``(3,)`` base point and axis of each detection's cylinder (None: none,
            never refused).
        radii: the cylinders' radii (m).
        rank: per detection, larger is trusted more (the gate's probability, then the region's
            area).

    Returns:
        The indices refused: on each view-2 candidate, every detection but the best ranked
        whose cylinder coincides with the best one's.
    """
    best: dict[int, int] = {}
    for i, t in enumerate(targets):
        if t is None or bases[i] is None:
            continue
        if t not in best or rank[i] > rank[best[t]]:
            best[t] = i
    out: set[int] = set()
    for i, t in enumerate(targets):
        if t is None or bases[i] is None or best[t] == i:
            continue
        j = best[t]
        if _axes_within_radius(bases[j], axes[j], bases[i], max(radii[i], radii[j])):
            out.add(i)
    return out


def one_solid_per_view2_region(dets: list[Detection], frame1: ToFFrame) -> list[Detection]:
    """``dets`` with the transparent detections :func:`claimed_twice` refuses made
    ``no_match`` (their reason says which view-2 candidate, and that another detection
    reports the solid; their points are view 1's measured points, ``frame1``, as for the
    other refusals)."""
    acc = [i for i, d in enumerate(dets) if d.verdict == "transparent"]
    cyl = [dets[i].cylinder for i in acc]
    refused = claimed_twice(
        [dets[i].match.target for i in acc],
        [c.base if c is not None else None for c in cyl],
        [c.axis if c is not None else None for c in cyl],
        [c.radius if c is not None else 0.0 for c in cyl],
        [
            (dets[i].probability if math.isfinite(dets[i].probability) else 0.0,
             float(dets[i].region.sum()))
            for i in acc
        ],
    )  # fmt: skip
    out = list(dets)
    for k in refused:
        d = dets[acc[k]]
        m = replace(d.match)
        m.reason = _with_reason(
            m.reason,
            f"view-2 candidate {m.target} is the match of a detection ranked higher (the gate's "
            "probability, then the region's area), whose cylinder this one's coincides with: "
            "one solid, reported once",
        )
        pts = frame1.points[d.region & frame1.valid]
        out[acc[k]] = replace(d, verdict="no_match", cylinder=None, match=m, points=pts)
    return out


def _joined(
    parts: list[tuple[Candidate, Match]],
    frame1: ToFFrame,
    frame2: ToFFrame,
    enhanced1: torch.Tensor,
    p: SegmentParams,
    max_corr_dist: float,
) -> tuple[Candidate, Match]:
    """One part made of several (their regions and view-2 regions joined)."""
    mask = parts[0][0].mask.clone()
    mask2 = parts[0][1].mask2.clone()
    for c, m in parts[1:]:
        mask |= c.mask
        mask2 |= m.mask2
    cand = _candidate(
        mask.cpu().numpy(),
        frame1.valid.cpu().numpy(),
        frame1.points.detach().cpu().numpy(),
        enhanced1.detach().cpu().numpy(),
        p,
        mask.device,
    )
    m0 = parts[0][1]
    uv1, uv2, i1, i2 = correspondences(m0.H, mask, mask2, frame1.valid, frame2.valid, max_corr_dist)
    m = Match("matched", m0.target, m0.H, m0.ecc, uv1, uv2, i1, i2, m0.reason, mask2=mask2)
    m.in_place = m0.in_place
    m.H_in_place = m0.H_in_place
    return cand, m


def detect(
    frame1: ToFFrame,
    frame2: ToFFrame,
    T_view1_view2: torch.Tensor,
    config: ToFConfig | None = None,
) -> DetectionResult:
    """Detect and reconstruct transparent objects from two ToF views.

    Args:
        frame1, frame2: the two frames (same size; NaN depths are masked).
        T_view1_view2: ``(4, 4)`` rigid motion of the camera, ``p_view1 = T @ p_view2``.
        config: thresholds and settings (:func:`load_config`); defaults if None.

    Returns:
        A :class:`DetectionResult`; a scene without dark regions gives no detections.

    Raises:
        ShapeError: frames of different sizes or sensors. CalibrationError: a pose that is
        not rigid, or that does not carry view 2's table plane onto view 1's (says by how
        much). NoTableError: a frame without usable measurements (all invalid or saturated)
        or without a table plane.
    """
    cfg = config or ToFConfig()
    validate_inputs(frame1, frame2, T_view1_view2)
    frame1, frame2 = _pair_frame(frame1), _pair_frame(frame2)
    T = T_view1_view2.to(device=frame1.amplitude.device, dtype=torch.float64)
    check_frame(frame1, "view 1", cfg.table)
    check_frame(frame2, "view 2", cfg.table)
    workers = cfg.match.workers or torch.get_num_threads()

    def per_view(fn: Any, *args: tuple[Any, ...]) -> list[Any]:
        """``fn`` on both views, on two threads when ``workers`` allows (each reads only its
        own view: the same results either way; view 1's error is raised first)."""
        if workers < 2:
            return [fn(*a) for a in zip(*args)]
        with ThreadPoolExecutor(max_workers=2) as pool:
            return list(pool.map(fn, *args))

    def segmented(frame: ToFFrame, table: TablePlane) -> Segmentation:
        """One view's candidates: its background support, segmentation and refinement."""
        support = background_support(frame, table, cfg.table)
        seg = segment(frame, cfg.segment, support=support, exclude=table.beyond)
        return refine_segmentation(seg, frame, table, cfg.segment, cfg.table)

    table1, table2 = per_view(
        lambda f, n: fit_table(f, cfg.table, n), (frame1, frame2), ("view 1", "view 2")
    )
    check_pose_against_tables(table1, table2, T, cfg.table)
    seg1, seg2 = per_view(segmented, (frame1, frame2), (table1, table2))
    if cfg.match.view2_on_table:
        seg2 = omit_raised(seg2, frame2, table2, cfg.table.max_shadow_height)
    # an object's own surface (above the table) takes no part in the alignment of a shadow
    ignore = tuple(t.beyond | (t.height > cfg.table.object_height) for t in (table1, table2))
    clf = CandidateClassifier.from_params(cfg.classify) if cfg.classify.enabled else None
    # view 2's images and masks as the matching reads them, converted once for all candidates
    mctx = match_context(frame2, seg2, seg1.enhanced, cfg.match, ignore)
    mctx_enhanced = seg1.enhanced
    static1 = None
    if cfg.reconstruct.max_static_share < 1:
        # view 1's pixels dark at the same table point in both views (albedo does not move)
        H_table = plane_homography(
            frame1.K, frame2.K, T, table1.normal, -table1.offset * table1.normal
        )
        static1 = static_dark(
            seg1.enhanced, seg2.enhanced, H_table, cfg.reconstruct.static_level, ignore[1]
        )

    albedo1 = albedo_support1 = None
    if math.isfinite(cfg.reconstruct.max_albedo_ratio):
        # view 1's amplitude over its table plane's falloff, and the table pixels of no candidate
        # that stand for the table around a region
        albedo1 = table_albedo(frame1.amplitude, frame1.K, table1.normal, table1.offset)
        albedo_support1 = background_support(frame1, table1, cfg.table) & frame1.valid
        for c in seg1.candidates:
            albedo_support1 = albedo_support1 & ~c.mask

    def static_of(mask: torch.Tensor) -> tuple[float, float]:
        """The share of ``mask`` static dark and the median height of those pixels' points."""
        if static1 is None:
            return math.nan, math.nan
        sm = static1 & mask
        h = table1.height[sm & frame1.valid]
        h = h[torch.isfinite(h)]
        share = float(sm.sum()) / max(int(mask.sum()), 1)
        return share, float(h.median()) if h.numel() else math.nan

    def reconstruct(
        cand: Candidate, seg1: Segmentation, m: Match, lift_from: Cylinder | None = None
    ) -> tuple[torch.Tensor, Cylinder | None]:
        """The blob and cylinder of a matched view-1 candidate (``lift_from``: its standing
        cylinder, the lifted solid fitted instead and the better kept)."""
        mask2 = m.mask2 if m.mask2 is not None else seg2.candidates[m.target].mask
        unknown = []
        for table, seg, own in ((table1, seg1, cand.mask), (table2, seg2, mask2)):
            unk = table.beyond | (table.height > cfg.table.object_height)
            for c in seg.candidates:
                unk = unk | c.mask
            for c in seg.omitted:
                if c.omitted == "above_table":
                    unk = unk | c.mask
            unknown.append(unk & ~own)
        return _reconstruct(
            frame1,
            frame2,
            cand.mask,
            mask2,
            m,
            seg1,
            T,
            cfg.reconstruct,
            tuple(unknown),
            lift_from,
        )

    def raised(cand: Candidate) -> tuple[bool, torch.Tensor]:
        """Whether the candidate's median point stands above ``max_shadow_height``, and the
        heights of its points above view 1's table."""
        h = table1.height[cand.mask & frame1.valid]
        h = h[torch.isfinite(h)]
        return bool(h.numel() and float(h.median()) > cfg.table.max_shadow_height), h

    def matched(
        cand: Candidate, seg1: Segmentation, exclude: frozenset[int] = frozenset()
    ) -> Match:
        """The match of a view-1 candidate into view 2 (``exclude``: view-2 candidates given to
        other view-1 candidates)."""
        return match_candidate(
            frame1,
            frame2,
            cand,
            seg2,
            T,
            seg1.enhanced,
            cfg.match,
            ignore,
            table1.normal,
            table1.offset,
            context=mctx if seg1.enhanced is mctx_enhanced else None,
            exclude=exclude,
        )

    def one(
        cand: Candidate, seg1: Segmentation, m: Match | None = None, part: bool = False
    ) -> Detection:
        """The detection of one view-1 candidate (``seg1``: the candidates it is among;
        ``part``: a part of a region cut along view 2's pieces, :func:`view2_parts`)."""
        up, h = raised(cand)
        if up:
            # the shadow of a glass reports the table behind it: points standing above the
            # table are an object's own surface (or a shadow on one, which the upright-cylinder
            # model cannot reconstruct)
            m = Match.unmatched(
                "no_match",
                torch.eye(3, dtype=torch.float64),
                f"points {100 * float(h.median()):.1f} cm above the table: not a shadow",
                device=frame1.amplitude.device,
            )
            pts1 = frame1.points[cand.mask & frame1.valid]
            return Detection(cand.mask, "opaque", {}, pts1, "segmented", None, m, cand.centroid)
        if m is None:
            m = matched(cand, seg1)
        pts1 = frame1.points[cand.mask & frame1.valid]
        if m.status != "matched":
            # seen in place in view 2: the surface is where it was measured (opaque)
            verdict = "opaque" if m.status == "in_place" else m.status
            return Detection(cand.mask, verdict, {}, pts1, "segmented", None, m, cand.centroid)
        q1 = frame1.points.reshape(-1, 3)[m.idx1]
        q2 = frame2.points.reshape(-1, 3)[m.idx2]
        checks = run_checks(q1, q2, m.uv2, T, frame2.K, cfg.checks, table1.normal)
        dip = math.nan
        if cfg.reconstruct.max_dark_in_place < 1 and m.H_in_place is not None:
            dip = dark_in_place(
                cand.mask,
                m.mask2 if m.mask2 is not None else seg2.candidates[m.target].mask,
                m.H_in_place,
                seg2.enhanced,
                ignore[1],
                cand.mean_ratio,
                cfg.match.template_margin,
            )
        s_share, s_height = static_of(cand.mask)
        stage = "matched"
        for name in CHECK_NAMES:
            if not checks[name].passed:
                break
            stage = name
        prob = math.nan
        if clf is None:
            transparent = stage == CHECK_NAMES[-1]
        else:
            x = candidate_features(
                {k: v.score for k, v in checks.items()},
                m.ecc,
                int(m.uv1.shape[0]),
                cand.area,
                cand.mean_ratio,
                cand.solidity,
                cand.valid_fraction,
                cfg.checks.twist_max,
                checks["twist"].bound_score if cfg.classify.twist_ok_about_normal else math.nan,
            )
            prob = float(clf.probability(torch.tensor([x], dtype=torch.float64))[0])
            transparent = gate_accepts(
                prob,
                checks["offset"].passed,
                checks["between"].passed,
                checks["twist"].bound_score,
                cfg.classify,
                cfg.checks.twist_max,
            )
        if not transparent:
            return Detection(
                cand.mask, "opaque", checks, pts1, stage, None, m, cand.centroid, prob,
                dark_in_place=dip, static_share=s_share, static_height=s_height,
            )  # fmt: skip
        rp = cfg.reconstruct
        edge = (
            table_edge_fraction(cand.mask, table1.beyond)
            if math.isfinite(rp.max_detection_height)
            or math.isfinite(rp.max_detection_height_se)
            or rp.refuse_table_edge_at_radius_bound < 1
            else math.nan
        )
        alb = math.nan
        if albedo1 is not None:
            alb = albedo_ratio(albedo1, cand.mask & frame1.valid, albedo_support1, *rp.albedo_ring)
        refusal = None
        if alb > rp.max_albedo_ratio:
            # a glass's shadow is the table seen through its walls (at most T_F^4 of its light
            # comes back); a region as bright in albedo as the table around it is that table,
            # dark in the image by the falloff or a neighbour's multipath
            refusal = (
                f"its table albedo {alb:.2f} times that of the table around it (a shadow's at "
                f"most {rp.max_albedo_ratio:g}): the table itself, dark by the falloff"
            )
        if refusal is None and math.isfinite(rp.max_detection_height) and edge == 0:
            hm = float(h.median()) if h.numel() else -math.inf
            if hm > rp.max_detection_height:
                # a shadow reports the table behind the glass: its points lie on the plane or
                # behind it; away from the table's edge (no wall behind), points standing
                # above it are an object's own surface
                refusal = (
                    f"points {100 * hm:.2f} cm above the table, away from its edge (at most "
                    f"{100 * rp.max_detection_height:g}): not a shadow"
                )
        if refusal is None and math.isfinite(rp.max_detection_height_se) and edge == 0:
            z = height_standard_errors(h)
            if z > rp.max_detection_height_se:
                # the same measurement against its own noise: the median of N heights of
                # spread sigma is known to 1.25 sigma / sqrt(N); a median standing many of
                # those above the plane is a surface above the table, not the table behind
                # a glass
                refusal = (
                    f"points {100 * float(h.median()):.2f} cm above the table, {z:.1f} standard "
                    f"errors of their median (at most {rp.max_detection_height_se:g}), away "
                    "from its edge: not a shadow"
                )
        if refusal is None and dip > rp.max_dark_in_place:
            # a shadow moves with its glass: the table it covered in view 1 is bright in view 2
            # away from the glass; a region whose own place stays dark in view 2 is dark by
            # its surface (a dark band or squares of the table), not a glass's shadow
            refusal = (
                f"{100 * dip:.0f} % of its own place in view 2, away from the matched region, "
                f"stays dark (at most {100 * rp.max_dark_in_place:g} %): not a moving shadow"
            )
        if (
            refusal is None
            and s_share > rp.max_static_share
            and not s_height < -rp.min_static_depth
        ):
            # albedo does not move: a region dark at the same table point in both views, whose
            # points lie on the table (not behind it, as seen through a glass's walls), is dark
            # by its surface (a dark band or squares of the table), not a glass's shadow
            refusal = (
                f"{100 * s_share:.0f} % of its pixels dark at the same table point in both views "
                f"(at most {100 * rp.max_static_share:g} %), their points "
                f"{100 * s_height:.2f} cm from the table (a shadow's at least "
                f"{100 * rp.min_static_depth:g} cm behind it): dark by its surface"
            )
        if refusal is not None:
            m.reason = _with_reason(m.reason, refusal)
            return Detection(
                cand.mask, "no_match", checks, pts1, stage, None, m, cand.centroid, prob,
                dark_in_place=dip, static_share=s_share, static_height=s_height,
                albedo_ratio=alb,
            )  # fmt: skip
        blob, cyl = reconstruct(cand, seg1, m)
        above = centroid_above_top(cand, m, cyl)
        refusal = None
        if above > cfg.reconstruct.max_centroid_above_top:
            # one solid seen twice: the rays of its silhouette centroids meet inside it; meeting
            # far above the top of the cylinder that explains both shadows, the view-2 region
            # is another object's shadow (or no shadow at all)
            refusal = (
                f"centroid rays meet {100 * above:.1f} cm above the top of the fitted cylinder "
                f"(at most {100 * cfg.reconstruct.max_centroid_above_top:g}): a mismatch"
            )
        elif (
            cfg.reconstruct.refuse_framed_at_radius_bound
            and cyl is not None
            and cyl.radius >= cfg.reconstruct.radius_range[1] - 1e-9
            and not _framed(cand.mask.detach().cpu().numpy(), cfg.match.template_margin)
        ):
            # the frame cuts the region (its outline there is the frame's) and the cylinder
            # that best explains both shadows is the widest searched: not one graspable solid
            refusal = (
                f"the image border cuts the region and its cylinder reaches the largest radius "
                f"searched ({100 * cyl.radius:.1f} cm): not one solid's shadow"
            )
        elif (
            rp.refuse_framed_at_height_bound
            and cyl is not None
            and cyl.height <= rp.height_range[0] + 1e-6
            and not _framed(cand.mask.detach().cpu().numpy(), cfg.match.template_margin)
        ):
            # the frame cuts the region and the cylinder that best explains both shadows is the
            # lowest searched: held by the search's bound, not by a solid
            refusal = (
                f"the image border cuts the region and its cylinder is the lowest height "
                f"searched ({100 * cyl.height:.1f} cm): not one solid's shadow"
            )
        elif (
            rp.refuse_part_at_radius_bound
            and part
            and cyl is not None
            and cyl.radius >= rp.radius_range[1] - 1e-9
        ):
            # a part cut along view 2's pieces (the cut is its outline there) whose cylinder is
            # the widest searched
            refusal = (
                f"a part of a region view 2 sees apart whose cylinder reaches the largest radius "
                f"searched ({100 * cyl.radius:.1f} cm): not one solid's shadow"
            )
        elif (
            rp.refuse_table_edge_at_radius_bound < 1
            and edge >= rp.refuse_table_edge_at_radius_bound
            and cyl is not None
            and cyl.radius >= rp.radius_range[1] - 1e-9
        ):
            # the table's edge cuts the region (that part of its outline is the edge's) and
            # the cylinder that best explains both shadows is the widest searched
            refusal = (
                f"{100 * edge:.0f} % of the region's outline runs along the table's edge and "
                f"its cylinder reaches the largest radius searched ({100 * cyl.radius:.1f} "
                "cm): not one solid's shadow"
            )
        if refusal is not None:
            m.reason = _with_reason(m.reason, refusal)
            return Detection(
                cand.mask, "no_match", checks, pts1, stage, None, m, cand.centroid, prob, above,
                dark_in_place=dip, static_share=s_share, static_height=s_height,
                albedo_ratio=alb,
            )  # fmt: skip
        return Detection(
            cand.mask,
            "transparent",
            checks,
            blob.to(frame1.points.dtype),
            stage,
            cyl,
            m,
            cand.centroid,
            prob,
            above,
            dip,
            s_share,
            s_height,
            alb,
        )

    def centroid_above_top(cand: Candidate, m: Match, cyl: Cylinder | None) -> float:
        """How far (m) the centroid rays of a match meet above the top of its cylinder."""
        if cyl is None:
            return math.nan
        uv = torch.tensor([cand.centroid], dtype=torch.float64)
        axis = cyl.axis.detach().cpu().to(torch.float64)
        base = cyl.base.detach().cpu().to(torch.float64)
        h, _ = centroid_height(
            frame1.K.cpu(),
            frame2.K.cpu(),
            T.cpu(),
            uv,
            apply_homography(m.H.cpu(), uv),
            axis,
            -(axis * base).sum(),
        )
        return float(h[0]) - float(cyl.height) if torch.isfinite(h[0]) else math.nan

    # the candidates' matches, made at once on several threads (each reads only the pair; the
    # same matches as one after the other)
    todo = [i for i, c in enumerate(seg1.candidates) if not raised(c)[0]]
    pre: dict[int, Match] = {}
    if workers > 1 and len(todo) > 1:
        mctx.homography_parts(frame1.K, frame2.K, T)  # filled once, before the threads read it
        with ThreadPoolExecutor(max_workers=min(workers, len(todo))) as pool:
            ms = pool.map(lambda i: matched(seg1.candidates[i], seg1), todo)
            pre = dict(zip(todo, ms))
    if cfg.match.one_to_one_shared > 0 and len(todo) > 1:
        # one view-2 shadow per view-1 candidate: a shadow two candidates claim on the same
        # pixels goes to the better joint cost, the other is matched again without it
        for i in todo:
            if i not in pre:
                pre[i] = matched(seg1.candidates[i], seg1)
        pre = one_to_one_matches(
            {i: seg1.candidates[i].mask for i in todo},
            pre,
            lambda i, ex: matched(seg1.candidates[i], seg1, ex),
            (frame2.height, frame2.width),
            cfg.match.one_to_one_shared,
            cfg.match.centroid_gap_tie,
            cfg.match.one_to_one_max_gap,
        )
    dets: list[Detection] = []
    kept: list[Candidate] = []
    for i, cand in enumerate(seg1.candidates):
        det = one(cand, seg1, pre.get(i))
        parts = (
            view2_parts(
                cand,
                det.match,
                seg1,
                seg2,
                frame1,
                frame2,
                cfg.segment,
                cfg.match.max_corr_dist,
                cfg.match.min_correspondences,
                cfg.match.template_margin,
            )
            if cfg.match.split_by_view2 and det.match is not None
            else []
        )
        if parts:
            # the decision rests on the parts' cylinders, whatever the checks say
            others = [c for c in seg1.candidates if c is not cand]
            seg_p = replace(seg1, candidates=others + [q for q, _ in parts])
            cyls = [reconstruct(q, seg_p, mq)[1] for q, mq in parts]
            groups = _groups(cyls)
            if sum(cyls[g[0]] is not None for g in groups) >= 2:
                for g in groups:
                    if len(g) == 1:
                        q, mq = parts[g[0]]
                        kept.append(q)
                        dets.append(one(q, seg_p, mq, part=True))
                        continue
                    q, mq = _joined(
                        [parts[i] for i in g],
                        frame1,
                        frame2,
                        seg1.enhanced,
                        cfg.segment,
                        cfg.match.max_corr_dist,
                    )
                    kept.append(q)
                    dets.append(one(q, seg_p, mq, part=True))
                continue
        kept.append(cand)
        dets.append(det)
    seg1 = replace(seg1, candidates=kept)
    if cfg.reconstruct.one_solid_per_view2_region:
        dets = one_solid_per_view2_region(dets, frame1)
    if cfg.reconstruct.lift_solid:
        # after every decision (the refusals after the fit and the one-solid test rest on
        # the standing cylinder): only the reported grasp cylinder moves
        for i, d in enumerate(dets):
            if d.verdict == "transparent" and d.cylinder is not None and d.match is not None:
                cand = next((c for c in kept if c.mask is d.region), None)
                if cand is not None:
                    dets[i] = replace(d, cylinder=reconstruct(cand, seg1, d.match, d.cylinder)[1])
    return DetectionResult(dets, seg1, seg2)


__all__ = [
    "STAGES",
    "ToFConfig",
    "load_config",
    "default_config_path",
    "Detection",
    "DetectionResult",
    "validate_inputs",
    "detect",
    "omit_raised",
    "one_solid_per_view2_region",
    "claimed_twice",
    "height_standard_errors",
    "table_edge_fraction",
    "view2_parts",
]
