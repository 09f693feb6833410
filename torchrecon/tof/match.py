"""Planar matching of a candidate region into the second view (section IV of the paper).

For a candidate of view 1 the region's measured 3D points give a plane, and the robot motion
``T_view1_view2`` gives the homography that plane induces, ``H_plane = K2 (R + t n^T / d) K1^-1``
(view-1 pixels to view-2 pixels). That predicts where the region should appear. The view-2
candidates whose centroid lies within ``search_radius`` pixels of the prediction are tried: the
prediction is shifted onto each one (and, as a second start, mapped onto it by the regions'
first and second moments, an affine that absorbs the shadow's change of shape) and refined by a
direct perspective alignment of the candidate's intensity template (OpenCV's ECC, ``MOTION_HOMOGRAPHY``, on the flat-fielded
amplitude images, with the dilated candidate mask as template mask). The alignment with the best
correlation whose warped region overlaps its view-2 candidate wins, giving the homography ``H``.

When no intensity alignment is accepted, the region's outline is aligned to view 2's candidate
regions (ECC on the binary masks: the outline is the glass's silhouette, which the background
behind the glass does not change), and that alignment is one more start of the intensity
alignment, accepted by the same criteria (``min_mask_ecc``). When still none is accepted, the
intensity alignment is made once more on the band along the region's outline only
(``outline_band``: the glass's walls and the table just outside, not the table seen through the
glass), accepted by the same criteria and when its centroid rays nearly meet
(``outline_max_gap``). An alignment that shrinks the region's view-2 image below
``min_warped_area`` pixels is a mismatch.

The pixel correspondences ``C`` (Eq. 1) pair every view-1 region pixel ``p_j`` with valid 3D with
the view-2 region pixel nearest to ``H p_j`` (within ``max_corr_dist`` pixels).

A candidate whose predicted or matched region falls outside view 2 gets the explicit status
``"left_view"``; one without an acceptable alignment ``"no_match"``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
import torch

from torchrecon.config import Settings, setting
from torchrecon.geometry.transforms import se3_inverse
from torchrecon.shape_check import check_shape
from torchrecon.tof.segment import Candidate, Segmentation
from torchrecon.tof_frame import ToFFrame


@dataclass
class MatchParams(Settings):
    """Matching settings (``configs/tof/thresholds.yaml`` section ``match``)."""

    search_radius: float = setting(45.0, "px around the predicted centroid", min=0)
    template_margin: int = setting(3, "px dilation of the candidate mask for the template", min=0)
    ecc_iterations: int = setting(60, "iterations of the ECC alignment", min=1)
    ecc_epsilon: float = setting(1e-5, "ECC convergence threshold", gt=0)
    ecc_blur: int = setting(3, "Gaussian blur (px) of the ECC images", min=0)
    min_ecc: float = setting(0.5, "lowest accepted ECC correlation", min=-1, max=1)
    min_overlap: float = setting(
        0.5, "fraction of the warped region inside the view-2 candidate", min=0, max=1
    )
    min_inside: float = setting(
        0.6, "fraction of the predicted/warped region inside the image", min=0, max=1
    )
    max_corr_dist: float = setting(2.0, "px, Eq. 1 nearest-pixel distance", min=0)
    min_correspondences: int = setting(20, "fewest correspondences of a match", min=0)
    template_search: bool = setting(
        True,
        "also start the alignment at the best place of the template within search_radius "
        "(masked normalised cross-correlation), on the view-2 candidate it lands on",
    )
    in_place_shift: float = setting(
        2.0,
        "px (the offset check's threshold): a candidate whose template, pre-warped by its plane's "
        "homography, correlates with view 2 at the predicted place at least as well as with "
        "itself shifted by this many px is where its points say (an opaque surface or a mark on "
        "the table): verdict opaque before any alignment; 0 turns the test off",
        min=0,
    )
    min_warped_area: int = setting(
        40,
        "px: an alignment that shrinks the region's view-2 image below this (the "
        "segmentation's smallest candidate, min_area) is a mismatch",
        min=0,
    )
    unsegmented_match: bool = setting(
        True,
        "when no view-2 candidate aligns, align the template to view 2's image from its best "
        "place (template_search) and take as the view-2 region the aligned region's pixels "
        "closer to the candidate's shadow level than to the table's (a shadow view 2 did not "
        "segment)",
    )
    min_mask_ecc: float = setting(
        0.8,
        "when no intensity alignment is accepted, the candidate's region is aligned to view "
        "2's candidate regions (ECC on the blurred masks, translation then affine: a shadow's "
        "outline is the glass's silhouette, which the background behind the glass does not "
        "change); an outline alignment reaching this correlation is one more start of the "
        "intensity alignment, accepted by min_ecc and min_overlap as the others; 1 turns this "
        "off",
        min=-1,
        max=1,
    )
    table_plane: bool = setting(
        True,
        "the homography that predicts a candidate's place in view 2 is the one of the plane "
        "through its measured points parallel to view 1's table plane (a shadow reports the "
        "table behind the glass, so its points lie on a plane parallel to the table, a few mm "
        "to 2 cm behind it), rather than the least-squares plane of its own points (tilted by "
        "flying and mixed pixels on small regions); false: the points' own plane (the paper's)",
    )
    split_by_view2: bool = setting(
        True,
        "a transparent candidate whose matched view-2 region holds several view-2 candidates is "
        "cut along their images in view 1 (two glasses one behind the other, which view 2 sees "
        "apart); the parts replace the region when their cylinders stand apart (axes more than "
        "the larger radius apart; parts closer than that are joined again), each then checked "
        "on its own",
    )
    in_place_table: bool = setting(
        True,
        "the in-place test is also made with the homography of view 1's table plane itself "
        "(a mark or a dark patch lies on the table: multipath lengthens the range of its few "
        "dark pixels, so the plane through its own median point lies behind the table and "
        "predicts it a few px off)",
    )
    centroid_gap_tie: float = setting(
        0.02,
        "m: among the accepted alignments of a candidate, the best ECC is taken among those "
        "whose centroid rays (view 1's centroid and its image under the alignment) pass within "
        "this of the nearest-passing one: one solid seen twice, whose silhouette centroids are "
        "not quite the images of one point; applied only with the table plane known and "
        "max_centroid_below finite; 0: the best ECC among all",
        min=0,
    )
    grow_omitted: bool = setting(
        True,
        "the view-2 region an alignment lands on also takes the view-2 regions the "
        "segmentation omitted for their shape alone (convexity) that lie mostly inside the "
        "aligned region, as it takes the other candidates (a shadow view 2 cut into a candidate "
        "and a non-convex piece is still one shadow)",
    )
    outline_band: int = setting(
        5,
        "px: when no alignment is accepted, the intensity alignment is tried once more with "
        "the template restricted to the band within this many px of the region's outline (the "
        "glass's walls, seen at grazing incidence, and the table just outside them: what a "
        "changed background behind the glass does not change; the inside is the table seen "
        "through the glass, which moves with the viewpoint), accepted by the same tests and "
        "outline_max_gap; regions the image border cuts (in either view) are left out, their "
        "outline there being the frame's; 0: off",
        min=0,
    )
    outline_max_gap: float = setting(
        0.03,
        "m: an alignment on the outline band is accepted only when its centroid rays pass "
        "within this of each other (the band rests on the outline being one solid's "
        "silhouette seen twice, whose centroid rays nearly meet: 0-2.9 cm on the regions "
        "measured; another object's shadow gives 4-15 cm); inf: not tested",
        gt=0,
    )
    max_centroid_below: float = setting(
        0.04,
        "m: an alignment whose view-1 centroid and its image in view 2 triangulate more than "
        "this below view 1's table plane is a mismatch (a shadow's outline is the silhouette of "
        "a solid standing on the table: its centroid rays meet above the table; the shadow's "
        "points lie up to 2 cm behind it, one pixel of disparity is about 1.4 cm at 0.8 m); "
        "inf turns the test off",
        gt=0,
    )
    workers: int = setting(
        0,
        "threads that match a pair's view-1 candidates at once, and (2 or more) that fit the "
        "two views' tables and segment them at once (0: torch's thread count; 1: one after "
        "the other); each candidate's match and each view's segmentation reads only the pair, "
        "so the results are the same whatever the count (OpenCV's ECC, most of the matching, "
        "and scikit-image / SciPy release the interpreter)",
        min=0,
    )
    low_ecc_max_gap: float = setting(
        0.0,
        "m: when no alignment is accepted, an intensity alignment onto a view-2 candidate "
        "refused by its correlation alone (ECC at least min_ecc_low, the overlap and the "
        "below-the-table test passed) is accepted when the rays of the region's centroid and "
        "of its image pass within this of each other (a faint shadow's inside is the table "
        "seen through the glass, which changes between the views and lowers the correlation; "
        "the silhouette of one solid seen twice still has centroid rays that nearly meet, "
        "0.04-1.6 cm on the 12 such alignments of the seen sets, all on a glass's or cup's "
        "shadow; another object's shadow gives 4-15 cm); 0: off",
        min=0,
    )
    min_ecc_low: float = setting(
        0.2,
        "lowest correlation of an alignment accepted by low_ecc_max_gap",
        min=-1,
        max=1,
    )
    low_ecc_band: bool = setting(
        False,
        "low_ecc_max_gap also takes the outline-band alignments refused by their correlation "
        "alone (the band's walls and table just outside them, whose correlation the changed "
        "background lowers as it lowers the whole template's), accepted by the same "
        "centroid-ray test",
    )
    low_overlap_max_gap: float = setting(
        0.0,
        "m: when no alignment is accepted, an intensity, outline-band or footprint alignment "
        "refused by its overlap alone (ECC at least min_ecc, min_ecc_low from a footprint "
        "start, at least min_overlap_low of the aligned region on view 2's candidates, the "
        "centroid rays not below the table) is accepted "
        "when the rays of the region's centroid and of its image pass within this of each "
        "other (view 2 segments a shadow whose background changed in pieces and drops its "
        "faint parts, so the overlap falls at the right place; the place is tested by the "
        "geometry of one solid's silhouette seen twice, as for low_ecc_max_gap); 0: off",
        min=0,
    )
    min_overlap_low: float = setting(
        0.25,
        "lowest overlap of an alignment accepted by low_overlap_max_gap (half of min_overlap "
        "by default: the template's best place also counts when it lies half as much on a "
        "view-2 candidate, see the peak start)",
        min=0,
        max=1,
    )
    footprint_heights: tuple[float, ...] = setting(
        (),
        "m: when no alignment is accepted, the region is aligned once more from the places "
        "one solid standing on the table would put its image in view 2: for each height h, "
        "the point of the region's centroid ray h above the table projected into view 2 "
        "(a glass's silhouette centroid rays meet inside it); a start lying on a view-2 "
        "candidate larger than the warped region (a shadow view 2 sees joined to a neighbour, "
        "the table's dark band or another shadow) is aligned onto that candidate alone, and "
        "the view-2 region matched is the candidate's part under the aligned footprint; "
        "accepted by min_ecc_low (the inside of a shadow changes between the views), "
        "min_overlap and the below-the-table test, and only when the centroid rays pass "
        "within footprint_max_gap; (): off",
    )
    footprint_max_gap: float = setting(
        0.02,
        "m: the largest distance between the centroid rays of an alignment accepted from a "
        "footprint start (footprint_heights): one solid's silhouette seen twice",
        min=0,
    )
    footprint_min_ratio: float = setting(
        1.5,
        "a footprint start (footprint_heights) is tried on a view-2 candidate at least this "
        "many times the warped region's area (a shadow joined in view 2 to more)",
        min=1,
    )
    trim_joined_target: float = setting(
        0.0,
        "when the view-2 region a match lands on holds at least this many times the pixels of "
        "the view-1 region's image under the alignment (a shadow view 2 sees joined to the "
        "table's dark band, a neighbour or another shadow), the matched view-2 region is its "
        "part under the aligned region (dilated by template_margin), as for a footprint start: "
        "the correspondences, the checks and the cylinder fit see that shadow, not the rest of "
        "the joined region; 0: off (the whole region)",
        min=0,
    )
    one_to_one_shared: float = setting(
        0.0,
        "one view-2 shadow per view-1 candidate: when the accepted matches of two view-1 "
        "candidates land on the same view-2 candidate and their aligned regions share at least "
        "this fraction of the smaller one's pixels (one shadow claimed twice: two pieces of one "
        "shadow align onto different parts of it), the view-2 candidate goes to the claim with "
        "the better joint cost (the centroid rays passing nearest, beyond centroid_gap_tie, "
        "then the higher ECC + overlap) and the other is matched again without it (its "
        "next-best accepted alignment when its centroid rays pass within one_to_one_max_gap "
        "and no farther apart than on the shadow it lost; else it keeps its own claim); 0: off",
        min=0,
        max=1,
    )
    one_to_one_max_gap: float = setting(
        0.02,
        "m: the farthest the centroid rays of a loser's next alignment (one_to_one_shared) may "
        "pass for it to move there (one solid's silhouette seen twice, as low_ecc_max_gap and "
        "footprint_max_gap); farther, or farther than on the shadow it lost, it keeps its claim",
        min=0,
    )
    view2_on_table: bool = setting(
        False,
        "a view-2 candidate whose median point stands more than table.max_shadow_height above "
        "view 2's table is omitted before matching (reason above_table): a shadow's image in "
        "view 2 is a shadow too, its points on the table, as view 1's candidates are tested "
        "(an object's own surface is no shadow's match)",
    )


@dataclass
class Match:
    """The match of one view-1 candidate.

    Attributes:
        status: ``"matched"``, ``"no_match"``, ``"left_view"`` or ``"in_place"`` (view 2 shows
            the candidate where its points say: an opaque surface, see ``in_place_shift``).
        target: index of the matched view-2 candidate (None unless matched, and when the
            match was made to view 2's image without a candidate, ``unsegmented_match``).
        H: ``(3, 3)`` float64 homography view-1 pixels -> view-2 pixels (the prediction when not
            matched).
        ecc: correlation coefficient of the alignment (NaN when not run).
        uv1: ``(M, 2)`` view-1 pixels of the correspondences ``C``.
        uv2: ``(M, 2)`` the matched view-2 pixels.
        idx1: ``(M,)`` flat indices ``v * W + u`` of ``uv1``; ``idx2`` likewise for view 2.
        mask2: ``(H, W)`` bool, the view-2 region matched: the target candidate together with
            the other view-2 candidates the aligned region covers (a glass segmented in
            several pieces in view 2); None unless matched.
        in_place: ``(ncc at the predicted place, ncc of the template shifted in_place_shift)``
            (NaN when not measured), see :func:`in_place_correlation`.
        H_in_place: ``(3, 3)`` float64 homography of the candidate's own plane (the table's
            normal through its median point): where view 2 shows the region's surface if it
            did not move (None when not computed).
        centroid_gap: the distance (m) between the rays of the region's centroid and of its
            image under ``H`` (one solid's silhouette seen twice: its centroid rays nearly
            meet), NaN unless matched with the table's plane known.
    """

    status: str
    target: int | None
    H: torch.Tensor
    ecc: float
    uv1: torch.Tensor
    uv2: torch.Tensor
    idx1: torch.Tensor
    idx2: torch.Tensor
    reason: str = ""
    mask2: torch.Tensor | None = None
    in_place: tuple[float, float] = (float("nan"), float("nan"))
    H_in_place: torch.Tensor | None = None
    centroid_gap: float = float("nan")

    @classmethod
    def unmatched(
        cls, status: str, H: torch.Tensor, reason: str, ecc: float = float("nan"), device=None
    ) -> Match:
        """A match without correspondences (``status`` ``"no_match"`` or ``"left_view"``)."""
        uv = torch.zeros(0, 2, device=device)
        idx = torch.zeros(0, dtype=torch.long, device=device)
        return cls(status, None, H, ecc, uv, uv.clone(), idx, idx.clone(), reason)


def fit_plane(points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Least-squares plane of points ``(N, 3)``: unit normal ``(3,)`` and centroid ``(3,)``.

    The normal is the right singular vector of the centred points with the smallest singular
    value (Eqs. 8-9 of the paper), oriented toward the origin (the camera): ``n . c < 0``.
    """
    check_shape(points, "N 3", "points")
    c = points.mean(0)
    _, _, Vh = torch.linalg.svd(points - c, full_matrices=False)
    n = Vh[-1]
    n = torch.where((n * c).sum() > 0, -n, n)
    return n, c


def plane_homography(
    K1: torch.Tensor,
    K2: torch.Tensor,
    T_view1_view2: torch.Tensor,
    n1: torch.Tensor,
    c1: torch.Tensor,
) -> torch.Tensor:
    """Homography ``(3, 3)`` from view-1 to view-2 pixels induced by the plane through ``c1 (3,)``
    with normal ``n1 (3,)`` (view-1 camera frame)."""
    return _plane_homography(_homography_parts(K1, K2, T_view1_view2), n1, c1)


def _homography_parts(
    K1: torch.Tensor, K2: torch.Tensor, T_view1_view2: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """What :func:`plane_homography` takes of the cameras and the pose, float64: ``R (3, 3)``,
    ``t (3,)`` of view 1 -> view 2, ``K2 (3, 3)`` and ``K1^-1 (3, 3)`` (the same for every
    plane of a view pair)."""
    check_shape(T_view1_view2, "4 4", "T_view1_view2")
    T21 = se3_inverse(T_view1_view2.to(torch.float64))
    return T21[:3, :3], T21[:3, 3], K2.to(torch.float64), torch.linalg.inv(K1.to(torch.float64))


def _plane_homography(parts: tuple, n1: torch.Tensor, c1: torch.Tensor) -> torch.Tensor:
    """:func:`plane_homography` from :func:`_homography_parts`."""
    R, t, K2d, K1inv = parts
    n = n1.to(torch.float64)
    d = -(n * c1.to(torch.float64)).sum()  # plane n.X + d = 0 -> n.X = -d
    # X on the plane: n.X / (-d) = 1, so X2 = R X + t (n.X)/(-d)
    Hm = R + torch.outer(t, n) / (-d)
    H = K2d @ Hm @ K1inv
    return H / H[2, 2]


def centroid_rays_meet(
    K1: torch.Tensor,
    K2: torch.Tensor,
    T_view1_view2: torch.Tensor,
    uv1: torch.Tensor,
    uv2: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Where the rays of view-1 pixels and view-2 pixels meet (a solid's silhouette centroids
    seen from two views meet inside it).

    The ray of view-1 pixel ``uv1`` from camera 1 and the ray of view-2 pixel ``uv2`` from
    camera 2 (both in view 1's camera frame) are closest at two points.

    Args:
        K1, K2: ``(3, 3)`` intrinsics. T_view1_view2: ``(4, 4)``, ``p_view1 = T p_view2``.
        uv1, uv2: ``(N, 2)`` pixels.

    Returns:
        ``(X (N, 3), gap (N,))`` float64 on ``uv1``'s device: the midpoint of the two closest
        points (view-1 frame) and their distance, in metres (NaN for parallel rays).
    """
    check_shape(uv1, "N 2", "uv1")
    check_shape(uv2, "N 2", "uv2")
    dev = uv1.device
    T = T_view1_view2.to(device=dev, dtype=torch.float64)
    ones = torch.ones_like(uv1[:, :1], dtype=torch.float64)
    d1 = (
        torch.cat([uv1.to(torch.float64), ones], -1)
        @ torch.linalg.inv(K1.to(device=dev, dtype=torch.float64)).T
    )
    d2 = (
        torch.cat([uv2.to(device=dev, dtype=torch.float64), ones], -1)
        @ torch.linalg.inv(K2.to(device=dev, dtype=torch.float64)).T
        @ T[:3, :3].T
    )
    o2 = T[:3, 3]
    w = -o2  # o1 - o2, o1 = 0
    a, b, c = (d1 * d1).sum(-1), (d1 * d2).sum(-1), (d2 * d2).sum(-1)
    dd, e = d1 @ w, d2 @ w
    den = a * c - b * b
    ok = den.abs() > 1e-12
    den = torch.where(ok, den, torch.ones_like(den))
    s = (b * e - c * dd) / den
    u = (a * e - b * dd) / den
    p1 = s[:, None] * d1
    p2 = o2 + u[:, None] * d2
    nan = torch.full_like(s, float("nan"))
    X = torch.where(ok[:, None], 0.5 * (p1 + p2), nan[:, None])
    gap = torch.where(ok, (p1 - p2).norm(dim=-1), nan)
    return X, gap


def centroid_height(
    K1: torch.Tensor,
    K2: torch.Tensor,
    T_view1_view2: torch.Tensor,
    uv1: torch.Tensor,
    uv2: torch.Tensor,
    normal: torch.Tensor,
    offset: torch.Tensor | float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Height above a plane and gap of the two-ray triangulation of matched pixels
    (:func:`centroid_rays_meet`): ``height = normal . X + offset`` for the rays' meeting point
    ``X`` (the plane ``normal . X + offset = 0``, ``normal`` toward the camera), ``gap`` the
    distance between the rays' closest points.

    Args:
        K1, K2: ``(3, 3)`` intrinsics. T_view1_view2: ``(4, 4)``, ``p_view1 = T p_view2``.
        uv1, uv2: ``(N, 2)`` pixels. normal: ``(3,)`` unit normal; offset: scalar.

    Returns:
        ``(height (N,), gap (N,))`` in metres, in ``uv1``'s device and (floating) dtype,
        computed in float64 (NaN for parallel rays).
    """
    X, gap = centroid_rays_meet(K1, K2, T_view1_view2, uv1, uv2)
    dev = uv1.device
    n = normal.to(device=dev, dtype=torch.float64)
    off = torch.as_tensor(offset, dtype=torch.float64, device=dev)
    height = X @ n + off
    out = uv1.dtype if uv1.is_floating_point() else torch.float64
    return height.to(out), gap.to(out)


def apply_homography(H: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """Map pixels ``uv (N, 2)`` by ``H (3, 3)``; returns ``(N, 2)`` in ``uv``'s dtype."""
    check_shape(uv, "N 2", "uv")
    Hd = H.to(device=uv.device, dtype=torch.float64)
    x = (
        torch.cat([uv.to(torch.float64), torch.ones_like(uv[:, :1], dtype=torch.float64)], -1)
        @ Hd.T
    )
    return (x[:, :2] / x[:, 2:].clamp_min(1e-12)).to(uv.dtype)


def _to_u8_mask(mask: torch.Tensor, margin: int) -> np.ndarray:
    m = mask.detach().cpu().numpy().astype(np.uint8)
    if margin > 0:
        m = cv2.dilate(
            m, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * margin + 1, 2 * margin + 1))
        )
    return m


def _warp_mask(mask: np.ndarray, H: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    return cv2.warpPerspective(mask, H, (shape[1], shape[0]), flags=cv2.INTER_NEAREST) > 0


def _inside_fraction(mask1: np.ndarray, H: np.ndarray, shape2: tuple[int, int]) -> float:
    ys, xs = np.nonzero(mask1)
    pts = np.stack([xs, ys, np.ones_like(xs)], 0).astype(np.float64)
    w = H @ pts
    z = w[2]
    ok = z > 1e-9
    u, v = w[0] / np.where(ok, z, 1), w[1] / np.where(ok, z, 1)
    inside = ok & (u >= -0.5) & (u <= shape2[1] - 0.5) & (v >= -0.5) & (v <= shape2[0] - 0.5)
    return float(inside.mean()) if inside.size else 0.0


def correspondences(
    H: torch.Tensor,
    mask1: torch.Tensor,
    mask2: torch.Tensor,
    valid1: torch.Tensor,
    valid2: torch.Tensor,
    max_dist: float = 2.0,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Eq. 1: pair each valid view-1 region pixel with the nearest valid view-2 region pixel to its
    homography image.

    Args:
        H: ``(3, 3)`` view-1 -> view-2 homography.
        mask1, valid1: ``(H1, W1)`` bool region and valid-3D masks of view 1.
        mask2, valid2: ``(H2, W2)`` bool of view 2.
        max_dist: pairs farther than this (pixels) are dropped.

    Returns:
        ``uv1 (M, 2)``, ``uv2 (M, 2)`` float pixel coordinates and ``idx1 (M,)``, ``idx2 (M,)``
        flat indices.
    """
    check_shape(mask1, "H W", "mask1")
    check_shape(mask2, "H W", "mask2")
    dev = mask1.device
    W1, W2 = mask1.shape[1], mask2.shape[1]
    idx1 = torch.nonzero((mask1 & valid1).reshape(-1)).squeeze(-1)
    idx2 = torch.nonzero((mask2 & valid2).reshape(-1)).squeeze(-1)
    empty = torch.zeros(0, 2, device=dev)
    if idx1.numel() == 0 or idx2.numel() == 0:
        e = torch.zeros(0, dtype=torch.long, device=dev)
        return empty, empty, e, e
    uv1 = torch.stack([idx1 % W1, idx1 // W1], -1).to(torch.float32)
    uv2_all = torch.stack([idx2 % W2, idx2 // W2], -1).to(torch.float32)
    pred = apply_homography(H, uv1)
    dist = torch.cdist(pred, uv2_all)
    dmin, arg = dist.min(-1)
    keep = dmin <= max_dist
    return uv1[keep], uv2_all[arg[keep]], idx1[keep], idx2[arg[keep]]


def _moments(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ys, xs = np.nonzero(mask)
    p = np.stack([xs, ys], 1).astype(np.float64)
    c = p.mean(0)
    cov = np.cov((p - c).T) + 0.25 * np.eye(2)  # + pixel footprint
    return c, cov


def moment_affine(
    mask_a: np.ndarray,
    mask_b: np.ndarray,
    moments_a: tuple | None = None,
    moments_b: tuple | None = None,
) -> np.ndarray:
    """Affine ``(2, 3)`` taking region ``a`` onto region ``b`` (``(H, W)`` bool each) by their
    first and second moments (centroids matched, covariances mapped through their Cholesky
    factors). ``moments_a``, ``moments_b``: the regions' moments (centroid ``(2,)``, covariance
    ``(2, 2)``) if already computed."""
    ca, Ca = _moments(mask_a) if moments_a is None else moments_a
    cb, Cb = _moments(mask_b) if moments_b is None else moments_b
    A = np.linalg.cholesky(Cb) @ np.linalg.inv(np.linalg.cholesky(Ca))
    return np.hstack([A, (cb - A @ ca)[:, None]])


def _masked_ncc(a: np.ndarray, b: np.ndarray, m: np.ndarray) -> float:
    """Normalised cross-correlation of ``a`` and ``b`` (same shape) over the pixels ``m``."""
    x, y = a[m].astype(np.float64), b[m].astype(np.float64)
    if x.size < 3:
        return float("nan")
    x, y = x - x.mean(), y - y.mean()
    den = float(np.sqrt((x * x).sum() * (y * y).sum()))
    return float((x * y).sum() / den) if den > 0 else float("nan")


def template_blur(img: np.ndarray, blur: int) -> np.ndarray:
    """``img (H, W)`` blurred for the template correlations (:func:`template_scores`, the
    in-place and self-shifted correlations): a Gaussian of ``2 blur + 1`` px, its sigma from the
    kernel size (OpenCV's rule); unchanged for ``blur <= 0``. Same shape. (The ECC refinement
    passes ``blur`` to OpenCV as its own filter size, a ``blur`` px kernel.)"""
    if blur <= 0:
        return img
    k = 2 * int(blur) + 1
    return cv2.GaussianBlur(img, (k, k), 0)


def in_place_correlation(
    tmpl_w: np.ndarray,
    inp: np.ndarray,
    tmask_w: np.ndarray,
    imask: np.ndarray,
    shift: float,
    blur: int,
) -> tuple[float, float]:
    """``(ncc_in_place, ncc_self_shifted)``: the correlation of the template pre-warped by the
    plane homography with view 2 at its predicted place, and the lowest correlation of the
    template with itself shifted by ``shift`` px along x or y (both on the template mask's box,
    blurred by :func:`template_blur`)."""
    ys, xs = np.nonzero(tmask_w)
    if xs.size < 3:
        return float("nan"), float("nan")
    s = int(round(shift))
    m = 2 * int(blur) + 3 + s
    H, W = tmask_w.shape
    y0, y1 = max(int(ys.min()) - m, 0), min(int(ys.max()) + m + 1, H)
    x0, x1 = max(int(xs.min()) - m, 0), min(int(xs.max()) + m + 1, W)
    a = tmpl_w[y0:y1, x0:x1]
    b = inp[y0:y1, x0:x1]
    a, b = template_blur(a, blur), template_blur(b, blur)
    tm = tmask_w[y0:y1, x0:x1] > 0
    ncc0 = _masked_ncc(a, b, tm & (imask[y0:y1, x0:x1] > 0))
    auto = []
    for dy, dx in ((0, s), (0, -s), (s, 0), (-s, 0)):
        sh = np.roll(a, (dy, dx), axis=(0, 1))
        auto.append(_masked_ncc(a, sh, tm))
    return ncc0, float(np.nanmin(auto)) if np.isfinite(auto).any() else float("nan")


def _ecc_crop(tmpl: np.ndarray, tmask: np.ndarray, blur: int) -> tuple | None:
    """The template and its mask cropped to the mask's box (plus ``2 blur + 3`` px for the
    blur), and the crop's offset ``(x0, y0)``; None for an empty mask. The same for every ECC
    run of one template: :func:`_align` makes it once for all its starts and motions."""
    rows, cols = np.flatnonzero(tmask.any(1)), np.flatnonzero(tmask.any(0))
    if cols.size == 0:
        return None
    m = 2 * int(blur) + 3
    x0, y0 = max(int(cols[0]) - m, 0), max(int(rows[0]) - m, 0)
    x1, y1 = min(int(cols[-1]) + m + 1, tmask.shape[1]), min(int(rows[-1]) + m + 1, tmask.shape[0])
    return (
        np.ascontiguousarray(tmpl[y0:y1, x0:x1]),
        np.ascontiguousarray(tmask[y0:y1, x0:x1]),
        x0,
        y0,
    )


def _ecc(tmpl, inp, tmask, imask, W, motion, crit, blur, crop=None):
    # ECC works on the template's grid: it is cropped to the template mask's box (plus a margin
    # for the blur), the warp being composed with the crop's offset, so the cost follows the
    # candidate's size rather than the image's (the masked objective is the same); ``crop``:
    # :func:`_ecc_crop` of ``tmpl`` and ``tmask``, if already made
    crop = _ecc_crop(tmpl, tmask, blur) if crop is None else crop
    if crop is None:
        return None, float("nan")
    tc, mc, x0, y0 = crop
    T_o = np.array([[1.0, 0.0, x0], [0.0, 1.0, y0], [0.0, 0.0, 1.0]])
    W3 = np.vstack([W[:2], [0, 0, 1.0]]) if W.shape[0] == 2 else W
    Wc = W3 @ T_o
    init = Wc[:2] if motion != cv2.MOTION_HOMOGRAPHY else Wc / Wc[2, 2]
    try:
        ecc, Wn = cv2.findTransformECCWithMask(
            tc, inp, mc, imask, init.astype(np.float32).copy(), motion, crit, blur
        )
    except cv2.error:
        return None, float("nan")
    Wn = Wn.astype(np.float64)
    H = Wn if Wn.shape == (3, 3) else np.vstack([Wn, [0, 0, 1.0]])
    # the crop's offset undone (its inverse, a translation, is exact)
    H = H @ np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
    if not np.isfinite(H).all() or abs(H[2, 2]) < 1e-9:
        return None, float("nan")
    H = H / H[2, 2]
    sv = np.linalg.svd(H[:2, :2], compute_uv=False)
    if sv.min() < 0.5 or sv.max() > 2.0 or np.abs(H[2, :2]).max() > 0.01:
        return None, float("nan")  # degenerate or wildly perspective
    return H, float(ecc)


def padded_view2(inp: np.ndarray, radius: float, blur: int) -> np.ndarray:
    """View 2 ``inp (H, W)`` as :func:`template_scores` searches it: blurred by
    :func:`template_blur` and padded by ``ceil(radius)`` px with the table's level (1),
    ``(H + 2r, W + 2r)`` (the same for every candidate of a view pair: computed once by
    :class:`MatchContext`)."""
    r = int(np.ceil(radius))
    b = template_blur(inp, blur)
    return cv2.copyMakeBorder(b, r, r, r, r, cv2.BORDER_CONSTANT, value=1.0)


def template_scores(
    tmpl_w: np.ndarray,
    inp: np.ndarray,
    tmask_w: np.ndarray,
    radius: float,
    blur: int,
    padded: np.ndarray | None = None,
) -> np.ndarray | None:
    """The score map of the pre-warped template (``(H, W)``, masked by ``tmask_w``) over view 2
    ``inp (H, W)``: OpenCV's masked ``TM_CCOEFF_NORMED`` on the blurred images, one score per
    translation ``(dx, dy)`` within ``radius`` px of the prediction, as a ``(2r + 1, 2r + 1)``
    float array (``r = ceil(radius)``; entry ``[dy + r, dx + r]``; -1 outside the disc, where
    the score is undefined, and where the template is empty or flat: None). ``padded``:
    :func:`padded_view2` of ``inp`` with the same ``radius`` and ``blur``, if already made."""
    ys, xs = np.nonzero(tmask_w)
    if xs.size < 3:
        return None
    r = int(np.ceil(radius))
    y0, y1, x0, x1 = int(ys.min()), int(ys.max()) + 1, int(xs.min()), int(xs.max()) + 1
    a = template_blur(tmpl_w, blur)
    # the search window, padded with the table's level (1) where it leaves the image
    pad = padded_view2(inp, radius, blur) if padded is None else padded
    win = pad[y0 : y1 + 2 * r, x0 : x1 + 2 * r]
    t = np.ascontiguousarray(a[y0:y1, x0:x1])
    m = np.ascontiguousarray((tmask_w[y0:y1, x0:x1] > 0).astype(np.float32))
    if float(t[m > 0].std()) < 1e-6:
        return None
    res = cv2.matchTemplate(win, t, cv2.TM_CCOEFF_NORMED, mask=m)
    res = np.where(np.isfinite(res), res, -1.0)
    dy, dx = np.mgrid[-r : r + 1, -r : r + 1]
    return np.where(dx**2 + dy**2 <= radius**2, res, -1.0)


def template_peak(
    tmpl_w: np.ndarray,
    inp: np.ndarray,
    tmask_w: np.ndarray,
    radius: float,
    blur: int,
    padded: np.ndarray | None = None,
) -> tuple[np.ndarray, float] | None:
    """The translation ``(dx, dy)`` (px) within ``radius`` of the prediction at which the
    pre-warped template (``(H, W)``, masked by ``tmask_w``) correlates best with view 2
    (the maximum of :func:`template_scores`; ``padded`` as there), and that correlation; None
    when the template is empty."""
    res = template_scores(tmpl_w, inp, tmask_w, radius, blur, padded)
    if res is None:
        return None
    r = (res.shape[0] - 1) // 2
    iy, ix = np.unravel_index(int(np.argmax(res)), res.shape)
    return np.array([ix - r, iy - r], dtype=np.float64), float(res[iy, ix])


def _align(
    tmpl,
    inp,
    tmask,
    imask,
    shift,
    crit,
    blur,
    W_moments=None,
    extra=(),
    affine_only=False,
    memo: dict | None = None,
):
    """ECC from several starts -- a translation by ``shift``, the moment affine if given, and
    the translations ``extra`` -- each refined translation -> affine -> homography (a step that
    fails keeps the previous one; ``affine_only``: no homography step; ``shift`` None: no
    translation start). Returns the warp ``(3, 3)`` with the best correlation and
    that correlation, or (None, nan). ``memo``: the ECC runs already made on these arrays
    (by the arrays' identities, the start and the motion: one candidate's matching runs some
    twice, e.g. from the template's peak for two view-2 candidates), filled in; the arrays must
    not change while it is used."""
    best, best_ecc = None, -np.inf
    starts = []
    for sh in ([] if shift is None else [shift]) + list(extra):
        starts.append(
            (np.array([[1, 0, sh[0]], [0, 1, sh[1]]], dtype=np.float64), cv2.MOTION_TRANSLATION)
        )
    if W_moments is not None:
        starts.append((W_moments, cv2.MOTION_AFFINE))
    if memo is None:
        memo = {}
    ids = (id(tmpl), id(inp), id(tmask), id(imask), blur, crit)
    # the arrays held by the memo for its life: an identity it is keyed by cannot be reused by
    # another array while it lasts (a stale run returned for a new template)
    memo.setdefault(("arrays", *ids), (tmpl, inp, tmask, imask))
    crop = None
    if starts:
        crop = memo.get(("crop", *ids))
        if crop is None:
            crop = memo[("crop", *ids)] = _ecc_crop(tmpl, tmask, blur)
    for W0, first in starts:
        W, result, score = W0, None, float("nan")
        motions = (cv2.MOTION_TRANSLATION, cv2.MOTION_AFFINE, cv2.MOTION_HOMOGRAPHY)
        for motion in motions[:2] if affine_only else motions:
            if motion < first:
                continue
            key = (*ids, motion, W.shape, np.ascontiguousarray(W, dtype=np.float64).tobytes())
            if key not in memo:
                memo[key] = _ecc(tmpl, inp, tmask, imask, W, motion, crit, blur, crop)
            H, ecc = memo[key]
            if H is None:
                break
            result, score, W = H, ecc, H[:2]
        if result is not None and score > best_ecc:
            best, best_ecc = result, score
    return (best, best_ecc) if best is not None else (None, float("nan"))


def _mask_images(
    m1w: np.ndarray, masks2: list[np.ndarray], margin: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The images of the mask alignment: the pre-warped view-1 region ``(H, W)`` float32, the
    union of the view-2 candidates ``(H, W)`` float32 and the template mask (the region dilated
    by ``margin`` px, so that its outline lies inside)."""
    a = m1w.astype(np.float32)
    b = np.zeros_like(a)
    for mk in masks2:
        b[mk] = 1.0
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * margin + 1, 2 * margin + 1))
    tm = cv2.dilate(m1w.astype(np.uint8), k)
    return a, b, tm


def _framed(mask: np.ndarray, margin: int) -> bool:
    """Whether the region ``mask (H, W)`` is non-empty and keeps ``margin`` px from the image
    border (a region the frame cuts has the frame's outline, not the shadow's)."""
    ys, xs = np.nonzero(mask)
    H, W = mask.shape
    return bool(
        xs.size
        and xs.min() >= margin
        and ys.min() >= margin
        and xs.max() < W - margin
        and ys.max() < H - margin
    )


def _reachable(
    seg2,
    masks2: list[np.ndarray],
    m1w: np.ndarray,
    c_pred: np.ndarray,
    radius: float,
    memo: dict | None = None,
    moments2: dict | None = None,
):
    """``(k, shift, mask2_k, moment start)`` of each view-2 candidate whose centroid lies within
    ``radius`` px of the predicted place ``c_pred`` (the moment start: None for tiny masks;
    ``memo``: the moment starts already computed for this ``m1w``, by ``k``, filled in, and
    ``m1w``'s own moments under the key ``"own"``; ``moments2``: the view-2 masks' moments by
    ``k``, filled in: the same for every view-1 candidate of the pair)."""
    for k, c2 in enumerate(seg2.candidates):
        shift = np.array(c2.centroid) - c_pred
        if np.hypot(*shift) > radius:
            continue
        m2k = masks2[k]
        if memo is not None and k in memo:
            W_mom = memo[k]
        else:
            W_mom = None
            if m1w.sum() >= 3 and m2k.sum() >= 3:
                own = memo.get("own") if memo is not None else None
                if own is None:
                    own = _moments(m1w)
                    if memo is not None:
                        memo["own"] = own
                mk = moments2.get(k) if moments2 is not None else None
                if mk is None:
                    mk = _moments(m2k)
                    if moments2 is not None:
                        moments2[k] = mk
                W_mom = moment_affine(m1w, m2k, own, mk)
            if memo is not None:
                memo[k] = W_mom
        yield k, shift, m2k, W_mom


def _compose(Hw: np.ndarray, Hn: np.ndarray) -> np.ndarray:
    """The alignment ``Hw`` after the plane homography ``Hn``, normalised (``H[2, 2] = 1``)."""
    H = Hw @ Hn
    return H / H[2, 2]


def _warped_region(m1: np.ndarray, Hfull: np.ndarray, shape2: tuple[int, int], area1: float, p):
    """The view-1 region ``m1`` warped into view 2 by ``Hfull``, or why the warp is refused:
    ``"left_view"`` (less than ``min_inside`` of it lands in view 2) or ``"area"`` (its area
    changes by more than 3x, or it shrinks below ``min_warped_area`` px)."""
    if _inside_fraction(m1, Hfull, shape2) < p.min_inside:
        return "left_view"
    warped = _warp_mask(m1, Hfull, shape2)
    ratio = float(warped.sum()) / max(area1, 1.0)
    if not (0.33 < ratio < 3.0) or warped.sum() < p.min_warped_area:
        return "area"
    return warped


def _grown_target(warped: np.ndarray, masks2: list[np.ndarray], k: int) -> tuple[np.ndarray, float]:
    """The view-2 region matched by an alignment: candidate ``k`` and every other view-2 piece
    mostly inside the aligned region ``warped (H, W)`` (a glass that view 2 segmented in
    several pieces, or joined to a piece of its background), and the fraction of ``warped``
    inside it."""
    m2 = masks2[k].copy()
    if len(masks2) > 1:
        # every piece's pixels inside the aligned region at once (the same counts as one by one)
        ys, xs = np.nonzero(warped)
        inside = np.stack([mj[ys, xs] for mj in masks2]).sum(1)
        for j, mj in enumerate(masks2):
            if j != k and inside[j] >= 0.5 * mj.sum():
                m2 |= mj
    return m2, float((warped & m2).sum()) / max(int(warped.sum()), 1)


def trimmed_target(
    m2: np.ndarray, m1: np.ndarray, Hfull: np.ndarray, p: MatchParams, target: np.ndarray | None
) -> np.ndarray:
    """The matched view-2 region ``m2`` ``(H2, W2)`` bool, cut to its part under the view-1
    region ``m1`` ``(H1, W1)`` (uint8 or bool) warped by ``Hfull`` (3, 3) and dilated by
    ``p.template_margin`` px, when ``m2`` is the one view-2 candidate ``target`` ``(H2, W2)``
    bool (no other piece grown in: a shadow view 2 holds in pieces is left to
    ``split_by_view2``) and holds at least ``p.trim_joined_target`` times the warped region's
    pixels (``MatchParams.trim_joined_target``; 0: ``m2`` unchanged). A region of fewer than
    ``p.min_warped_area`` pixels after the cut keeps ``m2`` whole; so does a match with no
    view-2 candidate (``target`` None)."""
    if p.trim_joined_target <= 0 or target is None or bool((m2 & ~target).any()):
        return m2
    warped = _warp_mask(m1, Hfull, m2.shape)
    n_w = int(warped.sum())
    if n_w == 0 or int(m2.sum()) < p.trim_joined_target * n_w:
        return m2
    r = max(int(p.template_margin), 0)
    kf = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    cut = m2 & (cv2.dilate(warped.astype(np.uint8), kf) > 0)
    return cut if int(cut.sum()) >= p.min_warped_area else m2


def _refusal(ecc: float, overlap: float, below, p: MatchParams) -> str | None:
    """Why an alignment is not accepted (the first test it fails: ``min_ecc``, ``min_overlap``,
    then ``below()``, called only when the others pass), or None."""
    if ecc < p.min_ecc:
        return "ecc"
    if overlap < p.min_overlap:
        return "overlap"
    if below():
        return "below the table"
    return None


def _best_accepted(accepted: list[tuple], centroid_gap: Callable, tie: float) -> tuple:
    """The alignment kept of several accepted ones ``(kind, k, H, ecc, ...)``: the highest ECC;
    with ``tie > 0``, the highest among those whose centroid rays pass within ``tie`` of the
    nearest-passing one (the same solid seen twice: its centroid rays pass nearest each other)."""
    best = max(accepted, key=lambda a: a[3])
    if tie > 0 and len(accepted) > 1:
        gaps = [centroid_gap(a[2]) for a in accepted]
        g0 = min(gaps)
        best = max((a for a, g in zip(accepted, gaps) if g <= g0 + tie), key=lambda a: a[3])
    return best


@dataclass
class MatchContext:
    """What :func:`match_candidate` reads of a view pair, converted once for all its candidates
    (NumPy images and masks; see :func:`match_context`).

    Attributes:
        tmpl: ``(H, W)`` float32 view 1's flat-fielded amplitude (the template's image).
        inp: ``(H, W)`` float32 view 2's flat-fielded amplitude.
        imask: ``(H, W)`` uint8 view 2's valid pixels less its ignored ones.
        ignore1: ``(H, W)`` bool view 1's ignored pixels, or None.
        masks2: view 2's candidate masks, ``(H, W)`` bool each.
        grow2: the pieces a target grows by (``masks2`` and, with ``grow_omitted``, the regions
            omitted for their shape).
        padded: :func:`padded_view2` of ``inp`` (``search_radius``, ``ecc_blur``).
        homography: the plane homographies' parts of the cameras and pose, computed once.
        moments2: the moments of ``masks2`` by index, computed once (for the moment starts).
    """

    tmpl: np.ndarray
    inp: np.ndarray
    imask: np.ndarray
    ignore1: np.ndarray | None
    masks2: list[np.ndarray]
    grow2: list[np.ndarray]
    padded: np.ndarray
    homography: dict = field(default_factory=dict)
    moments2: dict = field(default_factory=dict)

    def homography_parts(self, K1: torch.Tensor, K2: torch.Tensor, T: torch.Tensor) -> tuple:
        """:func:`_homography_parts` of these tensors, computed once."""
        key = (id(K1), id(K2), id(T))
        if key not in self.homography:
            self.homography[key] = (K1, K2, T, _homography_parts(K1, K2, T))
        return self.homography[key][3]


def match_context(
    frame2: ToFFrame,
    seg2: Segmentation,
    enhanced1: torch.Tensor,
    params: MatchParams | None = None,
    ignore: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> MatchContext:
    """The :class:`MatchContext` of a view pair: ``frame2``, its segmentation ``seg2``, view 1's
    ``enhanced1 (H, W)`` and the ``ignore`` masks, as :func:`match_candidate` takes them."""
    p = params or MatchParams()
    imask = frame2.valid.cpu().numpy().astype(np.uint8)
    ignore1 = None
    if ignore is not None:
        ignore1 = ignore[0].cpu().numpy()
        imask = imask & ~ignore[1].cpu().numpy()
    inp = seg2.enhanced.detach().cpu().numpy().astype(np.float32)
    masks2 = [c.mask.detach().cpu().numpy() for c in seg2.candidates]
    grow2 = masks2 + (
        [c.mask.detach().cpu().numpy() for c in seg2.omitted if c.omitted == "convexity"]
        if p.grow_omitted
        else []
    )
    return MatchContext(
        tmpl=enhanced1.detach().cpu().numpy().astype(np.float32),
        inp=inp,
        imask=imask,
        ignore1=ignore1,
        masks2=masks2,
        grow2=grow2,
        padded=padded_view2(inp, p.search_radius, p.ecc_blur),
    )


def match_candidate(
    frame1: ToFFrame,
    frame2: ToFFrame,
    cand: Candidate,
    seg2: Segmentation,
    T_view1_view2: torch.Tensor,
    enhanced1: torch.Tensor,
    params: MatchParams | None = None,
    ignore: tuple[torch.Tensor, torch.Tensor] | None = None,
    table_normal: torch.Tensor | None = None,
    table_offset: torch.Tensor | float | None = None,
    trace: list[dict] | None = None,
    context: MatchContext | None = None,
    exclude: frozenset[int] = frozenset(),
) -> Match:
    """Match one view-1 candidate into view 2 (see the module docstring).

    Args:
        frame1, frame2: the two frames.
        cand: a candidate of view 1.
        seg2: the segmentation of view 2.
        T_view1_view2: ``(4, 4)`` relative pose, ``p_view1 = T @ p_view2``.
        enhanced1: ``(H, W)`` flat-fielded amplitude of view 1 (``Segmentation.enhanced``).
        params: settings.
        ignore: per view, ``(H, W)`` bool pixels that take no part in the alignment (an
            object's own surface standing above the table: it moves with the object, not with
            the shadow, and a bright cup next to a glass would dominate the correlation).
        table_normal: ``(3,)`` unit normal of view 1's table plane (view-1 camera frame); with
            ``params.table_plane`` the homography's plane is the one through the candidate's
            median measured point with this normal.
        table_offset: the offset ``d`` of view 1's table plane ``normal . X + d = 0``; with
            ``table_normal`` an alignment whose centroid rays meet more than
            ``params.max_centroid_below`` below the table is refused (a mismatch).
        trace: when a list, one dict per alignment tried is appended to it (a diagnostic:
            ``start`` -- ``"intensity"``, ``"outline"``, ``"band"`` (``outline_band``) or
            ``"image"`` --, the view-2 candidate ``k`` (None for the image), ``ecc``,
            ``overlap``, the centroid rays' ``height`` above the table and ``gap`` (m, NaN
            without the table), and ``refused``: why it was not accepted, or None), and one
            ``{"start": "in_place", ...}`` per in-place test with its two correlations.
        context: :func:`match_context` of ``frame2``, ``seg2``, ``enhanced1``, ``params`` and
            ``ignore`` (the same result, the conversions done once per view pair); None:
            made here.
        exclude: view-2 candidate indices no alignment may land on (given to another view-1
            candidate, ``one_to_one_shared``); they still grow a target that covers them.
    """
    p = params or MatchParams()
    ctx = context if context is not None else match_context(frame2, seg2, enhanced1, p, ignore)
    dev = frame1.amplitude.device
    shape2 = (frame2.height, frame2.width)
    valid1 = frame1.valid
    q = frame1.points[cand.mask & valid1]
    if q.shape[0] < 3:
        return Match.unmatched(
            "no_match", torch.eye(3, dtype=torch.float64), "no 3D points", device=dev
        )
    if p.table_plane and table_normal is not None:
        # the shadow's points lie on a plane parallel to the table (they report the table
        # behind the glass): its normal is the table's, measured on thousands of points
        n1 = table_normal.to(device=q.device, dtype=torch.float64)
        n1 = n1 / n1.norm()
        c1 = q.to(torch.float64).median(0).values
        n1 = torch.where((n1 * c1).sum() > 0, -n1, n1)
    else:
        n1, c1 = fit_plane(q.to(torch.float64))
    parts = ctx.homography_parts(frame1.K, frame2.K, T_view1_view2)
    H_plane = _plane_homography(parts, n1, c1).cpu()
    Hn = H_plane.numpy()
    m1 = cand.mask.detach().cpu().numpy().astype(np.uint8)
    if _inside_fraction(m1, Hn, shape2) < p.min_inside:
        return Match.unmatched("left_view", H_plane, "predicted region outside view 2", device=dev)
    c_pred = apply_homography(H_plane, torch.tensor([cand.centroid], dtype=torch.float64))[
        0
    ].numpy()
    tmpl, inp = ctx.tmpl, ctx.inp
    # the template is pre-warped into view 2 by the plane homography, so the residual warp that
    # ECC estimates is close to a translation (well conditioned even for small regions)
    W2, H2 = shape2[1], shape2[0]
    tmpl_w = cv2.warpPerspective(tmpl, Hn, (W2, H2), flags=cv2.INTER_LINEAR, borderValue=1.0)
    tm1 = _to_u8_mask(cand.mask, p.template_margin)
    imask = ctx.imask
    if ctx.ignore1 is not None:
        tm1 = tm1 & ~(ctx.ignore1 & ~m1.astype(bool))
    tmask_w = cv2.warpPerspective(tm1.astype(np.uint8), Hn, (W2, H2), flags=cv2.INTER_NEAREST)

    def seen_in_place(tmpl_h: np.ndarray, tmask_h: np.ndarray, H_m: torch.Tensor, where: str):
        """The ``in_place`` Match when the template warped into view 2 (``tmpl_h``, its mask
        ``tmask_h``) correlates there at least as well as shifted, else the correlations."""
        ip = in_place_correlation(tmpl_h, inp, tmask_h, imask, p.in_place_shift, p.ecc_blur)
        if trace is not None:
            trace.append({"start": "in_place", "plane": where or "own", "ncc": ip})
        if not ip[0] >= ip[1]:  # NaN correlations (nothing to compare) are not in place
            return None, ip
        m = Match.unmatched(
            "in_place",
            H_m,
            f"seen in place {where}in view 2 (correlation {ip[0]:.2f} >= {ip[1]:.2f} "
            f"of the template shifted {p.in_place_shift:g} px)",
            device=dev,
        )
        m.in_place = ip
        return m, ip

    in_place = (float("nan"), float("nan"))
    if p.in_place_shift > 0:
        # the surface is seen where it was measured, within the offset check's threshold
        m, in_place = seen_in_place(tmpl_w, tmask_w, H_plane, "")
        if m is not None:
            return m
        if p.in_place_table and table_normal is not None and table_offset is not None:
            # a mark or a dark patch lies on the table itself: the table's plane (fitted on
            # thousands of points) carries it to its place in view 2 even where multipath puts
            # its own few points behind the table (a dark region's range is lengthened most)
            nt = table_normal.to(dtype=torch.float64).cpu()
            ct = -torch.as_tensor(table_offset, dtype=torch.float64).cpu() * nt
            H_tab = _plane_homography(parts, nt, ct).cpu().numpy()
            tmpl_t = cv2.warpPerspective(
                tmpl, H_tab, (W2, H2), flags=cv2.INTER_LINEAR, borderValue=1.0
            )
            tmask_t = cv2.warpPerspective(
                tm1.astype(np.uint8), H_tab, (W2, H2), flags=cv2.INTER_NEAREST
            )
            m, _ = seen_in_place(tmpl_t, tmask_t, torch.from_numpy(H_tab), "on the table's plane ")
            if m is not None:
                return m
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, p.ecc_iterations, p.ecc_epsilon)
    area1 = float(m1.sum())
    uv_c = torch.tensor([cand.centroid], dtype=torch.float64)
    check_below = (
        table_normal is not None and table_offset is not None and np.isfinite(p.max_centroid_below)
    )

    def centroid_gap(Hfull: np.ndarray) -> float:
        """The distance (m) between the rays of the centroid and of its image under ``Hfull``."""
        uv2 = apply_homography(torch.from_numpy(Hfull), uv_c)
        _, g = centroid_height(
            frame1.K, frame2.K, T_view1_view2.cpu(), uv_c, uv2, table_normal.cpu(), 0.0
        )
        return float(g[0]) if torch.isfinite(g[0]) else float("inf")

    def below_table(Hfull: np.ndarray) -> bool:
        """Whether the centroid and its image under ``Hfull`` triangulate below the table (a
        solid's silhouette matched to another object's)."""
        if not check_below:
            return False
        uv2 = apply_homography(torch.from_numpy(Hfull), uv_c)
        h, _ = centroid_height(
            frame1.K,
            frame2.K,
            T_view1_view2.cpu(),
            uv_c,
            uv2,
            table_normal.cpu(),
            torch.as_tensor(table_offset).cpu(),
        )
        return bool(h[0] < -p.max_centroid_below)

    def record(start: str, k, Hfull, ecc: float, overlap: float, refused: str | None) -> None:
        """One alignment tried, into ``trace`` (the margins of each acceptance test)."""
        if trace is None:
            return
        h = g = float("nan")
        if Hfull is not None and table_normal is not None and table_offset is not None:
            uv2 = apply_homography(torch.from_numpy(Hfull), uv_c)
            hh, gg = centroid_height(
                frame1.K,
                frame2.K,
                T_view1_view2.cpu(),
                uv_c,
                uv2,
                table_normal.cpu(),
                torch.as_tensor(table_offset).cpu(),
            )
            h, g = float(hh[0]), float(gg[0])
        trace.append(
            {
                "start": start,
                "k": k,
                "ecc": float(ecc),
                "overlap": float(overlap),
                "height": h,
                "gap": g,
                "refused": refused,
            }
        )

    # the pieces a target grows by: the other candidates and, with grow_omitted, the regions
    # omitted for their shape only
    masks2, grow2 = ctx.masks2, ctx.grow2
    moments: dict = {}  # the moment start of each view-2 candidate, computed once
    eccs: dict = {}  # the ECC runs made (the arrays below stay unchanged until the end)
    best = None
    peak = None
    if p.template_search and (seg2.candidates or p.unsegmented_match):
        peak = template_peak(tmpl_w, inp, tmask_w, p.search_radius, p.ecc_blur, ctx.padded)
    m1w = cv2.warpPerspective(m1, Hn, (W2, H2), flags=cv2.INTER_NEAREST) > 0
    if peak is not None:
        # where the template's pixels land at the peak
        ys_, xs_ = np.nonzero(m1w)
        pu = np.clip(np.round(xs_ + peak[0][0]).astype(int), 0, W2 - 1)
        pv = np.clip(np.round(ys_ + peak[0][1]).astype(int), 0, H2 - 1)

    def reach():
        """:func:`_reachable` of this candidate, less the view-2 candidates in ``exclude``."""
        for item in _reachable(seg2, masks2, m1w, c_pred, p.search_radius, moments, ctx.moments2):
            if item[0] not in exclude:
                yield item

    # the pixels of the excluded view-2 candidates, once (None: nothing excluded)
    excluded_px = (
        np.logical_or.reduce([masks2[k] for k in exclude if 0 <= k < len(masks2)])
        if any(0 <= k < len(masks2) for k in exclude)
        else None
    )

    def on_excluded(m2: np.ndarray) -> bool:
        """Whether most of the view-2 region ``m2`` (H2, W2) bool lies on excluded candidates
        (an alignment to view 2's image landing on a shadow given to another candidate)."""
        if excluded_px is None:
            return False
        return 2 * int((m2 & excluded_px).sum()) > int(m2.sum())

    def peak_starts(m2k: np.ndarray) -> list:
        # the template's best place lies on this candidate (a glass that view 2 sees joined
        # to another): align from there too
        if peak is not None and pv.size and m2k[pv, pu].mean() >= p.min_overlap * 0.5:
            return [peak[0]]
        return []

    def aligned_region(start: str, k, Hw, ecc: float):
        """The view-1 region under one alignment ``Hw`` (None: diverged) onto view 2's candidate
        ``k``: ``(Hfull, warped)``, ``warped`` the (H2, W2) bool region or the reason it is
        refused (``"diverged"``, ``"left_view"``, ...), recorded with ``start``."""
        if Hw is None:
            record(start, k, None, float("nan"), float("nan"), "diverged")
            return None, "diverged"
        Hfull = _compose(Hw, Hn)
        warped = _warped_region(m1, Hfull, shape2, area1, p)
        if isinstance(warped, str):
            record(start, k, Hfull, ecc, float("nan"), warped)
        return Hfull, warped

    def rays_meet(items, max_gap: float):
        """The best of ``items`` ``(k, Hfull, ecc, m2, what)``, alignments refused by one test
        alone, whose centroid rays pass within ``max_gap`` and do not meet below the table (one
        solid's silhouette seen twice); None when there is none."""
        ok = []
        for k, Hfull, ecc, m2, what in items:
            if below_table(Hfull):
                continue
            gap = centroid_gap(Hfull)
            if gap <= max_gap:
                why = f"accepted at {what}, its centroid rays {100 * gap:.2f} cm apart"
                ok.append(("matched", k, Hfull, ecc, m2, why))
        return _best_accepted(ok, centroid_gap, p.centroid_gap_tie) if ok else None

    accepted = []
    low = []  # alignments refused by their correlation alone (low_ecc_max_gap)
    thin = []  # alignments refused by their overlap alone (low_overlap_max_gap)

    def keep_thin(start: str, k, Hfull, ecc: float, m2, overlap: float, refused) -> None:
        if (
            refused == "overlap"
            and p.low_overlap_max_gap > 0
            and check_below
            and overlap >= p.min_overlap_low
        ):
            thin.append((start, k, Hfull, ecc, m2, overlap))

    for k, shift, m2k, W_mom in reach():
        extra = peak_starts(m2k)
        Hw, ecc = _align(
            tmpl_w, inp, tmask_w, imask, shift, crit, p.ecc_blur, W_mom, extra, memo=eccs
        )
        Hfull, warped = aligned_region("intensity", k, Hw, ecc)
        if isinstance(warped, str):
            if warped == "left_view" and best is None:
                best = ("left_view", k, Hfull, ecc)
            continue
        m2, overlap = _grown_target(warped, grow2, k)
        refused = _refusal(ecc, overlap, lambda H=Hfull: below_table(H), p)
        record("intensity", k, Hfull, ecc, overlap, refused)
        if refused == "ecc" and p.low_ecc_max_gap > 0 and ecc >= p.min_ecc_low:
            low.append((k, Hfull, ecc, m2, overlap))
        keep_thin("intensity", k, Hfull, ecc, m2, overlap, refused)
        if refused:
            continue
        accepted.append(("matched", k, Hfull, ecc, m2))
    if accepted:
        best = _best_accepted(accepted, centroid_gap, p.centroid_gap_tie if check_below else 0.0)
    if (best is None or best[0] != "matched") and p.min_mask_ecc < 1 and masks2 and m1w.any():
        # no intensity alignment accepted: align the region's outline to view 2's dark regions
        # (the inside of a faint shadow changes with what lies behind the glass in each view)
        ma, mb, mt = _mask_images(m1w, masks2, 2 * p.template_margin)
        ones = np.ones_like(mt)
        for k, shift, _, W_mom in reach():
            Hw, ecc = _align(
                ma, mb, mt, ones, shift, crit, p.ecc_blur, W_mom, (), affine_only=True, memo=eccs
            )
            if Hw is None or ecc < p.min_mask_ecc:
                record("outline", k, None, ecc, float("nan"), f"mask ECC {ecc:.2f}")
                continue
            # the outline's alignment is a start for the intensity alignment, accepted by the
            # same criteria as the others (min_ecc, min_overlap)
            Hi, ecc_i = _align(
                tmpl_w, inp, tmask_w, imask, None, crit, p.ecc_blur, (Hw / Hw[2, 2])[:2], memo=eccs
            )
            if Hi is None or ecc_i < p.min_ecc:
                record(
                    "outline", k, None, ecc_i, float("nan"), "ecc" if Hi is not None else "diverged"
                )
                continue
            Hfull, warped = aligned_region("outline", k, Hi, ecc_i)
            if isinstance(warped, str):
                continue
            m2, overlap = _grown_target(warped, grow2, k)
            refused = _refusal(ecc_i, overlap, lambda H=Hfull: below_table(H), p)
            record("outline", k, Hfull, ecc_i, overlap, refused)
            if refused:
                continue
            if best is None or best[0] != "matched" or ecc_i > best[3]:
                why = f"aligned from its outline's alignment (mask ECC {ecc:.2f})"
                best = ("matched", k, Hfull, ecc_i, m2, why)
    mg = max(int(p.template_margin), 1)
    if (
        (best is None or best[0] != "matched")
        and p.outline_band > 0
        and masks2
        and _framed(m1 > 0, mg)
    ):
        # (a region the image border cuts is left out: its outline there is the frame's)
        # the outline band: the template's pixels within outline_band px of the region's
        # outline (walls and the table just outside), not its inside
        kb = cv2.getStructuringElement(
            cv2.MORPH_ELLIPSE, (2 * p.outline_band + 1, 2 * p.outline_band + 1)
        )
        band1 = (cv2.dilate(m1, kb) > 0) & ~(cv2.erode(m1, kb) > 0)
        if ignore is not None:  # an object's own surface takes no part, as in the template
            band1 &= ~(ignore[0].cpu().numpy() & ~m1.astype(bool))
        band1 = band1.astype(np.uint8)
        bmask_w = cv2.warpPerspective(band1, Hn, (W2, H2), flags=cv2.INTER_NEAREST)
        band_ok = []
        for k, shift, m2k, W_mom in reach():
            extra = peak_starts(m2k)
            Hw, ecc = _align(
                tmpl_w, inp, bmask_w, imask, shift, crit, p.ecc_blur, W_mom, extra, memo=eccs
            )
            Hfull, warped = aligned_region("band", k, Hw, ecc)
            if isinstance(warped, str):
                continue
            if not _framed(warped, mg):
                record("band", k, Hfull, ecc, float("nan"), "framed")
                continue
            m2, overlap = _grown_target(warped, grow2, k)
            refused = _refusal(ecc, overlap, lambda H=Hfull: below_table(H), p)
            if not refused and check_below and centroid_gap(Hfull) > p.outline_max_gap:
                refused = "centroid gap"
            record("band", k, Hfull, ecc, overlap, refused)
            keep_thin("band", k, Hfull, ecc, m2, overlap, refused)
            if (
                refused == "ecc"
                and p.low_ecc_band
                and p.low_ecc_max_gap > 0
                and ecc >= p.min_ecc_low
            ):
                low.append((k, Hfull, ecc, m2, overlap))
            if not refused:
                band_ok.append(
                    ("matched", k, Hfull, ecc, m2, f"aligned on its outline band (ECC {ecc:.2f})")
                )
        if band_ok:
            best = _best_accepted(band_ok, centroid_gap, p.centroid_gap_tie if check_below else 0.0)
    if (best is None or best[0] != "matched") and p.unsegmented_match and peak is not None:
        # view 2 has no candidate that aligns: align to view 2's image itself from the template's
        # best place; the view-2 region is then the aligned region's pixels closer to the
        # shadow's level (the candidate's mean enhanced ratio) than to the table's (1)
        Hi, ecc_i = _align(tmpl_w, inp, tmask_w, imask, peak[0], crit, p.ecc_blur, memo=eccs)
        if trace is not None and not (Hi is not None and ecc_i >= p.min_ecc):
            Hf = None if Hi is None else _compose(Hi, Hn)
            record("image", None, Hf, ecc_i, float("nan"), "ecc" if Hi is not None else "diverged")
        if Hi is not None and ecc_i >= p.min_ecc:
            Hfull = _compose(Hi, Hn)
            warped = _warp_mask(m1, Hfull, shape2)
            ratio = float(warped.sum()) / max(area1, 1.0)
            level = 0.5 * (1.0 + float(cand.mean_ratio))
            m2 = warped & (inp < level) & (imask > 0)
            overlap = float(m2.sum()) / max(int(warped.sum()), 1)
            if (
                _framed(m1 > 0, mg)
                and _framed(warped, mg)
                and _inside_fraction(m1, Hfull, shape2) >= p.min_inside
                and 0.33 < ratio < 3.0
                and m2.sum() >= p.min_warped_area
                and overlap >= p.min_overlap
                and not below_table(Hfull)
                and not on_excluded(m2)
            ):
                record("image", None, Hfull, ecc_i, overlap, None)
                why = f"aligned to view 2's image, no view-2 candidate (ECC {ecc_i:.2f})"
                best = ("matched", None, Hfull, ecc_i, m2, why)
            else:
                record("image", None, Hfull, ecc_i, overlap, "image region")
    if (best is None or best[0] != "matched") and p.footprint_heights and check_below and masks2:
        # one solid seen twice: for a height h, the point of the centroid's ray h above the
        # table, projected into view 2, is where its silhouette's centroid lands; from there
        # the template is aligned onto the larger view-2 region holding that place, and the
        # matched view-2 region is that region's part under the aligned footprint
        Kd1 = frame1.K.detach().cpu().to(torch.float64)
        Kd2 = frame2.K.detach().cpu().to(torch.float64)
        Td = T_view1_view2.detach().cpu().to(torch.float64)
        nt = table_normal.detach().cpu().to(torch.float64)
        off = float(torch.as_tensor(table_offset, dtype=torch.float64))
        d1 = torch.linalg.inv(Kd1) @ torch.tensor([*cand.centroid, 1.0], dtype=torch.float64)
        nd = float(nt @ d1)
        warped0 = _warp_mask(m1, Hn, shape2)
        a_w = max(int(warped0.sum()), 1)
        foot_ok = []
        tried: set = set()
        kf = cv2.getStructuringElement(  # the footprint's margin, as the template's
            cv2.MORPH_ELLIPSE, (2 * p.template_margin + 1, 2 * p.template_margin + 1)
        )
        for h in p.footprint_heights if abs(nd) > 1e-12 else ():
            X = ((h - off) / nd) * d1  # on the centroid's ray, h above the table
            x2 = Kd2 @ (Td[:3, :3].T @ (X - Td[:3, 3]))
            if float(x2[2]) <= 0:
                continue
            uv = (x2[:2] / x2[2]).numpy()
            iu, iv = int(round(float(uv[0]))), int(round(float(uv[1])))
            if not (0 <= iu < W2 and 0 <= iv < H2):
                continue
            shift = uv - c_pred
            for k, mk in enumerate(masks2):
                if k in exclude or not mk[iv, iu] or mk.sum() < p.footprint_min_ratio * a_w:
                    continue
                key = (k, int(round(float(shift[0]))), int(round(float(shift[1]))))
                if key in tried:
                    continue
                tried.add(key)
                Hw, ecc = _align(
                    tmpl_w, inp, tmask_w, imask, shift, crit, p.ecc_blur, None, memo=eccs
                )
                Hfull, warped = aligned_region("footprint", k, Hw, ecc)
                if isinstance(warped, str):
                    continue
                foot = cv2.dilate(warped.astype(np.uint8), kf) > 0
                m2 = mk & foot
                overlap = float((warped & mk).sum()) / max(int(warped.sum()), 1)
                # the correlation as low as min_ecc_low: the place rests on the geometry (the
                # centroid rays within footprint_max_gap), as for low_ecc_max_gap
                refused = _refusal(
                    ecc, overlap, lambda H=Hfull: below_table(H), replace(p, min_ecc=p.min_ecc_low)
                )
                if not refused and centroid_gap(Hfull) > p.footprint_max_gap:
                    refused = "centroid gap"
                record("footprint", k, Hfull, ecc, overlap, refused)
                keep_thin("footprint", k, Hfull, ecc, m2, overlap, refused)
                if not refused:
                    why = (
                        f"aligned from one solid's footprint {100 * h:g} cm above the table "
                        f"onto a larger view-2 region, its part under the footprint (ECC {ecc:.2f})"
                    )
                    foot_ok.append(("matched", k, Hfull, ecc, m2, why))
        if foot_ok:
            best = _best_accepted(foot_ok, centroid_gap, p.centroid_gap_tie)
    if (best is None or best[0] != "matched") and thin:
        # an alignment refused by its overlap alone whose centroid rays nearly meet: view 2
        # holds the shadow in pieces, or only its darker part
        items = [
            (k, Hfull, ecc, m2, f"a low overlap ({start} ECC {ecc:.2f}, overlap {overlap:.2f})")
            for start, k, Hfull, ecc, m2, overlap in thin
        ]
        best = rays_meet(items, p.low_overlap_max_gap) or best
    if (best is None or best[0] != "matched") and low and check_below:
        # the last resort: an alignment refused by its correlation alone whose centroid rays
        # nearly meet (one solid's silhouette seen twice)
        items = [
            (k, Hfull, ecc, m2, f"a low correlation (ECC {ecc:.2f})")
            for k, Hfull, ecc, m2, overlap in low
            if overlap >= p.min_overlap
        ]
        best = rays_meet(items, p.low_ecc_max_gap) or best
    if best is None:
        m = Match.unmatched("no_match", H_plane, "no view-2 candidate aligned", device=dev)
        m.in_place = in_place
        return m
    status, k, Hw, ecc = best[:4]
    Ht = torch.from_numpy(Hw)
    if status != "matched":
        m = Match.unmatched(status, Ht, "matched region outside view 2", ecc, device=dev)
        m.in_place = in_place
        return m
    target2 = masks2[k] if k is not None else None
    mask2 = torch.from_numpy(trimmed_target(best[4], m1, Hw, p, target2)).to(dev)
    uv1, uv2, i1, i2 = correspondences(Ht, cand.mask, mask2, valid1, frame2.valid, p.max_corr_dist)
    if uv1.shape[0] < p.min_correspondences:
        return Match(
            "no_match",
            k,
            Ht,
            ecc,
            uv1,
            uv2,
            i1,
            i2,
            f"only {uv1.shape[0]} correspondences",
            in_place=in_place,
        )
    why = best[5] if len(best) > 5 else ""
    return Match(
        "matched",
        k,
        Ht,
        ecc,
        uv1,
        uv2,
        i1,
        i2,
        why,
        mask2=mask2,
        in_place=in_place,
        H_in_place=H_plane,
        centroid_gap=centroid_gap(Hw) if check_below else float("nan"),
    )


def dark_in_place(
    region1: torch.Tensor,
    mask2: torch.Tensor,
    H_in_place: torch.Tensor,
    enhanced2: torch.Tensor,
    ignore2: torch.Tensor,
    mean_ratio: float,
    margin: int,
    min_pixels: int = 30,
) -> float:
    """How much of a matched region's own place in view 2 stays dark.

    A glass's shadow is the table seen through the glass: it moves with the glass, and the
    table it covered in view 1, seen in view 2 away from the glass, is as bright as the rest of
    the table. A region dark by its own surface (a dark band of the table, dark squares, a
    shade of the flat field) stays dark where its points are. The region ``region1 (H, W)`` is
    carried into view 2 by its own plane's homography ``H_in_place (3, 3)``; of those pixels,
    the ones not within ``margin`` px of the matched view-2 region ``mask2 (H, W)`` (where the
    moved shadow may still lie) and not in ``ignore2 (H, W)`` (an object's surface, beyond the
    table) are tested: dark when view 2's flat-fielded amplitude ``enhanced2 (H, W)`` lies
    below the mid-level ``(1 + mean_ratio) / 2`` between the region's own mean ratio and the
    table's.

    Returns:
        The share of the tested pixels that are dark, NaN when fewer than ``min_pixels``.
    """
    H2, W2 = enhanced2.shape
    m1 = region1.detach().cpu().numpy().astype(np.uint8)
    at = _warp_mask(m1, H_in_place.detach().cpu().numpy().astype(np.float64), (H2, W2))
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * margin + 1, 2 * margin + 1))
    near = cv2.dilate(mask2.detach().cpu().numpy().astype(np.uint8), k) > 0
    test = at & ~near & ~ignore2.detach().cpu().numpy().astype(bool)
    if int(test.sum()) < min_pixels:
        return float("nan")
    e = enhanced2.detach().cpu().numpy()[test]
    return float((e < 0.5 * (1.0 + float(mean_ratio))).mean())


def static_dark(
    enhanced1: torch.Tensor,
    enhanced2: torch.Tensor,
    H_table: torch.Tensor,
    level: float,
    ignore2: torch.Tensor | None = None,
) -> torch.Tensor:
    """The view-1 pixels dark in both views at the same table point.

    A surface dark by its albedo (a dark square, a dark band of the table) is dark where it
    is in both views; a glass's shadow moves with the viewpoint (except at the glass's foot).
    Each view-1 pixel is carried into view 2 by the table's homography ``H_table (3, 3)``
    (view-1 to view-2 pixels, :func:`plane_homography` of view 1's table plane) and view 2's
    flat-fielded amplitude ``enhanced2 (H2, W2)`` is read there (bilinear): a pixel is static
    dark when ``enhanced1 (H, W)`` and that reading are both below ``level``. Pixels carried
    outside view 2, or onto ``ignore2 (H2, W2)`` (an object's surface, beyond the table; read
    at the nearest pixel), are not static.

    Returns:
        ``(H, W)`` bool on ``enhanced1``'s device.
    """
    dims = check_shape(enhanced1, "H W", "enhanced1")
    d2 = check_shape(enhanced2, "H2 W2", "enhanced2")
    check_shape(H_table, "3 3", "H_table")
    if not 0.0 < level <= 1.0:
        raise ValueError(f"static_dark: expected a level in (0, 1], found {level}")
    if ignore2 is not None and tuple(ignore2.shape) != tuple(enhanced2.shape):
        raise ValueError(
            f"static_dark: expected ignore2 of enhanced2's shape {tuple(enhanced2.shape)}, "
            f"found {tuple(ignore2.shape)}"
        )
    H, W, H2, W2 = dims["H"], dims["W"], d2["H2"], d2["W2"]
    dev, dt = enhanced1.device, enhanced1.dtype
    v, u = torch.meshgrid(
        torch.arange(H, device=dev, dtype=torch.float64),
        torch.arange(W, device=dev, dtype=torch.float64),
        indexing="ij",
    )
    uv2 = apply_homography(H_table, torch.stack([u, v], -1).reshape(-1, 2)).reshape(H, W, 2)
    inside = (
        torch.isfinite(uv2).all(-1)
        & (uv2[..., 0] >= 0)
        & (uv2[..., 0] <= W2 - 1)
        & (uv2[..., 1] >= 0)
        & (uv2[..., 1] <= H2 - 1)
    )
    uv2 = torch.nan_to_num(uv2, nan=-2.0, posinf=-2.0, neginf=-2.0)
    # align_corners=True: -1 and 1 are the centres of the first and last pixels
    grid = torch.stack(
        [2 * uv2[..., 0] / max(W2 - 1, 1) - 1, 2 * uv2[..., 1] / max(H2 - 1, 1) - 1], -1
    )
    e2 = torch.nan_to_num(enhanced2.to(device=dev, dtype=dt), nan=1.0)
    at = torch.nn.functional.grid_sample(
        e2[None, None], grid[None].to(dt), mode="bilinear", align_corners=True
    )[0, 0]
    static = inside & (enhanced1 < level) & (at < level)
    if ignore2 is not None:
        ig = torch.nn.functional.grid_sample(
            ignore2.to(device=dev, dtype=dt)[None, None],
            grid[None].to(dt),
            mode="nearest",
            align_corners=True,
        )[0, 0]
        static = static & (ig < 0.5)
    return static


__all__ = [
    "MatchParams",
    "Match",
    "fit_plane",
    "plane_homography",
    "apply_homography",
    "centroid_height",
    "centroid_rays_meet",
    "correspondences",
    "match_candidate",
    "dark_in_place",
    "static_dark",
    "MatchContext",
    "match_context",
    "padded_view2",
    "template_peak",
    "template_scores",
]
