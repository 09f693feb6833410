"""tools/surface_shift_profile.py: the PNC energy at the true surfaces moved along the common
offset. Exact input has its lowest energy at the truth; the thin lens with 0.5 px of noise
(denoised by the default 7 x 7 fit) has it 8 cm towards the cameras (docs/surface.md, "The
noisy thin lens")."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from tests.tool_loading import load_tool
from torchrecon.surface.pnc import PNCConfig

ROOT = Path(__file__).resolve().parents[2]


def _tool():
    return load_tool("surface_shift_profile")


def test_radial_position_of_a_disc():
    yy, xx = torch.meshgrid(torch.arange(21.0), torch.arange(21.0), indexing="ij")
    disc = ((yy - 10) ** 2 + (xx - 10) ** 2) <= 100
    r = _tool().radial_position(torch.stack([disc, disc]))
    assert r.shape == (2, 21, 21)
    assert float(r[0, 10, 10]) == 0.0
    assert float(r[1, 10, 20]) == pytest.approx(1.0)
    assert float(r[0, 10, 15]) == pytest.approx(0.5)


@pytest.mark.parametrize(
    ("shape", "noise", "window", "lowest"),
    [("sphere", 0.0, 0, 0.0), ("lens", 0.0, 0, 0.0), ("lens", 0.5, 7, -0.08)],
)
def test_lowest_offset(shape, noise, window, lowest):
    r = _tool().shift_profile(
        shape, 64, noise, window, PNCConfig(), 0, (-0.08, -0.02, -0.004, 0.0, 0.004), (1.0,)
    )
    prof = r["profile"]["1.0"]
    assert float(r["lowest_offset"]["1.0"]) == lowest
    if lowest == 0.0:
        # the truth's residual is at float rounding (1e-6 at 64 px), the neighbours' far above
        assert prof["0.0"] < 1e-5 and min(prof["-0.004"], prof["0.004"]) > 10 * prof["0.0"]
    else:
        # the noisy truth scores ten times the thick solution's energy
        assert prof["0.0"] > 10 * prof["-0.08"]
