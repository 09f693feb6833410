"""Shared simulated ToF pairs for the tof tests (rendered once per session)."""

from __future__ import annotations

import pytest
import torch

from torchrecon.sim.tof import Table, ToFScene, dark_patch, drinking_glass, robot_views


@pytest.fixture(scope="session")
def glass_pair():
    """One drinking glass and one dark patch on a bright table, two views, with noise."""
    glass = drinking_glass((0.74, -0.05), radius=0.035, height=0.12)
    scene = ToFScene(table=Table(albedo=0.7), objects=[glass, dark_patch((0.68, 0.12))])
    T1, T2 = robot_views(target=(0.75, 0.0, 0.0), distance=0.62, height=0.5, lateral=0.25)
    f1, f2, P, g1, g2 = scene.render_pair(T1, T2, seed=3)
    return {"scene": scene, "T1": T1, "T2": T2, "f1": f1, "f2": f2, "P": P, "g1": g1, "g2": g2}


@pytest.fixture(scope="session")
def empty_pair():
    """A bare table: no candidates."""
    scene = ToFScene(table=Table(albedo=0.7), objects=[])
    T1, T2 = robot_views(lateral=0.2)
    f1, f2, P, _, _ = scene.render_pair(T1, T2, seed=1, supersample=1)
    return f1, f2, P


def down_camera(height: float = 0.6, dtype=torch.float64) -> torch.Tensor:
    """A camera looking straight down at the table point (0.75, 0, 0)."""
    from torchrecon.geometry.transforms import look_at

    eye = torch.tensor([0.75, 0.0, height], dtype=dtype)
    tgt = torch.tensor([0.75, 0.0, 0.0], dtype=dtype)
    return look_at(eye, tgt, up=torch.tensor([1.0, 0.0, 0.0], dtype=dtype))
