"""The pairs' hull offset: a view whose points lie outside the visual hull is moved inward."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from tests.fullmodel.conftest import tiny_pair_schedule
from torchrecon.errors import TorchreconError
from torchrecon.fullmodel.hull import visual_hull
from torchrecon.fullmodel.mesh import hull_signed_distance, sample_volume
from torchrecon.fullmodel.pairs import PairSettings, hull_offset_shift, pair_point_clouds


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_hull_offset_shift_moves_only_the_views_outside(dtype):
    g = torch.Generator().manual_seed(0)
    n = 101
    # view 0: a median 0.6 outside (biased), view 1: no points, view 2: inside, view 3: outside
    # by less than the trigger
    sd = torch.cat(
        [
            0.6 + 0.2 * torch.randn(n, generator=g, dtype=torch.float64),
            -0.3 + 0.2 * torch.randn(n, generator=g, dtype=torch.float64),
            0.2 + 0.01 * torch.randn(n, generator=g, dtype=torch.float64),
        ]
    ).to(dtype)
    view = torch.cat([torch.full((n,), v) for v in (0, 2, 3)])
    shift, meds, shifts = hull_offset_shift(sd, view, trigger=0.25, target=0.1)
    assert shift.dtype == dtype and shift.shape == sd.shape
    assert len(meds) == 4 and len(shifts) == 4
    assert meds[1] != meds[1] and shifts[1] == 0.0  # NaN: no points
    for v in (0, 2, 3):
        assert abs(meds[v] - float(sd[view == v].median())) < 1e-6
    # the biased view's median lands on the target; the others do not move
    assert shifts[0] > 0.4
    assert abs(float((sd - shift)[view == 0].median()) - 0.1) < 1e-6
    assert shifts[2] == 0.0 and shifts[3] == 0.0
    assert bool((shift[view > 0] == 0).all())
    assert bool((shift[view == 0] == shifts[0]).all())
    # an empty input gives nothing to move
    s0, m0, h0 = hull_offset_shift(sd[:0], view[:0], 0.25, 0.1)
    assert s0.numel() == 0 and m0 == [] and h0 == []


def test_hull_offset_settings_are_checked():
    assert PairSettings().hull_offset == 0.25 and PairSettings().hull_offset_target == 0.1
    with pytest.raises(TorchreconError, match="hull_offset_target"):
        PairSettings(hull_offset=0.1, hull_offset_target=0.5)
    PairSettings(hull_offset=None, hull_offset_target=0.5)  # off: the target is not used


def _convex_views_and_hull():
    """The convex shape's 8-view 32 px capture and its visual hull (float64): the two tests'
    common start."""
    from torchrecon.fullmodel.simulated import simulate_turntable, turntable_scene_path

    views = simulate_turntable(str(turntable_scene_path("convex")), n_views=8, size=32).views
    hull = visual_hull(
        views.silhouettes, views.K.double(), views.T_world_cam.double(),
        _grid(views), min_views=3,
    )  # fmt: skip
    return views, hull


def test_a_pair_biased_outward_is_moved_back_inside_the_hull(monkeypatch):
    # the convex shape's two pairs; the surface stage's front points are pushed 3 voxels out
    # along their normals (a bias like the noisy pairs'): with the hull offset each view's
    # median signed distance to the hull comes back to the target, without it it stays out
    import torchrecon.fullmodel.pairs as pairs_mod

    views, hull = _convex_views_and_hull()
    sd_vol = hull_signed_distance(hull)
    vox = hull.grid.voxel_size

    def signed_distance(p):
        return sample_volume(sd_vol, hull.grid, p.to(sd_vol))

    real = pairs_mod.reconstruct_pairs

    def biased(pairs, cfg, init_depths=None):
        out = real(pairs, cfg, init_depths=init_depths)
        return [dataclasses.replace(r, points=r.points + 3 * vox * r.pca_normals) for r in out]

    monkeypatch.setattr(pairs_mod, "reconstruct_pairs", biased)
    base = PairSettings(
        max_residual=None, pnc=tiny_pair_schedule(), stuck_ior=0.0, init="hull", n_pairs=2
    )
    off = pair_point_clouds(
        views.correspondences, dataclasses.replace(base, hull_offset=None), hull=hull,
        signed_distance=signed_distance,
    )  # fmt: skip
    on = pair_point_clouds(views.correspondences, base, hull=hull, signed_distance=signed_distance)
    assert "hull_offset" not in off.stats[0]
    assert on.points.shape == off.points.shape and torch.equal(on.pair, off.pair)
    for k, st in enumerate(on.stats):
        sel = on.pair == k
        assert all(m > 1.5 * vox for m in st["hull_median_sd"])  # the push shows in the hull
        assert all(s > 1.0 * vox for s in st["hull_offset"])
        # the whole pair's median (both views together): from 1.5+ voxels out back to within
        # 0.3 voxel of the target (reached: 0.12 and 0.24 voxel)
        assert float(signed_distance(off.points[sel]).median()) > 1.5 * vox
        med = float(signed_distance(on.points[sel]).median())
        assert abs(med - 0.1 * vox) < 0.3 * vox
        # moved along the normals only
        d = off.points[sel] - on.points[sel]
        torch.testing.assert_close(
            torch.linalg.cross(d, on.normals[sel]), torch.zeros_like(d), rtol=0, atol=1e-9
        )


def _grid(views):
    from torchrecon.fullmodel.pipeline import auto_grid

    return auto_grid(views, 32)


def test_the_extra_pairs_views_have_their_own_trigger():
    # every point 0.18 voxel outside the hull (a closed-form signed distance): above the target
    # (0.1), below the trigger (0.25). The estimated pairs' views stay; with hull_offset_extra
    # 0.1 the extra pair's views move in by 0.08 voxel along their normals, without it they stay
    views, hull = _convex_views_and_hull()
    vox = hull.grid.voxel_size

    def signed_distance(p):
        return torch.full((p.shape[0],), 0.18 * vox, dtype=p.dtype)

    base = PairSettings(
        max_residual=None, pnc=tiny_pair_schedule(), stuck_ior=0.0, init="hull", n_pairs=2,
        extra_pairs=1,
    )  # fmt: skip
    kw = dict(hull=hull, signed_distance=signed_distance)
    same = pair_point_clouds(views.correspondences, base, **kw)
    own = pair_point_clouds(
        views.correspondences, dataclasses.replace(base, hull_offset_extra=0.1), **kw
    )
    assert own.pairs == same.pairs and len(own.pairs) == 3 and torch.equal(own.pair, same.pair)
    for k, (a, b) in enumerate(zip(same.stats, own.stats, strict=True)):
        sel = own.pair == k
        assert a["hull_offset"] == [0.0, 0.0]
        if k < 2:  # the estimated pairs: the 0.25-voxel trigger either way
            assert b["hull_offset"] == [0.0, 0.0]
            torch.testing.assert_close(own.points[sel], same.points[sel], rtol=0, atol=0)
        else:  # the extra pair: moved to the target
            assert b["extra"] is True
            assert b["hull_offset"] == pytest.approx([0.08 * vox] * 2, rel=1e-6)
            torch.testing.assert_close(
                own.points[sel], same.points[sel] - 0.08 * vox * own.normals[sel]
            )


def test_the_extra_trigger_is_checked():
    assert PairSettings().hull_offset_extra is None  # the estimated pairs' trigger
    with pytest.raises(TorchreconError) as e:
        PairSettings(hull_offset_extra=0.05)  # below the target: would move views outward
    msg = str(e.value)
    assert "hull_offset_extra" in msg and "0.05" in msg and "\n" not in msg
    PairSettings(hull_offset_extra=0.1)
