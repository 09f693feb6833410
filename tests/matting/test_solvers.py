"""Solvers on synthetic per-pixel signals with known sparse line transport."""

from __future__ import annotations

import pytest
import torch
from scipy.optimize import nnls

from torchrecon.errors import ShapeError
from torchrecon.matting.dft import dft_line_weights, solve_dft
from torchrecon.matting.patterns import LineCode
from torchrecon.matting.plan import make_plan
from torchrecon.matting.solvers import PartialDFT, nnls_small, solve_fista, solve_greedy


def synthetic(code: LineCode, omega, p: int, seed: int, dtype=torch.float64, max_span: int = 3):
    """Random transports of 1..max_span adjacent lines (sum 1) and their signals z = A w."""
    g = torch.Generator().manual_seed(seed)
    n = code.n
    start = torch.randint(0, n - max_span, (p,), generator=g)
    span = torch.randint(1, max_span + 1, (p,), generator=g)
    w = torch.zeros(p, n, dtype=dtype)
    for j in range(max_span):
        on = j < span
        rows = torch.nonzero(on).flatten()
        w[rows, start[rows] + j] = torch.rand(rows.numel(), generator=g, dtype=dtype) + 0.2
    w = w / w.sum(1, keepdim=True)
    z = w @ code.atoms(omega, dtype).T
    return w, z


def dense(sol, n):
    return torch.zeros(sol.index.shape[0], n, dtype=sol.weight.dtype).scatter_add_(
        1, sol.index, sol.weight
    )


class TestPartialDFT:
    def test_forward_matches_dense_atoms(self, dtype):
        plan = make_plan(96, 96, 40, regions=4, seed=2)
        op = PartialDFT(plan.row, plan.omega_row, dtype)
        w = torch.rand(7, 96, dtype=dtype)
        ref = w @ plan.row.atoms(plan.omega_row, dtype).T
        tol = 1e-4 if dtype == torch.float32 else 1e-10
        assert torch.allclose(op.forward(w), ref, atol=tol)

    def test_adjoint_identity(self):
        plan = make_plan(80, 80, 30, regions=3, seed=4)
        op = PartialDFT(plan.col, plan.omega_col, torch.float64)
        g = torch.Generator().manual_seed(0)
        x = torch.randn(5, 80, generator=g, dtype=torch.float64)
        r = torch.randn(5, plan.omega_col.numel(), generator=g, dtype=torch.float64)
        lhs = (op.forward(x) * r).sum(-1)
        rhs = (x * op.adjoint(r)).sum(-1)
        assert torch.allclose(lhs, rhs, atol=1e-10)

    def test_lipschitz_is_the_largest_eigenvalue(self):
        plan = make_plan(64, 64, 30, regions=4, seed=1)
        a = plan.row.atoms(plan.omega_row, torch.float64)
        lam = float(torch.linalg.eigvalsh(a.T @ a).max())
        est = PartialDFT(plan.row, plan.omega_row, torch.float64).lipschitz(iters=200)
        assert lam <= est <= 1.06 * lam


class TestNNLS:
    def test_matches_scipy(self):
        g = torch.Generator().manual_seed(3)
        a = torch.randn(50, 40, 6, generator=g, dtype=torch.float64)
        y = torch.randn(50, 40, generator=g, dtype=torch.float64)
        gram = a.transpose(1, 2) @ a
        b = torch.einsum("pms,pm->ps", a, y)
        w = nnls_small(gram, b, passes=8)
        ref = torch.stack(
            [torch.from_numpy(nnls(a[i].numpy(), y[i].numpy())[0]) for i in range(50)]
        )
        assert float(w.min()) >= 0
        # random (badly conditioned, many active constraints) systems: exact within 8 passes
        exact = (w - ref).abs().amax(-1) < 1e-8
        assert bool(exact.all())
        obj = lambda x: 0.5 * torch.einsum("ps,pst,pt->p", x, gram, x) - (x * b).sum(-1)  # noqa: E731
        assert bool((obj(w) - obj(ref) <= 1e-2 * obj(ref).abs() + 1e-9).all())

    def test_mask_forces_zero(self):
        gram = torch.eye(3, dtype=torch.float64).expand(4, 3, 3)
        b = torch.ones(4, 3, dtype=torch.float64)
        mask = torch.tensor([[True, False, True]] * 4)
        w = nnls_small(gram, b, mask)
        assert w[:, 1].abs().max() == 0 and torch.allclose(w[:, 0], torch.ones(4, dtype=w.dtype))

    def test_bad_shapes(self):
        with pytest.raises(ShapeError, match="b"):
            nnls_small(torch.eye(3).expand(2, 3, 3), torch.ones(2, 4))


class TestGreedy:
    @pytest.mark.parametrize("regions", [1, 2, 4])
    def test_exact_support_noiseless(self, regions):
        plan = make_plan(256, 256, 120, regions=regions, seed=regions)
        w, z = synthetic(plan.row, plan.omega_row, 400, seed=1)
        sol = solve_greedy(z, plan.row, plan.omega_row, chunk=128)
        got = dense(sol, 256)
        assert torch.equal(got > 1e-6, w > 0)
        assert float((got - w).abs().max()) < 1e-6

    def test_subpixel_location_under_noise(self):
        plan = make_plan(1024, 1024, 320, regions=4, seed=0)
        w, z = synthetic(plan.row, plan.omega_row, 3000, seed=2, dtype=torch.float32)
        g = torch.Generator().manual_seed(5)
        sigma = 0.015  # camera noise 0.005 of white, in units of xi * rho
        zn = z + sigma * torch.randn(z.shape, generator=g)
        sol = solve_greedy(zn, plan.row, plan.omega_row)
        true_loc = (w * torch.arange(1024.0)).sum(1)
        err = (sol.location - true_loc).abs()
        # reached: median ~0.003, max ~0.03 lines; the support never leaves the true window
        assert float(err.median()) < 0.01
        assert float(err.max()) < 0.1
        assert torch.allclose(sol.weight.sum(-1), torch.ones(3000), atol=1e-5)
        # residual estimates the noise level
        assert abs(float(sol.residual.median()) / sigma - 1) < 0.1

    def test_two_separate_groups(self):
        code = LineCode(512, 4)
        om = make_plan(512, 512, 200, regions=4, seed=9).omega_row
        w = torch.zeros(3, 512, dtype=torch.float64)
        w[0, [40, 41]] = torch.tensor([0.5, 0.2], dtype=torch.float64)
        w[0, 300] = 0.3
        w[1, 511] = 1.0
        w[2, [127, 128]] = 0.5  # across a phase-region boundary (frequencies 128 and 1)
        z = w @ code.atoms(om, torch.float64).T
        sol = solve_greedy(z, code, om)
        assert torch.allclose(dense(sol, 512), w, atol=1e-8)

    def test_zero_signal_gives_zero_weights_not_nan(self):
        plan = make_plan(64, 64, 30)
        z = torch.zeros(4, plan.omega_row.numel())
        sol = solve_greedy(z, plan.row, plan.omega_row)
        assert bool(torch.isfinite(sol.weight).all()) and float(sol.weight.abs().sum()) == 0

    def test_bad_input(self):
        plan = make_plan(64, 64, 30)
        with pytest.raises(ShapeError, match="z: expected shape"):
            solve_greedy(torch.zeros(4, 3), plan.row, plan.omega_row)
        with pytest.raises(ShapeError, match="omega"):
            solve_greedy(torch.zeros(4, 2), plan.row, torch.tensor([0, 999]))


class TestFista:
    def test_recovers_sparse_transport(self):
        plan = make_plan(256, 256, 120, regions=4, seed=3)
        w, z = synthetic(plan.row, plan.omega_row, 64, seed=4, dtype=torch.float64)
        sol = solve_fista(z, plan.row, plan.omega_row, iters=60)
        got = dense(sol, 256)
        assert float((got - w).abs().sum(-1).max()) < 1e-5


class TestDFT:
    @pytest.mark.parametrize("regions", [1, 2, 3, 4, 5])
    def test_exact_on_noiseless_full_period(self, regions):
        code = LineCode(100, regions)
        w, z = synthetic(code, torch.arange(code.period), 300, seed=regions)
        got = dense(solve_dft(z, code), 100)
        assert float((got - w).abs().max()) < 1e-10

    def test_dense_weights_linear_in_signal(self):
        code = LineCode(60, 4)
        w, z = synthetic(code, torch.arange(code.period), 50, seed=0)
        assert torch.allclose(dft_line_weights(z, code), w, atol=1e-12)

    def test_needs_the_full_period(self):
        code = LineCode(60, 4)
        with pytest.raises(ShapeError, match="all 31 frames"):
            solve_dft(torch.zeros(3, 20, dtype=torch.float64), code)
