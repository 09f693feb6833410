"""local_polynomial_fit and RayCorrespondences.smoothed: exact on polynomials, masked, noise
reduction as least squares predicts, the residual gate, gradcheck, bad input; and the reason it
exists: ray noise biases the reconstruction thicker, denoising removes most of that bias."""

from __future__ import annotations

import math

import pytest
import torch

from torchrecon.errors import ShapeError
from torchrecon.surface.denoise import _basis, local_polynomial_fit


def _grid(h, w, dtype=torch.float64):
    y, x = torch.meshgrid(torch.arange(h, dtype=dtype), torch.arange(w, dtype=dtype), indexing="ij")
    return y, x


class TestLocalPolynomialFit:
    def test_smoke_and_shape(self, device, dtype):
        f = torch.rand(9, 11, 3, dtype=dtype, device=device)
        m = torch.ones(9, 11, dtype=torch.bool, device=device)
        out = local_polynomial_fit(f, m, window=5)
        assert out.shape == f.shape and out.dtype == dtype and out.device == f.device

    def test_quadratic_field_is_reproduced(self):
        y, x = _grid(20, 24)
        f = torch.stack([1 + 0.3 * x - 0.2 * y + 0.01 * x * y, 0.02 * x * x - 0.03 * y * y], -1)
        m = torch.ones(20, 24, dtype=torch.bool)
        m[5:9, 6:10] = False  # a hole: its neighbours fit from fewer points, still exact
        out = local_polynomial_fit(f, m, window=5, degree=2, gate=None)
        torch.testing.assert_close(out, f, atol=1e-9, rtol=0)

    def test_masked_values_never_leak(self):
        y, x = _grid(16, 16)
        f = torch.stack([x, y], -1).clone()
        m = x < 8
        f[~m] = float("nan")
        out = local_polynomial_fit(f, m, window=5, degree=1, gate=None)
        assert bool(torch.isfinite(out[m]).all())
        torch.testing.assert_close(out[m], torch.stack([x, y], -1)[m], atol=1e-9, rtol=0)
        assert bool(torch.isnan(out[~m]).all())  # outside the mask: returned unchanged

    def test_noise_reduction_matches_least_squares(self):
        g = torch.Generator().manual_seed(0)
        y, x = _grid(96, 96)
        clean = torch.stack([torch.sin(x / 15.0), torch.cos(y / 20.0)], -1)
        noisy = clean + 0.1 * torch.randn(clean.shape, generator=g, dtype=torch.float64)
        m = torch.ones(96, 96, dtype=torch.bool)
        out = local_polynomial_fit(noisy, m, window=7, degree=2, gate=None)
        inner = (slice(8, -8), slice(8, -8))
        rms = float((out - clean)[inner].pow(2).mean().sqrt())
        A = _basis(7, 2, torch.float64, "cpu")
        centre = A[24]
        var = float(centre @ torch.linalg.solve(A.T @ A, centre))  # variance factor of the fit
        # reached: 0.0279 against the predicted 0.0274
        assert rms == pytest.approx(0.1 * math.sqrt(var), rel=0.05)
        assert rms < 0.3 * 0.1

    def test_gate_keeps_raw_values_where_the_field_kinks(self):
        y, x = _grid(32, 32)
        g = torch.Generator().manual_seed(1)
        f = (x - 16).abs()[..., None] + 1e-3 * torch.randn(
            32, 32, 1, generator=g, dtype=torch.float64
        )
        m = torch.ones(32, 32, dtype=torch.bool)
        out = local_polynomial_fit(f, m, window=5, degree=2, gate=2.0)
        kink = (x - 16).abs() <= 1
        far = (x - 16).abs() >= 4
        torch.testing.assert_close(out[kink], f[kink], atol=0, rtol=0)
        assert float((out - f)[far].abs().max()) > 0  # smooth parts are fitted
        assert float((out - f)[far].abs().max()) < 4e-3  # reached 2.9e-3 (noise 1e-3)

    def test_gradcheck(self):
        f = torch.rand(6, 7, 2, dtype=torch.float64, requires_grad=True)
        m = torch.ones(6, 7, dtype=torch.bool)
        m[0, 0] = False
        assert torch.autograd.gradcheck(
            lambda t: local_polynomial_fit(t, m, window=3, degree=1, min_valid=4, gate=None), (f,)
        )

    def test_bad_input(self):
        f = torch.rand(8, 8, 3)
        m = torch.ones(8, 8, dtype=torch.bool)
        with pytest.raises(ShapeError, match="odd size"):
            local_polynomial_fit(f, m, window=4)
        with pytest.raises(ShapeError, match="degree"):
            local_polynomial_fit(f, m, degree=3)
        with pytest.raises(ShapeError, match="mask"):
            local_polynomial_fit(f, m[:7])


class TestSmoothedCorrespondences:
    def test_unit_directions_same_masks(self, sphere32):
        _, _, _, views = sphere32
        v = views[0]
        s = v.smoothed(5)
        assert torch.equal(s.valid, v.valid) and torch.equal(s.object_mask, v.object_mask)
        n = s.in_dir[s.valid].norm(dim=-1)
        torch.testing.assert_close(n, torch.ones_like(n), atol=1e-12, rtol=0)
        assert v.smoothed(1) is v

    def test_denoising_removes_most_of_the_noise_bias(self):
        """0.5 monitor-px noise on the screen points: without denoising the object comes out
        several millimetres too thick (a common depth offset, not scatter); the 7 x 7 fit
        removes most of it."""
        from tests.surface.conftest import make_scene
        from torchrecon.surface.pnc import PNCConfig, reconstruct
        from torchrecon.surface.synthetic import view_correspondences

        rig, sh, gts = make_scene("sphere", 64)
        gen = torch.Generator().manual_seed(0)
        views = [view_correspondences(g, rig, noise_px=0.5, generator=gen) for g in gts]
        base = dict(strides=(2, 1), iters=(40, 20), search_rounds=2, search_inner=20)
        offsets = {}
        for w in (0, 7):
            res = reconstruct(views, PNCConfig(**base, denoise_window=w))
            m = res.valid[0] & gts[0].valid
            offsets[w] = float((res.depth[0] - gts[0].depth.to(res.depth))[m].mean())
        # reached: -2.18 mm without, +0.52 mm with (the sphere is 100 mm across)
        assert abs(offsets[7]) < 0.35 * abs(offsets[0])


class TestObjectWindow:
    """The window of ``denoise_window="auto"``: the same fraction of the object's width at
    every image size, odd, bounded."""

    def test_nearest_odd(self):
        from torchrecon.surface.denoise import nearest_odd

        got = [nearest_odd(x) for x in (3.0, 4.9, 5.0, 5.9, 6.0, 6.1, 8.2, 13.9)]
        assert got == [3, 5, 5, 5, 7, 7, 9, 13]  # ties (even values) upward
        assert nearest_odd(2.0, lo=5, hi=9) == 5 and nearest_odd(40.0, lo=5, hi=9) == 9
        assert nearest_odd(40.0, lo=4, hi=10) == 9 and nearest_odd(1.0, lo=4, hi=10) == 5
        with pytest.raises(ShapeError, match="lo <= hi"):
            nearest_odd(5.0, lo=9, hi=5)

    @pytest.mark.parametrize("d", [30.0, 71.0, 144.0])
    def test_equivalent_diameter_of_a_disc(self, d):
        from torchrecon.surface.denoise import equivalent_diameter

        n = int(d) + 8
        y, x = _grid(n, n)
        disc = (y - n / 2) ** 2 + (x - n / 2) ** 2 <= (d / 2) ** 2
        # a pixelated disc's area is its diameter's to a pixel's perimeter
        assert equivalent_diameter(disc) == pytest.approx(d, abs=0.6)
        assert equivalent_diameter(torch.zeros(4, 4, dtype=torch.bool)) == 0.0

    def test_follows_the_object_size_and_the_pair_mean(self):
        from torchrecon.surface.denoise import equivalent_diameter, object_window

        def disc(n, d):
            y, x = _grid(n, n)
            return (y - n / 2) ** 2 + (x - n / 2) ** 2 <= (d / 2) ** 2

        small, large = disc(128, 70.0), disc(256, 150.0)
        assert object_window([small], 0.1) == 7
        assert object_window([large], 0.1) == 15  # the window grows with the object's width
        # a pair: one window from the mean of the two views' diameters
        d = (equivalent_diameter(small) + equivalent_diameter(disc(128, 110.0))) / 2
        assert object_window([small, disc(128, 110.0)], 0.1) == 2 * round((0.1 * d - 1) / 2) + 1
        # bounded: a tiny object keeps the smallest window, a huge one the largest
        assert object_window([disc(64, 10.0)], 0.1, lo=5, hi=21) == 5
        assert object_window([large], 0.5, lo=5, hi=21) == 21
        with pytest.raises(ShapeError, match="frac"):
            object_window([small], 0.0)
        with pytest.raises(ShapeError, match="at least one mask"):
            object_window([], 0.1)


class TestAutoDenoiseWindow:
    def test_settings_accept_auto_and_refuse_other_words(self):
        from torchrecon.config import FormatError
        from torchrecon.surface.pnc import PNCConfig

        assert PNCConfig.from_dict({"denoise_window": "auto"}).denoise_window == "auto"
        assert PNCConfig.from_dict({"denoise_window": 9}).denoise_window == 9
        with pytest.raises((ShapeError, FormatError), match="denoise_window"):
            PNCConfig.from_dict({"denoise_window": "wide"})
        with pytest.raises(ShapeError, match="denoise_min, denoise_max"):
            PNCConfig(denoise_min=9, denoise_max=7)
        cfg = PNCConfig(denoise_window="auto")
        assert PNCConfig.from_dict(cfg.to_dict()) == cfg

    def test_window_for_a_pair(self, sphere32):
        from torchrecon.surface.denoise import equivalent_diameter
        from torchrecon.surface.pnc import PNCConfig

        _, _, _, views = sphere32
        masks = [v.valid for v in views]
        d = equivalent_diameter(masks[0])
        assert PNCConfig(denoise_window=7).denoise_window_for(masks) == 7  # an int as it is
        assert PNCConfig(denoise_window=0).denoise_window_for(masks) == 0
        frac = 9.0 / d  # the sphere's width times frac: 9 px
        cfg = PNCConfig(denoise_window="auto", denoise_frac=frac, denoise_min=3)
        assert cfg.denoise_window_for(masks) == 9

    def test_auto_equals_the_integer_window_it_chooses(self, sphere32):
        """``"auto"`` is the integer window it picks, bit for bit, and the result records it."""
        from torchrecon.surface.denoise import equivalent_diameter
        from torchrecon.surface.pnc import PNCConfig, reconstruct
        from torchrecon.surface.synthetic import view_correspondences

        rig, _, gts, views = sphere32
        gen = torch.Generator().manual_seed(1)
        noisy = [view_correspondences(g, rig, noise_px=0.5, generator=gen) for g in gts]
        noisy = [v.to(dtype=torch.float32) for v in noisy]
        d = equivalent_diameter(views[0].valid)
        base = dict(strides=(2, 1), iters=(4, 3), search_rounds=1, search_inner=3,
                    refine_levels=(), init_scales=())  # fmt: skip
        a = reconstruct(noisy, PNCConfig(**base, denoise_window=5))
        b = reconstruct(
            noisy, PNCConfig(**base, denoise_window="auto", denoise_frac=5.0 / d, denoise_min=3)
        )
        assert torch.equal(a.depth, b.depth) and a.ior == b.ior
        assert [c["denoise_window"] for c in b.counts] == [5, 5]
        assert all(c["denoise_noise_um"] > 300 for c in b.counts)  # 0.5 px: above the gate
        assert all("denoise_window" not in c for c in a.counts)


def test_fit_on_the_mask_box_equals_the_whole_image_fit(monkeypatch):
    """The fit runs on the mask's bounding box only: the same bits as on the whole image."""
    import torchrecon.surface.denoise as D

    g = torch.Generator().manual_seed(3)
    y, x = _grid(40, 48)
    f = torch.stack([torch.sin(x / 7.0), torch.cos(y / 9.0), x * y / 100.0], -1)
    f = f + 0.05 * torch.randn(f.shape, generator=g, dtype=torch.float64)
    m = ((y - 22) ** 2 / 120.0 + (x - 20) ** 2 / 200.0) <= 1.0  # off-centre, not touching
    m[20, 20] = False  # a hole inside
    got = local_polynomial_fit(f, m, window=7)
    monkeypatch.setattr(D, "_mask_box", lambda mask: None)
    want = local_polynomial_fit(f, m, window=7)
    assert torch.equal(got, want) and not torch.equal(got, f)
    empty = torch.zeros_like(m)
    assert torch.equal(local_polynomial_fit(f, empty, window=7), f)


class TestEdgeAdaptiveFit:
    def test_inner_radius_of_a_rectangle(self):
        from torchrecon.surface.denoise import inner_radius

        m = torch.zeros(12, 20, dtype=torch.bool)
        m[2:10, 3:18] = True  # rows 2..9, cols 3..17
        y, x = _grid(12, 20)
        want = torch.minimum(torch.minimum(y - 2, 9 - y), torch.minimum(x - 3, 17 - x))
        want = torch.where(m, want.clamp(max=3), torch.full_like(want, -1)).to(torch.int64)
        assert torch.equal(inner_radius(m, 3), want)
        full = torch.ones(5, 5, dtype=torch.bool)  # the image's border is an edge too
        assert int(inner_radius(full, 4)[2, 2]) == 2 and int(inner_radius(full, 4)[0, 3]) == 0

    def test_wide_inside_narrow_on_the_edge(self):
        from torchrecon.surface.denoise import edge_adaptive_fit, inner_radius

        g = torch.Generator().manual_seed(5)
        y, x = _grid(40, 40)
        f = torch.stack([torch.sin(x / 6.0), torch.cos(y / 8.0)], -1)
        f = f + 0.05 * torch.randn(f.shape, generator=g, dtype=torch.float64)
        m = (y - 20) ** 2 + (x - 20) ** 2 <= 17.0**2
        got = edge_adaptive_fit(f, m, 11, 5, gate=None)
        r = inner_radius(m, 5)
        for w in (5, 7, 9, 11):
            fit = local_polynomial_fit(f, m, w, gate=None)
            sel = (r == w // 2) if 5 < w < 11 else (r >= 5 if w == 11 else (r <= 2) & m)
            assert bool(sel.any()) and torch.equal(got[sel], fit[sel])
        assert torch.equal(got[~m], f[~m])
        assert torch.equal(edge_adaptive_fit(f, m, 7, 7), local_polynomial_fit(f, m, 7))
        # exact on a quadratic field whatever the window (as the fixed-window fit)
        q = torch.stack([1 + 0.3 * x - 0.2 * y + 0.01 * x * y, 0.02 * x * x - 0.03 * y * y], -1)
        torch.testing.assert_close(
            edge_adaptive_fit(q, m, 11, 5, gate=None)[m], q[m], atol=1e-9, rtol=0
        )
        with pytest.raises(ShapeError, match="edge_window"):
            edge_adaptive_fit(f, m, 11, 6)
        with pytest.raises(ShapeError, match="edge_window"):
            edge_adaptive_fit(f, m, 7, 9)

    def test_settings(self):
        from torchrecon.surface.pnc import PNCConfig

        assert PNCConfig().denoise_edge == 0
        with pytest.raises(ShapeError, match="denoise_edge"):
            PNCConfig(denoise_edge=6)


def test_cli_denoise_flag_and_summary_words():
    import argparse

    from torchrecon.cli.surface import _denoise_choice, _denoise_used
    from torchrecon.surface.pnc import PNCConfig

    assert _denoise_choice("auto") == "auto" and _denoise_choice("9") == 9
    for bad in ("-1", "wide", "7.5"):
        with pytest.raises(argparse.ArgumentTypeError, match="integer >= 0 or auto"):
            _denoise_choice(bad)
    counts = [{"denoise_window": 15}, {"denoise_window": 15}]
    assert _denoise_used(PNCConfig(denoise_window="auto"), counts) == "auto (15)"
    counts = [{"denoise_window": 7, "denoise_noise_um": 159}] * 2
    assert _denoise_used(PNCConfig(denoise_window="auto"), counts) == "auto (7, noise 0.16 mm)"
    assert _denoise_used(PNCConfig(denoise_window=7), [{}, {}]) == "7"
    assert _denoise_used(PNCConfig(denoise_window=0), [{}, {}]) == "off"


class TestNoiseGatedWindow:
    """The measured noise (``fit_noise``) and the window ``"auto"`` picks from size and noise."""

    def test_fit_noise_measures_the_added_noise(self):
        from torchrecon.surface.denoise import fit_noise

        g = torch.Generator().manual_seed(5)
        y, x = _grid(80, 90)
        m = ((y - 40) ** 2 + (x - 45) ** 2) <= 35.0**2
        clean = torch.stack([0.01 * x * x - 0.3 * y, 0.2 * x + 0.02 * x * y, 0 * x], -1)
        assert fit_noise(clean, m) < 1e-9  # a quadratic field: no residual
        s = 0.05
        noise = s * torch.randn(80, 90, 2, generator=g, dtype=torch.float64)
        noisy = clean + torch.cat([noise, torch.zeros(80, 90, 1, dtype=torch.float64)], -1)
        # noise on two channels: the residual vector's RMS is s sqrt(2), to the median's spread
        assert fit_noise(noisy, m) == pytest.approx(s * math.sqrt(2.0), rel=0.05)
        assert math.isnan(fit_noise(noisy, torch.zeros_like(m)))

    def test_window_from_size_and_noise(self):
        from torchrecon.surface.pnc import PNCConfig

        n = 256
        y, x = _grid(n, n)
        masks = [((y - n / 2) ** 2 + (x - n / 2) ** 2) <= 72.0**2] * 2  # 144 px across
        cfg = PNCConfig(denoise_window="auto", denoise_noise_min=3e-4)
        assert cfg.denoise_window_for(masks) == 15  # no noise given: the size alone
        assert cfg.denoise_window_for(masks, noise=5.5e-4) == 15  # noisy: the size's window
        assert cfg.denoise_window_for(masks, noise=2e-4) == 7  # quiet: the smallest window
        assert cfg.denoise_window_for(masks, noise=math.nan) == 7  # none measured
        off = PNCConfig(denoise_window="auto", denoise_noise_min=0.0)
        assert off.denoise_window_for(masks, noise=1e-9) == 15
        # an integer window is used as it is, whatever the noise
        assert PNCConfig(denoise_window=11).denoise_window_for(masks, noise=1e-9) == 11

    def test_measured_on_screen_points(self):
        """Clean and noisy (0.5 monitor px) correspondences of one object: the noisy ones get
        the size's window, the clean ones the smallest (the gap the default threshold sits in)."""
        from torchrecon.surface.pnc import PNCConfig
        from torchrecon.surface.synthetic import (
            SHAPES,
            SyntheticRig,
            trace_view,
            view_correspondences,
        )

        rig = SyntheticRig(width=96, height=96)
        g = trace_view(SHAPES["sphere"](), rig, 1.5, 0.0)
        gen = torch.Generator().manual_seed(2)
        clean = view_correspondences(g, rig).to(dtype=torch.float32)
        noisy = view_correspondences(g, rig, noise_px=0.5, generator=gen).to(dtype=torch.float32)
        cfg = PNCConfig(denoise_window="auto", denoise_frac=0.2)  # 54 px: 11 by the size
        m = [clean.valid]
        pitch = rig.width_m / rig.n_cols  # 0.5 px on both screen coordinates: 0.5 sqrt(2) px
        assert cfg.denoise_noise(m, [noisy.in_point]) == pytest.approx(
            0.5 * math.sqrt(2.0) * pitch, rel=0.15
        )
        assert cfg.denoise_noise(m, [clean.in_point]) < float(cfg.denoise_noise_min)
        assert cfg.denoise_window_for([noisy.valid], [noisy.in_point]) == 11
        assert cfg.denoise_window_for(m, [clean.in_point]) == 7
