"""One view-2 shadow per view-1 candidate: the double claims of a scene's matches resolved.

Each view-1 candidate is matched into view 2 on its own (:func:`match_candidate`), so two
candidates can land on the same view-2 shadow: a glass's own shadow and a neighbour's region
whose alignment slid onto it. A shadow is the image of one solid, so at most one of them is
right. :func:`one_to_one_matches` finds the matches that land on the same view-2 candidate
*and on the same pixels of it* (their aligned regions share at least ``shared`` of the smaller
one: two pieces of one shadow that view 1 segments apart align onto different parts of view
2's whole shadow and are left to the one-solid test after the fit), gives the view-2 candidate
to the claim with the better joint cost and matches the others again without it: a loser takes
its next-best accepted alignment when that alignment's centroid rays meet as one solid's do
(within ``max_gap``) and nearer than on the shadow it lost, and keeps its own claim when there is
none (two pieces of one
shadow that share pixels, or a region whose own shadow view 2 does not give; the winner may yet
be refused by the checks, and the one-solid test after the fit reports one solid once).

The joint cost rests on the measurements the matching accepts an alignment by: the rays of a
solid's two silhouette centroids nearly meet (``Match.centroid_gap``), so the claim whose rays
pass nearest wins unless another passes within ``tie`` of it (the silhouette centroids are not
quite the images of one point); among those, the higher ECC plus the overlap of the aligned
region with the matched view-2 region.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import torch

from torchrecon.tof.match import Match, _warp_mask


def aligned_region(mask1: torch.Tensor, H: torch.Tensor, shape2: tuple[int, int]) -> np.ndarray:
    """The view-1 region ``mask1 (H1, W1)`` bool under the homography ``H (3, 3)`` (view-1
    pixels to view-2 pixels): an ``(H2, W2)`` bool array, ``shape2 = (H2, W2)``."""
    m1 = mask1.detach().cpu().numpy().astype(np.uint8)
    return _warp_mask(m1, H.detach().cpu().to(torch.float64).numpy(), shape2)


def shared_fraction(a: np.ndarray, b: np.ndarray) -> float:
    """The pixels two ``(H, W)`` bool regions share, as a fraction of the smaller one (0 when
    either is empty)."""
    n = min(int(a.sum()), int(b.sum()))
    return float((a & b).sum()) / n if n > 0 else 0.0


def claim_score(m: Match, warped: np.ndarray) -> tuple[float, float]:
    """``(centroid gap (m, inf when unknown), ECC + overlap)`` of a match whose view-1 region
    lands on ``warped (H2, W2)`` bool: the overlap is the share of ``warped`` inside the
    matched view-2 region ``m.mask2``."""
    gap = m.centroid_gap if math.isfinite(m.centroid_gap) else math.inf
    ov = 0.0
    if m.mask2 is not None:
        m2 = m.mask2.detach().cpu().numpy().astype(bool)
        ov = float((warped & m2).sum()) / max(int(warped.sum()), 1)
    ecc = m.ecc if math.isfinite(m.ecc) else -1.0
    return gap, ecc + ov


def best_claim(scores: dict[int, tuple[float, float]], tie: float) -> int:
    """The claim (a key of ``scores``, from :func:`claim_score`) with the better joint cost:
    among those whose centroid rays pass within ``tie`` (m) of the nearest-passing one, the
    highest ECC + overlap (ties: the lower key, the first view-1 candidate)."""
    g0 = min(g for g, _ in scores.values())
    near = [i for i, (g, _) in scores.items() if g <= g0 + tie or not math.isfinite(g0)]
    return max(sorted(near), key=lambda i: scores[i][1])


def one_to_one_matches(
    masks1: dict[int, torch.Tensor],
    matches: dict[int, Match],
    rematch: Callable[[int, frozenset[int]], Match],
    shape2: tuple[int, int],
    shared: float,
    tie: float,
    max_gap: float = math.inf,
    max_rounds: int = 4,
) -> dict[int, Match]:
    """The matches with every double claim of a view-2 shadow resolved (see the module).

    Args:
        masks1: per view-1 candidate index, its ``(H1, W1)`` bool region.
        matches: per view-1 candidate index, its match.
        rematch: ``rematch(i, exclude)`` matches candidate ``i`` again with the view-2
            candidates ``exclude`` left out (``match_candidate(..., exclude=...)``).
        shape2: ``(H2, W2)`` of view 2.
        shared: the least share of the smaller aligned region two claims must share to claim
            the same shadow (``MatchParams.one_to_one_shared``).
        tie: the centroid rays' tie (m, ``MatchParams.centroid_gap_tie``).
        max_gap: a loser moves to its next match only when that match's centroid rays pass
            within this (m, ``MatchParams.one_to_one_max_gap``) and no farther apart than on
            its first claim.
        max_rounds: how many times the losers are matched again (a loser's next match can
            claim another candidate's shadow and be resolved in the next round).

    Returns:
        The matches by index; a loser matched elsewhere says in its reason which view-2
        candidate went to which view-1 candidate; a loser with no other accepted alignment keeps
        its own match.
    """
    out = dict(matches)
    excluded: dict[int, set[int]] = {}
    kept: set[int] = set()  # losers with no other accepted alignment: their own match stays
    for _ in range(max_rounds):
        by_target: dict[int, list[int]] = {}
        for i, m in out.items():
            if m.status == "matched" and m.target is not None and i not in kept:
                by_target.setdefault(m.target, []).append(i)
        losers: dict[int, tuple[int, int]] = {}
        for t, idx in by_target.items():
            if len(idx) < 2:
                continue
            warped = {i: aligned_region(masks1[i], out[i].H, shape2) for i in idx}
            scores = {i: claim_score(out[i], warped[i]) for i in idx}
            claim = [i for i in idx if any(
                j != i and shared_fraction(warped[i], warped[j]) >= shared for j in idx
            )]  # fmt: skip
            if len(claim) < 2:
                continue
            w = best_claim({i: scores[i] for i in claim}, tie)
            for i in claim:
                if i != w and shared_fraction(warped[i], warped[w]) >= shared:
                    losers[i] = (t, w)
        if not losers:
            break
        for i, (t, w) in sorted(losers.items()):
            ex = excluded.setdefault(i, set())
            ex.add(t)
            m = rematch(i, frozenset(ex))
            g0 = matches[i].centroid_gap if math.isfinite(matches[i].centroid_gap) else math.inf
            if not (m.status == "matched" and m.centroid_gap <= min(max_gap, g0)):
                # nothing else accepted where one solid's centroid rays meet, nearer than on
                # the shadow it lost: the claim stays (two pieces of one shadow, or a loser
                # whose own shadow view 2 does not give; the one-solid test after the fit
                # reports one solid once)
                out[i] = matches[i]
                kept.add(i)
                continue
            note = (
                f"view-2 candidate {t} given to view-1 candidate {w}, whose claim on the same "
                "pixels has the better joint cost (centroid rays, ECC + overlap)"
            )
            out[i] = replace(m, reason=(m.reason + "; " if m.reason else "") + note)
    return out


__all__ = ["aligned_region", "best_claim", "claim_score", "one_to_one_matches", "shared_fraction"]
