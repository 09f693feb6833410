"""The pairs' outside-the-hull filter: the true surface lies within its margin of the hull."""

from __future__ import annotations

import pytest
import torch

from torchrecon.fullmodel import simulate_turntable, turntable_scene_path
from torchrecon.fullmodel.hull import visual_hull
from torchrecon.fullmodel.mesh import hull_signed_distance, sample_volume
from torchrecon.fullmodel.pairs import PairSettings
from torchrecon.fullmodel.pipeline import auto_grid


@pytest.mark.parametrize("name", ["ring", "figurine"])
def test_true_surface_lies_within_the_pairs_hull_margin(name):
    # the hull contains the object: on the voxels' signed distance (a staircase) the true
    # surface lies less than about a voxel outside, so the default margin keeps the true points;
    # the surface stage's points on these shapes lie 0.8-2 voxels outside (docs/fullmodel.md)
    sim = simulate_turntable(str(turntable_scene_path(name)), n_views=12, size=32)
    v = sim.views
    grid = auto_grid(v, 32)
    hull = visual_hull(v.silhouettes, v.K.double(), v.T_world_cam.double(), grid, min_views=3)
    sd = hull_signed_distance(hull)
    q, face = sim.mesh.sample(4000, return_index=True, seed=0)
    p = torch.as_tensor(q, dtype=torch.float64)
    out = sample_volume(sd, grid, p) / grid.voxel_size
    margin = PairSettings().hull_margin
    # (at this coarse size the silhouettes' pixels reach a little past a voxel: a few points)
    assert float((out > margin).float().mean()) <= 0.01  # measured 0.4 % (figurine)
    assert float(out.max()) <= 1.25 * margin
    # and the check can fail: the surface moved outward by two voxels is outside the margin
    n = torch.as_tensor(sim.mesh.face_normals[face])
    moved = sample_volume(sd, grid, p + 2 * grid.voxel_size * n) / grid.voxel_size
    assert float((moved > margin).float().mean()) > 0.5
