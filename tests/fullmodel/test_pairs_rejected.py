"""The extra pairs' outlier test: a pair whose filters reject too much of it is dropped whole."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from tests.fullmodel.conftest import tiny_pair_schedule
from torchrecon.errors import TorchreconError
from torchrecon.fullmodel.pairs import PairSettings, pair_point_clouds, rejected_share
from torchrecon.fullmodel.pipeline import FullModelSettings


def test_rejected_share_in_closed_form():
    c = {"points": 6, "dropped_residual": 3, "dropped_outside_hull": 1}
    assert rejected_share(c) == pytest.approx(0.4)
    assert rejected_share({"points": 0, "dropped_residual": 0, "dropped_outside_hull": 0}) == 0.0
    assert rejected_share({"points": 0, "dropped_residual": 2, "dropped_outside_hull": 0}) == 1.0


@pytest.mark.parametrize("bad", [0.0, 1.5, -0.1])
def test_a_bad_extra_max_rejected_is_one_clear_line(bad):
    ratio = {0.0: 1.0, 1.5: 200.0, -0.1: 0.5}[bad]  # at most 1, or above 100
    with pytest.raises(TorchreconError) as e:
        PairSettings(extra_rejected_ratio=ratio)
    msg = str(e.value)
    assert "extra_rejected_ratio" in msg and str(ratio) in msg and "\n" not in msg
    with pytest.raises(TorchreconError) as e:
        PairSettings(extra_max_rejected=bad)
    msg = str(e.value)
    assert "extra_max_rejected" in msg and str(bad) in msg and "\n" not in msg
    with pytest.raises(TorchreconError) as e:
        FullModelSettings.from_dict({"pairs": {"extra_max_rejected": "most"}}, "run.yaml")
    msg = str(e.value)
    assert "extra_max_rejected" in msg and "run.yaml" in msg and "\n" not in msg
    assert PairSettings().extra_max_rejected is None


def _inside(p: torch.Tensor) -> torch.Tensor:
    """A half-space as the "hull": each pair loses the share of its points beyond x = 5 mm, which
    depends on the pair's angle, so the pairs' rejected shares differ. (N, 3) -> (N,) bool."""
    return p[:, 0] < 5e-3


def _two_plus_three() -> PairSettings:
    """Two estimated pairs and three extra ones, no residual filter, a tiny schedule."""
    return PairSettings(
        max_residual=None, pnc=tiny_pair_schedule(), stuck_ior=0.0, n_pairs=2, extra_pairs=3,
        ior=1.5,
    )  # fmt: skip


def test_an_extra_pair_above_the_share_is_dropped_and_nothing_else_changes(convex12):
    inside = _inside
    base = _two_plus_three()
    every = pair_point_clouds(convex12, base, inside=inside)
    shares = [st["rejected_share"] for st in every.stats]
    assert len(shares) == 5 and all(0.0 <= x <= 1.0 for x in shares)
    for st, x in zip(every.stats, shares, strict=True):
        assert x == pytest.approx(rejected_share(st))
    extra = sorted(shares[2:])
    assert extra[0] < extra[-1]  # the test has something to tell apart
    limit = 0.5 * (extra[0] + extra[-1])
    # an estimated pair above the limit stays: the test is for the extra pairs only
    tested = pair_point_clouds(
        convex12, dataclasses.replace(base, extra_max_rejected=limit), inside=inside
    )
    assert len(tested.stats) == 5
    for k, (st, x) in enumerate(zip(tested.stats, shares, strict=True)):
        dropped = k >= 2 and x > limit
        assert ("skipped" in st) is dropped
        if dropped:
            assert st["points"] == 0 and st["points_dropped"] == every.stats[k]["points"] > 0
            assert st["rejected_share"] == pytest.approx(x) and st["extra"] is True
            assert "extra_max_rejected" in st["skipped"] and "\n" not in st["skipped"]
            # the solve it cost is recorded like a kept pair's, at the fixed index
            assert st["cpu_seconds"] > 0 and st["seconds"] > 0
            assert st["ior"] == pytest.approx(1.5) and st["start"] == every.stats[k]["start"]
            assert int((tested.pair == k).sum()) == 0
        else:  # the same points as without the test
            torch.testing.assert_close(
                tested.points[tested.pair == k], every.points[every.pair == k], rtol=0, atol=0
            )
    kept = [tuple(st["views"]) for st in tested.stats if "skipped" not in st]
    assert tested.pairs == kept and len(kept) < 5
    # a limit above every share keeps every pair
    loose = pair_point_clouds(
        convex12, dataclasses.replace(base, extra_max_rejected=1.0), inside=inside
    )
    torch.testing.assert_close(loose.points, every.points, rtol=0, atol=0)


def test_the_ratio_test_is_relative_to_the_estimated_pairs_pooled_share(convex12):
    inside = _inside
    base = _two_plus_three()
    every = pair_point_clouds(convex12, base, inside=inside)
    est = every.stats[:2]
    pooled = rejected_share({
        key: sum(st[key] for st in est)
        for key in ("points", "dropped_residual", "dropped_outside_hull")
    })  # fmt: skip
    shares = [st["rejected_share"] for st in every.stats[2:]]
    high = max(shares)
    assert 0 < pooled < high  # a ratio above 1 can tell the extra pairs apart
    limit = 0.5 * (high + max([x for x in shares if x < high] + [pooled]))
    ratio = limit / pooled
    tested = pair_point_clouds(
        convex12,
        dataclasses.replace(base, extra_rejected_ratio=ratio, extra_rejected_floor=0.0),
        inside=inside,
    )
    for k, st in enumerate(tested.stats):
        dropped = k >= 2 and every.stats[k]["rejected_share"] > ratio * pooled
        assert ("skipped" in st) is dropped
        if dropped:
            assert "extra_rejected_ratio" in st["skipped"] and int((tested.pair == k).sum()) == 0
        else:
            torch.testing.assert_close(
                tested.points[tested.pair == k], every.points[every.pair == k], rtol=0, atol=0
            )
    assert any("skipped" in st for st in tested.stats)

    # the floor: the ratio test drops only above max(ratio x pooled, floor); a floor above every
    # share keeps every pair, one between the shares drops those above it alone
    kept = pair_point_clouds(
        convex12,
        dataclasses.replace(base, extra_rejected_ratio=ratio, extra_rejected_floor=high),
        inside=inside,
    )
    assert not any("skipped" in st for st in kept.stats)
    torch.testing.assert_close(kept.points, every.points, rtol=0, atol=0)
    assert high > 1.01 * pooled
    floor = 0.5 * (high + max([x for x in shares if x < high] + [1.01 * pooled]))
    # above 1.01 x pooled: the floor, not the ratio, decides below
    mid = pair_point_clouds(
        convex12,
        dataclasses.replace(base, extra_rejected_ratio=1.01, extra_rejected_floor=floor),
        inside=inside,
    )
    for k, st in enumerate(mid.stats):
        x = every.stats[k]["rejected_share"]
        assert ("skipped" in st) is (k >= 2 and x > max(1.01 * pooled, floor))
        if "skipped" in st:
            assert "extra_rejected_floor" in st["skipped"]
    assert any("skipped" in st for st in mid.stats)


@pytest.mark.parametrize("bad", [-0.1, 1.0, "most"])
def test_a_bad_extra_rejected_floor_is_one_clear_line(bad):
    with pytest.raises(TorchreconError) as e:
        FullModelSettings.from_dict({"pairs": {"extra_rejected_floor": bad}}, "run.yaml")
    msg = str(e.value)
    assert "extra_rejected_floor" in msg and "run.yaml" in msg and "\n" not in msg
    assert PairSettings().extra_rejected_floor == 0.1


def test_excess_share_in_closed_form():
    from torchrecon.fullmodel.pairs import excess_share

    # a pair that loses the base share b to noise and a region f of the rest: b + f (1 - b)
    for b, f in ((0.0, 0.3), (0.114, 0.234), (0.5, 0.1)):
        assert excess_share(b + f * (1 - b), b) == pytest.approx(f, rel=1e-12)
    assert excess_share(0.1, 0.2) == pytest.approx(-0.125)
    with pytest.raises(TorchreconError) as e:
        excess_share(0.5, 1.0)
    assert "base share" in str(e.value) and "1.0" in str(e.value) and "\n" not in str(e.value)


def test_the_excess_test_drops_the_pairs_beyond_the_pooled_share(convex12):
    from torchrecon.fullmodel.pairs import excess_share

    inside = _inside
    base = _two_plus_three()
    every = pair_point_clouds(convex12, base, inside=inside)
    pooled = rejected_share({
        key: sum(st[key] for st in every.stats[:2])
        for key in ("points", "dropped_residual", "dropped_outside_hull")
    })  # fmt: skip
    ex = [excess_share(st["rejected_share"], pooled) for st in every.stats[2:]]
    high = max(ex)
    assert high > 0  # some extra pair rejects more than the estimated pairs
    cut = 0.5 * (high + max([x for x in ex if x < high] + [0.0]))
    tested = pair_point_clouds(
        convex12, dataclasses.replace(base, extra_rejected_excess=cut), inside=inside
    )
    for k, st in enumerate(tested.stats):
        dropped = k >= 2 and ex[k - 2] > cut
        assert ("skipped" in st) is dropped
        if dropped:
            assert "extra_rejected_excess" in st["skipped"] and int((tested.pair == k).sum()) == 0
            assert st["points"] == 0 and st["points_dropped"] > 0
        else:
            torch.testing.assert_close(
                tested.points[tested.pair == k], every.points[every.pair == k], rtol=0, atol=0
            )
    assert any("skipped" in st for st in tested.stats)
    # a value above every pair's excess keeps them all, to the bit
    kept = pair_point_clouds(
        convex12, dataclasses.replace(base, extra_rejected_excess=min(0.99, high + 0.01)),
        inside=inside,
    )  # fmt: skip
    assert not any("skipped" in st for st in kept.stats)
    torch.testing.assert_close(kept.points, every.points, rtol=0, atol=0)


@pytest.mark.parametrize("bad", [0.0, 1.0, "most"])
def test_a_bad_extra_rejected_excess_is_one_clear_line(bad):
    with pytest.raises(TorchreconError) as e:
        FullModelSettings.from_dict({"pairs": {"extra_rejected_excess": bad}}, "run.yaml")
    msg = str(e.value)
    assert "extra_rejected_excess" in msg and "run.yaml" in msg and "\n" not in msg
    assert PairSettings().extra_rejected_excess is None
