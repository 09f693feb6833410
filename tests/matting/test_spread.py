"""Spread light: the all-lines simplex fit of the high-residual pixels (``spread``), its
simplex projection, the boxes that summarise it in the matte, and the channel sharing."""

from __future__ import annotations

import torch

from tests.matting.test_wide import bump_signals
from tests.op_testing import OpTester
from torchrecon.matting.plan import make_plan
from torchrecon.matting.solvers import (
    _boxes_from_dense,
    _dense_from_boxes,
    _Dictionary,
    _trapezoid_dense,
    _trapezoid_shapes,
    best_box,
    best_trapezoid,
    project_simplex,
    solve_greedy,
    solve_spread,
)


def sorted_projection(v: torch.Tensor) -> torch.Tensor:
    """The textbook sort-based projection onto the unit simplex (the reference)."""
    u = v.sort(-1, descending=True).values
    css = u.cumsum(-1) - 1
    k = torch.arange(1, v.shape[-1] + 1, dtype=v.dtype)
    r = ((u - css / k) > 0).long().cumsum(-1).argmax(-1, keepdim=True)
    return (v - css.gather(-1, r) / (r + 1).to(v.dtype)).clamp_min(0)


def _noisy_bumps(n: int, n_images: int, centres, widths):
    """The float64 row dictionary of a seeded ``n x n`` plan of ``n_images`` photographs and
    the signals of bumps at ``centres`` with ``widths`` (lines), plus seeded noise of std 0.05:
    ``(dic, z (len(centres), M))``."""
    plan = make_plan(n, n, n_images, regions=4, seed=3)
    dic = _Dictionary(plan.row, plan.omega_row, torch.float64)
    z, _ = bump_signals(plan.row, plan.omega_row, centres, widths)
    g = torch.Generator().manual_seed(0)
    return dic, z + 0.05 * torch.randn(z.shape, generator=g, dtype=z.dtype)


def emd(x: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Earth mover's distance in lines between two line-weight rows ``(P, n)``."""
    x = x / x.sum(-1, keepdim=True).clamp_min(1e-30)
    return (x.cumsum(-1) - w.cumsum(-1)).abs().sum(-1)


def dense(sol, n: int) -> torch.Tensor:
    return _dense_from_boxes(sol.index, sol.length, sol.weight.double(), n)


class TestProjectSimplex(OpTester):
    batch_dims = (0,)

    def op(self, v):
        return project_simplex(v)

    def inputs(self, batch, device, dtype):
        return (torch.randn(batch, 40, generator=self.generator(), dtype=dtype).to(device),)

    def test_matches_the_sorted_projection(self):
        v = 3 * torch.randn(200, 64, generator=self.generator(1), dtype=torch.float64)
        x = project_simplex(v)
        torch.testing.assert_close(x, sorted_projection(v), atol=1e-12, rtol=0)
        assert bool((x >= 0).all())
        torch.testing.assert_close(x.sum(-1), torch.ones(200, dtype=torch.float64))

    def test_a_point_of_the_simplex_stays(self):
        x = torch.rand(10, 30, generator=self.generator(2), dtype=torch.float64)
        x = x / x.sum(-1, keepdim=True)
        torch.testing.assert_close(project_simplex(x), x, atol=1e-12, rtol=0)


class TestSolveSpread(OpTester):
    batch_dims = (0, 0)
    batch_atol = 1e-5

    def setup_method(self):
        plan = make_plan(64, 64, 60, regions=4, seed=3)
        self.code, self.om = plan.row, plan.omega_row

    def op(self, z, x0):
        dic = _Dictionary(self.code, self.om.to(z.device), z.dtype)
        return solve_spread(z, dic, x0, iters=30, simplex=True)

    def inputs(self, batch, device, dtype):
        z, _ = bump_signals(self.code, self.om, [5, 20, 40][:batch] * 2, [6, 10, 3][:batch] * 2)
        x0 = torch.full((z.shape[0], self.code.n), 1.0 / self.code.n, dtype=torch.float64)
        return z[:batch].to(device, dtype), x0[:batch].to(device, dtype)

    def test_noiseless_bump_is_recovered(self):
        """A 12- and an 8-line bump, 49 frames of a 128-line axis, no noise: the simplex fit over all
        lines puts the light where it is (reached: EMD 0.06 lines, the 5-line window's 1.4)."""
        plan = make_plan(128, 128, 100, regions=2, seed=5)
        code, om = plan.row, plan.omega_row
        z, w = bump_signals(code, om, [50, 90], [12, 8])
        dic = _Dictionary(code, om, torch.float64)
        x0 = torch.full_like(w, 1.0 / code.n)
        x = solve_spread(z, dic, x0, iters=400, simplex=True)
        assert float(emd(x, w).max()) < 1e-3
        torch.testing.assert_close(x.sum(-1), torch.ones(2, dtype=torch.float64))


class TestBestBox:
    def test_noiseless_boxes_are_found(self):
        """z of a uniform box of adjacent lines (lengths of the searched set, anywhere on the
        256 lines, across phase regions): the search returns that box exactly."""
        plan = make_plan(256, 256, 120, regions=4, seed=3)
        dic = _Dictionary(plan.row, plan.omega_row, torch.float64)
        boxes = [(0, 1), (17, 3), (60, 8), (100, 16), (130, 45), (200, 23), (255, 1), (64, 128)]
        w = torch.zeros(len(boxes), 256, dtype=torch.float64)
        for i, (a, n) in enumerate(boxes):
            w[i, a : a + n] = 1.0 / n
        x = best_box(w @ dic.atoms_t, dic)
        torch.testing.assert_close(x, w, atol=1e-12, rtol=0)

    def test_is_the_least_squares_box(self):
        """On noisy bumps the box returned has the lowest residual of every box of its length
        and of a few others (brute force), and lies on the simplex."""
        dic, z = _noisy_bumps(256, 120, [30, 150], [20, 40])
        x = best_box(z, dic)
        torch.testing.assert_close(x.sum(-1), torch.ones(2, dtype=torch.float64))
        e_best = ((z - x @ dic.atoms_t) ** 2).sum(-1)
        for n in (11, 16, 23, 32, 45):
            for a in range(0, 256 - n + 1):
                b = torch.zeros(256, dtype=torch.float64)
                b[a : a + n] = 1.0 / n
                e = ((z - b @ dic.atoms_t) ** 2).sum(-1)
                assert bool((e_best <= e + 1e-9).all())


class TestBoxesFromDense:
    def test_mass_and_layout(self):
        g = torch.Generator().manual_seed(4)
        x = torch.rand(50, 90, generator=g, dtype=torch.float64)
        x = torch.where(torch.rand(50, 90, generator=g) < 0.6, torch.zeros_like(x), x)
        st, ln, ok = _boxes_from_dense(x, 10)
        line = torch.arange(90)
        inside = (line >= st[..., None]) & (line < (st + ln)[..., None]) & ok[..., None]
        # boxes never overlap, stay on the axis, and each starts and ends on a lit line
        assert bool((inside.sum(1) <= 1).all())
        assert bool(((st + ln) <= 90).all())
        lit = x > 0
        assert bool(lit.gather(1, st)[ok].all()) and bool(lit.gather(1, st + ln - 1)[ok].all())

    def test_one_run_is_tiled_whole(self):
        """A single run of lines is cut at equal-mass quantiles only: at most k boxes that tile
        it exactly, so every line's weight is kept."""
        g = torch.Generator().manual_seed(5)
        x = torch.zeros(20, 90, dtype=torch.float64)
        for i in range(20):
            a, b = sorted(torch.randint(0, 90, (2,), generator=g).tolist())
            x[i, a : b + 1] = torch.rand(b + 1 - a, generator=g, dtype=torch.float64) + 0.01
        st, ln, ok = _boxes_from_dense(x, 10)
        line = torch.arange(90)
        inside = (line >= st[..., None]) & (line < (st + ln)[..., None]) & ok[..., None]
        assert torch.equal(inside.any(1), x > 0)
        mass = (inside.double() * x[:, None]).sum(-1)
        torch.testing.assert_close(mass.sum(-1), x.sum(-1))

    def test_a_short_run_is_kept_line_by_line(self):
        x = torch.zeros(1, 30, dtype=torch.float64)
        x[0, 7:12] = torch.tensor([0.1, 0.3, 0.2, 0.3, 0.1], dtype=torch.float64)
        st, ln, ok = _boxes_from_dense(x, 10)
        assert int(ok.sum()) == 5 and bool((ln[ok] == 1).all())
        assert sorted(st[ok].tolist()) == [7, 8, 9, 10, 11]


class TestSpreadInTheSolver:
    def setup_method(self):
        plan = make_plan(256, 256, 160, regions=4, seed=1)
        self.code, self.om = plan.row, plan.omega_row

    def signals(self, channels: int = 1, seed: int = 0):
        """40 single-line pixels and 8 pixels lit by 10- to 24-line bumps, ``channels`` copies
        of each with independent noise (sigma 0.02 in z), channels consecutive."""
        g = torch.Generator().manual_seed(seed)
        wide = [(30, 12), (100, 16), (170, 20), (60, 24), (200, 16), (10, 14), (140, 18), (220, 10)]
        z_w, w_w = bump_signals(self.code, self.om, [s for s, _ in wide], [L for _, L in wide])
        starts = [int(s) for s in torch.randint(0, 256, (40,), generator=g)]
        z_n, w_n = bump_signals(self.code, self.om, starts, [1] * 40)
        z, w = torch.cat([z_n, z_w]), torch.cat([w_n, w_w])
        z, w = z.repeat_interleave(channels, 0), w.repeat_interleave(channels, 0)
        z = z + 0.02 * torch.randn(z.shape, generator=g, dtype=z.dtype)
        return z.float(), w, 40 * channels

    def test_wide_pixels_placed_better_narrow_ones_untouched(self):
        """The spread fit places the light of the wide pixels where it is, far better than the
        5-line windows, and leaves the narrow pixels (residual at the noise) alone."""
        z, w, nn = self.signals()
        fixed = solve_greedy(z, self.code, self.om)
        spread = solve_greedy(z, self.code, self.om, spread=2.5)
        e_fixed, e_spread = emd(dense(fixed, 256), w), emd(dense(spread, 256), w)
        # reached: mean EMD of the wide pixels 0.66 lines (the windows' 2.2)
        assert float(e_spread[nn:].mean()) < 0.4 * float(e_fixed[nn:].mean())
        assert bool((spread.length[nn:] > 1).any())
        torch.testing.assert_close(spread.weight[:nn], fixed.weight[:nn])
        assert torch.equal(spread.index[:nn], fixed.index[:nn])
        torch.testing.assert_close(spread.weight.sum(-1), torch.ones(z.shape[0]))

    def test_the_windowed_residual_is_kept(self):
        """With the spread pass the solution keeps the windowed fit's residual (what the flags
        judge): the residual without the pass, never below the final one; None without it."""
        z, _, nn = self.signals()
        fixed = solve_greedy(z, self.code, self.om)
        spread = solve_greedy(z, self.code, self.om, spread=2.5)
        assert fixed.window_residual is None
        torch.testing.assert_close(spread.window_residual, fixed.residual)
        assert bool((spread.residual <= spread.window_residual).all())
        assert bool((spread.residual[nn:] < spread.window_residual[nn:]).any())

    def test_joint_channels_share_one_footprint(self):
        """Three channels of one footprint with independent noise: the joint fit (weighted by
        rho^2) is closer to the truth than each channel on its own."""
        z, w, nn = self.signals(channels=3, seed=1)
        kw = dict(spread=2.5, scale=torch.ones(z.shape[0]), channels=3)
        own = solve_greedy(z, self.code, self.om, spread_share="none", **kw)
        joint = solve_greedy(z, self.code, self.om, spread_share="joint", **kw)
        e_own, e_joint = emd(dense(own, 256), w)[nn:], emd(dense(joint, 256), w)[nn:]
        # reached: mean EMD 0.42 lines per channel on its own, 0.11 joint
        assert float(e_joint.mean()) < 0.6 * float(e_own.mean())
        jw = dense(joint, 256)[nn:].reshape(-1, 3, 256)
        torch.testing.assert_close(jw[:, 0], jw[:, 1])
        torch.testing.assert_close(jw[:, 0], jw[:, 2])

    def test_channels_that_see_different_lines_keep_their_windows(self):
        """A dispersive pixel whose three channels see bumps 70 lines apart: no one footprint
        fits them, so the pixel keeps its per-channel windowed fit."""
        z, w = bump_signals(self.code, self.om, [30, 100, 170] * 2, [16, 16, 16, 1, 1, 1])
        g = torch.Generator().manual_seed(3)
        z = (z + 0.02 * torch.randn(z.shape, generator=g, dtype=z.dtype)).float()
        kw = dict(scale=torch.ones(6), channels=3)
        fixed = solve_greedy(z, self.code, self.om, **kw)
        joint = solve_greedy(z, self.code, self.om, spread=1.0, spread_share="joint", **kw)
        own = solve_greedy(z, self.code, self.om, spread=1.0, spread_share="none", **kw)
        assert bool((own.length[:3] > 1).any())  # the wide channels are sent to the spread fit
        assert torch.equal(joint.index, fixed.index)
        torch.testing.assert_close(joint.weight, fixed.weight)


class TestSpreadFlags:
    """The spread-light pass is on by default: it changes what a wide pixel composites from,
    not which pixels are valid (the screen point of a footprint spread over tens of lines is
    its centroid, not where one ray meets the monitor, so the surface stage must not take it)."""

    def capture(self, seed: int = 0):
        """One camera row of 48 pixels, 3 equal channels: the row axis of 8 pixels lit by 10- to
        24-line bumps, the others and the column axis single lines; frames of the plan with
        camera noise sigma 0.002."""
        plan = make_plan(256, 256, 160, regions=4, seed=1)
        g = torch.Generator().manual_seed(seed)
        wide = [(30, 12), (100, 16), (170, 20), (60, 24), (200, 16), (10, 14), (140, 18), (220, 10)]
        starts = [int(s) for s in torch.randint(0, 256, (40,), generator=g)]
        zr, _ = bump_signals(
            plan.row, plan.omega_row, starts + [s for s, _ in wide], [1] * 40 + [L for _, L in wide]
        )
        cols = [int(s) for s in torch.randint(0, 256, (48,), generator=g)]
        zc, _ = bump_signals(plan.col, plan.omega_col, cols, [1] * 48)
        black = torch.full((1, 48, 3), 0.02, dtype=torch.float64)
        rho = torch.full((1, 48, 3), 0.8, dtype=torch.float64)
        xi = float(plan.xi)

        def frames(z):  # (P, M) -> (M, 1, 48, 3)
            f = black[None] + rho[None] * xi * (1 + z.T[:, None, :, None])
            return (f + 0.002 * torch.randn(f.shape, generator=g, dtype=f.dtype)).float()

        return plan, black.float(), (black + rho).float(), frames(zr), frames(zc)

    def test_wide_pixels_refitted_but_flagged_as_without_it(self):
        from torchrecon.matting.config import MattingConfig
        from torchrecon.matting.matte import FLAG_RESIDUAL, extract_matte_from_frames

        plan, black, white, rf, cf = self.capture()
        on = extract_matte_from_frames(black, white, rf, cf, plan)  # the default: spread on
        off = extract_matte_from_frames(black, white, rf, cf, plan, MattingConfig(spread=0))
        assert MattingConfig().spread > 0
        # the wide pixels got the spread fit (boxes) and a lower residual ...
        assert on.meta["spread_refit"] > 0 and off.meta["spread_refit"] == 0
        assert bool((on.lengths("row")[0, 40:] > 1).any())
        assert float(on.residual[0, 40:].mean()) < 0.7 * float(off.residual[0, 40:].mean())
        # ... and keep the flags of the windowed fit: residual-flagged, so not valid
        assert bool(((off.flags[0, 40:] & FLAG_RESIDUAL) > 0).any())
        assert torch.equal(on.flags, off.flags) and torch.equal(on.valid, off.valid)
        assert on.meta["residual_limit"] == off.meta["residual_limit"]
        # the narrow pixels' answer is the same
        assert torch.equal(on.row_idx[0, :40], off.row_idx[0, :40])


class TestBestTrapezoid:
    def test_noiseless_trapezoids_are_found(self):
        """z of a trapezoid (two boxes convolved; shapes of the searched set, anywhere on the
        256 lines, boxes and triangles included): the search returns it exactly."""
        plan = make_plan(256, 256, 120, regions=4, seed=3)
        dic = _Dictionary(plan.row, plan.omega_row, torch.float64)
        shapes = [(0, 1, 1), (17, 3, 1), (60, 8, 4), (100, 16, 12), (130, 45, 22), (200, 23, 23)]
        s, l1, l2 = (torch.tensor(v) for v in zip(*shapes, strict=True))
        w = _trapezoid_dense(s, l1, l2, 256, torch.float64)
        for i, (a, b1, b2) in enumerate(shapes):  # the mean of b2 boxes of b1 lines
            ref = torch.zeros(256, dtype=torch.float64)
            for j in range(b2):
                ref[a + j : a + j + b1] += 1.0 / (b1 * b2)
            torch.testing.assert_close(w[i], ref, atol=1e-12, rtol=0)
        x = best_trapezoid(w @ dic.atoms_t, dic)
        torch.testing.assert_close(x, w, atol=1e-12, rtol=0)

    def test_is_the_least_squares_trapezoid(self):
        """On noisy bumps the trapezoid returned has the lowest residual of every trapezoid of
        the searched shapes at every first line (brute force), no more than the best box's, and
        lies on the simplex."""
        dic, z = _noisy_bumps(128, 80, [30, 80], [20, 30])
        x = best_trapezoid(z, dic)
        torch.testing.assert_close(x.sum(-1), torch.ones(2, dtype=torch.float64))
        e_best = ((z - x @ dic.atoms_t) ** 2).sum(-1)
        e_box = ((z - best_box(z, dic) @ dic.atoms_t) ** 2).sum(-1)
        assert bool((e_best <= e_box + 1e-9).all())
        for l1, l2 in _trapezoid_shapes(128):
            k = 128 - l1 - l2 + 2
            s = torch.arange(k)
            cand = _trapezoid_dense(s, torch.full_like(s, l1), torch.full_like(s, l2), 128, z.dtype)
            e = ((z[:, None, :] - (cand @ dic.atoms_t)[None]) ** 2).sum(-1)  # (2, k)
            assert bool((e_best[:, None] <= e + 1e-9).all())

    def test_noiseless_sloped_trapezoids_are_found(self):
        """z of tilted trapezoids ``t_l (1 + beta (l - centre))``: ``slope=True`` returns them
        exactly; without the tilt the best trapezoid misses them."""
        plan = make_plan(256, 256, 120, regions=4, seed=3)
        dic = _Dictionary(plan.row, plan.omega_row, torch.float64)
        s, l1, l2 = (
            torch.tensor([60, 100, 130, 5]),
            torch.tensor([8, 16, 45, 1]),
            torch.tensor([4, 12, 22, 1]),
        )
        t = _trapezoid_dense(s, l1, l2, 256, torch.float64)
        centre = s.double() + (l1 + l2 - 2).double() / 2
        beta = torch.tensor([0.1, -0.05, 0.02, 0.0], dtype=torch.float64)
        w = t * (1 + beta[:, None] * (torch.arange(256.0)[None] - centre[:, None]))
        torch.testing.assert_close(w.sum(-1), torch.ones(4, dtype=torch.float64))
        x = best_trapezoid(w @ dic.atoms_t, dic, slope=True)
        torch.testing.assert_close(x, w, atol=1e-12, rtol=0)
        x0 = best_trapezoid(w @ dic.atoms_t, dic)
        assert float((x0 - w).abs().amax(-1)[:3].min()) > 1e-3


class TestSlopedStart:
    def test_tilted_streaks_are_placed_better_than_from_a_box(self):
        """Rim-like footprints (tilted trapezoids of 12-78 lines, light thinning along the
        streak) among narrow pixels, few frames (49 of a 256-line axis), noise 0.01: the
        spread fit started from the best tilted trapezoid (the default) places their light
        better than from the best box (mean earth mover's distance)."""
        plan = make_plan(256, 256, 100, regions=4, seed=2)
        code, om = plan.row, plan.omega_row
        g = torch.Generator().manual_seed(5)
        k = 24
        l1 = torch.randint(12, 40, (k,), generator=g)
        l2 = (l1.double() * torch.rand(k, generator=g, dtype=torch.float64)).long().clamp_min(1)
        s = (torch.rand(k, generator=g, dtype=torch.float64) * (256 - l1 - l2).double()).long()
        half = (l1 + l2 - 2).double() / 2
        beta = (2 * torch.rand(k, generator=g, dtype=torch.float64) - 1) * 0.8 / half
        t = _trapezoid_dense(s, l1, l2, 256, torch.float64)
        line = torch.arange(256, dtype=torch.float64)
        w_w = t * (1 + beta[:, None] * (line[None] - (s.double() + half)[:, None]))
        starts = [int(v) for v in torch.randint(0, 256, (40,), generator=g)]
        z_n, w_n = bump_signals(code, om, starts, [1] * 40)
        a = code.atoms(om, torch.float64).T
        z, w = torch.cat([z_n, w_w @ a]), torch.cat([w_n, w_w])
        z = (z + 0.01 * torch.randn(z.shape, generator=g, dtype=z.dtype)).float()
        box = solve_greedy(z, code, om, spread=2.5, spread_init="box")
        sloped = solve_greedy(z, code, om, spread=2.5)
        e_box, e_sl = emd(dense(box, 256), w)[40:], emd(dense(sloped, 256), w)[40:]
        # reached: mean EMD of the streaks 1.69 lines from the tilted trapezoid, 4.15 from the box
        assert float(e_sl.mean()) < 0.6 * float(e_box.mean())


class TestBestTrapezoidOp(OpTester):
    """Device, dtype and batch behaviour of the tilted-trapezoid search."""

    batch_dims = (0,)

    def setup_method(self):
        plan = make_plan(64, 64, 60, regions=4, seed=3)
        self.code, self.om = plan.row, plan.omega_row

    def op(self, z):
        dic = _Dictionary(self.code, self.om.to(z.device), z.dtype)
        return best_trapezoid(z, dic, slope=True)

    def inputs(self, batch, device, dtype):
        z, _ = bump_signals(self.code, self.om, [5, 20, 40] * 2, [6, 10, 3] * 2)
        return (z[:batch].to(device, dtype),)
