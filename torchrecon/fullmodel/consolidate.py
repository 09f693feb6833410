"""Point consolidation: points sampled on the complete (hull) model move toward the point-set
surface of the surface stage's data, while a smooth displacement field keeps the model complete
where there is no data.

The energy of the talk (Part III, after Wu et al. 2018), for samples ``x_j = x_j^0 + Delta_j``
and data points ``p_i``::

    E(Delta) = sum_j [ (1 / max(1, W_j)) sum_{i in I_j} w_ij rho(||x_j - p_i||)
                       + (alpha / h_max) / |N_j| sum_{j' in N_j} ||Delta_j - Delta_j'||^2 ]

    w_ij = exp(-||x_j^k - p_i||^2 / (h_j / 4)^2),      W_j = sum_i w_ij

What is taken from the seed and what is derived here (its formula is garbled in places):

- The seed writes the energy with a leading minus sign and no ``min``; it is minimised (the
  first term "moves toward the point set surface"), so the sign is dropped.
- ``x^{k+1}`` in the distance and ``x^k`` in the weight: the weights are frozen at the outer
  iterate ``k`` and the distances are minimised over ``x^{k+1}``; the outer loop then recomputes
  the weights (iteratively reweighted, as in locally optimal projection). ``rho(d) = sqrt(d^2 +
  eps^2)`` smooths the norm at 0 (``eps`` far below the noise), so the energy is differentiable.
- ``h_j`` ("adaptive") is not defined on the slide. Here ``h_j = min(h_max, 4 d_j)`` with ``d_j``
  the distance from ``x_j^k`` to its ``n_data``-th nearest data point: near dense data a point
  is pulled to the nearest data only, and a point far from all data (``d_j > h_max / 4``) feels
  almost no pull (the weight at ``h_max / 2`` is ``e^-4``), so the model stays complete there.
- The sum over ``i`` runs over the ``n_data`` nearest data points of ``x_j^k`` (the weights of
  the others are below the ``n_data``-th's); the data term of each sample is divided by
  ``max(1, W_j)`` so that a sample with much data feels a weighted-median pull of one unit
  whatever the data's density, and one with little data a proportionally weaker one. Both are
  choices made here.
- ``N_j`` is the ``n_neighbours`` nearest samples of ``x_j^0`` (a fixed kNN graph, scipy's
  ``cKDTree``); the smoothness term is as on the slide, divided by ``h_max``: the slide adds a
  length (the data term) to a squared length, so ``alpha`` would carry a unit and change meaning
  with the object's size; with ``alpha / h_max`` it is dimensionless.

- **Which data** (``support``, added here): with the slide's ball support (``"ball"``) every
  sample within about ``h_max / 2`` of data is pulled along its normal toward it, including the
  samples that have no data of their own (the sides and caps a pair does not see): on a convex
  shape, whose hull is already close, they were pulled inward and the model got worse than its
  hull. The default ``"line"`` support gives each sample only the first dense cluster of data
  on its inward normal line (:func:`line_support`), with the slide's weights over that cluster;
  a sample whose line meets no data has no data term and keeps its place, held by the
  smoothness. ``h_max`` then only bounds the kernel; ``line_depth`` (default ``h_max``) is how
  deep a sample looks.

Each outer iteration minimises ``E`` over ``Delta`` with :func:`torchrecon.optim.minimize`
(L-BFGS by default); the loop stops when no sample moved by more than ``tol`` times ``h_max``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from torchrecon.config import Settings, setting
from torchrecon.errors import ShapeError, TorchreconError
from torchrecon.optim import Stage, minimize
from torchrecon.shape_check import check_shape


@dataclass
class ConsolidateSettings(Settings):
    """Settings of :func:`consolidate`."""

    alpha: float = setting(
        0.2, "weight of the smoothness of the displacement field (dimensionless)", min=0
    )
    h_max: float | None = setting(
        None,
        "largest support radius h_j (m): data farther than about h_max / 2 does not pull; "
        "default: 10 % of the samples' bounding-box diagonal",
        gt=0,
    )
    n_data: int = setting(16, "data points per sample in the data term", min=1)
    n_neighbours: int = setting(8, "samples in each smoothness neighbourhood N_j", min=1)
    outer_iters: int = setting(10, "outer iterations (weights recomputed each)", min=1)
    inner_iters: int = setting(20, "L-BFGS iterations per outer iteration", min=1)
    tol: float = setting(1e-3, "stop when no sample moved by more than tol * h_max", gt=0)
    eps: float | None = setting(None, "smoothing of the norm at 0 (m); default 1e-3 h_max", gt=0)
    support: str = setting(
        "line",
        "which data pulls a sample (along its normal): 'line', the first dense cluster of data "
        "on its inward normal line (a sample whose line meets none keeps its place, held by the "
        "smoothness); 'ball', every data point within about h_max / 2 (the slide's form)",
        choices=("line", "ball"),
    )
    line_radius: float | None = setting(
        None,
        "radius of the cylinder around each sample's normal line (m); default the larger "
        "of line_radius_min x the samples' median spacing and 1.5 x the data's median distance to its "
        "line_min_points-th nearest data point (at most line_radius_max spacings)",
        gt=0,
    )
    line_radius_min: float = setting(
        2.0,
        "the default line_radius is at least this many times the samples' median spacing: a "
        "wider cylinder averages more of noisy data's points per sample (each sample's pull "
        "is a weighted median of its cluster, n_data points at most, so raise n_data with it; "
        "docs/fullmodel.md)",
        gt=0,
        max=20,
    )
    line_radius_max: float = setting(
        8.0,
        "the default line_radius is at most this many times the samples' median spacing: from "
        "a few dozen scattered points the ball holding line_min_points of them would reach "
        "across a thin part and pull samples that have no data of their own",
        gt=0,
    )
    line_depth: float | None = setting(
        None, "how far inward along its normal a sample looks for data (m); default h_max", gt=0
    )
    line_min_points: int = setting(
        4, "data points within line_radius of one point of the line that make a cluster", min=1
    )
    line_cos: float = setting(
        0.0,
        "with data normals: a data point counts only where its normal's cosine with the "
        "sample's normal is above this (back-facing data does not pull)",
        min=-1,
        max=1,
    )
    line_recentre: int = setting(
        0,
        "times each sample's cluster is looked up again around the median depth of its "
        "points along the line (0: the first dense step's ball, which holds the data's "
        "outermost points; with noisy data that selects the noise's outer tail)",
        min=0,
        max=10,
    )


def displacement_field(
    x0: torch.Tensor, normals: torch.Tensor | None = None
) -> tuple[torch.Tensor, Callable[[], torch.Tensor]]:
    """The optimised displacement of samples ``x0 (J, 3)``: one length per sample along its
    unit normal (``normals (J, 3)``, normalised here), or a free 3D vector where ``normals`` is
    None. Returns ``(variable, displacement)``: the leaf tensor to optimise (zeros, ``(J,)`` or
    ``(J, 3)``) and a function giving the ``(J, 3)`` displacement from it."""
    if normals is None:
        var = torch.zeros_like(x0, requires_grad=True)
        return var, lambda: var
    n = normals.detach().to(x0)
    n = n / n.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    var = torch.zeros(x0.shape[0], dtype=x0.dtype, device=x0.device, requires_grad=True)
    return var, lambda: var[:, None] * n


def knn_graph(points: torch.Tensor, k: int) -> torch.Tensor:
    """The ``k`` nearest other points of every point, ``(N, 3) -> (N, k)`` int64 indices (on the
    points' device), by scipy's ``cKDTree`` on the CPU."""
    from scipy.spatial import cKDTree

    check_shape(points, "N 3", "points")
    n = points.shape[0]
    if n < k + 1:
        raise ShapeError(f"points: expected more than k = {k} points for a kNN graph, found {n}")
    p = points.detach().cpu().to(torch.float64).numpy()
    _, idx = cKDTree(p).query(p, k=k + 1)
    return torch.from_numpy(np.asarray(idx[:, 1:], dtype=np.int64)).to(points.device)


def nearest_data(x: torch.Tensor, data: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``(J, k)`` indices of the ``k`` nearest data points ``data (N, 3)`` of each sample
    ``x (J, 3)`` and ``(J, k)`` their distances (on ``x``'s dtype and device; scipy's
    ``cKDTree`` on the CPU; ``k`` at most ``N``)."""
    from scipy.spatial import cKDTree

    k = min(k, data.shape[0])
    tree = cKDTree(data.detach().cpu().to(torch.float64).numpy())
    d, idx = tree.query(x.detach().cpu().to(torch.float64).numpy(), k=k)
    d = np.asarray(d).reshape(len(x), k)
    idx = np.asarray(idx, dtype=np.int64).reshape(len(x), k)
    return torch.from_numpy(idx).to(x.device), torch.from_numpy(d).to(x)


def data_weights(
    x: torch.Tensor, data: torch.Tensor, n_data: int, h_max: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The frozen data term of one outer iteration at the samples ``x (J, 3)``.

    Returns:
        ``idx (J, n)`` the nearest data points, ``w (J, n)`` their weights
        ``exp(-d^2 / (h_j / 4)^2)``, and ``h (J,)`` the support radii ``min(h_max, 4 d_n)``.
    """
    idx, d = nearest_data(x, data, n_data)
    h = torch.clamp(4.0 * d[:, -1], max=h_max).clamp_min(1e-12 * h_max)
    w = torch.exp(-((d / (h[:, None] / 4.0)) ** 2))
    return idx, w, h


def data_spacing(data: torch.Tensor, m: int) -> float:
    """The median distance (m) from a data point ``(I, 3)`` to its ``m``-th nearest other data
    point: a ball this wide around a point of the data's surface holds about ``m`` points."""
    from scipy.spatial import cKDTree

    p = data.detach().cpu().to(torch.float64).numpy()
    m = min(int(m), len(p) - 1)
    if m < 1:
        return 0.0
    d, _ = cKDTree(p).query(p, k=m + 1)
    return float(np.median(np.asarray(d).reshape(len(p), m + 1)[:, m]))


@dataclass
class LineSupport:
    """Each sample's data, found along its inward normal line (:func:`line_support`).

    Attributes:
        idx: ``(J, k)`` int64 indices of the data points of each sample's cluster.
        mask: ``(J, k)`` bool, which of them count (inside the cylinder, facing the sample).
        has: ``(J,)`` bool, samples whose line meets a cluster (the others get no data term).
        depth: ``(J,)`` how far inward along the normal the cluster was found (m; NaN where
            none).
    """

    idx: torch.Tensor
    mask: torch.Tensor
    has: torch.Tensor
    depth: torch.Tensor


def line_support(
    x0: torch.Tensor,
    normals: torch.Tensor,
    data: torch.Tensor,
    radius: float,
    depth: float,
    min_points: int = 4,
    *,
    data_normals: torch.Tensor | None = None,
    cos_min: float = 0.0,
    k: int = 16,
    chunk_queries: int = 1 << 21,
    recentre: int = 0,
) -> LineSupport:
    """The first dense cluster of ``data (I, 3)`` along each sample's inward normal line.

    For samples ``x0 (J, 3)`` with outward unit ``normals (J, 3)``, the line ``x0_j - t n_j``
    is walked from ``t = -radius`` (data just outside the model) to ``t = depth`` in steps of
    ``radius / 2``; at each step the ``k`` nearest data points within ``radius`` of the line
    point are looked up (scipy ``cKDTree``, all samples and steps at once), and where
    ``data_normals (I, 3)`` are given only those whose normal has a cosine above ``cos_min`` with
    the sample's count. The first step with at least ``min_points`` of them is the sample's
    cluster: those points are its data. A sample whose line meets no cluster has none: no
    data pulls it, so where there is no evidence the model keeps its place (the ball support of
    the slide, by contrast, lets every sample within ``h_max / 2`` of data be pulled along its
    normal toward data that is beside it, not on its line). Memory is bounded by
    ``chunk_queries`` (line points x ``k`` looked up at once).

    ``recentre`` (default 0): the first dense step's ball is where the walk from outside first
    meets ``min_points`` points, so its ``k`` nearest points are the data's outermost ones; on
    a thin sheet of exact data that is the sheet, but with noise (points spread ``s`` about the
    surface) it is the spread's outer tail, about ``s`` outside. With ``recentre`` ``m`` the
    cluster is looked up again ``m`` times at the line point of the median depth ``t`` of its
    points (``t_i = (x0_j - p_i) . n_j``; a median, so a few far points do not move it), with
    the same radius, facing test and ``min_points`` (a sample whose new ball is not dense keeps
    the cluster it had): the ball then straddles the data's middle. Returns a
    :class:`LineSupport` (``depth`` the last centre's ``t``).
    """
    from scipy.spatial import cKDTree

    check_shape(x0, "J 3", "samples")
    check_shape(normals, "J 3", "normals", dims={"J": x0.shape[0]})
    check_shape(data, "I 3", "data")
    J = x0.shape[0]
    k = min(int(k), data.shape[0])
    n = normals.detach().to(x0)
    n = n / n.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    step = radius / 2
    ts = torch.arange(-radius, depth + 0.5 * step, step, dtype=x0.dtype, device=x0.device)
    T = ts.numel()
    tree = cKDTree(data.detach().cpu().to(torch.float64).numpy())
    dn = None
    if data_normals is not None:
        check_shape(data_normals, "I 3", "data_normals", dims={"I": data.shape[0]})
        dn = data_normals.detach().to(x0)
    out_idx = torch.zeros(J, k, dtype=torch.int64, device=x0.device)
    out_ok = torch.zeros(J, k, dtype=torch.bool, device=x0.device)
    has = torch.zeros(J, dtype=torch.bool, device=x0.device)
    t_out = torch.zeros(J, dtype=x0.dtype, device=x0.device)

    def ball(q: torch.Tensor, nq: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The ``k`` nearest data points within ``radius`` of each query point ``q (..., 3)``
        (indices ``(..., k)``) and which of them are real and face ``nq (..., 3)``."""
        shp = q.shape[:-1]
        dist, ii = tree.query(
            q.reshape(-1, 3).cpu().to(torch.float64).numpy(), k=k, distance_upper_bound=radius
        )
        dist = torch.from_numpy(np.asarray(dist).reshape(*shp, k)).to(x0.device)
        ii = torch.from_numpy(np.asarray(ii, dtype=np.int64).reshape(*shp, k)).to(x0.device)
        ok = torch.isfinite(dist)
        ii = torch.where(ok, ii, torch.zeros_like(ii))
        if dn is not None:
            ok = ok & ((dn[ii] * nq[..., None, :]).sum(-1) > cos_min)
        return ii, ok

    chunk = max(1, chunk_queries // (T * k))
    for j0 in range(0, J, chunk):  # chunks of samples: bounded memory
        sl = slice(j0, min(J, j0 + chunk))
        nj = n[sl]
        q = x0.detach()[sl, None, :] - ts[None, :, None] * nj[:, None, :]  # (c, T, 3)
        c = q.shape[0]
        ii, ok = ball(q, nj[:, None, :])  # (c, T, k)
        dense = ok.sum(-1) >= int(min_points)  # (c, T)
        f = torch.argmax(dense.to(torch.int8), dim=-1)  # the first dense step
        r = torch.arange(c, device=x0.device)
        has[sl] = dense.any(-1)
        c_idx, c_ok, c_t = ii[r, f], ok[r, f] & has[sl, None], ts[f]
        for _ in range(int(recentre)):  # the ball again around the cluster's median depth
            tp = ((x0.detach()[sl, None, :] - data[c_idx].to(x0)) * nj[:, None, :]).sum(-1)
            t_med = torch.where(c_ok, tp, torch.full_like(tp, float("nan"))).nanmedian(-1).values
            t_med = torch.where(has[sl], t_med, c_t)
            q2 = x0.detach()[sl] - t_med[:, None] * nj  # (c, 3)
            ii2, ok2 = ball(q2, nj)  # (c, k)
            take = has[sl] & (ok2.sum(-1) >= int(min_points))
            c_idx = torch.where(take[:, None], ii2, c_idx)
            c_ok = torch.where(take[:, None], ok2, c_ok)
            c_t = torch.where(take, t_med, c_t)
        out_idx[sl] = c_idx
        out_ok[sl] = c_ok
        t_out[sl] = c_t
    depth_j = torch.where(has, t_out, torch.full_like(t_out, float("nan")))
    return LineSupport(out_idx, out_ok, has, depth_j)


def line_weights(
    x: torch.Tensor, data: torch.Tensor, support: LineSupport, h_max: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The frozen data term of one outer iteration at the samples ``x (J, 3)`` for a
    :class:`LineSupport`: the slide's weights ``exp(-d^2 / (h_j / 4)^2)`` over each sample's
    cluster only, ``h_j = min(h_max, 4 d_max)`` with ``d_max`` its farthest cluster point;
    zero for the other points and for samples without a cluster. Returns ``(idx, w, h)`` as
    :func:`data_weights` does (``(J, k)``, ``(J, k)``, ``(J,)``)."""
    d = (x[:, None, :] - data[support.idx]).norm(dim=-1)
    m = support.mask
    dmax = torch.where(m, d, torch.zeros_like(d)).max(-1).values
    h = torch.clamp(4.0 * dmax, max=h_max).clamp_min(1e-12 * h_max)
    w = torch.exp(-((d / (h[:, None] / 4.0)) ** 2)) * m.to(d)
    return support.idx, w, h


def consolidation_energy(
    delta: torch.Tensor,
    x0: torch.Tensor,
    data: torch.Tensor,
    idx: torch.Tensor,
    w: torch.Tensor,
    neighbours: torch.Tensor,
    alpha: float,
    eps: float,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The consolidation energy (module doc) and its two terms.

    Args:
        delta: ``(J, 3)`` displacements (the optimised variable).
        x0: ``(J, 3)`` the samples' start positions.
        data: ``(I, 3)`` the data points.
        idx, w: ``(J, n)`` each sample's data points and their frozen weights
            (:func:`data_weights`).
        neighbours: ``(J, k)`` the smoothness graph (:func:`knn_graph`).
        alpha: the smoothness weight (per metre: :func:`consolidate` passes
            ``alpha / h_max``); eps: the norm's smoothing (metres).

    Returns:
        ``E`` (scalar) and ``{"E_data": ..., "E_smooth": ...}``.
    """
    x = x0 + delta
    diff = x[:, None, :] - data[idx]  # (J, n, 3)
    rho = torch.sqrt((diff * diff).sum(-1) + eps * eps)
    W = w.sum(-1).clamp_min(1.0)
    e_data = ((w * rho).sum(-1) / W).sum()
    dd = delta[:, None, :] - delta[neighbours]  # (J, k, 3)
    e_smooth = alpha * ((dd * dd).sum(-1).mean(-1)).sum()
    return e_data + e_smooth, {"E_data": e_data, "E_smooth": e_smooth}


@dataclass
class ConsolidationResult:
    """What :func:`consolidate` reached.

    Attributes:
        points: ``(J, 3)`` the consolidated samples (the inputs' dtype and device).
        history: one record per outer iteration: ``iteration``, ``E``, ``E_data``,
            ``E_smooth``, ``max_step`` (m), ``mean_h`` (m), ``inner_iters`` and, with an
            ``error_fn``, ``error`` (its value).
        converged: whether the step fell below ``tol * h_max`` before ``outer_iters``.
        supported: ``(J,)`` bool, the samples whose normal line met data (line support; None
            with the ball support).
    """

    points: torch.Tensor
    history: list[dict[str, Any]] = field(default_factory=list)
    converged: bool = False
    supported: torch.Tensor | None = None


def consolidate(
    samples: torch.Tensor,
    data: torch.Tensor,
    settings: ConsolidateSettings | None = None,
    *,
    normals: torch.Tensor | None = None,
    data_normals: torch.Tensor | None = None,
    error_fn: Callable[[torch.Tensor], float] | None = None,
) -> ConsolidationResult:
    """Move ``samples (J, 3)`` on the complete model toward the point-set surface of
    ``data (I, 3)`` (both metres, one dtype and device), keeping the displacement field smooth.

    With ``normals (J, 3)`` (unit, e.g. the hull mesh's vertex normals) each sample moves only
    along its normal, ``Delta_j = t_j n_j``: the data then cannot slide samples along the surface
    (the energy above has no term against that; a uniform tangential slide costs nothing), which
    keeps the samples spread where there is no data. Without, ``Delta_j`` is free in 3D.

    Which data pulls a sample is ``settings.support``: ``"line"`` (default, with ``normals``
    only) the first dense cluster on its inward normal line (:func:`line_support`; with
    ``data_normals (I, 3)``, outward unit normals of the data, only data facing the sample's
    way), found once from the start; a sample whose line meets no data gets no data term and is
    held by the smoothness. ``"ball"`` (and always without ``normals``) the ``n_data`` nearest
    data points, weighted by the slide's adaptive kernel (:func:`data_weights`).

    ``error_fn(points) -> float`` (e.g. the distance to a known ground truth) is called after each
    outer iteration and recorded. Returns a :class:`ConsolidationResult`.
    """
    s = settings or ConsolidateSettings()
    check_shape(samples, "J 3", "samples")
    check_shape(data, "I 3", "data")
    if (
        not samples.is_floating_point()
        or samples.dtype != data.dtype
        or samples.device != data.device
    ):
        raise ShapeError(
            f"samples, data: expected one floating dtype and device, found {samples.dtype} "
            f"{samples.device} and {data.dtype} {data.device}"
        )
    if data.shape[0] == 0:
        raise TorchreconError("data: expected points from the surface stage, found none")
    if not (bool(torch.isfinite(samples).all()) and bool(torch.isfinite(data).all())):
        raise ShapeError("samples, data: expected finite points, found NaN/Inf")
    x0 = samples.detach()
    diag = float((x0.max(0).values - x0.min(0).values).norm())
    h_max = float(s.h_max) if s.h_max is not None else 0.1 * diag
    eps = float(s.eps) if s.eps is not None else 1e-3 * h_max
    neighbours = knn_graph(x0, s.n_neighbours)
    if normals is not None:
        check_shape(normals, "J 3", "normals", dims={"J": x0.shape[0]})
    var, displacement = displacement_field(x0, normals)
    line = None
    if s.support == "line" and normals is not None:
        spacing = float((x0[:, None, :] - x0[neighbours[:, :1]]).norm(dim=-1).median())
        radius = (
            float(s.line_radius)
            if s.line_radius is not None
            else max(
                s.line_radius_min * spacing,
                min(1.5 * data_spacing(data, s.line_min_points), s.line_radius_max * spacing),
            )
        )
        depth = float(s.line_depth) if s.line_depth is not None else h_max
        line = line_support(
            x0, normals, data, radius, depth, s.line_min_points,
            data_normals=data_normals, cos_min=s.line_cos, k=max(s.n_data, s.line_min_points),
            recentre=s.line_recentre,
        )  # fmt: skip

    history: list[dict[str, Any]] = []
    converged = False
    for k in range(int(s.outer_iters)):
        with torch.no_grad():
            xk = x0 + displacement()
        if line is None:
            idx, w, h = data_weights(xk, data, s.n_data, h_max)
        else:
            idx, w, h = line_weights(xk, data, line, h_max)

        def energy(idx=idx, w=w):
            return consolidation_energy(
                displacement(), x0, data, idx, w, neighbours, s.alpha / h_max, eps
            )

        res = minimize(energy, [var], [Stage("lbfgs", int(s.inner_iters), history_size=10)])
        with torch.no_grad():
            step = float((x0 + displacement() - xk).norm(dim=-1).max())
            E, terms = energy()
        rec = {
            "iteration": k,
            "E": float(E),
            "E_data": float(terms["E_data"]),
            "E_smooth": float(terms["E_smooth"]),
            "max_step": step,
            "mean_h": float(h.mean()),
            "inner_iters": res.iterations,
        }
        if line is not None:
            rec["with_data"] = int(line.has.sum())
        if error_fn is not None:
            rec["error"] = float(error_fn((x0 + displacement()).detach()))
        history.append(rec)
        if not math.isfinite(rec["E"]):
            raise TorchreconError(
                f"consolidate: the energy became non-finite at outer iteration {k}"
            )
        if step <= s.tol * h_max:
            converged = True
            break
    with torch.no_grad():
        return ConsolidationResult(
            (x0 + displacement()).detach(),
            history,
            converged,
            None if line is None else line.has,
        )


__all__ = [
    "ConsolidateSettings",
    "ConsolidationResult",
    "LineSupport",
    "consolidate",
    "consolidation_energy",
    "data_weights",
    "displacement_field",
    "knn_graph",
    "nearest_data",
    "data_spacing",
    "line_support",
    "line_weights",
]
