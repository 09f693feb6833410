"""The benchmark's fragile shapes: a ball with a concave dent and a thin biconvex lens, traced
where their closed forms say."""

from __future__ import annotations

import math

import pytest
import torch

from torchrecon.surface.synthetic import SHAPES, SyntheticRig, trace_view


def _centre_depth(g):
    H, W = g.depth.shape
    return float(g.depth[H // 2 - 1 : H // 2 + 1, W // 2 - 1 : W // 2 + 1].mean())


@pytest.mark.parametrize(
    ("name", "front", "back"),
    [("dented", 0.6 - 0.05, 0.6 - (0.05 - 0.015)), ("lens", 0.6 - 0.008, 0.6 - 0.008)],
)
def test_centre_depths_and_concavity(name, front, back):
    rig = SyntheticRig(width=48, height=48)  # camera 0.6 m from the axis, even size: the
    # axis projects between the four central pixels
    g0, g1 = (trace_view(SHAPES[name](), rig, 1.5, a) for a in (0.0, math.pi))
    # the four central pixels' rays are 0.7 px off the axis: depths within the surfaces' sag
    assert _centre_depth(g0) == pytest.approx(front, abs=2e-4)
    assert _centre_depth(g1) == pytest.approx(back, abs=2e-4)
    assert int(g0.valid.sum()) > 400 and int(g1.valid.sum()) > 400
    if name == "dented":  # the back view sees the dent: deeper at the centre than around it
        H, W = g1.depth.shape
        ring = g1.depth[H // 2, W // 2 + 6]
        assert float(ring) < _centre_depth(g1)
    else:  # a thin lens: every pixel of its silhouette passes (no total internal reflection)
        assert torch.equal(g0.valid, g0.object_mask)
