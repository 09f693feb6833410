"""The pairs' adaptations of the surface stage: a known index, the coarse-level fallback (a thin
shape the stage refuses at its coarse level), and the hull's two-interface path check."""

from __future__ import annotations

from dataclasses import replace as dataclasses_replace

import pytest
import torch

from tests.fullmodel.conftest import tiny_pair_schedule
from torchrecon.errors import TorchreconError
from torchrecon.fullmodel import VoxelGrid
from torchrecon.fullmodel.hull import VisualHull, hull_ray_entries
from torchrecon.fullmodel.pairs import (
    PairSettings,
    drop_coarsest_level,
    pair_config,
    pair_point_clouds,
    two_interface_mask,
)
from torchrecon.geometry.cameras import PinholeCamera
from torchrecon.surface import PNCConfig, RayCorrespondences

R = 0.02
CENTRES = ((0.0, 0.0, -0.03), (0.0, 0.0, 0.03))  # two balls on the z axis, 2 cm apart


def _two_balls(dtype: torch.dtype) -> VisualHull:
    """Two soft balls whose 0.5 levels are spheres of radius R (linear across a voxel)."""
    grid = VoxelGrid.from_bounds((-0.03, -0.03, -0.06), (0.03, 0.03, 0.06), 48)
    n = grid.shape[0] * grid.shape[1] * grid.shape[2]
    x = grid.centers(torch.arange(n), dtype=dtype).reshape(*grid.shape, 3)
    occ = torch.zeros(grid.shape, dtype=dtype)
    for c in CENTRES:
        d = (x - torch.tensor(c, dtype=dtype)).norm(dim=-1)
        occ = torch.maximum(occ, (0.5 - (d - R) / grid.voxel_size).clamp(0.0, 1.0))
    return VisualHull(occ, grid, torch.ones(1, dtype=dtype))


def _chords(o: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
    """``(N, 2)`` half chord of each ray ``o + t d`` (``t > 0``, unit ``d``) through each ball
    (0 where it misses or the ball is behind)."""
    out = []
    for c in CENTRES:
        oc = o - torch.tensor(c, dtype=o.dtype)
        b = (oc * d).sum(-1)
        disc = b * b - ((oc * oc).sum(-1) - R * R)
        ahead = -b + disc.clamp_min(0).sqrt() > 0
        out.append(torch.where((disc > 0) & ahead, disc.clamp_min(0).sqrt(), torch.zeros_like(b)))
    return torch.stack(out, -1)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_hull_ray_entries_counts_the_separate_pieces(dtype):
    hull = _two_balls(dtype)
    vs = hull.grid.voxel_size
    g = torch.Generator().manual_seed(0)
    # rays from below the lower ball, fanned about the z axis: through both, one, or neither
    o = torch.tensor([[0.0, 0.0, -0.09]], dtype=dtype).expand(400, 3)
    d = torch.nn.functional.normalize(
        torch.cat([1.0 * (torch.rand(400, 2, generator=g, dtype=dtype) - 0.5),
                   torch.ones(400, 1, dtype=dtype)], -1), dim=-1,
    )  # fmt: skip
    n = hull_ray_entries(hull, o, d)
    assert n.dtype == torch.int64 and n.shape == (400,)
    half = _chords(o, d)
    clear = ((half > 2 * vs) | (half == 0)).all(-1)  # no ray grazing a ball
    expect = (half > 0).sum(-1)
    assert int(clear.sum()) > 100 and {0, 1, 2} <= set(expect[clear].tolist())
    assert torch.equal(n[clear], expect[clear])
    # a ray starting inside the upper ball enters once (at its start); nothing: 0
    inside = hull_ray_entries(hull, torch.tensor([[0.0, 0.0, 0.03]], dtype=dtype),
                              torch.tensor([[0.0, 0.0, 1.0]], dtype=dtype))  # fmt: skip
    assert inside.tolist() == [1]
    assert hull_ray_entries(hull, o[:0], d[:0]).shape == (0,)


def test_two_interface_mask_drops_the_rays_through_both_pieces():
    f64 = torch.float64
    hull = _two_balls(f64)
    eye = torch.tensor([[0.004, 0.003, -0.2]], dtype=f64)
    cam = PinholeCamera.looking_at(eye, torch.zeros(1, 3, dtype=f64), 40, 40, 0.35)
    o, d = cam.pixel_rays()
    o, d = o.reshape(40, 40, 3), d.reshape(40, 40, 3)
    half = _chords(o.reshape(-1, 3), d.reshape(-1, 3)).reshape(40, 40, 2)
    valid = half[..., 0] > 0
    # straight-through incident rays (index 1): from behind the far ball toward the camera
    corr = RayCorrespondences(cam, o + 0.4 * d, -d, valid, valid)
    keep = two_interface_mask(hull, corr)
    vs = hull.grid.voxel_size
    both = (half > 2 * vs).all(-1)
    oc = o - torch.tensor(CENTRES[1], dtype=f64)
    miss = torch.linalg.cross(oc, d).norm(dim=-1)  # the rays' distance to the far ball's centre
    one = (half[..., 0] > 2 * vs) & (miss > R + 2 * vs)
    assert int(both.sum()) > 20 and int(one.sum()) > 20
    assert not bool(keep[both].any())
    assert bool(keep[one].all())
    assert not bool(keep[~valid].any())


def test_drop_coarsest_level_and_a_known_index():
    cfg = PNCConfig(strides=(4, 2, 1), iters=(100, 60, 30), refine_levels=(1, -1))
    c2 = drop_coarsest_level(cfg)
    assert c2.strides == (2, 1) and c2.iters == (100, 30) and c2.refine_levels == (-1, 0)
    c1 = drop_coarsest_level(c2)
    assert c1.strides == (1,) and c1.iters == (100,)
    assert drop_coarsest_level(c1) is None
    assert pair_config(PairSettings()).estimate_ior
    fixed = pair_config(PairSettings(ior=1.52))
    assert not fixed.estimate_ior and fixed.ior_init == 1.52


def test_a_thin_ring_refused_at_the_coarse_level_is_solved_without_it():
    # the ring's tube is a few pixels wide at 48 x 48: at stride 2 no full PCA window fits, so
    # no incident ray meets the other view's coarse surface and the surface stage refuses it
    from torchrecon.fullmodel.simulated import simulate_turntable, turntable_scene_path

    sim = simulate_turntable(str(turntable_scene_path("ring")), n_views=2, size=48)
    corr = sim.views.correspondences
    with pytest.raises(TorchreconError, match="never meet the other view"):
        pair_point_clouds(corr, PairSettings(coarse_fallback=False, pnc=tiny_pair_schedule()))
    pts = pair_point_clouds(corr, PairSettings(max_residual=None, pnc=tiny_pair_schedule()))
    (st,) = pts.stats
    assert st["strides"] == [1] and st["points"] > 100 and pts.pairs == [(0, 1)]


def _true_depths(mesh, views) -> tuple[torch.Tensor, torch.Tensor]:
    """``(2, H, W)`` camera-z depths of the first hit on ``mesh`` (trimesh ray casting) and
    where the pixel's ray hits it."""
    import numpy as np

    out, hits = [], []
    for v in views:
        cam = v.camera
        o, d = cam.pixel_rays()
        o, d = o.reshape(-1, 3).numpy(), d.reshape(-1, 3).numpy()
        loc, ri, _ = mesh.ray.intersects_location(o, d, multiple_hits=False)
        T = cam.T_cam_world[0].numpy()
        D, hit = np.zeros(o.shape[0]), np.zeros(o.shape[0], dtype=bool)
        D[ri], hit[ri] = loc @ T[2, :3] + T[2, 3], True
        out.append(torch.as_tensor(D.reshape(cam.height, cam.width)))
        hits.append(torch.as_tensor(hit.reshape(cam.height, cam.width)))
    return torch.stack(out), torch.stack(hits)


def test_refraction_normals_give_the_true_log_depth_gradients():
    # at the true depths the gradients the normals ask for are the true surface's
    from scipy.ndimage import binary_erosion

    from torchrecon.fullmodel.pairs import _log_depth_gradients
    from torchrecon.fullmodel.simulated import simulate_turntable, turntable_scene_path

    sim = simulate_turntable(str(turntable_scene_path("convex")), n_views=2, size=48)
    views = sim.views.correspondences
    Dt, hit = _true_depths(sim.mesh, views)
    G = torch.log(torch.where(hit, Dt, torch.ones_like(Dt)))
    for v in (0, 1):
        p, q, g = _log_depth_gradients(Dt, views, v, sim.ior)
        gu = 0.5 * (G[v][1:-1, 2:] - G[v][1:-1, :-2])  # central differences, interior pixels
        gv = 0.5 * (G[v][2:, 1:-1] - G[v][:-2, 1:-1])
        inner = torch.as_tensor(binary_erosion(hit[v].numpy(), iterations=3))[1:-1, 1:-1]
        m = inner & g[1:-1, 1:-1]
        assert int(m.sum()) > 200
        err_u = (p[1:-1, 1:-1] - gu)[m].abs()
        err_v = (q[1:-1, 1:-1] - gv)[m].abs()
        scale = torch.cat([gu[m], gv[m]]).abs().median()
        # the normals agree with the mesh's depth differences to a 2 % of their size (1.6 % measured)
        assert float(torch.cat([err_u, err_v]).median()) < 0.03 * float(scale)


def test_the_normals_start_finds_the_dish_hollow_the_hull_fills():
    from torchrecon.fullmodel import visual_hull
    from torchrecon.fullmodel.pairs import hull_start_depths, normals_start_depths
    from torchrecon.fullmodel.simulated import simulate_turntable, turntable_scene_path

    sim = simulate_turntable(str(turntable_scene_path("dish")), n_views=12, size=40)
    V = sim.views
    lo, hi = sim.mesh.bounds[0] - 0.01, sim.mesh.bounds[1] + 0.01
    grid = VoxelGrid.from_bounds(tuple(lo), tuple(hi), 40)
    hull = visual_hull(V.silhouettes, V.K, V.T_world_cam, grid)
    views = [V.correspondences[0], V.correspondences[6]]  # 0 looks into the hollow
    Dh, _ = hull_start_depths(hull, views)
    Dn = normals_start_depths(Dh, views, sim.ior)
    Dt, hit = _true_depths(sim.mesh, views)
    m = hit[0] & views[0].valid
    hollow = m & ((Dh[0] - Dt[0]).abs() > grid.voxel_size)  # where the hull is a lid
    assert int(hollow.sum()) > 50
    e_hull = float((Dh[0] - Dt[0])[hollow].abs().median())
    e_norm = float((Dn[0] - Dt[0])[hollow].abs().median())
    assert e_hull > 0.008  # the lid lies about a centimetre in front of the hollow
    assert e_norm < 0.15 * e_hull  # 0.8 mm against 11.3 mm measured
    assert bool((Dn >= Dh).all())  # never in front of the hull


def test_a_pair_whose_index_never_left_its_start_is_solved_again_at_the_others_index(
    monkeypatch,
):
    # two pairs of a convex shape; the first pair's estimate is made to move (1.47), the
    # second's stays at its start (the tiny schedule estimates nothing): with stuck_ior (on by
    # default) the
    # second is solved again with its index fixed at the first's
    import dataclasses

    import torchrecon.fullmodel.pairs as pairs_mod
    from torchrecon.fullmodel.simulated import simulate_turntable, turntable_scene_path

    sim = simulate_turntable(str(turntable_scene_path("convex")), n_views=4, size=32)
    corr = sim.views.correspondences
    real = pairs_mod.reconstruct_pairs
    calls = []

    def fake(pairs, cfg, init_depths=None):
        calls.append(cfg)
        out = real(pairs, cfg, init_depths=init_depths)
        if len(calls) == 1:
            out = [dataclasses.replace(out[0], ior=1.47)]
        return out

    monkeypatch.setattr(pairs_mod, "reconstruct_pairs", fake)
    settings = PairSettings(max_residual=None, pnc=tiny_pair_schedule(), stuck_ior=0.0)
    start = float(settings.pnc.ior_init)
    pts = pair_point_clouds(corr, settings)
    assert len(calls) == 2 and len(pts.pairs) == 2  # off: each pair solved once
    assert abs(float(pts.ior[1]) - start) < 1e-9

    calls.clear()
    pts = pair_point_clouds(corr, dataclasses.replace(settings, stuck_ior=0.002))  # the default
    assert len(calls) == 3
    assert calls[2].estimate_ior is False and abs(calls[2].ior_init - 1.47) < 1e-6
    assert abs(float(pts.ior[1]) - 1.47) < 1e-6 and abs(float(pts.ior[0]) - 1.47) < 1e-6
    st = pts.stats[1]
    assert st["ior_fixed"] is True and abs(st["ior_estimated"] - start) < 1e-9
    assert st["points"] == int((pts.pair == 1).sum()) > 0
    assert torch.equal(pts.pair.unique(), torch.tensor([0, 1]))


def test_the_pairs_are_solved_in_one_packed_call_with_the_same_points(monkeypatch):
    # two pairs of the convex shape: one call of the surface stage for both (packed), whose
    # points, normals and indices are those of the pairs solved one after the other
    import torchrecon.fullmodel.pairs as pairs_mod
    from torchrecon.fullmodel.simulated import simulate_turntable, turntable_scene_path

    sim = simulate_turntable(str(turntable_scene_path("convex")), n_views=4, size=32)
    corr = sim.views.correspondences
    real = pairs_mod.reconstruct_pairs
    calls = []

    def count(pairs, cfg, init_depths=None):
        calls.append(len(pairs))
        return real(pairs, cfg, init_depths=init_depths)

    monkeypatch.setattr(pairs_mod, "reconstruct_pairs", count)
    pnc = dataclasses_replace(tiny_pair_schedule(), search_rounds=1, search_inner=2)
    settings = PairSettings(max_residual=None, pnc=pnc, stuck_ior=0.0, pack_pairs=True)
    packed = pair_point_clouds(corr, settings)
    assert calls == [2] and all(st["packed"] for st in packed.stats)
    calls.clear()
    alone = pair_point_clouds(corr, dataclasses_replace(settings, pack_pairs=False))
    assert calls == [1, 1] and not any(st["packed"] for st in alone.stats)
    assert packed.pairs == alone.pairs and torch.equal(packed.pair, alone.pair)
    assert packed.points.shape[0] > 0
    torch.testing.assert_close(packed.points, alone.points, rtol=0, atol=1e-9)
    torch.testing.assert_close(packed.normals, alone.normals, rtol=0, atol=1e-6)
    assert max(abs(a - b) for a, b in zip(packed.ior, alone.ior, strict=True)) < 1e-9


def test_a_refused_batch_is_solved_pair_by_pair(monkeypatch):
    # the packed call refuses (as the surface stage does when one pair's rays miss): each pair
    # is solved alone, and both give points
    import torchrecon.fullmodel.pairs as pairs_mod
    from torchrecon.fullmodel.simulated import simulate_turntable, turntable_scene_path

    sim = simulate_turntable(str(turntable_scene_path("convex")), n_views=4, size=32)
    real = pairs_mod.reconstruct_pairs
    calls = []

    def refuse_batches(pairs, cfg, init_depths=None):
        calls.append(len(pairs))
        if len(pairs) > 1:
            raise TorchreconError("pair 1: refused")
        return real(pairs, cfg, init_depths=init_depths)

    monkeypatch.setattr(pairs_mod, "reconstruct_pairs", refuse_batches)
    pts = pair_point_clouds(
        sim.views.correspondences,
        PairSettings(max_residual=None, pnc=tiny_pair_schedule(), pack_pairs=True),
    )
    assert calls == [2, 1, 1] and len(pts.pairs) == 2
    assert torch.equal(pts.pair.unique(), torch.tensor([0, 1]))
