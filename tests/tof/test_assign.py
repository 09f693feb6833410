"""One view-2 shadow per view-1 candidate (``torchrecon.tof.assign``): the double claims."""

from __future__ import annotations

import math

import numpy as np
import torch

from torchrecon.tof.assign import best_claim, one_to_one_matches, shared_fraction
from torchrecon.tof.match import Match

SHAPE = (40, 60)


def _box(u0: int, v0: int, w: int, h: int, shape=SHAPE) -> torch.Tensor:
    m = torch.zeros(shape, dtype=torch.bool)
    m[v0 : v0 + h, u0 : u0 + w] = True
    return m


def _shift(du: float, dv: float) -> torch.Tensor:
    return torch.tensor([[1.0, 0.0, du], [0.0, 1.0, dv], [0.0, 0.0, 1.0]], dtype=torch.float64)


def _match(target, H, ecc: float, gap: float, mask2: torch.Tensor | None) -> Match:
    m = Match.unmatched("no_match", H, "")
    if target is None:
        return m
    m.status, m.target, m.ecc, m.centroid_gap, m.mask2 = "matched", target, ecc, gap, mask2
    return m


def test_shared_fraction_is_the_share_of_the_smaller_region():
    a = np.zeros((10, 10), bool)
    b = np.zeros((10, 10), bool)
    a[0:4, 0:5] = True  # 20 px
    b[2:10, 0:5] = True  # 40 px, 10 of them in a
    assert shared_fraction(a, b) == 0.5 == shared_fraction(b, a)
    assert shared_fraction(a, np.zeros_like(a)) == 0.0


def test_the_nearest_centroid_rays_win_beyond_the_tie_then_ecc_and_overlap():
    # rays 1 cm and 4 cm apart, tie 2 cm: the nearer wins whatever its ECC
    assert best_claim({0: (0.04, 1.9), 1: (0.01, 1.2)}, 0.02) == 1
    # within the tie: the higher ECC + overlap
    assert best_claim({0: (0.025, 1.9), 1: (0.01, 1.2)}, 0.02) == 0
    # rays unknown for both: ECC + overlap alone
    assert best_claim({3: (math.inf, 1.0), 5: (math.inf, 1.4)}, 0.02) == 5
    # an exact tie goes to the first view-1 candidate
    assert best_claim({4: (0.01, 1.5), 2: (0.01, 1.5)}, 0.02) == 2


def test_a_shadow_claimed_twice_on_the_same_pixels_goes_to_the_better_claim():
    """Candidates 0 and 1 land on view-2 candidate 0's pixels (0's rays 0.5 cm apart, 1's 6 cm):
    0 keeps it, 1 is matched again without it and falls back to candidate 1; candidate 2 lands
    on another part of view-2 candidate 0 (a piece of one shadow: no shared pixels) and keeps
    its match; a loser with no other accepted alignment keeps its own claim."""
    shadow = _box(10, 10, 30, 12)
    masks1 = {0: _box(12, 12, 10, 8), 1: _box(30, 25, 10, 8), 2: _box(0, 0, 8, 6)}
    m0 = _match(0, _shift(0, 0), 0.8, 0.005, shadow)  # on its own place
    m1 = _match(0, _shift(-18, -13), 0.9, 0.06, shadow)  # slid onto 0's pixels
    m2 = _match(0, _shift(30, 14), 0.7, 0.01, shadow)  # its own part of the shadow
    calls = []

    def rematch(i: int, exclude: frozenset[int]) -> Match:
        calls.append((i, exclude))
        return _match(1, _shift(0, 0), 0.6, 0.004, _box(30, 25, 10, 8))

    out = one_to_one_matches(masks1, {0: m0, 1: m1, 2: m2}, rematch, SHAPE, 0.5, 0.02)
    assert calls == [(1, frozenset({0}))]
    assert out[0] is m0 and out[2] is m2
    assert out[1].target == 1 and "view-2 candidate 0 given to view-1 candidate 0" in out[1].reason

    def none_left(i: int, exclude: frozenset[int]) -> Match:
        return _match(None, _shift(0, 0), math.nan, math.nan, None)

    out = one_to_one_matches(masks1, {0: m0, 1: m1, 2: m2}, none_left, SHAPE, 0.5, 0.02)
    assert out == {0: m0, 1: m1, 2: m2}
    # off (a share no two claims reach): nothing is matched again
    out = one_to_one_matches(masks1, {0: m0, 1: m1}, rematch, SHAPE, 1.01, 0.02)
    assert out == {0: m0, 1: m1} and len(calls) == 1


def test_a_loser_that_claims_a_third_shadow_is_resolved_in_the_next_round():
    """Candidate 1 loses view-2 candidate 0 to candidate 0, falls back onto candidate 5's
    pixels, where candidate 2's claim has the nearer rays: it loses again and is matched without
    both (two rounds); with nothing else accepted it keeps its own first claim, the winners
    untouched."""
    masks1 = {0: _box(5, 5, 8, 8), 1: _box(30, 5, 8, 8), 2: _box(30, 25, 8, 8)}
    m0 = _match(0, _shift(0, 0), 0.8, 0.002, _box(5, 5, 8, 8))
    m1 = _match(0, _shift(-25, 0), 0.9, 0.05, _box(5, 5, 8, 8))
    m2 = _match(5, _shift(0, 0), 0.7, 0.003, _box(30, 25, 8, 8))
    seen = []

    def rematch(i: int, exclude: frozenset[int]) -> Match:
        seen.append(exclude)
        if exclude == {0}:
            return _match(5, _shift(0, 20), 0.95, 0.04, _box(30, 25, 8, 8))
        return _match(None, _shift(0, 0), math.nan, math.nan, None)

    out = one_to_one_matches(masks1, {0: m0, 1: m1, 2: m2}, rematch, SHAPE, 0.5, 0.02)
    assert seen == [frozenset({0}), frozenset({0, 5})]
    assert out == {0: m0, 1: m1, 2: m2}

    # with a free third shadow in the second round, it ends there
    def free(i: int, exclude: frozenset[int]) -> Match:
        if exclude == {0}:
            return _match(5, _shift(0, 20), 0.95, 0.04, _box(30, 25, 8, 8))
        return _match(7, _shift(0, 0), 0.6, 0.003, _box(30, 5, 8, 8))

    out = one_to_one_matches(masks1, {0: m0, 1: m1, 2: m2}, free, SHAPE, 0.5, 0.02)
    assert out[0] is m0 and out[2] is m2 and out[1].target == 7


def test_a_match_without_its_view_2_candidate_falls_back_or_finds_none():
    """A dark patch on a bright table, the in-place test off (the alignment alone): matched onto
    view 2's one candidate with the table's homography (ECC above 0.9); with that candidate
    excluded no alignment is accepted, and the match is ``no_match``."""
    from tests.tof.test_match import ALIGN, _patch_pair
    from torchrecon.tof.match import match_candidate
    from torchrecon.tof.segment import segment

    f1, f2, P, _ = _patch_pair()
    s1, s2 = segment(f1), segment(f2)
    assert len(s1.candidates) == 1 and len(s2.candidates) == 1
    m = match_candidate(f1, f2, s1.candidates[0], s2, P, s1.enhanced, ALIGN)
    assert m.status == "matched" and m.target == 0 and m.ecc > 0.9
    m_ex = match_candidate(
        f1, f2, s1.candidates[0], s2, P, s1.enhanced, ALIGN, exclude=frozenset({0})
    )
    assert m_ex.status == "no_match" and m_ex.target is None
    # an excluded index no alignment reaches changes nothing
    m_other = match_candidate(
        f1, f2, s1.candidates[0], s2, P, s1.enhanced, ALIGN, exclude=frozenset({5})
    )
    assert m_other.target == 0 and torch.allclose(m_other.H, m.H)
