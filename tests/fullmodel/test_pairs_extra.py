"""The pairs' extra pairs: further pairs solved at the median index of the estimated ones."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from tests.fullmodel.conftest import tiny_pair_schedule
from torchrecon.config import Settings
from torchrecon.errors import TorchreconError
from torchrecon.fullmodel.pairs import (
    PairSettings,
    pair_point_clouds,
    select_extra_pairs,
    select_pairs,
)
from torchrecon.fullmodel.pipeline import FullModelSettings


def _deg(angles, pairs):
    return [round(math.degrees(angles[a])) for a, _ in pairs]


def test_extra_pairs_fill_the_angles_the_estimated_pairs_leave():
    angles = [2 * math.pi * k / 72 for k in range(72)]
    base = select_pairs(angles, 2)
    assert _deg(angles, base) == [0, 90]
    assert _deg(angles, select_extra_pairs(angles, base, 1)) == [45]
    assert _deg(angles, select_extra_pairs(angles, base, 2)) == [45, 135]
    assert _deg(angles, select_extra_pairs(angles, base, 4)) == [30, 60, 120, 150]
    assert select_extra_pairs(angles, base, 0) == []
    # never a base pair, never twice, at most the pairs there are
    every = select_extra_pairs(angles, base, 100)
    assert len(every) == 34 and len(set(every)) == 34 and not set(every) & set(base)
    assert set(every) | set(base) == set(select_pairs(angles, 0))
    # a view without correspondences makes no pair
    holes = list(angles)
    holes[9] = None
    assert (9, 45) not in select_extra_pairs(holes, base, 2)


def test_a_bad_extra_pairs_value_is_one_clear_line():
    with pytest.raises(TorchreconError) as e:
        PairSettings(extra_pairs=-1)
    msg = str(e.value)
    assert "extra_pairs" in msg and "-1" in msg and "\n" not in msg
    with pytest.raises(TorchreconError) as e:
        FullModelSettings.from_dict({"pairs": {"extra_pairs": "two"}}, "run.yaml")
    msg = str(e.value)
    assert "extra_pairs" in msg and "run.yaml" in msg and "\n" not in msg
    assert isinstance(PairSettings(), Settings) and PairSettings().extra_pairs == 0


def _faked(monkeypatch, estimates):
    """reconstruct_pairs with the first len(estimates) results' index set to those (the tiny
    schedule estimates nothing); returns the list of the configs of the calls that gave a
    result (a call the surface stage refuses, e.g. at the coarse level, is not counted)."""
    import torchrecon.fullmodel.pairs as pairs_mod

    real = pairs_mod.reconstruct_pairs
    calls = []

    def fake(pairs, cfg, init_depths=None):
        out = real(pairs, cfg, init_depths=init_depths)
        calls.append(cfg)
        if len(calls) <= len(estimates):
            out = [dataclasses.replace(out[0], ior=estimates[len(calls) - 1])]
        return out

    monkeypatch.setattr(pairs_mod, "reconstruct_pairs", fake)
    return calls


def test_extra_pairs_are_solved_at_the_median_index_of_the_estimated_ones(monkeypatch, convex12):
    # 6 pairs of 12 views: 3 estimated (made to end at 1.46, 1.52, 1.49), then 2 extra
    calls = _faked(monkeypatch, [1.46, 1.52, 1.49])
    base = PairSettings(max_residual=None, pnc=tiny_pair_schedule(), stuck_ior=0.0, n_pairs=3)
    alone = pair_point_clouds(convex12, base)
    assert len(calls) == 3 and all(c.estimate_ior for c in calls)
    calls.clear()
    more = pair_point_clouds(convex12, dataclasses.replace(base, extra_pairs=2))
    assert len(calls) == 5 and all(c.estimate_ior for c in calls[:3])
    for c in calls[3:]:  # no profile search: the index fixed at the median, 1.49
        assert c.estimate_ior is False and abs(c.ior_init - 1.49) < 1e-12
    assert more.ior[:3] == pytest.approx([1.46, 1.52, 1.49])
    assert more.ior[3:] == pytest.approx([1.49, 1.49])
    assert more.median_ior == pytest.approx(1.49)
    # the extra pairs: new views, flagged, their points added after the estimated pairs' ones
    assert more.pairs[:3] == alone.pairs and len(set(more.pairs)) == 5
    angles = [float(c.turntable_angle) for c in convex12]
    assert more.pairs[3:] == select_extra_pairs(angles, alone.pairs, 2)
    n0 = alone.points.shape[0]
    torch.testing.assert_close(more.points[:n0], alone.points, rtol=0, atol=0)
    assert torch.equal(more.pair[:n0], alone.pair)
    assert set(more.pair[n0:].tolist()) == {3, 4}
    for k, st in enumerate(more.stats):
        extra = k >= 3
        assert bool(st.get("extra", False)) is extra and st["ior_fixed"] is extra
        assert st["points"] == int((more.pair == k).sum()) > 0
        assert st["cpu_seconds"] >= 0


def test_extra_pairs_take_a_known_index_and_follow_the_stuck_pairs(monkeypatch, convex12):
    calls = _faked(monkeypatch, [])
    s = PairSettings(
        max_residual=None, pnc=tiny_pair_schedule(), n_pairs=2, extra_pairs=1, ior=1.52
    )
    pts = pair_point_clouds(convex12, s)
    assert len(calls) == 3 and all(not c.estimate_ior and c.ior_init == 1.52 for c in calls)
    assert pts.ior == pytest.approx([1.52] * 3) and pts.stats[2]["extra"] is True
    # estimated: the first pair moves (1.47), the second stays at its start and is solved again
    # at 1.47 (stuck_ior); the extra pair follows the indices after that re-solve
    calls = _faked(monkeypatch, [1.47])
    s = PairSettings(max_residual=None, pnc=tiny_pair_schedule(), n_pairs=2, extra_pairs=1)
    pts = pair_point_clouds(convex12, s)
    assert len(calls) == 4
    assert calls[2].ior_init == pytest.approx(1.47) and calls[3].ior_init == pytest.approx(1.47)
    assert pts.ior == pytest.approx([1.47] * 3)
