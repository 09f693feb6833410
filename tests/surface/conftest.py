"""Shared small synthetic scenes for the surface tests (cached per session: tracing is cheap
but not free on shared cores)."""

from __future__ import annotations

import math

import pytest
import torch

from torchrecon.surface.synthetic import SHAPES, SyntheticRig, trace_view, view_correspondences


def make_scene(shape: str = "sphere", size: int = 32, ior: float = 1.5):
    rig = SyntheticRig(width=size, height=size)
    sh = SHAPES[shape]()
    gts = [trace_view(sh, rig, ior, a) for a in (0.0, math.pi)]
    return rig, sh, gts


@pytest.fixture(scope="session")
def sphere32():
    rig, sh, gts = make_scene("sphere", 32)
    views = [view_correspondences(g, rig) for g in gts]
    return rig, sh, gts, views


@pytest.fixture(scope="session")
def ellipsoid32():
    rig, sh, gts = make_scene("ellipsoid", 32)
    views = [view_correspondences(g, rig) for g in gts]
    return rig, sh, gts, views


def truth_depths(gts, views) -> torch.Tensor:
    """(2, H, W) true depths inside, the answer-free initial depths outside the object."""
    from torchrecon.surface.pnc import initial_depths

    D0, _ = initial_depths(views)
    Dt = torch.stack([g.depth for g in gts]).to(D0)
    return torch.where(Dt > 0, Dt, D0)
