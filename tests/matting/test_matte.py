"""Matte: composite / screen points known answers, save/load, extraction on the virtual lab,
bad input (dark and saturated pixels flagged, never NaN; missing/extra frames named)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from torchrecon.errors import FormatError, ShapeError
from torchrecon.eval.image import natural_background, psnr
from torchrecon.matting.config import MattingConfig
from torchrecon.matting.matte import (
    FLAG_DARK,
    FLAG_SATURATED,
    Matte,
    extract_matte_from_frames,
    refit_reference,
    sort_capture_frames,
)
from torchrecon.matting.plan import make_plan, render_plan_frames
from torchrecon.matting.solvers import LineSolution


def random_matte(h=3, w=4, c=3, k=4, n_rows=16, n_cols=12, seed=0, dtype=torch.float32):
    g = torch.Generator().manual_seed(seed)
    ri = torch.randint(0, n_rows, (h, w, c, k), generator=g)
    ci = torch.randint(0, n_cols, (h, w, c, k), generator=g)
    rw = torch.rand(h, w, c, k, generator=g, dtype=dtype)
    cw = torch.rand(h, w, c, k, generator=g, dtype=dtype)
    rw, cw = rw / rw.sum(-1, keepdim=True), cw / cw.sum(-1, keepdim=True)
    flags = torch.zeros(h, w, c, dtype=torch.uint8)
    return Matte(
        F=0.1 * torch.rand(h, w, c, generator=g, dtype=dtype),
        rho=0.5 + 0.4 * torch.rand(h, w, c, generator=g, dtype=dtype),
        row_idx=ri,
        row_w=rw,
        col_idx=ci,
        col_w=cw,
        valid=flags == 0,
        flags=flags,
        residual=torch.zeros(h, w, c, dtype=dtype),
        n_rows=n_rows,
        n_cols=n_cols,
        gamma=2.2,
        meta={"solver": "test"},
    )


def render(tr, plan, sigma, seed):
    """The sorted frames of ``plan`` on the trace ``tr``, camera noise ``sigma`` seeded ``seed``."""
    return render_plan_frames(tr, plan, sigma, torch.Generator().manual_seed(seed))


class TestRenderPlanFrames:
    def test_equals_the_render_of_the_plan_images(self, tiny_trace):
        """The line fast path gives the photographs of the plan's own display images (those
        ``extract_matte`` sorts into black, white, rows, cols), noise drawn from the generator."""
        plan = make_plan(64, 64, 30, regions=2, seed=4, n_gray=2)
        black, white, rows, cols = render_plan_frames(tiny_trace, plan)
        gamma = tiny_trace.monitor.gamma
        shown = [f for f in plan.canonical_frames() if f["kind"] != "gray"]
        full = tiny_trace.render(torch.stack([plan.display_image(f, gamma, 8) for f in shown]))
        assert rows.shape[0] == plan.omega_row.numel() and cols.shape[0] == plan.omega_col.numel()
        got = torch.cat([black[None], white[None], rows, cols])
        torch.testing.assert_close(got, full, atol=1e-6, rtol=0)
        noisy = render_plan_frames(tiny_trace, plan, 0.01, torch.Generator().manual_seed(5))
        again = render_plan_frames(tiny_trace, plan, 0.01, torch.Generator().manual_seed(5))
        assert all(torch.equal(a, b) for a, b in zip(noisy, again, strict=True))
        d = noisy[1] - white  # unclipped where white stays inside (0, 1)
        inside = (white > 0.05) & (white < 0.95)
        assert 0.008 < float(d[inside].std()) < 0.012


class TestComposite:
    def test_equals_dense_separable_transport(self, dtype):
        m = random_matte(dtype=dtype)
        light = torch.rand(16, 12, 3, dtype=dtype, generator=torch.Generator().manual_seed(1))
        got = m.composite_linear(light, chunk=5)
        h, w, c, k = m.row_idx.shape
        ref = torch.empty(h, w, c, dtype=dtype)
        for y in range(h):
            for x in range(w):
                for ch in range(c):
                    wr = torch.zeros(16, dtype=dtype).index_add_(
                        0, m.row_idx[y, x, ch], m.row_w[y, x, ch]
                    )
                    wc = torch.zeros(12, dtype=dtype).index_add_(
                        0, m.col_idx[y, x, ch], m.col_w[y, x, ch]
                    )
                    val = wr @ light[:, :, ch] @ wc
                    ref[y, x, ch] = m.F[y, x, ch] + m.rho[y, x, ch] * val
        tol = 1e-6 if dtype == torch.float32 else 1e-12
        assert torch.allclose(got, ref, atol=tol)

    def test_display_values_are_linearised(self):
        m = random_matte()
        bg = torch.full((16, 12, 3), 0.5)
        out = m.composite(bg)
        assert torch.allclose(out, (m.F + m.rho * 0.5**2.2).clamp(0, 1), atol=1e-6)

    def test_wrong_background_size(self):
        m = random_matte()
        with pytest.raises(ShapeError, match="background"):
            m.composite(torch.zeros(12, 16, 3))


class TestScreenPoints:
    def test_weighted_centroid(self):
        m = random_matte()
        sp = m.screen_points()
        assert sp.shape == (3, 4, 3, 2)
        exp_r = (m.row_w * m.row_idx.float()).sum(-1)
        assert torch.allclose(sp[..., 0], exp_r)
        one = random_matte(k=1)
        assert torch.allclose(one.screen_points()[..., 1], one.col_idx[..., 0].float())


class TestRowsAndCat:
    def _fields(self, m):
        names = ("F", "rho", "row_idx", "row_w", "col_idx", "col_w", "valid", "flags", "residual")
        return [getattr(m, n) for n in names]

    def test_cat_of_the_row_bands_is_the_matte(self):
        m = random_matte(h=7)
        back = Matte.cat([m.rows(0, 3), m.rows(3, 4), m.rows(4, 7)])
        assert all(torch.equal(a, b) for a, b in zip(self._fields(back), self._fields(m)))
        assert back.row_len is None and back.col_len is None and back.shape == m.shape
        assert (back.n_rows, back.n_cols, back.gamma) == (m.n_rows, m.n_cols, m.gamma)

    def test_cat_keeps_the_slot_lengths(self):
        """A band with box slots next to one without: its lengths are kept, the other's are 1,
        and the composite is that of the whole matte."""
        m = random_matte(h=6)
        g = torch.Generator().manual_seed(3)
        rl = torch.randint(1, 4, m.row_idx.shape, generator=g)
        m = dataclasses.replace(m, row_len=rl, row_idx=m.row_idx.clamp_max(m.n_rows - 4))
        m = dataclasses.replace(
            m, row_len=torch.where(torch.arange(6)[:, None, None, None] < 2, 1, m.row_len)
        )
        top = dataclasses.replace(m.rows(0, 2), row_len=None)  # no box slots there
        back = Matte.cat([top, m.rows(2, 6)])
        assert torch.equal(back.row_len, m.row_len) and back.col_len is None
        bg = torch.rand(m.n_rows, m.n_cols, 3, generator=g)
        assert torch.equal(back.composite(bg), m.composite(bg))

    def test_cat_refuses_other_monitors(self):
        a = random_matte()
        b = random_matte(n_rows=20)
        with pytest.raises(ShapeError, match="part 1"):
            Matte.cat([a, b])
        with pytest.raises(ShapeError, match="at least one"):
            Matte.cat([])


class TestSaveLoad:
    def test_round_trip(self, tmp_path):
        m = random_matte()
        path = m.save(tmp_path / "m")
        assert path.suffix == ".npz"
        back = Matte.load(path)
        for name in ("F", "rho", "row_idx", "row_w", "col_idx", "col_w", "flags", "residual"):
            assert torch.equal(getattr(back, name), getattr(m, name)), name
        assert back.meta == m.meta and back.n_rows == 16 and back.gamma == 2.2

    def test_bad_files(self, tmp_path):
        with pytest.raises(FormatError, match="expected a file"):
            Matte.load(tmp_path / "none.npz")
        m = random_matte()
        path = m.save(tmp_path / "m.npz")
        data = dict(np.load(path))
        import json

        header = json.loads(bytes(data["header"]).decode())
        header["version"] = 99
        data["header"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
        np.savez(tmp_path / "v99.npz", **data)
        with pytest.raises(FormatError, match="expected matte version 1 or 2, found 99"):
            Matte.load(tmp_path / "v99.npz")
        data.pop("row_w")
        np.savez(tmp_path / "short.npz", **data)
        with pytest.raises(FormatError, match="version|missing arrays"):
            Matte.load(tmp_path / "short.npz")


class TestExtract:
    def test_composite_matches_the_virtual_lab(self, tiny_trace):
        tr = tiny_trace
        plan = make_plan(64, 64, 40, regions=4, seed=0)
        m = extract_matte_from_frames(*render(tr, plan, 0.005, 0), plan, gamma=2.2)
        bg = natural_background(64, 64, seed=3)
        comp = m.composite(bg)
        ref = tr.render(bg)
        obj = tr.object_mask > 0
        # reached: 39.4 dB in the object, 43.5 dB overall (noise 0.005, 8-bit monitor images)
        assert psnr(comp, ref, obj) > 37.0
        assert psnr(comp, ref) > 41.0
        ok = (tr.rho() > 0.05) & m.valid
        err = (m.screen_points() - tr.screen_points()).norm(dim=-1)[ok]
        # the nearest-pixel discretisation alone gives ~0.19 px median
        assert float(err.median()) < 0.3
        assert bool(torch.isfinite(m.row_w).all() and torch.isfinite(m.residual).all())

    def test_dft_baseline_on_full_capture(self, tiny_trace):
        tr = tiny_trace
        plan = make_plan(64, 64, full=True, regions=4)
        m = extract_matte_from_frames(
            *render(tr, plan, 0.005, 1), plan, MattingConfig(solver="dft"), gamma=2.2
        )
        bg = natural_background(64, 64, seed=4)
        # reached: 41.4 dB in the object
        assert psnr(m.composite(bg), tr.render(bg), tr.object_mask > 0) > 39.0

    def test_dft_needs_a_full_plan(self, tiny_trace):
        plan = make_plan(64, 64, 40)
        with pytest.raises(FormatError, match="every frame of the row period"):
            extract_matte_from_frames(
                *render(tiny_trace, plan, 0.0, 0), plan, MattingConfig(solver="dft")
            )

    def test_dark_and_saturated_pixels_are_flagged_never_nan(self):
        plan = make_plan(32, 32, 24, regions=2, seed=1)
        h, w, c = 4, 5, 3
        g = torch.Generator().manual_seed(0)
        line = torch.randint(0, 32, (h, w, c), generator=g)
        vals = plan.row.values(plan.omega_row)  # (M, 32)
        rows = 0.8 * vals[:, line]
        cols = 0.8 * plan.col.values(plan.omega_col)[:, line]
        black = torch.zeros(h, w, c)
        white = torch.full((h, w, c), 0.8)
        white[0, 0] = black[0, 0] = 0.0  # sees no monitor: dark
        rows[:, 0, 0] = 0.0
        cols[:, 0, 0] = 0.0
        white[1, 1] = 1.0  # clipped
        rows[:, 1, 1] = (rows[:, 1, 1] * 1.5).clamp(max=1.0)
        m = extract_matte_from_frames(black, white, rows, cols, plan)
        assert bool((m.flags[0, 0] & FLAG_DARK).all()) and not bool(m.valid[0, 0].any())
        assert bool((m.flags[1, 1] & FLAG_SATURATED).all())
        s = m.summary()
        assert s["dark"] == 1 and s["saturated"] == 1 and s["invalid"] == 2
        for t in (m.row_w, m.col_w, m.residual, m.F, m.rho):
            assert bool(torch.isfinite(t).all())
        assert float(m.row_w[0, 0].abs().sum()) == 0.0
        # the clean pixels are exact
        ok = m.valid.all(-1)
        assert torch.equal(m.row_idx[..., 0][ok], line[ok])

    def test_wrong_frame_counts_and_sizes(self):
        plan = make_plan(32, 32, 24)
        f = torch.zeros(4, 5, 3)
        rows = torch.zeros(plan.omega_row.numel(), 4, 5, 3)
        cols = torch.zeros(plan.omega_col.numel(), 4, 5, 3)
        with pytest.raises(ShapeError, match="expected 11 frames"):
            extract_matte_from_frames(f, f, rows[:-1], cols, plan)
        with pytest.raises(ShapeError, match="row_frames"):
            extract_matte_from_frames(f, f, rows[:, :3], cols, plan)
        with pytest.raises(FormatError, match="field 'solver': expected one of"):
            extract_matte_from_frames(f, f, rows, cols, plan, MattingConfig(solver="omp"))


class TestRefitReference:
    @staticmethod
    def model_frames(plan, F, rho, line_r, line_c, sigma, seed):
        """Photographs of pixels that each see one monitor row and one column exactly."""
        g = torch.Generator().manual_seed(seed)
        vr = plan.row.values(plan.omega_row, torch.float64)[:, line_r]  # (M_r, P)
        vc = plan.col.values(plan.omega_col, torch.float64)[:, line_c]
        P = F.numel()

        def noisy(x):
            return x + sigma * torch.randn(x.shape, generator=g, dtype=torch.float64)

        black = noisy(F.expand(1, P))[0]
        white = noisy((F + rho).expand(1, P))[0]
        rows, cols = noisy(F + rho * vr), noisy(F + rho * vc)
        sh = (P, 1, 1)
        return (black.reshape(sh), white.reshape(sh), rows.reshape(-1, *sh), cols.reshape(-1, *sh))

    def test_fit_beats_the_single_reference_frames(self):
        # known transport, noise 0.01: the fit over 2 + 150 frames is about 7x less noisy
        plan = make_plan(256, 256, 152, regions=2, seed=1)
        P = 4000
        g = torch.Generator().manual_seed(0)
        F = 0.05 * torch.rand(P, generator=g, dtype=torch.float64)
        rho = 0.4 + 0.5 * torch.rand(P, generator=g, dtype=torch.float64)
        lr = torch.randint(0, 256, (P,), generator=g)
        lc = torch.randint(0, 256, (P,), generator=g)
        black, white, rows, cols = self.model_frames(plan, F, rho, lr, lc, 0.01, 2)
        one = torch.ones(P, 1, dtype=torch.float64)
        zero = torch.zeros(P, dtype=torch.float64)
        sol_r = LineSolution(lr[:, None], one, lr.double(), zero)
        sol_c = LineSolution(lc[:, None], one, lc.double(), zero)
        use = torch.ones(P, 1, 1, dtype=torch.bool)
        F_fit, rho_fit = refit_reference(black, white, rows, cols, plan, sol_r, sol_c, use)
        e_f0 = float((black.flatten() - F).pow(2).mean().sqrt())
        e_r0 = float((white.flatten() - black.flatten() - rho).pow(2).mean().sqrt())
        e_f = float((F_fit.flatten() - F).pow(2).mean().sqrt())
        e_r = float((rho_fit.flatten() - rho).pow(2).mean().sqrt())
        assert e_f0 == pytest.approx(0.01, rel=0.1) and e_r0 == pytest.approx(0.0141, rel=0.1)
        # reached: F 0.0014 (0.14x), rho 0.0022 (0.16x the white-minus-black noise)
        assert e_f < 0.2 * e_f0 and e_r < 0.2 * e_r0
        # pixel-channels left out keep the reference frames
        use[:10] = False
        F2, r2 = refit_reference(black, white, rows, cols, plan, sol_r, sol_c, use)
        assert torch.equal(F2.flatten()[:10], black.flatten()[:10])
        assert torch.equal(r2.flatten()[:10], (white - black).flatten()[:10])

    def test_noiseless_model_is_recovered_exactly(self):
        plan = make_plan(32, 32, 40, regions=2, seed=3)
        F = torch.tensor([0.0, 0.02, 0.1], dtype=torch.float64)
        rho = torch.tensor([0.9, 0.5, 0.3], dtype=torch.float64)
        lr, lc = torch.tensor([0, 17, 31]), torch.tensor([5, 6, 30])
        fr = self.model_frames(plan, F, rho, lr, lc, 0.0, 0)
        one, zero = torch.ones(3, 1, dtype=torch.float64), torch.zeros(3, dtype=torch.float64)
        sol = [LineSolution(x[:, None], one, x.double(), zero) for x in (lr, lc)]
        F_fit, r_fit = refit_reference(*fr, plan, *sol, torch.ones(3, 1, 1, dtype=torch.bool))
        torch.testing.assert_close(F_fit.flatten(), F, atol=1e-12, rtol=0)
        torch.testing.assert_close(r_fit.flatten(), rho, atol=1e-12, rtol=0)

    def test_extraction_refit_improves_the_composite(self, tiny_trace):
        tr = tiny_trace
        plan = make_plan(64, 64, 60, regions=2, seed=0)
        frames = render(tr, plan, 0.005, 5)
        bg = natural_background(64, 64, seed=3)
        ref = tr.render(bg)
        m0 = extract_matte_from_frames(*frames, plan, MattingConfig(refit=False), gamma=2.2)
        m1 = extract_matte_from_frames(*frames, plan, gamma=2.2)
        assert m1.meta["reference_refit"] > 0 and m0.meta["reference_refit"] == 0
        p0, p1 = psnr(m0.composite(bg), ref), psnr(m1.composite(bg), ref)
        obj = tr.object_mask > 0
        q0, q1 = psnr(m0.composite(bg), ref, obj), psnr(m1.composite(bg), ref, obj)
        # reached: 43.25 -> 43.60 dB whole image, 39.15 -> 39.27 dB in the object (this tiny
        # scene's wide footprints, not F and rho, set its object floor)
        assert p1 > p0 + 0.2
        assert q1 > q0
        assert bool(torch.isfinite(m1.F).all() and torch.isfinite(m1.rho).all())


class _Rec:
    def __init__(self, index, pattern, camera=0):
        self.index, self.pattern, self.file = index, pattern, f"frames/{index:04d}.png"
        self.camera, self.monitor_position, self.turntable_angle = camera, 0, 0.0


class _Man:
    def __init__(self, frames):
        self.frames = frames


class TestSortFrames:
    def test_maps_every_plan_frame(self):
        plan = make_plan(32, 32, 12, n_gray=2)
        recs = [_Rec(i, p) for i, p in enumerate(reversed(plan.frames))]
        pos = sort_capture_frames(_Man(recs), plan)
        n = len(recs)
        assert pos["black"] == n - 1 and pos["white"] == n - 2
        assert [recs[i].pattern["t"] for i in pos["row"]] == plan.omega_row.tolist()

    def test_missing_and_extra_frames_are_named(self):
        plan = make_plan(32, 32, 12)
        recs = [_Rec(i, p) for i, p in enumerate(plan.frames)]
        t_missing = plan.omega_row[2].item()
        with pytest.raises(
            FormatError, match=f"1 frames of the plan are missing: row t={t_missing}"
        ):
            sort_capture_frames(_Man(recs[:4] + recs[5:]), plan)
        extra = [_Rec(99, {"kind": "col", "t": 1000})]
        with pytest.raises(
            FormatError, match="1 extra frames: frame 99 \\(col t=1000, not in the plan\\)"
        ):
            sort_capture_frames(_Man(recs + extra), plan)
        dup = [_Rec(98, dict(plan.frames[0]))]
        with pytest.raises(FormatError, match="frame 98 \\(black, repeats frame 0\\)"):
            sort_capture_frames(_Man(recs + dup), plan)
        with pytest.raises(FormatError, match="unknown pattern kind 'gray-code'"):
            sort_capture_frames(_Man(recs + [_Rec(97, {"kind": "gray-code"})]), plan)


class TestEstimateGamma:
    def test_recovers_the_monitor_gamma(self):
        from torchrecon.matting.matte import estimate_gamma

        g = torch.Generator().manual_seed(0)
        black = 0.02 * torch.rand(6, 7, 3, generator=g)
        rho = 0.5 + 0.4 * torch.rand(6, 7, 3, generator=g)
        levels = [0.25, 0.5, 0.75]
        grays = torch.stack([black + rho * lv**2.4 for lv in levels])
        assert estimate_gamma(black, black + rho, grays, levels) == pytest.approx(2.4, abs=1e-4)
        with pytest.raises(FormatError, match="no usable grey frames"):
            estimate_gamma(black, black + rho, grays, [1.0, 1.0, 1.0])


class TestMattingConfig:
    def test_one_place_for_defaults(self):
        import inspect

        from torchrecon.matting.solvers import solve_fista, solve_greedy

        cfg = MattingConfig()
        for fn in (solve_greedy, solve_fista):
            sig = inspect.signature(fn).parameters
            for name in ("width", "groups", "top_k", "accept", "min_mass"):
                assert sig[name].default == getattr(cfg, name), (fn.__name__, name)
        sig = inspect.signature(solve_fista).parameters
        assert (sig["lam"].default, sig["iters"].default) == (cfg.lam, cfg.iters)
        assert all(MattingConfig.field_docs().values())

    def test_round_trip_and_errors(self):
        cfg = MattingConfig(solver="fista", top_k=6, refit=False)
        assert MattingConfig.from_dict(cfg.to_dict()) == cfg
        with pytest.raises(FormatError, match="m.yaml: field 'solver': expected one of"):
            MattingConfig.from_dict({"solver": "omp"}, "m.yaml")
        with pytest.raises(FormatError, match="m.yaml: field 'width': expected >= 1, found 0"):
            MattingConfig.from_dict({"width": 0}, "m.yaml")
        with pytest.raises(FormatError, match="m.yaml: field 'refit': expected true or false"):
            MattingConfig.from_dict({"refit": "yes please"}, "m.yaml")

    def test_extract_takes_only_a_config(self):
        plan = make_plan(32, 32, 24)
        f = torch.zeros(4, 5, 3)
        rows = torch.zeros(plan.omega_row.numel(), 4, 5, 3)
        cols = torch.zeros(plan.omega_col.numel(), 4, 5, 3)
        with pytest.raises(TypeError, match="expected a MattingConfig, found str"):
            extract_matte_from_frames(f, f, rows, cols, plan, "cs")
