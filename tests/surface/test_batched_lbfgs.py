"""The batched L-BFGS (torchrecon.surface.batched_lbfgs) and the packed L-BFGS phases of the
converged refinement (PNCConfig.packed_lbfgs): closed-form quadratics reach their minima, each
problem follows torch.optim.LBFGS's own path, a problem's result does not depend on the other
problems of the batch, and a packed batch of pairs gives each pair's one-at-a-time result."""

from __future__ import annotations

import math

import pytest
import torch

from torchrecon.errors import ShapeError
from torchrecon.surface import packed
from torchrecon.surface.batched_lbfgs import batched_lbfgs
from torchrecon.surface.pnc import PNCConfig, reconstruct, reconstruct_pairs
from torchrecon.surface.synthetic import SHAPES, SyntheticRig, trace_view, view_correspondences


def _quadratics(B: int, n: int, seed: int = 0):
    """``B`` SPD quadratics ``0.5 x'A x - c'x`` (condition numbers about 10-40) and their
    minimisers ``A^-1 c``."""
    g = torch.Generator().manual_seed(seed)
    Q, _ = torch.linalg.qr(torch.randn(B, n, n, generator=g, dtype=torch.float64))
    lam = (
        torch.linspace(1.0, 1.0, n, dtype=torch.float64)
        + torch.rand(B, n, generator=g, dtype=torch.float64)
        * torch.tensor([10.0 * (b + 1) for b in range(B)], dtype=torch.float64)[:, None]
    )
    A = Q @ torch.diag_embed(lam) @ Q.transpose(1, 2)
    c = torch.randn(B, n, generator=g, dtype=torch.float64)
    return A, c, torch.linalg.solve(A, c)


def _energy(A, c, x):
    return lambda: 0.5 * torch.einsum("bi,bij,bj->b", x, A, x) - (c * x).sum(1)


def _alone(A: torch.Tensor, c: torch.Tensor, b: int, iters: int, tol: float):
    """Problem ``b`` of a quadratic batch solved on its own from zero (patience 2)."""
    xb = torch.zeros(1, A.shape[-1], dtype=torch.float64, requires_grad=True)
    rb = batched_lbfgs(_energy(A[b : b + 1], c[b : b + 1], xb), [xb], iters, tol=tol, patience=2)
    return xb, rb


class TestBatchedLBFGS:
    def test_quadratics_reach_their_minima(self):
        A, c, x_star = _quadratics(3, 16)
        # scaled by 1e6: the stop is torch's absolute one (a slope along the step of 1e-9),
        # which leaves |x - x*| ~ sqrt(1e-9 / (1e6 lambda_min)) ~ 3e-8
        A, c = 1e6 * A, 1e6 * c
        x = torch.zeros(3, 16, dtype=torch.float64, requires_grad=True)
        res = batched_lbfgs(_energy(A, c, x), [x], 200, history_size=20, max_ls=25)
        # the closed form: every problem at its own minimiser
        err = (x.detach() - x_star).abs().amax(1) / x_star.abs().amax(1)
        assert float(err.max()) < 1e-6, err
        E_star = -0.5 * (c * x_star).sum(1)
        assert torch.allclose(res.energy, E_star, rtol=1e-10, atol=0)
        assert all(s in ("gradient", "no_descent") for s in res.stopped)

    def test_each_problem_follows_torch_lbfgs_step_by_step(self):
        """Problem ``b`` after ``k`` steps equals torch.optim.LBFGS (max_iter 1, strong Wolfe,
        max_eval = max_ls + 1) after ``k`` steps on that problem alone."""
        A, c, _ = _quadratics(3, 12, seed=1)
        for k in (1, 3, 7):
            x = torch.zeros(3, 12, dtype=torch.float64, requires_grad=True)
            batched_lbfgs(_energy(A, c, x), [x], k, history_size=5, max_ls=5)
            for b in range(3):
                xb = torch.zeros(12, dtype=torch.float64, requires_grad=True)
                opt = torch.optim.LBFGS(
                    [xb], max_iter=1, max_eval=6, history_size=5, line_search_fn="strong_wolfe"
                )

                def closure(b=b, xb=xb, opt=opt):
                    opt.zero_grad()
                    e = 0.5 * xb @ A[b] @ xb - c[b] @ xb
                    e.backward()
                    return e

                for _ in range(k):
                    opt.step(closure)
                assert torch.allclose(x.detach()[b], xb.detach(), rtol=0, atol=1e-12)

    def test_a_problem_does_not_depend_on_the_batch(self):
        A, c, _ = _quadratics(4, 10, seed=2)
        x = torch.zeros(4, 10, dtype=torch.float64, requires_grad=True)
        res = batched_lbfgs(_energy(A, c, x), [x], 9, tol=1e-3, patience=2)
        for b in range(4):
            xb, rb = _alone(A, c, b, 9, 1e-3)
            assert torch.allclose(x.detach()[b], xb.detach()[0], rtol=0, atol=1e-13)
            assert int(rb.steps[0]) == int(res.steps[b]) and rb.stopped[0] == res.stopped[b]

    def test_per_problem_stop_and_a_non_finite_problem(self):
        """A problem started at its minimum stops at once; a problem whose energy is NaN stops
        without moving; the others run as alone. Two parameter tensors (a pyramid's layout)."""
        A, c, x_star = _quadratics(3, 8, seed=3)
        A, c = 1e6 * A, 1e6 * c
        x = torch.zeros(3, 8, dtype=torch.float64)
        x[1] = x_star[1]
        x1 = x[:, :5].clone().requires_grad_(True)
        x2 = x[:, 5:].clone().requires_grad_(True)

        def energy():
            xx = torch.cat([x1, x2], 1)
            E = 0.5 * torch.einsum("bi,bij,bj->b", xx, A, xx) - (c * xx).sum(1)
            return E * torch.tensor([1.0, 1.0, math.nan], dtype=E.dtype)  # problem 2 NaN

        res = batched_lbfgs(energy, [x1, x2], 50, history_size=10, max_ls=10)
        assert res.stopped[1] in ("gradient", "no_descent") and int(res.steps[1]) == 0
        assert res.stopped[2] == "non_finite" and int(res.steps[2]) == 0
        assert torch.equal(torch.cat([x1, x2], 1).detach()[2], torch.zeros(8, dtype=torch.float64))
        got = torch.cat([x1, x2], 1).detach()[0]
        assert float((got - x_star[0]).abs().max() / x_star[0].abs().max()) < 1e-6

    def test_a_large_finite_energy_is_solved_not_taken_for_non_finite(self):
        """A problem whose energies are large (here 2e8 at the start) is minimised like any
        other: a non-finite evaluation's stand-in value scales with the problem's start energy,
        so no finite energy is mistaken for one."""
        target = torch.tensor([[1e4, -2e4, 3e4, 5e3]], dtype=torch.float64).repeat(2, 1)
        target[1] *= 1e-3  # the second problem's energies are small
        x = torch.zeros(2, 4, dtype=torch.float64, requires_grad=True)
        res = batched_lbfgs(lambda: 0.5 * ((x - target) ** 2).sum(1), [x], 20)
        assert all(s in ("gradient", "no_descent") for s in res.stopped), res.stopped
        assert int(res.steps[0]) >= 1
        # the closed form: a separable quadratic of unit curvature, its minimiser the target
        assert float(((x.detach() - target).abs() / target.abs()).max()) < 1e-9

    def test_on_accept_sees_the_accepted_points_once_a_step(self):
        """The hook runs after every step with the parameters at the accepted points, without
        gradient; it does not change the path."""
        A, c, _ = _quadratics(2, 6, seed=4)
        x = torch.zeros(2, 6, dtype=torch.float64, requires_grad=True)
        seen: list[tuple[torch.Tensor, bool]] = []
        batched_lbfgs(
            _energy(A, c, x), [x], 4,
            on_accept=lambda: seen.append((x.detach().clone(), torch.is_grad_enabled())),
        )  # fmt: skip
        y = torch.zeros(2, 6, dtype=torch.float64, requires_grad=True)
        batched_lbfgs(_energy(A, c, y), [y], 4)
        assert len(seen) == 4 and not any(g for _, g in seen)
        assert torch.equal(seen[-1][0], x.detach()) and torch.equal(x.detach(), y.detach())
        assert not torch.equal(seen[0][0], seen[1][0])

    def test_select_drops_the_problems_not_searching(self):
        """With ``select`` an evaluation computes only the problems whose line search waits
        on it: four quadratics that stop at different steps (``tol``) reach what each reaches
        alone (1e-13), with the same steps and stops, every evaluation's energy sees only
        problems still running, and the problems evaluated add up to the sum of each
        problem's own evaluations alone (the closed count), not four times the slowest's."""
        A, c, _ = _quadratics(4, 10, seed=5)
        A = A * torch.tensor([1.0, 30.0, 3.0, 300.0], dtype=torch.float64)[:, None, None]
        x = torch.zeros(4, 10, dtype=torch.float64, requires_grad=True)
        rows = {"idx": torch.arange(4)}
        asked: list[list[int]] = []

        def select(idx):
            rows["idx"] = idx
            asked.append(idx.tolist())

        def energy():
            i = rows["idx"]
            xi = x[i]
            return 0.5 * torch.einsum("bi,bij,bj->b", xi, A[i], xi) - (c[i] * xi).sum(1)

        res = batched_lbfgs(energy, [x], 30, tol=1e-4, patience=2, select=select)
        plain = torch.zeros(4, 10, dtype=torch.float64, requires_grad=True)
        res_plain = batched_lbfgs(_energy(A, c, plain), [plain], 30, tol=1e-4, patience=2)
        alone_evals = 0
        for b in range(4):
            xb, rb = _alone(A, c, b, 30, 1e-4)
            assert torch.allclose(x.detach()[b], xb.detach()[0], rtol=0, atol=1e-13)
            assert int(rb.steps[0]) == int(res.steps[b]) and rb.stopped[0] == res.stopped[b]
            alone_evals += rb.evaluations
        assert len(set(res.steps.tolist())) > 1  # the problems stop at different steps
        assert res.problem_evaluations == alone_evals
        assert res_plain.problem_evaluations == 4 * res_plain.evaluations > alone_evals
        assert torch.equal(plain.detach(), x.detach())  # the same path without select
        assert asked[0] == [0, 1, 2, 3] and any(len(a) < 4 for a in asked)
        last = {b: max(k for k, a in enumerate(asked) if b in a) for b in range(4)}
        # a problem that stopped is never asked again: the first to stop leaves first
        first = min(range(4), key=lambda b: int(res.steps[b]))
        assert last[first] < max(last.values())

    def test_bad_arguments_are_one_line(self):
        a = torch.zeros(2, 3, requires_grad=True)
        b = torch.zeros(3, 3, requires_grad=True)
        with pytest.raises(ShapeError, match="leading batch of 2"):
            batched_lbfgs(lambda: a.sum(1), [a, b], 3)
        with pytest.raises(ShapeError, match=r"expected \(2,\) energies"):
            batched_lbfgs(lambda: a.sum(), [a], 3)
        with pytest.raises(ShapeError, match="history_size >= 1"):
            batched_lbfgs(lambda: a.sum(1), [a], 3, history_size=0)


def _views(shape: str, size: int, a0: float):
    rig = SyntheticRig(width=size, height=size)
    sh = SHAPES[shape]()
    return [view_correspondences(trace_view(sh, rig, 1.5, a), rig) for a in (a0, a0 + math.pi)]


CFG = PNCConfig(
    strides=(2, 1), iters=(6, 0), search_rounds=1, search_inner=4, denoise_window=0,
    ior_init=1.45, refine_method="converged", refine_levels=(-2,), refine_rounds=1,
    converged_steps=5, converged_polish=3, packed_lbfgs=True,
)  # fmt: skip


@pytest.fixture(scope="module")
def two_pairs():
    return [_views("sphere", 24, 0.0), _views("ellipsoid", 24, 0.4)]


class TestPackedLBFGSPhases:
    def test_a_packed_batch_gives_each_pairs_result_alone(self, two_pairs):
        """The converged refinement's profile points and the polish of two pairs as packed
        L-BFGS problems give each pair's result solved alone (float64; measured 5e-10 mm at
        32 px), and the one-pair batched L-BFGS gives torch.optim.LBFGS's result (measured
        3e-10 mm: the re-evaluation torch spends at the start of every step is the same
        point's value, to the ray casts' warm start)."""
        assert packed.can_pack(CFG)
        seen: list[dict] = []
        both = reconstruct_pairs(two_pairs, CFG, pack=True, progress=seen.append)
        alone = [reconstruct(v, CFG.replace(pack=False)) for v in two_pairs]
        torch_path = [
            reconstruct(v, CFG.replace(pack=False, packed_lbfgs=False)) for v in two_pairs
        ]
        assert both[0].ior != pytest.approx(both[1].ior, abs=1e-6)  # two different problems
        for b, a, t in zip(both, alone, torch_path, strict=True):
            assert b.depth.dtype == torch.float64
            assert torch.allclose(b.depth, a.depth, rtol=0, atol=1e-8)
            assert b.ior == pytest.approx(a.ior, abs=1e-9)
            assert torch.allclose(a.depth, t.depth, rtol=0, atol=1e-8)
            assert a.ior == pytest.approx(t.ior, abs=1e-9)
            recs = [h for h in b.history if h["optimizer"] == "refine_converged"]
            assert len(recs) == 1 and len(recs[0]["profile"]) >= 3
        rounds = sorted(r["pair"] for r in seen if r.get("phase") == "IOR refinement")
        assert rounds == [0, 1]

    def test_shared_index_packs_the_pairs_at_each_point(self, two_pairs):
        """With one shared index the pairs at each profile point are one packed solve: the
        same shared index as the torch.optim.LBFGS path, to rounding."""
        new = reconstruct_pairs(two_pairs, CFG, shared_ior=True)
        old = reconstruct_pairs(two_pairs, CFG.replace(packed_lbfgs=False), shared_ior=True)
        assert new[0].ior == new[1].ior
        assert new[0].ior == pytest.approx(old[0].ior, abs=1e-9)
        for a, b in zip(new, old, strict=True):
            assert torch.allclose(a.depth, b.depth, rtol=0, atol=1e-8)

    @pytest.mark.parametrize("recast", [False, True])
    def test_one_solve_equals_the_torch_solve(self, two_pairs, recast):
        """One converged solve on a 24 px pair (float64, from the answer-free start): the
        batched L-BFGS, with or without the re-cast at the accepted points, gives
        torch.optim.LBFGS's depths, energy and profile slope."""
        from torchrecon.surface import pnc

        views = two_pairs[1]
        D, rad = pnc.initial_depths(views)
        lv = pnc.PNCLevel.build(views, D.median(), 9)
        cfg = CFG.replace(packed_lbfgs_recast=recast)
        E1, D1, g1 = pnc._lbfgs_solve(D, 1.47, float(rad), lv, cfg, 8, 1e-2, 3)
        E0, D0, g0 = pnc._lbfgs_solve(
            D, 1.47, float(rad), lv, cfg.replace(packed_lbfgs=False), 8, 1e-2, 3
        )
        assert torch.allclose(D1, D0, rtol=0, atol=1e-8)
        assert E1 == pytest.approx(E0, rel=1e-8) and g1 == pytest.approx(g0, rel=1e-6)
        assert not torch.allclose(D1, D, atol=1e-6)  # it moved


def _jobs(two_pairs, iors=(1.47, 1.52)):
    from torchrecon.surface import pnc

    jobs = []
    for views, n in zip(two_pairs, iors, strict=True):
        D, rad = pnc.initial_depths(views)
        jobs.append((D, n, float(rad), pnc.PNCLevel.build(views, D.median(), 9)))
    return jobs


class TestRepack:
    def test_take_gives_the_subsets_own_level(self, two_pairs):
        """A level's problems ``idx`` taken out (:meth:`PackedLevel.take`, the PCA windows
        re-indexed) give the energies and term masks of a level packed from those problems
        alone (float64, to 1e-12)."""
        jobs = _jobs(two_pairs)
        lvs = [jobs[0][3], jobs[1][3], jobs[0][3]]
        D = torch.stack([jobs[0][0], jobs[1][0], jobs[0][0] * 1.001])
        n = torch.tensor([1.47, 1.52, 1.5], dtype=D.dtype)
        full = packed.PackedLevel.from_levels(lvs)
        full.fix_select(3)
        idx = torch.tensor([1, 2])
        sub = full.take(idx, 3)
        alone = packed.PackedLevel.from_levels(lvs[1:])
        alone.fix_select(3)
        E_s, t_s = packed.packed_energy(D[idx], n[idx], sub)
        E_a, t_a = packed.packed_energy(D[idx], n[idx], alone)
        assert torch.allclose(E_s, E_a, rtol=1e-12, atol=0)
        assert int(t_s["n_terms"].sum()) == int(t_a["n_terms"].sum()) > 0
        assert sub.pca_select.shape[0] == alone.pca_select.shape[0] < full.pca_select.shape[0]

    def test_a_repacked_solve_gives_the_lock_step_solve(self, two_pairs):
        """Two different problems solved as one packed L-BFGS problem with and without
        dropping the problems not searching give each problem's depths to 1e-8 mm and its
        energy and profile slope to 1e-6 (float64; the ray casts' warm start of a dropped
        problem is its own last trial instead of its step's start), and each equals the
        problem solved alone."""
        jobs = _jobs(two_pairs)
        cfg = CFG.replace(packed_lbfgs_repack=True)
        assert not CFG.packed_lbfgs_repack  # opt-in
        rep = packed.lbfgs_solve_levels(jobs, cfg, 8, 1e-2, 3)
        lock = packed.lbfgs_solve_levels(jobs, cfg.replace(packed_lbfgs_repack=False), 8, 1e-2, 3)
        for b, ((E1, D1, g1), (E0, D0, g0)) in enumerate(zip(rep, lock, strict=True)):
            assert torch.allclose(D1, D0, rtol=0, atol=1e-8)
            assert E1 == pytest.approx(E0, rel=1e-6) and g1 == pytest.approx(g0, rel=1e-6)
            (Ea, Da, ga) = packed.lbfgs_solve_levels([jobs[b]], cfg, 8, 1e-2, 3)[0]
            assert torch.allclose(D1, Da, rtol=0, atol=1e-8)
            assert not torch.allclose(D1, jobs[b][0], atol=1e-6)  # it moved


class TestPackedProfilePoints:
    def test_it_is_refused_where_it_cannot_act(self):
        """``converged_pack_points`` packs the converged refinement's round points through the
        packed L-BFGS: without either it would be ignored, so it is refused in one line."""
        with pytest.raises(
            ShapeError,
            match=r"converged_pack_points: expected refine_method "
            r"'converged' with packed_lbfgs true.*found refine_method 'profile'",
        ):
            PNCConfig(converged_pack_points=True)
        with pytest.raises(ShapeError, match=r"packed_lbfgs False"):
            PNCConfig(refine_method="converged", converged_pack_points=True)
        ok = PNCConfig(refine_method="converged", packed_lbfgs=True, converged_pack_points=True)
        assert ok.converged_pack_points

    def test_one_pairs_round_points_packed_give_the_one_after_the_other_result(
        self, two_pairs, monkeypatch
    ):
        """``converged_pack_points``: one pair's points ``c - h`` and ``c + h`` of a round
        solved as one packed L-BFGS problem (both warm-started from the centre, as one after
        the other) give the same profile, depths and index (float64, 24 px: each problem's
        own history, line search and stop), in fewer packed solves (the two points one)."""
        calls: list[int] = []
        solve = packed.lbfgs_solve_levels

        def counted(jobs, *a, **k):
            calls.append(len(jobs))
            return solve(jobs, *a, **k)

        monkeypatch.setattr(packed, "lbfgs_solve_levels", counted)
        cfg = CFG.replace(polish_iters=(0, 0))  # the refinement's solves alone
        assert not cfg.converged_pack_points  # opt-in
        out = []
        for on in (False, True):
            calls.clear()
            res = reconstruct(two_pairs[1], cfg.replace(converged_pack_points=on))
            out.append((res, [n for n in calls if n]))  # (an empty call: no vertex to solve)
        (r0, c0), (r1, c1) = out
        assert c0[:3] == [1, 1, 1] and c1[:2] == [1, 2]  # the centre, then c - h and c + h
        assert len(c0) == len(c1) + 1
        assert torch.allclose(r1.depth, r0.depth, rtol=0, atol=1e-8)
        assert r1.ior == pytest.approx(r0.ior, abs=1e-9)
        p0, p1 = ([h["profile"] for h in r.history if h["optimizer"] == "refine_converged"]
                  for r in (r0, r1))  # fmt: skip
        assert len(p0) == len(p1) == 1 and len(p0[0]) == len(p1[0]) >= 3
        for a, b in zip(p0[0], p1[0], strict=True):
            assert a[0] == pytest.approx(b[0], abs=1e-12)
            assert a[1] == pytest.approx(b[1], rel=1e-8)
