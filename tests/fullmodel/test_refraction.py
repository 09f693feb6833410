"""Refraction consistency: vertex normals, the energy at the truth, and the step on a sphere."""

from __future__ import annotations

import math

import pytest
import torch

from torchrecon.fullmodel.refraction import (
    RefractionSettings,
    pixel_rays,
    refraction_consistency,
    refraction_energy,
    refraction_terms,
    vertex_normals,
)
from torchrecon.surface.synthetic import SyntheticRig, sphere, trace_view, view_correspondences

R = 0.05


@pytest.fixture(scope="module")
def sphere_views():
    import trimesh

    rig = SyntheticRig(width=32, height=32)
    sh = sphere(radius=R)
    corr = [view_correspondences(trace_view(sh, rig, 1.5, a), rig) for a in (0.0, math.pi)]
    ico = trimesh.creation.icosphere(subdivisions=3, radius=R)
    return corr, torch.tensor(ico.vertices), torch.tensor(ico.faces, dtype=torch.int64)


def test_vertex_normals_of_a_sphere_are_radial(sphere_views):
    _, x, f = sphere_views
    n = vertex_normals(x, f)
    cos = (n * x / x.norm(dim=-1, keepdim=True)).sum(-1)
    assert float(cos.min()) > 0.999
    # differentiable in the vertices
    xg = x.clone().requires_grad_(True)
    vertex_normals(xg, f)[:, 0].sum().backward()
    assert xg.grad is not None and bool(torch.isfinite(xg.grad).all())


def test_energy_is_lowest_at_the_true_radius(sphere_views):
    corr, x, f = sphere_views
    rays = pixel_rays(corr, 1, x)
    energies = {}
    for s in (0.96, 1.0, 1.04):
        xs = x * s
        terms = refraction_terms(xs, f, rays)
        assert terms.n_pixels > 100
        energies[s] = float(refraction_energy(xs, f, terms, 1.5)[0])
    assert energies[1.0] < 0.2 * min(energies[0.96], energies[1.04])


def test_position_term_is_lowest_at_the_true_radius(sphere_views):
    corr, x, f = sphere_views
    rays = pixel_rays(corr, 1, x)
    pos = {}
    for s in (0.97, 1.0, 1.03):
        xs = x * s
        terms = refraction_terms(xs, f, rays)
        _, parts = refraction_energy(xs, f, terms, 1.5, 0.005)
        pos[s] = float(parts["position"].mean())
    assert pos[1.0] < 0.2 * min(pos[0.97], pos[1.03])


def test_refraction_step_lowers_its_energy_without_harm(sphere_views):
    corr, x, f = sphere_views
    start = x * 1.04  # 2 mm too large
    err0 = float((start.norm(dim=-1) - R).abs().mean())
    s = RefractionSettings(stride=1, outer_iters=1)
    res = refraction_consistency(start, f, corr, 1.5, s)
    rays = pixel_rays(corr, 1, start)
    ell = float((start[f[:, [1, 2, 0]]] - start[f]).norm(dim=-1).mean())

    def total(xx):
        terms = refraction_terms(xx, f, rays)
        e, parts = refraction_energy(xx, f, terms, 1.5, ell)
        return float(e + s.position * parts["position"].mean())

    assert total(res.points) < 0.5 * total(start)
    err = float((res.points.norm(dim=-1) - R).abs().mean())
    assert err < 1.1 * err0
