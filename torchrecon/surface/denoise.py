"""Denoising of per-pixel ray fields by masked local polynomial regression.

Measured screen points carry independent per-pixel noise, while the fields they define (where
each pixel's incident ray meets the monitor, and its direction) vary smoothly over a smooth
surface. Noise in the incident rays does not just scatter the reconstruction: the PNC energy
prefers longer inner segments when the rays are noisy (a longer segment turns a position error
into a smaller direction error), so noise *biases* the object thicker, by an amount that grows
with the noise variance. Fitting a low-order polynomial to each pixel's neighbourhood (only
valid neighbours count) before the optimisation reduces the noise variance by about
``window**2 / n_basis`` and the bias with it, at the cost of the field's higher-order terms
(which a quadratic keeps small wherever the surface is smooth on the window's scale).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from torchrecon.errors import ShapeError
from torchrecon.shape_check import check_shape


def _basis(window: int, degree: int, dtype, device) -> torch.Tensor:
    """``(window**2, n_basis)`` monomials of the window offsets ``(dy, dx)`` (scaled to [-1, 1])."""
    r = window // 2
    o = torch.arange(-r, r + 1, dtype=dtype, device=device) / max(r, 1)
    dy, dx = torch.meshgrid(o, o, indexing="ij")
    dy, dx = dy.reshape(-1), dx.reshape(-1)
    cols = [torch.ones_like(dx)]
    if degree >= 1:
        cols += [dx, dy]
    if degree >= 2:
        cols += [dx * dx, dx * dy, dy * dy]
    return torch.stack(cols, -1)


def local_polynomial_fit(
    field: torch.Tensor,
    mask: torch.Tensor,
    window: int = 5,
    degree: int = 2,
    min_valid: int | None = None,
    gate: float | None = 2.0,
    rows_per_chunk: int = 64,
) -> torch.Tensor:
    """Masked local polynomial regression of a field, evaluated at every pixel's centre.

    For each pixel, the least-squares polynomial of total degree ``degree`` over the valid
    pixels of its ``window x window`` neighbourhood; its value at the centre replaces the pixel.
    Pixels outside ``mask``, or with fewer than ``min_valid`` valid neighbours, are returned
    unchanged (so is every pixel where the fit is singular). With ``gate``, so is every pixel
    whose fit residual (RMS over its neighbourhood, per degree of freedom) exceeds ``gate``
    times the median over all fitted pixels: there the polynomial does not describe the field
    (near a silhouette, where the rays turn fast), and the raw value is the better estimate.

    Args:
        field: ``(H, W, C)`` floating.
        mask: ``(H, W)`` bool, the pixels whose values are data.
        window: odd neighbourhood size (>= 3).
        degree: 0 (local mean), 1 (plane) or 2 (quadric).
        min_valid: fewest valid neighbours for a fit (default ``2 * n_basis``).
        gate: residual gate (see above); None replaces every fitted pixel.
        rows_per_chunk: image rows per step (bounded memory: about
            ``rows_per_chunk * W * window**2 * (C + n_basis)`` numbers).

    Returns:
        ``(H, W, C)`` in ``field``'s dtype and device. Differentiable in ``field``.
    """
    dims = check_shape(field, "H W C", "field")
    check_shape(mask, "H W", "mask", dims={"H": dims["H"], "W": dims["W"]})
    if window < 3 or window % 2 == 0:
        raise ShapeError(f"window: expected an odd size >= 3, found {window}")
    if degree not in (0, 1, 2):
        raise ShapeError(f"degree: expected 0, 1 or 2, found {degree}")
    H, W, C = field.shape
    dt, dev = field.dtype, field.device
    A = _basis(window, degree, dt, dev)  # (K, b)
    nb = A.shape[1]
    need = 2 * nb if min_valid is None else int(min_valid)
    r = window // 2
    m = mask.to(torch.bool)
    f = torch.where(m[..., None], field, torch.zeros_like(field))
    # (1, C + 1, H + 2r, W + 2r): the values and the weights, zero-padded (padding = invalid)
    stack = torch.cat([f, m[..., None].to(dt)], -1).permute(2, 0, 1)[None]
    stack = F.pad(stack, (r, r, r, r))
    centres = torch.zeros_like(field)
    resid = torch.full((H, W), float("inf"), dtype=dt, device=dev)
    fitted = torch.zeros(H, W, dtype=torch.bool, device=dev)
    eye = torch.eye(nb, dtype=dt, device=dev)
    ridge = 16 * torch.finfo(dt).eps  # keeps Cholesky defined on rank-deficient windows
    K = window * window
    for a in range(0, H, rows_per_chunk):
        b = min(H, a + rows_per_chunk)
        pat = F.unfold(stack[:, :, a : b + 2 * r], window)  # (1, (C + 1) K, h W)
        pat = pat.reshape(C + 1, K, -1).permute(2, 1, 0)  # (h W, K, C + 1)
        y, w = pat[..., :C], pat[..., C]
        Aw = A[None] * w[..., None]  # (N, K, b)
        G = Aw.transpose(1, 2) @ A[None]  # (N, b, b)
        rhs = Aw.transpose(1, 2) @ y  # (N, b, C)
        n_ok = w.sum(1)
        scale = G.diagonal(dim1=-2, dim2=-1).mean(-1).clamp_min(1e-12)
        chol, info = torch.linalg.cholesky_ex(G + ridge * scale[:, None, None] * eye)
        coef = torch.cholesky_solve(rhs, chol)  # (N, b, C)
        # the polynomial's value at the centre: the basis row of offset (0, 0)
        centre = (A[K // 2][None, :, None] * coef).sum(1)
        e = ((A[None] @ coef - y) ** 2).sum(-1)  # (N, K)
        rms = ((w * e).sum(1) / (n_ok - nb).clamp_min(1.0)).sqrt()
        ok = (info == 0) & (n_ok >= need) & m[a:b].reshape(-1)
        ok = ok & torch.isfinite(centre).all(-1) & torch.isfinite(rms)
        centres[a:b] = centre.reshape(b - a, W, C)
        resid[a:b] = rms.reshape(b - a, W).detach()
        fitted[a:b] = ok.reshape(b - a, W)
    use = fitted
    if gate is not None and bool(fitted.any()):
        use = fitted & (resid <= float(gate) * resid[fitted].median())
    return torch.where(use[..., None], centres, field)


__all__ = ["local_polynomial_fit"]
