"""Detection metrics: assignment of candidates to instances and the rates."""

from __future__ import annotations

from types import SimpleNamespace

import torch

from torchrecon.eval.detection import assign_candidates, instance_records, rates

STAGES = ("segmented", "matched", "checked")


def _scene():
    ids = torch.full((10, 10), -2, dtype=torch.long)
    ids[0:4, 0:4] = 0  # a glass
    ids[6:10, 6:10] = 1  # a cup
    objs = [
        SimpleNamespace(name="glass", transparent=True),
        SimpleNamespace(name="cup", transparent=False),
    ]
    return ids, objs


def _mask(r0, r1, c0, c1):
    m = torch.zeros(10, 10, dtype=torch.bool)
    m[r0:r1, c0:c1] = True
    return m


def test_assign():
    ids, _ = _scene()
    regions = [_mask(0, 4, 0, 3), _mask(6, 10, 6, 10), _mask(4, 6, 0, 10)]
    assert assign_candidates(regions, ids) == [0, 1, None]


def test_records_and_rates():
    ids, objs = _scene()
    regions = [_mask(0, 4, 0, 4), _mask(6, 10, 6, 10)]
    recs, bg = instance_records(
        regions, ["transparent", "opaque"], ["checked", "matched"], STAGES, ids, objs, min_pixels=5
    )
    assert bg == []
    r = rates(recs, STAGES)
    assert r["transparent"]["rate_transparent"] == 1.0 and r["opaque"]["rate_transparent"] == 0.0
    assert r["opaque"]["survivors"] == {"segmented": 1, "matched": 1, "checked": 0}
