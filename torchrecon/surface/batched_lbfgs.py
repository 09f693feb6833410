"""A batched L-BFGS: ``B`` independent problems minimised in one set of tensor ops.

:func:`batched_lbfgs` minimises ``B`` energies ``E_b(x_b)`` whose parameters share one layout
(tensors with a leading batch dimension ``B``) and whose energy function returns all ``B``
energies at once, ``E (B,)`` (the problems do not interact: the gradient of ``sum_b E_b`` in
problem ``b``'s parameters is problem ``b``'s own). Every problem keeps its own curvature
history (a ring of ``history_size`` pairs ``(s, y)`` with its own head and count), its own
two-loop recursion (the dot products batched over the problems, ``(B, n) -> (B,)``), its own
strong-Wolfe line search and its own stop, so what a problem reaches does not depend on the
other problems of the batch (to float rounding).

What it reproduces: ``torch.optim.LBFGS(max_iter=1, line_search_fn="strong_wolfe")`` driven one
step per call with a relative stop (:func:`torchrecon.optim.minimize` with ``tol`` /
``patience``), per problem: the same first step ``min(1, 1 / |g|_1)``, the same history update
(``y.s > 1e-10``), the same ``H_diag = y.s / y.y`` and the same strong-Wolfe bracketing and zoom
(``c1 = 1e-4``, ``c2 = 0.9``, cubic interpolation; ported from torch's ``_strong_wolfe``, which
takes one problem and one vector, as a generator that yields its trial steps so ``B`` searches
run in lock step on one batched evaluation). What it does not: torch's step re-evaluates the
energy at the point the previous line search accepted (one evaluation per step spent on a value
and a gradient the line search already had); here the accepted evaluation is kept, so a step
costs its line search's evaluations only (``max_ls`` of them at most; torch's ``max_eval``
counts the re-evaluation, so ``max_eval = max_ls + 1`` is the same budget). With ``select``, an
evaluation computes only the problems it needs (those whose line search waits on a trial): a
problem whose search has ended, or that has stopped, is dropped from the evaluated batch (the
caller gathers the rows asked for and the results are scattered back), so ``B`` problems cost
about the sum of their own evaluations rather than ``B`` times the slowest's. Why hand-written:
``torch.optim.LBFGS`` takes one flattened vector, so its dot products would mix the problems,
and its line search returns one step for all.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Generator, Sequence
from dataclasses import dataclass

import torch

from torchrecon.errors import ShapeError

# torch.optim.LBFGS's defaults
_TOL_GRAD = 1e-7
_TOL_CHANGE = 1e-9


def _cubic(
    x1: float, f1: float, g1: float, x2: float, f2: float, g2: float,
    bounds: tuple[float, float] | None = None,
) -> float:  # fmt: skip
    """The minimiser of the cubic through two points with values and slopes, clipped to
    ``bounds`` (torch's ``_cubic_interpolate``, on floats)."""
    lo, hi = bounds if bounds is not None else ((x1, x2) if x1 <= x2 else (x2, x1))
    d1 = g1 + g2 - 3 * (f1 - f2) / (x1 - x2)
    d2s = d1 * d1 - g1 * g2
    if d2s >= 0:
        d2 = math.sqrt(d2s)
        if x1 <= x2:
            m = x2 - (x2 - x1) * ((g2 + d2 - d1) / (g2 - g1 + 2 * d2))
        else:
            m = x1 - (x1 - x2) * ((g1 + d2 - d1) / (g1 - g2 + 2 * d2))
        return min(max(m, lo), hi)
    return (lo + hi) / 2.0


def _wolfe(
    t: float, f: float, gtd: float, d_norm: float, max_ls: int, c1: float = 1e-4, c2: float = 0.9
) -> Generator[float, tuple[float, float, int], tuple[float, float, int, int]]:
    """torch's strong-Wolfe line search for one problem as a generator: it yields a trial step
    ``t`` and is sent ``(f_new, gtd_new, k)`` (the energy, the slope along the direction, an id
    of the evaluation whose gradient it may return; ``-1`` is the start's). Returns
    ``(f, t, k, evals)`` of the point it accepts."""
    f_new, gtd_new, k_new = yield t
    evals = 1
    t_prev, f_prev, k_prev, gtd_prev = 0.0, f, -1, gtd
    done = False
    it = 0
    br: list[float] = []
    br_f: list[float] = []
    br_k: list[int] = []
    br_gtd: list[float] = []
    while it < max_ls:
        no_decrease = f_new > (f + c1 * t * gtd) or (it > 1 and f_new >= f_prev)
        if not no_decrease and abs(gtd_new) <= -c2 * gtd:
            br, br_f, br_k = [t], [f_new], [k_new]
            done = True
            break
        if no_decrease or gtd_new >= 0:
            br, br_f, br_k, br_gtd = (
                [t_prev, t],
                [f_prev, f_new],
                [k_prev, k_new],
                [gtd_prev, gtd_new],
            )
            break
        tmp = t
        t = _cubic(t_prev, f_prev, gtd_prev, t, f_new, gtd_new, (t + 0.01 * (t - t_prev), t * 10))
        t_prev, f_prev, k_prev, gtd_prev = tmp, f_new, k_new, gtd_new
        f_new, gtd_new, k_new = yield t
        evals += 1
        it += 1
    if it == max_ls:
        br, br_f, br_k = [0.0, t], [f, f_new], [-1, k_new]
        br_gtd = [gtd, gtd_new]
    insuf = False
    low, high = (0, 1) if br_f[0] <= br_f[-1] else (1, 0)
    while not done and it < max_ls:
        if abs(br[1] - br[0]) * d_norm < _TOL_CHANGE:
            break
        t = _cubic(br[0], br_f[0], br_gtd[0], br[1], br_f[1], br_gtd[1])
        eps = 0.1 * (max(br) - min(br))
        if min(max(br) - t, t - min(br)) < eps:
            if insuf or t >= max(br) or t <= min(br):
                t = max(br) - eps if abs(t - max(br)) < abs(t - min(br)) else min(br) + eps
                insuf = False
            else:
                insuf = True
        else:
            insuf = False
        f_new, gtd_new, k_new = yield t
        evals += 1
        it += 1
        if f_new > (f + c1 * t * gtd) or f_new >= br_f[low]:
            br[high], br_f[high], br_k[high], br_gtd[high] = t, f_new, k_new, gtd_new
            low, high = (0, 1) if br_f[0] <= br_f[1] else (1, 0)
        else:
            if abs(gtd_new) <= -c2 * gtd:
                done = True
            elif gtd_new * (br[high] - br[low]) >= 0:
                br[high], br_f[high], br_k[high], br_gtd[high] = (
                    br[low], br_f[low], br_k[low], br_gtd[low]
                )  # fmt: skip
            br[low], br_f[low], br_k[low], br_gtd[low] = t, f_new, k_new, gtd_new
    return br_f[low], br[low], br_k[low], evals


@dataclass
class BatchedLBFGSResult:
    """What :func:`batched_lbfgs` reached, per problem: ``energy (B,)`` at the final
    parameters, ``steps (B,)`` steps taken, ``evaluations`` batched energy evaluations in all,
    ``stopped`` per problem why it ended (``"done"``, ``"converged"``, ``"gradient"``,
    ``"no_descent"``, ``"non_finite"``), ``problem_evaluations`` the problems evaluated, summed
    over the evaluations (``B`` per evaluation without ``select``)."""

    energy: torch.Tensor
    steps: torch.Tensor
    evaluations: int
    stopped: list[str]
    problem_evaluations: int = 0


def batched_lbfgs(
    energy: Callable[[], torch.Tensor],
    params: Sequence[torch.Tensor],
    steps: int,
    history_size: int = 20,
    max_ls: int = 5,
    tol: float | None = None,
    patience: int = 3,
    lr: float = 1.0,
    bad_value: float = 1e3,
    on_accept: Callable[[], None] | None = None,
    select: Callable[[torch.Tensor], None] | None = None,
) -> BatchedLBFGSResult:
    """Minimise ``B`` independent energies by L-BFGS, every problem on its own (see the module
    doc).

    Args:
        energy: ``() -> E (B,)``, differentiable in ``params``; problem ``b``'s energy may
            depend on problem ``b``'s slices ``p[b]`` only.
        params: leaf tensors with ``requires_grad``, each ``(B, ...)``; updated in place.
        steps: at most this many steps per problem.
        history_size: curvature pairs per problem.
        max_ls: energy evaluations per line search.
        tol, patience: with ``tol``, a problem stops once its energy has not fallen below
            ``(1 - tol)`` times its best for ``patience`` steps in a row (the energy at the
            point each step accepted; :func:`torchrecon.optim.minimize` reads the energy of
            torch's last evaluation of the step, the same point unless the line search ended
            on a rejected trial).
        lr: the trial step (torch's ``lr``).
        bad_value: a non-finite evaluation of problem ``b`` is given the energy
            ``bad_value * max(1, |E_b|)`` of its start energy ``E_b`` (its gradient 0), so a
            line search rejects it whatever the energy's scale; a problem whose start is not
            finite stops at once.
        on_accept: called after every step with ``params`` set to the accepted points (e.g.
            to refresh a cache the energy keeps, as torch's re-evaluation would).
        select: with it, each evaluation computes only the problems it needs: before an
            evaluation whose problems differ from the previous evaluation's, ``select(idx)`` is
            called with their indices ``idx (A,)`` (ascending, long, on the parameters'
            device), after which ``energy()`` must return ``(A,)`` energies of those problems,
            computed from the rows ``p[idx]`` of ``params`` only. Without it every evaluation
            computes all ``B`` problems (a problem not searching is evaluated at its own point
            and ignored).

    Returns:
        a :class:`BatchedLBFGSResult`.
    """
    ps = list(params)
    if not ps:
        raise ShapeError("params: expected at least one tensor, found none")
    B = int(ps[0].shape[0])
    for p in ps:
        if not (p.is_leaf and p.requires_grad) or p.ndim < 1 or int(p.shape[0]) != B:
            raise ShapeError(
                f"params: expected leaf tensors with requires_grad and a leading batch of {B}, "
                f"found shape {tuple(p.shape)}"
            )
    if int(steps) < 0 or int(history_size) < 1 or int(max_ls) < 1:
        raise ShapeError(
            f"batched_lbfgs: expected steps >= 0, history_size >= 1, max_ls >= 1, found "
            f"{steps}, {history_size}, {max_ls}"
        )
    sizes = [p[0].numel() for p in ps]

    def flat() -> torch.Tensor:
        return torch.cat([p.detach().reshape(B, -1) for p in ps], 1)

    def put(x: torch.Tensor) -> None:
        with torch.no_grad():
            for p, part in zip(ps, torch.split(x, sizes, 1), strict=True):
                p.copy_(part.reshape(p.shape))

    evals = 0
    prob_evals = 0
    bad: torch.Tensor | None = None  # (B,) the value of a non-finite evaluation
    dev = ps[0].device
    everyone = list(range(B))
    chosen: list[int] | None = None  # the problems the last select() asked for

    def evaluate(
        x: torch.Tensor, which: list[int] | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Energies ``(B,)`` and gradients ``(B, n)`` at ``x``: with ``select``, of the
        problems ``which`` only (the other rows 0)."""
        nonlocal evals, prob_evals, chosen
        evals += 1
        put(x)
        for p in ps:
            p.grad = None
        rows = everyone if select is None or which is None else sorted(which)
        idx = None
        if select is not None:
            if rows != chosen:
                select(torch.tensor(rows, dtype=torch.long, device=dev))
                chosen = rows
            idx = None if len(rows) == B else torch.tensor(rows, dtype=torch.long, device=dev)
        prob_evals += len(rows)
        with torch.enable_grad():
            E = energy()
            if E.shape != (len(rows),):
                raise ShapeError(
                    f"energy: expected ({len(rows)},) energies, found {tuple(E.shape)}"
                )
            ok = torch.isfinite(E)
            gs = torch.autograd.grad(
                torch.where(ok, E, torch.zeros_like(E)).sum(), ps, allow_unused=True
            )
        g = torch.cat(
            [torch.zeros_like(p).reshape(B, -1) if gi is None else gi.reshape(B, -1)
             for p, gi in zip(ps, gs, strict=True)], 1,
        ).nan_to_num_(0.0, 0.0, 0.0)  # fmt: skip
        if idx is not None:  # scatter the evaluated problems back
            E_full = torch.zeros(B, dtype=E.dtype, device=E.device)
            ok_full = torch.ones(B, dtype=torch.bool, device=E.device)
            E_full[idx], ok_full[idx] = E.detach(), ok
            E, ok = E_full, ok_full
        g = torch.where(ok[:, None], g, torch.zeros_like(g))
        f = E.detach() if bad is None else torch.where(ok, E.detach(), bad)
        return f, g

    x = flat()
    f, g = evaluate(x)
    start_ok = torch.isfinite(f)
    bad = float(bad_value) * torch.where(start_ok, f.abs(), torch.ones_like(f)).clamp_min(1.0)
    f = torch.where(start_ok, f, bad)
    bad_list = bad.tolist()
    n = x.shape[1]
    m = int(history_size)
    S = torch.zeros(B, m, n, dtype=x.dtype, device=x.device)
    Y = torch.zeros_like(S)
    rho = torch.zeros(B, m, dtype=x.dtype, device=x.device)
    head = torch.zeros(B, dtype=torch.long, device=x.device)
    count = torch.zeros(B, dtype=torch.long, device=x.device)
    H_diag = torch.ones(B, dtype=x.dtype, device=x.device)
    ar = torch.arange(B, device=x.device)
    stopped = ["done"] * B
    active = [True] * B
    f_list = f.tolist()
    for b, ok_b in enumerate(start_ok.tolist()):
        if not ok_b:
            active[b], stopped[b] = False, "non_finite"
    best = [math.inf] * B
    since = [0] * B
    taken = [0] * B
    d_prev: torch.Tensor | None = None
    t_prev = torch.zeros(B, dtype=x.dtype, device=x.device)
    g_prev = g
    for k in range(int(steps)):
        gmax = g.abs().amax(1).tolist()
        for b in range(B):
            if active[b] and gmax[b] <= _TOL_GRAD:
                active[b], stopped[b] = False, "gradient"
        if not any(active):
            break
        act = torch.tensor(active, device=x.device)
        if k == 0:
            d = -g
            t0 = (torch.clamp(1.0 / g.abs().sum(1), max=1.0) * lr).tolist()
        else:
            assert d_prev is not None
            y = g - g_prev
            s = d_prev * t_prev[:, None]
            ys = (y * s).sum(1)
            yy = (y * y).sum(1)
            upd = act & (ys > 1e-10)
            if bool(upd.any()):
                u = upd.nonzero().squeeze(1)
                S[u, head[u]] = s[u]
                Y[u, head[u]] = y[u]
                rho[u, head[u]] = 1.0 / ys[u]
                H_diag[u] = ys[u] / yy[u]
                head[u] = (head[u] + 1) % m
                count[u] = torch.clamp(count[u] + 1, max=m)
            q = -g
            al = []
            for i in range(m):  # newest to oldest, per problem
                j = (head - 1 - i) % m
                valid = (i < count).to(x.dtype)
                a_i = (S[ar, j] * q).sum(1) * rho[ar, j] * valid
                q = q - a_i[:, None] * Y[ar, j]
                al.append(a_i)
            r = q * H_diag[:, None]
            for i in range(m - 1, -1, -1):  # oldest to newest
                j = (head - 1 - i) % m
                valid = (i < count).to(x.dtype)
                be = (Y[ar, j] * r).sum(1) * rho[ar, j] * valid
                r = r + ((al[i] - be) * valid)[:, None] * S[ar, j]
            d = r
            t0 = [float(lr)] * B
        gtd = (g * d).sum(1).tolist()
        d_norm = d.abs().amax(1).tolist()
        f_list = f.tolist()
        searches: dict[int, Generator] = {}
        trial: dict[int, float] = {}
        for b in range(B):
            if not active[b]:
                continue
            if gtd[b] > -_TOL_CHANGE:
                active[b], stopped[b] = False, "no_descent"
                continue
            gen = _wolfe(t0[b], f_list[b], gtd[b], d_norm[b], int(max_ls))
            searches[b] = gen
            trial[b] = next(gen)
        if not searches:
            break
        kept: list[tuple[torch.Tensor, torch.Tensor]] = []
        result: dict[int, tuple[float, float, int]] = {}
        while trial:
            tt = torch.zeros(B, dtype=x.dtype, device=x.device)
            for b, tb in trial.items():
                tt[b] = tb
            f_new, g_new = evaluate(x + tt[:, None] * d, list(trial))
            kept.append((f_new, g_new))
            gtd_new = (g_new * d).sum(1).tolist()
            fn = f_new.tolist()
            nxt: dict[int, float] = {}
            for b in trial:
                try:
                    nxt[b] = searches[b].send((fn[b], gtd_new[b], len(kept) - 1))
                except StopIteration as stop:
                    result[b] = stop.value[:3]
            trial = nxt
        t_acc = torch.zeros(B, dtype=x.dtype, device=x.device)
        g_next, f_next = g.clone(), f.clone()
        for b, (fb, tb, kb) in result.items():
            if not fb < bad_list[b]:  # the search found no finite point: stay
                continue
            t_acc[b] = tb
            if kb >= 0:
                g_next[b] = kept[kb][1][b]
                f_next[b] = kept[kb][0][b]
            taken[b] += 1
        g_prev, d_prev, t_prev = g, d, t_acc
        x = x + t_acc[:, None] * d
        if on_accept is not None:
            put(x)
            with torch.no_grad():
                on_accept()
        f, g = f_next, g_next
        f_list = f.tolist()
        for b in result:
            e = f_list[b]
            if not result[b][0] < bad_list[b]:
                active[b], stopped[b] = False, "non_finite"
                continue
            if tol is not None:
                if e < (1.0 - tol) * best[b]:
                    best[b], since[b] = e, 0
                else:
                    since[b] += 1
                    if since[b] >= int(patience):
                        active[b], stopped[b] = False, "converged"
    put(x)
    for p in ps:
        p.grad = None
    return BatchedLBFGSResult(
        energy=f,
        steps=torch.tensor(taken, device=x.device),
        evaluations=evals,
        stopped=stopped,
        problem_evaluations=prob_evals,
    )


__all__ = ["batched_lbfgs", "BatchedLBFGSResult"]
