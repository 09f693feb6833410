"""Pair selection, the final mesh (watertight, near the truth), its files and previews."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchrecon.errors import TorchreconError
from torchrecon.fullmodel import VoxelGrid, visual_hull
from torchrecon.fullmodel.mesh import (
    MeshSettings,
    export_mesh,
    final_mesh,
    hull_signed_distance,
    preview_images,
    sample_volume,
)
from torchrecon.fullmodel.pairs import select_pairs


def test_select_pairs_matches_opposite_angles():
    angles = [2 * math.pi * k / 24 for k in range(24)]
    pairs = select_pairs(angles)
    assert len(pairs) == 12
    for a, b in pairs:
        d = (angles[b] - angles[a]) % (2 * math.pi)
        assert abs(d - math.pi) < 1e-9
    # each view in one pair at most
    flat = [v for p in pairs for v in p]
    assert len(set(flat)) == len(flat)
    # four of them, spread evenly over the front angles
    four = select_pairs(angles, n_pairs=4)
    fronts = sorted(angles[a] for a, _ in four)
    gaps = np.diff(fronts)
    assert len(four) == 4 and np.allclose(gaps, gaps[0])


def test_select_pairs_tolerance_and_missing_views():
    deg = math.radians
    angles = [0.0, deg(180.6), deg(90.0), deg(272.0), None, deg(30.0)]
    assert select_pairs(angles, tol_deg=1.0) == [(0, 1)]
    assert select_pairs(angles, tol_deg=2.5) == [(0, 1), (2, 3)]
    assert select_pairs([0.0, None, math.pi]) == [(0, 2)]
    assert select_pairs([0.0, deg(90)]) == []


def _sphere_hull(R=0.05):
    from torchrecon.geometry.cameras import PinholeCamera

    V = 12
    a = torch.arange(V, dtype=torch.float64) * 2 * math.pi / V
    el = torch.where(torch.arange(V) % 2 == 0, 0.4, -0.4).to(torch.float64)
    eye = 0.3 * torch.stack(
        [torch.cos(a) * torch.cos(el), torch.sin(a) * torch.cos(el), torch.sin(el)], -1
    )
    cams = PinholeCamera.looking_at(eye, torch.zeros_like(eye), 64, 64, math.radians(30.0))
    o, d = cams.pixel_rays()
    o, d = o[..., 0, :], d[..., 0, :]
    b = (o * d).sum(-1)
    sil = b * b - ((o * o).sum(-1) - R * R) > 0
    grid = VoxelGrid.from_bounds((-0.07,) * 3, (0.07,) * 3, 48)
    return visual_hull(sil, cams.K, cams.T_world_cam, grid)


@pytest.fixture(scope="module")
def sphere_points():
    import trimesh

    R = 0.05
    ico = trimesh.creation.icosphere(subdivisions=4, radius=R)
    p = torch.tensor(ico.vertices)
    return R, p, p / p.norm(dim=-1, keepdim=True), _sphere_hull(R)


def test_hull_signed_distance(sphere_points):
    R, _, _, hull = sphere_points
    sd = hull_signed_distance(hull)
    pts = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 0.065]], dtype=torch.float64)
    v = sample_volume(sd, hull.grid, pts)
    # the centre lies a radius inside the hull, to within two voxels (the carve's quantisation),
    # the point above it outside; the sign agrees with the hull's voxels everywhere
    vox = hull.grid.voxel_size
    assert abs(float(v[0]) + R) < 2 * vox
    assert float(v[1]) > 0
    assert bool(((sd < 0) == hull.mask).all())


@pytest.mark.parametrize("method", ["implicit", pytest.param("poisson", marks=pytest.mark.slow)])
def test_final_mesh_is_watertight_and_near_the_points(sphere_points, method):
    if method == "poisson":
        pytest.importorskip(
            "pymeshlab", reason="screened Poisson needs pymeshlab (torchrecon[mesh])"
        )
    R, p, n, hull = sphere_points
    mesh, rec = final_mesh(p, n, hull, MeshSettings(method=method, depth=6))
    assert rec["watertight"] and mesh.is_watertight and mesh.volume > 0
    r = np.linalg.norm(mesh.vertices, axis=1)
    # within about a voxel (2.9 mm) of the sphere, and its volume within 6 %
    assert np.abs(r - R).mean() < 1.0e-3
    assert abs(mesh.volume / (4 / 3 * math.pi * R**3) - 1) < 0.06


def test_final_mesh_refuses_no_points(sphere_points):
    _, _, _, hull = sphere_points
    with pytest.raises(TorchreconError, match="oriented points"):
        final_mesh(
            torch.zeros(2, 3, dtype=torch.float64), torch.ones(2, 3, dtype=torch.float64), hull
        )


def test_export_and_previews(tmp_path, sphere_points):
    import trimesh

    R, p, n, hull = sphere_points
    mesh, _ = final_mesh(p, n, hull, MeshSettings(method="implicit"))
    paths = export_mesh(mesh, tmp_path)
    assert [q.name for q in paths] == ["model.ply", "model.obj", "model.glb"]
    for q in paths:
        back = trimesh.load(q, force="mesh")
        assert abs(back.volume - mesh.volume) < 1e-3 * mesh.volume
    imgs = preview_images(mesh, n=4, size=48)
    assert len(imgs) == 4 and imgs[0].shape == (48, 48, 3)
    # the sphere covers the middle, the corners are background
    for img in imgs:
        assert img[24, 24].mean() > 0.5 and img[0, 0].mean() < 0.2


def test_drop_small_parts_keeps_the_object_and_drops_the_bubbles():
    import trimesh

    from torchrecon.fullmodel.mesh import drop_small_parts

    big = trimesh.creation.icosphere(subdivisions=3, radius=0.03)
    bubble = trimesh.creation.icosphere(subdivisions=1, radius=0.002)  # 0.03 % of the volume
    arm = trimesh.creation.icosphere(subdivisions=2, radius=0.012)  # 6 %: a real part
    arm.apply_translation((0.06, 0.0, 0.0))
    bubble.apply_translation((0.0, 0.0, 0.01))  # inside the object, as the implicit leaves them
    mesh = trimesh.util.concatenate([big, bubble, arm])
    out, n = drop_small_parts(mesh, 0.01)
    assert n == 1 and out.is_watertight
    assert len(out.faces) == len(big.faces) + len(arm.faces)
    assert abs(out.volume - (big.volume + arm.volume)) < 1e-12
    same, n0 = drop_small_parts(mesh, 0.0)
    assert n0 == 0 and len(same.faces) == len(mesh.faces)
    one, n1 = drop_small_parts(big, 0.01)
    assert n1 == 0 and one is big
