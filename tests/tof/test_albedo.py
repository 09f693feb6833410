"""The table's albedo under the camera's own light (torchrecon.tof.albedo)."""

from __future__ import annotations

import math

import pytest
import torch

from torchrecon.tof.albedo import albedo_ratio, table_albedo


def _floor_view(H: int = 48, W: int = 64, h: float = 0.5, rho: float = 0.3, dtype=torch.float64):
    """A camera looking along +z with a floor ``h`` below it (``y = h``, the normal toward the
    camera ``(0, -1, 0)``): the amplitude ``rho cos / s^2`` of every pixel whose ray meets the
    floor, computed from the ray's own intersection (NaN above the horizon)."""
    K = torch.tensor([[50.0, 0, W / 2 - 0.5], [0, 50.0, 10.0], [0, 0, 1]], dtype=torch.float64)
    v, u = torch.meshgrid(
        torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij"
    )
    x, y = (u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1]
    norm = torch.sqrt(x**2 + y**2 + 1)
    t = h / y  # X = t (x, y, 1) meets y = h
    s = t * norm
    cos = y / norm
    amp = torch.where(y > 0, rho * cos / s**2, torch.zeros_like(s)).to(dtype)
    normal = torch.tensor([0.0, -1.0, 0.0], dtype=torch.float64)
    return amp, K, normal, torch.tensor(h, dtype=torch.float64), y > 0


def test_table_albedo_removes_the_falloff_of_a_plane_in_closed_form():
    amp, K, n, d, meets = _floor_view(rho=0.3)
    alb = table_albedo(amp, K, n, d)
    assert alb.shape == amp.shape and alb.dtype == amp.dtype
    # every pixel whose ray meets the floor gives its albedo back, whatever its range
    torch.testing.assert_close(alb[meets], torch.full_like(alb[meets], 0.3), rtol=1e-9, atol=0)
    # the raw amplitude falls by more than 10x over the image: the falloff is what is removed
    a = amp[meets]
    assert float(a.max() / a[a > 0].min()) > 10
    # rays that do not meet the plane in front of the camera have no table albedo
    assert bool(torch.isnan(alb[~meets & (torch.arange(48)[:, None] < 10)]).all())


def test_table_albedo_keeps_the_amplitude_dtype():
    amp, K, n, d, meets = _floor_view(dtype=torch.float32)
    alb = table_albedo(amp, K, n.float(), float(d))
    assert alb.dtype == torch.float32
    torch.testing.assert_close(alb[meets], torch.full_like(alb[meets], 0.3), rtol=1e-5, atol=0)


def test_albedo_ratio_of_a_glass_shadow_and_of_the_table_itself():
    """A patch seen through a glass's two walls (0.96^8 of the table's light) against the
    table around it, and the same patch without the glass (the table, dark only by the
    falloff): ratio 0.72 and 1."""
    amp, K, n, d, meets = _floor_view(rho=0.3)
    region = torch.zeros_like(meets)
    region[30:38, 20:30] = True
    support = meets & ~region
    shadow = torch.where(region, amp * 0.96**8, amp)
    r_shadow = albedo_ratio(table_albedo(shadow, K, n, d), region, support)
    r_table = albedo_ratio(table_albedo(amp, K, n, d), region, support)
    assert r_shadow == pytest.approx(0.96**8, rel=1e-9)
    assert r_table == pytest.approx(1.0, rel=1e-9)
    # the raw amplitude's ratio says neither (the falloff across the ring)
    raw = albedo_ratio(amp, region, support)
    assert abs(raw - 1.0) > 0.01


def test_albedo_ratio_needs_pixels_around_the_region():
    amp, K, n, d, meets = _floor_view()
    alb = table_albedo(amp, K, n, d)
    region = torch.zeros_like(meets)
    region[30:38, 20:30] = True
    assert math.isnan(albedo_ratio(alb, region, torch.zeros_like(meets)))
    assert math.isnan(albedo_ratio(alb, torch.zeros_like(meets), meets))
