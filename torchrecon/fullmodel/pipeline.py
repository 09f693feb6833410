"""The full-model pipeline: visual hull, point clouds per view pair, the outer loop of
consolidation, silhouette consistency and refraction consistency, and the final mesh.

:func:`reconstruct_full` runs, on a :class:`~torchrecon.fullmodel.TurntableViews`:

1. **hull**: the checked visual hull (:func:`~torchrecon.fullmodel.visual_hull`) on a grid of
   ``resolution`` voxels along its longest side, over ``bounds`` or a box found from the views
   (a coarse carve in the box every camera sees); its marching-cubes mesh is the start model,
   whose vertices are the samples ``x_j`` and whose faces are kept through the loop;
2. **pairs**: the surface stage on front/back view pairs (:func:`pair_point_clouds`), points
   outside the hull dropped;
3. **the outer loop**, up to ``outer_iters`` rounds of consolidation (toward the pairs' points),
   silhouette consistency and refraction consistency (each moving the vertices along the current
   model's normals; the silhouette step's move kept at the scale of ``silhouette_scales`` whose
   model disagrees with the fewest silhouette pixels), stopping when no vertex moved by more than ``tol`` times the hull's
   bounding-box diagonal in a round; one record per round (the steps' energy terms, the largest
   move, and the error to the ground truth when an ``error_fn`` is given);
   with ``unseen_hull`` the vertices far from every pair point go back toward the hull
   (:func:`hold_unseen`), before the mesh step or after each consolidation step;
4. **mesh**: a watertight mesh from the final vertices and their normals
   (:func:`~torchrecon.fullmodel.mesh.final_mesh`, by default on the vertices' own tangent
   planes oriented by the hull's normals where they started), inside the hull.

``progress(stage, info)`` is called at the start (``info["state"] == "start"``) and end
(``"done"``) of every stage and after each pair and round, for a command line's progress lines.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import torch

from torchrecon.config import Settings, setting
from torchrecon.errors import TorchreconError
from torchrecon.fullmodel.consolidate import ConsolidateSettings, consolidate, nearest_data
from torchrecon.fullmodel.denoise import PointDenoiseSettings, denoise_pair_points
from torchrecon.fullmodel.hull import VisualHull, VoxelGrid, carve, visual_hull
from torchrecon.fullmodel.inputs import TurntableViews
from torchrecon.fullmodel.mesh import (
    MeshSettings,
    final_mesh,
    hull_signed_distance,
    sample_volume,
)
from torchrecon.fullmodel.pairs import PairPoints, PairSettings, pair_point_clouds
from torchrecon.fullmodel.refraction import (
    RefractionSettings,
    refraction_consistency,
    vertex_normals,
)
from torchrecon.fullmodel.silhouette import (
    SilhouetteSettings,
    silhouette_consistency,
    silhouette_mismatch,
)
from torchrecon.shape_check import check_shape

SETTINGS_FORMAT = "torchrecon.fullmodel_settings"


def _cons() -> ConsolidateSettings:
    return ConsolidateSettings(outer_iters=4)


def _sil() -> SilhouetteSettings:
    # smooth_px 0.5: the blurred outline's zero level moves inward by about smooth_px^2 / (2 rho)
    # on a boundary of radius rho pixels; at 1 px it pulled the figurine's thin limbs (2-4 px
    # radius at 48 x 48) inward (docs/fullmodel.md)
    return SilhouetteSettings(outer_iters=2, rim_max_px=1.5, smooth_px=0.5)


@dataclass
class FullModelSettings(Settings):
    """Settings of :func:`reconstruct_full` (``torchrecon fullmodel --set``)."""

    settings_format = SETTINGS_FORMAT
    settings_version = 1

    resolution: int = setting(96, "voxels along the grid's longest side", min=16, max=512)
    bounds: list[float] | None = setting(
        None, "the grid's box [xmin, ymin, zmin, xmax, ymax, zmax] (m); default: from the views"
    )
    min_views: int = setting(8, "fewest views accepted", min=3)
    min_iou: float = setting(0.85, "lowest silhouette/hull IoU accepted per view", min=0, max=1)
    max_drop: float = setting(0.05, "how far below the median IoU a view may fall", min=0, max=1)
    h_rel: float = setting(
        0.3,
        "consolidation's support radius h_max as a share of the hull's bounding-box diagonal "
        "(where consolidate.h_max is not set): it must reach across the concavities",
        gt=0,
        max=1,
    )
    outer_iters: int = setting(2, "rounds of consolidation, silhouette, refraction", min=0)
    tol: float = setting(
        1e-3, "stop when no vertex moved more than tol x the hull's diagonal in a round", gt=0
    )
    silhouette_step: bool = setting(True, "run silhouette consistency in each round")
    refraction_step: bool = setting(True, "run refraction consistency in each round")
    silhouette_keeps_data: bool = setting(
        True,
        "the silhouette step does not move the vertices that the consolidation's data placed "
        "(those whose normal line met data)",
    )
    silhouette_scales: list[float] = setting(
        doc="the silhouette step's move is kept at the scale among these whose model disagrees "
        "with the fewest silhouette pixels (silhouette.silhouette_mismatch; [1.0]: the whole "
        "move, as before): the step pushes near-rim points out past the outline, 0.3 mm on "
        "the 256 px ring (docs/fullmodel.md)",
        default_factory=lambda: [0.0, 0.25, 0.5, 0.75, 1.0],
        min=0,
        max=1,
    )
    silhouette_per_vertex: bool = setting(
        False,
        "the silhouette step's scale chosen per vertex (among silhouette_scales): the one whose "
        "model disagrees with the fewest pixels of the views where the vertex lies on the rim "
        "(|normal . ray| below silhouette_rim_cos), kept only where the whole model then "
        "disagrees with fewer pixels than at the best single scale",
    )
    silhouette_rim_cos: float = setting(
        0.25,
        "silhouette_per_vertex: a vertex is on the rim of a view where |normal . ray| is below "
        "this",
        gt=0,
        lt=1,
    )
    unseen_hull: float | None = setting(
        None,
        "a vertex farther than this many voxels from every pair point goes back toward its "
        "place on the hull, where unseen_hull_at says (fully at twice the distance, linearly "
        "between: hold_unseen): where no data pulls, the loop's moves are not trusted over the "
        "hull (256 px ring, 2 + 4 pairs: 52 -> 49 % of the hull's error; quick ring 77 -> 91 %: "
        "docs/fullmodel.md); None: off",
        gt=0,
        max=100,
    )
    unseen_hull_at: str = setting(
        "mesh",
        "where unseen_hull acts: 'mesh' (once, before the mesh step: every move of the loop "
        "undone where no pair point is near, back to the hull) or 'consolidation' (after each "
        "consolidation step, back to where the round started: the smoothness' moves undone, the "
        "silhouette and refraction steps' kept)",
        choices=("mesh", "consolidation"),
    )
    unseen_hull_max_move: float | None = setting(
        None,
        "with unseen_hull: a vertex the loop moved more than this many voxels from its start "
        "is not taken back to the hull (fully kept from twice the move, linearly between: "
        "hold_unseen's max_move): a move that large is the data's pull carried into a concavity "
        "the hull fills, and undoing it tears the model (256 px dish, 2 + 4 pairs, held: "
        "52.7 -> 11.6 % of the hull's error at 1; but the figurine 49.7 -> 65 %, its far-moved "
        "unseen vertices being the loop's errors: docs/fullmodel.md); None: every unseen vertex "
        "held",
        gt=0,
        max=100,
    )
    unseen_hull_move_depth: float | None = setting(
        None,
        "with unseen_hull_max_move: the move rule acts only where the median depth inside the "
        "hull of the vertex's 16 nearest pair points is at least this many voxels (the hull is "
        "wrong there: a concavity); elsewhere a far move is held (256 px, 2 + 4 pairs, held with "
        "max move 1 and this 2.5: dish 11.5 %, ring 49 %, figurine 49.7 % of the hull's error; "
        "fitted to these rows: docs/fullmodel.md); None: the move rule everywhere",
        gt=0,
        max=100,
    )
    unseen_hull_check: bool = setting(
        False,
        "with unseen_hull at 'mesh': the hold's strength (1, 1/2 or none of its move back "
        "toward the hull) is the one whose model disagrees with the fewest silhouette pixels "
        "(silhouette.silhouette_mismatch; ties: the strongest): the silhouettes are data too, "
        "and at 48 x 48 the hold undid the silhouette step's fit of the unseen sides (one pair, "
        "convex: 38 -> 69 % of the hull's error; docs/fullmodel.md)",
    )
    ior: float | None = setting(None, "refractive index; default: the pairs' median estimate", gt=1)
    pairs: PairSettings = field(default_factory=PairSettings)
    denoise: PointDenoiseSettings = field(default_factory=PointDenoiseSettings)
    consolidate: ConsolidateSettings = field(default_factory=_cons)
    silhouette: SilhouetteSettings = field(default_factory=_sil)
    refraction: RefractionSettings = field(default_factory=RefractionSettings)
    mesh: MeshSettings = field(default_factory=MeshSettings)

    def validate(self) -> None:
        if not list(self.silhouette_scales):
            raise TorchreconError("silhouette_scales: expected one or more scales, found none")
        if self.bounds is not None:
            b = list(self.bounds)
            if len(b) != 6 or any(b[k + 3] <= b[k] for k in range(3)):
                raise TorchreconError(
                    f"bounds: expected [xmin, ymin, zmin, xmax, ymax, zmax] with max > min, "
                    f"found {b}"
                )


@dataclass
class FullModelResult:
    """What :func:`reconstruct_full` produced.

    Attributes:
        hull: the :class:`VisualHull`; hull_mesh: its mesh (the start model).
        model: the start model with the loop's vertices (same faces, ``trimesh.Trimesh``;
            with ``unseen_hull`` the held vertices).
        mesh: the final watertight mesh; mesh_record: how it was made.
        pairs: the pairs' :class:`PairPoints` as the loop used them (None without
            correspondences); pairs_raw: the same before the gated smoothing (``denoise``),
            the same object where it did not act.
        history: one record per round of the outer loop.
        stages: per stage ``{"stage", "seconds", ...}`` (and ``"errors"`` with ``error_fn``).
        ior: the refractive index used; converged: whether the loop met ``tol``.
    """

    hull: VisualHull
    hull_mesh: object
    model: object
    mesh: object
    mesh_record: dict
    pairs: PairPoints | None
    history: list[dict[str, Any]] = field(default_factory=list)
    stages: list[dict[str, Any]] = field(default_factory=list)
    ior: float | None = None
    converged: bool = False
    pairs_raw: PairPoints | None = None


def auto_grid(views: TurntableViews, resolution: int, coarse: int = 48) -> VoxelGrid:
    """A grid around the object: a coarse carve in the box every camera sees (about the point
    nearest to all optical axes), then the carve's box with a margin of 10 % and two coarse
    voxels, at ``resolution`` voxels along its longest side."""
    cams = views.cameras
    T = views.T_world_cam.to(torch.float64)
    K = views.K.to(torch.float64)
    c = T[:, :3, 3]
    d = T[:, :3, 2]
    d = d / d.norm(dim=-1, keepdim=True)
    A = torch.eye(3, dtype=torch.float64) - d[:, :, None] * d[:, None, :]  # (V, 3, 3)
    centre = torch.linalg.solve(A.sum(0), (A @ c[:, :, None]).sum(0))[:, 0]
    depth = ((centre[None] - c) * d).sum(-1)
    H, W = views.image_size
    half = float((depth * torch.minimum(W / 2 / K[:, 0, 0], H / 2 / K[:, 1, 1])).min())
    if not math.isfinite(half) or half <= 0:
        raise TorchreconError(
            "grid: expected cameras that look at a common point, found none (give bounds)"
        )
    lo = (centre - half).tolist()
    hi = (centre + half).tolist()
    g0 = VoxelGrid.from_bounds(lo, hi, coarse)
    occ = carve(views.silhouettes, K.to(views.K), views.T_world_cam, g0) > 0.5
    if not bool(occ.any()):
        raise TorchreconError(
            f"grid: expected a non-empty carve in the box the {views.n_views} cameras see, found "
            f"none (do the poses look at the object?)"
        )
    idx = torch.nonzero(occ)
    o = torch.tensor(g0.origin, dtype=torch.float64)
    lo_v = o + idx.min(0).values.to(torch.float64) * g0.voxel_size
    hi_v = o + (idx.max(0).values + 1).to(torch.float64) * g0.voxel_size
    m = 0.1 * (hi_v - lo_v).max() + 2 * g0.voxel_size
    _ = cams
    return VoxelGrid.from_bounds((lo_v - m).tolist(), (hi_v + m).tolist(), resolution)


def per_vertex_scales(
    x: torch.Tensor,
    normals: torch.Tensor,
    centres: torch.Tensor,
    mismatch: torch.Tensor,
    scales: list[float],
    default: int,
    rim_cos: float = 0.25,
) -> torch.Tensor:
    """``(J,)`` the silhouette step's scale per vertex: for each vertex ``x (J, 3)`` (unit
    ``normals (J, 3)``) the views (camera centres ``centres (V, 3)``) in which it lies on the
    rim, ``|n . r| < rim_cos`` with ``r`` the unit ray from the centre to the vertex, and the
    scale of ``scales`` whose model disagrees with the fewest pixels of those views
    (``mismatch (S, V)``, per scale and view); a vertex on no view's rim takes
    ``scales[default]``. On the vertices' dtype and device."""
    check_shape(x, "J 3", "x")
    check_shape(normals, "J 3", "normals", dims={"J": x.shape[0]})
    dims = check_shape(centres, "V 3", "centres")
    check_shape(mismatch, "S V", "mismatch", dims={"S": len(scales), "V": dims["V"]})
    out = torch.empty(x.shape[0], dtype=x.dtype, device=x.device)
    t = torch.as_tensor(scales, dtype=x.dtype, device=x.device)
    M = mismatch.to(x)
    c = centres.to(x)
    for lo in range(0, x.shape[0], 16384):  # bounded memory: (chunk, V)
        xs, ns = x[lo : lo + 16384], normals[lo : lo + 16384]
        r = torch.nn.functional.normalize(xs[:, None] - c[None], dim=-1)
        rim = ((r * ns[:, None]).sum(-1).abs() < rim_cos).to(x.dtype)
        k = (rim @ M.T).argmin(1)
        k = torch.where(rim.sum(1) > 0, k, torch.full_like(k, int(default)))
        out[lo : lo + 16384] = t[k]
    return out


def _clock() -> Callable[[], dict[str, float]]:
    """A stopwatch started now: calling it gives ``{"seconds", "cpu_seconds"}`` since then (wall
    time and this process's CPU time, the stages' records)."""
    t0, c0 = time.perf_counter(), time.process_time()
    return lambda: {"seconds": time.perf_counter() - t0, "cpu_seconds": time.process_time() - c0}


def hold_unseen(
    x: torch.Tensor,
    x_start: torch.Tensor,
    data: torch.Tensor,
    radius: float,
    max_move: float | None = None,
    data_depth: torch.Tensor | None = None,
    min_depth: float | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The loop's vertices ``x (J, 3)`` taken back toward their start ``x_start (J, 3)`` (on the
    hull) where no data point of ``data (N, 3)`` is near: with ``d`` a vertex's distance to its
    nearest data point, its move ``x - x_start`` is kept with the weight ``w = clip(2 - d /
    radius, 0, 1)`` (all of it within ``radius``, none beyond ``2 radius``, linear between, so
    the model stays continuous across the edge of what the pairs saw). With ``max_move`` ``m``
    a vertex the loop moved far is kept too: ``w = max(w, clip(|x - x_start| / m - 1, 0, 1))``
    (held as above up to a move of ``m``, not held from ``2 m``, linear between): a move of
    several voxels is the data's pull carried by the smoothness into a concavity the hull
    fills, and taking it back tears the model there (docs/fullmodel.md). With ``data_depth
    (N,)`` (each data point's depth inside the hull, positive inside) and ``min_depth``, that
    move rule acts only where the median depth of the vertex's 16 nearest data points is at
    least ``min_depth`` (torch's median: the lower middle value): where the data nearby lie
    deep inside the hull the hull is wrong there, and a far move is the concavity's; where they
    lie near the hull's surface a far move is the loop's error and is held. On ``x``'s dtype and
    device (the nearest-point search by scipy's ``cKDTree`` on the CPU).

    Returns:
        ``(x_held (J, 3), w (J,))``.
    """
    check_shape(x, "J 3", "x")
    check_shape(x_start, "J 3", "x_start", dims={"J": x.shape[0]})
    check_shape(data, "N 3", "data")
    if not radius > 0:
        raise TorchreconError(f"hold_unseen: expected a radius > 0, found {radius}")
    if max_move is not None and not max_move > 0:
        raise TorchreconError(f"hold_unseen: expected a max_move > 0 or None, found {max_move}")
    if data.shape[0] == 0:
        raise TorchreconError("hold_unseen: expected data points, found none")
    _, d = nearest_data(x, data, 1)
    w = (2.0 - d[:, 0] / radius).clamp(0.0, 1.0)
    x0 = x_start.to(x)
    if (data_depth is None) != (min_depth is None) or (min_depth is not None and max_move is None):
        raise TorchreconError(
            "hold_unseen: expected data_depth and min_depth together, with max_move, found "
            f"data_depth {'set' if data_depth is not None else None}, min_depth {min_depth}, "
            f"max_move {max_move}"
        )
    if max_move is not None:
        far = ((x - x0).norm(dim=-1) / max_move - 1.0).clamp(0.0, 1.0)
        if data_depth is not None:
            check_shape(data_depth, "N", "data_depth", dims={"N": data.shape[0]})
            idx, _ = nearest_data(x, data, 16)
            deep = data_depth.to(x)[idx].median(dim=1).values >= min_depth
            far = torch.where(deep, far, torch.zeros_like(far))
        w = torch.maximum(w, far)
    return x0 + w[:, None] * (x - x0), w


def _trimesh(v: torch.Tensor, faces):
    import trimesh

    return trimesh.Trimesh(v.detach().cpu().numpy(), faces, process=False)


def reconstruct_full(
    views: TurntableViews,
    settings: FullModelSettings | None = None,
    *,
    error_fn: Callable[[object], dict] | None = None,
    progress: Callable[[str, dict], None] | None = None,
    points: PairPoints | None = None,
) -> FullModelResult:
    """The full model of the object seen by ``views`` (module doc).

    Args:
        views: the turntable views (object frame); correspondences where there are some.
        settings: :class:`FullModelSettings`.
        error_fn: ``mesh -> dict`` of errors to a known ground truth (e.g.
            ``lambda m: mesh_errors(m, truth).as_dict()``), evaluated after every stage and round.
        progress: ``progress(stage, info)``, see the module doc.
        points: the pairs' oriented points when already at hand (e.g. the surface stage's
            results of an earlier run, :func:`~torchrecon.fullmodel.pairs.points_from_results`):
            the pairs stage is then skipped.

    Returns:
        :class:`FullModelResult`.

    Raises:
        TorchreconError: the hull's checks (too few views, empty silhouettes, a grid that does
            not contain the object, views that disagree), no pairs, a mesh that is not
            watertight; in one line each.
    """
    s = settings or FullModelSettings()
    s.check()
    say = progress or (lambda stage, info: None)
    stages: list[dict[str, Any]] = []
    V = views.n_views
    if V < s.min_views:
        raise TorchreconError(
            f"views: expected at least {s.min_views} views around the object, found {V}"
        )
    dtype = torch.float64
    sil = views.silhouettes
    K, T = views.K.to(dtype), views.T_world_cam.to(dtype)

    # ---------------------------------------------------------------- hull
    lap = _clock()
    say("hull", {"state": "start"})
    empty = [v for v in range(V) if not bool(sil[v].any())]
    if empty:
        names = ", ".join(views.names[v] for v in empty)
        raise TorchreconError(
            f"silhouettes: expected the object in every view, found empty: {names}"
        )
    if s.bounds is not None:
        b = [float(x) for x in s.bounds]
        grid = VoxelGrid.from_bounds(b[:3], b[3:], s.resolution)
    else:
        grid = auto_grid(views, s.resolution)
    try:
        hull = visual_hull(sil, K, T, grid, min_views=3, min_iou=s.min_iou, max_drop=s.max_drop)
    except TorchreconError as e:
        msg = str(e)
        if "found views" in msg and "disagreeing" in msg:
            bad = msg.split("found views ")[1].split("]")[0].strip("[")
            named = ", ".join(views.names[int(i)] for i in bad.split(",") if i.strip())
            raise TorchreconError(f"{msg.rstrip('?')}? (views named: {named})") from None
        raise
    hmesh = hull.mesh()
    faces = torch.as_tensor(hmesh.faces, dtype=torch.int64)
    x = torch.as_tensor(hmesh.vertices, dtype=dtype)
    diag = float(torch.linalg.norm(torch.as_tensor(hmesh.bounds[1] - hmesh.bounds[0])))
    rec = {
        "stage": "hull",
        **lap(),
        "vertices": int(x.shape[0]),
    }
    if error_fn is not None:
        rec["errors"] = error_fn(hmesh)
    stages.append(rec)
    say("hull", {"state": "done", **rec})

    sd_cache: list[torch.Tensor] = []

    def hull_sd() -> torch.Tensor:
        """The hull's signed distance volume (:func:`hull_signed_distance`), computed once."""
        if not sd_cache:
            sd_cache.append(hull_signed_distance(hull))
        return sd_cache[0]

    # ---------------------------------------------------------------- pairs
    corr = views.correspondences
    pairs = points
    ior = s.ior if s.ior is not None or points is None else points.median_ior
    if pairs is None and corr is not None and any(c is not None for c in corr):
        lap = _clock()
        say("pairs", {"state": "start"})
        sd = hull_sd()
        margin = s.pairs.hull_margin * grid.voxel_size

        def signed_distance(p: torch.Tensor) -> torch.Tensor:
            return sample_volume(sd, grid, p.to(sd))

        def inside(p: torch.Tensor) -> torch.Tensor:
            return signed_distance(p) <= margin

        pairs = pair_point_clouds(
            corr, s.pairs, inside=inside, progress=lambda info: say("pairs", info), hull=hull,
            signed_distance=signed_distance,
        )  # fmt: skip
        if ior is None:
            ior = pairs.median_ior
        rec = {
            "stage": "pairs",
            **lap(),
            "pairs": [list(p) for p in pairs.pairs],
            "points": int(pairs.points.shape[0]),
            "ior": pairs.ior,
        }
        stages.append(rec)
        say("pairs", {"state": "done", **rec})

    # ---------------------------------------------------------------- noisy points smoothed
    pairs_raw = pairs
    if pairs is not None and s.denoise.noise_min is not None and pairs.points.shape[0]:
        # gated on the points' own measured noise: below the gate the points are unchanged
        lap = _clock()
        say("denoise", {"state": "start"})
        sd_d = hull_sd() if s.denoise.hull_clip is not None else None
        p_new, drec = denoise_pair_points(
            pairs.points, pairs.normals, pairs.pair, s.denoise, float(grid.voxel_size),
            signed_distance=None if sd_d is None else (
                lambda p: sample_volume(sd_d, grid, p.to(sd_d))
            ),
        )  # fmt: skip
        if drec.applied:
            pairs = replace(pairs, points=p_new)
        rec = {
            "stage": "denoise",
            **lap(),
            "noise_mm": 1e3 * drec.noise.sigma,
            "noise_voxels": drec.noise.sigma / float(grid.voxel_size),
            "noise_mm_per_pair": {str(j): 1e3 * v for j, v in drec.noise.per_pair.items()},
            "gate_voxels": s.denoise.noise_min,
            "applied": drec.applied,
            "moved_median_mm": 1e3 * drec.moved_median,
            "hull_clipped": drec.clipped,
        }
        stages.append(rec)
        say("denoise", {"state": "done", **rec})

    # ---------------------------------------------------------------- the outer loop
    history: list[dict[str, Any]] = []
    converged = False
    cams = views.cameras.to(dtype=dtype)
    cs = s.consolidate
    if cs.h_max is None:
        cs = cs.replace(h_max=s.h_rel * diag)
    timings = {"consolidation": 0.0, "silhouette": 0.0, "refraction": 0.0}
    cpu_timings = dict.fromkeys(timings, 0.0)  # the same steps' process CPU time
    last_err: dict[str, Any] = {}

    def step(name: str, k: int, rec: dict, run: Callable, keys: dict[str, str]) -> None:
        """One step of a round: ``run(x)`` moves the vertices; its last history record gives
        ``rec`` the entries ``keys`` names (record key -> history key)."""
        nonlocal x
        lap = _clock()
        say(name, {"state": "start", "round": k})
        r = run(x)
        x = r.points
        took = lap()
        timings[name] += took["seconds"]
        cpu_timings[name] += took["cpu_seconds"]
        h = r.history[-1]
        rec.update({out: h[key] for out, key in keys.items()})
        if error_fn is not None:
            last_err[name] = error_fn(_trimesh(x, hmesh.faces))
            rec[f"errors_{name}"] = last_err[name]
        say(name, {"state": "done", "round": k, **h, "errors": last_err.get(name)})

    supported: list[torch.Tensor | None] = [None]

    def _consolidate(x: torch.Tensor):
        r = consolidate(
            x, pairs.points.to(x), cs, normals=vertex_normals(x, faces),
            data_normals=pairs.normals.to(x),
        )  # fmt: skip
        supported[0] = r.supported
        return r

    def _silhouette(x: torch.Tensor, rec: dict):
        r = silhouette_consistency(
            x, vertex_normals(x, faces), sil, cams, s.silhouette, faces=faces,
            fixed=supported[0] if s.silhouette_keeps_data else None,
        )  # fmt: skip
        scales = [float(t) for t in s.silhouette_scales]
        if len(scales) > 1:  # keep the move at the scale that best explains the silhouettes
            dx = r.points - x
            per_view = [silhouette_mismatch(x + t * dx, faces, sil, cams).sum(-1) for t in scales]
            counts = [int(c.sum()) for c in per_view]
            best = min(range(len(scales)), key=lambda i: counts[i])
            r.points = x + scales[best] * dx
            rec["silhouette_scale"] = scales[best]
            rec["silhouette_mismatch_px"] = dict(zip(map(str, scales), counts, strict=True))
            if s.silhouette_per_vertex:
                t = per_vertex_scales(
                    x, vertex_normals(x, faces), T[:, :3, 3], torch.stack(per_view), scales,
                    best, s.silhouette_rim_cos,
                )  # fmt: skip
                cand = x + t[:, None] * dx
                n_cand = int(silhouette_mismatch(cand, faces, sil, cams).sum())
                rec["silhouette_per_vertex_px"] = n_cand
                if n_cand < counts[best]:
                    r.points = cand
                    rec["silhouette_scale"] = "per vertex"
        return r

    hold_radius = None if s.unseen_hull is None else s.unseen_hull * grid.voxel_size
    hold_move = None if s.unseen_hull_max_move is None else s.unseen_hull_max_move * grid.voxel_size
    hold_each = hold_radius is not None and s.unseen_hull_at == "consolidation"
    hold_depth: dict[str, Any] = {}  # the move rule only where the pair points lie deep
    if (
        hold_radius is not None and hold_move is not None
        and s.unseen_hull_move_depth is not None and pairs is not None and pairs.points.shape[0]
    ):  # fmt: skip
        sd_h = hull_sd()
        hold_depth["data_depth"] = -sample_volume(sd_h, grid, pairs.points.to(sd_h))
        hold_depth["min_depth"] = s.unseen_hull_move_depth * grid.voxel_size
    for k in range(int(s.outer_iters)):
        x_round = x.clone()
        rec: dict[str, Any] = {"round": k}
        if pairs is not None:

            def _consolidate_held(x: torch.Tensor, rec: dict = rec, x_round=x_round):
                r = _consolidate(x)
                if hold_each and pairs.points.shape[0]:
                    # the smoothness' moves where no pair point is near are undone
                    r.points, w = hold_unseen(
                        r.points, x_round, pairs.points, hold_radius, hold_move, **hold_depth
                    )
                    rec["unseen_held"] = int((w < 1).sum())
                return r

            step(
                "consolidation", k, rec,
                _consolidate_held,
                {"E_data": "E_data", "E_smooth_consolidation": "E_smooth"},
            )  # fmt: skip
        if s.silhouette_step:
            step(
                "silhouette", k, rec,
                lambda x, rec=rec: _silhouette(x, rec),
                {"E_sil": "E_sil", "rim_px": "rim_px"},
            )  # fmt: skip
        if s.refraction_step and pairs is not None and ior is not None:
            step(
                "refraction", k, rec,
                lambda x: refraction_consistency(x, faces, corr, float(ior), s.refraction),
                {"E_pnc": "E_pnc", "pixels": "pixels"},
            )  # fmt: skip
        move = float((x - x_round).norm(dim=-1).max())
        rec["max_move"] = move
        if error_fn is not None:
            rec["errors"] = error_fn(_trimesh(x, hmesh.faces))
        history.append(rec)
        say("round", {"state": "done", **rec})
        if move <= s.tol * diag:
            converged = True
            break
    for name, sec in timings.items():
        if history and (name != "consolidation" or pairs is not None):
            if name == "silhouette" and not s.silhouette_step:
                continue
            if name == "refraction" and not (s.refraction_step and pairs is not None):
                continue
            rec = {
                "stage": name,
                "seconds": sec,
                "cpu_seconds": cpu_timings[name],
                "rounds": len(history),
            }
            if name in last_err:
                rec["errors"] = last_err[name]
            stages.append(rec)

    x_start = torch.as_tensor(hmesh.vertices, dtype=dtype)
    if (
        hold_radius is not None and not hold_each and pairs is not None
        and pairs.points.shape[0]
    ):  # fmt: skip
        # where no pair point is near, the loop's moves come from the smoothness and the
        # silhouette and refraction steps only: the model goes back toward the hull there
        lap = _clock()
        x_loop = x
        x, w = hold_unseen(x, x_start, pairs.points, hold_radius, hold_move, **hold_depth)
        checked: dict[str, Any] = {}
        if s.unseen_hull_check:
            # the silhouettes decide how much of the hold to keep: the first of the fewest
            # mismatched pixels, so a tie keeps the stronger hold
            strengths = (1.0, 0.5, 0.0)
            cands = [x, x_loop + 0.5 * (x - x_loop), x_loop]  # the strengths' models
            counts = [int(silhouette_mismatch(c, faces, sil, cams).sum()) for c in cands]
            best = min(range(len(strengths)), key=lambda i: counts[i])
            x = cands[best]
            checked = {
                "hold_strength": strengths[best],
                "hold_mismatch_px": dict(zip(map(str, strengths), counts, strict=True)),
            }
        rec = {
            "stage": "unseen",
            **lap(),
            "held": int((w < 1).sum()),
            "held_fully": int((w == 0).sum()),
            "vertices": int(w.numel()),
            **checked,
        }
        if error_fn is not None:
            rec["errors"] = error_fn(_trimesh(x, hmesh.faces))
        stages.append(rec)
        say("unseen", {"state": "done", **rec})

    # ---------------------------------------------------------------- mesh
    lap = _clock()
    say("mesh", {"state": "start"})
    model = _trimesh(x, hmesh.faces)
    n = vertex_normals(x, faces)
    # the orientation reference: each vertex's outward normal where it started, on the hull
    # (the moved model's own normals turn over where it folds; mesh.MeshSettings.normals)
    mesh, mrec = final_mesh(x, n, hull, s.mesh, orient=vertex_normals(x_start, faces))
    rec = {
        "stage": "mesh",
        **lap(),
        **mrec,
    }
    if error_fn is not None:
        rec["errors"] = error_fn(mesh)
    stages.append(rec)
    say("mesh", {"state": "done", **rec})
    return FullModelResult(
        hull, hmesh, model, mesh, mrec, pairs, history, stages, ior, converged, pairs_raw
    )


__all__ = [
    "FullModelSettings",
    "FullModelResult",
    "auto_grid",
    "per_vertex_scales",
    "hold_unseen",
    "reconstruct_full",
]
