"""The compiled energy (``PNCConfig.compile``): the fixed-window PCA path it needs gives the same
normals bit for bit, the compiled energy and gradient equal the eager ones (float64, to
rounding), and a compiler failure falls back to the eager energy with one warning."""

from __future__ import annotations

import dataclasses
import shutil
import warnings

import pytest
import torch

from tests.geometry.test_normals import _bumpy_grid as bumpy_grid
from torchrecon.geometry.normals import grid_window_select, pca_normals_grid
from torchrecon.surface import packed, pnc
from torchrecon.surface.pnc import PNCConfig, PNCLevel

HAS_CXX = any(shutil.which(c) for c in ("g++", "c++", "clang++"))
needs_cxx = pytest.mark.skipif(
    not HAS_CXX, reason="no C++ compiler on PATH: torch.compile (inductor, CPU) cannot build"
)

CFG = PNCConfig(
    strides=(2, 1), iters=(6, 4), search_rounds=1, search_inner=4, refine_inner=3,
    denoise_window=0, ior_init=1.45, init_scales=(),
)  # fmt: skip


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("nan", [False, True])
def test_fixed_window_selection_gives_the_same_normals(dtype, nan):
    pts, valid = bumpy_grid(dtype, nan)
    vp = torch.tensor([[0.5, 0.5, -3.0], [0.6, 0.4, -3.0]], dtype=dtype)
    n0, ok0 = pca_normals_grid(pts, valid, viewpoint=vp, min_valid=6)
    sel = grid_window_select(valid, 3, 6)
    n1, ok1 = pca_normals_grid(pts, valid, viewpoint=vp, min_valid=6, select=sel)
    assert torch.equal(ok0, ok1)
    assert torch.equal(n0, n1)
    assert int(ok0.sum()) > 50  # the test sees normals


def _packed_problem(views, B: int = 2):
    D, rad = pnc.initial_depths(views)
    lv = PNCLevel.build(views, D.median(), 9)
    plv = packed.PackedLevel.from_levels([lv] * B)
    D0 = torch.stack([D] * B)
    return D0, torch.full((B,), float(rad), dtype=D.dtype), plv


def test_compile_failure_falls_back_with_one_warning(sphere32, monkeypatch):
    views = sphere32[3]

    def broken(*a, **k):
        raise RuntimeError("no compiler here\nsecond line")

    monkeypatch.setattr(packed, "_COMPILED", {"fn": broken})
    cfg = dataclasses.replace(CFG, compile=True)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        res = pnc.reconstruct(views, cfg)
    msgs = [str(x.message) for x in w if issubclass(x.category, RuntimeWarning)]
    assert len(msgs) == 1 and "running it eagerly" in msgs[0] and "\n" not in msgs[0]
    assert packed._COMPILED.get("failed") is True
    # the eager packed schedule of the same pair, bit for bit
    ref = packed.reconstruct_packed([views], dataclasses.replace(CFG, compile=False))[0]
    assert float(res.ior) == float(ref.ior)
    assert torch.equal(res.depth, ref.depth)


@needs_cxx
@pytest.mark.slow
def test_compiled_energy_and_gradient_equal_eager(sphere32):
    """float64, 32 px, warm ray-cast starts and frozen masks (the Adam steps' case)."""
    views = sphere32[3]
    D0, rad, plv = _packed_problem(views)
    xs = [
        (1e-3 * torch.randn(2, 2, 32, 32, dtype=D0.dtype, generator=torch.Generator().manual_seed(1)))
        .requires_grad_(True),
        torch.zeros(2, 2, 17, 17, dtype=D0.dtype, requires_grad=True),
    ]  # fmt: skip
    raw = torch.tensor([-0.7, -0.69], dtype=D0.dtype)
    c = CFG
    args = (c.smooth_weight, c.smooth_order, c.window, c.newton_iters)
    plv.fix_select(c.window)
    with torch.no_grad():
        _, t = packed._energy_core(xs, D0, rad.reshape(-1, 1, 1, 1), raw, plv, *args)
    plv.fixed = (t["ok_front"].clone(), t["ok_back"].clone())
    plv.n_fixed = t["ok_front"].sum(1) + t["ok_back"].sum(1)
    cache = list(plv.t_cache)

    def run(fn):
        plv.t_cache = list(cache)
        E, parts = fn(xs, D0, rad.reshape(-1, 1, 1, 1), raw, plv, *args)
        g = torch.autograd.grad(E.sum(), xs)
        return E.detach(), g, parts

    E0, g0, p0 = run(packed._energy_core)
    fn = torch.compile(packed._energy_core, dynamic=False)
    E1, g1, p1 = run(fn)
    assert torch.allclose(E1, E0, rtol=1e-10, atol=0)
    assert torch.equal(p1["n_terms"], p0["n_terms"])
    for a, b in zip(g1, g0, strict=True):
        assert torch.allclose(a, b, rtol=1e-8, atol=1e-10 * float(b.abs().max()))
