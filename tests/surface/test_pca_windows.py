"""The PCA windows found once per level (select + gather, torchrecon.geometry.normals): the
energies, their gradients and a whole schedule are the same bits as with the windows found at
every evaluation (float32, the benchmark's dtype, and float64)."""

from __future__ import annotations

import pytest
import torch

from tests.surface.conftest import truth_depths
from torchrecon.surface import packed, pnc
from torchrecon.surface.pnc import PNCConfig, PNCLevel, reconstruct


def _searched(monkeypatch):
    """Make the two-view energy find its windows at every evaluation (the path before)."""
    monkeypatch.setattr(PNCLevel, "pca_windows", lambda self, sup, window: (None, None))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_two_view_energy_same_bits(sphere32, monkeypatch, dtype):
    _, _, gts, views = sphere32
    views = [v.to(dtype=dtype) for v in views]
    D = truth_depths(gts, views) + 1e-3 * torch.randn(
        2, 32, 32, generator=torch.Generator().manual_seed(0), dtype=dtype
    )
    ior = torch.tensor(1.48, dtype=dtype)

    def run():
        lv = PNCLevel.build(views, D.median(), 9)
        Dk = D.clone().requires_grad_(True)
        E, t = pnc.coupled_energy(Dk, ior, lv, 1e-5)
        (g,) = torch.autograd.grad(E, Dk)
        return E.detach(), g, t.ok_front, t.ok_back, lv

    E1, g1, f1, b1, lv = run()
    sel, gat = lv.pca_windows(torch.stack([c.valid for c in lv.corr]), 3)
    assert sel.shape[0] > 100 and gat.shape == (9 * sel.shape[0],)
    with monkeypatch.context() as m:
        _searched(m)
        E0, g0, f0, b0, _ = run()
    assert torch.equal(E1, E0) and torch.equal(g1, g0)
    assert torch.equal(f1, f0) and torch.equal(b1, b0)


def test_windows_kept_per_level_and_found_again_for_other_masks(sphere32, ellipsoid32):
    views_s, views_e = sphere32[3], ellipsoid32[3]
    lv = PNCLevel.build(views_s, 1.0, 9)
    sup = torch.stack([c.valid for c in lv.corr])
    a = lv.pca_windows(sup, 3)
    assert lv.pca_windows(sup, 3)[0] is a[0]  # found once
    b = lv.pca_windows(sup, 5)  # another window: found again
    assert b[0] is not a[0] and b[1].shape[0] == 25 * b[0].shape[0]
    other = lv.replace(corr=list(views_e))  # other masks: found again
    sup_e = torch.stack([c.valid for c in other.corr])
    c = other.pca_windows(sup_e, 3)
    expect = pnc.grid_window_select(sup_e, 3, 9)
    assert torch.equal(c[0], expect) and not torch.equal(c[0], a[0])


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_packed_energy_same_bits(sphere32, ellipsoid32, dtype):
    pairs = [[v.to(dtype=dtype) for v in p[3]] for p in (sphere32, ellipsoid32)]
    levels, Ds = [], []
    for vs in pairs:
        D, _ = pnc.initial_depths(vs)
        levels.append(PNCLevel.build(vs, D.median(), 9))
        Ds.append(D)
    D = torch.stack(Ds)
    iors = torch.tensor([1.47, 1.52], dtype=dtype)

    def run(fixed: bool):
        plv = packed.PackedLevel.from_levels(levels)
        if fixed:
            plv.fix_select(3)
            assert plv.pca_gather.shape == (9 * plv.pca_select.shape[0],)
        Dk = D.clone().requires_grad_(True)
        E, parts = packed.packed_energy(Dk, iors, plv, 1e-5)
        (g,) = torch.autograd.grad(E.sum(), Dk)
        return E.detach(), g, parts["ok_front"], parts["ok_back"]

    for a, b in zip(run(True), run(False), strict=True):
        assert torch.equal(a, b)


def test_schedule_same_bits(sphere32, monkeypatch):
    """A short default-shaped schedule (float32): the same depths and index to the last bit."""
    views = [v.to(dtype=torch.float32) for v in sphere32[3]]
    cfg = PNCConfig(
        strides=(2, 1), iters=(6, 4), search_rounds=1, search_inner=4, refine_inner=3,
        denoise_window=0, ior_init=1.45, init_scales=(0.6, 1.0),
    )  # fmt: skip
    r1 = reconstruct(views, cfg)
    with monkeypatch.context() as m:
        _searched(m)
        m.setattr(packed.PackedLevel, "fix_select", lambda self, window: None)
        r0 = reconstruct(views, cfg)
    assert float(r1.ior) == float(r0.ior)
    assert torch.equal(r1.depth, r0.depth)
