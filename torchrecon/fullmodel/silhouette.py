"""Silhouette consistency: the rim points of the model must project onto every view's silhouette
boundary, while the displacement field stays smooth.

The energy of the talk (Part III, after Wu et al. 2018), for samples ``x_j = x_j^0 + Delta_j``
and ``V`` views with silhouettes ``Omega_v``::

    E(Delta) = sum_j [ sum_v delta_j^v D(q_j^v, dOmega_v) l_j^v
                       + (beta / l) / |N_j| sum_{j' in N_j} ||Delta_j - Delta_j'||^2 ]

What is taken from the seed and what is derived here (its text names the terms only):

- ``q_j^v`` is the projection of ``x_j`` into view ``v`` (OpenCV pinhole, pixel centres at
  integer coordinates).
- ``D(q, dOmega_v)`` is the distance in pixels from ``q`` to the boundary of the silhouette: the
  absolute value of a signed Euclidean distance map of the silhouette (scipy's
  ``distance_transform_edt``, shifted by half a pixel so the boundary lies between the object's
  and the background's pixel centres), interpolated bilinearly at ``q`` (so it is differentiable
  in ``x_j``), smoothed at 0 as ``sqrt(d^2 + eps^2)``. It is multiplied by the pixel's footprint
  ``l_j^v = z_j^v / f_v`` at the point's depth (frozen in each outer iteration), so that the term
  is in metres like the consolidation's data term.
- ``D`` from a binary mask is a staircase up to half a pixel off the object's outline; the
  maps are blurred by a Gaussian of ``smooth_px`` (1) pixels so that their zero level follows
  the outline between the steps (added here: on a 5 cm sphere seen at 48 x 48 the step took the
  hull's 0.40 mm to 0.53 mm with the staircase, to 0.39 mm blurred).
- ``delta_j^v`` ("rim point of view v", not defined on the slide) is 1 where the sample's normal
  is nearly perpendicular to the view's ray, ``|n_j . r_j^v| < rim_cos``, and 0 elsewhere; it is
  recomputed from the current normals' estimate (the start's normals) in each outer iteration.
  With ``rim_max_px`` a rim point must also project within that many pixels of the boundary: a
  flat face seen edge-on (the top of a hull seen from a ring of level cameras) has normals
  perpendicular to the rays, but only its farthest edge lies on the silhouette's boundary, and
  pulling the rest onto it would fold the face.
- The smoothness term is the consolidation's, divided by the mean footprint ``l`` so that
  ``beta`` is dimensionless.

All views are handled at once: the ``(V, J)`` projections are one batched matrix product and the
distance maps one batched ``grid_sample``; the only loop over views computes the distance
transforms (scipy, on the CPU, a few milliseconds per view).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from torchrecon.config import Settings, setting
from torchrecon.errors import ShapeError, TorchreconError
from torchrecon.fullmodel.consolidate import displacement_field, knn_graph
from torchrecon.geometry.cameras import PinholeCamera
from torchrecon.optim import Stage, minimize
from torchrecon.shape_check import check_shape


@dataclass
class SilhouetteSettings(Settings):
    """Settings of :func:`silhouette_consistency`."""

    beta: float = setting(0.2, "weight of the smoothness of the displacement field", min=0)
    rim_cos: float = setting(
        0.15, "a sample is a rim point of a view where |n . ray| is below this", gt=0, lt=1
    )
    n_neighbours: int = setting(8, "samples in each smoothness neighbourhood N_j", min=1)
    outer_iters: int = setting(8, "outer iterations (rim sets and footprints recomputed)", min=1)
    inner_iters: int = setting(20, "L-BFGS iterations per outer iteration", min=1)
    eps_px: float = setting(0.05, "smoothing of the distance at 0 (pixels)", gt=0)
    tol_px: float = setting(0.01, "stop when no sample moved by more than this (pixels)", gt=0)
    smooth_px: float = setting(
        1.0,
        "Gaussian blur (pixels) of the boundary distance maps: follows the outline between the "
        "mask's pixel steps (0: the staircase)",
        min=0,
        max=8,
    )
    rim_occlusion: float = setting(
        3.0,
        "with the model's faces: a rim candidate whose camera line meets the model both in front "
        "of it and behind it, farther than this many mean edge lengths, is not a rim point",
        gt=0,
    )
    rim_max_px: float | None = setting(
        None,
        "a rim point must also project within this many pixels of the view's silhouette boundary "
        "(None: no such condition)",
        gt=0,
    )


def boundary_distance_maps(
    silhouettes: torch.Tensor, dtype: torch.dtype, smooth_px: float = 0.0
) -> torch.Tensor:
    """Signed distances ``(V, H, W)`` in pixels to the silhouettes' boundaries: positive outside,
    negative inside, 0 half-way between an object pixel's centre and its background neighbour's
    (scipy's exact Euclidean transform on the CPU; on the silhouettes' device). Pixels outside the
    image count as background.

    ``smooth_px > 0`` blurs each map with a Gaussian of that standard deviation (pixels, scipy's
    ``gaussian_filter``): the mask's boundary is a staircase of pixel edges up to half a pixel
    off the object's outline, and the blurred distance's zero level follows the outline between
    the steps (a straight edge is kept exactly; a boundary curving with radius ``rho`` pixels
    moves by about ``smooth_px^2 / (2 rho)``)."""
    from scipy.ndimage import distance_transform_edt, gaussian_filter

    check_shape(silhouettes, "V H W", "silhouettes")
    s = silhouettes.detach().cpu().numpy().astype(bool)
    out = np.zeros(s.shape, dtype=np.float64)
    for v in range(s.shape[0]):  # one transform per view
        if not s[v].any():
            raise TorchreconError(
                f"silhouettes: expected the object in every view, found an empty silhouette in view {v}"
            )
        padded = np.pad(s[v], 1, mode="constant", constant_values=False)
        d_in = distance_transform_edt(padded)[1:-1, 1:-1]
        d_out = distance_transform_edt(~s[v])
        out[v] = np.where(s[v], -(d_in - 0.5), d_out - 0.5)
        if smooth_px > 0:
            out[v] = gaussian_filter(out[v], float(smooth_px), mode="nearest")
    return torch.from_numpy(out).to(device=silhouettes.device, dtype=dtype)


def _project(cams: PinholeCamera, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``uv (V, J, 2)`` and ``z (V, J)`` of ``x (J, 3)`` in all views (batched)."""
    T = cams.T_cam_world
    p = torch.einsum("vab,jb->vja", T[:, :3, :3], x) + T[:, None, :3, 3]
    z = p[..., 2]
    zs = torch.where(z > 1e-12, z, torch.full_like(z, 1e-12))
    K = cams.K
    u = K[:, None, 0, 0] * p[..., 0] / zs + K[:, None, 0, 1] * p[..., 1] / zs + K[:, None, 0, 2]
    w = K[:, None, 1, 1] * p[..., 1] / zs + K[:, None, 1, 2]
    return torch.stack([u, w], dim=-1), z


def sample_maps(maps: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """Bilinear values ``(V, J)`` of ``maps (V, H, W)`` at pixel coordinates ``uv (V, J, 2)``
    (pixel centres at integers; outside the image the border value is repeated)."""
    V, H, W = maps.shape
    g = torch.stack(
        [2.0 * uv[..., 0] / max(W - 1, 1) - 1.0, 2.0 * uv[..., 1] / max(H - 1, 1) - 1.0], -1
    )
    out = F.grid_sample(
        maps[:, None], g[:, :, None, :], mode="bilinear", padding_mode="border", align_corners=True
    )
    return out[:, 0, :, 0]


def rim_weights(
    cams: PinholeCamera, x: torch.Tensor, normals: torch.Tensor, rim_cos: float
) -> torch.Tensor:
    """``delta (V, J)`` in {0, 1}: 1 where the sample's normal is within ``rim_cos`` of
    perpendicular to the view's ray, and the sample lies in front of the camera."""
    centres = cams.centers  # (V, 3)
    ray = x[None] - centres[:, None]  # (V, J, 3)
    dist = ray.norm(dim=-1).clamp_min(1e-12)
    cos = (ray * normals[None]).sum(-1) / dist
    _, z = _project(cams, x)
    return ((cos.abs() < rim_cos) & (z > 0)).to(x.dtype)


def unoccluded_rims(
    cams: PinholeCamera,
    x: torch.Tensor,
    faces: torch.Tensor,
    rim: torch.Tensor,
    tol: float,
) -> torch.Tensor:
    """``rim (V, J)`` with the candidates dropped whose camera line meets the model ``(x,
    faces)`` both in front of and behind the sample, farther than ``tol`` (m) from it: a rim
    point is where the line of sight grazes the object, so it is the first or the last point
    of the model on its line (near the rim of a convex part the line crosses the object by a
    short chord that starts or ends at the sample). A point in a concavity can have a normal
    perpendicular to a view's ray and project near the boundary (the hollow of a dish seen
    edge-on) and still lie between two parts of the object on its line: it cannot be on the
    silhouette's boundary. Ray casting with trimesh (embree where installed), the candidates
    of all views at once."""
    import trimesh

    vv, jj = torch.nonzero(rim > 0, as_tuple=True)
    if vv.numel() == 0:
        return rim
    mesh = trimesh.Trimesh(x.detach().cpu().numpy(), faces.detach().cpu().numpy(), process=False)
    c = cams.centers.detach().to(x)[vv]
    p = x.detach()[jj]
    d = p - c
    dist = d.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    d = d / dist
    o = c.cpu().numpy()
    loc, ray, _ = mesh.ray.intersects_location(o, d.cpu().numpy(), multiple_hits=True)
    out = rim.clone()
    if len(ray):
        loc_t = torch.as_tensor(loc, dtype=x.dtype, device=x.device)
        ray_t = torch.as_tensor(ray, dtype=torch.int64, device=x.device)
        t = ((loc_t - c[ray_t]) * d[ray_t]).sum(-1) - dist[ray_t, 0]  # along the line
        before = torch.zeros(vv.numel(), dtype=torch.bool, device=x.device)
        after = torch.zeros_like(before)
        before[ray_t[t < -tol]] = True
        after[ray_t[t > tol]] = True
        bad = before & after
        out[vv[bad], jj[bad]] = 0
    return out


def silhouette_energy(
    delta: torch.Tensor,
    x0: torch.Tensor,
    cams: PinholeCamera,
    maps: torch.Tensor,
    rim: torch.Tensor,
    footprint: torch.Tensor,
    neighbours: torch.Tensor,
    beta: float,
    eps_px: float,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The silhouette-consistency energy (module doc) and its two terms.

    Args:
        delta: ``(J, 3)`` displacements; x0: ``(J, 3)`` start positions.
        cams: the ``V`` cameras; maps: ``(V, H, W)`` signed boundary distances
            (:func:`boundary_distance_maps`).
        rim: ``(V, J)`` the frozen rim indicators; footprint: ``(V, J)`` frozen metres per pixel.
        neighbours: ``(J, k)`` the smoothness graph; beta: the smoothness weight per metre.
        eps_px: the distance's smoothing at 0 (pixels).

    Returns:
        ``E`` (scalar) and ``{"E_sil": ..., "E_smooth": ...}``.
    """
    x = x0 + delta
    uv, _ = _project(cams, x)
    d = sample_maps(maps, uv)
    e_sil = (rim * footprint * torch.sqrt(d * d + eps_px * eps_px)).sum()
    dd = delta[:, None, :] - delta[neighbours]
    e_smooth = beta * (dd * dd).sum(-1).mean(-1).sum()
    return e_sil + e_smooth, {"E_sil": e_sil, "E_smooth": e_smooth}


def silhouette_mismatch(
    vertices: torch.Tensor,
    faces: torch.Tensor,
    silhouettes: torch.Tensor,
    cameras: PinholeCamera,
) -> torch.Tensor:
    """``(V, 2)`` int64 per view: the pixels whose centre ray meets the mesh ``(vertices (J, 3),
    faces (F, 3))`` outside the silhouette, and the silhouette's pixels whose ray misses it.
    The silhouettes are pixel-centre masks, so the true object's counts are near 0 (2 pixels
    of 72 x 256 x 256 on the virtual lab's ring): unlike the silhouette energy's rim points,
    the count has no bias from which vertices count as rim points. Ray casting with trimesh
    (embree where installed), one view at a time; on the vertices' device."""
    import trimesh

    check_shape(vertices, "J 3", "vertices")
    check_shape(faces, "F 3", "faces")
    dims = check_shape(silhouettes, "V H W", "silhouettes")
    if len(cameras) != dims["V"] or (cameras.height, cameras.width) != (dims["H"], dims["W"]):
        raise ShapeError(
            f"cameras: expected {dims['V']} cameras of {dims['W']} x {dims['H']} like the "
            f"silhouettes, found {len(cameras)} of {cameras.width} x {cameras.height}"
        )
    mesh = trimesh.Trimesh(
        vertices.detach().cpu().to(torch.float64).numpy(),
        faces.detach().cpu().numpy(),
        process=False,
    )
    cams = cameras.to(device=torch.device("cpu"), dtype=torch.float64)
    sil = silhouettes.detach().cpu().to(torch.bool).reshape(dims["V"], -1).numpy()
    out = np.zeros((dims["V"], 2), dtype=np.int64)
    for v in range(dims["V"]):  # one view's rays at a time: bounded memory
        o, d = cams[v].pixel_rays()
        hit = mesh.ray.intersects_any(o.reshape(-1, 3).numpy(), d.reshape(-1, 3).numpy())
        out[v, 0] = int((hit & ~sil[v]).sum())
        out[v, 1] = int((~hit & sil[v]).sum())
    return torch.from_numpy(out).to(vertices.device)


@dataclass
class SilhouetteResult:
    """What :func:`silhouette_consistency` reached.

    Attributes:
        points: ``(J, 3)`` the moved samples.
        history: one record per outer iteration: ``iteration``, ``E``, ``E_sil``, ``E_smooth``,
            ``rim_px`` (mean boundary distance of the rim points, pixels), ``n_rim`` (rim
            point-view pairs), ``max_step`` (m) and, with an ``error_fn``, ``error``.
        converged: whether the step fell below ``tol_px`` footprints before ``outer_iters``.
    """

    points: torch.Tensor
    history: list[dict[str, Any]] = field(default_factory=list)
    converged: bool = False


def silhouette_consistency(
    samples: torch.Tensor,
    normals: torch.Tensor,
    silhouettes: torch.Tensor,
    cameras: PinholeCamera,
    settings: SilhouetteSettings | None = None,
    *,
    along_normals: bool = True,
    faces: torch.Tensor | None = None,
    fixed: torch.Tensor | None = None,
    error_fn: Callable[[torch.Tensor], float] | None = None,
) -> SilhouetteResult:
    """Move ``samples (J, 3)`` (with unit ``normals (J, 3)``) so that the rim points' projections
    lie on the boundaries of ``silhouettes (V, H, W)`` seen by ``cameras`` (``V`` views, the
    silhouettes' size), keeping the displacement field smooth. With ``along_normals`` each
    sample moves along its normal only (as in :func:`~torchrecon.fullmodel.consolidate`).
    With ``faces (F, 3)`` (the samples as a mesh's vertices) a rim candidate whose camera line
    passes through the model elsewhere is not a rim point (:func:`unoccluded_rims`; the
    occlusion tolerance is ``rim_occlusion`` mean edge lengths). Samples where ``fixed (J,)``
    (bool) is True do not move (e.g. those the consolidation's data placed: at the image
    sizes measured, a silhouette pins a point to within a tenth of a pixel, 0.3-0.5 mm, which
    exact surface points beat), and hold their neighbours through the smoothness.
    Device and dtype come from ``samples``."""
    s = settings or SilhouetteSettings()
    check_shape(samples, "J 3", "samples")
    check_shape(normals, "J 3", "normals", dims={"J": samples.shape[0]})
    dims = check_shape(silhouettes, "V H W", "silhouettes")
    if len(cameras) != dims["V"] or (cameras.height, cameras.width) != (dims["H"], dims["W"]):
        raise ShapeError(
            f"cameras: expected {dims['V']} cameras of {dims['W']} x {dims['H']} like the silhouettes, "
            f"found {len(cameras)} of {cameras.width} x {cameras.height}"
        )
    if not samples.is_floating_point():
        raise ShapeError(f"samples: expected floating points, found {samples.dtype}")
    x0 = samples.detach()
    cams = cameras.to(device=x0.device, dtype=x0.dtype)
    n = normals.detach().to(x0)
    n = n / n.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    maps = boundary_distance_maps(silhouettes.to(x0.device), x0.dtype, s.smooth_px)
    neighbours = knn_graph(x0, s.n_neighbours)
    fmean = cams.K[:, 0, 0].abs().mean()
    with torch.no_grad():
        _, z0 = _project(cams, x0)
        ell = float(z0.clamp_min(0).mean() / fmean)  # the mean footprint (m per pixel)
    var, displacement = displacement_field(x0, n if along_normals else None)
    if fixed is not None:
        check_shape(fixed, "J", "fixed", dims={"J": x0.shape[0]})
        free = (~fixed.to(device=x0.device, dtype=torch.bool)).to(x0)
        free = free[:, None]
        move = displacement

        def displacement(move=move, free=free):
            return move() * free

    edge = 0.0
    if faces is not None:
        check_shape(faces, "F 3", "faces")
        f = faces.to(device=x0.device, dtype=torch.int64)
        edge = float((x0[f[:, 0]] - x0[f[:, 1]]).norm(dim=-1).mean())

    history: list[dict[str, Any]] = []
    converged = False
    for k in range(int(s.outer_iters)):
        with torch.no_grad():
            xk = x0 + displacement()
            rim = rim_weights(cams, xk, n, s.rim_cos)
            uv_k, z = _project(cams, xk)
            if s.rim_max_px is not None:
                near = sample_maps(maps, uv_k).abs() <= s.rim_max_px
                rim = rim * near.to(rim)
            if faces is not None:
                rim = unoccluded_rims(cams, xk, faces, rim, s.rim_occlusion * edge)
            foot = z.clamp_min(0) / cams.K[:, None, 0, 0].abs()

        def energy(rim=rim, foot=foot):
            return silhouette_energy(
                displacement(), x0, cams, maps, rim, foot, neighbours, s.beta / ell, s.eps_px
            )

        res = minimize(energy, [var], [Stage("lbfgs", int(s.inner_iters), history_size=10)])
        with torch.no_grad():
            x = x0 + displacement()
            step = float((x - xk).norm(dim=-1).max())
            E, terms = energy()
            uv, _ = _project(cams, x)
            d = sample_maps(maps, uv).abs()
            n_rim = float(rim.sum())
            rim_px = float((d * rim).sum() / max(n_rim, 1.0))
        rec = {
            "iteration": k,
            "E": float(E),
            "E_sil": float(terms["E_sil"]),
            "E_smooth": float(terms["E_smooth"]),
            "rim_px": rim_px,
            "n_rim": int(n_rim),
            "max_step": step,
            "inner_iters": res.iterations,
        }
        if error_fn is not None:
            rec["error"] = float(error_fn(x.detach()))
        history.append(rec)
        if step <= s.tol_px * ell:
            converged = True
            break
    with torch.no_grad():
        return SilhouetteResult((x0 + displacement()).detach(), history, converged)


__all__ = [
    "SilhouetteSettings",
    "SilhouetteResult",
    "boundary_distance_maps",
    "unoccluded_rims",
    "rim_weights",
    "sample_maps",
    "silhouette_energy",
    "silhouette_consistency",
    "silhouette_mismatch",
]
