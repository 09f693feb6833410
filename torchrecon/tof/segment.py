"""Candidate regions: dark areas of the amplitude image (section III of the ICRA 2011 paper).

Steps, each a whole-image operation (OpenCV / scikit-image underneath):

1. **Contrast enhancement.** The amplitude of a ToF image falls with the square of the distance,
   so a global threshold cannot separate a glass "shadow" from the far end of the table. The
   image is flat-fielded by its local background, ``enhanced = amplitude / closing(amplitude)``
   (a grey-level closing with a disc wider than any object removes every dark feature narrower
   than the disc and keeps the table). On this image a glass shows its two-pass transmittance
   (about 0.3-0.7), the table 1.
2. **Optimised threshold on two pyramid levels.** Otsu's threshold of the enhanced image,
   capped at ``ratio_max`` (bright table) or ``ratio_max_dark`` (dark table), seeds the dark
   pixels, which grow (hysteresis) through connected pixels below ``ratio_grow`` (the part of a
   glass seen through its opening crosses one wall only and is less dark); the same is done on
   the half-resolution level (``cv2.pyrDown``) and a level-0 region is kept only where the
   coarse level also found dark pixels (thin structures vanish): a region confirmed for less
   than ``pyramid_keep`` keeps its confirmed parts only (a glass joined to the darker squares
   of a textured table, which the coarse level does not see, loses them).
3. **Morphological clean-up**: opening, closing, hole filling.
4. **Dark-background adaptation.** If the mean amplitude of the valid pixels is below
   ``dark_mean`` the table is taken as dark: the dark threshold and a larger closing (to bridge
   the specular highlights that outshine a dark table) are used.
5. **Splitting and merging.** A region is first cut along depth jumps larger than
   ``depth_edge`` (an opaque object standing in front of a glass shadow; the 3D cue the paper
   mentions), then the row and column histograms of each region are smoothed; a
   region is cut at a valley deeper than ``split_valley`` times the lower neighbouring peak.
   Touching pieces whose union is convex (solidity >= ``merge_solidity``) are merged again.
   Last, a region is cut between two of its convexity defects when that raises the pieces'
   mean solidity by ``defect_gain`` (two objects overlapping in the image: no histogram
   valley, two concavities where their outlines meet); see :func:`_split_defects`.
6. **Omission** by convexity (solidity < ``min_solidity``), size, fraction of valid 3D points and
   3D point density (points per cubic metre of the ``2 sigma`` box of the region's points).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
import torch
from scipy import ndimage
from skimage.filters import apply_hysteresis_threshold
from skimage.measure import label

from torchrecon.config import Settings, setting
from torchrecon.tof_frame import ToFFrame


@dataclass
class SegmentParams(Settings):
    """Segmentation settings (``configs/tof/thresholds.yaml`` section ``segment``)."""

    background_size: int = setting(41, "closing disc diameter (px), wider than any object", min=1)
    ratio_max: float = setting(0.82, "upper cap on the enhanced-image threshold, bright table")
    ratio_max_dark: float = setting(0.85, "upper cap on the enhanced-image threshold, dark table")
    ratio_grow: float = setting(
        0.85, "hysteresis: pixels below this join a region seeded below the threshold"
    )
    ratio_grow_dark: float = setting(0.85, "hysteresis level on a dark table")
    dark_mean: float = setting(0.12, "mean amplitude below which the table counts as dark")
    pyramid_overlap: float = setting(
        0.3, "fraction of a level-0 region the coarse level must confirm", min=0, max=1
    )
    pyramid_trim: bool = setting(
        True,
        "a region the coarse level confirms for less than pyramid_keep keeps only its confirmed "
        "parts (within 2 px of a coarse dark pixel; each at least min_area px and confirmed for "
        "pyramid_overlap); False: the former rule (kept whole if confirmed for pyramid_overlap, "
        "else dropped)",
    )
    pyramid_keep: float = setting(
        0.3, "fraction of a region the coarse level confirms for it to be kept whole", min=0, max=1
    )
    open_size: int = setting(3, "px, morphological opening", min=0)
    close_size: int = setting(3, "px, morphological closing, bright table", min=0)
    close_size_dark: int = setting(5, "px, morphological closing, dark table", min=0)
    split_sigma: float = setting(1.5, "px, smoothing of the split distance map", min=0)
    split_valley: float = setting(0.45, "relative valley depth that splits a region", min=0)
    merge_solidity: float = setting(0.88, "solidity above which split pieces merge back")
    defect_depth: float = setting(
        3.0, "px: concavity depth of a convexity-defect cut (0: no such cut)", min=0
    )
    defect_gain: float = setting(
        0.04, "the cut pieces' mean solidity must exceed the region's by this"
    )
    defect_min_fraction: float = setting(
        0.15, "each piece of such a cut keeps this fraction of the region", min=0, max=1
    )
    depth_edge: float = setting(0.04, "m: depth jump that splits a region", min=0)
    min_area: int = setting(40, "px, smallest candidate", min=0)
    max_area_fraction: float = setting(0.25, "largest candidate, fraction of the image", min=0)
    min_solidity: float = setting(0.6, "lowest candidate solidity", min=0)
    min_valid_fraction: float = setting(
        0.5, "fraction of a candidate's pixels with a valid 3D point", min=0, max=1
    )
    min_density: float = setting(2.0e4, "points per m^3", min=0)
    large_reseed: bool = setting(
        True,
        "on a dark table, a region above max_area_fraction is thresholded again at its own Otsu "
        "level and its darker parts become candidates (False: it is only omitted)",
    )


@dataclass
class Candidate:
    """One candidate region of a view.

    Attributes:
        mask: ``(H, W)`` bool tensor on the frame's device.
        centroid: ``(u, v)`` pixel centroid.
        bbox: ``(u0, v0, u1, v1)`` inclusive-exclusive pixel box.
        area: pixel count.
        solidity: area / convex-hull area.
        density: valid 3D points per m^3 (see module docstring).
        valid_fraction: fraction of its pixels with a valid 3D point.
        mean_ratio: mean enhanced amplitude inside (about the two-pass transmittance for glass).
    """

    mask: torch.Tensor
    centroid: tuple[float, float]
    bbox: tuple[int, int, int, int]
    area: int
    solidity: float
    density: float
    valid_fraction: float
    mean_ratio: float
    omitted: str | None = None  # reason, when dropped by the omission step


@dataclass
class Segmentation:
    """Result of :func:`segment` on one frame.

    Attributes:
        candidates: the kept candidates.
        omitted: candidates dropped by the omission step (``omitted`` says why).
        enhanced: ``(H, W)`` float tensor, the flat-fielded amplitude.
        dark_background: whether the dark-table adaptation was used.
        threshold: the threshold used on ``enhanced``.
    """

    candidates: list[Candidate]
    omitted: list[Candidate]
    enhanced: torch.Tensor
    dark_background: bool
    threshold: float
    info: dict[str, Any] = field(default_factory=dict)

    def label_image(self) -> torch.Tensor:
        """``(H, W)`` int64: 0 background, ``i + 1`` for candidate ``i``."""
        out = torch.zeros(self.enhanced.shape, dtype=torch.long, device=self.enhanced.device)
        for i, c in enumerate(self.candidates):
            out[c.mask] = i + 1
        return out


def _disc(size: int) -> np.ndarray:
    size = max(int(size), 1)
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))


def enhance(
    amplitude: np.ndarray,
    valid: np.ndarray,
    background_size: int,
    support: np.ndarray | None = None,
) -> np.ndarray:
    """Flat-fielded amplitude ``amplitude / closing(amplitude)``, ``(H, W)`` float32; 1 where invalid.

    ``support`` (``(H, W)`` bool, optional): the pixels the background is estimated from (the
    table: not beyond it, not raised above it); every other pixel takes the amplitude of its
    nearest support pixel in the background, so a bright box or wall does not lift the background
    of the table next to it (which would make that table look dark)."""
    a = np.where(valid, amplitude, 0.0).astype(np.float32)
    if support is not None and (support & valid).sum() >= 16:
        sup = support & valid
        _, (iy, ix) = ndimage.distance_transform_edt(~sup, return_indices=True)
        a_f = a[iy, ix].astype(np.float32)
        num = cv2.medianBlur(np.where(valid, a, a_f).astype(np.float32), 3)
        a_f = cv2.GaussianBlur(a_f, (0, 0), 1.0)
        return _flat_field(num, a_f, valid, background_size)
    # invalid pixels get the median of the valid ones so they neither darken nor brighten
    fill = float(np.median(a[valid])) if valid.any() else 1.0
    a_f = np.where(valid, a, fill).astype(np.float32)
    # a light denoising first: the closing is a local maximum and would follow the noise up; the
    # numerator gets an edge-preserving 3x3 median so region borders stay where they are
    num = cv2.medianBlur(a_f, 3)
    a_f = cv2.GaussianBlur(a_f, (0, 0), 1.0)
    return _flat_field(num, a_f, valid, background_size)


def _flat_field(
    num: np.ndarray, a_f: np.ndarray, valid: np.ndarray, background_size: int
) -> np.ndarray:
    """``num / closing(a_f)`` (both ``(H, W)`` float32), 1 where not ``valid``."""
    # odd reflection at the border continues the amplitude ramp linearly, so the closing does
    # not lift the background of the image's darker edge (a plain reflection would)
    r = background_size // 2 + 1
    padded = np.pad(a_f, r, mode="reflect", reflect_type="odd").clip(min=0.0)
    bg = cv2.morphologyEx(
        padded, cv2.MORPH_CLOSE, _disc(background_size), borderType=cv2.BORDER_REPLICATE
    )
    bg = bg[r:-r, r:-r]
    bg = cv2.GaussianBlur(bg, (0, 0), 0.7)
    ratio = num / np.maximum(bg, 1e-6)
    return np.where(valid, ratio, 1.0).astype(np.float32)


def _otsu(x: np.ndarray) -> float:
    v = np.clip(x, 0.0, 1.5)
    u8 = np.round(v / 1.5 * 255).astype(np.uint8)
    t, _ = cv2.threshold(u8.reshape(-1, 1), 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    return (float(t) + 0.5) / 255 * 1.5  # the boundary above the last dark bin


def _split_1d(hist: np.ndarray, sigma: float, valley: float) -> list[int]:
    """Cut positions at deep valleys of a smoothed histogram."""
    h = (
        ndimage.gaussian_filter1d(hist.astype(np.float64), sigma)
        if sigma > 0
        else hist.astype(float)
    )
    dh = np.diff(h)
    peaks = [i for i in range(1, len(h) - 1) if dh[i - 1] > 0 and dh[i] <= 0]
    cuts = []
    for a, b in zip(peaks[:-1], peaks[1:]):
        k = a + int(np.argmin(h[a : b + 1]))
        if h[k] < valley * min(h[a], h[b]):
            cuts.append(k)
    return cuts


def _split_region(mask: np.ndarray, p: SegmentParams) -> list[np.ndarray]:
    """Split a region along columns, then rows, at histogram valleys."""
    pieces = [mask]
    for axis in (0, 1):  # axis 0: column histogram (sum over rows) -> vertical cuts
        out = []
        for m in pieces:
            hist = m.sum(axis=axis)
            cuts = _split_1d(hist, p.split_sigma, p.split_valley)
            if not cuts:
                out.append(m)
                continue
            edges = [0, *[c + 1 for c in cuts], m.shape[1 - axis]]
            for e0, e1 in zip(edges[:-1], edges[1:]):
                piece = np.zeros_like(m)
                if axis == 0:
                    piece[:, e0:e1] = m[:, e0:e1]
                else:
                    piece[e0:e1, :] = m[e0:e1, :]
                if piece.any():
                    # a cut may leave several components in a piece
                    lab = label(piece, connectivity=1)
                    out.extend(lab == k for k in range(1, int(lab.max()) + 1))
        pieces = out
    return pieces


def _depth_edges(depth: np.ndarray, p: SegmentParams) -> np.ndarray:
    """``(H, W)`` bool: the pixels whose 3 x 3 neighbourhood spans more than ``depth_edge`` of
    depth (the cuts of :func:`_split_depth`; one image per frame)."""
    d = np.where(np.isfinite(depth), depth, np.nan).astype(np.float32)
    big = np.nan_to_num(d, nan=-1e3)
    small = np.nan_to_num(d, nan=1e3)
    k = np.ones((3, 3), np.uint8)
    rng = cv2.dilate(big, k) - cv2.erode(small, k)
    return (rng > p.depth_edge) & np.isfinite(d) & (np.abs(rng) < 100)


def _split_depth(
    mask: np.ndarray, depth: np.ndarray, p: SegmentParams, edge: np.ndarray | None = None
) -> list[np.ndarray]:
    """Cut a region along depth discontinuities larger than ``depth_edge`` (an opaque object in
    front of a glass shadow has a different depth); pieces smaller than ``min_area`` go back to
    their largest neighbour, edge pixels to the nearest piece. ``edge``: :func:`_depth_edges`
    of ``depth``, if already made."""
    if edge is None:
        edge = _depth_edges(depth, p)
    core = mask & ~edge
    lab = label(core, connectivity=1)
    n = int(lab.max())
    if n <= 1:
        return [mask]
    sizes = np.bincount(lab.ravel(), minlength=n + 1)
    keep = [i for i in range(1, n + 1) if sizes[i] >= p.min_area]
    if len(keep) <= 1:
        return [mask]
    seeds = np.isin(lab, keep)
    _, (iy, ix) = ndimage.distance_transform_edt(~seeds, return_indices=True)
    full = np.where(mask, lab[iy, ix], 0)
    return [full == i for i in keep]


def _solidity(mask: np.ndarray) -> float:
    """Area / area of the convex hull of the pixel centres (the hull filled on the region's
    box with OpenCV; within 0.02 of scikit-image's pixel-corner hull, five times faster)."""
    ys, xs = np.nonzero(mask)
    if xs.size == 0:
        return 0.0
    x0, y0 = int(xs.min()), int(ys.min())
    pts = np.stack([xs - x0, ys - y0], -1).astype(np.int32)
    canvas = np.zeros((int(ys.max()) - y0 + 1, int(xs.max()) - x0 + 1), np.uint8)
    cv2.fillConvexPoly(canvas, cv2.convexHull(pts), 1)
    return xs.size / max(int(canvas.sum()), 1)


def _merge(pieces: list[np.ndarray], p: SegmentParams) -> list[np.ndarray]:
    """Merge touching pieces whose union stays convex (against over-segmentation)."""
    pieces = list(pieces)
    kernel = np.ones((3, 3), np.uint8)
    changed = True
    while changed and len(pieces) > 1:
        changed = False
        dil = [cv2.dilate(m.astype(np.uint8), kernel).astype(bool) for m in pieces]
        for i in range(len(pieces)):
            for j in range(i + 1, len(pieces)):
                if (dil[i] & pieces[j]).any():
                    union = pieces[i] | pieces[j]
                    if _solidity(union) >= p.merge_solidity:
                        pieces[i] = union
                        pieces.pop(j)
                        changed = True
                        break
            if changed:
                break
    return pieces


def _split_defects(mask: np.ndarray, p: SegmentParams, depth: int = 2) -> list[np.ndarray]:
    """Cut a region between two of its convexity defects when that makes it clearly more convex:
    two objects that overlap in the image form one region with two concavities where their
    outlines meet (and their row/column histograms need not have a valley there).

    A cut is a straight segment between two defect points (pairs among the four deepest that are
    at least ``defect_depth`` px deep); it is valid when both sides keep ``min_area`` pixels and
    ``defect_min_fraction`` of the region (a cut must not just trim a stub), and
    the valid cut raising the pieces' mean solidity most above the region's is taken when that
    gain is at least ``defect_gain``; the pieces are cut again (``depth`` levels). Pixels on the
    cut go to the nearest piece.
    """
    if p.defect_depth <= 0 or depth <= 0 or mask.sum() < 2 * p.min_area:
        return [mask]
    # work on the region's bounding box (1 px margin), paste the pieces back
    ys, xs = np.nonzero(mask)
    y0, y1 = max(int(ys.min()) - 1, 0), min(int(ys.max()) + 2, mask.shape[0])
    x0, x1 = max(int(xs.min()) - 1, 0), min(int(xs.max()) + 2, mask.shape[1])
    if (y0, x0, y1, x1) != (0, 0, *mask.shape):
        out = []
        for q in _split_defects(mask[y0:y1, x0:x1], p, depth):
            full = np.zeros_like(mask)
            full[y0:y1, x0:x1] = q
            out.append(full)
        return out
    u8 = mask.astype(np.uint8)
    cs, _ = cv2.findContours(u8, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not cs:
        return [mask]
    c = max(cs, key=cv2.contourArea)
    if len(c) < 8:
        return [mask]
    hull = cv2.convexHull(c, returnPoints=False)
    try:
        defects = cv2.convexityDefects(c, hull)
    except cv2.error:  # self-intersecting contour
        return [mask]
    if defects is None or len(defects) < 2:
        return [mask]
    defects = defects.reshape(-1, 4).astype(np.int64)
    deep = defects[defects[:, 3] / 256.0 >= p.defect_depth]
    deep = deep[np.argsort(-deep[:, 3])][:4]
    if len(deep) < 2:
        return [mask]
    base = _solidity(mask)
    best, best_gain = None, p.defect_gain
    for i in range(len(deep)):
        for j in range(i + 1, len(deep)):
            a = tuple(int(v) for v in c[deep[i, 2], 0])
            b = tuple(int(v) for v in c[deep[j, 2], 0])
            cut = np.zeros_like(u8)
            cv2.line(cut, a, b, 1, 1)
            lab = label(mask & (cut == 0), connectivity=1)
            n = int(lab.max())
            if n < 2:
                continue
            sizes = np.bincount(lab.ravel(), minlength=n + 1)
            keep = [k for k in range(1, n + 1) if sizes[k] >= p.min_area]
            if len(keep) < 2 or min(sizes[keep]) < p.defect_min_fraction * int(mask.sum()):
                continue
            seeds = np.isin(lab, keep)
            _, (iy, ix) = ndimage.distance_transform_edt(~seeds, return_indices=True)
            full = np.where(mask, lab[iy, ix], 0)
            pieces = [full == k for k in keep]
            gain = float(np.mean([_solidity(q) for q in pieces])) - base
            if gain >= best_gain:
                best, best_gain = pieces, gain
    if best is None:
        return [mask]
    pieces = best
    out = []
    for q in pieces:
        out.extend(_split_defects(q, p, depth - 1))
    return out


def _dark_regions(
    amp: np.ndarray,
    seen: np.ndarray,
    dark: bool,
    p: SegmentParams,
    support: np.ndarray | None = None,
) -> tuple[list[np.ndarray], np.ndarray, float]:
    """The regions darker than their surroundings at both pyramid levels: ``(regions (H, W)
    bool each, the enhanced ratio image (H, W), the seed threshold)``; ``support`` as in
    :func:`enhance` (``seen`` then excludes what should never be a candidate)."""
    H, W = amp.shape
    cap = p.ratio_max_dark if dark else p.ratio_max
    ratio = enhance(amp, seen, p.background_size, support)
    t0 = min(_otsu(ratio[seen]) if seen.any() else cap, cap)
    # hysteresis: seeds below t0, grown through connected pixels below the high threshold (the
    # part of a glass seen through its opening crosses one wall only and is less dark)
    t_hi = max(p.ratio_grow_dark if dark else p.ratio_grow, t0)
    dark0 = (
        apply_hysteresis_threshold(np.where(seen, 1.0 - ratio, 0.0), 1.0 - t_hi, 1.0 - t0) & seen
    )
    # coarse pyramid level
    amp1 = cv2.pyrDown(np.where(seen, amp, 0).astype(np.float32))
    valid1 = (
        cv2.resize(
            seen.astype(np.uint8), (amp1.shape[1], amp1.shape[0]), interpolation=cv2.INTER_NEAREST
        )
        > 0
    )
    valid1 &= amp1 > 0
    sup1 = None
    if support is not None:
        sup1 = (
            cv2.resize(
                support.astype(np.uint8),
                (amp1.shape[1], amp1.shape[0]),
                interpolation=cv2.INTER_NEAREST,
            )
            > 0
        )
    ratio1 = enhance(amp1, valid1, max(p.background_size // 2, 3), sup1)
    dark1 = (ratio1 < t0) & valid1
    dark1_up = cv2.resize(dark1.astype(np.uint8), (W, H), interpolation=cv2.INTER_NEAREST) > 0
    # clean-up
    m = cv2.morphologyEx(dark0.astype(np.uint8), cv2.MORPH_OPEN, _disc(p.open_size))
    m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, _disc(p.close_size_dark if dark else p.close_size))
    m = ndimage.binary_fill_holes(m > 0)
    lab = label(m, connectivity=1)
    regions = []
    # the coarse level confirms pixels within one coarse pixel of its dark pixels
    conf = cv2.dilate(dark1_up.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    for k in range(1, int(lab.max()) + 1):
        r = lab == k
        frac = (r & dark1_up).sum() / max(r.sum(), 1)
        if frac >= (p.pyramid_keep if p.pyramid_trim else p.pyramid_overlap):
            regions.append(r)
        elif p.pyramid_trim and (r & dark1_up).sum() >= p.min_area // 4:
            # a region joined to unconfirmed dark pixels (a glass touching the darker squares
            # of a textured table): its confirmed parts are kept, each as a region
            part = cv2.morphologyEx((r & conf).astype(np.uint8), cv2.MORPH_OPEN, _disc(3))
            sub = label(part > 0, connectivity=1)
            for j in range(1, int(sub.max()) + 1):
                q = sub == j
                if q.sum() >= p.min_area and (q & dark1_up).sum() >= p.pyramid_overlap * q.sum():
                    regions.append(q)
    return regions, ratio, t0


def _candidate(
    r: np.ndarray,
    valid: np.ndarray,
    pts: np.ndarray,
    ratio: np.ndarray,
    p: SegmentParams,
    device: torch.device,
) -> Candidate:
    """The :class:`Candidate` of one region ``r (H, W)``, with ``omitted`` set by the first
    shape test it fails."""
    H, W = r.shape
    area = int(r.sum())
    ys, xs = np.nonzero(r)
    sol = _solidity(r)
    vmask = r & valid
    vf = float(vmask.sum()) / max(area, 1)
    q = pts[vmask]
    if q.shape[0] >= 4:
        sd = q.std(axis=0)
        vol = float(np.prod(np.maximum(2 * sd, 1e-3)))
        density = q.shape[0] / vol
    else:
        density = 0.0
    cand = Candidate(
        mask=torch.from_numpy(r).to(device),
        centroid=(float(xs.mean()), float(ys.mean())),
        bbox=(int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1),
        area=area,
        solidity=sol,
        density=density,
        valid_fraction=vf,
        mean_ratio=float(ratio[r].mean()),
    )
    if area < p.min_area:
        cand.omitted = "small"
    elif area > p.max_area_fraction * H * W:
        cand.omitted = "large"
    elif sol < p.min_solidity:
        cand.omitted = "convexity"
    elif vf < p.min_valid_fraction:
        cand.omitted = "invalid_points"
    elif density < p.min_density:
        cand.omitted = "density"
    return cand


def _pieces(
    region: np.ndarray, depth: np.ndarray, p: SegmentParams, edge: np.ndarray | None = None
) -> list[np.ndarray]:
    """The candidate masks ``(H, W)`` bool of one region: split at depth jumps
    (:func:`_split_depth`; ``edge`` as there), then by intensity and merged back
    (:func:`_split_region`, :func:`_merge`), then at concavities (:func:`_split_defects`)."""
    return [
        piece
        for rd in _split_depth(region, depth, p, edge)
        for m in _merge(_split_region(rd, p), p)
        for piece in _split_defects(m, p)
    ]


def _reseed_large(
    cands: list[Candidate],
    ratio: np.ndarray,
    depth: np.ndarray,
    valid: np.ndarray,
    pts: np.ndarray,
    p: SegmentParams,
    device: torch.device,
) -> list[Candidate]:
    """The candidates inside the regions omitted as ``large`` (used on dark tables): each such
    region is thresholded again at the Otsu level of its own enhanced ratio, and its darker
    connected parts go through the same splits as any region. A region above a quarter of the
    image is not one object's shadow (a glass at 0.7 m covers about 1500 px of 176x144) but, on a
    dark table, the table's own shading (its amplitude near the noise floor) joined with the
    shadows on it, which stay darker. On a textured bright table the same test splits the
    darker half of a checker into tens of candidates and was not kept there (40-60 candidates
    per view and an opaque false positive on the two such pairs of seeds 300-311)."""
    out = []
    edge = None
    for c in cands:
        if c.omitted != "large":
            continue
        if edge is None:
            edge = _depth_edges(depth, p)
        r = c.mask.cpu().numpy()
        t1 = _otsu(ratio[r])
        sub = (r & (ratio < t1)).astype(np.uint8)
        sub = cv2.morphologyEx(sub, cv2.MORPH_OPEN, _disc(p.open_size)) > 0
        lab = label(ndimage.binary_fill_holes(sub) & r, connectivity=1)
        for k in range(1, int(lab.max()) + 1):
            q = lab == k
            if q.sum() < p.min_area:
                continue
            for piece in _pieces(q, depth, p, edge):
                cq = _candidate(piece, valid, pts, ratio, p, device)
                if cq.omitted != "large":  # once only
                    out.append(cq)
    return out


def segment(
    frame: ToFFrame,
    params: SegmentParams | None = None,
    support: torch.Tensor | None = None,
    exclude: torch.Tensor | None = None,
) -> Segmentation:
    """Find the candidate regions of one frame (see the module docstring).

    Args:
        frame: the ToF frame; pixels with NaN depth are masked (they never seed a candidate).
        params: settings; defaults from :class:`SegmentParams`.
        support: ``(H, W)`` bool, optional: the pixels the local background is estimated from
            (the table, :mod:`torchrecon.tof.table`); default: every pixel.
        exclude: ``(H, W)`` bool, optional: pixels that never belong to a candidate (beyond
            the table).

    Returns:
        A :class:`Segmentation`; an image without dark regions gives an empty candidate list.
    """
    p = params or SegmentParams()
    amp = frame.amplitude.detach().cpu().numpy().astype(np.float32)
    valid = frame.valid.cpu().numpy()
    # pixels with an amplitude take part in the intensity segmentation even where the sensor
    # gave no depth (glass rims seen at grazing angles are too dark for a range but are part of
    # the shadow); the 3D tests below use ``valid``
    seen = np.isfinite(amp) & (amp > 0)
    sup = support.cpu().numpy() if support is not None else None
    if exclude is not None:
        seen = seen & ~exclude.cpu().numpy()
    # the table's brightness decides the dark-table adaptation (a bright wall or a dark floor
    # beyond the table does not)
    ref = valid & seen & (sup if sup is not None else True)
    if not ref.any():
        ref = valid & seen
    dark = bool(amp[ref].mean() < p.dark_mean) if ref.any() else False
    regions, ratio, t0 = _dark_regions(amp, seen, dark, p, sup)
    depth = frame.depth.detach().cpu().numpy()
    edge = _depth_edges(depth, p) if regions else None  # the depth jumps, once per frame
    pieces = [q for r in regions for q in _pieces(r, depth, p, edge)]
    pts = frame.points.detach().cpu().numpy()
    dev = frame.amplitude.device
    cands = [_candidate(r, valid, pts, ratio, p, dev) for r in pieces]
    if p.large_reseed and dark:
        cands += _reseed_large(cands, ratio, depth, valid, pts, p, dev)
    return Segmentation(
        candidates=[c for c in cands if not c.omitted],
        omitted=[c for c in cands if c.omitted],
        enhanced=torch.from_numpy(ratio).to(device=dev, dtype=frame.amplitude.dtype),
        dark_background=dark,
        threshold=t0,
        info={"initial_regions": len(regions), "pieces": len(pieces)},
    )


__all__ = ["SegmentParams", "Candidate", "Segmentation", "segment", "enhance"]
