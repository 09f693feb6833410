"""PCA normals on organised point grids and on unorganised point sets, batched and differentiable.

The normal of a neighbourhood is the eigenvector of the smallest eigenvalue of the covariance of
its points. :func:`smallest_eigenvector` computes it in closed form (trigonometric eigenvalues,
the eigenvector as a cross product of two rows of ``C - l_min I``, two Rayleigh-quotient
refinements): a few dozen element-wise tensor ops, no LAPACK call, on any device, as accurate as
``torch.linalg.eigh`` in float32 wherever the normal is defined to better than 1e-3 of the
spectrum (tested). ``eigh``'s backward divides by the differences of *all* eigenvalue pairs, so
its gradient is NaN whenever the two larger eigenvalues coincide -- which is exactly what a
regular grid on a plane seen head-on produces; the backward here needs only the gap between the
smallest eigenvalue and the other two (the pseudo-inverse of ``C - l_min I`` by
Cayley-Hamilton): it is finite wherever the normal itself is well defined. The grid covariances
are gathered by ``F.unfold`` (one autograd node and one ``fold`` backward for all window
offsets).

Orientation (docs/conventions.md):

- with a ``viewpoint``, normals face it: ``dot(n, viewpoint - p) >= 0``;
- :func:`pca_normals_grid` without a viewpoint: normals face ``-z`` (``n_z <= 0``), i.e. toward a
  camera at the origin looking down ``+z`` -- the right choice for camera-frame grids;
- :func:`pca_normals_points` without a viewpoint: normals point away from the centroid of the
  cloud, ``dot(n, p - centroid) >= 0`` (right for closed, roughly star-shaped objects).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import torch
import torch.nn.functional as F

from torchrecon.errors import ShapeError
from torchrecon.shape_check import check_shape

if TYPE_CHECKING:
    from torchrecon.geometry.cameras import PinholeCamera

# ---------------------------------------------------------------------------------------------
# smallest eigenvector of 3 x 3 symmetric matrices: closed form, with a gradient that survives
# repeated larger eigenvalues


_I6 = (0, 1, 2, 0, 0, 1)
_J6 = (0, 1, 2, 1, 2, 2)


def _full_sym(c6: torch.Tensor) -> torch.Tensor:
    """``(*, 3, 3)`` symmetric matrices from their entries ``(*, 6)`` in the order of ``_I6, _J6``."""
    a00, a11, a22, a01, a02, a12 = c6.unbind(-1)
    return torch.stack(
        [torch.stack([a00, a01, a02], -1), torch.stack([a01, a11, a12], -1),
         torch.stack([a02, a12, a22], -1)], -2,
    )  # fmt: skip


_REFINE_STEPS = 2


def _matvec(A: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """``A (*, 3, 3) @ x (*, 3)`` element-wise (batched 3 x 3 ``matmul`` is slow on CPU)."""
    return (A * x.unsqueeze(-2)).sum(-1)


def _matmul(A: torch.Tensor, B: torch.Tensor) -> torch.Tensor:
    """``A @ B`` for ``(*, 3, 3)`` stacks, element-wise."""
    return (A.unsqueeze(-1) * B.unsqueeze(-3)).sum(-2)


def _sym_eigvals(c: tuple[torch.Tensor, ...]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Eigenvalues ``l_min <= l_mid <= l_max`` (each ``(*)``) of the symmetric matrices given by
    their six entries ``c = (a00, a11, a22, a01, a02, a12)``, closed form (Smith 1961).

    ``q = tr/3``, ``p^2 = |C - qI|_F^2 / 6``, ``r = det((C - qI)/p)/2 = cos(3 phi)``; the
    eigenvalues are ``q + 2p cos(phi + 2 pi k / 3)``. ``l_min`` is insensitive to the rounding
    of ``r`` where the two larger ones coincide (a plane seen head-on), but only accurate to
    about ``sqrt(eps)`` where it nearly coincides with ``l_mid`` (``r -> 1``).
    """
    a00, a11, a22, a01, a02, a12 = c
    q = (a00 + a11 + a22) / 3.0
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    off = a01 * a01 + a02 * a02 + a12 * a12
    p = torch.sqrt((b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * off) / 6.0)
    p_safe = torch.where(p > torch.finfo(p.dtype).tiny, p, torch.ones_like(p))
    det = (
        b00 * (b11 * b22 - a12 * a12)
        - a01 * (a01 * b22 - a12 * a02)
        + a02 * (a01 * a12 - b11 * a02)
    )
    r = (0.5 * det / (p_safe * p_safe * p_safe)).clamp(-1.0, 1.0)
    phi = torch.acos(r) / 3.0
    l_max = q + 2.0 * p * torch.cos(phi)
    l_min = q + 2.0 * p * torch.cos(phi + 2.0 * math.pi / 3.0)
    return l_min, 3.0 * q - l_max - l_min, l_max


def _pick(best: torch.Tensor, cands: list[tuple[torch.Tensor, ...]]) -> tuple[torch.Tensor, ...]:
    """Component-wise ``cands[best]`` (``best (*)`` long), by ``torch.where``."""
    out = cands[0]
    for k in range(1, len(cands)):
        sel = best == k
        out = tuple(torch.where(sel, x, y) for x, y in zip(cands[k], out, strict=True))
    return out


def _null_vector(
    c: tuple[torch.Tensor, ...], lam: torch.Tensor, fallback: bool = True
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Unit vector (three ``(*)`` components) spanning the null space of ``C - lam I`` (rank 2):
    the largest cross product of two of its rows (an adjugate column). Where the rank is below 2
    (the vector is not unique) a unit vector orthogonal to the largest row, or ``e_z`` where
    ``C - lam I = 0``; never NaN."""
    a00, a11, a22, a01, a02, a12 = c
    b00, b11, b22 = a00 - lam, a11 - lam, a22 - lam
    x01 = (a01 * a12 - a02 * b11, a02 * a01 - b00 * a12, b00 * b11 - a01 * a01)
    x02 = (a01 * b22 - a02 * a12, a02 * a02 - b00 * b22, b00 * a12 - a01 * a02)
    x12 = (b11 * b22 - a12 * a12, a12 * a02 - a01 * b22, a01 * a12 - b11 * a02)
    n2 = torch.stack([sum(x * x for x in v) for v in (x01, x02, x12)], -1)
    nv, best = n2.max(-1)
    v = _pick(best, [x01, x02, x12])
    if not fallback:  # (a refinement step: the final step handles rank < 2)
        n = torch.sqrt(nv)
        n = torch.where(n > 0, n, torch.ones_like(n))
        return v[0] / n, v[1] / n, v[2] / n
    # rank < 2: the largest row crossed with the coordinate axis it is least aligned with
    rows = [(b00, a01, a02), (a01, b11, a12), (a02, a12, b22)]
    rn = torch.stack([sum(x * x for x in r) for r in rows], -1)
    big_n, big = rn.max(-1)
    r0, r1, r2 = _pick(big, rows)
    ax = torch.stack([r0.abs(), r1.abs(), r2.abs()], -1).argmin(-1)
    z = torch.zeros_like(r0)
    alt = _pick(ax, [(z, r2, -r1), (-r2, z, r0), (r1, -r0, z)])
    eps = torch.finfo(lam.dtype).eps
    use_v = nv > (eps * big_n) ** 2
    use_alt = big_n > torch.finfo(lam.dtype).tiny
    ez = (z, z, torch.ones_like(z))
    out = tuple(
        torch.where(use_v, x, torch.where(use_alt, y, e))
        for x, y, e in zip(v, alt, ez, strict=True)
    )
    n = torch.sqrt(out[0] * out[0] + out[1] * out[1] + out[2] * out[2])
    n = torch.where(n > 0, n, torch.ones_like(n))
    return out[0] / n, out[1] / n, out[2] / n


def _quad(c: tuple[torch.Tensor, ...], v: tuple[torch.Tensor, ...]) -> torch.Tensor:
    """``v^T C v`` from the six entries of ``C`` and the three components of ``v``."""
    a00, a11, a22, a01, a02, a12 = c
    x, y, z = v
    return a00 * x * x + a11 * y * y + a22 * z * z + 2.0 * (a01 * x * y + a02 * x * z + a12 * y * z)


class _SmallestEigenvector6(torch.autograd.Function):
    """The smallest eigenpair of symmetric 3 x 3 matrices given by their six entries
    ``c6 (*, 6)`` (``a00, a11, a22, a01, a02, a12``)."""

    @staticmethod
    def forward(ctx, c6: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        c = tuple(x.contiguous() for x in c6.unbind(-1))
        lam, l_mid, l_max = _sym_eigvals(c)
        # the trigonometric l_min is accurate to ~sqrt(eps) where it nearly coincides with l_mid;
        # Rayleigh-quotient steps (v from C - l I, l from v) restore the accuracy
        for k in range(_REFINE_STEPS + 1):
            vc = _null_vector(c, lam, fallback=k == _REFINE_STEPS)
            lam = _quad(c, vc)
        v = torch.stack(vc, -1)
        evals = torch.stack([torch.minimum(lam, l_mid), l_mid, l_max], -1)
        ctx.save_for_backward(c6, evals, v)
        ctx.set_materialize_grads(False)
        return v, evals

    @staticmethod
    def backward(ctx, g_v: torch.Tensor | None, g_l: torch.Tensor | None) -> torch.Tensor:
        c6, evals, v0 = ctx.saved_tensors
        l0, l1, l2 = evals[..., 0], evals[..., 1], evals[..., 2]
        tiny = torch.finfo(c6.dtype).tiny
        scale = torch.finfo(c6.dtype).eps * evals.abs().amax(-1).clamp_min(tiny)
        g6 = torch.zeros_like(c6)
        if g_v is not None:
            # d v0 = -A0^+ dC v0 with A0 = C - l0 I and, on the plane orthogonal to v0,
            # A0^+ = (s I - A0) / d (Cayley-Hamilton: s = l1 + l2 - 2 l0, d = (l1 - l0)(l2 - l0)):
            # only the eigenvalues and v0 are needed; 0 where l0 is repeated (v0 undefined)
            s = l1 + l2 - 2.0 * l0
            d = (l1 - l0) * (l2 - l0)
            ok = (l1 - l0) > scale
            inv_d = torch.where(
                ok, 1.0 / torch.where(ok, d, torch.ones_like(d)), torch.zeros_like(d)
            )
            g = g_v - (g_v * v0).sum(-1, keepdim=True) * v0
            A0g = _matvec(_full_sym(c6) - l0[..., None, None] * _eye_like(c6), g)
            w = (A0g - s.unsqueeze(-1) * g) * inv_d.unsqueeze(-1)  # -A0^+ g
            g6 = g6 + _sym_outer6(w, v0)
        if g_l is not None:
            # d l_i = v_i^T dC v_i: projectors by Sylvester's formula, the larger pair's summed
            # where it is repeated (then only their sum is defined)
            C = _full_sym(c6)
            eye = _eye_like(c6)
            A0 = C - l0[..., None, None] * eye
            gap = l2 - l1
            sep = gap > scale * 1e3
            den1 = torch.where(sep, (l1 - l0) * (l1 - l2), -torch.ones_like(gap))
            den2 = torch.where(sep, (l2 - l0) * gap, torch.ones_like(gap))
            P1 = _matmul(A0, C - l2[..., None, None] * eye) / den1[..., None, None]
            P2 = _matmul(A0, C - l1[..., None, None] * eye) / den2[..., None, None]
            P0 = v0.unsqueeze(-1) * v0.unsqueeze(-2)
            g1, g2 = g_l[..., 1, None, None], g_l[..., 2, None, None]
            pair = torch.where(
                sep[..., None, None], g1 * P1 + g2 * P2, 0.5 * (g1 + g2) * (eye - P0)
            )
            G = g_l[..., 0, None, None] * P0 + pair
            G = G + G.transpose(-1, -2)
            g6 = g6 + torch.stack(
                [0.5 * G[..., 0, 0], 0.5 * G[..., 1, 1], 0.5 * G[..., 2, 2], G[..., 0, 1],
                 G[..., 0, 2], G[..., 1, 2]], -1,
            )  # fmt: skip
        return g6


def _eye_like(x: torch.Tensor) -> torch.Tensor:
    return torch.eye(3, dtype=x.dtype, device=x.device)


def _sym_outer6(w: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """The gradient ``(*, 6)`` with respect to the six entries of a symmetric matrix of
    ``L = w^T C v`` (``w, v (*, 3)``): ``w_i v_i`` on the diagonal, ``w_i v_j + w_j v_i`` off it."""
    I6 = torch.tensor(_I6, device=w.device)
    J6 = torch.tensor(_J6, device=w.device)
    wi, wj, vi, vj = (x.index_select(-1, k) for x, k in ((w, I6), (w, J6), (v, I6), (v, J6)))
    off = torch.tensor([0.0, 0.0, 0.0, 1.0, 1.0, 1.0], dtype=w.dtype, device=w.device)
    return wi * vj + off * wj * vi


def _smallest_eigenvector6(c6: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`smallest_eigenvector` of symmetric matrices given by their six entries
    ``c6 (*, 6)`` (``a00, a11, a22, a01, a02, a12``)."""
    return _SmallestEigenvector6.apply(c6)


def smallest_eigenvector(C: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Unit eigenvector of the smallest eigenvalue of symmetric matrices ``C (*, 3, 3)``.

    Closed form (no LAPACK call, a few dozen element-wise tensor ops on any device): the
    eigenvalues by the trigonometric formula (Smith 1961), the eigenvector as the largest
    cross product of two rows of ``C - l_min I``, ``l_min`` refined by its Rayleigh quotient.
    Its backward needs only the eigenvalues and this vector (the pseudo-inverse of
    ``C - l_min I`` on the plane orthogonal to it, by Cayley-Hamilton), not the other two
    eigenvectors.

    Returns:
        ``v (*, 3)`` (sign arbitrary) and all eigenvalues ``(*, 3)`` in ascending order.
        Differentiable; the gradient of ``v`` is finite as long as the smallest eigenvalue is
        separated from the others (it is set to 0 where they coincide, where ``v`` is undefined),
        in particular where the two larger ones coincide (where ``torch.linalg.eigh``'s own
        backward is NaN).
    """
    check_shape(C, "* 3 3", "C")
    S = 0.5 * (C + C.transpose(-1, -2))
    c6 = torch.stack([S[..., i, j] for i, j in zip(_I6, _J6, strict=True)], -1)
    return _SmallestEigenvector6.apply(c6)


# ---------------------------------------------------------------------------------------------
# helpers


def _orient(n: torch.Tensor, towards: torch.Tensor) -> torch.Tensor:
    """Flip ``n`` so that ``dot(n, towards) >= 0``."""
    return torch.where((n * towards).sum(-1, keepdim=True) < 0, -n, n)


def _cov_normal(
    c6: torch.Tensor, ok: torch.Tensor, degenerate_ratio: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Normals ``(*, 3)`` from covariances given by their six entries ``(*, 6)``; ``ok (*)``
    marks usable ones.

    The covariances are scaled by their trace first (same eigenvectors, better conditioned in
    float32). Neighbourhoods whose middle eigenvalue is below ``degenerate_ratio`` of the trace
    (collinear points) or whose smallest and middle eigenvalues coincide are flagged invalid.
    """
    tr = c6[..., 0] + c6[..., 1] + c6[..., 2]
    ok = ok & (tr > 0)
    tr_safe = torch.where(ok, tr, torch.ones_like(tr))
    cov_n = c6 / tr_safe[..., None]
    # Invalid entries get a harmless well-separated matrix so that the solver never sees garbage.
    fallback = torch.tensor([0.0, 1.0, 2.0, 0.0, 0.0, 0.0], dtype=c6.dtype, device=c6.device)
    cov_n = torch.where(ok[..., None], cov_n, fallback)
    v, evals = _smallest_eigenvector6(cov_n)
    ok = (
        ok
        & (evals[..., 1] > degenerate_ratio)
        & (evals[..., 1] - evals[..., 0] > 1e-3 * evals[..., 1])
    )
    return v, ok


# ---------------------------------------------------------------------------------------------
# organised grids


def _seq_sum(x: torch.Tensor, dim: int) -> torch.Tensor:
    """Sum over the (small) window dimension by sequential element-wise adds: the same bits
    whatever the block size (a reduction kernel's order may depend on it)."""
    parts = x.unbind(dim)
    out = parts[0]
    for t in parts[1:]:
        out = out + t
    return out


def _grid_block(
    p_pad: torch.Tensor,
    w_pad: torch.Tensor,
    valid: torch.Tensor,
    window: int,
    min_valid: int,
    sel: torch.Tensor | None = None,
    gather: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Window covariances of a block of rows where a normal may be formed (the centre valid,
    ``min_valid`` valid points in the window): ``c6 (M, 6)`` and their flat indices ``(M,)``
    into the block's ``(B, h, W)`` pixels; ``p_pad (B, h + 2r, W + 2r, 3)``, ``w_pad`` its 0/1
    weights.

    The windows are gathered by one ``F.unfold`` (its backward one ``fold``), so autograd sees a
    handful of nodes, not ``window**2`` shifted slices; only the ``M`` windows that can give a
    normal are kept (on an object's silhouette in an image most pixels cannot); the covariances
    are centred on their window's mean (two passes: accurate in float32 far from the origin).
    ``sel``: the windows to keep, given (a superset of those that can give a normal: no
    data-dependent shape inside, as a compiled graph wants); None: found here. ``gather``: the
    windows' pixels, :func:`grid_window_gather` of ``sel`` (then the second result is the
    selected windows' valid counts ``(M,)``, not ``sel``)."""
    B, h, W = valid.shape
    k2 = window * window
    if gather is not None:
        # the selected windows' points gathered straight from the padded grid (the values
        # the unfold below would give them; its backward adds into each pixel in the same
        # order of window offsets, so the same bits, at a fraction of the work)
        M = gather.shape[0] // k2
        U = p_pad.permute(3, 0, 1, 2).reshape(3, -1).index_select(1, gather).reshape(3, k2, M)
        Wt = w_pad.reshape(-1).index_select(0, gather).reshape(k2, M)
        count = _seq_sum(Wt, 0)
        return _window_moments(U, Wt, count.clamp_min(1.0)), count
    U = F.unfold(p_pad.permute(0, 3, 1, 2), window).reshape(B, 3, k2, h * W)
    Wt = F.unfold(w_pad.unsqueeze(1), window)  # (B, k2, h W)
    count = _seq_sum(Wt, 1)  # (B, h W)
    if sel is None:
        sel = torch.nonzero((valid.reshape(B, -1) & (count >= min_valid)).reshape(-1)).squeeze(1)
    U = U.permute(1, 2, 0, 3).reshape(3, k2, B * h * W).index_select(2, sel)  # (3, k2, M)
    Wt = Wt.permute(1, 0, 2).reshape(k2, B * h * W).index_select(1, sel)  # (k2, M)
    n = count.reshape(-1).index_select(0, sel).clamp_min(1.0)
    return _window_moments(U, Wt, n), sel


def _window_moments(U: torch.Tensor, Wt: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
    """The six centred second moments ``(M, 6)`` of windows ``U (3, k2, M)`` with 0/1 weights
    ``Wt (k2, M)`` and counts ``n (M,)`` (two passes: the mean, then the moments about it)."""
    mean = _seq_sum(U * Wt, 1).unsqueeze(1) / n
    q = (U - mean) * Wt  # (3, k2, M)
    I6 = torch.tensor(_I6, device=q.device)
    J6 = torch.tensor(_J6, device=q.device)
    c6 = _seq_sum(q.index_select(0, I6) * q.index_select(0, J6), 1) / n  # (6, M)
    return c6.T


def pca_normals_grid(
    points: torch.Tensor,
    valid: torch.Tensor | None = None,
    window: int = 3,
    viewpoint: torch.Tensor | None = None,
    min_valid: int = 3,
    degenerate_ratio: float = 1e-6,
    chunk_rows: int | None = None,
    select: torch.Tensor | None = None,
    gather: torch.Tensor | None = None,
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
        select: ``(M,)`` flat indices into ``(B, H, W)`` of the windows to solve, from
            :func:`grid_window_select` on a mask that contains ``valid`` (e.g. computed once for
            many calls on one mask); the whole grid is then one block (``chunk_rows`` ignored)
            and nothing inside has a data-dependent shape (what ``torch.compile`` needs). The
            result is the same as without it (windows outside ``valid`` are flagged invalid).
        gather: ``(window**2 M,)`` the selected windows' pixels, :func:`grid_window_gather` of
            ``select`` (computed once with it); the windows' points are then gathered from the
            grid instead of unfolding all of it: the same bits (forward and backward), less
            work where ``M`` is a fraction of the pixels. Only with ``select``.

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
    if gather is not None and select is None:
        raise ShapeError(
            "gather: expected it with its select (grid_window_gather), found no select"
        )
    if select is not None:
        if gather is not None:
            check_shape(gather, "N", "gather", dims={"N": window * window * select.shape[0]})
            c6, count_s = _grid_block(p_pad, w_pad, valid, window, min_valid, select, gather)
        else:
            c6, _ = _grid_block(p_pad, w_pad, valid, window, min_valid, select)
            count = _seq_sum(F.unfold(w_pad.unsqueeze(1), window), 1).reshape(-1)
            count_s = count.index_select(0, select)
        c6 = c6.contiguous()  # as the blocks' concatenation is (the same kernels, same bits)
        v, ok_s = _cov_normal(c6, torch.ones_like(select, dtype=torch.bool), degenerate_ratio)
        ok_s = ok_s & valid.reshape(-1).index_select(0, select)
        ok_s = ok_s & (count_s >= min_valid)
        return _scatter_normals(v, ok_s, select, B, H, W, viewpoint, p)
    cs, idx = [], []
    for s0 in range(0, H, chunk_rows):  # blocks of rows (plus a halo of r) bound the memory
        h = min(chunk_rows, H - s0)
        c_b, i_b = _grid_block(
            p_pad[:, s0 : s0 + h + 2 * r],
            w_pad[:, s0 : s0 + h + 2 * r],
            valid[:, s0 : s0 + h],
            window,
            min_valid,
        )
        b_, rem = i_b // (h * W), i_b % (h * W)
        cs.append(c_b)
        idx.append(b_ * (H * W) + s0 * W + rem)  # flat index into (B, H, W)
    # the eigen-solves in the grid's order (the same inputs whatever the blocks)
    gidx, order = torch.sort(torch.cat(idx))
    c6 = torch.cat(cs).index_select(0, order)
    v, ok_s = _cov_normal(c6, torch.ones_like(gidx, dtype=torch.bool), degenerate_ratio)
    return _scatter_normals(v, ok_s, gidx, B, H, W, viewpoint, p)


def grid_window_select(valid: torch.Tensor, window: int = 3, min_valid: int = 3) -> torch.Tensor:
    """The flat indices ``(M,)`` into ``valid (B, H, W)`` of the windows of
    :func:`pca_normals_grid` that can give a normal (the centre valid, at least ``min_valid``
    valid points in the window), for its ``select`` argument."""
    check_shape(valid, "B H W", "valid")
    B, H, W = valid.shape
    r = window // 2
    w_pad = F.pad(valid.to(torch.float32), (r, r, r, r))
    count = _seq_sum(F.unfold(w_pad.unsqueeze(1), window), 1)  # (B, H W)
    return torch.nonzero((valid.reshape(B, -1) & (count >= min_valid)).reshape(-1)).squeeze(1)


def grid_window_gather(
    select: torch.Tensor, shape: tuple[int, int, int], window: int = 3
) -> torch.Tensor:
    """The pixels of the windows ``select (M,)`` (flat indices into a ``shape = (B, H, W)``
    grid, :func:`grid_window_select`) as flat indices ``(window**2 M,)`` into the grid padded
    by ``window // 2`` on every side (``(B, H + 2r, W + 2r)``), window offset by window offset
    (``F.unfold``'s order), for :func:`pca_normals_grid`'s ``gather``."""
    check_shape(select, "M", "select")
    B, H, W = (int(x) for x in shape)
    r = window // 2
    Hp, Wp = H + 2 * r, W + 2 * r
    b, rem = select // (H * W), select % (H * W)
    base = b * (Hp * Wp) + (rem // W) * Wp + rem % W  # the window's top-left, padded grid
    k = torch.arange(window, device=select.device)
    offs = (k[:, None] * Wp + k[None, :]).reshape(-1)  # (k2,): row-major, as unfold
    return (offs[:, None] + base[None, :]).reshape(-1)


def _scatter_normals(
    v: torch.Tensor,
    ok_s: torch.Tensor,
    gidx: torch.Tensor,
    B: int,
    H: int,
    W: int,
    viewpoint: torch.Tensor | None,
    p: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The solved windows' normals ``v (M, 3)`` and flags back on the ``(B, H, W)`` grid,
    oriented (see :func:`pca_normals_grid`). Oriented and masked on the ``M`` solved windows
    before the scatter (the grid's other pixels are 0 either way: the same values as orienting
    the whole grid, at ``M / (B H W)`` of the work)."""
    N = B * H * W
    if viewpoint is None:
        towards = torch.zeros_like(v)
        towards[:, 2] = -1.0
    else:
        vp = viewpoint.reshape(-1, 3).to(p)
        vp = (
            vp.expand(gidx.shape[0], 3) if vp.shape[0] == 1 else vp.index_select(0, gidx // (H * W))
        )
        # orientation only (a sign test): no gradient flows through ``towards``
        towards = vp - p.detach().reshape(N, 3).index_select(0, gidx)
    v = _orient(v, towards)
    v = torch.where(ok_s.unsqueeze(-1), v, torch.zeros_like(v))
    n = torch.zeros(N, 3, dtype=v.dtype, device=v.device).index_copy(0, gidx, v).reshape(B, H, W, 3)
    ok = torch.zeros(N, dtype=torch.bool, device=v.device).index_copy(0, gidx, ok_s)
    return n, ok.reshape(B, H, W)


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
        qi = q.index_select(-1, torch.tensor(_I6, device=q.device))
        qj = q.index_select(-1, torch.tensor(_J6, device=q.device))
        covs.append((qi * qj).sum(2) / k)  # (B, m, 6)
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
