"""Position-normal consistency (PNC): both surfaces of a refractive object from two views.

Method (3D reconstruction of transparent objects with position-normal consistency, CVPR 2016).
The light that reaches pixel ``i`` of a view enters the object at a back point ``B`` on the
pixel's incident ray, crosses it, and leaves at a front point ``F`` on the pixel's camera ray.
Each surface point has two normals that must agree: the PCA normal ``P`` of its neighbouring
surface points and the Snell normal ``S`` that bends the observed rays given the inner segment
``F - B`` and the refractive index ``n``. The energy is

    E = sum_i [ (1 - |P_F(i) . S_F(i)|) + (1 - |P_B(i) . S_B(i)|) ] / N
        + lambda * (E_so(D_0) + E_so(D_1))

**Coupling of the two views.** One view alone does not determine a two-refraction path (see
:func:`single_view_energy` and the tests): it reaches near-zero energy far from the truth. Here
the unknowns are two depth maps, ``D_0`` (the object's side facing camera 0, "front") and
``D_1`` (the side facing camera 1, the back view: the object turned by pi). They describe ONE
geometry: in view 0 the front point is ``F = c_0 + D_0(i) r_0(i)`` and the back point is where
the pixel's incident ray meets the surface ``D_1`` (a ray cast into camera 1's depth map,
Newton on ``z_1(x(t)) - D_1(uv_1(x(t)))``, differentiable through the implicit function
theorem); symmetrically in view 1. The back surface seen from camera 0 *is* the front surface
seen from camera 1, so both views' PNC terms constrain both maps, and the normal at a point is
the same from both sides (``P_B`` is the PCA normal of ``D_1`` sampled where the ray hits it).

Conventions: depth = camera z (metres); directions follow the light; at ``F`` the light goes
from glass to air (``eta = n``), at ``B`` from air to glass (``eta = 1 / n``); the smoothness
``E_so(D) = mean over 4-neighbour pairs of ((D(s) - D(t)) / footprint)^2`` with the pixel
footprint ``z / f`` (each unordered pair once; the paper's sum of squared differences up to a
constant factor that lambda absorbs), ``order=2`` uses second differences instead (no bias
toward fronto-parallel planes).
"""

from __future__ import annotations

import contextlib
import math
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Literal

import numpy as np
import torch
import torch.nn.functional as F

from torchrecon.config import Settings, setting
from torchrecon.errors import CalibrationError, ShapeError, TorchreconError
from torchrecon.geometry.cameras import PinholeCamera
from torchrecon.geometry.normals import grid_window_gather, grid_window_select, pca_normals_grid
from torchrecon.geometry.optics import snell_normal
from torchrecon.optim import Stage, StepRecord, minimize
from torchrecon.shape_check import check_shape
from torchrecon.surface.correspondences import RayCorrespondences
from torchrecon.tensor_dataclass import TensorDataclass

if TYPE_CHECKING:
    from torchrecon.surface.result import SurfaceResult


# ============================================================================ small helpers
def _normalize(x: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    return x / torch.sqrt((x * x).sum(-1, keepdim=True) + eps)


def sample_grid(grid: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """Bilinear samples of ``grid (H, W, C)`` at pixel coordinates ``uv (N, 2)`` -> ``(N, C)``.

    Pixel centres are at integers (OpenCV); outside the image the border value is used.
    Differentiable in ``grid`` and ``uv``.
    """
    check_shape(grid, "H W C", "grid")
    check_shape(uv, "N 2", "uv")
    H, W, C = grid.shape
    x = 2.0 * uv[:, 0] / max(W - 1, 1) - 1.0
    y = 2.0 * uv[:, 1] / max(H - 1, 1) - 1.0
    g = torch.stack([x, y], -1).reshape(1, -1, 1, 2).to(grid.dtype)
    out = F.grid_sample(
        grid.permute(2, 0, 1)[None], g, mode="bilinear", padding_mode="border", align_corners=True
    )
    return out[0, :, :, 0].T


#: the finite-difference step (metres along the ray) of every ray cast's Newton slope
#: (:func:`intersect_depth_map`, the packed and the affine casts; their step:
#: :func:`cast_newton_step`)
CAST_SLOPE_STEP = 1e-5


def nonzero_depth(z: torch.Tensor) -> torch.Tensor:
    """Camera depths ``z (...)`` with values within 1e-12 of 0 replaced by 1e-12, the divisor of
    every projection of the ray casts (same shape, dtype and device)."""
    return torch.where(z.abs() > 1e-12, z, torch.full_like(z, 1e-12))


def cast_newton_step(t: torch.Tensor, g0: torch.Tensor, slope: torch.Tensor) -> torch.Tensor:
    """One Newton step of every ray cast on ``g(t) = z(t) - depth(uv(t))``: ``t, g0, slope``
    ``(...)`` (the residual and its finite-difference slope at ``t``) to the next ``t`` (same
    shape): slopes flatter than 1e-3 held at +-1e-3, the step clipped to 5 cm, ``t >= 0``."""
    safe = torch.where(slope.abs() > 1e-3, slope, torch.where(slope < 0, -1e-3, 1e-3))
    return (t - (g0 / safe).clamp(-0.05, 0.05)).clamp_min(0.0)


def _project(
    camera: PinholeCamera, x: torch.Tensor, P: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Pixel coordinates ``(N, 2)`` and depth ``(N,)`` of world points ``x (N, 3)``; ``P`` the
    camera's ``(3, 4)`` projection matrix if already at hand (it is the same for every call of a
    ray cast)."""
    if P is None:
        P = camera.projection_matrices()[0].to(x)  # (3, 4) = K [R | t]; its last row gives z
    xh = x @ P[:, :3].T + P[:, 3]
    z = xh[:, 2]
    return xh[:, :2] / nonzero_depth(z)[:, None], z


def intersect_depth_map(
    origins: torch.Tensor,
    dirs: torch.Tensor,
    depth: torch.Tensor,
    camera: PinholeCamera,
    t_init: torch.Tensor,
    iters: int = 10,
    tol: float = 1e-7,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Where rays ``origins + t dirs`` (``(N, 3)`` each) meet the surface of a depth map.

    Solves ``g(t) = z(x(t)) - D(uv(x(t))) = 0`` by Newton's method (finite-difference slope,
    no gradient), then takes one differentiable Newton step with the slope held fixed, which
    gives the exact implicit-function gradient of ``t`` with respect to ``depth`` at the root.

    Args:
        origins, dirs: ``(N, 3)`` rays in the camera's world frame (``dirs`` unit).
        depth: ``(H, W)`` camera-z depth map of ``camera`` (batch 1).
        t_init: ``(N,)`` starting ray parameters (a previous solution or a plane hit).
        iters: Newton iterations.
        tol: convergence tolerance on ``|g|`` (metres).

    Returns:
        ``t (N,)`` (differentiable in ``depth``), ``uv (N, 2)`` where the ray meets the map,
        and ``ok (N,)`` bool: converged, not grazing, inside the image.
    """
    check_shape(origins, "N 3", "origins")
    check_shape(dirs, "N 3", "dirs", dims={"N": origins.shape[0]})
    check_shape(depth, "H W", "depth")
    Dg = depth.detach()[..., None]
    h = CAST_SLOPE_STEP
    Pm = camera.projection_matrices()[0].to(origins)

    o2, d2 = origins.repeat(2, 1), dirs.repeat(2, 1)  # the rays at t and t + h, built once

    def g(t: torch.Tensor, grid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        o_, d_ = (origins, dirs) if t.shape[0] == origins.shape[0] else (o2, d2)
        x = o_ + t[:, None] * d_
        uv, z = _project(camera, x, Pm)
        return z - sample_grid(grid, uv)[:, 0], uv

    with torch.no_grad():
        t = t_init.detach().clone()
        hs = torch.tensor([0.0, h], dtype=t.dtype, device=t.device)
        for k in range(iters + 1):
            tt = (t[None] + hs[:, None]).reshape(-1)
            gg, uv2 = g(tt, Dg)  # one batched evaluation at t and t + h
            g0, g1 = gg.reshape(2, -1)
            slope = (g1 - g0) / h
            if k == iters:
                uv = uv2.reshape(2, -1, 2)[0]
                break
            t = cast_newton_step(t, g0, slope)
    H, W = depth.shape
    inside = (uv[:, 0] >= 0) & (uv[:, 0] <= W - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= H - 1)
    ok = (g0.abs() < tol) & (slope.abs() > 0.05) & inside & torch.isfinite(g0)
    slope_safe = torch.where(ok, slope, torch.ones_like(slope))
    gd, uv = g(t, depth[..., None])
    t_out = t - torch.where(ok, gd - gd.detach(), torch.zeros_like(gd)) / slope_safe
    # the hit's pixel, differentiable through t (where the other map's normals are sampled)
    uv_out, _ = _project(camera, origins + t_out[:, None] * dirs, Pm)
    return t_out, uv_out, ok


def pnc_term(P: torch.Tensor, S: torch.Tensor) -> torch.Tensor:
    """``1 - |P . S|`` for unit normals ``P, S (*, 3)`` -> ``(*)`` in ``[0, 1]``."""
    check_shape(P, "* 3", "P")
    check_shape(S, "* 3", "S")
    return 1.0 - (P * S).sum(-1).abs()


def segment_weighted(
    e: torch.Tensor, seg_len: torch.Tensor, seg_ref: float | torch.Tensor
) -> torch.Tensor:
    """PNC residuals ``e (...)`` weighted by their inner segments: ``e * (seg_len / seg_ref)^2``.

    ``1 - |P . S|`` is half the squared angle between the normals; an error ``delta`` in where
    the incident line meets the back surface turns the inner direction, and so the Snell
    normals, by about ``delta / seg_len``. The plain residual's noise floor therefore falls as
    ``1 / seg_len^2``: a thicker object scores lower on noisy rays whatever its fit (on the thin
    lens the truth scores 70 times an object 16 cm thicker, ``tools/surface_shift_profile.py``).
    Times ``seg_len^2`` the residual measures the position error, whose floor does not depend on
    the thickness. ``seg_ref``: a fixed length (metres; a float, or a tensor broadcasting
    against ``e``) that keeps the energy's scale; where it is ``<= 0`` the residual is
    unweighted (a float ``<= 0`` returns ``e`` itself).
    """
    if not isinstance(seg_ref, torch.Tensor):
        return e if seg_ref <= 0 else e * (seg_len / seg_ref).square()
    on = seg_ref > 0
    w = (seg_len / torch.where(on, seg_ref, torch.ones_like(seg_ref))).square()
    return torch.where(on, e * w, e)


def robust_pnc(e: torch.Tensor, scale: float | torch.Tensor) -> torch.Tensor:
    """The robust per-pixel PNC term: ``s * log1p(e / s)`` of residuals ``e (*)`` in ``[0, 1]``
    (``s = scale``) -> ``(*)``; ``scale <= 0``: ``e`` itself (the plain mean's term, unchanged).

    Cauchy's loss on a non-negative residual: ``~ e`` for ``e << s`` (the slope 1 of the plain
    term at the truth), growing only logarithmically above ``s``, so the few pixels whose
    normals cannot agree (the sharp edges, where a 3 x 3 PCA window and a bilinear lookup of the
    other map straddle two faces: residuals up to 0.1 at the true depths against a median of
    1e-5) pull with the weight ``1 / (1 + e / s)`` instead of carrying the mean. Zero stays
    zero (the masked pixels). A tensor ``scale`` (broadcast against ``e``, e.g. ``(B, 1)``
    per problem: the scale-adaptive term, :func:`residual_scale`) is used as it is."""
    if isinstance(scale, torch.Tensor):
        return scale * torch.log1p(e / scale)
    if scale <= 0:
        return e
    return scale * torch.log1p(e / scale)


def residual_scale(
    e_front: torch.Tensor,
    e_back: torch.Tensor,
    ok_front: torch.Tensor,
    ok_back: torch.Tensor,
    rel: float,
    quantile: float = 0.5,
) -> torch.Tensor:
    """The scale-adaptive robust scale of ``B`` problems: ``rel`` times the ``quantile`` of each
    problem's formed residuals (front and back terms together), ``(B,)`` from residuals and
    masks ``(B, N)``; detached (a statistic of the data, never part of the autograd graph) and
    computed on the device, without a host read. A problem with no formed term gets 1.0 (its
    energy has no PNC term to weight). Never below 1e-12 (``log1p(e / s)`` stays finite)."""
    check_shape(e_front, "B N", "e_front")
    check_shape(e_back, "B N", "e_back", dims={"B": e_front.shape[0]})
    nan = torch.full((), float("nan"), dtype=e_front.dtype, device=e_front.device)
    x = torch.cat(
        [torch.where(ok_front, e_front.detach(), nan), torch.where(ok_back, e_back.detach(), nan)],
        1,
    )
    q = torch.nanquantile(x, float(quantile), dim=1)
    return torch.nan_to_num(float(rel) * q, nan=1.0).clamp_min(1e-12)


def snell_normals_path(
    front: torch.Tensor,
    back: torch.Tensor,
    camera_center: torch.Tensor,
    in_dir: torch.Tensor,
    ior: torch.Tensor | float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Snell normals at both refraction points of the path monitor -> ``back`` -> ``front`` ->
    camera.

    Args:
        front: ``(N, 3)`` exit points (on the camera rays).
        back: ``(N, 3)`` entry points (on the incident rays).
        camera_center: ``(3,)`` or ``(N, 3)``.
        in_dir: ``(N, 3)`` unit direction of the incident light (toward the object).
        ior: refractive index of the object (scalar tensor or float), air = 1.

    Returns:
        ``S_front (N, 3)``, ``S_back (N, 3)`` unit normals (each facing its incident light) and
        ``seg_len (N,)`` the inner segment length. Differentiable in everything.
    """
    check_shape(front, "N 3", "front")
    check_shape(back, "N 3", "back", dims={"N": front.shape[0]})
    check_shape(in_dir, "N 3", "in_dir", dims={"N": front.shape[0]})
    seg = front - back
    seg_len = torch.sqrt((seg * seg).sum(-1) + 1e-30)
    inner = seg / seg_len[:, None]
    out = _normalize(camera_center - front)
    S_f = snell_normal(inner, out, ior)
    S_b = snell_normal(in_dir, inner, 1.0 / ior)
    return S_f, S_b, seg_len


def smoothness(
    depth: torch.Tensor,
    footprint: torch.Tensor,
    order: int = 1,
    full_shape: tuple[int, int] | None = None,
) -> torch.Tensor:
    """``E_so`` of depth maps ``(B, H, W)``: mean over 4-neighbour pairs (order 1) or over
    3-pixel lines (order 2) of squared (first / second) differences in units of the pixel
    footprint ``footprint (B,)`` (metres per pixel at the object). Returns ``(B,)``.

    ``full_shape``: the maps are a crop of ``(H_f, W_f)`` grids that are flat outside it; the
    sums are then divided by the full grids' counts (the mean over the full grids)."""
    check_shape(depth, "B H W", "depth")
    f = footprint.reshape(-1, 1, 1)
    if order == 1:
        dx = (depth[:, :, 1:] - depth[:, :, :-1]) / f
        dy = (depth[:, 1:, :] - depth[:, :-1, :]) / f
    elif order == 2:
        dx = (depth[:, :, 2:] - 2 * depth[:, :, 1:-1] + depth[:, :, :-2]) / f
        dy = (depth[:, 2:, :] - 2 * depth[:, 1:-1, :] + depth[:, :-2, :]) / f
    else:
        raise ShapeError(f"smooth_order: expected 1 or 2, found {order}")
    if full_shape is None:
        return 0.5 * ((dx * dx).flatten(1).mean(1) + (dy * dy).flatten(1).mean(1))
    Hf, Wf = full_shape
    nx, ny = max(Hf * (Wf - order), 1), max((Hf - order) * Wf, 1)
    return 0.5 * ((dx * dx).flatten(1).sum(1) / nx + (dy * dy).flatten(1).sum(1) / ny)


# ============================================================================ the problem
@dataclass
class PNCConfig(Settings):
    """Settings of :func:`reconstruct`.

    - ``strides``/``iters``: the coarse-to-fine schedule (stride 4, 2, 1: every 4th, 2nd, every
      pixel), Adam iterations per level; ``lbfgs_iters``: optional L-BFGS iterations per level
      after Adam (``lbfgs_history`` pairs, at most ``lbfgs_max_eval`` energy evaluations per
      step; the energy scaled by its value at the stage's start so the line search's absolute
      tolerances hold at any size).
    - ``lr``: Adam step in units of the object radius estimate (split over the pyramid levels),
      decayed by ``lr_decay`` over a level; ``pyramid``/``pyramid_min``: the multi-resolution
      parametrisation of the depth update down to grids of ``pyramid_min`` pixels.
    - ``estimate_ior``: estimate the index (else it stays ``ior_init``); ``lr_ior > 0`` also
      refines it by gradient during the levels (off by default, see docs/surface.md).
    - ``search_rounds``/``search_inner``/``search_offset``/``search_ior``: the profile search of
      :func:`global_search` at the first level (rounds, Adam iterations per profile point,
      first steps as a fraction of the radius and in index units); ``search_optimizer``:
      ``"adam"`` (default) or ``"lbfgs"`` (every profile point re-fitted by ``search_inner``
      L-BFGS steps instead; see the ``lbfgs`` recipe in docs/surface.md).
    - ``smooth_weight``/``smooth_order``: lambda and the order of ``E_so``.
    - ``init``: ``"inflate"`` (silhouette inflated to a round cross-section about the turntable
      axis) or ``"slab"`` (two planes one silhouette radius in front of and behind the axis).
    - ``window``/``pca_min_valid``: PCA window and the fewest valid points in it (9: full 3 x 3
      windows only, which avoids the bias of truncated windows at the rim).
    - ``newton_iters``: ray-cast iterations (4 when warm-started); ``min_valid``: fewest valid
      correspondences per view; ``history_every``: keep every n-th iteration record.
    - ``refine_levels``/``refine_rounds``/``refine_inner``/``refine_ior``/``refine_lr_scale``:
      after the levels listed (negative: from the finest), a profile search of the IOR on that
      level's grid (:func:`refine_ior`): ``refine_rounds`` parabola steps starting ``refine_ior``
      wide, every profile point re-fitted for ``refine_inner`` gentle Adam iterations
      (``refine_lr_scale`` times ``lr``) from the converged depths. ``()``: off.
      ``refine_optimizer``: ``"adam"`` (default) or ``"lbfgs"`` (``refine_inner`` L-BFGS steps
      per profile point instead). ``refine_recentre``: at most this many extra parabola steps
      of the same width per round, each re-centred on the index kept, while that index lies on
      the edge of the round's window (moved by ``refine_ior`` or more: the profile still falls
      there); 0: off (the default: on noisy input the re-centred steps travel further from the
      truth, docs/surface.md).
    - ``refine_method``: ``"profile"`` (default): the parabola profile search of
      :func:`refine_ior` (``refine_rounds``, ``refine_inner``, ``refine_ior``,
      ``refine_lr_scale``); ``"secant"`` (:func:`refine_ior_secant`): a secant search
      on the profile ``E*(n)`` whose every point is an L-BFGS solve of the depths
      (``secant_steps`` steps) and whose slope is exact (the envelope theorem): ``secant_rounds``
      steps, the first ``refine_ior`` downhill, then secant steps (more accurate at 128 px,
      not at 256 px within its step budget: docs/surface.md); ``"joint"``
      (:func:`refine_ior_joint`): per round (``refine_rounds``) a quadratic fitted to six
      energies on an (offset, index) stencil with the depths' shape held (``joint_offset``
      times the radius, ``refine_ior``, halving), its minimum taken and the depths re-solved
      once there (``refine_inner`` gentle iterations): about a quarter of the profile search's
      full-resolution evaluations per round; ``"converged"`` (:func:`refine_ior_converged`):
      the parabola search (``refine_rounds``, ``refine_ior``) on the converged profile, every
      point's depths solved at its own index by L-BFGS until the energy stops falling
      (``converged_steps``, ``converged_tol``, ``converged_patience``), the vertex fitted by
      least squares through the points solved; meant for a level coarser than the finest
      (``refine_levels=(-2,)``: ``configs/surface/converged.yaml``; ``(0,)``:
      ``configs/surface/converged64.yaml``), the finer levels' Adam (and ``converged_polish``
      L-BFGS steps on each; ``polish_iters``: a step limit per level) polishing the depths at
      the index found (docs/surface.md); on a refinement level after the first of
      ``refine_levels``, ``refine_rounds_later`` rounds from the half-width
      ``refine_ior_later`` (``configs/surface/converged64r.yaml``: one round on 128 x 128 after
      the 64 x 64 search). With
      ``shared_ior`` (:func:`reconstruct_pairs`) the profile is the pairs' summed one
      (:func:`refine_ior_converged_shared`).
    - ``stop_tol``/``stop_patience``: with ``stop_tol > 0`` every optimiser stage of a level
      (and of every profile re-fit) stops once its energy has not fallen below ``(1 - stop_tol)``
      times its best for ``stop_patience`` iterations (:func:`torchrecon.optim.minimize`); 0: the
      fixed iteration counts.
    - ``denoise_window``/``denoise_degree``: the incident rays are first denoised by a masked
      local polynomial fit over this window (:meth:`RayCorrespondences.smoothed`; 0 or 1: off).
      Measured correspondences are noisy, and ray noise biases the PNC optimum toward a thicker
      object (docs/surface.md); exact synthetic correspondences are better left as they are.
      ``"auto"`` (opt-in, ``configs/surface/auto.yaml``): a window that follows the object's
      size in the image, the odd window nearest ``denoise_frac`` (0.1) times the pair's
      equivalent diameter in pixels, within ``[denoise_min, denoise_max]`` (7, 21)
      (:meth:`denoise_window_for`; the window chosen is recorded in the result's counts as
      ``denoise_window``): 7 up to an object about 80 px across, 15 for the 256 px benchmark
      sphere (144 px); a window wider than ``denoise_min`` only where the incident-ray points'
      measured noise (:meth:`denoise_noise`, the 7 x 7 fit's median residual, recorded as
      ``denoise_noise_um``) is at least ``denoise_noise_min`` (0.3 mm: the benchmark's 0.5 px
      inputs measure 0.55-0.62 mm, the end-to-end ones 0.16-0.20 mm). Not the default: the
      256 px thin lens's index moves from +0.015 to +0.045 (docs/surface.md). ``denoise_edge``:
      the narrowest window near the valid region's edge (0: one window everywhere; measured
      worse, docs/surface.md).
    - ``ior_range``: the indices the search may visit; an estimate that ends on a bound is
      refused (:class:`CalibrationError`: the range excludes the solution).
    - ``pack``: solve the independent profile points of a search round (the two offsets, the
      two indices of :func:`global_search` and :func:`refine_ior`) as one packed problem
      (:mod:`torchrecon.surface.packed`; the same results to float rounding, less overhead),
      and let :func:`reconstruct_pairs` pack its pairs; False: one after the other.
      ``pack_pixels``: at most this many pixels (both views of every problem) in one packed
      solve (more problems are solved in chunks): bounds the memory; a large grid gains
      nothing from packing (its cost is proportional to its pixels).
    - ``compile``: evaluate the Adam steps' energy (forward and backward) through
      ``torch.compile`` (inductor; on the CPU it needs a C++ compiler): :func:`reconstruct` then
      runs the packed schedule as a batch of one pair. Each new shape (batch, grid, pixel
      count) compiles once, about a minute of CPU cold, 10-15 s from inductor's on-disk
      cache; an evaluation is 1.6-2x cheaper after (docs/surface.md: it does not pay for one
      pair, not even warm). Where compilation fails, one warning and the eager energy. With
      settings :func:`~torchrecon.surface.packed.can_pack` refuses, only the packed profile
      searches use it. Default off.
    - ``init_scales``: thickness scales of the answer-free start to try before the search (each
      scales the start's height above the axis depth, all re-fitted ``search_inner`` Adam
      iterations as one packed problem, the lowest energy kept:
      :func:`torchrecon.surface.packed.thickness_start`; the history records the scale kept,
      ``level -3``); ``()``: off (the start as it is). Not with ``crop``.
    - ``crop``: solve on each view's bounding box of the silhouette (plus a margin, aligned to
      the strides) instead of the whole image: the same problem (the smoothness is normalised
      by the whole grid, outside the silhouette nothing is measured) on fewer pixels.
    - ``robust_scale``: ``s > 0`` makes the PNC term robust: each per-pixel residual
      ``e = 1 - |P . S|`` enters the mean as ``s * log1p(e / s)`` (:func:`robust_pnc`, in
      :func:`coupled_energy` and the packed energy alike), so the few pixels at sharp edges whose
      normals cannot agree (residuals up to 0.1 at the true depths) no longer carry the mean
      and pull the maps along a flat direction of the energy; 0 (default): the plain mean,
      bit for bit. Bounded to [0, 1] (docs/surface.md measures it).
    - ``threads``: the intra-op CPU threads of the solve (``torch.set_num_threads`` for the
      call of :func:`reconstruct` / :func:`reconstruct_pairs`, the caller's count restored
      after; 0, the default: the caller's count). The energy and its gradient are the same bits
      on any thread count, the L-BFGS phases are not (``torch.optim.LBFGS``'s dot products
      are threaded reductions: docs/surface.md, "Threads"); 1 gives the converged presets
      the one-thread result on every machine. ``pair_workers``: :func:`reconstruct_pairs`
      splits the pairs over this many spawned processes (each share solved as one call of
      :func:`reconstruct_pairs`, packed where it can be, on ``threads`` threads, 1 if 0), so
      two cores solve two pairs at once instead of one pair on two threads (which buys
      little for one pair and costs many times the CPU on a shared machine:
      docs/surface.md). 1 (default): every pair in this process.
    - ``packed_lbfgs``: the converged refinement's L-BFGS solves (its profile points and the
      polish; with ``shared_ior`` the pairs at each index) by the batched L-BFGS
      (:func:`torchrecon.surface.batched_lbfgs.batched_lbfgs`): the pairs of a batch as one
      packed problem, each with its own curvature history, strong-Wolfe line search and stop
      (a pair's result does not depend on the batch, to rounding), and the point a line search
      accepted not re-evaluated at the next step (``torch.optim.LBFGS`` evaluates it again);
      one pair alone runs it as a batch of one. False (default): ``torch.optim.LBFGS``, one
      pair at a time. Measured in docs/surface.md ("A packed L-BFGS across pairs").
      ``packed_lbfgs_repack`` (opt-in, acts only with ``packed_lbfgs``): each evaluation
      computes only the problems whose line search waits on it (stopped problems and ended
      searches dropped from the batch, their results kept), so a batch costs about the sum of
      its problems' own evaluations; ``packed_lbfgs_cast_tol``: the ray casts' tolerance in
      those solves (1e-7 m; 1e-5 m, opt-in, keeps every ray the casts reach: the energy a
      function of the depths alone; docs/surface.md, "A smooth packed energy").
    - ``robust_scale_rel``/``robust_quantile``: the scale-adaptive robust term: ``c > 0``
      sets ``s = c * q``, ``q`` the ``robust_quantile`` (default the median) of the formed
      residuals, measured from the depths at the start of each phase (the thickness start,
      the coarse search, each level's Adam, each IOR refinement: one evaluation without
      gradient per pair, :func:`set_robust_scale`) and held through it, so the profile points a
      phase compares are of one energy; where none was set (the final evaluation) it is the
      quantile of that evaluation's residuals. Never in the autograd graph. 0: off. A fixed
      ``robust_scale > 0`` takes precedence (:attr:`adaptive_robust_rel`).
    """

    strides: tuple[int, ...] = (4, 2, 1)
    iters: tuple[int, ...] = (100, 60, 30)
    lr: float = 0.002
    lr_ior: float = 0.0
    search_rounds: int = 3
    search_inner: int = 40
    search_offset: float = 0.04
    search_ior: float = 0.06
    pyramid: bool = True
    pyramid_min: int = 4
    lr_decay: float = 0.1
    smooth_weight: float = 1e-5
    smooth_order: int = 2
    ior_init: float = 1.4
    estimate_ior: bool = True
    init: str = "inflate"
    window: int = 3
    pca_min_valid: int = 9
    newton_iters: int = 10
    lbfgs_iters: tuple[int, ...] = ()
    lbfgs_history: int = 20
    lbfgs_max_eval: int = 25
    search_optimizer: str = "adam"
    refine_optimizer: str = "adam"
    min_valid: int = 30
    history_every: int = 10
    denoise_window: int | Literal["auto"] = 7
    denoise_degree: int = 2
    denoise_frac: float = setting(
        0.1,
        "denoise_window 'auto': the window's width as a fraction of the object's equivalent "
        "diameter in pixels (2 sqrt(valid pixels / pi), the pair's mean)",
        gt=0.0,
        max=1.0,
    )
    denoise_edge: int = setting(
        0,
        "the narrowest denoising window, near the valid region's edge: each pixel is fitted "
        "over the largest odd window up to the denoising window that lies inside the region, "
        "never a smaller one than this (0: off, one window everywhere)",
        min=0,
        max=63,
    )
    denoise_min: int = setting(7, "denoise_window 'auto': the smallest window", min=3, max=63)
    denoise_noise_min: float = setting(
        3e-4,
        "denoise_window 'auto': widen beyond denoise_min only where the incident rays' screen "
        "points are at least this noisy (the 7 x 7 fit's median residual, in the "
        "correspondences' length unit, metres; the pair's mean); 0: the object's size alone",
        min=0.0,
        max=1.0,
    )
    denoise_max: int = setting(21, "denoise_window 'auto': the largest window", min=3, max=63)
    refine_levels: tuple[int, ...] = (-1,)
    refine_rounds: int = 1
    refine_inner: int = 60
    refine_ior: float = 0.01
    refine_lr_scale: float = 0.2
    refine_method: str = "profile"
    refine_recentre: int = 0
    refine_extrapolate: bool = setting(
        False,
        "the profile refinement compares each re-fitted point's energy extrapolated to its "
        "converged limit (Aitken, from the energies after n - 2m, n - m, n of its n Adam "
        "iterations, m = n // 3) instead of the energy after n (packed schedule only)",
    )
    secant_rounds: int = 3
    secant_steps: int = 50
    converged_steps: int = setting(
        100,
        "refine_method 'converged': at most this many L-BFGS steps per profile point (each "
        "point's depths solved at its own index, warm-started from the nearest solved point)",
        min=1,
        max=100000,
    )
    converged_tol: float = setting(
        1e-2,
        "refine_method 'converged': a profile point's solve stops once its energy has not "
        "fallen below (1 - converged_tol) times its best for converged_patience steps",
        gt=0.0,
        lt=1.0,
    )
    converged_patience: int = setting(
        3, "refine_method 'converged': the stop rule's patience (L-BFGS steps)", min=1, max=1000
    )
    converged_ior_tol: float = setting(
        0.0,
        "refine_method 'converged': the rounds of a refinement level stop early once a round "
        "has moved the kept index by less than this (index units) from the round's centre "
        "(every pair's, with one index per pair), the remaining rounds not solved (0: off, "
        "every round solved)",
        min=0.0,
        max=1.0,
    )
    search_fused: bool = setting(
        False,
        "the coarse search (packed, one index per pair): each round solves its two offsets "
        "and its two indices as one packed problem from the round's best, then the offset's "
        "vertex, the index's vertex and both together as one more (2 packed Adam solves a "
        "round instead of 4; the lowest point kept). False: the offset step, then the index "
        "step from its result (with shared_ior always so)",
    )
    converged_resolve_centre: bool = setting(
        False,
        "refine_method 'converged': after each round's c - h and c + h are solved (each "
        "warm-started from the centre c's solved depths), c is solved again from its lower "
        "neighbour's depths where that neighbour's energy is below c's, and the lower of its "
        "two solves kept: the centre otherwise has had one solve's budget where its "
        "neighbours had two, which reads as a concave profile (False: each point solved once)",
    )
    converged_pack_points: bool = setting(
        False,
        "refine_method 'converged' with packed_lbfgs and one index: a round's two points c - h "
        "and c + h (each warm-started from the centre's solved depths, as one after the other) "
        "solved as one packed L-BFGS problem, each with its own history, line search and stop "
        "(False: c - h solved, then c + h)",
    )
    converged_polish: int = setting(
        0,
        "refine_method 'converged': L-BFGS steps of the depths (index fixed, the same stop "
        "rule) after the Adam of every level finer than the last refinement level (with "
        "refine_levels [-2] the finest alone, with [0] the stride-2 and the finest; 0: none, "
        "those levels' Adam alone)",
        min=0,
        max=100000,
    )
    polish_iters: tuple[int, ...] = setting(
        (),
        "refine_method 'converged': the polish's L-BFGS step limit per stride (one count per "
        "stride, as iters; a level that polishes uses its own, 0: that level not polished); "
        "empty: converged_polish on every polished level",
        min=0,
        max=100000,
    )
    refine_rounds_later: int = setting(
        0,
        "refine_method 'converged': the rounds of the converged refinement on every refinement "
        "level after the first of refine_levels (e.g. one short round on 128 x 128 after the "
        "64 x 64 one); 0: refine_rounds",
        min=0,
        max=100,
    )
    refine_ior_later: float = setting(
        0.0,
        "refine_method 'converged': the first round's half-width (index units) on every "
        "refinement level after the first of refine_levels; 0: refine_ior",
        min=0.0,
        max=1.0,
    )
    converged_steps_later: int = setting(
        0,
        "refine_method 'converged': the step limit of every profile point's solve on every "
        "refinement level after the first of refine_levels (the 128 x 128 round of the "
        "quick presets, whose first solve from the upsampled coarser depths runs to its "
        "limit); 0: converged_steps",
        min=0,
        max=100000,
    )
    final_ior_step: float = setting(
        0.0,
        "refine_method 'converged': the index decided on the finest grid, in place of its "
        "polish: the depths solved at n - h, n and n + h (h = final_ior_step, n the index "
        "found on the coarser grids), all three from the same depths with the same budget "
        "(the polish's steps and stop), the parabola's vertex through their three energies "
        "(at most 2 h away) solved the same way and kept; where the three are not convex, the "
        "lowest of them (0: off, the finest grid polished at n)",
        min=0.0,
        max=0.1,
    )
    final_ior_tol: float = setting(
        0.0,
        "final_ior_step: the stop rule's tolerance of its solves (as converged_tol, which it "
        "is where 0)",
        min=0.0,
        lt=1.0,
    )
    joint_offset: float = setting(
        0.005,
        "refine_method 'joint': the common depth offset of its stencil, in units of the radius",
        gt=0.0,
        max=0.5,
    )
    stop_tol: float = 0.0
    stop_patience: int = 10
    crop: bool = False
    ior_range: tuple[float, float] = (1.05, 3.0)
    pack: bool = True
    pack_pixels: int = 1 << 19
    compile: bool = False
    init_scales: tuple[float, ...] = (0.15, 0.25, 0.4, 0.6, 1.0)
    robust_scale: float = setting(
        0.0,
        "robust PNC term: each residual e = 1 - |P . S| enters the mean as s * log1p(e / s) "
        "(Cauchy, s = robust_scale; 0: off, the plain mean)",
        min=0.0,
        max=1.0,
    )
    robust_scale_rel: float = setting(
        0.0,
        "scale-adaptive robust PNC term: s = robust_scale_rel * the robust_quantile of the "
        "residuals at the start of each phase (0: off)",
        min=0.0,
        max=1e4,
    )
    robust_quantile: float = setting(
        0.5, "the residuals' quantile robust_scale_rel multiplies (0.5: the median)", gt=0.0, lt=1.0
    )
    segment_weight: float = setting(
        0.0,
        "the PNC residual weighted by the inner segment: each e = 1 - |P . S| times "
        "(|F - B| / L)^2, L = segment_weight x the object's radius estimate (the residual of the "
        "position where the path leaves the incident line, not of the angle, whose noise grows "
        "as 1 / |F - B|; docs/surface.md, 'The segment-weighted residual'); 0: off, the plain "
        "angular residual",
        min=0.0,
        max=100.0,
    )
    threads: int = setting(
        0,
        "intra-op CPU threads of the solve (torch.set_num_threads for the call, the caller's "
        "count restored after; 0: the caller's count as it is). 1 makes the L-BFGS phases "
        "(refine_method 'converged') give the same result whatever the caller's thread count",
        min=0,
        max=1024,
    )
    packed_lbfgs: bool = setting(
        False,
        "the L-BFGS solves of refine_method 'converged' (its profile points and the polish) by "
        "the batched L-BFGS: the pairs of a batch as one packed problem, each pair its own "
        "history, line search and stop, and no re-evaluation of the point a line search "
        "accepted (False: torch.optim.LBFGS, one pair at a time)",
    )
    packed_lbfgs_recast: bool = setting(
        False,
        "packed_lbfgs: after every step re-cast the rays (no gradient) at the accepted points, "
        "so the next step's ray casts start from them as torch.optim.LBFGS's re-evaluation "
        "makes them (False: from the line search's last trial)",
    )
    packed_lbfgs_cast_tol: float = setting(
        1e-7,
        "packed_lbfgs: the ray casts' residual (metres) below which a ray meets the other "
        "surface in the L-BFGS solves and their profile energies (1e-7: the casts' own "
        "tolerance, about float32's rounding of the depths: 0.3-1.7 % of the rays flip in "
        "and out of the energy from one evaluation to the next; 1e-5, 1/50 of a 256 px "
        "pixel's footprint, keeps every ray the casts reach and makes the energy a function "
        "of the depths alone: better on four bench rows, worse on the noisy ellipsoid's "
        "index, docs/surface.md 'A smooth packed energy')",
        gt=0.0,
        lt=1e-2,
    )
    affine_cast: bool = setting(
        False,
        "the packed energy's ray casts with the projection out of the Newton loop "
        "(torchrecon.surface.affine_cast: the rays' projections formed once per level, one "
        "grid_sample per step, the projection's derivative analytic; the same iteration, "
        "values to float rounding: 12 % fewer ops and 7 % less CPU per evaluation at 64 x 64, "
        "2-5 % at 128 and 256; the seven 256 px rows 3 % less CPU, the noisy sphere's index "
        "+0.0043 -> +0.0175: docs/surface.md 'The ray casts' projection out of the loop')",
    )
    packed_lbfgs_repack: bool = setting(
        False,
        "packed_lbfgs: every evaluation of a packed L-BFGS solve computes only the problems "
        "whose line search waits on it (a stopped problem, or one whose search has ended, is "
        "dropped from the batch and its results kept), so a batch costs about the sum of its "
        "problems' own evaluations: a batch of 8 pairs 35 % less CPU per pair, five of its "
        "eight indices beyond 0.003 against three (False: every problem at every evaluation "
        "until the slowest stops)",
    )
    pair_workers: int = setting(
        1,
        "reconstruct_pairs: split the pairs over this many spawned processes, each solving its "
        "share one thread at a time (threads, 0 there meaning 1), the pairs' results as each "
        "share gives them (1: all pairs in this process)",
        min=1,
        max=256,
    )

    def validate(self) -> None:
        """Refuse inconsistent settings in one line (:class:`ShapeError` naming the field).
        Runs on construction (the settings base's ``__post_init__``) and again in
        :func:`reconstruct` (fields may be set later)."""
        n = len(self.strides)
        if len(self.iters) != n:
            raise ShapeError(
                f"config: expected one iteration count per stride, found {n} strides "
                f"and {len(self.iters)} iteration counts"
            )
        if self.lbfgs_iters and len(self.lbfgs_iters) != n:
            raise ShapeError(
                f"config: expected one L-BFGS iteration count per stride, found "
                f"{len(self.lbfgs_iters)}"
            )
        if any(int(s) < 1 for s in self.strides):
            raise ShapeError(f"strides: expected strides >= 1, found {tuple(self.strides)}")
        dw = self.denoise_window
        if dw != "auto":
            if isinstance(dw, str) or int(dw) < 0 or (int(dw) > 1 and int(dw) % 2 == 0):
                raise ShapeError(
                    f"denoise_window: expected 0 (off), an odd window >= 3 or 'auto', found {dw!r}"
                )
        de = int(self.denoise_edge)
        if de > 1 and de % 2 == 0 or de == 1:
            raise ShapeError(f"denoise_edge: expected 0 (off) or an odd window >= 3, found {de}")
        if int(self.denoise_min) > int(self.denoise_max):
            raise ShapeError(
                f"denoise_min, denoise_max: expected min <= max, found {self.denoise_min} > "
                f"{self.denoise_max}"
            )
        if not self.ior_init > 1.0:
            raise ShapeError(f"ior_init: expected a refractive index > 1, found {self.ior_init}")
        lo, hi = (float(x) for x in self.ior_range)
        if not (1.0 < lo < hi and lo <= self.ior_init <= hi):
            raise ShapeError(
                f"ior_range: expected 1 < low < high around ior_init {self.ior_init}, found "
                f"{tuple(self.ior_range)}"
            )
        if self.refine_method not in ("secant", "profile", "joint", "converged"):
            raise ShapeError(
                f"refine_method: expected 'profile', 'secant', 'joint' or 'converged', found "
                f"{self.refine_method!r}"
            )
        if int(self.refine_recentre) < 0:
            raise ShapeError(
                f"refine_recentre: expected a count >= 0, found {self.refine_recentre}"
            )
        if min(int(self.secant_rounds), int(self.secant_steps)) < 0:
            raise ShapeError(
                f"secant_rounds, secant_steps: expected counts >= 0, found "
                f"{self.secant_rounds}, {self.secant_steps}"
            )
        for name in ("search_optimizer", "refine_optimizer"):
            if getattr(self, name) not in ("adam", "lbfgs"):
                raise ShapeError(
                    f"{name}: expected 'adam' or 'lbfgs', found {getattr(self, name)!r}"
                )
        if float(self.final_ior_step) > 0 and self.refine_method != "converged":
            raise ShapeError(
                f"final_ior_step: expected refine_method 'converged' for the finest grid's "
                f"index step, found {self.refine_method!r} (set final_ior_step 0)"
            )
        if self.converged_pack_points and not (
            self.refine_method == "converged" and self.packed_lbfgs
        ):
            raise ShapeError(
                "converged_pack_points: expected refine_method 'converged' with packed_lbfgs "
                f"true (it packs their round points), found refine_method "
                f"{self.refine_method!r}, packed_lbfgs {self.packed_lbfgs}"
            )
        if self.polish_iters and len(self.polish_iters) != n:
            raise ShapeError(
                f"polish_iters: expected one polish step count per stride ({n} strides), found "
                f"{len(self.polish_iters)} counts {tuple(self.polish_iters)}"
            )
        if int(self.lbfgs_max_eval) < 1:
            raise ShapeError(f"lbfgs_max_eval: expected a count >= 1, found {self.lbfgs_max_eval}")
        if any(not 0.0 < float(x) <= 4.0 for x in self.init_scales):
            raise ShapeError(
                f"init_scales: expected thickness scales in (0, 4], found {tuple(self.init_scales)}"
            )
        if int(self.pack_pixels) < 1:
            raise ShapeError(f"pack_pixels: expected a count >= 1, found {self.pack_pixels}")
        if self.init not in ("inflate", "slab"):
            raise ShapeError(f"init: expected 'inflate' or 'slab', found {self.init!r}")
        if self.smooth_order not in (1, 2):
            raise ShapeError(f"smooth_order: expected 1 or 2, found {self.smooth_order}")
        if int(self.history_every) < 1:
            raise ShapeError(f"history_every: expected a count >= 1, found {self.history_every}")
        if not 0.0 <= float(self.stop_tol) < 1.0 or int(self.stop_patience) < 1:
            raise ShapeError(
                f"stop_tol, stop_patience: expected 0 <= stop_tol < 1 and a patience >= 1, found "
                f"{self.stop_tol} and {self.stop_patience}"
            )

    def denoise_window_for(
        self,
        masks: Sequence[torch.Tensor],
        points: Sequence[torch.Tensor] | None = None,
        noise: float | None = None,
    ) -> int:
        """The denoising window used for a pair whose valid masks are ``masks`` (``(H, W)``
        bool each): ``denoise_window`` as it is where it is an integer (0 or 1: off), and for
        ``"auto"`` the odd window nearest ``denoise_frac`` times the pair's mean equivalent
        diameter in pixels, within ``[denoise_min, denoise_max]``
        (:func:`torchrecon.surface.denoise.object_window`). With ``denoise_noise_min > 0`` and
        the pair's measured noise (``noise``, or :meth:`denoise_noise` of ``points``, the
        views' ``(H, W, 3)`` incident-ray points), a window wider than ``denoise_min`` is kept
        only where that noise is at least ``denoise_noise_min``; below it, ``denoise_min``.
        Neither given: the object's size alone."""
        if self.denoise_window != "auto":
            return int(self.denoise_window)
        from torchrecon.surface.denoise import nearest_odd, object_window

        lo = int(self.denoise_min)
        w = object_window(list(masks), float(self.denoise_frac), lo, int(self.denoise_max))
        if float(self.denoise_noise_min) <= 0 or w <= lo:
            return w
        if noise is None and points is not None:
            noise = self.denoise_noise(masks, points)
        if noise is not None and not noise >= float(self.denoise_noise_min):
            return nearest_odd(lo, lo, w)  # low noise (or none measured): the smallest window
        return w

    def denoise_noise(self, masks: Sequence[torch.Tensor], points: Sequence[torch.Tensor]) -> float:
        """The pair's measured screen-point noise (length unit of ``points``): the mean over
        its views of :func:`torchrecon.surface.denoise.fit_noise` of the incident-ray points
        (``(H, W, 3)`` each, on ``masks``) with the 7 x 7 fit of degree ``denoise_degree``
        (NaN where no pixel could be fitted)."""
        from torchrecon.surface.denoise import fit_noise

        deg = int(self.denoise_degree)
        vals = [fit_noise(p, m, 7, deg) for m, p in zip(masks, points, strict=True)]
        return sum(vals) / len(vals)

    @property
    def adaptive_robust_rel(self) -> float:
        """The scale-adaptive robust term's ``c`` in effect: ``robust_scale_rel``, or 0 where a
        fixed ``robust_scale > 0`` is set (the fixed scale takes precedence)."""
        return float(self.robust_scale_rel) if float(self.robust_scale) <= 0 else 0.0

    def polish_steps(self, li: int) -> int:
        """The polish's L-BFGS step limit on level ``li`` (``polish_iters[li]``, or
        ``converged_polish`` where ``polish_iters`` is empty)."""
        return int(self.polish_iters[li]) if self.polish_iters else int(self.converged_polish)

    @property
    def lbfgs_schedule(self) -> tuple[int, ...]:
        """L-BFGS iterations per level (0 where none)."""
        return tuple(self.lbfgs_iters) if self.lbfgs_iters else (0,) * len(self.strides)


@dataclass
class PNCLevel(TensorDataclass):
    """One resolution level of the coupled problem: the views' correspondences on this level's
    pixel grid and what the energy needs of their cameras.

    A :class:`~torchrecon.tensor_dataclass.TensorDataclass` with batch shape ``(V,)`` (``V = 2``
    views: front, back). Build it with :meth:`build`.

    Attributes:
        corr: the ``V`` views' :class:`RayCorrespondences` at this level.
        rays: ``(V, H, W, 3)`` world directions of the pixel rays with camera-z = 1.
        centers: ``(V, 3)`` camera centres.
        footprint: ``(V,)`` metres per pixel at the object (for the smoothness term).
        t_cache: per view, the last ray parameters of the incident rays (warm start) or None.
        fixed: the term masks frozen for a stage (:meth:`freeze`), which keeps the energy
            continuous while an optimiser runs (a term leaves only if its path can't be
            formed); None: not frozen. ``n_fixed``: their term count (the energy's normaliser).
        pca_min_valid: fewest valid points in a PCA window.
        full_shape: ``(H_f, W_f)`` when the views are crops of larger grids (the smoothness is
            then normalised by the full grids, :func:`smoothness`); None: not cropped.
        robust_s: ``()`` the scale-adaptive robust scale held for the current phase
            (:func:`set_robust_scale`), or None.
        seg_ref: the length ``L`` (metres) of the segment-weighted residual
            (:func:`segment_weighted`, ``PNCConfig.segment_weight``); 0: the plain residual.
    """

    corr: list[RayCorrespondences]
    rays: torch.Tensor
    centers: torch.Tensor
    footprint: torch.Tensor
    t_cache: list[torch.Tensor | None] = field(default_factory=lambda: [None, None])
    fixed: FrozenMasks | None = None
    n_fixed: int = 0
    pca_min_valid: int = 9
    full_shape: tuple[int, int] | None = None
    robust_s: torch.Tensor | None = None
    seg_ref: float = 0.0
    _pca_windows: tuple | None = field(default=None, repr=False, compare=False)

    _event_dims = {"rays": 3, "centers": 1}
    _unbatched = ("fixed", "robust_s")

    @classmethod
    def build(
        cls,
        corr: list[RayCorrespondences],
        z_ref: torch.Tensor | float,
        pca_min_valid: int = 9,
        full_shape: tuple[int, int] | None = None,
        seg_ref: float = 0.0,
    ) -> PNCLevel:
        """The level of views ``corr`` (one image size); ``z_ref`` the object's depth (metres);
        ``full_shape`` the uncropped grid size of this level, ``seg_ref`` the segment-weighted
        residual's length (see the attributes)."""
        rays, centers, fp = [], [], []
        for c in corr:
            cam = c.camera
            uv = cam.pixel_grid().reshape(1, -1, 2)
            d_cam = cam.pixels_to_camera_directions(uv)
            d_w = d_cam @ cam.T_world_cam[0, :3, :3].T
            rays.append(d_w.reshape(cam.height, cam.width, 3))
            centers.append(cam.centers[0])
            fp.append(1.0 / cam.K[0, 0, 0])
        fpt = torch.stack(fp) * z_ref
        return cls(
            list(corr), torch.stack(rays), torch.stack(centers), fpt,
            t_cache=[None] * len(corr), pca_min_valid=pca_min_valid, full_shape=full_shape,
            seg_ref=float(seg_ref),
        )  # fmt: skip

    def reset_cache(self) -> None:
        """Forget the warm starts of the ray casts."""
        self.t_cache = [None] * len(self.corr)

    def pca_windows(self, sup: torch.Tensor, window: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The PCA windows that can give a normal on the views' mask ``sup (V, H, W)`` and their
        pixels (:func:`~torchrecon.geometry.normals.grid_window_select`,
        :func:`~torchrecon.geometry.normals.grid_window_gather`), found once per level and
        window (kept with the views' mask tensors it came from, compared by identity)."""
        key = (int(window), int(self.pca_min_valid), tuple(sup.shape), sup.device)
        masks = [c.valid for c in self.corr]
        hit = self._pca_windows
        if (
            hit is None
            or hit[0] != key
            or len(hit[1]) != len(masks)
            or any(a is not b for a, b in zip(hit[1], masks, strict=True))
        ):
            sel = grid_window_select(sup, window, self.pca_min_valid)
            hit = (key, masks, sel, grid_window_gather(sel, tuple(sup.shape), window))
            self._pca_windows = hit
        return hit[2], hit[3]

    def freeze(self, terms: CoupledTerms) -> None:
        """Freeze the term masks of ``terms`` (evaluated with nothing frozen) for a stage."""
        self.fixed = FrozenMasks(terms.ok_front.clone(), terms.ok_back.clone())
        self.n_fixed = int(self.fixed.front.sum()) + int(self.fixed.back.sum())

    def unfreeze(self) -> None:
        self.fixed = None


@dataclass
class FrozenMasks(TensorDataclass):
    """Term masks frozen for a stage, packed over the views like :class:`CoupledTerms`.

    Attributes:
        front, back: ``(N,)`` bool, the front and back terms that may take part.
    """

    front: torch.Tensor
    back: torch.Tensor


@dataclass
class CoupledTerms(TensorDataclass):
    """The per-pixel PNC terms of all views, packed: the ``N = sum(lengths)`` valid pixels of
    view 0, then of view 1, ... (batch shape ``(N,)``, as PyTorch3D packs point clouds).

    Attributes:
        e_front, e_back: ``(N,)`` the terms ``1 - |P . S|`` at the front and back points (0 where
            masked).
        ok_front, ok_back: ``(N,)`` bool, the term was formed.
        view: ``(N,)`` long, the view of each entry; pix: ``(N,)`` long, its flat pixel index.
        front, back: ``(N, 3)`` the front and back points.
        S_front, S_back, P_front, P_back: ``(N, 3)`` Snell and PCA normals at both points.
        lengths: ``(V,)`` long, entries per view (not batched).
        P: ``(V, H, W, 3)`` PCA normals of every view's front-point grid, P_valid ``(V, H, W)``,
            points ``(V, H, W, 3)`` the front-point grids (not batched).
        E_pnc, E_so: the energy's two parts (detached scalars; set by :func:`coupled_energy`),
            n_terms: the number of formed terms (a scalar long tensor once the energy is set).
    """

    e_front: torch.Tensor
    e_back: torch.Tensor
    ok_front: torch.Tensor
    ok_back: torch.Tensor
    view: torch.Tensor
    pix: torch.Tensor
    front: torch.Tensor
    back: torch.Tensor
    S_front: torch.Tensor
    S_back: torch.Tensor
    P_front: torch.Tensor
    P_back: torch.Tensor
    lengths: torch.Tensor
    P: torch.Tensor
    P_valid: torch.Tensor
    points: torch.Tensor
    E_pnc: torch.Tensor | None = None
    E_so: torch.Tensor | None = None
    n_terms: torch.Tensor | int = 0

    _event_dims = {"front": 1, "back": 1, "S_front": 1, "S_back": 1, "P_front": 1, "P_back": 1}
    _unbatched = ("lengths", "P", "P_valid", "points", "E_pnc", "E_so")

    def per_view(self, name: str) -> list[torch.Tensor]:
        """Field ``name`` split into the views' parts (``V`` tensors of ``(N_v, ...)``)."""
        return list(torch.split(getattr(self, name), self.lengths.tolist()))


def _check_views(views: list[RayCorrespondences], min_valid: int) -> None:
    if len(views) != 2:
        raise ShapeError(f"views: expected 2 views (front and back), found {len(views)}")
    s0, s1 = views[0].shape, views[1].shape
    if s0 != s1:
        raise ShapeError(f"views: expected one image size for both views, found {s0} and {s1}")
    for k, v in enumerate(views):
        if v.n_valid < min_valid:
            raise ShapeError(
                f"view {k}: expected at least {min_valid} valid correspondences, found {v.n_valid}"
            )


def _cast_back(
    level: PNCLevel, depths: torch.Tensor, v: int, newton_iters: int, update_cache: bool
) -> tuple[torch.Tensor, ...]:
    """View ``v``'s incident rays cast into the other view's depth map: ``pix (N_v,)``, the
    rays' ``o, d (N_v, 3)``, the back points ``B (N_v, 3)``, the hits' pixels ``uv (N_v, 2)`` in
    the other view, and ``ok (N_v,)``."""
    w = 1 - v
    c = level.corr[v]
    pix = torch.nonzero(c.valid.reshape(-1)).squeeze(1)
    o = c.in_point.reshape(-1, 3)[pix]
    d = c.in_dir.reshape(-1, 3)[pix]
    t0 = level.t_cache[v]
    warm = t0 is not None and t0.shape[0] == pix.shape[0]
    if not warm:
        # start on the plane z_w = median(D_w) of the other camera
        cam_w = level.corr[w].camera
        zw = depths[w].detach()[level.corr[w].valid].median()
        Tcw = cam_w.T_cam_world[0]
        oz = o @ Tcw[2, :3] + Tcw[2, 3]
        dz = d @ Tcw[2, :3]
        t0 = ((zw - oz) / torch.where(dz.abs() > 1e-6, dz, torch.ones_like(dz))).clamp_min(0)
    t, uvw, ok = intersect_depth_map(
        o, d, depths[w], level.corr[w].camera, t0,
        iters=min(newton_iters, 4) if warm else newton_iters,
    )  # fmt: skip
    if update_cache:
        level.t_cache[v] = t.detach()
    return pix, o, d, o + t[:, None] * d, uvw, ok


def coupled_terms(
    depths: torch.Tensor,
    ior: torch.Tensor,
    level: PNCLevel,
    window: int = 3,
    newton_iters: int = 10,
    update_cache: bool = True,
) -> CoupledTerms:
    """Per-pixel PNC terms of both views for depth maps ``depths (2, H, W)``, packed over the
    views (:class:`CoupledTerms`); the frozen masks of ``level`` (if any) apply."""
    check_shape(depths, "2 H W", "depths")
    pts = level.centers[:, None, None, :] + depths[..., None] * level.rays  # (2, H, W, 3)
    sup = torch.stack([c.valid for c in level.corr])
    sel, gat = level.pca_windows(sup, window)
    P, P_ok = pca_normals_grid(
        pts, sup, window=window, viewpoint=level.centers, min_valid=level.pca_min_valid,
        select=sel, gather=gat,
    )  # fmt: skip
    names = (
        "pix", "front", "back", "S_front", "S_back", "P_front", "P_back", "ok_f", "ok_b", "seg",
    )  # fmt: skip
    parts: dict[str, list[torch.Tensor]] = {k: [] for k in names}
    for v in (0, 1):
        w = 1 - v
        pix, _, d, B, uvw, ok = _cast_back(level, depths, v, newton_iters, update_cache)
        Fp = pts[v].reshape(-1, 3)[pix]
        S_f, S_b, seg = snell_normals_path(Fp, B, level.centers[v], d, ior)
        ok = ok & (seg > 1e-6)
        samp = sample_grid(
            torch.cat([P[w], P_ok[w, ..., None].to(P.dtype), sup[w, ..., None].to(P.dtype)], -1),
            uvw,
        )
        row = {
            "pix": pix, "front": Fp, "back": B, "S_front": S_f, "S_back": S_b,
            "P_front": P[v].reshape(-1, 3)[pix], "P_back": _normalize(samp[:, :3]),
            "ok_f": P_ok[v].reshape(-1)[pix] & ok,
            "ok_b": ok & (samp[:, 3] > 0.999) & (samp[:, 4] > 0.999),
            "seg": seg,
        }  # fmt: skip
        for k in names:
            parts[k].append(row[k])
    cat = {k: torch.cat(parts[k]) for k in names}
    ok_f, ok_b = cat["ok_f"], cat["ok_b"]
    if level.fixed is not None:
        ok_f = ok_f & level.fixed.front
        ok_b = ok_b & level.fixed.back
    zero = torch.zeros_like(ok_f, dtype=depths.dtype)
    e_f = segment_weighted(pnc_term(cat["P_front"], cat["S_front"]), cat["seg"], level.seg_ref)
    e_b = segment_weighted(pnc_term(cat["P_back"], cat["S_back"]), cat["seg"], level.seg_ref)
    lengths = torch.tensor([p.shape[0] for p in parts["pix"]], device=depths.device)
    return CoupledTerms(
        e_front=torch.where(ok_f, e_f, zero),
        e_back=torch.where(ok_b, e_b, zero),
        ok_front=ok_f, ok_back=ok_b,
        view=torch.repeat_interleave(torch.arange(len(lengths), device=depths.device), lengths),
        pix=cat["pix"], front=cat["front"], back=cat["back"],
        S_front=cat["S_front"], S_back=cat["S_back"],
        P_front=cat["P_front"], P_back=cat["P_back"],
        lengths=lengths, P=P, P_valid=P_ok, points=pts,
    )  # fmt: skip


def _view_sum(x: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
    """``sum over views of x_v.sum()``, in the views' order (the float sum of per-view parts)."""
    return sum(p.sum() for p in torch.split(x, lengths.tolist()))


def coupled_energy(
    depths: torch.Tensor,
    ior: torch.Tensor,
    level: PNCLevel,
    smooth_weight: float = 1e-3,
    smooth_order: int = 2,
    window: int = 3,
    newton_iters: int = 10,
    robust_scale: float = 0.0,
    robust_rel: float = 0.0,
    robust_quantile: float = 0.5,
) -> tuple[torch.Tensor, CoupledTerms]:
    """The two-view PNC energy (scalar, differentiable in ``depths (2, H, W)`` and ``ior``) and
    the per-pixel terms of :func:`coupled_terms` (with ``E_pnc``, ``E_so``, ``n_terms`` set).

    ``E_pnc`` is the mean over the valid terms of :func:`robust_pnc` of ``1 - |P . S|`` with
    ``robust_scale`` (0: the plain mean); with ``robust_rel > 0`` the scale is instead
    ``level.robust_s`` (held for the phase) or, where that is None, :func:`residual_scale` of
    these residuals (detached). The terms returned (``e_front``, ``e_back``) are the plain
    residuals."""
    terms = coupled_terms(depths, ior, level, window, newton_iters)
    L = terms.lengths
    rs: float | torch.Tensor = float(robust_scale)
    if robust_rel > 0:
        rs = level.robust_s
        if rs is None:
            rs = residual_scale(
                terms.e_front[None], terms.e_back[None], terms.ok_front[None],
                terms.ok_back[None], robust_rel, robust_quantile,
            )[0]  # fmt: skip
    e_sum = _view_sum(robust_pnc(terms.e_front, rs), L) + _view_sum(robust_pnc(terms.e_back, rs), L)
    # the term count stays a tensor (no host synchronisation inside the energy)
    n = terms.ok_front.sum() + terms.ok_back.sum()
    e_pnc = e_sum / (max(level.n_fixed, 1) if level.fixed is not None else n.clamp_min(1))
    e_so = smoothness(depths, level.footprint, smooth_order, level.full_shape).sum()
    terms.E_pnc = e_pnc.detach()
    terms.E_so = e_so.detach()
    terms.n_terms = n
    return e_pnc + smooth_weight * e_so, terms


def config_energy(
    depths: torch.Tensor, ior: torch.Tensor, level: PNCLevel, cfg: PNCConfig
) -> tuple[torch.Tensor, CoupledTerms]:
    """:func:`coupled_energy` of ``depths (2, H, W)`` and ``ior`` with the energy's settings of
    ``cfg`` (smoothness weight and order, PCA window, Newton iterations, robust scale)."""
    return coupled_energy(
        depths, ior, level, cfg.smooth_weight, cfg.smooth_order, cfg.window, cfg.newton_iters,
        cfg.robust_scale, cfg.adaptive_robust_rel, cfg.robust_quantile,
    )  # fmt: skip


def set_robust_scale(
    level: PNCLevel, depths: torch.Tensor, ior: torch.Tensor | float, cfg: PNCConfig
) -> torch.Tensor | None:
    """Set ``level.robust_s`` for a phase that starts from ``depths (2, H, W)`` at ``ior``: the
    scale-adaptive robust scale ``cfg.robust_scale_rel`` times the ``cfg.robust_quantile`` of
    the formed residuals there (one evaluation without gradient, nothing frozen, the warm
    starts and frozen masks of ``level`` kept as they were); None (and the level's scale
    cleared) where the term is off (:attr:`PNCConfig.adaptive_robust_rel` 0). Returns the
    scale ``()``."""
    level.robust_s = None
    if cfg.adaptive_robust_rel <= 0:
        return None
    fixed, n_fixed, cache = level.fixed, level.n_fixed, list(level.t_cache)
    level.fixed = None
    level.reset_cache()
    try:
        with torch.no_grad():
            n = (
                ior.to(depths) if isinstance(ior, torch.Tensor)
                else torch.tensor(float(ior), dtype=depths.dtype, device=depths.device)
            )  # fmt: skip
            t = coupled_terms(depths, n, level, cfg.window, cfg.newton_iters, update_cache=False)
            s = residual_scale(
                t.e_front[None], t.e_back[None], t.ok_front[None], t.ok_back[None],
                cfg.adaptive_robust_rel, cfg.robust_quantile,
            )[0]  # fmt: skip
    finally:
        level.fixed, level.n_fixed, level.t_cache = fixed, n_fixed, cache
    level.robust_s = s
    return s


def single_view_energy(
    depth_front: torch.Tensor,
    t_back: torch.Tensor,
    ior: torch.Tensor | float,
    corr: RayCorrespondences,
    smooth_weight: float = 0.0,
    smooth_order: int = 2,
    window: int = 3,
) -> tuple[torch.Tensor, dict]:
    """PNC of ONE view with its own unknowns: the front depth map ``depth_front (H, W)`` and the
    back points' distances ``t_back (H, W)`` along the incident rays (``B = in_point + t
    in_dir``). PCA normals of both point grids, Snell normals of the path. This is the
    under-determined problem (kept to demonstrate the ambiguity; :func:`reconstruct` couples
    two views instead). Returns the scalar energy and a dict with ``E_pnc``."""
    H, W = corr.shape
    check_shape(depth_front, "H W", "depth_front", dims={"H": H, "W": W})
    check_shape(t_back, "H W", "t_back", dims={"H": H, "W": W})
    cam = corr.camera
    lv = PNCLevel.build([corr, corr], torch.ones((), dtype=depth_front.dtype))
    Fg = lv.centers[0] + depth_front[..., None] * lv.rays[0]
    Bg = corr.in_point + t_back[..., None] * corr.in_dir
    grid = torch.stack([Fg, Bg])
    sup = corr.valid[None].expand(2, H, W)
    vp = torch.stack([cam.centers[0], cam.centers[0]])
    P, P_ok = pca_normals_grid(grid, sup, window=window, viewpoint=vp)
    m = corr.valid.reshape(-1)
    S_f, S_b, seg = snell_normals_path(
        Fg.reshape(-1, 3)[m],
        Bg.reshape(-1, 3)[m],
        cam.centers[0],
        corr.in_dir.reshape(-1, 3)[m],
        ior,
    )
    ok_f = P_ok[0].reshape(-1)[m] & (seg > 1e-6)
    ok_b = P_ok[1].reshape(-1)[m] & (seg > 1e-6)
    e_f = torch.where(ok_f, pnc_term(P[0].reshape(-1, 3)[m], S_f), torch.zeros_like(seg))
    e_b = torch.where(ok_b, pnc_term(P[1].reshape(-1, 3)[m], S_b), torch.zeros_like(seg))
    n = int(ok_f.sum() + ok_b.sum())
    e = (e_f.sum() + e_b.sum()) / max(n, 1)
    fp = lv.footprint[:1] * depth_front.detach()[corr.valid].median()
    e_so = smoothness(depth_front[None], fp, smooth_order).sum()
    return e + smooth_weight * e_so, {"E_pnc": e.detach(), "n_terms": n}


# ============================================================================ initialisation
def _pivot_depths(views: list[RayCorrespondences]) -> torch.Tensor:
    """Depth ``(2,)`` of the object centre in each camera: the turntable axis point nearest to
    the ray through the silhouette centroid, or the midpoint of the two camera centres."""
    out = []
    c0, c1 = views[0].camera.centers[0], views[1].camera.centers[0]
    for v in views:
        cam = v.camera
        ys, xs = torch.nonzero(v.object_mask, as_tuple=True)
        uv = torch.stack([xs.to(cam.dtype).mean(), ys.to(cam.dtype).mean()])[None, None]
        o, d = cam.rays(uv)
        o, d = o[0, 0], d[0, 0]
        if v.axis_point is not None and v.axis_dir is not None:
            a, u = v.axis_point.to(o), _normalize(v.axis_dir.to(o))
            # closest point on the camera ray to the axis line
            w0 = o - a
            b = (d * u).sum()
            den = 1 - b * b
            s = (b * (w0 * u).sum() - (w0 * d).sum()) / den.clamp_min(1e-9)
            p = o + s * d
        else:
            p = 0.5 * (c0 + c1)
        Tcw = cam.T_cam_world[0]
        out.append((Tcw[:3, :3] @ p + Tcw[:3, 3])[2])
    return torch.stack(out)


def initial_depths(
    views: list[RayCorrespondences], method: str = "inflate"
) -> tuple[torch.Tensor, torch.Tensor]:
    """Answer-free starting depth maps ``(2, H, W)`` and the object radius estimate (metres).

    ``"inflate"``: inside each silhouette, ``D = z_c - h`` with ``h = sqrt(2 R dt - dt^2)``
    (``dt`` the distance to the silhouette edge, ``R`` its maximum: a disc inflates to a
    sphere), ``z_c`` the depth of the turntable axis; ``"slab"``: ``D = z_c - R`` everywhere.
    Outside the silhouette ``D = z_c``.
    """
    import cv2

    if method not in ("inflate", "slab"):
        raise ShapeError(f"init: expected 'inflate' or 'slab', found {method!r}")
    zc = _pivot_depths(views)
    out, radii = [], []
    for k, v in enumerate(views):
        m = v.object_mask.detach().cpu().numpy().astype(np.uint8)
        m = np.pad(m, 1)
        dt = cv2.distanceTransform(m, cv2.DIST_L2, 5)[1:-1, 1:-1].astype(np.float64)
        dtt = torch.as_tensor(dt, dtype=v.camera.dtype, device=v.camera.device)
        R = dtt.max().clamp_min(1.0)
        fpx = zc[k] / v.camera.K[0, 0, 0]
        if method == "inflate":
            h = torch.sqrt((2 * R * dtt - dtt * dtt).clamp_min(0)) * fpx
        else:
            h = torch.where(dtt > 0, R * fpx, torch.zeros_like(dtt))
        out.append(zc[k] - h)
        radii.append(R * fpx)
    return torch.stack(out), torch.stack(radii).mean()


def _resample_depth(depth: torch.Tensor, src: PinholeCamera, dst: PinholeCamera) -> torch.Tensor:
    """Depth maps ``(H, W)`` of ``src`` resampled onto the pixel grid of ``dst`` (same pose,
    scaled intrinsics): bilinear in the pixel coordinates."""
    uv = dst.pixel_grid().reshape(-1, 2)
    d = dst.pixels_to_camera_directions(uv[None])[0]
    Ks = src.K[0]
    u = Ks[0, 0] * d[:, 0] + Ks[0, 1] * d[:, 1] + Ks[0, 2]
    v = Ks[1, 1] * d[:, 1] + Ks[1, 2]
    H, W = depth.shape
    g = torch.stack([2.0 * u / max(W - 1, 1) - 1.0, 2.0 * v / max(H - 1, 1) - 1.0], -1)
    out = F.grid_sample(
        depth[None, None], g.reshape(1, -1, 1, 2).to(depth.dtype), mode="bicubic",
        padding_mode="border", align_corners=True,
    )  # fmt: skip
    return out.reshape(dst.height, dst.width)


# ============================================================================ optimiser
class _LevelProblem:
    """The energy of one resolution level as a function of a pyramid of depth updates."""

    def __init__(
        self,
        D0: torch.Tensor,
        radius: float,
        lv: PNCLevel,
        cfg: PNCConfig,
        ior_raw: torch.Tensor,
    ) -> None:
        """``D0 (2, H, W)`` the starting depths, ``ior_raw`` the IOR parameter ``log(n - 1)``."""
        self.D0, self.radius, self.lv, self.cfg = D0, radius, lv, cfg
        H, W = D0.shape[-2:]
        self.size = (H, W)
        # Multi-resolution (pyramid) parametrisation of the depth update: the low frequencies
        # (thicker/thinner, tilted) are only weakly tied to the energy compared with the
        # normals and would take thousands of per-pixel steps; a coarse grid per octave gives
        # each frequency band its own step (a simple preconditioner).
        self.xs: list[torch.Tensor] = []
        s = 1
        while True:
            h, w = max(2, -(-(H - 1) // s) + 1), max(2, -(-(W - 1) // s) + 1)
            self.xs.append(torch.zeros(2, h, w, dtype=D0.dtype, device=D0.device))
            self.xs[-1].requires_grad_(True)
            if h <= cfg.pyramid_min or w <= cfg.pyramid_min or not cfg.pyramid:
                break
            s *= 2
        self.fit_ior = bool(cfg.estimate_ior and cfg.lr_ior > 0)
        self.ior_raw = ior_raw.detach().clone().requires_grad_(self.fit_ior)
        # the optimiser sees ``scale * E`` (set per stage: L-BFGS stages scale by the start)
        self.scale = 1.0

    def depths(self) -> torch.Tensor:
        """``(2, H, W)`` the start plus the summed pyramid of updates (times the radius)."""
        tot = self.xs[0]
        for xl in self.xs[1:]:
            tot = (
                tot
                + F.interpolate(xl[None], size=self.size, mode="bilinear", align_corners=True)[0]
            )
        return self.D0 + self.radius * tot

    def ior(self) -> torch.Tensor:
        return 1.0 + torch.exp(self.ior_raw)

    def energy(self) -> tuple[torch.Tensor, CoupledTerms]:
        return config_energy(self.depths(), self.ior(), self.lv, self.cfg)

    def logged_energy(self) -> tuple[torch.Tensor, dict[str, torch.Tensor | float]]:
        """The energy and the parts each iteration records (for :func:`torchrecon.optim.minimize`)."""
        E, t = self.energy()
        return E * self.scale, {
            "energy": E.detach(),
            "E_pnc": t.E_pnc,
            "E_so": t.E_so,
            "ior": self.ior().detach(),
            "n_terms": t.n_terms,
        }

    def freeze_masks(self, _k: int = 0, stage: Stage | None = None) -> None:
        """Freeze which terms take part (at the start of every optimiser stage); an L-BFGS
        stage also scales the energy by its start (its line search's tolerances are absolute;
        the secant search's solves scale the same way)."""
        self.lv.unfreeze()
        with torch.no_grad():
            E, terms = self.energy()
        self.lv.freeze(terms)
        self.scale = 1.0
        if stage is not None and stage.optimizer == "lbfgs":
            self.scale = 1.0 / max(float(E), 1e-30)


def _history_entry(
    level: int, stride: int, optimizer: str, it: int, energy: float, E_pnc: float,
    E_so: float, ior: float, n_terms: int,
) -> dict:  # fmt: skip
    """One entry of the surface stage's history (the on-disk format, docs/surface.md)."""
    return {
        "level": level, "stride": stride, "optimizer": optimizer, "iter": it,
        "energy": energy, "E_pnc": E_pnc, "E_so": E_so, "ior": ior, "n_terms": n_terms,
    }  # fmt: skip


def _init_scale_entry(stride: int, scale: float, energy: float, ior: float) -> dict:
    """The history entry of the thickness start (``level -3``, its re-fitted energy, the
    scale kept as ``init_scale``)."""
    rec = _history_entry(-3, stride, "init_scale", 0, energy, energy, 0.0, ior, 0)
    rec["init_scale"] = scale
    return rec


def _pnc_record(level: int, stride: int, r: StepRecord) -> dict:
    """The history entry of an optimiser step."""
    t = r.terms
    return _history_entry(
        level, stride, r.stage, r.iteration, t.get("energy", r.energy), t["E_pnc"], t["E_so"], t["ior"],
        int(t["n_terms"]),
    )  # fmt: skip


def _run_level(
    prob: _LevelProblem,
    li: int,
    stride: int,
    n_adam: int,
    n_lbfgs: int,
    history: list[dict],
    progress: Callable[[dict], None] | None,
) -> None:
    """Adam then L-BFGS on one level (the term masks frozen per stage), by the optimiser
    driver; every ``history_every``-th record goes to ``history``, each one to ``progress``."""
    cfg = prob.cfg
    groups = [{"params": prob.xs, "lr": cfg.lr / math.sqrt(len(prob.xs))}]
    if prob.fit_ior:
        groups.append({"params": [prob.ior_raw], "lr": cfg.lr_ior})
    stages = [
        Stage("adam", n_adam, lr_decay=cfg.lr_decay),
        # the driver's line-search budget (Stage.max_eval): with torch's default for one
        # iteration per step (one evaluation) the strong Wolfe search never left the start
        Stage(
            "lbfgs", n_lbfgs, lr=1.0, history_size=cfg.lbfgs_history,
            max_eval=int(cfg.lbfgs_max_eval),
        ),
    ]  # fmt: skip

    def on_step(r: StepRecord) -> None:
        if progress is not None:
            progress(_pnc_record(li, stride, r))

    res = minimize(
        prob.logged_energy, groups, stages, on_stage_start=prob.freeze_masks,
        callback=on_step, record_every=cfg.history_every,
        tol=cfg.stop_tol if cfg.stop_tol > 0 else None, patience=cfg.stop_patience,
    )  # fmt: skip
    history.extend(_pnc_record(li, stride, r) for r in res.history)
    prob.lv.unfreeze()


def _inner_solve(
    D: torch.Tensor,
    ior: float,
    radius: float,
    lv: PNCLevel,
    cfg: PNCConfig,
    n: int,
    optimizer: str = "adam",
) -> tuple[float, torch.Tensor]:
    """Fit the fast (per-pixel) modes at a fixed IOR by ``n`` steps of ``optimizer``
    (``"adam"`` or ``"lbfgs"``): ``(energy, depths)``."""
    c = replace(cfg, estimate_ior=False)
    prob = _LevelProblem(D, radius, lv, c, torch.tensor(math.log(ior - 1.0), dtype=D.dtype))
    lv.reset_cache()
    n_adam, n_lbfgs = (0, n) if optimizer == "lbfgs" else (n, 0)
    _run_level(prob, 0, 0, n_adam, n_lbfgs, [], None)
    with torch.no_grad():
        E, _ = prob.energy()
    return float(E), prob.depths().detach()


def _parabola_min(xs: list[float], es: list[float], lo: float, hi: float) -> float:
    """Vertex of the parabola through three points, clipped to ``[lo, hi]`` (the lowest point,
    unclipped, where it is not convex). The closed form of the default schedule's three-point
    steps; :func:`profile_vertex` is the least-squares form for any number of points."""
    (x0, x1, x2), (e0, e1, e2) = xs, es
    den = (x0 - x1) * (x0 - x2) * (x1 - x2)
    a = (x2 * (e1 - e0) + x1 * (e0 - e2) + x0 * (e2 - e1)) / den
    b = (x2 * x2 * (e0 - e1) + x1 * x1 * (e2 - e0) + x0 * x0 * (e1 - e2)) / den
    if a <= 0:
        return xs[int(np.argmin(es))]
    return float(min(max(-b / (2 * a), lo), hi))


def _ior_step(
    E_best: float,
    D_best: torch.Tensor,
    ior: float,
    h: float,
    radius: float,
    lv: PNCLevel,
    cfg: PNCConfig,
    inner: int,
    optimizer: str = "adam",
) -> tuple[float, torch.Tensor, float]:
    """One parabola step of the IOR profile: the energies at ``ior - h`` and ``ior + h`` (depths
    re-fitted for ``inner`` iterations from ``D_best``) with ``E_best`` at ``ior``, the vertex
    re-fitted too; returns the lowest ``(energy, depths, ior)`` of the four."""
    lo, hi = (float(x) for x in cfg.ior_range)
    cn = [max(lo, ior - h), ior, min(hi, ior + h)]
    if cn[0] == ior or cn[2] == ior:  # at a bound: the step goes the other way
        cn = [ior - h, ior, ior] if cn[2] == ior else [ior, ior, ior + h]
        cn = [min(max(c, lo), hi) for c in cn]
        cn = sorted({*cn})
        while len(cn) < 3:
            cn.append(cn[-1])
    res = [_inner_solve(D_best, n_, radius, lv, cfg, inner, optimizer) for n_ in (cn[0], cn[2])]
    if len({*cn}) < 3:  # two distinct points only: keep the lower
        pool = [(E_best, D_best, ior), (res[0][0], res[0][1], cn[0]), (res[1][0], res[1][1], cn[2])]
        return min(pool, key=lambda t: t[0])
    n_star = _parabola_min(
        cn, [res[0][0], E_best, res[1][0]], max(lo, ior - 2 * h), min(hi, ior + 2 * h)
    )
    E_new, D_new = _inner_solve(D_best, n_star, radius, lv, cfg, inner, optimizer)
    pool = [
        (E_new, D_new, n_star),
        (E_best, D_best, ior),
        (res[0][0], res[0][1], cn[0]),
        (res[1][0], res[1][1], cn[2]),
    ]
    return min(pool, key=lambda t: t[0])


def _phase_record(
    phase: str, level: int, r: int, rounds: int, energy: torch.Tensor | float, ior: float
) -> dict:
    """The progress record of one round of a profile search (one host read per round)."""
    return {"phase": phase, "level": level, "round": r + 1, "rounds": rounds,
            "energy": float(energy), "ior": float(ior)}  # fmt: skip


def progress_steps(cfg: PNCConfig) -> int:
    """How many times :func:`reconstruct` calls ``progress`` for one pair with ``cfg``: every
    iteration of every level, every round of the coarse search and of each IOR refinement."""
    n_lv = len(cfg.strides)
    steps = sum(cfg.iters) + sum(cfg.lbfgs_iters or ())
    if cfg.search_rounds > 0:
        steps += cfg.search_rounds
    rounds = _refine_rounds(cfg)
    if cfg.estimate_ior and rounds > 0:
        levels = sorted({k % n_lv for k in cfg.refine_levels})
        steps += sum(_level_rounds(cfg, li)[0] for li in levels)
    return steps


def _level_rounds(cfg: PNCConfig, li: int) -> tuple[int, float]:
    """``(rounds, first half-width)`` of the IOR refinement on level ``li``: with the converged
    method, ``refine_rounds_later`` / ``refine_ior_later`` (where set) on every refinement level
    after the first of ``refine_levels``; otherwise ``refine_rounds`` (``secant_rounds``) and
    ``refine_ior``."""
    rounds, h = _refine_rounds(cfg), float(cfg.refine_ior)
    n_lv = len(cfg.strides)
    levels = {k % n_lv for k in cfg.refine_levels}
    if cfg.refine_method == "converged" and levels and li >= 0 and li % n_lv > min(levels):
        if int(cfg.refine_rounds_later) > 0:
            rounds = int(cfg.refine_rounds_later)
        if float(cfg.refine_ior_later) > 0:
            h = float(cfg.refine_ior_later)
    return rounds, h


def _level_steps(cfg: PNCConfig, li: int) -> int:
    """The step limit of a converged profile point's solve on level ``li``:
    ``converged_steps_later`` (where set) on every refinement level after the first of
    ``refine_levels``, else ``converged_steps``."""
    n_lv = len(cfg.strides)
    levels = {k % n_lv for k in cfg.refine_levels}
    later = levels and li >= 0 and li % n_lv > min(levels)
    if later and int(cfg.converged_steps_later) > 0:
        return int(cfg.converged_steps_later)
    return int(cfg.converged_steps)


def _refine_rounds(cfg: PNCConfig) -> int:
    """Rounds of the fine-level IOR refinement of ``cfg`` (each reports once)."""
    return int(cfg.secant_rounds if cfg.refine_method == "secant" else cfg.refine_rounds)


def _drop_pair(progress: Callable[[dict], None] | None) -> Callable[[dict], None] | None:
    """``progress`` fed the records of a one-pair packed search (without their ``"pair"``)."""
    if progress is None:
        return None
    return lambda r: progress({k: v for k, v in r.items() if k != "pair"})


def global_search(
    D: torch.Tensor,
    ior: float,
    radius: float,
    lv: PNCLevel,
    cfg: PNCConfig,
    history: list[dict] | None = None,
    progress: Callable[[dict], None] | None = None,
) -> tuple[torch.Tensor, float]:
    """Coordinate search over the two weakly determined global modes, the common depth offset
    (the object thicker or thinner) and the refractive index, each by a parabola through three
    profile energies (every profile point re-fits the per-pixel modes with a short Adam run,
    warm-started). Gradient descent alone crawls along this valley; the profile steps across.
    Returns the best depths ``(2, H, W)`` and IOR."""
    if cfg.pack and cfg.search_optimizer == "adam" and float(cfg.stop_tol) == 0.0:
        from torchrecon.surface import packed

        Ds, iors = packed.global_search_packed(
            [D], [ior], packed._Bank([lv], [radius]), cfg, False,
            None if history is None else [history], _drop_pair(progress),
        )  # fmt: skip
        return Ds[0], iors[0]
    step_d, step_n = cfg.search_offset * radius, cfg.search_ior
    opt, n_in = cfg.search_optimizer, cfg.search_inner
    E_best, D_best = _inner_solve(D, ior, radius, lv, cfg, n_in, opt)
    for r in range(cfg.search_rounds):
        # offset
        cand = [-step_d, 0.0, step_d]
        res = [
            _inner_solve(D_best + d, ior, radius, lv, cfg, n_in, opt) for d in (cand[0], cand[2])
        ]
        es = [res[0][0], E_best, res[1][0]]
        d_star = _parabola_min(cand, es, -2 * step_d, 2 * step_d)
        E_new, D_new = _inner_solve(D_best + d_star, ior, radius, lv, cfg, n_in, opt)
        pool = [(E_new, D_new), (E_best, D_best), *res]
        E_best, D_best = min(pool, key=lambda t: t[0])
        if not cfg.estimate_ior or cfg.search_ior <= 0:
            step_d *= 0.5
            if progress is not None:
                progress(_phase_record("depth search", 0, r, cfg.search_rounds, E_best, ior))
            continue
        # refractive index
        E_best, D_best, ior = _ior_step(E_best, D_best, ior, step_n, radius, lv, cfg, n_in, opt)
        if history is not None:
            history.append(_history_entry(-1, 0, "search", r, E_best, E_best, 0.0, ior, 0))
        if progress is not None:
            progress(_phase_record("IOR search", 0, r, cfg.search_rounds, E_best, ior))
        step_d, step_n = 0.5 * step_d, 0.5 * step_n
    return D_best, float(ior)


def _on_window_edge(ior: float, centre: float, h: float, sign: float = 0.0) -> bool:
    """Whether a profile step of width ``h`` around ``centre`` kept an index on its window's
    edge (``ior`` moved by ``h`` or more: the profile was still falling there), and, with
    ``sign`` (+-1), moved that way (a step back toward an earlier centre ends the re-centring:
    the profile points disagree by more than their slope)."""
    move = float(ior) - float(centre)
    return abs(move) >= h * (1.0 - 1e-6) and move * sign >= 0.0


def refine_ior(
    D: torch.Tensor,
    ior: float,
    radius: float,
    lv: PNCLevel,
    cfg: PNCConfig,
    history: list[dict] | None = None,
    progress: Callable[[dict], None] | None = None,
    level: int = -1,
) -> tuple[torch.Tensor, float]:
    """Profile search of the IOR on a fine level, from converged depths ``D (2, H, W)``.

    The coarse level's search (:func:`global_search`) fixes where the result sits along the
    shallow offset/IOR valley, and its 3 x 3 PCA windows on a coarse grid bias that place; the
    finer levels' gradient steps barely move along the valley. On the fine grid the energy does
    tell the IOR apart (on the 256 px sphere: 3.0e-7 at the true index against 5.7e-7 at the
    coarse level's, with the depths re-fitted), provided each profile point is re-fitted
    *gently* from the converged state: a fresh Adam at the levels' step would first knock the
    converged depths about by more than the differences being measured. So every profile point
    runs ``cfg.refine_inner`` Adam iterations at ``cfg.refine_lr_scale`` times the step, the
    centre included, and ``cfg.refine_rounds`` parabola steps (``cfg.refine_ior`` wide, halving)
    pick the index. Returns the best depths and IOR."""
    if cfg.pack and cfg.refine_optimizer == "adam" and float(cfg.stop_tol) == 0.0:
        from torchrecon.surface import packed

        Ds, iors = packed.refine_ior_packed(
            [D], [ior], packed._Bank([lv], [radius]), cfg, False,
            None if history is None else [history], _drop_pair(progress), level,
        )  # fmt: skip
        return Ds[0], iors[0]
    c = replace(cfg, lr=cfg.lr * cfg.refine_lr_scale)
    opt, n_in = cfg.refine_optimizer, cfg.refine_inner
    E_best, D_best = _inner_solve(D, ior, radius, lv, c, n_in, opt)
    h = float(cfg.refine_ior)
    for r in range(int(cfg.refine_rounds)):
        sign = 0.0
        for _ in range(int(cfg.refine_recentre) + 1):
            ior_c = ior
            E_best, D_best, ior = _ior_step(E_best, D_best, ior, h, radius, lv, c, n_in, opt)
            if history is not None:
                history.append(_history_entry(-2, 0, "refine_ior", r, E_best, E_best, 0.0, ior, 0))
            if not _on_window_edge(ior, ior_c, h, sign):
                break
            sign = math.copysign(1.0, ior - ior_c)
        if progress is not None:
            progress(_phase_record("IOR refinement", level, r, int(cfg.refine_rounds), E_best, ior))
        h *= 0.5
    return D_best, float(ior)


def _lbfgs_solve(
    D: torch.Tensor,
    ior: float,
    radius: float,
    lv: PNCLevel,
    cfg: PNCConfig,
    steps: int,
    tol: float | None = None,
    patience: int = 3,
) -> tuple[float, torch.Tensor, float]:
    """The depths converged at a fixed IOR by L-BFGS on the depth pyramid (the term masks
    frozen, the energy scaled by its start so the line search's tolerances hold at every
    size): ``(energy, depths (2, H, W), dE/dn)``, the last the derivative of the energy in the
    index at the converged depths -- by the envelope theorem the slope of the profile
    ``E*(n) = min_D E(D, n)``. With ``tol``, at most ``steps`` steps: the solve stops once the
    energy has not fallen below ``(1 - tol)`` times its best for ``patience`` steps."""
    if cfg.packed_lbfgs:
        from torchrecon.surface.packed import lbfgs_solve_levels

        job = (D, float(ior), float(radius), lv)
        return lbfgs_solve_levels([job], cfg, steps, tol, patience)[0]
    c = replace(cfg, estimate_ior=False)
    prob = _LevelProblem(D, radius, lv, c, _raw(ior, D))
    lv.reset_cache()
    lv.unfreeze()
    with torch.no_grad():
        E0, terms = prob.energy()
    lv.freeze(terms)
    scale = 1.0 / max(float(E0), 1e-30)

    def energy() -> tuple[torch.Tensor, dict[str, torch.Tensor | float]]:
        E, t = prob.energy()
        return E * scale, {"E_pnc": t.E_pnc, "E_so": t.E_so}

    if steps > 0:
        stage = Stage("lbfgs", steps, lr=1.0, history_size=cfg.lbfgs_history, max_eval=6)
        minimize(energy, prob.xs, [stage], tol=tol, patience=int(patience))
    lv.unfreeze()
    lv.reset_cache()
    Dn = prob.depths().detach()
    n_t = torch.tensor(ior, dtype=D.dtype, device=D.device, requires_grad=True)
    E, _ = config_energy(Dn, n_t, lv, cfg)
    (g,) = torch.autograd.grad(E, n_t)
    return float(E.detach()), Dn, float(g)


def secant_profile_search(
    D: torch.Tensor,
    ior: float,
    radius: float,
    lv: PNCLevel,
    cfg: PNCConfig,
    first_step: float,
    rounds: int,
    history: list[dict] | None = None,
    progress: Callable[[dict], None] | None = None,
    level: int = -1,
    phase: str = "IOR refinement",
) -> tuple[torch.Tensor, float]:
    """A secant (Newton) search for the minimum of the profile ``E*(n) = min_D E(D, n)`` from
    depths ``D (2, H, W)`` and the index ``ior``, with converged depths and exact slopes.

    Every profile point is an L-BFGS solve of the depth pyramid at a fixed index
    (``cfg.secant_steps`` steps, warm-started from the previous point, :func:`_lbfgs_solve`);
    its slope ``dE*/dn`` is, by the envelope theorem, the energy's partial derivative in ``n``
    at the converged depths (one gradient). The first step goes ``first_step`` downhill; the
    next ``rounds - 1`` take the secant root of the slope inside the nearest bracket (two
    points with slopes of opposite signs) or, before there is one, a step downhill twice the
    points' spread (:func:`_next_index`), inside ``cfg.ior_range``; the lowest point is kept.
    Each round reports once (``phase``). Returns the depths and the IOR."""
    lo, hi = (float(x) for x in cfg.ior_range)
    steps = int(cfg.secant_steps)
    E, D, g = _lbfgs_solve(D, ior, radius, lv, cfg, steps)
    pts = [(E, D, ior, g)]
    n_new = min(max(ior - math.copysign(first_step, g), lo), hi)
    for r in range(int(rounds)):
        if all(n_new != p[2] for p in pts):
            near = min(pts, key=lambda p: abs(p[2] - n_new))
            E, D, g = _lbfgs_solve(near[1], n_new, radius, lv, cfg, steps)
            pts.append((E, D, n_new, g))
        best = min(pts, key=lambda t: t[0])
        if history is not None:
            history.append(
                _history_entry(-2 if level != 0 else -1, 0, phase, r, best[0], best[0], 0.0,
                               best[2], 0)
            )  # fmt: skip
        if progress is not None:
            progress(_phase_record(phase, level, r, int(rounds), best[0], best[2]))
        n_new = _next_index(pts, lo, hi)
    best = min(pts, key=lambda t: t[0])
    return best[1], float(best[2])


def _next_index(pts: list[tuple], lo: float, hi: float) -> float:
    """The next profile point from ``(E, D, n, dE*/dn)`` points: the secant root of the slope
    inside the bracket of the nearest pair with slopes of opposite signs (the minimum lies
    between them), else a step twice the points' spread downhill of the lowest point."""
    ps = sorted(pts, key=lambda p: p[2])
    brackets = [(a, b) for a, b in zip(ps, ps[1:], strict=False) if a[3] < 0 < b[3]]
    if brackets:
        best = min(pts, key=lambda t: t[0])
        a, b = min(brackets, key=lambda ab: min(abs(ab[0][2] - best[2]), abs(ab[1][2] - best[2])))
        t = -a[3] / (b[3] - a[3])
        return a[2] + min(max(t, 0.1), 0.9) * (b[2] - a[2])
    best = min(pts, key=lambda t: t[0])
    spread = max(ps[-1][2] - ps[0][2], 1e-4)
    return min(max(best[2] - math.copysign(2.0 * spread, best[3]), lo), hi)


def refine_ior_secant(
    D: torch.Tensor,
    ior: float,
    radius: float,
    lv: PNCLevel,
    cfg: PNCConfig,
    history: list[dict] | None = None,
    progress: Callable[[dict], None] | None = None,
    level: int = -1,
) -> tuple[torch.Tensor, float]:
    """The IOR on a fine level from depths ``D (2, H, W)`` (``refine_method="secant"``): the
    secant search on the profile (:func:`secant_profile_search`), the first step
    ``cfg.refine_ior``, ``cfg.secant_rounds`` rounds.

    The energy's valley pairs the index with the object's thickness and fine shape. It is so
    shallow that neither a joint L-BFGS step on (index, common offset) with the shape held (a
    constant depth offset or a uniform displacement along the normals) nor a joint L-BFGS on
    (depths, index) moves the index off where the coarse search left it (measured on the
    128 px sphere: 1.4932 -> 1.4933), and the gentle Adam re-fits of :func:`refine_ior` leave
    profile points too unconverged to compare to better than a few thousandths. What does
    tell the index apart is the profile with the depths *converged* at each index (the same
    sphere: ``E*`` falls monotonically from 1.79e-7 at 1.490 to 6.6e-8 at the true 1.5, the
    depths there within 0.02 % of the truth), and its slope comes for free. Returns the depths
    and the IOR."""
    return secant_profile_search(
        D, ior, radius, lv, cfg, float(cfg.refine_ior), int(cfg.secant_rounds), history,
        progress, level,
    )  # fmt: skip


def profile_vertex(
    ns: Sequence[float], es: Sequence[float], lo: float, hi: float
) -> tuple[float, bool]:
    """The vertex of the least-squares parabola ``E(n) = a n^2 + b n + c`` through the profile
    points ``(ns[i], es[i])`` (at least three distinct indices), clipped to ``[lo, hi]``:
    ``(n*, True)``; where the parabola is not convex (``a <= 0``) or fewer than three distinct
    indices are given, the lowest point and False. Exact on a quadratic profile. The indices
    are centred and scaled before the fit (their spread is a few thousandths)."""
    x = np.asarray(ns, dtype=np.float64)
    e = np.asarray(es, dtype=np.float64)
    if x.shape != e.shape or x.ndim != 1 or x.size == 0:
        raise ShapeError(
            f"profile points: expected as many indices as energies (>= 1), found {x.size} "
            f"and {e.size}"
        )
    k = int(np.nanargmin(e))
    if np.unique(x).size < 3 or not np.all(np.isfinite(e)):
        return float(min(max(x[k], lo), hi)), False
    m, w = x.mean(), max(float(np.ptp(x)), 1e-12)
    a, b, _ = np.polyfit((x - m) / w, e, 2)
    if not a > 0:
        return float(min(max(x[k], lo), hi)), False
    return float(min(max(m - w * b / (2.0 * a), lo), hi)), True


def refine_ior_converged(
    D: torch.Tensor,
    ior: float,
    radius: float,
    lv: PNCLevel,
    cfg: PNCConfig,
    history: list[dict] | None = None,
    progress: Callable[[dict], None] | None = None,
    level: int = -1,
) -> tuple[torch.Tensor, float]:
    """The IOR by a parabola search on the *converged* profile ``E*(n) = min_D E(D, n)`` from
    depths ``D (2, H, W)`` (``refine_method="converged"``).

    The profile refinement (:func:`refine_ior`) re-fits its points at ``n +- h`` for a fixed
    count of gentle Adam steps from depths converged at the centre ``n``: they keep part of the
    centre's shape, their energies are too high by about ``c h^2`` and the parabola's vertex is
    pulled toward the centre. Here every point's depths are solved at its own index until the
    energy stops falling (L-BFGS on the depth pyramid, at most ``cfg.converged_steps`` steps,
    stopped by ``cfg.converged_tol`` / ``cfg.converged_patience``, warm-started from the
    nearest point solved; :func:`_lbfgs_solve`). Each of ``cfg.refine_rounds`` rounds solves
    the points ``c +- h`` around the lowest point ``c`` (``h = cfg.refine_ior``, halving), fits
    the least-squares parabola through every solved point within ``2 h`` of ``c``
    (:func:`profile_vertex`, the vertex at most ``2 h`` away) and solves its vertex; the lowest
    point is kept (on a refinement level after the first of ``cfg.refine_levels``:
    ``cfg.refine_rounds_later`` rounds from ``cfg.refine_ior_later``, where set); with
    ``cfg.converged_ior_tol > 0`` the rounds stop once one moved the kept index by less than
    that from its centre. Meant for a
    coarser level than the finest (``refine_levels=(-2,)`` or
    ``(0,)``): the finer levels' Adam (and ``cfg.converged_polish`` L-BFGS steps on each) then
    polish the depths at the index found. Returns the depths and the IOR."""
    hs = None if history is None else [history]
    Ds, n = _converged_search([D], ior, [radius], [lv], cfg, hs, progress, level)
    assert isinstance(n, float)
    return Ds[0], n


def refine_ior_converged_shared(
    Ds: Sequence[torch.Tensor],
    ior: float,
    radii: Sequence[float],
    lvs: Sequence[PNCLevel],
    cfg: PNCConfig,
    histories: Sequence[list[dict]] | None = None,
    progress: Callable[[dict], None] | None = None,
    level: int = -1,
) -> tuple[list[torch.Tensor], float]:
    """:func:`refine_ior_converged` for ``P`` pairs with one index (``shared_ior``): every
    profile point solves each pair's depths ``Ds[p] (2, H, W)`` at the same index (one L-BFGS
    solve per pair, warm-started from that pair's depths at the nearest index solved) and the
    profile is the pairs' summed converged energy ``sum_p E*_p(n)``; the parabola search is the
    one-pair search's. Every pair's history gets the round records (the summed energies).
    Returns the ``P`` depths and the shared index."""
    if not len(Ds) == len(radii) == len(lvs) >= 1:
        raise ShapeError(
            f"pairs: expected as many depths, radii and levels (>= 1), found {len(Ds)}, "
            f"{len(radii)} and {len(lvs)}"
        )
    hs = None if histories is None else list(histories)
    Dr, n = _converged_search(list(Ds), ior, list(radii), list(lvs), cfg, hs, progress, level)
    assert isinstance(n, float)
    return Dr, n


def _converged_search(
    Ds: list[torch.Tensor],
    ior: float | Sequence[float],
    radii: list[float],
    lvs: list,
    cfg: PNCConfig,
    histories: list[list[dict]] | None,
    progress: Callable[[dict], None] | None,
    level: int,
    own_index: bool = False,
) -> tuple[list[torch.Tensor], float | list[float]]:
    """The converged parabola search of :func:`refine_ior_converged` on the pairs ``Ds``
    (each ``(2, H, W)``): with ``own_index=False`` one index ``ior`` for all, on the summed
    profile of the pairs (one pair: its own profile); with ``own_index=True`` every pair its own
    index ``ior[p]`` and its own profile, the pairs searched in lock step. The points of a
    round (the first solve, then ``c +- h``, then the vertices) are solved with
    ``cfg.packed_lbfgs`` as packed L-BFGS problems
    (:func:`~torchrecon.surface.packed.lbfgs_solve_levels`): one index's pairs as one problem,
    one point after the other (``c - h`` before ``c + h``); with ``own_index`` all the pairs'
    points of the round as one problem. Without it one ``torch.optim.LBFGS`` solve after the
    other (:func:`_lbfgs_solve`, in the same order). The round records go to
    each pair's history; with ``own_index`` the ``progress`` records carry ``"pair"`` (the
    position in ``Ds``). Returns the depths and the index (``own_index``: the ``P`` indices)."""
    P = len(Ds)
    lo, hi = (float(x) for x in cfg.ior_range)
    steps, tol = _level_steps(cfg, level), float(cfg.converged_tol)
    pat = int(cfg.converged_patience)
    ior_tol = float(cfg.converged_ior_tol)
    groups = [[p] for p in range(P)] if own_index else [list(range(P))]
    starts = [float(x) for x in ior] if own_index else [float(ior)]  # type: ignore[union-attr, arg-type]
    # per group its profile points (summed energy, the group's depths, index, summed slope)
    pts: list[list[tuple[float, list[torch.Tensor], float, float]]] = [[] for _ in groups]

    def solve(jobs: list[tuple[int, list[torch.Tensor], float]]) -> None:
        one_by_one = not (cfg.packed_lbfgs and cfg.converged_pack_points)
        if not own_index and len(jobs) > 1 and one_by_one:  # one index: one after the other
            for jb in jobs:
                solve([jb])
            return
        flat = [(p, D_p, n) for gi, D0, n in jobs for p, D_p in zip(groups[gi], D0, strict=True)]
        if cfg.packed_lbfgs:  # all the round's points of all pairs: one packed L-BFGS problem
            from torchrecon.surface.packed import lbfgs_solve_levels

            res = lbfgs_solve_levels(
                [(D_p, n, radii[p], lvs[p]) for p, D_p, n in flat], cfg, steps, tol, pat
            )
        else:
            res = [
                _lbfgs_solve(D_p, n, radii[p], lvs[p], cfg, steps, tol, pat) for p, D_p, n in flat
            ]
        k = 0
        for gi, _, n in jobs:
            E_sum, g_sum, out = 0.0, 0.0, []
            for E, Dn, g in res[k : k + len(groups[gi])]:
                ok = math.isfinite(E) and bool(torch.isfinite(Dn).all())
                E_sum += E if ok else math.inf  # a failed point never wins
                g_sum += g
                out.append(Dn)
            k += len(groups[gi])
            pts[gi].append((E_sum, out, n, g_sum))

    def job(gi: int, n: float, queued: list) -> None:  # warm-started from the nearest solved
        if all(abs(n - q[2]) > 1e-9 for q in pts[gi]) and all(
            abs(n - q[2]) > 1e-9 for q in queued if q[0] == gi
        ):
            queued.append((gi, min(pts[gi], key=lambda q: abs(q[2] - n))[1], n))

    solve([(gi, [Ds[p] for p in grp], starts[gi]) for gi, grp in enumerate(groups)])
    rounds, h = _level_rounds(cfg, level)
    for r in range(rounds):
        cs = [min(pg, key=lambda q: q[0]) for pg in pts]
        queued: list = []
        for gi, c in enumerate(cs):
            for n in (max(lo, c[2] - h), min(hi, c[2] + h)):
                job(gi, n, queued)
        solve(queued)
        if cfg.converged_resolve_centre:  # the centre again, from its lower neighbour
            queued = []
            for gi, c in enumerate(cs):
                nb = [q for q in pts[gi] if 0 < abs(q[2] - c[2]) <= h * (1 + 1e-9)]
                low = min(nb, key=lambda q: q[0]) if nb else None
                if low is not None and low[0] < c[0]:
                    queued.append((gi, low[1], c[2]))
            solve(queued)
            for gi, c in enumerate(cs):  # one point per index: the lower of its solves
                same = [q for q in pts[gi] if abs(q[2] - c[2]) <= 1e-9]
                keep = min(same, key=lambda q: q[0])
                pts[gi] = [q for q in pts[gi] if abs(q[2] - c[2]) > 1e-9 or q is keep]
        queued, stars = [], []
        for gi, c in enumerate(cs):
            win = [q for q in pts[gi] if abs(q[2] - c[2]) <= 2 * h * (1 + 1e-9)]
            n_star, ok = profile_vertex(
                [q[2] for q in win], [q[0] for q in win],
                max(lo, c[2] - 2 * h), min(hi, c[2] + 2 * h),
            )  # fmt: skip
            stars.append(n_star)
            if ok:
                job(gi, n_star, queued)
        solve(queued)
        for gi, grp in enumerate(groups):
            best = min(pts[gi], key=lambda q: q[0])
            if histories is not None:
                for p in grp:
                    rec = _history_entry(
                        -2, 0, "refine_converged", r, best[0], best[0], 0.0, best[2], 0
                    )
                    rec["vertex"] = stars[gi]
                    rec["profile"] = [
                        (q[2], q[0], q[3]) for q in sorted(pts[gi], key=lambda q: q[2])
                    ]
                    histories[p].append(rec)
            if progress is not None:
                rec = _phase_record("IOR refinement", level, r, rounds, best[0], best[2])
                progress({**rec, "pair": grp[0]} if own_index else rec)
        h *= 0.5
        if ior_tol > 0 and all(
            abs(min(pg, key=lambda q: q[0])[2] - c[2]) < ior_tol
            for pg, c in zip(pts, cs, strict=True)
        ):
            break  # the index stopped moving: the remaining rounds would refine within ior_tol
    bests = [min(pg, key=lambda q: q[0]) for pg in pts]
    if own_index:
        return [b[1][0] for b in bests], [float(b[2]) for b in bests]
    return bests[0][1], float(bests[0][2])


# (offset, index) stencil of the joint step, in units of its step sizes: the centre, both axes
# both ways and one diagonal -- the six points that fix a quadratic in two variables
_JOINT_STENCIL = ((0.0, 0.0), (1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0), (1.0, 1.0))


def joint_quadratic_step(energies: Sequence[float], clip: float = 2.0) -> tuple[float, float, bool]:
    """The minimum of the quadratic ``E(x, y) = c0 + c1 x + c2 y + c3 x^2 + c4 x y + c5 y^2``
    through the six energies of :data:`_JOINT_STENCIL` (``x``, ``y`` in units of the steps):
    ``(x*, y*, True)`` where its Hessian is positive definite (each coordinate clipped to
    ``[-clip, clip]``), else the lowest stencil point and False."""
    if len(energies) != len(_JOINT_STENCIL):
        raise ShapeError(
            f"energies: expected {len(_JOINT_STENCIL)} stencil energies, found {len(energies)}"
        )
    A = np.array([[1.0, x, y, x * x, x * y, y * y] for x, y in _JOINT_STENCIL])
    c = np.linalg.solve(A, np.asarray(energies, dtype=np.float64))
    H = np.array([[2.0 * c[3], c[4]], [c[4], 2.0 * c[5]]])
    if np.all(np.isfinite(H)) and H[0, 0] > 0 and np.linalg.det(H) > 0:
        x, y = -np.linalg.solve(H, c[1:3])
        return float(np.clip(x, -clip, clip)), float(np.clip(y, -clip, clip)), True
    k = int(np.nanargmin(np.asarray(energies, dtype=np.float64)))
    return _JOINT_STENCIL[k][0], _JOINT_STENCIL[k][1], False


def refine_ior_joint(
    D: torch.Tensor,
    ior: float,
    radius: float,
    lv: PNCLevel,
    cfg: PNCConfig,
    history: list[dict] | None = None,
    progress: Callable[[dict], None] | None = None,
    level: int = -1,
) -> tuple[torch.Tensor, float]:
    """The IOR on a fine level by a joint second-order step on (common depth offset, index)
    from converged depths ``D (2, H, W)`` (``refine_method="joint"``), in place of the profile
    search's re-fitted points.

    Each of ``cfg.refine_rounds`` rounds: the energy at six (offset, index) points around the
    current state with the depths' shape held (both maps moved by a common offset of
    ``cfg.joint_offset`` times the radius, the index by ``cfg.refine_ior``, halving per round;
    the term masks frozen at the centre; six evaluations without gradient), the minimum of
    the quadratic through them (:func:`joint_quadratic_step`, at most two steps out), then the
    depths re-solved once there (``cfg.refine_inner`` gentle Adam iterations at
    ``cfg.refine_lr_scale`` of the step, as :func:`refine_ior` re-fits its points). The
    re-solved state is kept where its energy is below the centre's. Returns the depths and the
    IOR."""
    lo, hi = (float(x) for x in cfg.ior_range)
    gentle = replace(cfg, lr=cfg.lr * cfg.refine_lr_scale)
    a = float(cfg.joint_offset) * float(radius)
    b = float(cfg.refine_ior)
    D_best, n_best = D, float(ior)

    def ev(Dk: torch.Tensor, n: float) -> float:
        lv.reset_cache()
        E, _ = config_energy(Dk, torch.tensor(n, dtype=D.dtype, device=D.device), lv, cfg)
        return float(E)

    with torch.no_grad():
        lv.unfreeze()
        lv.reset_cache()
        E_c, terms = config_energy(
            D_best, torch.tensor(n_best, dtype=D.dtype, device=D.device), lv, cfg
        )
        E_best = float(E_c)
    for r in range(int(cfg.refine_rounds)):
        with torch.no_grad():
            lv.unfreeze()
            lv.reset_cache()
            _, terms = config_energy(
                D_best, torch.tensor(n_best, dtype=D.dtype, device=D.device), lv, cfg
            )
            lv.freeze(terms)
            es = [ev(D_best + x * a, min(max(n_best + y * b, lo), hi)) for x, y in _JOINT_STENCIL]
            lv.unfreeze()
        x, y, _ = joint_quadratic_step(es)
        n_new = min(max(n_best + y * b, lo), hi)
        E_new, D_new = _inner_solve(
            D_best + x * a, n_new, radius, lv, gentle, int(cfg.refine_inner)
        )
        if math.isfinite(E_new) and bool(torch.isfinite(D_new).all()) and E_new < E_best:
            E_best, D_best, n_best = E_new, D_new, n_new
        if history is not None:
            rec = _history_entry(-2, 0, "refine_joint", r, E_best, E_best, 0.0, n_best, 0)
            rec["offset_m"], rec["ior_step"] = x * a, y * b
            history.append(rec)
        if progress is not None:
            progress(_phase_record("IOR refinement", level, r, int(cfg.refine_rounds), E_best,
                                   n_best))  # fmt: skip
        b *= 0.5
        a *= 0.5
    return D_best, float(n_best)


def _prepare_views(views: list[RayCorrespondences], cfg: PNCConfig) -> list[RayCorrespondences]:
    """The pair checked, on the first view's device and dtype, incident rays denoised."""
    _check_views(views, cfg.min_valid)
    dtype, device = views[0].in_point.dtype, views[0].in_point.device
    views = [v.to(device=device, dtype=dtype) for v in views]
    masks, points = [v.valid for v in views], [v.in_point for v in views]
    noise = None
    if cfg.denoise_window == "auto" and float(cfg.denoise_noise_min) > 0:
        noise = cfg.denoise_noise(masks, points)  # measured once: the rule and the summary
    window = cfg.denoise_window_for(masks, noise=noise)
    if window > 1:
        edge = int(cfg.denoise_edge) if int(cfg.denoise_edge) > 1 else None
        views = [v.smoothed(window, cfg.denoise_degree, edge) for v in views]
    if cfg.denoise_window == "auto":
        # the window the rule chose, for the summary (an integer window is in the settings)
        extra = {"denoise_window": window}
        if noise is not None and math.isfinite(noise):
            extra["denoise_noise_um"] = int(round(noise * 1e6))  # micrometres (metres in)
        views = [v.replace(counts={**v.counts, **extra}) for v in views]
    return views


def _start_depths(
    views: list[RayCorrespondences], cfg: PNCConfig, init_depths: torch.Tensor | None
) -> tuple[torch.Tensor, float]:
    """Starting depth maps ``(2, H, W)`` and the object radius estimate (metres)."""
    if init_depths is None:
        D_full, radius = initial_depths(views, cfg.init)
    else:
        dims = {"H": views[0].shape[0], "W": views[0].shape[1]}
        check_shape(init_depths, "2 H W", "init_depths", dims=dims)
        v0 = views[0].in_point
        D_full = init_depths.to(device=v0.device, dtype=v0.dtype).clone()
        radius = (D_full.max() - D_full.min()).clamp_min(1e-3) * 0.5
    return D_full, float(radius)


def crop_boxes(
    views: list[RayCorrespondences], strides: Sequence[int], window: int = 3
) -> list[tuple[int, int, int, int]]:
    """Per view ``(y0, y1, x0, x1)``: the bounding box of the silhouette (``object_mask``)
    grown by a margin of ``(window // 2 + 2)`` coarsest pixels, its start aligned to every
    stride (so that a crop's subsampled grid is a window of the whole image's)."""
    a = 1
    for st in strides:
        a = math.lcm(a, int(st))
    m = (window // 2 + 2) * max(int(st) for st in strides)
    out = []
    for v in views:
        H, W = v.shape
        ys, xs = torch.nonzero(v.object_mask, as_tuple=True)
        if ys.numel() == 0:
            out.append((0, H, 0, W))
            continue
        y0, y1 = max(int(ys.min()) - m, 0), min(int(ys.max()) + 1 + m, H)
        x0, x1 = max(int(xs.min()) - m, 0), min(int(xs.max()) + 1 + m, W)
        out.append(((y0 // a) * a, y1, (x0 // a) * a, x1))
    return out


def _fit_box(
    b: tuple[int, int, int, int], hh: int, ww: int, H: int, W: int, a: int
) -> tuple[int, int, int, int]:
    """Box ``b`` grown to ``hh x ww`` (at its end, or at its start where the image ends; the
    start stays a multiple of ``a``)."""
    y0, _, x0, _ = b
    if y0 + hh > H:
        y0 = max(((H - hh) // a) * a, 0)
    if x0 + ww > W:
        x0 = max(((W - ww) // a) * a, 0)
    return (y0, min(y0 + hh, H), x0, min(x0 + ww, W))


def _level_views(views: list[RayCorrespondences], stride: int) -> list[RayCorrespondences]:
    corr = [v.subsample(stride) for v in views]
    for k, c in enumerate(corr):
        if c.n_valid < 3:
            raise ShapeError(
                f"view {k}: expected valid correspondences at stride {stride}, found {c.n_valid}"
            )
    return corr


def _check_calibration(D0: torch.Tensor, ior: torch.Tensor, lv: PNCLevel) -> None:
    """Refuse a pair whose incident rays mostly never meet the other view's surface."""
    with torch.no_grad():
        _, terms0 = coupled_energy(D0, ior, lv, 0.0)
    n_ok = int(terms0.ok_back.sum())
    n_all = int(terms0.ok_back.numel())
    if n_all and n_ok < 0.1 * n_all:
        raise CalibrationError(
            f"correspondences: expected the incident rays to meet the object, found "
            f"{n_all - n_ok} of {n_all} that never meet the other view's surface "
            f"(wrong calibration, or views not of one object?)"
        )


def _raw(ior: float, like: torch.Tensor) -> torch.Tensor:
    """The optimiser's IOR parameter ``log(n - 1)`` of an index ``n``."""
    return torch.tensor(math.log(ior - 1.0), dtype=like.dtype, device=like.device)


def _solve_level(
    li: int,
    D0: torch.Tensor,
    ior_raw: torch.Tensor,
    radius: float,
    lv: PNCLevel,
    cfg: PNCConfig,
    history: list[dict],
    progress: Callable[[dict], None] | None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """One level of the schedule from depths ``D0 (2, h, w)``: the profile search (first level),
    Adam/L-BFGS, the IOR refinement (the levels ``refine_levels`` names). Returns the finite
    depths and the IOR parameter."""
    stride = cfg.strides[li]
    if li == 0 and cfg.search_rounds > 0:
        set_robust_scale(lv, D0, 1.0 + torch.exp(ior_raw), cfg)
        D0, ior0 = global_search(
            D0, float(1.0 + torch.exp(ior_raw)), radius, lv, cfg, history, progress
        )
        ior_raw = _raw(ior0, D0)
    set_robust_scale(lv, D0, 1.0 + torch.exp(ior_raw), cfg)
    prob = _LevelProblem(D0, radius, lv, cfg, ior_raw)
    _run_level(prob, li, stride, cfg.iters[li], cfg.lbfgs_schedule[li], history, progress)
    with torch.no_grad():
        D_new = prob.depths().detach()
        ior_raw = prob.ior_raw.detach()
    n_lv = len(cfg.strides)
    if (
        cfg.estimate_ior
        and _refine_rounds(cfg) > 0
        and li in {k % n_lv for k in cfg.refine_levels}
        and bool(torch.isfinite(D_new).all())
    ):
        refine = {
            "secant": refine_ior_secant,
            "joint": refine_ior_joint,
            "converged": refine_ior_converged,
        }.get(cfg.refine_method, refine_ior)
        set_robust_scale(lv, D_new, 1.0 + torch.exp(ior_raw), cfg)
        D_new, ior_ref = refine(
            D_new, float(1.0 + torch.exp(ior_raw)), radius, lv, cfg, history, progress, li
        )
        ior_raw = _raw(ior_ref, D_new)
    elif _final_steps(cfg, li) and bool(torch.isfinite(D_new).all()):
        set_robust_scale(lv, D_new, 1.0 + torch.exp(ior_raw), cfg)
        Dl, nl = final_index_step(
            [D_new], [float(1.0 + torch.exp(ior_raw))], [radius], [lv], cfg, li, [history]
        )
        D_new, ior_raw = Dl[0], _raw(nl[0], Dl[0])
    elif _polishes(cfg, li) and bool(torch.isfinite(D_new).all()):
        D_new = polish_depths(D_new, float(1.0 + torch.exp(ior_raw)), radius, lv, cfg, li)
    with torch.no_grad():
        D_out = torch.where(torch.isfinite(D_new), D_new, D0)
        if not torch.isfinite(ior_raw):
            ior_raw = _raw(cfg.ior_init, D0)
    return D_out, ior_raw


def reconstruct(
    views: list[RayCorrespondences],
    config: PNCConfig | None = None,
    progress: Callable[[dict], None] | None = None,
    init_depths: torch.Tensor | None = None,
) -> SurfaceResult:
    """Reconstruct both surfaces and the refractive index from a front and a back view.

    Args:
        views: ``[front, back]`` :class:`RayCorrespondences` in one object frame, same image
            size ``H x W``.
        config: :class:`PNCConfig` (schedule, weights, initialisation).
        progress: called after every iteration with ``{"level", "iter", "energy", "ior", ...}``
            (e.g. to drive a progress bar).
        init_depths: optional ``(2, H, W)`` starting depths instead of ``config.init``.

    Returns:
        a :class:`~torchrecon.surface.result.SurfaceResult` (depth maps ``(2, H, W)``, PCA and
        Snell normal maps, back points, IOR, energy history, pixel counts). Never NaN: pixels
        whose path cannot be formed are masked and counted.

    Raises:
        ShapeError: not two views, different image sizes, too few valid pixels, inconsistent
            settings (:meth:`PNCConfig.validate`).
        CalibrationError: the incident rays of most pixels never meet the other view's surface
            (the correspondences and the cameras disagree: a wrong calibration).
    """
    cfg = config or PNCConfig()
    cfg.check()
    with _threads(cfg.threads):
        return _reconstruct(views, cfg, progress, init_depths)


@contextlib.contextmanager
def _threads(n: int):
    """torch's intra-op thread count set to ``n`` for the block (0: left as it is), the
    caller's count restored after."""
    n, old = int(n), torch.get_num_threads()
    if n <= 0 or n == old:
        yield
        return
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def _reconstruct(
    views: list[RayCorrespondences],
    cfg: PNCConfig,
    progress: Callable[[dict], None] | None,
    init_depths: torch.Tensor | None,
) -> SurfaceResult:
    """:func:`reconstruct` with checked settings, on the thread count the caller set."""
    from torchrecon.surface.result import SurfaceResult

    if cfg.compile:
        from torchrecon.surface import packed

        if packed.can_pack(cfg):
            # the compiled energy is the packed one: the pair as a batch of one (the same
            # schedule, to float rounding: tests/surface/test_packed.py)
            return packed.reconstruct_packed([views], cfg, _drop_pair(progress), [init_depths])[0]
    t_start = time.perf_counter()
    views = _prepare_views(views, cfg)
    D_start, radius = _start_depths(views, cfg, init_depths)
    z_ref = D_start.detach().median()
    ior_raw = _raw(cfg.ior_init, D_start)
    history: list[dict] = []
    H, W = views[0].shape
    boxes = crop_boxes(views, cfg.strides, cfg.window) if cfg.crop else [(0, H, 0, W)] * 2
    if boxes[0][1] - boxes[0][0] != boxes[1][1] - boxes[1][0] or (
        boxes[0][3] - boxes[0][2] != boxes[1][3] - boxes[1][2]
    ):
        # the two maps are stacked: one crop size for both (the larger box, kept in the image)
        hh = max(b[1] - b[0] for b in boxes)
        ww = max(b[3] - b[2] for b in boxes)
        a = math.lcm(*(int(st) for st in cfg.strides))
        hh, ww = min(-(-hh // a) * a, H), min(-(-ww // a) * a, W)
        boxes = [_fit_box(b, hh, ww, H, W, a) for b in boxes]
    work = [v.crop(*b) for v, b in zip(views, boxes, strict=True)]
    D_prev = torch.stack([D_start[k, b[0] : b[1], b[2] : b[3]] for k, b in enumerate(boxes)])
    cam_prev = [v.camera for v in work]
    for li, stride in enumerate(cfg.strides):
        corr = _level_views(work, stride)
        full = None if not cfg.crop else (-(-H // stride), -(-W // stride))
        lv = PNCLevel.build(corr, z_ref, cfg.pca_min_valid, full, cfg.segment_weight * radius)
        cams = [c.camera for c in corr]
        D0 = torch.stack([_resample_depth(D_prev[k], cam_prev[k], cams[k]) for k in (0, 1)])
        if li == 0:
            _check_calibration(D0, 1.0 + torch.exp(ior_raw), lv)
            if cfg.init_scales and init_depths is None and not cfg.crop:
                from torchrecon.surface.packed import thickness_start

                ior0 = float(1.0 + torch.exp(ior_raw))
                set_robust_scale(lv, D0, ior0, cfg)
                D0, sc, e0 = thickness_start(D0, _pivot_depths(views), ior0, radius, lv, cfg)
                history.append(_init_scale_entry(stride, sc, e0, ior0))
        D_prev, ior_raw = _solve_level(li, D0, ior_raw, radius, lv, cfg, history, progress)
        cam_prev = cams
    # final evaluation at full resolution, on the whole image
    lv = PNCLevel.build(views, z_ref, cfg.pca_min_valid, seg_ref=cfg.segment_weight * radius)
    D_fin = D_start.detach().clone()
    for k, b in enumerate(boxes):
        D_fin[k, b[0] : b[1], b[2] : b[3]] = _resample_depth(D_prev[k], cam_prev[k], work[k].camera)
    with torch.no_grad():
        ior = 1.0 + torch.exp(ior_raw)
        E, terms = config_energy(D_fin, ior, lv, cfg)
    _check_ior_bounds(float(ior), cfg)
    elapsed = time.perf_counter() - t_start
    return SurfaceResult.from_terms(views, D_fin, ior, terms, history, cfg, elapsed, float(E))


def _polishes(cfg: PNCConfig, li: int) -> bool:
    """Whether level ``li`` ends with the converged refinement's polish at the index found
    (its step limit :meth:`PNCConfig.polish_steps` ``> 0``): every level finer than the last one
    the refinement ran on (with ``refine_levels=(-2,)`` the finest alone; with ``(0,)`` the
    stride-2 and the finest)."""
    n_lv = len(cfg.strides)
    levels = {k % n_lv for k in cfg.refine_levels}
    return (
        cfg.estimate_ior
        and cfg.refine_method == "converged"
        and cfg.polish_steps(li) > 0
        and int(cfg.refine_rounds) > 0
        and bool(levels)
        and li > max(levels)
    )


def polish_depths(
    D: torch.Tensor, ior: float, radius: float, lv: PNCLevel, cfg: PNCConfig, li: int = -1
) -> torch.Tensor:
    """The depths ``D (2, H, W)`` of level ``li`` polished at the fixed index ``ior``: at most
    ``cfg.polish_steps(li)`` L-BFGS steps of the depth pyramid (``converged_polish`` unless
    ``polish_iters`` gives the level its own count), stopped by
    ``cfg.converged_tol`` / ``cfg.converged_patience`` (:func:`_lbfgs_solve`); kept only where
    the energy fell. Returns ``(2, H, W)``."""
    with torch.no_grad():
        lv.unfreeze()
        lv.reset_cache()
        E0, _ = config_energy(D, torch.tensor(ior, dtype=D.dtype, device=D.device), lv, cfg)
    E, Dn, _ = _lbfgs_solve(
        D, ior, radius, lv, cfg, cfg.polish_steps(li), float(cfg.converged_tol),
        int(cfg.converged_patience),
    )  # fmt: skip
    if math.isfinite(E) and E < float(E0) and bool(torch.isfinite(Dn).all()):
        return Dn
    return D


def _final_steps(cfg: PNCConfig, li: int) -> bool:
    """Whether level ``li`` decides the index by :func:`final_index_step` (the finest level,
    ``final_ior_step > 0``, the converged refinement on a coarser level before it)."""
    n_lv = len(cfg.strides)
    levels = {k % n_lv for k in cfg.refine_levels}
    return (
        cfg.estimate_ior
        and cfg.refine_method == "converged"
        and float(cfg.final_ior_step) > 0
        and int(cfg.refine_rounds) > 0
        and bool(levels)
        and li == n_lv - 1
        and li > max(levels)
    )


def final_index_step(
    Ds: Sequence[torch.Tensor],
    iors: Sequence[float],
    radii: Sequence[float],
    lvs: Sequence[PNCLevel],
    cfg: PNCConfig,
    li: int = -1,
    histories: Sequence[list[dict]] | None = None,
    shared: bool = False,
) -> tuple[list[torch.Tensor], list[float]]:
    """The index decided on the finest grid (``cfg.final_ior_step = h > 0``): for each of the
    ``P`` pairs (depths ``Ds[p] (2, H, W)`` at its index ``iors[p]``, found on a coarser grid)
    the depths are solved at ``n - h``, ``n`` and ``n + h``, all three from ``Ds[p]`` with one
    budget (at most :meth:`PNCConfig.polish_steps` L-BFGS steps, ``converged_steps`` where
    that is 0, the converged stop at ``final_ior_tol`` where set), so that no point has a head start the others lack (a
    chain of warm starts makes the last solved point the lowest: its energy then says how
    long it was solved, not where the index is). The vertex of the parabola through the three
    energies (:func:`profile_vertex`, clipped to ``n +- 2 h`` and ``ior_range``) is solved the
    same way from ``Ds[p]`` and kept where its energy is the lowest; otherwise (a concave
    triple, a vertex above a point) the lowest point. With ``shared`` (one index for all pairs,
    ``iors`` equal) the profile is the pairs' summed energy. All solves of a round are one
    packed problem with ``cfg.packed_lbfgs``. Each pair's history gets a ``"refine_final"``
    record with the points ``(index, energy, dE/dn)`` and the vertex. Returns the ``P`` depths
    and indices."""
    P = len(Ds)
    if not len(iors) == len(radii) == len(lvs) == P >= 1:
        raise ShapeError(
            f"pairs: expected as many depths, indices, radii and levels (>= 1), found {P}, "
            f"{len(iors)}, {len(radii)} and {len(lvs)}"
        )
    h = float(cfg.final_ior_step)
    lo, hi = (float(x) for x in cfg.ior_range)
    steps = cfg.polish_steps(li) or int(cfg.converged_steps)
    tol = float(cfg.final_ior_tol) or float(cfg.converged_tol)
    pat = int(cfg.converged_patience)

    def solve(jobs: list[tuple[int, float]]) -> list[tuple[float, torch.Tensor, float]]:
        full = [(Ds[p], n, float(radii[p]), lvs[p]) for p, n in jobs]
        if cfg.packed_lbfgs:
            from torchrecon.surface.packed import lbfgs_solve_levels

            return lbfgs_solve_levels(full, cfg, steps, tol, pat)
        return [_lbfgs_solve(D, n, r, lv, cfg, steps, tol, pat) for D, n, r, lv in full]

    groups = [list(range(P))] if shared else [[p] for p in range(P)]
    centres = [float(iors[g[0]]) for g in groups]
    grid = [[max(lo, c - h), c, min(hi, c + h)] for c in centres]
    jobs = [(p, n) for gi, g in enumerate(groups) for n in grid[gi] for p in g]
    res = dict(zip(jobs, solve(jobs), strict=True))

    def summed(gi: int, n: float) -> float:
        es = [res[(p, n)][0] for p in groups[gi]]
        ok = all(math.isfinite(e) for e in es) and all(
            bool(torch.isfinite(res[(p, n)][1]).all()) for p in groups[gi]
        )
        return float(sum(es)) if ok else math.inf

    stars, vjobs = [], []
    for gi, c in enumerate(centres):
        es = [summed(gi, n) for n in grid[gi]]
        n_star, ok = profile_vertex(grid[gi], es, max(lo, c - 2 * h), min(hi, c + 2 * h))
        stars.append((n_star, ok))
        if ok and all(abs(n_star - n) > 1e-9 for n in grid[gi]):
            vjobs.extend((p, n_star) for p in groups[gi])
    res.update(zip(vjobs, solve(vjobs), strict=True))
    out_D: list[torch.Tensor] = [Ds[p] for p in range(P)]
    out_n: list[float] = [float(iors[p]) for p in range(P)]
    for gi, g in enumerate(groups):
        cand = sorted({n for (p, n) in res if p == g[0]})
        best = min(cand, key=lambda n: summed(gi, n))
        if not math.isfinite(summed(gi, best)):
            continue  # every solve failed: the coarser grid's depths and index kept
        for p in g:
            out_D[p], out_n[p] = res[(p, best)][1], float(best)
            if histories is not None:
                rec = _history_entry(-1, 0, "refine_final", 0, summed(gi, best), 0.0, 0.0, best, 0)
                rec["vertex"] = stars[gi][0]
                rec["profile"] = [(n, res[(p, n)][0], res[(p, n)][2]) for n in cand]
                histories[p].append(rec)
    return out_D, out_n


def _check_ior_bounds(ior: float, cfg: PNCConfig) -> None:
    """Refuse an estimated index that ended on a bound of ``cfg.ior_range``."""
    if not cfg.estimate_ior:
        return
    lo, hi = (float(x) for x in cfg.ior_range)
    for b in (lo, hi):
        if abs(ior - b) <= 1e-6 * b:
            raise CalibrationError(
                f"ior: the optimum sits on the bound {b:g} of ior_range ({lo:g}, {hi:g}): the "
                f"range excludes the solution (widen ior_range, or check the calibration)"
            )


def reconstruct_pairs(
    pairs: Sequence[Sequence[RayCorrespondences]],
    config: PNCConfig | None = None,
    progress: Callable[[dict], None] | None = None,
    init_depths: Sequence[torch.Tensor | None] | None = None,
    shared_ior: bool = False,
    pack: bool | None = None,
) -> list[SurfaceResult]:
    """Reconstruct any number of front/back view pairs (of one object or of several, each pair
    with its own image size) with one set of settings: the batch form of :func:`reconstruct`,
    which is its one-pair case.

    Every pair is its own problem (its own depth maps, profile searches and, unless
    ``shared_ior``, its own IOR). With ``pack`` (default: ``config.pack`` where the settings
    allow it, :func:`torchrecon.surface.packed.can_pack`, and the pairs share one image size)
    the pairs run the schedule in lock step, every solve of every pair packed into one problem
    (:func:`torchrecon.surface.packed.reconstruct_packed`): each result is still the one
    :func:`reconstruct` gives for that pair alone, to float rounding (tested), in less time per
    pair. Otherwise the pairs are solved one after the other. With ``config.pair_workers > 1``
    the pairs are split in that many contiguous shares, each solved so (one call of this
    function) in a spawned CPU process on ``config.threads`` threads (1 if 0); ``progress``
    then sees each share's records once that share is done. ``config.threads`` sets the
    intra-op thread count for the call (0: the caller's).

    Args:
        pairs: ``P`` pairs ``[front, back]`` (:class:`RayCorrespondences`, the two views of a
            pair of one image size ``H_p x W_p``).
        config: :class:`PNCConfig` for all pairs.
        progress: called after every iteration with the record of :func:`reconstruct` plus
            ``"pair"`` (the pair's index).
        init_depths: optional per pair ``(2, H_p, W_p)`` starting depths (or None).
        shared_ior: one refractive index for all pairs (the index steps of the searches
            minimise the pairs' summed energy; needs the packed schedule), else one per pair.
        pack: pack the pairs (None: where possible, see above); True where the settings or
            the sizes do not allow it is refused.

    Returns:
        ``P`` :class:`~torchrecon.surface.result.SurfaceResult` s, in the order of ``pairs``.
    """
    from torchrecon.surface import packed

    cfg = config or PNCConfig()
    cfg.check()
    if init_depths is not None and len(init_depths) != len(pairs):
        raise ShapeError(
            f"init_depths: expected one entry per pair ({len(pairs)}), found {len(init_depths)}"
        )
    sizes = {tuple(v.shape) for views in pairs for v in views}
    possible = packed.can_pack(cfg) and len(sizes) <= 1
    if pack is None:
        pack = bool(cfg.pack) and possible and (len(pairs) > 1 or shared_ior)
    if (pack or shared_ior) and not possible:
        why = "one image size" if len(sizes) > 1 else "the packed schedule's settings"
        raise ShapeError(
            f"pairs: expected {why} to pack the pairs (shared_ior and pack need it), found "
            f"{len(sizes)} image sizes and pack-able settings {packed.can_pack(cfg)}"
        )
    workers = min(int(cfg.pair_workers), len(pairs))
    if workers > 1:
        if shared_ior:
            raise ShapeError(
                f"pair_workers: expected 1 with shared_ior (one index is one problem, in one "
                f"process), found {cfg.pair_workers}"
            )
        devs = {str(v.in_point.device) for views in pairs for v in views}
        if devs != {"cpu"}:
            raise ShapeError(
                f"pair_workers: expected CPU tensors (the workers are CPU processes), found "
                f"devices {sorted(devs)}"
            )
        return _pairs_in_workers(pairs, cfg, workers, progress, init_depths, pack)
    with _threads(cfg.threads):
        if pack:
            return packed.reconstruct_packed(pairs, cfg, progress, init_depths, shared_ior)
        out = []
        for p, views in enumerate(pairs):
            cb = None if progress is None else (lambda r, p=p: progress({**r, "pair": p}))
            init = None if init_depths is None else init_depths[p]
            try:
                out.append(_reconstruct(list(views), cfg, cb, init))
            except TorchreconError as e:
                raise type(e)(f"pair {p}: {e}") from e
        return out


def _pair_share(
    pairs: list, cfg: PNCConfig, init: list | None, pack: bool | None, keep: bool, idx: list[int]
) -> tuple[list[SurfaceResult] | None, list[dict], TorchreconError | None]:
    """One worker's share of :func:`reconstruct_pairs` (run in a spawned process): the results,
    the progress records (when ``keep``), or the error, its pair named by its index ``idx``
    in the whole batch."""
    torch.set_num_threads(int(cfg.threads) or 1)
    recs: list[dict] = []
    one = cfg.replace(pair_workers=1, threads=0)
    try:
        res = reconstruct_pairs(pairs, one, recs.append if keep else None, init, False, pack)
    except TorchreconError as e:
        m = re.match(r"pair (\d+): ", str(e))
        msg = f"pair {idx[int(m.group(1))]}: {str(e)[m.end() :]}" if m else str(e)
        return None, [], type(e)(msg)
    for r in recs:
        r["pair"] = idx[int(r["pair"])]
    return res, recs, None


def _pairs_in_workers(
    pairs: Sequence[Sequence[RayCorrespondences]],
    cfg: PNCConfig,
    workers: int,
    progress: Callable[[dict], None] | None,
    init_depths: Sequence[torch.Tensor | None] | None,
    pack: bool | None,
) -> list[SurfaceResult]:
    """:func:`reconstruct_pairs` with the pairs split in ``workers`` contiguous shares of
    (nearly) equal size, each share one call of it in a spawned process; ``progress`` is fed
    each share's records, in the pairs' order, once the share is done."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    P = len(pairs)
    bounds = [round(P * w / workers) for w in range(workers + 1)]
    shares = [list(range(bounds[w], bounds[w + 1])) for w in range(workers)]
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as ex:
        futs = [
            ex.submit(
                _pair_share,
                [list(pairs[p]) for p in idx],
                cfg,
                None if init_depths is None else [init_depths[p] for p in idx],
                pack,
                progress is not None,
                idx,
            )  # fmt: skip
            for idx in shares
        ]
        got = [f.result() for f in futs]
    out: list[SurfaceResult] = []
    for res, recs, err in got:
        if err is not None:
            raise err
        if progress is not None:
            for r in recs:
                progress(r)
        out.extend(res)
    return out


__all__ = [
    "PNCConfig",
    "PNCLevel",
    "CoupledTerms",
    "FrozenMasks",
    "reconstruct",
    "reconstruct_pairs",
    "coupled_energy",
    "coupled_terms",
    "config_energy",
    "residual_scale",
    "set_robust_scale",
    "single_view_energy",
    "snell_normals_path",
    "pnc_term",
    "smoothness",
    "intersect_depth_map",
    "sample_grid",
    "initial_depths",
    "global_search",
    "refine_ior",
    "refine_ior_secant",
    "refine_ior_joint",
    "refine_ior_converged",
    "refine_ior_converged_shared",
    "profile_vertex",
    "polish_depths",
    "joint_quadratic_step",
    "secant_profile_search",
]
