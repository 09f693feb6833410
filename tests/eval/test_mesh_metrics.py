"""Mesh metrics against closed forms: a mesh is 0 from itself, a shifted sphere is as far as
the integral of its radial offsets says, concentric spheres are their radius difference apart."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from torchrecon.errors import ShapeError
from torchrecon.eval.mesh import MeshErrors, mesh_errors, surface_distance

R = 0.05
N = 20000


def icosphere(radius: float = R) -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=5, radius=radius)


def sag(mesh: trimesh.Trimesh, radius: float) -> float:
    """How far the icosphere's faces come inside the true sphere: ``R - min face-plane distance``."""
    plane = np.abs((mesh.triangles[:, 0] * mesh.face_normals).sum(axis=1))
    return radius - float(plane.min())


@pytest.fixture(scope="module")
def sphere():
    return icosphere()


def test_a_mesh_against_itself(sphere):
    e = mesh_errors(sphere, sphere, n_samples=N)
    assert e.chamfer_mm < 1e-9 and e.hausdorff_mm < 1e-9
    assert e.normal_consistency == pytest.approx(1.0, abs=1e-12)
    assert e.within_tol == 1.0
    assert e.diagonal_mm == pytest.approx(1e3 * 2 * R * math.sqrt(3), rel=1e-3)


def test_a_shifted_sphere_matches_the_closed_form(sphere):
    """A sphere shifted by ``d``: the point ``R n + d x`` is ``|R n + d x| - R`` from the original,
    so the mean distance is the mean of ``sqrt(R^2 + 2 R d mu + d^2) - R`` over ``mu`` uniform in
    ``[-1, 1]`` (area-uniform on the sphere); the same both ways; the largest is ``d``."""
    d = 0.002
    moved = sphere.copy()
    moved.apply_translation([d, 0.0, 0.0])
    e = mesh_errors(moved, sphere, n_samples=N)
    mu = np.linspace(-1.0, 1.0, 200001)
    expected = np.abs(np.sqrt(R**2 + 2 * R * d * mu + d**2) - R).mean()
    s = sag(sphere, R)
    # the icosphere differs from the sphere by at most its sag on each side; the mean of N samples
    # has a standard error below d / sqrt(N)
    tol = 2 * s + 4 * d / math.sqrt(N)
    assert e.chamfer_mm == pytest.approx(1e3 * expected, abs=1e3 * tol)
    assert e.hausdorff_mm == pytest.approx(1e3 * d, abs=1e3 * 2 * s)
    assert e.chamfer_rel == pytest.approx(e.chamfer_mm / e.diagonal_mm)
    assert e.hausdorff_rel == pytest.approx(e.hausdorff_mm / e.diagonal_mm)


@pytest.mark.parametrize("dr, within", [(0.0003, 1.0), (0.002, 0.0)])
def test_concentric_spheres(sphere, dr, within):
    """Hausdorff (and Chamfer) of concentric spheres is their radius difference."""
    outer = icosphere(R + dr)
    e = mesh_errors(outer, sphere, n_samples=N)
    # scaled copies: matching faces are (plane distance) * dr / R apart, in [(R - sag) dr / R, dr]
    tol = 2 * sag(outer, R + dr) * dr / R + 1e-9
    assert e.hausdorff_mm == pytest.approx(1e3 * dr, abs=1e3 * tol + 1e-6)
    assert e.chamfer_mm == pytest.approx(1e3 * dr, abs=1e3 * tol + 1e-6)
    assert e.within_tol == within
    assert e.normal_consistency > 0.999


def test_normal_consistency_sees_a_wrong_orientation():
    box = trimesh.creation.box(extents=[0.1, 0.1, 0.1])
    turned = box.copy()
    turned.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 4, [0, 0, 1]))
    e = mesh_errors(turned, box, n_samples=N)
    assert e.normal_consistency < 0.95
    assert mesh_errors(box, box, n_samples=N).normal_consistency == pytest.approx(1.0)


def test_seeded_and_reported(sphere):
    moved = sphere.copy()
    moved.apply_translation([0.001, 0.0, 0.0])
    a = mesh_errors(moved, sphere, n_samples=5000, seed=3)
    b = mesh_errors(moved, sphere, n_samples=5000, seed=3)
    assert a == b
    assert isinstance(a, MeshErrors)
    d = a.as_dict()
    assert set(d) >= {"chamfer_mm", "chamfer_rel", "hausdorff_mm", "hausdorff_rel"}
    assert d["n_samples"] == 5000 and d["tol_mm"] == 0.5
    table = a.table()
    assert "Chamfer (mm)" in table and "within 0.5 mm" in table


def test_surface_distance_is_exact(sphere):
    pts = np.array([[0.0, 0.0, 0.08], [0.01, 0.0, 0.0], [0.0, -0.06, 0.0]])
    d, n = surface_distance(pts, sphere)
    np.testing.assert_allclose(d, [0.03, 0.04, 0.01], atol=2 * sag(sphere, R))
    assert n.shape == (3, 3)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-9)


@pytest.mark.parametrize(
    "mesh, match",
    [
        (None, "expected a trimesh.Trimesh"),
        (trimesh.Trimesh(), "expected a mesh with a surface"),
    ],
)
def test_bad_meshes(sphere, mesh, match):
    with pytest.raises(ShapeError, match=match):
        mesh_errors(mesh, sphere, n_samples=100)
    with pytest.raises(ShapeError, match=match):
        mesh_errors(sphere, mesh, n_samples=100)


def test_bad_options(sphere):
    with pytest.raises(ShapeError, match="n_samples"):
        mesh_errors(sphere, sphere, n_samples=0)
    with pytest.raises(ShapeError, match="tol_mm"):
        mesh_errors(sphere, sphere, n_samples=10, tol_mm=-1.0)
    with pytest.raises(ShapeError, match="points"):
        surface_distance(np.zeros((3, 2)), sphere)
