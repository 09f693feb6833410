"""Point clouds per view pair: the surface stage on front/back pairs of a turntable capture.

A pair is two views whose turntable angles differ by ``pi`` (to within ``tol_deg``): the
surface stage (:func:`torchrecon.surface.reconstruct_pairs`, position-normal consistency)
gives both surfaces of the object from them. The front points of both views of each pair, with
their PCA normals (which face the camera, i.e. point out of the object), are merged across
the pairs into one oriented point cloud in the object frame: the data ``p_i`` of point
consolidation. The surface stage costs about 90 s per pair at 256 x 256, so the pairs used
(``n_pairs``, spread evenly over the available ones) and the resolution (``stride``: every
``stride``-th pixel of the correspondences) are settings; docs/fullmodel.md measures what each
costs in accuracy.

Two filters, each counted per pair: a front point whose PNC residual ``1 - |P . S|`` (its PCA
normal against its Snell normal) is above ``max_residual`` is dropped (on the concave test
shapes most of the surface stage's points are far off, and the residual is what tells them
apart: docs/fullmodel.md), and so is a point outside the visual hull by more than
``hull_margin`` voxels (the hull contains the object).

The start of each pair (``init``): by default the visual hull's depth maps of both views
(:func:`hull_start_depths`), integrated from the refraction normals
(:func:`normals_start_depths`), which finds the concavities the hull fills (a local method like
the surface stage does not move a map from the hull's lid down into a hollow).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import torch

from torchrecon.config import Settings, setting
from torchrecon.errors import CalibrationError, TorchreconError
from torchrecon.fullmodel.hull import VisualHull, hull_depth, hull_ray_entries
from torchrecon.shape_check import check_shape
from torchrecon.surface import PNCConfig, RayCorrespondences, SurfaceResult, reconstruct_pairs


def short_pnc() -> PNCConfig:
    """The earlier short schedule of the pairs (strides 2, 1; 40 + 30 iterations; one search
    round of 12): about half the time of :func:`pair_pnc`, biased (docs/fullmodel.md)."""
    return PNCConfig(strides=(2, 1), iters=(40, 30), search_rounds=1, search_inner=12)


def pair_pnc() -> PNCConfig:
    """The pairs' default schedule: the surface stage's own search, refinement and denoising
    (``PNCConfig()``) on two levels (strides 2, 1; 100 + 60 iterations) instead of three. From
    the hull's start the coarsest level (stride 4) is not needed, and at small sizes it is what
    fails (too few pixels for the rays to meet the other view's surface); docs/fullmodel.md
    measures the choice. With the robust PNC term at ``robust_scale=1e-4`` (the sharp edges'
    outlier pixels no longer pull the maps along a flat direction: the quick bench's saddle 65
    -> 34 % of the hull's error, the dish 56 -> 55 %, the convex shape 56 -> 50 %,
    docs/fullmodel.md); the surface stage's own default stays the plain mean."""
    return PNCConfig(strides=(2, 1), iters=(100, 60), robust_scale=1e-4)


def preset_pnc(
    preset: Mapping[str, Any], base: PNCConfig | None = None, where: str = "surface preset"
) -> PNCConfig:
    """A surface-stage preset (e.g. ``configs/surface/converged.yaml``, as a mapping) laid over
    the pairs' schedule ``base`` (default :func:`pair_pnc`): the preset's fields replace
    ``base``'s, the others (the pairs' two levels, ``robust_scale``) stay.

    A preset written for the surface stage's own levels (per-level ``iters`` or
    ``lbfgs_iters`` without ``strides``: the default strides 4, 2, 1) is fitted to ``base``'s
    strides by :func:`drop_coarsest_level`, as the pairs fit ``PNCConfig()``: the first level
    kept takes the dropped level's iteration count, negative ``refine_levels`` stay. E.g. the
    converged preset (iters 100, 60, 0; refine at level -2) on the pairs' strides (2, 1): iters
    (100, 0), the index refined on the stride-2 level, the finest level polished by L-BFGS.
    A preset that names ``strides`` keeps its own levels.

    Raises:
        TorchreconError: one line naming ``where`` for a field the surface stage does not
            have or a bad value, or when ``base``'s strides are not the finest of the
            preset's."""
    base = base or pair_pnc()
    d = {k: v for k, v in preset.items() if k not in ("format", "version")}
    merged = {**base.to_dict(), **d}
    per_level = "strides" not in d and ("iters" in d or "lbfgs_iters" in d)
    if per_level:
        merged["strides"] = list(PNCConfig().strides)
        if "lbfgs_iters" not in d:
            merged["lbfgs_iters"] = []
    try:
        cfg = PNCConfig.from_dict(merged, where)
    except TorchreconError as e:  # the stage's own cross-field checks do not name the file
        if str(e).startswith(where):
            raise
        raise TorchreconError(f"{where}: {e}") from e
    if per_level:
        while len(cfg.strides) > len(base.strides):
            nxt = drop_coarsest_level(cfg)
            assert nxt is not None  # more than one level left
            cfg = nxt
        if tuple(cfg.strides) != tuple(base.strides):
            raise TorchreconError(
                f"{where}: expected the pairs' strides {tuple(base.strides)} to be the finest of "
                f"the preset's {tuple(PNCConfig().strides)}, found {tuple(cfg.strides)}"
            )
    return cfg


@dataclass
class PairSettings(Settings):
    """Settings of :func:`pair_point_clouds`."""

    n_pairs: int = setting(2, "front/back pairs given to the surface stage (0: all)", min=0)
    stride: int = setting(
        1, "every stride-th pixel of the correspondences goes to the surface stage", min=1, max=16
    )
    tol_deg: float = setting(1.0, "how near to 180 degrees apart a pair's angles must be", gt=0)
    hull_margin: float = setting(
        1.0,
        "points farther outside the hull than this many voxels are dropped (the true surface "
        "lies within a voxel of the hull's voxel distance: docs/fullmodel.md)",
        min=0,
    )
    max_residual: float | None = setting(
        1e-2,
        "keep a front point only where its PNC residual 1 - |P . S| (PCA vs Snell normal) is "
        "below this (None: keep all)",
        gt=0,
    )
    init: str = setting(
        "normals",
        "the surface stage's start: 'normals' (the visual hull's depth maps, then the depths "
        "integrated from the refraction normals, anchored at the silhouette's rim), 'hull' (the "
        "hull's depth maps of both views) or 'pnc' (the surface stage's own init, pnc.init)",
        choices=("normals", "hull", "pnc"),
    )
    start_rounds: int = setting(
        4, "rounds of the 'normals' start (each integrates both views once)", min=1, max=50
    )
    ior: float | None = setting(
        None,
        "a known refractive index: the surface stage keeps it fixed (None: the stage estimates "
        "it per pair)",
        gt=1.0,
    )
    path_check: bool = setting(
        False,
        "drop the pixels whose camera ray or incident ray enters the visual hull more than "
        "once (not a two-refraction path) before the surface stage",
    )
    coarse_fallback: bool = setting(
        True,
        "solve a pair again without its coarsest level when the surface stage refuses it "
        "because the incident rays do not meet the other view's coarse surface",
    )
    stuck_ior: float = setting(
        0.002,
        "a pair whose estimated index ends within this of its start (pnc.ior_init) while "
        "another pair's index moved further is solved again with its index fixed at the median "
        "of the pairs that moved (one object, one material: an edge-on pair's energy can be "
        "flat in the index); 0: off",
        min=0,
        max=0.5,
    )
    pack_pairs: bool = setting(
        False,
        "solve all pairs in one call of the surface stage (reconstruct_pairs packs them); a "
        "refused batch is solved again pair by pair (with the coarse-level fallback). Off: at "
        "256 x 256 the packed profile searches ended at other indices than the pairs solved "
        "alone and the run was not faster (docs/fullmodel.md)",
    )
    hull_offset: float | None = setting(
        0.25,
        "a view of a pair whose front points lie outside the visual hull by a median signed "
        "distance above this many voxels is moved inward along its normals until that median "
        "is hull_offset_target voxels (the hull contains the object: such a view is biased "
        "outward, e.g. the surface stage under ray noise; docs/fullmodel.md); None: off",
        min=0,
        max=10,
    )
    hull_offset_target: float = setting(
        0.1,
        "where hull_offset moves a biased view's median signed distance to the hull, in voxels "
        "(the true surface's median: 0.07-0.12 voxels on the 256 px test shapes)",
        min=0,
        max=10,
    )
    hull_offset_extra: float | None = setting(
        None,
        "hull_offset's trigger for the extra_pairs' views, in voxels (at least "
        "hull_offset_target): the noisy ring's extra views lie 0.12-0.35 mm outside the hull, "
        "below the 0.25-voxel trigger (docs/fullmodel.md); None: hull_offset's",
        min=0,
        max=10,
    )
    ior_agree: float | None = setting(
        None,
        "one object, one material: where the estimated pairs' indices spread more than this, "
        "every estimated pair is solved again at each of their indices with the index fixed and "
        "all of them keep the index whose summed surface-stage energy over the pairs is lowest "
        "(the extra pairs are then solved at it too): at 48 x 48 the convex shape's second "
        "pair estimated 1.455 for 1.5 and its points, and the extra pairs' at that index, lay "
        "0.7-1.2 mm inside; 0.03 (ten times the surface stage's index target) acts on none of "
        "the 256 px rows recorded, whose estimated indices agree within 0.015 "
        "(docs/fullmodel.md); None: off",
        gt=0,
        max=0.5,
    )
    extra_pairs: int = setting(
        0,
        "further pairs solved after the n_pairs ones with the index FIXED at the median of "
        "theirs (estimate_ior off, no profile searches: a fraction of an estimated pair's cost), "
        "spread over the angles the n_pairs pairs leave (select_extra_pairs); 0: none",
        min=0,
    )
    extra_max_rejected: float | None = setting(
        None,
        "drop an extra pair whose share of solved front points rejected by the residual filter "
        "and the hull margin is above this (its two-refraction fit fails over that much of its "
        "views, e.g. rays that cross the object four times, and the points kept beside the "
        "rejected ones are not trusted either); 0.3 drops the 256 px dish's two oblique extra "
        "pairs (34-37 %) and none of the ring's and figurine's (at most 29 %): "
        "docs/fullmodel.md; None: keep every extra pair",
        gt=0,
        max=1,
    )
    extra_rejected_ratio: float | None = setting(
        None,
        "drop an extra pair whose rejected share is above this many times the estimated pairs' "
        "pooled one (the object's own rate: thin limbs and sharp edges fail the filters on every "
        "pair); 3 drops the 256 px dish's and saddle's oblique extra pairs and none of the "
        "ring's and figurine's: docs/fullmodel.md; None: off",
        gt=1,
        max=100,
    )
    extra_rejected_floor: float = setting(
        0.1,
        "extra_rejected_ratio drops an extra pair only when its rejected share is also above "
        "this: where the estimated pairs' filters reject next to nothing, a small multiple of "
        "it is no evidence (the 256 px convex shape's pooled 0.02 % made the limit 0.07 % and "
        "dropped all four good extra pairs at 0.5-0.7 %; good pairs reject 0.5-29 %, the bad "
        "ones measured 22-37 %: docs/fullmodel.md)",
        min=0,
        lt=1,
    )
    extra_rejected_excess: float | None = setting(
        None,
        "drop an extra pair whose rejected share s is above the estimated pairs' pooled share "
        "b by this share of what b leaves, (s - b) / (1 - b) > value (noise-aware: noise "
        "raises every pair's share, and the ratio test's R x b then lets the bad pairs "
        "through); 0.21 drops the noisy 256 px dish's and saddle's oblique extra pairs "
        "(23-27 %) and none of the noisy ring's and figurine's (at most 18.6 %): "
        "docs/fullmodel.md; None: off",
        gt=0,
        lt=1,
    )
    pnc: PNCConfig = field(default_factory=pair_pnc)

    def validate(self) -> None:
        if self.hull_offset is not None and self.hull_offset_target > self.hull_offset:
            raise TorchreconError(
                f"hull_offset_target: expected at most hull_offset ({self.hull_offset} voxels), "
                f"found {self.hull_offset_target}"
            )
        if self.hull_offset_extra is not None and self.hull_offset_target > self.hull_offset_extra:
            raise TorchreconError(
                f"hull_offset_extra: expected at least hull_offset_target "
                f"({self.hull_offset_target} voxels), found {self.hull_offset_extra}"
            )


def drop_coarsest_level(cfg: PNCConfig) -> PNCConfig | None:
    """``cfg`` without its first (coarsest) level, or ``None`` with one level left.

    The new first level keeps the first level's iteration count (it runs the profile search);
    the later levels keep theirs; non-negative ``refine_levels`` shift down by one (negative
    ones count from the finest and stay)."""
    if len(cfg.strides) < 2:
        return None
    iters = (cfg.iters[0], *cfg.iters[2:])
    lbfgs = (cfg.lbfgs_iters[0], *cfg.lbfgs_iters[2:]) if cfg.lbfgs_iters else ()
    refine = tuple(sorted({max(k - 1, 0) if k >= 0 else k for k in cfg.refine_levels}))
    return replace(
        cfg, strides=tuple(cfg.strides[1:]), iters=iters, lbfgs_iters=lbfgs,
        refine_levels=refine,
    )  # fmt: skip


def _rays_miss(e: TorchreconError) -> bool:
    """The surface stage's refusal of a pair whose incident rays do not meet the other view's
    surface (at the first level; :func:`torchrecon.surface.reconstruct`)."""
    return isinstance(e, CalibrationError) and "never meet the other view" in str(e)


def pair_config(settings: PairSettings) -> PNCConfig:
    """The surface stage's settings for the pairs: ``settings.pnc``, with a known index
    (``settings.ior``) kept fixed."""
    cfg = settings.pnc
    if settings.ior is not None:
        cfg = replace(cfg, estimate_ior=False, ior_init=float(settings.ior))
    return cfg


def select_pairs(
    angles: Sequence[float | None], n_pairs: int = 0, tol_deg: float = 1.0
) -> list[tuple[int, int]]:
    """Front/back pairs ``(a, b)`` of views whose angles (radians, ``None`` for a view without
    correspondences) differ by ``pi`` to within ``tol_deg``; each view in one pair at most, the
    front the one with the smaller angle modulo ``2 pi``. ``n_pairs > 0`` keeps that many,
    spread evenly over the pairs found (sorted by the front's angle)."""
    tol = math.radians(tol_deg)
    items = [(i, a % (2 * math.pi)) for i, a in enumerate(angles) if a is not None]
    used: set[int] = set()
    pairs = []
    for i, a in sorted(items, key=lambda t: t[1]):
        if i in used:
            continue
        best, best_err = None, tol
        for j, b in items:
            if j == i or j in used:
                continue
            err = abs((b - a - math.pi + math.pi) % (2 * math.pi) - math.pi)
            if err <= best_err:
                best, best_err = j, err
        if best is not None:
            pairs.append((i, best))
            used.update((i, best))
    if n_pairs and len(pairs) > n_pairs:
        pick = sorted({int(round(k * len(pairs) / n_pairs)) for k in range(n_pairs)})
        pairs = [pairs[k] for k in pick]
    return pairs


def select_extra_pairs(
    angles: Sequence[float | None],
    base: Sequence[tuple[int, int]],
    n_extra: int,
    tol_deg: float = 1.0,
) -> list[tuple[int, int]]:
    """Up to ``n_extra`` front/back pairs of ``angles`` (as :func:`select_pairs`) that are not in
    ``base``, spread over the angles ``base`` leaves: where the pairs of :func:`select_pairs`
    with ``len(base) + n_extra`` hold all of ``base``, the others of them (with 2 base pairs at
    0 and 90 degrees of 72 views: 2 extra at 45 and 135, 4 at 30, 60, 120, 150); else, one at a
    time, the pair whose front angle lies farthest (modulo 180 degrees: a pair sees both sides)
    from those taken (1 extra: 45). Sorted by the front's angle."""
    if n_extra <= 0:
        return []
    every = select_pairs(angles, 0, tol_deg)
    taken = set(base)
    spread = select_pairs(angles, len(base) + n_extra, tol_deg)
    out = [p for p in spread if p not in taken] if taken <= set(spread) else []
    out = out[:n_extra]
    taken.update(out)

    def front(p: tuple[int, int]) -> float:
        return float(angles[p[0]]) % math.pi  # type: ignore[arg-type]

    while len(out) < n_extra:
        rest = [p for p in every if p not in taken]
        if not rest:
            break

        def gap(p: tuple[int, int]) -> float:
            a = front(p)
            return min(
                (min(abs(a - front(q)), math.pi - abs(a - front(q))) for q in taken),
                default=math.pi,
            )

        best = max(rest, key=gap)
        out.append(best)
        taken.add(best)
    return sorted(out, key=front)


@dataclass
class PairPoints:
    """The merged point cloud of the surface stage's pairs (object frame, metres).

    Attributes:
        points: ``(N, 3)`` front points of both views of every pair.
        normals: ``(N, 3)`` their unit PCA normals, facing the camera that saw them (outward).
        pair: ``(N,)`` int64, the index of the pair each point came from.
        pairs: the pairs ``(front view, back view)`` solved.
        ior: the refractive index estimated by each pair.
        results: the surface stage's results, one per pair.
        stats: per pair tried ``{"views", "points", "dropped_residual", "dropped_outside_hull",
            "ior", "seconds", "cpu_seconds"}`` (the wall time of its preparation and solve; the
            process's CPU time of its solve, all threads; with ``stuck_ior``, a pair solved again at the others' index
            also ``"ior_estimated"``, its own estimate, and ``"ior_fixed": True``),
            or ``{"views", "skipped"}`` (the reason) for a pair with too few valid
            correspondences, with ``"seconds"`` and ``"cpu_seconds"`` too for one that the
            surface stage refused (its solve was paid); the ``extra_pairs`` (solved
            at the median index of the others) also carry ``"extra": True``. Every solved pair
            carries ``"rejected_share"`` (:func:`rejected_share`); an extra pair dropped by
            ``extra_max_rejected``, ``extra_rejected_ratio`` or ``extra_rejected_excess`` is
            recorded with ``"skipped"``,
            its counts, ``"points": 0``, ``"points_dropped"`` (the points its filters had
            kept), its ``"ior"`` and the ``"seconds"`` and ``"cpu_seconds"`` its solve cost.
    """

    points: torch.Tensor
    normals: torch.Tensor
    pair: torch.Tensor
    pairs: list[tuple[int, int]]
    ior: list[float]
    results: list[SurfaceResult] = field(default_factory=list)
    stats: list[dict[str, Any]] = field(default_factory=list)

    @property
    def median_ior(self) -> float:
        return float(torch.tensor(self.ior).median()) if self.ior else float("nan")


def kept_mask(result: SurfaceResult, max_residual: float | None = None) -> torch.Tensor:
    """``(2, H, W)`` bool: the valid front points of a solved pair's two views that pass the
    residual filter (PNC residual ``1 - |P . S|`` below ``max_residual``; None: all valid), in
    the order :func:`points_from_results` takes them."""
    m = result.valid
    if max_residual is not None:
        res = 1.0 - (result.pca_normals * result.snell_normals).sum(-1).abs()
        m = m & (res < max_residual)
    return m


def points_from_results(
    results: Sequence[SurfaceResult], max_residual: float | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``points (N, 3)``, ``normals (N, 3)`` and ``pair (N,)`` of the valid front points of both
    views of every result (the PCA normals, which face each view's camera); with
    ``max_residual`` only those whose PNC residual ``1 - |P . S|`` is below it."""
    P, N, K = [], [], []
    for k, r in enumerate(results):
        m = kept_mask(r, max_residual)
        p = r.points[m]
        n = r.pca_normals[m]
        P.append(p)
        N.append(n / n.norm(dim=-1, keepdim=True).clamp_min(1e-12))
        K.append(torch.full((p.shape[0],), k, dtype=torch.int64, device=p.device))
    if not P:
        raise TorchreconError("pairs: expected at least one surface result, found none")
    return torch.cat(P), torch.cat(N), torch.cat(K)


def hull_start_depths(
    hull: VisualHull, views: Sequence[RayCorrespondences]
) -> tuple[torch.Tensor | None, float]:
    """Starting depth maps ``(2, H, W)`` for the surface stage from the visual hull: for each
    view of a pair, the hull's depth (:func:`~torchrecon.fullmodel.hull.hull_depth`) along the
    ray of every silhouette pixel; pixels whose ray misses the hull (and those outside the
    silhouette) take the depth of the nearest pixel that hits it, so the maps are smooth
    across the rim. The back view's map is the object's back seen from the back camera.

    Returns:
        ``(depths, hit_share)``: the maps (the views' dtype and device; ``None`` when a view's
        rays miss the hull entirely) and the share of the silhouette pixels that hit it.
    """
    from scipy.ndimage import distance_transform_edt

    out, n_hit, n_all = [], 0, 0
    for v in views:
        d, hit = hull_depth(hull, v.camera, v.object_mask)
        n_hit += int((hit & v.object_mask).sum())
        n_all += int(v.object_mask.sum())
        if not bool(hit.any()):
            return None, 0.0
        miss = (~hit).cpu().numpy()
        if miss.any():
            _, (iy, ix) = distance_transform_edt(miss, return_indices=True)
            iy = torch.as_tensor(iy, device=d.device)
            ix = torch.as_tensor(ix, device=d.device)
            d = d[iy, ix]
        out.append(d)
    return torch.stack(out), n_hit / max(n_all, 1)


def two_interface_mask(hull: VisualHull, corr: RayCorrespondences) -> torch.Tensor:
    """``(H, W)`` bool: the valid pixels of ``corr`` whose camera ray and incident ray each
    enter the visual hull at most once (:func:`~torchrecon.fullmodel.hull.hull_ray_entries`).

    The surface stage assumes two refractions: the light enters the object once, through the
    surface the other view sees, and leaves it once, toward the camera. A ray that enters the
    hull twice (through the ring's hole seen edge-on, past the figurine's limbs) crosses two
    separate parts of the object, four interfaces or more, and its pixel is not such a path.
    The camera ray stands in for the path's inner segment (refraction bends it, not by a
    part's width at these index values): a test, not a proof."""
    cam = corr.camera
    m = corr.valid
    uv = cam.pixel_grid()[m]
    o, d = cam.rays(uv[None])
    n_cam = hull_ray_entries(hull, o[0], d[0])
    n_in = hull_ray_entries(hull, corr.in_point[m], corr.in_dir[m])
    out = torch.zeros_like(m)
    out[m] = (n_cam <= 1) & (n_in <= 1)
    return out


def _log_depth_gradients(
    depths: torch.Tensor, views: Sequence[RayCorrespondences], v: int, ior: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The log-depth gradients ``(dG/du, dG/dv)`` (``(H, W)`` each, ``G = log D``) of view
    ``v``'s depth map that its refraction normals ask for, and where they are defined.

    The path of pixel ``i``: the incident ray meets the other view's map ``depths[1 - v]`` at
    ``B`` (the surface stage's ray cast, :func:`torchrecon.surface.intersect_depth_map`),
    crosses the object to ``F = c + D r`` on the camera ray (``r = K^-1 (u, v, 1)``, camera
    frame) and leaves toward the camera; Snell's law gives the normal ``n`` at ``F`` that bends
    ``F - B`` into ``c - F`` (index ``ior``). A depth map's surface ``X = D r`` has ``n`` as its
    normal where ``n . dX/du = 0`` and ``n . dX/dv = 0``, with ``dX/du = D_u r + D r_u``:
    ``dG/du = -(n . r_u) / (n . r)``, and alike in ``v`` (``r_u, r_v`` the columns of
    ``K^-1``): linear in ``G``. Pixels whose ray cast fails or whose normal is within about 78
    degrees of grazing (``|n . r| / |r| < 0.2``) have none."""
    from torchrecon.geometry.optics import snell_normal
    from torchrecon.surface import intersect_depth_map

    w = 1 - v
    cv, cw = views[v], views[w]
    cam, camw = cv.camera, cw.camera
    Kinv = torch.linalg.inv(cam.K[0])
    R, c = cam.T_world_cam[0, :3, :3], cam.T_world_cam[0, :3, 3]
    m = cv.valid
    uv = cam.pixel_grid()
    r = torch.cat([uv, torch.ones_like(uv[..., :1])], -1) @ Kinv.T  # (H, W, 3), z = 1
    Fm = c + (depths[v][..., None] * r)[m] @ R.T
    o, d = cv.in_point[m], cv.in_dir[m]
    Tcw = camw.T_cam_world[0]
    zw = depths[w][cw.object_mask].median()
    oz, dz = o @ Tcw[2, :3] + Tcw[2, 3], d @ Tcw[2, :3]
    t0 = ((zw - oz) / torch.where(dz.abs() > 1e-6, dz, torch.ones_like(dz))).clamp_min(0)
    with torch.no_grad():
        t, _, ok = intersect_depth_map(o, d, depths[w], camw, t0)
    B = o + t[:, None] * d
    inner = torch.nn.functional.normalize(Fm - B, dim=-1)
    out = torch.nn.functional.normalize(c - Fm, dim=-1)
    n = snell_normal(inner, out, ior) @ R  # camera frame
    rm = r[m]
    den = (n * rm).sum(-1)
    good = ok & (den.abs() > 0.2 * rm.norm(dim=-1)) & torch.isfinite(den)
    den = torch.where(good, den, torch.ones_like(den))
    p = torch.zeros(m.shape, dtype=depths.dtype, device=depths.device)
    q, g = torch.zeros_like(p), torch.zeros_like(m)
    p[m] = torch.where(good, -(n @ Kinv[:, 0]) / den, torch.zeros_like(den))
    q[m] = torch.where(good, -(n @ Kinv[:, 1]) / den, torch.zeros_like(den))
    g[m] = good
    return p, q, g


def _integrate_log_depth(
    p: torch.Tensor, q: torch.Tensor, g: torch.Tensor, G0: torch.Tensor, weight: torch.Tensor
) -> torch.Tensor:
    """The least-squares log-depth ``G (H, W)`` on the pixels with ``weight > 0``: forward
    differences between 4-neighbours that both have gradients (``g``) equal to the mean of
    their gradients ``p`` (along columns) and ``q`` (along rows), plus ``weight (G - G0)``
    per pixel (the anchor). Solved on the CPU (scipy's sparse direct solver on the normal
    equations); the other pixels keep ``G0``."""
    import numpy as np
    import scipy.sparse as sp
    from scipy.sparse.linalg import spsolve

    H, W = p.shape
    P, Q, Gm = (x.detach().cpu().numpy() for x in (p, q, g))
    G0n, wn = G0.detach().cpu().numpy(), weight.detach().cpu().numpy()
    sel = np.nonzero(wn > 0)
    n = len(sel[0])
    if n == 0:
        return G0
    idx = -np.ones((H, W), dtype=np.int64)
    idx[sel] = np.arange(n)
    rows, cols, vals, rhs, k = [], [], [], [], 0
    for di, dj, D in ((0, 1, P), (1, 0, Q)):
        a, b = idx[: H - di, : W - dj], idx[di:, dj:]
        ok = (a >= 0) & (b >= 0) & Gm[: H - di, : W - dj] & Gm[di:, dj:]
        e = np.arange(int(ok.sum())) + k
        rows += [e, e]
        cols += [b[ok], a[ok]]
        vals += [np.ones(len(e)), -np.ones(len(e))]
        rhs.append(0.5 * (D[: H - di, : W - dj] + D[di:, dj:])[ok])
        k += len(e)
    e = np.arange(n) + k
    rows.append(e)
    cols.append(np.arange(n))
    vals.append(wn[sel])
    rhs.append(wn[sel] * G0n[sel])
    A = sp.csr_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(k + n, n)
    )
    x = spsolve((A.T @ A).tocsc(), A.T @ np.concatenate(rhs))
    out = G0n.copy()
    out[sel] = x
    return torch.as_tensor(out, dtype=G0.dtype, device=G0.device)


def normals_start_depths(
    hull_depths: torch.Tensor,
    views: Sequence[RayCorrespondences],
    ior: float,
    rounds: int = 4,
    rim_px: float = 2.0,
    rim_weight: float = 10.0,
    inner_weight: float = 0.01,
) -> torch.Tensor:
    """Starting depth maps ``(2, H, W)`` integrated from the refraction normals, from the
    hull's maps ``hull_depths (2, H, W)`` (:func:`hull_start_depths`).

    The hull misses every concavity (over a hollow it is a lid, 13 mm in front of the dish's
    surface at 48 x 48), and the surface stage, a local method, does not move a map that far
    (docs/fullmodel.md). But the hull is exact at the silhouette's rim, and each pixel's
    refraction normal, given the other view's map, fixes the gradient of its log-depth
    (:func:`_log_depth_gradients`). So each round integrates, for view 0 then view 1, the
    log-depth from these gradients by least squares, anchored to the hull's depth with weight
    ``rim_weight`` within ``rim_px`` pixels of the silhouette's edge and ``inner_weight``
    elsewhere (which keeps parts the gradients do not connect at the hull), and keeps the
    result behind the hull's surface (``D >= D_hull``: the hull contains the object). ``ior``
    is the index the normals assume (the pairs pass the known index or ``pnc.ior_init``).
    """
    from scipy.ndimage import distance_transform_edt

    D = hull_depths.clone()
    G0 = torch.log(hull_depths.clamp_min(1e-9))
    weights = []
    for v in views:
        mask = v.object_mask.detach().cpu().numpy()
        dist = torch.as_tensor(distance_transform_edt(mask), dtype=D.dtype, device=D.device)
        m = v.object_mask.to(D.device)
        wgt = torch.where(dist <= rim_px, rim_weight, inner_weight).to(D.dtype)
        weights.append(torch.where(m, wgt, torch.zeros_like(wgt)))
    for _ in range(int(rounds)):
        for v in (0, 1):
            p, q, g = _log_depth_gradients(D, views, v, ior)
            G = _integrate_log_depth(p, q, g, G0[v], weights[v])
            D[v] = torch.maximum(torch.exp(G), hull_depths[v])
    return D


def _solve_pair(
    views: list[RayCorrespondences],
    init: torch.Tensor | None,
    cfg: PNCConfig,
    coarse_fallback: bool,
) -> tuple[SurfaceResult | None, PNCConfig | None, TorchreconError | None]:
    """The surface stage on one pair, again without its coarsest level while it refuses the
    pair because the incident rays miss the other view's coarse surface (``coarse_fallback``):
    ``(result, the settings that solved it, None)`` or ``(None, None, the last error)``."""
    err = None
    c: PNCConfig | None = cfg
    while c is not None:
        try:
            (res,) = reconstruct_pairs([views], c, init_depths=[init])
            return res, c, None
        except TorchreconError as e:  # e.g. too few incident rays meet the other surface
            err = e
            c = drop_coarsest_level(c) if coarse_fallback and _rays_miss(e) else None
    return None, None, err


def _solve_pairs(
    inputs: Sequence[tuple[list[RayCorrespondences], torch.Tensor | None]],
    cfg: PNCConfig,
    coarse_fallback: bool,
    pack: bool,
) -> list[tuple[SurfaceResult | None, PNCConfig | None, TorchreconError | None]]:
    """:func:`_solve_pair` for every ``(views, init)`` of ``inputs``: with ``pack`` and more than
    one pair, first all of them in one call of :func:`reconstruct_pairs` (which packs them); if
    that call refuses the batch (one pair's rays miss, too few pixels ...), each pair alone."""
    if pack and len(inputs) > 1:
        try:
            res = reconstruct_pairs([v for v, _ in inputs], cfg, init_depths=[i for _, i in inputs])
            return [(r, cfg, None) for r in res]
        except TorchreconError:
            pass  # solved pair by pair below, each with its own fallback and error
    return [_solve_pair(v, i, cfg, coarse_fallback) for v, i in inputs]


def hull_offset_shift(
    sd: torch.Tensor, view: torch.Tensor, trigger: float, target: float
) -> tuple[torch.Tensor, list[float], list[float]]:
    """The inward shifts of a pair's front points by view: ``sd (N,)`` their signed distances
    to the visual hull (positive outside), ``view (N,)`` the view each came from; a view whose
    median ``sd`` is above ``trigger`` is moved by ``median - target`` (the same units), the
    others by 0. The hull contains the object, so a view whose points' median lies outside it
    is biased outward by at least that much (the pairs' points under ray noise: 0.4-0.6 mm on
    the 256 px ring and figurine, docs/fullmodel.md); the shift moves its median to where the
    true surface's lies (``target``), and never moves a view whose median is inside.

    Returns:
        ``(shift (N,), medians, shifts)``: the shift of every point (``sd``'s dtype) and, per
        view ``0 .. view.max()``, its median (NaN for a view without points) and its shift.
    """
    check_shape(sd, "N", "sd")
    check_shape(view, "N", "view", dims={"N": sd.shape[0]})
    n_views = int(view.max()) + 1 if view.numel() else 0
    out = torch.zeros_like(sd)
    meds, shifts = [], []
    for v in range(n_views):
        sel = view == v
        if not bool(sel.any()):
            meds.append(float("nan"))
            shifts.append(0.0)
            continue
        med = float(sd[sel].median())
        sh = med - target if med > trigger else 0.0
        out[sel] = sh
        meds.append(med)
        shifts.append(sh)
    return out, meds, shifts


def rejected_share(counts: dict[str, Any]) -> float:
    """The share of a pair's solved front points that its filters rejected: ``(dropped_residual
    + dropped_outside_hull) / (points + both)`` from the counts of one pair's stats (0 for a pair
    without solved points)."""
    bad = int(counts["dropped_residual"]) + int(counts["dropped_outside_hull"])
    total = bad + int(counts["points"])
    return bad / total if total else 0.0


def excess_share(share: float, base: float) -> float:
    """The share of a pair's solved points rejected beyond the estimated pairs' pooled share
    ``base``, over what ``base`` leaves: ``(share - base) / (1 - base)`` (``base < 1``; negative
    where the pair rejects less than ``base``). If every pair loses a share ``base`` to the
    noise and a region of a pair where the two-refraction fit fails loses the rest, this is
    that region's share of the pair (``share = base + f (1 - base)``)."""
    if not 0.0 <= base < 1.0:
        raise TorchreconError(f"excess_share: expected a base share in [0, 1), found {base}")
    return (float(share) - float(base)) / (1.0 - float(base))


def _keep_solution(j, k, res, s, inside, offset, results, ior, P, N, K) -> dict:
    """Store the solved ``res`` of the ``j``-th pair (its first view ``k``) in the pairs' lists
    ``results`` / ``ior`` / ``P`` / ``N`` / ``K`` (its points filtered as :func:`_pair_points`
    does); returns the points' counts for the pair's stats."""
    p, n, st = _pair_points(res, s.max_residual, inside, offset)
    results[j], ior[j], P[j], N[j] = res, res.ior, p, n
    K[j] = torch.full((p.shape[0],), k, dtype=torch.int64, device=p.device)
    return st


def _pair_points(
    res: SurfaceResult,
    max_residual: float | None,
    inside: Callable[[torch.Tensor], torch.Tensor] | None,
    offset: tuple[Callable[[torch.Tensor], torch.Tensor], float, float] | None = None,
) -> tuple[torch.Tensor, torch.Tensor, dict[str, Any]]:
    """A solved pair's points ``(N, 3)`` and normals ``(N, 3)`` that pass the residual filter
    and ``inside``, and the counts ``{"points", "dropped_residual", "dropped_outside_hull"}``.
    With ``offset = (signed_distance, trigger, target)`` (metres) each view is first moved
    inward by :func:`hull_offset_shift` (before ``inside``), and the counts add
    ``"hull_median_sd"`` and ``"hull_offset"`` (per view, metres)."""
    n_solved = int(res.valid.sum())
    p, n, _ = points_from_results([res], max_residual)
    n_all = p.shape[0]
    extra: dict[str, Any] = {}
    if offset is not None and n_all:
        signed_distance, trigger, target = offset
        view = torch.nonzero(kept_mask(res, max_residual))[:, 0]  # each point's view
        sd = signed_distance(p).to(p)
        shift, meds, shifts = hull_offset_shift(sd, view, trigger, target)
        p = p - shift[:, None] * n
        extra = {"hull_median_sd": meds, "hull_offset": shifts}
    if inside is not None and n_all:
        keep = inside(p)
        p, n = p[keep], n[keep]
    counts = {
        "points": int(p.shape[0]),
        "dropped_residual": n_solved - n_all,
        "dropped_outside_hull": int(n_all - p.shape[0]),
        **extra,
    }
    return p, n, counts


def _agree_ior(
    inputs: list[tuple[Any, ...]],
    s: PairSettings,
    results: list[SurfaceResult],
    ior: list[float],
    P: list[torch.Tensor],
    N: list[torch.Tensor],
    K: list[torch.Tensor],
    stats: list[dict[str, Any]],
    inside: Callable[[torch.Tensor], torch.Tensor] | None,
    offset: tuple[Callable[[torch.Tensor], torch.Tensor], float, float] | None,
) -> None:
    """``PairSettings.ior_agree`` (in place on the kept estimated pairs' lists, which
    ``inputs`` ``(k, views, init, i_stats)`` index in order): where the estimated indices spread
    more than ``s.ior_agree``, every pair is solved again at each of them with the index fixed
    (the same start and schedule for every candidate, so the energies compare), and all keep
    their solve at the candidate whose summed energy over the pairs is lowest. A candidate at
    which a pair is refused is not chosen; where every candidate has a refusal nothing
    changes. Each pair's stats gain ``"ior_agree"``: the candidates, their summed energies,
    the chosen index and the CPU seconds the solves took (all pairs together)."""
    est = [float(ior[j]) for j in range(len(inputs))]
    if max(est) - min(est) <= s.ior_agree:
        return
    cands = sorted({round(x, 6) for x in est})
    c0 = time.process_time()
    sols, energy = {}, {}
    for c in cands:
        cfg_c = replace(pair_config(s), estimate_ior=False, ior_init=c)
        sols[c] = _solve_pairs(
            [(views, init) for _, views, init, _ in inputs], cfg_c, s.coarse_fallback, False
        )
        ok = all(res is not None and cfg is not None for res, cfg, _ in sols[c])
        energy[c] = sum(float(res.energy) for res, _, _ in sols[c]) if ok else math.inf
    cpu = time.process_time() - c0
    best = min(cands, key=lambda c: energy[c])
    record = {
        "candidates": cands, "energies": [energy[c] for c in cands],
        "chosen": None if math.isinf(energy[best]) else best, "cpu_seconds": cpu,
    }  # fmt: skip
    for j, (k, _, _, i_st) in enumerate(inputs):
        stats[i_st]["ior_agree"] = record
        if record["chosen"] is None:
            continue
        res, cfg, _ = sols[best][j]
        st = _keep_solution(j, k, res, s, inside, offset, results, ior, P, N, K)
        stats[i_st].update(
            st,
            ior=float(res.ior),
            ior_estimated=float(stats[i_st].get("ior_estimated", est[j])),
            ior_fixed=True,
            rejected_share=rejected_share(st),
            cpu_seconds=stats[i_st]["cpu_seconds"] + cpu / len(inputs),
            strides=[int(x) for x in cfg.strides],
        )


def pair_point_clouds(
    correspondences: Sequence[RayCorrespondences | None],
    settings: PairSettings | None = None,
    *,
    inside: Callable[[torch.Tensor], torch.Tensor] | None = None,
    progress: Callable[[dict], None] | None = None,
    hull: VisualHull | None = None,
    signed_distance: Callable[[torch.Tensor], torch.Tensor] | None = None,
) -> PairPoints:
    """The surface stage on the front/back pairs of ``correspondences`` (one entry per view,
    ``None`` where a view has none), merged into one oriented point cloud.

    Args:
        correspondences: per view :class:`RayCorrespondences` (object frame, their
            ``turntable_angle`` set) or ``None``.
        settings: :class:`PairSettings`.
        inside: optional ``points (N, 3) -> (N,)`` bool, False for points that cannot be the
            object (e.g. outside the visual hull by more than a margin); they are dropped.
        progress: called after each pair with ``{"pair", "of", "views", "points", "seconds"}``.
        hull: the visual hull; with ``settings.init == "hull"`` each pair starts from its depth
            maps (:func:`hull_start_depths`), with ``"normals"`` (the default) from those maps
            integrated from the refraction normals (:func:`normals_start_depths`), else (or
            without a hull) from ``pnc.init``.
        signed_distance: optional ``points (N, 3) -> (N,)`` signed distance (metres, positive
            outside) to the visual hull; with ``hull`` and ``settings.hull_offset`` a view
            whose points lie outside the hull is moved inward (:func:`hull_offset_shift`).

    Returns:
        :class:`PairPoints`.

    Raises:
        TorchreconError: no pair of views 180 degrees apart among the views with
            correspondences, or no point left.
    """
    s = settings or PairSettings()
    angles = [None if c is None else float(c.turntable_angle) for c in correspondences]
    n_with = sum(a is not None for a in angles)
    pairs = select_pairs(angles, s.n_pairs, s.tol_deg)
    if not pairs:
        raise TorchreconError(
            f"pairs: expected views 180 degrees apart (to within {s.tol_deg} degrees) among the "
            f"{n_with} views with correspondences, found none"
        )
    results, stats, ior = [], [], []
    P, N, K = [], [], []
    inputs: list[tuple[int, list[RayCorrespondences], torch.Tensor | None, int]] = []
    offset = offset_x = None
    if signed_distance is not None and hull is not None and s.hull_offset is not None:
        vox = float(hull.grid.voxel_size)
        offset = (signed_distance, s.hull_offset * vox, s.hull_offset_target * vox)
        trig_x = s.hull_offset if s.hull_offset_extra is None else s.hull_offset_extra
        offset_x = (signed_distance, trig_x * vox, s.hull_offset_target * vox)
    todo: list[tuple[Any, ...]] = []  # the pairs to solve: (k, (a, b), views, init, ...)

    def prepare(k: int, a: int, b: int, ior0: float, out: list[tuple[Any, ...]]) -> None:
        """The views and the start of pair ``k`` (appended to ``out``), or its skip record."""
        t0 = time.perf_counter()
        views = [correspondences[a].subsample(s.stride), correspondences[b].subsample(s.stride)]
        n_valid = min(v.n_valid for v in views)
        counted, n_path = "valid correspondences", 0
        if n_valid >= s.pnc.min_valid and hull is not None and s.path_check:
            keep = [two_interface_mask(hull, v) for v in views]
            n_path = sum(int((v.valid & ~m).sum()) for v, m in zip(views, keep, strict=True))
            views = [v.replace(valid=m) for v, m in zip(views, keep, strict=True)]
            n_valid = min(v.n_valid for v in views)
            counted = "valid two-interface pixels"
        if n_valid < s.pnc.min_valid:
            stats.append({"views": [a, b], "skipped": f"{n_valid} {counted}"})
            if progress is not None:
                progress({"pair": k, "of": n_total, **stats[-1]})
            return
        init, hit_share = None, None
        if hull is not None and s.init in ("hull", "normals"):
            init, hit_share = hull_start_depths(hull, views)
            if init is not None and s.init == "normals":
                init = normals_start_depths(init, views, ior0, s.start_rounds)
        out.append((k, (a, b), views, init, hit_share, n_path, time.perf_counter() - t0))

    extra = select_extra_pairs(angles, pairs, s.extra_pairs, s.tol_deg)
    n_total = len(pairs) + len(extra)
    for k, (a, b) in enumerate(pairs):
        prepare(k, a, b, float(s.ior) if s.ior is not None else float(s.pnc.ior_init), todo)
    t0, c0 = time.perf_counter(), time.process_time()
    solved = _solve_pairs(
        [(views, init) for _, _, views, init, _, _, _ in todo], pair_config(s),
        s.coarse_fallback, s.pack_pairs,
    )  # fmt: skip
    t_solve = (time.perf_counter() - t0) / max(len(todo), 1)  # a packed solve's share per pair
    c_solve = (time.process_time() - c0) / max(len(todo), 1)

    def keep(
        item: tuple[Any, ...], res, cfg, err, seconds: float, cpu: float, *, ior_fixed: bool,
        packed: bool, extra: bool = False,
    ) -> bool:  # fmt: skip
        """Record one solved pair (its points, index and stats) or its refusal; whether kept."""
        k, (a, b), _, init, hit_share, n_path, t_prep = item
        # the time a pair cost is recorded whether it is kept or not: the solve was paid
        paid = {"seconds": t_prep + seconds, "cpu_seconds": cpu}
        if res is None or cfg is None:
            stats.append({"views": [a, b], "skipped": str(err).splitlines()[0], **paid})
            if extra:
                stats[-1]["extra"] = True
            if progress is not None:
                progress({"pair": k, "of": n_total, **stats[-1]})
            return False
        p, n, st = _pair_points(res, s.max_residual, inside, offset_x if extra else offset)
        share = rejected_share(st)
        why = None
        if extra and s.extra_max_rejected is not None and share > s.extra_max_rejected:
            why = f"above extra_max_rejected {100 * s.extra_max_rejected:.1f} %"
        elif (
            extra and s.extra_rejected_ratio is not None
            and share > max(s.extra_rejected_ratio * base, s.extra_rejected_floor)
        ):  # fmt: skip
            why = (f"above extra_rejected_ratio {s.extra_rejected_ratio:g} x the estimated pairs' "
                   f"{100 * base:.1f} % and extra_rejected_floor "
                   f"{100 * s.extra_rejected_floor:.1f} %")  # fmt: skip
        elif (
            extra and s.extra_rejected_excess is not None and base < 1.0
            and excess_share(share, base) > s.extra_rejected_excess
        ):  # fmt: skip
            why = (f"{100 * excess_share(share, base):.1f} % beyond the estimated pairs' "
                   f"{100 * base:.1f} %, above extra_rejected_excess "
                   f"{100 * s.extra_rejected_excess:.1f} %")  # fmt: skip
        if why is not None:
            stats.append({
                "views": [a, b], **st, "points": 0, "points_dropped": st["points"],
                "rejected_share": share, "extra": True, "ior": float(res.ior), **paid,
                "start": "pnc" if init is None else s.init,
                "skipped": f"{100 * share:.1f} % of its solved points rejected (residual or "
                           f"outside the hull), {why}",
            })  # fmt: skip
            if progress is not None:
                progress({"pair": k, "of": n_total, **stats[-1]})
            return False
        results.append(res)
        ior.append(res.ior)
        P.append(p)
        N.append(n)
        K.append(torch.full((p.shape[0],), k, dtype=torch.int64, device=p.device))
        st = {
            "views": [a, b],
            **st,
            "dropped_path": n_path,
            "ior": float(res.ior),
            **paid,
            "start": "pnc" if init is None else s.init,
            "strides": [int(x) for x in cfg.strides],
            "ior_fixed": ior_fixed,
            "rejected_share": share,
            **({"extra": True} if extra else {}),
            "packed": packed,
        }
        if hit_share is not None:
            st["hull_hit_share"] = hit_share
        stats.append(st)
        if progress is not None:
            progress({"pair": k, "of": n_total, **st})
        return True

    for item, (res, cfg, err) in zip(todo, solved, strict=True):
        packed_run = bool(s.pack_pairs and len(todo) > 1)
        if keep(item, res, cfg, err, t_solve, c_solve, ior_fixed=s.ior is not None,
                packed=packed_run):  # fmt: skip
            inputs.append((item[0], item[2], item[3], len(stats) - 1))
    if s.stuck_ior > 0 and s.ior is None and s.pnc.estimate_ior:
        # one object, one material: a pair whose index never left its start while others moved
        # is solved again with the index of those that moved
        start = float(s.pnc.ior_init)
        moved = [float(x) for x in ior if abs(float(x) - start) > s.stuck_ior]
        if moved:
            fixed = float(torch.tensor(moved, dtype=torch.float64).median())
            stuck = [
                (j, item) for j, item in enumerate(inputs)
                if abs(float(ior[j]) - start) <= s.stuck_ior
            ]  # fmt: skip
            t0 = time.perf_counter()
            cfg0 = replace(s.pnc, estimate_ior=False, ior_init=fixed)
            again = _solve_pairs(
                [(views, init) for _, (_, views, init, _) in stuck], cfg0,
                s.coarse_fallback, s.pack_pairs,
            )  # fmt: skip
            t_again = (time.perf_counter() - t0) / max(len(stuck), 1)
            for (j, (k, _, _, i_st)), (res, cfg, _) in zip(stuck, again, strict=True):
                if res is None or cfg is None:
                    continue
                st = _keep_solution(j, k, res, s, inside, offset, results, ior, P, N, K)
                stats[i_st].update(
                    st,
                    ior=float(res.ior),
                    ior_estimated=float(stats[i_st]["ior"]),
                    ior_fixed=True,
                    seconds=stats[i_st]["seconds"] + t_again,
                    strides=[int(x) for x in cfg.strides],
                )
    if s.ior_agree is not None and s.ior is None and s.pnc.estimate_ior and len(inputs) > 1:
        _agree_ior(inputs, s, results, ior, P, N, K, stats, inside, offset)
    # the estimated pairs' pooled rejected share: the object's own rate, extra_rejected_ratio's unit
    counted = [st for st in stats if "skipped" not in st]
    base = rejected_share({
        key: sum(int(st[key]) for st in counted)
        for key in ("points", "dropped_residual", "dropped_outside_hull")
    })  # fmt: skip
    if extra and ior:
        # more coverage at a fraction of the cost: the further pairs at the index the estimated
        # pairs agree on (their median), without the profile searches
        fixed = float(torch.tensor([float(x) for x in ior], dtype=torch.float64).median())
        cfg_x = replace(pair_config(s), estimate_ior=False, ior_init=fixed)
        todo_x: list[tuple[Any, ...]] = []
        for j, (a, b) in enumerate(extra):
            prepare(len(pairs) + j, a, b, fixed, todo_x)
        for item in todo_x:
            t0, c0 = time.perf_counter(), time.process_time()
            ((res, cfg, err),) = _solve_pairs([item[2:4]], cfg_x, s.coarse_fallback, False)
            c_x = time.process_time() - c0
            keep(item, res, cfg, err, time.perf_counter() - t0, c_x, ior_fixed=True, extra=True,
                 packed=False)  # fmt: skip
    if not P:
        raise TorchreconError(
            f"pairs: expected a pair the surface stage can solve, found none of {len(pairs)} "
            f"({stats[0]['skipped'] if stats else ''})"
        )
    points = torch.cat(P)
    if points.shape[0] == 0:
        raise TorchreconError(
            f"pairs: expected surface points from {len(pairs)} pairs, found none inside the hull"
        )
    used = [tuple(st["views"]) for st in stats if "skipped" not in st]
    return PairPoints(points, torch.cat(N), torch.cat(K), used, ior, results, stats)


__all__ = [
    "PairSettings",
    "PairPoints",
    "select_pairs",
    "select_extra_pairs",
    "kept_mask",
    "points_from_results",
    "hull_start_depths",
    "drop_coarsest_level",
    "normals_start_depths",
    "two_interface_mask",
    "pair_config",
    "pair_pnc",
    "short_pnc",
    "pair_point_clouds",
    "hull_offset_shift",
    "rejected_share",
    "excess_share",
]
