"""Where PNC starts from a prior: its depths, and its IOR with the IOR search narrowed about it.

PNC stays the judge: the prior changes the starting depths, the starting IOR and how far the
profile search of the IOR reaches (:class:`~torchrecon.surface.pnc.PNCConfig` fields only),
never the energy that is minimised. The narrowed search still moves the IOR: two rounds of the
coarse profile search (:func:`~torchrecon.surface.pnc.global_search`) step ``width`` and then
``width / 2`` either side of the current IOR, each parabola may go twice its step away (in all
``3 * width`` from the prior's IOR); the fine IOR refinement (``refine_*``) then runs as
configured. One round does not do: from an IOR 0.05 off with a width of 0.03 it ended 0.03 off
(``tests/prior``), two rounds 0.005 to 0.015.
"""

from __future__ import annotations

import dataclasses
from typing import Any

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


def prior_config(
    cfg: PNCConfig,
    start: PriorStart,
    width: float,
    rounds: int = 2,
    keep: frozenset[str] | set[str] = frozenset(),
) -> tuple[PNCConfig, dict[str, Any]]:
    """The PNC settings that start from ``start``: ``ior_init`` the prior's IOR (kept inside
    ``cfg.ior_range``), ``search_ior = min(width, cfg.search_ior)`` and ``search_rounds =
    min(rounds, cfg.search_rounds)``; unchanged for a depth-only prior, when ``cfg`` keeps the
    IOR fixed (``estimate_ior`` off), and for every field named in ``keep`` (the ones the user
    set). Returns the settings and what the prior set (``{"ior": ..., "set": {field: value}}``).
    """
    info: dict[str, Any] = {"ior": start.ior, "set": {}}
    if start.ior is None or not cfg.estimate_ior:
        return cfg, info
    lo, hi = (float(x) for x in cfg.ior_range)
    margin = 1e-3 * (hi - lo)
    change = {
        "ior_init": min(max(float(start.ior), lo + margin), hi - margin),
        "search_ior": min(float(width), float(cfg.search_ior)),
        "search_rounds": min(int(rounds), int(cfg.search_rounds)),
    }
    change = {k: v for k, v in change.items() if k not in keep}
    info["set"] = change
    return dataclasses.replace(cfg, **change), info


__all__ = ["prior_config", "search_width", "MIN_WIDTH", "WIDTH_PER_ERROR", "DEFAULT_WIDTH"]
