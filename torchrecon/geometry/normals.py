"""PCA normals on organised point grids and on unorganised point sets, batched and differentiable.

The normal of a neighbourhood is the eigenvector of the smallest eigenvalue of the covariance of
its points. ``torch.linalg.eigh`` gives it, but its backward pass divides by the differences of
*all* eigenvalue pairs, so the gradient is NaN whenever the two larger eigenvalues coincide --
which is exactly what a regular grid on a plane seen head-on produces. :func:`smallest_eigenvector`
therefore uses its own backward, which needs only the gap between the smallest eigenvalue and the
other two: it is finite wherever the normal itself is well defined.

Orientation (docs/conventions.md):

- with a ``viewpoint``, normals face it: ``dot(n, viewpoint - p) >= 0``;
- :func:`pca_normals_grid` without a viewpoint: normals face ``-z`` (``n_z <= 0``), i.e. toward a
  camera at the origin looking down ``+z`` -- the right choice for camera-frame grids;
- :func:`pca_normals_points` without a viewpoint: normals point away from the centroid of the
  cloud, ``dot(n, p - centroid) >= 0`` (right for closed, roughly star-shaped objects).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
import torch.nn.functional as F

from torchrecon.errors import ShapeError
from torchrecon.shape_check import check_shape

if TYPE_CHECKING:
    from torchrecon.geometry.cameras import PinholeCamera

# ---------------------------------------------------------------------------------------------
# smallest eigenvector with a gradient that survives repeated larger eigenvalues


class _SmallestEigenvector(torch.autograd.Function):
    @staticmethod
    def forward(ctx, C: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        evals, evecs = torch.linalg.eigh(C)
        ctx.save_for_backward(evals, evecs)
        return evecs[..., :, 0].contiguous(), evals

    @staticmethod
    def backward(ctx, g_v: torch.Tensor, g_l: torch.Tensor) -> torch.Tensor:
        evals, evecs = ctx.saved_tensors
        v0 = evecs[..., :, 0]
        # d v0 = sum_{i>0} v_i v_i^T dC v0 / (l0 - l_i);  d l_i = v_i^T dC v_i
        diff = evals[..., :1] - evals[..., 1:]  # (*, 2), <= 0
        scale = torch.finfo(evals.dtype).eps * evals.abs().amax(-1, keepdim=True).clamp_min(
            torch.finfo(evals.dtype).tiny
        )
        inv = torch.where(diff.abs() > scale, 1.0 / torch.where(diff == 0, -1.0, diff), 0.0)
        vi = evecs[..., :, 1:]  # (*, 3, 2)
        coef = (vi * g_v.unsqueeze(-1)).sum(-2) * inv  # (*, 2)
        w = (vi * coef.unsqueeze(-2)).sum(-1)  # (*, 3) = M g
        grad = w.unsqueeze(-1) * v0.unsqueeze(-2)
        grad = grad + (evecs * g_l.unsqueeze(-2)) @ evecs.transpose(-1, -2)
        return 0.5 * (grad + grad.transpose(-1, -2))


def smallest_eigenvector(C: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Unit eigenvector of the smallest eigenvalue of symmetric matrices ``C (*, 3, 3)``.

    Returns:
        ``v (*, 3)`` (sign arbitrary) and all eigenvalues ``(*, 3)`` in ascending order.
        Differentiable; the gradient of ``v`` is finite as long as the smallest eigenvalue is
        separated from the others (it is set to 0 where they coincide, where ``v`` is undefined).
    """
    check_shape(C, "* 3 3", "C")
    return _SmallestEigenvector.apply(C)


# ---------------------------------------------------------------------------------------------
# helpers


def _orient(n: torch.Tensor, towards: torch.Tensor) -> torch.Tensor:
    """Flip ``n`` so that ``dot(n, towards) >= 0``."""
    return torch.where((n * towards).sum(-1, keepdim=True) < 0, -n, n)


def _cov_normal(
    cov: torch.Tensor, ok: torch.Tensor, degenerate_ratio: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Normals ``(*, 3)`` from covariances ``(*, 3, 3)``; ``ok (*)`` marks usable ones.

    The covariances are scaled by their trace first (same eigenvectors, better conditioned in
    float32). Neighbourhoods whose middle eigenvalue is below ``degenerate_ratio`` of the trace
    (collinear points) or whose smallest and middle eigenvalues coincide are flagged invalid.
    """
    tr = cov.diagonal(dim1=-2, dim2=-1).sum(-1)
    ok = ok & (tr > 0)
    tr_safe = torch.where(ok, tr, torch.ones_like(tr))
    cov_n = cov / tr_safe[..., None, None]
    # Invalid entries get a harmless well-separated matrix so that eigh never sees garbage.
    fallback = torch.diag(torch.tensor([0.0, 1.0, 2.0], dtype=cov.dtype, device=cov.device))
    cov_n = torch.where(ok[..., None, None], cov_n, fallback)
    v, evals = smallest_eigenvector(cov_n)
    ok = (
        ok
        & (evals[..., 1] > degenerate_ratio)
        & (evals[..., 1] - evals[..., 0] > 1e-3 * evals[..., 1])
    )
    return v, ok


# ---------------------------------------------------------------------------------------------
# organised grids


def _grid_block(
    p_pad: torch.Tensor,
    w_pad: torch.Tensor,
    valid: torch.Tensor,
    window: int,
    min_valid: int,
    degenerate_ratio: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Normals of a block of rows: ``p_pad (B, h + 2r, W + 2r, 3)``, ``w_pad`` its weights."""
    B, h, W = valid.shape
    offsets = [(dy, dx) for dy in range(window) for dx in range(window)]

    def sl(x: torch.Tensor, dy: int, dx: int) -> torch.Tensor:
        return x[:, dy : dy + h, dx : dx + W]

    count = torch.zeros(B, h, W, dtype=p_pad.dtype, device=p_pad.device)
    s1 = torch.zeros(B, h, W, 3, dtype=p_pad.dtype, device=p_pad.device)
    for dy, dx in offsets:  # loop over the window offsets, each a whole-block tensor op
        wi = sl(w_pad, dy, dx)
        count = count + wi
        s1 = s1 + sl(p_pad, dy, dx) * wi.unsqueeze(-1)
    mean = s1 / count.clamp_min(1.0).unsqueeze(-1)
    cov = torch.zeros(B, h, W, 3, 3, dtype=p_pad.dtype, device=p_pad.device)
    for dy, dx in offsets:
        wi = sl(w_pad, dy, dx)
        q = (sl(p_pad, dy, dx) - mean) * wi.unsqueeze(-1)
        cov = cov + q.unsqueeze(-1) * q.unsqueeze(-2)
    cov = cov / count.clamp_min(1.0)[..., None, None]
    ok = valid & (count >= min_valid)
    return _cov_normal(cov, ok, degenerate_ratio)


def pca_normals_grid(
    points: torch.Tensor,
    valid: torch.Tensor | None = None,
    window: int = 3,
    viewpoint: torch.Tensor | None = None,
    min_valid: int = 3,
    degenerate_ratio: float = 1e-6,
    chunk_rows: int | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """PCA normals of an organised point grid (a depth map turned into points).

    For every pixel, the covariance of the valid points in the ``window x window`` neighbourhood
    (the pixel itself included) is formed in two passes (mean, then centred second moments, so
    float32 stays accurate far from the origin); its smallest eigenvector is the normal. The
    window is visited by ``window**2`` shifted slices (no loop over pixels), on blocks of
    ``chunk_rows`` rows at a time, so the working memory is bounded (about 2**20 pixels per block
    by default) whatever the image size.

    Args:
        points: ``(B, H, W, 3)`` points (any frame; invalid entries may hold NaN/Inf).
        valid: ``(B, H, W)`` bool mask; ``None`` means all finite points are valid.
        window: odd window size >= 3.
        viewpoint: ``(B, 3)`` or ``(3,)`` point the normals should face (e.g. the camera
            centre in the frame of ``points``); ``None``: normals face ``-z`` (``n_z <= 0``).
        min_valid: fewest valid points in the window (centre included) for a normal (>= 3).
        degenerate_ratio: a window whose middle covariance eigenvalue is below this fraction
            of the trace (collinear points) is flagged invalid.
        chunk_rows: rows per block (default: about ``2**20 / (B W)``); the result does not
            depend on it.

    Returns:
        ``normals (B, H, W, 3)`` unit normals (exactly 0 where invalid, never NaN) and
        ``valid_out (B, H, W)`` bool: the centre is valid, the window holds at least
        ``min_valid`` valid points and they are not degenerate. Differentiable in ``points``
        with finite gradients everywhere.
    """
    dims = check_shape(points, "B H W 3", "points")
    B, H, W = dims["B"], dims["H"], dims["W"]
    if valid is None:
        valid = torch.isfinite(points).all(-1)
    check_shape(valid, "B H W", "valid", dims=dict(dims))
    if valid.dtype != torch.bool:
        raise ShapeError(f"valid: expected a bool tensor, found {valid.dtype}")
    if window < 3 or window % 2 == 0:
        raise ShapeError(f"window: expected an odd size >= 3, found {window}")
    if min_valid < 3:
        raise ShapeError(f"min_valid: expected >= 3 (a plane needs 3 points), found {min_valid}")
    if viewpoint is not None:
        check_shape(viewpoint, "* 3", "viewpoint")
        if viewpoint.dim() > 2 or (viewpoint.dim() == 2 and viewpoint.shape[0] not in (1, B)):
            raise ShapeError(
                f"viewpoint: expected shape (B, 3) or (3,) with B={B}, found {tuple(viewpoint.shape)}"
            )
        vp = viewpoint.reshape(-1, 1, 1, 3)
    if chunk_rows is None:
        chunk_rows = max(1, (1 << 20) // max(1, B * W))
    if chunk_rows < 1:
        raise ShapeError(f"chunk_rows: expected a positive number of rows, found {chunk_rows}")
    r = window // 2
    finite = torch.isfinite(points).all(-1)
    valid = valid & finite
    p = torch.where(valid.unsqueeze(-1), points, torch.zeros_like(points))
    w = valid.to(points.dtype)
    # pad H and W by r (zeros -> weight 0)
    p_pad = F.pad(p, (0, 0, r, r, r, r))
    w_pad = F.pad(w, (r, r, r, r))
    ns, oks = [], []
    for s0 in range(0, H, chunk_rows):  # blocks of rows (plus a halo of r) bound the memory
        h = min(chunk_rows, H - s0)
        n_b, ok_b = _grid_block(
            p_pad[:, s0 : s0 + h + 2 * r],
            w_pad[:, s0 : s0 + h + 2 * r],
            valid[:, s0 : s0 + h],
            window,
            min_valid,
            degenerate_ratio,
        )
        ns.append(n_b)
        oks.append(ok_b)
    n = torch.cat(ns, dim=1)
    ok = torch.cat(oks, dim=1)
    if viewpoint is None:
        towards = torch.zeros_like(n)
        towards[..., 2] = -1.0
    else:
        towards = vp.to(p) - p
    n = _orient(n, towards)
    n = torch.where(ok.unsqueeze(-1), n, torch.zeros_like(n))
    return n, ok


# ---------------------------------------------------------------------------------------------
# unorganised point sets


def knn_indices(
    queries: torch.Tensor,
    points: torch.Tensor,
    k: int,
    chunk: int | None = None,
    method: str = "auto",
) -> torch.Tensor:
    """Indices ``(B, M, k)`` of the ``k`` nearest ``points (B, N, 3)`` to each ``queries (B, M, 3)``.

    ``method="brute"``: ``torch.cdist`` + ``topk``, chunked over the queries so that at most about
    ``2**24`` distances are held at once (or ``chunk`` queries per step); runs on any device.
    ``method="kdtree"``: ``scipy.spatial.cKDTree`` on the CPU (O(N log N), much faster for big
    clouds). ``"auto"`` picks the KD-tree for CPU tensors with more than 4096 points, else brute
    force. Rows are sorted by distance; a query that is itself in ``points`` finds itself first.
    Not differentiable (indices).
    """
    dims = check_shape(points, "B N 3", "points")
    check_shape(queries, "B M 3", "queries", dims={"B": dims["B"]})
    B, N = dims["B"], dims["N"]
    M = queries.shape[1]
    if not 1 <= k <= N:
        raise ShapeError(f"k: expected 1 <= k <= N={N} (the number of points), found {k}")
    if method not in ("auto", "brute", "kdtree"):
        raise ShapeError(f"method: expected 'auto', 'brute' or 'kdtree', found {method!r}")
    if method == "auto":
        method = "kdtree" if (points.device.type == "cpu" and N > 4096) else "brute"
    if method == "kdtree":
        from scipy.spatial import cKDTree

        out = []
        for b in range(B):  # loop over clouds, not points
            tree = cKDTree(points[b].detach().to("cpu", torch.float64).numpy())
            _, ii = tree.query(
                queries[b].detach().to("cpu", torch.float64).numpy(), k=k, workers=-1
            )
            out.append(torch.as_tensor(ii, dtype=torch.long).reshape(M, k))
        return torch.stack(out).to(points.device)
    if chunk is None:
        chunk = max(1, (1 << 24) // max(1, B * N))
    if chunk < 1:
        raise ShapeError(f"chunk: expected a positive number of queries per step, found {chunk}")
    out = []
    with torch.no_grad():
        for s in range(0, M, chunk):
            d = torch.cdist(queries[:, s : s + chunk], points)
            out.append(d.topk(k, dim=-1, largest=False, sorted=True).indices)
    if not out:
        return torch.zeros(B, 0, k, dtype=torch.long, device=points.device)
    return torch.cat(out, dim=1)


def pca_normals_points(
    points: torch.Tensor,
    k: int = 16,
    viewpoint: torch.Tensor | None = None,
    chunk: int | None = None,
    degenerate_ratio: float = 1e-6,
    return_valid: bool = False,
    method: str = "auto",
    propagate: bool = False,
) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
    """PCA normals of point sets from their ``k`` nearest neighbours (the point itself included).

    Orientation: each normal faces ``viewpoint`` (or points away from the centroid). That rule is
    wrong on non-convex shapes (the inside of a torus ring faces the centroid); with
    ``propagate=True`` the orientation is instead made consistent along the minimum spanning tree
    of the kNN graph weighted by ``1 - |n_i . n_j|`` (Hoppe et al. 1992), seeded in each connected
    part at the point where the rule is right on any surface (farthest from the centroid, or
    nearest to the viewpoint).

    Args:
        points: ``(B, N, 3)`` finite points.
        k: neighbourhood size, ``3 <= k <= N``.
        viewpoint: ``(B, 3)`` or ``(3,)``: normals face it; ``None``: normals point away from the
            centroid of each cloud.
        chunk: queries per neighbour-search step (default: about ``2**24 / (B N)``), which bounds
            memory for large ``N``.
        degenerate_ratio: neighbourhoods with a middle covariance eigenvalue below this fraction
            of the trace (collinear) get a zero normal.
        return_valid: also return the ``(B, N)`` bool validity mask.
        method: neighbour search, see :func:`knn_indices`.
        propagate: make the orientation consistent over the surface (see above; CPU graph step).

    Returns:
        ``normals (B, N, 3)`` (0 where degenerate, never NaN), and ``valid (B, N)`` if asked.
        Differentiable in ``points`` (the neighbour indices are treated as constants).
    """
    dims = check_shape(points, "B N 3", "points")
    B, N = dims["B"], dims["N"]
    if k < 3:
        raise ShapeError(f"k: expected at least 3 neighbours (a plane needs 3 points), found {k}")
    if k > N:
        raise ShapeError(f"k: expected k <= N={N} (the number of points), found {k}")
    centroid = points.mean(dim=1, keepdim=True)
    centred = points - centroid
    idx = knn_indices(centred.detach(), centred.detach(), k, chunk, method)  # (B, N, k)
    covs = []
    step = max(1, (1 << 22) // max(1, B * k))  # neighbourhoods per block: bounded memory
    for s0 in range(0, N, step):
        ib = idx[:, s0 : s0 + step]
        m = ib.shape[1]
        nb = torch.gather(centred, 1, ib.reshape(B, m * k, 1).expand(-1, -1, 3)).reshape(B, m, k, 3)
        q = nb - nb.mean(dim=2, keepdim=True)
        covs.append(q.transpose(-1, -2) @ q / k)
    cov = torch.cat(covs, dim=1)
    ok = torch.ones(B, N, dtype=torch.bool, device=points.device)
    n, ok = _cov_normal(cov, ok, degenerate_ratio)
    if viewpoint is None:
        towards = centred
    else:
        check_shape(viewpoint, "* 3", "viewpoint")
        if viewpoint.dim() > 2 or (viewpoint.dim() == 2 and viewpoint.shape[0] not in (1, B)):
            raise ShapeError(
                f"viewpoint: expected shape (B, 3) or (3,) with B={B}, found {tuple(viewpoint.shape)}"
            )
        vp = viewpoint.reshape(-1, 1, 3)
        towards = vp.to(points) - points
    if propagate:
        # seeds: the point farthest from the centroid, or nearest to the viewpoint, whose normal
        # the rule orients correctly on any surface
        dist = towards.detach().norm(dim=-1)
        score = dist if viewpoint is None else -dist
        flip = _propagated_flips(n.detach(), towards.detach(), score, idx, ok)
        n = torch.where(flip.unsqueeze(-1), -n, n)
    else:
        n = _orient(n, towards)
    n = torch.where(ok.unsqueeze(-1), n, torch.zeros_like(n))
    return (n, ok) if return_valid else n


def _propagated_flips(
    n: torch.Tensor, towards: torch.Tensor, score: torch.Tensor, idx: torch.Tensor, ok: torch.Tensor
) -> torch.Tensor:
    """Which normals ``(B, N)`` to flip for an orientation consistent along the kNN MST.

    The tree (scipy) is rooted at a virtual node linked to one seed per connected part; each
    node's flip is the parity of the sign changes on its path to the root, computed for all nodes
    at once by pointer jumping (``log2 N`` vectorised steps, no loop over points).
    """
    import numpy as np
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import (
        breadth_first_order,
        connected_components,
        minimum_spanning_tree,
    )

    B, N, k = idx.shape
    out = []
    for b in range(B):  # loop over clouds
        nb = n[b].to("cpu", torch.float64)
        ii = torch.arange(N).repeat_interleave(k)
        jj = idx[b].reshape(-1).cpu()
        keep = ii != jj
        ii, jj = ii[keep], jj[keep]
        align = (nb[ii] * nb[jj]).sum(-1).abs()
        wgt = (1.0 - align).clamp_min(0.0) + 1e-9
        g = coo_matrix((wgt.numpy(), (ii.numpy(), jj.numpy())), shape=(N, N)).tocsr()
        g = g.maximum(g.T)
        mst = minimum_spanning_tree(g)
        mst = mst.maximum(mst.T).tocoo()
        n_comp, labels = connected_components(mst, directed=False)
        tw = towards[b].to("cpu", torch.float64)
        conf = (nb * tw).sum(-1)
        sc = score[b].to("cpu", torch.float64)
        sc = torch.where(ok[b].cpu(), sc, torch.full_like(sc, -float("inf")))
        lab = torch.as_tensor(labels, dtype=torch.long)
        best = torch.full((n_comp,), -float("inf"), dtype=torch.float64).scatter_reduce(
            0, lab, sc, reduce="amax"
        )
        is_best = sc == best[lab]
        # one seed per part: the first best-scored node
        seed_of = torch.full((n_comp,), N, dtype=torch.long).scatter_reduce(
            0, lab[is_best], torch.arange(N)[is_best], reduce="amin"
        )
        root = N  # virtual node
        rows = np.concatenate([mst.row, np.full(n_comp, root), seed_of.numpy()])
        cols = np.concatenate([mst.col, seed_of.numpy(), np.full(n_comp, root)])
        vals = np.concatenate([mst.data, np.ones(2 * n_comp)])
        tree = coo_matrix((vals, (rows, cols)), shape=(N + 1, N + 1)).tocsr()
        _, pred = breadth_first_order(tree, root, directed=False, return_predecessors=True)
        pred = torch.as_tensor(pred, dtype=torch.long)
        pred[root] = root
        pred = torch.where(pred < 0, torch.full_like(pred, root), pred)  # unreachable: none
        n_ext = torch.cat([nb, torch.zeros(1, 3, dtype=nb.dtype)])
        parity = (n_ext * n_ext[pred]).sum(-1) < 0
        is_seed = pred == root
        is_seed[root] = False
        conf_ext = torch.cat([conf, torch.zeros(1, dtype=conf.dtype)])
        parity = torch.where(is_seed, conf_ext < 0, parity)
        parity[root] = False
        anc = pred.clone()
        for _ in range(int(np.ceil(np.log2(N + 2))) + 1):  # pointer jumping
            parity = parity ^ parity[anc]
            anc = anc[anc]
        out.append(parity[:N])
    return torch.stack(out).to(n.device)


# ---------------------------------------------------------------------------------------------
# depth maps


def depth_to_points(
    depth: torch.Tensor, camera: PinholeCamera, frame: str = "world"
) -> torch.Tensor:
    """Points ``(B, H, W, 3)`` from depth maps ``(B, H, W)`` (camera z, metres) at pixel centres.

    Args:
        depth: ``(B, H, W)`` with ``H, W`` equal to the camera's image size; ``B`` equals the
            number of cameras or either is 1.
        camera: a :class:`~torchrecon.geometry.cameras.PinholeCamera`.
        frame: ``"world"`` (uses ``camera.unproject``) or ``"camera"`` (camera-frame points).
    """
    dims = check_shape(depth, "B H W", "depth")
    B, H, W = dims["B"], dims["H"], dims["W"]
    if (H, W) != (camera.height, camera.width):
        raise ShapeError(
            f"depth: expected the camera's image size H={camera.height} W={camera.width}, found H={H} W={W}"
        )
    Bc = camera.batch_size
    if B not in (1, Bc) and Bc != 1:
        raise ShapeError(f"depth: expected batch size 1 or {Bc} (the cameras), found {B}")
    if frame not in ("world", "camera"):
        raise ShapeError(f"frame: expected 'world' or 'camera', found {frame!r}")
    Bo = max(B, Bc)
    cam = camera.to(device=depth.device, dtype=depth.dtype)
    uv = cam.pixel_grid().reshape(1, H * W, 2).expand(Bo, -1, -1)
    d = depth.reshape(B, H * W).expand(Bo, -1)
    if Bc == 1 and Bo > 1:
        cam = type(cam)(cam.K.expand(Bo, 3, 3), cam.T_world_cam.expand(Bo, 4, 4), W, H)
    if frame == "camera":
        p = cam.pixels_to_camera_directions(uv) * d.unsqueeze(-1)
    else:
        p = cam.unproject(uv, d)
    return p.reshape(Bo, H, W, 3)


__all__ = [
    "smallest_eigenvector",
    "pca_normals_grid",
    "pca_normals_points",
    "knn_indices",
    "depth_to_points",
]
