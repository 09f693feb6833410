"""The packed L-BFGS energy as a function of the depths alone (torchrecon.surface.packed,
``packed_lbfgs_cast_tol`` 1e-5 m): the ray casts' warm starts (the evaluations before) do not
move it, a problem's energy in a batch of eight is its energy alone, and one problem solved
alone and in a batch of eight lands on the same depths and energy to the tolerance measured
(float32, a 48 px virtual-lab pair of the dented ball, where the casts' default 1e-7 m drops
a different ~1 % of the rays at every evaluation). And ``converged_resolve_centre``."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from torchrecon.surface import packed, pnc
from torchrecon.surface.pnc import PNCConfig, PNCLevel
from torchrecon.surface.synthetic import SHAPES, SyntheticRig, trace_view, view_correspondences

SIZE = 48
SMOOTH = 1e-5  # packed_lbfgs_cast_tol: every ray the casts reach kept
TURNS = (0.0, 0.4, 0.8, 1.2, 1.6, 2.0, 2.4, 2.8)


def _views(a0: float):
    rig = SyntheticRig(width=SIZE, height=SIZE)
    sh = SHAPES["dented"]()
    return [
        view_correspondences(trace_view(sh, rig, 1.5, a), rig).to(dtype=torch.float32)
        for a in (a0, a0 + math.pi)
    ]


@pytest.fixture(scope="module")
def dented_jobs():
    """Eight pairs of the dented ball over a half turn: ``(depths, index, radius, level)``."""
    jobs = []
    for k, a0 in enumerate(TURNS):
        v = _views(a0)
        D, rad = pnc.initial_depths(v)
        jobs.append((D, 1.5 + 0.002 * (k % 3), float(rad), PNCLevel.build(v, D.median(), 9)))
    return jobs


def _energy(plv, D, n):
    with torch.no_grad():
        E, parts = packed.packed_energy(D[None], torch.tensor([n]), plv)
    return float(E[0]), int(parts["n_terms"][0])


@pytest.mark.parametrize("tol, spread", [(1e-5, 1e-6), (1e-7, None)])
def test_energy_does_not_depend_on_the_casts_warm_starts(dented_jobs, tol, spread):
    """At 1e-5 m the energy at one point, re-evaluated after evaluations at
    other points (the casts warm-started from them), keeps every term and its value to 1e-6
    (measured: 1e-7); at the old 1e-7 m the term count itself moves (by up to 8 of ~2370)."""
    D, n, _, lv = dented_jobs[0]
    plv = packed.PackedLevel.from_levels([lv])
    plv.cast_tol = tol
    plv.fix_select(3)
    E0, n0 = _energy(plv, D, n)  # cold casts
    gen = torch.Generator().manual_seed(0)
    Es, ns = [], []
    for _ in range(6):
        _energy(plv, D + 1e-4 * torch.randn(D.shape, generator=gen), n)
        E, k = _energy(plv, D, n)
        Es.append(E)
        ns.append(k)
    if spread is not None:
        assert ns == [n0] * 6
        assert max(abs(E - E0) for E in Es) <= spread * E0
    else:
        assert len(set(ns + [n0])) > 1


def test_the_batch_energy_is_each_problems_own(dented_jobs):
    """The packed energy and its term count of problem 0 in a batch of eight are those of the
    problem alone, bit for bit (cold casts); its gradient to float32 rounding (1e-6 of its
    largest entry; measured 1.1e-7)."""
    tol = SMOOTH
    out = []
    for B in (1, 8):
        js = dented_jobs[:B]
        plv = packed.PackedLevel.from_levels([j[3] for j in js])
        plv.cast_tol = tol
        plv.fix_select(3)
        D = torch.stack([j[0] for j in js]).requires_grad_(True)
        E, parts = packed.packed_energy(D, torch.tensor([j[1] for j in js]), plv)
        (g,) = torch.autograd.grad(E.sum(), D)
        out.append((float(E[0].detach()), int(parts["n_terms"][0]), g[0]))
    (E1, n1, g1), (E8, n8, g8) = out
    assert E1 == E8 and n1 == n8
    assert float((g1 - g8).abs().max()) <= 1e-6 * float(g1.abs().max())


@pytest.mark.parametrize("repack", [False, True])
def test_one_problem_alone_and_in_a_batch_of_eight(dented_jobs, repack):
    """Problem 0 solved by the packed L-BFGS with the converged stop (100 steps at most,
    1e-2 over 3 steps) alone and in a batch of eight (lock step, re-packed): the energies
    within 2 % and the depths within 0.4 mm (measured, one thread: 0.66 % and 0.13 mm; the
    L-BFGS path itself turns a 3-ulp change of the start into 0.13 % and 0.05 mm after 100
    steps). At the default 1e-7 m the same comparison measured 47-50 % and 2.2 mm: the alone
    solve stopped on the casts' noise."""
    cfg = PNCConfig(packed_lbfgs=True, packed_lbfgs_cast_tol=SMOOTH, packed_lbfgs_repack=repack)
    out = []
    for js in (dented_jobs[:1], dented_jobs):
        for j in js:
            j[3].unfreeze()
            j[3].reset_cache()
        out.append(packed.lbfgs_solve_levels(list(js), cfg, 100, 1e-2, 3)[0])
    (E1, D1, _), (E8, D8, _) = out
    assert math.isfinite(E1) and E8 == pytest.approx(E1, rel=2e-2)
    assert float((D1 - D8).abs().max()) <= 0.4e-3


@pytest.mark.parametrize("packed_lbfgs", [True, False])
def test_the_centre_resolved_from_its_lower_neighbour(sphere32, packed_lbfgs):
    """``converged_resolve_centre``: a round's centre, solved once where its neighbours were
    warm-started from it, is solved again from the lower neighbour and the lower of its two
    solves kept: the profile keeps one point per index, the neighbours' energies unchanged,
    the centre's no higher (lower here: short solves leave it above a neighbour)."""
    views = sphere32[3]
    D, rad = pnc.initial_depths(views)
    lv = PNCLevel.build(views, D.median(), 9)
    cfg = PNCConfig(
        refine_method="converged", refine_rounds=1, refine_ior=0.01, converged_steps=6,
        packed_lbfgs=packed_lbfgs, denoise_window=0,
    )  # fmt: skip
    profiles = []
    for on in (False, True):
        hist: list[dict] = []
        lv.unfreeze()
        lv.reset_cache()
        pnc.refine_ior_converged(
            D.clone(), 1.49, float(rad), lv,
            dataclasses.replace(cfg, converged_resolve_centre=on), hist,
        )  # fmt: skip
        profiles.append({round(n, 9): e for n, e, _ in hist[-1]["profile"]})
        assert len(profiles[-1]) == len(hist[-1]["profile"])  # one point per index
    off, on = profiles
    c = round(1.49, 9)
    for n in (round(1.48, 9), round(1.50, 9)):
        assert on[n] == off[n]
    assert on[c] < off[c]
    assert off[c] > min(off[round(1.48, 9)], off[round(1.50, 9)])
