"""Matting metrics against ground truth: composite PSNR, screen-point error, W support recovery."""

from __future__ import annotations

import torch

from torchrecon.eval.image import psnr
from torchrecon.shape_check import check_shape


def composite_psnr(
    composite: torch.Tensor, reference: torch.Tensor, object_mask: torch.Tensor | None = None
) -> dict[str, float]:
    """PSNR (dB) of a composite against the reference photograph (e.g. the virtual lab's own
    render of the same background), over the whole image and inside the object.

    Args:
        composite, reference: ``(H, W, C)`` linear images in [0, 1].
        object_mask: ``(H, W)`` bool or float (> 0 counts as object); None: whole image only.

    Returns:
        ``{"all": dB, "object": dB}`` (``object`` only with a mask).
    """
    dims = check_shape(composite, "H W C", "composite")
    check_shape(reference, "H W C", "reference", dims)
    out = {"all": psnr(composite, reference)}
    if object_mask is not None:
        check_shape(object_mask, f"{dims['H']} {dims['W']}", "object_mask")
        out["object"] = psnr(composite, reference, object_mask > 0)
    return out


def screen_point_error(
    points: torch.Tensor, truth: torch.Tensor, mask: torch.Tensor | None = None
) -> dict[str, float]:
    """Euclidean error of expected monitor coordinates in monitor pixels.

    Args:
        points: ``(*, 2)`` estimated (row, col), e.g. ``Matte.screen_points()`` ``(H, W, C, 2)``.
        truth: ``(*, 2)`` ground truth (e.g. ``TraceResult.screen_points()``).
        mask: ``(*)`` bool, the entries to count (default all).

    Returns:
        ``{"median", "mean", "p90", "p99", "count"}`` (NaN statistics when nothing is counted).
    """
    check_shape(points, "* 2", "points")
    if points.shape != truth.shape:
        check_shape(truth, " ".join(str(s) for s in points.shape), "truth")
    e = (points - truth.to(points.dtype)).norm(dim=-1)
    if mask is not None:
        check_shape(mask, " ".join(str(s) for s in e.shape), "mask")
        e = e[mask.to(torch.bool)]
    else:
        e = e.reshape(-1)
    if e.numel() == 0:
        nan = float("nan")
        return {"median": nan, "mean": nan, "p90": nan, "p99": nan, "count": 0}
    ef = e.double()
    q = torch.quantile(ef[: 1 << 24], torch.tensor([0.5, 0.9, 0.99], dtype=torch.float64))
    return {
        "median": float(q[0]),
        "mean": float(ef.mean()),
        "p90": float(q[1]),
        "p99": float(q[2]),
        "count": int(e.numel()),
    }


def support_recovery(
    index: torch.Tensor,
    weight: torch.Tensor,
    true_index: torch.Tensor,
    true_weight: torch.Tensor,
    n_lines: int,
    mask: torch.Tensor | None = None,
    threshold: float = 0.05,
    chunk: int = 1 << 15,
) -> dict[str, float]:
    """How well a sparse line transport matches the ground truth (one monitor axis).

    Both are lists of (line, weight) per pixel-channel; repeated lines are summed, each side is
    normalised to sum 1. The support is the set of lines with at least ``threshold`` of the
    weight.

    Args:
        index, weight: ``(*, K)`` estimate (e.g. ``Matte.row_idx``, ``Matte.row_w``).
        true_index, true_weight: ``(*, S)`` truth (e.g. ``TraceResult.line_transport("row")``).
        n_lines: lines on this axis.
        mask: ``(*)`` bool, the pixel-channels to count.
        threshold: support threshold (fraction of the weight).
        chunk: pixel-channels per dense scatter (bounded memory).

    Returns:
        ``{"precision", "recall", "exact", "l1"}``: mean support precision and recall, the fraction
        with exactly the true support, and the mean L1 distance of the two distributions (0..2).
    """
    check_shape(index, "* K", "index")
    check_shape(weight, "* K", "weight")
    check_shape(true_index, "* S", "true_index")
    lead = index.shape[:-1]
    ia, wa = index.reshape(-1, index.shape[-1]), weight.reshape(-1, index.shape[-1])
    ib = true_index.reshape(-1, true_index.shape[-1])
    wb = true_weight.reshape(-1, true_index.shape[-1]).to(wa.dtype)
    if mask is not None:
        check_shape(mask, " ".join(str(s) for s in lead), "mask")
        keep = mask.reshape(-1).to(torch.bool)
        ia, wa, ib, wb = ia[keep], wa[keep], ib[keep], wb[keep]
    if ia.shape[0] == 0:
        nan = float("nan")
        return {"precision": nan, "recall": nan, "exact": nan, "l1": nan}
    sums = torch.zeros(4, dtype=torch.float64)
    for a in range(0, ia.shape[0], chunk):
        b = min(a + chunk, ia.shape[0])
        da = torch.zeros(b - a, n_lines, dtype=wa.dtype).scatter_add_(1, ia[a:b], wa[a:b])
        db = torch.zeros(b - a, n_lines, dtype=wa.dtype).scatter_add_(1, ib[a:b], wb[a:b])
        da = da / da.sum(-1, keepdim=True).clamp_min(1e-12)
        db = db / db.sum(-1, keepdim=True).clamp_min(1e-12)
        sa, sb = da >= threshold, db >= threshold
        inter = (sa & sb).sum(-1).double()
        sums[0] += (inter / sa.sum(-1).clamp_min(1)).sum()
        sums[1] += (inter / sb.sum(-1).clamp_min(1)).sum()
        sums[2] += (sa == sb).all(-1).double().sum()
        sums[3] += (da - db).abs().sum(-1).double().sum()
    n = float(ia.shape[0])
    return {
        "precision": float(sums[0] / n),
        "recall": float(sums[1] / n),
        "exact": float(sums[2] / n),
        "l1": float(sums[3] / n),
    }


__all__ = ["composite_psnr", "screen_point_error", "support_recovery"]
