"""Noisy pair points smoothed along their normals, gated on their measured noise
(``fullmodel.denoise``, ``FullModelSettings.denoise``)."""

from __future__ import annotations

import math

import pytest
import torch

from tests.fullmodel.synthetic import synthetic_turntable
from torchrecon.errors import TorchreconError
from torchrecon.fullmodel.denoise import (
    PointDenoiseSettings,
    clip_to_hull,
    denoise_pair_points,
    pair_noise,
    smooth_along_normals,
)
from torchrecon.fullmodel.pairs import PairPoints
from torchrecon.fullmodel.pipeline import FullModelSettings, reconstruct_full
from torchrecon.surface.synthetic import SyntheticRig, trace_view

R = 0.02  # the test sphere's radius (m)


def _cap(sigma: float, n: int = 40000, seed: int = 0, dtype=torch.float64):
    """Points on a sphere cap of radius ``R`` (about 0.45 mm apart, as the 256 px pairs' points
    of one view), spread ``sigma`` (m) along the normal, in two pairs; (points, normals, pair)."""
    g = torch.Generator().manual_seed(seed)
    v = torch.randn(n, 3, generator=g, dtype=torch.float64)
    v = v / v.norm(dim=-1, keepdim=True)
    v = v[v[:, 2] > 0.3]
    e = sigma * torch.randn(v.shape[0], 1, generator=g, dtype=torch.float64)
    pair = torch.randint(0, 2, (v.shape[0],), generator=g)
    return (R * v + e * v).to(dtype), v.to(dtype), pair


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_the_noise_measure_reads_the_spread_and_not_the_curvature(dtype):
    # exact points: a quadric through 25 points fits the curved cap, so they read almost zero
    # (measured 1.2e-8 m; a plane through 17 read the curvature, 2.4e-5 m); noisy points: the
    # spread, within 12 % (measured 0.105 mm for 0.1, 0.333 mm for 0.3: the points' 0.5 mm
    # spacing per pair is not far above the spread)
    p, n, pair = _cap(0.0, dtype=dtype)
    exact = pair_noise(p, n, pair)
    assert 0 < exact.sigma < 1e-7
    assert set(exact.per_pair) == {0, 1}
    for sigma in (1e-4, 3e-4):
        p, n, pair = _cap(sigma, dtype=dtype)
        got = pair_noise(p, n, pair)
        assert abs(got.sigma / sigma - 1) < 0.12, got.sigma
        assert all(abs(v / sigma - 1) < 0.15 for v in got.per_pair.values())
        assert got.residuals.dtype == dtype and got.residuals.shape == (p.shape[0],)


def test_the_noise_measure_leaves_the_misalignment_of_pairs_out():
    # two exact pairs, one shifted 0.3 mm along the normal: each pair is smooth on its own, so
    # the measure stays at the exact cap's (below 1e-7 m; measured 5e-9), where one fit over
    # both pairs' points reads the shift (measured 0.22 mm)
    p, n, pair = _cap(0.0)
    shifted = p + (pair == 1)[:, None].to(p) * 3e-4 * n
    assert pair_noise(shifted, n, pair).sigma < 1e-7
    assert pair_noise(shifted, n, torch.zeros_like(pair)).sigma > 1e-4


def test_smoothing_takes_the_spread_down_and_keeps_the_sphere():
    # 0.3 mm of noise on the cap, a 1.5 mm neighbourhood: the RMS distance to the sphere falls
    # by more than half (measured 0.297 -> 0.094 mm); the mean offset, the plane's bias on a
    # curved surface (about the neighbourhood's mean square radius / (2 R)), is measured
    # -0.027 mm on this 20 mm sphere
    p, n, pair = _cap(3e-4)
    sig = pair_noise(p, n, pair).sigma
    q = smooth_along_normals(p, n, 1.5e-3, 3 * sig)
    e0, e1 = p.norm(dim=-1) - R, q.norm(dim=-1) - R
    assert float(e1.pow(2).mean().sqrt()) < 0.45 * float(e0.pow(2).mean().sqrt())
    assert -3.5e-5 < float(e1.mean()) < 0
    # along the normals only: no tangential move
    moved = q - p
    tangential = moved - (moved * n).sum(-1, keepdim=True) * n
    assert float(tangential.norm(dim=-1).max()) < 1e-12


def test_smoothing_does_not_pull_another_sheet():
    # two parallel noisy sheets 2 mm apart facing the same way (a limb beside the body): the
    # offset kernel (3 sigma of 0.1 mm) keeps each on its own sheet
    g = torch.Generator().manual_seed(1)
    xy = 0.02 * torch.rand(20000, 2, generator=g, dtype=torch.float64)
    z = torch.where(torch.arange(20000) % 2 == 0, 0.0, 2e-3).to(torch.float64)
    z = z + 1e-4 * torch.randn(20000, generator=g, dtype=torch.float64)
    p = torch.cat([xy, z[:, None]], -1)
    n = torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64).expand_as(p)
    q = smooth_along_normals(p, n, 3e-3, 3e-4)
    top = torch.arange(20000) % 2 == 1
    assert float((q[top, 2] - 2e-3).abs().max()) < 5e-4
    assert float(q[~top, 2].abs().max()) < 5e-4
    assert float((q[top, 2] - 2e-3).abs().median()) < 0.5 * float((p[top, 2] - 2e-3).abs().median())


def test_the_gate_returns_exact_points_untouched_and_smooths_noisy_ones():
    s = PointDenoiseSettings(noise_min=0.1)  # 0.1 voxel of 1 mm: 0.1 mm
    p, n, pair = _cap(0.0)
    out, rec = denoise_pair_points(p, n, pair, s, 1e-3)
    assert out is p and not rec.applied and rec.moved_median == 0.0
    p, n, pair = _cap(3e-4)
    out, rec = denoise_pair_points(p, n, pair, s, 1e-3)
    assert rec.applied and rec.noise.sigma > 1e-4 and rec.moved_median > 1e-4
    assert float((out.norm(dim=-1) - R).abs().median()) < float((p.norm(dim=-1) - R).abs().median())
    off, rec = denoise_pair_points(p, n, pair, PointDenoiseSettings(), 1e-3)
    assert off is p and not rec.applied  # noise_min None: off


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_clip_to_hull_moves_only_the_points_beyond_the_limit_back_to_it(dtype):
    # a hull that is the sphere of radius R: the signed distance |p| - R, the normals radial,
    # so each clipped point ends exactly at the limit and the others do not move
    g = torch.Generator().manual_seed(3)
    v = torch.randn(500, 3, generator=g, dtype=torch.float64)
    n = v / v.norm(dim=-1, keepdim=True)
    p = (R + 1e-3 * (2 * torch.rand(500, 1, generator=g, dtype=torch.float64) - 1)) * n
    p, n = p.to(dtype), n.to(dtype)
    out, moved = clip_to_hull(p, n, p.norm(dim=-1) - R, 2e-4)
    assert out.dtype == dtype and moved.shape == (500,)
    after = out.norm(dim=-1) - R
    torch.testing.assert_close(after[moved], torch.full_like(after[moved], 2e-4))
    assert torch.equal(out[~moved], p[~moved])
    assert int(moved.sum()) == int((p.norm(dim=-1) - R > 2e-4).sum()) > 100
    # a normal at 60 degrees to the hull's: the move stops short of the limit, never past it
    t = torch.tensor([[0.5, 0.0, 0.75**0.5]], dtype=dtype)
    q, _ = clip_to_hull(torch.zeros(1, 3, dtype=dtype), t, torch.tensor([1e-3], dtype=dtype), 0.0)
    assert float(q[0] @ t[0]) == pytest.approx(-1e-3)  # 1 mm back along its own normal


def test_the_hull_clip_acts_only_where_the_gate_opens():
    # noisy cap points, the "hull" the sphere of radius R: with hull_clip 0.2 voxel (of 1 mm)
    # before the smoothing no point ends more than 0.2 mm outside (the smoothing moves along
    # the normals toward the neighbours' mean, which lies inside too); exact points below the
    # gate come back untouched (the same tensor), the clip never run
    s = PointDenoiseSettings(noise_min=0.1, hull_clip=0.2)

    def sd(q):
        return q.norm(dim=-1) - R

    p, n, pair = _cap(3e-4)
    out, rec = denoise_pair_points(p, n, pair, s, 1e-3, signed_distance=sd)
    assert rec.applied and rec.clipped == int((sd(p) > 2e-4).sum()) > 1000
    assert float(sd(out).max()) < 2.2e-4 and float(sd(p).max()) > 6e-4
    plain, _ = denoise_pair_points(p, n, pair, PointDenoiseSettings(noise_min=0.1), 1e-3)
    assert not torch.equal(out, plain)
    # after the smoothing (which leaves the points within about 0.03 mm of the sphere): at the
    # limit 0 the clip acts on what is still outside and leaves none of it there
    after = PointDenoiseSettings(noise_min=0.1, hull_clip=0.0, hull_clip_at="after")
    out_a, rec_a = denoise_pair_points(p, n, pair, after, 1e-3, signed_distance=sd)
    assert float(sd(out_a).max()) <= 1e-12 and rec_a.clipped > 0
    p, n, pair = _cap(0.0)
    out, rec = denoise_pair_points(p, n, pair, s, 1e-3, signed_distance=sd)
    assert out is p and not rec.applied and rec.clipped == 0
    for spread in (3e-4, 0.0):  # refused whether the gate opens or not
        with pytest.raises(TorchreconError) as e:
            denoise_pair_points(*_cap(spread), s, 1e-3)
        assert "hull_clip" in str(e.value) and "\n" not in str(e.value)


def test_bad_settings_are_one_clear_line():
    for bad in (
        {"noise_min": 0}, {"radius": -1}, {"k": 2}, {"range_sigmas": 0}, {"iters": 0},
        {"hull_clip": -1}, {"hull_clip_at": "during"},
    ):  # fmt: skip
        with pytest.raises(TorchreconError) as e:
            PointDenoiseSettings(**bad)
        assert next(iter(bad)) in str(e.value) and "\n" not in str(e.value)
    assert FullModelSettings().denoise.noise_min is None  # opt-in
    p, n, _ = _cap(0.0, n=200)
    with pytest.raises(TorchreconError) as e:
        smooth_along_normals(p, n, 0.0, 1e-4)
    assert "radius" in str(e.value) and "\n" not in str(e.value)


def _sphere_points(noise: float):
    """A 32 px sphere turntable and the pair points of two opposite views on its truth, spread
    ``noise`` (m) along their normals (seeded)."""
    st = synthetic_turntable("sphere", n_views=16, size=32)
    rig = SyntheticRig(width=32, height=32)
    P, N, K = [], [], []
    for k, a in enumerate((0.0, math.pi)):
        g = trace_view(st.shape, rig, 1.5, a)
        P.append(g.front_point[g.valid])
        N.append(g.front_normal[g.valid])
        K.append(torch.full((int(g.valid.sum()),), k, dtype=torch.int64))
    p, n = torch.cat(P).double(), torch.cat(N).double()
    e = noise * torch.randn(
        p.shape[0], 1, generator=torch.Generator().manual_seed(2), dtype=p.dtype
    )
    return st, PairPoints(p + e * n, n, torch.cat(K), [(0, 8)], [1.5])


def test_the_pipeline_below_the_gate_runs_as_without_it():
    # exact points of a 32 px sphere: their measured noise lies far below the gate, so the
    # loop and the mesh are those of the run without the setting, to the last bit
    st, pts = _sphere_points(0.0)
    base = dict(resolution=32, outer_iters=1, silhouette_step=False, refraction_step=False)
    plain = reconstruct_full(st.views, FullModelSettings(**base), points=pts)
    gated = reconstruct_full(
        st.views,
        FullModelSettings(**base, denoise=PointDenoiseSettings(noise_min=0.05)),
        points=pts,
    )
    (rec,) = [s for s in gated.stages if s["stage"] == "denoise"]
    assert not rec["applied"] and rec["noise_voxels"] < 0.05
    assert not any(s["stage"] == "denoise" for s in plain.stages)
    torch.testing.assert_close(
        torch.as_tensor(gated.model.vertices), torch.as_tensor(plain.model.vertices),
        rtol=0, atol=0,
    )  # fmt: skip
    torch.testing.assert_close(
        torch.as_tensor(gated.mesh.vertices), torch.as_tensor(plain.mesh.vertices),
        rtol=0, atol=0,
    )  # fmt: skip
    # noisy points above the gate: smoothed before the loop (the pairs' points replaced)
    st, noisy = _sphere_points(0.3 * float(plain.hull.grid.voxel_size))
    on = reconstruct_full(
        st.views,
        FullModelSettings(
            **{**base, "outer_iters": 0}, denoise=PointDenoiseSettings(noise_min=0.05)
        ),
        points=noisy,
    )  # no round: the smoothing's path alone
    (rec,) = [s for s in on.stages if s["stage"] == "denoise"]
    assert rec["applied"] and rec["noise_voxels"] > 0.05 and rec["moved_median_mm"] > 0
    assert not torch.equal(on.pairs.points, noisy.points)
    # the points as the pairs stage gave them are kept beside (what --save keeps, so the loop
    # on a saved row runs the gate again); below the gate they are the loop's own object
    assert on.pairs_raw is noisy and gated.pairs_raw is gated.pairs
    assert rec["hull_clipped"] == 0  # hull_clip off
    clip = reconstruct_full(
        st.views,
        FullModelSettings(
            **{**base, "outer_iters": 0},
            denoise=PointDenoiseSettings(noise_min=0.05, hull_clip=0.0),
        ),
        points=noisy,
    )  # the hull's signed distance reaches the smoothing: the points outside it clipped
    (rec,) = [s for s in clip.stages if s["stage"] == "denoise"]
    assert rec["applied"] and rec["hull_clipped"] > 0
    assert not torch.equal(clip.pairs.points, on.pairs.points)
