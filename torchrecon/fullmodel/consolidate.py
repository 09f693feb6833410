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


def _nearest_data(x: torch.Tensor, data: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``(J, k)`` indices of the ``k`` nearest data points of each sample and their distances."""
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
    idx, d = _nearest_data(x, data, n_data)
    h = torch.clamp(4.0 * d[:, -1], max=h_max).clamp_min(1e-12 * h_max)
    w = torch.exp(-((d / (h[:, None] / 4.0)) ** 2))
    return idx, w, h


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
    """

    points: torch.Tensor
    history: list[dict[str, Any]] = field(default_factory=list)
    converged: bool = False


def consolidate(
    samples: torch.Tensor,
    data: torch.Tensor,
    settings: ConsolidateSettings | None = None,
    *,
    normals: torch.Tensor | None = None,
    error_fn: Callable[[torch.Tensor], float] | None = None,
) -> ConsolidationResult:
    """Move ``samples (J, 3)`` on the complete model toward the point-set surface of
    ``data (I, 3)`` (both metres, one dtype and device), keeping the displacement field smooth.

    With ``normals (J, 3)`` (unit, e.g. the hull mesh's vertex normals) each sample moves only
    along its normal, ``Delta_j = t_j n_j``: the data then cannot slide samples along the surface
    (the energy above has no term against that; a uniform tangential slide costs nothing), which
    keeps the samples spread where there is no data. Without, ``Delta_j`` is free in 3D.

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

    history: list[dict[str, Any]] = []
    converged = False
    for k in range(int(s.outer_iters)):
        with torch.no_grad():
            xk = x0 + displacement()
        idx, w, h = data_weights(xk, data, s.n_data, h_max)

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
        return ConsolidationResult((x0 + displacement()).detach(), history, converged)


__all__ = [
    "ConsolidateSettings",
    "ConsolidationResult",
    "consolidate",
    "consolidation_energy",
    "data_weights",
    "displacement_field",
    "knn_graph",
]
