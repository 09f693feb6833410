"""Detection metrics for the ToF stage: assign candidates to ground-truth instances, rates, errors.

A ground-truth instance is an object of the simulated scene seen by at least ``min_pixels``
pixels of view 1 (``object_id`` map of the simulator). A candidate region belongs to the instance
it overlaps most, if that overlap covers at least ``min_overlap`` of the region or of the
instance; otherwise it is a background candidate. An instance is *detected as transparent* when
any of its candidates got the verdict ``"transparent"``; the stage an instance reached is the
furthest stage of its candidates (the paper's Fig. 12 counts).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch

from torchrecon.shape_check import check_shape


@dataclass
class InstanceRecord:
    """What happened to one ground-truth instance."""

    object_index: int
    kind: str
    transparent: bool
    pixels: int
    stage: str | None  # furthest stage reached (None: no candidate at all)
    classified_transparent: bool
    candidates: list[int] = field(default_factory=list)
    best_candidate: int | None = None  # the largest assigned candidate


def assign_candidates(
    regions: list[torch.Tensor],
    object_id: torch.Tensor,
    min_overlap: float = 0.3,
) -> list[int | None]:
    """Ground-truth object index of each candidate region (None = background).

    Args:
        regions: ``(H, W)`` bool masks.
        object_id: ``(H, W)`` int map, ``>= 0`` for objects.
        min_overlap: minimum overlap fraction of the region or of the object.
    """
    check_shape(object_id, "H W", "object_id")
    out: list[int | None] = []
    ids = object_id.reshape(-1)
    n_obj = int(ids.max()) + 1 if ids.numel() and int(ids.max()) >= 0 else 0
    sizes = torch.bincount(ids[ids >= 0], minlength=n_obj) if n_obj else torch.zeros(0)
    for r in regions:
        check_shape(r, "H W", "region", dims={"H": object_id.shape[0], "W": object_id.shape[1]})
        inside = object_id[r]
        inside = inside[inside >= 0]
        if inside.numel() == 0 or n_obj == 0:
            out.append(None)
            continue
        counts = torch.bincount(inside, minlength=n_obj)
        k = int(counts.argmax())
        c = float(counts[k])
        if c >= min_overlap * float(r.sum()) or c >= min_overlap * float(sizes[k]):
            out.append(k)
        else:
            out.append(None)
    return out


def instance_records(
    regions: list[torch.Tensor],
    verdicts: list[str],
    stages: list[str],
    stage_order: tuple[str, ...],
    object_id: torch.Tensor,
    objects: list[Any],
    min_pixels: int = 30,
    min_overlap: float = 0.3,
) -> tuple[list[InstanceRecord], list[int]]:
    """Per-instance outcome and the indices of background candidates.

    ``objects[i]`` needs ``.name`` and ``.transparent``.
    """
    owner = assign_candidates(regions, object_id, min_overlap)
    order = {s: i for i, s in enumerate(stage_order)}
    recs = []
    for i, obj in enumerate(objects):
        px = int((object_id == i).sum())
        if px < min_pixels:
            continue
        mine = [j for j, o in enumerate(owner) if o == i]
        stage = None
        if mine:
            stage = max((stages[j] for j in mine), key=lambda s: order[s])
        best = max(mine, key=lambda j: int(regions[j].sum())) if mine else None
        recs.append(
            InstanceRecord(
                object_index=i,
                kind=obj.name,
                transparent=bool(obj.transparent),
                pixels=px,
                stage=stage,
                classified_transparent=any(verdicts[j] == "transparent" for j in mine),
                candidates=mine,
                best_candidate=best,
            )
        )
    background = [j for j, o in enumerate(owner) if o is None]
    return recs, background


def rates(records: list[InstanceRecord], stage_order: tuple[str, ...]) -> dict[str, Any]:
    """Table I (classified-as-transparent rates per class) and Fig. 12 (survivors per stage)."""
    out: dict[str, Any] = {}
    order = {s: i for i, s in enumerate(stage_order)}
    for cls, flag in (("transparent", True), ("opaque", False)):
        rs = [r for r in records if r.transparent == flag]
        n = len(rs)
        pos = sum(r.classified_transparent for r in rs)
        surv = {
            s: sum(r.stage is not None and order[r.stage] >= i for r in rs)
            for i, s in enumerate(stage_order)
        }
        out[cls] = {
            "count": n,
            "classified_transparent": pos,
            "rate_transparent": pos / n if n else float("nan"),
            "survivors": surv,
        }
    return out


__all__ = ["InstanceRecord", "assign_candidates", "instance_records", "rates"]
