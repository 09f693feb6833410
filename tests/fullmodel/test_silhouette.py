"""Silhouette consistency: the signed boundary distances against a disc's closed form, the
energy's gradient (gradcheck), and an inflated sphere pulled back onto the silhouettes of
twelve views of the true one."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchrecon.errors import ShapeError, TorchreconError
from torchrecon.fullmodel.consolidate import knn_graph
from torchrecon.fullmodel.silhouette import (
    SilhouetteSettings,
    boundary_distance_maps,
    rim_weights,
    silhouette_consistency,
    silhouette_energy,
)

from .test_hull import ring, sphere_silhouettes

R = 0.05


def test_boundary_distance_of_a_disc():
    H = W = 40
    v, u = torch.meshgrid(
        torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij"
    )
    r = ((u - 19.3) ** 2 + (v - 20.6) ** 2).sqrt()
    sil = (r < 11.0)[None]
    d = boundary_distance_maps(sil, torch.float64)[0]
    # the pixel grid puts the boundary within half a pixel diagonal of the circle
    assert float((d - (r - 11.0)).abs().max()) < 0.5 * math.sqrt(2) + 0.05
    assert bool((d[sil[0]] < 0).all()) and bool((d[~sil[0]] > 0).all())
    with pytest.raises(TorchreconError, match="empty silhouette in view 1"):
        boundary_distance_maps(torch.stack([sil[0], torch.zeros_like(sil[0])]), torch.float64)


def test_energy_gradcheck_and_rims():
    cams = ring(3, 32)
    sil = sphere_silhouettes(cams)
    maps = boundary_distance_maps(sil, torch.float64)
    g = torch.Generator().manual_seed(0)
    n = torch.randn(10, 3, generator=g, dtype=torch.float64)
    n = n / n.norm(dim=-1, keepdim=True)
    x0 = n * 1.05 * R
    nb = knn_graph(x0, 3)
    rim = torch.ones(3, 10, dtype=torch.float64)
    foot = torch.full((3, 10), 2e-3, dtype=torch.float64)
    delta = (torch.randn(10, 3, generator=g, dtype=torch.float64) * 1e-4).requires_grad_()

    def f(d):
        return silhouette_energy(d, x0, cams, maps, rim, foot, nb, 50.0, 0.05)[0]

    assert torch.autograd.gradcheck(f, (delta,))
    # a sphere's rim in a view: normals perpendicular to the ray from the camera
    c = cams.centers[0]
    t = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    on_rim = torch.linalg.cross(c - 0, t)
    on_rim = on_rim / on_rim.norm()
    # a point whose normal is perpendicular to c: |n . ray| = R / sqrt(R^2 + |c|^2) = 0.24; the
    # point facing the camera: |n . ray| = 1
    pts = torch.stack([on_rim * R, (c / c.norm()) * R])
    w = rim_weights(cams[0], pts, pts / R, 0.3)
    assert w[0].tolist() == [1.0, 0.0]


def test_inflated_sphere_shrinks_onto_the_silhouettes():
    import trimesh

    cams = ring(12, 64)
    sil = sphere_silhouettes(cams)
    ico = trimesh.creation.icosphere(3, 1.1 * R)
    x0 = torch.tensor(np.asarray(ico.vertices))
    n0 = torch.tensor(np.asarray(ico.vertex_normals))

    def err(x):
        return float((x.norm(dim=-1) - R).abs().mean())

    res = silhouette_consistency(x0, n0, sil, cams, error_fn=err)
    # measured: 5.0 mm -> 0.30 mm (a pixel is about 2 mm at the sphere)
    assert err(res.points) < 0.1 * err(x0)
    assert res.history[-1]["rim_px"] < 0.25
    assert res.history[-1]["error"] == pytest.approx(err(res.points))
    # float32 in, float32 out
    r32 = silhouette_consistency(
        x0.float(), n0.float(), sil, cams, SilhouetteSettings(outer_iters=1, inner_iters=2)
    )
    assert r32.points.dtype == torch.float32
    with pytest.raises(ShapeError, match="expected 12 cameras"):
        silhouette_consistency(x0, n0, sil, cams[:3])


def test_rim_candidates_between_two_parts_of_the_object_are_dropped():
    """unoccluded_rims: a rim point is the first or last point of the model on its line of
    sight; a point with the object in front of and behind it (inside a concavity) is not."""
    import trimesh

    from torchrecon.fullmodel.silhouette import unoccluded_rims

    cams = ring(1, 64)
    m = trimesh.creation.icosphere(4, 0.05)
    x = torch.as_tensor(np.asarray(m.vertices), dtype=torch.float64)
    faces = torch.as_tensor(np.asarray(m.faces), dtype=torch.int64)
    c = cams.centers[0].to(x)
    d = -c / c.norm()
    side = torch.linalg.cross(d, torch.tensor([0.0, 0.0, 1.0], dtype=x.dtype))
    side = side / side.norm()
    probes = torch.stack(
        [
            torch.zeros(3, dtype=x.dtype),  # the centre: sphere in front and behind
            -0.05 * d,  # the nearest point (the first on its line)
            0.05 * side,  # on the rim seen from the camera
        ]
    )
    xx = torch.cat([x, probes])
    rim = torch.zeros(1, len(xx), dtype=x.dtype)
    rim[0, -3:] = 1
    out = unoccluded_rims(cams, xx, faces, rim, tol=0.003)
    assert out[0, -3:].tolist() == [0.0, 1.0, 1.0]


def test_fixed_samples_do_not_move():
    cams = ring(12, 64)
    sil = sphere_silhouettes(cams)
    import trimesh

    m = trimesh.creation.icosphere(3, 1.1 * R)
    x = torch.as_tensor(np.asarray(m.vertices), dtype=torch.float64)
    n = x / x.norm(dim=-1, keepdim=True)
    fixed = x[:, 2] > 0
    s = SilhouetteSettings(outer_iters=2)
    res = silhouette_consistency(x, n, sil, cams, s, fixed=fixed)
    move = (res.points - x).norm(dim=-1)
    assert float(move[fixed].max()) == 0.0
    assert float(move[~fixed].max()) > 1e-3  # the others shrink toward the silhouettes
