"""Wide footprints: box slots in the Matte (format version 2, the version-1 reader kept) and
the solver's window growth (dynamic group sparsity over boxes of adjacent lines)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from tests.matting.test_matte import random_matte
from torchrecon.errors import FormatError
from torchrecon.matting.matte import Matte
from torchrecon.matting.plan import make_plan
from torchrecon.matting.solvers import solve_greedy


def boxed(m: Matte, seed: int = 1) -> Matte:
    """``m`` with random slot lengths that stay on the monitor."""
    g = torch.Generator().manual_seed(seed)
    rl = 1 + torch.randint(0, 5, m.row_idx.shape, generator=g)
    cl = 1 + torch.randint(0, 4, m.col_idx.shape, generator=g)
    m.row_len = torch.minimum(rl, m.n_rows - m.row_idx)
    m.col_len = torch.minimum(cl, m.n_cols - m.col_idx)
    return m


def expanded(m: Matte) -> Matte:
    """The same transport with every box written out as single lines of weight w / L."""
    h, w, c, k = m.row_idx.shape
    lmax = int(max(m.row_len.max(), m.col_len.max()))
    j = torch.arange(lmax)

    def one(idx, wt, ln):
        i = (idx[..., None] + j).clamp(max=int(idx.max() + ln.max()))
        keep = j < ln[..., None]
        ww = torch.where(keep, (wt / ln)[..., None], torch.zeros(()))
        return torch.where(keep, i, torch.zeros_like(i)).reshape(h, w, c, -1), ww.reshape(
            h, w, c, -1
        )

    ri, rw = one(m.row_idx, m.row_w, m.row_len)
    ci, cw = one(m.col_idx, m.col_w, m.col_len)
    return Matte(m.F, m.rho, ri, rw, ci, cw, m.valid, m.flags, m.residual, m.n_rows, m.n_cols)


class TestBoxSlots:
    def test_composite_equals_the_expanded_lines(self):
        m = boxed(random_matte(k=3), seed=2)
        bg = torch.rand(16, 12, 3, generator=torch.Generator().manual_seed(3))
        assert m.wide
        torch.testing.assert_close(m.composite(bg), expanded(m).composite(bg), atol=1e-6, rtol=0)
        torch.testing.assert_close(
            m.screen_points(), expanded(m).screen_points(), atol=1e-5, rtol=0
        )

    def test_version_2_round_trip_and_version_1_when_narrow(self, tmp_path):
        m = boxed(random_matte())
        back = Matte.load(m.save(tmp_path / "wide.npz"))
        header = json.loads(bytes(np.load(tmp_path / "wide.npz")["header"]).decode())
        assert header["version"] == 2
        for name in ("row_idx", "row_w", "col_idx", "col_w", "row_len", "col_len"):
            assert torch.equal(getattr(back, name), getattr(m, name)), name
        narrow = random_matte()
        narrow.save(tmp_path / "narrow.npz")
        header = json.loads(bytes(np.load(tmp_path / "narrow.npz")["header"]).decode())
        assert header["version"] == 1 and "row_len" not in np.load(tmp_path / "narrow.npz").files
        back = Matte.load(tmp_path / "narrow.npz")  # the version-1 reader: one line per slot
        assert back.row_len is None and not back.wide
        assert torch.equal(back.lengths("row"), torch.ones_like(back.row_idx))

    def test_bad_lengths_are_named(self, tmp_path):
        m = boxed(random_matte())
        path = m.save(tmp_path / "m.npz")
        data = dict(np.load(path))
        data["row_len"] = data["row_len"] * 0
        np.savez(tmp_path / "zero.npz", **data)
        with pytest.raises(FormatError, match="row_len: expected slots of >= 1 line"):
            Matte.load(tmp_path / "zero.npz")
        data.pop("row_len")
        np.savez(tmp_path / "missing.npz", **data)
        with pytest.raises(FormatError, match="missing arrays"):
            Matte.load(tmp_path / "missing.npz")


def bump_signals(code, omega, starts, widths, seed=0):  # noqa: D103
    """``z = A w`` of pixels whose light is a smooth bump over ``widths`` adjacent lines."""
    g = torch.Generator().manual_seed(seed)
    w = torch.zeros(len(starts), code.n, dtype=torch.float64)
    for i, (s, L) in enumerate(zip(starts, widths)):
        x = torch.linspace(0.2, 1.0, L, dtype=torch.float64)
        w[i, s : s + L] = x * (1.2 - x) + 0.05 * torch.rand(L, generator=g, dtype=torch.float64)
    w = w / w.sum(-1, keepdim=True)
    return w @ code.atoms(omega, torch.float64).T, w


class TestWindowGrowth:
    def test_wide_bumps_are_explained_better(self):
        """Pixels lit by 24- to 40-line bumps among single-line pixels (120 images, 256 lines,
        4 phase regions): box seeding and window growth lower every wide pixel's residual
        below the fixed 5-line windows', and leave the narrow pixels' answer alone. (Not to
        the noise: the windows are not always placed on the bump; docs/matting.md.)"""
        plan = make_plan(256, 256, 120, regions=4, seed=1)
        code, om = plan.row, plan.omega_row
        g = torch.Generator().manual_seed(0)
        n_narrow, wide = 40, [(30, 24), (100, 32), (170, 40), (60, 28)]
        starts = [int(s) for s in torch.randint(0, 250, (n_narrow,), generator=g)]
        z_n, _ = bump_signals(code, om, starts, [1] * n_narrow)
        z_w, _ = bump_signals(code, om, [s for s, _ in wide], [L for _, L in wide])
        noise = 0.01 * torch.randn(n_narrow + len(wide), om.numel(), generator=g)
        z = (torch.cat([z_n, z_w]) + noise.double()).float()
        fixed = solve_greedy(z, code, om, max_width=1)
        grown = solve_greedy(z, code, om, max_width=64, slots=8)
        tail = slice(n_narrow, None)
        # reached: residual RMS of the wide pixels fixed 0.063-0.086, grown 0.030-0.074
        # (mean ratio 0.62); the noise is 0.01
        assert bool((grown.residual[tail] < fixed.residual[tail]).all())
        assert float((grown.residual[tail] / fixed.residual[tail]).mean()) < 0.8
        assert bool((grown.length[tail] > 1).any())
        assert fixed.length is not None and bool((fixed.length == 1).all())
        # the narrow pixels keep single lines and their answer
        assert torch.equal(grown.index[:n_narrow, 0], fixed.index[:n_narrow, 0])
        assert bool((grown.length[:n_narrow, 0] == 1).all())
        torch.testing.assert_close(grown.residual[:n_narrow], fixed.residual[:n_narrow])
