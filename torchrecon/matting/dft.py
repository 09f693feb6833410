"""The full-sampling baseline: every frame of a period, one FFT, peak and phase picking.

With all ``N`` frames ``t = 0..N-1`` of an axis captured, the normalised signal (see
:mod:`torchrecon.matting.solvers`) ``z(t) = sum_l w_l cos(2 pi f_l t / N + phi_l)`` has the
DFT ``Z[f] = (N / 2) X[f]`` for ``0 < f < N / 2`` with the complex amplitude

    ``X[f] = sum_{l : f_l = f} w_l e^{i phi_l}``.

Each bin is split over the phase regions: with ``k = 1`` the weight is ``Re X``; with ``k = 2``
(phases 0 and pi) the sign of ``Re X`` picks the region; with ``k >= 3`` ``X`` is decomposed on
the two region phases that bracket its argument, ``X = a e^{i phi_p} + b e^{i phi_{p+1}}`` with
``a, b >= 0`` (exact when one region, or two neighbouring regions, contribute at ``f``). Then the
windows of adjacent lines carrying the most weight are kept (peak picking, as the CS solvers do),
clamped at 0 and normalised to sum 1. On noiseless data whose transport lies in such windows the
result is exact (the atoms of a full period are orthogonal, so no refit is needed).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch

from torchrecon.errors import ShapeError
from torchrecon.matting.patterns import LineCode
from torchrecon.matting.solvers import LineSolution, _finish, _window_starts
from torchrecon.shape_check import check_shape


def dft_line_weights(z: torch.Tensor, code: LineCode) -> torch.Tensor:
    """Dense line weights of every pixel from a full period: ``(P, N) -> (P, n)``.

    Args:
        z: ``(P, N)`` normalised signals, column ``t`` = frame ``t`` of the period.
        code: the axis :class:`LineCode`.

    Returns:
        ``(P, n)`` weights (may be negative from noise; not normalised).
    """
    check_shape(z, "P N", "z", dims={"N": int(code.period)})
    n_per, m, k = int(code.period), code.lines_per_region, int(code.regions)
    spec = torch.fft.rfft(z, dim=-1)[:, 1 : m + 1] * (2.0 / n_per)  # X[f], f = 1..m, (P, m)
    p = z.shape[0]
    if k == 1:
        per = spec.real[:, None, :]
    elif k == 2:
        re = spec.real
        per = torch.stack([re.clamp_min(0), (-re).clamp_min(0)], 1)
    else:
        step = 2 * math.pi / k
        theta = torch.remainder(torch.angle(spec), 2 * math.pi)
        lo = torch.floor(theta / step).long().clamp(0, k - 1)  # region below the argument
        phi_lo = lo.to(z.dtype) * step
        # X = a e^{i phi_lo} + b e^{i (phi_lo + step)}: rotate by -phi_lo and solve the 2x2
        rot = spec * torch.polar(torch.ones_like(phi_lo), -phi_lo)
        b = rot.imag / math.sin(step)
        a = rot.real - b * math.cos(step)
        per = torch.zeros(p, k, m, dtype=z.dtype, device=z.device)
        per.scatter_(1, lo[:, None, :], a.clamp_min(0)[:, None, :])
        per.scatter_add_(1, ((lo + 1) % k)[:, None, :], b.clamp_min(0)[:, None, :])
    return per.reshape(p, k * m)[:, : code.n]


def solve_dft(
    z: torch.Tensor,
    code: LineCode,
    *,
    width: int = 5,
    groups: int = 2,
    top_k: int | None = None,
    min_mass: float = 0.05,
    chunk: int | None = 16384,
    progress: Callable[[int], None] | None = None,
) -> LineSolution:
    """Full-sampling frequency environment matting (the PG 2004 baseline) for one axis.

    Args:
        z: ``(P, N)`` normalised signals of every frame ``t = 0..N-1`` of the period.
        code: the axis :class:`LineCode`.
        width: lines per kept window; groups: at most this many windows per pixel.
        top_k: lines kept per pixel (default ``width * groups``).
        min_mass: a further window is kept only with at least this fraction of the weight.
        chunk: pixel-channels per chunk; progress: called with the count finished per chunk.

    Returns:
        :class:`LineSolution` (residual: RMS of ``z - A w`` over the period).
    """
    check_shape(z, "P N", "z")
    if z.shape[1] != int(code.period):
        raise ShapeError(
            f"solve_dft: expected all {code.period} frames of the period, found {z.shape[1]}"
        )
    n = code.n
    width = min(int(width), n)
    top_k = int(top_k or width * groups)
    offs = torch.arange(width, device=z.device)
    t = torch.arange(code.period, device=z.device)
    atoms_t = code.atoms(t, z.dtype).T.contiguous()  # (n, N)
    parts = []
    step = z.shape[0] if not chunk else int(chunk)
    for a0 in range(0, z.shape[0], step):
        zc = z[a0 : a0 + step].contiguous()
        dense = dft_line_weights(zc, code).clamp_min(0)
        score = dense.clone()
        sup_list, w_list = [], []
        total = dense.sum(-1).clamp_min(1e-12)
        for g in range(int(groups)):
            start = _window_starts(score, width)
            idx = start[:, None] + offs[None, :]
            w = score.gather(1, idx)  # what earlier windows left (no line counted twice)
            if g > 0:
                w = w * (w.sum(-1, keepdim=True) >= min_mass * total[:, None]).to(w.dtype)
            score.scatter_(1, idx, 0.0)
            sup_list.append(idx)
            w_list.append(w)
        sup, w = torch.cat(sup_list, 1), torch.cat(w_list, 1)
        recon = torch.einsum("ps,psm->pm", w, atoms_t[sup])
        energy = ((zc - recon) ** 2).sum(-1)
        parts.append(_finish(sup, w, energy, zc.shape[1], top_k))
        if progress is not None:
            progress(zc.shape[0])
    return LineSolution.cat(parts)


__all__ = ["dft_line_weights", "solve_dft"]
