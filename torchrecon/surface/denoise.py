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

import math
from collections.abc import Sequence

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


def _mask_box(mask: torch.Tensor) -> tuple[int, int, int, int] | None:
    """The bounding box ``(y0, y1, x0, x1)`` of ``mask``'s true pixels, None where there are
    none (one host read)."""
    rows, cols = mask.any(1), mask.any(0)
    if not bool(rows.any()):
        return None
    ys, xs = torch.nonzero(rows)[:, 0], torch.nonzero(cols)[:, 0]
    return int(ys[0]), int(ys[-1]) + 1, int(xs[0]), int(xs[-1]) + 1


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
    _check_window(window, degree)
    box = _mask_box(mask)
    if box is not None and box != (0, field.shape[0], 0, field.shape[1]):
        # only the mask's bounding box holds data: fit there (outside it every pixel is
        # returned unchanged, and the zero padding of the box equals the masked zeros)
        y0, y1, x0, x1 = box
        inner = local_polynomial_fit(
            field[y0:y1, x0:x1], mask[y0:y1, x0:x1], window, degree, min_valid, gate,
            rows_per_chunk,
        )  # fmt: skip
        out = field.clone()
        out[y0:y1, x0:x1] = inner
        return out
    centres, resid, fitted = _fit(field, mask, window, degree, min_valid, rows_per_chunk)
    use = fitted
    if gate is not None and bool(fitted.any()):
        use = fitted & (resid <= float(gate) * resid[fitted].median())
    return torch.where(use[..., None], centres, field)


def _check_window(window: int, degree: int) -> None:
    if window < 3 or window % 2 == 0:
        raise ShapeError(f"window: expected an odd size >= 3, found {window}")
    if degree not in (0, 1, 2):
        raise ShapeError(f"degree: expected 0, 1 or 2, found {degree}")


def _fit(
    field: torch.Tensor,
    mask: torch.Tensor,
    window: int,
    degree: int,
    min_valid: int | None,
    rows_per_chunk: int,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The masked local fit of :func:`local_polynomial_fit` over the whole image: the
    polynomial's centre values ``(H, W, C)``, each pixel's residual RMS per degree of freedom
    ``(H, W)`` (detached; inf where not fitted) and the fitted pixels ``(H, W)`` bool."""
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
    return centres, resid, fitted


def fit_noise(field: torch.Tensor, mask: torch.Tensor, window: int = 7, degree: int = 2) -> float:
    """The noise of a field measured by its local polynomial fit: the median over the fitted
    pixels of the fit's residual RMS (per degree of freedom, the length of the residual vector
    over its ``C`` channels), the residual that :func:`local_polynomial_fit`'s gate compares.

    For independent noise of standard deviation ``s`` per channel on ``c`` of the channels and
    a field that the polynomial describes on the window's scale, about ``s sqrt(c)`` (the
    median of a chi distribution with ``window**2 - n_basis`` degrees of freedom is within a
    few per cent of its RMS); the truncation error adds to it where the field curves faster.
    Robust: the rim's misfits (a few per cent of the pixels) do not move the median.

    Args:
        field: ``(H, W, C)`` floating; mask: ``(H, W)`` bool, the pixels whose values are data.
        window, degree: the fit's (as :func:`local_polynomial_fit`).

    Returns:
        the measured noise in ``field``'s units (NaN where no pixel could be fitted). One host
        read; the fit runs on the mask's bounding box.
    """
    dims = check_shape(field, "H W C", "field")
    check_shape(mask, "H W", "mask", dims={"H": dims["H"], "W": dims["W"]})
    _check_window(window, degree)
    box = _mask_box(mask)
    if box is None:
        return math.nan
    y0, y1, x0, x1 = box
    with torch.no_grad():
        _, resid, fitted = _fit(
            field[y0:y1, x0:x1].detach(), mask[y0:y1, x0:x1], window, degree, None, 64
        )
    if not bool(fitted.any()):
        return math.nan
    return float(resid[fitted].median())


def inner_radius(mask: torch.Tensor, r_max: int) -> torch.Tensor:
    """Per pixel, the largest ``r <= r_max`` whose ``(2r + 1) x (2r + 1)`` window around it lies
    in ``mask`` (``(H, W)`` bool; outside the image counts as outside the mask): 0 on the
    mask's edge pixels, -1 outside it. ``(H, W)`` int64, on ``mask``'s device."""
    check_shape(mask, "H W", "mask")
    m = mask.to(torch.bool)
    r = torch.where(m, 0, -1).to(torch.int64)
    cur = m.to(torch.float32)[None, None]
    for k in range(1, int(r_max) + 1):  # one erosion per radius (bounded by the window)
        cur = -F.max_pool2d(F.pad(-cur, (1, 1, 1, 1), value=0.0), 3, 1)
        inside = cur[0, 0] > 0.5
        if not bool(inside.any()):
            break
        r = torch.where(inside, k, r)
    return r


def edge_adaptive_fit(
    field: torch.Tensor,
    mask: torch.Tensor,
    window: int,
    edge_window: int,
    degree: int = 2,
    gate: float | None = 2.0,
) -> torch.Tensor:
    """:func:`local_polynomial_fit` with a window that shrinks near the mask's edge: each pixel
    fitted over the largest odd window ``<= window`` that lies inside the mask, but never one
    smaller than ``edge_window`` (so on the edge, where the rays turn fast and a wide quadric
    misfits them, the fit is the ``edge_window`` one; inside, the wide one).

    Args:
        field: ``(H, W, C)`` floating; mask: ``(H, W)`` bool.
        window: the widest (interior) window, odd >= 3.
        edge_window: the narrowest window (odd, ``3 <= edge_window <= window``).
        degree, gate: as :func:`local_polynomial_fit` (every window's fit gated on its own).

    Returns:
        ``(H, W, C)``; equal to ``local_polynomial_fit(field, mask, window)`` where
        ``edge_window == window``. Runs one fit per odd window in ``[edge_window, window]``.
    """
    if edge_window < 3 or edge_window % 2 == 0 or edge_window > window:
        raise ShapeError(
            f"edge_window: expected an odd window in [3, {window}], found {edge_window}"
        )
    if edge_window == window:
        return local_polynomial_fit(field, mask, window, degree, gate=gate)
    r = inner_radius(mask, window // 2)
    out = field
    for w in range(edge_window, window + 1, 2):
        fit = local_polynomial_fit(field, mask, w, degree, gate=gate)
        # this window where it is the largest inside the mask (the smallest one on the edge)
        use = (r >= w // 2) | (w == edge_window)
        if w < window:
            use = use & (r < w // 2 + 1)
        out = torch.where((use & mask)[..., None], fit, out)
    return out


def equivalent_diameter(mask: torch.Tensor) -> float:
    """The diameter in pixels of the disc with the area of ``mask`` (``(H, W)`` bool):
    ``2 sqrt(count / pi)``; a size of the object in the image that does not depend on its
    orientation or outline (0 for an empty mask). One host read."""
    check_shape(mask, "H W", "mask")
    return 2.0 * math.sqrt(float(mask.to(torch.bool).sum()) / math.pi)


def nearest_odd(x: float, lo: int = 3, hi: int = 10**6) -> int:
    """The odd integer nearest to ``x`` (ties upward), clipped to the odd range ``[lo, hi]``."""
    if not lo <= hi:
        raise ShapeError(f"window bounds: expected lo <= hi, found {lo} > {hi}")
    w = 2 * math.floor((x - 1.0) / 2.0 + 0.5) + 1
    lo_odd, hi_odd = lo + 1 - lo % 2, hi - 1 + hi % 2
    return int(min(max(w, lo_odd), max(hi_odd, lo_odd)))


def object_window(masks: Sequence[torch.Tensor], frac: float, lo: int = 5, hi: int = 21) -> int:
    """A denoising window that follows the object's size in the image: the odd window nearest
    to ``frac`` times the masks' mean :func:`equivalent_diameter`, within ``[lo, hi]``.

    The same fraction of the object's width at every image size, so the fit averages over the
    same part of the surface (and of its curvature) whatever the resolution; the bounds keep
    a tiny object's fit overdetermined and a huge one's cost bounded.

    Args:
        masks: ``(H, W)`` bool each (the views of one pair: one window for both, so that the two
            views are denoised alike).
        frac: the window's width as a fraction of the object's equivalent diameter (> 0).
        lo, hi: the smallest and largest window (odd values; even ones move inward).

    Returns:
        an odd window ``>= 3``.
    """
    if not masks:
        raise ShapeError("masks: expected at least one mask, found none")
    if not frac > 0:
        raise ShapeError(f"frac: expected a fraction > 0, found {frac}")
    if lo < 3:
        raise ShapeError(f"lo: expected a window >= 3, found {lo}")
    d = sum(equivalent_diameter(m) for m in masks) / len(masks)
    return nearest_odd(frac * d, lo, hi)


__all__ = [
    "edge_adaptive_fit",
    "equivalent_diameter",
    "fit_noise",
    "inner_radius",
    "local_polynomial_fit",
    "nearest_odd",
    "object_window",
]
