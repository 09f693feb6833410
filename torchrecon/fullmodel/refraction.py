"""Refraction consistency: the model's surfaces must explain the observed rays by Snell's law.

The surface stage's position-normal consistency (PNC), applied to the full model instead of a
pair of depth maps. For a pixel of view ``v`` with a correspondence, the light leaves the
monitor along the incident ray ``(p, d)``, enters the object at a back point ``B``, crosses it,
leaves at a front point ``F`` on the pixel's camera ray ``(c, r)`` and reaches the camera. On a
model (a closed triangle mesh whose vertices ``x_j`` are the consolidated points):

- ``F`` is where the camera ray first meets the model and ``B`` where the incident ray first
  meets it: the triangles hit are found by ray casting (embree through trimesh) and frozen for
  an outer iteration; the points are the rays' intersections with those triangles' planes, so
  they move with the vertices (differentiable);
- the model's normals ``N_F``, ``N_B`` are the barycentric blends (frozen weights) of the
  area-weighted vertex normals of the current vertices (differentiable);
- the Snell normals ``S_F``, ``S_B`` are those that bend the observed rays into the inner segment
  ``F - B`` with the refractive index ``n`` (:func:`torchrecon.surface.snell_normals_path`).

The energy, minimised over the vertices' displacements along their normals::

    E(t) = 1/|P| sum_{(v, i) in P} [ (1 - |N_F . S_F|) + (1 - |N_B . S_B|) ]
           + lambda / J sum_j 1/|N_j| sum_{j' in N_j} ((t_j - t_j') / l)^2

``P`` the pixels whose two rays both hit the model (the camera ray on a triangle facing the
camera, the incident ray on a triangle facing the light), ``l`` the model's mean edge length
(so ``lambda`` is dimensionless). The seed names this step only ("refraction consistency, the
surface stage's PNC, on the consolidated points"); the ray casting, the frozen triangles, the
normals' blend and the smoothness are derived here. Batched over all views' pixels at once; the
ray casting loops over views.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from torchrecon.config import Settings, setting
from torchrecon.errors import ShapeError, TorchreconError
from torchrecon.fullmodel.consolidate import knn_graph
from torchrecon.geometry.optics import refract
from torchrecon.optim import Stage, minimize
from torchrecon.shape_check import check_shape
from torchrecon.surface import RayCorrespondences, snell_normals_path


@dataclass
class RefractionSettings(Settings):
    """Settings of :func:`refraction_consistency`."""

    smooth: float = setting(1.0, "weight lambda of the smoothness of the displacements", min=0)
    position: float = setting(
        1.0, "weight mu of the ray-position term (the refracted rays must meet)", min=0
    )
    stride: int = setting(2, "every stride-th pixel of each view's correspondences", min=1)
    n_neighbours: int = setting(8, "samples in each smoothness neighbourhood", min=1)
    outer_iters: int = setting(3, "outer iterations (triangles hit recomputed each)", min=1)
    inner_iters: int = setting(20, "L-BFGS iterations per outer iteration", min=1)
    max_step: float = setting(
        1.0, "largest move of a vertex per outer iteration, in mean edge lengths", gt=0
    )
    min_pixels: int = setting(20, "fewest pixels whose rays both hit the model", min=1)


def vertex_normals(x: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Area-weighted unit vertex normals ``(J, 3)`` of the mesh ``x (J, 3)``, ``faces (F, 3)``
    (outward for outward-oriented faces); differentiable in ``x``."""
    check_shape(x, "J 3", "x")
    check_shape(faces, "F 3", "faces")
    a, b, c = x[faces[:, 0]], x[faces[:, 1]], x[faces[:, 2]]
    fn = torch.linalg.cross(b - a, c - a)  # twice the area times the unit normal
    n = torch.zeros_like(x)
    for k in range(3):
        n = n.index_add(0, faces[:, k], fn)
    return n / n.norm(dim=-1, keepdim=True).clamp_min(1e-30)


def cast_first(
    vertices: torch.Tensor, faces: torch.Tensor, origins: torch.Tensor, dirs: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """The first triangle each ray ``origins + t dirs`` (``(N, 3)`` each) meets on the mesh and
    the barycentric weights of the hit: ``tri (N,)`` int64 (-1 for a miss) and ``bary (N, 3)``.
    Embree through trimesh on the CPU; results on the inputs' device."""
    import trimesh

    V = vertices.detach().cpu().to(torch.float64).numpy()
    Fc = faces.detach().cpu().numpy()
    mesh = trimesh.Trimesh(V, Fc, process=False)
    o = origins.detach().cpu().to(torch.float64).numpy()
    d = dirs.detach().cpu().to(torch.float64).numpy()
    tri = np.full(len(o), -1, dtype=np.int64)
    bary = np.zeros((len(o), 3))
    if len(o):
        loc, ray, t = mesh.ray.intersects_location(o, d, multiple_hits=False)
        if len(ray):
            tri[ray] = t
            bary[ray] = trimesh.triangles.points_to_barycentric(mesh.triangles[t], loc)
    dev = origins.device
    return torch.from_numpy(tri).to(dev), torch.from_numpy(bary).to(dev, origins.dtype)


@dataclass
class RefractionTerms:
    """The frozen part of one outer iteration: ``P`` pixels of all views, packed.

    Attributes:
        c, r: ``(P, 3)`` camera centres and unit pixel rays; p, d: ``(P, 3)`` incident rays.
        tri_f, tri_b: ``(P,)`` the triangles hit by the camera ray and by the incident ray.
        bary_f, bary_b: ``(P, 3)`` barycentric weights of the hits.
        view: ``(P,)`` the view of each pixel.
    """

    c: torch.Tensor
    r: torch.Tensor
    p: torch.Tensor
    d: torch.Tensor
    tri_f: torch.Tensor
    tri_b: torch.Tensor
    bary_f: torch.Tensor
    bary_b: torch.Tensor
    view: torch.Tensor

    @property
    def n_pixels(self) -> int:
        return int(self.c.shape[0])


def pixel_rays(
    correspondences: Sequence[RayCorrespondences | None], stride: int, like: torch.Tensor
) -> tuple[torch.Tensor, ...]:
    """The valid pixels of every view (every ``stride``-th), packed: ``c, r, p, d (P, 3)`` and
    ``view (P,)``, in the dtype and device of ``like``."""
    C, R, Pp, D, Vw = [], [], [], [], []
    for v, corr in enumerate(correspondences):
        if corr is None:
            continue
        c = corr.subsample(stride).to(device=like.device, dtype=like.dtype)
        m = c.valid
        n = int(m.sum())
        C.append(c.exit_origin[m])
        R.append(c.exit_dir[m])
        Pp.append(c.in_point[m])
        D.append(c.in_dir[m])
        Vw.append(torch.full((n,), v, dtype=torch.int64, device=like.device))
    if not C:
        raise TorchreconError("refraction: expected correspondences in some views, found none")
    return torch.cat(C), torch.cat(R), torch.cat(Pp), torch.cat(D), torch.cat(Vw)


def refraction_terms(
    x: torch.Tensor, faces: torch.Tensor, rays: tuple[torch.Tensor, ...]
) -> RefractionTerms:
    """Cast the packed ``rays`` (:func:`pixel_rays`) on the mesh ``(x, faces)`` and keep the
    pixels whose camera ray hits a triangle facing the camera and whose incident ray hits a
    triangle facing the light (a different one)."""
    c, r, p, d, view = rays
    tri_f, bary_f = cast_first(x, faces, c, r)
    tri_b, bary_b = cast_first(x, faces, p, d)
    with torch.no_grad():
        a, b, cc = x[faces[:, 0]], x[faces[:, 1]], x[faces[:, 2]]
        fn = torch.linalg.cross(b - a, cc - a)
        ok = (tri_f >= 0) & (tri_b >= 0) & (tri_f != tri_b)
        tf, tb = tri_f.clamp_min(0), tri_b.clamp_min(0)
        ok &= ((fn[tf] * r).sum(-1) < 0) & ((fn[tb] * d).sum(-1) < 0)
    k = torch.nonzero(ok).flatten()
    return RefractionTerms(
        c[k], r[k], p[k], d[k], tri_f[k], tri_b[k], bary_f[k], bary_b[k], view[k]
    )


def _plane_hit(
    x: torch.Tensor, faces: torch.Tensor, tri: torch.Tensor, o: torch.Tensor, d: torch.Tensor
) -> torch.Tensor:
    """Where rays ``o + t d`` meet the planes of the triangles ``tri`` of ``(x, faces)``."""
    f = faces[tri]
    a, b, c = x[f[:, 0]], x[f[:, 1]], x[f[:, 2]]
    n = torch.linalg.cross(b - a, c - a)
    den = (d * n).sum(-1)
    den = torch.where(den.abs() > 1e-30, den, torch.full_like(den, 1e-30))
    t = ((a - o) * n).sum(-1) / den
    return o + t[:, None] * d


def _blend(vn: torch.Tensor, faces: torch.Tensor, tri: torch.Tensor, bary: torch.Tensor):
    n = (vn[faces[tri]] * bary[..., None]).sum(1)
    return n / n.norm(dim=-1, keepdim=True).clamp_min(1e-30)


def _line_distance(q: torch.Tensor, o: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """Squared distances ``(P,)`` of points ``q`` from the lines ``o + s u`` (``u`` unit)."""
    w = q - o
    a = (w * u).sum(-1, keepdim=True)
    perp = w - a * u
    return (perp * perp).sum(-1)


def refraction_energy(
    x: torch.Tensor,
    faces: torch.Tensor,
    terms: RefractionTerms,
    ior: float | torch.Tensor,
    length: float | None = None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The refraction terms of the model ``(x (J, 3), faces (F, 3))`` for the frozen ``terms``.

    Returns ``E_pnc`` (scalar, the mean over the pixels of ``(1 - |N_F . S_F|) + (1 - |N_B .
    S_B|)``) and ``{"pnc": (P,), "position": (P,)}``: the per-pixel PNC terms and, with a
    ``length`` (metres), the squared distances, over ``length^2``, of ``B`` from the camera ray
    refracted at ``F`` by the model's normal plus of ``F`` from the incident ray refracted at
    ``B`` (0 when the two rays meet). Differentiable in ``x``."""
    vn = vertex_normals(x, faces)
    F_ = _plane_hit(x, faces, terms.tri_f, terms.c, terms.r)
    B_ = _plane_hit(x, faces, terms.tri_b, terms.p, terms.d)
    N_F = _blend(vn, faces, terms.tri_f, terms.bary_f)
    N_B = _blend(vn, faces, terms.tri_b, terms.bary_b)
    S_F, S_B, _ = snell_normals_path(F_, B_, terms.c, terms.d, ior)
    e = (1.0 - (N_F * S_F).sum(-1).abs()) + (1.0 - (N_B * S_B).sum(-1).abs())
    parts = {"pnc": e}
    if length is not None:
        # the reversed camera ray entering at F, and the incident light entering at B
        u_f, _ = refract(terms.r, N_F, 1.0 / ior)
        u_b, _ = refract(terms.d, N_B, 1.0 / ior)
        parts["position"] = (_line_distance(B_, F_, u_f) + _line_distance(F_, B_, u_b)) / (
            length * length
        )
    return e.mean(), parts


@dataclass
class RefractionResult:
    """What :func:`refraction_consistency` reached.

    Attributes:
        points: ``(J, 3)`` the moved vertices.
        history: one record per outer iteration: ``iteration``, ``E``, ``E_pnc`` (mean PNC
            terms over the pixels), ``E_smooth``, ``pixels`` (pixels whose rays both hit the
            model), ``max_step`` (m) and, with an ``error_fn``, ``error``.
        converged: whether the step fell below a hundredth of the mean edge length.
    """

    points: torch.Tensor
    history: list[dict[str, Any]] = field(default_factory=list)
    converged: bool = False


def refraction_consistency(
    vertices: torch.Tensor,
    faces: torch.Tensor,
    correspondences: Sequence[RayCorrespondences | None],
    ior: float,
    settings: RefractionSettings | None = None,
    *,
    error_fn: Callable[[torch.Tensor], float] | None = None,
) -> RefractionResult:
    """Move the vertices ``(J, 3)`` of the closed, outward-oriented mesh ``faces (F, 3)`` along
    their normals so that the model explains every view's correspondences by Snell's law with
    refractive index ``ior`` (module doc). Device and dtype come from ``vertices``."""
    s = settings or RefractionSettings()
    check_shape(vertices, "J 3", "vertices")
    check_shape(faces, "F 3", "faces")
    if not vertices.is_floating_point():
        raise ShapeError(f"vertices: expected floating points, found {vertices.dtype}")
    if not ior > 1.0:
        raise ShapeError(f"ior: expected a refractive index > 1, found {ior}")
    x0 = vertices.detach()
    faces = faces.to(device=x0.device, dtype=torch.int64)
    rays = pixel_rays(correspondences, s.stride, x0)
    e = x0[faces[:, [1, 2, 0]]] - x0[faces]
    ell = float(e.norm(dim=-1).mean())
    neighbours = knn_graph(x0, s.n_neighbours)
    n0 = vertex_normals(x0, faces).detach()
    t = torch.zeros(x0.shape[0], dtype=x0.dtype, device=x0.device, requires_grad=True)
    J = x0.shape[0]

    def positions() -> torch.Tensor:
        tt = torch.tanh(t / (s.max_step * ell)) * (s.max_step * ell)  # bounded move per round
        return x0 + tt[:, None] * n0, tt

    history: list[dict[str, Any]] = []
    converged = False
    for k in range(int(s.outer_iters)):
        with torch.no_grad():
            xk, _ = positions()
        terms = refraction_terms(xk, faces, rays)
        if terms.n_pixels < s.min_pixels:
            raise TorchreconError(
                f"refraction: expected at least {s.min_pixels} pixels whose rays both meet the "
                f"model, found {terms.n_pixels} of {rays[0].shape[0]} (correspondences from "
                f"another object or frame?)"
            )

        def energy(terms=terms):
            x, tt = positions()
            e_pnc, parts = refraction_energy(x, faces, terms, ior, ell)
            e_pos = s.position * parts["position"].mean()
            dd = (tt[:, None] - tt[neighbours]) / ell
            e_sm = s.smooth * (dd * dd).mean(-1).sum() / J
            return e_pnc + e_pos + e_sm, {"E_pnc": e_pnc, "E_position": e_pos, "E_smooth": e_sm}

        res = minimize(energy, [t], [Stage("lbfgs", int(s.inner_iters), history_size=10)])
        with torch.no_grad():
            x, _ = positions()
            step = float((x - xk).norm(dim=-1).max())
            E, parts = energy()
        rec = {
            "iteration": k,
            "E": float(E),
            "E_pnc": float(parts["E_pnc"]),
            "E_position": float(parts["E_position"]),
            "E_smooth": float(parts["E_smooth"]),
            "pixels": terms.n_pixels,
            "max_step": step,
            "inner_iters": res.iterations,
        }
        if error_fn is not None:
            rec["error"] = float(error_fn(x.detach()))
        history.append(rec)
        # the next round starts from here, with the normals of the moved model
        with torch.no_grad():
            x0 = x.detach()
            n0 = vertex_normals(x0, faces).detach()
            t.zero_()
        if step <= 0.01 * ell:
            converged = True
            break
    return RefractionResult(x0, history, converged)


__all__ = [
    "RefractionSettings",
    "RefractionResult",
    "RefractionTerms",
    "vertex_normals",
    "cast_first",
    "pixel_rays",
    "refraction_terms",
    "refraction_energy",
    "refraction_consistency",
]
