"""The segment-weighted PNC residual (``PNCConfig.segment_weight``, :func:`segment_weighted`):
its closed form and gradient, off by default (the same bits), the packed energy equal to the
coupled one with it, and what it is for: on the noisy thin lens the plain residual's lowest
point along the common offset is 8 cm off the truth, the weighted one's within 4 mm."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from tests.tool_loading import load_tool
from torchrecon.errors import FormatError
from torchrecon.surface import packed, pnc
from torchrecon.surface.pnc import PNCConfig, PNCLevel, segment_weighted
from torchrecon.surface.synthetic import SHAPES, SyntheticRig, trace_view, view_correspondences

ROOT = Path(__file__).resolve().parents[2]


def _tool():
    return load_tool("surface_shift_profile")


def test_closed_form_and_off():
    e = torch.tensor([1e-4, 2e-3, 0.5], dtype=torch.float64)
    s = torch.tensor([0.01, 0.02, 0.005], dtype=torch.float64)
    out = segment_weighted(e, s, 0.02)
    assert torch.allclose(out, e * torch.tensor([0.25, 1.0, 0.0625], dtype=torch.float64))
    assert segment_weighted(e, s, 0.0) is e  # off: the residuals themselves
    # a per-problem length broadcasts (B, 1) against (B, N)
    L = torch.tensor([[0.01], [0.02]], dtype=torch.float64)
    out2 = segment_weighted(e.expand(2, 3), s.expand(2, 3), L)
    assert torch.allclose(out2[1], out) and torch.allclose(out2[0], 4 * out)


def test_gradcheck():
    g = torch.Generator().manual_seed(0)
    e = torch.rand(6, generator=g, dtype=torch.float64).requires_grad_(True)
    s = (0.01 + 0.02 * torch.rand(6, generator=g, dtype=torch.float64)).requires_grad_(True)
    L = torch.tensor(0.015, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(segment_weighted, (e, s, L))


def test_setting_bounds():
    assert PNCConfig().segment_weight == 0.0
    with pytest.raises(FormatError, match="segment_weight"):
        PNCConfig(segment_weight=-1.0)


def _lens_level(size: int, seg_ref: float):
    rig = SyntheticRig(width=size, height=size)
    gts = [trace_view(SHAPES["lens"](), rig, 1.5, a) for a in (0.0, math.pi)]
    gen = torch.Generator().manual_seed(0)
    views = [view_correspondences(g, rig, noise_px=0.5, generator=gen) for g in gts]
    views = [v.to(dtype=torch.float64) for v in views]
    d_true = torch.stack([g.depth for g in gts])
    v_true = torch.stack([g.valid for g in gts])
    lv = PNCLevel.build(views, d_true[v_true].median(), 9, seg_ref=seg_ref)
    d0, _ = pnc.initial_depths(views)
    return lv, torch.where(v_true, d_true, d0)


def test_packed_energy_equals_coupled():
    # the packed path weights its residuals as the coupled one does (per problem's length)
    lv, D = _lens_level(32, 0.02)
    plain, _ = _lens_level(32, 0.0)
    n = torch.tensor(1.5, dtype=torch.float64)
    with torch.no_grad():
        E_c, t = pnc.coupled_energy(D, n, lv, 1e-5)
        E_p, _ = packed.packed_energy(D[None], n[None], packed.PackedLevel.from_levels([lv]), 1e-5)
        E_0, t0 = pnc.coupled_energy(D, n, plain, 1e-5)
        both = packed.PackedLevel.from_levels([lv, plain])
        E_b, _ = packed.packed_energy(torch.stack([D, D]), torch.stack([n, n]), both, 1e-5)
    assert float(E_p[0]) == pytest.approx(float(E_c), rel=1e-9)
    assert float(E_b[0]) == pytest.approx(float(E_c), rel=1e-9)
    assert float(E_b[1]) == pytest.approx(float(E_0), rel=1e-9)
    # and the weighted residuals are the plain ones times (segment / L)^2
    seg = (t.back - t.front).norm(dim=-1)
    ok = t.ok_front & t0.ok_front
    w = (seg / 0.02).square()
    assert torch.allclose(t.e_front[ok], t0.e_front[ok] * w[ok], rtol=1e-9, atol=1e-15)


def test_noisy_lens_lowest_offset_near_the_truth():
    tool = _tool()
    offs = (-0.08, -0.02, -0.005, -0.002, 0.0, 0.002, 0.004)
    plain = tool.shift_profile("lens", 64, 0.5, 7, PNCConfig(), 0, offs, (1.0,))
    weighted = tool.shift_profile(
        "lens", 64, 0.5, 7, PNCConfig(segment_weight=0.5), 0, offs, (1.0,)
    )
    assert float(plain["lowest_offset"]["1.0"]) == -0.08
    # within 4 mm, on the thin side (64 px: +4 mm; 128 px: +2 mm): the incident direction's own
    # noise, which enters the back normal whatever the segment, is weighted down with it
    low = float(weighted["lowest_offset"]["1.0"])
    assert -0.002 <= low <= 0.004
    prof = weighted["profile"]["1.0"]
    assert prof["-0.08"] > 10 * prof["0.0"]


def test_preset_is_quick64r1_with_the_weight():
    """configs/surface/quick64r1seg.yaml: quick64r1.yaml with segment_weight 0.4, nothing else."""
    root = ROOT / "configs" / "surface"
    cfg = PNCConfig.from_yaml(root / "quick64r1seg.yaml")
    ref = PNCConfig.from_yaml(root / "quick64r1.yaml")
    diff = {k for k, v in cfg.to_dict().items() if ref.to_dict()[k] != v}
    assert diff == {"segment_weight"} and cfg.segment_weight == 0.4


def test_preset_with_the_cap_is_quick64r1c_with_the_weight():
    """configs/surface/quick64r1cseg.yaml: quick64r1c.yaml with segment_weight 0.4, nothing
    else (and quick64r1seg.yaml with the 128 px cap)."""
    root = ROOT / "configs" / "surface"
    cfg = PNCConfig.from_yaml(root / "quick64r1cseg.yaml").to_dict()
    cap = PNCConfig.from_yaml(root / "quick64r1c.yaml").to_dict()
    seg = PNCConfig.from_yaml(root / "quick64r1seg.yaml").to_dict()
    assert {k for k, v in cfg.items() if cap[k] != v} == {"segment_weight"}
    assert {k for k, v in cfg.items() if seg[k] != v} == {"converged_steps_later"}
