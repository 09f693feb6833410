"""Where PNC starts from a prior: its depths, and its IOR with the IOR search narrowed about it.

PNC stays the judge: the prior changes the starting depths, the starting IOR, how far the
profile search of the IOR reaches and how many iterations PNC runs from that start
(:class:`PriorSchedule`; :class:`~torchrecon.surface.pnc.PNCConfig` fields only), never the
energy that is minimised. The narrowed search still moves the IOR: two rounds of the coarse
profile search (:func:`~torchrecon.surface.pnc.global_search`) step ``width`` and then
``width / 2`` either side of the current IOR, each parabola may go twice its step away (in all
``3 * width`` from the prior's IOR); the IOR refinement (``refine_*``, on the stride-2 grid by
default) then moves it again. One round does not do: from an IOR 0.05 off with a width of
0.03 it ended 0.03 off (``tests/prior``); at 256 x 256 one round moved a poor prior's IOR the
wrong way (docs/learning.md).
"""

from __future__ import annotations

import dataclasses
from typing import Any

from torchrecon.config import Settings, setting
from torchrecon.prior.model import DepthPrior, PriorStart
from torchrecon.surface.pnc import PNCConfig

# the search's first step: this many times the prior's own validation IOR error, within
MIN_WIDTH = 0.01  # (index units) never narrower than this
WIDTH_PER_ERROR = 2.5
DEFAULT_WIDTH = 0.03  # a checkpoint without a validation figure


def search_width(prior: DepthPrior) -> float:
    """The first IOR step of the narrowed search (index units): ``WIDTH_PER_ERROR`` times the
    prior's IOR error on its held-out samples (``metrics.val_ior_mae`` of the checkpoint), at
    least ``MIN_WIDTH``; ``DEFAULT_WIDTH`` without that figure."""
    m = prior.meta.get("metrics", {}) if isinstance(prior.meta, dict) else {}
    err = m.get("val_ior_mae")
    if not isinstance(err, int | float) or not err > 0:
        return DEFAULT_WIDTH
    return max(MIN_WIDTH, WIDTH_PER_ERROR * float(err))


@dataclasses.dataclass
class PriorSchedule(Settings):
    """How far PNC's schedule is cut when it starts from a prior (:func:`prior_config`): the
    prior's start is already near, so fewer profile-search rounds, shorter profile re-fits,
    fewer iterations at the levels and the IOR refinement on the stride-2 grid do. Each scale
    multiplies the settings' own count (at least 1 each); ``refine_levels`` ``None`` keeps the
    settings' levels.

    The defaults were chosen on held-out objects at 256 x 256 with 0.5 px noise
    (docs/learning.md): the coarse search and the fine-grid IOR refinement were 85 % of
    today's PNC there; with this schedule PNC from the prior takes about 0.28 of its CPU time.
    ``PriorSchedule(search_inner_scale=1, iters_scale=1, refine_inner_scale=1)`` with
    ``refine_levels=None`` only narrows the IOR search (the schedule of before).
    """

    search_rounds: int = setting(2, "at most this many rounds of the coarse profile search", min=0)
    search_inner_scale: float = setting(0.5, "scale of search_inner (Adam steps per point)", gt=0)
    iters_scale: float = setting(1 / 3, "scale of every level's iteration count (iters)", gt=0)
    refine_inner_scale: float = setting(
        1 / 3, "scale of refine_inner (the IOR refinement's re-fits)", gt=0
    )
    refine_levels: tuple[int, ...] | None = setting(
        (-2,),
        "the IOR refinement's levels (negative: from the finest; -2 the stride-2 grid of the "
        "default strides); None: as configured",
    )


def _scaled(n: int, scale: float) -> int:
    return max(1, round(int(n) * float(scale)))


def prior_config(
    cfg: PNCConfig,
    start: PriorStart,
    width: float,
    keep: frozenset[str] | set[str] = frozenset(),
    schedule: PriorSchedule | None = None,
) -> tuple[PNCConfig, dict[str, Any]]:
    """The PNC settings that start from ``start``: ``ior_init`` the prior's IOR (kept inside
    ``cfg.ior_range``), ``search_ior = min(width, cfg.search_ior)``, ``search_rounds =
    min(schedule.search_rounds, cfg.search_rounds)`` and the counts ``schedule`` scales
    (``search_inner``, ``iters``, ``refine_inner``, ``refine_levels``; the default
    :class:`PriorSchedule` when ``None``). Unchanged for a depth-only prior (its depths are
    the only change), when ``cfg`` keeps the IOR fixed (``estimate_ior`` off), and for every
    field named in ``keep`` (the ones the user set). Returns the settings and what the prior
    set (``{"ior": ..., "set": {field: value}}``).
    """
    sch = PriorSchedule() if schedule is None else schedule
    info: dict[str, Any] = {"ior": start.ior, "set": {}}
    if start.ior is None or not cfg.estimate_ior:
        return cfg, info
    lo, hi = (float(x) for x in cfg.ior_range)
    margin = 1e-3 * (hi - lo)
    change: dict[str, Any] = {
        "ior_init": min(max(float(start.ior), lo + margin), hi - margin),
        "search_ior": min(float(width), float(cfg.search_ior)),
        "search_rounds": min(int(sch.search_rounds), int(cfg.search_rounds)),
    }
    if sch.search_inner_scale != 1.0:
        change["search_inner"] = _scaled(cfg.search_inner, sch.search_inner_scale)
    if sch.iters_scale != 1.0:
        change["iters"] = tuple(_scaled(i, sch.iters_scale) for i in cfg.iters)
    if sch.refine_inner_scale != 1.0:
        change["refine_inner"] = _scaled(cfg.refine_inner, sch.refine_inner_scale)
    if sch.refine_levels is not None:
        change["refine_levels"] = tuple(int(k) for k in sch.refine_levels)
    change = {k: v for k, v in change.items() if k not in keep}
    info["set"] = change
    return dataclasses.replace(cfg, **change), info


__all__ = [
    "PriorSchedule",
    "prior_config",
    "search_width",
    "MIN_WIDTH",
    "WIDTH_PER_ERROR",
    "DEFAULT_WIDTH",
]
