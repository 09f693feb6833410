"""Image and matting metrics: known answers."""

from __future__ import annotations

import math

import pytest
import torch

from torchrecon.errors import ShapeError
from torchrecon.eval.image import natural_background, psnr, rmse
from torchrecon.eval.matting import composite_psnr, screen_point_error, support_recovery


class TestPSNR:
    def test_known_value(self):
        a = torch.zeros(4, 5, 3)
        b = torch.full((4, 5, 3), 0.1)
        assert psnr(a, b) == pytest.approx(20.0)
        assert rmse(a, b) == pytest.approx(0.1)
        assert psnr(a, a) == math.inf

    def test_mask(self):
        a = torch.zeros(2, 2, 1)
        b = a.clone()
        b[0, 0] = 1.0
        mask = torch.tensor([[False, True], [True, True]])
        assert psnr(a, b, mask) == math.inf
        assert composite_psnr(a, b, mask.float())["object"] == math.inf
        with pytest.raises(ShapeError, match="empty mask"):
            psnr(a, b, torch.zeros(2, 2, dtype=torch.bool))


class TestBackground:
    def test_deterministic_range_and_varied(self):
        a = natural_background(64, 48, seed=1)
        assert a.shape == (64, 48, 3)
        assert torch.equal(a, natural_background(64, 48, seed=1))
        assert not torch.equal(a, natural_background(64, 48, seed=2))
        assert float(a.min()) >= 0.05 - 1e-6 and float(a.max()) <= 0.95 + 1e-6
        assert float(a.std()) > 0.1


class TestScreenPointError:
    def test_known(self):
        p = torch.tensor([[0.0, 0.0], [3.0, 4.0], [1.0, 1.0]])
        t = torch.zeros(3, 2)
        out = screen_point_error(p, t, torch.tensor([True, True, False]))
        assert out["median"] == pytest.approx(2.5) and out["count"] == 2
        assert out["mean"] == pytest.approx(2.5)


class TestSupportRecovery:
    def test_exact_and_partial(self):
        idx = torch.tensor([[3, 4], [7, 0]])
        w = torch.tensor([[0.5, 0.5], [1.0, 0.0]])
        t_idx = torch.tensor([[4, 3, 3, 4], [7, 8, 7, 8]])
        t_w = torch.full((2, 4), 0.25)
        out = support_recovery(idx, w, t_idx, t_w, 10)
        assert out["precision"] == pytest.approx(1.0)
        assert out["recall"] == pytest.approx(0.75)  # second pixel found 1 of 2 lines
        assert out["exact"] == pytest.approx(0.5)
        assert out["l1"] == pytest.approx(0.5)  # |1 - 0.5| + |0 - 0.5| on the second pixel, / 2
