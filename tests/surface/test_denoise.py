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
