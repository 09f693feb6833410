"""The PNC building blocks: Snell normals of a path, ray casting into a depth map, energies."""

from __future__ import annotations

import math
import types

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchrecon.errors import FormatError, ShapeError
from torchrecon.geometry.cameras import PinholeCamera
from torchrecon.geometry.optics import refract
from torchrecon.geometry.transforms import look_at
from torchrecon.surface import pnc
from torchrecon.surface.pnc import (
    coupled_energy,
    intersect_depth_map,
    pnc_term,
    robust_pnc,
    sample_grid,
    smoothness,
    snell_normals_path,
)

from .conftest import truth_depths


def _cam(size=16, dtype=torch.float64):
    T = look_at(
        torch.tensor([[0.0, -0.6, 0.0]], dtype=dtype),
        torch.zeros(1, 3, dtype=dtype),
        torch.tensor([[0.0, 0.0, 1.0]], dtype=dtype),
    )
    return PinholeCamera.from_fov(size, size, 0.3, T)


class TestSnellNormalsPath:
    def test_sphere_path_recovers_true_normals(self, sphere32):
        _, _, gts, _ = sphere32
        g = gts[0]
        m = g.valid
        c = g.camera.centers[0]
        S_f, S_b, seg = snell_normals_path(
            g.front_point[m],
            g.back_point[m],
            c,
            g.in_dir[m],
            torch.tensor(1.5, dtype=torch.float64),
        )
        cf = (S_f * g.front_normal[m]).sum(-1).abs()
        cb = (S_b * g.back_normal[m]).sum(-1).abs()
        assert float(cf.min()) > 1 - 1e-10 and float(cb.min()) > 1 - 1e-10
        assert float(seg.min()) > 0

    @settings(max_examples=40, deadline=None)
    @given(
        st.floats(-0.6, 0.6), st.floats(-0.6, 0.6), st.floats(-0.6, 0.6), st.floats(-0.6, 0.6),
        st.floats(1.2, 2.0),
    )  # fmt: skip
    def test_refracted_two_interface_path(self, a, b, c, d, n):
        # build a path through two tilted interfaces with refract() and recover both normals
        dt = torch.float64
        d_in = torch.nn.functional.normalize(
            torch.tensor([[0.1 * a, 1.0, 0.1 * b]], dtype=dt), dim=-1
        )
        nb = torch.nn.functional.normalize(torch.tensor([[a, 1.0, b]], dtype=dt), dim=-1)
        nf = torch.nn.functional.normalize(torch.tensor([[c, -1.0, d]], dtype=dt), dim=-1)
        inner, tir1 = refract(d_in, nb, 1.0 / n)
        out, tir2 = refract(inner, nf, n)
        if bool(tir1.any() or tir2.any()):
            return
        B = torch.zeros(1, 3, dtype=dt)
        Fp = B + 0.05 * inner
        cam = Fp + 0.6 * out
        S_f, S_b, _ = snell_normals_path(Fp, B, cam[0], d_in, torch.tensor(n, dtype=dt))
        assert float((S_f * nf).sum().abs()) == pytest.approx(1.0, abs=1e-9)
        assert float((S_b * nb).sum().abs()) == pytest.approx(1.0, abs=1e-9)

    def test_gradcheck(self):
        g = torch.Generator().manual_seed(0)
        dt = torch.float64
        Fp = (torch.randn(5, 3, generator=g, dtype=dt) * 0.01).requires_grad_(True)
        B = (
            torch.randn(5, 3, generator=g, dtype=dt) * 0.01 + torch.tensor([0, 0.08, 0], dtype=dt)
        ).requires_grad_(True)
        c = torch.tensor([0.0, -0.6, 0.0], dtype=dt)
        d = torch.nn.functional.normalize(
            torch.randn(5, 3, generator=g, dtype=dt) * 0.1 + torch.tensor([0, -1.0, 0], dtype=dt),
            dim=-1,
        )
        n = torch.tensor(1.5, dtype=dt, requires_grad=True)

        def f(Fp, B, n):
            S_f, S_b, seg = snell_normals_path(Fp, B, c, d, n)
            return S_f, S_b, seg

        assert torch.autograd.gradcheck(f, (Fp, B, n))

    def test_bad_shapes(self):
        with pytest.raises(ShapeError, match="back"):
            snell_normals_path(
                torch.zeros(4, 3), torch.zeros(3, 3), torch.zeros(3), torch.zeros(4, 3), 1.5
            )


class TestPncTerm:
    def test_values(self):
        P = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
        S = torch.tensor([[0.0, 0.0, -1.0], [0.0, math.sin(0.1), math.cos(0.1)], [0.0, 1.0, 0.0]])
        e = pnc_term(P, S)
        assert torch.allclose(e, torch.tensor([0.0, 1 - math.cos(0.1), 1.0]), atol=1e-7)


class TestRobustPnc:
    def test_closed_form_values(self):
        s = 1e-3
        e = torch.tensor([0.0, 1e-3, 1.0, 1e-9], dtype=torch.float64)
        r = robust_pnc(e, s)
        want = torch.tensor([0.0, s * math.log(2.0), s * math.log(1.0 + 1.0 / s), 1e-9])
        assert torch.allclose(r, want.to(r), rtol=1e-6, atol=0)
        # the weight of a residual is d rho / d e = 1 / (1 + e / s)
        x = e.clone().requires_grad_(True)
        (g,) = torch.autograd.grad(robust_pnc(x, s).sum(), x)
        assert torch.allclose(g, 1.0 / (1.0 + e / s), rtol=1e-12)

    def test_off_is_the_term_itself(self):
        e = torch.rand(7, generator=torch.Generator().manual_seed(0))
        assert robust_pnc(e, 0.0) is e

    @pytest.mark.parametrize("bad", [-1e-3, 1.5])
    def test_scale_is_bounded(self, bad):
        with pytest.raises(FormatError, match="robust_scale"):
            pnc.PNCConfig(robust_scale=bad)


class TestSmoothness:
    def test_known_values(self):
        D = torch.arange(12.0, dtype=torch.float64).reshape(1, 3, 4)  # x step 1, y step 4
        fp = torch.tensor([1.0], dtype=torch.float64)
        assert float(smoothness(D, fp, 1)) == pytest.approx(0.5 * (1 + 16))
        assert float(smoothness(D, fp, 2)) == pytest.approx(0.0)  # a plane has no 2nd differences
        assert float(smoothness(D, 2 * fp, 1)) == pytest.approx(0.5 * (1 + 16) / 4)

    def test_gradcheck(self):
        D = torch.randn(2, 5, 6, dtype=torch.float64, requires_grad=True)
        fp = torch.tensor([0.5, 0.7], dtype=torch.float64)
        for order in (1, 2):
            assert torch.autograd.gradcheck(lambda x, o=order: smoothness(x, fp, o), (D,))
        with pytest.raises(ShapeError, match="smooth_order"):
            smoothness(D, fp, 3)


class TestSampleGrid:
    def test_bilinear_at_centres_and_between(self):
        g = torch.arange(12.0, dtype=torch.float64).reshape(3, 4, 1)
        uv = torch.tensor([[0.0, 0.0], [3.0, 2.0], [1.5, 0.5]], dtype=torch.float64)
        out = sample_grid(g, uv)[:, 0]
        # the grid is the linear function 4 v + u, which bilinear interpolation reproduces
        assert torch.allclose(out, 4 * uv[:, 1] + uv[:, 0])


class TestIntersectDepthMap:
    def test_plane_known_answer(self):
        cam = _cam()
        D = torch.full((16, 16), 0.62, dtype=torch.float64)  # the plane y = 0.02 in world
        o = torch.tensor([[0.01, 0.3, 0.0], [-0.02, 0.3, 0.01]], dtype=torch.float64)
        d = torch.nn.functional.normalize(
            torch.tensor([[0.0, -1.0, 0.05], [0.1, -1.0, 0.0]], dtype=torch.float64), dim=-1
        )
        t, uv, ok = intersect_depth_map(o, d, D, cam, torch.zeros(2, dtype=torch.float64))
        assert bool(ok.all())
        x = o + t[:, None] * d
        assert torch.allclose(x[:, 1], torch.full((2,), 0.02, dtype=torch.float64), atol=1e-10)

    def test_gradcheck_implicit(self):
        cam = _cam(6)
        yy, xx = torch.meshgrid(torch.arange(6.0), torch.arange(6.0), indexing="ij")
        D = (0.6 + 0.002 * torch.sin(0.7 * xx) + 0.001 * yy).to(torch.float64).requires_grad_(True)
        o = torch.tensor([[0.002, 0.3, 0.001], [-0.004, 0.3, 0.003]], dtype=torch.float64)
        d = torch.nn.functional.normalize(
            torch.tensor([[0.0, -1.0, 0.01], [0.02, -1.0, 0.0]], dtype=torch.float64), dim=-1
        )

        def f(D):
            return intersect_depth_map(
                o, d, D, cam, torch.full((2,), 0.3, dtype=torch.float64), iters=15, tol=1e-9
            )[0]

        assert bool(
            intersect_depth_map(o, d, D, cam, torch.full((2,), 0.3, dtype=torch.float64))[2].all()
        )
        assert torch.autograd.gradcheck(f, (D,), atol=1e-6)

    def test_miss_is_flagged(self):
        cam = _cam()
        D = torch.full((16, 16), 0.62, dtype=torch.float64)
        o = torch.tensor([[0.01, 0.3, 0.0]], dtype=torch.float64)
        d = torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64)  # parallel to the plane
        _, _, ok = intersect_depth_map(o, d, D, cam, torch.zeros(1, dtype=torch.float64))
        assert not bool(ok.any())


class TestCoupledEnergy:
    @pytest.mark.parametrize("scale", [0.0, 1e-3])
    def test_truth_is_a_minimum_of_the_offset_and_ior(self, sphere32, scale):
        _, _, gts, views = sphere32
        Dt = truth_depths(gts, views)
        lv = pnc.PNCLevel.build(views, Dt[0][views[0].valid].median())
        n = torch.tensor(1.5, dtype=torch.float64)

        def E(D, n=n):
            lv.reset_cache()
            return float(coupled_energy(D, n, lv, 0.0, robust_scale=scale)[1].E_pnc)

        e0 = E(Dt)
        assert e0 < 3e-4  # PCA discretisation on a 32 x 32 grid
        for dd in (-0.003, 0.003):  # both surfaces 3 mm farther / nearer
            assert E(Dt + dd) > 1.5 * e0
        for nn in (1.4, 1.6):
            assert E(Dt, torch.tensor(nn, dtype=torch.float64)) > 2 * e0

    @pytest.mark.parametrize("scale", [0.0, 1e-4])
    def test_gradcheck_small(self, sphere32, scale):
        _, _, gts, views = sphere32
        vs = [v.subsample(4) for v in views]
        Dt = truth_depths(gts, views)[:, ::4, ::4].clone()
        lv = pnc.PNCLevel.build(vs, Dt[0].median())
        with torch.no_grad():
            _, terms = coupled_energy(Dt, torch.tensor(1.5, dtype=torch.float64), lv, 0.0)
        lv.freeze(terms)
        lv.n_fixed = 1
        x = (
            Dt
            + 1e-4
            * torch.randn(Dt.shape, generator=torch.Generator().manual_seed(1), dtype=Dt.dtype)
        ).requires_grad_(True)
        n = torch.tensor(1.5, dtype=torch.float64, requires_grad=True)

        def f(D, n):
            return coupled_energy(D, n, lv, 1e-3, 2, newton_iters=30, robust_scale=scale)[0]

        assert torch.autograd.gradcheck(f, (x, n), eps=1e-7, atol=1e-5, rtol=1e-3, fast_mode=True)

    def test_robust_energy_is_the_mean_of_the_robust_terms(self, sphere32):
        _, _, gts, views = sphere32
        Dt = truth_depths(gts, views) + 0.002  # residuals of all sizes
        lv = pnc.PNCLevel.build(views, Dt[0][views[0].valid].median())
        n = torch.tensor(1.45, dtype=torch.float64)
        E0, t0 = coupled_energy(Dt, n, lv, 1e-3)
        lv.reset_cache()
        E0b, _ = coupled_energy(Dt, n, lv, 1e-3, robust_scale=0.0)
        assert float(E0) == float(E0b)  # off: the plain energy, bit for bit
        e = torch.cat([t0.e_front[t0.ok_front], t0.e_back[t0.ok_back]])
        assert float(t0.E_pnc) == pytest.approx(float(e.mean()), rel=1e-12)
        s = 1e-4
        lv.reset_cache()
        E1, t1 = coupled_energy(Dt, n, lv, 1e-3, robust_scale=s)
        # the terms are the plain residuals; the energy their robust mean
        assert torch.equal(t1.e_front, t0.e_front) and torch.equal(t1.e_back, t0.e_back)
        want = float((s * torch.log1p(e / s)).mean())
        assert float(t1.E_pnc) == pytest.approx(want, rel=1e-12)
        assert float(t1.E_pnc) < float(t0.E_pnc)
        assert float(E1 - t1.E_pnc) == pytest.approx(float(E0 - t0.E_pnc), rel=1e-12)


class TestAdaptiveRobust:
    """The scale-adaptive robust term (``robust_scale_rel``): ``s = c * quantile`` of the formed
    residuals, detached, held per phase on the level."""

    @staticmethod
    def _state(sphere32):
        _, _, gts, views = sphere32
        Dt = truth_depths(gts, views) + 0.002  # residuals of all sizes
        lv = pnc.PNCLevel.build(views, Dt[0][views[0].valid].median())
        return Dt, lv, torch.tensor(1.45, dtype=torch.float64)

    def test_residual_scale_is_the_quantile_times_c(self):
        g = torch.Generator().manual_seed(3)
        e = torch.rand(2, 50, generator=g, dtype=torch.float64) ** 3
        ok_f = torch.rand(2, 50, generator=g) > 0.3
        ok_b = torch.rand(2, 50, generator=g) > 0.5
        ok_b[1] = False
        for q in (0.5, 0.9):
            s = pnc.residual_scale(e, 2 * e, ok_f, ok_b, 7.0, q)
            for k in range(2):
                x = torch.cat([e[k][ok_f[k]], 2 * e[k][ok_b[k]]]).numpy()
                assert float(s[k]) == pytest.approx(7.0 * float(np.quantile(x, q)), rel=1e-12)
        # scale-equivariant: residuals 10x larger, a scale 10x larger
        s1 = pnc.residual_scale(e, e, ok_f, ok_b, 3.0)
        s10 = pnc.residual_scale(10 * e, 10 * e, ok_f, ok_b, 3.0)
        assert torch.allclose(s10, 10 * s1, rtol=1e-12)
        # no formed term: 1.0 (no PNC term to weight), never NaN
        none = torch.zeros(1, 50, dtype=torch.bool)
        assert float(pnc.residual_scale(e[:1], e[:1], none, none, 3.0)[0]) == 1.0

    def test_energy_is_the_robust_mean_at_the_adaptive_scale(self, sphere32):
        Dt, lv, n = self._state(sphere32)
        _, t0 = coupled_energy(Dt, n, lv, 1e-3)
        e = torch.cat([t0.e_front[t0.ok_front], t0.e_back[t0.ok_back]])
        c = 10.0
        s = c * float(torch.quantile(e, 0.5))
        lv.reset_cache()
        E1, t1 = coupled_energy(Dt, n, lv, 1e-3, robust_rel=c)
        assert torch.equal(t1.e_front, t0.e_front)  # the terms stay the plain residuals
        assert float(t1.E_pnc) == pytest.approx(float((s * torch.log1p(e / s)).mean()), rel=1e-12)
        # a scale held on the level is used as it is (here: one 100x smaller)
        lv.robust_s = torch.tensor(s / 100, dtype=Dt.dtype)
        lv.reset_cache()
        _, t2 = coupled_energy(Dt, n, lv, 1e-3, robust_rel=c)
        lv.reset_cache()
        _, t3 = coupled_energy(Dt, n, lv, 1e-3, robust_scale=s / 100)
        assert float(t2.E_pnc) == pytest.approx(float(t3.E_pnc), rel=1e-12)
        assert float(t2.E_pnc) < float(t1.E_pnc)

    def test_scale_is_outside_the_autograd_graph(self, sphere32):
        """The gradient with the scale measured from the evaluation's own residuals equals the
        gradient at that scale held fixed: the statistic is data, not a function of the depths."""
        Dt, lv, n = self._state(sphere32)
        D = Dt.clone().requires_grad_(True)
        E, t = coupled_energy(D, n, lv, 1e-3, robust_rel=5.0)
        (g,) = torch.autograd.grad(E, D)
        e = torch.cat([t.e_front[t.ok_front], t.e_back[t.ok_back]]).detach()
        lv.reset_cache()
        D2 = Dt.clone().requires_grad_(True)
        E2, _ = coupled_energy(D2, n, lv, 1e-3, robust_scale=5.0 * float(torch.quantile(e, 0.5)))
        (g2,) = torch.autograd.grad(E2, D2)
        assert float(E) == pytest.approx(float(E2), rel=1e-12)
        assert torch.allclose(g, g2, rtol=1e-9, atol=1e-12 * float(g2.abs().max()))

    def test_off_is_the_plain_energy_bit_for_bit(self, sphere32):
        Dt, lv, n = self._state(sphere32)
        cfg = pnc.PNCConfig(smooth_weight=1e-3)
        assert pnc.set_robust_scale(lv, Dt, n, cfg) is None and lv.robust_s is None
        E0, _ = coupled_energy(Dt, n, lv, 1e-3)
        lv.reset_cache()
        E1, _ = pnc.config_energy(Dt, n, lv, cfg)
        assert float(E0) == float(E1)

    def test_set_robust_scale_keeps_the_level_state(self, sphere32):
        Dt, lv, n = self._state(sphere32)
        with torch.no_grad():
            _, t = coupled_energy(Dt, n, lv, 1e-3)
        lv.freeze(t)
        cache = list(lv.t_cache)
        cfg = pnc.PNCConfig(robust_scale_rel=10.0, robust_quantile=0.9)
        s = pnc.set_robust_scale(lv, Dt + 0.001, n, cfg)
        assert lv.fixed is not None and lv.n_fixed == int(t.ok_front.sum() + t.ok_back.sum())
        assert all(a is b for a, b in zip(lv.t_cache, cache, strict=True))
        assert s is lv.robust_s and not s.requires_grad and float(s) > 0

    def test_a_fixed_scale_takes_precedence(self, sphere32):
        """``robust_scale > 0`` (the full model's pairs set 1e-4) keeps its fixed scale whatever
        ``robust_scale_rel`` says."""
        Dt, lv, n = self._state(sphere32)
        both = pnc.PNCConfig(smooth_weight=1e-3, robust_scale=1e-4, robust_scale_rel=10.0)
        assert both.adaptive_robust_rel == 0.0
        assert pnc.set_robust_scale(lv, Dt, n, both) is None
        E1, _ = pnc.config_energy(Dt, n, lv, both)
        lv.reset_cache()
        E0, _ = coupled_energy(Dt, n, lv, 1e-3, robust_scale=1e-4)
        assert float(E1) == float(E0)

    def test_settings_checked(self):
        with pytest.raises(FormatError, match="robust_scale_rel"):
            pnc.PNCConfig(robust_scale_rel=-1.0)
        with pytest.raises(FormatError, match="robust_quantile"):
            pnc.PNCConfig(robust_quantile=1.0)


class TestRefineIor:
    def test_secant_moves_a_wrong_index_back_toward_the_truth(self, sphere32):
        """``refine_method="secant"``: from the true depths with the index 0.02 off, the secant
        search on the converged profile walks the index back and lowers the energy."""
        _, sh, gts, views = sphere32
        Dt = truth_depths(gts, views)
        lv = pnc.PNCLevel.build(views, Dt[0][views[0].valid].median())
        cfg = pnc.PNCConfig(secant_steps=40, secant_rounds=3)
        hist: list = []
        lv.reset_cache()
        e_start = float(coupled_energy(Dt, torch.tensor(1.48, dtype=Dt.dtype), lv, 0.0)[0])
        D, n = pnc.refine_ior_secant(Dt, 1.48, sh.diameter / 2, lv, cfg, hist)
        assert D.shape == Dt.shape and bool(torch.isfinite(D).all())
        # reached: 1.5012 from 1.48 (32 px; the profile search of the test below: 1.495)
        assert abs(n - 1.5) < 0.5 * 0.02
        assert len(hist) == cfg.secant_rounds and hist[-1]["ior"] == pytest.approx(n)
        lv.reset_cache()
        assert float(coupled_energy(D, torch.tensor(n, dtype=D.dtype), lv, 0.0)[0]) < e_start

    def test_joint_quadratic_step_is_the_vertex(self):
        """The six-point stencil fixes a quadratic: the step is its exact minimum (clipped to two
        steps out); where the quadratic has no minimum, the lowest stencil point."""

        def q(x, y):
            return 3.0 + 0.4 * (x - 0.3) ** 2 + 0.5 * (x - 0.3) * (y + 0.7) + 0.9 * (y + 0.7) ** 2

        es = [q(x, y) for x, y in pnc._JOINT_STENCIL]
        x, y, ok = pnc.joint_quadratic_step(es)
        assert ok and x == pytest.approx(0.3, abs=1e-12) and y == pytest.approx(-0.7, abs=1e-12)
        far = [q(x - 5.0, y) for x, y in pnc._JOINT_STENCIL]  # the vertex 5.3 steps out
        x, y, ok = pnc.joint_quadratic_step(far)
        assert ok and x == 2.0
        saddle = [x * x - y * y + 0.1 * x for x, y in pnc._JOINT_STENCIL]
        x, y, ok = pnc.joint_quadratic_step(saddle)
        assert not ok and (x, y) in ((0.0, 1.0), (0.0, -1.0))
        with pytest.raises(ShapeError, match="stencil"):
            pnc.joint_quadratic_step(es[:5])

    def test_joint_moves_a_wrong_index_back_toward_the_truth(self, sphere32):
        """``refine_method="joint"``: from the true depths with the index 0.02 off, the joint
        (offset, index) step moves the index toward the truth and lowers the energy, in six
        stencil evaluations and one re-solve per round."""
        _, sh, gts, views = sphere32
        Dt = truth_depths(gts, views)
        lv = pnc.PNCLevel.build(views, Dt[0][views[0].valid].median())
        cfg = pnc.PNCConfig(refine_method="joint", refine_rounds=2, refine_inner=10)
        hist: list = []
        lv.reset_cache()
        e_start = float(pnc.config_energy(Dt, torch.tensor(1.48, dtype=Dt.dtype), lv, cfg)[0])
        D, n = pnc.refine_ior_joint(Dt, 1.48, sh.diameter / 2, lv, cfg, hist)
        assert D.shape == Dt.shape and bool(torch.isfinite(D).all())
        # reached: 1.4876 from 1.48 (32 px): part of the way only -- with the shape held the
        # quadratic's minimum lies along the offset/IOR valley, not at the truth (docs/surface.md)
        assert 1.48 + 0.005 < n < 1.5
        assert len(hist) == 2 and hist[-1]["ior"] == pytest.approx(n)
        assert all(abs(h["ior_step"]) <= 2 * 0.01 for h in hist)
        lv.reset_cache()
        e_end = float(pnc.config_energy(D, torch.tensor(n, dtype=D.dtype), lv, cfg)[0])
        assert e_end < e_start

    def test_next_index_brackets_the_slope_root(self):
        """The secant step: inside a bracket (slopes of opposite signs) the root of the slope's
        secant, kept off the ends; without one, downhill of the lowest point."""
        pts = [(2.0, None, 1.48, -4.0), (1.0, None, 1.50, 1.0)]
        assert pnc._next_index(pts, 1.05, 3.0) == pytest.approx(1.48 + 0.8 * 0.02)
        pts = [(2.0, None, 1.48, -4.0), (1.0, None, 1.50, -1.0)]
        assert pnc._next_index(pts, 1.05, 3.0) == pytest.approx(1.50 + 2 * 0.02)
        assert pnc._next_index(pts, 1.05, 1.52) == pytest.approx(1.52)
        pts = [(2.0, None, 1.48, -1e-9), (1.0, None, 1.50, 1.0)]
        assert pnc._next_index(pts, 1.05, 3.0) == pytest.approx(1.48 + 0.1 * 0.02)

    def test_moves_a_wrong_index_back_toward_the_truth(self, sphere32):
        """From the true depths with the index 0.02 off, the fine-level profile search walks the
        index back and lowers the energy (the depths re-fitted gently at every profile point)."""
        _, sh, gts, views = sphere32
        Dt = truth_depths(gts, views)
        lv = pnc.PNCLevel.build(views, Dt[0][views[0].valid].median())
        cfg = pnc.PNCConfig(
            refine_method="profile", refine_rounds=2, refine_inner=10, refine_ior=0.01
        )
        hist: list = []
        lv.reset_cache()
        e_start = float(coupled_energy(Dt, torch.tensor(1.48, dtype=Dt.dtype), lv, 0.0)[0])
        D, n = pnc.refine_ior(Dt, 1.48, sh.diameter / 2, lv, cfg, hist)
        assert D.shape == Dt.shape and bool(torch.isfinite(D).all())
        # reached: 1.495 from 1.48; energy 3.8e-5 -> 9.7e-7
        assert abs(n - 1.5) < 0.5 * 0.02
        assert len(hist) == 2 and hist[-1]["ior"] == pytest.approx(n)
        lv.reset_cache()
        assert float(coupled_energy(D, torch.tensor(n, dtype=D.dtype), lv, 0.0)[0]) < e_start


class TestConvergedRefinement:
    """``refine_method="converged"``: the parabola search on the converged profile."""

    def test_profile_vertex_is_exact_on_a_quadratic(self):
        """On a quadratic profile the least-squares parabola is the profile: its vertex to
        rounding, from three points or more, wherever they lie; clipped to the window."""
        rng = np.random.default_rng(3)
        for _ in range(20):
            v, a, c = 1.45 + 0.1 * rng.random(), 10 ** rng.uniform(-4, 1), rng.random()
            ns = list(1.4 + 0.2 * rng.random(int(rng.integers(3, 8))))
            es = [a * (n - v) ** 2 + c for n in ns]
            n_star, ok = pnc.profile_vertex(ns, es, 1.05, 3.0)
            assert ok and n_star == pytest.approx(v, abs=1e-9)
            n_clip, ok = pnc.profile_vertex(ns, es, 1.05, v - 0.01)
            assert ok and n_clip == v - 0.01

    def test_profile_vertex_without_a_minimum_is_the_lowest_point(self):
        ns = [1.48, 1.49, 1.50]
        # still falling at the last point: the vertex 1.505 beyond it, clipped to the window
        assert pnc.profile_vertex(ns, [3.0, 2.0, 1.5], 1.05, 3.0)[0] == pytest.approx(1.505)
        assert pnc.profile_vertex(ns, [3.0, 2.0, 1.5], 1.05, 1.502) == (1.502, True)
        n, ok = pnc.profile_vertex(ns, [1.0, 2.0, 1.5], 1.05, 3.0)  # concave
        assert not ok and n == 1.48
        n, ok = pnc.profile_vertex([1.48, 1.49, 1.49], [1.0, 0.5, 0.6], 1.05, 3.0)  # two indices
        assert not ok and n == 1.49
        n, ok = pnc.profile_vertex(ns, [1.0, float("nan"), 1.5], 1.05, 3.0)
        assert not ok and n == 1.48
        with pytest.raises(ShapeError, match="as many indices as energies"):
            pnc.profile_vertex(ns, [1.0, 2.0], 1.05, 3.0)

    @pytest.mark.parametrize("vertex", [1.4737, 1.4937, 1.5, 1.507])
    def test_search_on_a_quadratic_profile_finds_its_vertex(self, monkeypatch, vertex):
        """With every point's solve replaced by a converged quadratic profile ``E*(n) = a (n -
        v)^2 + c`` (the depths a tag of the index solved), the search lands on ``v`` in its
        first round -- no pull toward the centre -- keeps it, and warm-starts every point from
        the nearest point solved."""
        a, c = 2.0e-3, 1.0e-7
        starts: list[tuple[float, float]] = []

        def fake(D, n, radius, lv, cfg, steps, tol=None, patience=3):
            starts.append((float(D.flatten()[0]), n))
            assert steps == cfg.converged_steps and tol == cfg.converged_tol
            return a * (n - vertex) ** 2 + c, torch.full_like(D, n), 2 * a * (n - vertex)

        monkeypatch.setattr(pnc, "_lbfgs_solve", fake)
        cfg = pnc.PNCConfig(refine_method="converged", refine_rounds=2, refine_ior=0.01)
        hist: list = []
        D, n = pnc.refine_ior_converged(torch.full((2, 4, 4), 1.49), 1.49, 0.05, None, cfg, hist)
        assert n == pytest.approx(vertex, abs=1e-9) and float(D[0, 0, 0]) == pytest.approx(n)
        assert hist[0]["vertex"] == pytest.approx(vertex, abs=1e-9)
        assert hist[0]["ior"] == pytest.approx(vertex, abs=1e-9)
        assert len(hist) == 2 and hist[1]["ior"] == pytest.approx(vertex, abs=1e-9)
        # every solve after the first starts from the solved point nearest its index
        for k, (d0, n_k) in enumerate(starts[1:], 1):
            done = [x for _, x in starts[:k]]
            assert d0 == pytest.approx(min(done, key=lambda x: abs(x - n_k)))
        assert starts[0] == (pytest.approx(1.49), 1.49)
        # the profile records every point's index, energy and slope
        assert all(e == pytest.approx(a * (x - vertex) ** 2 + c) for x, e, _ in hist[1]["profile"])

    def test_a_vertex_beyond_the_window_is_clipped_then_followed(self, monkeypatch):
        """A profile still falling across the windows: each round's vertex is clipped two
        (halving) steps out and the next round's window is centred there, so the search reaches
        at most ``4 refine_ior`` from its start."""
        vertex = 1.56

        def fake(D, n, radius, lv, cfg, steps, tol=None, patience=3):
            return (n - vertex) ** 2, torch.full_like(D, n), 2 * (n - vertex)

        monkeypatch.setattr(pnc, "_lbfgs_solve", fake)
        cfg = pnc.PNCConfig(refine_method="converged", refine_rounds=3, refine_ior=0.01)
        hist: list = []
        _, n = pnc.refine_ior_converged(torch.zeros(2, 4, 4), 1.49, 0.05, None, cfg, hist)
        assert [h["ior"] for h in hist] == pytest.approx([1.51, 1.52, 1.525])
        assert n == pytest.approx(1.525)

    def test_polish_lowers_the_energy_at_a_fixed_index(self, sphere32):
        _, sh, gts, views = sphere32
        Dt = truth_depths(gts, views)
        lv = pnc.PNCLevel.build(views, Dt[0][views[0].valid].median())
        cfg = pnc.PNCConfig(refine_method="converged", converged_polish=10)
        gen = torch.Generator().manual_seed(0)
        D1 = Dt + 1e-3 * torch.randn(Dt.shape, dtype=Dt.dtype, generator=gen)
        n = torch.tensor(1.5, dtype=Dt.dtype)
        lv.reset_cache()
        e0 = float(pnc.config_energy(D1, n, lv, cfg)[0])
        D2 = pnc.polish_depths(D1, 1.5, sh.diameter / 2, lv, cfg)
        lv.reset_cache()
        assert float(pnc.config_energy(D2, n, lv, cfg)[0]) < 0.5 * e0

    def test_shared_index_is_the_vertex_of_the_summed_profile(self, monkeypatch):
        """One index for several pairs: every profile point solves each pair at that index and
        the search lands on the vertex of the summed quadratic profiles, sum a_p v_p / sum a_p;
        for one pair it is the one-pair search."""
        prof = {0.05: (2.0e-3, 1.497), 0.07: (1.0e-3, 1.512)}  # radius -> (a_p, vertex_p)
        solved: list[tuple[float, float]] = []

        def fake(D, n, radius, lv, cfg, steps, tol=None, patience=3):
            a, v = prof[radius]
            solved.append((radius, n))
            return a * (n - v) ** 2 + 1e-7, torch.full_like(D, n), 2 * a * (n - v)

        monkeypatch.setattr(pnc, "_lbfgs_solve", fake)
        cfg = pnc.PNCConfig(refine_method="converged", refine_rounds=2, refine_ior=0.01)
        hs: list[list] = [[], []]
        D0 = [torch.full((2, 4, 4), 1.5), torch.full((2, 3, 5), 1.5)]
        Ds, n = pnc.refine_ior_converged_shared(D0, 1.5, [0.05, 0.07], [None, None], cfg, hs)
        want = (2.0e-3 * 1.497 + 1.0e-3 * 1.512) / 3.0e-3
        assert n == pytest.approx(want, abs=1e-9)
        assert [tuple(D.shape) for D in Ds] == [(2, 4, 4), (2, 3, 5)]
        assert all(float(D[0, 0, 0]) == pytest.approx(n) for D in Ds)
        # each index solved for both pairs
        assert [r for r, _ in solved] == [0.05, 0.07] * (len(solved) // 2)
        assert all(solved[2 * k][1] == solved[2 * k + 1][1] for k in range(len(solved) // 2))
        assert len(hs[0]) == len(hs[1]) == 2 and hs[0] == hs[1]
        e_star = sum(a * (want - v) ** 2 + 1e-7 for a, v in prof.values())
        assert hs[1][-1]["energy"] == pytest.approx(e_star, rel=1e-6)
        one, n1 = pnc.refine_ior_converged_shared([D0[0]], 1.5, [0.05], [None], cfg)
        ref, n2 = pnc.refine_ior_converged(D0[0], 1.5, 0.05, None, cfg)
        assert n1 == n2 == pytest.approx(1.497, abs=1e-9) and torch.equal(one[0], ref)
        with pytest.raises(ShapeError, match="as many depths") as ei:
            pnc.refine_ior_converged_shared(D0, 1.5, [0.05], [None, None], cfg)
        assert "\n" not in str(ei.value)

    def test_polish_runs_on_every_level_finer_than_the_refinement(self):
        """The polish at the index found runs on each level after the last refinement level
        (none with the default refinement on the finest level, nor without a polish count)."""

        def levels(**kw):
            cfg = pnc.PNCConfig(refine_method="converged", converged_polish=10, **kw)
            return [li for li in range(len(cfg.strides)) if pnc._polishes(cfg, li)]

        assert levels(refine_levels=(-2,)) == [2]
        assert levels(refine_levels=(0,)) == [1, 2]
        assert levels(refine_levels=(0, 1)) == [2]
        assert levels(refine_levels=(-1,)) == []
        assert levels(refine_levels=()) == []
        assert levels(refine_levels=(0,), strides=(8, 4, 2, 1), iters=(50, 0, 0, 0)) == [1, 2, 3]
        cfg = pnc.PNCConfig(refine_method="converged", converged_polish=0, refine_levels=(0,))
        assert not any(pnc._polishes(cfg, li) for li in range(3))
        cfg = pnc.PNCConfig(converged_polish=10, refine_levels=(0,))  # the profile refinement
        assert not any(pnc._polishes(cfg, li) for li in range(3))

    def test_polish_iters_gives_each_level_its_own_step_limit(self, monkeypatch):
        """``polish_iters``: each polished level's L-BFGS limit is its own count (0: that level
        not polished); empty: ``converged_polish`` everywhere; a count per stride or one line."""
        cfg = pnc.PNCConfig(refine_method="converged", converged_polish=40, refine_levels=(0,))
        assert [cfg.polish_steps(li) for li in range(3)] == [40, 40, 40]
        cfg = cfg.replace(polish_iters=(0, 40, 5))
        assert [cfg.polish_steps(li) for li in range(3)] == [0, 40, 5]
        assert [li for li in range(3) if pnc._polishes(cfg, li)] == [1, 2]
        cfg = cfg.replace(polish_iters=(7, 0, 5))  # level 0 refines, it does not polish
        assert [li for li in range(3) if pnc._polishes(cfg, li)] == [2]
        seen: list[int] = []

        def fake(D, n, radius, lv, c, steps, tol=None, patience=3):
            seen.append(steps)
            return 0.0, D - 1.0, 0.0

        monkeypatch.setattr(pnc, "_lbfgs_solve", fake)
        monkeypatch.setattr(pnc, "config_energy", lambda D, n, lv, c: (torch.ones(()), None))
        D = torch.zeros(2, 3, 3)
        stub = types.SimpleNamespace(unfreeze=lambda: None, reset_cache=lambda: None)
        out = pnc.polish_depths(D, 1.5, 0.05, stub, cfg, 2)
        assert seen == [5] and torch.equal(out, D - 1.0)  # the energy fell: the polished depths
        with pytest.raises(ShapeError, match="polish_iters") as ei:
            pnc.PNCConfig(polish_iters=(0, 40))
        assert "\n" not in str(ei.value) and "3 strides" in str(ei.value)
        with pytest.raises(FormatError, match="polish_iters") as ei:
            pnc.PNCConfig(polish_iters=(0, -1, 5))
        assert "\n" not in str(ei.value)

    def test_later_refinement_levels_take_their_own_rounds_and_width(self, monkeypatch):
        """``refine_rounds_later`` / ``refine_ior_later``: on a refinement level after the first
        of ``refine_levels`` the converged search solves ``c +- h_later`` and the vertex of the
        quadratic profile (exact), for that many rounds; the first level keeps its own."""
        vertex = 1.5013
        solved: list[float] = []

        def fake(D, n, radius, lv, cfg, steps, tol=None, patience=3):
            solved.append(n)
            return (n - vertex) ** 2, torch.full_like(D, n), 2 * (n - vertex)

        monkeypatch.setattr(pnc, "_lbfgs_solve", fake)
        cfg = pnc.PNCConfig(
            refine_method="converged", refine_levels=(0, 1), refine_rounds=2, refine_ior=0.01,
            refine_rounds_later=1, refine_ior_later=0.0025, iters=(100, 0, 0),
        )  # fmt: skip
        hist: list = []
        _, n = pnc.refine_ior_converged(torch.zeros(2, 4, 4), 1.5, 0.05, None, cfg, hist, None, 1)
        assert solved == pytest.approx([1.5, 1.4975, 1.5025, vertex]) and len(hist) == 1
        assert n == pytest.approx(vertex)
        solved.clear()
        pnc.refine_ior_converged(torch.zeros(2, 4, 4), 1.49, 0.05, None, cfg, None, None, 0)
        assert solved[:3] == pytest.approx([1.49, 1.48, 1.50])  # the first level: refine_ior
        assert pnc._level_rounds(cfg, 0) == (2, 0.01) and pnc._level_rounds(cfg, 1) == (1, 0.0025)
        assert pnc._level_rounds(cfg.replace(refine_rounds_later=0), 1) == (2, 0.0025)
        assert pnc._level_rounds(cfg.replace(refine_method="profile"), 1) == (2, 0.01)
        assert pnc.progress_steps(cfg) == 100 + cfg.search_rounds + 2 + 1
        with pytest.raises(FormatError, match="refine_ior_later") as ei:
            pnc.PNCConfig(refine_ior_later=-0.001)
        assert "\n" not in str(ei.value)

    def test_bad_settings_are_one_line(self):
        for kw, name in (
            ({"converged_tol": 0.0}, "converged_tol"),
            ({"converged_tol": 1.0}, "converged_tol"),
            ({"converged_steps": 0}, "converged_steps"),
            ({"converged_patience": 0}, "converged_patience"),
            ({"converged_polish": -1}, "converged_polish"),
        ):
            with pytest.raises(FormatError, match=name) as ei:
                pnc.PNCConfig(**kw)
            assert "\n" not in str(ei.value)
        with pytest.raises(ShapeError, match="'converged'") as ei:
            pnc.PNCConfig(refine_method="converge")
        assert "\n" not in str(ei.value)
