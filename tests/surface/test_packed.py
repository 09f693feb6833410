"""Packed problems (torchrecon.surface.packed): B coupled problems solved as one give what the
problems give solved one at a time (float64, to rounding), and the pairs' lock-step schedule
gives each pair's own reconstruct()."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from torchrecon.errors import FormatError, ShapeError
from torchrecon.surface import packed, pnc
from torchrecon.surface.pnc import PNCConfig, PNCLevel, reconstruct, reconstruct_pairs
from torchrecon.surface.synthetic import SHAPES, SyntheticRig, trace_view, view_correspondences

CFG = PNCConfig(
    strides=(2, 1), iters=(6, 4), search_rounds=1, search_inner=4, refine_inner=3,
    denoise_window=0, ior_init=1.45,
)  # fmt: skip


def _views(shape: str, size: int, a0: float):
    rig = SyntheticRig(width=size, height=size)
    sh = SHAPES[shape]()
    return [view_correspondences(trace_view(sh, rig, 1.5, a), rig) for a in (a0, a0 + math.pi)]


@pytest.fixture(scope="module")
def three_pairs(sphere32, ellipsoid32):
    """Three pairs of one size, different objects and turns (different cameras and masks)."""
    return [sphere32[3], ellipsoid32[3], _views("ellipsoid", 32, 0.7)]


def _problem(views):
    D, rad = pnc.initial_depths(views)
    return D, float(rad), PNCLevel.build(views, D.median(), 9)


class TestPackedEnergy:
    @pytest.mark.parametrize(
        "scale, rel, held", [(0.0, 0.0, False), (1e-3, 0.0, False), (0.0, 10.0, False),
                             (0.0, 10.0, True)],
    )  # fmt: skip
    def test_energy_and_terms_equal_one_problem_at_a_time(self, three_pairs, scale, rel, held):
        """Plain, fixed robust scale, and the scale-adaptive one (measured per problem from its
        own residuals, or held on the levels as a phase holds it)."""
        probs = [_problem(v) for v in three_pairs]
        iors = [1.45, 1.5, 1.55]
        if held:
            cfg = PNCConfig(robust_scale_rel=rel, robust_quantile=0.8)
            for (Dk, _, lv), x in zip(probs, iors, strict=True):
                pnc.set_robust_scale(lv, Dk, x, cfg)
        plv = packed.PackedLevel.from_levels([p[2] for p in probs])
        assert (plv.robust_s is not None) == held
        D = torch.stack([p[0] for p in probs]).requires_grad_(True)
        E, parts = packed.packed_energy(
            D, torch.tensor(iors, dtype=D.dtype), plv, 1e-5, robust_scale=scale, robust_rel=rel
        )
        (g,) = torch.autograd.grad(E.sum(), D)
        for k, (Dk, _, lv) in enumerate(probs):
            Dk = Dk.clone().requires_grad_(True)
            lv.reset_cache()
            e, t = pnc.coupled_energy(
                Dk, torch.tensor(iors[k], dtype=D.dtype), lv, 1e-5, robust_scale=scale,
                robust_rel=rel,
            )  # fmt: skip
            (gk,) = torch.autograd.grad(e, Dk)
            assert float(E[k].detach()) == pytest.approx(float(e.detach()), rel=1e-12, abs=0)
            assert int(parts["n_terms"][k]) == int(t.n_terms)
            # the summed energy's gradient on problem k is problem k's own gradient
            assert torch.allclose(g[k], gk, rtol=1e-9, atol=1e-12 * float(gk.abs().max()))

    def test_a_problem_repeated_is_the_same_problem(self, sphere32):
        D, _, lv = _problem(sphere32[3])
        plv = packed.PackedLevel.from_levels([lv, lv])
        E, _ = packed.packed_energy(
            torch.stack([D, D]), torch.tensor([1.5, 1.5], dtype=D.dtype), plv, 1e-5
        )
        assert float(E[0]) == float(E[1]) > 0

    def test_levels_of_different_sizes_are_refused(self, sphere32):
        lv = _problem(sphere32[3])[2]
        small = _problem([v.subsample(2) for v in sphere32[3]])[2]
        with pytest.raises(ShapeError, match="one grid size"):
            packed.PackedLevel.from_levels([lv, small])


class TestPackedSolve:
    def test_packed_adam_equals_one_at_a_time(self, three_pairs):
        probs = [_problem(v) for v in three_pairs]
        iors = [1.45, 1.5, 1.55]
        cfg = PNCConfig(denoise_window=0)
        plv = packed.PackedLevel.from_levels([p[2] for p in probs])
        D = torch.stack([p[0] for p in probs])
        r = torch.tensor([p[1] for p in probs], dtype=D.dtype)
        E, Dn = packed.packed_solve(D, iors, r, plv, cfg, 8)
        for k, (Dk, rad, lv) in enumerate(probs):
            e, dk = pnc._inner_solve(Dk, iors[k], rad, lv, cfg, 8)
            assert float(E[k]) == pytest.approx(e, rel=1e-10)
            assert torch.allclose(Dn[k], dk, atol=1e-12)
            assert e < float(pnc.coupled_energy(Dk, torch.tensor(iors[k]).to(Dk), lv, 1e-5)[0])


class TestPackedPairs:
    def test_packed_pairs_equal_each_pair_alone(self, three_pairs):
        seen: list[dict] = []
        both = reconstruct_pairs(three_pairs, CFG, progress=seen.append, pack=True)
        alone = [reconstruct(v, CFG.replace(pack=False)) for v in three_pairs]
        self._agree(both, alone)
        assert {r["pair"] for r in seen} == {0, 1, 2}
        n_per_pair = pnc.progress_steps(CFG)
        assert sum(r["pair"] == 1 for r in seen) == n_per_pair

    @pytest.mark.parametrize("robust", [{"robust_scale": 1e-3}, {"robust_scale_rel": 10.0}])
    def test_packed_pairs_equal_each_pair_alone_robust(self, three_pairs, robust):
        cfg = CFG.replace(**robust)
        both = reconstruct_pairs(three_pairs[:2], cfg, pack=True)
        alone = [reconstruct(v, cfg.replace(pack=False)) for v in three_pairs[:2]]
        self._agree(both, alone)
        # the robust energy is another problem: not the plain one's answer
        plain = reconstruct(three_pairs[0], CFG.replace(pack=False))
        assert not torch.allclose(alone[0].depth, plain.depth, atol=1e-10)

    def test_packed_pairs_equal_each_pair_alone_joint(self, three_pairs):
        """The joint (offset, IOR) refinement runs pair by pair inside the packed schedule: the
        same results as each pair alone; with one shared index it is refused."""
        cfg = CFG.replace(refine_method="joint", refine_rounds=2)
        assert packed.can_pack(cfg)
        both = reconstruct_pairs(three_pairs[:2], cfg, pack=True)
        alone = [reconstruct(v, cfg.replace(pack=False)) for v in three_pairs[:2]]
        self._agree(both, alone)
        assert sum(h["optimizer"] == "refine_joint" for h in both[0].history) == 2
        with pytest.raises(ShapeError, match="shared_ior"):
            reconstruct_pairs(three_pairs[:2], cfg, shared_ior=True)

    def test_packed_pairs_equal_each_pair_alone_converged(self, three_pairs):
        """The converged-profile refinement and its full-resolution polish run pair by pair
        inside the packed schedule: the same results as each pair alone (the refinement on the
        coarser level, two rounds, then the polish); with one shared index every pair gets the
        same index, between the pairs' own ones."""
        cfg = CFG.replace(
            refine_method="converged", refine_levels=(-2,), refine_rounds=2, iters=(6, 0),
            converged_steps=6, converged_polish=4,
        )  # fmt: skip
        assert packed.can_pack(cfg)
        both = reconstruct_pairs(three_pairs[:2], cfg, pack=True)
        alone = [reconstruct(v, cfg.replace(pack=False)) for v in three_pairs[:2]]
        self._agree(both, alone)
        assert sum(h["optimizer"] == "refine_converged" for h in both[0].history) == 2
        # the polish moved the depths: without it the finest grid keeps the refined start
        still = reconstruct(three_pairs[0], cfg.replace(pack=False, converged_polish=0))
        assert still.ior == pytest.approx(alone[0].ior, abs=1e-12)
        assert not torch.allclose(still.depth, alone[0].depth, atol=1e-10)
        seen: list[dict] = []
        shared = reconstruct_pairs(three_pairs[:2], cfg, shared_ior=True, progress=seen.append)
        assert shared[0].ior == shared[1].ior
        rounds = [(r["pair"], r["round"]) for r in seen if r.get("phase") == "IOR refinement"]
        assert sorted(rounds) == [(0, 1), (0, 2), (1, 1), (1, 2)]  # each round, for each pair
        assert alone[0].ior != pytest.approx(alone[1].ior, abs=1e-6)
        own = sorted(r.ior for r in alone)
        assert own[0] - 0.02 <= shared[0].ior <= own[1] + 0.02
        recs = [[h for h in r.history if h["optimizer"] == "refine_converged"] for r in shared]
        assert len(recs[0]) == 2 and recs[0] == recs[1]  # the summed profile, in both histories

    @staticmethod
    def _agree(both, alone):
        for b, a in zip(both, alone, strict=True):
            assert torch.allclose(b.depth, a.depth, atol=1e-10)
            assert b.ior == pytest.approx(a.ior, abs=1e-10) and b.counts == a.counts
            assert [h["energy"] for h in b.history] == pytest.approx(
                [h["energy"] for h in a.history], rel=1e-9
            )
            assert [h["iter"] for h in b.history] == [h["iter"] for h in a.history]

    def test_shared_ior_gives_one_index_that_lowers_the_summed_energy(self, three_pairs):
        pairs = three_pairs[:2]
        shared = reconstruct_pairs(pairs, CFG, shared_ior=True)
        own = reconstruct_pairs(pairs, CFG)
        assert shared[0].ior == shared[1].ior
        assert own[0].ior != own[1].ior
        assert min(r.ior for r in own) - 1e-9 <= shared[0].ior <= max(r.ior for r in own) + 0.02

    def test_pack_refused_where_it_cannot_run(self, sphere32):
        small = [v.subsample(2) for v in sphere32[3]]
        with pytest.raises(ShapeError, match="one image size"):
            reconstruct_pairs([sphere32[3], small], CFG, pack=True)
        with pytest.raises(ShapeError, match="settings"):
            reconstruct_pairs([sphere32[3]], CFG.replace(crop=True), shared_ior=True)


class TestChunksAndThickness:
    def test_chunks_give_the_same_results(self, three_pairs):
        pairs = three_pairs[:2]
        one = reconstruct_pairs(pairs, CFG.replace(pack_pixels=1), pack=True)  # 1 per solve
        assert packed.chunk_size(CFG.replace(pack_pixels=1), (32, 32)) == 1
        assert packed.chunk_size(CFG, (32, 32)) == (1 << 19) // 2048
        all_ = reconstruct_pairs(pairs, CFG, pack=True)
        for a, b in zip(one, all_, strict=True):
            assert torch.allclose(a.depth, b.depth, atol=1e-10)
            assert a.ior == pytest.approx(b.ior, abs=1e-10)

    def test_thickness_start_keeps_the_round_start_of_a_sphere(self, sphere32):
        views = sphere32[3]
        cfg = CFG.replace(init_scales=(0.4, 1.0, 1.8), search_inner=10)
        corr = [v.subsample(2) for v in views]
        D_full, rad = pnc.initial_depths(views)
        lv = PNCLevel.build(corr, D_full.median(), 9)
        D0 = torch.stack(
            [pnc._resample_depth(D_full[k], views[k].camera, corr[k].camera) for k in (0, 1)]
        )
        zc = pnc._pivot_depths(views)
        Ds, s, _ = packed.thickness_start(D0, zc, 1.5, float(rad), lv, cfg)
        assert s == 1.0 and torch.equal(Ds, D0)  # the start itself, not a rounded copy
        # from a start 2.5 times too flat the thickest scale (nearest the round start) wins
        flat = zc.reshape(2, 1, 1) + 0.4 * (D0 - zc.reshape(2, 1, 1))
        _, s2, _ = packed.thickness_start(flat, zc, 1.5, float(rad), lv, cfg)
        assert s2 == 1.8

    def test_settings_are_checked(self):
        with pytest.raises(ShapeError, match="init_scales"):
            PNCConfig(init_scales=(0.0, 1.0))
        with pytest.raises(ShapeError, match="pack_pixels"):
            PNCConfig(pack_pixels=0)


class TestRecentredRefinement:
    """``refine_recentre``: extra profile steps of the same width, re-centred on the index kept,
    while that index lies on the edge of the window."""

    # no coarse search: the refinement starts at ior_init, 0.05 below the truth, where the
    # profile falls over the whole first window
    C = CFG.replace(search_rounds=0, init_scales=(), ior_init=1.45, refine_ior=0.01)

    def test_edge_rule(self):
        assert pnc._on_window_edge(1.51, 1.50, 0.01)
        assert pnc._on_window_edge(1.48, 1.50, 0.01)
        assert not pnc._on_window_edge(1.505, 1.50, 0.01)
        # once the steps have gone one way, a step back ends the re-centring
        assert pnc._on_window_edge(1.51, 1.50, 0.01, sign=1.0)
        assert not pnc._on_window_edge(1.49, 1.50, 0.01, sign=1.0)

    def test_recentred_steps_travel_where_the_profile_falls(self, sphere32):
        views = sphere32[3]
        one = reconstruct(views, self.C.replace(pack=False))
        more = reconstruct(views, self.C.replace(pack=False, refine_recentre=3))
        n_one = sum(h["optimizer"] == "refine_ior" for h in one.history)
        n_more = sum(h["optimizer"] == "refine_ior" for h in more.history)
        assert n_one == 1 and n_more > 1  # the first step ended on its window's edge
        # every step a re-centred one moved, the lower the energy and the nearer the truth
        assert more.ior > one.ior + 0.005
        assert abs(more.ior - 1.5) < abs(one.ior - 1.5)
        # the default (0) is the one-window refinement, bit for bit
        again = reconstruct(views, self.C.replace(pack=False, refine_recentre=0))
        assert again.ior == one.ior and torch.equal(again.depth, one.depth)

    def test_packed_pairs_equal_each_pair_alone(self, three_pairs):
        # five: the pairs stop re-centring at different steps (the packed steps then run
        # on a subset of the pairs)
        c = self.C.replace(refine_recentre=5)
        both = reconstruct_pairs(three_pairs, c, pack=True)
        alone = [reconstruct(v, c.replace(pack=False)) for v in three_pairs]
        for b, a in zip(both, alone, strict=True):
            assert torch.allclose(b.depth, a.depth, atol=1e-10)
            assert b.ior == pytest.approx(a.ior, abs=1e-10)
            assert [h["iter"] for h in b.history] == [h["iter"] for h in a.history]
        steps = [sum(h["optimizer"] == "refine_ior" for h in r.history) for r in both]
        assert len(set(steps)) > 1

    def test_setting_is_checked(self):
        with pytest.raises(ShapeError, match="refine_recentre"):
            PNCConfig(refine_recentre=-1)


class TestMergedCast:
    @pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
    def test_both_views_in_one_cast_equal_two_casts_bit_for_bit(self, three_pairs, dtype):
        probs = [_problem([v.to(dtype=dtype) for v in vs]) for vs in three_pairs[1:]]
        plv = packed.PackedLevel.from_levels([p[2] for p in probs])
        # fewer rays in the back view (the turned views of the bench have as many): the
        # padding of the merged cast is exercised
        plv = dataclasses.replace(
            plv, o=[plv.o[0], plv.o[1][:, :-17]], d=[plv.d[0], plv.d[1][:, :-17]]
        )
        assert plv.o[0].shape[1] == plv.o[1].shape[1] + 17
        D = torch.stack([p[0] for p in probs]).requires_grad_(True)
        t0s = [torch.full(plv.o[v].shape[:2], 0.05, dtype=dtype) for v in (0, 1)]
        for warm in (False, True):
            both = packed._cast_both(D, plv, t0s, [warm, warm], 10)
            for v in (0, 1):
                one = packed.intersect_packed(
                    plv.o[v], plv.d[v], D[:, 1 - v], plv.proj[:, 1 - v], t0s[v],
                    iters=4 if warm else 10,
                )  # fmt: skip
                for a, b in zip(both[v], one, strict=True):
                    assert torch.equal(a, b)
                (ga,) = torch.autograd.grad(both[v][0].sum(), D, retain_graph=True)
                (gb,) = torch.autograd.grad(one[0].sum(), D)
                assert torch.equal(ga, gb) and float(ga.abs().max()) > 0


class TestExtrapolatedProfile:
    """``refine_extrapolate``: the profile points' energies extrapolated to their limit."""

    def test_aitken_limit_of_a_geometric_tail_and_the_fallbacks(self):
        E, A = 2.0, torch.tensor([1.0, 0.5, 3.0], dtype=torch.float64)
        q = torch.tensor([0.5, 0.8, 0.2], dtype=torch.float64)
        e = [E + A * q**k for k in (0, 1, 2)]
        torch.testing.assert_close(
            packed.aitken_limit(*e), torch.full_like(A, E), rtol=0, atol=1e-13
        )
        # rising, stalled or not contracting: the last term as it is
        e0 = torch.tensor([1.0, 1.0, 1.0, 1.0], dtype=torch.float64)
        e1 = torch.tensor([1.1, 1.0, 0.9, 0.9], dtype=torch.float64)
        e2 = torch.tensor([1.0, 0.9, 0.85, 0.7], dtype=torch.float64)  # q: -, -, 0.5, 2
        got = packed.aitken_limit(e0, e1, e2)
        torch.testing.assert_close(got, torch.tensor([1.0, 0.9, 0.8, 0.7], dtype=torch.float64))
        assert bool(torch.isfinite(packed.aitken_limit(e0, e0, e0)).all())

    def test_off_is_the_refinement_bit_for_bit(self, sphere32):
        c = TestRecentredRefinement.C.replace(refine_inner=9)
        views = sphere32[3]
        base = reconstruct(views, c)
        assert not PNCConfig().refine_extrapolate
        off = reconstruct(views, c.replace(refine_extrapolate=False))
        assert off.ior == base.ior and torch.equal(off.depth, base.depth)

    def test_the_solve_extrapolates_the_energy_and_keeps_the_depths(self, sphere32):
        views = sphere32[3]
        D, rad, lv = _problem(views)
        bank = packed._Bank([lv], [rad])
        jobs = [(0, D, 1.45), (0, D, 1.55)]
        plain = bank.solve(jobs, CFG, 12)
        ex = bank.solve(jobs, CFG, 12, extrapolate=True)
        for (e0, d0), (e1, d1) in zip(plain, ex, strict=True):
            assert torch.equal(d0, d1)  # the same steps: only the energy reported differs
            assert e1 < e0  # from the answer-free start the energy is still falling


class TestWorkersAndThreads:
    """``PNCConfig.pair_workers``: the pairs split over spawned processes give the pairs'
    own results; ``PNCConfig.threads``: the solve's thread count, the caller's restored."""

    def test_workers_give_each_pairs_result_and_its_records(self, three_pairs):
        one = reconstruct_pairs(three_pairs, CFG)  # all three packed in this process
        seen: list[dict] = []
        split = reconstruct_pairs(three_pairs, CFG.replace(pair_workers=2), progress=seen.append)
        TestPackedPairs._agree(split, one)  # shares [0, 1] (packed) and [2] (alone)
        n_per_pair = pnc.progress_steps(CFG)
        assert [sum(r["pair"] == p for r in seen) for p in range(3)] == [n_per_pair] * 3
        first = [r["pair"] for r in seen]
        assert max(first[: 2 * n_per_pair]) == 1 and set(first[2 * n_per_pair :]) == {2}

    def test_workers_name_the_failing_pair_and_refuse_one_index(self, three_pairs):
        bad = [three_pairs[0], three_pairs[1][:1]]
        with pytest.raises(ShapeError, match=r"^pair 1: views: expected 2 views"):
            reconstruct_pairs(bad, CFG.replace(pair_workers=2))
        with pytest.raises(ShapeError, match="pair_workers: expected 1 with shared_ior"):
            reconstruct_pairs(three_pairs, CFG.replace(pair_workers=2), shared_ior=True)
        with pytest.raises(FormatError, match="'pair_workers': expected >= 1, found 0"):
            PNCConfig(pair_workers=0)
        with pytest.raises(FormatError, match="'threads': expected >= 0, found -1"):
            PNCConfig(threads=-1)

    def test_threads_are_set_for_the_solve_and_restored(self, three_pairs):
        before = torch.get_num_threads()
        torch.set_num_threads(2)
        try:
            seen: list[int] = []
            cfg = CFG.replace(threads=1)
            r1 = reconstruct(three_pairs[0], cfg, lambda r: seen.append(torch.get_num_threads()))
            assert seen and set(seen) == {1}
            assert torch.get_num_threads() == 2
            seen.clear()
            rp = reconstruct_pairs(
                three_pairs[:2], cfg, lambda r: seen.append(torch.get_num_threads())
            )
            assert seen and set(seen) == {1} and torch.get_num_threads() == 2
            seen.clear()
            r0 = reconstruct(three_pairs[0], CFG, lambda r: seen.append(torch.get_num_threads()))
            assert set(seen) == {2}  # 0: the caller's count
        finally:
            torch.set_num_threads(before)
        TestPackedPairs._agree([r1, rp[0]], [r0, r0])


def test_the_casts_newton_step_in_closed_form():
    """``pnc.cast_newton_step``, the step of every ray cast: on a residual of slope 2 it lands
    on the root; a step past 5 cm is clipped to 5 cm; a slope flatter than 1e-3 is held at
    +-1e-3 with its sign; ``t`` never goes below 0."""
    from torchrecon.surface.pnc import cast_newton_step

    t = torch.tensor([0.50, 0.50, 0.50, 0.50, 0.01], dtype=torch.float64)
    g0 = torch.tensor([0.02, 0.5, 1e-5, -1e-5, 0.04], dtype=torch.float64)
    slope = torch.tensor([2.0, 2.0, 1e-6, -1e-6, 1.0], dtype=torch.float64)
    out = cast_newton_step(t, g0, slope)
    expected = torch.tensor([0.49, 0.45, 0.49, 0.49, 0.0], dtype=torch.float64)
    # the held slope is the float32 constant 1e-3 (0.0010000000475): 5e-10 off on a 1 cm step
    torch.testing.assert_close(out, expected, rtol=0, atol=1e-9)
    torch.testing.assert_close(out[[0, 1, 4]], expected[[0, 1, 4]], rtol=0, atol=1e-15)
    assert out.dtype == t.dtype
