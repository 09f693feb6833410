"""Per-pixel sparse recovery of the line transport from frequency-coded frames.

Every solver here works on the *normalised* signal of one monitor axis. For a pixel (and one
colour channel) with black-frame value ``F`` and white-frame value ``F + rho``, a coded frame
``t`` gives ``C(t) = F + rho * sum_l w_l B(l, t)`` with ``B = xi (cos(2 pi f_l t / N + phi_l) + 1)``
and ``sum_l w_l = 1``, so

    ``z(t) = ((C(t) - F) / rho - xi) / xi = sum_l w_l cos(2 pi f_l t / N + phi_l) = (A w)(t)``

with the zero-mean dictionary ``A`` (:meth:`LineCode.atoms`): one atom per monitor line, so the
unknown ``w >= 0`` lives directly in line space and adjacency of lines is adjacency of atoms.
Only the frames ``t`` in Omega were captured (compressive sensing): ``A`` is a partial DFT.

Solvers (all batched over ``P`` pixel-channels, chunked to bounded memory):

- :func:`solve_greedy` -- a greedy group-sparse solver in the spirit of dynamic group sparsity:
  contributions come from a few *adjacent* lines, so it picks the window of ``width`` adjacent
  lines with the largest positive correlation ``A^T r``, fits non-negative weights on all picked
  windows jointly (projected accelerated gradient on the small Gram system), and repeats for up
  to ``groups`` windows, accepting a new window only when it lowers the residual energy by more
  than ``accept`` noise variances.
- the spread-light pass of :func:`solve_greedy` (``spread > 0``): pixels whose residual stays
  high are refitted over ALL lines on the simplex (:func:`solve_spread`, projected FISTA with
  :func:`project_simplex`), jointly for a pixel's colour channels, and stored as boxes.
- :func:`solve_fista` -- the convex route: ``min 1/2 ||A w - z||^2 + lam ||w||_1, w >= 0`` by
  FISTA with the partial-DFT operator applied by FFT (:class:`PartialDFT`), then the same windowed
  non-negative refit on the largest recovered coefficients (debiasing).

Sub-pixel location: the weights of a window interpolate between lines, so the weight centroid
``sum_l w_l l`` is the sub-pixel contributing location (a monitor pixel is a uniform emitter,
so nothing finer than the footprint's coverage of lines is observable).

The result (:class:`LineSolution`) holds the top-``K`` lines and weights (normalised to sum 1,
the model's ``||W||_1 = 1``), the sub-pixel location and the RMS residual in ``z`` units.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from torchrecon.errors import ShapeError
from torchrecon.matting.config import DEFAULTS
from torchrecon.matting.patterns import LineCode
from torchrecon.shape_check import check_shape
from torchrecon.tensor_dataclass import TensorDataclass


@dataclass
class LineSolution(TensorDataclass):
    """Sparse line transport of ``P`` pixel-channels along one monitor axis.

    Attributes:
        index: ``(P, K)`` long, first line of each kept slot (sorted by decreasing weight;
            unused slots 0).
        weight: ``(P, K)`` non-negative weights, summing to 1 where the pixel has any (else 0).
        location: ``(P,)`` weight centroid in line units (sub-pixel contributing location).
        residual: ``(P,)`` RMS of ``z - A w`` over the frames (``z`` units: fraction of ``xi rho``).
        length: ``(P, K)`` long or None: lines of each slot; a slot of ``L`` lines spreads its
            weight evenly over lines ``index .. index + L - 1`` (a box footprint). None: every
            slot is one line.
        window_residual: ``(P,)`` or None: with the spread-light pass, the residual (``z``
            units) of the windowed fit before it (equal to ``residual`` where the pixel kept
            its windows): how well a few windows of adjacent lines, one chief ray's footprint,
            explain the frames. None: no spread pass (then it is ``residual``).

    A :class:`~torchrecon.tensor_dataclass.TensorDataclass` with batch shape ``(P,)``:
    ``.to``, indexing, ``LineSolution.cat(parts)`` come from the fields.
    """

    index: torch.Tensor
    weight: torch.Tensor
    location: torch.Tensor
    residual: torch.Tensor
    length: torch.Tensor | None = None
    window_residual: torch.Tensor | None = None

    _event_dims = {"index": 1, "weight": 1, "length": 1}


# ---------------------------------------------------------------------------- helpers
def _check_z(z: torch.Tensor, omega: torch.Tensor, code: LineCode) -> None:
    check_shape(omega, "M", "omega")
    check_shape(z, "P M", "z", dims={"M": int(omega.numel())})
    if not z.is_floating_point():
        raise ShapeError(f"z: expected a floating tensor, found {z.dtype}")
    if omega.numel() and (int(omega.min()) < 0 or int(omega.max()) >= int(code.period)):
        raise ShapeError(
            f"omega: expected frame ids in [0, {code.period}), found {int(omega.min())}..{int(omega.max())}"
        )


def _window_starts(score: torch.Tensor, width: int) -> torch.Tensor:
    """Start of the ``width``-line window centred on the peak of ``score``: ``(P, n) -> (P,)``.

    (Centring on the single peak instead of maximising the window sum costs one pass over the
    correlations instead of several, and finds the same window whenever the contributing lines
    fit in it; wider footprints are picked up by the next group.)"""
    n = score.shape[-1]
    return (score.argmax(-1) - width // 2).clamp(0, max(n - width, 0))


def nnls_small(
    gram: torch.Tensor, b: torch.Tensor, mask: torch.Tensor | None = None, passes: int = 4
) -> torch.Tensor:
    """Batched non-negative least squares on small systems: ``min 1/2 w'Gw - b'w, w >= 0``.

    A batched Lawson-Hanson-style active-set scheme started from all allowed atoms: each pass
    solves the unconstrained system on the free atoms (Cholesky), steps from the current feasible
    point towards that solution as far as feasibility allows (the blocking atoms leave the free
    set), and where the step was complete re-admits atoms whose gradient says they should be
    positive (KKT). It is exact once a pass ends with a full step and no KKT violation (the usual
    case after two passes for the well-conditioned Gram matrices of random partial-DFT atoms);
    otherwise the result is feasible and close.

    Args:
        gram: ``(P, s, s)`` symmetric positive semi-definite.
        b: ``(P, s)``.
        mask: ``(P, s)`` bool, atoms allowed to be non-zero (default all).
        passes: active-set passes (one batched Cholesky solve each).

    Returns:
        ``(P, s)`` non-negative weights (0 where masked out).
    """
    check_shape(gram, "P S S", "gram")
    check_shape(b, "P S", "b", dims={"P": gram.shape[0], "S": gram.shape[1]})
    allowed_all = torch.ones_like(b, dtype=torch.bool) if mask is None else mask.to(torch.bool)
    eye = torch.eye(gram.shape[-1], dtype=gram.dtype, device=gram.device)
    tiny = torch.finfo(b.dtype).tiny
    x_all = torch.zeros_like(b)
    free_all = allowed_all.clone()
    rows = None  # the systems still being solved (None = all)
    for _ in range(max(1, int(passes))):
        if rows is None:
            g, bb, allowed, free, x = gram, b, allowed_all, free_all, x_all
        else:
            g, bb, allowed = gram[rows], b[rows], allowed_all[rows]
            free, x = free_all[rows], x_all[rows]
        diag = g.diagonal(dim1=-2, dim2=-1)
        f = free.to(g.dtype)
        ridge = 1e-10 * diag.mean(-1).clamp_min(1e-30)[:, None, None]
        gm = g * f[:, :, None] * f[:, None, :] + eye * (1.0 - f)[:, None, :] + ridge * eye
        chol, _info = torch.linalg.cholesky_ex(gm)
        sol = torch.cholesky_solve((bb * f)[..., None], chol)[..., 0] * f
        sol = torch.nan_to_num(sol, nan=0.0, posinf=0.0, neginf=0.0)
        neg = free & (sol < 0)
        ratio = torch.where(neg, x / (x - sol).clamp_min(tiny), torch.full_like(x, float("inf")))
        alpha = ratio.amin(-1, keepdim=True).clamp(max=1.0)
        blocking = neg & (ratio <= alpha * (1 + 1e-6) + tiny)
        free = free & ~blocking
        x = (x + alpha * (sol - x)).clamp_min(0) * free.to(x.dtype)
        full = alpha >= 1.0
        grad = bb - torch.einsum("pst,pt->ps", g, x)
        tol = 1e-9 * diag.amax(-1, keepdim=True).clamp_min(1e-30)
        readmit = allowed & ~free & (grad > tol) & full
        free = free | readmit
        done = full[:, 0] & ~readmit.any(-1)
        if rows is None:
            x_all, free_all = x, free
            rows = torch.nonzero(~done).flatten()
        else:
            x_all[rows], free_all[rows] = x, free
            rows = rows[~done]
        if rows.numel() == 0:
            break
    return x_all.clamp_min(0)


def _finish(
    support: torch.Tensor,
    w: torch.Tensor,
    energy: torch.Tensor,
    n_frames: int,
    top_k: int,
    length: torch.Tensor | None = None,
    window_energy: torch.Tensor | None = None,
) -> LineSolution:
    """Normalise, sort by weight, keep ``top_k``; ``support``/``w``/``length`` ``(P, s)``
    (slot first line, weight, lines; default one line each), ``energy`` (P,) and optionally the
    windowed fit's ``window_energy`` (P,)."""
    total = w.sum(-1, keepdim=True)
    w = torch.where(total > 1e-8, w / total.clamp_min(1e-8), torch.zeros_like(w))
    k = min(int(top_k), w.shape[-1])
    wk, order = w.topk(k, dim=-1)
    ik = support.gather(-1, order)
    ik = torch.where(wk > 0, ik, torch.zeros_like(ik))
    lk = torch.ones_like(ik) if length is None else length.gather(-1, order).clamp_min(1)
    lk = torch.where(wk > 0, lk, torch.ones_like(lk))
    s = wk.sum(-1)
    centre = ik.to(wk.dtype) + (lk - 1).to(wk.dtype) / 2
    loc = torch.where(s > 0, (wk * centre).sum(-1) / s.clamp_min(1e-12), torch.zeros_like(s))
    res = (energy.clamp_min(0) / max(int(n_frames), 1)).sqrt()
    wres = None
    if window_energy is not None:
        wres = (window_energy.clamp_min(0) / max(int(n_frames), 1)).sqrt()
    return LineSolution(ik, wk, loc, res, lk, wres)


def _slots(start: torch.Tensor, length: torch.Tensor, j: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Split windows ``[start, start + length)`` ``(P,)`` into ``j`` adjacent boxes of (nearly)
    equal length: first lines and lengths ``(P, j)`` (length 0 where the window is shorter)."""
    f = torch.arange(j + 1, device=start.device)
    edges = start[:, None] + (f[None, :] * length[:, None]) // j
    return edges[:, :-1], edges[:, 1:] - edges[:, :-1]


def _refit_windows(
    z: torch.Tensor,
    corr: torch.Tensor,
    dic: _Dictionary,
    width: int,
    groups: int,
    accept: float,
    seed_score: torch.Tensor | None = None,
    noise_floor: float = 1e-3,
    min_mass: float = 0.05,
    retry_ratio: float = 1.5,
    max_width: int = 1,
    slots: int = 1,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Greedy window selection, window growth and joint non-negative refit for one chunk.

    A group is a window of adjacent lines split into boxes (slots) of equal length, each box
    one dictionary atom (the mean of its lines' atoms: its weight spreads evenly over its
    lines). A window starts as ``width`` single lines around the correlation peak (the classic
    windowed fit; with ``max_width <= width`` that is all, as before). Otherwise, where the
    residual stays above ``retry_ratio`` times the chunk's median, the window is re-seeded at the
    box of highest normalised correlation over the scales ``width * 2^j`` (kept if the refit
    lowers the residual) and then grows (dynamic group sparsity: the group grows while it lowers
    the residual): doubled to the left, to the right or on both sides as ``slots`` boxes, the
    best of the three kept if it lowers the residual energy by more than ``GROW_ACCEPT`` (1 %)
    of it; up to ``max_width`` lines. Further groups are searched on the residual correlation
    (lines already covered are skipped), accepted by ``accept`` noise variances as before.

    Args:
        z: ``(P, M)`` normalised signals.
        corr: ``(P, n)`` ``A^T z``.
        dic: the cached dictionary (atoms, Gram matrix and their prefix sums).
        width, groups, accept: see :func:`solve_greedy`.
        seed_score: optional ``(P, n)`` score for picking the FIRST window (default ``corr``).
        noise_floor: lower bound of the per-pixel noise std (``z`` units) in the acceptance test.
        min_mass: a further window must carry at least this fraction of the pixel's weight.
        retry_ratio: growth and further windows are only tried where the residual RMS exceeds
            this multiple of the chunk's median residual RMS (the others are explained by noise
            already).
        max_width: the longest window in lines (<= ``width``: no growth).
        slots: boxes per window once it is wider than ``width`` lines (a window of ``width``
            lines is always ``width`` single lines; the unused slots are masked out).

    Returns:
        slot first lines ``(P, s)`` long, weights ``(P, s)``, residual energy ``(P,)``, slot
        lengths ``(P, s)`` long.
    """
    p, m = z.shape
    n = corr.shape[-1]
    width = min(int(width), n)
    max_width = min(max(int(max_width), width), n)
    nj = max(width, int(slots)) if max_width > width else width  # slots per group
    zz = (z * z).sum(-1)
    gp, ap = dic.gram_prefix, dic.atoms_prefix

    def atoms_of(st, ln):  # (R, s, M) mean atoms of the boxes
        a = (ap[st + ln] - ap[st]) / ln.clamp_min(1)[..., None].to(ap.dtype)
        return a.to(z.dtype)

    def fit(st, ln, allowed, rows):
        if bool((ln <= 1).all()):
            gram = dic.gram[st[:, :, None], st[:, None, :]]
            b = corr[rows[:, None], st]  # (P, s), without copying corr rows
        else:
            gram = _box_gram(gp, st, ln).to(z.dtype)
            b = torch.einsum("psm,pm->ps", atoms_of(st, ln), z[rows])
        ok = allowed & (ln > 0)
        w = nnls_small(gram, b, ok)
        e = zz[rows] - 2 * (w * b).sum(-1) + torch.einsum("ps,pst,pt->p", w, gram, w)
        return w, e

    def sigma2_of(e, s_count):
        dof = max(m - s_count, 1)
        return (e.clamp_min(0) / dof).clamp_min(noise_floor**2)

    def candidates(energy, wl, g):
        rms = (energy.clamp_min(0) / m).sqrt()
        need = rms > retry_ratio * rms.median()
        if wl is not None:
            need = need & (wl[:, g] < max_width)
        return torch.nonzero(need).flatten()

    score = corr if seed_score is None else seed_score
    start = _window_starts(score, width)
    ws = start[:, None].clone()  # (P, G) window starts
    wl = torch.full_like(ws, width)  # (P, G) window lengths
    st, ln = _slots(start, wl[:, 0], nj)  # width single lines (+ masked empty slots)
    allowed = ln > 0
    rows_all = torch.arange(p, device=z.device)
    w, energy = fit(st, ln, allowed, rows_all)

    def grow(g):
        """Grow window ``g`` of the pixels whose residual is high, while it pays."""
        nonlocal st, ln, w, energy
        sl = slice(g * nj, (g + 1) * nj)
        while True:
            rows = candidates(energy, wl, g)
            if rows.numel() == 0:
                return
            s0, l0 = ws[rows, g], wl[rows, g]
            l1 = torch.minimum(2 * l0, torch.full_like(l0, max_width))
            ext = l1 - l0
            best_e = best_w = best_st = best_ln = best_s = None
            for shift in (ext, torch.zeros_like(ext), ext // 2):  # left, right, both sides
                s1 = (s0 - shift).clamp(0, n - 1)
                s1 = torch.minimum(s1, n - l1)
                cs, cl = _slots(s1, l1, nj)
                st_r, ln_r = st[rows].clone(), ln[rows].clone()
                st_r[:, sl], ln_r[:, sl] = cs, cl
                w_r, e_r = fit(st_r, ln_r, allowed[rows], rows)
                if best_e is None:
                    best_e, best_w, best_st, best_ln, best_s = e_r, w_r, st_r, ln_r, s1
                else:
                    b = e_r < best_e
                    best_e = torch.where(b, e_r, best_e)
                    best_w = torch.where(b[:, None], w_r, best_w)
                    best_st = torch.where(b[:, None], st_r, best_st)
                    best_ln = torch.where(b[:, None], ln_r, best_ln)
                    best_s = torch.where(b, s1, best_s)
            # the grown window has the same number of boxes (no new degree of freedom): kept
            # when it lowers the residual energy by more than GROW_ACCEPT of it
            take = best_e < (1.0 - GROW_ACCEPT) * energy[rows]
            if not bool(take.any()):
                return
            r = rows[take]
            st[r], ln[r], w[r], energy[r] = best_st[take], best_ln[take], best_w[take], best_e[take]
            ws[r, g], wl[r, g] = best_s[take], l1[take]

    def box_seed(g):
        """Re-seed window ``g`` of the high-residual pixels from the best box of any scale.

        A wide, spread footprint has no strong single-line correlation peak (its weight is
        spread over tens of lines), so its first window may sit on a cross-talk peak; the
        normalised correlation with box atoms of ``width * 2^j`` lines (matching pursuit over
        boxes, O(1) per box by prefix sums) finds where it is. Kept where the refit lowers the
        residual energy."""
        nonlocal st, ln, w, energy
        rows = candidates(energy, None, g)
        if rows.numel() == 0:
            return
        sl = slice(g * nj, (g + 1) * nj)
        cp = torch.cat([corr.new_zeros(rows.numel(), 1), corr[rows].double().cumsum(-1)], 1)
        best = torch.full((rows.numel(),), -float("inf"), dtype=torch.float64, device=z.device)
        bs = torch.zeros(rows.numel(), dtype=torch.long, device=z.device)
        bl = torch.full_like(bs, width)
        L = width
        while L <= max_width:
            s0 = torch.arange(n - L + 1, device=z.device)
            norm2 = gp[s0 + L, s0 + L] - 2 * gp[s0, s0 + L] + gp[s0, s0]
            score = (cp[:, s0 + L] - cp[:, s0]) / norm2.clamp_min(1e-12).sqrt()[None]
            v, i = score.max(-1)
            better = v > best
            best = torch.where(better, v, best)
            bs = torch.where(better, s0[i], bs)
            bl = torch.where(better, torch.full_like(bl, L), bl)
            L *= 2
        cs, cl = _slots(bs, bl, nj)
        st_r, ln_r = st[rows].clone(), ln[rows].clone()
        st_r[:, sl], ln_r[:, sl] = cs, cl
        w_r, e_r = fit(st_r, ln_r, allowed[rows], rows)
        take = e_r < energy[rows]
        r = rows[take]
        st[r], ln[r], w[r], energy[r] = st_r[take], ln_r[take], w_r[take], e_r[take]
        ws[r, g], wl[r, g] = bs[take], bl[take]

    if max_width > width:
        box_seed(0)
        grow(0)
    for g in range(1, int(groups)):
        s0 = st.shape[1]
        st = torch.cat([st, st[:, :nj]], 1)  # placeholders, masked out
        ln = torch.cat([ln, torch.ones_like(ln[:, :nj])], 1)
        allowed = torch.cat([allowed, torch.zeros_like(allowed[:, :nj])], 1)
        w = torch.cat([w, torch.zeros_like(w[:, :nj])], 1)
        ws = torch.cat([ws, ws[:, :1]], 1)
        wl = torch.cat([wl, torch.zeros_like(wl[:, :1])], 1)
        rows = candidates(energy, None, g)
        if rows.numel() == 0:
            continue
        st_r, ln_r, w_r = st[rows, :s0], ln[rows, :s0], w[rows, :s0]
        resid = z[rows] - torch.einsum("ps,psm->pm", w_r, atoms_of(st_r, ln_r))
        sc = resid @ dic.atoms_t.T
        # lines already covered by a slot are not searched again
        covered = torch.zeros_like(sc, dtype=torch.bool)
        line = torch.arange(n, device=z.device)
        for k in range(s0):
            a0, a1 = st_r[:, k : k + 1], (st_r[:, k] + ln_r[:, k] * allowed[rows, k])[:, None]
            covered |= (line[None] >= a0) & (line[None] < a1)
        sc.masked_fill_(covered, 0.0)
        del covered
        new_start = _window_starts(sc, width)
        new, new_ln = _slots(new_start, torch.full_like(new_start, width), nj)
        # a line sharing the frequency of a support line (same line, or another phase region:
        # at most two such atoms are independent, opposite phases cancel) is kept out of the fit
        freq = dic.freq
        clash = (freq[new][:, :, None] == freq[st_r][:, None, :]).any(-1)
        cand = torch.cat([st_r, new], 1)
        cand_ln = torch.cat([ln_r, new_ln], 1)
        cand_ok = torch.cat([allowed[rows, :s0], ~clash & (new_ln > 0)], 1)
        w_new, e_new = fit(cand, cand_ln, cand_ok, rows)
        sigma2 = sigma2_of(e_new, cand.shape[1])
        mass_new = w_new[:, s0:].sum(-1)
        mass_all = w_new.sum(-1).clamp_min(1e-12)
        take = ((energy[rows] - e_new) > accept * sigma2) & (mass_new >= min_mass * mass_all)
        rows = rows[take]
        st[rows] = cand[take]
        ln[rows] = cand_ln[take]
        allowed[rows] = cand_ok[take]
        w[rows] = w_new[take]
        energy[rows] = e_new[take]
        ws[rows, g], wl[rows, g] = new_start[take], width
        if max_width > width:
            grow(g)
    return st, w, energy, ln


GROW_ACCEPT = 0.01
SPREAD_FLOOR = 1e-3  # lowest spread limit (residual RMS in z times rho): exact fits stay
_LIPSCHITZ: dict = {}  # largest eigenvalue of A^T A per (code, frames, device)


class _Dictionary:
    """Cached dense atoms and Gram matrix of one (code, omega, dtype, device), and their prefix
    sums over lines (the atoms and Gram entries of boxes of adjacent lines in O(1))."""

    def __init__(self, code: LineCode, omega: torch.Tensor, dtype: torch.dtype):
        a = code.atoms(omega, torch.float64)
        n = a.shape[1]
        self.atoms_t = a.T.contiguous().to(dtype)  # (n, M)
        g64 = a.T @ a
        self.gram = g64.to(dtype)  # (n, n)
        self.freq = code.frequency(omega.device)  # (n,)
        self.atoms_prefix = torch.cat([a.new_zeros(1, a.shape[0]), a.T.cumsum(0)])  # (n+1, M)
        gp = a.new_zeros(n + 1, n + 1)
        gp[1:, 1:] = g64.cumsum(0).cumsum(1)
        self.gram_prefix = gp  # (n+1, n+1) float64
        self._lipschitz: float | None = None
        self._trap_norms: list[torch.Tensor] | None = None
        self.key = (int(code.n), int(code.regions), int(code.period), tuple(omega.tolist()))

    def trapezoid_norms(self) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
        """For every trapezoid of :func:`_trapezoid_shapes`, by first line (``(n - L1 - L2 +
        2,)`` float64 each): the squared norm of its mean atom ``t``, and of its slope atom
        ``r = sum_l x_l (l - centre) a_l`` the squared norm and ``r . t`` (for
        :func:`best_trapezoid`'s ``slope``). Computed on first use from the second running
        sums of the atoms and of the line-weighted atoms (``(n, M)`` work per shape)."""
        if self._trap_norms is None:
            ap = self.atoms_prefix  # (n + 1, M) float64
            n = ap.shape[0] - 1
            a = ap[1:] - ap[:-1]  # (n, M) the line atoms, float64
            la = a * torch.arange(n, dtype=a.dtype, device=a.device)[:, None]
            z1 = a.new_zeros(1, a.shape[1])
            aap = torch.cat([z1, z1, a.cumsum(0).cumsum(0)])  # (n + 2, M): sum of ap[:i]
            lap = torch.cat([z1, z1, la.cumsum(0).cumsum(0)])
            out = []
            for l1, l2 in _trapezoid_shapes(n):
                k = n - l1 - l2 + 2
                m = float(l1 * l2)
                t = (aap[l1 + l2 : l1 + l2 + k] - aap[l1 : l1 + k] - aap[l2 : l2 + k] + aap[:k]) / m
                u1 = (
                    lap[l1 + l2 : l1 + l2 + k] - lap[l1 : l1 + k] - lap[l2 : l2 + k] + lap[:k]
                ) / m
                centre = torch.arange(k, dtype=a.dtype, device=a.device) + (l1 + l2 - 2) / 2
                r = u1 - centre[:, None] * t
                out.append(((t * t).sum(-1), (r * r).sum(-1), (r * t).sum(-1)))
            self._trap_norms = out
        return self._trap_norms

    @property
    def lipschitz(self) -> float:
        """Largest eigenvalue of ``A^T A`` (with a 1 % margin), computed on first use and
        shared by every dictionary of the same code and frames (``A^T A`` has the rank of the
        ``M x M`` matrix ``A A^T``, whose eigenvalues are the same and cheaper to find)."""
        if self._lipschitz is None:
            key = (self.key, str(self.gram.device))
            if key not in _LIPSCHITZ:
                a = self.atoms_t.double()
                small = a.T @ a if a.shape[1] < a.shape[0] else self.gram.double()
                if len(_LIPSCHITZ) > 16:
                    _LIPSCHITZ.clear()
                _LIPSCHITZ[key] = float(torch.linalg.eigvalsh(small)[-1]) * 1.01
            self._lipschitz = _LIPSCHITZ[key]
        return self._lipschitz


# ---------------------------------------------------------------------------- spread light
def _box_gram(gp: torch.Tensor, st: torch.Tensor, ln: torch.Tensor) -> torch.Tensor:
    """Gram matrices ``(R, s, s)`` of box atoms (the mean of lines ``st .. st + ln - 1``,
    ``(R, s)``) from the 2-D prefix sums ``gp`` of the line atoms' Gram matrix."""
    a1, a0 = st + ln, st
    gram = (
        gp[a1[:, :, None], a1[:, None, :]]
        - gp[a0[:, :, None], a1[:, None, :]]
        - gp[a1[:, :, None], a0[:, None, :]]
        + gp[a0[:, :, None], a0[:, None, :]]
    )
    lf = ln.clamp_min(1).to(gram.dtype)
    return gram / (lf[:, :, None] * lf[:, None, :])


def _dense_from_boxes(st: torch.Tensor, ln: torch.Tensor, w: torch.Tensor, n: int) -> torch.Tensor:
    """Per-line weights ``(R, n)`` of box slots ``(R, s)`` (each box's weight spread evenly over
    its lines; boxes of weight 0 add nothing): a difference array summed along the lines."""
    per = w / ln.clamp_min(1).to(w.dtype)
    diff = torch.zeros(st.shape[0], n + 1, dtype=w.dtype, device=w.device)
    diff.scatter_add_(1, st.clamp(0, n), per)
    diff.scatter_add_(1, (st + ln.clamp_min(1)).clamp(0, n), -per)
    return diff.cumsum(-1)[:, :n]


def _boxes_from_dense(x: torch.Tensor, k: int, floor: float = 0.01) -> tuple[torch.Tensor, ...]:
    """At most ``k`` boxes of adjacent lines that summarise non-negative line weights ``(R, n)``.

    Lines below ``floor`` of the pixel's largest weight are dropped; the rest is cut into
    segments at equal-mass quantiles (``k`` bins of the cumulative weight) and at every gap
    between separate runs of lines, and the ``k`` segments of largest mass are kept.
    Returns first lines, lengths ``(R, k)`` long and the kept mask ``(R, k)``."""
    r, n = x.shape
    dev = x.device
    keep = x > floor * x.amax(-1, keepdim=True).clamp_min(1e-30)
    xk = torch.where(keep, x, torch.zeros_like(x))
    tot = xk.sum(-1, keepdim=True).clamp_min(1e-30)
    mid = (xk.cumsum(-1) - xk / 2) / tot
    qbin = (mid * k).floor().clamp(0, k - 1).long()
    prev_keep = torch.cat([torch.zeros_like(keep[:, :1]), keep[:, :-1]], 1)
    prev_bin = torch.cat([qbin[:, :1], qbin[:, :-1]], 1)
    new_seg = keep & (~prev_keep | (qbin != prev_bin))
    seg = new_seg.long().cumsum(-1) - 1  # segment id of each kept line
    seg = torch.where(keep, seg, torch.full_like(seg, n))  # the dropped lines go to slot n
    mass = torch.zeros(r, n + 1, dtype=x.dtype, device=dev).scatter_add_(1, seg, xk)[:, :n]
    line = torch.arange(n, device=dev).expand(r, n)
    lo = torch.full((r, n + 1), n, dtype=torch.long, device=dev)
    lo = lo.scatter_reduce(1, seg, line, "amin")[:, :n]
    hi = torch.full((r, n + 1), -1, dtype=torch.long, device=dev)
    hi = hi.scatter_reduce(1, seg, line, "amax")[:, :n]
    kk = min(k, n)
    mv, order = mass.topk(kk, dim=-1)
    st, en = lo.gather(1, order), hi.gather(1, order)
    ok = (mv > 0) & (en >= st)
    st = torch.where(ok, st, torch.zeros_like(st))
    ln = torch.where(ok, en - st + 1, torch.ones_like(st))
    if kk < k:
        pad = k - kk
        st = torch.cat([st, st.new_zeros(r, pad)], 1)
        ln = torch.cat([ln, ln.new_ones(r, pad)], 1)
        ok = torch.cat([ok, ok.new_zeros(r, pad)], 1)
    return st, ln, ok


def project_simplex(v: torch.Tensor, mass: float = 1.0, iters: int = 64) -> torch.Tensor:
    """Euclidean projection of each row of ``v`` ``(R, n)`` onto ``{x >= 0, sum x = mass}``:
    ``(R, n)``. Michelot's algorithm: the threshold ``tau`` of ``x = max(v - tau, 0)`` is
    re-estimated from the entries above it until the active set stops changing (it only
    shrinks, so this ends in at most ``n`` steps; usually a handful), batched over rows."""
    # a lower bound of the threshold (the largest entry is active, and at most all are), so the
    # first active set is small for the sparse vectors of the spread fit
    tau = torch.maximum(
        v.amax(-1, keepdim=True) - mass, (v.sum(-1, keepdim=True) - mass) / v.shape[-1]
    )
    for _ in range(int(iters)):
        act = v > tau
        cnt = act.sum(-1, keepdim=True)
        new = ((v * act).sum(-1, keepdim=True) - mass) / cnt.clamp_min(1)
        if bool((new <= tau).all()):
            break
        tau = torch.maximum(tau, new)
    return (v - tau).clamp_min(0)


def solve_spread(
    z: torch.Tensor,
    dic: _Dictionary,
    x0: torch.Tensor,
    *,
    iters: int = 150,
    smooth: float = 0.0,
    lam: float = 0.0,
    simplex: bool = False,
    mask: torch.Tensor | None = None,
) -> torch.Tensor:
    """Non-negative fit over ALL lines of an axis: ``min 1/2 ||A x - z||^2 + smooth/2 ||D2 x||^2
    + lam sum(x), x >= 0`` by FISTA (projected accelerated gradient), warm-started at ``x0``.

    ``D2`` is the second difference along the monitor lines (adjacent lines are adjacent on the
    monitor, whatever their frequency and phase region), so ``smooth`` favours footprints that
    vary smoothly over the lines they cover; ``smooth`` and ``lam`` are in units of the mean
    diagonal of ``A^T A`` (about ``M / 2``). Shapes: ``z`` ``(R, M)``, ``x0`` ``(R, n)`` ->
    ``(R, n)``."""
    at = dic.atoms_t  # (n, M)
    scale = float(dic.gram.diagonal().mean())
    mu, lam_abs = float(smooth) * scale, float(lam) * scale
    lip = dic.lipschitz + 16.0 * mu
    step = 1.0 / lip
    corr = z @ at.T
    x = x0.clamp_min(0)
    y, t = x, 1.0

    def d4(v):  # D2^T D2 v, with the free ends of the line range
        d2 = v[:, 2:] - 2 * v[:, 1:-1] + v[:, :-2]
        out = torch.zeros_like(v)
        out[:, 2:] += d2
        out[:, 1:-1] -= 2 * d2
        out[:, :-2] += d2
        return out

    for _ in range(int(iters)):
        grad = (y @ at) @ at.T - corr + lam_abs
        if mu > 0:
            grad = grad + mu * d4(y)
        x_new = y - step * grad
        if mask is not None:
            x_new = torch.where(mask, x_new, torch.full_like(x_new, -1e30))
        x_new = project_simplex(x_new) if simplex else x_new.clamp_min(0)
        t_new = 0.5 * (1.0 + (1.0 + 4.0 * t * t) ** 0.5)
        y = x_new + ((t - 1.0) / t_new) * (x_new - x)
        x, t = x_new, t_new
    return x


def _box_lengths(n: int) -> list[int]:
    """Box lengths tried by :func:`best_box`: 1, 2, 3, 4, 6, 8, 12, 16, ... (two per octave) up
    to ``n`` lines."""
    out, k = [], 0
    while True:
        v = int(round(2 ** (k / 2))) if k > 1 else k + 1
        if v > n:
            return sorted(set(out))
        out.append(v)
        k += 1


def best_box(z: torch.Tensor, dic: _Dictionary) -> torch.Tensor:
    """The single box of adjacent lines, weight 1 spread evenly over it, that best explains
    each row of ``z`` ``(R, M)``: ``argmin ||z - a_box||^2`` over every first line and the
    lengths of :func:`_box_lengths` (two per octave). A box's correlation with ``z`` is a
    difference of the prefix sums of ``A^T z`` and its squared norm a 2-D difference of the
    Gram prefix sums (the same for every row), so the search costs one ``(R, n)`` pass per
    length. Returns its per-line weights ``(R, n)`` (on the simplex)."""
    n = dic.atoms_t.shape[0]
    r = z.shape[0]
    dev = z.device
    c = z @ dic.atoms_t.T
    cp = torch.cat([c.new_zeros(r, 1), c.cumsum(-1)], 1)  # (R, n + 1)
    gp = dic.gram_prefix
    best_e = torch.full((r,), float("inf"), dtype=z.dtype, device=dev)
    best_s = torch.zeros(r, dtype=torch.long, device=dev)
    best_l = torch.ones(r, dtype=torch.long, device=dev)
    for length in _box_lengths(n):
        s0 = torch.arange(n - length + 1, device=dev)
        s1 = s0 + length
        nrm = ((gp[s1, s1] - gp[s0, s1] - gp[s1, s0] + gp[s0, s0]) / length**2).to(z.dtype)
        e = nrm[None] - (2.0 / length) * (cp[:, length:] - cp[:, :-length])
        v, i = e.min(-1)
        take = v < best_e
        best_e = torch.where(take, v, best_e)
        best_s = torch.where(take, i, best_s)
        best_l = torch.where(take, torch.full_like(best_l, length), best_l)
    line = torch.arange(n, device=dev)
    inside = (line[None] >= best_s[:, None]) & (line[None] < (best_s + best_l)[:, None])
    return inside.to(z.dtype) / best_l[:, None].to(z.dtype)


def _trapezoid_shapes(n: int) -> list[tuple[int, int]]:
    """The trapezoids tried by :func:`best_trapezoid`: pairs ``(L1, L2)``, ``L1`` of
    :func:`_box_lengths` and ``L2`` in ``1, L1 / 4, L1 / 2, 3 L1 / 4, L1`` (rounded, distinct)
    with ``L1 + L2 - 1 <= n`` lines: ``L2 = 1`` is the box of ``L1`` lines, ``L2 = L1`` a
    triangle."""
    out = []
    for l1 in _box_lengths(n):
        for l2 in sorted(
            {1, max(1, round(l1 / 4)), max(1, round(l1 / 2)), max(1, round(3 * l1 / 4)), l1}
        ):
            if l1 + l2 - 1 <= n:
                out.append((l1, l2))
    return out


def _trapezoid_dense(
    s: torch.Tensor, l1: torch.Tensor, l2: torch.Tensor, n: int, dtype: torch.dtype
) -> torch.Tensor:
    """Per-line weights ``(R, n)`` of the trapezoids ``(s, L1, L2)`` ``(R,)``: the mean of the
    ``L2`` boxes of ``L1`` lines starting at ``s .. s + L2 - 1`` (weight 1 in all), by two
    running sums of a second-difference array."""
    r = s.shape[0]
    d = torch.zeros(r, n + 2, dtype=torch.float64, device=s.device)
    one = torch.ones(r, dtype=torch.float64, device=s.device)
    d.scatter_add_(1, s[:, None], one[:, None])
    d.scatter_add_(1, (s + l1)[:, None].clamp_max(n + 1), -one[:, None])
    d.scatter_add_(1, (s + l2)[:, None].clamp_max(n + 1), -one[:, None])
    d.scatter_add_(1, (s + l1 + l2)[:, None].clamp_max(n + 1), one[:, None])
    x = d.cumsum(-1).cumsum(-1)[:, :n]
    return (x / (l1 * l2).to(torch.float64)[:, None]).to(dtype)


def best_trapezoid(z: torch.Tensor, dic: _Dictionary, slope: bool = False) -> torch.Tensor:
    """The single trapezoid of adjacent lines, weight 1, that best explains each row of ``z``
    ``(R, M)``: ``argmin ||z - a_trap||^2`` over every first line and the shapes of
    :func:`_trapezoid_shapes`. A trapezoid is the mean of ``L2`` boxes of ``L1`` lines at
    consecutive first lines (the convolution of two boxes): the marginal, on one monitor axis,
    of a camera pixel's square mapped by a locally affine refraction onto the monitor (a
    parallelogram), so it holds the slanted rim streaks a single box cuts off. Its correlation
    with ``z`` is a difference of the second running sums of ``A^T z`` (float64); the squared
    norms of its atoms do not depend on ``z`` and are computed once per dictionary. Includes
    every box of :func:`best_box` (``L2 = 1``).

    ``slope``: each trapezoid may also tilt, ``x_l = t_l (1 + beta (l - centre))`` with the
    least-squares ``beta`` (closed form, clipped so that ``x >= 0``; the sum stays 1), for the
    light that thins out along a streak (the refraction's stretch grows towards grazing).

    Returns per-line weights ``(R, n)`` (on the simplex)."""
    n = dic.atoms_t.shape[0]
    r = z.shape[0]
    dev = z.device
    c = (z @ dic.atoms_t.T).double()
    z1 = c.new_zeros(r, 1)
    ccp = torch.cat([z1, z1, c.cumsum(-1).cumsum(-1)], 1)  # (R, n + 2): sum of cp[:i]
    if slope:
        lc = c * torch.arange(n, dtype=c.dtype, device=dev)[None]
        lcp = torch.cat([z1, z1, lc.cumsum(-1).cumsum(-1)], 1)
    best_e = torch.full((r,), float("inf"), dtype=torch.float64, device=dev)
    best_s = torch.zeros(r, dtype=torch.long, device=dev)
    best_1 = torch.ones(r, dtype=torch.long, device=dev)
    best_2 = torch.ones(r, dtype=torch.long, device=dev)
    best_b = torch.zeros(r, dtype=torch.float64, device=dev)
    for (l1, l2), (nrm, rr, rt) in zip(_trapezoid_shapes(n), dic.trapezoid_norms(), strict=True):
        k = n - l1 - l2 + 2  # first lines 0 .. k - 1
        m = float(l1 * l2)
        # sum_{j < L2} (cp[s + j + L1] - cp[s + j]) = ccp[s+L1+L2] - ccp[s+L1] - ccp[s+L2] + ccp[s]
        # (in place: these passes are the search's cost)
        u = ccp[:, l1 + l2 : l1 + l2 + k] - ccp[:, l1 : l1 + k]
        u.sub_(ccp[:, l2 : l2 + k]).add_(ccp[:, :k]).div_(m)
        e = torch.add(nrm[None], u, alpha=-2.0)
        half = (l1 + l2 - 2) / 2
        if slope and half > 0:
            g = lcp[:, l1 + l2 : l1 + l2 + k] - lcp[:, l1 : l1 + k]
            g.sub_(lcp[:, l2 : l2 + k]).add_(lcp[:, :k]).div_(m)
            centre = torch.arange(k, dtype=c.dtype, device=dev) + half
            g.addcmul_(centre[None], u, value=-1.0).sub_(rt[None])  # r . (z - t)
            beta = (g / rr.clamp_min(1e-30)[None]).clamp_(-1.0 / half, 1.0 / half)
            # e - 2 beta g + beta^2 rr = e - beta (2 g - beta rr)
            e.sub_(beta * g.mul_(2.0).addcmul_(beta, rr[None].expand_as(beta), value=-1.0))
        v, i = e.min(-1)
        take = v < best_e
        best_e = torch.where(take, v, best_e)
        best_s = torch.where(take, i, best_s)
        best_1 = torch.where(take, torch.full_like(best_1, l1), best_1)
        best_2 = torch.where(take, torch.full_like(best_2, l2), best_2)
        if slope and half > 0:
            best_b = torch.where(take, beta.gather(1, i[:, None])[:, 0], best_b)
        elif slope:
            best_b = torch.where(take, torch.zeros_like(best_b), best_b)
    x = _trapezoid_dense(best_s, best_1, best_2, n, torch.float64)
    if slope:
        centre = best_s.double() + (best_1 + best_2 - 2).double() / 2
        line = torch.arange(n, dtype=torch.float64, device=dev)
        x = (x * (1.0 + best_b[:, None] * (line[None] - centre[:, None]))).clamp_min(0)
        x = x / x.sum(-1, keepdim=True).clamp_min(1e-30)
    return x.to(z.dtype)


def _spread_start(z: torch.Tensor, dic: _Dictionary, init: str) -> torch.Tensor | None:
    """Where the spread fit of the rows ``z (R, M)`` starts, per-line weights ``(R, n)`` on
    the simplex: :func:`best_box` (``init="box"``) or :func:`best_trapezoid` (``"trapezoid"``,
    ``"sloped"`` with its tilt); ``None`` for ``"windows"`` (the caller's windowed solution,
    computed only then)."""
    if init == "box":
        return best_box(z, dic)
    if init in ("trapezoid", "sloped"):
        return best_trapezoid(z, dic, slope=init == "sloped")
    return None


_BOXED_STARTS = ("box", "trapezoid", "sloped")  # the starts of :func:`_spread_start`


def _spread_refit(
    z: torch.Tensor,
    st: torch.Tensor,
    w: torch.Tensor,
    energy: torch.Tensor,
    ln: torch.Tensor,
    dic: _Dictionary,
    *,
    ratio: float,
    iters: int,
    smooth: float,
    scale: torch.Tensor | None = None,
    group: int = 1,
    share: str = "none",
    init: str = "sloped",
    chunk: int = 4096,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, int]:
    """Replace the windowed solution of the high-residual pixels by the boxes that summarise a
    fit over all lines on the simplex (:func:`solve_spread`; each box carries the weight of its
    lines, no refit).

    A pixel is sent here when the residual RMS of one of its ``group`` channels (consecutive
    rows), times ``scale`` (its ``rho``: camera units, so that dim pixels with a noisier ``z``
    are not sent for their noise alone), exceeds ``ratio`` times the chunk's median. ``share``:
    ``"none"`` fits each channel on its own; ``"joint"`` fits one footprint to the channels'
    signals weighted by ``scale ** 2`` (their inverse noise variance) and gives it to every
    channel; ``"support"`` fits each channel on the lines of that joint footprint only. A pixel
    keeps its windowed fit where the new one does not lower its residual energy (with sharing:
    the sum over its channels, weighted by ``scale ** 2``; a joint footprint that does not fit
    the channels of a strongly dispersive object, say). ``init``: the fit starts from
    :func:`best_box` (``"box"``), :func:`best_trapezoid` (``"trapezoid"``; ``"sloped"``: with
    its linear tilt) or the windowed solution (``"windows"``); 50 iterations stop early, so the
    start is part of the prior (measured: docs/matting.md).
    Returns the updated slots and the number of pixel-channels replaced."""
    p, m = z.shape
    n = dic.atoms_t.shape[0]
    s = st.shape[1]
    g = max(1, int(group)) if p % max(1, int(group)) == 0 else 1
    sc = torch.ones(p, dtype=z.dtype, device=z.device) if scale is None else scale.to(z.dtype)
    rms = (energy.clamp_min(0) / max(m, 1)).sqrt() * sc
    lit = sc > 0
    limit = max(ratio * float(rms[lit].median()), SPREAD_FLOOR) if bool(lit.any()) else 0.0
    need = lit & (rms > limit)
    pix = torch.nonzero(need.reshape(-1, g).any(-1)).flatten()
    st, w, energy, ln = st.clone(), w.clone(), energy.clone(), ln.clone()
    line = torch.arange(n, device=z.device)
    replaced = 0
    for a in range(0, pix.numel(), max(1, chunk // g)):
        px = pix[a : a + max(1, chunk // g)]
        rows = (px[:, None] * g + torch.arange(g, device=z.device)[None]).reshape(-1)
        rows = rows[lit[rows]]
        if rows.numel() == 0:
            continue
        zr = z[rows]
        x0 = None
        if init not in _BOXED_STARTS:  # "windows": the windowed solution of these rows
            x0 = _dense_from_boxes(st[rows], ln[rows], w[rows], n)
            x0 = x0 / x0.sum(-1, keepdim=True).clamp_min(1e-12)
        if share in ("joint", "support") and g > 1:
            pid = torch.unique_consecutive(rows // g, return_inverse=True)[1]
            wt = sc[rows] ** 2
            num = torch.zeros(int(pid.max()) + 1, m, dtype=z.dtype, device=z.device)
            num.index_add_(0, pid, wt[:, None] * zr)
            den = torch.zeros(num.shape[0], dtype=z.dtype, device=z.device).index_add_(0, pid, wt)
            zj = num / den.clamp_min(1e-30)[:, None]
            xj0 = _spread_start(zj, dic, init)
            if xj0 is None:  # the pixel's channels' windowed solutions, weighted
                xj0 = torch.zeros(num.shape[0], n, dtype=z.dtype, device=z.device)
                xj0.index_add_(0, pid, wt[:, None] * x0)
                xj0 = xj0 / xj0.sum(-1, keepdim=True).clamp_min(1e-12)
            xj = solve_spread(zj, dic, xj0, iters=iters, smooth=smooth, simplex=True)
            if share == "joint":
                x = xj[pid]
            else:
                x = solve_spread(
                    zr, dic, xj[pid], iters=iters, smooth=smooth, simplex=True, mask=xj[pid] > 0
                )
        else:
            xs = _spread_start(zr, dic, init)
            x = solve_spread(
                zr, dic, x0 if xs is None else xs, iters=iters, smooth=smooth, simplex=True
            )
        bs, bl, ok = _boxes_from_dense(x, s, floor=0.0)
        inside = (line[None, None] >= bs[..., None]) & (line[None, None] < (bs + bl)[..., None])
        wn = ((inside & ok[..., None]).to(x.dtype) * x[:, None, :]).sum(-1)
        xb = _dense_from_boxes(bs, bl, wn, n)
        res = zr - xb @ dic.atoms_t
        en = (res * res).sum(-1)
        if share in ("joint", "support") and g > 1:
            # the pixel's channels together (camera units): the shared model against theirs
            pid = torch.unique_consecutive(rows // g, return_inverse=True)[1]
            wt2 = sc[rows] ** 2
            tot_new = torch.zeros(int(pid.max()) + 1, dtype=en.dtype, device=en.device)
            tot_old = torch.zeros_like(tot_new)
            tot_new.index_add_(0, pid, wt2 * en)
            tot_old.index_add_(0, pid, wt2 * energy[rows])
            take = (tot_new < tot_old)[pid]
        else:
            take = en < energy[rows]
        r = rows[take]
        st[r], ln[r], w[r], energy[r] = bs[take], bl[take], wn[take], en[take]
        replaced += int(take.sum())
    return st, w, energy, ln, replaced


def _chunks(p: int, chunk: int | None):
    step = p if not chunk else max(1, int(chunk))
    for a in range(0, p, step):
        yield a, min(p, a + step)


def _solve_in_chunks(
    z: torch.Tensor,
    dic: _Dictionary,
    top_k: int,
    chunk: int | None,
    progress: Callable[[int], None] | None,
    fit: Callable[[torch.Tensor, int, int], tuple],
) -> LineSolution:
    """The chunk loop of the solvers: ``fit(z[a:b], a, b)`` gives a chunk's ``(support, w,
    energy, length, window_energy)``, :func:`_finish` keeps its ``top_k`` slots; ``(P, M) ->``
    a :class:`LineSolution` over the ``P`` rows (bounded memory: one chunk at a time)."""
    parts = []
    for a, b in _chunks(z.shape[0], chunk):
        zc = z[a:b].contiguous()
        sup, w, e, ln, e_win = fit(zc, a, b)
        parts.append(_finish(sup, w, e, zc.shape[1], top_k, ln, e_win))
        if progress is not None:
            progress(b - a)
    return LineSolution.cat(parts)


def solve_greedy(
    z: torch.Tensor,
    code: LineCode,
    omega: torch.Tensor,
    *,
    width: int = DEFAULTS.width,
    groups: int = DEFAULTS.groups,
    top_k: int | None = DEFAULTS.top_k,
    accept: float = DEFAULTS.accept,
    min_mass: float = DEFAULTS.min_mass,
    max_width: int = DEFAULTS.max_width,
    slots: int = DEFAULTS.slots,
    spread: float = 0.0,
    spread_iters: int = DEFAULTS.spread_iters,
    spread_smooth: float = DEFAULTS.spread_smooth,
    spread_share: str = DEFAULTS.spread_share,
    spread_init: str = DEFAULTS.spread_init,
    scale: torch.Tensor | None = None,
    channels: int = 1,
    chunk: int | None = 16384,
    progress: Callable[[int], None] | None = None,
) -> LineSolution:
    """Greedy group-sparse recovery (DGS-like) of the line transport.

    Args:
        z: ``(P, M)`` normalised signals (module doc), one row per pixel-channel, columns in the
            order of ``omega``.
        code: the :class:`LineCode` of this axis.
        omega: ``(M,)`` long frame ids that were captured.
        width: lines per group window (adjacent contributing lines).
        groups: maximum number of windows per pixel (2 allows two separate contributing regions).
        top_k: lines kept per pixel (default ``width * groups``).
        accept: a further window is kept only if it lowers the residual energy by more than this
            many noise variances (estimated per pixel from the residual) ...
        min_mass: ... and carries at least this fraction of the pixel's total weight.
        max_width: a window whose pixel's residual stays high grows (doubling, while it lowers
            the residual energy by more than ``accept`` noise variances) up to this many lines,
            still as ``width`` boxes of adjacent lines (``LineSolution.length``); <= ``width``:
            no growth, every slot one line.
        slots: boxes per window once it has grown past ``width`` lines.
        spread: pixel-channels whose residual RMS stays above this multiple of the chunk's
            median are refitted over ALL lines (:func:`solve_spread`, warm-started from the
            windowed fit) and their slots replaced by the boxes that summarise it; 0 (the
            default): off. The criterion depends on the chunk's median, so a pixel's answer
            then depends on the others in its chunk.
        spread_share: ``"joint"``, ``"support"`` or ``"none"`` (:func:`_spread_refit`).
        spread_init: ``"sloped"`` (the best tilted trapezoid, :func:`best_trapezoid`),
            ``"trapezoid"`` (untilted), ``"box"`` (the best single box, :func:`best_box`) or
            ``"windows"``: where that fit starts (:func:`_spread_refit`).
        scale: ``(P,)`` the pixel-channels' ``rho`` (criterion in camera units, joint weights
            ``rho ** 2``; dark ones 0: never refitted); default all 1.
        channels: consecutive rows that are one pixel's colour channels (for the sharing).
        spread_iters, spread_smooth: iterations and second-difference weight of
            that fit (:func:`solve_spread`).
        chunk: pixel-channels per chunk (bounded memory); None = all at once.
        progress: called with the number of pixel-channels finished after each chunk.

    Returns:
        :class:`LineSolution` with ``K = top_k``.
    """
    _check_z(z, omega, code)
    omega = omega.to(z.device)
    dic = _Dictionary(code, omega, z.dtype)

    def fit(zc: torch.Tensor, a: int, b: int) -> tuple:
        corr = zc @ dic.atoms_t.T
        sup, w, e, ln = _refit_windows(
            zc, corr, dic, width, groups, accept, min_mass=min_mass, max_width=max_width,
            slots=slots,
        )  # fmt: skip
        del corr  # (chunk, n): not needed by the spread pass
        if spread <= 0:
            return sup, w, e, ln, None
        e_win = e
        sup, w, e, ln, _ = _spread_refit(
            zc, sup, w, e, ln, dic, ratio=spread, iters=spread_iters, smooth=spread_smooth,
            scale=None if scale is None else scale[a:b], group=channels, share=spread_share,
            init=spread_init,
        )  # fmt: skip
        return sup, w, e, ln, e_win

    return _solve_in_chunks(z, dic, int(top_k or width * groups), chunk, progress, fit)


class PartialDFT:
    """The partial-DFT dictionary ``A`` of one axis applied by FFT (never formed).

    ``forward(w) = A w`` maps line weights ``(P, n)`` to the captured frames ``(P, M)``;
    ``adjoint(r) = A^T r`` maps frame residuals ``(P, M)`` to line correlations ``(P, n)``.
    Both cost one real FFT of length ``N`` per row.
    """

    def __init__(self, code: LineCode, omega: torch.Tensor, dtype=torch.float32, device=None):
        check_shape(omega, "M", "omega")
        self.code = code
        self.n_period = int(code.period)
        self.omega = omega.to(device=device, dtype=torch.long)
        self.freq = code.frequency(device)
        ph = code.phase(torch.float64, device)
        cdtype = torch.complex128 if dtype == torch.float64 else torch.complex64
        self.rot = torch.polar(torch.ones_like(ph), ph).to(cdtype)  # e^{i phi_l}, (n,)
        self.dtype = dtype
        self.n_bins = self.n_period // 2 + 1

    def forward(self, w: torch.Tensor) -> torch.Tensor:
        """``(P, n) -> (P, M)``: ``z(t) = sum_l w_l cos(2 pi f_l t / N + phi_l)`` at ``t`` in Omega."""
        spec = torch.zeros(w.shape[0], self.n_bins, dtype=self.rot.dtype, device=w.device)
        spec.index_add_(1, self.freq, w.to(self.rot.dtype) * self.rot)
        # irfft(X) = (1/N) (X_0 + 2 Re sum_{f>0} X_f e^{2 pi i f t / N}), no Nyquist bin used
        full = torch.fft.irfft(spec, n=self.n_period, dim=-1) * (self.n_period / 2.0)
        return full[:, self.omega].to(w.dtype)

    def adjoint(self, r: torch.Tensor) -> torch.Tensor:
        """``(P, M) -> (P, n)``: ``c_l = Re(Z[f_l] e^{-i phi_l})``, ``Z = FFT`` of zero-filled ``r``."""
        full = torch.zeros(r.shape[0], self.n_period, dtype=r.dtype, device=r.device)
        full[:, self.omega] = r
        spec = torch.fft.rfft(full, dim=-1)
        return (spec[:, self.freq] * self.rot.conj()).real.to(r.dtype)

    def lipschitz(self, iters: int = 30, seed: int = 0) -> float:
        """Largest eigenvalue of ``A^T A`` by power iteration (seeded)."""
        g = torch.Generator(device="cpu").manual_seed(seed)
        v = torch.randn(1, self.code.n, generator=g, dtype=torch.float64).to(
            self.rot.device, self.dtype
        )
        lam = 1.0
        for _ in range(iters):
            u = self.adjoint(self.forward(v))
            lam = float(u.norm())
            v = u / max(lam, 1e-30)
        return lam * 1.05


def solve_fista(
    z: torch.Tensor,
    code: LineCode,
    omega: torch.Tensor,
    *,
    lam: float = DEFAULTS.lam,
    iters: int = DEFAULTS.iters,
    width: int = DEFAULTS.width,
    groups: int = DEFAULTS.groups,
    top_k: int | None = DEFAULTS.top_k,
    accept: float = DEFAULTS.accept,
    min_mass: float = DEFAULTS.min_mass,
    max_width: int = DEFAULTS.max_width,
    slots: int = DEFAULTS.slots,
    chunk: int | None = 8192,
    progress: Callable[[int], None] | None = None,
) -> LineSolution:
    """L1 recovery by FISTA with the FFT partial-DFT operator, then a windowed debiasing refit.

    Solves ``min_w 1/2 ||A w - z||^2 + lam_p ||w||_1`` s.t. ``w >= 0`` per pixel-channel, with
    ``lam_p = lam * max_l (A^T z)_l`` (scale-free), by FISTA; the L1 solution's mass picks the
    group windows (as in :func:`solve_greedy`) and a non-negative least-squares refit on them
    removes the L1 shrinkage bias.

    Args:
        z: ``(P, M)`` normalised signals.
        code, omega: the axis code and ``(M,)`` captured frame ids.
        lam: relative L1 weight.
        iters: FISTA iterations.
        width, groups, top_k, accept, min_mass, max_width, slots: as in :func:`solve_greedy`.
        chunk: pixel-channels per chunk; progress: called with the count finished per chunk.

    Returns:
        :class:`LineSolution`.
    """
    _check_z(z, omega, code)
    omega = omega.to(z.device)
    op = PartialDFT(code, omega, z.dtype, z.device)
    step = 1.0 / op.lipschitz()
    dic = _Dictionary(code, omega, z.dtype)

    def fit(zc: torch.Tensor, a: int, b: int) -> tuple:
        corr = op.adjoint(zc)
        thr = (lam * corr.amax(-1, keepdim=True).clamp_min(0)) * step
        x = torch.zeros_like(corr)
        y, t = x, 1.0
        for _ in range(int(iters)):
            grad = op.adjoint(op.forward(y)) - corr
            x_new = (y - step * grad - thr).clamp_min(0)
            t_new = 0.5 * (1.0 + (1.0 + 4.0 * t * t) ** 0.5)
            y = x_new + ((t - 1.0) / t_new) * (x_new - x)
            x, t = x_new, t_new
        sup, w, e, ln = _refit_windows(
            zc, corr, dic, width, groups, accept, seed_score=x, min_mass=min_mass,
            max_width=max_width, slots=slots,
        )  # fmt: skip
        return sup, w, e, ln, None

    return _solve_in_chunks(z, dic, int(top_k or width * groups), chunk, progress, fit)


SOLVERS = {"cs": solve_greedy, "greedy": solve_greedy, "dgs": solve_greedy, "fista": solve_fista}

__all__ = [
    "LineSolution",
    "nnls_small",
    "solve_greedy",
    "solve_fista",
    "solve_spread",
    "best_box",
    "best_trapezoid",
    "project_simplex",
    "PartialDFT",
    "SOLVERS",
]
