"""The index decided on the finest grid (``PNCConfig.final_ior_step``, opt-in): three solves at
``n - h``, ``n``, ``n + h`` from the same depths with one budget, the vertex of their parabola
solved the same way, the lowest kept (:func:`torchrecon.surface.pnc.final_index_step`)."""

from __future__ import annotations

import math

import pytest
import torch

from torchrecon.errors import FormatError, ShapeError
from torchrecon.surface import pnc
from torchrecon.surface.pnc import PNCConfig, PNCLevel, final_index_step, reconstruct
from torchrecon.surface.synthetic import SHAPES, SyntheticRig, trace_view, view_correspondences

from .conftest import truth_depths

SIZE = 48


@pytest.fixture(scope="module")
def dented48():
    """The dented ball's exact 48 px pair (float32), its true depths and its level."""
    rig = SyntheticRig(width=SIZE, height=SIZE)
    sh = SHAPES["dented"]()
    gts = [trace_view(sh, rig, 1.5, a) for a in (0.0, math.pi)]
    views = [view_correspondences(g, rig).to(dtype=torch.float32) for g in gts]
    D = truth_depths(gts, views).to(torch.float32)
    _, rad = pnc.initial_depths(views)
    return views, D, float(rad), PNCLevel.build(views, D.median(), 9)


def _cfg(**kw) -> PNCConfig:
    base = dict(refine_method="converged", refine_levels=(0,), final_ior_step=0.004,
                packed_lbfgs=True, packed_lbfgs_cast_tol=1e-5, converged_polish=30,
                denoise_window=0)  # fmt: skip
    return PNCConfig(**{**base, **kw})


def test_the_step_moves_an_index_off_by_0_006_toward_the_true_one(dented48):
    """From the true depths with the index started 0.006 high, the step (h = 0.004, 30-step
    packed solves) lands within 0.003 of 1.5 (measured: 1.502, the lowest point); its record
    lists the three points and the vertex, and the depths returned are the solve at the index
    returned (its energy the lowest of the record's). (torch's L-BFGS with the same budget
    stays at 1.506 on this pair: not asserted.)"""
    views, D, rad, lv = dented48
    cfg = _cfg()
    hist: list[dict] = []
    Ds, ns = final_index_step([D], [1.506], [rad], [lv], cfg, -1, [hist])
    assert abs(ns[0] - 1.5) < 0.003
    (rec,) = hist
    assert rec["optimizer"] == "refine_final" and rec["ior"] == ns[0]
    pts = rec["profile"]
    assert {round(p[0], 6) for p in pts} >= {1.502, 1.506, 1.51}
    assert len(pts) in (3, 4)
    assert min(p[1] for p in pts) == pytest.approx(rec["energy"])
    assert [p for p in pts if p[0] == ns[0]][0][1] == rec["energy"]
    with torch.no_grad():
        lv.unfreeze()
        lv.reset_cache()
        E, _ = pnc.config_energy(Ds[0], torch.tensor(ns[0]), lv, cfg)
    # the solves cast at packed_lbfgs_cast_tol 1e-5, config_energy at 1e-7 (measured 0.17 %)
    assert float(E) == pytest.approx(rec["energy"], rel=5e-3)


def test_shared_index_for_two_pairs(dented48):
    """``shared``: one index for both pairs (the summed profile), both records alike."""
    views, D, rad, lv = dented48
    cfg = _cfg()
    hs: list[list[dict]] = [[], []]
    _, ns = final_index_step([D, D], [1.506, 1.506], [rad, rad], [lv, lv], cfg, -1, hs, True)
    assert ns[0] == ns[1] and abs(ns[0] - 1.5) < 0.003
    assert hs[0][0]["ior"] == hs[1][0]["ior"]


def test_the_schedule_runs_it_on_the_finest_grid_only(sphere32):
    """In ``reconstruct`` (32 px sphere, strides 2 and 1, the converged round on the 16 px
    grid): one ``refine_final`` record, the result's index its index; and the finest grid
    gets no polish record then (the step replaces it)."""
    _, _, _, views = sphere32
    cfg = _cfg(strides=(2, 1), iters=(40, 0), converged_steps=10, search_rounds=1,
               search_inner=10, refine_rounds=1, converged_polish=10)  # fmt: skip
    r = reconstruct([v.to(dtype=torch.float32) for v in views], cfg)
    recs = [h for h in r.history if h["optimizer"] == "refine_final"]
    assert len(recs) == 1 and r.ior == pytest.approx(recs[0]["ior"], abs=1e-6)
    assert len(recs[0]["profile"]) in (3, 4)


def test_packed_pairs_run_it_too(sphere32):
    """``reconstruct_pairs`` packed: each pair its own ``refine_final`` record and index; with
    ``shared_ior`` one index for both, each record's."""
    from torchrecon.surface.pnc import reconstruct_pairs

    _, _, _, views = sphere32
    v = [x.to(dtype=torch.float32) for x in views]
    cfg = _cfg(strides=(2, 1), iters=(40, 0), converged_steps=10, search_rounds=1,
               search_inner=10, refine_rounds=1, converged_polish=10)  # fmt: skip
    for shared in (False, True):
        rs = reconstruct_pairs([v, v], cfg, shared_ior=shared, pack=True)
        for r in rs:
            recs = [h for h in r.history if h["optimizer"] == "refine_final"]
            assert len(recs) == 1 and r.ior == pytest.approx(recs[0]["ior"], abs=1e-6)
        if shared:
            assert rs[0].ior == rs[1].ior


def test_bad_values_one_line():
    with pytest.raises(ShapeError, match=r"final_ior_step: expected refine_method 'converged'"):
        PNCConfig(final_ior_step=0.005)
    with pytest.raises(FormatError, match=r"field 'final_ior_step': expected >= 0.0") as e:
        PNCConfig(refine_method="converged", final_ior_step=-0.001)
    assert "\n" not in str(e.value)
