"""Matting ops across devices, dtypes and batches: solvers, the DFT baseline, patterns."""

from __future__ import annotations

import pytest
import torch

from tests.op_testing import OpTester, assert_close, assert_follows
from torchrecon.matting import (
    LineSolution,
    Matte,
    PartialDFT,
    emitted,
    make_plan,
    nnls_small,
    solve_dft,
    solve_fista,
    solve_greedy,
    to_display,
)
from torchrecon.matting.dft import dft_line_weights
from torchrecon.matting.patterns import LineCode

PLAN = make_plan(32, 24, 30, regions=2, seed=3)
CODE, OMEGA = PLAN.row, PLAN.omega_row  # 32 lines, a random subset of the period


def one_line_signals(code, omega, lines, dtype, device):
    """``z = A w`` of pixels whose light comes from a single (given) line each: ``(P, M)``."""
    w = torch.zeros(len(lines), code.n, dtype=torch.float64)
    w[torch.arange(len(lines)), torch.tensor(lines)] = 1.0
    return (w @ code.atoms(omega, torch.float64).T).to(device, dtype)


def two_line_signals(code, omega, batch, dtype, device, seed=0):
    """Pixels lit by two adjacent lines with random weights (sum 1): ``(P, M)``, ``(P, n)``."""
    g = torch.Generator().manual_seed(seed)
    start = torch.randint(1, code.n - 2, (batch,), generator=g)
    a = torch.rand(batch, generator=g, dtype=torch.float64) * 0.6 + 0.2
    w = torch.zeros(batch, code.n, dtype=torch.float64)
    w[torch.arange(batch), start] = a
    w[torch.arange(batch), start + 1] = 1 - a
    z = w @ code.atoms(omega, torch.float64).T
    return z.to(device, dtype), w


# ---------------------------------------------------------------------------- operators
class TestPartialDFTForward(OpTester):
    batch_dims = (0,)
    differentiable = True

    def op(self, w):
        return PartialDFT(CODE, OMEGA.to(w.device), w.dtype, w.device).forward(w)

    def inputs(self, batch, device, dtype):
        return (
            torch.rand(batch, CODE.n, generator=self.generator(), dtype=torch.float64).to(
                device, dtype
            ),
        )

    def expected_shapes(self, batch):
        return [(batch, OMEGA.numel())]

    def test_matches_the_dense_atoms(self, device, dtype):
        (w,) = self.inputs(4, device, dtype)
        ref = w @ CODE.atoms(OMEGA.to(device), dtype).T
        assert_close(self.op(w), ref, rtol=0.0, atol=1e-5 if dtype == torch.float32 else 1e-12)


class TestPartialDFTAdjoint(OpTester):
    batch_dims = (0,)
    differentiable = True

    def op(self, r):
        return PartialDFT(CODE, OMEGA.to(r.device), r.dtype, r.device).adjoint(r)

    def inputs(self, batch, device, dtype):
        r = torch.randn(batch, OMEGA.numel(), generator=self.generator(), dtype=torch.float64)
        return (r.to(device, dtype),)

    def expected_shapes(self, batch):
        return [(batch, CODE.n)]

    def test_matches_the_dense_transpose(self, device, dtype):
        (r,) = self.inputs(4, device, dtype)
        ref = r @ CODE.atoms(OMEGA.to(device), dtype)
        assert_close(self.op(r), ref, rtol=0.0, atol=1e-5 if dtype == torch.float32 else 1e-12)

    def test_lipschitz_in_the_operator_dtype(self, device, dtype):
        op = PartialDFT(CODE, OMEGA.to(device), dtype, device)
        a = CODE.atoms(OMEGA, torch.float64)
        lam = float(torch.linalg.eigvalsh(a.T @ a).max())
        assert lam <= op.lipschitz(iters=200) <= 1.06 * lam


class TestNNLSSmall(OpTester):
    batch_dims = (0, 0, 0)

    def op(self, gram, b, mask):
        return nnls_small(gram, b, mask)

    def inputs(self, batch, device, dtype):
        g = self.generator(1)
        a = torch.randn(batch, 12, 4, generator=g, dtype=torch.float64)
        y = torch.randn(batch, 12, generator=g, dtype=torch.float64)
        gram = a.transpose(1, 2) @ a + 0.1 * torch.eye(4, dtype=torch.float64)
        b = torch.einsum("pms,pm->ps", a, y)
        mask = torch.rand(batch, 4, generator=g) > 0.2
        return gram.to(device, dtype), b.to(device, dtype), mask.to(device)

    def expected_shapes(self, batch):
        return [(batch, 4)]

    def test_diagonal_system_known_answer(self, device, dtype):
        d = torch.tensor([[1.0, 2.0, 4.0], [0.5, 1.0, 2.0]], dtype=dtype, device=device)
        b = torch.tensor([[1.0, -2.0, 2.0], [1.0, 1.0, -1.0]], dtype=dtype, device=device)
        mask = torch.tensor([[True, True, True], [True, False, True]], device=device)
        w = nnls_small(torch.diag_embed(d), b, mask)
        want = torch.tensor([[1.0, 0.0, 0.5], [2.0, 0.0, 0.0]], dtype=dtype, device=device)
        assert_follows(w, device, dtype)
        assert_close(w, want, rtol=0.0, atol=1e-6)


# ---------------------------------------------------------------------------- solvers
class _SolverTester(OpTester):
    """A solver on ``P`` pixel-channels: each answer depends only on its own row.

    ``groups=1``: the greedy search for a second window compares each residual with the chunk's
    median residual (documented in ``_refit_windows``), so with two groups a pixel's answer may
    depend on its chunk-mates; one group keeps the rows independent."""

    batch_dims = (0,)
    batch_size = 4
    lines = [0, 5, 17, 31]
    code = CODE

    def inputs(self, batch, device, dtype):
        return (two_line_signals(CODE, OMEGA, batch, dtype, device)[0],)

    def canonical(self, sol):
        # dense weights: the order of (near-)zero top-K slots is arbitrary; the squared residual:
        # it is formed from the Gram identity, so near 0 its square root amplifies rounding
        dense = torch.zeros(sol.index.shape[0], self.code.n, dtype=sol.weight.dtype)
        return dense.scatter_add_(1, sol.index, sol.weight), sol.location, sol.residual**2

    def expected_shapes(self, batch):
        return [(batch, 5), (batch, 5), (batch,), (batch,), (batch, 5)]

    def test_single_lines_are_recovered_exactly(self, device, dtype):
        lines = self.lines
        sol = self.op(self.signals(lines, dtype, device))
        assert isinstance(sol, LineSolution)
        assert_follows(sol, device, dtype)
        assert sol.index.dtype == torch.long
        want = torch.tensor(lines, device=device)
        assert torch.equal(sol.index[:, 0], want)
        assert_close(
            sol.weight[:, 0], torch.ones(4, dtype=dtype, device=device), rtol=0.0, atol=1e-4
        )
        assert_close(sol.location, want.to(dtype), rtol=0.0, atol=1e-3)
        assert float(sol.residual.max()) < 1e-3

    def test_two_adjacent_lines_give_the_weighted_location(self, dtype):
        z, w = two_line_signals(CODE, OMEGA, 6, dtype, "cpu", seed=5)
        sol = self.op(z)
        want = (w * torch.arange(CODE.n, dtype=torch.float64)).sum(-1)
        assert_close(sol.location.double(), want, rtol=0.0, atol=2e-3)

    def test_chunks_do_not_change_the_answer(self, dtype):
        (z,) = self.inputs(7, "cpu", dtype)
        assert_close(self.canonical(self.op(z, chunk=3)), self.canonical(self.op(z, chunk=None)))

    def signals(self, lines, dtype, device):
        return one_line_signals(CODE, OMEGA, lines, dtype, device)


class TestSolveGreedy(_SolverTester):
    def op(self, z, chunk=16384):
        return solve_greedy(z, CODE, OMEGA.to(z.device), width=5, groups=1, chunk=chunk)


class TestSolveFista(_SolverTester):
    def op(self, z, chunk=8192):
        return solve_fista(z, CODE, OMEGA.to(z.device), iters=40, width=5, groups=1, chunk=chunk)


FULL = LineCode(24, regions=3)
T_FULL = torch.arange(FULL.period)


class TestSolveDFT(_SolverTester):
    lines = [0, 5, 17, 23]
    code = FULL

    def op(self, z, chunk=16384):
        return solve_dft(z, FULL, width=5, groups=2, chunk=chunk)

    def inputs(self, batch, device, dtype):
        return (two_line_signals(FULL, T_FULL, batch, dtype, device)[0],)

    def expected_shapes(self, batch):
        return [(batch, 10), (batch, 10), (batch,), (batch,), (batch, 10)]

    def signals(self, lines, dtype, device):
        return one_line_signals(FULL, T_FULL, lines, dtype, device)

    def test_two_adjacent_lines_give_the_weighted_location(self, dtype):
        z, w = two_line_signals(FULL, T_FULL, 6, dtype, "cpu", seed=5)
        want = (w * torch.arange(FULL.n, dtype=torch.float64)).sum(-1)
        assert_close(self.op(z).location.double(), want, rtol=0.0, atol=1e-4)


class TestDFTLineWeights(OpTester):
    """The dense weights of a full period: linear (so differentiable) with one phase region."""

    batch_dims = (0,)
    differentiable = True

    code = LineCode(12, regions=1)

    def op(self, z):
        return dft_line_weights(z, self.code)

    def inputs(self, batch, device, dtype):
        z, _ = two_line_signals(self.code, torch.arange(self.code.period), batch, dtype, device)
        return (z,)

    def expected_shapes(self, batch):
        return [(batch, self.code.n)]

    @pytest.mark.parametrize("regions", [1, 2, 3])
    def test_inverts_the_atoms(self, regions, device, dtype):
        code = LineCode(12, regions=regions)
        z, w = two_line_signals(code, torch.arange(code.period), 5, dtype, device, seed=2)
        out = dft_line_weights(z, code)
        assert_follows(out, device, dtype)
        assert_close(
            out, w.to(device, dtype), rtol=0.0, atol=1e-5 if dtype == torch.float32 else 1e-10
        )


# ---------------------------------------------------------------------------- patterns
class TestToDisplay(OpTester):
    batch_dims = (0,)
    differentiable = True  # without quantisation, away from the clamp

    def op(self, linear):
        return to_display(linear, 2.2, bits=None)

    def inputs(self, batch, device, dtype):
        x = torch.rand(batch, 5, 3, generator=self.generator(), dtype=torch.float64) * 0.8 + 0.1
        return (x.to(device, dtype),)

    def expected_shapes(self, batch):
        return [(batch, 5, 3)]

    def test_quantised_round_trip(self, device, dtype):
        x = torch.linspace(0, 1, 11, dtype=dtype, device=device)
        v = to_display(x, 2.2, bits=8)
        assert_follows(v, device, dtype)
        assert torch.equal(v * 255, torch.round(v * 255))
        assert_close(emitted(v, 2.2), x, rtol=0.0, atol=0.02)
        assert_close(emitted(to_display(x, 2.2, bits=None), 2.2), x)


class TestEmitted(OpTester):
    batch_dims = (0,)
    differentiable = True

    def op(self, display):
        return emitted(display, 2.2)

    def inputs(self, batch, device, dtype):
        x = torch.rand(batch, 4, generator=self.generator(), dtype=torch.float64) * 0.8 + 0.1
        return (x.to(device, dtype),)

    def expected_shapes(self, batch):
        return [(batch, 4)]

    def test_known_values(self, device, dtype):
        v = torch.tensor([0.0, 0.5, 1.0, 2.0], dtype=dtype, device=device)
        want = torch.tensor([0.0, 0.5**2.2, 1.0, 1.0], dtype=dtype, device=device)
        assert_close(emitted(v, 2.2), want)


class TestLineCodeAtoms(OpTester):
    """Atoms take their device from the frame ids and their dtype from the argument."""

    batch_dims = (0, None)

    def op(self, t, dtype):
        return CODE.atoms(t, dtype), CODE.values(t, dtype)

    def inputs(self, batch, device, dtype):
        return OMEGA[:batch].to(device), dtype

    def expected_shapes(self, batch):
        return [(batch, CODE.n), (batch, CODE.n)]

    def test_known_values(self, device, dtype):
        code = LineCode(4, regions=2, period=5)  # f = 1, 2, 1, 2; phase 0, 0, pi, pi
        a = code.atoms(torch.tensor([0, 1], device=device), dtype)
        import math

        c1, c2 = math.cos(2 * math.pi / 5), math.cos(4 * math.pi / 5)
        want = torch.tensor(
            [[1.0, 1.0, -1.0, -1.0], [c1, c2, -c1, -c2]], dtype=dtype, device=device
        )
        assert_close(a, want, rtol=0.0, atol=1e-6)
        assert_close(code.values(torch.tensor([0, 1], device=device), dtype), 0.5 * (want + 1))


@pytest.mark.parametrize(
    "pattern",
    [{"kind": "black"}, {"kind": "white"}, {"kind": "row", "t": 3}, {"kind": "col", "t": 7}],
    ids=["black", "white", "row", "col"],
)
def test_plan_images_follow_device_and_dtype(pattern, device, dtype):
    lin = PLAN.linear_image(pattern, dtype=dtype, device=device)
    disp = PLAN.display_image(pattern, 2.2, bits=None, dtype=dtype, device=device)
    assert_follows((lin, disp), device, dtype)
    assert lin.shape == disp.shape == (PLAN.n_rows, PLAN.n_cols, 3)
    ref = PLAN.linear_image(pattern, dtype=torch.float64)
    assert_close(lin.cpu().double(), ref, rtol=0.0, atol=1e-6)
    assert_close(emitted(disp, 2.2).cpu().double(), ref, rtol=0.0, atol=1e-5)


def test_gray_display_image_follows_device_and_dtype(device, dtype):
    img = PLAN.display_image({"kind": "gray", "level": 0.25}, 2.2, dtype=dtype, device=device)
    assert_follows(img, device, dtype)
    assert bool((img == 0.25).all())


# ---------------------------------------------------------------------------- the matte
N_ROWS, N_COLS, K = 10, 8, 3


class TestMatteComposite(OpTester):
    """``Matte.composite_linear`` and ``screen_points``: per pixel, so image rows batch; linear
    (differentiable) in the light, the ambient, rho and the weights."""

    batch_dims = (0, 0, 0, 0, 0, 0, None)
    batch_size = 3
    differentiable = True
    grad_inputs = (0, 1, 3, 5, 6)

    def op(self, F, rho, row_idx, row_w, col_idx, col_w, light):
        flags = torch.zeros(F.shape, dtype=torch.uint8, device=F.device)
        m = Matte(F, rho, row_idx, row_w, col_idx, col_w, flags == 0, flags,
                  torch.zeros_like(F), N_ROWS, N_COLS)  # fmt: skip
        return m.composite_linear(light, chunk=7), m.screen_points()

    def inputs(self, batch, device, dtype):
        g = self.generator(9)
        h, w, c = batch, 4, 3
        ri = torch.randint(0, N_ROWS, (h, w, c, K), generator=g)
        ci = torch.randint(0, N_COLS, (h, w, c, K), generator=g)
        rw = torch.rand(h, w, c, K, generator=g, dtype=torch.float64)
        cw = torch.rand(h, w, c, K, generator=g, dtype=torch.float64)
        rw, cw = rw / rw.sum(-1, keepdim=True), cw / cw.sum(-1, keepdim=True)
        F = 0.1 * torch.rand(h, w, c, generator=g, dtype=torch.float64)
        rho = 0.5 + 0.4 * torch.rand(h, w, c, generator=g, dtype=torch.float64)
        light = torch.rand(N_ROWS, N_COLS, c, generator=g, dtype=torch.float64)
        f = [x.to(device, dtype) for x in (F, rho, rw, cw, light)]
        return f[0], f[1], ri.to(device), f[2], ci.to(device), f[3], f[4]

    def expected_shapes(self, batch):
        return [(batch, 4, 3), (batch, 4, 3, 2)]

    def test_single_line_pixels_see_their_monitor_pixel(self, device, dtype):
        F, rho, ri, rw, ci, cw, light = self.inputs(2, device, dtype)
        one = torch.zeros_like(rw)
        one[..., 0] = 1.0  # all the weight on the first line of each axis
        out, sp = self.op(F, rho, ri, one, ci, one, light)
        r, c = ri[..., 0], ci[..., 0]
        chan = torch.arange(3, device=device).expand_as(r)
        assert_close(out, F + rho * light[r, c, chan])
        assert_close(sp, torch.stack([r, c], -1).to(dtype))

    def test_composite_clips_and_applies_the_gamma(self, device, dtype):
        F, rho, ri, rw, ci, cw, _ = self.inputs(2, device, dtype)
        flags = torch.zeros(F.shape, dtype=torch.uint8, device=device)
        m = Matte(
            F,
            rho,
            ri,
            rw,
            ci,
            cw,
            flags == 0,
            flags,
            torch.zeros_like(F),
            N_ROWS,
            N_COLS,
            gamma=2.2,
        )
        bg = torch.full((N_ROWS, N_COLS, 3), 0.5, dtype=dtype, device=device)
        out = m.composite(bg)
        assert_follows(out, device, dtype)
        # the weights sum to 1 per axis: a uniform background gives F + rho * 0.5 ** 2.2
        assert_close(out, (F + rho * 0.5**2.2).clamp(0, 1), rtol=0.0, atol=1e-6)
